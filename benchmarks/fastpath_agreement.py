"""The fast path's active set against the plain CVXPY + Clarabel path, QP by QP, on seeded encounters.

Run ``python -m benchmarks.fastpath_agreement [--scenarios 40] [--per 5] [--seed 0] [--json PATH]``
from the repository root. For each of ``--scenarios`` seeded random conflicting encounters
(:func:`cvxavoid.bench.random_scenarios`: lateral and vertical, one or two intruders) a
:class:`~cvxavoid.convex.planner.Planner` is built on it, and its QP is solved for that encounter
and ``--per`` perturbed re-solves on the same mesh (:func:`cvxavoid.bench.perturbed_encounters`),
for *every* side combination (not only those the side search would solve: the expensive sides,
where the input saturates, are the hard ones for an active set), by

- the plain path (``ChannelQP.solve``: CVXPY + Clarabel), the reference;
- :class:`~cvxavoid.convex.fastpath.FastQP` (``active_set``) on the same QP, warm-started from
  the previous solve of the same side pattern, as the planner uses it.

Reported: how many QPs the active set certified itself and how many it handed to the plain path
(fallbacks, with the reasons), the status agreement, the largest relative cost difference, the
side the minimum over the combinations picks (same for both paths unless two costs are within
1e-6), the active set's iterations and the medians of both solver times (the same QPs, one run).
"""

from __future__ import annotations

import argparse
import itertools
import json
import statistics
import time

from cvxavoid.bench import machine, perturbed_encounters, random_scenarios
from cvxavoid.convex.fastpath import FastQP, warm_up
from cvxavoid.convex.planner import Planner, _choices
from cvxavoid.encounter.analysis import analyze
from cvxavoid.files import atomic_write
from cvxavoid.status import OPTIMAL

#: Relative cost difference at which two sides count as a tie (either is the optimum).
TIE_RTOL = 1e-6


def _compare(planner: Planner, fast: FastQP, enc) -> dict:
    """Both paths on every side combination of ``enc``; the rows of the comparison."""
    info = analyze(enc, planner.axis)
    combos = list(itertools.product(*_choices(enc, info, planner.axis)))
    rows = []
    for signs in combos:
        lo, hi = planner._bounds(info, dict(enumerate(signs)))
        fallbacks = fast.stats.fallbacks
        a = planner.qp.solve(lo, hi)
        b = fast.solve(lo, hi)
        rows.append({
            "signs": signs, "plain": a.status, "fast": b.status,
            "fallback": fast.stats.fallbacks > fallbacks,
            "reason": fast.stats.fallback_reasons[-1] if fast.stats.fallbacks > fallbacks else None,
            "rel": abs(b.objective / a.objective - 1) if a.status == b.status == OPTIMAL else None,
            "plain_cost": a.objective, "fast_cost": b.objective,
            "plain_solver_s": a.solver_time, "fast_solver_s": b.solver_time,
            "iterations": fast.stats.last_iterations,
        })
    # the side combination each path picks: the cheapest optimal one
    def pick(key):
        ok = [(r[f"{key}_cost"], r["signs"]) for r in rows if r[key] == OPTIMAL]
        return min(ok)[1] if ok else None

    pa, pb = pick("plain"), pick("fast")
    same = pa == pb
    if not same and pa is not None and pb is not None:
        ca = {r["signs"]: r["plain_cost"] for r in rows}
        same = abs(ca[pb] / ca[pa] - 1) <= TIE_RTOL
    return {"rows": rows, "same_side": same}


def run(n_scenarios: int = 40, per: int = 5, seed: int = 0) -> dict:
    warm_up()
    t0 = time.perf_counter()
    qps, encounters, same_side = [], 0, 0
    for sc in random_scenarios(n_scenarios, seed=seed):
        planner = Planner(sc)
        fast = FastQP(planner.qp)
        for enc in [sc] + perturbed_encounters(sc, per, seed=seed + 1, planner=planner):
            out = _compare(planner, fast, enc)
            encounters += 1
            same_side += out["same_side"]
            qps += [dict(r, scenario=sc.name, maneuver=sc.maneuver) for r in out["rows"]]
    med = statistics.median
    fell = [r for r in qps if r["fallback"]]
    both = [r for r in qps if r["rel"] is not None]
    certified = [r for r in both if not r["fallback"]]
    return {
        "scenarios": n_scenarios,
        "encounters": encounters,
        "qps": len(qps),
        "plain_optimal": sum(r["plain"] == OPTIMAL for r in qps),
        "status_agree": sum(r["plain"] == r["fast"] for r in qps),
        "fallbacks": len(fell),
        "fallbacks_on_optimal": sum(r["plain"] == OPTIMAL for r in fell),
        "fallback_statuses": sorted({r["plain"] for r in fell}),
        "fallback_reasons_on_optimal": sorted({r["reason"] for r in fell if r["plain"] == OPTIMAL}),
        "max_rel_cost_diff": max((r["rel"] for r in both), default=None),
        "max_rel_cost_diff_certified": max((r["rel"] for r in certified), default=None),
        "same_side": same_side,
        "iterations_median": med(r["iterations"] for r in certified) if certified else None,
        "iterations_max": max((r["iterations"] for r in certified), default=None),
        "plain_solver_median_s": med(r["plain_solver_s"] for r in certified) if certified else None,
        "fast_solver_median_s": med(r["fast_solver_s"] for r in certified) if certified else None,
        "wall_s": time.perf_counter() - t0,
        "machine": machine(),
        "qp_rows": qps,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", type=int, default=40)
    ap.add_argument("--per", type=int, default=5, help="perturbed re-solves per scenario")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", metavar="PATH")
    args = ap.parse_args(argv)
    r = run(args.scenarios, args.per, args.seed)
    ms = 1e3
    print(
        f"{r['encounters']} encounters ({r['scenarios']} scenarios), {r['qps']} QPs (every side "
        f"combination): plain optimal {r['plain_optimal']}, statuses agree {r['status_agree']}\n"
        f"fallbacks to the plain path: {r['fallbacks']} ({r['fallbacks_on_optimal']} on optimal QPs; "
        f"plain statuses {r['fallback_statuses']}; active set on the optimal ones: "
        f"{r['fallback_reasons_on_optimal']})\n"
        f"largest relative cost difference: {r['max_rel_cost_diff']:.1e} (certified by the active set: "
        f"{r['max_rel_cost_diff_certified']:.1e}); same side on {r['same_side']} of {r['encounters']}\n"
        f"active set: {r['iterations_median']:g} iterations median (max {r['iterations_max']}); solver "
        f"time median {ms * r['fast_solver_median_s']:.2f} ms vs Clarabel "
        f"{ms * r['plain_solver_median_s']:.1f} ms on the same QPs; {r['wall_s']:.0f} s; "
        f"load average at start {r['machine'].get('loadavg_at_start')}"
    )
    if args.json:
        atomic_write(args.json, lambda fh: json.dump(r, fh, indent=2, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
