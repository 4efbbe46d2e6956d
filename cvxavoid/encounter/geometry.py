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
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from cvxavoid.scenario import Scenario

__all__ = [
    "SIDE_SIGN",
    "SIDE_NAMES",
    "RouteFrame",
    "RelativeTrack",
    "KeepOut",
    "route_frame",
    "relative_tracks",
    "keepout",
]

#: +1 for the side in the axis direction, -1 for the opposite side.
SIDE_SIGN = {"left": 1, "right": -1, "up": 1, "down": -1}
#: side names by axis: (name of the + side, name of the - side)
SIDE_NAMES = {1: ("left", "right"), 2: ("up", "down")}


@dataclass(frozen=True)
class RouteFrame:
    """The planned route ``p0 + v t`` and the route-frame axes (rows: along, left, up)."""

    p0: np.ndarray
    v: np.ndarray
    axes: np.ndarray

    def route(self, t: np.ndarray) -> np.ndarray:
        """Planned positions, shape ``t.shape + (3,)``."""
        t = np.asarray(t, dtype=float)
        return self.p0 + t[..., None] * self.v

    def to_world(self, t: np.ndarray, deviation: np.ndarray) -> np.ndarray:
        """World positions of the route plus ``deviation`` (``(..., 3)`` in route axes)."""
        return self.route(t) + np.asarray(deviation) @ self.axes


def route_frame(scenario: Scenario) -> RouteFrame:
    """The route frame of ``scenario``'s own UAV."""
    a = scenario.heading
    left = np.array([-a[1], a[0], 0.0])
    up = np.array([0.0, 0.0, 1.0])
    return RouteFrame(scenario.own.p0, scenario.own.v, np.vstack([a, left, up]))


@dataclass(frozen=True)
class RelativeTrack:
    """Intruder position relative to the own planned position, route axes: ``q0 + w t``."""

    q0: np.ndarray
    w: np.ndarray

    def at(self, t: np.ndarray | float) -> np.ndarray:
        """``q(t)``, shape ``t.shape + (3,)``."""
        t = np.asarray(t, dtype=float)
        return self.q0 + t[..., None] * self.w

    def closest_approach(self, horizon: float) -> tuple[float, float]:
        """Time in [0, horizon] and distance of the closest approach to the planned route."""
        ww = float(self.w @ self.w)
        t = 0.0 if ww == 0.0 else float(np.clip(-(self.q0 @ self.w) / ww, 0.0, horizon))
        return t, float(np.linalg.norm(self.at(t)))


def relative_tracks(scenario: Scenario, frame: RouteFrame | None = None) -> list[RelativeTrack]:
    """Relative tracks of every intruder in the route frame."""
    frame = frame or route_frame(scenario)
    out = []
    for intr in scenario.intruders:
        out.append(RelativeTrack(frame.axes @ (intr.p0 - frame.p0), frame.axes @ (intr.v - frame.v)))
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
    def _s2(self) -> tuple[float, float, float]:
        """Coefficients of ``s2(t) = a t^2 + b t + c``."""
        others = [i for i in range(3) if i != self.axis]
        q0, w = self.track.q0[others], self.track.w[others]
        return float(w @ w), 2.0 * float(q0 @ w), float(q0 @ q0)

    def half_width(self, t: np.ndarray) -> np.ndarray:
        """``rho(t) = sqrt(r^2 - s2(t))``, 0 outside the window (m)."""
        t = np.asarray(t, dtype=float)
        a, b, c = self._s2
        return np.sqrt(np.maximum(self.radius**2 - (c + t * (b + t * a)), 0.0))

    def bound(self, t: np.ndarray, sign: int) -> np.ndarray:
        """The side's linear bound on the deviation: ``c + sign * rho`` (m)."""
        return self.center(t) + sign * self.half_width(t)

    def angle_samples(self, count: int) -> np.ndarray:
        """Window times equally spaced in the angle ``atan2(rho, s)`` around the intruder.

        These cluster near the window edges, where ``rho`` is steep.
        """
        q0, w, k = self.track.q0, self.track.w, self.axis
        others = [i for i in range(3) if i != k]
        # s(t) is the signed offset in the plane normal to the axis, along the relative motion.
        wp = w[others]
        speed = float(np.linalg.norm(wp))
        if speed == 0.0:
            return np.array([self.t_in, self.t_out])
        t_mid = -float(q0[others] @ wp) / speed**2
        d_min2 = float(np.sum((q0[others] + t_mid * wp) ** 2))
        half = math.sqrt(max(self.radius**2 - d_min2, 0.0))
        theta = np.linspace(0.0, math.pi, count)
        t = t_mid - half * np.cos(theta) / speed
        return t[(t >= self.t_in) & (t <= self.t_out)]


def keepout(track: RelativeTrack, index: int, axis: int, radius: float, horizon: float) -> KeepOut | None:
    """The keep-out window of ``track`` for a maneuver along ``axis``; None if empty in [0, T].

    Solves ``s2(t) = a t^2 + b t + c0 < r^2`` in closed form.
    """
    others = [i for i in range(3) if i != axis]
    q0, w = track.q0[others], track.w[others]
    a, b, c0 = float(w @ w), 2.0 * float(q0 @ w), float(q0 @ q0) - radius**2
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
    return KeepOut(index, axis, radius, track, t_in, t_out)
