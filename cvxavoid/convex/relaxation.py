"""Cheap lower bounds on the cost of a side assignment, for pruning the side search.

Keep only the keep-out bounds at a few "bound points" ``t_1..t_m`` and drop the input limits:
the minimum cost of passing through deviations ``d = (d(t_1), ..., d(t_m))`` is
``1/2 d' G^{-1} d`` with ``G = E M E'``, where ``E`` interpolates the deviation at the points
and ``M`` is the z-block of the inverse KKT matrix of ``min 1/2 z'Pz s.t. A_eq z = 0`` (the
equilibrium-to-equilibrium problem). The bound for an assignment is then a tiny box-
constrained least-squares problem in ``d``, bounded from below through its Lagrange dual so the
number is valid however accurately it is solved; it is a relaxation of the side's QP, so it
never exceeds that QP's optimum. ``G`` depends only on the mesh and the points and is computed once
per :class:`~cvxavoid.convex.planner.Planner` (one sparse LU factorization, m solves).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.optimize import nnls

from cvxavoid._numba import compiled
from cvxavoid.transcription.collocation import Transcription

__all__ = ["PointRelaxation", "BOUND_POINTS"]

#: Number of sample times used by the bound.
BOUND_POINTS = 48
#: Relative loosening of every bound (round-off safety: a bound must never exceed the optimum).
SAFETY = 1e-6
#: Iterations of the multipliers' NNLS per bound point.
MAX_ITER_FACTOR = 50
# LAPACK's Cholesky factorization and triangular solve, without scipy.linalg's checks per call
_potrf, _trtrs = sla.lapack.get_lapack_funcs(("potrf", "trtrs"), (np.zeros(1),))


class PointRelaxation:
    """Lower bounds from the keep-out at a subset of the sample times.

    Parameters
    ----------
    tr : Transcription
        Supplies ``A_eq`` and the cost matrix.
    rows : sparse matrix (K, n_vars)
        Deviation rows at all K sample times.
    sample_t : ndarray (K,)
        The sorted sample times (s).
    spacing : float
        Minimum distance between bound points (s); points closer than the maneuver's time scale
        are so correlated that ``G`` is numerically singular.
    points : int
        At most this many bound points, evenly spread.
    compiled : bool
        Compute the bounds with the Numba kernel (:func:`_dual_loops`, compiled here, on
        construction, if Numba is installed), else with NumPy and SciPy (:func:`_dual_numpy`).
        The fast path asks for it (it uses Numba anyway); the plain path does not import Numba.
    """

    def __init__(
        self,
        tr: Transcription,
        rows: sp.spmatrix,
        sample_t: np.ndarray,
        spacing: float,
        points: int = BOUND_POINTS,
        compiled: bool = False,
    ) -> None:
        self.G = None
        self.index = np.zeros(0, dtype=int)
        self._kernel = _kernel() if compiled else None
        if self._kernel is not None:  # compile (or load from the cache) now, not in a solve
            self._kernel(np.eye(1), np.zeros(1, dtype=np.int64), np.zeros(1), np.zeros(1), 1)
        if rows.shape[0] == 0:
            return
        keep, last = [], -np.inf
        for j, t in enumerate(sample_t):
            if t - last >= spacing:
                keep.append(j)
                last = t
        keep = np.asarray(keep)
        self.index = keep[
            np.unique(np.linspace(0, len(keep) - 1, min(points, len(keep))).round().astype(int))
        ]
        E = sp.csr_matrix(rows)[self.index]
        kkt = sp.bmat([[tr.cost_matrix(), tr.A_eq.T], [tr.A_eq, None]], format="csc")
        try:
            lu = spla.splu(kkt)
        except RuntimeError:  # singular: give no bound rather than a wrong one
            return
        rhs = np.zeros((kkt.shape[0], len(self.index)))
        rhs[: tr.n_vars] = E.T.toarray()
        G = E @ lu.solve(rhs)[: tr.n_vars]
        G = 0.5 * (G + G.T)
        # enlarging G (Loewner order) only lowers the bound: keeps it valid and G invertible
        self.G = G + 1e-6 * np.trace(G) / len(G) * np.eye(len(G))

    def bound(self, lo: np.ndarray, hi: np.ndarray) -> float:
        """Lower bound (scaled cost units) for ``lo <= d <= hi`` at the sample times.

        Weak duality: for the relaxation ``min 1/2 d' G^{-1} d`` over the box, every multiplier
        vector ``mu`` with ``mu_j >= 0`` on lower-bounded and ``<= 0`` on upper-bounded points
        gives ``g(mu) = -1/2 mu' G mu + sum_j mu_j beta_j <= optimum``. The best ``mu`` is a
        nonnegative least-squares problem (:func:`_dual_loops` compiled with Numba, or
        :func:`_dual_numpy`: the same optimum to round-off); whatever it returns, ``g`` of it
        is a valid bound.
        """
        if self.G is None:
            return 0.0
        if self._kernel is None:
            value = _dual_numpy(self.G, self.index, lo, hi)
        else:
            value = self._kernel(self.G, self.index, np.asarray(lo, dtype=float),
                                 np.asarray(hi, dtype=float), MAX_ITER_FACTOR * len(self.index))
        if value == np.inf:
            return float("inf")  # the relaxation itself is infeasible
        return max(float(value), 0.0) * (1.0 - SAFETY)


def _dual_numpy(G: np.ndarray, index: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """The dual bound's value ``g(nu)`` (before :data:`SAFETY`; ``inf`` if the box is empty at
    a point): the stationarity equations on the active points when their solution has the
    right signs (typical where every point of a side's window pushes the same way), else
    SciPy's NNLS on the same Cholesky factor. The NumPy twin of :func:`_dual_loops`."""
    lo_s, hi_s = lo[index], hi[index]
    if np.any(lo_s > hi_s):
        return np.inf
    up, down = lo_s > 0, hi_s < 0
    active = np.flatnonzero(up | down)
    if not len(active):
        return 0.0
    sign = np.where(up, 1.0, -1.0)[active]
    beta = np.where(up, lo_s, -hi_s)[active]  # |bound| > 0
    G = G[active[:, None], active] * np.outer(sign, sign)
    R, info = _potrf(G, lower=0, clean=1)  # G = R'R
    if info != 0:
        return 0.0
    c, _ = _trtrs(R, beta, lower=0, trans=1)  # R' c = beta
    nu, _ = _trtrs(R, c, lower=0)  # G nu = beta: the unconstrained optimum of g
    if np.any(nu < 0.0):
        nu, _ = nnls(R, c, maxiter=MAX_ITER_FACTOR * len(beta))
    return -0.5 * float(nu @ G @ nu) + float(beta @ nu)


def _dual_loops(G, index, lo, hi, max_iter):  # pragma: no cover - compiled by Numba
    """:func:`_dual_numpy` in loops, for Numba: ``max_{nu >= 0} -1/2 nu' A nu + beta' nu`` on
    the active points (``A`` the signed block of ``G``) by Lawson and Hanson's active-set
    method in the Gram form, started from the stationary point of the active points with the
    points of nonpositive multiplier dropped until the rest are positive (the typical case
    needs one solve). The Cholesky factor of the passive block is updated, not recomputed: a
    point added is a new last row, a point dropped a rank-one update of the rows after it
    (the same optimum to round-off, for a fraction of a fresh factorization per iteration).
    Every iterate is nonnegative, so the value returned is a valid bound even if ``max_iter``
    (solves) cuts it short."""
    m = index.shape[0]
    sel = np.empty(m, np.int64)
    sgn = np.empty(m)
    beta = np.empty(m)
    n = 0
    scale = 0.0
    for j in range(m):
        lj, hj = lo[index[j]], hi[index[j]]
        if lj > hj:
            return np.inf
        if lj > 0.0 or hj < 0.0:
            sel[n] = j
            sgn[n] = 1.0 if lj > 0.0 else -1.0
            beta[n] = lj if lj > 0.0 else -hj
            scale = max(scale, beta[n])
            n += 1
    if n == 0:
        return 0.0
    A = np.empty((n, n))
    for i in range(n):
        for k in range(n):
            A[i, k] = G[sel[i], sel[k]] * sgn[i] * sgn[k]
    passive = np.ones(n, np.bool_)
    x = np.zeros(n)
    z = np.zeros(n)
    L = np.zeros((n, n))
    y = np.zeros(n)
    u = np.zeros(n)
    # the passive points in the factor's order (a point added later is appended), the leading
    # rows of L that factor their block and the leading entries of y = L^-1 beta that are
    # current: row a of a Cholesky factor depends on the points p[0..a] only, so adding a
    # point adds one row; dropping one point is a rank-one update of the rows after it (the
    # Lawson-Hanson step), dropping several refactors the rows from the first (the warm start)
    p = np.arange(n)
    k = n
    valid = 0
    solved = 0
    tol = 1e-12 * scale
    warm = True
    it = 0
    while it < max_iter:
        it += 1
        # z = the stationary point on the passive set (Cholesky of its block), 0 elsewhere
        pd = True
        for a in range(valid, k):
            for b in range(a + 1):
                acc = A[p[a], p[b]]
                for c in range(b):
                    acc -= L[a, c] * L[b, c]
                if a == b:
                    if acc <= 0.0:
                        pd = False
                        break
                    L[a, a] = np.sqrt(acc)
                else:
                    L[a, b] = acc / L[b, b]
            if not pd:
                break
        if not pd:
            break  # numerically singular: keep the last nonnegative iterate
        for i in range(n):
            z[i] = 0.0
        for a in range(min(valid, solved), k):  # L y = beta on p
            acc = beta[p[a]]
            for c in range(a):
                acc -= L[a, c] * y[c]
            y[a] = acc / L[a, a]
        valid = solved = k
        for a in range(k - 1, -1, -1):
            acc = y[a]
            for c in range(a + 1, k):
                acc -= L[c, a] * z[p[c]]
            z[p[a]] = acc / L[a, a]
        if warm:  # drop the points whose multiplier is not positive, until none is left
            kept = 0
            for a in range(k):
                i = p[a]
                if z[i] <= 0.0:
                    passive[i] = False
                    valid = solved = min(valid, a)
                else:
                    p[kept] = i
                    kept += 1
            if kept < k:
                k = kept
                continue
            warm = False
        else:  # Lawson-Hanson: step towards z as far as the iterate stays nonnegative
            alpha = 2.0
            for a in range(k):
                i = p[a]
                if z[i] <= 0.0:
                    alpha = min(alpha, x[i] / (x[i] - z[i]))
            if alpha <= 1.0:
                kept = 0
                first = k
                for a in range(k):
                    i = p[a]
                    x[i] += alpha * (z[i] - x[i])
                    if x[i] <= 0.0 or z[i] <= 0.0 and x[i] <= tol:
                        x[i] = 0.0
                        passive[i] = False
                        first = min(first, a)
                    else:
                        p[kept] = i
                        kept += 1
                if kept == k - 1:
                    # one point dropped, at row q: the rows after it move up one, and their
                    # block gets the dropped column's part back (M M' + u u' = its new L L')
                    q, m = first, k - 1 - first
                    for i in range(m):
                        u[i] = L[q + 1 + i, q]
                        for b in range(q):
                            L[q + i, b] = L[q + 1 + i, b]
                        for b in range(i + 1):
                            L[q + i, q + b] = L[q + 1 + i, q + 1 + b]
                    for b in range(m):
                        r = np.sqrt(L[q + b, q + b] ** 2 + u[b] ** 2)
                        cos, sin = r / L[q + b, q + b], u[b] / L[q + b, q + b]
                        L[q + b, q + b] = r
                        for i in range(b + 1, m):
                            L[q + i, q + b] = (L[q + i, q + b] + sin * u[i]) / cos
                            u[i] = cos * u[i] - sin * L[q + i, q + b]
                    valid, solved = kept, q
                else:
                    valid = solved = min(valid, first)
                k = kept
                continue
        for i in range(n):
            x[i] = z[i]
        # optimal on the passive set: add the free point of steepest ascent, if any
        j = -1
        best = tol
        for i in range(n):
            if passive[i]:
                continue
            acc = beta[i]
            for c in range(n):
                acc -= A[i, c] * x[c]
            if acc > best:
                best = acc
                j = i
        if j < 0:
            break
        passive[j] = True
        p[k] = j
        k += 1
    value = 0.0
    for i in range(n):
        acc = 0.0
        for c in range(n):
            acc += A[i, c] * x[c]
        value += beta[i] * x[i] - 0.5 * x[i] * acc
    return value


def _kernel():
    """:func:`_dual_loops` compiled (:func:`cvxavoid._numba.compiled`), or None when Numba is
    not installed (then :func:`_dual_numpy` computes the bound)."""
    return compiled(_dual_loops)
