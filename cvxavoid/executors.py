"""The executor that long jobs run on: local processes, or a Dask distributed cluster.

One choice for every job that fans out (the library build, fleet planning): a
``concurrent.futures.ProcessPoolExecutor`` by default, ``distributed.Client(address).get_executor()``
when a scheduler address is given (``pip install 'cvxavoid[cluster]'``).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import Executor, ProcessPoolExecutor

from cvxavoid.exceptions import ScenarioError

__all__ = ["make_executor"]


def make_executor(
    workers: int | None,
    scheduler: str | None = None,
    *,
    error: type[ScenarioError] = ScenarioError,
) -> tuple[Executor, Callable[[], None], str]:
    """An executor, the function that releases it (waits for running jobs, drops queued ones),
    and a label for reports.

    Parameters
    ----------
    workers : int, optional
        Local worker processes (default: the number of CPUs). Ignored with ``scheduler``.
    scheduler : str, optional
        Address of a Dask distributed scheduler (``tcp://host:port``).
    error : type
        The :class:`~cvxavoid.exceptions.ScenarioError` subclass to raise.

    Raises
    ------
    ScenarioError
        Field ``--scheduler`` (of type ``error``) when ``distributed`` is missing or the
        scheduler cannot be reached.
    """
    if scheduler:
        try:
            from distributed import Client
        except ImportError:
            raise error("--scheduler", "needs the 'distributed' package "
                        "(pip install 'cvxavoid[cluster]')") from None
        try:
            client = Client(scheduler, timeout=10)
        except (OSError, TimeoutError) as e:
            raise error("--scheduler", f"cannot connect to {scheduler}: {e}") from None
        executor = client.get_executor()

        def release() -> None:
            executor.shutdown(wait=True)  # Dask's ClientExecutor has no cancel_futures
            client.close()

        return executor, release, f"dask {scheduler}"
    n = workers or os.cpu_count() or 1
    pool = ProcessPoolExecutor(max_workers=n)
    return pool, lambda: pool.shutdown(wait=True, cancel_futures=True), f"processes x{n}"
