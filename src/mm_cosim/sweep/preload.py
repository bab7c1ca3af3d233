"""Imported by the sweep workers' fork server before it forks a worker (see
:mod:`mm_cosim.sweep.executors`): the modules of :data:`~.executors.WARM_MODULES`, so
each forked worker starts with them imported.

A fork copies only the forking thread, so the server must have no other thread when it
forks: the server's environment turns off the one thread an import starts here (pyarrow's
jemalloc purger, see :data:`~.executors.FORKSERVER_ENV`) and BLAS runs one thread.
:data:`THREADS` records the native threads left after the imports (tests check it is 1).
Any exception of an import is caught (``multiprocessing``'s own preload only catches
``ImportError``, and anything else would stop the server and every worker start).
"""
from __future__ import annotations

import os
import time

from .executors import warm_up

warm_up()

#: when the preload ended (``time.time()``) and the server's CPU time by then
#: (``time.process_time()``: its interpreter start and every import), s; forked workers
#: inherit it and report it in their runs' ``sweep_worker`` (the benchmark's timeline)
PRELOADED = {"ended": time.time(), "cpu": time.process_time()}


def _native_threads() -> int:
    try:
        return len(os.listdir("/proc/self/task"))
    except OSError:  # not Linux: unknown
        return -1


#: native threads of this process after the imports (1: safe to fork; -1: unknown)
THREADS = _native_threads()
