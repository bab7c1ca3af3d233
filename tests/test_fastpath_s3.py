"""The S3 fast paths agree with the plain reference implementations (correctness, not speed).

* :class:`~mm_cosim.kinematics.fast.PinKinematics` (Pinocchio) vs
  :class:`~mm_cosim.kinematics.RobotKinematics`: tool pose, whole-body J in ξ, J̇ ξ, arm alone.
* :func:`~mm_cosim.control.jplus.damped_solve` (LAPACK solves) vs ``damped_pinv`` (SVD).
* J⁺ law and resolved-motion law (both headings): ``fast=True`` vs ``fast=False`` outputs and
  internal state after one step, from the same random state; the fast law both with the C
  kernels (:mod:`mm_cosim.kinematics.native`, ``native=True``) and on Pinocchio alone.
* The C kernels' arm/whole-body FK and J and damped solve vs the references.
* Shape trajectories: ``sample_into`` (scalar) vs ``sample`` (numpy).

1000 random states each, 1e-9 (absolute on O(1) quantities, relative where scaled).
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mm_cosim.control.jplus import (JPlusLaw, damped_pinv, damped_solve, jr2_kinematics, so3_error,
                                    so3_error_scalar)
from mm_cosim.control.resolved_motion import ResolvedMotionController, ResolvedMotionLaw
from mm_cosim.kinematics import RobotKinematics
from mm_cosim.kinematics import native as nat
from mm_cosim.kinematics.fast import PinKinematics
from mm_cosim.robots import load_robot
from mm_cosim.trajectories.shapes import SHAPES, ShapePath

N = 1000
TOL = 1e-9
HAVE_C = nat.lib() is not None
#: the fast law with the C kernels and without (Pinocchio); the kernels need gcc
NATIVE = [pytest.param(True, id="C", marks=pytest.mark.skipif(not HAVE_C, reason="no C compiler")),
          pytest.param(False, id="pinocchio")]


def _eta(rng, rd):
    lo, hi = np.asarray(rd.arm.lower, float), np.asarray(rd.arm.upper, float)
    lo, hi = np.maximum(lo, -2 * np.pi), np.minimum(hi, 2 * np.pi)
    return np.concatenate([rng.uniform(-5, 5, 2), [rng.uniform(-np.pi, np.pi)], rng.uniform(lo, hi)])


def _close(a, b, tol=TOL):
    a, b = np.asarray(a, float), np.asarray(b, float)
    scale = max(1.0, float(np.abs(b).max()))
    assert np.abs(a - b).max() <= tol * scale, (np.abs(a - b).max(), scale)


@pytest.mark.parametrize("robot,yaw", [("jr2", None), ("jr2_3r", None), ("jr2", 0.7)])
def test_compiled_kinematics_agree_with_reference(robot, yaw):
    rd = load_robot(robot)
    if yaw is not None:  # a turned mount and a tool offset, as test_kinematics_agree
        tool = np.eye(4)
        tool[:3, 3] = [0.01, -0.02, 0.05]
        rd = dataclasses.replace(rd, arm=dataclasses.replace(rd.arm, mount_yaw=yaw, tool=tool))
    rk = RobotKinematics(rd)
    pk, pa = PinKinematics(rd), PinKinematics(rd, base=False)
    rng = np.random.default_rng(13)
    for _ in range(N):
        eta = _eta(rng, rd)
        xi = rng.normal(size=rd.dof)
        T = rk.ee_transform(eta)
        p, R, J = pk.fk_jacobian(eta)
        _close(p, T[:3, 3])
        _close(R, T[:3, :3])
        J1 = rk.J1(eta)
        _close(J, rk.geometric_jacobian(eta) @ J1)
        Jd = rk.geometric_jacobian_dot(eta, J1 @ xi) @ J1 + rk.geometric_jacobian(eta) @ rk.J1dot(eta, xi)
        _close(pk.jdot_xi(eta, xi), Jd @ xi)
        pf, Rf = pk.fk(eta)
        _close(pf, T[:3, 3])
        Ta = rk.arm_fk(eta[3:])
        pa_, Ra_, Ja = pa.fk_jacobian(eta[3:])
        _close(pa_, Ta[:3, 3])
        _close(Ra_, Ta[:3, :3])
        F = rk.arm_frames(eta[3:])
        Jref = np.vstack([np.cross(np.array([f[:3, 2] for f in F[1:-1]]), Ta[:3, 3] - np.array([f[:3, 3] for f in F[1:-1]])).T,
                          np.array([f[:3, 2] for f in F[1:-1]]).T])
        _close(Ja, Jref)


def test_damped_solve_equals_svd_pseudo_inverse():
    rng = np.random.default_rng(5)
    n_damped = 0
    for k in range(N):
        J = rng.normal(size=(6, 9) if k % 2 else (6, 6))
        if k % 3 == 0:  # σ_min inside the damping band (and exactly singular now and then)
            U, S, Vt = np.linalg.svd(J, full_matrices=False)
            S[-1] = 0.0 if k % 30 == 0 else rng.uniform(0.0, 0.06)
            J = (U * S) @ Vt
        b = rng.normal(size=6)
        for eps, lam_max in ((0.04, 0.04), (0.02, 0.02), (0.05, 0.02)):
            x, lam = damped_solve(J, b, eps, lam_max)
            Jp, lam_ref = damped_pinv(J, eps, lam_max)
            _close(x, Jp @ b)
            assert abs(lam - lam_ref) <= TOL
            n_damped += lam_ref > 0
    assert n_damped > 300  # the damped branch is exercised, not only the regular one


def test_scalar_so3_error_equals_reference():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(8)
    Rs = Rotation.random(2 * N, random_state=9).as_matrix()
    for k in range(N):
        Ra = Rs[2 * k]
        Rb = Rs[2 * k + 1] if k % 2 else Rotation.from_rotvec(rng.normal(scale=1e-3, size=3)).as_matrix() @ Ra
        _close(so3_error_scalar(Ra.tolist(), Rb.tolist()), so3_error(Ra, Rb))


def _pair(make):
    """(fast law, reference law) on separate kinematics objects (the IK state is per object)."""
    k1, _, rd = jr2_kinematics("jr2")
    k2, _, _ = jr2_kinematics("jr2")
    return make(k1, True), make(k2, False), rd


@pytest.mark.parametrize("native", NATIVE)
def test_jplus_fast_equals_reference(native):
    fast, ref, rd = _pair(lambda kin, f: JPlusLaw(kin, k=5.0, fast=f, native=native if f else False))
    assert fast.native is native and not ref.native
    rng = np.random.default_rng(21)
    n_damped = 0
    for k in range(N):
        eta = _eta(rng, rd)
        if k % 4 == 0:  # wrist (θ5 = 0) and elbow (θ3 = 0) near singular: the damped branch
            eta[7] = rng.uniform(-0.03, 0.03)
            eta[5] = rng.uniform(-0.03, 0.03)
        near = eta + rng.normal(scale=0.05, size=9)
        pose_d = ref.kin.pose(near)
        vel_d = rng.normal(size=6)
        xi_f = fast(pose_d, vel_d, eta)
        xi_r = ref(pose_d, vel_d, eta)
        _close(xi_f, xi_r)
        assert abs(fast.last_lambda - ref.last_lambda) <= TOL
        _close(fast.p_ee, ref.p_ee)
        n_damped += ref.last_lambda > 0
    assert n_damped > 10  # some states inside the damping band


def _resolved_states(heading, rd, rng, n):
    """n law states (internal state + inputs) from runs of the law along random shapes
    (ideal velocity loop, h = 10 ms), so the warm IK starts where it does in a run."""
    kin, _, _ = jr2_kinematics("jr2")
    law = ResolvedMotionLaw(kin, lam=3.0, R_min=0.705, heading=heading)
    out = []
    h = 0.01
    per = n // 4
    for shape in ("eight", "circle", "infinity", "cubic"):
        eta = np.r_[rng.uniform(-1, 1, 2), rng.uniform(-np.pi, np.pi), rd.arm.home]
        size = (rng.uniform(0.3, 1.0), rng.uniform(0.3, 0.8), rng.uniform(0.0, 0.15))
        path = ShapePath(shape, duration=rng.uniform(8, 20), t_start=0.2, size=size,
                         rot_amp=tuple(rng.uniform(0, 0.1, 3)), home=kin.pose(eta))
        law.reset()
        picks = set(rng.choice(np.arange(1, int(path.duration / h)), per, replace=False).tolist())
        for k in range(int(path.duration / h) + 30):
            pd, vd, _ = path.sample(k * h)
            if k in picks:
                out.append(dict(pose_d=pd, vel_d=vd, eta=eta + rng.normal(scale=0.01, size=9),
                                pv=law.pv.copy(), th=law.th, qd=law.qd.copy(), moved=law.moved))
            xi = law(pd, vd, eta, h)
            c_, s_ = np.cos(eta[2]), np.sin(eta[2])
            eta = eta + h * np.r_[c_ * xi[0] - s_ * xi[1], s_ * xi[0] + c_ * xi[1], xi[2:]]
    return out


@pytest.mark.parametrize("native", NATIVE)
@pytest.mark.parametrize("heading", [0, 1])
def test_resolved_motion_fast_equals_reference(heading, native):
    mk = lambda kin, f: ResolvedMotionLaw(kin, lam=3.0, R_min=0.705, heading=heading, fast=f,  # noqa: E731
                                          native=native if f else False)
    fast, ref, rd = _pair(mk)
    assert fast.native is native and not ref.native
    rng = np.random.default_rng(34 + heading)
    states = _resolved_states(heading, rd, rng, N)
    assert len(states) == N
    n_cold = 0
    for k, st in enumerate(states):
        pose_d, vel_d = st["pose_d"].copy(), st["vel_d"].copy()
        if k % 10 == 0:  # a jump of the target: the closed form / branch guard decides
            pose_d += rng.normal(scale=0.2, size=6)
        if k % 7 == 0:
            vel_d[:2] *= 1e-4  # at rest (line of sight: heading held)
        started = k % 50 != 0
        for law in (fast, ref):
            law.started = started
            law.pv, law.th, law.moved = st["pv"].copy(), st["th"], st["moved"]
            law.qd, law.qd_dot = st["qd"].copy(), np.zeros(6)
        sw0 = ref.kin.arm.switch_refused
        xi_f = fast(pose_d, vel_d, st["eta"], 1e-2)
        xi_r = ref(pose_d, vel_d, st["eta"], 1e-2)
        n_cold += ref.kin.arm.switch_refused != sw0
        _close(fast.eta_d, ref.eta_d)
        _close(xi_f, xi_r)
        _close(fast.qd_dot, ref.qd_dot)
        _close(fast.pv, ref.pv)
        assert abs(fast.th - ref.th) <= TOL and fast.moved == ref.moved
        assert fast.kin.arm.switch_refused == ref.kin.arm.switch_refused
    assert n_cold > 0  # the branch-switch guard was exercised too


@pytest.mark.parametrize("law", ["resolved", "jplus"])
def test_controller_block_fast_equals_reference(law):
    """Block level (ports, ee_vehicle_dist from the compiled FK) on a short eight: the C
    kernels, the Pinocchio path and the reference law, driven by the reference's commands."""
    from mm_cosim.control.jplus import JPlusController

    blocks = []
    for fast, native in ((False, False), (True, False)) + (((True, True),) if HAVE_C else ()):
        c = ResolvedMotionController(R_min=0.705) if law == "resolved" else JPlusController()
        c.initialize(0.0)
        c.law.fast = fast
        if not native:
            c.law.native = False
        assert c.law.native is native
        blocks.append(c)
    _, _, rd = jr2_kinematics("jr2")
    eta = eta0 = np.r_[0.0, 0.0, 0.0, rd.arm.home]
    home = blocks[0].kin.pose(eta)
    path = ShapePath("eight", duration=4.0, t_start=0.1, size=(0.8, 0.6, 0.1), rot_amp=(0.05, 0.05, 0.1), home=home)
    h = 0.01
    for k in range(450):
        pd, vd, _ = path.sample(k * h)
        for c in blocks:
            c.u["pose_d"][:], c.u["vel_d"][:], c.u["eta"][:] = pd, vd, eta
            c.do_step(k * h, h)
        for c in blocks[1:]:
            for name in blocks[0].y:
                _close(c.y[name], blocks[0].y[name])
        xi = blocks[0].y["xi_cmd"]
        c_, s_ = np.cos(eta[2]), np.sin(eta[2])
        eta = eta + h * np.r_[c_ * xi[0] - s_ * xi[1], s_ * xi[0] + c_ * xi[1], xi[2:]]
    assert np.linalg.norm(eta - eta0) > 0.02  # the robot moved


@pytest.mark.skipif(not HAVE_C, reason="no C compiler")
@pytest.mark.parametrize("robot,yaw", [("jr2", None), ("jr2_3r", None), ("jr2", 0.7)])
def test_c_kernel_kinematics_and_solve_agree_with_reference(robot, yaw):
    """The kernels' arm FK/J (chain read from Pinocchio), whole-body FK/J and damped solve."""
    rd = load_robot(robot)
    if yaw is not None:
        tool = np.eye(4)
        tool[:3, 3] = [0.01, -0.02, 0.05]
        rd = dataclasses.replace(rd, arm=dataclasses.replace(rd.arm, mount_yaw=yaw, tool=tool))
    rk = RobotKinematics(rd)
    L = nat.lib()
    ch = nat.chain_of(PinKinematics(rd, base=False))
    geo = np.array([rd.arm.L_v, rd.arm.d_1, rd.d_v, rd.arm.mount_yaw])
    n = rd.arm.n
    R, p, Ja, Jw = np.zeros(9), np.zeros(3), np.zeros((6, n)), np.zeros((6, 3 + n))
    ptr = lambda a: a.ctypes.data  # noqa: E731
    rng = np.random.default_rng(17)
    for _ in range(N):
        eta = _eta(rng, rd)
        q = np.ascontiguousarray(eta[3:])
        L.mm_arm_fkj(ptr(ch), ptr(q), ptr(R), ptr(p), ptr(Ja))
        Ta = rk.arm_fk(q)
        _close(p, Ta[:3, 3])
        _close(R.reshape(3, 3), Ta[:3, :3])
        F = rk.arm_frames(q)
        z = np.array([f[:3, 2] for f in F[1:-1]])
        o = np.array([f[:3, 3] for f in F[1:-1]])
        _close(Ja, np.vstack([np.cross(z, Ta[:3, 3] - o).T, z.T]))
        L.mm_wb_fkj(ptr(ch), ptr(geo), ptr(eta), ptr(R), ptr(p), ptr(Jw))
        T = rk.ee_transform(eta)
        _close(p, T[:3, 3])
        _close(R.reshape(3, 3), T[:3, :3])
        _close(Jw, rk.geometric_jacobian(eta) @ rk.J1(eta))
    x, lam = np.zeros(9), np.zeros(1)
    n_damped = 0
    for k in range(N):
        J = np.ascontiguousarray(rng.normal(size=(6, 9) if k % 2 else (6, 6)))
        if k % 3 == 0:  # σ_min in the damping band
            U, S, Vt = np.linalg.svd(J, full_matrices=False)
            S[-1] = rng.uniform(1e-6, 0.06)
            J = np.ascontiguousarray((U * S) @ Vt)
        b = rng.normal(size=6)
        for eps, lam_max in ((0.04, 0.04), (0.02, 0.02), (0.05, 0.02)):
            rc = L.mm_dsolve(ptr(J), J.shape[1], ptr(b), eps, lam_max, ptr(x), ptr(lam))
            assert rc == 0
            Jp, lam_ref = damped_pinv(J, eps, lam_max)
            _close(x[:J.shape[1]], Jp @ b)
            assert abs(lam[0] - lam_ref) <= TOL
            n_damped += lam_ref > 0
    assert n_damped > 300


def test_heading_parameter_is_an_integer_enumeration():
    from mm_cosim.errors import ConfigError

    spec = ResolvedMotionController.param_spec("heading")
    assert spec.kind is int and spec.start == 0
    kin, _, _ = jr2_kinematics("jr2")
    for bad in (2, -1, True):
        with pytest.raises(ConfigError, match="heading"):
            ResolvedMotionLaw(kin, R_min=0.705, heading=bad)


@pytest.mark.parametrize("shape", SHAPES)
def test_shape_sample_into_equals_sample(shape):
    home = np.array([0.9, 0.05, 0.8, 0.3, 1.2, -0.4])
    P = ShapePath(shape, duration=20.0, t_start=1.0, size=(1.2, 0.6, 0.1), rot_amp=(0.1, 0.08, 0.3),
                  home=home, corner_radius=0.25)
    rng = np.random.default_rng(55)
    out = np.empty((3, 6))
    outc = [np.empty(6) for _ in range(3)]
    use_c = P.native() is not None
    assert use_c == (HAVE_C and shape != "square")
    for t in rng.uniform(-1.0, 23.0, N):
        P.sample_into(t, out[0], out[1], out[2])
        for got, ref in zip(out, P.sample(t)):
            _close(got, ref, 1e-12)
        if use_c:  # the C kernel: the same operations as sample_into
            P.sample_c(t, *outc)
            for got, ref in zip(outc, out):
                _close(got, ref, 1e-12)


@pytest.mark.skipif(not HAVE_C, reason="no C compiler")
def test_s2_eight_trajectory_block_c_equals_python():
    from mm_cosim.trajectories.s1s2 import S2Trajectory

    kw = dict(home=(0.9, 0.05, 0.8, 0.3, 1.2, -0.4), size=(0.6, 0.4, 0.1), duration=20.0, t_start=1.0)
    fast, py = S2Trajectory(**kw), S2Trajectory(**kw)
    py.native = False
    fast.initialize(0.0)
    py.initialize(0.0)
    assert fast._ctx is not None and py._ctx is None
    rng = np.random.default_rng(56)
    for t in rng.uniform(-1.0, 23.0, N):
        fast.do_step(t, 1e-3)
        py.do_step(t, 1e-3)
        for name in py.y:
            _close(fast.y[name], py.y[name], 1e-12)


def test_native_laws_switch_off_by_environment():
    """MM_COSIM_NATIVE_LAWS=0: no kernels, every law on its Python fast path (same ports)."""
    import os
    import subprocess
    import sys

    code = ("from mm_cosim.kinematics import native as n\n"
            "from mm_cosim.control.resolved_motion import ResolvedMotionController\n"
            "from mm_cosim.control.backstepping import AdaptiveBacksteppingController\n"
            "from mm_cosim.trajectories.shapes import ShapeTrajectory\n"
            "c = ResolvedMotionController(R_min=0.705); c.initialize(0.0); c.do_step(0.0, 0.01)\n"
            "a = AdaptiveBacksteppingController(); a.initialize(0.0); a.do_step(0.0, 0.01)\n"
            "s = ShapeTrajectory(); s.initialize(0.0)\n"
            "print(n.lib() is None, c.law.native, a._nat, s._c)\n")
    env = dict(os.environ, MM_COSIM_NATIVE_LAWS="0")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["True", "False", "False", "False"]
