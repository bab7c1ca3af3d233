"""``mm-cosim pack --ssv NAME`` writes an SSP that libcosim and FMPy run as our master does.

Each packed scenario runs over its FULL stop time in libcosim (fixed-step Jacobi like ours:
agreement to 1e-9) and in FMPy ``simulate_ssp``; the reference is our master on the
ORIGINAL folder with the same ``--ssv``, so agreement also shows that the packed file
carries the parameter set (FMPy sets no parameters at all: the FMU start values do it).
FMPy starts every connector at 0.0 instead of the outputs after initialisation; that one
behaviour is replaced here (docs/export.md says so), nothing else.
"""
from __future__ import annotations

import zipfile

import numpy as np
import pytest

from mm_cosim.cli.main import main
from mm_cosim.cosim import run_ssp

pytestmark = pytest.mark.slow

CASES = {  # ssp folder, set, component, compared outputs
    "s3": ("ssp/s3_resolved", "eight", "plant", [f"ee_pose[{i}]" for i in range(1, 7)]),
    "s5": ("ssp/s5_ftc", "onefault_wpi_a1", "plant", [f"eta[{i}]" for i in range(1, 4)]),
}


@pytest.fixture(scope="module")
def packed(tmp_path_factory):
    out = {}
    d = tmp_path_factory.mktemp("packed")
    for key, (ssp, ssv, _c, _v) in CASES.items():
        f = d / f"{key}.ssp"
        assert main(["pack", ssp, "--ssv", ssv, "-o", str(f)]) == 0
        out[key] = f
    return out


@pytest.fixture(scope="module")
def reference():
    """Our master on the original folders (full stop time, the SSD's step)."""
    out = {}
    for key, (ssp, ssv, _c, _v) in CASES.items():
        r = run_ssp(ssp, ssv=ssv)
        assert r.status == "complete"
        out[key] = r
    return out


def test_packed_ssd_is_self_contained(packed):
    with zipfile.ZipFile(packed["s3"]) as zf:
        ssd = zf.read("SystemStructure.ssd").decode()
        names = zf.namelist()
    from lxml import etree

    root = etree.fromstring(ssd.encode())
    ns = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
          "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
          "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues"}
    system = root.find("ssd:System", ns)
    # no system-level binding left; the set's values are inline in the component
    assert system.find("ssd:ParameterBindings", ns) is None
    traj = system.find("ssd:Elements/ssd:Component[@name='traj']", ns)
    vals = {p.get("name"): p[0] for p in traj.iterfind(".//ssv:Parameter", ns)}
    assert vals["duration"].get("value") == "24.0" and vals["size[1]"].get("value") == "0.8"
    assert vals["shape"].tag.endswith("Integer") and vals["shape"].get("value") == "1"  # eight
    # no ssv:String in S3: every scenario parameter is Real/Integer/Boolean
    assert "ssv:String" not in ssd
    # OMSimulator's fixed-step master is the root system's first annotation
    first = system.find("ssd:Annotations", ns)[0]
    assert first.get("type") == "org.openmodelica" and "oms:FixedStepMaster" in etree.tostring(first).decode()
    assert 'stepSize="0.01"' in etree.tostring(first).decode()
    assert "resources/traj.fmu" in names and traj.get("source") == "resources/traj.fmu"
    # the FMU itself starts with the set's values (for tools that apply no bindings)
    with zipfile.ZipFile(packed["s3"]) as zf, zf.open("resources/traj.fmu") as f:
        import io

        with zipfile.ZipFile(io.BytesIO(f.read())) as fmu:
            md = etree.fromstring(fmu.read("modelDescription.xml"))
    starts = {sv.get("name"): sv[0].get("start") for sv in md.iter("ScalarVariable")}
    assert float(starts["duration"]) == 24.0 and starts["shape"] == "1"


def _libcosim(ssp_file, component, variables, n):
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.ERROR)
    # no step_size: the packed DefaultExperiment's osp:FixedStepAlgorithm gives it
    ex = CosimExecution.from_ssp_file(ssp_path=str(ssp_file))
    idx = ex.slave_index_from_instance_name(component)
    vrs = {v.name.decode(): v.reference for v in ex.slave_variables(idx)}
    obs = CosimObserver.create_time_series(buffer_size=n + 10)
    ex.add_observer(obs)
    for var in variables:
        obs.start_time_series(idx, value_reference=vrs[var], variable_type=CosimVariableType.REAL)
    return ex, obs, idx, vrs


@pytest.mark.parametrize("key", list(CASES))
def test_packed_runs_in_libcosim_like_our_master_full_time(packed, reference, key):
    pytest.importorskip("libcosimpy")
    _ssp, _ssv, comp, variables = CASES[key]
    ours = reference[key]
    h, n = ours.manifest["step"], ours.manifest["n_steps"]
    ex, obs, idx, vrs = _libcosim(packed[key], comp, variables, n)
    assert ex.simulate_until(target_time=round(n * h * 1e9))
    for var in variables:
        _steps, _t, vals = obs.time_series_real_samples(idx, vrs[var], from_step=1, sample_count=n)
        vals = np.asarray(vals)
        assert len(vals) == n  # the whole run, not its first second
        x = ours.columns[f"{comp}.{var}"][1:n + 1]  # sample k is taken after step k
        np.testing.assert_allclose(vals, x, rtol=0, atol=1e-9, err_msg=f"{key} {comp}.{var}")
    # the runs really moved (and in S5 the fault really hit: the set is applied)
    assert np.ptp(ours.columns[f"{comp}.{variables[0]}"]) > 0.05


def _fmpy_connectors_start_at_outputs(monkeypatch):
    """Replace ONLY FMPy's start-at-0 connector values by the outputs after initialisation."""
    import fmpy.ssp.simulation as S

    captured = []
    orig_connections, orig_instantiate = S.get_connections, S.instantiate_fmu

    def get_connections(system):
        cs = orig_connections(system)
        captured[:] = cs
        return cs

    def instantiate_fmu(component, *a, **kw):
        orig_instantiate(component, *a, **kw)
        for c in component.connectors:
            if c.kind == "output":
                c.value = S.get_value(component, c.name)
        for a_, b_ in captured:
            b_.value = a_.value

    monkeypatch.setattr(S, "get_connections", get_connections)
    monkeypatch.setattr(S, "instantiate_fmu", instantiate_fmu)


@pytest.mark.parametrize("key", list(CASES))
def test_packed_runs_in_fmpy_simulate_ssp_with_the_set(packed, reference, key, monkeypatch):
    from fmpy.ssp.simulation import simulate_ssp

    _fmpy_connectors_start_at_outputs(monkeypatch)
    _ssp, _ssv, comp, variables = CASES[key]
    ours = reference[key]
    h, t_stop, n = ours.manifest["step"], ours.manifest["stop_time"], ours.manifest["n_steps"]
    res = simulate_ssp(str(packed[key]), stop_time=t_stop, step_size=h)  # no parameter_set given
    # FMPy's row k holds the values after the step from its time k*h (it labels rows with
    # the start of their step, and advances time by time += h)
    assert len(res) >= n
    for var in variables:
        got = np.asarray(res[f"{comp}.{var}"][:n])
        x = ours.columns[f"{comp}.{var}"][1:n + 1]
        np.testing.assert_allclose(got, x, rtol=0, atol=1e-9, err_msg=f"{key} {comp}.{var}")
