"""Parameter studies: sweep specs, process-pool / Dask executors, sweep tables, plots, tuning.

Entry points: :func:`load_spec` + :func:`run_sweep` (``mm-cosim sweep``),
:func:`mm_cosim.sweep.tune.run_tune` (``mm-cosim tune``), :func:`read_table`.
"""
from .engine import SweepResult, run_sweep
from .spec import SweepSpec, load_spec
from .table import read_table

__all__ = ["SweepResult", "SweepSpec", "load_spec", "read_table", "run_sweep"]
