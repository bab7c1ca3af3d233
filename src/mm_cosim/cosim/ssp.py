"""SSP 1.0 files parsed into typed description classes (no runtime state here).

Classes are named after the XML elements (``SystemStructureDescription``, ``System``,
``Component``, ``Connector``, ``Connection``, ``ParameterBinding``, ``ParameterSet``,
``ParameterMapping``, ``Unit``). Namespaces are matched by local name, so files written
by other tools with other prefixes load too.

mm_cosim extensions (all inside ``ssc:Annotation`` elements, ignored by other tools):

* ``org.mm-cosim.experiment`` on ``ssd:DefaultExperiment``:
  ``<mm:Experiment step="0.001" algorithm="jacobi"/>`` (step in s).
* ``org.mm-cosim.experiment`` on an ``ssv:ParameterSet``: ``<mm:Experiment stopTime="50"/>``,
  the stop time of the condition the set describes (used when no stop time is given).
* ``org.mm-cosim.component`` on a component: ``<mm:Rate stepMultiple="10"/>`` (the unit
  steps every 10 master steps, with step 10*h).
* ``org.mm-cosim.metrics`` on the root system: tracking target and metrics (see
  ``docs/CONTRIBUTING.md``).

``load_ssp(path)`` accepts an unpacked folder (with ``SystemStructure.ssd``), a ``.ssd``
file or a ``.ssp`` zip (extracted to a temporary folder; members escaping it are refused).
"""
from __future__ import annotations

import hashlib
import os
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

from lxml import etree

from ..errors import ConfigError

SSD_NAME = "SystemStructure.ssd"
MM_NS = "urn:mm-cosim:ssp:1"


# -- description classes -----------------------------------------------------------------
@dataclass(frozen=True)
class LinearTransformation:
    """``y = factor * x + offset`` applied on a connection or a parameter mapping."""

    factor: float = 1.0
    offset: float = 0.0


@dataclass(frozen=True)
class Connector:
    name: str
    kind: str  # input | output | parameter | calculatedParameter | inout
    type: str = "Real"  # Real | Integer | Boolean | String | Enumeration | Binary
    unit: str | None = None
    line: int | None = None


@dataclass(frozen=True)
class Connection:
    """``start_element``/``end_element`` None means the enclosing system's own connector."""

    start_element: str | None
    start_connector: str
    end_element: str | None
    end_connector: str
    transformation: LinearTransformation | None = None
    line: int | None = None

    def describe(self) -> str:
        a = f"{self.start_element}.{self.start_connector}" if self.start_element else self.start_connector
        b = f"{self.end_element}.{self.end_connector}" if self.end_element else self.end_connector
        return f"{a} -> {b}"


@dataclass(frozen=True)
class Parameter:
    name: str
    type: str  # Real | Integer | Boolean | String
    value: object
    unit: str | None = None


@dataclass(frozen=True)
class ParameterSet:
    name: str
    parameters: tuple[Parameter, ...]
    source: str  # file the set came from (or the SSD for inline sets)
    stop_time: float | None = None  # org.mm-cosim.experiment annotation of the set, if any


@dataclass(frozen=True)
class MappingEntry:
    source: str
    target: str
    transformation: LinearTransformation | None = None


@dataclass(frozen=True)
class ParameterMapping:
    entries: tuple[MappingEntry, ...]
    source: str


@dataclass(frozen=True)
class ParameterBinding:
    """Values (from ``source`` or inline) applied to the element's connectors; names
    start with ``prefix`` (stripped), an optional mapping renames/scales them first."""

    values: ParameterSet
    prefix: str = ""
    mapping: ParameterMapping | None = None


@dataclass(frozen=True)
class Annotation:
    type: str
    element: object  # the lxml element (read-only use)


@dataclass(frozen=True)
class Component:
    name: str
    source: str
    type: str
    connectors: tuple[Connector, ...]
    parameter_bindings: tuple[ParameterBinding, ...] = ()
    step_multiple: int = 1
    line: int | None = None


@dataclass(frozen=True)
class System:
    name: str
    elements: tuple["Component | System", ...]
    connectors: tuple[Connector, ...]
    connections: tuple[Connection, ...]
    parameter_bindings: tuple[ParameterBinding, ...] = ()
    annotations: tuple[Annotation, ...] = ()
    line: int | None = None

    def element(self, name: str) -> "Component | System | None":
        for e in self.elements:
            if e.name == name:
                return e
        return None


@dataclass(frozen=True)
class Unit:
    """An SSD unit definition: SI exponents plus factor/offset to the SI base."""

    name: str
    exponents: tuple[int, ...]  # kg, m, s, A, K, mol, cd, rad
    factor: float = 1.0
    offset: float = 0.0


@dataclass(frozen=True)
class DefaultExperiment:
    start_time: float | None = None
    stop_time: float | None = None
    step: float | None = None
    algorithm: str | None = None


@dataclass(frozen=True)
class SystemStructureDescription:
    name: str
    version: str
    system: System
    default_experiment: DefaultExperiment
    units: dict[str, Unit] = field(default_factory=dict)
    path: str = ""


@dataclass
class SspPackage:
    """A loaded SSP: the description plus where its files live."""

    ssd: SystemStructureDescription
    root: Path  # folder holding SystemStructure.ssd (extracted for zips)
    origin: Path  # what the user named (folder, .ssd or .ssp)
    sha256: str
    _tmp: object = None  # TemporaryDirectory kept alive for extracted zips

    @property
    def name(self) -> str:
        return self.ssd.name

    def resolve(self, source: str) -> Path:
        return (self.root / source).resolve()

    def parameter_set_files(self) -> list[Path]:
        return sorted(self.root.glob("*.ssv"))


# -- XML helpers -------------------------------------------------------------------------
def _local(tag) -> str:
    return etree.QName(tag).localname if isinstance(tag, str) else ""


def _children(el, name: str):
    return [c for c in el if _local(c.tag) == name]


def _child(el, name: str):
    for c in el:
        if _local(c.tag) == name:
            return c
    return None


def _parse_xml(path: Path, what: str):
    try:
        parser = etree.XMLParser(resolve_entities=False, no_network=True, huge_tree=False)
        return etree.parse(str(path), parser).getroot()
    except OSError as e:
        raise ConfigError(f"cannot read {what}: {e}", source=str(path)) from e
    except etree.XMLSyntaxError as e:
        raise ConfigError(f"malformed XML ({what}): {e.msg} (line {e.lineno})", source=str(path)) from e


def _float(el, attr: str, src: str, default=None) -> float | None:
    v = el.get(attr)
    if v is None:
        return default
    try:
        return float(v)
    except ValueError:
        raise ConfigError(f"attribute {attr}={v!r} is not a number (line {el.sourceline})",
                          source=src, element=_local(el.tag)) from None


def _req(el, attr: str, src: str) -> str:
    v = el.get(attr)
    if v is None or v == "":
        raise ConfigError(f"missing attribute '{attr}' (line {el.sourceline})", source=src,
                          element=_local(el.tag))
    return v


def _transformation(el, src: str) -> LinearTransformation | None:
    lt = _child(el, "LinearTransformation")
    if lt is None:
        return None
    return LinearTransformation(_float(lt, "factor", src, 1.0), _float(lt, "offset", src, 0.0))


_TYPES = ("Real", "Integer", "Boolean", "String", "Enumeration", "Binary")


def _connector(el, src: str) -> Connector:
    name = _req(el, "name", src)
    kind = el.get("kind", "")
    if kind not in ("input", "output", "parameter", "calculatedParameter", "inout", "structuralParameter"):
        raise ConfigError(f"connector '{name}' has invalid kind {kind!r} (line {el.sourceline})",
                          source=src, element=name)
    typ, unit = "Real", None
    for t in el:
        if _local(t.tag) in _TYPES:
            typ, unit = _local(t.tag), t.get("unit")
            break
    return Connector(name, kind, typ, unit, el.sourceline)


# -- SSV / SSM ---------------------------------------------------------------------------
def _parameter_set(el, src: str) -> ParameterSet:
    params = []
    pars = _child(el, "Parameters")
    for p in (_children(pars, "Parameter") if pars is not None else []):
        name = _req(p, "name", src)
        typ = val = unit = None
        for t in p:
            ln = _local(t.tag)
            if ln in ("Real", "Integer", "Boolean", "String", "Enumeration"):
                typ, raw, unit = ln, t.get("value"), t.get("unit")
                if raw is None:
                    raise ConfigError(f"parameter '{name}' has no value (line {t.sourceline})",
                                      source=src, element=name)
                try:
                    val = (float(raw) if ln == "Real" else int(raw) if ln == "Integer"
                           else raw.strip().lower() in ("true", "1") if ln == "Boolean" else raw)
                except ValueError:
                    raise ConfigError(f"parameter '{name}': bad {ln} value {raw!r} (line {t.sourceline})",
                                      source=src, element=name) from None
                if ln == "Boolean" and raw.strip().lower() not in ("true", "false", "1", "0"):
                    raise ConfigError(f"parameter '{name}': bad Boolean value {raw!r}", source=src,
                                      element=name)
                break
        if typ is None:
            raise ConfigError(f"parameter '{name}' has no typed value (line {p.sourceline})",
                              source=src, element=name)
        params.append(Parameter(name, typ, val, unit))
    stop = None
    for a in _annotations(el):
        if a.type == "org.mm-cosim.experiment":
            for x in a.element.iter():
                if _local(x.tag) == "Experiment":
                    stop = _float(x, "stopTime", src)
    return ParameterSet(el.get("name", Path(src).stem), tuple(params), src, stop)


def load_ssv(path: str | os.PathLike) -> ParameterSet:
    """Parse a ``.ssv`` parameter set file."""
    path = Path(path)
    root = _parse_xml(path, "parameter set")
    if _local(root.tag) != "ParameterSet":
        raise ConfigError(f"root element is {_local(root.tag)}, expected ssv:ParameterSet", source=str(path))
    return _parameter_set(root, str(path))


def load_ssm(path: str | os.PathLike) -> ParameterMapping:
    """Parse a ``.ssm`` parameter mapping file."""
    path = Path(path)
    root = _parse_xml(path, "parameter mapping")
    if _local(root.tag) != "ParameterMapping":
        raise ConfigError(f"root element is {_local(root.tag)}, expected ssm:ParameterMapping",
                          source=str(path))
    return _mapping(root, str(path))


def _mapping(el, src: str) -> ParameterMapping:
    entries = [MappingEntry(_req(e, "source", src), _req(e, "target", src), _transformation(e, src))
               for e in _children(el, "MappingEntry")]
    return ParameterMapping(tuple(entries), src)


def _bindings(el, root: Path, src: str) -> tuple[ParameterBinding, ...]:
    pbs = _child(el, "ParameterBindings")
    out = []
    for b in (_children(pbs, "ParameterBinding") if pbs is not None else []):
        prefix = b.get("prefix", "")
        source = b.get("source")
        if source:
            f = _safe_join(root, source, src)
            if not f.is_file():
                raise ConfigError(f"parameter set file '{source}' not found (line {b.sourceline})",
                                  source=src, element="ParameterBinding")
            values = load_ssv(f)
        else:
            pv = _child(b, "ParameterValues")
            ps = _child(pv, "ParameterSet") if pv is not None else None
            if ps is None:
                raise ConfigError(f"ParameterBinding without source or inline ParameterSet "
                                  f"(line {b.sourceline})", source=src, element="ParameterBinding")
            values = _parameter_set(ps, src)
        mapping = None
        pm = _child(b, "ParameterMapping")
        if pm is not None:
            if pm.get("source"):
                f = _safe_join(root, pm.get("source"), src)
                if not f.is_file():
                    raise ConfigError(f"parameter mapping file '{pm.get('source')}' not found",
                                      source=src, element="ParameterMapping")
                mapping = load_ssm(f)
            else:
                inner = _child(pm, "ParameterMapping")
                mapping = _mapping(inner if inner is not None else pm, src)
        out.append(ParameterBinding(values, prefix, mapping))
    return tuple(out)


def _safe_join(root: Path, rel: str, src: str) -> Path:
    p = (root / rel).resolve()
    if not p.is_relative_to(root.resolve()):
        raise ConfigError(f"path '{rel}' points outside the SSP folder", source=src, element=rel)
    return p


# -- SSD ---------------------------------------------------------------------------------
def _annotations(el) -> tuple[Annotation, ...]:
    an = _child(el, "Annotations")
    if an is None:
        return ()
    return tuple(Annotation(a.get("type", ""), a) for a in _children(an, "Annotation"))


def _system(el, root: Path, src: str) -> System:
    name = _req(el, "name", src)
    elements: list = []
    els = _child(el, "Elements")
    seen: set[str] = set()
    for e in (list(els) if els is not None else []):
        ln = _local(e.tag)
        if ln == "Component":
            item = _component(e, root, src)
        elif ln == "System":
            item = _system(e, root, src)
        elif ln in ("SignalDictionaryReference",):
            continue
        else:
            continue
        if item.name in seen:
            raise ConfigError(f"duplicate element name '{item.name}' in system '{name}' "
                              f"(line {e.sourceline})", source=src, element=item.name)
        seen.add(item.name)
        elements.append(item)
    conns = _child(el, "Connectors")
    connectors = tuple(_connector(c, src) for c in (_children(conns, "Connector") if conns is not None else []))
    cs = _child(el, "Connections")
    connections = []
    for c in (_children(cs, "Connection") if cs is not None else []):
        connections.append(Connection(c.get("startElement") or None, _req(c, "startConnector", src),
                                      c.get("endElement") or None, _req(c, "endConnector", src),
                                      _transformation(c, src), c.sourceline))
    return System(name, tuple(elements), connectors, tuple(connections), _bindings(el, root, src),
                  _annotations(el), el.sourceline)


def _component(el, root: Path, src: str) -> Component:
    name = _req(el, "name", src)
    if "." in name:
        raise ConfigError(f"element name '{name}' must not contain '.' (line {el.sourceline})",
                          source=src, element=name)
    source = _req(el, "source", src)
    conns = _child(el, "Connectors")
    connectors = tuple(_connector(c, src) for c in (_children(conns, "Connector") if conns is not None else []))
    mult = 1
    for a in _annotations(el):
        if a.type == "org.mm-cosim.component":
            for r in a.element.iter():
                if _local(r.tag) == "Rate" and r.get("stepMultiple"):
                    try:
                        mult = int(r.get("stepMultiple"))
                    except ValueError:
                        mult = 0
                    if mult < 1:
                        raise ConfigError(f"stepMultiple={r.get('stepMultiple')!r} must be an integer >= 1",
                                          source=src, element=name)
    return Component(name, source, el.get("type", "application/x-fmu-sharedlibrary"), connectors,
                     _bindings(el, root, src), mult, el.sourceline)


_SI = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")


def _units(el, src: str) -> dict[str, Unit]:
    us = _child(el, "Units")
    out = {}
    for u in (_children(us, "Unit") if us is not None else []):
        name = _req(u, "name", src)
        bu = _child(u, "BaseUnit")
        if bu is None:
            out[name] = Unit(name, (0,) * 8)
            continue
        exps = tuple(int(bu.get(k, "0")) for k in _SI)
        out[name] = Unit(name, exps, _float(bu, "factor", src, 1.0), _float(bu, "offset", src, 0.0))
    return out


def parse_ssd(path: str | os.PathLike, root: Path | None = None) -> SystemStructureDescription:
    """Parse ``SystemStructure.ssd`` (files it references are resolved against ``root``)."""
    path = Path(path)
    root = Path(root) if root is not None else path.parent
    el = _parse_xml(path, "system structure")
    src = str(path)
    if _local(el.tag) != "SystemStructureDescription":
        raise ConfigError(f"root element is {_local(el.tag)}, expected ssd:SystemStructureDescription",
                          source=src)
    sys_el = _child(el, "System")
    if sys_el is None:
        raise ConfigError("no ssd:System element", source=src)
    de = _child(el, "DefaultExperiment")
    exp = DefaultExperiment()
    if de is not None:
        step = alg = None
        for a in _annotations(de):
            if a.type == "org.mm-cosim.experiment":
                for x in a.element.iter():
                    if _local(x.tag) == "Experiment":
                        step = _float(x, "step", src)
                        alg = x.get("algorithm")
        exp = DefaultExperiment(_float(de, "startTime", src), _float(de, "stopTime", src), step, alg)
    return SystemStructureDescription(el.get("name", path.parent.name), el.get("version", "1.0"),
                                      _system(sys_el, root, src), exp, _units(el, src), src)


# -- loading folders and archives -----------------------------------------------------------
def _digest(files: list[Path], root: Path) -> str:
    h = hashlib.sha256()
    for f in files:
        h.update(str(f.relative_to(root)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def safe_extract(zip_path: Path, dest: Path) -> None:
    """Extract ``zip_path`` into ``dest``, refusing absolute paths and ``..`` escapes."""
    dest = dest.resolve()
    try:
        zf = zipfile.ZipFile(zip_path)
    except zipfile.BadZipFile as e:
        raise ConfigError(f"not a valid SSP (zip) archive: {e}", source=str(zip_path)) from e
    with zf:
        for info in zf.infolist():
            target = (dest / info.filename).resolve()
            if os.path.isabs(info.filename) or not target.is_relative_to(dest):
                raise ConfigError(f"archive member '{info.filename}' would be extracted outside "
                                  f"the target folder; refusing the archive", source=str(zip_path),
                                  element=info.filename)
        zf.extractall(dest)


def load_ssp(path: str | os.PathLike) -> SspPackage:
    """Load an SSP folder, ``.ssd`` file or ``.ssp`` zip into an :class:`SspPackage`."""
    origin = Path(path)
    tmp = None
    if origin.is_dir():
        root = origin
        ssd = origin / SSD_NAME
        if not ssd.is_file():
            raise ConfigError(f"no {SSD_NAME} in folder", source=str(origin))
        files = sorted(f for f in root.rglob("*") if f.is_file() and f.suffix in (".ssd", ".ssv", ".ssm"))
        sha = _digest(files, root)
    elif origin.is_file() and origin.suffix == ".ssd":
        root, ssd = origin.parent, origin
        sha = hashlib.sha256(origin.read_bytes()).hexdigest()
    elif origin.is_file():
        tmp = tempfile.TemporaryDirectory(prefix="mm_ssp_")
        root = Path(tmp.name)
        safe_extract(origin, root)
        ssd = root / SSD_NAME
        if not ssd.is_file():
            raise ConfigError(f"archive has no {SSD_NAME} at its top level", source=str(origin))
        sha = hashlib.sha256(origin.read_bytes()).hexdigest()
    else:
        raise ConfigError("no such SSP file or folder", source=str(origin))
    desc = parse_ssd(ssd, root)
    return SspPackage(desc, root.resolve(), origin, sha, tmp)
