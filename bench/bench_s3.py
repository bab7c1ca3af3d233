"""Benchmark: S3 resolved-motion eight on the 9-dof JR2 at h = 1 ms.

Prints, from the same run of this script:
  * co-simulation through the master (ssp/s3_resolved, 3 pythonfmu FMUs via FMPy):
    simulated time / wall time;
  * the same three blocks stepped in-process without FMI (same Jacobi data flow: every
    block reads the others' outputs at t, then all step to t + h): sim time / wall;
  * the ratio co-simulation wall / in-process wall.

The two are run alternately ``--repeat`` times and the best (minimum) wall time of each is
used, which filters out the other jobs on a shared machine.

Usage: python bench/bench_s3.py [--stop 5] [--step 0.001] [--repeat 3]
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np


def in_process(stop: float, h: float) -> tuple[float, np.ndarray]:
    from mm_cosim.control.resolved_motion import ResolvedMotionController
    from mm_cosim.trajectories.shapes import ShapeTrajectory
    from plant_models.jr2 import JR2Plant

    # the parameters of ssp/s3_resolved/SystemStructure.ssd + eight.ssv (kept in step by hand;
    # the final EE pose of both runs is compared below)
    home = (0.830076929, -0.1215, 0.747706448, np.pi, 0.0, np.pi / 2)
    traj = ShapeTrajectory(shape="eight", duration=24.0, t_start=1.0, size=(0.8, 0.6, 0.1),
                           rot_amp=(0.05, 0.05, 0.1), home=home)
    ctrl = ResolvedMotionController(lam=3.0, R_min=0.705)
    plant = JR2Plant(actuator_mode="velocity", joint_kp=[-1, -1, -1, -1, 0.15, 0.15],
                     joint_ki=[-1, -1, -1, -1, 4.0, 4.0])
    for b in (traj, ctrl, plant):
        b.initialize(0.0)
    n = int(round(stop / h))
    t0 = time.perf_counter()
    for k in range(n):
        t = k * h
        ctrl.u["pose_d"][:] = traj.y["pose_d"]
        ctrl.u["vel_d"][:] = traj.y["vel_d"]
        ctrl.u["eta"][:] = plant.y["eta_meas"]
        plant.u["wheel_cmd"][:] = ctrl.y["wheel_cmd"]
        plant.u["joint_cmd"][:] = ctrl.y["joint_cmd"]
        traj.do_step(t, h)
        ctrl.do_step(t, h)
        plant.do_step(t, h)
    return time.perf_counter() - t0, plant.y["ee_pose"].copy()


def cosim(stop: float, h: float) -> tuple[float, float, np.ndarray]:
    from mm_cosim.cosim import run_ssp

    t0 = time.perf_counter()
    r = run_ssp("ssp/s3_resolved", ssv="eight", step=h, stop_time=stop)
    wall = time.perf_counter() - t0
    loop = float(r.manifest.get("loop_time_s", wall))  # stepping loop only (no load/instantiate)
    ee = np.array([r.columns[f"plant.ee_pose[{i}]"][-1] for i in range(1, 7)])
    return wall, loop, ee


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--stop", type=float, default=5.0, help="simulated seconds (default 5)")
    ap.add_argument("--step", type=float, default=0.001, help="communication step (default 1 ms)")
    ap.add_argument("--repeat", type=int, default=3, help="alternating repetitions, best taken (default 3)")
    a = ap.parse_args()
    from mm_cosim.fmi.build import build_fmu

    for b in ("shape_trajectory", "resolved_motion_controller", "jr2_plant"):
        build_fmu(b)  # build outside the timed region
    co, ip = [], []
    for _ in range(max(1, a.repeat)):
        co.append(cosim(a.stop, a.step))
        ip.append(in_process(a.stop, a.step))
    w_co, w_loop, ee_co = min(co, key=lambda r: r[0])
    w_loop = min(r[1] for r in co)
    w_in, ee_in = min(ip, key=lambda r: r[0])
    print(f"S3 resolved eight, JR2 9 dof, h = {a.step * 1e3:g} ms, {a.stop:g} s simulated, "
          f"best of {max(1, a.repeat)}")
    print(f"  co-simulation (master + 3 FMUs): wall {w_co:.2f} s (stepping loop {w_loop:.2f} s), "
          f"sim/wall {a.stop / w_co:.2f}")
    print(f"  in-process blocks (no FMI):      wall {w_in:.2f} s, sim/wall {a.stop / w_in:.2f}")
    print(f"  co-simulation / in-process wall: {w_co / w_in:.2f} (loop only: {w_loop / w_in:.2f})")
    print(f"  final EE pose difference co-sim vs in-process: {np.abs(ee_co - ee_in).max():.2e}")


if __name__ == "__main__":
    sys.exit(main())
