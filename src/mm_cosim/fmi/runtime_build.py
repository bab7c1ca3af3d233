"""Compile the project's FMU runtime (``runtime/*.c``) and put it into an FMU.

An FMU gets, in ``binaries/linux64/``:

* ``<modelIdentifier>.so``: the loader (``loader.c``, no Python symbols): finds the
  Python recorded in ``resources/mm_runtime.txt`` (or attaches to the host's), loads it
  with ``RTLD_GLOBAL`` and forwards the FMI calls to
* ``libmmfmu_python.so`` (``pyrt.c``): the FMI 2.0 co-simulation functions on the
  Python C API, compiled against this interpreter's headers.

``resources/mm_runtime.txt`` records the build's Python: ``libpython`` (the shared
library), ``home`` (``sys.base_prefix``), ``prefix`` (``sys.prefix``, the venv),
``site`` (its site-packages, one line each), plus the slave ``module``/``class`` and the
``guid``. The runtime always uses them; ``MM_COSIM_LIBPYTHON``, ``MM_COSIM_PYTHONHOME``
and ``MM_COSIM_SITE`` (``os.pathsep``-separated) override them on a target where the
Python lives elsewhere. pythonfmu's own binaries are not shipped.

The compiler is ``$CC`` or ``gcc``. Both libraries are compiled once per source,
Python and compiler version and cached under the FMU cache folder.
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
from functools import lru_cache
from pathlib import Path
from xml.etree import ElementTree

from ..errors import BuildError

RUNTIME_DIR = Path(__file__).resolve().with_name("runtime")
RUNTIME_LIB = "libmmfmu_python.so"
RUNTIME_FILE = "mm_runtime.txt"
SOURCES = ("mmfmu.h", "loader.c", "pyrt.c")


def compiler() -> str:
    cc = os.environ.get("CC") or "gcc"
    exe = shutil.which(cc)
    if exe is None:
        raise BuildError(f"C compiler '{cc}' not found: FMUs carry a runtime compiled at build time "
                         "(install gcc, e.g. apt-get install gcc libc6-dev, or set CC)")
    return exe


@lru_cache(maxsize=1)
def toolchain_id() -> str:
    """Identifies what the compiled runtime and the recorded paths depend on."""
    try:
        cc = subprocess.run([compiler(), "--version"], capture_output=True, text=True).stdout.split("\n")[0]
    except BuildError:
        cc = "no-cc"
    srcs = b"".join((RUNTIME_DIR / f).read_bytes() for f in SOURCES)
    return "|".join([hashlib.sha256(srcs).hexdigest(), sys.version, sys.prefix, sys.base_prefix,
                     sysconfig.get_paths()["include"], cc, sys.platform])


def python_library() -> str:
    """Path of this interpreter's shared libpython, or "" for a static build (such FMUs
    run only in Python hosts)."""
    if not sysconfig.get_config_var("Py_ENABLE_SHARED"):
        return ""
    soname = sysconfig.get_config_var("INSTSONAME") or sysconfig.get_config_var("LDLIBRARY")
    for folder in (sysconfig.get_config_var("LIBDIR"), os.path.join(sys.base_prefix, "lib"),
                   sysconfig.get_config_var("LIBPL")):
        if folder and (Path(folder) / soname).exists():
            return str(Path(folder) / soname)
    return ""


def site_paths() -> list[str]:
    """The build's site-packages (venv first, then the base installation's)."""
    paths = list(site.getsitepackages())
    if site.ENABLE_USER_SITE:
        paths.append(site.getusersitepackages())
    return [p for p in dict.fromkeys(paths) if os.path.isdir(p)]


def _cc(args: list[str], what: str) -> None:
    r = subprocess.run([compiler(), *args], capture_output=True, text=True)
    if r.returncode:
        raise BuildError(f"compiling the FMU runtime ({what}) failed:\n{r.stderr.strip()}")


def compile_runtime(cache: Path) -> tuple[Path, Path]:
    """(loader, runtime) shared libraries for this Python, compiled once and cached."""
    if not sys.platform.startswith("linux"):
        raise BuildError(f"the FMU runtime is built for Linux only (this is {sys.platform}; "
                         "see docs/export.md for what win64/darwin64 need)")
    key = hashlib.sha256(toolchain_id().encode()).hexdigest()[:16]
    folder = cache / f"runtime-{key}"
    loader, rt = folder / "loader.so", folder / RUNTIME_LIB
    if loader.is_file() and rt.is_file():
        return loader, rt
    folder.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="mm_rt_", dir=folder) as td:
        tl, tr = Path(td) / "loader.so", Path(td) / RUNTIME_LIB
        common = ["-shared", "-fPIC", "-O2", "-fvisibility=hidden", "-fno-strict-aliasing", "-pthread"]
        _cc([*common, "-o", str(tl), str(RUNTIME_DIR / "loader.c"), "-ldl"], "loader.c")
        # libpython is not linked: its symbols come from the process (the host's Python,
        # or the libpython the loader opened with RTLD_GLOBAL)
        _cc([*common, f"-I{sysconfig.get_paths()['include']}", "-o", str(tr), str(RUNTIME_DIR / "pyrt.c")],
            "pyrt.c")
        os.replace(tr, rt)
        os.replace(tl, loader)
    return loader, rt


def runtime_config(module: str, class_name: str, guid: str) -> str:
    lines = ["# the Python this FMU was built with (mm_cosim FMU runtime; see docs/export.md)",
             f"libpython={python_library()}", f"home={sys.base_prefix}", f"prefix={sys.prefix}",
             f"python={sys.version.split()[0]}", f"module={module}", f"class={class_name}", f"guid={guid}"]
    lines += [f"site={p}" for p in site_paths()]
    return "\n".join(lines) + "\n"


def install_runtime(fmu: Path, cache: Path, *, module: str, class_name: str) -> None:
    """Replace pythonfmu's binaries in ``fmu`` by the project's runtime (in place)."""
    loader, rt = compile_runtime(cache)
    tmp = fmu.with_suffix(".rt.tmp")
    with zipfile.ZipFile(fmu) as zin, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zout:
        md = ElementTree.fromstring(zin.read("modelDescription.xml"))
        mid = md.find("CoSimulation").get("modelIdentifier")
        if mid != class_name:
            raise BuildError(f"modelIdentifier '{mid}' is not the FMU class '{class_name}'")
        for item in zin.infolist():
            if item.filename.startswith("binaries/") or item.filename == f"resources/{RUNTIME_FILE}":
                continue
            zout.writestr(item, zin.read(item.filename))
        zout.write(loader, f"binaries/linux64/{mid}.so")
        zout.write(rt, f"binaries/linux64/{RUNTIME_LIB}")
        zout.writestr(f"resources/{RUNTIME_FILE}", runtime_config(module, class_name, md.get("guid")))
    os.replace(tmp, fmu)
