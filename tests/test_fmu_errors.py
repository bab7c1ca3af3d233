"""A block's own error inside an FMU reaches the user (pythonfmu alone loses it)."""
from mm_cosim.cli.main import main


def test_bad_gain_inside_the_controller_fmu_is_reported_with_its_message(tmp_path, capsys):
    rc = main(["run", "ssp/s3_resolved", "--ssv", "eight", "--stop-time", "0.05",
               "--param", "ctrl.lam=-1", "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert rc == 1
    assert "unit 'ctrl'" in err and "Lambda must be > 0" in err and "-1" in err
    assert "Traceback" not in err
