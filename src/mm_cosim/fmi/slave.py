"""Thin pythonfmu adapter around a :class:`mm_cosim.blocks.Block`.

An FMU class is just::

    class PidController(BlockSlave):
        block_class = PID

pythonfmu provides the Python API and writes the modelDescription; the FMI functions are
the project's own C runtime (``mm_cosim/fmi/runtime``), which talks to this class
through the ``_mm_*`` methods below.

Variable layout (value references): all real inputs, then real outputs, then real
parameters, in declaration order, then integer, boolean and string parameters. Real
values live in one flat float64 buffer whose index equals the value reference, and
the block's ``u``/``y`` arrays are views into it; integer and boolean parameters live in
int32 buffers (index = value reference - base). The C runtime copies
``fmi2Get/Set{Real,Integer,Boolean}`` straight into these buffers and calls the block's
``do_step`` directly, so the FMI boundary builds no Python lists.

Parameter start values come from the block defaults, overridden by
``resources/mm_params.json`` (written by ``mm-cosim export --param``).
Call sequence (FMI 2.0 CS): instantiate -> set parameters/inputs -> setup_experiment ->
enter/exit initialization (block.initialize(t0) runs at exit) -> do_step* -> terminate.

ModelStructure: every output lists the inputs it depends on (``dependencies``). A block
may declare ``OUTPUT_DEPENDENCIES`` (``{output port: (input port, ...)}``, or ``True``
/ ``False`` for all / none), and so may the FMU class (``output_dependencies``); by
default every output depends on every input (direct feedthrough).
"""
from __future__ import annotations

import json
import os
from typing import Any, ClassVar
from xml.etree.ElementTree import Element, SubElement

import numpy as np
from pythonfmu import Fmi2Slave
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Causality, Fmi2Variability
from pythonfmu.variables import Boolean, Integer, Real, String

from ..blocks import Block

PARAMS_RESOURCE = "mm_params.json"


class BlockSlave(Fmi2Slave):
    """pythonfmu slave exposing a Block's ports and parameters (see module docstring)."""

    block_class: ClassVar[type[Block]]
    description: ClassVar[str | None] = None
    author = "mm_cosim"
    license = "BSD-3-Clause"

    #: ``{output port: (input ports...)}``, ``True`` (all inputs) or ``False`` (none);
    #: ``None``: the block's ``OUTPUT_DEPENDENCIES``, else all inputs
    output_dependencies: ClassVar[dict[str, tuple[str, ...]] | bool | None] = None

    def __init__(self, **kwargs: Any):
        super().__init__(**kwargs)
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
        self._ivr: dict[int, str] = {}
        self._bvr: dict[int, str] = {}
        self._svr: dict[int, str] = {}
        ints = [p for p in cls.PARAMETERS if p.kind is int]
        bools = [p for p in cls.PARAMETERS if p.kind is bool]
        self._ibuf = np.array([p.code(self.block.p[p.name]) if p.choices is not None else int(self.block.p[p.name])
                               for p in ints], dtype=np.int32)
        self._bbuf = np.array([bool(self.block.p[p.name]) for p in bools], dtype=np.int32)
        self._ibase = len(self.vars)
        for i, prm in enumerate(ints):
            self._ivr[self._reg_other(Integer, prm, getter=(lambda i=i: int(self._ibuf[i])),
                                      setter=(lambda v, i=i: self._ibuf.__setitem__(i, int(v))))] = prm.name
        self._bbase = len(self.vars)
        for i, prm in enumerate(bools):
            self._bvr[self._reg_other(Boolean, prm, getter=(lambda i=i: bool(self._bbuf[i])),
                                      setter=(lambda v, i=i: self._bbuf.__setitem__(i, bool(v))))] = prm.name
        for prm in cls.PARAMETERS:
            if prm.kind is str:
                self._other[prm.name] = self.block.p[prm.name]
                self._svr[self._reg_other(String, prm, getter=(lambda n=prm.name: self._other[n]),
                                          setter=(lambda v, n=prm.name: self._set_other(n, v)))] = prm.name

    # -- registration helpers ---------------------------------------------------
    def _reg(self, var: Real, unit: str) -> None:
        self.register_variable(var)
        self._units[var.value_reference] = unit

    def _reg_other(self, vcls, prm, getter, setter) -> int:
        var = Fmi2Variability.tunable if prm.tunable else Fmi2Variability.fixed
        v = vcls(prm.name, causality=Fmi2Causality.parameter, variability=var, description=prm.fmi_description,
                 getter=getter, setter=setter)
        self.register_variable(v)
        return v.value_reference

    def _set_other(self, name: str, value: Any) -> None:
        self._other[name] = value
        if self._initialized:
            self.block.set_param(name, value)

    # -- the C runtime's interface ---------------------------------------------------
    def _mm_layout(self):
        """(real buffer, integer buffer, its first value reference, boolean buffer, its
        first value reference, first real-parameter value reference, step function, log
        queue), read once per instance by the C runtime."""
        return (self._buf, self._ibuf, self._ibase, self._bbuf, self._bbase, self._p0,
                self.block.do_step, self.log_queue)

    def _mm_apply(self, kind: int, vrs) -> None:
        """Parameters set after initialisation (kind 0 Real, 1 Integer, 2 Boolean)."""
        if kind == 0:
            for vr in vrs:
                if vr in self._pvr:
                    self._apply_real_param(vr)
            return
        names, buf, base = ((self._ivr, self._ibuf, self._ibase) if kind == 1 else
                            (self._bvr, self._bbuf, self._bbase))
        for vr in vrs:
            v = buf[vr - base]
            self.block.set_param(names[vr], int(v) if kind == 1 else bool(v))

    def _mm_get_strings(self, vrs) -> list[str]:
        self._mm_strings = [str(self._other[self._svr[vr]]) for vr in vrs]  # kept: C holds pointers
        return self._mm_strings

    def _mm_set_strings(self, vrs, values) -> None:
        for vr, v in zip(vrs, values):
            self._set_other(self._svr[vr], v)

    # -- pythonfmu's list API (its builder reads start values through it) ----------------
    def get_real(self, vrs):
        return self._buf[vrs].tolist()

    def set_real(self, vrs, values):
        self._buf[vrs] = values
        if self._initialized and vrs and max(vrs) >= self._p0:
            self._mm_apply(0, vrs)

    def _apply_real_param(self, vr: int) -> None:
        name, idx = self._pvr[vr]
        self.block.set_param(name if idx is None else f"{name}[{idx}]", float(self._buf[vr]))

    # -- life cycle ------------------------------------------------------------------
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._t0 = float(start_time)

    def exit_initialization_mode(self):
        for vr in self._pvr:
            self._apply_real_param(vr)
        for vr in self._ivr:
            self._mm_apply(1, (vr,))
        for vr in self._bvr:
            self._mm_apply(2, (vr,))
        for name, value in self._other.items():
            self.block.set_param(name, value)
        self.block.initialize(self._t0)
        self._initialized = True

    def do_step(self, current_time, step_size):
        self.block.do_step(float(current_time), float(step_size))
        return True

    # -- FMU state -------------------------------------------------------------------
    def _get_fmu_state(self):
        return {"buf": self._buf.tolist(), "ibuf": self._ibuf.tolist(), "bbuf": self._bbuf.tolist(),
                "other": dict(self._other), "block": self.block.get_state(), "init": self._initialized}

    def _set_fmu_state(self, state):
        # in place: the C runtime and the block's u/y hold these buffers
        self._buf[:] = state["buf"]
        self._ibuf[:] = state["ibuf"]
        self._bbuf[:] = state["bbuf"]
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
        self._write_dependencies(ms, mv)
        if out_idx:
            iu = SubElement(ms, "InitialUnknowns")
            for i in out_idx:
                SubElement(iu, "Unknown", {"index": str(i)})
        return root


    def _dependencies(self) -> dict[str, tuple[str, ...]]:
        """Output port -> the input ports it depends on (see the module docstring)."""
        cls = self.block_class
        ins = tuple(p.name for p in cls.INPUTS)
        dec = type(self).output_dependencies
        if dec is None:
            dec = getattr(cls, "OUTPUT_DEPENDENCIES", None)
        if dec is None or dec is True:
            return {p.name: ins for p in cls.OUTPUTS}
        if dec is False:
            return {p.name: () for p in cls.OUTPUTS}
        bad = [n for n in dec if n not in {p.name for p in cls.OUTPUTS}]
        bad += [n for deps in dec.values() for n in deps if n not in ins]
        if bad:
            raise ValueError(f"{cls.__name__}: OUTPUT_DEPENDENCIES names unknown ports {bad}")
        return {p.name: tuple(dec.get(p.name, ())) for p in cls.OUTPUTS}

    def _write_dependencies(self, ms: Element, mv: Element) -> None:
        """``dependencies`` (1-based ScalarVariable indices of inputs) on every output."""
        index: dict[str, list[int]] = {}
        names = {sv.get("name"): i + 1 for i, sv in enumerate(mv.findall("ScalarVariable"))}
        for port in self.block_class.INPUTS + self.block_class.OUTPUTS:
            index[port.name] = [names[n] for n in port.names()]
        deps = self._dependencies()
        out_of = {i: p.name for p in self.block_class.OUTPUTS for i in index[p.name]}
        outs = ms.find("Outputs")
        for u in outs.findall("Unknown") if outs is not None else []:
            port = out_of.get(int(u.get("index")))
            if port is not None:
                u.set("dependencies", " ".join(str(i) for n in deps[port] for i in index[n]))


ERROR_NOTE = "mm_error_{instance}.txt"


def read_error_note(resources: str | os.PathLike, instance: str) -> str | None:
    """A message left in ``resources/mm_error_<instance>.txt`` by FMUs built before the
    project's runtime (whose pythonfmu binary lost exception texts), removed once read.
    FMUs with the project's runtime report errors through the FMI logger instead."""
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
