"""Solver-independent verification of a planned trajectory (:mod:`~cvxavoid.verification.verify`).

Owns the checks that never trust the solver: dynamics residuals, continuity and boundary
states, input and attitude limits, and separation from every intruder over continuous time.

May import: the foundation, ``scenario``, ``encounter`` and ``transcription``.
"""

__all__: list[str] = []
