"""Independent fine-grid reference solver for the one-channel avoidance problem.

This module solves the same optimal control problem as the pseudospectral planner, but with a
completely different transcription, so that the two can be checked against each other:

- the input is piecewise constant on a nonuniform time grid (zero-order hold, ZOH);
- the channel dynamics are discretized *exactly* with :func:`scipy.linalg.expm`;
- the running cost ``1/2 (w_dev d^2 + w_in U^2)`` is integrated *exactly* over every step
  under ZOH (Van Loan's method), so for the controls the discrete problem is a true
  restriction of the continuous one;
- the keep-out bound is imposed at every grid time inside the conflict window;
- the result is a sparse convex QP, solved with CVXPY (Clarabel by default).

The grid is fine (``dt_fine``) over the union of the keep-out windows widened by ``margin``
seconds, and grows geometrically outside, where the optimal deviation decays exponentially.

The module deliberately depends on nothing of the planner: it imports only
:mod:`cvxavoid.scenario` (the data model) and :mod:`cvxavoid.exceptions`; geometry, model and
scaling are implemented here again.

Conventions (see ``DESIGN.md``): along-track ``a`` = :attr:`Scenario.heading`; left
``l = (-a_y, a_x, 0)``; up ``= (0, 0, 1)``. The deviation ``d`` is measured along ``e = l``
(lateral maneuver) or ``e = up`` (vertical maneuver). Lateral channel: state
``[d, d', phi, phi']``, ``d'' = -g phi``, ``phi'' = l U / I_x`` (``U = U2``). Vertical channel:
state ``[d, d']``, ``d'' = U / m`` (``U = U1 - m g``). All deviation states vanish at ``t = 0``
and ``t = T``. Cost ``J = 1/2 int_0^T (w_dev d^2 + w_in U^2) dt``.
"""

from __future__ import annotations

import itertools
import math
import time
import warnings
from dataclasses import dataclass

import cvxpy as cp
import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.sparse as sp

from cvxavoid.exceptions import ProblemError
from cvxavoid.scenario import Scenario

__all__ = [
    "ReferenceSolution",
    "reference_solve",
    "keepout_window",
    "keepout_bounds",
    "reference_grid",
    "channel_model",
    "zoh_discretize",
    "ZOHTranscription",
    "deviation_direction",
    "relative_track",
    "DEFAULT_DT_FINE",
    "DEFAULT_MARGIN",
]

#: Default fine step (s) per maneuver channel; see :func:`reference_solve`.
DEFAULT_DT_FINE = {"lateral": 0.005, "vertical": 0.02}
#: Default margin (s) around the keep-out windows that is still resolved with the fine step.
DEFAULT_MARGIN = {"lateral": 4.0, "vertical": 8.0}

_SIDES = {"lateral": ("left", "right"), "vertical": ("up", "down")}
_PLUS_SIDES = ("left", "up")
_MAX_CONFLICTS = 10
_MAX_STEPS = 60000
_INFEASIBLE_VIOLATION = 1e-6  # phase-1 violation (in units of r) deemed infeasible
_INFEASIBLE_VIOLATION_INACCURATE = 1e-3  # the same when the LP is solved inaccurately


@dataclass(frozen=True)
class ReferenceSolution:
    """Result of :func:`reference_solve`.

    Attributes
    ----------
    status : str
        ``'optimal'``, ``'infeasible'`` (every side combination is infeasible) or
        ``'solver_error'`` (no combination solved to optimality and at least one failed).
    cost : float
        ``J = 1/2 int (w_dev d^2 + w_in U^2) dt`` of the best combination; ``nan`` unless
        optimal.
    sides : tuple of (str or None)
        Per intruder the side of the best combination (``'left'``/``'right'`` or
        ``'up'``/``'down'``); ``None`` where the intruder's keep-out window in ``[0, T]`` is
        empty. All ``None`` if the status is not optimal.
    t : numpy.ndarray
        Grid times, shape ``(K + 1,)``, from 0 to T.
    deviation : numpy.ndarray
        Deviation ``d`` (m) at the grid times, shape ``(K + 1,)``; ``nan`` unless optimal.
    control : numpy.ndarray
        Channel input ``U`` (N), constant on each step, shape ``(K,)``; ``nan`` unless optimal.
    candidates : tuple
        ``(sides, status, cost)`` for every combination tried, in the order tried.
    maneuver : str
        ``'lateral'`` or ``'vertical'``.
    solve_time : float
        Wall-clock time (s) of the whole call.
    """

    status: str
    cost: float
    sides: tuple[str | None, ...]
    t: np.ndarray
    deviation: np.ndarray
    control: np.ndarray
    candidates: tuple[tuple[tuple[str | None, ...], str, float], ...]
    maneuver: str = "lateral"
    solve_time: float = 0.0


# --------------------------------------------------------------------------------------------
# Geometry
# --------------------------------------------------------------------------------------------


def deviation_direction(scenario: Scenario) -> np.ndarray:
    """Unit deviation direction ``e`` of the scenario's maneuver channel."""
    if scenario.maneuver == "lateral":
        a = np.asarray(scenario.heading, dtype=float)
        return np.array([-a[1], a[0], 0.0])
    if scenario.maneuver == "vertical":
        return np.array([0.0, 0.0, 1.0])
    raise ProblemError(
        f"reference_solve supports only 'lateral' and 'vertical' maneuvers, "
        f"not {scenario.maneuver!r}"
    )


def relative_track(scenario: Scenario, index: int) -> tuple[np.ndarray, np.ndarray]:
    """``q(t) = q0 + w t``: intruder position minus the own *planned-route* position."""
    intr = scenario.intruders[index]
    q0 = np.asarray(intr.position, dtype=float) - np.asarray(scenario.own.position, dtype=float)
    w = np.asarray(intr.velocity, dtype=float) - np.asarray(scenario.own.velocity, dtype=float)
    return q0, w


def keepout_window(scenario: Scenario, index: int) -> tuple[float, float] | None:
    """Keep-out window of one intruder within ``[0, T]``.

    The window is the set of times where the squared distance ``s2(t)`` between own route and
    intruder, measured perpendicular to the deviation direction ``e``, is below ``r^2``.
    ``s2`` is a convex quadratic in ``t``, so the window is one interval.

    Parameters
    ----------
    scenario : Scenario
        The encounter (maneuver ``'lateral'`` or ``'vertical'``).
    index : int
        Intruder index.

    Returns
    -------
    tuple of float or None
        ``(t_lo, t_hi)`` with ``0 <= t_lo < t_hi <= T``, or ``None`` if the window is empty.
    """
    e = deviation_direction(scenario)
    q0, w = relative_track(scenario, index)
    r2 = float(scenario.safety_distance) ** 2
    horizon = float(scenario.horizon)
    q0p = q0 - (q0 @ e) * e
    wp = w - (w @ e) * e
    alpha = float(wp @ wp)
    beta = float(q0p @ wp)
    gamma = float(q0p @ q0p)
    scale = max(gamma, r2, 1.0)
    if alpha * horizon**2 <= 1e-14 * scale:
        # Perpendicular distance (numerically) constant over the horizon.
        s2_mid = gamma + 2.0 * beta * (0.5 * horizon) + alpha * (0.5 * horizon) ** 2
        return (0.0, horizon) if s2_mid < r2 else None
    disc = beta * beta - alpha * (gamma - r2)
    if disc <= 0.0:
        return None
    root = math.sqrt(disc)
    t_minus = (-beta - root) / alpha
    t_plus = (-beta + root) / alpha
    lo, hi = max(t_minus, 0.0), min(t_plus, horizon)
    if lo >= hi:
        return None
    return (lo, hi)


def keepout_bounds(
    scenario: Scenario, index: int, t: np.ndarray, *, closed: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Keep-out bounds of one intruder at times ``t``.

    Parameters
    ----------
    scenario : Scenario
        The encounter.
    index : int
        Intruder index.
    t : numpy.ndarray
        Times (s).
    closed : bool, optional
        Also impose the bound's closure (``rho = 0``: ``d >= c`` or ``d <= c``) at times equal
        (to 1e-9 T) to the window end points. A continuous deviation obeying the bound inside
        the window obeys its limit at the end points, so this does not restrict the
        continuous problem; it removes the O(h) relaxation at the steep window edges.

    Returns
    -------
    active : numpy.ndarray of bool
        Where ``s2(t) < r^2`` (inside the keep-out window), plus the end points if
        ``closed``.
    lower : numpy.ndarray
        ``c(t) + rho(t)``: the deviation must be at least this on the + side (left / up).
    upper : numpy.ndarray
        ``c(t) - rho(t)``: the deviation must be at most this on the - side (right / down).
        Both are ``nan`` where not active.
    """
    e = deviation_direction(scenario)
    q0, w = relative_track(scenario, index)
    t = np.asarray(t, dtype=float)
    q = q0[None, :] + t[:, None] * w[None, :]
    c = q @ e
    s2 = np.einsum("ij,ij->i", q, q) - c * c
    r2 = float(scenario.safety_distance) ** 2
    active = s2 < r2
    window = keepout_window(scenario, index) if closed else None
    if window is not None:
        tol = 1e-9 * max(float(scenario.horizon), 1.0)
        for edge in window:
            active |= np.abs(t - edge) <= tol
    rho = np.sqrt(np.clip(r2 - s2, 0.0, None))
    lower = np.where(active, c + rho, np.nan)
    upper = np.where(active, c - rho, np.nan)
    return active, lower, upper


# --------------------------------------------------------------------------------------------
# Model and exact ZOH discretization
# --------------------------------------------------------------------------------------------


def channel_model(scenario: Scenario) -> tuple[np.ndarray, np.ndarray, tuple[float, float]]:
    """Continuous channel model ``x' = A x + B U`` and input bounds.

    Parameters
    ----------
    scenario : Scenario
        The encounter.

    Returns
    -------
    A : numpy.ndarray
        ``(n, n)``; ``n = 4`` lateral (``[d, d', phi, phi']``), ``2`` vertical (``[d, d']``).
    B : numpy.ndarray
        ``(n, 1)``.
    bounds : tuple of float
        ``(lo, hi)`` of ``U`` in newtons.
    """
    veh = scenario.vehicle
    lim = scenario.input_limits
    if scenario.maneuver == "lateral":
        g = float(veh.gravity)
        b_phi = float(veh.arm_length) / float(veh.inertia[0])
        a_mat = np.zeros((4, 4))
        a_mat[0, 1] = 1.0
        a_mat[1, 2] = -g
        a_mat[2, 3] = 1.0
        b_mat = np.zeros((4, 1))
        b_mat[3, 0] = b_phi
        lo, hi = lim.lateral
    elif scenario.maneuver == "vertical":
        a_mat = np.array([[0.0, 1.0], [0.0, 0.0]])
        b_mat = np.array([[0.0], [1.0 / float(veh.mass)]])
        lo, hi = lim.vertical
    else:
        deviation_direction(scenario)  # raises ProblemError
        raise AssertionError("unreachable")
    return a_mat, b_mat, (float(lo), float(hi))


def zoh_discretize(
    a_mat: np.ndarray, b_mat: np.ndarray, q_cont: np.ndarray, h: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact ZOH discretization of dynamics and quadratic running cost over one step.

    With ``z = [x; u]`` and ``u`` held constant over ``[0, h]``, this returns ``Ad, Bd`` with
    ``x(h) = Ad x(0) + Bd u`` and the symmetric ``Qd`` with
    ``int_0^h z(s)^T Q z(s) ds = z(0)^T Qd z(0)`` (Van Loan, 1978).

    Parameters
    ----------
    a_mat, b_mat : numpy.ndarray
        Continuous model, shapes ``(n, n)`` and ``(n, m)``.
    q_cont : numpy.ndarray
        Running-cost weight on ``[x; u]``, shape ``(n + m, n + m)``, symmetric PSD.
    h : float
        Step length.

    Returns
    -------
    Ad, Bd, Qd : numpy.ndarray
        Shapes ``(n, n)``, ``(n, m)``, ``(n + m, n + m)``.
    """
    n, m = b_mat.shape
    na = n + m
    f = np.zeros((na, na))
    f[:n, :n] = a_mat
    f[:n, n:] = b_mat
    big = np.zeros((2 * na, 2 * na))
    big[:na, :na] = -f.T
    big[:na, na:] = q_cont
    big[na:, na:] = f
    ex = scipy.linalg.expm(big * h)
    phi = ex[na:, na:]
    qd = phi.T @ ex[:na, na:]
    qd = 0.5 * (qd + qd.T)
    return phi[:n, :n].copy(), phi[:n, n:].copy(), qd


def _lq_rates(scenario: Scenario) -> tuple[float, float]:
    """Largest modulus and smallest positive real part of the unconstrained LQ eigenvalues.

    These are the eigenvalues of the Hamiltonian matrix of the channel LQ problem; they fix
    the fastest time scale (for the fine step) and the slowest exponential decay away from
    the conflict (for the margin). Returns ``(inf, inf)`` if a weight is not positive, so
    that the fixed defaults apply.
    """
    w = scenario.weights
    w_dev, w_in = float(w.deviation), float(w.input)
    if not (w_dev > 0.0 and w_in > 0.0 and math.isfinite(w_dev) and math.isfinite(w_in)):
        return math.inf, math.inf
    a_mat, b_mat, _ = channel_model(scenario)
    n = a_mat.shape[0]
    q = np.zeros((n, n))
    q[0, 0] = w_dev
    ham = np.block([[a_mat, -(b_mat @ b_mat.T) / w_in], [-q, -a_mat.T]])
    eig = np.linalg.eigvals(ham)
    re = np.abs(eig.real)
    if not np.all(np.isfinite(eig)) or re.min() <= 0.0:
        return math.inf, math.inf
    return float(np.abs(eig).max()), float(re.min())


# --------------------------------------------------------------------------------------------
# Grid
# --------------------------------------------------------------------------------------------


def _geometric(length: float, h0: float, growth: float, h_max: float) -> np.ndarray:
    """Steps growing from ``h0`` by ``growth`` (capped at ``h_max``) that sum to ``length``."""
    if length <= 0.0:
        return np.zeros(0)
    steps: list[float] = []
    h, total = h0, 0.0
    while total < length:
        h = min(h * growth, h_max)
        steps.append(h)
        total += h
    arr = np.asarray(steps)
    return arr * (length / arr.sum())


def reference_grid(
    horizon: float,
    windows: list[tuple[float, float]],
    dt_fine: float,
    margin: float,
    *,
    growth: float = 1.1,
    max_step: float = 0.5,
) -> np.ndarray:
    """Nonuniform time grid: fine over the widened windows, geometric outside.

    Parameters
    ----------
    horizon : float
        T (s).
    windows : list of tuple of float
        Keep-out windows ``(t_lo, t_hi)``.
    dt_fine : float
        Largest step in the fine region (each merged fine interval is split uniformly).
    margin : float
        Widening (s) of each window on both sides, clipped to ``[0, T]``.
    growth : float, optional
        Ratio of consecutive coarse steps (> 1).
    max_step : float, optional
        Cap on the coarse steps (s).

    Returns
    -------
    numpy.ndarray
        Increasing grid times from 0 to T.
    """
    horizon = float(horizon)
    if not windows:
        n = max(1, math.ceil(horizon / max_step))
        return np.linspace(0.0, horizon, n + 1)
    ivals = sorted((max(0.0, lo - margin), min(horizon, hi + margin)) for lo, hi in windows)
    merged: list[list[float]] = []
    for lo, hi in ivals:
        if merged and lo <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], hi)
        else:
            merged.append([lo, hi])
    # Window end points inside (0, T) become grid nodes (the bound's closure is imposed there).
    cuts = sorted({x for lo, hi in windows for x in (lo, hi) if 0.0 < x < horizon})
    pieces: list[np.ndarray] = []
    # Leading gap: steps shrink toward the first fine interval.
    pieces.append(_geometric(merged[0][0], dt_fine, growth, max_step)[::-1])
    for j, (lo, hi) in enumerate(merged):
        nodes = [lo] + [x for x in cuts if lo < x < hi] + [hi]
        for a, b in itertools.pairwise(nodes):
            if b - a <= 1e-12 * max(horizon, 1.0):
                continue
            n = max(1, math.ceil((b - a) / dt_fine - 1e-9))
            pieces.append(np.full(n, (b - a) / n))
        if j + 1 < len(merged):
            gap = merged[j + 1][0] - hi
            half = _geometric(0.5 * gap, dt_fine, growth, max_step)
            pieces.append(np.concatenate([half, half[::-1]]))
    pieces.append(_geometric(horizon - merged[-1][1], dt_fine, growth, max_step))
    steps = np.concatenate(pieces)
    t = np.concatenate([[0.0], np.cumsum(steps)])
    t[-1] = horizon
    return t


# --------------------------------------------------------------------------------------------
# Scaling
# --------------------------------------------------------------------------------------------


def _scales(
    scenario: Scenario, a_mat: np.ndarray, b_mat: np.ndarray, bounds: tuple[float, float]
) -> tuple[np.ndarray, float, float]:
    """State scales, input scale and cost scale that make the QP data O(1).

    Length is scaled by ``r``; the input by its largest bound magnitude; the time scale
    ``tau`` is the time in which that input moves the deviation by ``r``. The state scales
    follow from the integrator chain.
    """
    length = float(scenario.safety_distance)
    u_scale = max(abs(bounds[0]), abs(bounds[1]))
    if not math.isfinite(u_scale) or u_scale <= 0.0:
        u_scale = 1.0
    n = a_mat.shape[0]
    # Chain gain from U to d'' ... : lateral g * l / I_x (4 integrators), vertical 1 / m (2).
    gain = abs(float(b_mat[-1, 0]))
    for k in range(n - 1):
        gain *= abs(float(a_mat[k, k + 1]))
    tau = (length / (gain * u_scale)) ** (1.0 / n)
    # x_k scale: d ~ length, d' ~ length / tau, ...; multiply back the chain gains.
    s = np.empty(n)
    s[0] = length
    for k in range(1, n):
        s[k] = s[k - 1] / (tau * abs(float(a_mat[k - 1, k])))
    w = scenario.weights
    j_scale = max(float(w.deviation) * length**2, float(w.input) * u_scale**2, 1e-300) * tau
    return s, u_scale, j_scale


# --------------------------------------------------------------------------------------------
# The QP
# --------------------------------------------------------------------------------------------


class ZOHTranscription:
    """Sparse QP data for one scenario on one grid (shared by all side combinations)."""

    def __init__(self, scenario: Scenario, t: np.ndarray) -> None:
        a_mat, b_mat, bounds = channel_model(scenario)
        s, u_scale, j_scale = _scales(scenario, a_mat, b_mat, bounds)
        n = a_mat.shape[0]
        sinv = 1.0 / s
        a_s = sinv[:, None] * a_mat * s[None, :]
        b_s = sinv[:, None] * b_mat * u_scale
        w = scenario.weights
        q_cont = np.zeros((n + 1, n + 1))
        q_cont[0, 0] = float(w.deviation) * s[0] ** 2 / j_scale
        q_cont[n, n] = float(w.input) * u_scale**2 / j_scale
        steps = np.diff(t)
        k_steps = steps.size
        cache: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        ad_all = np.empty((k_steps, n, n))
        bd_all = np.empty((k_steps, n))
        qd_all = np.empty((k_steps, n + 1, n + 1))
        for k, h in enumerate(steps):
            key = float(h)
            if key not in cache:
                cache[key] = zoh_discretize(a_s, b_s, q_cont, key)
            ad_all[k], bd, qd_all[k] = cache[key]
            bd_all[k] = bd[:, 0]
        self.n, self.k_steps = n, k_steps
        self.t = t
        self.s, self.u_scale, self.j_scale = s, u_scale, j_scale
        self.bounds = bounds
        self.n_distinct_steps = len(cache)
        nx = n * (k_steps + 1)
        self.nx = nx
        nz = nx + k_steps
        self.nz = nz
        kk = np.arange(k_steps)
        # Dynamics rows: x_{k+1} - Ad_k x_k - Bd_k u_k = 0  (row block k, n rows).
        rows_i, cols_i, vals_i = [], [], []
        ri = kk[:, None] * n + np.arange(n)[None, :]  # (K, n)
        rows_i.append(ri.ravel())
        cols_i.append(((kk[:, None] + 1) * n + np.arange(n)[None, :]).ravel())
        vals_i.append(np.ones(k_steps * n))
        rr = np.broadcast_to(ri[:, :, None], (k_steps, n, n))
        cc = np.broadcast_to((kk[:, None, None] * n + np.arange(n)[None, None, :]), (k_steps, n, n))
        rows_i.append(rr.ravel())
        cols_i.append(cc.ravel())
        vals_i.append(-ad_all.ravel())
        rows_i.append(ri.ravel())
        cols_i.append(np.repeat(nx + kk, n))
        vals_i.append(-bd_all.ravel())
        n_dyn = k_steps * n
        # Boundary rows: x_0 = 0, x_K = 0.
        rows_i.append(n_dyn + np.arange(2 * n))
        cols_i.append(np.concatenate([np.arange(n), k_steps * n + np.arange(n)]))
        vals_i.append(np.ones(2 * n))
        self.a_eq = sp.csc_matrix(
            (np.concatenate(vals_i), (np.concatenate(rows_i), np.concatenate(cols_i))),
            shape=(n_dyn + 2 * n, nz),
        )
        # Cost: 1/2 sum_k [x_k; u_k]^T Qd_k [x_k; u_k].
        idx = np.empty((k_steps, n + 1), dtype=np.int64)
        idx[:, :n] = kk[:, None] * n + np.arange(n)[None, :]
        idx[:, n] = nx + kk
        pr = np.broadcast_to(idx[:, :, None], qd_all.shape).ravel()
        pc = np.broadcast_to(idx[:, None, :], qd_all.shape).ravel()
        p_mat = sp.csc_matrix((qd_all.ravel(), (pr, pc)), shape=(nz, nz))
        self.p_mat = ((p_mat + p_mat.T) * 0.5).tocsc()

    def cost(self, z: np.ndarray) -> float:
        """Exact ZOH cost (SI) of a stacked scaled solution vector."""
        return float(0.5 * z @ (self.p_mat @ z)) * self.j_scale

    def _constraints(
        self, z: cp.Variable, lower: np.ndarray, upper: np.ndarray, slack: cp.Variable | None
    ) -> list:
        """Dynamics, boundary, input and (optionally relaxed by ``slack``) keep-out rows."""
        lo_u, hi_u = self.bounds
        n, nx = self.n, self.nx
        cons = [self.a_eq @ z == 0]
        if math.isfinite(lo_u):
            cons.append(z[nx:] >= lo_u / self.u_scale)
        if math.isfinite(hi_u):
            cons.append(z[nx:] <= hi_u / self.u_scale)
        il = np.flatnonzero(np.isfinite(lower))
        iu = np.flatnonzero(np.isfinite(upper))
        relax = 0.0 if slack is None else slack
        if il.size:
            cons.append(z[il * n] + relax >= lower[il] / self.s[0])
        if iu.size:
            cons.append(z[iu * n] - relax <= upper[iu] / self.s[0])
        return cons

    def min_violation(
        self, lower: np.ndarray, upper: np.ndarray, solver: str
    ) -> tuple[float, bool]:
        """Smallest uniform keep-out violation (m) any admissible control must accept.

        A phase-1 LP: minimize ``v >= 0`` subject to dynamics, boundary conditions, input
        limits and ``lower - v <= d <= upper + v`` (always feasible). It is solved with HiGHS
        (:func:`scipy.optimize.linprog`) and, if that fails, with ``solver`` through CVXPY at
        its default tolerances.

        Returns
        -------
        violation : float
            ``v*`` in metres, ``nan`` if both attempts fail.
        accurate : bool
            ``False`` if only an inaccurate solution was obtained.
        """
        n, nx, nz = self.n, self.nx, self.nz
        il = np.flatnonzero(np.isfinite(lower))
        iu = np.flatnonzero(np.isfinite(upper))
        m = il.size + iu.size
        g_mat = sp.hstack(
            [
                sp.csr_matrix(
                    (
                        np.concatenate([-np.ones(il.size), np.ones(iu.size)]),
                        (np.arange(m), np.concatenate([il * n, iu * n])),
                    ),
                    shape=(m, nz),
                ),
                sp.csr_matrix(-np.ones((m, 1))),
            ]
        ).tocsr()
        h = np.concatenate([-lower[il], upper[iu]]) / self.s[0]
        a_eq = sp.hstack([self.a_eq, sp.csr_matrix((self.a_eq.shape[0], 1))]).tocsr()
        c = np.zeros(nz + 1)
        c[-1] = 1.0
        lo_u, hi_u = self.bounds
        lb = np.full(nz + 1, -np.inf)
        ub = np.full(nz + 1, np.inf)
        lb[nx:nz], ub[nx:nz] = lo_u / self.u_scale, hi_u / self.u_scale
        lb[nz] = 0.0
        res = scipy.optimize.linprog(
            c,
            A_ub=g_mat,
            b_ub=h,
            A_eq=a_eq,
            b_eq=np.zeros(a_eq.shape[0]),
            bounds=np.column_stack([lb, ub]),
            method="highs",
        )
        if res.status == 0 and res.x is not None:
            return max(float(res.x[-1]), 0.0) * float(self.s[0]), True
        z = cp.Variable(nz)
        v = cp.Variable(nonneg=True)
        prob = cp.Problem(cp.Minimize(v), self._constraints(z, lower, upper, v))
        try:
            prob.solve(solver=solver)
        except cp.error.SolverError:
            return math.nan, False
        if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or v.value is None:
            return math.nan, False
        return max(float(v.value), 0.0) * float(self.s[0]), prob.status == cp.OPTIMAL

    def solve(
        self,
        lower: np.ndarray,
        upper: np.ndarray,
        solver: str,
    ) -> tuple[str, float, np.ndarray | None]:
        """Solve with deviation bounds ``lower <= d <= upper`` at the grid times (SI, m).

        Returns ``(status, cost, z)``. If the QP solver neither solves nor certifies
        infeasibility (Clarabel often cannot certify infeasibility of these long
        integrator chains), the phase-1 LP :meth:`min_violation` classifies the combination:
        infeasible if the keep-out must be violated by more than ``1e-6 r`` (``1e-3 r`` if
        the LP was only solved inaccurately).
        """
        # Exact certificate: the keep-out bound excludes d = 0 at t = 0 or t = T.
        for k in (0, self.k_steps):
            if lower[k] > 0.0 or upper[k] < 0.0:
                return "infeasible", math.nan, None
        if np.any(lower > upper):
            return "infeasible", math.nan, None
        z = cp.Variable(self.nz)
        prob = cp.Problem(
            cp.Minimize(0.5 * cp.quad_form(z, self.p_mat, assume_PSD=True)),
            self._constraints(z, lower, upper, None),
        )
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)
                prob.solve(solver=solver, **_solver_options(solver))
        except cp.error.SolverError:
            pass
        if prob.status == cp.OPTIMAL and z.value is not None:
            zv = np.asarray(z.value, dtype=float)
            return "optimal", self.cost(zv), zv
        if prob.status == cp.INFEASIBLE:
            return "infeasible", math.nan, None
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            viol, accurate = self.min_violation(lower, upper, solver)
        threshold = _INFEASIBLE_VIOLATION if accurate else _INFEASIBLE_VIOLATION_INACCURATE
        if viol > threshold * float(self.s[0]):
            return "infeasible", math.nan, None
        return "solver_error", math.nan, None


def _solver_options(solver: str) -> dict:
    """Tight options for the solvers we know; none for others."""
    if solver.upper() == "CLARABEL":
        return {
            "tol_gap_abs": 1e-10,
            "tol_gap_rel": 1e-10,
            "tol_feas": 1e-10,
            "tol_ktratio": 1e-8,
            "max_iter": 120,
        }
    if solver.upper() == "OSQP":
        return {"eps_abs": 1e-7, "eps_rel": 1e-7, "max_iter": 50000, "polishing": True}
    return {}


def _normalize_sides(
    scenario: Scenario, sides: object, windows: list[tuple[float, float] | None]
) -> tuple[str | None, ...]:
    """Validate a user side combination against the maneuver and the windows."""
    n_intr = len(scenario.intruders)
    if isinstance(sides, str):
        sides = (sides,)
    sides = tuple(sides)  # type: ignore[arg-type]
    if len(sides) != n_intr:
        raise ProblemError(f"sides has {len(sides)} entries but there are {n_intr} intruders")
    allowed = _SIDES[scenario.maneuver]
    out: list[str | None] = []
    for i, sd in enumerate(sides):
        if windows[i] is None:
            out.append(None)
            continue
        if sd not in allowed:
            raise ProblemError(
                f"sides[{i}] = {sd!r}: intruder {i} is in conflict; a {scenario.maneuver} "
                f"maneuver needs one of {allowed}"
            )
        out.append(sd)
    return tuple(out)


def reference_solve(
    scenario: Scenario,
    *,
    sides: tuple[str | None, ...] | str | None = None,
    dt_fine: float | None = None,
    margin: float | None = None,
    solver: str = "CLARABEL",
    growth: float = 1.1,
    max_step: float = 0.5,
) -> ReferenceSolution:
    """Fine-grid exact-ZOH reference solution of a one-channel avoidance problem.

    Parameters
    ----------
    scenario : Scenario
        The encounter; ``maneuver`` must be ``'lateral'`` or ``'vertical'``.
        ``scenario.side`` and ``scenario.discretization`` are ignored: the reference uses its
        own grid and chooses sides by ``sides``.
    sides : tuple of (str or None), str, optional
        One side combination to solve (one entry per intruder; entries of intruders whose
        window is empty are ignored and may be ``None``). A string is accepted for a single
        intruder. ``None`` (default) enumerates all ``2^k`` combinations of the ``k``
        intruders in conflict and returns the cheapest.
    dt_fine : float, optional
        Fine step (s). Default ``min(DEFAULT_DT_FINE, 0.036 / omega)`` with ``omega`` the
        largest modulus of the unconstrained LQ eigenvalues: 0.005 s lateral and 0.02 s
        vertical for the paper's vehicle and weights (``omega`` = 7.2 and 1.6 rad/s).
    margin : float, optional
        Seconds by which each keep-out window is widened for the fine region. Default
        ``max(DEFAULT_MARGIN, 8 / sigma)`` with ``sigma`` the slowest LQ decay rate: 4 s
        lateral and 8 s vertical for the paper's values (``sigma`` = 2.7 and 1.15 1/s).
    solver : str, optional
        CVXPY solver name. ``'CLARABEL'`` (default) is the reference; ``'OSQP'`` gets
        tight options but did not converge on Simulation I (> 60 s, inaccurate).
    growth : float, optional
        Growth ratio of the coarse steps outside the fine region.
    max_step : float, optional
        Largest coarse step (s).

    Returns
    -------
    ReferenceSolution
        Best combination and the list of all combinations tried. Infeasible combinations
        are reported, not raised.

    Raises
    ------
    ProblemError
        For a ``'free'`` maneuver, an invalid ``sides`` argument, more than 10 intruders in
        conflict when enumerating, invalid grid options, or a grid of more than 60000 steps.

    Notes
    -----
    The discrete problem restricts the control to ZOH (cost from above) and imposes the
    keep-out only at the grid times (from below); on the paper's scenarios the default grid
    is within about 1e-6 (relative) of grids four times finer. One lateral solve of
    Simulation I (about 4600 steps) takes about 0.4 s on two cores.
    """
    t_start = time.perf_counter()
    deviation_direction(scenario)  # validates the maneuver
    maneuver = scenario.maneuver
    omega_max, sigma_min = _lq_rates(scenario)
    if dt_fine is None:
        # 0.036 / omega: about 28 steps per radian of the fastest LQ mode.
        dt_fine = min(DEFAULT_DT_FINE[maneuver], 0.036 / omega_max)
    if margin is None:
        # 8 / sigma: the slowest LQ mode has decayed by e^-8 (its cost by e^-16).
        margin = max(DEFAULT_MARGIN[maneuver], 8.0 / sigma_min)
    if not dt_fine > 0.0 or not margin >= 0.0 or not growth >= 1.0 or not max_step > 0.0:
        raise ProblemError("dt_fine and max_step must be > 0, margin >= 0 and growth >= 1")
    if not scenario.horizon > 0.0:
        raise ProblemError("horizon must be positive")
    n_intr = len(scenario.intruders)
    windows = [keepout_window(scenario, i) for i in range(n_intr)]
    conflict = [i for i, w in enumerate(windows) if w is not None]
    t = reference_grid(
        scenario.horizon,
        [w for w in windows if w is not None],
        float(dt_fine),
        float(margin),
        growth=growth,
        max_step=max_step,
    )
    k_steps = t.size - 1
    if k_steps > _MAX_STEPS:
        raise ProblemError(
            f"reference grid has {k_steps} steps (> {_MAX_STEPS}); raise dt_fine or lower margin"
        )
    nan_traj = (np.full(k_steps + 1, np.nan), np.full(k_steps, np.nan))

    if sides is not None:
        combos = [_normalize_sides(scenario, sides, windows)]
    else:
        if len(conflict) > _MAX_CONFLICTS:
            raise ProblemError(
                f"{len(conflict)} intruders in conflict: too many side combinations "
                f"(2^{len(conflict)}); pass sides explicitly"
            )
        allowed = _SIDES[maneuver]
        combos = []
        for choice in itertools.product(allowed, repeat=len(conflict)):
            combo: list[str | None] = [None] * n_intr
            for i, sd in zip(conflict, choice, strict=True):
                combo[i] = sd
            combos.append(tuple(combo))

    if not conflict:
        none_sides: tuple[str | None, ...] = (None,) * n_intr
        return ReferenceSolution(
            status="optimal",
            cost=0.0,
            sides=none_sides,
            t=t,
            deviation=np.zeros(k_steps + 1),
            control=np.zeros(k_steps),
            candidates=((none_sides, "optimal", 0.0),),
            maneuver=maneuver,
            solve_time=time.perf_counter() - t_start,
        )

    bounds = {i: keepout_bounds(scenario, i, t) for i in conflict}
    tr = ZOHTranscription(scenario, t)
    candidates: list[tuple[tuple[str | None, ...], str, float]] = []
    best: tuple[float, tuple[str | None, ...], np.ndarray] | None = None
    for combo in combos:
        lower = np.full(k_steps + 1, -np.inf)
        upper = np.full(k_steps + 1, np.inf)
        for i in conflict:
            active, lo_i, hi_i = bounds[i]
            if combo[i] in _PLUS_SIDES:
                lower[active] = np.maximum(lower[active], lo_i[active])
            else:
                upper[active] = np.minimum(upper[active], hi_i[active])
        status, cost, z = tr.solve(lower, upper, solver)
        candidates.append((combo, status, cost))
        if status == "optimal" and z is not None and (best is None or cost < best[0]):
            best = (cost, combo, z)

    elapsed = time.perf_counter() - t_start
    if best is None:
        statuses = {c[1] for c in candidates}
        status = "infeasible" if statuses == {"infeasible"} else "solver_error"
        return ReferenceSolution(
            status=status,
            cost=math.nan,
            sides=(None,) * n_intr,
            t=t,
            deviation=nan_traj[0],
            control=nan_traj[1],
            candidates=tuple(candidates),
            maneuver=maneuver,
            solve_time=elapsed,
        )
    cost, combo, z = best
    n = tr.n
    deviation = z[: tr.nx : n] * tr.s[0]
    control = z[tr.nx :] * tr.u_scale
    return ReferenceSolution(
        status="optimal",
        cost=cost,
        sides=combo,
        t=t,
        deviation=deviation,
        control=control,
        candidates=tuple(candidates),
        maneuver=maneuver,
        solve_time=elapsed,
    )
