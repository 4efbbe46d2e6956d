"""Status names shared by every result (named constants, as in cvxpy).

A status says exactly what was established:

- :data:`OPTIMAL`: solved to the solver's tolerances (for a one-sided plan, the certified
  optimum over the passing sides; for a free maneuver, a converged SCP local optimum);
- :data:`INFEASIBLE`: infeasibility established (an exact certificate, the solver's
  infeasibility certificate at its tolerances, or an inaccurate one confirmed by a phase-1
  problem);
- :data:`INFEASIBLE_INACCURATE`: a QP solver reported infeasibility only to reduced accuracy
  (cvxpy's ``infeasible_inaccurate``, Clarabel's ``AlmostPrimalInfeasible``, OSQP's ``primal
  infeasible inaccurate``). It is a QP-level status: the planners confirm it
  (:meth:`cvxavoid.convex.problem.ChannelQP.min_violation`) before anything is pruned, and
  an unconfirmed one becomes :data:`SOLVER_ERROR`; a result never carries it;
- :data:`SOLVER_ERROR`: a solver failed where its answer mattered (the result may still carry
  the best plan found, not certified);
- :data:`NOT_CONVERGED`: an iterative method stopped before its convergence test held: the
  SCP of a free maneuver (iteration limit, or a subproblem that failed), or could not start
  (no feasible one-sided start, while the free maneuver's infeasibility is not established);
  or the mesh refinement of a one-sided plan, which stopped at its round limit
  (:data:`cvxavoid.convex.planner.MAX_MESH_ROUNDS`) with the a posteriori mesh error above
  ``discretization.mesh_tolerance``. The result carries the best feasible plan found, if
  any, which is not a local optimum (SCP), or the optimum of the last mesh, which does not
  meet the accuracy asked for (mesh; its verification fails on the mesh error).
"""

from __future__ import annotations

__all__ = ["OPTIMAL", "INFEASIBLE", "INFEASIBLE_INACCURATE", "SOLVER_ERROR", "NOT_CONVERGED"]

OPTIMAL = "optimal"
INFEASIBLE = "infeasible"
INFEASIBLE_INACCURATE = "infeasible_inaccurate"
SOLVER_ERROR = "solver_error"
NOT_CONVERGED = "not_converged"
