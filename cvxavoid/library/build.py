"""Build a library: every grid point a certified solve, through a ``concurrent.futures``
executor, resumable at any moment.

- Executor: local processes (``ProcessPoolExecutor``) by default, or a Dask distributed
  cluster (``distributed.Client(address).get_executor()``) when a scheduler address is given.
  Workers return the point's arrays; the building process writes them, so workers need no
  shared file system.
- Resume: ``DIR/spec.json`` is written first; each finished point is written atomically to
  ``DIR/points/``; ``DIR/library.h5`` is written (atomically) only when every point is done.
  Killed at any moment, the same command skips the finished points and ends with the same
  library (each point's computation is deterministic and independent of the others).
"""

from __future__ import annotations

import json
import os
import sys
import time
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cvxavoid.files import atomic_write
from cvxavoid.library.spec import LibrarySpec
from cvxavoid.library.store import (
    POINT_ARRAYS,
    LibraryError,
    points_dir,
    read_point,
    spec_path,
    write_library,
    write_point,
)

__all__ = ["BuildReport", "build_library", "consolidate", "solve_task"]


@dataclass
class BuildReport:
    """What a build did: points solved now and before, wall time, content hash."""

    root: str
    points: int
    solved_now: int
    done_before: int
    wall_time: float
    content_hash: str
    executor: str

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return dict(self.__dict__)


def solve_task(spec_dict: dict, k: int, i: int) -> tuple[int, int, dict[str, np.ndarray]]:
    """One grid point, in a worker (picklable: takes the spec as a plain dict)."""
    from cvxavoid.library.point import solve_point

    spec = LibrarySpec.from_dict(spec_dict)
    return k, i, solve_point(spec, k, i)


def _prepare(spec: LibrarySpec, root: Path) -> None:
    root.mkdir(parents=True, exist_ok=True)
    points_dir(root).mkdir(exist_ok=True)
    sp = spec_path(root)
    if sp.is_file():
        try:
            old = LibrarySpec.from_dict(json.loads(sp.read_text(encoding="utf-8")))
        except (ValueError, OSError) as e:
            raise LibraryError("--out", f"{root}: unreadable spec.json ({e})") from None
        if old.digest() != spec.digest():
            raise LibraryError(
                "--out", f"{root} holds a library of another spec ({old.name or 'unnamed'}); "
                "use another directory or delete it")
    else:
        text = json.dumps(spec.to_dict(), indent=2, sort_keys=True) + "\n"
        atomic_write(sp, lambda fh: fh.write(text))


def _executor(workers: int | None, scheduler: str | None) -> tuple[Executor, Any, str]:
    if scheduler:
        try:
            from distributed import Client
        except ImportError:
            raise LibraryError("--scheduler", "needs the 'distributed' package "
                               "(pip install 'cvxavoid[cluster]')") from None
        try:
            client = Client(scheduler, timeout=10)
        except (OSError, TimeoutError) as e:
            raise LibraryError("--scheduler", f"cannot connect to {scheduler}: {e}") from None
        return client.get_executor(), client, f"dask {scheduler}"
    n = workers or os.cpu_count() or 1
    return ProcessPoolExecutor(max_workers=n), None, f"processes x{n}"


def build_library(spec: LibrarySpec, root: str | os.PathLike[str], *, workers: int | None = None,
                  scheduler: str | None = None, progress: bool = True) -> BuildReport:
    """Build (or resume building) the library of ``spec`` in directory ``root``.

    Parameters
    ----------
    spec : LibrarySpec
    root : path-like
        The library directory; created if needed. If it holds a partial build of the same
        spec, the build resumes; of another spec, :class:`LibraryError`.
    workers : int, optional
        Local worker processes (default: the number of CPUs). Ignored with ``scheduler``.
    scheduler : str, optional
        Address of a Dask distributed scheduler (``tcp://host:port``).
    progress : bool
        A tqdm progress bar on stderr.

    Returns
    -------
    BuildReport
    """
    t0 = time.perf_counter()
    root = Path(root)
    _prepare(spec, root)
    todo = [(k, i) for k, i in spec.points if read_point(root, k, i) is None]
    done_before = len(spec.points) - len(todo)
    label = "nothing to solve"
    if todo:
        executor, client, label = _executor(workers, scheduler)
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(spec.points), initial=done_before, unit="pt",
                       desc="library", file=sys.stderr)
        try:
            spec_dict = spec.to_dict()
            futures = [executor.submit(solve_task, spec_dict, k, i) for k, i in todo]
            for fut in as_completed(futures):
                k, i, arrays = fut.result()
                write_point(root, k, i, arrays)
                if bar is not None:
                    bar.update(1)
        finally:
            if bar is not None:
                bar.close()
            try:
                executor.shutdown(wait=True, cancel_futures=True)
            except TypeError:  # Dask's ClientExecutor has no cancel_futures
                executor.shutdown(wait=True)
            if client is not None:
                client.close()
    arrays = consolidate(spec, root)
    build = {"wall_time": time.perf_counter() - t0, "executor": label,
             "solved_now": len(todo), "done_before": done_before}
    digest = write_library(root, spec, arrays, extra={"build": build})
    return BuildReport(str(root), len(spec.points), len(todo), done_before,
                       build["wall_time"], digest, label)


def consolidate(spec: LibrarySpec, root: Path) -> dict[str, np.ndarray]:
    """Stack every point's arrays into grid arrays (speeds, half-windows, ...)."""
    ns, nw = len(spec.speeds), len(spec.half_windows)
    out: dict[str, np.ndarray] = {}
    for k, i in spec.points:
        p = read_point(root, k, i)
        if p is None:
            raise LibraryError(str(root), f"grid point {k}_{i} is missing; run the build again")
        for name in POINT_ARRAYS:
            a = np.asarray(p[name], dtype=float)
            if name not in out:
                out[name] = np.zeros((ns, nw) + a.shape)
            out[name][k, i] = a
    return out

