"""Cost of one 1 ms step of each plant: in-process (the Block) and as an FMU through the
master (``mm_cosim.cosim.run_ssp``, one plant component, FMU built on demand).

    python bench/bench_plants.py [--steps 2000] [--hifi-steps 500] [--skip-fmu] [--rounds 3] [--ftc-steps 300]
    python bench/bench_plants.py --only-ftc              # the S5 plants only (~1 min)
    EXUDYN_MODULE=default python bench/bench_plants.py   # everything on exudynCPP (range checks)

Prints, per plant and measured in this one run: microseconds per 1 ms step and the ratio
to real time (1 ms / cost; > 1 is faster than real time), the bare Exudyn step (model
only, no drives/outputs) for the reduced plants and the Python part (in-process minus
bare). Velocity mode with a moving command, so the drive loops and friction work. The JR2
reduced plant is also measured on its Python loop (the plant without its compiled kernel,
``plant_models.kernel``), in the same run, and inside the S3 loop of bench/bench_s3.py
(median wall time per step with the trajectory and controller stepped in between, against
the same commands replayed to the plant alone).
The reduced plants run on ``exudynCPPfast`` (plant_models.exudyn_module) with one C call per
1 ms step (``kernel.step_library``); the JR2 reduced plant is measured first in the four
configurations {exudynCPP, exudynCPPfast} x {Exudyn step driven from Python (as before issue 13's
last change), from C}, each in its own child process (the module is chosen once per process),
interleaved over ``--rounds`` rounds, best per configuration: the before/after of one run.
Targets (issue 13 / 16): JR2 reduced <= 30 us per step in-process (>= 33x real time);
rolling-disc JR2 (hifi) >= 5x real time. The hifi plant is also measured against its solver
settings before issue 16 (``HIFI_BEFORE``), interleaved in the same run, with its Newton
iterations and Jacobians per step. The load average is printed with the numbers.
The S5 plants (``ftc_platform_plant`` Exudyn dynamic, ``ftc_platform_plant_hifi`` rolling-disc) are
measured at the S5 communication step (10 ms; the hifi plant takes 10 implicit 1 ms steps, the
dynamic plant 10 RK4 steps), CPU per communication step, configurations 1 and 3, a moving wheel
command, and inside a whole S5 case (``onefault_wpi_a1``, 24 s: trajectory, controller, injector,
the dead wheel from 20 s), in-process and through the master with the four FMUs; target
(issue 16): hifi >= 5x real time. ``--only-ftc`` runs just these.
Costs are CPU time of this process (``time.process_time``; the FMUs run in-process through
FMPy), best of three, so other processes on the 2 shared cores disturb them less than wall
clock would; they still depend on the machine: compare the ratios of one run.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import textwrap
import time
from importlib import import_module
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

PLANTS = (  # block name, module, class, is_hifi
    ("jr2_plant", "plant_models.jr2", "JR2Plant", False),
    ("jr2_3r_plant", "plant_models.jr2_3r", "JR23RPlant", False),
    ("prototype_plant", "plant_models.prototype", "PrototypePlant", False),
    ("jr2_plant_hifi", "plant_models.jr2_hifi", "JR2HifiPlant", True),
)
H = 1e-3
PLANT_JR2 = None  # set in main (the JR2 reduced plant class)


def commands(block):
    s = block.spec()
    return s.allocation() @ np.array([0.2, -0.1, 0.2]) * (s.wheel_radius / 0.127), np.linspace(0.2, -0.2, s.n)


def bench_block(cls, steps: int, python_loop: bool = False) -> tuple[float, float | None]:
    from plant_models import kernel

    saved = kernel._LIB
    if python_loop:  # the plant's Python loop instead of its compiled kernel (plant_models.kernel)
        kernel._LIB = False
    try:
        b = cls(actuator_mode="velocity")
        b.initialize(0.0)
    finally:
        kernel._LIB = saved
    w, j = commands(b)
    b.u["wheel_cmd"][:] = w
    b.u["joint_cmd"][:] = j
    for k in range(min(50, steps)):  # warm-up (hifi: its first Newton Jacobian)
        b.do_step(k * H, H)
    # the block's step and the bare Exudyn step alternate (the same machine state for both)
    m = None if getattr(b, "exact_wheel_angle", False) else b.model
    best = bare = float("inf")
    for rep in range(3):
        t0 = time.process_time()
        for k in range(steps):
            b.do_step((rep * steps + k) * H, H)
        best = min(best, (time.process_time() - t0) / steps)
        if m is not None:
            t0 = time.process_time()
            for _ in range(steps):
                m.step(H)
            bare = min(bare, (time.process_time() - t0) / steps)
    if m is None:
        bare = None
    return best, bare


#: JR2 reduced configurations of bench_configs: (label, EXUDYN_MODULE, Exudyn step driven from C)
CONFIGS = (("exudynCPP, step from Python (before)", "default", False),
           ("exudynCPP, step from C", "default", True),
           ("exudynCPPfast, step from Python", "fast", False),
           ("exudynCPPfast, step from C (after: default)", "fast", True))


def _child(module: str, c_step: bool, steps: int) -> None:
    """One configuration in this (child) process: prints JSON [module loaded, in-process s, bare s]."""
    import json

    from plant_models import kernel
    from plant_models.exudyn_module import module_name

    if not c_step:
        kernel._STEP = False  # the kernel with the Exudyn calls made from Python
    cls = getattr(import_module("plant_models.jr2"), "JR2Plant")
    c, bare = bench_block(cls, steps)
    print(json.dumps([module_name(), c, bare]))


def bench_configs(steps: int, rounds: int) -> dict[str, tuple[str, float, float]]:
    """CONFIGS in child processes, ``rounds`` interleaved rounds, best CPU time per step of each."""
    import json
    import os
    import subprocess

    best: dict[str, tuple[str, float, float]] = {}
    for _ in range(rounds):
        for label, module, c_step in CONFIGS:
            env = dict(os.environ, EXUDYN_MODULE=module)
            r = subprocess.run([sys.executable, __file__, "--child", module, str(int(c_step)), str(steps)],
                               capture_output=True, text=True, env=env, check=True)
            mod, c, bare = json.loads(r.stdout.strip().splitlines()[-1])
            if label not in best or c < best[label][1]:
                best[label] = (mod, c, bare)
    return best


# issue 16 before: Newton to 1e-5 of the predictor residual, one Jacobian per <= 50 steps
HIFI_BEFORE = {"newton_tolerance": 1e-5, "jacobian_steps": 50}


def bench_hifi_settings(cls, steps: int) -> dict[str, tuple[float, float, float]]:
    """The hifi plant with its defaults and with HIFI_BEFORE, interleaved in one run (best
    of three each, same commands as bench_block): CPU time per step (s), Newton iterations
    and Jacobians per timed step."""
    blocks = {}
    for name, params in (("defaults", {}), ("before", HIFI_BEFORE)):
        b = cls(actuator_mode="velocity", **params)
        b.initialize(0.0)
        w, j = commands(b)
        b.u["wheel_cmd"][:] = w
        b.u["joint_cmd"][:] = j
        for k in range(50):
            b.do_step(k * H, H)
        blocks[name] = b
    best = dict.fromkeys(blocks, float("inf"))
    counts = {name: [0, 0] for name in blocks}
    for rep in range(3):
        for name, b in blocks.items():
            it = b.model.solver.it
            n0, j0 = it.newtonStepsCount, it.newtonJacobiCount
            t0 = time.process_time()
            for k in range(steps):
                b.do_step((50 + rep * steps + k) * H, H)
            best[name] = min(best[name], (time.process_time() - t0) / steps)
            counts[name][0] += it.newtonStepsCount - n0
            counts[name][1] += it.newtonJacobiCount - j0
    return {name: (best[name], counts[name][0] / (3 * steps), counts[name][1] / (3 * steps)) for name in blocks}


def in_context(steps: int, reps: int = 3) -> tuple[float, float]:
    """The JR2 plant's median wall time per step (s) in the S3 loop of bench/bench_s3.py
    (trajectory, resolved-motion controller and plant stepped in turn, in-process) and with
    the same commands replayed to a fresh plant alone; best of ``reps``. The plant does the
    same work in both (its final outputs are asserted equal), only its neighbours differ."""
    sys.path.insert(0, str(ROOT / "bench"))
    from bench_s3 import _blocks

    clk = time.perf_counter
    inter, alone = [], []
    for _ in range(reps):
        traj, ctrl, plant = _blocks("resolved")
        for b in (traj, ctrl, plant):
            b.initialize(0.0)
        cu, cy, pu, py, ty = ctrl.u, ctrl.y, plant.u, plant.y, traj.y
        tp, cmds = [], []
        for k in range(steps):
            cu["pose_d"][:] = ty["pose_d"]
            cu["vel_d"][:] = ty["vel_d"]
            cu["eta"][:] = py["eta_meas"]
            pu["wheel_cmd"][:] = cy["wheel_cmd"]
            pu["joint_cmd"][:] = cy["joint_cmd"]
            cmds.append((cy["wheel_cmd"].copy(), cy["joint_cmd"].copy()))
            traj.do_step(k * H, H)
            ctrl.do_step(k * H, H)
            t0 = clk()
            plant.do_step(k * H, H)
            tp.append(clk() - t0)
        ee = py["ee_pose"].copy()
        _, _, p2 = _blocks("resolved")
        p2.initialize(0.0)
        ta = []
        for k, (w, j) in enumerate(cmds):
            p2.u["wheel_cmd"][:] = w
            p2.u["joint_cmd"][:] = j
            t0 = clk()
            p2.do_step(k * H, H)
            ta.append(clk() - t0)
        assert np.array_equal(ee, p2.y["ee_pose"]), "replayed plant differs"
        inter.append(float(np.median(tp)))
        alone.append(float(np.median(ta)))
    return min(inter), min(alone)


SSD = """\
<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription version="1.0" name="bench_{name}"
    xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
    xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon">
  <ssd:System name="bench_{name}">
    <ssd:Elements>
      <ssd:Component name="plant" source="resources/{name}.fmu" type="application/x-fmu-sharedlibrary"/>
    </ssd:Elements>
  </ssd:System>
  <ssd:DefaultExperiment startTime="0.0" stopTime="{stop}"/>
</ssd:SystemStructureDescription>
"""


def bench_fmu(name: str, cls, steps: int) -> float:
    from mm_cosim.cosim import run_ssp
    from mm_cosim.fmi.build import build_fmu

    build_fmu(name)  # not timed
    b = cls()
    w, j = commands(b)
    params = {"plant.actuator_mode": "velocity"}
    params.update({f"plant.wheel_cmd[{i + 1}]": float(v) for i, v in enumerate(w)})
    params.update({f"plant.joint_cmd[{i + 1}]": float(v) for i, v in enumerate(j)})
    with tempfile.TemporaryDirectory() as td:
        short = Path(td) / "short"
        full = Path(td) / "full"
        for d, n in ((short, 10), (full, steps + 10)):
            d.mkdir()
            (d / "SystemStructure.ssd").write_text(textwrap.dedent(SSD.format(name=name, stop=n * H)))
        # the difference of two runs removes load/instantiate/initialize/write costs;
        # best of two each, the machine is shared
        times = {}
        for d in (short, full, short, full):
            t0 = time.process_time()
            run_ssp(d, step=H, params=params)
            dt = time.process_time() - t0
            times[d] = min(times.get(d, float("inf")), dt)
    return (times[full] - times[short]) / steps


FTC_H = 0.01  # the S5 communication step


def bench_ftc(cls, steps: int, config: int) -> float:
    """CPU s per 10 ms communication step of an S5 plant block (velocity mode, moving command)."""
    b = cls(config=config)
    b.initialize(0.0)
    xi = np.array([0.15, -0.05, 0.1])
    best = float("inf")
    for rep in range(4):  # rep 0: warm-up (the hifi plant's first Newton Jacobian)
        t0 = time.process_time()
        for k in range(steps):
            t = (rep * steps + k) * FTC_H
            b.u["wheel_cmd"][:] = b.B @ (xi * np.cos(0.5 * t))
            b.do_step(t, FTC_H)
        if rep:
            best = min(best, (time.process_time() - t0) / steps)
    return best


def bench_ftc_case(plant: str, stop: float = 24.0) -> float:
    """CPU s per communication step of a whole S5 case (all four blocks, in-process Jacobi)."""
    from mm_cosim.faults.study import run_case

    t0 = time.process_time()
    run_case("onefault_wpi_a1", plant=plant, h=FTC_H, stop_time=stop)
    return (time.process_time() - t0) / round(stop / FTC_H)


def bench_ftc_master(plant: str, stop: float = 24.0) -> float:
    """CPU s per communication step of ``ssp/s5_ftc[/plant]`` case onefault_wpi_a1 through the
    master with the four FMUs (FMUs built beforehand, not timed; a 0.5 s run subtracted)."""
    from mm_cosim.cosim import run_ssp
    from mm_cosim.fmi.build import build_fmu
    from mm_cosim.faults.study import BLOCKS, PLANT_BLOCKS

    for b in (*BLOCKS.values(), PLANT_BLOCKS[plant]):
        build_fmu(b)
    ssp = ROOT / "ssp" / "s5_ftc" / ("" if plant == "kinematic" else plant)
    times = {}
    for st in (0.5, stop, 0.5, stop):
        t0 = time.process_time()
        run_ssp(ssp, ssv="onefault_wpi_a1", stop_time=st, record=["plant.eta*"])
        times[st] = min(times.get(st, float("inf")), time.process_time() - t0)
    return (times[stop] - times[0.5]) / round((stop - 0.5) / FTC_H)


def main_ftc(steps: int, skip_fmu: bool = False) -> None:
    import os

    from plant_models.ftc_platform import FTCPlatformDynamic
    from plant_models.ftc_platform_hifi import FTCPlatformHifi

    print(f"S5 plants, CPU per {FTC_H * 1e3:.0f} ms communication step (best of 3 x {steps} steps), "
          f"load average {os.getloadavg()[0]:.2f}:")
    res = {}
    for name, cls in (("ftc_platform_plant", FTCPlatformDynamic), ("ftc_platform_plant_hifi", FTCPlatformHifi)):
        for cfg in (1, 3):
            c = res[name, cfg] = bench_ftc(cls, steps, cfg)
            print(f"  {name:24s} config {cfg}: {c * 1e3:6.2f} ms ({FTC_H / c:5.1f}x real time)", flush=True)
    for plant in ("dynamic", "hifi"):
        c = res[plant] = bench_ftc_case(plant)
        print(f"  whole S5 case onefault_wpi_a1 (24 s), {plant:7s} plant: {c * 1e3:6.2f} ms per step "
              f"({FTC_H / c:5.1f}x real time)", flush=True)
    if not skip_fmu:
        for plant in ("dynamic", "hifi"):
            c = res["fmu", plant] = bench_ftc_master(plant)
            print(f"  the same case through the master (four FMUs, ssp/s5_ftc/{plant}): {c * 1e3:6.2f} ms per step "
                  f"({FTC_H / c:5.1f}x real time)", flush=True)
    worst = max(res["ftc_platform_plant_hifi", 1], res["ftc_platform_plant_hifi", 3])
    print(f"FTC hifi in-process: {FTC_H / worst:.1f}x real time at 10 ms / 1 ms (target >= 5x): "
          f"{'met' if FTC_H / worst >= 5 else 'NOT met'}; whole case {FTC_H / res['hifi']:.1f}x; "
          f"hifi / dynamic cost {worst / max(res['ftc_platform_plant', 1], res['ftc_platform_plant', 3]):.1f}x; "
          f"load average now {os.getloadavg()[0]:.2f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=2000, help="steps per reduced-plant measurement")
    ap.add_argument("--hifi-steps", type=int, default=500, help="steps per hifi measurement")
    ap.add_argument("--skip-fmu", action="store_true", help="in-process only")
    ap.add_argument("--skip-context", action="store_true", help="skip the plant-in-the-S3-loop measurement")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds of the JR2 configurations")
    ap.add_argument("--ftc-steps", type=int, default=300, help="10 ms steps per S5 plant measurement")
    ap.add_argument("--only-ftc", action="store_true", help="only the S5 plants (dynamic, hifi)")
    ap.add_argument("--child", nargs=3, help=argparse.SUPPRESS)  # MODULE C_STEP STEPS (bench_configs)
    a = ap.parse_args(argv)
    if a.child:
        _child(a.child[0], a.child[1] == "1", int(a.child[2]))
        return 0
    if a.only_ftc:
        main_ftc(a.ftc_steps, a.skip_fmu)
        return 0
    import os

    from plant_models.exudyn_module import import_exudyn, module_name

    exudyn = import_exudyn()
    print(f"Exudyn {exudyn.__version__} ({module_name()}), load average {os.getloadavg()[0]:.1f} "
          f"(2 shared cores: compare the numbers of one run)")
    print(f"JR2 reduced in-process, the four configurations in child processes, {a.rounds} interleaved "
          f"rounds (best of each):")
    cf = bench_configs(a.steps, a.rounds)
    c0 = cf[CONFIGS[0][0]][1]
    for label, _, _ in CONFIGS:
        mod, c, bare = cf[label]
        print(f"  {label:45s} {c * 1e6:6.1f} us ({H / c:4.1f}x real time), bare Exudyn {bare * 1e6:5.1f} us, "
              f"the rest {(c - bare) * 1e6:4.1f} us; {c / c0:.2f} of before [{mod}]")
    print(f"  load average {os.getloadavg()[0]:.1f}")
    print(f"{'plant':18s} {'in-process us':>14s} {'x real time':>11s} {'bare Exudyn us':>15s}"
          f" {'Python us':>10s} {'FMU+master us':>14s} {'x real time':>11s}")
    out = {}
    global PLANT_JR2
    PLANT_JR2 = getattr(import_module("plant_models.jr2"), "JR2Plant")
    for name, mod, clsname, hifi in PLANTS:
        cls = getattr(import_module(mod), clsname)
        n = a.hifi_steps if hifi else a.steps
        c, bare = bench_block(cls, n)
        f = None if a.skip_fmu else bench_fmu(name, cls, n)
        out[name] = (c, bare, f)
        bare_s = f"{bare * 1e6:15.1f} {(c - bare) * 1e6:10.1f}" if bare is not None else f"{'-':>15s} {'-':>10s}"
        f_s = f"{f * 1e6:14.1f} {H / f:11.1f}" if f else f"{'-':>14s} {'-':>11s}"
        print(f"{name:18s} {c * 1e6:14.1f} {H / c:11.1f} {bare_s} {f_s}", flush=True)
    c_py, _ = bench_block(PLANT_JR2, a.steps, python_loop=True)
    from plant_models import kernel

    print(f"{'jr2_plant, Python':18s} {c_py * 1e6:14.1f} {H / c_py:11.1f}   (the plant's Python loop, "
          f"MM_COSIM_PLANT_KERNEL=0; compiled kernel {'on' if kernel.library() else 'unavailable'} above)")
    c = out["jr2_plant"][0]
    print(f"compiled kernel vs Python loop, JR2 reduced, same run: {c * 1e6:.1f} vs {c_py * 1e6:.1f} us per step "
          f"({c_py / c:.2f}x)")
    print(f"\nJR2 reduced in-process: {c * 1e6:.1f} us per step, {H / c:.1f}x real time (target <= 30 us, "
          f">= 33x): {'met' if c <= 30e-6 else 'NOT met'}")
    ch = out["jr2_plant_hifi"][0]
    print(f"JR2 hifi in-process: {H / ch:.1f}x real time (target >= 5x): {'met' if H / ch >= 5 else 'NOT met'}"
          f" (on {module_name()}, the module every plant selects unless EXUDYN_MODULE says otherwise)")
    hs = bench_hifi_settings(getattr(import_module("plant_models.jr2_hifi"), "JR2HifiPlant"), a.hifi_steps)
    for name, (c_h, nit, jac) in hs.items():
        label = "defaults" if name == "defaults" else f"before issue 16 ({HIFI_BEFORE})"
        print(f"  hifi, {label}: {c_h * 1e6:.1f} us per step, {H / c_h:.1f}x real time, {nit:.2f} Newton "
              f"iterations and {jac:.3f} Jacobians per step")
    print(f"  hifi defaults / before, same run: {hs['defaults'][0] / hs['before'][0]:.2f} of the CPU time; "
          f"load average {os.getloadavg()[0]:.1f}")
    if out["jr2_plant"][2]:
        print(f"FMI + master overhead on JR2: {out['jr2_plant'][2] / c:.2f}x the in-process cost")
    if not a.skip_context:
        ti, ta = in_context(a.steps)
        print(f"JR2 plant inside the S3 loop (with trajectory + controller, in-process): {ti * 1e6:.1f} us per "
              f"step (median), the same commands replayed alone: {ta * 1e6:.1f} us ({ti / ta:.2f}x: the "
              f"neighbours evict the plant's code and data from the caches)")
    print(f"hifi / reduced JR2 cost: {out['jr2_plant_hifi'][0] / c:.0f}x; load average now {os.getloadavg()[0]:.1f}")
    main_ftc(a.ftc_steps, a.skip_fmu)
    return 0


if __name__ == "__main__":
    sys.exit(main())
