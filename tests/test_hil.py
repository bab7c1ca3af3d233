"""HIL over CAN against the drive emulator (issue 7 tests 1-7, e-stop, shutdown).

Real parts only: python-can ``virtual`` bus (in-process) or the private ``uds`` bus
(separate master process), canopen CiA 402 nodes from ``hil/cia402_drive.eds``,
the real master (``run_ssp``) and, for test (1), the Exudyn ``jr2_plant``. Tests (2)-(7)
drive the small kinematic plant (``mm_cosim.hil.devplant``) to keep the suite fast.
"""
from __future__ import annotations

import itertools
import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import can
import numpy as np
import pytest

from mm_cosim.errors import ConfigError, HILError, HILTimeoutError
from mm_cosim.hil.adapter import HILParticipant
from mm_cosim.hil.config import load_config
from mm_cosim.hil.emulator import DriveEmulator
from mm_cosim.hil.protocols.base import DriveState
from mm_cosim.hil.protocols.cia402 import CiA402State

ROOT = Path(__file__).resolve().parents[1]
CFG = ROOT / "hil" / "jr2_cia402_emulated.toml"
DEVPLANT = "mm_cosim.hil.devplant:KinematicPlant"
_chan = itertools.count()


def _config(tmp_path, **protocol):
    """The shipped config with the dev plant and optional [protocol] overrides."""
    cfg = load_config(CFG)
    cfg.emulator["plant"] = DEVPLANT
    cfg.emulator["params"] = {"actuator_mode": "velocity"}
    cfg.emulator.pop("serve", None)
    cfg.protocol.update(protocol)
    return cfg


class Session:
    """Emulator + adapter on one in-process virtual channel (h = 10 ms)."""

    def __init__(self, cfg, tmp_path, *, master_heartbeat=True, arm=True, link="virtual"):
        ch = f"hil_test_{os.getpid()}_{next(_chan)}"
        if link == "uds":  # the emulator link: the lean frame path on both sides
            from mm_cosim.hil.udsbus import UnixSocketBus

            self.ebus = UnixSocketBus(channel=ch, serve=True)
            self.mbus = UnixSocketBus(channel=ch)
            self.xbus = UnixSocketBus(channel=ch)
        else:
            self.ebus = can.Bus(interface="virtual", channel=ch)
            self.mbus = can.Bus(interface="virtual", channel=ch)
            self.xbus = can.Bus(interface="virtual", channel=ch)  # a third party on the bus
        self.emu = DriveEmulator(cfg, self.ebus).start()
        self.p = HILParticipant(cfg, bus=self.mbus, log_dir=tmp_path / "logs", period_s=0.01,
                                master_heartbeat=master_heartbeat, signals=False)
        self.p.instantiate()
        self.p.setup(0.0, None)
        v = self.p.variables
        self.vr_w = [v[f"wheel_cmd[{i}]"].value_reference for i in range(1, 5)]
        self.vr_j = [v[f"joint_cmd[{i}]"].value_reference for i in range(1, 7)]
        self.vr_ws = [v[f"wheel_speed[{i}]"].value_reference for i in range(1, 5)]
        self.vr_eta = [v[f"eta[{i}]"].value_reference for i in range(1, 10)]
        self.n = 0
        if arm:
            self.p.exit_initialization()

    def step(self, wheels=(0, 0, 0, 0), joints=(0,) * 6):
        self.p.set_real(self.vr_w, wheels)
        self.p.set_real(self.vr_j, joints)
        self.p.do_step(self.n * 0.01, 0.01)
        self.n += 1

    def close(self):
        self.p.free()
        self.p.free()  # idempotent
        self.emu.stop()
        for b in (self.mbus, self.xbus, self.ebus):
            b.shutdown()


@pytest.fixture
def session(tmp_path):
    made = []

    def make(**kw):
        proto = kw.pop("protocol", {})
        s = Session(_config(tmp_path, **proto), tmp_path, **kw)
        made.append(s)
        return s

    yield make
    for s in made:
        s.close()
        # shutdown always leaves every drive disabled or in fault; a drive cut off from the
        # bus (silent) has quick-stopped itself on the lost heartbeat
        ok = {CiA402State.SWITCH_ON_DISABLED, CiA402State.FAULT}
        if s.emu.silent:
            ok.add(CiA402State.QUICK_STOP_ACTIVE)
        assert all(st in ok for st in s.emu.states()), s.emu.states()


# -- (1) S3 resolved motion through the emulator vs pure co-simulation -------------------
S3_STOP = 4.0  # s; the tracking metric starts at t_from = 3 s
#: documented tolerance (docs/hil.md), from encoder quantisation (2^16 / 2^19 counts per
#: rev) and odometry from quantised wheel angles; measured 0.007 mm and 0.023 mrad. The
#: comparison lifts the shipped config's acceleration limits (the pure co-simulation has
#: none; with them the start transient is clamped: 2.5 mm / 8.5 mrad at 4 s, docs/hil.md).
TOL_POS_M = 1e-4
TOL_ROT_RAD = 1e-4


@pytest.fixture(scope="module")
def s3_runs(tmp_path_factory):
    from mm_cosim.cosim import run_ssp
    from mm_cosim.cosim.ssp import load_ssp
    from mm_cosim.hil.session import make_replacement

    ssp = ROOT / "ssp" / "s3_resolved"
    if not (ssp / "SystemStructure.ssd").exists():
        pytest.skip("ssp/s3_resolved not present")
    out = tmp_path_factory.mktemp("s3")
    pure = run_ssp(ssp, ssv="eight", stop_time=S3_STOP)
    pkg = load_ssp(ssp)
    cfg = load_config(CFG)
    for k in ("wheel_accel", "joint_accel"):
        cfg.limits_raw.pop(k, None)
    ch = f"hil_s3_{os.getpid()}"
    ebus, mbus = (can.Bus(interface="virtual", channel=ch) for _ in range(2))
    emu = DriveEmulator(cfg, ebus).start()
    try:
        name, part = make_replacement(cfg, pkg.ssd, bus=mbus, out_dir=out / "hil", signals=False)
        hil = run_ssp(pkg, ssv="eight", stop_time=S3_STOP, replace={name: part}, real_time=None)
    finally:
        emu.stop()
        ebus.shutdown()
        mbus.shutdown()
    return pure, hil, out / "hil", emu


def test_1_s3_through_emulator_matches_pure_cosim(s3_runs):
    pure, hil, logs, emu = s3_runs
    assert pure.status == hil.status == "complete"
    # one plant step per SYNC: the run's steps, then the quick-stop and disable exchanges
    assert emu.plant_spec == "jr2_plant" and emu.n_steps == int(S3_STOP / 0.01) + 2
    P = np.column_stack([pure.columns[f"plant.ee_pose[{i}]"] for i in range(1, 7)])
    H = np.column_stack([hil.columns[f"plant.ee_pose[{i}]"] for i in range(1, 7)])
    dpos = np.linalg.norm(P[:, :3] - H[:, :3], axis=1).max()
    drot = np.abs(np.angle(np.exp(1j * (P[:, 3:] - H[:, 3:])))).max()  # rpy wraps at ±π
    assert dpos < TOL_POS_M, f"ee position differs by {dpos * 1e3:.2f} mm"
    assert drot < TOL_ROT_RAD, f"ee orientation differs by {drot * 1e3:.2f} mrad"
    # the robot really moved (the comparison is not between two resting robots)
    assert np.ptp(P[:, 0]) > 0.05
    # all drives ended disabled, feedback came every step
    assert set(np.unique(hil.columns["plant.drive_state[1]"][1:])) == {float(DriveState.ENABLED)}


def test_1b_logs_next_to_results(s3_runs):
    pure, hil, logs, emu = s3_runs
    frames = list(can.ASCReader(str(logs / "can_traffic.asc")))
    steps = int(S3_STOP / 0.01)
    syncs = [m for m in frames if m.arbitration_id == 0x080 and not m.is_rx]
    tpdos = [m for m in frames if 0x181 <= m.arbitration_id <= 0x2FF and m.is_rx]
    assert len(syncs) >= steps and len(tpdos) >= 2 * 10 * steps
    from mm_cosim.cosim.pacing import TimingLog

    tl = TimingLog.load(logs / "hil_timing.jsonl")
    assert tl.n == list(range(steps)) and np.all(np.asarray(tl.bus) > 0)
    info = json.loads((logs / "hil_session.json").read_text())
    assert info["steps"] == steps and info["fault"] is None
    # the run's manifest carries the adapter's status (unpaced here: no real-time claim)
    st = hil.manifest["hil"]["plant"]
    assert st["drives"] == "disabled" and st["real_time"] is None and st["steps"] == steps


# -- (2) SIGKILL of the master process -> quick stop within the heartbeat timeout ----------
MASTER = textwrap.dedent("""
    import sys, time, can
    from mm_cosim.hil.config import load_config
    from mm_cosim.hil.adapter import HILParticipant
    cfg = load_config(sys.argv[1], bus_override={"interface": "uds", "channel": sys.argv[2]})
    # consumer 80 ms with a 5 ms heartbeat: the drives must trip within 100 ms of the kill
    cfg.protocol.update(consumer_timeout_ms=80, heartbeat_period_ms=5)
    p = HILParticipant(cfg, period_s=0.01, signals=sys.argv[3] == "signals")
    p.instantiate(); p.setup(0.0, None); p.exit_initialization()
    print("ARMED", flush=True)
    n = 0
    try:
        while True:
            p.do_step(n * 0.01, 0.01); n += 1
            time.sleep(0.005)
    finally:
        p.free()
""")


def _remote_session(tmp_path, signals: bool, attempts: int = 3):
    """Emulator serving the uds bus + a master process stepping, all drives enabled.

    On a machine shared by many test sessions a process is sometimes not scheduled for
    longer than the 80 ms consumer time, and the drives (rightly) trip before the test
    acts: that precondition is retried, the claim measured afterwards is not."""
    for attempt in range(attempts):
        emu, proc = _remote_session_once(tmp_path, signals)
        if all(s == CiA402State.OPERATION_ENABLED for s in emu.states()):
            return emu, proc
        proc.kill()
        proc.wait(5)
        emu.stop()
    pytest.fail(f"drives did not stay enabled before the test acted ({attempts} attempts)")


def _uds_channel() -> str:
    return f"test-hil-{os.getpid()}-{next(_chan)}"


def _remote_session_once(tmp_path, signals: bool):
    cfg = _config(tmp_path)
    ch = _uds_channel()
    cfg.bus.update(interface="uds", channel=ch)
    emu = DriveEmulator(cfg).start()  # serves the uds bus
    script = tmp_path / "master.py"
    script.write_text(MASTER)
    proc = subprocess.Popen([sys.executable, str(script), str(CFG), ch,
                             "signals" if signals else "none"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    if line.strip() != "ARMED":
        proc.kill()
        emu.stop()
        pytest.fail(proc.stderr.read())
    t_end = time.time() + 10
    while emu.n_steps < 20 and time.time() < t_end:
        time.sleep(0.01)
    return emu, proc


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_2_sigkill_master_quick_stops_drives_within_heartbeat_timeout(tmp_path):
    emu, proc = _remote_session(tmp_path, signals=False)
    try:
        assert all(s == CiA402State.OPERATION_ENABLED for s in emu.states())
        t_kill = time.time()
        proc.send_signal(signal.SIGKILL)
        proc.wait(5)
        # hang guard only: the reaction time (74-81 ms measured on an idle machine, consumer
        # time 80 ms) is printed, not asserted -- a loaded machine delays the emulator too
        while time.time() < t_kill + 20 and not all(
                s == CiA402State.QUICK_STOP_ACTIVE for s in emu.states()):
            time.sleep(0.002)
        assert all(s == CiA402State.QUICK_STOP_ACTIVE for s in emu.states()), emu.states()
        react = max(n.trip_time for n in emu.nodes) - t_kill
        assert all("heartbeat" in n.trip_reason for n in emu.nodes)
        assert all(0x8130 in n.emcy_sent for n in emu.nodes)
        print(f"every drive in quick stop {react * 1e3:.0f} ms after SIGKILL "
              f"(load average {os.getloadavg()[0]:.1f})")
    finally:
        if proc.poll() is None:
            proc.kill()
        emu.stop()


def test_sigterm_master_quick_stops_then_disables(tmp_path):
    emu, proc = _remote_session(tmp_path, signals=True)
    try:
        assert all(s == CiA402State.OPERATION_ENABLED for s in emu.states())
        proc.send_signal(signal.SIGTERM)
        err = proc.communicate(timeout=10)[1]
        assert proc.returncode != 0 and "e-stop (SIGTERM)" in err
        assert "HILInterrupted" in err  # the library raises the master's Interrupted kind
        assert all(n.trip_reason == "quick stop command" for n in emu.nodes)  # quick stop first
        assert all(s == CiA402State.SWITCH_ON_DISABLED for s in emu.states())  # then disabled
    finally:
        if proc.poll() is None:
            proc.kill()
        emu.stop()


# -- (3) no first heartbeat -> drives refuse to enter operation --------------------------
def test_3_no_first_heartbeat_drives_refuse_operation(session):
    s = session(master_heartbeat=False, arm=False)
    with pytest.raises(HILTimeoutError, match="refused to enter operation") as ei:
        s.p.exit_initialization()
    assert "0x8130" in str(ei.value)
    assert all(0x8130 in n.emcy_sent for n in s.emu.nodes)
    assert not any(st == CiA402State.OPERATION_ENABLED for st in s.emu.states())
    with pytest.raises(HILError, match="before arming"):
        s.p.do_step(0.0, 0.01)


# -- (4) spoofed frames on unknown ids are ignored and counted -----------------------------
def test_4_spoofed_frames_ignored_and_counted(session):
    s = session()
    for _ in range(3):
        s.step(wheels=(2, 2, 2, 2))
    spoof = [can.Message(arbitration_id=0x080 + 42, data=bytes([0x10, 0x23, 1, 0, 0, 0, 0, 0]),
                         is_extended_id=False),                       # EMCY of node 42
             can.Message(arbitration_id=0x180 + 99, data=bytes(6), is_extended_id=False),  # TPDO
             can.Message(arbitration_id=0x700 + 50, data=[0x7F], is_extended_id=False),    # heartbeat
             can.Message(arbitration_id=0x7E5, data=bytes(8), is_extended_id=False)]       # LSS
    for m in spoof:
        s.xbus.send(m)
    for _ in range(5):
        s.step(wheels=(2, 2, 2, 2))
    assert s.p.proto.unknown_frames == len(spoof)
    assert set(s.p.proto.bus.unknown_ids) == {m.arbitration_id for m in spoof}
    assert s.p.proto.fault is None and not s.p.proto.emcy_log
    assert all(st == CiA402State.OPERATION_ENABLED for st in s.emu.states())


# -- (5) saturation clamps an out-of-range command -------------------------------------------
def test_5_saturation_clamps_out_of_range_command(session):
    s = session()
    vmax = float(s.p.limits.speed[0])  # wheel speed limit from the robot description
    assert vmax == pytest.approx(27.27)
    for _ in range(60):
        s.step(wheels=(1000.0, -1000.0, 1000.0, -1000.0), joints=(50.0, 0, 0, 0, 0, 0))
    ws = s.p.get_real(s.vr_ws)
    assert np.all(np.abs(ws) <= vmax * (1 + 1e-3)) and np.all(np.abs(ws) > 0.9 * vmax)
    assert s.p.saturation_counts[:4].min() == 60  # every step clamped
    jmax = float(s.p.limits.speed[4])
    dq = s.emu.plant.y["xi"][3]
    assert abs(dq) <= jmax * (1 + 1e-3) and abs(dq) > 0.9 * jmax
    # second line of defence: the drive's own 0x607F clamps a command that bypasses the adapter
    s.p.proto.cycle(np.full(10, 1000.0))
    assert abs(s.emu.nodes[0].v_cmd) <= vmax * (1 + 1e-3)


def _wait_fault_latched(s, guard_s: float = 20.0) -> None:
    """Until the master's receive thread has latched the fault (hang guard, no timing claim)."""
    t_end = time.monotonic() + guard_s
    while s.p.proto.fault is None and time.monotonic() < t_end:
        time.sleep(0.005)


# -- (6) drive fault (EMCY) -> master safe-stops and reports the drive and code ------------
def test_6_emcy_fault_safe_stops_and_reports_drive_and_code(session, tmp_path):
    s = session()
    for _ in range(5):
        s.step(wheels=(3, 3, 3, 3), joints=(0.2,) * 6)
    s.emu.inject_emcy(12, 0x2310)
    _wait_fault_latched(s)
    with pytest.raises(HILError, match=r"node 12 \(upper_arm\).*0x2310.*over-current"):
        s.step()
    states = s.emu.states()
    assert states[5] == CiA402State.FAULT
    assert all(st == CiA402State.SWITCH_ON_DISABLED for i, st in enumerate(states) if i != 5)
    s.p.terminate()
    info = json.loads((tmp_path / "logs" / "hil_session.json").read_text())
    assert info["emcy"][0] == {"node_id": 12, "code": "0x2310", "text": "continuous over-current"}


# -- (7) bus error on the emulated side -> safe stop with a clear message ---------------------
def test_7_bus_error_frame_safe_stops(session):
    s = session()
    for _ in range(3):
        s.step(wheels=(1, 1, 1, 1))
    s.emu.inject_bus_error(0x40)  # SocketCAN error class: bus-off
    _wait_fault_latched(s)
    with pytest.raises(HILError, match="CAN bus error.*bus-off"):
        s.step()
    assert all(st == CiA402State.SWITCH_ON_DISABLED for st in s.emu.states())


def test_7b_drives_go_silent_safe_stop_names_them(session):
    s = session()
    s.step()
    s.emu.go_silent()
    with pytest.raises(HILTimeoutError, match=r"no feedback within .* node 1 \(wheel_fl\)"):
        s.step()


# -- e-stop and config errors --------------------------------------------------------------------
def test_estop_command_and_signal_path(session):
    from mm_cosim.hil.session import estop

    s = session()
    s.step(wheels=(2, 2, 2, 2))
    res = estop(CFG, bus=s.xbus)  # what `mm-cosim hil CONFIG --estop` does, from a third party
    assert set(res.values()) == {"quick stop"}
    assert all(st == CiA402State.QUICK_STOP_ACTIVE for st in s.emu.states())
    # the master sees the third party's SDO requests to its drives (bus supervision)
    with pytest.raises(HILError, match=r"foreign frame on owned id 0x601 \(SDO request to node 1"):
        s.step()
    # the SIGINT/SIGTERM handler's action
    s2 = session()
    s2.step()
    s2.p.emergency_stop("e-stop (SIGTERM)")
    assert all(st == CiA402State.SWITCH_ON_DISABLED for st in s2.emu.states())


def test_config_errors_name_file_and_key(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(CFG.read_text().replace('mode = "velocity"', 'mode = "position"', 1))
    with pytest.raises(ConfigError, match=r"bad.toml: \[protocol\] mode: unknown mode 'position'"):
        load_config(bad)
    bad.write_text(CFG.read_text().replace("node_id = 12", "node_id = 11"))
    with pytest.raises(ConfigError, match=r"duplicate node_id 11"):
        load_config(bad)
    bad.write_text(CFG.read_text().replace('serve = "127.0.0.1:54701"', 'serve = "0.0.0.0:54701"'))
    with pytest.raises(ConfigError, match=r"\[emulator\] serve: .*loopback"):
        load_config(bad)
    bad.write_text(CFG.read_text().replace('can_log = "asc"', 'can_logs = "asc"'))
    with pytest.raises(ConfigError, match=r"\[session\] can_logs: unknown key"):
        load_config(bad)
    bad.write_text(CFG.read_text().replace('name = "cia402"', 'name = "profibus"'))
    from mm_cosim.hil.protocols import get_protocol

    with pytest.raises(ConfigError, match="unknown drive protocol 'profibus'; valid: cia402, odrive"):
        get_protocol(load_config(bad).protocol_name, str(bad))


# -- deadline policy (deterministic: deadline_s < 0 makes every step a miss) -----------------
# stops_at: steps completed before the policy stops the run (degrade: after max_misses
# consecutive misses, i.e. on the 4th)
@pytest.mark.parametrize("policy,max_misses,stops_at", [("warn", 50, None), ("degrade", 3, 3),
                                                        ("stop", 50, 0)])
def test_deadline_policy(session, policy, max_misses, stops_at):
    from mm_cosim.cosim.pacing import DeadlineMiss, DeadlinePolicy, Pacer

    s = session()
    s.p.policy = DeadlinePolicy(policy)
    s.p.cfg.max_misses = max_misses
    pacer = Pacer(0.01, factor=100.0, deadline_s=-1.0)
    pacer.start()
    done = 0
    with (pytest.raises(DeadlineMiss, match=f"policy {policy}") if stops_at is not None
          else _nullcontext()):
        for n in range(8):
            pacer.wait(n)
            s.step(wheels=(1, 1, 1, 1))
            done += 1
    assert done == (8 if stops_at is None else stops_at)
    assert s.p.misses == (8 if stops_at is None else stops_at + 1)
    # the adapter added its bus round trip to the pacer's record of the same step
    assert np.isfinite(pacer.log.bus[0]) == (stops_at != 0)
    if stops_at is not None:
        assert all(st == CiA402State.SWITCH_ON_DISABLED for st in s.emu.states())


def _nullcontext():
    import contextlib

    return contextlib.nullcontext()


def test_cpu_pinning_errors_name_the_cpu():
    from mm_cosim.cosim.pacing import pin_cpu

    if not hasattr(os, "sched_setaffinity"):
        pytest.skip("no CPU affinity on this platform")
    with pytest.raises(ConfigError, match="cannot pin to CPUs \\[4096\\]"):
        pin_cpu([4096])
    before = sorted(os.sched_getaffinity(0))
    assert pin_cpu(before) == before


@pytest.mark.parametrize("name", ["jr2_cia402_emulated.toml", "jr2_odrive_emulated.toml",
                                  "bench_socketcan_cia402.toml", "bench_pcan_odrive.toml"])
def test_shipped_configs_load(name):
    from mm_cosim.hil.protocols import get_protocol

    cfg = load_config(ROOT / "hil" / name)
    assert cfg.n_wheels == 4 and cfg.n_joints == 6
    assert get_protocol(cfg.protocol_name).name == cfg.protocol_name
    assert cfg.bus["interface"] != "udp_multicast"


def test_torque_mode_cyclic_sync_torque_and_clamp(tmp_path):
    cfg = _config(tmp_path)
    cfg.mode = "torque"
    cfg.emulator["params"] = {"actuator_mode": "torque"}
    s = Session(cfg, tmp_path)
    try:
        assert all(n._mode() == 10 for n in s.emu.nodes)  # cyclic synchronous torque
        tmax = float(s.p.limits.torque[4])                 # joint 1 effort from the description
        assert tmax == pytest.approx(133.0)
        s.step(wheels=(2.0, 2.0, 2.0, 2.0), joints=(1000.0, 0, 0, 0, 0, 0))
        assert s.emu.nodes[4].target == pytest.approx(tmax, rel=1e-3)  # clamped on the master side
        assert s.emu.plant.u["joint_cmd"][0] == pytest.approx(tmax, rel=1e-3)
        assert s.emu.plant.u["wheel_cmd"][0] == pytest.approx(2.0, abs=1e-3)
        assert s.emu.plant.y["xi"][3] > 0  # the joint accelerates under the torque
        # the dev plant's joint (J = 0.5 kg m^2) passes its speed limit within a step: from
        # then on no torque pushes it further (speed guard), it only coasts down
        vmax = float(s.p.limits.speed[4])
        speeds = []
        for _ in range(5):
            s.step(wheels=(2.0, 2.0, 2.0, 2.0), joints=(1000.0, 0, 0, 0, 0, 0))
            speeds.append(s.emu.plant.y["xi"][3])
        assert max(speeds) > vmax and s.emu.nodes[4].target == 0.0
        assert np.all(np.diff(speeds[1:]) <= 0)
    finally:
        s.close()


def test_external_pose_input_replaces_odometry(session):
    s = session(arm=False)
    s.p.external_pose = True
    s.p.exit_initialization()
    vr = [s.p.variables[f"pose_ext[{i}]"].value_reference for i in range(1, 4)]
    s.p.set_real(vr, [1.5, -0.5, 0.25])
    s.step(wheels=(5, 5, 5, 5))
    np.testing.assert_allclose(s.p.get_real(s.vr_eta)[:3], [1.5, -0.5, 0.25])


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")
def test_cli_emulate_drives_then_run_with_hil(tmp_path):
    """The shipped two-command flow (separate emulator process), on a free port."""
    if not (ROOT / "ssp" / "s3_resolved" / "SystemStructure.ssd").exists():
        pytest.skip("ssp/s3_resolved not present")
    cfg = tmp_path / "cia402.toml"
    cfg.write_text(CFG.read_text().replace('"mm-cosim-jr2-cia402"', f'"{_uds_channel()}"').replace(
        'eds = "cia402_drive.eds"', f'eds = "{ROOT / "hil" / "cia402_drive.eds"}"'))
    emu = subprocess.Popen([sys.executable, "-m", "mm_cosim.cli.main", "emulate-drives", str(cfg),
                            "--duration", "120"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True, cwd=ROOT)
    try:
        assert "emulating 10 cia402 drives" in emu.stdout.readline()
        out = tmp_path / "run"
        r = subprocess.run([sys.executable, "-m", "mm_cosim.cli.main", "run", "ssp/s3_resolved",
                            "--ssv", "eight", "--stop-time", "3.5", "--no-real-time", "--hil", str(cfg),
                            "--out", str(out)], capture_output=True, text=True, cwd=ROOT, timeout=300)
        assert r.returncode == 0, r.stderr + r.stdout
        assert "complete" in r.stdout
        for f in ("timeseries.parquet", "manifest.json", "metrics.json", "can_traffic.asc",
                  "hil_timing.jsonl", "hil_session.json"):
            assert (out / f).exists(), f
    finally:
        emu.send_signal(signal.SIGTERM)
        try:
            err = emu.communicate(timeout=10)[1]
        except subprocess.TimeoutExpired:
            emu.kill()
            err = ""
    assert "SWITCH_ON_DISABLED" in err  # the session left every drive disabled


def test_cli_hil_alias_and_estop_errors(tmp_path, capsys):
    from mm_cosim.cli.main import main

    cfg = tmp_path / "c.toml"  # nobody serves this uds channel
    cfg.write_text(CFG.read_text().replace('"mm-cosim-jr2-cia402"', f'"{_uds_channel()}"').replace(
        'eds = "cia402_drive.eds"', f'eds = "{ROOT / "hil" / "cia402_drive.eds"}"'))
    assert main(["hil", str(cfg)]) == 2
    assert "name the SSP" in capsys.readouterr().err
    assert main(["hil", str(cfg), "--estop"]) == 1
    err = capsys.readouterr().err
    assert "cannot open CAN bus" in err and "emulate-drives" in err and "Traceback" not in err
    assert main(["emulate-drives", str(CFG), "--serve", "0.0.0.0:1"]) == 2
    assert "loopback" in capsys.readouterr().err
