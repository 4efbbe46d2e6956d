"""Exports a flight stack reads: per-UAV CSV, Crazyswarm polynomial CSV, fleet JSON summary.

- :func:`write_csv`: header ``t,x,y,z,vx,vy,vz,ax,ay,az`` (world frame, fleet time), rows at
  ``departure + k dt`` and at the arrival, values printed with 17 significant digits (the
  round trip is exact to the float).
- :func:`write_polynomial`: the piecewise-polynomial CSV of Crazyswarm's ``uav_trajectory``
  (``duration,x^0..x^7,y^0..y^7,z^0..z^7,yaw^0..yaw^7``, one row per piece, coefficients in
  increasing powers of the time since the piece's start). A straight route is exact (one piece
  of degree 1). A maneuver (LG segment polynomials of higher degree) is fitted piece by piece: a
  degree-7 least-squares fit on Chebyshev points with position and velocity matched exactly at
  both ends (so the export is C1), pieces halved until the position error, checked on a grid of
  :data:`CHECK_POINTS` points per piece, is within half the ``tolerance`` (the other half
  covers the error between check points); the check-grid error reached is returned.
- :func:`write_summary`: :meth:`FleetResult.to_dict` as JSON.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from cvxavoid.files import atomic_write
from cvxavoid.fleet.model import FleetUAV
from cvxavoid.fleet.plan import FleetResult, UAVPlan, fleet_kinematics
from cvxavoid.jsonable import jsonable

__all__ = [
    "CSV_HEADER", "POLY_HEADER", "POLY_TOLERANCE", "sample", "write_csv", "read_csv",
    "fit_polynomial", "write_polynomial", "read_polynomial", "eval_polynomial", "write_summary",
    "write_fleet",
]

CSV_HEADER = "t,x,y,z,vx,vy,vz,ax,ay,az"
POLY_HEADER = ",".join(["duration"] + [f"{a}^{k}" for a in ("x", "y", "z", "yaw") for k in range(8)])
#: Default position tolerance (m) of the polynomial export.
POLY_TOLERANCE = 1e-3
#: Longest piece (s) of a fitted maneuver before halving.
MAX_PIECE = 2.0
#: Least-squares points and check points per piece.
FIT_POINTS = 32
CHECK_POINTS = 128
#: A piece is accepted when its check-grid error is within this fraction of the tolerance (the
#: margin covers the error between check points).
ACCEPT_FRACTION = 0.5
#: Most halvings of one piece.
MAX_DEPTH = 12


def sample(u: FleetUAV, plan: UAVPlan, t: np.ndarray) -> np.ndarray:
    """``(len(t), 9)`` position, velocity, acceleration at fleet times ``t`` (in the flight)."""
    return np.hstack(fleet_kinematics(u, plan, t))


def _times(u: FleetUAV, dt: float) -> np.ndarray:
    k = int(math.floor(u.duration / dt + 1e-9))
    t = u.departure + dt * np.arange(k + 1)
    return t if u.arrival - t[-1] <= 1e-9 * max(1.0, u.duration) else np.r_[t, u.arrival]


def write_csv(path: str | os.PathLike[str], u: FleetUAV, plan: UAVPlan, dt: float = 0.1) -> Path:
    """Write the UAV's trajectory as CSV (see the module docs); returns the path."""
    if not dt > 0:
        raise ValueError(f"dt: must be > 0, got {dt!r}")
    t = _times(u, dt)
    data = np.column_stack([t, sample(u, plan, t)])

    def write(fh) -> None:
        fh.write(CSV_HEADER + "\n")
        for row in data:
            fh.write(",".join(f"{x:.17g}" for x in row) + "\n")

    return atomic_write(path, write)


def read_csv(path: str | os.PathLike[str]) -> np.ndarray:
    """The rows of a trajectory CSV, ``(K, 10)``; the header is checked."""
    text = Path(path).read_text(encoding="utf-8").splitlines()
    if not text or text[0].strip() != CSV_HEADER:
        raise ValueError(f"{path}: header is not {CSV_HEADER!r}")
    return np.array([[float(x) for x in line.split(",")] for line in text[1:] if line.strip()])


def _fit_piece(f, t0: float, h: float) -> np.ndarray:
    """Degree-7 coefficients ``(3, 8)`` in ``s = t - t0``: least squares on Chebyshev points,
    position and velocity exact at both ends."""
    s = 0.5 * h * (1 - np.cos(np.linspace(0.0, math.pi, FIT_POINTS)))
    X = f(t0 + s)
    ends = f(np.array([t0, t0 + h]))
    powers = np.arange(8)
    V = s[:, None] ** powers
    C = np.vstack([(np.array([0.0, h])[:, None] ** powers),
                   np.array([[k * (x ** (k - 1) if k else 0.0) for k in powers] for x in (0.0, h)])])
    # scale columns by h^k for conditioning
    scale = np.maximum(h, 1e-12) ** powers
    Vs, Cs = V / scale, C / scale
    n, m = 8, 4
    K = np.zeros((n + m, n + m))
    K[:n, :n] = Vs.T @ Vs
    K[:n, n:] = Cs.T
    K[n:, :n] = Cs
    out = np.zeros((3, 8))
    for ax in range(3):
        rhs = np.r_[Vs.T @ X[:, ax], ends[0, ax], ends[1, ax], ends[0, 3 + ax], ends[1, 3 + ax]]
        out[ax] = np.linalg.lstsq(K, rhs, rcond=None)[0][:n] / scale
    return out


def eval_polynomial(pieces: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Positions ``(len(t), 3)`` of a polynomial export (rows as written) at times since its
    start; times beyond the end evaluate the last piece."""
    t = np.atleast_1d(np.asarray(t, dtype=float))
    starts = np.r_[0.0, np.cumsum(pieces[:, 0])[:-1]]
    i = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(pieces) - 1)
    s = t - starts[i]
    powers = s[:, None] ** np.arange(8)
    return np.stack([np.einsum("ij,ij->i", powers, pieces[i, 1 + 8 * a: 9 + 8 * a]) for a in range(3)],
                    axis=1)


def fit_polynomial(u: FleetUAV, plan: UAVPlan, tolerance: float = POLY_TOLERANCE) -> tuple[np.ndarray, float]:
    """Pieces ``(P, 33)`` (duration, then x, y, z, yaw coefficients) and the largest position
    error found on the check grid (m). Raises ValueError if ``tolerance`` is not reached."""
    if not plan.maneuvered:
        row = np.zeros(33)
        row[0] = u.duration
        for a in range(3):
            row[1 + 8 * a], row[2 + 8 * a] = u.start[a], u.velocity[a]
        return row[None, :], 0.0

    def f(t):
        return sample(u, plan, t)

    rows, worst = [], 0.0
    n0 = max(1, math.ceil(u.duration / MAX_PIECE))
    stack = [(u.departure + k * u.duration / n0, u.duration / n0, 0) for k in range(n0)][::-1]
    while stack:
        t0, h, depth = stack.pop()
        c = _fit_piece(f, t0, h)
        s = np.linspace(0.0, h, CHECK_POINTS)
        err = float(np.max(np.linalg.norm((s[:, None] ** np.arange(8)) @ c.T - f(t0 + s)[:, :3], axis=1)))
        if err > ACCEPT_FRACTION * tolerance and depth < MAX_DEPTH:
            stack += [(t0 + h / 2, h / 2, depth + 1), (t0, h / 2, depth + 1)]
            continue
        worst = max(worst, err)
        rows.append(np.r_[h, c.ravel(), np.zeros(8)])
    if worst > tolerance:
        raise ValueError(f"{u.name}: polynomial fit error {worst:.3g} m exceeds the tolerance "
                         f"{tolerance:g} m")
    return np.array(rows), worst


def write_polynomial(path: str | os.PathLike[str], u: FleetUAV, plan: UAVPlan,
                     tolerance: float = POLY_TOLERANCE) -> float:
    """Write the Crazyswarm polynomial CSV; returns the fit error reached (m)."""
    pieces, err = fit_polynomial(u, plan, tolerance)

    def write(fh) -> None:
        fh.write(POLY_HEADER + "\n")
        for row in pieces:
            fh.write(",".join(f"{x:.17g}" for x in row) + "\n")

    atomic_write(path, write)
    return err


def read_polynomial(path: str | os.PathLike[str]) -> np.ndarray:
    """The rows ``(P, 33)`` of a polynomial CSV; the header is checked."""
    text = Path(path).read_text(encoding="utf-8").splitlines()
    if not text or text[0].strip() != POLY_HEADER:
        raise ValueError(f"{path}: header is not the uav_trajectory header")
    rows = [[float(x) for x in line.split(",")] for line in text[1:] if line.strip()]
    return np.array(rows).reshape(-1, 33)


def write_summary(path: str | os.PathLike[str], result: FleetResult, extra: dict | None = None) -> Path:
    """The fleet JSON summary (plus ``extra`` keys)."""
    text = json.dumps(jsonable(result.to_dict() | (extra or {})), indent=2, allow_nan=False) + "\n"
    return atomic_write(path, lambda fh: fh.write(text))


def write_fleet(folder: str | os.PathLike[str], result: FleetResult, dt: float = 0.1,
                tolerance: float = POLY_TOLERANCE) -> dict:
    """``folder/<name>.csv`` and ``folder/<name>.poly.csv`` per UAV and ``folder/fleet.json``;
    returns the polynomial fit error per UAV."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    errors = {}
    for u, plan in zip(result.fleet.uavs, result.uavs, strict=True):
        write_csv(folder / f"{u.name}.csv", u, plan, dt)
        errors[u.name] = write_polynomial(folder / f"{u.name}.poly.csv", u, plan, tolerance)
    write_summary(folder / "fleet.json", result, {"polynomial_tolerance": tolerance,
                                                  "polynomial_error": errors, "dt": dt})
    return errors
