"""The offline trajectory library (issue 13): what it spans, build, resume, queries.

The invariance claims of :mod:`cvxavoid.library.spec` are checked on fresh certified solves
(``cvxavoid.plan``), not on the library; the library's plans are checked here by a dense
evaluation against the world intruder track, not by the result's own flag.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import run_cli, strict_json

from cvxavoid import plan
from cvxavoid.exceptions import ScenarioError
from cvxavoid.library import Library, LibraryError, LibrarySpec, build_library, library_info
from cvxavoid.library.point import solve_point
from cvxavoid.library.spec import grid_scenario, normalized_encounter, random_encounter
from cvxavoid.library.store import read_library
from cvxavoid.scenario import Track, Vehicle, load_scenario

ROOT = Path(__file__).resolve().parents[1]
#: A tiny grid: 2 speeds x 5 half-windows (8 solved points), built once per module.
TINY = {"name": "tiny", "speeds": [3.0, 8.0], "half_windows": [0.0, 1.25, 2.5, 3.75, 5.0]}


def _spec() -> LibrarySpec:
    return LibrarySpec.from_dict(TINY)


@pytest.fixture(scope="module")
def tiny_library(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("lib") / "tiny"
    build_library(_spec(), root, workers=2, progress=False)
    return root


def _dense_separation(res, sc) -> float:
    """Own check: min separation / r on a dense grid, world frame, actual intruder."""
    t = np.linspace(0.0, sc.horizon, 40001)
    p = res.position_at(t)
    return float(np.min(np.linalg.norm(p - sc.intruders[0].at(t), axis=1)) / sc.safety_distance)


def _up(res, t) -> np.ndarray:
    return res.deviation_at(t)[:, 2]


# ------------------------------------------------------------------ what the library spans
SPEC = _spec()


def test_length_scaling_with_inactive_limits_and_own_motion_do_not_matter():
    """r = r_n |v_r|, limits inactive (|v_r| = 1 and 3): d_3(t) = 3 d_1(t), J_3 = 9 J_1; own
    speed and heading do not enter (1e-6 relative)."""
    a = plan(normalized_encounter(SPEC, 1.0, 10.0, math.radians(5.0), own_speed=2.0))
    b = plan(normalized_encounter(SPEC, 3.0, 10.0, math.radians(5.0), own_speed=7.0,
                                  heading=2.0, bearing=0.7))
    t = np.linspace(0.0, a.scenario.horizon, 4001)
    da, db = _up(a, t), _up(b, t)
    assert np.max(np.abs(db - 3.0 * da)) <= 1e-6 * np.max(np.abs(db))
    assert b.cost / 9.0 == pytest.approx(a.cost, rel=1e-6)


def test_invariance_breaks_where_limits_bind_or_r_is_fixed():
    """At |v_r| = 8 the thrust limits bind: the normalized cost differs from |v_r| = 3; with r
    fixed in metres (25 m at both speeds) the normalized problems differ even more."""
    c3 = plan(normalized_encounter(SPEC, 3.0, 10.0, 0.0))
    c8 = plan(normalized_encounter(SPEC, 8.0, 10.0, 0.0))
    assert np.min(c8.control) == pytest.approx(SPEC.input_limits.vertical[0], rel=1e-2)
    assert c8.cost / 64 > c3.cost / 9 * (1 + 1e-3)
    f3 = plan(normalized_encounter(SPEC, 3.0, 10.0, 0.0).replace(safety_distance=25.0))
    f8 = plan(normalized_encounter(SPEC, 8.0, 10.0, 0.0).replace(safety_distance=25.0))
    assert abs(f8.cost / 64 - f3.cost / 9) > 0.5 * f3.cost / 9


def test_theorem1_time_symmetry_and_mirror_in_alpha():
    """Over a horizon symmetric about the closest approach the optimum is symmetric in time;
    alpha and -alpha give the same trajectory (1e-6 relative)."""
    a = plan(normalized_encounter(SPEC, 5.0, 12.0, math.radians(8.0)))
    m = plan(normalized_encounter(SPEC, 5.0, 12.0, math.radians(-8.0)))
    tc = a.scenario.horizon / 2
    tau = np.linspace(0.0, tc, 2001)
    d_plus, d_minus = _up(a, tc + tau), _up(a, tc - tau)
    scale = np.max(np.abs(d_plus))
    assert np.max(np.abs(d_plus - d_minus)) <= 1e-6 * scale
    t = np.linspace(0.0, 2 * tc, 4001)
    assert np.max(np.abs(_up(a, t) - _up(m, t))) <= 1e-6 * scale
    assert a.side == m.side


def test_distance_beyond_the_decay_only_adds_route():
    """Head-on, |v_r| = 1 (DESIGN.md: 846 for D_n 8..15, 870 at 5.5; this mesh 845.0 and 866.8, the
    fine-grid reference 866.65 at 5.5): D_n matters only close to
    r_n -- the reason the library stores one margin and extends with straight route."""
    costs = {dn: plan(normalized_encounter(SPEC, 1.0, dn, 0.0)).cost for dn in (5.5, 8.0, 15.0)}
    assert costs[8.0] == pytest.approx(costs[15.0], rel=1e-4)
    assert costs[5.5] > costs[15.0] * 1.02
    # and the library's stored margin (2.75 s) is already past it
    g = plan(grid_scenario(SPEC, 1.0, 5.0, 5.0 + SPEC.margin))
    assert g.cost == pytest.approx(costs[15.0], rel=1e-3)  # different meshes: ~3e-4 apart


def test_interpolation_cuts_the_keepout_and_scaling_restores_it():
    """The issue's example: the average of the b = 0 and b = 10 m optima of vertical_crossing
    passes at 19.30 m of an intruder at b = 5 m (r = 20 m); a factor of ~1.097 restores r."""
    base = load_scenario("vertical_crossing")
    intr = base.intruders[0]

    # the miss distance b, at the same time of closest approach: shift the intruder across the
    # relative velocity (-5, 5, 0) m/s
    n = np.array([1.0, 1.0, 0.0]) / math.sqrt(2.0)

    def shifted(b):
        return base.replace(intruders=(Track(tuple(np.add(intr.position, b * n).tolist()),
                                             intr.velocity),))

    t = np.linspace(0.0, base.horizon, 60001)
    avg = 0.5 * (plan(shifted(0.0)).deviation_at(t) + plan(shifted(10.0)).deviation_at(t))
    mid = shifted(5.0)
    from cvxavoid.encounter.geometry import route_frame

    own = route_frame(mid).to_world(t, avg)
    sep = np.linalg.norm(own - mid.intruders[0].at(t), axis=1)
    assert 19.2 < sep.min() < 19.4
    rel = mid.intruders[0].at(t) - route_frame(mid).route(t)
    rho2 = 20.0**2 - rel[:, 0] ** 2 - rel[:, 1] ** 2
    inside = rho2 > 0
    assert np.all(avg[inside, 2] < 0)  # both pass below: d <= dz - rho, dz = 2 m
    k = np.max((np.sqrt(rho2[inside]) - rel[inside, 2]) / -avg[inside, 2])
    assert 1.09 < k < 1.105
    own_k = route_frame(mid).to_world(t, k * avg)
    assert np.linalg.norm(own_k - mid.intruders[0].at(t), axis=1).min() >= 20.0 * (1 - 1e-9)


@pytest.mark.parametrize("k, i", [(0, 2), (1, 4)])
def test_grid_point_is_the_fresh_certified_solve(k, i):
    """Each grid side equals a fresh plan() of the grid encounter forced to that side; its ZOH
    representation costs within 1e-3 of it (the projection onto cell-constant inputs)."""
    spec = _spec()
    pt = solve_point(spec, k, i)
    half = spec.cells(i) * spec.cell
    speed = spec.speeds[k]
    for j, side in enumerate(("up", "down")):
        fresh = plan(grid_scenario(spec, speed, spec.half_windows[i], half, side=side))
        assert pt["planner_cost"][j] == pytest.approx(fresh.cost / speed**2, rel=1e-6)
        assert pt["cost"][j] == pytest.approx(fresh.cost / speed**2, rel=1e-3)
        assert pt["asymmetry"][j] < 1e-5  # Theorem 1 on the planner's solution
    assert abs(pt["v"][0, 0]) < 1e-12 and pt["d"][0, spec.cells(i)] == 0.0


# ------------------------------------------------------------------ queries
def test_queries_are_safe_and_near_optimal(tiny_library):
    lib = Library.open(tiny_library)
    rng = np.random.default_rng(7)
    sources = []
    for n in range(12):
        sc = random_encounter(lib.spec, rng)
        res = lib.query(sc)
        sources.append(res.source)
        assert res.status == "optimal" and res.ok
        assert _dense_separation(res, sc) >= 1 - 1e-9
        if res.source == "library" and n < 4:
            fresh = plan(sc)
            # a coarse test grid (w step 1.25 s): the preset's accuracy is a benchmark
            assert fresh.cost * (1 - 2e-3) <= res.cost <= fresh.cost * 1.10
            assert res.query_time > 0 and res.solver == "library"
            d = res.to_dict(trajectory=False)
            assert d["source"] == "library" and d["library"]["speed"] == pytest.approx(
                res.library["speed"])
    assert sources.count("library") >= 11


@pytest.mark.parametrize("change, reason", [
    ("two", "2 intruders"),
    ("lateral", "maneuver lateral"),
    ("fixed_r", "r / |v_r|"),
    ("slow", "relative speed outside"),
    ("offset", "not at the own altitude"),
    ("fixed_r_metres", "r fixed in metres"),
    ("short", "does not fit in the horizon"),
])
def test_fallbacks_say_why(tiny_library, change, reason):
    lib = Library.open(tiny_library)
    sc = normalized_encounter(lib.spec, 5.0, 12.0, 0.1)
    if change == "two":
        sc = sc.replace(intruders=sc.intruders * 2)
    elif change == "lateral":
        sc = sc.replace(maneuver="lateral")
    elif change in ("fixed_r", "fixed_r_metres"):
        sc = sc.replace(safety_distance=20.0)
    elif change == "slow":
        sc = normalized_encounter(lib.spec, 2.0, 12.0, 0.1)
    elif change == "offset":
        p = sc.intruders[0].position
        sc = sc.replace(intruders=(Track((p[0], p[1], p[2] + 1.0), sc.intruders[0].velocity),))
    elif change == "short":
        sc = normalized_encounter(lib.spec, 5.0, 12.0, 0.1, horizon=12.0)
    res = lib.query(sc)
    assert res.source == "solve" and reason in res.reason
    with pytest.raises(LibraryError, match="cannot serve"):
        lib.query(sc, fallback=False)


@pytest.mark.parametrize("field, scenario_change", [
    ("vehicle", {"vehicle": Vehicle(mass=1.5)}),
    ("weights", "weights"),
    ("input_limits", "limits"),
])
def test_another_vehicle_or_limits_is_refused(tiny_library, field, scenario_change):
    from cvxavoid.scenario import InputLimits, Weights

    lib = Library.open(tiny_library)
    sc = normalized_encounter(lib.spec, 5.0, 12.0, 0.1)
    if scenario_change == "weights":
        sc = sc.replace(weights=Weights(deviation=5.0))
    elif scenario_change == "limits":
        lim = InputLimits.default(sc.vehicle)
        sc = sc.replace(input_limits=InputLimits(lim.lateral, (-5.0, 5.0), lim.along_track))
    else:
        sc = sc.replace(**scenario_change)
    with pytest.raises(LibraryError, match=f"^{field}: differs from the one the library"):
        lib.query(sc)


def test_partial_library_is_never_taken_for_whole(tiny_library, tmp_path):
    partial = tmp_path / "partial"
    (partial / "points").mkdir(parents=True)
    for name in ("spec.json",):
        (partial / name).write_text((tiny_library / name).read_text())
    for f in sorted((tiny_library / "points").iterdir())[:3]:
        (partial / "points" / f.name).write_bytes(f.read_bytes())
    info = library_info(partial)
    assert info == {**info, "complete": False, "points": 10, "points_done": 3}
    with pytest.raises(LibraryError, match="incomplete library: 3 of 10"):
        Library.open(partial)
    # a damaged consolidated file is refused too
    (partial / "library.h5").write_bytes((tiny_library / "library.h5").read_bytes()[:5000])
    with pytest.raises(LibraryError, match="cannot read"):
        Library.open(partial)


def test_info_of_complete_library(tiny_library):
    info = library_info(tiny_library)
    assert info["complete"] and info["points"] == info["points_done"] == 10
    assert info["spec"]["speeds"] == TINY["speeds"]
    assert info["sides_optimal"] == 20 and info["max_asymmetry"] < 1e-5
    assert {"numpy", "cvxpy", "clarabel", "cvxavoid"} <= set(info["versions"])


# ------------------------------------------------------------------ spec errors
@pytest.mark.parametrize("data, match", [
    ({"speeds": [3.0]}, r"spec\.speeds: expected a list of at least 2"),
    ({"speeds": [5.0, 3.0]}, r"spec\.speeds: must be strictly increasing"),
    ({"half_windows": [1.0, 5.0]}, r"spec\.half_windows: must start at 0"),
    ({"half_windows": [0.0, 4.0]}, r"spec\.half_windows: must end at normalized_safety"),
    ({"cell": -1}, r"spec\.cell: must be a number > 0"),
    ({"maneuver": "lateral"}, r"spec\.maneuver: a library spans vertical"),
    ({"colour": 1}, r"spec\.colour: unknown key"),
    ({"vehicle": {"mass": -1}}, r"spec\.vehicle\.mass: must be > 0"),
])
def test_spec_errors(data, match):
    with pytest.raises(ScenarioError, match=match):
        LibrarySpec.from_dict(data)


def test_spec_round_trip_and_digest():
    spec = _spec()
    assert LibrarySpec.from_dict(spec.to_dict()) == spec
    assert LibrarySpec.from_dict(spec.to_dict()).digest() == spec.digest()
    assert LibrarySpec.from_dict({**TINY, "margin": 3.0}).digest() != spec.digest()


# ------------------------------------------------------------------ CLI
def test_cli_info_and_query(tiny_library, capsys, tmp_path):
    code, out, _ = run_cli(capsys, "library", "info", str(tiny_library), "--json")
    assert code == 0 and strict_json(out)["complete"] is True
    sc = normalized_encounter(_spec(), 5.0, 12.0, 0.1)
    path = tmp_path / "enc.json"
    path.write_text(json.dumps(sc.to_dict()))
    code, out, _ = run_cli(capsys, "library", "query", str(tiny_library), str(path), "--json")
    d = strict_json(out)
    assert code == 0 and d["source"] == "library" and d["status"] == "optimal"
    assert {"query_time", "reason", "cost", "side", "min_separation", "t", "position"} <= set(d)


@pytest.mark.parametrize("argv, match", [
    (["library", "build", "--out", "X"], "SPEC: give a spec file or --preset"),
    (["library", "build", "--preset", "nope", "--out", "X"], "--preset: unknown preset 'nope'"),
    (["library", "build", "--preset", "simulation2", "--out", "X", "--workers", "0"],
     "--workers: must be >= 1"),
    (["library", "info", "/nonexistent/lib"], "not a library directory"),
    (["library", "build", "/nonexistent/spec.yaml", "--out", "X"],
     "SPEC: /nonexistent/spec.yaml: no such file"),
])
def test_cli_errors(capsys, argv, match):
    code, out, err = run_cli(capsys, *argv)
    assert code == 2 and out == ""
    assert err.startswith("cvxavoid: error: ") and match in err and err.count("\n") == 1


# ------------------------------------------------------------------ resume, Dask
def _build_cmd(spec_file: Path, out: Path) -> list[str]:
    return [sys.executable, "-m", "cvxavoid.cli", "library", "build", str(spec_file), "--out",
            str(out), "--workers", "1", "--no-progress"]


@pytest.mark.slow
def test_kill_and_resume_gives_the_same_library(tiny_library, tmp_path):
    """Kill a build mid-way (SIGKILL), run the same command again: the library equals the
    uninterrupted build (1e-12) and has the same content hash."""
    spec_file = tmp_path / "tiny.json"
    spec_file.write_text(json.dumps(TINY))
    out = tmp_path / "lib"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(_build_cmd(spec_file, out), env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        pts = list((out / "points").glob("*.npz")) if (out / "points").is_dir() else []
        if len(pts) >= 3:
            break
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (out / "library.h5").exists()
    partial = library_info(out)
    assert not partial["complete"] and 3 <= partial["points_done"] < 10
    subprocess.run(_build_cmd(spec_file, out), env=env, check=True, capture_output=True)
    _, a, attrs_a = read_library(out)
    _, b, attrs_b = read_library(tiny_library)
    for name in ("d", "v", "u", "cost", "status"):
        np.testing.assert_allclose(a[name], b[name], rtol=0, atol=1e-12)
    assert attrs_a["content_hash"] == attrs_b["content_hash"]


@pytest.mark.slow
def test_dask_local_cluster_build(tiny_library, tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster:
        report = build_library(_spec(), tmp_path / "dask", scheduler=cluster.scheduler_address,
                               progress=False)
    assert report.executor.startswith("dask") and report.solved_now == 10
    assert report.content_hash == read_library(tiny_library)[2]["content_hash"]


def test_slightly_smaller_safety_distance_is_planned_for_its_own_keep_out(tiny_library):
    """r / |v_r| up to RN_TOLERANCE below r_n (Simulation I: 25 m at 5.00066 m/s) is served and
    planned for its actual r: the keep-out depends on r_n only through w = sqrt(r_n^2 - b_n^2),
    so the plan is the library's plan of the encounter at the library's r_n with the same w
    (another miss distance), and it is safe for the actual r but not for the library's. Above
    r_n it is not served (the library's plans would be unsafe)."""
    from cvxavoid.library.kernel import RN_TOLERANCE

    lib = Library.open(tiny_library)
    speed, dist, alpha = 5.0, 12.0, 0.1
    sc = normalized_encounter(lib.spec, speed, dist, alpha)
    r = sc.safety_distance
    smaller = sc.replace(safety_distance=r * (1 - 0.5 * RN_TOLERANCE))
    res = lib.query(smaller)
    assert res.source == "library" and _dense_separation(res, smaller) >= 1 - 1e-9
    # the same w at the library's r_n: b_n^2 = r_n^2 - w^2
    rn = lib.spec.normalized_safety
    w2 = (smaller.safety_distance / speed) ** 2 - (dist * math.sin(alpha)) ** 2
    twin = lib.query(normalized_encounter(lib.spec, speed, dist, math.asin(math.sqrt(rn**2 - w2) / dist)))
    assert twin.source == "library"
    assert twin.library["half_window"] == pytest.approx(res.library["half_window"], rel=1e-12)
    np.testing.assert_allclose(res.zoh["d"], twin.zoh["d"], rtol=0, atol=1e-9 * np.max(np.abs(twin.zoh["d"])))
    assert res.cost < lib.query(sc).cost  # a smaller keep-out costs less
    assert _dense_separation(res, sc) < 1.0  # planned for the actual r, not the library's r_n
    assert lib.query(sc.replace(safety_distance=r * (1 + 1e-9))).source == "solve"


def test_query_result_is_the_general_formulas(tiny_library):
    """The query's fast result assembly gives what the general formulas give: output positions
    ``frame.to_world`` of the deviation, the input of ``zoh_states``' acceleration, the
    library coordinates of ``library_coordinates`` and the paper's ``(D_n, alpha)`` of
    ``scenario_relative``."""
    from cvxavoid.encounter.relative import scenario_relative
    from cvxavoid.library.library import zoh_input, zoh_samples, zoh_states
    from cvxavoid.library.spec import library_coordinates

    lib = Library.open(tiny_library)
    rng = np.random.default_rng(11)
    served = 0
    for _ in range(6):
        sc = random_encounter(lib.spec, rng)
        res = lib.query(sc)
        if res.source != "library":
            continue
        served += 1
        t = res.t
        dev = res.deviation_at(t)
        assert np.count_nonzero(dev[:, 2]) > 0
        np.testing.assert_allclose(res.position, res.frame.to_world(t, dev), rtol=1e-15, atol=1e-12)
        d, rate, acc = zoh_states(res.zoh, t)
        np.testing.assert_array_equal(dev[:, 2], d)
        np.testing.assert_allclose(res.control[:, 0], acc * lib.spec.vehicle.mass, rtol=1e-14)
        np.testing.assert_array_equal(res.control[:, 0], zoh_input(res.zoh, t))
        np.testing.assert_array_equal(zoh_samples(res.zoh, t)[0], d)
        intr = sc.intruders[0]
        co = library_coordinates(sc.own.position, sc.own.velocity, intr.position, intr.velocity,
                                 sc.safety_distance)
        rel = scenario_relative(sc)
        for key, want in (("speed", co.speed), ("t_cpa", co.t_cpa), ("miss", co.miss),
                          ("normalized_safety", co.normalized_safety),
                          ("half_window", co.half_window), ("D_n", float(rel.D_n[0])),
                          ("alpha_deg", math.degrees(float(rel.alpha[0])))):
            assert res.library[key] == pytest.approx(want, rel=1e-14), key
        assert res.planned_min_separation == pytest.approx(co.miss, rel=1e-14)
        assert res.zoh["t_cpa"] == pytest.approx(co.t_cpa, rel=1e-14)
    assert served >= 4


def test_output_samples_kernel_is_its_numpy_twin(tiny_library):
    """The compiled output pass, its plain-Python loop and its NumPy twin (run without Numba)
    give the same numbers, bit for bit, on a served query (both sides of ``t_cpa``, the cells'
    ends and the flat route beyond the maneuver)."""
    from cvxavoid._numba import compiled
    from cvxavoid.encounter.geometry import positions_along
    from cvxavoid.library.library import _sample_loops, zoh_samples

    lib = Library.open(tiny_library)
    sc = normalized_encounter(lib.spec, 5.0, 12.0, 0.1)
    res = lib.query(sc)
    assert res.source == "library"
    z, frame = res.zoh, res.frame
    t = np.concatenate([res.t, z["t_cpa"] + z["cell"] * np.arange(-len(z["u"]), len(z["u"]) + 1)])
    dev, control = zoh_samples(z, t)
    twin = positions_along(t, dev, frame.p0, frame.v, frame.axes[2])
    position, ctrl = np.empty((len(t), 3)), np.empty(len(t))
    args = (t, z["t_cpa"], z["cell"], z["mass"], z["d"], z["v"], z["u"], frame.p0, frame.v,
            frame.axes[2])
    _sample_loops(*args, position, ctrl)
    np.testing.assert_array_equal(position, twin)
    np.testing.assert_array_equal(ctrl, control)
    kernel = compiled(_sample_loops)
    if kernel is not None:
        position[:], ctrl[:] = np.nan, np.nan
        kernel(*args, position, ctrl)
        np.testing.assert_array_equal(position, twin)
        np.testing.assert_array_equal(ctrl, control)
    np.testing.assert_array_equal(res.position, twin[: len(res.t)])
    assert np.any(control == 0.0) and np.any(control != 0.0)
