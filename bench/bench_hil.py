"""HIL timing bench: a 500 Hz loop with 10 CiA 402 drives on the virtual bus.

    python bench/bench_hil.py                 # 3 s per variant (default, quick)
    python bench/bench_hil.py --duration 60   # the issue's 60 s run
    python bench/bench_hil.py --pin 1         # pin the process to CPU 1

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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=3.0, help="seconds per variant (default 3)")
    ap.add_argument("--rate", type=float, default=500.0, help="loop rate in Hz (default 500)")
    ap.add_argument("--pin", type=int, action="append", help="pin to CPU (repeatable)")
    a = ap.parse_args(argv)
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
