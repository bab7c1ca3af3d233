"""The co-simulation master: SSP loading, units (FMUs, HIL), algorithms, routing, results.

``run_ssp(...)`` is the entry point (see :mod:`.run`); ``load(...)`` checks a system
without running it; :mod:`.ssp` holds the parsed description classes.
"""
from .master import ALGORITHMS, Execution, load, parse_param_args
from .participant import Participant, VariableInfo
from .run import run_ssp
from .ssp import load_ssp

__all__ = ["ALGORITHMS", "Execution", "Participant", "VariableInfo", "load", "load_ssp",
           "parse_param_args", "run_ssp"]
