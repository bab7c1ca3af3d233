"""Write SSD files from Python (tests, benchmarks, generated scenarios).

    w = SsdWriter("ring", stop_time=2.0, step=1e-3)
    w.component("a", "resources/ring_block.fmu", outputs={"y[1]": "1"}, inputs={"u[1]": "1"})
    w.connect("a.y[1]", "b.u[1]", factor=2.0)
    w.write("ssp/ring")            # -> ssp/ring/SystemStructure.ssd

Nested systems: ``sub = w.system("sub", inputs=..., outputs=...)`` returns a writer for
the inner system with the same ``component``/``connect`` methods; ``connect`` with a
bare connector name (no dot) means the enclosing system's own connector.
"""
from __future__ import annotations

import os
from pathlib import Path
from xml.sax.saxutils import quoteattr

NS = ('xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" '
      'xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon" '
      'xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" '
      'xmlns:ssm="http://ssp-standard.org/SSP1/SystemStructureParameterMapping" '
      'xmlns:mm="urn:mm-cosim:ssp:1"')


def _q(v) -> str:
    return quoteattr(str(v))


def _connectors(inputs: dict, outputs: dict, indent: str) -> list[str]:
    """``{name: unit}``; a unit ``"Integer"`` or ``"Boolean"`` declares that type instead."""
    out = []
    for kind, d in (("input", inputs), ("output", outputs)):
        for n, unit in (d or {}).items():
            if unit in ("Integer", "Boolean", "String"):
                out.append(f'{indent}<ssd:Connector name={_q(n)} kind="{kind}"><ssc:{unit}/></ssd:Connector>')
                continue
            u = f" unit={_q(unit)}" if unit else ""
            out.append(f'{indent}<ssd:Connector name={_q(n)} kind="{kind}"><ssc:Real{u}/></ssd:Connector>')
    return out


class _SystemWriter:
    def __init__(self, name: str, inputs=None, outputs=None):
        self.name = name
        self.inputs, self.outputs = dict(inputs or {}), dict(outputs or {})
        self._elements: list = []
        self._connections: list[str] = []
        self._bindings: list[str] = []
        self._annotations: list[str] = []

    def component(self, name: str, source: str, *, inputs=None, outputs=None, params: dict | None = None,
                  step_multiple: int | None = None, parameter_source: str | None = None) -> "_SystemWriter":
        self._elements.append(("c", name, source, dict(inputs or {}), dict(outputs or {}), params,
                               step_multiple, parameter_source))
        return self

    def system(self, name: str, *, inputs=None, outputs=None) -> "_SystemWriter":
        s = _SystemWriter(name, inputs, outputs)
        self._elements.append(("s", s))
        return s

    def connect(self, start: str, end: str, *, factor: float | None = None, offset: float | None = None):
        def split(x):
            return x.split(".", 1) if "." in x.split("[")[0] else (None, x)

        (a, ac), (b, bc) = split(start), split(end)
        attrs = (f"startElement={_q(a)} " if a else "") + f"startConnector={_q(ac)} " + \
                (f"endElement={_q(b)} " if b else "") + f"endConnector={_q(bc)}"
        if factor is None and offset is None:
            self._connections.append(f"<ssd:Connection {attrs}/>")
        else:
            self._connections.append(
                f"<ssd:Connection {attrs}><ssc:LinearTransformation factor={_q(factor if factor is not None else 1.0)}"
                f" offset={_q(offset if offset is not None else 0.0)}/></ssd:Connection>")
        return self

    def bind(self, source: str | None = None, params: dict | None = None, *, prefix: str = "",
             mapping: str | None = None):
        """System-level ParameterBinding (names ``comp.var``) from a file or inline values."""
        self._bindings.append(_binding(source, params, prefix, mapping))
        return self

    def annotate(self, xml: str):
        self._annotations.append(xml)
        return self

    def _xml(self, ind: str) -> list[str]:
        L = [f"{ind}<ssd:System name={_q(self.name)}>"]
        if self.inputs or self.outputs:
            L += [f"{ind}  <ssd:Connectors>", *_connectors(self.inputs, self.outputs, ind + "    "),
                  f"{ind}  </ssd:Connectors>"]
        if self._bindings:  # schema order: Connectors, ParameterBindings, Elements, Connections
            L += [f"{ind}  <ssd:ParameterBindings>", *[f"{ind}    {b}" for b in self._bindings],
                  f"{ind}  </ssd:ParameterBindings>"]
        L.append(f"{ind}  <ssd:Elements>")
        for e in self._elements:
            if e[0] == "s":
                L += e[1]._xml(ind + "    ")
                continue
            _, name, source, ins, outs, params, mult, psrc = e
            L.append(f'{ind}    <ssd:Component name={_q(name)} source={_q(source)} '
                     f'type="application/x-fmu-sharedlibrary">')
            if ins or outs:
                L += [f"{ind}      <ssd:Connectors>", *_connectors(ins, outs, ind + "        "),
                      f"{ind}      </ssd:Connectors>"]
            if params or psrc:
                L.append(f"{ind}      <ssd:ParameterBindings>{_binding(psrc, params, '', None)}"
                         f"</ssd:ParameterBindings>")
            if mult:
                L.append(f'{ind}      <ssd:Annotations><ssc:Annotation type="org.mm-cosim.component">'
                         f'<mm:Rate stepMultiple="{int(mult)}"/></ssc:Annotation></ssd:Annotations>')
            L.append(f"{ind}    </ssd:Component>")
        L.append(f"{ind}  </ssd:Elements>")
        if self._connections:
            L += [f"{ind}  <ssd:Connections>", *[f"{ind}    {c}" for c in self._connections],
                  f"{ind}  </ssd:Connections>"]
        if self._annotations:
            L += [f"{ind}  <ssd:Annotations>", *[f"{ind}    {a}" for a in self._annotations],
                  f"{ind}  </ssd:Annotations>"]
        L.append(f"{ind}</ssd:System>")
        return L


def _value_xml(v) -> str:
    if isinstance(v, bool):
        return f'<ssv:Boolean value="{str(v).lower()}"/>'
    if isinstance(v, int):
        return f'<ssv:Integer value="{v}"/>'
    if isinstance(v, float):
        return f'<ssv:Real value="{v!r}"/>'
    return f"<ssv:String value={_q(v)}/>"


def parameter_set_xml(params: dict, name: str = "parameters", standalone: bool = False) -> str:
    body = "".join(f"<ssv:Parameter name={_q(k)}>{_value_xml(v)}</ssv:Parameter>" for k, v in params.items())
    ns = ' xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"' if standalone else ""
    head = '<?xml version="1.0" encoding="UTF-8"?>\n' if standalone else ""
    return f'{head}<ssv:ParameterSet version="1.0" name={_q(name)}{ns}><ssv:Parameters>{body}</ssv:Parameters></ssv:ParameterSet>'


def _binding(source, params, prefix, mapping) -> str:
    attrs = (f" source={_q(source)}" if source else "") + (f" prefix={_q(prefix)}" if prefix else "")
    inner = ""
    if params and not source:
        inner += f"<ssd:ParameterValues>{parameter_set_xml(params)}</ssd:ParameterValues>"
    if mapping:
        inner += f"<ssd:ParameterMapping source={_q(mapping)}/>"
    return f"<ssd:ParameterBinding{attrs}>{inner}</ssd:ParameterBinding>"


class SsdWriter(_SystemWriter):
    """The root system plus the DefaultExperiment (see the module docstring)."""

    def __init__(self, name: str, *, start_time: float = 0.0, stop_time: float | None = None,
                 step: float | None = None, algorithm: str | None = None, units_xml: str = ""):
        super().__init__(name)
        self.start_time, self.stop_time, self.step, self.algorithm = start_time, stop_time, step, algorithm
        self.units_xml = units_xml

    def to_string(self) -> str:
        L = ['<?xml version="1.0" encoding="UTF-8"?>',
             f'<ssd:SystemStructureDescription version="1.0" name={_q(self.name)} {NS}>']
        L += self._xml("  ")
        if self.units_xml:
            L.append(f"  <ssd:Units>{self.units_xml}</ssd:Units>")
        stop = f" stopTime={_q(self.stop_time)}" if self.stop_time is not None else ""
        exp = ""
        if self.step is not None or self.algorithm:
            a = (f" step={_q(self.step)}" if self.step is not None else "") + \
                (f" algorithm={_q(self.algorithm)}" if self.algorithm else "")
            exp = (f'<ssd:Annotations><ssc:Annotation type="org.mm-cosim.experiment"><mm:Experiment{a}/>'
                   f"</ssc:Annotation></ssd:Annotations>")
        L.append(f"  <ssd:DefaultExperiment startTime={_q(self.start_time)}{stop}>{exp}</ssd:DefaultExperiment>")
        L.append("</ssd:SystemStructureDescription>")
        return "\n".join(L) + "\n"

    def write(self, folder: str | os.PathLike) -> Path:
        d = Path(folder)
        d.mkdir(parents=True, exist_ok=True)
        p = d / "SystemStructure.ssd"
        p.write_text(self.to_string(), encoding="utf-8")
        return p
