"""Figures: units from the results, vectors expand, colour by run / style by channel,
compact legends, a warning when something is capped."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import pytest  # noqa: E402

from mm_cosim.cli.main import main  # noqa: E402
from mm_cosim.cosim import run_ssp  # noqa: E402
from mm_cosim.errors import ConfigError  # noqa: E402
from mm_cosim.plotting import FIGURE_KINDS, expand_variables  # noqa: E402
from mm_cosim.results import read_results  # noqa: E402


@pytest.fixture(scope="module")
def s3_runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("plots")
    for name, lam in (("a", 3.0), ("b", 6.0)):
        r = run_ssp("ssp/s3_resolved", ssv="eight", stop_time=0.3, params={"ctrl.lam": lam}, out=d / name)
        assert r.status == "complete"
    return d


def test_vector_expands_and_units_label_the_panels(s3_runs):
    runs = [read_results(s3_runs / "a"), read_results(s3_runs / "b")]
    cols = list(runs[0].columns)
    assert expand_variables(["plant.ee_pose"], cols) == [f"plant.ee_pose[{i}]" for i in range(1, 7)]
    with pytest.raises(ConfigError, match="did you mean plant.ee_pose"):
        expand_variables(["plant.ee_pos"], cols)
    fig = FIGURE_KINDS["timeseries"](runs, ["a", "b"], ["plant.ee_pose"])
    labels = [ax.get_ylabel() for ax in fig.axes if ax.get_ylabel()]
    # the pose is m for x, y, z and rad for roll, pitch, yaw: two panels with their units
    assert labels == ["plant.ee_pose [m]", "plant.ee_pose [rad]"]
    ax = fig.axes[0]
    lines = ax.get_lines()
    assert len(lines) == 6  # 2 runs x 3 channels
    # colour by run, style by channel
    assert {ln.get_color() for ln in lines[:3]} == {"C0"} and {ln.get_color() for ln in lines[3:]} == {"C1"}
    assert len({ln.get_linestyle() for ln in lines[:3]}) == 3
    # compact legends: the runs once for the figure (2 entries), channels per panel (3),
    # not 6 "run: variable" entries
    assert [len(lg.get_texts()) for lg in fig.legends] == [2]
    assert len(ax.get_legend().get_texts()) == 3


def test_capped_figures_warn(s3_runs, tmp_path, capsys):
    runs = [read_results(s3_runs / "a")]
    with pytest.warns(UserWarning, match="not shown"):
        FIGURE_KINDS["timeseries"](runs, ["a"], None)  # every output: more signals than panels
    png = tmp_path / "all.png"
    assert main(["plot", str(s3_runs / "a"), "-o", str(png)]) == 0
    assert "warning: not shown" in capsys.readouterr().err
    assert main(["plot", str(s3_runs / "a"), str(s3_runs / "b"), "-o", str(png), "--var", "plant.ee_pose",
                 "--var", "ctrl.wheel_cmd"]) == 0
    assert png.stat().st_size > 10_000 and "warning" not in capsys.readouterr().err


def test_an_unknown_kind_names_the_valid_ones_and_the_cli_starts_without_numpy(s3_runs, tmp_path, capsys):
    """``--kind`` is checked against the registry at run time (exit 2, the valid kinds named),
    so registering the ``plot`` command imports no plotting: ``mm-cosim --help`` loads no
    numpy (every command, and ``sweep``'s early fork server, starts ~0.15 s sooner)."""
    import subprocess
    import sys

    assert main(["plot", str(s3_runs / "a"), "--kind", "nope", "-o", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert "unknown figure kind 'nope'" in err and all(k in err for k in FIGURE_KINDS)
    probe = ("import sys\nfrom mm_cosim.cli.main import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
             "print('NUMPY', 'numpy' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout
    assert "NUMPY False" in out, out[-500:]
