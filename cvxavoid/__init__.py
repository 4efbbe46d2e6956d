"""cvxavoid: collision-avoidance trajectory planning for quadrotor UAVs by convex optimization.

The pipeline in one call::

    import cvxavoid
    result = cvxavoid.plan(cvxavoid.load_scenario("simulation1"))
    print(result.summary())

See :mod:`cvxavoid.planner` for the stages and where each lives.
"""

from cvxavoid.exceptions import CvxAvoidError, ProblemError, ScenarioError, SolverError
from cvxavoid.planner import Planner, plan
from cvxavoid.result import PlanResult
from cvxavoid.scenario import Scenario, Track, bundled_scenarios, load_scenario
from cvxavoid.status import INFEASIBLE, OPTIMAL, SOLVER_ERROR

__all__ = [
    "CvxAvoidError", "ProblemError", "ScenarioError", "SolverError",
    "Planner", "plan", "PlanResult", "Scenario", "Track", "bundled_scenarios", "load_scenario",
    "OPTIMAL", "INFEASIBLE", "SOLVER_ERROR",
]
__version__ = "0.1.0"
