"""Writes the high-fidelity copies ssp/*_hifi of the JR2 systems (S3 both laws, S4) and the
JR2-3R systems (S1 each law, S2 both laws).

    python ssp/hifi_generate.py          # rewrite them
    python ssp/hifi_generate.py --check  # exit 1 naming the copies that are out of step

Each copy is its reduced-plant system with the plant source `jr2_plant.fmu` replaced by
`jr2_plant_hifi.fmu` (`jr2_3r_plant.fmu` by `jr2_3r_plant_hifi.fmu`: the JR2 base on four
rolling-disc mecanum wheels; same ports and drive parameters), the system renamed and the
leading comment replaced; the parameter sets are copied unchanged. Edit the reduced system, then rerun this script: the two cannot drift
(tests/test_ssp_catalog.py runs --check).

S5's rolling-disc copy, ``ssp/s5_ftc/hifi`` (plant ``ftc_platform_plant_hifi``), is not written
here: like ``ssp/s5_ftc`` and ``ssp/s5_ftc/dynamic`` it comes from
``mm_cosim.faults.study.write_ssp`` (tests/test_ftc_ssp.py checks the committed files).
"""
from __future__ import annotations

import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent
SYSTEMS = {
    "s3_jplus": "S3 (thesis 4.2.3, 5.3), J+ operational-space control",
    "s3_resolved": "S3 (thesis 4.2.3, 5.3), resolved-motion control",
    "s4_double_loop": "S4 (thesis 4.2.4, 5.4), robust double loop",
    "s1_ctc": "S1 (thesis 4.2.1, 5.1), computed-torque control",
    "s1_lpid": "S1 (thesis 4.2.1, 5.1), linear PID computed torque",
    "s1_npid": "S1 (thesis 4.2.1, 5.1), nonlinear PID computed torque",
    "s1_npid_estimator": "S1 (thesis 4.2.1, 5.1), nonlinear PID with disturbance estimator",
    "s2_backstepping": "S2 (thesis 4.2.2, 5.2), conventional backstepping",
    "s2_adaptive_backstepping": "S2 (thesis 4.2.2, 5.2), adaptive backstepping",
}
#: reduced plant -> its rolling-disc copy
PLANTS = {"jr2_plant": "jr2_plant_hifi", "jr2_3r_plant": "jr2_3r_plant_hifi"}
COMMENT = """<!-- {what} on the high-fidelity plant: ssp/{src} with the JR2 base on four
     rolling-disc mecanum wheels ({hifi}: wheel slip, load transfer, pitch/roll; same ports
     and drive parameters as {plant}). Written by ssp/hifi_generate.py from ssp/{src}: edit that
     system and rerun the script. Parameter sets: those of ssp/{src}.
     The plant takes max(1, h / 1 ms) internal steps per communication step. FMUs are built on demand from fmus/. -->"""


def hifi_text(src: str, what: str) -> str:
    text = (ROOT / src / "SystemStructure.ssd").read_text()
    head, sep, rest = text.partition("<ssd:SystemStructureDescription")
    if not sep or "<!--" not in head:
        raise SystemExit(f"ssp/{src}/SystemStructure.ssd: no leading comment before the SystemStructureDescription")
    body = sep + rest
    found = [p for p in PLANTS if body.count(f'source="resources/{p}.fmu"')]
    if len(found) != 1 or body.count(f'source="resources/{found[0]}.fmu"') != 1:
        raise SystemExit(f"ssp/{src}/SystemStructure.ssd: expected exactly one plant component of {sorted(PLANTS)}")
    plant, hifi = found[0], PLANTS[found[0]]
    head = head[:head.index("<!--")] + COMMENT.format(what=what, src=src, plant=plant, hifi=hifi) + "\n"
    body = body.replace(f'source="resources/{plant}.fmu"', f'source="resources/{hifi}.fmu"')
    body = re.sub(rf'(<ssd:SystemStructureDescription[^>]*name="){src}"', rf'\g<1>{src}_hifi"', body, count=1)
    body = body.replace(f'<ssd:System name="{src}">', f'<ssd:System name="{src}_hifi">', 1)
    return head + body


def expected() -> dict[Path, str]:
    """Every file of every copy: path -> text."""
    out = {}
    for src, what in SYSTEMS.items():
        dst = ROOT / f"{src}_hifi"
        out[dst / "SystemStructure.ssd"] = hifi_text(src, what)
        for ssv in sorted((ROOT / src).glob("*.ssv")):
            out[dst / ssv.name] = ssv.read_text()
    return out


def stale() -> list[str]:
    """Files of the copies that differ from what this script writes, and extra .ssv files."""
    exp = expected()
    bad = [str(p.relative_to(ROOT.parent)) for p, t in exp.items() if not p.exists() or p.read_text() != t]
    for src in SYSTEMS:
        for p in (ROOT / f"{src}_hifi").glob("*.ssv"):
            if p not in exp:
                bad.append(str(p.relative_to(ROOT.parent)) + " (no such set in the reduced system)")
    return bad


def main(argv: list[str]) -> int:
    if argv[1:] == ["--check"]:
        bad = stale()
        for b in bad:
            print(f"out of step: {b}", file=sys.stderr)
        return 1 if bad else 0
    exp = expected()
    for p, t in exp.items():
        p.parent.mkdir(exist_ok=True)
        p.write_text(t)
    for src in SYSTEMS:
        for p in (ROOT / f"{src}_hifi").glob("*.ssv"):
            if p not in exp:
                p.unlink()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
