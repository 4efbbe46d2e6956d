"""Accuracy of the default planner against the independent fine-grid ZOH reference.

Reference values are computed in the tests by ``cvxavoid.evidence.reference.reference_solve``: the same
channel problem discretized exactly with zero-order hold (scipy.linalg.expm, thousands of
steps, keep-out at every step), solved as a sparse QP, sharing no code with the LG planner.
"""

from functools import cache

import numpy as np
import pytest
from helpers import cached_plan

from cvxavoid.api import plan
from cvxavoid.evidence.reference import reference_solve
from cvxavoid.scenario import load_scenario

ENCOUNTERS = [
    "simulation1",
    "oblique_left",
    "oblique_right",
    "near_head_on",
    "vertical_crossing",
    "two_intruders",
]
SINGLE = ["simulation1", "oblique_left", "near_head_on", "vertical_crossing"]


@cache
def reference(name: str, sides: tuple | None = None):
    return reference_solve(load_scenario(name), sides=sides)


def planned(name: str, solver: str = "CLARABEL", side: str | None = None):
    return cached_plan(name, solver=solver, side=side)  # once per session, shared


@pytest.mark.parametrize("name", ENCOUNTERS)
def test_default_mesh_within_half_percent_of_reference(name):
    ref, res = reference(name), planned(name)
    r = res.scenario.safety_distance
    assert ref.status == "optimal" and res.status == "optimal"
    assert res.cost == pytest.approx(ref.cost, rel=5e-3)
    assert tuple(res.passing_sides) == tuple(ref.sides)  # the reference's best sides
    assert res.min_separation >= r * (1 - 1e-4)  # continuous time
    assert res.verification.ok, res.verification.problems
    assert res.certificate["certified"]


@pytest.mark.parametrize("name", SINGLE)
def test_every_side_within_half_percent_of_reference(name):
    sc = load_scenario(name)
    names = ("left", "right") if sc.maneuver == "lateral" else ("up", "down")
    for side in names:
        ref = reference(name, (side,))
        res = planned(name, side=side)
        assert res.side == [side]
        assert res.cost == pytest.approx(ref.cost, rel=5e-3), side
        assert res.min_separation >= sc.safety_distance * (1 - 1e-4)


def test_mirror_image_gives_same_cost_and_mirrored_side():
    left, right = planned("oblique_left"), planned("oblique_right")
    assert left.side == ["left"] and right.side == ["right"]
    assert left.cost == pytest.approx(right.cost, rel=1e-9)


def test_convergence_with_mesh_size():
    sc = load_scenario("simulation1")
    ref = reference("simulation1").cost
    errors = []
    for seg in (3.2, 1.6, 0.8, 0.4):
        res = plan(sc.replace(discretization={"segment_duration": seg}))
        assert res.verification.safe
        errors.append(abs(res.cost / ref - 1))
    assert all(b < a for a, b in zip(errors, errors[1:], strict=False)), errors
    assert errors[-1] < 2e-4


def test_paper_single_interval_node_only_cuts_the_sphere():
    """The paper's set-up (one polynomial, N = 41, keep-out at the nodes only).

    DESIGN.md quotes 350 and a continuous-time approach of 24.08 m for this case.
    """
    sc = load_scenario("simulation1")
    res = cached_plan(sc.replace(discretization={"mesh": "single", "degree": 41, "keepout": "nodes"}))
    assert res.status == "optimal"
    # between the nodes the path enters the 25 m sphere: 24.0845 m by the sampled verification
    # of commit 5bc5040 (the analytic one at degree 82 must not report more; test_verify
    # compares it with a fine minimization)
    assert res.min_separation == pytest.approx(24.0845, abs=1e-4)
    assert not res.verification.safe and not res.ok
    assert "separation" in res.message
    assert abs(res.cost / reference("simulation1").cost - 1) > 0.05  # unresolved: 15 % off
    # the same single polynomial with the dense keep-out is safe, though still inaccurate
    dense = plan(sc.replace(discretization={"mesh": "single", "degree": 41}))
    assert dense.verification.safe


#: Every bundled encounter but oblique_right, the mirror image of oblique_left (y -> -y: the same
#: QPs with the side reversed; the mirror test above checks that mirroring holds). OSQP takes
#: ~17 s on two_intruders (three QPs), hence slow.
SOLVER_AGREEMENT = [pytest.param(n, marks=pytest.mark.slow) if n == "two_intruders" else n
                    for n in ENCOUNTERS + ["blocked_end", "no_conflict"] if n != "oblique_right"]


@pytest.mark.parametrize("name", SOLVER_AGREEMENT)
def test_clarabel_and_osqp_agree(name):
    a, b = planned(name), planned(name, solver="OSQP")
    assert a.status == b.status
    if a.status == "optimal":
        assert b.cost == pytest.approx(a.cost, rel=1e-3, abs=1e-9)
        assert a.side == b.side
        assert b.verification.safe


def test_node_lower_bounds_never_exceed_costs():
    # every solved node's cheap relaxation bound is below its QP optimum (a valid bound)
    for name in ENCOUNTERS:
        for c in planned(name).candidates:
            if c["cost"] is not None:
                assert c["lower_bound"] <= c["cost"] * (1 + 1e-9)


def test_infeasible_encounter_is_reported_not_raised():
    res = planned("blocked_end")
    assert res.status == "infeasible" and np.isnan(res.cost)
    assert res.certificate["pruned_infeasible"] == 2 and not res.certificate["certified"]
    assert reference("blocked_end").status == "infeasible"


def test_no_conflict_returns_planned_route():
    res = planned("no_conflict")
    assert res.status == "optimal" and not res.conflict and res.cost == 0.0
    assert res.side == [None]
    route = res.frame.route(res.t)
    assert np.abs(res.position - route).max() == 0.0


@pytest.mark.parametrize("name", ["simulation1", "near_head_on", "oblique_left", "two_intruders"])
def test_attitude_limit_bounds_roll_and_keeps_separation(name):
    free = planned(name)
    limited = plan(load_scenario(name).replace(attitude_limit=0.3))
    t = np.linspace(0.0, 60.0, 60_001)
    phi_free = np.abs(free.trajectories[1].states_at(t)[:, 2]).max()
    phi = np.abs(limited.trajectories[1].states_at(t)[:, 2]).max()
    assert phi_free > 1.0  # the paper's unbounded model asks for > 1 rad of roll
    assert phi <= 0.3 * 1.03 and limited.verification.ok, limited.verification.problems
    assert limited.cost > free.cost  # a restriction can only cost more
    assert limited.side == free.side
    assert limited.min_separation >= limited.scenario.safety_distance * (1 - 1e-4)
