"""Run progress for the CLI: on a terminal a bar that appears once the run has taken
2 s of wall time; without a terminal one line per 10 % (``name: 30% t=8.1/27 s, wall
6.2 s``), also from 2 s on, so logs of long jobs show they are alive and short runs stay
silent."""
from __future__ import annotations

import sys
import time

#: seconds of wall time before a terminal bar appears
DELAY_S = 2.0


class RunProgress:
    """Observer (``on_start``/``on_progress``/``on_end``) writing progress to ``stream``."""

    def __init__(self, name: str, stream=None, tty: bool | None = None, delay_s: float = DELAY_S):
        self.name = name
        self.stream = stream if stream is not None else sys.stderr
        self.tty = self.stream.isatty() if tty is None else tty
        self.delay_s = delay_s
        self._bar = None

    def on_start(self, ex) -> None:
        self.n = max(1, ex.n_steps)
        self.t_stop = ex.t_stop
        self.t_wall0 = time.perf_counter()
        self._check = max(1, self.n // 1000)
        self._next_pct = 10
        self._last = 0

    def on_progress(self, done: int, t: float, ex) -> None:
        """``done`` steps finished at time ``t`` (after every step on the Python loop,
        after every batch on the native loop: progress keeps the run on the native loop)."""
        k = done
        if self.tty:
            if k - self._last < self._check and k < self.n:
                return
            self._last = k
            if self._bar is None:
                if time.perf_counter() - self.t_wall0 < self.delay_s:
                    return
                self._start_bar()
            self._bar.update(self._task, completed=k, t=t)
        else:
            pct = 100 * k // self.n
            if pct >= self._next_pct:
                wall = time.perf_counter() - self.t_wall0
                if wall < self.delay_s:  # short runs stay silent here too
                    return
                print(f"{self.name}: {pct}% t={t:.4g}/{self.t_stop:.4g} s, wall {wall:.1f} s",
                      file=self.stream, flush=True)
                self._next_pct = (pct // 10 + 1) * 10

    def _start_bar(self) -> None:
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

        self._bar = Progress(TextColumn("{task.description}"), BarColumn(),
                             TextColumn("t={task.fields[t]:.3f} s"), TimeRemainingColumn(),
                             console=Console(file=self.stream), transient=True)
        self._bar.start()
        self._task = self._bar.add_task(self.name, total=self.n, t=0.0)

    def on_end(self, ex, status) -> None:
        if self._bar is not None:
            self._bar.stop()
            self._bar = None
