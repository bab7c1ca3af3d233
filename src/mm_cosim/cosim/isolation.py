"""Isolated units: an FMU in a worker process behind the :class:`Participant` interface.

``--isolate`` (or ``<mm:Isolation enabled="true"/>`` in a component's
``org.mm-cosim.component`` annotation) runs the unit in its own process, so a crash of
native code (SIGSEGV, abort) or a ``doStep`` that never returns cannot take the master
down: the run ends with :class:`~mm_cosim.errors.UnitCrashed` (exit 1) naming the unit,
the time and the signal, and the rows recorded so far are written as usual.

Values go through a pipe, batched to one round trip per step: writes are queued in the
parent and sent with the ``doStep`` request; the reply carries the values of every
prepared reader, which the readers then return. The parent extracts the FMU (the
factory's shared, cleaned-up folder), the worker only loads it. A step that takes
longer than ``step_timeout`` seconds kills the worker; so does a stop request (SIGINT,
SIGTERM) while the parent waits for it. The worker ignores SIGINT (the parent decides
when to stop) and exits when the parent's end of the pipe closes.
"""
from __future__ import annotations

import multiprocessing as mp
import signal
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from ..errors import ConfigError, MMCosimError, UnitCrashed
from .interrupt import active as active_guard
from .participant import Participant, VariableInfo

#: longest wait for anything but doStep (load, initialization, terminate)
CALL_TIMEOUT_S = 120.0


def _pack_error(e: BaseException):
    attrs = {k: v for k, v in vars(e).items() if isinstance(v, (str, int, float, bool, type(None)))}
    return type(e).__module__, type(e).__qualname__, str(e), attrs


def _unpack_error(mod: str, qual: str, msg: str, attrs: dict) -> BaseException:
    import importlib

    try:
        cls = getattr(importlib.import_module(mod), qual)
        if not (isinstance(cls, type) and issubclass(cls, Exception)):
            raise TypeError
    except Exception:  # noqa: BLE001 - an unknown type becomes a plain failure
        cls = MMCosimError
    e = cls.__new__(cls)
    Exception.__init__(e, msg)
    e.__dict__.update(attrs)
    return e


def _worker(conn, name: str, fmu_path: str, unzip_dir: str) -> None:  # pragma: no cover - child
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    from .fmu_unit import make_fmu_participant

    p = None
    writers: dict = {}
    readers: list = []
    states: dict[int, object] = {}

    def values():  # plain lists pickle several times faster than small arrays
        return [r().tolist() for r in readers]

    while True:
        try:
            op, writes, args = conn.recv()
        except (EOFError, OSError):
            break
        try:
            for typ, vrs, vals in writes:
                w = writers.get((typ, vrs))
                if w is None:
                    w = writers[(typ, vrs)] = p.typed_writer(typ, list(vrs))
                w(vals)
            if op == "instantiate":
                p = make_fmu_participant(name, fmu_path, unzip_dir=unzip_dir)
                p.instantiate()
                res = p.can_get_set_state
            elif op == "step":
                p.do_step(*args)
                res = values()
            elif op == "fetch":
                res = values()
            elif op == "readers":
                readers = [p.typed_reader(typ, list(vrs)) for typ, vrs in args]
                res = None
            elif op == "call":  # a generic Participant method
                meth, margs = args
                res = getattr(p, meth)(*margs)
                if meth == "get_state":
                    states[id(res)] = res
                    res = id(res)
                elif isinstance(res, np.ndarray):
                    res = res.copy()
            elif op == "state":
                meth, sid = args
                s = states.pop(sid) if meth == "free_state" else states[sid]
                res = getattr(p, meth)(s)
            elif op == "exit":
                conn.send(("ok", None))
                break
            else:
                raise ValueError(f"unknown worker request {op!r}")
            conn.send(("ok", res))
        except BaseException as e:  # noqa: BLE001 - everything goes back to the parent
            conn.send(("err", _pack_error(e)))


class IsolatedParticipant(Participant):
    """An FMU unit running in a worker process (see the module docstring)."""

    def __init__(self, name: str, fmu_path: str | Path, *, model_description=None, unzip_dir=None,
                 step_timeout: float | None = None):
        from .fmu_unit import read_description, unit_definitions, variables_of

        self.name = name
        self.path = Path(fmu_path)
        self.md = model_description or read_description(self.path)  # FMI 2.0 or 3.0 (the worker's unit)
        self._vars = variables_of(self.md)
        self.unit_definitions = unit_definitions(self.md)
        self.can_get_set_state = bool(self.md.coSimulation.canGetAndSetFMUstate)
        self._unzip = unzip_dir
        self.step_timeout = step_timeout
        self._proc = None
        self._conn = None
        self._writes: list = []
        self._groups: list[tuple[str, tuple]] = []
        self._values: list | None = None
        self._t: float | None = None
        self._pending: str | None = None
        self._stepping = False
        self._state = "created"

    @property
    def variables(self) -> dict[str, VariableInfo]:
        return self._vars

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    # -- the pipe --------------------------------------------------------------------------
    def _request(self, op: str, args=(), *, timeout: float | None = CALL_TIMEOUT_S, what: str = ""):
        if self._proc is None or self._conn is None:
            raise UnitCrashed(self.name, "the worker process is not running", time=self._t)
        if self._pending is not None:  # the reply to instantiate, sent without waiting
            pending, self._pending = self._pending, None
            self._reply(CALL_TIMEOUT_S, pending)
        writes, self._writes = self._writes, []
        try:
            self._conn.send((op, writes, args))
        except (BrokenPipeError, OSError):
            self._died(what or op)
        return self._reply(timeout, what or op)

    def _reply(self, timeout: float | None, what: str):
        t_end = None if timeout is None else time.monotonic() + timeout
        while True:
            wait = 0.5 if t_end is None else max(0.0, min(0.5, t_end - time.monotonic()))
            try:
                ready = self._conn.poll(wait)
            except (EOFError, OSError):
                ready = True
            if ready:
                try:
                    status, res = self._conn.recv()
                except (EOFError, OSError):
                    self._died(what)
                if status == "err":
                    raise _unpack_error(*res)
                return res
            if not self._proc.is_alive():
                self._died(what)
            guard = active_guard()
            if guard is not None and guard.signum is not None:  # SIGINT/SIGTERM while waiting
                self._kill()
                guard.check(self._t)
            if t_end is not None and time.monotonic() >= t_end:
                self._kill()
                raise UnitCrashed(self.name, f"{what} did not return within {timeout:g} s "
                                             f"(step timeout); worker process killed", time=self._t)

    def _died(self, what: str):
        self._proc.join(5)
        code = self._proc.exitcode
        self._close_pipe()
        sig = None
        if code is not None and code < 0:
            try:
                sig = signal.Signals(-code).name
            except ValueError:
                sig = f"signal {-code}"
            msg = f"worker process killed by {sig} during {what}"
        else:
            msg = f"worker process exited (code {code}) during {what}"
        self._proc = None
        raise UnitCrashed(self.name, msg, time=self._t, signal=sig)

    def _kill(self) -> None:
        if self._proc is not None:
            self._proc.kill()
            self._proc.join(5)
            self._proc = None
        self._close_pipe()

    def _close_pipe(self) -> None:
        if self._conn is not None:
            try:
                self._conn.close()
            except OSError:
                pass
            self._conn = None

    # -- life cycle --------------------------------------------------------------------------
    def instantiate(self) -> None:
        unzip = self._unzip() if callable(self._unzip) else self._unzip
        if unzip is None:
            raise ConfigError("an isolated unit needs an extracted FMU folder", element=self.name)
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        self._proc = ctx.Process(target=_worker, args=(child, self.name, str(self.path), str(unzip)),
                                 name=f"mm-cosim unit {self.name}", daemon=True)
        self._proc.start()
        child.close()
        self._conn = parent
        # the reply is awaited by the next request: the workers of all units start together
        self._conn.send(("instantiate", [], ()))
        self._pending = "fmi2Instantiate"
        self._state = "instantiated"

    def _call(self, meth: str, *args, what: str = ""):
        self._values = None
        return self._request("call", (meth, args), what=what or meth)

    def setup(self, start_time: float, stop_time: float | None) -> None:
        self._call("setup", start_time, stop_time, what="fmi2SetupExperiment")
        self._state = "initialization"

    def exit_initialization(self) -> None:
        self._call("exit_initialization", what="fmi2ExitInitializationMode")
        self._state = "stepping"

    def set_real(self, vrs, values) -> None:
        self._writes.append(("Real", tuple(int(v) for v in vrs), np.asarray(values, dtype=float).tolist()))
        self._values = None

    def set_integer(self, vrs, values) -> None:
        self._writes.append(("Integer", tuple(int(v) for v in vrs), np.asarray(values, dtype=float).tolist()))
        self._values = None

    def set_boolean(self, vrs, values) -> None:
        self._writes.append(("Boolean", tuple(int(v) for v in vrs), np.asarray(values, dtype=float).tolist()))
        self._values = None

    def set_string(self, vrs, values) -> None:
        self._call("set_string", list(vrs), list(values))

    def get_real(self, vrs) -> np.ndarray:
        return np.asarray(self._call("get_real", list(vrs)), dtype=float)

    def get_integer(self, vrs) -> list[int]:
        return list(self._call("get_integer", list(vrs)))

    def get_boolean(self, vrs) -> list[bool]:
        return list(self._call("get_boolean", list(vrs)))

    def typed_writer(self, typ: str, vrs: Sequence[int]):
        key = tuple(int(v) for v in vrs)

        def write(values) -> None:
            self._writes.append((typ, key, np.asarray(values, dtype=float).tolist()))
            self._values = None
        return write

    def real_writer(self, vrs):
        return self.typed_writer("Real", vrs)

    def typed_reader(self, typ: str, vrs: Sequence[int]):
        k = len(self._groups)
        self._groups.append((typ, tuple(int(v) for v in vrs)))
        self._request("readers", self._groups)

        def read() -> np.ndarray:
            if self._values is None:
                self._values = self._request("fetch", what="get values")
            return self._values[k]
        return read

    def real_reader(self, vrs):
        return self.typed_reader("Real", vrs)

    def do_step(self, t: float, h: float) -> None:
        self.start_step(t, h)
        self.finish_step()

    def start_step(self, t: float, h: float) -> None:
        """Send the step (with the queued writes) without waiting: Jacobi steps all
        isolated units at once, then collects them with :meth:`finish_step`."""
        self._t = t
        self._values = None
        if self._proc is None or self._conn is None:
            raise UnitCrashed(self.name, "the worker process is not running", time=t)
        if self._pending is not None:
            pending, self._pending = self._pending, None
            self._reply(CALL_TIMEOUT_S, pending)
        writes, self._writes = self._writes, []
        try:
            self._conn.send(("step", writes, (t, h)))
        except (BrokenPipeError, OSError):
            self._died("fmi2DoStep")
        self._stepping = True

    def finish_step(self) -> None:
        self._stepping = False
        self._values = self._reply(self.step_timeout, "fmi2DoStep")

    def get_state(self):
        return self._call("get_state")

    def set_state(self, state) -> None:
        self._values = None
        self._request("state", ("set_state", state))

    def free_state(self, state) -> None:
        self._request("state", ("free_state", state))

    def terminate(self) -> None:
        if self._stepping and self._proc is not None:  # collect (or time out) a step still running
            self._stepping = False
            try:
                self._reply(self.step_timeout or 10.0, "fmi2DoStep")
            except MMCosimError:
                pass
        if self._proc is not None and self._state in ("stepping", "initialization"):
            self._state = "terminated"
            self._call("terminate")

    def free(self) -> None:
        if self._proc is None:
            return
        try:
            if self._state != "freed":
                self._state = "freed"
                self._call("free")
            self._request("exit", timeout=10)
        except MMCosimError:
            pass
        finally:
            if self._proc is not None:
                self._proc.join(5)
                if self._proc.is_alive():
                    self._proc.kill()
                    self._proc.join(5)
            self._proc = None
            self._close_pipe()


class IsolatingFactory:
    """Isolated FMU units (FMI 2.0 and 3.0) for ``names`` (True: every unit; components
    whose SSD annotation asks for isolation always), the ``inner`` factory for the
    others. Shares the inner FMU factory's extracted folders. Participants given with
    ``replace=`` (a HIL adapter) never reach this factory: they stay in-process (they own
    a bus and real-time state), and the manifest's ``isolation`` section says so."""

    def __init__(self, inner, names=True, step_timeout: float | None = None):
        self.inner, self.names, self.step_timeout = inner, names, step_timeout
        self.workers: list[IsolatedParticipant] = []

    def wants(self, name: str, component) -> bool:
        return self.names is True or name in (self.names or ()) or bool(getattr(component, "isolate", False))

    def create(self, name, component, pkg):
        from .factory import FMUFactory, fmu_file
        from .fmu_unit import read_description

        if not self.wants(name, component) or not isinstance(self.inner, FMUFactory):
            return self.inner.create(name, component, pkg)
        f = fmu_file(component, name, pkg)
        p = IsolatedParticipant(name, f, model_description=read_description(f), unzip_dir=self.inner.unzip_provider(f),
                                step_timeout=self.step_timeout)
        self.workers.append(p)
        return p, f

    def close(self) -> None:
        for w in self.workers:
            try:
                w.free()
            except Exception:  # noqa: BLE001 - the workers must go whatever happens
                w._kill()
        self.inner.close()
