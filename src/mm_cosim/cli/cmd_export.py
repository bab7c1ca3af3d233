"""``mm-cosim export``: list exportable blocks or build one block's FMU."""
from __future__ import annotations

import argparse

from ..errors import ConfigError
from .common import add_out, say


def parse_assignments(items: list[str] | None, what: str = "--param") -> dict[str, str]:
    """``["a=1", "b.c=x"]`` -> ``{"a": "1", "b.c": "x"}``; malformed items are ConfigErrors."""
    out: dict[str, str] = {}
    for item in items or []:
        if "=" not in item:
            raise ConfigError(f"expected NAME=VALUE, got {item!r}", element=what)
        k, v = item.split("=", 1)
        if not k.strip():
            raise ConfigError(f"empty name in {item!r}", element=what)
        out[k.strip()] = v.strip()
    return out


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="build a block's FMI 2.0 co-simulation FMU",
                       description="List exportable blocks (--list) or build BLOCK as an FMU.")
    p.add_argument("block", nargs="?", help="block name (see --list)")
    p.add_argument("--list", action="store_true", help="list exportable blocks")
    p.add_argument("--all", action="store_true", help="with --list: include the test doubles")
    p.add_argument("--format", choices=("text", "json"), default="text",
                   help="with --list: plain text (default) or JSON")
    p.add_argument("--param", action="append", metavar="NAME=VALUE",
                   help="parameter start value baked into the FMU (repeatable)")
    add_out(p, metavar="FILE.fmu", help="the FMU to write")
    p.add_argument("--no-portable", action="store_true",
                   help="no effect (kept for old scripts): every FMU carries the project's runtime, "
                        "which loads in Python and C hosts alike")
    p.set_defaults(func=run)


def list_blocks(include_tests: bool, fmt: str) -> str:
    """The registry as plain text (name, two spaces, description) or JSON."""
    from ..fmi.build import registry

    reg = sorted(registry(include_tests=include_tests).items())
    if fmt == "json":
        import json

        return json.dumps([{"name": n, "description": e.description, "target": e.target, "test": e.test}
                           for n, e in reg], indent=1)
    width = max((len(n) for n, _ in reg), default=0)
    return "\n".join(f"{n:{width}s}  {e.description}" + ("  [test]" if e.test else "") for n, e in reg)


def run(args: argparse.Namespace) -> int:
    from ..fmi.build import build_fmu

    if args.list:
        print(list_blocks(args.all, args.format))
        return 0
    if not args.block:
        raise ConfigError("name a block to export, or use --list", element="BLOCK")
    if not args.out:
        raise ConfigError("missing -o FILE.fmu", element="-o")
    if not args.out.endswith(".fmu"):
        raise ConfigError(f"output must end in .fmu: {args.out}", element="-o")
    params = parse_assignments(args.param)
    path = build_fmu(args.block, out=args.out, params=params)
    say(args, f"wrote {path}")
    return 0
