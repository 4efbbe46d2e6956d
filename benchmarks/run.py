"""Benchmark runner: ``python -m benchmarks.run [--quick] [--json PATH] [--csv PATH] [--plots DIR]``.

A thin wrapper over :func:`cvxavoid.bench.main` (also ``cvxavoid bench``); see that module for
what is measured. ``--quick`` takes under a minute on 2 cores; the full run, whose table is in
``benchmarks/README.md``, takes several minutes.

``python -m benchmarks.run baselines [--quick] [--json PATH] [--markdown PATH]`` runs the section
"Against what a user would pick instead" (:func:`cvxavoid.baselines.main`): the planner's whole
call against practitioners' baselines on exact zero-order-hold grids, each at the coarsest grid
found meeting accuracy and safety (:func:`cvxavoid.baselines.coarsest_passing`: doubling, then
bisection to within 10 %). The full run takes about 11 min on 2 cores (654 s on 7f152e6);
``--quick`` takes about 10 s.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

__all__ = ["main"]


def main(argv: Sequence[str] | None = None) -> int:
    """Dispatch: ``baselines ...`` to :func:`cvxavoid.baselines.main`, anything else to
    :func:`cvxavoid.bench.main`."""
    args = list(sys.argv[1:] if argv is None else argv)
    if args[:1] == ["baselines"]:
        from cvxavoid import baselines

        return baselines.main(args[1:])
    from cvxavoid import bench

    return bench.main(args)


if __name__ == "__main__":
    raise SystemExit(main())
