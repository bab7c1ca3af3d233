"""Soft real-time pacing of a stepped loop to the wall clock.

Step ``n`` is due at ``t_start + n * period / factor`` (integer step count, never an
accumulated float time). :meth:`Pacer.wait` sleeps to ``due - spin_s`` and then
busy-waits to ``due``: plain ``time.sleep`` overshoots by 0.1 ms (p99) to a few ms
(max), spinning the last ~300 µs brings p99 to tens of µs on an idle machine (measured here
"CAN"); on an overloaded one spinning is worse, so the default window is chosen from the
load average (:func:`auto_spin_s`).

``factor`` > 1 runs faster than real time, < 1 slower. Each ``wait`` returns the
lateness of step ``n`` (s, >= 0 late, negative never: we wait until due) and records
it; :meth:`mark_compute` and :meth:`mark_bus` let the caller add compute and bus
round-trip durations to the same step's record. A step whose lateness exceeds
``deadline_s`` (default: one period) counts as a deadline miss; what to do about it is
the caller's policy (see :class:`DeadlinePolicy`).
"""
from __future__ import annotations

import enum
import json
import os
import time
import weakref
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ConfigError, HILTimeoutError

#: default spin window before the due time (s); measured here: sleep to T-300 µs then spin
DEFAULT_SPIN_S = 300e-6


def auto_spin_s() -> float:
    """The spin window to use here: DEFAULT_SPIN_S when a core is free (1-min load
    average below the CPU count) or this thread runs under a real-time policy
    (:func:`set_realtime_priority`: it is not preempted while it spins), else 0 —
    busy-waiting on an overloaded machine makes the p99 worse, not better
    (bench/bench_hil.py measured 0.1-0.8x of plain sleep)."""
    if realtime_policy():
        return DEFAULT_SPIN_S
    try:
        free = os.getloadavg()[0] < (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
                                     else (os.cpu_count() or 1))
    except OSError:
        free = True
    return DEFAULT_SPIN_S if free else 0.0


class DeadlinePolicy(str, enum.Enum):
    """What the HIL adapter does on a deadline miss: ``warn`` (log, count, go on),
    ``degrade`` (tolerate up to ``max_misses`` consecutive misses, then stop) or ``stop``
    (safe stop at the first miss)."""

    WARN = "warn"
    DEGRADE = "degrade"
    STOP = "stop"

    @classmethod
    def parse(cls, value: str, source: str | None = None) -> "DeadlinePolicy":
        try:
            return cls(str(value).lower())
        except ValueError:
            raise ConfigError(f"unknown deadline policy {value!r}; valid: "
                              + ", ".join(p.value for p in cls), source=source,
                              element="deadline_policy") from None


class DeadlineMiss(HILTimeoutError):
    """A step started later than its deadline (raised only under policy 'stop')."""


@dataclass
class TimingLog:
    """Per-step timing: step index, start lateness, compute time, bus round trip (s).

    Written as JSON lines (one header line then one line per step) so that a crashed
    session still leaves a readable prefix; :meth:`load` reads it back.
    """

    period_s: float
    factor: float = 1.0
    deadline_s: float | None = None
    n: list[int] = field(default_factory=list)
    lateness: list[float] = field(default_factory=list)
    compute: list[float] = field(default_factory=list)
    bus: list[float] = field(default_factory=list)
    miss: list[bool] = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        return {"n": np.asarray(self.n, dtype=np.int64),
                "lateness_s": np.asarray(self.lateness, dtype=float),
                "compute_s": np.asarray(self.compute, dtype=float),
                "bus_s": np.asarray(self.bus, dtype=float),
                "miss": np.asarray(self.miss, dtype=bool)}

    def summary(self) -> dict[str, float]:
        a = self.arrays()
        out: dict[str, float] = {"steps": int(a["n"].size), "misses": int(a["miss"].sum())}
        for key in ("lateness_s", "compute_s", "bus_s"):
            v = a[key]
            v = v[np.isfinite(v)]
            if v.size:
                out[f"{key}_p50"] = float(np.percentile(v, 50))
                out[f"{key}_p99"] = float(np.percentile(v, 99))
                out[f"{key}_max"] = float(v.max())
        return out

    def write(self, path: str | os.PathLike) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("w") as f:
            f.write(json.dumps({"format": "mm-cosim-timing/1", "period_s": self.period_s,
                                "factor": self.factor, "deadline_s": self.deadline_s,
                                "columns": ["n", "lateness_s", "compute_s", "bus_s", "miss"],
                                "summary": self.summary()}) + "\n")
            for row in zip(self.n, self.lateness, self.compute, self.bus, self.miss):
                f.write(json.dumps([int(row[0]), _num(row[1]), _num(row[2]), _num(row[3]),
                                    bool(row[4])]) + "\n")
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> "TimingLog":
        path = Path(path)
        try:
            lines = path.read_text().splitlines()
        except OSError as e:
            raise ConfigError(f"cannot read timing log: {e}", source=str(path)) from e
        if not lines:
            raise ConfigError("empty timing log", source=str(path))
        try:
            head = json.loads(lines[0])
        except json.JSONDecodeError as e:
            raise ConfigError(f"header is not JSON: {e}", source=str(path), element="line 1") from e
        if not isinstance(head, dict) or head.get("format") != "mm-cosim-timing/1":
            raise ConfigError("not an mm-cosim timing log (expected format mm-cosim-timing/1)",
                              source=str(path), element="line 1")
        log = cls(period_s=float(head["period_s"]), factor=float(head.get("factor", 1.0)),
                  deadline_s=head.get("deadline_s"))
        for i, line in enumerate(lines[1:], start=2):
            if not line.strip():
                continue
            try:
                n, late, comp, bus, miss = json.loads(line)
            except (json.JSONDecodeError, ValueError, TypeError) as e:
                raise ConfigError(f"bad row {line!r}", source=str(path), element=f"line {i}") from e
            log.n.append(int(n))
            log.lateness.append(_f(late))
            log.compute.append(_f(comp))
            log.bus.append(_f(bus))
            log.miss.append(bool(miss))
        return log


def _num(v: float):
    return None if v is None or not np.isfinite(v) else float(v)


def _f(v) -> float:
    return float("nan") if v is None else float(v)


_ACTIVE: "weakref.ref[Pacer] | None" = None


def active_pacer() -> "Pacer | None":
    """The most recently started Pacer of this process that is still alive (the HIL
    adapter reads its lateness and adds its bus round trip to the same step record)."""
    return _ACTIVE() if _ACTIVE is not None else None


class Pacer:
    """Pace step ``n`` to ``t_start + n * period_s / factor`` on ``time.perf_counter``.

    ``pacer.start()`` once, then per step ``lateness = pacer.wait(n)`` before the step's
    work. ``spin_s`` is the busy-wait window before the due time (default
    :func:`auto_spin_s`: 300 µs when a core is free, else 0); ``deadline_s`` the lateness
    counted as a miss (default one scaled period).
    """

    def __init__(self, period_s: float, factor: float = 1.0, *, spin_s: float | None = None,
                 deadline_s: float | None = None, record: bool = True):
        if not period_s > 0:
            raise ConfigError(f"pacing period must be > 0 s, got {period_s!r}", element="period_s")
        if not factor > 0:
            raise ConfigError(f"real-time factor must be > 0, got {factor!r}", element="real_time")
        self.period_s = float(period_s)
        self.factor = float(factor)
        self.spin_s = auto_spin_s() if spin_s is None else float(spin_s)
        self.scaled_period = self.period_s / self.factor
        self.deadline_s = self.scaled_period if deadline_s is None else float(deadline_s)
        self.record = record
        self.log = TimingLog(self.period_s, self.factor, self.deadline_s)
        self.t_start: float | None = None
        self.misses = 0
        self._last_n: int | None = None
        self.last_wake = float('-inf')  # perf_counter at the end of the last wait
        self._t_wake = self.last_wake

    def start(self, t_start: float | None = None) -> None:
        """Anchor step 0 at ``t_start`` (perf_counter seconds; default now)."""
        global _ACTIVE
        self.t_start = time.perf_counter() if t_start is None else float(t_start)
        _ACTIVE = weakref.ref(self)

    def due(self, n: int) -> float:
        if self.t_start is None:
            raise RuntimeError("Pacer.start() was not called")
        return self.t_start + n * self.scaled_period

    def wait(self, n: int) -> float:
        """Block until step ``n`` is due; return and record its lateness (s)."""
        due = self.due(n)
        now = time.perf_counter()
        remaining = due - now
        if remaining > self.spin_s:
            time.sleep(remaining - self.spin_s)
        while True:
            now = time.perf_counter()
            if now >= due:
                break
        late = now - due
        miss = late > self.deadline_s
        if miss:
            self.misses += 1
        if self.record:
            self.log.n.append(int(n))
            self.log.lateness.append(late)
            self.log.compute.append(float("nan"))
            self.log.bus.append(float("nan"))
            self.log.miss.append(miss)
        self._last_n = n
        self._t_wake = self.last_wake = now
        return late

    @property
    def last_missed(self) -> bool:
        return bool(self.log.miss and self.log.miss[-1])

    def mark_compute(self, seconds: float | None = None) -> None:
        """Record the current step's compute time (default: since the last wake-up)."""
        if self.record and self.log.compute:
            self.log.compute[-1] = (time.perf_counter() - self._t_wake) if seconds is None else seconds

    def mark_bus(self, seconds: float) -> None:
        """Record the current step's bus round trip (s)."""
        if self.record and self.log.bus:
            self.log.bus[-1] = float(seconds)


def realtime_policy() -> bool:
    """True when the calling thread runs under SCHED_FIFO or SCHED_RR."""
    try:
        return os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR)
    except (AttributeError, OSError):
        return False


def set_realtime_priority(priority: int) -> str:
    """Opt-in soft real time: run the calling thread, and every thread it starts later,
    under SCHED_FIFO at ``priority`` (1-99; 0: leave the policy alone). Linux keeps 5 %
    of each CPU for other tasks (``/proc/sys/kernel/sched_rt_runtime_us``), so a runaway
    loop cannot lock the machine. Needs CAP_SYS_NICE or an ``rtprio`` limit
    (``/etc/security/limits.conf``); a ConfigError says so. Returns a description."""
    priority = int(priority)
    if priority == 0:
        return "default scheduling"
    if not 1 <= priority <= 99:
        raise ConfigError(f"real-time priority must be 0 (off) or 1..99, got {priority}",
                          element="rt_priority")
    if not hasattr(os, "sched_setscheduler"):
        raise ConfigError("SCHED_FIFO is not available on this system", element="rt_priority")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        raise ConfigError(f"not allowed to use SCHED_FIFO priority {priority}: needs CAP_SYS_NICE "
                          "(e.g. `sudo setcap cap_sys_nice+ep $(readlink -f $(which python))`) or an "
                          "rtprio limit in /etc/security/limits.conf", element="rt_priority") from None
    except OSError as e:
        raise ConfigError(f"cannot set SCHED_FIFO priority {priority}: {e}", element="rt_priority") from None
    return f"SCHED_FIFO priority {priority}"


def pin_cpu(cpus) -> list[int]:
    """Pin the current process to ``cpus`` (iterable of ints); returns the new affinity.

    A ConfigError names a CPU that does not exist; on systems without affinity
    support this is a no-op returning [].
    """
    if not hasattr(os, "sched_setaffinity"):
        return []
    cpus = sorted({int(c) for c in cpus})
    avail = sorted(os.sched_getaffinity(0))
    bad = [c for c in cpus if c not in avail]
    if bad or not cpus:
        raise ConfigError(f"cannot pin to CPUs {cpus}; available: {avail}", element="cpu_affinity")
    os.sched_setaffinity(0, cpus)
    return sorted(os.sched_getaffinity(0))
