"""Latency of the commands that must answer at once (issue 11, item 4).

Run ``python -m benchmarks.cli_latency`` from the repository root (``--runs N``, default 10).
Each command is started as a new process, as a user types it: the ``cvxavoid`` console script
next to this interpreter (``python -m cvxavoid.cli`` if there is none). The table gives the
median and the largest wall time over the runs, the exit code, and the bare interpreter's start
(``python -c pass``) for comparison, and the load average (other processes slow every row
alike). The target is well under 0.5 s for ``--help``, ``--version``, ``scenarios`` and
argument errors.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

__all__ = ["COMMANDS", "command_prefix", "measure", "main"]

#: (label, argv after ``cvxavoid``); a usage error, a bad option value, an unknown scenario.
COMMANDS: list[tuple[str, list[str]]] = [
    ("help", ["--help"]),
    ("version", ["--version"]),
    ("list", ["scenarios"]),
    ("help", ["solve", "--help"]),
    ("help", ["demo", "--help"]),
    ("help", ["simulate", "--help"]),
    ("help", ["certify", "--help"]),
    ("help", ["bench", "--help"]),
    ("help", ["encounter", "--help"]),
    ("help", ["library", "--help"]),
    ("usage error (no SCENARIO)", ["solve"]),
    ("bad option value", ["simulate", "simulation1", "--runs", "0"]),
    ("unknown scenario", ["solve", "no_such_scenario"]),
]


def command_prefix() -> list[str]:
    """How to start ``cvxavoid`` with this interpreter's installation."""
    script = Path(sys.executable).with_name("cvxavoid")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "cvxavoid.cli"]


def measure(argv: list[str], runs: int) -> tuple[list[float], int]:
    """Wall times (s) of ``runs`` fresh processes of ``argv``, and the last exit code."""
    times, code = [], 0
    for _ in range(runs):
        t0 = time.perf_counter()
        proc = subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=False)
        times.append(time.perf_counter() - t0)
        code = proc.returncode
    return times, code


def main(argv: list[str] | None = None) -> int:
    """Print the markdown table of medians; exit 1 if a median reaches ``--limit``."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks.cli_latency", description=__doc__)
    ap.add_argument("--runs", type=int, default=10, help="processes per command (default 10)")
    ap.add_argument("--limit", type=float, default=0.5, help="the target in s (default 0.5)")
    args = ap.parse_args(argv)
    prefix = command_prefix()
    print(f"`{' '.join(prefix)}`, {args.runs} runs each, Python {sys.version.split()[0]}, "
          f"load average at the start {os.getloadavg()[0]:.1f} ({os.cpu_count()} cores)\n")
    print("| command | what | exit | median (s) | max (s) |")
    print("|---|---|---|---|---|")
    base, _ = measure([sys.executable, "-c", "pass"], args.runs)
    print(f"| `python -c pass` | bare interpreter | 0 | {statistics.median(base):.3f} | {max(base):.3f} |")
    slow = []
    for what, cmd in COMMANDS:
        times, code = measure(prefix + cmd, args.runs)
        med = statistics.median(times)
        print(f"| `cvxavoid {' '.join(cmd)}` | {what} | {code} | {med:.3f} | {max(times):.3f} |")
        if med >= args.limit:
            slow.append(" ".join(cmd))
    if slow:
        print(f"\nmedian at or over {args.limit:g} s: {', '.join(slow)}")
    return 1 if slow else 0


if __name__ == "__main__":
    raise SystemExit(main())
