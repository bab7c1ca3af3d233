"""The recorder: keeps the recorded rows and streams them to a results folder.

The master calls :meth:`Recorder.append` once per row (a view of the signal vector
gathered at the recorded indices, copied into a preallocated chunk; no allocation per
step). Every ``flush_s`` seconds of wall time, counted from the first row (not from
before the units are instantiated and the drives armed), the rows not yet written are
handed to ``sink(start, blocks)``: ``start`` is the index of the first row, ``blocks``
C-contiguous float64 arrays ``(k, len(names))`` in row order (the full chunks
themselves, which are never written again, plus a copy of the chunk being filled).
``run_ssp`` appends them to the results folder's spill file and updates the manifest
(:meth:`~mm_cosim.results.ResultsFolder.append_rows`), so a killed process loses at
most the last ``flush_s`` seconds.

The sink runs on a writer thread, not in the stepping loop, and its work is a
``writev(2)`` call, which releases the GIL: a paced or HIL loop must not wait for it (a
stalled HIL loop stops the master heartbeat and the drives trip, as they should; a
parquet part built here held the GIL for 1-6 ms, see docs/hil.md). :meth:`close` waits
for the writer; a sink error is raised by the next :meth:`flush` or by :meth:`close`.
"""
from __future__ import annotations

import queue
import threading
import time
from typing import Callable, Sequence

import numpy as np


class Recorder:
    CHUNK = 256  # rows per preallocated block; the wall clock is checked every 8 rows

    def __init__(self, names: Sequence[str], t0: float, h: float, *,
                 sink: Callable[[int, list[np.ndarray]], None] | None = None, flush_s: float = 2.0):
        self.names = list(names)
        self.t0, self.h = t0, h
        self.sink, self.flush_s = sink, flush_s
        self._blocks: list[np.ndarray] = []
        self._buf = np.empty((self.CHUNK, len(self.names)))
        self._i = 0
        self.rows = 0
        self._flushed = 0
        self._t_flush = float("inf")  # set by the first row
        self._queue: queue.Queue | None = None
        self._writer: threading.Thread | None = None
        self._sink_error: BaseException | None = None

    def append(self, values: np.ndarray) -> None:
        """Record one row (``values[j]`` of ``names[j]``); row ``k`` is at ``t0 + k*h``."""
        self._buf[self._i] = values
        self._i += 1
        self.rows += 1
        if self.rows == 1:
            self._t_flush = time.monotonic()
        if self._i == self.CHUNK:
            self._blocks.append(self._buf)
            self._buf = np.empty_like(self._buf)
            self._i = 0
        if self.sink is not None and not self.rows & 7 and time.monotonic() - self._t_flush >= self.flush_s:
            self.flush()

    def extend(self, rows: np.ndarray) -> None:
        """Record several rows at once (copied)."""
        k, n = 0, len(rows)
        if self.rows == 0 and n:
            self._t_flush = time.monotonic()
        while k < n:
            m = min(n - k, self.CHUNK - self._i)
            self._buf[self._i:self._i + m] = rows[k:k + m]
            self._i += m
            self.rows += m
            k += m
            if self._i == self.CHUNK:
                self._blocks.append(self._buf)
                self._buf = np.empty_like(self._buf)
                self._i = 0
        if self.sink is not None and time.monotonic() - self._t_flush >= self.flush_s:
            self.flush()

    def data(self, start: int = 0) -> np.ndarray:
        """Rows ``start ..`` as one (rows, len(names)) array."""
        first, skip = divmod(start, self.CHUNK)  # every stored block holds CHUNK rows
        parts = self._blocks[first:] + ([self._buf[:self._i]] if self._i else [])
        if not parts:
            return np.empty((0, len(self.names)))
        a = np.concatenate(parts) if len(parts) > 1 else parts[0][:].copy()
        return a[skip:]

    def columns(self, start: int = 0) -> dict[str, np.ndarray]:
        d = self.data(start)
        cols = {"time": self.t0 + np.arange(start, start + len(d)) * self.h}
        for j, n in enumerate(self.names):
            cols[n] = d[:, j].copy()
        return cols

    def pending(self, start: int) -> list[np.ndarray]:
        """Rows ``start ..`` as C-contiguous blocks: views of the full chunks (never
        written again) and a copy of the rows of the chunk being filled."""
        first, skip = divmod(start, self.CHUNK)
        out = []
        for b in self._blocks[first:]:
            out.append(b[skip:])
            skip = 0
        if self._i > skip:
            out.append(self._buf[skip:self._i].copy())
        return out

    def flush(self) -> None:
        """Hand the rows not yet written to the sink (on the writer thread)."""
        self._t_flush = time.monotonic()
        self._raise_sink_error()
        if self.sink is None or self.rows == self._flushed:
            return
        start = self._flushed
        self._flushed = self.rows
        if self._writer is None:
            self._queue = queue.Queue()
            self._writer = threading.Thread(target=self._write_rows, daemon=True,
                                            name="mm-cosim-results-writer")
            self._writer.start()
        self._queue.put((start, self.pending(start)))  # the loop goes on filling its own chunk

    def close(self) -> None:
        """Wait until every handed-over row is written; raise the sink's error if any."""
        if self._writer is not None:
            self._queue.put(None)
            self._writer.join()
            self._writer = None
        self._raise_sink_error()

    def _write_rows(self) -> None:
        while (item := self._queue.get()) is not None:
            if self._sink_error is None:
                try:
                    self.sink(*item)
                except BaseException as e:  # noqa: BLE001 - handed to the loop's thread
                    self._sink_error = e

    def _raise_sink_error(self) -> None:
        if self._sink_error is not None:
            e, self._sink_error = self._sink_error, None
            raise e
