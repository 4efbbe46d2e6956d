"""``pair_coordinates``: the single-pair ``(D_n, alpha)`` in plain floats, against the
vectorized :func:`cvxavoid.encounter.relative.relative` (the definitions are tested in
``tests/test_encounter.py``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cvxavoid.encounter.relative import pair_coordinates, relative

RNG = np.random.default_rng(3)


def _pairs():
    """Random 3-D pairs (both signs of the vertical cross component, diverging ones), a
    co-altitude pair and a head-on pair (alpha = 0)."""
    for _ in range(40):
        yield tuple(tuple(RNG.normal(0.0, s, 3).tolist()) for s in (80.0, 6.0, 80.0, 6.0))
    yield (0.0, 0.0, 50.0), (5.0, 0.0, 0.0), (300.0, 40.0, 50.0), (-4.0, 1.0, 0.0)
    yield (0.0, 0.0, 0.0), (5.0, 0.0, 0.0), (100.0, 0.0, 0.0), (-5.0, 0.0, 0.0)


@pytest.mark.parametrize("pair", list(_pairs()))
def test_pair_coordinates_are_relatives(pair):
    rel = relative(*pair, safety_distance=20.0)
    d_n, alpha = pair_coordinates(*pair)
    assert isinstance(d_n, float) and isinstance(alpha, float)
    assert d_n == pytest.approx(float(rel.D_n), rel=1e-15)
    assert alpha == pytest.approx(float(rel.alpha), rel=1e-15, abs=1e-300)


def test_signs_cover_both_sides():
    """The random pairs above reach both signs of alpha (the sign branch is exercised)."""
    signs = {math.copysign(1.0, pair_coordinates(*p)[1]) for p in _pairs()}
    assert signs == {-1.0, 1.0}


def test_no_relative_motion():
    """|v_r| = 0: D_n inf and alpha NaN, as relative()."""
    pair = ((0.0, 0.0, 0.0), (1.0, 2.0, 0.0), (10.0, 0.0, 0.0), (1.0, 2.0, 0.0))
    rel = relative(*pair, safety_distance=20.0)
    d_n, alpha = pair_coordinates(*pair)
    assert d_n == math.inf == float(rel.D_n)
    assert math.isnan(alpha) and math.isnan(float(rel.alpha))
