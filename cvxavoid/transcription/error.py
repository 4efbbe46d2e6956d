"""A posteriori mesh error estimate: each segment flown exactly with its own input.

The channel model is linear, ``x' = A x + B u``, and on a segment the planned input is the
polynomial through its N LG values (degree N - 1). Its exact response from the planned state at
the segment's start is flown from one comparison point to the next by the variation of
constants: the state by the exact step ``expm(h/2 A d)``, the input's contribution by a
Gauss-Legendre rule on the step that is exact for a chain of integrators (every channel here:
the integrand is then a polynomial), with the input at the Gauss points by barycentric
interpolation from its LG values -- well conditioned at every degree. The error of a segment is
the largest difference between this exact position and the planned position polynomial on
``ERROR_POINTS`` uniform points of the segment (at least ``2 (N + n) + 1`` at degree N, n
states, to resolve the error polynomial at high degree). It is the a posteriori estimate of
Patterson, Hager and Rao (GPOPS-II, 2015) with the ODE integration made exact.

:func:`refine_mesh` turns the estimates into a new mesh (hp: raise the degree where the
segment's error suggests a few more points suffice, split where it does not).
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Sequence
from functools import lru_cache

import numpy as np
import scipy.linalg as sla

from cvxavoid._numba import compiled
from cvxavoid.transcription.lg import interpolation_matrix, lg_nodes, support_points
from cvxavoid.transcription.mesh import Mesh
from cvxavoid.transcription.model import ChannelModel
from cvxavoid.transcription.trajectory import ChannelTrajectory

__all__ = ["segment_errors", "node_groups", "refine_mesh", "ERROR_POINTS", "MAX_DEGREE", "MIN_DEGREE"]

#: Uniform points per segment (ends included) at which exact and planned positions are compared.
ERROR_POINTS = 33
#: Highest degree (LG points per segment) that p refinement raises a segment to; beyond it the
#: segment is split (h refinement).
MAX_DEGREE = 12
#: Degree of the pieces of a split segment.
MIN_DEGREE = 6


def node_groups(traj: ChannelTrajectory) -> list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
    """The node values of ``traj`` stacked per segment degree N (LG points), in increasing N:
    ``[(N, segs, X, U), ...]`` with ``segs`` the segments' indices, ``X`` (segments, N + 1, n)
    the states at the support points and ``U`` (segments, N) the inputs at the LG points
    (one group, the whole mesh, when every segment has the same degree; then possibly views of
    the trajectory's own values: read only)."""
    X, U, N = traj.stacked()  # views of the values a trajectory unpacked on its mesh holds
    if N is not None:
        S = len(traj.inputs)
        return [(N, _every_segment(S), X.reshape(S, N + 1, -1), U.reshape(S, N))]
    degree = np.array([len(u) for u in traj.inputs])
    out = []
    for N in np.unique(degree):
        segs = np.flatnonzero(degree == N)
        out.append((int(N), segs, np.array([traj.states[s] for s in segs]),
                    np.array([traj.inputs[s] for s in segs])))
    return out


@lru_cache(maxsize=64)
def _every_segment(S: int) -> np.ndarray:
    """``arange(S)``, read only: the segments of a mesh of one degree (:func:`node_groups`)."""
    out = np.arange(S)
    out.setflags(write=False)
    return out


def segment_errors(
    traj: ChannelTrajectory, model: ChannelModel, points: int = ERROR_POINTS, state: int = 0,
    groups: list | None = None,
) -> np.ndarray:
    """Per segment, the largest |exact - planned| of state ``state`` (default the position
    deviation, m) over ``points`` uniform times of the segment (ends included; at least
    ``2 (N + n) + 1`` on a segment of degree N, n states), the exact
    response flown from the planned state at the segment's start with the planned input
    polynomial, the planned value from the segment's own state polynomial.

    Both are linear in the segment's node values, through matrices that depend only on the
    mesh (segment lengths and degrees) and the model: they are built once per mesh
    (:func:`_error_operators`) and a re-solve on the same mesh pays only their products.

    Parameters
    ----------
    traj : ChannelTrajectory
        The plan of one channel (SI).
    model : ChannelModel
        Its linear model (SI).
    points : int
        Comparison points per segment (ends included).
    state : int
        Which state to compare (0: position deviation).
    groups : list, optional
        ``node_groups(traj)``, when the caller has them already.

    Returns
    -------
    ndarray, shape (segments,)
    """
    degree = tuple(map(len, traj.inputs))
    ops = _error_operators(model, np.asarray(traj.breaks, dtype=float), degree, points, state)
    groups = node_groups(traj) if groups is None else groups
    kernel = _error_kernel() if COMPILED else None
    out = np.zeros(len(degree))
    for (_, segs, Et, which, Pt), (_, _, X, U) in zip(ops, groups, strict=True):  # both in increasing N
        if kernel is not None:
            out[segs] = kernel(Et, which, Pt, X, U, state)
            continue
        Z = np.concatenate([X[:, 0, :], U], axis=1)  # (segments, n + N): start state and inputs
        exact = np.matmul(Z[:, None, :], Et[which])[:, 0, :]
        out[segs] = np.abs(exact - X[:, :, state] @ Pt).max(axis=1)
    return out


#: Whether :func:`segment_errors` runs its products compiled where Numba is installed (the
#: tests compare the twins).
COMPILED = True


def _error_loops(Et, which, Pt, X, U, state):  # pragma: no cover - compiled by numba
    """Per segment s, the largest |exact - planned| over the comparison points, the exact
    flight ``(X[s, 0], U[s]) @ Et[which[s]]``, the planned state ``X[s, :, state] @ Pt`` (the
    operators transposed: the comparison points contiguous in the inner loops; the NumPy twin
    is in :func:`segment_errors`)."""
    S, N1, n = X.shape
    pts = Et.shape[2]
    out = np.empty(S)
    acc = np.empty(pts)  # exact - planned at the comparison points (independent sums)
    for s in range(S):
        e = Et[which[s]]
        acc[:] = 0.0
        for i in range(n):
            v = X[s, 0, i]
            for j in range(pts):
                acc[j] += e[i, j] * v
        for k in range(N1 - 1):
            v = U[s, k]
            for j in range(pts):
                acc[j] += e[n + k, j] * v
        for k in range(N1):
            v = X[s, k, state]
            for j in range(pts):
                acc[j] -= Pt[k, j] * v
        worst = 0.0
        for j in range(pts):
            worst = max(worst, abs(acc[j]))
        out[s] = worst
    return out


def _error_kernel():
    """:func:`_error_loops` compiled (:func:`cvxavoid._numba.compiled`), or None when Numba is
    not installed."""
    return compiled(_error_loops)


#: Error operators of recent meshes (a planner's re-solves share one).
_OPERATORS: OrderedDict = OrderedDict()
_OPERATOR_CACHE = 16


def _error_operators(
    model: ChannelModel, breaks: np.ndarray, degree: tuple[int, ...], points: int, state: int
):
    """Per degree N: ``(N, segments, Et, which, Pt)`` with ``z @ Et[which[s], :, j]`` state
    ``state`` of the exact flight of segment ``s`` at its j-th comparison point from ``z = (x(-1),
    u_1 .. u_N)`` (the start state and the N LG input values; one ``Et`` per segment length),
    ``Pt`` (N + 1, points) the interpolation from the support points to the comparison points
    (both transposed: the points contiguous; cached per mesh). A degree
    N gets at least ``2 (N + n) + 1`` comparison points (n states): the error is a polynomial
    of degree N + n - 1 for a chain of integrators, and the points must resolve it (33 points
    up to N = 12 on the 4-state channels)."""
    key = (model.A.tobytes(), model.B.tobytes(), breaks.tobytes(), degree, points, state)  # the mesh
    ops = _OPERATORS.get(key)
    if ops is not None:
        _OPERATORS.move_to_end(key)
        return ops
    degree_arr = np.array(degree)
    # segments of one degree and (nearly) one length share the propagator
    rounded = np.round(np.diff(breaks) / 2, 9)
    ops = []
    for N in np.unique(degree_arr):
        segs = np.flatnonzero(degree_arr == N)
        m = model.n_states + int(N)
        pts = max(points, 2 * (int(N) + model.n_states) + 1)
        lengths, which = np.unique(rounded[segs], return_inverse=True)
        Et = np.empty((len(lengths), m, pts))  # one per segment length: small, stays in cache
        for i, hh in enumerate(lengths):
            Et[i] = _flight_rows(model, float(hh), int(N), pts, state).T
        Pt = np.ascontiguousarray(_planned_matrix(int(N), pts).T)
        for x in (Et, which, Pt):
            x.setflags(write=False)
        ops.append((int(N), segs, Et, which, Pt))
    _OPERATORS[key] = ops
    if len(_OPERATORS) > _OPERATOR_CACHE:
        _OPERATORS.popitem(last=False)
    return ops


@lru_cache(maxsize=32)
def _planned_matrix(N: int, points: int) -> np.ndarray:
    """Interpolation from the N + 1 support points to ``points`` uniform local times."""
    L = interpolation_matrix(support_points(N), np.linspace(-1.0, 1.0, points))
    L.setflags(write=False)
    return L


def _flight_rows(model: ChannelModel, half_h: float, n_inputs: int, points: int, state: int) -> np.ndarray:
    """``(points, n + n_inputs)``: row j maps (start state, LG input values) to state ``state``
    of the exact flight at the j-th of ``points`` uniform local times (cached)."""
    return _flight_rows_cached(model.A.tobytes(), model.B.tobytes(), model.n_states, half_h, n_inputs,
                               points, state)


@lru_cache(maxsize=512)
def _flight_rows_cached(A_bytes: bytes, B_bytes: bytes, n: int, half_h: float, n_inputs: int,
                        points: int, state: int) -> np.ndarray:
    """Variation of constants between consecutive comparison points ``tau_j``, step ``d``:

        x(tau_(j+1)) = e^(h/2 A d) x(tau_j) + int_0^d e^(h/2 A (d - r)) h/2 B u(tau_j + r) dr,

    the integral by Gauss-Legendre on the step with Q = (N + n) // 2 + 2 points, the input
    at them by barycentric interpolation from its LG values (stable at every degree). For a
    chain of integrators (A nilpotent: e^(A r) a polynomial of degree < n in r) the integrand
    is a polynomial of degree N + n - 2 < 2Q: the rule is exact. (The former augmented
    exponential carried the input's N derivatives at the segment's start: a Taylor basis that
    loses ~0.8 N digits, 5e16 m of error at N = 41.)"""
    A = np.frombuffer(A_bytes).reshape(n, n)
    B = np.frombuffer(B_bytes).reshape(n, -1)[:, 0]
    d = 2.0 / (points - 1)
    Q = (n_inputs + n) // 2 + 2
    xi, w = np.polynomial.legendre.leggauss(Q)
    r = 0.5 * d * (1.0 + xi)  # Gauss points on [0, d]
    K = np.column_stack([sla.expm(half_h * A * (d - ri)) @ B for ri in r]) * (half_h * 0.5 * d * w)
    step = sla.expm(half_h * A * d)
    tau = np.linspace(-1.0, 1.0, points)
    L = interpolation_matrix(lg_nodes(n_inputs)[0], (tau[:-1, None] + r[None, :]).ravel())
    L = L.reshape(points - 1, Q, n_inputs)
    X = np.zeros((n, n + n_inputs))
    X[:, :n] = np.eye(n)
    rows = np.empty((points, n + n_inputs))
    for j in range(points):
        rows[j] = X[state]
        if j < points - 1:
            X = step @ X
            X[:, n:] += K @ L[j]
    rows.setflags(write=False)
    return rows


def refine_mesh(
    mesh: Mesh,
    errors: Sequence[float],
    tol: float,
    max_degree: int = MAX_DEGREE,
    previous: tuple[Mesh, Sequence[float]] | None = None,
) -> Mesh:
    """hp refinement of the segments whose error exceeds ``tol``.

    A segment of degree N with error e needs, if the error falls spectrally (about a factor N
    per extra point, the rule of Patterson, Hager and Rao 2015), ``P = ceil(log(e / tol) /
    log(N))`` more points: raise its degree to N + P when that stays within ``max_degree``;
    otherwise split it into ``ceil((N + P) / MIN_DEGREE)`` equal pieces (at least 2) of degree
    ``MIN_DEGREE`` (h refinement: the solution is not smooth there, e.g. an input limit
    switching on or off).

    ``previous`` is the mesh and errors of the round before. A segment whose degree that round
    raised (the same breaks) shows its own rate: its error fell by a factor f per added point.
    Where f is below N the rule's assumption failed (the solution is less smooth than it
    assumed), and f replaces N in P; a segment whose error did not fall (f <= 1) is split.
    (A graded segment beside the fine region, carrying the end of an input-saturated maneuver,
    fell from 6 to 4 to 2.4 times the tolerance over three single-point raises, and never met
    it in the rounds allowed.)
    """
    errors = np.asarray(errors, dtype=float)
    before: dict[tuple[float, float], tuple[int, float]] = {}
    if previous is not None:
        prev_mesh, prev_err = previous
        for s, N0 in enumerate(prev_mesh.degrees):
            before[(float(prev_mesh.breaks[s]), float(prev_mesh.breaks[s + 1]))] = (N0, float(prev_err[s]))
    breaks, degrees = [mesh.breaks[0]], []
    for s, N in enumerate(mesh.degrees):
        a, b = mesh.breaks[s], mesh.breaks[s + 1]
        e = errors[s]
        if not e > tol:
            breaks.append(b)
            degrees.append(N)
            continue
        rate = float(max(N, 2))
        N0, e0 = before.get((float(a), float(b)), (N, math.nan))
        if N0 < N and e0 > 0:  # raised last round: its observed rate per added point
            rate = min(rate, (e0 / e) ** (1.0 / (N - N0)))
        if rate > 1.0 + 1e-9:
            P = max(1, math.ceil(math.log(e / tol) / math.log(rate)))
        else:  # raising the degree did not help: split
            P = max_degree + 1 - N
        if N + P <= max_degree:
            breaks.append(b)
            degrees.append(N + P)
        else:
            k = max(2, math.ceil((N + P) / MIN_DEGREE))
            breaks.extend(np.linspace(a, b, k + 1)[1:].tolist())
            degrees.extend([MIN_DEGREE] * k)
    return Mesh(np.asarray(breaks), tuple(degrees))
