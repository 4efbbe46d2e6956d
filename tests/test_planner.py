"""Planner mechanics: what happens when a side's QP fails, and re-solves on one mesh."""

import dataclasses

import numpy as np
import pytest

from cvxavoid.convex.planner import Planner
from cvxavoid.convex.problem import QPSolution
from cvxavoid.scenario import load_scenario
from cvxavoid.status import INFEASIBLE, OPTIMAL, SOLVER_ERROR


def failing(qp, fail_when):
    """Wrap ``qp.solve`` so that it reports a solver failure when ``fail_when(lo, hi)``."""
    plain = qp.solve

    def solve(lo, hi, **options):
        if fail_when(lo, hi):
            return QPSolution(SOLVER_ERROR, float("nan"), None, None, 0.0, 0.0, "injected failure")
        return plain(lo, hi, **options)

    qp.solve = solve


def side_of(lo, hi):
    """The side a QP's keep-out bounds impose (one intruder): + is left, - is right."""
    return "left" if np.any(lo > -1.0) else "right" if np.any(hi < 1.0) else None


@pytest.fixture(scope="module")
def sim1():
    return load_scenario("simulation1")


@pytest.fixture(scope="module")
def certified(sim1):
    return Planner(sim1).solve()


def test_failed_side_is_re_solved_with_clarabel(sim1, certified):
    p = Planner(sim1, solver="OSQP")
    failing(p.qp, lambda lo, hi: True)  # every OSQP solve fails
    res = p.solve()
    assert res.status == OPTIMAL and res.certificate["certified"]
    assert res.certificate["fallback_solves"] >= 1
    assert res.cost == pytest.approx(certified.cost, rel=1e-6) and res.side == certified.side
    assert all("re-solved with CLARABEL" in c["status_detail"] for c in res.candidates if c["cost"])


def test_infeasible_from_osqp_is_confirmed_by_clarabel(sim1, certified):
    # an infeasible side prunes the search: a wrong "infeasible" must not certify a worse side
    p = Planner(sim1, solver="OSQP")
    plain = p.qp.solve
    wrong = QPSolution(INFEASIBLE, float("nan"), None, None, 0.0, 0.0, "primal infeasible")
    p.qp.solve = lambda lo, hi, **o: wrong if side_of(lo, hi) else plain(lo, hi, **o)
    res = p.solve()
    assert res.status == OPTIMAL and res.certificate["certified"] and res.side == certified.side
    assert res.cost == pytest.approx(certified.cost, rel=1e-6)
    assert res.certificate["pruned_infeasible"] == 0 and res.certificate["fallback_solves"] >= 1


def test_a_side_that_keeps_failing_gives_solver_error_with_the_safe_plan(sim1, certified):
    p = Planner(sim1)  # Clarabel: no other solver to fall back to
    # make the certified optimum's side fail
    (best,) = certified.side
    other = {"left": "right", "right": "left"}[best]
    failing(p.qp, lambda lo, hi: side_of(lo, hi) == best)
    res = p.solve()
    assert res.status == SOLVER_ERROR and not res.certificate["certified"]
    assert res.certificate["solver_failures"] == 1
    # the plan of the side that did solve is returned, verified, and says it is not certified
    assert res.side == [other] and np.isfinite(res.cost) and res.cost > certified.cost
    assert res.verification.ok and "not certified" in res.message
    assert res.to_dict()["status"] == "solver_error"


def test_every_side_failing_gives_solver_error_without_a_plan(sim1):
    p = Planner(sim1)
    failing(p.qp, lambda lo, hi: True)
    res = p.solve()
    assert res.status == SOLVER_ERROR and np.isnan(res.cost)
    assert "injected failure" in res.message


def test_re_solve_on_the_built_mesh_matches_a_fresh_planner(sim1):
    # a new encounter on the same mesh equals planning it from scratch (up to the mesh)
    intr = sim1.intruders[0]
    moved = dataclasses.replace(intr, position=tuple(np.asarray(intr.position) + [0.0, 1.5, 0.0]))
    new = sim1.replace(intruders=(moved,))
    p = Planner(sim1)
    p.solve()
    again = p.solve(new)
    fresh = Planner(new).solve()
    assert again.status == fresh.status == OPTIMAL and again.side == fresh.side
    assert again.cost == pytest.approx(fresh.cost, rel=2e-3)
    assert again.verification.ok


@pytest.mark.parametrize("side", ["auto", ("right", None)])
def test_certificate_summary_accounts_for_every_combination(side):
    # two intruders: 4 side combinations (2 with the first forced); the summary's counts must
    # add up to them, and its QP count is the number of candidates that were solved
    import re

    res = Planner(load_scenario("two_intruders").replace(side=side)).solve()
    cert, text = res.certificate, res.certificate["summary"]
    n_comb = 4 if side == "auto" else 2
    assert cert["combinations"] == n_comb and f"of {n_comb} side combinations, " in text
    account = text.split(" side combinations, ", 1)[1].split(";")[0]  # "1 solved ..., 3 ruled out ..."
    counts = [int(n) for n in re.findall(r"(?:, |^)(\d+) ", account)]
    assert len(counts) >= 2 and sum(counts) == n_comb, text
    solved = sum(c["status"] != "pruned" or c["cost"] is not None for c in res.candidates)
    assert f"; {solved} QPs solved in all" in text and cert["qp_solves"] == solved


# ------------------------------------------------------------- issue 10: the re-solve check
def _old_resolves(planner, scenario, enc) -> bool:
    """The check as it was: a whole fresh discretization compared with the planner's."""
    from cvxavoid.exceptions import ProblemError
    from cvxavoid.transcription.discretization import discretize

    fresh = discretize(scenario, planner.model, enc.keepouts)
    try:
        planner.disc.check_covers(enc.keepouts)
    except ProblemError:
        return False
    slack = 2 * fresh.options["segment_duration"] if fresh.fine else 0.0
    return fresh.options == planner.disc.options and all(
        any(a - slack <= fa and fb <= b + slack for a, b in planner.disc.fine) for fa, fb in fresh.fine
    )


def test_closed_form_resolve_check_decides_as_a_fresh_discretization():
    # on planners built on Simulation I and on a base whose fine region covers the horizon, the
    # closed-form decision equals the old one (a fresh discretize()) on the bundled scenarios of
    # the planner's maneuver and on seeded random encounters; both decisions occur
    from benchmarks.random_encounters import _bases, encounters
    from cvxavoid.encounter.analysis import analyze
    from cvxavoid.exceptions import ProblemError
    from cvxavoid.scenario import bundled_scenarios

    cases = [sc for _, sc in encounters(40, seed=3)]
    cases += [load_scenario(n) for n in bundled_scenarios()]
    seen = set()
    for name, (maneuver, planner, _) in _bases().items():
        for sc in cases:
            if sc.maneuver != maneuver:
                continue
            try:
                planner._check_compatible(sc)
            except ProblemError:  # another vehicle, horizon, r, ...: not a re-solve
                continue
            enc = analyze(sc, planner.axis)
            if not any(enc.conflicts):
                continue
            decision = planner._resolves(sc, enc)
            assert decision == _old_resolves(planner, sc, enc), (name, sc.name)
            seen.add(decision)
    assert seen == {True, False}


@pytest.mark.slow
def test_resolves_on_a_wide_planner_are_not_costlier_than_fresh_plans():
    # the two re-solves of `python -m benchmarks.random_encounters --count 150 --seed 7` that
    # cost more than a fresh plan() (a graze, +5.6e-3, whose plan touches the bound near the
    # window's edge; two intruders, +2.1e-3, whose cost is set by reaching a window's edge with
    # saturated inputs): the planner's samples of the new windows made the bound conservative
    # where the plan touches it, and the old test (the compensation against 2e-4 of the
    # deviation and 1.5 times a fresh sampling's) did not see it
    from benchmarks.random_encounters import _bases, encounters
    from cvxavoid.api import plan

    encs = encounters(70, seed=7)
    _, planner, _ = _bases()["wide_lateral"]
    for i in (38, 69):
        sc = encs[i][1]
        fresh, again = plan(sc), planner.solve(sc)
        assert again.status == fresh.status == OPTIMAL and again.side == fresh.side
        assert again.cost <= fresh.cost * (1 + 1e-3), i
        assert again.timings["rebuilds"] == 1  # re-sampled, on a copy


def test_result_samples_are_the_plan_at_the_output_times(sim1):
    # a fast re-solve's output samples (one pass over the operators its mesh's layout keeps)
    # against an independent evaluation of its node values: scipy's barycentric interpolant
    # per segment, mapped to the world by the route frame
    from scipy.interpolate import BarycentricInterpolator

    from cvxavoid.bench import perturbed_encounters

    planner = Planner(sim1, fast=True)
    enc = perturbed_encounters(sim1, 1, 0, planner)[0]
    first, again, third = (planner.solve(enc) for _ in range(3))  # the operators kept, used
    t = np.linspace(0.0, sim1.horizon, 1201)
    for res in (first, again, third):
        assert res.ok
        tr = res.trajectories[1]
        seg = np.clip(np.searchsorted(tr.breaks, t, side="right") - 1, 0, len(tr.states) - 1)
        d, u = np.empty(len(t)), np.empty(len(t))
        for s in range(len(tr.states)):
            sel = seg == s
            d[sel] = BarycentricInterpolator(tr.support_t[s], tr.states[s][:, 0])(t[sel])
            u[sel] = BarycentricInterpolator(tr.collocation_t[s], tr.inputs[s])(t[sel])
        f = res.frame
        position = f.p0 + t[:, None] * f.v + d[:, None] * f.axes[1]
        np.testing.assert_array_equal(res.t, t)
        assert res.position.shape == (1201, 3) and res.control.shape == (1201, 1)
        assert np.abs(res.position - position).max() <= 1e-12 * np.abs(position).max()
        assert np.abs(res.control[:, 0] - u).max() <= 1e-12 * np.abs(u).max()
        assert res.mesh["breaks"] == list(tr.breaks) and res.mesh["segments"] == len(tr.states)
    # the two results share no arrays or lists
    assert not np.shares_memory(first.t, again.t)
    assert first.mesh["breaks"] is not again.mesh["breaks"]
    assert first.mesh["degrees"] is not again.mesh["degrees"]


@pytest.mark.parametrize("changes,match", [
    ({"weights": {"deviation": 20.0, "input": 1.0}}, "^weights: differs from the scenario this Planner"),
    ({"horizon": 41.0}, "^horizon: differs from the scenario this Planner"),
    ({"safety_distance": 30.0}, "^safety_distance: differs from the scenario this Planner"),
    ({"attitude_limit": 0.3}, "^attitude_limit: differs from the scenario this Planner"),
    ({"maneuver": "vertical"}, "^maneuver: differs from the Planner's"),
])
def test_a_scenario_with_other_fixed_fields_is_refused(sim1, plain_planner, changes, match):
    # the fields a re-solve must share, each named when it differs; equal fields pass, as
    # equal copies (an encounter with other intruders) and the planner's own scenario do
    from cvxavoid.exceptions import ProblemError

    planner = plain_planner
    with pytest.raises(ProblemError, match=match):
        planner._check_compatible(sim1.replace(**changes))
    planner._check_compatible(sim1)
    planner._check_compatible(sim1.replace(intruders=sim1.intruders[:1], weights=dict(
        deviation=sim1.weights.deviation, input=sim1.weights.input)))


@pytest.fixture(scope="module")
def plain_planner(sim1):
    return Planner(sim1)


def test_mesh_summary_follows_the_discretization(sim1):
    # the summary kept on a planner is its own discretization's, never a copy's
    from cvxavoid.convex.planner import _mesh_summary

    planner = Planner(sim1)
    assert _mesh_summary(planner) == planner.disc.describe()
    extra = planner.disc.sample_t[:-1] + 0.5 * np.diff(planner.disc.sample_t)[0]
    copy = planner._with(planner.disc.with_samples(extra[:3]))
    assert _mesh_summary(copy) == copy.disc.describe()
    assert _mesh_summary(copy)["samples"] == _mesh_summary(planner)["samples"] + 3
    assert _mesh_summary(planner) == planner.disc.describe()


@pytest.mark.parametrize("name", ["simulation1", "two_intruders"])
def test_exact_gain_bounds_the_finer_samplings_dual_bound(name, monkeypatch):
    # the resolve check's first test (planner._exact_gain, from the compensation alone) is an
    # upper bound on the weak-duality bound of the finer sampling's bounds computed as the
    # check does it, on every perturbed encounter; the check decides as it does without it
    from cvxavoid.bench import perturbed_encounters
    from cvxavoid.convex import planner as planner_module
    from cvxavoid.convex.planner import _choices
    from cvxavoid.encounter.analysis import analyze
    from cvxavoid.transcription.discretization import keepout_samples

    sc = load_scenario(name)
    planner = Planner(sc, fast=True)
    passed = 0
    for s in perturbed_encounters(sc, 8, 0, planner):
        enc = analyze(s, planner.axis)
        sampled = planner._sampled(enc)
        best = planner._search(enc, _choices(s, enc, planner.axis), sampled).best
        duals = best.solution.bound_duals
        per_metre = float(planner.scaling.length(1.0))
        gain = planner_module._exact_gain(best.signs, sampled, duals, per_metre)
        finer = sampled.refined(keepout_samples(enc.keepouts))
        sides = {k: v for k, v in enumerate(best.signs) if v}
        lo, hi = planner._bounds(enc, sides, sampled)
        lo_f, hi_f = planner._bounds(enc, sides, finer)
        dual_bound = float(duals[0] @ (lo - lo_f) + duals[1] @ (hi_f - hi))
        assert dual_bound <= gain * (1 + 1e-12), (s.name, dual_bound, gain)
        passed += gain <= planner_module.RESOLVE_RTOL * best.objective
        with_it = planner._too_coarse(enc, best, sampled)
        monkeypatch.setattr(planner_module, "_exact_gain", lambda *a: float("inf"))
        assert planner._too_coarse(enc, best, sampled) == with_it
        monkeypatch.undo()
    assert passed  # the shortcut is taken on some encounters
