"""HIL timing bench: a 500 Hz loop with 10 CiA 402 drives on the virtual bus.

    python bench/bench_hil.py                 # 3 s per variant (default, quick)
    python bench/bench_hil.py --duration 60   # the issue's 60 s run
    python bench/bench_hil.py --pin 1         # pin the process to CPU 1
    python bench/bench_hil.py --s3 --duration 60   # S3 eight over the uds link (issue 15)
    python bench/bench_hil.py --s3 --duration 60 --rt-priority 0 --rt-priority 20   # and under SCHED_FIFO
    python bench/bench_hil.py --s3 --duration 60 --rates 250,500 --floor   # and the platform's floor
    python bench/bench_hil.py --storm 30      # signal storm: 30 runs, SIGINT/SIGTERM
    python bench/bench_hil.py --s3 --duration 60 --baseline /tmp/base   # before/after rows, one run
        (/tmp/base: another checkout, e.g. ``git archive main | tar -x -C /tmp/base``)

``--floor`` (with ``--s3``) first runs, per rate and priority, the platform's floor: the
master's ``Pacer`` alone in a fresh process (no bus, no FMUs, no work), the same duration,
and counts its wake-ups later than one period: misses no HIL loop on this machine can avoid.

``--s3`` prints per row: misses, lateness, bus round trip, the master's and the emulator's
CPU per cycle (process CPU of every thread per step, start-up excluded: a 60 s run minus a
2 s run), the adapter's own loop CPU count, the unpaced master compute and the load average.

Prints, measured in the same run:
* pacing alone (no bus): step start error p50/p99/max for plain ``sleep`` and for the
  hybrid sleep-then-spin Pacer, and their p99 ratio;
* the full HIL loop (adapter + emulated drives + kinematic plant, in-process on the
  ``virtual`` bus): start lateness, period error (start-to-start minus the period), bus
  round trip, deadline misses (deadline = one period);
* the computed bus load of the configured frame set at 500 kbit/s and 1 Mbit/s and the
  resulting maximum cycle rate (no stuffing / worst-case stuffing).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
#: the checkout whose code the HIL runs use (``--baseline``: an older one, same bench)
CODE = Path(os.environ.get("MM_COSIM_BENCH_CODE", ROOT))


def frame_bits(dlc: int, remote: bool = False) -> tuple[int, int]:
    """Bits on the wire of a classic CAN frame, 11-bit id: (no stuffing, worst case).

    SOF..CRC (34 + 8n bits, stuffable) + CRC delimiter, ACK, EOF (10) + intermission (3).
    """
    n = 0 if remote else dlc
    stuffable = 34 + 8 * n
    nominal = stuffable + 13
    return nominal, nominal + (stuffable - 1) // 4


def cycle_frames(protocol: str, n_drives: int, mode: str = "velocity") -> list[tuple[str, int, bool]]:
    """(name, dlc, remote) of every frame of one cycle of the configured protocol."""
    if protocol == "cia402":
        rpdo = 6 if mode == "velocity" else 4  # controlword + target velocity / torque
        return ([("RPDO1", rpdo, False)] * n_drives + [("SYNC", 0, False)]
                + [("TPDO1", 6, False)] * n_drives + [("TPDO2", 6, False)] * n_drives)
    return ([("Set_Input_Vel", 8, False)] * n_drives + [("Get_Encoder_Estimates RTR", 8, True)] * n_drives
            + [("Get_Encoder_Estimates", 8, False)] * n_drives)


def bus_load_table(protocol: str, n: int, rate_hz: float, heartbeats_per_s: float) -> list[str]:
    frames = cycle_frames(protocol, n)
    nom = sum(frame_bits(d, r)[0] for _, d, r in frames)
    worst = sum(frame_bits(d, r)[1] for _, d, r in frames)
    hb_nom, hb_worst = (x * heartbeats_per_s for x in frame_bits(1))
    out = [f"{protocol}: {len(frames)} frames/cycle, {nom} bits (no stuffing) .. {worst} bits (worst case)"
           f" + heartbeats {heartbeats_per_s:.0f}/s"]
    for br in (500_000, 1_000_000):
        load = (np.array([nom, worst]) * rate_hz + np.array([hb_nom, hb_worst])) / br
        fmax = (br - np.array([hb_nom, hb_worst])) / np.array([nom, worst])
        out.append(f"  {br // 1000:>5} kbit/s: cycle {nom / br * 1e6:.0f}-{worst / br * 1e6:.0f} us, load at "
                   f"{rate_hz:.0f} Hz {load[0] * 100:.0f}-{load[1] * 100:.0f} %, max cycle rate "
                   f"{fmax[1]:.0f}-{fmax[0]:.0f} Hz")
    return out


def stats(x) -> str:
    x = np.asarray(x, dtype=float) * 1e6
    return f"p50 {np.percentile(x, 50):7.1f} us  p99 {np.percentile(x, 99):7.1f} us  max {x.max():8.1f} us"


def pacing_only(period: float, n: int, spin: float) -> np.ndarray:
    from mm_cosim.cosim.pacing import Pacer

    p = Pacer(period, spin_s=spin)
    p.start()
    for k in range(n):
        p.wait(k)
    return np.asarray(p.log.lateness)


def hil_loop(period: float, n: int):
    import can

    from mm_cosim.hil.adapter import HILParticipant
    from mm_cosim.hil.config import load_config
    from mm_cosim.hil.emulator import DriveEmulator
    from mm_cosim.cosim.pacing import Pacer

    cfg = load_config(ROOT / "hil" / "jr2_cia402_emulated.toml")
    cfg.emulator.update(plant="mm_cosim.hil.devplant:KinematicPlant", params={"actuator_mode": "velocity"})
    cfg.emulator.pop("serve", None)
    cfg.feedback_timeout_s = 0.05
    ch = f"bench_hil_{os.getpid()}"
    ebus, mbus = (can.Bus(interface="virtual", channel=ch) for _ in range(2))
    emu = DriveEmulator(cfg, ebus).start()
    p = HILParticipant(cfg, bus=mbus, period_s=period, signals=False)
    p.instantiate()
    p.setup(0.0, None)
    p.exit_initialization()
    vr = [p.variables[f"wheel_cmd[{i}]"].value_reference for i in range(1, 5)]
    pacer = Pacer(period)  # default spin window (auto)
    starts = np.empty(n)
    try:
        pacer.start()
        for k in range(n):
            pacer.wait(k)
            starts[k] = time.perf_counter()
            p.set_real(vr, [1.0, 1.0, 1.0, 1.0])
            p.do_step(k * period, period)
    finally:
        p.free()
        emu.stop()
        ebus.shutdown()
        mbus.shutdown()
    return pacer, np.diff(starts) - period


def storm_config(workdir: Path, channel: str) -> Path:
    """The shipped CiA 402 config on a private uds channel, file names made absolute."""
    text = (CODE / "hil" / "jr2_cia402_emulated.toml").read_text()  # --baseline: its own config
    text = text.replace('"mm-cosim-jr2-cia402"', f'"{channel}"').replace(
        'eds = "cia402_drive.eds"', f'eds = "{CODE / "hil" / "cia402_drive.eds"}"')
    path = Path(workdir) / "storm.toml"
    path.write_text(text)
    return path


def storm_run(workdir, sig: int, delay_s: float, *, stop_time: float = 30.0,
              exit_limit_s: float = 2.0, double: bool = False) -> dict:
    """One signal-storm run: the emulator (kinematic plant) serves a uds bus in this
    process, ``mm-cosim run ssp/s3_resolved --hil`` runs in a child process; ``delay_s``
    after the first plant step the child gets ``sig`` (``double``: twice, 2 ms apart, the
    second Ctrl-C path). Returns what happened: exit time
    after the signal (s), return code, drive states, manifest status, logs readable."""
    import json
    import signal as _signal
    import subprocess

    import can

    from mm_cosim.hil.config import load_config
    from mm_cosim.hil.emulator import DriveEmulator

    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    channel = f"storm-{os.getpid()}-{workdir.name}"
    cfg_path = storm_config(workdir, channel)
    cfg = load_config(cfg_path)
    cfg.emulator.update(plant="mm_cosim.hil.devplant:KinematicPlant", params={"actuator_mode": "velocity"})
    out = workdir / "run"
    emu = DriveEmulator(cfg).start()
    res: dict = {"signal": _signal.Signals(sig).name, "delay_s": delay_s}
    try:
        proc = subprocess.Popen([sys.executable, "-m", "mm_cosim.cli.main", "run", "ssp/s3_resolved",
                                 "--ssv", "eight", "--stop-time", str(stop_time), "--hil", str(cfg_path),
                                 "--out", str(out)], cwd=ROOT, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        t_end = time.monotonic() + 120
        while emu.n_steps < 1 and proc.poll() is None and time.monotonic() < t_end:
            time.sleep(0.005)
        time.sleep(delay_s)
        t_sig = time.monotonic()
        res["signalled"] = proc.poll() is None  # False: the run ended (or failed) before
        if proc.poll() is None:
            proc.send_signal(sig)
            if double:
                time.sleep(0.002)
                proc.send_signal(sig)
        try:
            stdout, stderr = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            stdout, stderr = proc.communicate()
            res["hung"] = True
        res["exit_s"] = time.monotonic() - t_sig
        res["returncode"] = proc.returncode
        res["steps_before_signal"] = emu.n_steps
        time.sleep(0.05)
        res["states"] = sorted({st.name for st in emu.states()})
        res["stderr_tail"] = stderr[-600:]
        man = out / "manifest.json"
        res["status"] = json.loads(man.read_text())["status"] if man.exists() else None
        res["results"] = (out / "timeseries.parquet").exists()
        asc = out / "can_traffic.asc"
        try:
            ts = [m.timestamp for m in can.LogReader(str(asc))]
            res["log_frames"] = len(ts)
            res["log_monotonic"] = bool(np.all(np.diff(ts) >= 0))
        except Exception as e:  # noqa: BLE001 - reported
            res["log_frames"], res["log_error"] = 0, f"{type(e).__name__}: {e}"
        res["ok"] = (res["exit_s"] <= exit_limit_s and not res.get("hung")
                     and res["states"] == ["SWITCH_ON_DISABLED"] and res["status"] in ("incomplete", "failed")
                     and res["results"] and res.get("log_frames", 0) > 0 and res.get("log_monotonic", False))
    finally:
        emu.stop()
    return res


def signal_storm(n: int, seed: int = 1, workdir: Path | None = None) -> int:
    import random
    import signal as _signal
    import tempfile

    import logging

    logging.getLogger("mm_cosim.hil.emulator").setLevel(logging.ERROR)
    rng = random.Random(seed)
    base = Path(workdir or tempfile.mkdtemp(prefix="mm-cosim-storm-"))
    print(f"# signal storm: {n} runs, seed {seed}, load average {os.getloadavg()[0]:.2f}")
    fails = 0
    exits = []
    for i in range(n):
        sig = rng.choice([_signal.SIGINT, _signal.SIGTERM])
        r = storm_run(base / f"r{i:02d}", sig, rng.uniform(0.0, 1.5))
        exits.append(r["exit_s"])
        fails += not r["ok"]
        print(f"run {i:2d}: {r['signal']:7s} after {r['delay_s']:.2f} s: exit {r['exit_s']:.2f} s, "
              f"rc {r['returncode']}, drives {','.join(r['states'])}, status {r['status']}, "
              f"log {r.get('log_frames')} frames monotonic={r.get('log_monotonic')} "
              f"{'ok' if r['ok'] else 'FAILED ' + ('(ended before the signal) ' if not r['signalled'] else '') + r['stderr_tail'][-300:]}",
              flush=True)
    print(f"# {n - fails} of {n} ok; exit after signal p50 {np.percentile(exits, 50):.2f} s, "
          f"max {max(exits):.2f} s; load average {os.getloadavg()[0]:.2f}")
    return 1 if fails else 0


ECHO = """
import sys, can
bus = can.Bus(interface="uds", channel=sys.argv[1], serve=True)
print("READY", flush=True)
while True:
    m = bus.recv(1.0)
    if m is not None:
        if m.arbitration_id == 0x7FF:
            break
        bus.send(m)
bus.shutdown()
"""


def link_round_trip(n: int = 2000) -> np.ndarray:
    """Per-frame round trip (s) of the uds link: this process -> echo server process -> back."""
    import subprocess

    import can

    ch = f"bench-echo-{os.getpid()}"
    proc = subprocess.Popen([sys.executable, "-c", ECHO, ch], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "READY"
        bus = can.Bus(interface="uds", channel=ch)
        m = can.Message(arbitration_id=0x181, data=bytes(6), is_extended_id=False)
        rt = np.empty(n)
        for k in range(n + 100):
            t0 = time.perf_counter()
            bus.send(m)
            bus.recv(1.0)
            if k >= 100:  # warm-up
                rt[k - 100] = time.perf_counter() - t0
        bus.send(can.Message(arbitration_id=0x7FF, is_extended_id=False))
        bus.shutdown()
        proc.wait(5)
    finally:
        if proc.poll() is None:
            proc.kill()
    return rt


def _bench_config(workdir: Path, channel: str, wheels_only: bool = False, plant: str = "jr2",
                  rt_priority: int = 0) -> Path:
    text = storm_config(workdir, channel).read_text()
    if rt_priority:
        text = text.replace("[session]\n", f"[session]\nrt_priority = {rt_priority}\n", 1)
    text = text.replace('deadline_policy = "warn"', 'deadline_policy = "warn"').replace(
        "feedback_timeout_ms = 500", "feedback_timeout_ms = 200")
    if plant == "dev":
        text = text.replace('plant = "jr2_plant"', 'plant = "mm_cosim.hil.devplant:KinematicPlant"')
        text = text.replace("joint_kp = [-1.0, -1.0, -1.0, -1.0, 0.15, 0.15]\n", "").replace(
            "joint_ki = [-1.0, -1.0, -1.0, -1.0, 4.0, 4.0]\n", "")
    if wheels_only:
        head, _, _ = text.partition('[[drives]]\nname = "shoulder"')
        text = head
    path = Path(workdir) / f"bench-{'wheels' if wheels_only else 'all'}-{plant}.toml"
    path.write_text(text)
    return path


def _emulator(cfg_path: Path, rt_priority: int = 0):
    import subprocess

    cmd = [sys.executable, "-m", "mm_cosim.cli.main", "emulate-drives", str(cfg_path)]
    if rt_priority:
        cmd += ["--rt-priority", str(rt_priority)]
    proc = subprocess.Popen(cmd, cwd=CODE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    line = proc.stdout.readline()
    if "emulating" not in line:
        proc.kill()
        raise RuntimeError(f"emulator did not start: {line!r}")
    return proc


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far (Linux /proc)."""
    try:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def _children_cpu_s() -> float:
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def s3_variant(workdir: Path, rate: float, duration: float, plant: str, rt_priority: int = 0,
               short: float = 2.0) -> dict:
    """S3 eight through the CLI (``mm-cosim run ... --hil``), emulator in its own process.

    Three runs on one emulator: paced ``duration`` s, paced ``short`` s and unpaced 3 s.
    CPU per cycle of the master process (every thread, start-up excluded) and of the
    emulator process = (CPU of the long run - CPU of the short run) / (difference in steps):
    the same for any version of the code (``--baseline``)."""
    import json
    import signal as _signal
    import subprocess

    h = 1.0 / rate
    ch = f"bench-s3-{os.getpid()}-{int(rate)}-{rt_priority}"
    cfg = _bench_config(workdir, ch, plant=plant, rt_priority=rt_priority)
    emu = _emulator(cfg, rt_priority)
    out: dict = {"rate_hz": rate, "drives": 10, "rt": rt_priority}
    cpu: dict = {}
    try:
        for kind, stop in (("paced", duration), ("short", short), ("unpaced", min(duration, 3.0))):
            od = workdir / f"s3-{int(rate)}-{kind}"
            cmd = [sys.executable, "-m", "mm_cosim.cli.main", "run", "ssp/s3_resolved", "--ssv", "eight",
                   "--stop-time", str(stop), "--step", repr(h), "--hil", str(cfg), "--out", str(od)]
            if kind == "unpaced":
                cmd.append("--no-real-time")
            c0, m0 = _cpu_s(emu.pid), _children_cpu_s()
            r = subprocess.run(cmd, cwd=CODE, capture_output=True, text=True, timeout=600)
            emu_cpu, master_cpu = _cpu_s(emu.pid) - c0, _children_cpu_s() - m0
            man = json.loads((od / "manifest.json").read_text())
            st = man.get("hil", {}).get("plant", {})
            cpu[kind] = (st.get("steps") or 0, emu_cpu, master_cpu)
            if kind == "paced":
                out.update(_miss_steps(od / "hil_timing.jsonl", h))
                out.update(status=man["status"], steps=st.get("steps"), misses=st.get("deadline_misses"),
                           late_p50=st.get("lateness_p50_s"), late_p99=st.get("lateness_p99_s"),
                           bus_p50=st.get("bus_p50_s"), bus_p99=st.get("bus_p99_s"),
                           real_time=st.get("real_time"), rc=r.returncode,
                           compute_adapter=st.get("compute_p50_s"),
                           master_loop_cpu=st.get("cpu_per_step_s"))
            elif kind == "unpaced":
                per = man["loop_time_s"] / max(1, man["steps_done"])
                out.update(cycle_unpaced=per, compute_master=per - (st.get("bus_p50_s") or 0.0))
    finally:
        emu.send_signal(_signal.SIGTERM)
        emu.wait(10)
    (n1, e1, m1), (n2, e2, m2) = cpu["paced"], cpu["short"]
    if n1 > n2:
        out.update(emu_cpu=(e1 - e2) / (n1 - n2), master_cpu=(m1 - m2) / (n1 - n2))
    return out


def _thread_cpu_s() -> dict[str, float]:
    """CPU seconds of every live thread of this process by thread name (each thread's
    own CPU clock, ``pthread_getcpuclockid``: ns resolution)."""
    import threading

    out: dict[str, float] = {}
    for t in threading.enumerate():
        try:
            c = time.clock_gettime(time.pthread_getcpuclockid(t.ident))
        except (OSError, TypeError, AttributeError):
            continue
        out[t.name] = out.get(t.name, 0.0) + c
    return out


def _miss_steps(path: Path, h: float) -> dict:
    """Where the misses of a run were: ``miss_at`` = "steps a-b (t0-t1 s after the
    first step)" of the first cluster (and how many clusters), from ``hil_timing.jsonl``."""
    try:
        from mm_cosim.cosim.pacing import TimingLog

        a = TimingLog.load(path).arrays()
    except Exception:  # noqa: BLE001 - an older checkout without the log: nothing to add
        return {}
    k = np.flatnonzero(a["miss"] > 0)
    if not k.size:
        return {"miss_at": "-"}
    cuts = np.flatnonzero(np.diff(k) > 10) + 1
    groups = np.split(k, cuts)
    g = groups[0]
    return {"miss_at": f"steps {g[0]}-{g[-1]} ({g[0] * h:.2f}-{g[-1] * h:.2f} s)"
                       + (f" +{len(groups) - 1} more clusters" if len(groups) > 1 else "")}


def wheels_500(workdir: Path, duration: float, plant: str, rate: float = 500.0, rt_priority: int = 0,
               drives: int = 4) -> dict:
    """The protocol and pacer directly, without the S3 adapter and controllers: 500 Hz with
    the 4 wheel drives (the issue's row), or ``drives=10`` (``--proto``: the bus cost of a
    10-drive cycle alone); commands = sines of the S3 eight's wheel-speed size. Also the
    master's CPU per cycle by thread (loop, bus receive, CAN log, heartbeat)."""
    import signal as _signal
    import threading

    from mm_cosim.hil.config import load_config
    from mm_cosim.hil.config import open_bus
    from mm_cosim.cosim.pacing import Pacer
    from mm_cosim.hil.protocols import get_protocol

    h = 1.0 / rate
    ch = f"bench-w-{os.getpid()}-{rt_priority}-{drives}"
    cfg_path = _bench_config(workdir, ch, wheels_only=drives == 4, plant=plant)
    emu = _emulator(cfg_path, rt_priority)
    if rt_priority:
        from mm_cosim.cosim.pacing import set_realtime_priority

        set_realtime_priority(rt_priority)
    cfg = load_config(cfg_path)
    bus = open_bus(cfg)
    proto = get_protocol("cia402")(cfg, bus, period_s=h, limits=None,
                                   can_log=Path(workdir) / f"can-{drives}.asc")
    n = int(duration * rate)
    comp = np.empty(n)
    busrt = np.empty(n)
    nd = proto.n
    phase = np.arange(nd) * 0.5
    amp = np.array([3.0 if d.axis == "wheel" else 0.3 for d in proto.drives])
    try:
        proto.open()
        proto.arm()
        pacer = Pacer(h)
        c0, p0, th0 = _cpu_s(emu.pid), time.process_time(), _thread_cpu_s()
        pacer.start()
        for k in range(n):
            pacer.wait(k)
            t0 = time.perf_counter()
            t = k * h
            u = amp * np.sin(2 * np.pi * 0.1 * t + phase)
            fb = proto.cycle(u)
            busrt[k] = fb.bus_s
            comp[k] = time.perf_counter() - t0 - fb.bus_s
        emu_cpu, master_cpu, th1 = _cpu_s(emu.pid) - c0, time.process_time() - p0, _thread_cpu_s()
    finally:
        proto.shutdown()
        bus.shutdown()
        emu.send_signal(_signal.SIGTERM)
        emu.wait(10)
        if rt_priority:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    lat = np.asarray(pacer.log.lateness)
    k = np.flatnonzero(lat > h)
    miss_at = "-" if not k.size else f"steps {k[0]}-{k[-1]} ({k[0] * h:.2f}-{k[-1] * h:.2f} s)"
    main = threading.main_thread().name
    threads = {("loop" if k == main else k.replace("mm-cosim-", "")): (th1[k] - th0.get(k, 0.0)) / n
               for k in th1}
    return {"rate_hz": rate, "drives": nd, "steps": n, "misses": int(np.sum(lat > h)),
            "late_p50": float(np.percentile(lat, 50)), "late_p99": float(np.percentile(lat, 99)),
            "bus_p50": float(np.percentile(busrt, 50)), "bus_p99": float(np.percentile(busrt, 99)),
            "compute_master": float(np.percentile(comp, 50)), "rt": rt_priority, "emu_cpu": emu_cpu / n,
            "master_cpu": master_cpu / n, "threads": threads, "miss_at": miss_at}


def _us(v) -> str:
    return "-" if v is None else f"{v * 1e6:.0f} us"


def floor_one(rate: float, duration: float, rt_priority: int) -> dict:
    """The platform floor in this process: the Pacer alone at ``rate`` for ``duration`` s."""
    from mm_cosim.cosim.pacing import set_realtime_priority

    set_realtime_priority(rt_priority)
    period = 1.0 / rate
    late = pacing_only(period, int(duration * rate), spin=None)
    return {"steps": int(late.size), "misses": int((late > period).sum()), "late_p50": float(np.percentile(late, 50)),
            "late_p99": float(np.percentile(late, 99)), "late_max": float(late.max())}


def platform_floor(rates, duration: float, rt_priorities) -> None:
    """Print the floor rows (:func:`floor_one` in a subprocess per rate and priority)."""
    import json
    import subprocess

    print("# platform floor: the Pacer alone in a fresh process (no bus, no FMUs, no work), "
          "wake-ups later than one period")
    for prio in rt_priorities:
        for rate in rates:
            if rate.startswith("proto"):
                continue
            r = json.loads(subprocess.run(
                [sys.executable, __file__, "--floor-one", rate, "--duration", str(duration),
                 "--rt-priority", str(prio)], capture_output=True, text=True, check=True).stdout)
            print(f"floor {float(rate):.0f} Hz, SCHED_FIFO {prio or 'off'}: {r['misses']} of {r['steps']} wake-ups "
                  f"later than one period; lateness p50 {_us(r['late_p50'])}, p99 {_us(r['late_p99'])}, "
                  f"max {_us(r['late_max'])}; load {os.getloadavg()[0]:.1f}", flush=True)


def one_variant(rate: str, duration: float, plant: str, rt_priority: int) -> dict:
    """One row of the S3 table, in this process (the code under test is on ``sys.path``)."""
    import tempfile

    work = Path(tempfile.mkdtemp(prefix="mm-cosim-bench-hil-"))
    if rate.startswith("proto"):  # the protocol alone with the 10 drives, e.g. "proto250"
        return wheels_500(work, duration, plant, rate=float(rate[5:]), rt_priority=rt_priority, drives=10)
    return (wheels_500(work, duration, plant, rt_priority=rt_priority) if rate == "500" else
            s3_variant(work, float(rate), duration, plant, rt_priority=rt_priority))


def _variant_in(code: Path, rate: str, duration: float, plant: str, rt_priority: int) -> dict:
    """:func:`one_variant` in a child process running the checkout ``code`` (its ``src``
    and root first on ``PYTHONPATH``, its root as working folder): before/after rows of one
    bench run come from the same script and the same machine state."""
    import json
    import subprocess

    env = dict(os.environ, MM_COSIM_BENCH_CODE=str(code),
               PYTHONPATH=os.pathsep.join([str(code / "src"), str(code)]))
    r = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--one", rate, "--duration",
                        str(duration), "--plant", plant, "--rt-priority", str(rt_priority)],
                       cwd=code, env=env, capture_output=True, text=True, timeout=1200)
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
    if r.returncode or not lines:
        raise RuntimeError(f"bench variant {rate} Hz in {code} failed: {r.stderr[-2000:]}")
    return json.loads(lines[-1])


def s3_bench(duration: float, plant: str, rt_priorities=(0,), rates=("100", "250", "500"),
             baseline: Path | None = None) -> int:
    print(f"# HIL S3 bench: CiA 402, emulator (plant {plant}) in a separate process over the uds link; "
          f"{duration:.0f} s per rate; {os.cpu_count()} CPUs, load average {os.getloadavg()}", flush=True)
    if baseline is not None:
        print(f"# each row twice, back to back: 'before' = code of {baseline}, 'after' = code of {ROOT}")
    rt = link_round_trip()
    print(f"uds link, one frame there and back (2 processes): p50 {np.percentile(rt, 50) * 1e6:.0f} us, "
          f"p99 {np.percentile(rt, 99) * 1e6:.0f} us, max {rt.max() * 1e6:.0f} us", flush=True)
    print("# master CPU/cycle, emulator CPU/cycle: process CPU (all threads) per step, start-up excluded; "
          "master loop CPU: the adapter's own count from its first to its last step")
    print("| code | rate | drives | SCHED_FIFO | steps | misses | lateness p50 | lateness p99 | bus p50 | bus p99 | "
          "master CPU/cycle | master loop CPU | master compute/cycle | adapter compute p50 | "
          "emulator CPU/cycle | load |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    codes = [("before", Path(baseline)), ("after", ROOT)] if baseline is not None else [("this", None)]
    for prio in rt_priorities:
        for rate in rates:
            for label, code in codes:
                r = (one_variant(rate, duration, plant, prio) if code is None
                     else _variant_in(code, rate, duration, plant, prio))
                what = " (protocol only)" if rate.startswith("proto") else ""
                print(f"| {label} | {r['rate_hz']:.0f} Hz{what} | {r['drives']} | {prio or 'off'} | {r.get('steps')} | "
                      f"{r.get('misses')} | {_us(r.get('late_p50'))} | {_us(r.get('late_p99'))} | "
                      f"{_us(r.get('bus_p50'))} | {_us(r.get('bus_p99'))} | {_us(r.get('master_cpu'))} | "
                      f"{_us(r.get('master_loop_cpu'))} | {_us(r.get('compute_master'))} | "
                      f"{_us(r.get('compute_adapter'))} | {_us(r.get('emu_cpu'))} | {os.getloadavg()[0]:.1f} |",
                      flush=True)
                if r.get("miss_at") not in (None, "-"):
                    print(f"|  | misses at {r['miss_at']} |", flush=True)
                if r.get("threads"):
                    print("|  | master CPU/cycle by thread: " + ", ".join(
                        f"{k} {v * 1e6:.0f} us" for k, v in sorted(r["threads"].items(), key=lambda kv: -kv[1])
                        if v > 0) + " |", flush=True)
    print(f"# load average after: {os.getloadavg()}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=3.0, help="seconds per variant (default 3)")
    ap.add_argument("--rate", type=float, default=500.0, help="loop rate in Hz (default 500)")
    ap.add_argument("--pin", type=int, action="append", help="pin to CPU (repeatable)")
    ap.add_argument("--storm", type=int, metavar="N",
                    help="signal storm: N HIL runs, SIGINT/SIGTERM at a random time (issue 15)")
    ap.add_argument("--s3", action="store_true",
                    help="S3 eight at 100 Hz and 250 Hz (10 drives) and 500 Hz (4 wheel drives), "
                         "emulator in a separate process over the uds link; per-frame link round trip")
    ap.add_argument("--plant", choices=["jr2", "dev"], default="jr2",
                    help="--s3: emulator plant (jr2: Exudyn JR2; dev: kinematic dev plant)")
    ap.add_argument("--rt-priority", type=int, action="append",
                    help="--s3: also run master and emulator under SCHED_FIFO at this priority "
                         "(repeatable; 0 = default scheduling; needs CAP_SYS_NICE)")
    ap.add_argument("--rates", default="100,250,500",
                    help="--s3: rows to run (default 100,250,500; 500 = the 4 wheel drives; "
                         "protoR = the protocol alone with the 10 drives at R Hz, no controllers)")
    ap.add_argument("--baseline", type=Path, metavar="CHECKOUT",
                    help="--s3: also run every row with the code of another checkout (e.g. `git "
                         "archive main | tar -x -C /tmp/base`), back to back: before/after in one run")
    ap.add_argument("--floor", action="store_true",
                    help="--s3: first the platform floor per rate (the Pacer alone, no work, same duration)")
    ap.add_argument("--floor-one", metavar="RATE", help=argparse.SUPPRESS)  # one floor row as JSON
    ap.add_argument("--one", metavar="RATE", help=argparse.SUPPRESS)  # one row as JSON (--baseline)
    a = ap.parse_args(argv)
    if a.floor_one:
        import json

        print(json.dumps(floor_one(float(a.floor_one), a.duration, (a.rt_priority or [0])[0])))
        return 0
    if a.one:
        import json

        print(json.dumps(one_variant(a.one, a.duration, a.plant, (a.rt_priority or [0])[0])))
        return 0
    if a.storm:
        return signal_storm(a.storm)
    if a.s3 and a.floor:
        platform_floor(a.rates.split(","), a.duration, tuple(a.rt_priority or (0,)))
    if a.s3:
        return s3_bench(a.duration, a.plant, tuple(a.rt_priority or (0,)), tuple(a.rates.split(",")),
                        baseline=a.baseline)
    if a.pin:
        from mm_cosim.cosim.pacing import pin_cpu

        print("pinned to CPUs", pin_cpu(a.pin))
    period = 1.0 / a.rate
    n = int(a.duration * a.rate)
    print(f"# HIL bench: {a.rate:.0f} Hz, {n} steps per variant, {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.2f}")
    plain = pacing_only(period, n, spin=0.0)
    hybrid = pacing_only(period, n, spin=300e-6)
    print(f"pacing, plain sleep      : {stats(plain)}")
    print(f"pacing, sleep + 300us spin: {stats(hybrid)}")
    print(f"  p99 ratio plain / hybrid: {np.percentile(plain, 99) / np.percentile(hybrid, 99):.1f}")
    from mm_cosim.cosim.pacing import auto_spin_s

    print(f"  default (auto) spin window here: {auto_spin_s() * 1e6:.0f} us")
    pacer, period_err = hil_loop(period, n)
    s = pacer.log.arrays()
    print(f"HIL loop, 10 drives, virtual bus (in-process emulator + kinematic plant):")
    print(f"  start lateness : {stats(s['lateness_s'])}")
    print(f"  period error   : {stats(np.abs(period_err))}")
    print(f"  bus round trip : {stats(s['bus_s'][np.isfinite(s['bus_s'])])}")
    print(f"  deadline misses: {int(s['miss'].sum())} of {n} (deadline = one period, {period * 1e3:.1f} ms)")
    print(f"  round trip / period: {np.percentile(s['bus_s'], 50) / period:.2f} (p50)")
    # heartbeats: master 100/s (10 ms) + 10 drives at 50/s (20 ms), as in the shipped config
    for line in bus_load_table("cia402", 10, a.rate, 100 + 10 * 50) + \
            bus_load_table("odrive", 10, a.rate, 10 * 10):
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
