"""Flying a plan: result correction by LQR tracking (eqs. (13)-(14)), plants, disturbances,
closed-loop simulation and Monte Carlo studies.

Owns :mod:`~cvxavoid.flight.lqr`, :mod:`~cvxavoid.flight.plants` (eq. (1) and a rigid-body
quadrotor), :mod:`~cvxavoid.flight.disturbances`, :mod:`~cvxavoid.flight.simulation` and
:mod:`~cvxavoid.flight.montecarlo`.

May import: every planning layer and :mod:`cvxavoid.api` (a margin study re-plans); not
``evidence``, plotting or the CLI.
"""

__all__: list[str] = []
