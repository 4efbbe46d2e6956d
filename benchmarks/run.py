"""Benchmark runner: ``python -m benchmarks.run [--quick] [--json PATH] [--csv PATH] [--plots DIR]``.

A thin wrapper over :func:`cvxavoid.bench.main` (also ``cvxavoid bench``); see that module for
what is measured. ``--quick`` takes under a minute on 2 cores; the full run, whose table is in
``benchmarks/README.md``, takes several minutes.
"""

from __future__ import annotations

from cvxavoid.bench import main

__all__ = ["main"]

if __name__ == "__main__":
    raise SystemExit(main())
