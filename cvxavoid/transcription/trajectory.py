"""The continuous-time trajectory of a solved channel: LG node values and their interpolants.

Per segment, the state is the degree-N polynomial through the N + 1 support points (the Gauss
pseudospectral state approximation) and the input is the degree-(N - 1) polynomial through
the N LG points (consistent with collocation). Everything is in SI units and independent of
the solver and of the transcription's matrices.

What depends only on the node times (local node coordinates, barycentric weights, the
interpolation operator at a grid of times evaluated again and again, such as a result's
output samples) lives in a :class:`TrajectoryLayout`, which every trajectory unpacked on one
mesh shares (:meth:`ChannelTrajectory.from_stacked`); the node values are the trajectory's own.
A result's output samples (the deviation, the input and the world position at uniform times)
are one pass over the operators of a :class:`UniformSampling` that the layout keeps
(:meth:`TrajectoryLayout.uniform`).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, fields
from functools import cache, cached_property

import numpy as np
import scipy.sparse as sp

from cvxavoid._numba import compiled
from cvxavoid.encounter.geometry import positions_along
from cvxavoid.transcription.lg import barycentric_weights

__all__ = ["ChannelTrajectory", "TrajectoryLayout", "UniformSampling", "warm_up"]

#: An evaluation at between MEMO_MIN_TIMES and MEMO_MAX_TIMES times goes through the sparse
#: interpolation operator at those times, which is kept: evaluating the same times on the same
#: node times again (a grid of a result's methods, evaluated for every result on one mesh) is one sparse
#: matrix-vector product. The operator depends only on the times and the node times, and is
#: kept under both (never on anything else). Which way a value is computed depends only on the
#: number of times, never on what is kept, so results do not depend on the calls before.
MEMO_MIN_TIMES = 256
MEMO_MAX_TIMES = 5000
#: Operators kept in all (all are dropped when one more is needed): a bound on their memory
#: (about 0.1 MB each for 1201 times), however many meshes and results are alive.
MEMO_SIZE = 16
_KEPT: dict[tuple[bytes, bytes], sp.csr_matrix] = {}
#: The uniform samplings (:meth:`TrajectoryLayout.uniform`) kept across layouts, under the
#: node times and the sampling (a new layout on a mesh seen before, a planner's copy on a fresh
#: discretization, shares them), at most MEMO_SIZE (all dropped when one more is needed).
_UNIFORM: dict[tuple[tuple[bytes, bytes, bytes], float, int], UniformSampling] = {}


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

    @classmethod
    def from_stacked(
        cls, layout: TrajectoryLayout, states: np.ndarray, inputs: np.ndarray, terminal_state: np.ndarray
    ) -> ChannelTrajectory:
        """The trajectory on ``layout`` with node values stacked by segment: ``states`` (total
        support points, n), ``inputs`` (total LG points,). The per-segment ``states`` and
        ``inputs`` are views of them; the layout's node data is shared, not recomputed."""
        states = np.asarray(states, dtype=float)
        inputs = np.asarray(inputs, dtype=float)
        traj = cls(layout.breaks, list(layout.support_t), layout.state_nodes.split(states),
                   list(layout.collocation_t), layout.input_nodes.split(inputs), terminal_state)
        cache = traj.__dict__  # what the cached properties below would compute from the fields
        cache["_layout"] = layout
        cache["_state_basis"] = _Basis(layout.state_nodes, states)
        cache["_input_basis"] = _Basis(layout.input_nodes, inputs[:, None])
        return traj

    def __getstate__(self) -> dict:
        # the fields only: the bases and the shared layout are rebuilt on first use
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @cached_property
    def _layout(self) -> TrajectoryLayout:
        return TrajectoryLayout(self.breaks, self.support_t, self.collocation_t)

    @cached_property
    def _state_basis(self) -> _Basis:
        return _Basis(self._layout.state_nodes, np.vstack(self.states))

    @cached_property
    def _input_basis(self) -> _Basis:
        return _Basis(self._layout.input_nodes, np.concatenate(self.inputs)[:, None])

    def states_at(self, t: np.ndarray, state: int | None = None) -> np.ndarray:
        """State polynomial at times ``t`` (s): shape (len(t), n), or (len(t),) for one
        ``state`` index."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        return self._state_basis.evaluate(t, state)

    def inputs_at(self, t: np.ndarray) -> np.ndarray:
        """Input polynomial (through the LG points) at times ``t`` (s); shape (len(t),)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        return self._input_basis.evaluate(t, 0)

    def operator(self, t: np.ndarray, kind: str = "states") -> sp.csr_matrix:
        """Sparse interpolation matrix ``L`` with ``L @ self.node_values(kind)`` equal to
        :meth:`states_at` (``kind="states"``) or :meth:`inputs_at` (``"inputs"``) at ``t``.

        It depends only on the node times, so trajectories on one mesh can share it.
        """
        t = np.atleast_1d(np.asarray(t, dtype=float))
        nodes = self._layout.state_nodes if kind == "states" else self._layout.input_nodes
        return nodes.operator(t, nodes.segments(t))

    def node_values(self, kind: str = "states") -> np.ndarray:
        """Node values stacked by segment: states (total support points, n) or inputs (total LG
        points,)."""
        if kind == "states":
            return self._state_basis.values.copy()
        return self._input_basis.values[:, 0].copy()

    def layout(self) -> tuple[bytes, bytes, bytes]:
        """A hashable key of the breaks and node times (equal for trajectories on one mesh)."""
        return self._layout.key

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

    def stacked(self) -> tuple[np.ndarray, np.ndarray, int | None]:
        """The node values stacked by segment, read only: states (total support points, n) and
        inputs (total LG points,), as :meth:`node_values` gives them but without copies, and
        the segments' degree (LG points) when they all have one, else None. Views of the
        values a trajectory unpacked on its mesh holds (:meth:`from_stacked`), its degree from
        its layout; for one built from its lists, their concatenation and their lengths (no
        :class:`TrajectoryLayout` is built)."""
        held = self.__dict__
        if "_state_basis" in held and "_input_basis" in held:  # then its layout is held too
            X, U = held["_state_basis"].values.view(), held["_input_basis"].values[:, 0]
            degrees = held["_layout"].input_nodes.groups  # keyed by the node count
        else:
            X, U = np.concatenate(self.states), np.concatenate(self.inputs)
            degrees = set(map(len, self.inputs))
        X.setflags(write=False)
        U.setflags(write=False)
        return X, U, next(iter(degrees)) if len(degrees) == 1 else None


class TrajectoryLayout:
    """The breaks and node times of one mesh, and what follows from them alone.

    Built once per transcription (:meth:`cvxavoid.transcription.collocation.Transcription.
    unpack`) and shared by the trajectories unpacked on it; a trajectory built from its lists
    makes its own. Immutable: its arrays are read-only.

    Parameters
    ----------
    breaks : ndarray
        Segment break times (s).
    support_t, collocation_t : list of ndarray
        Per segment, the support times and the LG times (s).
    """

    def __init__(
        self, breaks: np.ndarray, support_t: list[np.ndarray], collocation_t: list[np.ndarray]
    ) -> None:
        self.breaks = _frozen(breaks)
        self.support_t = [_frozen(x) for x in support_t]
        self.collocation_t = [_frozen(x) for x in collocation_t]
        self.state_nodes = _Nodes(self.breaks, self.support_t)
        self.input_nodes = _Nodes(self.breaks, self.collocation_t)
        self._uniform: dict[tuple[float, int], UniformSampling] = {}  # see uniform()

    @cached_property
    def key(self) -> tuple[bytes, bytes, bytes]:
        """A hashable key of the breaks and node times."""
        return (self.breaks.tobytes(), np.concatenate(self.support_t).tobytes(),
                np.concatenate(self.collocation_t).tobytes())

    def uniform(self, horizon: float, count: int) -> UniformSampling:
        """The :class:`UniformSampling` of this layout at ``np.linspace(0, horizon, count)``,
        built on first use and kept, on the layout and in ``_UNIFORM`` for other layouts with
        the same node times (it depends only on them, ``horizon`` and ``count``)."""
        sampling = self._uniform.get((horizon, count))
        if sampling is None:
            key = (self.key, float(horizon), int(count))
            sampling = _UNIFORM.get(key)
            if sampling is None:
                sampling = UniformSampling(self, np.linspace(0.0, horizon, count))
                if len(_UNIFORM) >= MEMO_SIZE:
                    _UNIFORM.clear()
                _UNIFORM[key] = sampling
            elif sampling.layout is not self:
                sampling = sampling.on(self)
            if len(self._uniform) >= MEMO_SIZE:  # bounded like _UNIFORM (a planner asks one)
                self._uniform.clear()
            self._uniform[key[1:]] = sampling
        return sampling


class UniformSampling:
    """A trajectory's deviation (state 0) and input at fixed times, and its world positions.

    Keeps the layout's interpolation operators at ``t`` (the ones :meth:`ChannelTrajectory.
    deviation_at` and :meth:`ChannelTrajectory.inputs_at` apply at ``t``): for a trajectory on
    the layout, :meth:`world` is one pass over their rows (a Numba kernel,
    :func:`_world_loops`; the twin is :meth:`evaluate` and :func:`positions_along`, the same
    sums in the same order). Immutable (``t`` is read-only).

    Parameters
    ----------
    layout : TrajectoryLayout
        The node times.
    t : ndarray
        The sample times (s).
    """

    def __init__(self, layout: TrajectoryLayout, t: np.ndarray) -> None:
        self.layout = layout
        self.t = _frozen(t)
        self.states_operator, self.inputs_operator = (
            nodes.operator(self.t, nodes.segments(self.t))
            for nodes in (layout.state_nodes, layout.input_nodes)
        )
        # the kernel's copy of the CSR arrays, with unsigned indices: no negative-index handling
        # in its inner loop (on Simulation I's state operator, 9.5 us against 22 us with int32)
        self._rows = tuple(
            a.astype(np.uint32) if a is not L.data else a
            for L in (self.states_operator, self.inputs_operator) for a in (L.indptr, L.indices, L.data)
        )

    def on(self, layout: TrajectoryLayout) -> UniformSampling:
        """This sampling for ``layout``, a layout with the same node times (the operators are
        shared)."""
        out = copy.copy(self)
        out.layout = layout
        return out

    def evaluate(self, traj: ChannelTrajectory) -> tuple[np.ndarray, np.ndarray]:
        """``(traj.deviation_at(t), traj.inputs_at(t))``: by the kept operators for a
        trajectory on the layout (unpacked on its mesh), else by those methods."""
        if traj.__dict__.get("_layout") is not self.layout:
            return traj.deviation_at(self.t), traj.inputs_at(self.t)
        return (self.states_operator @ traj._state_basis.values[:, 0],
                self.inputs_operator @ traj._input_basis.values[:, 0])

    def world(
        self, traj: ChannelTrajectory, origin: np.ndarray, velocity: np.ndarray, direction: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """World positions ``origin + t velocity + d(t) direction`` (len(t), 3) of a
        trajectory whose deviation ``d`` is along ``direction``, and its input ``u(t)``
        (len(t),), at the times ``t``."""
        kernel = compiled(_world_loops)
        if kernel is None or traj.__dict__.get("_layout") is not self.layout:
            d, u = self.evaluate(traj)
            return positions_along(self.t, d, origin, velocity, direction), u
        s_ptr, s_idx, s_val, u_ptr, u_idx, u_val = self._rows
        return kernel(s_ptr, s_idx, s_val, np.ascontiguousarray(traj._state_basis.values),
                      u_ptr, u_idx, u_val, np.ascontiguousarray(traj._input_basis.values),
                      self.t, origin, velocity, direction)


def _world_loops(s_ptr, s_idx, s_val, states, u_ptr, u_idx, u_val, inputs, t, origin, velocity,
                 direction):  # pragma: no cover - compiled by Numba; the twin is covered
    """:meth:`UniformSampling.world` in one pass over the operators' CSR rows: per time, the
    deviation (column 0 of ``states``) and the input (column 0 of ``inputs``) as the row's
    sums in order from 0 (as scipy's CSR product sums them), then the position."""
    n = len(t)
    position = np.empty((n, 3))
    control = np.empty(n)
    for i in range(n):
        d = 0.0
        for jj in range(s_ptr[i], s_ptr[i + 1]):
            d += s_val[jj] * states[s_idx[jj], 0]
        u = 0.0
        for jj in range(u_ptr[i], u_ptr[i + 1]):
            u += u_val[jj] * inputs[u_idx[jj], 0]
        control[i] = u
        for c in range(3):
            position[i, c] = t[i] * velocity[c] + origin[c] + d * direction[c]
    return position, control


@cache  # once per process: a planner's copies (Planner._with) call it again
def warm_up() -> bool:
    """Compile (or load from Numba's cache) :func:`_world_loops` on a tiny trajectory, through
    :meth:`UniformSampling.world` (so with the argument types of every call), so that the
    first result is not charged for it. Returns whether it is compiled."""
    if compiled(_world_loops) is None:
        return False
    layout = TrajectoryLayout(np.array([0.0, 1.0]), [np.array([0.0, 0.5, 1.0])], [np.array([0.5, 1.0])])
    traj = ChannelTrajectory.from_stacked(layout, np.zeros((3, 2)), np.zeros(2), np.zeros(2))
    zero = np.zeros(3)
    layout.uniform(1.0, 3).world(traj, zero, zero, np.eye(3)[1])
    return True


def _frozen(x: np.ndarray) -> np.ndarray:
    x = np.array(x, dtype=float)
    x.setflags(write=False)
    return x


class _Nodes:
    """Node times of one family of polynomials (states or inputs) on one mesh, grouped by node
    count so that evaluation is one vectorized barycentric formula per group.

    Local coordinates ``tau = 2 (t - a) / (b - a) - 1`` of the nodes and the barycentric
    weights are computed once; evaluation is the second (true) barycentric formula, exact at
    the nodes. The interpolation operator at a grid of times evaluated again is kept (at most
    ``MEMO_SIZE`` in all, see ``MEMO_MIN_TIMES``), keyed by the node times and the times.
    """

    def __init__(self, breaks: np.ndarray, node_t: list[np.ndarray]) -> None:
        self.breaks = breaks
        self.a = np.asarray(breaks[:-1], dtype=float)
        self.h = np.diff(np.asarray(breaks, dtype=float))
        self.count = np.array([len(x) for x in node_t])
        self.offset = np.concatenate(([0], np.cumsum(self.count)[:-1]))
        self.size = int(self.count.sum())
        self.groups = {}
        self._shape = (len(self.count), int(self.count.max(initial=0)))  # split's, one node count
        for m in np.unique(self.count):
            segs = np.flatnonzero(self.count == m)
            tau = 2.0 * (np.array([node_t[s] for s in segs]) - self.a[segs, None]) / self.h[segs, None] - 1.0
            if np.abs(tau - tau[0]).max() <= 1e-13:
                tau = tau[:1]  # the usual case: the same local nodes (LG family) in every segment
            w = np.array([barycentric_weights(x) for x in tau])
            local = np.full(len(self.count), -1)
            local[segs] = np.arange(len(segs))
            self.groups[int(m)] = (local, tau, w)
        # what the operators depend on: the breaks, the node counts and the node times
        self.key = b"".join((np.asarray(breaks, dtype=float).tobytes(), self.count.tobytes(),
                             np.concatenate(node_t).tobytes()))

    def segments(self, t: np.ndarray) -> np.ndarray:
        """The segment of each time (the later one at a break; the first / last outside)."""
        return np.clip(np.searchsorted(self.breaks, t, side="right") - 1, 0, len(self.count) - 1)

    def split(self, stacked: np.ndarray) -> list[np.ndarray]:
        """Per-segment views of values stacked by segment."""
        if len(self.groups) == 1:
            return list(stacked.reshape(self._shape + stacked.shape[1:]))
        return np.split(stacked, self.offset[1:])

    def weights(self, t: np.ndarray, seg: np.ndarray):
        """Per node-count group: ``(m, sel, seg[sel], W)`` with ``W[i, j]`` the weight of node j
        of the segment of point ``t[sel][i]`` (rows sum to 1; exact rows at the nodes)."""
        single = len(self.groups) == 1
        for m, (local, tau, w) in self.groups.items():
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

    def operator(self, t: np.ndarray, seg: np.ndarray) -> sp.csr_matrix:
        """Sparse ``L`` (len(t), total nodes): ``L @ stacked node values`` = the polynomials at
        ``t`` (``seg``: the segment of each time). Built row by row in CSR form, each row's
        nodes in order."""
        indptr = np.concatenate(([0], np.cumsum(self.count[seg])))
        data, indices = np.empty(indptr[-1]), np.empty(indptr[-1], dtype=np.int64)
        for m, sel, s, W in self.weights(t, seg):
            at = (indptr[:-1][sel][:, None] + np.arange(m)[None, :]).ravel()
            data[at] = W.ravel()
            indices[at] = (self.offset[s][:, None] + np.arange(m)[None, :]).ravel()
        return sp.csr_matrix((data, indices, indptr), shape=(len(t), self.size))

    def kept_operator(self, t: np.ndarray) -> sp.csr_matrix | None:
        """The operator at ``t`` (kept, or built and kept) if ``t`` has between
        ``MEMO_MIN_TIMES`` and ``MEMO_MAX_TIMES`` times, else None."""
        if not MEMO_MIN_TIMES <= len(t) <= MEMO_MAX_TIMES:
            return None
        key = (self.key, t.tobytes())
        L = _KEPT.get(key)
        if L is None:
            L = self.operator(t, self.segments(t))
            if len(_KEPT) >= MEMO_SIZE:
                _KEPT.clear()
            _KEPT[key] = L
        return L


class _Basis:
    """The polynomials of one family (:class:`_Nodes`) with node ``values`` stacked by segment,
    shape (total nodes, columns)."""

    def __init__(self, nodes: _Nodes, values: np.ndarray) -> None:
        self.nodes = nodes
        self.values = values
        self.columns = values.shape[1]

    @cached_property
    def _grouped(self) -> dict[int, np.ndarray]:
        """Per node-count group, the values of its segments, shape (segments, m, columns)."""
        nodes = self.nodes
        if len(nodes.groups) == 1:  # every segment: a view
            return {m: self.values.reshape(len(nodes.count), m, self.columns) for m in nodes.groups}
        out = {}
        for m, (local, _, _) in nodes.groups.items():
            segs = np.flatnonzero(local >= 0)
            out[m] = self.values[nodes.offset[segs][:, None] + np.arange(m)[None, :]]
        return out

    def evaluate(self, t: np.ndarray, column: int | None = None) -> np.ndarray:
        """The polynomials at times ``t``: all columns (len(t), columns), or one ``column``
        (len(t),)."""
        L = self.nodes.kept_operator(t)
        if L is not None:
            return L @ (self.values if column is None else self.values[:, column])
        out = np.empty((len(t), self.columns) if column is None else len(t))
        for m, sel, s, W in self.nodes.weights(t, self.nodes.segments(t)):
            local = self.nodes.groups[m][0]
            if column is None:
                out[sel] = np.einsum("ij,ijc->ic", W, self._grouped[m][local[s]])
            else:
                out[sel] = np.einsum("ij,ij->i", W, self._grouped[m][:, :, column][local[s]])
        return out
