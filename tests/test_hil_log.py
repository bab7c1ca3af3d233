"""CAN logs of a HIL session (issue 15): one clock, monotonic, flushed, replayable.

ASC and BLF of a complete paced run and the BLF of a SIGKILLed master read back with
``can.LogReader``: time stamps monotonic and near the wall clock of the run (one
monotonic clock anchored at the start), no gaps, every cycle's SYNC present; the
killed run's BLF has a valid header and its frames up to the last 50 ms flush.
``python -m can.player`` replays them (to a ``virtual`` bus, and to a uds bus where
this test counts every frame); the replay's duration is printed, not asserted.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import can
import numpy as np
import pytest

from mm_cosim.cosim.pacing import Pacer
from mm_cosim.hil.udsbus import UnixSocketBus

from test_hil import CFG, Session, _config, _uds_channel
from mm_cosim.hil.emulator import DriveEmulator


def _read(path):
    frames = list(can.LogReader(str(path)))
    ts = np.array([m.timestamp for m in frames])
    return frames, ts


def _replay(path, interface, channel):
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "can.player", "-i", interface, "-c", channel, str(path)],
                       capture_output=True, text=True, timeout=120)
    return r, time.monotonic() - t0


@pytest.mark.parametrize("fmt", ["asc", "blf"])
def test_complete_run_log_reads_back_monotonic_and_replays(tmp_path, fmt):
    cfg = _config(tmp_path)
    cfg.can_log = fmt
    t_wall = time.time()
    s = Session(cfg, tmp_path)
    pacer = Pacer(0.01)
    pacer.start()
    steps = 100
    try:
        for n in range(steps):
            pacer.wait(n)
            s.step(wheels=(2, 2, 2, 2))
    finally:
        s.close()
    path = tmp_path / "logs" / f"can_traffic.{fmt}"
    frames, ts = _read(path)
    assert np.all(np.diff(ts) >= 0), "time stamps go backwards"
    # anchored to the wall clock of this run (ASCReader reads relative times by default)
    first = next(iter(can.ASCReader(str(path), relative_timestamp=False))).timestamp if fmt == "asc" else ts[0]
    assert abs(first - t_wall) < 60
    syncs = [m for m in frames if m.arbitration_id == 0x080 and not m.is_rx]
    assert len(syncs) >= steps
    tpdo = [m for m in frames if 0x181 <= m.arbitration_id <= 0x2FF and m.is_rx]
    assert len(tpdo) >= 2 * 10 * steps
    duration = ts[-1] - ts[0]
    assert np.diff(ts).max() < 0.5 * duration  # no stall-sized gap
    # replay: virtual bus (the check) and a uds bus where every frame is counted
    r, wall = _replay(path, "virtual", f"replay-{os.getpid()}")
    assert r.returncode == 0, r.stderr
    print(f"{fmt}: {len(frames)} frames over {duration:.2f} s, can.player to virtual took {wall:.2f} s "
          f"(ratio {wall / duration:.2f}, load average {os.getloadavg()[0]:.1f})")
    ch = _uds_channel()
    srv = UnixSocketBus(channel=ch, serve=True)
    try:
        proc = subprocess.Popen([sys.executable, "-m", "can.player", "-i", "uds", "-c", ch, str(path)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        got = []
        while proc.poll() is None:
            m = srv.recv(0.05)
            if m is not None:
                got.append(m)
        while (m := srv.recv(0.2)) is not None:
            got.append(m)
        assert proc.returncode == 0, proc.stderr.read()
    finally:
        srv.shutdown()
    assert len(got) == len([m for m in frames if not m.is_error_frame])
    span = got[-1].timestamp - got[0].timestamp
    assert span >= 0.9 * duration  # the replay kept the recorded timing (never faster)
    print(f"{fmt}: replay to uds: {len(got)} frames over {span:.2f} s (log {duration:.2f} s)")


KILLED = textwrap.dedent("""
    import sys, time
    from mm_cosim.hil.config import load_config
    from mm_cosim.hil.adapter import HILParticipant
    from mm_cosim.cosim.pacing import Pacer
    cfg = load_config(sys.argv[1], bus_override={"interface": "uds", "channel": sys.argv[2]})
    cfg.can_log = "blf"
    p = HILParticipant(cfg, period_s=0.01, log_dir=sys.argv[3], signals=False)
    p.instantiate(); p.setup(0.0, None); p.exit_initialization()
    print("ARMED", flush=True)
    pacer = Pacer(0.01); pacer.start()
    n = 0
    while True:
        pacer.wait(n); p.do_step(n * 0.01, 0.01); n += 1
""")


def test_sigkilled_run_blf_reads_back(tmp_path):
    cfg = _config(tmp_path)
    ch = _uds_channel()
    cfg.bus.update(interface="uds", channel=ch)
    emu = DriveEmulator(cfg).start()
    script = tmp_path / "master.py"
    script.write_text(KILLED)
    logs = tmp_path / "logs"
    proc = subprocess.Popen([sys.executable, str(script), str(CFG), ch, str(logs)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ARMED", proc.stderr.read()
        t_end = time.monotonic() + 30
        while emu.n_steps < 80 and time.monotonic() < t_end:
            time.sleep(0.005)
        steps = emu.n_steps
        t_kill = time.time()
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
        emu.stop()
    path = logs / "can_traffic.blf"
    assert path.read_bytes()[:4] == b"LOGG"  # the header was written at open, not left zero
    frames, ts = _read(path)
    assert np.all(np.diff(ts) >= 0)
    syncs = sum(1 for m in frames if m.arbitration_id == 0x080 and not m.is_rx)
    # flushed every 50 ms: nearly every cycle before the kill is in the file (a BLF
    # container would otherwise hold ~2.5 s of this traffic in memory)
    assert syncs >= 0.5 * steps, (syncs, steps)
    print(f"killed run: {syncs} SYNCs logged of {steps} steps; last frame {(t_kill - ts[-1]) * 1e3:.0f} ms "
          f"before the kill")
    r, wall = _replay(path, "virtual", f"replay-{os.getpid()}")
    assert r.returncode == 0, r.stderr
    print(f"killed run: can.player took {wall:.2f} s for {ts[-1] - ts[0]:.2f} s of log")


def test_fast_asc_lines_are_python_cans_ascwriter_lines(tmp_path):
    """The CAN log formats classic data frames itself (the lean path); the text must be
    python-can's ASCWriter's, byte for byte, and a file mixing both reads back."""
    from mm_cosim.hil.canlog import CanLog, SessionClock, asc_line

    frames = [(0x181, b"\x27\x02\x00\x10\xff\x7f", True), (0x080, b"", False),
              (0x7FF, bytes(range(8)), True), (0x000, b"\x81\x00", False), (0x20B, b"\x0f", False)]
    ref = tmp_path / "ref.asc"
    w = can.ASCWriter(str(ref))
    t0 = 1_700_000_000.25
    w.on_message_received(can.Message(timestamp=t0, arbitration_id=1, data=b"", is_extended_id=False))
    mine = []
    for k, (arb, data, rx) in enumerate(frames):
        t = t0 + 0.001234567 * (k + 1) * 997
        w.on_message_received(can.Message(timestamp=t, arbitration_id=arb, data=data, is_rx=rx,
                                          is_extended_id=False, dlc=len(data)))
        mine.append(asc_line(t - w.started, w.channel, arb, len(data), data, rx))
    w.stop()
    lines = ref.read_text().splitlines(keepends=True)
    assert [ln for ln in lines if ln in mine] == mine  # every fast line is in the file, in order

    clock = SessionClock()
    log = CanLog(tmp_path / "mixed.asc", clock)
    t = clock.now()
    for k, (arb, data, rx) in enumerate(frames):
        log.record_raw(t + k * 1e-3, arb, 0, len(data), data, rx)
    log.record(can.Message(arbitration_id=0x18FF0001, data=b"\x01\x02", is_extended_id=True), t + 0.01, False)
    log.record(can.Message(arbitration_id=0x181, is_remote_frame=True, dlc=6, is_extended_id=False),
               t + 0.011, False)
    log.close()
    back = list(can.LogReader(str(tmp_path / "mixed.asc")))
    assert [(m.arbitration_id, bytes(m.data), m.is_rx) for m in back[:len(frames)]] == \
        [(a, d, r) for a, d, r in frames]
    assert back[-2].is_extended_id and back[-2].arbitration_id == 0x18FF0001
    assert back[-1].is_remote_frame and back[-1].dlc == 6
    assert all(b.timestamp >= a.timestamp for a, b in zip(back, back[1:]))
