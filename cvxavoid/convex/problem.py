"""The one-sided channel problem as a parametric (DPP) CVXPY QP.

::

    minimize    1/2 z' P z
    subject to  A_eq z = b_eq                 (LG collocation, quadrature, boundary states)
                u_lo <= S_u z <= u_hi         (input saturation at the LG points)
                s_lo <= C z   <= s_hi         (optional state bounds, e.g. attitude)
                lo   <= E z   <= hi           (keep-out bounds at the sample times)

``lo`` and ``hi`` are CVXPY Parameters: every side combination, and every new encounter on the
same mesh and sample times, re-solves the same canonicalized problem (DPP) with new vectors.
Rows of ``E`` with no active keep-out get ``-/+ FREE``.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass

import cvxpy as cp
import numpy as np
import scipy.sparse as sp

from cvxavoid.exceptions import ProblemError
from cvxavoid.status import INFEASIBLE, OPTIMAL, SOLVER_ERROR
from cvxavoid.transcription.collocation import Transcription

__all__ = ["SOLVERS", "FREE", "QPSolution", "ChannelQP", "solver_options", "constant_bounds"]

#: Solvers this problem is tested with (CVXPY names, lower case accepted).
SOLVERS = ("CLARABEL", "OSQP")
#: Equal pieces of every segment on which the Bernstein coefficients of the input (and attitude)
#: polynomial are bounded; more pieces bound it less conservatively (quadratically).
BERNSTEIN_PIECES = 4
#: The attitude (roll / pitch) state of a 4-state channel.
ATTITUDE_STATE = 2
#: Bound magnitude (scaled units, i.e. safety distances) meaning "no constraint".
FREE = 1.0e3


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
    - ``attitude_limit`` (rad): roll / pitch (state 2 of a 4-state channel) through the
      Bernstein coefficients of its polynomial, likewise at every time.
    """
    out: list[tuple[sp.spmatrix, float, float]] = []
    per = options["samples_per_segment"]
    lo_u, hi_u = tr.scaling.input(np.array(tr.model.input_bounds))
    if options["inputs"] == "bernstein":
        out.append((tr.bernstein_rows(BERNSTEIN_PIECES), float(lo_u), float(hi_u)))
    elif options["inputs"] == "dense":
        out.append((tr.input_rows(per), float(lo_u), float(hi_u)))
    if attitude_limit is None or tr.model.n_states < 4:
        return out
    bound = attitude_limit / tr.scaling.state_scale[ATTITUDE_STATE]
    return out + [(tr.bernstein_rows(BERNSTEIN_PIECES, state=ATTITUDE_STATE), -bound, bound)]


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
    """

    def __init__(
        self,
        transcription: Transcription,
        sample_rows: sp.spmatrix,
        solver: str = "CLARABEL",
        state_bounds: list[tuple[sp.spmatrix, float, float]] | None = None,
        node_inputs: bool = True,
    ) -> None:
        solver = solver.upper()
        if solver not in cp.installed_solvers():
            raise ProblemError(f"solver: {solver!r} is not installed; installed: {cp.installed_solvers()}")
        self.solver = solver
        self.transcription = tr = transcription
        t0 = time.perf_counter()
        self.z = z = cp.Variable(tr.n_vars)
        K = sample_rows.shape[0]
        self.lo = cp.Parameter(K, value=-FREE * np.ones(K))
        self.hi = cp.Parameter(K, value=FREE * np.ones(K))
        lo_u, hi_u = tr.model.input_bounds
        S_u = tr.input_selector()
        self._eq = tr.A_eq @ z == tr.b_eq
        cons = [self._eq]
        if node_inputs:
            cons += [S_u @ z >= tr.scaling.input(lo_u), S_u @ z <= tr.scaling.input(hi_u)]
        if K:
            E = sp.csr_matrix(sample_rows)
            cons += [E @ z >= self.lo, E @ z <= self.hi]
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
        opts = solver_options(self.solver) | options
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
        # an inaccurate "solution" is a failure, never an optimum (its status is kept)
        if raw == cp.OPTIMAL and self.z.value is not None:
            status = OPTIMAL
        elif raw in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
            status = INFEASIBLE
        else:
            status = SOLVER_ERROR
        if status != OPTIMAL:
            return QPSolution(status, float("nan"), None, None, elapsed, solver_time, str(raw))
        z = np.array(self.z.value)
        duals = None if self._eq.dual_value is None else np.asarray(self._eq.dual_value)
        objective = float(0.5 * z @ (self.P @ z))
        return QPSolution(status, objective, z, duals, elapsed, solver_time, str(raw))
