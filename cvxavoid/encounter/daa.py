"""Detect-and-avoid metrics with DAIDALUS's definitions, vectorized over many pairs.

DAIDALUS (NASA's reference implementation of RTCA DO-365, github.com/nasa/daidalus) describes a
pair by the relative state ``s = p_own - p_intruder``, ``v = v_own - v_intruder`` (straight
lines), split into horizontal (x, y) and vertical (z) parts. With ``s_h, v_h`` the horizontal
parts and ``s_z, v_z`` the vertical ones:

- horizontal / vertical separation: ``|s_h|``, ``|s_z|``;
- horizontal / vertical closure rate: ``|v_h|``, ``|v_z|``;
- ``tcpa = max(0, -s_h . v_h / |v_h|^2)`` (0 when ``v_h = 0``), ``dcpa = |s_h + tcpa v_h|``;
- ``hmd`` = the least horizontal distance within the lookahead ``[0, T]``
  (``Horizontal.hmd``), ``vmd`` the least vertical one (``Vertical.vmd``: 0 if the aircraft reach
  co-altitude within ``T``, else ``|s_z + T v_z|`` when converging, else ``|s_z|``);
- ``tcoa = -s_z / v_z`` when ``v_z != 0`` and it is ``>= 0`` (else none: NaN);
- ``taumod = (DMOD^2 - |s_h|^2) / (s_h . v_h)`` when ``|s_h| > DMOD`` and ``s_h . v_h < 0`` (else
  none: NaN), the modified tau of DO-365 with ``DMOD`` = :data:`DMOD` by default.

The loss-of-separation windows are exact (closed-form roots, no sampling): the times in
``[0, lookahead]`` at which the straight-line motion is strictly inside a sphere of radius ``r``
(:func:`sphere_window`) or inside a cylinder of radius ``r`` and half-height ``h``
(:func:`cylinder_window`, as DAA well-clear volumes are); NaN where there is none. A tangency
(distance exactly ``r`` at one instant) is not a loss of separation.

Every function takes arrays of shape ``(..., 3)`` (or ``(...)`` for scalars per pair) and
broadcasts; there are no Python loops, so half a million pairs take a few tens of ms
(``benchmarks/encounter_metrics.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

__all__ = [
    "components",
    "pairwise",
    "CHUNK",
    "DMOD",
    "LOOKAHEAD",
    "DAAMetrics",
    "relative_state",
    "tcpa",
    "dcpa",
    "hmd",
    "vmd",
    "tcoa",
    "taumod",
    "daa_metrics",
    "sphere_window",
    "cylinder_window",
]

#: DO-365's DMOD, 0.66 nmi (m): DAIDALUS configuration DO_365B (also its horizontal threshold).
DMOD = 0.66 * 1852.0
#: DAIDALUS's default lookahead time (s) for HMD and VMD.
LOOKAHEAD = 180.0


def relative_state(own_position, own_velocity, intruder_position,
                   intruder_velocity) -> tuple[np.ndarray, np.ndarray]:
    """DAIDALUS's relative state: ``s = own - intruder``, ``v = v_own - v_intruder``.

    Parameters
    ----------
    own_position, own_velocity, intruder_position, intruder_velocity : array_like
        Shape ``(..., 3)``, broadcast against each other.

    Returns
    -------
    s, v : numpy.ndarray
    """
    s = np.asarray(own_position, float) - np.asarray(intruder_position, float)
    v = np.asarray(own_velocity, float) - np.asarray(intruder_velocity, float)
    return np.broadcast_arrays(s, v)


def components(a) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The x, y, z components of ``(..., 3)`` vectors as three contiguous arrays.

    One transposing copy: arithmetic on the strided views ``a[..., i]`` is several times slower
    than on contiguous arrays.
    """
    c = np.ascontiguousarray(np.moveaxis(np.asarray(a, float), -1, 0))
    return c[0], c[1], c[2]


_xyz = components

#: Pairs per block in :func:`pairwise`: the temporaries of a block stay in cache, which halves
#: the time of half a million pairs against one whole-array pass (benchmarks/encounter_metrics.py).
CHUNK = 4096


def pairwise(fn, vectors, scalars=(), chunk: int = CHUNK) -> tuple[np.ndarray, ...]:
    """Evaluate a per-pair kernel block by block over broadcast pairs.

    Parameters
    ----------
    fn : callable
        ``fn(*vectors, *scalars)`` on one block (vectors of shape ``(m, 3)``, scalars of shape
        ``(m,)``) returning a tuple of arrays of shape ``(m,)``.
    vectors : sequence of array_like
        Shape ``(..., 3)``; broadcast together with ``scalars`` to the pairs' shape.
    scalars : sequence of array_like
        Shape ``(...)`` (or scalars).
    chunk : int
        Pairs per block.

    Returns
    -------
    tuple of numpy.ndarray
        ``fn``'s outputs for every pair, of the pairs' shape.
    """
    vectors = [np.asarray(a, float) for a in vectors]
    scalars = [np.asarray(a, float) for a in scalars]
    shape = np.broadcast_shapes(*(a.shape[:-1] for a in vectors), *(a.shape for a in scalars))
    n = math.prod(shape)
    vs = [np.broadcast_to(a, (*shape, 3)).reshape(n, 3) for a in vectors]
    ss = [np.broadcast_to(a, shape).reshape(n) for a in scalars]
    if n <= chunk:
        return tuple(np.asarray(o).reshape(shape) for o in fn(*vs, *ss))
    outs: list[np.ndarray] | None = None
    for i in range(0, n, chunk):
        block = fn(*(a[i:i + chunk] for a in vs), *(a[i:i + chunk] for a in ss))
        if outs is None:
            outs = [np.empty(n, dtype=np.asarray(o).dtype) for o in block]
        for out, o in zip(outs, block, strict=True):
            out[i:i + chunk] = o
    assert outs is not None
    return tuple(o.reshape(shape) for o in outs)


def _tcpa(sx, sy, vx, vy, clamp: bool = True) -> np.ndarray:
    vv = vx * vx + vy * vy
    sv = sx * vx + sy * vy
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.asarray(-sv / vv)
    t[~(vv > 0)] = 0.0
    return np.maximum(t, 0.0, out=t) if clamp else t


def _norm2(x, y) -> np.ndarray:
    return np.sqrt(x * x + y * y)  # np.hypot guards against overflow, at twice the cost


def _horizontal_at(sx, sy, vx, vy, t) -> np.ndarray:
    return _norm2(sx + t * vx, sy + t * vy)


def tcpa(s: np.ndarray, v: np.ndarray, clamp: bool = True) -> np.ndarray:
    """Horizontal time of closest approach (s), clamped at 0 as DAIDALUS does unless
    ``clamp=False``; 0 when ``v_h = 0``."""
    (sx, sy, _), (vx, vy, _) = _xyz(s), _xyz(v)
    return np.asarray(_tcpa(sx, sy, vx, vy, clamp))


def dcpa(s: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Horizontal distance at :func:`tcpa` (m)."""
    (sx, sy, _), (vx, vy, _) = _xyz(s), _xyz(v)
    return _horizontal_at(sx, sy, vx, vy, _tcpa(sx, sy, vx, vy))


def hmd(s: np.ndarray, v: np.ndarray, lookahead: float = LOOKAHEAD) -> np.ndarray:
    """Horizontal miss distance: the least horizontal distance within ``[0, lookahead]`` (m)."""
    (sx, sy, _), (vx, vy, _) = _xyz(s), _xyz(v)
    return _horizontal_at(sx, sy, vx, vy, np.minimum(_tcpa(sx, sy, vx, vy), lookahead))


def _vmd(sz, vz, lookahead: float) -> np.ndarray:
    out = np.asarray(np.abs(sz + lookahead * vz))
    converging = sz * vz < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        reach = -sz / vz
    out[converging & (reach <= lookahead)] = 0.0
    diverging = ~converging
    out[diverging] = np.abs(sz[diverging])
    return out


def vmd(s: np.ndarray, v: np.ndarray, lookahead: float = LOOKAHEAD) -> np.ndarray:
    """Vertical miss distance: the least vertical distance within ``[0, lookahead]`` (m)."""
    return np.asarray(_vmd(np.asarray(_xyz(s)[2]), np.asarray(_xyz(v)[2]), lookahead))


def _tcoa(sz, vz) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.asarray(-sz / vz + 0.0)  # + 0.0 turns -0.0 into 0.0
    t[~(t >= 0)] = np.nan  # also vz = 0: -sz/0 is -inf, inf or nan
    t[vz == 0] = np.nan
    return t


def tcoa(s: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Time to co-altitude ``-s_z / v_z`` (s); NaN when ``v_z = 0`` or it is negative."""
    return np.asarray(_tcoa(np.asarray(_xyz(s)[2]), np.asarray(_xyz(v)[2])))


def _taumod(ss, sv, dmod) -> np.ndarray:
    d2 = np.asarray(dmod, float) ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        tau = np.asarray((d2 - ss) / sv)
    tau[~((ss > d2) & (sv < 0))] = np.nan
    return tau


def taumod(s: np.ndarray, v: np.ndarray, dmod: float | np.ndarray = DMOD) -> np.ndarray:
    """Modified tau ``(DMOD^2 - |s_h|^2) / (s_h . v_h)`` (s); NaN unless ``|s_h| > DMOD`` and
    the pair closes horizontally (``s_h . v_h < 0``)."""
    (sx, sy, _), (vx, vy, _) = _xyz(s), _xyz(v)
    return np.asarray(_taumod(sx * sx + sy * sy, sx * vx + sy * vy, dmod))


def _roots_inside(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The open interval where ``a t^2 + b t + c < 0`` (``a >= 0``), unbounded for ``a = 0``.

    Returns ``(lo, hi)``; NaN where the set is empty; ``(-inf, inf)`` when ``a = 0`` and
    ``c < 0``. Roots by the cancellation-free formula.
    """
    a, b, c = np.broadcast_arrays(a, b, c)
    disc = b * b - 4.0 * a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        q = -0.5 * (b + np.copysign(np.sqrt(np.maximum(disc, 0.0)), b))
        r1, r2 = q / a, c / q
    lo, hi = np.asarray(np.minimum(r1, r2)), np.asarray(np.maximum(r1, r2))
    moving = a > 0
    lo[~(disc > 0)] = np.nan
    hi[~(disc > 0)] = np.nan
    still = ~moving
    lo[still] = np.where(c[still] < 0, -np.inf, np.nan)
    hi[still] = np.where(c[still] < 0, np.inf, np.nan)
    return lo, hi


def _clip(lo: np.ndarray, hi: np.ndarray, lookahead: float) -> tuple[np.ndarray, np.ndarray]:
    t_in, t_out = np.asarray(np.maximum(lo, 0.0)), np.asarray(np.minimum(hi, lookahead))
    empty = ~(t_out > t_in)  # also catches NaN
    t_in[empty] = np.nan
    t_out[empty] = np.nan
    return t_in, t_out


def sphere_window(s: np.ndarray, v: np.ndarray, r,
                  lookahead: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
    """Exact loss-of-separation window for a sphere: ``{t in [0, T] : |s + t v| < r}``.

    Parameters
    ----------
    s, v : numpy.ndarray
        Relative position and velocity, shape ``(..., 3)``.
    r : float or numpy.ndarray
        Radius (m), broadcast over the pairs.
    lookahead : float
        ``T`` (s); default unbounded.

    Returns
    -------
    t_in, t_out : numpy.ndarray
        The window's ends (s); NaN where the pair never loses separation in ``[0, T]``.
    """
    return pairwise(lambda s, v, r: _sphere(s, v, r, lookahead), (s, v), (r,))


def _sphere(s, v, r, lookahead):
    (sx, sy, sz), (vx, vy, vz) = _xyz(s), _xyz(v)
    lo, hi = _roots_inside(vx * vx + vy * vy + vz * vz, 2.0 * (sx * vx + sy * vy + sz * vz),
                           sx * sx + sy * sy + sz * sz - r * r)
    return _clip(lo, hi, lookahead)


def cylinder_window(s: np.ndarray, v: np.ndarray, r, h,
                    lookahead: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
    """Exact loss-of-separation window for a cylinder: ``|s_h + t v_h| < r`` and ``|s_z + t v_z| < h``.

    Parameters and returns as :func:`sphere_window`, with ``h`` the half-height (m).
    """
    return pairwise(lambda s, v, r, h: _cylinder(s, v, r, h, lookahead), (s, v), (r, h))


def _cylinder(s, v, r, h, lookahead):
    (sx, sy, sz), (vx, vy, vz) = _xyz(s), _xyz(v)
    lo_h, hi_h = _roots_inside(vx * vx + vy * vy, 2.0 * (sx * vx + sy * vy), sx * sx + sy * sy - r * r)
    # |sz + t vz| < h  <=>  (vz t + sz)^2 - h^2 < 0: the same quadratic solver, in one dimension
    lo_z, hi_z = _roots_inside(vz * vz, 2.0 * sz * vz, sz * sz - h * h)
    return _clip(np.maximum(lo_h, lo_z), np.minimum(hi_h, hi_z), lookahead)


@dataclass(frozen=True)
class DAAMetrics:
    """DAIDALUS's per-pair metrics (arrays of the pairs' shape, SI; NaN = none, as a blank in
    DAIDALUS's output). See the module docstring for the definitions."""

    horizontal_separation: np.ndarray
    vertical_separation: np.ndarray
    horizontal_closure_rate: np.ndarray
    vertical_closure_rate: np.ndarray
    tcpa: np.ndarray
    dcpa: np.ndarray
    hmd: np.ndarray
    vmd: np.ndarray
    tcoa: np.ndarray
    taumod: np.ndarray

    def as_dict(self) -> dict[str, np.ndarray]:
        """Field name -> array."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


def daa_metrics(s: np.ndarray, v: np.ndarray, lookahead: float = LOOKAHEAD,
                dmod: float | np.ndarray = DMOD) -> DAAMetrics:
    """All of DAIDALUS's metrics of the pairs ``(s, v)`` (see :func:`relative_state`).

    Parameters
    ----------
    s, v : numpy.ndarray
        Relative position and velocity (own minus intruder), shape ``(..., 3)``.
    lookahead : float
        For ``hmd`` and ``vmd`` (s); DAIDALUS's default 180 s.
    dmod : float or numpy.ndarray
        For ``taumod`` (m), broadcast over the pairs; DO-365's 0.66 nmi.

    Returns
    -------
    DAAMetrics
    """
    return DAAMetrics(*pairwise(lambda s, v, d: _metrics(s, v, d, lookahead), (s, v), (dmod,)))


def _metrics(s, v, dmod, lookahead) -> tuple[np.ndarray, ...]:
    """The fields of :class:`DAAMetrics`, in order, for one block of pairs."""
    (sx, sy, sz), (vx, vy, vz) = _xyz(s), _xyz(v)
    t = _tcpa(sx, sy, vx, vy)
    return (_norm2(sx, sy), np.abs(sz), _norm2(vx, vy), np.abs(vz), t,
            _horizontal_at(sx, sy, vx, vy, t), _horizontal_at(sx, sy, vx, vy, np.minimum(t, lookahead)),
            _vmd(sz, vz, lookahead), _tcoa(sz, vz), _taumod(sx * sx + sy * sy, sx * vx + sy * vy, dmod))
