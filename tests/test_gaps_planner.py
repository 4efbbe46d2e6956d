"""Gaps left by earlier sessions in the planner: a side whose QP failed and was re-solved by
the fallback solver (:meth:`cvxavoid.convex.planner.Planner._retry`) keeps the fallback's
keep-out multipliers, and the resolve check (:meth:`Planner._too_coarse`) uses them."""

from __future__ import annotations

import math

import numpy as np

from cvxavoid.convex import planner as planner_mod
from cvxavoid.convex.planner import FALLBACK_SOLVER, Planner
from cvxavoid.convex.problem import QPSolution
from cvxavoid.scenario import load_scenario
from cvxavoid.status import OPTIMAL, SOLVER_ERROR


def test_a_retried_side_keeps_the_fallbacks_duals_and_the_resolve_check_uses_them(monkeypatch):
    """The fast QP fails on every side (a planner on OSQP, so the fallback is Clarabel): each
    side is re-solved by the fallback, its solution keeps the fallback's keep-out multipliers
    (the same as the fallback's own solve of that side, to round-off), and the resolve check's
    weak-duality bound is computed from the best side's."""
    sc = load_scenario("vertical_crossing")
    planner = Planner(sc, solver="OSQP", fast=True)
    assert planner.solver != FALLBACK_SOLVER
    failed = []

    def fail(lo, hi):
        failed.append((lo, hi))
        return QPSolution(SOLVER_ERROR, math.nan, None, None, 0.0, 0.0, "failed (a test's failure)")

    retried, gains = [], []
    retry, exact_gain = Planner._retry, planner_mod._exact_gain

    def spy_retry(self, bounds, sol):
        out = retry(self, bounds, sol)
        retried.append((bounds, out))
        return out

    def spy_gain(signs, sampled, duals, length):
        gains.append((duals, len(retried)))
        return exact_gain(signs, sampled, duals, length)

    monkeypatch.setattr(planner.qp, "solve", fail)
    monkeypatch.setattr(Planner, "_retry", spy_retry)
    monkeypatch.setattr(planner_mod, "_exact_gain", spy_gain)
    res = planner.solve()

    assert res.ok and res.certificate["certified"], res.message
    assert failed and len(retried) == len(failed)
    assert res.certificate["fallback_solves"] >= 1
    for (lo, hi), sol in retried:
        assert sol.status == OPTIMAL
        assert sol.solver_status.startswith("OSQP: failed (a test's failure); re-solved with CLARABEL")
        assert sol.bound_duals is not None
        again = planner._fallback.solve(lo, hi)  # the fallback's own solve of that side
        scale = max(1.0, float(np.abs(again.bound_duals[0]).max()), float(np.abs(again.bound_duals[1]).max()))
        for got, ref in zip(sol.bound_duals, again.bound_duals, strict=True):
            np.testing.assert_allclose(got, ref, rtol=0, atol=1e-6 * scale)
    # the resolve check ran once, after the search, on the best side's multipliers (the very
    # arrays the retried solution kept)
    assert len(gains) == 1
    duals, searched = gains[0]
    best = min((sol for _, sol in retried[:searched]), key=lambda s: s.objective)
    assert duals is best.bound_duals
