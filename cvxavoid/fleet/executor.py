"""The executor that fleet planning runs its jobs on: local processes or Dask distributed.

The same choice as the library build (helper "library"'s ``cvxavoid.library.build._executor``,
not on main when this was written): one small function, to be merged into one when both land.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import Executor, ProcessPoolExecutor

from cvxavoid.exceptions import ScenarioError

__all__ = ["make_executor"]


def make_executor(workers: int | None,
                  scheduler: str | None = None) -> tuple[Executor, Callable[[], None], str]:
    """An executor, the function that releases it, and a label for reports.

    Parameters
    ----------
    workers : int, optional
        Local worker processes (default: the number of CPUs). Ignored with ``scheduler``.
    scheduler : str, optional
        Address of a Dask distributed scheduler (``tcp://host:port``):
        ``Client(address).get_executor()``.

    Raises
    ------
    ScenarioError
        Field ``--scheduler`` when ``distributed`` is missing or the scheduler is unreachable.
    """
    if scheduler:
        try:
            from distributed import Client
        except ImportError:
            raise ScenarioError("--scheduler", "needs the 'distributed' package") from None
        try:
            client = Client(scheduler, timeout=10)
        except (OSError, TimeoutError) as e:
            raise ScenarioError("--scheduler", f"cannot connect to {scheduler}: {e}") from None
        return client.get_executor(), client.close, f"dask {scheduler}"
    n = workers or os.cpu_count() or 1
    pool = ProcessPoolExecutor(max_workers=n)
    return pool, lambda: pool.shutdown(wait=True, cancel_futures=True), f"processes x{n}"
