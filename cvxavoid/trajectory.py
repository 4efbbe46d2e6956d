"""The continuous-time trajectory of a solved channel: LG node values and their interpolants.

Per segment, the state is the degree-N polynomial through the N + 1 support points (the Gauss
pseudospectral state approximation) and the input is the degree-(N - 1) polynomial through
the N LG points (consistent with collocation). Everything is in SI units and independent of
the solver and of the transcription's matrices.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cvxavoid.lg import interpolation_matrix

__all__ = ["ChannelTrajectory"]


@dataclass(frozen=True)
class ChannelTrajectory:
    """Node values of a solved channel in SI units.

    Attributes
    ----------
    breaks : ndarray
        Segment break times (s).
    support_t : list of ndarray
        Per segment, the N + 1 support times (s).
    states : list of ndarray
        Per segment, states at the support points, shape (N + 1, n).
    collocation_t : list of ndarray
        Per segment, the N LG times (s).
    inputs : list of ndarray
        Per segment, inputs at the LG times, shape (N,).
    terminal_state : ndarray
        ``X_f`` of the last segment, by quadrature.
    """

    breaks: np.ndarray
    support_t: list[np.ndarray]
    states: list[np.ndarray]
    collocation_t: list[np.ndarray]
    inputs: list[np.ndarray]
    terminal_state: np.ndarray

    def _segments(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        seg = np.clip(np.searchsorted(self.breaks, t, side="right") - 1, 0, len(self.states) - 1)
        return t, seg

    def _tau(self, s: int, t: np.ndarray) -> np.ndarray:
        a, b = self.breaks[s], self.breaks[s + 1]
        return 2.0 * (t - a) / (b - a) - 1.0

    def _support_tau(self, s: int, times: np.ndarray) -> np.ndarray:
        return self._tau(s, times)

    def states_at(self, t: np.ndarray) -> np.ndarray:
        """State polynomial at times ``t`` (s); shape (len(t), n)."""
        t, seg = self._segments(t)
        out = np.empty((len(t), self.states[0].shape[1]))
        for s in np.unique(seg):
            sel = seg == s
            L = interpolation_matrix(self._support_tau(s, self.support_t[s]), self._tau(s, t[sel]))
            out[sel] = L @ self.states[s]
        return out

    def inputs_at(self, t: np.ndarray) -> np.ndarray:
        """Input polynomial (through the LG points) at times ``t`` (s); shape (len(t),)."""
        t, seg = self._segments(t)
        out = np.empty(len(t))
        for s in np.unique(seg):
            sel = seg == s
            L = interpolation_matrix(self._support_tau(s, self.collocation_t[s]), self._tau(s, t[sel]))
            out[sel] = L @ self.inputs[s]
        return out

    def deviation_at(self, t: np.ndarray) -> np.ndarray:
        """Position deviation d(t) (m)."""
        return self.states_at(t)[:, 0]

    @classmethod
    def zero(cls, horizon: float, n_states: int) -> ChannelTrajectory:
        """The planned route itself: all deviation states and inputs zero."""
        tau = np.array([-1.0, -0.5, 0.5])
        t = (tau + 1) * horizon / 2
        return cls(
            np.array([0.0, horizon]),
            [t],
            [np.zeros((3, n_states))],
            [t[1:]],
            [np.zeros(2)],
            np.zeros(n_states),
        )
