"""Honest statuses (issue 16): an inaccurate infeasibility never prunes a certified search, and
an SCP cut short says so (status ``not_converged``, CLI exit code 5)."""

from __future__ import annotations

import itertools
import math

import cvxpy as cp
import numpy as np
import pytest
from helpers import run_cli, strict_json

from cvxavoid import cli
from cvxavoid.api import plan
from cvxavoid.convex.planner import Planner
from cvxavoid.convex.problem import INFEASIBLE_VIOLATION, UNBOUNDED, QPSolution
from cvxavoid.convex.sides import search_sides
from cvxavoid.exceptions import ProblemError
from cvxavoid.scenario import load_scenario
from cvxavoid.status import INFEASIBLE, INFEASIBLE_INACCURATE, NOT_CONVERGED, OPTIMAL, SOLVER_ERROR


@pytest.fixture(scope="module")
def sim1():
    return load_scenario("simulation1")


@pytest.fixture(scope="module")
def certified(sim1):
    res = Planner(sim1).solve()
    assert res.status == OPTIMAL and res.certificate["certified"]
    return res


def _inaccurate_on(qp, side: str, monkeypatch) -> None:
    """Make CVXPY report ``infeasible_inaccurate`` for the QPs of one side (one intruder:
    left = lower keep-out bounds, right = upper ones), as Clarabel does on hard problems."""
    solve = qp.problem.solve

    def fake(*args, **kwargs):
        out = solve(*args, **kwargs)
        lower = np.any(qp.lo.value > -0.5 * UNBOUNDED)
        upper = np.any(qp.hi.value < 0.5 * UNBOUNDED)
        if (side == "left" and lower) or (side == "right" and upper):
            qp.problem._status = cp.INFEASIBLE_INACCURATE
            return math.inf
        return out

    monkeypatch.setattr(qp.problem, "solve", fake)


def test_inaccurate_infeasible_side_is_not_pruned_while_certified(sim1, certified, monkeypatch):
    # Clarabel (the default) has no fallback solver: the old code pruned this side as
    # infeasible and certified the other, worse side as the global optimum
    (best,) = certified.side
    p = Planner(sim1)
    _inaccurate_on(p.qp, best, monkeypatch)
    res = p.solve()
    assert res.status == SOLVER_ERROR and not res.certificate["certified"]
    assert res.certificate["pruned_infeasible"] == 0 and res.certificate["solver_failures"] == 1
    (failed,) = [c for c in res.candidates if c["status"] == SOLVER_ERROR]
    assert failed["sides"] == [best]
    assert failed["status_detail"].startswith("infeasible_inaccurate; not confirmed")
    # the best of the sides that solved is returned, verified, and says it is not certified
    assert res.side != certified.side and res.cost > certified.cost
    assert res.verification.ok and "not certified" in res.message


def test_confirmed_inaccurate_infeasibility_prunes(sim1, certified, monkeypatch):
    # the same answer, confirmed by the phase-1 LP (stubbed: the real side is feasible), prunes
    (best,) = certified.side
    p = Planner(sim1)
    _inaccurate_on(p.qp, best, monkeypatch)
    monkeypatch.setattr(p.qp, "min_violation", lambda lo, hi: 10 * INFEASIBLE_VIOLATION)
    res = p.solve()
    assert res.status == OPTIMAL and res.certificate["certified"]
    assert res.certificate["pruned_infeasible"] == 1 and res.side != certified.side
    (pruned,) = [c for c in res.candidates if c["status"] == INFEASIBLE]
    assert "confirmed by the phase-1 LP" in pruned["status_detail"]


def test_phase_one_violation_is_exact_on_contradictory_bounds(sim1, certified):
    p = Planner(sim1)
    (best,) = certified.side
    sign = {"left": 1, "right": -1}[best]
    from cvxavoid.encounter.analysis import analyze

    lo, hi = p._bounds(analyze(sim1, p.axis), {0: sign})
    # the certified side is feasible: no violation is forced
    assert p.qp.min_violation(lo, hi) <= INFEASIBLE_VIOLATION
    failed = QPSolution(INFEASIBLE_INACCURATE, math.nan, None, None, 0.0, 0.0, "infeasible_inaccurate")
    assert p.qp.confirm_infeasible(lo, hi, failed).status == SOLVER_ERROR
    # an empty interval [0.5, 0.4] at one sample forces a violation of at least 0.05
    k = int(np.argmax(lo if sign > 0 else -hi))
    lo[k], hi[k] = 0.5, 0.4
    assert p.qp.min_violation(lo, hi) >= 0.05 - 1e-9
    assert p.qp.confirm_infeasible(lo, hi, failed).status == INFEASIBLE


def _sol(status, objective=math.nan, z=None):
    return QPSolution(status, objective, z, None, 0.0, 0.0, status)


@pytest.mark.parametrize(
    ("failure", "failed_bound", "certified"),
    [
        (INFEASIBLE_INACCURATE, 0.5, False),  # an unconfirmed infeasibility is a failure
        (SOLVER_ERROR, 0.5, False),  # a cheaper side could hide behind the failure
        (SOLVER_ERROR, 3.0, True),  # the failed node's bound is above the final optimum
    ],
)
def test_search_prunes_only_on_established_infeasibility(failure, failed_bound, certified):
    # two keep-outs; node (+, .) costs 1 and branches, (+, +) fails, (+, -) costs 5,
    # (-, .) costs 2 and keeps clear of keep-out 1 on its own
    objective = {(1,): 1.0, (1, -1): 5.0, (-1,): 2.0}
    bound = {(1,): 0.5, (-1,): 1.5, (1, 1): failed_bound, (1, -1): 1.0}

    def key(a):
        return tuple(a[k] for k in sorted(a))

    def solve(a):
        if key(a) == (1, 1):
            return _sol(failure)
        return _sol(OPTIMAL, objective[key(a)], np.array([float(key(a) == (-1,))]))

    def clear_of(z, k):
        return 1 if z[0] else 0  # only the (-, .) solution keeps clear of keep-out 1

    out = search_sides(2, [(1, -1), (1, -1)], solve, clear_of, lambda a: bound[key(a)])
    assert out.pruned_infeasible == 0
    assert out.certified is certified and out.errors == (0 if certified else 1)
    assert out.best.signs == (-1, 1) and out.best.objective == 2.0


@pytest.mark.parametrize(("seed", "tie"), [(s, False) for s in range(6)] + [(0, True)])
def test_search_finds_the_brute_force_optimum_best_bound_first(seed, tie):
    # synthetic sides: a partial assignment costs the sum of its sides' costs (a relaxation of
    # every completion), its lower bound is 0.9 of that, and no solution keeps clear of a
    # keep-out it was not asked to; 1 to 3 keep-outs, on odd seeds the last one's side forced.
    # The search returns the cheapest full assignment (brute force), visits the first level's
    # sides in increasing lower bound (a tie: in the order of the choices), and accounts for
    # every node it made
    rng = np.random.default_rng(seed)
    n = 1 if tie else 1 + seed % 3
    cost = {(k, s): rng.uniform(0.5, 2.0) for k in range(n) for s in (1, -1)}
    if tie:
        cost[0, -1] = cost[0, 1]
    choices = [(1, -1)] * n
    if seed % 2:
        choices[-1] = (-1,)
    solved = []

    def total(signs):
        return sum(cost[k, s] for k, s in enumerate(signs))

    def signs(a):
        return tuple(a[k] for k in sorted(a))

    def solve(a):
        solved.append(signs(a))
        return _sol(OPTIMAL, total(solved[-1]), np.zeros(1))

    out = search_sides(n, choices, solve, lambda z, k: 0, lambda a: 0.9 * total(signs(a)))
    brute = min(itertools.product(*choices), key=total)  # the first of equal costs
    assert out.certified and out.best.signs == brute and out.best.objective == total(brute)
    first = min(choices[0], key=lambda s: cost[0, s])  # min keeps the first of a tie
    assert solved[0] == (first,)
    assert all(c.status in (OPTIMAL, "pruned", "branched") for c in out.candidates)
    assert out.pruned_bound == sum(c.status == "pruned" for c in out.candidates)
    assert sum(c.solution is not None for c in out.candidates) == len(solved)


def test_scp_capped_at_one_iteration_is_not_converged(capsys):
    # solve_free(..., max_iter=1) through the CLI (cvxavoid.api.plan passes --max-iter on)
    code, out, err = run_cli(capsys, "solve", "near_head_on", "--maneuver", "free", "--max-iter",
                             "1", "--json")
    assert code == cli.EXIT_NOT_CONVERGED == 5, err
    res = strict_json(out)
    cert = res["certificate"]
    assert res["status"] == NOT_CONVERGED and len(res["history"]) == 1
    assert cert["converged"] is False and cert["checks"]["converged"] is False
    # the guarantee claims only what was checked: no convergence, so no local optimum
    assert "did not converge" in cert["guarantee"] and "KKT" not in cert["guarantee"]
    assert "not a local optimum" in res["message"]
    # the best feasible plan found is still returned, and it passed the verification
    assert cert["checks"]["verified"] is True and res["verification"]["ok"]
    assert math.isfinite(res["cost"]) and res["cost"] <= cert["best_one_sided_cost"]


def test_exit_code_table_documents_not_converged(capsys):
    code, out, _ = run_cli(capsys, "solve", "--help")
    assert code == 0 and "--max-iter" in out
    assert "5  not converged" in out
    assert "- 5 -- not converged" in cli.__doc__


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda sc: Planner(sc, fast="bogus"), "fast: 'bogus' is not one of"),
        (lambda sc: Planner(sc, fast=1), "fast: 1 is not one of"),
        (lambda sc: plan(sc, max_iter=3), "max_iter: applies to free maneuvers"),
        (lambda sc: plan(sc, maneuver="free", max_iter=0), "max_iter: expected an integer >= 1"),
    ],
)
def test_bad_options(sim1, call, match):
    with pytest.raises(ProblemError, match=match):
        call(sim1)


def test_no_feasible_one_sided_start_does_not_make_the_free_maneuver_infeasible(capsys):
    # the channels combined may reach r where each alone cannot: only a blocked route end is an
    # infeasibility of the free maneuver (bundled blocked_end, tests/test_scp.py)
    import dataclasses

    from cvxavoid.free.scp import solve_free

    start = dataclasses.replace(plan(load_scenario("no_conflict")), status=INFEASIBLE,
                                cost=math.nan, message="injected: no feasible side")
    sc = load_scenario("near_head_on").replace(maneuver="free", side="auto")
    res = solve_free(sc, starts=[("lateral:left", start), ("vertical:up", start)])
    assert res.status == NOT_CONVERGED and math.isnan(res.cost) and res.history == []
    assert "feasibility is not established" in res.message
    assert cli._exit_code(res) == cli.EXIT_NOT_CONVERGED
    assert capsys.readouterr().err == ""  # no verification warning for a result without a plan


def test_mesh_error_above_tolerance_after_the_last_round_is_not_optimal(sim1, monkeypatch):
    # Simulation I at degree 5 needs a refinement round to meet 1e-4 r; with no rounds allowed
    # the plan (the optimum on the first mesh, safe) fails the mesh tolerance: the old code
    # still called it optimal and certified
    from cvxavoid.convex import planner

    monkeypatch.setattr(planner, "MAX_MESH_ROUNDS", 0)
    sc = sim1.replace(discretization={"degree": 5})
    res = plan(sc)
    tol = 1e-4 * sc.safety_distance
    assert res.mesh["rounds"] == 0 and res.mesh["mesh_error"] > tol
    assert res.status == NOT_CONVERGED and not res.certificate["certified"]
    assert f"mesh error {res.mesh['mesh_error']:.3g} m" in res.message and f"{tol:.3g} m" in res.message
    assert "not certified: mesh refinement stopped" in res.certificate["summary"]
    # the best plan is kept: finite cost, the passing side, a safe trajectory
    assert math.isfinite(res.cost) and res.side in (["left"], ["right"])
    assert res.min_separation >= sc.safety_distance * (1 - 1e-4)
    # its verification fails on the mesh error only: exit 4 (verification failed)
    assert not res.verification.ok and len(res.verification.problems) == 1
    assert cli._exit_code(res) == cli.EXIT_UNVERIFIED
