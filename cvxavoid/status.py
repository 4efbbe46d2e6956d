"""Status names shared by every result (named constants, as in cvxpy)."""

from __future__ import annotations

__all__ = ["OPTIMAL", "INFEASIBLE", "SOLVER_ERROR", "STATUSES"]

OPTIMAL = "optimal"
INFEASIBLE = "infeasible"
SOLVER_ERROR = "solver_error"
STATUSES = (OPTIMAL, INFEASIBLE, SOLVER_ERROR)
