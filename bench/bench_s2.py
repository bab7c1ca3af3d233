"""Benchmark: S2 uncertain run (JR2-3R, adaptive backstepping, h = 1 ms), co-simulation and
in-process, with the per-block split, from one run of this script.

Prints:
* co-simulation through the master (3 pythonfmu FMUs via FMPy, Jacobi), FMUs built
  beforehand: sim time / wall time of the whole run and of the stepping loop;
* the same three blocks stepped in-process without FMI (same Jacobi data flow, same
  parameters as the co-simulation applied): sim time / wall time, and the final EE pose
  difference to the co-simulation (a check that both ran the same system);
* the split in us per communication step: controller, plant and trajectory (each block's
  ``do_step`` timed in the in-process loop, wall and thread CPU time, less the measured cost
  of the clock reads around it: ``time.thread_time`` is a 1-3 us system call on this
  machine) and master + FMI (co-simulation loop wall per step - the three blocks' time
  per step);
* each block alone: the controller and the plant on the inputs recorded in the in-process
  loop and the trajectory, the steps in order in batches of 20 (reference law: 3, also about 1 ms),
  best batch (what a block costs when the
  machine's other jobs do not interrupt it);
* with ``--phases``: where the run's time outside the stepping loop goes (import, SSP load
  and FMU build check, FMU unzip, instantiate, each block's initialize, shutdown, metrics),
  from one short run in a fresh interpreter (first-run import costs, as ``mm-cosim run``);
* with ``--reference``: the controller block with the plain reference law
  (:class:`~mm_cosim.control.backstepping.ReferenceBacksteppingLaw`), alone and on the loop;
* with ``--laws`` (instead of the runs above): every shipped controller and trajectory block
  alone, us per step with the C kernels (:mod:`mm_cosim.kinematics.native`) and with the
  Python fast path (``native = False``), on seeded random states near the robot's home.

The load average (``os.getloadavg``) is printed before and after: the machine may be
shared, the numbers that matter are those of an idle machine. ``--repeat`` runs both
loops alternately and keeps the best (minimum) wall time of each.

    python bench/bench_s2.py [--stop 32] [--ssv uncertain] [--repeat 1] [--reference] [--laws] [--phases]
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np


def _load() -> str:
    return "load average " + ", ".join(f"{x:.2f}" for x in os.getloadavg())


def _blocks(applied: dict, reference: bool = False):
    from mm_cosim.control.backstepping import AdaptiveBacksteppingController, ReferenceBacksteppingLaw
    from mm_cosim.trajectories.s1s2 import S2Trajectory
    from plant_models.jr2_3r import JR23RPlant

    def params(comp, cls):
        names = {p.name for p in cls.PARAMETERS}
        out = {}
        for k, v in applied.items():
            c, _, var = k.partition(".")
            if c == comp and var.split("[")[0] in names:
                out[var] = v
        return out

    class ReferenceController(AdaptiveBacksteppingController):
        def make_law(self, model):
            return ReferenceBacksteppingLaw(model, self.p["K1"], self.p["K2"], self.p["K3"])

        def do_step(self, t, h):
            u = self.u
            sigma = self.law.sigma(u["pose_d"][:3], u["vel_d"][:3], u["acc_d"][:3],
                                   u["eta"], u["xi"], u["ee_pose"][:3], h)
            tw, tj = self.alloc.wheel_joint(sigma)
            self.law.applied(self.alloc.applied(tw, tj))
            self.y["wheel_cmd"][:] = tw
            self.y["joint_cmd"][:] = tj

    ccls = ReferenceController if reference else AdaptiveBacksteppingController
    return (S2Trajectory(**params("traj", S2Trajectory)), ccls(**params("ctrl", ccls)),
            JR23RPlant(**params("plant", JR23RPlant)))


def in_process(applied: dict, steps: int, h: float, reference: bool = False, record: list | None = None,
               precord: list | None = None):
    """(loop wall s, per-block wall s (traj, ctrl, plant), final EE pose, loop CPU s,
    per-block CPU s): Jacobi, every block reads the others' outputs at t, then all step to
    t + h. ``record``/``precord``: lists that receive the controller's/plant's inputs of
    every step. The per-block times include the clock reads around each block
    (:func:`bracket_cost`)."""
    traj, ctrl, plant = _blocks(applied, reference)
    for b in (traj, ctrl, plant):
        b.initialize(0.0)
    tu, cu, pu = traj.u, ctrl.u, plant.u
    ty, cy, py = traj.y, ctrl.y, plant.y
    clock, cpu = time.perf_counter, time.thread_time
    t_tr = t_ct = t_pl = 0.0
    c_tr = c_ct = c_pl = 0.0
    w0, cpu0 = clock(), cpu()
    for k in range(steps):
        t = k * h
        cu["pose_d"][:] = ty["pose_d"]
        cu["vel_d"][:] = ty["vel_d"]
        cu["acc_d"][:] = ty["acc_d"]
        cu["eta"][:] = py["eta_meas"]
        cu["xi"][:] = py["xi_meas"]
        cu["ee_pose"][:] = py["ee_pose_meas"]
        if record is not None:
            record.append(np.concatenate([cu[n] for n in CTRL_INPUTS]))
        pu["wheel_cmd"][:] = cy["wheel_cmd"]
        pu["joint_cmd"][:] = cy["joint_cmd"]
        pu["payload_mass"][:] = ty["payload"]
        pu["wrench"][:] = ty["wrench"]
        if precord is not None:
            precord.append(np.concatenate([pu[n] for n in PLANT_INPUTS]))
        a, ca = clock(), cpu()
        traj.do_step(t, h)
        b, cb = clock(), cpu()
        ctrl.do_step(t, h)
        c, cc = clock(), cpu()
        plant.do_step(t, h)
        d, cd = clock(), cpu()
        t_tr += b - a
        t_ct += c - b
        t_pl += d - c
        c_tr += cb - ca
        c_ct += cc - cb
        c_pl += cd - cc
    wall, cpu_all = clock() - w0, cpu() - cpu0
    return wall, (t_tr, t_ct, t_pl), py["ee_pose"].copy(), cpu_all, (c_tr, c_ct, c_pl)


CTRL_INPUTS = ("pose_d", "vel_d", "acc_d", "eta", "xi", "ee_pose")
PLANT_INPUTS = ("wheel_cmd", "joint_cmd", "payload_mass", "wrench")


def bracket_cost(n: int = 20000) -> tuple[float, float]:
    """(wall, CPU) s that the clock reads around one block add to that block's time in
    :func:`in_process`: ``time.thread_time`` is a system call here (~1-3 us)."""
    clock, cpu = time.perf_counter, time.thread_time
    w = c = 0.0
    for _ in range(n):
        a, ca = clock(), cpu()
        b, cb = clock(), cpu()
        w += b - a
        c += cb - ca
    return w / n, c / n


def alone(block, inputs: list | None, steps: int, h: float, batch: int = 20, names=CTRL_INPUTS) -> float:
    """us per step of ``block.do_step`` alone: the steps in order (inputs replayed from
    ``inputs``, rows of the ports ``names``), timed in batches of ``batch`` steps, best
    batch (filters the other jobs of a shared machine; the port copies are outside the
    timed batches)."""
    block.initialize(0.0)
    clock = time.perf_counter
    best = float("inf")
    names = [(n, len(block.u[n])) for n in names] if inputs is not None else []
    for k0 in range(0, steps - batch + 1, batch):
        rows = []
        for k in range(k0, k0 + batch):
            if inputs is not None:
                row, i = inputs[k], 0
                vals = []
                for n, size in names:
                    vals.append((n, row[i:i + size]))
                    i += size
                rows.append(vals)
        t0 = clock()
        for j, k in enumerate(range(k0, k0 + batch)):
            if rows:
                for n, v in rows[j]:
                    block.u[n][:] = v
            block.do_step(k * h, h)
        best = min(best, clock() - t0)
    return best / batch * 1e6


def _law_blocks():
    """(name, factory(native) -> initialized block, input generator(rng) -> {port: values})."""
    from mm_cosim.control.backstepping import AdaptiveBacksteppingController, BacksteppingController
    from mm_cosim.control.ctc import CTCController
    from mm_cosim.control.double_loop import DoubleLoopController
    from mm_cosim.control.ftc import FTCController, FTCTrajectory
    from mm_cosim.control.jplus import JPlusController, jr2_kinematics
    from mm_cosim.control.lpid import LPIDController
    from mm_cosim.control.npid import NPIDController, NPIDEstimatorController
    from mm_cosim.control.pid import PID
    from mm_cosim.control.resolved_motion import ResolvedMotionController
    from mm_cosim.kinematics.robot import RobotKinematics
    from mm_cosim.robots import load_robot
    from mm_cosim.trajectories.s1s2 import S1S2Trajectory, S2Trajectory
    from mm_cosim.trajectories.shapes import ShapeTrajectory

    kin9, _, rd9 = jr2_kinematics("jr2")
    rd3 = load_robot("jr2_3r")
    rk3 = RobotKinematics(rd3)
    home9 = np.r_[0.0, 0.0, 0.0, rd9.arm.home]
    home3 = np.r_[0.0, 0.0, 0.0, np.asarray(rd3.arm.home)[:3]]
    pose9 = kin9.pose(home9)

    def s3_inputs(rng):
        eta = home9 + rng.normal(scale=0.02, size=9)
        return {"pose_d": pose9 + rng.normal(scale=0.01, size=6), "vel_d": rng.normal(scale=0.05, size=6),
                "eta": eta}

    def s4_inputs(rng):
        d = s3_inputs(rng)
        d.update(acc_d=rng.normal(scale=0.1, size=6), xi=rng.normal(scale=0.05, size=9))
        return d

    def s12_inputs(rng):
        eta = home3 + rng.normal(scale=0.02, size=6)
        mu = rk3.mu(eta)
        return {"pose_d": np.r_[mu + rng.normal(scale=0.01, size=3), 0, 0, 0],
                "vel_d": np.r_[rng.normal(scale=0.05, size=3), 0, 0, 0],
                "acc_d": np.r_[rng.normal(scale=0.1, size=3), 0, 0, 0], "eta": eta,
                "xi": rng.normal(scale=0.05, size=6), "ee_pose": np.r_[mu, 0, 0, 0]}

    def ftc_inputs(rng):
        return {"eta_d": rng.normal(scale=0.5, size=3), "eta_d_dot": rng.normal(scale=0.1, size=3),
                "eta": rng.normal(scale=0.5, size=3)}

    def none(rng):
        return {}

    def mk(cls, **kw):
        def f(native):
            b = cls(**kw)
            b.native = native
            b.initialize(0.0)
            return b
        return f

    return [("resolved_motion (S3)", mk(ResolvedMotionController, R_min=0.705), s3_inputs),
            ("jplus (S3)", mk(JPlusController), s3_inputs),
            ("double_loop (S4)", mk(DoubleLoopController), s4_inputs),
            ("backstepping (S2)", mk(BacksteppingController), s12_inputs),
            ("adaptive_backstepping (S2)", mk(AdaptiveBacksteppingController), s12_inputs),
            ("ctc (S1)", mk(CTCController), s12_inputs),
            ("lpid (S1)", mk(LPIDController), s12_inputs),
            ("npid (S1)", mk(NPIDController), s12_inputs),
            ("npid_estimator (S1)", mk(NPIDEstimatorController), s12_inputs),
            ("ftc (S5)", mk(FTCController), ftc_inputs),
            ("pid (demo)", mk(PID), lambda rng: {"r": rng.normal(size=1), "y": rng.normal(size=1)}),
            ("shape_trajectory eight (S3)", mk(ShapeTrajectory, shape="eight", duration=24.0, t_start=1.0,
                                              size=(0.8, 0.6, 0.1), home=tuple(pose9)), none),
            ("s2_trajectory eight (S2)", mk(S2Trajectory, home=tuple(rk3.mu(home3).tolist()) + (0, 0, 0)), none),
            ("s1_trajectory pickplace (S1)", mk(S1S2Trajectory), none),
            ("ftc_trajectory circle (S5)", mk(FTCTrajectory), none)]


def laws_alone(steps: int = 2000, batch: int = 20) -> None:
    """Every controller / trajectory block alone: us per step, C kernels vs Python fast path."""
    print(f"every block alone, {steps} steps on seeded random inputs, best batch of {batch}; {_load()}")
    print(f"  {'block':32s} {'C kernel':>10s} {'Python':>10s}")
    clock = time.perf_counter
    for name, make, gen in _law_blocks():
        rng = np.random.default_rng(1)
        rows = [gen(rng) for _ in range(steps)]
        res = []
        for native in (None, False):
            b = make(native)
            best = best_copy = float("inf")
            for k0 in range(0, steps - batch + 1, batch):
                t0 = clock()
                for k in range(k0, k0 + batch):
                    for port, v in rows[k].items():
                        b.u[port][:] = v
                    b.do_step(k * 1e-3, 1e-3)
                t1 = clock()
                for k in range(k0, k0 + batch):  # the port copies alone (the master's work): subtracted
                    for port, v in rows[k].items():
                        b.u[port][:] = v
                best, best_copy = min(best, t1 - t0), min(best_copy, clock() - t1)
            res.append(max(best - best_copy, 0.0) / batch * 1e6)
        print(f"  {name:32s} {res[0]:8.1f} us {res[1]:8.1f} us")
    print(f"  {_load()} (after)")


def cosim(system: str, ssv: str, stop: float, h: float):
    from mm_cosim.cosim import run_ssp

    w0, c0 = time.perf_counter(), time.process_time()
    res = run_ssp(system, ssv=ssv, step=h, stop_time=stop)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    loop = float(res.manifest.get("loop_time_s", wall))
    ee = np.array([res.columns[f"plant.ee_pose[{i}]"][-1] for i in range(1, 7)])
    applied = {k: v["value"] for k, v in res.manifest["parameters_applied"].items()}
    return wall, cpu, loop, ee, applied, res


#: phases of a run timed by --phases: (label, module, attribute path); nested ones indented
PHASES = (
    ("load: parse SSP + parameter sets, FMU build check", "mm_cosim.cosim.run", "load"),
    ("  FMU build check (block sources hashed)", "mm_cosim.cosim.factory", "fmu_file"),
    ("  modelDescription.xml read", "mm_cosim.cosim.fmu_unit", "read_description"),
    ("instantiate (FMU unzip, fmi2Instantiate)", "mm_cosim.cosim.master", "Execution.instantiate"),
    ("  FMU unzip", "mm_cosim.cosim.ssp", "safe_extract"),
    ("initialize (parameters, blocks' initialize)", "mm_cosim.cosim.master", "Execution.initialize"),
    ("shutdown (fmi2Terminate, free, temp folders)", "mm_cosim.cosim.master", "Execution.shutdown"),
    ("metrics (incl. their imports)", "mm_cosim.cosim.run", "system_metrics"),
)


def _phases_child(system: str, ssv: str, h: float) -> None:
    """In a fresh interpreter (first-run import costs, as ``mm-cosim run``): wall time of
    each phase of one short run, as JSON on stdout."""
    import functools
    import importlib
    import json

    T: dict[str, float] = {}

    def wrap(label, obj, attr):
        f = getattr(obj, attr)

        @functools.wraps(f)
        def g(*a, **k):
            t0 = time.perf_counter()
            try:
                return f(*a, **k)
            finally:
                key = label
                if label == "block":
                    key = f"  {type(a[0].block).__name__}.initialize (incl. its imports)"
                T[key] = T.get(key, 0.0) + time.perf_counter() - t0
        setattr(obj, attr, g)

    t0 = time.perf_counter()
    import mm_cosim.cosim.run as run  # noqa: F401

    T["import mm_cosim.cosim"] = time.perf_counter() - t0
    for label, mod, path in PHASES:
        obj = importlib.import_module(mod)
        *owner, attr = path.split(".")
        for o in owner:
            obj = getattr(obj, o)
        wrap(label, obj, attr)
    from mm_cosim.fmi.slave import BlockSlave

    wrap("block", BlockSlave, "exit_initialization_mode")
    t1 = time.perf_counter()
    res = run.run_ssp(system, ssv=ssv, step=h, stop_time=10 * h)
    T["run_ssp total (10 steps)"] = time.perf_counter() - t1
    T["  stepping loop (10 steps)"] = float(res.manifest["loop_time_s"])
    print(json.dumps(T))


def phases(system: str, ssv: str, h: float) -> None:
    """Print where a run's time outside the stepping loop goes (fresh interpreter)."""
    import json
    import subprocess

    r = subprocess.run([sys.executable, __file__, "--system", system, "--ssv", ssv, "--phases-child"],
                       capture_output=True, text=True, check=True)
    T = json.loads(r.stdout.strip().splitlines()[-1])
    print(f"outside the stepping loop ({system} --ssv {ssv}, fresh interpreter, 10 steps), wall s; {_load()}")
    order = ["import mm_cosim.cosim"] + [lb for lb, _, _ in PHASES[:6]]
    order += sorted(k for k in T if k.endswith("(incl. its imports)"))
    order += [lb for lb, _, _ in PHASES[6:]] + ["  stepping loop (10 steps)", "run_ssp total (10 steps)"]
    for k in order:
        if k in T:
            print(f"  {k:58s} {T[k]:6.3f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--stop", type=float, default=32.0)
    ap.add_argument("--ssv", default="uncertain")
    ap.add_argument("--system", default="ssp/s2_adaptive_backstepping")
    ap.add_argument("--repeat", type=int, default=1, help="alternate runs, keep the best wall time")
    ap.add_argument("--reference", action="store_true", help="also time the plain reference controller law")
    ap.add_argument("--laws", action="store_true",
                    help="only: every controller and trajectory block alone, C kernels vs Python")
    ap.add_argument("--phases", action="store_true",
                    help="also: where the run's time outside the stepping loop goes (fresh interpreter)")
    ap.add_argument("--phases-child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.phases_child:
        _phases_child(args.system, args.ssv, 0.001)
        return
    if args.laws:
        laws_alone()
        return

    from mm_cosim.fmi.build import build_fmu

    for b in ("s2_trajectory", "adaptive_backstepping_controller", "jr2_3r_plant"):
        build_fmu(b)
    h = 0.001
    steps = int(round(args.stop / h))
    print(f"S2 {args.ssv} ({args.system}), h = {h * 1e3:g} ms, {steps} steps, sim {args.stop:g} s; "
          f"{_load()} (before)")
    best_co = best_ip = None
    for _ in range(max(1, args.repeat)):
        co = cosim(args.system, args.ssv, args.stop, h)
        if best_co is None or co[2] < best_co[2]:
            best_co = co
        rec: list = []
        prec: list = []
        ip = in_process(co[4], steps, h, record=rec, precord=prec)
        if best_ip is None or ip[0] < best_ip[0]:
            best_ip = ip
    wall, cpu, loop, ee_co, applied, res = best_co
    ip_wall, (t_tr, t_ct, t_pl), ee_ip, ip_cpu, (c_tr, c_ct, c_pl) = best_ip
    us = 1e6 / steps
    # the clock reads around each block (thread_time is a system call here): measured, subtracted
    bw, bc = bracket_cost()
    t_tr, t_ct, t_pl = (max(x - bw * steps, 0.0) for x in (t_tr, t_ct, t_pl))
    c_tr, c_ct, c_pl = (max(x - bc * steps, 0.0) for x in (c_tr, c_ct, c_pl))
    ip_net = ip_wall - 3 * bw * steps
    blocks = t_tr + t_ct + t_pl
    # master + FMI: the co-simulation loop less the blocks' own time (the in-process loop's
    # port copies and input recording are not the master's work: printed apart)
    fmi = loop - blocks
    print(f"  co-simulation: wall {wall:.2f} s (loop {loop:.2f} s, outside the loop {wall - loop:.2f} s), "
          f"CPU {cpu:.2f} s -> sim/wall {args.stop / wall:.2f} (loop {args.stop / loop:.2f})")
    print(f"  in-process:    wall {ip_net:.2f} s -> sim/wall {args.stop / ip_net:.2f}; "
          f"co-simulation loop / in-process {loop / ip_net:.2f} (in-process port copies and input "
          f"recording {(ip_net - blocks) * us:.1f} us per step)")
    print(f"  per step: controller {t_ct * us:.1f} us, plant {t_pl * us:.1f} us, trajectory {t_tr * us:.1f} us, "
          f"master + FMI {fmi * us:.1f} us (co-simulation loop {loop * us:.1f} us); the clock reads around "
          f"each block ({bw * 1e6:.1f} us wall, {bc * 1e6:.1f} us CPU) subtracted")
    print(f"  per step (CPU time): controller {c_ct * us:.1f} us, plant {c_pl * us:.1f} us, "
          f"trajectory {c_tr * us:.1f} us; in-process loop {ip_cpu * us:.1f} us, co-simulation run "
          f"{cpu * us:.1f} us")
    print(f"  shares of the co-simulation loop: controller {t_ct / loop:.0%}, plant {t_pl / loop:.0%}, "
          f"trajectory {t_tr / loop:.0%}, master + FMI {fmi / loop:.0%}")
    print(f"  final EE pose, in-process - co-simulation: max |diff| {np.abs(ee_ip - ee_co).max():.2e}")
    traj, ctrl, plant = _blocks(applied)
    a_ctrl, a_traj = alone(ctrl, rec, steps, h), alone(traj, None, steps, h)
    a_pl = alone(plant, prec, steps, h, names=PLANT_INPUTS)
    line = (f"  alone (best batch of 20 steps (reference: 3), inputs replayed): controller {a_ctrl:.1f} us, "
            f"plant {a_pl:.1f} us, trajectory {a_traj:.1f} us")
    if args.reference:
        a_ref = alone(_blocks(applied, reference=True)[1], rec, steps, h, batch=3)  # ~1 ms batches too
        line += f", reference controller law {a_ref:.1f} us (fast / reference {a_ctrl / a_ref:.3f})"
    print(line)
    if args.reference:
        r = in_process(applied, steps, h, reference=True)
        t_ref, c_ref = r[1][1] - bw * steps, r[4][1] - bc * steps
        print(f"  reference controller law: {t_ref * us:.1f} us per step wall, {c_ref * us:.1f} us CPU "
              f"(fast / reference: wall {t_ct / t_ref:.3f}, CPU {c_ct / c_ref:.3f})")
    itae = np.round(res.metrics["tracking"]["position"]["itae"], 3).tolist()
    print(f"  ITAE x/y/z {itae} (status {res.status}); {_load()} (after)")
    if args.phases:
        phases(args.system, args.ssv, h)


if __name__ == "__main__":
    sys.exit(main())
