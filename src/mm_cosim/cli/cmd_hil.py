"""``mm-cosim hil CONFIG.toml SSP [run options]``: alias of ``run SSP --hil CONFIG.toml``.

``mm-cosim hil CONFIG.toml --estop`` quick-stops every drive of the config now (from a
second terminal while a session runs; CiA 402: controlword 0x0002 by SDO).

``mm-cosim hil CONFIG.toml --check`` is the bring-up check (moves nothing): found /
configured / unexpected nodes, settings written and read back, bus round trip; exit 0
only when the bench matches the config (:mod:`mm_cosim.hil.check`).
"""
from __future__ import annotations

import argparse

from ..errors import ConfigError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("hil", help="hardware-in-the-loop run (alias of run --hil) or e-stop",
                       description="Run SSP with the plant replaced by the drives of CONFIG.toml "
                                   "(same options as 'mm-cosim run'), or --estop the drives.")
    p.add_argument("config", metavar="CONFIG.toml", help="HIL session config")
    p.add_argument("ssp", metavar="SSP", nargs="?", help="SSP folder/file to run")
    p.add_argument("--estop", action="store_true", help="quick-stop every drive of CONFIG now")
    p.add_argument("--check", action="store_true",
                   help="bring-up check: find the drives, write and read back settings, measure the "
                        "round trip; moves nothing; exit 0 only if the bench matches CONFIG")
    p.add_argument("run_args", nargs=argparse.REMAINDER, metavar="...",
                   help="further 'mm-cosim run' options (--ssv, --stop-time, --out, --no-real-time, ...)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.estop or "--estop" in (args.run_args or []):
        from ..hil.session import estop

        res = estop(args.config)
        for node, outcome in res.items():
            print(f"node {node}: {outcome}")
        return 0 if all(v == "quick stop" for v in res.values()) else 1
    if args.check or "--check" in (args.run_args or []):
        from ..hil.check import check
        from ..hil.config import load_config

        cfg = load_config(args.config)
        rep = check(cfg)
        for line in rep.lines(cfg):
            print(line)
        return 0 if rep.ok else 1
    if not args.ssp:
        raise ConfigError("name the SSP to run (or use --estop or --check)", element="SSP")
    from .main import build_parser

    argv = ["run", args.ssp, "--hil", args.config] + list(args.run_args or [])
    ns = build_parser().parse_args(argv)
    ns.debug = getattr(args, "debug", False)
    return ns.func(ns)
