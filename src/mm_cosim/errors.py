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


class Interrupted(MMCosimError):
    """A run stopped between two steps by SIGINT or SIGTERM (results so far kept).

    ``signal`` is the signal's name, ``exit_code`` the shell convention 128 + number
    (130 for SIGINT, 143 for SIGTERM), ``time`` the simulation time reached."""

    def __init__(self, signal: str, signum: int, time: float | None = None):
        self.signal, self.signum, self.time = signal, signum, time
        self.exit_code = 128 + signum
        at = f" at t={time:.6g} s" if time is not None else ""
        super().__init__(f"stopped by {signal}{at}")


class UnitTerminated(MMCosimError):
    """A unit asked to end the simulation (FMI 2 ``fmi2Discard`` with
    ``fmi2Terminated`` true, FMI 3 ``terminateSimulation``). Not a failure: the master
    ends the run ``complete`` at ``time`` and records the unit as ``terminated_by``."""

    def __init__(self, unit: str, time: float, detail: str = ""):
        self.unit, self.time, self.detail = unit, time, detail
        super().__init__(f"unit '{unit}' requested termination at t={time:.6g} s"
                         + (f": {detail}" if detail else ""))


class UnitCrashed(MMCosimError):
    """An isolated unit's worker process died (signal) or did not answer in time."""

    def __init__(self, unit: str, message: str, *, time: float | None = None, signal: str | None = None):
        self.unit, self.time, self.signal = unit, time, signal
        at = f" at t={time:.6g} s" if time is not None else ""
        super().__init__(f"unit '{unit}'{at}: {message}")
