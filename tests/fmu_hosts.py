"""Run an FMU the same way in a C host (tests/data/fmi2_host.c) and in FMPy.

Shared by tests/test_export_runtime.py and tools/chost_loop.py. Inputs are a smooth
non-zero excitation of every input computed once in numpy and given to both hosts as the
same float64 array, so their outputs can be compared bit for bit.
"""
from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np

HOST_SRC = Path(__file__).parent / "data" / "fmi2_host.c"
#: what an outside host sees: no PYTHONPATH, no venv on PATH, no LD_PRELOAD, no PYTHONHOME
CLEAN_ENV = {"PATH": "/usr/bin:/bin", "HOME": os.environ.get("HOME", "/tmp")}


def compile_host(folder: Path) -> Path:
    exe = Path(folder) / "fmi2_host"
    subprocess.run([shutil.which("gcc") or "gcc", "-O1", "-o", str(exe), str(HOST_SRC), "-ldl"], check=True)
    return exe


def describe(fmu: Path):
    from fmpy import read_model_description

    md = read_model_description(str(fmu))
    ins = sorted((v for v in md.modelVariables if v.causality == "input" and v.type == "Real"),
                 key=lambda v: v.valueReference)
    outs = sorted((v for v in md.modelVariables if v.causality == "output" and v.type == "Real"),
                  key=lambda v: v.valueReference)
    t0 = float(md.defaultExperiment.startTime or 0.0) if md.defaultExperiment else 0.0
    return md, ins, outs, t0


def input_signal(ins, n: int, h: float) -> np.ndarray:
    """(n, len(ins)): start + a*sin(w t (1 + 0.1 j) + 0.3 j) - a*sin(0.3 j), a = 0.05 (1 + |start|)."""
    t = h * np.arange(n)[:, None]
    j = np.arange(len(ins))[None, :]
    start = np.array([float(v.start or 0.0) for v in ins])[None, :]
    amp = 0.05 * (1.0 + np.abs(start))
    w = 2.0 / max(n * h, h)
    u = start + amp * np.sin(w * t * (1 + 0.1 * j) + 0.3 * j) - amp * np.sin(0.3 * j)
    # never all-zero: a small offset where the start value is 0 and the sine is at 0
    return np.ascontiguousarray(u + np.where(start == 0.0, 0.01, 0.0))


def unzip(fmu: Path, folder: Path) -> Path:
    from fmpy import extract

    return Path(extract(str(fmu), unzipdir=str(folder)))


def run_c_host(exe: Path, fmu: Path, folder: Path, n: int, h: float, timeout: float = 300,
               env: dict | None = None):
    """-> (CompletedProcess, outputs (n, nout) or None); ``env`` is added to the clean one."""
    md, ins, outs, t0 = describe(fmu)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    d = folder / "fmu"
    if not d.is_dir():
        unzip(fmu, d)
    u = input_signal(ins, n, h)
    inp, outp = folder / "in.bin", folder / "out.bin"
    u.astype("<f8").tofile(inp)
    if outp.exists():
        outp.unlink()
    args = [str(exe), str(d), md.coSimulation.modelIdentifier, md.guid, repr(t0), repr(h), str(n),
            str(inp), str(outp), str(len(ins)), str(len(outs))]
    args += [str(v.valueReference) for v in ins] + [str(v.valueReference) for v in outs]
    r = subprocess.run(args, capture_output=True, text=True, env={**CLEAN_ENV, **(env or {})}, timeout=timeout)
    y = np.fromfile(outp, dtype="<f8").reshape(n, len(outs)) if r.returncode == 0 and outp.exists() else None
    return r, y


def run_fmpy(fmu: Path, folder: Path, n: int, h: float, instance: str = "fmpy", *,
             t0: float | None = None, constant: bool = False, ns_step: int | None = None) -> np.ndarray:
    """The same call sequence as the C host through FMPy's FMU2Slave (in this process).
    ``constant``: the inputs stay at the first row of the signal; ``ns_step``: times as
    libcosim computes them from integer nanoseconds: ``t_k = (k * ns_step) / 1e9`` and the
    step ``t_(k+1) - t_k`` (a difference of doubles, not ``ns_step / 1e9``)."""
    from fmpy.fmi2 import FMU2Slave

    md, ins, outs, md_t0 = describe(fmu)
    t0 = md_t0 if t0 is None else t0
    d = Path(folder) / "fmu_fmpy"
    if not d.is_dir():
        unzip(fmu, d)
    u = input_signal(ins, n, h)
    if constant:
        u = np.repeat(u[:1], n, axis=0)
    vin, vout = [v.valueReference for v in ins], [v.valueReference for v in outs]
    s = FMU2Slave(guid=md.guid, unzipDirectory=str(d), modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName=instance)
    s.instantiate()
    y = np.zeros((n, len(outs)))
    try:
        s.setupExperiment(startTime=t0)
        s.enterInitializationMode()
        if vin:
            s.setReal(vin, list(u[0]))
        s.exitInitializationMode()
        for k in range(n):
            if vin:
                s.setReal(vin, list(u[k]))
            if ns_step:
                tk = (k * ns_step) / 1e9
                s.doStep(tk, ((k + 1) * ns_step) / 1e9 - tk)
            else:
                s.doStep(t0 + k * h, h)
            if vout:
                y[k] = s.getReal(vout)
        s.terminate()
    finally:
        s.freeInstance()
    return y


def run_libcosim(fmu: Path, n: int, h_ns: int, instance: str = "unit") -> np.ndarray:
    """One-slave libcosim execution (libcosimpy), inputs held at the first row of the
    signal (initial values), outputs read after every step."""
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.ERROR)
    md, ins, outs, _ = describe(fmu)
    u0 = input_signal(ins, n, h_ns * 1e-9)[0]
    ex = CosimExecution.from_step_size(step_size=h_ns)
    idx = ex.add_local_slave(CosimLocalSlave(fmu_path=str(fmu), instance_name=instance))
    for v, x in zip(ins, u0):
        ex.real_initial_value(idx, v.valueReference, float(x))
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    vout = [v.valueReference for v in outs]
    y = np.zeros((n, len(outs)))
    for k in range(n):
        if not ex.step():
            raise RuntimeError(f"libcosim step {k} failed for {fmu.name}")
        if vout:
            y[k] = obs.last_real_values(idx, vout)
    return y
