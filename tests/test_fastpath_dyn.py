"""Fast paths of the dynamic (torque-level) laws against their plain reference forms.

Correctness only (no timing): at 1000 random states each, the one-pass Pinocchio terms
(:class:`mm_cosim.dynamics.FastTerms`) equal the per-quantity :class:`NominalModel`
methods, and every fast law (S1 NPID with/without estimator, LPID, CTC; S2 backstepping,
adaptive backstepping + observer; S4 double loop) gives the reference law's generalized
force to 1e-9 (relative to max(1, |σ|)) over a sequence of calls, with the integrator /
observer states carried along and equal at the end.
"""
import numpy as np
import pytest

from mm_cosim.control.backstepping import BacksteppingLaw, ReferenceBacksteppingLaw
from mm_cosim.control.ctc import CTCLaw, ReferenceCTCLaw
from mm_cosim.control.double_loop import DoubleLoopLaw, ReferenceDoubleLoopLaw
from mm_cosim.control.dynctrl import MecanumAllocation, ReferenceTerms, terms_of
from mm_cosim.control.jplus import jr2_kinematics
from mm_cosim.control.lpid import LPIDLaw, ReferenceLPIDLaw
from mm_cosim.control.npid import NPIDLaw, ReferenceNPIDLaw
from mm_cosim.dynamics import FastTerms, NominalModel
from mm_cosim.kinematics.robot import RobotKinematics

N = 1000
TOL = 1e-9


def _close(a, b, what):
    a, b = np.asarray(a, float), np.asarray(b, float)
    scale = max(1.0, float(np.abs(b).max()))
    err = float(np.abs(a - b).max())
    assert err <= TOL * scale, f"{what}: |fast - reference| = {err:.3g} (scale {scale:.3g})"


def _state(rng, desc):
    """Random (η, ξ) around the arm's home (±1 rad), base anywhere, any heading."""
    n = desc.n_arm
    home = np.asarray(desc.arm.home, float)[:n]
    eta = np.r_[rng.uniform(-2, 2, 2), rng.uniform(-np.pi, np.pi), home + rng.uniform(-1, 1, n)]
    xi = np.r_[rng.uniform(-1, 1, 3), rng.uniform(-1.5, 1.5, n)]
    return eta, xi


@pytest.fixture(scope="module")
def nm3():
    return NominalModel("jr2_3r", param_error=0.1)


@pytest.mark.parametrize("robot,rows", [("jr2_3r", "position"), ("jr2", "twist")])
def test_fast_terms_equal_the_nominal_model_methods(robot, rows):
    nm = NominalModel(robot, param_error=0.1, seed=3)   # per-body factors: the merged base body too
    kin = RobotKinematics(nm.desc)
    wb = jr2_kinematics(robot)[0]
    f = nm.fast(rows)
    rng = np.random.default_rng(1)
    for _ in range(N):
        eta, xi = _state(rng, nm.desc)
        f.update(eta, xi, pose=True)
        M = nm.M(eta)
        _close(f.M, M, "M")
        _close(f.h, nm.n(eta, xi) + nm.g(eta), "n + g")
        if rows == "position":
            _close(f.J, nm.J(eta)[:3], "J")
            _close(f.Jd, nm.Jdot(eta, xi)[:3], "J-dot")
        else:
            _close(f.J, wb.jacobian(eta), "J (EE twist)")
            # J-dot: the geometric rows along ξ, from our own chain (RobotKinematics)
            ed = kin.J1(eta) @ xi
            Jgd = kin.geometric_jacobian_dot(eta, ed) @ kin.J1(eta) + kin.geometric_jacobian(eta) @ kin.J1dot(eta, xi)
            _close(f.Jd, Jgd, "J-dot (EE twist)")
        T = kin.ee_transform(eta)
        _close(f.p, T[:3, 3], "EE position")
        _close(f.R, T[:3, :3], "EE rotation")
        x = rng.normal(size=nm.dof)
        _close(f.solve_M(x), np.linalg.solve(M, x), "M^-1 x")


def test_fast_terms_follow_a_payload_change():
    nm = NominalModel("jr2_3r")
    f = nm.fast()
    eta, xi = _state(np.random.default_rng(2), nm.desc)
    f.update(eta, xi)
    M0 = f.M.copy()
    nm.set_payload(2.0)
    f.update(eta, xi)
    assert np.abs(f.M - M0).max() > 1e-3
    _close(f.M, nm.M(eta), "M with payload")
    _close(f.h, nm.n(eta, xi) + nm.g(eta), "n + g with payload")


def test_models_without_fast_terms_use_the_reference_terms(nm3):
    class Plain:  # only the NominalModelLike protocol
        M, n, g, J, Jdot = nm3.M, nm3.n, nm3.g, nm3.J, nm3.Jdot

    assert isinstance(terms_of(nm3), FastTerms)
    assert isinstance(terms_of(Plain()), ReferenceTerms)
    _compare(BacksteppingLaw(Plain(), 3.0, 3.0, 3.0), ReferenceBacksteppingLaw(nm3, 3.0, 3.0, 3.0),
             nm3, n=100, observer=True)


def _compare(fast, ref, nm, n=N, observer=False, seed=0):
    """σ of both laws over ``n`` random calls; integrators/observers advance in both."""
    rng = np.random.default_rng(seed)
    fast.reset()
    ref.reset()
    kin = RobotKinematics(nm.desc)
    moved = 0.0
    for k in range(n):
        eta, xi = _state(rng, nm.desc)
        mu = kin.mu(eta)
        x_d = mu + rng.uniform(-0.05, 0.05, 3)
        v_d, a_d = rng.uniform(-0.3, 0.3, 3), rng.uniform(-1, 1, 3)
        h = 1e-3
        s_ref = ref.sigma(x_d, v_d, a_d, eta, xi, mu, h)
        s_fast = fast.sigma(x_d, v_d, a_d, eta, xi, mu, h)
        _close(s_fast, s_ref, f"sigma at call {k}")
        if observer:
            applied = s_ref + rng.normal(0.0, 5.0, s_ref.shape)   # saturation, say
            ref.applied(applied)
            fast.applied(applied)
        moved = max(moved, float(np.abs(s_ref).max()))
    assert moved > 1.0  # the laws really produced forces
    st_f, st_r = fast.state(), ref.state()
    assert st_f.keys() == st_r.keys()
    for key in st_r:
        _close(st_f[key], st_r[key], f"state {key}")
    return st_r


LAWS = {
    "npid_estimator": (NPIDLaw, ReferenceNPIDLaw, dict(Gamma=3.0, Kc=20.0, gamma=1.2, Ko=20.0)),
    "npid": (NPIDLaw, ReferenceNPIDLaw, dict(Gamma=3.0, Kc=20.0, gamma=1.2, Ko=0.0)),
    "lpid": (LPIDLaw, ReferenceLPIDLaw, dict(Gamma=3.0, Kc=20.0)),
    "ctc": (CTCLaw, ReferenceCTCLaw, dict(Gamma=3.0)),
}


@pytest.mark.parametrize("name", LAWS)
def test_s1_fast_laws_equal_the_reference(nm3, name):
    fast_cls, ref_cls, kw = LAWS[name]
    st = _compare(fast_cls(nm3, **kw), ref_cls(nm3, **kw), nm3)
    if name != "ctc":
        assert np.abs(st["int_chi"]).max() > 0  # the integrators were exercised


@pytest.mark.parametrize("K3", [0.0, 3.0])
def test_s2_fast_backstepping_equals_the_reference(nm3, K3):
    st = _compare(BacksteppingLaw(nm3, 3.0, 3.0, K3), ReferenceBacksteppingLaw(nm3, 3.0, 3.0, K3), nm3,
                  observer=K3 > 0)
    if K3:
        assert np.abs(st["x3"]).max() > 0


def test_s4_fast_double_loop_equals_the_reference():
    """Fast J-dot is exact (Pinocchio); the reference's central difference agrees to ~1e-10."""
    kin, _, rd = jr2_kinematics("jr2")
    nm = NominalModel("jr2", param_error=0.1)
    fast = DoubleLoopLaw(kin, nm, 3.0, 10.0, 10.0, inertia_floor=2e-3)
    ref = ReferenceDoubleLoopLaw(kin, nm, 3.0, 10.0, 10.0, inertia_floor=2e-3)
    assert fast._T is not None
    rng = np.random.default_rng(5)
    for k in range(N):
        eta, xi = _state(rng, rd)
        pose = kin.pose(eta)
        pose_d = pose + np.r_[rng.uniform(-0.05, 0.05, 3), rng.uniform(-0.1, 0.1, 3)]
        vel_d, acc_d = rng.uniform(-0.3, 0.3, 6), rng.uniform(-1, 1, 6)
        s_ref = ref.sigma(pose_d, vel_d, acc_d, eta, xi)
        s_fast = fast.sigma(pose_d, vel_d, acc_d, eta, xi)
        _close(s_fast, s_ref, f"sigma at call {k}")
        _close(fast.d_hat, ref.d_hat, "d_hat")
        _close(fast.e2, ref.e2, "e2")
        applied = s_ref + rng.normal(0.0, 5.0, 9)
        ref.observe(applied, 0.01)
        fast.observe(applied, 0.01)
    _close(fast.z, ref.z, "observer z")


def test_list_allocation_equals_the_array_allocation():
    from mm_cosim.kinematics.mecanum import allocation_matrix

    al = MecanumAllocation(allocation_matrix(0.127, 0.2225, 0.2045), 10.0, np.array([50.0, 40.0, 5.0]),
                           health=(1.0, 0.0, 1.0, 1.0))
    rng = np.random.default_rng(7)
    for _ in range(N):
        s = rng.normal(0.0, 30.0, 6)
        tw, tj = al.wheel_joint(s)
        tw_l, tj_l = al.wheel_joint_list(s.tolist())
        _close(tw_l, tw, "wheel torques")
        _close(tj_l, tj, "joint torques")
        _close(al.applied_list(tw_l, tj_l), al.applied(tw, tj), "applied sigma")
    assert max(abs(x) for x in tw_l) <= 10.0


def test_demo_pid_scalar_clamp_equals_the_numpy_form():
    """The demo PID (scalar clamp) against the same law written with np.clip."""
    from mm_cosim.control.pid import PID

    rng = np.random.default_rng(11)
    pid = PID(kp=40.0, ki=20.0, kd=8.0, u_max=30.0)
    pid.u["y"][0] = 0.1
    pid.initialize(0.0)
    integral, y_prev, h = 0.0, 0.1, 1e-3
    saturated = 0
    for _ in range(N):
        r, y = rng.uniform(-2, 2), rng.uniform(-2, 2)
        pid.u["r"][0], pid.u["y"][0] = r, y
        pid.do_step(0.0, h)
        e = r - y
        u = 40.0 * e + 20.0 * (integral + e * h) - 8.0 * (y - y_prev) / h
        y_prev = y
        if abs(u) < 30.0:
            integral += e * h
        want = float(np.clip(u, -30.0, 30.0))
        saturated += abs(want) == 30.0
        _close(pid.y["u"][0], want, "PID output")
    assert 0 < saturated < N


def _block_cases():
    from mm_cosim.control.backstepping import AdaptiveBacksteppingController, BacksteppingController
    from mm_cosim.control.ctc import CTCController
    from mm_cosim.control.lpid import LPIDController
    from mm_cosim.control.npid import NPIDController, NPIDEstimatorController

    return {
        "backstepping": (BacksteppingController, lambda m, p: ReferenceBacksteppingLaw(m, p["K1"], p["K2"], 0.0)),
        "adaptive_backstepping": (AdaptiveBacksteppingController,
                                  lambda m, p: ReferenceBacksteppingLaw(m, p["K1"], p["K2"], p["K3"])),
        "ctc": (CTCController, lambda m, p: ReferenceCTCLaw(m, p["Gamma"], p["k_null"])),
        "lpid": (LPIDController, lambda m, p: ReferenceLPIDLaw(m, p["Gamma"], p["Kc"], p["k_null"])),
        "npid": (NPIDController, lambda m, p: ReferenceNPIDLaw(m, p["Gamma"], p["Kc"], p["gamma"], 0.0, p["k_null"])),
        "npid_estimator": (NPIDEstimatorController,
                           lambda m, p: ReferenceNPIDLaw(m, p["Gamma"], p["Kc"], p["gamma"], p["Ko"], p["k_null"])),
    }


@pytest.mark.parametrize("name", ["backstepping", "adaptive_backstepping", "ctc", "lpid", "npid", "npid_estimator"])
def test_dynamic_blocks_c_kernel_equal_python_and_reference(name):
    """The S1/S2 blocks' one-call C step (law, allocation and, adaptive, the observer update
    with the applied force) against the same block on the Python fast law and against the
    reference law + array allocation, over 1000 random steps with the integrator / observer
    state carried (saturation hit); the states equal at the end."""
    from mm_cosim.kinematics import native as nat

    cls, make_ref = _block_cases()[name]
    blocks = []
    for native in ((True, False) if nat.lib() is not None else (False,)):
        b = cls(tau_wheel_max=15.0)
        b.native = native
        b.initialize(0.0)
        assert b._nat is native
        blocks.append(b)
    ref_b = blocks[-1]
    model = ref_b.law.model
    ref = make_ref(model, ref_b.p)
    ref.reset()
    al = ref_b.alloc
    observer = getattr(ref, "observer", None) is not None
    kin = RobotKinematics(model.desc)
    rng = np.random.default_rng(23)
    sat = 0
    for k in range(N):
        eta, xi = _state(rng, model.desc)
        mu = kin.mu(eta)
        pose_d = np.r_[mu + rng.uniform(-0.05, 0.05, 3), np.zeros(3)]
        vel_d = np.r_[rng.uniform(-0.3, 0.3, 3), np.zeros(3)]
        acc_d = np.r_[rng.uniform(-1, 1, 3), np.zeros(3)]
        ee = np.r_[mu, np.zeros(3)]
        for b in blocks:
            for port, v in (("pose_d", pose_d), ("vel_d", vel_d), ("acc_d", acc_d), ("eta", eta), ("xi", xi),
                            ("ee_pose", ee)):
                b.u[port][:] = v
            b.do_step(k * 1e-3, 1e-3)
        s = ref.sigma(pose_d[:3], vel_d[:3], acc_d[:3], eta, xi, mu, 1e-3)
        tw, tj = al.wheel_joint(s)
        if observer:
            ref.applied(al.applied(tw, tj))
        sat += bool(np.any(np.abs(tw) >= 15.0))
        for b in blocks:
            _close(b.y["wheel_cmd"], tw, f"wheel torques at step {k}")
            _close(b.y["joint_cmd"], tj, f"joint torques at step {k}")
    assert 0 < sat < N
    st_r = ref.state()
    for b in blocks:
        st = b.law.state()
        assert st.keys() == st_r.keys()
        for key in st_r:
            _close(st[key], st_r[key], f"state {key}")
    if st_r:
        assert max(np.abs(np.asarray(v)).max() for v in st_r.values()) > 0


def test_s4_double_loop_block_c_kernel_equals_python_and_reference():
    """The S4 block's one-call C step (law, allocation, observer update) against the block on
    the Python fast law and the reference law + array allocation, 1000 random steps."""
    from mm_cosim.control.double_loop import DoubleLoopController
    from mm_cosim.kinematics import native as nat

    blocks = []
    for native in ((True, False) if nat.lib() is not None else (False,)):
        b = DoubleLoopController(param_error=0.1, wheel_torque_max=20.0)
        b.native = native
        b.initialize(0.0)
        assert b._nat is native
        blocks.append(b)
    p = blocks[-1].p
    kin, _, rd = jr2_kinematics("jr2")
    ref = ReferenceDoubleLoopLaw(kin, blocks[-1].law.model, p["K1"], p["K2"], p["K3"], p["inertia_floor"])
    al = blocks[-1].alloc
    rng = np.random.default_rng(29)
    sat = 0
    for k in range(N):
        eta, xi = _state(rng, rd)
        pose = kin.pose(eta)
        pose_d = pose + np.r_[rng.uniform(-0.05, 0.05, 3), rng.uniform(-0.1, 0.1, 3)]
        vel_d, acc_d = rng.uniform(-0.3, 0.3, 6), rng.uniform(-1, 1, 6)
        for b in blocks:
            for port, v in (("pose_d", pose_d), ("vel_d", vel_d), ("acc_d", acc_d), ("eta", eta), ("xi", xi)):
                b.u[port][:] = v
            b.do_step(k * 0.01, 0.01)
        s = ref.sigma(pose_d, vel_d, acc_d, eta, xi)
        tw, tj = al.wheel_joint(s)
        ref.observe(al.applied(tw, tj), 0.01)
        sat += bool(np.any(np.abs(tw) >= 20.0))
        for b in blocks:
            _close(b.y["wheel_cmd"], tw, f"wheel torques at step {k}")
            _close(b.y["joint_cmd"], tj, f"joint torques at step {k}")
            _close(b.y["dist_est"], ref.d_hat, f"d_hat at step {k}")
            _close(b.y["e1_norm"], [np.linalg.norm(ref.e1)], f"e1 norm at step {k}")
    assert 0 < sat < N
    for b in blocks:
        st = b.get_state()["_law"]
        _close(st["z"], ref.z, "observer z")
        _close(st["M_prev"], ref.M_prev, "M_prev")
        _close(b.law.e2, ref.e2, "e2")
