"""Property tests: a random encounter gives a verified-safe plan or an explicit infeasible status.

Never an unsafe "optimal": every optimal result is checked over continuous time by the
solver-independent verification (cvxavoid.verification.verify), and its cost against the
trivial bounds: positive when the planned route is in conflict (a deviation is needed), exactly
0 when it is not.
"""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

from cvxavoid.api import plan
from cvxavoid.scenario import Scenario, Track


@st.composite
def encounters(draw):
    speed = draw(st.floats(2.0, 8.0))
    heading = draw(st.floats(0.0, 2 * math.pi))
    own_v = (speed * math.cos(heading), speed * math.sin(heading), 0.0)
    r = draw(st.floats(8.0, 30.0))
    maneuver = draw(st.sampled_from(["lateral", "vertical"]))
    n_intruders = draw(st.integers(1, 2))
    intruders = []
    for _ in range(n_intruders):
        t_cpa = draw(st.floats(12.0, 60.0))
        miss = draw(st.one_of(st.floats(0.0, 1.0), st.floats(1.0, 2.0))) * r
        miss_dir = draw(st.floats(0.0, 2 * math.pi))
        elev = draw(st.floats(-0.5, 0.5))
        i_speed = draw(st.floats(0.0, 8.0))
        i_dir = draw(st.floats(0.0, 2 * math.pi))
        cpa = np.array(own_v) * t_cpa + miss * np.array(
            [math.cos(miss_dir) * math.cos(elev), math.sin(miss_dir) * math.cos(elev), math.sin(elev)]
        )
        v = np.array([i_speed * math.cos(i_dir), i_speed * math.sin(i_dir), 0.0])
        p0 = cpa - v * t_cpa
        assume(np.linalg.norm(p0) > r * 1.05)  # not already inside the safety distance
        intruders.append(Track(tuple(p0), tuple(v)))
    return Scenario(
        own=Track((0.0, 0.0, 0.0), own_v),
        intruders=tuple(intruders),
        safety_distance=r,
        horizon=60.0,
        maneuver=maneuver,
    )


@pytest.mark.slow  # 40 plans, ~11 s on 2 cores
@settings(
    max_examples=40,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
@given(encounters())
def test_random_encounters_are_safe_or_infeasible(sc):
    res = plan(sc)
    event(f"{res.status}, conflict={res.conflict}, intruders={len(sc.intruders)}")
    assert res.status in ("optimal", "infeasible"), (res.status, res.message)
    if res.status == "optimal":
        assert res.verification.safe, res.verification.problems
        assert res.verification.ok, res.verification.problems
        assert res.min_separation >= sc.safety_distance * (1 - 1e-4)
        if res.conflict:
            assert res.cost > 0.0
            assert res.certificate["certified"]
            assert all(s is not None for s, c in zip(res.side, res.conflicts, strict=False) if c)
        else:
            assert res.cost == 0.0
    else:
        assert math.isnan(res.cost) and res.message
