"""Pacer: steps are never early, the factor scales the period, the timing log round-trips.

Only lower bounds on time are asserted (a step must not start before it is due); no
wall-clock upper bounds (bench/bench_hil.py measures those).
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from mm_cosim.errors import ConfigError
from mm_cosim.cosim.pacing import DeadlinePolicy, Pacer, TimingLog


@pytest.mark.parametrize("factor", [1.0, 4.0])
def test_steps_never_start_before_due(factor):
    p = Pacer(2e-3, factor=factor)
    p.start()
    t0 = p.t_start
    starts = []
    for n in range(20):
        late = p.wait(n)
        starts.append(time.perf_counter())
        assert late >= 0.0
    starts = np.array(starts) - t0
    due = np.arange(20) * 2e-3 / factor
    assert np.all(starts >= due)
    assert len(p.log.n) == 20 and p.log.n == list(range(20))


def test_deadline_miss_is_counted_and_logged(tmp_path):
    p = Pacer(1e-3, deadline_s=1e-3)
    p.start()
    p.wait(0)
    time.sleep(5e-3)  # step 1 is due at 1 ms, we come back after >= 5 ms: a miss
    late = p.wait(1)
    assert late > 1e-3 and p.misses >= 1 and p.last_missed
    p.mark_compute(1e-4)
    p.mark_bus(2e-4)
    path = p.log.write(tmp_path / "timing.jsonl")
    back = TimingLog.load(path)
    assert back.n == [0, 1] and back.miss[1] is True
    assert back.compute[1] == pytest.approx(1e-4) and back.bus[1] == pytest.approx(2e-4)
    assert np.isnan(back.bus[0])
    assert back.summary()["misses"] >= 1


def test_bad_values_are_config_errors(tmp_path):
    with pytest.raises(ConfigError, match="factor"):
        Pacer(1e-3, factor=0)
    with pytest.raises(ConfigError, match="deadline policy"):
        DeadlinePolicy.parse("explode")
    bad = tmp_path / "x.jsonl"
    bad.write_text('{"format": "other"}\n')
    with pytest.raises(ConfigError, match="x.jsonl"):
        TimingLog.load(bad)


def test_realtime_priority_opt_in_and_errors(tmp_path):
    """``[session] rt_priority`` / ``emulate-drives --rt-priority``: 0 leaves the policy
    alone; out of range is a ConfigError naming the key; where SCHED_FIFO is allowed the
    thread runs under it and the pacer spins (checked in a child: the test process keeps
    its policy)."""
    import subprocess
    import sys

    from mm_cosim.cosim.pacing import set_realtime_priority
    from mm_cosim.errors import ConfigError
    from mm_cosim.hil.config import load_config

    assert set_realtime_priority(0) == "default scheduling"
    with pytest.raises(ConfigError, match="0 \\(off\\) or 1..99"):
        set_realtime_priority(120)
    src = (Path(__file__).resolve().parents[1] / "hil" / "jr2_cia402_emulated.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(src.replace('[session]\n', '[session]\nrt_priority = 100\n', 1))
    with pytest.raises(ConfigError, match=r"rt_priority must be 0 \(off\) or a SCHED_FIFO priority") as ei:
        load_config(bad)
    assert str(bad) in str(ei.value)
    code = ("import os\nfrom mm_cosim.cosim.pacing import set_realtime_priority, realtime_policy, auto_spin_s, "
            "DEFAULT_SPIN_S\nfrom mm_cosim.errors import ConfigError\n"
            "try:\n    print(set_realtime_priority(3))\nexcept ConfigError as e:\n    print('DENIED', e)\n"
            "else:\n    assert realtime_policy() and auto_spin_s() == DEFAULT_SPIN_S\n"
            "    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))\n    assert not realtime_policy()\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    if r.stdout.startswith("DENIED"):
        assert "CAP_SYS_NICE" in r.stdout
    else:
        assert r.stdout.strip() == "SCHED_FIFO priority 3"
