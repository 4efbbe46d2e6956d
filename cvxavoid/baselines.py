"""Baselines a user would pick instead of the planner, at equal accuracy and safety (issue 15).

``python -m benchmarks.run baselines`` (:func:`main`) measures, side by side in one run, the
whole :meth:`cvxavoid.convex.planner.Planner.solve` call (certified side search + independent
verification + result; fast and plain path) against what a practitioner would write on an
*exact zero-order-hold grid* of ``N`` uniform steps over the horizon:

``ipopt``
    CasADi + IPOPT on the ZOH grid with the nonconvex keep-out ``|p - p_int|^2 >= r^2`` at
    every grid time, started from the planned route (one NLP, built once per grid with the
    intruder geometry as parameters, one IPOPT call per encounter).
``cvxpy-clarabel``, ``cvxpy-osqp``
    The same half-plane QP as the planner's on the ZOH grid in CVXPY, parametrized (the keep-out
    bounds are :class:`cvxpy.Parameter`\\ s, canonicalized once), re-solved per encounter for
    every passing side, minimum over the sides; solver defaults as CVXPY sets them.
``piqp``
    The same QP through PIQP's own sparse API (a proximal interior-point solver written for
    MPC-type QPs; one thread, like every method here): the keep-out bounds are box bounds on
    the deviation variables, updated in place per side; the strongest installable peer found
    here (see :data:`PEERS_TRIED`).
``piqp-graded``
    PIQP on a graded ZOH grid (:func:`graded_grid`: fine steps over the base encounter's
    keep-out windows and a margin, growing steps outside), searched over the fine step
    (:data:`DT_FINE`) instead of ``N``: what a careful practitioner would do.

Every baseline shares one discretization, :class:`ZOHGrid`, which builds nothing of its own:
the channel model, the exact ZOH step and the Van Loan cost (the running cost integrated exactly
over each hold interval), the scaling and the sparse QP matrices come from
:mod:`cvxavoid.evidence.reference` (its public ``ZOHTranscription`` on a uniform grid), so the fine-grid
reference stays the one implementation of that machinery and stays independent of the planner.

Accuracy and safety, per baseline and grid: (a) cost within :data:`COST_RTOL` (0.5 %) of the
continuous optimum, taken as :func:`cvxavoid.evidence.reference.reference_solve` of the same
encounter (its fine grid is within ~1e-6 of the continuous optimum); (b) the continuous-time
separation at least ``r (1 - SEPARATION_RTOL)``, measured *between* the steps on the exact ZOH
response: the deviation is a polynomial of degree ``n`` on each hold interval (the channel
matrix is nilpotent), so the squared distance to each intruder is a polynomial of degree ``2n``
per step whose minimum is found from the real roots of its derivative
(:meth:`ZOHGrid.min_separation`). Each baseline is reported at the coarsest ``N`` found by
:func:`coarsest_passing` at which every encounter solved and met (a) and (b): the levels of
:data:`N_STEPS` coarsest first up to the first that qualifies (doubled beyond the end while none
does), then bisection (geometric midpoints) between the last failing and the first passing ``N``
until they are within :data:`REFINE_RTOL` (10 %) of each other, so the ``N`` reported is at most
10 % above the coarsest qualifying one (if qualifying is monotone in ``N`` between them); the
same rule for every baseline, ``piqp-graded``'s fine step included.

The library's query path: on the encounters of :data:`LIBRARY_SCENARIOS` (in the domain of the
``simulation2`` preset library, :func:`library_scenario`; perturbed in position only) the whole
:meth:`cvxavoid.library.Library.query` call is timed beside the planners and the baselines, and
its accuracy is measured by :func:`library_plan_check` (exact cost and continuous-time
separation of the returned plan), not taken from the query.

Timings are wall-clock times of the call a user makes per encounter: for the baselines the
keep-out geometry, every side's solve and the choice of the best; for the planner the wall time
around the whole ``Planner.solve``, split into the exclusive parts of
:data:`cvxavoid.bench.CALL_PARTS` by :func:`cvxavoid.bench.call_parts` (``solver_time``: the
solver's own time summed over every QP of the call, the resolve check's relaxation QP included;
``search_solver_time``: the result's ``timings["solver"]``, the side search's QPs only); for the
library the wall time around ``Library.query``. The fraction outside the solver is
:func:`cvxavoid.bench.outside_solver_fraction` per call (each solver call's report clipped to
the wall time around it), median over the encounters, for the planners and the baselines alike.
Every method makes ``passes`` (default 3) passes over the encounters in order, so a warm start
comes from an earlier encounter as in use (the fast planner's from each side pattern's first
solve, the base encounter's), never from the same one; each encounter's time is its fastest pass (the
machine is shared), its answer the first pass's (one pass for a method slower than
:data:`ONE_PASS_S`). Medians and p10 / p90 over the encounters; failures (no optimal answer)
are counted and disqualify a grid (a baseline's first pass stops at :data:`STOP_FAILURES`). For IPOPT, worse
local optima (cost above the certified optimum of the same grid, every side's QP solved by
PIQP, by more than :data:`WORSE_RTOL`) and costs below it (more than :data:`BELOW_RTOL`) are
counted; its (a) + (b) verdict is taken over the other encounters (a worse local optimum is
not a resolution error), with the accuracy over all encounters kept beside it.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import statistics
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from cvxavoid.bench import CALL_PARTS, call_parts, machine, outside_solver_fraction, perturbed_encounters
from cvxavoid.evidence.reference import (
    DEFAULT_MARGIN,
    ZOHTranscription,
    channel_model,
    deviation_direction,
    keepout_bounds,
    keepout_window,
    reference_grid,
    reference_solve,
    relative_track,
)
from cvxavoid.files import atomic_write
from cvxavoid.jsonable import jsonable
from cvxavoid.scenario import Scenario, load_scenario

__all__ = [
    "BASELINES",
    "BELOW_RTOL",
    "COST_RTOL",
    "CvxpyQP",
    "IpoptNLP",
    "LIBRARY_PASS_GAP_S",
    "LIBRARY_SCENARIOS",
    "MAX_STEPS",
    "ONE_PASS_S",
    "PiqpQP",
    "DT_FINE",
    "N_STEPS",
    "Outcome",
    "PEERS_TRIED",
    "SCENARIOS",
    "SEPARATION_RTOL",
    "STOP_FAILURES",
    "WORSE_RTOL",
    "ZOHGrid",
    "EXTENSIONS",
    "GRADED_DT_MAX",
    "REFINE_RTOL",
    "build_baseline",
    "coarsest_passing",
    "graded_grid",
    "library_comparisons",
    "library_plan_check",
    "library_scenario",
    "main",
    "render_markdown",
    "run",
    "summary_rows",
    "targets",
    "TARGETS",
    "OUTSIDE_TARGET",
    "write_outputs",
]

#: (a) largest relative cost error to the continuous optimum (fine-grid reference).
COST_RTOL = 5e-3
#: (b) the continuous-time separation must be at least ``r (1 - SEPARATION_RTOL)``.
SEPARATION_RTOL = 1e-4
#: Uniform step counts searched, coarsest first (doubled beyond the last if none qualifies).
N_STEPS = (50, 100, 200, 400, 800)
#: A method whose first pass over the encounters has a median call above this (s) makes no
#: further passes (the load's noise is small against it).
ONE_PASS_S = 0.25
#: Pause (s) between the library query's passes over the encounters: a pass takes ~1-5 ms, so
#: back to back the passes share one short disturbance of a shared machine (in one run every
#: pass on simulation1-vertical was 3.4x slow). The fast planner's passes (25-40 ms) have no
#: pause: they could share one too (not changed, since that needs a new baselines run).
LIBRARY_PASS_GAP_S = 0.5
#: A baseline's first pass over the encounters stops at this many failed answers (the resolution
#: is disqualified by one; OSQP at its CVXPY defaults fails at 1-4 s a call).
STOP_FAILURES = 3
#: Largest step count tried when extending :data:`N_STEPS`.
MAX_STEPS = 3200
#: The search over a grid's resolution (:func:`coarsest_passing`) refines between the last
#: failing and the first passing level until the passing one is within this factor (1 + it)
#: of the failing one.
REFINE_RTOL = 0.1
#: Times the level list is extended (doubled finer while none qualifies; halved coarser while
#: the coarsest qualifies).
EXTENSIONS = 3
#: The bundled scenarios of the comparison.
SCENARIOS = ("simulation1", "near_head_on", "vertical_crossing")
#: The encounters of the library's table (:func:`library_scenario`), in the ``simulation2``
#: preset's domain.
LIBRARY_SCENARIOS = ("simulation1-vertical", "library-v4", "library-v7")
#: The baselines, in the order they run (``piqp-graded``: PIQP on :func:`graded_grid`).
BASELINES = ("ipopt", "cvxpy-clarabel", "cvxpy-osqp", "piqp", "piqp-graded")
#: Fine steps (s) searched for ``piqp-graded``, coarsest first (halved beyond the last if none
#: qualifies).
DT_FINE = (0.4, 0.2, 0.1, 0.05, 0.025)
#: An NLP cost above the certified same-grid optimum by more than this is a worse local optimum.
WORSE_RTOL = 1e-4
#: An NLP cost below the certified same-grid optimum by more than this is flagged (IPOPT's
#: constraint tolerance lets it undercut slightly).
BELOW_RTOL = 1e-5
#: Finite stand-in (scaled units, multiples of r) for an absent bound in the CVXPY parameters.
_BIG = 1e3
#: Peers considered for the "stronger peer" slot and what became of them.
PEERS_TRIED = {
    "piqp": "pip wheel (0.7.0); sparse proximal interior point; used",
    "hpipm": "CasADi 3.8's conic plugin on the stage-ordered ZOH QP (Riccati interior point, the "
             "acados QP solver); tried: 17-25 ms per side on vertical_crossing at N = 800 against "
             "PIQP's 15-19 ms for both sides, and max iterations on Simulation I at N = 1600 (mode "
             "speed; robust failed too); not stronger, not kept",
    "daqp": "pip wheel (0.11.0); dense dual active set on the QP condensed onto the inputs; tried on "
            "vertical_crossing's graded grid (311 steps): 19-44 ms per encounter cold against PIQP's "
            "2.5-7 ms (same costs to 1e-8); not stronger, not kept",
    "acados": "no official PyPI wheel (a third-party repackaging, comma-deps-acados, is); not tried",
    "proxsuite, qpax, cvxpygen, tinympc": "on PyPI, not installed here; not tried",
}


# --------------------------------------------------------------------------------------------
# The shared exact-ZOH discretization
# --------------------------------------------------------------------------------------------
class ZOHGrid:
    """One maneuver channel on zero-order-hold steps over ``[0, T]``: ``n_steps`` uniform ones,
    or the grid ``t``.

    The QP data (exact ZOH dynamics, Van Loan cost, scaling) are
    :mod:`cvxavoid.evidence.reference`'s, on a uniform grid. The stacked scaled variable is
    ``z = [x_0, ..., x_N, u_0, ..., u_{N-1}]`` (states of ``n`` entries, deviation first).

    Parameters
    ----------
    scenario : Scenario
        Fixes vehicle, limits, weights, maneuver (``'lateral'`` or ``'vertical'``), horizon and
        safety distance; any encounter with the same values can be solved on the grid.
    n_steps : int, optional
        Number of uniform hold intervals ``N``.
    t : numpy.ndarray, optional
        Grid times instead (increasing, from 0 to T), e.g. :func:`graded_grid`.
    """

    def __init__(
        self, scenario: Scenario, n_steps: int | None = None, *, t: np.ndarray | None = None
    ) -> None:
        if t is None:
            if n_steps is None or int(n_steps) < 2:
                raise ValueError(f"n_steps: must be at least 2, got {n_steps}")
            t = np.linspace(0.0, float(scenario.horizon), int(n_steps) + 1)
        t = np.asarray(t, dtype=float)
        if t.ndim != 1 or t.size < 3 or np.any(np.diff(t) <= 0.0):
            raise ValueError("t: must be increasing with at least 2 steps")
        self.scenario = scenario
        self.n_steps = t.size - 1
        self.t = t
        self.qp = ZOHTranscription(scenario, self.t)
        self.n, self.nx, self.nz = self.qp.n, self.qp.nx, self.qp.nz
        self.radius = float(scenario.safety_distance)
        self.direction = deviation_direction(scenario)
        a_mat, b_mat, self.input_bounds = channel_model(scenario)
        self._deviation_basis(a_mat, b_mat)

    # ---------------------------------------------------------------- model between steps
    def _deviation_basis(self, a_mat: np.ndarray, b_mat: np.ndarray) -> None:
        """Coefficients of the deviation polynomial on a hold interval.

        For a nilpotent ``A`` (``A^n = 0``: the chains of integrators of eq. (1)),
        ``d(t_k + s) = sum_m s^m / m! (A^m x_k)_0 + u_k sum_m s^(m+1) / (m+1)! (A^m B)_0``,
        exactly, for ``m < n``.
        """
        n = a_mat.shape[0]
        if np.any(np.linalg.matrix_power(a_mat, n)):
            raise ValueError("scenario: the channel matrix is not nilpotent; no polynomial ZOH response")
        self._x_coef = np.zeros((n, n + 1))  # d-coefficient of s^m from state entry j: [j, m]
        self._u_coef = np.zeros(n + 1)
        power = np.eye(n)
        for m in range(n):
            self._x_coef[:, m] = power[0, :] / math.factorial(m)
            self._u_coef[m + 1] = float((power @ b_mat)[0, 0]) / math.factorial(m + 1)
            power = power @ a_mat

    def unpack(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """States ``(N + 1, n)`` and inputs ``(N,)`` in SI units from a scaled ``z``."""
        x = z[: self.nx].reshape(self.n_steps + 1, self.n) * self.qp.s[None, :]
        return x, z[self.nx :] * self.qp.u_scale

    def cost(self, z: np.ndarray) -> float:
        """Exact cost (SI) of the ZOH control in ``z``: the continuous cost of that input."""
        return self.qp.cost(z)

    def deviation_polynomials(self, z: np.ndarray) -> np.ndarray:
        """Per step ``k`` the coefficients (ascending powers of ``s = t - t_k``) of ``d``, ``(N, n + 1)``."""
        x, u = self.unpack(z)
        return x[:-1] @ self._x_coef + u[:, None] * self._u_coef[None, :]

    def min_separation(self, encounter: Scenario, z: np.ndarray) -> tuple[float, float]:
        """Smallest distance (m) to any intruder over continuous time, and when (s).

        Exact for the ZOH response: per step and intruder the squared distance
        ``|q(t) - d(t) e|^2`` is a polynomial in ``s`` (``q``: intruder minus planned route);
        it is sampled on 9 points per step, and on every step whose samples come within 5 % of
        ``r^2`` (or holds the smallest sample) it is minimized exactly from the real roots of
        its derivative.
        """
        dev = self.deviation_polynomials(z)
        h = np.diff(self.t)
        t0 = self.t[:-1]
        e = self.direction
        best, when = math.inf, math.nan
        s_samples = np.linspace(0.0, 1.0, 9)[None, :] * h[:, None]
        for i in range(len(encounter.intruders)):
            q0, w = relative_track(encounter, i)
            qk = q0[None, :] + t0[:, None] * w[None, :]
            # |q|^2 = |qk|^2 + 2 (qk.w) s + |w|^2 s^2 ;  q.e = qk.e + (w.e) s
            qq = np.stack([np.einsum("ij,ij->i", qk, qk), 2.0 * qk @ w, np.full(len(h), w @ w)], axis=1)
            qe = np.stack([qk @ e, np.full(len(h), w @ e)], axis=1)
            f = _padd(_padd(qq, -2.0 * _pmul(dev, qe)), _pmul(dev, dev))
            samples = _peval(f, s_samples)
            kmin = samples.min(axis=1)
            near = np.flatnonzero(kmin <= 1.05 * self.radius**2)
            near = np.union1d(near, [int(np.argmin(kmin))])
            for k in near:
                coef = f[k]
                # every value taken is one of f on [0, h]: real parts of complex roots are
                # harmless extra samples, and no real critical point is missed
                crit = np.roots(np.polynomial.polynomial.polyder(coef)[::-1]).real
                cand = np.concatenate([s_samples[k], crit[(crit > 0.0) & (crit < h[k])]])
                vals = np.polynomial.polynomial.polyval(cand, coef)
                j = int(np.argmin(vals))
                if vals[j] < best:
                    best, when = float(vals[j]), float(t0[k] + cand[j])
        return math.sqrt(max(best, 0.0)), when

    # ---------------------------------------------------------------- keep-out data
    def conflicts(self, encounter: Scenario) -> list[int]:
        """Intruders whose keep-out window in ``[0, T]`` is not empty."""
        return [i for i in range(len(encounter.intruders)) if keepout_window(encounter, i) is not None]

    def side_bounds(self, encounter: Scenario, signs: dict[int, int]) -> tuple[np.ndarray, np.ndarray]:
        """Scaled deviation bounds at the grid times for passing sides ``signs``
        (intruder -> +1 left/up, -1 right/down); ``-inf`` / ``inf`` where no bound applies."""
        lower = np.full(self.n_steps + 1, -np.inf)
        upper = np.full(self.n_steps + 1, np.inf)
        for i, sign in signs.items():
            active, lo, hi = keepout_bounds(encounter, i, self.t)
            if sign > 0:
                lower[active] = np.maximum(lower[active], lo[active])
            else:
                upper[active] = np.minimum(upper[active], hi[active])
        return lower / self.qp.s[0], upper / self.qp.s[0]

    def geometry(self, encounter: Scenario) -> tuple[np.ndarray, np.ndarray]:
        """Per intruder, at the grid times, the centre ``c = q . e`` and the squared distance
        ``s2 = |q|^2 - c^2`` perpendicular to ``e``, both scaled by ``r`` (``c / r``,
        ``s2 / r^2``), shapes ``(n_intruders, N + 1)``."""
        cs, s2s = [], []
        for i in range(len(encounter.intruders)):
            q0, w = relative_track(encounter, i)
            q = q0[None, :] + self.t[:, None] * w[None, :]
            c = q @ self.direction
            cs.append(c / self.radius)
            s2s.append((np.einsum("ij,ij->i", q, q) - c * c) / self.radius**2)
        return np.array(cs), np.array(s2s)

    def combinations(self, encounter: Scenario) -> list[dict[int, int]]:
        """Every passing-side assignment of the intruders in conflict (``2^k``)."""
        conf = self.conflicts(encounter)
        return [dict(zip(conf, signs, strict=True)) for signs in itertools.product((1, -1), repeat=len(conf))]


#: Coarsest fine step (s) of ``piqp-graded``'s search: the graded grid's steps grow to 0.5 s.
GRADED_DT_MAX = 0.5


def _dt_of(level: float) -> float:
    """``piqp-graded``'s fine step (s) for the search level ``1 / dt``, to 3 significant digits."""
    return float(f"{1.0 / level:.3g}")


def graded_grid(scenario: Scenario, dt_fine: float) -> np.ndarray:
    """A nonuniform grid a careful practitioner would use: steps of ``dt_fine`` over the keep-out
    windows of ``scenario`` widened by the reference's default margin (4 s lateral, 8 s
    vertical: wide enough for the perturbed encounters), growing by 10 % per step up to 0.5 s
    outside (:func:`cvxavoid.evidence.reference.reference_grid`)."""
    windows = [w for w in (keepout_window(scenario, i) for i in range(len(scenario.intruders))) if w]
    return reference_grid(float(scenario.horizon), windows, float(dt_fine), DEFAULT_MARGIN[scenario.maneuver])


def _pmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise product of polynomials (ascending coefficients), ``(K, p) x (K, q) -> (K, p + q - 1)``."""
    out = np.zeros((a.shape[0], a.shape[1] + b.shape[1] - 1))
    for j in range(b.shape[1]):
        out[:, j : j + a.shape[1]] += a * b[:, j : j + 1]
    return out


def _padd(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise sum of polynomials of possibly different degrees."""
    out = np.zeros((a.shape[0], max(a.shape[1], b.shape[1])))
    out[:, : a.shape[1]] += a
    out[:, : b.shape[1]] += b
    return out


def _peval(coef: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Row-wise Horner evaluation: ``coef (K, p)`` at ``s (K, M)``."""
    out = np.zeros_like(s)
    for j in range(coef.shape[1] - 1, -1, -1):
        out = out * s + coef[:, j : j + 1]
    return out


# --------------------------------------------------------------------------------------------
# Baselines
# --------------------------------------------------------------------------------------------
@dataclass
class Outcome:
    """One baseline's answer for one encounter.

    Attributes
    ----------
    status : str
        ``'optimal'`` (every side solved or was proved infeasible, best side returned; for IPOPT:
        IPOPT reported success), ``'infeasible'`` or a failure (the solver's status).
    cost : float
        Exact ZOH cost (SI) of the answer, ``nan`` without one.
    z : numpy.ndarray or None
        The scaled solution.
    signs : dict
        Intruder -> passing side sign of the answer (+1 left/up, -1 right/down).
    wall : float
        Wall-clock time (s) of the whole call (geometry, every side, choice).
    solver_time : float
        The solver's own reported time (s), summed over the sides, each side's clipped to the
        wall time around that side's solver call (as :func:`cvxavoid.bench.call_parts` does).
    solves : int
        Solver calls.
    """

    status: str
    cost: float
    z: np.ndarray | None
    signs: dict
    wall: float
    solver_time: float
    solves: int


class _Baseline:
    """Built once per grid (outside the timing); :meth:`solve` plans one encounter."""

    name = ""

    def __init__(self, grid: ZOHGrid) -> None:
        self.grid = grid

    def solve(self, encounter: Scenario) -> Outcome:  # pragma: no cover - interface
        raise NotImplementedError


class _SideQP(_Baseline):
    """A convex QP per passing side, minimum over the sides (``_solve_side`` per subclass)."""

    def solve(self, encounter: Scenario) -> Outcome:
        t0 = time.perf_counter()
        best: tuple[float, np.ndarray, dict] | None = None
        failed, own, solves = [], 0.0, 0
        for signs in self.grid.combinations(encounter):
            lo, hi = self.grid.side_bounds(encounter, signs)
            t_side = time.perf_counter()
            status, z, t_own = self._solve_side(lo, hi)
            own += min(t_own, time.perf_counter() - t_side)
            solves += 1
            if status == "optimal":
                cost = self.grid.cost(z)
                if best is None or cost < best[0]:
                    best = (cost, z, signs)
            elif status != "infeasible":
                failed.append(status)
        wall = time.perf_counter() - t0
        if failed:
            status = "failed: " + ", ".join(sorted(set(failed)))
        else:
            status = "optimal" if best is not None else "infeasible"
        if best is None:
            return Outcome(status, math.nan, None, {}, wall, own, solves)
        return Outcome(status, best[0], best[1], best[2], wall, own, solves)

    def _solve_side(self, lower: np.ndarray, upper: np.ndarray) -> tuple[str, np.ndarray | None, float]:
        raise NotImplementedError  # pragma: no cover - interface


class CvxpyQP(_SideQP):
    """Parametrized CVXPY QP on the ZOH grid: keep-out bounds are Parameters (DPP), the problem
    is canonicalized once and re-solved per side with the solver's CVXPY defaults."""

    def __init__(self, grid: ZOHGrid, solver: str) -> None:
        import cvxpy as cp

        super().__init__(grid)
        self.solver = solver
        self.name = f"cvxpy-{solver.lower()}"
        qp = grid.qp
        n, nx = grid.n, grid.nx
        z = cp.Variable(grid.nz)
        self._lo = cp.Parameter(grid.n_steps + 1)
        self._hi = cp.Parameter(grid.n_steps + 1)
        d = z[0:nx:n]
        lo_u, hi_u = qp.bounds
        cons = [qp.a_eq @ z == 0, d >= self._lo, d <= self._hi]
        if math.isfinite(lo_u):
            cons.append(z[nx:] >= lo_u / qp.u_scale)
        if math.isfinite(hi_u):
            cons.append(z[nx:] <= hi_u / qp.u_scale)
        self._z = z
        self.problem = cp.Problem(cp.Minimize(0.5 * cp.quad_form(z, qp.p_mat, assume_PSD=True)), cons)
        self._cp = cp

    def _solve_side(self, lower: np.ndarray, upper: np.ndarray) -> tuple[str, np.ndarray | None, float]:
        cp = self._cp
        self._lo.value = np.maximum(lower, -_BIG)
        self._hi.value = np.minimum(upper, _BIG)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                self.problem.solve(solver=self.solver)
        except cp.error.SolverError as exc:
            return f"solver error ({str(exc)[:40]})", None, 0.0
        own = self.problem.solver_stats.solve_time or 0.0
        status = self.problem.status
        if status == cp.OPTIMAL and self._z.value is not None:
            return "optimal", np.asarray(self._z.value, dtype=float), own
        return ("infeasible" if status == cp.INFEASIBLE else str(status)), None, own


class PiqpQP(_SideQP):
    """The ZOH QP through PIQP's sparse API: set up once; per side only the box bounds of the
    deviation variables change (``update``), with PIQP's default tolerances."""

    name = "piqp"

    def __init__(self, grid: ZOHGrid) -> None:
        import piqp

        super().__init__(grid)
        qp = grid.qp
        self._piqp = piqp
        self._xl = np.full(grid.nz, -np.inf)
        self._xu = np.full(grid.nz, np.inf)
        lo_u, hi_u = qp.bounds
        self._xl[grid.nx :] = lo_u / qp.u_scale
        self._xu[grid.nx :] = hi_u / qp.u_scale
        self._d = np.arange(0, grid.nx, grid.n)
        self.solver = piqp.SparseSolver()
        self.solver.settings.compute_timings = True
        self.solver.settings.num_threads = 1  # like every other method here: one core
        a_eq = qp.a_eq.tocsc()
        self.solver.setup(qp.p_mat.tocsc(), np.zeros(grid.nz), a_eq, np.zeros(a_eq.shape[0]),
                          None, None, None, self._xl, self._xu)

    def _solve_side(self, lower: np.ndarray, upper: np.ndarray) -> tuple[str, np.ndarray | None, float]:
        xl, xu = self._xl.copy(), self._xu.copy()
        xl[self._d], xu[self._d] = lower, upper
        self.solver.update(x_l=xl, x_u=xu)
        status = self.solver.solve()
        own = float(self.solver.result.info.run_time)
        if status == self._piqp.PIQP_SOLVED:
            return "optimal", np.array(self.solver.result.x, dtype=float), own
        if status == self._piqp.PIQP_PRIMAL_INFEASIBLE:
            return "infeasible", None, own
        return str(status).split(".")[-1], None, own


class IpoptNLP(_Baseline):
    """CasADi + IPOPT on the ZOH grid with the nonconvex keep-out at every grid time.

    ``(d_k - c_k)^2 + s2_k >= 1`` (scaled by ``r``) per intruder and step, i.e.
    ``|p(t_k) - p_int(t_k)|^2 >= r^2``; the geometry ``c, s2`` enters as NLP parameters, so
    the solver is built once per grid and called per encounter from the planned route
    (``z = 0``) with IPOPT's defaults.
    """

    name = "ipopt"

    def __init__(self, grid: ZOHGrid, n_intruders: int) -> None:
        import casadi as ca

        super().__init__(grid)
        qp = grid.qp
        nz, n, k1 = grid.nz, grid.n, grid.n_steps + 1
        self.n_intruders = n_intruders
        z = ca.SX.sym("z", nz)
        p = ca.SX.sym("p", 2 * n_intruders * k1)
        p_mat = qp.p_mat.tocoo()
        a_eq = qp.a_eq.tocoo()
        p_dm = ca.DM(ca.Sparsity.triplet(nz, nz, p_mat.row.tolist(), p_mat.col.tolist()), p_mat.data)
        a_dm = ca.DM(ca.Sparsity.triplet(a_eq.shape[0], nz, a_eq.row.tolist(), a_eq.col.tolist()), a_eq.data)
        d = z[0 : grid.nx : n]
        g = [ca.mtimes(a_dm, z)]
        for i in range(n_intruders):
            c = p[2 * i * k1 : (2 * i + 1) * k1]
            s2 = p[(2 * i + 1) * k1 : (2 * i + 2) * k1]
            g.append((d - c) ** 2 + s2)
        nlp = {"x": z, "p": p, "f": 0.5 * ca.dot(z, ca.mtimes(p_dm, z)), "g": ca.vertcat(*g)}
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes"}
        self.solver = ca.nlpsol("zoh", "ipopt", nlp, opts)
        n_eq = a_eq.shape[0]
        self._lbg = np.concatenate([np.zeros(n_eq), np.ones(n_intruders * k1)])
        self._ubg = np.concatenate([np.zeros(n_eq), np.full(n_intruders * k1, np.inf)])
        self._lbx = np.full(nz, -np.inf)
        self._ubx = np.full(nz, np.inf)
        lo_u, hi_u = qp.bounds
        self._lbx[grid.nx :] = lo_u / qp.u_scale
        self._ubx[grid.nx :] = hi_u / qp.u_scale

    def solve(self, encounter: Scenario) -> Outcome:
        t0 = time.perf_counter()
        c, s2 = self.grid.geometry(encounter)
        p = np.concatenate([np.concatenate([c[i], s2[i]]) for i in range(self.n_intruders)])
        t_call = time.perf_counter()
        sol = self.solver(x0=np.zeros(self.grid.nz), p=p, lbx=self._lbx, ubx=self._ubx,
                          lbg=self._lbg, ubg=self._ubg)
        own = time.perf_counter() - t_call  # CasADi reports no total: the nlpsol call's wall time
        stats = self.solver.stats()
        z = np.asarray(sol["x"], dtype=float).ravel()
        wall = time.perf_counter() - t0
        if not stats.get("success", False):
            return Outcome(str(stats.get("return_status")), math.nan, None, {}, wall, own, 1)
        d = z[0 : self.grid.nx : self.grid.n]
        signs = {}
        for i in self.grid.conflicts(encounter):
            k = int(np.argmin(s2[i]))
            signs[i] = 1 if d[k] >= c[i][k] else -1
        return Outcome("optimal", self.grid.cost(z), z, signs, wall, own, 1)


def build_baseline(name: str, grid: ZOHGrid, n_intruders: int) -> _Baseline:
    """A baseline of :data:`BASELINES` on ``grid`` (for encounters with ``n_intruders``)."""
    if name == "ipopt":
        return IpoptNLP(grid, n_intruders)
    if name == "cvxpy-clarabel":
        return CvxpyQP(grid, "CLARABEL")
    if name == "cvxpy-osqp":
        return CvxpyQP(grid, "OSQP")
    if name in ("piqp", "piqp-graded"):
        return PiqpQP(grid)
    raise ValueError(f"baseline: unknown baseline {name!r}; expected one of {BASELINES}")


# --------------------------------------------------------------------------------------------
# The search over a grid's resolution
# --------------------------------------------------------------------------------------------
def coarsest_passing(
    test: Callable[[float], bool | None],
    levels: Sequence[float],
    *,
    rtol: float = REFINE_RTOL,
    extend: int = 0,
    largest: float = math.inf,
    smallest: float = 2.0,
    snap: Callable[[float], float] = round,
) -> dict:
    """The coarsest level at which ``test`` passes, to within a factor ``1 + rtol``.

    Levels measure fineness (larger is finer: a step count ``N``, or ``1 / dt_fine``). The rule:

    1. ``levels`` are tried coarsest first up to the first that passes; while none does, the
       list is extended by doubling the finest (at most ``extend`` times, up to ``largest``).
       A level whose ``test`` is ``None`` (failed and too slow to go finer) ends the search
       without a passing level.
    2. If the coarsest level tried passes, halve it (at most ``extend`` times, down to
       ``smallest``) until one fails.
    3. Bisect between the finest failing level ``lo`` and the coarsest passing ``hi``: try
       ``snap(sqrt(lo * hi))`` and keep the half that brackets the change, until
       ``hi <= (1 + rtol) lo`` (or no level is left between them).

    If passing is monotone in the level between ``lo`` and ``hi``, the level returned is at
    most ``1 + rtol`` times the coarsest passing one; every level returned did pass.

    Parameters
    ----------
    test : callable
        ``level -> True`` (passes), ``False`` (fails) or ``None`` (fails; do not go finer).
    levels : sequence of float
        Initial levels, in any order (sorted coarsest first here).
    rtol : float
        Bracket of the refinement.
    extend : int
        How many times the list may be extended (finer, or coarser in step 2).
    largest, smallest : float
        Bounds of the extended levels.
    snap : callable
        Rounds a midpoint to a level (``round`` for step counts).

    Returns
    -------
    dict
        ``chosen`` (coarsest passing level found, or ``None``), ``failing`` (finest failing
        level below it, ``None`` if there is none), ``ratio`` (``chosen / failing``) and
        ``tried`` (``[level, verdict]`` in the order tried).
    """
    if not levels:
        raise ValueError("levels: must not be empty")
    if not rtol > 0.0:
        raise ValueError(f"rtol: must be positive, got {rtol}")
    tried: list[list] = []

    def run(level: float) -> bool | None:
        verdict = test(level)
        tried.append([level, verdict])
        return verdict

    todo = sorted(set(levels))
    lo = hi = None
    extensions = 0
    while todo:
        level = todo.pop(0)
        verdict = run(level)
        if verdict:
            hi = level
            break
        if verdict is None:
            break
        lo = level
        if not todo and extensions < extend and 2 * level <= largest:
            todo.append(snap(2 * level))
            extensions += 1
    if hi is not None and lo is None:
        extensions = 0
        while extensions < extend and hi / 2 >= smallest:
            level = snap(hi / 2)
            extensions += 1
            if run(level):
                hi = level
            else:
                lo = level
                break
    while hi is not None and lo is not None and hi > (1.0 + rtol) * lo:
        mid = snap(math.sqrt(lo * hi))
        if not lo < mid < hi:
            break
        if run(mid):
            hi = mid
        else:
            lo = mid
    return {"chosen": hi, "failing": lo if hi is not None else None,
            "ratio": hi / lo if hi is not None and lo else None, "tried": tried}


# --------------------------------------------------------------------------------------------
# Measurement
# --------------------------------------------------------------------------------------------
def _spread(xs: Sequence[float]) -> dict:
    """Median, p10, p90, min, max of the finite values (``None`` if there are none)."""
    xs = [float(x) for x in xs if x is not None and math.isfinite(x)]
    if not xs:
        return {"median": None, "p10": None, "p90": None, "min": None, "max": None, "n": 0}
    p10, p90 = np.percentile(xs, [10, 90])
    return {"median": statistics.median(xs), "p10": float(p10), "p90": float(p90),
            "min": min(xs), "max": max(xs), "n": len(xs)}


def _accuracy(costs: Sequence[float], seps: Sequence[float], refs: Sequence[float | None],
              radius: float) -> dict:
    """Cost errors against the references and the (a) + (b) verdict over all encounters."""
    errs = [c / r - 1.0 if r and math.isfinite(c) else math.nan for c, r in zip(costs, refs, strict=True)]
    finite = [e for e in errs if math.isfinite(e)]
    seps_f = [s for s in seps if s is not None and math.isfinite(s)]
    worst_err = max((abs(e) for e in finite), default=None)
    min_sep = min(seps_f, default=None)
    complete = len(finite) == len(costs) and len(seps_f) == len(seps) and len(costs) > 0
    meets_a = complete and worst_err is not None and worst_err <= COST_RTOL
    meets_b = complete and min_sep is not None and min_sep >= radius * (1.0 - SEPARATION_RTOL)
    return {
        "cost_errors": errs,
        "cost_error_max_abs": worst_err,
        "cost_error_median": statistics.median(finite) if finite else None,
        "min_separation": min_sep,
        "meets_cost": bool(meets_a),
        "meets_separation": bool(meets_b),
        "qualifies": bool(meets_a and meets_b),
    }


def _passes(solve: Callable, encounters: list[Scenario], passes: int, wall: Callable,
            failed: Callable | None = None, gap_s: float = 0.0) -> tuple[list, list]:
    """``passes`` passes over the encounters in order (so a warm start always comes from an
    earlier encounter, never from the same one); only one if the first pass's median ``wall``
    exceeds :data:`ONE_PASS_S`. With ``failed``, the first pass stops at the
    :data:`STOP_FAILURES`-th failed answer (the resolution is then disqualified whatever the
    rest do) and makes no further passes. ``gap_s``: a pause (s) before each further pass.
    Returns the first pass's answers (fewer than the
    encounters if it stopped) and, per encounter answered, the answer of the pass with the
    smallest ``wall`` (the time least disturbed by other load on a shared machine)."""
    first, n_failed = [], 0
    for enc in encounters:
        first.append(solve(enc))
        n_failed += bool(failed and failed(first[-1]))
        if n_failed >= STOP_FAILURES:
            break
    runs = [first]
    if len(first) == len(encounters) and first and statistics.median(wall(r) for r in first) <= ONE_PASS_S:
        for _ in range(passes - 1):
            time.sleep(gap_s)
            runs.append([solve(enc) for enc in encounters])
    fastest = [min(col, key=wall) for col in zip(*runs, strict=True)]
    return runs[0], fastest


@dataclass
class _Timed:
    """One whole call (planner or library): its result, wall time and parts."""

    res: object
    wall: float
    parts: dict


def _planner_record(planner, encounters: list[Scenario], refs: list[float | None], radius: float,
                    label: str, passes: int) -> dict:
    """Whole ``Planner.solve`` calls on the encounters (wall time around the call, as a user
    times it), their parts (:func:`cvxavoid.bench.call_parts`) and their accuracy."""
    planner.solve()  # the base encounter once (JIT, first-call caches), outside the timing
    stats = getattr(planner.qp, "stats", None)
    fallbacks0 = stats.fallbacks if stats is not None else 0
    with call_parts() as parts:

        def solve(enc: Scenario) -> _Timed:
            return _Timed(*parts.timed(planner.solve, enc))

        first, timed = _passes(solve, encounters, passes, lambda r: r.wall)
    rows = [r.res for r in first]
    ok = [r.status == "optimal" and r.verification is not None and r.verification.ok
          and bool(r.certificate.get("certified", True)) for r in rows]
    rec = {
        "method": label,
        "kind": "planner",
        "mesh": planner.disc.describe(),
        "variables": int(planner.transcription.n_vars),
        "build_s": planner.build_time,
        "wall": _spread([r.wall for r in timed]),
        "timings_total": _spread([r.res.timings["total"] for r in timed]),
        "search": _spread([r.res.timings.get("search") for r in timed]),
        "verify": _spread([r.parts["verify"] for r in timed]),
        # every QP of the whole call (call_parts' solver: the search's and the resolve check's)
        "solver_time": _spread([r.parts["solver"] for r in timed]),
        # the result's timings["solver"]: the side search's QPs only
        "search_solver_time": _spread([r.res.timings.get("solver") for r in timed]),
        "parts": {k: _spread([r.parts[k] for r in timed]) for k in CALL_PARTS},
        "parts_mean": {k: statistics.fmean(r.parts[k] for r in timed) for k in CALL_PARTS},
        "qp_solves": _spread([r.res.timings.get("qp_solves") for r in timed]),
        "rebuilds": int(sum(bool(r.res.timings.get("rebuilds")) for r in first)),
        "calls": [dict(r.parts, wall=r.wall, rebuilt=bool(r.res.timings.get("rebuilds"))) for r in timed],
        "fast_fallbacks": (stats.fallbacks - fallbacks0) if stats is not None else None,
        "wall_first_pass": _spread([r.wall for r in first]),
        "outside_solver_fraction": _spread([outside_solver_fraction(r.parts["solver"], r.wall)
                                            for r in timed if r.wall > 0]),
        "statuses": [r.status for r in rows],
        "failures": int(sum(not o for o in ok)),
        "costs": [r.cost for r in rows],
        "separations": [r.min_separation for r in rows],
        "sides": [r.side for r in rows],
    }
    rec.update(_accuracy(rec["costs"], rec["separations"], refs, radius))
    return rec


def library_plan_check(res, scenario: Scenario) -> tuple[float, float, float]:
    """Independent check of a library-sourced plan (``res.source == 'library'``): its exact cost,
    its exact continuous-time separation and its largest input-limit excess.

    Computed here from the plan itself (the piecewise-quadratic deviation and the input constant
    on each cell, :func:`cvxavoid.library.library.zoh_deviation` / ``zoh_input``) and the actual
    intruder track, not from the query's own numbers: the horizon is cut at the cell ends (and at
    ``t_cpa``, where ``|t - t_cpa|`` bends), on each piece the deviation is a quadratic, so the cost
    integrand and the squared distance to the intruder are polynomials of degree 4. The cost is
    integrated by 3-point Gauss-Legendre (exact to degree 5) and the distance is fitted exactly on
    5 points per piece and minimized from the real roots of its derivative.

    Returns
    -------
    cost : float
        ``1/2 int_0^T w_dev d^2 + w_in u^2 dt`` (SI).
    min_separation : float
        Smallest distance (m) to the intruder over ``[0, T]``.
    input_excess : float
        Largest amount (N) by which the input leaves the vertical limits (0 if it does not).
    """
    from cvxavoid.library.library import zoh_deviation, zoh_input

    z = res.zoh
    horizon = float(scenario.horizon)
    h, n = float(z["cell"]), len(z["u"])
    cuts = z["t_cpa"] + h * np.arange(-n, n + 1)
    t = np.unique(np.clip(np.concatenate([[0.0, horizon], cuts]), 0.0, horizon))
    a, b = t[:-1], t[1:]
    span = b - a
    gl_x, gl_w = np.polynomial.legendre.leggauss(3)
    tq = a[:, None] + 0.5 * (gl_x[None, :] + 1.0) * span[:, None]
    d = zoh_deviation(z, tq.ravel()).reshape(tq.shape)
    u = zoh_input(z, tq.ravel()).reshape(tq.shape)
    w = scenario.weights
    cost = 0.5 * float(np.sum((w.deviation * d**2 + w.input * u**2) * gl_w[None, :] * 0.5 * span[:, None]))
    s = np.linspace(0.0, 1.0, 5)
    ts = a[:, None] + s[None, :] * span[:, None]
    rel = res.position_at(ts.ravel()) - scenario.intruders[0].at(ts.ravel())
    f = np.einsum("ij,ij->i", rel, rel).reshape(ts.shape)
    coef = np.linalg.solve(np.vander(s, 5, increasing=True), f.T).T  # ascending powers of s
    best = float(f.min())
    for k in range(len(a)):
        crit = np.roots(np.polynomial.polynomial.polyder(coef[k])[::-1])
        crit = crit.real[(np.abs(crit.imag) < 1e-9) & (crit.real > 0.0) & (crit.real < 1.0)]
        if len(crit):
            best = min(best, float(np.min(np.polynomial.polynomial.polyval(crit, coef[k]))))
    lo, hi = scenario.input_limits.vertical
    excess = float(max(np.max(z["u"]) - hi, lo - np.min(z["u"]), 0.0))
    return cost, math.sqrt(max(best, 0.0)), excess


def _library_record(lib, encounters: list[Scenario], refs: list[float | None], radius: float,
                    passes: int) -> dict:
    """Whole ``Library.query`` calls (wall time around the call; passes
    :data:`LIBRARY_PASS_GAP_S` apart) on the encounters, their
    kernel time (``query_time``: map, interpolate, restore, verify) and their accuracy, measured
    by :func:`library_plan_check` for library-sourced plans (a fallback's online solve is
    taken at its own word, as the planner's)."""
    lib.query(encounters[0])  # the compiled kernel's first call, outside the timing

    def query(enc: Scenario) -> _Timed:
        t0 = time.perf_counter()
        res = lib.query(enc)
        wall = time.perf_counter() - t0
        return _Timed(res, wall, {"query": res.query_time, "result": wall - res.query_time})

    first, timed = _passes(query, encounters, passes, lambda r: r.wall, gap_s=LIBRARY_PASS_GAP_S)
    costs, seps, excess, sources = [], [], [], []
    for enc, r in zip(encounters, first, strict=True):
        res = r.res
        sources.append(res.source)
        if res.source == "library":
            c, sep, ex = library_plan_check(res, enc)
        else:
            c, sep, ex = res.cost, res.min_separation, 0.0
        costs.append(c if res.ok else math.nan)
        seps.append(sep)
        excess.append(ex)
    rec = {
        "method": "library query",
        "kind": "library",
        "mesh": {"cell": lib.spec.cell, "points": len(lib.spec.points)},
        "variables": None,
        "wall": _spread([r.wall for r in timed]),
        "query_time": _spread([r.parts["query"] for r in timed]),
        "result_time": _spread([r.parts["result"] for r in timed]),
        "solver_time": _spread([]),
        "outside_solver_fraction": _spread([]),
        "wall_first_pass": _spread([r.wall for r in first]),
        "statuses": [r.res.status for r in first],
        "sources": sources,
        "fallbacks": int(sum(src != "library" for src in sources)),
        "failures": int(sum(not r.res.ok for r in first)),
        "costs": costs,
        "query_costs": [r.res.cost for r in first],
        "separations": seps,
        "input_excess_max": max(excess, default=None),
        "sides": [r.res.side for r in first],
    }
    rec.update(_accuracy(costs, seps, refs, radius))
    finite = [e for e in rec["cost_errors"] if math.isfinite(e)]
    rec["within_cost_rtol"] = int(sum(abs(e) <= COST_RTOL for e in finite))
    rec["cost_error_spread"] = _spread(finite)
    return rec


def _baseline_row(name: str, grid: ZOHGrid, encounters: list[Scenario], refs: list[float | None],
                  base: Scenario, passes: int) -> tuple[dict, list[Outcome]]:
    """One baseline at one resolution: build (untimed), the base encounter once, the encounters."""
    t0 = time.perf_counter()
    solver = build_baseline(name, grid, len(base.intruders))
    solver.solve(base)  # compiles / canonicalizes on first use, outside the timing
    build = time.perf_counter() - t0
    outs, timed = _passes(solver.solve, encounters, passes, lambda o: o.wall,
                          failed=lambda o: o.status != "optimal")
    stopped = len(outs) < len(encounters)
    encounters, refs = encounters[: len(outs)], refs[: len(outs)]
    seps = [grid.min_separation(enc, o.z)[0] if o.z is not None else math.nan
            for enc, o in zip(encounters, outs, strict=True)]
    rec = {
        "method": name,
        "kind": "baseline",
        "n_steps": grid.n_steps,
        "variables": int(grid.nz),
        "build_s": build,
        "wall": _spread([o.wall for o in timed]),
        "solver_time": _spread([o.solver_time for o in timed]),
        "outside_solver_fraction": _spread([outside_solver_fraction(o.solver_time, o.wall)
                                            for o in timed if o.wall > 0]),
        "wall_first_pass": _spread([o.wall for o in outs]),
        "solves": _spread([o.solves for o in outs]),
        "statuses": [o.status for o in outs],
        "failures": int(sum(o.status != "optimal" for o in outs)),
        "costs": [o.cost for o in outs],
        "separations": seps,
        "sides": [o.signs for o in outs],
    }
    radius = float(base.safety_distance)
    rec.update(_accuracy(rec["costs"], seps, refs, radius))
    if name == "ipopt":
        _nlp_check(rec, grid, encounters, base, refs, radius)
    if rec["failures"]:
        rec["qualifies"] = False
    if stopped:
        rec["stopped_after"] = len(outs)
        rec["note"] = f"stopped after {len(outs)} encounters at {STOP_FAILURES} failures"
    return rec, outs


def _nlp_check(rec: dict, grid: ZOHGrid, encounters: list[Scenario], base: Scenario,
               refs: list[float | None], radius: float) -> None:
    """IPOPT against the certified optimum of the same grid (every side's convex QP solved by
    PIQP, untimed), in place: ``worse_local`` (above it by more than :data:`WORSE_RTOL`),
    ``below_certified`` (below by more than :data:`BELOW_RTOL`). The resolution verdict (a) +
    (b) is then taken over the encounters where IPOPT found that optimum (a worse local
    optimum is not a resolution error; it is counted, and the accuracy over all encounters is
    kept as ``*_all``)."""
    cert = PiqpQP(grid)
    certified = [cert.solve(enc) for enc in encounters]
    worse, below, compared, keep = 0, 0, 0, []
    for c, q in zip(rec["costs"], certified, strict=True):
        ok = q.status == "optimal" and math.isfinite(c) and q.cost > 0
        compared += ok
        is_worse = ok and c > q.cost * (1.0 + WORSE_RTOL)
        worse += is_worse
        below += ok and c < q.cost * (1.0 - BELOW_RTOL)
        keep.append(not is_worse)
    rec.update(certified_by="piqp", certified_costs=[q.cost for q in certified], compared=compared,
               worse_local=worse, below_certified=below,
               cost_error_max_abs_all=rec["cost_error_max_abs"], min_separation_all=rec["min_separation"])
    sel = [i for i, k in enumerate(keep) if k]
    acc = _accuracy([rec["costs"][i] for i in sel], [rec["separations"][i] for i in sel],
                    [refs[i] for i in sel], radius)
    acc.pop("cost_errors")
    rec.update(acc)


def library_scenario(name: str) -> Scenario:
    """A base encounter of :data:`LIBRARY_SCENARIOS` (in the domain of the ``simulation2``
    preset library: vertical maneuver, one co-altitude intruder, ``r / |v_r|`` = r_n = 5 s, the
    preset's vehicle, limits and weights, which are the defaults).

    ``simulation1-vertical``: Simulation I with a vertical maneuver (r = 25 m at |v_r| = 5.00066
    m/s, r_n = 4.99934 s: within the library's 1e-3 of r_n). ``library-v4`` / ``library-v7``:
    |v_r| = 4 / 7 m/s, alpha = 5 / 2 degrees, D_n = 30 s / cos(alpha) (closest approach at
    30 s), 60 s horizon, own UAV east at 5 m/s, ``v_r`` from the north-east
    (:func:`cvxavoid.library.spec.normalized_encounter`).
    """
    from cvxavoid.library import preset
    from cvxavoid.library.spec import normalized_encounter

    if name == "simulation1-vertical":
        return load_scenario("simulation1").replace(maneuver="vertical", name=name)
    params = {"library-v4": (4.0, 5.0), "library-v7": (7.0, 2.0)}
    if name not in params:
        raise ValueError(f"scenario: unknown library scenario {name!r}; expected one of {LIBRARY_SCENARIOS}")
    speed, alpha_deg = params[name]
    alpha = math.radians(alpha_deg)
    sc = normalized_encounter(preset("simulation2"), speed, 30.0 / math.cos(alpha), alpha,
                              own_speed=5.0, heading=0.0, bearing=math.radians(225.0), horizon=60.0)
    return sc.replace(name=name)


def _scenario_report(name: str, count: int, seed: int, n_steps: Sequence[int], dt_fine: Sequence[float],
                     baselines: Sequence[str], extend: bool, budget_s: float, passes: int,
                     log: Callable[[str], None], library=None) -> dict:
    """One scenario's comparison; with ``library`` (a :class:`cvxavoid.library.Library`), a
    scenario of :data:`LIBRARY_SCENARIOS`, its encounters perturbed in position only (so that
    ``r / |v_r|`` stays the library's) and the library's query timed beside the planners."""
    from cvxavoid.convex.planner import Planner

    base = load_scenario(name) if library is None else library_scenario(name)
    t0 = time.perf_counter()
    fast = Planner(base, fast=True)
    encounters = perturbed_encounters(base, count, seed, fast, speed_rtol=0.02 if library is None else 0.0)
    log(f"  {name}: {len(encounters)} encounters; references")
    t_ref = time.perf_counter()
    refs = []
    for enc in encounters:
        ref = reference_solve(enc)
        refs.append(ref.cost if ref.status == "optimal" else None)
    ref_time = time.perf_counter() - t_ref
    radius = float(base.safety_distance)
    log(f"  {name}: planner (fast, plain)")
    planners = [_planner_record(fast, encounters, refs, radius, "planner fast", passes),
                _planner_record(Planner(base), encounters, refs, radius, "planner plain", passes)]
    if library is not None:
        log(f"  {name}: library query")
        planners.append(_library_record(library, encounters, refs, radius, passes))
    rows: list[dict] = []
    grids: dict[tuple[str, float], ZOHGrid] = {}
    searches: dict[str, dict] = {}

    def test(b: str, level: float) -> bool | None:
        """One baseline at one level (a step count, or ``1 / dt_fine`` for ``piqp-graded``): its
        row appended; whether it qualifies (``None``: it does not and is too slow to go finer)."""
        graded = b == "piqp-graded"
        dt = _dt_of(level) if graded else None
        key = ("graded", dt) if graded else ("uniform", int(level))
        if key not in grids:
            grids[key] = ZOHGrid(base, t=graded_grid(base, dt)) if graded else ZOHGrid(base, int(level))
        grid = grids[key]
        log(f"  {name}: {b} N={grid.n_steps}" + (f" (dt_fine {dt:g} s)" if graded else ""))
        t_row = time.perf_counter()
        try:
            rec, _ = _baseline_row(b, grid, encounters, refs, base, passes)
        except Exception as exc:  # noqa: BLE001 - a baseline that fails is a row, not a crash
            rec = {"method": b, "kind": "baseline", "n_steps": grid.n_steps, "variables": int(grid.nz),
                   "error": f"{type(exc).__name__}: {exc}"[:200], "qualifies": False,
                   "failures": len(encounters), "wall": _spread([]), "costs": [], "statuses": []}
        rec["grid"] = f"graded, dt_fine = {dt:g} s" if graded else "uniform"
        rec["dt_fine"] = dt
        rec["row_s"] = time.perf_counter() - t_row  # what this grid cost the run (build, passes, checks)
        rows.append(rec)
        if rec["qualifies"]:
            return True
        if rec["wall"]["median"] is not None and rec["wall"]["median"] > budget_s:
            rec["note"] = "; ".join(filter(None, [rec.get("note"),
                                                  f"median above {budget_s:g} s: finer grids not tried"]))
            return None
        return False

    for b in baselines:
        graded = b == "piqp-graded"
        found = coarsest_passing(
            lambda level, b=b: test(b, level),
            [1.0 / dt for dt in dt_fine] if graded else [int(n) for n in n_steps],
            extend=EXTENSIONS if extend else 0,
            largest=math.inf if graded else MAX_STEPS,
            smallest=1.0 / GRADED_DT_MAX if graded else 2,
            snap=(lambda x: 1.0 / _dt_of(x)) if graded else round,
        )
        searches[b] = found
    chosen, bracket = {}, {}
    for b, found in searches.items():
        graded = b == "piqp-graded"

        def row_at(level, b=b, graded=graded):
            if level is None:
                return None
            return next(r for r in rows if r["method"] == b and (
                r["dt_fine"] == _dt_of(level) if graded else r["n_steps"] == int(level)))

        hit, miss = row_at(found["chosen"]), row_at(found["failing"])
        chosen[b] = hit["n_steps"] if hit else None
        if hit:
            hit["chosen"] = True  # the summary's row (a graded grid's N need not be unique)
        bracket[b] = {
            "chosen_n_steps": chosen[b],
            "failing_n_steps": miss["n_steps"] if miss else None,
            "chosen_dt_fine": hit["dt_fine"] if hit and graded else None,
            "failing_dt_fine": miss["dt_fine"] if miss and graded else None,
            "ratio": found["ratio"],
            "tried": [(_dt_of(lv) if graded else int(lv), v) for lv, v in found["tried"]],
            "levels": "dt_fine (s)" if graded else "N",
        }
    return {
        "scenario": name,
        "library": library is not None,
        "maneuver": base.maneuver,
        "safety_distance": radius,
        "separation_floor": radius * (1.0 - SEPARATION_RTOL),
        "encounters": len(encounters),
        "references": refs,
        "reference_time_s": ref_time,
        "planners": planners,
        "baselines": rows,
        "chosen": chosen,
        "search": bracket,
        "elapsed_s": time.perf_counter() - t0,
    }


def _loadavg() -> list[str] | None:
    try:
        with open("/proc/loadavg") as fh:
            return fh.read().split()[:3]
    except OSError:
        return None


def _open_library(root: str | None, log: Callable[[str], None]):
    """The library at ``root`` (one for the scenarios of :data:`LIBRARY_SCENARIOS`: their
    vehicle, limits and weights, r_n = 5 s), or the ``simulation2`` preset built into a
    temporary directory (removed once the library is loaded: ``Library.open`` reads it whole).

    Raises
    ------
    LibraryError
        ``root`` is not a complete library, or its vehicle, limits or weights differ.
    ValueError
        ``root``'s library has another r_n than the preset's.
    """
    import tempfile

    from cvxavoid.library import Library, build_library, preset

    info: dict = {"preset": "simulation2", "directory": root}
    if root is None:
        with tempfile.TemporaryDirectory(prefix="cvxavoid-baselines-lib-") as tmp:
            log(f"  building the simulation2 preset library in {tmp} (removed after loading)")
            t0 = time.perf_counter()
            build_library(preset("simulation2"), tmp, progress=False)
            info["build_s"] = time.perf_counter() - t0
            lib = Library.open(tmp)
    else:
        lib = Library.open(root)
    lib.check_compatible(library_scenario(LIBRARY_SCENARIOS[0]))  # vehicle, limits, weights
    if lib.spec.normalized_safety != preset("simulation2").normalized_safety:
        raise ValueError(f"library: {root} has r_n = {lib.spec.normalized_safety:g} s; the library "
                         f"scenarios need {preset('simulation2').normalized_safety:g} s")
    info.update(name=lib.spec.name, points=len(lib.spec.points), content_hash=lib.attrs.get("content_hash"))
    return lib, info


def run(
    quick: bool = False,
    encounters: int | None = None,
    seed: int = 0,
    scenarios: Sequence[str] | None = None,
    n_steps: Sequence[int] | None = None,
    dt_fine: Sequence[float] | None = None,
    baselines: Sequence[str] = BASELINES,
    budget_s: float = 2.0,
    passes: int | None = None,
    log: Callable[[str], None] | None = None,
    library: str | None = None,
) -> dict:
    """Run the comparison and return the report.

    Parameters
    ----------
    quick : bool
        Vertical crossing only, 2 encounters, ``N`` in (25, 100), ``dt_fine`` 0.1 s, no
        extension of the levels (the bisection between a failing and a passing level still
        runs; for tests).
    encounters : int, optional
        Perturbed encounters per scenario (default 21; 2 quick), from
        :func:`cvxavoid.bench.perturbed_encounters` (seeded; those the fast planner's mesh covers).
    seed : int
        Seed of the perturbations.
    scenarios : sequence of str, optional
        Bundled scenario names and names of :data:`LIBRARY_SCENARIOS` (default: both lists).
    n_steps : sequence of int, optional
        Uniform step counts searched (default :data:`N_STEPS`).
    dt_fine : sequence of float, optional
        Fine steps searched for ``piqp-graded`` (default :data:`DT_FINE`).
    baselines : sequence of str
        Which of :data:`BASELINES`.
    budget_s : float
        A baseline whose median call exceeds this (s) is not tried on finer grids (one whose
        first pass has a median above :data:`ONE_PASS_S` makes no further passes).
    passes : int, optional
        Passes over the encounters per method and grid (default 3; 1 quick); each encounter's
        time is its fastest pass, the answers are the first pass's.
    log : callable, optional
        Progress messages (default: stderr).
    library : str, optional
        Directory of a built ``simulation2`` preset library for the library scenarios (default:
        built into a temporary directory, ~15 s, untimed).

    Returns
    -------
    dict
        ``machine``, ``options``, ``scenarios`` (one report each), ``summary`` (rows of the
        side-by-side table), ``elapsed_s``.
    """
    from cvxavoid.convex import fastpath

    log = log or (lambda s: print(s, file=sys.stderr, flush=True))
    unknown = [b for b in baselines if b not in BASELINES]
    if unknown:
        raise ValueError(f"baselines: unknown {unknown}; expected some of {BASELINES}")
    t_start = time.perf_counter()
    info = machine()
    compiled = fastpath.warm_up()
    count = encounters if encounters is not None else (2 if quick else 21)
    passes = passes if passes is not None else (1 if quick else 3)
    names = list(scenarios or (("vertical_crossing",) if quick else SCENARIOS + LIBRARY_SCENARIOS))
    steps = list(n_steps or ((25, 100) if quick else N_STEPS))
    dts = list(dt_fine or ((0.1,) if quick else DT_FINE))
    lib, lib_info = None, None
    if any(n in LIBRARY_SCENARIOS for n in names):
        lib, lib_info = _open_library(library, log)
    reports = []
    for name in names:
        log(f"[{time.perf_counter() - t_start:6.1f} s] {name}")
        reports.append(_scenario_report(name, count, seed, steps, dts, baselines, not quick, budget_s,
                                        passes, log, lib if name in LIBRARY_SCENARIOS else None))
    info["loadavg_at_end"] = _loadavg()
    report = {
        "machine": info,
        "options": {"quick": quick, "encounters": count, "seed": seed, "n_steps": steps, "dt_fine": dts,
                    "baselines": list(baselines), "budget_s": budget_s, "passes": passes,
                    "cost_rtol": COST_RTOL,
                    "separation_rtol": SEPARATION_RTOL, "fast_path_compiled": compiled,
                    "peers_tried": PEERS_TRIED, "library": lib_info},
        "call_parts": CALL_PARTS,
        "scenarios": reports,
        "elapsed_s": time.perf_counter() - t_start,
    }
    report["summary"] = summary_rows(report)
    return jsonable(report)


def summary_rows(report: dict) -> list[dict]:
    """The side-by-side rows: per scenario the planners (and the library query on a library
    scenario) and each baseline at its chosen ``N``; ``ratio_to_fast`` and, on a library
    scenario, ``ratio_to_library`` are medians over the fast planner's / the query's median."""
    out = []
    for sc in report["scenarios"]:
        fast = sc["planners"][0]["wall"]["median"]
        lib = next((r["wall"]["median"] for r in sc["planners"] if r["kind"] == "library"), None)
        recs = list(sc["planners"])
        for b, n in sc["chosen"].items():
            if n is None:
                mine = [r for r in sc["baselines"] if r["method"] == b and r["wall"]["median"] is not None]
                if mine:  # none qualifies: show the finest tried, marked
                    recs.append(dict(max(mine, key=lambda r: r["n_steps"]), unqualified=True))
                continue
            recs.append(next(r for r in sc["baselines"] if r["method"] == b and r.get("chosen")))
        for r in recs:
            med = r["wall"]["median"]
            out.append({
                "scenario": sc["scenario"],
                "library_scenario": bool(sc.get("library")),
                "method": r["method"],
                "kind": r["kind"],
                "resolution": _resolution(r),
                "variables": r.get("variables"),
                "qualifies": r.get("qualifies"),
                "unqualified": bool(r.get("unqualified")),
                "wall": r["wall"],
                "solver_time_median": r.get("solver_time", {}).get("median"),
                "search_solver_time_median": r.get("search_solver_time", {}).get("median"),
                "outside_solver_fraction_median": r.get("outside_solver_fraction", {}).get("median"),
                "parts_median": {k: v["median"] for k, v in r["parts"].items()} if "parts" in r else None,
                "parts_mean": r.get("parts_mean"),
                "query_time_median": r.get("query_time", {}).get("median"),
                "rebuilds": r.get("rebuilds"),
                "fast_fallbacks": r.get("fast_fallbacks"),
                "cost_error_max_abs": r.get("cost_error_max_abs"),
                "cost_error_median": r.get("cost_error_median"),
                "within_cost_rtol": r.get("within_cost_rtol"),
                "min_separation": r.get("min_separation"),
                "failures": r.get("failures"),
                "stopped_after": r.get("stopped_after"),
                "library_fallbacks": r.get("fallbacks") if r["kind"] == "library" else None,
                "worse_local": r.get("worse_local"),
                "below_certified": r.get("below_certified"),
                "ratio_to_fast": (med / fast) if med and fast else None,
                "ratio_to_library": (med / lib) if med and lib else None,
            })  # fmt: skip
    return out


# --------------------------------------------------------------------------------------------
# Output
# --------------------------------------------------------------------------------------------
def _ms(x: float | None) -> str:
    if x is None:
        return "-"
    if x < 1e-3:
        return f"{1e6 * x:.3g} us"
    return f"{1e3 * x:.3g} ms" if x < 1 else f"{x:.3g} s"


def _resolution(r: dict) -> str:
    if r["kind"] == "library":
        return f"{r['mesh']['points']} grid points, {r['mesh']['cell']:g} s cells"
    if r["kind"] != "baseline":
        return f"{r['mesh'].get('points', '?')} LG points"
    if r.get("dt_fine") is not None:
        return f"N = {r['n_steps']} graded (fine {r['dt_fine']:g} s)"
    return f"N = {r['n_steps']}"


def _chosen(b: str, n: int | None, found: dict | None) -> str:
    """``b``'s chosen resolution and the failing one below it, for the search tables."""
    if n is None:
        return f"{b}: none"
    if not found or found.get("failing_n_steps") is None:
        return f"{b}: {n} (the coarsest tried)"
    if found.get("chosen_dt_fine") is not None:
        return (f"{b}: {n} (dt_fine {found['chosen_dt_fine']:g} s; fails at "
                f"{found['failing_dt_fine']:g} s, N = {found['failing_n_steps']})")
    return f"{b}: {n} (fails at {found['failing_n_steps']})"


def _verdict(met: bool | None, note: str = "") -> str:
    """``yes``, ``**no**`` or ``-`` (not established, with why)."""
    if met is None:
        return f"- ({note})" if note else "-"
    return "yes" if met else "**no**"


def _spread_ms(s: dict) -> str:
    if s.get("median") is None:
        return "-"
    return f"{_ms(s['median'])} [{_ms(s['p10'])}, {_ms(s['p90'])}]"


def _pct(x: float | None, fmt: str = "+.3f") -> str:
    return "-" if x is None else f"{100 * x:{fmt}} %"


def _sep(x: float | None, r: float) -> str:
    return "-" if x is None else f"{x:.4f} m ({x / r:.6f} r)"


def _ratio(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}x"


def _failures(r: dict) -> str:
    out = str(r["failures"])
    if r.get("stopped_after") is not None:
        out += f" (stopped after {r['stopped_after']})"
    if r.get("library_fallbacks"):
        out += f"; {r['library_fallbacks']} solved online"
    return out


def _side_by_side(report: dict, library: bool) -> list[str]:
    """The summary table of the bundled scenarios, or of the library scenarios."""
    radius = {sc["scenario"]: sc["safety_distance"] for sc in report["scenarios"]}
    head = ("| scenario | method | resolution | vars | whole call, median [p10, p90] | solver's own "
            "| outside solver | max cost error | min separation | failures | worse local | / fast planner")
    head += " | / library query |" if library else " |"
    lines = [head, "|" + "---|" * (13 if library else 12)]
    for r in report["summary"]:
        if r["library_scenario"] != library:
            continue
        tag = " (meets neither (a)+(b) at any N tried: finest shown)" if r["unqualified"] else ""
        if r["kind"] == "library" and r["within_cost_rtol"] is not None:
            tag = f" ({r['within_cost_rtol']} within (a))"
        worse = "-" if r["worse_local"] is None else str(r["worse_local"])
        line = (f"| {r['scenario']} | {r['method']}{tag} | {r['resolution']} | {r['variables'] or '-'} "
                f"| {_spread_ms(r['wall'])} | {_ms(r['solver_time_median'])} "
                f"| {_pct(r['outside_solver_fraction_median'], '.0f')} | {_pct(r['cost_error_max_abs'])} "
                f"| {_sep(r['min_separation'], radius[r['scenario']])} | {_failures(r)} | {worse} "
                f"| {_ratio(r['ratio_to_fast'])} |")
        if library:
            line += f" {_ratio(r['ratio_to_library'])} |"
        lines.append(line)
    return lines


def _parts_table(report: dict) -> list[str]:
    """Per scenario and planner path: the median of each part of the whole call and its share
    of the summed wall time (the mean part over the mean call)."""
    parts = list(report.get("call_parts") or CALL_PARTS)
    lines = ["| scenario | path | whole call | " + " | ".join(parts) + " | outside solver | rebuilds |",
             "|" + "---|" * (len(parts) + 5)]
    for r in report["summary"]:
        if r["parts_median"] is None:
            continue
        mean_total = sum(r["parts_mean"].values())
        cells = [f"{_ms(r['parts_median'][k])} ({100 * r['parts_mean'][k] / mean_total:.0f} %)"
                 for k in parts]
        fb = f"; {r['fast_fallbacks']} active-set fallbacks" if r.get("fast_fallbacks") else ""
        lines.append(f"| {r['scenario']} | {r['method']} | {_ms(r['wall']['median'])} | " + " | ".join(cells)
                     + f" | {_pct(r['outside_solver_fraction_median'], '.0f')} | {r['rebuilds']}{fb} |")
    return lines


#: Issue 15's targets: (baseline, least ratio of its median call to the fast planner's).
TARGETS = (("ipopt", 20.0), ("cvxpy-clarabel", 5.0))
#: Issue 15's target for the fast planner's median fraction of the call outside the QP solver.
OUTSIDE_TARGET = 0.5


def targets(report: dict) -> list[dict]:
    """Issue 15's targets per bundled scenario, from the summary.

    Each :data:`TARGETS` ratio is the baseline's median whole call over the fast planner's, the
    baseline at the coarsest resolution found by :func:`coarsest_passing` that meets (a) and (b)
    on every encounter (``against``; for IPOPT every encounter where it reached its grid's
    certified optimum, which can only make its grid coarser). The comparison is at equal
    accuracy and safety only if the fast planner meets (a) and (b) on every encounter too,
    without failures; otherwise, or if the baseline qualified at no resolution tried (its finest
    grid is shown), the target is ``met = None``: not established, with a ``note`` saying why.
    The fast planner's median :func:`cvxavoid.bench.outside_solver_fraction` is held against
    :data:`OUTSIDE_TARGET`.
    """
    out = []
    for sc in report["scenarios"]:
        if sc.get("library"):
            continue
        rows = {r["method"]: r for r in report["summary"] if r["scenario"] == sc["scenario"]}
        fast = rows.get("planner fast", {})
        fast_ok = bool(fast.get("qualifies") and fast.get("failures") == 0)
        for b, least in TARGETS:
            r = rows.get(b)
            ratio = r["ratio_to_fast"] if r else None
            qualified = bool(r and r["qualifies"] and not r["unqualified"])
            note = "; ".join(filter(None, [
                None if r is not None else f"{b} not run",
                None if r is None or qualified else f"{b} meets (a) and (b) at no resolution tried",
                None if fast_ok else "the fast planner does not meet (a) and (b) on every encounter",
            ]))
            out.append({"scenario": sc["scenario"], "target": f"whole call >= {least:g}x faster than {b}",
                        "against": "-" if r is None else r["resolution"], "baseline_qualifies": qualified,
                        "measured": None if ratio is None else f"{ratio:.1f}x",
                        "met": bool(ratio >= least) if ratio is not None and not note else None,
                        "note": note})
        frac = fast.get("outside_solver_fraction_median")
        out.append({"scenario": sc["scenario"], "target": f"<= {OUTSIDE_TARGET:.0%} outside the QP solver",
                    "against": "-", "baseline_qualifies": None,
                    "measured": None if frac is None else f"{frac:.0%}",
                    "met": None if frac is None else bool(frac <= OUTSIDE_TARGET), "note": ""})
    return out


def library_comparisons(report: dict) -> list[dict]:
    """The library query against each other method, per library scenario, from the summary.

    ``ratio`` is the method's median whole call over the query's (a baseline at the coarsest
    resolution found by :func:`coarsest_passing` meeting (a) and (b) on every encounter, as in
    :func:`targets`). The comparison is at equal accuracy and safety (``equal`` True) only if
    the query and the method both meet (a) and (b) on every encounter, without failures;
    otherwise ``equal`` is False and ``note`` says which misses (a baseline that qualified at no
    resolution tried shows its finest grid). The issue sets no least ratio for the query.
    """
    out = []
    for sc in report["scenarios"]:
        if not sc.get("library"):
            continue
        rows = [r for r in report["summary"] if r["scenario"] == sc["scenario"]]
        query = next((r for r in rows if r["kind"] == "library"), None)
        if query is None:
            continue
        query_ok = bool(query["qualifies"] and query["failures"] == 0)
        for r in rows:
            if r is query:
                continue
            ok = bool(r["qualifies"] and not r["unqualified"] and not r["failures"])
            note = "; ".join(filter(None, [
                None if query_ok else (f"the query does not meet (a) and (b) on every encounter "
                                       f"({query['within_cost_rtol']} of {sc['encounters']} within (a))"
                                       if not query["qualifies"] else "the query has failures"),
                None if ok else (f"{r['method']} meets (a) and (b) at no resolution tried"
                                 if r["unqualified"] else f"{r['method']} fails or misses (a) or (b)"),
            ]))
            out.append({"scenario": sc["scenario"], "method": r["method"], "kind": r["kind"],
                        "against": r["resolution"], "ratio": r["ratio_to_library"],
                        "equal": bool(query_ok and ok), "note": note})
    return out


def render_markdown(report: dict) -> str:
    """Side-by-side tables (bundled and library scenarios), the planner's parts, the N searches
    and the run's machine and load as markdown."""
    opts = report["options"]
    lines = [
        "# Against what a user would pick instead",
        "",
        f"{opts['encounters']} perturbed encounters per scenario (seed {opts['seed']}), one run. "
        f"(a) cost within {100 * opts['cost_rtol']:g} % of the continuous optimum (fine-grid "
        f"reference), (b) continuous-time separation >= r (1 - {opts['separation_rtol']:g}), "
        "between steps on the exact ZOH response. Times: the wall time of the whole call per "
        f"encounter (the fastest of {opts['passes']} passes over the encounters in order), median "
        "[p10, p90]. *solver's own*: the solver's own reported time summed over every solver call "
        "of the whole call (for the planner `call_parts`' *solver*: the side search's QPs and the "
        "resolve check's relaxation QP; the result's `timings[\"solver\"]` counts the search's "
        "only), each call's report clipped to the wall time around that call; *outside solver*: "
        "the median over the encounters of (whole call - solver's own) / whole call "
        "(`cvxavoid.bench.outside_solver_fraction`, in [0, 1]). Each baseline is at the coarsest "
        "resolution found that meets (a) and (b) on every encounter: the levels in order up to the "
        f"first that qualifies, then bisection to within {100 * REFINE_RTOL:g} % of the finest "
        "failing one (`baselines.coarsest_passing`). */ fast planner*: median / the "
        "fast planner's median whole call. For ipopt, cost error and separation are over the "
        "encounters where it found the certified optimum of its grid; *worse local* counts the "
        f"others (cost above that optimum by more than {100 * WORSE_RTOL:g} %).",
        "",
        "## Side by side",
        "",
        *_side_by_side(report, library=False),
        "",
        "## Issue 15's targets (fast planner, whole call)",
        "",
        "Each ratio is against the baseline at the coarsest resolution found meeting (a) and (b) on "
        "every encounter (*against*; for ipopt, every encounter where it reached its grid's "
        "certified optimum). A target is not established (*met* -) where that baseline qualified "
        "at no resolution tried or the fast planner itself misses (a) or (b) on an encounter.",
        "",
        "| scenario | target | against | measured | met |",
        "|---|---|---|---|---|",
        *(f"| {t['scenario']} | {t['target']} | {t['against']} | {t['measured'] or '-'} | "
          f"{_verdict(t['met'], t['note'])} |"
          for t in targets(report)),
    ]
    if any(sc.get("library") for sc in report["scenarios"]):
        lines += [
            "",
            "## The library's query path",
            "",
            "Encounters in the `simulation2` preset library's domain (vertical maneuver, one "
            "co-altitude intruder, r / |v_r| = 5 s), perturbed in position only. *library query*: "
            "the whole `Library.query` call (map, interpolate, restore safety, verify, result); its "
            "cost and separation are computed independently of the query "
            "(`library_plan_check`: exact cost of the plan, exact continuous-time distance to the "
            "intruder track). The library is verified, not certified optimal. The query solves no "
            "QP (*solver's own*, *outside solver*: -); an encounter the library cannot serve is "
            "solved online inside the call (*solved online*). Its passes are "
            f"{LIBRARY_PASS_GAP_S:g} s apart. */ library query*: median / the query's median.",
            "",
            *_side_by_side(report, library=True),
            "",
            "### The query against each method (whole call)",
            "",
            "*ratio*: the method's median whole call / the query's, each baseline at the coarsest "
            "resolution found meeting (a) and (b) on every encounter (*against*). *equal accuracy "
            "and safety*: yes only where the query and the method both meet (a) and (b) on every "
            "encounter; otherwise the ratio is not at equal accuracy, and why.",
            "",
            "| scenario | method | against | ratio | equal accuracy and safety |",
            "|---|---|---|---|---|",
            *(f"| {c['scenario']} | {c['method']} | {c['against']} | {_ratio(c['ratio'])} | "
              f"{'yes' if c['equal'] else 'no (' + c['note'] + ')'} |"
              for c in library_comparisons(report)),
        ]
        for sc in report["scenarios"]:
            q = next((r for r in sc["planners"] if r["kind"] == "library"), None)
            if q is not None:
                lines.append("")
                lines.append(
                    f"{sc['scenario']}: query kernel {_ms(q['query_time']['median'])} median, result "
                    f"assembly {_ms(q['result_time']['median'])}, whole call on the first pass "
                    f"{_ms(q['wall_first_pass']['median'])}; cost error vs the reference median "
                    f"{_pct(q['cost_error_median'])}, max {_pct(q['cost_error_max_abs'])}, "
                    f"{q['within_cost_rtol']} of {sc['encounters']} within (a); largest input excess "
                    f"{q['input_excess_max']:.2g} N; {q['fallbacks']} solved online.")
    lines += [
        "",
        "## Where the planner's whole call goes",
        "",
        "Median of each part over the encounters (share of the summed wall time in brackets), "
        "timed by `cvxavoid.bench.call_parts` around the planner's own methods; the parts are "
        "exclusive and add up to the whole call:",
        "",
        *(f"- *{k}*: {v}" for k, v in (report.get("call_parts") or CALL_PARTS).items()),
        "",
        *_parts_table(report),
    ]
    for sc in report["scenarios"]:
        r = sc["safety_distance"]
        fast = sc["planners"][0]
        lines += [
            "",
            f"## {sc['scenario']} ({sc['maneuver']}, r = {r:g} m): search over N",
            "",
            f"Planner parts (fast path, medians): side search {_ms(fast['search']['median'])}, "
            f"verification {_ms(fast['verify']['median'])}, QP solver over every QP of the call "
            f"(`call_parts`' solver) {_ms(fast['solver_time']['median'])}, of which the side "
            f"search's QPs (`timings[\"solver\"]`) {_ms(fast['search_solver_time']['median'])}. References: "
            f"{sc['reference_time_s']:.1f} s for {sc['encounters']} encounters.",
            "",
            "| baseline | grid | max cost error | median cost error | min separation | median call | "
            "failures | worse local / below | (a) | (b) |",
            "|" + "---|" * 10,
        ]
        for row in sorted(sc["baselines"], key=lambda x: (BASELINES.index(x["method"]), x["n_steps"])):
            if "error" in row:
                lines.append(f"| {row['method']} | {_resolution(row)} | error: {row['error']} |||||||| ")
                continue
            wl = ("-" if row.get("worse_local") is None
                  else f"{row['worse_local']} / {row['below_certified']}")
            if row.get("worse_local"):
                wl += f" (worst {_pct(row['cost_error_max_abs_all'], '+.0f')})"
            note = f" ({row['note']})" if row.get("note") else ""
            lines.append(
                f"| {row['method']} | {_resolution(row)} | {_pct(row['cost_error_max_abs'])} "
                f"| {_pct(row['cost_error_median'])} | {_sep(row['min_separation'], r)} "
                f"| {_spread_ms(row['wall'])}{note} | {row['failures']} | {wl} "
                f"| {'yes' if row['meets_cost'] else 'no'} | {'yes' if row['meets_separation'] else 'no'} |"
            )
        lines.append("")
        lines.append("Chosen (coarsest N found meeting (a) and (b) on every encounter, all solved; "
                     f"bisected to within {100 * REFINE_RTOL:g} % of the finest failing level): "
                     + ", ".join(_chosen(b, n, sc.get("search", {}).get(b)) for b, n in sc["chosen"].items()))
    m = report["machine"]
    lines += ["", "## Machine and load", "",
              f"load average at start {m.get('loadavg_at_start')}, at end {m.get('loadavg_at_end')}; "
              f"run took {report['elapsed_s']:.0f} s.", "", "```", json.dumps(m, indent=1), "```", "",
              "Peers considered: " + "; ".join(f"{k}: {v}" for k, v in opts["peers_tried"].items()), ""]
    return "\n".join(lines)


def write_outputs(report: dict, json_path: str | None = None, markdown: str | None = None) -> list[str]:
    """Write the report as JSON and / or markdown (atomically). Returns the paths written."""
    written = []
    if json_path:
        atomic_write(json_path, lambda fh: json.dump(report, fh, indent=1))
        written.append(json_path)
    if markdown:
        atomic_write(markdown, lambda fh: fh.write(render_markdown(report)))
        written.append(markdown)
    return written


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: ``[--quick] [--encounters K] [--seed S] [--scenario NAME]... [--library DIR]
    [--steps N ...] [--dt-fine DT ...] [--baseline NAME]... [--passes P] [--json PATH]
    [--markdown PATH] [--quiet]`` (the arguments of :func:`run`; ``--library`` a built
    ``simulation2`` preset library, ``--quiet`` no progress on stderr). Prints the markdown."""
    ap = argparse.ArgumentParser(
        prog="python -m benchmarks.run baselines",
        description="The planner's whole call against practitioners' baselines on exact ZOH grids.",
    )
    ap.add_argument("--quick", action="store_true", help="vertical crossing, 2 encounters, N in (25, 100)")
    ap.add_argument("--encounters", type=int, help="perturbed encounters per scenario (default 21)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scenario", action="append",
                    help=f"bundled scenario or one of {LIBRARY_SCENARIOS} (repeatable; default: "
                         f"{SCENARIOS} and those)")
    ap.add_argument("--library", metavar="DIR",
                    help="a built simulation2 preset library (default: built for the run, ~15 s)")
    ap.add_argument("--steps", type=int, nargs="+", help=f"uniform step counts to search (default {N_STEPS})")
    ap.add_argument("--dt-fine", type=float, nargs="+", help=f"piqp-graded fine steps (default {DT_FINE})")
    ap.add_argument("--baseline", action="append", choices=BASELINES, help="only this baseline (repeatable)")
    ap.add_argument("--passes", type=int, help="passes over the encounters (default 3; fastest counts)")
    ap.add_argument("--json", metavar="PATH", help="write the report as JSON")
    ap.add_argument("--markdown", metavar="PATH", help="write the tables as markdown")
    ap.add_argument("--quiet", action="store_true", help="no progress on stderr")
    args = ap.parse_args(argv)
    report = run(args.quick, args.encounters, args.seed, args.scenario, args.steps, args.dt_fine,
                 tuple(args.baseline or BASELINES), passes=args.passes,
                 log=(lambda s: None) if args.quiet else None, library=args.library)
    print(render_markdown(report))
    write_outputs(report, args.json, args.markdown)
    return 0
