"""The paper's linear hover model, eq. (1), split into decoupled deviation channels.

Each channel is a single-input chain of integrators written as ``x' = A x + B u``:

============  ===========================  ======================  =========================
channel       state                        dynamics                input
============  ===========================  ======================  =========================
along_track   [d, d', theta, theta']       d'' = g theta           U3 (N), theta'' = l U3 / Iy
lateral       [d, d', phi, phi']           d'' = -g phi            U2 (N), phi'' = l U2 / Ix
vertical      [d, d']                      d'' = u / m             U1 - m g (N)
============  ===========================  ======================  =========================

``d`` is the position deviation from the planned route along the channel's axis (along-track,
left, up). The heading channel (U4) plays no part in translation and is not modelled.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from cvxavoid.scenario import InputLimits, Vehicle, Weights

__all__ = [
    "CHANNELS",
    "CHANNEL_AXIS",
    "ATTITUDE_STATES",
    "ChannelModel",
    "channel_model",
    "characteristic_frequency",
    "slowest_decay_rate",
]

CHANNELS = ("along_track", "lateral", "vertical")
#: Index of each channel's axis in the route frame (along, left, up).
CHANNEL_AXIS = {"along_track": 0, "lateral": 1, "vertical": 2}
#: Names of the attitude states (roll, pitch) that a scenario's ``attitude_limit`` bounds.
ATTITUDE_STATES = ("phi", "theta")


@dataclass(frozen=True)
class ChannelModel:
    """One deviation channel ``x' = A x + B u`` with input bounds (SI units)."""

    name: str
    A: np.ndarray
    B: np.ndarray
    input_bounds: tuple[float, float]
    state_names: tuple[str, ...]
    input_name: str

    @property
    def n_states(self) -> int:
        """Number of states."""
        return self.A.shape[0]

    @property
    def axis(self) -> int:
        """Index of the channel's axis in the route frame (along, left, up)."""
        return CHANNEL_AXIS[self.name]

    @property
    def attitude_state(self) -> int | None:
        """Index of the channel's attitude state (roll ``phi`` / pitch ``theta``, by name:
        :data:`ATTITUDE_STATES`), or None for a channel without one (vertical)."""
        found = [k for k, name in enumerate(self.state_names) if name in ATTITUDE_STATES]
        return found[0] if found else None


def _chain(gains: list[float]) -> tuple[np.ndarray, np.ndarray]:
    n = len(gains)
    A = np.zeros((n, n))
    for k, g in enumerate(gains[:-1]):
        A[k, k + 1] = g
    B = np.zeros((n, 1))
    B[-1, 0] = gains[-1]
    return A, B


def channel_model(vehicle: Vehicle, channel: str, limits: InputLimits | None = None) -> ChannelModel:
    """Build one channel of eq. (1) from the vehicle parameters.

    Parameters
    ----------
    vehicle : Vehicle
        Mass, gravity, arm length, inertia.
    channel : {"along_track", "lateral", "vertical"}
        Which channel.
    limits : InputLimits, optional
        Input bounds; the paper's defaults for ``vehicle`` if omitted.

    Returns
    -------
    ChannelModel
    """
    if channel not in CHANNELS:
        raise ValueError(f"channel: unknown channel {channel!r}; expected one of {CHANNELS}")
    limits = limits or InputLimits.default(vehicle)
    g, arm = vehicle.gravity, vehicle.arm_length
    ix, iy, _ = vehicle.inertia
    if channel == "lateral":
        A, B = _chain([1.0, -g, 1.0, arm / ix])
        names, u = ("d", "d_dot", "phi", "phi_dot"), "U2"
    elif channel == "along_track":
        A, B = _chain([1.0, g, 1.0, arm / iy])
        names, u = ("d", "d_dot", "theta", "theta_dot"), "U3"
    else:
        A, B = _chain([1.0, 1.0 / vehicle.mass])
        names, u = ("d", "d_dot"), "U1-mg"
    return ChannelModel(channel, A, B, tuple(map(float, limits.for_channel(channel))), names, u)


def _chain_gain(model: ChannelModel) -> float:
    n = model.n_states
    gain = abs(model.B[-1, 0])
    for k in range(n - 1):
        gain *= abs(model.A[k, k + 1])
    return gain


def characteristic_frequency(model: ChannelModel, weights: Weights) -> float:
    """LQ characteristic frequency ``omega = (w_dev / w_in * k^2)^(1 / (2 n))`` (rad/s).

    For a chain of n integrators with total gain k, the optimal deviation-vs-input trade-off
    has its closed-loop poles on a circle of this radius (symmetric root locus); 1/omega is the
    time scale of the optimal maneuver (~0.14 s lateral, ~0.6 s vertical with the defaults).
    """
    k = _chain_gain(model)
    return float((weights.deviation / weights.input * k * k) ** (1.0 / (2 * model.n_states)))


def slowest_decay_rate(model: ChannelModel, weights: Weights) -> float:
    """Smallest |Re| of the stable LQ Hamiltonian eigenvalues (1/s).

    The unconstrained optimal deviation decays at least this fast away from the conflict, so it
    sets how far beyond a keep-out window the mesh must stay fine. It depends only on the model
    and the weights, so each pair's eigenvalues are computed once (every discretization asks:
    a planner's build, its copies on fresh meshes, the fleet's local pieces).
    """
    n = model.n_states
    return _decay_rate(n, tuple(model.A.ravel()), tuple(model.B.ravel()),
                       float(weights.deviation), float(weights.input))


@lru_cache(maxsize=64)
def _decay_rate(n: int, A: tuple, B: tuple, w_dev: float, w_in: float) -> float:
    A_, B_ = np.reshape(A, (n, n)), np.reshape(B, (n, -1))
    Q = np.zeros((n, n))
    Q[0, 0] = w_dev
    BRB = B_ @ B_.T / w_in
    H = np.block([[A_, -BRB], [-Q, -A_.T]])
    ev = np.linalg.eigvals(H)
    return float(np.min(np.abs(ev[ev.real < 0].real)))
