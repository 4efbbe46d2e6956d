"""Keep-out bounds at sample times, valid between the samples as well.

On a side with sign ``s`` the keep-out of one intruder is ``s (d(t) - b(t)) >= 0`` with
``b = c + s rho`` (see :mod:`cvxavoid.encounter.geometry`). The QP imposes it at sample times only.
Between two samples the deviation is, to second order, the chord of its sample values, while
``b`` is concave for ``s = +1`` (convex for ``s = -1``) and lies beyond its own chord by up to
``e`` on that interval (for a straight intruder exactly, in closed form:
:meth:`~cvxavoid.encounter.geometry.KeepOut.chord_gap`). Imposing ``s (d_j - b_j) >= e_j`` with
``e_j`` the larger chord error of the two intervals next to sample j makes the chord of ``d``
clear ``b`` everywhere; what is
left is the deviation's own curvature, ``|d''| dt^2 / 8`` (micrometres at the default spacing),
which the continuous-time verification measures.

The sample just outside each window also gets a bound (with ``rho = 0`` there), so the
intervals straddling the window edges are covered without knowing the edge times. When the
edge is itself a sample (a fresh discretization samples every window's ends), no interval
straddles it and the sample beside it is left free: bounding it by the centre ``c`` there
asked the plan to clear the intruder's path before the window opens, by ``|c'|`` times the
spacing (3.7 m for a 74 m/s intruder at the default spacing, +6 % in J).

A maneuvering intruder (:class:`~cvxavoid.encounter.geometry.PathKeepOut`) has a centre ``c``
that is not linear in t. Then ``s (b - chord(b)) = s (c - chord(c)) + (rho - chord(rho))``, and
``|c - chord(c)| <= h^2 max|c''| / 8`` on an interval of length ``h``
(:meth:`~cvxavoid.encounter.geometry.KeepOut.center_chord_error`, from the path's exact
second-derivative bound). Adding that term to the ``rho`` compensation bounds the chord error
of either side, so one compensation still serves both sides; for a straight intruder the term
is exactly 0 and the bounds are unchanged.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from functools import cache, lru_cache

import numpy as np

from cvxavoid._numba import compiled
from cvxavoid.encounter.geometry import KeepOut

__all__ = ["side_bounds", "SampledKeepOuts", "warm_up"]


def _sample(
    ko: KeepOut, t: np.ndarray, compensate: bool, compiled: bool = False
) -> tuple[slice, np.ndarray, np.ndarray, np.ndarray]:
    """The samples constrained by ``ko`` (a slice of ``t``), the centre ``c`` there, the
    (compensated) half-width, so that side ``s`` is bounded by ``c + s * half`` (m), and the
    exact half-width ``rho`` there.

    The chord error of ``b = c + s rho`` does not depend on the side: ``c`` is linear in t, so
    ``s (b - chord(b)) = rho - chord(rho)`` (:meth:`~cvxavoid.encounter.geometry.KeepOut.
    chord_gap`, in closed form for a straight intruder), and one compensation serves both sides.
    ``compiled``: for a straight intruder, the same numbers from :func:`_straight_loops`
    compiled by Numba (if installed), in one call.
    """
    kernel = _kernel() if compiled and compensate and type(ko) is KeepOut else None
    if kernel is not None:
        axis = ko.axis
        q0, w = ko.track.floats
        start, stop, c, half, rho = kernel(t, ko.t_in, ko.t_out, q0[axis], w[axis],
                                           *ko.s2_coefficients, ko.radius**2)
        return slice(start, stop), c, half, rho
    # samples j0 .. j1 - 1 lie in [t_in, t_out]
    j0, j1 = int(np.searchsorted(t, ko.t_in, side="left")), int(np.searchsorted(t, ko.t_out, side="right"))
    if not compensate:
        ts = t[j0:j1]
        rho = ko.half_width(ts)
        return slice(j0, j1), ko.center(ts), rho, rho
    # bound the neighbours just outside the window too (a window between two samples bounds
    # both), unless the edge is a sample: no interval then straddles it
    start = j0 if j0 < len(t) and t[j0] == ko.t_in else max(j0 - 1, 0)
    stop = j1 if j1 > 0 and t[j1 - 1] == ko.t_out else min(j1, len(t) - 1) + 1
    inside = slice(start, stop)
    ts = t[inside]
    rho = ko.half_width(ts)
    if len(ts) == 1:
        return inside, ko.center(ts), rho, rho
    err = ko.chord_gap(ts, rho)
    e = np.zeros(len(ts))
    e[:-1] = err
    e[1:] = np.maximum(e[1:], err)
    # the centre's chord error (0 for a straight intruder) is an exact bound too
    return inside, ko.center(ts), rho + e + ko.center_chord_error(ts), rho


def _straight_loops(t, t_in, t_out, q, w, a, b, c, r2):  # pragma: no cover - compiled by Numba
    """:func:`_sample` with ``compensate`` for a straight intruder (centre ``q + w t``,
    ``s2 = a t^2 + b t + c``, ``r2 = r^2``) at sorted ``t``, in loops: the rows ``start, stop``
    (the window's samples and their neighbours), and there :meth:`KeepOut.center`,
    :meth:`KeepOut.half_width` plus the larger :meth:`KeepOut.chord_gap` of the intervals on
    either side, and :meth:`KeepOut.half_width` (the same operations in the same order, for
    Numba: one call instead of some thirty NumPy ones)."""
    j0 = np.searchsorted(t, t_in, side="left")
    j1 = np.searchsorted(t, t_out, side="right")
    start = j0 if j0 < t.shape[0] and t[j0] == t_in else max(j0 - 1, 0)
    stop = j1 if j1 > 0 and t[j1 - 1] == t_out else min(j1, t.shape[0] - 1) + 1
    ts = t[start:stop]
    n = ts.shape[0]
    center = np.empty(n)
    half = np.empty(n)
    for j in range(n):
        center[j] = q + ts[j] * w
        v = r2 - (c + ts[j] * (b + ts[j] * a))
        half[j] = np.sqrt(v) if v > 0.0 else 0.0
    rho = half.copy()
    depth = r2 - c + (b * b / (4.0 * a) if a > 0.0 else 0.0)
    if a <= 0.0 or depth <= 0.0 or n < 2:
        return start, stop, center, half, rho
    mid, reach = -0.5 * b / a, np.sqrt(depth / a)
    tiny = np.finfo(np.float64).tiny
    for j in range(n - 1):
        m = (rho[j + 1] - rho[j]) / max(ts[j + 1] - ts[j], tiny)
        lo, hi = max(ts[j], t_in), min(ts[j + 1], t_out)
        if lo > hi:
            continue
        s = min(max(mid - m * (reach / np.sqrt(a + m * m)), lo), hi)
        v = r2 - (c + s * (b + s * a))
        gap = (np.sqrt(v) if v > 0.0 else 0.0) - rho[j] - m * (s - ts[j])
        if gap > 0.0:
            half[j] = max(half[j], rho[j] + gap)
            half[j + 1] = max(half[j + 1], rho[j + 1] + gap)
    return start, stop, center, half, rho


def _kernel():
    """:func:`_straight_loops` compiled (:func:`cvxavoid._numba.compiled`), or None when Numba
    is not installed (then NumPy computes the same numbers)."""
    return compiled(_straight_loops)


def _bound_loops(rows, start, c, half, unit, sign):  # pragma: no cover - compiled by Numba
    """:meth:`SampledKeepOuts.bounds`'s update of one keep-out, in place, in a loop: on
    ``rows[start : start + len(c)]`` the larger of each row and ``(c + half) / unit`` for
    ``sign > 0``, the smaller of each row and ``(c - half) / unit`` otherwise, as
    ``np.maximum`` / ``np.minimum`` do it (a NaN wins, a tie keeps the row): one call instead
    of five NumPy ones."""
    for j in range(c.shape[0]):
        r = rows[start + j]
        if sign > 0:
            v = (c[j] + half[j]) / unit
            if v > r or v != v:
                rows[start + j] = v
        else:
            v = (c[j] - half[j]) / unit
            if v < r or v != v:
                rows[start + j] = v


def _bound_kernel():
    """:func:`_bound_loops` compiled, or None when Numba is not installed (then NumPy)."""
    return compiled(_bound_loops)


class SampledKeepOuts:
    """Keep-outs sampled once at sorted times ``t``; bounds for any side assignment.

    Each keep-out is sampled (and its chord error computed) the first time an assignment uses
    it, for both sides at once, so a side search pays for it once per encounter.

    Parameters
    ----------
    keepouts : sequence of KeepOut
    t : ndarray
        Sorted sample times (s).
    compensate : bool
        See :func:`side_bounds`.
    finer : ndarray, optional
        More sample times: each keep-out gets the bounds that sampling ``t`` and ``finer``
        together gives it, at the times of ``t`` only (a sample of ``t`` that the finer sampling
        no longer bounds, e.g. one beside a window whose edge is in ``finer``, is left free).
        Each row gets the smaller of its compensation in ``t`` and in the finer sampling, so these
        bounds are a relaxation of both samplings' bounds on the rows of ``t``: a QP on the rows
        of ``t`` with them gives a lower bound on the cost of the finer sampling, and tells what
        sampling ``t`` alone costs a plan. Needs ``compensate``.
    compiled : bool
        Compensate straight intruders with the Numba kernel (the same numbers; see
        :func:`_sample`). The fast path asks for it; the plain path does not import Numba.
    """

    def __init__(
        self, keepouts: Sequence[KeepOut], t: np.ndarray, compensate: bool = True,
        finer: np.ndarray | None = None, compiled: bool = False,
    ) -> None:
        if finer is not None and not compensate:
            raise ValueError("finer: needs compensate=True")
        self.keepouts = keepouts
        self.t = np.asarray(t, dtype=float)
        self.compensate = compensate
        self.compiled = compiled
        self._own: dict[int, tuple] = {}  # each keep-out's sampling of t
        self._sampled: dict[int, tuple] = {}  # what bounds() imposes: the own or the finer one
        #: the caller's bounds derived from these, by assignment (this object serves one encounter)
        self.memo: dict = {}
        self._union = None if finer is None else np.union1d(self.t, np.asarray(finer, dtype=float))

    def refined(self, finer: np.ndarray) -> SampledKeepOuts:
        """These keep-outs on the same times with ``finer`` (see the class), sharing this
        object's sampling of ``t``, so that a keep-out already sampled here is not sampled again."""
        out = SampledKeepOuts(self.keepouts, self.t, self.compensate, finer, self.compiled)
        out._own = self._own
        return out

    def _own_sample(self, k: int) -> tuple:
        if k not in self._own:
            self._own[k] = _sample(self.keepouts[k], self.t, self.compensate, self.compiled)
        return self._own[k]

    def _sample(self, k: int) -> tuple:
        if self._union is None:
            return self._own_sample(k)
        ko = self.keepouts[k]
        idx, _, half, _ = _sample(ko, self._union, True, self.compiled)
        tu = self._union[idx]
        # the rows of t among these times: every time of t in their range (the union holds all
        # of t), a range inside the rows of t's own sampling (whose ends are in the union too)
        rows = slice(int(np.searchsorted(self.t, tu[0], side="left")),
                     int(np.searchsorted(self.t, tu[-1], side="right")))
        ts = self.t[rows]
        mine, c, half_t, rho = self._own_sample(k)
        # splitting an interval at a window edge can raise the compensation beside it (the chord
        # from rho = 0 at the edge is steeper): the smaller of the two keeps this a relaxation
        own = slice(rows.start - mine.start, rows.stop - mine.start)
        return rows, c[own], np.minimum(half[np.searchsorted(tu, ts)], half_t[own]), rho[own]

    def excess(self, k: int, weights: np.ndarray) -> float:
        """``sum_j weights_j (half_j - rho_j)`` over the rows of ``t`` that keep-out ``k``
        bounds: the nonnegative ``weights`` (one per time of ``t``) times how far its
        compensated half-width exceeds its exact half-width ``rho`` (m), which is at most what
        any finer sampling (:meth:`refined`) can lower the bound of a row of the window by
        (every sampling compensates such a row to at least ``rho``). ``inf`` when a row
        beside the window, which a finer sampling can leave free, has a positive weight.
        Needs ``compensate``."""
        if not self.compensate:
            raise ValueError("excess: needs compensate=True")
        idx, _, half, rho = self._own_sample(k)
        ko, w, t = self.keepouts[k], weights[idx], self.t
        # the rows of the window are consecutive: only the first and the last can be beside it
        if idx.stop > idx.start and ((t[idx.start] < ko.t_in and w[0] > 0.0)
                                     or (t[idx.stop - 1] > ko.t_out and w[-1] > 0.0)):
            return float("inf")
        return float(w @ (half - rho))

    def bounds(
        self, assignment: Mapping[int, int], free: float, unit: float = 1.0, read_only: bool = False
    ) -> tuple[np.ndarray, np.ndarray]:
        """``lo, hi`` at the sample times, in units of ``unit`` metres (the same numbers as
        the bounds in metres divided by ``unit``); see :func:`side_bounds`. ``read_only``:
        return read-only arrays, a side that no keep-out bounds being a shared constant row."""
        free_lo, free_hi = _free_rows(len(self.t), free / unit)  # -free / unit == -(free / unit)
        kernel = _bound_kernel() if self.compiled and self.compensate else None
        lo = hi = None
        for k, sign in assignment.items():
            if k not in self._sampled:
                self._sampled[k] = self._sample(k)
            idx, c, half, _ = self._sampled[k]
            if sign > 0:
                lo = rows = free_lo.copy() if lo is None else lo
            else:
                hi = rows = free_hi.copy() if hi is None else hi
            if kernel is not None and type(self.keepouts[k]) is KeepOut:  # _sample's kernel's arrays
                kernel(rows, idx.start, c, half, unit, 1 if sign > 0 else -1)
            elif sign > 0:
                rows = rows[idx]
                np.maximum(rows, (c + half) / unit, out=rows)
            else:
                rows = rows[idx]
                np.minimum(rows, (c - half) / unit, out=rows)
        if not read_only:
            return (free_lo.copy() if lo is None else lo), (free_hi.copy() if hi is None else hi)
        for rows in (lo, hi):
            if rows is not None:
                rows.setflags(write=False)
        return (free_lo if lo is None else lo), (free_hi if hi is None else hi)


@lru_cache(maxsize=16)
def _free_rows(count: int, free: float) -> tuple[np.ndarray, np.ndarray]:
    """``count`` times ``-free`` and ``count`` times ``free``, read-only (shared): the rows that
    no keep-out bounds (they depend on the sample count and the planner's scales only)."""
    lo, hi = np.full(count, -free), np.full(count, free)
    lo.setflags(write=False)
    hi.setflags(write=False)
    return lo, hi


@cache  # once per process: a planner's copies (Planner._with) build again
def warm_up() -> bool:
    """Compile (or load from Numba's cache) the compensation kernel on a tiny input, so that
    the first solve is not charged for it. Returns whether it is compiled."""
    kernel = _kernel()
    if kernel is not None:
        _, _, c, half, _ = kernel(np.array([0.0, 1.0]), 0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0)
        _bound_kernel()(np.zeros(2), 0, c, half, 1.0, 1)  # the types SampledKeepOuts.bounds passes
    return kernel is not None


def side_bounds(
    keepouts: Sequence[KeepOut],
    assignment: Mapping[int, int],
    t: np.ndarray,
    free: float,
    compensate: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds on the deviation (m) at sorted sample times ``t``.

    Parameters
    ----------
    keepouts : sequence of KeepOut
        Keep-outs by position in the sequence.
    assignment : mapping
        Position in ``keepouts`` -> side sign (+1 / -1); keep-outs not in it are not imposed.
    t : ndarray
        Sorted sample times (s).
    free : float
        Magnitude used for "no bound".
    compensate : bool
        Add the chord-error compensation and bound the samples next to each window (default).
        False imposes the exact bound at the samples inside the windows only (the paper's
        node-only constraint when the samples are the collocation points).

    Returns
    -------
    lo, hi : ndarray
        ``lo <= d(t) <= hi``; with several intruders, the largest lower and smallest upper bound.
    """
    return SampledKeepOuts(keepouts, t, compensate).bounds(assignment, free)
