"""Randomized encounters checked independently of the package (issue 10's evidence).

Run ``python -m benchmarks.random_encounters [--count 500] [--seed 0] [--json FILE]`` from the
repository root. Seeded encounters of five kinds (r = 25 m, T = 60 s, lateral or vertical
maneuver; the Simulation I vehicle, limits and weights):

- ``crossing``: an intruder of 0-10 m/s crossing the route at a random angle, miss 0-0.9 r;
- ``head_on``: an intruder of 3-20 m/s within 20 deg of head-on, miss 0-0.9 r;
- ``fast``: an intruder of 40-150 m/s from any horizontal direction, miss 0-0.9 r;
- ``graze``: as ``crossing`` with a miss of 0.97-0.9999 r (a graze at almost exactly r);
- ``two``: two intruders from opposite sides of the route, closest approaches 0-6 s apart.

Every plan comes from :func:`cvxavoid.plan`; the checks below read only the result's node
values (``result.trajectories``: segment breaks, support and LG times, states, inputs) and the
scenario, and share no code with the package:

- **segments**: each segment is flown from its planned start state with its planned input
  polynomial by ``scipy.integrate.solve_ivp`` (DOP853, rtol 1e-11) on the paper's eq. (1)
  written here from the vehicle parameters; the error is the largest difference from the
  planned position polynomial at 33 points of the segment, in units of r;
- **inputs**: the input polynomial (own barycentric interpolation) on a grid of 40 001 uniform
  times plus 16 points per segment, excess over the limits relative to the limit;
- **separation**: the own position (route + deviation in the route frame, built here) against
  every intruder's straight line on 40 001 uniform times, refined around each local minimum by
  a bounded scalar minimization; in units of r.

For the ``optimal`` plans the script reports median / p99 / max of each, the mesh refinement
rounds and the time refinement costs. Then the re-solves: a Planner built once on a base whose
fine region covers the horizon (two intruders on the route, one overtaken and one
overtaking at 1 m/s: keep-out windows [1, 51] s and [15, 60] s), and (lateral only) one built
on Simulation I, re-solve every encounter of their
maneuver; each is compared with the fresh ``plan()``: relative cost difference, same side (or a
cost difference below 1e-6), the same independent checks on each re-solve, how often the
fresh plan is the costlier one (a verified re-solve then bounds the fresh plan's distance to
the continuous optimum), and how often the re-solve rebuilt (a copy on a fresh or refined
discretization) and what that costs.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np
from scipy.integrate import solve_ivp
from scipy.interpolate import BarycentricInterpolator
from scipy.optimize import minimize_scalar

KINDS = ("crossing", "head_on", "fast", "graze", "two")
R, T = 25.0, 60.0
SEG_POINTS = 33
GRID = 40_001


# ------------------------------------------------------------------------------- encounters
def _intruder(rng, own_v, t_cpa, miss, speed, direction, side=None):
    """An intruder whose straight line passes ``miss`` from the own planned position at t_cpa."""
    heading = math.atan2(own_v[1], own_v[0])
    d = heading + direction
    v = speed * np.array([math.cos(d), math.sin(d), 0.0])
    rel = v - own_v
    # the miss vector is perpendicular to the relative velocity: horizontal or vertical part
    perp_h = np.array([-rel[1], rel[0], 0.0])
    perp_h /= max(np.linalg.norm(perp_h), 1e-12)
    elev = rng.uniform(-0.6, 0.6)
    sign = side if side is not None else rng.choice([-1.0, 1.0])
    miss_dir = sign * math.cos(elev) * perp_h + math.sin(elev) * np.array([0.0, 0.0, 1.0])
    cpa = own_v * t_cpa + miss * miss_dir
    return cpa - v * t_cpa, v


def encounters(count: int, seed: int):
    """``count`` seeded conflicting encounters (dicts for ``Scenario.from_dict``) with their kind."""
    from cvxavoid.encounter.analysis import analyze
    from cvxavoid.scenario import Scenario

    rng = np.random.default_rng(seed)
    out = []
    while len(out) < count:
        kind = KINDS[len(out) % len(KINDS)]
        maneuver = ("lateral", "vertical")[int(rng.integers(2))]
        own_v = np.array([5.0, 0.0, 0.0])
        t_cpa = rng.uniform(10.0, 50.0)
        intr = []
        if kind == "crossing":
            intr.append(_intruder(rng, own_v, t_cpa, rng.uniform(0, 0.9) * R, rng.uniform(0, 10),
                                  rng.uniform(0.3, 2 * math.pi - 0.3)))
        elif kind == "head_on":
            intr.append(_intruder(rng, own_v, t_cpa, rng.uniform(0, 0.9) * R, rng.uniform(3, 20),
                                  math.pi + rng.uniform(-0.35, 0.35)))
        elif kind == "fast":
            t_cpa = rng.uniform(5.0, 55.0)
            intr.append(_intruder(rng, own_v, t_cpa, rng.uniform(0, 0.9) * R, rng.uniform(40, 150),
                                  rng.uniform(0, 2 * math.pi)))
        elif kind == "graze":
            intr.append(_intruder(rng, own_v, t_cpa, rng.uniform(0.97, 0.9999) * R, rng.uniform(0, 10),
                                  rng.uniform(0.3, 2 * math.pi - 0.3)))
        else:
            dt = rng.uniform(0, 6)
            for sign, tc in ((1.0, t_cpa), (-1.0, t_cpa + dt)):
                intr.append(_intruder(rng, own_v, min(tc, 54.0), rng.uniform(0.2, 0.9) * R,
                                      rng.uniform(2, 10), rng.uniform(0.5, 2.6) * (1 if sign > 0 else -1),
                                      side=sign))
        if any(np.linalg.norm(p0) <= 1.05 * R for p0, _ in intr):
            continue
        data = {
            "own": {"position": [0.0, 0.0, 0.0], "velocity": own_v.tolist()},
            "intruders": [{"position": p0.tolist(), "velocity": v.tolist()} for p0, v in intr],
            "safety_distance": R, "horizon": T, "maneuver": maneuver,
        }
        sc = Scenario.from_dict(data, name=f"{kind}{len(out)}")
        if any(analyze(sc, 1 if maneuver == "lateral" else 2).conflicts):
            out.append((kind, sc))
    return out


# ---------------------------------------------------------------------- independent checks
def _model(sc, channel):
    """Eq. (1) of the paper, written here: A, B, input limits."""
    veh = sc.vehicle
    m, g, arm, ix = veh.mass, veh.gravity, veh.arm_length, veh.inertia[0]
    if channel == "lateral":  # y'' = -g phi, phi'' = l U2 / I_x
        A = np.array([[0, 1, 0, 0], [0, 0, -g, 0], [0, 0, 0, 1], [0, 0, 0, 0]], float)
        B = np.array([0, 0, 0, arm / ix], float)
        lim = sc.input_limits.lateral
    else:  # z'' = (U1 - m g) / m
        A = np.array([[0, 1], [0, 0]], float)
        B = np.array([0, 1 / m], float)
        lim = sc.input_limits.vertical
    return A, B, tuple(map(float, lim))


def segment_errors(traj, A, B) -> np.ndarray:
    """Per segment: max |flown - planned| position (m), all segments in one solve_ivp call."""
    S, n = len(traj.states), A.shape[0]
    a, b = np.asarray(traj.breaks[:-1]), np.asarray(traj.breaks[1:])
    h = b - a
    # input polynomials in Chebyshev form on [-1, 1] (local time), padded to one degree
    deg = max(len(u) for u in traj.inputs)
    C = np.zeros((deg, S))
    for s in range(S):
        x = 2 * (traj.collocation_t[s] - a[s]) / h[s] - 1
        C[: len(x), s] = np.polynomial.chebyshev.chebfit(x, traj.inputs[s], len(x) - 1)
    x0 = np.concatenate([traj.states[s][0] for s in range(S)])

    def rhs(sig, y):  # sig in [0, 1] for every segment at once
        X = y.reshape(S, n)
        u = np.polynomial.chebyshev.chebval(2 * sig - 1, C)
        return (h[:, None] * (X @ A.T + u[:, None] * B[None, :])).ravel()

    sig = np.linspace(0, 1, SEG_POINTS)
    sol = solve_ivp(rhs, (0, 1), x0, method="DOP853", t_eval=sig, rtol=1e-11, atol=1e-12)
    flown = sol.y.reshape(S, n, -1)[:, 0, :]
    err = np.zeros(S)
    for s in range(S):
        p = BarycentricInterpolator(traj.support_t[s], traj.states[s][:, 0])
        err[s] = np.max(np.abs(flown[s] - p(a[s] + sig * h[s])))
    return err


def input_excess(traj, lim) -> float:
    """Largest excess of the input polynomial over its limits, relative to the limit."""
    lo, hi = lim
    t = np.linspace(0, traj.breaks[-1], GRID)
    seg = np.clip(np.searchsorted(traj.breaks, t, side="right") - 1, 0, len(traj.inputs) - 1)
    worst = 0.0
    for s in range(len(traj.inputs)):
        a, b = traj.breaks[s], traj.breaks[s + 1]
        ts = np.concatenate([t[seg == s], np.linspace(a, b, 16)])
        u = BarycentricInterpolator(traj.collocation_t[s], traj.inputs[s])(ts)
        worst = max(worst, float(np.max(np.maximum(lo - u, u - hi))) / max(abs(lo), abs(hi)))
    return max(worst, 0.0)


def separation(res, sc) -> float:
    """Continuous-time minimum separation (m) over all intruders."""
    v = np.asarray(sc.own.velocity, float)
    along = np.array([v[0], v[1], 0.0]) / math.hypot(v[0], v[1])
    axes = [along, np.array([-along[1], along[0], 0.0]), np.array([0.0, 0.0, 1.0])]
    trajs = res.trajectories
    polys = {ax: [BarycentricInterpolator(tr.support_t[s], tr.states[s][:, 0]) for s in range(len(tr.states))]
             for ax, tr in trajs.items()}

    def own(t):
        t = np.atleast_1d(t)
        p = np.asarray(sc.own.position, float)[None, :] + t[:, None] * v[None, :]
        for ax, tr in trajs.items():
            seg = np.clip(np.searchsorted(tr.breaks, t, side="right") - 1, 0, len(tr.states) - 1)
            d = np.empty(len(t))
            for s in np.unique(seg):
                d[seg == s] = polys[ax][s](t[seg == s])
            p = p + d[:, None] * axes[ax][None, :]
        return p

    t = np.linspace(0, sc.horizon, GRID)
    p = own(t)
    best = math.inf
    for intr in sc.intruders:
        q0, w = np.asarray(intr.position, float), np.asarray(intr.velocity, float)
        dist = np.linalg.norm(p - (q0[None, :] + t[:, None] * w[None, :]), axis=1)
        loc = np.flatnonzero((dist[1:-1] <= dist[:-2]) & (dist[1:-1] <= dist[2:])) + 1
        loc = np.r_[loc, np.argmin(dist)]
        for j in loc[np.argsort(dist[loc])[:6]]:
            lo, hi = t[max(j - 1, 0)], t[min(j + 1, GRID - 1)]
            m = minimize_scalar(lambda x, q0=q0, w=w: float(np.linalg.norm(own(x)[0] - (q0 + x * w))),
                                bounds=(lo, hi), method="bounded", options={"xatol": 1e-9})
            best = min(best, m.fun, dist[j])
    return best


def check(res, sc) -> dict:
    """The independent checks of one optimal plan."""
    channel = res.maneuver
    ax = 1 if channel == "lateral" else 2
    A, B, lim = _model(sc, channel)
    traj = res.trajectories[ax]
    return {
        "segment_error_r": float(segment_errors(traj, A, B).max() / R),
        "input_excess_rel": input_excess(traj, lim),
        "separation_r": separation(res, sc) / R,
    }


# -------------------------------------------------------------------------------- the run
def _stats(x) -> dict:
    x = np.asarray([v for v in x if v is not None and np.isfinite(v)], float)
    if not len(x):
        return {"n": 0}
    return {"n": int(len(x)), "median": float(np.median(x)), "p99": float(np.quantile(x, 0.99)),
            "max": float(x.max()), "min": float(x.min())}


def _bases():
    """Re-solve bases: per maneuver, a Planner whose fine region covers the horizon; and one
    on Simulation I (lateral)."""
    from cvxavoid.convex.planner import Planner
    from cvxavoid.scenario import Scenario, load_scenario

    out = {}
    for m in ("lateral", "vertical"):
        wide = Scenario.from_dict({
            "own": {"position": [0, 0, 0], "velocity": [5, 0, 0]},
            "intruders": [{"position": [26, 0, 0], "velocity": [4, 0, 0]},
                          {"position": [-40, 0, 0], "velocity": [6, 0, 0]}],
            "safety_distance": R, "horizon": T, "maneuver": m}, name=f"wide_{m}")
        t0 = time.perf_counter()
        out[f"wide_{m}"] = (m, Planner(wide), time.perf_counter() - t0)
    t0 = time.perf_counter()
    out["simulation1"] = ("lateral", Planner(load_scenario("simulation1")), time.perf_counter() - t0)
    return out


def run(count: int, seed: int, reuse: bool = True, log=print, checkpoint=None) -> dict:
    from cvxavoid.api import plan

    encs = encounters(count, seed)
    rows = []
    bases = _bases() if reuse else {}
    for i, (kind, sc) in enumerate(encs):
        t0 = time.perf_counter()
        res = plan(sc)
        row = {"kind": kind, "maneuver": sc.maneuver, "status": res.status, "cost": res.cost,
               "side": res.side, "time": time.perf_counter() - t0,
               "rounds": res.mesh.get("rounds", 0), "verified": bool(res.verification.ok)}
        if res.status == "optimal":
            row.update(check(res, sc))
        for name, (m, planner, _) in bases.items():
            if m != sc.maneuver:
                continue
            t0 = time.perf_counter()
            again = planner.solve(sc)
            entry = {"status": again.status, "cost": again.cost, "side": again.side,
                     "time": time.perf_counter() - t0,
                     "rebuilt": bool(again.timings.get("rebuilds", 0)),
                     "rounds": again.mesh.get("rounds", 0),
                     "resolve_check": again.timings.get("resolve", 0.0)}
            if again.status == "optimal":  # the re-solve passes the same independent checks
                entry["checked"] = check(again, sc)
            if again.status == "optimal" and res.status == "optimal":
                entry["rel_cost"] = (again.cost - res.cost) / max(abs(res.cost), 1e-12)
                entry["same_side"] = again.side == res.side or abs(again.cost - res.cost) < 1e-6
            row[name] = entry
        rows.append(row)
        if (i + 1) % 25 == 0:
            if log:
                log(f"{i + 1}/{len(encs)} encounters")
            if checkpoint is not None:  # the report so far (a long run can be read before it ends)
                checkpoint(summarize(rows, bases) | {"rows": rows, "count": i + 1, "seed": seed})
    return summarize(rows, bases) | {"rows": rows, "count": count, "seed": seed}


def summarize(rows, bases=None) -> dict:
    opt = [r for r in rows if r["status"] == "optimal"]
    out = {
        "statuses": {s: sum(r["status"] == s for r in rows) for s in sorted({r["status"] for r in rows})},
        "kinds": {k: sum(r["kind"] == k for r in rows) for k in KINDS},
        "segment_error_r": _stats([r["segment_error_r"] for r in opt]),
        "input_excess_rel": _stats([r["input_excess_rel"] for r in opt]),
        "separation_r": _stats([r["separation_r"] for r in opt]),
        "rounds": {int(k): sum(r["rounds"] == k for r in rows) for k in sorted({r["rounds"] for r in rows})},
        "plan_time_s": {"no_refinement": _stats([r["time"] for r in rows if r["rounds"] == 0]),
                        "refined": _stats([r["time"] for r in rows if r["rounds"] > 0])},
        "not_verified_optimal": sum(1 for r in opt if not r["verified"]),
        "fail_segment": sum(r["segment_error_r"] > 1e-4 for r in opt),
        "fail_input": sum(r["input_excess_rel"] > 1e-3 for r in opt),
        "fail_separation": sum(r["separation_r"] < 1 - 1e-4 for r in opt),
    }
    for name in bases or {}:
        es = [r[name] for r in rows if name in r]
        both = [e for e in es if "rel_cost" in e]
        out[name] = {
            "build_s": bases[name][2],
            "re_solves": len(es),
            "rel_cost": _stats([e["rel_cost"] for e in both]),
            "costlier_1e-3": sum(e["rel_cost"] > 1e-3 for e in both),
            # a verified re-solve cheaper than the fresh plan bounds how far the fresh plan is
            # above the continuous optimum
            "fresh_costlier_1e-3": sum(e["rel_cost"] < -1e-3 for e in both),
            "failed_checks": sum(1 for e in es if "checked" in e and (
                e["checked"]["segment_error_r"] > 1e-4 or e["checked"]["input_excess_rel"] > 1e-3
                or e["checked"]["separation_r"] < 1 - 1e-4)),
            "different_side": sum(not e["same_side"] for e in both),
            "status_differs": sum(1 for r in rows if name in r and r[name]["status"] != r["status"]),
            "rebuilt": sum(e["rebuilt"] for e in es),
            "time_reused_s": _stats([e["time"] for e in es if not e["rebuilt"]]),
            "time_rebuilt_s": _stats([e["time"] for e in es if e["rebuilt"]]),
            "resolve_check_s": _stats([e["resolve_check"] for e in es]),
        }
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=500)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", metavar="FILE")
    ap.add_argument("--no-reuse", action="store_true", help="skip the re-solve comparison")
    args = ap.parse_args(argv)
    from cvxavoid.files import atomic_write
    from cvxavoid.jsonable import jsonable

    def save(report: dict) -> None:
        if args.json:
            atomic_write(args.json, lambda fh: fh.write(json.dumps(jsonable(report), indent=1)))

    t0 = time.perf_counter()
    report = run(args.count, args.seed, reuse=not args.no_reuse,
                 log=lambda s: print(s, file=sys.stderr, flush=True), checkpoint=save)
    report["wall_s"] = time.perf_counter() - t0
    print(json.dumps(jsonable({k: v for k, v in report.items() if k != "rows"}), indent=1))
    save(report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
