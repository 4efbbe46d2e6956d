"""The one entry point: :func:`plan` dispatches one-sided maneuvers to the convex planner
(:mod:`cvxavoid.convex`) and free maneuvers to SCP (:mod:`cvxavoid.free`), so that neither layer
imports the other upward.

The pipeline of a one-sided plan, and where each stage lives::

    parse            cvxavoid.scenario
    geometry         cvxavoid.encounter            route frame, keep-out windows, conflicts
    transcription    cvxavoid.transcription        mesh, LG collocation, scaling
    convex problem   cvxavoid.convex               DPP QP, keep-out bounds, side search
    verification     cvxavoid.verification         solver-independent, continuous time
    result           cvxavoid.result
"""

from __future__ import annotations

from cvxavoid.convex.planner import Planner, resolve_maneuver
from cvxavoid.exceptions import ProblemError
from cvxavoid.free.scp import solve_free
from cvxavoid.result import PlanResult
from cvxavoid.scenario import Scenario

__all__ = ["plan"]


def plan(
    scenario: Scenario,
    *,
    solver: str = "CLARABEL",
    maneuver: str | None = None,
    side: str | None = None,
    max_iter: int | None = None,
) -> PlanResult:
    """Plan the own UAV's optimal collision-free trajectory for one encounter.

    Parameters
    ----------
    scenario : Scenario
        The encounter (see :func:`cvxavoid.scenario.load_scenario`).
    solver : {"CLARABEL", "OSQP"}
        QP solver (default Clarabel).
    maneuver : {"lateral", "vertical"}, optional
        Override the scenario's maneuver channel.
    side : str, optional
        Force a passing side (``left``/``right`` or ``up``/``down``) for the intruders the
        planned route conflicts with; default ``auto`` (certified best).
    max_iter : int, optional
        Free maneuvers only: most SCP iterations per start (default
        :data:`cvxavoid.free.scp.MAX_ITER`); a run cut short has status ``not_converged``.

    Returns
    -------
    PlanResult
        Infeasible encounters and solver failures are results with that status, not errors;
        so is a plan whose mesh refinement stopped with the mesh error above
        ``discretization.mesh_tolerance`` (``not_converged``, the optimum of the last mesh).
        For ``maneuver: free`` a :class:`cvxavoid.free.scp.FreePlanResult` (SCP; status
        ``optimal`` for a converged run, a local optimum, ``not_converged`` otherwise; never
        worse than the best one-sided plan).

    Raises
    ------
    ProblemError
        ``max_iter`` given for a one-sided maneuver, or not a positive integer.
    """
    scenario = resolve_maneuver(scenario, maneuver, side)
    if scenario.maneuver == "free":
        if max_iter is None:
            return solve_free(scenario, solver=solver)
        if isinstance(max_iter, bool) or not isinstance(max_iter, int) or max_iter < 1:
            raise ProblemError(f"max_iter: expected an integer >= 1, got {max_iter!r}")
        return solve_free(scenario, solver=solver, max_iter=max_iter)
    if max_iter is not None:
        raise ProblemError("max_iter: applies to free maneuvers (SCP) only; this maneuver is "
                           f"{scenario.maneuver!r}")
    return Planner(scenario, solver=solver).solve()
