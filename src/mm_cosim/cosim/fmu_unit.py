"""FMI 2.0 co-simulation FMUs as :class:`Participant` (through FMPy's ``FMU2Slave``).

The hot path bypasses FMPy's per-call list conversions: :meth:`FMUParticipant.real_reader`
and :meth:`real_writer` pre-build the ctypes value-reference and value arrays once, so a
step costs one C call per direction and unit, with the status checked here (error and
fatal raise :class:`FMUCallError`, discard raises it with ``recoverable=True``, unless
the FMU says it terminated (``fmi2GetBooleanStatus(fmi2Terminated)``): then
:class:`UnitTerminated`, which ends the run normally). Integer and Boolean ports have
prepared readers/writers too. Log messages of the FMU are kept (last 20) and appended
to the error detail. FMUs are extracted by :func:`extract_fmu` (archive limits, unique
temp folder named after the pid).
"""
from __future__ import annotations

import ctypes
import os
import shutil
import zipfile
from collections import deque
from functools import lru_cache
from pathlib import Path
from typing import Sequence

import numpy as np

from ..errors import ConfigError, FMUCallError, UnitTerminated
from .participant import Participant, VariableInfo

_FMI2_TERMINATED = 3  # fmi2StatusKind fmi2Terminated


def extract_fmu(path: str | Path) -> Path:
    """Extract an FMU into a new temp folder (see :mod:`.tempdirs`) within the archive
    limits of :func:`.ssp.safe_extract`; the caller removes the folder."""
    from . import tempdirs
    from .ssp import safe_extract

    d = tempdirs.make("fmu")
    try:
        safe_extract(Path(path), d, what="FMU")
    except BaseException:
        shutil.rmtree(d, ignore_errors=True)
        raise
    return d

_LABEL = ["ok", "warning", "discard", "error", "fatal", "pending"]


def _label(st: int) -> str:
    return _LABEL[st] if 0 <= st < len(_LABEL) else f"illegal status {st}"


def read_description(path: str | Path):
    """FMPy model description (cached per file version: instances of one FMU parse it
    once); a bad file becomes a ConfigError naming it. Treat the result as read-only."""
    try:
        st = os.stat(path)
    except OSError as e:
        raise ConfigError("FMU file not found", source=str(path)) from e
    return _read_description(str(path), st.st_mtime_ns, st.st_size)


@lru_cache(maxsize=256)
def _read_description(path: str, _mtime: int, _size: int):
    from fmpy import read_model_description

    from .ssp import MAX_XML_BYTES

    if not zipfile.is_zipfile(path):
        raise ConfigError("not an FMU: the file is not a zip archive", source=str(path))
    try:
        with zipfile.ZipFile(path) as zf:
            info = zf.getinfo("modelDescription.xml")
    except KeyError:
        raise ConfigError("not an FMU: no modelDescription.xml in the archive", source=str(path)) from None
    except (zipfile.BadZipFile, OSError) as e:
        raise ConfigError(f"not a valid FMU archive: {e}", source=str(path)) from None
    limit = int(os.environ.get("MM_COSIM_MAX_XML_BYTES", MAX_XML_BYTES))
    if info.file_size > limit:
        raise ConfigError(f"modelDescription.xml is {info.file_size} bytes, more than the limit {limit} "
                          f"(MM_COSIM_MAX_XML_BYTES)", source=str(path), element="modelDescription.xml")
    try:
        from lxml import etree

        with zipfile.ZipFile(path) as zf:
            head = etree.fromstring(zf.read("modelDescription.xml"),
                                    etree.XMLParser(resolve_entities=False, no_network=True))
    except etree.XMLSyntaxError as e:
        raise ConfigError(f"malformed modelDescription.xml: {e}", source=str(path),
                          element="modelDescription.xml") from None
    if not head.get("fmiVersion"):
        raise ConfigError("modelDescription.xml has no fmiVersion attribute", source=str(path),
                          element="fmiModelDescription")
    try:
        md = read_model_description(str(path), validate=False)
    except FileNotFoundError as e:
        raise ConfigError("FMU file not found", source=str(path)) from e
    except Exception as e:
        raise ConfigError(f"cannot read the FMU's modelDescription.xml: {e}", source=str(path)) from e
    if not md.fmiVersion:
        raise ConfigError("modelDescription.xml has no fmiVersion attribute", source=str(path),
                          element="fmiModelDescription")
    return md


def unit_definitions(md) -> dict:
    """The FMU's ``UnitDefinitions`` as :class:`.ssp.Unit` records (name -> unit)."""
    from .ssp import Unit

    out = {}
    for u in getattr(md, "unitDefinitions", None) or ():
        b = getattr(u, "baseUnit", None)
        if b is None:  # a name without a definition: read it as the built-in unit of that name
            continue
        exps = tuple(int(getattr(b, k, 0) or 0) for k in ("kg", "m", "s", "A", "K", "mol", "cd", "rad"))
        out[u.name] = Unit(u.name, exps, float(getattr(b, "factor", 1.0) or 1.0),
                           float(getattr(b, "offset", 0.0) or 0.0))
    return out


#: FMI 3.0 types as the master's four kinds (routing is Real; the others are set at init)
_FMI3_KIND = {"Float64": "Real", "Float32": "Real", "Int8": "Integer", "UInt8": "Integer",
              "Int16": "Integer", "UInt16": "Integer", "Int32": "Integer", "UInt32": "Integer",
              "Int64": "Integer", "UInt64": "Integer", "Boolean": "Boolean", "String": "String",
              "Enumeration": "Integer", "Binary": "Binary", "Clock": "Clock"}


def variables_of(md) -> dict[str, VariableInfo]:
    out = {}
    fmi3 = str(md.fmiVersion).startswith("3")
    for v in md.modelVariables:
        unit = v.unit if v.unit else (v.declaredType.unit if getattr(v, "declaredType", None) is not None
                                      and getattr(v.declaredType, "unit", None) else None)
        typ = _FMI3_KIND.get(v.type, v.type) if fmi3 else v.type
        out[v.name] = VariableInfo(v.name, v.valueReference, typ, v.causality,
                                   v.variability or "continuous", unit, v.start, v.description or "")
    return out


_LOGS: dict[int, deque] = {}
_LOGGER = None
_next_env = [1]


def _dispatch_logger():
    global _LOGGER
    if _LOGGER is None:
        from fmpy.fmi2 import fmi2CallbackLoggerTYPE

        def logger(env, instance, status, category, message):
            log = _LOGS.get(env or 0)
            if log is not None:
                log.append(f"[{_label(status)}] {message.decode('utf-8', 'replace') if message else ''}")
        _LOGGER = fmi2CallbackLoggerTYPE(logger)
    return _LOGGER


def _register_log(log: deque) -> int:
    i = _next_env[0]
    _next_env[0] += 1
    _LOGS[i] = log
    return i


def _gil_keeping(fmu, functions: dict) -> dict:
    """The hot-path functions of an FMU with mm_cosim's own runtime (it takes the GIL
    itself with PyGILState_Ensure) through ``ctypes.PyDLL``: the call keeps the GIL
    instead of ctypes dropping it and the FMU taking it back, twice per call."""
    dll = ctypes.PyDLL(None, handle=fmu.dll._handle)
    out = dict(functions)
    for name in ("fmi2GetReal", "fmi2SetReal", "fmi2DoStep"):
        g = getattr(dll, name)
        g.argtypes, g.restype = functions[name].argtypes, functions[name].restype
        out[name] = g
    return out


def make_fmu_participant(name: str, fmu_path: str | Path, *, model_description=None,
                         unzip_dir=None) -> "FMUParticipant":
    """The right unit class for the FMU's FMI version (2.0 or 3.0 co-simulation)."""
    md = model_description or read_description(fmu_path)
    if str(md.fmiVersion).startswith("3"):
        return FMU3Participant(name, fmu_path, model_description=md, unzip_dir=unzip_dir)
    if md.fmiVersion == "2.0":
        return FMUParticipant(name, fmu_path, model_description=md, unzip_dir=unzip_dir)
    raise ConfigError(f"FMI {md.fmiVersion} is not supported (FMI 2.0 and 3.0 co-simulation)",
                      source=str(fmu_path))


class FMUParticipant(Participant):
    """One FMI 2.0 FMU instance. ``unzip_dir`` (a folder, or a callable returning one
    when the unit is instantiated) may be shared by several instances; the owner of a
    shared folder removes it. Without it the instance extracts its own copy."""

    FMI_VERSION = "2.0"

    def __init__(self, name: str, fmu_path: str | Path, *, model_description=None,
                 unzip_dir=None):
        self.name = name
        self.path = Path(fmu_path)
        self.md = model_description or read_description(self.path)
        if self.md.coSimulation is None:
            raise ConfigError("FMU does not support co-simulation", source=str(self.path))
        if self.md.fmiVersion != self.FMI_VERSION:
            raise ConfigError(f"FMI {self.md.fmiVersion} FMU given to the FMI {self.FMI_VERSION} unit class",
                              source=str(self.path))
        self._vars = variables_of(self.md)
        self.unit_definitions = unit_definitions(self.md)
        self._unzip_provider = unzip_dir if callable(unzip_dir) else None
        self._unzip = Path(unzip_dir) if unzip_dir and not callable(unzip_dir) else None
        self._own_unzip = False
        self.fmu = None
        self.can_get_set_state = bool(self.md.coSimulation.canGetAndSetFMUstate)
        self._state = "created"
        self.log: deque[str] = deque(maxlen=20)
        self._t = None

    @property
    def variables(self) -> dict[str, VariableInfo]:
        return self._vars

    # -- life cycle -------------------------------------------------------------------
    def instantiate(self) -> None:
        from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
        from fmpy.fmi1 import calloc, free

        self._ensure_unzipped()
        try:
            self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=str(self._unzip),
                                 modelIdentifier=self.md.coSimulation.modelIdentifier,
                                 instanceName=self.name)
        except Exception as e:
            raise FMUCallError(self.name, "load shared library", "error", detail=str(e)) from e

        cb = fmi2CallbackFunctions()
        cb.logger = _dispatch_logger()
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        # FMPy's varargs-formatting proxy keeps one Python logger for the whole process,
        # so messages are routed back to their instance through componentEnvironment
        self._env_id = _register_log(self.log)
        cb.componentEnvironment = ctypes.c_void_p(self._env_id)
        try:
            from fmpy.logging import addLoggerProxy

            addLoggerProxy(ctypes.byref(cb))
        except Exception:  # noqa: BLE001 - without the proxy messages are unformatted, still useful
            pass
        self._callbacks = cb  # keep alive: the FMU holds pointers into it
        try:
            self.fmu.instantiate(callbacks=cb, loggingOn=True)
        except Exception as e:
            raise FMUCallError(self.name, "fmi2Instantiate", "error", detail=self._detail(str(e))) from e
        try:  # pythonfmu forwards log messages only for enabled categories
            self.fmu.setDebugLogging(True, [])
        except Exception:  # noqa: BLE001 - logging is a nicety; an FMU may refuse it
            pass
        f = self.fmu._functions
        if (self._unzip / "resources" / "mm_runtime.txt").is_file():
            f = _gil_keeping(self.fmu, f)
        self._c = self.fmu.component
        self._get_real, self._set_real, self._do_step = f["fmi2GetReal"], f["fmi2SetReal"], f["fmi2DoStep"]
        self._typed = {"Integer": (f["fmi2GetInteger"], f["fmi2SetInteger"], ctypes.c_int, "Integer"),
                       "Boolean": (f["fmi2GetBoolean"], f["fmi2SetBoolean"], ctypes.c_int, "Boolean")}
        self._bool_status = f.get("fmi2GetBooleanStatus")
        self._state = "instantiated"

    def _ensure_unzipped(self) -> None:
        if self._unzip is not None:
            return
        if self._unzip_provider is not None:
            self._unzip = Path(self._unzip_provider())
        else:
            self._unzip = extract_fmu(self.path)
            self._own_unzip = True

    def _error_note(self) -> str | None:
        """A message an mm_cosim FMU left in its resources folder (see fmi.slave)."""
        if self._unzip is None:
            return None
        from ..fmi.slave import read_error_note

        return read_error_note(self._unzip / "resources", self.name)

    def _detail(self, extra: str = "") -> str:
        msgs = [m for m in self.log if m.strip()]
        last = ""
        # mm_cosim's BlockSlave logs the block's own exception first ("initialize failed:
        # ...", "do_step failed at t=...: ..."); pythonfmu's generic "Fatal py exception
        # encountered" line that follows says less, so prefer ours
        ours = [m for m in msgs if m.lstrip().startswith(("initialize failed:", "do_step failed"))]
        note = self._error_note()
        if note:
            last = note
        elif ours:
            last = ours[-1].strip().splitlines()[0]
        elif msgs:
            # keep the message and the exception line of a traceback, not the whole stack
            lines = [ln.strip() for ln in msgs[-1].splitlines() if ln.strip()]
            last = " ".join(lines) if len(lines) <= 2 else f"{lines[0]} ... {lines[-1]}"
        return "; ".join(x for x in (extra, last) if x)

    def _check(self, fn: str, st: int, t: float | None = None) -> None:
        if st > 1:
            raise FMUCallError(self.name, fn, _label(st), time=t, recoverable=(st == 2),
                               detail=self._detail())

    def _call(self, fn: str, *args, t=None):
        from fmpy.fmi1 import FMICallException

        try:
            return getattr(self.fmu, fn)(*args)
        except FMICallException as e:
            raise FMUCallError(self.name, e.function, _label(e.status), time=t, recoverable=(e.status == 2),
                               detail=self._detail()) from e

    def setup(self, start_time: float, stop_time: float | None) -> None:
        self._call("setupExperiment", None, float(start_time), stop_time)
        self._call("enterInitializationMode")
        self._state = "initialization"

    def exit_initialization(self) -> None:
        self._call("exitInitializationMode")
        self._state = "stepping"

    # -- values -----------------------------------------------------------------------
    def set_real(self, vrs: Sequence[int], values) -> None:
        self._call("setReal", [int(v) for v in vrs], [float(x) for x in values])

    def get_real(self, vrs: Sequence[int]) -> np.ndarray:
        return np.array(self._call("getReal", [int(v) for v in vrs]), dtype=float)

    def set_integer(self, vrs, values) -> None:
        self._call("setInteger", [int(v) for v in vrs], [int(x) for x in values])

    def set_boolean(self, vrs, values) -> None:
        self._call("setBoolean", [int(v) for v in vrs], [bool(x) for x in values])

    def set_string(self, vrs, values) -> None:
        self._call("setString", [int(v) for v in vrs], [str(x) for x in values])

    def get_integer(self, vrs) -> list[int]:
        return self._call("getInteger", [int(v) for v in vrs])

    def get_boolean(self, vrs) -> list[bool]:
        return self._call("getBoolean", [int(v) for v in vrs])

    def real_reader(self, vrs: Sequence[int]):
        """A callable returning the values of ``vrs`` (a reused buffer: copy it)."""
        n = len(vrs)
        vr = (ctypes.c_uint * n)(*[int(v) for v in vrs])
        buf = (ctypes.c_double * n)()
        view = np.ctypeslib.as_array(buf) if n else np.zeros(0)
        get, c, check = self._get_real, self._c, self._check

        def read() -> np.ndarray:
            st = get(c, vr, n, buf)
            if st > 1:
                check("fmi2GetReal", st, self._t)
            return view
        return read

    def real_writer(self, vrs: Sequence[int]):
        """A callable setting ``vrs`` to an array of values (one C call)."""
        n = len(vrs)
        vr = (ctypes.c_uint * n)(*[int(v) for v in vrs])
        buf = (ctypes.c_double * n)()
        view = np.ctypeslib.as_array(buf) if n else np.zeros(0)
        set_, c, check = self._set_real, self._c, self._check

        def write(values) -> None:
            view[:] = values
            st = set_(c, vr, n, buf)
            if st > 1:
                check("fmi2SetReal", st, self._t)
        return write

    def typed_reader(self, typ: str, vrs: Sequence[int]):
        """Like :meth:`real_reader` for ``Integer``/``Boolean`` (values as float64)."""
        if typ == "Real":
            return self.real_reader(vrs)
        get = self._typed[typ][0]
        n = len(vrs)
        vr = (ctypes.c_uint * n)(*[int(v) for v in vrs])
        buf = (ctypes.c_int * n)()
        ints = np.ctypeslib.as_array(buf) if n else np.zeros(0, dtype=np.intc)
        view = np.zeros(n)
        c, check, fn = self._c, self._check, f"fmi2Get{typ}"

        def read() -> np.ndarray:
            st = get(c, vr, n, buf)
            if st > 1:
                check(fn, st, self._t)
            view[:] = ints
            if typ == "Boolean":
                np.not_equal(view, 0.0, out=view, casting="unsafe")
            return view
        return read

    def typed_writer(self, typ: str, vrs: Sequence[int]):
        """Like :meth:`real_writer` for ``Integer``/``Boolean`` (float64 values in)."""
        if typ == "Real":
            return self.real_writer(vrs)
        set_ = self._typed[typ][1]
        n = len(vrs)
        vr = (ctypes.c_uint * n)(*[int(v) for v in vrs])
        buf = (ctypes.c_int * n)()
        ints = np.ctypeslib.as_array(buf) if n else np.zeros(0, dtype=np.intc)
        c, check, fn = self._c, self._check, f"fmi2Set{typ}"
        boolean = typ == "Boolean"

        def write(values) -> None:
            if boolean:
                np.not_equal(values, 0.0, out=ints, casting="unsafe")
            else:
                ints[:] = values
            st = set_(c, vr, n, buf)
            if st > 1:
                check(fn, st, self._t)
        return write

    def raise_status(self, function: str, status: int, t: float) -> None:
        """Raise what a failed call ``function`` (FMI status ``status``) at time ``t``
        means: :class:`UnitTerminated` for a doStep discard with fmi2Terminated, else
        :class:`FMUCallError` with the FMU's log (for callers of :meth:`native_handles`)."""
        self._t = t
        if function == "fmi2DoStep" and status == 2 and self._terminated():
            raise UnitTerminated(self.name, t, self._detail())
        self._check(function, status, t)

    def native_handles(self) -> tuple[int, dict[str, int]]:
        """(component pointer, {FMI function name: address}) for the native kernel."""
        f = self.fmu._functions
        names = ("fmi2SetReal", "fmi2SetInteger", "fmi2SetBoolean", "fmi2DoStep", "fmi2GetReal",
                 "fmi2GetInteger", "fmi2GetBoolean")
        return (ctypes.cast(self._c, ctypes.c_void_p).value,
                {n: ctypes.cast(f[n], ctypes.c_void_p).value for n in names})

    def _terminated(self) -> bool:
        """After fmi2Discard: did the FMU set fmi2Terminated (it wants the run to end)?"""
        if self._bool_status is None:
            return False
        flag = ctypes.c_int(0)
        try:
            st = self._bool_status(self._c, _FMI2_TERMINATED, ctypes.byref(flag))
        except Exception:  # noqa: BLE001 - an FMU may not implement it
            return False
        if st != 0 or not flag.value:
            return False
        # pythonfmu reports fmi2Terminated after any do_step returning False; a slave that
        # logged an error (mm_cosim's blocks log the exception) failed, it did not finish
        return not (self._error_note() or any(m.startswith(("[error]", "[fatal]")) for m in self.log))

    def do_step(self, t: float, h: float) -> None:
        self._t = t
        st = self._do_step(self._c, t, h, 1)
        if st > 1:
            if st == 2 and self._terminated():
                raise UnitTerminated(self.name, t, self._detail())
            self._check("fmi2DoStep", st, t)

    # -- state (step rejection) ---------------------------------------------------------
    def get_state(self):
        return self._call("getFMUstate")

    def set_state(self, state) -> None:
        self._call("setFMUstate", state)

    def free_state(self, state) -> None:
        self._call("freeFMUstate", state)

    def reset(self) -> None:
        """Back to the state after :meth:`instantiate` (``fmi2Reset`` / ``fmi3Reset``), for
        reusing an instance across runs; the log is cleared. Raises when the FMU cannot."""
        if self.fmu is None:
            raise FMUCallError(self.name, "fmi2Reset", "error", detail="not instantiated")
        self.fmu.reset()
        self.log.clear()
        self._t = None
        self._state = "instantiated"

    # -- shutdown -----------------------------------------------------------------------
    def terminate(self) -> None:
        if self._state in ("stepping", "initialization"):
            self._state = "terminated"
            self._call("terminate")

    def free(self) -> None:
        if self.fmu is not None and self._state != "freed":
            self._state = "freed"
            try:
                self.fmu.freeInstance()
            finally:
                self.fmu = None
        _LOGS.pop(getattr(self, "_env_id", -1), None)
        if self._own_unzip and self._unzip is not None:
            shutil.rmtree(self._unzip, ignore_errors=True)
            self._unzip = None


class FMU3Participant(FMUParticipant):
    """One FMI 3.0 co-simulation FMU instance (FMPy's ``FMU3Slave``); Float64 routing on
    the prepared-ctypes path like FMI 2.0, other types through FMPy's typed setters.
    Event mode, clocks and early return are not used (``eventModeUsed=False``)."""

    FMI_VERSION = "3.0"

    def instantiate(self) -> None:
        from fmpy.fmi3 import FMU3Slave

        self._ensure_unzipped()
        try:
            self.fmu = FMU3Slave(guid=self.md.instantiationToken, unzipDirectory=str(self._unzip),
                                 modelIdentifier=self.md.coSimulation.modelIdentifier,
                                 instanceName=self.name)
        except Exception as e:
            raise FMUCallError(self.name, "load shared library", "error", detail=str(e)) from e

        def log_message(env, status, category, message):
            self.log.append(f"[{_label(status)}] {message.decode('utf-8', 'replace') if message else ''}")

        try:
            self.fmu.instantiate(loggingOn=False, logMessage=log_message)
        except Exception as e:
            raise FMUCallError(self.name, "fmi3InstantiateCoSimulation", "error",
                               detail=self._detail(str(e))) from e
        f = self.fmu._functions
        self._c = self.fmu.component
        self._get_real, self._set_real, self._do_step3 = f["fmi3GetFloat64"], f["fmi3SetFloat64"], f["fmi3DoStep"]
        from fmpy.fmi3 import fmi3Boolean, fmi3Float64

        self._flags = [fmi3Boolean(), fmi3Boolean(), fmi3Boolean(), fmi3Float64()]
        self._refs = [ctypes.byref(x) for x in self._flags]
        self._state = "instantiated"

    def setup(self, start_time: float, stop_time: float | None) -> None:
        self._call("enterInitializationMode", None, float(start_time), stop_time)
        self._state = "initialization"

    def set_real(self, vrs, values) -> None:
        self._call("setFloat64", [int(v) for v in vrs], [float(x) for x in values])

    def get_real(self, vrs) -> np.ndarray:
        return np.array(self._call("getFloat64", [int(v) for v in vrs]), dtype=float)

    def set_integer(self, vrs, values) -> None:
        by_vr = {v.value_reference: v for v in self.md.modelVariables}
        for vr, x in zip(vrs, values):  # FMI 3 has one setter per integer width
            t = by_vr[int(vr)].type
            fn = {"Int64": "setInt64", "UInt64": "setUInt64"}.get(t, "setInt32")
            self._call(fn, [int(vr)], [int(x)])

    def get_integer(self, vrs) -> list[int]:
        by_vr = {v.value_reference: v for v in self.md.modelVariables}
        out = []
        for vr in vrs:
            t = by_vr[int(vr)].type
            fn = {"Int64": "getInt64", "UInt64": "getUInt64"}.get(t, "getInt32")
            out.append(int(self._call(fn, [int(vr)])[0]))
        return out

    def get_boolean(self, vrs) -> list[bool]:
        return [bool(x) for x in self._call("getBoolean", [int(v) for v in vrs])]

    def set_boolean(self, vrs, values) -> None:
        self._call("setBoolean", [int(v) for v in vrs], [bool(x) for x in values])

    def real_reader(self, vrs):
        n = len(vrs)
        vr = (ctypes.c_uint * n)(*[int(v) for v in vrs])
        buf = (ctypes.c_double * n)()
        view = np.ctypeslib.as_array(buf) if n else np.zeros(0)
        get, c, check = self._get_real, self._c, self._check

        def read() -> np.ndarray:
            st = get(c, vr, n, buf, n)
            if st > 1:
                check("fmi3GetFloat64", st, self._t)
            return view
        return read

    def real_writer(self, vrs):
        n = len(vrs)
        vr = (ctypes.c_uint * n)(*[int(v) for v in vrs])
        buf = (ctypes.c_double * n)()
        view = np.ctypeslib.as_array(buf) if n else np.zeros(0)
        set_, c, check = self._set_real, self._c, self._check

        def write(values) -> None:
            view[:] = values
            st = set_(c, vr, n, buf, n)
            if st > 1:
                check("fmi3SetFloat64", st, self._t)
        return write

    def do_step(self, t: float, h: float) -> None:
        self._t = t
        r = self._refs
        st = self._do_step3(self._c, t, h, True, r[0], r[1], r[2], r[3])
        if st > 1:
            self._check("fmi3DoStep", st, t)
        if self._flags[1].value:
            raise UnitTerminated(self.name, t, "fmi3DoStep set terminateSimulation")

    def typed_reader(self, typ: str, vrs):
        if typ == "Real":
            return self.real_reader(vrs)
        vrs = list(vrs)
        get = self.get_integer if typ == "Integer" else self.get_boolean
        return lambda: np.asarray(get(vrs), dtype=float)

    def typed_writer(self, typ: str, vrs):
        if typ == "Real":
            return self.real_writer(vrs)
        vrs = list(vrs)
        if typ == "Integer":
            return lambda values: self.set_integer(vrs, [int(x) for x in values])
        return lambda values: self.set_boolean(vrs, [bool(x) for x in values])

    def get_state(self):
        return self._call("getFMUState")

    def set_state(self, state) -> None:
        self._call("setFMUState", state)

    def free_state(self, state) -> None:
        self._call("freeFMUState", state)

    def exit_initialization(self) -> None:
        self._call("exitInitializationMode")
        self._state = "stepping"
