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
