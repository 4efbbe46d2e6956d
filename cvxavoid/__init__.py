"""cvxavoid: collision-avoidance trajectory planning for quadrotor UAVs by convex optimization."""

from cvxavoid.exceptions import CvxAvoidError, ProblemError, ScenarioError, SolverError

__all__ = ["CvxAvoidError", "ProblemError", "ScenarioError", "SolverError"]
__version__ = "0.1.0"
