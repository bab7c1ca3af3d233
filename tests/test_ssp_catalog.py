"""Every shipped scenario: schema-valid SSD, loadable wiring, every parameter set parses
and names only variables that exist (nothing is simulated)."""
from __future__ import annotations

from pathlib import Path

import pytest

from mm_cosim.cli.cmd_validate import validate_ssp
from mm_cosim.cosim import load
from mm_cosim.cosim.ssp import load_ssp, load_ssv

ROOT = Path(__file__).resolve().parents[1] / "ssp"
SYSTEMS = sorted(p.parent for p in ROOT.rglob("SystemStructure.ssd"))


def test_catalog_is_complete():
    names = {str(p.relative_to(ROOT)) for p in SYSTEMS}
    for required in ("demo_pid", "s1_npid_estimator", "s1_npid", "s1_lpid", "s1_ctc",
                     "s2_backstepping", "s2_adaptive_backstepping", "s3_jplus", "s3_resolved",
                     "s4_double_loop", "s5_ftc", "s5_ftc/dynamic", "s5_ftc/hifi"):
        assert required in names


@pytest.mark.parametrize("folder", SYSTEMS, ids=lambda p: str(p.relative_to(ROOT)))
def test_system_validates_and_every_parameter_set_resolves(folder):
    errors = [m for sev, m in validate_ssp(folder) if sev == "error"]
    assert not errors, "\n".join(errors)
    ex = load(load_ssp(folder))
    variables = {u.name: set(u.participant.variables) for u in ex.units}
    for ssv in sorted(folder.glob("*.ssv")):
        ps = load_ssv(ssv)  # malformed XML raises ConfigError naming the file
        for p in ps.parameters:
            comp, _, var = p.name.partition(".")  # system-level sets: component.variable
            assert comp in variables, f"{ssv.name}: no component '{comp}' for {p.name}"
            assert var in variables[comp], f"{ssv.name}: {p.name} does not exist"


def test_hifi_copies_are_in_step_with_their_reduced_systems():
    """ssp/*_hifi are written by ssp/hifi_generate.py: the reduced system with the plant
    source jr2_plant_hifi.fmu (jr2_3r_plant_hifi.fmu for the JR2-3R systems), the same parameter sets."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("hifi_generate", ROOT / "hifi_generate.py")
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    assert gen.stale() == []
    for src in gen.SYSTEMS:
        text = (ROOT / f"{src}_hifi" / "SystemStructure.ssd").read_text()
        hifi = [p for p in gen.PLANTS.values() if f'source="resources/{p}.fmu"' in text]
        assert len(hifi) == 1, f"{src}_hifi: plant sources {hifi}"
        assert not any(f'source="resources/{p}.fmu"' in text for p in gen.PLANTS), f"{src}_hifi: a reduced plant left"
