"""Linear-quadratic regulator gains for tracking a planned trajectory (paper eqs. (13)-(14)).

The paper's result correction flies ``u_cl = u* - R^-1 B' P(t) (x - x*)`` (eq. (13)), with
``P`` the solution of the Riccati differential equation (14) integrated backward from
``P(t_f) = S``::

    -P' = P A + A' P - P B R^-1 B' P + Q,   P(t_f) = S.

:func:`finite_horizon_lqr` integrates (14) with :func:`scipy.integrate.solve_ivp` in reversed
time ``s = t_f - t`` (in which the equation is stable: P converges to the stabilizing solution
of the algebraic Riccati equation) and returns the time-varying gain ``K(t) = R^-1 B' P(t)``
as a dense, vectorized function of t. :func:`infinite_horizon_lqr` is the steady-state gain from
python-control's :func:`control.lqr` (the algebraic Riccati equation), as a constant gain with
the same interface. ``A`` and ``B`` may be constant matrices or callables of t (a time-varying
linearization); ``control.lqr`` needs constant ones.

Nothing here knows about quadrotors: see :mod:`cvxavoid.flight.simulation` for the weights and the
reference signals.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp

__all__ = ["Gain", "finite_horizon_lqr", "infinite_horizon_lqr", "riccati_rhs"]

Matrix = np.ndarray | Callable[[float], np.ndarray]


def _at(M: Matrix, t: float) -> np.ndarray:
    return np.asarray(M(t) if callable(M) else M, dtype=float)


def _check(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> tuple[int, int]:
    n, m = B.shape
    if A.shape != (n, n):
        raise ValueError(f"A: expected shape ({n}, {n}) to match B {B.shape}, got {A.shape}")
    if Q.shape != (n, n):
        raise ValueError(f"Q: expected shape ({n}, {n}), got {Q.shape}")
    if R.shape != (m, m):
        raise ValueError(f"R: expected shape ({m}, {m}), got {R.shape}")
    if np.any(np.linalg.eigvalsh((R + R.T) / 2) <= 0):
        raise ValueError("R: must be symmetric positive definite")
    return n, m


def riccati_rhs(P: np.ndarray, A: np.ndarray, B: np.ndarray, Q: np.ndarray,
                R_inv: np.ndarray) -> np.ndarray:
    """``-dP/dt`` of eq. (14): ``P A + A' P - P B R^-1 B' P + Q`` (= dP/ds, s = t_f - t)."""
    PB = P @ B
    return P @ A + A.T @ P - PB @ R_inv @ PB.T + Q


@dataclass(frozen=True)
class Gain:
    """A state-feedback gain ``K(t)`` (m x n) on ``[t0, tf]``; ``u = u* - K(t) (x - x*)``.

    Attributes
    ----------
    t0, tf : float
        The interval (s). Outside it the gain is held at the end values.
    n_states, n_inputs : int
    kind : {"finite", "infinite"}
        Riccati differential equation (14) or the algebraic one (control.lqr).
    """

    t0: float
    tf: float
    n_states: int
    n_inputs: int
    kind: str
    _P: Callable[[np.ndarray], np.ndarray] = field(repr=False)
    _BR: Callable[[np.ndarray], np.ndarray] = field(repr=False)  # t -> R^-1 B(t)', (len(t), m, n)

    def P(self, t: np.ndarray | float) -> np.ndarray:
        """Riccati solution at ``t``: shape ``(n, n)`` for a scalar, else ``(len(t), n, n)``."""
        scalar = np.ndim(t) == 0
        tt = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), self.t0, self.tf)
        out = self._P(tt)
        return out[0] if scalar else out

    def K(self, t: np.ndarray | float) -> np.ndarray:
        """Gain ``R^-1 B' P(t)``: shape ``(m, n)`` for a scalar, else ``(len(t), m, n)``."""
        scalar = np.ndim(t) == 0
        tt = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), self.t0, self.tf)
        out = self._BR(tt) @ self._P(tt)
        return out[0] if scalar else out

    __call__ = K


def finite_horizon_lqr(A: Matrix, B: Matrix, Q: np.ndarray, R: np.ndarray, S: np.ndarray | None,
                       t0: float, tf: float, *, rtol: float = 1e-9, atol: float = 1e-10,
                       method: str = "RK45", max_step: float = np.inf) -> Gain:
    """Time-varying LQR gain from the Riccati differential equation (14).

    Parameters
    ----------
    A, B : ndarray or callable t -> ndarray
        ``x' = A x + B u`` (n x n, n x m), constant or time-varying.
    Q, R : ndarray
        State (n x n, symmetric positive semidefinite) and input (m x m, positive definite)
        weights.
    S : ndarray or None
        Terminal weight ``P(t_f) = S`` (n x n); None means ``S = Q``.
    t0, tf : float
        The horizon (s), ``t0 < tf``.
    rtol, atol : float
        Tolerances of :func:`scipy.integrate.solve_ivp` (``atol`` relative to ``max |P|``
        scale: it is multiplied by ``max(1, |S|, |Q|)``).
    method : str
        solve_ivp method ("RK45", "DOP853", "LSODA", "Radau", ...).
    max_step : float
        Largest solver step (s).

    Returns
    -------
    Gain
        ``K(t) = R^-1 B(t)' P(t)`` with P from the dense output of the backward integration.
    """
    if not tf > t0:
        raise ValueError(f"tf: must be greater than t0 ({t0}), got {tf}")
    Q = np.asarray(Q, dtype=float)
    R = np.atleast_2d(np.asarray(R, dtype=float))
    n, m = _check(_at(A, t0), _at(B, t0), Q, R)
    S = Q if S is None else np.asarray(S, dtype=float)
    if S.shape != (n, n):
        raise ValueError(f"S: expected shape ({n}, {n}), got {S.shape}")
    R_inv = np.linalg.inv(R)
    scale = max(1.0, float(np.max(np.abs(S))), float(np.max(np.abs(Q))))

    def rhs(s: float, p: np.ndarray) -> np.ndarray:
        t = tf - s
        P = p.reshape(n, n)
        P = 0.5 * (P + P.T)
        return riccati_rhs(P, _at(A, t), _at(B, t), Q, R_inv).ravel()

    sol = solve_ivp(rhs, (0.0, tf - t0), S.ravel(), method=method, rtol=rtol, atol=atol * scale,
                    dense_output=True, max_step=max_step)
    if not sol.success:  # pragma: no cover - solve_ivp failures are rare on (14)
        raise RuntimeError(f"Riccati integration failed: {sol.message}")
    dense = sol.sol

    def P_of(t: np.ndarray) -> np.ndarray:
        p = dense(tf - t).T.reshape(len(t), n, n)
        return 0.5 * (p + p.transpose(0, 2, 1))

    if callable(B):
        def BR(t: np.ndarray) -> np.ndarray:
            return np.stack([R_inv @ _at(B, tk).T for tk in t])
    else:
        BRc = R_inv @ np.asarray(B, dtype=float).T

        def BR(t: np.ndarray) -> np.ndarray:
            return np.broadcast_to(BRc, (len(t), m, n))

    return Gain(float(t0), float(tf), n, m, "finite", P_of, BR)


def infinite_horizon_lqr(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray,
                         t0: float = 0.0, tf: float = np.inf) -> Gain:
    """Steady-state LQR gain from python-control's :func:`control.lqr`, as a constant :class:`Gain`.

    Parameters
    ----------
    A, B, Q, R : ndarray
        Constant matrices, as for :func:`finite_horizon_lqr`.
    t0, tf : float
        Interval the gain is reported for (it is the same everywhere).
    """
    import control

    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    Q = np.asarray(Q, dtype=float)
    R = np.atleast_2d(np.asarray(R, dtype=float))
    n, m = _check(A, B, Q, R)
    _, P, _ = control.lqr(A, B, Q, R)
    P = np.asarray(P, dtype=float)
    BRc = np.linalg.solve(R, B.T)

    def P_of(t: np.ndarray) -> np.ndarray:
        return np.broadcast_to(P, (len(t), n, n))

    def BR(t: np.ndarray) -> np.ndarray:
        return np.broadcast_to(BRc, (len(t), m, n))

    return Gain(float(t0), float(tf), n, m, "infinite", P_of, BR)
