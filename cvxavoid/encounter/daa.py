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

from dataclasses import dataclass, fields

import numpy as np

__all__ = [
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


def _h(a: np.ndarray) -> np.ndarray:
    return a[..., :2]


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("...i,...i->...", a, b)


def tcpa(s: np.ndarray, v: np.ndarray, clamp: bool = True) -> np.ndarray:
    """Horizontal time of closest approach (s), clamped at 0 as DAIDALUS does unless
    ``clamp=False``; 0 when ``v_h = 0``."""
    sh, vh = _h(np.asarray(s, float)), _h(np.asarray(v, float))
    vv = _dot(vh, vh)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(vv > 0, -_dot(sh, vh) / vv, 0.0)
    return np.maximum(t, 0.0) if clamp else t


def _horizontal_at(s: np.ndarray, v: np.ndarray, t: np.ndarray) -> np.ndarray:
    return np.linalg.norm(_h(s) + t[..., None] * _h(v), axis=-1)


def dcpa(s: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Horizontal distance at :func:`tcpa` (m)."""
    s, v = np.asarray(s, float), np.asarray(v, float)
    return _horizontal_at(s, v, tcpa(s, v))


def hmd(s: np.ndarray, v: np.ndarray, lookahead: float = LOOKAHEAD) -> np.ndarray:
    """Horizontal miss distance: the least horizontal distance within ``[0, lookahead]`` (m)."""
    s, v = np.asarray(s, float), np.asarray(v, float)
    return _horizontal_at(s, v, np.minimum(tcpa(s, v), lookahead))


def vmd(s: np.ndarray, v: np.ndarray, lookahead: float = LOOKAHEAD) -> np.ndarray:
    """Vertical miss distance: the least vertical distance within ``[0, lookahead]`` (m)."""
    sz, vz = np.asarray(s, float)[..., 2], np.asarray(v, float)[..., 2]
    converging = sz * vz < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        reach = np.where(converging, -sz / vz, np.inf)
    at_end = np.abs(sz + lookahead * vz)
    return np.where(converging, np.where(reach <= lookahead, 0.0, at_end), np.abs(sz))


def tcoa(s: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Time to co-altitude ``-s_z / v_z`` (s); NaN when ``v_z = 0`` or it is negative."""
    sz, vz = np.asarray(s, float)[..., 2], np.asarray(v, float)[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(vz != 0, -sz / vz, np.nan)
    return np.where(t >= 0, t + 0.0, np.nan)  # + 0.0 turns -0.0 into 0.0


def taumod(s: np.ndarray, v: np.ndarray, dmod: float | np.ndarray = DMOD) -> np.ndarray:
    """Modified tau ``(DMOD^2 - |s_h|^2) / (s_h . v_h)`` (s); NaN unless ``|s_h| > DMOD`` and
    the pair closes horizontally (``s_h . v_h < 0``)."""
    sh, vh = _h(np.asarray(s, float)), _h(np.asarray(v, float))
    ss, sv = _dot(sh, sh), _dot(sh, vh)
    dmod = np.asarray(dmod, float)
    ok = (ss > dmod**2) & (sv < 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(ok, (dmod**2 - ss) / sv, np.nan)


def _roots_inside(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The open interval where ``a t^2 + b t + c < 0`` (``a >= 0``), unbounded for ``a = 0``.

    Returns ``(lo, hi)``; NaN where the set is empty; ``(-inf, inf)`` when ``a = 0`` and
    ``c < 0``. Roots by the cancellation-free formula.
    """
    disc = b * b - 4.0 * a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        q = -0.5 * (b + np.copysign(np.sqrt(np.maximum(disc, 0.0)), b))
        r1, r2 = q / a, c / q
    lo, hi = np.minimum(r1, r2), np.maximum(r1, r2)
    moving = a > 0
    inside_still = (~moving) & (c < 0)
    lo = np.where(moving & (disc > 0), lo, np.where(inside_still, -np.inf, np.nan))
    hi = np.where(moving & (disc > 0), hi, np.where(inside_still, np.inf, np.nan))
    return lo, hi


def _clip(lo: np.ndarray, hi: np.ndarray, lookahead: float) -> tuple[np.ndarray, np.ndarray]:
    t_in, t_out = np.maximum(lo, 0.0), np.minimum(hi, lookahead)
    empty = ~(t_out > t_in)  # also catches NaN
    return np.where(empty, np.nan, t_in), np.where(empty, np.nan, t_out)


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
    s, v = np.asarray(s, float), np.asarray(v, float)
    r = np.asarray(r, float)
    lo, hi = _roots_inside(_dot(v, v), 2.0 * _dot(s, v), _dot(s, s) - r * r)
    return _clip(lo, hi, lookahead)


def cylinder_window(s: np.ndarray, v: np.ndarray, r, h,
                    lookahead: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
    """Exact loss-of-separation window for a cylinder: ``|s_h + t v_h| < r`` and ``|s_z + t v_z| < h``.

    Parameters and returns as :func:`sphere_window`, with ``h`` the half-height (m).
    """
    s, v = np.asarray(s, float), np.asarray(v, float)
    r, h = np.asarray(r, float), np.asarray(h, float)
    sh, vh = _h(s), _h(v)
    lo_h, hi_h = _roots_inside(_dot(vh, vh), 2.0 * _dot(sh, vh), _dot(sh, sh) - r * r)
    sz, vz = s[..., 2], v[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        a, b = (-h - sz) / vz, (h - sz) / vz
    still = vz == 0
    inside = np.abs(sz) < h
    lo_z = np.where(still, np.where(inside, -np.inf, np.nan), np.minimum(a, b))
    hi_z = np.where(still, np.where(inside, np.inf, np.nan), np.maximum(a, b))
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
    s, v = np.broadcast_arrays(np.asarray(s, float), np.asarray(v, float))
    t = tcpa(s, v)
    return DAAMetrics(
        horizontal_separation=np.linalg.norm(_h(s), axis=-1),
        vertical_separation=np.abs(s[..., 2]),
        horizontal_closure_rate=np.linalg.norm(_h(v), axis=-1),
        vertical_closure_rate=np.abs(v[..., 2]),
        tcpa=t,
        dcpa=_horizontal_at(s, v, t),
        hmd=_horizontal_at(s, v, np.minimum(t, lookahead)),
        vmd=vmd(s, v, lookahead),
        tcoa=tcoa(s, v),
        taumod=taumod(s, v, dmod),
    )
