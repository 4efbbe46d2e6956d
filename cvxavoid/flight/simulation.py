"""Flying a plan: reference signals, the LQR tracking law (13), and the integrators.

Pipeline::

    PlanResult --PlanReference--> x*(t), u*(t)  (the transcription's own interpolants)
               --TrackingController--> u = sat(u* - K(t) (y - x*)),  y = x + v   (eq. (13))
               --Simulator--> plant flown by fixed-step RK4 (the paper's) or solve_ivp

Reference signals. ``x*(t)`` is the LG state polynomial of each segment and ``u*(t)`` the input
polynomial through the segment's LG points (:class:`cvxavoid.transcription.trajectory.ChannelTrajectory`),
mapped into the plant's coordinates (:meth:`LinearPlant.reference`,
:meth:`QuadrotorPlant.reference`). At a segment break the *left* segment's polynomials are used
up to and including the break, and the integrators never step across a break (the step grid
contains every break), so the piecewise polynomials are integrated at full order.

Open loop vs closed loop (Fig. 7), measured. Collocation makes ``x*' = A x* + B u*`` hold
only at the N LG points of each segment; in between the state polynomial leaves a defect
``delta(t)`` (on Simulation I: 1.3 m/s^2 peak in the ``d''`` equation; the ``phi''`` equation
holds identically). Integrated exactly, the input polynomial therefore gives a state that
differs from the state polynomial *inside* the segments (1.83 mm at most on Simulation I), but
for a chain of integrators with N >= n the differences are iterated integrals of the Legendre
polynomial P_N, which vanish at the segment ends (Gauss quadrature + orthogonality): the exact
open loop does *not* drift on a converged mesh (2e-8 m at t = T with solve_ivp at rtol 1e-12).
What drifts is the numerical integration: RK4's truncation error on the marginally stable
chain (0.85 mm at T with dt = 5 ms, 13 mm with 10 ms) -- the paper's own explanation -- and a
transcription that does not resolve the maneuver (one global polynomial, N = 41: the open loop
leaves the plan by 2.1 m, 16x the closed loop's 0.13 m). The LQR feedback makes the error
dynamics ``e' = (A - B K) e - delta`` stable, so the closed-loop error stays of the order of
the defect filtered by the loop (2.4 mm on Simulation I) whatever the integrator.

Gains. The default weights (:func:`default_weights`) follow Bryson's rule: Q = diag of
1 / (0.1 m)^2 on position, 1 / (0.5 m/s)^2 on velocity, 1 / (0.1 rad)^2 on angles,
1 / (2 rad/s)^2 on rates; R = diag of 1 / U_max^2 from the input limits (``U1 - m g``: 5.88 N,
U2, U3: 1.18 N; U4: 0.05); S = Q. Closed-loop poles 3-45 rad/s (RK4 at 5 ms: |lambda| h
< 0.25). The finite-horizon gain solves (14) on the plant's linearization about the trimmed
route flight; ``gain="infinite"`` uses ``control.lqr``.

Saturation. The closed-loop input is clipped to the scenario's input limits in the loop
(:meth:`saturate` of the plant); the nonlinear plant also clips each motor force to >= 0.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp

from cvxavoid.flight.disturbances import Disturbances, Realization
from cvxavoid.flight.lqr import Gain, finite_horizon_lqr, infinite_horizon_lqr
from cvxavoid.flight.plants import N_INPUTS, N_STATES, LinearPlant, QuadrotorPlant, make_plant
from cvxavoid.jsonable import jsonable
from cvxavoid.result import PlanResult
from cvxavoid.scenario import Scenario
from cvxavoid.transcription.lg import interpolation_matrix
from cvxavoid.transcription.trajectory import ChannelTrajectory

__all__ = [
    "DEFAULT_DT",
    "NONLINEAR_ATTITUDE_LIMIT",
    "TrackingWeights",
    "default_weights",
    "PlanReference",
    "TrackingController",
    "SimulationResult",
    "BatchResult",
    "Simulator",
    "simulate",
    "compare_loops",
    "flight_scenario",
    "step_grid",
    "rk4",
    "min_separation_hermite",
]

#: Largest fixed RK4 step (s); steps are shortened to land on every segment break.
DEFAULT_DT = 0.005
#: Roll / pitch bound (rad) the nonlinear plant's plans are made with by default.
NONLINEAR_ATTITUDE_LIMIT = 0.3

#: Plant-state indices of each channel's states and the index of its input in U.
_CHANNEL_STATES = {0: (0, 3, 7, 10), 1: (1, 4, 6, 9), 2: (2, 5)}
_CHANNEL_INPUT = {0: 2, 1: 1, 2: 0}


# ------------------------------------------------------------------------------ weights
@dataclass(frozen=True)
class TrackingWeights:
    """LQR weights ``Q`` (12 x 12), ``R`` (4 x 4) and terminal ``S`` (12 x 12)."""

    Q: np.ndarray
    R: np.ndarray
    S: np.ndarray

    def __post_init__(self) -> None:
        for name, shape in (("Q", (N_STATES, N_STATES)), ("R", (N_INPUTS, N_INPUTS)),
                            ("S", (N_STATES, N_STATES))):
            if np.shape(getattr(self, name)) != shape:
                got = np.shape(getattr(self, name))
                raise ValueError(f"{name}: expected shape {shape}, got {got}")


def default_weights(plant: LinearPlant | QuadrotorPlant, *, position: float = 0.1,
                    velocity: float = 0.5, angle: float = 0.1, rate: float = 2.0,
                    yaw_input: float = 0.05) -> TrackingWeights:
    """Bryson's-rule weights: ``Q_ii = 1 / x_max^2``, ``R_jj = 1 / U_max^2``, ``S = Q``.

    Parameters
    ----------
    plant : LinearPlant or QuadrotorPlant
        Its input limits give ``U_max`` (the smaller side of each limit, ``U1 - m g`` for
        thrust).
    position, velocity, angle, rate : float
        Acceptable tracking errors (m, m/s, rad, rad/s).
    yaw_input : float
        ``U_max`` of U4 (the scenario has no yaw limit).
    """
    q = np.repeat([position, velocity, angle, rate], 3).astype(float) ** -2
    lim = plant.input_limits
    umax = [min(abs(v) for v in lim.vertical), min(abs(v) for v in lim.lateral),
            min(abs(v) for v in lim.along_track), yaw_input]
    Q = np.diag(q)
    return TrackingWeights(Q, np.diag(np.asarray(umax, dtype=float) ** -2), Q.copy())


# ------------------------------------------------------------------------------ reference
@dataclass(frozen=True)
class PlanReference:
    """The plan's ``x*(t)`` (plant layout of :class:`LinearPlant`) and ``u*(t)`` (channel inputs).

    Attributes
    ----------
    trajectories : dict axis -> ChannelTrajectory
        The planned channels (axis 0 along-track, 1 lateral, 2 vertical).
    horizon : float
    breaks : ndarray
        All segment breaks of all channels, including 0 and T.
    """

    trajectories: dict[int, ChannelTrajectory]
    horizon: float
    breaks: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        b = [np.array([0.0, self.horizon])] + [tr.breaks for tr in self.trajectories.values()]
        b = np.unique(np.concatenate(b))
        object.__setattr__(self, "breaks", b[(b >= 0) & (b <= self.horizon)])

    @classmethod
    def from_plan(cls, result: PlanResult) -> PlanReference:
        """The reference of an optimal plan (the planned route itself for a conflict-free one)."""
        if result.status != "optimal":
            raise ValueError(f"result: cannot fly a plan with status {result.status!r}")
        return cls(dict(result.trajectories), float(result.scenario.horizon))

    @staticmethod
    def _segments(traj: ChannelTrajectory, t: np.ndarray, left: bool) -> np.ndarray:
        side = "left" if left else "right"
        return np.clip(np.searchsorted(traj.breaks, t, side=side) - 1, 0, len(traj.states) - 1)

    def evaluate(self, t: np.ndarray, *,
                 left: bool | np.ndarray = False) -> tuple[np.ndarray, np.ndarray]:
        """``(Z, u)`` at times ``t``: states (len(t), 12) and inputs ``[U1-mg, U2, U3, U4]``.

        ``left`` (per time or for all) takes the segment ending at a break time instead of
        the one starting there (the left limit of the piecewise polynomials).
        """
        t = np.atleast_1d(np.asarray(t, dtype=float))
        left = np.broadcast_to(np.asarray(left, dtype=bool), t.shape)
        Z = np.zeros((len(t), N_STATES))
        u = np.zeros((len(t), N_INPUTS))
        for axis, traj in self.trajectories.items():
            seg = np.where(left, self._segments(traj, t, True), self._segments(traj, t, False))
            cols = list(_CHANNEL_STATES[axis])
            for s in np.unique(seg):
                sel = seg == s
                a, b = traj.breaks[s], traj.breaks[s + 1]
                tau = 2.0 * (t[sel] - a) / (b - a) - 1.0
                sup = 2.0 * (traj.support_t[s] - a) / (b - a) - 1.0
                col = 2.0 * (traj.collocation_t[s] - a) / (b - a) - 1.0
                Z[np.ix_(sel, cols)] = interpolation_matrix(sup, tau) @ traj.states[s]
                u[sel, _CHANNEL_INPUT[axis]] = interpolation_matrix(col, tau) @ traj.inputs[s]
        return Z, u


# ------------------------------------------------------------------------------ controller
@dataclass(frozen=True)
class TrackingController:
    """Eq. (13) with saturation: ``U = sat(U*(t) - K(t) (y - X*(t)))``.

    Attributes
    ----------
    plant : LinearPlant or QuadrotorPlant
    gain : Gain
    weights : TrackingWeights
    saturate : bool
        Clip the inputs to the plant's input limits (default; False only for analysis).
    """

    plant: LinearPlant | QuadrotorPlant
    gain: Gain
    weights: TrackingWeights
    saturate: bool = True

    @classmethod
    def design(cls, plant: LinearPlant | QuadrotorPlant, horizon: float, *,
               weights: TrackingWeights | None = None, kind: str = "finite",
               saturate: bool = True) -> TrackingController:
        """LQR on the plant's linearization about the trimmed route flight.

        Parameters
        ----------
        plant : LinearPlant or QuadrotorPlant
        horizon : float
            T (s): (14) is integrated from ``P(T) = S``.
        weights : TrackingWeights, optional
            Default :func:`default_weights`.
        kind : {"finite", "infinite"}
            Riccati differential equation (14) or the steady-state gain (``control.lqr``).
        saturate : bool
            In-loop input saturation.
        """
        weights = weights or default_weights(plant)
        A, B = plant.linearize()
        if kind == "finite":
            gain = finite_horizon_lqr(A, B, weights.Q, weights.R, weights.S, 0.0, horizon)
        elif kind == "infinite":
            gain = infinite_horizon_lqr(A, B, weights.Q, weights.R, 0.0, horizon)
        else:
            raise ValueError(f"kind: expected 'finite' or 'infinite', got {kind!r}")
        return cls(plant, gain, weights, saturate)

    def limit(self, U: np.ndarray) -> np.ndarray:
        """The input saturation (identity when disabled)."""
        return self.plant.saturate(U) if self.saturate else np.asarray(U, dtype=float)

    def control(self, X_meas: np.ndarray, X_ref: np.ndarray, U_ref: np.ndarray,
                K: np.ndarray) -> np.ndarray:
        """Saturated closed-loop input for measured states (R, 12) and references (12,), (4,)."""
        e = self.plant.state_error(X_meas, X_ref)
        return self.limit(U_ref - e @ K.T)


# ------------------------------------------------------------------------------ integrators
def step_grid(horizon: float, dt: float, breaks: Sequence[float] = ()) -> np.ndarray:
    """Times ``0 .. horizon`` with steps of at most ``dt`` that land on every break."""
    if not dt > 0:
        raise ValueError(f"dt: must be > 0, got {dt!r}")
    b = np.unique(np.concatenate([[0.0, horizon], np.asarray(breaks, dtype=float)]))
    b = b[(b >= 0) & (b <= horizon)]
    parts = [np.linspace(lo, hi, max(int(math.ceil((hi - lo) / dt - 1e-9)), 1) + 1)[:-1]
             for lo, hi in zip(b[:-1], b[1:], strict=False)]
    return np.concatenate(parts + [[horizon]])


def rk4(f, t: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """Classical fixed-step RK4 of ``x' = f(t, x)`` on the grid ``t``; returns (len(t), ...)."""
    x = np.array(x0, dtype=float)
    out = np.empty((len(t),) + x.shape)
    out[0] = x
    for k in range(len(t) - 1):
        h = t[k + 1] - t[k]
        k1 = f(t[k], x)
        k2 = f(t[k] + h / 2, x + h / 2 * k1)
        k3 = f(t[k] + h / 2, x + h / 2 * k2)
        k4 = f(t[k + 1], x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out[k + 1] = x
    return out


def min_separation_hermite(t: np.ndarray, p: np.ndarray, v: np.ndarray, q0: np.ndarray,
                           w: np.ndarray, refine: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time minimum distance of an own track from a straight-line intruder.

    Parameters
    ----------
    t : ndarray (K,)
        Sample times.
    p, v : ndarray (R, K, 3)
        Own positions and velocities of R runs (the cubic Hermite interpolant between samples).
    q0, w : ndarray (3,)
        Intruder position at t = 0 and velocity.
    refine : int
        Sub-samples of the two steps around each run's grid minimum.

    Returns
    -------
    dmin, tmin : ndarray (R,)
    """
    q = q0 + t[:, None] * w
    d = np.linalg.norm(p - q, axis=-1)
    j = np.argmin(d, axis=1)
    R = p.shape[0]
    best = d[np.arange(R), j]
    best_t = t[j]
    for a in (j - 1, j):
        ok = (a >= 0) & (a < len(t) - 1)
        a = np.clip(a, 0, len(t) - 2)
        h = (t[a + 1] - t[a])[:, None]
        s = np.linspace(0.0, 1.0, refine + 1)[None, :]
        h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
        h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
        idx = np.arange(R)
        pa, pb, va, vb = p[idx, a], p[idx, a + 1], v[idx, a], v[idx, a + 1]
        ts = t[a][:, None] + s * h
        ps = (h00[..., None] * pa[:, None] + (h10 * h)[..., None] * va[:, None]
              + h01[..., None] * pb[:, None] + (h11 * h)[..., None] * vb[:, None])
        ds = np.linalg.norm(ps - (q0 + ts[..., None] * w), axis=-1)
        k = np.argmin(ds, axis=1)
        cand = ds[idx, k]
        better = ok & (cand < best)
        best = np.where(better, cand, best)
        best_t = np.where(better, ts[idx, k], best_t)
    return best, best_t


# ------------------------------------------------------------------------------ results
@dataclass
class SimulationResult:
    """One simulated flight.

    Attributes
    ----------
    t : ndarray (K,)
        Output times (the integration grid).
    states : ndarray (K, 12)
        Plant states (layout of :mod:`cvxavoid.flight.plants`).
    positions, reference_positions : ndarray (K, 3)
        Flown and planned (optimal) world positions.
    inputs : ndarray (K, 4)
        ``U1..U4`` commanded at the grid times (after the in-loop saturation).
    deviation : ndarray (K,)
        ``|p(t) - p*(t)|`` (m).
    max_deviation, max_deviation_time : float
        Largest distance from the planned optimal position over the horizon (m, s).
    min_separation, min_separation_time : float
        Minimum distance from any intruder over continuous time (cubic Hermite interpolation
        of the flown track between samples; inf without intruders).
    separations : list of float
        Per intruder.
    max_attitude : float
        Largest |roll| or |pitch| flown (rad; for the nonlinear plant relative to the world).
    saturated_fraction : float
        Fraction of grid times at which some commanded input sits on (or, without saturation,
        beyond) an input limit.
    plant, integrator : str
    closed_loop : bool
    """

    t: np.ndarray
    states: np.ndarray
    positions: np.ndarray
    reference_positions: np.ndarray
    inputs: np.ndarray
    deviation: np.ndarray
    max_deviation: float
    max_deviation_time: float
    min_separation: float
    min_separation_time: float
    separations: list[float]
    max_attitude: float
    saturated_fraction: float
    plant: str
    integrator: str
    closed_loop: bool
    safety_distance: float = float("nan")

    def to_dict(self, trajectory: bool = False) -> dict:
        """JSON-friendly summary (with the sampled trajectory if asked)."""
        out = {k: getattr(self, k) for k in (
            "plant", "integrator", "closed_loop", "max_deviation", "max_deviation_time",
            "min_separation", "min_separation_time", "separations", "max_attitude",
            "saturated_fraction", "safety_distance")}
        if trajectory:
            out.update(t=self.t, position=self.positions, control=self.inputs)
        return jsonable(out)


@dataclass
class BatchResult:
    """Per-run metrics of many flights of one plan (see :class:`SimulationResult`).

    Attributes
    ----------
    max_deviation, min_separation, min_separation_time, max_attitude, saturated_fraction :
        ndarray (R,)
    seeds : tuple (seed, first run index)
    flights : list of SimulationResult or None
        The full flights when asked for (``keep=True``).
    """

    max_deviation: np.ndarray
    min_separation: np.ndarray
    min_separation_time: np.ndarray
    max_attitude: np.ndarray
    saturated_fraction: np.ndarray
    seeds: tuple[int, int]
    flights: list[SimulationResult] | None = None


# ------------------------------------------------------------------------------ simulator
class Simulator:
    """A plan, a plant and a controller, ready to fly many times.

    Parameters
    ----------
    result : PlanResult
        An optimal plan (with its scenario and route frame).
    plant : {"linear", "nonlinear"} or plant object
    controller : TrackingController, optional
        Default: :meth:`TrackingController.design` with ``weights`` and ``gain``.
    weights : TrackingWeights, optional
    gain : {"finite", "infinite"}
        Kind of LQR gain when the controller is designed here.
    dt : float
        Largest RK4 step (s).
    plant_options : dict, optional
        Keyword arguments of the plant (``drag``, ``max_motor_force``, ...).
    saturate : bool
        In-loop input saturation (default True; False only to analyse its effect).
    """

    def __init__(self, result: PlanResult, plant: str | LinearPlant | QuadrotorPlant = "linear", *,
                 controller: TrackingController | None = None,
                 weights: TrackingWeights | None = None, gain: str = "finite",
                 dt: float = DEFAULT_DT, plant_options: dict | None = None,
                 saturate: bool = True) -> None:
        self.result = result
        self.scenario: Scenario = result.scenario
        self.reference = PlanReference.from_plan(result)
        if isinstance(plant, str):
            plant = make_plant(plant, self.scenario, result.frame, **(plant_options or {}))
        self.plant = plant
        T = self.scenario.horizon
        self.controller = controller or TrackingController.design(
            plant, T, weights=weights, kind=gain, saturate=saturate)
        self.dt = float(dt)
        self.t = step_grid(T, self.dt, self.reference.breaks)
        t = self.t
        tm = 0.5 * (t[:-1] + t[1:])
        # reference at the three RK4 stage times of each step (end: left limit)
        self._ref = [self._plant_reference(t[:-1], False), self._plant_reference(tm, False),
                     self._plant_reference(t[1:], True)]
        g = self.controller.gain
        self._K = [g.K(t[:-1]), g.K(tm), g.K(t[1:])]
        self.X_ref, self.U_ref = self._plant_reference(t, np.r_[np.zeros(len(t) - 1, bool), True])
        Z, _ = self.reference.evaluate(t, left=np.r_[np.zeros(len(t) - 1, bool), True])
        self.reference_positions = result.frame.to_world(t, Z[:, 0:3])
        lo, hi = plant.input_bounds()
        #: Largest excess of the planned inputs u*(t) over the input limits at the grid times
        #: (N): the planner bounds them at the LG points only; > 0 means saturation in flight.
        self.reference_input_excess = float(np.max(np.maximum(self.U_ref - hi, lo - self.U_ref)))
        self._tracks = [(intr.p0, intr.v) for intr in self.scenario.intruders]

    def _plant_reference(self, t: np.ndarray, left) -> tuple[np.ndarray, np.ndarray]:
        Z, u = self.reference.evaluate(t, left=left)
        return self.plant.reference(t, Z, u)

    # -------------------------------------------------------------------- flying
    def run(self, runs: int = 1, *, closed_loop: bool = True,
            disturbances: Disturbances | None = None, seed: int = 0, first_run: int = 0,
            integrator: str = "rk4", keep: bool = True,
            rtol: float = 1e-8, atol: float = 1e-9,
            progress: Callable[[float], None] | None = None) -> BatchResult:
        """Fly ``runs`` flights (runs ``first_run ..`` of ``seed``) at once.

        Parameters
        ----------
        runs : int
        closed_loop : bool
            Eq. (13) (True) or the planned inputs alone (False, still saturated).
        disturbances : Disturbances, optional
        seed, first_run : int
            Run k uses the streams of (seed, first_run + k).
        integrator : {"rk4", "adaptive"}
            Fixed-step RK4 on the grid (all runs vectorized), or solve_ivp (RK45, ``rtol`` /
            ``atol``) between consecutive grid times that carry a break or a noise sample.
        keep : bool
            Keep the full flights (memory: runs x K x 12 floats).
        rtol, atol : float
            Tolerances of the adaptive integrator.
        progress : callable, optional
            Called with the fraction of the flights done, about every 2 %.
        """
        if integrator not in ("rk4", "adaptive"):
            raise ValueError(f"integrator: expected 'rk4' or 'adaptive', got {integrator!r}")
        dist = disturbances or Disturbances()
        reals = [dist.realize(self.t, seed, first_run + k) for k in range(runs)]
        X0 = self.X_ref[0] + np.stack([r.initial_offset for r in reals])
        if integrator == "rk4":
            X, U = self._rk4(X0, reals, closed_loop, progress)
        else:
            X = np.empty((runs, len(self.t), N_STATES))
            U = np.empty((runs, len(self.t), N_INPUTS))
            for k, real in enumerate(reals):
                X[k], U[k] = self._adaptive(X0[k], real, closed_loop, rtol, atol)
                if progress is not None:
                    progress((k + 1) / runs)
        return self._metrics(X, U, seed, first_run, keep, integrator, closed_loop)

    def _noise_wind(self, reals: list[Realization]):
        noise = None
        if any(r.noise is not None for r in reals):
            noise = np.stack([r.noise if r.noise is not None else np.zeros((len(self.t), N_STATES))
                              for r in reals], axis=1)  # (K, R, 12)
        wind = None
        if any(r.wind is not None for r in reals):
            wind = np.stack([r.wind if r.wind is not None else np.zeros((len(self.t), 3))
                             for r in reals], axis=1)  # (K, R, 3)
        return noise, wind

    def _rk4(self, X0: np.ndarray, reals: list[Realization], closed_loop: bool, progress=None):
        t, plant, ctl = self.t, self.plant, self.controller
        noise, wind = self._noise_wind(reals)
        R = X0.shape[0]
        X = np.empty((R, len(t), N_STATES))
        U = np.empty((R, len(t), N_INPUTS))
        x = X0.copy()
        (x0r, u0r), (xmr, umr), (x1r, u1r) = self._ref
        K0, Km, K1 = self._K
        saturate = ctl.limit

        def inp(xs, xr, ur, K, v):
            if not closed_loop:
                return np.broadcast_to(saturate(ur), (R, N_INPUTS))
            y = xs if v is None else xs + v
            return ctl.control(y, xr, ur, K)

        every = max((len(t) - 1) // 50, 1)
        for k in range(len(t) - 1):
            if progress is not None and k % every == 0 and k:
                progress(k / (len(t) - 1))
            h = t[k + 1] - t[k]
            v = None if noise is None else noise[k]
            w0 = wm = w1 = None
            if wind is not None:
                w0, w1 = wind[k], wind[k + 1]
                wm = 0.5 * (w0 + w1)
            u = inp(x, x0r[k], u0r[k], K0[k], v)
            X[:, k], U[:, k] = x, u
            k1 = plant.derivative(t[k], x, u, w0)
            xs = x + 0.5 * h * k1
            k2 = plant.derivative(t[k] + h / 2, xs, inp(xs, xmr[k], umr[k], Km[k], v), wm)
            xs = x + 0.5 * h * k2
            k3 = plant.derivative(t[k] + h / 2, xs, inp(xs, xmr[k], umr[k], Km[k], v), wm)
            xs = x + h * k3
            k4 = plant.derivative(t[k + 1], xs, inp(xs, x1r[k], u1r[k], K1[k], v), w1)
            x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        X[:, -1] = x
        v = None if noise is None else noise[-1]
        U[:, -1] = inp(x, self.X_ref[-1], self.U_ref[-1], K1[-1], v)
        if progress is not None:
            progress(1.0)
        return X, U

    def _adaptive(self, x0: np.ndarray, real: Realization, closed_loop: bool, rtol: float,
                  atol: float):
        t, plant, ctl, gain = self.t, self.plant, self.controller, self.controller.gain
        cuts = set(np.searchsorted(t, self.reference.breaks).tolist())
        if real.noise is not None:
            cuts = set(range(len(t)))
        cuts = sorted(cuts | {0, len(t) - 1})
        X = np.empty((len(t), N_STATES))
        U = np.empty((len(t), N_INPUTS))
        x = np.array(x0, dtype=float)

        def wind_at(s):
            if real.wind is None:
                return None
            return np.array([np.interp(s, t, real.wind[:, i]) for i in range(3)])

        def inp(s, xs, v, left):
            xr, ur = self._plant_reference(np.array([s]), left)
            if not closed_loop:
                return ctl.limit(ur[0])
            y = xs if v is None else xs + v
            return ctl.control(y[None], xr[0], ur[0], gain.K(s))[0]

        for a, b in zip(cuts[:-1], cuts[1:], strict=False):
            v = None if real.noise is None else real.noise[a]
            ta, tb = t[a], t[b]

            def f(s, xs, v=v, tb=tb):
                # the end of the piece belongs to the piece's segment (left limit)
                return plant.derivative(s, xs, inp(s, xs, v, s >= tb), wind_at(s))

            sol = solve_ivp(f, (ta, tb), x, method="RK45", rtol=rtol, atol=atol,
                            t_eval=t[a:b + 1], max_step=max(tb - ta, 1e-9))
            if not sol.success:  # pragma: no cover
                raise RuntimeError(f"adaptive integration failed: {sol.message}")
            X[a:b + 1] = sol.y.T
            for i in range(a, b):
                U[i] = inp(t[i], X[i], v, False)
            x = sol.y[:, -1]
        v = None if real.noise is None else real.noise[-1]
        U[-1] = inp(t[-1], X[-1], v, True)
        return X, U

    # -------------------------------------------------------------------- metrics
    def _metrics(self, X, U, seed, first_run, keep, integrator, closed_loop) -> BatchResult:
        t, plant = self.t, self.plant
        P = plant.positions(t, X)
        V = plant.velocities(X)
        dev = np.linalg.norm(P - self.reference_positions, axis=-1)
        jd = np.argmax(dev, axis=1)
        R = X.shape[0]
        max_dev = dev[np.arange(R), jd]
        seps, times = [], []
        for q0, w in self._tracks:
            d, tm = min_separation_hermite(t, P, V, q0, w)
            seps.append(d)
            times.append(tm)
        if seps:
            S, TM = np.array(seps), np.array(times)
            i = np.argmin(S, axis=0)
            min_sep, min_t = S[i, np.arange(R)], TM[i, np.arange(R)]
        else:
            min_sep, min_t = np.full(R, np.inf), np.full(R, np.nan)
        max_att = np.max(np.abs(X[..., 6:8]), axis=(1, 2))  # roll and pitch
        lo, hi = plant.input_bounds()
        # saturation: the commanded input sits on a bound
        tol = 1e-12 * np.maximum(1.0, np.abs(np.r_[lo[:3], hi[:3]]).max())
        sat = np.any((U[..., :3] <= lo[:3] + tol) | (U[..., :3] >= hi[:3] - tol), axis=-1)
        sat_frac = sat.mean(axis=1)
        flights = None
        if keep:
            flights = []
            for k in range(R):
                flights.append(SimulationResult(
                    t=t, states=X[k], positions=P[k], reference_positions=self.reference_positions,
                    inputs=U[k], deviation=dev[k], max_deviation=float(max_dev[k]),
                    max_deviation_time=float(t[jd[k]]), min_separation=float(min_sep[k]),
                    min_separation_time=float(min_t[k]),
                    separations=[float(s[k]) for s in seps], max_attitude=float(max_att[k]),
                    saturated_fraction=float(sat_frac[k]), plant=plant.kind, integrator=integrator,
                    closed_loop=closed_loop, safety_distance=self.scenario.safety_distance))
        return BatchResult(max_dev, min_sep, min_t, max_att, sat_frac, (seed, first_run), flights)

    def fly(self, *, closed_loop: bool = True, disturbances: Disturbances | None = None,
            seed: int = 0, run: int = 0, integrator: str = "rk4") -> SimulationResult:
        """One flight (run ``run`` of ``seed``)."""
        batch = self.run(1, closed_loop=closed_loop, disturbances=disturbances, seed=seed,
                         first_run=run, integrator=integrator, keep=True)
        return batch.flights[0]


# ------------------------------------------------------------------------------ convenience
def flight_scenario(scenario: Scenario, plant: str,
                    attitude_limit: float | None = NONLINEAR_ATTITUDE_LIMIT) -> Scenario:
    """The scenario to plan a flight on ``plant`` with.

    The nonlinear plant cannot fly the paper's unbounded-attitude plans (peak roll 2-10 rad on
    the bundled encounters), so for ``plant="nonlinear"`` the plan gets ``attitude_limit``
    (default 0.3 rad) unless the scenario sets its own; the linear plant flies the scenario as
    it is.
    """
    if plant == "nonlinear" and scenario.attitude_limit is None and attitude_limit is not None:
        return scenario.replace(attitude_limit=float(attitude_limit))
    return scenario


def simulate(result: PlanResult, *, plant: str = "linear", closed_loop: bool = True,
             disturbances: Disturbances | None = None, seed: int = 0, integrator: str = "rk4",
             dt: float = DEFAULT_DT, gain: str = "finite", weights: TrackingWeights | None = None,
             plant_options: dict | None = None) -> SimulationResult:
    """Fly an optimal plan once on a plant.

    Parameters
    ----------
    result : PlanResult
        From :func:`cvxavoid.api.plan` (status optimal). For the nonlinear plant plan
        with an attitude limit (:func:`flight_scenario`).
    plant : {"linear", "nonlinear"}
    closed_loop : bool
        LQR tracking (13) or the planned inputs open loop.
    disturbances : Disturbances, optional
    seed : int
    integrator : {"rk4", "adaptive"}
    dt : float
        Largest RK4 step (s).
    gain : {"finite", "infinite"}
    weights : TrackingWeights, optional
    plant_options : dict, optional

    Returns
    -------
    SimulationResult
    """
    sim = Simulator(result, plant, weights=weights, gain=gain, dt=dt, plant_options=plant_options)
    return sim.fly(closed_loop=closed_loop, disturbances=disturbances, seed=seed,
                   integrator=integrator)


def compare_loops(result: PlanResult, *, plant: str = "linear",
                  disturbances: Disturbances | None = None, seed: int = 0,
                  integrator: str = "rk4", dt: float = DEFAULT_DT, gain: str = "finite",
                  weights: TrackingWeights | None = None,
                  plant_options: dict | None = None) -> tuple[SimulationResult, SimulationResult]:
    """Open-loop and closed-loop flights of the same plan and disturbances (Fig. 7)."""
    sim = Simulator(result, plant, weights=weights, gain=gain, dt=dt, plant_options=plant_options)
    kw = {"disturbances": disturbances, "seed": seed, "integrator": integrator}
    return sim.fly(closed_loop=False, **kw), sim.fly(closed_loop=True, **kw)
