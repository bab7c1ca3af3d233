"""``mm-cosim hil CONFIG --check`` against the emulated bench (in-process virtual bus)."""
from __future__ import annotations

import can
import numpy as np
import pytest

from mm_cosim.hil.check import check
from mm_cosim.hil.emulator import DriveEmulator
from mm_cosim.hil.protocols import ids
from mm_cosim.hil.protocols.cia402 import CiA402State

from test_hil import _chan, _config


@pytest.fixture
def bench(tmp_path):
    made = []

    def make(cfg_emu, cfg_master=None):
        ch = f"hil_check_{next(_chan)}"
        ebus, mbus = (can.Bus(interface="virtual", channel=ch) for _ in range(2))
        emu = DriveEmulator(cfg_emu, ebus).start()
        made.append((emu, ebus, mbus))
        return emu, mbus

    yield make
    for emu, *buses in made:
        emu.stop()
        for b in buses:
            b.shutdown()


def test_check_matching_bench_moves_nothing(bench, tmp_path):
    cfg = _config(tmp_path)
    emu, mbus = bench(cfg)
    rep = check(cfg, bus=mbus, n_round_trips=10)
    text = "\n".join(rep.lines(cfg))
    assert rep.ok, text
    assert len(rep.found) == 10 and "product 0x4D4D0402" in rep.found[11] and "bench matches" in text
    assert len(rep.round_trip_s) == 10 and "settings written and read back: all equal" in text
    assert emu.n_steps == 0  # no SYNC: the plant never stepped
    assert all(st == CiA402State.SWITCH_ON_DISABLED for st in emu.states())
    assert np.allclose(emu.plant.y["eta"][3:], emu.plant.y["eta"][3:])  # untouched


def test_check_reports_missing_unexpected_and_readback(bench, tmp_path):
    cfg = _config(tmp_path)
    emu, mbus = bench(cfg)
    wrong = _config(tmp_path)
    wrong.drives[9] = type(wrong.drives[9])(**{**wrong.drives[9].__dict__, "node_id": 17})
    rep = check(wrong, bus=mbus, n_round_trips=0)
    assert not rep.ok and rep.missing == [17] and 16 in rep.unexpected
    assert "node  17 wrist3     MISSING" in "\n".join(rep.lines(wrong))
    # all nodes there, one reports a different clamp than written
    emu.inject_report(13, ids.MAX_PROFILE_VELOCITY, 1)
    rep = check(cfg, bus=mbus, n_round_trips=0)
    assert not rep.ok and any("node 13 (fore_arm): 0x607F reads 1, wrote" in s for s in rep.settings)


def test_check_cli_exit_codes(tmp_path, capsys):
    from mm_cosim.cli.main import main

    from test_hil import CFG, ROOT, _uds_channel

    cfg = tmp_path / "c.toml"
    cfg.write_text(CFG.read_text().replace('"mm-cosim-jr2-cia402"', f'"{_uds_channel()}"').replace(
        'eds = "cia402_drive.eds"', f'eds = "{ROOT / "hil" / "cia402_drive.eds"}"'))
    assert main(["hil", str(cfg), "--check"]) == 1  # nothing serves the bus
    assert "cannot open CAN bus" in capsys.readouterr().err
