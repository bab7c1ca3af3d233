"""Sweep and tune specs of the demo PID system (``ssp/demo_pid``), shared by the sweep,
tune and CLI tests so that each test states only what it varies."""
from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "ssp" / "demo_pid"


def tune_spec(*, stop_time: float, maxiter: int, popsize: int, seed: int,
              kp_bounds: tuple[float, float] = (5.0, 200.0)) -> str:
    """Tune ``pid.kp`` (start 10) and ``pid.kd`` (start 2, bounds 0.5..40) for the ITAE at h = 10 ms."""
    return f"""
[tune]
ssp = "{DEMO}"
ssv = "gains"
stop_time = {stop_time}
step = 0.01
metric = "itae"
maxiter = {maxiter}
popsize = {popsize}
seed = {seed}

[gains."pid.kp"]
bounds = [{kp_bounds[0]}, {kp_bounds[1]}]
start = 10.0

[gains."pid.kd"]
bounds = [0.5, 40.0]
start = 2.0
"""


def sweep_spec(parameters: str, *, stop_time: float, step: float = 0.01) -> str:
    """A sweep of the demo system over ``parameters`` (the TOML ``[parameters.*]`` tables)."""
    return f"""
[sweep]
ssp = "{DEMO}"
ssv = "gains"
stop_time = {stop_time}
step = {step}
{parameters.strip()}
"""


def write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path
