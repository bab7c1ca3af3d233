"""Shared parts of the thesis' dynamic (torque-level) task-space controllers (S1, S2).

Coordinates and conventions (all laws)
--------------------------------------
* ``q = eta = [x, y, psi, th_1..th_n]`` (m, m, rad, rad): base pose in the world frame
  and arm joint angles; ``qd = xi = [u, v, r, th_1_dot..]``: base twist in the *body*
  frame and joint rates (thesis eq. 3.1, ``eta_dot = J1(eta) xi``).
* Nominal model (controller's belief, never the plant's truth), any object with
  ``M(q)`` ((3+n)x(3+n)), ``n(q, qd)`` (Coriolis/centrifugal), ``g(q)`` (gravity),
  ``J(q)`` (task Jacobian, ``mu_dot = J(q) qd``; its first three rows are the position
  rows used here) and ``Jdot(q, qd)``. Dynamics: ``M qd_dot + n + g = sigma``, where
  ``sigma = [F_u, F_v, M_r, tau_1..tau_n]`` is the generalized force (body-frame base
  force/moment, joint torques). :func:`nominal_model` builds
  ``mm_cosim.dynamics.NominalModel(robot, param_error)``.
* Task: end-effector position ``mu = [x, y, z]`` (world frame, m); errors are
  ``desired - actual`` (``mu_tilde = mu_d - mu``) everywhere.
* Actuators (:class:`MecanumAllocation`): wheel torques ``tau_w`` (FL, FR, RL, RR, N m,
  positive drives the robot forward) act on the base as ``sigma_v = B^T tau_w`` (power
  balance with wheel speeds ``w = B xi_v``), so the minimum-norm wheel torques are
  ``tau_w = (B^T)^+ sigma_v = (B^+)^T sigma_v``; joint torques pass through. Both are
  saturated at the actuator limits.
"""
from __future__ import annotations

from typing import Protocol

import numpy as np

from ..blocks import POSE_UNITS, TWIST_RATE_UNITS, TWIST_UNITS, Block, Param, Port, config_units, rate_units
from ..errors import ConfigError

N_ARM = 3  # JR2-3R: the thesis' S1/S2 robot (3-dof base + first three AUBO joints)
NQ = 3 + N_ARM


class NominalModelLike(Protocol):
    def M(self, q: np.ndarray) -> np.ndarray: ...
    def n(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray: ...
    def g(self, q: np.ndarray) -> np.ndarray: ...
    def J(self, q: np.ndarray) -> np.ndarray: ...
    def Jdot(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray: ...


def nominal_model(robot, param_error: float) -> NominalModelLike:
    """The controllers' nominal model: ``mm_cosim.dynamics.NominalModel`` of ``robot`` (a
    name, a TOML path or a loaded ``RobotDescription``) with every inertial parameter
    scaled by ``1 + param_error``."""
    try:
        from ..dynamics import NominalModel
    except ImportError as e:  # pragma: no cover - depends on the robots part
        raise ConfigError(f"nominal model not available ({e})", element="robot") from e
    return NominalModel(robot, param_error=param_error)


def sig_pow(x: np.ndarray, gamma: float) -> np.ndarray:
    """``|x|^gamma * sign(x)`` element-wise (the thesis' ``sign(chi)^gamma``)."""
    return np.abs(x) ** gamma * np.sign(x)


def right_pinv(J: np.ndarray) -> np.ndarray:
    """``J^+ = J^T (J J^T)^-1`` for a full-row-rank ``J`` (3x3 solve, not an SVD: this
    runs every step)."""
    return np.linalg.solve(J @ J.T, J).T


def pinv_dot(J: np.ndarray, Jd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``J^+ = J^T (J J^T)^-1`` and its time derivative for a full-row-rank ``J``."""
    A = J @ J.T
    Ai = np.linalg.inv(A)
    Jp = J.T @ Ai
    Ad = Jd @ J.T + J @ Jd.T
    Jpd = Jd.T @ Ai - J.T @ Ai @ Ad @ Ai
    return Jp, Jpd


def inv3(P, i0: int = 0):
    """Inverse of the 3x3 block ``P[i0:i0+3][i0:i0+3]`` of a nested list, as 9 floats
    (row-major), by the adjugate: the laws' ``(J J^T)^-1`` in scalar math."""
    r0, r1, r2 = P[i0], P[i0 + 1], P[i0 + 2]
    a, b, c = r0[i0], r0[i0 + 1], r0[i0 + 2]
    d, e, f = r1[i0], r1[i0 + 1], r1[i0 + 2]
    g, h, k = r2[i0], r2[i0 + 1], r2[i0 + 2]
    A, B, C = e * k - f * h, f * g - d * k, d * h - e * g
    det = a * A + b * B + c * C
    if det == 0.0:
        raise np.linalg.LinAlgError("J J^T is singular")
    q = 1.0 / det
    return (A * q, (c * h - b * k) * q, (b * f - c * e) * q,
            B * q, (a * k - c * g) * q, (c * d - a * f) * q,
            C * q, (b * g - a * h) * q, (a * e - b * d) * q)


class ReferenceTerms:
    """The :class:`mm_cosim.dynamics.FastTerms` interface (position rows) on any
    :class:`NominalModelLike`, from its per-quantity methods: the laws' fallback for models
    without a ``fast()`` (e.g. the test toys)."""

    def __init__(self, model: NominalModelLike):
        self.model = model

    def update(self, q, qd, pose: bool = False) -> None:
        m = self.model
        self.J, self.Jd = m.J(q)[:3], m.Jdot(q, qd)[:3]
        self.M = m.M(q)
        self.h = m.n(q, qd) + m.g(q)

    def solve_M(self, x):
        return np.linalg.solve(self.M, x)


def terms_of(model: NominalModelLike, rows: str = "position"):
    """``model.fast(rows)`` (:class:`mm_cosim.dynamics.FastTerms`) or a :class:`ReferenceTerms`."""
    fast = getattr(model, "fast", None)
    return fast(rows) if fast is not None else ReferenceTerms(model)


class MecanumAllocation:
    """Generalized force ``sigma`` -> actuator torques (see module docstring), saturated.

    ``health`` (4,) weights the wheels (1 healthy, 0 failed): ``tau_w = (B^T H)^+ sigma_v``
    is the minimum-norm allocation over the live wheels (the thesis' weighted A_w^+).
    ``wheel_joint``/``applied`` take and return arrays; ``*_list`` are the same maps on
    lists of floats (the blocks' per-step path).
    """

    def __init__(self, B: np.ndarray, tau_wheel_max: float, tau_joint_max: np.ndarray,
                 health=(1.0, 1.0, 1.0, 1.0)):
        self.B = np.asarray(B, dtype=float)
        BtH = self.B.T @ np.diag(np.asarray(health, dtype=float))
        if np.linalg.matrix_rank(BtH, tol=1e-9) < 3:
            raise np.linalg.LinAlgError("the live wheels cannot produce a planar force (rank < 3)")
        self.Bt_pinv = np.linalg.pinv(BtH)
        self._Btp_rows = [tuple(r) for r in self.Bt_pinv.tolist()]
        self._Bt_rows = [tuple(r) for r in self.B.T.tolist()]
        self.tau_wheel_max = float(tau_wheel_max)
        self.tau_joint_max = np.asarray(tau_joint_max, dtype=float)

    def wheel_joint(self, sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # np.minimum/maximum: np.clip costs ~20 us on 4-element arrays
        lw, lj = self.tau_wheel_max, self.tau_joint_max
        tw = np.minimum(np.maximum(self.Bt_pinv @ sigma[:3], -lw), lw)
        tj = np.minimum(np.maximum(sigma[3:], -lj), lj)
        return tw, tj

    def applied(self, tw: np.ndarray, tj: np.ndarray) -> np.ndarray:
        """The generalized force the saturated torques really produce."""
        return np.concatenate([self.B.T @ tw, tj])

    def wheel_joint_list(self, sigma) -> tuple[list, list]:
        """:meth:`wheel_joint` on a list ``sigma`` (3 + n floats)."""
        lw = self.tau_wheel_max
        nlw = -lw
        s0, s1, s2 = sigma[0], sigma[1], sigma[2]
        tw = []
        for a, b, c in self._Btp_rows:
            x = a * s0 + b * s1 + c * s2
            tw.append(lw if x > lw else nlw if x < nlw else x)
        tj = [lj if x > lj else -lj if x < -lj else x for x, lj in zip(sigma[3:], self.tau_joint_max.tolist())]
        return tw, tj

    def applied_list(self, tw, tj) -> list:
        """:meth:`applied` on lists."""
        w0, w1, w2, w3 = tw
        out = [a * w0 + b * w1 + c * w2 + d * w3 for a, b, c, d in self._Bt_rows]
        out.extend(tj)
        return out


class TaskSpaceLaw:
    """Base of the S1/S2 laws: holds the nominal model and a null-space damping gain.

    Subclasses implement ``reset()`` and ``sigma(x_d, v_d, a_d, q, qd, mu, h)``
    (generalized force to apply over the next ``h`` seconds; internal integrators
    advance by ``h``). The fast laws compute it as ``sigma_list`` (lists in and out for the
    3-vectors, arrays ``q``, ``qd``) on :attr:`terms` (one Pinocchio pass per sample).
    """

    def __init__(self, model: NominalModelLike):
        self.model = model
        self.terms = terms_of(model) if model is not None else None
        self._G = None

    def reset(self) -> None:
        pass

    def state(self) -> dict:
        """Integrator/observer state as JSON-serialisable lists (for FMU get/set state)."""
        return {}

    def set_state(self, state: dict) -> None:
        pass

    def task(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Position rows of J and J-dot."""
        return self.model.J(q)[:3], self.model.Jdot(q, qd)[:3]

    def sigma(self, x_d, v_d, a_d, q, qd, mu, h) -> np.ndarray:
        q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
        return np.array(self.sigma_list(np.asarray(x_d, float).tolist(), np.asarray(v_d, float).tolist(),
                                        np.asarray(a_d, float).tolist(), q, qd,
                                        np.asarray(mu, float).tolist(), h))

    def stacked(self, q, qd):
        """Update :attr:`terms` at ``(q, qd)``; return ``G = [J; J̇; qdᵀ]`` (7 x dof, a
        buffer) and ``(G Gᵀ)`` as a nested list: ``J Jᵀ``, ``J J̇ᵀ``, ``J qd``, ``J̇ qd`` in one
        product."""
        T = self.terms
        T.update(q, qd)
        G = self._G
        if G is None or G.shape[1] != qd.shape[0]:
            G = self._G = np.empty((7, qd.shape[0]))
        np.concatenate((T.J, T.Jd, qd[None, :]), out=G)
        return G, (G @ G.T).tolist()

    def _native_inputs(self, G, x_d, v_d, a_d, q, qd, mu, wheel, joint) -> None:
        """Load one step's inputs into the C context (slots as in ``kinematics/native.py``):
        ``G = [J; J̇; qdᵀ]``, M and h into the law's buffers, targets, EE position and the
        output buffers ``wheel`` / ``joint``."""
        T = self.terms
        T.update(q, qd)
        np.concatenate((T.J, T.Jd, qd[None, :]), out=G)
        np.copyto(self._Mb, T.M)
        np.copyto(self._hb, T.h)
        c = self._ctx
        c.set(4, x_d)
        c.set(5, v_d)
        c.set(6, a_d)
        c.set(7, mu)
        c.set(12, wheel)
        c.set(13, joint)


class ComputedTorqueBase(TaskSpaceLaw):
    """Inverse-dynamics mapping of a task acceleration ``a`` (m/s^2) to ``sigma``::

        qd_dot* = J^+ (a - Jdot qd) - k_null (I - J^+ J) qd
        sigma   = M_hat qd_dot* + n_hat + g_hat

    The null-space term damps the 3 redundant (self-motion) velocities; the thesis'
    ``A_w^+`` does not act on them, so nothing but friction would stop a self-motion
    (e.g. the base turning while the arm compensates).

    Fast form (``J^+ = J^T (J J^T)^-1``): ``qd_dot* = J^T (J J^T)^-1 (a - J̇ qd + k_null J qd)
    - k_null qd``. Subclasses give ``accel_list(x_d, v_d, a_d, mu, J qd, h)`` (3 floats).
    """

    #: the C kernel's accel: 0 NPID/LPID (Gamma Kc gamma Ko, integrators), 1 CTC, None: no kernel
    NATIVE_MODE: int | None = None

    def __init__(self, model: NominalModelLike, k_null: float = 5.0):
        self._ctx = None
        self._c_state = False  # the integrators live in the kernel's buffer (after native steps)
        super().__init__(model)
        self.k_null = float(k_null)

    # -- the C kernel (mm_cosim.kinematics.native: mm_ct_step) -----------------------------
    def bind_native(self, alloc, native: bool | None = None) -> bool:
        """Set up the one-call step (:meth:`step_native`: law + allocation) for ``alloc``;
        False when the kernels are off (``native`` False, or None and no compiler), the law has
        no kernel (``NATIVE_MODE``) or the model no Pinocchio terms."""
        from ..dynamics import FastTerms
        from ..kinematics import native as nat

        self._ctx = None
        L = nat.lib() if (native is not False and self.NATIVE_MODE is not None) else None
        if L is None or not isinstance(self.terms, FastTerms) or alloc.B.shape != (4, 3):
            if native:
                raise ValueError("native=True but the C kernels cannot be used here")
            return False
        nv = self.terms.dof
        c = self._ctx = nat.Ctx(14)
        self._alloc = alloc
        self._Gb, self._Mb, self._hb = np.zeros((7, nv)), np.zeros((nv, nv)), np.zeros(nv)
        self._prm, self._integ = np.zeros(8), np.zeros(6)
        for i, a in ((0, self._Gb), (1, self._Mb), (2, self._hb), (3, self._prm), (8, self._integ)):
            c.set(i, a)
        self.native_params()
        self._ct = L.mm_ct_step
        return True

    def native_params(self) -> None:
        """Re-read the gains and the allocation's limits into the kernel's parameters."""
        c, a = self._ctx, getattr(self, "_alloc", None)
        if c is None:
            return
        g = lambda n, d=0.0: float(getattr(self, n, d))  # noqa: E731
        self._prm[:] = (self.NATIVE_MODE, g("Gamma"), g("Kc"), g("gamma", 1.0), g("Ko"), self.k_null,
                        a.tau_wheel_max, self.terms.dof)
        c.bind(9, a.Bt_pinv)
        self._lj = np.ascontiguousarray(a.tau_joint_max, dtype=float)
        c.set(11, self._lj)

    def _push(self, buf) -> None:
        """The law's integrators into the kernel buffer (6 floats); none by default."""

    def _pull(self) -> None:
        """The kernel buffer's integrators back into the law (after native steps)."""
        self._c_state = False

    def step_native(self, x_d, v_d, a_d, q, qd, mu, h: float, wheel, joint) -> bool:
        """One step (law and allocation) in the C kernel, torques written into ``wheel`` (4)
        and ``joint``; inputs float64 arrays (``mu`` the EE position first). False (nothing
        done) when ``J Jᵀ`` is singular: the Python law decides then."""
        c = self._ctx
        if not self._c_state:
            self._push(self._integ)
            self._c_state = True
        self._native_inputs(self._Gb, x_d, v_d, a_d, q, qd, mu, wheel, joint)
        return self._ct(c.addr, h) == 0

    def sigma_list(self, x_d, v_d, a_d, q, qd, mu, h) -> list:
        if self._c_state:
            self._pull()
        G, P = self.stacked(q, qd)
        Jqd = [P[0][6], P[1][6], P[2][6]]
        a = self.accel_list(x_d, v_d, a_d, mu, Jqd, h)
        k = self.k_null
        r0 = a[0] - P[3][6] + k * Jqd[0]
        r1 = a[1] - P[4][6] + k * Jqd[1]
        r2 = a[2] - P[5][6] + k * Jqd[2]
        i00, i01, i02, i10, i11, i12, i20, i21, i22 = inv3(P)
        y = [i00 * r0 + i01 * r1 + i02 * r2, i10 * r0 + i11 * r1 + i12 * r2,
             i20 * r0 + i21 * r1 + i22 * r2, 0.0, 0.0, 0.0, -k]
        T = self.terms
        return (T.M @ (y @ G) + T.h).tolist()

    def accel_list(self, x_d, v_d, a_d, mu, Jqd, h) -> list:  # pragma: no cover - abstract
        raise NotImplementedError


class ReferenceComputedTorqueBase(TaskSpaceLaw):
    """:class:`ComputedTorqueBase` in plain matrix form on the model's per-quantity methods
    (the reference the fast laws are tested against)."""

    def __init__(self, model: NominalModelLike, k_null: float = 5.0):
        TaskSpaceLaw.__init__(self, model)
        self.k_null = float(k_null)

    def torque_for(self, a: np.ndarray, q: np.ndarray, qd: np.ndarray,
                   J: np.ndarray, Jd: np.ndarray) -> np.ndarray:
        Jp = right_pinv(J)
        qdd = Jp @ (a - Jd @ qd) - self.k_null * (qd - Jp @ (J @ qd))
        m = self.model
        return m.M(q) @ qdd + m.n(q, qd) + m.g(q)


# -- Block side ------------------------------------------------------------------------
TRAJ_INPUTS = (
    Port("pose_d", 6, description="desired end-effector pose [x, y, z, roll, pitch, yaw] (m, rad); position used",
         units=POSE_UNITS),
    Port("vel_d", 6, description="desired end-effector velocity (linear, angular)", units=TWIST_UNITS),
    Port("acc_d", 6, description="desired end-effector acceleration (linear, angular)", units=TWIST_RATE_UNITS),
)
MEAS_INPUTS = (
    Port("eta", NQ, description="measured configuration [x, y, psi, th1..th3] (m, m, rad, rad)", units=config_units(NQ)),
    Port("xi", NQ, description="measured body twist and joint rates [u, v, r, th1_dot..] (m/s, rad/s)",
         units=rate_units(NQ)),
    Port("ee_pose", 6, description="measured end-effector pose [x, y, z, roll, pitch, yaw] (m, rad)", units=POSE_UNITS),
)
# mixed-unit vectors carry unit "1" (as the plant's ports), the units are in the descriptions
CMD_OUTPUTS = (
    Port("wheel_cmd", 4, "N.m", "wheel torques (N.m) FL, FR, RL, RR (positive drives forward), saturated"),
    Port("joint_cmd", N_ARM, "N.m", "arm joint torques (N.m), saturated"),
)
COMMON_PARAMS = (
    Param("robot", "jr2_3r", description="robot of the nominal model (mm_cosim.robots)"),
    Param("param_error", 0.1, "1", "relative error of the nominal inertial parameters (0.1 = +10 %)"),
    Param("tau_wheel_max", 27.18, "N.m", "wheel torque limit (default: the jr2_3r plant's)", tunable=True),
    Param("tau_joint_max", 0.0, "N.m", "arm joint torque limit, all joints (0: the robot's joint efforts)",
          tunable=True),
    Param("wheel_health", (1.0, 1.0, 1.0, 1.0), "1",
          "wheel weights of the allocation (B^T H)^+ (1 healthy, 0 failed), FL, FR, RL, RR", size=4),
)

# parameter -> (lower bound, strict) checked at initialize; a bad value names the parameter
BOUNDS = {"param_error": (-0.9, False), "tau_wheel_max": (0.0, True), "tau_joint_max": (0.0, False),
          "Gamma": (0.0, True), "Kc": (0.0, False), "gamma": (0.0, True), "Ko": (0.0, False),
          "k_null": (0.0, False), "K1": (0.0, True), "K2": (0.0, True), "K3": (0.0, False)}


class DynamicControllerBlock(Block):
    """Block adapter shared by the S1/S2 controllers: reads the trajectory and the
    measurements, asks the law for ``sigma``, allocates it to wheel and joint torques.

    Sampled: the command computed from the inputs at ``t`` is held over ``[t, t+h)``.
    """

    INPUTS = TRAJ_INPUTS + MEAS_INPUTS
    OUTPUTS = CMD_OUTPUTS
    #: the C kernel of the law (``bind_native``) is used when built; False before
    #: ``initialize`` keeps the Python fast law (same outputs to 1e-9, tests/test_fastpath_dyn.py)
    native: bool | None = None
    _nat = False

    def make_law(self, model: NominalModelLike) -> TaskSpaceLaw:  # pragma: no cover - abstract
        raise NotImplementedError

    def check_params(self) -> None:
        """ConfigError naming the parameter and value when a gain or limit is out of range."""
        for name, (lo, strict) in BOUNDS.items():
            if name in self.p:
                v = float(self.p[name])
                if not np.isfinite(v) or (v <= lo if strict else v < lo):
                    rel = ">" if strict else ">="
                    raise ConfigError(f"{type(self).__name__}: parameter {name} = {v!r} must be {rel} {lo}",
                                      element=name)
        if "gamma" in self.p and not 0.5 < float(self.p["gamma"]) < 2.0:
            raise ConfigError(f"parameter gamma = {self.p['gamma']!r} must lie in (0.5, 2) (thesis 4.1)",
                              element="gamma")
        h = np.asarray(self.p["wheel_health"], dtype=float)
        if np.any((h < 0) | (h > 1)):
            raise ConfigError(f"wheel_health {h.tolist()} must lie in [0, 1]", element="wheel_health")

    def initialize(self, t0: float) -> None:
        from ..robots import load_robot

        self.check_params()
        desc = load_robot(self.p["robot"])
        if desc.arm is None or desc.arm.n != N_ARM:
            n = 0 if desc.arm is None else desc.arm.n
            raise ConfigError(f"robot '{self.p['robot']}' has {n} arm joints; this controller is for "
                              f"{N_ARM} (JR2-3R-like robots)", element="robot")
        model = nominal_model(desc, self.p["param_error"])  # the description just loaded
        self._efforts = np.array([j.effort for j in desc.arm.joints], dtype=float)
        try:
            self.alloc = MecanumAllocation(desc.wheels.allocation_matrix(), self.p["tau_wheel_max"],
                                           self._joint_limits(), self.p["wheel_health"])
        except np.linalg.LinAlgError as e:
            raise ConfigError(f"wheel_health {np.asarray(self.p['wheel_health']).tolist()}: {e}",
                              element="wheel_health") from e
        self.law = self.make_law(model)
        self.law.reset()
        bind = getattr(self.law, "bind_native", None)
        self._nat = bool(bind(self.alloc, self.native)) if bind is not None else False
        self.y["wheel_cmd"][:] = 0.0
        self.y["joint_cmd"][:] = 0.0

    def set_param(self, name, value):
        super().set_param(name, value)
        if getattr(self, "alloc", None) is not None and name in ("tau_wheel_max", "tau_joint_max"):
            self.alloc.tau_wheel_max = float(self.p["tau_wheel_max"])
            self.alloc.tau_joint_max = self._joint_limits()
        self._native_params()

    def _native_params(self) -> None:
        """After a parameter change: the kernel re-reads the law's gains and the limits."""
        if getattr(self, "_nat", False):
            self.law.native_params()

    def _joint_limits(self) -> np.ndarray:
        lim = float(self.p["tau_joint_max"])
        return self._efforts.copy() if lim <= 0 else np.full(N_ARM, lim)

    def get_state(self) -> dict:
        st = super().get_state()
        if getattr(self, "law", None) is not None:
            st["law_state"] = self.law.state()
        return st

    def set_state(self, state: dict) -> None:
        state = dict(state)
        law_state = state.pop("law_state", None)
        super().set_state(state)
        if law_state is not None:
            if getattr(self, "law", None) is None:
                self.initialize(0.0)
            self.law.set_state(law_state)

    def do_step(self, t: float, h: float) -> None:
        u, law, alloc = self.u, self.law, self.alloc
        if self._nat:  # the law + allocation (+ observer) in one C call
            y = self.y
            if law.step_native(u["pose_d"], u["vel_d"], u["acc_d"], u["eta"], u["xi"], u["ee_pose"], h,
                               y["wheel_cmd"], y["joint_cmd"]):
                return
        sigma = law.sigma_list(u["pose_d"].tolist(), u["vel_d"].tolist(), u["acc_d"].tolist(),
                               u["eta"], u["xi"], u["ee_pose"].tolist(), h)
        tw, tj = alloc.wheel_joint_list(sigma)
        # laws with an observer need the force the saturated actuators really apply
        note = getattr(law, "applied_list", None)
        if note is not None:
            note(alloc.applied_list(tw, tj))
        self.y["wheel_cmd"][:] = tw
        self.y["joint_cmd"][:] = tj
