"""Encounter geometry in the own UAV's route frame.

Route frame: axis 0 along-track (own horizontal velocity), axis 1 left (heading rotated
+90 deg counter-clockwise seen from above), axis 2 up (+z). An intruder relative to the own
*planned* position is ``q(t) = q0 + w t`` in this frame (straight lines, constant velocities).

The one-sided ("half-plane") restriction: if the own UAV deviates only along axis ``k`` by
``d(t)``, the keep-out ``|d e_k - q(t)| >= r`` reads ``|d - c(t)| >= rho(t)`` with
``c = q_k`` and ``rho = sqrt(r^2 - s2)``, ``s2`` the squared distance in the two other axes.
``s2`` is a convex quadratic in t, so ``rho > 0`` on a single time window; on it the ``+`` side
(left / up) is the linear bound ``d >= c + rho`` and the ``-`` side (right / down) is
``d <= c - rho``. A continuous ``d`` cannot switch sides inside the window, so the two-sided
feasible set is exactly the union of the two one-sided (convex) sets.

Maneuvering intruders (:class:`~cvxavoid.encounter.paths.SampledPath`, any known trajectory)
give a :class:`RelativePath` and a :class:`PathKeepOut`: the bound is still linear in the own
deviation (so each side is still a QP), but ``c(t)`` is no longer linear and ``s2(t)`` no longer
quadratic. Its window is the hull ``[first entry, last exit]`` of ``{s2 < r^2}``, found on a
dense grid and refined by nested grids; where ``s2 >= r^2`` inside the hull, ``rho = 0`` and the
bound is ``d >= c`` (resp. ``<=``): one side for the whole hull, which is a restriction (the
certified optimum is over that set) but never unsafe.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np

from cvxavoid.encounter.paths import SampledPath
from cvxavoid.scenario import Scenario, Track

__all__ = [
    "SIDE_SIGN",
    "SIDE_NAMES",
    "RouteFrame",
    "RelativeTrack",
    "RelativePath",
    "KeepOut",
    "PathKeepOut",
    "route_frame",
    "positions_along",
    "relative_tracks",
    "keepout",
]

#: +1 for the side in the axis direction, -1 for the opposite side.
SIDE_SIGN = {"left": 1, "right": -1, "up": 1, "down": -1}
#: side names by axis: (name of the + side, name of the - side)
SIDE_NAMES = {1: ("left", "right"), 2: ("up", "down")}
#: the two axes other than each axis, in order
_OTHER_AXES = {0: (1, 2), 1: (0, 2), 2: (0, 1)}


@dataclass(frozen=True)
class RouteFrame:
    """The planned route ``p0 + v t`` and the route-frame axes (rows: along, left, up)."""

    p0: np.ndarray
    v: np.ndarray
    axes: np.ndarray

    @cached_property
    def floats(self) -> tuple[list[float], list[float], list[list[float]]]:
        """``p0``, ``v`` and ``axes`` as plain floats (the very floats the arrays were built
        from: ``tolist`` is exact)."""
        return self.p0.tolist(), self.v.tolist(), self.axes.tolist()

    def route(self, t: np.ndarray) -> np.ndarray:
        """Planned positions, shape ``t.shape + (3,)``."""
        t = np.asarray(t, dtype=float)
        return self.p0 + t[..., None] * self.v

    def to_world(self, t: np.ndarray, deviation: np.ndarray) -> np.ndarray:
        """World positions of the route plus ``deviation`` (``(..., 3)`` in route axes)."""
        return self.route(t) + np.asarray(deviation) @ self.axes


def positions_along(
    t: np.ndarray, deviation: np.ndarray, origin: np.ndarray, velocity: np.ndarray, direction: np.ndarray
) -> np.ndarray:
    """World positions ``origin + t velocity + deviation direction`` ``(len(t), 3)`` of a
    deviation along one direction (a route frame's axis: :meth:`RouteFrame.to_world` for a
    deviation on that axis only), column by column: the same sums without ``(len(t), 3)``
    temporaries. The NumPy twin of the output kernels' positions (same sums, same order)."""
    out = np.empty((len(t), 3))
    for j in range(3):
        out[:, j] = t * velocity[j] + origin[j]
        out[:, j] += deviation * direction[j]
    return out


def route_frame(scenario: Scenario) -> RouteFrame:
    """The route frame of ``scenario``'s own UAV."""
    hx, hy = scenario.heading_xy  # plain floats: faster to build the axes from
    own = scenario.own
    p0, v = list(map(float, own.position)), list(map(float, own.velocity))
    axes = [[hx, hy, 0.0], [-hy, hx, 0.0], [0.0, 0.0, 1.0]]
    return RouteFrame(np.array(p0), np.array(v), np.array(axes))


@dataclass(frozen=True)
class RelativeTrack:
    """Intruder position relative to the own planned position, route axes: ``q0 + w t``."""

    q0: np.ndarray
    w: np.ndarray

    @cached_property
    def floats(self) -> tuple[list[float], list[float]]:
        """``q0`` and ``w`` as plain floats (the very floats the arrays were built from)."""
        return self.q0.tolist(), self.w.tolist()

    def at(self, t: np.ndarray | float) -> np.ndarray:
        """``q(t)``, shape ``t.shape + (3,)``."""
        t = np.asarray(t, dtype=float)
        return self.q0 + t[..., None] * self.w

    def closest_approach(self, horizon: float) -> tuple[float, float]:
        """Time in [0, horizon] and distance of the closest approach to the planned route."""
        (x, y, z), (u, v, w) = self.floats  # plain floats: faster here
        ww = u * u + v * v + w * w
        t = 0.0 if ww == 0.0 else min(max(-(x * u + y * v + z * w) / ww, 0.0), horizon)
        return t, math.sqrt((x + t * u) ** 2 + (y + t * v) ** 2 + (z + t * w) ** 2)


#: Uniform grid points on [0, T] on which a path's keep-out window and closest approach are
#: searched (the path's own sample times inside [0, T] are added).
PATH_GRID = 4001
#: Nested grids that refine a path's window edges: each round divides the bracket by
#: PATH_EDGE_POINTS - 1 (5 rounds of 33 points: ~3e-8 of a grid step).
PATH_EDGE_ROUNDS = 5
PATH_EDGE_POINTS = 33
#: Points per sample interval at which a path's chord error of ``rho`` is evaluated
#: (:meth:`PathKeepOut.chord_gap`), and the relative cushion on the largest value found there.
PATH_CHORD_SUBSAMPLES = 24
PATH_CHORD_CUSHION = 1.05
_CHORD_FRAC = np.linspace(0.0, 1.0, PATH_CHORD_SUBSAMPLES + 2)[1:-1]


@dataclass(frozen=True)
class RelativePath:
    """A maneuvering intruder relative to the own planned position, in route axes.

    ``at(t) = axes (p(t) - route(t))`` with ``p`` the intruder's :class:`SampledPath`; ``inf``
    where the intruder is not in the airspace.
    """

    path: SampledPath
    frame: RouteFrame

    def at(self, t: np.ndarray | float) -> np.ndarray:
        """``q(t)``, shape ``t.shape + (3,)`` (inf where absent)."""
        t = np.asarray(t, dtype=float)
        q = self.held(t)
        lo, hi = self.path.span
        q[(t < lo) | (t > hi)] = np.inf
        return q

    def held(self, t: np.ndarray | float) -> np.ndarray:
        """``q(t)`` with the intruder's time clamped to its span (finite everywhere)."""
        t = np.asarray(t, dtype=float)
        return (self.path.held(t) - self.frame.route(t)) @ self.frame.axes.T

    def grid(self, horizon: float) -> np.ndarray:
        """Search grid on [0, T]: :data:`PATH_GRID` uniform times plus the path's samples."""
        ts = self.path.t[(self.path.t > 0.0) & (self.path.t < horizon)]
        return np.union1d(np.linspace(0.0, horizon, PATH_GRID), ts)

    def closest_approach(self, horizon: float) -> tuple[float, float]:
        """Time in [0, horizon] and distance of the closest approach to the planned route
        (dense grid, then a fine grid around the grid minimum); ``(nan, inf)`` if never present."""
        t = self.grid(horizon)
        d = np.linalg.norm(self.at(t), axis=-1)
        j = int(np.argmin(d))
        if not np.isfinite(d[j]):
            return float("nan"), float("inf")
        fine = np.linspace(t[max(j - 1, 0)], t[min(j + 1, len(t) - 1)], 201)
        df = np.linalg.norm(self.at(fine), axis=-1)
        k = int(np.argmin(df))
        return (float(fine[k]), float(df[k])) if df[k] < d[j] else (float(t[j]), float(d[j]))


def relative_tracks(scenario: Scenario,
                    frame: RouteFrame | None = None) -> list[RelativeTrack | RelativePath]:
    """Relative tracks of every intruder in the route frame.

    A straight :class:`~cvxavoid.scenario.Track` gives a :class:`RelativeTrack`; a
    :class:`~cvxavoid.encounter.paths.SampledPath` (any known trajectory) a :class:`RelativePath`.
    """
    frame = frame or route_frame(scenario)
    out: list[RelativeTrack | RelativePath] = []
    # axes (x - own) in plain floats, row by row (three components: faster than NumPy here)
    p_own, v_own, ((a0, a1, a2), (b0, b1, b2), (c0, c1, c2)) = frame.floats

    def rotated(x, own) -> list[float]:
        d0, d1, d2 = (float(x[0]) - own[0], float(x[1]) - own[1], float(x[2]) - own[2])
        return [a0 * d0 + a1 * d1 + a2 * d2, b0 * d0 + b1 * d1 + b2 * d2, c0 * d0 + c1 * d1 + c2 * d2]

    for intr in scenario.intruders:
        if isinstance(intr, Track):
            q0, w = rotated(intr.position, p_own), rotated(intr.velocity, v_own)
            track = RelativeTrack(np.array(q0), np.array(w))
            out.append(track)
        elif isinstance(intr, SampledPath):
            out.append(RelativePath(intr, frame))
        else:
            raise TypeError(f"intruders: expected a Track or a SampledPath, got {type(intr).__name__}")
    return out


@dataclass(frozen=True)
class KeepOut:
    """The keep-out of one intruder for a maneuver along one axis, on its time window.

    Attributes
    ----------
    intruder : int
        Index of the intruder.
    axis : int
        Maneuver axis (1 lateral, 2 vertical).
    radius : float
        Safety distance r.
    t_in, t_out : float
        The window ``{t in [0, T] : s2(t) < r^2}``.
    """

    intruder: int
    axis: int
    radius: float
    track: RelativeTrack
    t_in: float
    t_out: float

    def center(self, t: np.ndarray) -> np.ndarray:
        """``c(t)``: the intruder's coordinate along the maneuver axis (m)."""
        t = np.asarray(t, dtype=float)
        return self.track.q0[self.axis] + t * self.track.w[self.axis]

    @cached_property
    def s2_coefficients(self) -> tuple[float, float, float]:
        """``(a, b, c)`` of ``s2(t) = a t^2 + b t + c``: ``rho = sqrt(r^2 - s2)`` (m^2), for a
        straight intruder only (a maneuvering one's :class:`PathKeepOut` has no closed form;
        :func:`keepout` stores the ones it solved for the window)."""
        return _s2_coefficients(self.track, self.axis)

    def half_width(self, t: np.ndarray) -> np.ndarray:
        """``rho(t) = sqrt(r^2 - s2(t))``, 0 outside the window (m)."""
        t = np.asarray(t, dtype=float)
        a, b, c = self.s2_coefficients
        return np.sqrt(np.maximum(self.radius**2 - (c + t * (b + t * a)), 0.0))

    def bound(self, t: np.ndarray, sign: int) -> np.ndarray:
        """The side's linear bound on the deviation: ``c + sign * rho`` (m)."""
        return self.center(t) + sign * self.half_width(t)

    def center_chord_error(self, t: np.ndarray) -> np.ndarray:
        """Per sample of sorted ``t``: a bound on ``|c - chord(c)|`` over the sample intervals
        next to it (m); 0 here, ``c`` being linear (see :meth:`PathKeepOut.center_chord_error`)."""
        return np.zeros(len(np.asarray(t)))

    def chord_gap(self, t: np.ndarray, rho: np.ndarray | None = None) -> np.ndarray:
        """Per interval of sorted ``t``: ``max (rho - chord(rho))`` over the part of the interval
        inside the window, or 0 if that is negative or empty (m); exact, in closed form.
        ``rho``: :meth:`half_width` at ``t``, if the caller has it.

        On the window ``rho = sqrt(r^2 - s2)`` is concave (the square root of a concave,
        nonnegative quadratic), so ``rho`` minus its chord is concave there and is largest where
        ``rho'`` equals the chord's slope ``m``, clipped to the interval. With
        ``s2 = a t^2 + b t + c``: ``rho' = -(2 a t + b) / (2 rho)`` and
        ``rho^2 = D - (2 a t + b)^2 / (4 a)`` with ``D = r^2 - min s2``, so that point is
        ``t = -b / (2 a) - m sqrt(D / a) / sqrt(a + m^2)``.
        """
        t = np.asarray(t, dtype=float)
        if len(t) < 2:
            return np.zeros(0)
        a, b, c = self.s2_coefficients
        depth = self.radius**2 - c + (b * b / (4.0 * a) if a > 0.0 else 0.0)  # D = rho_max^2
        if a <= 0.0 or depth <= 0.0:  # rho constant on the window: its chord is exact
            return np.zeros(len(t) - 1)
        rho = self.half_width(t) if rho is None else rho
        t0 = t[:-1]
        m = np.diff(rho) / np.maximum(np.diff(t), np.finfo(float).tiny)  # a zero interval: m = 0
        lo, hi = np.maximum(t0, self.t_in), np.minimum(t[1:], self.t_out)
        ts = (-0.5 * b / a) - m * (math.sqrt(depth / a) / np.sqrt(a + m * m))
        ts = np.minimum(np.maximum(ts, lo), hi)
        gap = self.half_width(ts) - rho[:-1] - m * (ts - t0)
        gap[lo > hi] = 0.0  # the interval misses the window
        return np.maximum(gap, 0.0, out=gap)

    def angle_samples(self, count: int) -> np.ndarray:
        """Window times equally spaced in the angle ``atan2(rho, s)`` around the intruder.

        These cluster near the window edges, where ``rho`` is steep.
        """
        q0, w = self.track.floats  # plain floats: three components
        i, j = _OTHER_AXES[self.axis]
        p1, p2, w1, w2 = q0[i], q0[j], w[i], w[j]
        # s(t) is the signed offset in the plane normal to the axis, along the relative motion.
        speed = math.sqrt(w1 * w1 + w2 * w2)
        if speed == 0.0:
            return np.array([self.t_in, self.t_out])
        t_mid = -(p1 * w1 + p2 * w2) / speed**2
        d_min2 = (p1 + t_mid * w1) ** 2 + (p2 + t_mid * w2) ** 2
        half = math.sqrt(max(self.radius**2 - d_min2, 0.0))
        t = t_mid - half * _cosines(count) / speed
        return t[(t >= self.t_in) & (t <= self.t_out)]


@dataclass(frozen=True)
class PathKeepOut(KeepOut):
    """The keep-out of a maneuvering intruder (:class:`RelativePath`) on its hull window.

    ``radius`` is the safety distance plus the path's ``margin``. The centre is the held
    relative coordinate (finite everywhere); ``rho`` is 0 where the intruder is absent.
    """

    track: RelativePath

    def center(self, t: np.ndarray) -> np.ndarray:
        """``c(t)``: the intruder's coordinate along the maneuver axis (m), time held to its span."""
        return self.track.held(t)[..., self.axis]

    def half_width(self, t: np.ndarray) -> np.ndarray:
        """``rho(t) = sqrt(r^2 - s2(t))``, 0 outside ``{s2 < r^2}`` and where absent (m)."""
        q = self.track.at(t)
        others = [i for i in range(3) if i != self.axis]
        with np.errstate(invalid="ignore"):
            s2 = np.sum(q[..., others] ** 2, axis=-1)
        s2 = np.where(np.isfinite(s2), s2, np.inf)
        return np.sqrt(np.maximum(self.radius**2 - s2, 0.0))

    def center_chord_error(self, t: np.ndarray) -> np.ndarray:
        """Per sample of sorted ``t``: ``max h^2 A / 8`` over the (one or two) intervals next to
        it, ``h`` the interval length and ``A`` a bound on ``|c''|`` there.

        The own route is straight, so ``c'' = e_k . p''`` with ``p`` the intruder's path and
        ``|c''| <= sum_j |e_kj| max|p_j''|``; on an interval where ``|c''| <= A`` the linear
        interpolation error is at most ``h^2 A / 8`` (the standard remainder), so
        ``|c - chord(c)| <= h^2 A / 8`` on both sides at once.
        """
        t = np.asarray(t, dtype=float)
        e = np.zeros(len(t))
        if len(t) < 2:
            return e
        acc = self.track.path.accel_bound(t[:-1], t[1:]) @ np.abs(self.track.frame.axes[self.axis])
        err = np.diff(t) ** 2 * acc / 8.0
        e[:-1] = err
        e[1:] = np.maximum(e[1:], err)
        return e

    def chord_gap(self, t: np.ndarray, rho: np.ndarray | None = None) -> np.ndarray:
        """Per interval of sorted ``t``: ``max (rho - chord(rho))`` over the part of the interval
        inside the window, or 0 (m), from :data:`PATH_CHORD_SUBSAMPLES` points per interval
        times :data:`PATH_CHORD_CUSHION` (``rho`` of a path has no closed form; the cushion
        covers the finite sub-sampling). ``rho``: :meth:`half_width` at ``t``, if known."""
        t = np.asarray(t, dtype=float)
        if len(t) < 2:
            return np.zeros(0)
        rho = self.half_width(t) if rho is None else rho
        sub = t[:-1, None] + _CHORD_FRAC[None, :] * np.diff(t)[:, None]
        gap = self.half_width(sub) - (rho[:-1, None] + _CHORD_FRAC[None, :] * np.diff(rho)[:, None])
        gap[(sub < self.t_in) | (sub > self.t_out)] = 0.0
        return PATH_CHORD_CUSHION * gap.max(axis=1).clip(min=0.0)

    def angle_samples(self, count: int) -> np.ndarray:
        """Window times clustered at the window edges (cosine spacing)."""
        mid, half = 0.5 * (self.t_in + self.t_out), 0.5 * (self.t_out - self.t_in)
        return mid - half * _cosines(count)


@lru_cache(maxsize=8)
def _cosines(count: int) -> np.ndarray:
    """``cos`` of ``count`` angles equally spaced on [0, pi] (read-only: shared)."""
    out = np.cos(np.linspace(0.0, math.pi, count))
    out.flags.writeable = False
    return out


def _path_keepout(track: RelativePath, index: int, axis: int, radius: float,
                  horizon: float) -> PathKeepOut | None:
    """The hull window of ``{s2 < (r + margin)^2}`` on [0, T] (grid, then nested grids)."""
    radius = radius + track.path.margin
    probe = PathKeepOut(index, axis, radius, track, 0.0, horizon)
    t = track.grid(horizon)
    inside = np.flatnonzero(probe.half_width(t) > 0.0)
    if not len(inside):
        return None

    def edge(a: float, b: float, entering: bool) -> float:
        # a is outside (entering) / inside (leaving) and b the opposite: nested grids of
        # EDGE_POINTS points, each round keeping the interval of the change
        for _ in range(PATH_EDGE_ROUNDS):
            g = np.linspace(a, b, PATH_EDGE_POINTS)
            k = int(np.argmax((probe.half_width(g) > 0.0) == entering))
            a, b = float(g[k - 1]), float(g[k])
        return b if entering else a

    j0, j1 = int(inside[0]), int(inside[-1])
    t_in = float(t[0]) if j0 == 0 else edge(float(t[j0 - 1]), float(t[j0]), True)
    t_out = float(t[-1]) if j1 == len(t) - 1 else edge(float(t[j1]), float(t[j1 + 1]), False)
    return PathKeepOut(index, axis, radius, track, t_in, t_out)


def keepout(track: RelativeTrack | RelativePath, index: int, axis: int, radius: float,
            horizon: float) -> KeepOut | None:
    """The keep-out window of ``track`` for a maneuver along ``axis``; None if empty in [0, T].

    Solves ``s2(t) = a t^2 + b t + c0 < r^2`` in closed form for a straight track; a
    :class:`RelativePath` gives a :class:`PathKeepOut` on its hull window.
    """
    if isinstance(track, RelativePath):
        return _path_keepout(track, index, axis, radius, horizon)
    s2 = a, b, c = _s2_coefficients(track, axis)
    c0 = c - radius**2
    if a == 0.0:
        if c0 >= 0.0:
            return None
        t_in, t_out = 0.0, horizon
    else:
        disc = b * b - 4.0 * a * c0
        if disc <= 0.0:
            return None
        sq = math.sqrt(disc)
        t_in, t_out = (-b - sq) / (2 * a), (-b + sq) / (2 * a)
        t_in, t_out = max(t_in, 0.0), min(t_out, horizon)
        if t_out <= t_in:
            return None
    ko = KeepOut(index, axis, radius, track, t_in, t_out)
    vars(ko)["s2_coefficients"] = s2  # the cached property's value (functools.cached_property)
    return ko


def _s2_coefficients(track: RelativeTrack, axis: int) -> tuple[float, float, float]:
    """``(a, b, c)`` of the squared distance ``s2(t) = a t^2 + b t + c`` of a straight
    track in the two axes other than ``axis`` (plain floats: two components)."""
    q0, w = track.floats
    i, j = _OTHER_AXES[axis]
    p1, p2, w1, w2 = q0[i], q0[j], w[i], w[j]
    return w1 * w1 + w2 * w2, 2.0 * (p1 * w1 + p2 * w2), p1 * p1 + p2 * p2
