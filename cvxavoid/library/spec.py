"""What an offline trajectory library spans: its specification and the library coordinates.

Why two numbers suffice (vertical maneuver, own route horizontal, co-altitude intruder)
-------------------------------------------------------------------------------------
With the own UAV deviating only vertically by ``d(t)`` and an intruder at the own altitude on a
straight line, the squared horizontal distance of the intruder to the planned position is
``s2(t) = b^2 + |v_r|^2 (t - t_cpa)^2`` (``b`` the horizontal miss distance, ``t_cpa`` the time of
the closest approach). The keep-out ``s2(t) + d(t)^2 >= r^2`` is the one-sided bound
``d >= rho(t)`` (up) or ``d <= -rho(t)`` (down) with ``rho = sqrt(r^2 - s2)``. With the
normalized safety ``r = r_n |v_r|`` (r_n in seconds) and the normalized miss distance
``b_n = b / |v_r|``:

    rho(t) = |v_r| sqrt(w^2 - (t - t_cpa)^2),        w = sqrt(r_n^2 - b_n^2)  (s),

so the bound depends on ``|v_r|`` only through a length factor, on the geometry only through
the keep-out half-window ``w`` (seconds), and on ``t_cpa`` only through a time shift. The own
speed and heading do not enter at all (the vertical channel is decoupled from the route).
The dynamics are linear, the cost is quadratic and the boundary deviation is zero, so the
problem is homogeneous: scaling lengths by ``|v_r|`` at fixed time maps optimal trajectories onto
optimal trajectories (cost times ``|v_r|^2``) -- *as long as the input limits are inactive*.
The input limits are fixed in newtons, so for a given vehicle, weights and limits the exact
library coordinates are

- ``w`` (equivalently the paper's ``(D_n, alpha)`` through ``b_n = D_n sin(alpha)``),
- ``|v_r|`` (it scales the normalized input limits to ``[lo, hi] / |v_r|``),
- the half horizon ``H = min(t_cpa, T - t_cpa)`` while it is short: beyond ``w`` plus the
  decay of the maneuver it only adds straight route (the paper's Fig. 12 extension).

A fixed ``r`` in metres (not ``r_n |v_r|``) makes ``r_n = r / |v_r|`` an extra axis; a vertical
offset or vertical relative velocity of the intruder, or a lateral maneuver (where the angle
between the route and ``v_r`` matters), adds more. Those encounters are outside a library's
domain and are solved online. ``tests/test_library.py`` checks each claim numerically.

Symmetries used to store less: over a horizon symmetric about the closest approach the optimum
is symmetric in time about ``t_cpa`` (the paper's Theorem 1; the problem is invariant under time
reversal about ``t_cpa`` and a convex QP's optimum is unique), so only ``t >= t_cpa`` is stored;
the bound depends on ``b^2`` only, so ``alpha`` and ``-alpha`` share a trajectory.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cvxavoid.exceptions import ScenarioError
from cvxavoid.scenario import InputLimits, Scenario, Track, Vehicle, Weights

__all__ = [
    "LibrarySpec",
    "LibraryCoordinates",
    "PRESETS",
    "preset",
    "library_coordinates",
    "grid_scenario",
    "load_spec",
    "normalized_encounter",
    "random_encounter",
]

#: Field path used in errors about a spec file.
_SPEC = "spec"


@dataclass(frozen=True)
class LibrarySpec:
    """Everything that fixes a library: vehicle, limits, weights, safety, grid and sampling.

    Attributes
    ----------
    vehicle, input_limits, weights
        As in a scenario; a query for another vehicle, limits or weights is refused.
    normalized_safety : float
        r_n (s): the safety distance is ``r = r_n |v_r|``.
    speeds : tuple of float
        Grid of relative speeds ``|v_r|`` (m/s), increasing; interpolated linearly in
        ``1 / |v_r|`` (the normalized input limits are linear in it, so convex combinations
        respect them exactly).
    half_windows : tuple of float
        Grid of ``w = sqrt(r_n^2 - b_n^2)`` (s), increasing from 0 (a grazing encounter) to
        ``r_n`` (a head-on one).
    margin : float
        Each grid trajectory is solved over the half horizon ``w_i + margin`` about the closest
        approach (rounded up to a whole number of cells) and is zero (straight route) beyond.
    cell : float
        The stored trajectories are exact double-integrator trajectories with an input constant
        on cells of this duration (s), sampled at the cell ends.
    discretization : dict
        The planner's ``discretization`` options for the grid solves.
    """

    vehicle: Vehicle = field(default_factory=Vehicle)
    input_limits: InputLimits | None = None
    weights: Weights = field(default_factory=Weights)
    normalized_safety: float = 5.0
    speeds: tuple[float, ...] = (3.0, 4.0, 5.0, 6.0, 7.0, 8.0)
    half_windows: tuple[float, ...] = tuple(np.round(np.linspace(0.0, 5.0, 21), 12))
    margin: float = 2.75
    cell: float = 0.05
    discretization: Mapping[str, Any] = field(default_factory=dict)
    name: str = ""

    def __post_init__(self) -> None:
        if self.input_limits is None:
            object.__setattr__(self, "input_limits", InputLimits.default(self.vehicle))
        object.__setattr__(self, "speeds", tuple(float(s) for s in self.speeds))
        object.__setattr__(self, "half_windows", tuple(float(w) for w in self.half_windows))
        object.__setattr__(self, "discretization", dict(self.discretization))
        _check_grid("speeds", self.speeds, positive=True)
        _check_grid("half_windows", self.half_windows, positive=False)
        if self.half_windows[0] != 0.0:
            raise ScenarioError(f"{_SPEC}.half_windows", "must start at 0 (a grazing encounter)")
        if abs(self.half_windows[-1] - self.normalized_safety) > 1e-12 * self.normalized_safety:
            raise ScenarioError(
                f"{_SPEC}.half_windows", f"must end at normalized_safety ({self.normalized_safety:g})"
            )
        for key in ("normalized_safety", "margin", "cell"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ScenarioError(f"{_SPEC}.{key}", f"must be a number > 0, got {v!r}")

    # ------------------------------------------------------------------ derived
    @property
    def step(self) -> float:
        """Largest spacing of the ``half_windows`` grid (s)."""
        return float(np.max(np.diff(self.half_windows)))

    @property
    def min_half_horizon(self) -> float:
        """A query needs ``min(t_cpa, T - t_cpa) >= w + min_margin`` to be in the domain."""
        return self.margin + self.step

    def cells(self, i: int) -> int:
        """Number of cells of grid trajectory ``i`` (its half horizon / cell)."""
        return int(math.ceil((self.half_windows[i] + self.margin) / self.cell - 1e-9))

    @property
    def max_cells(self) -> int:
        """Cells of the longest grid trajectory (the array length of every stored one)."""
        return max(self.cells(i) for i in range(len(self.half_windows)))

    @property
    def points(self) -> list[tuple[int, int]]:
        """Grid points ``(speed index, half-window index)`` in build order."""
        return [(k, i) for k in range(len(self.speeds)) for i in range(len(self.half_windows))]

    def min_distance(self) -> float:
        """Smallest D_n (s) whose every conflicting angle is in the domain (head-on is the worst:
        its half horizon is D_n and its window r_n)."""
        return self.normalized_safety + self.min_half_horizon

    # ------------------------------------------------------------------ (de)serialization
    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready mapping; ``LibrarySpec.from_dict(s.to_dict()) == s``."""
        v, lim, w = self.vehicle, self.input_limits, self.weights
        return {
            "name": self.name,
            "vehicle": {"mass": v.mass, "gravity": v.gravity, "arm_length": v.arm_length,
                        "inertia": list(v.inertia)},
            "input_limits": {k: list(lim.for_channel(k)) for k in ("lateral", "vertical", "along_track")},
            "weights": {"deviation": w.deviation, "input": w.input},
            "normalized_safety": self.normalized_safety,
            "speeds": list(self.speeds),
            "half_windows": list(self.half_windows),
            "margin": self.margin,
            "cell": self.cell,
            "discretization": dict(self.discretization),
            "maneuver": "vertical",
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> LibrarySpec:
        """Build and validate a spec from a mapping (a spec file); errors name the field."""
        if not isinstance(data, Mapping):
            raise ScenarioError(_SPEC, f"expected a mapping, got {type(data).__name__}")
        allowed = ("name", "vehicle", "input_limits", "weights", "normalized_safety", "speeds",
                   "half_windows", "margin", "cell", "discretization", "maneuver")
        for key in data:
            if key not in allowed:
                raise ScenarioError(f"{_SPEC}.{key}", f"unknown key; allowed: {', '.join(allowed)}")
        if data.get("maneuver", "vertical") != "vertical":
            raise ScenarioError(f"{_SPEC}.maneuver", "a library spans vertical maneuvers only")
        # vehicle, limits, weights, discretization: validated by the scenario loader
        probe = {"own": {"position": [0, 0, 0], "velocity": [1, 0, 0]}, "intruders": [],
                 "safety_distance": 1.0, "horizon": 1.0}
        for key in ("vehicle", "input_limits", "weights", "discretization"):
            if key in data:
                probe[key] = data[key]
        try:
            sc = Scenario.from_dict(probe)
        except ScenarioError as e:
            raise ScenarioError(f"{_SPEC}.{e.field}", e.reason) from None
        kw: dict[str, Any] = {}
        for key in ("normalized_safety", "margin", "cell"):
            if key in data:
                kw[key] = _number(data[key], key)
        for key in ("speeds", "half_windows"):
            if key in data:
                vals = data[key]
                if not isinstance(vals, (list, tuple)) or len(vals) < 2:
                    raise ScenarioError(f"{_SPEC}.{key}", "expected a list of at least 2 numbers")
                kw[key] = tuple(_number(x, f"{key}[{j}]") for j, x in enumerate(vals))
        return cls(vehicle=sc.vehicle, input_limits=sc.input_limits, weights=sc.weights,
                   discretization=dict(sc.discretization), name=str(data.get("name", "")), **kw)

    def digest(self) -> str:
        """SHA-256 of the canonical JSON of the spec (what a resumed build must match)."""
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()


def _floats(a) -> tuple[float, ...]:
    return tuple(float(x) for x in a)


def _number(x: Any, key: str) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        raise ScenarioError(f"{_SPEC}.{key}", f"expected a finite number, got {x!r}")
    return float(x)


def _check_grid(key: str, vals: tuple[float, ...], positive: bool) -> None:
    arr = np.asarray(vals)
    if len(arr) < 2 or not np.all(np.isfinite(arr)):
        raise ScenarioError(f"{_SPEC}.{key}", "expected at least 2 finite numbers")
    if np.any(np.diff(arr) <= 0):
        raise ScenarioError(f"{_SPEC}.{key}", "must be strictly increasing")
    if (arr[0] <= 0) if positive else (arr[0] < 0):
        raise ScenarioError(f"{_SPEC}.{key}", "must be " + ("> 0" if positive else ">= 0"))


#: Named presets. ``simulation2``: the paper's Simulation II (Table 2 vehicle and limits,
#: vertical maneuver, r_n = 5 s), relative speeds 3-8 m/s.
PRESETS: dict[str, LibrarySpec] = {"simulation2": LibrarySpec(name="simulation2")}


def preset(name: str) -> LibrarySpec:
    """A named preset spec (:data:`PRESETS`)."""
    if name not in PRESETS:
        raise ScenarioError("--preset", f"unknown preset {name!r}; available: {', '.join(PRESETS)}")
    return PRESETS[name]


def load_spec(path: str) -> LibrarySpec:
    """Read a JSON or YAML spec file (the keys of :meth:`LibrarySpec.to_dict`)."""
    import yaml

    try:
        with open(path, encoding="utf-8") as fh:
            data = yaml.safe_load(fh)
    except FileNotFoundError:
        raise ScenarioError("SPEC", f"{path}: no such file") from None
    except (OSError, yaml.YAMLError) as e:
        raise ScenarioError("SPEC", f"{path}: cannot read: {e}") from None
    return LibrarySpec.from_dict(data)


@dataclass(frozen=True)
class LibraryCoordinates:
    """An encounter in library coordinates (one intruder, straight lines).

    ``speed`` |v_r| (m/s); ``t_cpa`` (s) and ``miss`` b (m) of the horizontal closest approach;
    ``normalized_safety`` r / |v_r| (s); ``half_window`` w (s, 0 if no
    horizontal conflict); ``dz``, ``vz``: the intruder's vertical offset and vertical relative
    velocity (0 in the library's domain); ``s2``: coefficients ``(a2, a1, a0)`` of the squared
    horizontal distance ``a2 t^2 + a1 t + a0`` (world time).
    """

    speed: float
    t_cpa: float
    miss: float
    normalized_safety: float
    half_window: float
    dz: float
    vz: float
    s2: tuple[float, float, float]


def library_coordinates(own_p, own_v, intr_p, intr_v, safety_distance: float) -> LibraryCoordinates:
    """Map one own / intruder pair (world positions at t = 0 and velocities) to library
    coordinates (:func:`cvxavoid.library.kernel.coordinates`, which the query kernel runs).
    The paper's ``(D_n, alpha)`` of an encounter are
    :func:`cvxavoid.encounter.relative.relative`'s; this adds what the library needs: the time
    and distance of the horizontal closest approach and the half-window ``w``.
    """
    from cvxavoid.library.kernel import coordinates

    speed, t_cpa, miss2, rn, w, dz, uz, a2, a1, a0 = coordinates(
        *map(float, own_p), *map(float, own_v), *map(float, intr_p), *map(float, intr_v),
        float(safety_distance))
    return LibraryCoordinates(
        speed=speed, t_cpa=t_cpa, miss=math.sqrt(miss2), normalized_safety=rn, half_window=w,
        dz=dz, vz=uz, s2=(a2, a1, a0),
    )


def grid_scenario(spec: LibrarySpec, speed: float, half_window: float, half_horizon: float,
                  side: str = "auto", own_velocity=(5.0, 0.0, 0.0)) -> Scenario:
    """The canonical encounter of a grid point: own UAV on a horizontal route at 100 m, a
    co-altitude intruder with relative speed ``speed`` whose keep-out half-window is
    ``half_window``, closest approach at ``half_horizon``, horizon ``2 half_horizon``, vertical
    maneuver, safety distance ``r_n speed``."""
    rn = spec.normalized_safety
    b = speed * math.sqrt(max(rn * rn - half_window * half_window, 0.0))
    own_p = np.array([0.0, 0.0, 100.0])
    own_v = np.asarray(own_velocity, dtype=float)
    rel_v = np.array([-speed, 0.0, 0.0])
    rel_p = np.array([speed * half_horizon, b, 0.0])
    return Scenario(
        own=Track(_floats(own_p), _floats(own_v)),
        intruders=(Track(_floats(own_p + rel_p), _floats(own_v + rel_v)),),
        safety_distance=rn * speed,
        horizon=2.0 * half_horizon,
        vehicle=spec.vehicle,
        maneuver="vertical",
        side=side,
        input_limits=spec.input_limits,
        weights=spec.weights,
        discretization=spec.discretization,
        name=f"grid v_r={speed:g} w={half_window:g}",
    )


def normalized_encounter(spec: LibrarySpec, speed: float, distance_n: float, alpha: float, *,
                         own_speed: float = 5.0, heading: float = 0.0, bearing: float = 0.0,
                         altitude: float = 50.0, horizon: float | None = None) -> Scenario:
    """A world encounter with given paper coordinates (the inverse map
    :func:`cvxavoid.encounter.relative.world_states`): relative speed ``speed`` (m/s), ``D_n =
    distance_n`` (s), signed ``alpha`` (rad); the own UAV flies horizontally at ``own_speed`` with
    ``heading`` (rad from +x), ``v_r`` points at ``heading + bearing``; co-altitude intruder at
    ``altitude``, ``r = r_n speed``, horizon symmetric about the closest approach by default."""
    from cvxavoid.encounter.relative import world_states

    own_v = np.array([own_speed * math.cos(heading), own_speed * math.sin(heading), 0.0])
    direction = heading + bearing
    v_r = speed * np.array([math.cos(direction), math.sin(direction), 0.0])
    own, intruder = world_states(distance_n, alpha, speed, direction, altitude=altitude,
                                 intruder_velocity=tuple(own_v - v_r))
    own = Track(own.position, _floats(own_v))  # exactly the requested own velocity
    if horizon is None:
        horizon = 2.0 * distance_n * math.cos(alpha)
    return Scenario(
        own=own, intruders=(intruder,), safety_distance=spec.normalized_safety * speed,
        horizon=horizon, vehicle=spec.vehicle, maneuver="vertical",
        input_limits=spec.input_limits, weights=spec.weights,
        name=f"v_r={speed:.4g} D_n={distance_n:.4g} alpha={math.degrees(alpha):.4g}deg",
    )


def random_encounter(spec: LibrarySpec, rng: np.random.Generator, *, max_distance: float = 30.0,
                     speeds: tuple[float, float] | None = None) -> Scenario:
    """A seeded random encounter inside the library's domain: relative speed uniform in the
    speed grid's range (or ``speeds``), D_n uniform in [``spec.min_distance()``,
    ``max_distance``], alpha uniform in the conflict range (17), own speed 1-10 m/s, random
    heading and bearing, horizon symmetric about the closest approach."""
    lo, hi = speeds or (spec.speeds[0], spec.speeds[-1])
    speed = float(rng.uniform(lo, hi))
    dn = float(rng.uniform(spec.min_distance(), max_distance))
    amax = math.asin(spec.normalized_safety / dn)
    alpha = float(rng.uniform(-amax, amax))
    return normalized_encounter(
        spec, speed, dn, alpha, own_speed=float(rng.uniform(1.0, 10.0)),
        heading=float(rng.uniform(0, 2 * math.pi)), bearing=float(rng.uniform(0, 2 * math.pi)))
