"""One discretization for both planners, and planners that a solve does not change."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import cached_plan

from cvxavoid.convex.planner import Planner
from cvxavoid.encounter.analysis import analyze
from cvxavoid.free.scp import FreeProblem
from cvxavoid.scenario import load_scenario
from cvxavoid.transcription import discretization as dz
from cvxavoid.transcription.model import channel_model


def test_both_planners_take_their_mesh_from_discretize(monkeypatch):
    sc = load_scenario("simulation1")
    calls = []
    real = dz.discretize

    def spy(scenario, models, keepouts):
        out = real(scenario, models, keepouts)
        calls.append((models, out))
        return out

    # both planners must call the one function (patched where each looks it up)
    import cvxavoid.convex.planner as planner_mod
    import cvxavoid.free.scp as scp_mod

    monkeypatch.setattr(planner_mod, "discretize", spy)
    monkeypatch.setattr(scp_mod, "discretize", spy)
    one = Planner(sc)
    free = FreeProblem(sc)
    assert len(calls) == 2
    assert one.disc is calls[0][1] and free.mesh is calls[1][1].mesh
    # the free mesh is the shared multi-channel mesh of the lateral and vertical keep-outs:
    # the fine segments and margin follow the lateral (fastest, 4-state) channel, so with the
    # lateral keep-outs only it is the one-sided lateral planner's mesh
    lat = channel_model(sc.vehicle, "lateral", sc.input_limits)
    kos = analyze(sc, 1).keepouts
    alone = real(sc, [lat, channel_model(sc.vehicle, "vertical", sc.input_limits)], kos)
    np.testing.assert_array_equal(alone.mesh.breaks, one.disc.mesh.breaks)
    assert alone.spacing == one.disc.spacing and alone.pad == one.disc.pad
    assert free.disc.options["segment_duration"] == one.disc.options["segment_duration"]


def test_uniform_samples_cover_each_segment_at_the_spacing():
    sc = load_scenario("simulation1")
    p = Planner(sc)
    mesh, (a, b) = p.disc.mesh, p.disc.covered[0]
    t = dz.uniform_samples(mesh, [(a, b)], 14, p.disc.spacing)
    assert t[0] == a and t[-1] == b and np.all(np.diff(t) > 0)
    # no gap wider than a segment's share: spacing or length / 14, whichever is smaller
    seg = mesh.segment_of(0.5 * (t[1:] + t[:-1]))
    h = np.diff(mesh.breaks)[seg]
    assert np.all(np.diff(t) <= np.maximum(np.minimum(p.disc.spacing, h / 14), 0) * (1 + 1e-9))


def test_solving_a_then_b_gives_the_same_b_as_solving_b_first(monkeypatch):
    import dataclasses

    import cvxavoid.convex.planner as planner_mod

    a = load_scenario("simulation1")
    intr = a.intruders[0]
    moved = dataclasses.replace(intr, position=tuple(np.asarray(intr.position) + [0, 1.5, 0]))
    b = a.replace(intruders=(moved,))
    b_first = Planner(a).solve(b)
    # make A's first check find a dip, so that its solve refines the sample times
    ko = analyze(a, 1).keepouts[0]
    real = planner_mod.verify_plan
    pending = {"dip": True}

    def dip_once(*args, **kwargs):
        ver = real(*args, **kwargs)
        return dataclasses.replace(ver, safe=False) if pending.pop("dip", False) else ver

    monkeypatch.setattr(planner_mod, "verify_plan", dip_once)
    monkeypatch.setattr(planner_mod, "_dip_times", lambda *_: np.linspace(ko.t_in, ko.t_out, 9)[1:-1] + 1e-3)
    p = Planner(a)
    samples = p.disc.sample_t.copy()
    res_a = p.solve(a)
    assert res_a.timings["refinements"] == 1 and res_a.mesh["samples"] > len(samples)
    b_after = p.solve(b)
    rounded = ("segment_errors", "mesh_error")  # computed from the solution: equal to rounding
    assert {k: v for k, v in b_after.mesh.items() if k not in rounded} == {
        k: v for k, v in b_first.mesh.items() if k not in rounded}
    assert b_after.mesh["segment_errors"] == pytest.approx(b_first.mesh["segment_errors"], abs=1e-12)
    assert b_after.cost == pytest.approx(b_first.cost, rel=1e-12) and b_after.side == b_first.side
    np.testing.assert_array_equal(p.disc.sample_t, samples)


# --------------------------------------------------------------------------- issue 10
@pytest.fixture(scope="module")
def sim1_plan():
    from cvxavoid.api import plan

    return plan(load_scenario("simulation1"))


def test_segment_errors_match_an_independent_integration(sim1_plan):
    # the exact (augmented expm) flight of each segment against scipy's DOP853 on the same
    # input polynomial: they agree to far below the tolerance, and the estimate is not zero
    from scipy.integrate import solve_ivp
    from scipy.interpolate import BarycentricInterpolator

    from cvxavoid.transcription.error import segment_errors

    sc, traj = sim1_plan.scenario, sim1_plan.trajectories[1]
    model = channel_model(sc.vehicle, "lateral", sc.input_limits)
    est = segment_errors(traj, model)
    for s in np.argsort(est)[-3:]:  # the worst segments
        a, b = traj.breaks[s], traj.breaks[s + 1]
        u = BarycentricInterpolator(traj.collocation_t[s], traj.inputs[s])
        x = BarycentricInterpolator(traj.support_t[s], traj.states[s][:, 0])
        ts = np.linspace(a, b, 33)
        sol = solve_ivp(lambda t, y, u=u: model.A @ y + model.B[:, 0] * u(t), (a, b),
                        traj.states[s][0], t_eval=ts, method="DOP853", rtol=1e-12, atol=1e-12)
        assert np.max(np.abs(sol.y[0] - x(ts))) == pytest.approx(est[s], rel=1e-3, abs=1e-9)
    assert 0 < est.max() <= 1e-4 * sc.safety_distance
    assert sim1_plan.mesh["segment_errors"] == pytest.approx(list(est), rel=1e-9, abs=1e-15)


@pytest.mark.parametrize("degree", [20, 41])
def test_segment_errors_at_high_degree_match_an_independent_integration(degree):
    # one polynomial over the horizon (the paper's set-up): the former augmented exponential
    # carried the input's derivatives at the segment's start and reported 5e16 m at N = 41;
    # scipy's DOP853 on the same input polynomial, at the estimate's comparison points
    # (2 (N + 4) + 1 at degree N), gives the same error
    from scipy.integrate import solve_ivp
    from scipy.interpolate import BarycentricInterpolator

    from cvxavoid.transcription.error import segment_errors

    sc = load_scenario("simulation1")
    res = cached_plan(sc.replace(discretization={"mesh": "single", "degree": degree, "keepout": "nodes"}))
    traj = res.trajectories[1]
    model = channel_model(sc.vehicle, "lateral", sc.input_limits)
    (est,) = segment_errors(traj, model)
    u = BarycentricInterpolator(traj.collocation_t[0], traj.inputs[0])
    x = BarycentricInterpolator(traj.support_t[0], traj.states[0][:, 0])
    ts = np.linspace(0.0, sc.horizon, 2 * (degree + 4) + 1)
    sol = solve_ivp(lambda t, y: model.A @ y + model.B[:, 0] * u(t), (0.0, sc.horizon), traj.states[0][0],
                    t_eval=ts, method="DOP853", rtol=1e-12, atol=1e-12)
    ref = np.max(np.abs(sol.y[0] - x(ts)))
    assert est == pytest.approx(ref, rel=1e-6)
    assert 1e-3 * sc.safety_distance < est < sc.safety_distance  # unresolved, but meaningful
    assert res.verification.mesh_error == est


def test_refine_mesh_raises_degree_where_smooth_and_splits_where_not():
    from cvxavoid.transcription.error import MAX_DEGREE, refine_mesh
    from cvxavoid.transcription.mesh import Mesh

    mesh = Mesh(np.array([0.0, 1.0, 2.0, 3.0]), (7, 7, 11))
    new = refine_mesh(mesh, [1e-6, 3e-4, 1e-1], tol=1e-4)
    # segment 0 meets the tolerance; 1 gets one more point (log(3)/log(7) < 1); 2 would need
    # 3 more (log(1000)/log(11)), beyond MAX_DEGREE: split
    assert new.breaks[:3].tolist() == [0.0, 1.0, 2.0] and new.degrees[:2] == (7, 8)
    assert len(new.degrees) > 3 and all(n <= MAX_DEGREE for n in new.degrees)
    assert new.breaks[-1] == 3.0


def test_bernstein_rows_bound_the_input_polynomial_everywhere():
    from cvxavoid.transcription.lg import bernstein_matrix, interpolation_matrix, lg_nodes

    rng = np.random.default_rng(1)
    x = lg_nodes(7)[0]
    tau = np.linspace(-1, 1, 5001)
    L = interpolation_matrix(x, tau)
    for k in range(40):
        # any polynomial (random node values), and smooth inputs (a sine of up to 3 rad per
        # unit of tau, as a resolved input is on its segment)
        v = rng.normal(size=7) if k < 20 else np.sin(rng.uniform(0.5, 3.0) * x + rng.uniform(0, 6))
        c = bernstein_matrix(x, 4) @ v
        p = L @ v
        # convex hull: the polynomial stays within its coefficients' range
        assert c.min() - 1e-12 <= p.min() and p.max() <= c.max() + 1e-12
        if k >= 20:  # ... which is tight for a smooth one
            assert c.max() - p.max() < 0.05 * (p.max() - p.min())


def test_refinement_meets_the_tolerance_where_the_first_mesh_does_not():
    from cvxavoid.api import plan

    sc = load_scenario("simulation1").replace(discretization={"degree": 5})
    res = plan(sc)
    tol = 1e-4 * sc.safety_distance
    assert res.mesh["rounds"] >= 1 and res.status == "optimal" and res.verification.ok
    assert max(res.mesh["segment_errors"]) <= tol == res.mesh["options"]["mesh_tolerance"] * 25
    # a raised degree or a split segment somewhere
    assert res.mesh["segments"] > Planner(sc).disc.mesh.n_segments or max(res.mesh["degrees"]) > 5


def test_json_result_carries_state_and_breaks(sim1_plan):
    out = sim1_plan.to_dict(samples=101)
    assert len(out["t"]) == len(out["state"]) == len(out["position"]) == 101
    assert out["state_names"] == ["d", "d_dot", "phi", "phi_dot"] and len(out["state"][0]) == 4
    # the state's deviation is the position's offset from the route (independent: geometry)
    t = np.asarray(out["t"])
    left = np.asarray(out["position"]) - sim1_plan.frame.route(t)
    dev = np.abs(np.asarray(out["state"])[:, 0])
    np.testing.assert_allclose(np.linalg.norm(left, axis=1), dev, atol=1e-9)
    assert out["mesh"]["breaks"][0] == 0.0 and out["mesh"]["breaks"][-1] == 60.0


@pytest.mark.slow
def test_random_encounters_pass_the_independent_checks():
    # the checks of benchmarks/random_encounters.py (written independently of the package) on a
    # small seeded subset of its encounters: two of each kind, and the re-solves
    from benchmarks.random_encounters import run

    report = run(10, seed=1, reuse=True, log=None)
    assert report["statuses"] == {"optimal": 10}
    assert report["fail_segment"] == report["fail_input"] == report["fail_separation"] == 0
    assert report["not_verified_optimal"] == 0
    for base in ("wide_lateral", "wide_vertical", "simulation1"):
        assert report[base]["costlier_1e-3"] == report[base]["different_side"] == 0
        assert report[base]["status_differs"] == 0


# --------------------------------------------------------------------------- issue 11 item 5
@pytest.mark.slow
def test_a_long_horizon_plans_the_same_maneuver():
    from cvxavoid.api import plan

    sc = load_scenario("simulation1")
    short, long_ = plan(sc), plan(sc.replace(horizon=2000.0))
    assert long_.status == "optimal" and long_.verification.ok, long_.verification.problems
    # the maneuver needs only the conflict window and its decay: the same cost, up to the
    # discretization (the fine grid is centred on the horizon, so its segments fall elsewhere)
    assert long_.cost == pytest.approx(short.cost, rel=1e-4)
    assert long_.mesh["max_segment_s"] <= 40.0


@pytest.mark.parametrize("horizon", [3600.5, 1e6])
def test_a_horizon_beyond_the_limit_is_rejected_naming_the_field(horizon):
    from cvxavoid.api import plan
    from cvxavoid.exceptions import ScenarioError
    from cvxavoid.scenario import Scenario

    data = load_scenario("simulation1").to_dict() | {"horizon": horizon}
    with pytest.raises(ScenarioError, match=r"horizon: .* longer than the 3600 s"):
        Scenario.from_dict(data)
    with pytest.raises(ScenarioError, match=r"horizon: .* longer than the 3600 s"):
        plan(load_scenario("simulation1").replace(horizon=horizon))


def test_refine_mesh_uses_the_rate_a_raised_segment_showed():
    # segments 1 and 2 had their degree raised last round: segment 1's error fell by 6x for
    # 3 more points (a factor 1.8 per point, not 10), so it needs ceil(log(4) / log(1.8)) = 3
    # points, beyond MAX_DEGREE = 12: split; segment 2's error did not fall: split. Segment
    # 0 (not raised before) follows the spectral rule: 11 -> 12.
    from cvxavoid.transcription.error import MIN_DEGREE, refine_mesh
    from cvxavoid.transcription.mesh import Mesh

    before = Mesh(np.array([0.0, 1.0, 2.0, 3.0]), (11, 7, 7))
    mesh = Mesh(np.array([0.0, 1.0, 2.0, 3.0]), (11, 10, 9))
    new = refine_mesh(mesh, [5e-4, 4e-4, 2e-4], tol=1e-4, previous=(before, [5e-4, 24e-4, 2e-4]))
    assert new.degrees[0] == 12 and new.breaks[1] == 1.0
    assert all(n == MIN_DEGREE for n in new.degrees[1:]) and len(new.degrees) >= 5
    assert 2.0 in new.breaks.tolist() and new.breaks[-1] == 3.0
    # without the history: the spectral rule raises both (log(4) / log(10) < 1)
    assert refine_mesh(mesh, [5e-4, 4e-4, 2e-4], tol=1e-4).degrees == (12, 11, 10)


@pytest.mark.parametrize("name", ["simulation1", "vertical_crossing"])
def test_resolution_is_the_fresh_discretizations_fine_region_with_or_without_the_time_scales(name):
    # the planner passes its time scales (computed once); the fine region and options must be
    # those discretize builds for the same keep-outs, and those resolution computes itself
    sc = load_scenario(name)
    model = channel_model(sc.vehicle, sc.maneuver, sc.input_limits)
    kos = analyze(sc, 1 if sc.maneuver == "lateral" else 2).keepouts
    disc = dz.discretize(sc, model, kos)
    scales = dz.time_scales(sc, model)
    assert dz.resolution(sc, model, kos, scales) == dz.resolution(sc, model, kos) == (disc.options, disc.fine)
    assert disc.fine  # an auto mesh with a fine region: the test can fail
    assert scales[0] > 0.0 and scales[1] > 0.0
