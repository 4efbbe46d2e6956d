"""Conversion of results to JSON-friendly Python values (one helper for every result type)."""

from __future__ import annotations

import math
import sys
from typing import Any

__all__ = ["jsonable"]


def jsonable(x: Any) -> Any:
    """Recursively turn numpy arrays and scalars into lists, floats, ints and bools.

    Non-finite floats become ``None`` (JSON has no nan / inf).
    """
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    # numpy values exist only once numpy is imported; this module does not import it, so that
    # the modules importing it (bench, the CLI's light commands) do not load numpy
    np = sys.modules.get("numpy")
    if np is not None:
        if isinstance(x, np.ndarray):
            return jsonable(x.tolist())
        if isinstance(x, np.bool_):
            return bool(x)
        if isinstance(x, np.integer):
            return int(x)
        if isinstance(x, np.floating):
            x = float(x)
    if isinstance(x, bool):
        return x
    if isinstance(x, int):
        return int(x)
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    return x
