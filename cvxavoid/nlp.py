"""The same discretized problem with the true (nonconvex) keep-out, for local NLP solvers.

The one-sided QP replaces ``|d - c| >= rho`` by a linear bound on one side. A general-purpose
NLP solver can instead take the nonconvex constraint ``(d_j - c_j)^2 >= rho_j^2`` at the same
sample times, on the same LG transcription (same variables, equations, input limits and
cost), and with the same between-sample compensation, so that its feasible set is exactly the
union of the QP's one-sided sets and no local optimum can be below the certified one. From a
given initial guess it converges to *a* local optimum; which one depends on the start. This
module builds that NLP from a :class:`~cvxavoid.planner.Planner` and solves it with CasADi +
IPOPT (optional dependency: ``pip install cvxavoid[bench]``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from cvxavoid.bounds import side_bounds
from cvxavoid.exceptions import ProblemError
from cvxavoid.problem import FREE

__all__ = ["NLPProblem", "NLPSolution", "casadi_available"]


def casadi_available() -> bool:
    """Whether CasADi (with its bundled IPOPT) can be imported."""
    try:
        import casadi  # noqa: F401
    except ImportError:
        return False
    return True


@dataclass(frozen=True)
class NLPSolution:
    """One local solve: status, SI cost, scaled solution, wall time and IPOPT's own time (s)."""

    status: str
    cost: float
    z: np.ndarray
    wall_time: float
    solver_time: float
    iterations: int
    feasible: bool


class NLPProblem:
    """The nonconvex NLP of one encounter on a planner's mesh and sample times.

    Parameters
    ----------
    planner : Planner
        Supplies the transcription, the sample times and the scaling.
    scenario : Scenario, optional
        The encounter (default: the planner's own).
    """

    def __init__(self, planner, scenario=None) -> None:
        from cvxavoid.planner import analyze

        self.planner = planner
        scenario = planner.scenario if scenario is None else scenario
        enc = analyze(scenario, planner.axis)
        tr, sc = planner.transcription, planner.scaling
        t = planner.disc.sample_t
        rows = sp.csr_matrix(planner.disc.sample_rows(tr))
        keep_rows, centers, radii = [], [], []
        free = FREE * scenario.safety_distance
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
        self.E = sp.vstack(keep_rows).tocsr() if keep_rows else sp.csr_matrix((0, tr.n_vars))
        self.c = np.concatenate(centers) if centers else np.zeros(0)
        self.rho = np.concatenate(radii) if radii else np.zeros(0)
        self.P = tr.cost_matrix()
        self.A_eq, self.b_eq = tr.A_eq, tr.b_eq
        lo_u, hi_u = tr.model.input_bounds
        self.lbx = np.full(tr.n_vars, -np.inf)
        self.ubx = np.full(tr.n_vars, np.inf)
        u_idx = tr.input_selector().indices
        self.lbx[u_idx], self.ubx[u_idx] = sc.input(lo_u), sc.input(hi_u)
        self.n = tr.n_vars
        self._ipopt = None

    def cost(self, z: np.ndarray) -> float:
        """SI cost of a scaled solution."""
        return self.planner.scaling.unscale_cost(0.5 * float(z @ (self.P @ z)))

    def max_violation(self, z: np.ndarray) -> float:
        """Largest violation of equalities, bounds and keep-out (scaled units)."""
        eq = np.abs(self.A_eq @ z - self.b_eq).max(initial=0.0)
        bnd = np.maximum(self.lbx - z, z - self.ubx).max(initial=0.0)
        d = self.E @ z - self.c
        keep = np.maximum(self.rho - np.abs(d), 0.0).max(initial=0.0)
        return float(max(eq, bnd, keep))

    # ------------------------------------------------------------------ CasADi + IPOPT
    def _build_ipopt(self):
        import casadi as ca

        def dm(m: sp.spmatrix):
            m = sp.csc_matrix(m)
            m.sort_indices()
            spars = ca.Sparsity(m.shape[0], m.shape[1], m.indptr.tolist(), m.indices.tolist())
            return ca.DM(spars, m.data)

        x = ca.SX.sym("z", self.n)
        f = 0.5 * ca.dot(x, ca.mtimes(dm(self.P), x))
        d = ca.mtimes(dm(self.E), x) - self.c
        g = ca.vertcat(ca.mtimes(dm(self.A_eq), x), d * d - self.rho**2)
        opts = {
            "ipopt.print_level": 0,
            "print_time": False,
            "ipopt.tol": 1e-8,
            "ipopt.max_iter": 3000,
            "ipopt.sb": "yes",
        }
        solver = ca.nlpsol("avoid", "ipopt", {"x": x, "f": f, "g": g}, opts)
        m_eq, m_k = self.A_eq.shape[0], len(self.c)
        lbg = np.concatenate([self.b_eq, np.zeros(m_k)])
        ubg = np.concatenate([self.b_eq, np.full(m_k, np.inf)])
        self._ipopt = (solver, lbg, ubg, m_eq)

    def solve_ipopt(self, z0: np.ndarray | None = None) -> NLPSolution:
        """Solve with IPOPT from ``z0`` (default: the planned route, z = 0)."""
        if not casadi_available():
            raise ProblemError("solver: CasADi is not installed (pip install cvxavoid[bench])")
        if self._ipopt is None:
            self._build_ipopt()
        solver, lbg, ubg, _ = self._ipopt
        z0 = np.zeros(self.n) if z0 is None else np.asarray(z0, dtype=float)
        lbx = np.where(np.isfinite(self.lbx), self.lbx, -1e20)
        ubx = np.where(np.isfinite(self.ubx), self.ubx, 1e20)
        t0 = time.perf_counter()
        out = solver(x0=z0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        wall = time.perf_counter() - t0
        stats = solver.stats()
        z = np.array(out["x"]).ravel()
        ok = bool(stats.get("success", False))
        viol = self.max_violation(z)
        solver_time = float(stats.get("t_proc_total", stats.get("t_wall_total", wall)))
        return NLPSolution(
            "optimal" if ok else str(stats.get("return_status")),
            self.cost(z),
            z,
            wall,
            solver_time,
            int(stats.get("iter_count", -1)),
            viol < 1e-6,
        )
