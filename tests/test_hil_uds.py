"""The private emulator link: python-can interface ``uds`` (Unix domain socket).

Checked: registered through python-can's ``can.interface`` entry point; socket file
mode 0600 in a private folder; a frame reaches every other member and not its sender,
stamped once with the sender's CLOCK_MONOTONIC; another uid is refused (by the file
mode, and by the server's SO_PEERCRED check when the mode is opened up); an HTTP
request gets no file and loses its connection; ``remote`` stays selectable.
"""
from __future__ import annotations

import os
import stat
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import can
import pytest

from mm_cosim.hil.udsbus import UnixSocketBus, socket_path

from test_hil import CFG, _config, _uds_channel


def _pump(srv, seconds=0.3):
    """Let the server accept/forward (its recv does that work)."""
    t_end = time.monotonic() + seconds
    got = []
    while time.monotonic() < t_end:
        m = srv.recv(0.02)
        if m is not None:
            got.append(m)
    return got


def test_interface_registered_and_socket_private():
    ch = _uds_channel()
    srv = can.Bus(interface="uds", channel=ch, serve=True)
    try:
        assert isinstance(srv, UnixSocketBus)
        p = socket_path(ch)
        assert stat.S_IMODE(p.stat().st_mode) == 0o600 and stat.S_ISSOCK(p.stat().st_mode)
        assert stat.S_IMODE(p.parent.stat().st_mode) == 0o700 and p.parent.stat().st_uid == os.geteuid()
        with pytest.raises(can.CanInitializationError, match="already served"):
            UnixSocketBus(channel=ch, serve=True)
    finally:
        srv.shutdown()
    assert not socket_path(ch).exists()


def test_frames_reach_others_not_sender_with_sender_monotonic_stamp():
    ch = _uds_channel()
    srv = UnixSocketBus(channel=ch, serve=True)
    a, b = UnixSocketBus(channel=ch), UnixSocketBus(channel=ch)
    try:
        _pump(srv, 0.1)
        t0 = time.monotonic()
        a.send(can.Message(arbitration_id=0x181, data=b"\x27\x02\x00\x00\x10\x00", is_extended_id=False))
        a.send(can.Message(arbitration_id=0x1ABCDE, data=b"", is_extended_id=True, is_remote_frame=True, dlc=8))
        got = _pump(srv, 0.2)
        assert [m.arbitration_id for m in got] == [0x181, 0x1ABCDE]
        assert got[1].is_remote_frame and got[1].dlc == 8 and got[1].is_extended_id
        m1, m2 = b.recv(1.0), b.recv(1.0)
        assert (m1.arbitration_id, bytes(m1.data)) == (0x181, b"\x27\x02\x00\x00\x10\x00")
        assert m1.timestamp == got[0].timestamp and t0 <= m1.timestamp <= m2.timestamp <= time.monotonic()
        assert a.recv(0.1) is None  # no echo to the sender
        srv.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))
        assert a.recv(1.0).arbitration_id == 0x080 and b.recv(1.0).arbitration_id == 0x080
    finally:
        for bus in (a, b, srv):
            bus.shutdown()


_CLIENT = """
import socket, sys
s = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
try:
    s.connect(sys.argv[1])
except PermissionError:
    print("EACCES"); sys.exit(0)
s.settimeout(2.0)
try:
    s.send(b"GET /../../../../etc/shadow HTTP/1.1\\r\\n\\r\\n")
    data = s.recv(65536)
    print("CLOSED" if not data else "DATA " + data[:40].hex())
except (ConnectionResetError, BrokenPipeError):
    print("CLOSED")
except socket.timeout:
    print("TIMEOUT")
"""


#: an interpreter uid 65534 may run (the client needs the standard library only)
_PY = next((p for p in ("/usr/bin/python3", "/usr/local/bin/python3") if os.access(p, os.X_OK)), None)


@pytest.mark.skipif(os.geteuid() != 0 or _PY is None,
                    reason="switching to another uid needs root and a system python3")
def test_another_uid_is_refused(tmp_path):
    # a folder another user may enter, so that only the socket's own mode (and the
    # server's credential check) stand in the way
    d = Path(tempfile.mkdtemp(prefix="mm-cosim-uds-test-"))
    os.chmod(d, 0o755)
    path = d / "bus.sock"
    srv = UnixSocketBus(channel=str(path), serve=True)
    script = d / "client.py"
    script.write_text(_CLIENT)
    os.chmod(script, 0o644)
    try:
        assert stat.S_IMODE(path.stat().st_mode) == 0o600
        r = subprocess.run([_PY, str(script), str(path)], user=65534, capture_output=True,
                           text=True, timeout=30)
        assert r.stdout.strip() == "EACCES", r.stderr
        # mode opened up (as a careless admin might): the server's SO_PEERCRED check refuses
        os.chmod(path, 0o666)
        proc = subprocess.Popen([_PY, str(script), str(path)], user=65534,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        t_end = time.monotonic() + 20
        while proc.poll() is None and time.monotonic() < t_end:
            srv.recv(0.02)
        out, err = proc.communicate(timeout=10)
        assert out.strip() == "CLOSED", (out, err)
        assert srv.refused == 1 and srv.n_clients == 0
    finally:
        srv.shutdown()
        script.unlink()
        d.rmdir()


def test_http_request_gets_no_file_and_loses_its_connection():
    ch = _uds_channel()
    srv = UnixSocketBus(channel=ch, serve=True)
    script = Path(tempfile.mkdtemp()) / "client.py"
    script.write_text(_CLIENT)
    try:
        proc = subprocess.Popen([sys.executable, str(script), str(socket_path(ch))],
                                stdout=subprocess.PIPE, text=True)
        t_end = time.monotonic() + 20
        while proc.poll() is None and time.monotonic() < t_end:
            srv.recv(0.02)
        assert proc.communicate(timeout=10)[0].strip() == "CLOSED"
        assert srv.refused == 1 and srv.n_clients == 0
    finally:
        srv.shutdown()


def test_remote_interface_still_selectable(tmp_path):
    """python-can-remote on 127.0.0.1 (``[bus] interface = "remote"``) still works."""
    pytest.importorskip("can_remote")
    import socket as _s

    from mm_cosim.hil.adapter import HILParticipant
    from mm_cosim.hil.emulator import DriveEmulator

    with _s.socket() as so:
        so.bind(("127.0.0.1", 0))
        port = so.getsockname()[1]
    cfg = _config(tmp_path)
    cfg.bus.update(interface="remote", channel=f"127.0.0.1:{port}")
    cfg.emulator.update(serve=f"127.0.0.1:{port}", virtual_channel=f"hil_remote_{os.getpid()}_{port}")
    emu = DriveEmulator(cfg).start()
    p = HILParticipant(cfg, period_s=0.01, signals=False)
    try:
        p.instantiate()
        p.setup(0.0, None)
        p.exit_initialization()
        for n in range(5):
            p.do_step(n * 0.01, 0.01)
        assert emu.n_steps >= 5
    finally:
        p.free()
        emu.stop()


def _pump_frames(srv, seconds=0.3):
    """The lean path's server loop (what the emulator's receive thread runs)."""
    t_end = time.monotonic() + seconds
    got = []
    while time.monotonic() < t_end:
        got += srv.recv_frames(0.02)
    return got


def test_lean_path_same_frames_bursts_and_malformed_datagrams():
    """recv_frames / send_raw / send_raw_many (the cyclic path) carry the same frames as
    recv / send; a burst is one datagram per frame in order; a datagram that is not a frame
    closes that connection on the lean path too; a second reader of a client sees the frames
    its receive thread does not take, and wakeup() ends a wait at once."""
    import socket as _socket

    ch = _uds_channel()
    srv = UnixSocketBus(channel=ch, serve=True)
    a, b = UnixSocketBus(channel=ch), UnixSocketBus(channel=ch)
    try:
        _pump_frames(srv, 0.1)
        a.send(can.Message(arbitration_id=0x1ABCDE, data=b"", is_extended_id=True, is_remote_frame=True, dlc=8))
        a.send_raw(0x181, b"\x27\x02\x00\x00\x10\x00")
        burst = [(0x200 + k, bytes([k] * 6)) for k in range(1, 11)] + [(0x080, b"")]
        a.send_raw_many(burst)
        got = _pump_frames(srv, 0.2)
        assert [(f[1], f[4]) for f in got] == [(0x1ABCDE, b""), (0x181, b"\x27\x02\x00\x00\x10\x00")] + burst
        assert got[0][2] and got[0][3] == 8 and all(f[2] == 0 for f in got[1:])  # flags: ext+rtr, then 0
        # the other client, through the python-can API: the same frames, in order
        msgs = [b.recv(1.0) for _ in range(len(got))]
        assert [(m.arbitration_id, bytes(m.data)) for m in msgs[1:]] == [(f[1], f[4]) for f in got[1:]]
        assert msgs[0].is_remote_frame and msgs[0].is_extended_id
        # the server's burst to the clients; b reads with its second reader
        rd = b.reader()
        srv.send_raw_many(burst)
        seen = []
        t_end = time.monotonic() + 2
        while len(seen) < len(burst) and time.monotonic() < t_end:
            seen += rd.recv_frames(0.5)
        assert [(f[1], f[4]) for f in seen] == burst
        assert [m.arbitration_id for m in (a.recv(1.0) for _ in burst)] == [f for f, _ in burst]
        t0 = time.monotonic()
        rd.wakeup()
        assert rd.recv_frames(5.0) == [] and time.monotonic() - t0 < 1.0
        rd.close()
        # a raw datagram that is not a frame: the server drops that connection
        bad = _socket.socket(_socket.AF_UNIX, _socket.SOCK_SEQPACKET)
        bad.connect(str(socket_path(ch)))
        _pump_frames(srv, 0.1)
        n = srv.n_clients
        bad.send(b"\x00" * 5)
        _pump_frames(srv, 0.2)
        assert srv.refused == 1 and srv.n_clients == n - 1
        bad.close()
    finally:
        for bus in (a, b, srv):
            bus.shutdown()
