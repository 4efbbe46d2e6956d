"""The paper's normalized relative coordinates (its Section 3, Fig. 3 and eq. (17)).

Relative frame: the intruder sits at the origin and stands still; the own UAV moves with the
relative velocity ``v_r = v_own - v_intruder``. Normalizing ``|v_r|`` to 1 (lengths divided by
``|v_r|``, so they are in seconds) leaves

- ``D_n = D / |v_r|`` -- the normalized distance (s), ``D`` = ``|p_intruder - p_own|``;
- ``r_n = r / |v_r|`` -- the normalized safety interval (s); the paper's ``r = r_n |v_r|``;
- ``alpha`` -- the angle between ``v_r`` and the line of sight (own -> intruder), signed as in
  the paper's Fig. 3 and Table 4: positive when the line of sight lies counter-clockwise of
  ``v_r`` seen from above (own UAV on the +x axis, intruder at the origin: ``v_r`` pointing into
  the upper half-plane). In 3-D its magnitude is the full angle between the two vectors and its
  sign that of the vertical component of ``v_r x los`` (+ when it is 0).

Eq. (17): the straight-line motion loses separation iff ``|alpha| < arcsin(r_n / D_n)``
(:func:`alpha_limit`; 90 degrees when ``D <= r``). With the 3-D angle this is exact for a
sphere of radius ``r``: the relative line passes within ``r`` of the intruder, ahead of the own
UAV, exactly then (``D sin|alpha|`` is the miss distance when ``|alpha| < 90``).

What the two-parameter reduction (D_n, alpha) assumes
-----------------------------------------------------
The planner's keep-out for a one-channel maneuver is ``|d e_k - q(t)| >= r`` with ``q(t)`` the
intruder relative to the own *planned* position in the route frame (along-track, left, up;
:mod:`cvxavoid.encounter.geometry`); only the squared distance ``s2(t)`` in the two axes other
than the maneuver axis ``k`` and the centre ``q_k(t)`` enter.

- Co-altitude encounter, vertical maneuver (the paper's Simulations II and III): ``q_up = 0``
  and ``s2(t) = |v_r|^2 (D_n^2 - 2 D_n cos(alpha) t + t^2)`` -- the keep-out bound
  ``rho(t) = sqrt(r^2 - s2(t))`` is ``|v_r|`` times a function of ``(D_n, alpha, r_n)`` and t
  alone, whatever the own heading or speed and the intruder's velocity. Encounters with the
  same ``(D_n, alpha, r_n)`` have the same keep-out window in time, with bounds proportional to
  ``|v_r|``; with linear dynamics and zero boundary deviation the optimal deviation then scales
  by ``|v_r|`` (cost by ``|v_r|^2``) *as long as the input limits stay inactive* -- an active
  limit, or a safety distance fixed in metres rather than ``r = r_n |v_r|``, adds parameters.
- Lateral maneuver: the other two axes are along-track and up, so ``s2`` involves the
  along-track component of the relative motion and depends on the angle between the own route
  and ``v_r`` (:attr:`Relative.route_angle`), not only on ``(D_n, alpha)``: the lateral problem
  has the parameters ``(D_n, alpha, r_n, route angle)``. It does not depend on the own speed
  beyond ``v_r``.
- Not co-altitude: a vertical offset enters ``s2`` (lateral) or the centre ``q_up`` (vertical);
  then ``(D_n, alpha)`` computed in 3-D still decide *whether* there is a conflict, but no
  longer fix the keep-out in time.

``tests/test_encounter.py`` checks each of these claims on the keep-out bounds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cvxavoid.encounter.daa import components, pairwise
from cvxavoid.scenario import Scenario, Track

__all__ = ["Relative", "relative", "scenario_relative", "pair_coordinates", "alpha_limit",
           "world_states", "route_angle"]


def alpha_limit(distance, safety_distance) -> np.ndarray:
    """Eq. (17)'s limit ``arcsin(r_n / D_n) = arcsin(r / D)`` (rad); ``pi/2`` when ``D <= r``."""
    d, r = np.asarray(distance, float), np.asarray(safety_distance, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(d > r, r / d, 1.0)
    return np.arcsin(ratio)


def route_angle(own_velocity, relative_velocity) -> np.ndarray:
    """Signed horizontal angle from the own route direction to ``v_r`` (rad, counter-clockwise).

    NaN where either horizontal velocity is zero. The lateral maneuver's extra parameter.
    """
    a, b = np.asarray(own_velocity, float), np.asarray(relative_velocity, float)
    cross = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    ang = np.arctan2(cross, a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1])
    zero = (np.hypot(a[..., 0], a[..., 1]) == 0) | (np.hypot(b[..., 0], b[..., 1]) == 0)
    return np.where(zero, np.nan, ang)


@dataclass(frozen=True)
class Relative:
    """Normalized relative coordinates of own-intruder pairs (arrays of the pairs' shape).

    Attributes
    ----------
    line_of_sight : numpy.ndarray
        ``p_intruder - p_own`` (m), shape ``(..., 3)``.
    relative_velocity : numpy.ndarray
        ``v_r = v_own - v_intruder`` (m/s), shape ``(..., 3)``.
    relative_speed : numpy.ndarray
        ``|v_r|`` (m/s).
    distance : numpy.ndarray
        ``D`` (m).
    safety_distance : numpy.ndarray
        ``r`` (m) of each pair (``r_n |v_r|`` when built from a normalized safety).
    D_n, r_n : numpy.ndarray
        ``D / |v_r|`` and ``r / |v_r|`` (s); inf when ``|v_r| = 0``.
    alpha : numpy.ndarray
        Signed angle between ``v_r`` and the line of sight (rad); NaN when ``|v_r| = 0``.
    alpha_limit : numpy.ndarray
        ``arcsin(r_n / D_n)`` (rad), ``pi/2`` when ``D <= r``.
    conflict : numpy.ndarray
        Eq. (17): ``|alpha| < alpha_limit``; for ``|v_r| = 0`` (no relative motion) ``D < r``.
        A pair already within ``r`` that moves apart (``|alpha| >= 90`` deg) has no conflict by
        eq. (17) although it has lost separation now
        (:func:`~cvxavoid.encounter.daa.sphere_window` gives ``t_in = 0``).
    route_angle : numpy.ndarray
        Angle from the own route to ``v_r`` (rad; see :func:`route_angle`).
    """

    line_of_sight: np.ndarray
    relative_velocity: np.ndarray
    relative_speed: np.ndarray
    distance: np.ndarray
    safety_distance: np.ndarray
    D_n: np.ndarray
    r_n: np.ndarray
    alpha: np.ndarray
    alpha_limit: np.ndarray
    conflict: np.ndarray
    route_angle: np.ndarray

    @property
    def relative_position(self) -> np.ndarray:
        """``p_own - p_intruder`` (m): the own UAV in the paper's frame (intruder at the origin);
        DAIDALUS's ``s``. Moves with :attr:`relative_velocity`."""
        return -self.line_of_sight


def relative(own_position, own_velocity, intruder_position, intruder_velocity, *,
             safety_distance=None, normalized_safety=None) -> Relative:
    """Normalized relative coordinates of own-intruder pairs (broadcast over ``(..., 3)``).

    Parameters
    ----------
    own_position, own_velocity, intruder_position, intruder_velocity : array_like
        Shape ``(..., 3)`` (m, m/s).
    safety_distance : float or array_like, optional
        ``r`` (m): then ``r_n = r / |v_r|``.
    normalized_safety : float or array_like, optional
        ``r_n`` (s): then ``r = r_n |v_r|`` (the paper's Simulations II and III). Give exactly
        one of the two.

    Returns
    -------
    Relative
    """
    if (safety_distance is None) == (normalized_safety is None):
        raise ValueError("give exactly one of safety_distance and normalized_safety")
    po, vo = np.asarray(own_position, float), np.asarray(own_velocity, float)
    los = np.asarray(intruder_position, float) - po
    vr = vo - np.asarray(intruder_velocity, float)
    normalized = normalized_safety is not None
    safety = normalized_safety if normalized else safety_distance
    out = pairwise(lambda los, vr, vo, x: _kernel(los, vr, vo, x, normalized), (los, vr, vo), (safety,))
    los, vr = np.broadcast_arrays(los, vr, vo)[:2]
    return Relative(los, vr, *out)


def _kernel(los, vr, vo, safety, normalized: bool) -> tuple[np.ndarray, ...]:
    """The scalar fields of :class:`Relative` (from ``relative_speed`` on) for one block."""
    (lx, ly, lz), (wx, wy, wz) = components(los), components(vr)
    speed = np.sqrt(wx * wx + wy * wy + wz * wz)
    dist = np.sqrt(lx * lx + ly * ly + lz * lz)
    moving = speed > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        if normalized:
            r_n = safety + 0.0
            r = r_n * speed
        else:
            r = safety + 0.0
            r_n = np.where(moving, r / speed, np.inf)
        d_n = np.where(moving, dist / speed, np.inf)
    # v_r x los: its norm and z component give |alpha| (with v_r . los) and the sign
    cx, cy, cz = wy * lz - wz * ly, wz * lx - wx * lz, wx * ly - wy * lx
    mag = np.arctan2(np.sqrt(cx * cx + cy * cy + cz * cz), wx * lx + wy * ly + wz * lz)
    alpha = np.where(moving, np.where(cz < 0, -mag, mag), np.nan)
    limit = alpha_limit(dist, r)
    with np.errstate(invalid="ignore"):
        conflict = np.where(moving, np.abs(alpha) < limit, dist < r)
    return speed, dist, r, d_n, r_n, alpha, limit, conflict, route_angle(vo, vr)


def pair_coordinates(own_position, own_velocity, intruder_position,
                     intruder_velocity) -> tuple[float, float]:
    """``(D_n, alpha)`` of one own-intruder pair, in plain floats: :func:`relative`'s values
    (same formulas, same operations) for a single pair without its arrays: 0.65 us against 71 us
    for ``relative`` on one pair (the library query reports them for every answer). ``D_n`` is
    inf and ``alpha`` NaN when ``|v_r| = 0``.

    Parameters
    ----------
    own_position, own_velocity, intruder_position, intruder_velocity : sequence of 3 floats
        (m, m/s).

    Returns
    -------
    D_n : float
        ``D / |v_r|`` (s).
    alpha : float
        Signed angle between ``v_r`` and the line of sight (rad).
    """
    (px, py, pz), (ux, uy, uz) = own_position, own_velocity
    (qx, qy, qz), (vx, vy, vz) = intruder_position, intruder_velocity
    lx, ly, lz = float(qx) - float(px), float(qy) - float(py), float(qz) - float(pz)
    wx, wy, wz = float(ux) - float(vx), float(uy) - float(vy), float(uz) - float(vz)
    speed = math.sqrt(wx * wx + wy * wy + wz * wz)
    if not speed > 0:
        return math.inf, math.nan
    dist = math.sqrt(lx * lx + ly * ly + lz * lz)
    cx, cy, cz = wy * lz - wz * ly, wz * lx - wx * lz, wx * ly - wy * lx
    mag = math.atan2(math.sqrt(cx * cx + cy * cy + cz * cz), wx * lx + wy * ly + wz * lz)
    return dist / speed, -mag if cz < 0 else mag


def scenario_relative(scenario: Scenario) -> Relative:
    """:func:`relative` of the own UAV against every intruder of ``scenario`` (shape ``(k,)``),
    with the scenario's safety distance."""
    k = len(scenario.intruders)
    ip = np.array([t.position for t in scenario.intruders], float).reshape(k, 3)
    iv = np.array([t.velocity for t in scenario.intruders], float).reshape(k, 3)
    return relative(scenario.own.p0, scenario.own.v, ip, iv, safety_distance=scenario.safety_distance)


def world_states(D_n: float, alpha: float, relative_speed: float, heading: float,
                 altitude: float = 0.0, intruder_velocity=(0.0, 0.0, 0.0),
                 intruder_position=None) -> tuple[Track, Track]:
    """The inverse map: world states of an own UAV and an intruder with the given coordinates.

    Parameters
    ----------
    D_n : float
        Normalized distance (s), > 0.
    alpha : float
        Signed angle between ``v_r`` and the line of sight (rad), as in :class:`Relative`.
    relative_speed : float
        ``|v_r|`` (m/s), > 0.
    heading : float
        Direction of ``v_r`` in the world frame (rad, counter-clockwise from +x), horizontal.
    altitude : float
        Common altitude of both (m): a co-altitude encounter.
    intruder_velocity : array_like
        The intruder's velocity (m/s); default at rest, the paper's relative frame. The own
        velocity is ``v_r + intruder_velocity``.
    intruder_position : array_like, optional
        Default ``(0, 0, altitude)``, the origin of the paper's frame.

    Returns
    -------
    own, intruder : Track
        ``relative(own..., intruder...)`` returns ``(D_n, alpha, relative_speed)`` again.
    """
    if not (D_n > 0 and relative_speed > 0):
        raise ValueError(f"D_n and relative_speed must be > 0, got {D_n!r}, {relative_speed!r}")
    p_i = (np.array([0.0, 0.0, altitude]) if intruder_position is None
           else np.asarray(intruder_position, float))
    v_i = np.asarray(intruder_velocity, float)
    vr = relative_speed * np.array([math.cos(heading), math.sin(heading), 0.0])
    los = D_n * relative_speed * np.array([math.cos(heading + alpha), math.sin(heading + alpha), 0.0])
    own = Track(tuple(float(x) for x in p_i - los), tuple(float(x) for x in vr + v_i))
    return own, Track(tuple(float(x) for x in p_i), tuple(float(x) for x in v_i))
