"""Our FMU checks beyond FMPy's schema validation, each naming the variable.

:func:`check_fmu` reads only the modelDescription and the archive listing (no FMU code
runs). Problems are ``error`` (the FMU breaks a rule external tools rely on) or
``warning`` (quality: missing description, ...).
"""
from __future__ import annotations

import re
import zipfile
from dataclasses import dataclass
from pathlib import Path

_STRUCT = re.compile(r"^(?P<base>[A-Za-z_][\w.]*)\[(?P<i>\d+)\]$")


@dataclass(frozen=True)
class Problem:
    severity: str  # "error" | "warning"
    element: str  # variable name or model-level element
    message: str

    def __str__(self) -> str:
        return f"{self.severity}: {self.element}: {self.message}"


def check_fmu(path: str | Path) -> list[Problem]:
    """FMPy's validation plus ours; an empty list means clean."""
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    path = Path(path)
    probs: list[Problem] = []
    for msg in validate_fmu(str(path)):
        probs.append(Problem("error", "modelDescription", str(msg)))
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as e:  # unreadable XML: FMPy's messages say why
        probs.append(Problem("error", "modelDescription", f"cannot be read: {e}"))
        return probs
    if md.coSimulation is None:
        probs.append(Problem("error", "CoSimulation", "not a co-simulation FMU"))
    if not md.generationTool:
        probs.append(Problem("warning", "generationTool", "missing"))
    if md.defaultExperiment is None:
        probs.append(Problem("warning", "DefaultExperiment", "missing"))
    if md.variableNamingConvention != "structured":
        probs.append(Problem("warning", "variableNamingConvention", "not 'structured'"))
    units = {u.name for u in md.unitDefinitions}
    seen: dict[str, list[int]] = {}
    for v in md.modelVariables:
        if not v.description:
            probs.append(Problem("warning", v.name, "no description"))
        if v.type == "Real" and v.causality in ("input", "output", "parameter"):
            if not v.unit:
                probs.append(Problem("warning", v.name, "Real variable without unit"))
            elif v.unit not in units:
                probs.append(Problem("error", v.name, f"unit '{v.unit}' not in UnitDefinitions"))
        if v.causality == "parameter" and v.variability not in ("fixed", "tunable"):
            probs.append(Problem("error", v.name, f"parameter with variability '{v.variability}'"))
        if v.causality == "input" and v.start is None:
            probs.append(Problem("error", v.name, "input without start value"))
        m = _STRUCT.match(v.name)
        if m:
            seen.setdefault(m["base"], []).append(int(m["i"]))
    for base, idx in seen.items():
        if sorted(idx) != list(range(1, len(idx) + 1)):
            probs.append(Problem("warning", base, f"structured indices not 1..n: {sorted(idx)}"))
    outs = [v for v in md.modelVariables if v.causality == "output"]
    listed = {o.variable.name for o in md.outputs}
    for v in outs:
        if v.name not in listed:
            probs.append(Problem("error", v.name, "output missing from ModelStructure/Outputs"))
    init = {u.variable.name for u in md.initialUnknowns}
    for v in outs:
        if v.initial in (None, "calculated", "approx") and v.name not in init:
            probs.append(Problem("error", v.name, "output missing from ModelStructure/InitialUnknowns"))
    if md.coSimulation is not None:
        mid = md.coSimulation.modelIdentifier
        with zipfile.ZipFile(path) as z:
            names = set(z.namelist())
        platforms = [p for p in ("linux64", "win64", "darwin64")
                     if any(n.startswith(f"binaries/{p}/{mid}.") for n in names)]
        if not platforms:
            probs.append(Problem("error", "binaries", f"no binary for modelIdentifier '{mid}'"))
    return probs
