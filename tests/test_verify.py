"""The solver-independent verification, against brute force.

References: the trajectory's polynomials evaluated segment by segment with
``lg.interpolation_matrix`` (the plain Lagrange formula, not the vectorized evaluator the
verification uses) on dense grids, refined by scipy's scalar minimization; the verification
itself samples nothing (Chebyshev bounds per piece, branch and bound).
"""

import dataclasses

import numpy as np
import pytest
from helpers import cached_plan
from scipy.optimize import minimize_scalar

from cvxavoid.convex.planner import Planner
from cvxavoid.encounter.analysis import analyze
from cvxavoid.encounter.geometry import RelativePath, RelativeTrack, route_frame
from cvxavoid.encounter.paths import SampledPath
from cvxavoid.scenario import Scenario, Track, load_scenario
from cvxavoid.transcription.lg import interpolation_matrix, support_points
from cvxavoid.transcription.trajectory import ChannelTrajectory
from cvxavoid.verification.polynomial import ROUND_RTOL, minimize
from cvxavoid.verification.verify import DENSE_SAMPLES, DIP_SAMPLES, RESIDUAL_TOL, dip_times, verify_plan


@pytest.fixture(scope="module")
def solved():
    sc = load_scenario("two_intruders")
    p = Planner(sc)
    res = p.solve()
    return sc, p, res, analyze(sc, p.axis)


def brute_force(traj, t):
    """States and inputs at ``t`` segment by segment with the plain Lagrange matrices."""
    seg = np.clip(np.searchsorted(traj.breaks, t, side="right") - 1, 0, len(traj.states) - 1)
    X, U = np.empty((len(t), traj.states[0].shape[1])), np.empty(len(t))
    for s in np.unique(seg):
        sel = seg == s
        a, b = traj.breaks[s], traj.breaks[s + 1]

        def tau(x, a=a, b=b):
            return 2 * (x - a) / (b - a) - 1

        X[sel] = interpolation_matrix(tau(traj.support_t[s]), tau(t[sel])) @ traj.states[s]
        U[sel] = interpolation_matrix(tau(traj.collocation_t[s]), tau(t[sel])) @ traj.inputs[s]
    return X, U


def fine_minimum(separation, t_grid, refine=10):
    """Separation minimum: the dense grid, then scipy's bounded scalar minimization between the
    neighbours of the grid's ``refine`` lowest local minima."""
    s = separation(t_grid)
    best = int(np.argmin(s))
    local = np.flatnonzero((s[1:-1] <= s[:-2]) & (s[1:-1] <= s[2:])) + 1
    value, where = float(s[best]), float(t_grid[best])
    for j in np.r_[best, local[np.argsort(s[local])[:refine]]]:
        lo, hi = t_grid[max(j - 1, 0)], t_grid[min(j + 1, len(t_grid) - 1)]
        r = minimize_scalar(lambda x: float(separation(np.array([x]))[0]), bounds=(lo, hi),
                            method="bounded", options={"xatol": 1e-13})
        if r.fun < value:
            value, where = float(r.fun), float(r.x)
    return value, where, float(s.min())


def test_evaluation_and_operators_match_brute_force(solved):
    _, p, res, _ = solved
    traj = res.trajectories[p.axis]
    rng = np.random.default_rng(1)
    # random times, the breaks and every node (exact hits)
    t = np.concatenate([rng.uniform(0, traj.breaks[-1], 4000), traj.breaks, *traj.support_t])
    X, U = brute_force(traj, t)
    scale_x, scale_u = np.abs(X).max(axis=0), np.abs(U).max()
    assert np.all(np.abs(traj.states_at(t) - X).max(axis=0) <= 1e-12 * scale_x)
    assert np.abs(traj.inputs_at(t) - U).max() <= 1e-12 * scale_u
    assert np.abs(traj.states_at(t, state=0) - X[:, 0]).max() <= 1e-12 * scale_x[0]
    assert np.all(np.abs(traj.operator(t) @ traj.node_values() - X).max(axis=0) <= 1e-12 * scale_x)
    assert np.abs(traj.operator(t, "inputs") @ traj.node_values("inputs") - U).max() <= 1e-12 * scale_u


def _plan_separation(traj, axis, track):
    """Separation from ``track`` of the plan's own polynomials (brute-force evaluation)."""

    def sep(t):
        dev = np.zeros((len(t), 3))
        dev[:, axis] = brute_force(traj, t)[0][:, 0]
        return np.linalg.norm(dev - track.at(t), axis=1)

    return sep


def test_continuous_separation_matches_a_fine_minimization(solved):
    sc, p, res, enc = solved
    traj = res.trajectories[p.axis]
    t = np.linspace(0.0, sc.horizon, 5 * DENSE_SAMPLES)
    ver = res.verification
    for got, when, tr in zip(ver.separations, ver.separation_times, enc.tracks, strict=True):
        ref, _, sampled = fine_minimum(_plan_separation(traj, p.axis, tr), t)
        # exact over continuous time: at or below any sample, and the scalar minimum to 1e-9 r
        assert got <= sampled + 1e-12 * sc.safety_distance
        assert got == pytest.approx(ref, abs=1e-9 * sc.safety_distance)
        assert _plan_separation(traj, p.axis, tr)(np.array([when]))[0] == pytest.approx(got, abs=1e-12)


def test_a_dip_between_samples_is_found(solved):
    sc, p, res, enc = solved
    traj = res.trajectories[p.axis]
    # move the plan sideways by a smooth bump at the first intruder's closest approach: the
    # node values change, so the polynomial dips by ~0.5 m towards that intruder
    k = int(np.argmin(res.verification.separations))
    tk = res.verification.separation_times[k]
    side = np.sign(enc.tracks[k].at(tk)[p.axis] - traj.deviation_at([tk])[0])
    states = []
    for ts, x in zip(traj.support_t, traj.states, strict=True):
        bump = 0.5 * np.exp(-(((ts - tk) / 0.3) ** 2))
        states.append(np.column_stack([x[:, 0] + side * bump, x[:, 1:]]))
    bad = dataclasses.replace(traj, states=states)
    ver = verify_plan({p.axis: bad}, {p.axis: p.model}, enc.tracks, sc.safety_distance, sc.horizon)
    # the planner's re-sampling times: the grid points of the dips, as sampling finds them
    grid = np.linspace(0.0, sc.horizon, DIP_SAMPLES)
    dips = dip_times({p.axis: bad}, enc.tracks, sc.safety_distance, sc.horizon, 1e-5)
    for got, tr in zip(dips, enc.tracks, strict=True):
        sampled = grid[_plan_separation(bad, p.axis, tr)(grid) < sc.safety_distance * (1 - 1e-5)]
        assert np.array_equal(got, sampled)
    assert len(dips[k]) > 100
    assert not ver.safe and not ver.ok
    assert ver.min_separation < sc.safety_distance - 0.3
    assert any("separation" in s for s in ver.problems)
    # the bump breaks the collocation equations too
    assert ver.dynamics_residual > 1e3 * RESIDUAL_TOL


def test_input_limit_and_boundary_violations_are_reported(solved):
    sc, p, res, enc = solved
    traj = res.trajectories[p.axis]
    lo, hi = p.model.input_bounds
    inputs = [u.copy() for u in traj.inputs]
    inputs[len(inputs) // 2][0] = hi + 0.1
    ver = verify_plan({p.axis: dataclasses.replace(traj, inputs=inputs)}, {p.axis: p.model}, enc.tracks,
                      sc.safety_distance, sc.horizon)
    assert ver.input_violation == pytest.approx(0.1) and not ver.ok
    assert any("input limits" in s for s in ver.problems)
    moved = dataclasses.replace(traj, terminal_state=traj.terminal_state + 1e-3)
    ver = verify_plan({p.axis: moved}, {p.axis: p.model}, enc.tracks, sc.safety_distance, sc.horizon)
    assert ver.boundary_error > RESIDUAL_TOL and any("boundary" in s for s in ver.problems)


def test_plans_on_alternating_meshes_verify_as_fresh_ones():
    # the mesh error operators are cached per mesh: plans on two meshes verified alternately
    # give the answers of a fine minimization, and the same as their own first verification
    plans = []
    for name in ("simulation1", "oblique_left"):
        sc = load_scenario(name)
        p = Planner(sc)
        plans.append((sc, p, p.solve()))
    for sc, p, res in plans + plans[::-1]:
        enc = analyze(sc, p.axis)
        traj = res.trajectories[p.axis]
        ver = verify_plan({p.axis: traj}, {p.axis: p.model}, enc.tracks, sc.safety_distance, sc.horizon)
        t = np.linspace(0.0, sc.horizon, 2 * DENSE_SAMPLES)
        ref = min(fine_minimum(_plan_separation(traj, p.axis, tr), t)[0] for tr in enc.tracks)
        assert ver.min_separation == pytest.approx(ref, abs=1e-9 * sc.safety_distance)
        assert ver.min_separation == res.verification.min_separation
        assert ver.segment_errors == res.verification.segment_errors


# --- synthetic plans: random continuous piecewise polynomials against random intruders -------


def synthetic_trajectory(rng, breaks, degrees, scale, n_states=2):
    """A continuous piecewise-polynomial plan with random node values (no dynamics): each
    segment starts where the previous one's polynomial ends."""
    support_t, states, colloc_t, inputs = [], [], [], []
    start = None
    for a, b, N in zip(breaks[:-1], breaks[1:], degrees, strict=True):
        tau = support_points(N)
        x = rng.normal(scale=scale, size=(N + 1, n_states))
        if start is not None:
            x[0] = start
        start = interpolation_matrix(tau, np.array([1.0])) @ x
        support_t.append(a + (tau + 1) / 2 * (b - a))
        colloc_t.append(support_t[-1][1:])
        states.append(x)
        inputs.append(rng.normal(size=N))
    return ChannelTrajectory(np.asarray(breaks, float), support_t, states, colloc_t, inputs, start[0])


def random_case(rng, curved=False):
    T = 10.0
    S = int(rng.integers(1, 6))
    breaks = np.r_[0.0, np.sort(rng.uniform(0.0, T, S - 1)), T]
    axes = [1, 2] if rng.random() < 0.3 else [int(rng.choice([1, 2]))]
    trajs = {ax: synthetic_trajectory(rng, breaks, [int(rng.integers(2, 13)) for _ in range(S)], 3.0)
             for ax in axes}
    tc = rng.uniform(2.0, 8.0)  # closest approach near the middle, a few metres off
    w = rng.normal(scale=rng.choice([2.0, 20.0]), size=3)
    q0 = rng.normal(scale=4.0, size=3) - tc * w
    if not curved:
        return trajs, RelativeTrack(q0, w), T
    own = Scenario(own=Track((0, 0, 0), (10.0, 0, 0)), intruders=(), safety_distance=1.0, horizon=T)
    frame = route_frame(own)
    t = np.sort(rng.uniform(-2.0, T + 2.0, int(rng.integers(2, 8))))
    pos = frame.route(t) + (q0 + t[:, None] * w + rng.normal(scale=3.0, size=(len(t), 3))) @ frame.axes
    vel = frame.v + (w + rng.normal(scale=3.0, size=(len(t), 3))) @ frame.axes
    return trajs, RelativePath(SampledPath(t, pos, vel), frame), T


def _brute_separation(trajs, track):
    def sep(t):
        dev = np.zeros((len(t), 3))
        for ax, tr in trajs.items():
            dev[:, ax] = brute_force(tr, t)[0][:, 0]
        return np.linalg.norm(dev - track.at(t), axis=1)  # inf where a path is absent

    return sep


@pytest.mark.parametrize("curved", [False, True])
def test_separation_against_a_fine_minimization_on_random_cases(curved):
    rng = np.random.default_rng(7 + curved)
    models = {1: None, 2: None}
    worst = 0.0
    for _ in range(120 if not curved else 80):
        trajs, track, T = random_case(rng, curved)
        got_sep, got_t = _separation_only(trajs, models, track, T)
        # the reference grid: 2001 points per piece (random node values make steep polynomials),
        # over the time a curved intruder is present
        cuts = np.unique(np.concatenate([tr.breaks for tr in trajs.values()]
                                        + ([track.path.t, track.path.span] if curved else [])))
        lo, hi = (max(track.path.span[0], 0.0), min(track.path.span[1], T)) if curved else (0.0, T)
        cuts = np.unique(np.clip(cuts, lo, hi))
        if len(cuts) < 2:  # a path never present
            assert got_sep == np.inf
            continue
        grid = np.unique(np.concatenate([np.linspace(x, y, 2001)
                                         for x, y in zip(cuts[:-1], cuts[1:], strict=True)]))
        ref, _, sampled = fine_minimum(_brute_separation(trajs, track), grid, refine=4)
        assert got_sep <= sampled + 1e-12 * max(1.0, sampled)
        assert got_sep == pytest.approx(ref, abs=1e-9 * max(1.0, ref))
        assert _brute_separation(trajs, track)(np.array([got_t]))[0] == pytest.approx(got_sep, abs=1e-9)
        worst = max(worst, ref - got_sep)
    assert worst >= 0.0


def _separation_only(trajs, models, track, T):
    """The verification's separation of one intruder (its other checks need a model)."""
    from cvxavoid.verification.verify import _Pieces

    value, t = minimize(*_Pieces(trajs, T).squared_distance(track))
    return float(np.sqrt(value)), t


@pytest.mark.parametrize("degree", [20, 41])
def test_separation_of_one_high_degree_polynomial_against_a_fine_minimization(degree):
    # the paper's set-up, one polynomial over the horizon: the squared distance has degree 2N.
    # Bernstein coefficients from values lost 18 digits at degree 82 and reported 24.0959 m at
    # N = 41, above the true minimum (24.0845 m: the sampled verification of 5bc5040, DESIGN.md)
    sc = load_scenario("simulation1")
    res = cached_plan(sc.replace(discretization={"mesh": "single", "degree": degree, "keepout": "nodes"}))
    (axis, traj), = res.trajectories.items()
    assert len(traj.inputs) == 1 and len(traj.inputs[0]) == degree
    enc = analyze(sc, axis)
    t = np.linspace(0.0, sc.horizon, 5 * DENSE_SAMPLES)
    ref, _, sampled = fine_minimum(_plan_separation(traj, axis, enc.tracks[0]), t)
    got = res.verification.min_separation
    assert got <= sampled + 1e-12 * sc.safety_distance
    assert got == pytest.approx(ref, abs=1e-9 * sc.safety_distance)


def test_separation_on_random_high_degree_plans_against_a_fine_minimization():
    rng = np.random.default_rng(11)
    for _ in range(12):
        T = 10.0
        S = int(rng.integers(1, 3))
        breaks = np.r_[0.0, np.sort(rng.uniform(0.0, T, S - 1)), T]
        traj = synthetic_trajectory(rng, breaks, [int(rng.integers(25, 61)) for _ in range(S)], 3.0)
        tc = rng.uniform(2.0, 8.0)
        w = rng.normal(scale=rng.choice([2.0, 20.0]), size=3)
        track = RelativeTrack(rng.normal(scale=4.0, size=3) - tc * w, w)
        got, _ = _separation_only({1: traj}, {1: None}, track, T)
        grid = np.unique(np.concatenate([np.linspace(x, y, 20001)
                                         for x, y in zip(breaks[:-1], breaks[1:], strict=True)]))
        ref, _, sampled = fine_minimum(_brute_separation({1: traj}, track), grid, refine=20)
        assert got <= sampled + 1e-12 * max(1.0, sampled)
        assert got == pytest.approx(ref, abs=1e-9 * max(1.0, ref))


def test_minimize_against_dense_evaluation_of_random_chebyshev_polynomials():
    # random Chebyshev series up to degree 90 (numpy's chebval as the independent evaluator):
    # the minimum is attained, never above the dense grid's, and within atol of the truth
    from numpy.polynomial import chebyshev as npcheb

    rng = np.random.default_rng(3)
    for _ in range(300):
        q, K = int(rng.integers(1, 91)), int(rng.integers(1, 6))
        a = 3.0 * np.arange(K) + rng.uniform(-1.0, 0.0, K)  # disjoint pieces
        b = a + rng.uniform(0.1, 2.0, K)
        c = rng.normal(size=(K, q + 1)) * rng.choice([1e-3, 1.0, 1e3]) / (1 + np.arange(q + 1))

        def value(t, c=c, a=a, b=b):
            k = np.clip(np.searchsorted(b, t, side="left"), 0, len(a) - 1)  # pieces are disjoint
            x = np.clip((2 * t - a[k] - b[k]) / (b[k] - a[k]), -1.0, 1.0)
            return np.array([npcheb.chebval(xi, c[ki]) for xi, ki in zip(x, k, strict=True)])

        scale = np.abs(c).sum(axis=1).max()
        allowance = ROUND_RTOL * (q + 1) * scale  # the coefficients' rounding, documented
        got, where = minimize([(c, a, b)], value)
        dense = min(npcheb.chebval(np.linspace(-1, 1, 20001), c[k]).min() for k in range(K))
        assert got <= dense + 1e-12 * scale
        assert got >= dense - 1e-4 * scale  # the grid is within this of the truth
        assert value(np.array([where]))[0] == pytest.approx(got, abs=allowance)
        # a floor below every lower bound is certified without a search
        assert minimize([(c, a, b)], value, floor=float(c[:, 0].min() - scale) - 1.0) is None


def test_a_dip_shorter_than_a_dense_grid_step_is_caught():
    # the own UAV swerves towards a stationary intruder on a 2 ms segment that sits between two
    # points of a 20 001-point grid: every sample (grid and breaks) keeps r, the polynomial does not
    T, r = 60.0, 25.0
    step = T / (DENSE_SAMPLES - 1)
    a = 30.0 + 0.2 * step
    b = a + 0.6 * step
    breaks = [0.0, a, b, T]
    N = 6
    support_t, states, colloc_t, inputs = [], [], [], []
    for s0, s1 in zip(breaks[:-1], breaks[1:], strict=True):
        tau = support_points(N)
        x = np.zeros((N + 1, 4))
        if s0 == a:
            x[:, 0] = 0.5 * (1 - tau**2)  # a 0.5 m bump, zero at both ends
        support_t.append(s0 + (tau + 1) / 2 * (s1 - s0))
        colloc_t.append(support_t[-1][1:])
        states.append(x)
        inputs.append(np.zeros(N))
    traj = ChannelTrajectory(np.array(breaks), support_t, states, colloc_t, inputs, np.zeros(4))
    track = RelativeTrack(np.array([0.0, r + 0.2, 0.0]), np.zeros(3))  # beside the route, at rest
    model = Planner(load_scenario("simulation1")).model
    grid = np.union1d(np.linspace(0.0, T, DENSE_SAMPLES), breaks)
    sampled = _brute_separation({1: traj}, track)(grid).min()
    assert sampled >= r + 0.2 - 1e-12
    ver = verify_plan({1: traj}, {1: model}, [track], r, T)
    assert not ver.safe and any("separation" in s for s in ver.problems)
    assert ver.min_separation == pytest.approx(r + 0.2 - 0.5, abs=1e-9)
    assert ver.min_separation_time == pytest.approx((a + b) / 2, abs=1e-9)
    # the planner's re-sampling finds it too (times inside the dip)
    (dip,) = dip_times({1: traj}, [track], r, T, 1e-5)
    assert len(dip) and np.all(_brute_separation({1: traj}, track)(dip) < r)


@pytest.mark.parametrize("kind", ["inputs", "attitude"])
def test_an_overshoot_between_lg_points_is_caught(solved, kind):
    # values within the limits at every node, the polynomial beyond them between the nodes
    sc, p, res, enc = solved
    traj = res.trajectories[p.axis]
    lo, hi = p.model.input_bounds
    k = len(traj.inputs) // 2
    N = len(traj.inputs[k])
    if kind == "inputs":
        inputs = [u.copy() for u in traj.inputs]
        inputs[k] = hi * 0.99 * (-1.0) ** np.arange(N)  # alternating: rings between the LG points
        bad = dataclasses.replace(traj, inputs=inputs)
        limit = None
    else:
        state = p.model.attitude_state
        states = [x.copy() for x in traj.states]
        states[k][:, state] = 0.099 * (-1.0) ** np.arange(N + 1)
        bad = dataclasses.replace(traj, states=states)
        limit = 0.1
    t = np.union1d(np.linspace(traj.breaks[k], traj.breaks[k + 1], 200_001),
                   np.linspace(0.0, sc.horizon, 400_001))

    def minus_excess(x):
        X, U = brute_force(bad, x)
        phi = X[:, p.model.attitude_state]
        over = np.maximum(U - hi, lo - U) if kind == "inputs" else np.abs(phi) - limit
        return -over

    ref = -fine_minimum(minus_excess, t)[0]
    assert ref > 0.1 * (hi if kind == "inputs" else limit)  # far beyond: a real overshoot
    ver = verify_plan({p.axis: bad}, {p.axis: p.model}, enc.tracks, sc.safety_distance, sc.horizon,
                      limit, limit_rtol=1e-3)
    got = ver.input_overshoot if kind == "inputs" else ver.attitude_violation
    assert got >= ref - 1e-12 and got == pytest.approx(ref, rel=1e-8)
    assert ver.input_violation <= (0.0 if kind == "inputs" else 1.0)  # the nodes are within
    assert any(("input polynomial" if kind == "inputs" else "attitude") in s for s in ver.problems)


# --- the compiled kernels against their NumPy twins ------------------------------------------


def _both(fn):
    """``fn()`` with the kernels compiled and with their NumPy twins."""
    from cvxavoid.transcription import error
    from cvxavoid.verification import polynomial

    if polynomial._kernel() is None:
        pytest.skip("numba is not installed: only the NumPy twins run")
    out = []
    for compiled in (True, False):
        saved = polynomial.COMPILED, error.COMPILED
        polynomial.COMPILED = error.COMPILED = compiled
        try:
            out.append(fn())
        finally:
            polynomial.COMPILED, error.COMPILED = saved
    return out


def test_compiled_minimize_and_bounds_match_their_numpy_twins():
    # mixed degrees in one call (padded rows in the kernel), degrees past the Bernstein hull's
    # (the monotone bound), floors, and random plans against straight and curved intruders
    from numpy.polynomial import chebyshev as npcheb

    from cvxavoid.verification.polynomial import excess_bound
    from cvxavoid.verification.verify import _Pieces

    rng = np.random.default_rng(5)
    for trial in range(60):
        groups, t0 = [], 0.0
        for _ in range(int(rng.integers(1, 4))):
            q, K = int(rng.integers(0, 50)), int(rng.integers(1, 5))
            a = t0 + 3.0 * np.arange(K)
            t0 = a[-1] + 3.0
            c = rng.normal(size=(K, q + 1)) / (1 + np.arange(q + 1)) ** rng.uniform(0.0, 3.0)
            groups.append((c, a, a + rng.uniform(0.1, 2.0, K)))

        def value(t, groups=groups):
            out = []
            for ti in np.atleast_1d(t):
                for c, a, b in groups:
                    k = np.flatnonzero((a <= ti) & (ti <= b))
                    if len(k):
                        x = (2 * ti - a[k[0]] - b[k[0]]) / (b[k[0]] - a[k[0]])
                        out.append(npcheb.chebval(x, c[k[0]]))
                        break
            return np.array(out)

        floor = None if trial % 3 else float(rng.normal())
        got, ref = _both(lambda g=groups, v=value, f=floor: minimize(g, v, floor=f))
        scale = max(np.abs(c).sum(axis=1).max() for c, _, _ in groups)
        atol = 1e-12 * max(np.abs(c).max() for c, _, _ in groups)
        if ref is None or got is None:
            assert got is None and ref is None
            continue
        assert got[0] == pytest.approx(ref[0], abs=atol + 1e-13 * scale)
        for c, _, _ in groups:
            lo, hi = np.sort(rng.normal(size=2))
            over, over_ref = _both(lambda c=c, lo=lo, hi=hi: excess_bound(c, lo, hi))
            assert over == pytest.approx(over_ref, abs=1e-13 * (scale + abs(lo) + abs(hi)))
    for curved in (False, True):
        for _ in range(20):
            trajs, track, T = random_case(rng, curved)
            got, ref = _both(lambda trajs=trajs, track=track, T=T:
                             minimize(*_Pieces(trajs, T).squared_distance(track)))
            assert got[0] == pytest.approx(ref[0], rel=1e-11, abs=1e-11)


def test_compiled_verification_matches_its_numpy_twin(solved):
    # the planner's plan (one degree) and a random plan of mixed degrees on its model
    sc, p, res, enc = solved
    rng = np.random.default_rng(9)
    breaks = np.r_[0.0, np.sort(rng.uniform(0.0, sc.horizon, 7)), sc.horizon]
    mixed = synthetic_trajectory(rng, breaks, [int(rng.integers(2, 13)) for _ in range(8)], 3.0, n_states=4)
    for traj in (res.trajectories[p.axis], mixed):
        got, ref = _both(lambda traj=traj: verify_plan(
            {p.axis: traj}, {p.axis: p.model}, enc.tracks, sc.safety_distance, sc.horizon, 0.3,
            limit_rtol=1e-3, mesh_tolerance=0.05))
        # the exact evaluation from the node values, at random times, the breaks and the nodes
        from cvxavoid.transcription.error import node_groups
        from cvxavoid.verification.verify import _evaluator

        t = np.concatenate([rng.uniform(0.0, sc.horizon, 50), traj.breaks, np.concatenate(traj.support_t)])
        for kind, column in (("states", 0), ("states", 2), ("inputs", 0)):
            got_v, ref_v = _both(lambda t=t, traj=traj, kind=kind, column=column:
                                 _evaluator(traj, node_groups(traj), kind, column)(t))
            X, U = brute_force(traj, t)
            np.testing.assert_allclose(got_v, ref_v, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(ref_v, X[:, column] if kind == "states" else U, rtol=1e-9, atol=1e-9)
        # the exact squared distance to each straight intruder (one compiled pass: _distance_loops)
        from cvxavoid.verification.verify import _Pieces

        for track in [tr for tr in enc.tracks if not isinstance(tr, RelativePath)]:
            got_d, ref_d = _both(lambda t=t, traj=traj, track=track: _Pieces(
                {p.axis: traj}, sc.horizon, {p.axis: node_groups(traj)}).squared_distance(track)[1](t))
            np.testing.assert_allclose(got_d, ref_d, rtol=1e-13)
            np.testing.assert_allclose(ref_d, np.sum((brute_force(traj, t)[0][:, :1] * np.eye(3)[p.axis]
                                                      - track.at(t)) ** 2, axis=1), rtol=1e-9)
        assert ref.problems  # both roll past 0.3 rad (the linear model leaves the roll free)
        assert [s.split(" ")[0] for s in got.problems] == [s.split(" ")[0] for s in ref.problems]
        for key, value in ref.to_dict().items():
            if key != "problems":
                np.testing.assert_allclose(getattr(got, key), value, rtol=1e-10, atol=1e-12, err_msg=key)


def test_one_compiled_pass_matches_the_checks_kernel_by_kernel(solved):
    # _one_pass (one compiled call) against _checks (the same kernels, NumPy between them) on
    # the planner's plan (two intruders) and random one-degree plans, with and without an
    # attitude limit (a tight one: the extremum searched past the bounds' allowance)
    from cvxavoid.verification.verify import _checks, _one_pass

    sc, p, res, enc = solved
    rng = np.random.default_rng(11)
    trajs = [res.trajectories[p.axis]]
    for S in (1, 5, 12):
        breaks = np.r_[0.0, np.sort(rng.uniform(0.0, sc.horizon, S - 1)), sc.horizon]
        trajs.append(synthetic_trajectory(rng, breaks, [int(rng.integers(2, 13))] * S, 3.0, n_states=4))
    for traj in trajs:
        for limit in (None, 0.3, 1e-3):
            args = ({p.axis: traj}, {p.axis: p.model}, enc.tracks, sc.safety_distance)
            got = _one_pass(*args, limit)
            if got is None:
                pytest.skip("numba is not installed: no compiled pass")
            ref = _checks(*args, sc.horizon, limit)
            assert len(got) == len(ref) == 10
            for g, r in zip(got, ref, strict=True):
                np.testing.assert_allclose(g, r, rtol=1e-13, atol=0.0)
    # the plans it does not take: several channels, mixed degrees, a curved intruder
    mixed = synthetic_trajectory(rng, np.array([0.0, 20.0, sc.horizon]), [4, 6], 3.0, n_states=4)
    curved = random_case(np.random.default_rng(3), curved=True)[1]
    for plan, tracks in (({1: trajs[1], 2: trajs[1]}, enc.tracks), ({p.axis: mixed}, enc.tracks),
                         ({p.axis: trajs[1]}, [curved])):
        assert _one_pass(plan, {a: p.model for a in plan}, tracks, sc.safety_distance, None) is None


@pytest.mark.parametrize(("limit", "value"), [("MAX_ROUNDS", 0), ("MAX_PIECES", 0), ("ROUND_RTOL", 1e-9)])
def test_one_compiled_pass_reads_the_limits_at_each_call(solved, monkeypatch, limit, value):
    # the constants of minimize and the bounds are read per call, as the kernel-by-kernel path
    # reads them (nothing of them kept in the per-mesh tables)
    from cvxavoid.verification import polynomial
    from cvxavoid.verification.verify import _checks, _one_pass

    sc, p, res, enc = solved
    args = ({p.axis: res.trajectories[p.axis]}, {p.axis: p.model}, enc.tracks, sc.safety_distance)
    if _one_pass(*args, 0.3) is None:  # also lays the mesh's tables out before the change
        pytest.skip("numba is not installed: no compiled pass")
    monkeypatch.setattr(polynomial, limit, value)
    got, ref = _one_pass(*args, 0.3), _checks(*args, sc.horizon, 0.3)
    for g, r in zip(got, ref, strict=True):
        np.testing.assert_allclose(g, r, rtol=1e-13, atol=0.0)
    if limit != "ROUND_RTOL":  # stopped early: a bound below the minimum, not the minimum
        assert min(got[8]) < res.verification.min_separation * (1 - 1e-9)


def test_one_compiled_pass_keeps_no_table_of_another_model(solved):
    # the same mesh with another model (input limits, dynamics): the tables follow the model,
    # the results those of the kernel-by-kernel path
    from cvxavoid.verification.verify import _checks, _one_pass

    sc, p, res, enc = solved
    traj = res.trajectories[p.axis]
    lo, hi = p.model.input_bounds
    models = [p.model, dataclasses.replace(p.model, input_bounds=(0.5 * lo, 0.5 * hi)),
              dataclasses.replace(p.model, A=2.0 * p.model.A)]
    for model in models + models[:1]:
        args = ({p.axis: traj}, {p.axis: model}, enc.tracks, sc.safety_distance)
        got = _one_pass(*args, None)
        if got is None:
            pytest.skip("numba is not installed: no compiled pass")
        for g, r in zip(got, _checks(*args, sc.horizon, None), strict=True):
            np.testing.assert_allclose(g, r, rtol=1e-13, atol=0.0)
    halved = _one_pass({p.axis: traj}, {p.axis: models[1]}, enc.tracks, sc.safety_distance, None)
    faster = _one_pass({p.axis: traj}, {p.axis: models[2]}, enc.tracks, sc.safety_distance, None)
    assert halved[6] > 0.1 * hi  # the planned input now exceeds the halved limits
    assert faster[0] > 1e3 * RESIDUAL_TOL  # the plan does not follow the doubled dynamics
