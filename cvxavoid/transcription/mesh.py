"""Meshes for multi-interval LG collocation.

A :class:`Mesh` is a partition ``0 = t_0 < t_1 < ... < t_S = T`` with a number of LG points per
segment. Two builders:

- :func:`single_interval` -- one global polynomial (the paper's N = 41 set-up, kept for
  reproduction; it cannot resolve a 0.14 s maneuver in a 60 s horizon).
- :func:`conflict_mesh` -- the default: short segments of equal length over the keep-out
  windows extended by a margin in which the unconstrained optimum decays to ~1e-5 (on a
  global grid of that length, :func:`fine_region`), then segments growing geometrically
  towards the ends of the horizon, where the solution is ~0.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from cvxavoid.exceptions import ProblemError

__all__ = ["Mesh", "single_interval", "conflict_mesh", "fine_region", "merge_intervals"]


@dataclass(frozen=True)
class Mesh:
    """Segment break times (s) and LG points per segment."""

    breaks: np.ndarray
    degrees: tuple[int, ...]

    def __post_init__(self) -> None:
        b = np.asarray(self.breaks, dtype=float)
        if b.ndim != 1 or len(b) != len(self.degrees) + 1:
            raise ProblemError("mesh: need one more break than segments")
        if np.any(np.diff(b) <= 0):
            raise ProblemError("mesh: breaks must be strictly increasing")
        if any(int(n) != n or n < 2 for n in self.degrees):
            raise ProblemError("mesh: every segment needs at least 2 LG points")
        object.__setattr__(self, "breaks", b)
        object.__setattr__(self, "degrees", tuple(int(n) for n in self.degrees))

    @property
    def n_segments(self) -> int:
        """Number of segments."""
        return len(self.degrees)

    @property
    def n_points(self) -> int:
        """Total number of LG collocation points."""
        return sum(self.degrees)

    def segment_of(self, t: np.ndarray) -> np.ndarray:
        """Index of the segment containing each time (the last one for t = T)."""
        idx = np.searchsorted(self.breaks, np.asarray(t, dtype=float), side="right") - 1
        return np.clip(idx, 0, self.n_segments - 1)

    def sample_points(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Sorted unique times with the segment whose polynomial samples each.

        An interior break time is given to the segment that *ends* there (``tau = 1``), so that
        the extrapolated end of every polynomial (beyond its last LG point) is constrained;
        the next segment starts at the quadrature end state, tied to it by continuity.
        (Sampling both polynomials at a break gives two nearly dependent rows, which stalls
        interior-point solvers.)
        """
        t = np.unique(np.asarray(t, dtype=float))
        seg = self.segment_of(t)
        seg = np.where(np.isin(t, self.breaks[1:-1]) & (seg > 0), seg - 1, seg)
        return t, seg

    def describe(self) -> dict:
        """A JSON-friendly summary."""
        h = np.diff(self.breaks)
        return {
            "segments": self.n_segments,
            "points": self.n_points,
            "min_segment_s": float(h.min()),
            "max_segment_s": float(h.max()),
            "degrees": sorted(set(self.degrees)),
            "breaks": [float(x) for x in self.breaks],
        }


def merge_intervals(intervals: Sequence[tuple[float, float]]) -> list[tuple[float, float]]:
    """Union of time intervals as sorted, disjoint ``(a, b)`` pairs (touching ones merge)."""
    out: list[list[float]] = []
    for a, b in sorted(intervals):
        if out and a <= out[-1][1]:
            out[-1][1] = max(out[-1][1], b)
        else:
            out.append([a, b])
    return [(a, b) for a, b in out]


def single_interval(horizon: float, n: int) -> Mesh:
    """One segment over [0, horizon] with ``n`` LG points."""
    return Mesh(np.array([0.0, horizon]), (n,))


#: Longest graded segment, in fine-segment lengths: beyond it the graded segments stop growing
#: (a long horizon is then many segments on which the plan is the route, not a few segments of
#: hundreds of seconds, whose exactly flown error and conditioning fail the verification).
MAX_GRADED = 32


def _graded(length: float, h0: float, growth: float, h_max: float = math.inf) -> list[float]:
    """Segment lengths starting at ~h0, growing by ``growth`` up to ``h_max``, summing exactly
    to ``length``."""
    if length <= 0:
        return []
    out, h, total = [], h0, 0.0
    while total + h < length:
        out.append(h)
        total += h
        h = min(h * growth, h_max)
    rest = length - total
    if out and rest < 0.5 * out[-1]:
        out[-1] += rest
    else:
        out.append(rest)
    return out


def _grid_breaks(a: float, b: float, h: float, origin: float) -> list[float]:
    """Breaks from a to b on the grid ``origin + k h``; an end off the grid (clipped at 0 or T)
    joins the neighbouring grid segment unless that leaves at least half a segment."""
    k0, k1 = math.ceil((a - origin) / h - 1e-9), math.floor((b - origin) / h + 1e-9)
    inner = [origin + k * h for k in range(k0, k1 + 1)]
    inner = [x for x in inner if a + 0.5 * h <= x <= b - 0.5 * h]
    return [a] + inner + [b]


def fine_region(
    horizon: float, windows: Sequence[tuple[float, float]], *, segment_duration: float, margin: float
) -> list[tuple[float, float]]:
    """The merged windows +- margin, widened to the grid ``T / 2 + k * segment_duration`` (k
    integer; within half a segment of 0 or T a region extends to it): the fine segments of
    :func:`conflict_mesh`.

    The grid is global for a horizon, so the fine segments of two encounters coincide where
    their fine regions overlap: a planner built on one encounter re-solves another on the same
    fine segments that a fresh plan of that encounter would use. It is centred on the horizon,
    so that an encounter symmetric in time gets a mesh symmetric in time.
    """
    mid, h = horizon / 2, segment_duration
    out = []
    for a, b in merge_intervals([(max(0.0, a - margin), min(horizon, b + margin)) for a, b in windows]):
        a = max(0.0, mid + h * math.floor((a - mid) / h + 1e-9))
        b = min(horizon, mid + h * math.ceil((b - mid) / h - 1e-9))
        if a < 0.5 * h:
            a = 0.0
        if horizon - b < 0.5 * h:
            b = horizon
        out.append((a, b))
    return merge_intervals(out)


def conflict_mesh(
    horizon: float,
    windows: Sequence[tuple[float, float]],
    *,
    segment_duration: float,
    margin: float,
    degree: int,
    growth: float = 2.0,
) -> Mesh:
    """Fine segments over the (merged) windows +- margin, graded segments elsewhere.

    Parameters
    ----------
    horizon : float
        T (s).
    windows : sequence of (t_in, t_out)
        Keep-out windows; empty means no conflict (a coarse graded mesh is returned).
    segment_duration : float
        Length of the fine segments (s).
    margin : float
        How far beyond each window the fine region extends (s).
    degree : int
        LG points per segment.
    growth : float
        Ratio of successive segment lengths away from the fine region.
    """
    if segment_duration <= 0:
        raise ProblemError("discretization.segment_duration: must be positive")
    merged = fine_region(horizon, windows, segment_duration=segment_duration, margin=margin)
    h_max = MAX_GRADED * segment_duration
    breaks = [0.0]
    if not merged:
        lengths = _graded(horizon / 2, horizon / 16, growth)
        for h in lengths[::-1] + lengths:
            breaks.append(breaks[-1] + h)
    else:
        cursor = 0.0
        for k, (a, b) in enumerate(merged):
            gap = a - cursor
            if k == 0:
                lengths = _graded(gap, segment_duration * growth, growth, h_max)[::-1]
            else:
                half = _graded(gap / 2, segment_duration * growth, growth, h_max)
                lengths = half + half[::-1]
            for h in lengths:
                breaks.append(breaks[-1] + h)
            breaks[-1] = a  # exactly on the grid
            breaks.extend(_grid_breaks(a, b, segment_duration, horizon / 2)[1:])
            cursor = b
        for h in _graded(horizon - cursor, segment_duration * growth, growth, h_max):
            breaks.append(breaks[-1] + h)
    breaks_arr = np.asarray(breaks)
    breaks_arr[-1] = horizon
    keep = np.concatenate(([True], np.diff(breaks_arr) > 1e-9 * horizon))
    breaks_arr = breaks_arr[keep]
    breaks_arr[-1] = horizon
    return Mesh(breaks_arr, (degree,) * (len(breaks_arr) - 1))
