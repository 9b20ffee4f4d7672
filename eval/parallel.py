"""Running independent tasks: in this process, on a local process pool, or on a dask cluster.

Every task function takes its thread budget as its last argument and sets
its libraries' thread counts from it, so that workers × threads ≤ cores.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.connection
import os
import threading
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed

__all__ = ["local_pool", "parallel_map", "executor_for", "exit_with_parent"]


def exit_with_parent() -> None:
    """Make this worker process exit as soon as the process that started it dies (a pool initializer).

    A spawned child holds ``multiprocessing.parent_process().sentinel``: the read end of a pipe whose
    write end only the parent holds (a process handle on Windows), so it becomes ready when the parent
    is gone, however it died (SIGKILL included). A daemon thread waits on it and ends the process; the
    renderer releases the GIL, so the thread runs within milliseconds even mid-render.
    """
    parent = multiprocessing.parent_process()
    if parent is None:  # not a multiprocessing child: nothing to watch
        return

    def watch() -> None:
        multiprocessing.connection.wait([parent.sentinel])
        os._exit(1)  # no clean-up to do: every file is written to a temporary name and renamed

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def local_pool(workers: int) -> ProcessPoolExecutor:
    """A process pool whose workers start fresh ("spawn") and exit when this process dies.

    Forking a process that already runs Dr.Jit's, OpenCV's or numba's thread pools can deadlock the
    child; without :func:`exit_with_parent`, workers of a killed parent would go on rendering.
    """
    return ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                               initializer=exit_with_parent)


def parallel_map(function: Callable, tasks: Sequence[tuple], workers: int = 1,
                 executor: Executor | None = None) -> Iterator:
    """Results of ``function(*task, threads)`` for every task, in completion order.

    With no executor and one worker the tasks run here with every core's threads; with more workers
    on a local spawned pool, cores/workers threads each; on a given executor (e.g. dask's), one thread.
    """
    if int(workers) != workers or workers < 1:
        raise ValueError(f"expected workers to be a positive integer, found {workers!r}")
    cores = os.cpu_count() or 1
    if executor is None and workers == 1:
        for task in tasks:
            yield function(*task, cores)
        return
    threads = max(1, cores // workers) if executor is None else 1
    pool = executor or local_pool(workers)
    try:
        futures = [pool.submit(function, *task, threads) for task in tasks]
        for future in as_completed(futures):
            yield future.result()
    finally:
        if executor is None:
            pool.shutdown()


def executor_for(scheduler: str | None) -> tuple[Executor | None, Callable[[], None]]:
    """A dask executor for ``scheduler`` (and its closer), or None for the local pool."""
    if scheduler is None:
        return None, lambda: None
    from distributed import Client

    client = Client(scheduler)
    return client.get_executor(), client.close
