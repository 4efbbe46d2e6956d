"""Nondimensionalization of a channel: the transformation and its inverse in one place.

In SI units the lateral channel is badly conditioned (``l / I_x = 85``, time scale 0.14 s in a
60 s horizon). With time unit ``T_c = 1 / omega`` (the LQ characteristic time), length unit
``L`` (the safety distance) and each chain state scaled so that every link of the chain has
unit gain, the scaled model is ``x~' = A~ x~ + B~ u~`` with ``A~`` a shift matrix and
``|B~| = 1``, and the running cost ``w_dev d^2 + w_in u^2`` becomes ``w_dev L^2 (d~^2 + u~^2)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cvxavoid.scenario import Weights
from cvxavoid.transcription.model import ChannelModel, characteristic_frequency

__all__ = ["ChannelScaling", "channel_scaling"]


@dataclass(frozen=True)
class ChannelScaling:
    """Scale factors of one channel: ``x = state_scale * x~``, ``u = input_scale * u~``,
    ``t = time_scale * t~``, ``J = cost_scale * J~``."""

    time_scale: float
    state_scale: np.ndarray
    input_scale: float
    cost_scale: float
    #: weight of u~^2 relative to d~^2 in the scaled running cost (1 for a pure chain)
    input_weight: float

    # -- the forward transformation -------------------------------------------------------
    def model(self, model: ChannelModel) -> tuple[np.ndarray, np.ndarray]:
        """Scaled ``(A~, B~)``."""
        S = self.state_scale
        A = self.time_scale * model.A * S[None, :] / S[:, None]
        B = self.time_scale * model.B * self.input_scale / S[:, None]
        return A, B

    def time(self, t: np.ndarray | float) -> np.ndarray:
        """Seconds to scaled time."""
        return np.asarray(t, dtype=float) / self.time_scale

    def length(self, d: np.ndarray | float) -> np.ndarray:
        """Metres (deviation) to scaled deviation."""
        return np.asarray(d, dtype=float) / self.state_scale[0]

    def input(self, u: np.ndarray | float) -> np.ndarray:
        """Newtons to scaled input."""
        return np.asarray(u, dtype=float) / self.input_scale

    # -- the inverse ----------------------------------------------------------------------
    def unscale_time(self, t: np.ndarray | float) -> np.ndarray:
        """Scaled time to seconds."""
        return np.asarray(t, dtype=float) * self.time_scale

    def unscale_states(self, x: np.ndarray) -> np.ndarray:
        """Scaled states (..., n) to SI."""
        return np.asarray(x, dtype=float) * self.state_scale

    def unscale_input(self, u: np.ndarray) -> np.ndarray:
        """Scaled input to newtons."""
        return np.asarray(u, dtype=float) * self.input_scale

    def unscale_cost(self, j: float) -> float:
        """Scaled objective to the SI cost J."""
        return float(j) * self.cost_scale

    def unscale_costates(self, lam: np.ndarray) -> np.ndarray:
        """Scaled costates (..., n) to SI (``lambda = dJ/dx``)."""
        return np.asarray(lam, dtype=float) * self.cost_scale / self.state_scale


def channel_scaling(model: ChannelModel, weights: Weights, length: float) -> ChannelScaling:
    """Scaling of ``model`` for deviation unit ``length`` (metres).

    Parameters
    ----------
    model : ChannelModel
        A chain-of-integrators channel.
    weights : Weights
        Cost weights; they set the characteristic time.
    length : float
        Length unit, normally the safety distance.
    """
    if not length > 0:
        raise ValueError(f"length: must be positive, got {length!r}")
    omega = characteristic_frequency(model, weights)
    tc = 1.0 / omega
    n = model.n_states
    S = np.empty(n)
    S[0] = length
    for k in range(n - 1):
        S[k + 1] = S[k] / (tc * abs(model.A[k, k + 1]))
    su = S[-1] / (tc * abs(model.B[-1, 0]))
    cost_scale = weights.deviation * length**2 * tc
    input_weight = weights.input * su**2 / (weights.deviation * length**2)
    return ChannelScaling(tc, S, su, cost_scale, input_weight)
