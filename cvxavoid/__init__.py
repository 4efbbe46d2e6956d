"""cvxavoid: collision-avoidance trajectory planning for quadrotor UAVs by convex optimization.

The pipeline in one call:

>>> import cvxavoid
>>> result = cvxavoid.plan(cvxavoid.load_scenario("simulation1"))
>>> result.status, result.side, round(result.cost, 1)
('optimal', ['right'], 414.7)
>>> print(result.summary())
simulation1: optimal
  conflict: planned route comes to 21.213 m (r = 25 m)
  lateral maneuver, passing side per intruder: right, cost J = 414.659
...

See :mod:`cvxavoid.api` for the stages and the folder each lives in. The names below are
imported on first use, so ``import cvxavoid`` (and ``cvxavoid --help``) does not load the
numerical stack.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from cvxavoid._version import __version__

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs only
    from cvxavoid.api import plan
    from cvxavoid.convex.planner import Planner
    from cvxavoid.exceptions import CvxAvoidError, ProblemError, ScenarioError, SolverError
    from cvxavoid.result import PlanResult
    from cvxavoid.scenario import SampledPath, Scenario, Track, bundled_scenarios, load_scenario
    from cvxavoid.status import INFEASIBLE, NOT_CONVERGED, OPTIMAL, SOLVER_ERROR

#: Public name -> the module that defines it.
_EXPORTS = {
    "CvxAvoidError": "cvxavoid.exceptions",
    "ProblemError": "cvxavoid.exceptions",
    "ScenarioError": "cvxavoid.exceptions",
    "SolverError": "cvxavoid.exceptions",
    "Planner": "cvxavoid.convex.planner",
    "plan": "cvxavoid.api",
    "PlanResult": "cvxavoid.result",
    "Scenario": "cvxavoid.scenario",
    "Track": "cvxavoid.scenario",
    "SampledPath": "cvxavoid.scenario",
    "bundled_scenarios": "cvxavoid.scenario",
    "load_scenario": "cvxavoid.scenario",
    "OPTIMAL": "cvxavoid.status",
    "INFEASIBLE": "cvxavoid.status",
    "SOLVER_ERROR": "cvxavoid.status",
    "NOT_CONVERGED": "cvxavoid.status",
}

__all__ = [
    "CvxAvoidError", "ProblemError", "ScenarioError", "SolverError",
    "Planner", "plan", "PlanResult", "Scenario", "Track", "SampledPath", "bundled_scenarios",
    "load_scenario",
    "OPTIMAL", "INFEASIBLE", "SOLVER_ERROR", "NOT_CONVERGED", "__version__",
]


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'cvxavoid' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
