"""Build FMUs from the FMU sources in ``fmus/``, with an on-demand cache.

Registry
--------
Every file ``fmus/mmfmu_<block>.py`` is one exportable block named ``<block>``: it
holds exactly one :class:`~mm_cosim.fmi.slave.BlockSlave` subclass (its class name is the
FMU's modelIdentifier) and a module docstring whose first line is the block's
one-line description. The file name is the pythonfmu slave module name, so it is
unique per FMU kind (two different pythonfmu FMUs with the same module name cannot
live in one process). The registry is read without importing the modules.

Build
-----
The FMU bundles the slave script, ``mm_cosim``, ``plant_models`` (for plants) and a
``mm_params.json`` with ``--param`` start values in ``resources/``. Built FMUs are
cached under :func:`cache_dir` keyed by a sha256 of all sources, the parameters and the
pythonfmu version, so a changed source rebuilds and an unchanged one is reused.
"""
from __future__ import annotations

import ast
import hashlib
import json
import os
import shutil
import tempfile
import threading
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

from ..errors import BuildError, ConfigError

PKG_DIR = Path(__file__).resolve().parents[1]  # .../mm_cosim
PREFIX = "mmfmu_"
_lock = threading.Lock()


def fmus_dir() -> Path:
    import fmus  # the top-level package holding the FMU sources

    return Path(fmus.__file__).resolve().parent


def plant_models_dir() -> Path:
    import plant_models

    return Path(plant_models.__file__).resolve().parent


def cache_dir() -> Path:
    """``$MM_COSIM_CACHE`` or the user cache folder (platformdirs)."""
    env = os.environ.get("MM_COSIM_CACHE")
    if env:
        p = Path(env)
    else:
        from platformdirs import user_cache_dir

        p = Path(user_cache_dir("mm-cosim")) / "fmus"
    p.mkdir(parents=True, exist_ok=True)
    return p


@dataclass(frozen=True)
class BlockEntry:
    name: str
    source: Path
    class_name: str
    description: str


@lru_cache(maxsize=1)
def _registry_cached(folder: str) -> dict[str, BlockEntry]:
    reg: dict[str, BlockEntry] = {}
    for f in sorted(Path(folder).glob(f"{PREFIX}*.py")):
        tree = ast.parse(f.read_text(encoding="utf-8"), filename=str(f))
        doc = (ast.get_docstring(tree) or "").strip().split("\n")[0]
        classes = [n.name for n in tree.body if isinstance(n, ast.ClassDef)]
        if len(classes) != 1:
            raise BuildError(f"{f}: an FMU source must define exactly one class, found {classes}")
        name = f.stem[len(PREFIX):]
        reg[name] = BlockEntry(name, f, classes[0], doc)
    return reg


def registry() -> dict[str, BlockEntry]:
    """All exportable blocks by name."""
    return _registry_cached(str(fmus_dir()))


def entry(name: str) -> BlockEntry:
    reg = registry()
    if name not in reg:
        raise ConfigError(f"unknown block '{name}'; valid: {', '.join(sorted(reg))}", element=name)
    return reg[name]


def _tree_files(root: Path):
    for f in sorted(root.rglob("*")):
        if f.is_file() and "__pycache__" not in f.parts and f.suffix not in (".pyc", ".fmu"):
            yield f


@lru_cache(maxsize=None)
def _sources_digest() -> str:
    h = hashlib.sha256()
    for root in (PKG_DIR, fmus_dir(), plant_models_dir()):
        for f in _tree_files(root):
            h.update(str(f.relative_to(root)).encode())
            h.update(f.read_bytes())
    import pythonfmu

    h.update(pythonfmu.__version__.encode())
    return h.hexdigest()


def build_key(name: str, params: dict[str, Any] | None = None) -> str:
    h = hashlib.sha256(_sources_digest().encode())
    h.update(name.encode())
    h.update(json.dumps(params or {}, sort_keys=True, default=str).encode())
    return h.hexdigest()[:16]


def _check_params(e: BlockEntry, params: dict[str, Any]) -> dict[str, Any]:
    """Validate --param names/values against the block's declaration (imports the block)."""
    if not params:
        return {}
    import importlib

    mod = importlib.import_module(f"fmus.{e.source.stem}")
    block_cls = getattr(mod, e.class_name).block_class
    probe = block_cls()
    out = {}
    for k, v in params.items():
        probe.set_param(k, v)  # raises ConfigError naming the parameter
        base = k.split("[")[0]
        val = probe.p[base]
        out[base] = val.tolist() if hasattr(val, "tolist") else val
    return out


def build_fmu(name: str, out: str | os.PathLike | None = None, params: dict[str, Any] | None = None,
              *, use_cache: bool = True, portable: bool | None = None) -> Path:
    """Build block ``name`` to ``out`` (or the cache) and return the FMU path.

    ``portable``: patch the Linux binary so plain C hosts load it
    (:mod:`mm_cosim.export.portable`). ``None`` (the on-demand cache builds) patches when
    the tools are there and otherwise keeps the plain pythonfmu binary, which Python
    hosts load anyway; ``True`` (``mm-cosim export``) makes a missing tool an error.
    """
    e = entry(name)
    params = _check_params(e, params or {})
    key = build_key(name, {"params": params, "portable": portable is not False})
    cached = cache_dir() / f"{name}-{key}.fmu"
    with _lock:
        if not (use_cache and cached.is_file()):
            _build_into(e, params, cached, portable)
    if out is None:
        return cached
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(cached, out)
    return out


def _build_into(e: BlockEntry, params: dict[str, Any], dest: Path, portable: bool | None) -> None:
    """Build in a fresh interpreter: pythonfmu's builder imports the slave module by name
    and leaves its folder on sys.path, which collides with FMUs of the same kind already
    loaded in this process (a stale module, and crashes once FMPy has unloaded their
    binaries). A subprocess keeps the caller's process clean."""
    import subprocess
    import sys

    job = json.dumps({"source": str(e.source), "class_name": e.class_name, "name": e.name,
                      "params": params, "dest": str(dest), "portable": portable})
    r = subprocess.run([sys.executable, "-m", "mm_cosim.fmi.build", job], capture_output=True, text=True)
    if r.returncode:
        tail = "\n".join((r.stderr or r.stdout).strip().splitlines()[-6:])
        raise BuildError(f"building block '{e.name}' from {e.source} failed:\n{tail}")


def _build_here(e: BlockEntry, params: dict[str, Any], dest: Path, portable: bool | None) -> None:
    from pythonfmu.builder import FmuBuilder

    from ..export.portable import SITE_PREAMBLE

    with tempfile.TemporaryDirectory(prefix="mm_build_") as td:
        td = Path(td)
        stage = td / "stage"
        stage.mkdir()
        script = stage / e.source.name
        script.write_text(SITE_PREAMBLE + e.source.read_text(encoding="utf-8"), encoding="utf-8")
        proj = td / "proj"
        proj.mkdir()
        ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.fmu")
        shutil.copytree(PKG_DIR, proj / "mm_cosim", ignore=ignore)
        shutil.copytree(plant_models_dir(), proj / "plant_models", ignore=ignore)
        # fmus package too, so that slave scripts can share helpers under fmus/
        shutil.copytree(fmus_dir(), proj / "fmus", ignore=ignore)
        (proj / "mm_params.json").write_text(json.dumps(params, indent=1))
        files = [proj / "mm_cosim", proj / "plant_models", proj / "fmus", proj / "mm_params.json"]
        tmp_out = td / f"{e.class_name}.fmu"
        FmuBuilder.build_FMU(script, dest=tmp_out, project_files=files,
                             canGetAndSetFMUstate=True, canSerializeFMUstate=True)
        if portable is not False:
            from ..export.portable import make_portable

            try:
                make_portable(tmp_out, cache_dir())
            except BuildError:
                if portable:
                    raise
        tmp_dest = dest.with_suffix(f".tmp{os.getpid()}")
        shutil.copyfile(tmp_out, tmp_dest)
        os.replace(tmp_dest, dest)  # atomic: parallel builders never see half a file


def _main(argv: list[str]) -> int:
    import sys
    import traceback

    job = json.loads(argv[0])
    e = BlockEntry(job["name"], Path(job["source"]), job["class_name"], "")
    try:
        _build_here(e, job["params"], Path(job["dest"]), job["portable"])
    except Exception as ex:  # reported by the parent as BuildError
        traceback.print_exc()
        print(f"{type(ex).__name__}: {ex}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(_main(sys.argv[1:]))
