"""Executors for independent runs: a local process pool or a Dask distributed cluster.

Both expose the same small interface (``submit(fn, arg) -> future``, ``as_completed``,
``map(fn, items) -> list``, ``close()``) so the sweep and the tuner do not care where a
run executes. Functions and arguments must be picklable (top-level functions).

* :class:`PoolExecutor` — ``concurrent.futures.ProcessPoolExecutor`` whose workers are
  forked by ``multiprocessing``'s fork server (``start_method="forkserver"``, the default):
  the server is a fresh interpreter, started with the pool, that imports what every run
  needs once (:mod:`mm_cosim.sweep.preload`) and then forks one worker per slot, so a
  worker's start-up is a fork instead of ~0.5 s of imports, and it never inherits the
  parent's FMU modules, threads or locks. ``start_method="spawn"`` starts each worker as a
  fresh interpreter that imports the same modules itself (:func:`warm_up`). Workers get one
  BLAS/OpenMP thread (:data:`WORKER_ENV`). A worker that dies (segfault, an abrupt process
  exit) breaks the pool; :meth:`PoolExecutor.restart` makes a new one and the sweep
  resubmits the runs that were in flight.
* :class:`DaskExecutor` — ``distributed.Client(address)``; ``address="local"`` starts a
  ``LocalCluster`` on 127.0.0.1 (one single-threaded worker process per run slot, no
  dashboard), its workers forked by the same fork server (with ``distributed`` preloaded
  too), and closes it with the executor.

The fork server is one per process (``multiprocessing``'s): the first executor that starts
it decides what it preloads; a later executor reuses it (its workers import what is
missing in :func:`warm_up`).
"""
from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import os
import threading
import weakref
from contextlib import contextmanager
from multiprocessing.context import SpawnContext, SpawnProcess
from typing import Any, Callable, Iterable

from ..errors import ConfigError

#: set in every worker process unless the user's environment says otherwise: one BLAS /
#: OpenMP thread per worker (a run is single-threaded; with n workers on n cores, extra
#: BLAS threads only compete for them). Dask's nanny sets the same by default
#: (``distributed.nanny.pre-spawn-environ``).
WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}

#: added to :data:`WORKER_ENV` for the fork server: pyarrow's bundled jemalloc starts a
#: background purging thread when pyarrow is imported (even though its default pool is
#: mimalloc); a process with a second thread must not fork (the child inherits its locks in
#: whatever state they were). jemalloc reads ``JE_ARROW_MALLOC_CONF`` at its start.
FORKSERVER_ENV = {"JE_ARROW_MALLOC_CONF": "background_thread:false"}

START_METHODS = ("forkserver", "spawn")


@contextmanager
def _environ(extra: dict[str, str]):
    """``extra`` in ``os.environ`` (where the user has not set it) for a child started now
    (read by numpy's BLAS and jemalloc at their start, so it must be in the environment
    before the child starts); the parent's environment is restored."""
    added = {k: v for k, v in extra.items() if k not in os.environ}
    os.environ.update(added)
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


class _WorkerProcess(SpawnProcess):
    """A spawned worker that starts with :data:`WORKER_ENV`."""

    def start(self):
        with _environ(WORKER_ENV):
            super().start()


class _WorkerContext(SpawnContext):
    Process = _WorkerProcess


#: imported by every worker (by the fork server before it forks, or by a spawned worker as
#: soon as it starts, see :func:`warm_up`)
WARM_MODULES = ("numpy", "mm_cosim.cosim", "mm_cosim.sweep.runner", "mm_cosim.metrics", "mm_cosim.results",
                "fmpy.fmi2", "pyarrow", "pyarrow.parquet",
                # Exudyn through the plants' own import (exudynCPPfast unless EXUDYN_MODULE says
                # otherwise): a plain "import exudyn" here would put every forked worker's plants
                # on exudynCPP, and a sweep's rows would differ from `mm-cosim run`'s in the last bits
                "plant_models.exudyn_loaded", "pinocchio",
                # what the FMUs' Python side imports at a worker's first run (pythonfmu, the
                # mm_cosim slave and block packages, the plant models)
                "mm_cosim.cosim.fmu_unit", "mm_cosim.fmi.slave", "pythonfmu.fmi2slave",
                "mm_cosim.control", "mm_cosim.kinematics", "mm_cosim.dynamics", "plant_models",
                # and the master at every run (not the scenario-specific blocks and plants)
                "mm_cosim.cosim.recorder", "mm_cosim.cosim.factory", "mm_cosim.cosim.interrupt",
                "mm_cosim.cosim.tempdirs", "mm_cosim.cosim.native", "mm_cosim.kinematics.native", "numpy.random")


def warm_up() -> None:
    """Worker initializer: import what every run needs (the master, results and metrics
    modules, the FMU host, pyarrow for the results file, Exudyn and Pinocchio for the FMUs'
    blocks; scipy only where a block needs it, e.g. the S3 laws). A fresh interpreter spends
    ~0.5 s CPU on these imports; done at start-up they overlap with the parent's
    preparation instead of delaying the first run. In a worker forked by the fork server
    they are already imported (nothing to do). A module that is not installed, or fails
    to import, is skipped: a run that needs it reports the error."""
    import importlib

    for m in WARM_MODULES:
        try:
            importlib.import_module(m)
        except Exception:  # noqa: BLE001 - optional modules; a run that needs one reports it
            pass


def _start_forkserver(preload: list[str]) -> multiprocessing.context.BaseContext:
    """The ``forkserver`` context, its server started now (if not running yet) with
    ``preload`` and :data:`WORKER_ENV` + :data:`FORKSERVER_ENV`. Returns at once: the
    server imports ``preload`` while this process goes on; the first worker's start waits
    for it."""
    from multiprocessing import forkserver

    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(preload)  # no effect when the server already runs
    with _environ({**WORKER_ENV, **FORKSERVER_ENV}):
        forkserver.ensure_running()
    return ctx


#: what the fork server preloads for a process pool, and for a Dask LocalCluster
#: (``distributed`` first, so that the preload's thread check covers its import too)
POOL_PRELOAD = ["mm_cosim.sweep.preload"]
DASK_PRELOAD = ["distributed", "distributed.nanny", "mm_cosim.sweep.preload"]


def prestart(scheduler: str | None = None, start_method: str = "forkserver") -> None:
    """Start the fork server of the executor that :func:`make_executor` (same ``scheduler``)
    will make, now: a command calls this first, so the server's imports (~0.5 s CPU, ~1 s
    with ``distributed``) run while the command loads its spec and prepares the sweep,
    instead of after. Nothing for spawned workers or a remote cluster; nothing when the
    server already runs. The executor made later uses this server."""
    if start_method != "forkserver" or scheduler not in (None, "local"):
        return
    _start_forkserver(DASK_PRELOAD if scheduler == "local" else POOL_PRELOAD)


def _worker_environ() -> dict[str, str]:
    """The environment a worker started now should have: this process's, with
    :data:`WORKER_ENV` where it is not set (what a spawned worker gets)."""
    return {**WORKER_ENV, **os.environ}


def forked_warm_up(env: dict[str, str]) -> None:
    """Initializer of a forked pool worker: the parent's environment of when the pool was
    made (the fork server's is that of when *it* started, possibly sweeps ago; runs read
    e.g. ``MM_COSIM_*`` limits at run time), keeping :data:`FORKSERVER_ENV`, then
    :func:`warm_up` (nothing left to import when the server preloaded it)."""
    for k in [k for k in os.environ if k not in env and k not in FORKSERVER_ENV]:
        del os.environ[k]
    os.environ.update(env)
    warm_up()


def _noop() -> None:
    """A task that only makes the pool start a worker."""


class PoolExecutor:
    """Local process pool of ``workers`` processes (see the module docstring for
    ``start_method``)."""

    kind = "pool"

    def __init__(self, workers: int = 1, start_method: str = "forkserver"):
        if workers < 1:
            raise ConfigError(f"--workers must be >= 1, got {workers}", element="--workers")
        if start_method not in START_METHODS:
            raise ConfigError(f"start method must be one of {', '.join(START_METHODS)}, got {start_method!r}",
                              element="start_method")
        self.workers = workers
        self.start_method = start_method
        self._starting: threading.Thread | None = None
        self._pool = self._new()

    def _context(self):
        if self.start_method == "forkserver":
            return _start_forkserver(POOL_PRELOAD)
        return _WorkerContext()

    def _new(self, eager: bool = True) -> cf.ProcessPoolExecutor:
        if self.start_method == "forkserver":
            init, args = forked_warm_up, (_worker_environ(),)
        else:
            init, args = warm_up, ()
        pool = cf.ProcessPoolExecutor(max_workers=self.workers, mp_context=self._context(), initializer=init,
                                      initargs=args)
        if eager:
            # start every worker now, from a thread: starting one waits until the fork
            # server has imported its preload (or a spawned worker is running), which
            # overlaps with the parent's preparation instead of blocking it
            def start():
                for _ in range(self.workers):
                    pool.submit(_noop)

            self._starting = threading.Thread(target=start, name="mm-cosim-pool-start", daemon=True)
            self._starting.start()
        return pool

    def _started(self) -> None:
        if self._starting is not None:
            self._starting.join()
            self._starting = None

    def submit(self, fn: Callable, arg: Any):
        self._started()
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
        self._started()
        self._pool.shutdown(wait=False, cancel_futures=True)
        self._pool = self._new()

    def abort(self, futures: Iterable) -> None:
        """Ctrl-C: drop queued runs and stop the running ones (their folders get no
        row.json, so ``--resume`` redoes them). Leaves a fresh pool behind."""
        self._started()
        procs = list((getattr(self._pool, "_processes", None) or {}).values())
        self._pool.shutdown(wait=False, cancel_futures=True)
        for p in procs:  # the pool has no public way to stop a running call
            if p.is_alive():
                p.terminate()
        for p in procs:
            p.join(timeout=10)
        self._pool = self._new(eager=False)

    def map(self, fn: Callable, items: Iterable) -> list:
        self._started()
        return list(self._pool.map(fn, list(items)))

    def describe(self) -> dict:
        return {"kind": self.kind, "workers": self.workers, "start_method": self.start_method,
                "worker_env": {k: os.environ.get(k, v) for k, v in WORKER_ENV.items()}}

    def close(self) -> None:
        self._started()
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
    """``address="local"``: a LocalCluster of ``workers`` single-threaded processes, started
    in the background (the parent prepares the sweep meanwhile; the first :meth:`submit`
    waits for it), its workers forked by the fork server (``start_method="forkserver"``,
    with ``distributed`` preloaded too) or spawned (``"spawn"``, Dask's default, then
    warmed up by a task). Anything else: the address of a running scheduler."""

    kind = "dask"

    def __init__(self, address: str, workers: int = 1, start_method: str = "forkserver"):
        if address == "local":
            if workers < 1:
                raise ConfigError(f"--workers must be >= 1, got {workers}", element="--workers")
            if start_method not in START_METHODS:
                raise ConfigError(f"start method must be one of {', '.join(START_METHODS)}, got {start_method!r}",
                                  element="start_method")
            if start_method == "forkserver":
                # first, so the server imports while this process imports distributed; distributed
                # before our preload, so that preload.THREADS and PRELOADED cover its import too
                _start_forkserver(DASK_PRELOAD)
        try:
            import dask
            from distributed import Client, LocalCluster
        except ImportError as e:  # pragma: no cover - depends on the install
            raise ConfigError("Dask is not installed: pip install 'mm-cosim[dask]'", element="--scheduler") from e
        self.address = address
        self.start_method = start_method if address == "local" else None
        self._cluster = None
        self._client = None
        self._starting: threading.Thread | None = None
        self._start_error: BaseException | None = None
        self._client_up = threading.Event()  # set once the client can take runs (or the start failed)
        self._submitted: weakref.WeakSet = weakref.WeakSet()  # runs submitted while the workers start
        self._lock = threading.Lock()
        if address == "local":
            self.workers = workers
            config = {**LOCAL_DASK_CONFIG, "distributed.worker.multiprocessing-method": start_method}
            if start_method == "forkserver":
                # the nanny sets these in each worker: this process's environment now, which a
                # fork server started earlier does not have (see forked_warm_up)
                env = dict(dask.config.get("distributed.nanny.environ", None) or {})
                config["distributed.nanny.environ"] = {**_worker_environ(), **env}
            if start_method == "forkserver":
                # Dask's own forkserver set-up (distributed.utils.get_mp_context) would import
                # pandas, lz4, ... here in the parent (~0.5 s) only to preload them in a server
                # that already runs with our list; its flag says it is done
                import distributed.utils as du

                if hasattr(du, "_forkserver_preload_set"):
                    du._forkserver_preload_set = True

            def start() -> None:
                try:
                    # one single-threaded process per slot: FMUs and Exudyn are not thread-safe.
                    # Everything listens on 127.0.0.1; the scheduler's HTTP server on a free port
                    # (None would still try 8787 and warn when another cluster holds it).
                    with dask.config.set(config):  # read by each nanny for its worker, while they start
                        self._cluster = LocalCluster(n_workers=0 if early else workers, threads_per_worker=1,
                                                     processes=True, host="127.0.0.1",
                                                     dashboard_address="127.0.0.1:0", silence_logs=40)
                        self._client = Client(self._cluster)
                        if early:
                            # the client is up before the workers: runs submitted now wait at the
                            # scheduler and go to each worker as soon as it registers, instead of
                            # after every worker, the cluster and then the client were up
                            self._client_up.set()
                            cl = self._cluster
                            while len(cl.worker_spec) < workers:  # what scale() adds ...
                                cl.worker_spec.update(cl.new_worker_spec())
                            cl.sync(cl._correct_state)  # ... and how LocalCluster(n) starts them (raises)
                    if start_method == "spawn":
                        from distributed import fire_and_forget

                        for addr in self._client.scheduler_info().get("workers", {}):  # the pool's warm-up
                            fire_and_forget(self._client.submit(warm_up, pure=False, workers=[addr],
                                                                allow_other_workers=False))
                except BaseException as e:  # noqa: BLE001 - raised by the first call that needs the cluster
                    with self._lock:
                        self._start_error = e
                        pending = list(self._submitted)
                    if self._client is not None and pending:  # runs submitted meanwhile: as_completed raises it
                        try:
                            self._client.cancel(pending, force=True)
                        except Exception:  # noqa: BLE001 - the start error is what is reported
                            pass
                finally:
                    self._client_up.set()

            # early client: SpecCluster's own (private) start of the workers, where available
            early = start_method == "forkserver" and hasattr(LocalCluster, "_correct_state")
            self._starting = threading.Thread(target=start, name="mm-cosim-dask-start", daemon=True)
            self._starting.start()
        else:
            try:
                self._client = Client(address, timeout=10)
            except (OSError, TimeoutError) as e:
                raise ConfigError(f"cannot reach the Dask scheduler at {address}: {e}",
                                  element="--scheduler") from e
            self.workers = len(self._client.scheduler_info().get("workers", {})) or workers

    def _ready(self, workers: bool = True):
        """The client, once the LocalCluster is up (``workers=False``: once the client can take
        runs, which with the fork server is before the workers are up); raises what the
        cluster's start raised."""
        if self._starting is not None:
            if workers:
                self._starting.join()
                self._starting = None
            else:
                self._client_up.wait()
        if self._start_error is not None:
            raise self._start_error
        return self._client

    def _track(self, futs: list) -> list:
        """Keep ``futs`` for the start thread to cancel should the workers fail to start."""
        with self._lock:
            self._submitted.update(futs)
            failed = self._start_error is not None
        if failed:
            self._client.cancel(futs, force=True)
        return futs

    def submit(self, fn: Callable, arg: Any):
        # pure=False: two runs with equal arguments (e.g. a retry) are both executed
        return self._track([self._ready(workers=False).submit(fn, arg, pure=False)])[0]

    def as_completed(self, futures: Iterable):
        """The futures as they finish; raises the cluster's start error (its workers did not
        start: the runs submitted meanwhile were cancelled)."""
        from distributed import as_completed

        for fut in as_completed(list(futures)):
            if self._start_error is not None:
                raise self._start_error
            yield fut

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
        self._ready(workers=False).cancel(list(futures), force=True)

    def map(self, fn: Callable, items: Iterable) -> list:
        client = self._ready(workers=False)
        futs = self._track(client.map(fn, list(items), pure=False))
        if self._start_error is None:
            try:
                return client.gather(futs)
            except Exception:
                if self._start_error is None:
                    raise
        raise self._start_error

    def describe(self) -> dict:
        d = {"kind": self.kind, "scheduler": self.address, "workers": self.workers}
        if self.start_method:
            d["start_method"] = self.start_method
        return d

    def close(self) -> None:
        if self._starting is not None:
            self._starting.join()
            self._starting = None
        if self._client is not None:
            self._client.close()
        if self._cluster is not None:
            self._cluster.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def make_executor(workers: int = 1, scheduler: str | None = None, start_method: str = "forkserver"):
    """``scheduler`` None: process pool of ``workers``; "local": LocalCluster of ``workers``;
    anything else: the address of a running Dask scheduler. ``start_method``: how local
    workers start (``"forkserver"`` or ``"spawn"``, see the module docstring)."""
    if scheduler:
        return DaskExecutor(scheduler, workers, start_method)
    return PoolExecutor(workers, start_method)
