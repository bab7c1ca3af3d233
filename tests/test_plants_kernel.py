"""The reduced plant's compiled step (plant_models.kernel) against its Python loop: the
same IEEE operations in the same order, so every output and state bit for bit (the
end-effector pose too: the kernel composes the tree's frames as Exudyn's sensors do)."""
from __future__ import annotations

import numpy as np
import pytest

from plant_models import kernel
from plant_models.jr2 import JR2Plant
from plant_models.jr2_3r import JR23RPlant
from plant_models.prototype import PrototypePlant

pytestmark = pytest.mark.skipif(kernel.library() is None, reason="no gcc: the plant runs its Python loop")

CASES = [
    (JR2Plant, {"actuator_mode": "velocity"}),
    (JR2Plant, {"actuator_mode": "torque", "substeps": 3}),
    (JR23RPlant, {"actuator_mode": "velocity", "noise_sigma": 0.01, "noise_seed": 4}),
    # S2's condition: torque mode, noise (its own sigma on xi)
    (JR23RPlant, {"actuator_mode": "torque", "noise_sigma": 0.002, "noise_sigma_xi": 0.01, "noise_seed": 2}),
    (PrototypePlant, {"actuator_mode": "velocity", "max_internal_step": 4e-4, "friction_factor": 3.0}),
]


def _run(cls, kw, steps: int = 400) -> np.ndarray:
    b = cls(**kw)
    b.initialize(0.0)
    s = b.spec()
    rng = np.random.default_rng(7)
    w = s.allocation() @ np.array([0.3, -0.2, 0.4])
    j = np.linspace(0.3, -0.3, s.n)
    if kw["actuator_mode"] == "torque":
        w, j = np.full(4, 1.5), 4.0 * j
    rows, saved = [], None
    for k in range(steps):
        # large commands hit the saturations and the stick-slip branch
        scale = 40.0 if 150 <= k < 170 else 1.0
        b.u["wheel_cmd"][:] = scale * w * np.sin(0.01 * k) + 0.01 * rng.standard_normal(4)
        b.u["joint_cmd"][:] = scale * j * np.cos(0.02 * k)
        if k == 100:
            b.u["payload_mass"][:] = 1.5
        if k == 200:
            b.u["wrench"][:] = [2.0, -1.0, 3.0, 0.1, 0.2, -0.3]
        if k == 250:
            saved = b.get_state()
        if k == 300:
            b.set_state(saved)
        h = 1e-3 if k < 120 else 2e-3
        b.do_step(k * 1e-3, h)
        rows.append(np.concatenate([b.y[n] for n in sorted(b.y)] + [np.asarray(b.integ, dtype=float),
                                                                      b.model.qd()]))
    return np.array(rows)


@pytest.mark.parametrize("cls,kw", CASES, ids=lambda c: getattr(c, "__name__", None) or c.get("actuator_mode"))
def test_kernel_equals_python_loop(cls, kw, monkeypatch):
    fast = _run(cls, kw)
    b = cls(**kw)
    b.initialize(0.0)
    assert b._k is not None and b._fk is not None  # the compiled path (and its FK) ran above
    monkeypatch.setattr(kernel, "_LIB", False)
    ref_block = cls(**kw)
    ref_block.initialize(0.0)
    assert ref_block._k is None
    ref = _run(cls, kw)
    assert np.isfinite(ref).all()
    assert np.array_equal(fast, ref), float(np.abs(fast - ref).max())


@pytest.mark.parametrize("cls,kw", CASES[:4], ids=lambda c: getattr(c, "__name__", None) or c.get("actuator_mode"))
def test_one_call_step_equals_python_driven_step(cls, kw, monkeypatch):
    """mm_step (the Exudyn step driven from C, the state read in place from Exudyn's vectors)
    against the same kernel with the Exudyn calls made from Python: bit for bit over payload,
    wrench, state save/restore and noise, every step one internal step (h = 1 ms)."""
    if kernel.step_library() is None:
        pytest.skip("no Python headers: mm_step is not built")

    def run():
        b = cls(**kw)
        b.initialize(0.0)
        rows, saved = [], None
        w, j = b.spec().allocation() @ np.array([0.3, -0.2, 0.4]), np.linspace(0.3, -0.3, b.spec().n)
        for k in range(300):
            b.u["wheel_cmd"][:] = w * np.sin(0.01 * k)
            b.u["joint_cmd"][:] = j * np.cos(0.02 * k)
            if k == 50:
                b.u["payload_mass"][:] = 1.5
            if k == 100:
                b.u["wrench"][:] = [2.0, -1.0, 3.0, 0.1, 0.2, -0.3]
            if k == 150:
                saved = b.get_state()
            if k == 200:
                b.set_state(saved)
            b.do_step(k * 1e-3, 1e-3)
            rows.append(np.concatenate([b.y[n] for n in sorted(b.y)] + [np.asarray(b.integ, dtype=float)]))
        return b, np.array(rows)

    b, one = run()
    assert b._kstep is not None
    monkeypatch.setattr(kernel, "_STEP", False)
    b, ref = run()
    assert b._kstep is None and b._k is not None
    assert np.array_equal(one, ref), float(np.abs(one - ref).max())


def test_kernel_noise_batches(monkeypatch):
    """The kernel draws the sensor noise NOISE_BATCH steps at a time: small batches (many
    batch ends, state save/restore in the middle of one) give the Python loop's stream."""
    from plant_models.mobile_manipulator import MobileManipulatorPlant

    kw = {"actuator_mode": "torque", "noise_sigma": 0.002, "noise_sigma_xi": 0.01, "noise_seed": 5}
    monkeypatch.setattr(MobileManipulatorPlant, "NOISE_BATCH", 7)
    fast = _run(JR23RPlant, kw, steps=320)
    monkeypatch.setattr(kernel, "_LIB", False)
    assert np.array_equal(fast, _run(JR23RPlant, kw, steps=320))


def test_kernel_pose_equals_exudyn_sensors():
    """mm_fk against Exudyn's end-effector sensors (TreeModel.tip_pose_rpy) bit for bit, on
    random configurations with exact zeros and tiny angles (signed zeros, atan2 branches)."""
    rng = np.random.default_rng(3)
    for cls in (JR2Plant, JR23RPlant, PrototypePlant):
        b = cls()
        b.initialize(0.0)
        assert b._fk is not None
        m, out, ref = b.model, np.zeros(6), np.zeros(6)
        for _ in range(300):
            q = rng.uniform(-4.0, 4.0, m.nq) * rng.choice([0.0, 1e-9, 1.0], m.nq)
            m.set_state(q, np.zeros(m.nq))
            m.tip_pose_rpy(ref)
            b._k.mm_fk(b._fk.ctypes.data, q.ctypes.data, out.ctypes.data)
            assert np.array_equal(out, ref) and np.array_equal(np.signbit(out), np.signbit(ref)), \
                (cls.__name__, q.tolist(), (out - ref).tolist())


def test_kernel_off_with_actuator_model():
    """The actuator hook changes commands between saturation and stepping: Python loop."""
    b = JR2Plant(actuator_mode="velocity", act_torque_lag=0.01)
    b.initialize(0.0)
    assert b._k is None


def test_fmu_state_restore_keeps_kernel_results(tmp_path):
    """Through FMPy: the FMU adapter gives the block views of its buffer and replaces them on
    fmi2SetFMUstate; the kernel re-takes its pointers, so a restored run repeats bit for bit."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    from mm_cosim.fmi.build import build_fmu

    fmu = build_fmu("jr2_plant")
    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    d = extract(str(fmu), unzipdir=str(tmp_path / "u"))
    s = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName="plant")
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.setInteger([vr["actuator_mode"]], [1])  # velocity (Integer enumeration 1 = velocity)
    s.exitInitializationMode()
    outs = [vr[f"eta[{i}]"] for i in range(1, 10)] + [vr[f"wheel_angle[{i}]"] for i in range(1, 5)] \
        + [vr[f"ee_pose[{i}]"] for i in range(1, 7)]
    cmd = [vr[f"wheel_cmd[{i}]"] for i in range(1, 5)] + [vr[f"joint_cmd[{i}]"] for i in range(1, 7)]

    def steps(k0: int, n: int) -> list:
        rows = []
        for k in range(k0, k0 + n):
            s.setReal(cmd, [2.0, -1.0, 2.0, -1.0] + [0.3 * (-1) ** i for i in range(6)])
            s.doStep(k * 1e-3, 1e-3)
            rows.append(s.getReal(outs))
        return rows

    steps(0, 20)
    state = s.getFMUstate()
    ref = steps(20, 30)
    s.setFMUstate(state)
    again = steps(20, 30)
    s.freeFMUstate(state)
    s.terminate()
    s.freeInstance()
    assert np.isfinite(ref).all() and np.abs(np.array(ref)[-1, :3]).max() > 0  # the base moved
    assert again == ref
