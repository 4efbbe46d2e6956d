"""City-scale fleet deconfliction (issue 14): seeded random airspace, 10 / 100 / 1000 UAVs.

Run ``python -m benchmarks.fleet`` from the repository root (``--simulation3``: the paper's
Simulation III table of README's "Fleets" section instead). Options: ``--sizes 10 100 1000``,
``--workers 1 2`` (each size is run once per worker count), ``--seed S``, ``--radius R`` (m),
``--maneuver vertical|lateral``, ``--json PATH``, ``--plot PNG`` (time vs UAVs and conflicts),
``--library DIR`` (query that library first; with ``--simulation3`` too).

The airspace (:func:`city_fleet`): a 2 km x 2 km square; every route joins two random points on
different sides of its boundary, at one of the altitude layers (30, 60, 90 m); speeds uniform
in 5-15 m/s; departures uniform over ``max(120, 1.8 n)`` s (so the traffic density is about the
same at every size); one safety distance r for the fleet (default 15 m; the issue's range is
10-25 m); priorities in file order (random). Reported per run: wall time per phase (screening,
planning, verification) and in total, the CPU time of the main process and of the worker
processes (``getrusage(RUSAGE_CHILDREN)``), the sum of the planners' own wall times, UAVs
with a verified plan (unchanged or optimal), the plans' sources (library / qp), pairs
screened / neighbours /
conflicting on the routes / planned against / measured in the verification, maneuvered UAVs,
the extra cost over the straight routes (sum of J), and ``uptime``'s load average.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import time

import numpy as np

from cvxavoid.files import atomic_write
from cvxavoid.fleet import Fleet, plan_fleet

SIDE = 2000.0
LAYERS = (30.0, 60.0, 90.0)


def city_fleet(n: int, seed: int = 0, radius: float = 15.0, maneuver: str = "vertical") -> Fleet:
    """A seeded random city airspace of ``n`` UAVs (see the module docs)."""
    rng = np.random.default_rng(seed)

    def boundary_point(side: int) -> np.ndarray:
        s = rng.uniform(0.0, SIDE)
        return np.array([(s, 0.0), (SIDE, s), (s, SIDE), (0.0, s)][side])

    span = max(120.0, 1.8 * n)
    uavs = []
    placed: list[tuple[np.ndarray, float, np.ndarray, float]] = []
    while len(uavs) < n:
        a, b = rng.choice(4, size=2, replace=False)
        p, q = boundary_point(a), boundary_point(b)
        if np.linalg.norm(q - p) < 200.0:
            continue
        z = float(rng.choice(LAYERS))
        speed = float(rng.uniform(5.0, 15.0))
        dep = float(rng.uniform(0.0, span))
        start = np.r_[p, z]
        vel = speed * np.r_[q - p, 0.0] / np.linalg.norm(q - p)
        dur = float(np.linalg.norm(q - p)) / speed
        # redraw a departure inside another UAV's safety distance (the file would be refused)
        if any((d0 <= dep <= d0 + du and np.linalg.norm(s0 + (dep - d0) * v0 - start) < radius)
               or (dep <= d0 <= dep + dur and np.linalg.norm(start + (d0 - dep) * vel - s0) < radius)
               for s0, d0, v0, du in placed):
            continue
        placed.append((start, dep, vel, dur))
        uavs.append({"name": f"U{len(uavs):04d}", "start": start.tolist(), "end": np.r_[q, z].tolist(),
                     "speed": speed, "departure": dep})
    return Fleet.from_dict({"name": f"city{n}", "safety_distance": radius, "maneuver": maneuver,
                            "uavs": uavs})


def run(n: int, workers: int, seed: int, radius: float, maneuver: str, library: str | None = None) -> dict:
    """One deconfliction of the city fleet of ``n`` UAVs; the measured numbers."""
    fleet = city_fleet(n, seed, radius, maneuver)
    c0 = time.process_time()
    k0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    res = plan_fleet(fleet, workers=workers, library=library)
    cpu = time.process_time() - c0
    k1 = resource.getrusage(resource.RUSAGE_CHILDREN)  # the worker processes, once shut down
    cpu_workers = (k1.ru_utime + k1.ru_stime) - (k0.ru_utime + k0.ru_stime)
    ok = sum(u.status in ("unchanged", "optimal") for u in res.uavs)
    reasons: dict[str, int] = {}
    for u in res.uavs:
        if u.status not in ("unchanged", "optimal"):
            reasons[u.status] = reasons.get(u.status, 0) + 1
    return {
        "uavs": n, "workers": workers, "seed": seed, "radius": radius, "maneuver": maneuver,
        "timings": res.timings, "cpu_main": cpu, "cpu_workers": cpu_workers, "verified_fraction": ok / n,
        "verified": res.verified, "pair_conflicts_left": len(res.conflicts),
        "min_separation": res.min_separation, "counts": res.counts, "unplanned": reasons,
        "unplanned_uavs": [(u.name, u.status, u.message) for u in res.uavs
                           if u.status not in ("unchanged", "optimal")],
        "conflicts_left": res.conflicts,
        "load": os.getloadavg(),
    }


def simulation3(library: str | None = None) -> None:
    """Print the bundled Simulation III's pairs: r, closest approach of the straight routes and
    of the final trajectories (continuous time, the plans' polynomials), and each UAV's plan."""
    from cvxavoid.fleet import load_fleet
    from cvxavoid.fleet.plan import pair_minimum, trajectory_function

    res = plan_fleet(load_fleet("simulation3"), library=library)
    f = res.fleet
    for u, p in zip(f.uavs, res.uavs, strict=True):
        dz = 0.0  # over every piece of the maneuver, not only the first
        for _, piece in p.pieces:
            t = np.linspace(0, piece.scenario.horizon, 4001)
            dz = max(dz, float(np.abs(piece.deviation_at(t)[:, 2]).max()))
        side = p.to_dict()["side"] if p.result is not None else None  # merged over the pieces
        print(f"{u.name}: {p.status} ({p.source}), side {side}, J = {p.cost:.6g}, largest vertical deviation "
              f"{dz:.2f} m, against {p.intruders}")
    print("| pair | r (m) | routes: closest (m) | final: closest (m) | final / r |")
    for i in range(len(f.uavs)):
        for j in range(i + 1, len(f.uavs)):
            a, b, r = f.uavs[i], f.uavs[j], f.pair_radius(i, j)
            t1 = min(a.arrival, b.arrival)
            s0, _ = pair_minimum(a.route_at, b.route_at, 0.0, t1, r)
            s1, _ = pair_minimum(trajectory_function(a, res.uavs[i]), trajectory_function(b, res.uavs[j]),
                                 0.0, t1, r)
            print(f"| {a.name} & {b.name} | {r:.3f} | {s0:.3f} | {s1:.3f} | {s1 / r:.5f} |")
    print(f"verified {res.verified}, min separation {res.min_separation:.6f} r")


def _plot(rows: list[dict], path: str) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4), layout="constrained")
    FigureCanvasAgg(fig)
    ax1, ax2 = fig.subplots(1, 2)
    for w in sorted({r["workers"] for r in rows}):
        rs = sorted((r for r in rows if r["workers"] == w), key=lambda r: r["uavs"])
        n = [r["uavs"] for r in rs]
        ax1.loglog(n, [r["timings"]["total"] for r in rs], "o-", label=f"total, {w} worker(s)")
        ax1.loglog(n, [r["timings"]["planning"] for r in rs], "s--", label=f"planning, {w} worker(s)")
        ax2.loglog([max(r["counts"]["pairs_conflicting_routes"], 1) for r in rs],
                   [r["timings"]["total"] for r in rs], "o-", label=f"{w} worker(s)")
    ax1.set(xlabel="UAVs", ylabel="wall time (s)", title="time vs fleet size")
    ax2.set(xlabel="conflicting route pairs", ylabel="wall time (s)", title="time vs conflicts")
    ax1.legend(fontsize=8)
    ax2.legend(fontsize=8)
    atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=110), binary=True)


def main(argv: list[str] | None = None) -> None:
    """Run the benchmark and print one line per run (and the JSON / plot if asked)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 100, 1000])
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--radius", type=float, default=15.0)
    ap.add_argument("--maneuver", default="vertical", choices=("vertical", "lateral"))
    ap.add_argument("--json", metavar="PATH")
    ap.add_argument("--plot", metavar="PNG")
    ap.add_argument("--simulation3", action="store_true", help="print the Simulation III table only")
    ap.add_argument("--library", metavar="DIR", help="query this library first (plan_fleet(library=...))")
    args = ap.parse_args(argv)
    if args.simulation3:
        simulation3(args.library)
        return
    rows = []
    print("uavs workers | screen plan verify total (s wall) | cpu main + workers | planners' wall sum | "
          "sources | verified | "
          "pairs screened/neigh/confl/planned/measured | maneuvered | extra cost | load")
    for n in args.sizes:
        for w in args.workers:
            r = run(n, w, args.seed, args.radius, args.maneuver, args.library)
            rows.append(r)
            t, c = r["timings"], r["counts"]
            print(f"{n:5d} {w:2d} | {t['screening']:.2f} {t['planning']:.1f} {t['verification']:.2f} "
                  f"{t['total']:.1f} | {r['cpu_main']:.1f} + {r['cpu_workers']:.1f} | "
                  f"{t['planners_wall_sum']:.1f} | {c['sources']} | "
                  f"{100 * r['verified_fraction']:.1f}% {r['unplanned'] or ''} | {c['pairs_screened']}/"
                  f"{c['pairs_neighbours']}/{c['pairs_conflicting_routes']}/{c['pairs_planned']}/"
                  f"{c['pairs_verified']} | {c['maneuvered']} | {c['extra_cost']:.4g} | "
                  f"{' '.join(f'{x:.2f}' for x in r['load'])}", flush=True)
    if args.json:
        text = json.dumps(rows, indent=2) + "\n"
        atomic_write(args.json, lambda fh: fh.write(text))
    if args.plot:
        _plot(rows, args.plot)


if __name__ == "__main__":
    main()
