"""Multi-interval Gauss pseudospectral transcription of one LTI channel.

For segment ``s = [t_a, t_b]`` with N LG points and scaled length ``h``, the unknowns are the
states ``X_0..X_N`` at the support points (``tau_0 = -1`` and the LG roots) and the inputs
``U_1..U_N`` at the LG roots. The equations are

- collocation:  ``D X = h/2 (A X_k + B U_k)`` at the N LG roots  (N x (N + 1) matrix D);
- quadrature:   ``X_0^(s+1) = X_0^s + h/2 sum_k w_k (A X_k + B U_k)`` (continuity; for the last
  segment this is the terminal state, which is not a node of the polynomial);
- the initial state ``X_0^0 = x0`` and the terminal state ``X_f = xf``.

The running cost ``1/2 (d^2 + rho_u u^2)`` is integrated by the Gauss rule of each segment.
All matrices are in *scaled* units (see :mod:`cvxavoid.transcription.scaling`); times passed in are seconds.
Rows of long segments are divided by ``h/2`` so that every row is O(1).
"""

from __future__ import annotations

from functools import cached_property

import numpy as np
import scipy.sparse as sp

from cvxavoid.transcription.lg import (
    bernstein_matrix,
    differentiation_matrix,
    interpolation_matrix,
    lg_nodes,
    support_points,
)
from cvxavoid.transcription.mesh import Mesh
from cvxavoid.transcription.model import ChannelModel
from cvxavoid.transcription.scaling import ChannelScaling
from cvxavoid.transcription.trajectory import ChannelTrajectory, TrajectoryLayout

__all__ = ["Transcription"]


class Transcription:
    """Sparse LG transcription of ``model`` on ``mesh``.

    Parameters
    ----------
    model : ChannelModel
        The channel (SI).
    mesh : Mesh
        Segments in seconds.
    scaling : ChannelScaling
        Nondimensionalization; all matrices below act on the scaled variable vector ``z``.
    x0, xf : ndarray, optional
        Initial and terminal states (SI); zero (equilibrium on the route) by default.

    Notes
    -----
    Layout of ``z``: per segment, the (N + 1) x n state block (node-major) followed by the N
    inputs.
    """

    def __init__(
        self,
        model: ChannelModel,
        mesh: Mesh,
        scaling: ChannelScaling,
        x0: np.ndarray | None = None,
        xf: np.ndarray | None = None,
    ) -> None:
        self.model, self.mesh, self.scaling = model, mesh, scaling
        self.n = model.n_states
        self.A, self.B = scaling.model(model)
        self.h = scaling.time(np.diff(mesh.breaks))
        n = self.n
        self.x_offset, self.u_offset = [], []
        off = 0
        for N in mesh.degrees:
            self.x_offset.append(off)
            off += (N + 1) * n
            self.u_offset.append(off)
            off += N
        self.n_vars = off
        zero = np.zeros(n)
        self.x0 = zero if x0 is None else np.asarray(x0, float) / scaling.state_scale
        self.xf = zero if xf is None else np.asarray(xf, float) / scaling.state_scale
        self._build_equalities()

    # ------------------------------------------------------------------ equations
    def _build_equalities(self) -> None:
        n, A, B = self.n, np.asarray(self.A, float), np.asarray(self.B, float).reshape(self.n, -1)
        rhs = []
        n_seg = self.mesh.n_segments
        coo_r, coo_c, coo_v = [], [], []
        eye = np.eye(n)

        def put(mat: np.ndarray, r0: int, c0: int) -> None:
            # dense blocks are small (N n x (N + 1) n); their zeros are not stored
            r, c = np.nonzero(mat)
            coo_r.append(r + r0)
            coo_c.append(c + c0)
            coo_v.append(mat[r, c])

        # initial state
        put(eye, 0, self.x_offset[0])
        rhs.append(self.x0)
        rows = n
        self.defect_rows, self.quad_rows = [], []
        blocks: dict[int, tuple[np.ndarray, ...]] = {}
        for s, N in enumerate(self.mesh.degrees):
            if N not in blocks:  # the per-degree Kronecker products, once
                D = differentiation_matrix(N)
                _, w = lg_nodes(N)
                E = np.hstack([np.zeros((N, 1)), np.eye(N)])  # picks nodes 1..N
                w0 = np.concatenate(([0.0], w))[None, :]
                blocks[N] = (np.kron(D, eye), np.kron(E, A), np.kron(np.eye(N), B),
                             np.kron(w0, A), np.kron(w[None, :], B))
            KD, KA, KB, QA, QB = blocks[N]
            half = self.h[s] / 2
            scale = 1.0 / max(1.0, half)
            xo, uo = self.x_offset[s], self.u_offset[s]
            # collocation defects
            put(scale * (KD - half * KA), rows, xo)
            put(-scale * half * KB, rows, uo)
            self.defect_rows.append((rows, scale))
            rhs.append(np.zeros(N * n))
            rows += N * n
            # quadrature: next X_0 (or xf) = X_0 + half * sum_k w_k f_k
            put(scale * eye, rows, xo)  # + X_0 ...
            put(scale * half * QA, rows, xo)
            put(scale * half * QB, rows, uo)
            if s + 1 < n_seg:
                put(-scale * eye, rows, self.x_offset[s + 1])
                rhs.append(np.zeros(n))
            else:
                rhs.append(scale * self.xf)
            self.quad_rows.append((rows, scale))
            rows += n
        r = np.concatenate(coo_r)
        c = np.concatenate(coo_c)
        v = np.concatenate(coo_v)
        self.A_eq = sp.csr_matrix((v, (r, c)), shape=(rows, self.n_vars))
        self.b_eq = np.concatenate(rhs)

    def cost_matrix(self) -> sp.csr_matrix:
        """Diagonal P with ``J~ = 1/2 z' P z`` (Gauss quadrature of the running cost)."""
        diag = np.zeros(self.n_vars)
        for s, N in enumerate(self.mesh.degrees):
            _, w = lg_nodes(N)
            half = self.h[s] / 2
            xo, uo = self.x_offset[s], self.u_offset[s]
            diag[xo + self.n * np.arange(1, N + 1)] = half * w
            diag[uo : uo + N] = half * w * self.scaling.input_weight
        return sp.diags(diag).tocsr()

    def input_selector(self) -> sp.csr_matrix:
        """Sparse matrix picking every input from ``z``."""
        idx = np.concatenate(
            [np.arange(uo, uo + N) for uo, N in zip(self.u_offset, self.mesh.degrees, strict=False)]
        )
        return sp.csr_matrix((np.ones(len(idx)), (np.arange(len(idx)), idx)), shape=(len(idx), self.n_vars))

    def input_rows(self, per_segment: int) -> sp.csr_matrix:
        """Rows mapping ``z`` to the input polynomial (through the LG points) at ``per_segment``
        + 1 uniform points of every segment, ends included (scaled)."""
        r, c, v, row = [], [], [], 0
        for s, N in enumerate(self.mesh.degrees):
            tau_lg, _ = lg_nodes(N)
            L = interpolation_matrix(tau_lg, np.linspace(-1.0, 1.0, per_segment + 1))
            k = L.shape[0]
            r.append(np.repeat(np.arange(row, row + k), N))
            c.append(np.tile(self.u_offset[s] + np.arange(N), k))
            v.append(L.ravel())
            row += k
        return sp.csr_matrix((np.concatenate(v), (np.concatenate(r), np.concatenate(c))),
                             shape=(row, self.n_vars))

    def bernstein_rows(self, pieces: int, state: int | None = None) -> sp.csr_matrix:
        """Rows mapping ``z`` to the Bernstein coefficients (:func:`~cvxavoid.transcription.lg.
        bernstein_matrix`) of the input polynomial (``state=None``) or of the polynomial of one
        state on ``pieces`` equal sub-intervals of every segment (scaled): bounds on them bound
        the polynomial at every time, and they are linear in the node values."""
        r, c, v, row = [], [], [], 0
        for s, N in enumerate(self.mesh.degrees):
            if state is None:
                C = bernstein_matrix(lg_nodes(N)[0], pieces)
                cols = self.u_offset[s] + np.arange(N)
            else:
                C = bernstein_matrix(support_points(N), pieces)
                cols = self.x_offset[s] + self.n * np.arange(N + 1) + state
            k = C.shape[0]
            r.append(np.repeat(np.arange(row, row + k), len(cols)))
            c.append(np.tile(cols, k))
            v.append(C.ravel())
            row += k
        return sp.csr_matrix((np.concatenate(v), (np.concatenate(r), np.concatenate(c))),
                             shape=(row, self.n_vars))

    # ------------------------------------------------------------------ interpolation
    def _tau(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        seg = self.mesh.segment_of(t)
        a, b = self.mesh.breaks[seg], self.mesh.breaks[seg + 1]
        return seg, 2.0 * (t - a) / (b - a) - 1.0

    def state_rows(self, t: np.ndarray, state: int = 0, segments: np.ndarray | None = None) -> sp.csr_matrix:
        """Sparse rows mapping ``z`` to the (scaled) state polynomial at times ``t`` (s).

        ``segments`` names the segment whose polynomial each row uses (default: the one that
        contains t, the later one at a break); a break time evaluated with the earlier segment
        gives that polynomial's value at ``tau = 1``.
        """
        if segments is None:
            seg, tau = self._tau(t)
        else:
            t = np.atleast_1d(np.asarray(t, dtype=float))
            seg = np.asarray(segments, dtype=int)
            a, b = self.mesh.breaks[seg], self.mesh.breaks[seg + 1]
            tau = 2.0 * (t - a) / (b - a) - 1.0
        r, c, v = [np.zeros(0, int)], [np.zeros(0, int)], [np.zeros(0)]
        for s in np.unique(seg):
            sel = np.flatnonzero(seg == s)
            N = self.mesh.degrees[s]
            L = interpolation_matrix(support_points(N), tau[sel])
            cols = self.x_offset[s] + self.n * np.arange(N + 1) + state
            r.append(np.repeat(sel, N + 1))
            c.append(np.tile(cols, len(sel)))
            v.append(L.ravel())
        return sp.csr_matrix(
            (np.concatenate(v), (np.concatenate(r), np.concatenate(c))), shape=(len(tau), self.n_vars)
        )

    def node_rows(self, state: int = 0) -> tuple[np.ndarray, sp.csr_matrix]:
        """LG collocation times (s) and rows picking the state there (the paper's node-only set)."""
        times, idx = [], []
        for s, N in enumerate(self.mesh.degrees):
            tau, _ = lg_nodes(N)
            a, b = self.mesh.breaks[s], self.mesh.breaks[s + 1]
            times.append(a + (tau + 1) * (b - a) / 2)
            idx.append(self.x_offset[s] + self.n * np.arange(1, N + 1) + state)
        idx_a = np.concatenate(idx)
        rows = sp.csr_matrix(
            (np.ones(len(idx_a)), (np.arange(len(idx_a)), idx_a)), shape=(len(idx_a), self.n_vars)
        )
        return np.concatenate(times), rows

    # ------------------------------------------------------------------ postsolve
    def unpack(self, z: np.ndarray) -> ChannelTrajectory:
        """Node values in SI units (the inverse of the scaling) from a scaled solution ``z``."""
        layout, idx, scale, n_x, terminal, last, state_scale = self._unpacking
        v = z[idx]  # every segment's (N + 1) x n state block, stacked, then every LG input
        v *= scale
        xf = terminal @ z[last:]  # the last segment's quadrature
        xf *= state_scale  # ChannelScaling.unscale_states, in place
        return ChannelTrajectory.from_stacked(layout, v[:n_x].reshape(-1, self.n), v[n_x:], xf)

    @property
    def layout(self) -> TrajectoryLayout:
        """The node times of the trajectories :meth:`unpack` returns (one shared layout)."""
        return self._unpacking[0]

    @cached_property
    def _unpacking(self):
        """What :meth:`unpack` needs that depends only on the mesh: the trajectory layout (node
        times), the indices in ``z`` of the states then the inputs, the factors that unscale
        them (:meth:`~cvxavoid.transcription.scaling.ChannelScaling.unscale_states` and
        ``unscale_input`` as one elementwise product), the number of state values, the map
        from the last segment's variables to the terminal state ``X_0 + h/2 sum_k w_k (A X_k +
        B U_k)`` (its quadrature row of :attr:`A_eq`, whose ``X_f`` is on the right-hand side),
        the offset of those variables in ``z`` and the states' unscaling factors."""
        sup_t, col_t, state_idx, input_idx = [], [], [], []
        for s, N in enumerate(self.mesh.degrees):
            a, b = self.mesh.breaks[s], self.mesh.breaks[s + 1]
            sup_t.append(a + (support_points(N) + 1) * (b - a) / 2)
            col_t.append(sup_t[-1][1:])
            state_idx.append(np.arange(self.x_offset[s], self.x_offset[s] + (N + 1) * self.n))
            input_idx.append(np.arange(self.u_offset[s], self.u_offset[s] + N))
        row, scale = self.quad_rows[-1]
        terminal = self.A_eq[row : row + self.n, self.x_offset[-1] :].toarray() / scale
        layout = TrajectoryLayout(self.mesh.breaks, sup_t, col_t)
        state_idx, input_idx = np.concatenate(state_idx), np.concatenate(input_idx)
        ones = np.ones((len(state_idx) // self.n, self.n))
        factors = np.concatenate((self.scaling.unscale_states(ones).ravel(),
                                  self.scaling.unscale_input(np.ones(len(input_idx)))))
        state_scale = np.asarray(self.scaling.state_scale, dtype=float)
        return (layout, np.concatenate((state_idx, input_idx)), factors, len(state_idx), terminal,
                int(self.x_offset[-1]), state_scale)

    def costates(self, eq_duals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Costate estimates at the LG times from the equality multipliers.

        Uses the Gauss pseudospectral costate mapping (Benson 2006):
        ``lambda(tau_k) = Lambda_k / w_k + Lambda_F`` with ``Lambda_k`` the multipliers of the
        collocation defects (in the form ``D X - h/2 f = 0``) and ``Lambda_F`` that of the
        segment's quadrature equation, both taken per unit of the *unscaled* row.

        Parameters
        ----------
        eq_duals : ndarray
            CVXPY's dual values of ``A_eq z == b_eq`` (:attr:`QPSolution.eq_duals`).

        Returns
        -------
        t : ndarray, shape (M,)
            LG times (s), all segments.
        lam : ndarray, shape (M, n)
            Costates in SI units (``dJ/dx``).
        """
        n = self.n
        times, lams = [], []
        for s, N in enumerate(self.mesh.degrees):
            _, w = lg_nodes(N)
            r0, scale = self.defect_rows[s]
            lam_k = eq_duals[r0 : r0 + N * n].reshape(N, n) * scale
            rq, qscale = self.quad_rows[s]
            lam_f = eq_duals[rq : rq + n] * qscale
            # CVXPY's multipliers enter the Lagrangian with the opposite sign to Benson's for
            # the defects; the quadrature row is written as "X_0 + h/2 sum w f - X_next = 0".
            lam = -lam_k / w[:, None] + lam_f[None, :]
            a, b = self.mesh.breaks[s], self.mesh.breaks[s + 1]
            tau, _ = lg_nodes(N)
            times.append(a + (tau + 1) * (b - a) / 2)
            lams.append(lam)
        return np.concatenate(times), self.scaling.unscale_costates(np.vstack(lams))
