"""SCP for the free maneuver: feasibility, convergence, and agreement with a multi-start NLP."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from helpers import cached_plan

from cvxavoid.api import plan
from cvxavoid.evidence.certify import certify
from cvxavoid.evidence.nlp import FreeNLP, casadi_available
from cvxavoid.free.scp import (
    FreePlanResult,
    FreeProblem,
    one_sided_starts,
    passing_sides,
    run_scp,
    solve_free,
)
from cvxavoid.scenario import load_scenario
from cvxavoid.status import INFEASIBLE, OPTIMAL
from cvxavoid.verification.verify import SEPARATION_RTOL, deviation_function

_REPORTS: dict[str, dict] = {}


def free(name: str) -> FreePlanResult:
    """solve_free of a bundled scenario as a free maneuver, computed once per session (shared
    with test_cli's ``solve --maneuver free``)."""
    return cached_plan(name, maneuver="free", side="auto")


def report(name: str) -> dict:
    """certify() of the free plan with IPOPT from 20 starts, computed once per session."""
    if name not in _REPORTS:
        res = free(name)
        _REPORTS[name] = certify(res.scenario, starts=20, seed=0, method="ipopt", reference=res)
    return _REPORTS[name]


def best_one_sided(name: str) -> float:
    """The certified optimum of the lateral and of the vertical maneuver; the smaller one."""
    sc = load_scenario(name)
    costs = [plan(sc, maneuver=m, side="auto").cost for m in ("lateral", "vertical")]
    return min(c for c in costs if math.isfinite(c))


def world_separation(res: FreePlanResult, samples: int = 200_001) -> float:
    """Independent continuous-time check: world positions of the plan against each intruder."""
    sc = res.scenario
    t = np.linspace(0.0, sc.horizon, samples)
    p = res.position_at(t)
    return float(min(np.min(np.linalg.norm(p - intr.at(t), axis=1)) for intr in sc.intruders))


ENCOUNTERS = [
    "near_head_on",
    "simulation1",
    pytest.param("two_intruders", marks=pytest.mark.slow),
]


@pytest.mark.parametrize("name", ENCOUNTERS)
def test_free_plan_improves_on_one_sided_and_is_safe(name):
    res = free(name)
    r = res.scenario.safety_distance
    assert res.status == OPTIMAL and res.ok, res.message
    assert res.maneuver == "free" and res.conflict
    # never worse than the best one-sided plan (certified optimum of each channel)
    one_sided = best_one_sided(name)
    assert res.cost <= one_sided * (1 + 1e-9)
    assert res.certificate["source"] == "scp" and res.cost < 0.7 * one_sided  # a real improvement
    # safe over continuous time, by the verifier and by an independent world-frame check
    assert res.min_separation >= r * (1 - SEPARATION_RTOL)
    assert world_separation(res) >= r * (1 - SEPARATION_RTOL)
    # converged within 30 iterations, with a reason
    assert res.certificate["converged"] and len(res.history) <= 30
    assert res.stop_reason.startswith("converged")
    assert not res.certificate["certified"] and "local" in res.certificate["guarantee"]
    # the guarantee is built from checks that were made, and here every one of them held
    checks = res.certificate["checks"]
    assert all(checks[k] for k in ("converged", "verified", "iterates_keep_samples",
                                   "cost_non_increasing", "no_worse_than_one_sided")), checks
    # result shape: three channels, three control columns
    assert set(res.trajectories) == {0, 1, 2}
    assert res.control.shape == (len(res.t), 3) and res.control_names == ["U3", "U2", "U1-mg"]
    assert len(res.side) == len(res.scenario.intruders)
    assert all(s in ("left", "right", "up", "down") for s in res.side)
    out = res.to_dict(trajectory=False)
    json.dumps(out)
    assert len(out["history"]) == len(res.history) and out["stop_reason"] == res.stop_reason


@pytest.mark.parametrize("name", ENCOUNTERS)
def test_iterates_feasible_and_cost_monotone(name):
    res = free(name)
    r = res.scenario.safety_distance
    costs = [h.cost for h in res.history]
    # inner approximation: every iterate keeps r at the samples and interval nodes
    assert max(h.sample_violation for h in res.history) <= 1e-7 * r
    # and, up to the second-order motion of the interval minima, between them
    assert max(h.max_violation for h in res.history) <= 1e-3 * r
    assert res.history[-1].max_violation <= 1e-5 * r
    # the cost never increases (beyond the QP tolerance and the interval-minimum motion)
    assert all(b <= a * (1 + 1e-5) for a, b in zip(costs, costs[1:], strict=False))
    # the first iteration already improves on its (one-sided) start
    best = min(res.runs, key=lambda rn: rn.cost)
    assert best.history[0].cost < best.start_cost


@pytest.mark.skipif(not casadi_available(), reason="needs CasADi + IPOPT")
@pytest.mark.parametrize("name", ENCOUNTERS)
def test_scp_within_one_percent_of_multistart_nlp(name):
    res = free(name)
    rep = report(name)
    assert rep["starts"] == 20 and len(rep["nlp_costs"]) == 20
    assert rep["nlp_best"] is not None
    assert rep["convex_cost"] == pytest.approx(res.cost)
    # the SCP optimum is within 1 % of the best of 20 NLP local optima ...
    assert res.cost <= rep["nlp_best"] * 1.01
    # ... and in fact within 0.01 %: the gap is the NLP imposing r at the samples only
    assert abs(rep["gap"]) < 1e-4
    assert 0.0 <= rep["worse_fraction"] <= 1.0


def test_near_head_on_has_two_local_optima():
    """The multi-start NLP finds two local optima ~44 % apart; SCP returns the better one."""
    if not casadi_available():
        pytest.skip("needs CasADi + IPOPT")
    res = free("near_head_on")
    rep = report("near_head_on")
    costs = sorted(c for c in rep["nlp_costs"] if c is not None)
    assert costs[-1] > 1.3 * costs[0]
    assert rep["worse_fraction"] > 0.1
    assert res.cost <= costs[0] * (1 + 1e-4)


def test_first_subproblem_is_an_inner_approximation():
    sc = load_scenario("near_head_on").replace(maneuver="free", side="auto")
    problem = FreeProblem(sc)
    assert problem.problem.is_dcp(dpp=True)
    label, start = one_sided_starts(sc)[0]
    run = run_scp(problem, start.trajectories, label=label, start_cost=start.cost, max_iter=1)
    assert run.iterations == 1 and run.z is not None
    it = problem.deviations(run.z)
    # true distance at every sample and node >= r (the QP tolerance aside)
    assert problem.node_distance(it) >= 1 - 1e-8
    # resuming the run continues the history
    run_scp(problem, run, max_iter=2)
    assert run.iterations == 3 and run.history[-1].iteration == 3


def test_passing_side_definition():
    from cvxavoid.encounter.geometry import RelativeTrack

    track = RelativeTrack(np.array([10.0, 0.0, 0.0]), np.array([-1.0, 0.0, 0.0]))

    def dev(offset):
        return lambda t: np.tile(np.asarray(offset, float), (len(np.atleast_1d(t)), 1))

    assert passing_sides(dev([0, 30, 5]), [track], 20.0)[0] == ["left"]
    assert passing_sides(dev([0, -30, 5]), [track], 20.0)[0] == ["right"]
    assert passing_sides(dev([0, 5, -30]), [track], 20.0)[0] == ["down"]
    sides, dirs, times = passing_sides(dev([0, 3, 40]), [track], 20.0)
    assert sides == ["up"] and times[0] == pytest.approx(10.0, abs=1e-2)
    assert np.linalg.norm(dirs[0]) == pytest.approx(1.0)


def test_summary_of_a_free_plan_names_where_it_passed(tmp_path):
    from cvxavoid.plotting import plot_plan

    res = free("near_head_on")  # the free plan goes round the intruder; no side was chosen
    line = res.summary().splitlines()[2]
    assert line.startswith("  free maneuver (along-track, lateral and vertical at once)")
    assert line.endswith(f"passes each intruder mostly on its: {res.side[0]} (at closest approach)")
    assert "side(s)" not in res.summary()
    title = plot_plan(res, tmp_path / "free.png")._suptitle.get_text()
    assert title.endswith(f"free maneuver, passes mostly on the {res.side[0]}") and "side:" not in title


def test_no_conflict_and_infeasible():
    res = solve_free(load_scenario("no_conflict"))
    assert res.status == OPTIMAL and res.cost == 0.0 and not res.conflict
    assert res.certificate["certified"] and res.history == []
    blocked = solve_free(load_scenario("blocked_end"))
    assert blocked.status == INFEASIBLE and math.isnan(blocked.cost) and blocked.message


def test_free_nlp_matches_scp_discretization():
    res = free("near_head_on")
    nlp = FreeNLP(res.problem)
    best = min((rn for rn in res.runs if rn.z is not None), key=lambda rn: rn.cost)
    z = nlp.stack(best.z)
    # same variables and cost; the SCP solution is feasible for the NLP (true keep-out at samples)
    assert nlp.cost(z) == pytest.approx(best.cost, rel=1e-12)
    assert nlp.max_violation(z) < 1e-6
    trajs = res.problem.trajectories(nlp.split(z))
    assert passing_sides(deviation_function(trajs), res.problem.tracks, res.scenario.horizon)[0] == res.side
