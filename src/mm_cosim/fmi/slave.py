"""Thin pythonfmu adapter around a :class:`mm_cosim.blocks.Block`.

An FMU class in ``fmus/`` is just::

    class PidController(BlockSlave):
        block_class = PID

Variable layout (value references): all real inputs, then real outputs, then real
parameters, in declaration order, then integer, boolean and string parameters. Real
values live in one flat float64 buffer whose index equals the value reference, and
the block's ``u``/``y`` arrays are views into it, so ``fmi2GetReal``/``fmi2SetReal``
are one numpy gather/scatter instead of one Python call per variable.

Parameter start values come from the block defaults, overridden by
``resources/mm_params.json`` (written by ``mm-cosim export --param``).
Call sequence (FMI 2.0 CS): instantiate -> set parameters/inputs -> setup_experiment ->
enter/exit initialization (block.initialize(t0) runs at exit) -> do_step* -> terminate.
"""
from __future__ import annotations

import json
import os
import sys
import traceback
from typing import Any, ClassVar
from xml.etree.ElementTree import Element, SubElement

import numpy as np
from pythonfmu import Fmi2Slave
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Causality, Fmi2Status, Fmi2Variability
from pythonfmu.variables import Boolean, Integer, Real, String

from ..blocks import Block

PARAMS_RESOURCE = "mm_params.json"
_BORROWED_DICTS: list = []


class BlockSlave(Fmi2Slave):
    """pythonfmu slave exposing a Block's ports and parameters (see module docstring)."""

    block_class: ClassVar[type[Block]]
    description: ClassVar[str | None] = None
    author = "mm_cosim"
    license = "BSD-3-Clause"

    def __init__(self, **kwargs: Any):
        super().__init__(**kwargs)
        # pythonfmu 0.7's binary looks the slave class up with PyModule_GetDict (a
        # borrowed reference) and then releases that dict: every instantiation takes one
        # reference from the slave module's __dict__ that it never owned. Once it reaches
        # zero the dict is freed under the live module and the interpreter crashes later
        # (in the garbage collector, or at the next instantiation of the same FMU kind).
        # Holding one reference per instantiation keeps the count balanced.
        mod = sys.modules.get(type(self).__module__)
        if mod is not None and kwargs.get("instance_name") != "dummyInstance":
            _BORROWED_DICTS.append(mod.__dict__)
        from .. import __version__

        cls = self.block_class
        self.modelName = type(self).__name__
        self.description = type(self).description or cls.DESCRIPTION or (cls.__doc__ or "").strip().split("\n")[0]
        self.version = __version__
        t0, t1, h = getattr(cls, "DEFAULT_EXPERIMENT", (0.0, 10.0, 1e-3))
        self.default_experiment = DefaultExperiment(start_time=t0, stop_time=t1, step_size=h)
        overrides: dict[str, Any] = {}
        res = kwargs.get("resources")
        if res and os.path.isfile(os.path.join(res, PARAMS_RESOURCE)):
            with open(os.path.join(res, PARAMS_RESOURCE), encoding="utf-8") as f:
                overrides = json.load(f)
        self.block = cls(**overrides)
        self._t0 = 0.0
        self._initialized = False
        nin = sum(p.size for p in cls.INPUTS)
        nout = sum(p.size for p in cls.OUTPUTS)
        rparams = [p for p in cls.PARAMETERS if p.kind is float]
        npar = sum(p.size for p in rparams)
        self._buf = np.zeros(nin + nout + npar)
        self._p0 = nin + nout
        self._pvr: dict[int, tuple[str, int | None]] = {}
        self._units: dict[int, str] = {}
        self._other: dict[str, Any] = {}
        off = 0
        for group, store, caus in ((cls.INPUTS, self.block.u, Fmi2Causality.input),
                                   (cls.OUTPUTS, self.block.y, Fmi2Causality.output)):
            for port in group:
                view = self._buf[off:off + port.size]
                view[:] = port.start_array()
                store[port.name] = view
                for i, (nm, unit) in enumerate(zip(port.names(), port.element_units())):
                    self._reg(Real(nm, causality=caus, description=port.description,
                                   variability=Fmi2Variability.continuous,
                                   getter=_getter(self._buf, off + i), setter=_setter(self._buf, off + i)),
                              unit)
                off += port.size
        for prm in rparams:
            val = np.broadcast_to(np.asarray(self.block.p[prm.name], dtype=float), (prm.size,))
            self._buf[off:off + prm.size] = val
            var = Fmi2Variability.tunable if prm.tunable else Fmi2Variability.fixed
            for i, nm in enumerate(prm.names()):
                self._pvr[off + i] = (prm.name, (i + 1) if prm.size > 1 else None)
                self._reg(Real(nm, causality=Fmi2Causality.parameter, variability=var,
                               description=prm.description,
                               getter=_getter(self._buf, off + i), setter=_setter(self._buf, off + i)),
                          prm.unit)
            off += prm.size
        for kind, vcls in ((int, Integer), (bool, Boolean), (str, String)):
            for prm in cls.PARAMETERS:
                if prm.kind is kind:
                    v0 = self.block.p[prm.name]
                    self._other[prm.name] = prm.code(v0) if prm.choices is not None else v0
                    var = Fmi2Variability.tunable if prm.tunable else Fmi2Variability.fixed
                    self.register_variable(vcls(
                        prm.name, causality=Fmi2Causality.parameter, variability=var,
                        description=prm.fmi_description,
                        getter=(lambda n=prm.name: self._other[n]),
                        setter=(lambda v, n=prm.name: self._set_other(n, v))))

    # -- registration helpers ---------------------------------------------------
    def _reg(self, var: Real, unit: str) -> None:
        self.register_variable(var)
        self._units[var.value_reference] = unit

    def _set_other(self, name: str, value: Any) -> None:
        self._other[name] = value
        if self._initialized:
            self.block.set_param(name, value)

    # -- vectorised access --------------------------------------------------------
    def get_real(self, vrs):
        return self._buf[vrs].tolist()

    def set_real(self, vrs, values):
        self._buf[vrs] = values
        if self._initialized and vrs and max(vrs) >= self._p0:
            for vr in vrs:
                if vr in self._pvr:
                    self._apply_real_param(vr)

    def _apply_real_param(self, vr: int) -> None:
        name, idx = self._pvr[vr]
        self.block.set_param(name if idx is None else f"{name}[{idx}]", float(self._buf[vr]))

    # -- life cycle ------------------------------------------------------------------
    def setup_experiment(self, start_time, stop_time, tolerance):
        self._t0 = float(start_time)

    def exit_initialization_mode(self):
        try:
            for vr in self._pvr:
                self._apply_real_param(vr)
            for name, value in self._other.items():
                self.block.set_param(name, value)
            self.block.initialize(self._t0)
        except Exception as e:
            msg = f"initialize failed: {e}"
            self.log(f"{msg}\n{traceback.format_exc()}", Fmi2Status.error)
            # pythonfmu drops queued log messages and the exception text when a call
            # raises, so the host would only see "Fatal py exception encountered";
            # leave the message where a host can read it (mm_cosim's master does)
            write_error_note(self.resources, self.instance_name, msg)
            raise
        self._initialized = True

    def do_step(self, current_time, step_size):
        try:
            self.block.do_step(float(current_time), float(step_size))
        except Exception as e:
            self.log(f"do_step failed at t={current_time}: {e}\n{traceback.format_exc()}", Fmi2Status.error)
            return False
        return True

    # -- FMU state -------------------------------------------------------------------
    def _get_fmu_state(self):
        return {"buf": self._buf.tolist(), "other": dict(self._other), "block": self.block.get_state(),
                "init": self._initialized}

    def _set_fmu_state(self, state):
        self._buf[:] = state["buf"]
        self._other.update(state["other"])
        self.block.set_state(state["block"])
        # the block's u/y must stay views of the buffer
        off = 0
        for group, store in ((self.block_class.INPUTS, self.block.u), (self.block_class.OUTPUTS, self.block.y)):
            for port in group:
                store[port.name] = self._buf[off:off + port.size]
                off += port.size
        self._initialized = state["init"]

    # -- modelDescription ----------------------------------------------------------------
    def to_xml(self, model_options: dict[str, str] = dict()) -> Element:  # noqa: B006 - signature of base
        opts = {"canGetAndSetFMUstate": "true", "canSerializeFMUstate": "true", **model_options}
        root = super().to_xml(opts)
        units = sorted(set(self._units.values()))
        ud = Element("UnitDefinitions")
        for u in units:
            SubElement(ud, "Unit", {"name": u})
        cs_index = list(root).index(root.find("CoSimulation"))
        root.insert(cs_index + 1, ud)
        mv = root.find("ModelVariables")
        out_idx = []
        for i, sv in enumerate(mv.findall("ScalarVariable")):
            vr = int(sv.get("valueReference"))
            real = sv.find("Real")
            if real is not None and vr in self._units:
                real.set("unit", self._units[vr])
            if sv.get("causality") == "output":
                out_idx.append(i + 1)
        ms = root.find("ModelStructure")
        if out_idx:
            iu = SubElement(ms, "InitialUnknowns")
            for i in out_idx:
                SubElement(iu, "Unknown", {"index": str(i)})
        return root


ERROR_NOTE = "mm_error_{instance}.txt"


def write_error_note(resources: str | None, instance: str, message: str) -> None:
    """Write ``message`` to ``resources/mm_error_<instance>.txt`` (best effort)."""
    if not resources:
        return
    try:
        with open(os.path.join(resources, ERROR_NOTE.format(instance=instance)), "w", encoding="utf-8") as f:
            f.write(message)
    except OSError:  # a read-only resources folder: the FMI log still has the message
        pass


def read_error_note(resources: str | os.PathLike, instance: str) -> str | None:
    """The message left by :func:`write_error_note`, removed once read."""
    p = os.path.join(resources, ERROR_NOTE.format(instance=instance))
    try:
        with open(p, encoding="utf-8") as f:
            msg = f.read().strip()
        os.remove(p)
        return msg or None
    except OSError:
        return None


def _getter(buf: np.ndarray, i: int):
    return lambda: float(buf[i])


def _setter(buf: np.ndarray, i: int):
    def s(v):
        buf[i] = v
    return s
