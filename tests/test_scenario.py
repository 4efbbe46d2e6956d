"""Tests of scenario loading and validation (cvxavoid.scenario)."""

from __future__ import annotations

import copy
import json
import math
import re

import pytest
import yaml

from cvxavoid.exceptions import ScenarioError
from cvxavoid.scenario import (
    InputLimits,
    Scenario,
    Track,
    Vehicle,
    Weights,
    bundled_path,
    bundled_scenarios,
    load_scenario,
)

DELETE = object()

BASE = {
    "name": "base",
    "description": "a valid scenario using every key",
    "vehicle": {"mass": 1.5, "gravity": 9.81, "arm_length": 0.25, "inertia": [3e-3, 3e-3, 6e-3]},
    "own": {"position": [0, 0, 30], "velocity": [5, 0, 0]},
    "intruders": [
        {"position": [100, 50, 30], "velocity": [0, -5, 0]},
        {"position": [200, -60, 30], "velocity": [0, 5, 0]},
    ],
    "safety_distance": 20,
    "horizon": 60,
    "maneuver": "lateral",
    "side": ["left", None],
    "input_limits": {"lateral": [-1, 1], "vertical": [-14, 7], "along_track": [-1, 1]},
    "weights": {"deviation": 10, "input": 1},
    "discretization": {
        "mesh": "auto",
        "degree": 8,
        "segment_duration": 2.5,
        "keepout": "dense",
        "samples_per_segment": 20,
    },
}


def mutated(changes: dict[str, object]) -> dict:
    """A deep copy of BASE with dotted paths ("intruders.1.velocity") set or deleted."""
    data = copy.deepcopy(BASE)
    for path, value in changes.items():
        *parents, last = [int(k) if k.isdigit() else k for k in path.split(".")]
        node = data
        for key in parents:
            node = node[key]
        if value is DELETE:
            del node[last]
        else:
            node[last] = value
    return data


def path(**changes: object) -> dict:
    """A valid intruder path (file form) for ``intruders.1`` of BASE, with some keys changed."""
    return {"t": [0.0, 10.0], "position": [[200, -60, 30], [200, -10, 30]],
            "velocity": [[0, 5, 0], [0, 5, 0]]} | changes


ERROR_CASES = [
    # missing required keys
    ({"own": DELETE}, "own", "required"),
    ({"intruders": DELETE}, "intruders", "required"),
    ({"safety_distance": DELETE}, "safety_distance", "required"),
    ({"horizon": DELETE}, "horizon", "required"),
    ({"own.velocity": DELETE}, "own.velocity", "required"),
    ({"intruders.1.position": DELETE}, "intruders[1].position", "required"),
    # unknown keys at every level
    ({"colour": "red"}, "colour", "unknown key 'colour'; allowed: name, description"),
    ({"vehicle.color": 1}, "vehicle.color", "allowed: mass, gravity, arm_length, inertia"),
    ({"own.acceleration": [0, 0, 0]}, "own.acceleration", "unknown key"),
    ({"intruders.0.id": 7}, "intruders[0].id", "allowed: position, velocity"),
    ({"input_limits.roll": [-1, 1]}, "input_limits.roll", "unknown key"),
    ({"weights.time": 1}, "weights.time", "allowed: deviation, input"),
    ({"discretization.nodes": 3}, "discretization.nodes", "unknown key"),
    # wrong types
    ({"own": [0, 0, 0]}, "own", "expected a mapping"),
    ({"vehicle": 1.2}, "vehicle", "expected a mapping"),
    ({"intruders": {"position": [0, 0, 0]}}, "intruders", "expected a list"),
    ({"intruders.0": "intruder"}, "intruders[0]", "expected a mapping"),
    ({"safety_distance": True}, "safety_distance", "expected a number, got bool"),
    ({"vehicle.mass": False}, "vehicle.mass", "expected a number, got bool"),
    ({"weights.input": "1"}, "weights.input", "expected a number, got str"),
    ({"intruders.1.velocity.2": True}, "intruders[1].velocity[2]", "got bool"),
    ({"own.position": "0, 0, 30"}, "own.position", "expected a list"),
    ({"own.position": [0, 0]}, "own.position", "list of 3 numbers, got 2"),
    ({"intruders.0.velocity": [0, -5, 0, 0]}, "intruders[0].velocity", "got 4"),
    ({"vehicle.inertia": [1e-3, 1e-3]}, "vehicle.inertia", "list of 3 numbers"),
    ({"name": 3}, "name", "expected a string"),
    ({"description": ["x"]}, "description", "expected a string"),
    # NaN and infinity
    ({"horizon": float("nan")}, "horizon", "finite"),
    ({"own.velocity.0": float("inf")}, "own.velocity[0]", "finite"),
    ({"intruders.1.position.0": -math.inf}, "intruders[1].position[0]", "finite"),
    ({"weights.deviation": 10**400}, "weights.deviation", "finite"),
    ({"input_limits.vertical.1": float("nan")}, "input_limits.vertical[1]", "finite"),
    # non-positive values
    ({"safety_distance": 0}, "safety_distance", "> 0"),
    ({"horizon": -60}, "horizon", "> 0"),
    ({"vehicle.mass": 0.0}, "vehicle.mass", "> 0"),
    ({"vehicle.gravity": -9.8}, "vehicle.gravity", "> 0"),
    ({"vehicle.arm_length": 0}, "vehicle.arm_length", "> 0"),
    ({"vehicle.inertia.1": 0}, "vehicle.inertia[1]", "> 0"),
    ({"weights.deviation": 0}, "weights.deviation", "> 0"),
    ({"weights.input": -1}, "weights.input", "> 0"),
    # zero own horizontal speed with a lateral maneuver
    ({"own.velocity": [0, 0, 0]}, "own.velocity", "lateral direction is undefined"),
    ({"own.velocity": [1e-12, 0, 3]}, "own.velocity", "zero horizontal speed"),
    # input limits
    ({"input_limits.lateral": [1, -1]}, "input_limits.lateral", "exceeds upper bound"),
    ({"input_limits.vertical": [0.5, 2]}, "input_limits.vertical", "must contain 0"),
    ({"input_limits.along_track": [-2, -1]}, "input_limits.along_track", "must contain 0"),
    ({"input_limits.lateral": [-1, 0, 1]}, "input_limits.lateral", "list of 2 numbers"),
    ({"input_limits.lateral": 1.0}, "input_limits.lateral", "expected a list"),
    # maneuver and side
    ({"maneuver": "sideways"}, "maneuver", "must be one of lateral, vertical, free"),
    ({"maneuver": None}, "maneuver", "must be one of"),
    ({"side": "up"}, "side", "maneuver lateral allows side auto | left | right"),
    ({"side": "sideways"}, "side", "allows side"),
    ({"maneuver": "vertical", "side": "left"}, "side", "maneuver vertical allows side"),
    ({"maneuver": "free", "side": "up"}, "side", "maneuver free allows side auto;"),
    ({"side": ["left", "down"]}, "side[1]", "allows side"),
    ({"side": ["left", 1]}, "side[1]", "allows side"),
    ({"side": ["left"]}, "side", "one entry per intruder (2), got 1"),
    ({"side": ["left", "right", "left"]}, "side", "one entry per intruder"),
    ({"side": 1}, "side", "expected 'auto', a side name or a list"),
    # an intruder path (SampledPath): K >= 2 samples of matching lengths, finite values
    ({"intruders.1": path(t=[0.0], position=[[200, -60, 30]], velocity=[[0, 5, 0]])}, "intruders[1]",
     "SampledPath: t (K,), position (K, 3), velocity (K, 3) with K >= 2"),
    ({"intruders.1": path(position=[[200, -60, 30], [200, -10, 30], [200, 40, 30]])}, "intruders[1]",
     "with K >= 2"),
    ({"intruders.1": path(velocity=[[0, 5, 0]])}, "intruders[1]", "with K >= 2"),
    ({"intruders.1": path(t=[[0.0, 10.0]])}, "intruders[1]", "with K >= 2"),
    ({"intruders.1": path(t=[0.0, math.inf])}, "intruders[1]", "SampledPath: times must be finite"),
    ({"intruders.1": path(t=[math.nan, 10.0])}, "intruders[1]", "SampledPath: times must be finite"),
    ({"intruders.1": path(position=[[200, -60, 30], [200, math.nan, 30]])}, "intruders[1]",
     "SampledPath: positions and velocities must be finite"),
    ({"intruders.1": path(velocity=[[0, 5, 0], [0, -math.inf, 0]])}, "intruders[1]",
     "SampledPath: positions and velocities must be finite"),
    ({"intruders.1": path(t=[10.0, 10.0])}, "intruders[1]", "SampledPath: t must be strictly increasing"),
    # intruder inside the safety distance at t = 0
    ({"intruders.1.position": [10, 5, 35]}, "intruders[1].position", "inside the safety"),
    # discretization
    ({"discretization": "fine"}, "discretization", "expected a mapping"),
    ({"discretization.mesh": "adaptive"}, "discretization.mesh", "must be one of auto, single"),
    ({"discretization.degree": 1}, "discretization.degree", ">= 2"),
    ({"discretization.degree": 8.0}, "discretization.degree", "expected an integer"),
    ({"discretization.degree": True}, "discretization.degree", "expected an integer, got bool"),
    ({"discretization.segment_duration": 0}, "discretization.segment_duration", "> 0"),
    ({"discretization.segment_duration": "2"}, "discretization.segment_duration", "number"),
    ({"discretization.keepout": "sparse"}, "discretization.keepout", "dense, nodes"),
    ({"discretization.samples_per_segment": 0}, "discretization.samples_per_segment", ">= 1"),
    ({"discretization.inputs": "everywhere"}, "discretization.inputs", "bernstein, dense, nodes"),
    ({"attitude_limit": 0.0}, "attitude_limit", "> 0"),
    ({"attitude_limit": 2.0}, "attitude_limit", "pi/2"),
]


@pytest.mark.parametrize(
    ("changes", "field", "reason"),
    ERROR_CASES,
    ids=[f"{i:02d}-{c[1]}" for i, c in enumerate(ERROR_CASES)],
)
def test_invalid_scenario(changes, field, reason):
    with pytest.raises(ScenarioError, match=re.escape(reason)) as info:
        Scenario.from_dict(mutated(changes))
    assert info.value.field == field
    assert str(info.value).startswith(f"{field}: ")


def test_base_is_valid():
    s = Scenario.from_dict(BASE)
    assert s.name == "base"
    assert s.vehicle == Vehicle(1.5, 9.81, 0.25, (3e-3, 3e-3, 6e-3))
    assert s.intruders[1] == Track((200.0, -60.0, 30.0), (0.0, 5.0, 0.0))
    assert all(isinstance(x, float) for x in s.own.position + s.own.velocity)
    assert s.side == ("left", None)
    assert s.input_limits == InputLimits((-1.0, 1.0), (-14.0, 7.0), (-1.0, 1.0))
    assert dict(s.discretization) == BASE["discretization"]
    assert isinstance(s.discretization["degree"], int)


def test_not_a_mapping():
    with pytest.raises(ScenarioError, match="expected a mapping") as info:
        Scenario.from_dict([1, 2, 3])  # type: ignore[arg-type]
    assert info.value.field == "<scenario>"


def test_hovering_own_allowed_for_vertical_and_free():
    for maneuver in ("vertical", "free"):
        s = Scenario.from_dict(
            mutated({"own.velocity": [0, 0, 0], "maneuver": maneuver, "side": "auto"})
        )
        assert s.own.velocity == (0.0, 0.0, 0.0)
        assert s.maneuver == maneuver


def test_side_forms():
    assert Scenario.from_dict(mutated({"side": DELETE})).side == "auto"
    assert Scenario.from_dict(mutated({"side": "right"})).side == "right"
    assert Scenario.from_dict(mutated({"side": ["auto", "right"]})).side == (None, "right")
    vert = Scenario.from_dict(mutated({"maneuver": "vertical", "side": ["down", "up"]}))
    assert vert.side == ("down", "up")
    free = Scenario.from_dict(mutated({"maneuver": "free", "side": [None, "auto"]}))
    assert free.side == (None, None)


def test_edge_values_accepted():
    # separation exactly r at t = 0, limits touching 0, no intruders
    s = Scenario.from_dict(mutated({"intruders.0.position": [20, 0, 30]}))
    assert s.intruders[0].position == (20.0, 0.0, 30.0)
    s = Scenario.from_dict(
        mutated({"input_limits.lateral": [0, 1], "input_limits.vertical": [0, 0]})
    )
    assert s.input_limits.lateral == (0.0, 1.0)
    s = Scenario.from_dict(mutated({"intruders": [], "side": "auto"}))
    assert s.intruders == ()
    assert Scenario.from_dict(mutated({"intruders": [], "side": []})).side == ()


def test_minimal_dict_gets_paper_defaults():
    s = Scenario.from_dict(
        {"own": BASE["own"], "intruders": [], "safety_distance": 25, "horizon": 60}
    )
    assert s.vehicle == Vehicle() == Vehicle(1.2, 9.8, 0.2, (2.353e-3, 2.353e-3, 4.706e-3))
    assert s.input_limits == InputLimits.default(Vehicle())
    assert s.input_limits.lateral == pytest.approx((-1.176, 1.176))
    assert s.input_limits.vertical == pytest.approx((-11.76, 5.88))
    assert s.weights == Weights(10.0, 1.0)
    assert (s.maneuver, s.side, s.name, dict(s.discretization)) == ("lateral", "auto", "", {})


def test_defaults_follow_given_vehicle():
    data = {"own": BASE["own"], "intruders": [], "safety_distance": 25, "horizon": 60}
    s = Scenario.from_dict(
        {**data, "vehicle": {"mass": 2.0}, "input_limits": {"vertical": [-5, 5]}}
    )
    assert s.vehicle == Vehicle(mass=2.0)
    assert s.input_limits.lateral == pytest.approx((-1.96, 1.96))
    assert s.input_limits.along_track == pytest.approx((-1.96, 1.96))
    assert s.input_limits.vertical == (-5.0, 5.0)
    assert Scenario.from_dict({**data, "weights": {"input": 2}}).weights == Weights(10.0, 2.0)


def test_name_keyword_and_key():
    data = mutated({"name": DELETE})
    assert Scenario.from_dict(data, name="kw").name == "kw"
    assert Scenario.from_dict(BASE, name="kw").name == "base"


def test_round_trip():
    for s in [Scenario.from_dict(BASE), load_scenario("simulation1"), load_scenario("blocked_end")]:
        d = s.to_dict()
        assert json.loads(json.dumps(d)) == d
        assert Scenario.from_dict(d) == s
        assert Scenario.from_dict(json.loads(json.dumps(d))) == s


def test_load_json_and_yaml(tmp_path):
    data = mutated({"name": DELETE})
    (tmp_path / "enc.json").write_text(json.dumps(data))
    (tmp_path / "enc.yaml").write_text(yaml.safe_dump(data))
    (tmp_path / "enc2.yml").write_text(yaml.safe_dump(data))
    a = load_scenario(tmp_path / "enc.json")
    b = load_scenario(str(tmp_path / "enc.yaml"))
    c = load_scenario(tmp_path / "enc2.yml")
    assert (a.name, b.name, c.name) == ("enc", "enc", "enc2")
    assert a == b == c.replace(name="enc") == Scenario.from_dict(data, name="enc")


@pytest.mark.parametrize(
    ("filename", "text", "reason"),
    [
        ("bad.json", '{"own": {', "invalid JSON"),
        ("bad.yaml", "own: [1, 2\nhorizon: 3", "invalid YAML"),
        ("empty.yaml", "", "expected a mapping"),
        ("list.json", "[1, 2]", "expected a mapping"),
        ("scenario.txt", "{}", "unsupported file type"),
    ],
)
def test_bad_files(tmp_path, filename, text, reason):
    path = tmp_path / filename
    path.write_text(text)
    with pytest.raises(ScenarioError, match=reason) as info:
        load_scenario(path)
    assert info.value.field in ("<file>", "<scenario>")
    assert filename in str(info.value)


def test_invalid_field_in_file_names_the_file(tmp_path):
    path = tmp_path / "enc.yaml"
    path.write_text(yaml.safe_dump(mutated({"horizon": 0})))
    with pytest.raises(ScenarioError, match=r"horizon: must be > 0.*enc\.yaml") as info:
        load_scenario(path)
    assert info.value.field == "horizon"


def test_yaml_exponent_hint(tmp_path):
    path = tmp_path / "enc.yaml"
    path.write_text(yaml.safe_dump(mutated({"horizon": DELETE})) + "horizon: 6e1\n")
    with pytest.raises(ScenarioError, match="YAML 1.1") as info:
        load_scenario(path)
    assert info.value.field == "horizon"


def test_missing_file(tmp_path):
    for source in (tmp_path / "nope.json", "nope.yaml", "no_such_scenario", tmp_path / "nope"):
        with pytest.raises(ScenarioError, match="no such file") as info:
            load_scenario(source)
        assert info.value.field == "<file>"


def test_unreadable_file(tmp_path):
    path = tmp_path / "dir.json"
    path.mkdir()
    with pytest.raises(ScenarioError, match="cannot read") as info:
        load_scenario(path)
    assert info.value.field == "<file>"


EXPECTED_BUNDLED = [
    "blocked_end",
    "near_head_on",
    "no_conflict",
    "oblique_left",
    "oblique_right",
    "simulation1",
    "two_intruders",
    "vertical_crossing",
]


def test_bundled_list():
    assert bundled_scenarios() == EXPECTED_BUNDLED


@pytest.mark.parametrize("name", EXPECTED_BUNDLED)
def test_bundled_loads(name):
    path = bundled_path(name)
    assert path.is_file() and path.stem == name
    s = load_scenario(name)
    assert s == load_scenario(path)
    assert s.name == name
    raw = yaml.safe_load(path.read_text())  # YAML is a superset of JSON
    assert isinstance(raw.get("description"), str) and raw["description"]


def test_bundled_path_unknown():
    with pytest.raises(ScenarioError, match="simulation1") as info:
        bundled_path("simulation9")
    assert info.value.field == "<file>"


def test_simulation1_values():
    s = load_scenario("simulation1")
    assert s.own == Track((0.0, -90.0, 30.0), (0.0, 3.536, 0.0))
    assert s.intruders == (Track((-120.0, 0.0, 30.0), (3.536, 0.0, 0.0)),)
    assert (s.safety_distance, s.horizon, s.maneuver) == (25.0, 60.0, "lateral")
    assert s.vehicle == Vehicle() and s.weights == Weights()
    assert s.input_limits == InputLimits.default(Vehicle())


def test_bundled_values():
    v = load_scenario("vertical_crossing")
    assert (v.maneuver, v.safety_distance, v.own.position) == ("vertical", 20.0, (0.0, 0.0, 50.0))
    assert load_scenario("oblique_right").intruders[0] == Track(
        (95.0, -123.0, 0.0), (2.0, 4.0, 0.0)
    )
    assert len(load_scenario("two_intruders").intruders) == 2
    b = load_scenario("blocked_end")
    assert b.intruders[0].velocity == (0.0, 0.0, 0.0)
    assert b.own.at(b.horizon) == pytest.approx(b.intruders[0].position)


# -- the constructor and replace() validate like a file ----------------------------------------
SIM1_INTRUDER = {"position": [-120.0, 0.0, 30.0], "velocity": [3.536, 0.0, 0.0]}

API_ERROR_CASES = [
    # (keyword changes, field, reason): each as replace(**changes) and as the constructor's
    ({"safety_distance": -1}, "safety_distance", "> 0"),
    ({"safety_distance": math.nan}, "safety_distance", "finite"),
    ({"safety_distance": "25"}, "safety_distance", "expected a number, got str"),
    ({"horizon": 0}, "horizon", "> 0"),
    ({"horizon": math.inf}, "horizon", "finite"),
    ({"intruders": [{"position": [0, 0, 0]}]}, "intruders[0].velocity", "required"),
    ({"intruders": [{"position": [0, 0], "velocity": [1, 0, 0]}]}, "intruders[0].position",
     "list of 3 numbers, got 2"),
    ({"intruders": [SIM1_INTRUDER, "intruder"]}, "intruders[1]", "expected a mapping"),
    ({"intruders": Track((300, 0, 30), (-5, 0, 0))}, "intruders", "expected a list"),
    ({"intruders": [Track((0, -80, 30), (1, 0, 0))]}, "intruders[0].position", "inside the safety"),
    ({"intruders": [Track((300, 0, 30), (math.nan, 0, 0))]}, "intruders[0].velocity[0]", "finite"),
    ({"own": {"position": [0, -90, 30]}}, "own.velocity", "required"),
    ({"own": Track((0, -90, 30), (0, 0, 1))}, "own.velocity", "zero horizontal speed"),
    ({"own": None}, "own", "expected a mapping"),
    ({"vehicle": Vehicle(mass=-1.0)}, "vehicle.mass", "> 0"),
    ({"vehicle": {"mass": 1.0, "colour": "red"}}, "vehicle.colour", "unknown key"),
    ({"input_limits": InputLimits((1, 2), (-1, 1), (-1, 1))}, "input_limits.lateral", "contain 0"),
    ({"weights": {"input": 0}}, "weights.input", "> 0"),
    ({"weights": Weights(deviation=math.nan)}, "weights.deviation", "finite"),
    ({"maneuver": "sideways"}, "maneuver", "must be one of"),
    ({"side": "up"}, "side", "maneuver lateral allows side"),
    ({"side": ["left", "right"]}, "side", "one entry per intruder (1), got 2"),
    ({"discretization": {"degree": 1}}, "discretization.degree", ">= 2"),
    ({"attitude_limit": 2.0}, "attitude_limit", "pi/2"),
    ({"name": 3}, "name", "expected a string"),
]


@pytest.mark.parametrize("how", ["replace", "constructor"])
@pytest.mark.parametrize(
    ("changes", "field", "reason"),
    API_ERROR_CASES,
    ids=[f"{i:02d}-{c[1]}" for i, c in enumerate(API_ERROR_CASES)],
)
def test_invalid_api_input(how, changes, field, reason):
    sim1 = load_scenario("simulation1")
    with pytest.raises(ScenarioError, match=f"^{re.escape(field)}: .*{re.escape(reason)}") as info:
        if how == "replace":
            sim1.replace(**changes)
        else:
            kw = {"own": sim1.own, "intruders": sim1.intruders, "safety_distance": 25.0,
                  "horizon": 60.0}
            Scenario(**{**kw, **changes})
    assert info.value.field == field


def test_api_accepts_the_file_forms():
    sim1 = load_scenario("simulation1")
    plain = sim1.replace(intruders=[SIM1_INTRUDER], own={"position": [0, -90, 30],
                                                         "velocity": [0, 3.536, 0]})
    assert plain == sim1
    assert isinstance(plain.intruders, tuple) and isinstance(plain.intruders[0], Track)
    # numpy arrays, tuples and generators where a file has lists; values become floats
    import numpy as np

    arrays = sim1.replace(intruders=(Track(np.array([-120, 0, 30]), np.array([3.536, 0, 0])),))
    assert arrays == sim1 and arrays.intruders[0].position == (-120.0, 0.0, 30.0)
    assert sim1.replace(intruders=(t for t in sim1.intruders)) == sim1
    built = Scenario(own=Track((0, -90, 30), (0, 3.536, 0)), intruders=[SIM1_INTRUDER],
                     safety_distance=25, horizon=60, vehicle={"mass": 2.0}, weights={"input": 2})
    assert built.vehicle == Vehicle(mass=2.0) and built.weights == Weights(10.0, 2.0)
    # omitted limits are the given vehicle's defaults, as in a file
    assert built.input_limits == InputLimits.default(Vehicle(mass=2.0))
    assert built.to_dict() == Scenario.from_dict(built.to_dict()).to_dict()


def test_replace_keeps_every_field():
    # a scenario using every key, and every field changed one at a time: nothing is dropped or
    # reset to a default on the way through the validation
    import dataclasses

    full = Scenario.from_dict(mutated({"attitude_limit": 0.3}))
    assert full.replace() == full and Scenario(**{f.name: getattr(full, f.name)
                                                   for f in dataclasses.fields(full)}) == full
    assert full.replace(horizon=61.0).horizon == 61.0
    assert full.replace(name="other").name == "other"
    assert full.replace(attitude_limit=None).attitude_limit is None
    assert full.replace(input_limits=None).input_limits == InputLimits.default(full.vehicle)
