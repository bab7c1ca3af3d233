"""Stop without deadlock (issue 15): SIGINT/SIGTERM during a HIL run of the real CLI.

The emulator (kinematic plant) serves a private uds bus in the test process; the master
is ``mm-cosim run ssp/s3_resolved --hil`` in a child process. A signal only sets a flag;
the control loop runs quick stop -> disable -> logs -> results. Checked per run: the
child exits (pytest-timeout is the hang guard: no wall-clock assertion here, the 2 s
figure comes from ``bench/bench_hil.py --storm 30``), every drive ends SWITCH_ON_DISABLED
(not only quick-stopped), the results folder has a manifest (status incomplete) and
the CAN log reads back with monotonic time stamps.
"""
from __future__ import annotations

import importlib.util
import signal
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
if not (ROOT / "ssp" / "s3_resolved" / "SystemStructure.ssd").exists():
    pytest.skip("ssp/s3_resolved not present", allow_module_level=True)


def _bench():
    spec = importlib.util.spec_from_file_location("bench_hil", ROOT / "bench" / "bench_hil.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


bench = _bench()


def _check(r):
    assert not r.get("hung"), r
    assert r["states"] == ["SWITCH_ON_DISABLED"], r
    assert r["status"] == "incomplete" and r["results"], r
    # as the master's own signal handling: 128 + signal (130 SIGINT, 143 SIGTERM)
    assert r["returncode"] == 128 + int(getattr(signal, r["signal"])), r
    assert "e-stop" in r["stderr_tail"] or r.get("double"), r
    assert r["log_frames"] > 0 and r["log_monotonic"], r


# a handful of runs in the suite (seeded times); the full 30 are bench/bench_hil.py --storm 30
@pytest.mark.timeout(120)
@pytest.mark.parametrize("sig,delay", [(signal.SIGINT, 0.0), (signal.SIGTERM, 0.37),
                                       (signal.SIGINT, 0.81), (signal.SIGTERM, 1.23)])
def test_signal_stops_disables_and_writes(tmp_path, sig, delay):
    r = bench.storm_run(tmp_path, sig, delay, exit_limit_s=float("inf"))
    _check(r)
    assert "drives disabled" in r["stderr_tail"] and f"e-stop ({signal.Signals(sig).name})" in r["stderr_tail"]


@pytest.mark.timeout(120)
def test_second_sigint_forces_stop_frames(tmp_path):
    """Two Ctrl-C 2 ms apart: the second pushes quick stop + disable out lock-free."""
    r = bench.storm_run(tmp_path, signal.SIGINT, 0.3, exit_limit_s=float("inf"), double=True)
    r["double"] = True
    assert not r.get("hung"), r
    assert r["states"] == ["SWITCH_ON_DISABLED"], r
    assert r["results"] and r["status"] == "incomplete", r
    assert r["returncode"] == 130, r
    assert r["log_frames"] > 0 and r["log_monotonic"], r


@pytest.mark.timeout(60)
def test_blocked_control_loop_stopper_thread_disables(tmp_path):
    """The loop does not come back (another unit blocks it): the stopper thread, which
    owns no bus lock, runs the stop sequence; the loop raises when it returns."""
    import itertools
    import os
    import time

    import can

    from mm_cosim.errors import HILError, Interrupted
    from mm_cosim.hil.adapter import HILParticipant
    from mm_cosim.hil.emulator import DriveEmulator
    from mm_cosim.hil.protocols.cia402 import CiA402State

    from test_hil import _config

    cfg = _config(tmp_path)
    ch = f"hil_stopper_{os.getpid()}"
    ebus, mbus = (can.Bus(interface="virtual", channel=ch) for _ in itertools.repeat(None, 2))
    emu = DriveEmulator(cfg, ebus).start()
    p = HILParticipant(cfg, bus=mbus, log_dir=tmp_path / "logs", period_s=0.01, signals=True)
    old = signal.getsignal(signal.SIGINT)
    try:
        p.instantiate()
        p.setup(0.0, None)
        p.exit_initialization()
        p.do_step(0.0, 0.01)
        os.kill(os.getpid(), signal.SIGINT)  # the handler only sets the flag
        assert p.stop_requested == "SIGINT"
        t_end = time.monotonic() + 20
        while not all(st == CiA402State.SWITCH_ON_DISABLED for st in emu.states()) and \
                time.monotonic() < t_end:
            time.sleep(0.02)  # the "blocked" loop: no do_step
        assert all(st == CiA402State.SWITCH_ON_DISABLED for st in emu.states()), emu.states()
        assert "control loop blocked" in p.estop_reason
        with pytest.raises(HILError, match=r"e-stop \(SIGINT\)") as ei:
            p.do_step(0.01, 0.01)
        assert isinstance(ei.value, Interrupted) and ei.value.exit_code == 130
    finally:
        p.free()
        emu.stop()
        ebus.shutdown()
        mbus.shutdown()
    assert signal.getsignal(signal.SIGINT) is old  # handlers restored
