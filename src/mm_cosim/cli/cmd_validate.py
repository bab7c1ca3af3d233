"""``mm-cosim validate FMU|SSP``: FMPy's validation plus our own checks.

SSP: the SSD against the SSP 1.0 schema (FMPy ships it), every connection resolvable and
causality/type/unit compatible, every parameter binding naming a real variable, each
FMU validated, unconnected inputs reported (allowed: they keep their start value).
Exit 0 when there are no errors (warnings are printed), 2 otherwise. ``--format json``
(or ``-o FILE.json``) writes the verdict for programs: ``{"path", "valid", "errors",
"warnings", "problems": [{"severity", "message"}]}``, also when it is not valid.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import ConfigError
from .common import add_format, add_out, out_format, write_out


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("validate", help="check an FMU or SSP (schema, wiring, units, parameters)",
                       description=__doc__.split("\n\n", 1)[1])
    p.add_argument("path", metavar="FMU|SSP")
    add_format(p, what="the verdict")
    add_out(p, metavar="FILE", help="write the verdict to FILE (e.g. report.json) as well")
    p.set_defaults(func=run)


def check_fmu_file(path: Path) -> list[tuple[str, str]]:
    """(severity, message) problems of one FMU: FMPy's validate_fmu plus export checks."""
    from fmpy.validation import validate_fmu

    from ..cosim.fmu_unit import read_description

    read_description(path)  # not a zip, no modelDescription.xml, no fmiVersion: ConfigError
    probs = [("error", str(m)) for m in validate_fmu(str(path))]
    try:
        from ..export.checks import check_fmu
    except ImportError:
        check_fmu = None
    if check_fmu is not None and not probs:
        for p in check_fmu(path):
            probs.append((p.severity, f"{p.element}: {p.message}"))
    return probs


def validate_ssp(path: str | Path) -> list[tuple[str, str]]:
    """All problems found in an SSP, as (severity, message); structural errors stop early."""
    from ..cosim.ssp import load_ssp

    pkg = load_ssp(path)
    try:
        return _validate_pkg(pkg)
    finally:
        pkg.close()


def _validate_pkg(pkg) -> list[tuple[str, str]]:
    from lxml import etree

    from ..cosim import load

    probs: list[tuple[str, str]] = []
    try:
        from fmpy.ssp.ssd import validate_tree

        validate_tree(etree.parse(pkg.ssd.path).getroot(), "SystemStructureDescription.xsd")
    except ImportError:
        probs.append(("warning", "FMPy's SSP schema not available; schema not checked"))
    except Exception as e:  # FMPy raises a bare Exception listing the schema errors
        import re

        text = " ".join(str(e).split())
        text = re.sub(r"\{http://ssp-standard.org/SSP1/SystemStructure(\w+)\}",
                      lambda m: {"Description": "ssd:", "Common": "ssc:", "ParameterValues": "ssv:",
                                 "ParameterMapping": "ssm:"}.get(m.group(1), ""), text)
        text = text.replace("Failed to validate SystemStructure.ssd: ", "")
        hint = (" (SSP 1.0 order inside a system: Connectors, ParameterBindings, Elements, "
                "Connections, ..., Annotations)") if "not expected" in text else ""
        for part in re.split(r"(?=ERROR \(line)", text):
            if part.strip():
                probs.append(("error", f"{pkg.ssd.path}: schema: {part.strip()}{hint}"))
    try:
        ex = load(pkg)
    except ConfigError as e:
        if "no stop time" in str(e) or "no step size" in str(e):
            probs.append(("warning", str(e)))
            ex = load(pkg, stop_time=1.0, step=1.0)
        else:
            raise
    ex.factory.close()
    ex.check_parameters(ex.collect_parameters())
    for name in ex.unconnected_inputs():
        probs.append(("warning", f"input {name} is not connected (uses its start value)"))
    seen = set()
    for u in ex.units:
        if u.fmu_path is None or u.fmu_path in seen:
            continue
        seen.add(u.fmu_path)
        for sev, msg in check_fmu_file(u.fmu_path):
            probs.append((sev, f"{u.name} ({u.fmu_path.name}): {msg}"))
    return probs


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    path = Path(args.path)
    if not path.exists():
        raise ConfigError("no such file or folder", source=str(path))
    try:
        probs = check_fmu_file(path) if path.suffix.lower() == ".fmu" else validate_ssp(path)
    except ConfigError as e:  # structural: the verdict file says so too, the error ends the run
        _write_verdict(args, path, [("error", str(e))])
        raise
    errors = [m for s, m in probs if s == "error"]
    _write_verdict(args, path, probs)
    if not args.quiet and not (out_format(args) == "json" and not args.out):  # stdout: the JSON
        from rich.markup import escape

        con = Console()
        for s, m in probs:  # a message may hold [brackets] (a schema excerpt): not markup
            con.print(f"[{'red' if s == 'error' else 'yellow'}]{s}[/]: {escape(m)}", highlight=False, soft_wrap=True)
        if not errors:
            con.print(f"{path}: valid ({len(probs)} warning(s))", highlight=False, soft_wrap=True)
        if args.out:
            con.print(f"wrote {args.out}", highlight=False, soft_wrap=True)
    if errors:
        raise ConfigError(f"{len(errors)} error(s) found", source=str(path))
    return 0


def _write_verdict(args: argparse.Namespace, path: Path, probs: list[tuple[str, str]]) -> None:
    """The verdict to ``-o`` (text or JSON) or, with ``--format json``, to stdout."""
    errors = sum(s == "error" for s, _ in probs)
    if out_format(args) == "json":
        import json

        write_out(json.dumps({"path": str(path), "valid": not errors, "errors": errors,
                              "warnings": len(probs) - errors,
                              "problems": [{"severity": s, "message": m} for s, m in probs]}, indent=1),
                  args.out)
    elif args.out:
        write_out("\n".join([f"{s}: {m}" for s, m in probs]
                            + ([] if errors else [f"{path}: valid ({len(probs)} warning(s))"])), args.out)
