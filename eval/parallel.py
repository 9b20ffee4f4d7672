"""Running independent tasks: in this process, on a local process pool, or on a dask cluster.

Every task function takes its thread budget as its last argument and sets
its libraries' thread counts from it, so that workers × threads ≤ cores.
"""

from __future__ import annotations

import atexit
import contextlib
import multiprocessing
import multiprocessing.connection
import os
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed

__all__ = [
    "KILL_GRACE_S",
    "configure_threads",
    "discard_idle",
    "executor_for",
    "exit_with_parent",
    "in_supervised_worker",
    "local_pool",
    "parallel_map",
    "plugin_call",
    "supervised_map",
]

#: Seconds past its own time limit a plugin call may run before its supervised worker is killed.
KILL_GRACE_S = 2.0
_NAME_BYTES = 512


def configure_threads(threads: int) -> None:
    """Thread counts of every library a worker uses: Dr.Jit, OpenCV, numba and BLAS (threadpoolctl).

    Every task function calls it with its thread budget (:func:`parallel_map`'s last argument). Idle
    OpenBLAS threads spin: two workers with two BLAS threads each on two cores would throttle each other.
    """
    import cv2
    import drjit as dr
    import numba
    from threadpoolctl import threadpool_limits

    dr.set_thread_count(int(threads))
    cv2.setNumThreads(int(threads))
    numba.set_num_threads(min(int(threads), numba.config.NUMBA_NUM_THREADS))
    threadpool_limits(limits=int(threads))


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
    return ProcessPoolExecutor(
        max_workers=workers, mp_context=multiprocessing.get_context("spawn"), initializer=exit_with_parent
    )


def parallel_map(
    function: Callable, tasks: Sequence[tuple], workers: int = 1, executor: Executor | None = None
) -> Iterator:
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


# --- supervised workers: a user's plugin runs in a child process, which may die or hang ---------

#: In a supervised worker: the shared (name, start, limit) of the plugin call in progress.
_CALL_STATE: tuple | None = None


def in_supervised_worker() -> bool:
    """Whether this process is a supervised worker (see :func:`supervised_map`)."""
    return _CALL_STATE is not None


@contextlib.contextmanager
def plugin_call(name: str, timeout_s: float | None) -> Iterator[None]:
    """Note, for the supervising process, that plugin ``name`` is being called with a limit of
    ``timeout_s`` seconds (None: no limit); a no-op outside a supervised worker."""
    state = _CALL_STATE
    if state is None:
        yield
        return
    name_buffer, started, limit = state
    name_buffer.value = name.encode("utf-8", "replace")[: _NAME_BYTES - 1]
    limit.value = float(timeout_s or 0.0)
    started.value = time.monotonic()  # CLOCK_MONOTONIC: one clock for every process of the machine
    try:
        yield
    finally:
        started.value = 0.0


def _serve(connection, function: Callable, name_buffer, started, limit) -> None:
    """A supervised worker's loop: run ``function(*task, threads)`` for each task received."""
    global _CALL_STATE
    exit_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the supervisor's to handle
    _CALL_STATE = (name_buffer, started, limit)
    while True:
        try:
            message = connection.recv()
        except (EOFError, OSError):
            return
        if message is None:
            return
        task, threads, environment, cwd, path = message
        for key in set(os.environ) - set(environment):
            del os.environ[key]
        os.environ.update(environment)
        sys.path[:] = path
        try:
            os.chdir(cwd)
        except OSError:
            pass
        try:
            outcome = ("ok", function(*task, threads))
        except BaseException as error:
            outcome = ("raised", f"{type(error).__name__}: {error}")
        _restore_sigterm()
        connection.send(outcome)


def _restore_sigterm() -> None:
    """SIGTERM's default action again, should a plugin have installed a handler (pycolmap's glog prints a
    stack trace on it): a worker told to end must end quietly."""
    try:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
    except (ValueError, OSError):  # not the main thread of the process
        pass


def _exit_text(code: int | None) -> str:
    if code is not None and code < 0:
        try:
            return f"killed by signal {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit status {code}"


class _Worker:
    """One supervised child process (spawned) and what it is calling."""

    def __init__(self, function: Callable):
        context = multiprocessing.get_context("spawn")
        self.name = context.RawArray("c", _NAME_BYTES)
        self.started = context.RawValue("d", 0.0)
        self.limit = context.RawValue("d", 0.0)
        self.connection, child = context.Pipe()
        self.process = context.Process(
            target=_serve,
            args=(child, function, self.name, self.started, self.limit),
            name="checkerpose-plugin-worker",
            daemon=True,
        )
        self.process.start()
        child.close()

    def send(self, task: tuple, threads: int) -> None:
        self.started.value = 0.0
        self.connection.send((task, threads, dict(os.environ), os.getcwd(), list(sys.path)))

    def calling(self) -> str | None:
        """The plugin being called, or None between plugin calls."""
        return self.name.value.decode("utf-8", "replace") if self.started.value > 0 else None

    def outcome(self, grace_s: float) -> tuple | None:
        """None while the task runs; else ("ok", value), or ("died", plugin or None, why)."""
        if self.connection.poll():
            try:
                result = self.connection.recv()
            except (EOFError, OSError):
                result = None
            if result is not None:
                return result if result[0] == "ok" else ("died", self.calling(), f"raised {result[1]}")
        if self.process.is_alive():
            started, limit = self.started.value, self.limit.value
            if started > 0 and limit > 0 and time.monotonic() - started > limit + grace_s:
                plugin = self.calling()
                self.kill()
                return (
                    "died",
                    plugin,
                    f"did not return within {limit:g} s (its worker process was killed {grace_s:g} s later)",
                )
            return None
        self.process.join()
        return ("died", self.calling(), f"ended its worker process ({_exit_text(self.process.exitcode)})")

    def kill(self) -> None:
        if self.process.is_alive():
            self.process.kill()
        self.process.join()
        self.connection.close()


#: Idle supervised workers kept for the next :func:`supervised_map` of the same function.
_IDLE: dict[Callable, list[_Worker]] = {}


def _take(function: Callable, count: int) -> list[_Worker]:
    idle = [w for w in _IDLE.pop(function, []) if w.process.is_alive()]
    workers = idle[:count] + [_Worker(function) for _ in range(count - len(idle[:count]))]
    for surplus in idle[count:]:
        surplus.kill()
    return workers


#: Seconds an idle worker has, at exit, to return after it is asked to before it is killed.
SHUTDOWN_GRACE_S = 5.0


def _shut_down_idle() -> None:
    """At exit, before multiprocessing terminates its daemonic children (SIGTERM, which a plugin's signal
    handler may report as a crash): ask every idle worker to return (``None``), wait for it, then kill
    any still running."""
    workers = [worker for kept in _IDLE.values() for worker in kept]
    _IDLE.clear()
    for worker in workers:
        try:
            worker.connection.send(None)
        except (OSError, ValueError):
            pass
    deadline = time.monotonic() + SHUTDOWN_GRACE_S
    for worker in workers:
        worker.process.join(max(0.0, deadline - time.monotonic()))
        worker.kill()


atexit.register(_shut_down_idle)  # after multiprocessing's own exit handler was registered: it runs first


def discard_idle(function: Callable) -> None:
    """End the idle supervised workers kept for ``function`` (:func:`supervised_map`), so that the next call
    starts fresh ones: a worker keeps the user modules it imported, and a module whose file has changed since
    (a pipeline edited between two ``generate`` calls of one process) must be imported again."""
    for worker in _IDLE.pop(function, []):
        worker.kill()


def supervised_map(
    function: Callable,
    tasks: Sequence[tuple],
    workers: int,
    on_death: Callable[[tuple, str | None, str], tuple],
    grace_s: float = KILL_GRACE_S,
) -> Iterator:
    """Results of ``function(*task, threads)`` for every task, each run in a supervised child process.

    A task whose process dies (``os._exit``, a segfault), raises past ``function``, or overruns the
    limit of the plugin call it is in (see :func:`plugin_call`) by ``grace_s`` seconds (the process is
    killed) is handed to ``on_death(task, plugin, why)`` — ``plugin`` the plugin being called, or None
    — which returns ``("result", value)`` (yielded) or ``("task", new_task)`` (run instead, first); the
    dead worker is replaced. Workers start fresh ("spawn", a few seconds), exit with this process, and
    are kept for the next call. Results come in completion order.
    """
    if int(workers) != workers or workers < 1:
        raise ValueError(f"expected workers to be a positive integer, found {workers!r}")
    if not tasks:
        return
    threads = max(1, (os.cpu_count() or 1) // workers)
    pool = _take(function, min(workers, len(tasks)))
    pending = deque(tasks)
    busy: dict[_Worker, tuple] = {}
    try:
        while pending or busy:
            for worker in pool:
                if worker not in busy and pending:
                    task = pending.popleft()
                    busy[worker] = task
                    try:
                        worker.send(task, threads)
                    except (OSError, ValueError):  # it died between tasks: its outcome says how
                        pass
            multiprocessing.connection.wait(
                [w.connection for w in busy] + [w.process.sentinel for w in busy], timeout=0.2
            )
            for worker, task in list(busy.items()):
                outcome = worker.outcome(grace_s)
                if outcome is None:
                    continue
                del busy[worker]
                if outcome[0] == "ok":
                    yield outcome[1]
                    continue
                worker.kill()
                pool[pool.index(worker)] = _Worker(function)
                kind, value = on_death(task, outcome[1], outcome[2])
                if kind == "task":
                    pending.appendleft(value)
                else:
                    yield value
    except BaseException:  # Ctrl-C, or the caller stopped early: no worker is left running a task
        for worker in busy:
            worker.kill()
        pool = [w for w in pool if w not in busy]
        raise
    finally:
        _IDLE.setdefault(function, []).extend(w for w in pool if w.process.is_alive())
