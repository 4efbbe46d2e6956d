"""Keep-out bounds at sample times, valid between the samples as well.

On a side with sign ``s`` the keep-out of one intruder is ``s (d(t) - b(t)) >= 0`` with
``b = c + s rho`` (see :mod:`cvxavoid.geometry`). The QP imposes it at sample times only.
Between two samples the deviation is, to second order, the chord of its sample values, while
``b`` is concave for ``s = +1`` (convex for ``s = -1``) and lies beyond its own chord by up to
``e`` on that interval. Imposing ``s (d_j - b_j) >= e_j`` with ``e_j`` the larger chord error of
the two intervals next to sample j makes the chord of ``d`` clear ``b`` everywhere; what is
left is the deviation's own curvature, ``|d''| dt^2 / 8`` (micrometres at the default spacing),
which the continuous-time verification measures.

The sample just outside each window also gets a bound (with ``rho = 0`` there), so the
intervals straddling the window edges are covered without knowing the edge times.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from cvxavoid.geometry import KeepOut

__all__ = ["side_bounds", "SUBSAMPLES"]

#: Points per sample interval at which the chord error of the bound is evaluated.
SUBSAMPLES = 24


def _one_side(ko: KeepOut, sign: int, t: np.ndarray, compensate: bool) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the samples constrained by ``ko`` and their (compensated) bounds (m)."""
    inside = np.flatnonzero((t >= ko.t_in) & (t <= ko.t_out))
    if not compensate:
        return inside, ko.bound(t[inside], sign)
    if inside.size == 0:
        # window between two samples: bound both neighbours
        j = np.searchsorted(t, ko.t_in)
        inside = np.array([i for i in (j - 1, j) if 0 <= i < len(t)], dtype=int)
    else:
        lo, hi = inside[0], inside[-1]
        inside = np.arange(max(lo - 1, 0), min(hi + 1, len(t) - 1) + 1)
    ts = t[inside]
    b = ko.bound(ts, sign)
    if len(ts) == 1:
        return inside, b
    frac = np.linspace(0.0, 1.0, SUBSAMPLES + 2)[1:-1]
    sub = ts[:-1, None] + frac[None, :] * np.diff(ts)[:, None]
    in_window = (sub >= ko.t_in) & (sub <= ko.t_out)
    chord = b[:-1, None] + frac[None, :] * np.diff(b)[:, None]
    gap = sign * (ko.bound(sub, sign) - chord)
    err = np.max(np.where(in_window, gap, 0.0), axis=1).clip(min=0.0)
    e = np.zeros(len(ts))
    e[:-1] = err
    e[1:] = np.maximum(e[1:], err)
    # a small relative cushion for the finite sub-sampling of the chord error
    return inside, b + sign * 1.05 * e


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
    lo = np.full(len(t), -free)
    hi = np.full(len(t), free)
    for k, sign in assignment.items():
        idx, b = _one_side(keepouts[k], sign, t, compensate)
        if sign > 0:
            lo[idx] = np.maximum(lo[idx], b)
        else:
            hi[idx] = np.minimum(hi[idx], b)
    return lo, hi
