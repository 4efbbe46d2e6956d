"""Gauss pseudospectral transcription against an analytic fixed-end LQ solution.

Reference: the two-point boundary-value problem of Pontryagin's conditions solved exactly by
the matrix exponential of the Hamiltonian (tests/helpers.py::lq_bvp).
"""

import numpy as np
import pytest
from helpers import lq_bvp, solve_unconstrained, wide_model

from cvxavoid.scenario import Weights
from cvxavoid.transcription.mesh import Mesh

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
