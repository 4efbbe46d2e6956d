"""Numba kernels compiled on first use: one place for the "compiled, or None" rule.

A module with a hot loop writes it as a plain Python function (its NumPy twin computes the same
numbers) and asks :func:`compiled` for it when it needs it: the function compiled by Numba
(``njit(cache=True, nogil=True)``: compiled once per process, or loaded from the on-disk
cache), or ``None`` where Numba is not installed, and the caller then runs the twin.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import cache

__all__ = ["compiled"]


@cache
def compiled(fn: Callable) -> Callable | None:
    """``fn`` compiled by Numba (first call compiles or loads it from the cache), or None when
    Numba is not installed."""
    try:
        import numba
    except ImportError:
        return None
    return numba.njit(cache=True, nogil=True)(fn)
