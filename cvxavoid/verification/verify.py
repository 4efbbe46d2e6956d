"""Independent checks of a planned trajectory (never trust the solver's status).

Everything is recomputed from the SI node values with :mod:`cvxavoid.transcription.lg` and the
channel models, never from the QP's matrices, constraints or duals:

- dynamics residual of the LG collocation equations and of the segment quadrature (continuity);
- boundary conditions (equilibrium on the route at t = 0 and t = T);
- input limits at the LG points, and the input and attitude polynomials between them over
  *continuous* time (a problem when the planner bounds them at every time, ``limit_rtol``);
- the a posteriori mesh error: each segment flown exactly with its own input from its own start
  state (:func:`cvxavoid.transcription.error.segment_errors`), against the planned position;
- minimum separation from every intruder over *continuous* time.

No check uses a dense grid: each is a polynomial per piece, bounded through its Chebyshev
coefficients (a discrete cosine transform of its values: well conditioned at every degree) and
minimized by branch and bound where the bound does not clear it
(:mod:`cvxavoid.verification.polynomial`). On a piece where the own deviation (route frame) and
the intruder's relative position are polynomials of degree p -- an LG segment against a straight
intruder (p = the segment's degree), or a segment cut at the knots of a curved intruder's cubic
Hermite pieces (:class:`~cvxavoid.encounter.paths.SampledPath`, p >= 3) -- the squared distance
is a polynomial of degree 2p; segments whose lower bound stays above the lowest value found are
cleared, the others split and bounded again until the minimum is certified to
``SEPARATION_ATOL`` r (the reported value is attained, and nothing lower by more exists). The
input (degree N - 1) and the attitude (degree N) of each segment are within their limits when
their bounds are; where a bound is not, the polynomial's extremum is computed the same way.

Each check is a compiled kernel with a NumPy twin (tested against it). For the planners' usual
plan -- one channel on a mesh of one degree against straight intruders -- the kernels run in
one compiled call (:func:`_one_pass_loops`: the same kernels in the same order, on tables kept
per mesh and model), the Python between them only where a bound needs its extremum searched.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache, lru_cache

import numpy as np

from cvxavoid._numba import compiled
from cvxavoid.encounter.geometry import RelativePath, RelativeTrack
from cvxavoid.transcription import error
from cvxavoid.transcription.error import node_groups, segment_errors
from cvxavoid.transcription.lg import barycentric_weights, differentiation_matrix, lg_nodes, support_points
from cvxavoid.transcription.model import ChannelModel
from cvxavoid.transcription.trajectory import ChannelTrajectory
from cvxavoid.verification import polynomial
from cvxavoid.verification.polynomial import (
    below,
    chebyshev_matrix,
    chebyshev_s,
    excess_bound,
    margins,
    minimize,
    split_matrix,
    squared_norm_coefficients,
    values_to_coefficients,
)

__all__ = [
    "Verification",
    "verify_plan",
    "deviation_function",
    "dip_times",
    "SEPARATION_RTOL",
    "RESIDUAL_TOL",
    "DENSE_SAMPLES",
]

#: A plan is safe when its continuous-time separation is at least r (1 - SEPARATION_RTOL).
SEPARATION_RTOL = 1e-4
#: The separation minimum is certified to this fraction of r (as an absolute tolerance of
#: ``SEPARATION_ATOL r^2`` on the squared distance: ``SEPARATION_ATOL r / 2`` near r).
SEPARATION_ATOL = 1e-9
#: Relative tolerance on dynamics, continuity and boundary residuals, and on input limits.
RESIDUAL_TOL = 1e-6
#: Relative tolerance of the attitude-limit check (see verify_plan).
ATTITUDE_RTOL = 0.03
#: An input or attitude polynomial whose Chebyshev bounds exceed a limit by at most this
#: fraction of it is reported with that excess (an upper bound), not searched for its extremum.
BOUND_RTOL = 1e-6
#: Samples of a uniform grid over the horizon where a planner wants separations sampled (the
#: SCP's side detection); the verification itself uses no grid.
DENSE_SAMPLES = 20_001
#: Samples of the uniform grid on which :func:`dip_times` looks for separation dips.
DIP_SAMPLES = 2 * DENSE_SAMPLES - 1


@dataclass(frozen=True)
class Verification:
    """Solver-independent verification of one plan.

    Attributes
    ----------
    dynamics_residual : float
        Max collocation defect relative to the state magnitude.
    continuity_residual : float
        Max jump between a segment's quadrature end state and the next segment's start.
    boundary_error : float
        Max deviation-state error at t = 0 and t = T, relative to the state magnitude.
    input_violation : float
        Max excess of an input over its limits at the LG points (N), where they are imposed.
    input_overshoot : float
        Max excess of the input *polynomial* over its limits over continuous time (N); a problem
        when above ``limit_rtol`` of the limit (the default ``bernstein`` inputs bound it at
        every time), otherwise informational (``inputs: nodes`` / ``dense`` impose the limits
        at points only; a tracking controller with saturation in the loop absorbs it). Below
        ``BOUND_RTOL`` of the limit it is the excess of the Chebyshev bounds (an upper
        bound), above it the polynomial's extremum.
    attitude_violation : float
        Max excess of the |roll| / |pitch| polynomial over ``attitude_limit`` over continuous
        time (rad), in the same way; 0 without a limit.
    min_separation, min_separation_time : float
        Over continuous time and all intruders (m, s); inf / nan without intruders.
    separations, separation_times : list of float
        Per-intruder continuous-time minimum (m) and when it occurs (s).
    safe : bool
        ``min_separation >= r (1 - SEPARATION_RTOL)``.
    ok : bool
        Safe and all residuals within tolerance.
    problems : list of str
        What failed, in words.
    segment_errors : list of float
        Per segment of the mesh (of the first channel's, for a several-channel plan: one mesh
        is shared), the largest difference (m) between the planned position and the exact
        response to the planned input from the planned state at the segment's start (the
        largest over the channels).
    mesh_error : float
        The largest of them (m); a problem when above ``mesh_tolerance``.
    """

    dynamics_residual: float
    continuity_residual: float
    boundary_error: float
    input_violation: float
    input_overshoot: float
    attitude_violation: float
    min_separation: float
    min_separation_time: float
    separations: list[float]
    separation_times: list[float]
    safe: bool
    ok: bool
    problems: list[str] = field(default_factory=list)
    segment_errors: list[float] = field(default_factory=list)
    mesh_error: float = 0.0

    def to_dict(self) -> dict:
        """JSON-friendly dict."""
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def _residuals(traj: ChannelTrajectory, model: ChannelModel, groups: list
               ) -> tuple[float, float, float, float]:
    """Collocation defect, continuity jump, boundary error (relative to the state magnitude)
    and input-limit excess at the LG points (``groups``:
    :func:`~cvxavoid.transcription.error.node_groups`); compiled where Numba is installed
    (:func:`_residual_loops`), else :func:`_residuals_numpy`."""
    kernels = _kernels() if polynomial.COMPILED else None
    if kernels is None:
        return _residuals_numpy(traj, model, groups)
    degree = tuple(map(len, traj.inputs))
    xo, uo, gid, Ds, ws = _residual_layout(degree)
    n = traj.terminal_state.size
    if len(groups) == 1:  # the stacked values, as they are laid out segment by segment
        X, U = groups[0][2].reshape(-1, n), groups[0][3].ravel()
    else:
        X, U = np.concatenate(traj.states), np.concatenate(traj.inputs)
    lo, hi = model.input_bounds
    return kernels[0](X, U, xo, uo, gid, Ds, ws, model.A, model.B[:, 0].copy(),
                      np.asarray(traj.breaks, float), np.asarray(traj.terminal_state, float), float(lo),
                      float(hi))


@lru_cache(maxsize=64)
def _residual_layout(degree: tuple[int, ...]) -> tuple:
    """For :func:`_residual_loops`, per mesh (segment degrees): the segments' offsets into the
    stacked support-point and LG-point values (one past the last at the end), their degree
    group, and per group the differentiation matrix and the LG weights (padded)."""
    N = np.array(degree)
    xo = np.concatenate([[0], np.cumsum(N + 1)])
    uo = np.concatenate([[0], np.cumsum(N)])
    kinds = sorted(set(degree))
    gid = np.array([kinds.index(d) for d in degree])
    top = max(kinds)
    Ds, ws = np.zeros((len(kinds), top, top + 1)), np.zeros((len(kinds), top))
    for g, d in enumerate(kinds):
        Ds[g, :d, : d + 1] = differentiation_matrix(d)
        ws[g, :d] = lg_nodes(d)[1]
    out = (xo, uo, gid, Ds, ws)
    for x in out:
        x.setflags(write=False)
    return out


def _residual_loops(X, U, xo, uo, gid, Ds, ws, A, B, breaks, terminal, lo, hi):  # pragma: no cover
    """:func:`_residuals_numpy` in loops (compiled with Numba; the same steps up to round-off),
    segment by segment on the stacked node values ``X`` (support points, n) and ``U`` (LG
    points), ``B`` the input column."""
    n = X.shape[1]
    scale = np.zeros(n)
    for r in range(X.shape[0]):
        for i in range(n):
            scale[i] = max(scale[i], abs(X[r, i]))
    floor = 1e-12 * max(scale.max(), 1.0)
    for i in range(n):
        scale[i] = max(scale[i], floor)
    hf = np.empty((Ds.shape[1], n))
    dx = np.empty((Ds.shape[1], n))
    dyn = cont = viol = 0.0
    S = len(gid)
    for s in range(S):
        g, x0, u0 = gid[s], xo[s], uo[s]
        N = uo[s + 1] - u0
        h = 0.5 * (breaks[s + 1] - breaks[s])
        for k in range(N):  # h f(X, U) at the LG points
            u = U[u0 + k]
            viol = max(viol, lo - u, u - hi)
            for i in range(n):
                acc = 0.0
                for j in range(n):
                    acc += X[x0 + 1 + k, j] * A[i, j]
                hf[k, i] = (acc + u * B[i]) * h
        dx[:N] = 0.0  # D X at the LG points: each sum in the twin's order, the sums side by side
        for m in range(N + 1):
            for k in range(N):
                c = Ds[g, k, m]
                for i in range(n):
                    dx[k, i] += c * X[x0 + m, i]
        for k in range(N):
            for i in range(n):
                dyn = max(dyn, abs(dx[k, i] - hf[k, i]) / scale[i])
        for i in range(n):
            acc = 0.0
            for k in range(N):
                acc += ws[g, k] * hf[k, i]
            nxt = X[xo[s + 1], i] if s + 1 < S else terminal[i]
            cont = max(cont, abs(X[x0, i] + acc - nxt) / scale[i])
    bc = 0.0
    for i in range(n):
        bc = max(bc, abs(X[0, i]) / scale[i], abs(terminal[i]) / scale[i])
    return dyn, cont, bc, viol


def _lagrange_loops(t, breaks, nodes, weights, counts, values, gid):  # pragma: no cover - numba
    """:func:`_evaluator`'s evaluation in loops (compiled with Numba; the twin is its NumPy
    path): at each time, its segment's polynomial through ``values[segment, :m]`` at the
    ``m = counts[g]`` ``nodes[g]`` of the segment's group ``g = gid[segment]``, by the second
    barycentric formula (a point on a node takes that node's value)."""
    out = np.empty(len(t))
    last = len(breaks) - 2
    for p in range(len(t)):
        lo, hi = 0, last  # the segment: the last break <= t (the first / last outside)
        while lo < hi:
            mid = (lo + hi + 1) // 2
            if breaks[mid] <= t[p]:
                lo = mid
            else:
                hi = mid - 1
        s, g = lo, gid[lo]
        a = breaks[s]
        x = 2.0 * (t[p] - a) / (breaks[s + 1] - a) - 1.0
        num = den = 0.0
        hit = -1
        for j in range(counts[g]):
            d = x - nodes[g, j]
            if d == 0.0:
                hit = j
                break
            w = weights[g, j] / d
            num += w * values[s, j]
            den += w
        out[p] = values[s, hit] if hit >= 0 else num / den
    return out


def _track_loops(dev, mid, half, q0, w):  # pragma: no cover - compiled by numba
    """The Chebyshev coefficients (segments, 2p + 1) of the squared distance to a straight
    track ``q0 + w t`` on each segment, from the own deviation's (``dev``: segments, p + 1, 3)
    (compiled with Numba; the twin is :func:`squared_norm_coefficients` of the difference):
    the difference's coefficients, then ``T_i T_j = (T_(i+j) + T_|i-j|) / 2``."""
    S, m, _ = dev.shape
    out = np.zeros((S, 2 * m - 1))
    g = np.empty((m, 3))
    for s in range(S):
        for k in range(m):
            for c in range(3):
                g[k, c] = dev[s, k, c]
        for c in range(3):
            g[0, c] -= q0[c] + mid[s] * w[c]
            g[1, c] -= half[s] * w[c]
        for i in range(m):
            for j in range(m):
                v = 0.5 * (g[i, 0] * g[j, 0] + g[i, 1] * g[j, 1] + g[i, 2] * g[j, 2])
                out[s, i + j] += v
                out[s, abs(i - j)] += v
    return out


@cache  # fixed per process: one look-up per call on the hot path
def _kernels():
    """``(_residual_loops, _lagrange_loops, _track_loops, _distance_loops)`` compiled
    (:func:`cvxavoid._numba.compiled`), or None when Numba is not installed."""
    global _lagrange_jit
    if compiled(_lagrange_loops) is None:
        return None
    _lagrange_jit = compiled(_lagrange_loops)  # called by _distance_loops
    return compiled(_residual_loops), _lagrange_jit, compiled(_track_loops), compiled(_distance_loops)


def _distance_loops(t, breaks, nodes, weights, counts, values, gid, axis, q0, w):  # pragma: no cover
    """The squared distance to a straight track ``q0 + w t`` of a plan on one channel
    (``axis``) at times ``t``, its deviation by :func:`_lagrange_loops` (compiled with Numba;
    the twin is :meth:`_Pieces._distance`'s NumPy path, the same steps)."""
    d = _lagrange_jit(t, breaks, nodes, weights, counts, values, gid)
    out = np.empty(len(t))
    for p in range(len(t)):
        acc = 0.0
        for c in range(3):
            g = q0[c] + t[p] * w[c]
            if c == axis:
                g -= d[p]
            acc += g * g
        out[p] = acc
    return out


_lagrange_jit = _lagrange_loops  # compiled once :func:`_kernels` has run


def _one_pass_loops(X, U, terminal, state, alim, QW, axis, atol, limits, res, err, bounds,
                    sep):  # pragma: no cover
    """The whole verification of a one-channel plan on a mesh of one degree against straight
    intruders in one compiled call (Numba): the steps of :func:`_checks` in the same order on
    the same values (its results to the last bit; :func:`_checks` runs the kernels one by one
    with NumPy between them, or their NumPy twins).

    ``X`` (S, N + 1, n) and ``U`` (S, N) are the node values per segment (C order),
    ``state`` the attitude state's column (-1: no attitude check) and ``alim`` its limit,
    ``QW`` (tracks, 2, 3) the straight intruders' ``q0`` and ``w``, ``axis`` the channel's,
    ``atol`` the separation's tolerance on the squared distance, ``limits`` the module's
    constants as :func:`_checks` reads them (``ROUND_RTOL, SPLIT_PARTS, MAX_ROUNDS,
    MAX_PIECES`` of :mod:`~cvxavoid.verification.polynomial`). The tables
    (:func:`_one_pass_tables`): ``res`` the residuals' (:func:`_residual_loops`), ``err`` the
    mesh error's (:func:`~cvxavoid.transcription.error._error_loops`), ``bounds`` the input
    and attitude bounds' (:func:`~cvxavoid.verification.polynomial._excess_loops`: the input
    limits, per family the matrix of the Chebyshev coefficients on the segments' quarters
    (:func:`_quarters`), the Bernstein matrix, its column sum, whether it applies and the
    derivative matrix), ``sep`` the separation's (:func:`_state_chebyshev`,
    :func:`_track_loops`, :func:`~cvxavoid.verification.polynomial._minimize_loops`,
    :func:`_distance_loops`). The products of node values and matrices are NumPy's
    (``np.dot``: the same BLAS as ``@``).

    Returns ``(dynamics, continuity, boundary, input violation, segment errors, mesh error,
    input excess bound, attitude excess bound, separations, their times)``: the excess bounds
    as :func:`~cvxavoid.verification.polynomial.excess_bound` gives them (-inf without an
    attitude check), the separations (m) as
    :func:`~cvxavoid.verification.polynomial.minimize` certifies them.
    """
    S, N1, n = X.shape
    xo, uo, gid, Ds, ws, A, B, breaks, lo, hi = res
    dyn, cont, bc, viol = _residual_jit(X.reshape((S * N1, n)), U.reshape(S * (N1 - 1)), xo, uo, gid, Ds, ws,
                                        A, B, breaks, terminal, lo, hi)
    seg = _error_jit(err[0], err[1], err[2], X, U, 0)
    rr, parts, rounds, pieces = limits
    ilo, ihi, Kin, Min, muin, hullin, Din, Katt, Matt, muatt, hullatt, Datt = bounds
    c_in = np.dot(U, Kin).reshape((-1, N1 - 1))
    worst_in = _excess_jit(c_in, ilo, ihi, Min, muin, hullin, Din, rr, rr * (N1 - 1))  # q + 1 = N
    worst_att = -np.inf
    if state >= 0:
        c_att = np.dot(np.ascontiguousarray(X[:, :, state]), Katt).reshape((-1, N1))
        worst_att = _excess_jit(c_att, -alim, alim, Matt, muatt, hullatt, Datt, rr, rr * N1)  # q + 1 = N + 1
    C, mid, half, a, b, m, Ms, mus, hulls, Dq, mds, Ss, nodes, weights, counts, g0 = sep
    values = np.ascontiguousarray(X[:, :, 0])
    dev = np.zeros((S, N1, 3))
    dev[:, :, axis] = np.dot(values, C)
    seps = np.empty(QW.shape[0])
    times = np.empty(QW.shape[0])
    for k in range(QW.shape[0]):
        q0, w = QW[k, 0], QW[k, 1]
        c = _track_jit(dev, mid, half, q0, w)
        _, value, where, tries, left_low, left_mid = _minimize_jit(
            c, m, g0, a, b, Ms, mus, hulls, Dq, mds, Ss, parts, atol, np.nan, rounds, pieces, rr)
        if len(tries):  # the candidates evaluated exactly (minimize's last steps)
            v = _distance_jit(tries, breaks, nodes, weights, counts, values, g0, axis, q0, w)
            j = np.argmin(v)
            if v[j] < value:
                value, where = v[j], tries[j]
        if len(left_low):
            j = np.argmin(left_low)
            if left_low[j] < value - atol:
                value, where = left_low[j], left_mid[j]
        seps[k] = np.sqrt(value)
        times[k] = where
    return dyn, cont, bc, viol, seg, seg.max(), worst_in, worst_att, seps, times


_residual_jit = _residual_loops  # compiled once :func:`_one_pass_kernel` has run
_error_jit = _excess_jit = _track_jit = _minimize_jit = _distance_jit = None


@cache  # fixed per process
def _one_pass_kernel():
    """:func:`_one_pass_loops` compiled, the kernels it calls bound first to the globals it
    reads; None when Numba is not installed."""
    global _residual_jit, _error_jit, _excess_jit, _track_jit, _minimize_jit, _distance_jit
    kernels, bounds = _kernels(), polynomial._kernel()
    if kernels is None or bounds is None:
        return None
    _residual_jit, _track_jit, _distance_jit = kernels[0], kernels[2], kernels[3]
    _minimize_jit, _excess_jit = bounds
    _error_jit = error._error_kernel()
    return compiled(_one_pass_loops)


#: :func:`_one_pass_tables` of recent meshes (a planner's re-solves share one).
_TABLES: OrderedDict = OrderedDict()
_TABLE_CACHE = 16


def _limits() -> tuple:
    """The constants of :mod:`~cvxavoid.verification.polynomial` that :func:`_one_pass_loops`
    reads, as they are now (the kernel-by-kernel path reads them at each call too)."""
    return polynomial.ROUND_RTOL, polynomial.SPLIT_PARTS, polynomial.MAX_ROUNDS, polynomial.MAX_PIECES


def _one_pass_tables(model: ChannelModel, breaks: np.ndarray, N: int) -> tuple:
    """The tables of :func:`_one_pass_loops` (``res, err, bounds, sep``) on a mesh of degree
    N, and the input bounds' tolerance (:func:`_bound_tol`); built from the same cached pieces
    as :func:`_checks` and kept per mesh and model (never per encounter)."""
    key = (model.A.tobytes(), model.B.tobytes(), model.input_bounds, breaks.tobytes(), N)
    out = _TABLES.get(key)
    if out is not None:
        _TABLES.move_to_end(key)
        return out
    S = len(breaks) - 1
    breaks = np.array(breaks, dtype=float)
    breaks.setflags(write=False)
    lo, hi = (float(x) for x in model.input_bounds)
    # copies of the model's arrays (the key is their content)
    res = (*_residual_layout((N,) * S), model.A.copy(), model.B[:, 0].copy(), breaks, lo, hi)
    _, _, Et, which, Pt = error._error_operators(model, breaks, (N,) * S, error.ERROR_POINTS, 0)[0]
    families = []
    for q, kind in ((N - 1, "inputs"), (N, "states")):  # the input (degree N - 1) and a state (N)
        families += [_quarters(N, kind), *polynomial._excess_tables(q)]
    bounds = (lo, hi, *families)
    a, b = breaks[:-1], breaks[1:]
    sep = (_state_chebyshev(N), 0.5 * (a + b), 0.5 * (b - a), a, b, *polynomial._packed((2 * N,)),
           *_one_group_tables(N, "states", S))
    out = (res, (Et, which, Pt), bounds, sep), _bound_tol(lo, hi)
    _TABLES[key] = out
    if len(_TABLES) > _TABLE_CACHE:
        _TABLES.popitem(last=False)
    return out


def _residuals_numpy(traj: ChannelTrajectory, model: ChannelModel, groups: list
                     ) -> tuple[float, float, float, float]:
    """:func:`_residuals` in NumPy, segments of equal degree at once (the twin of
    :func:`_residual_loops`)."""
    n = traj.terminal_state.size
    scale = np.abs(groups[0][2]).reshape(-1, n).max(axis=0)
    for _, _, X, _ in groups[1:]:
        scale = np.maximum(scale, np.abs(X).reshape(-1, n).max(axis=0))
    scale = np.maximum(scale, 1e-12 * max(scale.max(), 1.0))
    lo, hi = model.input_bounds
    n_seg = len(traj.states)
    half_h = 0.5 * np.diff(traj.breaks)
    starts = np.empty((n_seg + 1, n))  # each segment's start state, then X_f
    ends = np.empty((n_seg, n))  # each segment's end state by quadrature
    starts[n_seg] = traj.terminal_state
    dyn = viol = 0.0
    for N, segs, X, U in groups:
        h = half_h[segs, None, None]
        hf = X[:, 1:] @ model.A.T  # h f(X, U) at the LG points
        hf += U[:, :, None] * model.B[:, 0]
        hf *= h
        defect = np.matmul(differentiation_matrix(N), X)
        defect -= hf
        dyn = max(dyn, float((np.abs(defect).reshape(-1, n).max(axis=0) / scale).max()))
        ends[segs] = X[:, 0] + np.matmul(lg_nodes(N)[1], hf)
        starts[segs] = X[:, 0]
        viol = max(viol, float(lo - U.min()), float(U.max() - hi))
    cont = float((np.abs(ends - starts[1:]).max(axis=0) / scale).max())
    bc = float(max((np.abs(starts[0]) / scale).max(), (np.abs(traj.terminal_state) / scale).max()))
    return dyn, cont, bc, viol


def deviation_function(trajs: Mapping[int, ChannelTrajectory]):
    """``dev(t) -> (len(t), 3)`` deviation in route axes from per-axis channel trajectories."""

    def dev(t: np.ndarray) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        out = np.zeros((len(t), 3))
        for axis, traj in trajs.items():
            out[:, axis] = traj.deviation_at(t)
        return out

    return dev


def _evaluator(traj: ChannelTrajectory, groups: list, kind: str, column: int = 0
               ) -> Callable[[np.ndarray], np.ndarray]:
    """``f(t)``: the node polynomial of each segment at times ``t`` (s), evaluated exactly from
    the node values (``groups``: :func:`~cvxavoid.transcription.error.node_groups`): the inputs
    through the LG points (``kind="inputs"``) or state ``column`` through the support points
    (``"states"``). At a break, the later segment's polynomial. Compiled
    (:func:`_lagrange_loops`, its tables laid out on the first call) where Numba is installed;
    else the trajectory's own evaluation (:meth:`ChannelTrajectory.states_at` /
    :meth:`~ChannelTrajectory.inputs_at`, the same second barycentric formula)."""
    packed: list = []  # the compiled evaluation's: nodes, weights, counts, values, groups

    def compiled_tables() -> list:
        """The compiled evaluation's arguments after the times."""
        if not packed:
            nodes = [_nodes(N, kind) for N, _, _, _ in groups]
            values = [U if kind == "inputs" else X[:, :, column] for _, _, X, U in groups]
            packed.extend([traj.breaks, *_packed_values(nodes, values, groups, len(traj.breaks) - 1, kind)])
        return packed

    def f(t: np.ndarray) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        kernels = _kernels() if polynomial.COMPILED else None
        if kernels is not None:
            return kernels[1](t, *compiled_tables())
        return traj.inputs_at(t) if kind == "inputs" else traj.states_at(t, column)

    f.compiled_tables = compiled_tables
    return f


@lru_cache(maxsize=64)
def _one_group_tables(N: int, kind: str, n_seg: int) -> tuple:
    """:func:`_packed_values`' tables that depend on the mesh alone, on a mesh of one degree N
    (``n_seg`` segments): the nodes and weights (one row), their count, the segments' group."""
    x, w = _nodes(N, kind)
    out = (x[None, :].copy(), w[None, :].copy(), np.array([len(x)]), np.zeros(n_seg, dtype=np.int64))
    for a in out:
        a.setflags(write=False)
    return out


def _packed_values(nodes: list, values: list, groups: list, n_seg: int, kind: str) -> list:
    """:func:`_lagrange_loops`'s tables: each group's nodes and weights, padded, their
    counts, each segment's values (padded) and group."""
    if len(groups) == 1:
        x, w, counts, gid = _one_group_tables(groups[0][0], kind, n_seg)
        return [x, w, counts, np.ascontiguousarray(values[0]), gid]
    top = max(len(x) for x, _ in nodes)
    X, W, V = np.zeros((len(nodes), top)), np.zeros((len(nodes), top)), np.zeros((n_seg, top))
    gid = np.empty(n_seg, dtype=np.int64)
    for g, ((x, w), v, (_, segs, _, _)) in enumerate(zip(nodes, values, groups, strict=True)):
        X[g, : len(x)], W[g, : len(x)] = x, w
        V[segs, : v.shape[1]], gid[segs] = v, g
    out = [X, W, np.array([len(x) for x, _ in nodes]), V, gid]
    for a in out[:3] + out[4:]:  # as :func:`_one_group_tables` gives them (one specialization)
        a.setflags(write=False)
    return out


@lru_cache(maxsize=64)
def _state_chebyshev(N: int) -> np.ndarray:
    """``C`` (N + 1, N + 1): ``X @ C`` are the Chebyshev coefficients on a degree-N segment of
    the state polynomial through its values ``X`` at the support points (rows)."""
    C = chebyshev_matrix(support_points(N)).T.copy()
    C.setflags(write=False)
    return C


@lru_cache(maxsize=64)
def _nodes(N: int, kind: str) -> tuple[np.ndarray, np.ndarray]:
    """The local nodes of a degree-N segment's inputs (LG points) or states (support points),
    and their barycentric weights."""
    x = lg_nodes(N)[0] if kind == "inputs" else support_points(N)
    return x, barycentric_weights(x)


def dip_times(
    trajs: Mapping[int, ChannelTrajectory],
    tracks: Sequence[RelativeTrack | RelativePath],
    safety_distance: float,
    horizon: float,
    rtol: float,
) -> list[np.ndarray]:
    """Per intruder, the times of a uniform ``DIP_SAMPLES``-point grid over [0, T] at which the
    separation is below ``r (1 - rtol)`` (and the middle of every dip too short to hold one of
    them): where a planner re-samples its keep-out (both the one-sided planner and the
    free-maneuver SCP use it). The dips are found exactly, per piece, as in the verification
    (:func:`cvxavoid.verification.polynomial.below`); only the grid is sampled."""
    pieces = _Pieces(trajs, horizon)
    grid = np.linspace(0.0, horizon, DIP_SAMPLES)
    level = (safety_distance * (1 - rtol)) ** 2
    out = []
    for track in tracks:
        times = []
        groups, f = pieces.squared_distance(track)
        for s0, s1 in below(groups, level, f):
            inside = grid[np.searchsorted(grid, s0, side="right"):np.searchsorted(grid, s1, side="left")]
            times.append(inside if len(inside) else np.array([0.5 * (s0 + s1)]))
        out.append(np.concatenate(times) if times else np.zeros(0))
    return out


@lru_cache(maxsize=64)
def _quarters(N: int, kind: str) -> np.ndarray:
    """``K`` (q + 1, 4 (q + 1)): ``(V @ K).reshape(-1, q + 1)`` are the Chebyshev coefficients,
    on the four quarters of each segment, of the polynomial through the node values ``V``
    (segments, q + 1) of a degree-N segment: the inputs at the N LG points (``kind="inputs"``,
    q = N - 1) or a state at the N + 1 support points (``"states"``, q = N)."""
    x = lg_nodes(N)[0] if kind == "inputs" else support_points(N)
    K = chebyshev_matrix(x).T @ split_matrix(len(x) - 1, 4)
    K.setflags(write=False)
    return K


def _channel_groups(traj: ChannelTrajectory, groups: list, kind: str, column: int = 0):
    """Per degree, the Chebyshev coefficients on the quarters of each segment (the planner's
    Bernstein pieces, whose ends are where a saturated input touches its limit) of the input
    polynomial (``kind="inputs"``) or of state ``column``'s polynomial (``"states"``), from the
    node values (``groups``: :func:`~cvxavoid.transcription.error.node_groups`):
    ``[(coef (4 segments, q + 1), starts, ends), ...]``, the quarters' starts and ends (s) as a
    callable (most verifications never need them)."""
    out = []
    for N, segs, X, U in groups:
        V = U if kind == "inputs" else X[:, :, column]

        def edges(segs=segs):
            a, b = traj.breaks[segs], traj.breaks[segs + 1]
            e = a[:, None] + (b - a)[:, None] * _QUARTERS
            e[:, -1] = b  # the segments' own ends, exactly
            return e[:, :-1].ravel(), e[:, 1:].ravel()

        out.append(((V @ _quarters(N, kind)).reshape(-1, V.shape[1]), edges))
    return out


_QUARTERS = np.arange(5) / 4


def _excess(groups, evaluate: Callable[[np.ndarray], np.ndarray], lo: float, hi: float) -> float:
    """Largest excess (>= 0) of a piecewise polynomial (``groups``: its Chebyshev coefficients
    per piece, as :func:`_channel_groups` gives them) over ``[lo, hi]`` over continuous time.

    The margin ``min(hi - P, P - lo)`` is minimized at once over both limits
    (:func:`~cvxavoid.verification.polynomial.minimize`: both margins' pieces, floor 0).
    Where the Chebyshev bounds (:func:`~cvxavoid.verification.polynomial.excess_bound`) exceed
    the limits by at most ``BOUND_RTOL`` of the limit, that excess of the bounds is returned (a
    rigorous upper bound, e.g. a solver's tolerance on a saturated input); otherwise the
    polynomial's extremum, certified to ``BOUND_RTOL`` of the limit (0 when it is within).
    """
    tol = _bound_tol(lo, hi)
    worst = max(excess_bound(c, lo, hi) for c, _ in groups)
    if worst <= tol:
        return max(worst, 0.0)
    margin = []
    for c, edges in groups:
        a, b = edges()
        margin.append((margins(c, lo, hi), np.concatenate([a, a]), np.concatenate([b, b])))

    def value(t):
        p = evaluate(t)
        return np.minimum(hi - p, p - lo)

    low = minimize(margin, value, floor=0.0, atol=tol)
    return 0.0 if low is None else max(-low[0], 0.0)


def _bound_tol(lo: float, hi: float) -> float:
    """``BOUND_RTOL`` of the smaller nonzero limit (of 1 when both are 0): within it, an excess
    of the Chebyshev bounds is reported as it is (:func:`_excess`)."""
    return BOUND_RTOL * min(abs(x) for x in (lo, hi) if x) if (lo or hi) else BOUND_RTOL


class _Pieces:
    """The pieces on which the own deviation and an intruder's relative position are both
    polynomials, with the Chebyshev coefficients of the squared distance on each.

    For a straight intruder the pieces are the segments of the union of the channels' meshes
    (degree: the largest segment degree there); a curved one
    (:class:`~cvxavoid.encounter.geometry.RelativePath`) cuts them at its cubic Hermite knots,
    restricted to the time it is in the airspace (degree at least 3). The own deviation is
    evaluated once per set of pieces and shared by the intruders that use it.
    """

    def __init__(self, trajs: Mapping[int, ChannelTrajectory], horizon: float,
                 nodes: Mapping[int, list] | None = None) -> None:
        self.trajs = trajs
        if nodes is None:
            nodes = {axis: node_groups(tr) for axis, tr in trajs.items()}
        self.nodes = nodes
        # the deviation per channel from its node values (:func:`_evaluator`), shared with the
        # exact squared distance (:meth:`_distance`)
        self._parts = [(axis, _evaluator(tr, nodes[axis], "states")) for axis, tr in trajs.items()]
        if len(trajs) == 1:
            self.breaks = next(iter(trajs.values())).breaks
        else:
            self.breaks = np.unique(np.concatenate([tr.breaks for tr in trajs.values()] or [[0.0, horizon]]))
        self.horizon = horizon
        self._straight = None

    def dev(self, t: np.ndarray) -> np.ndarray:
        """The own deviation (len(t), 3) at times ``t`` (s), as :func:`deviation_function`."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        out = np.zeros((len(t), 3))
        for axis, f in self._parts:
            out[:, axis] = f(t)
        return out

    def _on_one_mesh(self):
        """Where every channel has the same segments and degrees (the planners' plans): per
        degree ``(a, b, mid, half, dev)`` with ``dev`` (segments, N + 1, 3) the Chebyshev
        coefficients of the own deviation on each segment, straight from the node values (the
        state polynomial through the support points, degree N); else None."""
        trajs = list(self.trajs.values())
        if not trajs or any(len(tr.breaks) != len(trajs[0].breaks)
                            or not np.array_equal(tr.breaks, trajs[0].breaks)
                            or [len(u) for u in tr.inputs] != [len(u) for u in trajs[0].inputs]
                            for tr in trajs[1:]):
            return None
        groups = self.nodes
        breaks = trajs[0].breaks
        out = []
        for i, (N, segs, _, _) in enumerate(next(iter(groups.values()))):
            C = _state_chebyshev(N)
            dev = np.zeros((len(segs), N + 1, 3))
            for axis, g in groups.items():
                dev[:, :, axis] = g[i][2][:, :, 0] @ C
            whole = len(segs) == len(breaks) - 1  # one degree: the breaks as they are
            a, b = (breaks[:-1], breaks[1:]) if whole else (breaks[segs], breaks[segs + 1])
            out.append((a, b, 0.5 * (a + b), 0.5 * (b - a), dev))
        return out

    def _layout(self, cuts: np.ndarray, min_degree: int):
        a, b = cuts[:-1], cuts[1:]
        mid = 0.5 * (a + b)
        degree = np.full(len(a), min_degree)
        for tr in self.trajs.values():
            seg = np.clip(np.searchsorted(tr.breaks, mid, side="right") - 1, 0, len(tr.inputs) - 1)
            degree = np.maximum(degree, np.array([len(u) for u in tr.inputs])[seg])
        groups = []
        for p in np.unique(degree):
            sel = np.flatnonzero(degree == p)
            t = a[sel, None] + chebyshev_s(int(p))[None, :] * (b - a)[sel, None]
            groups.append((a[sel], b[sel], t, self.dev(t.ravel()).reshape(*t.shape, 3)))
        return groups

    def squared_distance(self, track) -> tuple[list, Callable[[np.ndarray], np.ndarray]]:
        """``(groups, f)`` for :func:`~cvxavoid.verification.polynomial.minimize`: the pieces'
        Chebyshev coefficients of the squared distance to ``track``, and the squared distance
        itself (exact evaluation)."""
        if isinstance(track, RelativePath):
            lo, hi = max(track.path.span[0], 0.0), min(track.path.span[1], self.horizon)
            if lo > hi:
                return [], track.held
            knots = track.path.t[(track.path.t > lo) & (track.path.t < hi)]
            inner = self.breaks[(self.breaks > lo) & (self.breaks < hi)]
            cuts = np.unique(np.concatenate([[lo, hi], inner, knots]))
            layout = self._layout(cuts, 3) if len(cuts) > 1 else []
            rel = track.held
        else:
            if self._straight is None:
                self._straight = self._on_one_mesh() or self._layout(self.breaks, 1)
            layout, rel = self._straight, track.at
            if len(layout[0]) == 5:  # on one mesh: the track's coefficients are q0 + w mid, w half
                kernels = _kernels() if polynomial.COMPILED else None
                q0, w = np.asarray(track.q0, dtype=float), np.asarray(track.w, dtype=float)
                groups = []
                for a, b, mid, half, dev in layout:
                    if kernels is not None:
                        groups.append((kernels[2](dev, mid, half, q0, w), a, b))
                        continue
                    G = dev.copy()
                    G[:, 0] -= q0 + mid[:, None] * w
                    G[:, 1] -= half[:, None] * w
                    groups.append((squared_norm_coefficients(G), a, b))
                return groups, self._distance(rel, track)
        groups = []
        for a, b, t, dev in layout:
            G = values_to_coefficients(dev - rel(t))
            groups.append((squared_norm_coefficients(G), a, b))
        return groups, self._distance(rel)

    def _distance(self, rel: Callable[[np.ndarray], np.ndarray], straight: RelativeTrack | None = None
                  ) -> Callable[[np.ndarray], np.ndarray]:
        """The squared distance to ``rel`` (exact evaluation; ``straight``: the track, when
        ``rel`` is its ``at``)."""
        parts = self._parts
        kernels = _kernels() if polynomial.COMPILED else None
        if kernels is not None and straight is not None and len(parts) == 1:  # one compiled pass
            axis, ev = parts[0]
            q0, w = np.asarray(straight.q0, dtype=float), np.asarray(straight.w, dtype=float)

            def f_compiled(t: np.ndarray) -> np.ndarray:
                t = np.atleast_1d(np.asarray(t, dtype=float))
                return kernels[3](t, *ev.compiled_tables(), axis, q0, w)

            return f_compiled

        def f_nodes(t: np.ndarray) -> np.ndarray:  # rel - dev in place: the same squares, fewer steps
            t = np.atleast_1d(np.asarray(t, dtype=float))
            g = rel(t)
            for axis, ev in parts:
                g[:, axis] -= ev(t)
            return np.einsum("ij,ij->i", g, g)

        return f_nodes


def verify_plan(
    trajs: Mapping[int, ChannelTrajectory],
    models: Mapping[int, ChannelModel],
    tracks: Sequence[RelativeTrack],
    safety_distance: float,
    horizon: float,
    attitude_limit: float | None = None,
    *,
    limit_rtol: float | None = None,
    mesh_tolerance: float | None = None,
) -> Verification:
    """Verify a plan given per-axis channel trajectories and their models.

    Parameters
    ----------
    trajs, models : mapping axis -> ChannelTrajectory / ChannelModel
        The maneuver channels (axis 0 along-track, 1 lateral, 2 vertical).
    tracks : sequence of RelativeTrack
        Every intruder relative to the planned route.
    safety_distance, horizon : float
        r (m) and T (s).
    attitude_limit : float, optional
        Bound on roll / pitch (rad), checked over continuous time with relative tolerance
        ``ATTITUDE_RTOL``: a planner that imposes it at points only (the support points and
        uniform points of each segment) lets the polynomial ring slightly between them at the
        bound's junctions (measured up to 2.5 % on the bundled encounters with a 0.3 rad limit).
    limit_rtol : float, optional
        When the planner bounds the input and attitude polynomials at every time (Bernstein
        rows), the relative tolerance of both over continuous time (instead of
        ``ATTITUDE_RTOL``; the input overshoot is then a problem too).
    mesh_tolerance : float, optional
        Largest acceptable mesh error (m); None: the error is reported only.
    """
    checks = _one_pass(trajs, models, tracks, safety_distance, attitude_limit)
    if checks is None:
        checks = _checks(trajs, models, tracks, safety_distance, horizon, attitude_limit)
    dyn, cont, bc, viol, seg_err, mesh_error, overshoot, att, seps, times = checks
    if seps:
        k = 0 if len(seps) == 1 else int(np.argmin(seps))
        min_sep, min_t = seps[k], times[k]
    else:
        min_sep, min_t = float("inf"), float("nan")
    safe = min_sep >= safety_distance * (1 - SEPARATION_RTOL)
    problems = []
    if not safe:
        problems.append(f"separation {min_sep:.6g} m at t = {min_t:.4g} s is below r = {safety_distance:g} m")
    if dyn > RESIDUAL_TOL:
        problems.append(f"dynamics residual {dyn:.2e} exceeds {RESIDUAL_TOL:g}")
    if cont > RESIDUAL_TOL:
        problems.append(f"continuity residual {cont:.2e} exceeds {RESIDUAL_TOL:g}")
    if bc > RESIDUAL_TOL:
        problems.append(f"boundary error {bc:.2e} exceeds {RESIDUAL_TOL:g}")
    if viol > 0.0 or overshoot > 0.0:  # (never a problem at or below 0: the scale is >= 0)
        bound_scale = max((max(abs(x) for x in models[a].input_bounds) for a in models), default=1.0)
        if viol > RESIDUAL_TOL * bound_scale:
            problems.append(f"input limits exceeded by {viol:.2e} N")
        if limit_rtol is not None and overshoot > limit_rtol * bound_scale:
            problems.append(f"input polynomial exceeds its limits by {overshoot:.2e} N between the LG points")
    att_rtol = ATTITUDE_RTOL if limit_rtol is None else limit_rtol
    if attitude_limit is not None and att > att_rtol * attitude_limit:
        problems.append(f"attitude limit exceeded by {att:.2e} rad")
    if mesh_tolerance is not None and mesh_error > mesh_tolerance:
        problems.append(
            f"mesh error {mesh_error:.2e} m (a segment flown exactly with its own input) exceeds "
            f"{mesh_tolerance:.2e} m"
        )
    return Verification(
        dyn,
        cont,
        bc,
        viol,
        overshoot,
        att,
        float(min_sep),
        float(min_t),
        seps,
        times,
        safe,
        not problems,
        problems,
        seg_err.tolist() if seg_err is not None else [],
        mesh_error,
    )


def _checks(trajs, models, tracks, safety_distance, horizon, attitude_limit) -> tuple:
    """The checks of :func:`verify_plan` on any plan: ``(dynamics, continuity, boundary, input
    violation, segment errors, mesh error, input overshoot, attitude violation, separations,
    times)``, kernel by kernel (the NumPy twins where Numba is not installed);
    :func:`_one_pass` does the same in one compiled call where it applies."""
    nodes = {axis: node_groups(traj) for axis, traj in trajs.items()}  # stacked once
    dyn = cont = bc = viol = 0.0
    for axis, traj in trajs.items():
        d, c, b, v = _residuals(traj, models[axis], nodes[axis])
        dyn, cont, bc, viol = max(dyn, d), max(cont, c), max(bc, b), max(viol, v)
    seg_err = None
    for axis, traj in trajs.items():
        e = segment_errors(traj, models[axis], groups=nodes[axis])
        seg_err = e if seg_err is None or len(seg_err) != len(e) else np.maximum(seg_err, e)
    mesh_error = float(seg_err.max()) if seg_err is not None and len(seg_err) else 0.0
    overshoot = att = 0.0
    for axis, traj in trajs.items():
        lo, hi = models[axis].input_bounds
        overshoot = max(overshoot, _excess(_channel_groups(traj, nodes[axis], "inputs"),
                                           _evaluator(traj, nodes[axis], "inputs"), lo, hi))
        state = None if attitude_limit is None else models[axis].attitude_state  # roll / pitch, by name
        if state is not None:
            att = max(att, _excess(_channel_groups(traj, nodes[axis], "states", state),
                                   _evaluator(traj, nodes[axis], "states", state),
                                   -attitude_limit, attitude_limit))
    pieces = _Pieces(trajs, horizon, nodes)
    seps, times = [], []
    for track in tracks:
        # to 1e-9 r: the squared distance within 1e-9 r^2 near r
        value, tm = minimize(*pieces.squared_distance(track), atol=SEPARATION_ATOL * safety_distance**2)
        seps.append(float(np.sqrt(value)))
        times.append(tm)
    return dyn, cont, bc, viol, seg_err, mesh_error, overshoot, att, seps, times


def _one_pass(trajs, models, tracks, safety_distance, attitude_limit) -> tuple | None:
    """:func:`_checks` by :func:`_one_pass_loops` (one compiled call, the same kernels) for a
    one-channel plan on a mesh of one degree against straight intruders, where Numba is
    installed; else None. Where an input or attitude bound exceeds its limit by more than
    ``BOUND_RTOL``, the extremum is searched as :func:`_checks` does (:func:`_excess`)."""
    if len(trajs) != 1 or not (polynomial.COMPILED and error.COMPILED):
        return None
    ((axis, traj),) = trajs.items()
    X, U, N = traj.stacked()  # as node_groups stacks them
    if N is None:  # not a mesh of one degree
        return None
    QW = np.empty((len(tracks), 2, 3))  # row by row: cheaper than np.array's discovery of a nested list
    for k, tr in enumerate(tracks):
        if isinstance(tr, RelativePath):
            return None
        QW[k, 0], QW[k, 1] = tr.q0, tr.w
    kernel = _one_pass_kernel()
    if kernel is None:
        return None
    S = len(traj.inputs)
    model = models[axis]
    tables, tol_in = _one_pass_tables(model, traj.breaks, N)
    state = None if attitude_limit is None else model.attitude_state
    dyn, cont, bc, viol, seg_err, mesh_error, worst_in, worst_att, seps, times = kernel(
        np.ascontiguousarray(X).reshape(S, N + 1, -1), np.ascontiguousarray(U).reshape(S, N),
        np.asarray(traj.terminal_state, dtype=float), -1 if state is None else state,
        0.0 if state is None else float(attitude_limit), QW, axis, SEPARATION_ATOL * safety_distance**2,
        _limits(), *tables)
    overshoot = max(worst_in, 0.0)
    if worst_in > tol_in:  # beyond the bounds' allowance: the extremum
        lo, hi = model.input_bounds
        groups = node_groups(traj)
        overshoot = _excess(_channel_groups(traj, groups, "inputs"), _evaluator(traj, groups, "inputs"),
                            lo, hi)
    att = 0.0 if state is None else max(worst_att, 0.0)
    if state is not None and worst_att > _bound_tol(-attitude_limit, attitude_limit):
        groups = node_groups(traj)
        att = _excess(_channel_groups(traj, groups, "states", state),
                      _evaluator(traj, groups, "states", state), -attitude_limit, attitude_limit)
    return dyn, cont, bc, viol, seg_err, mesh_error, overshoot, att, seps.tolist(), times.tolist()
