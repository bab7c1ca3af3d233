"""Timing replay through the real master on the demo PID SSP (real FMUs via FMPy)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mm_cosim.cosim import run_ssp
from mm_cosim.errors import ConfigError
from mm_cosim.cosim.pacing import TimingLog
from mm_cosim.hil.replay import TimingReplay

SSP = Path(__file__).resolve().parents[1] / "ssp" / "demo_pid"
H = 1e-3
STOP = 1.0  # the reference steps at 0.5 s
N = int(round(STOP / H))


def _log(tmp_path, late, bus, name="t.jsonl"):
    tl = TimingLog(H)
    for n, (l, b) in enumerate(zip(late, bus)):
        tl.n.append(n)
        tl.lateness.append(l)
        tl.compute.append(float("nan"))
        tl.bus.append(b)
        tl.miss.append(False)
    return tl.write(tmp_path / name)


@pytest.fixture(scope="module")
def pure():
    return run_ssp(SSP, stop_time=STOP)


def test_zero_delay_replay_is_the_pure_run(pure, tmp_path):
    rep = TimingReplay(_log(tmp_path, [0.0] * 10, [float("nan")] * 10), inputs=("F",))
    res = run_ssp(SSP, stop_time=STOP, manipulators=[rep])
    np.testing.assert_array_equal(res.columns["plant.x"], pure.columns["plant.x"])


def test_delay_blends_previous_commands(pure, tmp_path):
    # 1.5 steps: 1.0 ms start lateness + 0.5 ms bus round trip, every step
    rep = TimingReplay(_log(tmp_path, [1.0e-3] * N, [0.5e-3] * N), inputs=("F",))
    res = run_ssp(SSP, stop_time=STOP, manipulators=[rep])
    u = res.columns["pid.u"]  # controller output at t_n (row n), what the plant would get
    applied = np.array(rep.values)[:, 0]
    n = np.arange(2, N)
    np.testing.assert_allclose(applied[n], 0.5 * u[n - 2] + 0.5 * u[n - 1], rtol=0, atol=1e-12)
    assert np.abs(res.columns["plant.x"] - pure.columns["plant.x"]).max() > 1e-4  # it matters
    assert rep.applied[5] == pytest.approx(1.5e-3)


def test_bad_log_is_a_config_error(tmp_path):
    p = tmp_path / "x.jsonl"
    p.write_text("not json\n")
    with pytest.raises(ConfigError, match="x.jsonl"):
        TimingReplay(p)
