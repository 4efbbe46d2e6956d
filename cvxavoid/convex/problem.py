"""The one-sided channel problem as a parametric (DPP) CVXPY QP.

::

    minimize    1/2 z' P z
    subject to  A_eq z = b_eq                 (LG collocation, quadrature, boundary states)
                u_lo <= S_u z <= u_hi         (input saturation at the LG points)
                s_lo <= C z   <= s_hi         (optional state bounds, e.g. attitude)
                lo   <= E z   <= hi           (keep-out bounds at the sample times)

``lo`` and ``hi`` are CVXPY Parameters: every side combination, and every new encounter on the
same mesh and sample times, re-solves the same canonicalized problem (DPP) with new vectors.
Rows of ``E`` with no active keep-out get ``-/+ UNBOUNDED``.

A solver's inaccurate infeasibility (``infeasible_inaccurate``) is reported as
:data:`~cvxavoid.status.INFEASIBLE_INACCURATE`, never as infeasible: it can be confirmed (or
refuted) by the phase-1 LP :meth:`ChannelQP.min_violation` (:meth:`ChannelQP.confirm_infeasible`).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass

import cvxpy as cp
import numpy as np
import scipy.optimize
import scipy.sparse as sp

from cvxavoid.exceptions import ProblemError
from cvxavoid.status import INFEASIBLE, INFEASIBLE_INACCURATE, OPTIMAL, SOLVER_ERROR
from cvxavoid.transcription.collocation import Transcription

__all__ = [
    "UNBOUNDED",
    "INFEASIBLE_VIOLATION",
    "QPSolution",
    "ChannelQP",
    "solver_options",
    "constant_bounds",
]

#: Bound magnitude (scaled units, i.e. safety distances) meaning "no constraint".
UNBOUNDED = 1.0e3
#: Equal pieces of every segment on which the Bernstein coefficients of the input (and attitude)
#: polynomial are bounded; more pieces bound it less conservatively (quadratically).
BERNSTEIN_PIECES = 4
#: Keep-out violation (scaled units: safety distances) above which the phase-1 LP
#: (:meth:`ChannelQP.min_violation`) confirms an inaccurate infeasibility; at or below it the
#: side is within solver tolerances of feasible, and the failed QP counts as a failure.
INFEASIBLE_VIOLATION = 1e-6


def solver_options(solver: str) -> dict:
    """Tolerances that give 1e-3-relative agreement between solvers on the scaled problem."""
    if solver == "OSQP":
        # ADMM converges slowly on these chains; polishing recovers the active set exactly.
        return {"eps_abs": 1e-6, "eps_rel": 1e-6, "max_iter": 200_000, "polishing": True}
    if solver == "CLARABEL":
        return {"tol_gap_abs": 1e-9, "tol_gap_rel": 1e-9, "tol_feas": 1e-9}
    if solver == "SCS":
        # SCS's default eps (1e-4) fails the verification (dynamics residual ~2e-5)
        return {"eps_abs": 1e-7, "eps_rel": 1e-7, "max_iters": 100_000}
    return {}


def constant_bounds(
    tr: Transcription, options: Mapping, attitude_limit: float | None
) -> list[tuple[sp.spmatrix, float, float]]:
    """The constant bounds ``(rows, lo, hi)`` (scaled) besides the input limits at the LG
    points, as every planner on a transcription imposes them.

    - ``options["inputs"] == "bernstein"`` (the default): the Bernstein coefficients of the
      input polynomial on ``BERNSTEIN_PIECES`` pieces of every segment, so the limits hold at
      every time, not only at the LG points (convex-hull property; still linear: a QP);
    - ``options["inputs"] == "dense"``: the input polynomial at ``samples_per_segment + 1``
      uniform points of every segment (it can overshoot between them);
    - ``attitude_limit`` (rad): roll / pitch (the state named in
      :data:`~cvxavoid.transcription.model.ATTITUDE_STATES`) through the Bernstein
      coefficients of its polynomial, likewise at every time.
    """
    out: list[tuple[sp.spmatrix, float, float]] = []
    per = options["samples_per_segment"]
    lo_u, hi_u = tr.scaling.input(np.array(tr.model.input_bounds))
    if options["inputs"] == "bernstein":
        out.append((tr.bernstein_rows(BERNSTEIN_PIECES), float(lo_u), float(hi_u)))
    elif options["inputs"] == "dense":
        out.append((tr.input_rows(per), float(lo_u), float(hi_u)))
    state = tr.model.attitude_state
    if attitude_limit is None or state is None:
        return out
    bound = attitude_limit / tr.scaling.state_scale[state]
    return out + [(tr.bernstein_rows(BERNSTEIN_PIECES, state=state), -bound, bound)]


@dataclass(frozen=True)
class QPSolution:
    """One QP solve: status, scaled objective and solution, timings (s)."""

    status: str
    objective: float
    z: np.ndarray | None
    eq_duals: np.ndarray | None
    solve_time: float
    solver_time: float | None
    solver_status: str
    #: multipliers of the keep-out rows ``lo <= E z`` and ``E z <= hi`` (both >= 0), when the
    #: solver gives them (the plain CVXPY path; the fast path, :class:`~cvxavoid.convex.fastpath.
    #: FastQP`, maps them from the cone program's); what a change of the bounds can cost at most
    #: (:meth:`cvxavoid.convex.planner.Planner._too_coarse`)
    bound_duals: tuple[np.ndarray, np.ndarray] | None = None


class ChannelQP:
    """Parametric QP for one channel on a fixed mesh and fixed keep-out sample times.

    Parameters
    ----------
    transcription : Transcription
        The channel's LG transcription.
    sample_rows : scipy.sparse matrix, shape (K, n_vars)
        Rows mapping ``z`` to the scaled deviation at the K keep-out sample times.
    solver : {"CLARABEL", "OSQP"}
        The QP solver.
    state_bounds : list of (rows, lo, hi), optional
        Constant bounds ``lo <= rows @ z <= hi`` (scaled), e.g. an attitude limit.
    node_inputs : bool
        Bound the inputs at the LG points. Leave it out (False) when ``state_bounds`` bound the
        input polynomial at every time (Bernstein rows imply it): the redundant rows would be
        active together with them at a saturation, which makes the multipliers non-unique.
    options : mapping, optional
        Extra solver options for every solve (over :func:`solver_options`; a solve's own
        options override both).
    """

    def __init__(
        self,
        transcription: Transcription,
        sample_rows: sp.spmatrix,
        solver: str = "CLARABEL",
        state_bounds: list[tuple[sp.spmatrix, float, float]] | None = None,
        options: Mapping | None = None,
        *,
        node_inputs: bool = True,
    ) -> None:
        solver = solver.upper()
        if solver not in cp.installed_solvers():
            raise ProblemError(f"solver: {solver!r} is not installed; installed: {cp.installed_solvers()}")
        self.solver = solver
        self.options = dict(options or {})
        self.transcription = tr = transcription
        t0 = time.perf_counter()
        self.z = z = cp.Variable(tr.n_vars)
        K = sample_rows.shape[0]
        self.lo = cp.Parameter(K, value=-UNBOUNDED * np.ones(K))
        self.hi = cp.Parameter(K, value=UNBOUNDED * np.ones(K))
        lo_u, hi_u = tr.model.input_bounds
        S_u = tr.input_selector()
        self._sample_rows = sp.csr_matrix(sample_rows)
        # every constant bound (input limits at the LG points, state bounds), for min_violation
        self._fixed = [(sp.csr_matrix(S_u), tr.scaling.input(lo_u), tr.scaling.input(hi_u))]
        self._fixed += [(sp.csr_matrix(rows), lo_s, hi_s) for rows, lo_s, hi_s in state_bounds or []]
        self._eq = tr.A_eq @ z == tr.b_eq
        cons = [self._eq]
        if node_inputs:
            cons += [S_u @ z >= tr.scaling.input(lo_u), S_u @ z <= tr.scaling.input(hi_u)]
        self._bound_cons: tuple = ()
        if K:
            E = sp.csr_matrix(sample_rows)
            self._bound_cons = (E @ z >= self.lo, E @ z <= self.hi)
            cons += list(self._bound_cons)
        for rows, lo_s, hi_s in state_bounds or []:
            cons += [rows @ z >= lo_s, rows @ z <= hi_s]
        self.P = tr.cost_matrix()
        self.problem = cp.Problem(cp.Minimize(0.5 * cp.quad_form(z, self.P, assume_PSD=True)), cons)
        if not self.problem.is_dcp(dpp=True):  # pragma: no cover - structural guarantee
            raise ProblemError("internal: channel QP is not DPP")
        self.build_time = time.perf_counter() - t0
        self.compile_time: float | None = None

    def solve(self, lo: np.ndarray, hi: np.ndarray, **options) -> QPSolution:
        """Solve with keep-out bounds ``lo <= E z <= hi`` (scaled).

        The first call canonicalizes (timed in ``compile_time``); later calls reuse it.
        A failed or infeasible solve is returned with its status, never raised.
        """
        self.lo.value = np.asarray(lo, dtype=float)
        self.hi.value = np.asarray(hi, dtype=float)
        opts = solver_options(self.solver) | self.options | options
        t0 = time.perf_counter()
        try:
            self.problem.solve(solver=self.solver, **opts)
            raw = self.problem.status
        except cp.error.SolverError as exc:
            raw = f"solver failed: {exc}"
        elapsed = time.perf_counter() - t0
        if self.compile_time is None:
            self.compile_time = self.problem.compilation_time
        stats = self.problem.solver_stats
        solver_time = getattr(stats, "solve_time", None) if stats is not None else None
        # an inaccurate "solution" is a failure, never an optimum, and an inaccurate
        # infeasibility is not an infeasibility (its status is kept in solver_status)
        if raw == cp.OPTIMAL and self.z.value is not None:
            status = OPTIMAL
        elif raw == cp.INFEASIBLE:
            status = INFEASIBLE
        elif raw == cp.INFEASIBLE_INACCURATE:
            status = INFEASIBLE_INACCURATE
        else:
            status = SOLVER_ERROR
        if status != OPTIMAL:
            return QPSolution(status, float("nan"), None, None, elapsed, solver_time, str(raw))
        z = np.array(self.z.value)
        duals = None if self._eq.dual_value is None else np.asarray(self._eq.dual_value)
        objective = float(0.5 * z @ (self.P @ z))
        bound_duals = None
        if self._bound_cons and all(c.dual_value is not None for c in self._bound_cons):
            bound_duals = tuple(np.maximum(np.asarray(c.dual_value, dtype=float), 0.0)
                                for c in self._bound_cons)
        return QPSolution(status, objective, z, duals, elapsed, solver_time, str(raw), bound_duals)

    def min_violation(self, lo: np.ndarray, hi: np.ndarray) -> float:
        """Smallest uniform violation of the keep-out bounds that the other constraints force.

        The phase-1 LP ``minimize v`` over ``(z, v >= 0)`` subject to the collocation
        equalities, the input limits, the state bounds and ``lo - v <= E z <= hi + v`` (rows
        with a bound beyond ``UNBOUNDED / 2`` are left out), solved by HiGHS's simplex
        (:func:`scipy.optimize.linprog`), independently of the QP solver.

        Returns
        -------
        float
            ``v*`` in scaled units (safety distances); ``inf`` if even the constraints without
            keep-out are infeasible, ``nan`` if HiGHS fails.
        """
        lo = np.asarray(lo, dtype=float)
        hi = np.asarray(hi, dtype=float)
        tr = self.transcription
        n = tr.n_vars
        E = self._sample_rows
        il = np.flatnonzero(lo > -0.5 * UNBOUNDED)
        iu = np.flatnonzero(hi < 0.5 * UNBOUNDED)
        rows = [E[iu], -E[il]]
        rhs = [hi[iu], -lo[il]]
        slack = [-np.ones(iu.size), -np.ones(il.size)]
        for M, lo_c, hi_c in self._fixed:  # hard constraints: no slack
            rows += [M, -M]
            rhs += [np.full(M.shape[0], float(hi_c)), np.full(M.shape[0], -float(lo_c))]
            slack += [np.zeros(2 * M.shape[0])]
        A_ub = sp.hstack([sp.vstack(rows), sp.csr_matrix(np.concatenate(slack)[:, None])]).tocsr()
        A_eq = sp.hstack([sp.csr_matrix(tr.A_eq), sp.csr_matrix((tr.A_eq.shape[0], 1))]).tocsr()
        c = np.zeros(n + 1)
        c[-1] = 1.0
        bounds = [(None, None)] * n + [(0.0, None)]
        res = scipy.optimize.linprog(
            c, A_ub=A_ub, b_ub=np.concatenate(rhs), A_eq=A_eq, b_eq=np.asarray(tr.b_eq, dtype=float),
            bounds=bounds, method="highs-ds",
        )  # fmt: skip
        if res.status == 2:
            return float("inf")
        if res.status != 0 or res.x is None:
            return float("nan")
        return max(float(res.x[-1]), 0.0)

    def confirm_infeasible(self, lo: np.ndarray, hi: np.ndarray, failed: QPSolution) -> QPSolution:
        """Confirm or refute an inaccurate infeasibility with :meth:`min_violation`.

        Returns ``failed`` as :data:`~cvxavoid.status.INFEASIBLE` if the keep-out bounds must
        be violated by more than :data:`INFEASIBLE_VIOLATION` (or the other constraints alone
        are infeasible), else as :data:`~cvxavoid.status.SOLVER_ERROR` (the side may be
        feasible, so it must not be pruned); ``solver_status`` says which and why.
        """
        t0 = time.perf_counter()
        v = self.min_violation(lo, hi)
        if v > INFEASIBLE_VIOLATION:  # inf included; nan is not
            status, verdict = INFEASIBLE, (
                "confirmed by the phase-1 LP (HiGHS): "
                + ("the constraints without keep-out are infeasible" if np.isinf(v)
                   else f"the keep-out bounds must be violated by {v:.3g} r")
            )  # fmt: skip
        elif np.isnan(v):
            status, verdict = SOLVER_ERROR, "not confirmed: the phase-1 LP (HiGHS) failed"
        else:
            status, verdict = SOLVER_ERROR, (
                f"not confirmed: the phase-1 LP (HiGHS) meets the keep-out bounds to {v:.1e} r "
                f"(<= {INFEASIBLE_VIOLATION:g} r), so the side may be feasible"
            )
        return QPSolution(status, float("nan"), None, None, failed.solve_time + time.perf_counter() - t0,
                          failed.solver_time, f"{failed.solver_status}; {verdict}")
