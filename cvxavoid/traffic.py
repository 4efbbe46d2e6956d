"""DAIDALUS traffic files (``.daa`` geodetic, ``.xyz`` Euclidean) read into local ENU states.

The format (DAIDALUS, github.com/nasa/daidalus): the first non-comment line names the columns,
the second gives their units (``[deg]``, ``[knot]``, ... or a bare ``unitless`` / ``none``),
then one row per aircraft per time step; fields are separated by commas and/or white space;
lines starting with ``#``, blank lines and ``key = value`` parameter lines are ignored. The first
aircraft named is the ownship. Columns this module uses (names case-insensitive):

- ``name`` and ``time``;
- the position: ``lat, lon, alt`` (geodetic) or ``sx, sy, sz`` (Euclidean: east, north, up);
- the velocity: ``vx, vy, vz`` (east, north, up) or ``trk, gs, vs`` (track clockwise from true
  north, ground speed, vertical speed).

Other columns (``heading``, ``alerter``, the ``*_std`` sensor-uncertainty columns, ...) are
read past and their units not checked.

Projection (as DAIDALUS's default ``ENUProjection``): a sphere of radius
:data:`EARTH_RADIUS` (one nautical mile per arc-minute) and an orthographic tangent plane
centred on the ownship at the chosen time,
``E = R cos(phi) sin(dlon)``, ``N = R (sin(phi) cos(phi0) - cos(phi) sin(phi0) cos(dlon))``,
``z = altitude``. Velocities are projected as DAIDALUS does: the aircraft moves
:data:`VELOCITY_STEP` s along its great circle (initial course = its track), both points are
projected and differenced. Euclidean files are used as they are, re-centred horizontally on the
ownship. Everything returned is SI (m, m/s), world frame x east, y north, z up.

Every problem with a file raises :class:`~cvxavoid.exceptions.ScenarioError` (field
``"<file>"``) whose reason names the file, the line and the problem.

This module sits below :mod:`cvxavoid.scenario` (whose ``traffic`` key it serves) and imports
only the foundation.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from cvxavoid.exceptions import ScenarioError

__all__ = [
    "NMI",
    "FT",
    "KNOT",
    "FPM",
    "EARTH_RADIUS",
    "VELOCITY_STEP",
    "UNITS",
    "TrafficRow",
    "TrafficFile",
    "TrafficStates",
    "read_traffic",
    "traffic_states",
    "enu_project",
    "great_circle_move",
    "project_velocity",
    "is_traffic_file",
]

#: DAIDALUS's units in SI (Units.java).
NMI = 1852.0
FT = 0.3048
KNOT = NMI / 3600.0
FPM = FT / 60.0
#: DAIDALUS's spherical earth: one nautical mile per arc-minute (GreatCircle.spherical_earth_radius).
EARTH_RADIUS = NMI * 180.0 * 60.0 / math.pi
#: Time step (s) of DAIDALUS's velocity projection (EuclideanProjection.projectVelocity).
VELOCITY_STEP = 10.0

#: Unit name -> (dimension, factor to SI). Angles convert to radians.
UNITS: dict[str, tuple[str, float]] = {
    "none": ("none", 1.0), "unitless": ("none", 1.0), "unspecified": ("none", 1.0),
    "s": ("time", 1.0), "sec": ("time", 1.0), "ms": ("time", 1e-3), "min": ("time", 60.0),
    "h": ("time", 3600.0), "hr": ("time", 3600.0),
    "m": ("length", 1.0), "km": ("length", 1000.0), "ft": ("length", FT), "nmi": ("length", NMI),
    "deg": ("angle", math.pi / 180.0), "rad": ("angle", 1.0),
    "m/s": ("speed", 1.0), "mps": ("speed", 1.0), "knot": ("speed", KNOT), "kn": ("speed", KNOT),
    "kts": ("speed", KNOT), "fpm": ("speed", FPM), "ft/min": ("speed", FPM),
    "km/h": ("speed", 1000.0 / 3600.0), "kph": ("speed", 1000.0 / 3600.0),
}  # fmt: skip

#: Column aliases (lower case) -> canonical name.
_ALIASES = {
    "name": "name", "aircraft": "name", "time": "time", "tm": "time", "t": "time",
    "lat": "lat", "latitude": "lat", "lon": "lon", "long": "lon", "longitude": "lon",
    "alt": "alt", "altitude": "alt", "sx": "sx", "x": "sx", "sy": "sy", "y": "sy",
    "sz": "sz", "z": "sz", "vx": "vx", "vy": "vy", "vz": "vz",
    "trk": "trk", "track": "trk", "gs": "gs", "groundspeed": "gs", "vs": "vs",
    "verticalspeed": "vs",
}  # fmt: skip
#: Canonical column -> its dimension.
_DIMENSION = {
    "time": "time", "lat": "angle", "lon": "angle", "alt": "length", "sx": "length",
    "sy": "length", "sz": "length", "vx": "speed", "vy": "speed", "vz": "speed",
    "trk": "angle", "gs": "speed", "vs": "speed",
}  # fmt: skip
_SPLIT = re.compile(r"[,\s]+")
#: ``key = value`` lines: DAIDALUS's configuration parameters, which a traffic file may carry.
_PARAMETER = re.compile(r"^\s*[A-Za-z_][\w.]*\s*=")
#: Two times closer than this (s) are the same time step.
TIME_TOLERANCE = 1e-6


def _time_key(t: float) -> int:
    return round(t / TIME_TOLERANCE)


def _fail(path: str, line: int | None, problem: str) -> ScenarioError:
    where = f"{path} line {line}" if line is not None else path
    return ScenarioError("<file>", f"{where}: {problem}")


@dataclass(frozen=True)
class TrafficRow:
    """One aircraft at one time, in SI as read (angles in rad, velocity east/north/up in m/s).

    ``position`` is ``(lat, lon, alt)`` for a geodetic file, ``(x, y, z)`` for a Euclidean one.
    """

    line: int
    name: str
    time: float
    position: tuple[float, float, float]
    velocity: tuple[float, float, float]


@dataclass(frozen=True)
class TrafficStates:
    """Every aircraft of a traffic file at one time step, projected to local ENU (SI).

    Attributes
    ----------
    time : float
        The time step (s, the file's clock).
    names : tuple of str
        Ownship first, then the intruders present at that time in file order.
    positions, velocities : numpy.ndarray
        Shape ``(n, 3)``: x east, y north, z altitude (m, m/s); the ownship is at the horizontal
        origin.
    lines : tuple of int
        The file line of each aircraft's row.
    """

    time: float
    names: tuple[str, ...]
    positions: np.ndarray
    velocities: np.ndarray
    lines: tuple[int, ...]


@dataclass(frozen=True)
class TrafficFile:
    """A parsed traffic file: rows in SI, the ownship's name and the format."""

    path: str
    geodetic: bool
    ownship: str
    rows: tuple[TrafficRow, ...]

    @cached_property
    def times(self) -> np.ndarray:
        """The distinct time steps, sorted (s)."""
        return np.unique([r.time for r in self.rows])

    @cached_property
    def _by_time(self) -> dict[int, list[TrafficRow]]:
        steps: dict[int, list[TrafficRow]] = {}
        for r in self.rows:
            steps.setdefault(_time_key(r.time), []).append(r)
        return steps

    @property
    def aircraft(self) -> tuple[str, ...]:
        """Aircraft names in order of first appearance (the ownship first)."""
        return tuple(dict.fromkeys(r.name for r in self.rows))

    def states(self, time: float | None = None) -> TrafficStates:
        """The aircraft at time step ``time`` (default: the first) in the ownship's ENU frame.

        Raises
        ------
        ScenarioError
            If ``time`` is outside the file or not one of its time steps, or the ownship has
            no row at that time.
        """
        times = self.times
        first, last = self.rows[0].line, self.rows[-1].line
        t = float(times[0]) if time is None else float(time)
        if not math.isfinite(t) or t < times[0] - TIME_TOLERANCE or t > times[-1] + TIME_TOLERANCE:
            raise _fail(self.path, None, f"time {t:g} s is outside the file (time steps "
                                         f"{times[0]:g} .. {times[-1]:g} s on lines {first}-{last})")
        k = int(np.argmin(np.abs(times - t)))
        at = self._by_time[_time_key(times[k])] if abs(times[k] - t) <= TIME_TOLERANCE else []
        if not at:
            k = int(np.searchsorted(times, t))
            raise _fail(self.path, None, f"time {t:g} s is not a time step of the file "
                                         f"(nearest: {times[k - 1]:g} s and {times[k]:g} s)")
        own = [r for r in at if r.name == self.ownship]
        if not own:
            lines = f"lines {at[0].line}-{at[-1].line}" if len(at) > 1 else f"line {at[0].line}"
            raise _fail(self.path, None, f"ownship {self.ownship!r} (the first aircraft, line "
                                         f"{first}) has no row at time {t:g} s ({lines})")
        rows = own + [r for r in at if r.name != self.ownship]
        pos = np.array([r.position for r in rows], dtype=float)
        vel = np.array([r.velocity for r in rows], dtype=float)
        if self.geodetic:
            lat0, lon0 = pos[0, 0], pos[0, 1]
            enu = np.column_stack([*enu_project(pos[:, 0], pos[:, 1], lat0, lon0), pos[:, 2]])
            venu = project_velocity(pos[:, 0], pos[:, 1], vel, lat0, lon0)
        else:
            enu = pos - np.array([pos[0, 0], pos[0, 1], 0.0])
            venu = vel
        return TrafficStates(float(rows[0].time), tuple(r.name for r in rows), enu, venu,
                             tuple(r.line for r in rows))


def enu_project(lat: np.ndarray, lon: np.ndarray, lat0: float, lon0: float) -> tuple[np.ndarray, np.ndarray]:
    """DAIDALUS's orthographic tangent-plane projection (radians in, metres out).

    Returns
    -------
    east, north : numpy.ndarray
        ``R cos(lat) sin(dlon)`` and ``R (sin(lat) cos(lat0) - cos(lat) sin(lat0) cos(dlon))``.
    """
    lat, dlon = np.asarray(lat, float), np.asarray(lon, float) - lon0
    east = EARTH_RADIUS * np.cos(lat) * np.sin(dlon)
    north = EARTH_RADIUS * (np.sin(lat) * math.cos(lat0) - np.cos(lat) * math.sin(lat0) * np.cos(dlon))
    return east, north


def great_circle_move(lat: np.ndarray, lon: np.ndarray, track: np.ndarray,
                      distance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The point ``distance`` m from (lat, lon) along the great circle of initial course ``track``.

    Radians in and out; the spherical earth of :data:`EARTH_RADIUS` (GreatCircle.linear_initial).
    """
    lat, lon, track = np.asarray(lat, float), np.asarray(lon, float), np.asarray(track, float)
    d = np.asarray(distance, float) / EARTH_RADIUS
    lat2 = np.arcsin(np.sin(lat) * np.cos(d) + np.cos(lat) * np.sin(d) * np.cos(track))
    dlon = np.arctan2(np.sin(track) * np.sin(d) * np.cos(lat), np.cos(d) - np.sin(lat) * np.sin(lat2))
    return lat2, lon + dlon


def project_velocity(lat: np.ndarray, lon: np.ndarray, velocity: np.ndarray, lat0: float,
                     lon0: float, step: float = VELOCITY_STEP) -> np.ndarray:
    """Local (east, north, up) velocities projected into the tangent plane as DAIDALUS does.

    Each aircraft moves ``step`` s along its great circle; the projected displacement divided by
    ``step`` is the velocity. The vertical speed is kept.

    Parameters
    ----------
    lat, lon : numpy.ndarray
        Positions (rad), shape ``(n,)``.
    velocity : numpy.ndarray
        Shape ``(n, 3)``: east, north, up (m/s) in each aircraft's local horizontal plane.
    lat0, lon0 : float
        Centre of the projection (rad).
    step : float
        Time step (s).

    Returns
    -------
    numpy.ndarray
        Shape ``(n, 3)``, m/s.
    """
    v = np.asarray(velocity, float)
    track = np.arctan2(v[:, 0], v[:, 1])
    lat2, lon2 = great_circle_move(lat, lon, track, np.hypot(v[:, 0], v[:, 1]) * step)
    e1, n1 = enu_project(lat, lon, lat0, lon0)
    e2, n2 = enu_project(lat2, lon2, lat0, lon0)
    return np.column_stack([(e2 - e1) / step, (n2 - n1) / step, v[:, 2]])


def _tokens(text: str) -> list[str]:
    return [t for t in _SPLIT.split(text.strip()) if t]


def _unit(token: str) -> str:
    return token.strip().strip("[]").strip()


def read_traffic(path: str | os.PathLike[str]) -> TrafficFile:
    """Read a DAIDALUS traffic file (``.daa`` geodetic or ``.xyz`` Euclidean; see the module).

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    TrafficFile

    Raises
    ------
    ScenarioError
        Field ``"<file>"``, the reason naming the file, the line and the problem: unreadable
        file, no header, missing units line, unknown unit or a unit of the wrong kind, missing
        columns, a row with the wrong number of fields, a value that is not a finite number, an
        aircraft listed twice at one time, no data rows.
    """
    where = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise _fail(where, None, "no such file") from None
    except IsADirectoryError:
        raise _fail(where, None, "is a directory, not a traffic file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise _fail(where, None, f"cannot read: {e}") from None
    lines = [(i, ln) for i, ln in enumerate(text.splitlines(), 1)
             if ln.strip() and not ln.lstrip().startswith("#") and not _PARAMETER.match(ln)]
    if not lines:
        raise _fail(where, None, "no header line (expected column names, e.g. NAME lat lon alt ...)")
    head_line, header = lines[0][0], _tokens(lines[0][1])
    columns = [_ALIASES.get(h.lower(), h.lower()) for h in header]
    if "name" not in columns or columns[0] != "name":
        raise _fail(where, head_line, f"the first column must be the aircraft name (NAME); got {header[0]!r}")
    if len(lines) < 2:
        raise _fail(where, head_line + 1, "missing units line (expected one unit per column, "
                                          "e.g. [none] [deg] [deg] [ft] ...)")
    unit_line, units = lines[1][0], _tokens(lines[1][1])
    looks_like_units = all(u.startswith("[") or u.lower() in ("unitless", "none", "unspecified")
                           for u in units)
    if not looks_like_units:
        raise _fail(where, unit_line, f"missing units line: expected units such as [deg] after "
                                      f"the header, got {lines[1][1].strip()[:40]!r}")
    if len(units) != len(header):
        raise _fail(where, unit_line, f"{len(units)} units for {len(header)} columns")
    index = {c: i for i, c in enumerate(columns)}
    if {"lat", "lon", "alt"} <= index.keys():
        pos_cols, geodetic = ("lat", "lon", "alt"), True
    elif {"sx", "sy", "sz"} <= index.keys():
        pos_cols, geodetic = ("sx", "sy", "sz"), False
    else:
        raise _fail(where, head_line, "no position columns: expected lat, lon, alt (geodetic) or "
                                      "sx, sy, sz (Euclidean)")
    if {"vx", "vy", "vz"} <= index.keys():
        vel_cols, polar = ("vx", "vy", "vz"), False
    elif {"trk", "gs", "vs"} <= index.keys():
        vel_cols, polar = ("trk", "gs", "vs"), True
    else:
        raise _fail(where, head_line, "no velocity columns: expected vx, vy, vz or trk, gs, vs")
    if "time" not in index:
        raise _fail(where, head_line, "no time column")
    used = ("time", *pos_cols, *vel_cols)
    scale = {}
    for c in used:
        i = index[c]
        name = _unit(units[i])
        if name not in UNITS:
            raise _fail(where, unit_line, f"unknown unit {units[i]!r} of column {header[i]!r} "
                                          f"(known: {', '.join(sorted(UNITS))})")
        dim, factor = UNITS[name]
        if dim != _DIMENSION[c]:
            raise _fail(where, unit_line, f"unit {units[i]!r} of column {header[i]!r} is not "
                                          f"a unit of {_DIMENSION[c]}")
        scale[c] = factor
    rows: list[TrafficRow] = []
    seen: dict[tuple[str, float], int] = {}
    for number, line in lines[2:]:
        fields = _tokens(line)
        if len(fields) != len(header):
            raise _fail(where, number, f"expected {len(header)} fields ({', '.join(header)}), "
                                       f"got {len(fields)}")
        values = {}
        for c in used:
            token = fields[index[c]]
            try:
                x = float(token)
            except ValueError:
                x = math.nan
            if not math.isfinite(x):
                raise _fail(where, number, f"column {header[index[c]]!r}: expected a finite "
                                           f"number, got {token!r}")
            values[c] = x * scale[c]
        name, t = fields[0], values["time"]
        key = (name, _time_key(t))
        if key in seen:
            raise _fail(where, number, f"aircraft {name!r} appears twice at time {t:g} s "
                                       f"(also line {seen[key]})")
        seen[key] = number
        if polar:
            trk, gs = values["trk"], values["gs"]
            vel = (gs * math.sin(trk), gs * math.cos(trk), values["vs"])
        else:
            vel = (values["vx"], values["vy"], values["vz"])
        rows.append(TrafficRow(number, name, t, tuple(values[c] for c in pos_cols), vel))
    if not rows:
        raise _fail(where, None, "no data rows after the header and units lines")
    return TrafficFile(where, geodetic, rows[0].name, tuple(rows))


def traffic_states(path: str | os.PathLike[str], time: float | None = None) -> TrafficStates:
    """Read ``path`` and return its aircraft at time step ``time`` (default: the first).

    See :func:`read_traffic` and :meth:`TrafficFile.states`.
    """
    return read_traffic(path).states(time)


def is_traffic_file(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` names a traffic file by its suffix (``.daa`` or ``.xyz``)."""
    return Path(path).suffix.lower() in (".daa", ".xyz")
