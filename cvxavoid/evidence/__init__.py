"""Evidence for the claims: an independent reference and a nonconvex NLP to compare against.

Owns the fine-grid zero-order-hold reference QP (:mod:`~cvxavoid.evidence.reference`, which by
design imports nothing of the planner: only ``exceptions`` and ``scenario``), the nonconvex NLP
on the planner's own discretization (:mod:`~cvxavoid.evidence.nlp`, IPOPT or SLSQP) and the
multi-start comparison (:mod:`~cvxavoid.evidence.certify`).

May import: every planning layer; not ``flight``, plotting or the CLI.
"""

__all__: list[str] = []
