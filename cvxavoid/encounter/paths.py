"""Intruders on any known trajectory: sampled positions with a cubic Hermite interpolant.

A :class:`SampledPath` is the intruder model for everything that is not a straight line (a
higher-priority UAV's final, maneuvering trajectory; recorded positions): world positions and
velocities at sorted times, joined by the cubic Hermite interpolant (C1, exact for straight
lines and for any cubic). The intruder is in the airspace on ``[t[0], t[-1]]`` only: outside it
:meth:`SampledPath.at` is ``inf`` (no separation to keep), and :meth:`SampledPath.held` clamps
the time (used for the keep-out centre, which must stay finite).

What the keep-out bounds need from a path (see :mod:`cvxavoid.convex.bounds`) is a bound on its
second derivative over any interval: the interpolant's second derivative is linear on each
piece, so its largest magnitude over a piece is at one of the piece's ends, and
:meth:`SampledPath.accel_bound` is exact for the interpolant (not an estimate).

``margin`` (m) is how far the interpolant may be from the trajectory it stands for (e.g. the
measured Hermite error of a planned trajectory sampled at its output times); keep-outs against
the path use ``r + margin``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SampledPath"]


@dataclass(frozen=True)
class SampledPath:
    """Positions ``(K, 3)`` and velocities ``(K, 3)`` at sorted times ``t`` (K,), world frame.

    Parameters
    ----------
    t : ndarray
        Strictly increasing sample times (s), at least 2.
    position, velocity : ndarray
        World positions (m) and velocities (m/s) at ``t``.
    margin : float
        Largest distance (m) between the interpolant and the trajectory it represents.
    """

    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    margin: float = 0.0

    def __post_init__(self) -> None:
        t = np.asarray(self.t, dtype=float)
        p = np.asarray(self.position, dtype=float).reshape(-1, 3)
        v = np.asarray(self.velocity, dtype=float).reshape(-1, 3)
        if t.ndim != 1 or len(t) < 2 or len(p) != len(t) or len(v) != len(t):
            raise ValueError("SampledPath: t (K,), position (K, 3), velocity (K, 3) with K >= 2")
        if not np.all(np.diff(t) > 0):
            raise ValueError("SampledPath: t must be strictly increasing")
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
            raise ValueError("SampledPath: positions and velocities must be finite")
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "position", p)
        object.__setattr__(self, "velocity", v)
        h = np.diff(t)[:, None]
        dp = np.diff(p, axis=0)
        # second derivative of each Hermite piece at its two ends (it is linear in between)
        a0 = (6.0 * dp - h * (4.0 * v[:-1] + 2.0 * v[1:])) / h**2
        a1 = (-6.0 * dp + h * (2.0 * v[:-1] + 4.0 * v[1:])) / h**2
        object.__setattr__(self, "_piece_accel", np.maximum(np.abs(a0), np.abs(a1)))

    @classmethod
    def straight(cls, position, velocity, t0: float, t1: float) -> SampledPath:
        """The straight line ``position + velocity t`` present on ``[t0, t1]`` (exact)."""
        p, v = np.asarray(position, float), np.asarray(velocity, float)
        t = np.array([t0, t1], dtype=float)
        return cls(t, p + t[:, None] * v, np.vstack([v, v]))

    @property
    def span(self) -> tuple[float, float]:
        """``(first, last)`` time in the airspace (s)."""
        return float(self.t[0]), float(self.t[-1])

    def shifted(self, dt: float) -> SampledPath:
        """The same path on a clock ``dt`` later: sample times ``t - dt``."""
        return SampledPath(self.t - dt, self.position, self.velocity, self.margin)

    def _eval(self, t: np.ndarray, derivative: int = 0) -> np.ndarray:
        tc = np.clip(t, self.t[0], self.t[-1])
        i = np.clip(np.searchsorted(self.t, tc, side="right") - 1, 0, len(self.t) - 2)
        h = self.t[i + 1] - self.t[i]
        s = ((tc - self.t[i]) / h)[..., None]
        p0, p1 = self.position[i], self.position[i + 1]
        m0, m1 = self.velocity[i] * h[..., None], self.velocity[i + 1] * h[..., None]
        if derivative == 0:
            h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
            h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
            return h00 * p0 + h10 * m0 + h01 * p1 + h11 * m1
        d00, d10, d01, d11 = 6 * s**2 - 6 * s, 3 * s**2 - 4 * s + 1, -6 * s**2 + 6 * s, 3 * s**2 - 2 * s
        if derivative == 1:
            return (d00 * p0 + d10 * m0 + d01 * p1 + d11 * m1) / h[..., None]
        e00, e10, e01, e11 = 12 * s - 6, 6 * s - 4, -12 * s + 6, 6 * s - 2
        return (e00 * p0 + e10 * m0 + e01 * p1 + e11 * m1) / h[..., None] ** 2

    def held(self, t: np.ndarray | float) -> np.ndarray:
        """Interpolated positions, the time clamped to the span; shape ``t.shape + (3,)``."""
        return self._eval(np.asarray(t, dtype=float))

    def at(self, t: np.ndarray | float) -> np.ndarray:
        """Interpolated positions; ``inf`` outside the span (absent); ``t.shape + (3,)``."""
        t = np.asarray(t, dtype=float)
        out = self._eval(t)
        out[(t < self.t[0]) | (t > self.t[-1])] = np.inf
        return out

    def velocity_at(self, t: np.ndarray | float) -> np.ndarray:
        """Interpolated velocities (time clamped to the span)."""
        return self._eval(np.asarray(t, dtype=float), 1)

    def acceleration_at(self, t: np.ndarray | float) -> np.ndarray:
        """Second derivative of the interpolant (time clamped to the span)."""
        return self._eval(np.asarray(t, dtype=float), 2)

    def accel_bound(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Largest ``|p''|`` per world axis over each interval ``[a_j, b_j]``; ``(len(a), 3)``.

        Exact for the interpolant: the largest end value over the pieces the interval meets
        (0 for the parts outside the span, where the held position is constant).
        """
        a = np.clip(np.asarray(a, dtype=float), self.t[0], self.t[-1])
        b = np.clip(np.asarray(b, dtype=float), self.t[0], self.t[-1])
        n = len(self.t) - 1
        i0 = np.clip(np.searchsorted(self.t, a, side="right") - 1, 0, n - 1)
        i1 = np.clip(np.searchsorted(self.t, b, side="left") - 1, 0, n - 1)
        i1 = np.maximum(i1, i0)
        acc = self._piece_accel
        if np.all(i1 == i0):
            return acc[i0]
        # running maximum over piece ranges: a sparse table would do; ranges are short here
        return np.array([acc[p:q + 1].max(axis=0) for p, q in zip(i0, i1, strict=True)])
