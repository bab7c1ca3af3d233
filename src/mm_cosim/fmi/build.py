"""Build FMUs of registered blocks, with an on-demand cache.

Registry
--------
Blocks are registered by name under the entry-point group ``mm_cosim.blocks`` (test
doubles under ``mm_cosim.test_blocks``), like the drive protocols. The value is
``"module:Class"`` of either a :class:`~mm_cosim.blocks.Block` or a
:class:`~mm_cosim.fmi.slave.BlockSlave` subclass (its class name is the FMU's
modelIdentifier; for a plain Block it is the block name in CamelCase). Any installed
package can add blocks; they export, build on demand and run in an SSP like ours. The
registry is read without importing the blocks (their modules are parsed): the
description is the class's ``DESCRIPTION``, else the module docstring of a one-class
module, else the class docstring (first line).

Build
-----
The FMU's slave script ``mmfmu_<block>.py`` (unique per block, so FMUs of different
blocks never share a module name) subclasses the registered class. ``resources/``
bundles ``mm_cosim``, ``plant_models``, ``fmus`` and the registering package, a
``mm_params.json`` with ``--param`` start values and ``mm_runtime.txt`` (the build's
Python: libpython, home, prefix, site-packages; see :mod:`mm_cosim.fmi.runtime_build`).
pythonfmu writes the modelDescription and the layout; the binary is the project's
runtime (``mm_cosim/fmi/runtime/*.c``) compiled with the system C compiler.

Built FMUs are cached under :func:`cache_dir` keyed by a sha256 of all sources (the C
runtime included), the build's Python and compiler, the parameters and the pythonfmu
version, so a changed source rebuilds and an unchanged one is reused.
"""
from __future__ import annotations

import ast
import hashlib
import importlib
import json
import os
import re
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
GROUP = "mm_cosim.blocks"
TEST_GROUP = "mm_cosim.test_blocks"
_lock = threading.Lock()


def fmus_dir() -> Path:
    import fmus  # the top-level package holding the project's FMU classes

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


# -- registry ------------------------------------------------------------------------------
@dataclass(frozen=True)
class BlockEntry:
    """One registered block. ``target`` is ``"module:Class"``; ``source`` the module's
    file; ``class_name`` the FMU class (modelIdentifier); ``is_slave``: the target is a
    BlockSlave subclass (else a Block); ``test``: a test double."""

    name: str
    target: str
    source: Path
    class_name: str
    description: str
    is_slave: bool = True
    test: bool = False

    @property
    def module(self) -> str:
        return self.target.partition(":")[0]

    @property
    def attr(self) -> str:
        return self.target.partition(":")[2]

    def load(self) -> type:
        """The registered class (imports its module)."""
        try:
            return getattr(importlib.import_module(self.module), self.attr)
        except (ImportError, AttributeError) as e:
            raise ConfigError(f"block '{self.name}': cannot load {self.target}: {e}", element=self.name) from e

    def block_class(self) -> type:
        obj = self.load()
        return obj.block_class if self.is_slave else obj


def _camel(name: str) -> str:
    return "".join(p[:1].upper() + p[1:] for p in re.split(r"[_\W]+", name) if p)


def _describe(name: str, target: str, test: bool) -> BlockEntry:
    import importlib.util

    mod, _, attr = target.partition(":")
    if not mod or not attr:
        raise BuildError(f"entry point '{name}' = '{target}': expected 'module:Class'")
    try:
        spec = importlib.util.find_spec(mod)
    except (ImportError, ValueError) as e:
        raise BuildError(f"entry point '{name}': module '{mod}' not importable: {e}") from e
    if spec is None or not spec.origin or not spec.origin.endswith(".py"):
        raise BuildError(f"entry point '{name}': no Python source for module '{mod}'")
    src = Path(spec.origin)
    tree = ast.parse(src.read_text(encoding="utf-8"), filename=str(src))
    classes = [n for n in tree.body if isinstance(n, ast.ClassDef)]
    node = next((c for c in classes if c.name == attr), None)
    if node is None:
        raise BuildError(f"entry point '{name}': {src} defines no class '{attr}'")
    bases = {b.id if isinstance(b, ast.Name) else getattr(b, "attr", "") for b in node.bases}
    is_slave = any(b.endswith("BlockSlave") for b in bases) or any(
        isinstance(s, ast.Assign) and any(getattr(t, "id", "") == "block_class" for t in s.targets)
        for s in node.body)
    desc = ""
    for s in node.body:
        if isinstance(s, ast.Assign) and any(getattr(t, "id", "") == "DESCRIPTION" for t in s.targets) \
                and isinstance(s.value, ast.Constant) and isinstance(s.value.value, str):
            desc = s.value.value
    if not desc and len(classes) == 1:
        desc = ast.get_docstring(tree) or ""
    if not desc:
        desc = ast.get_docstring(node) or ""
    cls_name = attr if is_slave else _camel(name)
    return BlockEntry(name, target, src, cls_name, desc.strip().split("\n")[0], is_slave, test)


@lru_cache(maxsize=1)
def _registry_cached() -> dict[str, BlockEntry]:
    from importlib.metadata import entry_points

    reg: dict[str, BlockEntry] = {}
    for group, test in ((GROUP, False), (TEST_GROUP, True)):
        for ep in sorted(entry_points(group=group), key=lambda e: e.name):
            if ep.name in reg:
                if reg[ep.name].target != ep.value:
                    raise BuildError(f"block '{ep.name}' is registered twice: {reg[ep.name].target} "
                                     f"and {ep.value}")
                continue
            reg[ep.name] = _describe(ep.name, ep.value, test)
    return reg


def registry(include_tests: bool = True) -> dict[str, BlockEntry]:
    """Registered blocks by name (test doubles too unless ``include_tests=False``)."""
    reg = _registry_cached()
    return dict(reg) if include_tests else {k: v for k, v in reg.items() if not v.test}


def refresh_registry() -> None:
    """Re-read the entry points (after installing a package in this process)."""
    _registry_cached.cache_clear()
    importlib.invalidate_caches()


def entry(name: str) -> BlockEntry:
    reg = registry()
    if name not in reg:
        raise ConfigError(f"unknown block '{name}'; valid: {', '.join(sorted(reg))}", element=name)
    return reg[name]


# -- cache key -----------------------------------------------------------------------------
def _tree_files(root: Path):
    if root.is_file():
        yield root
        return
    for f in sorted(root.rglob("*")):
        if f.is_file() and "__pycache__" not in f.parts and f.suffix not in (".pyc", ".fmu"):
            yield f


def _bundled_roots(e: BlockEntry) -> list[Path]:
    roots = [PKG_DIR, fmus_dir(), plant_models_dir()]
    extra = _own_package(e)
    if extra is not None and extra not in roots:
        roots.append(extra)
    return roots


def _own_package(e: BlockEntry) -> Path | None:
    """The registering package's folder (or module file) when it is not one of ours."""
    top = e.module.split(".")[0]
    if top in ("mm_cosim", "fmus", "plant_models"):
        return None
    import importlib.util

    spec = importlib.util.find_spec(top)
    if spec is None or not spec.origin:
        raise BuildError(f"block '{e.name}': package '{top}' not found")
    origin = Path(spec.origin).resolve()
    return origin.parent if origin.name == "__init__.py" else origin


@lru_cache(maxsize=None)
def _digest(roots: tuple[Path, ...]) -> str:
    from . import runtime_build

    h = hashlib.sha256()
    for root in roots:
        for f in _tree_files(root):
            h.update(str(f.relative_to(root.parent)).encode())
            h.update(f.read_bytes())
    import pythonfmu

    h.update(pythonfmu.__version__.encode())
    h.update(runtime_build.toolchain_id().encode())  # the Python and the C compiler
    return h.hexdigest()


def build_key(name: str, params: dict[str, Any] | None = None) -> str:
    e = entry(name)
    h = hashlib.sha256(_digest(tuple(_bundled_roots(e))).encode())
    h.update(f"{name}|{e.target}".encode())
    h.update(json.dumps(params or {}, sort_keys=True, default=str).encode())
    return h.hexdigest()[:16]


def _check_params(e: BlockEntry, params: dict[str, Any]) -> dict[str, Any]:
    """Validate --param names/values against the block's declaration (imports the block)."""
    if not params:
        return {}
    probe = e.block_class()()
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

    Every FMU carries the project's runtime, which loads in Python and plain C hosts
    alike; ``portable`` is accepted for compatibility and has no effect.
    """
    del portable
    e = entry(name)
    params = _check_params(e, params or {})
    key = build_key(name, {"params": params})
    cached = cache_dir() / f"{name}-{key}.fmu"
    with _lock:
        if not (use_cache and cached.is_file()):
            _build_into(e, params, cached)
    if out is None:
        return cached
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(cached, out)
    return out


def _build_into(e: BlockEntry, params: dict[str, Any], dest: Path) -> None:
    """Build in a fresh interpreter: pythonfmu's builder imports the slave module by name
    and leaves its folder on sys.path; a subprocess keeps the caller's process clean."""
    import subprocess
    import sys

    job = json.dumps({"name": e.name, "params": params, "dest": str(dest)})
    r = subprocess.run([sys.executable, "-m", "mm_cosim.fmi.build", job], capture_output=True, text=True)
    if r.returncode:
        tail = "\n".join((r.stderr or r.stdout).strip().splitlines()[-6:])
        raise BuildError(f"building block '{e.name}' from {e.target} ({e.source}) failed:\n{tail}")


def slave_script(e: BlockEntry) -> str:
    """The FMU's slave module: a subclass of the registered class under the FMU class name."""
    head = f'"""{e.description or e.name} (block \'{e.name}\', {e.target})."""\n'
    if e.is_slave:
        return (head + f"from {e.module} import {e.attr} as _mm_target\n\n\n"
                f"class {e.class_name}(_mm_target):\n    pass\n")
    return (head + "from mm_cosim.fmi.slave import BlockSlave as _mm_BlockSlave\n"
            f"from {e.module} import {e.attr} as _mm_target\n\n\n"
            f"class {e.class_name}(_mm_BlockSlave):\n    block_class = _mm_target\n")


def _build_here(e: BlockEntry, params: dict[str, Any], dest: Path) -> None:
    from pythonfmu.builder import FmuBuilder

    from . import runtime_build

    with tempfile.TemporaryDirectory(prefix="mm_build_") as td:
        td = Path(td)
        stage = td / "stage"
        stage.mkdir()
        script = stage / f"{PREFIX}{e.name}.py"
        script.write_text(slave_script(e), encoding="utf-8")
        proj = td / "proj"
        proj.mkdir()
        ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.fmu")
        files = []
        for root in _bundled_roots(e):
            if root.is_dir():
                shutil.copytree(root, proj / root.name, ignore=ignore)
            else:
                shutil.copyfile(root, proj / root.name)
            files.append(proj / root.name)
        (proj / "mm_params.json").write_text(json.dumps(params, indent=1))
        files.append(proj / "mm_params.json")
        tmp_out = td / f"{e.class_name}.fmu"
        FmuBuilder.build_FMU(script, dest=tmp_out, project_files=files,
                             canGetAndSetFMUstate=True, canSerializeFMUstate=True)
        runtime_build.install_runtime(tmp_out, cache_dir(), module=script.stem, class_name=e.class_name)
        tmp_dest = dest.with_suffix(f".tmp{os.getpid()}")
        shutil.copyfile(tmp_out, tmp_dest)
        os.replace(tmp_dest, dest)  # atomic: parallel builders never see half a file


def _main(argv: list[str]) -> int:
    import sys
    import traceback

    job = json.loads(argv[0])
    try:
        _build_here(entry(job["name"]), job["params"], Path(job["dest"]))
    except Exception as ex:  # reported by the parent as BuildError
        traceback.print_exc()
        print(f"{type(ex).__name__}: {ex}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(_main(sys.argv[1:]))
