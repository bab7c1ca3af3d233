"""Executors for independent runs: a local process pool or a Dask distributed cluster.

Both expose the same small interface (``submit(fn, arg) -> future``, ``as_completed``,
``map(fn, items) -> list``, ``close()``) so the sweep and the tuner do not care where a
run executes. Functions and arguments must be picklable (top-level functions).

* :class:`PoolExecutor` — ``concurrent.futures.ProcessPoolExecutor`` with the ``spawn``
  start method: a worker never inherits FMU modules, threads or locks from the parent
  (pythonfmu slave modules are imported by name: the same module cannot be imported twice
  under one name). Workers start with the pool, with one BLAS/OpenMP thread
  (:data:`WORKER_ENV`), and import what a run needs right away (:func:`warm_up`). A worker that dies
  (segfault, an abrupt process exit) breaks the pool; :meth:`PoolExecutor.restart` makes a new one
  and the sweep resubmits the runs that were in flight.
* :class:`DaskExecutor` — ``distributed.Client(address)``; ``address="local"`` starts a
  ``LocalCluster`` on 127.0.0.1 (one single-threaded worker process per run slot, no
  dashboard, the same warm-up) and closes it with the executor.
"""
from __future__ import annotations

import concurrent.futures as cf
import os
from multiprocessing.context import SpawnContext, SpawnProcess
from typing import Any, Callable, Iterable

from ..errors import ConfigError

#: set in every worker process unless the user's environment says otherwise: one BLAS /
#: OpenMP thread per worker (a run is single-threaded; with n workers on n cores, extra
#: BLAS threads only compete for them). Dask's nanny sets the same by default
#: (``distributed.nanny.pre-spawn-environ``).
WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


class _WorkerProcess(SpawnProcess):
    """A spawned worker that starts with :data:`WORKER_ENV` (read by numpy's BLAS at import,
    so it must be in the environment before the child starts; the parent's is restored)."""

    def start(self):
        added = {k: v for k, v in WORKER_ENV.items() if k not in os.environ}
        os.environ.update(added)
        try:
            super().start()
        finally:
            for k in added:
                os.environ.pop(k, None)


class _WorkerContext(SpawnContext):
    Process = _WorkerProcess


#: imported by every worker as soon as it starts (see :func:`warm_up`)
WARM_MODULES = ("numpy", "mm_cosim.cosim", "mm_cosim.sweep.runner", "mm_cosim.metrics", "mm_cosim.results",
                "fmpy.fmi2", "pyarrow", "pyarrow.parquet", "exudyn", "pinocchio")


def warm_up() -> None:
    """Worker initializer: import what every run needs (the master, results and metrics
    modules, the FMU host, pyarrow for the results file, Exudyn and Pinocchio for the FMUs'
    blocks; scipy only where a block needs it, e.g. the S3 laws). A fresh worker spends about 2 s of its first run on these imports;
    done at start-up they overlap with the parent's preparation (FMU builds, task list)
    instead of delaying the first run. A module that is not installed is skipped."""
    import importlib

    for m in WARM_MODULES:
        try:
            importlib.import_module(m)
        except Exception:  # noqa: BLE001 - optional modules; a run that needs one reports it
            pass


def _noop() -> None:
    """A task that only makes the pool start a worker."""


class PoolExecutor:
    kind = "pool"

    def __init__(self, workers: int = 1):
        if workers < 1:
            raise ConfigError(f"--workers must be >= 1, got {workers}", element="--workers")
        self.workers = workers
        self._pool = self._new()

    def _new(self, eager: bool = True) -> cf.ProcessPoolExecutor:
        pool = cf.ProcessPoolExecutor(max_workers=self.workers, mp_context=_WorkerContext(),
                                      initializer=warm_up)
        if eager:  # start every worker now: its warm-up overlaps the parent's work
            for _ in range(self.workers):
                pool.submit(_noop)
        return pool

    def submit(self, fn: Callable, arg: Any):
        return self._pool.submit(fn, arg)

    @staticmethod
    def as_completed(futures: Iterable):
        return cf.as_completed(list(futures))

    @staticmethod
    def result(fut):
        return fut.result()

    @staticmethod
    def is_crash(exc: BaseException) -> bool:
        return isinstance(exc, cf.process.BrokenProcessPool)

    def restart(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)
        self._pool = self._new()

    def abort(self, futures: Iterable) -> None:
        """Ctrl-C: drop queued runs and stop the running ones (their folders get no
        row.json, so ``--resume`` redoes them). Leaves a fresh pool behind."""
        procs = list((getattr(self._pool, "_processes", None) or {}).values())
        self._pool.shutdown(wait=False, cancel_futures=True)
        for p in procs:  # the pool has no public way to stop a running call
            if p.is_alive():
                p.terminate()
        for p in procs:
            p.join(timeout=10)
        self._pool = self._new(eager=False)

    def map(self, fn: Callable, items: Iterable) -> list:
        return list(self._pool.map(fn, list(items)))

    def describe(self) -> dict:
        return {"kind": self.kind, "workers": self.workers, "start_method": "spawn",
                "worker_env": {k: os.environ.get(k, v) for k, v in WORKER_ENV.items()}}

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


#: Dask settings of the LocalCluster we start (a remote cluster keeps its own): a run holds
#: the GIL in the worker's task thread for its whole length, so the worker's periodic
#: Python work competes with it for the core and the GIL. The statistical profiler samples
#: the task thread's stack every 10 ms, the event-loop tick runs every 20 ms and the memory
#: monitor every 100 ms (worker and nanny); none of it is needed for a few long tasks.
LOCAL_DASK_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "500ms",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.admin.system-monitor.interval": "2s",
}


class DaskExecutor:
    kind = "dask"

    def __init__(self, address: str, workers: int = 1):
        try:
            from distributed import Client, LocalCluster
        except ImportError as e:  # pragma: no cover - depends on the install
            raise ConfigError("Dask is not installed: pip install 'mm-cosim[dask]'", element="--scheduler") from e
        self.address = address
        self._cluster = None
        if address == "local":
            if workers < 1:
                raise ConfigError(f"--workers must be >= 1, got {workers}", element="--workers")
            # one single-threaded process per slot: FMUs and Exudyn are not thread-safe.
            # Everything listens on 127.0.0.1; the scheduler's HTTP server on a free port
            # (None would still try 8787 and warn when another cluster holds it).
            import dask

            with dask.config.set(LOCAL_DASK_CONFIG):  # copied by each nanny for its worker
                self._cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                             host="127.0.0.1", dashboard_address="127.0.0.1:0",
                                             silence_logs=40)
            self._client = Client(self._cluster)
            from distributed import fire_and_forget

            for addr in self._client.scheduler_info().get("workers", {}):  # the pool's warm-up, as a task
                fire_and_forget(self._client.submit(warm_up, pure=False, workers=[addr],
                                                    allow_other_workers=False))
        else:
            try:
                self._client = Client(address, timeout=10)
            except (OSError, TimeoutError) as e:
                raise ConfigError(f"cannot reach the Dask scheduler at {address}: {e}",
                                  element="--scheduler") from e
        self.workers = len(self._client.scheduler_info().get("workers", {})) or workers

    def submit(self, fn: Callable, arg: Any):
        # pure=False: two runs with equal arguments (e.g. a retry) are both executed
        return self._client.submit(fn, arg, pure=False)

    @staticmethod
    def as_completed(futures: Iterable):
        from distributed import as_completed

        return as_completed(list(futures))

    @staticmethod
    def result(fut):
        return fut.result()

    @staticmethod
    def is_crash(exc: BaseException) -> bool:
        from distributed import KilledWorker

        return isinstance(exc, KilledWorker)

    def restart(self) -> None:
        """Nothing to do: the scheduler replaces dead workers itself."""

    def abort(self, futures: Iterable) -> None:
        self._client.cancel(list(futures), force=True)

    def map(self, fn: Callable, items: Iterable) -> list:
        futs = self._client.map(fn, list(items), pure=False)
        return self._client.gather(futs)

    def describe(self) -> dict:
        return {"kind": self.kind, "scheduler": self.address, "workers": self.workers}

    def close(self) -> None:
        self._client.close()
        if self._cluster is not None:
            self._cluster.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def make_executor(workers: int = 1, scheduler: str | None = None):
    """``scheduler`` None: process pool of ``workers``; "local": LocalCluster of ``workers``;
    anything else: the address of a running Dask scheduler."""
    if scheduler:
        return DaskExecutor(scheduler, workers)
    return PoolExecutor(workers)
