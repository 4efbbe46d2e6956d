"""Legendre–Gauss pseudospectral transcription of the channel models.

Owns the LG primitives (:mod:`~cvxavoid.transcription.lg`: nodes, weights, the N x (N+1)
differentiation matrix), meshes (:mod:`~cvxavoid.transcription.mesh`), the linear channel models
of eq. (1) (:mod:`~cvxavoid.transcription.model`), scaling (:mod:`~cvxavoid.transcription.scaling`),
the collocation itself (:mod:`~cvxavoid.transcription.collocation`), the resulting piecewise
polynomial trajectories (:mod:`~cvxavoid.transcription.trajectory`) and the choice of mesh and
keep-out sample times for an encounter (:mod:`~cvxavoid.transcription.discretization`).

May import: the foundation, ``scenario`` and ``encounter``. No solver, no CVXPY.
"""

__all__: list[str] = []
