"""Sequential convex programming (SCP) for the free maneuver: all three translational channels.

When the own UAV may use the along-track, lateral and vertical channels of eq. (1) at once, the
keep-out ``|p(t) - q_i(t)| >= r`` (``p`` the deviation from the planned route in route axes,
``q_i`` intruder i relative to the planned position) is the outside of a ball and stays
nonconvex. :func:`solve_free` solves it by a sequence of convex QPs on one shared LG mesh.

The convex subproblem
---------------------
The three channels are transcribed on the same multi-interval mesh (fine segments over the
union of the lateral and vertical keep-out windows, the one-sided planner's
:func:`cvxavoid.transcription.discretization.discretize` with every channel), each
with its own nondimensionalization; the cost is the sum of the channel costs (DESIGN.md).
The keep-out is imposed wherever the own UAV could come within reach of an intruder (the
times at which the intruder is within ``2 r`` of the *planned* position, padded), in rows
linearized about the previous iterate ``p_k`` as tangent half-spaces
``n . (p(t) - q(t)) >= r`` with ``n = (p_k(t) - q(t)) / |p_k(t) - q(t)|``:

* at every **sample time** and at three interior nodes of every sample interval (the samples
  are ~0.06 s apart in the fine region, the nodes 0.015 s): since ``|x| >= n . x`` each
  half-space lies outside the ball, a convex **inner** approximation, so every iterate keeps
  the true separation at all samples and nodes; the previous iterate satisfies its own
  tangent rows, so (the cost being exact) a subproblem never costs more than its centre;
* at the **closest approach inside each interval** ``t*`` of the previous iterate (the
  minimum of ``|p_k(t) - q(t)|`` on a degree-4 interpolant of the path through the five nodes
  of the interval; the row is a DPP-parametric combination of the five node rows). Without
  it a path dips between samples by ``(v dt)^2 / 8r``, ~1 mm at the 40 m/s relative speeds
  of free maneuvers. At a fixed point of the iteration these rows sit at the interval minima,
  so fixed points are KKT points of the continuous-time problem (an earlier version bounded
  the chord of each interval with one normal at both ends: an exact inner approximation, but
  it cannot let the point of tangency slide along the chord and stalled at spurious fixed
  points 2 % above the NLP optimum). Between iterations the minima move by second-order
  amounts; a run is converged only when the violation at the samples and interval minima is
  below ``DIP_RTOL r`` (1e-5 r), and the continuous-time verification
  (:func:`cvxavoid.verification.verify.verify_plan`) of the result decides whether to polish (more plain
  iterations) or re-sample (a dip outside the sampled regions).

A box trust region ``|p(t_j) - p_k(t_j)| <= Delta`` on the deviation (every ``TR_STRIDE``-th
sample) limits the step; it starts at r / 2 and doubles (up to 4 r) whenever the step reaches
it. The inner approximation converges linearly, slowly where the cost is nearly flat along the
keep-out sphere (rotating the passing direction); the linearization point is therefore
Anderson-accelerated (safeguarded: an accelerated subproblem is accepted only if it does not
cost more than the current iterate). Iterations stop when the relative cost change, the step
and the keep-out violation are all below tolerance, or after ``max_iter``; the reason is
recorded.

Starts and what is guaranteed
-----------------------------
SCP converges to a local optimum (a KKT point) of the discretized free problem, whose basin
depends on the start: on a near head-on encounter the free problem has two local optima 44 %
apart. :func:`solve_free` therefore starts from **every** feasible one-sided plan
(:func:`cvxavoid.api.plan` with the lateral and vertical maneuver and each forced side,
and each side combination when there are several intruders), iterates each a few times
(``screen_iter``), continues the best ones (within ``screen_ratio``, at most ``screen_keep``)
to convergence and keeps the best. The returned
plan is never worse than the best one-sided plan (if no SCP run improves on it, that plan
itself is returned: it is a feasible free maneuver). The result is **not** a certified global
optimum; :mod:`cvxavoid.evidence.certify` compares it with a multi-start nonconvex NLP.

The status is ``optimal`` only when the winning run met its convergence test; a run cut short
(``max_iter``) or stopped by a failed subproblem gives ``not_converged``, with the best
feasible plan found. ``certificate["checks"]`` records what was checked about the plan and its
run (convergence, the continuous-time verification of the plan, the largest keep-out
violation of any iterate at its samples and interval nodes, a non-increasing recorded cost, no
worse than the best one-sided plan), and ``certificate["guarantee"]`` states those results,
nothing more: the iterates themselves are not verified over continuous time.

Side of a free maneuver
-----------------------
For a free plan, ``side[i]`` is defined geometrically: at the time of closest approach of the
plan to intruder i, the own UAV's position relative to the intruder, ``p - q_i``, is projected
on the lateral and vertical route axes; the side is ``left``/``right`` if the lateral
component is the larger in magnitude, else ``up``/``down`` (by its sign). The full unit
direction is in ``certificate["passing_directions"]``.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np
import scipy.sparse as sp

from cvxavoid.convex.planner import Planner
from cvxavoid.convex.problem import constant_bounds, solver_options
from cvxavoid.encounter.analysis import analyze
from cvxavoid.encounter.geometry import KeepOut, RelativeTrack, keepout, relative_tracks, route_frame
from cvxavoid.exceptions import ProblemError
from cvxavoid.jsonable import jsonable as _clean
from cvxavoid.result import PlanResult
from cvxavoid.scenario import Scenario, Track, has_heading
from cvxavoid.status import INFEASIBLE, INFEASIBLE_INACCURATE, NOT_CONVERGED, OPTIMAL, SOLVER_ERROR
from cvxavoid.transcription.collocation import Transcription
from cvxavoid.transcription.discretization import Discretization, discretize, uniform_samples
from cvxavoid.transcription.mesh import merge_intervals
from cvxavoid.transcription.model import CHANNELS, ChannelModel, channel_model
from cvxavoid.transcription.scaling import ChannelScaling, channel_scaling
from cvxavoid.transcription.trajectory import ChannelTrajectory
from cvxavoid.verification.verify import (
    DENSE_SAMPLES,
    Verification,
    deviation_function,
    dip_times,
    verify_plan,
)

__all__ = [
    "FreeProblem",
    "FreePlanResult",
    "Iterate",
    "SCPIteration",
    "SCPRun",
    "one_sided_starts",
    "passing_sides",
    "run_scp",
    "solve_free",
]

#: Output samples of the trajectory in a result (as the one-sided planner).
OUTPUT_SAMPLES = 1201
#: Initial and largest trust-region half-width on the deviation, in safety distances.
TRUST_RADIUS = 0.5
TRUST_RADIUS_MAX = 4.0
#: The trust region bounds the deviation at every TR_STRIDE-th sample time (fewer QP rows; a
#: degree-6 segment polynomial is held by its values at a few points).
TR_STRIDE = 4
#: Plain iterations of a polishing round (when the result dips between samples).
POLISH_ITER = 4
#: Rounds of re-sampling where the continuous-time check finds a dip below r.
MAX_REFINEMENTS = 3
#: A run has converged only when its keep-out violation (samples and interval minima) is at
#: most DIP_RTOL r; a dip below r (1 - DIP_RTOL) over continuous time in the result triggers a
#: re-sampling round. (The verification's own tolerance, SEPARATION_RTOL, is 1e-4.)
DIP_RTOL = 1e-5
#: Most intruders whose side combinations are all used as starts (2^k per channel).
MAX_COMBINATION_INTRUDERS = 3
#: Nodes of each sample interval (fractions of it) on which the path is interpolated to find
#: its closest approach inside the interval.
NODE_FRACTIONS = np.linspace(0.0, 1.0, 5)
#: Points of the search for the closest approach inside an interval.
SEARCH_POINTS = 65
#: Interior nodes (indices into NODE_FRACTIONS) that also get their own tangent rows.
INTERIOR = (1, 2, 3)
#: Memory of the Anderson acceleration of the linearization point (see run_scp).
ANDERSON_MEMORY = 4
#: Axis -> channel name (route axes: 0 along-track, 1 lateral / left, 2 vertical / up).
AXIS_CHANNEL = dict(enumerate(CHANNELS))
#: Default most SCP iterations per start (``max_iter`` of :func:`solve_free` and :func:`run_scp`).
MAX_ITER = 30
#: The recorded costs of a run count as non-increasing when no iterate costs more than its
#: predecessor by this relative amount (the QP tolerance and the second-order motion of the
#: interval minima).
COST_INCREASE_RTOL = 1e-5
#: The inner approximation holds at the samples and interval nodes when no iterate violates
#: the keep-out there by more than this fraction of r (the QP's feasibility tolerance).
SAMPLE_VIOLATION_RTOL = 1e-7


# ---------------------------------------------------------------------------------------------
# Records
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Iterate:
    """Scaled deviations (units of r, route axes) of one trajectory where the SCP needs them.

    Attributes
    ----------
    at_samples : ndarray (K, 3)
        At the sample times (trust-region centre and sample rows).
    at_nodes : ndarray (NODES, m, 3)
        At the interval nodes (fractions ``NODE_FRACTIONS`` of each of the m intervals).
    """

    at_samples: np.ndarray
    at_nodes: np.ndarray

    def vector(self) -> np.ndarray:
        """Both arrays, flattened (the fixed-point variable of the acceleration)."""
        return np.concatenate([self.at_samples.ravel(), self.at_nodes.ravel()])

    def like(self, v: np.ndarray) -> Iterate:
        """An Iterate of the same shapes from a flattened vector."""
        k = self.at_samples.size
        return Iterate(v[:k].reshape(self.at_samples.shape), v[k:].reshape(self.at_nodes.shape))


@dataclass(frozen=True)
class SCPIteration:
    """One SCP iteration.

    Attributes
    ----------
    iteration : int
        1 for the first QP (linearized about the start).
    cost : float
        SI cost of the new iterate.
    step : float
        Largest change of the deviation at a sample time (m).
    max_violation : float
        Largest violation of the true keep-out ``r - |p - q|`` at the samples and the interval
        minima (m, >= 0).
    trust_radius : float
        Trust-region half-width used (m).
    status : str
        QP status.
    solve_time : float
        Wall time of the QP solve(s) of this iteration (s).
    extrapolation : float
        How far (m) the accepted, accelerated linearization point was from the iterate (0: the
        iterate itself).
    qp_solves : int
        QPs solved in this iteration (2 when an accelerated linearization was rejected).
    sample_violation : float
        Largest violation at the samples and interval nodes only (m): where the inner
        approximation holds exactly, so this is zero up to the QP tolerance.
    """

    iteration: int
    cost: float
    step: float
    max_violation: float
    trust_radius: float
    status: str
    solve_time: float
    extrapolation: float = 0.0
    qp_solves: int = 1
    sample_violation: float = 0.0

    def to_dict(self) -> dict:
        """JSON-friendly dict."""
        return _clean({k: getattr(self, k) for k in self.__dataclass_fields__})


@dataclass
class SCPRun:
    """SCP from one start.

    Attributes
    ----------
    start : str
        Label of the start (e.g. ``"lateral:right"``).
    start_cost : float
        Cost of the start plan (its own, certified one-sided discretization).
    cost : float
        Cost of the last accepted iterate (nan if none).
    history : list of SCPIteration
    stop_reason : str
        Why the iterations stopped, in words.
    converged : bool
        Stopped on the cost-change and step tolerances.
    z : dict of ndarray or None
        Scaled solution per axis of the last accepted iterate.
    """

    start: str
    start_cost: float
    cost: float = float("nan")
    history: list[SCPIteration] = field(default_factory=list)
    stop_reason: str = ""
    converged: bool = False
    z: dict[int, np.ndarray] | None = None
    #: resumable state: current iterate, previous endpoint deviations, last step vector,
    #: trust-region half-width (scaled), whether the run has finished
    _cur: Iterate | None = field(default=None, repr=False)
    _pairs: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list, repr=False)
    _delta: float = field(default=TRUST_RADIUS, repr=False)
    _polish: bool = field(default=False, repr=False)
    finished: bool = False

    @property
    def iterations(self) -> int:
        """Number of QPs solved."""
        return len(self.history)

    def to_dict(self) -> dict:
        """JSON-friendly summary (without the solution)."""
        return _clean(
            {
                "start": self.start,
                "start_cost": self.start_cost,
                "cost": self.cost,
                "iterations": self.iterations,
                "converged": self.converged,
                "stop_reason": self.stop_reason,
            }
        )


@dataclass
class FreePlanResult(PlanResult):
    """A :class:`~cvxavoid.result.PlanResult` of a free maneuver with the SCP history.

    Attributes
    ----------
    history : list of SCPIteration
        Iterations of the run that produced the plan (empty if a one-sided plan was kept).
    runs : list of SCPRun
        Every SCP run (one per start).
    stop_reason : str
        Why the winning run stopped.
    problem : FreeProblem or None
        The discretization the SCP ran on (for :class:`cvxavoid.evidence.nlp.FreeNLP`).
    """

    history: list[SCPIteration] = field(default_factory=list)
    runs: list[SCPRun] = field(default_factory=list, repr=False)
    stop_reason: str = ""
    problem: FreeProblem | None = field(default=None, repr=False)

    def to_dict(self, trajectory: bool = True, samples: int | None = None) -> dict:
        """As :meth:`PlanResult.to_dict`, plus ``history`` and ``stop_reason``."""
        out = super().to_dict(trajectory, samples)
        out["history"] = [h.to_dict() for h in self.history]
        out["stop_reason"] = self.stop_reason
        return out


# ---------------------------------------------------------------------------------------------
# The shared-mesh problem
# ---------------------------------------------------------------------------------------------
def _quadratic_window(track: RelativeTrack, radius: float, horizon: float) -> tuple[float, float] | None:
    """Times in [0, T] with ``|q(t)| < radius`` (closed form), or None."""
    q0, w = track.q0, track.w
    a, b, c = float(w @ w), 2.0 * float(q0 @ w), float(q0 @ q0) - radius**2
    if a == 0.0:
        return (0.0, horizon) if c < 0 else None
    disc = b * b - 4 * a * c
    if disc <= 0:
        return None
    sq = math.sqrt(disc)
    lo, hi = max((-b - sq) / (2 * a), 0.0), min((-b + sq) / (2 * a), horizon)
    return (lo, hi) if hi > lo else None


class FreeProblem:
    """The free-maneuver discretization and its parametric (DPP) SCP subproblem.

    Parameters
    ----------
    scenario : Scenario
        The encounter; its maneuver is ignored (all three channels are used).
    solver : {"CLARABEL", "OSQP"}
        QP solver.
    reach : float, optional
        The keep-out of intruder i is imposed at the times where the intruder comes within
        ``r + reach`` of the *planned* position (default ``r``); a plan whose deviation
        exceeds ``reach`` elsewhere is caught by the continuous-time check and re-sampled.
    extra_regions : mapping int -> list of (t0, t1), optional
        Additional sampled time regions per intruder (used by the re-sampling rounds).

    Notes
    -----
    Layout: one scaled variable vector per axis (0 along-track, 1 lateral, 2 vertical), each a
    :class:`~cvxavoid.transcription.collocation.Transcription` of its channel on the shared mesh. All
    channels use the safety distance as length unit, so the scaled deviation of every axis is
    in units of r.
    """

    def __init__(
        self,
        scenario: Scenario,
        *,
        solver: str = "CLARABEL",
        reach: float | None = None,
        extra_regions: dict[int, list[tuple[float, float]]] | None = None,
    ) -> None:
        t_build = time.perf_counter()
        self.scenario = scenario
        self.solver = solver.upper()
        if self.solver not in cp.installed_solvers():
            raise ProblemError(
                f"solver: {self.solver!r} is not installed; installed: {cp.installed_solvers()}"
            )
        r, T = scenario.safety_distance, scenario.horizon
        self.radius, self.horizon = r, T
        self.frame = route_frame(scenario)
        self.tracks = relative_tracks(scenario, self.frame)
        self.models: dict[int, ChannelModel] = {
            ax: channel_model(scenario.vehicle, ch, scenario.input_limits) for ax, ch in AXIS_CHANNEL.items()
        }
        self.scalings: dict[int, ChannelScaling] = {
            ax: channel_scaling(m, scenario.weights, r) for ax, m in self.models.items()
        }
        self.keepouts: dict[int, list[KeepOut]] = {
            ax: [k for i, tr in enumerate(self.tracks) if (k := keepout(tr, i, ax, r, T)) is not None]
            for ax in (1, 2)
        }
        self.reach = r if reach is None else float(reach)
        self.disc = self._discretize()
        self.mesh = self.disc.mesh
        self.options = {k: v for k, v in self.disc.options.items() if k != "keepout"}
        self.transcriptions = {
            ax: Transcription(m, self.mesh, self.scalings[ax]) for ax, m in self.models.items()
        }
        self.cost_ref = self.scalings[1].cost_scale
        self.regions = self._regions(extra_regions or {})
        self._samples()
        self._build()
        self.build_time = time.perf_counter() - t_build

    # ------------------------------------------------------------------ discretization
    def _discretize(self) -> Discretization:
        """The shared mesh of the three channels (:func:`cvxavoid.transcription.discretization.discretize`,
        as the one-sided planner's, with every channel model and the lateral and vertical
        keep-outs)."""
        kos = self.keepouts[1] + self.keepouts[2]
        return discretize(self.scenario, [self.models[ax] for ax in sorted(self.models)], kos)

    def _regions(self, extra: dict[int, list[tuple[float, float]]]) -> list[list[tuple[float, float]]]:
        """Per intruder, the merged time regions on which its keep-out is imposed."""
        pad = self.disc.pad
        out = []
        for i, tr in enumerate(self.tracks):
            parts = list(extra.get(i, []))
            win = _quadratic_window(tr, self.radius + self.reach, self.horizon)
            if win is not None:
                parts.append(win)
            out.append(merge_intervals([(max(0.0, a - pad), min(self.horizon, b + pad)) for a, b in parts]))
        return out

    def _samples(self) -> None:
        mesh = self.mesh
        covered = merge_intervals([reg for regs in self.regions for reg in regs])
        t = uniform_samples(mesh, covered, self.options["samples_per_segment"], self.disc.spacing)
        self.sample_t, self.sample_seg = mesh.sample_points(t)
        # interval endpoints, per intruder, inside its regions; each interval lies in one segment
        t_l, t_r, seg, owner = [], [], [], []
        for i, regs in enumerate(self.regions):
            for a, b in regs:
                sel = t[(t >= a - 1e-12) & (t <= b + 1e-12)]
                if len(sel) < 2:
                    continue
                t_l.append(sel[:-1])
                t_r.append(sel[1:])
                seg.append(mesh.segment_of(0.5 * (sel[:-1] + sel[1:])))
                owner.append(np.full(len(sel) - 1, i))
        cat = (lambda x, dt: np.concatenate(x) if x else np.zeros(0, dtype=dt))  # noqa: E731
        self.t_left, self.t_right = cat(t_l, float), cat(t_r, float)
        self.interval_seg, self.interval_owner = cat(seg, int), cat(owner, int)
        m, r = len(self.t_left), self.radius
        self.t_nodes = self.t_left[None, :] + NODE_FRACTIONS[:, None] * (self.t_right - self.t_left)[None, :]
        self.q_nodes = np.zeros((len(NODE_FRACTIONS), m, 3))
        for i, track in enumerate(self.tracks):
            sel = np.flatnonzero(self.interval_owner == i)
            self.q_nodes[:, sel] = track.at(self.t_nodes[:, sel]) / r
        # sample rows: every sample inside an intruder's regions
        s_idx, s_owner = [], []
        for i, regs in enumerate(self.regions):
            inside = np.zeros(len(self.sample_t), dtype=bool)
            for a, b in regs:
                inside |= (self.sample_t >= a - 1e-12) & (self.sample_t <= b + 1e-12)
            s_idx.append(np.flatnonzero(inside))
            s_owner.append(np.full(int(inside.sum()), i))
        self.row_sample, self.row_owner = cat(s_idx, int), cat(s_owner, int)
        self.q_samples = np.zeros((len(self.row_sample), 3))
        for i, track in enumerate(self.tracks):
            sel = self.row_owner == i
            self.q_samples[sel] = track.at(self.sample_t[self.row_sample[sel]]) / r
        # Lagrange basis of the node interpolant at the search points (fractions of the interval)
        from cvxavoid.transcription.lg import interpolation_matrix

        self.search_basis = interpolation_matrix(
            2.0 * NODE_FRACTIONS - 1.0, np.linspace(-1.0, 1.0, SEARCH_POINTS)
        )

    def state_bounds(self, ax: int) -> list[tuple[sp.spmatrix, float, float]]:
        """Constant bounds of channel ``ax`` as the core imposes them
        (:func:`cvxavoid.convex.problem.constant_bounds`)."""
        return constant_bounds(self.transcriptions[ax], self.options, self.scenario.attitude_limit)

    # ------------------------------------------------------------------ the parametric QP
    def _build(self) -> None:
        K, m = len(self.sample_t), len(self.t_left)
        n_nodes = len(NODE_FRACTIONS)
        Ms = len(self.row_sample)
        self.tr_idx = np.unique(np.r_[np.arange(0, K, TR_STRIDE), K - 1]) if K else np.zeros(0, dtype=int)
        seg_nodes = np.tile(self.interval_seg, n_nodes)
        self.z: dict[int, cp.Variable] = {}
        self.E: dict[int, sp.csr_matrix] = {}
        self.N: dict[int, list[sp.csr_matrix]] = {}
        self.center: dict[int, cp.Parameter] = {}
        self.sample_normal: dict[int, cp.Parameter] = {}
        self.node_weight: dict[int, list[cp.Parameter]] = {}
        self.node_normal: dict[int, list[cp.Parameter]] = {}
        self.node_rhs = [cp.Parameter(m, value=-np.ones(m)) for _ in INTERIOR]
        keep_n = {f: 0 for f in INTERIOR}
        self.delta = cp.Parameter(nonneg=True, value=TRUST_RADIUS)
        self.sample_rhs = cp.Parameter(Ms, value=-np.ones(Ms))
        self.interval_rhs = cp.Parameter(m, value=-np.ones(m))
        cons, cost, keep_s, keep_i = [], 0, 0, 0
        for ax, tr in self.transcriptions.items():
            z = self.z[ax] = cp.Variable(tr.n_vars)
            self.E[ax] = E = tr.state_rows(self.sample_t, segments=self.sample_seg)
            rows_nodes = tr.state_rows(self.t_nodes.ravel(), segments=seg_nodes)
            self.N[ax] = [rows_nodes[f * m : (f + 1) * m] for f in range(n_nodes)]
            lo_u, hi_u = tr.model.input_bounds
            S_u = tr.input_selector()
            cons += [tr.A_eq @ z == tr.b_eq]
            cons += [S_u @ z >= tr.scaling.input(lo_u), S_u @ z <= tr.scaling.input(hi_u)]
            for rows, lo_s, hi_s in self.state_bounds(ax):
                cons += [rows @ z >= lo_s, rows @ z <= hi_s]
            self.center[ax] = c = cp.Parameter(len(self.tr_idx), value=np.zeros(len(self.tr_idx)))
            if K:
                E_tr = E[self.tr_idx]
                cons += [E_tr @ z - c <= self.delta, c - E_tr @ z <= self.delta]
            self.sample_normal[ax] = n_s = cp.Parameter(Ms, value=np.zeros(Ms))
            if Ms:
                keep_s = keep_s + cp.multiply(n_s, E[self.row_sample] @ z)
            self.node_weight[ax] = ws = [cp.Parameter(m, value=np.zeros(m)) for _ in range(n_nodes)]
            self.node_normal[ax] = nn = [cp.Parameter(m, value=np.zeros(m)) for _ in INTERIOR]
            if m:
                for w, rows in zip(ws, self.N[ax], strict=True):
                    keep_i = keep_i + cp.multiply(w, rows @ z)
                for f, par in zip(INTERIOR, nn, strict=True):
                    keep_n[f] = keep_n[f] + cp.multiply(par, self.N[ax][f] @ z)
            weight = self.scalings[ax].cost_scale / self.cost_ref
            cost = cost + weight * 0.5 * cp.quad_form(z, tr.cost_matrix(), assume_PSD=True)
        if Ms:
            cons.append(keep_s >= self.sample_rhs)
        if m:
            cons.append(keep_i >= self.interval_rhs)
            cons += [keep_n[f] >= rhs for f, rhs in zip(INTERIOR, self.node_rhs, strict=True)]
        self.problem = cp.Problem(cp.Minimize(cost), cons)
        if not self.problem.is_dcp(dpp=True):  # pragma: no cover - structural guarantee
            raise ProblemError("internal: SCP subproblem is not DPP")
        self.P = {ax: tr.cost_matrix() for ax, tr in self.transcriptions.items()}

    # ------------------------------------------------------------------ evaluation
    def cost(self, z: dict[int, np.ndarray]) -> float:
        """SI cost (sum over channels) of scaled solutions per axis."""
        return float(sum(self.scalings[ax].unscale_cost(0.5 * z[ax] @ (self.P[ax] @ z[ax])) for ax in z))

    def deviations(self, z: dict[int, np.ndarray]) -> Iterate:
        """Scaled deviations (units of r) of a solution at the samples and interval nodes."""
        at_s = np.column_stack([self.E[ax] @ z[ax] for ax in range(3)])
        at_n = np.stack([np.column_stack([self.N[ax][f] @ z[ax] for ax in range(3)])
                         for f in range(len(NODE_FRACTIONS))])  # fmt: skip
        return Iterate(at_s, at_n.reshape(len(NODE_FRACTIONS), len(self.t_left), 3))

    def deviations_of(self, dev: Callable[[np.ndarray], np.ndarray]) -> Iterate:
        """Scaled deviations of a trajectory given as ``dev(t) -> (len(t), 3)`` (m)."""
        r = self.radius
        at_n = dev(self.t_nodes.ravel()) / r
        return Iterate(dev(self.sample_t) / r, at_n.reshape(len(NODE_FRACTIONS), len(self.t_left), 3))

    def interval_minima(self, it: Iterate) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Closest approach inside each interval on the node interpolant.

        Returns
        -------
        dist : ndarray (m,)
            Smallest distance to the interval's intruder (units of r).
        weights : ndarray (m, NODES)
            Interpolation weights of the nodes at the minimizing time.
        g : ndarray (m, 3)
            ``p - q`` there (units of r).
        """
        m = len(self.t_left)
        if not m:
            return np.zeros(0), np.zeros((0, len(NODE_FRACTIONS))), np.zeros((0, 3))
        B = self.search_basis  # (S, NODES)
        g_fine = np.einsum("sf,fmc->smc", B, it.at_nodes - self.q_nodes)  # q is linear: exact
        d = np.linalg.norm(g_fine, axis=2)  # (S, m)
        j = np.argmin(d, axis=0)
        cols = np.arange(m)
        return d[j, cols], B[j], g_fine[j, cols]

    def min_distance(self, it: Iterate) -> float:
        """Smallest distance (units of r) at the samples, nodes and inside the intervals."""
        dist = self.interval_minima(it)[0]
        return float(min(dist.min(initial=np.inf), self.node_distance(it)))

    def node_distance(self, it: Iterate) -> float:
        """Smallest distance (units of r) at the samples and interval nodes only: the points
        where the inner approximation holds exactly."""
        ds = np.linalg.norm(it.at_samples[self.row_sample] - self.q_samples, axis=1)
        dn = np.linalg.norm(it.at_nodes - self.q_nodes, axis=2)
        return float(min(ds.min(initial=np.inf), dn.min(initial=np.inf)))

    def linearize(self, it: Iterate) -> dict:
        """Parameter values of the keep-out rows linearized about ``it`` (see module docstring)."""
        g = it.at_samples[self.row_sample] - self.q_samples
        n_s = g / np.maximum(np.linalg.norm(g, axis=1), 1e-12)[:, None]
        rhs_s = 1.0 + np.einsum("ij,ij->i", n_s, self.q_samples)
        _, w, g_i = self.interval_minima(it)
        n_i = g_i / np.maximum(np.linalg.norm(g_i, axis=1), 1e-12)[:, None]
        q_i = np.einsum("mf,fmc->mc", w, self.q_nodes)
        rhs_i = 1.0 + np.einsum("ij,ij->i", n_i, q_i)
        g_n = it.at_nodes[list(INTERIOR)] - self.q_nodes[list(INTERIOR)]  # (3, m, 3)
        n_n = g_n / np.maximum(np.linalg.norm(g_n, axis=2), 1e-12)[..., None]
        rhs_n = 1.0 + np.einsum("fmc,fmc->fm", n_n, self.q_nodes[list(INTERIOR)])
        return {"n_s": n_s, "rhs_s": rhs_s, "n_i": n_i, "w": w, "rhs_i": rhs_i, "n_n": n_n, "rhs_n": rhs_n}

    def solve_subproblem(
        self, center: Iterate, about: Iterate, delta: float
    ) -> tuple[str, dict[int, np.ndarray] | None, float]:
        """One convex subproblem (scaled units).

        Parameters
        ----------
        center : Iterate
            Trust-region centre: the current iterate.
        about : Iterate
            The deviations about which the keep-out is linearized (the current iterate, or an
            accelerated point).
        delta : float
            Trust-region half-width (safety distances).

        Returns
        -------
        status : str
        z : dict axis -> ndarray, or None
        solve_time : float
            Wall time of the QP solve (s).
        """
        lin = self.linearize(about)
        for ax in range(3):
            self.sample_normal[ax].value = lin["n_s"][:, ax].copy()
            self.center[ax].value = center.at_samples[self.tr_idx, ax].copy()
            for f, par in enumerate(self.node_weight[ax]):
                par.value = lin["n_i"][:, ax] * lin["w"][:, f]
            for k, par in enumerate(self.node_normal[ax]):
                par.value = lin["n_n"][k, :, ax].copy()
        for k, par in enumerate(self.node_rhs):
            par.value = lin["rhs_n"][k]
        self.sample_rhs.value = lin["rhs_s"]
        self.interval_rhs.value = lin["rhs_i"]
        self.delta.value = float(delta)
        t0 = time.perf_counter()
        try:
            self.problem.solve(solver=self.solver, **solver_options(self.solver))
            raw = self.problem.status
        except cp.error.SolverError as exc:
            raw = f"solver failed: {exc}"
        elapsed = time.perf_counter() - t0
        if raw == cp.OPTIMAL and all(v.value is not None for v in self.z.values()):
            return OPTIMAL, {ax: np.array(v.value) for ax, v in self.z.items()}, elapsed
        statuses = {cp.INFEASIBLE: INFEASIBLE, cp.INFEASIBLE_INACCURATE: INFEASIBLE_INACCURATE}
        return statuses.get(raw, SOLVER_ERROR), None, elapsed

    def trajectories(self, z: dict[int, np.ndarray]) -> dict[int, ChannelTrajectory]:
        """SI channel trajectories per axis."""
        return {ax: self.transcriptions[ax].unpack(z[ax]) for ax in range(3)}

    def verify(self, trajs: dict[int, ChannelTrajectory]) -> Verification:
        """Continuous-time verification (:func:`cvxavoid.verification.verify.verify_plan`) of a plan."""
        sc = self.scenario
        return verify_plan(trajs, self.models, self.tracks, sc.safety_distance, sc.horizon, sc.attitude_limit)

    def describe(self) -> dict:
        """JSON-friendly summary of the mesh and samples."""
        return self.mesh.describe() | {
            "keepout": "scp_samples_and_interval_minima",
            "samples": int(len(self.sample_t)),
            "keepout_rows": int(len(self.row_sample) + len(self.t_left)),
            "channels": list(CHANNELS),
            "options": self.options,
        }


# ---------------------------------------------------------------------------------------------
# The SCP loop
# ---------------------------------------------------------------------------------------------
def run_scp(
    problem: FreeProblem,
    start: Mapping[int, ChannelTrajectory] | Callable[[np.ndarray], np.ndarray] | SCPRun,
    *,
    label: str = "start",
    start_cost: float = float("nan"),
    max_iter: int = MAX_ITER,
    cost_tol: float = 1e-6,
    step_tol: float = 1e-3,
    trust_radius: float = TRUST_RADIUS,
    accelerate: bool = True,
) -> SCPRun:
    """SCP iterations on ``problem`` from a trajectory ``start`` (or continuing a run).

    Each iteration solves the convex subproblem linearized about the current iterate (see
    the module docstring) and accepts its solution: it keeps the true separation at every
    sample and interval node (inner approximation) and, the current iterate being feasible
    for the subproblem up to the second-order motion of the interval minima, costs no more.
    The scheme converges linearly, slowly when the cost is nearly flat along the keep-out
    sphere; with ``accelerate`` the keep-out is linearized about the type-II Anderson point
    (memory ``ANDERSON_MEMORY``) of the fixed-point map "linearize at x, solve" -- again an
    inner approximation, whatever the point. Its solution is accepted only if it does not
    cost more than the current iterate (else the plain subproblem is solved and the memory
    cleared). Once the cost change and the step are below tolerance, the remaining
    iterations are plain ("polish"), which settles the interval minima until the keep-out
    violation is below ``DIP_RTOL r``.

    Parameters
    ----------
    problem : FreeProblem
    start : mapping axis -> ChannelTrajectory, callable, or SCPRun
        The start: channel trajectories (e.g. a one-sided plan's ``trajectories``),
        ``dev(t) -> (len(t), 3)`` deviation in route axes (m), or an unfinished run of the
        same problem to continue (``max_iter`` more iterations).
    label : str
        Name of the start, for the record.
    start_cost : float
        Cost of the start, for the record.
    max_iter : int
        Most iterations (in this call; default :data:`MAX_ITER`). A run that reaches it without
        meeting the convergence test is not converged (``converged`` False, ``stop_reason``
        says so).
    cost_tol : float
        Relative cost change below which (together with ``step_tol``) the run has converged.
    step_tol : float
        Step (largest deviation change at a sample) below which it has converged, in safety
        distances.
    trust_radius : float
        Initial trust-region half-width, in safety distances; doubled (up to
        ``TRUST_RADIUS_MAX``) whenever the step reaches it.
    accelerate : bool
        Use the safeguarded extrapolation (default True).

    Returns
    -------
    SCPRun
    """
    r = problem.radius
    if isinstance(start, SCPRun):
        run = start
        if run.finished:
            return run
    else:
        run = SCPRun(label, start_cost)
        dev = start if callable(start) else deviation_function(start)
        run._cur, run._delta = problem.deviations_of(dev), trust_radius
    cur, delta = run._cur, run._delta
    cost_k = run.cost if run.z is not None else run.start_cost
    k0 = len(run.history)
    if max_iter > 0:
        run.converged = False  # continuing: converged again only if the test holds again
    for k in range(k0 + 1, k0 + max_iter + 1):
        solves, wall, z, accel = 0, 0.0, None, 0.0
        lin = _anderson(run._pairs) if accelerate and not run._polish else None
        if lin is not None:
            status, z, qp_time = problem.solve_subproblem(cur, cur.like(lin), delta)
            solves, wall = 1, qp_time
            if z is None or (np.isfinite(cost_k) and problem.cost(z) > cost_k):
                z = None
                run._pairs.clear()
            else:
                accel = float(np.max(np.abs(lin - cur.vector()))) * r
        if z is None:
            lin = cur.vector()
            status, z, qp_time = problem.solve_subproblem(cur, cur, delta)
            solves, wall = solves + 1, wall + qp_time
        if z is None:
            run.history.append(
                SCPIteration(k, math.nan, math.nan, math.nan, delta * r, status, wall, 0.0, solves)
            )
            run.stop_reason = f"QP {status} at iteration {k}" + (
                "; kept the previous iterate" if run.z is not None else ""
            )
            run.finished = True
            break
        new = problem.deviations(z)
        run._pairs.append((lin, new.vector()))
        del run._pairs[:-ANDERSON_MEMORY - 1]
        cost = problem.cost(z)
        step = float(np.max(np.abs(new.at_samples - cur.at_samples), initial=0.0))
        viol = max(0.0, 1.0 - problem.min_distance(new)) * r
        viol_s = max(0.0, 1.0 - problem.node_distance(new)) * r
        run.history.append(
            SCPIteration(k, cost, step * r, viol, delta * r, status, wall, accel, solves, viol_s)
        )
        run.z, run.cost = z, cost
        change = abs(cost_k - cost) / max(abs(cost), 1e-12) if np.isfinite(cost_k) else np.inf
        cur, cost_k = new, cost
        small = k > 1 and change <= cost_tol and step <= step_tol
        if small and viol <= DIP_RTOL * r:
            run.converged = run.finished = True
            run.stop_reason = (
                f"converged at iteration {k}: relative cost change {change:.1e} <= {cost_tol:g}, "
                f"step {step * r:.2e} m <= {step_tol * r:.2g} m, keep-out violation {viol:.1e} m"
            )
            break
        if small:
            # cost and step have converged: finish with plain iterations, which settle the
            # interval minima (the acceleration keeps moving them by second-order amounts)
            run._polish = True
        if step >= 0.95 * delta:
            delta = min(2.0 * delta, TRUST_RADIUS_MAX)
    else:
        run.stop_reason = f"iteration limit ({len(run.history)}) reached, not converged"
    run._cur, run._delta = cur, delta
    return run


def _anderson(pairs: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray | None:
    """Anderson-accelerated linearization point from recent (point, QP solution) pairs.

    The plain iteration is the fixed-point map ``x -> G(x)`` (linearize at x, solve); with
    residuals ``f_i = G(x_i) - x_i`` the type-II Anderson point is
    ``G(x_k) - sum_i gamma_i (G(x_{i+1}) - G(x_i))`` with ``gamma`` the least-squares fit of
    ``f_k`` by the residual differences. None with fewer than two pairs.
    """
    if len(pairs) < 2:
        return None
    xs = np.array([p.ravel() for p, _ in pairs])
    gs = np.array([g.ravel() for _, g in pairs])
    fs = gs - xs
    dF = np.diff(fs, axis=0).T
    dG = np.diff(gs, axis=0).T
    gamma, *_ = np.linalg.lstsq(dF, fs[-1], rcond=None)
    if not np.all(np.isfinite(gamma)):
        return None
    return (gs[-1] - dG @ gamma).reshape(pairs[-1][1].shape)


# ---------------------------------------------------------------------------------------------
# Starts
# ---------------------------------------------------------------------------------------------
def one_sided_starts(scenario: Scenario, solver: str = "CLARABEL") -> list[tuple[str, PlanResult]]:
    """Every one-sided plan of ``scenario``: lateral and vertical, each side (combination).

    With one conflicting intruder: lateral left / right, vertical up / down. With k <= 3
    intruders in conflict, every combination of sides of the conflicting intruders per
    channel (2^k each); with more, each channel's certified best (``side="auto"``) and the
    all-one-side assignments. Infeasible and failed plans are kept (the caller filters).

    Returns
    -------
    list of (label, PlanResult)
        Label ``"channel:side,side,..."``; duplicates (same channel and passing sides) dropped.
    """
    conflicts = analyze(scenario, 1).conflicts
    idx = [i for i, c in enumerate(conflicts) if c]
    out, seen = [], set()
    channels = (("lateral", ("left", "right")), ("vertical", ("up", "down")))
    if not has_heading(scenario.own):  # hovering: no lateral direction (as a file says)
        channels = channels[1:]
    for channel, names in channels:
        sc = scenario.replace(maneuver=channel, side="auto")
        if len(idx) <= MAX_COMBINATION_INTRUDERS:
            combos = list(itertools.product(names, repeat=len(idx)))
            options: list[str | tuple[str | None, ...]] = []
            for combo in combos:
                side: list[str | None] = [None] * len(scenario.intruders)
                for i, s in zip(idx, combo, strict=True):
                    side[i] = s
                options.append(tuple(side))
        else:
            options = ["auto", *names]
        for side in options:
            res = Planner(sc.replace(side=side), solver=solver).solve()
            key = (channel, tuple(res.side))
            if res.status == OPTIMAL and key in seen:
                continue
            seen.add(key)
            label = f"{channel}:" + ",".join("-" if s is None else s for s in res.side)
            if res.status != OPTIMAL:
                label = f"{channel}:" + (side if isinstance(side, str) else ",".join(s or "-" for s in side))
            out.append((label, res))
    return out


def passing_sides(
    dev: Callable[[np.ndarray], np.ndarray], tracks: Sequence[RelativeTrack], horizon: float
) -> tuple[list[str], list[list[float]], list[float]]:
    """Side of each intruder on which a free plan passes (see the module docstring).

    Parameters
    ----------
    dev : callable
        ``dev(t) -> (len(t), 3)``: the plan's deviation in route axes (m).
    tracks : sequence of RelativeTrack
        The intruders relative to the planned route.
    horizon : float
        T (s); the closest approach is searched on a uniform grid of
        :data:`~cvxavoid.verification.verify.DENSE_SAMPLES` points over [0, T] (the
        verification itself no longer samples: it minimizes per segment).

    Returns
    -------
    sides : list of str
    directions : list of [along, left, up]
        Unit vector from the intruder to the own UAV at the closest approach.
    times : list of float
        Closest-approach times (s).
    """
    t = np.linspace(0.0, horizon, DENSE_SAMPLES)
    sides, dirs, times = [], [], []
    d = dev(t)
    for tr in tracks:
        g = d - tr.at(t)
        j = int(np.argmin(np.linalg.norm(g, axis=1)))
        v = g[j] / max(np.linalg.norm(g[j]), 1e-12)
        if abs(v[1]) >= abs(v[2]):
            sides.append("left" if v[1] >= 0 else "right")
        else:
            sides.append("up" if v[2] >= 0 else "down")
        dirs.append([float(x) for x in v])
        times.append(float(t[j]))
    return sides, dirs, times


def _dips(problem: FreeProblem, trajs) -> tuple[bool, dict[int, list[tuple[float, float]]]]:
    """Where the continuous-time separation dips below r (1 - DIP_RTOL).

    Returns
    -------
    any_dip : bool
    uncovered : dict intruder -> list of (t0, t1)
        Regions (padded) around dips outside the intruder's sampled regions: those need
        re-sampling; dips inside them are settled by more (plain) iterations.
    """
    T = problem.horizon
    pad = problem.disc.pad
    any_dip, uncovered = False, {}
    lows = dip_times(trajs, problem.tracks, problem.radius, T, DIP_RTOL)
    for i, low in enumerate(lows):
        if not len(low):
            continue
        any_dip = True
        inside = np.zeros(len(low), dtype=bool)
        for a, b in problem.regions[i]:
            inside |= (low >= a) & (low <= b)
        out = low[~inside]
        if len(out):
            uncovered[i] = [(max(0.0, out.min() - pad), min(T, out.max() + pad))]
    return any_dip, uncovered


# ---------------------------------------------------------------------------------------------
# The public entry point
# ---------------------------------------------------------------------------------------------
def solve_free(
    scenario: Scenario,
    *,
    solver: str = "CLARABEL",
    max_iter: int = MAX_ITER,
    cost_tol: float = 1e-6,
    step_tol: float = 1e-3,
    trust_radius: float = TRUST_RADIUS,
    starts: Sequence[tuple[str, PlanResult]] | None = None,
    screen_iter: int = 4,
    screen_ratio: float = 0.1,
    screen_keep: int = 2,
) -> FreePlanResult:
    """Plan a free maneuver (along-track, lateral and vertical together) by SCP.

    Parameters
    ----------
    scenario : Scenario
        The encounter; its ``maneuver`` and ``side`` are ignored.
    solver : {"CLARABEL", "OSQP"}
        QP solver of the one-sided starts and the SCP subproblems.
    max_iter : int
        Most SCP iterations per start (default :data:`MAX_ITER`, 30), before the polishing
        and re-sampling rounds (at most ``MAX_REFINEMENTS``, of ``POLISH_ITER`` or
        ``max_iter`` iterations) that a dip between samples triggers. If the winning run has
        not met the convergence test when it stops, the status is ``not_converged``: the
        best feasible plan found is returned, but it is not a local optimum.
    cost_tol, step_tol : float
        Convergence tolerances: relative cost change, and step in safety distances (see
        :func:`run_scp`).
    trust_radius : float
        Initial trust-region half-width in safety distances.
    starts : sequence of (label, PlanResult), optional
        The one-sided plans to start from (default :func:`one_sided_starts`).
    screen_iter, screen_ratio, screen_keep : int, float, int
        Every feasible start is iterated ``screen_iter`` times; then only the runs within
        ``screen_ratio`` (relative) of the best cost, at most ``screen_keep`` of them,
        continue to ``max_iter`` (``screen_iter >= max_iter`` runs every start to the end).

    Returns
    -------
    FreePlanResult
        ``maneuver="free"``; trajectories for axes 0, 1, 2; ``control`` columns
        ``[U3, U2, U1-mg]``; ``history`` of the winning run; status ``optimal`` (a converged
        run: a local optimum) or ``not_converged``; ``certificate["certified"]`` is False
        (SCP is local; see :mod:`cvxavoid.evidence.certify` for the NLP comparison), and
        ``certificate["checks"]`` / ``["guarantee"]`` say what was checked.
    """
    t_start = time.perf_counter()
    solver = solver.upper()
    for i, intruder in enumerate(scenario.intruders):
        if not isinstance(intruder, Track):
            # the keep-out regions come from a straight track's closed-form window, and the
            # rows keep one r for all intruders (a path's margin would need its own)
            raise ProblemError(
                f"intruders[{i}]: a free maneuver (SCP) takes straight intruders only; plan a "
                "one-sided maneuver (lateral or vertical) against an intruder path"
            )
    scenario = scenario.replace(maneuver="free", side="auto")
    enc = analyze(scenario, 1)
    timings: dict = {}
    if not any(enc.conflicts):
        return _result(scenario, enc, None, None, None, [], [], solver, t_start, timings, "no conflict")
    t0 = time.perf_counter()
    if starts is None:
        starts = one_sided_starts(scenario, solver)
    timings["starts"] = time.perf_counter() - t0
    feasible = [(lab, res) for lab, res in starts if res.status == OPTIMAL and res.verification.safe]
    if not feasible:
        # a one-sided infeasibility does not make the free maneuver infeasible (the channels
        # combined may reach r); only an end blocked for every maneuver does
        statuses = {res.status for _, res in starts}
        blocked = _ends_blocked(enc.tracks, scenario.safety_distance, scenario.horizon)
        status = INFEASIBLE if blocked else (SOLVER_ERROR if SOLVER_ERROR in statuses else NOT_CONVERGED)
        msg = "; ".join(sorted({res.message for _, res in starts if res.message})) or (
            "no one-sided plan is feasible"
        )
        if not blocked:
            msg += ("; SCP has no feasible start, and the free maneuver's feasibility is not "
                    "established")
        return _result(
            scenario, enc, None, None, None, list(starts), [], solver, t_start, timings, msg, status
        )  # fmt: skip
    t0 = time.perf_counter()
    problem = FreeProblem(scenario, solver=solver)
    timings["build"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    opts = {"cost_tol": cost_tol, "step_tol": step_tol, "trust_radius": trust_radius}
    runs = [
        run_scp(problem, _one_sided_trajs(res), label=label, start_cost=res.cost,
                max_iter=min(screen_iter, max_iter), **opts)
        for label, res in feasible
    ]  # fmt: skip
    # continue the promising runs (all of them with screen_iter >= max_iter)
    alive = sorted((rn for rn in runs if rn.z is not None), key=lambda rn: rn.cost)
    if alive:
        keep = [rn for rn in alive if rn.cost <= alive[0].cost * (1 + screen_ratio)][:screen_keep]
        for rn in alive:
            if rn in keep:
                run_scp(problem, rn, max_iter=max_iter - len(rn.history), **opts)
            elif not rn.finished:
                rn.stop_reason = (
                    f"screened out after {len(rn.history)} iterations: cost {rn.cost:.6g} is more than "
                    f"{screen_ratio:.0%} above the best run's {alive[0].cost:.6g}"
                )
    timings["scp"] = time.perf_counter() - t0
    # the best run, re-sampled where the continuous-time check finds a dip
    ok_runs = [rn for rn in runs if rn.z is not None]
    best_run = min(ok_runs, key=lambda rn: rn.cost) if ok_runs else None
    trajs = ver = None
    refinements = 0
    if best_run is not None:
        trajs = problem.trajectories(best_run.z)
        ver = problem.verify(trajs)
        while refinements < MAX_REFINEMENTS:
            any_dip, uncovered = _dips(problem, trajs)
            if not any_dip:
                break
            refinements += 1
            if uncovered:  # re-sample: extend the intruders' regions around the dips
                merged = {i: problem.regions[i] + uncovered.get(i, []) for i in range(len(problem.tracks))}
                problem = FreeProblem(scenario, solver=solver, reach=problem.reach, extra_regions=merged)
                again = run_scp(
                    problem, trajs, label=best_run.start + " (re-sampled)", start_cost=best_run.cost,
                    max_iter=max_iter, **opts,
                )  # fmt: skip
                if again.z is None:
                    break
                again.history = best_run.history + again.history
                runs.append(again)
                best_run = again
            else:  # settle the interval minima with plain iterations
                best_run.finished = False
                best_run._polish = True
                run_scp(problem, best_run, max_iter=POLISH_ITER, **opts)
            trajs = problem.trajectories(best_run.z)
            ver = problem.verify(trajs)
    timings["refinements"] = refinements
    one_sided = min(feasible, key=lambda lr: lr[1].cost)
    return _result(
        scenario, enc, problem, best_run, (trajs, ver), list(starts), runs, solver, t_start, timings, "",
        one_sided=one_sided,
    )  # fmt: skip


def _ends_blocked(tracks: Sequence[RelativeTrack], radius: float, horizon: float) -> bool:
    """An exact infeasibility certificate for every maneuver: the own UAV is on its planned
    position at t = 0 and t = T, and an intruder is closer than r to it at one of them."""
    return any(float(np.linalg.norm(tr.at(t))) < radius for tr in tracks for t in (0.0, horizon))


def _one_sided_trajs(res: PlanResult) -> dict[int, ChannelTrajectory]:
    out = dict(res.trajectories)
    T = res.scenario.horizon
    for ax, ch in AXIS_CHANNEL.items():
        if ax not in out:
            out[ax] = ChannelTrajectory.zero(T, channel_model(res.scenario.vehicle, ch).n_states)
    return out


def _result(
    scenario: Scenario,
    enc,
    problem: FreeProblem | None,
    best_run: SCPRun | None,
    solved,
    starts: list,
    runs: list[SCPRun],
    solver: str,
    t_start: float,
    timings: dict,
    message: str,
    status: str = OPTIMAL,
    one_sided: tuple[str, PlanResult] | None = None,
) -> FreePlanResult:
    r, T = scenario.safety_distance, scenario.horizon
    models = {
        ax: channel_model(scenario.vehicle, ch, scenario.input_limits) for ax, ch in AXIS_CHANNEL.items()
    }
    history: list[SCPIteration] = []
    stop_reason = ""
    kept_one_sided = False
    cost = float("nan")
    if best_run is not None and solved is not None:
        trajs, ver = solved
        cost, history, stop_reason = best_run.cost, best_run.history, best_run.stop_reason
        # never worse than the best one-sided plan (a feasible free maneuver itself)
        if one_sided is not None and (one_sided[1].cost <= cost or not ver.safe):
            kept_one_sided = True
    elif one_sided is not None:
        kept_one_sided = True
    if kept_one_sided and one_sided is not None:
        res = one_sided[1]
        trajs = _one_sided_trajs(res)
        ver = verify_plan(trajs, models, enc.tracks, r, T, scenario.attitude_limit)
        cost = res.cost
        stop_reason = (stop_reason + "; " if stop_reason else "") + (
            f"no SCP run improved on the best one-sided plan ({one_sided[0]}), which is returned"
        )
    if best_run is None and not kept_one_sided:
        trajs = {ax: ChannelTrajectory.zero(T, m.n_states) for ax, m in models.items()}
        ver = verify_plan(trajs, models, enc.tracks, r, T, scenario.attitude_limit)
        cost = 0.0 if status == OPTIMAL else float("nan")
    dev = deviation_function(trajs)
    sides, dirs, times = passing_sides(dev, enc.tracks, T)
    has_plan = best_run is not None or kept_one_sided
    conflict = any(enc.conflicts)
    side = [s if (c and has_plan) else None for s, c in zip(sides, enc.conflicts, strict=True)]
    t_out = np.linspace(0.0, T, OUTPUT_SAMPLES)
    control = np.column_stack([trajs[ax].inputs_at(t_out) for ax in range(3)])
    best_one_sided = one_sided[1].cost if one_sided is not None else float("nan")
    if not conflict:
        certificate = {
            "method": "none",
            "certified": True,
            "summary": "planned route is conflict-free: cost 0 is the global minimum",
        }
    else:
        source = "one_sided" if kept_one_sided else ("scp" if best_run is not None else "none")
        converged = best_run is not None and best_run.converged
        if status == OPTIMAL and has_plan and not converged:
            status = NOT_CONVERGED
        checks = _checks(history, best_run, ver, cost, best_one_sided, r) if has_plan else {}
        certificate = {
            "method": "scp",
            "certified": False,
            "checks": checks,
            "guarantee": _guarantee(checks, source, stop_reason) if has_plan else message,
            "source": source,
            "starts": len(starts),
            "feasible_starts": sum(1 for rn in runs if "(re-sampled)" not in rn.start),
            "best_start": best_run.start if best_run is not None else (one_sided[0] if one_sided else None),
            "best_one_sided_cost": best_one_sided,
            "improvement": (
                (1.0 - cost / best_one_sided) if np.isfinite(best_one_sided) and has_plan else None
            ),
            "iterations": len(history),
            "converged": converged,
            "stop_reason": stop_reason,
            "passing_directions": dirs,
            "closest_approach_times": times,
        }
        if status == OPTIMAL and has_plan:
            certificate["summary"] = (
                f"SCP local optimum (not certified global): cost {cost:.6g} vs best one-sided "
                f"{best_one_sided:.6g}; {stop_reason}"
            )
        elif status == NOT_CONVERGED and has_plan:
            message = (
                f"SCP did not converge ({stop_reason}): the plan returned is the best feasible one "
                "found, not a local optimum"
            )
            certificate["summary"] = (
                f"SCP not converged: cost {cost:.6g} vs best one-sided {best_one_sided:.6g}; "
                f"{stop_reason}"
            )
        else:
            certificate["summary"] = message
    candidates = [
        {"start": lab, "status": res.status, "cost": res.cost if res.status == OPTIMAL else None,
         "sides": res.side}
        for lab, res in starts
    ]  # fmt: skip
    by_start = {rn.start: rn for rn in runs}
    for c in candidates:
        rn = by_start.get(c["start"])
        if rn is not None:
            c.update(
                scp_cost=rn.cost, iterations=rn.iterations, converged=rn.converged, stop_reason=rn.stop_reason
            )
    if status in (OPTIMAL, NOT_CONVERGED) and has_plan and not ver.ok:
        failed = "verification failed: " + "; ".join(ver.problems)
        message = f"{message}; {failed}" if message else failed
    timings = dict(timings)
    timings["total"] = time.perf_counter() - t_start
    timings["qp_solves"] = sum(rn.iterations for rn in runs)
    timings["solver"] = float(sum(h.solve_time for rn in runs for h in rn.history))
    mesh = problem.describe() if problem is not None else {}
    return FreePlanResult(
        status=status,
        cost=cost,
        side=side,
        conflict=conflict,
        min_separation=ver.min_separation,
        min_separation_time=ver.min_separation_time,
        solve_time=timings.get("scp", 0.0) + timings.get("starts", 0.0),
        solver=solver,
        t=t_out,
        position=enc.frame.to_world(t_out, dev(t_out)),
        control=control,
        maneuver="free",
        control_names=[models[ax].input_name for ax in range(3)],
        conflicts=enc.conflicts,
        passing_sides=sides if has_plan else [None] * len(sides),
        planned_min_separation=enc.planned_separation,
        verification=ver,
        certificate=certificate,
        candidates=candidates,
        mesh=mesh,
        timings=timings,
        message=message if status != OPTIMAL or (has_plan and not ver.ok) else "",
        scenario=scenario,
        frame=enc.frame,
        trajectories=trajs,
        state_names=[f"{models[ax].name}.{n}" for ax in range(3) for n in models[ax].state_names],
        history=list(history),
        runs=runs,
        stop_reason=stop_reason,
        problem=problem,
    )


def _checks(
    history: Sequence[SCPIteration], best_run: SCPRun | None, ver: Verification, cost: float,
    best_one_sided: float, r: float,
) -> dict:
    """What was checked about a free plan and its SCP run (the ``certificate["checks"]``):
    each entry a bool, or None where there is nothing to check (no SCP iterate)."""
    costs = [h.cost for h in history if math.isfinite(h.cost)]
    start = best_run.start_cost if best_run is not None else float("nan")
    if math.isfinite(start):
        costs = [start, *costs]
    viol = [h.sample_violation for h in history if math.isfinite(h.cost)]
    return {
        "converged": bool(best_run is not None and best_run.converged),
        "verified": bool(ver.ok),
        "iterates_keep_samples": (
            bool(max(viol) <= SAMPLE_VIOLATION_RTOL * r) if viol else None
        ),
        "max_sample_violation": max(viol) if viol else None,
        "cost_non_increasing": (
            all(b <= a * (1 + COST_INCREASE_RTOL) for a, b in itertools.pairwise(costs))
            if len(costs) > 1 else None
        ),
        "no_worse_than_one_sided": (
            bool(cost <= best_one_sided * (1 + 1e-12)) if math.isfinite(best_one_sided) else None
        ),
    }


def _guarantee(checks: dict, source: str, stop_reason: str) -> str:
    """The guarantee of a free plan, in words, built from :func:`_checks` only."""
    parts = []
    if checks["converged"] and source == "scp":
        parts.append(
            "local: the SCP run met its convergence test (cost change, step and keep-out violation "
            "within tolerance), a fixed point of the iteration: a KKT point of the discretized "
            "free problem"
        )
    elif checks["converged"]:
        parts.append(
            "the SCP run converged to a local optimum no better than the best one-sided plan, "
            "which is returned"
        )
    else:
        parts.append(
            f"none beyond feasibility: the SCP did not converge ({stop_reason}); not a local optimum"
        )
    parts.append(
        "the plan passed the continuous-time verification" if checks["verified"]
        else "the plan FAILED the continuous-time verification"
    )
    keep = checks["iterates_keep_samples"]
    if keep is not None:
        parts.append(
            f"{'every' if keep else 'NOT every'} iterate kept r at the sample times and interval "
            f"nodes (largest violation {checks['max_sample_violation']:.1e} m)"
        )
    mono = checks["cost_non_increasing"]
    if mono is not None:
        parts.append("the cost never increased along the run" if mono else "the cost INCREASED along the run")
    if checks["no_worse_than_one_sided"] is not None:
        parts.append(
            "no worse than the best one-sided plan" if checks["no_worse_than_one_sided"]
            else "WORSE than the best one-sided plan"
        )
    parts.append("not a certified global optimum")
    return "; ".join(parts)
