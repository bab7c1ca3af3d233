"""Benchmark: S3 resolved-motion eight on the 9-dof JR2 at h = 1 ms.

Prints, from one run of this script:
  * co-simulation through the master (ssp/s3_resolved, 3 pythonfmu FMUs via FMPy):
    simulated time / wall time (whole run and stepping loop);
  * the same three blocks stepped in-process without FMI (same Jacobi data flow: every
    block reads the others' outputs at t, then all step to t + h): sim time / wall;
  * the per-block split in us per step: controller, plant, trajectory (timed around each
    block's ``do_step`` in-process) and master + FMI (co-simulation loop per step minus the
    three blocks' in-process time);
  * ``--law both`` adds the J+ controller's in-process time per step (same trajectory);
  * the load average (``os.getloadavg``) before and after, since the machine is shared.

Every figure is the best (minimum) of ``--repeat`` alternating repetitions, which filters
out the other jobs on a shared machine. Each is given as wall clock and as CPU time of this
process (``thread_time`` around each block; the co-simulation's stepping loop by an
observer's on_start/on_end, the FMUs run in this process): on an oversubscribed machine
the wall figures measure the other jobs, the CPU figures what this code costs.

Usage: python bench/bench_s3.py [--stop 5] [--step 0.001] [--repeat 3] [--law resolved|both]
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

HOME = (0.830076929, -0.1215, 0.747706448, np.pi, 0.0, np.pi / 2)


def _blocks(law: str):
    from mm_cosim.control.jplus import JPlusController
    from mm_cosim.control.resolved_motion import ResolvedMotionController
    from mm_cosim.trajectories.shapes import ShapeTrajectory
    from plant_models.jr2 import JR2Plant

    # the parameters of ssp/s3_resolved/SystemStructure.ssd + eight.ssv (kept in step by hand;
    # the final EE pose of both runs is compared below)
    traj = ShapeTrajectory(shape="eight", duration=24.0, t_start=1.0, size=(0.8, 0.6, 0.1),
                           rot_amp=(0.05, 0.05, 0.1), home=HOME)
    ctrl = ResolvedMotionController(lam=3.0, R_min=0.705) if law == "resolved" else JPlusController()
    plant = JR2Plant(actuator_mode="velocity", joint_kp=[-1, -1, -1, -1, 0.15, 0.15],
                     joint_ki=[-1, -1, -1, -1, 4.0, 4.0])
    return traj, ctrl, plant


def in_process(stop: float, h: float, law: str = "resolved") -> dict:
    """Step the three blocks in-process; wall, CPU and per-block wall time (s)."""
    traj, ctrl, plant = _blocks(law)
    for b in (traj, ctrl, plant):
        b.initialize(0.0)
    n = int(round(stop / h))
    clk, cpu = time.perf_counter, time.thread_time
    t = {k: 0.0 for k in ("traj", "ctrl", "plant", "traj_cpu", "ctrl_cpu", "plant_cpu")}
    cu, cy, pu, py, ty = ctrl.u, ctrl.y, plant.u, plant.y, traj.y
    w0, c0 = clk(), time.process_time()
    for k in range(n):
        tk = k * h
        cu["pose_d"][:] = ty["pose_d"]
        cu["vel_d"][:] = ty["vel_d"]
        cu["eta"][:] = py["eta_meas"]
        pu["wheel_cmd"][:] = cy["wheel_cmd"]
        pu["joint_cmd"][:] = cy["joint_cmd"]
        a, ac = clk(), cpu()
        traj.do_step(tk, h)
        b, bc = clk(), cpu()
        ctrl.do_step(tk, h)
        c, cc = clk(), cpu()
        plant.do_step(tk, h)
        d, dc = clk(), cpu()
        t["traj"] += b - a
        t["ctrl"] += c - b
        t["plant"] += d - c
        t["traj_cpu"] += bc - ac
        t["ctrl_cpu"] += cc - bc
        t["plant_cpu"] += dc - cc
    return {"wall": clk() - w0, "cpu": time.process_time() - c0, **t, "n": n, "ee": plant.y["ee_pose"].copy()}


class _LoopCPU:
    """Observer: process CPU time between the master's on_start and on_end (the stepping
    loop; the FMUs run in this process). No on_step, so it adds nothing per step."""

    def on_start(self, ex) -> None:
        self.c0 = time.process_time()

    def on_end(self, ex, status) -> None:
        self.cpu = time.process_time() - self.c0


def cosim(stop: float, h: float) -> dict:
    from mm_cosim.cosim import run_ssp

    obs = _LoopCPU()
    w0, c0 = time.perf_counter(), time.process_time()
    r = run_ssp("ssp/s3_resolved", ssv="eight", step=h, stop_time=stop, observers=[obs])
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    loop = float(r.manifest.get("loop_time_s", wall))  # stepping loop only (no load/instantiate)
    ee = np.array([r.columns[f"plant.ee_pose[{i}]"][-1] for i in range(1, 7)])
    return {"wall": wall, "cpu": cpu, "loop": loop, "loop_cpu": obs.cpu, "ee": ee}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--stop", type=float, default=5.0, help="simulated seconds (default 5)")
    ap.add_argument("--step", type=float, default=0.001, help="communication step (default 1 ms)")
    ap.add_argument("--repeat", type=int, default=3, help="alternating repetitions, best taken (default 3)")
    ap.add_argument("--law", choices=("resolved", "both"), default="resolved",
                    help="'both' also times the J+ controller in-process")
    a = ap.parse_args()
    from mm_cosim.fmi.build import build_fmu

    load0 = os.getloadavg()
    for b in ("shape_trajectory", "resolved_motion_controller", "jr2_plant"):
        build_fmu(b)  # build outside the timed region
    co, ip, jp = [], [], []
    for _ in range(max(1, a.repeat)):
        co.append(cosim(a.stop, a.step))
        ip.append(in_process(a.stop, a.step))
        if a.law == "both":
            jp.append(in_process(a.stop, a.step, "jplus"))
    load1 = os.getloadavg()

    def best(rs, key):
        return min(r[key] for r in rs)

    n = ip[0]["n"]
    us = 1e6 / n
    w_co, w_loop, w_in = best(co, "wall"), best(co, "loop"), best(ip, "wall")
    t_ctrl, t_plant, t_traj = best(ip, "ctrl"), best(ip, "plant"), best(ip, "traj")
    master = w_loop - (t_ctrl + t_plant + t_traj)
    c_ctrl, c_plant, c_traj = best(ip, "ctrl_cpu"), best(ip, "plant_cpu"), best(ip, "traj_cpu")
    c_loop = best(co, "loop_cpu")
    c_master = c_loop - (c_ctrl + c_plant + c_traj)
    print(f"S3 resolved eight, JR2 9 dof, h = {a.step * 1e3:g} ms, {a.stop:g} s simulated ({n} steps), "
          f"best of {max(1, a.repeat)}")
    print(f"  load average (1/5/15 min): before {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f}, "
          f"after {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f} (2 cores)")
    print(f"  co-simulation (master + 3 FMUs): wall {w_co:.2f} s (stepping loop {w_loop:.2f} s), "
          f"sim/wall {a.stop / w_co:.2f} (loop only {a.stop / w_loop:.2f}); CPU {best(co, 'cpu'):.2f} s")
    print(f"  in-process blocks (no FMI):      wall {w_in:.2f} s, sim/wall {a.stop / w_in:.2f}; "
          f"CPU {best(ip, 'cpu'):.2f} s, sim/CPU {a.stop / best(ip, 'cpu'):.2f}")
    print(f"  per step, wall (us): controller {t_ctrl * us:.1f}, plant {t_plant * us:.1f}, "
          f"trajectory {t_traj * us:.1f}, master + FMI {master * us:.1f} "
          f"(co-sim loop {w_loop * us:.1f} minus the three blocks)")
    print(f"  per step, CPU (us):  controller {c_ctrl * us:.1f}, plant {c_plant * us:.1f}, "
          f"trajectory {c_traj * us:.1f}, master + FMI {c_master * us:.1f} "
          f"(co-sim loop CPU {c_loop * us:.1f} minus the three blocks); "
          f"co-sim sim/CPU {a.stop / c_loop:.2f}")
    if jp:
        print(f"  J+ controller in-process (same eight): wall {best(jp, 'ctrl') * us:.1f}, "
              f"CPU {best(jp, 'ctrl_cpu') * us:.1f} us per step")
    print(f"  co-simulation / in-process wall: {w_co / w_in:.2f} (loop only: {w_loop / w_in:.2f})")
    ee_co = min(co, key=lambda r: r["wall"])["ee"]
    print(f"  final EE pose difference co-sim vs in-process: {np.abs(ee_co - ip[0]['ee']).max():.2e}")


if __name__ == "__main__":
    sys.exit(main())
