"""The one interface every unit of a co-simulation implements (FMU, HIL adapter, ...).

The master cannot tell an FMU from a HIL adapter: both are :class:`Participant`.

Call sequence (the master guarantees it; an implementation may assert it)::

    p = SomeParticipant(...)            # cheap, no I/O
    p.variables                         # port/parameter descriptions, by name
    p.instantiate()                     # load/allocate; a HIL adapter opens the bus here
    p.setup(t_start, t_stop)            # enter initialization mode
    p.set_real(vrs, values)             # parameters and start inputs (any number of calls)
    p.exit_initialization()             # a HIL adapter arms the drives here
    p.get_real(vrs) -> np.ndarray       # outputs at t_start
    p.real_reader(vrs), p.real_writer(vrs)  # prepared once; the loop calls what they return
    loop n = 0, 1, ...:                 # t = t_start + n*h, integer step count
        p.set_real(input_vrs, values)   # one vectorised call per type
        p.do_step(t, h)                 # raises FMUCallError on error/fatal
        p.get_real(output_vrs)          # one vectorised call per type
    p.terminate()                       # idempotent; a HIL adapter disarms here
    p.free()                            # idempotent, always safe (also after errors)

Integer/boolean/string variables use ``set_integer/set_boolean/set_string`` and the
matching getters; ``typed_reader``/``typed_writer`` prepare Integer/Boolean access like
``real_reader``/``real_writer``. ``do_step`` raises :class:`~mm_cosim.errors.UnitTerminated`
when the unit asks to end the simulation (the run ends ``complete``). A participant
owns its private state; the master uses only the methods listed here. (FMU units also
have ``reset()``, back to the state after ``instantiate``: the sweep's reuse calls it.) Parameters are set at initialization only; Integer/Boolean
connections are routed every step (one typed set/get call per unit and type).
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Sequence

import numpy as np


@dataclass(frozen=True)
class VariableInfo:
    """One scalar variable of a unit, as the master sees it."""

    name: str
    value_reference: int
    type: str  # "Real" | "Integer" | "Boolean" | "String"
    causality: str  # "input" | "output" | "parameter" | "local" | "calculatedParameter" | "independent"
    variability: str = "continuous"
    unit: str | None = None
    start: object = None
    description: str = ""


class Participant(ABC):
    """A co-simulation unit. See the module docstring for the call sequence."""

    name: str

    @property
    @abstractmethod
    def variables(self) -> dict[str, VariableInfo]: ...

    @abstractmethod
    def instantiate(self) -> None: ...

    @abstractmethod
    def setup(self, start_time: float, stop_time: float | None) -> None: ...

    @abstractmethod
    def exit_initialization(self) -> None: ...

    @abstractmethod
    def set_real(self, vrs: Sequence[int], values: Sequence[float] | np.ndarray) -> None: ...

    @abstractmethod
    def get_real(self, vrs: Sequence[int]) -> np.ndarray: ...

    def set_integer(self, vrs: Sequence[int], values: Sequence[int]) -> None:
        raise NotImplementedError(f"{type(self).__name__} has no integer variables")

    def set_boolean(self, vrs: Sequence[int], values: Sequence[bool]) -> None:
        raise NotImplementedError(f"{type(self).__name__} has no boolean variables")

    def set_string(self, vrs: Sequence[int], values: Sequence[str]) -> None:
        raise NotImplementedError(f"{type(self).__name__} has no string variables")

    def get_integer(self, vrs: Sequence[int]) -> list[int]:
        raise NotImplementedError(f"{type(self).__name__} has no integer variables")

    def get_boolean(self, vrs: Sequence[int]) -> list[bool]:
        raise NotImplementedError(f"{type(self).__name__} has no boolean variables")

    @abstractmethod
    def do_step(self, t: float, h: float) -> None: ...

    @abstractmethod
    def terminate(self) -> None: ...

    @abstractmethod
    def free(self) -> None: ...

    # -- prepared vectorised access (the master's hot path) --------------------------------
    def real_reader(self, vrs: Sequence[int]):
        """Return ``read() -> np.ndarray`` of the values of ``vrs``. The master calls this
        once at load time and ``read()`` every step; an implementation may return a reused
        buffer (the master copies it). Default: wraps :meth:`get_real`."""
        vrs = list(vrs)
        return lambda: np.asarray(self.get_real(vrs), dtype=float)

    def real_writer(self, vrs: Sequence[int]):
        """Return ``write(values)`` setting ``vrs`` (prepared once, like :meth:`real_reader`)."""
        vrs = list(vrs)
        return lambda values: self.set_real(vrs, values)

    def typed_reader(self, typ: str, vrs: Sequence[int]):
        """``read() -> np.ndarray`` (float64) of ``Real``, ``Integer`` or ``Boolean``
        variables ``vrs`` (Boolean as 0.0/1.0). Default: the generic getters."""
        if typ == "Real":
            return self.real_reader(vrs)
        vrs = list(vrs)
        get = self.get_integer if typ == "Integer" else self.get_boolean
        return lambda: np.asarray(get(vrs), dtype=float)

    def typed_writer(self, typ: str, vrs: Sequence[int]):
        """``write(values)`` (float64 array) for ``Real``, ``Integer`` or ``Boolean``."""
        if typ == "Real":
            return self.real_writer(vrs)
        vrs = list(vrs)
        if typ == "Integer":
            return lambda values: self.set_integer(vrs, [int(x) for x in values])
        return lambda values: self.set_boolean(vrs, [bool(x) for x in values])

    #: units the variables' unit strings may use beyond the built-in ones
    #: (name -> :class:`mm_cosim.cosim.ssp.Unit`; an FMU's ``UnitDefinitions``)
    unit_definitions: dict = {}

    # optional: step rejection support
    can_get_set_state: bool = False

    def get_state(self):  # pragma: no cover - optional
        raise NotImplementedError

    def set_state(self, state) -> None:  # pragma: no cover - optional
        raise NotImplementedError
