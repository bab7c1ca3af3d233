"""The co-simulation master: SSP loading, units (FMUs, HIL), algorithms, routing, results.

``run_ssp(...)`` is the entry point (see :mod:`.run`); ``load(...)`` checks a system
without running it (a :class:`SystemLoader`: ``.plan()`` the immutable :class:`Plan`,
``.execution()`` the :class:`Execution` built from it); :mod:`.ssp` holds the parsed
description classes.
"""
from .loader import SystemLoader
from .master import ALGORITHMS, Execution, load, parse_param_args
from .participant import Participant, VariableInfo
from .plan import Plan
from .run import run_ssp
from .ssp import load_ssp

__all__ = ["ALGORITHMS", "Execution", "Participant", "Plan", "SystemLoader", "VariableInfo", "load",
           "load_ssp", "parse_param_args", "run_ssp"]
