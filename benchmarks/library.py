"""Offline library (issue 13): preset build times and the 1000-encounter evaluation.

Run from the repository root::

    python -m benchmarks.library                    # builds (1, 2 workers, Dask) + evaluation
    python -m benchmarks.library --skip-builds --library DIR --n 1000

The evaluation draws seeded random encounters inside the preset's domain
(:func:`cvxavoid.library.spec.random_encounter`: single co-altitude intruder, vertical maneuver,
r_n = 5 s, alpha uniform in the conflict range (17), D_n uniform from the domain's smallest value
to 30, |v_r| uniform in 3-8 m/s, own speed 1-10 m/s, random headings, horizon symmetric about the
closest approach). For each it

- queries the library (median of 3 calls' ``query_time``: mapping, interpolation, safety
  restoration, verification);
- checks the returned plan itself (not the result's flag): separation on a dense grid (20
  points per cell over the maneuver, 4001 over the horizon) against the world intruder track,
  and the sampled input against the limits;
- solves the same encounter with a built fast-path ``Planner(sc, fast=True)``: the certified
  cost, and the time of a certified re-solve (a second ``solve`` on the built planner).

Before that, a warm-start study (:func:`warm_start_study`): the fast path's solve of the library
plan's side from a cold start against a start from the rows active at the library plan.

Writes ``benchmarks/results/library.json`` (atomically) and prints a Markdown summary.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from cvxavoid.files import atomic_write
from cvxavoid.library import Library, build_library, preset
from cvxavoid.library.spec import random_encounter

RESULTS = Path(__file__).resolve().parent / "results"


def _builds(spec, tmp: Path) -> tuple[dict, str]:
    """Build ``spec`` three ways (1 and 2 local workers, a Dask LocalCluster) into directories
    under ``tmp``; their wall times and content hashes, and the first library's directory."""
    out, root = {}, None
    for label, kw in (("1 worker", {"workers": 1}), ("2 workers", {"workers": 2})):
        d = tempfile.mkdtemp(prefix="cvxavoid-lib-", dir=tmp)
        t = time.perf_counter()
        rep = build_library(spec, d, progress=False, **kw)
        out[label] = {"wall_time": time.perf_counter() - t, "content_hash": rep.content_hash}
        root = root or d
        print(f"build {label}: {out[label]['wall_time']:.1f} s", file=sys.stderr)
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        d = tempfile.mkdtemp(prefix="cvxavoid-lib-", dir=tmp)
        t = time.perf_counter()
        rep = build_library(spec, d, scheduler=cluster.scheduler_address, progress=False)
        out["Dask LocalCluster, 2 worker processes"] = {
            "wall_time": time.perf_counter() - t, "content_hash": rep.content_hash}
    print(f"build dask: {out['Dask LocalCluster, 2 worker processes']['wall_time']:.1f} s",
          file=sys.stderr)
    return out, root


def _own_check(res, sc) -> tuple[float, float]:
    """Dense separation / r and input excess (N) of a returned plan, computed here."""
    t = np.linspace(0.0, sc.horizon, 4001)
    if res.source == "library":
        z = res.zoh
        span = len(z["u"]) * z["cell"]
        t = np.concatenate([t, np.linspace(z["t_cpa"] - span, z["t_cpa"] + span,
                                           40 * len(z["u"]) + 1)])
    sep = np.linalg.norm(res.position_at(t) - sc.intruders[0].at(t), axis=1).min()
    lo, hi = sc.input_limits.vertical
    u = np.asarray(res.control)[:, 0]
    excess = float(max(np.max(u - hi), np.max(lo - u), 0.0))
    return float(sep / sc.safety_distance), excess


def evaluate(lib: Library, n: int, seed: int) -> dict:
    from cvxavoid.convex.planner import Planner

    rng = np.random.default_rng(seed)
    rows = []
    for j in range(n):
        sc = random_encounter(lib.spec, rng)
        res = lib.query(sc)
        times = [res.query_time] + [lib.query(sc).query_time for _ in range(2)]
        sep, excess = _own_check(res, sc)
        planner = Planner(sc, fast=True)
        first = planner.solve()
        t = time.perf_counter()
        again = planner.solve()
        resolve = time.perf_counter() - t
        rows.append({
            "source": res.source, "reason": res.reason, "cost": res.cost,
            "direct_cost": again.cost, "direct_status": again.status,
            "query_time": statistics.median(times), "resolve_time": resolve,
            "resolve_search_time": again.solve_time, "separation_over_r": sep,
            "input_excess": excess, "speed": res.library.get("speed"),
            "D_n": res.library.get("D_n"), "alpha_deg": res.library.get("alpha_deg"),
            "side": res.side[0], "direct_side": again.side[0], "first_status": first.status,
        })
        if (j + 1) % 100 == 0:
            print(f"{j + 1}/{n}", file=sys.stderr)
    return _summary(rows) | {"rows": rows}


def _library_z(planner, res) -> np.ndarray:
    """The library plan's node values on the planner's mesh, scaled: the transcription's
    variable vector at the library trajectory (states at the support points, input at the LG
    points)."""
    from cvxavoid.library.library import zoh_input
    from cvxavoid.transcription.lg import support_points

    tr, sc = planner.transcription, planner.scaling
    z = np.zeros(tr.n_vars)
    zoh = res.zoh
    h, n = zoh["cell"], len(zoh["u"])
    for k, N in enumerate(tr.mesh.degrees):
        a, b = tr.mesh.breaks[k], tr.mesh.breaks[k + 1]
        t = a + (support_points(N) + 1) * (b - a) / 2
        tau = t - zoh["t_cpa"]
        q = np.minimum((np.abs(tau) / h).astype(int), n - 1)
        x = np.abs(tau) - q * h
        inside = np.abs(tau) <= n * h
        acc = zoh["u"][q] / zoh["mass"]
        d = np.where(inside, zoh["d"][q] + zoh["v"][q] * x + 0.5 * acc * x * x, 0.0)
        v = np.where(inside, np.sign(tau) * (zoh["v"][q] + acc * x), 0.0)
        z[tr.x_offset[k]: tr.x_offset[k] + (N + 1) * 2] = (np.column_stack([d, v])
                                                          / sc.state_scale).ravel()
        z[tr.u_offset[k]: tr.u_offset[k] + N] = zoh_input(zoh, t[1:]) / sc.input_scale
    return z


def warm_start_study(lib: Library, n: int, seed: int, tol: float = 1e-3) -> dict:
    """The fast path's solve of the library plan's side: cold (a fresh planner) against warm
    (the same fresh planner, its active-set solver started from the rows active at the library
    plan: ``|G z - bound| <= tol`` in scaled units). Same optimum required."""
    from cvxavoid.convex.fastpath import warm_up
    from cvxavoid.convex.planner import Planner
    from cvxavoid.encounter.analysis import analyze

    warm_up()
    rng = np.random.default_rng(seed)
    rows = []
    while len(rows) < n:
        sc = random_encounter(lib.spec, rng)
        res = lib.query(sc)
        if res.source != "library":
            continue
        sign = 1 if res.side[0] == "up" else -1
        out = {}
        for mode in ("cold", "warm"):
            planner = Planner(sc, fast=True)
            enc = analyze(sc, 2)
            lo, hi = planner._bounds(enc, {0: sign})
            fq = planner.qp
            if mode == "warm":
                data, eng = fq.data, fq.engine
                b = data.b([lo, hi])
                rlo, rhi = eng.row_bounds(b[data.n_zero:])
                x = np.zeros(data.A.shape[1])
                x[data.var_offset: data.var_offset + data.var_size] = _library_z(planner, res)
                g = eng.G @ x
                up = np.flatnonzero(np.isfinite(rhi) & (g >= rhi - tol))
                dn = np.flatnonzero(np.isfinite(rlo) & (g <= rlo + tol))
                fq._warm[fq._key(lo, hi)] = (np.concatenate([up, dn]),
                                             np.concatenate([np.ones(len(up)), -np.ones(len(dn))]))
            t = time.perf_counter()
            sol = fq.solve(lo, hi)
            out[mode] = {"time": time.perf_counter() - t, "solver_time": sol.solver_time,
                         "iterations": fq.stats.last_iterations, "objective": sol.objective,
                         "fallbacks": fq.stats.fallbacks}
        rows.append(out)
    def med(mode, key):
        return float(np.median([r[mode][key] for r in rows]))

    agree = max(abs(r["warm"]["objective"] / r["cold"]["objective"] - 1) for r in rows)
    return {"encounters": n, "active_tolerance": tol, "max_objective_difference": agree,
            "cold": {"median_time": med("cold", "time"), "median_iterations": med("cold", "iterations")},
            "warm": {"median_time": med("warm", "time"), "median_iterations": med("warm", "iterations")},
            "fallbacks": sum(r["warm"]["fallbacks"] + r["cold"]["fallbacks"] for r in rows)}


def _q(x, p):
    return float(np.quantile(np.asarray(x), p)) if len(x) else float("nan")


def _summary(rows) -> dict:
    lib = [r for r in rows if r["source"] == "library"]
    rel = [r["cost"] / r["direct_cost"] - 1 for r in lib if r["direct_status"] == "optimal"]
    qt = [r["query_time"] for r in lib]
    rs = [r["resolve_time"] for r in lib]
    reasons: dict[str, int] = {}
    for r in rows:
        if r["source"] != "library":
            reasons[r["reason"]] = reasons.get(r["reason"], 0) + 1
    return {
        "encounters": len(rows),
        "library_sourced": len(lib),
        "fallback_fraction": 1 - len(lib) / len(rows),
        "fallback_reasons": reasons,
        "safe_fraction": float(np.mean([r["separation_over_r"] >= 1 - 1e-9 for r in rows])),
        "min_separation_over_r": min(r["separation_over_r"] for r in rows),
        "max_input_excess": max(r["input_excess"] for r in rows),
        "cost_excess": {"median": _q(rel, 0.5), "p95": _q(rel, 0.95), "max": _q(rel, 1.0),
                        "min": _q(rel, 0.0)},
        "side_agreement": float(np.mean([r["side"] == r["direct_side"] for r in lib])),
        "query_time": {"median": _q(qt, 0.5), "p95": _q(qt, 0.95)},
        "resolve_time": {"median": _q(rs, 0.5), "p95": _q(rs, 0.95)},
        "speedup_median": _q(rs, 0.5) / _q(qt, 0.5),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--warm", type=int, default=50, help="encounters of the warm-start study")
    ap.add_argument("--skip-builds", action="store_true")
    ap.add_argument("--library", help="an existing preset library directory")
    ap.add_argument("--out", type=Path, default=RESULTS / "library.json")
    args = ap.parse_args(argv)
    spec = preset("simulation2")
    report: dict = {"spec": spec.to_dict()}
    root = args.library
    with tempfile.TemporaryDirectory(prefix="cvxavoid-lib-") as tmp:  # the builds, removed after
        if not args.skip_builds:
            report["builds"], built = _builds(spec, Path(tmp))
            root = root or built
        if root is None:
            root = tmp
            build_library(spec, root, progress=False)
        lib = Library.open(root)  # loaded into memory: the directory is not read again
    report["warm_start"] = [warm_start_study(lib, args.warm, args.seed + 1, tol)
                            for tol in (1e-2, 1e-4, 1e-6)]
    print(json.dumps(report["warm_start"], indent=1), file=sys.stderr)
    report["evaluation"] = evaluate(lib, args.n, args.seed)
    text = json.dumps(report, indent=1, default=float)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(args.out, lambda fh: fh.write(text + "\n"))
    ev = {k: v for k, v in report["evaluation"].items() if k != "rows"}
    print(json.dumps({"builds": report.get("builds"), "warm_start": report["warm_start"],
                      "evaluation": ev}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
