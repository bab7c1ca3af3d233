"""Compile a C source held in a Python module into a cached shared library.

One builder for the compiled kernels (control laws ``kinematics/native.py``, the reduced
plant ``plant_models/kernel.py``, the master's stepping loop ``cosim/native.py``): the
library is compiled once per source, flags and compiler with ``$CC`` (default ``gcc``)
into ``<cache>/<subdir>/<name>_<key>.so``, ``<cache>`` being ``$MM_COSIM_CACHE`` or the
user cache folder. Builds write to a name unique to the process and thread and rename
into place, so concurrent builds (threads, sweep workers) never load a half-written file.
The FMU runtime (``fmi/runtime_build.py``) keeps its own build: it also records the Python.
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import threading
from pathlib import Path

from .errors import BuildError

#: IEEE-reproducible code: no fused multiply-add, no fast-math (kernels must match the
#: Python paths to round-off)
STRICT_FLAGS = ("-O2", "-ffp-contract=off", "-fno-fast-math")

_LOCK = threading.Lock()


def compiler() -> str | None:
    """The C compiler (``$CC`` or ``gcc``) found on ``PATH``, or None."""
    return shutil.which(os.environ.get("CC") or "gcc")


def cache_root() -> Path:
    """``$MM_COSIM_CACHE`` or the user cache folder of mm-cosim."""
    env = os.environ.get("MM_COSIM_CACHE")
    if env:
        return Path(env)
    from platformdirs import user_cache_dir

    return Path(user_cache_dir("mm-cosim"))


def shared_library(source: str, name: str, *, subdir: str = "native",
                   flags: tuple[str, ...] = STRICT_FLAGS, libs: tuple[str, ...] = ("-lm",)) -> Path:
    """Path of ``source`` compiled as a shared library (built on first use, then cached).

    Raises :class:`~mm_cosim.errors.BuildError` (no compiler, or the compiler failed).
    """
    cc = compiler()
    if cc is None:
        raise BuildError(f"no C compiler ('{os.environ.get('CC') or 'gcc'}') to build {name}")
    args = [*flags, "-shared", "-fPIC"]
    key = hashlib.sha256("\0".join([source, cc, *args, *libs]).encode()).hexdigest()[:16]
    folder = cache_root() / subdir
    so = folder / f"{name}_{key}.so"
    if so.is_file():
        return so
    with _LOCK:  # threads of one process: one build
        if so.is_file():
            return so
        folder.mkdir(parents=True, exist_ok=True)
        stem = folder / f".{name}_{key}.{os.getpid()}.{threading.get_ident()}"
        src, tmp = stem.with_suffix(".c"), stem.with_suffix(".so")
        try:
            src.write_text(source)
            r = subprocess.run([cc, *args, "-o", str(tmp), str(src), *libs], capture_output=True,
                               text=True, timeout=300)
            if r.returncode:
                raise BuildError(f"compiling {name} failed:\n{r.stderr.strip()}")
            os.replace(tmp, so)  # atomic: other processes see the whole file or none
        except (OSError, subprocess.SubprocessError) as e:
            raise BuildError(f"compiling {name} failed: {e}") from None
        finally:
            src.unlink(missing_ok=True)
            tmp.unlink(missing_ok=True)
    return so


def load(source: str, name: str, **kw) -> ctypes.CDLL:
    """:func:`shared_library` loaded with ctypes; raises BuildError when it cannot be."""
    path = shared_library(source, name, **kw)
    try:
        return ctypes.CDLL(str(path))
    except OSError as e:
        raise BuildError(f"loading {path} failed: {e}") from None


def load_optional(source: str, name: str, *, switch: str, signatures, **kw) -> ctypes.CDLL | None:
    """:func:`load` with the functions' ``(name, argtypes, restype)`` set, or None when the
    environment variable ``switch`` is ``"0"`` or the library cannot be built or loaded here
    (no C compiler): the caller's Python path serves then."""
    if os.environ.get(switch, "1") == "0":
        return None
    try:
        lib = load(source, name, **kw)
    except BuildError:
        return None
    for fname, args, res in signatures:
        f = getattr(lib, fname)
        f.argtypes, f.restype = args, res
    return lib
