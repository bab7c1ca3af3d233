"""python-can interface ``uds``: a private CAN bus over a Unix domain socket.

The emulator link of ``mm-cosim emulate-drives`` (registered for python-can through the
``can.interface`` entry point, so ``can.Bus(interface="uds", channel=NAME)`` works
anywhere python-can is used). One process serves the bus (``serve=True``: the drive
emulator), any number of processes of the same user join it as clients; a frame sent
by one member reaches every other member (not its sender), like a CAN bus.

* Transport: ``SOCK_SEQPACKET`` (connection-oriented, one CAN frame per datagram,
  message boundaries kept by the kernel); no TCP port, no HTTP, nothing but frames.
* Access: the socket file is created with mode 0600 in a directory of mode 0700 owned
  by the user (``$XDG_RUNTIME_DIR/mm-cosim/`` or ``/tmp/mm-cosim-<uid>/``); the server
  also checks every client's kernel-verified credentials (``SO_PEERCRED``) and closes
  connections from another uid. A datagram that is not a frame closes its connection.
* Time: ``Message.timestamp`` is the sender's ``time.monotonic()`` (CLOCK_MONOTONIC,
  one clock for every process of the machine), set once when the frame is sent: a reply
  can never be stamped before its request.
* ``channel``: a socket name (``"mm-cosim-cia402"`` -> ``<dir>/mm-cosim-cia402.sock``)
  or an absolute path.

Sending is lock-free (one ``send`` system call per frame, atomic for a datagram): it
may be called from any thread, and from a signal handler.
"""
from __future__ import annotations

import ctypes
import errno
import logging
import os
import select
import socket
import stat
import struct
import sys
import threading
import time
from pathlib import Path

import can

log = logging.getLogger(__name__)

#: timestamp (f64, CLOCK_MONOTONIC s), arbitration id (u32), flags (u8), dlc (u8), then data
HEADER = struct.Struct("<dIBB")
F_EXT, F_RTR, F_ERR, F_FD, F_BRS, F_ESI = 1, 2, 4, 8, 16, 32
MAX_PACKET = HEADER.size + 64
_FD_LENGTHS = frozenset((*range(9), 12, 16, 20, 24, 32, 48, 64))
_PEERCRED = struct.Struct("3i")  # pid, uid, gid


def socket_dir() -> Path:
    """The user's private folder for bus sockets (created 0700; refused if not private)."""
    rt = os.environ.get("XDG_RUNTIME_DIR")
    d = Path(rt) / "mm-cosim" if rt and Path(rt).is_dir() else Path(f"/tmp/mm-cosim-{os.geteuid()}")
    try:
        d.mkdir(mode=0o700, parents=False, exist_ok=True)
    except FileNotFoundError:
        d.mkdir(mode=0o700, parents=True, exist_ok=True)
    st = d.lstat()
    if not stat.S_ISDIR(st.st_mode) or st.st_uid != os.geteuid() or st.st_mode & 0o077:
        raise can.CanInitializationError(
            f"socket folder {d} is not a private folder of uid {os.geteuid()} "
            f"(owner {st.st_uid}, mode {stat.S_IMODE(st.st_mode):o}); remove it")
    return d


def socket_path(channel) -> Path:
    """Socket file of ``channel`` (a name in :func:`socket_dir` or an absolute path)."""
    ch = str(channel or "mm-cosim")
    if "/" in ch:
        return Path(ch)
    return socket_dir() / (ch if ch.endswith(".sock") else ch + ".sock")


def pack(msg: can.Message, timestamp: float) -> bytes:
    flags = ((F_EXT if msg.is_extended_id else 0) | (F_RTR if msg.is_remote_frame else 0)
             | (F_ERR if msg.is_error_frame else 0) | (F_FD if msg.is_fd else 0)
             | (F_BRS if msg.bitrate_switch else 0) | (F_ESI if msg.error_state_indicator else 0))
    data = b"" if msg.is_remote_frame else bytes(msg.data)
    return HEADER.pack(timestamp, msg.arbitration_id, flags, msg.dlc) + data


_HSIZE = HEADER.size
_unpack_header = HEADER.unpack_from
_pack_header = HEADER.pack


def parse(packet: bytes) -> tuple[float, int, int, int, bytes]:
    """``(timestamp, arbitration id, flags, dlc, data)`` of a datagram (the lean path: no
    ``can.Message``); ValueError if the datagram is not one frame (same checks as
    :func:`unpack`)."""
    n = len(packet)
    if n < _HSIZE or n > MAX_PACKET:
        raise ValueError(f"datagram of {n} bytes is not a frame")
    ts, arb, flags, dlc = _unpack_header(packet)
    data = packet[_HSIZE:]
    if flags == 0 and dlc == n - _HSIZE and dlc <= 8 and arb <= 0x7FF:
        return ts, arb, 0, dlc, data  # a classic data frame, 11-bit id: every check done
    rtr = bool(flags & F_RTR)
    fd = bool(flags & F_FD)
    bad = (flags & ~0x3F or (rtr and (data or fd)) or (not rtr and len(data) != dlc)
           or dlc > 64 or (fd and dlc not in _FD_LENGTHS) or (not fd and dlc > 8)
           or (not flags & F_ERR and arb > (0x1FFFFFFF if flags & F_EXT else 0x7FF)))
    if bad:
        raise ValueError(f"malformed frame datagram {packet[:24].hex()}")
    return ts, arb, flags, dlc, data


def message_of(frame, channel=None) -> can.Message:
    """The ``can.Message`` of a :func:`parse` tuple."""
    ts, arb, flags, dlc, data = frame
    return can.Message(timestamp=ts, arbitration_id=arb, is_extended_id=bool(flags & F_EXT),
                       is_remote_frame=bool(flags & F_RTR), is_error_frame=bool(flags & F_ERR),
                       is_fd=bool(flags & F_FD), bitrate_switch=bool(flags & F_BRS),
                       error_state_indicator=bool(flags & F_ESI), dlc=dlc, data=data,
                       channel=channel, check=False)


def flags_of(msg: can.Message) -> int:
    return ((F_EXT if msg.is_extended_id else 0) | (F_RTR if msg.is_remote_frame else 0)
            | (F_ERR if msg.is_error_frame else 0) | (F_FD if msg.is_fd else 0)
            | (F_BRS if msg.bitrate_switch else 0) | (F_ESI if msg.error_state_indicator else 0))


def unpack(packet: bytes, channel=None) -> can.Message:
    """A frame from a datagram; ValueError if the datagram is not one frame."""
    return message_of(parse(packet), channel)


class _IoVec(ctypes.Structure):
    _fields_ = [("base", ctypes.c_void_p), ("len", ctypes.c_size_t)]


class _MsgHdr(ctypes.Structure):
    _fields_ = [("name", ctypes.c_void_p), ("namelen", ctypes.c_uint32),
                ("iov", ctypes.POINTER(_IoVec)), ("iovlen", ctypes.c_size_t),
                ("control", ctypes.c_void_p), ("controllen", ctypes.c_size_t),
                ("flags", ctypes.c_int)]


class _MMsgHdr(ctypes.Structure):
    _fields_ = [("hdr", _MsgHdr), ("len", ctypes.c_uint)]


def _load_sendmmsg():
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        f = libc.sendmmsg
    except (OSError, AttributeError):
        return None
    f.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_uint, ctypes.c_int]
    f.restype = ctypes.c_int
    return f


#: Linux ``sendmmsg(2)`` (glibc), None elsewhere: many datagrams in one system call
_sendmmsg = _load_sendmmsg() if sys.platform.startswith("linux") else None


class _MMsgPool(threading.local):
    """Per-thread preallocated ``sendmmsg`` arrays (iovecs point into one buffer)."""

    CAP = 64

    def __init__(self):
        self.buf = ctypes.create_string_buffer(self.CAP * MAX_PACKET)
        self.iov = (_IoVec * self.CAP)()
        self.msgs = (_MMsgHdr * self.CAP)()
        for k in range(self.CAP):
            self.msgs[k].hdr.iov = ctypes.pointer(self.iov[k])
            self.msgs[k].hdr.iovlen = 1
        self.base = ctypes.addressof(self.buf)
        self.addr = ctypes.addressof(self.msgs)


_POOL = _MMsgPool()
_MMSG_SIZE = ctypes.sizeof(_MMsgHdr)


def send_many(sock: socket.socket, packets: list[bytes], flags: int = 0) -> None:
    """Send each packet as one datagram, all in one ``sendmmsg`` system call where
    available (else one ``send`` each): the peer's receiving thread is woken once for the
    burst instead of once per frame. Raises OSError like ``send``."""
    n = len(packets)
    if _sendmmsg is None or n < 2 or n > _MMsgPool.CAP:
        for p in packets:
            sock.send(p, flags)
        return
    pool = _POOL
    iov, off = pool.iov, 0
    blob = b"".join(packets)
    ctypes.memmove(pool.base, blob, len(blob))
    for k, p in enumerate(packets):
        v = iov[k]
        v.base = pool.base + off
        v.len = len(p)
        off += len(p)
    fd, done = sock.fileno(), 0
    while done < n:
        r = _sendmmsg(fd, pool.addr + done * _MMSG_SIZE, n - done, flags)
        if r < 0:
            e = ctypes.get_errno()
            if e == errno.EINTR:
                continue
            raise OSError(e, os.strerror(e))
        done += r


def _close_wake(*fds: int) -> None:
    """Close a wake-up pipe's ends (already closed: nothing)."""
    for fd in fds:
        try:
            os.close(fd)
        except OSError:
            pass


def _new_wake() -> tuple[int, int]:
    """A non-blocking pipe: (read end, write end); a byte written wakes a poll."""
    r, w = os.pipe2(os.O_NONBLOCK | os.O_CLOEXEC)
    return r, w


def _wake(w: int) -> None:
    try:
        os.write(w, b"\0")
    except (BlockingIOError, OSError):
        pass  # already pending (pipe full) or closed at shutdown


def _drain_wake(r: int) -> None:
    try:
        while os.read(r, 256):
            pass
    except (BlockingIOError, OSError):
        pass


def peer_uid(conn: socket.socket) -> int:
    """Kernel-verified uid of a connected Unix socket's peer (SO_PEERCRED)."""
    _, uid, _ = _PEERCRED.unpack(conn.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED,
                                                 _PEERCRED.size))
    return uid


class UnixSocketBus(can.BusABC):
    """See the module docstring. ``serve=True``: own the socket (the emulator side)."""

    #: sends need no lock (TappedBus skips its send lock)
    THREAD_SAFE_SEND = True
    #: ``Message.timestamp`` is ``time.monotonic()``
    MONOTONIC_TIMESTAMPS = True
    #: most frames one ``recv_frames`` call returns
    BATCH = 64

    def __init__(self, channel=None, *, serve: bool = False, connect_timeout: float = 2.0,
                 **kwargs):
        self.path = socket_path(channel)
        self.serve = bool(serve)
        self.channel_info = f"uds {'server' if serve else 'client'} {self.path}"
        self.refused = 0          # server: connections closed for another uid / bad datagrams
        self.dropped = 0          # server: frames dropped for a client that does not read
        self._clients: tuple[socket.socket, ...] = ()
        self._listen: socket.socket | None = None
        self._sock: socket.socket | None = None
        self._poll = select.poll()
        self._fds: dict[int, socket.socket] = {}
        self._bad: str | None = None
        self._wake_r, self._wake_w = _new_wake()
        self._poll.register(self._wake_r, select.POLLIN)
        if self.serve:
            self._start_server()
        else:
            self._connect(connect_timeout)
        super().__init__(channel=str(self.path), **{k: v for k, v in kwargs.items()
                                                    if k in ("can_filters",)})

    # -- set-up ------------------------------------------------------------------------
    def _start_server(self) -> None:
        p = self.path
        p.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        if p.exists() or p.is_symlink():
            probe = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
            try:
                probe.connect(str(p))
            except OSError:
                p.unlink()  # stale socket of a dead server
            else:
                raise can.CanInitializationError(f"{p} is already served by another process")
            finally:
                probe.close()
        s = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        old = os.umask(0o177)  # the socket file is born 0600: no window for another user
        try:
            s.bind(str(p))
        finally:
            os.umask(old)
        os.chmod(p, 0o600)
        s.listen(16)
        s.setblocking(False)
        self._listen = s
        self._register(s)

    def _connect(self, timeout: float) -> None:
        p = self.path
        t_end = time.monotonic() + timeout
        while True:
            s = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
            try:
                s.connect(str(p))
                break
            except (FileNotFoundError, ConnectionRefusedError) as e:
                s.close()
                if time.monotonic() > t_end:
                    raise can.CanInitializationError(
                        f"no CAN bus served at {p} ({e.strerror}); start "
                        "`mm-cosim emulate-drives CONFIG` first") from e
                time.sleep(0.02)
            except PermissionError as e:
                s.close()
                raise can.CanInitializationError(f"not allowed to join {p}: {e.strerror} "
                                                 "(the bus belongs to another user)") from e
        self._sock = s
        self._register(s)

    def _register(self, s: socket.socket) -> None:
        self._fds[s.fileno()] = s
        self._poll.register(s.fileno(), select.POLLIN)

    def _unregister(self, s: socket.socket) -> None:
        fd = s.fileno()
        if fd >= 0:
            try:
                self._poll.unregister(fd)
            except KeyError:
                pass
            self._fds.pop(fd, None)
        self._clients = tuple(c for c in self._clients if c is not s)
        try:
            s.close()
        except OSError:
            pass

    def _accept(self) -> None:
        try:
            conn, _ = self._listen.accept()
        except (BlockingIOError, InterruptedError):
            return
        uid = peer_uid(conn)
        if uid != os.geteuid():
            self.refused += 1
            log.warning("uds bus %s: refused a connection from uid %d", self.path, uid)
            conn.close()
            return
        conn.setblocking(True)
        self._register(conn)
        self._clients = self._clients + (conn,)

    # -- frames -------------------------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._send_packet(pack(msg, time.monotonic()))

    def send_raw(self, arbitration_id: int, data: bytes, flags: int = 0) -> None:
        """Send a classic data frame without a ``can.Message`` (the lean cyclic path):
        ``data`` bytes (0-8), ``flags`` as in :data:`HEADER` (default 0: 11-bit id)."""
        self._send_packet(_pack_header(time.monotonic(), arbitration_id, flags, len(data)) + data)

    def _send_packet(self, pkt: bytes) -> None:
        if self.serve:
            self._fanout(pkt, None)
            return
        try:
            self._sock.send(pkt)
        except OSError as e:
            raise can.CanOperationError(f"uds bus {self.path}: send failed: {e}") from e

    def send_raw_many(self, frames) -> None:
        """Send classic data frames ``(arbitration id, data)`` back to back in one system
        call (:func:`send_many`); each frame stays one datagram with its own stamp."""
        mono, pack = time.monotonic, _pack_header
        pkts = [pack(mono(), arb, 0, len(data)) + data for arb, data in frames]
        if self.serve:
            for c in self._clients:
                try:
                    send_many(c, pkts, socket.MSG_DONTWAIT)
                except BlockingIOError:
                    self.dropped += 1  # the client does not read: its receive queue overran
                except OSError as e:
                    if e.errno not in (errno.EPIPE, errno.ECONNRESET, errno.EBADF):
                        log.warning("uds bus %s: client send failed: %s", self.path, e)
            return
        try:
            send_many(self._sock, pkts)
        except OSError as e:
            raise can.CanOperationError(f"uds bus {self.path}: send failed: {e}") from e

    def _fanout(self, pkt: bytes, origin) -> None:
        for c in self._clients:
            if c is origin:
                continue
            try:
                c.send(pkt, socket.MSG_DONTWAIT)
            except BlockingIOError:
                self.dropped += 1  # the client does not read: its receive queue overran
            except OSError as e:
                if e.errno not in (errno.EPIPE, errno.ECONNRESET, errno.EBADF):
                    log.warning("uds bus %s: client send failed: %s", self.path, e)

    def recv_frames(self, timeout: float | None = None) -> list[tuple[float, int, int, int, bytes]]:
        """Every frame waiting now, as :func:`parse` tuples, waiting up to ``timeout`` s for
        the first (``[]`` on timeout): every datagram waiting on each ready socket, at
        most ``BATCH`` frames (the lean receive path: no ``can.Message`` per frame).
        Same handling as ``recv``: new connections accepted (uid checked), a closed or
        misbehaving client dropped, the server forwards every frame to the other members;
        a client raises ``CanOperationError`` when the server closes the bus or sends a
        datagram that is not a frame (frames parsed before it are returned first).
        :meth:`wakeup` (any thread) ends a wait early, returning what was read."""
        return self._drain(self._poll, self._wake_r, timeout)

    def wakeup(self) -> None:
        """End the current (or next) :meth:`recv_frames` wait now (any thread)."""
        _wake(self._wake_w)

    def reader(self) -> "FrameReader | None":
        """A second reader of this client's socket with its own poll object and wake-up
        (a thread that receives while the usual receive thread is held, see
        :class:`FrameReader`); None on the serving side."""
        return None if self.serve or self._sock is None else FrameReader(self)

    def _drain(self, pollobj, wake_r: int, timeout):
        wait = -1 if timeout is None else max(0, int(timeout * 1000 + 0.999))
        try:
            events = pollobj.poll(wait)
        except InterruptedError:
            return []
        out: list = []
        fds, batch = self._fds, self.BATCH
        for fd, ev in events:
            s = fds.get(fd)
            if s is None:
                if fd == wake_r:
                    _drain_wake(fd)
                else:  # a socket closed meanwhile (a second reader's poll still has it)
                    try:
                        pollobj.unregister(fd)
                    except (KeyError, ValueError):
                        pass
                continue
            if s is self._listen:
                self._accept()
                continue
            # every datagram waiting on this socket, until it would block (one exception per
            # burst costs less than a poll per frame)
            recv = s.recv
            while len(out) < batch:
                try:
                    pkt = recv(MAX_PACKET + 1, socket.MSG_DONTWAIT)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    pkt = b""
                if not pkt:
                    if s is self._sock:
                        if out:
                            return out  # the frames before the close first; next call raises
                        raise can.CanOperationError(f"uds bus {self.path}: the server closed the bus")
                    self._unregister(s)
                    break
                try:
                    out.append(parse(pkt))
                except ValueError as e:
                    self.refused += 1
                    log.warning("uds bus %s: %s; connection closed", self.path, e)
                    if s is self._sock:
                        self._bad = str(e)
                        self._unregister(s)
                        if out:
                            return out
                        raise can.CanOperationError(str(e)) from None
                    self._unregister(s)
                    break
                if self.serve:
                    self._fanout(pkt, s)
        if not out and self._sock is not None and self._sock.fileno() < 0:
            raise can.CanOperationError(f"uds bus {self.path}: {self._bad or 'the bus is closed'}")
        return out

    def _recv_internal(self, timeout):
        t_end = None if timeout is None else time.monotonic() + timeout
        while True:
            wait = -1 if t_end is None else max(0, int((t_end - time.monotonic()) * 1000 + 0.999))
            try:
                events = self._poll.poll(wait)
            except InterruptedError:
                events = []
            for fd, ev in events:
                s = self._fds.get(fd)
                if s is None:
                    continue
                if s is self._listen:
                    self._accept()
                    continue
                try:
                    pkt = s.recv(MAX_PACKET + 1)
                except OSError:
                    pkt = b""
                if not pkt:
                    if s is self._sock:
                        raise can.CanOperationError(f"uds bus {self.path}: the server closed the bus")
                    self._unregister(s)
                    continue
                try:
                    msg = unpack(pkt, channel=str(self.path))
                except ValueError as e:
                    self.refused += 1
                    log.warning("uds bus %s: %s; connection closed", self.path, e)
                    if s is self._sock:
                        raise can.CanOperationError(str(e)) from None
                    self._unregister(s)
                    continue
                if self.serve:
                    self._fanout(pkt, s)
                return msg, False
            if t_end is not None and time.monotonic() >= t_end:
                return None, False

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """``BusABC.recv`` without its per-frame debug-log call (the receive hot path:
        ~30 frames a cycle); software filters, if set, go through ``BusABC.recv``."""
        if self._filters is not None:
            return super().recv(timeout)
        return self._recv_internal(timeout)[0]

    def pending(self) -> bool:
        """True when a frame (or a connection) waits to be received: the receiving
        thread is behind (the emulator's heartbeat supervision asks before it trips)."""
        p = select.poll()  # its own poll object: the receiving thread may be in self._poll
        try:
            for fd in list(self._fds):
                p.register(fd, select.POLLIN)
            return bool(p.poll(0))
        except (OSError, ValueError):
            return False

    @property
    def n_clients(self) -> int:
        return len(self._clients)

    def shutdown(self) -> None:
        for s in list(self._fds.values()):
            try:
                s.close()
            except OSError:
                pass
        self._fds.clear()
        self._clients = ()
        _close_wake(self._wake_r, self._wake_w)
        self._wake_r = self._wake_w = -1
        if self.serve and self._listen is not None:
            try:
                self.path.unlink()
            except OSError:
                pass
        super().shutdown()


class FrameReader:
    """A second reader of a :class:`UnixSocketBus` client: its own poll object (Python's
    ``poll`` objects refuse concurrent use) and its own wake-up. The HIL master's control
    loop receives its cycle's feedback with one while the bus receive thread is held,
    instead of a thread hand-off per frame (each wake-up of another thread cost tens of
    microseconds of CPU here). Frames are parsed and forwarded exactly as by
    :meth:`UnixSocketBus.recv_frames`; a datagram goes to whichever reader takes it."""

    def __init__(self, bus: UnixSocketBus):
        self.bus = bus
        self._poll = select.poll()
        self._poll.register(bus._sock.fileno(), select.POLLIN)
        self._wake_r, self._wake_w = _new_wake()
        self._poll.register(self._wake_r, select.POLLIN)

    def recv_frames(self, timeout: float | None = None):
        return self.bus._drain(self._poll, self._wake_r, timeout)

    def wakeup(self) -> None:
        _wake(self._wake_w)

    def close(self) -> None:
        _close_wake(self._wake_r, self._wake_w)
        self._wake_r = self._wake_w = -1
