"""Relative coordinates (paper Section 3, eq. (17), Table 4), DAA windows, scenario keys, CLI."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
from helpers import run_cli, strict_json

from cvxavoid.api import plan
from cvxavoid.encounter.daa import cylinder_window, daa_metrics, hmd, relative_state, sphere_window, vmd
from cvxavoid.encounter.geometry import keepout, relative_tracks
from cvxavoid.encounter.relative import relative, scenario_relative, world_states
from cvxavoid.encounter.report import REPORT_FIELDS
from cvxavoid.exceptions import ScenarioError
from cvxavoid.scenario import Scenario, Track, load_scenario

RNG = np.random.default_rng(12)


# ---------------------------------------------------------------------------------- relative
@pytest.mark.parametrize(("d_n", "alpha", "speed", "heading", "v_int"), [
    (30.0, math.radians(8.13), 5.0, 1.2, (0.0, 0.0, 0.0)),
    (3.0, -0.4, 0.7, -2.5, (3.0, -1.0, 0.0)),
    (94.17, math.radians(-26.06), 1.06, 3.0, (-2.0, 4.0, 0.0)),
    (12.0, 2.8, 20.0, 0.0, (0.0, 5.0, 0.0)),  # diverging: |alpha| > 90 deg
])
def test_world_states_round_trip(d_n, alpha, speed, heading, v_int):
    own, intr = world_states(d_n, alpha, speed, heading, altitude=30.0, intruder_velocity=v_int)
    rel = relative(own.p0, own.v, intr.p0, intr.v, normalized_safety=5.0)
    assert float(rel.D_n) == pytest.approx(d_n, rel=1e-12)
    assert float(rel.alpha) == pytest.approx(alpha, abs=1e-12)
    assert float(rel.relative_speed) == pytest.approx(speed, rel=1e-12)
    vr = rel.relative_velocity
    assert math.atan2(vr[1], vr[0]) == pytest.approx(math.remainder(heading, 2 * math.pi), abs=1e-12)
    assert own.position[2] == intr.position[2] == 30.0 and own.velocity[2] == 0.0
    assert float(rel.safety_distance) == pytest.approx(5.0 * speed)
    np.testing.assert_allclose(rel.relative_position, own.p0 - intr.p0)
    # the paper's frame: at t = D_n cos(alpha) the own UAV passes the intruder at D sin|alpha|
    t_ca = d_n * math.cos(alpha)
    if t_ca > 0:
        miss = np.linalg.norm(rel.relative_position + t_ca * rel.relative_velocity)
        assert miss == pytest.approx(d_n * speed * abs(math.sin(alpha)), rel=1e-9)


def test_alpha_sign_is_the_papers_fig3():
    """Own UAV on the +x axis, intruder at the origin, v_r into the upper half-plane: alpha > 0."""
    a = math.radians(10.0)
    rel = relative([15.0, 0, 0], [-math.cos(a), math.sin(a), 0], [0, 0, 0], [0, 0, 0],
                   normalized_safety=5.0)
    assert math.degrees(float(rel.alpha)) == pytest.approx(10.0)
    assert math.degrees(float(rel.alpha_limit)) == pytest.approx(math.degrees(math.asin(5 / 15)))
    assert bool(rel.conflict)


def test_eq17_is_the_exact_sphere_test():
    """|alpha| < arcsin(r/D) iff the straight relative line enters the sphere ahead (D > r)."""
    n = 4000
    po, pi = RNG.normal(0, 50, (n, 3)), RNG.normal(0, 50, (n, 3))
    vo, vi = RNG.normal(0, 5, (n, 3)), RNG.normal(0, 5, (n, 3))
    r = 20.0
    rel = relative(po, vo, pi, vi, safety_distance=r)
    s, v = relative_state(po, vo, pi, vi)
    t_in, _ = sphere_window(s, v, r)
    outside = rel.distance > r
    # far from tangency (miss distance within 1e-9 r of r is a tie either way)
    miss = rel.distance * np.sin(np.minimum(np.abs(rel.alpha), np.pi / 2))
    clear = np.abs(miss - r) > 1e-9 * r
    sel = outside & clear
    assert sel.sum() > 3000 and 30 < rel.conflict[sel].sum() < sel.sum() - 30
    np.testing.assert_array_equal(rel.conflict[sel], ~np.isnan(t_in[sel]))
    assert np.all(rel.alpha_limit[~outside] == np.pi / 2)


def test_no_relative_motion():
    rel = relative([0, 0, 0], [1, 2, 0], [[10, 0, 0], [50, 0, 0]], [1, 2, 0], safety_distance=20.0)
    assert np.all(np.isnan(rel.alpha)) and np.all(np.isinf(rel.D_n))
    assert rel.conflict.tolist() == [True, False]  # constant distance 10 m < 20 m, 50 m > 20 m


# ---------------------------------------------------------------------------------- Table 4
#: The paper's Table 3 (start, end) and its Simulation III text: every UAV at 5 m/s, r_n = 5.
TABLE3 = {1: ((0, 150), (150, 0)), 2: ((0, 100), (150, 150)), 3: ((0, 50), (150, 50)),
          4: ((0, 0), (150, 100))}
#: The paper's Table 4 as printed: pair -> (v_r, D_n, alpha deg, arcsin(r_n/D_n) deg); UAV2 & UAV3
#: is printed only as alpha > 90 deg.
TABLE4 = {(1, 2): (4.21, 11.89, 13.28, 24.87), (1, 3): (3.06, 32.66, 22.50, 8.81),
          (1, 4): (5.07, 9.86, 5.65, 9.73), (2, 4): (1.06, 94.17, -26.06, 3.04),
          (3, 4): (2.32, 21.57, -16.85, 13.40)}
PAIRS = [(1, 2), (1, 3), (1, 4), (2, 3), (2, 4), (3, 4)]


def _table4(speed: float):
    def state(i):
        a, b = (np.array(p, float) for p in TABLE3[i])
        d = b - a
        return np.r_[a, 0.0], np.r_[speed * d / np.linalg.norm(d), 0.0]

    own = [state(i) for i, _ in PAIRS]
    intr = [state(j) for _, j in PAIRS]
    return relative([o[0] for o in own], [o[1] for o in own], [t[0] for t in intr],
                    [t[1] for t in intr], normalized_safety=5.0)


def test_table4_at_the_stated_5_mps():
    """Table 4 recomputed from Table 3 at 5 m/s: the same conflicts as the paper (1&2, 1&4)
    plus 3&4, which is exactly tangent at 5 m/s (analytically |alpha| = arcsin(r_n/D_n))."""
    rel = _table4(5.0)
    lim, alpha = np.degrees(rel.alpha_limit), np.degrees(rel.alpha)
    assert abs(alpha[PAIRS.index((2, 3))]) > 90
    for pair in [(1, 2), (1, 4)]:
        assert rel.conflict[PAIRS.index(pair)]
    for pair in [(1, 3), (2, 3), (2, 4)]:
        assert not rel.conflict[PAIRS.index(pair)]
    k = PAIRS.index((3, 4))
    assert abs(abs(rel.alpha[k]) - rel.alpha_limit[k]) < 1e-12
    # the relative speeds at 5 m/s are 1.25 times the printed ones
    printed = np.array([TABLE4[p][0] for p in PAIRS if p in TABLE4])
    ours = np.array([rel.relative_speed[PAIRS.index(p)] for p in PAIRS if p in TABLE4])
    np.testing.assert_allclose(ours / printed, 1.25, atol=0.005)
    assert lim[PAIRS.index((1, 2))] == pytest.approx(31.72, abs=0.01)


def test_table4_printed_values_are_those_of_4_mps():
    """At 4 m/s (0.8 x the stated speed) every printed value agrees to its print rounding --
    except UAV1 & UAV4's D_n: 9.86 = 50 m / 5.07 m/s, whereas the pair is 150 m apart
    (D_n = 29.57), which is what the printed arcsin column (9.73 deg) is consistent with."""
    rel = _table4(4.0)
    for pair, (vr, d_n, alpha, lim) in TABLE4.items():
        k = PAIRS.index(pair)
        assert rel.relative_speed[k] == pytest.approx(vr, abs=0.005)
        assert math.degrees(rel.alpha[k]) == pytest.approx(alpha, abs=0.005)
        assert math.degrees(rel.alpha_limit[k]) == pytest.approx(lim, abs=0.005)
        if pair != (1, 4):
            assert rel.D_n[k] == pytest.approx(d_n, abs=0.005)
    k = PAIRS.index((1, 4))
    assert rel.D_n[k] == pytest.approx(29.57, abs=0.005) and rel.distance[k] == pytest.approx(150)
    assert 50.0 / rel.relative_speed[k] == pytest.approx(9.86, abs=0.005)
    assert math.degrees(math.asin(5 / 9.86)) > 30  # the printed D_n would give 30.5 deg, not 9.73
    assert [bool(rel.conflict[PAIRS.index(p)]) for p in PAIRS] == [True, False, True, False, False, False]


# ---------------------------------------------------------------------------------- 2-D reduction
def _scenario(own: Track, intr: Track, r: float, maneuver: str) -> Scenario:
    return Scenario(own=own, intruders=(intr,), safety_distance=r, horizon=60.0, maneuver=maneuver)


def _keepout(sc: Scenario, axis: int):
    return keepout(relative_tracks(sc)[0], 0, axis, sc.safety_distance, sc.horizon)


T = np.linspace(0.0, 60.0, 601)


def test_vertical_keepout_depends_only_on_dn_alpha_rn():
    """Co-altitude, vertical maneuver: the keep-out is |v_r| times a function of (D_n, alpha, r_n)."""
    d_n, alpha, r_n = 20.0, math.radians(4.0), 5.0
    kos = []
    cases = [(2.0, 0.3, (0, 0, 0)), (2.0, 2.0, (3.0, -1.0, 0)), (6.0, -1.0, (1.0, 1.0, 0))]
    for speed, heading, v_int in cases:
        own, intr = world_states(d_n, alpha, speed, heading, altitude=40.0, intruder_velocity=v_int)
        kos.append((speed, _keepout(_scenario(own, intr, r_n * speed, "vertical"), 2)))
    (s0, k0) = kos[0]
    for s, k in kos[1:]:
        assert (k.t_in, k.t_out) == pytest.approx((k0.t_in, k0.t_out), abs=1e-9)
        np.testing.assert_allclose(k.bound(T, 1), k0.bound(T, 1) * s / s0, atol=1e-9)
    assert k0.t_out - k0.t_in > 1.0


def test_lateral_keepout_depends_on_the_route_angle():
    """Lateral maneuver: same (D_n, alpha, r_n, |v_r|) but another angle between route and v_r
    gives another keep-out; the same angle with another own speed gives the same one."""
    d_n, alpha, r_n, speed = 20.0, math.radians(4.0), 5.0, 2.0

    def lateral(v_int):
        own, intr = world_states(d_n, alpha, speed, 0.0, altitude=40.0, intruder_velocity=v_int)
        sc = _scenario(own, intr, r_n * speed, "lateral")
        return float(scenario_relative(sc).route_angle[0]), _keepout(sc, 1)

    a0, k0 = lateral((0.0, 0.0, 0.0))  # own route along v_r
    a1, k1 = lateral((3.0, 0.0, 0.0))  # own route along v_r, faster
    a2, k2 = lateral((0.0, 3.0, 0.0))  # own route at an angle to v_r
    assert a0 == pytest.approx(0.0, abs=1e-12) and a1 == pytest.approx(0.0, abs=1e-12)
    assert abs(a2) > 0.5
    assert (k1.t_in, k1.t_out) == pytest.approx((k0.t_in, k0.t_out), abs=1e-9)
    np.testing.assert_allclose(k1.bound(T, 1), k0.bound(T, 1), atol=1e-9)
    assert abs((k2.t_out - k2.t_in) - (k0.t_out - k0.t_in)) > 1.0


def test_out_of_plane_offset_changes_the_vertical_keepout():
    """Same 3-D (D_n, alpha, r_n, |v_r|), but the offset vertical instead of horizontal: the eq.
    (17) verdict is the same, the vertical keep-out is not (its centre is no longer 0)."""
    d, a, speed, r = 40.0, math.radians(5.0), 2.0, 8.0
    own = Track((0.0, 0.0, 50.0), (speed, 0.0, 0.0))
    flat = Track((d * math.cos(a), d * math.sin(a), 50.0), (0.0, 0.0, 0.0))
    tall = Track((d * math.cos(a), 0.0, 50.0 + d * math.sin(a)), (0.0, 0.0, 0.0))
    rels = [scenario_relative(_scenario(own, t, r, "vertical")) for t in (flat, tall)]
    for name in ("D_n", "alpha", "alpha_limit", "conflict"):
        assert getattr(rels[0], name)[0] == pytest.approx(getattr(rels[1], name)[0], abs=1e-12)
    k_flat, k_tall = (_keepout(_scenario(own, t, r, "vertical"), 2) for t in (flat, tall))
    assert k_flat.center(T).max() == 0.0 and k_tall.center(T).min() == pytest.approx(d * math.sin(a))
    # window lengths: the whole chord 2 r / |v_r| above the intruder, a shorter one beside it
    assert k_tall.t_out - k_tall.t_in == pytest.approx(2 * r / speed)
    assert k_flat.t_out - k_flat.t_in == pytest.approx(2 * math.sqrt(r**2 - (d * math.sin(a)) ** 2) / speed)


def test_vertical_plan_scales_with_the_relative_speed():
    """Input limits inactive, r = r_n |v_r|: the optimal vertical deviation scales by |v_r| and the
    cost by |v_r|^2 (linear dynamics, homogeneous cost, zero boundary deviation)."""
    d_n, alpha, r_n = 30.0, math.radians(3.0), 2.0
    res = []
    for speed, heading in [(1.0, 0.2), (2.0, 1.4)]:
        own, intr = world_states(d_n, alpha, speed, heading, altitude=40.0)
        res.append(plan(_scenario(own, intr, r_n * speed, "vertical")))
    a, b = res
    assert a.status == b.status == "optimal"  # (co-altitude: up and down tie, either may win)
    lo, hi = a.scenario.input_limits.vertical
    assert np.max(np.abs(b.control)) < 0.9 * min(-lo, hi)  # the limits are not active
    assert b.cost / a.cost == pytest.approx(4.0, rel=1e-6)


# ---------------------------------------------------------------------------------- windows
def _brute(s, v, t, inside):
    p = s[:, None, :] + t[None, :, None] * v[:, None, :]
    return inside(p)


def test_windows_against_brute_force():
    n, r, h, T_ = 200, 30.0, 10.0, 60.0
    s, v = RNG.normal(0, 60, (n, 3)), RNG.normal(0, 4, (n, 3))
    s[:, 2] /= 4
    v[:, 2] /= 4
    t = np.linspace(0, T_, 6001)
    for (t_in, t_out), inside in [
        (sphere_window(s, v, r, T_), lambda p: np.linalg.norm(p, axis=-1) < r),
        (cylinder_window(s, v, r, h, T_),
         lambda p: (np.linalg.norm(p[..., :2], axis=-1) < r) & (np.abs(p[..., 2]) < h)),
    ]:
        mask = _brute(s, v, t, inside)
        has = mask.any(axis=1)
        assert 10 < has.sum() < n - 10
        np.testing.assert_array_equal(~np.isnan(t_in[has]), True)
        first = t[np.argmax(mask, axis=1)]
        last = t[len(t) - 1 - np.argmax(mask[:, ::-1], axis=1)]
        dt = t[1] - t[0]
        assert np.all(np.abs(t_in[has] - first[has]) <= dt) and np.all(np.abs(t_out[has] - last[has]) <= dt)
        # pairs the grid never sees inside have no window, or one shorter than the grid step
        none = ~has
        assert np.all(np.isnan(t_in[none]) | (t_out[none] - t_in[none] < dt))


def test_miss_distances_against_brute_force():
    n, T_ = 200, 180.0
    s, v = RNG.normal(0, 2000, (n, 3)), RNG.normal(0, 40, (n, 3))
    t = np.linspace(0, T_, 9001)
    dt = t[1] - t[0]
    p = s[:, None, :] + t[None, :, None] * v[:, None, :]
    for ours, grid, speed in [
        (hmd(s, v, T_), np.linalg.norm(p[..., :2], axis=-1).min(axis=1), np.linalg.norm(v[:, :2], axis=1)),
        (vmd(s, v, T_), np.abs(p[..., 2]).min(axis=1), np.abs(v[:, 2])),
    ]:
        # the exact minimum is below every grid value and within one grid step of motion of it
        assert np.all(ours <= grid + 1e-9) and np.all(grid - ours <= speed * dt)
    m = daa_metrics(s, v, T_)
    assert np.all(m.hmd >= m.dcpa - 1e-9)


# ---------------------------------------------------------------------------------- scenario keys
#: The paper's Simulation I (bundled simulation1) as a DAIDALUS Euclidean traffic file, in SI.
SIM1_XYZ = """# Simulation I
NAME sx sy sz vx vy vz time
[none] [m] [m] [m] [m/s] [m/s] [m/s] [s]
Own, 0.0, -90.0, 30.0, 0.0, 3.536, 0.0, 0.0
Intruder, -120.0, 0.0, 30.0, 3.536, 0.0, 0.0, 0.0
Own, 0.0, -86.464, 30.0, 0.0, 3.536, 0.0, 1.0
Intruder, -116.464, 0.0, 30.0, 3.536, 0.0, 0.0, 1.0
"""
OWN = {"position": [0.0, 0.0, 0.0], "velocity": [5.0, 0.0, 0.0]}
INTR = {"position": [150.0, -150.0, 0.0], "velocity": [0.0, 5.0, 0.0]}


def _dict(**kw):
    base = {"own": OWN, "intruders": [INTR], "horizon": 60.0}
    base.update(kw)
    return {k: v for k, v in base.items() if v is not None}


def test_normalized_safety_is_r_n_times_relative_speed():
    sc = Scenario.from_dict(_dict(normalized_safety=4.0))
    assert sc.safety_distance == pytest.approx(4.0 * math.hypot(5.0, 5.0), rel=1e-15)
    assert Scenario.from_dict(sc.to_dict()) == sc  # resolved to safety_distance


SCENARIO_ERRORS = [
    (_dict(safety_distance=20.0, normalized_safety=4.0), "safety_distance", "give exactly one of"),
    (_dict(), "safety_distance", "required key is missing"),
    (_dict(normalized_safety=0), "normalized_safety", "must be > 0"),
    (_dict(normalized_safety=4.0, intruders=[INTR, {"position": [0, 300, 0], "velocity": [0, -2, 0]}]),
     "normalized_safety", "differs between the intruders"),
    (_dict(normalized_safety=4.0, intruders=[{"position": [0, 300, 0], "velocity": [5, 0, 0]}]),
     "normalized_safety", "intruder 0 has zero relative speed"),
    (_dict(normalized_safety=4.0, intruders=[]), "normalized_safety", "needs an intruder"),
    (_dict(safety_distance=20.0, traffic={"file": "x.daa"}), "own", "traffic supplies the own state"),
    (_dict(safety_distance=20.0, own=None, intruders=None, traffic={"time": 0}), "traffic.file", "required"),
    (_dict(safety_distance=20.0, own=None, intruders=None, traffic={"file": "x.daa", "at": 0}),
     "traffic.at", "unknown key"),
    (_dict(safety_distance=20.0, own=None, intruders=None, traffic={"file": "nope.daa"}),
     "traffic.file", r"nope\.daa: no such file"),
    (_dict(safety_distance=20.0, own=None), "own", "required key is missing"),
]


@pytest.mark.parametrize(("data", "field", "match"), SCENARIO_ERRORS)
def test_scenario_key_errors(tmp_path, data, field, match):
    with pytest.raises(ScenarioError, match=match) as info:
        Scenario.from_dict(data, base_dir=tmp_path)
    assert info.value.field == field


@pytest.fixture
def sim1_traffic(tmp_path):
    """simulation1 as a scenario that reads its states from a traffic file (relative path)."""
    (tmp_path / "traffic").mkdir()
    (tmp_path / "traffic" / "sim1.xyz").write_text(SIM1_XYZ)
    path = tmp_path / "sim1_traffic.yaml"
    path.write_text("traffic: {file: traffic/sim1.xyz, time: 1}\nnormalized_safety: 5\n"
                    "horizon: 60\nmaneuver: lateral\n")
    return path


def test_traffic_scenario_solves_like_simulation1(sim1_traffic, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path / "traffic")  # the file is found relative to the scenario, not cwd
    sc = load_scenario(sim1_traffic)
    sim1 = load_scenario("simulation1")
    # time step 1 s: both moved 3.536 m; re-centred on the own UAV
    assert sc.own.position == (0.0, 0.0, 30.0) and sc.own.velocity == sim1.own.velocity
    np.testing.assert_allclose(sc.intruders[0].p0 - sc.own.p0,
                               sim1.intruders[0].at(1.0) - sim1.own.at(1.0), atol=1e-12)
    r = 5.0 * math.hypot(3.536, 3.536)
    assert sc.safety_distance == pytest.approx(r, rel=1e-15)
    code, out, _ = run_cli(capsys, "solve", str(sim1_traffic), "--json")
    ours = strict_json(out)
    assert code == 0 and ours["verification"]["ok"]
    ref = plan(Scenario(own=Track(tuple(sim1.own.at(1.0)), sim1.own.velocity),
                        intruders=(Track(tuple(sim1.intruders[0].at(1.0)), sim1.intruders[0].velocity),),
                        safety_distance=r, horizon=60.0))
    assert ours["status"] == ref.status == "optimal" and ours["conflict"]
    assert ours["cost"] == pytest.approx(ref.cost, rel=1e-9) and ours["side"] == list(ref.side)
    assert ours["min_separation"] >= r * (1 - 1e-4)


# ---------------------------------------------------------------------------------- CLI
def test_cli_encounter_json(capsys):
    code, out, err = run_cli(capsys, "encounter", "two_intruders", "--json")
    assert code == 0 and err == ""
    d = strict_json(out)
    assert list(d) == ["intruders"] and len(d["intruders"]) == 2
    sc = load_scenario("two_intruders")
    rel = scenario_relative(sc)
    for k, e in enumerate(d["intruders"]):
        assert list(e) == list(REPORT_FIELDS)
        assert e["D_n"] == pytest.approx(rel.D_n[k])
        assert e["alpha"] == pytest.approx(math.degrees(rel.alpha[k]))
        assert e["conflict"] is bool(rel.conflict[k])
        assert e["r_n"] * e["relative_speed"] == pytest.approx(sc.safety_distance)
        assert (e["t_in"] is None) == (e["t_out"] is None)


def test_cli_encounter_traffic_file_matches_daidalus(capsys):
    from test_traffic import DAIDALUS

    code, out, _ = run_cli(capsys, "encounter", str(DAIDALUS / "Scenarios/H1.daa"), "--time", "100",
                           "--json")
    assert code == 0
    (e,) = strict_json(out)["intruders"]
    gold = next(c for c in json.loads((DAIDALUS / "cases.json").read_text())
                if c["id"] == "H1.daa@t=100:Intruder")
    for key, name in [("tcpa_s", "tcpa"), ("dcpa_m", "dcpa"), ("hmd_m", "hmd"),
                      ("horizontal_separation_m", "horizontal_separation"), ("taumod_s", "taumod")]:
        assert e[name] == pytest.approx(gold["gold"][key], abs=gold["gold_tolerance_abs"][key])
    assert e["tcoa"] is None  # co-altitude, no vertical motion: DAIDALUS prints a blank


def test_cli_encounter_time_shift_and_plot(capsys, tmp_path):
    png = tmp_path / "fig3.png"
    code, out, err = run_cli(capsys, "encounter", "simulation1", "--time", "10", "--plot", str(png))
    assert code == 0 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "at t = 10 s" in out and "wrote plot" in out
    code, out, _ = run_cli(capsys, "encounter", "simulation1", "--time", "10", "--json")
    code0, out0, _ = run_cli(capsys, "encounter", "simulation1", "--json")
    (e,), (e0,) = strict_json(out)["intruders"], strict_json(out0)["intruders"]
    assert e["tcpa"] == pytest.approx(e0["tcpa"] - 10) and e["dcpa"] == pytest.approx(e0["dcpa"])


@pytest.mark.parametrize(("argv", "match"), [
    (["encounter", "{h1}", "--time", "1000"], r"time 1000 s is outside the file"),
    (["encounter", "{h1}", "--time", "1.5"], r"time 1.5 s is not a time step"),
    (["encounter", "nope.yaml"], r"nope\.yaml: no such file"),
    (["encounter", "simulation1", "--lookahead", "0"], r"--lookahead: expected a number > 0"),
])
def test_cli_encounter_bad_input(capsys, argv, match):
    from test_traffic import DAIDALUS

    argv = [a.format(h1=DAIDALUS / "Scenarios/H1.daa") for a in argv]
    code, out, err = run_cli(capsys, *argv)
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1, err  # one line, usage errors included
    last = err.strip()
    assert re.match(r"cvxavoid( encounter)?: error: ", last) and re.search(match, last)


def test_blockwise_evaluation_is_elementwise():
    """Many pairs go through cvxavoid.encounter.daa.pairwise in blocks: same values as few pairs,
    broadcasting kept (pairs (2, n), radii (n,))."""
    from cvxavoid.encounter.daa import CHUNK

    n = 3 * CHUNK + 17
    s, v = RNG.normal(0, 100, (2, n, 3)), RNG.normal(0, 5, (2, n, 3))
    r = RNG.uniform(10, 60, n)
    t_in, t_out = sphere_window(s, v, r, 60.0)
    m = daa_metrics(s, v, 60.0, r)
    rel = relative(s, v, 0.0, 0.0, safety_distance=r)
    assert t_in.shape == m.tcpa.shape == rel.alpha.shape == rel.conflict.shape == (2, n)
    assert rel.conflict.dtype == bool and 0 < rel.conflict.sum() < 2 * n
    for k in (0, CHUNK - 1, CHUNK, n - 1):
        one_in, one_out = sphere_window(s[1, k], v[1, k], r[k], 60.0)
        np.testing.assert_array_equal([one_in, one_out], [t_in[1, k], t_out[1, k]])
        assert float(daa_metrics(s[1, k], v[1, k], 60.0, r[k]).taumod) == pytest.approx(
            m.taumod[1, k], nan_ok=True)
        one = relative(s[1, k], v[1, k], 0.0, 0.0, safety_distance=r[k])
        assert float(one.alpha) == rel.alpha[1, k] and bool(one.conflict) == rel.conflict[1, k]


def test_plot_relative_panels():
    from cvxavoid.encounter.report import encounter_report
    from cvxavoid.plotting import plot_relative

    sc = load_scenario("two_intruders")
    still = Track(sc.intruders[0].position, sc.own.velocity)  # no relative motion
    report = encounter_report(sc.own, [*sc.intruders, still], lookahead=60.0, safety_distance=20.0)
    assert report[2]["D_n"] is None and report[2]["alpha"] is None
    fig = plot_relative(report, names=["a", "b", "c"])
    titles = [ax.get_title() for ax in fig.axes]
    assert len(titles) == 3 and titles[2] == "c: no relative motion" and "conflict" in titles[0]
    assert len(plot_relative([]).axes) == 1
    import matplotlib.pyplot as plt

    plt.close("all")


@pytest.mark.parametrize("velocity", [(3.0, -4.0, 1.0), (0.0, 0.0, 2.0), (-1e-3, 7, 0)])
def test_route_frame_floats_are_its_arrays_and_heading_is_unit(velocity):
    # the plain floats the analysis works in (RouteFrame.floats, RelativeTrack.floats) are the
    # numbers of the arrays they stand beside; the heading from its definition (+x if hovering)
    from cvxavoid.encounter.geometry import route_frame

    intruder = Track((200.0, 5.0, 31.0), (-6.0, 1, 0.0))
    sc = Scenario(own=Track((1.0, 2.0, 30.0), velocity), intruders=(intruder,), safety_distance=25.0,
                  horizon=60.0, maneuver="vertical")
    vx, vy = float(velocity[0]), float(velocity[1])
    n = math.hypot(vx, vy)
    np.testing.assert_array_equal(sc.heading, [vx / n, vy / n, 0.0] if n > 0 else [1.0, 0.0, 0.0])
    frame = route_frame(sc)
    p0, v, axes = frame.floats
    assert (p0, v, axes) == (frame.p0.tolist(), frame.v.tolist(), frame.axes.tolist())
    assert all(type(x) is float for x in (*p0, *v, *axes[0]))
    np.testing.assert_allclose(frame.axes @ frame.axes.T, np.eye(3), atol=1e-15)
    (tr,) = relative_tracks(sc, frame)
    assert tr.floats == (tr.q0.tolist(), tr.w.tolist())
    np.testing.assert_allclose(tr.q0, frame.axes @ (np.array([200.0, 5.0, 31.0]) - frame.p0), rtol=1e-14)
