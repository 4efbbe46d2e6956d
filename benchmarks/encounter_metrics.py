"""Throughput of the vectorized encounter metrics: pairs per second, 10^3 .. 5*10^5 pairs.

Run ``python -m benchmarks.encounter_metrics`` from the repository root (``--repeats N``,
default 15). For every size: seeded random own/intruder states (positions N(0, 2 km), velocities
N(0, 50 m/s)), then, timed separately, the median over the repeats (each after one warm-up) of

- ``daa``: :func:`cvxavoid.encounter.daa.daa_metrics` (separations, closure rates, tcpa, dcpa,
  hmd, vmd, tcoa, taumod) on the relative states;
- ``windows``: the sphere and the cylinder loss-of-separation windows
  (:func:`~cvxavoid.encounter.daa.sphere_window`, :func:`~cvxavoid.encounter.daa.cylinder_window`);
- ``relative``: :func:`cvxavoid.encounter.relative.relative` (|v_r|, D_n, r_n, alpha, eq. (17));
- ``all``: the three together, from the raw states (relative_state included).

Pairs per second = pairs / median time, from the CPU (process) time and from the wall clock:
on a machine shared with other jobs the wall clock includes the time the process waited for a
core, the CPU time does not. 5*10^5 pairs are the unordered pairs of a 1000-UAV fleet.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from cvxavoid.encounter.daa import cylinder_window, daa_metrics, relative_state, sphere_window
from cvxavoid.encounter.relative import relative

SIZES = (1_000, 10_000, 100_000, 500_000)


def _states(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    return (rng.normal(0, 2000, (n, 3)), rng.normal(0, 50, (n, 3)),
            rng.normal(0, 2000, (n, 3)), rng.normal(0, 50, (n, 3)))


def _median_times(fn, repeats: int) -> tuple[float, float]:
    """Median wall-clock and median CPU (process) seconds of ``fn()``, after one warm-up."""
    fn()
    wall, cpu = [], []
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall), statistics.median(cpu)


def measure(sizes=SIZES, repeats: int = 15) -> list[dict[str, float]]:
    """Median wall-clock (``stage``) and CPU (``stage_cpu``) seconds per call, per size."""
    rows = []
    for n in sizes:
        po, vo, pi, vi = _states(n)
        s, v = relative_state(po, vo, pi, vi)

        def windows(s=s, v=v):
            sphere_window(s, v, 500.0, 180.0)
            cylinder_window(s, v, 1222.32, 137.16, 180.0)

        def everything(po=po, vo=vo, pi=pi, vi=vi):
            s, v = relative_state(po, vo, pi, vi)
            daa_metrics(s, v)
            sphere_window(s, v, 500.0, 180.0)
            cylinder_window(s, v, 1222.32, 137.16, 180.0)
            relative(po, vo, pi, vi, safety_distance=500.0)

        stages = {
            "daa": lambda s=s, v=v: daa_metrics(s, v),
            "windows": windows,
            "relative": lambda po=po, vo=vo, pi=pi, vi=vi: relative(po, vo, pi, vi, safety_distance=500.0),
            "all": everything,
        }
        row: dict[str, float] = {"pairs": n}
        for k, f in stages.items():
            row[k], row[f"{k}_cpu"] = _median_times(f, repeats)
        rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.encounter_metrics",
                                description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=15)
    args = p.parse_args(argv)
    print(f"numpy {np.__version__}, medians of {args.repeats} repeats; CPU = process time, "
          f"wall = wall clock")
    print("| pairs | daa_metrics CPU | windows CPU | relative CPU | all CPU | all wall "
          "| pairs/s (CPU) | pairs/s (wall) |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in measure(repeats=args.repeats):
        ms = {k: 1e3 * r[k] for k in r if k != "pairs"}
        print(f"| {r['pairs']:,} | {ms['daa_cpu']:.2f} ms | {ms['windows_cpu']:.2f} ms "
              f"| {ms['relative_cpu']:.2f} ms | {ms['all_cpu']:.2f} ms | {ms['all']:.2f} ms "
              f"| {r['pairs'] / r['all_cpu']:.3g} | {r['pairs'] / r['all']:.3g} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
