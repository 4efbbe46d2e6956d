"""Fleet files: several own UAVs on straight routes, deconflicted by priority.

File format (JSON or YAML, SI units, world frame, z up)::

    name: str                          # optional, default: file stem
    description: str                   # optional, ignored
    uavs:                              # required, at least one
      - name: str                      # required, unique
        start: [x, y, z]               # m, required
        end: [x, y, z]                 # m, required, != start
        speed: v                       # m/s, > 0, required
        departure: t0                  # s, optional, default 0
        priority: p                    # number, optional; smaller is higher; default file order
        vehicle: {mass, gravity, arm_length, inertia}   # optional, default the fleet's
    safety_distance: r                 # m; or normalized_safety: r_n (s), r = r_n |v_r| per pair
    maneuver: vertical | lateral | free   # default vertical (the paper's Simulation III)
    vehicle, input_limits, weights, discretization, attitude_limit   # as in a scenario file

A UAV is in the airspace from its departure at ``start`` to its arrival at ``end`` (flying its
straight route at ``speed`` unless it maneuvers) and nowhere else. Fleet-wide keys are checked
by the scenario loader itself (the same messages as for a scenario file).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cvxavoid.exceptions import ScenarioError
from cvxavoid.scenario import Scenario, Track, Vehicle, _parse, _Reader, _vehicle

__all__ = ["FleetUAV", "Fleet", "load_fleet", "bundled_fleets", "own_track", "FLEET_KEYS", "UAV_KEYS"]

#: Top-level keys of a fleet file.
FLEET_KEYS = (
    "name", "description", "uavs", "safety_distance", "normalized_safety", "maneuver", "vehicle",
    "input_limits", "weights", "discretization", "attitude_limit",
)  # fmt: skip
#: Keys of one entry of ``uavs``.
UAV_KEYS = ("name", "start", "end", "speed", "departure", "priority", "vehicle")
_SCENARIO_SHARED = ("maneuver", "vehicle", "input_limits", "weights", "discretization", "attitude_limit")


@dataclass(frozen=True)
class FleetUAV:
    """One own UAV of a fleet: straight route ``start -> end`` at ``speed`` from ``departure``."""

    name: str
    start: tuple[float, float, float]
    end: tuple[float, float, float]
    speed: float
    departure: float = 0.0
    priority: float = 0.0
    vehicle: Vehicle | None = None

    @property
    def velocity(self) -> np.ndarray:
        """Route velocity (m/s), world frame."""
        d = np.subtract(self.end, self.start)
        return self.speed * d / np.linalg.norm(d)

    @property
    def duration(self) -> float:
        """Flight time start -> end (s)."""
        return float(np.linalg.norm(np.subtract(self.end, self.start))) / self.speed

    @property
    def arrival(self) -> float:
        """Arrival time (s)."""
        return self.departure + self.duration

    def route_at(self, t: np.ndarray) -> np.ndarray:
        """Planned (straight-route) positions at fleet times ``t``; inf where not in the air."""
        t = np.asarray(t, dtype=float)
        p = np.asarray(self.start, float) + (t - self.departure)[..., None] * self.velocity
        p[(t < self.departure) | (t > self.arrival)] = np.inf
        return p


@dataclass(frozen=True)
class Fleet:
    """A validated fleet: UAVs by priority (highest first) and the fleet-wide options.

    ``base`` carries the fleet-wide scenario options (vehicle, limits, weights, maneuver,
    discretization, attitude limit); ``safety_distance`` (m) or ``normalized_safety`` (s) gives
    each pair's r (:meth:`pair_radius`).
    """

    uavs: tuple[FleetUAV, ...]
    base: Scenario
    safety_distance: float | None = None
    normalized_safety: float | None = None
    name: str = ""
    order: tuple[int, ...] = field(default=())
    #: The file gave input_limits (else a UAV with its own vehicle gets that vehicle's defaults).
    explicit_limits: bool = False

    def pair_radius(self, i: int, j: int) -> float:
        """Safety distance r of UAVs ``i`` and ``j`` (m)."""
        if self.safety_distance is not None:
            return self.safety_distance
        return self.normalized_safety * float(np.linalg.norm(self.uavs[i].velocity - self.uavs[j].velocity))

    def radii(self) -> np.ndarray:
        """All pairs' r, ``(n, n)`` (diagonal 0)."""
        n = len(self.uavs)
        if self.safety_distance is not None:
            out = np.full((n, n), self.safety_distance)
        else:
            v = np.array([u.velocity for u in self.uavs])
            out = self.normalized_safety * np.linalg.norm(v[:, None, :] - v[None, :, :], axis=-1)
        np.fill_diagonal(out, 0.0)
        return out

    def vehicle_of(self, i: int) -> Vehicle:
        """The vehicle of UAV ``i`` (its own, else the fleet's)."""
        return self.uavs[i].vehicle or self.base.vehicle

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, name: str = "") -> Fleet:
        """Build and validate a fleet from a plain mapping (the fleet file format).

        Raises
        ------
        ScenarioError
            Field paths name the UAV, e.g. ``uavs[2] (UAV3).start``.
        """
        return _fleet_from_dict(data, name)


def _fleet_from_dict(data: Any, name: str) -> Fleet:
    r = _Reader(data).mapping(FLEET_KEYS, required=("uavs",))
    for key in ("name", "description"):
        if (c := r.get(key)) is not None:
            c.string()
    if ("safety_distance" in r.value) == ("normalized_safety" in r.value):
        raise ScenarioError("safety_distance", "give exactly one of safety_distance (m) and "
                                               "normalized_safety (r_n in s: r = r_n |v_r| per pair)")
    sd = r["safety_distance"].number(positive=True) if "safety_distance" in r.value else None
    rn = r["normalized_safety"].number(positive=True) if "normalized_safety" in r.value else None
    # the fleet-wide scenario keys, checked by the scenario loader on a stand-in encounter
    shared = {k: data[k] for k in _SCENARIO_SHARED if k in data}
    shared.setdefault("maneuver", "vertical")
    stand_in = {"own": {"position": [0, 0, 0], "velocity": [1, 0, 0]}, "intruders": [],
                "safety_distance": sd or 1.0, "horizon": 1.0} | shared
    base = Scenario.from_dict(stand_in, name=data.get("name") or name)
    if base.maneuver == "free":
        r["maneuver"].fail("a fleet plans one-sided maneuvers (vertical | lateral): SCP against "
                           "maneuvering intruders is not supported")
    entries = r["uavs"].items()
    if not entries:
        r["uavs"].fail("needs at least one UAV")
    uavs: list[FleetUAV] = []
    seen: dict[str, int] = {}
    for i, e in enumerate(entries):
        label = e.path
        if isinstance(e.value, Mapping) and isinstance(e.value.get("name"), str):
            label = f"{e.path} ({e.value['name']})"
            e.path = label
        e.mapping(UAV_KEYS, required=("name", "start", "end", "speed"))
        uname = e["name"].string()
        if not uname or any(c in uname for c in "/\\\0") or uname in (".", ".."):
            e["name"].fail(f"{uname!r} is not usable as a file name")
        if uname in seen:
            e["name"].fail(f"duplicate name {uname!r} (also uavs[{seen[uname]}])")
        seen[uname] = i
        start, end = e["start"].vector(), e["end"].vector()
        if math.dist(start, end) == 0.0:
            e["end"].fail("equals start: a route needs two distinct points")
        speed = e["speed"].number(positive=True)
        dep = e["departure"].number() if "departure" in e.value else 0.0
        prio = e["priority"].number() if "priority" in e.value else float(i)
        veh = _vehicle(e.get("vehicle")) if "vehicle" in e.value else None
        uavs.append(FleetUAV(uname, start, end, speed, dep, prio, veh))
    fleet = Fleet(tuple(uavs), base, sd, rn, base.name,
                  tuple(sorted(range(len(uavs)), key=lambda k: (uavs[k].priority, k))),
                  "input_limits" in data)
    _check_starts(fleet, entries)
    return fleet


def _check_starts(fleet: Fleet, entries: list[_Reader]) -> None:
    """No UAV may depart inside the safety distance of another UAV in the air at that moment
    (simultaneous departures: the later one in the file is named); no pair flying at the same
    time may have r = 0 (same velocity under normalized_safety)."""
    R = fleet.radii()
    uavs = fleet.uavs
    dep = np.array([u.departure for u in uavs])
    arr = np.array([u.arrival for u in uavs])
    p0 = np.array([u.start for u in uavs], float)
    v = np.array([u.velocity for u in uavs])
    order = np.argsort(dep, kind="stable")
    for i in order.tolist():
        u = uavs[i]
        others = np.flatnonzero((dep <= u.departure) & (arr >= u.departure))
        others = others[(others != i) & ((dep[others] < u.departure) | (others < i))]
        if not len(others):
            continue
        gap = np.linalg.norm(p0[others] + (u.departure - dep[others])[:, None] * v[others] - p0[i], axis=1)
        for k in np.flatnonzero(R[i, others] == 0.0):
            entries[i]["speed"].fail(f"same velocity as {uavs[others[k]].name!r}: r = r_n |v_r| = 0 for "
                                     "that pair; give safety_distance")
        bad = np.flatnonzero(gap < R[i, others])
        if len(bad):
            j = int(others[bad[0]])
            entries[i]["start"].fail(
                f"departs at t = {u.departure:g} s inside the safety distance of {uavs[j].name!r} "
                f"({gap[bad[0]]:.6g} m < r = {R[i, j]:.6g} m)")


def load_fleet(source: str | os.PathLike[str]) -> Fleet:
    """Load and validate a fleet file (``.json``, ``.yaml``, ``.yml``) or a bundled fleet
    (``"simulation3"``).

    Raises
    ------
    ScenarioError
        Field ``"<file>"`` if the file cannot be found, read or parsed; otherwise the dotted
        path of the invalid field, naming the UAV (``uavs[1] (UAV2).start``).
    """
    path = Path(source)
    if not path.exists() and isinstance(source, str) and source in bundled_fleets():
        path = bundled_fleets()[source]
    if path.suffix.lower() not in (".json", ".yaml", ".yml"):
        raise ScenarioError("<file>", f"{path}: unsupported file type (use .json, .yaml, .yml)")
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError("<file>", f"{path}: no such file (bundled fleets: "
                                      f"{', '.join(bundled_fleets())})") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ScenarioError("<file>", f"{path}: cannot read: {e}") from None
    data = _parse(text, path.suffix.lower(), str(path))
    try:
        return _fleet_from_dict(data, path.stem)
    except ScenarioError as e:
        raise ScenarioError(e.field, f"{e.reason} (in {path})") from None


def bundled_fleets() -> dict[str, Path]:
    """Bundled fleet files by name (``cvxavoid/scenarios/fleets/``)."""
    folder = Path(__file__).resolve().parents[1] / "scenarios" / "fleets"
    return {p.stem: p for p in sorted(folder.glob("*.yaml"))}


def own_track(u: FleetUAV) -> Track:
    """The UAV's route as a scenario's own track (scenario time 0 = its departure)."""
    return Track(tuple(map(float, u.start)), tuple(map(float, u.velocity)))
