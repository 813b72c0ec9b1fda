"""Where runs execute: inline in this process, a local process pool, or a Dask cluster.

Each executor takes calls (``submit(fn, *args) -> Future``, as :class:`concurrent.futures.Executor`
does) and says how many to keep in flight (``capacity``); the runner knows nothing else of it. Pools
and clusters start on first use, so a reproduction whose runs are all recorded starts none. On Dask
every worker must see the dataset, the feature store and the tracking server at the same paths.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from typing import Any, Protocol

from benchmark.memory import allocator_for_new_processes
from benchmark.settings import BenchOptions
from clue_ai.workers import die_with_parent


class RunExecutor(Protocol):
    @property
    def capacity(self) -> int:
        """How many calls to keep in flight."""
        ...

    def submit(self, fn: Callable[..., Any], /, *args: Any) -> Future: ...

    def close(self) -> None: ...


class InlineExecutor:
    """Runs each call at once, in this process (``--workers 1``): a debugger and a traceback see the run itself.

    The future it returns is already done; an exception is kept in it, as a pool would, so that one
    failing run does not lose the others.
    """

    capacity = 1

    def submit(self, fn: Callable[..., Any], /, *args: Any) -> Future:
        future: Future = Future()
        try:
            future.set_result(fn(*args))
        except Exception as error:
            future.set_exception(error)
        return future

    def close(self) -> None:
        """Nothing to stop."""


class LocalProcessPool:
    """``workers`` spawned processes on this machine (torch and forked OpenMP pools do not mix), started with the
    allocator settings runs execute with (:mod:`benchmark.memory`), whether or not the driver was."""

    def __init__(self, workers: int):
        self.capacity = workers
        self._pool: ProcessPoolExecutor | None = None

    def submit(self, fn: Callable[..., Any], /, *args: Any) -> Future:
        with allocator_for_new_processes():  # a spawn-context pool starts its workers within submit
            if self._pool is None:
                self._pool = ProcessPoolExecutor(
                    max_workers=self.capacity,
                    mp_context=multiprocessing.get_context("spawn"),
                    initializer=die_with_parent,  # a driver killed outright takes its workers with it
                )
            return self._pool.submit(fn, *args)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None


class DaskExecutor:
    """A Dask cluster: the one at ``scheduler``, or a ``LocalCluster`` of ``workers`` single-threaded processes."""

    def __init__(self, workers: int, scheduler: str | None = None):
        self.workers = workers
        self.scheduler = scheduler
        self._client: Any = None
        self._executor: Executor | None = None
        self._closers: list[Callable[[], None]] = []

    @property
    def capacity(self) -> int:
        """The workers, or the cluster's threads once it is started and has more."""
        if self._client is None:
            return self.workers
        return max(self.workers, sum(self._client.nthreads().values()))

    def submit(self, fn: Callable[..., Any], /, *args: Any) -> Future:
        if self._executor is None:
            self._executor = self._start()
        return self._executor.submit(fn, *args)

    def _start(self) -> Executor:
        from dask.distributed import Client, LocalCluster

        if self.scheduler:
            client = Client(self.scheduler)
        else:
            cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True, dashboard_address=None)
            self._closers.append(cluster.close)
            client = Client(cluster)
        self._closers.insert(0, client.close)
        self._client = client
        return client.get_executor(pure=False, retries=0)

    def close(self) -> None:
        for close in self._closers:
            close()
        self._closers.clear()
        self._client = self._executor = None


def run_executor(options: BenchOptions) -> RunExecutor:
    """The executor ``--executor`` and ``--workers`` ask for."""
    if options.executor == "dask":
        return DaskExecutor(options.workers, options.scheduler)
    if options.workers > 1:
        return LocalProcessPool(options.workers)
    return InlineExecutor()


__all__ = ["DaskExecutor", "InlineExecutor", "LocalProcessPool", "RunExecutor", "run_executor"]
