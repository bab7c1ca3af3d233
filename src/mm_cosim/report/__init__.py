"""Self-contained HTML reports of runs and sweeps (``mm-cosim report``)."""
from .data import RunData, load_run
from .html import build_report

__all__ = ["RunData", "build_report", "load_run"]
