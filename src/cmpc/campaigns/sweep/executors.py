"""Where the trials of a sweep run: a local process pool or a Dask cluster, behind one protocol.

:class:`LocalPool` is the process pool that ``cmpc reproduce`` uses too
(:mod:`cmpc.campaigns.pool`); :class:`DaskCluster` connects to a ``distributed`` scheduler
(``dask[distributed]`` is imported only then).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable, Iterator
from typing import Any, Protocol

from cmpc.campaigns.pool import LocalPool

__all__ = ["Executor", "LocalPool", "DaskCluster"]



class Executor(Protocol):
    """What runs the trials: a local process pool or a Dask cluster, used the same way.

    Attributes
    ----------
    workers : int
        Parallel trials it can run (for display).
    description : str
        What it is, for the summary (``"local process pool, 2 workers"``).
    """

    workers: int
    description: str

    def submit(self, fn: Callable, *args: Any, key: str) -> Any:
        """Start ``fn(*args)``; return a future (``.result()`` gives the value or raises).

        Parameters
        ----------
        fn : callable
            A module-level function (it is pickled by name).
        *args
            Its arguments.
        key : str
            A name for the task, unique in the sweep (Dask shows it and keys results by it).
        """

    def as_completed(self, futures: Iterable[Any]) -> Iterator[tuple[Any, Any, BaseException | None]]:
        """``(future, value, None)``, or ``(future, None, error)`` if it failed, as each finishes.

        Parameters
        ----------
        futures : iterable
            Futures of :meth:`submit`.
        """

    def close(self, pending: Iterable[Any] = ()) -> None:
        """Release the workers; ``pending`` futures are cancelled.

        Parameters
        ----------
        pending : iterable
            Futures not finished (stopping early).
        """


# A scheduler address: an optional scheme (tcp, tls, ws, wss, ucx), a host and a port.
_ADDRESS = re.compile(r"^((tcp|tls|ws|wss|ucx)://)?(\[[0-9a-fA-F:.]+\]|[^:/\s\[\]]+):[0-9]{1,5}$")


class DaskCluster:
    """Trials on a Dask distributed cluster (``distributed.Client(address)``).

    The workers need cmpc installed (the same version). One thread per worker process is the
    right set-up (``dask worker ADDRESS --nthreads 1 --nworkers N``): a trial holds the GIL.
    """

    def __init__(self, address: str, timeout: float = 30.0) -> None:
        try:
            from distributed import Client
        except ImportError as err:
            raise ImportError("a Dask scheduler needs dask[distributed] (pip install 'cmpc[sweep]')") from err
        if not _ADDRESS.match(address):  # a Client made of a bad address takes 60 s to give up when collected
            raise ConnectionError(f"cannot connect to the Dask scheduler at {address!r}: an address is "
                                  f"[scheme://]host:port, e.g. tcp://10.0.0.5:8786")
        try:
            self._client = Client(address, set_as_default=False, timeout=timeout)
        except Exception as err:  # noqa: BLE001 - OSError, TimeoutError, ValueError for a bad address, ...
            raise ConnectionError(f"cannot connect to the Dask scheduler at {address}: {err}") from None
        self.workers = max(1, sum(self._client.nthreads().values()))
        self.description = f"Dask cluster at {address}, {self.workers} worker thread{'s' if self.workers != 1 else ''}"

    def submit(self, fn: Callable, *args: Any, key: str) -> Any:
        """Start ``fn(*args)`` on the cluster as the task ``key`` (see :meth:`Executor.submit`).

        Parameters
        ----------
        fn : callable
            A module-level function.
        *args
            Its arguments.
        key : str
            The task's name.
        """
        return self._client.submit(fn, *args, key=key, pure=False)

    def as_completed(self, futures: Iterable[Any]) -> Iterator[tuple[Any, Any, BaseException | None]]:
        """``(future, value, None)``, or ``(future, None, error)``, as each task finishes.

        Parameters
        ----------
        futures : iterable
            Futures of :meth:`submit`.
        """
        from distributed import as_completed

        # Results are fetched in the background as tasks finish (with_results), not one
        # round trip per result; the loop is this client's (there is no default client).
        done = as_completed(list(futures), loop=self._client.loop, with_results=True, raise_errors=False)
        for fut, value in done:
            failed = fut.status == "error"  # value: (type, exception, traceback)
            # The value is here: let the scheduler forget the task. Held to the end of the sweep,
            # a finished task whose worker dies is run again (the scheduler recomputes lost
            # results that a client still wants), taking a worker for a row already written.
            fut.release()
            if failed:
                yield fut, None, value[1]
            elif isinstance(value, BaseException):  # cancelled
                yield fut, None, value
            else:
                yield fut, value, None

    def close(self, pending: Iterable[Any] = ()) -> None:
        """Cancel the ``pending`` tasks and disconnect from the scheduler.

        Parameters
        ----------
        pending : iterable
            Futures not finished (stopping early).
        """
        pending = list(pending)
        try:
            if pending:
                self._client.cancel(pending)
        finally:
            self._client.close()


