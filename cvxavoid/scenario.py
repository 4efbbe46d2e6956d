"""Encounter scenarios: typed, immutable descriptions of the own UAV, intruders and options.

The data model (this part is the contract the rest of the package relies on):

- :class:`Vehicle` -- the paper's Table 1 quadrotor.
- :class:`Track` -- a straight-line track: position and velocity at t = 0 (SI, world frame,
  z up).
- :class:`SampledPath` -- an intruder on any known trajectory (a higher-priority UAV's planned
  maneuver, recorded positions): positions and velocities at sorted times, cubic Hermite in
  between; in the airspace on its sample span only. In a file: ``{t: [...], position:
  [[x, y, z], ...], velocity: [[vx, vy, vz], ...], margin: m}`` (``margin`` optional, 0).
  The planners treat both kinds (:mod:`cvxavoid.encounter.geometry`).
- :class:`InputLimits` -- channel input bounds ``(lo, hi)`` in newtons: ``lateral`` (U2),
  ``along_track`` (U3), ``vertical`` (U1 - m g).
- :class:`Weights` -- cost weights on deviation (per m^2) and input (per N^2).
- :class:`Scenario` -- everything above plus safety distance, horizon, maneuver, side and
  discretization options.

Loading and validation (:func:`load_scenario`, :meth:`Scenario.from_dict`) live below the
data model.
"""

from __future__ import annotations

import contextvars
import json
import math
import numbers
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, NoReturn

import yaml

from cvxavoid._lazy import is_ndarray, on_first_use
from cvxavoid.exceptions import ScenarioError

if TYPE_CHECKING:  # pragma: no cover
    from cvxavoid.traffic import TrafficStates


if TYPE_CHECKING:  # pragma: no cover
    import numpy as np
else:
    # Loading and validating a scenario does not need numpy, so that the CLI's light commands
    # (``scenarios``, a bad scenario file) answer at once; Track's array views import it.
    np = on_first_use("numpy")

__all__ = [
    "MANEUVERS",
    "SIDES",
    "SIDES_BY_MANEUVER",
    "Vehicle",
    "Track",
    "SampledPath",
    "Intruder",
    "InputLimits",
    "Weights",
    "Scenario",
    "DISCRETIZATION_OPTIONS",
    "MAX_HORIZON",
    "horizon_too_long",
    "load_scenario",
    "traffic_tracks",
    "bundled_scenarios",
    "bundled_path",
    "has_heading",
]

MANEUVERS = ("lateral", "vertical", "free")
SIDES = ("left", "right", "up", "down")
SIDES_BY_MANEUVER = {"lateral": ("left", "right"), "vertical": ("up", "down"), "free": ()}


@dataclass(frozen=True)
class Vehicle:
    """Quadrotor parameters (paper Table 1; ``I_y = I_x`` by symmetry, ``I_z`` is ours)."""

    mass: float = 1.2
    gravity: float = 9.8
    arm_length: float = 0.2
    inertia: tuple[float, float, float] = (2.353e-3, 2.353e-3, 4.706e-3)

    @property
    def weight(self) -> float:
        """m g in newtons."""
        return self.mass * self.gravity


@dataclass(frozen=True)
class Track:
    """Straight-line motion: ``p(t) = position + velocity * t``."""

    position: tuple[float, float, float]
    velocity: tuple[float, float, float]

    @property
    def p0(self) -> np.ndarray:
        """Position at t = 0 as an array of shape (3,)."""
        return np.asarray(self.position, dtype=float)

    @property
    def v(self) -> np.ndarray:
        """Velocity as an array of shape (3,)."""
        return np.asarray(self.velocity, dtype=float)

    def at(self, t: np.ndarray | float) -> np.ndarray:
        """Positions at times ``t``; shape ``t.shape + (3,)``."""
        t = np.asarray(t, dtype=float)
        return self.p0 + t[..., None] * self.v

    def position_at(self, t: float) -> tuple[float, float, float]:
        """Position at one time ``t`` as a tuple (plain floats: the loader needs no numpy)."""
        return tuple(p + t * v for p, v in zip(self.position, self.velocity, strict=True))

    def to_dict(self) -> dict:
        """The file form ``{position, velocity}`` (lists of floats)."""
        return {"position": _floats(self.position), "velocity": _floats(self.velocity)}


@dataclass(frozen=True)
class SampledPath:
    """An intruder on a known trajectory: positions ``(K, 3)`` and velocities ``(K, 3)`` at
    sorted times ``t`` (K,), world frame, joined by the cubic Hermite interpolant (C1, exact
    for straight lines and any cubic).

    The intruder is in the airspace on ``[t[0], t[-1]]`` only: outside it :meth:`at` is
    ``inf`` (no separation to keep) and :meth:`held` clamps the time (the keep-out centre must
    stay finite). The keep-out bounds (:mod:`cvxavoid.convex.bounds`) need a bound on the second
    derivative over an interval: it is linear on each piece, so :meth:`accel_bound` (the
    largest end value over the pieces an interval meets) is exact for the interpolant.
    ``margin`` (m) is how far the interpolant may be from the trajectory it stands for (e.g. the
    measured Hermite error of a planned trajectory sampled at its output times); keep-outs
    against the path use ``r + margin``.

    Parameters
    ----------
    t : ndarray
        Strictly increasing finite sample times (s), at least 2.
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
        if not np.all(np.isfinite(t)):  # an infinite time passes the order test, then gives nan
            raise ValueError("SampledPath: times must be finite")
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

    def position_at(self, t: float) -> tuple[float, float, float]:
        """Position at one time ``t`` as a tuple (``inf`` outside the span); what the loader
        checks at t = 0, as :meth:`Track.position_at`."""
        return tuple(float(x) for x in self.at(float(t)).reshape(3))

    def to_dict(self) -> dict:
        """The file form ``{t, position, velocity, margin}`` (lists; the loader reads it back)."""
        return {"t": self.t.tolist(), "position": self.position.tolist(),
                "velocity": self.velocity.tolist(), "margin": float(self.margin)}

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


#: An intruder: a straight track, or a known trajectory (a planned UAV, recorded positions).
Intruder = Track | SampledPath


def has_heading(own: Track) -> bool:
    """Whether the own UAV moves horizontally, so that the lateral channel is defined."""
    return math.hypot(own.velocity[0], own.velocity[1]) > 1e-9


@dataclass(frozen=True)
class InputLimits:
    """Channel input bounds ``(lo, hi)`` in newtons."""

    lateral: tuple[float, float]
    vertical: tuple[float, float]
    along_track: tuple[float, float]

    @classmethod
    def default(cls, vehicle: Vehicle) -> InputLimits:
        """The paper's limits: +-0.1 m g lateral and along-track, [-m g, 0.5 m g] vertical."""
        w = vehicle.weight
        return cls(
            lateral=(-0.1 * w, 0.1 * w), vertical=(-w, 0.5 * w), along_track=(-0.1 * w, 0.1 * w)
        )

    def for_channel(self, channel: str) -> tuple[float, float]:
        """Bounds of one channel (``"lateral"``, ``"vertical"`` or ``"along_track"``)."""
        return getattr(self, channel)


@dataclass(frozen=True)
class Weights:
    """Cost weights: ``J = 1/2 int w_dev |delta|^2 + w_in |u|^2 dt``."""

    deviation: float = 10.0
    input: float = 1.0


@dataclass(frozen=True)
class Scenario:
    """A complete encounter description (SI units, world frame, z up, t from 0).

    The constructor and :meth:`replace` validate exactly as a scenario file is validated
    (:meth:`from_dict`): they accept the file's plain forms too (``own`` and each intruder as
    ``{"position": [...], "velocity": [...]}``, ``vehicle`` / ``input_limits`` / ``weights``
    as mappings, lists for tuples), and an invalid value raises
    :class:`~cvxavoid.exceptions.ScenarioError` naming the field. Omitted ``input_limits``
    are the paper's defaults for the given vehicle.

    Examples
    --------
    >>> from cvxavoid import Scenario, Track
    >>> sc = Scenario(own=Track(position=(0, 0, 30), velocity=(5, 0, 0)),
    ...               intruders=[{"position": [300, 0, 30], "velocity": [-5, 0, 0]}],
    ...               safety_distance=25, horizon=60)
    >>> sc.intruders[0]
    Track(position=(300.0, 0.0, 30.0), velocity=(-5.0, 0.0, 0.0))
    >>> sc.replace(horizon=0)
    Traceback (most recent call last):
    ...
    cvxavoid.exceptions.ScenarioError: horizon: must be > 0, got 0
    """

    own: Track
    intruders: tuple[Intruder, ...]
    safety_distance: float
    horizon: float
    vehicle: Vehicle = field(default_factory=Vehicle)
    maneuver: str = "lateral"
    side: str | tuple[str | None, ...] = "auto"
    input_limits: InputLimits | None = None
    weights: Weights = field(default_factory=Weights)
    discretization: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))
    name: str = ""
    #: Optional bound on roll / pitch (rad) imposed by the planner; None = unbounded (paper).
    attitude_limit: float | None = None

    def __post_init__(self) -> None:
        if not _VALIDATED.get():
            # built by a user (constructor or replace): the loader's checks, on the file form
            checked = _validate(_as_file_form(self), self.name)
            for f in fields(self):
                object.__setattr__(self, f.name, getattr(checked, f.name))
            return
        if self.input_limits is None:
            object.__setattr__(self, "input_limits", InputLimits.default(self.vehicle))
        if not isinstance(self.discretization, MappingProxyType):
            object.__setattr__(self, "discretization", MappingProxyType(dict(self.discretization)))
        object.__setattr__(self, "intruders", tuple(self.intruders))

    def replace(self, **changes: Any) -> Scenario:
        """A copy with some fields changed, validated like a scenario file.

        Parameters
        ----------
        **changes
            New field values, in the constructor's or the file's form: e.g.
            ``intruders=[Track(position=(300, 0, 30), velocity=(-5, 0, 0))]`` or
            ``intruders=[{"position": [300, 0, 30], "velocity": [-5, 0, 0]}]``. Input limits
            are kept as they are when ``vehicle`` changes; pass ``input_limits=None`` for the
            new vehicle's defaults.

        Returns
        -------
        Scenario

        Raises
        ------
        ScenarioError
            If a value is invalid; the error names the field (``"safety_distance"``,
            ``"intruders[0].velocity"``, ...).
        """
        return replace(self, **changes)

    @property
    def heading(self) -> np.ndarray:
        """Unit along-track vector: the own horizontal velocity direction (+x if it hovers)."""
        hx, hy = self.heading_xy
        return np.array([hx, hy, 0.0])

    @property
    def heading_xy(self) -> tuple[float, float]:
        """The horizontal components of :attr:`heading` as plain floats (its third is 0)."""
        vx, vy = float(self.own.velocity[0]), float(self.own.velocity[1])
        n = math.hypot(vx, vy)
        return (vx / n, vy / n) if n > 0 else (1.0, 0.0)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, name: str = "",
                  base_dir: str | os.PathLike[str] | None = None) -> Scenario:
        """Build and validate a scenario from a plain mapping (the scenario file format).

        Parameters
        ----------
        data : Mapping
            Keys as in the scenario file format (see :func:`load_scenario`).
        name : str, optional
            Name used when ``data`` has no (or an empty) ``"name"`` key.
        base_dir : str or os.PathLike, optional
            Folder that a relative ``traffic.file`` is resolved against (default: the current
            directory).

        Returns
        -------
        Scenario

        Raises
        ------
        ScenarioError
            If any field is missing, unknown, of the wrong type or out of range.
        """
        return _validate(data, name, None if base_dir is None else Path(base_dir))

    def to_dict(self) -> dict[str, Any]:
        """Plain, JSON-serializable mapping; ``Scenario.from_dict(s.to_dict()) == s``."""
        return _scenario_to_dict(self)


# --------------------------------------------------------------------------------------------
# Loading and validation
# --------------------------------------------------------------------------------------------

#: Longest horizon (s) a scenario may ask for: the mesh grows with the horizon (segments of at
#: most ~27 s where the plan is the route), so 1 h is ~150 segments; measured to plan and verify.
MAX_HORIZON = 3600.0



def horizon_too_long(horizon: float) -> str:
    """The reason a ``horizon`` above :data:`MAX_HORIZON` is rejected (files and planners)."""
    return (
        f"{horizon:g} s is longer than the {MAX_HORIZON:g} s this planner supports (a maneuver "
        "needs only the conflict window and its decay: plan a horizon around the conflict)"
    )


#: Allowed ``discretization`` keys and what they accept (all optional).
DISCRETIZATION_OPTIONS = {
    "mesh": ("auto", "single"),
    "degree": "int >= 2",
    "segment_duration": "number > 0 (s)",
    "keepout": ("dense", "nodes"),
    "samples_per_segment": "int >= 1",
    "inputs": ("bernstein", "dense", "nodes"),
    "mesh_tolerance": "number > 0 (units of the safety distance)",
}

_TOP_KEYS = (
    "name", "description", "vehicle", "own", "intruders", "safety_distance", "horizon",
    "maneuver", "side", "input_limits", "weights", "discretization", "attitude_limit",
    "normalized_safety", "traffic",
)  # fmt: skip
_TRAFFIC_KEYS = ("file", "time")
_TRACK_KEYS = ("position", "velocity")
_VEHICLE_KEYS = ("mass", "gravity", "arm_length", "inertia")
_LIMIT_KEYS = ("lateral", "vertical", "along_track")
_WEIGHT_KEYS = ("deviation", "input")
_SUFFIXES = (".json", ".yaml", ".yml")
_ROOT = "<scenario>"
_FILE = "<file>"


def _describe(value: Any) -> str:
    """Short type-and-value description for error messages."""
    text = repr(value)
    text = text if len(text) <= 40 else text[:37] + "..."
    return f"{type(value).__name__} {text}"


class _Reader:
    """A value plus its dotted field path; every check raises ScenarioError on that path."""

    def __init__(self, value: Any, path: str = "") -> None:
        self.value = value
        self.path = path

    def fail(self, reason: str) -> NoReturn:
        raise ScenarioError(self.path or _ROOT, reason)

    def _sub(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    # -- containers ---------------------------------------------------------------------------
    def mapping(self, allowed: tuple[str, ...], required: tuple[str, ...] = ()) -> _Reader:
        """Check for a mapping with only ``allowed`` keys and all ``required`` keys."""
        if not isinstance(self.value, Mapping):
            self.fail(f"expected a mapping, got {_describe(self.value)}")
        for key in self.value:
            if key not in allowed:
                raise ScenarioError(
                    self._sub(str(key)), f"unknown key {key!r}; allowed: {', '.join(allowed)}"
                )
        for key in required:
            if key not in self.value:
                raise ScenarioError(self._sub(key), "required key is missing")
        return self

    def get(self, key: str) -> _Reader | None:
        """Child reader of a (checked) mapping, or None if the key is absent."""
        return _Reader(self.value[key], self._sub(key)) if key in self.value else None

    def __getitem__(self, key: str) -> _Reader:
        return _Reader(self.value[key], self._sub(key))

    def items(self) -> list[_Reader]:
        """Child readers of a list (or tuple)."""
        if not isinstance(self.value, (list, tuple)):
            self.fail(f"expected a list, got {_describe(self.value)}")
        return [_Reader(v, f"{self.path}[{i}]") for i, v in enumerate(self.value)]

    # -- scalars ------------------------------------------------------------------------------
    def number(self, *, positive: bool = False) -> float:
        """A finite real number (bool is rejected), optionally > 0."""
        v = self.value
        if isinstance(v, bool) or not isinstance(v, numbers.Real):
            hint = ""
            if isinstance(v, str):
                try:
                    float(v)
                    hint = " (quoted? note YAML 1.1 reads 1e3 as a string: write 1.0e+3)"
                except ValueError:
                    pass
            self.fail(f"expected a number, got {_describe(v)}{hint}")
        try:
            x = float(v)
        except OverflowError:
            x = math.inf
        if not math.isfinite(x):
            self.fail(f"must be finite, got {v!r}")
        if positive and x <= 0:
            self.fail(f"must be > 0, got {v!r}")
        return x

    def integer(self, minimum: int) -> int:
        """An integer (bool is rejected) >= ``minimum``."""
        v = self.value
        if isinstance(v, bool) or not isinstance(v, numbers.Integral):
            self.fail(f"expected an integer, got {_describe(v)}")
        if v < minimum:
            self.fail(f"must be >= {minimum}, got {v!r}")
        return int(v)

    def string(self) -> str:
        if not isinstance(self.value, str):
            self.fail(f"expected a string, got {_describe(self.value)}")
        return self.value

    def choice(self, options: tuple[str, ...]) -> str:
        """One of ``options``."""
        if not isinstance(self.value, str) or self.value not in options:
            self.fail(f"must be one of {', '.join(options)}; got {self.value!r}")
        return self.value

    def vector(self, n: int = 3, *, positive: bool = False) -> tuple[float, ...]:
        """A list of exactly ``n`` finite numbers."""
        if is_ndarray(self.value):
            self.value = self.value.tolist()
        entries = self.items()
        if len(entries) != n:
            self.fail(f"expected a list of {n} numbers, got {len(entries)} entries")
        return tuple(e.number(positive=positive) for e in entries)


def _track(r: _Reader) -> Track:
    r.mapping(_TRACK_KEYS, required=_TRACK_KEYS)
    return Track(position=r["position"].vector(), velocity=r["velocity"].vector())


_PATH_KEYS = ("t", "position", "velocity", "margin")


def _intruder(r: _Reader) -> Intruder:
    """A straight track ``{position, velocity}``, a path ``{t, position, velocity, margin}``
    (or a :class:`SampledPath` object given through the API, taken as it is)."""
    if isinstance(r.value, SampledPath):
        return r.value
    if isinstance(r.value, Mapping) and "t" in r.value:
        r.mapping(_PATH_KEYS, required=_PATH_KEYS[:3])
        margin = r["margin"].number() if "margin" in r.value else 0.0
        if margin < 0:
            r["margin"].fail(f"must be >= 0, got {margin:g}")
        try:
            return SampledPath(r["t"].value, r["position"].value, r["velocity"].value, margin)
        except (ValueError, TypeError) as e:
            r.fail(str(e))
    return _track(r)


def _vehicle(r: _Reader | None) -> Vehicle:
    if r is None:
        return Vehicle()
    r.mapping(_VEHICLE_KEYS)
    kw: dict[str, Any] = {k: r[k].number(positive=True) for k in _VEHICLE_KEYS[:3] if k in r.value}
    if "inertia" in r.value:
        kw["inertia"] = r["inertia"].vector(positive=True)
    return Vehicle(**kw)


def _input_limits(r: _Reader | None, vehicle: Vehicle) -> InputLimits:
    limits = InputLimits.default(vehicle)
    if r is None:
        return limits
    r.mapping(_LIMIT_KEYS)
    kw = {}
    for key in _LIMIT_KEYS:
        c = r.get(key)
        if c is None:
            continue
        lo, hi = c.vector(2)
        if lo > hi:
            c.fail(f"lower bound {lo} exceeds upper bound {hi}")
        if not lo <= 0 <= hi:
            c.fail(
                f"[{lo}, {hi}] must contain 0 (the planned route, zero input, must be admissible)"
            )
        kw[key] = (lo, hi)
    return replace(limits, **kw)


def _weights(r: _Reader | None) -> Weights:
    if r is None:
        return Weights()
    r.mapping(_WEIGHT_KEYS)
    return Weights(**{k: r[k].number(positive=True) for k in _WEIGHT_KEYS if k in r.value})


def _side(r: _Reader | None, maneuver: str, n_intruders: int) -> str | tuple[str | None, ...]:
    if r is None:
        return "auto"
    allowed = ("auto", *SIDES_BY_MANEUVER[maneuver])

    def one(e: _Reader) -> str:
        if not isinstance(e.value, str) or e.value not in allowed:
            e.fail(f"maneuver {maneuver} allows side {' | '.join(allowed)}; got {e.value!r}")
        return e.value

    if isinstance(r.value, str):
        return one(r)
    if not isinstance(r.value, (list, tuple)):
        r.fail(f"expected 'auto', a side name or a list of them, got {_describe(r.value)}")
    entries = r.items()
    if len(entries) != n_intruders:
        r.fail(f"needs one entry per intruder ({n_intruders}), got {len(entries)}")
    sides = (None if e.value is None else one(e) for e in entries)
    return tuple(None if s == "auto" else s for s in sides)


def _discretization(r: _Reader | None) -> dict[str, Any]:
    if r is None:
        return {}
    r.mapping(tuple(DISCRETIZATION_OPTIONS))
    readers = {
        "mesh": lambda c: c.choice(DISCRETIZATION_OPTIONS["mesh"]),
        "degree": lambda c: c.integer(2),
        "segment_duration": lambda c: c.number(positive=True),
        "keepout": lambda c: c.choice(DISCRETIZATION_OPTIONS["keepout"]),
        "samples_per_segment": lambda c: c.integer(1),
        "inputs": lambda c: c.choice(DISCRETIZATION_OPTIONS["inputs"]),
        "mesh_tolerance": lambda c: c.number(positive=True),
    }
    return {k: readers[k](r[k]) for k in r.value}


def _traffic(r: _Reader, base: Path | None) -> tuple[Track, tuple[Track, ...]]:
    """Own track and intruders from ``traffic: {file, time}`` (a DAIDALUS .daa / .xyz file)."""
    from cvxavoid.traffic import read_traffic  # here: it needs numpy, a scenario file does not

    r.mapping(_TRAFFIC_KEYS, required=("file",))
    f = r["file"]
    path = Path(f.string())
    if not path.is_absolute() and base is not None:
        path = base / path
    time = None if r.value.get("time") is None else r["time"].number()
    try:
        states = read_traffic(path).states(time)
    except ScenarioError as e:
        f.fail(e.reason)
    return traffic_tracks(states)


def traffic_tracks(states: TrafficStates) -> tuple[Track, tuple[Track, ...]]:
    """The own track and the intruders' of a traffic file's time step (its t = 0 is that time).

    Parameters
    ----------
    states : cvxavoid.traffic.TrafficStates
        From :meth:`cvxavoid.traffic.TrafficFile.states`.

    Returns
    -------
    own : Track
    intruders : tuple of Track
        In the file's order.
    """
    tracks = [Track(tuple(map(float, p)), tuple(map(float, v)))
              for p, v in zip(states.positions, states.velocities, strict=True)]
    return tracks[0], tuple(tracks[1:])


def _normalized_safety(r: _Reader, own: Track, intruders: tuple[Track, ...]) -> float:
    """``safety_distance = r_n |v_r|``: one value, so every intruder must give the same one."""
    r_n = r.number(positive=True)
    if not intruders:
        r.fail("needs an intruder (r = r_n |v_r| per intruder); with none give safety_distance")
    if not all(isinstance(t, Track) for t in intruders):
        r.fail("needs straight intruders (r = r_n |v_r|); with an intruder path give safety_distance")
    radii = [r_n * float(np.linalg.norm(own.v - t.v)) for t in intruders]
    for i, rad in enumerate(radii):
        if rad == 0.0:
            r.fail(f"intruder {i} has zero relative speed, so r = r_n |v_r| = 0")
    if max(radii) - min(radii) > 1e-9 * max(radii):
        listed = ", ".join(f"{x:.6g}" for x in radii)
        r.fail(f"r = r_n |v_r| differs between the intruders ({listed} m); the planners use one "
               f"safety distance per scenario: give safety_distance, or intruders at one "
               f"relative speed")
    return max(radii)


def _scenario_from_dict(data: Any, name: str = "", base: Path | None = None) -> Scenario:
    r = _Reader(data).mapping(_TOP_KEYS, required=("horizon",))
    for key in ("name", "description"):
        if (c := r.get(key)) is not None:
            c.string()
    vehicle = _vehicle(r.get("vehicle"))
    if (c := r.get("traffic")) is not None:
        for key in ("own", "intruders"):
            if key in r.value:
                raise ScenarioError(key, "traffic supplies the own state and the intruders: "
                                         "give one or the other")
        own, intruders = _traffic(c, base)
    else:
        for key in ("own", "intruders"):
            if key not in r.value:
                raise ScenarioError(key, "required key is missing (or give traffic: {file, time})")
        own = _track(r["own"])
        intruders = tuple(_intruder(c) for c in r["intruders"].items())
    if ("safety_distance" in r.value) == ("normalized_safety" in r.value):
        reason = ("give exactly one of safety_distance (m) and normalized_safety (r_n in s: "
                  "r = r_n |v_r|)" if "safety_distance" in r.value
                  else "required key is missing (or give normalized_safety)")
        raise ScenarioError("safety_distance", reason)
    if "safety_distance" in r.value:
        safety_distance = r["safety_distance"].number(positive=True)
    else:
        safety_distance = _normalized_safety(r["normalized_safety"], own, intruders)
    horizon = r["horizon"].number(positive=True)
    if horizon > MAX_HORIZON:
        r["horizon"].fail(horizon_too_long(horizon))
    m = r.get("maneuver")
    maneuver = "lateral" if m is None else m.choice(MANEUVERS)
    if maneuver == "lateral" and not has_heading(own):
        r["own"]["velocity"].fail(
            "zero horizontal speed: the lateral direction is undefined (use maneuver vertical/free)"
        )
    for i, intruder in enumerate(intruders):
        gap = math.dist(own.position, intruder.position_at(0.0))
        if gap < safety_distance:
            entry = r["intruders"].items()[i]
            (entry["position"] if isinstance(entry.value, Mapping) else entry).fail(
                f"already inside the safety distance at t = 0 ({gap:.6g} m < {safety_distance:g} m)"
            )
    return Scenario(
        own=own,
        intruders=intruders,
        safety_distance=safety_distance,
        horizon=horizon,
        vehicle=vehicle,
        maneuver=maneuver,
        side=_side(r.get("side"), maneuver, len(intruders)),
        input_limits=_input_limits(r.get("input_limits"), vehicle),
        weights=_weights(r.get("weights")),
        discretization=_discretization(r.get("discretization")),
        name=data.get("name") or name,
        attitude_limit=_attitude_limit(r.get("attitude_limit")),
    )


#: True while :func:`_validate` builds a Scenario from values it has just checked.
_VALIDATED: contextvars.ContextVar[bool] = contextvars.ContextVar("_VALIDATED", default=False)


def _validate(data: Any, name: str = "", base: Path | None = None) -> Scenario:
    """The one validation of every scenario: file, :meth:`Scenario.from_dict`, constructor
    and :meth:`Scenario.replace` all come here (``base``: where a ``traffic`` file is looked
    up)."""
    token = _VALIDATED.set(True)
    try:
        return _scenario_from_dict(data, name, base)
    finally:
        _VALIDATED.reset(token)


def _as_file_form(s: Scenario) -> dict[str, Any]:
    """The fields of an unvalidated Scenario in the file's plain form (values not checked).

    Every field goes under the file key of its name; the typed ones (tracks, vehicle, limits,
    weights) become mappings, tuples lists. A field left at a default of None is left out (the
    file's default), so a field added to Scenario and to the loader under the same name needs
    nothing here.
    """

    def track(t: Any) -> Any:
        return {"position": t.position, "velocity": t.velocity} if isinstance(t, Track) else t

    def listed(v: Any) -> Any:  # any iterable but a string or mapping, as a list
        ok = isinstance(v, Iterable) and not isinstance(v, (str, bytes, Mapping)) and not is_ndarray(v)
        return list(v) if ok else v

    def intruders(v: Any) -> Any:
        v = listed(v)
        return [track(t) for t in v] if isinstance(v, list) else v

    def vehicle(v: Any) -> Any:
        if not isinstance(v, Vehicle):
            return v
        return {"mass": v.mass, "gravity": v.gravity, "arm_length": v.arm_length, "inertia": v.inertia}

    def limits(v: Any) -> Any:  # None: the defaults of the given vehicle
        return {k: v.for_channel(k) for k in _LIMIT_KEYS} if isinstance(v, InputLimits) else v

    def weights(v: Any) -> Any:
        return {"deviation": v.deviation, "input": v.input} if isinstance(v, Weights) else v

    plain = {"own": track, "intruders": intruders, "vehicle": vehicle, "input_limits": limits,
             "weights": weights, "side": lambda v: v if isinstance(v, str) else listed(v)}
    data = {}
    for f in fields(s):
        value = getattr(s, f.name)
        if not (value is None and f.default is None):
            data[f.name] = plain.get(f.name, lambda v: v)(value)
    return data


def _attitude_limit(r: _Reader | None) -> float | None:
    if r is None or r.value is None:
        return None
    value = r.number(positive=True)
    if value >= math.pi / 2:
        r.fail(f"must be below pi/2 rad (the hover model needs small angles); got {value:g}")
    return value


def _floats(values: Any) -> list[float]:
    return [float(v) for v in values]


def _scenario_to_dict(s: Scenario) -> dict[str, Any]:
    v, lim, w = s.vehicle, s.input_limits, s.weights
    assert lim is not None  # filled in by Scenario.__post_init__

    return {
        "name": s.name,
        "vehicle": {
            "mass": float(v.mass),
            "gravity": float(v.gravity),
            "arm_length": float(v.arm_length),
            "inertia": _floats(v.inertia),
        },
        "own": s.own.to_dict(),
        "intruders": [t.to_dict() for t in s.intruders],
        "safety_distance": float(s.safety_distance),
        "horizon": float(s.horizon),
        "maneuver": s.maneuver,
        "side": s.side if isinstance(s.side, str) else list(s.side),
        "input_limits": {k: _floats(lim.for_channel(k)) for k in _LIMIT_KEYS},
        "weights": {"deviation": float(w.deviation), "input": float(w.input)},
        "discretization": dict(s.discretization),
        "attitude_limit": s.attitude_limit,
    }


def _bundled_dir() -> Any:
    return resources.files("cvxavoid").joinpath("scenarios")


def _bundled_files() -> dict[str, Any]:
    d = _bundled_dir()
    files = [f for f in d.iterdir() if f.is_file()] if d.is_dir() else []
    found: dict[str, Any] = {}
    for f in sorted(files, key=lambda f: f.name):
        stem, dot, ext = f.name.rpartition(".")
        if dot and f".{ext}" in _SUFFIXES:
            found.setdefault(stem, f)
    return found


def bundled_scenarios() -> list[str]:
    """Names of the scenarios shipped with the package.

    Returns
    -------
    list of str
        Sorted names (file stems), e.g. ``["blocked_end", ..., "simulation1", ...]``.
    """
    return sorted(_bundled_files())


def bundled_path(name: str) -> Path:
    """Path of a bundled scenario file.

    Parameters
    ----------
    name : str
        Scenario name as listed by :func:`bundled_scenarios`.

    Returns
    -------
    pathlib.Path

    Raises
    ------
    ScenarioError
        If there is no bundled scenario of that name.
    """
    files = _bundled_files()
    if name not in files:
        raise ScenarioError(
            _FILE, f"no bundled scenario {name!r}; available: {', '.join(sorted(files))}"
        )
    return Path(str(files[name]))


def _parse(text: str, suffix: str, where: str) -> Any:
    try:
        if suffix == ".json":
            return json.loads(text)
        return yaml.safe_load(text)
    except json.JSONDecodeError as e:
        raise ScenarioError(_FILE, f"{where}: invalid JSON: {e}") from e
    except yaml.YAMLError as e:
        raise ScenarioError(_FILE, f"{where}: invalid YAML: {_yaml_problem(e)}") from e


def _yaml_problem(e: Exception) -> str:
    """A YAML parse error in one line: what is wrong, and where (1-based line, column)."""
    mark = getattr(e, "problem_mark", None)
    problem = getattr(e, "problem", None)
    if mark is None or not problem:
        return " ".join(str(e).split())
    text = f"{problem} at line {mark.line + 1}, column {mark.column + 1}"
    context, cmark = getattr(e, "context", None), getattr(e, "context_mark", None)
    if context and cmark is not None:
        text += f" ({context} at line {cmark.line + 1}, column {cmark.column + 1})"
    return " ".join(text.split())


def load_scenario(source: str | os.PathLike[str]) -> Scenario:
    """Load and validate a scenario file or a bundled scenario.

    Parameters
    ----------
    source : str or os.PathLike
        Path to a ``.json``, ``.yaml`` or ``.yml`` file, or the name of a bundled scenario
        (see :func:`bundled_scenarios`), e.g. ``"simulation1"``.

    Returns
    -------
    Scenario
        Named after the ``name`` key of the file if given, otherwise the file stem.

    Raises
    ------
    ScenarioError
        Field ``"<file>"`` if the file cannot be found, read or parsed; otherwise the dotted
        path of the invalid field (the reason then names the file).

    Notes
    -----
    File format (SI units; only ``own``, ``intruders``, ``safety_distance`` and ``horizon``
    are required)::

        name: str                    # optional, default: file stem
        description: str             # optional, ignored
        vehicle: {mass, gravity, arm_length, inertia: [Ix, Iy, Iz]}   # default: Table 1
        own: {position: [x, y, z], velocity: [vx, vy, vz]}
        intruders: [{position: [...], velocity: [...]}, ...]          # may be empty
        safety_distance: r           # m, > 0
        horizon: T                   # s, > 0 and <= 3600 (MAX_HORIZON)
        maneuver: lateral | vertical | free                           # default lateral
        side: auto | left | right | up | down, or one entry per intruder (null = auto)
        input_limits: {lateral: [lo, hi], vertical: [lo, hi], along_track: [lo, hi]}  # N
        weights: {deviation: 10, input: 1}
        discretization: {mesh: auto|single, degree: int >= 2, segment_duration: s > 0,
                         keepout: dense|nodes, samples_per_segment: int >= 1,
                         inputs: bernstein|dense|nodes,
                         mesh_tolerance: r > 0 (1e-4)}   # cvxavoid.transcription.discretization
        attitude_limit: rad in (0, pi/2)   # optional bound on roll/pitch; default none (paper)
        normalized_safety: r_n       # s, > 0: instead of safety_distance, r = r_n |v_r| (paper)
        traffic: {file: PATH, time: s}   # instead of own and intruders: a DAIDALUS .daa/.xyz file

    ``normalized_safety`` is resolved here, to ``safety_distance = r_n |v_r|``; as the planners
    use one safety distance per scenario, every intruder must then have the same relative speed
    (one intruder always does). ``traffic`` takes the own state (the file's first aircraft) and
    the intruders present at time step ``time`` (default: the file's first), projected as
    DAIDALUS does (:mod:`cvxavoid.traffic`); a relative ``file`` is resolved against the
    scenario file's folder. The scenario's t = 0 is the file's ``time``.
    """
    path = Path(source)
    suffix = path.suffix.lower()
    if suffix in _SUFFIXES or path.is_file():
        if suffix not in _SUFFIXES:
            raise ScenarioError(_FILE, f"{path}: unsupported file type (use .json, .yaml, .yml)")
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError as e:
            raise ScenarioError(_FILE, f"{path}: no such file") from e
        except (OSError, UnicodeDecodeError) as e:
            raise ScenarioError(_FILE, f"{path}: cannot read: {e}") from e
        where, stem = str(path), path.stem
    elif isinstance(source, str) and source in _bundled_files():
        resource = _bundled_files()[source]
        text, where, stem = resource.read_text(encoding="utf-8"), f"bundled {source}", source
        suffix = "." + resource.name.rpartition(".")[2]
    elif path.is_dir():
        raise ScenarioError(_FILE, f"{path}: is a directory, not a scenario file")
    else:
        raise ScenarioError(
            _FILE,
            f"{source!s}: no such file or bundled scenario "
            f"(bundled: {', '.join(bundled_scenarios())})",
        )
    data = _parse(text, suffix, where)
    base = path.parent if path.is_file() else Path(str(_bundled_dir()))
    try:
        return _validate(data, stem, base)
    except ScenarioError as e:
        raise ScenarioError(e.field, f"{e.reason} (in {where})") from None
