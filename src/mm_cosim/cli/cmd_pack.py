"""``mm-cosim pack SSP -o NAME.ssp [--ssv NAME] [--param C.V=X]``: a self-contained SSP
archive (FMUs inside, the applied parameters inline and as FMU start values) that FMPy,
libcosim and OMSimulator run as ``mm-cosim run`` does (:mod:`mm_cosim.cosim.pack`)."""
from __future__ import annotations

import argparse

from .common import add_out, say


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("pack", help="write a self-contained .ssp archive for other SSP tools",
                       description="Zip an SSP folder with every referenced FMU (built on demand from "
                                   "fmus/ when absent). The parameter set (--ssv, --param; default the "
                                   "SSD's own bindings) is applied inline and as FMU start values, so "
                                   "FMPy, libcosim and OMSimulator run it as `mm-cosim run` does.")
    p.add_argument("ssp", metavar="SSP")
    add_out(p, required=True, metavar="NAME.ssp", help="the archive to write")
    p.add_argument("--ssv", metavar="NAME|FILE", help="parameter set to apply: NAME.ssv in the SSP or a file")
    p.add_argument("--param", action="append", default=[], metavar="COMP.VAR=VALUE",
                   help="parameter value (repeatable; wins over --ssv)")
    p.add_argument("--stop-time", type=float, metavar="T", help="stop time written to the archive")
    p.add_argument("--step", type=float, metavar="H", help="communication step written to the archive")
    p.set_defaults(func=run)


def pack(ssp, output, **kw):
    """Kept for callers of the old location: :func:`mm_cosim.cosim.pack.pack`."""
    from ..cosim.pack import pack as _pack

    return _pack(ssp, output, **kw)


def run(args: argparse.Namespace) -> int:
    from ..cosim import parse_param_args

    out = pack(args.ssp, args.out, ssv=args.ssv, params=parse_param_args(args.param),
               stop_time=args.stop_time, step=args.step)
    say(args, f"wrote {out}")
    return 0
