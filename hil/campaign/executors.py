"""Where a campaign's runs execute: one small interface, interchangeable engines (as python-can's BusABC).

- ``SerialExecutor``: in this process (``--jobs 1``);
- ``PoolExecutor``: a local process pool (``--jobs N``, the default engine);
- ``DaskExecutor``: a Dask distributed cluster (``--scheduler ADDRESS``), any number of machines.

Each yields results as runs finish, in whatever order; a run's result depends on its task alone, so
every engine gives the same rows for the same seeds. ``terminate()`` drops what is still queued or
running (Ctrl-C): the caller keeps what it already received.
"""

from __future__ import annotations

import abc
import multiprocessing
import signal
from typing import Any, Callable, Iterable, Iterator


class SchedulerError(RuntimeError):
    """The Dask scheduler could not be reached (or dask.distributed is not installed)."""


class Executor(abc.ABC):
    workers: int = 1

    @abc.abstractmethod
    def imap_unordered(self, fn: Callable[[Any], Any], tasks: Iterable[Any]) -> Iterator[Any]:
        """Results of ``fn(task)`` for every task, as they finish."""

    def terminate(self) -> None:
        """Stop now: queued tasks are dropped, running ones killed."""

    def close(self) -> None:
        """Release the engine after every result was taken."""

    def describe(self) -> str:
        return type(self).__name__

    def __enter__(self) -> "Executor":
        return self

    def __exit__(self, *exc: Any) -> None:
        if exc[0] is None:
            self.close()
        else:
            self.terminate()


class SerialExecutor(Executor):
    def imap_unordered(self, fn, tasks):
        for t in tasks:
            yield fn(t)

    def describe(self) -> str:
        return "this process"


def _ignore_sigint() -> None:
    # Ctrl-C is the parent's to handle: it keeps the finished rows and terminates the pool.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class PoolExecutor(Executor):
    def __init__(self, jobs: int) -> None:
        if jobs < 1:
            raise ValueError(f"jobs must be >= 1, got {jobs}")
        self.workers = jobs
        self._pool = multiprocessing.get_context("spawn" if _threads_started() else "fork").Pool(
            jobs, initializer=_ignore_sigint)

    def imap_unordered(self, fn, tasks):
        return self._pool.imap_unordered(fn, tasks, chunksize=1)

    def terminate(self) -> None:
        self._pool.terminate()
        self._pool.join()

    def close(self) -> None:
        self._pool.close()
        self._pool.join()

    def describe(self) -> str:
        return f"local process pool, {self.workers} workers"


def _threads_started() -> bool:
    import threading
    return threading.active_count() > 1


class DaskExecutor(Executor):
    """Runs on a ``dask.distributed`` cluster: ``dask scheduler`` on one machine, ``dask worker ADDRESS``
    on each (every worker with this project installed, same version)."""

    def __init__(self, address: str, timeout_s: float = 30.0) -> None:
        try:
            from distributed import Client
        except ImportError:
            raise SchedulerError("--scheduler needs dask.distributed: pip install -e '.[cluster]'") from None
        try:
            self._client = Client(address, timeout=f"{timeout_s}s", set_as_default=False)
        except (OSError, TimeoutError, ValueError, TypeError) as e:
            raise SchedulerError(f"--scheduler {address}: cannot reach a Dask scheduler ({type(e).__name__}: {e})") from None
        self.address = address
        self._futures: list[Any] = []
        self.workers = max(1, sum(w.get("nthreads", 1) for w in self._client.scheduler_info()["workers"].values()))

    def imap_unordered(self, fn, tasks):
        from distributed import as_completed
        self._futures = self._client.map(fn, list(tasks), pure=False)
        for fut in as_completed(self._futures, loop=self._client.loop):
            yield fut.result()

    def terminate(self) -> None:
        if self._futures:
            self._client.cancel(self._futures)
        self._client.close()

    def close(self) -> None:
        self._client.close()

    def describe(self) -> str:
        return f"Dask scheduler {self.address}, {self.workers} worker threads"


def make_executor(jobs: int = 1, scheduler: str | None = None, timeout_s: float = 30.0) -> Executor:
    if scheduler:
        return DaskExecutor(scheduler, timeout_s)
    return PoolExecutor(jobs) if jobs > 1 else SerialExecutor()
