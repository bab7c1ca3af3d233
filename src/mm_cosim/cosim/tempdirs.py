"""Temporary folders of a run (extracted FMUs and SSPs), named after the owning pid.

``make(kind)`` creates ``$TMPDIR/mm_<kind>_<pid>_<random>``; the master removes them on
every exit path the process survives. A process killed with SIGKILL cannot, so
:func:`sweep_stale` (called when a run starts) removes the folders of pids that no
longer exist.
"""
from __future__ import annotations

import os
import re
import shutil
import tempfile
from pathlib import Path

from ..results import pid_alive

_NAME = re.compile(r"mm_(fmu|ssp)_(\d+)_")


def make(kind: str) -> Path:
    return Path(tempfile.mkdtemp(prefix=f"mm_{kind}_{os.getpid()}_"))


def sweep_stale() -> list[Path]:
    """Remove temp folders left by killed runs (their pid is gone); returns them."""
    gone = []
    try:
        entries = list(os.scandir(tempfile.gettempdir()))
    except OSError:
        return gone
    for e in entries:
        m = _NAME.match(e.name)
        if not m or int(m.group(2)) == os.getpid() or pid_alive(int(m.group(2))):
            continue
        try:
            if e.is_dir(follow_symlinks=False) and e.stat(follow_symlinks=False).st_uid == os.getuid():
                shutil.rmtree(e.path, ignore_errors=True)
                gone.append(Path(e.path))
        except OSError:
            pass
    return gone
