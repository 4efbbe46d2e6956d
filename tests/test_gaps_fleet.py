"""Gaps left by earlier sessions in the fleet planner (:mod:`cvxavoid.fleet.plan`): the
count of the UAVs the library refused, and the local scenario of a piece of a flight."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cvxavoid.convex.planner import ENCOUNTER_FIELDS
from cvxavoid.encounter.paths import SampledPath
from cvxavoid.fleet import Fleet, plan_fleet
from cvxavoid.fleet import plan as fleet_plan
from cvxavoid.fleet.plan import local_scenario
from cvxavoid.library import Library
from cvxavoid.scenario import InputLimits, Scenario, Track, Vehicle, Weights


def _uav(name, start, end, **kw):
    return {"name": name, "start": list(start), "end": list(end), "speed": 10.0} | kw


def test_the_library_refusal_is_a_field_of_the_plan_and_is_counted(monkeypatch):
    """A UAV that the library was asked for and refused carries the refusal in its own field
    (not a message prefix), is planned by the QP, and is counted in ``library_refused``; a UAV
    the library was not asked for has none."""
    reason = "outside the library's domain (a test's refusal)"
    asked = []

    def refuse(fleet, i, j, library, neighbours):
        asked.append((fleet.uavs[i].name, fleet.uavs[j].name))
        return None, reason

    monkeypatch.setattr(fleet_plan, "library_plan", refuse)
    fleet = Fleet.from_dict({"safety_distance": 20.0, "maneuver": "vertical",
                             "uavs": [_uav("A", (0, 0, 50), (200, 0, 50)),
                                      _uav("B", (200, 3, 50), (0, 3, 50))]})
    res = plan_fleet(fleet, library=object.__new__(Library))  # never queried: library_plan is replaced
    a, b = res.plan("A"), res.plan("B")
    assert asked == [("B", "A")]
    assert a.status == "unchanged" and a.library_refusal == ""
    assert b.status == "optimal" and b.source == "qp" and b.library_refusal == reason
    assert b.message.startswith(f"library: {reason}")  # still reported to the user
    assert b.to_dict()["library_refusal"] == reason and a.to_dict()["library_refusal"] == ""
    assert res.counts["library_refused"] == 1 and res.counts["sources"] == {"library": 0, "qp": 1}
    assert res.verified


def _path() -> SampledPath:
    t = np.linspace(-5.0, 50.0, 12)
    pos = np.stack([300.0 - 6.0 * t, 4.0 * np.sin(0.2 * t), 40.0 + 0.1 * t], axis=1)
    vel = np.stack([-6.0 + 0 * t, 0.8 * np.cos(0.2 * t), 0.1 + 0 * t], axis=1)
    return SampledPath(t, pos, vel, margin=0.5)


def _scenario() -> Scenario:
    """A scenario with every field away from its default."""
    return Scenario(own=Track((0.0, 0.0, 40.0), (8.0, 1.0, 0.0)),
                    intruders=(Track((400.0, 60.0, 42.0), (-7.0, -1.0, 0.0)), _path()),
                    safety_distance=15.0, horizon=60.0, vehicle=Vehicle(mass=1.5),
                    maneuver="vertical", side=("up", "down"),
                    input_limits=InputLimits((-1.0, 1.0), (-10.0, 5.0), (-1.0, 1.0)),
                    weights=Weights(deviation=5.0, input=2.0), discretization={"segment_duration": 2.0},
                    name="a piece", attitude_limit=0.3)


#: Per field of Scenario, another valid value (with the other fields of :func:`_scenario`). A field
#: added to Scenario must be given one here, and decided: an encounter field (the class planners
#: re-solve encounters that differ in it) or a class field.
OTHER_VALUES = {
    "own": {"own": Track((0.0, 5.0, 40.0), (8.0, 0.0, 0.0))},
    "intruders": {"intruders": (Track((300.0, 0.0, 45.0), (-6.0, 0.0, 0.0)),), "side": "auto"},
    "side": {"side": ("down", "up")},
    "name": {"name": "another"},
    "safety_distance": {"safety_distance": 16.0},
    "horizon": {"horizon": 64.0},
    "vehicle": {"vehicle": Vehicle(mass=1.6)},
    "maneuver": {"maneuver": "lateral", "side": "auto"},
    "input_limits": {"input_limits": InputLimits((-1.0, 1.0), (-10.0, 4.0), (-1.0, 1.0))},
    "weights": {"weights": Weights(deviation=6.0, input=2.0)},
    "discretization": {"discretization": {"segment_duration": 3.0}},
    "attitude_limit": {"attitude_limit": 0.2},
}


def test_the_class_planners_key_is_every_field_but_the_encounters():
    """Two scenarios share a class planner exactly when they differ in encounter fields only
    (own, intruders, side, name): the key is derived from the dataclass, so a field added to
    Scenario separates classes (conservative) unless it is declared an encounter field."""
    sc = _scenario()
    key = fleet_plan._class_key(sc)
    hash(key)
    assert set(OTHER_VALUES) == {f.name for f in dataclasses.fields(Scenario)}, "a field without a value here"
    for name, change in OTHER_VALUES.items():
        other = sc.replace(**change)
        assert getattr(other, name) != getattr(sc, name)
        same = fleet_plan._class_key(other) == key
        assert same == (name in ENCOUNTER_FIELDS), name


def test_local_scenario_keeps_every_other_field():
    """The scenario of a piece [a, b] moves the own UAV along its route to ``a``, shifts every
    intruder's clock by ``a`` and has the horizon ``b - a``; every other field of Scenario
    (listed from the dataclass, so a field added later is covered) is the scenario's own, each
    set here away from its default so that a field dropped back to its default fails."""
    sc = _scenario()
    default = Scenario(own=sc.own, intruders=sc.intruders, safety_distance=sc.safety_distance,
                       horizon=sc.horizon)
    a, b = 12.0, 40.0
    loc = local_scenario(sc, a, b)
    moved = {"own", "intruders", "horizon"}
    for f in dataclasses.fields(Scenario):
        if f.name in moved:
            continue
        assert getattr(loc, f.name) == getattr(sc, f.name), f.name
        if f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING:
            assert getattr(sc, f.name) != getattr(default, f.name), f"{f.name}: set away from its default"
    assert loc.horizon == b - a
    assert loc.own.velocity == sc.own.velocity
    np.testing.assert_allclose(loc.own.position, sc.own.at(a), rtol=0, atol=1e-12)
    s = np.linspace(0.0, b - a, 29)
    np.testing.assert_allclose(loc.own.at(s), sc.own.at(a + s), rtol=0, atol=1e-12)
    for here, there in zip(loc.intruders, sc.intruders, strict=True):  # the same positions
        assert type(here) is type(there)
        np.testing.assert_allclose(here.at(s), there.at(a + s), rtol=0, atol=1e-9)
    assert loc.intruders[1].margin == sc.intruders[1].margin
    assert local_scenario(sc, 0.0, sc.horizon) is sc


def test_a_planner_refuses_exactly_the_fields_its_encounters_share():
    """``Planner._check_compatible`` derives its fields from the dataclass like the fleet's
    class key: a re-solve may differ in the encounter fields and the discretization (the
    resolve check's), and is refused, naming the field, in every other one."""
    from cvxavoid.convex.planner import Planner
    from cvxavoid.exceptions import ProblemError

    sc = _scenario()
    planner = Planner(sc)
    for name, change in OTHER_VALUES.items():
        other = sc.replace(**change)
        if name in (*ENCOUNTER_FIELDS, "discretization"):
            planner._check_compatible(other)
        else:
            with pytest.raises(ProblemError, match=f"^{name}: differs from"):
                planner._check_compatible(other)
