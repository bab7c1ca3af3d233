"""``pack``: a self-contained ``.ssp`` that other SSP tools run as our master does.

What the archive holds, so that FMPy, libcosim and OMSimulator apply the same values:

* one FMU per component, ``resources/<component>.fmu``, whose modelDescription start values
  (and, for mm_cosim blocks, ``resources/mm_params.json``, read when the FMU is
  instantiated) are the applied parameters: a tool that sets nothing (FMPy
  ``simulate_ssp``) or skips a type (OMSimulator skips ``ssv:String``) still runs the set;
* the applied parameters again as inline component ``ssd:ParameterBindings`` (libcosim
  applies inline component bindings but not system-level ``source="X.ssv"`` ones); every
  system-level binding is dropped, its values are inline;
* ``org.openmodelica`` (``oms:FixedStepMaster``, the root system's first annotation: OMSimulator
  refuses the file otherwise) and ``com.opensimulationplatform`` (``osp:FixedStepAlgorithm``
  in the DefaultExperiment, libcosim's step size) beside the ``org.mm-cosim.*`` ones;
* ``org.mm-cosim.pack``: which set and ``--param`` values were applied.

The other ``.ssv`` files are kept (our master can still apply one over the packed values).
"""
from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Any, Mapping

from ..errors import ConfigError

SSD_NS = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC_NS = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV_NS = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
MM_NS = "urn:mm-cosim:ssp:1"
OMS_NS = "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd"
OSP_NS = "http://opensimulationplatform.com/SSP/OSPAnnotations"
PARAMS_RESOURCE = "resources/mm_params.json"


def _q(ns: str, tag: str) -> str:
    return f"{{{ns}}}{tag}"


def applied_parameters(ex, ssv=None, params: Mapping[str, Any] | None = None) -> dict[str, dict[str, tuple]]:
    """``{unit: {variable: (type, value)}}``: every value our master would apply (component
    bindings, system bindings, ``ssv``, ``params``; later wins), type-checked."""
    out: dict[str, dict[str, tuple]] = {}
    for u, vi, val, _name, _src in ex.check_parameters(ex.collect_parameters(ssv, params)):
        out.setdefault(u.name, {})[vi.name] = (vi.type, val)
    return out


def _fmt(typ: str, val: Any) -> str:
    if typ == "Real":
        return repr(float(val))
    if typ == "Boolean":
        return "true" if val else "false"
    if typ in ("Integer", "Enumeration"):
        return str(int(val))
    return str(val)


def _retarget_fmu(src: Path, values: dict[str, tuple]) -> bytes:
    """The FMU ``src`` as zip bytes with ``values`` as its start values."""
    import io

    from lxml import etree

    buf = io.BytesIO()
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zout:
        md = etree.fromstring(zin.read("modelDescription.xml"))
        starts: dict[str, str] = {}
        for sv in md.iter("ScalarVariable"):
            name = sv.get("name")
            typed = next((c for c in sv if c.tag in ("Real", "Integer", "Boolean", "String", "Enumeration")),
                         None)
            if typed is None:
                continue
            if name in values:
                typed.set("start", _fmt(*values[name]))
                if sv.get("initial") == "calculated":  # a start value needs exact/approx
                    sv.set("initial", "exact")
            if typed.get("start") is not None:
                starts[name] = typed.get("start")
        names = set(zin.namelist())
        mm_params = None
        if PARAMS_RESOURCE in names:
            mm_params = json.loads(zin.read(PARAMS_RESOURCE) or b"{}")
            kinds = {sv.get("name"): next((c.tag for c in sv), "Real") for sv in md.iter("ScalarVariable")}
            for var, (typ, val) in values.items():
                base = var.split("[")[0]
                if "[" in var:  # a vector parameter: the block takes the whole vector
                    n = sum(1 for k in starts if k.startswith(base + "[") and k.split("[")[0] == base)
                    mm_params[base] = [float(starts[f"{base}[{i}]"]) for i in range(1, n + 1)]
                elif kinds.get(var) == "Real":
                    mm_params[base] = float(val)
                else:
                    mm_params[base] = val
        for info in zin.infolist():
            if info.filename == "modelDescription.xml":
                data = etree.tostring(md, xml_declaration=True, encoding="UTF-8", pretty_print=False)
            elif info.filename == PARAMS_RESOURCE and mm_params is not None:
                data = json.dumps(mm_params, indent=1).encode()
            else:
                data = zin.read(info.filename)
            zout.writestr(info, data)
    return buf.getvalue()


def _binding_element(values: dict[str, tuple], name: str):
    from lxml import etree

    pbs = etree.Element(_q(SSD_NS, "ParameterBindings"), nsmap={"ssd": SSD_NS, "ssv": SSV_NS})
    pb = etree.SubElement(pbs, _q(SSD_NS, "ParameterBinding"))
    pv = etree.SubElement(pb, _q(SSD_NS, "ParameterValues"))
    ps = etree.SubElement(pv, _q(SSV_NS, "ParameterSet"), version="1.0", name=name)
    prms = etree.SubElement(ps, _q(SSV_NS, "Parameters"))
    for var, (typ, val) in values.items():
        p = etree.SubElement(prms, _q(SSV_NS, "Parameter"), name=var)
        t = {"Enumeration": "Integer"}.get(typ, typ)
        etree.SubElement(p, _q(SSV_NS, t), value=_fmt(typ, val))
    return pbs


def _annotation(type_: str, child):
    from lxml import etree

    a = etree.Element(_q(SSC_NS, "Annotation"), type=type_, nsmap={"ssc": SSC_NS})
    a.append(child)
    return a


def _oms_annotation(step: float):
    from lxml import etree

    anns = etree.Element(_q(OMS_NS, "Annotations"), nsmap={"oms": OMS_NS})
    si = etree.SubElement(anns, _q(OMS_NS, "SimulationInformation"))
    etree.SubElement(si, _q(OMS_NS, "FixedStepMaster"), description="oms-ma", stepSize=repr(float(step)),
                     absoluteTolerance="0.0001", relativeTolerance="0.0001")
    return _annotation("org.openmodelica", anns)


def _osp_annotation(step: float):
    from lxml import etree

    alg = etree.Element(_q(OSP_NS, "Algorithm"), nsmap={"osp": OSP_NS})
    etree.SubElement(alg, _q(OSP_NS, "FixedStepAlgorithm"), baseStepSize=repr(float(step)))
    return _annotation("com.opensimulationplatform", alg)


def _annotations_of(el):
    """``el``'s ssd:Annotations, created (as its last child) when missing."""
    from lxml import etree

    an = el.find(_q(SSD_NS, "Annotations"))
    if an is None:
        an = etree.SubElement(el, _q(SSD_NS, "Annotations"))
    return an


def pack(ssp, output, *, ssv=None, params: Mapping[str, Any] | None = None,
         stop_time: float | None = None, step: float | None = None) -> Path:
    """Write ``output`` (.ssp): see the module docstring. Returns the path."""
    from lxml import etree

    from .master import load
    from .ssp import load_ssp

    out = Path(output)
    if out.suffix.lower() != ".ssp":
        raise ConfigError("output must end in .ssp", element=str(out))
    pkg = load_ssp(ssp)
    de = pkg.ssd.default_experiment
    h = step or de.step or 1e-3
    t_stop = stop_time if stop_time is not None else (de.stop_time or 1.0)
    ex = load(pkg, stop_time=t_stop, step=h)  # resolves (builds) every FMU, checks the wiring
    values = applied_parameters(ex, ssv, params)
    set_name = None if ssv is None else (getattr(ssv, "name", None) or Path(str(ssv)).stem)

    old_root = etree.parse(str(pkg.ssd.path)).getroot()  # noqa: S320 - our own input file
    # one root declaring every prefix used (tools matching on "oms:"/"ssv:" names need them)
    nsmap = {**old_root.nsmap, "ssd": SSD_NS, "ssc": SSC_NS, "ssv": SSV_NS, "mm": MM_NS,
             "oms": OMS_NS, "osp": OSP_NS}
    root = etree.Element(old_root.tag, attrib=dict(old_root.attrib), nsmap=nsmap)
    root.text = old_root.text
    for c in list(old_root):
        root.append(c)
    fmus: dict[str, bytes] = {}

    def walk(system_el, prefix: str):
        for pbs in system_el.findall(_q(SSD_NS, "ParameterBindings")):
            system_el.remove(pbs)  # their values are inline in the components now
        els = system_el.find(_q(SSD_NS, "Elements"))
        for e in (list(els) if els is not None else []):
            if e.tag == _q(SSD_NS, "System"):
                walk(e, prefix + e.get("name") + ".")
            elif e.tag == _q(SSD_NS, "Component"):
                path = prefix + e.get("name")
                unit = ex.by_name.get(path)
                for pbs in e.findall(_q(SSD_NS, "ParameterBindings")):
                    e.remove(pbs)
                vals = values.get(path, {})
                if vals:
                    pos = 0
                    for i, c in enumerate(e):
                        if c.tag in (_q(SSD_NS, "Connectors"), _q(SSD_NS, "ElementGeometry")):
                            pos = i + 1
                    e.insert(pos, _binding_element(vals, f"{path}_applied"))
                if unit is not None and unit.fmu_path is not None:
                    rel = f"resources/{path}.fmu"
                    fmus[rel] = _retarget_fmu(Path(unit.fmu_path), vals)
                    e.set("source", rel)

    system = root.find(_q(SSD_NS, "System"))
    walk(system, "")
    an = _annotations_of(system)
    for old in an.findall(_q(SSC_NS, "Annotation")):
        if old.get("type") in ("org.openmodelica", "org.mm-cosim.pack"):
            an.remove(old)
    an.insert(0, _oms_annotation(h))
    info = etree.Element(_q(MM_NS, "Packed"), nsmap={"mm": MM_NS})
    if set_name:
        info.set("parameterSet", set_name)
    if params:
        info.set("params", json.dumps(dict(params), default=str))
    an.append(_annotation("org.mm-cosim.pack", info))

    dex = root.find(_q(SSD_NS, "DefaultExperiment"))
    if dex is None:
        dex = etree.SubElement(root, _q(SSD_NS, "DefaultExperiment"))
    dex.set("startTime", repr(float(de.start_time or 0.0)))
    dex.set("stopTime", repr(float(t_stop)))
    dan = _annotations_of(dex)
    for old in dan.findall(_q(SSC_NS, "Annotation")):
        if old.get("type") == "com.opensimulationplatform":
            dan.remove(old)
    dan.insert(0, _osp_annotation(h))
    if step is not None:  # our own experiment annotation carries the step too
        for el in dan.iter(_q(MM_NS, "Experiment")):
            el.set("step", repr(float(h)))
    etree.cleanup_namespaces(root)
    ssd_bytes = etree.tostring(root, xml_declaration=True, encoding="UTF-8")

    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".ssp.tmp")
    ssd_rel = Path(pkg.ssd.path).resolve().relative_to(pkg.root.resolve()).as_posix()
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("SystemStructure.ssd", ssd_bytes)
        for f in sorted(pkg.root.rglob("*")):
            rel = f.relative_to(pkg.root).as_posix()
            if f.is_file() and rel != ssd_rel and f.suffix.lower() in (".ssv", ".ssm", ".ssb", ".md", ".txt"):
                zf.write(f, rel)
        for rel, data in sorted(fmus.items()):
            zf.writestr(rel, data)
    tmp.replace(out)
    return out
