"""Rigorous extrema of piecewise polynomials, without a dense grid, at every degree.

Everything the verification bounds over continuous time is, piece by piece, a polynomial: the
input and the attitude (one LG segment each), and the squared distance to an intruder (degree
2p when the own deviation and the intruder's relative position are polynomials of degree p on
the piece). On a piece ``[a, b]`` a polynomial of degree q is written in the Chebyshev basis,
``P(t) = sum_k c_k T_k(x)``, ``x = (2 t - a - b) / (b - a)`` in [-1, 1]. The coefficients come
from the values at the q + 1 Chebyshev points of the piece by a discrete cosine transform, which
is well conditioned at every degree (|T_k| <= 1: the coefficients' rounding is a few ulps of the
values, whereas the Bernstein coefficients of a degree-82 polynomial from its values lose 18
digits). Then on the piece

    P >= min_{[-1, 1]} (c_0 + c_1 T_1 + c_2 T_2) - sum_{k >= 3} |c_k|       (:func:`lower_bound`)

(the quadratic part's minimum is in closed form), and the bound is tight to third order in the
piece's length: the tail coefficients fall like its cube. Up to degree ``BERNSTEIN_MAX_DEGREE``
the convex hull of the Bernstein coefficients joins it (computed from the Chebyshev ones by a
matrix built in exact rational arithmetic, less their conversion's error: tight at the ends,
where the planner's Bernstein rows hold a saturated input); above it, a piece where the same
bound shows the derivative keeping one sign is bounded by its lower end value.

:func:`minimize` is a branch and bound on it: the lowest of the pieces' end values and of their
quadratic parts' vertices is an upper bound ``U`` of the minimum (a value the polynomial
attains); pieces whose lower bound is at least ``U - atol`` cannot hold anything lower by more
than ``atol`` and are dropped (most of them at once); the others are split in ``SPLIT_PARTS``
equal parts (the coefficients on a part are a fixed, well-conditioned linear map of the
piece's) and bounded again, until none is left. The caller's exact evaluator gives the value at
the best candidates, so the reported minimum is attained, and none lower by more than ``atol``
(plus the coefficients' rounding allowance, ``ROUND_RTOL``) exists.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from fractions import Fraction
from functools import cache, lru_cache
from math import comb

import numpy as np

from cvxavoid._numba import compiled
from cvxavoid.transcription.lg import interpolation_matrix

__all__ = [
    "chebyshev_s",
    "values_to_coefficients",
    "chebyshev_matrix",
    "squared_norm_coefficients",
    "lower_bound",
    "upper_bound",
    "excess_bound",
    "margins",
    "subdivide",
    "split_matrix",
    "minimize",
    "below",
    "ROUND_RTOL",
    "MINIMIZE_RTOL",
]

#: Uniform values per piece of :func:`below` that bracket the roots of ``P - level``.
BELOW_POINTS = 257
#: Candidate pieces are split into this many equal parts per round of :func:`minimize`.
SPLIT_PARTS = 16
#: Rounds of splitting after which :func:`minimize` stops (each shrinks the pieces 16 times:
#: 16^-20 of a piece is far below the resolution of the times).
MAX_ROUNDS = 20
#: Live pieces above which :func:`minimize` stops splitting and reports the lower bound of
#: those left (a safe answer, below the minimum) instead of an attained value.
MAX_PIECES = 20_000
#: Rounding allowance of the bounds, relative to the sum of |coefficients| of the piece the
#: coefficients were computed on, per unit of degree (a few ulps of each product and sum of the
#: transform, the squared norm and the splits).
ROUND_RTOL = 64 * np.finfo(float).eps
#: Default absolute tolerance of :func:`minimize`, relative to the largest |coefficient|.
MINIMIZE_RTOL = 1e-12


@lru_cache(maxsize=128)
def chebyshev_s(q: int) -> np.ndarray:
    """The q + 1 Chebyshev points (first kind) of [0, 1], increasing: where values are taken to
    get a degree-q polynomial's Chebyshev coefficients (the points :func:`values_to_coefficients`
    expects)."""
    s = 0.5 - 0.5 * np.cos(np.pi * (np.arange(q + 1) + 0.5) / (q + 1))
    s.setflags(write=False)
    return s


def _vandermonde(x: np.ndarray, q: int) -> np.ndarray:
    """``T_k(x)`` for k = 0..q: shape (len(x), q + 1) (three-term recurrence, |T_k| <= 1)."""
    x = np.asarray(x, dtype=float)
    V = np.empty((len(x), q + 1))
    V[:, 0] = 1.0
    if q >= 1:
        V[:, 1] = x
    for k in range(2, q + 1):
        V[:, k] = 2.0 * x * V[:, k - 1] - V[:, k - 2]
    return V


@lru_cache(maxsize=128)
def _transform(q: int) -> np.ndarray:
    """The discrete cosine transform (q + 1, q + 1): Chebyshev coefficients from the values at
    the :func:`chebyshev_s` points (exact for degree <= q, orthogonality of the T_k there)."""
    x = 2.0 * chebyshev_s(q) - 1.0
    F = (2.0 / (q + 1)) * _vandermonde(x, q).T
    F[0] *= 0.5
    F.setflags(write=False)
    return F


def values_to_coefficients(values: np.ndarray) -> np.ndarray:
    """Chebyshev coefficients from values at the :func:`chebyshev_s` points of each piece.

    ``values`` has shape ``(pieces, q + 1, components)``; the result has the same shape.
    """
    return np.matmul(_transform(values.shape[1] - 1), values)


def chebyshev_matrix(x: np.ndarray) -> np.ndarray:
    """``C`` (d + 1, d + 1): ``C @ v`` are the Chebyshev coefficients on [-1, 1] of the
    polynomial through the values ``v`` at the distinct nodes ``x`` (barycentric interpolation
    to the Chebyshev points, then the transform: both well conditioned)."""
    return _chebyshev_matrix_cached(np.asarray(x, dtype=float).tobytes())


@lru_cache(maxsize=64)
def _chebyshev_matrix_cached(x_bytes: bytes) -> np.ndarray:
    x = np.frombuffer(x_bytes)
    q = len(x) - 1
    C = _transform(q) @ interpolation_matrix(x, 2.0 * chebyshev_s(q) - 1.0)
    C.setflags(write=False)
    return C


@lru_cache(maxsize=64)
def _product_matrix(p: int) -> np.ndarray:
    """``W`` ((p + 1)^2, 2p + 1): the Chebyshev coefficients of ``sum_ij g_ij T_i T_j`` are
    ``g.ravel() @ W`` (``T_i T_j = (T_(i+j) + T_|i-j|) / 2``, exact)."""
    W = np.zeros((p + 1, p + 1, 2 * p + 1))
    i, j = np.meshgrid(np.arange(p + 1), np.arange(p + 1), indexing="ij")
    np.add.at(W, (i, j, i + j), 0.5)
    np.add.at(W, (i, j, np.abs(i - j)), 0.5)
    W = W.reshape(-1, 2 * p + 1)
    W.setflags(write=False)
    return W


def squared_norm_coefficients(G: np.ndarray) -> np.ndarray:
    """Chebyshev coefficients (pieces, 2p + 1) of ``|g(t)|^2`` from those of the vector
    polynomial ``g``, ``G`` of shape (pieces, p + 1, components) (exact product formula)."""
    p = G.shape[1] - 1
    gram = np.matmul(G, G.transpose(0, 2, 1)).reshape(len(G), -1)
    return gram @ _product_matrix(p)


def _allowance(c: np.ndarray, scale: np.ndarray | None) -> np.ndarray:
    q = c.shape[1] - 1
    mag = np.abs(c).sum(axis=1) if scale is None else scale
    return ROUND_RTOL * (q + 1) * mag


def _quadratic_min(c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Minimum over [-1, 1] of ``c_0 + c_1 x + c_2 (2 x^2 - 1)`` per row (``c`` of degree >= 2),
    and where."""
    c0, c1, c2 = c[:, 0], c[:, 1], c[:, 2]
    inner = (c2 > 0) & (np.abs(c1) < 4.0 * c2)  # the vertex -c1 / (4 c2) inside
    den = np.where(inner, c2, 1.0)
    value = np.where(inner, c0 - c2 - c1 * c1 / (8.0 * den), c0 + c2 - np.abs(c1))
    x = np.where(inner, -c1 / (4.0 * den), np.where(c1 > 0, -1.0, 1.0))
    return value, x


def _bound(c: np.ndarray, ends: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lower bound per row (degree >= 2) without the rounding allowance: the quadratic part's
    minimum less the tail, and up to ``BERNSTEIN_MAX_DEGREE`` the Bernstein hull (less its
    conversion error); above it, on a monotone piece (the same bound of the derivative keeps one
    sign), the lower end value (``ends``: at x = -1 and 1). Also the quadratic part's minimum
    and where it is."""
    n = len(c)
    M = _bernstein(c.shape[1] - 1)
    if M is not None:  # the convex hull of the Bernstein coefficients, less their conversion error
        M, mu = M
        quad, x = _quadratic_min(c[:, :3])
        low = quad - np.abs(c[:, 3:]).sum(axis=1)
        hull = (c @ M).min(axis=1) - mu * ROUND_RTOL * c.shape[1] * np.abs(c).sum(axis=1)
        return np.maximum(low, hull), quad, x
    d = _at_least_quadratic(c @ _derivative_matrix(c.shape[1] - 1))
    quad, x = _quadratic_min(np.concatenate([c[:, :3], d[:, :3], -d[:, :3]]))
    low = quad[:n] - np.abs(c[:, 3:]).sum(axis=1)
    tail = np.abs(d[:, 3:]).sum(axis=1)
    up, down = quad[n : 2 * n] > tail, quad[2 * n :] > tail
    return np.where(up, ends[:, 0], np.where(down, ends[:, 1], low)), quad[:n], x[:n]


def _step_numpy(c: np.ndarray) -> tuple[np.ndarray, np.ndarray, int, float, float]:
    """One bounding step on rows of Chebyshev coefficients ``c`` (degree >= 2): ``(low, ends,
    j, x_j, v_j)`` with ``low`` :func:`_bound` (the rounding allowance apart), ``ends`` the
    values at x = -1 and 1, and ``j`` the row whose quadratic part has the lowest vertex inside
    (-1, 1), ``x_j`` where and ``v_j`` the series' value there (``j = -1`` without one): a
    round's bounds in :func:`_minimize_numpy` (:func:`_row_cheap` and :func:`_row_bound` in the
    compiled twin)."""
    ends = c @ _end_matrix(c.shape[1] - 1)  # (pieces, 2): at x = -1 and x = 1
    low, quad, x = _bound(c, ends)
    j = int(np.argmin(np.where(np.abs(x) < 1.0, quad, np.inf)))
    if not abs(x[j]) < 1.0:
        return low, ends, -1, 0.0, 0.0
    vj = float(c[j] @ np.cos(np.arccos(x[j]) * np.arange(c.shape[1])))  # T_k = cos k acos
    return low, ends, j, float(x[j]), vj


def _prune_numpy(c, a, b, scale, low, cut, limit):
    """The pieces whose bound ``low`` is below ``cut``: their bounds less the rounding
    allowance and their midpoints, and, when there are at most ``limit`` of them, their
    ``SPLIT_PARTS`` equal parts (coefficients, starts, ends, scales; none above ``limit``): a
    round's pruning in :func:`_minimize_numpy` (in :func:`_minimize_loops` in the compiled twin)."""
    keep = low < cut
    ck, ak, bk, sk = c[keep], a[keep], b[keep], scale[keep]
    out = (low[keep] - _allowance(ck, sk), 0.5 * (ak + bk))
    if len(ck) > limit:
        return out + (np.zeros((0, c.shape[1])), np.zeros(0), np.zeros(0), np.zeros(0))
    return out + subdivide(ck, ak, bk, SPLIT_PARTS) + (np.repeat(sk, SPLIT_PARTS),)


def _row_cheap(c, i, m):  # pragma: no cover - compiled by numba
    """Row ``i`` of :func:`_bound` (its first ``m`` coefficients) in loops, for the compiled
    kernels, first part: ``(quadratic part's minimum less the tail, value at -1, value at 1,
    quadratic part's minimum, where, sum of |c|)``."""
    e0 = 0.0
    e1 = 0.0
    sign = 1.0
    total = 0.0
    tail = 0.0
    for k in range(m):
        v = c[i, k]
        e0 += sign * v
        e1 += v
        sign = -sign
        total += abs(v)
        if k >= 3:
            tail += abs(v)
    c0, c1, c2 = c[i, 0], c[i, 1], c[i, 2]
    if c2 > 0.0 and abs(c1) < 4.0 * c2:  # the vertex inside
        quad = c0 - c2 - c1 * c1 / (8.0 * c2)
        x = -c1 / (4.0 * c2)
    else:
        quad = c0 + c2 - abs(c1)
        x = -1.0 if c1 > 0.0 else 1.0
    return quad - tail, e0, e1, quad, x, total


def _row_bound(c, i, m, M, mu, hull, D, md, d, round_rtol, low, e0, e1, total):  # pragma: no cover
    """Second part (compiled by numba): the bound of :func:`_bound` from the first
    (:func:`_row_cheap`'s ``low, e0, e1, total``): with the Bernstein hull when ``hull`` (``M``
    the Bernstein matrix, ``mu`` its largest column sum), else the monotone bound (``D`` the
    derivative matrix, ``md`` columns, ``d`` a work array). It is at least ``low`` (the
    monotone bound: up to round-off, an end value being at least any lower bound). ``d`` holds
    at least ``max(m, md, 3)`` values."""
    if hull:  # the Bernstein coefficients, summed column-wise in d (at least m long)
        for col in range(m):
            d[col] = 0.0
        for k in range(m):
            v = c[i, k]
            for col in range(m):
                d[col] += v * M[k, col]
        h = np.inf
        for col in range(m):
            h = min(h, d[col])
        return max(low, h - mu * round_rtol * m * total)
    for col in range(max(md, 3)):
        acc = 0.0
        if col < md:
            for k in range(m):
                acc += c[i, k] * D[k, col]
        d[col] = acc
    dtail = 0.0
    for k in range(3, md):
        dtail += abs(d[k])
    for s in (1.0, -1.0):
        f0, f1, f2 = s * d[0], s * d[1], s * d[2]
        if f2 > 0.0 and abs(f1) < 4.0 * f2:
            dq = f0 - f2 - f1 * f1 / (8.0 * f2)
        else:
            dq = f0 + f2 - abs(f1)
        if dq > dtail:  # increasing (s = 1): the lower end value; decreasing: the upper end's
            return e0 if s > 0.0 else e1
    return low


def _excess_loops(c, lo, hi, M, mu, hull, D, round_rtol, allowance):  # pragma: no cover - numba
    """:func:`excess_bound` in loops (compiled with Numba; the twin is :func:`_excess_numpy`):
    each row's two margins ``hi - P`` and ``P - lo`` formed in a work array and bounded."""
    n, m = c.shape
    w = np.empty((2, max(m, 3)))
    w[:, m:] = 0.0
    d = np.zeros(max(m, D.shape[1], 3))
    worst = -np.inf
    for i in range(n):
        w[0, 0], w[1, 0] = hi - c[i, 0], c[i, 0] - lo
        for k in range(1, m):
            w[0, k], w[1, k] = -c[i, k], c[i, k]
        for r in range(2):
            cheap, e0, e1, _, _, total = _row_cheap_jit(w, r, w.shape[1])
            if allowance * total - cheap <= worst:  # the full bound (>= cheap) cannot raise it
                continue
            low = _row_bound_jit(w, r, w.shape[1], M, mu, hull, D, D.shape[1], d, round_rtol, cheap, e0, e1,
                                 total)
            worst = max(worst, allowance * total - low)
    return worst


def _minimize_loops(c, m, g, a, b, Ms, mus, hulls, Ds, mds, Ss, parts, atol, floor, max_rounds,
                    max_pieces, round_rtol):  # pragma: no cover - compiled by numba
    """The rounds of :func:`minimize` in loops (compiled with Numba; the NumPy twin is the loop
    in :func:`minimize`, the same steps up to round-off). Row i of ``c`` holds the first
    ``m[g[i]]`` Chebyshev coefficients of a piece of group ``g[i]``; per group, ``Ms``, ``mus``,
    ``hulls``, ``Ds``, ``mds`` as in :func:`_row_bound`, ``Ss`` the :func:`split_matrix`;
    ``floor`` nan for none. Returns ``(best, best_end, best_t, tries, left_low, left_mid)``."""
    G = len(m)
    n = c.shape[0]
    scale = np.empty(n)
    for i in range(n):
        acc = 0.0
        for k in range(m[g[i]]):
            acc += abs(c[i, k])
        scale[i] = acc
    best = np.inf
    best_end = np.inf
    best_t = np.nan
    tries = np.empty(2 * G * (max_rounds + 1))
    nt = 0
    d = np.zeros(max(c.shape[1], 3))
    left_low = np.empty(0)
    left_mid = np.empty(0)
    for rnd in range(max_rounds + 1):
        n = c.shape[0]
        low = np.empty(n)  # the cheap bound, then (where it does not clear the cut) the full one
        end0, end1, total = np.empty(n), np.empty(n), np.empty(n)
        rows = np.zeros(G, dtype=np.int64)
        ev = np.full(G, np.inf)
        et = np.zeros(G)
        qv = np.full(G, np.inf)
        qx = np.zeros(G)
        qj = np.full(G, -1, dtype=np.int64)
        for i in range(n):
            gi = g[i]
            rows[gi] += 1
            low[i], e0, e1, quad, x, total[i] = _row_cheap_jit(c, i, m[gi])
            end0[i], end1[i] = e0, e1
            if e0 < ev[gi]:
                ev[gi] = e0
                et[gi] = a[i]
            if e1 < ev[gi]:
                ev[gi] = e1
                et[gi] = b[i]
            if abs(x) < 1.0 and quad < qv[gi]:
                qv[gi] = quad
                qx[gi] = x
                qj[gi] = i
        for gi in range(G):
            if rows[gi] == 0:
                continue
            best = min(best, ev[gi])
            if rnd == 0:  # at a break the evaluator may take the next piece: the coefficients
                if ev[gi] < best_end:
                    best_end = ev[gi]
                    best_t = et[gi]
            else:
                tries[nt] = et[gi]
                nt += 1
            j = qj[gi]
            if j >= 0:
                theta = np.arccos(qx[gi])
                vj = 0.0
                for k in range(m[gi]):
                    vj += c[j, k] * np.cos(k * theta)
                best = min(best, vj)
                tries[nt] = 0.5 * (a[j] + b[j]) + 0.5 * (b[j] - a[j]) * qx[gi]
                nt += 1
        cut = (best if np.isnan(floor) else min(best, floor)) - atol
        count = 0
        for i in range(n):
            if low[i] < cut:  # the full bound only where the cheap one does not clear the piece
                gi = g[i]
                low[i] = _row_bound_jit(c, i, m[gi], Ms[gi], mus[gi], hulls[gi], Ds[gi], mds[gi], d,
                                        round_rtol, low[i], end0[i], end1[i], total[i])
                if low[i] < cut:
                    count += 1
        left_low = np.empty(count)
        left_mid = np.empty(count)
        r = 0
        for i in range(n):
            if low[i] < cut:
                left_low[r] = low[i] - round_rtol * m[g[i]] * scale[i]
                left_mid[r] = 0.5 * (a[i] + b[i])
                r += 1
        if count == 0 or count > max_pieces:
            break
        c2 = np.zeros((count * parts, c.shape[1]))
        g2 = np.empty(count * parts, dtype=np.int64)
        a2 = np.empty(count * parts)
        b2 = np.empty(count * parts)
        s2 = np.empty(count * parts)
        r = 0
        for i in range(n):
            if not low[i] < cut:
                continue
            gi = g[i]
            mi = m[gi]
            h = b[i] - a[i]
            for p in range(parts):
                row = r * parts + p
                for k in range(mi):  # c2[row] = c[i] @ S's block p, summed column-wise
                    v = c[i, k]
                    for col in range(mi):
                        c2[row, col] += v * Ss[gi, k, p * mi + col]
                g2[row] = gi
                a2[row] = a[i] + h * (p / parts)
                b2[row] = b[i] if p == parts - 1 else a[i] + h * ((p + 1) / parts)
                s2[row] = scale[i]
            r += 1
        c, g, a, b, scale = c2, g2, a2, b2, s2
    return best, best_end, best_t, tries[:nt], left_low, left_mid


@cache  # fixed per process: one look-up per call on the hot path
def _kernel():
    """``(_minimize_loops, _excess_loops)`` compiled (:func:`cvxavoid._numba.compiled`), or None
    when Numba is not installed (the NumPy twins run). The row helpers both kernels call are
    compiled first and bound to the globals the kernels read."""
    global _row_cheap_jit, _row_bound_jit
    if compiled(_row_cheap) is None:
        return None
    _row_cheap_jit, _row_bound_jit = compiled(_row_cheap), compiled(_row_bound)
    return compiled(_minimize_loops), compiled(_excess_loops)


_row_cheap_jit, _row_bound_jit = _row_cheap, _row_bound  # compiled once :func:`_kernel` has run

#: Whether the bounds and :func:`minimize` run compiled where Numba is installed (the tests
#: compare the twins).
COMPILED = True


@lru_cache(maxsize=64)
def _packed(qs: tuple[int, ...]) -> tuple:
    """The per-degree matrices of the compiled kernels for groups of degrees ``qs``, padded to
    the largest: ``(m, Ms, mus, hulls, Ds, mds, Ss)`` (see :func:`_minimize_loops`)."""
    mmax = max(qs) + 1
    G = len(qs)
    Ms, Ds = np.zeros((G, mmax, mmax)), np.zeros((G, mmax, mmax))
    Ss = np.zeros((G, mmax, SPLIT_PARTS * mmax))
    mus, hulls = np.zeros(G), np.zeros(G, dtype=bool)
    for i, q in enumerate(qs):
        B = _bernstein(q)
        if B is not None:
            Ms[i, : q + 1, : q + 1], mus[i], hulls[i] = B[0], B[1], True
        Ds[i, : q + 1, :q] = _derivative_matrix(q)
        Ss[i, : q + 1, : SPLIT_PARTS * (q + 1)] = split_matrix(q, SPLIT_PARTS)
    m = np.array(qs, dtype=np.int64) + 1
    for x in (m, Ms, mus, hulls, Ds, Ss):
        x.setflags(write=False)
    return m, Ms, mus, hulls, Ds, m - 1, Ss


_NO_MATRIX = np.zeros((0, 0))


#: The Bernstein hull joins the bounds up to this degree: beyond it the conversion from the
#: Chebyshev coefficients amplifies their rounding by more than 1e-6 / ROUND_RTOL (its largest
#: column sum grows like 2.6^q: 53 at q = 6, 1.2e4 at 14, 7.7e5 at 20, 3.4e24 at 82).
BERNSTEIN_MAX_DEGREE = 20


@lru_cache(maxsize=64)
def _bernstein(q: int) -> tuple[np.ndarray, float] | None:
    """``(M, mu)``: ``c @ M`` the Bernstein coefficients of degree q of the Chebyshev series
    ``c`` on the same piece (``M[k, j]``: T_k's j-th, computed in exact rational arithmetic,
    then rounded), ``mu`` its largest absolute column sum; None above BERNSTEIN_MAX_DEGREE."""
    if q > BERNSTEIN_MAX_DEGREE:
        return None
    T = [[1], [0, 1]]  # T_k's power coefficients in x, exact
    for k in range(2, q + 1):
        up = [0] + [2 * v for v in T[k - 1]]
        T.append([u - v for u, v in zip(up, T[k - 2] + [0] * (len(up) - len(T[k - 2])), strict=True)])
    xs = [[comb(m, i) * 2**i * (-1) ** (m - i) for i in range(m + 1)] for m in range(q + 1)]  # (2s - 1)^m
    M = np.empty((q + 1, q + 1))
    for k in range(q + 1):
        ps = [0] * (q + 1)  # T_k(2 s - 1) in powers of s
        for m, cm in enumerate(T[k]):
            for i, v in enumerate(xs[m]):
                ps[i] += cm * v
        for j in range(q + 1):  # s^i = sum_(j >= i) C(j, i) / C(q, i) B_j
            M[k, j] = float(sum(Fraction(ps[i] * comb(j, i), comb(q, i)) for i in range(j + 1)))
    M.setflags(write=False)
    return M, float(np.abs(M).sum(axis=0).max())


def lower_bound(c: np.ndarray, scale: np.ndarray | None = None) -> np.ndarray:
    """A rigorous lower bound, per row of Chebyshev coefficients ``c`` (pieces, q + 1), of the
    polynomial on its piece: the quadratic part's minimum minus the tail's sum of |c_k| (on a
    monotone piece, the lower end value), minus the rounding allowance (``ROUND_RTOL`` (q + 1)
    ``scale``; ``scale`` the sum of |c| of the piece the coefficients came from, default each
    row's own)."""
    return _step_numpy(_at_least_quadratic(c))[0] - _allowance(c, scale)


def excess_bound(c: np.ndarray, lo: float, hi: float) -> float:
    """The largest excess of the rows' polynomials (Chebyshev coefficients ``c``, pieces x
    (q + 1)) over ``[lo, hi]`` that their bounds allow: the largest of ``-lower_bound`` of the
    margins ``hi - P`` and ``P - lo`` (<= 0 when every piece is certified within; rigorous,
    rounding allowance included)."""
    kernels = _kernel() if COMPILED else None
    if kernels is None:
        return _excess_numpy(c, lo, hi)
    q = c.shape[1] - 1
    c = np.ascontiguousarray(c, dtype=float)
    return kernels[1](c, lo, hi, *_excess_tables(q), ROUND_RTOL, ROUND_RTOL * (q + 1))


def _excess_tables(q: int) -> tuple[np.ndarray, float, bool, np.ndarray]:
    """The tables :func:`excess_bound`'s kernel bounds a degree-``q`` polynomial with:
    ``(M, mu, hull, D)``, the Bernstein hull's matrix and its factor where it exists (``hull``),
    else the derivative matrix for the monotone-piece bound (the unused one empty)."""
    m = max(q, 2)
    B = _bernstein(m)
    if B is not None:
        return B[0], B[1], True, _NO_MATRIX
    return _NO_MATRIX, 0.0, False, _derivative_matrix(m)


def _excess_numpy(c: np.ndarray, lo: float, hi: float) -> float:
    """:func:`excess_bound` in NumPy (the twin of :func:`_excess_loops`)."""
    return float(-lower_bound(margins(c, lo, hi)).min())


def margins(c: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Chebyshev coefficients (2 pieces, q + 1) of ``hi - P`` on every piece, then of
    ``P - lo``, from those of ``P``."""
    m = np.empty((2 * len(c), c.shape[1]))
    m[: len(c), 0], m[len(c):, 0] = hi - c[:, 0], c[:, 0] - lo
    m[: len(c), 1:], m[len(c):, 1:] = -c[:, 1:], c[:, 1:]
    return m


def upper_bound(c: np.ndarray, scale: np.ndarray | None = None) -> np.ndarray:
    """A rigorous upper bound of the polynomial on its piece (:func:`lower_bound` of ``-P``)."""
    return -lower_bound(-c, scale)


@lru_cache(maxsize=64)
def split_matrix(q: int, parts: int) -> np.ndarray:
    """``S`` (q + 1, parts (q + 1)): the Chebyshev coefficients of a degree-q polynomial on the
    ``parts`` equal sub-intervals of its piece are ``(c @ S).reshape(parts, q + 1)`` (the series
    at each part's Chebyshev points, then the transform)."""
    out = []
    for i in range(parts):
        x = -1.0 + 2.0 * (i + chebyshev_s(q)) / parts
        out.append(_transform(q) @ _vandermonde(x, q))
    S = np.array(out).reshape(parts * (q + 1), q + 1).T.copy()
    S.setflags(write=False)
    return S


def subdivide(c: np.ndarray, a: np.ndarray, b: np.ndarray, parts: int):
    """The Chebyshev coefficients ``c`` (pieces, q + 1) on ``[a, b]`` re-expressed on ``parts``
    equal sub-intervals of each piece: ``(coef, starts, ends)`` with ``parts`` times the pieces
    (in order)."""
    q = c.shape[1] - 1
    cs = (c @ split_matrix(q, parts)).reshape(-1, q + 1)
    edges = a[:, None] + (b - a)[:, None] * (np.arange(parts + 1) / parts)
    edges[:, -1] = b  # the pieces' own ends, exactly
    return cs, edges[:, :-1].ravel(), edges[:, 1:].ravel()


def minimize(
    groups: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
    evaluate: Callable[[np.ndarray], np.ndarray],
    floor: float | None = None,
    atol: float | None = None,
) -> tuple[float, float] | None:
    """Minimum over continuous time of a piecewise polynomial given in Chebyshev form.

    Parameters
    ----------
    groups : sequence of (coef, a, b)
        Pieces of one degree q each: ``coef`` (pieces, q + 1) Chebyshev coefficients on
        ``[a_k, b_k]`` (arrays of piece starts and ends, s). Together they cover the domain.
    evaluate : callable
        ``evaluate(t) -> values``: the polynomial itself at times ``t`` (the exact evaluation;
        the coefficients only bound it).
    floor : float, optional
        Only a minimum below ``floor`` is wanted: None is returned when every piece's lower
        bound is at least ``floor`` (the polynomial is certified ``>= floor``).
    atol : float, optional
        The polynomial is certified ``>= value - atol`` (less the rounding allowance,
        ``ROUND_RTOL`` (q + 1) times the sum of |coefficients| of the given pieces); default
        ``MINIMIZE_RTOL`` times the largest |coefficient|.

    Returns
    -------
    (value, time) or None
        The minimum (attained at ``time``); ``(inf, nan)`` without pieces.
    """
    groups = _by_degree([(_at_least_quadratic(c), a, b) for c, a, b in groups if len(c)])
    if not groups:
        return None if floor is not None else (float("inf"), float("nan"))
    if atol is None:
        atol = MINIMIZE_RTOL * max(float(np.abs(c).max()) for c, _, _ in groups)
    kernels = _kernel() if COMPILED else None
    if kernels is None:
        best, best_end, best_t, tries, left_low, left_mid = _minimize_numpy(groups, floor, atol)
    else:
        qs = tuple(c.shape[1] - 1 for c, _, _ in groups)
        m, Ms, mus, hulls, Ds, mds, Ss = _packed(qs)
        if len(groups) == 1:
            c, a, b = groups[0]
        else:  # one array, each row padded to the largest degree
            c = np.zeros((sum(len(c) for c, _, _ in groups), max(qs) + 1))
            r = 0
            for c_, _, _ in groups:
                c[r : r + len(c_), : c_.shape[1]] = c_
                r += len(c_)
            a, b = (np.concatenate([g[k] for g in groups]) for k in (1, 2))
        g = (np.zeros(len(c), dtype=np.int64) if len(groups) == 1
             else np.repeat(np.arange(len(groups)), [len(c) for c, _, _ in groups]))
        best, best_end, best_t, tries, left_low, left_mid = kernels[0](
            np.ascontiguousarray(c, dtype=float), m, g, np.asarray(a, dtype=float),
            np.asarray(b, dtype=float), Ms, mus, hulls, Ds, mds, Ss, SPLIT_PARTS, float(atol),
            np.nan if floor is None else float(floor), MAX_ROUNDS, MAX_PIECES, ROUND_RTOL)
    if floor is not None and best >= floor - atol and not len(left_low):
        return None
    value, where = best_end, best_t
    if len(tries):
        v = evaluate(tries)
        j = int(np.argmin(v))
        if v[j] < value:
            value, where = float(v[j]), float(tries[j])
    if len(left_low):  # stopped with pieces left uncertified: report their lower bound (never above)
        k = int(np.argmin(left_low))
        if left_low[k] < value - atol:
            value, where = float(left_low[k]), float(left_mid[k])
    return float(value), float(where)


def _minimize_numpy(groups: list, floor: float | None, atol: float):
    """The rounds of :func:`minimize` in NumPy (the twin of :func:`_minimize_loops`):
    ``(best, best_end, best_t, tries, left_low, left_mid)``, the lowest candidate value, the
    lowest value at a given piece's end and where, the candidate times to evaluate exactly,
    and the bounds and midpoints of the pieces left uncertified."""
    best = np.inf  # the lowest candidate value (from the coefficients): an upper bound
    best_end, best_t = np.inf, np.nan  # the lowest at a given piece's end, and where
    tries: list[float] = []  # candidate times inside given pieces, evaluated exactly at the end
    live = [(c, a, b, np.abs(c).sum(axis=1)) for c, a, b in groups]
    nxt: list = []
    for round_ in range(MAX_ROUNDS + 1):
        bounds = []
        for c, a, b, _ in live:
            low, ends, j, xj, vj = _step_numpy(c)  # the rounding allowance apart
            k = int(np.argmin(ends))
            i, side = divmod(k, 2)
            tk = float(b[i] if side else a[i])
            v = float(ends[i, side])
            best = min(best, v)
            if round_ == 0:  # at a break the evaluator may take the next piece: the coefficients
                if v < best_end:
                    best_end, best_t = v, tk
            else:  # inside a given piece: evaluated exactly
                tries.append(tk)
            if j >= 0:  # the lowest vertex of a quadratic part: its value there
                best = min(best, vj)
                tries.append(float(0.5 * (a[j] + b[j]) + 0.5 * (b[j] - a[j]) * xj))
            bounds.append(low)
        cut = best - atol if floor is None else min(best, floor) - atol
        nxt = []  # per group: the pieces left (bounds, midpoints) and their parts
        for (c, a, b, scale), low in zip(live, bounds, strict=True):
            kept = _prune_numpy(c, a, b, scale, low, cut, MAX_PIECES)
            if len(kept[0]):
                nxt.append(kept)
        if not nxt or sum(len(g[0]) for g in nxt) > MAX_PIECES:
            break
        live = [g[2:] for g in nxt]
    left = nxt if nxt else [(np.zeros(0), np.zeros(0))]
    return (best, best_end, best_t, np.array(tries), np.concatenate([g[0] for g in left]),
            np.concatenate([g[1] for g in left]))


def _by_degree(groups: list) -> list:
    """The groups' pieces merged per degree (one array each: fewer, larger operations)."""
    out: dict[int, list] = {}
    for g in groups:
        out.setdefault(g[0].shape[1], []).append(g)
    return [gs[0] if len(gs) == 1 else tuple(np.concatenate(x) for x in zip(*gs, strict=True))
            for gs in out.values()]


def _at_least_quadratic(c: np.ndarray) -> np.ndarray:
    """``c`` with zero columns appended up to degree 2 (the bounds' quadratic part)."""
    return c if c.shape[1] >= 3 else np.pad(c, ((0, 0), (0, 3 - c.shape[1])))


@lru_cache(maxsize=128)
def _derivative_matrix(q: int) -> np.ndarray:
    """(q + 1, q): ``c @ D`` are the Chebyshev coefficients of the series' derivative in x."""
    D = np.polynomial.chebyshev.chebder(np.eye(q + 1), axis=1) if q else np.zeros((1, 1))
    D = np.ascontiguousarray(D)
    D.setflags(write=False)
    return D


@lru_cache(maxsize=128)
def _end_matrix(q: int) -> np.ndarray:
    """(q + 1, 2): a series' values at x = -1 and x = 1."""
    M = np.column_stack([(-1.0) ** np.arange(q + 1), np.ones(q + 1)])
    M.setflags(write=False)
    return M


def below(
    groups: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
    level: float,
    evaluate: Callable[[np.ndarray], np.ndarray],
) -> list[tuple[float, float]]:
    """The time intervals on which a piecewise polynomial (Chebyshev form, as in
    :func:`minimize`) is below ``level``: sorted, disjoint ``(start, end)`` pairs.

    Pieces whose lower bound is at least ``level`` are skipped, those whose upper bound is below
    it are wholly in; the others are cut at the roots of ``P - level`` (bracketed on
    ``BELOW_POINTS`` uniform values per piece, located by the bracket's secant) and each part is
    kept where ``evaluate`` at its midpoint is below.
    """
    parts = []
    grid = np.linspace(-1.0, 1.0, BELOW_POINTS)
    for c, a, b in groups:
        if not len(c):
            continue
        lo, hi = lower_bound(c), upper_bound(c)
        inside = hi < level
        parts.extend(zip(a[inside], b[inside], strict=True))
        cross = np.flatnonzero((lo < level) & ~inside)
        if not len(cross):
            continue
        V = (c[cross] - level * (np.arange(c.shape[1]) == 0)) @ _grid_vandermonde(c.shape[1] - 1).T
        sign = V > 0
        k, i = np.nonzero(sign[:, :-1] != sign[:, 1:])
        v0, v1 = V[k, i], V[k, i + 1]
        x = grid[i] - v0 * (grid[i + 1] - grid[i]) / np.where(v1 != v0, v1 - v0, 1.0)
        for row, piece in enumerate(cross):
            s = a[piece] + 0.5 * (np.sort(x[k == row]) + 1.0) * (b[piece] - a[piece])
            cuts = np.unique(np.r_[a[piece], s, b[piece]])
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


@lru_cache(maxsize=64)
def _grid_vandermonde(q: int) -> np.ndarray:
    V = _vandermonde(np.linspace(-1.0, 1.0, BELOW_POINTS), q)
    V.setflags(write=False)
    return V
