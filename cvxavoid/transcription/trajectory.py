"""The continuous-time trajectory of a solved channel: LG node values and their interpolants.

Per segment, the state is the degree-N polynomial through the N + 1 support points (the Gauss
pseudospectral state approximation) and the input is the degree-(N - 1) polynomial through
the N LG points (consistent with collocation). Everything is in SI units and independent of
the solver and of the transcription's matrices.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sp

from cvxavoid.transcription.lg import barycentric_weights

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

    @cached_property
    def _state_basis(self) -> _Basis:
        return _Basis(self.breaks, self.support_t, self.states)

    @cached_property
    def _input_basis(self) -> _Basis:
        return _Basis(self.breaks, self.collocation_t, [u[:, None] for u in self.inputs])

    def states_at(self, t: np.ndarray, state: int | None = None) -> np.ndarray:
        """State polynomial at times ``t`` (s): shape (len(t), n), or (len(t),) for one
        ``state`` index."""
        t, seg = self._segments(t)
        out = self._state_basis.evaluate(t, seg, None if state is None else [state])
        return out if state is None else out[:, 0]

    def inputs_at(self, t: np.ndarray) -> np.ndarray:
        """Input polynomial (through the LG points) at times ``t`` (s); shape (len(t),)."""
        t, seg = self._segments(t)
        return self._input_basis.evaluate(t, seg)[:, 0]

    def operator(self, t: np.ndarray, kind: str = "states") -> sp.csr_matrix:
        """Sparse interpolation matrix ``L`` with ``L @ self.node_values(kind)`` equal to
        :meth:`states_at` (``kind="states"``) or :meth:`inputs_at` (``"inputs"``) at ``t``.

        It depends only on the node times, so trajectories on one mesh can share it.
        """
        t, seg = self._segments(t)
        basis = self._state_basis if kind == "states" else self._input_basis
        return basis.operator(t, seg)

    def node_values(self, kind: str = "states") -> np.ndarray:
        """Node values stacked by segment: states (total support points, n) or inputs (total LG
        points,)."""
        return np.vstack(self.states) if kind == "states" else np.concatenate(self.inputs)

    def layout(self) -> tuple[bytes, bytes, bytes]:
        """A hashable key of the breaks and node times (equal for trajectories on one mesh)."""
        return (
            np.asarray(self.breaks, dtype=float).tobytes(),
            np.concatenate(self.support_t).tobytes(),
            np.concatenate(self.collocation_t).tobytes(),
        )

    def deviation_at(self, t: np.ndarray) -> np.ndarray:
        """Position deviation d(t) (m)."""
        return self.states_at(t, state=0)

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


class _Basis:
    """Per-segment interpolation data of one family of polynomials (states or inputs),
    grouped by node count so that evaluation is one vectorized barycentric formula per group.

    Local coordinates ``tau = 2 (t - a) / (b - a) - 1`` of the nodes and the barycentric
    weights are computed once per trajectory; evaluation is the second (true) barycentric
    formula, exact at the nodes.
    """

    def __init__(self, breaks: np.ndarray, node_t: list[np.ndarray], values: list[np.ndarray]) -> None:
        self.a = np.asarray(breaks[:-1], dtype=float)
        self.h = np.diff(np.asarray(breaks, dtype=float))
        self.count = np.array([len(x) for x in node_t])
        self.groups = {}
        for m in np.unique(self.count):
            segs = np.flatnonzero(self.count == m)
            tau = 2.0 * (np.array([node_t[s] for s in segs]) - self.a[segs, None]) / self.h[segs, None] - 1.0
            if np.abs(tau - tau[0]).max() <= 1e-13:
                tau = tau[:1]  # the usual case: the same local nodes (LG family) in every segment
            w = np.array([barycentric_weights(x) for x in tau])
            vals = np.array([values[s] for s in segs])  # (segments, m, columns)
            local = np.full(len(self.count), -1)
            local[segs] = np.arange(len(segs))
            self.groups[int(m)] = (local, tau, w, vals)
        self.columns = values[0].shape[1]

    def weights(self, t: np.ndarray, seg: np.ndarray):
        """Per node-count group: ``(m, sel, seg[sel], W)`` with ``W[i, j]`` the weight of node j
        of the segment of point ``t[sel][i]`` (rows sum to 1; exact rows at the nodes)."""
        single = len(self.groups) == 1
        for m, (local, tau, w, _) in self.groups.items():
            sel = slice(None) if single else np.flatnonzero(self.count[seg] == m)
            s = seg[sel]
            x = 2.0 * (t[sel] - self.a[s]) / self.h[s] - 1.0
            shared = len(tau) == 1
            diff = x[:, None] - (tau if shared else tau[local[s]])
            exact = diff == 0.0
            hit = None
            if exact.any():  # a time on a node reproduces that node's value
                hit = exact.any(axis=1)
                diff[exact] = 1.0
            terms = (w if shared else w[local[s]]) / diff
            if hit is not None:
                terms[hit] = exact[hit]
            den = terms @ np.ones(terms.shape[1])  # a matrix product: faster than sum(axis=1)
            yield m, sel, s, terms / den[:, None]

    def evaluate(self, t: np.ndarray, seg: np.ndarray, columns: list[int] | None = None) -> np.ndarray:
        width = self.columns if columns is None else len(columns)
        out = np.empty((len(t), width))
        for m, sel, s, W in self.weights(t, seg):
            local, vals = self.groups[m][0], self.groups[m][3]
            v = (vals if columns is None else vals[:, :, columns])[local[s]]
            if v.shape[2] == 1:
                out[sel, 0] = np.einsum("ij,ij->i", W, v[:, :, 0])
            else:
                out[sel] = np.einsum("ij,ijc->ic", W, v)
        return out

    def operator(self, t: np.ndarray, seg: np.ndarray) -> sp.csr_matrix:
        """Sparse ``L`` (len(t), total nodes): ``L @ stacked node values`` = :meth:`evaluate`."""
        offset = np.concatenate(([0], np.cumsum(self.count)[:-1]))
        rows, cols, data = [], [], []
        index = np.arange(len(t))
        for m, sel, s, W in self.weights(t, seg):
            rows.append(np.repeat(index[sel], m))
            cols.append((offset[s][:, None] + np.arange(m)[None, :]).ravel())
            data.append(W.ravel())
        ij = (np.concatenate(rows), np.concatenate(cols))
        return sp.csr_matrix((np.concatenate(data), ij), shape=(len(t), int(self.count.sum())))
