"""The local process pool that runs closed-loop simulations in parallel: ``cmpc reproduce`` and
sweeps both use :class:`LocalPool`.

A simulation holds the GIL, so parallel runs need processes. Workers start from a
``forkserver`` (no fork of a process that has threads) that has already imported the heavy
modules once, and each worker ends within about a second when the driver process is gone, so a
killed ``cmpc`` leaves no orphans behind.
"""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures import as_completed as _futures_as_completed
from typing import Any

from cmpc.checks import check_int

__all__ = ["LocalPool", "map_in_order", "pool_context", "exit_with_driver", "DEFAULT_PRELOAD"]

DEFAULT_PRELOAD = ("cmpc.sim.loop",)  # numpy, scipy, the controller and the solvers


def pool_context(preload: Sequence[str] = DEFAULT_PRELOAD) -> multiprocessing.context.BaseContext:
    """``forkserver`` where there is one (no fork of a process with threads), else ``spawn``.

    Parameters
    ----------
    preload : sequence of str
        Modules the fork server imports once, so that every worker starts with them loaded.
        The fork server starts with the first pool of the process; later pools share it.
    """
    if "forkserver" in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(list(preload))
        return ctx
    return multiprocessing.get_context("spawn")


def exit_with_driver(driver_pid: int, period: float = 1.0) -> None:
    """Pool-worker initializer: end this worker when the driver process is gone.

    A worker of a killed driver would otherwise wait for work forever (it holds both ends of
    its task queue, so it never sees the queue close).

    Parameters
    ----------
    driver_pid : int
        The process id of the driver (the process that made the pool).
    period : float
        How often to look [s].
    """
    def watch() -> None:
        while True:
            time.sleep(period)
            try:
                os.kill(driver_pid, 0)  # signal 0: only asks whether the process exists
            except ProcessLookupError:
                os._exit(1)
            except PermissionError:  # the pid now belongs to another user's process
                os._exit(1)

    threading.Thread(target=watch, name="cmpc-pool-driver-watch", daemon=True).start()


class LocalPool:
    """Runs in processes on this machine (:class:`concurrent.futures.ProcessPoolExecutor`).

    Workers end within about a second when the driver process is killed. This is also the
    local executor of a sweep (:class:`cmpc.campaigns.sweep.executors.Executor`).

    Parameters
    ----------
    workers : int, optional
        Worker processes (default: the number of cores).
    preload : sequence of str
        Modules the workers' fork server imports once (see :func:`pool_context`).

    Raises
    ------
    ValueError
        If ``workers`` is not an integer >= 1.
    """

    def __init__(self, workers: int | None = None, *, preload: Sequence[str] = DEFAULT_PRELOAD) -> None:
        n = (os.cpu_count() or 1) if workers is None else check_int("LocalPool", "workers", workers, ge=1)
        self.workers = n
        self.description = f"local process pool, {n} worker{'s' if n != 1 else ''}"
        watchdog = {"initializer": exit_with_driver, "initargs": (os.getpid(),)} if os.name == "posix" else {}
        self._pool = ProcessPoolExecutor(max_workers=n, mp_context=pool_context(preload), **watchdog)

    def submit(self, fn: Callable, *args: Any, key: str = "") -> Future:
        """Start ``fn(*args)`` in a worker.

        Parameters
        ----------
        fn : callable
            A module-level function (it is pickled by name).
        *args
            Its arguments (pickled).
        key : str
            A name for the task (used by a Dask cluster; ignored here).

        Returns
        -------
        concurrent.futures.Future
        """
        return self._pool.submit(fn, *args)

    def as_completed(self, futures: Iterable[Future]) -> Iterator[tuple[Future, Any, BaseException | None]]:
        """``(future, value, None)``, or ``(future, None, error)`` if it raised, as each finishes.

        Parameters
        ----------
        futures : iterable of Future
            Futures of :meth:`submit`.
        """
        for fut in _futures_as_completed(list(futures)):
            try:
                yield fut, fut.result(), None
            except Exception as exc:  # noqa: BLE001 - e.g. BrokenProcessPool: a worker died
                yield fut, None, exc

    def close(self, pending: Iterable[Future] = ()) -> None:
        """Release the workers: wait for them, or with ``pending`` futures, stop them now.

        Parameters
        ----------
        pending : iterable of Future
            Futures not finished (stopping early, e.g. on Ctrl-C): their runs are abandoned,
            as a kill would; without this the workers would finish them (and the queued ones)
            before the process can end.
        """
        if not list(pending):
            self._pool.shutdown(wait=True)
            return
        terminate = getattr(self._pool, "terminate_workers", None)  # Python >= 3.14
        if terminate is not None:
            terminate()
            return
        processes = list((getattr(self._pool, "_processes", None) or {}).values())  # no public way before
        self._pool.shutdown(wait=False, cancel_futures=True)
        for proc in processes:
            proc.terminate()


def map_in_order(
    fn: Callable,
    arg_tuples: Sequence[tuple],
    workers: int,
    *,
    preload: Sequence[str] = DEFAULT_PRELOAD,
    key: str = "cmpc-task",
    on_done: Callable[[int, Any], None] | None = None,
) -> list:
    """``[fn(*args) for args in arg_tuples]``, computed in a :class:`LocalPool` of ``workers``.

    Parameters
    ----------
    fn : callable
        A module-level function (it is pickled by name).
    arg_tuples : sequence of tuple
        The arguments of each call.
    workers : int
        Worker processes.
    preload : sequence of str
        Modules the workers' fork server imports once.
    key : str
        Prefix of the tasks' names.
    on_done : callable, optional
        Called with the call's index and its value as each finishes.

    Returns
    -------
    list
        The values, in the order of ``arg_tuples``.

    Raises
    ------
    Exception
        The first error of a call; the calls not finished are stopped.
    """
    values: list = [None] * len(arg_tuples)
    pool = LocalPool(workers, preload=preload)
    futures = {pool.submit(fn, *args, key=f"{key}-{i}"): i for i, args in enumerate(arg_tuples)}
    try:
        for fut, value, error in pool.as_completed(list(futures)):
            if error is not None:
                raise error
            i = futures.pop(fut)
            values[i] = value
            if on_done is not None:
                on_done(i, value)
    except BaseException:
        pool.close(pending=list(futures))
        raise
    pool.close()
    return values
