"""Intruders on any known trajectory: :class:`~cvxavoid.scenario.SampledPath`.

The class is an intruder type of the scenario data model (:mod:`cvxavoid.scenario`), which the
loader validates like a straight :class:`~cvxavoid.scenario.Track`; this module keeps its
import path for the encounter layer.
"""

from __future__ import annotations

from cvxavoid.scenario import SampledPath

__all__ = ["SampledPath"]
