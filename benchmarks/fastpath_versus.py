"""This fast path against another version of ``cvxavoid/convex/fastpath.py``, side by side in one process.

Run ``python -m benchmarks.fastpath_versus PATH [--scenario simulation1] [--side -1|1] [--rounds 3]``
from the repository root, with ``PATH`` another checkout's ``cvxavoid/convex/fastpath.py`` (e.g.
``git show main:cvxavoid/convex/fastpath.py > /tmp/fastpath_main.py``). Both wrap the *same*
``ChannelQP`` of the bundled scenario (one intruder) and solve the keep-out bounds of the base
encounter and 21 perturbed ones (``perturbed_encounters(sc, 21, 0, planner)``) for one side
(``-1``: the side the planner solves; ``1``: the expensive side, which its pruning skips),
warm-started as in the planner (each side pattern from its first solve: the base encounter's),
alternating the two versions each
round so that both see the same load. Reported per version: medians of the
wall time of ``FastQP.solve`` and of its solver time, of the active-set iterations, and the
fallbacks to the plain path. The first (cold) solve of each round is left out.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import statistics
import sys
import time

from cvxavoid.bench import perturbed_encounters
from cvxavoid.convex import fastpath
from cvxavoid.convex.planner import Planner
from cvxavoid.encounter.analysis import analyze
from cvxavoid.scenario import load_scenario


def _load(path: str):
    spec = importlib.util.spec_from_file_location("fastpath_other", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["fastpath_other"] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def run(other: str, side: int = -1, rounds: int = 3, scenario: str = "simulation1") -> dict:
    sc = load_scenario(scenario)
    planner = Planner(sc)
    encs = [sc] + perturbed_encounters(sc, 21, 0, planner)
    bounds = [planner._bounds(analyze(e, planner.axis), {0: side}) for e in encs]
    versions = {}
    for name, module in (("other", _load(other)), ("this", fastpath)):
        module.warm_up()
        t0 = time.perf_counter()
        versions[name] = (module.FastQP(planner.qp), time.perf_counter() - t0)
    rows = {name: {"solve": [], "solver": [], "iterations": []} for name in versions}
    for rnd in range(rounds):
        order = list(versions) if rnd % 2 == 0 else list(versions)[::-1]
        for name in order:
            fast = versions[name][0]
            fast._warm.clear()
            for i, (lo, hi) in enumerate(bounds):
                t0 = time.perf_counter()
                sol = fast.solve(lo, hi)
                wall = time.perf_counter() - t0
                if i:
                    rows[name]["solve"].append(wall)
                    rows[name]["solver"].append(sol.solver_time)
                    rows[name]["iterations"].append(fast.stats.last_iterations)
    med = statistics.median
    return {name: {"build_s": versions[name][1], "solve_median_s": med(r["solve"]),
                   "solver_median_s": med(r["solver"]), "iterations_median": med(r["iterations"]),
                   "fallbacks": versions[name][0].stats.fallbacks, "solves": versions[name][0].stats.solves}
            for name, r in rows.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("other", help="path of the other fastpath.py")
    ap.add_argument("--side", type=int, choices=(-1, 1), default=-1)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--scenario", default="simulation1", help="bundled scenario with one intruder")
    args = ap.parse_args(argv)
    load = [f"{x:.2f}" for x in os.getloadavg()]
    for name, r in run(args.other, args.side, args.rounds, args.scenario).items():
        print(f"{name}: build {r['build_s']:.3f} s; FastQP.solve median {1e3 * r['solve_median_s']:.2f} ms, "
              f"solver time median {1e3 * r['solver_median_s']:.2f} ms, iterations median "
              f"{r['iterations_median']:g}; fallbacks {r['fallbacks']} of {r['solves']}")
    print(f"{args.scenario}, side {args.side}; load average at start {load}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
