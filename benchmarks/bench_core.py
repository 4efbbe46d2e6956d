"""Core performance on Simulation I: build, first solve, re-solve, against CasADi + IPOPT.

Run ``python -m benchmarks.bench_core [--encounters 21] [--json PATH]`` from the repository
root. (The full runner, ``python -m benchmarks.run``, measures this and much more; see
``benchmarks/README.md``.) Every re-solve is a *certified two-sided* solve of a new
encounter (the intruder moved by a few metres, seeded) on the Planner built for Simulation I:
keep-out bounds, side search with lower-bound pruning, QP, independent verification. Beside
it: the solver's own reported time for the same solves, and IPOPT (via CasADi) on the *same*
discretized nonconvex problem (same mesh, samples and compensation, true keep-out
``(d - m)^2 >= w^2``) started from the planned route. Medians over the encounters; all
methods measured in the same run.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import numpy as np

from cvxavoid.bench import machine
from cvxavoid.nlp import NLPProblem, casadi_available
from cvxavoid.planner import Planner, analyze
from cvxavoid.scenario import Track, load_scenario


def encounters(base, count: int, seed: int = 0):
    """New conflicting encounters near ``base``: intruder start moved by N(0, 2 m) horizontally,
    speed +-2 %; draws whose planned route keeps separation are skipped."""
    rng = np.random.default_rng(seed)
    out = []
    intr = base.intruders[0]
    while len(out) < count:
        dp = np.r_[rng.normal(0.0, 2.0, 2), 0.0]
        dv = 1.0 + rng.uniform(-0.02, 0.02)
        enc = base.replace(intruders=(Track(tuple(intr.p0 + dp), tuple(intr.v * dv)),))
        if any(analyze(enc, 1).conflicts):
            out.append(enc)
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
    rows, ipopt_wall, ipopt_own, ipopt_ok = [], [], [], []
    for enc in encounters(sc, n_encounters):
        res = planner.solve(enc)
        assert res.ok and res.certificate["certified"], res.message
        rows.append((res.timings["total"], res.solve_time, res.timings["solver"], res.timings["qp_solves"]))
        if casadi_available():
            nlp = NLPProblem(planner, enc)
            nlp.solve_ipopt()  # build + warm the JIT-free function once; timed solve below
            sol = nlp.solve_ipopt()
            ipopt_wall.append(sol.wall_time)
            ipopt_own.append(sol.solver_time)
            ipopt_ok.append(bool(sol.feasible and sol.cost >= res.cost * (1 - 1e-6)))
    med = statistics.median
    resolve = med(r[0] for r in rows)
    solver = med(r[2] for r in rows)
    out = {
        "scenario": "simulation1",
        "mesh": first.mesh,
        "cost": first.cost,
        "build_median_s": med(build),
        "first_solve_s": first_time,
        "first_solve_compile_s": planner.qp.compile_time,
        "resolve_median_s": resolve,
        "search_median_s": med(r[1] for r in rows),
        "solver_time_median_s": solver,
        "qp_solves_median": med(r[3] for r in rows),
        "overhead_ratio": resolve / solver,
        "ipopt_median_s": med(ipopt_wall) if ipopt_wall else None,
        "ipopt_own_median_s": med(ipopt_own) if ipopt_own else None,
        "speedup_vs_ipopt": (med(ipopt_wall) / resolve) if ipopt_wall else None,
        "ipopt_never_below_certified": all(ipopt_ok) if ipopt_ok else None,
        "encounters": n_encounters,
        "machine": machine(),
    }
    return out


def table(r: dict) -> str:
    def ms(x):
        return "-" if x is None else f"{1e3 * x:.1f} ms"

    lines = [
        "| quantity | median |",
        "|---|---|",
        f"| build (transcription + CVXPY problem) | {ms(r['build_median_s'])} |",
        f"| first solve (incl. canonicalization {ms(r['first_solve_compile_s'])}) "
        f"| {ms(r['first_solve_s'])} |",
        f"| re-solve of a new encounter, end to end (certified, verified) | {ms(r['resolve_median_s'])} |",
        f"| of which side search (bounds + QP via CVXPY) | {ms(r['search_median_s'])} |",
        f"| solver's own time (Clarabel, {r['qp_solves_median']:g} QP per certified solve) | "
        f"{ms(r['solver_time_median_s'])} |",
        f"| CasADi + IPOPT, same discretized nonconvex problem, from the route | {ms(r['ipopt_median_s'])} |",
        f"| overhead ratio (re-solve / solver time) | {r['overhead_ratio']:.2f} |",
    ]
    if r["speedup_vs_ipopt"] is not None:
        lines.append(f"| speed-up vs IPOPT (IPOPT / re-solve) | {r['speedup_vs_ipopt']:.2f}x |")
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
        f"{r['mesh']['samples']} keep-out samples; {r['encounters']} encounters; {r['machine']}"
    )
    if args.json:
        tmp = args.json + ".tmp"
        with open(tmp, "w") as fh:
            json.dump(r, fh, indent=2)
        os.replace(tmp, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
