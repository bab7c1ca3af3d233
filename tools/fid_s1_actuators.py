"""S1 claims (thesis 5.1) with the realistic actuator set of ssp/s1_*/realistic_actuators.ssv.

    python tools/fid_s1_actuators.py            # task A, task B and the Gamma runs, ~4 min CPU

Prints, as tests/test_s1.py measures them (h = 2 ms): the mean |position error| in the final
hold (task A pickplace [25, 30) s, task B circle [22, 30) s) of the four laws, and the RMS
error after the approach on the w = 1 rad/s circle for Gamma = 1, 3, 6, 10, 20 (NPID +
estimator), each with the actuators on. A diverging run prints its status.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
H = 0.002
REC = ["traj.pose_d*", "plant.ee_pose*"]
LAWS = ("s1_npid_estimator", "s1_npid", "s1_lpid", "s1_ctc")


def _act(system):
    from mm_cosim.cosim.ssp import load_ssv

    return {p.name: p.value for p in load_ssv(ROOT / "ssp" / system / "realistic_actuators.ssv").parameters}


def _err(res):
    from mm_cosim.metrics import signal_matrix

    d = signal_matrix(res.columns, "traj.pose_d")[:, :3]
    a = signal_matrix(res.columns, "plant.ee_pose")[:, :3]
    return res.columns["time"], np.linalg.norm(d - a, axis=1)


def main() -> int:
    from mm_cosim.cosim import run_ssp

    for ssv, t0 in (("pickplace", 25.0), ("circle", 22.0)):
        for law in LAWS:
            r = run_ssp(ROOT / "ssp" / law, ssv=ssv, step=H, record=REC, params=_act(law), raise_on_error=False)
            t, e = _err(r)
            print(f"{ssv} {law}: {r.status}, steady {e[t >= t0].mean() * 1e3:.3f} mm, max {e.max() * 1e3:.2f} mm",
                  flush=True)
    for G in (1.0, 3.0, 6.0, 10.0, 20.0):
        r = run_ssp(ROOT / "ssp" / "s1_npid_estimator", ssv="circle", step=H, stop_time=16.0, record=REC,
                    params={**_act("s1_npid_estimator"), "traj.omega": 1.0, "ctrl.Gamma": G}, raise_on_error=False)
        t, e = _err(r)
        print(f"Gamma {G:g}: {r.status}, RMS after 3 s {np.sqrt(np.mean(e[t >= 3.0] ** 2)) * 1e3:.2f} mm", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
