"""Fleets (issue 14): maneuvering intruders' keep-outs, fleet files, prioritized planning,
exports.

References are computed here from definitions, independently of the code under test: the
keep-out from ``|d e_k - q(t)| >= r`` on the intruder's interpolated positions, separations
from the plans' own polynomials on dense grids, the Crazyswarm CSV from its documented layout
(increasing powers of the time since each piece's start).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from helpers import run_cli, strict_json

from cvxavoid.convex.bounds import side_bounds
from cvxavoid.encounter.geometry import (
    KeepOut,
    PathKeepOut,
    RelativePath,
    keepout,
    relative_tracks,
    route_frame,
)
from cvxavoid.encounter.paths import SampledPath
from cvxavoid.exceptions import ScenarioError
from cvxavoid.fleet import Fleet, load_fleet, plan_fleet
from cvxavoid.fleet.export import read_csv, read_polynomial, write_csv, write_polynomial
from cvxavoid.scenario import Scenario, Track

R, T = 20.0, 60.0
OWN = Track((0.0, 0.0, 30.0), (10.0, 0.0, 0.0))


def weaving_path() -> SampledPath:
    """A slowly overtaking intruder that weaves in altitude and laterally: a long window on
    which the curved centre, not the half-width, makes the chord error."""
    t = np.linspace(0.0, T, 241)
    x = -30.0 + 10.5 * t
    y = 6.0 * np.sin(0.4 * t)
    z = 30.0 + 8.0 * np.sin(0.3 * t)
    pos = np.stack([x, y, z], axis=1)
    vel = np.stack([10.5 + 0 * t, 2.4 * np.cos(0.4 * t), 2.4 * np.cos(0.3 * t)], axis=1)
    return SampledPath(t, pos, vel)


def _flown(u, plan, t: np.ndarray) -> np.ndarray:
    """World positions of a fleet UAV at fleet times ``t`` from the definition: each piece's
    own polynomials on its window ``[offset, offset + horizon]``, the straight route
    elsewhere."""
    p = np.asarray(u.start) + (t - u.departure)[:, None] * u.velocity
    for offset, result in plan.pieces:
        s = t - offset
        m = (s >= 0) & (s <= result.scenario.horizon)
        p[m] = result.position_at(s[m])
    return p


def _definition(path: SampledPath, axis: int, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre and half-width from the definition, on the path's interpolated positions."""
    sc = Scenario(own=OWN, intruders=(), safety_distance=R, horizon=T)
    fr = route_frame(sc)
    q = (path.at(t) - fr.route(t)) @ fr.axes.T
    others = [i for i in range(3) if i != axis]
    s2 = np.sum(q[:, others] ** 2, axis=1)
    return q[:, axis], np.sqrt(np.maximum(R**2 - s2, 0.0))


@pytest.mark.parametrize("axis", [1, 2])
@pytest.mark.parametrize("sign", [1, -1])
def test_curved_keepout_bound_holds_between_samples(axis, sign, monkeypatch):
    """The chord of the sampled bounds clears the true keep-out everywhere (brute force on a
    fine grid); without the centre's chord-error term it does not (the term is needed)."""
    path = weaving_path()
    sc = Scenario(own=OWN, intruders=(path,), safety_distance=R, horizon=T)
    ko = keepout(relative_tracks(sc)[0], 0, axis, R, T)
    assert isinstance(ko, PathKeepOut)
    fine = np.linspace(0.0, T, 60001)
    c, rho = _definition(path, axis, fine)
    inside = rho > 0
    assert ko.t_in <= fine[inside].min() + 1e-9 and fine[inside].max() <= ko.t_out + 1e-9
    t = np.arange(0.0, T + 1e-9, 0.5)  # coarse samples: chord errors are large

    def worst(bounds_fn):
        lo, hi = bounds_fn()
        b = lo if sign > 0 else hi
        chord = np.interp(fine, t, b)  # the worst deviation: on its bounds at every sample
        return float(np.min(sign * (chord - c)[inside] - rho[inside]))  # >= 0: it keeps out

    assert worst(lambda: side_bounds([ko], {0: sign}, t, 1e4)) >= -1e-9
    monkeypatch.setattr(PathKeepOut, "center_chord_error", KeepOut.center_chord_error)
    assert worst(lambda: side_bounds([ko], {0: sign}, t, 1e4)) < -1e-3


def test_straight_path_gives_the_closed_form_keepout():
    """A straight SampledPath has the window, centre and half-width of the straight Track."""
    intr = Track((500.0, 5.0, 32.0), (-8.0, 0.0, 0.0))
    path = SampledPath.straight(intr.position, intr.velocity, -1.0, T + 1.0)
    a, b = (keepout(relative_tracks(Scenario(own=OWN, intruders=(x,), safety_distance=R, horizon=T))[0],
                    0, 2, R, T) for x in (intr, path))
    assert abs(a.t_in - b.t_in) < 1e-9 and abs(a.t_out - b.t_out) < 1e-9
    t = np.linspace(a.t_in, a.t_out, 101)
    np.testing.assert_allclose(b.center(t), a.center(t), atol=1e-9)
    np.testing.assert_allclose(b.half_width(t), a.half_width(t), atol=1e-6)
    assert np.all(b.center_chord_error(t) == 0.0)


def test_absent_intruder_has_no_keepout():
    """Outside its span the intruder is not in the airspace: no window there."""
    path = SampledPath.straight((300.0, 0.0, 30.0), (0.0, 0.0, 0.0), 40.0, 50.0)  # hovers on the route
    rel = RelativePath(path, route_frame(Scenario(own=OWN, intruders=(), safety_distance=R, horizon=T)))
    assert keepout(rel, 0, 2, R, T) is None  # the own UAV passes x = 300 m at t = 30 s, before it appears
    assert np.isinf(rel.at(np.array([10.0]))).all()


# ------------------------------------------------------------------------------ Simulation III
@pytest.fixture(scope="module")
def sim3():
    return plan_fleet(load_fleet("simulation3"))


def test_simulation3_pairs_keep_r_and_only_lower_priority_uavs_maneuver(sim3):
    """Every pair >= its r = r_n |v_r| over continuous time (dense grid on the plans' own
    polynomials, here); UAV1 (highest priority) and UAV3 keep their routes; the pairs the paper
    calls conflicts (1&2, 1&4) are the ones resolved, by UAV2 and UAV4."""
    fleet = sim3.fleet
    status = {u.name: u.status for u in sim3.uavs}
    assert status == {"UAV1": "unchanged", "UAV2": "optimal", "UAV3": "unchanged", "UAV4": "optimal"}
    assert sim3.verified and not sim3.conflicts
    assert sim3.plan("UAV2").intruders == ["UAV1"]
    assert sim3.plan("UAV2").maneuver == "vertical" and sim3.plan("UAV2").result.ok

    def pos(k, t):
        return _flown(fleet.uavs[k], sim3.uavs[k], t)

    worst = math.inf
    for i in range(4):
        for j in range(i + 1, 4):
            a, b = fleet.uavs[i], fleet.uavs[j]
            t = np.linspace(max(a.departure, b.departure), min(a.arrival, b.arrival), 40001)
            d = np.linalg.norm(pos(i, t) - pos(j, t), axis=1)
            r = 5.0 * np.linalg.norm(a.velocity - b.velocity)
            assert d.min() >= r * (1 - 1e-4), (a.name, b.name, d.min(), r)
            worst = min(worst, d.min() / r)
            if (i, j) in [(0, 1), (0, 3)]:  # the straight routes did lose separation
                pa = np.asarray(a.start) + (t - a.departure)[:, None] * a.velocity
                pb = np.asarray(b.start) + (t - b.departure)[:, None] * b.velocity
                assert np.min(np.linalg.norm(pa - pb, axis=1)) < r
    assert sim3.min_separation == pytest.approx(worst, abs=1e-4)


def test_csv_round_trip_and_polynomial_export(sim3, tmp_path):
    """CSV rows reproduce the plan within 1e-6 m at their times; the polynomial export, evaluated
    here from its documented layout, stays within its tolerance over the whole flight."""
    fleet = sim3.fleet
    k = 1  # UAV2, maneuvered
    u, plan = fleet.uavs[k], sim3.uavs[k]
    write_csv(tmp_path / "a.csv", u, plan, dt=0.25)
    rows = read_csv(tmp_path / "a.csv")
    assert rows[0, 0] == u.departure and rows[-1, 0] == pytest.approx(u.arrival, abs=1e-12)
    ref = _flown(u, plan, rows[:, 0])
    assert np.max(np.abs(rows[:, 1:4] - ref)) <= 1e-6
    # velocities: the route's plus the plan's vertical-rate state (d' of the vertical channel)
    s = rows[:, 0] - plan.offset
    inside = (s >= 0) & (s <= plan.result.scenario.horizon)
    assert inside.sum() > 10
    vz = np.where(inside, plan.result.trajectories[2].states_at(np.clip(s, 0, None))[:, 1], 0.0)
    np.testing.assert_allclose(rows[:, 4:7], np.c_[np.tile(u.velocity[:2], (len(rows), 1)), vz], atol=1e-9)
    tol = 1e-3
    err = write_polynomial(tmp_path / "a.poly.csv", u, plan, tol)
    pieces = read_polynomial(tmp_path / "a.poly.csv")
    assert err <= tol and pieces.shape[1] == 33
    assert sum(pieces[:, 0]) == pytest.approx(u.duration, rel=1e-12)
    t = np.linspace(0.0, u.duration, 20001)
    starts = np.r_[0.0, np.cumsum(pieces[:, 0])]
    out = np.zeros((len(t), 3))
    for m, s in enumerate(t):
        i = min(int(np.searchsorted(starts, s, side="right")) - 1, len(pieces) - 1)
        tau = s - starts[i]
        for a in range(3):
            out[m, a] = sum(pieces[i, 1 + 8 * a + p] * tau**p for p in range(8))
    assert np.max(np.linalg.norm(out - _flown(u, plan, u.departure + t), axis=1)) <= tol
    # a straight route is one exact piece
    err0 = write_polynomial(tmp_path / "b.poly.csv", fleet.uavs[0], sim3.uavs[0])
    p0 = read_polynomial(tmp_path / "b.poly.csv")
    assert err0 == 0.0 and len(p0) == 1


# ------------------------------------------------------------------------------ bad fleets
def _uav(name, start, end=(100.0, 0.0, 0.0), **kw):
    return {"name": name, "start": list(start), "end": list(end), "speed": 5.0} | kw


GOOD = {"safety_distance": 10.0, "uavs": [_uav("A", (0, 0, 0)), _uav("B", (0, 50, 0), (100, 50, 0))]}


@pytest.mark.parametrize(
    "change, field, match",
    [
        ({"uavs": [_uav("A", (0, 0, 0)), _uav("A", (0, 50, 0))]}, r"uavs\[1\] \(A\)\.name",
         "duplicate name 'A'"),
        ({"uavs": [_uav("A", (0, 0, 0)), _uav("B", (0, 5, 0))]}, r"uavs\[1\] \(B\)\.start",
         "inside the safety distance of 'A'"),
        ({"uavs": [_uav("A", (0, 0, 0), colour="red")]}, r"uavs\[0\] \(A\)\.colour", "unknown key"),
        ({"wind": 3}, r"^wind", "unknown key"),
        ({"uavs": [{"name": "A", "start": [0, 0, 0], "end": [1, 0, 0]}]}, r"uavs\[0\] \(A\)\.speed",
         "required key is missing"),
        ({"uavs": [_uav("A", (0, 0, 0), (0, 0, 0))]}, r"uavs\[0\] \(A\)\.end", "equals start"),
        ({"uavs": [_uav("A", (0, 0, 0), speed=-1)]}, r"uavs\[0\] \(A\)\.speed", "must be > 0"),
        ({"normalized_safety": 5.0}, "safety_distance", "exactly one"),
        ({"maneuver": "free"}, "maneuver", "one-sided"),
        ({"uavs": []}, "uavs", "at least one"),
        ({"weights": {"deviation": 0}}, r"weights\.deviation", "must be > 0"),
    ],
)
def test_bad_fleets(change, field, match):
    with pytest.raises(ScenarioError, match=match) as e:
        Fleet.from_dict(GOOD | change)
    assert __import__("re").search(field, e.value.field), e.value.field


def test_later_departure_inside_a_flying_uav_is_refused_but_after_it_is_fine():
    """B departs where A is at that moment (inside r); B departing after A has landed is fine."""
    a = _uav("A", (0, 0, 0))  # 20 s flight
    sd = {"safety_distance": 10.0}
    with pytest.raises(ScenarioError, match="departs at t = 10 s inside"):
        Fleet.from_dict(sd | {"uavs": [a, _uav("B", (50, 0, 0), (50, 99, 0), departure=10)]})
    Fleet.from_dict(sd | {"uavs": [a, _uav("B", (50, 0, 0), (50, 99, 0), departure=25)]})


# ------------------------------------------------------------------------------ CLI
def test_cli_fleet_json_and_outputs(capsys, tmp_path):
    code, out, err = run_cli(capsys, "fleet", "simulation3", "--json", "--out", str(tmp_path), "--dt", "0.5")
    assert code == 0, err
    data = strict_json(out)
    assert [u["status"] for u in data["uavs"]] == ["unchanged", "optimal", "unchanged", "optimal"]
    assert [u["source"] for u in data["uavs"]] == [None, "qp", None, "qp"]
    assert data["verified"] is True and data["min_separation"] >= 1 - 1e-4
    assert {p.name for p in tmp_path.iterdir()} >= {"UAV1.csv", "UAV4.csv", "UAV2.poly.csv", "fleet.json"}
    assert json.loads((tmp_path / "fleet.json").read_text())["verified"] is True


@pytest.mark.parametrize(
    "args, match",
    [
        (["fleet", "nonexistent_fleet.yaml"], "cvxavoid: error: nonexistent_fleet.yaml: no such file"),
        (["fleet", "simulation3", "--out", __file__], "cvxavoid: error: --out"),
        (["fleet", "simulation3", "--dt", "0"], "--dt: expected a number > 0"),
        (["fleet", "simulation3", "--workers", "0"], "--workers: expected an integer >= 1"),
        (["fleet", "simulation3", "--library", "no_such_library"],
         "cvxavoid: error: no_such_library: not a library directory"),
    ],
)
def test_cli_fleet_errors_exit_2(capsys, args, match):
    code, out, err = run_cli(capsys, *args)
    assert code == 2 and match in err and not out
    assert len(err.strip().splitlines()) == 1, err


def test_cli_bad_fleet_names_the_uav(capsys, tmp_path):
    f = tmp_path / "bad.json"
    f.write_text(json.dumps({"safety_distance": 10.0, "uavs": [_uav("A", (0, 0, 0)), _uav("A", (0, 50, 0))]}))
    code, out, err = run_cli(capsys, "fleet", str(f))
    assert code == 2 and "uavs[1] (A).name" in err


def test_lower_priority_uav_avoids_the_maneuvered_trajectory():
    """C crosses B's *maneuvered* trajectory where B's straight route is clear of it: C is
    planned against the real (curved) trajectory, and keeps r from it over continuous time."""
    ab = {"safety_distance": 20.0, "maneuver": "vertical",
          "uavs": [_uav("A", (0, 0, 50), (200, 0, 50)) | {"speed": 10.0},
                   _uav("B", (200, 3, 50), (0, 3, 50)) | {"speed": 10.0}]}
    first = plan_fleet(Fleet.from_dict(ab))
    b = first.plan("B")
    assert b.maneuvered and first.plan("A").status == "unchanged"
    t = np.linspace(0.0, b.result.scenario.horizon, 2001)
    dev = b.result.deviation_at(t)
    tm = b.offset + float(t[np.argmax(np.abs(dev[:, 2]))])  # fleet time
    up = np.sign(dev[np.argmax(np.abs(dev[:, 2])), 2])
    pm = b.result.position_at(np.array([tm - b.offset]))[0] + np.array([0.0, 0.0, 5.0 * up])  # 5 m beyond B
    assert abs(pm[2] - 50.0) > 20.0  # C's route is more than r from B's (and A's) straight route
    vc = np.array([0.0, 8.0, 0.0])
    c = {"name": "C", "start": (pm - 12.0 * vc).tolist(), "end": (pm + 12.0 * vc).tolist(), "speed": 8.0,
         "departure": tm - 12.0}
    res = plan_fleet(Fleet.from_dict(ab | {"uavs": ab["uavs"] + [c]}))
    pc = res.plan("C")
    assert pc.status == "optimal" and pc.maneuvered and "B" in pc.intruders
    assert res.verified
    # independent check on the plans' own polynomials
    s = np.linspace(max(tm - 12.0, 0.0), min(tm + 12.0, 20.0), 20001)
    pb = _flown(res.fleet.uavs[1], res.plan("B"), s)
    pcs = _flown(res.fleet.uavs[2], pc, s)
    assert np.min(np.linalg.norm(pb - pcs, axis=1)) >= 20.0 * (1 - 1e-4)


@pytest.mark.slow
def test_fleet_figures_and_animation(sim3, tmp_path):
    """Figs. 13/15/16 in one figure and the GIF are written (atomically, valid file headers)."""
    from cvxavoid.plotting import animate_fleet, plot_fleet

    fig = plot_fleet(sim3, tmp_path / "f.png")
    assert len(fig.axes) == 3 and (tmp_path / "f.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    animate_fleet(sim3, tmp_path / "f.gif", frames=4)
    assert (tmp_path / "f.gif").read_bytes()[:6] in (b"GIF89a", b"GIF87a")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.gif", "f.png"]  # no temporary left


@pytest.mark.slow
def test_worker_processes_give_the_same_plans(sim3):
    """Jobs go to worker processes and back (pickled; the scenario restored): same statuses,
    costs and verification as planning in this process.

    Costs agree to the fast path's certificate, not bit for bit: a worker's class planner warm-
    starts each side pattern from the first piece that worker solved with it (its active set
    and candidate rows), so it reaches the same QP's certified optimum along another path. Two
    certified points differ in cost by about the certificate's tolerances (duality gap
    ``GAP_RTOL`` = 1e-8 relative; measured 5.5e-9 on UAV4); 1e-7 leaves room for that and
    still catches a different plan (another side, mesh or piece changes the cost by > 1e-4)."""
    res = plan_fleet(sim3.fleet, workers=2)
    assert res.executor == "processes x2"
    assert [u.status for u in res.uavs] == [u.status for u in sim3.uavs]
    assert [u.cost for u in res.uavs] == pytest.approx([u.cost for u in sim3.uavs], rel=1e-7)
    assert res.verified and res.plan("UAV2").result.scenario is not None


def test_path_intruder_file_form_round_trip():
    """A path is an intruder kind of the data model: its file form ``{t, position, velocity,
    margin}`` loads to the same SampledPath, and ``to_dict`` gives that form back."""
    path = weaving_path()
    path = SampledPath(path.t, path.position, path.velocity, margin=0.25)
    sc = Scenario(own=OWN, intruders=(path, Track((500.0, 0.0, 30.0), (-10.0, 0.0, 0.0))),
                  safety_distance=R, horizon=T)
    data = json.loads(json.dumps(sc.to_dict()))
    assert set(data["intruders"][0]) == {"t", "position", "velocity", "margin"}
    back = Scenario.from_dict(data)
    got = back.intruders[0]
    assert isinstance(got, SampledPath) and got.margin == 0.25
    for name in ("t", "position", "velocity"):
        np.testing.assert_array_equal(getattr(got, name), getattr(path, name))
    assert back.intruders[1] == sc.intruders[1]


@pytest.mark.parametrize(
    "change, match",
    [
        ({"normalized_safety": 5.0}, "needs straight intruders"),
        ({"intruders": [{"t": [0.0, 1.0], "position": [[99, 0, 30], [100, 0, 30]],
                         "velocity": [[1, 0, 0], [1, 0, 0]], "margin": -1.0}]},
         r"intruders\[0\]\.margin: must be >= 0"),
        ({"intruders": [{"t": [1.0, 0.0], "position": [[99, 0, 30], [100, 0, 30]],
                         "velocity": [[1, 0, 0], [1, 0, 0]]}]},
         r"intruders\[0\]: SampledPath: t must be strictly increasing"),
        ({"intruders": [{"t": [0.0, 1.0], "position": [[5, 0, 30], [6, 0, 30]],
                         "velocity": [[1, 0, 0], [1, 0, 0]], "speed": 1}]},
         r"intruders\[0\]\.speed: unknown key 'speed'; allowed: t, position, velocity, margin"),
        ({"intruders": [{"t": [0.0, 1.0], "position": [[5, 0, 30], [6, 0, 30]],
                         "velocity": [[1, 0, 0], [1, 0, 0]]}]},
         r"intruders\[0\]\.position: already inside the safety distance at t = 0 \(5 m"),
        ({"intruders": [SampledPath.straight((5.0, 0.0, 30.0), (0.0, 0.0, 0.0), 0.0, 10.0)]},
         r"already inside the safety distance at t = 0 \(5 m"),
    ],
)
def test_scenario_with_intruder_paths_refusals(change, match):
    """A scenario takes intruder paths through the API; the loader's checks still apply."""
    data = {"own": {"position": [0, 0, 30], "velocity": [10, 0, 0]}, "horizon": T,
            "intruders": [weaving_path()]}
    if "normalized_safety" not in change:
        data["safety_distance"] = R
    with pytest.raises(ScenarioError, match=match):
        Scenario.from_dict(data | change)
    # absent at t = 0 (departs later): no gap to check
    late = SampledPath.straight((5.0, 0.0, 30.0), (0.0, 0.0, 0.0), 1.0, 10.0)
    assert Scenario.from_dict(data | {"safety_distance": R, "intruders": [late]}).intruders[0] is late


def test_each_pair_keeps_its_own_radius_lateral_simulation3():
    """Lateral Simulation III: UAV4 plans against UAV1, UAV2, UAV3 with three different r (the
    scenario's r is the smallest, the others ride on the path margins); every pair keeps its
    own r to the planner's re-sampling tolerance (1e-5), not just the verification's (1e-4).
    (Before the per-pair re-plan, UAV3 & UAV4 came to 0.999916 r.)"""
    import yaml

    from cvxavoid.fleet.model import bundled_fleets

    data = yaml.safe_load(bundled_fleets()["simulation3"].read_text()) | {"maneuver": "lateral"}
    res = plan_fleet(Fleet.from_dict(data))
    assert res.verified and [u.status for u in res.uavs] == ["unchanged", "optimal", "unchanged", "optimal"]
    assert res.min_separation >= 1 - 1e-5


# ------------------------------------------------------------------------- library first
@pytest.fixture(scope="module")
def small_library(tmp_path_factory):
    """A small Simulation II library (the fleet's default vehicle, limits and weights, r_n = 5):
    2 relative speeds x 3 half-windows."""
    from cvxavoid.library import LibrarySpec, build_library

    root = tmp_path_factory.mktemp("lib") / "small"
    build_library(LibrarySpec.from_dict({"name": "small", "speeds": [3.0, 8.0],
                                         "half_windows": [0.0, 2.5, 5.0]}), root, progress=False)
    return root


@pytest.mark.slow
def test_library_first_simulation3(sim3, small_library):
    """With a library, UAV2 and UAV4 (each meeting only UAV1, on its route) take library plans;
    every pair keeps its r over continuous time (checked here on the library's own ZOH
    trajectories); a library plan costs no less than the certified QP optimum of the same
    encounter (sim3's, over the same one-sided vertical maneuvers) and, on this coarse grid,
    at most 10 % more."""
    res = plan_fleet(sim3.fleet, library=small_library)
    fleet = res.fleet
    assert [u.source for u in res.uavs] == [None, "library", None, "library"]
    assert res.verified and not res.conflicts
    for name in ("UAV2", "UAV4"):
        lib, qp = res.plan(name), sim3.plan(name)
        assert lib.result.source == "library" and lib.message.startswith("library: interpolated")
        assert qp.cost * (1 - 1e-6) <= lib.cost <= 1.10 * qp.cost
    for i in range(4):
        for j in range(i + 1, 4):
            a, b = fleet.uavs[i], fleet.uavs[j]
            t = np.linspace(max(a.departure, b.departure), min(a.arrival, b.arrival), 40001)
            d = np.linalg.norm(_flown(a, res.uavs[i], t) - _flown(b, res.uavs[j], t), axis=1)
            assert d.min() >= fleet.pair_radius(i, j) * (1 - 1e-4), (a.name, b.name)


@pytest.mark.slow
def test_library_refuses_a_fixed_radius_and_the_qp_plans(small_library):
    """r fixed in metres is outside a library built for r = r_n |v_r|: the query is refused,
    the reason is reported, and the UAV is planned by the QP."""
    fleet = Fleet.from_dict({"safety_distance": 20.0, "maneuver": "vertical",
                             "uavs": [_uav("A", (0, 0, 50), (200, 0, 50)) | {"speed": 10.0},
                                      _uav("B", (200, 3, 50), (0, 3, 50)) | {"speed": 10.0}]})
    b = plan_fleet(fleet, library=small_library).plan("B")
    assert b.status == "optimal" and b.source == "qp"
    assert "library:" in b.message and "r / |v_r| differs from the library's r_n" in b.message
    assert "r / |v_r| differs from the library's r_n" in b.library_refusal


def test_two_conflicts_far_apart_are_two_pieces_with_the_route_between():
    """A UAV crossing two higher-priority UAVs 60 s apart maneuvers in two pieces (each a local
    window around one keep-out), flies its straight route exactly in between, and every pair
    keeps r (checked here on the pieces' own polynomials)."""
    fleet = Fleet.from_dict({"safety_distance": 15.0, "maneuver": "vertical", "uavs": [
        _uav("B", (200, -150, 50), (200, 150, 50), speed=10.0, departure=5.0, priority=1),
        _uav("C", (800, -150, 50), (800, 150, 50), speed=10.0, departure=65.0, priority=2),
        _uav("A", (0, 0, 50), (1000, 0, 50), speed=10.0, priority=3)]})
    res = plan_fleet(fleet)
    a = res.plan("A")
    assert res.verified and a.status == "optimal" and a.maneuvered
    assert len(a.pieces) == 2
    (o1, r1), (o2, r2) = a.pieces
    assert o1 < 20.0 < o1 + r1.scenario.horizon < 50.0 < o2 < 80.0 < o2 + r2.scenario.horizon
    assert a.cost == pytest.approx(r1.cost + r2.cost, rel=1e-12)
    u = fleet.uavs[2]
    t = np.linspace(o1 + r1.scenario.horizon, o2, 101)
    np.testing.assert_array_equal(_flown(u, a, t), np.asarray(u.start) + t[:, None] * u.velocity)
    for k in (0, 1):
        b = fleet.uavs[k]
        t = np.linspace(b.departure, b.arrival, 20001)
        d = np.linalg.norm(_flown(u, a, t) - _flown(b, res.uavs[k], t), axis=1)
        assert d.min() >= 15.0 * (1 - 1e-4)


def test_free_maneuver_refuses_an_intruder_path():
    """SCP keeps straight intruders only (closed-form keep-out regions, one r): a path is
    refused with the field named, before any start is solved."""
    from cvxavoid import plan
    from cvxavoid.exceptions import ProblemError

    sc = Scenario(own=OWN, intruders=(weaving_path(),), safety_distance=R, horizon=T, maneuver="free")
    match = r"intruders\[0\]: a free maneuver \(SCP\) takes straight intruders only"
    with pytest.raises(ProblemError, match=match):
        plan(sc)
