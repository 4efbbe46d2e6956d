"""Discretization options: the mesh and the keep-out sample times, with their defaults.

``scenario.discretization`` keys (all optional):

==================== ============================================= ==========================
key                  meaning                                       default
==================== ============================================= ==========================
mesh                 ``auto`` (conflict-resolved multi-interval)     ``auto``
                     or ``single`` (one global polynomial)
degree               LG points per segment                         7 (auto), 41 (single)
segment_duration     fine-segment length in s (auto mesh, on a     min(6 / omega, 0.85 s)
                     global grid of multiples of it)               (0.84 s lat., 0.85 s vert.),
                                                                   halved for short windows
                                                                   (:func:`fine_segment`)
keepout              ``dense`` (sample times + compensation) or    ``dense``
                     ``nodes`` (collocation points only, as in
                     the paper; the path may cut the sphere)
samples_per_segment  uniform keep-out samples per segment          2 * degree + 2
inputs               ``bernstein``: input (and attitude) limits on  ``bernstein``
                     the Bernstein coefficients of the polynomial  (``dense`` for ``single``)
                     on 4 pieces of every segment, so they hold
                     at every time; ``dense``: at the LG points
                     and samples_per_segment + 1 uniform points
                     of every segment; ``nodes``: at the LG points
mesh_tolerance       a posteriori mesh error tolerance (units of   1e-4
                     r): every segment flown exactly with its own
                     input from its own start state stays within
                     it of the planned position; the planner
                     refines (hp) the segments that do not
==================== ============================================= ==========================

Defaults were chosen by the convergence study in ``tests/test_accuracy.py``: on every bundled
encounter the default mesh is within 0.5 % of the fine-grid reference. The mesh is a start:
:class:`cvxavoid.convex.planner.Planner` refines it until the a posteriori error estimate
(:mod:`cvxavoid.transcription.error`) meets ``mesh_tolerance``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import scipy.sparse as sp

from cvxavoid.encounter.geometry import KeepOut
from cvxavoid.exceptions import ProblemError, ScenarioError
from cvxavoid.scenario import MAX_HORIZON, Scenario, horizon_too_long
from cvxavoid.transcription.collocation import Transcription
from cvxavoid.transcription.mesh import Mesh, conflict_mesh, fine_region, merge_intervals, single_interval
from cvxavoid.transcription.model import ChannelModel, characteristic_frequency, slowest_decay_rate

__all__ = [
    "Discretization", "discretize", "resolution", "time_scales", "fine_segment", "keepout_samples",
    "uniform_samples",
    "DEFAULT_DEGREE", "SINGLE_DEGREE",
]

DEFAULT_DEGREE = 7
#: where input limits are imposed: "nodes" (the LG points, standard for pseudospectral methods,
#: but the input polynomial then overshoots between them by up to 1.6 N over a 1.2 N limit),
#: "dense" (also at uniform points of every segment: it still overshoots between them, by up
#: to 15 % on random encounters) or "bernstein" (the Bernstein coefficients of the input
#: polynomial on pieces of every segment: eq. (6) holds at every time; the default, except on
#: the single-interval mesh, whose degree-41 Bernstein basis is ill conditioned, where it is
#: "dense")
DEFAULT_INPUTS = "bernstein"
SINGLE_DEGREE = 41
#: fine segment length in characteristic times 1/omega, and at most MAX_SEGMENT seconds: the
#: lateral channel's 6 / omega is 0.84 s; the vertical channel's (3.7 s) is capped, because its
#: bang-bang thrust switches inside a segment (3 s segments planned random vertical encounters
#: 2 % above the fine-grid reference, 0.75 s ones 0.04 %)
SEGMENT_TIMES = 6.0
MAX_SEGMENT = 0.85
#: fine segments per window, at least: the default fine segment is halved until it is at most
#: max(shortest window, SEGMENT_TIMES / omega) / WINDOW_SEGMENTS (:func:`fine_segment`)
WINDOW_SEGMENTS = 4
#: the unconstrained optimum decays by this factor over the mesh margin
MARGIN_DECAY = 1e-5
#: keep-out samples per window equally spaced in angle (clustered at the window edges)
ANGLE_SAMPLES = 200
#: padding of the sampled region around each window, in characteristic times
PAD_TIMES = 8.0
#: default a posteriori mesh tolerance (option ``mesh_tolerance``), in safety distances: every
#: segment flown exactly with its own input stays this close to the planned position
MESH_TOLERANCE = 1e-4
#: largest spacing of the uniform keep-out samples, in characteristic times
SAMPLE_SPACING = 0.5


@dataclass(frozen=True)
class Discretization:
    """Mesh, keep-out sample times and the region they cover."""

    mesh: Mesh
    keepout_mode: str
    sample_t: np.ndarray
    sample_seg: np.ndarray
    covered: tuple[tuple[float, float], ...]
    options: dict
    #: largest spacing of the uniform keep-out samples (s) and padding of the sampled region
    #: around each window (s)
    spacing: float = 0.0
    pad: float = 0.0
    #: the fine region of an ``auto`` mesh (:func:`cvxavoid.transcription.mesh.fine_region`)
    fine: tuple[tuple[float, float], ...] = ()

    def sample_rows(self, tr: Transcription) -> sp.csr_matrix:
        """Rows mapping the scaled variables to the deviation at the sample times."""
        if self.keepout_mode == "nodes":
            return tr.node_rows()[1]
        return tr.state_rows(self.sample_t, segments=self.sample_seg)

    def with_samples(self, times: np.ndarray) -> Discretization:
        """A copy with extra sample times (dense mode)."""
        t, seg = self.mesh.sample_points(np.concatenate([self.sample_t, np.asarray(times, dtype=float)]))
        return replace(self, sample_t=t, sample_seg=seg)

    def covers(self, keepout: KeepOut) -> bool:
        """Whether the window of ``keepout`` lies in the sampled region."""
        return any(a - 1e-9 <= keepout.t_in and keepout.t_out <= b + 1e-9 for a, b in self.covered)

    def check_covers(self, keepouts: Sequence[KeepOut]) -> None:
        """Raise ProblemError unless every window lies in the sampled (fine) region."""
        for ko in keepouts:
            if not self.covers(ko):
                raise ProblemError(
                    f"intruders[{ko.intruder}]: keep-out window [{ko.t_in:.3f}, {ko.t_out:.3f}] s is "
                    "outside the region this mesh resolves; build a new Planner for this encounter"
                )

    def describe(self) -> dict:
        """JSON-friendly summary."""
        return self.mesh.describe() | {
            "keepout": self.keepout_mode,
            "samples": int(len(self.sample_t)),
            "options": self.options,
        }


def _ramp_time(scenario: Scenario, models: Sequence[ChannelModel], keepouts: Sequence[KeepOut]) -> float:
    """Extra mesh margin when an attitude limit caps the acceleration at ``g tan(limit)``.

    The maneuver then starts earlier: reaching the largest deviation D that either side of a
    window asks for, accelerating and decelerating at the cap, takes ``2 sqrt(D / a_max)``.
    """
    lim = scenario.attitude_limit
    if lim is None or all(m.attitude_state is None for m in models) or not keepouts:
        return 0.0
    a_max = scenario.vehicle.gravity * math.tan(lim)
    need = 0.0
    for k in keepouts:
        t = np.linspace(k.t_in, k.t_out, 64)
        need = max(need, float(np.max(np.abs(k.center(t)) + k.half_width(t))))
    return 2.0 * math.sqrt(need / a_max)


def uniform_samples(
    mesh: Mesh, covered: Sequence[tuple[float, float]], per_segment: int, spacing: float
) -> np.ndarray:
    """Sorted sample times in the ``covered`` regions: every segment that overlaps a region gets
    ``max(per_segment, ceil(length / spacing)) + 1`` uniform points (ends included), clipped to
    the regions, whose ends are samples too."""
    parts = [np.zeros(0)]
    for a, b in covered:
        parts.append(np.array([a, b]))
        for s in range(mesh.n_segments):
            lo, hi = mesh.breaks[s], mesh.breaks[s + 1]
            if hi >= a and lo <= b:
                parts.append(np.linspace(lo, hi, max(per_segment, math.ceil((hi - lo) / spacing)) + 1))
    return _clip_unique(np.concatenate(parts), covered, mesh.breaks[-1])


def _clip_unique(t: np.ndarray, covered: Sequence[tuple[float, float]], horizon: float) -> np.ndarray:
    t = np.unique(t)
    inside = np.zeros(len(t), dtype=bool)
    for a, b in covered:
        inside |= (t >= a) & (t <= b)
    t = t[inside]
    if len(t):
        t = t[np.concatenate(([True], np.diff(t) > 1e-9 * horizon))]
    return t


def _characteristic_time(scenario: Scenario, models: Sequence[ChannelModel]) -> float:
    """1 / omega of the fastest channel (s)."""
    return min(1.0 / characteristic_frequency(m, scenario.weights) for m in models)


def time_scales(scenario: Scenario, models: ChannelModel | Sequence[ChannelModel]) -> tuple[float, float]:
    """``(tc, decay)``: the characteristic time 1 / omega of the fastest channel and the time
    in which the slowest attitude channel's unconstrained optimum decays by MARGIN_DECAY (s).
    They depend on the models and the weights only, so a planner computes them once for all its
    encounters (:func:`resolution`'s ``scales``)."""
    models = [models] if isinstance(models, ChannelModel) else list(models)
    attitude = [m for m in models if m.attitude_state is not None] or models
    decay = min(slowest_decay_rate(m, scenario.weights) for m in attitude)
    return _characteristic_time(scenario, models), math.log(1.0 / MARGIN_DECAY) / decay


def fine_segment(tc: float, keepouts: Sequence[KeepOut]) -> float:
    """The default fine-segment length (s): ``min(SEGMENT_TIMES tc, MAX_SEGMENT)``, halved
    until at most ``max(w, SEGMENT_TIMES tc) / WINDOW_SEGMENTS`` with ``w`` the shortest
    window (s) and ``tc`` the characteristic time (:func:`time_scales`).

    The segments must resolve the maneuver's shape inside a window, which a short window of
    a fast intruder sets, not the model: a 74 m/s intruder crossing the lateral axis in a
    2.7 s window asks for three saturated input switches in 2 s, and 0.84 s segments of degree
    7 planned it 0.6 % above the continuous optimum (0.42 s ones 0.15 %); on the seeded random
    encounters, lateral windows of 0.4-1.8 s were planned 0.7-2.4 % above it (within 0.33 %
    with this rule). A window shorter than ``SEGMENT_TIMES tc`` lies inside the model's own
    response time, which then sets the shape (the vertical channel's segments, capped at
    0.85 s < 6 tc / 4, are never halved). Halving keeps the fine segments on nested global
    grids (:func:`~cvxavoid.transcription.mesh.fine_region`)."""
    seg = min(SEGMENT_TIMES * tc, MAX_SEGMENT)
    if keepouts:
        need = max(min(k.t_out - k.t_in for k in keepouts), SEGMENT_TIMES * tc) / WINDOW_SEGMENTS
        while seg > need * (1.0 + 1e-9):
            seg /= 2.0
    return seg


def _options(scenario: Scenario, tc: float, keepouts: Sequence[KeepOut]) -> dict:
    """The resolved ``discretization`` options (defaults filled in) for a built mesh."""
    opts = scenario.discretization
    mode = opts.get("mesh", "auto")
    degree = int(opts.get("degree", SINGLE_DEGREE if mode == "single" else DEFAULT_DEGREE))
    seg = None
    if mode != "single":
        seg = float(opts["segment_duration"]) if "segment_duration" in opts else fine_segment(tc, keepouts)
    return {
        "mesh": mode,
        "degree": degree,
        "keepout": opts.get("keepout", "dense"),
        "samples_per_segment": int(opts.get("samples_per_segment", 2 * degree + 2)),
        "segment_duration": seg,
        "inputs": opts.get("inputs", DEFAULT_INPUTS if mode != "single" else "dense"),
        "mesh_tolerance": float(opts.get("mesh_tolerance", MESH_TOLERANCE)),
    }


def _margin(scenario: Scenario, models: Sequence[ChannelModel], keepouts: Sequence[KeepOut],
            decay: float) -> float:
    """How far the fine region of an ``auto`` mesh extends beyond the windows (s): the decay
    time of :func:`time_scales` plus the ramp time."""
    return decay + _ramp_time(scenario, models, keepouts)


def resolution(
    scenario: Scenario, models: ChannelModel | Sequence[ChannelModel], keepouts: Sequence[KeepOut],
    scales: tuple[float, float] | None = None,
) -> tuple[dict, tuple[tuple[float, float], ...]]:
    """The resolved options and the fine region that :func:`discretize` would give these
    keep-outs, in closed form (no mesh, no samples): what decides whether a built mesh
    resolves another encounter (:meth:`cvxavoid.convex.planner.Planner.solve`). ``scales``:
    :func:`time_scales` of ``scenario`` and ``models``, if the caller has them."""
    models = [models] if isinstance(models, ChannelModel) else list(models)
    tc, decay = time_scales(scenario, models) if scales is None else scales
    resolved = _options(scenario, tc, keepouts)
    if resolved["mesh"] == "single" or not keepouts:
        return resolved, ()
    seg = resolved["segment_duration"]
    if seg <= 0:
        raise ProblemError("discretization.segment_duration: must be positive")
    windows = [(k.t_in, k.t_out) for k in keepouts]
    margin = _margin(scenario, models, keepouts, decay)
    return resolved, tuple(fine_region(scenario.horizon, windows, segment_duration=seg, margin=margin))


def keepout_samples(keepouts: Sequence[KeepOut]) -> np.ndarray:
    """The sample times laid for the windows themselves (besides the uniform ones): per window
    ANGLE_SAMPLES times equally spaced in angle, clustered at the edges where the half-width
    is steep, and the window's ends (unsorted; :func:`discretize` clips them to the sampled
    region)."""
    return np.concatenate([np.zeros(0)] + [part for k in keepouts
                                           for part in (k.angle_samples(ANGLE_SAMPLES), [k.t_in, k.t_out])])


def discretize(
    scenario: Scenario,
    models: ChannelModel | Sequence[ChannelModel],
    keepouts: Sequence[KeepOut],
    mesh: Mesh | None = None,
) -> Discretization:
    """Resolve the discretization options of ``scenario`` for one channel or several channels on
    one shared mesh, and the keep-outs.

    ``mesh`` replaces the built mesh (a refined one, :func:`cvxavoid.transcription.error.
    refine_mesh`); the sample times are then laid on it.

    Both planners take their mesh from here: the one-sided planner with its channel's model,
    the free-maneuver SCP (:mod:`cvxavoid.free.scp`) with the three channel models and the
    lateral and vertical keep-outs. With several channels the fine segments and the sample
    spacing follow the fastest channel, and the margin the 4-state (attitude) channels, whose
    decay sets how far the maneuver reaches beyond a window; the slower vertical channel is
    resolved by the graded segments beyond it.
    """
    models = [models] if isinstance(models, ChannelModel) else list(models)
    T = scenario.horizon
    if T > MAX_HORIZON:  # also for scenarios built in code (Scenario.replace)
        raise ScenarioError("horizon", horizon_too_long(T))
    tc, decay = time_scales(scenario, models)
    resolved = _options(scenario, tc, keepouts)
    mode, degree, seg = resolved["mesh"], resolved["degree"], resolved["segment_duration"]
    keep = resolved["keepout"]
    per_seg = resolved["samples_per_segment"]
    windows = [(k.t_in, k.t_out) for k in keepouts]
    fine: tuple[tuple[float, float], ...] = ()
    if mesh is not None:
        resolved["segment_duration"] = scenario.discretization.get("segment_duration")
    elif mode == "single":
        mesh = single_interval(T, degree)
    else:
        if seg > T:
            raise ProblemError(f"discretization.segment_duration: {seg:g} s is longer than the horizon")
        margin = _margin(scenario, models, keepouts, decay)
        mesh = conflict_mesh(T, windows, segment_duration=seg, margin=margin, degree=degree)
        fine = tuple(fine_region(T, windows, segment_duration=seg, margin=margin))
    pad = PAD_TIMES * tc
    covered = tuple(merge_intervals([(max(0.0, a - pad), min(T, b + pad)) for a, b in windows]))
    spacing = SAMPLE_SPACING * tc
    if keep == "nodes":
        tau_nodes = np.concatenate(
            [
                a + (np.polynomial.legendre.leggauss(n)[0] + 1) * (b - a) / 2
                for a, b, n in zip(mesh.breaks[:-1], mesh.breaks[1:], mesh.degrees, strict=False)
            ]
        )
        return Discretization(mesh, keep, tau_nodes, mesh.segment_of(tau_nodes), covered, resolved,
                              spacing, pad, fine)
    parts = [uniform_samples(mesh, covered, per_seg, spacing), keepout_samples(keepouts)]
    t, seg_idx = mesh.sample_points(_clip_unique(np.concatenate(parts), covered, T))
    return Discretization(mesh, keep, t, seg_idx, covered, resolved, spacing, pad, fine)
