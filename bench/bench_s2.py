"""Benchmark: S2 uncertain run (JR2-3R, adaptive backstepping, h = 1 ms) through the master.

Prints, all measured in this run:
* sim time / wall time and sim time / CPU time of the full co-simulation (3 pythonfmu
  FMUs through FMPy, Jacobi), FMUs built beforehand;
* the split per communication step: plant, controller and trajectory blocks stepped
  in-process (no FMI) on the inputs recorded in the full run (CPU time), and the rest
  (master + FMI boundary) = full-run CPU per step - the three blocks.

CPU time (``time.process_time``) is reported next to wall time because the machine is
shared; the ratio that matters for real-time use is sim / wall on an idle machine.

    python bench/bench_s2.py [--stop 32] [--ssv uncertain]
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np


def _replay(block, inputs: dict, steps: int, h: float) -> float:
    """CPU seconds to step ``block`` ``steps`` times with recorded ``inputs``."""
    block.initialize(0.0)
    t0 = time.process_time()
    for n in range(steps):
        for name, arr in inputs.items():
            block.u[name][:] = arr[n]
        block.do_step(n * h, h)
    return time.process_time() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--stop", type=float, default=32.0)
    ap.add_argument("--ssv", default="uncertain")
    ap.add_argument("--system", default="ssp/s2_adaptive_backstepping")
    args = ap.parse_args()

    from mm_cosim.control.backstepping import AdaptiveBacksteppingController
    from mm_cosim.cosim import run_ssp
    from mm_cosim.fmi.build import build_fmu
    from mm_cosim.metrics import signal_matrix
    from mm_cosim.trajectories.s1s2 import S2Trajectory
    from plant_models.jr2_3r import JR23RPlant

    for b in ("s2_trajectory", "adaptive_backstepping_controller", "jr2_3r_plant"):
        build_fmu(b)
    h = 0.001
    w0, c0 = time.perf_counter(), time.process_time()
    res = run_ssp(args.system, ssv=args.ssv, step=h, stop_time=args.stop)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    steps = int(round(args.stop / h))
    col = res.columns

    def sig(name):
        return signal_matrix(col, name)

    # block parameters as the run applied them (name -> value, without the component prefix)
    applied = {k: v["value"] for k, v in res.manifest["parameters_applied"].items()}

    def params(comp, cls):
        names = {p.name for p in cls.PARAMETERS}
        out = {}
        for k, v in applied.items():
            c, _, var = k.partition(".")
            if c == comp and var.split("[")[0] in names:
                out[var] = v
        return out

    plant = JR23RPlant(**params("plant", JR23RPlant))
    ctrl = AdaptiveBacksteppingController(**params("ctrl", AdaptiveBacksteppingController))
    traj = S2Trajectory(**params("traj", S2Trajectory))
    # inputs at step n are the outputs recorded at sample n (Jacobi)
    t_plant = _replay(plant, {"wheel_cmd": sig("ctrl.wheel_cmd"), "joint_cmd": sig("ctrl.joint_cmd"),
                              "payload_mass": sig("traj.payload"), "wrench": sig("traj.wrench")}, steps, h)
    t_ctrl = _replay(ctrl, {"pose_d": sig("traj.pose_d"), "vel_d": sig("traj.vel_d"), "acc_d": sig("traj.acc_d"),
                            "eta": sig("plant.eta_meas"), "xi": sig("plant.xi_meas"),
                            "ee_pose": sig("plant.ee_pose_meas")}, steps, h)
    t_traj = _replay(traj, {}, steps, h)
    us = 1e6 / steps
    rest = cpu - (t_plant + t_ctrl + t_traj)
    print(f"S2 {args.ssv} ({args.system}), h = {h * 1e3:g} ms, {steps} steps, sim {args.stop:g} s")
    print(f"  full run: wall {wall:.1f} s, CPU {cpu:.1f} s -> sim/wall {args.stop / wall:.2f}, "
          f"sim/CPU {args.stop / cpu:.2f}")
    print(f"  per step (CPU): plant {t_plant * us:.0f} us, controller {t_ctrl * us:.0f} us, "
          f"trajectory {t_traj * us:.0f} us, master + FMI {rest * us:.0f} us, total {cpu * us:.0f} us")
    print(f"  shares: plant {t_plant / cpu:.0%}, controller {t_ctrl / cpu:.0%}, trajectory {t_traj / cpu:.0%}, "
          f"master + FMI {rest / cpu:.0%}")
    itae = np.round(res.metrics["tracking"]["position"]["itae"], 3).tolist()
    print(f"  ITAE x/y/z {itae} (status {res.status})")


if __name__ == "__main__":
    sys.exit(main())
