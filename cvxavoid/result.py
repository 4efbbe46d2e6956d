"""The planner's result object."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cvxavoid.encounter.geometry import RouteFrame
from cvxavoid.jsonable import jsonable
from cvxavoid.scenario import Scenario
from cvxavoid.status import NOT_CONVERGED, OPTIMAL
from cvxavoid.transcription.trajectory import ChannelTrajectory
from cvxavoid.verification.verify import Verification, deviation_function

__all__ = ["PlanResult"]


@dataclass
class PlanResult:
    """Outcome of planning one encounter.

    Attributes
    ----------
    status : {"optimal", "infeasible", "solver_error", "not_converged"}
        ``optimal`` also for an encounter without conflict (the planned route, cost 0);
        ``not_converged`` for a free maneuver whose SCP stopped before converging, or a plan
        whose mesh refinement stopped above its mesh tolerance (see :mod:`cvxavoid.status`).
    cost : float
        ``J = 1/2 int w_dev |delta|^2 + w_in |u|^2 dt`` of the plan returned; nan when no plan
        is returned (``infeasible``, or a ``solver_error`` where no side solved). A
        ``solver_error`` with the best of the sides that solved, and a ``not_converged`` plan,
        carry their cost (not certified).
    side : list of str or None
        Per intruder, the side on which the own UAV passes it; None where the planned route
        was not in conflict with it.
    conflict : bool
        Whether the planned route would lose separation with any intruder.
    min_separation, min_separation_time : float
        Minimum over continuous time and all intruders of the plan (of the planned route when
        no plan is returned), m and s.
    solve_time : float
        Wall time of the side search: every QP solve including CVXPY's work (s).
    solver : str
        The QP solver.
    t, position, control : ndarray
        Output samples: times (K,), world positions (K, 3), channel inputs (K, m) in N.
    state_names : list of str
        Names of the route-frame deviation states of the maneuvering channel(s), in the order
        of the columns of :meth:`states_at` (e.g. ``[d, d_dot, phi, phi_dot]`` for lateral,
        ``[d, d_dot]`` for vertical; for a free maneuver one block per channel, each name
        prefixed by its channel: ``along_track.d``, ...).
    """

    status: str
    cost: float
    side: list[str | None]
    conflict: bool
    min_separation: float
    min_separation_time: float
    solve_time: float
    solver: str
    t: np.ndarray
    position: np.ndarray
    control: np.ndarray
    maneuver: str
    control_names: list[str]
    conflicts: list[bool]
    passing_sides: list[str | None]
    planned_min_separation: float
    verification: Verification | None
    certificate: dict
    candidates: list[dict]
    mesh: dict
    timings: dict
    message: str = ""
    scenario: Scenario | None = field(default=None, repr=False)
    frame: RouteFrame | None = field(default=None, repr=False)
    trajectories: dict[int, ChannelTrajectory] = field(default_factory=dict, repr=False)
    state_names: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """Optimal and independently verified."""
        return self.status == OPTIMAL and self.verification is not None and self.verification.ok

    def deviation_at(self, t: np.ndarray) -> np.ndarray:
        """Deviation from the planned route in route axes (along, left, up), (len(t), 3)."""
        return deviation_function(self.trajectories)(t)

    def position_at(self, t: np.ndarray) -> np.ndarray:
        """World position of the own UAV at any times (s), (len(t), 3)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        return self.frame.to_world(t, self.deviation_at(t))

    def states_at(self, t: np.ndarray) -> np.ndarray:
        """Route-frame deviation states of the maneuvering channel(s) at times ``t`` (s), in
        the order of ``state_names``: shape (len(t), number of states)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        blocks = [self.trajectories[ax].states_at(t) for ax in sorted(self.trajectories)]
        return np.hstack(blocks) if blocks else np.zeros((len(t), 0))

    def controls_at(self, t: np.ndarray) -> np.ndarray:
        """Channel inputs (N) at times ``t`` (s), in the order of ``control_names``."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        return np.column_stack([self.trajectories[ax].inputs_at(t) for ax in sorted(self.trajectories)])

    def to_dict(self, trajectory: bool = True, samples: int | None = None) -> dict:
        """JSON-friendly dict with the fields of DESIGN.md ("Results") and diagnostics.

        ``samples``: the number of uniform output samples over [0, T] of ``t``, ``position``,
        ``control`` and ``state`` (default: the result's own ``t``, 1201 samples).
        """
        out = {
            "scenario": self.scenario.name if self.scenario is not None else "",
            "status": self.status,
            "cost": self.cost,
            "side": self.side,
            "conflict": self.conflict,
            "min_separation": self.min_separation,
            "min_separation_time": self.min_separation_time,
            "solve_time": self.solve_time,
            "solver": self.solver,
            "maneuver": self.maneuver,
            "conflicts": self.conflicts,
            "passing_sides": self.passing_sides,
            "planned_min_separation": self.planned_min_separation,
            "message": self.message,
            "verification": None if self.verification is None else self.verification.to_dict(),
            "certificate": self.certificate,
            "candidates": self.candidates,
            "mesh": self.mesh,
            "timings": self.timings,
            "control_names": self.control_names,
        }
        if trajectory:
            if samples is None or self.scenario is None:
                t, position, control = self.t, self.position, self.control
            else:
                t = np.linspace(0.0, self.scenario.horizon, int(samples))
                position, control = self.position_at(t), self.controls_at(t)
            out.update(t=t, position=position, control=control, state_names=self.state_names)
            out["state"] = self.states_at(t) if self.trajectories else np.zeros((len(t), 0))
        return jsonable(out)

    def summary(self) -> str:
        """A few human-readable lines."""
        name = self.scenario.name if self.scenario is not None and self.scenario.name else "scenario"
        r = self.scenario.safety_distance if self.scenario is not None else float("nan")
        lines = [f"{name}: {self.status}" + (f" - {self.message}" if self.message else "")]
        if not self.conflicts:
            lines.append("  no intruders: the planned route is kept")
        elif not self.conflict:
            lines.append(
                f"  no conflict: planned route keeps {self.planned_min_separation:.3f} m (r = {r:g} m)"
            )
        else:
            lines.append(
                f"  conflict: planned route comes to {self.planned_min_separation:.3f} m (r = {r:g} m)"
            )
        if self.status == OPTIMAL or (self.status == NOT_CONVERGED and np.isfinite(self.cost)):
            sides = ", ".join("-" if s is None else s for s in self.side) or "-"
            if self.maneuver == "free":  # no side is chosen: it is where the plan went round
                lines.append(f"  free maneuver (along-track, lateral and vertical at once), cost J = "
                             f"{self.cost:.6g}; passes each intruder mostly on its: {sides} "
                             "(at closest approach)")
            else:
                lines.append(f"  {self.maneuver} maneuver, passing side per intruder: {sides}, "
                             f"cost J = {self.cost:.6g}")
            lines.append(
                f"  min separation {self.min_separation:.4f} m at t = {self.min_separation_time:.3f} s"
                " (continuous time)"
            )
        cert = self.certificate
        if cert:
            lines.append(f"  certificate: {cert.get('summary', '')}")
        if self.verification is not None and self.status in (OPTIMAL, NOT_CONVERGED):
            v = self.verification
            lines.append("  verified: " + ("ok" if v.ok else "FAILED: " + "; ".join(v.problems)))
        lines.append(
            f"  solver {self.solver}, solve time {self.solve_time * 1e3:.1f} ms, mesh "
            f"{self.mesh.get('segments', '-')} segments / {self.mesh.get('points', '-')} LG points"
        )
        return "\n".join(lines)
