"""Numerical evidence for the global-optimality claim: convex optimum vs multi-start NLP.

For a one-sided maneuver (``lateral`` / ``vertical``) the planner's result is *certified*: each
side combination is a convex QP, and a continuous path cannot switch sides inside a keep-out
window, so the two-sided feasible set is exactly the union of the one-sided sets and the
minimum over side combinations is the global optimum of the nonconvex problem (see
:mod:`cvxavoid.encounter.geometry`, :mod:`cvxavoid.convex.sides`). :func:`certify` checks that claim against a
local NLP solver run on the *same* discretized nonconvex problem (:class:`cvxavoid.evidence.nlp.NLPProblem`:
same variables, equations, input and state bounds, sample times and compensation, with the
keep-out ``(d - m)^2 >= w^2``: at each sample exactly the union of the two one-sided bounds)
from many initial guesses. No feasible NLP point may cost less than the convex optimum (up to
solver tolerance); a local solver typically ends in a worse local optimum from a fair share of
the starts, which is the point of the convex formulation.

For the free maneuver (all channels) there is no certificate: the reference is the SCP result
(:func:`cvxavoid.free.scp.solve_free`) and the NLP (:class:`cvxavoid.evidence.nlp.FreeNLP`) imposes the true
keep-out at the SCP's sample times (slightly less conservative than the SCP's chord rows, so
its optima may be marginally cheaper). Then ``certified`` only says that no start found a
better local optimum than SCP.
"""

from __future__ import annotations

import math
import time

from cvxavoid.evidence.nlp import FreeNLP, NLPProblem, NLPSolution, auto_method, initial_guesses
from cvxavoid.jsonable import jsonable as _clean
from cvxavoid.scenario import Scenario
from cvxavoid.status import OPTIMAL
from cvxavoid.verification.verify import deviation_function

__all__ = ["certify", "CERTIFY_RTOL", "WORSE_RTOL"]

#: An NLP start "beats" the convex result if it costs less than convex (1 - CERTIFY_RTOL).
CERTIFY_RTOL = 1e-6
#: A converged NLP start ends in a *worse* local optimum if it costs more than convex (1 + WORSE_RTOL).
WORSE_RTOL = 1e-4


_FAILED = ("failed", "infeasible", "worse_unconverged")


def _resolve_method(method: str) -> str:
    method = method.lower()
    if method == "auto":
        return auto_method()
    return method


def _classify(sol: NLPSolution, reference: float) -> str:
    if not sol.feasible:
        return "infeasible" if sol.status == OPTIMAL else "failed"
    if sol.cost < reference * (1 - CERTIFY_RTOL):
        return "better"
    if sol.cost <= reference * (1 + WORSE_RTOL):
        return "same"
    return "worse" if sol.status == OPTIMAL else "worse_unconverged"


def certify(
    scenario: Scenario,
    *,
    starts: int = 20,
    seed: int = 0,
    solver: str = "CLARABEL",
    method: str = "auto",
    tolerance: float = CERTIFY_RTOL,
    reference=None,
) -> dict:
    """Compare the convex (or SCP) optimum of ``scenario`` with a multi-start nonconvex NLP.

    Parameters
    ----------
    scenario : Scenario
        The encounter; its ``maneuver`` decides: ``lateral`` / ``vertical`` (certified convex
        optimum by :class:`cvxavoid.convex.planner.Planner`) or ``free`` (SCP).
    starts : int
        Number of NLP initial guesses (:func:`cvxavoid.evidence.nlp.initial_guesses`: one on each side,
        then seeded random ones).
    seed : int
        Seed of the random guesses.
    solver : {"CLARABEL", "OSQP"}
        QP solver of the convex / SCP side.
    method : {"auto", "ipopt", "slsqp", "trust-constr"}
        NLP solver (``auto``: IPOPT if CasADi is installed, else scipy SLSQP).
    tolerance : float
        Relative tolerance of ``certified`` (default 1e-6).
    reference : FreePlanResult or Planner, optional
        Reuse a computed reference: the result of :func:`cvxavoid.free.scp.solve_free` (free) or a
        :class:`~cvxavoid.convex.planner.Planner` of this scenario (one-sided; solved here again,
        which is cheap, for its final discretization).

    Returns
    -------
    dict
        JSON-friendly, with at least

        - ``convex_cost``: the certified convex optimum (one-sided) or the SCP cost (free);
        - ``nlp_costs``: one entry per start: the cost of the point the NLP ended at if it is
          feasible, else None (``nlp_runs`` has the status of each);
        - ``nlp_best``: the least feasible NLP cost (None if no start ended feasible);
        - ``gap``: ``nlp_best / convex_cost - 1`` (>= -tolerance when certified);
        - ``certified``: no feasible NLP point costs less than ``convex_cost (1 - tolerance)``;
        - ``worse_fraction``: fraction of the starts that converged to a feasible local
          optimum more than ``WORSE_RTOL`` (1e-4) above ``convex_cost``;
        - ``same_fraction``, ``failed_fraction``: starts that reached the convex optimum, and
          starts that ended infeasible or without convergence;
        - ``starts``, ``seed``, ``method``, ``maneuver``, ``tolerance``, ``timings`` and a
          ``summary`` sentence;
        - ``nlp_runs``: per start its label, solver status, cost, feasibility (at the sample
          times, where the NLP imposes the keep-out), outcome (``same`` / ``worse`` /
          ``better`` / ``failed`` / ...), passing sides (``mixed``: on both sides of a window
          at different samples, which only a path that jumps through the keep-out between
          samples can do) and its continuous-time separation.
    """
    method = _resolve_method(method)
    t0 = time.perf_counter()
    out: dict = {
        "scenario": scenario.name,
        "maneuver": scenario.maneuver,
        "starts": int(starts),
        "seed": int(seed),
        "method": method,
        "solver": solver.upper(),
        "tolerance": float(tolerance),
    }
    if scenario.maneuver == "free":
        from cvxavoid.free.scp import passing_sides, solve_free

        res = reference if reference is not None else solve_free(scenario, solver=solver)
        out["reference"] = "scp"
        nlp = FreeNLP(res.problem) if res.problem is not None else None

        def sides_of(z):
            pr = nlp.problem
            trajs = pr.trajectories(nlp.split(z))
            return passing_sides(deviation_function(trajs), pr.tracks, pr.horizon)[0]

        def separation_of(z):
            pr = nlp.problem
            return pr.verify(pr.trajectories(nlp.split(z))).min_separation

        out["scp"] = {
            "iterations": len(res.history),
            "stop_reason": res.stop_reason,
            "best_one_sided_cost": res.certificate.get("best_one_sided_cost"),
            "source": res.certificate.get("source"),
        }
    else:
        from cvxavoid.convex.planner import Planner
        from cvxavoid.encounter.analysis import analyze
        from cvxavoid.encounter.geometry import SIDE_NAMES

        planner = reference if reference is not None else Planner(scenario, solver=solver)
        res = planner.solve()
        out["reference"] = "convex"
        nlp = NLPProblem(planner) if res.conflict else None
        names = SIDE_NAMES[planner.axis]

        def sides_of(z):
            signs = nlp.side_signs(z)
            return [names[0] if s > 0 else (names[1] if s < 0 else "mixed") for s in signs]

        def separation_of(z):
            from cvxavoid.verification.verify import verify_plan

            traj = planner.transcription.unpack(z)
            enc = analyze(scenario, planner.axis)
            return verify_plan(
                {planner.axis: traj}, {planner.axis: planner.model}, enc.tracks,
                scenario.safety_distance, scenario.horizon,
            ).min_separation  # fmt: skip

    t_ref = time.perf_counter() - t0
    convex = float(res.cost)
    out.update(
        convex_cost=convex,
        convex_status=res.status,
        convex_side=res.side,
        convex_certificate=res.certificate.get("summary", ""),
        conflict=res.conflict,
    )
    runs: list[dict] = []
    t1 = time.perf_counter()
    if nlp is not None and res.status == OPTIMAL and starts > 0:
        for label, z0 in initial_guesses(nlp, starts, seed):
            sol = nlp.solve(z0, method=method)
            cls = _classify(sol, convex)
            runs.append(
                {
                    "start": label,
                    "status": sol.status,
                    "cost": sol.cost if math.isfinite(sol.cost) else None,
                    "feasible": sol.feasible,
                    "max_violation": sol.max_violation,
                    "iterations": sol.iterations,
                    "time": sol.wall_time,
                    "outcome": cls,
                    "sides": sides_of(sol.z) if sol.feasible else None,
                    "continuous_separation": separation_of(sol.z) if sol.feasible else None,
                }
            )
    t_nlp = time.perf_counter() - t1
    costs = [r["cost"] if r["feasible"] else None for r in runs]
    feas = [c for c in costs if c is not None]
    best = min(feas) if feas else None
    n = len(runs)
    outcome = [r["outcome"] for r in runs]
    certified = bool(res.status == OPTIMAL and all(c >= convex * (1 - tolerance) for c in feas))
    gap = (best / convex - 1.0) if best is not None and convex > 0 else (None if best is None else 0.0)
    out.update(
        nlp_costs=costs,
        nlp_best=best,
        gap=gap,
        certified=certified,
        worse_fraction=(outcome.count("worse") / n) if n else 0.0,
        same_fraction=(outcome.count("same") / n) if n else 0.0,
        failed_fraction=(sum(o in _FAILED for o in outcome) / n) if n else 0.0,
        better_count=outcome.count("better"),
        nlp_runs=runs,
        timings={"reference": t_ref, "nlp": t_nlp, "total": time.perf_counter() - t0},
    )
    if not res.conflict:
        out["summary"] = "no conflict: the planned route (cost 0) is the global optimum; nothing to compare"
        out["certified"] = res.status == OPTIMAL
    elif res.status != OPTIMAL:
        out["summary"] = f"the {out['reference']} problem is {res.status}: nothing to certify"
    else:
        what = "certified convex optimum" if out["reference"] == "convex" else "SCP local optimum"
        verdict = "no start beat it" if certified else f"{outcome.count('better')} start(s) beat it"
        out["summary"] = (
            f"{what} {convex:.6g}; {method} from {n} starts: best {best if best is None else f'{best:.6g}'}"
            f" (gap {gap if gap is None else f'{gap:+.2e}'}), {verdict}; "
            f"{out['worse_fraction']:.0%} ended in a worse local optimum, "
            f"{out['failed_fraction']:.0%} failed or infeasible"
        )
    return _clean(out)
