"""``python -m mm_cosim.robots``: list, check and export robot descriptions.

    python -m mm_cosim.robots list
    python -m mm_cosim.robots show jr2            # or a path to your TOML file
    python -m mm_cosim.robots urdf jr2 -o jr2.urdf

Bad files exit with code 2 and a one-line message naming the file and key.
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

from ..errors import ConfigError
from . import available_robots, load_robot
from .urdf import robot_urdf


def _show(name: str) -> str:
    r = load_robot(name)
    w, b = r.wheels, r.base
    lines = [f"{r.name}: {r.description}", f"  source: {r.source}", f"  dof: {r.dof}",
             f"  base: {b.length} x {b.width} x {b.height} m, {b.inertial.mass} kg, d_v {b.d_v} m, "
             f"max {b.max_speed} m/s",
             f"  wheels: R {w.radius} m, lx {w.lx} m, ly {w.ly} m, rollers "
             f"{np.round(np.rad2deg(w.roller_angles), 3).tolist()} deg, {w.mass} kg, "
             f"I_spin {w.inertia_spin:.6g} kg m^2"]
    if r.arm is not None:
        a = r.arm
        lines.append(f"  arm: {a.name}, {a.n} joints, mount L_v {a.L_v} m, d_1 {a.d_1} m, "
                     f"payload {a.payload_max} kg")
        for j in a.joints:
            lines.append(f"    {j.name}: alpha {np.rad2deg(j.alpha):g} deg, a {j.a} m, d {j.d} m, "
                         f"offset {np.rad2deg(j.offset):g} deg, [{np.rad2deg(j.lower):g}, "
                         f"{np.rad2deg(j.upper):g}] deg, {j.velocity} rad/s, link {j.link.mass} kg")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mm_cosim.robots", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("list", help="robots shipped with mm_cosim")
    s = sub.add_parser("show", help="print a description (checks the file)")
    s.add_argument("robot", help="name or TOML path")
    u = sub.add_parser("urdf", help="write the URDF (planar base as virtual joints)")
    u.add_argument("robot", help="name or TOML path")
    u.add_argument("-o", "--out", help="output file (default: stdout)")
    args = ap.parse_args(argv)
    try:
        if args.cmd == "list":
            print("\n".join(available_robots()))
        elif args.cmd == "show":
            print(_show(args.robot))
        else:
            text = robot_urdf(load_robot(args.robot))
            if args.out:
                with open(args.out, "w") as f:
                    f.write(text)
            else:
                sys.stdout.write(text)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
