"""``mm-cosim pack SSP -o NAME.ssp``: a standalone SSP archive with the FMUs inside."""
from __future__ import annotations

import argparse
import zipfile
from pathlib import Path

from ..errors import ConfigError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("pack", help="write a standalone .ssp archive (FMUs built and included)",
                       description="Zip an SSP folder with every referenced FMU (built on demand from "
                                   "fmus/ when absent) for external tools.")
    p.add_argument("ssp", metavar="SSP")
    p.add_argument("-o", "--output", required=True, metavar="NAME.ssp")
    p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="show tracebacks")
    p.set_defaults(func=run)


def pack(ssp: str | Path, output: str | Path) -> Path:
    """Write ``output`` (.ssp zip): the SSP's files plus each component's FMU."""
    from ..cosim import load
    from ..cosim.ssp import Component, System, load_ssp

    pkg = load_ssp(ssp)
    ex = load(pkg, stop_time=pkg.ssd.default_experiment.stop_time or 1.0,
              step=pkg.ssd.default_experiment.step or 1.0)  # resolves (builds) every FMU
    out = Path(output)
    if out.suffix.lower() != ".ssp":
        raise ConfigError("output must end in .ssp", element=str(out))
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".ssp.tmp")
    sources: dict[str, Path] = {}

    def walk(s: System, prefix: str):
        for e in s.elements:
            if isinstance(e, System):
                walk(e, prefix + e.name + ".")
            elif isinstance(e, Component):
                sources[e.source] = ex.by_name[prefix + e.name].fmu_path

    walk(pkg.ssd.system, "")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
        for f in sorted(pkg.root.rglob("*")):
            if f.is_file() and f.suffix.lower() in (".ssd", ".ssv", ".ssm", ".ssb", ".md", ".txt"):
                zf.write(f, f.relative_to(pkg.root).as_posix())
        for rel, fmu in sorted(sources.items()):
            zf.write(fmu, Path(rel).as_posix())
    tmp.replace(out)
    return out


def run(args: argparse.Namespace) -> int:
    out = pack(args.ssp, args.output)
    print(f"wrote {out}")
    return 0
