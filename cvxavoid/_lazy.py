"""Modules imported on first use, so that the light commands do not load the numerical stack.

``np = on_first_use("numpy")`` gives a stand-in whose first attribute look-up imports numpy;
after that ``np.asarray`` and the rest are numpy's own (from ``sys.modules``). Loading and
validating a scenario, the CLI's argument parsing and ``cvxavoid bench --help`` need no numpy
(``benchmarks/cli_latency.py``).
"""

from __future__ import annotations

import importlib
import sys
from typing import Any

__all__ = ["on_first_use", "is_ndarray"]


class _OnFirstUse:
    """A module imported when one of its attributes is first used."""

    def __init__(self, name: str) -> None:
        self._name = name

    def __getattr__(self, attr: str) -> Any:
        return getattr(importlib.import_module(self._name), attr)

    def __repr__(self) -> str:
        return f"<module {self._name!r}, imported on first use>"


def on_first_use(name: str) -> Any:
    """A stand-in for module ``name`` that imports it when an attribute is first looked up."""
    return _OnFirstUse(name)


def is_ndarray(value: Any) -> bool:
    """Whether ``value`` is a numpy array, without importing numpy (none exists before)."""
    numpy = sys.modules.get("numpy")
    return numpy is not None and isinstance(value, numpy.ndarray)
