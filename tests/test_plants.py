"""Verification of the reduced Exudyn plants (issue 3): dynamics against Pinocchio, energy,
FK against the Exudyn end-effector sensor, drive/payload/wrench mappings, noise, and a
zero-command plant FMU through the master."""
from __future__ import annotations

import textwrap

import numpy as np
import pytest

from mm_cosim.blocks import run_block
from mm_cosim.errors import ConfigError
from plant_models.spec import load_spec
from plant_models.tree import TreeModel

ROBOTS = ("jr2", "jr2_3r", "prototype")


def _random_states(spec, k, seed):
    rng = np.random.default_rng(seed)
    n = spec.n
    q = np.column_stack([rng.uniform(-2, 2, (k, 2)), rng.uniform(-np.pi, np.pi, (k, 1)),
                         rng.uniform(-2.5, 2.5, (k, n))])
    v = rng.uniform(-1.0, 1.0, (k, 3 + n))
    return q, v


def _model(robot="jr2", gravity=9.81, **kw):
    s = load_spec(robot)
    m = TreeModel(s, gravity=gravity)
    m.build(np.concatenate([np.zeros(3), s.home]), **kw)
    return m


def _rel(a, b):
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


# ---------------------------------------------------------------- Exudyn vs Pinocchio
@pytest.fixture(scope="module")
def pin_model():
    pin = pytest.importorskip("pinocchio")
    from mm_cosim.robots.urdf import jr2_urdf

    model = pin.buildModelFromXML(jr2_urdf())
    return pin, model, model.createData()


def test_jr2_dynamics_match_pinocchio(pin_model):
    """M(q), g(q) and C(q, qd) qd of the Exudyn tree equal Pinocchio's (CRBA, RNEA) on the
    URDF generated from the same description, at random states, to 1e-6 relative."""
    pin, model, data = pin_model
    assert model.nq == model.nv == 9
    mg = _model(gravity=9.81)
    m0 = _model(gravity=0.0)
    qs, vs = _random_states(mg.spec, 6, seed=3)
    worst = {"M": 0.0, "g": 0.0, "C": 0.0}
    for q, v in zip(qs, vs):
        M_pin = pin.crba(model, data, q)
        M_pin = np.triu(M_pin) + np.triu(M_pin, 1).T
        g_pin = pin.computeGeneralizedGravity(model, data, q)
        c_pin = pin.rnea(model, data, q, v, np.zeros(9)) - g_pin
        mg.set_state(q, np.zeros(9))
        M_exu = mg.mass_matrix()
        g_exu = -mg.rhs()
        m0.set_state(q, v)
        c_exu = -m0.rhs()
        worst["M"] = max(worst["M"], _rel(M_exu, M_pin))
        worst["g"] = max(worst["g"], _rel(g_exu, g_pin))
        worst["C"] = max(worst["C"], _rel(c_exu, c_pin))
    assert max(worst.values()) < 1e-6, worst


def test_wheel_spin_inertia_is_IwBtB():
    """The only difference between the model with and without wheel spin inertia is the
    constant I_w B^T B of the mecanum wheels (rotation invariant for the X layout)."""
    s = load_spec("jr2")
    q = np.concatenate([[0.3, -0.2, 0.7], s.home])
    Ms = []
    for spin in (True, False):
        m = TreeModel(s, wheel_spin_inertia=spin)
        m.build(q)
        Ms.append(m.mass_matrix())
    B = s.allocation()
    K = s.wheel_inertia_spin * B.T @ B
    assert np.allclose(Ms[0][:3, :3] - Ms[1][:3, :3], K, rtol=0, atol=1e-12)
    assert np.allclose(Ms[0][3:], Ms[1][3:], rtol=0, atol=1e-12)


# ---------------------------------------------------------------- energy
def test_energy_drift_below_1e_4_over_10s():
    """No friction, no inputs, gravity on: total energy T + V drifts < 1e-4 of the initial
    kinetic energy over 10 s at the default 1 ms step (explicit RK4)."""
    s = load_spec("jr2")
    q0 = np.concatenate([[0.1, -0.2, 0.3], s.home + np.array([0.3, -0.2, 0.4, -0.5, 0.6, 0.2])])
    v0 = np.array([0.3, -0.2, 0.4, 0.8, -0.6, 0.7, 1.0, -1.0, 1.2])
    m = TreeModel(s)
    m.build(q0, v0, energy_sensors=True)
    T0 = m.kinetic_energy()
    E0 = T0 + m.potential_energy()
    Es = []
    for k in range(10_000):
        m.step(1e-3)
        if k % 1000 == 999:
            Es.append(m.kinetic_energy() + m.potential_energy())
    drift = np.max(np.abs(np.array(Es) - E0)) / T0
    assert T0 > 5.0  # a real motion, not a robot at rest
    assert drift < 1e-4, drift


# ---------------------------------------------------------------- kinematics
@pytest.mark.parametrize("robot", ROBOTS)
def test_fk_equals_exudyn_end_effector_sensor(robot):
    from mm_cosim.kinematics import kinematics

    kin = kinematics(robot)
    m = _model(robot)
    qs, _ = _random_states(m.spec, 8, seed=11)
    for q in qs:
        m.set_state(q, np.zeros(3 + m.spec.n))
        p, R = m.tip_pose()
        T = kin.ee_transform(q)
        assert np.allclose(p, T[:3, 3], rtol=0, atol=1e-12)
        assert np.allclose(R, T[:3, :3], rtol=0, atol=1e-12)


# ---------------------------------------------------------------- the plant block
def _block(robot="jr2", **params):
    from importlib import import_module

    cls = {"jr2": "JR2Plant", "jr2_3r": "JR23RPlant", "prototype": "PrototypePlant"}[robot]
    return getattr(import_module(f"plant_models.{robot}"), cls)(**params)


@pytest.mark.parametrize("robot", ROBOTS)
def test_velocity_mode_tracks_wheel_and_joint_commands(robot):
    """Velocity mode: after 1 s the body twist is B^+ w_cmd and the joint rates the commands
    (the inner drive PI loops), with gravity and friction on."""
    b = _block(robot, actuator_mode="velocity")
    s = b.spec()
    B = s.allocation()
    xi_d = np.array([0.3, -0.2, 0.25]) * (s.wheel_radius / 0.127)
    w_cmd = B @ xi_d
    jd = np.linspace(0.2, -0.2, s.n)

    def inp(t, blk):
        blk.u["wheel_cmd"][:] = w_cmd
        blk.u["joint_cmd"][:] = jd

    r = run_block(b, 0.0, 1e-3, 1000, inp)
    assert np.allclose(r["xi"][-1, :3], xi_d, rtol=0.01, atol=1e-3 * np.abs(xi_d).max())
    # (the joints move, so their gravity load ramps: a PI loop lags a ramp by (dtau/dt)/ki)
    assert np.allclose(r["xi"][-1, 3:], jd, atol=5e-3)
    assert np.allclose(r["wheel_speed"][-1], w_cmd, rtol=0.01, atol=0.01)
    # wheel angles integrate the wheel speeds
    dphi = np.trapezoid(r["wheel_speed"], r["time"], axis=0)
    assert np.allclose(r["wheel_angle"][-1], dphi, rtol=1e-6, atol=1e-9)


def test_torque_mode_wheel_work_equals_kinetic_energy():
    """Torque mode, no friction, no gravity: the work of constant wheel torques,
    tau . delta(wheel_angle), equals the gained kinetic energy (incl. wheel spin): checks the
    virtual-power mapping Q = [R(theta) B^T tau; ...] and the spin inertia together."""
    b = _block("jr2", friction_factor=0.0, gravity=0.0)
    tau = np.array([8.0, 5.0, -3.0, 6.0])

    def inp(t, blk):
        blk.u["wheel_cmd"][:] = tau

    r = run_block(b, 0.0, 1e-3, 500, inp)
    work = float(tau @ (r["wheel_angle"][-1] - r["wheel_angle"][0]))
    T = b.model.kinetic_energy()
    assert work > 1.0
    assert abs(T - work) / work < 1e-3, (T, work)
    # the base turned and moved: a real motion, not a trivial one
    assert abs(r["eta"][-1, 2]) > 0.01 and np.hypot(*r["eta"][-1, :2]) > 0.05


def test_payload_and_wrench_act_as_jacobian_transpose():
    """Generalized forces of a payload m (gravity at the tool point) and of a world wrench
    are J_g^T [f; M] with the kinematics module's geometric Jacobian."""
    from mm_cosim.kinematics import kinematics

    kin = kinematics("jr2")
    m = _model("jr2")
    q = np.concatenate([[0.2, 0.1, 0.6], m.spec.home + 0.3])
    m.set_state(q, np.zeros(9))
    f0 = m.rhs()
    Jg = kin.geometric_jacobian(q)
    m.set_payload(2.0)
    f1 = m.rhs()
    assert np.allclose(f1 - f0, Jg.T @ np.array([0, 0, -2.0 * 9.81, 0, 0, 0]), rtol=0, atol=1e-9)
    m.set_payload(0.0)
    w = np.array([10.0, -5.0, 3.0, 1.0, 2.0, -0.5])
    m.set_tip_wrench(w[:3], w[3:])
    f2 = m.rhs()
    assert np.allclose(f2 - f0, Jg.T @ w, rtol=0, atol=1e-9)


def test_payload_changed_at_run_time_is_held_by_velocity_drives():
    """A 2 kg payload appears mid-run: the drives sag briefly, then hold zero rate again."""
    b = _block("jr2", actuator_mode="velocity")

    def inp(t, blk):
        blk.u["payload_mass"][0] = 2.0 if t >= 0.1 else 0.0

    r = run_block(b, 0.0, 1e-3, 600, inp)
    assert np.abs(r["xi"][:100]).max() < 1e-9
    assert np.abs(r["xi"][100:200, 3:]).max() > 1e-4  # it did feel the load
    assert np.abs(r["xi"][-1]).max() < 1e-3


def test_measured_outputs_are_seeded_noise():
    outs = []
    for seed in (7, 7, 8):
        r = run_block(_block("jr2_3r", actuator_mode="velocity", noise_sigma=0.01, noise_seed=seed),
                      0.0, 1e-3, 300)
        outs.append(r)
    e = outs[0]["eta_meas"] - outs[0]["eta"]
    assert np.array_equal(outs[0]["eta_meas"], outs[1]["eta_meas"])
    assert not np.allclose(outs[0]["eta_meas"], outs[2]["eta_meas"])
    assert 0.009 < e.std() < 0.011 and abs(e.mean()) < 0.002
    assert np.array_equal(outs[0]["eta"], outs[2]["eta"])  # the truth does not see the noise


def test_bad_parameters_are_config_errors():
    with pytest.raises(ConfigError, match="actuator_mode"):
        _block("jr2", actuator_mode="speed")
    b = _block("jr2", substeps=0)
    with pytest.raises(ConfigError, match="substeps"):
        b.initialize(0.0)


def test_state_save_restore_reproduces_the_run():
    b = _block("jr2_3r", actuator_mode="velocity", noise_sigma=0.001)
    b.initialize(0.0)
    b.u["wheel_cmd"][:] = [3.0, 1.0, 2.0, -1.0]
    b.u["joint_cmd"][:] = [0.3, -0.2, 0.1]
    for k in range(50):
        b.do_step(k * 1e-3, 1e-3)
    st = b.get_state()
    ref = []
    for k in range(50, 80):
        b.do_step(k * 1e-3, 1e-3)
        ref.append(b.y["eta_meas"].copy())
    b.set_state(st)
    for k, y in zip(range(50, 80), ref):
        b.do_step(k * 1e-3, 1e-3)
        assert np.allclose(b.y["eta_meas"], y, rtol=0, atol=1e-12)


# ---------------------------------------------------------------- FMU through the master
def _single_plant_ssp(folder, block, stop):
    (folder / "SystemStructure.ssd").write_text(textwrap.dedent(f"""\
        <?xml version="1.0" encoding="UTF-8"?>
        <ssd:SystemStructureDescription version="1.0" name="single_plant"
            xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
            xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon">
          <ssd:System name="single_plant">
            <ssd:Elements>
              <ssd:Component name="plant" source="resources/{block}.fmu"
                             type="application/x-fmu-sharedlibrary"/>
            </ssd:Elements>
          </ssd:System>
          <ssd:DefaultExperiment startTime="0.0" stopTime="{stop}"/>
        </ssd:SystemStructureDescription>
        """))
    return folder


def test_zero_command_plant_fmu_stays_at_rest_through_master(tmp_path):
    """jr2_plant FMU (built on demand) run by mm_cosim.cosim.run_ssp with zero commands, in
    velocity mode with gravity: nothing moves (holding-torque start), to 1e-9."""
    from mm_cosim.cosim import run_ssp

    res = run_ssp(_single_plant_ssp(tmp_path, "jr2_plant", 0.3), step=1e-3,
                  params={"plant.actuator_mode": "velocity"})
    assert res.status == "complete"
    c = res.columns
    assert len(c["time"]) == 301
    s = load_spec("jr2")
    eta0 = np.concatenate([np.zeros(3), s.home])
    for i in range(9):
        assert np.abs(c[f"plant.eta[{i + 1}]"] - eta0[i]).max() < 1e-9
        assert np.abs(c[f"plant.xi[{i + 1}]"]).max() < 1e-9
    for i in range(4):
        assert np.abs(c[f"plant.wheel_angle[{i + 1}]"]).max() < 1e-9


def test_hifi_plant_fmu_drives_forward_through_master(tmp_path):
    """jr2_plant_hifi as an FMU through the master: equal wheel speeds 1 rad/s drive it
    straight ahead at about R * 1 rad/s."""
    from mm_cosim.cosim import run_ssp

    params = {"plant.actuator_mode": "velocity"}
    params.update({f"plant.wheel_cmd[{i}]": 1.0 for i in range(1, 5)})
    res = run_ssp(_single_plant_ssp(tmp_path, "jr2_plant_hifi", 0.15), step=1e-3, params=params)
    assert res.status == "complete"
    c = res.columns
    R = load_spec("jr2").wheel_radius
    assert abs(c["plant.xi[1]"][-1] - R) < 0.05 * R
    assert abs(c["plant.xi[2]"][-1]) < 0.01 * R and abs(c["plant.xi[3]"][-1]) < 0.01
    assert np.all(np.isfinite(c["plant.ee_pose[3]"]))


# ---------------------------------------------------------------- high-fidelity plant
@pytest.fixture(scope="module")
def hifi_run():
    """jr2_plant_hifi in velocity mode, wheel speeds B xi_d for a slow combined motion
    (forward, lateral and turning at once), 1.2 s; run once, several claims checked."""
    from plant_models.jr2_hifi import JR2HifiPlant

    b = JR2HifiPlant(actuator_mode="velocity")
    B = b.spec().allocation()
    xi_d = np.array([0.10, -0.05, 0.10])

    def inp(t, blk):
        blk.u["wheel_cmd"][:] = B @ xi_d

    return b, xi_d, run_block(b, 0.0, 1e-3, 1200, inp)


def test_hifi_moves_as_B_predicts_at_low_speed(hifi_run):
    """Rolling-disc mecanum wheels at low speed: the body twist equals B^+ w (within 2 %),
    and the pose follows eta_dot = J1 xi_d."""
    b, xi_d, r = hifi_run
    t = r["time"]
    win = t >= 0.6
    xi_mean = r["xi"][win, :3].mean(axis=0)
    assert np.linalg.norm(xi_mean - xi_d) / np.linalg.norm(xi_d) < 0.02, xi_mean
    # pose over the window against the kinematic prediction (exact for a constant twist)
    e0, e1 = r["eta"][win][0], r["eta"][win][-1]
    T = t[win][-1] - t[win][0]
    th = e0[2] + xi_d[2] * np.array([0.0, T])
    u, v, w = xi_d
    dx = (u * (np.sin(th[1]) - np.sin(th[0])) + v * (np.cos(th[1]) - np.cos(th[0]))) / w
    dy = (-u * (np.cos(th[1]) - np.cos(th[0])) + v * (np.sin(th[1]) - np.sin(th[0]))) / w
    pred = np.array([dx, dy, xi_d[2] * T])
    meas = e1[:3] - e0[:3]
    assert np.linalg.norm(meas - pred) / np.linalg.norm(pred) < 0.02, (meas, pred)


def test_hifi_stands_on_its_wheels_and_holds_the_arm(hifi_run):
    b, xi_d, r = hifi_run
    s = b.spec()
    q = b.model.q()
    # chassis height: d_v minus the static penalty sink (mm), no roll/pitch runaway
    assert abs(q[2] - (s.d_v - b.model.static_sink())) < 2e-3
    assert np.abs(q[4:6]).max() < 0.01
    assert np.abs(r["eta"][-1, 3:] - s.home).max() < 2e-3  # zero joint-rate commands


def test_plant_fmu_state_get_set_through_fmpy(build):
    """fmi2GetFMUstate/fmi2SetFMUstate on the jr2_3r_plant FMU: replaying from a saved
    state reproduces the run exactly, noise included."""
    import fmpy
    from fmpy.fmi2 import FMU2Slave

    path = str(build("jr2_3r_plant"))
    md = fmpy.read_model_description(path)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    f = FMU2Slave(guid=md.guid, unzipDirectory=fmpy.extract(path),
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="p")
    f.instantiate()
    try:
        f.setupExperiment(startTime=0.0)
        f.setInteger([vr["actuator_mode"]], [1])  # an enumeration: 1=velocity, 2=torque
        f.setReal([vr["noise_sigma"]], [0.01])
        f.enterInitializationMode()
        f.exitInitializationMode()
        f.setReal([vr["wheel_cmd[1]"], vr["joint_cmd[1]"]], [2.0, 0.3])
        outs = [vr["eta_meas[4]"], vr["eta[1]"], vr["wheel_angle[1]"]]
        for k in range(50):
            f.doStep(k * 1e-3, 1e-3)
        st = f.getFMUstate()
        runs = []
        for _ in range(2):
            f.setFMUstate(st)
            run = []
            for k in range(50, 70):
                f.doStep(k * 1e-3, 1e-3)
                run.append(f.getReal(outs))
            runs.append(run)
        f.freeFMUstate(st)
        assert np.array_equal(np.array(runs[0]), np.array(runs[1]))
        assert abs(runs[0][-1][1]) > 1e-4  # it moved
    finally:
        f.terminate()
        f.freeInstance()


def _module_in_child(env_module):
    """(stdout, loaded module, whether exudynCPPfast was asked for) of a plant in a fresh Python."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "EXUDYN_MODULE"}
    if env_module is not None:
        env["EXUDYN_MODULE"] = env_module
    code = ("from plant_models.jr2 import JR2Plant; b = JR2Plant(); b.initialize(0.0); import exudyn, sys; "
            "asked = any('exudynCPPfast' in w for w, _ in exudyn._importAttempts); "
            "sys.stderr.write(exudyn._compiledModuleName + ' ' + str(asked))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    mod, asked = r.stderr.strip().splitlines()[-1].split()
    return r.stdout, mod, asked == "True"


def test_plants_select_the_fast_exudyn_module():
    """plant_models.exudyn_module: exudynCPPfast unless EXUDYN_MODULE says otherwise (Exudyn
    loads it on a CPU with AVX2), and Exudyn's import note kept off stdout (FMUs, `--format json`)."""
    from pathlib import Path

    out, mod, asked = _module_in_child(None)
    assert out == "" and asked
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file() and " avx2" in cpuinfo.read_text():
        assert mod == "exudynCPPfast"
    assert _module_in_child("default") == ("", "exudynCPP", False)


def test_state_of_the_wrong_size_raises():
    """exudynCPPfast does not check vector sizes: the model does, before passing a state on."""
    from plant_models.jr2 import JR2Plant

    b = JR2Plant()
    b.initialize(0.0)
    with pytest.raises(ValueError, match="the model has 9"):
        b.model.set_state([0.0] * 3, [0.0] * 3)
