"""The recorder: keeps the recorded rows and streams them to a results folder.

The master calls :meth:`Recorder.append` once per row (a view of the signal vector
gathered at the recorded indices, copied into a preallocated chunk; no allocation per
step). Every ``flush_s`` seconds of wall time the rows not yet written are handed to
``sink(columns)`` (``run_ssp`` writes them as the next parquet part and updates the
manifest), so a killed process loses at most the last ``flush_s`` seconds.

The sink runs on a writer thread, not in the stepping loop: a parquet write (and, the
first time, importing pyarrow) takes 0.1-0.7 s on a loaded machine, which a paced or HIL
loop must not wait for (a stalled HIL loop stops the master heartbeat and the drives
trip, as they should). :meth:`close` waits for the writer; a sink error is raised by the
next :meth:`flush` or by :meth:`close`.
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
                 sink: Callable[[dict[str, np.ndarray]], None] | None = None, flush_s: float = 2.0):
        self.names = list(names)
        self.t0, self.h = t0, h
        self.sink, self.flush_s = sink, flush_s
        self._blocks: list[np.ndarray] = []
        self._buf = np.empty((self.CHUNK, len(self.names)))
        self._i = 0
        self.rows = 0
        self._flushed = 0
        self._t_flush = time.monotonic()
        self._queue: queue.Queue | None = None
        self._writer: threading.Thread | None = None
        self._sink_error: BaseException | None = None

    def append(self, values: np.ndarray) -> None:
        """Record one row (``values[j]`` of ``names[j]``); row ``k`` is at ``t0 + k*h``."""
        self._buf[self._i] = values
        self._i += 1
        self.rows += 1
        if self._i == self.CHUNK:
            self._blocks.append(self._buf)
            self._buf = np.empty_like(self._buf)
            self._i = 0
        if self.sink is not None and not self.rows & 7 and time.monotonic() - self._t_flush >= self.flush_s:
            self.flush()

    def extend(self, rows: np.ndarray) -> None:
        """Record several rows at once (copied)."""
        k, n = 0, len(rows)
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
            self._writer = threading.Thread(target=self._write_parts, daemon=True,
                                            name="mm-cosim-results-writer")
            self._writer.start()
        self._queue.put(self.columns(start))  # copies: the loop goes on filling its blocks

    def close(self) -> None:
        """Wait until every handed-over part is written; raise the sink's error if any."""
        if self._writer is not None:
            self._queue.put(None)
            self._writer.join()
            self._writer = None
        self._raise_sink_error()

    def _write_parts(self) -> None:
        while (cols := self._queue.get()) is not None:
            if self._sink_error is None:
                try:
                    self.sink(cols)
                except BaseException as e:  # noqa: BLE001 - handed to the loop's thread
                    self._sink_error = e

    def _raise_sink_error(self) -> None:
        if self._sink_error is not None:
            e, self._sink_error = self._sink_error, None
            raise e
