"""S1/S2 control laws in-process on a small rigid-body model (Pinocchio), no FMI.

The toy: planar base (x, y prismatic, yaw) + 3R arm (yaw, pitch, pitch), point-ish links.
Truth = toy with a 2 kg payload at the end-effector, viscous friction and a constant
EE force; the controllers get the toy with every inertia +10 % and no payload (their
nominal model). Lyapunov-style checks: the position error decreases from a perturbed
start, and the laws with integral action / observer remove the steady error.
"""
import numpy as np
import pinocchio as pin
import pytest

from mm_cosim.control.backstepping import BacksteppingLaw
from mm_cosim.control.ctc import CTCLaw
from mm_cosim.control.disturbance_observer import NonlinearDisturbanceObserver
from mm_cosim.control.dynctrl import MecanumAllocation, pinv_dot, sig_pow
from mm_cosim.control.lpid import LPIDLaw
from mm_cosim.control.npid import NPIDLaw
from mm_cosim.kinematics.mecanum import allocation_matrix


def _toy(scale=1.0, payload=0.0):
    m = pin.Model()
    eye = pin.SE3.Identity()

    def body(j, mass, com, inert):
        m.appendBodyToJoint(j, pin.Inertia(mass * scale, np.array(com, float), np.diag(inert) * scale), eye)

    def at(x, y, z):
        return pin.SE3(np.eye(3), np.array([x, y, z], float))

    jx = m.addJoint(0, pin.JointModelPX(), eye, "x")
    body(jx, 1e-3, [0, 0, 0], [1e-6] * 3)
    jy = m.addJoint(jx, pin.JointModelPY(), eye, "y")
    body(jy, 1e-3, [0, 0, 0], [1e-6] * 3)
    jp = m.addJoint(jy, pin.JointModelRZ(), eye, "psi")
    body(jp, 60.0, [0, 0, 0], [2.0, 3.0, 4.0])
    j1 = m.addJoint(jp, pin.JointModelRZ(), at(0.3, 0, 0.4), "th1")
    body(j1, 4.0, [0, 0, 0.05], [0.02] * 3)
    j2 = m.addJoint(j1, pin.JointModelRY(), at(0, 0, 0.1), "th2")
    body(j2, 8.0, [0.2, 0, 0], [0.01, 0.1, 0.1])
    j3 = m.addJoint(j2, pin.JointModelRY(), at(0.4, 0, 0), "th3")
    body(j3, 3.0, [0.18, 0, 0], [0.005, 0.04, 0.04])
    if payload:
        m.appendBodyToJoint(j3, pin.Inertia(payload, np.array([0.37, 0, 0]), np.eye(3) * 1e-4), eye)
    m.addFrame(pin.Frame("ee", j3, 0, at(0.37, 0, 0), pin.FrameType.OP_FRAME))
    return m


class Toy:
    """Implements the nominal-model interface of mm_cosim.control.dynctrl (qd = q_dot here)."""

    def __init__(self, scale=1.0, payload=0.0):
        self.m = _toy(scale, payload)
        self.d = self.m.createData()
        self.fid = self.m.getFrameId("ee")

    def M(self, q):
        M = pin.crba(self.m, self.d, q)
        return np.triu(M) + np.triu(M, 1).T

    def g(self, q):
        return pin.computeGeneralizedGravity(self.m, self.d, q).copy()

    def n(self, q, qd):
        return pin.rnea(self.m, self.d, q, qd, np.zeros(6)) - self.g(q)

    def fk(self, q):
        pin.framesForwardKinematics(self.m, self.d, q)
        return self.d.oMf[self.fid].translation.copy()

    def J(self, q):
        return pin.computeFrameJacobian(self.m, self.d, q, self.fid, pin.LOCAL_WORLD_ALIGNED)[:3].copy()

    def Jdot(self, q, qd):
        pin.computeJointJacobiansTimeVariation(self.m, self.d, q, qd)
        return pin.getFrameJacobianTimeVariation(self.m, self.d, self.fid, pin.LOCAL_WORLD_ALIGNED)[:3].copy()

    def aba(self, q, qd, tau):
        return pin.aba(self.m, self.d, q, qd, tau).copy()


Q0 = np.array([0.0, 0.0, 0.0, 0.0, -0.6, 1.2])
F_EE = np.array([5.0, -5.0, 5.0])  # constant EE force (N), unknown to the controllers


def simulate(law, T=4.0, h=1e-3, moving=False, payload=2.0, friction=2.0):
    """Semi-implicit Euler on the truth; command held over each step. Returns |e|(t)."""
    truth = Toy(1.0, payload)
    q, qd = Q0.copy(), np.zeros(6)
    target = truth.fk(q) + np.array([0.05, -0.04, 0.03])  # perturbed start: 7 cm error
    law.reset()
    errs = []
    w = 1.0
    for k in range(int(round(T / h))):
        t = k * h
        if moving:
            c, s = np.cos(w * t), np.sin(w * t)
            xd = target + 0.1 * np.array([s, 1 - c, 0.5 * s])
            vd = 0.1 * w * np.array([c, s, 0.5 * c])
            ad = 0.1 * w * w * np.array([-s, c, -0.5 * s])
        else:
            xd, vd, ad = target, np.zeros(3), np.zeros(3)
        mu = truth.fk(q)
        errs.append(np.linalg.norm(xd - mu))
        sigma = law.sigma(xd, vd, ad, q, qd, mu, h)
        if hasattr(law, "applied"):
            law.applied(sigma)
        tau = sigma + truth.J(q).T @ F_EE - friction * qd
        qd = qd + h * truth.aba(q, qd, tau)
        q = q + h * qd
    return np.array(errs)


NOMINAL = Toy(1.1, 0.0)  # +10 % inertial error, payload unknown
LAWS = {
    "npid_estimator": lambda: NPIDLaw(NOMINAL, Gamma=3, Kc=20, gamma=1.2, Ko=20),
    "npid": lambda: NPIDLaw(NOMINAL, Gamma=3, Kc=20, gamma=1.2, Ko=0),
    "lpid": lambda: LPIDLaw(NOMINAL, Gamma=3, Kc=20),
    "ctc": lambda: CTCLaw(NOMINAL, Gamma=3),
    "backstepping": lambda: BacksteppingLaw(NOMINAL, 3, 3, 0),
    "adaptive_backstepping": lambda: BacksteppingLaw(NOMINAL, 3, 3, 3),
}


@pytest.fixture(scope="module")
def runs():
    return {name: (simulate(make()), simulate(make(), moving=True)) for name, make in LAWS.items()}


@pytest.mark.parametrize("name", ["npid_estimator", "npid", "lpid", "adaptive_backstepping"])
def test_error_decreases_to_zero_from_perturbed_start(runs, name):
    e, _ = runs[name]
    assert e[0] == pytest.approx(np.linalg.norm([0.05, -0.04, 0.03]))
    # decays: the last second's largest error is a small fraction of the first second's mean
    # (integral action may overshoot a little in between), final error < 5 % of initial
    assert e[-1000:].max() < 0.2 * e[:1000].mean()
    assert e[-1] < 0.05 * e[0], e[-1]


@pytest.mark.parametrize("name", ["ctc", "backstepping"])
def test_laws_without_integral_action_keep_a_steady_error(runs, name):
    """No integrator, no observer: the payload and the EE force leave a steady error."""
    e, _ = runs[name]
    late = e[-1000:]
    assert late.mean() > 0.5 * e[0]
    assert late.std() < 0.05 * late.mean()  # it has settled, not diverged


def test_estimator_beats_the_baselines_on_a_moving_target(runs):
    late = {k: v[1][-1000:].mean() for k, v in runs.items()}
    assert late["npid_estimator"] < min(late["npid"], late["lpid"], late["ctc"])
    assert late["adaptive_backstepping"] < 0.1 * late["backstepping"]


def test_sign_matters_flipped_feedback_diverges():
    """Guard against a sign that only looks right: the opposite error sign runs away."""
    class Flipped(CTCLaw):
        def sigma(self, x_d, v_d, a_d, q, qd, mu, h):
            return super().sigma(2 * mu - x_d, v_d, a_d, q, qd, mu, h)

    e = simulate(Flipped(NOMINAL, Gamma=3), T=1.0, payload=0.0)
    assert e[-1] > 3 * e[0]


def test_observer_recovers_a_constant_generalized_disturbance():
    model = Toy(1.0, 0.0)
    obs = NonlinearDisturbanceObserver(model, K3=3.0, use_e2=False)
    q, qd, h = Q0.copy(), np.zeros(6), 1e-3
    dist = np.array([3.0, -2.0, 1.0, 4.0, -6.0, 2.0])
    for k in range(5000):
        M = model.M(q)
        tau_hat = obs.estimate(q, qd, M)
        sigma = model.g(q) + 0.5 * np.sin(k * h) * np.ones(6) - 5.0 * qd  # something moving
        obs.update(sigma, model.n(q, qd) + model.g(q), tau_hat, np.zeros(6), qd, M, h)
        qd = qd + h * model.aba(q, qd, sigma + dist)
        q = q + h * qd
    np.testing.assert_allclose(obs.estimate(q, qd, model.M(q)), dist, atol=0.05)


def test_pinv_dot_matches_finite_differences():
    model = Toy()
    q = np.array([0.1, 0.2, 0.3, 0.4, -0.5, 1.0])
    qd = np.array([0.2, -0.1, 0.3, 0.5, -0.4, 0.6])
    _, Jpd = pinv_dot(model.J(q), model.Jdot(q, qd))
    eps = 1e-6
    fd = (np.linalg.pinv(model.J(q + eps * qd)) - np.linalg.pinv(model.J(q - eps * qd))) / (2 * eps)
    np.testing.assert_allclose(Jpd, fd, atol=1e-7)


def test_allocation_reproduces_force_and_saturates():
    al = MecanumAllocation(allocation_matrix(0.127, 0.2225, 0.2045), tau_wheel_max=10.0, tau_joint_max=np.full(3, 50.0))
    sigma = np.array([20.0, -8.0, 3.0, 10.0, -60.0, 5.0])
    tw, tj = al.wheel_joint(sigma)
    np.testing.assert_allclose(al.applied(tw, tj)[:3], sigma[:3], atol=1e-12)
    np.testing.assert_allclose(tj, [10.0, -50.0, 5.0])
    big = al.wheel_joint(100 * sigma)[0]
    assert np.abs(big).max() == pytest.approx(10.0)
    np.testing.assert_allclose(sig_pow(np.array([-4.0, 0.0, 9.0]), 0.5), [-2.0, 0.0, 3.0])


# -- block level: parameters are checked, errors name the parameter ----------------------
from mm_cosim.control.backstepping import AdaptiveBacksteppingController  # noqa: E402
from mm_cosim.control.npid import NPIDEstimatorController  # noqa: E402
from mm_cosim.errors import ConfigError  # noqa: E402


@pytest.mark.parametrize("cls,kw,match", [
    (NPIDEstimatorController, {"Gamma": -1.0}, "Gamma = -1.0 must be > 0"),
    (NPIDEstimatorController, {"gamma": 2.5}, r"gamma = 2.5 must lie in \(0.5, 2\)"),
    (NPIDEstimatorController, {"Ko": -2.0}, "Ko = -2.0 must be >= 0"),
    (AdaptiveBacksteppingController, {"K1": 0.0}, "K1 = 0.0 must be > 0"),
    (AdaptiveBacksteppingController, {"robot": "jr2"}, "has 6 arm joints"),
    (AdaptiveBacksteppingController, {"wheel_health": (0.0, 1.0, 1.0, 0.0)}, "rank < 3"),
])
def test_bad_parameters_are_config_errors(cls, kw, match):
    with pytest.raises(ConfigError, match=match):
        cls(**kw).initialize(0.0)


def test_failed_wheel_gets_no_torque_and_the_force_is_kept():
    c = NPIDEstimatorController(wheel_health=(1.0, 0.0, 1.0, 1.0))
    c.initialize(0.0)
    sigma = np.array([30.0, -12.0, 4.0, 1.0, 2.0, 3.0])
    tw, _ = c.alloc.wheel_joint(sigma)
    assert abs(tw[1]) < 1e-12
    np.testing.assert_allclose(c.alloc.applied(tw, np.zeros(3))[:3], sigma[:3], atol=1e-9)


@pytest.mark.parametrize("cls", [NPIDEstimatorController, AdaptiveBacksteppingController])
def test_get_set_state_restores_integrators(cls):
    """FMU state (step rejection): stepping on from a restored state repeats the outputs."""
    import json

    c = cls()
    c.initialize(0.0)
    c.u["eta"][:] = [0.0, 0.0, 0.0, 0.0, -0.5236, 1.5708]
    c.u["ee_pose"][:3] = [0.7527, 0.259, 0.4098]
    c.u["pose_d"][:3] = [0.78, 0.24, 0.43]
    for n in range(20):
        c.do_step(n * 1e-3, 1e-3)
    saved = json.loads(json.dumps(c.get_state()))
    ref = []
    for n in range(20, 25):
        c.do_step(n * 1e-3, 1e-3)
        ref.append(np.concatenate([c.y["wheel_cmd"], c.y["joint_cmd"]]))
    c.set_state(saved)
    for n, r in zip(range(20, 25), ref):
        c.do_step(n * 1e-3, 1e-3)
        np.testing.assert_allclose(np.concatenate([c.y["wheel_cmd"], c.y["joint_cmd"]]), r, rtol=1e-12)
    assert np.abs(ref[-1] - ref[0]).max() > 0  # the state really evolves
