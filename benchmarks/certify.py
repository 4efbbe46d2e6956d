"""Multi-start NLP certification of the one-sided convex optimum, 20 starts per problem.

Run ``python -m benchmarks.certify [--starts 20] [--json PATH]`` from the repository root (needs
CasADi + IPOPT). For each one-sided problem (bundled encounter, maneuver): the certified convex
cost, the best feasible NLP cost from ``starts`` IPOPT starts on the same discretized nonconvex
problem (:func:`cvxavoid.evidence.certify.certify`: the two side guesses, then seeded random
ones), the relative gap, the share of starts ending in a worse local optimum or infeasible,
whether the certificate holds, and the CPU time of the process (user + system, which on a
shared machine varies much less than the wall time). ``tests/test_certify.py`` checks the same
certificate with fewer starts on the lateral problems (6) and notebook 02 runs near_head_on /
lateral with 20; this is the full measurement, on ten problems.
"""

from __future__ import annotations

import argparse
import json
import time

from cvxavoid.evidence.certify import certify
from cvxavoid.evidence.nlp import casadi_available
from cvxavoid.files import atomic_write
from cvxavoid.scenario import load_scenario

__all__ = ["PROBLEMS", "main"]

#: (bundled encounter, maneuver): the eight problems of tests/test_certify.py before it was cut
#: to fewer starts, plus the two slower lateral ones of notebooks/README.md.
PROBLEMS = [
    ("near_head_on", "lateral"),
    ("simulation1", "lateral"),
    ("oblique_left", "lateral"),
    ("oblique_right", "lateral"),
    ("two_intruders", "lateral"),
    ("vertical_crossing", "vertical"),
    ("near_head_on", "vertical"),
    ("simulation1", "vertical"),
    ("oblique_left", "vertical"),
    ("two_intruders", "vertical"),
]


def main(argv: list[str] | None = None) -> int:
    """Print the table (markdown); optionally write the reports as JSON. Exit 1 if any problem
    is not certified."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks.certify", description=__doc__.splitlines()[0])
    ap.add_argument("--starts", type=int, default=20, help="IPOPT starts per problem (default 20)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", help="write the certify() reports to this file")
    args = ap.parse_args(argv)
    if not casadi_available():
        print("needs CasADi + IPOPT (pip install 'cvxavoid[bench]')")
        return 2
    print("| problem | starts | convex J | best NLP J | gap | worse | failed | certified | CPU time |")
    print("|---|---|---|---|---|---|---|---|---|")
    reports, ok = [], True
    for name, maneuver in PROBLEMS:
        sc = load_scenario(name).replace(maneuver=maneuver, side="auto")
        t0 = time.process_time()
        rep = certify(sc, starts=args.starts, seed=args.seed, method="ipopt")
        cpu = time.process_time() - t0
        ok &= bool(rep["certified"])
        reports.append({"scenario": name, "maneuver": maneuver, "cpu_s": cpu, **rep})
        best = "-" if rep["nlp_best"] is None else f"{rep['nlp_best']:.6g}"
        gap = "-" if rep["gap"] is None else f"{rep['gap']:+.1e}"
        print(f"| {name} / {maneuver} | {rep['starts']} | {rep['convex_cost']:.6g} | {best} | "
              f"{gap} | {rep['worse_fraction']:.0%} | {rep['failed_fraction']:.0%} | "
              f"{rep['certified']} | {cpu:.1f} s |", flush=True)
    if args.json:
        text = json.dumps(reports, indent=1, default=str)
        atomic_write(args.json, lambda fh: fh.write(text))
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
