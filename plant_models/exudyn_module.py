"""Which of Exudyn's two compiled modules the plants run on.

Exudyn ships ``exudynCPP`` (range-checked, any x86-64 CPU) and ``exudynCPPfast`` (no range
checks, AVX2). The reduced plants (:class:`plant_models.tree.TreeModel`) and the FTC platform
import Exudyn through :func:`import_exudyn`, which selects ``exudynCPPfast`` (the reduced JR2
plant's RK4 step: 255 k instead of 352 k instructions, docs/plants.md "Cost") unless

- Exudyn is already imported: the module is chosen once per process, by its first import;
- ``sys.exudynFast`` or ``EXUDYN_MODULE`` is set (Exudyn's own switches):
  ``EXUDYN_MODULE=default`` (any value but ``fast``) gives ``exudynCPP``;
- the CPU lacks AVX2 (Exudyn then loads ``exudynCPP`` itself).

Results differ from ``exudynCPP`` in the last bits (docs/plants.md: the shipped reduced-plant
and FTC scenarios' metrics within 5.4e-13 relative, except the S1 circle runs, whose metrics move
more than that under a 1e-15 m change of the initial position). The rolling-disc plant selects
it too: the module is one per process, and a plant that took "whatever is loaded" would give
results that depend on which plant its process built first (the rolling-disc plant's Newton
iterations amplify the last bits: its S4 metrics moved by up to 1.8 % with the module).
Everything in the project that imports Exudyn for a plant (plants, fork-server preloads:
:mod:`plant_models.exudyn_loaded`) goes through :func:`import_exudyn`.
What the fast module gives up are the size and index
checks of Exudyn's vectors: a vector of the wrong size corrupts memory instead of raising.
The plants pass Exudyn only vectors of their model's own sizes and check the sizes of what
comes from outside (FMU states) before passing it on.
"""
from __future__ import annotations

import contextlib
import io
import os
import sys

#: the line exudynCPPfast prints on stdout at import (kept off stdout: FMUs, ``--format json``)
_FAST_NOTE = "Imported exudyn fast version without range checks"


def import_exudyn():
    """The ``exudyn`` package, imported with ``exudynCPPfast`` unless told otherwise (above)."""
    mod = sys.modules.get("exudyn")
    if mod is not None:
        return mod
    if hasattr(sys, "exudynFast") or "EXUDYN_MODULE" in os.environ:
        import exudyn

        return exudyn
    buf = io.StringIO()
    sys.exudynFast = True
    try:
        with contextlib.redirect_stdout(buf):
            import exudyn
    finally:
        del sys.exudynFast
    rest = "".join(line for line in buf.getvalue().splitlines(True) if line.strip() != _FAST_NOTE)
    if rest:  # anything else Exudyn said (settings notes, a fast module it could not load)
        sys.stdout.write(rest)
    return exudyn


def module_name() -> str:
    """The compiled module in use (``exudynCPPfast`` / ``exudynCPP``), importing Exudyn if needed."""
    return getattr(import_exudyn(), "_compiledModuleName", "exudynCPP")

