"""Independent checks of a planned trajectory (never trust the solver's status).

Everything is recomputed from the SI node values with :mod:`cvxavoid.transcription.lg` and the
channel models, never from the QP's matrices, constraints or duals:

- dynamics residual of the LG collocation equations and of the segment quadrature (continuity);
- boundary conditions (equilibrium on the route at t = 0 and t = T);
- input limits at the LG points, and the input and attitude polynomials between them over
  *continuous* time (a problem when the planner bounds them at every time, ``limit_rtol``);
- the a posteriori mesh error: each segment flown exactly with its own input from its own start
  state (:func:`cvxavoid.transcription.error.segment_errors`), against the planned position;
- minimum separation from every intruder over *continuous* time.

No check uses a dense grid: each is a polynomial per piece, bounded through its Chebyshev
coefficients (a discrete cosine transform of its values: well conditioned at every degree) and
minimized by branch and bound where the bound does not clear it
(:mod:`cvxavoid.verification.polynomial`). On a piece where the own deviation (route frame) and
the intruder's relative position are polynomials of degree p -- an LG segment against a straight
intruder (p = the segment's degree), or a segment cut at the knots of a curved intruder's cubic
Hermite pieces (:class:`~cvxavoid.encounter.paths.SampledPath`, p >= 3) -- the squared distance
is a polynomial of degree 2p; segments whose lower bound stays above the lowest value found are
cleared, the others split and bounded again until the minimum is certified to
``SEPARATION_ATOL`` r (the reported value is attained, and nothing lower by more exists). The
input (degree N - 1) and the attitude (degree N) of each segment are within their limits when
their bounds are; where a bound is not, the polynomial's extremum is computed the same way.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from cvxavoid.encounter.geometry import RelativePath, RelativeTrack
from cvxavoid.transcription.error import segment_errors
from cvxavoid.transcription.lg import differentiation_matrix, lg_nodes, support_points
from cvxavoid.transcription.model import ChannelModel
from cvxavoid.transcription.trajectory import ChannelTrajectory
from cvxavoid.verification.polynomial import (
    below,
    chebyshev_matrix,
    chebyshev_s,
    lower_bound,
    minimize,
    squared_norm_coefficients,
    subdivide,
    values_to_coefficients,
)

__all__ = [
    "Verification",
    "verify_plan",
    "deviation_function",
    "dip_times",
    "SEPARATION_RTOL",
    "RESIDUAL_TOL",
    "DENSE_SAMPLES",
]

#: A plan is safe when its continuous-time separation is at least r (1 - SEPARATION_RTOL).
SEPARATION_RTOL = 1e-4
#: The separation minimum is certified to this fraction of r (as an absolute tolerance of
#: ``SEPARATION_ATOL r^2`` on the squared distance: ``SEPARATION_ATOL r / 2`` near r).
SEPARATION_ATOL = 1e-9
#: Relative tolerance on dynamics, continuity and boundary residuals, and on input limits.
RESIDUAL_TOL = 1e-6
#: Relative tolerance of the attitude-limit check (see verify_plan).
ATTITUDE_RTOL = 0.03
#: An input or attitude polynomial whose Chebyshev bounds exceed a limit by at most this
#: fraction of it is reported with that excess (an upper bound), not searched for its extremum.
BOUND_RTOL = 1e-6
#: Samples of a uniform grid over the horizon where a planner wants separations sampled (the
#: SCP's side detection); the verification itself uses no grid.
DENSE_SAMPLES = 20_001
#: Samples of the uniform grid on which :func:`dip_times` looks for separation dips.
DIP_SAMPLES = 2 * DENSE_SAMPLES - 1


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
        Max excess of the input *polynomial* over its limits over continuous time (N); a problem
        when above ``limit_rtol`` of the limit (the default ``bernstein`` inputs bound it at
        every time), otherwise informational (``inputs: nodes`` / ``dense`` impose the limits
        at points only; a tracking controller with saturation in the loop absorbs it). Below
        ``BOUND_RTOL`` of the limit it is the excess of the Chebyshev bounds (an upper
        bound), above it the polynomial's extremum.
    attitude_violation : float
        Max excess of the |roll| / |pitch| polynomial over ``attitude_limit`` over continuous
        time (rad), in the same way; 0 without a limit.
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


def dip_times(
    trajs: Mapping[int, ChannelTrajectory],
    tracks: Sequence[RelativeTrack | RelativePath],
    safety_distance: float,
    horizon: float,
    rtol: float,
) -> list[np.ndarray]:
    """Per intruder, the times of a uniform ``DIP_SAMPLES``-point grid over [0, T] at which the
    separation is below ``r (1 - rtol)`` (and the middle of every dip too short to hold one of
    them): where a planner re-samples its keep-out (both the one-sided planner and the
    free-maneuver SCP use it). The dips are found exactly, per piece, as in the verification
    (:func:`cvxavoid.verification.polynomial.below`); only the grid is sampled."""
    pieces = _Pieces(trajs, horizon)
    grid = np.linspace(0.0, horizon, DIP_SAMPLES)
    level = (safety_distance * (1 - rtol)) ** 2
    out = []
    for track in tracks:
        times = []
        groups, f = pieces.squared_distance(track)
        for s0, s1 in below(groups, level, f):
            inside = grid[np.searchsorted(grid, s0, side="right"):np.searchsorted(grid, s1, side="left")]
            times.append(inside if len(inside) else np.array([0.5 * (s0 + s1)]))
        out.append(np.concatenate(times) if times else np.zeros(0))
    return out


def _channel_groups(traj: ChannelTrajectory, kind: str, column: int = 0):
    """Per degree, the Chebyshev coefficients on each whole segment of the input polynomial
    (``kind="inputs"``) or of state ``column``'s polynomial (``"states"``), from the node
    values: ``[(coef (segments, q + 1), starts, ends), ...]``."""
    count = np.array([len(u) for u in traj.inputs])
    out = []
    for N in np.unique(count):
        segs = np.flatnonzero(count == N)
        if kind == "inputs":
            C = chebyshev_matrix(lg_nodes(int(N))[0])
            V = np.array([traj.inputs[s] for s in segs])
        else:
            C = chebyshev_matrix(support_points(int(N)))
            V = np.array([traj.states[s][:, column] for s in segs])
        out.append((V @ C.T, traj.breaks[segs], traj.breaks[segs + 1]))
    return out


def _excess(groups, evaluate: Callable[[np.ndarray], np.ndarray], lo: float, hi: float) -> float:
    """Largest excess (>= 0) of a piecewise polynomial over ``[lo, hi]`` over continuous time.

    The margin ``min(hi - P, P - lo)`` is minimized at once over both limits
    (:func:`~cvxavoid.verification.polynomial.minimize`: both margins' pieces, floor 0).
    Where the Chebyshev bounds (:func:`~cvxavoid.verification.polynomial.lower_bound`) exceed
    the limits by at most ``BOUND_RTOL`` of the limit, that excess of the bounds is returned (a
    rigorous upper bound, e.g. a solver's tolerance on a saturated input); otherwise the
    polynomial's extremum, certified to ``BOUND_RTOL`` of the limit (0 when it is within).
    """
    tol = BOUND_RTOL * min(abs(x) for x in (lo, hi) if x) if (lo or hi) else BOUND_RTOL
    margin = []  # both limits' margins, on quarters of the segments (the planner's Bernstein
    # pieces, whose ends are where a saturated input touches its limit), one array per degree
    for c, a, b in groups:
        m = np.concatenate([hi - c[:, :1], -c[:, 1:]], axis=1)
        m = np.concatenate([m, np.concatenate([c[:, :1] - lo, c[:, 1:]], axis=1)])
        margin.append(subdivide(m, np.concatenate([a, a]), np.concatenate([b, b]), 4))
    worst = max(float(-lower_bound(m).min()) for m, _, _ in margin)
    if worst <= tol:
        return max(worst, 0.0)

    def value(t):
        p = evaluate(t)
        return np.minimum(hi - p, p - lo)

    low = minimize(margin, value, floor=0.0, atol=tol)
    return 0.0 if low is None else max(-low[0], 0.0)


class _Pieces:
    """The pieces on which the own deviation and an intruder's relative position are both
    polynomials, with the Chebyshev coefficients of the squared distance on each.

    For a straight intruder the pieces are the segments of the union of the channels' meshes
    (degree: the largest segment degree there); a curved one
    (:class:`~cvxavoid.encounter.geometry.RelativePath`) cuts them at its cubic Hermite knots,
    restricted to the time it is in the airspace (degree at least 3). The own deviation is
    evaluated once per set of pieces and shared by the intruders that use it.
    """

    def __init__(self, trajs: Mapping[int, ChannelTrajectory], horizon: float) -> None:
        self.trajs = trajs
        self.dev = deviation_function(trajs)
        self.breaks = np.unique(np.concatenate([tr.breaks for tr in trajs.values()] or [[0.0, horizon]]))
        self.horizon = horizon
        self._straight = None

    def _layout(self, cuts: np.ndarray, min_degree: int):
        a, b = cuts[:-1], cuts[1:]
        mid = 0.5 * (a + b)
        degree = np.full(len(a), min_degree)
        for tr in self.trajs.values():
            seg = np.clip(np.searchsorted(tr.breaks, mid, side="right") - 1, 0, len(tr.inputs) - 1)
            degree = np.maximum(degree, np.array([len(u) for u in tr.inputs])[seg])
        groups = []
        for p in np.unique(degree):
            sel = np.flatnonzero(degree == p)
            t = a[sel, None] + chebyshev_s(int(p))[None, :] * (b - a)[sel, None]
            groups.append((a[sel], b[sel], t, self.dev(t.ravel()).reshape(*t.shape, 3)))
        return groups

    def squared_distance(self, track) -> tuple[list, Callable[[np.ndarray], np.ndarray]]:
        """``(groups, f)`` for :func:`~cvxavoid.verification.polynomial.minimize`: the pieces'
        Chebyshev coefficients of the squared distance to ``track``, and the squared distance
        itself (exact evaluation)."""
        if isinstance(track, RelativePath):
            lo, hi = max(track.path.span[0], 0.0), min(track.path.span[1], self.horizon)
            if lo > hi:
                return [], track.held
            knots = track.path.t[(track.path.t > lo) & (track.path.t < hi)]
            inner = self.breaks[(self.breaks > lo) & (self.breaks < hi)]
            cuts = np.unique(np.concatenate([[lo, hi], inner, knots]))
            layout = self._layout(cuts, 3) if len(cuts) > 1 else []
            rel = track.held
        else:
            if self._straight is None:
                self._straight = self._layout(self.breaks, 1)
            layout, rel = self._straight, track.at
        groups = []
        for a, b, t, dev in layout:
            G = values_to_coefficients(dev - rel(t))
            groups.append((squared_norm_coefficients(G), a, b))

        def f(t: np.ndarray) -> np.ndarray:
            g = self.dev(t) - rel(t)
            return np.einsum("ij,ij->i", g, g)

        return groups, f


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
        Bound on roll / pitch (rad), checked over continuous time with relative tolerance
        ``ATTITUDE_RTOL``: a planner that imposes it at points only (the support points and
        uniform points of each segment) lets the polynomial ring slightly between them at the
        bound's junctions (measured up to 2.5 % on the bundled encounters with a 0.3 rad limit).
    limit_rtol : float, optional
        When the planner bounds the input and attitude polynomials at every time (Bernstein
        rows), the relative tolerance of both over continuous time (instead of
        ``ATTITUDE_RTOL``; the input overshoot is then a problem too).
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
    overshoot = att = 0.0
    for axis, traj in trajs.items():
        lo, hi = models[axis].input_bounds
        overshoot = max(overshoot, _excess(_channel_groups(traj, "inputs"), traj.inputs_at, lo, hi))
        state = models[axis].attitude_state  # roll / pitch, by name
        if attitude_limit is not None and state is not None:
            att = max(att, _excess(_channel_groups(traj, "states", state),
                                   lambda t, tr=traj, k=state: tr.states_at(t, state=k),
                                   -attitude_limit, attitude_limit))
    pieces = _Pieces(trajs, horizon)
    seps, times = [], []
    for track in tracks:
        # to 1e-9 r: the squared distance within 1e-9 r^2 near r
        value, tm = minimize(*pieces.squared_distance(track), atol=SEPARATION_ATOL * safety_distance**2)
        seps.append(float(np.sqrt(value)))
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
