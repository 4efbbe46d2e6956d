"""Rigorous extrema of piecewise polynomials, without a dense grid.

Everything the verification bounds over continuous time is, piece by piece, a polynomial: the
input and the attitude (one LG segment each), and the squared distance to an intruder (degree
2p when the own deviation and the intruder's relative position are polynomials of degree p on
the piece). On a piece ``[a, b]`` a polynomial of degree q is written in Bernstein form,
``P(t) = sum_j c_j B_j^q(s)``, ``s = (t - a) / (b - a)``; then

- ``min_j c_j <= P(t) <= max_j c_j`` on the piece (convex-hull property), and ``c_0 = P(a)``,
  ``c_q = P(b)``;
- the minimum over all pieces is at an end of a piece or at an interior root of ``P'``.

:func:`minimize` uses both: the smallest end value is an upper bound ``U`` of the minimum;
pieces whose lowest coefficient is at least ``U`` cannot hold anything lower and are skipped
(most of them). The others are split in ``SPLIT_PARTS`` equal parts ``SPLIT_LEVELS`` times
(the coefficients converge to the polynomial quadratically in the part's length, and the parts'
end values lower ``U``), pruning again after each split. On the few parts left whose
derivative's coefficients change sign (Descartes' rule of signs holds for the Bernstein basis:
the others are monotone), the derivative's rising roots are bracketed on ``ROOT_POINTS``
uniform values, located by the bracket's secant and one Newton step. The caller's exact
evaluator gives the values at the ends and the roots, so the reported minimum is a value the
polynomial attains, and none lower exists in the pruned pieces: it is exact up to rounding and
the root's accuracy (the value's error is second order in the root's).

The Bernstein coefficients come from :func:`cvxavoid.transcription.lg.bernstein_matrix` (one
implementation of the basis change, shared with the planner's bounds).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import lru_cache
from math import comb

import numpy as np

from cvxavoid.transcription.lg import bernstein_matrix

__all__ = [
    "chebyshev_s",
    "values_to_bernstein",
    "squared_norm_coefficients",
    "subdivide",
    "minimize",
    "below",
]

#: Uniform values per candidate piece that bracket the roots of its derivative (the pieces are
#: then 1/64 of a segment: a bracket is 1/2048 of it).
ROOT_POINTS = 33
#: The same for :func:`below`, on whole segments.
BELOW_POINTS = 257


@lru_cache(maxsize=64)
def chebyshev_s(q: int) -> np.ndarray:
    """The q + 1 Chebyshev points (first kind) of [0, 1], increasing: where values are taken to
    get a degree-q polynomial's Bernstein coefficients (the points :func:`values_to_bernstein`
    expects)."""
    s = 0.5 - 0.5 * np.cos(np.pi * (np.arange(q + 1) + 0.5) / (q + 1))
    s.setflags(write=False)
    return s


@lru_cache(maxsize=64)
def _values_matrix(q: int) -> np.ndarray:
    return bernstein_matrix(2.0 * chebyshev_s(q) - 1.0, 1)


def values_to_bernstein(values: np.ndarray) -> np.ndarray:
    """Bernstein coefficients from values at the :func:`chebyshev_s` points of each piece.

    ``values`` has shape ``(pieces, q + 1, components)``; the result has the same shape.
    """
    q = values.shape[1] - 1
    return np.matmul(_values_matrix(q), values)


@lru_cache(maxsize=64)
def _product_matrix(p: int) -> np.ndarray:
    """``W`` ((p + 1)^2, 2p + 1): the Bernstein coefficients of the product of two degree-p
    Bernstein polynomials with coefficients ``x``, ``y`` are ``outer(x, y).ravel() @ W``."""
    W = np.zeros((p + 1, p + 1, 2 * p + 1))
    for i in range(p + 1):
        for j in range(p + 1):
            W[i, j, i + j] = comb(p, i) * comb(p, j) / comb(2 * p, i + j)
    W = W.reshape(-1, 2 * p + 1)
    W.setflags(write=False)
    return W


def squared_norm_coefficients(G: np.ndarray) -> np.ndarray:
    """Bernstein coefficients (pieces, 2p + 1) of ``|g(t)|^2`` from those of the vector
    polynomial ``g``, ``G`` of shape (pieces, p + 1, components) (exact product formula)."""
    p = G.shape[1] - 1
    gram = np.matmul(G, G.transpose(0, 2, 1)).reshape(len(G), -1)
    return gram @ _product_matrix(p)


def _basis(q: int, s: np.ndarray) -> np.ndarray:
    """Bernstein basis of degree q at ``s`` in [0, 1]: shape (len(s), q + 1)."""
    j = np.arange(q + 1)
    return _binomials(q)[None, :] * s[:, None] ** j * (1.0 - s[:, None]) ** (q - j)


@lru_cache(maxsize=64)
def _binomials(q: int) -> np.ndarray:
    b = np.array([comb(q, k) for k in range(q + 1)], dtype=float)
    b.setflags(write=False)
    return b


@lru_cache(maxsize=64)
def _grid_basis(q: int, points: int) -> np.ndarray:
    B = _basis(q, np.linspace(0.0, 1.0, points)).T.copy()
    B.setflags(write=False)
    return B


def _roots(c: np.ndarray, points: int, rising_only: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Roots in [0, 1] of the Bernstein polynomials in the rows of ``c``: ``(row, s)`` arrays.

    Sign changes on ``points`` uniform values of each row bracket them; the secant of the
    bracket and one Newton step (kept inside the bracket) locate each root to second order in
    the bracket's width. ``rising_only``: only the roots where the polynomial goes from
    negative to positive (the minima, for a derivative). Two roots closer than a bracket are
    not resolved (the polynomial's excursion between them is third order in the bracket's
    width: ~1e-10 m on the verification's pieces).
    """
    q = c.shape[1] - 1
    grid = np.linspace(0.0, 1.0, points)
    V = c @ _grid_basis(q, points)
    cross = (V[:, :-1] <= 0) & (V[:, 1:] > 0)
    if not rising_only:
        cross |= (V[:, :-1] >= 0) & (V[:, 1:] < 0)
    k, i = np.nonzero(cross)
    if not len(k):
        return k, np.zeros(0)
    s0, s1, v0, v1 = grid[i], grid[i + 1], V[k, i], V[k, i + 1]
    s = np.where(v1 != v0, s0 - v0 * (s1 - s0) / np.where(v1 != v0, v1 - v0, 1.0), s0)
    if q >= 1:
        d = q * np.diff(c[k], axis=1)
        value = np.einsum("ij,ij->i", _basis(q, s), c[k])
        slope = np.einsum("ij,ij->i", _basis(q - 1, s), d)
        step = np.where(slope != 0, value / np.where(slope != 0, slope, 1.0), 0.0)
        s = np.clip(s - step, s0, s1)
    return k, s


@lru_cache(maxsize=64)
def _split_matrix(q: int, parts: int) -> np.ndarray:
    """``S`` (q + 1, parts (q + 1)): the Bernstein coefficients of a degree-q polynomial on the
    ``parts`` equal sub-intervals of its piece are ``(c @ S).reshape(parts, q + 1)``."""
    j = np.arange(q + 1)
    binom = np.array([comb(q, k) for k in j])[None, :]
    out = []
    for i in range(parts):
        s = (i + chebyshev_s(q)) / parts
        basis = binom * s[:, None] ** j * (1.0 - s[:, None]) ** (q - j)
        out.append(_values_matrix(q) @ basis)
    S = np.array(out).reshape(parts * (q + 1), q + 1).T.copy()
    S.setflags(write=False)
    return S


def subdivide(c: np.ndarray, a: np.ndarray, b: np.ndarray, parts: int):
    """The Bernstein coefficients ``c`` (pieces, q + 1) on ``[a, b]`` re-expressed on ``parts``
    equal sub-intervals of each piece: ``(coef, starts, ends)`` with ``parts`` times the pieces
    (in order)."""
    q = c.shape[1] - 1
    cs = (c @ _split_matrix(q, parts)).reshape(-1, q + 1)
    edges = a[:, None] + (b - a)[:, None] * (np.arange(parts + 1) / parts)
    edges[:, -1] = b  # the pieces' own ends, exactly
    return cs, edges[:, :-1].ravel(), edges[:, 1:].ravel()


#: Candidate pieces are split this many times into SPLIT_PARTS equal parts (their bounds tighten
#: quadratically, and the parts' end values lower the upper bound) before the roots are computed
#: on the parts that are still candidates.
SPLIT_LEVELS = 3
SPLIT_PARTS = 4


def minimize(
    groups: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
    evaluate: Callable[[np.ndarray], np.ndarray],
    floor: float | None = None,
) -> tuple[float, float] | None:
    """Minimum over continuous time of a piecewise polynomial given in Bernstein form.

    Parameters
    ----------
    groups : sequence of (coef, a, b)
        Pieces of one degree q each: ``coef`` (pieces, q + 1) Bernstein coefficients on
        ``[a_k, b_k]`` (arrays of piece starts and ends, s). Together they cover the domain.
    evaluate : callable
        ``evaluate(t) -> values``: the polynomial itself at times ``t`` (the exact evaluation;
        the coefficients only bound it).
    floor : float, optional
        Only a minimum below ``floor`` is wanted: None is returned when every piece's lowest
        coefficient is at least ``floor`` (the polynomial is certified ``>= floor``).

    Returns
    -------
    (value, time) or None
        The minimum and where it is attained; ``(inf, nan)`` without pieces.
    """
    groups = [(c, a, b) for c, a, b in groups if len(c)]
    if not groups:
        return None if floor is not None else (float("inf"), float("nan"))
    best, best_t = np.inf, np.nan

    def lower(c, a, b):
        # the smallest end value of the pieces lowers the upper bound of the minimum
        nonlocal best, best_t
        ends = np.where(c[:, 0] <= c[:, -1], c[:, 0], c[:, -1])
        k = int(np.argmin(ends))
        if ends[k] < best:
            best, best_t = float(ends[k]), float(a[k] if c[k, 0] <= c[k, -1] else b[k])

    def candidates(c, a, b):
        # pieces whose lowest coefficient is below the upper bound (and the floor), with a
        # slack for the rounding of the coefficients (relative to each piece's magnitude)
        cut = best if floor is None else min(best, floor)
        keep = c.min(axis=1) < cut + 1e-10 * (np.abs(c).max(axis=1) + 1e-300)
        return c[keep], a[keep], b[keep]

    for g in groups:
        lower(*g)
    groups = [candidates(*g) for g in groups]
    for _ in range(SPLIT_LEVELS):
        split = [subdivide(c, a, b, SPLIT_PARTS) for c, a, b in groups if len(c)]
        for g in split:
            lower(*g)
        groups = [candidates(*g) for g in split]
    groups = [g for g in groups if len(g[0])]
    if floor is not None and not groups and best >= floor:
        return None
    times = [np.array([best_t])]
    for c, a, b in groups:
        times.extend([a, b])
        q = c.shape[1] - 1
        if q < 2:
            continue
        # the derivative's Bernstein coefficients change sign at least once where it has a root
        # in the piece (Descartes' rule for the Bernstein basis): the others are monotone
        d = np.diff(c, axis=1)
        turn = np.flatnonzero((d.min(axis=1) < 0) & (d.max(axis=1) > 0))
        if not len(turn):
            continue
        c, a, b = c[turn], a[turn], b[turn]
        rows, s = _roots(np.diff(c, axis=1), ROOT_POINTS, rising_only=True)
        times.append(a[rows] + s * (b[rows] - a[rows]))
    t = np.concatenate(times)
    v = evaluate(t)
    j = int(np.argmin(v))
    return float(v[j]), float(t[j])


def below(
    groups: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
    level: float,
    evaluate: Callable[[np.ndarray], np.ndarray],
) -> list[tuple[float, float]]:
    """The time intervals on which a piecewise polynomial (Bernstein form, as in
    :func:`minimize`) is below ``level``: sorted, disjoint ``(start, end)`` pairs.

    Pieces whose coefficients are all at least ``level`` are skipped, those whose coefficients
    are all below it are wholly in; the others are cut at the roots of ``P - level``
    (bracketed on ``BELOW_POINTS`` values per piece) and each part is kept where ``evaluate``
    at its midpoint is below.
    """
    parts = []
    for c, a, b in groups:
        if not len(c):
            continue
        lo, hi = c.min(axis=1), c.max(axis=1)
        inside = hi < level
        parts.extend(zip(a[inside], b[inside], strict=True))
        cross = np.flatnonzero((lo < level) & ~inside)
        if not len(cross):
            continue
        rows, x = _roots(c[cross] - level, BELOW_POINTS)
        for i, k in enumerate(cross):
            s = a[k] + np.sort(x[rows == i]) * (b[k] - a[k])
            cuts = np.unique(np.r_[a[k], s, b[k]])
            mid = 0.5 * (cuts[:-1] + cuts[1:])
            keep = evaluate(mid) < level
            parts.extend(zip(cuts[:-1][keep], cuts[1:][keep], strict=True))
    out: list[list[float]] = []
    for s0, s1 in sorted(parts):
        if out and s0 <= out[-1][1]:
            out[-1][1] = max(out[-1][1], float(s1))
        else:
            out.append([float(s0), float(s1)])
    return [(s0, s1) for s0, s1 in out]
