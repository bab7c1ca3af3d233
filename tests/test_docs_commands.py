"""Every fenced shell command of README.md and docs/*.md runs as written (short stop times).

Conventions (docs/CONTRIBUTING.md, "Commands in the docs"):

* runnable: fenced blocks tagged ``bash``/``sh``/``shell``/``console``, and untagged blocks
  whose lines start with ``mm-cosim``, ``python`` or ``pytest``; a ``$ `` prompt is
  dropped, ``\\`` continues a line, ``# ...`` is a comment;
* ``<!-- docs-test: skip REASON -->`` right above a fence skips the block, a trailing
  ``# docs-test: skip REASON`` skips one command (long runs, hardware);
* always skipped, with their reason: ``pip install`` (the environment is installed),
  ``pytest`` (the suite itself), ``sudo``/``candump`` (root and a CAN adapter);
* ``DIR`` is a results folder (one per document); a command ending in ``&`` runs in the
  background until its block ends;
* ``mm-cosim run|hil|sweep|tune`` get ``--stop-time 0.5`` appended (the last one wins), so
  the test checks that each command works, not the numbers of a full run.

Each command runs with ``bash -c`` in one scratch folder per document that links the
repository's ``ssp``, ``hil``, ``bench``, ``fmus``, ``plant_models`` and ``tests``; it fails
when a command exits non-zero.
"""
from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
STOP = "0.5"
BACKGROUND_WAIT_S = 4.0
TIMEOUT_S = 600
_FENCE = re.compile(r"(?:<!--\s*docs-test:\s*skip\s*(?P<why>[^>]*?)\s*-->\s*\n)?```(?P<lang>[\w-]*)\n(?P<body>.*?)```",
                    re.S)


def _strip_comment(line: str) -> tuple[str, str]:
    """(command, comment) split at the first ``#`` outside quotes that starts a word."""
    quote = None
    for i, ch in enumerate(line):
        if quote:
            if ch == quote:
                quote = None
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (i == 0 or line[i - 1].isspace()):
            return line[:i].rstrip(), line[i + 1:].strip()
    return line.rstrip(), ""


def commands(path: Path) -> list[dict]:
    """The document's runnable blocks: ``[{"block": n, "cmds": [(cmd, skip_reason)], "skip": r}]``."""
    out = []
    for n, m in enumerate(_FENCE.finditer(path.read_text(encoding="utf-8"))):
        lang, body = m.group("lang"), m.group("body")
        lines = [ln[2:] if ln.startswith("$ ") else ln for ln in body.replace("\\\n", " ").splitlines()]
        if lang not in ("bash", "sh", "shell", "console"):
            if lang or not any(re.match(r"\s*(mm-cosim|python|pytest)\b", ln) for ln in lines):
                continue
        cmds = []
        for ln in lines:
            cmd, comment = _strip_comment(ln.strip())
            if not cmd:
                continue
            why = re.match(r"docs-test:\s*skip\s*(.*)", comment)
            cmds.append((cmd, why.group(1) or "marked" if why else None))
        if cmds:
            out.append({"block": n, "cmds": cmds, "skip": m.group("why")})
    return out


def _shorten(cmd: str) -> str:
    """Append ``--stop-time`` to the runs of a command line (each ``&&`` part)."""
    parts = []
    for seg in cmd.split("&&"):
        words = shlex.split(seg)
        s = seg.rstrip()
        if words[:1] == ["mm-cosim"] and len(words) > 1 and words[1] in ("run", "hil", "sweep", "tune") \
                and "--estop" not in words and "--dry-run" not in words:
            s = f"{s} --stop-time {STOP}"
        parts.append(s)
    return " && ".join(p.strip() for p in parts)


def _builtin_skip(cmd: str) -> str | None:
    segs = [s.strip() for s in cmd.split("&&")]
    if all(re.match(r"(python -m )?pip install", s) for s in segs):
        return "installs (the environment is installed)"
    if any(re.match(r"(python -m )?pytest\b", s) for s in segs):
        return "runs the test suite itself"
    if any(re.match(r"(sudo|candump)\b", s) for s in segs):
        return "needs root and a CAN adapter"
    return None


def _runnable(cmd: str) -> str:
    """Without its ``pip install`` parts (the environment is installed)."""
    segs = [s for s in cmd.split("&&") if not re.match(r"\s*(python -m )?pip install", s)]
    return "&&".join(segs).strip()


def _scratch(tmp: Path) -> Path:
    for name in ("ssp", "hil", "bench", "fmus", "plant_models", "tests", "pyproject.toml"):
        (tmp / name).symlink_to(ROOT / name)
    return tmp


def _env() -> dict:
    env = dict(os.environ)
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    env["PYTHONUNBUFFERED"] = "1"
    env.setdefault("MPLBACKEND", "Agg")
    return env


def test_conventions_parse_this_repository():
    """The collector sees the commands the issue named (and nothing is silently lost)."""
    allc = {p.name: [c for b in commands(p) for c, _ in b["cmds"]] for p in DOCS}
    flat = [c for cs in allc.values() for c in cs]
    assert any(c.startswith("mm-cosim pack ssp/s3_resolved --ssv eight") for c in flat)
    assert any("--scheduler local --overwrite" in c for c in flat)
    assert _shorten("mm-cosim run ssp/x --ssv a") == f"mm-cosim run ssp/x --ssv a --stop-time {STOP}"
    assert _shorten("mm-cosim hil C --estop") == "mm-cosim hil C --estop"
    assert _builtin_skip("python -m pip install -q -e '.[test]' && python -m pytest -q")
    assert _runnable("python -m pip install -e . && mm-cosim run a") == "mm-cosim run a"


@pytest.mark.slow
@pytest.mark.parametrize("doc", DOCS, ids=[p.name for p in DOCS])
def test_every_shell_command_in_the_docs_runs(doc, tmp_path):
    blocks = commands(doc)
    if not blocks:
        pytest.skip(f"{doc.name}: no shell commands")
    work = _scratch(tmp_path)
    (work / "DIR").mkdir()
    env = _env()
    failures, ran, skipped = [], 0, []
    for b in blocks:
        if b["skip"]:
            skipped += [(c, b["skip"]) for c, _ in b["cmds"]]
            continue
        background = []
        try:
            for cmd, why in b["cmds"]:
                why = why or _builtin_skip(cmd)
                if why:
                    skipped.append((cmd, why))
                    continue
                line = _shorten(_runnable(cmd)).replace(" DIR", f" {work / 'DIR'}")
                line = re.sub(r"(?<=\s)DIR/", f"{work / 'DIR'}/", line)
                if line.endswith("&"):
                    background.append(subprocess.Popen(["bash", "-c", line[:-1]], cwd=work, env=env,
                                                       stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                                       start_new_session=True))
                    time.sleep(BACKGROUND_WAIT_S)
                    continue
                r = subprocess.run(["bash", "-c", line], cwd=work, env=env, capture_output=True, text=True,
                                   timeout=TIMEOUT_S)
                ran += 1
                if r.returncode != 0:
                    tail = "\n".join((r.stdout + r.stderr).strip().splitlines()[-8:])
                    failures.append(f"{doc.name}: `{cmd}` exited {r.returncode}:\n{tail}")
        finally:
            for p in background:
                if p.poll() is None:
                    os.killpg(p.pid, 15)
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    os.killpg(p.pid, 9)
                    p.wait()
    print(f"{doc.name}: ran {ran}, skipped {len(skipped)}: " + "; ".join(f"`{c}` ({w})" for c, w in skipped))
    assert not failures, "\n\n".join(failures)


def test_python_snippets_of_the_docs_run(tmp_path, monkeypatch):
    """Fenced ``python`` blocks that are scripts (not ``>>>`` sessions) run without error."""
    monkeypatch.chdir(ROOT)
    ran = 0
    for doc in DOCS:
        for m in re.finditer(r"```python\n(.*?)```", doc.read_text(encoding="utf-8"), re.S):
            code = m.group(1)
            if ">>>" in code:
                continue  # doctest sessions: tests/test_api.py
            exec(compile(code, f"{doc.name}:python", "exec"), {"__name__": "__docs__"})  # noqa: S102
            ran += 1
    assert ran >= 1
