"""The HIL session's CAN log: one clock, monotonic stamps, flushed every 50 ms.

:class:`SessionClock` is ``time.monotonic()`` anchored to the wall clock once, at the
start of the session: ``now() = wall0 + (monotonic() - mono0)``. Every frame the master
sends or receives is stamped with it when the master's tap sees it (a sent frame just
before it goes out, so a reply is never stamped before its request).

:class:`CanLog` takes frames from any thread, and from a signal handler: ``record`` is a
``deque.append`` (atomic, no lock). A writer thread drains the queue every
``flush_s`` (50 ms), sorts the batch, clamps stamps so that the file is monotonic,
writes them with python-can's ``ASCWriter``/``BLFWriter`` and flushes the file; a BLF
file's header is written at open (not left all-zero) and rewritten at every flush and
at close, so a SIGKILLed session leaves a readable log missing at most ~``flush_s``.

Frames are queued as raw tuples ``(timestamp, id, flags, dlc, data, is_rx)``
(:meth:`CanLog.record_raw`; flags as in :mod:`..udsbus`), so the bus threads never
build a ``can.Message`` for the log. In an ASC file the classic data frames (11-bit id)
are formatted by :func:`asc_line` -- the same text as python-can's ``ASCWriter`` (a
test compares them) at a fraction of its cost; every other frame, and BLF, goes through
python-can's writer. The writer thread lets other threads run between chunks of
``CHUNK`` frames (``time.sleep(0)`` releases the GIL): a flush never holds the
interpreter for long while the control loop or the bus receive thread wants it.
"""
from __future__ import annotations

import collections
import logging
import threading
import time
from pathlib import Path

import can

from .udsbus import F_BRS, F_ERR, F_ESI, F_EXT, F_FD, F_RTR, flags_of

log = logging.getLogger(__name__)


def asc_line(t_rel: float, channel, arbitration_id: int, dlc: int, data: bytes, is_rx: bool) -> str:
    """One ASC line of a classic data frame with an 11-bit id, exactly as python-can's
    ``ASCWriter`` writes it (``FORMAT_EVENT`` around ``FORMAT_MESSAGE``)."""
    return (f"{t_rel: 9.6f} {channel}  {arbitration_id:<15X} {'Rx  ' if is_rx else 'Tx  '} "
            f"d {dlc:x} {data.hex(' ').upper()}\n")


class SessionClock:
    """``monotonic()`` anchored to the wall clock at construction (see module docstring)."""

    def __init__(self):
        self.wall0 = time.time()
        self.mono0 = time.monotonic()

    def now(self) -> float:
        return self.wall0 + (time.monotonic() - self.mono0)

    def from_monotonic(self, t_mono: float) -> float:
        return self.wall0 + (t_mono - self.mono0)


class CanLog:
    """Frames to ``path`` (``.asc`` or ``.blf``) through a writer thread (module docstring)."""

    def __init__(self, path: str | Path, clock: SessionClock, *, flush_s: float = 0.05):
        self.path = Path(path)
        self.clock = clock
        self.flush_s = float(flush_s)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.writer = can.Logger(str(self.path))
        self._blf = isinstance(self.writer, can.BLFWriter)
        self._asc = isinstance(self.writer, can.ASCWriter)
        if self._blf:
            # the header carries the session start from the first byte on
            self.writer.start_timestamp = int(clock.wall0 * 1000) / 1000
            self._fix_blf_header()
        self._q: collections.deque = collections.deque()
        self._last = -float("inf")
        self.written = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="mm-cosim-can-log")
        self._thread.start()
        self._closed = False

    #: frames written between two GIL releases of the writer thread
    CHUNK = 64

    def record(self, msg: can.Message, timestamp: float, is_rx: bool) -> None:
        """Queue a frame (any thread, signal handlers included: no lock taken)."""
        self._q.append((timestamp, msg.arbitration_id, flags_of(msg), msg.dlc,
                        b"" if msg.is_remote_frame else bytes(msg.data), is_rx))

    def record_raw(self, timestamp: float, arbitration_id: int, flags: int, dlc: int, data: bytes,
                   is_rx: bool) -> None:
        """Queue a frame given by its fields (the lean path; same rules as :meth:`record`)."""
        self._q.append((timestamp, arbitration_id, flags, dlc, data, is_rx))

    def _drain(self) -> None:
        batch = []
        q = self._q
        while q:
            try:
                batch.append(q.popleft())
            except IndexError:
                break
        if not batch:
            return
        batch.sort(key=lambda e: e[0])
        w = self.writer
        fast = self._asc and getattr(w, "header_written", False)
        lines: list[str] = []
        last = self._last
        for k, (ts, arb, flags, dlc, data, rx) in enumerate(batch):
            if ts < last:
                ts = last  # a frame queued late by a preempted thread
            last = ts
            try:
                if fast and not flags:
                    t = ts - w.started if ts >= w.started else ts
                    lines.append(asc_line(t, w.channel, arb, dlc, data, rx))
                else:
                    if lines:
                        w.file.write("".join(lines))
                        lines = []
                    w.on_message_received(can.Message(
                        timestamp=ts, arbitration_id=arb, is_extended_id=bool(flags & F_EXT),
                        is_remote_frame=bool(flags & F_RTR), is_error_frame=bool(flags & F_ERR),
                        is_fd=bool(flags & F_FD), bitrate_switch=bool(flags & F_BRS),
                        error_state_indicator=bool(flags & F_ESI), dlc=dlc, data=data, is_rx=rx,
                        channel=None, check=False))
                    fast = self._asc and getattr(w, "header_written", False)
                self.written += 1
            except Exception:  # a log failure must never stop the drives
                log.exception("CAN log write failed")
            if k % self.CHUNK == self.CHUNK - 1:
                time.sleep(0)  # release the GIL: the loop / bus threads may be waiting for it
        self._last = last
        if lines:
            try:
                w.file.write("".join(lines))
            except Exception:
                log.exception("CAN log write failed")

    def _flush_file(self) -> None:
        w = self.writer
        try:
            if self._blf:
                w._flush()  # python-can buffers a BLF container up to 128 kB otherwise
                self._fix_blf_header()
            w.file.flush()
        except Exception:
            log.exception("CAN log flush failed")

    def _fix_blf_header(self) -> None:
        w = self.writer
        pos = w.file.tell()
        w.file.seek(0)
        w._write_header(max(pos, 144))
        w.file.seek(pos)

    def _run(self) -> None:
        while not self._stop.wait(self.flush_s):
            self._drain()
            self._flush_file()

    def close(self) -> None:
        """Write what is queued, fix the header, close. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(2.0)
        self._drain()
        try:
            self.writer.stop()  # BLF: last container, header with final sizes and stop time
        except Exception:
            log.exception("closing the CAN log failed")
