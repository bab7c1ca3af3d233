"""The recorder: keeps the recorded rows and streams them to a results folder.

The master calls :meth:`Recorder.append` once per row (a view of the signal vector
gathered at the recorded indices, copied into a preallocated chunk; no allocation per
step). Every ``flush_s`` seconds of wall time the rows not yet written are handed to
``sink(columns)`` (``run_ssp`` writes them as the next parquet part and updates the
manifest), so a killed process loses at most the last ``flush_s`` seconds.
"""
from __future__ import annotations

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
        """Hand the rows not yet written to the sink."""
        self._t_flush = time.monotonic()
        if self.sink is None or self.rows == self._flushed:
            return
        start = self._flushed
        self._flushed = self.rows
        self.sink(self.columns(start))
