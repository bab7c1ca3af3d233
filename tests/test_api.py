"""The documented Python API: the doctests of mm_cosim.api and the docs/api.md examples run."""
from __future__ import annotations

import doctest
import re
from pathlib import Path

import pytest

import mm_cosim
import mm_cosim.api


def test_api_module_doctests(tmp_path):
    r = doctest.testmod(mm_cosim.api, extraglobs={"OUT": str(tmp_path / "run")}, verbose=False)
    assert r.attempted >= 6 and r.failed == 0


def test_docs_api_md_examples(tmp_path, monkeypatch):
    text = (Path(__file__).resolve().parents[1] / "docs" / "api.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks
    root = Path(__file__).resolve().parents[1]
    monkeypatch.chdir(root)
    g = {"OUT": str(tmp_path / "doc_run")}
    for b in blocks:
        parser = doctest.DocTestParser()
        test = parser.get_doctest(b, g, "docs/api.md", "docs/api.md", 0)
        runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
        runner.run(test)
        assert runner.failures == 0, b


def test_top_level_names_and_bad_input(tmp_path):
    assert set(mm_cosim.__all__) >= {"run_ssp", "load_results", "read_results", "pack"}
    from mm_cosim.errors import ConfigError

    with pytest.raises(ConfigError, match="not a results folder"):
        mm_cosim.load_results(tmp_path)
    with pytest.raises(AttributeError):
        mm_cosim.nothing_here  # noqa: B018
