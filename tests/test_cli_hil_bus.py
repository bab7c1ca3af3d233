"""HIL ``[bus]``: optional, python-can's own configuration honoured, CLI overrides."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from mm_cosim.cli.main import main
from mm_cosim.errors import ConfigError
from mm_cosim.hil.config import load_config

CFG = Path(__file__).resolve().parents[1] / "hil" / "jr2_cia402_emulated.toml"


def _without_bus(tmp_path) -> Path:
    text = CFG.read_text()
    # the [bus] table: its header line and every line up to the next table header
    text = re.sub(r"(?m)^\[bus\][^\n]*\n(?:(?!\[)[^\n]*\n)*", "", text, count=1)
    assert not re.search(r"(?m)^\[bus\]", text)
    (tmp_path / "cia402_drive.eds").write_text((CFG.parent / "cia402_drive.eds").read_text())
    p = tmp_path / "nobus.toml"
    p.write_text(text)
    return p


@pytest.fixture
def no_can_config(tmp_path, monkeypatch):
    """No python-can configuration around: clean environment, HOME and cwd."""
    for k in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.chdir(tmp_path)


def test_bus_table_is_optional_with_python_can_environment(tmp_path, no_can_config, monkeypatch):
    cfg_file = _without_bus(tmp_path)
    with pytest.raises(ConfigError, match="no CAN interface.*CAN_INTERFACE"):
        load_config(cfg_file)
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "hil_env")
    monkeypatch.setenv("CAN_BITRATE", "500000")
    cfg = load_config(cfg_file)
    assert cfg.bus == {"interface": "virtual", "channel": "hil_env", "bitrate": 500000}
    # the config file's own keys win over the environment, the CLI's over both
    cfg = load_config(CFG)
    assert cfg.bus["interface"] == "uds" and cfg.bus["channel"] == "mm-cosim-jr2-cia402"
    cfg = load_config(CFG, bus_override={"interface": "virtual", "channel": "x", "bitrate": None})
    assert cfg.bus == {"interface": "virtual", "channel": "x", "bitrate": 1000000}


def test_python_can_config_file_is_honoured(tmp_path, no_can_config):
    (tmp_path / "can.conf").write_text("[default]\ninterface = virtual\nchannel = from_file\n")
    cfg = load_config(_without_bus(tmp_path))
    assert cfg.bus["interface"] == "virtual" and cfg.bus["channel"] == "from_file"


def test_cli_bus_overrides_reach_the_bus(tmp_path, capsys):
    # an interface python-can does not have: the override was used, bad input exit 2
    rc = main(["run", "ssp/s3_resolved", "--ssv", "eight", "--stop-time", "0.05", "--hil", str(CFG),
               "--bus-interface", "no_such_iface", "--bus-channel", "c0", "-o", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert rc == 2 and "no_such_iface" in err and "Traceback" not in err
    p = main.__globals__["build_parser"]()
    for cmd in ("run", "emulate-drives"):
        opts = {s for a in p._mm_sub.choices[cmd]._actions for s in a.option_strings}
        assert {"--bus-interface", "--bus-channel", "--bus-bitrate"} <= opts
