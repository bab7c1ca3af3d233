"""The package's error tree.

Every error a user can cause derives from :class:`MMCosimError`. The CLI maps
:class:`ConfigError` (bad input: files, names, values) to exit code 2 and every other
:class:`MMCosimError` (a run that failed) to exit code 1. Chain causes with
``raise ... from e``.
"""
from __future__ import annotations


class MMCosimError(Exception):
    """Base of all mm_cosim errors."""


class ConfigError(MMCosimError):
    """Bad input: a file, element, name or value that cannot be used.

    ``source`` names the file, ``element`` the element/key/variable, so that the
    message tells the user where to look.
    """

    def __init__(self, message: str, *, source: str | None = None, element: str | None = None):
        self.source = source
        self.element = element
        where = ""
        if source:
            where += f"{source}: "
        if element:
            where += f"{element}: "
        super().__init__(where + message)


class BuildError(MMCosimError):
    """An FMU could not be built from its block."""


class FMUCallError(MMCosimError):
    """An FMI call returned error/fatal (recoverable=False) or discard (recoverable=True)."""

    def __init__(self, unit: str, function: str, status: int | str, time: float | None = None,
                 recoverable: bool = False, detail: str = ""):
        self.unit, self.function, self.status, self.time = unit, function, status, time
        self.recoverable = recoverable
        at = f" at t={time:.6g} s" if time is not None else ""
        super().__init__(f"unit '{unit}': {function} returned {status}{at}" + (f": {detail}" if detail else ""))


class SimulationError(MMCosimError):
    """A run stopped mid-way (NaN output, failing step, ...)."""

    def __init__(self, message: str, *, unit: str | None = None, variable: str | None = None,
                 time: float | None = None):
        self.unit, self.variable, self.time = unit, variable, time
        super().__init__(message)


class HILError(MMCosimError):
    """Hardware-in-the-loop failure (bus, drive fault, heartbeat). Drives are stopped first."""


class HILTimeoutError(HILError):
    """A deadline, heartbeat or bus round trip timed out."""
