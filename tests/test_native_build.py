"""The one C builder of the compiled kernels (mm_cosim.native_build): cached, safe under
concurrent builds, and a clear BuildError when there is no compiler or the source is wrong."""
from __future__ import annotations

import ctypes
import multiprocessing as mp
import shutil
import threading

import pytest

from mm_cosim import native_build
from mm_cosim.errors import BuildError

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")

SRC = "double mm_twice(double x) { return 2.0 * x; }\n"


def _twice(path: str) -> float:
    f = ctypes.CDLL(path).mm_twice
    f.argtypes, f.restype = (ctypes.c_double,), ctypes.c_double
    return f(21.0)


def _build_in_child(q):
    q.put(str(native_build.shared_library(SRC + "/* processes */\n", "mm_test_twice")))


def test_threads_and_processes_build_one_library(tmp_path, monkeypatch):
    monkeypatch.setenv("MM_COSIM_CACHE", str(tmp_path))
    src = SRC + "/* threads */\n"
    paths, errors = [], []

    def build():
        try:
            paths.append(native_build.shared_library(src, "mm_test_twice"))
        except Exception as e:  # collected: a thread's exception would vanish
            errors.append(e)

    ts = [threading.Thread(target=build) for _ in range(6)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    assert not errors and len(set(paths)) == 1
    assert _twice(str(paths[0])) == 42.0

    ctx = mp.get_context("spawn")  # fresh interpreters: no shared lock, only the atomic rename
    q = ctx.Queue()
    procs = [ctx.Process(target=_build_in_child, args=(q,)) for _ in range(3)]
    for p in procs:
        p.start()
    got = {q.get(timeout=120) for _ in procs}
    for p in procs:
        p.join(60)
        assert p.exitcode == 0
    assert len(got) == 1 and _twice(got.pop()) == 42.0
    # only finished libraries are left behind: no temp sources or half-written objects
    leftovers = [p.name for p in (tmp_path / "native").iterdir() if p.name.startswith(".")]
    assert leftovers == []


def test_compile_error_and_missing_compiler_are_build_errors(tmp_path, monkeypatch):
    monkeypatch.setenv("MM_COSIM_CACHE", str(tmp_path))
    with pytest.raises(BuildError, match="compiling mm_test_broken failed") as e:
        native_build.load("this is not C;\n", "mm_test_broken")
    assert "error" in str(e.value)
    monkeypatch.setenv("CC", "no-such-compiler-mm")
    with pytest.raises(BuildError, match="no C compiler \\('no-such-compiler-mm'\\)"):
        native_build.shared_library(SRC, "mm_test_twice")


def test_load_optional_sets_signatures_or_gives_none(tmp_path, monkeypatch):
    """The kernels' loader: argument types set from the signatures; None for the switch
    "0", a compile error or no compiler (the callers' Python paths serve then)."""
    monkeypatch.setenv("MM_COSIM_CACHE", str(tmp_path))
    sig = (("mm_twice", (ctypes.c_double,), ctypes.c_double),)
    lib = native_build.load_optional(SRC, "mm_test_twice", switch="MM_TEST_SWITCH", signatures=sig)
    assert lib.mm_twice(21.0) == 42.0  # a float back: restype was set
    monkeypatch.setenv("MM_TEST_SWITCH", "0")
    assert native_build.load_optional(SRC, "mm_test_twice", switch="MM_TEST_SWITCH", signatures=sig) is None
    monkeypatch.delenv("MM_TEST_SWITCH")
    assert native_build.load_optional("not C;\n", "mm_test_broken", switch="MM_TEST_SWITCH", signatures=()) is None
    monkeypatch.setenv("CC", "no-such-compiler-mm")
    assert native_build.load_optional(SRC + "/* other */\n", "mm_test_other", switch="MM_TEST_SWITCH",
                                      signatures=sig) is None
