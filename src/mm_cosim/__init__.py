"""mm_cosim: robust motion control of mobile manipulators from FMI co-simulation units.

The Python API (docs/api.md), importable from here without loading the heavy parts
until used:

* :func:`run_ssp` - run an SSP folder/.ssd/.ssp, returns a :class:`RunResult`;
* :func:`load_results` - a results folder as a pandas DataFrame or pyarrow Table;
* :func:`read_results` - a results folder as a :class:`RunResult` (numpy columns);
* :func:`pack` - a self-contained .ssp for FMPy, libcosim, OMSimulator;
* :func:`load` - load and check a system without running it.
"""
from importlib.metadata import PackageNotFoundError, version as _version

try:
    __version__ = _version("mm-cosim")
except PackageNotFoundError:  # running from a checkout without install
    __version__ = "0.0.0+local"

_API = {"run_ssp": ("mm_cosim.cosim.run", "run_ssp"), "load": ("mm_cosim.cosim.master", "load"),
        "load_results": ("mm_cosim.api", "load_results"), "read_results": ("mm_cosim.results", "read_results"),
        "RunResult": ("mm_cosim.results", "RunResult"), "pack": ("mm_cosim.cosim.pack", "pack")}
__all__ = ["__version__", *_API]


def __getattr__(name):
    if name in _API:
        import importlib

        mod, attr = _API[name]
        return getattr(importlib.import_module(mod), attr)
    raise AttributeError(f"module 'mm_cosim' has no attribute {name!r}")
