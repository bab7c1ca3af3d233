"""Shared fixtures. FMUs are built once per session into a private cache folder."""
from __future__ import annotations

import os
import tempfile

import pytest

# one private FMU cache per test session (keeps the user's cache clean, and makes
# the build path part of every test run)
os.environ.setdefault("MM_COSIM_CACHE", tempfile.mkdtemp(prefix="mm_cosim_test_cache_"))


@pytest.fixture(scope="session")
def build():
    """``build(name, **params) -> Path`` of a real pythonfmu FMU (cached per session)."""
    from mm_cosim.fmi.build import build_fmu

    def _b(name: str, **params):
        return build_fmu(name, params=params or None)

    return _b


_EXIT_STATUS: list[int] = []


def pytest_sessionfinish(session, exitstatus):
    _EXIT_STATUS.append(int(exitstatus))


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config):
    """Leave without interpreter teardown once pytest has reported (see
    ``mm_cosim.cli.main.console_main``: pinned FMU binaries and native libraries have
    been seen to abort in glibc at finalisation after an all-green run)."""
    import sys

    if _EXIT_STATUS and os.environ.get("MM_COSIM_FULL_TEARDOWN") != "1":
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(_EXIT_STATUS[-1])
