"""Independent checks of a planned trajectory (never trust the solver's status).

Everything is recomputed from the SI node values with :mod:`cvxavoid.transcription.lg` and the channel
models, not from the QP's matrices:

- dynamics residual of the LG collocation equations and of the segment quadrature (continuity);
- boundary conditions (equilibrium on the route at t = 0 and t = T);
- input limits at the LG points, and the input polynomial between them on the dense grid
  (a problem when the planner bounds it at every time, ``limit_rtol``);
- the a posteriori mesh error: each segment flown exactly with its own input from its own start
  state (:func:`cvxavoid.transcription.error.segment_errors`), against the planned position;
- minimum separation from every intruder over *continuous* time: the state polynomials are
  evaluated on a dense grid (20 001 samples over the horizon, 3 ms apart for T = 60 s) and the
  global minimum and every near-critical local one are refined on a local grid 1/128 as fine
  (the separation error is then second order in 12 microseconds).

The dense-grid interpolation matrices depend only on the mesh's node times, so they are built
once per mesh and reused by the next plans on it (a Planner's re-solves); they are checked
against the plain Lagrange formula in tests/test_verify.py.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from cvxavoid.encounter.geometry import RelativeTrack
from cvxavoid.transcription.error import segment_errors
from cvxavoid.transcription.lg import differentiation_matrix, lg_nodes
from cvxavoid.transcription.model import ChannelModel
from cvxavoid.transcription.trajectory import ChannelTrajectory

__all__ = [
    "Verification",
    "verify_plan",
    "separation_profile",
    "deviation_function",
    "dip_times",
    "SEPARATION_RTOL",
    "RESIDUAL_TOL",
]

#: A plan is safe when its continuous-time separation is at least r (1 - SEPARATION_RTOL).
SEPARATION_RTOL = 1e-4
#: Relative tolerance on dynamics, continuity and boundary residuals, and on input limits.
RESIDUAL_TOL = 1e-6
#: Relative tolerance of the attitude-limit check (see verify_plan).
ATTITUDE_RTOL = 0.03
#: Samples of the dense separation grid.
DENSE_SAMPLES = 20_001
#: Samples of the uniform grid on which :func:`dip_times` looks for separation dips.
DIP_SAMPLES = 2 * DENSE_SAMPLES - 1
#: Local minima refined per intruder, and the samples of each local refinement grid.
REFINED_MINIMA = 8
FINE_SAMPLES = 257


@dataclass(frozen=True)
class Verification:
    """Solver-independent verification of one plan.

    Attributes
    ----------
    dynamics_residual : float
        Max collocation defect relative to the state magnitude.
    continuity_residual : float
        Max jump between a segment's quadrature end state and the next segment's start.
    boundary_error : float
        Max deviation-state error at t = 0 and t = T, relative to the state magnitude.
    input_violation : float
        Max excess of an input over its limits at the LG points (N), where they are imposed.
    input_overshoot : float
        Max excess of the input *polynomial* over its limits on the dense grid (N); a problem
        when above ``limit_rtol`` of the limit (the default ``bernstein`` inputs bound it at
        every time), otherwise informational (``inputs: nodes`` / ``dense`` impose the limits
        at points only; a tracking controller with saturation in the loop absorbs it).
    attitude_violation : float
        Max excess of |roll| / |pitch| over ``attitude_limit`` on the dense grid (rad); 0 without
        a limit.
    min_separation, min_separation_time : float
        Over continuous time and all intruders (m, s); inf / nan without intruders.
    separations, separation_times : list of float
        Per-intruder continuous-time minimum (m) and when it occurs (s).
    safe : bool
        ``min_separation >= r (1 - SEPARATION_RTOL)``.
    ok : bool
        Safe and all residuals within tolerance.
    problems : list of str
        What failed, in words.
    segment_errors : list of float
        Per segment of the mesh (of the first channel's, for a several-channel plan: one mesh
        is shared), the largest difference (m) between the planned position and the exact
        response to the planned input from the planned state at the segment's start (the
        largest over the channels).
    mesh_error : float
        The largest of them (m); a problem when above ``mesh_tolerance``.
    """

    dynamics_residual: float
    continuity_residual: float
    boundary_error: float
    input_violation: float
    input_overshoot: float
    attitude_violation: float
    min_separation: float
    min_separation_time: float
    separations: list[float]
    separation_times: list[float]
    safe: bool
    ok: bool
    problems: list[str] = field(default_factory=list)
    segment_errors: list[float] = field(default_factory=list)
    mesh_error: float = 0.0

    def to_dict(self) -> dict:
        """JSON-friendly dict."""
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def _residuals(traj: ChannelTrajectory, model: ChannelModel) -> tuple[float, float, float, float]:
    """Collocation defect, continuity jump, boundary error (relative to the state magnitude)
    and input-limit excess at the LG points; segments of equal degree at once."""
    scale = np.max(np.abs(np.vstack(traj.states)), axis=0)
    scale = np.maximum(scale, 1e-12 * max(scale.max(), 1.0))
    lo, hi = model.input_bounds
    n_seg = len(traj.states)
    degree = np.array([len(u) for u in traj.inputs])
    half_h = np.diff(traj.breaks) / 2
    ends = np.empty((n_seg, scale.size))
    dyn = 0.0
    for N in np.unique(degree):
        segs = np.flatnonzero(degree == N)
        X = np.array([traj.states[s] for s in segs])  # (segments, N + 1, n)
        U = np.array([traj.inputs[s] for s in segs])  # (segments, N)
        h = half_h[segs][:, None, None]
        f = X[:, 1:] @ model.A.T + U[:, :, None] * model.B[:, 0]
        defect = np.einsum("kj,sjn->skn", differentiation_matrix(int(N)), X) - h * f
        dyn = max(dyn, float(np.max(np.abs(defect) / scale)))
        ends[segs] = X[:, 0] + h[:, 0] * np.einsum("k,skn->sn", lg_nodes(int(N))[1], f)
    nxt = np.vstack([np.array([traj.states[s][0] for s in range(1, n_seg)]).reshape(-1, scale.size),
                     traj.terminal_state[None, :]])
    cont = float(np.max(np.abs(ends - nxt) / scale))
    u = np.concatenate(traj.inputs)
    viol = float(np.max(np.maximum(lo - u, u - hi), initial=0.0))
    bc = float(max(np.max(np.abs(traj.states[0][0]) / scale), np.max(np.abs(traj.terminal_state) / scale)))
    return dyn, cont, bc, viol


def deviation_function(trajs: Mapping[int, ChannelTrajectory]):
    """``dev(t) -> (len(t), 3)`` deviation in route axes from per-axis channel trajectories."""

    def dev(t: np.ndarray) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        out = np.zeros((len(t), 3))
        for axis, traj in trajs.items():
            out[:, axis] = traj.deviation_at(t)
        return out

    return dev


def separation_profile(dev, tracks: Sequence[RelativeTrack], t: np.ndarray) -> np.ndarray:
    """Separations (len(tracks), len(t)) of the deviated own UAV from each intruder (m)."""
    d = dev(t)
    return np.array([_norms(d - tr.at(t)) for tr in tracks]).reshape(len(tracks), len(t))


def dip_times(
    trajs: Mapping[int, ChannelTrajectory],
    tracks: Sequence[RelativeTrack],
    safety_distance: float,
    horizon: float,
    rtol: float,
) -> list[np.ndarray]:
    """Per intruder, the times of a uniform ``DIP_SAMPLES``-point grid over [0, T] at which the
    separation is below ``r (1 - rtol)``: where a planner re-samples its keep-out (both the
    one-sided planner and the free-maneuver SCP use it)."""
    dev = deviation_function(trajs)
    t = np.linspace(0.0, horizon, DIP_SAMPLES)
    sep = separation_profile(dev, tracks, t)
    return [t[row < safety_distance * (1 - rtol)] for row in sep]


def _norms(v: np.ndarray) -> np.ndarray:
    """Row norms of an (n, 3) array (einsum: much faster than ``norm(axis=1)`` here)."""
    return np.sqrt(np.einsum("ij,ij->i", v, v))


def _continuous_minimum(
    dev, track: RelativeTrack, grid: np.ndarray, dev_grid: np.ndarray, radius: float
) -> tuple[float, float]:
    """Minimum separation over continuous time: dense grid (deviation ``dev_grid`` at
    ``grid``), then a local fine grid at each candidate minimum (the global one and every local
    one within 0.1 % of r)."""
    sep = _norms(dev_grid - track.at(grid))
    interior = np.flatnonzero((sep[1:-1] <= sep[:-2]) & (sep[1:-1] <= sep[2:])) + 1
    near = interior[sep[interior] <= radius * (1 + 1e-3)]
    cand = np.unique(np.r_[np.argmin(sep), near[np.argsort(sep[near])[:REFINED_MINIMA]]])
    best, best_t = float(sep[cand[0]]), float(grid[cand[0]])
    # every candidate's local grid [t_{j-1}, t_{j+1}], evaluated in one batch
    a, b = grid[np.maximum(cand - 1, 0)], grid[np.minimum(cand + 1, len(grid) - 1)]
    fine = (a[:, None] + np.linspace(0.0, 1.0, FINE_SAMPLES)[None, :] * (b - a)[:, None]).ravel()
    s = separation_profile(dev, [track], fine)[0]
    k = int(np.argmin(s))
    if s[k] < best:
        best, best_t = float(s[k]), float(fine[k])
    return best, best_t


#: Dense-grid interpolation operators of recent meshes (a re-solve on one mesh reuses them).
_OPERATORS: OrderedDict = OrderedDict()
_OPERATOR_CACHE = 8


def _dense_operators(traj: ChannelTrajectory, horizon: float, grid: np.ndarray):
    """Sparse state and input interpolation matrices of ``traj``'s mesh at the dense ``grid``.

    They depend only on the node times (and the grid, fixed by the horizon and the breaks),
    never on the solution, so they are computed once per mesh and kept for the next plans.
    """
    # the grid is the uniform one merged with the breaks of every channel: for a given
    # trajectory (its own breaks included) its length determines it
    key = (traj.layout(), horizon, len(grid))
    ops = _OPERATORS.get(key)
    if ops is None:
        ops = (traj.operator(grid, "states"), traj.operator(grid, "inputs"))
        _OPERATORS[key] = ops
        if len(_OPERATORS) > _OPERATOR_CACHE:
            _OPERATORS.popitem(last=False)
    else:
        _OPERATORS.move_to_end(key)
    return ops


def _dense_grid(horizon: float, breaks: np.ndarray) -> np.ndarray:
    """``DENSE_SAMPLES`` uniform times on [0, T] merged with the segment breaks (sorted, unique)."""
    return _dense_grid_cached(float(horizon), np.asarray(breaks, dtype=float).tobytes())


@lru_cache(maxsize=_OPERATOR_CACHE)
def _dense_grid_cached(horizon: float, breaks_bytes: bytes) -> np.ndarray:
    breaks = np.frombuffer(breaks_bytes)
    grid = np.linspace(0.0, horizon, DENSE_SAMPLES)
    extra = np.setdiff1d(breaks[(breaks > 0.0) & (breaks < horizon)], grid)
    grid = np.insert(grid, np.searchsorted(grid, extra), extra) if extra.size else grid
    grid.setflags(write=False)
    return grid


def verify_plan(
    trajs: Mapping[int, ChannelTrajectory],
    models: Mapping[int, ChannelModel],
    tracks: Sequence[RelativeTrack],
    safety_distance: float,
    horizon: float,
    attitude_limit: float | None = None,
    *,
    limit_rtol: float | None = None,
    mesh_tolerance: float | None = None,
) -> Verification:
    """Verify a plan given per-axis channel trajectories and their models.

    Parameters
    ----------
    trajs, models : mapping axis -> ChannelTrajectory / ChannelModel
        The maneuver channels (axis 0 along-track, 1 lateral, 2 vertical).
    tracks : sequence of RelativeTrack
        Every intruder relative to the planned route.
    safety_distance, horizon : float
        r (m) and T (s).
    attitude_limit : float, optional
        Bound on roll / pitch (rad), checked on the dense grid with relative tolerance
        ``ATTITUDE_RTOL``: the planner imposes it at the support points and uniform points of
        each segment, and the polynomial rings slightly between them at the bound's junctions
        (measured up to 2.5 % on the bundled encounters with a 0.3 rad limit).
    limit_rtol : float, optional
        When the planner bounds the input and attitude polynomials at every time (Bernstein
        rows), the relative tolerance of both on the dense grid (instead of ``ATTITUDE_RTOL``;
        the input overshoot is then a problem too).
    mesh_tolerance : float, optional
        Largest acceptable mesh error (m); None: the error is reported only.
    """
    dyn = cont = bc = viol = 0.0
    for axis, traj in trajs.items():
        d, c, b, v = _residuals(traj, models[axis])
        dyn, cont, bc, viol = max(dyn, d), max(cont, c), max(bc, b), max(viol, v)
    seg_err = None
    for axis, traj in trajs.items():
        e = segment_errors(traj, models[axis])
        seg_err = e if seg_err is None or len(seg_err) != len(e) else np.maximum(seg_err, e)
    mesh_error = float(seg_err.max()) if seg_err is not None and len(seg_err) else 0.0
    dev = deviation_function(trajs)
    breaks = np.unique(np.concatenate([tr.breaks for tr in trajs.values()] or [np.array([0.0])]))
    grid = _dense_grid(horizon, breaks)
    overshoot = att = 0.0
    dev_grid = np.zeros((len(grid), 3))
    for axis, traj in trajs.items():
        lo, hi = models[axis].input_bounds
        L_x, L_u = _dense_operators(traj, horizon, grid)
        u = L_u @ traj.node_values("inputs")
        overshoot = max(overshoot, float(np.max(np.maximum(lo - u, u - hi), initial=0.0)))
        X = traj.node_values("states")
        dev_grid[:, axis] = L_x @ X[:, 0]
        state = models[axis].attitude_state  # roll / pitch, by name
        if attitude_limit is not None and state is not None:
            att = max(att, float(np.max(np.abs(L_x @ X[:, state]))) - attitude_limit)
    att = max(att, 0.0)
    seps, times = [], []
    for track in tracks:
        m, tm = _continuous_minimum(dev, track, grid, dev_grid, safety_distance)
        seps.append(m)
        times.append(tm)
    if seps:
        k = int(np.argmin(seps))
        min_sep, min_t = seps[k], times[k]
    else:
        min_sep, min_t = float("inf"), float("nan")
    safe = min_sep >= safety_distance * (1 - SEPARATION_RTOL)
    problems = []
    if not safe:
        problems.append(f"separation {min_sep:.6g} m at t = {min_t:.4g} s is below r = {safety_distance:g} m")
    if dyn > RESIDUAL_TOL:
        problems.append(f"dynamics residual {dyn:.2e} exceeds {RESIDUAL_TOL:g}")
    if cont > RESIDUAL_TOL:
        problems.append(f"continuity residual {cont:.2e} exceeds {RESIDUAL_TOL:g}")
    if bc > RESIDUAL_TOL:
        problems.append(f"boundary error {bc:.2e} exceeds {RESIDUAL_TOL:g}")
    bound_scale = max((max(abs(x) for x in models[a].input_bounds) for a in models), default=1.0)
    if viol > RESIDUAL_TOL * bound_scale:
        problems.append(f"input limits exceeded by {viol:.2e} N")
    if limit_rtol is not None and overshoot > limit_rtol * bound_scale:
        problems.append(f"input polynomial exceeds its limits by {overshoot:.2e} N between the LG points")
    att_rtol = ATTITUDE_RTOL if limit_rtol is None else limit_rtol
    if attitude_limit is not None and att > att_rtol * attitude_limit:
        problems.append(f"attitude limit exceeded by {att:.2e} rad")
    if mesh_tolerance is not None and mesh_error > mesh_tolerance:
        problems.append(
            f"mesh error {mesh_error:.2e} m (a segment flown exactly with its own input) exceeds "
            f"{mesh_tolerance:.2e} m"
        )
    return Verification(
        dyn,
        cont,
        bc,
        viol,
        overshoot,
        att,
        float(min_sep),
        float(min_t),
        seps,
        times,
        safe,
        not problems,
        problems,
        [float(x) for x in (seg_err if seg_err is not None else [])],
        mesh_error,
    )
