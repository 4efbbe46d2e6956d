"""The same discretized problem with the true (nonconvex) keep-out, for local NLP solvers.

The one-sided QP replaces ``|d - c| >= rho`` by a linear bound on one side. A general-purpose
NLP solver can instead take the nonconvex constraint ``(d_j - c_j)^2 >= rho_j^2`` at the same
sample times, on the same LG transcription (same variables, equations, input limits, state
bounds and cost), and with the same between-sample compensation: at every sample it allows
exactly the union of the two one-sided bounds. A path on one side at every sample of a window
is therefore feasible for the NLP exactly when that side's QP allows it. The NLP also admits
paths that switch sides *between* samples; those cut through the keep-out in continuous time
(a continuous path cannot switch sides inside the window), and the local solver does find
some, at costs orders of magnitude above the certified optimum. From a given initial guess it
converges to *a* local optimum; which one depends on the start.

Problems
--------
:class:`KeepoutNLP` is the general form::

    minimize    1/2 z' P z                        (scaled; times cost_scale = J in SI)
    subject to  A_eq z = b_eq                     (LG collocation, quadrature, boundary states)
                lbx <= z <= ubx                   (input limits)
                lo <= C z <= hi                   (linear state bounds, e.g. attitude)
                sum_a (E_a z - h_a)^2 >= rho^2    (keep-out, one row per sample and intruder)

:class:`NLPProblem` builds it for a one-sided :class:`~cvxavoid.convex.planner.Planner` (one term:
``E z`` the channel deviation), :class:`FreeNLP` for the free maneuver on a
:class:`~cvxavoid.free.scp.FreeProblem` (three terms: the 3D distance at the samples).

Solvers
-------
- :meth:`KeepoutNLP.solve_ipopt`: CasADi + IPOPT with exact sparse derivatives (optional
  dependency: ``pip install cvxavoid[bench]``); fast.
- :meth:`KeepoutNLP.solve_scipy`: scipy.optimize (``SLSQP`` or ``trust-constr``), always
  available. Instead of handing SLSQP the sparse full-space problem (which it treats as
  dense: ~800 variables and ~700 equalities per channel), the LG equations are eliminated once:
  ``z = Z y + zp`` with Z an orthonormal basis of their null space (one dense SVD per channel;
  the equations are block-diagonal over the channels) -- about 140 unknowns per one-sided
  problem, well conditioned (cond(Z'PZ) ~ 60, where a parameterization by the inputs alone is
  not: the chain of four integrators over 400 characteristic times). Exact gradients (and
  Hessians for trust-constr). Fast enough for one channel (~1 s per start); slow for the
  three-channel free problem (use a coarse discretization, or IPOPT).

Multi-start
-----------
:func:`initial_guesses` makes dynamically consistent initial guesses (equality-constrained
least squares to a deviation profile): first one guess on each side (left / right or up / down
of every keep-out window), then seeded random ones (trapezoids of random side, height, shift
and stretch per window); :func:`multistart` solves from each.
"""

from __future__ import annotations

import itertools
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from cvxavoid.convex.bounds import side_bounds
from cvxavoid.convex.problem import UNBOUNDED
from cvxavoid.exceptions import FallbackWarning, ProblemError

__all__ = [
    "FEASIBILITY_TOL",
    "KeepoutNLP",
    "NLPProblem",
    "FreeNLP",
    "NLPSolution",
    "casadi_available",
    "auto_method",
    "initial_guesses",
    "multistart",
    "NLP_METHODS",
]

#: Largest violation (scaled units: the safety distance is 1) for a solution to count as feasible.
FEASIBILITY_TOL = 1e-6
#: IPOPT iteration limit.
IPOPT_MAX_ITER = 1000
#: Local solvers: CasADi + IPOPT and scipy.optimize.
NLP_METHODS = ("ipopt", "slsqp", "trust-constr")


def casadi_available() -> bool:
    """Whether CasADi (with its bundled IPOPT) can be imported."""
    try:
        import casadi  # noqa: F401
    except ImportError:
        return False
    return True


def auto_method() -> str:
    """The NLP method ``"auto"`` stands for: IPOPT (CasADi), or SciPy SLSQP without CasADi
    (with a :class:`~cvxavoid.exceptions.FallbackWarning`, once per process)."""
    if casadi_available():
        return "ipopt"
    if not _WARNED:
        _WARNED.append(True)
        warnings.warn(
            "CasADi is not installed: the NLP uses SciPy SLSQP instead of IPOPT, several times "
            "slower and with more failed starts (pip install casadi)", FallbackWarning, stacklevel=3)
    return "slsqp"


_WARNED: list[bool] = []  # the fallback is announced once per process


@dataclass(frozen=True)
class NLPSolution:
    """One local solve: status, SI cost, scaled solution, wall time and the solver's own time (s).

    ``feasible`` means the largest violation (equalities, bounds, keep-out; scaled units) is
    below :data:`FEASIBILITY_TOL`. ``method`` names the solver.
    """

    status: str
    cost: float
    z: np.ndarray
    wall_time: float
    solver_time: float
    iterations: int
    feasible: bool
    method: str = "ipopt"
    max_violation: float = 0.0


# ---------------------------------------------------------------------------------------------
# The null-space form used by scipy
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Reduced:
    """``z = Z y + zp``: an orthonormal basis Z of the null space of ``A_eq`` and a particular
    solution, block-diagonal over the channels."""

    Z: np.ndarray
    zp: np.ndarray


def _reduction(A_eq: sp.spmatrix, b_eq: np.ndarray, blocks: Sequence[tuple], n_total: int) -> _Reduced:
    """Null space of the LG equations, one dense SVD per channel block (``(transcription,
    column offset)``); A_eq is block-diagonal over the channels."""
    import scipy.linalg as sla

    A_eq = sp.csr_matrix(A_eq)
    parts, zp = [], np.zeros(n_total)
    for tr, off in blocks:
        cols = np.arange(off, off + tr.n_vars)
        rows = np.unique(A_eq[:, cols].tocoo().row)
        A = A_eq[rows][:, cols].toarray()
        parts.append((off, sla.null_space(A)))
        zp[cols] = np.linalg.lstsq(A, b_eq[rows], rcond=None)[0]
    d = sum(Z.shape[1] for _, Z in parts)
    Z_full = np.zeros((n_total, d))
    col = 0
    for off, Z in parts:
        Z_full[off : off + Z.shape[0], col : col + Z.shape[1]] = Z
        col += Z.shape[1]
    return _Reduced(Z_full, zp)


# ---------------------------------------------------------------------------------------------
# The general nonconvex problem
# ---------------------------------------------------------------------------------------------
class KeepoutNLP:
    """The discretized problem with the true keep-out (see the module docstring).

    Parameters
    ----------
    P : sparse (n, n)
        Cost matrix, ``J = cost_scale * 1/2 z' P z``.
    cost_scale : float
        Scaled objective to SI cost.
    A_eq, b_eq : sparse (m, n), ndarray (m,)
        Linear equalities.
    lbx, ubx : ndarray (n,)
        Variable bounds (+-inf where none).
    terms : sequence of (E, h)
        Keep-out ``sum_a (E_a z - h_a)^2 >= rho^2`` (every E_a with the same rows).
    rho : ndarray
        Keep-out radii per row.
    linear : sequence of (C, lo, hi), optional
        Linear inequalities ``lo <= C z <= hi``.
    blocks : sequence of (Transcription, column offset), optional
        The channel transcriptions making up ``z`` (enables :meth:`solve_scipy`).
    """

    def __init__(
        self,
        P: sp.spmatrix,
        cost_scale: float,
        A_eq: sp.spmatrix,
        b_eq: np.ndarray,
        lbx: np.ndarray,
        ubx: np.ndarray,
        terms: Sequence[tuple[sp.spmatrix, np.ndarray]],
        rho: np.ndarray,
        linear: Sequence[tuple[sp.spmatrix, float | np.ndarray, float | np.ndarray]] = (),
        blocks: Sequence[tuple] = (),
    ) -> None:
        self._init(P, cost_scale, A_eq, b_eq, lbx, ubx, terms, rho, linear, blocks)

    def _init(self, P, cost_scale, A_eq, b_eq, lbx, ubx, terms, rho, linear, blocks) -> None:
        self.P = sp.csr_matrix(P)
        self.cost_scale = float(cost_scale)
        self.A_eq, self.b_eq = sp.csr_matrix(A_eq), np.asarray(b_eq, dtype=float)
        self.lbx, self.ubx = np.asarray(lbx, dtype=float), np.asarray(ubx, dtype=float)
        self.terms = [(sp.csr_matrix(E), np.asarray(h, dtype=float)) for E, h in terms]
        self.rho = np.asarray(rho, dtype=float)
        self.linear = [
            (sp.csr_matrix(C), np.broadcast_to(lo, C.shape[0]).astype(float),
             np.broadcast_to(hi, C.shape[0]).astype(float))
            for C, lo, hi in linear
        ]  # fmt: skip
        self.blocks = list(blocks)
        self.n = self.P.shape[0]
        self._ipopt = None
        self._reduced: _Reduced | None = None

    @property
    def n_keepout(self) -> int:
        """Number of keep-out rows."""
        return len(self.rho)

    # ------------------------------------------------------------------ evaluation
    def cost(self, z: np.ndarray) -> float:
        """SI cost of a scaled solution."""
        return self.cost_scale * 0.5 * float(z @ (self.P @ z))

    def keepout_margin(self, z: np.ndarray) -> np.ndarray:
        """``sqrt(sum_a (E_a z - h_a)^2) - rho`` per keep-out row (scaled; >= 0 is feasible)."""
        sq = sum((E @ z - h) ** 2 for E, h in self.terms) if self.terms else np.zeros(0)
        return np.sqrt(sq) - self.rho

    def max_violation(self, z: np.ndarray) -> float:
        """Largest violation of equalities, bounds, linear rows and keep-out (scaled units)."""
        eq = np.abs(self.A_eq @ z - self.b_eq).max(initial=0.0)
        bnd = np.maximum(self.lbx - z, z - self.ubx).max(initial=0.0)
        lin = max(
            (np.maximum(lo - C @ z, C @ z - hi).max(initial=0.0) for C, lo, hi in self.linear), default=0.0
        )
        keep = np.maximum(-self.keepout_margin(z), 0.0).max(initial=0.0)
        return float(max(eq, bnd, lin, keep))

    def _solution(self, status, z, wall, solver_time, iterations, method) -> NLPSolution:
        viol = self.max_violation(z)
        return NLPSolution(
            status, self.cost(z), z, wall, solver_time, iterations, viol < FEASIBILITY_TOL, method, viol
        )

    def solve(self, z0: np.ndarray | None = None, method: str = "auto") -> NLPSolution:
        """Solve from ``z0`` with ``method``.

        Parameters
        ----------
        z0 : ndarray, optional
            Initial guess (scaled variables); default zero (the planned route).
        method : {"auto", "ipopt", "slsqp", "trust-constr"}
            ``auto``: IPOPT if CasADi is installed, else SLSQP. ``trust-constr`` works but is
            slow (10-20 s per start on a 260-unknown vertical problem, vs 0.05-0.3 s for SLSQP).
        """
        method = method.lower()
        if method == "auto":
            method = auto_method()
        if method == "ipopt":
            return self.solve_ipopt(z0)
        if method in ("slsqp", "trust-constr"):
            return self.solve_scipy(z0, method=method)
        raise ProblemError(f"method: unknown NLP method {method!r}; expected one of {NLP_METHODS} or 'auto'")

    # ------------------------------------------------------------------ CasADi + IPOPT
    def _build_ipopt(self) -> None:
        import casadi as ca

        def dm(m: sp.spmatrix):
            m = sp.csc_matrix(m)
            m.sort_indices()
            spars = ca.Sparsity(m.shape[0], m.shape[1], m.indptr.tolist(), m.indices.tolist())
            return ca.DM(spars, m.data)

        x = ca.SX.sym("z", self.n)
        f = 0.5 * ca.dot(x, ca.mtimes(dm(self.P), x))
        parts = [ca.mtimes(dm(self.A_eq), x)]
        lbg, ubg = [self.b_eq], [self.b_eq]
        if self.terms:
            sq = 0
            for E, h in self.terms:
                d = ca.mtimes(dm(E), x) - h
                sq = sq + d * d
            parts.append(sq - self.rho**2)
            lbg.append(np.zeros(len(self.rho)))
            ubg.append(np.full(len(self.rho), np.inf))
        for C, lo, hi in self.linear:
            parts.append(ca.mtimes(dm(C), x))
            lbg.append(lo)
            ubg.append(hi)
        opts = {
            "ipopt.print_level": 0,
            "print_time": False,
            "ipopt.tol": 1e-8,
            # the adaptive barrier update is 3x faster from starts that end in side-switching
            # local optima (which otherwise take thousands of iterations)
            "ipopt.mu_strategy": "adaptive",
            "ipopt.max_iter": IPOPT_MAX_ITER,
            "ipopt.sb": "yes",
        }
        solver = ca.nlpsol("avoid", "ipopt", {"x": x, "f": f, "g": ca.vertcat(*parts)}, opts)
        self._ipopt = (solver, np.concatenate(lbg), np.concatenate(ubg))

    def solve_ipopt(self, z0: np.ndarray | None = None) -> NLPSolution:
        """Solve with IPOPT from ``z0`` (default: the planned route, z = 0)."""
        if not casadi_available():
            raise ProblemError("solver: CasADi is not installed (pip install cvxavoid[bench])")
        if self._ipopt is None:
            self._build_ipopt()
        solver, lbg, ubg = self._ipopt
        z0 = np.zeros(self.n) if z0 is None else np.asarray(z0, dtype=float)
        lbx = np.where(np.isfinite(self.lbx), self.lbx, -1e20)
        ubx = np.where(np.isfinite(self.ubx), self.ubx, 1e20)
        t0 = time.perf_counter()
        out = solver(x0=z0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        wall = time.perf_counter() - t0
        stats = solver.stats()
        z = np.array(out["x"]).ravel()
        ok = bool(stats.get("success", False))
        solver_time = float(stats.get("t_proc_total", stats.get("t_wall_total", wall)))
        status = "optimal" if ok else str(stats.get("return_status"))
        return self._solution(status, z, wall, solver_time, int(stats.get("iter_count", -1)), "ipopt")

    # ------------------------------------------------------------------ scipy.optimize
    def reduced(self) -> _Reduced:
        """The null-space form ``z = Z y + zp`` (built once; needs ``blocks``)."""
        if self._reduced is None:
            if not self.blocks:
                raise ProblemError("internal: this NLP has no transcription blocks for the scipy solver")
            self._reduced = _reduction(self.A_eq, self.b_eq, self.blocks, self.n)
        return self._reduced

    def solve_scipy(
        self, z0: np.ndarray | None = None, method: str = "SLSQP", max_iter: int = 500
    ) -> NLPSolution:
        """Solve with scipy.optimize in the null space of the LG equations (module docstring).

        Parameters
        ----------
        z0 : ndarray, optional
            Initial guess (projected on the LG equations; default zero).
        method : {"SLSQP", "trust-constr"}
            scipy.optimize.minimize method.
        max_iter : int
            Iteration limit.
        """
        from scipy.optimize import LinearConstraint, NonlinearConstraint, minimize

        method_l = method.lower()
        if method_l not in ("slsqp", "trust-constr"):
            raise ProblemError(f"method: scipy NLP method must be SLSQP or trust-constr, got {method!r}")
        if not hasattr(self, "_red_cache"):
            red = self.reduced()
            Z, zp = red.Z, red.zp
            H = Z.T @ (self.P @ Z)
            g = Z.T @ (self.P @ zp)
            c0 = 0.5 * float(zp @ (self.P @ zp))
            G = [(np.asarray(E @ Z), E @ zp - h) for E, h in self.terms]
            # every linear inequality (variable bounds and rows) as lo <= L y <= hi
            L, lo, hi = [], [], []
            fin = np.flatnonzero(np.isfinite(self.lbx) | np.isfinite(self.ubx))
            if len(fin):
                L.append(Z[fin])
                lo.append(self.lbx[fin] - zp[fin])
                hi.append(self.ubx[fin] - zp[fin])
            for C, lo_c, hi_c in self.linear:
                L.append(np.asarray(C @ Z))
                Czp = C @ zp
                lo.append(lo_c - Czp)
                hi.append(hi_c - Czp)
            lin = (np.vstack(L), np.concatenate(lo), np.concatenate(hi)) if L else None
            self._red_cache = (H, g, c0, G, lin)
        H, g, c0, G, lin = self._red_cache
        red = self.reduced()
        rho2 = self.rho**2
        y0 = np.zeros(red.Z.shape[1]) if z0 is None else red.Z.T @ (np.asarray(z0, dtype=float) - red.zp)

        def f(y):
            Hy = H @ y
            return 0.5 * float(y @ Hy) + float(g @ y) + c0, Hy + g

        def keep(y):
            return sum((Gy @ y + e) ** 2 for Gy, e in G) - rho2

        def keep_jac(y):
            return sum(2.0 * (Gy @ y + e)[:, None] * Gy for Gy, e in G)

        t0 = time.perf_counter()
        if method_l == "slsqp":
            cons = []
            if len(rho2):
                cons.append({"type": "ineq", "fun": keep, "jac": keep_jac})
            if lin is not None:
                L, lo, hi = lin
                up, dn = np.isfinite(lo), np.isfinite(hi)
                A_in = np.vstack([L[up], -L[dn]])
                b_in = np.concatenate([lo[up], -hi[dn]])
                cons.append({"type": "ineq", "fun": lambda y: A_in @ y - b_in, "jac": lambda y: A_in})
            res = minimize(
                f, y0, jac=True, method="SLSQP", constraints=cons,
                options={"maxiter": max_iter, "ftol": 1e-12},
            )  # fmt: skip
        else:

            def keep_hess(y, v):
                return sum(2.0 * (Gy.T * v) @ Gy for Gy, _ in G)

            cons = []
            if len(rho2):
                cons.append(NonlinearConstraint(keep, 0.0, np.inf, jac=keep_jac, hess=keep_hess))
            if lin is not None:
                cons.append(LinearConstraint(*lin))
            res = minimize(
                f, y0, jac=True, hess=lambda y: H, method="trust-constr", constraints=cons,
                options={"maxiter": max_iter * 4, "gtol": 1e-9, "xtol": 1e-12},
            )  # fmt: skip
        wall = time.perf_counter() - t0
        z = red.Z @ res.x + red.zp
        status = "optimal" if res.success else f"failed: {res.message}"
        return self._solution(status, z, wall, wall, int(getattr(res, "nit", -1)), method_l)


# ---------------------------------------------------------------------------------------------
# One channel (one-sided planner discretization)
# ---------------------------------------------------------------------------------------------
class NLPProblem(KeepoutNLP):
    """The nonconvex NLP of one encounter on a planner's mesh and sample times.

    Parameters
    ----------
    planner : Planner
        Supplies the transcription, the sample times, the state bounds and the scaling (use it
        after :meth:`~cvxavoid.convex.planner.Planner.solve`, which may have added sample times).
    scenario : Scenario, optional
        The encounter (default: the planner's own).

    Notes
    -----
    The keep-out of keep-out window k at its samples is ``(d - m)^2 >= w^2`` with ``m`` and
    ``w`` the centre and half-width of the interval between the two one-sided (compensated)
    bounds: exactly ``d >= b+`` or ``d <= b-``.
    """

    def __init__(self, planner, scenario=None) -> None:
        from cvxavoid.encounter.analysis import analyze

        self.planner = planner
        scenario = planner.scenario if scenario is None else scenario
        self.scenario = scenario
        enc = analyze(scenario, planner.axis)
        self.keepouts = enc.keepouts
        tr, sc = planner.transcription, planner.scaling
        t = planner.disc.sample_t
        rows = sp.csr_matrix(planner.disc.sample_rows(tr))
        keep_rows, centers, radii, owner = [], [], [], []
        free = UNBOUNDED * scenario.safety_distance
        dense = planner.disc.keepout_mode == "dense"
        for k in range(len(enc.keepouts)):
            # the union of the two one-sided sets the QP uses: d >= b+ or d <= b-
            # <=> (d - m)^2 >= w^2 with m, w the centre and half-width of (b-, b+)
            b_plus = side_bounds(enc.keepouts, {k: 1}, t, free, compensate=dense)[0]
            b_minus = side_bounds(enc.keepouts, {k: -1}, t, free, compensate=dense)[1]
            idx = np.flatnonzero(b_plus > -free)
            keep_rows.append(rows[idx])
            centers.append(sc.length(0.5 * (b_plus[idx] + b_minus[idx])))
            radii.append(sc.length(0.5 * (b_plus[idx] - b_minus[idx])))
            owner.append(np.full(len(idx), k))
        self.E = sp.vstack(keep_rows).tocsr() if keep_rows else sp.csr_matrix((0, tr.n_vars))
        self.c = np.concatenate(centers) if centers else np.zeros(0)
        self.row_keepout = np.concatenate(owner) if owner else np.zeros(0, dtype=int)
        rho = np.concatenate(radii) if radii else np.zeros(0)
        lo_u, hi_u = tr.model.input_bounds
        lbx = np.full(tr.n_vars, -np.inf)
        ubx = np.full(tr.n_vars, np.inf)
        u_idx = tr.input_selector().indices
        lbx[u_idx], ubx[u_idx] = sc.input(lo_u), sc.input(hi_u)
        self._init(
            tr.cost_matrix(), sc.cost_scale, tr.A_eq, tr.b_eq, lbx, ubx, [(self.E, self.c)], rho,
            planner.state_bounds(), [(tr, 0)],
        )  # fmt: skip

    def cost(self, z: np.ndarray) -> float:
        """SI cost of a scaled solution."""
        return self.planner.scaling.unscale_cost(0.5 * float(z @ (self.P @ z)))

    def deviation_rows(self) -> tuple[np.ndarray, sp.csr_matrix]:
        """Sample times (s) and rows mapping z to the scaled deviation there."""
        disc, tr = self.planner.disc, self.planner.transcription
        return disc.sample_t, sp.csr_matrix(disc.sample_rows(tr))

    def side_signs(self, z: np.ndarray) -> list[int]:
        """Per keep-out window, +1 / -1 if the solution passes on that side at every sample, else 0."""
        d = self.E @ z - self.c
        out = []
        for k in range(len(self.keepouts)):
            dk = d[self.row_keepout == k]
            out.append(1 if np.all(dk >= 0) else (-1 if np.all(dk <= 0) else 0))
        return out


# ---------------------------------------------------------------------------------------------
# Three channels (free maneuver, SCP discretization)
# ---------------------------------------------------------------------------------------------
class FreeNLP(KeepoutNLP):
    """The free-maneuver NLP on a :class:`~cvxavoid.free.scp.FreeProblem`'s mesh and samples.

    ``z`` stacks the scaled variables of the along-track, lateral and vertical channels; the
    keep-out is ``|p(t_j) - q_i(t_j)| >= r`` at every sample time of intruder i's region (the
    samples of the SCP, without its chord conservatism). The cost is the SCP's (sum of the
    channel costs).
    """

    def __init__(self, problem) -> None:
        self.problem = problem
        trs = problem.transcriptions
        self.offsets = {}
        off = 0
        for ax in range(3):
            self.offsets[ax] = off
            off += trs[ax].n_vars
        n = off
        P = sp.block_diag(
            [problem.scalings[ax].cost_scale / problem.cost_ref * trs[ax].cost_matrix() for ax in range(3)]
        )
        A_eq = sp.block_diag([trs[ax].A_eq for ax in range(3)])
        b_eq = np.concatenate([trs[ax].b_eq for ax in range(3)])
        lbx, ubx = np.full(n, -np.inf), np.full(n, np.inf)
        for ax in range(3):
            tr = trs[ax]
            idx = tr.input_selector().indices + self.offsets[ax]
            lo_u, hi_u = tr.model.input_bounds
            lbx[idx], ubx[idx] = tr.scaling.input(lo_u), tr.scaling.input(hi_u)
        t, seg = problem.sample_t, problem.sample_seg
        sel, owner = [], []
        for i, regs in enumerate(problem.regions):
            inside = np.zeros(len(t), dtype=bool)
            for a, b in regs:
                inside |= (t >= a - 1e-12) & (t <= b + 1e-12)
            sel.append(np.flatnonzero(inside))
            owner.append(np.full(int(inside.sum()), i))
        idx = np.concatenate(sel) if sel else np.zeros(0, dtype=int)
        self.row_owner = np.concatenate(owner) if owner else np.zeros(0, dtype=int)
        self.row_t = t[idx]
        q = np.zeros((len(idx), 3))
        for i, track in enumerate(problem.tracks):
            rows_i = self.row_owner == i
            q[rows_i] = track.at(self.row_t[rows_i]) / problem.radius
        terms = []
        for ax in range(3):
            rows = trs[ax].state_rows(t[idx], segments=seg[idx])
            E = sp.hstack(
                [rows if a == ax else sp.csr_matrix((len(idx), trs[a].n_vars)) for a in range(3)]
            ).tocsr()
            terms.append((E, q[:, ax]))
        linear = []
        for ax in range(3):
            for C, lo, hi in problem.state_bounds(ax):
                blocks = [C if a == ax else sp.csr_matrix((C.shape[0], trs[a].n_vars)) for a in range(3)]
                linear.append((sp.hstack(blocks), lo, hi))
        self._init(
            P, problem.cost_ref, A_eq, b_eq, lbx, ubx, terms, np.ones(len(idx)), linear,
            [(trs[ax], self.offsets[ax]) for ax in range(3)],
        )  # fmt: skip

    def split(self, z: np.ndarray) -> dict[int, np.ndarray]:
        """Per-axis scaled solutions from the stacked ``z``."""
        trs = self.problem.transcriptions
        return {ax: z[self.offsets[ax] : self.offsets[ax] + trs[ax].n_vars] for ax in range(3)}

    def stack(self, z: dict[int, np.ndarray]) -> np.ndarray:
        """Stacked ``z`` from per-axis scaled solutions."""
        return np.concatenate([z[ax] for ax in range(3)])


# ---------------------------------------------------------------------------------------------
# Initial guesses and multi-start
# ---------------------------------------------------------------------------------------------
#: Points of the uniform grid on which an initial guess is fitted to its deviation profile.
GUESS_GRID = 1201
#: Weight of the cost in that fit (smooths the guess; scaled units).
GUESS_SMOOTHING = 1e-5


def _fit(nlp: KeepoutNLP, rows: sp.spmatrix, target: np.ndarray, reg: float = GUESS_SMOOTHING) -> np.ndarray:
    """Dynamically consistent z close to ``target`` deviations: equality-constrained LS,
    ``min |rows z - target|^2 / len + reg z'Pz  s.t.  A_eq z = b_eq``."""
    A = nlp.A_eq
    w = 1.0 / max(rows.shape[0], 1)
    H = w * sp.csr_matrix(rows.T @ rows) + reg * nlp.P + 1e-10 * sp.eye(nlp.n)
    K = sp.bmat([[H, A.T], [A, None]], format="csc")
    rhs = np.concatenate([w * (rows.T @ target), nlp.b_eq])
    sol = spla.spsolve(K, rhs)
    return np.asarray(sol[: nlp.n])


def _profile(ko, sign: int, t: np.ndarray, height: float, shift: float, stretch: float, clear: float):
    """A trapezoidal deviation profile (m) on one side of keep-out ``ko``.

    The plateau is the side's extreme keep-out bound over the window (``max (c + rho)`` on the
    + side, ``min (c - rho)`` on the - side) plus ``sign * clear``, scaled by ``height``; it
    spans the window stretched by ``stretch`` about its centre and shifted by ``shift``, with
    cosine ramps of half the window's half-length on either side.
    """
    mid, half = 0.5 * (ko.t_in + ko.t_out), max(0.5 * (ko.t_out - ko.t_in), 1e-3)
    tw = np.linspace(ko.t_in, ko.t_out, 257)
    b = ko.bound(tw, sign)
    level = height * ((b.max() if sign > 0 else b.min()) + sign * clear)
    lo, hi = mid + shift - stretch * half, mid + shift + stretch * half
    ramp = 0.5 * half
    dist = np.maximum(lo - t, 0.0) + np.maximum(t - hi, 0.0)
    return level * np.where(dist < ramp, 0.5 * (1 + np.cos(np.pi * np.minimum(dist / ramp, 1.0))), 0.0)


def initial_guesses(nlp: KeepoutNLP, count: int, seed: int = 0) -> list[tuple[str, np.ndarray]]:
    """Initial guesses for a multi-start: one on each side, then seeded random ones.

    A guess is a deviation profile fitted by equality-constrained least squares (so that it
    satisfies the LG equations and the boundary conditions; not necessarily the input limits
    or the keep-out) on a uniform grid over the horizon, built from trapezoids on one side of
    each keep-out window (:func:`_profile`). The side guesses follow one side's keep-out bound
    with 30 % of r to spare (every combination of sides of the windows if there are at most
    ``count / 2`` of them, else all on one side; for the free problem: left, right, up, down
    of every window). A random guess picks, for every window independently, a random side, a
    height factor in [0.2, 2], a time shift of up to half the window and a stretch in
    [0.5, 1.5] (for the free problem it also splits the height between the lateral and the
    vertical channel at random).

    Parameters
    ----------
    nlp : NLPProblem or FreeNLP
    count : int
        Total number of guesses (the side guesses count towards it).
    seed : int
        Seed of ``numpy.random.default_rng``.

    Returns
    -------
    list of (label, z0)
        Labels ``side:<name>`` or ``random:<k>``.
    """
    rng = np.random.default_rng(seed)
    out: list[tuple[str, np.ndarray]] = []

    def random_params(kos):
        return [
            (int(rng.choice([-1, 1])), rng.uniform(0.2, 2.0),
             rng.uniform(-0.5, 0.5) * 0.5 * (k.t_out - k.t_in), rng.uniform(0.5, 1.5))
            for k in kos
        ]  # fmt: skip

    if isinstance(nlp, NLPProblem):
        pl = nlp.planner
        T = nlp.scenario.horizon
        r = nlp.scenario.safety_distance
        t = np.linspace(0.0, T, GUESS_GRID)
        rows = pl.transcription.state_rows(t)
        kos = nlp.keepouts
        names = {1: ("left", "right"), 2: ("up", "down")}[pl.axis]

        def guess(params, clear=0.1):
            d = np.zeros(len(t))
            for ko, (sign, height, shift, stretch) in zip(kos, params, strict=True):
                d += _profile(ko, sign, t, height, shift, stretch, clear * r)
            return _fit(nlp, rows, pl.scaling.length(d))

        # every side combination if they fit in half the starts, else all-one-side
        combos = (
            list(itertools.product((1, -1), repeat=len(kos)))
            if 2 ** len(kos) <= max(count // 2, 2)
            else [(1,) * len(kos), (-1,) * len(kos)]
        )
        for combo in combos:
            if len(out) < count:
                label = ",".join(names[0] if s > 0 else names[1] for s in combo)
                out.append((f"side:{label}", guess([(s, 1.0, 0.0, 1.0) for s in combo], 0.3)))
        k = 0
        while len(out) < count:
            out.append((f"random:{k}", guess(random_params(kos))))
            k += 1
        return out
    if isinstance(nlp, FreeNLP):
        pr = nlp.problem
        r, T = pr.radius, pr.horizon
        t = np.linspace(0.0, T, GUESS_GRID)
        blocks = []
        for ax in range(3):
            rows = pr.transcriptions[ax].state_rows(t)
            blocks.append(
                sp.hstack([rows if a == ax else sp.csr_matrix((len(t), pr.transcriptions[a].n_vars))
                           for a in range(3)])
            )  # fmt: skip
        rows3 = sp.vstack(blocks).tocsr()
        kos = {ax: pr.keepouts[ax] for ax in (1, 2)}

        def guess(axis_params, clear=0.1):
            dev = np.zeros((len(t), 3))
            for ax, params in axis_params.items():
                for ko, (sign, height, shift, stretch) in zip(kos[ax], params, strict=True):
                    dev[:, ax] += _profile(ko, sign, t, height, shift, stretch, clear * r)
            return _fit(nlp, rows3, np.concatenate([dev[:, ax] / r for ax in range(3)]))

        for name, ax, sign in (("left", 1, 1), ("right", 1, -1), ("up", 2, 1), ("down", 2, -1)):
            if len(out) < count and kos[ax]:
                out.append((f"side:{name}", guess({ax: [(sign, 1.0, 0.0, 1.0)] * len(kos[ax])}, 0.3)))
        k = 0
        while len(out) < count:
            # a random mix of both channels: each window's profile scaled by a random share
            share = rng.uniform(0.0, 1.0)
            params = {}
            for ax, w in ((1, share), (2, 1.0 - share)):
                ps = random_params(kos[ax])
                params[ax] = [(s, h * w, sh, st) for s, h, sh, st in ps]
            out.append((f"random:{k}", guess(params)))
            k += 1
        return out
    raise ProblemError("nlp: initial guesses need an NLPProblem or a FreeNLP")


def multistart(
    nlp: KeepoutNLP, starts: int = 20, seed: int = 0, method: str = "auto"
) -> list[tuple[str, NLPSolution]]:
    """Solve ``nlp`` from :func:`initial_guesses` (``starts`` of them) with ``method``.

    Parameters
    ----------
    nlp : NLPProblem or FreeNLP
    starts : int
        Number of initial guesses.
    seed : int
        Seed of the random guesses.
    method : {"auto", "ipopt", "slsqp", "trust-constr"}
        Local solver (see :meth:`KeepoutNLP.solve`).

    Returns
    -------
    list of (label, NLPSolution)
        One per start, in order.
    """
    return [(label, nlp.solve(z0, method=method)) for label, z0 in initial_guesses(nlp, starts, seed)]
