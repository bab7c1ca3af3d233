"""Honest HIL status (issue 15): lost real time is reported, a normal end is not a "safe stop"."""
from __future__ import annotations

import logging

import pytest

from mm_cosim.cosim.pacing import DeadlineMiss, DeadlinePolicy, Pacer

from test_hil import session  # noqa: F401 - pytest fixture


def _paced(s, n, deadline_s):
    pacer = Pacer(0.01, factor=100.0, deadline_s=deadline_s)
    pacer.start()
    for k in range(n):
        pacer.wait(k)
        s.step(wheels=(1, 1, 1, 1))


def test_warn_policy_complete_but_real_time_false(session, capsys, caplog):
    s = session()
    _paced(s, 6, deadline_s=-1.0)  # every step counts as a miss (deterministic)
    st = s.p.status()
    assert st["real_time"] is False and st["deadline_misses"] == 6 and st["steps"] == 6
    assert st["lateness_p50_s"] is not None and st["lateness_p99_s"] >= st["lateness_p50_s"]
    with caplog.at_level(logging.INFO, logger="mm_cosim.hil"):
        s.p.terminate()
    err = capsys.readouterr().err
    assert "drives disabled; REAL TIME LOST: 6 of 6 deadlines missed, lateness p50" in err
    assert "policy warn" in err
    assert not any("safe stop" in r.getMessage() for r in caplog.records)  # a normal end
    assert any(r.getMessage() == "HIL: drives disabled" for r in caplog.records)


def test_real_time_held_and_unpaced(session, capsys):
    s = session()
    _paced(s, 4, deadline_s=10.0)
    assert s.p.status()["real_time"] is True
    s2 = session()
    s2.step()
    assert s2.p.status()["real_time"] is None  # not paced: no claim either way
    s.p.terminate()
    s2.p.terminate()
    err = capsys.readouterr().err
    assert "real time held (0 deadline misses in 4 steps" in err and "not paced" in err


@pytest.mark.parametrize("policy", ["stop", "degrade"])
def test_stop_and_degrade_end_incomplete(session, policy):
    s = session()
    s.p.policy = DeadlinePolicy(policy)
    s.p.cfg.max_misses = 1
    with pytest.raises(DeadlineMiss):
        _paced(s, 6, deadline_s=-1.0)
    assert s.p.status()["real_time"] is False and s.p.status()["drives"] == "disabled"
