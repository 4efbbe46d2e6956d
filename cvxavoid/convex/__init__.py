"""The one-sided convex planner: each passing side is a QP, the side search certifies the optimum.

Owns the DPP QP (:mod:`~cvxavoid.convex.problem`), the linear keep-out bounds of a side
(:mod:`~cvxavoid.convex.bounds`), the dual lower bounds (:mod:`~cvxavoid.convex.relaxation`), the
branch and bound over sides (:mod:`~cvxavoid.convex.sides`), the exact active-set fast path
(:mod:`~cvxavoid.convex.fastpath`) and :class:`~cvxavoid.convex.planner.Planner`, which runs the
pipeline transcription -> QP -> side search -> verification -> result.

May import: the foundation, ``scenario``, ``encounter``, ``transcription``, ``verification`` and
``result``. Not ``free``, ``evidence``, ``flight`` or anything above.
"""

__all__: list[str] = []
