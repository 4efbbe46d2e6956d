"""Fast repeated solves of one channel QP: canonicalize once, update vectors, warm-start.

:class:`~cvxavoid.convex.problem.ChannelQP` is a DPP problem, so CVXPY canonicalizes it once and
then only re-applies the parameters. Each solve still pays CVXPY's per-call work and, above
all, a cold interior-point solve (Clarabel: about 25 iterations on Simulation I). Between two
encounters on the same mesh only the keep-out bound vectors ``lo`` and ``hi`` change, and the
optimal active set changes by a few rows. This module exploits that:

1. :func:`canonical_data` extracts CVXPY's canonical cone program once
   (``problem.get_problem_data(cp.CLARABEL)``) together with the affine map from the
   parameters to the constraint vector ``b`` (read from the parametric program's tensor, so
   a solve only multiplies a sparse matrix by ``[lo; hi; 1]``)::

       minimize 1/2 x' P x + c' x   s.t.  A_z x = b_z,  A_n x <= b_n(lo, hi)

2. :class:`CondensedQP` is an exact dual active-set solver (Goldfarb-Idnani) for that
   program. The equality-constrained KKT matrix is factorized once (:class:`ReducedInverse`,
   shared by the QPs of one transcription); the Schur complement ``S = G H G'`` of all
   distinct inequality rows ``G`` is formed once, so an iteration only touches dense vectors
   of the number of rows, and only of the candidate rows (those violated or tight at the
   start, those of the warm start and those the solve is given, e.g. the rows its warm start's
   solve scanned; every row is checked before the answer is). Many
   rows are dependent (the Bernstein rows of a saturated segment: 25 rows for 7 input
   values): such a row enters only through a dual step, and a fresh factorization of the
   active set restarts the iterations when their own updates have lost accuracy. It
   warm-starts from the active set of another solve, and its answer is
   accepted only if the KKT conditions of the *original* cone program hold (equalities,
   primal feasibility of every row, dual signs, stationarity and the duality gap, measured
   with the sparse data), which makes it the global optimum of the convex QP to that gap.
3. :class:`FastQP` wraps a :class:`ChannelQP` with the same ``solve(lo, hi) -> QPSolution``
   signature, with three methods: ``"active_set"`` (default; falls back to the plain CVXPY
   solve whenever it cannot certify its answer, e.g. on an infeasible side; the certified
   multipliers give the keep-out rows' ``bound_duals``), ``"clarabel"``
   (Clarabel's own API on the extracted data, ``b`` updated in place) and ``"osqp"`` (OSQP's
   own API, ``l``/``u`` updated, warm-started from the first solution of the same side
   pattern). A side pattern's warm start is its first solve's, so re-solves do not depend on
   each other (the encounters solved in between).

A :class:`~cvxavoid.convex.planner.Planner` uses it when built with ``fast=True`` (the active
set) or ``fast="clarabel"`` / ``fast="osqp"`` (one of :data:`METHODS`); it wraps every QP it
builds, also after a refinement of the sample times.
"""

from __future__ import annotations

import threading
import time
import warnings
import weakref
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from itertools import pairwise

import cvxpy as cp
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from cvxavoid._numba import compiled
from cvxavoid.convex.problem import UNBOUNDED, ChannelQP, QPSolution, solver_options
from cvxavoid.exceptions import FallbackWarning, ProblemError
from cvxavoid.status import INFEASIBLE, INFEASIBLE_INACCURATE, OPTIMAL, SOLVER_ERROR

__all__ = [
    "METHODS",
    "CanonicalData",
    "canonical_data",
    "CondensedQP",
    "ReducedInverse",
    "ActiveSetResult",
    "FastQP",
    "FastStats",
    "numba_available",
    "warm_up",
]

#: Methods of :class:`FastQP`.
METHODS = ("active_set", "clarabel", "osqp")
#: Primal feasibility tolerance of the active-set solver (scaled units: safety distances).
FEAS_TOL = 1e-9
#: Relative stationarity tolerance of the KKT certificate.
STAT_TOL = 1e-7
#: Largest active set the work arrays hold (beyond it the solve is handed to the fallback).
MAX_ACTIVE = 512
#: Right-hand sides per SuperLU solve when the Schur complement is formed.
_BLOCK = 32
#: A constraint whose Schur complement is below this fraction of its diagonal is dependent.
DEPENDENT_RTOL = 1e-8
#: KKT certificate of an active-set answer (on the sparse data of the cone program): largest
#: equality residual (scaled units), and most negative multiplier relative to the largest one.
EQ_TOL = 1e-8
DUAL_RTOL = 1e-9
#: The certificate's primal feasibility tolerance, in multiples of the solve's ``feas_tol``
#: (the recomputed multipliers move the point by round-off beyond the iterations' tolerance).
PRIMAL_FACTOR = 10.0
#: Largest duality gap ``lam' (b_n - A_n x)`` of a certified answer, relative to the objective
#: (at least 1): its objective is within that much of the optimum. (The rows' own tolerance,
#: ``PRIMAL_FACTOR * feas_tol``, times the multipliers of a saturated side gives gaps of a few
#: 1e-9 there.)
GAP_RTOL = 1e-8
#: A re-solve's candidate rows besides its own (:meth:`CondensedQP.solve`): the rows its side
#: pattern's first solve scanned and those at most this many places from them in the order of
#: the distinct rows (neighbouring sample times, neighbouring Bernstein coefficients), where a
#: perturbed encounter's active rows move to. Measured on the 21 perturbed encounters of
#: Simulation I / vertical_crossing / near_head_on (median iterations): 56 / 105 / 177 without
#: the neighbours, 52 / 85 / 129 with 6 (50 / 93 / 136 with 3, 52 / 85 / 131 with 10).
CANDIDATE_REACH = 6
#: Restarts from a fresh factorization of the active set when the certificate of the point
#: the iterations' own updates end at fails.
MAX_RESTARTS = 4
#: Backend statuses that are an inaccurate infeasibility (Clarabel's and OSQP's own names).
_INACCURATE = ("AlmostPrimalInfeasible", "primal infeasible inaccurate")


# ---------------------------------------------------------------------------------- canonical data
@dataclass(frozen=True)
class CanonicalData:
    """CVXPY's canonical form of a QP with linear constraints and an affine ``b``.

    ``minimize 1/2 x' P x + c' x`` subject to ``A_z x = b_z`` and ``A_n x <= b_n``, with
    ``[b_z; b_n] = B @ [p_1; ...; p_k; 1]`` for the parameter values ``p_i``.

    Attributes
    ----------
    P : scipy.sparse.csc_matrix
        Full symmetric objective matrix (CVXPY hands Clarabel its upper triangle).
    P_triu : scipy.sparse.csc_matrix
        Its upper triangle, as Clarabel and OSQP take it.
    c : ndarray
    A : scipy.sparse.csc_matrix
        All constraint rows, zero-cone rows first.
    n_zero : int
        Number of equality rows.
    B : scipy.sparse.csr_matrix
        Affine map from the stacked parameter vector (plus a trailing 1) to ``b``.
    param_slices : list of slice
        Where each parameter's (flattened) value goes in that vector.
    var_offset, var_size : int
        Where the CVXPY variable sits in ``x``.
    offset : float
        Constant term of the objective.
    blocks : list of (rows, cols, coef)
        Per parameter, its rows of ``b``, the entries of its value they take (None: each in
        order) and their coefficients: the parameter map read once, for ``b`` and the duals.
    """

    P: sp.csc_matrix
    P_triu: sp.csc_matrix
    c: np.ndarray
    A: sp.csc_matrix
    n_zero: int
    B: sp.csr_matrix
    param_slices: list
    var_offset: int
    var_size: int
    offset: float
    blocks: list = field(init=False, repr=False, compare=False)
    _select: tuple | None = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # when no row of B holds more than one parameter entry (CVXPY's keep-out rows hold
        # +-1 times one bound), b_i = B[i, -1] + B[i, j] p_j: the very sum B @ vec forms
        # (its other terms are absent), without building vec or a sparse product; on CVXPY's
        # blocks (contiguous rows, the parameter in order, all -1 or 1) c + p or c - p is
        # written in place, the same numbers as c + (+-1) p
        blocks = _param_blocks(self.B, self.param_slices)
        object.__setattr__(self, "blocks", blocks)
        select = None
        if not self.B[:, :-1].nnz or int(np.diff(sp.csr_matrix(self.B[:, :-1]).indptr).max()) <= 1:
            const = sp.csc_matrix(self.B[:, -1]).toarray().ravel()
            per = []
            for rows, cols, coef in blocks:
                op = None
                if isinstance(rows, slice) and isinstance(coef, float) and abs(coef) == 1.0:
                    op = np.add if coef > 0 else np.subtract
                per.append((rows, cols, coef, op, const[rows]))
            select = (const, per)
        object.__setattr__(self, "_select", select)

    def b(self, values: Sequence[np.ndarray], out: np.ndarray | None = None) -> np.ndarray:
        """The constraint vector for parameter values (same order as at extraction).

        ``out``, optional: an earlier answer of this method, overwritten with the new one
        (only the rows that hold parameters are written) and returned.
        """
        return self.b_writer(out)(values)

    def b_writer(self, out: np.ndarray | None = None) -> Callable[[Sequence[np.ndarray]], np.ndarray]:
        """:meth:`b` for repeated solves: a function of the parameter values that writes their
        constraint vector into one array (``out``, an earlier answer of :meth:`b`, else a new
        one) and returns it, with that array's views of each parameter's rows made once."""
        if self._select is None:
            B = self.B
            out = np.empty(B.shape[0]) if out is None else out

            def product(values: Sequence[np.ndarray]) -> np.ndarray:
                vec = np.empty(B.shape[1])
                for sl, v in zip(self.param_slices, values, strict=True):
                    vec[sl] = np.ravel(v, order="F")
                vec[-1] = 1.0
                out[:] = B @ vec
                return out

            return product
        const, per = self._select
        out = const.copy() if out is None else out
        # a view of out's rows where they are a slice (else out[rows] is a copy: assigned)
        parts = [(rows, cols, coef, op, const_p, out[rows] if isinstance(rows, slice) else None)
                 for rows, cols, coef, op, const_p in per]

        def write(values: Sequence[np.ndarray]) -> np.ndarray:
            for (rows, cols, coef, op, const_p, view), v in zip(parts, values, strict=True):
                p = np.ravel(v, order="F")
                if cols is not None:
                    p = p[cols]
                if op is not None:
                    op(const_p, p, out=view)
                elif view is not None:
                    view[...] = const_p + coef * p
                else:
                    out[rows] = const_p + coef * p
            return out

        return write


def _as_slice(index: np.ndarray) -> np.ndarray | slice:
    """``index`` as the equivalent slice when it is a contiguous increasing range."""
    if index.size and np.array_equal(index, np.arange(index[0], index[0] + index.size)):
        return slice(int(index[0]), int(index[0]) + index.size)
    return index


def _param_blocks(B: sp.spmatrix, slices: Sequence[slice]) -> list[tuple]:
    """Where each parameter enters the map ``B`` (its last column, the constant, left out).

    Per parameter (``slices``: its columns of ``B``), ``(rows, cols, coef)`` of its entries
    of ``B`` in row order (then column order): their rows, their places in the parameter's
    flattened value and their coefficients; ``rows`` and ``cols`` as slices where they are
    contiguous ranges, ``cols`` None when it is every entry once and in order, ``coef`` one
    float when all are equal (CVXPY's blocks: contiguous rows, the parameter in order, all -1
    or all 1). The one analysis of the map behind :meth:`CanonicalData.b` and the keep-out
    multipliers of :class:`FastQP`.
    """
    B = sp.csr_matrix(B[:, :-1])
    B.sort_indices()
    rows = np.repeat(np.arange(B.shape[0]), np.diff(B.indptr))
    out = []
    for sl in slices:
        inside = (B.indices >= sl.start) & (B.indices < sl.stop)
        coef = B.data[inside]
        coef = float(coef[0]) if coef.size and np.all(coef == coef[0]) else coef
        cols = _as_slice(B.indices[inside] - sl.start)
        if isinstance(cols, slice) and cols == slice(0, sl.stop - sl.start):
            cols = None
        out.append((_as_slice(rows[inside]), cols, coef))
    return out


def canonical_data(
    problem: cp.Problem, parameters: Sequence[cp.Parameter], variable: cp.Variable
) -> CanonicalData:
    """Extract the canonical cone program of a DPP QP once, with ``b`` affine in ``parameters``.

    Parameters
    ----------
    problem : cvxpy.Problem
        A DPP problem whose cones are zero and nonnegative only and whose parameters enter the
        constraint vector only (not ``P``, ``c`` or ``A``).
    parameters : sequence of cvxpy.Parameter
        Every parameter of the problem, each with a value.
    variable : cvxpy.Variable
        The problem's (single) variable.

    Raises
    ------
    ProblemError
        If the problem does not have that structure, or the extracted map does not reproduce
        CVXPY's own ``b``.
    """
    data, _, _ = problem.get_problem_data(cp.CLARABEL)
    pp = data[cp.settings.PARAM_PROB]
    dims = data["dims"]
    if dims.soc or dims.psd or dims.exp or dims.p3d:
        raise ProblemError("internal: fast path supports zero and nonnegative cones only")
    if {p.id for p in parameters} != {p.id for p in pp.parameters}:
        raise ProblemError("internal: fast path needs every parameter of the problem")
    A = sp.csc_matrix(data["A"])
    m, n = A.shape
    tensor = sp.csc_matrix(pp.A)
    n_par = pp.total_param_size
    # rows [0, m n) of the tensor hold A (column-major), rows [m n, m (n + 1)) hold b
    if tensor.shape[0] != m * (n + 1) or tensor[: m * n, :n_par].nnz:
        raise ProblemError("internal: fast path needs parameters in the constraint vector only")
    if pp.q is not None and sp.csc_matrix(pp.q)[:, :n_par].nnz:
        raise ProblemError("internal: fast path needs a parameter-free objective")
    B = sp.csr_matrix(tensor[m * n :])
    slices = [slice(pp.param_id_to_col[p.id], pp.param_id_to_col[p.id] + p.size) for p in parameters]
    P_triu = sp.csc_matrix(sp.triu(data["P"]))
    P_full = sp.csc_matrix(P_triu + sp.triu(P_triu, k=1).T)
    q_const = sp.csc_matrix(pp.q)[:, -1].toarray().ravel()
    out = CanonicalData(
        P=P_full,
        P_triu=P_triu,
        c=np.asarray(data["c"], dtype=float),
        A=A,
        n_zero=int(dims.zero),
        B=B,
        param_slices=slices,
        var_offset=int(pp.var_id_to_col[variable.id]),
        var_size=int(variable.size),
        offset=float(q_const[-1]) if q_const.size > n else 0.0,
    )
    if not np.allclose(out.b([p.value for p in parameters]), data["b"], rtol=0, atol=1e-12):
        raise ProblemError("internal: fast path's parameter map does not reproduce CVXPY's b")
    return out


# ---------------------------------------------------------------------------------- active set
@dataclass
class ActiveSetResult:
    """Outcome of :meth:`CondensedQP.solve`.

    Attributes
    ----------
    status : {"optimal", "infeasible", "max_iter", "not_certified"}
        ``optimal`` only if the KKT conditions of the cone program hold.
    x, nu, lam : ndarray or None
        Primal solution, equality multipliers (``P x + c + A_z' nu + A_n' lam = 0``) and
        inequality multipliers (``lam >= 0``) of the cone program.
    active : tuple of (ndarray, ndarray)
        Active distinct rows and their signs (+1 upper, -1 lower), for a warm start.
    iterations : int
        Constraint additions and deletions, including the warm start's deletions.
    residuals : dict
        ``eq``, ``primal`` (largest bound violation), ``dual`` (most negative multiplier),
        ``stationarity`` (relative), ``gap`` (duality gap relative to the objective).
    objective : float
        ``1/2 x' P x + c' x`` at ``x`` (NaN without a point).
    candidates : ndarray
        The distinct rows that were candidates of every round by the end of the solve (those
        it was given, its warm start's and those that entered the active set), for the
        ``candidates`` of a later solve.
    """

    status: str
    x: np.ndarray | None
    nu: np.ndarray | None
    lam: np.ndarray | None
    active: tuple[np.ndarray, np.ndarray]
    iterations: int
    residuals: dict = field(default_factory=dict)
    objective: float = float("nan")
    candidates: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))


def _distinct_rows(A: sp.csr_matrix) -> tuple[sp.csr_matrix, np.ndarray, np.ndarray]:
    """Rows of ``A`` up to sign: ``A[i] = sign[i] * G[index[i]]``."""
    A = sp.csr_matrix(A)
    A.sort_indices()
    keys: dict[bytes, int] = {}
    index = np.empty(A.shape[0], dtype=int)
    sign = np.empty(A.shape[0])
    keep = []
    for i in range(A.shape[0]):
        lo, hi = A.indptr[i], A.indptr[i + 1]
        cols, vals = A.indices[lo:hi], A.data[lo:hi]
        s = 1.0 if vals.size == 0 or vals[0] > 0 else -1.0
        key = cols.tobytes() + (s * vals).tobytes()
        j = keys.get(key)
        if j is None:
            j = keys[key] = len(keep)
            keep.append(i)
        index[i], sign[i] = j, s
    G = sp.diags(sign[keep]) @ A[keep]
    return sp.csr_matrix(G), index, sign


class ReducedInverse:
    """The sparse LU of the equality KKT matrix ``K = [[P, A_z'], [A_z, 0]]`` and the columns
    of the reduced inverse Hessian ``H`` (the top-left block of ``K^-1``) computed so far.

    One is shared by the :class:`CondensedQP` of every QP with the same ``P`` and ``A_z``
    (:class:`FastQP` keeps one per transcription): a planner's copy with more keep-out samples
    then needs no new factorization and back-substitutions only for the columns its new rows
    touch that no earlier row did. Thread-safe.

    Parameters
    ----------
    P, A_z : sparse
        Objective matrix (full, symmetric) and equality rows.

    Raises
    ------
    ProblemError
        If ``K`` is singular.
    """

    def __init__(self, P: sp.spmatrix, A_z: sp.spmatrix) -> None:
        self.P = sp.csr_matrix(P)
        self.A_z = sp.csr_matrix(A_z)
        self.n = n = self.P.shape[0]
        kkt = sp.bmat([[self.P, self.A_z.T], [self.A_z, None]], format="csc")
        try:
            self.lu = spla.splu(kkt)
        except RuntimeError as exc:
            raise ProblemError(f"internal: equality KKT matrix is singular ({exc})") from exc
        self._pos = np.full(n, -1, dtype=np.int64)  # column of H held in _H for each variable
        self._H = np.empty((n, 0))
        self._lock = threading.Lock()

    def matches(self, P: sp.spmatrix, A_z: sp.spmatrix) -> bool:
        """Whether ``P`` and ``A_z`` are exactly this inverse's matrices."""
        return all(a.shape == b.shape and not (a != b).nnz
                   for a, b in ((self.P, sp.csr_matrix(P)), (self.A_z, sp.csr_matrix(A_z))))

    def block(self, J: np.ndarray) -> np.ndarray:
        """``H[J][:, J]`` for the variable indices ``J``; missing columns are computed by
        back-substitution in blocks of ``_BLOCK`` (SuperLU is slow on very wide right-hand
        sides) and kept."""
        J = np.asarray(J, dtype=np.int64)
        with self._lock:
            missing = J[self._pos[J] < 0]
            if missing.size:
                new = np.empty((self.n, missing.size))
                rows = self.lu.shape[0]
                for j in range(0, missing.size, _BLOCK):
                    cols = np.arange(j, min(j + _BLOCK, missing.size))
                    rhs = np.zeros((rows, cols.size), order="F")
                    rhs[missing[cols], np.arange(cols.size)] = 1.0
                    new[:, cols] = self.lu.solve(rhs)[: self.n]
                self._pos[missing] = self._H.shape[1] + np.arange(missing.size)
                self._H = np.hstack([self._H, new])
            return self._H[np.ix_(J, self._pos[J])]


class CondensedQP:
    """Exact dual active-set (Goldfarb-Idnani) solver for a QP whose ``b_n`` changes.

    ``minimize 1/2 x' P x + c' x  s.t.  A_z x = b_z,  A_n x <= b_n``, with ``P`` positive
    definite on the null space of ``A_z`` (true for every transcription here: the states follow
    from the inputs, which all carry a cost).

    Parameters
    ----------
    P : sparse (n, n)
        Full symmetric objective matrix.
    c : ndarray (n,)
    A_z : sparse (m_z, n)
    b_z : ndarray (m_z,)
    A_n : sparse (m_n, n)
        Inequality rows; rows equal up to sign (the two sides of a two-sided bound) are merged
        into one row with a lower and an upper bound.
    free : float
        Bounds at least this large in magnitude are treated as absent by the warm start.
    compiled : bool
        Run the iterations compiled with Numba when it is installed (else in NumPy; the two
        give the same iterates up to round-off).

    Notes
    -----
    The build factorizes the KKT matrix ``[[P, A_z'], [A_z, 0]]`` once (sparse LU) and forms
    ``S = G H G'`` for the distinct rows ``G`` (``H`` the reduced inverse Hessian), so it
    costs one LU and one back-substitution per column that ``G`` touches, and keeps a dense
    ``len(G)``-square matrix. A solve is then dense arithmetic on vectors of length ``len(G)``
    and an ``|active|``-sized inverse, updated in O(|active|^2) per step; the answer's point
    comes from the sparse LU and its KKT conditions are checked on the sparse data.
    """

    def __init__(
        self,
        P: sp.spmatrix,
        c: np.ndarray,
        A_z: sp.spmatrix,
        b_z: np.ndarray,
        A_n: sp.spmatrix,
        free: float = np.inf,
        compiled: bool = True,
        inverse: ReducedInverse | None = None,
    ) -> None:
        t0 = time.perf_counter()
        self.compiled = compiled
        self._work = None
        self.P = sp.csr_matrix(P)
        self.c = np.asarray(c, dtype=float)
        self.A_z = sp.csr_matrix(A_z)
        self.b_z = np.asarray(b_z, dtype=float)
        self.A_n = sp.csr_matrix(A_n)
        self.free = float(free)
        n = self.P.shape[0]
        self.n = n
        G, self.row_index, self.row_sign = _distinct_rows(self.A_n)
        self.G = G
        self._GT = sp.csr_matrix(G.T)
        self._AzT = sp.csr_matrix(self.A_z.T)
        self.m = G.shape[0]
        self._upper_rows = np.flatnonzero(self.row_sign > 0)
        self._lower_rows = np.flatnonzero(self.row_sign < 0)
        self._dup = (
            len(np.unique(self.row_index[self._upper_rows])) < len(self._upper_rows)
            or len(np.unique(self.row_index[self._lower_rows])) < len(self._lower_rows)
        )
        self._orig_up = np.full(self.m, -1, dtype=np.int64)
        self._orig_dn = np.full(self.m, -1, dtype=np.int64)
        self._orig_up[self.row_index[self._upper_rows]] = self._upper_rows
        self._orig_dn[self.row_index[self._lower_rows]] = self._lower_rows
        self._rows_of: dict = {}
        if self._dup:
            for i, (j, sg) in enumerate(zip(self.row_index.tolist(), self.row_sign.tolist(), strict=True)):
                self._rows_of.setdefault((j, sg), []).append(i)
            self._rows_of = {key: np.asarray(v) for key, v in self._rows_of.items()}
        if inverse is None or not inverse.matches(self.P, self.A_z):
            inverse = ReducedInverse(self.P, self.A_z)
        self.inverse = inverse
        self._lu = lu = inverse.lu
        x0 = lu.solve(np.concatenate([-self.c, self.b_z]))[:n]  # the optimum without bounds
        # S = G H G' = G_J H_JJ G_J' on the columns J that G touches (the inputs and the
        # deviation states: about a third of the rows of G on the default mesh)
        J = np.unique(G.indices)
        G_J = sp.csr_matrix(G[:, J])
        self.S = np.ascontiguousarray((G_J @ (G_J @ inverse.block(J)).T).T)
        self.S += self.S.T
        self.S *= 0.5
        self.diag = np.diag(self.S).copy()
        self.g0 = G @ x0
        self.build_time = time.perf_counter() - t0

    # ------------------------------------------------------------------ bounds
    def row_bounds(self, b_n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds on the distinct rows ``G x`` for the inequality vector."""
        lo = np.full(self.m, -np.inf)
        hi = np.full(self.m, np.inf)
        up, dn = self._upper_rows, self._lower_rows
        if self._dup:
            np.minimum.at(hi, self.row_index[up], b_n[up])
            np.maximum.at(lo, self.row_index[dn], -b_n[dn])
        else:
            hi[self.row_index[up]] = b_n[up]
            lo[self.row_index[dn]] = -b_n[dn]
        return lo, hi

    # ------------------------------------------------------------------ solve
    def solve(
        self,
        b_n: np.ndarray,
        warm: tuple[np.ndarray, np.ndarray] | None = None,
        max_iter: int | None = None,
        feas_tol: float = FEAS_TOL,
        candidates: np.ndarray | None = None,
    ) -> ActiveSetResult:
        """Solve for the inequality vector ``b_n``, optionally from a previous active set.

        Parameters
        ----------
        b_n : ndarray (m_n,)
        warm : (rows, signs), optional
            Active distinct rows and signs of a previous solve (:attr:`ActiveSetResult.active`).
        max_iter : int, optional
            Limit on constraint additions and deletions (default ``4 * len(G) + 50``).
        feas_tol : float
            Primal feasibility tolerance on every row.
        candidates : ndarray of int, optional
            Distinct rows that are candidates of every round (e.g. the
            :attr:`ActiveSetResult.candidates` of the solve ``warm`` comes from).

        The answer and the iteration count depend on the arguments only, never on earlier
        solves of this QP (the work arrays it reuses are overwritten).

        Notes
        -----
        The iterations run in rounds on *candidate* rows only: those violated or tight at the
        round's start, those of ``warm`` and ``candidates``, and those that entered the active
        set in this solve (the keep-out rows near the window and the Bernstein rows of
        saturated segments: about 80 of 1390 rows on Simulation I), which is where an
        iteration's work goes (each updates the values of the rows it scans). A round ends
        when no candidate is violated; then
        every row's value is recomputed (``g = g0 - lam' SA``) and any violated row starts a
        new round. Any violated row may enter in Goldfarb-Idnani, so this is the same method
        (only the order of the entering rows changes), and the answer is the same certified
        optimum. Rows left out can only cost rounds, never correctness.

        A warm start (:func:`_restart_loops`) factorizes the previous active set afresh,
        leaving out rows that are dependent on the others or now unbounded and then the rows
        with negative multipliers, which makes it a valid Goldfarb-Idnani start; the rows left
        out enter again like any other row. When the iterations stop with no violated row, the
        point is certified (:meth:`_finish`). If the certificate fails (round-off of the updates on nearly
        dependent rows, e.g. the Bernstein rows of a saturated segment), the same restart
        factorizes the active set afresh and the iterations continue from there, at most
        ``MAX_RESTARTS`` times; then the answer is ``not_certified``.
        """
        b_n = np.asarray(b_n, dtype=float)
        lo, hi = self.row_bounds(b_n)
        if np.any(lo > hi + feas_tol):
            return ActiveSetResult(INFEASIBLE, None, None, None, _EMPTY, 0)
        max_iter = 4 * self.m + 50 if max_iter is None else max_iter
        kernels = _kernels() if self.compiled else None
        gi, restart = kernels if kernels is not None else (_gi_numpy, _restart_numpy)
        SA, Minv, lam, act, sgn, g, SC, seen = self._work_arrays()
        work = (SA, Minv, lam, act, sgn, g)
        fresh = (self.S, self.diag, lo, hi, self.g0)
        k = iters = 0
        g[:] = self.g0
        seen[:] = False  # this solve's own candidates (the kernels mark the rows that enter)
        if candidates is not None:
            seen[candidates] = True
        if warm is not None and len(warm[0]):
            rows = np.asarray(warm[0], dtype=np.int64)
            seen[rows] = True
            k, _ = restart(*fresh, rows, np.asarray(warm[1], dtype=float),
                           *work, DEPENDENT_RTOL, self.free, DUAL_RTOL)
        restarted = False
        for _ in range(MAX_RESTARTS + 1):
            before = iters
            while True:  # rounds on the candidate rows, until no row at all is violated
                cand = np.flatnonzero(seen | (np.maximum(g - hi, lo - g) > -feas_tol))
                code, k, iters = gi(self.S, self.diag, lo, hi, g, SA, Minv, lam, act, sgn, k, iters,
                                    max_iter, feas_tol, DEPENDENT_RTOL, cand, seen, SC)
                if code or len(cand) == self.m:
                    break
                g[:] = self.g0 - lam[:k] @ SA[:k] if k else self.g0  # every row, afresh
                if not np.any(np.maximum(g - hi, lo - g) > feas_tol):
                    break
            if code:
                status = INFEASIBLE if code == 1 else "max_iter"
                return ActiveSetResult(status, None, None, None, _EMPTY, iters)
            res = self._finish(act[:k].copy(), sgn[:k].copy(), lam[:k].copy(), b_n, iters, feas_tol)
            if res.status == OPTIMAL or (restarted and iters == before):
                break  # certified, or a fresh factorization of the same set failed too
            k, _ = restart(*fresh, act[:k].copy(), sgn[:k].copy(), *work, DEPENDENT_RTOL, self.free,
                           DUAL_RTOL)
            restarted = True
        res.candidates = np.flatnonzero(seen)
        return res

    def _work_arrays(self):
        """The work arrays of the iterations (allocated on the first solve, then reused).

        ``SA[:k]`` holds the signed rows ``s_i S[a_i]`` of the active set, ``Minv[:k, :k]`` the
        inverse of ``M = diag(s) S_AA diag(s)``, ``lam[:k]`` the multipliers (all >= 0), ``g``
        the row values ``G x`` at the current point, ``SC`` the compiled kernel's copy of
        ``SA`` on a round's candidate columns, ``seen`` the solve's candidate rows besides
        those violated or tight (the warm start's, those given and those that entered).
        """
        if self._work is None:
            cap = min(self.m, self.n, MAX_ACTIVE) + 1
            self._work = (np.empty((cap, self.m)), np.empty((cap, cap)), np.empty(cap),
                          np.empty(cap, dtype=np.int64), np.empty(cap), np.empty(self.m),
                          np.empty((cap, self.m)), np.zeros(self.m, dtype=np.bool_))
        return self._work

    def _finish(self, act, sgn, lam_a, b_n, iters, feas_tol) -> ActiveSetResult:
        """The primal and dual point of the active set, and its KKT certificate.

        The multipliers ``lam`` of the original rows come from the active ones; ``x`` and
        ``nu`` from the sparse LU of the equality KKT matrix for them. The conditions are then
        measured on the sparse data of the cone program, independently of the active-set
        bookkeeping: equalities, primal feasibility of every row, dual sign, stationarity and
        the duality gap ``lam' (b_n - A_n x)``. ``A_n x`` and ``A_n' lam`` are taken through
        the distinct rows (``A_n[i] = row_sign[i] * G[row_index[i]]`` holds exactly, entry by
        entry, by construction), which gives the same numbers at half the sparse work.
        """
        ia = np.asarray(act, dtype=int)
        sa = np.asarray(sgn, dtype=float)
        # multipliers of the original rows: the tightest row of each (distinct row, sign) pair
        lam = np.zeros(self.A_n.shape[0])
        if ia.size:
            if self._dup:
                orig = [self._rows_of[(j, s)] for j, s in zip(ia.tolist(), sa.tolist(), strict=True)]
                orig = np.array([o[np.argmin(b_n[o])] for o in orig])
            else:
                orig = np.where(sa > 0, self._orig_up[ia], self._orig_dn[ia])
            lam[orig] = lam_a
        # A_n' lam = G' mu with mu the signed sum of the original rows' multipliers per distinct row
        ineq = self._GT @ np.bincount(self.row_index, weights=self.row_sign * lam, minlength=self.m)
        sol = self._lu.solve(np.concatenate([-self.c - ineq, self.b_z]))
        x, nu = sol[: self.n], sol[self.n :]
        slack = b_n - self.row_sign * (self.G @ x)[self.row_index]
        grad = self.P @ x + self.c
        stat = grad + self._AzT @ nu + ineq
        scale = max(1.0, float(np.abs(grad).max(initial=0.0)), float(np.abs(ineq).max(initial=0.0)))
        objective = 0.5 * float(x @ (grad + self.c))
        res = {
            "eq": float(np.abs(self.A_z @ x - self.b_z).max(initial=0.0)),
            "primal": float(-slack.min(initial=np.inf)),
            "dual": float(lam.min(initial=0.0)),
            "stationarity": float(np.abs(stat).max(initial=0.0)) / scale,
            "gap": abs(float(lam @ slack)) / max(1.0, abs(objective)),
        }
        lam_scale = max(1.0, float(lam.max(initial=0.0)))
        ok = (
            res["eq"] <= EQ_TOL
            and res["primal"] <= PRIMAL_FACTOR * feas_tol
            and res["dual"] >= -DUAL_RTOL * lam_scale
            and res["stationarity"] <= STAT_TOL
            and res["gap"] <= GAP_RTOL
        )
        status = OPTIMAL if ok else "not_certified"
        return ActiveSetResult(status, x, nu, lam, (ia, sa), iters, res, objective)


def _drop_numpy(SA, Minv, val, act, sgn, j, k):
    """:func:`_drop_row` in NumPy (the twins' step): drop active row ``j`` of ``k``, moving the
    last one into its place, and downdate ``Minv``. Returns ``k - 1``."""
    last = k - 1
    if j != last:
        SA[j] = SA[last]
        val[j], act[j], sgn[j] = val[last], act[last], sgn[last]
        Minv[[j, last], :k] = Minv[[last, j], :k]
        Minv[:k, [j, last]] = Minv[:k, [last, j]]
    b = Minv[:last, last].copy()
    Minv[:last, :last] -= np.outer(b, b) / Minv[last, last]
    return last


def _restart_numpy(S, diag, lo, hi, g0, rows, signs, SA, Minv, lam, act, sgn, g, dep_rtol, free, neg_rtol):
    """Factorize the active set ``rows`` (signs ``signs``) afresh, in NumPy (see
    :func:`_restart_loops` for the compiled twin, the same steps up to round-off).

    Rows whose bound is unbounded (``|bound| >= free``) or whose Schur complement on the rows
    before them is below ``dep_rtol`` of its diagonal (dependent) are left out; then the rows
    with multipliers below ``-neg_rtol`` (relative to the largest, at least 1), the most negative
    first, one at a time. Fills the work arrays (``Minv`` by bordering, the multipliers with one
    step of iterative refinement, ``g = G x`` from ``g0``) and returns ``(k, dropped)``, the
    number of rows left out for their multiplier (a dependent row left out is not an error: the
    caller checks every row's feasibility at the new point).
    """
    cap = SA.shape[0]
    k = 0
    left = 0
    bnd = np.empty(cap)
    for p, s in zip(rows.tolist(), signs.tolist(), strict=True):
        b = hi[p] if s > 0 else lo[p]
        if not abs(b) < free or k == cap - 1:
            continue
        r = SA[:k, p] * s
        h = Minv[:k, :k] @ r
        schur = diag[p] - r @ h
        if not schur > dep_rtol * diag[p]:
            continue
        Minv[:k, :k] += np.outer(h, h) / schur
        Minv[:k, k] = Minv[k, :k] = -h / schur
        Minv[k, k] = 1.0 / schur
        SA[k] = s * S[p]
        act[k], sgn[k], bnd[k] = p, s, b
        k += 1
    while k:
        rhs = sgn[:k] * (g0[act[:k]] - bnd[:k])
        mult = Minv[:k, :k] @ rhs
        mult += Minv[:k, :k] @ (rhs - (SA[:k, act[:k]] * sgn[:k]) @ mult)
        lam[:k] = mult
        j = int(mult.argmin())
        if mult[j] >= -neg_rtol * max(1.0, float(mult.max())):
            break
        left += 1
        k = _drop_numpy(SA, Minv, bnd, act, sgn, j, k)
    g[:] = g0 - lam[:k] @ SA[:k] if k else g0
    return k, left


def _schur_step(SA, Minv, diag, p, s, k, r, h):
    """For row ``p`` with sign ``s`` against the ``k`` active rows (loops, for Numba): its
    coupling ``r = s SA[:k, p]``, ``h = Minv r`` (the direction of the active multipliers) and
    its Schur complement ``S_pp - r' h``, returned."""
    for i in range(k):
        r[i] = SA[i, p] * s
    schur = diag[p]
    for i in range(k):
        acc = 0.0
        for j in range(k):
            acc += Minv[i, j] * r[j]
        h[i] = acc
        schur -= r[i] * acc
    return schur


def _add_row(S, SA, Minv, act, sgn, h, schur, p, s, k):
    """Add row ``p`` (sign ``s``) as active row ``k`` (loops, for Numba): the bordered inverse
    from ``h`` and the Schur complement of :func:`_schur_step`, its signed row of ``S``.
    Returns ``k + 1`` (the caller sets the row's multiplier or bound)."""
    inv_s = 1.0 / schur
    for i in range(k):
        for j in range(k):
            Minv[i, j] += h[i] * h[j] * inv_s
        Minv[i, k] = -h[i] * inv_s
        Minv[k, i] = -h[i] * inv_s
    Minv[k, k] = inv_s
    for c in range(S.shape[1]):
        SA[k, c] = s * S[p, c]
    act[k] = p
    sgn[k] = s
    return k + 1


def _drop_row(SA, Minv, val, act, sgn, j, k):
    """Drop active row ``j`` of ``k`` (the step both compiled kernels take, as loops for
    Numba): move the last row into its place in ``SA``, ``val`` (the per-row values the caller
    keeps: multipliers or bounds), ``act``, ``sgn`` and ``Minv``, then downdate ``Minv`` to
    the inverse of the remaining ``k - 1`` rows. Returns ``k - 1``."""
    m = SA.shape[1]
    last = k - 1
    if j != last:
        for c in range(m):
            SA[j, c] = SA[last, c]
        val[j] = val[last]
        act[j] = act[last]
        sgn[j] = sgn[last]
        for c in range(k):
            tmp = Minv[j, c]
            Minv[j, c] = Minv[last, c]
            Minv[last, c] = tmp
        for c in range(k):
            tmp = Minv[c, j]
            Minv[c, j] = Minv[c, last]
            Minv[c, last] = tmp
    piv = Minv[last, last]
    for i in range(last):
        bi = Minv[i, last] / piv
        for c in range(last):
            Minv[i, c] -= bi * Minv[c, last]
    return last


def _restart_loops(S, diag, lo, hi, g0, rows, signs, SA, Minv, lam, act, sgn, g, dep_rtol, free, neg_rtol):
    """The same steps as :func:`_restart_numpy` written as loops, for Numba."""
    m = S.shape[0]
    cap = SA.shape[0]
    h = np.empty(cap)
    r = np.empty(cap)
    rhs = np.empty(cap)
    res = np.empty(cap)
    bnd = np.empty(cap)
    k = 0
    left = 0
    for q in range(rows.shape[0]):
        p = rows[q]
        s = signs[q]
        b = hi[p] if s > 0 else lo[p]
        if not abs(b) < free or k == cap - 1:
            continue
        schur = _schur_step(SA, Minv, diag, p, s, k, r, h)
        if not schur > dep_rtol * diag[p]:
            continue
        bnd[k] = b
        k = _add_row(S, SA, Minv, act, sgn, h, schur, p, s, k)
    while k:
        for i in range(k):
            rhs[i] = sgn[i] * (g0[act[i]] - bnd[i])
        for i in range(k):
            acc = 0.0
            for j in range(k):
                acc += Minv[i, j] * rhs[j]
            lam[i] = acc
        for i in range(k):  # residual of M lam = rhs, M[i, j] = SA[i, act[j]] sgn[j]
            acc = rhs[i]
            for j in range(k):
                acc -= SA[i, act[j]] * sgn[j] * lam[j]
            res[i] = acc
        jmin = 0
        for i in range(k):
            acc = 0.0
            for j in range(k):
                acc += Minv[i, j] * res[j]
            lam[i] += acc
        for i in range(k):
            if lam[i] < lam[jmin]:
                jmin = i
        top = 1.0
        for i in range(k):
            top = max(top, lam[i])
        if lam[jmin] >= -neg_rtol * top:
            break
        left += 1
        k = _drop_row(SA, Minv, bnd, act, sgn, jmin, k)
    for c in range(m):
        g[c] = g0[c]
    for i in range(k):  # row by row: contiguous in SA
        li = lam[i]
        for c in range(m):
            g[c] -= li * SA[i, c]
    return k, left


def _gi_numpy(S, diag, lo, hi, g, SA, Minv, lam, act, sgn, k, iters, max_iter, feas_tol, dep_rtol, cand,
              seen, SC):
    """Goldfarb-Idnani iterations on the candidate rows ``cand``, in NumPy (see
    :func:`_gi_loops` for the compiled twin).

    Any violated row may enter in Goldfarb-Idnani; the most violated candidate in the metric
    of the inverse Hessian enters (violation / sqrt(S_pp): the primal step it needs), which
    treats the Bernstein and the keep-out rows alike. Only the candidates' values ``g[cand]``
    are updated (the caller recomputes the others); every row that enters is marked in
    ``seen``. (Giving the rows of the warm start that its restart left out priority to enter
    took 7-9 % more iterations on the perturbed re-solves, measured when it was removed.)
    ``SC`` is unused (the compiled twin's work array). Returns ``(code, k, iterations)``: code
    0 no candidate violated, 1 infeasible, 2 iteration limit; the work arrays hold the active
    set ``act[:k]``, ``sgn[:k]`` on return.
    """
    cap = SA.shape[0]
    C = cand
    w = 1.0 / np.sqrt(np.maximum(diag[C], 1e-300))  # a row that cannot move comes first
    gc, loc, hic = g[C], lo[C], hi[C]
    code = 0
    while code == 0:
        vu = gc - hic
        vl = loc - gc
        v = np.maximum(vu, vl)
        v = np.where(v > feas_tol, v * w, -np.inf)  # violations in the H metric (step lengths)
        q = int(v.argmax())
        if v[q] == -np.inf:
            break
        if iters >= max_iter:
            code = 2
            break
        p = int(C[q])
        sign_p = 1.0 if vu[q] >= vl[q] else -1.0
        bound_p = hi[p] if sign_p > 0 else lo[p]
        row_p = sign_p * S[p]
        lam_p = 0.0
        while True:
            iters += 1
            if k == cap:
                code = 2
                break
            if k:
                r = SA[:k, p] * sign_p
                h = Minv[:k, :k] @ r  # the active multipliers change by -t h
                schur = diag[p] - r @ h
                dg = h @ SA[:k, C] - row_p[C]
            else:
                h = np.zeros(0)
                schur = diag[p]
                dg = -row_p[C]
            vp = sign_p * (gc[q] - bound_p)
            t_full = vp / schur if schur > dep_rtol * diag[p] else np.inf
            t_part, j = np.inf, -1
            if k:
                pos = h > 0
                if pos.any():
                    ratios = np.where(pos, np.maximum(lam[:k], 0.0) / np.where(pos, h, 1.0), np.inf)
                    j = int(ratios.argmin())
                    t_part = float(ratios[j])
            if t_full == np.inf and t_part == np.inf:
                # the violated row is a combination of active rows that cannot move
                code = 1
                break
            t = min(t_full, t_part)
            gc += t * dg
            if k:
                lam[:k] -= t * h
            lam_p += t
            if t_full <= t_part:
                # bordered inverse with the new row
                if k:
                    Minv[:k, :k] += np.outer(h, h) / schur
                    Minv[:k, k] = Minv[k, :k] = -h / schur
                Minv[k, k] = 1.0 / schur
                SA[k] = row_p
                lam[k], act[k], sgn[k] = lam_p, p, sign_p
                seen[p] = True
                k += 1
                break
            k = _drop_numpy(SA, Minv, lam, act, sgn, j, k)
            if iters >= max_iter:
                code = 2
                break
    g[C] = gc
    return code, k, iters


def _gi_loops(S, diag, lo, hi, g, SA, Minv, lam, act, sgn, k, iters, max_iter, feas_tol, dep_rtol, cand,
              seen, SC):
    """The same iterations as :func:`_gi_numpy` written as loops, for Numba: the candidates'
    values, bounds and columns of ``SA`` are copied into compact arrays (``SC[:k, :len(cand)]``
    for ``SA``), so that an iteration streams through contiguous memory."""
    cap = SA.shape[0]
    nc = cand.shape[0]
    h = np.empty(cap)
    r = np.empty(cap)
    dg = np.empty(nc)
    w = np.empty(nc)
    gc = np.empty(nc)
    loc = np.empty(nc)
    hic = np.empty(nc)
    inf = np.inf
    for q in range(nc):
        c = cand[q]
        w[q] = 1.0 / np.sqrt(max(diag[c], 1e-300))  # a row that cannot move comes first
        gc[q], loc[q], hic[q] = g[c], lo[c], hi[c]
    for i in range(k):
        for q in range(nc):
            SC[i, q] = SA[i, cand[q]]
    code = 0
    while code == 0:
        qp = -1
        vmax = 0.0
        sign_p = 0.0
        for q in range(nc):  # the most violated candidate in the H metric
            a = gc[q] - hic[q]
            b = loc[q] - gc[q]
            if a > feas_tol and a * w[q] > vmax:
                vmax, qp, sign_p = a * w[q], q, 1.0
            if b > feas_tol and b * w[q] > vmax:
                vmax, qp, sign_p = b * w[q], q, -1.0
        if qp < 0:
            break
        if iters >= max_iter:
            code = 2
            break
        p = cand[qp]
        bound_p = hi[p] if sign_p > 0 else lo[p]
        lam_p = 0.0
        while True:
            iters += 1
            if k == cap:
                code = 2
                break
            schur = _schur_step(SA, Minv, diag, p, sign_p, k, r, h)
            vp = sign_p * (gc[qp] - bound_p)
            t_full = vp / schur if schur > dep_rtol * diag[p] else inf
            t_part = inf
            jb = -1
            for i in range(k):
                if h[i] > 0.0:
                    ratio = max(lam[i], 0.0) / h[i]
                    if ratio < t_part:
                        t_part, jb = ratio, i
            if t_full == inf and t_part == inf:
                code = 1
                break
            t = min(t_full, t_part)
            for q in range(nc):
                dg[q] = -sign_p * S[p, cand[q]]
            for i in range(k):
                hv = h[i]
                for q in range(nc):
                    dg[q] += hv * SC[i, q]
            for q in range(nc):
                gc[q] += t * dg[q]
            for i in range(k):
                lam[i] -= t * h[i]
            lam_p += t
            if t_full <= t_part:
                lam[k] = lam_p
                for q in range(nc):
                    SC[k, q] = sign_p * S[p, cand[q]]
                k = _add_row(S, SA, Minv, act, sgn, h, schur, p, sign_p, k)
                seen[p] = True
                break
            if jb != k - 1:
                for q in range(nc):
                    SC[jb, q] = SC[k - 1, q]
            k = _drop_row(SA, Minv, lam, act, sgn, jb, k)
            if iters >= max_iter:
                code = 2
                break
    for q in range(nc):
        g[cand[q]] = gc[q]
    return code, k, iters


_KERNELS: list = []


def _kernels():
    """The Numba-compiled ``(_gi_loops, _restart_loops)`` (compiled on first use, cached on
    disk), or None when Numba is not installed."""
    if not _KERNELS:
        if compiled(_gi_loops) is None:  # cvxavoid._numba: None without Numba
            _KERNELS.append(None)
            warnings.warn(
                "numba is not installed: the fast path runs its active-set loop in plain Python, "
                "up to about 2.5x slower per re-solve (pip install numba)", FallbackWarning, stacklevel=3)
        else:
            import numba.extending

            # the steps both kernels share, typed and compiled wherever a kernel calls them
            for step in (_schur_step, _add_row, _drop_row):
                numba.extending.register_jitable(inline="always")(step)
            _KERNELS.append((compiled(_gi_loops), compiled(_restart_loops)))
    return _KERNELS[0]


def numba_available() -> bool:
    """Whether the active-set iterations run compiled (Numba installed)."""
    return _kernels() is not None


def warm_up() -> bool:
    """Compile (or load from Numba's cache) the active-set kernels on a tiny problem, so that
    the first real solve is not charged for it. Returns whether the kernels are compiled."""
    kernels = _kernels()
    if kernels is None:
        return False
    qp = CondensedQP(sp.eye(2, format="csr"), np.zeros(2), sp.csr_matrix((0, 2)), np.zeros(0),
                     sp.csr_matrix(np.array([[-1.0, 0.0], [0.0, 1.0]])))
    first = qp.solve(np.array([-1.0, 1.0]))
    qp.solve(np.array([-1.0, 1.0]), warm=first.active)
    return True


_EMPTY = (np.zeros(0, dtype=int), np.zeros(0))
#: The :class:`ReducedInverse` of each transcription (held while the transcription lives).
_INVERSES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


# ---------------------------------------------------------------------------------- FastQP
def _within_reach(rows: np.ndarray, m: int, reach: int = CANDIDATE_REACH) -> np.ndarray:
    """The rows of ``range(m)`` at most ``reach`` places from one of ``rows``, in order."""
    near = np.zeros(m + 2 * reach, dtype=np.bool_)
    for shift in range(2 * reach + 1):
        near[rows + shift] = True
    return np.flatnonzero(near[reach : m + reach])


@dataclass
class FastStats:
    """Counters of a :class:`FastQP` (for benchmarks and tests)."""

    solves: int = 0
    fallbacks: int = 0
    iterations: int = 0
    warm_starts: int = 0
    last_iterations: int = 0
    last_method: str = ""
    fallback_reasons: list = field(default_factory=list)


class FastQP:
    """Drop-in replacement for :class:`~cvxavoid.convex.problem.ChannelQP` for repeated solves.

    Parameters
    ----------
    qp : ChannelQP
        The plain parametric problem; it stays the modeling layer (its canonical form is
        extracted once) and the fallback.
    method : {"active_set", "clarabel", "osqp"}
        ``active_set``: the exact warm-started dual active-set solver (:class:`CondensedQP`);
        ``clarabel`` / ``osqp``: the solver's own API on the extracted matrices, with the
        vectors updated in place (OSQP also warm-started).
    fallback : bool
        ``active_set`` only: when the answer cannot be certified (infeasible side, iteration
        limit, KKT check failed), return the plain ``qp.solve`` instead (counted in
        :attr:`stats`). Without it such solves are returned as ``solver_error``.

    Notes
    -----
    Warm starts are kept per *side pattern* (whether any keep-out row has a lower, and whether
    any has an upper bound), so that the two sides of an intruder do not spoil each other's
    start. The warm start of a pattern is its *first* solved QP (on a planner, usually its own
    encounter), kept for every later solve of that pattern, with (``active_set``) the rows that
    solve's rounds scanned and their neighbours (:data:`CANDIDATE_REACH`) as candidates: a
    solve's answer and iteration count depend on its bounds and that first solve only, not on
    the encounters solved in between. Results are those of the plain path: same status,
    objective ``1/2 z' P z`` and ``z``; ``eq_duals`` in CVXPY's sign convention (with nearly
    dependent active rows the multipliers are not unique and can differ from Clarabel's by a few per cent);
    ``bound_duals``, the multipliers of ``lo <= E z`` and ``E z <= hi`` (>= 0), mapped from the
    cone program's inequality multipliers through the parameter map ``B`` (every backend; the
    active set's only from a certified answer). Where many nearly dependent sample rows are
    active, the active set's are a vertex of the multiplier set (nonzero on fewer rows than
    Clarabel's interior-point ones) with the same sum; any of them gives the weak-duality
    bound of :meth:`~cvxavoid.convex.planner.Planner._too_coarse`.

    Costs: the build extracts the canonical data (about CVXPY's compile time) and forms the
    dense Schur complement of all distinct inequality rows (``m`` rows: ``8 m^2`` bytes, 15 MB
    on Simulation I's default mesh with ``m = 1390``). The factorization and the columns of the
    reduced inverse Hessian (:class:`ReducedInverse`) are shared by every ``FastQP`` on the same
    transcription, e.g. a planner's copy with more keep-out samples. Not thread-safe (work
    arrays are reused between solves).
    """

    def __init__(self, qp: ChannelQP, method: str = "active_set", *, fallback: bool = True) -> None:
        if method not in METHODS:
            raise ProblemError(f"method: {method!r} is not one of {METHODS}")
        t0 = time.perf_counter()
        self.plain = qp
        self.method = method
        self.fallback = fallback
        self.transcription = qp.transcription
        self.solver = qp.solver
        self.P = qp.P
        self.lo, self.hi = qp.lo, qp.hi
        self.build_time = qp.build_time
        self.stats = FastStats()
        # a mesh without keep-out samples has empty bounds, which CVXPY leaves out of the problem
        self._params = (qp.lo, qp.hi) if qp.lo.size else ()
        self.data = data = canonical_data(qp.problem, self._params, qp.z)
        nz = data.n_zero
        if data.B[:nz, :-1].nnz:
            raise ProblemError("internal: fast path needs parameter-free equality constraints")
        self._A_z = data.A[:nz]
        self._A_n = data.A[nz:]
        # b of every solve, written in place (only the parameters' rows change), and its rows
        # of A_n (a view)
        b = self._b = data.b(self._values(qp.lo.value, qp.hi.value))
        self._write_b = data.b_writer(b)
        self._b_z, self._b_n = b[:nz].copy(), b[nz:]
        # on CVXPY's blocks (``-E z <= -lo`` and ``E z <= hi``, each on a run of rows, in
        # order), b's update and the side pattern in one compiled pass (loaded now, not in a solve)
        self._keepout = None
        blocks = [] if data._select is None else data._select[1]
        if [(cols, coef) for _, cols, coef, *_ in blocks] == [(None, -1.0), (None, 1.0)]:
            (r_lo, *_), (r_hi, *_) = blocks
            kernel = compiled(_keepout_b)
            if kernel is not None and isinstance(r_lo, slice) and isinstance(r_hi, slice):
                self._keepout = (kernel, data._select[0], r_lo.start, r_hi.start, (r_lo.stop - r_lo.start,))
                kernel(b, data._select[0], r_lo.start, qp.lo.value, r_hi.start, qp.hi.value)
        # keep-out multipliers from those of the cone program's inequality rows: a row whose
        # b is -lo_i (CVXPY's ``lo <= E z`` as ``-E z <= -lo``) carries mu_lo_i, a row whose b
        # is hi_i carries mu_hi_i: mu_j = sum over the entries (i, j) of B_n of sign B_ij lam_i
        # (the transposed parameter map), summed per j in row order; per parameter its rows of
        # A_n, entries and coefficients (CanonicalData.blocks)
        self._dual_parts = []  # none without keep-out rows (no multipliers to give)
        blocks = data.blocks  # [] without keep-out rows
        for sg, (rows, cols, coef), sl in zip((-1.0, 1.0), blocks, data.param_slices, strict=False):
            rows = slice(rows.start - nz, rows.stop - nz) if isinstance(rows, slice) else rows - nz
            coef = sg * coef
            coef = None if np.array_equal(coef, 1.0) else coef  # 1 x is x: no product
            size = sl.stop - sl.start
            # each entry once, in order (cols None): the per-entry sums are the single terms
            if cols is not None:
                cols = np.arange(size)[cols].astype(np.int64)
            self._dual_parts.append((rows, cols, coef, size))
        # CVXPY's blocks: both parameters' rows one after the other, coefficient 1 after the
        # sign: mu is max(lam, 0) on their rows, cut in two (one product instead of two)
        parts = self._dual_parts
        self._dual_span = None
        if (parts and all(isinstance(r, slice) and c is None and k is None for r, c, k, _ in parts)
                and all(a[0].stop == b_[0].start for a, b_ in pairwise(parts))):
            span = slice(parts[0][0].start, parts[-1][0].stop)
            cuts = np.cumsum([0] + [r.stop - r.start for r, *_ in parts])
            self._dual_span = (span, np.zeros(span.stop - span.start),
                               [slice(int(a), int(b_)) for a, b_ in pairwise(cuts)])
        self._zsl = slice(data.var_offset, data.var_offset + data.var_size)
        self._z_is_x = self._zsl == slice(0, data.P.shape[0])
        #: Per side pattern: the warm start (its first solve's active set, or OSQP's x and y)
        #: and, for the active set, that solve's candidate rows.
        self._warm: dict = {}
        self._candidates: dict = {}
        self._n_eq = qp.transcription.A_eq.shape[0]
        if method == "active_set":
            inverse = _INVERSES.get(qp.transcription)
            self.engine = CondensedQP(data.P, data.c, self._A_z, self._b_z, self._A_n, free=0.5 * UNBOUNDED,
                                      inverse=inverse)
            _INVERSES[qp.transcription] = self.engine.inverse
            # the certificate's objective 1/2 x' P x + c' x is 1/2 z' P z when x is z, c = 0
            # and P is this QP's (the same product and sum, so no second sparse product)
            P_qp = sp.csr_matrix(qp.P)
            self._engine_objective = bool(
                self._z_is_x and not np.any(data.c) and data.offset == 0.0
                and self.engine.P.shape == P_qp.shape and not (self.engine.P != P_qp).nnz)
        elif method == "clarabel":
            self.engine = self._setup_clarabel()
        else:
            self.engine = self._setup_osqp()
        self.compile_time = time.perf_counter() - t0

    # ------------------------------------------------------------------ backends
    def _setup_clarabel(self):
        import clarabel

        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.presolve_enable = False  # keeps data updates allowed
        for k, v in solver_options("CLARABEL").items():
            setattr(settings, k, v)
        d = self.data
        cones = [clarabel.ZeroConeT(d.n_zero), clarabel.NonnegativeConeT(d.A.shape[0] - d.n_zero)]
        b = d.b(self._values(self.lo.value, self.hi.value))
        return clarabel.DefaultSolver(d.P_triu, d.c, d.A, b, cones, settings)

    def _setup_osqp(self):
        import osqp

        d = self.data
        nz = d.n_zero
        b = d.b(self._values(self.lo.value, self.hi.value))
        l_ = np.concatenate([b[:nz], np.full(d.A.shape[0] - nz, -np.inf)])
        solver = osqp.OSQP()
        opts = solver_options("OSQP")
        solver.setup(P=d.P_triu, q=d.c, A=d.A, l=l_, u=b, verbose=False, warm_starting=True, **opts)
        return solver

    # ------------------------------------------------------------------ solve
    def confirm_infeasible(self, lo: np.ndarray, hi: np.ndarray, failed: QPSolution) -> QPSolution:
        """:meth:`ChannelQP.confirm_infeasible` of the plain problem (same constraints)."""
        return self.plain.confirm_infeasible(lo, hi, failed)

    def _key(self, lo: np.ndarray, hi: np.ndarray) -> tuple[bool, bool]:
        # the largest lower and the smallest upper bound by argmax / argmin (one pass, no
        # temporary, a fraction of max / min's cost; the first NaN if any, which compares
        # False as max / min's NaN did)
        return (bool(lo.size) and bool(lo[lo.argmax()] > -0.5 * UNBOUNDED),
                bool(hi.size) and bool(hi[hi.argmin()] < 0.5 * UNBOUNDED))

    def _values(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, ...]:
        """The parameter values of the cone program's ``b`` for keep-out bounds ``lo``, ``hi``."""
        return (lo, hi) if self._params else ()

    def solve(self, lo: np.ndarray, hi: np.ndarray, **options) -> QPSolution:
        """Solve with keep-out bounds ``lo <= E z <= hi`` (scaled), like :meth:`ChannelQP.solve`.

        ``options`` are accepted for signature compatibility and passed to the fallback only.
        """
        t0 = time.perf_counter()
        lo = np.asarray(lo, dtype=float)
        hi = np.asarray(hi, dtype=float)
        keepout = self._keepout
        if keepout is not None and lo.shape == hi.shape == keepout[4]:  # the kernel's bounds
            kernel, const, r_lo, r_hi, _ = keepout
            lo_max, hi_min = kernel(self._b, const, r_lo, lo, r_hi, hi)
            b = self._b
            key = (bool(lo_max > -0.5 * UNBOUNDED), bool(hi_min < 0.5 * UNBOUNDED))
        else:  # the kernel's NumPy twin
            b = self._write_b(self._values(lo, hi))
            key = self._key(lo, hi)
        self.stats.solves += 1
        self.stats.last_method = self.method
        if self.method == "active_set":
            return self._solve_active_set(lo, hi, key, t0, options)
        if self.method == "clarabel":
            return self._solve_clarabel(b, t0)
        return self._solve_osqp(b, key, t0)

    def _solution(self, x, nu, lam, t0, solver_time, detail="optimal", objective=None) -> QPSolution:
        """The :class:`QPSolution` of an optimal point ``x`` of the cone program, with its
        equality multipliers ``nu`` and inequality multipliers ``lam`` (rows of ``A_n``);
        ``objective``, ``1/2 z' P z`` when the caller has it (else computed here). ``x`` is
        the caller's own array (``z`` may be a view of it)."""
        z = x if self._z_is_x else np.array(x[self._zsl])
        # CVXPY's dual of ``A_eq z == b_eq`` is nu itself (checked in the tests)
        eq = None if nu is None else nu[: self._n_eq]
        if objective is None:
            objective = float(0.5 * z @ (self.P @ z))
        return QPSolution(OPTIMAL, objective, z, eq, time.perf_counter() - t0, solver_time, detail,
                          self._bound_duals(lam))

    def _bound_duals(self, lam: np.ndarray | None) -> tuple[np.ndarray, np.ndarray] | None:
        """Multipliers of the keep-out rows ``lo <= E z`` and ``E z <= hi`` (clipped at 0,
        as :meth:`ChannelQP.solve` gives them) from those of the rows of ``A_n``."""
        if lam is None or not self._dual_parts:
            return None
        lam = np.asarray(lam, dtype=float)
        if self._dual_span is not None:
            span, zeros, (cut_lo, cut_hi) = self._dual_span
            mu = np.maximum(lam[span], zeros)  # an array of zeros: cheaper than the scalar 0.0
            return mu[cut_lo], mu[cut_hi]
        out = []
        for rows, cols, coef, size in self._dual_parts:
            terms = lam[rows] if coef is None else coef * lam[rows]
            mu = terms if cols is None else np.bincount(cols, weights=terms, minlength=size)
            out.append(np.maximum(mu, 0.0))
        return tuple(out)

    def _solve_active_set(self, lo, hi, key, t0, options) -> QPSolution:
        warm = self._warm.get(key)
        candidates = None if warm is None else self._candidates.get(key)  # the warm start's
        t1 = time.perf_counter()
        res = self.engine.solve(self._b_n, warm=warm, candidates=candidates)
        solver_time = time.perf_counter() - t1
        self.stats.iterations += res.iterations
        self.stats.last_iterations = res.iterations
        self.stats.warm_starts += warm is not None
        if res.status == OPTIMAL:
            if warm is None:  # the pattern's first solve: its warm start from now on
                self._warm[key] = res.active
                self._candidates[key] = _within_reach(res.candidates, self.engine.m)
            return self._solution(res.x, res.nu, res.lam, t0, solver_time,
                                  objective=res.objective if self._engine_objective else None)
        self.stats.fallback_reasons.append(res.status)
        if not self.fallback:
            return QPSolution(SOLVER_ERROR, float("nan"), None, None, time.perf_counter() - t0,
                              solver_time, f"active set: {res.status}")
        self.stats.fallbacks += 1
        self.stats.last_method = "plain"
        sol = self.plain.solve(lo, hi, **options)
        return QPSolution(sol.status, sol.objective, sol.z, sol.eq_duals, time.perf_counter() - t0,
                          sol.solver_time, sol.solver_status, sol.bound_duals)

    def _solve_clarabel(self, b, t0) -> QPSolution:
        solver = self.engine
        solver.update(b=b)
        sol = solver.solve()
        raw = str(sol.status)
        solver_time = float(sol.solve_time)
        if raw == "Solved":
            nz = self.data.n_zero
            y = np.asarray(sol.z)
            return self._solution(np.array(sol.x), y[:nz], y[nz:], t0, solver_time)
        status = _backend_status(raw, "PrimalInfeasible")
        return QPSolution(status, float("nan"), None, None, time.perf_counter() - t0, solver_time, raw)

    def _solve_osqp(self, b, key, t0) -> QPSolution:
        solver = self.engine
        solver.update(u=b)
        warm = self._warm.get(key)
        if warm is not None:
            solver.warm_start(x=warm[0], y=warm[1])
            self.stats.warm_starts += 1
        res = solver.solve(raise_error=False)
        info = res.info
        solver_time = float(info.solve_time + info.polish_time)
        self.stats.last_iterations = int(info.iter)
        self.stats.iterations += int(info.iter)
        raw = str(info.status)
        if raw == "solved" and res.x is not None:
            if warm is None:  # the pattern's first solve: its warm start from now on
                self._warm[key] = (np.array(res.x), np.array(res.y))
            nz = self.data.n_zero
            y = np.asarray(res.y)
            return self._solution(np.array(res.x), y[:nz], y[nz:], t0, solver_time, "optimal")
        status = _backend_status(raw, "primal infeasible")
        return QPSolution(status, float("nan"), None, None, time.perf_counter() - t0, solver_time, raw)


def _keepout_b(out, const, r_lo, lo, r_hi, hi):
    """Write the keep-out rows of ``b`` on CVXPY's blocks, ``out[r_lo + i] = const[r_lo + i]
    - lo[i]`` and ``out[r_hi + i] = const[r_hi + i] + hi[i]`` (the numbers of
    :meth:`CanonicalData.b`), and return ``(max(lo), min(hi))`` (NaN if any is NaN, as
    ``max`` / ``min`` give them; -inf / inf without rows): :class:`FastQP`'s update of ``b``
    and its side pattern (:meth:`FastQP._key`) in one pass, as loops for Numba."""
    lo_max = -np.inf
    for i in range(lo.shape[0]):
        v = lo[i]
        out[r_lo + i] = const[r_lo + i] - v
        if v > lo_max or v != v:  # a NaN stays (nothing compares above it)
            lo_max = v
    hi_min = np.inf
    for i in range(hi.shape[0]):
        v = hi[i]
        out[r_hi + i] = const[r_hi + i] + v
        if v < hi_min or v != v:
            hi_min = v
    return lo_max, hi_min


def _backend_status(raw: str, infeasible: str) -> str:
    """Status of a failed backend solve: ``infeasible`` only on the solver's exact
    infeasibility certificate, ``infeasible_inaccurate`` on its inaccurate one."""
    if raw == infeasible:
        return INFEASIBLE
    return INFEASIBLE_INACCURATE if raw in _INACCURATE else SOLVER_ERROR
