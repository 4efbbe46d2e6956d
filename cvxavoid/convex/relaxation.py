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

from cvxavoid.transcription.collocation import Transcription

__all__ = ["PointRelaxation", "BOUND_POINTS"]

#: Number of sample times used by the bound.
BOUND_POINTS = 48
#: Relative loosening of every bound (round-off safety: a bound must never exceed the optimum).
SAFETY = 1e-6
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
    """

    def __init__(
        self,
        tr: Transcription,
        rows: sp.spmatrix,
        sample_t: np.ndarray,
        spacing: float,
        points: int = BOUND_POINTS,
    ) -> None:
        self.G = None
        self.index = np.zeros(0, dtype=int)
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
        gives ``g(mu) = -1/2 mu' G mu + sum_j mu_j beta_j <= optimum``. The best ``mu`` solves
        the stationarity equations on the active points when that solution has the right signs
        (typical where every point of a side's window pushes the same way); otherwise it is a
        nonnegative least-squares problem, on the same Cholesky factor. Whatever ``mu`` comes
        out, ``g`` of it is a valid bound.
        """
        if self.G is None:
            return 0.0
        lo_s, hi_s = lo[self.index], hi[self.index]
        if np.any(lo_s > hi_s):
            return float("inf")  # the relaxation itself is infeasible
        up, down = lo_s > 0, hi_s < 0
        active = np.flatnonzero(up | down)
        if not len(active):
            return 0.0
        sign = np.where(up, 1.0, -1.0)[active]
        beta = np.where(up, lo_s, -hi_s)[active]  # |bound| > 0
        G = self.G[active[:, None], active] * np.outer(sign, sign)
        R, info = _potrf(G, lower=0, clean=1)  # G = R'R
        if info != 0:
            return 0.0
        c, _ = _trtrs(R, beta, lower=0, trans=1)  # R' c = beta
        nu, _ = _trtrs(R, c, lower=0)  # G nu = beta: the unconstrained optimum of g
        if np.any(nu < 0.0):
            nu, _ = nnls(R, c, maxiter=50 * len(beta))
        value = -0.5 * float(nu @ G @ nu) + float(beta @ nu)
        return max(value, 0.0) * (1.0 - SAFETY)
