"""The parts of the fast path's whole call (:data:`cvxavoid.bench.CALL_PARTS`), per scenario.

Run ``OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python -m benchmarks.call_parts
[--scenarios simulation1,vertical_crossing,near_head_on] [--passes 3] [--json PATH]`` from the
repository root. On each bundled scenario: ``Planner(sc, fast=True)``, its 21 perturbed
encounters (:func:`cvxavoid.bench.perturbed_encounters`, seed 0) re-solved once to warm up, then
``passes`` times each, timed by :func:`cvxavoid.bench.call_parts`; every re-solve must be
certified and verified. Prints the median of each part over the re-solves (ms), the tenth
percentile beside it (less sensitive to other load on a shared machine), and the planner's own
overhead (analysis + resolve_check + bounds + lower_bounds + search + other). To compare two
versions of the code, run it on each (``PYTHONPATH``) back to back.
"""

from __future__ import annotations

import argparse
import json
import statistics

from cvxavoid.bench import CALL_PARTS, call_parts, machine, perturbed_encounters
from cvxavoid.convex.planner import Planner
from cvxavoid.files import atomic_write
from cvxavoid.scenario import load_scenario

#: The parts that the planner's own code spends outside the QP, the verification and the result.
OWN = ("analysis", "resolve_check", "bounds", "lower_bounds", "search", "other")


def _p10(xs: list[float]) -> float:
    xs = sorted(xs)
    return xs[len(xs) // 10]


def run(name: str, passes: int = 3, encounters: int = 21) -> dict:
    sc = load_scenario(name)
    planner = Planner(sc, fast=True)
    planner.solve()
    encs = perturbed_encounters(sc, encounters, 0, planner)
    for enc in encs:
        planner.solve(enc)
    rows = []
    with call_parts() as timer:
        for _ in range(passes):
            for enc in encs:
                res, wall, parts = timer.timed(planner.solve, enc)
                if not (res.ok and res.certificate["certified"]):  # no timing of a wrong answer
                    raise RuntimeError(f"{name}: re-solve not certified and verified: {res.message}")
                parts["whole"] = wall
                parts["own"] = sum(parts[k] for k in OWN)
                rows.append(parts)
    keys = [*CALL_PARTS, "own", "whole"]
    return {
        "scenario": name,
        "resolves": len(rows),
        "median_ms": {k: 1e3 * statistics.median(r[k] for r in rows) for k in keys},
        "p10_ms": {k: 1e3 * _p10([r[k] for r in rows]) for k in keys},
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default="simulation1,vertical_crossing,near_head_on")
    ap.add_argument("--passes", type=int, default=3)
    ap.add_argument("--json", metavar="PATH")
    args = ap.parse_args(argv)
    out = {"runs": [run(n, args.passes) for n in args.scenarios.split(",")], "machine": machine()}
    keys = list(out["runs"][0]["median_ms"])
    print("| scenario (ms: median / p10) | " + " | ".join(keys) + " |")
    print("|---" * (len(keys) + 1) + "|")
    for r in out["runs"]:
        cells = [f"{r['median_ms'][k]:.3f} / {r['p10_ms'][k]:.3f}" for k in keys]
        print(f"| {r['scenario']} | " + " | ".join(cells) + " |")
    print(out["machine"])
    if args.json:
        atomic_write(args.json, lambda fh: json.dump(out, fh, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
