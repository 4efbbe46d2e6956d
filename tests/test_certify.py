"""Global optimality of the one-sided convex result, checked against a multi-start NLP."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cvxavoid.convex.planner import Planner
from cvxavoid.evidence.certify import CERTIFY_RTOL, certify
from cvxavoid.evidence.nlp import NLPProblem, casadi_available, initial_guesses
from cvxavoid.scenario import load_scenario

needs_ipopt = pytest.mark.skipif(not casadi_available(), reason="needs CasADi + IPOPT")

#: One-sided problems: (bundled encounter, maneuver, NLP starts). The lateral ones have
#: side-switching NLP local optima, and IPOPT takes 0.1-5 s per start on them (CPU time; ~26 s
#: and ~18 s for 20 starts); the vertical ones ~0.1 s. The lateral ones run 6 starts: the two
#: side guesses and 4 random ones (7 s and 3 s), which on both already end in all three kinds of
#: outcome (the convex optimum, the other side's optimum, side-switching points).
#: near_head_on / lateral with 20 starts is notebook 02 (tests/test_notebooks.py), which asserts
#: the same certificate. All ten one-sided problems with 20 starts: ``python -m
#: benchmarks.certify``.
ONE_SIDED = [
    pytest.param("simulation1", "lateral", 6, marks=pytest.mark.slow),
    ("oblique_left", "lateral", 6),
    ("vertical_crossing", "vertical", 20),
    ("near_head_on", "vertical", 20),
    ("simulation1", "vertical", 20),
    ("oblique_left", "vertical", 20),
    ("two_intruders", "vertical", 20),
]
KEYS = {
    "convex_cost", "nlp_costs", "nlp_best", "gap", "certified", "worse_fraction", "starts", "seed",
    "method", "nlp_runs", "summary",
}  # fmt: skip


@needs_ipopt
@pytest.mark.parametrize(("name", "maneuver", "starts"), ONE_SIDED,
                         ids=lambda v: v if isinstance(v, str) else f"{v}starts")
def test_no_nlp_start_beats_the_certified_convex_optimum(name, maneuver, starts, record_property):
    sc = load_scenario(name).replace(maneuver=maneuver, side="auto")
    rep = certify(sc, starts=starts, seed=0, method="ipopt")
    assert KEYS <= set(rep)
    json.dumps(rep)
    assert rep["starts"] == starts and len(rep["nlp_costs"]) == starts and rep["method"] == "ipopt"
    assert rep["convex_status"] == "optimal"
    feasible = [c for c in rep["nlp_costs"] if c is not None]
    assert feasible, "no NLP start ended feasible"
    # the certificate: no feasible NLP point is cheaper than the convex optimum
    assert rep["certified"]
    assert min(feasible) >= rep["convex_cost"] * (1 - CERTIFY_RTOL)
    assert rep["gap"] >= -CERTIFY_RTOL
    # and the NLP is the same problem: some start reaches the convex optimum
    assert rep["gap"] <= 1e-4
    # a local solver does not always find it
    assert 0.0 <= rep["worse_fraction"] <= 1.0
    record_property("worse_fraction", rep["worse_fraction"])
    record_property("failed_fraction", rep["failed_fraction"])
    # "mixed" local optima switch sides between samples: inside a window that cuts the sphere in
    # continuous time; at a window's edge rows (just outside it, where only the chord
    # compensation bounds the NLP) it need not: one start of oblique_left ends there at 25.00002 m
    # with the exact compensation. Either way such a run is not the certified optimum
    r = sc.safety_distance
    for run in rep["nlp_runs"]:
        if run["sides"] and "mixed" in run["sides"]:
            assert run["outcome"] != "same"
            cut = run["continuous_separation"] < r * (1 - 1e-3)
            assert cut or run["cost"] is None or run["cost"] > rep["convex_cost"] * 1.01
        if run["outcome"] == "same":
            assert run["continuous_separation"] >= r * (1 - 1e-4)


def test_scipy_slsqp_agrees_with_the_convex_optimum():
    """The always-available reference: scipy SLSQP in the null space of the LG equations."""
    sc = load_scenario("vertical_crossing")
    rep = certify(sc, starts=4, seed=1, method="slsqp")
    assert rep["method"] == "slsqp" and len(rep["nlp_costs"]) == 4
    assert rep["certified"]
    # from the guess on the optimal side, SLSQP lands on the convex optimum
    down = next(r for r in rep["nlp_runs"] if r["start"] == "side:down")
    assert down["feasible"] and down["cost"] == pytest.approx(rep["convex_cost"], rel=1e-6)
    up = next(r for r in rep["nlp_runs"] if r["start"] == "side:up")
    assert up["outcome"] == "worse" and up["sides"] == ["up"]


@needs_ipopt
def test_scipy_and_ipopt_reach_the_same_local_optima():
    sc = load_scenario("vertical_crossing")
    planner = Planner(sc)
    planner.solve()
    nlp = NLPProblem(planner)
    for label, z0 in initial_guesses(nlp, 2, seed=0):  # the two side guesses
        a, b = nlp.solve(z0, method="ipopt"), nlp.solve(z0, method="slsqp")
        assert a.feasible and b.feasible, label
        assert a.cost == pytest.approx(b.cost, rel=1e-5), label
        assert nlp.side_signs(a.z) == nlp.side_signs(b.z)


def test_initial_guesses_are_dynamically_consistent_and_seeded():
    sc = load_scenario("two_intruders")
    planner = Planner(sc)
    planner.solve()
    nlp = NLPProblem(planner)
    g1 = initial_guesses(nlp, 8, seed=3)
    g2 = initial_guesses(nlp, 8, seed=3)
    g3 = initial_guesses(nlp, 8, seed=4)
    combos = ["side:left,left", "side:left,right", "side:right,left", "side:right,right"]
    assert [lab for lab, _ in g1][:4] == combos
    for (_, a), (_, b) in zip(g1, g2, strict=True):
        assert np.array_equal(a, b)
    assert not np.allclose(g1[-1][1], g3[-1][1])
    for _, z in g1:
        assert np.abs(nlp.A_eq @ z - nlp.b_eq).max() < 1e-8
    # the side guesses are on their sides and clear of the keep-out
    for (label, z), want in zip(g1[:4], ([1, 1], [1, -1], [-1, 1], [-1, -1]), strict=True):
        assert nlp.side_signs(z) == want, label
        assert nlp.keepout_margin(z).min() >= 0.0, label


def test_no_conflict_is_trivially_certified():
    rep = certify(load_scenario("no_conflict"), starts=3)
    assert rep["certified"] and rep["convex_cost"] == 0.0 and rep["nlp_costs"] == []
    assert "no conflict" in rep["summary"]
