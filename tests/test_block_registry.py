"""Blocks come from the entry-point group ``mm_cosim.blocks``: a package installed next to
mm_cosim adds a block that lists, exports, builds on demand and runs in an SSP like ours.

The example package is installed the way pip leaves it (the package on the path plus a
``.dist-info`` with ``entry_points.txt``) into a temporary folder on ``PYTHONPATH`` of a
fresh interpreter, so this test session's registry stays untouched.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

EXAMPLE = '''\
"""Example third-party blocks (not part of mm_cosim)."""
import numpy as np

from mm_cosim.blocks import Block, Param, Port


class Gain(Block):
    """y = k * u."""

    DESCRIPTION = "Example gain block from a third-party package"
    INPUTS = (Port("u", description="input"),)
    OUTPUTS = (Port("y", description="k * u"),)
    PARAMETERS = (Param("k", 3.0, "1", "gain"),)

    def initialize(self, t0):
        self.y["y"][0] = self.p["k"] * self.u["u"][0]

    def do_step(self, t, h):
        self.y["y"][0] = self.p["k"] * float(np.asarray(self.u["u"])[0])
'''


@pytest.fixture(scope="module")
def site_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("site")
    pkg = d / "mmx_example"
    pkg.mkdir()
    (pkg / "__init__.py").write_text('"""mm_cosim example add-on."""\n')
    (pkg / "blocks.py").write_text(EXAMPLE)
    info = d / "mmx_example-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: mmx-example\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[mm_cosim.blocks]\nexample_gain = mmx_example.blocks:Gain\n")
    return d


def _py(site_dir: Path, code: str, tmp: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(site_dir), os.environ.get("PYTHONPATH", "")]),
               MM_COSIM_CACHE=str(tmp / "cache"))
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True,
                          env=env, cwd=tmp, timeout=600)


def test_third_party_block_lists_exports_and_runs_in_an_ssp(site_dir, tmp_path):
    r = _py(site_dir, """
        import json, sys, zipfile
        from mm_cosim.cli.main import main
        from mm_cosim.cli.cmd_export import list_blocks
        print(list_blocks(False, "json"))
        assert main(["export", "example_gain", "--param", "k=2.5", "-o", "gain.fmu"]) == 0
        names = zipfile.ZipFile("gain.fmu").namelist()
        assert "resources/mmx_example/blocks.py" in names, names
        assert "binaries/linux64/ExampleGain.so" in names
        from mm_cosim.cosim.writer import SsdWriter
        from mm_cosim.cosim import run_ssp
        w = SsdWriter("ex", stop_time=0.01, step=1e-3)
        w.component("ref", "resources/step_reference.fmu")
        w.component("gain", "resources/example_gain.fmu")  # absent: built on demand
        w.connect("ref.r", "gain.u")
        w.write("sys")
        res = run_ssp("sys", out="run")
        assert res.status == "complete", res.status
        print("Y", res.columns["gain.y"][-1])
        """, tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    listed = json.loads(r.stdout[:r.stdout.index("\nwrote ")])
    entry = next(b for b in listed if b["name"] == "example_gain")
    assert entry["description"] == "Example gain block from a third-party package" and not entry["test"]
    assert float(r.stdout.split("Y ")[-1]) == pytest.approx(3.0)  # default k = 3, step r = 1


def test_test_doubles_listed_only_with_all(capsys):
    from mm_cosim.cli.main import main

    assert main(["export", "--list"]) == 0
    plain = capsys.readouterr().out
    assert "pid_controller" in plain and "ring_block" not in plain and not plain.lstrip().startswith(("[", "{"))
    assert main(["export", "--list", "--all", "--format", "json"]) == 0
    every = {b["name"]: b for b in json.loads(capsys.readouterr().out)}
    assert every["ring_block"]["test"] and not every["pid_controller"]["test"]
    assert {"faulty", "first_order", "ring_block", "wide_block"} == {n for n, b in every.items() if b["test"]}
