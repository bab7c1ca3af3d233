"""Make a pythonfmu FMU's Linux binary load in plain C FMI hosts (no LD_PRELOAD).

pythonfmu's ``binaries/linux64/<id>.so`` is not linked against libpython, so a C host
fails with ``undefined symbol: _Py_NoneStruct``. We (1) add libpython as a NEEDED
library, (2) add a tiny shim (``pyshim.c``, NEEDED too) whose constructor re-opens
libpython with ``RTLD_GLOBAL`` so extension modules resolve their symbols, and sets
``PYTHONHOME`` to the build's Python home when the host sets none, and (3) set the
rpath to ``$ORIGIN`` and the Python library folder. The slave script also gets a
preamble that adds the build environment's site-packages (``resources/mm_sitepaths.txt``)
when numpy is not importable (a C host's embedded Python).

The target therefore needs the same CPython (major.minor) installed at the same place,
with numpy (and exudyn for plants) — or ``PYTHONHOME``/``MM_COSIM_SITE`` pointing to an
equivalent install. Windows binaries are left as pythonfmu builds them.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import site
import subprocess
import sys
import sysconfig
import tempfile
import zipfile
from pathlib import Path

from ..errors import BuildError

SHIM_NAME = "libmm_pyshim.so"
SITE_RESOURCE = "mm_sitepaths.txt"

SITE_PREAMBLE = '''\
# --- mm_cosim: in a non-Python FMI host, make the build's site-packages importable ---
import os as _mm_os, sys as _mm_sys
try:
    import numpy as _mm_np  # noqa: F401
except ImportError:
    import site as _mm_site
    _mm_f = _mm_os.path.join(_mm_os.path.dirname(_mm_os.path.abspath(__file__)), "mm_sitepaths.txt")
    _mm_paths = _mm_os.environ.get("MM_COSIM_SITE", "").split(_mm_os.pathsep)
    if _mm_os.path.isfile(_mm_f):
        _mm_paths += open(_mm_f, encoding="utf-8").read().splitlines()
    for _mm_p in _mm_paths:
        if _mm_p and _mm_os.path.isdir(_mm_p) and _mm_p not in _mm_sys.path:
            _mm_site.addsitedir(_mm_p)
# pythonfmu 0.7's binary releases one reference to this module's __dict__ per
# instantiation that it never took (see mm_cosim.fmi.slave.BlockSlave.__init__, which
# gives one back per instance); these spares cover the moment in between.
_mm_dict_guard = [globals(), globals()]
# --- end mm_cosim preamble ---
'''


def python_library() -> tuple[Path, str]:
    """(folder, soname) of the running interpreter's shared libpython."""
    if not sysconfig.get_config_var("Py_ENABLE_SHARED"):
        raise BuildError("this Python is built without a shared libpython (Py_ENABLE_SHARED=0): "
                         "a C host cannot load a pythonfmu FMU made with it; use a shared build "
                         "or --no-portable for Python hosts only")
    soname = sysconfig.get_config_var("INSTSONAME") or sysconfig.get_config_var("LDLIBRARY")
    candidates = [sysconfig.get_config_var("LIBDIR"), os.path.join(sys.base_prefix, "lib"),
                  sysconfig.get_config_var("LIBPL")]
    for folder in candidates:
        if folder and (Path(folder) / soname).exists():
            return Path(folder), soname
    raise BuildError(f"libpython {soname} not found in {candidates}")


def site_paths() -> list[str]:
    paths = list(site.getsitepackages()) + [site.getusersitepackages()]
    return [p for p in dict.fromkeys(paths) if os.path.isdir(p)]


def _tool(name: str) -> str:
    exe = shutil.which(name)
    if exe is None:
        cand = Path(sys.executable).parent / name
        if cand.exists():
            return str(cand)
        raise BuildError(f"'{name}' not found: install it (pip install patchelf / apt-get install gcc) "
                         "or export with --no-portable")
    return exe


def build_shim(cache: Path) -> Path:
    """Compile the shim for this interpreter once (cached by its inputs)."""
    folder, soname = python_library()
    src = Path(__file__).with_name("pyshim.c")
    home = sys.base_prefix
    key = hashlib.sha256(src.read_bytes() + f"{folder}/{soname}|{home}".encode()).hexdigest()[:12]
    out = cache / f"pyshim-{key}" / SHIM_NAME
    if out.exists():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(f".tmp{os.getpid()}")
    cmd = [_tool("gcc"), "-shared", "-fPIC", "-O2", "-o", str(tmp), str(src),
           f'-DMM_LIBPYTHON="{folder / soname}"', f'-DMM_PYHOME="{home}"', "-ldl"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode:
        raise BuildError(f"compiling the libpython shim failed: {r.stderr.strip()}")
    os.replace(tmp, out)
    return out


def make_portable(fmu: Path, cache: Path) -> None:
    """Patch ``fmu`` in place (Linux binary only)."""
    folder, soname = python_library()
    shim = build_shim(cache)
    patchelf = _tool("patchelf")
    with tempfile.TemporaryDirectory(prefix="mm_portable_") as td:
        td = Path(td)
        with zipfile.ZipFile(fmu) as z:
            names = z.namelist()
            z.extractall(td)
        so = [n for n in names if n.startswith("binaries/linux64/") and n.endswith(".so")]
        if not so:
            return
        lib = td / so[0]
        for args in (["--add-needed", soname, str(lib)], ["--add-needed", SHIM_NAME, str(lib)],
                     ["--set-rpath", f"$ORIGIN:{folder}", str(lib)]):
            r = subprocess.run([patchelf, *args], capture_output=True, text=True)
            if r.returncode:
                raise BuildError(f"patchelf {' '.join(args[:-1])} failed on {so[0]}: {r.stderr.strip()}")
        shutil.copyfile(shim, lib.parent / SHIM_NAME)
        (td / "resources" / SITE_RESOURCE).write_text("\n".join(site_paths()) + "\n")
        tmp = fmu.with_suffix(".patch.tmp")
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
            for f in sorted(td.rglob("*")):
                if f.is_file():
                    z.write(f, f.relative_to(td).as_posix())
        os.replace(tmp, fmu)
