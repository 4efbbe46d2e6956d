"""The side search's cheap lower bound (convex.relaxation.PointRelaxation.bound).

Reference values come from their definitions: the relaxation ``min 1/2 d' G^{-1} d`` over the
box at the bound points, whose optimum the bound must never exceed (any feasible ``d`` gives an
upper value), and the dual optimum through nonnegative least squares (SciPy's ``nnls`` on the
Cholesky factor, the way the bound was computed before). Both implementations are tested: the
Numba kernel (``compiled``, the fast path's) and the NumPy one.
"""

import numpy as np
import pytest
import scipy.linalg as sla
from scipy.optimize import nnls

from cvxavoid.convex.fastpath import numba_available
from cvxavoid.convex.planner import Planner
from cvxavoid.convex.relaxation import SAFETY, PointRelaxation
from cvxavoid.encounter.analysis import analyze
from cvxavoid.scenario import load_scenario

COMPILED = [False, pytest.param(True, marks=pytest.mark.skipif(not numba_available(), reason="no numba"))]


@pytest.fixture(scope="module")
def planner():
    return Planner(load_scenario("simulation1"))


def relaxation(planner, compiled: bool) -> PointRelaxation:
    return PointRelaxation(planner.transcription, planner.sample_rows, planner.disc.sample_t,
                           0.5 * planner.scaling.time_scale, compiled=compiled)


def nnls_bound(rel: PointRelaxation, lo: np.ndarray, hi: np.ndarray) -> float:
    lo_s, hi_s = lo[rel.index], hi[rel.index]
    up, down = lo_s > 0, hi_s < 0
    active = up | down
    sign = np.where(up, 1.0, -1.0)[active]
    beta = np.where(up, lo_s, -hi_s)[active]
    G = rel.G[np.ix_(active, active)] * np.outer(sign, sign)
    R = sla.cholesky(G)
    nu, _ = nnls(R, sla.solve_triangular(R, beta, trans="T"), maxiter=1000)
    return max(-0.5 * float(nu @ G @ nu) + float(beta @ nu), 0.0) * (1 - SAFETY)


def feasible_value(rel: PointRelaxation, lo: np.ndarray, hi: np.ndarray) -> float:
    """The relaxation's objective at one feasible point: d = 0 clipped into the box."""
    d = np.clip(0.0, lo[rel.index], hi[rel.index])
    return 0.5 * float(d @ np.linalg.solve(rel.G, d))


@pytest.mark.parametrize("compiled", COMPILED)
def test_bound_is_the_dual_optimum_on_both_sides(planner, compiled):
    enc = analyze(planner.scenario, planner.axis)
    rel = relaxation(planner, compiled)
    for sign in (1, -1):
        lo, hi = planner._bounds(enc, {0: sign})
        value = rel.bound(lo, hi)
        assert value > 0.0
        assert value == pytest.approx(nnls_bound(rel, lo, hi), rel=1e-9)
        assert value <= feasible_value(rel, lo, hi)


@pytest.mark.parametrize("compiled", COMPILED)
def test_bound_with_mixed_signs_stays_below_the_relaxation(planner, compiled):
    # neighbouring points pushed by very different amounts (the large push carries a small one
    # past its bound), some the other way: the stationary point has wrong signs, so the bound
    # needs the NNLS iterations, and it is still the dual optimum and below a feasible value
    rng = np.random.default_rng(3)
    rel = relaxation(planner, compiled)
    k = len(planner.disc.sample_t)
    wrong_signs = 0
    for _ in range(20):
        lo, hi = np.full(k, -1e6), np.full(k, 1e6)
        start = rng.integers(0, len(rel.index) - 12)
        pts = rel.index[start:start + 12]
        push = rng.choice([-1.0, 1.0], len(pts), p=[0.2, 0.8]) * rng.uniform(0.01, 2.0, len(pts))
        lo[pts[push > 0]] = push[push > 0]
        hi[pts[push < 0]] = push[push < 0]
        active = np.flatnonzero((lo[rel.index] > 0) | (hi[rel.index] < 0))
        b = np.where(lo[rel.index] > 0, lo[rel.index], hi[rel.index])[active]
        mu = np.linalg.solve(rel.G[np.ix_(active, active)], b)
        wrong_signs += bool(np.any(np.sign(b) * mu < 0))
        value = rel.bound(lo, hi)
        assert value == pytest.approx(nnls_bound(rel, lo, hi), rel=1e-9, abs=1e-12)
        assert 0.0 <= value <= feasible_value(rel, lo, hi)
    assert wrong_signs >= 5  # the NNLS iterations were exercised


@pytest.mark.parametrize("compiled", COMPILED)
def test_empty_box_and_no_active_point(planner, compiled):
    rel = relaxation(planner, compiled)
    k = len(planner.disc.sample_t)
    lo, hi = np.full(k, -1.0), np.full(k, 1.0)
    assert rel.bound(lo, hi) == 0.0
    lo[rel.index[3]], hi[rel.index[3]] = 0.5, 0.4
    assert rel.bound(lo, hi) == float("inf")


@pytest.mark.skipif(not numba_available(), reason="no numba")
def test_kernel_with_its_updated_factor_is_the_nnls_optimum_on_random_gram_matrices():
    # correlated points pushed both ways: the stationary point has many wrong signs, so the
    # kernel drops points (its warm start and Lawson-Hanson steps refactor the rows after
    # them) and adds them back (one row each); the optimum is SciPy's NNLS on the same
    # problem, and the value is reached from below by nonnegative iterates
    from cvxavoid.convex.relaxation import _kernel

    kernel = _kernel()
    rng = np.random.default_rng(7)
    n = 30
    for _ in range(30):
        X = rng.normal(size=(n, n)) + 3.0 * rng.normal(size=(n, 1))  # strongly correlated rows
        G = X @ X.T / n + 1e-3 * np.eye(n)
        push = rng.choice([-1.0, 1.0], n, p=[0.3, 0.7]) * rng.uniform(0.1, 2.0, n)
        lo, hi = np.where(push > 0, push, -1e6), np.where(push < 0, push, 1e6)
        sign = np.sign(push)
        A = G * np.outer(sign, sign)
        R = sla.cholesky(A)
        nu, _ = nnls(R, sla.solve_triangular(R, np.abs(push), trans="T"), maxiter=1000)
        expected = -0.5 * float(nu @ A @ nu) + float(np.abs(push) @ nu)
        value = kernel(G, np.arange(n), lo, hi, 50 * n)
        assert value == pytest.approx(expected, rel=1e-9)
        assert 0 < np.count_nonzero(nu) < n  # some multipliers at 0: the iterations were needed
