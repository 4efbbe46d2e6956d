"""Encounter geometry: what the own UAV's planned route and the intruders' tracks imply.

Owns the route frame (along-track, left, up), intruder tracks relative to the route, the
closed-form keep-out windows of a one-channel maneuver (:mod:`~cvxavoid.encounter.geometry`)
and the analysis of one encounter (:mod:`~cvxavoid.encounter.analysis`); the paper's normalized
relative coordinates (:mod:`~cvxavoid.encounter.relative`), DAIDALUS's detect-and-avoid metrics
(:mod:`~cvxavoid.encounter.daa`) and the per-intruder report of ``cvxavoid encounter``
(:mod:`~cvxavoid.encounter.report`). Traffic files are read one layer down, in
:mod:`cvxavoid.traffic`, because the scenario loader needs them.

May import: the foundation (``exceptions``, ``status``, ``files``, ``jsonable``) and
``scenario``. Nothing numerical about transcriptions or solvers.
"""

__all__: list[str] = []
