"""One report per intruder: the paper's relative coordinates plus DAIDALUS's metrics.

:func:`encounter_report` is what ``cvxavoid encounter`` prints: per intruder, in scenario order,
the fields of :data:`REPORT_FIELDS` in SI units (angles in degrees), ``None`` where a value does
not exist (no relative motion, no co-altitude time, no ``taumod``, no loss of separation).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from cvxavoid.encounter.daa import daa_metrics, relative_state, sphere_window
from cvxavoid.encounter.relative import relative
from cvxavoid.scenario import Track

__all__ = ["REPORT_FIELDS", "encounter_report", "report_table"]

#: The per-intruder keys of :func:`encounter_report`, in order.
REPORT_FIELDS = (
    "relative_speed", "distance", "D_n", "r_n", "alpha", "alpha_limit", "conflict",
    "horizontal_separation", "vertical_separation", "horizontal_closure_rate",
    "vertical_closure_rate", "tcpa", "dcpa", "hmd", "vmd", "tcoa", "taumod", "t_in", "t_out",
)  # fmt: skip


def _value(x) -> float | bool | None:
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    x = float(x)
    return x if math.isfinite(x) else None


def encounter_report(own: Track, intruders: Sequence[Track], *, lookahead: float,
                     safety_distance: float | None = None, normalized_safety: float | None = None,
                     dmod: float | None = None) -> list[dict[str, float | bool | None]]:
    """Relative coordinates and DAA metrics of the own UAV against each intruder.

    Parameters
    ----------
    own : Track
    intruders : sequence of Track
    lookahead : float
        For ``hmd``, ``vmd`` and the loss-of-separation window ``[t_in, t_out]`` (s).
    safety_distance, normalized_safety : float, optional
        ``r`` (m) or ``r_n`` (s, ``r = r_n |v_r|`` per intruder); exactly one.
    dmod : float, optional
        DMOD of ``taumod`` (m); default each pair's safety distance ``r`` (for a traffic file
        read with ``r`` = :data:`~cvxavoid.encounter.daa.DMOD` that is DAIDALUS's 0.66 nmi).

    Returns
    -------
    list of dict
        One dict per intruder with the keys of :data:`REPORT_FIELDS`; ``alpha`` and
        ``alpha_limit`` in degrees, ``t_in`` / ``t_out`` the window (s) of the sphere of radius
        ``r`` within ``[0, lookahead]``.
    """
    if not intruders:
        return []
    ip = np.array([t.position for t in intruders], float)
    iv = np.array([t.velocity for t in intruders], float)
    rel = relative(own.p0, own.v, ip, iv, safety_distance=safety_distance,
                   normalized_safety=normalized_safety)
    s, v = relative_state(own.p0, own.v, ip, iv)
    met = daa_metrics(s, v, lookahead, rel.safety_distance if dmod is None else dmod).as_dict()
    t_in, t_out = sphere_window(s, v, rel.safety_distance, lookahead)
    cols = {
        "relative_speed": rel.relative_speed, "distance": rel.distance, "D_n": rel.D_n,
        "r_n": rel.r_n, "alpha": np.degrees(rel.alpha), "alpha_limit": np.degrees(rel.alpha_limit),
        "conflict": rel.conflict, **met, "t_in": t_in, "t_out": t_out,
    }  # fmt: skip
    return [{k: _value(cols[k][i]) for k in REPORT_FIELDS} for i in range(len(intruders))]


def report_table(report: list[dict[str, float | bool | None]]) -> str:
    """A plain-text table of :func:`encounter_report` (one line per intruder)."""
    head = ("intruder", "|v_r| m/s", "D m", "D_n s", "r_n s", "alpha deg", "limit deg", "conflict",
            "tcpa s", "dcpa m", "t_in s", "t_out s")
    keys = ("relative_speed", "distance", "D_n", "r_n", "alpha", "alpha_limit", "conflict",
            "tcpa", "dcpa", "t_in", "t_out")

    def fmt(x) -> str:
        if x is None:
            return "-"
        if isinstance(x, bool):
            return "yes" if x else "no"
        return f"{x:.4g}" if abs(x) < 1e5 else f"{x:.4e}"

    rows = [head] + [(str(i), *(fmt(r[k]) for k in keys)) for i, r in enumerate(report)]
    widths = [max(len(row[j]) for row in rows) for j in range(len(head))]
    return "\n".join("  ".join(c.rjust(w) for c, w in zip(row, widths, strict=True)) for row in rows)
