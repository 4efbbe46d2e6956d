"""The solver-independent verification, against brute force.

References: the trajectory's polynomials evaluated segment by segment with
``lg.interpolation_matrix`` (the plain Lagrange formula, not the vectorized evaluator the
verification uses), and the separation on a grid 25x finer than the verification's.
"""

import dataclasses

import numpy as np
import pytest

from cvxavoid.convex.planner import Planner
from cvxavoid.encounter.analysis import analyze
from cvxavoid.scenario import load_scenario
from cvxavoid.transcription.lg import interpolation_matrix
from cvxavoid.verification.verify import DENSE_SAMPLES, RESIDUAL_TOL, verify_plan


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


def test_continuous_separation_matches_a_finer_brute_force(solved):
    sc, p, res, enc = solved
    traj = res.trajectories[p.axis]
    t = np.linspace(0.0, sc.horizon, 25 * DENSE_SAMPLES)
    X, _ = brute_force(traj, t)
    dev = np.zeros((len(t), 3))
    dev[:, p.axis] = X[:, 0]
    brute = [np.linalg.norm(dev - tr.at(t), axis=1).min() for tr in enc.tracks]
    ver = res.verification
    # the verification refines locally, so it finds the minimum at least as well as brute force
    for got, ref in zip(ver.separations, brute, strict=True):
        assert got <= ref + 1e-9 and got == pytest.approx(ref, abs=1e-6)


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


def test_cached_operators_are_per_mesh():
    # plans on two different meshes verified alternately give the same answers as fresh ones
    plans = []
    for name in ("simulation1", "oblique_left"):
        sc = load_scenario(name)
        p = Planner(sc)
        plans.append((sc, p, p.solve()))
    for sc, p, res in plans + plans[::-1]:
        enc = analyze(sc, p.axis)
        traj = res.trajectories[p.axis]
        ver = verify_plan({p.axis: traj}, {p.axis: p.model}, enc.tracks, sc.safety_distance, sc.horizon)
        t = np.linspace(0.0, sc.horizon, 200_001)
        X, _ = brute_force(traj, t)
        dev = np.zeros((len(t), 3))
        dev[:, p.axis] = X[:, 0]
        brute = min(np.linalg.norm(dev - tr.at(t), axis=1).min() for tr in enc.tracks)
        assert ver.min_separation == pytest.approx(brute, abs=1e-6)
        assert ver.min_separation == res.verification.min_separation
