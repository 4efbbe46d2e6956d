"""Seeded disturbances of a closed-loop flight: measurement noise, wind, initial-state offset.

Everything is drawn from numpy generators seeded per run, one independent stream per
component (``SeedSequence(seed, spawn_key=(run, component))``), so run ``k`` of a Monte Carlo
study with seed ``s`` is the same whatever the number of runs or the order they are drawn in.

- Measurement noise ``v`` (the paper's Fig. 2): white Gaussian noise added to the measured
  state, one sample per controller step, held over the step (zero-order hold). Standard
  deviations per state group: :class:`StateSigma`.
- Wind: a steady wind of given speed and direction (random azimuth per run by default) plus
  gusts, an Ornstein-Uhlenbeck process per axis (first-order, Dryden-like filtered white noise:
  stationary standard deviation ``gust_sigma``, correlation time ``gust_time``), sampled
  exactly on the simulation grid and linearly interpolated between its points. It acts on the
  vehicle through the plants' drag ``-c_d (v - w)``.
- Initial-state offset: a fixed offset and/or a Gaussian one (:class:`StateSigma`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["StateSigma", "Wind", "Disturbances", "Realization", "run_rng"]

_NOISE, _WIND_DIR, _GUST, _OFFSET = range(4)


def run_rng(seed: int, run: int, component: int) -> np.random.Generator:
    """The generator of one disturbance component of one run."""
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(int(run), component)))


@dataclass(frozen=True)
class StateSigma:
    """Standard deviations by state group (the plants' 12-element layout).

    Attributes
    ----------
    position : float
        m (states 0-2).
    velocity : float
        m/s (states 3-5).
    angle : float
        rad (Euler angles, states 6-8).
    rate : float
        rad/s (states 9-11).
    """

    position: float = 0.0
    velocity: float = 0.0
    angle: float = 0.0
    rate: float = 0.0

    def __post_init__(self) -> None:
        for name in ("position", "velocity", "angle", "rate"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name}: standard deviation must be finite and >= 0, got {v!r}")

    @classmethod
    def scaled(cls, sigma: float) -> StateSigma:
        """A GPS/IMU-like mix from one number: position ``sigma`` m, velocity ``0.2 sigma``
        m/s, angles ``0.02 sigma`` rad, rates ``0.02 sigma`` rad/s (0.5 -> 0.5 m, 0.1 m/s,
        0.01 rad, 0.01 rad/s)."""
        return cls(sigma, 0.2 * sigma, 0.02 * sigma, 0.02 * sigma)

    def vector(self) -> np.ndarray:
        """Per-state standard deviations, shape (12,)."""
        return np.repeat([self.position, self.velocity, self.angle, self.rate], 3).astype(float)

    @property
    def active(self) -> bool:
        """Any non-zero deviation."""
        return bool(np.any(self.vector() > 0))


@dataclass(frozen=True)
class Wind:
    """Steady wind plus Ornstein-Uhlenbeck gusts (world frame, m/s).

    Attributes
    ----------
    speed : float
        Steady horizontal wind speed (m/s).
    direction : float or None
        Azimuth the wind blows *toward*, degrees counter-clockwise from +x; None draws it
        uniformly per run.
    gust_sigma : float or None
        Stationary standard deviation of the horizontal gusts (m/s); None: ``0.3 * speed``.
    gust_time : float
        Correlation time of the gusts (s).
    vertical_ratio : float
        Vertical gust deviation relative to the horizontal one.
    """

    speed: float = 0.0
    direction: float | None = None
    gust_sigma: float | None = None
    gust_time: float = 2.0
    vertical_ratio: float = 0.5

    def __post_init__(self) -> None:
        if not (math.isfinite(self.speed) and self.speed >= 0):
            raise ValueError(f"speed: must be finite and >= 0, got {self.speed!r}")
        gs = self.gust_sigma
        if gs is not None and not (math.isfinite(gs) and gs >= 0):
            raise ValueError(f"gust_sigma: must be finite and >= 0, got {self.gust_sigma!r}")
        if not (math.isfinite(self.gust_time) and self.gust_time > 0):
            raise ValueError(f"gust_time: must be > 0, got {self.gust_time!r}")

    @property
    def sigma(self) -> float:
        """Horizontal gust standard deviation (m/s)."""
        return 0.3 * self.speed if self.gust_sigma is None else float(self.gust_sigma)

    def sample(self, t: np.ndarray, rng_direction: np.random.Generator,
               rng_gust: np.random.Generator) -> np.ndarray:
        """Wind velocity at the (increasing) times ``t``, shape (len(t), 3)."""
        t = np.asarray(t, dtype=float)
        if self.direction is None:
            az = rng_direction.uniform(0.0, 2.0 * math.pi)
        else:
            az = math.radians(self.direction)
        out = np.zeros((len(t), 3))
        out[:, 0] = self.speed * math.cos(az)
        out[:, 1] = self.speed * math.sin(az)
        sig = self.sigma * np.array([1.0, 1.0, self.vertical_ratio])
        if np.any(sig > 0):
            xi = rng_gust.standard_normal((len(t), 3))
            a = np.exp(-np.diff(t) / self.gust_time)
            g = np.empty((len(t), 3))
            g[0] = sig * xi[0]                       # stationary start
            s = np.sqrt(1.0 - a * a)[:, None] * sig
            for k in range(1, len(t)):
                g[k] = a[k - 1] * g[k - 1] + s[k - 1] * xi[k]
            out += g
        return out


@dataclass(frozen=True)
class Realization:
    """One run's disturbances on a simulation grid ``t`` (K,).

    Attributes
    ----------
    noise : ndarray or None
        (K, 12) measurement noise, sample k held on step k.
    wind : ndarray or None
        (K, 3) wind velocity at the grid times.
    initial_offset : ndarray
        (12,) added to the planned initial state.
    """

    noise: np.ndarray | None
    wind: np.ndarray | None
    initial_offset: np.ndarray


@dataclass(frozen=True)
class Disturbances:
    """What perturbs a flight; all parts optional (the default is none).

    Attributes
    ----------
    noise : StateSigma or None
        Measurement noise standard deviations.
    wind : Wind or None
    initial_offset : tuple of 12 floats or None
        A fixed offset of the initial state from the planned one.
    initial_sigma : StateSigma or None
        A Gaussian initial offset, drawn per run.
    """

    noise: StateSigma | None = None
    wind: Wind | None = None
    initial_offset: tuple[float, ...] | None = None
    initial_sigma: StateSigma | None = None

    def __post_init__(self) -> None:
        if self.initial_offset is not None and len(self.initial_offset) != 12:
            raise ValueError("initial_offset: expected 12 values (the plants' state layout), "
                             f"got {len(self.initial_offset)}")

    @property
    def random(self) -> bool:
        """Whether any part is random (else every seed gives the same flight)."""
        w = self.wind
        wind_random = w is not None and (w.sigma > 0 or (w.direction is None and w.speed > 0))
        return bool((self.noise is not None and self.noise.active) or wind_random or
                    (self.initial_sigma is not None and self.initial_sigma.active))

    def realize(self, t: np.ndarray, seed: int = 0, run: int = 0) -> Realization:
        """Draw run ``run`` of seed ``seed`` on the grid ``t`` (K,)."""
        t = np.asarray(t, dtype=float)
        noise = None
        if self.noise is not None and self.noise.active:
            noise = run_rng(seed, run, _NOISE).standard_normal((len(t), 12)) * self.noise.vector()
        wind = None
        if self.wind is not None:
            wind = self.wind.sample(t, run_rng(seed, run, _WIND_DIR), run_rng(seed, run, _GUST))
        x0 = np.zeros(12) if self.initial_offset is None else np.asarray(self.initial_offset, float)
        if self.initial_sigma is not None and self.initial_sigma.active:
            x0 = x0 + run_rng(seed, run, _OFFSET).standard_normal(12) * self.initial_sigma.vector()
        return Realization(noise, wind, x0)
