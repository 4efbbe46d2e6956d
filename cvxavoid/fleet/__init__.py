"""Fleets: several own UAVs deconflicted by priority (the paper's Simulation III, at scale).

- :mod:`cvxavoid.fleet.model` -- fleet files (:func:`load_fleet`, :class:`Fleet`).
- :mod:`cvxavoid.fleet.plan` -- screening, prioritized planning, independent verification
  (:func:`plan_fleet`).
- :mod:`cvxavoid.fleet.export` -- per-UAV CSV, Crazyswarm polynomial CSV, JSON summary.
- :mod:`cvxavoid.fleet.executor` -- local processes or Dask distributed.
"""

from cvxavoid.fleet.model import Fleet, FleetUAV, bundled_fleets, load_fleet
from cvxavoid.fleet.plan import FleetResult, UAVPlan, plan_fleet

__all__ = ["Fleet", "FleetUAV", "FleetResult", "UAVPlan", "bundled_fleets", "load_fleet", "plan_fleet"]
