"""Cost of the independent verification, against an earlier implementation, in one run.

Run ``python -m benchmarks.verification [--repeats 30] [--before COMMIT] [--json PATH]`` from
the repository root (a git checkout: the earlier ``cvxavoid/verification/verify.py`` and
``cvxavoid/transcription/error.py`` (and ``verification/polynomial.py`` where the commit has
one) are read with ``git show COMMIT:...``; the default commit
is the last one with the 20 001-sample verification).

For each scenario (Simulation I, ``two_intruders``, ``vertical_crossing``) a fast planner
(``Planner(sc, fast=True)``) is built and solved once; then, alternating the two
implementations so that both see the same machine load:

- ``verify_plan`` alone on the plan's trajectories (``--repeats`` calls each, wall time; in a
  loop of its own: right after a solve, OpenBLAS's threads still spinning from the solver's
  factorization slow the next numpy calls on a loaded 2-core machine, by up to 15 ms);
- the whole re-solve ``planner.solve(sc)`` with the planner's verification swapped for each
  implementation (``--repeats`` calls each): ``timings["total"]``, ``timings["solver"]`` and
  ``timings["verify"]`` (the verification and its re-sampling, outside the side search).

Medians are printed with the load average; both implementations' separations are compared
(the new one is exact over continuous time, the earlier one sampled and locally refined).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cvxavoid.convex.planner as planner_mod
from cvxavoid.bench import machine
from cvxavoid.convex.planner import Planner
from cvxavoid.encounter.analysis import analyze
from cvxavoid.files import atomic_write
from cvxavoid.scenario import load_scenario

#: The last commit whose verification sampled 20 001 points (before the per-piece bounds).
BEFORE = "5bc5040"
SCENARIOS = ("simulation1", "two_intruders", "vertical_crossing")


def earlier_verify(commit: str):
    """``verify_plan`` of ``commit`` (with that commit's mesh-error estimate), as a module."""
    root = Path(__file__).resolve().parents[1]
    tmp = Path(tempfile.mkdtemp(prefix="cvxavoid-verify-"))
    mods = {}
    for name, path in (("_before_error", "cvxavoid/transcription/error.py"),
                       ("_before_polynomial", "cvxavoid/verification/polynomial.py"),
                       ("_before_verify", "cvxavoid/verification/verify.py")):
        out = subprocess.run(["git", "-C", str(root), "show", f"{commit}:{path}"],
                             capture_output=True, text=True)
        if out.returncode and name == "_before_polynomial":
            continue  # a commit before the per-piece bounds
        out.check_returncode()
        src = out.stdout.replace("from cvxavoid.transcription.error import", "from _before_error import")
        src = src.replace("from cvxavoid.verification.polynomial import", "from _before_polynomial import")
        file = tmp / f"{name}.py"
        file.write_text(src)
        spec = importlib.util.spec_from_file_location(name, file)
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        spec.loader.exec_module(mod)
        mods[name] = mod
    return mods["_before_verify"].verify_plan


def _ms(values) -> float:
    return 1e3 * statistics.median(values)


def measure(name: str, before, repeats: int) -> dict:
    """Medians for one scenario, both implementations interleaved."""
    sc = load_scenario(name)
    p = Planner(sc, fast=True)
    res = p.solve(sc)
    enc = analyze(sc, p.axis)
    after = planner_mod.verify_plan
    impls = {"before": before, "after": after}
    verify = {k: [] for k in impls}
    whole = {k: [] for k in impls}
    seps = {}
    try:
        for _ in range(repeats):  # verification alone (not right after a solve: see the docstring)
            for key, fn in impls.items():
                planner_mod.verify_plan = fn
                t0 = time.perf_counter()
                ver = p._verify(res.trajectories, enc, sc)
                verify[key].append(time.perf_counter() - t0)
                seps[key] = ver.separations
        for _ in range(repeats):
            for key, fn in impls.items():
                planner_mod.verify_plan = fn
                r = p.solve(sc)
                whole[key].append((r.timings["total"], r.timings["solver"], r.timings["verify"]))
    finally:
        planner_mod.verify_plan = after
    out = {"scenario": name, "status": res.status, "segments": len(res.trajectories[p.axis].inputs),
           "intruders": len(enc.tracks)}
    for key in impls:
        w = whole[key]
        out[key] = {
            "verify_plan_ms": _ms(verify[key]),
            "call_total_ms": _ms(x[0] for x in w),
            "call_solver_ms": _ms(x[1] for x in w),
            "call_verify_ms": _ms(x[2] for x in w),
            "outside_solver": statistics.median((x[0] - x[1]) / x[0] for x in w),
            "separations": seps[key],
        }
    out["ratio_verify_plan"] = out["before"]["verify_plan_ms"] / out["after"]["verify_plan_ms"]
    pairs = zip(seps["before"], seps["after"], strict=True)
    out["separation_difference_m"] = max(abs(a - b) for a, b in pairs)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--before", default=BEFORE, help="git commit of the earlier implementation")
    ap.add_argument("--json", type=Path, help="write the results here")
    args = ap.parse_args(argv)
    before = earlier_verify(args.before)
    load0 = os.getloadavg()
    rows = [measure(name, before, args.repeats) for name in SCENARIOS]
    load1 = os.getloadavg()
    print(f"load average {load0[0]:.2f} -> {load1[0]:.2f}; medians of {args.repeats}; wall time")
    print("| scenario | verify_plan before | after | ratio | whole call before / after | solver | "
          "verification in the call before / after | outside the solver before / after |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        b, a = r["before"], r["after"]
        print(f"| {r['scenario']} | {b['verify_plan_ms']:.2f} ms | {a['verify_plan_ms']:.2f} ms | "
              f"{r['ratio_verify_plan']:.1f}x | {b['call_total_ms']:.2f} / {a['call_total_ms']:.2f} ms | "
              f"{a['call_solver_ms']:.2f} ms | {b['call_verify_ms']:.2f} / {a['call_verify_ms']:.2f} ms | "
              f"{100 * b['outside_solver']:.0f} / {100 * a['outside_solver']:.0f} % |")
        print(f"|   separations (m) | before {b['separations']} | after {a['separations']} | "
              f"max difference {r['separation_difference_m']:.2e} m | | | | |")
    if args.json:
        payload = {"machine": machine(), "load_average": [load0[0], load1[0]], "repeats": args.repeats,
                   "before": args.before, "rows": rows}
        atomic_write(args.json, lambda fh: fh.write(json.dumps(payload, indent=1)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
