"""Gauss pseudospectral transcription against an analytic fixed-end LQ solution, and its
trajectories against an independent interpolation of the solution vector.

Reference: the two-point boundary-value problem of Pontryagin's conditions solved exactly by
the matrix exponential of the Hamiltonian (tests/helpers.py::lq_bvp).
"""

import pickle

import numpy as np
import pytest
from helpers import lq_bvp, solve_unconstrained, wide_model
from scipy.interpolate import BarycentricInterpolator

from cvxavoid.scenario import Weights
from cvxavoid.transcription.collocation import Transcription
from cvxavoid.transcription.lg import lg_nodes, support_points
from cvxavoid.transcription.mesh import Mesh
from cvxavoid.transcription.scaling import channel_scaling
from cvxavoid.transcription.trajectory import ChannelTrajectory

CASES = [("vertical", [1.0, 0.0], 3.0), ("lateral", [1.0, 0.0, 0.0, 0.0], 2.0)]


@pytest.mark.parametrize("channel,x0,T", CASES)
def test_spectral_convergence_single_interval(channel, x0, T):
    model, w = wide_model(channel), Weights()
    exact, _ = lq_bvp(model, w, x0, T)
    errs = [abs(solve_unconstrained(model, w, x0, horizon=T, n=n)[2] / exact - 1) for n in (4, 8, 12)]
    # exponential convergence: each +4 points gains orders of magnitude
    assert errs[1] < errs[0] / 100 and errs[2] < max(errs[1] / 100, 1e-12)
    assert solve_unconstrained(model, w, x0, horizon=T, n=20)[2] == pytest.approx(exact, rel=1e-10)


@pytest.mark.parametrize("channel,x0,T", CASES)
def test_multi_interval_matches_and_states_are_continuous(channel, x0, T):
    model, w = wide_model(channel), Weights()
    exact, at = lq_bvp(model, w, x0, T)
    mesh = Mesh(np.array([0.0, 0.3, 0.7, 1.2, T]), (8, 8, 8, 10))
    tr, sol, cost = solve_unconstrained(model, w, x0, mesh=mesh)
    assert cost == pytest.approx(exact, rel=1e-7)
    traj = tr.unpack(sol.z)
    t = np.linspace(0, T, 301)
    x_exact, _, u_exact = at(t)
    scale = np.abs(x_exact).max(axis=0)
    assert np.all(np.abs(traj.states_at(t) - x_exact).max(axis=0) <= 1e-5 * scale)
    assert np.abs(traj.inputs_at(t) - u_exact).max() <= 1e-4 * np.abs(u_exact).max()
    assert np.abs(traj.terminal_state).max() < 1e-9


@pytest.mark.parametrize("channel,x0,T", CASES)
def test_costates_from_duals(channel, x0, T):
    # lambda(tau_k) = Lambda_k / w_k + Lambda_F (Benson 2006), here against the analytic costate
    model, w = wide_model(channel), Weights()
    _, at = lq_bvp(model, w, x0, T)
    for mesh in (None, Mesh(np.array([0.0, 0.8, T]), (14, 14))):
        tr, sol, _ = solve_unconstrained(model, w, x0, mesh=mesh, horizon=T, n=18)
        t, lam = tr.costates(sol.eq_duals)
        _, lam_exact, _ = at(t)
        assert np.abs(lam - lam_exact).max() <= 1e-5 * np.abs(lam_exact).max()


def test_osqp_matches_clarabel_on_lq():
    model, w = wide_model("lateral"), Weights()
    c1 = solve_unconstrained(model, w, [1.0, 0, 0, 0], horizon=2.0, n=14)[2]
    c2 = solve_unconstrained(model, w, [1.0, 0, 0, 0], horizon=2.0, n=14, solver="OSQP")[2]
    assert c2 == pytest.approx(c1, rel=1e-4)


def _per_segment_reference(breaks, t, node_t, values):
    """Independent evaluation: scipy's barycentric interpolant of each segment's node values,
    each time on the segment that contains it (the later one at a break)."""
    seg = np.clip(np.searchsorted(breaks, t, side="right") - 1, 0, len(node_t) - 1)
    out = np.empty((len(t),) + values[0].shape[1:])
    for s in range(len(node_t)):
        sel = seg == s
        out[sel] = BarycentricInterpolator(node_t[s], values[s])(t[sel])
    return out


def test_unpacked_trajectory_is_the_interpolant_of_the_solution():
    # unpack's stacked node values, shared layout and kept operators against the scaled
    # solution z read by hand (offsets, scaling) and interpolated by scipy, on a mesh of
    # mixed degrees (several node-count groups) and random node values
    model = wide_model("lateral")
    scaling = channel_scaling(model, Weights(), 25.0)
    mesh = Mesh(np.array([0.0, 0.4, 1.0, 1.3, 2.0]), (8, 5, 8, 11))
    tr = Transcription(model, mesh, scaling)
    z = np.random.default_rng(0).normal(size=tr.n_vars)
    traj = tr.unpack(z)
    n = model.n_states
    sup_t, states, col_t, inputs = [], [], [], []
    for s, N in enumerate(mesh.degrees):
        a, b = mesh.breaks[s], mesh.breaks[s + 1]
        sup_t.append(a + (support_points(N) + 1) * (b - a) / 2)
        col_t.append(a + (lg_nodes(N)[0] + 1) * (b - a) / 2)
        x = z[tr.x_offset[s] : tr.x_offset[s] + (N + 1) * n].reshape(N + 1, n)
        states.append(x * scaling.state_scale)
        inputs.append(z[tr.u_offset[s] : tr.u_offset[s] + N] * scaling.input_scale)
    for mine, ref in ((traj.support_t, sup_t), (traj.collocation_t, col_t), (traj.states, states),
                      (traj.inputs, inputs)):
        assert len(mine) == len(ref)
        assert all(np.allclose(x, y, rtol=1e-15, atol=0) for x, y in zip(mine, ref, strict=True))
    # the terminal state: the last segment's Gauss quadrature of the (scaled) dynamics
    N, h = mesh.degrees[-1], scaling.time(mesh.breaks[-1] - mesh.breaks[-2])
    X = z[tr.x_offset[-1] : tr.u_offset[-1]].reshape(N + 1, n)
    U = z[tr.u_offset[-1] : tr.u_offset[-1] + N]
    f = sum(wk * (tr.A @ X[k + 1] + tr.B[:, 0] * U[k]) for k, wk in enumerate(lg_nodes(N)[1]))
    xf = (X[0] + h / 2 * f) * scaling.state_scale
    np.testing.assert_allclose(traj.terminal_state, xf, rtol=1e-12, atol=1e-12 * np.abs(xf).max())

    # times: a long grid (its operator is kept), the breaks and every node (exact there)
    t = np.concatenate([np.linspace(0.0, 2.0, 1201), mesh.breaks, *sup_t, *col_t])
    x_ref = _per_segment_reference(mesh.breaks, t, sup_t, states)
    u_ref = _per_segment_reference(mesh.breaks, t, col_t, inputs)
    x_tol = 1e-12 * np.abs(x_ref).max(axis=0)
    u_tol = 1e-12 * np.abs(u_ref).max()
    from_lists = ChannelTrajectory(traj.breaks, traj.support_t, traj.states, traj.collocation_t,
                                   traj.inputs, traj.terminal_state)
    restored = pickle.loads(pickle.dumps(traj))  # the fields only: bases rebuilt on first use
    for tj in (traj, traj, from_lists, restored):  # built, then kept (the same node times)
        assert np.all(np.abs(tj.states_at(t) - x_ref) <= x_tol)
        assert np.all(np.abs(tj.deviation_at(t) - x_ref[:, 0]) <= x_tol[0])
        assert np.all(np.abs(tj.states_at(t, state=2) - x_ref[:, 2]) <= x_tol[2])
        assert np.all(np.abs(tj.inputs_at(t) - u_ref) <= u_tol)
    # short evaluations (never kept) agree with the long one
    short = np.concatenate([traj.states_at(chunk) for chunk in np.array_split(t, 40)])
    assert np.all(np.abs(short - x_ref) <= x_tol)
    short_u = np.concatenate([traj.inputs_at(chunk) for chunk in np.array_split(t, 40)])
    assert np.all(np.abs(short_u - u_ref) <= u_tol)
    # the sparse operator and the stacked node values (copies: the trajectory is not changed)
    for kind, ref in (("states", x_ref), ("inputs", u_ref)):
        values = traj.node_values(kind)
        values *= 0.0
        L = traj.operator(t, kind)
        assert np.all(np.abs(L @ traj.node_values(kind) - ref) <= (x_tol if kind == "states" else u_tol))
    assert traj.layout() == from_lists.layout() == restored.layout()


def test_stacked_node_values_are_read_only_views_and_build_no_layout():
    # stacked(): the trajectory's own stacked values for an unpacked one (views, no copy), the
    # concatenation of the lists for one built from them (without building its layout), read
    # only either way, equal to node_values() (copies), and the degree of a mesh of one degree
    # (None on a mesh of mixed degrees)
    model = wide_model("lateral")
    for degrees, one in (((8, 5, 8), None), ((6, 6, 6), 6)):
        mesh = Mesh(np.array([0.0, 0.4, 1.0, 2.0]), degrees)
        tr = Transcription(model, mesh, channel_scaling(model, Weights(), 25.0))
        traj = tr.unpack(np.random.default_rng(1).normal(size=tr.n_vars))
        from_lists = ChannelTrajectory(traj.breaks, traj.support_t, traj.states, traj.collocation_t,
                                       traj.inputs, traj.terminal_state)
        for tj in (from_lists, traj):
            X, U, N = tj.stacked()
            assert tj is traj or "_layout" not in tj.__dict__  # no TrajectoryLayout built for the lists
            assert N == one
            assert X.shape == (sum(N + 1 for N in degrees), model.n_states)
            assert U.shape == (sum(degrees),)
            assert np.array_equal(X, np.concatenate(traj.states))
            assert np.array_equal(U, np.concatenate(traj.inputs))
            assert np.array_equal(X, tj.node_values("states")) and np.array_equal(U, tj.node_values("inputs"))
            for v in (X, U):
                assert not v.flags.writeable
                with pytest.raises(ValueError, match="read-only"):
                    v[0] = 1.0
        assert np.shares_memory(traj.stacked()[0], traj.states[0])  # views of the unpacked values
        assert np.shares_memory(traj.stacked()[1], traj.inputs[0])
        assert traj.states[0].flags.writeable  # the trajectory's own arrays keep their flags

def test_uniform_sampling_is_the_trajectory_in_the_world(monkeypatch):
    # the output samples of a result (UniformSampling.world: the Numba kernel) against its
    # NumPy twin (evaluate + geometry.positions_along, the same sums in the same order: equal) and against
    # scipy's per-segment interpolant mapped by hand, on a mesh of mixed degrees; a trajectory
    # built from lists (not on the layout) takes the trajectory's own methods, to round-off
    from cvxavoid.transcription import trajectory

    model = wide_model("lateral")
    scaling = channel_scaling(model, Weights(), 25.0)
    mesh = Mesh(np.array([0.0, 0.4, 1.0, 1.3, 2.0]), (8, 5, 8, 11))
    tr = Transcription(model, mesh, scaling)
    rng = np.random.default_rng(3)
    traj = tr.unpack(rng.normal(size=tr.n_vars))
    origin, velocity = rng.normal(size=3), rng.normal(size=3)
    direction = np.linalg.qr(rng.normal(size=(3, 3)))[0][1]
    sampling = tr.layout.uniform(2.0, 1201)
    assert tr.layout.uniform(2.0, 1201) is sampling and tr.layout.uniform(2.0, 601) is not sampling
    t = np.linspace(0.0, 2.0, 1201)
    np.testing.assert_array_equal(sampling.t, t)
    assert not sampling.t.flags.writeable
    d = _per_segment_reference(mesh.breaks, t, traj.support_t, [x[:, 0] for x in traj.states])
    u = _per_segment_reference(mesh.breaks, t, traj.collocation_t, traj.inputs)
    ref = origin + t[:, None] * velocity + d[:, None] * direction
    from_lists = ChannelTrajectory(traj.breaks, traj.support_t, traj.states, traj.collocation_t,
                                   traj.inputs, traj.terminal_state)
    compiled = trajectory.compiled(trajectory._world_loops) is not None
    kernel = sampling.world(traj, origin, velocity, direction)
    monkeypatch.setattr(trajectory, "compiled", lambda fn: None)  # the twin
    twin = sampling.world(traj, origin, velocity, direction)
    assert [x.shape for x in twin] == [(1201, 3), (1201,)]
    for pos, ctl in (kernel, twin, sampling.world(from_lists, origin, velocity, direction)):
        assert np.abs(pos - ref).max() <= 1e-12 * np.abs(ref).max()
        assert np.abs(ctl - u).max() <= 1e-12 * np.abs(u).max()
    if compiled:
        np.testing.assert_array_equal(kernel[0], twin[0])
        np.testing.assert_array_equal(kernel[1], twin[1])
    dev, ctl = sampling.evaluate(traj)  # the operators: the trajectory's own products at t
    np.testing.assert_array_equal(dev, traj.deviation_at(t))
    np.testing.assert_array_equal(ctl, traj.inputs_at(t))
    # another transcription on the same mesh: its own layout, the operators shared; another
    # mesh: its own operators; the samplings kept across layouts stay within MEMO_SIZE
    again = Transcription(model, mesh, scaling)
    shared = again.layout.uniform(2.0, 1201)
    assert again.layout is not tr.layout and shared.layout is again.layout
    assert shared.states_operator is sampling.states_operator
    traj2 = again.unpack(rng.normal(size=tr.n_vars))
    pos2, u2 = shared.world(traj2, origin, velocity, direction)
    ref2 = origin + t[:, None] * velocity + traj2.deviation_at(t)[:, None] * direction
    assert np.abs(pos2 - ref2).max() <= 1e-12 * np.abs(ref2).max()
    np.testing.assert_array_equal(u2, traj2.inputs_at(t))
    other = Transcription(model, Mesh(np.array([0.0, 1.0, 2.0]), (8, 8)), scaling).layout.uniform(2.0, 1201)
    assert other.states_operator.shape != sampling.states_operator.shape
    for k in range(trajectory.MEMO_SIZE + 3):
        tr.layout.uniform(2.0, 10 + k)
    assert 0 < len(trajectory._UNIFORM) <= trajectory.MEMO_SIZE


def test_kept_operators_are_keyed_by_the_node_times_and_bounded():
    # two meshes evaluated at one long grid, alternately: each trajectory gets its own
    # interpolant (against short evaluations, which keep nothing); the kept operators stay
    # within MEMO_SIZE however many grids are asked for
    from cvxavoid.transcription import trajectory

    model = wide_model("vertical")
    scaling = channel_scaling(model, Weights(), 1.0)
    rng = np.random.default_rng(1)
    trajs = []
    for mesh in (Mesh(np.array([0.0, 1.0, 2.0]), (6, 6)), Mesh(np.array([0.0, 0.5, 2.0]), (6, 6))):
        tr = Transcription(model, mesh, scaling)
        trajs.append(tr.unpack(rng.normal(size=tr.n_vars)))
    t = np.linspace(0.0, 2.0, trajectory.MEMO_MIN_TIMES)
    short = [np.concatenate([tj.deviation_at(c) for c in np.array_split(t, 4)]) for tj in trajs]
    for _ in range(2):  # built and kept, then used again
        for tj, ref in zip(trajs, short, strict=True):
            np.testing.assert_allclose(tj.deviation_at(t), ref, rtol=1e-13, atol=1e-13 * np.abs(ref).max())
    assert not np.allclose(short[0], short[1])
    # the values do not depend on what is kept (results must not depend on earlier calls)
    trajectory._KEPT.clear()
    fresh = trajs[0].deviation_at(t)
    np.testing.assert_array_equal(fresh, trajs[0].deviation_at(t))
    for k in range(trajectory.MEMO_SIZE + 3):
        trajs[0].inputs_at(t + 1e-3 * k)
    assert 0 < len(trajectory._KEPT) <= trajectory.MEMO_SIZE
