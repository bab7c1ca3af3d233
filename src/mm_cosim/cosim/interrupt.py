"""Stop requests: SIGINT and SIGTERM end a run between two steps, not inside a unit.

While a :class:`StopGuard` is active (a context manager; nesting reuses the outer one;
the CLI installs one, ``run_ssp(handle_signals=True)`` does for library callers)
the two signals only set :attr:`StopGuard.signum`; the master checks it between steps
and ends the run with :class:`~mm_cosim.errors.Interrupted` (results kept, FMUs
terminated and freed, temp folders removed). A second signal of the same kind while the
first is pending raises ``KeyboardInterrupt`` (SIGINT) or ``SystemExit(143)``
(SIGTERM) at once, for a unit that never returns. Outside the main thread (where
Python cannot install handlers) the guard is inert.
"""
from __future__ import annotations

import signal
import threading

from ..errors import Interrupted

_SIGNALS = (signal.SIGINT, signal.SIGTERM)
_active: "StopGuard | None" = None


class StopGuard:
    """``install=False``: reuse an outer guard if there is one, else install nothing (a
    library caller, e.g. a pool worker, keeps its own signal handling)."""

    def __init__(self, install: bool = True):
        self.install = install
        self.signum: int | None = None
        self._old: dict[int, object] = {}
        self._outer: StopGuard | None = None

    def _handler(self, signum, frame):
        if self.signum is not None:  # asked twice: stop now
            if signum == signal.SIGINT:
                raise KeyboardInterrupt
            raise SystemExit(128 + signum)
        self.signum = signum

    def __enter__(self) -> "StopGuard":
        global _active
        if _active is not None:  # nested: the outer guard owns the handlers
            self._outer = _active
            return _active
        if not self.install:
            return self
        if threading.current_thread() is threading.main_thread():
            for s in _SIGNALS:
                try:
                    self._old[s] = signal.signal(s, self._handler)
                except (ValueError, OSError):
                    pass
        _active = self
        return self

    def __exit__(self, *exc) -> None:
        global _active
        if self._outer is not None or not self.install:
            return
        for s, h in self._old.items():
            signal.signal(s, h)
        self._old.clear()
        _active = None

    def check(self, time: float | None = None) -> None:
        """Raise :class:`Interrupted` when a stop was requested."""
        if self.signum is not None:
            raise Interrupted(signal.Signals(self.signum).name, self.signum, time)


def active() -> StopGuard | None:
    return _active
