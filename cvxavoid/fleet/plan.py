"""Prioritized deconfliction of a fleet: screen, plan by priority (in parallel), verify.

Phases (each timed in :attr:`FleetResult.timings`):

1. **Screening.** Candidate pairs come from a sweep over time windows: in each window of
   :data:`WINDOW` s the UAVs in the air occupy short straight segments, and a k-d tree
   (``scipy.spatial.cKDTree``) on the segment midpoints returns the pairs within reach, so
   far-apart or never-simultaneous pairs cost nothing. Each candidate is then measured exactly
   on its straight routes (:func:`cvxavoid.encounter.daa.sphere_window` over the time both are
   in the air): a *neighbour* pair comes within ``r + reach``, a *conflict* pair within ``r``.
2. **Planning.** By priority, every UAV is planned against the final trajectories of its
   higher-priority neighbours (straight :class:`~cvxavoid.encounter.paths.SampledPath` or its
   planned one, with the pair's r carried as the path's margin over the scenario's r): a UAV
   that keeps clear of all of them is ``unchanged``. Otherwise, in this order:

   - the **library** (``library=``, :func:`library_plan`) when it meets a single
     higher-priority UAV and that one keeps its route; the answer is verified here against
     every neighbour, and a refusal or a failed check falls through;
   - the **one-sided planner** (:class:`cvxavoid.convex.planner.Planner`, several intruders,
     certified side search) on the **pieces** of the flight around its keep-out windows
     (:func:`local_windows`; the route elsewhere), each piece on a planner shared by every
     encounter of its class (:func:`class_planner`: same vehicle, limits, weights, channel,
     horizon and r, re-solved without a new transcription or compile), in the fleet's
     channel, then in the other one-sided channel if both sides of the first are blocked.

   UAVs whose higher-priority neighbours are all planned are planned in parallel through a
   ``concurrent.futures`` executor (:func:`cvxavoid.executors.make_executor`).
3. **Verification**, independent of the planners: every pair whose straight routes come within
   ``r + dev_i + dev_j`` (``dev`` the largest deviation of each final trajectory from its route;
   any other pair is at least r apart by the triangle inequality) is measured over continuous
   time on the final trajectories themselves (each PlanResult's polynomials, not the sampled
   paths the planners saw): a dense grid, then a fine grid around every local minimum below
   ``r (1 + 1e-3)``.

Not done here: SCP (free maneuver) when both one-sided channels are blocked. :func:`cvxavoid.
free.scp.solve_free` starts from feasible one-sided plans, and there are none in that case, so
such a UAV is reported ``infeasible`` with the reason (in the city benchmark's 1000-UAV fleet,
three UAVs, each with its end point occupied at its arrival: an exact certificate for every
maneuver).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Sequence
from concurrent.futures import FIRST_COMPLETED, Executor, wait
from dataclasses import dataclass, field
from dataclasses import fields as dataclass_fields

import numpy as np
from scipy.spatial import cKDTree

from cvxavoid.convex.planner import FIXED_FIELDS, Planner
from cvxavoid.encounter.analysis import analyze
from cvxavoid.encounter.daa import sphere_window
from cvxavoid.encounter.geometry import RelativePath, route_frame
from cvxavoid.encounter.paths import SampledPath
from cvxavoid.exceptions import ScenarioError
from cvxavoid.fleet.model import Fleet, FleetUAV, own_track
from cvxavoid.jsonable import jsonable
from cvxavoid.library import Library, LibraryError
from cvxavoid.library.library import zoh_states
from cvxavoid.result import PlanResult
from cvxavoid.scenario import Scenario, Track
from cvxavoid.status import INFEASIBLE, OPTIMAL, SOLVER_ERROR
from cvxavoid.transcription.discretization import MARGIN_DECAY
from cvxavoid.transcription.mesh import merge_intervals
from cvxavoid.transcription.model import CHANNEL_AXIS, channel_model, slowest_decay_rate
from cvxavoid.verification.verify import SEPARATION_RTOL

__all__ = [
    "UAVPlan", "FleetResult", "plan_fleet", "screen", "path_of_result", "fleet_kinematics",
    "local_windows", "local_scenario", "class_planner", "UNCHANGED", "WINDOW",
]

#: Status of a UAV that keeps its straight route.
UNCHANGED = "unchanged"
#: Length of the screening time windows (s).
WINDOW = 30.0
#: Default reach (in units of the largest r): pairs whose routes come within ``r + reach`` are
#: neighbours, planned against each other.
REACH_FACTOR = 2.0
#: Verification grid: at most this spacing (s) and at least VERIFY_SAMPLES points per pair.
VERIFY_DT = 0.02
VERIFY_SAMPLES = 2001
#: Fine points around each candidate minimum.
VERIFY_FINE = 201
#: A plan keeps each intruder's own radius to this relative tolerance (the planner's re-sampling
#: tolerance, a tenth of the verification's), else it is re-planned with a larger margin.
PAIR_RTOL = SEPARATION_RTOL / 10
#: Most such re-plans of one encounter.
PAIR_ROUNDS = 2
#: Local horizons (:func:`local_window`) are whole multiples of this (s), so that encounters
#: share planners (:func:`class_planner`).
LOCAL_STEP = 4.0
#: Extra time (s) of a local window beyond the fine-mesh margin on each side: two fine
#: segments (the fine region is rounded to its grid) and some.
LOCAL_PAD = 2.0
#: Local horizons up to this long (s) are solved on a shared class planner; longer ones (many
#: keep-outs spread over the flight) on a planner of their own.
MAX_CLASS_HORIZON = 48.0
#: The class planners of this process, by (vehicle, limits, weights, maneuver, horizon, r,
#: discretization, solver, fast path).
_PLANNERS: dict[tuple, Planner] = {}


@dataclass
class UAVPlan:
    """One UAV's outcome.

    Attributes
    ----------
    name, status : str
        ``unchanged`` (keeps its route), ``optimal`` (a verified maneuver), or ``infeasible`` /
        ``solver_error`` / ``not_converged`` with a ``message``.
    maneuvered : bool
    source : str or None
        ``library`` for a library plan (:func:`library_plan`), ``qp`` for a one-sided plan
        (``maneuver`` says which channel); None when unchanged.
    cost : float
        The plan's J (0 when unchanged; nan without a plan).
    intruders : list of str
        The higher-priority UAVs it was planned against.
    result : PlanResult or None
        The planner's result (a maneuver's first piece; for a UAV without a plan, the piece
        that failed); its scenario is the local one (:func:`local_scenario`), whose time 0 is
        the fleet time ``offset``.
    offset : float
        Fleet time (s) of the result's time 0 (the departure when the whole flight is planned).
    pieces : list of (float, PlanResult)
        A maneuver's pieces (:func:`local_windows`), each with the fleet time of its time 0
        (default: ``[(offset, result)]`` for a maneuver). Outside them the UAV flies its
        straight route (:func:`fleet_kinematics`).
    library_refusal : str
        Why the library did not serve this UAV when it was asked (:func:`library_plan`'s
        reason: a refusal or a failed check; the plan is then the planner's, or none); empty
        when it served the UAV or was not asked. :attr:`FleetResult.counts`
        ``library_refused`` counts the UAVs with one.
    """

    name: str
    status: str
    maneuvered: bool = False
    source: str | None = None
    maneuver: str | None = None
    cost: float = 0.0
    message: str = ""
    intruders: list[str] = field(default_factory=list)
    planning_time: float = 0.0
    result: PlanResult | None = field(default=None, repr=False)
    offset: float = 0.0
    pieces: list[tuple[float, PlanResult]] = field(default_factory=list, repr=False)
    library_refusal: str = ""

    def __post_init__(self) -> None:
        if self.maneuvered and not self.pieces and self.result is not None:
            self.pieces = [(self.offset, self.result)]

    def to_dict(self) -> dict:
        """JSON-friendly summary (no trajectory)."""
        out = {
            "name": self.name, "status": self.status, "maneuvered": self.maneuvered,
            "source": self.source, "maneuver": self.maneuver, "cost": self.cost,
            "message": self.message, "intruders": self.intruders, "planning_time": self.planning_time,
            "library_refusal": self.library_refusal,
        }
        if self.maneuvered:
            # per intruder, the side of the piece that passes it
            sides = [None] * len(self.result.side)
            for _, res in self.pieces:
                sides = [a or b for a, b in zip(sides, res.side, strict=True)]
            out["side"] = sides
            out["verification"] = all(res.verification.ok for _, res in self.pieces)
            out["maneuver_windows"] = [[a, a + res.scenario.horizon] for a, res in self.pieces]
        elif self.result is not None:
            out["side"] = self.result.side
            out["verification"] = None if self.result.verification is None else self.result.verification.ok
        return jsonable(out)


@dataclass
class FleetResult:
    """Outcome of :func:`plan_fleet`.

    ``min_separation`` is the least ratio (separation / the pair's r) over every pair and
    continuous time; ``conflicts`` lists the pairs below r (1 - SEPARATION_RTOL): ``(a, b,
    separation m, r m, time s)``; ``verified`` is True when no pair is in conflict and every
    UAV is ``unchanged`` or ``optimal``.
    """

    fleet: Fleet
    uavs: list[UAVPlan]
    min_separation: float
    min_separation_pair: tuple[str, str] | None
    conflicts: list[tuple[str, str, float, float, float]]
    verified: bool
    counts: dict
    timings: dict
    executor: str

    def plan(self, name: str) -> UAVPlan:
        """The plan of UAV ``name``."""
        return self.uavs[[u.name for u in self.uavs].index(name)]

    def to_dict(self) -> dict:
        """The fleet JSON summary."""
        return jsonable({
            "fleet": self.fleet.name,
            "uavs": [u.to_dict() for u in self.uavs],
            "min_separation": self.min_separation,
            "min_separation_pair": self.min_separation_pair,
            "conflicts": [{"pair": [a, b], "separation": s, "r": r, "time": t}
                          for a, b, s, r, t in self.conflicts],
            "verified": self.verified,
            "counts": self.counts,
            "timings": self.timings,
            "executor": self.executor,
        })


# --------------------------------------------------------------------------------------------
# Trajectories in fleet time
# --------------------------------------------------------------------------------------------
def kinematics(result: PlanResult, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World position, velocity and acceleration of a plan at scenario times ``t`` (exact: the
    plan's polynomials; acceleration from the channel dynamics ``d'' = A[1] x + B[1] u``)."""
    from cvxavoid.transcription.model import channel_model

    t = np.atleast_1d(np.asarray(t, dtype=float))
    frame = result.frame
    sc = result.scenario
    dev = np.zeros((len(t), 3, 3))  # (time, derivative, route axis)
    zoh = getattr(result, "zoh", None)
    if zoh is not None:  # a library plan: exact double-integrator trajectory, vertical
        dev[:, :, 2] = np.stack(zoh_states(zoh, t), axis=1)
    for axis, traj in result.trajectories.items():
        channel = {v: k for k, v in CHANNEL_AXIS.items()}[axis]
        model = channel_model(sc.vehicle, channel, sc.input_limits)
        x = traj.states_at(t)
        u = traj.inputs_at(t).reshape(len(t), -1)
        dev[:, 0, axis] = x[:, 0]
        dev[:, 1, axis] = x[:, 1]
        dev[:, 2, axis] = x @ model.A[1] + u @ np.atleast_1d(model.B[1])
    pos = frame.route(t) + dev[:, 0] @ frame.axes
    vel = frame.v + dev[:, 1] @ frame.axes
    return pos, vel, dev[:, 2] @ frame.axes


def fleet_kinematics(u: FleetUAV, plan: UAVPlan, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World position, velocity and acceleration of UAV ``u`` at fleet times ``t`` (in its
    flight): the plan's (:func:`kinematics`) on its window ``[offset, offset + horizon]``, the
    straight route elsewhere (where a maneuvering plan starts and ends in equilibrium)."""
    t = np.atleast_1d(np.asarray(t, dtype=float))
    p = np.asarray(u.start, float) + (t - u.departure)[:, None] * u.velocity
    v = np.array(np.broadcast_to(u.velocity, p.shape))
    a = np.zeros_like(p)
    for offset, result in plan.pieces:
        s = t - offset
        m = (s >= 0.0) & (s <= result.scenario.horizon)
        if m.any():
            p[m], v[m], a[m] = kinematics(result, s[m])
    return p, v, a


def path_of_result(u: FleetUAV, plan: UAVPlan) -> SampledPath:
    """A maneuvering UAV's whole flight as a :class:`SampledPath` in fleet time: the plan
    sampled at its output times, the route's ends (exact: straight between them and the
    window); ``margin`` = twice the measured Hermite error at the interval midpoints (the real
    trajectory is the plan's)."""
    t = np.concatenate([offset + np.asarray(result.t, float) for offset, result in plan.pieces])
    if t[0] > u.departure:
        t = np.r_[u.departure, t]
    if t[-1] < u.arrival:
        t = np.r_[t, u.arrival]
    p, v, _ = fleet_kinematics(u, plan, t)
    path = SampledPath(t, p, v)
    mid = 0.5 * (t[1:] + t[:-1])
    err = float(np.max(np.linalg.norm(path.at(mid) - fleet_kinematics(u, plan, mid)[0], axis=1)))
    return SampledPath(t, p, v, margin=2.0 * err)


def _straight_path(u: FleetUAV) -> SampledPath:
    return SampledPath.straight(np.asarray(u.start) - u.departure * u.velocity, u.velocity,
                                u.departure, u.arrival)


# --------------------------------------------------------------------------------------------
# Screening
# --------------------------------------------------------------------------------------------
def _candidates(uavs: Sequence[FleetUAV], reach: np.ndarray | float, window: float) -> np.ndarray:
    """Pairs ``(i < j)`` that may come within ``reach`` (m, scalar bound) of each other while
    both fly: a sweep over time windows with a k-d tree per window on the segment midpoints."""
    n = len(uavs)
    if n < 2:
        return np.zeros((0, 2), dtype=np.int64)
    dep = np.array([u.departure for u in uavs])
    arr = np.array([u.arrival for u in uavs])
    p0 = np.array([u.start for u in uavs], float)
    v = np.array([u.velocity for u in uavs])
    keys = []
    reach = float(np.max(reach))
    for w0 in np.arange(dep.min(), arr.max(), window):
        w1 = w0 + window
        act = np.flatnonzero((dep <= w1) & (arr >= w0))
        if len(act) < 2:
            continue
        a = np.maximum(dep[act], w0) - dep[act]
        b = np.minimum(arr[act], w1) - dep[act]
        pa, pb = p0[act] + a[:, None] * v[act], p0[act] + b[:, None] * v[act]
        mid, half = 0.5 * (pa + pb), 0.5 * np.linalg.norm(pb - pa, axis=1)
        pairs = cKDTree(mid).query_pairs(2.0 * half.max() + reach, output_type="ndarray")
        if len(pairs):
            i, j = act[pairs[:, 0]], act[pairs[:, 1]]
            keys.append(np.minimum(i, j) * n + np.maximum(i, j))
    if not keys:
        return np.zeros((0, 2), dtype=np.int64)
    k = np.unique(np.concatenate(keys))
    return np.stack([k // n, k % n], axis=1)


def _route_pairs(uavs: Sequence[FleetUAV], pairs: np.ndarray):
    """For pairs on straight routes: overlap start ``t0``, duration, relative state at ``t0``."""
    i, j = pairs[:, 0], pairs[:, 1]
    dep = np.array([u.departure for u in uavs])
    arr = np.array([u.arrival for u in uavs])
    p0 = np.array([u.start for u in uavs], float)
    v = np.array([u.velocity for u in uavs])
    t0 = np.maximum(dep[i], dep[j])
    dur = np.minimum(arr[i], arr[j]) - t0
    s = (p0[i] + (t0 - dep[i])[:, None] * v[i]) - (p0[j] + (t0 - dep[j])[:, None] * v[j])
    return t0, dur, s, v[i] - v[j]


def _within(s: np.ndarray, vr: np.ndarray, dur: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Pairs whose straight relative motion comes strictly within ``radius`` during ``[0, dur]``."""
    if not len(s):
        return np.zeros(0, dtype=bool)
    t_in, _ = sphere_window(s, vr, radius)
    return np.isfinite(t_in) & (t_in < dur)


def _route_min(s: np.ndarray, vr: np.ndarray, dur: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least distance of straight relative motion over ``[0, dur]`` and its time (from t0)."""
    vv = np.einsum("ij,ij->i", vr, vr)
    with np.errstate(invalid="ignore", divide="ignore"):
        tau = np.where(vv > 0, -np.einsum("ij,ij->i", s, vr) / vv, 0.0)
    tau = np.clip(tau, 0.0, np.maximum(dur, 0.0))
    return np.linalg.norm(s + tau[:, None] * vr, axis=1), tau


@dataclass
class Screening:
    """Candidate pairs and which of them are neighbours / conflicts on the straight routes."""

    pairs: np.ndarray
    neighbour: np.ndarray
    conflict: np.ndarray
    radius: np.ndarray
    reach: float


def screen(fleet: Fleet, reach: float | None = None, window: float = WINDOW) -> Screening:
    """Screen all pairs of ``fleet`` (see the module docs)."""
    R = fleet.radii()
    reach = REACH_FACTOR * float(R.max(initial=0.0)) if reach is None else float(reach)
    pairs = _candidates(fleet.uavs, R.max(initial=0.0) + reach, window)
    t0, dur, s, vr = _route_pairs(fleet.uavs, pairs)
    r = R[pairs[:, 0], pairs[:, 1]] if len(pairs) else np.zeros(0)
    ok = dur >= 0
    neighbour = ok & _within(s, vr, dur, r + reach)
    conflict = ok & _within(s, vr, dur, r * (1 - SEPARATION_RTOL))
    return Screening(pairs, neighbour, conflict, r, reach)


# --------------------------------------------------------------------------------------------
# Planning one UAV
# --------------------------------------------------------------------------------------------
def _scenario(fleet: Fleet, i: int, intruders: list[tuple[int, SampledPath]]) -> Scenario:
    """UAV ``i``'s encounter (scenario time 0 = its departure) against ``intruders`` (fleet
    index, path in fleet time); each pair's r above the scenario's goes into the path margin."""
    u = fleet.uavs[i]
    radii = [fleet.pair_radius(i, j) for j, _ in intruders]
    r = min(radii)
    paths = tuple(
        SampledPath(p.t - u.departure, p.position, p.velocity, p.margin + (rj - r))
        for (_, p), rj in zip(intruders, radii, strict=True)
    )
    base = fleet.base
    vehicle = fleet.vehicle_of(i)
    limits = base.input_limits if (u.vehicle is None or fleet.explicit_limits) else None
    return Scenario(own=own_track(u), intruders=paths, safety_distance=r, horizon=u.duration,
                    vehicle=vehicle, maneuver=base.maneuver, input_limits=limits,
                    weights=base.weights, discretization=base.discretization, name=u.name,
                    attitude_limit=base.attitude_limit)


def _picklable(scenario: Scenario) -> dict:
    """A Scenario's fields, its read-only ``discretization`` mapping (a ``mappingproxy``, which
    does not pickle) as a dict: what a worker process is sent."""
    kw = {f.name: getattr(scenario, f.name) for f in dataclass_fields(scenario)}
    kw["discretization"] = dict(scenario.discretization)
    return kw


def _remote_job(scenario_fields: dict, solver: str, fast: bool | str = False) -> tuple[list, str, float]:
    """:func:`_plan_job` in a worker process: each piece's result goes back with its scenario
    as plain fields (the caller rebuilds it, :func:`_restore`)."""
    pieces, notes, seconds = _plan_job(Scenario(**scenario_fields), solver, fast)
    out = []
    for offset, result in pieces:
        fields_ = None
        if result is not None and result.scenario is not None:
            fields_ = _picklable(result.scenario)
            result.scenario = None
        out.append((offset, result, fields_))
    return out, notes, seconds


def _restore(pieces: list) -> list[tuple[float, PlanResult | None]]:
    """The pieces of :func:`_remote_job` with their scenarios rebuilt."""
    out = []
    for offset, result, fields_ in pieces:
        if result is not None and fields_ is not None:
            result.scenario = Scenario(**fields_)
        out.append((offset, result))
    return out


def _plan_job(scenario: Scenario, solver: str,
              fast: bool | str = False) -> tuple[list[tuple[float, PlanResult | None]], str, float]:
    """Worker: every piece (:func:`local_windows`) of the UAV's flight, each by the one-sided
    planner in the scenario's channel, then in the other one if the first is infeasible (both
    sides blocked). Returns (pieces, message, seconds): ``pieces`` lists ``(offset, result)``
    in time order, each result's scenario the local one (:func:`local_scenario`), starting
    ``offset`` s after the flight's; it stops at the first piece without a verified plan
    (that piece last)."""
    t0 = time.perf_counter()
    notes = []
    pieces: list[tuple[float, PlanResult | None]] = []
    windows = local_windows(scenario)
    for a, b in windows:
        # a piece's messages give its own times: say where it is in the flight
        where = "" if len(windows) == 1 and (a, b) == (0.0, scenario.horizon) else \
            f"piece {a:.6g}-{b:.6g} s after departure (times below from its start): "
        result = None
        for maneuver in dict.fromkeys((scenario.maneuver, "vertical", "lateral")):
            if maneuver == "lateral" and math.hypot(*scenario.own.velocity[:2]) <= 1e-9:
                continue
            try:
                result = _plan_pairs(local_scenario(scenario.replace(maneuver=maneuver), a, b), solver, fast)
            except Exception as e:  # noqa: BLE001 - reported per UAV, never dropped
                notes.append(f"{where}{maneuver}: {type(e).__name__}: {e}")
                result = None
                continue
            if result.ok:
                break
            notes.append(f"{where}{maneuver}: {result.status}"
                         + (f" ({result.message})" if result.message else ""))
            if result.status != INFEASIBLE:
                break
        pieces.append((a, result))
        if result is None or not result.ok:
            break
    return pieces, "; ".join(notes), time.perf_counter() - t0


# --------------------------------------------------------------------------------------------
# Local horizons and planners shared by a class of encounters
# --------------------------------------------------------------------------------------------
def local_windows(scenario: Scenario) -> list[tuple[float, float]]:
    """The parts ``[a, b]`` of the scenario's horizon its maneuver is planned on (the pieces).

    Each keep-out window (in the scenario's channel) is widened by the time the optimal
    maneuver needs to decay to :data:`~cvxavoid.transcription.discretization.MARGIN_DECAY` of
    its peak (the margin of the fine mesh) plus :data:`LOCAL_PAD`; overlapping ones are merged;
    each piece is rounded up to a multiple of :data:`LOCAL_STEP`, centred, inside the horizon,
    and pieces that then overlap are merged again. Every keep-out lies inside one piece, so the
    problem with the deviation zero outside the pieces separates into one problem per piece,
    and the certified optimum of each is the certified optimum of that restriction. The whole
    horizon when there is no keep-out, or an attitude limit (its ramp time is not bounded here).
    """
    T = scenario.horizon
    if scenario.attitude_limit is not None:
        return [(0.0, T)]
    model = channel_model(scenario.vehicle, scenario.maneuver, scenario.input_limits)
    enc = analyze(scenario, CHANNEL_AXIS[scenario.maneuver])
    if not enc.keepouts:
        return [(0.0, T)]
    margin = math.log(1.0 / MARGIN_DECAY) / slowest_decay_rate(model, scenario.weights) + LOCAL_PAD
    parts = merge_intervals([(k.t_in - margin, k.t_out + margin) for k in enc.keepouts])
    while True:
        out = []
        for a, b in parts:
            H = LOCAL_STEP * math.ceil((b - a) / LOCAL_STEP - 1e-9)
            if H >= T:
                return [(0.0, T)]
            a = min(max(0.5 * (a + b - H), 0.0), T - H)
            out.append((a, a + H))
        merged = merge_intervals(out)
        if len(merged) == len(out):
            return out
        parts = merged


def local_scenario(scenario: Scenario, a: float, b: float) -> Scenario:
    """The scenario on ``[a, b]`` (time 0 = ``a``, horizon ``b - a``, the own UAV on its route
    at ``a``, every intruder's clock shifted, every other field the scenario's); the scenario
    itself for the whole horizon.
    Outside ``[a, b]`` the own UAV keeps its route: the local plan starts and ends on it in
    equilibrium, so route + local plans is a trajectory of the whole flight."""
    if a == 0.0 and b == scenario.horizon:
        return scenario
    own = scenario.own
    start = tuple(float(x) for x in own.p0 + a * own.v)
    intruders = tuple(
        p.shifted(a) if isinstance(p, SampledPath) else Track(tuple(map(float, p.at(a))), p.velocity)
        for p in scenario.intruders
    )
    # every other field as it is (a field added to Scenario is carried over too)
    return scenario.replace(own=Track(start, own.velocity), intruders=intruders, horizon=b - a)


#: The encounters that share a class planner may differ in the planner's ENCOUNTER_FIELDS
#: (:data:`cvxavoid.convex.planner.ENCOUNTER_FIELDS`: it re-solves them); every other field is
#: part of the class (:func:`_class_key`): the planner's FIXED_FIELDS (derived from the
#: dataclass: a field added to Scenario separates classes until it is listed in
#: ENCOUNTER_FIELDS) and the discretization.
_CLASS_FIELDS = (*FIXED_FIELDS, "discretization")


def _class_key(scenario: Scenario) -> tuple:
    """Every field of ``scenario`` but :data:`ENCOUNTER_FIELDS`, hashable."""
    return tuple(tuple(sorted(scenario.discretization.items())) if name == "discretization"
                 else getattr(scenario, name) for name in _CLASS_FIELDS)


def class_planner(scenario: Scenario, solver: str, fast: bool | str = False) -> Planner:
    """The planner of this process for every encounter that shares ``scenario``'s vehicle,
    limits, weights, maneuver, horizon, r, discretization and attitude limit (every field but
    :data:`ENCOUNTER_FIELDS`; :data:`_PLANNERS`), built on first use on a template whose
    keep-out spans the whole horizon: its mesh is fine and sampled everywhere, so
    :meth:`~cvxavoid.convex.planner.Planner.solve` re-solves any such encounter on its QP (the
    re-solve contract), without a new transcription or compile."""
    key = (_class_key(scenario), solver, fast)
    planner = _PLANNERS.get(key)
    if planner is None:
        r = scenario.safety_distance
        # an intruder flying alongside, 2 r above and r / 2 beside (vertical maneuver) or 2 r
        # beside and r / 2 above (lateral): a keep-out over the whole horizon, outside r
        offset = (0.0, 0.5 * r, 2.0 * r) if scenario.maneuver == "vertical" else (0.0, 2.0 * r, 0.5 * r)
        speed = max(float(np.linalg.norm(scenario.own.velocity)), 1.0)
        template = scenario.replace(own=Track((0.0, 0.0, 100.0), (speed, 0.0, 0.0)),
                                    intruders=(Track((offset[0], offset[1], 100.0 + offset[2]),
                                                     (speed, 0.0, 0.0)),), side="auto")
        planner = _PLANNERS[key] = Planner(template, solver=solver, fast=fast)
    return planner


def _solve(scenario: Scenario, solver: str, fast: bool | str = False) -> PlanResult:
    """One plan: on the class planner when the (local) horizon is at most
    :data:`MAX_CLASS_HORIZON`, else on a planner of its own."""
    if scenario.horizon <= MAX_CLASS_HORIZON and scenario.attitude_limit is None:
        return class_planner(scenario, solver, fast).solve(scenario)
    return Planner(scenario, solver=solver, fast=fast).solve()


def _plan_pairs(scenario: Scenario, solver: str, fast: bool | str = False) -> PlanResult:
    """The one-sided plan, held to each intruder's own radius (r + its path's margin).

    The planner's continuous-time check and its re-sampling hold the plan to the scenario's r
    (the smallest pair's); a larger pair radius is imposed through the path's margin at the
    sample times, and between samples only the bounds' compensation keeps it. Where the
    planner's per-intruder continuous separation falls short of that radius by more than
    :data:`PAIR_RTOL`, the shortfall (twice, plus 1e-6 r) is added to that path's margin and the
    encounter re-planned, at most :data:`PAIR_ROUNDS` times.
    """
    result = _solve(scenario, solver, fast)
    for _ in range(PAIR_ROUNDS):
        if not result.ok:
            return result
        r = scenario.safety_distance
        paths = list(scenario.intruders)
        short = False
        for k, (p, sep) in enumerate(zip(paths, result.verification.separations, strict=True)):
            need = r + p.margin if isinstance(p, SampledPath) else r
            if sep < need * (1 - PAIR_RTOL):
                paths[k] = SampledPath(p.t, p.position, p.velocity, p.margin + 2 * (need - sep) + 1e-6 * r)
                short = True
        if not short:
            return result
        scenario = scenario.replace(intruders=tuple(paths))
        result = _solve(scenario, solver, fast)
    return result


def library_plan(fleet: Fleet, i: int, j: int, library: Library,
                 neighbours: Sequence[tuple[int, SampledPath]]) -> tuple[PlanResult | None, str]:
    """UAV ``i``'s plan from ``library`` against the higher-priority UAV ``j`` on its straight
    route, or ``(None, the reason)``.

    The query is the single-intruder encounter over UAV ``i``'s flight (UAV ``j``'s route as a
    straight track at all times, which is conservative: the real UAV ``j`` is in the air for
    part of it; r the pair's). The library verifies its answer against that track over
    continuous time; here it is verified, independently, against the final trajectory of
    every higher-priority neighbour (``neighbours``: fleet index and path; each pair's r plus
    the path's margin, to :data:`PAIR_RTOL`) on a dense grid with local refinement
    (:func:`pair_minimum`). A refusal (another vehicle, limits or weights; outside the
    library's domain) or a failed check is a reason, and the UAV goes to the QP.
    """
    u, w = fleet.uavs[i], fleet.uavs[j]
    if fleet.base.maneuver != "vertical":
        return None, f"maneuver {fleet.base.maneuver}: the library spans vertical maneuvers"
    intruder = Track(tuple(float(x) for x in np.asarray(w.start) + (u.departure - w.departure) * w.velocity),
                     tuple(float(x) for x in w.velocity))
    try:
        sc = _scenario(fleet, i, [(j, _straight_path(w))]).replace(
            intruders=(intruder,), safety_distance=fleet.pair_radius(i, j))
        res = library.query(sc, fallback=False)
    except (LibraryError, ScenarioError) as e:
        return None, str(e)
    f = trajectory_function(u, UAVPlan(u.name, OPTIMAL, True, result=res, offset=u.departure))
    for k, path in neighbours:
        t0, t1 = max(u.departure, path.span[0]), min(u.arrival, path.span[1])
        if t1 <= t0:
            continue
        need = fleet.pair_radius(i, k) + path.margin
        sep, ts = pair_minimum(f, path.at, t0, t1, need)
        if sep < need * (1 - PAIR_RTOL):
            return None, (f"the library plan comes to {sep:.6g} m of {fleet.uavs[k].name} at t = {ts:.6g} s "
                          f"(needs {need:.6g} m)")
    return res, res.reason


def _clear(u: FleetUAV, r: float, path: SampledPath) -> bool:
    """The straight route of ``u`` keeps at least r from ``path`` (continuous time)."""
    sc = Scenario(own=own_track(u), intruders=(), safety_distance=r, horizon=u.duration)
    rel = RelativePath(path.shifted(u.departure), route_frame(sc))
    return rel.closest_approach(u.duration)[1] >= (r + path.margin) * (1 - SEPARATION_RTOL)


# --------------------------------------------------------------------------------------------
# The fleet
# --------------------------------------------------------------------------------------------
def plan_fleet(
    fleet: Fleet,
    *,
    workers: int = 1,
    scheduler: str | None = None,
    executor: Executor | None = None,
    solver: str = "CLARABEL",
    reach: float | None = None,
    library: Library | str | os.PathLike[str] | None = None,
    fast: bool | str = True,
) -> FleetResult:
    """Deconflict ``fleet`` by priority and verify every pair over continuous time.

    Parameters
    ----------
    fleet : Fleet
    workers : int
        Worker processes (1: plan in this process).
    scheduler : str, optional
        Address of a Dask distributed scheduler (``tcp://host:port``); overrides ``workers``.
    executor : concurrent.futures.Executor, optional
        Use this executor instead (not shut down here).
    solver : str
        QP solver of the one-sided planner.
    reach : float, optional
        Pairs whose straight routes come within ``r + reach`` (m) are planned against each
        other (default :data:`REACH_FACTOR` times the largest r).
    library : Library or path, optional
        An offline trajectory library (:class:`cvxavoid.library.Library`, or the directory of
        one), queried first for every UAV that meets a single higher-priority UAV flying its
        straight route (:func:`library_plan`); default none (every plan is a QP).
    fast : bool or str
        The planners' ``fast`` option (:class:`cvxavoid.convex.planner.Planner`). Default True:
        the exact active-set solver, KKT-checked, with the plain solve where it cannot certify;
        on the shared class planners it is built once per class (same plans as ``False`` to
        1e-11 in J on the 200-UAV city fleet, 30 % less CPU).

    Returns
    -------
    FleetResult
        Every UAV is in it, with its status; unplanned UAVs keep their straight route in the
        final verification, and the pairs left in conflict are listed.
    """
    from cvxavoid.executors import make_executor

    if library is not None and not isinstance(library, Library):
        library = Library.open(library)
    timings: dict[str, float] = {}
    c0, w0 = time.process_time(), time.perf_counter()
    scr = screen(fleet, reach)
    timings["screening"] = time.perf_counter() - w0
    n = len(fleet.uavs)
    rank = {i: k for k, i in enumerate(fleet.order)}
    higher: list[list[int]] = [[] for _ in range(n)]
    conflict_pairs = set()
    for (a, b), nb, cf in zip(scr.pairs.tolist(), scr.neighbour.tolist(), scr.conflict.tolist(), strict=True):
        if nb:
            hi, lo = (a, b) if rank[a] < rank[b] else (b, a)
            higher[lo].append(hi)
        if cf:
            conflict_pairs.add((min(a, b), max(a, b)))
    w1 = time.perf_counter()
    own_executor = None
    label = "this process"
    if executor is None and (workers > 1 or scheduler):
        executor, own_executor, label = make_executor(workers, scheduler)
    elif executor is not None:
        label = type(executor).__name__
    paths: dict[int, SampledPath] = {}
    plans: dict[int, UAVPlan] = {}
    waiting = {i: set(higher[i]) for i in range(n)}
    dependants: list[list[int]] = [[] for _ in range(n)]
    for i in range(n):
        for j in higher[i]:
            dependants[j].append(i)
    running: dict = {}
    planned_relations = 0
    refusals: dict[int, str] = {}  # why the library did not serve a UAV

    def finish(i: int, plan: UAVPlan, path: SampledPath) -> list[int]:
        plans[i], paths[i] = plan, path
        ready = []
        for k in dependants[i]:
            waiting[k].discard(i)
            if not waiting[k]:
                ready.append(k)
        return ready

    def start(i: int) -> list[int]:
        """Decide UAV i (unchanged, or submit / run its plan); returns UAVs made ready."""
        nonlocal planned_relations
        u = fleet.uavs[i]
        hs = sorted(higher[i], key=rank.__getitem__)
        meets = [j for j in hs if (plans[j].maneuvered and not _clear(u, fleet.pair_radius(i, j), paths[j]))
                 or (not plans[j].maneuvered and (min(i, j), max(i, j)) in conflict_pairs)]
        if not meets:
            return finish(i, UAVPlan(u.name, UNCHANGED), _straight_path(u))
        planned_relations += len(hs)
        names = [fleet.uavs[j].name for j in hs]
        if library is not None and len(meets) == 1 and not plans[meets[0]].maneuvered:
            t_lib = time.perf_counter()
            res, why = library_plan(fleet, i, meets[0], library, [(j, paths[j]) for j in hs])
            if res is not None:
                plan = UAVPlan(u.name, OPTIMAL, True, "library", "vertical", float(res.cost),
                               f"library: {why}", names, time.perf_counter() - t_lib, res, u.departure)
                return finish(i, plan, path_of_result(u, plan))
            refusals[i] = why or "refused (no reason given)"
        sc = _scenario(fleet, i, [(j, paths[j]) for j in hs])
        if executor is None:
            return done(i, names, *_plan_job(sc, solver, fast))
        running[executor.submit(_remote_job, _picklable(sc), solver, fast)] = (i, names)
        return []

    def done(i: int, names: list[str], pieces: list, notes: str, seconds: float) -> list[int]:
        u = fleet.uavs[i]
        refusal = refusals.get(i, "")
        lib_note = f"library: {refusal}" if refusal else ""
        pieces = [(u.departure + a, res) for a, res in pieces]
        offset, result = pieces[-1] if pieces else (u.departure, None)
        if pieces and all(res is not None and res.ok for _, res in pieces):
            channels = "+".join(dict.fromkeys(res.maneuver for _, res in pieces))
            plan = UAVPlan(u.name, OPTIMAL, True, "qp", channels, float(sum(res.cost for _, res in pieces)),
                           "; ".join(x for x in (lib_note, notes) if x), names, seconds, pieces[0][1],
                           pieces[0][0], pieces, library_refusal=refusal)
            return finish(i, plan, path_of_result(u, plan))
        status = SOLVER_ERROR if result is None else result.status
        msg = notes or (result.message if result is not None else "")
        if status == OPTIMAL:  # a plan that failed its own verification is not a plan
            status = SOLVER_ERROR
            if result.verification is not None:
                msg += "; verification: " + "; ".join(result.verification.problems)
        msg = "; ".join(x for x in (lib_note, msg) if x)
        plan = UAVPlan(u.name, status, False, None, None, float("nan"), msg.strip("; "), names, seconds,
                       result, offset, library_refusal=refusal)
        return finish(i, plan, _straight_path(u))  # it stays in the airspace on its route

    try:
        queue = [i for i in fleet.order if not waiting[i]]
        while queue or running:
            while queue:
                queue.extend(start(queue.pop(0)))
            if running:
                finished, _ = wait(list(running), return_when=FIRST_COMPLETED)
                for fut in finished:
                    i, names = running.pop(fut)
                    try:
                        pieces, notes, seconds = fut.result()
                        pieces = _restore(pieces)
                    except Exception as e:  # noqa: BLE001 - a crashed worker is reported
                        pieces, notes, seconds = [], f"worker failed: {type(e).__name__}: {e}", 0.0
                    queue.extend(done(i, names, pieces, notes, seconds))
                queue.sort(key=rank.__getitem__)
    finally:
        if own_executor is not None:
            own_executor()
    timings["planning"] = time.perf_counter() - w1
    missing = [fleet.uavs[i].name for i in range(n) if i not in plans]
    assert not missing, f"unplanned UAVs {missing}"  # a dependency cycle is impossible (ranks)
    w2 = time.perf_counter()
    uav_plans = [plans[i] for i in range(n)]
    min_ratio, min_pair, conflicts, verified_pairs = _verify(fleet, uav_plans, scr)
    timings["verification"] = time.perf_counter() - w2
    timings["total"] = time.perf_counter() - w0
    timings["cpu_main"] = time.process_time() - c0
    timings["planners_wall_sum"] = float(sum(p.planning_time for p in uav_plans))
    verified = not conflicts and all(p.status in (UNCHANGED, OPTIMAL) for p in uav_plans)
    counts = {
        "uavs": n,
        "pairs_total": n * (n - 1) // 2,
        "pairs_screened": int(len(scr.pairs)),
        "pairs_neighbours": int(scr.neighbour.sum()),
        "pairs_conflicting_routes": int(scr.conflict.sum()),
        "pairs_planned": int(planned_relations),
        "pairs_verified": int(verified_pairs),
        "maneuvered": int(sum(p.maneuvered for p in uav_plans)),
        "sources": {src: int(sum(p.source == src for p in uav_plans)) for src in ("library", "qp")},
        "library_refused": int(sum(bool(p.library_refusal) for p in uav_plans)),
        "unplanned": int(sum(p.status not in (UNCHANGED, OPTIMAL) for p in uav_plans)),
        "extra_cost": float(sum(p.cost for p in uav_plans if p.maneuvered)),
    }
    return FleetResult(fleet, uav_plans, min_ratio, min_pair, conflicts, verified, counts, timings, label)


# --------------------------------------------------------------------------------------------
# Independent verification
# --------------------------------------------------------------------------------------------
def trajectory_function(u: FleetUAV, plan: UAVPlan):
    """``f(t) -> (len(t), 3)`` world positions at fleet times (the plan's polynomials, or the
    straight route); inf where the UAV is not in the air."""
    if not plan.maneuvered:
        return u.route_at

    def f(t: np.ndarray) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        out = u.route_at(t)
        for offset, result in plan.pieces:
            s = t - offset
            m = (s >= 0.0) & (s <= result.scenario.horizon)
            if m.any():
                out[m] = result.position_at(s[m])
        return out

    return f


def pair_minimum(f, g, t0: float, t1: float, radius: float) -> tuple[float, float]:
    """Least distance of trajectories ``f`` and ``g`` over ``[t0, t1]`` and its time: a dense
    grid, then a fine grid over the two grid intervals around the global minimum and every local
    minimum below ``radius (1 + 1e-3)``."""
    k = max(VERIFY_SAMPLES, int(math.ceil((t1 - t0) / VERIFY_DT)) + 1)
    t = np.linspace(t0, t1, k)
    d = np.linalg.norm(f(t) - g(t), axis=1)
    loc = np.flatnonzero((d[1:-1] <= d[:-2]) & (d[1:-1] <= d[2:])) + 1
    cand = np.unique(np.r_[int(np.argmin(d)), loc[d[loc] <= radius * (1 + 1e-3)]])
    best, best_t = float(d[cand[0]]), float(t[cand[0]])
    for c in cand:
        fine = np.linspace(t[max(c - 1, 0)], t[min(c + 1, k - 1)], VERIFY_FINE)
        df = np.linalg.norm(f(fine) - g(fine), axis=1)
        m = int(np.argmin(df))
        if df[m] < best:
            best, best_t = float(df[m]), float(fine[m])
        if d[c] < best:
            best, best_t = float(d[c]), float(t[c])
    return best, best_t


def _deviation(u: FleetUAV, plan: UAVPlan) -> float:
    if not plan.maneuvered:
        return 0.0
    return max(float(np.max(np.linalg.norm(res.deviation_at(np.linspace(0.0, res.scenario.horizon, 2001)),
                                            axis=1))) for _, res in plan.pieces) * 1.01 + 1e-6


def _verify(fleet: Fleet, plans: list[UAVPlan], scr: Screening):
    """Every pair that could be within r: ``(min ratio, its pair, conflicts, pairs measured)``."""
    uavs = fleet.uavs
    dev = np.array([_deviation(u, p) for u, p in zip(uavs, plans, strict=True)])
    R = fleet.radii()
    pairs = scr.pairs
    if len(uavs) > 1 and 2 * dev.max() > scr.reach:  # deviations beyond the screening reach
        pairs = _candidates(uavs, R.max() + 2 * dev.max(), WINDOW)
    t0, dur, s, vr = _route_pairs(uavs, pairs)
    dmin, tau = _route_min(s, vr, dur)
    r = R[pairs[:, 0], pairs[:, 1]] if len(pairs) else np.zeros(0)
    # a lower bound of each pair's ratio (triangle inequality); measure in its order until the
    # bound alone shows the rest safe and above the least ratio found
    lower = (dmin - dev[pairs[:, 0]] - dev[pairs[:, 1]]) / np.where(r > 0, r, 1.0) if len(pairs) else r
    best, best_pair, conflicts, measured = math.inf, None, [], 0
    fns: dict = {}
    for k in np.argsort(lower, kind="stable"):
        if dur[k] < 0:
            continue
        if lower[k] >= best and lower[k] >= 1.0:
            break
        i, j = (int(x) for x in pairs[k])
        if dev[i] == 0 and dev[j] == 0:
            sep, ts = float(dmin[k]), float(t0[k] + tau[k])  # exact on two straight routes
        else:
            fi = fns.setdefault(i, trajectory_function(uavs[i], plans[i]))
            fj = fns.setdefault(j, trajectory_function(uavs[j], plans[j]))
            sep, ts = pair_minimum(fi, fj, t0[k], t0[k] + dur[k], r[k])
        measured += 1
        if sep < r[k] * (1 - SEPARATION_RTOL):
            conflicts.append((uavs[i].name, uavs[j].name, float(sep), float(r[k]), float(ts)))
        if sep / r[k] < best:
            best, best_pair = sep / r[k], (uavs[i].name, uavs[j].name)
    return float(best), best_pair, conflicts, measured
