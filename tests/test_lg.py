"""LG primitives: quadrature and differentiation exactness, interpolation."""

import numpy as np
import pytest
from numpy.polynomial import legendre as npleg

from cvxavoid.transcription.lg import differentiation_matrix, interpolation_matrix, lg_nodes, support_points


@pytest.mark.parametrize("n", [1, 2, 5, 10, 41])
def test_weights_match_paper_eq12(n):
    # w_k = 2 / ((1 - tau_k^2) P_n'(tau_k)^2), paper eq. (12), evaluated independently
    tau, w = lg_nodes(n)
    dP = npleg.legval(tau, npleg.legder([0] * n + [1]))
    assert np.allclose(w, 2.0 / ((1 - tau**2) * dP**2), rtol=1e-12)
    assert np.all(np.diff(tau) > 0) and abs(w.sum() - 2.0) < 1e-13


@pytest.mark.parametrize("n", [3, 8, 20])
def test_quadrature_exact_to_degree_2n_minus_1(n):
    tau, w = lg_nodes(n)
    for deg in range(2 * n):
        exact = (1 - (-1) ** (deg + 1)) / (deg + 1)  # int_{-1}^{1} x^deg dx
        assert abs(w @ tau**deg - exact) < 1e-12
    # degree 2n is not exact: P_n^2 vanishes at every node but integrates to 2 / (2n + 1)
    Pn = npleg.legval(tau, [0] * n + [1])
    assert abs(w @ Pn**2) < 1e-20 and 2.0 / (2 * n + 1) > 1e-2


@pytest.mark.parametrize("n", [2, 6, 15, 41])
def test_differentiation_exact_on_degree_n(n):
    D = differentiation_matrix(n)
    assert D.shape == (n, n + 1)
    x = support_points(n)
    tau = x[1:]
    rng = np.random.default_rng(n)
    c = rng.normal(size=n + 1)  # random polynomial of degree n (Legendre basis: well conditioned)
    p = np.polynomial.legendre.Legendre(c)
    dp = p.deriv()
    scale = np.abs(dp(tau)).max()
    assert np.allclose(D @ p(x), dp(tau), atol=1e-9 * scale)
    assert np.allclose(D @ np.ones(n + 1), 0.0, atol=1e-10 * n**2)
    # degree n + 1 is not differentiated exactly
    q = np.polynomial.legendre.Legendre(np.r_[np.zeros(n + 1), 1.0])
    assert np.abs(D @ q(x) - q.deriv()(tau)).max() > 1e-3


@pytest.mark.parametrize("n", [4, 12, 41, 81])
def test_interpolation_exact_and_extrapolates_to_tau_1(n):
    x = support_points(n)
    rng = np.random.default_rng(1)
    c = rng.normal(size=n + 1)
    p = np.polynomial.legendre.Legendre(c)  # well-conditioned basis for large n
    pts = np.r_[rng.uniform(-1, 1, 50), 1.0, x[3]]
    L = interpolation_matrix(x, pts)
    assert np.allclose(L @ p(x), p(pts), atol=1e-9 * np.abs(p(x)).max())
    assert np.allclose(L.sum(axis=1), 1.0)
    # a node is reproduced exactly (no division by zero)
    assert np.array_equal(L[-1], np.eye(n + 1)[3])


def test_lg_nodes_rejects_bad_n():
    with pytest.raises(ValueError, match="positive integer"):
        lg_nodes(0)
