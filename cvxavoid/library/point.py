"""One grid point of a library: a certified solve per side, stored as an exact ZOH trajectory.

The planner's optimum (Legendre-Gauss polynomials on its own mesh) is converted to the
library's common representation: over the half horizon ``tau = t - t_cpa`` in ``[0, H]``, an
input constant on cells of ``spec.cell`` seconds (the average of the symmetrized LG input over
the cell, clipped to the limits) and the deviation / rate it produces, integrated backward
from the equilibrium at ``tau = H``. The double integrator is integrated exactly, so every
stored trajectory -- and every nonnegative combination of them -- is a trajectory of the model
(deviation piecewise quadratic, rate piecewise linear), returns to equilibrium at ``H`` and,
mirrored about ``t_cpa`` (Theorem 1), is continuous with zero rate at ``t_cpa``.
Values are normalized by the relative speed (``d / |v_r|``, ``u / |v_r|``).
"""

from __future__ import annotations

import math
import time

import numpy as np

from cvxavoid.library.spec import LibrarySpec, grid_scenario
from cvxavoid.status import INFEASIBLE, OPTIMAL

__all__ = ["SIDES", "solve_point", "zoh_from_inputs", "cell_extremes", "zoh_cost"]

#: Stored sides, in this order (index 0 up, 1 down).
SIDES = ("up", "down")
#: Gauss points per cell for the input average.
_CELL_QUAD = 8


def zoh_from_inputs(u: np.ndarray, h: float, mass: float) -> tuple[np.ndarray, np.ndarray]:
    """Deviation and rate at the cell ends, integrated backward from zero at the last end, for
    inputs ``u`` (N, one per cell) on cells of ``h`` s (exact for ``m d'' = u``)."""
    n = len(u)
    d = np.zeros(n + 1)
    v = np.zeros(n + 1)
    a = u / mass
    for j in range(n - 1, -1, -1):
        v[j] = v[j + 1] - a[j] * h
        d[j] = d[j + 1] - v[j] * h - 0.5 * a[j] * h * h
    return d, v


def cell_extremes(d: np.ndarray, v: np.ndarray, u: np.ndarray, h: float, mass: float):
    """Exact minimum and maximum of the piecewise quadratic deviation on each cell."""
    a = u / mass
    lo = np.minimum(d[:-1], d[1:])
    hi = np.maximum(d[:-1], d[1:])
    with np.errstate(divide="ignore", invalid="ignore"):
        ts = np.where(a != 0.0, -v[:-1] / a, -1.0)
    inside = (ts > 0.0) & (ts < h)
    dv = d[:-1] + v[:-1] * ts + 0.5 * a * ts * ts
    lo = np.where(inside, np.minimum(lo, dv), lo)
    hi = np.where(inside, np.maximum(hi, dv), hi)
    return lo, hi


def zoh_cost(d: np.ndarray, v: np.ndarray, u: np.ndarray, h: float, mass: float, w_dev: float,
             w_in: float) -> float:
    """``1/2 int (w_dev d^2 + w_in u^2)`` over the half trajectory (Simpson: exact for quartics)."""
    dm = d[:-1] + v[:-1] * (h / 2) + 0.5 * (u / mass) * (h / 2) ** 2
    int_d2 = h / 6.0 * (d[:-1] ** 2 + 4.0 * dm**2 + d[1:] ** 2)
    return 0.5 * float(np.sum(w_dev * int_d2 + w_in * h * u * u))


def _zoh_inputs(traj, t_cpa: float, n: int, h: float, lo: float, hi: float) -> tuple[np.ndarray, float]:
    """Cell averages of the symmetrized LG input, clipped to [lo, hi] and corrected so that the
    rate returns to zero at ``t_cpa`` (sum of the inputs zero). Also the LG solution's
    asymmetry ``max |d(t_cpa + tau) - d(t_cpa - tau)| / max |d|`` (Theorem 1, checked)."""
    x, wq = np.polynomial.legendre.leggauss(_CELL_QUAD)
    tau = (np.arange(n)[:, None] + (x[None, :] + 1) / 2) * h
    up = traj.inputs_at(t_cpa + tau.ravel()).reshape(tau.shape)
    um = traj.inputs_at(t_cpa - tau.ravel()).reshape(tau.shape)
    u = np.clip(0.5 * (up + um) @ (wq / 2), lo, hi)
    # zero total impulse: spread the (tiny) residual over the cells with room for it
    for _ in range(4):
        excess = float(np.sum(u))
        if excess == 0.0:
            break
        room = (u - lo) if excess > 0 else (hi - u)
        total = float(np.sum(room))
        if total <= abs(excess):
            break
        u = u - excess * room / total
    tg = np.linspace(0.0, n * h, 4 * n + 1)
    dp, dm = traj.deviation_at(t_cpa + tg), traj.deviation_at(t_cpa - tg)
    asym = float(np.max(np.abs(dp - dm)) / max(np.max(np.abs(dp)), 1e-300))
    return u, asym


def solve_point(spec: LibrarySpec, k: int, i: int) -> dict[str, np.ndarray]:
    """Solve grid point ``(speed k, half-window i)`` for both sides and convert it.

    Each side is the certified optimum of its (convex) QP on a built fast-path ``Planner``; the
    minimum over the two is the certified global optimum of the grid encounter.

    Returns
    -------
    dict
        ``d``, ``v`` (2, max_cells + 1) and ``u`` (2, max_cells): normalized ZOH trajectories
        per side (zero beyond the point's cells); ``dmin``, ``dmax`` (2, max_cells): per-cell
        extremes of ``d``; ``status`` (2,) 1 optimal / 0 infeasible / -1 failed; ``cost`` (2,)
        the ZOH trajectory's normalized cost over the whole (symmetric) horizon;
        ``planner_cost`` (2,) the planner's normalized cost; ``asymmetry`` (2,); ``cells``;
        ``solve_time``; ``min_separation`` (2,) of the planner's plan / r.
    """
    from cvxavoid.convex.planner import Planner  # the numerics are imported in the worker

    speed, w = spec.speeds[k], spec.half_windows[i]
    n, nmax, h = spec.cells(i), spec.max_cells, spec.cell
    mass = spec.vehicle.mass
    lo, hi = spec.input_limits.vertical
    out = {
        "d": np.zeros((2, nmax + 1)), "v": np.zeros((2, nmax + 1)), "u": np.zeros((2, nmax)),
        "dmin": np.zeros((2, nmax)), "dmax": np.zeros((2, nmax)),
        "status": np.ones(2), "cost": np.zeros(2), "planner_cost": np.zeros(2),
        "asymmetry": np.zeros(2), "min_separation": np.full(2, np.inf),
        "cells": np.array(float(n)), "solve_time": np.array(0.0),
    }
    if w == 0.0:  # grazing: no conflict, the planned route
        return out
    half = n * h
    t0 = time.perf_counter()
    sc = grid_scenario(spec, speed, w, half, side="up")
    planner = Planner(sc, fast=True)
    for j, side in enumerate(SIDES):
        res = planner.solve(sc.replace(side=side))
        if res.status == INFEASIBLE:
            out["status"][j] = 0.0
            continue
        if res.status != OPTIMAL or not res.ok:
            out["status"][j] = -1.0
            continue
        traj = res.trajectories[2]
        u, asym = _zoh_inputs(traj, half, n, h, lo, hi)
        u = u / speed
        d, v = zoh_from_inputs(u, h, mass)
        dlo, dhi = cell_extremes(d, v, u, h, mass)
        out["d"][j, : n + 1], out["v"][j, : n + 1], out["u"][j, :n] = d, v, u
        out["dmin"][j, :n], out["dmax"][j, :n] = dlo, dhi
        wts = spec.weights
        out["cost"][j] = 2.0 * zoh_cost(d, v, u, h, mass, wts.deviation, wts.input)
        out["planner_cost"][j] = res.cost / speed**2
        out["asymmetry"][j] = asym
        out["min_separation"][j] = res.min_separation / sc.safety_distance
    out["solve_time"] = np.array(time.perf_counter() - t0)
    if not math.isfinite(float(np.sum(out["d"]))):
        out["status"][:] = -1.0
    return out
