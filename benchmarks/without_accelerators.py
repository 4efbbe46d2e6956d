"""What numba and CasADi buy: the same work with each of them hidden (issue 11, item 1).

Run ``python -m benchmarks.without_accelerators`` from the repository root. Both are in the
default install; a platform without their wheels gets the fallbacks measured here:

- the fast path (``Planner(simulation1, fast=True)``): median certified re-solve (the side
  search, ``PlanResult.solve_time``) and the whole ``solve`` call over ``--encounters`` new
  encounters (``cvxavoid.bench.perturbed_encounters``, seed 0: the ones bench_core uses),
  after a first solve (JIT compile), in wall time and in the process's CPU time (which other
  processes on the machine disturb less; the load average is printed);
- with ``--certify``: the wall time of ``cvxavoid certify simulation1 --starts 3`` (IPOPT, or
  SciPy SLSQP without CasADi), and its summary line.

Each configuration runs in a fresh interpreter with the package hidden (``sys.modules[name] =
None``), so the fallback is the one a user without it gets.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

__all__ = ["fast_path", "certify", "main"]

ROOT = Path(__file__).resolve().parents[1]

_FAST = """
import json, statistics, sys, time
for name in {hidden}:
    sys.modules[name] = None
from cvxavoid.bench import perturbed_encounters
from cvxavoid import Planner, load_scenario
from cvxavoid.convex.fastpath import numba_available
sc = load_scenario("simulation1")
planner = Planner(sc, fast=True)
planner.solve()  # compiles the kernel (or loads numba's cache)
rows = []
for enc in perturbed_encounters(sc, {n}):
    cpu = time.process_time()
    res = planner.solve(enc)
    cpu = time.process_time() - cpu
    assert res.ok and res.certificate["certified"], res.message
    rows.append((res.solve_time, res.timings["total"], cpu))
print(json.dumps({{"numba": numba_available(),
                   "resolve_ms": 1e3 * statistics.median(r[0] for r in rows),
                   "solve_call_ms": 1e3 * statistics.median(r[1] for r in rows),
                   "solve_call_cpu_ms": 1e3 * statistics.median(r[2] for r in rows)}}))
"""

_CERTIFY = """
import sys
for name in {hidden}:
    sys.modules[name] = None
from cvxavoid.cli import main
sys.exit(main(["certify", "simulation1", "--starts", "3"]))
"""


def _run(code: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                          cwd=ROOT, check=False)


def fast_path(hidden: list[str], n: int) -> dict:
    """Medians of the fast path's re-solves with ``hidden`` packages not importable."""
    proc = _run(_FAST.format(hidden=hidden, n=n))
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr[-2000:])
    return json.loads(proc.stdout.strip().splitlines()[-1])


def certify(hidden: list[str]) -> tuple[float, str]:
    """Wall time (s) and summary of ``cvxavoid certify simulation1 --starts 3``."""
    t0 = time.perf_counter()
    proc = _run(_CERTIFY.format(hidden=hidden))
    return time.perf_counter() - t0, proc.stdout.strip().splitlines()[-1]


def main(argv: list[str] | None = None) -> int:
    """Print the two markdown tables."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks.without_accelerators", description=__doc__)
    ap.add_argument("--encounters", type=int, default=21, help="new encounters (default 21)")
    ap.add_argument("--certify", action="store_true", help="also time certify (about 2 min)")
    args = ap.parse_args(argv)
    print(f"Planner(simulation1, fast=True), {args.encounters} new encounters, medians\n")
    print(f"load average at the start: {os.getloadavg()[0]:.1f} ({os.cpu_count()} cores)\n")
    print("| install | numba compiled | certified re-solve (ms) | whole solve call (ms) "
          "| its CPU time (ms) |")
    print("|---|---|---|---|---|")
    for label, hidden in (("default", []), ("without numba", ["numba"])):
        r = fast_path(hidden, args.encounters)
        print(f"| {label} | {r['numba']} | {r['resolve_ms']:.2f} | {r['solve_call_ms']:.2f} "
              f"| {r['solve_call_cpu_ms']:.2f} |")
    if args.certify:
        print("\n`cvxavoid certify simulation1 --starts 3`\n")
        print("| install | wall time (s) | summary |")
        print("|---|---|---|")
        for label, hidden in (("default (IPOPT)", []), ("without CasADi (SLSQP)", ["casadi"])):
            wall, summary = certify(hidden)
            print(f"| {label} | {wall:.1f} | {summary} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
