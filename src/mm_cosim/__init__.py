"""mm_cosim: robust motion control of mobile manipulators from FMI co-simulation units."""
from importlib.metadata import PackageNotFoundError, version as _version

try:
    __version__ = _version("mm-cosim")
except PackageNotFoundError:  # running from a checkout without install
    __version__ = "0.0.0+local"
