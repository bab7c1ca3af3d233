"""The hostile-input corpus of issue 14: every case is refused before any step with exit
code 2 and a message naming the file, the element and the value; nothing is written
outside --out and no temp folder is left. Each case runs the real CLI (in process) on a
copy of the demo SSP or on the C test FMU."""
from __future__ import annotations

import os
import shutil
import tempfile
import zipfile
from pathlib import Path

import pytest

from mm_cosim.cli.main import main
from mm_cosim.cosim.testfmu import MODEL_DESCRIPTION, build_c_test_fmu

DEMO = Path(__file__).resolve().parent.parent / "ssp" / "demo_pid"


@pytest.fixture(scope="module")
def cfmu(tmp_path_factory):
    return build_c_test_fmu(tmp_path_factory.mktemp("ctest"))


@pytest.fixture(scope="module", autouse=True)
def _built():
    """Build the demo's pythonfmu FMUs once, outside the cases' private TMPDIR."""
    from mm_cosim.cosim import load

    load(DEMO).factory.close()


class Case:
    def __init__(self, tmp: Path, monkeypatch, capsys):
        self.tmp, self.capsys = tmp, capsys
        self.tmpdir = tmp / "tmpdir"
        self.tmpdir.mkdir()
        self.cwd = tmp / "cwd"
        self.cwd.mkdir()
        self.out = self.cwd / "out"
        monkeypatch.setattr(tempfile, "tempdir", str(self.tmpdir))
        monkeypatch.setenv("TMPDIR", str(self.tmpdir))
        monkeypatch.chdir(self.cwd)
        self.demo = tmp / "demo"
        shutil.copytree(DEMO, self.demo)

    def edit(self, old: str, new: str, name="SystemStructure.ssd") -> Path:
        f = self.demo / name
        text = f.read_text()
        assert old in text, old
        f.write_text(text.replace(old, new, 1))
        return f

    def refused(self, *argv: str, names: tuple[str, ...], ssp: Path | None = None) -> str:
        """Run the CLI; assert exit 2, every name in the message, nothing left behind."""
        ssp = ssp or self.demo
        before = sorted(p.relative_to(ssp) for p in ssp.rglob("*")) if ssp.is_dir() else None
        self.capsys.readouterr()
        rc = main(list(argv))
        err = self.capsys.readouterr().err
        assert rc == 2, err
        assert "Traceback" not in err and "internal error" not in err, err
        for n in names:
            assert n in err, f"{n!r} not in {err!r}"
        assert sorted(os.listdir(self.tmpdir)) == [], "temp folder left"
        assert sorted(os.listdir(self.cwd)) in ([], ["out"]), "written outside --out"
        if self.out.exists():
            assert not (self.out / "timeseries.parquet").exists()
        if before is not None:
            assert sorted(p.relative_to(ssp) for p in ssp.rglob("*")) == before
        return err

    def run(self, *extra: str, names: tuple[str, ...], ssp: Path | None = None) -> str:
        return self.refused("run", str(ssp or self.demo), "--out", str(self.out), *extra, names=names, ssp=ssp)

    def validate(self, path: Path, names: tuple[str, ...], ssp: Path | None = None) -> str:
        return self.refused("validate", str(path), names=names, ssp=ssp)


@pytest.fixture
def case(tmp_path, monkeypatch, capsys):
    return Case(tmp_path, monkeypatch, capsys)


def test_connector_unit_differs_from_the_fmu_port(case):
    f = case.edit('<ssd:Connector name="F" kind="input"><ssc:Real unit="N"/>',
                  '<ssd:Connector name="F" kind="input"><ssc:Real unit="m"/>')
    names = (str(f), "plant.F", "[m]", "[N]")
    case.validate(case.demo, names)
    case.run(names=names)


def test_unknown_unit_name(case):
    f = case.edit('<ssd:Connector name="v" kind="output"><ssc:Real unit="m/s"/>',
                  '<ssd:Connector name="v" kind="output"><ssc:Real unit="furlong/fortnight"/>')
    names = (str(f), "plant.v", "furlong")
    case.validate(case.demo, names)
    case.run(names=names)


def test_duplicate_connector_names(case):
    f = case.edit('<ssd:Connector name="v" kind="output">', '<ssd:Connector name="x" kind="output">')
    case.run(names=(str(f), "plant.x", "duplicate connector"))


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "1e400"])
def test_non_finite_param(case, value):
    case.run("--param", f"pid.kp={value}", names=("--param", "pid.kp", repr(value)))


@pytest.mark.parametrize("value", ["nan", "inf", "1e400"])
def test_non_finite_ssv_value(case, value):
    f = case.edit('<ssv:Real value="15.0"/>', f'<ssv:Real value="{value}"/>', name="soft.ssv")
    case.run("--ssv", "soft", names=(str(f), "pid.kp", repr(value)))


@pytest.mark.parametrize("value", ["nan", "inf", "1e400"])
def test_non_finite_inline_binding(case, value):
    f = case.edit('<ssv:Real value="0.5"/>', f'<ssv:Real value="{value}"/>')
    case.run(names=(str(f), "t_step", repr(value)))


@pytest.mark.parametrize("attr", ["factor", "offset"])
@pytest.mark.parametrize("value", ["nan", "inf", "1e400"])
def test_non_finite_linear_transformation(case, attr, value):
    other = "offset" if attr == "factor" else "factor"
    f = case.edit('endElement="pid" endConnector="r"/>',
                  f'endElement="pid" endConnector="r"><ssc:LinearTransformation {attr}="{value}" {other}="1"/>'
                  f'</ssd:Connection>')
    case.run(names=(str(f), "LinearTransformation", f"{attr}={value!r}"))


def test_infinite_stop_time(case):
    case.run("--stop-time", "inf", names=(str(case.demo / "SystemStructure.ssd"), "stopTime", "inf"))


@pytest.mark.parametrize("step", ["1e-12", "5e-324"])
def test_step_too_small(case, step):
    case.run("--step", step, names=("step", step, "MM_COSIM_MAX_STEPS"))


def _zeros_zip(path: Path, members: dict, zeros: int, zero_name: str) -> Path:
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for k, v in members.items():
            if isinstance(v, Path):
                zf.write(v, k)
            else:
                zf.writestr(k, v)
        with zf.open(zero_name, "w", force_zip64=True) as w:
            block = bytes(1 << 20)
            for _ in range(zeros >> 20):
                w.write(block)
    return path


def test_ssp_zip_bomb(case, monkeypatch):
    monkeypatch.setenv("MM_COSIM_MAX_EXTRACT_BYTES", str(8 << 20))  # configurable; default 1 GiB
    bomb = _zeros_zip(case.tmp / "bomb.ssp", {"SystemStructure.ssd": (DEMO / "SystemStructure.ssd").read_text()},
                      32 << 20, "resources/zeros.bin")
    assert bomb.stat().st_size < (1 << 20)
    case.run(ssp=bomb, names=(str(bomb), "MM_COSIM_MAX_EXTRACT_BYTES", str(8 << 20)))


def test_fmu_zip_bomb(case, monkeypatch, cfmu):
    from mm_cosim.cosim.testfmu import ring_ssp

    monkeypatch.setenv("MM_COSIM_MAX_EXTRACT_BYTES", str(8 << 20))
    zf = zipfile.ZipFile(cfmu)
    bomb = _zeros_zip(case.tmp / "CTest.fmu", {"modelDescription.xml": MODEL_DESCRIPTION,
                                                 "binaries/linux64/CTest.so": zf.read("binaries/linux64/CTest.so")},
                      32 << 20, "resources/zeros.bin")
    d = ring_ssp(case.tmp / "ring", bomb, n=2, stop_time=0.1, step=0.01)
    case.run(ssp=d, names=("CTest.fmu", "resources/zeros.bin", "MM_COSIM_MAX_EXTRACT_BYTES"))


def test_archive_member_count_limit(case, monkeypatch):
    monkeypatch.setenv("MM_COSIM_MAX_MEMBERS", "50")
    p = case.tmp / "many.ssp"
    with zipfile.ZipFile(p, "w") as zf:
        zf.writestr("SystemStructure.ssd", (DEMO / "SystemStructure.ssd").read_text())
        for i in range(60):
            zf.writestr(f"resources/f{i}.txt", "x")
    case.run(ssp=p, names=(str(p), "61 members", "MM_COSIM_MAX_MEMBERS"))


def test_ssv_symlinked_to_a_huge_file_outside(case):
    big = case.tmp / "huge.bin"
    with open(big, "wb") as f:  # sparse: 3 GiB, no disk used; reading it whole would take long
        f.truncate(3 << 30)
    (case.demo / "soft.ssv").unlink()
    (case.demo / "soft.ssv").symlink_to(big)
    case.run("--ssv", "soft", names=("soft.ssv", "symlink", str(big), "outside the SSP"))


def test_validate_non_zip_fmu(case):
    f = case.tmp / "notzip.fmu"
    f.write_text("this is not an FMU")
    case.validate(f, names=(str(f), "not a zip archive"))


def test_fmu_without_fmi_version(case, cfmu):
    from mm_cosim.cosim.testfmu import ring_ssp

    f = case.tmp / "CTest.fmu"
    src = zipfile.ZipFile(cfmu)
    with zipfile.ZipFile(f, "w") as zf:
        zf.writestr("modelDescription.xml", MODEL_DESCRIPTION.replace('fmiVersion="2.0" ', ""))
        zf.writestr("binaries/linux64/CTest.so", src.read("binaries/linux64/CTest.so"))
    case.validate(f, names=(str(f), "fmiVersion"))
    d = ring_ssp(case.tmp / "ring", f, n=2, stop_time=0.1, step=0.01)
    case.run(ssp=d, names=("CTest.fmu", "fmiVersion"))


def test_connected_integer_and_boolean_inputs_are_not_reported(tmp_path, cfmu, capsys):
    """validate used to warn 'input ... is not connected' for routed Integer/Boolean inputs."""
    from mm_cosim.cli.cmd_validate import validate_ssp
    from mm_cosim.cosim.testfmu import ring_ssp

    d = ring_ssp(tmp_path / "ring", cfmu, n=3, stop_time=0.1, step=0.01)
    probs = validate_ssp(d)
    assert [m for s, m in probs if s == "error"] == []
    warnings = [m for s, m in probs if "not connected" in m]
    assert not [w for w in warnings if ".ui " in w or ".ub " in w or ".u " in w], warnings
    # an input really left open is still reported
    ssd = d / "SystemStructure.ssd"
    ssd.write_text(ssd.read_text().replace('<ssd:Connection startElement="a0" startConnector="yb" '
                                            'endElement="a1" endConnector="ub"/>', ""))
    warnings = [m for s, m in validate_ssp(d) if "not connected" in m]
    assert warnings == ["input a1.ub is not connected (uses its start value)"]
