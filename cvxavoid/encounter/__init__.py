"""Encounter geometry: what the own UAV's planned route and the intruders' tracks imply.

Owns the route frame (along-track, left, up), intruder tracks relative to the route, the
closed-form keep-out windows of a one-channel maneuver (:mod:`~cvxavoid.encounter.geometry`)
and the analysis of one encounter (:mod:`~cvxavoid.encounter.analysis`). Relative (normalized)
coordinates and traffic files belong here too.

May import: the foundation (``exceptions``, ``status``, ``files``, ``jsonable``) and
``scenario``. Nothing numerical about transcriptions or solvers.
"""

__all__: list[str] = []
