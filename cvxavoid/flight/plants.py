"""Plants the planned trajectory is flown on: the paper's linear model and a rigid-body quadrotor.

Both plants share one 12-element state layout and one input vector, so the tracking
controller, the disturbances and the simulator treat them alike:

=======  ===================================  ==========================================
index    :class:`LinearPlant` (route frame)    :class:`QuadrotorPlant` (world frame)
=======  ===================================  ==========================================
0-2      deviation from the route d (m),      position x, y, z (m)
         route axes (along, left, up)
3-5      deviation velocity d' (m/s)          velocity (m/s)
6-8      roll phi, pitch theta, yaw psi       ZYX Euler angles phi, theta, psi (rad)
         (psi relative to the heading)
9-11     phi', theta', psi' (rad/s)           body rates p, q, r (rad/s)
=======  ===================================  ==========================================

Inputs are ``U = [U1, U2, U3, U4]`` of eq. (2): total thrust (N), roll and pitch force
differences (N) and the yaw input. Moments are ``[l U2, l U3, k_yaw U4]``; ``k_yaw = 1 m``
reproduces eq. (1) (``psi'' = U4 / I_z``).

:class:`LinearPlant` is eq. (1) written in the route frame (``d_along'' = g theta``,
``d_left'' = -g phi``, ``d_up'' = (U1 - m g) / m``, ``phi'' = l U2 / I_x``, ...), i.e. the four
decoupled channels of :mod:`cvxavoid.transcription.model`, plus the wind force ``c_d w(t)``.

:class:`QuadrotorPlant` is the nonlinear rigid body: ZYX Euler angles
(``R = Rz(psi) Ry(theta) Rx(phi)``, singular only at ``|theta| = pi/2``), thrust ``U1`` along
body z, Euler's equations ``I w' = tau - w x I w``, gravity, linear aerodynamic drag
``-c_d (v - w_air)``, and the motor forces ``F = M^-1 U`` of eq. (2) clipped to
``[0, F_max]`` (the moments actually produced follow from the clipped forces). Motor layout
implied by eq. (2) with z up: 1 front (+x body), 2 right (-y), 3 back (-x), 4 left (+y).
With ``yaw = heading`` and small angles it linearizes to eq. (1) exactly (no drag) or to eq. (1)
plus velocity damping ``-c_d / m`` and a trim pitch ``atan(c_d v / m g)`` (with drag).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from cvxavoid.encounter.geometry import RouteFrame
from cvxavoid.scenario import InputLimits, Scenario, Vehicle

__all__ = [
    "N_STATES",
    "N_INPUTS",
    "DEFAULT_DRAG",
    "LINEAR_STATE_NAMES",
    "QUADROTOR_STATE_NAMES",
    "INPUT_NAMES",
    "MIXER",
    "motor_forces",
    "generalized_inputs",
    "wrap_angle",
    "LinearPlant",
    "QuadrotorPlant",
    "make_plant",
]

N_STATES = 12
N_INPUTS = 4
#: Linear aerodynamic drag coefficient of the nonlinear plant (N s / m): 0.5 N at 5 m/s.
DEFAULT_DRAG = 0.1
LINEAR_STATE_NAMES = ("d_along", "d_left", "d_up", "v_along", "v_left", "v_up",
                      "phi", "theta", "psi", "phi_dot", "theta_dot", "psi_dot")
QUADROTOR_STATE_NAMES = ("x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "p", "q", "r")
INPUT_NAMES = ("U1", "U2", "U3", "U4")

#: Eq. (2): ``U = MIXER @ F`` for the motor forces F1..F4.
MIXER = np.array([[1.0, 1.0, 1.0, 1.0],
                  [0.0, -1.0, 0.0, 1.0],
                  [-1.0, 0.0, 1.0, 0.0],
                  [-1.0, 1.0, -1.0, 1.0]])
_MIXER_INV = np.linalg.inv(MIXER)


def motor_forces(U: np.ndarray) -> np.ndarray:
    """Motor forces F1..F4 (N) that produce the inputs ``U`` (..., 4), by inverting eq. (2)."""
    return np.asarray(U, dtype=float) @ _MIXER_INV.T


def generalized_inputs(F: np.ndarray) -> np.ndarray:
    """Eq. (2): ``U = [F1+F2+F3+F4, F4-F2, F3-F1, F2+F4-F3-F1]`` for forces (..., 4)."""
    return np.asarray(F, dtype=float) @ MIXER.T


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


@dataclass(frozen=True)
class _PlantBase:
    """What both plants share: vehicle, route frame, input limits, drag and the yaw gain."""

    vehicle: Vehicle
    frame: RouteFrame
    input_limits: InputLimits
    drag: float = 0.0
    yaw_moment_coefficient: float = 1.0
    n_states: int = field(default=N_STATES, init=False)
    n_inputs: int = field(default=N_INPUTS, init=False)

    # ---------------------------------------------------------------- inputs
    @property
    def hover_thrust(self) -> float:
        """m g (N)."""
        return self.vehicle.weight

    def __post_init__(self) -> None:
        lim, w = self.input_limits, self.hover_thrust
        lo = np.array([w + lim.vertical[0], lim.lateral[0], lim.along_track[0], -np.inf])
        hi = np.array([w + lim.vertical[1], lim.lateral[1], lim.along_track[1], np.inf])
        object.__setattr__(self, "_bounds", (lo, hi))

    def input_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounds on ``U`` from the input limits (``U1 - m g`` vertical; U4 unbounded)."""
        lo, hi = self._bounds
        return lo.copy(), hi.copy()

    def saturate(self, U: np.ndarray) -> np.ndarray:
        """``U`` clipped to :meth:`input_bounds` (the in-loop input saturation)."""
        lo, hi = self._bounds
        return np.clip(U, lo, hi)

    # ---------------------------------------------------------------- linearization
    def linearize(self, t: float = 0.0, eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
        """Jacobians ``A = df/dx``, ``B = df/dU`` at the trimmed route flight.

        Central differences of :meth:`derivative` (exact for the linear plant).
        """
        x0 = self.trim_state(np.array([t]))[0]
        u0 = self.trim_input()
        A = np.empty((N_STATES, N_STATES))
        B = np.empty((N_STATES, N_INPUTS))
        for j in range(N_STATES):
            h = eps * max(1.0, abs(x0[j]))
            dx = np.zeros(N_STATES)
            dx[j] = h
            A[:, j] = (self.derivative(t, x0 + dx, u0) - self.derivative(t, x0 - dx, u0)) / (2 * h)
        for j in range(N_INPUTS):
            h = eps * max(1.0, abs(u0[j]))
            du = np.zeros(N_INPUTS)
            du[j] = h
            B[:, j] = (self.derivative(t, x0, u0 + du) - self.derivative(t, x0, u0 - du)) / (2 * h)
        return A, B

    def state_error(self, X: np.ndarray, X_ref: np.ndarray) -> np.ndarray:
        """``X - X_ref`` with the Euler-angle differences wrapped to [-pi, pi)."""
        e = np.asarray(X, dtype=float) - X_ref
        e[..., 6:9] = wrap_angle(e[..., 6:9])
        return e


@dataclass(frozen=True)
class LinearPlant(_PlantBase):
    """The paper's linear hover model, eq. (1), in route-frame deviation coordinates.

    Parameters
    ----------
    vehicle, frame, input_limits
        Vehicle parameters, the own UAV's route frame and the input limits.
    drag : float
        Only scales the wind force ``c_d w(t)`` (eq. (1) has no drag); default 0.1 N s/m.
    yaw_moment_coefficient : float
        ``psi'' = k_yaw U4 / I_z`` (m); 1 is eq. (1).
    """

    drag: float = DEFAULT_DRAG
    kind: str = field(default="linear", init=False)
    state_names: tuple[str, ...] = field(default=LINEAR_STATE_NAMES, init=False)

    def matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """``(A, B)`` of eq. (1) in this state layout (B acts on ``U - U_trim``)."""
        v = self.vehicle
        ix, iy, iz = v.inertia
        A = np.zeros((N_STATES, N_STATES))
        A[0:3, 3:6] = np.eye(3)
        A[6:9, 9:12] = np.eye(3)
        A[3, 7] = v.gravity      # d_along'' = g theta
        A[4, 6] = -v.gravity     # d_left''  = -g phi
        B = np.zeros((N_STATES, N_INPUTS))
        B[5, 0] = 1.0 / v.mass
        B[9, 1] = v.arm_length / ix
        B[10, 2] = v.arm_length / iy
        B[11, 3] = self.yaw_moment_coefficient / iz
        return A, B

    def linearize(self, t: float = 0.0, eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
        """The exact ``(A, B)`` (the model is linear)."""
        return self.matrices()

    def trim_state(self, t: np.ndarray) -> np.ndarray:
        """On the route: all deviation states zero, shape (len(t), 12)."""
        return np.zeros((len(np.atleast_1d(t)), N_STATES))

    def trim_input(self) -> np.ndarray:
        """Hover inputs ``[m g, 0, 0, 0]``."""
        return np.array([self.hover_thrust, 0.0, 0.0, 0.0])

    def derivative(self, t: float, X: np.ndarray, U: np.ndarray,
                   wind: np.ndarray | None = None) -> np.ndarray:
        """``X'`` for states (..., 12), inputs (..., 4) and the world wind velocity (..., 3)."""
        A, B = self._AB
        out = X @ A.T + (U - self.trim_input()) @ B.T
        if wind is not None and self.drag:
            wind_route = np.asarray(wind) @ self.frame.axes.T
            out[..., 3:6] += (self.drag / self.vehicle.mass) * wind_route
        return out

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "_AB", self.matrices())

    def positions(self, t: np.ndarray, X: np.ndarray) -> np.ndarray:
        """World positions (..., len(t), 3) of the states (..., len(t), 12)."""
        return self.frame.to_world(t, X[..., 0:3])

    def velocities(self, X: np.ndarray) -> np.ndarray:
        """World velocities (..., 3)."""
        return self.frame.v + X[..., 3:6] @ self.frame.axes

    def reference(self, t: np.ndarray, Z: np.ndarray,
                  u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Plant states and inputs of the plan: ``Z`` (len(t), 12) in this very layout and the
        channel inputs ``u = [U1 - m g, U2, U3, U4]`` (len(t), 4)."""
        return np.array(Z, dtype=float), u + self.trim_input()


@dataclass(frozen=True)
class QuadrotorPlant(_PlantBase):
    """Nonlinear rigid-body quadrotor in the world frame (z up).

    Parameters
    ----------
    vehicle, frame, input_limits
        Vehicle parameters, the own UAV's route frame (trim velocity and heading) and the
        input limits (applied by :meth:`saturate`, the controller's saturation).
    drag : float
        Linear drag coefficient ``c_d`` (N s/m): force ``-c_d (v - w_air)``; default 0.1.
    yaw_moment_coefficient : float
        Yaw moment ``k_yaw U4`` (m); 1 is eq. (1).
    max_motor_force : float or None
        Upper clip of each motor force (N); None: only ``F_i >= 0``.
    feedforward : bool
        Invert drag and thrust tilt in the reference (see :meth:`reference`).
    """

    drag: float = DEFAULT_DRAG
    max_motor_force: float | None = None
    feedforward: bool = True
    kind: str = field(default="nonlinear", init=False)
    state_names: tuple[str, ...] = field(default=QUADROTOR_STATE_NAMES, init=False)

    # ---------------------------------------------------------------- equilibrium
    def equilibrium(self, velocity=(0.0, 0.0, 0.0), yaw: float = 0.0,
                    position=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
        """Constant-velocity equilibrium ``(X, U)`` in still air at heading ``yaw``.

        The thrust must balance gravity and drag: ``U1 n = m g e_z + c_d v``; the Euler angles
        put the body z axis along ``n`` at the given yaw. At hover ``F_i = m g / 4``.
        """
        v = np.asarray(velocity, dtype=float)
        f = self.hover_thrust * np.array([0.0, 0.0, 1.0]) + self.drag * v
        thrust = float(np.linalg.norm(f))
        n = f / thrust
        c, s = math.cos(yaw), math.sin(yaw)
        nb = np.array([c * n[0] + s * n[1], -s * n[0] + c * n[1], n[2]])  # Rz(-yaw) n
        phi = math.asin(float(np.clip(-nb[1], -1.0, 1.0)))
        theta = math.atan2(nb[0], nb[2])
        X = np.zeros(N_STATES)
        X[0:3] = position
        X[3:6] = v
        X[6:9] = (phi, theta, yaw)
        return X, np.array([thrust, 0.0, 0.0, 0.0])

    @property
    def heading_angle(self) -> float:
        """Yaw of the route's along-track axis (rad)."""
        a = self.frame.axes[0]
        return math.atan2(a[1], a[0])

    def trim_state(self, t: np.ndarray) -> np.ndarray:
        """Equilibrium on the planned route at times ``t``, shape (len(t), 12)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        X0, _ = self.equilibrium(self.frame.v, self.heading_angle)
        X = np.tile(X0, (len(t), 1))
        X[:, 0:3] = self.frame.route(t)
        return X

    def trim_input(self) -> np.ndarray:
        """Inputs of the trimmed route flight."""
        return self.equilibrium(self.frame.v, self.heading_angle)[1]

    # ---------------------------------------------------------------- dynamics
    def applied_inputs(self, U: np.ndarray) -> np.ndarray:
        """The inputs the motors actually produce: ``F = M^-1 U`` clipped, then eq. (2)."""
        F = np.clip(motor_forces(U), 0.0, self.max_motor_force)
        return generalized_inputs(F)

    def derivative(self, t: float, X: np.ndarray, U: np.ndarray,
                   wind: np.ndarray | None = None) -> np.ndarray:
        """``X'`` for states (..., 12), commanded inputs (..., 4), wind velocity (..., 3)."""
        X = np.asarray(X, dtype=float)
        veh = self.vehicle
        Ue = self.applied_inputs(U)
        phi, theta, psi = X[..., 6], X[..., 7], X[..., 8]
        w = X[..., 9:12]
        cf, sf, ct, st = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta)
        cp, sp = np.cos(psi), np.sin(psi)
        out = np.empty(np.broadcast_shapes(X.shape, Ue.shape[:-1] + (N_STATES,)))
        out[..., 0:3] = X[..., 3:6]
        a = Ue[..., 0] / veh.mass
        out[..., 3] = a * (cp * st * cf + sp * sf)
        out[..., 4] = a * (sp * st * cf - cp * sf)
        out[..., 5] = a * (ct * cf) - veh.gravity
        if self.drag:
            rel = X[..., 3:6] if wind is None else X[..., 3:6] - wind
            out[..., 3:6] -= (self.drag / veh.mass) * rel
        p, q, r = w[..., 0], w[..., 1], w[..., 2]
        out[..., 6] = p + (sf * q + cf * r) * st / ct
        out[..., 7] = cf * q - sf * r
        out[..., 8] = (sf * q + cf * r) / ct
        ix, iy, iz = veh.inertia
        arm = veh.arm_length
        # Euler's equations I w' = tau - w x (I w), I diagonal
        out[..., 9] = (arm * Ue[..., 1] - (iz - iy) * q * r) / ix
        out[..., 10] = (arm * Ue[..., 2] - (ix - iz) * r * p) / iy
        out[..., 11] = (self.yaw_moment_coefficient * Ue[..., 3] - (iy - ix) * p * q) / iz
        return out

    def positions(self, t: np.ndarray, X: np.ndarray) -> np.ndarray:
        """World positions (..., 3)."""
        return np.asarray(X)[..., 0:3]

    def velocities(self, X: np.ndarray) -> np.ndarray:
        """World velocities (..., 3)."""
        return np.asarray(X)[..., 3:6]

    def reference(self, t: np.ndarray, Z: np.ndarray,
                  u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Plant states and inputs of the plan.

        ``Z`` (len(t), 12) is the plan in :class:`LinearPlant`'s layout (route-frame deviation,
        attitude deviations from the trim and their rates) and ``u`` the channel inputs
        ``[U1 - m g, U2, U3, U4]``. Positions and velocities are rotated into the world frame
        about the route, the attitude is the trim plus the planned angles, and the body rates
        follow from the planned Euler rates through the ZYX kinematics.

        With :attr:`feedforward` (default) the attitude and inputs also invert what eq. (1)
        leaves out, so that the planned positions are flown without feedback effort: the
        drag of the deviation velocity (``phi += -c_d d'_left / (m g)``,
        ``theta += c_d d'_along / (m g)`` and the matching rates and ``U2``, ``U3`` through
        ``d'' = -g phi``, ``theta`` likewise) and the tilt of the thrust (``U1`` is the
        projection on the body z axis of the force ``m a* + m g e_z + c_d v*`` the plan needs).
        """
        t = np.atleast_1d(np.asarray(t, dtype=float))
        Z = np.array(Z, dtype=float)
        u = np.array(u, dtype=float)
        veh = self.vehicle
        axes = self.frame.axes
        phi, theta, dphi, dtheta = Z[:, 6].copy(), Z[:, 7].copy(), Z[:, 9].copy(), Z[:, 10].copy()
        if self.feedforward and self.drag:
            c = self.drag / veh.mass
            ix, iy, _ = veh.inertia
            arm = veh.arm_length
            # d_left'' = -g phi_ff - c d_left' = -g phi  =>  phi_ff = phi - c d_left' / g
            Z[:, 6] = phi - c * Z[:, 4] / veh.gravity
            Z[:, 9] = dphi + c * phi
            u[:, 1] += (ix / arm) * c * dphi
            Z[:, 7] = theta + c * Z[:, 3] / veh.gravity
            Z[:, 10] = dtheta + c * theta
            u[:, 2] += (iy / arm) * c * dtheta
        X = self.trim_state(t)
        X[:, 0:3] += Z[:, 0:3] @ axes
        X[:, 3:6] += Z[:, 3:6] @ axes
        X[:, 6:9] += Z[:, 6:9]
        rphi, rtheta, psi = X[:, 6], X[:, 7], X[:, 8]
        de = Z[:, 9:12]
        cf, sf, ct, st = np.cos(rphi), np.sin(rphi), np.cos(rtheta), np.sin(rtheta)
        X[:, 9] = de[:, 0] - st * de[:, 2]
        X[:, 10] = cf * de[:, 1] + sf * ct * de[:, 2]
        X[:, 11] = -sf * de[:, 1] + cf * ct * de[:, 2]
        U = u + self.trim_input()
        if self.feedforward:
            g = veh.gravity
            # the planned acceleration of eq. (1), route axes
            acc = np.stack([g * theta, -g * phi, u[:, 0] / veh.mass], axis=1)
            force = (veh.mass * (acc @ axes) + np.array([0.0, 0.0, veh.weight])
                     + self.drag * X[:, 3:6])
            cp, sp = np.cos(psi), np.sin(psi)
            b3 = np.stack([cp * st * cf + sp * sf, sp * st * cf - cp * sf, ct * cf], axis=1)
            U[:, 0] = np.sum(force * b3, axis=1)
        return X, U


def make_plant(kind: str, scenario: Scenario, frame: RouteFrame,
               **options) -> LinearPlant | QuadrotorPlant:
    """``"linear"`` (eq. (1)) or ``"nonlinear"`` (rigid body) plant for ``scenario``'s own UAV."""
    if kind == "linear":
        cls = LinearPlant
    elif kind == "nonlinear":
        cls = QuadrotorPlant
    else:
        raise ValueError(f"plant: expected 'linear' or 'nonlinear', got {kind!r}")
    return cls(scenario.vehicle, frame, scenario.input_limits, **options)
