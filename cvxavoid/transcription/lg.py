"""Legendre-Gauss (LG) collocation primitives on the reference interval [-1, 1].

The Gauss pseudospectral method (Benson 2006; Garg et al. 2010) -- not the paper's eqs. (8)-(10)
as printed -- uses:

- support points ``tau_0 = -1`` plus the N LG roots ``tau_1..tau_N``;
- a state polynomial of degree N through those N + 1 points;
- the N x (N + 1) differentiation matrix ``D[k, i] = L_i'(tau_k)``, rows at the N LG points;
- the terminal state by quadrature, ``X_f = X_0 + h/2 * sum_k w_k f_k``;
- controls at the N LG points only.

Everything here is pure numpy and independent of the optimal control problem.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

__all__ = [
    "lg_nodes",
    "support_points",
    "barycentric_weights",
    "differentiation_matrix",
    "interpolation_matrix",
    "bernstein_matrix",
]


@lru_cache(maxsize=64)
def _lg_nodes_cached(n: int) -> tuple[np.ndarray, np.ndarray]:
    tau, w = np.polynomial.legendre.leggauss(n)
    tau.setflags(write=False)
    w.setflags(write=False)
    return tau, w


def lg_nodes(n: int) -> tuple[np.ndarray, np.ndarray]:
    """LG roots and quadrature weights.

    Parameters
    ----------
    n : int
        Number of LG points (>= 1).

    Returns
    -------
    tau : ndarray, shape (n,)
        Roots of the Legendre polynomial P_n, increasing, in (-1, 1).
    w : ndarray, shape (n,)
        Gauss weights, ``w_k = 2 / ((1 - tau_k^2) P_n'(tau_k)^2)`` (paper eq. (12));
        the rule is exact for polynomials of degree <= 2n - 1.
    """
    if int(n) != n or n < 1:
        raise ValueError(f"n: number of LG points must be a positive integer, got {n!r}")
    return _lg_nodes_cached(int(n))


def support_points(n: int) -> np.ndarray:
    """The N + 1 state support points ``[-1, tau_1, ..., tau_N]``."""
    tau, _ = lg_nodes(n)
    return np.concatenate(([-1.0], tau))


def barycentric_weights(x: np.ndarray) -> np.ndarray:
    """Barycentric weights ``b_j = 1 / prod_{m != j} (x_j - x_m)``, normalised to max |b| = 1."""
    x = np.asarray(x, dtype=float)
    diff = x[:, None] - x[None, :]
    np.fill_diagonal(diff, 1.0)
    # Product in log space avoids overflow for large n.
    sign = np.prod(np.sign(diff), axis=1)
    logabs = -np.sum(np.log(np.abs(diff)), axis=1)
    b = sign * np.exp(logabs - logabs.max())
    return b


def differentiation_matrix(n: int) -> np.ndarray:
    """The Gauss pseudospectral differentiation matrix.

    Parameters
    ----------
    n : int
        Number of LG points.

    Returns
    -------
    D : ndarray, shape (n, n + 1)
        ``D[k, i] = L_i'(tau_k)`` where ``L_i`` are the Lagrange polynomials on the support
        points ``[-1, tau_1..tau_n]`` and ``tau_k`` (row k) is the k-th LG root. ``D @ X``
        is the exact derivative at the LG roots of the degree-n polynomial through ``X``.
    """
    return _differentiation_cached(int(n))


@lru_cache(maxsize=64)
def _differentiation_cached(n: int) -> np.ndarray:
    x = support_points(n)
    b = barycentric_weights(x)
    diff = x[:, None] - x[None, :]
    np.fill_diagonal(diff, 1.0)
    full = (b[None, :] / b[:, None]) / diff
    np.fill_diagonal(full, 0.0)
    np.fill_diagonal(full, -full.sum(axis=1))
    D = full[1:, :]
    D.setflags(write=False)
    return D


def interpolation_matrix(x: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Lagrange interpolation matrix from values at nodes ``x`` to points ``tau``.

    Uses the second (true) barycentric formula, stable for the LG node families used here.

    Parameters
    ----------
    x : ndarray, shape (m,)
        Distinct interpolation nodes.
    tau : ndarray, shape (k,)
        Evaluation points (may lie outside the node range, e.g. ``tau = 1``).

    Returns
    -------
    L : ndarray, shape (k, m)
        ``L @ values`` evaluates the degree-(m-1) interpolant at ``tau``.
    """
    x = np.asarray(x, dtype=float)
    tau = np.atleast_1d(np.asarray(tau, dtype=float))
    b = barycentric_weights(x)
    diff = tau[:, None] - x[None, :]
    exact = diff == 0.0
    hit = exact.any(axis=1)
    L = exact.astype(float)  # rows that hit a node reproduce that node's value
    terms = b[None, :] / diff[~hit]
    L[~hit] = terms / terms.sum(axis=1, keepdims=True)
    return L


def bernstein_matrix(x: np.ndarray, pieces: int) -> np.ndarray:
    """Bernstein coefficients of the interpolant through nodes ``x`` on equal pieces of [-1, 1].

    The polynomial of degree ``d = len(x) - 1`` with values ``v`` at ``x`` is, on each of the
    ``pieces`` equal sub-intervals ``[a, b]`` of [-1, 1], ``sum_j c_j B_j^d(s)`` with ``s = (tau
    - a) / (b - a)`` and ``B_j^d`` the Bernstein basis; the coefficients are linear in ``v``, and
    the polynomial lies in their range on the piece (convex-hull property), so bounds on the
    coefficients bound the polynomial everywhere, and tighten quadratically with the pieces.

    The matrix is computed in floating point through the inverse of the Bernstein basis at
    Chebyshev points, whose conditioning grows like 2^d: on 4 pieces with LG nodes the
    coefficients reproduce the polynomial to 1e-15 of its values at d = 6 and 11, 1e-12 at
    19, 3e-9 at 29 and 3e-6 at 40 (measured, random values). The planner's rows are then
    approximate at high degree; the verification does not use them (it bounds the polynomials
    through their Chebyshev coefficients, :mod:`cvxavoid.verification.polynomial`).

    Parameters
    ----------
    x : ndarray, shape (d + 1,)
        Distinct interpolation nodes in [-1, 1].
    pieces : int
        Number of equal sub-intervals (>= 1).

    Returns
    -------
    C : ndarray, shape (pieces * d + 1, d + 1)
        ``C @ v``: the coefficients, piece by piece; the first coefficient of every piece
        after the first is left out (it is the previous piece's last: the polynomial's value
        at the junction), so no two rows are equal.
    """
    return _bernstein_cached(np.asarray(x, dtype=float).tobytes(), int(pieces))


@lru_cache(maxsize=64)
def _bernstein_cached(x_bytes: bytes, pieces: int) -> np.ndarray:
    from math import comb

    x = np.frombuffer(x_bytes)
    d = len(x) - 1
    # d + 1 Chebyshev points of each piece determine the coefficients (well conditioned)
    s = 0.5 - 0.5 * np.cos(np.pi * (np.arange(d + 1) + 0.5) / (d + 1))
    j = np.arange(d + 1)
    V = np.array([float(comb(d, k)) for k in j])[None, :] * s[:, None] ** j * (1.0 - s[:, None]) ** (d - j)
    Vinv = np.linalg.inv(V)
    edges = np.linspace(-1.0, 1.0, pieces + 1)
    blocks = [(Vinv @ interpolation_matrix(x, a + s * (b - a)))[0 if k == 0 else 1 :]
              for k, (a, b) in enumerate(zip(edges[:-1], edges[1:], strict=True))]
    C = np.vstack(blocks)
    C.setflags(write=False)
    return C
