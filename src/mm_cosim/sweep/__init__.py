"""Parameter studies: sweep specs, process-pool / Dask executors, sweep tables, plots, tuning.

Entry points: :func:`load_spec` + :func:`run_sweep` (``mm-cosim sweep``),
:func:`mm_cosim.sweep.tune.run_tune` (``mm-cosim tune``), :func:`read_table`.

The names are imported on first use: a sweep worker (and the fork server that preloads
its modules) imports :mod:`.runner` and :mod:`.executors`, not the spec parser, the
engine or the table writer of the parent.
"""
_API = {"SweepResult": "engine", "run_sweep": "engine", "SweepSpec": "spec", "load_spec": "spec",
        "read_table": "table"}
__all__ = ["SweepResult", "SweepSpec", "load_spec", "read_table", "run_sweep"]


def __getattr__(name):
    if name in _API:
        import importlib

        return getattr(importlib.import_module(f"{__name__}.{_API[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
