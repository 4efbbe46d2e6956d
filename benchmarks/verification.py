"""Cost of the independent verification, against an earlier implementation, in one run.

Run ``python -m benchmarks.verification [--passes 3] [--before COMMIT] [--json PATH]`` from
the repository root (a git checkout: the earlier ``cvxavoid/verification/verify.py`` and
``cvxavoid/transcription/error.py`` (and ``verification/polynomial.py`` where the commit has
one) are read with ``git show COMMIT:...``; the default commit is the last one before the
compiled verification). Set ``OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1`` as for the
baselines.

For each scenario (Simulation I, ``near_head_on``, ``vertical_crossing``) a fast planner
(``Planner(sc, fast=True)``) is built and solved once, and the 21 perturbed encounters of
:func:`cvxavoid.bench.perturbed_encounters` (seed 0) are re-solved on it. Over ``--passes``
passes, alternating the two implementations pass by pass so that both see the same load:

- the whole call ``planner.solve(encounter)`` with the planner's ``verify_plan`` swapped for
  each implementation, its parts booked by :func:`cvxavoid.bench.call_parts`: the
  ``verify`` part (``Planner._verify``: the verification inside the call, cold caches
  included) and the whole call's wall time;
- ``verify_plan`` alone on each encounter's plan (the inputs recorded from the planner's call,
  on fresh trajectory objects: nothing cached from an earlier call), wall time.

Medians over passes x encounters are printed with the load average; both implementations'
results are compared (separations, mesh errors, input excess, residuals).
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import cvxavoid.convex.planner as planner_mod
from cvxavoid.bench import call_parts, machine, perturbed_encounters
from cvxavoid.convex.planner import Planner
from cvxavoid.files import atomic_write
from cvxavoid.scenario import load_scenario

#: The last commit before the compiled verification (main when it began).
BEFORE = "de0172c"
SCENARIOS = ("simulation1", "near_head_on", "vertical_crossing")
ENCOUNTERS = 21


def earlier_verify(commit: str, tmp: Path):
    """``verify_plan`` of ``commit`` (with that commit's mesh-error estimate), as a module
    written to the directory ``tmp`` (which must outlive its use: Numba caches beside it)."""
    root = Path(__file__).resolve().parents[1]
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
        src = src.replace("from cvxavoid.verification import polynomial",
                          "import _before_polynomial as polynomial")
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


def _fresh(args: tuple) -> tuple:
    """The recorded arguments with new trajectory objects (no interpolation basis cached)."""
    return ({axis: dataclasses.replace(tr) for axis, tr in args[0].items()},) + args[1:]


def _differences(a, b, r: float) -> dict:
    """Largest differences between two verifications of one plan."""
    return {
        "separation_r": max((abs(x - y) for x, y in zip(a.separations, b.separations, strict=True)),
                            default=0.0) / r,
        "mesh_error_m": float(np.max(np.abs(np.subtract(a.segment_errors, b.segment_errors)), initial=0.0)),
        "input_overshoot_N": abs(a.input_overshoot - b.input_overshoot),
        "dynamics_residual": abs(a.dynamics_residual - b.dynamics_residual),
        "continuity_residual": abs(a.continuity_residual - b.continuity_residual),
        "same_status": a.ok == b.ok and a.safe == b.safe,
    }


def measure(name: str, before, passes: int) -> dict:
    """Medians for one scenario, both implementations interleaved pass by pass."""
    sc = load_scenario(name)
    p = Planner(sc, fast=True)
    p.solve(sc)
    encounters = perturbed_encounters(sc, ENCOUNTERS, 0, p)
    after = planner_mod.verify_plan
    impls = {"before": before, "after": after}
    recorded = []  # the planner's verify_plan arguments, one call per encounter

    def spy(*args, **kwargs):
        recorded.append((args, kwargs))
        return after(*args, **kwargs)

    call = {k: {"verify": [], "whole": [], "solver": []} for k in impls}
    alone = {k: [] for k in impls}
    try:
        planner_mod.verify_plan = spy
        for enc in encounters:
            p.solve(enc)
        for fn in impls.values():  # warm-up: imports, kernels, per-mesh caches
            planner_mod.verify_plan = fn
            for enc in encounters:
                p.solve(enc)
        for _ in range(passes):
            for key, fn in impls.items():
                planner_mod.verify_plan = fn
                with call_parts() as parts:
                    for enc in encounters:
                        _, wall, booked = parts.timed(p.solve, enc)
                        call[key]["verify"].append(booked["verify"])
                        call[key]["solver"].append(booked["solver"])
                        call[key]["whole"].append(wall)
                for args, kwargs in recorded:
                    fresh = _fresh(args)
                    t0 = time.perf_counter()
                    fn(*fresh, **kwargs)
                    alone[key].append(time.perf_counter() - t0)
    finally:
        planner_mod.verify_plan = after
    worst: dict = {}
    for args, kwargs in recorded:
        d = _differences(before(*_fresh(args), **kwargs), after(*_fresh(args), **kwargs), args[3])
        for k, v in d.items():
            worst[k] = (worst.get(k, True) and v) if k == "same_status" else max(worst.get(k, 0.0), v)
    out = {"scenario": name, "encounters": len(encounters), "calls": len(recorded),
           "segments": len(recorded[0][0][0][p.axis].inputs) if recorded else 0,
           "differences": worst}
    for key in impls:
        out[key] = {
            "verify_in_call_ms": _ms(call[key]["verify"]),
            "whole_call_ms": _ms(call[key]["whole"]),
            "solver_ms": _ms(call[key]["solver"]),
            "verify_plan_alone_ms": _ms(alone[key]),
        }
    out["ratio_in_call"] = out["before"]["verify_in_call_ms"] / out["after"]["verify_in_call_ms"]
    out["ratio_alone"] = out["before"]["verify_plan_alone_ms"] / out["after"]["verify_plan_alone_ms"]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--passes", type=int, default=3)
    ap.add_argument("--before", default=BEFORE, help="git commit of the earlier implementation")
    ap.add_argument("--json", type=Path, help="write the results here")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="cvxavoid-verify-") as tmp:
        before = earlier_verify(args.before, Path(tmp))
        load0 = os.getloadavg()
        rows = [measure(name, before, args.passes) for name in SCENARIOS]
        load1 = os.getloadavg()
    print(f"load average {load0[0]:.2f} -> {load1[0]:.2f}; medians of {args.passes} passes x "
          f"{ENCOUNTERS} encounters; wall time; before = {args.before}")
    print("| scenario (segments) | verification in the call before | after | ratio | verify_plan alone "
          "before / after | whole call before / after | solver |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        b, a = r["before"], r["after"]
        print(f"| {r['scenario']} ({r['segments']}) | {b['verify_in_call_ms']:.3f} ms | "
              f"{a['verify_in_call_ms']:.3f} ms | {r['ratio_in_call']:.1f}x | "
              f"{b['verify_plan_alone_ms']:.3f} / {a['verify_plan_alone_ms']:.3f} ms | "
              f"{b['whole_call_ms']:.2f} / {a['whole_call_ms']:.2f} ms | {a['solver_ms']:.2f} ms |")
    for r in rows:
        d = r["differences"]
        print(f"{r['scenario']}: largest differences: separation {d['separation_r']:.1e} r, "
              f"mesh error {d['mesh_error_m']:.1e} m, input overshoot {d['input_overshoot_N']:.1e} N, "
              f"dynamics {d['dynamics_residual']:.1e}, continuity {d['continuity_residual']:.1e}; "
              f"same status: {d['same_status']}")
    if args.json:
        payload = {"machine": machine(), "load_average": [load0[0], load1[0]], "passes": args.passes,
                   "before": args.before, "rows": rows}
        atomic_write(args.json, lambda fh: fh.write(json.dumps(payload, indent=1)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
