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
  steps every 10 master steps, with step 10*h); ``<mm:Isolation enabled="true"/>`` runs
  it in a worker process (see :mod:`.isolation`).
* ``org.mm-cosim.metrics`` on the root system: tracking target and metrics (see
  ``docs/CONTRIBUTING.md``).

``load_ssp(path)`` accepts an unpacked folder (with ``SystemStructure.ssd``), a ``.ssd``
file or a ``.ssp`` zip (extracted to a temporary folder; members escaping it are refused).

Archives (``.ssp`` and ``.fmu``) are extracted by :func:`safe_extract` within
:class:`ArchiveLimits` (total extracted bytes, member count; environment variables
``MM_COSIM_MAX_EXTRACT_BYTES`` and ``MM_COSIM_MAX_MEMBERS`` change the defaults). Files
of an SSP folder reached through a symlink that leaves the folder are refused. Numbers
must be finite (``nan``, ``inf`` and ``1e400`` are refused with file, line and value).
"""
from __future__ import annotations

import hashlib
import math
import os
import shutil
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
class MetricSpec:
    """One entry of the ``org.mm-cosim.metrics`` annotation: ``kind`` is ``Tracking``
    (attributes desired, actual, t_from) or ``Metric`` (name, kind, ...); ``attrs`` are
    the XML attributes as strings."""

    kind: str
    attrs: tuple[tuple[str, str], ...]
    line: int | None = None

    def get(self, key: str, default=None):
        return dict(self.attrs).get(key, default)

    def signals(self) -> list[str]:
        d = dict(self.attrs)
        return [d[k] for k in ("signal", "desired", "actual") if d.get(k)]


@dataclass(frozen=True)
class Component:
    name: str
    source: str
    type: str
    connectors: tuple[Connector, ...]
    parameter_bindings: tuple[ParameterBinding, ...] = ()
    step_multiple: int = 1
    line: int | None = None
    isolate: bool = False  # run the unit in a worker process (<mm:Isolation enabled="true"/>)


@dataclass(frozen=True)
class System:
    name: str
    elements: tuple["Component | System", ...]
    connectors: tuple[Connector, ...]
    connections: tuple[Connection, ...]
    parameter_bindings: tuple[ParameterBinding, ...] = ()
    annotations: tuple[Annotation, ...] = ()
    line: int | None = None
    metrics: tuple[MetricSpec, ...] = ()  # the org.mm-cosim.metrics annotation, typed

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
    _tmp: Path | None = None  # the extraction folder of a .ssp (removed by close())
    _pid: int = field(default_factory=os.getpid)  # a forked child never removes it

    @property
    def name(self) -> str:
        return self.ssd.name

    def resolve(self, source: str) -> Path:
        return (self.root / source).resolve()

    def parameter_set_files(self) -> list[Path]:
        return sorted(f for f in self.root.glob("*.ssv") if f.resolve().is_relative_to(self.root))

    def find_parameter_set(self, name: str) -> Path | None:
        """``name`` as a file, or ``name``/``name.ssv`` inside the SSP (or next to the
        .ssp archive); None when there is none. Paths inside the SSP must stay inside."""
        cands = [Path(name)]
        inside = [self.root / name, self.root / f"{name}.ssv"]
        if isinstance(self.origin, Path) and self.origin.is_dir():
            inside.append(self.origin / f"{name}.ssv")
        for c in cands:
            if c.is_file():
                return c
        for c in inside:
            if c.is_file():
                if not c.resolve().is_relative_to(self.root.resolve()) and not (
                        isinstance(self.origin, Path) and c.resolve().is_relative_to(self.origin.resolve())):
                    raise ConfigError(f"parameter set '{name}' is a symlink to {c.resolve()}, outside the SSP",
                                      source=str(self.origin), element="ssv")
                return c
        return None

    def close(self) -> None:
        """Remove the extraction folder of a .ssp (idempotent)."""
        if self._tmp is not None and os.getpid() == self._pid:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter teardown
            pass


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
        x = float(v)
    except ValueError:
        raise ConfigError(f"attribute {attr}={v!r} is not a number (line {el.sourceline})",
                          source=src, element=_local(el.tag)) from None
    if not math.isfinite(x):
        raise ConfigError(f"attribute {attr}={v!r} is not a finite number (line {el.sourceline})",
                          source=src, element=_local(el.tag))
    return x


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
                if ln == "Real" and not math.isfinite(val):
                    raise ConfigError(f"parameter '{name}': value {raw!r} is not a finite number "
                                      f"(line {t.sourceline})", source=src, element=name)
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


#: largest SSD/SSV/SSM file read (bytes); larger ones are refused before parsing
MAX_XML_BYTES = 64 * 2**20


def _check_size(path: Path, what: str) -> None:
    try:
        n = path.stat().st_size
    except OSError as e:
        raise ConfigError(f"cannot read {what}: {e.strerror}", source=str(path)) from None
    limit = int(os.environ.get("MM_COSIM_MAX_XML_BYTES", MAX_XML_BYTES))
    if n > limit:
        raise ConfigError(f"{what} is {n} bytes, more than the limit {limit} (MM_COSIM_MAX_XML_BYTES)",
                          source=str(path))


def load_ssv(path: str | os.PathLike) -> ParameterSet:
    """Parse a ``.ssv`` parameter set file."""
    path = Path(path)
    _check_size(path, "parameter set")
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


def _unique_connectors(connectors, owner: str, src: str) -> tuple[Connector, ...]:
    seen: dict[str, Connector] = {}
    for c in connectors:
        if c.name in seen:
            raise ConfigError(f"duplicate connector name '{c.name}' in '{owner}' (lines {seen[c.name].line} "
                              f"and {c.line})", source=src, element=f"{owner}.{c.name}")
        seen[c.name] = c
    return tuple(connectors)


def _metric_specs(annotations, src: str) -> tuple[MetricSpec, ...]:
    out = []
    for a in annotations:
        if a.type != "org.mm-cosim.metrics":
            continue
        for el in a.element.iter():
            ln = _local(el.tag)
            if ln in ("Tracking", "Metric"):
                out.append(MetricSpec(ln, tuple((str(k), str(v)) for k, v in el.attrib.items()), el.sourceline))
    return tuple(out)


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
    connectors = _unique_connectors([_connector(c, src) for c in (_children(conns, "Connector")
                                                                  if conns is not None else [])], name, src)
    cs = _child(el, "Connections")
    connections = []
    for c in (_children(cs, "Connection") if cs is not None else []):
        connections.append(Connection(c.get("startElement") or None, _req(c, "startConnector", src),
                                      c.get("endElement") or None, _req(c, "endConnector", src),
                                      _transformation(c, src), c.sourceline))
    anns = _annotations(el)
    return System(name, tuple(elements), connectors, tuple(connections), _bindings(el, root, src),
                  anns, el.sourceline, _metric_specs(anns, src))


def _component(el, root: Path, src: str) -> Component:
    name = _req(el, "name", src)
    if "." in name:
        raise ConfigError(f"element name '{name}' must not contain '.' (line {el.sourceline})",
                          source=src, element=name)
    source = _req(el, "source", src)
    conns = _child(el, "Connectors")
    connectors = _unique_connectors([_connector(c, src) for c in (_children(conns, "Connector")
                                                                  if conns is not None else [])], name, src)
    mult = 1
    isolate = False
    for a in _annotations(el):
        if a.type == "org.mm-cosim.component":
            for r in a.element.iter():
                if _local(r.tag) == "Isolation":
                    v = (r.get("enabled") or "true").strip().lower()
                    if v not in ("true", "false", "1", "0"):
                        raise ConfigError(f"Isolation enabled={r.get('enabled')!r} must be true or false "
                                          f"(line {r.sourceline})", source=src, element=name)
                    isolate = v in ("true", "1")
                if _local(r.tag) == "Rate" and r.get("stepMultiple"):
                    try:
                        mult = int(r.get("stepMultiple"))
                    except ValueError:
                        mult = 0
                    if mult < 1:
                        raise ConfigError(f"stepMultiple={r.get('stepMultiple')!r} must be an integer >= 1",
                                          source=src, element=name)
    return Component(name, source, el.get("type", "application/x-fmu-sharedlibrary"), connectors,
                     _bindings(el, root, src), mult, el.sourceline, isolate)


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
        try:
            exps = tuple(int(bu.get(k, "0")) for k in _SI)
        except ValueError:
            raise ConfigError(f"unit '{name}': BaseUnit exponents must be integers (line {bu.sourceline})",
                              source=src, element=name) from None
        out[name] = Unit(name, exps, _float(bu, "factor", src, 1.0), _float(bu, "offset", src, 0.0))
    return out


def parse_ssd(path: str | os.PathLike, root: Path | None = None) -> SystemStructureDescription:
    """Parse ``SystemStructure.ssd`` (files it references are resolved against ``root``)."""
    path = Path(path)
    root = Path(root) if root is not None else path.parent
    _check_size(path, "system structure")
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
def _file_sha(h, f: Path) -> None:
    with open(f, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)


def _digest(files: list[Path], root: Path) -> str:
    h = hashlib.sha256()
    for f in files:
        h.update(str(f.relative_to(root)).encode())
        _file_sha(h, f)
    return h.hexdigest()


@dataclass(frozen=True)
class ArchiveLimits:
    """Limits for extracting an archive (zip bombs): total bytes written, member count."""

    max_bytes: int = 2**30
    max_members: int = 10000

    @classmethod
    def from_env(cls) -> "ArchiveLimits":
        d = cls()
        try:
            return cls(int(os.environ.get("MM_COSIM_MAX_EXTRACT_BYTES", d.max_bytes)),
                       int(os.environ.get("MM_COSIM_MAX_MEMBERS", d.max_members)))
        except ValueError as e:
            raise ConfigError(f"archive limit is not an integer: {e}", element="MM_COSIM_MAX_EXTRACT_BYTES") from None


def safe_extract(zip_path: Path, dest: Path, limits: ArchiveLimits | None = None, what: str = "SSP") -> None:
    """Extract ``zip_path`` into ``dest``, refusing absolute paths, ``..`` escapes, and
    archives over ``limits`` (bytes counted while extracting, whatever the headers say)."""
    limits = limits or ArchiveLimits.from_env()
    dest = Path(dest).resolve()
    try:
        zf = zipfile.ZipFile(zip_path)
    except (zipfile.BadZipFile, OSError) as e:
        raise ConfigError(f"not a valid {what} (zip) archive: {e}", source=str(zip_path)) from None
    with zf:
        infos = zf.infolist()
        if len(infos) > limits.max_members:
            raise ConfigError(f"archive has {len(infos)} members, more than the limit {limits.max_members} "
                              f"(MM_COSIM_MAX_MEMBERS)", source=str(zip_path))
        declared = sum(i.file_size for i in infos)
        if declared > limits.max_bytes:
            big = max(infos, key=lambda i: i.file_size)
            raise ConfigError(f"archive would extract to {declared} bytes, more than the limit "
                              f"{limits.max_bytes} (MM_COSIM_MAX_EXTRACT_BYTES); largest member "
                              f"{big.file_size} bytes", source=str(zip_path), element=big.filename)
        for info in infos:
            name = info.filename
            target = (dest / name).resolve()
            if os.path.isabs(name) or "\\" in name or not target.is_relative_to(dest):
                raise ConfigError(f"archive member '{name}' would be extracted outside "
                                  f"the target folder; refusing the archive", source=str(zip_path),
                                  element=name)
        written = 0
        for info in infos:
            target = (dest / info.filename).resolve()
            if info.is_dir():
                target.mkdir(parents=True, exist_ok=True)
                continue
            target.parent.mkdir(parents=True, exist_ok=True)
            try:
                with zf.open(info) as src, open(target, "wb") as out:
                    while True:
                        block = src.read(1 << 20)
                        if not block:
                            break
                        written += len(block)
                        if written > limits.max_bytes:
                            raise ConfigError(f"archive extracts to more than the limit {limits.max_bytes} "
                                              f"bytes (member '{info.filename}'; MM_COSIM_MAX_EXTRACT_BYTES)",
                                              source=str(zip_path), element=info.filename)
                        out.write(block)
            except (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, NotImplementedError, OSError) as e:
                raise ConfigError(f"cannot extract member '{info.filename}': {e}", source=str(zip_path),
                                  element=info.filename) from None
            if info.external_attr >> 16 & 0o111:
                target.chmod(0o755)


def _inside(f: Path, root: Path, origin: Path) -> None:
    if not f.resolve().is_relative_to(root.resolve()):
        raise ConfigError(f"'{f.relative_to(root)}' is a symlink to {f.resolve()}, outside the SSP; refused",
                          source=str(origin), element=str(f.relative_to(root)))


def load_ssp(path: str | os.PathLike) -> SspPackage:
    """Load an SSP folder, ``.ssd`` file or ``.ssp`` zip into an :class:`SspPackage`."""
    from . import tempdirs

    origin = Path(path)
    tmp = None
    if origin.is_dir():
        root = origin
        ssd = origin / SSD_NAME
        if not ssd.is_file():
            raise ConfigError(f"no {SSD_NAME} in folder", source=str(origin))
        files = sorted(f for f in root.rglob("*") if f.is_file() and f.suffix in (".ssd", ".ssv", ".ssm"))
        for f in files:
            _inside(f, root, origin)
            _check_size(f, "SSP file")
        sha = _digest(files, root)
    elif origin.is_file() and origin.suffix == ".ssd":
        root, ssd = origin.parent, origin
        h = hashlib.sha256()
        _file_sha(h, origin)
        sha = h.hexdigest()
    elif origin.is_file():
        tmp = tempdirs.make("ssp")
        root = tmp
        try:
            safe_extract(origin, root)
            ssd = root / SSD_NAME
            if not ssd.is_file():
                raise ConfigError(f"archive has no {SSD_NAME} at its top level", source=str(origin))
            h = hashlib.sha256()
            _file_sha(h, origin)
            sha = h.hexdigest()
            desc = parse_ssd(ssd, root)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return SspPackage(desc, root.resolve(), origin, sha, tmp)
    else:
        raise ConfigError("no such SSP file or folder", source=str(origin))
    desc = parse_ssd(ssd, root)
    return SspPackage(desc, root.resolve(), origin, sha, tmp)
