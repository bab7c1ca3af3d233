"""Property test: random eight/circle shapes (seeded) on S3 (both laws) and S4 stay within the
design limits (0.15 m, 0.1 rad after the 3 s transient, thesis 5.3) and produce no NaN.

Each draw: shape eight or circle, size (eight a 0.5-1.0 m, b 0.3-0.7 m; circle radius
0.3-0.7 m), height amplitude 0-0.15 m, lap period 18-30 s, and the start pose of the vehicle
(x, y in [-2, 2] m, heading in [-90, 45] deg: the end-effector yaw stays inside (-pi, pi]),
with the trajectory's home the plant's end-effector pose there. One draw per system keeps the
suite short; ``MM_COSIM_PROPERTY_SAMPLES=5`` runs more (same seeds, more draws).
"""
import os

import numpy as np
import pytest

from mm_cosim.cosim import run_ssp

POS_LIMIT, ORI_LIMIT = 0.15, 0.1
N = int(os.environ.get("MM_COSIM_PROPERTY_SAMPLES", "1"))
SYSTEMS = {"s3_jplus": 31, "s3_resolved": 32, "s4_double_loop": 33}

pytestmark = pytest.mark.slow


def draw(rng):
    from plant_models.jr2 import JR2Plant

    shape = str(rng.choice(["eight", "circle"]))
    if shape == "eight":
        size = [rng.uniform(0.5, 1.0), rng.uniform(0.3, 0.7)]
    else:
        r = rng.uniform(0.3, 0.7)
        size = [r, r]
    size.append(rng.uniform(0.0, 0.15))
    duration = round(float(rng.uniform(18.0, 30.0)), 1)
    eta0 = np.r_[rng.uniform(-2.0, 2.0, 2), rng.uniform(-np.pi / 2, np.pi / 4), JR2Plant.spec().home]
    plant = JR2Plant(eta0=eta0.tolist())
    plant.initialize(0.0)
    home = plant.y["ee_pose"].tolist()
    params = {"traj.shape": shape, "traj.duration": duration, "plant.eta0": eta0.tolist(), "traj.home": home}
    params.update({f"traj.size[{i + 1}]": float(v) for i, v in enumerate(size)})
    return params, round(1.0 + duration + 2.0, 2)


def _flat(params):
    out = {}
    for k, v in params.items():
        if isinstance(v, list):
            out.update({f"{k}[{i + 1}]": float(x) for i, x in enumerate(v)})
        else:
            out[k] = v
    return out


@pytest.mark.parametrize("system", list(SYSTEMS))
@pytest.mark.parametrize("sample", range(N))
def test_random_shape_within_design_limits(build, system, sample):
    rng = np.random.default_rng([SYSTEMS[system], sample])
    params, stop = draw(rng)
    ssv = "ideal" if system == "s4_double_loop" else params["traj.shape"]
    res = run_ssp(f"ssp/{system}", ssv=ssv, stop_time=stop, params=_flat(params),
                  record=["traj.pose_d*", "plant.ee_pose*", "plant.eta*"])
    assert res.status == "complete"
    for name, col in res.columns.items():
        assert np.all(np.isfinite(col)), (name, params)
    at = res.metrics["tracking"]["after_transient"]
    assert at["position"]["max_norm"] <= POS_LIMIT, (at["position"]["max_norm"], params)
    assert at["orientation"]["max_norm"] <= ORI_LIMIT, (at["orientation"]["max_norm"], params)
