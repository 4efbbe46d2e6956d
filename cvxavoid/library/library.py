"""Online queries of a built library: :class:`Library` and its results.

``Library.open(DIR).query(scenario)`` maps the encounter to library coordinates
(:func:`cvxavoid.library.spec.library_coordinates`), interpolates the neighbouring grid
trajectories, restores safety, places the maneuver about the closest approach with straight
route around it, verifies the result against the actual intruder over continuous time
(:mod:`cvxavoid.library.kernel`) and returns it -- or, outside the domain, with several
intruders, or when the verification fails, solves the encounter online (``cvxavoid.plan``) and
says why. Every result carries ``source`` (``library`` or ``solve``), ``reason`` and
``query_time``.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from cvxavoid._numba import compiled
from cvxavoid.encounter.geometry import RouteFrame, positions_along, route_frame
from cvxavoid.encounter.relative import pair_coordinates
from cvxavoid.jsonable import jsonable
from cvxavoid.library.kernel import CODES, INFO, PARAMS, compiled_kernel
from cvxavoid.library.point import SIDES
from cvxavoid.library.spec import LibraryCoordinates, LibrarySpec, library_coordinates
from cvxavoid.library.store import LibraryError, read_library
from cvxavoid.result import PlanResult
from cvxavoid.scenario import Scenario
from cvxavoid.status import OPTIMAL
from cvxavoid.verification.verify import Verification

__all__ = ["Library", "LibraryPlan", "OUTPUT_SAMPLES", "zoh_deviation", "zoh_input", "zoh_samples",
           "zoh_states"]

#: Output samples of a library plan's trajectory (as the planner's results).
OUTPUT_SAMPLES = 1201


@dataclass
class LibraryPlan(PlanResult):
    """A query's result: the fields of :class:`cvxavoid.result.PlanResult` plus

    Attributes
    ----------
    source : {"library", "solve"}
        Where the plan came from.
    reason : str
        Why: how the library plan was formed, or why the query fell back to an online solve.
    query_time : float
        Wall time (s) of the query up to a verified plan: mapping, interpolation, safety
        restoration and verification (library), or the fallback's whole solve. Sampling the
        output trajectory (``t``, ``position``, ``control``) is not included.
    library : dict
        Library coordinates and interpolation details (empty for a fallback).
    """

    source: str = "library"
    reason: str = ""
    query_time: float = 0.0
    library: dict = field(default_factory=dict)
    zoh: dict | None = field(default=None, repr=False)

    def deviation_at(self, t: np.ndarray) -> np.ndarray:
        """Deviation from the planned route in route axes (along, left, up), (len(t), 3)."""
        if self.zoh is None:
            return super().deviation_at(t)
        t = np.atleast_1d(np.asarray(t, dtype=float))
        out = np.zeros((len(t), 3))
        out[:, 2] = zoh_deviation(self.zoh, t)
        return out

    def to_dict(self, trajectory: bool = True) -> dict:
        """``PlanResult.to_dict`` plus ``source``, ``reason``, ``query_time``, ``library``."""
        out = super().to_dict(trajectory)
        out.update(jsonable({"source": self.source, "reason": self.reason,
                             "query_time": self.query_time, "library": self.library}))
        return out

    def summary(self) -> str:
        """``PlanResult.summary`` plus where the plan came from."""
        return (super().summary() + f"\n  source: {self.source} ({self.reason}); "
                f"query time {self.query_time * 1e6:.1f} us")


def zoh_deviation(zoh: dict, t: np.ndarray) -> np.ndarray:
    """The library plan's deviation at world times ``t``: piecewise quadratic in
    ``|t - t_cpa|`` on the cells, zero (the planned route) beyond the maneuver."""
    return zoh_samples(zoh, t)[0]


def _cells(zoh: dict, t: np.ndarray) -> tuple[np.ndarray, ...]:
    """``t - t_cpa``, ``tau = |t - t_cpa|``, the cell ``q`` of each time, the time ``x`` into it,
    the cell's input and the maneuver's end ``n h`` (shared by the ``zoh_*`` evaluations)."""
    dt = np.asarray(t, dtype=float) - zoh["t_cpa"]
    tau = np.abs(dt)
    h, n = zoh["cell"], len(zoh["u"])
    q = np.minimum((tau / h).astype(int), n - 1)
    return dt, tau, q, tau - q * h, zoh["u"][q], n * h


def _deviation(zoh: dict, q: np.ndarray, x: np.ndarray) -> np.ndarray:
    """The deviation ``x`` into cells ``q``, before the cut at the end (``u / (2 m)`` formed per
    cell, then looked up: the same numbers as per sample, with fewer operations)."""
    half_acc = 0.5 * zoh["u"] / zoh["mass"]
    return zoh["d"][q] + zoh["v"][q] * x + half_acc[q] * x * x


def zoh_samples(zoh: dict, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The library plan's deviation and input (N) at world times ``t``, from one cell lookup
    (:func:`zoh_deviation`, :func:`zoh_input`)."""
    _, tau, q, x, uq, end = _cells(zoh, t)
    return (np.where(tau <= end, _deviation(zoh, q, x), 0.0),
            np.where(tau < end, uq, 0.0))


def zoh_states(zoh: dict, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The library plan's vertical deviation, its rate and its acceleration at world times
    ``t`` (the trajectory is symmetric about ``t_cpa``: the rate changes sign there); zero
    beyond the maneuver."""
    dt, tau, q, x, uq, end = _cells(zoh, t)
    acc = uq / zoh["mass"]
    rate = np.sign(dt) * (zoh["v"][q] + acc * x)
    inside = tau <= end
    return (np.where(inside, _deviation(zoh, q, x), 0.0), np.where(inside, rate, 0.0),
            np.where(tau < end, acc, 0.0))


def zoh_input(zoh: dict, t: np.ndarray) -> np.ndarray:
    """The library plan's input (N) at world times ``t`` (constant on each cell)."""
    return zoh_samples(zoh, t)[1]


class Library:
    """A complete library, loaded for queries.

    Parameters
    ----------
    spec : LibrarySpec
    arrays : dict
        The grid arrays (see :mod:`cvxavoid.library.store`).
    attrs : dict, optional
        The file's attributes (content hash, versions).
    """

    def __init__(self, spec: LibrarySpec, arrays: dict[str, np.ndarray], attrs: dict | None = None,
                 root: str = "") -> None:
        self.spec = spec
        self.root = root
        self.attrs = attrs or {}
        c = np.ascontiguousarray
        self.D, self.V, self.U = c(arrays["d"]), c(arrays["v"]), c(arrays["u"])
        self.STATUS = c(arrays["status"])
        self.cost = arrays["cost"]
        self.NC = np.array([spec.cells(i) for i in range(len(spec.half_windows))], dtype=np.int64)
        self.speeds = np.asarray(spec.speeds, dtype=float)
        self.wgrid = np.asarray(spec.half_windows, dtype=float)
        n = spec.max_cells
        self._out = [np.zeros(n + 1), np.zeros(n + 1), np.zeros(n)]
        self._work = [np.zeros(n + 1), np.zeros(n + 1), np.zeros(n)]
        self._info = np.zeros(len(INFO))
        self._kernel = compiled_kernel()
        lo, hi = map(float, spec.input_limits.vertical)
        self._prm = np.zeros(len(PARAMS))
        self._prm[:7] = (spec.cell, spec.vehicle.mass, lo, hi, spec.weights.deviation,
                         spec.weights.input, spec.normalized_safety)

    @classmethod
    def open(cls, root: str | os.PathLike[str]) -> Library:
        """Load the library in directory ``root``; a partial or damaged one raises
        :class:`LibraryError`."""
        spec, arrays, attrs = read_library(root)
        return cls(spec, arrays, attrs, str(root))

    # ------------------------------------------------------------------ checks
    def check_compatible(self, scenario: Scenario) -> None:
        """Refuse (``LibraryError``) a scenario for another vehicle, input limits or weights:
        the library's trajectories would be wrong for it, so this is an error, not a fallback."""
        sp = self.spec
        for name in ("vehicle", "input_limits", "weights"):
            if getattr(scenario, name) != getattr(sp, name):
                raise LibraryError(
                    name, f"differs from the one the library{' ' + self.root if self.root else ''} "
                    f"was built for ({getattr(sp, name)}); build a library for it")

    def _out_of_domain(self, scenario: Scenario) -> str:
        """Reasons the kernel does not check (the geometric domain is checked there)."""
        if scenario.maneuver != "vertical":
            return f"maneuver {scenario.maneuver}: the library spans vertical maneuvers"
        if len(scenario.intruders) != 1:
            return f"{len(scenario.intruders)} intruders: the library spans single-intruder encounters"
        if scenario.side != "auto":
            return "a forced side: the library chooses the side"
        return ""

    # ------------------------------------------------------------------ query
    def query(self, scenario: Scenario, *, fallback: bool = True) -> LibraryPlan:
        """Plan ``scenario`` from the library, verified; else solve it online (see module doc).

        Parameters
        ----------
        scenario : Scenario
        fallback : bool
            Solve online when the library cannot serve the encounter (default); with False,
            raise :class:`LibraryError` with the reason instead.

        Raises
        ------
        LibraryError
            For another vehicle, input limits or weights (always), or when the library cannot
            serve the encounter and ``fallback`` is False.
        """
        t0 = time.perf_counter()
        self.check_compatible(scenario)
        reason = self._out_of_domain(scenario)
        if not reason:
            prm = self._prm
            own, intr = scenario.own, scenario.intruders[0]
            prm[7:10] = own.position
            prm[10:13] = own.velocity
            prm[13:16] = intr.position
            prm[16:19] = intr.velocity
            prm[19] = scenario.safety_distance
            prm[20] = scenario.horizon
            code = self._kernel(self.D, self.V, self.U, self.STATUS, self.NC, self.speeds,
                                self.wgrid, prm, *self._out, *self._work, self._info)
            if code == 0:
                qt = time.perf_counter() - t0
                return self._library_result(scenario, qt)
            reason = CODES[code]
        if not fallback:
            raise LibraryError("scenario", f"the library cannot serve this encounter: {reason}")
        return self._fallback(scenario, reason, t0)

    def _fallback(self, scenario: Scenario, reason: str, t0: float) -> LibraryPlan:
        from cvxavoid.api import plan

        res = plan(scenario)
        qt = time.perf_counter() - t0
        base = {f.name: getattr(res, f.name) for f in fields(PlanResult)}
        lib = {}
        if scenario.maneuver == "vertical" and len(scenario.intruders) == 1:
            co = _coords(scenario)
            lib = _coordinates_dict(co.speed, co.t_cpa, co.miss, co.normalized_safety,
                                    co.half_window, scenario)
        return LibraryPlan(**base, source="solve", reason=reason, query_time=qt, library=lib)

    def _library_result(self, scenario: Scenario, qt: float) -> LibraryPlan:
        info = dict(zip(INFO, self._info.tolist(), strict=True))
        # the kernel's own library coordinates (kernel.coordinates, as library_coordinates)
        t_cpa, w = info["t_cpa"], info["half_window"]
        n = int(info["cells"])
        zoh = {"t_cpa": t_cpa, "cell": self.spec.cell, "mass": self.spec.vehicle.mass,
               "d": self._out[0][: n + 1].copy(), "v": self._out[1][: n + 1].copy(),
               "u": self._out[2][:n].copy()}
        side = SIDES[int(info["side"])]
        r = scenario.safety_distance
        sep = info["bound_separation"]
        conflict = w > 0.0 and 0.0 < t_cpa < scenario.horizon
        ver = Verification(
            dynamics_residual=info["dynamics_residual"], continuity_residual=0.0,
            boundary_error=info["boundary_error"], input_violation=max(info["input_violation"], 0.0),
            input_overshoot=0.0, attitude_violation=0.0, min_separation=sep,
            min_separation_time=info["node_separation_time"], separations=[sep],
            separation_times=[info["node_separation_time"]], safe=sep >= r * (1 - 1e-12), ok=True)
        frame = route_frame(scenario)
        t_out = np.linspace(0.0, scenario.horizon, OUTPUT_SAMPLES)
        position, control = _output_samples(zoh, frame, t_out)
        how = "interpolated"
        if info["retreat"] > 0:
            how += f", moved {info['retreat']:.3g} towards the safe neighbour"
        elif info["scale"] > 1:
            how += f", scaled by {info['scale']:.6g} to restore r"
        speed, miss = info["speed"], math.sqrt(info["miss2"])
        lib = _coordinates_dict(speed, t_cpa, miss, r / speed, w, scenario) | {
            "scale": info["scale"], "retreat": info["retreat"], "speed_weight": info["mu"],
            "window_weight": info["lam"], "speed_index": int(info["k"]),
            "window_index": int(info["i"]), "cells": n,
            "node_separation": info["node_separation"],
            "other_side_cost": info["other_cost"] if math.isfinite(info["other_cost"]) else None,
        }
        return LibraryPlan(
            status=OPTIMAL, cost=info["cost"] if conflict else 0.0, side=[side if conflict else None],
            conflict=conflict, min_separation=sep, min_separation_time=info["node_separation_time"],
            solve_time=qt, solver="library", t=t_out, position=position, control=control[:, None],
            maneuver="vertical", control_names=["U1-mg"],
            conflicts=[conflict], passing_sides=[side if conflict else None],
            planned_min_separation=miss if 0.0 <= t_cpa <= scenario.horizon else float("nan"),
            verification=ver,
            certificate={"method": "library", "certified": False,
                         "summary": "library interpolation: feasible and verified over continuous "
                                    "time, not certified optimal"},
            candidates=[], mesh={"cells": n, "cell": self.spec.cell}, timings={"query": qt},
            message="", scenario=scenario, frame=frame, trajectories={},
            source="library", reason=how, query_time=qt, library=lib, zoh=zoh)


def _coords(scenario: Scenario) -> LibraryCoordinates:
    intr = scenario.intruders[0]
    return library_coordinates(scenario.own.position, scenario.own.velocity, intr.position,
                               intr.velocity, scenario.safety_distance)


def _coordinates_dict(speed: float, t_cpa: float, miss: float, normalized_safety: float,
                      half_window: float, scenario: Scenario) -> dict[str, Any]:
    """The result's ``library`` coordinates: the library's (:class:`LibraryCoordinates`) and the
    paper's ``(D_n, alpha)`` (:func:`cvxavoid.encounter.relative.pair_coordinates`)."""
    own, intr = scenario.own, scenario.intruders[0]
    d_n, alpha = pair_coordinates(own.position, own.velocity, intr.position, intr.velocity)
    return {"speed": speed, "t_cpa": t_cpa, "miss": miss, "D_n": d_n,
            "alpha_deg": math.degrees(alpha), "normalized_safety": normalized_safety,
            "half_window": half_window}


def _sample_loops(t, t_cpa, h, mass, d, v, u, p0, vel, up, position, control):
    """:func:`_output_samples`' loop (compiled by Numba): per sample the cell lookup and
    deviation of :func:`zoh_samples` and the world position of :func:`positions_along`, with
    the same operations in the same order."""
    n = u.shape[0]
    end = n * h
    for s in range(t.shape[0]):
        tau = abs(t[s] - t_cpa)
        q = min(int(tau / h), n - 1)
        x = tau - q * h
        uq = u[q]
        dev = d[q] + v[q] * x + 0.5 * uq / mass * x * x if tau <= end else 0.0
        control[s] = uq if tau < end else 0.0
        for j in range(3):
            position[s, j] = t[s] * vel[j] + p0[j] + dev * up[j]


def _output_samples(zoh: dict, frame: RouteFrame, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World positions ``(K, 3)`` and inputs ``(K,)`` of a library plan at the times ``t``: one
    compiled pass (:func:`_sample_loops`), or without Numba its NumPy twin
    (:func:`zoh_samples`, :func:`positions_along`)."""
    loops = compiled(_sample_loops)
    if loops is None:
        dev, control = zoh_samples(zoh, t)
        return positions_along(t, dev, frame.p0, frame.v, frame.axes[2]), control
    position, control = np.empty((len(t), 3)), np.empty(len(t))
    loops(t, float(zoh["t_cpa"]), float(zoh["cell"]), float(zoh["mass"]), zoh["d"], zoh["v"],
          zoh["u"], frame.p0, frame.v, frame.axes[2], position, control)
    return position, control
