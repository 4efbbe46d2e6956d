"""Free maneuvers (all channels at once) by sequential convex programming (:mod:`~cvxavoid.free.scp`).

The keep-out ball is nonconvex when several channels move; SCP replaces it by tangent
half-spaces, starting from every one-sided plan of :mod:`cvxavoid.convex`. Local, not certified.

May import: everything below it (foundation, ``scenario``, ``encounter``, ``transcription``,
``verification``, ``result``, ``convex``).
"""

__all__: list[str] = []
