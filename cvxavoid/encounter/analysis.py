"""One encounter seen from the own UAV's planned route: frame, tracks, keep-out windows, conflicts.

:func:`analyze` is the geometry stage of every planner (one-sided, SCP, NLP reference): it owns
nothing numerical beyond :mod:`cvxavoid.encounter.geometry`.
"""

from __future__ import annotations

from dataclasses import dataclass

from cvxavoid.encounter.geometry import (
    KeepOut,
    RelativePath,
    RelativeTrack,
    RouteFrame,
    keepout,
    relative_tracks,
    route_frame,
)
from cvxavoid.scenario import Scenario

__all__ = ["Encounter", "analyze"]


@dataclass(frozen=True)
class Encounter:
    """Geometry of one encounter for a one-channel maneuver.

    Attributes
    ----------
    frame : RouteFrame
    tracks : list of RelativeTrack
        Every intruder relative to the planned route.
    keepouts : list of KeepOut
        Intruders with a non-empty keep-out window for this maneuver, ordered by window start.
    conflicts : list of bool
        Per intruder: the planned route loses separation.
    planned_separation, planned_separation_time : float
        Closest approach of the planned route over all intruders.
    """

    frame: RouteFrame
    tracks: list[RelativeTrack]
    keepouts: list[KeepOut]
    conflicts: list[bool]
    planned_separation: float
    planned_separation_time: float


def analyze(scenario: Scenario, axis: int) -> Encounter:
    """Route frame, relative tracks, keep-out windows and conflicts of ``scenario``."""
    frame = route_frame(scenario)
    tracks = relative_tracks(scenario, frame)
    r, T = scenario.safety_distance, scenario.horizon
    kos: list[KeepOut] = []
    conflicts: list[bool] = []
    sep, sep_t = float("inf"), float("nan")
    for i, tr in enumerate(tracks):
        if (k := keepout(tr, i, axis, r, T)) is not None:
            kos.append(k)
        t, d = tr.closest_approach(T)
        # a maneuvering intruder's keep-out radius includes its path's margin (geometry.PathKeepOut)
        conflicts.append(d < (r + tr.path.margin if isinstance(tr, RelativePath) else r))
        if d < sep:  # the first smallest
            sep, sep_t = d, t
    kos.sort(key=lambda k: k.t_in)
    return Encounter(frame, tracks, kos, conflicts, sep, sep_t)
