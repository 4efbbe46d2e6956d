"""Core performance on Simulation I: build, first solve, re-solve, against CasADi + IPOPT.

Run ``python -m benchmarks.bench_core [--encounters 21] [--json PATH]`` from the repository
root. (The full runner, ``python -m benchmarks.run``, measures this and much more; see
``benchmarks/README.md``.) Every re-solve is a *certified two-sided* solve of a new
encounter (the intruder moved by a few metres, seeded) on the Planner built for Simulation I:
keep-out bounds, side search with lower-bound pruning, QPs; then the independent verification
and the result. Both paths are measured on the same encounters: the plain CVXPY + Clarabel
path (``Planner(sc)``) and the fast path (``Planner(sc, fast=True)``). Beside them: the
solver's own reported time for the same solves, and IPOPT (via CasADi) on the *same*
discretized nonconvex problem (same mesh, samples and compensation, true keep-out
``(d - m)^2 >= w^2``) started from the planned route. Medians over the encounters; all
methods measured in the same run. The whole call is the wall time around ``Planner.solve``;
its parts (:data:`cvxavoid.bench.CALL_PARTS`, exclusive, adding up to the call) are timed by
:func:`cvxavoid.bench.call_parts`, and the solver's own time is summed over every QP of the
call (``res.timings["solver"]`` counts the last side search's QPs only).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

from cvxavoid.bench import CALL_PARTS, call_parts, machine, outside_solver_fraction, perturbed_encounters
from cvxavoid.convex.planner import Planner
from cvxavoid.evidence.nlp import NLPProblem, casadi_available
from cvxavoid.files import atomic_write
from cvxavoid.scenario import load_scenario


def _path(planner: Planner, encs) -> dict:
    """Medians over the certified re-solves of ``encs`` on ``planner``: the whole call (wall time
    around ``solve``), its side search, and its parts (:func:`cvxavoid.bench.call_parts`)."""
    rows, parts = [], []
    with call_parts() as timer:
        for enc in encs:
            res, wall, booked = timer.timed(planner.solve, enc)
            parts.append(booked)
            if not (res.ok and res.certificate["certified"]):  # a timing of a wrong answer is no timing
                raise RuntimeError(f"re-solve not certified and verified: {res.status}: {res.message}")
            rows.append((wall, res.solve_time, parts[-1]["solver"], parts[-1]["verify"],
                         res.timings["qp_solves"], res.cost, bool(res.timings.get("rebuilds")),
                         res.timings["solver"]))
    med = statistics.median
    out = {
        "resolve_median_s": med(r[1] for r in rows),
        "verified_median_s": med(r[0] for r in rows),
        "verify_median_s": med(r[3] for r in rows),
        "solver_time_median_s": med(r[2] for r in rows),
        "outside_solver_median": med(outside_solver_fraction(r[2], r[0]) for r in rows),
        "parts_median_s": {k: med(p[k] for p in parts) for k in CALL_PARTS},
        "qp_solves_median": med(r[4] for r in rows),
        "rebuilds": sum(r[6] for r in rows),
        # the side search's own QPs (timings["solver"]): what the overhead ratio divides by
        "search_solver_time_median_s": med(r[7] for r in rows),
        "costs": [r[5] for r in rows],
    }
    # the side search over its own QPs' solver time, as cvxavoid.bench's headline divides
    out["overhead_ratio"] = out["resolve_median_s"] / out["search_solver_time_median_s"]
    return out


def run(n_encounters: int = 21, builds: int = 5) -> dict:
    sc = load_scenario("simulation1")
    build = []
    for _ in range(builds):
        t0 = time.perf_counter()
        planner = Planner(sc)
        build.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    first = planner.solve()
    first_time = time.perf_counter() - t0
    t0 = time.perf_counter()
    fast = Planner(sc, fast=True)
    fast_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    fast.solve()
    fast_first = time.perf_counter() - t0
    encs = perturbed_encounters(sc, n_encounters)
    plain_stats = _path(planner, encs)
    fast_stats = _path(fast, encs)
    ipopt_wall, ipopt_own, ipopt_ok = [], [], []
    if casadi_available():
        for enc, cost in zip(encs, plain_stats["costs"], strict=True):
            nlp = NLPProblem(planner, enc)
            nlp.solve_ipopt()  # build + warm the JIT-free function once; timed solve below
            sol = nlp.solve_ipopt()
            ipopt_wall.append(sol.wall_time)
            ipopt_own.append(sol.solver_time)
            ipopt_ok.append(bool(sol.feasible and sol.cost >= cost * (1 - 1e-6)))
    med = statistics.median
    ip = med(ipopt_wall) if ipopt_wall else None
    agree = max(abs(a / b - 1) for a, b in zip(fast_stats["costs"], plain_stats["costs"], strict=True))
    for stats in (plain_stats, fast_stats):
        del stats["costs"]
        stats["speedup_vs_ipopt"] = ip / stats["resolve_median_s"] if ip else None
        stats["speedup_vs_ipopt_verified"] = ip / stats["verified_median_s"] if ip else None
    return {
        "scenario": "simulation1",
        "mesh": first.mesh,
        "cost": first.cost,
        "build_median_s": med(build),
        "first_solve_s": first_time,
        "first_solve_compile_s": planner.qp.compile_time,
        "fast_build_s": fast_build,
        "fast_first_solve_s": fast_first,
        "fast_compile_s": fast.qp.compile_time,
        "plain": plain_stats,
        "fast": fast_stats,
        "fast_vs_plain_max_rel_cost_diff": agree,
        "ipopt_median_s": ip,
        "ipopt_own_median_s": med(ipopt_own) if ipopt_own else None,
        "ipopt_never_below_certified": all(ipopt_ok) if ipopt_ok else None,
        "encounters": n_encounters,
        "machine": machine(),
    }


def table(r: dict) -> str:
    def ms(x):
        return "-" if x is None else f"{1e3 * x:.1f} ms"

    def x_(v):
        return "-" if v is None else f"{v:.1f}x"

    p, f = r["plain"], r["fast"]
    lines = [
        f"build: {ms(r['build_median_s'])} (plain), first solve {ms(r['first_solve_s'])} "
        f"(canonicalization {ms(r['first_solve_compile_s'])}); fast path: build {ms(r['fast_build_s'])}, "
        f"first solve {ms(r['fast_first_solve_s'])} (matrix extraction {ms(r['fast_compile_s'])})",
        "",
        "| re-solve of a new encounter (median) | plain CVXPY + Clarabel | fast path (active set) |",
        "|---|---|---|",
        f"| certified two-sided re-solve (bounds, side search, QPs) | {ms(p['resolve_median_s'])} "
        f"| {ms(f['resolve_median_s'])} |",
        f"| solver's own time, every QP of the call (the search's {p['qp_solves_median']:g} and the "
        f"resolve check's) | {ms(p['solver_time_median_s'])} | {ms(f['solver_time_median_s'])} |",
        f"| solver's own time, the side search's QPs | {ms(p['search_solver_time_median_s'])} "
        f"| {ms(f['search_solver_time_median_s'])} |",
        f"| overhead ratio (re-solve / its QPs' solver time) | {p['overhead_ratio']:.2f} "
        f"| {f['overhead_ratio']:.2f} |",
        f"| speed-up vs CasADi + IPOPT ({ms(r['ipopt_median_s'])}) | {x_(p['speedup_vs_ipopt'])} "
        f"| {x_(f['speedup_vs_ipopt'])} |",
        f"| plus independent verification and result | {ms(p['verified_median_s'])} "
        f"| {ms(f['verified_median_s'])} |",
        f"| speed-up vs IPOPT, verified result | {x_(p['speedup_vs_ipopt_verified'])} "
        f"| {x_(f['speedup_vs_ipopt_verified'])} |",
        f"| outside the QP solver (1 - solver's own / whole call) | {100 * p['outside_solver_median']:.0f} % "
        f"| {100 * f['outside_solver_median']:.0f} % |",
        f"| encounters solved on a rebuilt copy (fresh samples or mesh) | {p['rebuilds']} "
        f"| {f['rebuilds']} |",
    ]
    lines += [f"|   {k} | {ms(p['parts_median_s'][k])} | {ms(f['parts_median_s'][k])} |" for k in CALL_PARTS]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--encounters", type=int, default=21)
    ap.add_argument("--json", metavar="PATH")
    args = ap.parse_args(argv)
    r = run(args.encounters)
    print(table(r))
    print(
        f"\nmesh: {r['mesh']['segments']} segments, {r['mesh']['points']} LG points, "
        f"{r['mesh']['samples']} keep-out samples; {r['encounters']} encounters; fast == plain to "
        f"{r['fast_vs_plain_max_rel_cost_diff']:.1e}; IPOPT never below certified: "
        f"{r['ipopt_never_below_certified']}; {r['machine']}"
    )
    if args.json:
        atomic_write(args.json, lambda fh: json.dump(r, fh, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
