"""Mecanum wheel allocation for any roller arrangement.

Conventions
-----------
Body frame: x forward, y left, z up; body twist ``xi = [u, v, r]`` (m/s, m/s, rad/s).
Wheel order FL, FR, RL, RR (1..4). Wheel ``i`` sits at ``(x_i, y_i) = (±lx, ±ly)``
(half wheelbase ``lx``, half track ``ly``) and has rollers at angle ``gamma_i`` to the
wheel axis; a positive wheel speed drives the robot forward. The rolling constraint
gives (robot-data.md §6)::

    R * w_i = (u - y_i r) + tan(gamma_i) * (v + x_i r)

so ``w = B xi`` with ``B`` (4x3). The standard "X" arrangement has gamma = (-45°, +45°,
+45°, -45°) for (FL, FR, RL, RR) and gives the familiar
``B = (1/R) [[1, -1, -(lx+ly)], [1, 1, lx+ly], [1, 1, -(lx+ly)], [1, -1, lx+ly]]``.

Inverse: ``xi = B⁺ w`` (Moore–Penrose). With a diagonal health matrix ``H``
(1 = healthy, 0 = failed wheel) there are three different maps, kept apart here:

* :func:`weighted_inverse` ``(H B)⁺`` (3x4): the twist from the live wheels' speeds
  (a failed wheel's reading is ignored).
* :func:`wheel_speeds_for_twist` with ``health``: the thesis' weighted command
  ``κ = (B_th H)⁺ ξ`` with its forward map ``B_th = B⁺`` (3x4): zero on failed wheels,
  minimum norm, ``B⁺ κ = ξ`` (the thesis writes (B·H)⁺ with B its 3x4 forward matrix).
* :func:`reduced_inverse`: the plain inverse of the reduced B (failed rows removed), the
  baseline of the thesis' one-fault comparison.

The four roller configurations of the S5 platform (:data:`CONFIGS`, :func:`config_matrix`)
live here, not in the controller, so that the plant (``plant_models/ftc_platform.py``) and the
FTC controller (:mod:`mm_cosim.control.ftc`) both take B from the kinematics and neither
depends on the other's model.
"""
from __future__ import annotations

import numpy as np

from ..errors import ConfigError

WHEELS = ("FL", "FR", "RL", "RR")
X_ROLLERS = np.deg2rad([-45.0, 45.0, 45.0, -45.0])


def wheel_positions(lx: float, ly: float) -> np.ndarray:
    """(4, 2) wheel contact positions in the body frame, order FL, FR, RL, RR."""
    return np.array([[lx, ly], [lx, -ly], [-lx, ly], [-lx, -ly]], dtype=float)


def allocation_matrix(R: float, lx: float, ly: float, gammas=X_ROLLERS) -> np.ndarray:
    """B (4x3): wheel speeds (rad/s) = B @ [u, v, r]."""
    g = np.asarray(gammas, dtype=float)
    if g.shape != (4,):
        raise ValueError(f"need 4 roller angles, got {g.shape}")
    pos = wheel_positions(lx, ly)
    t = np.tan(g)
    B = np.column_stack([np.ones(4), t, -pos[:, 1] + t * pos[:, 0]])
    return B / R


#: roller arrangements (FL, FR, RL, RR roller angle, deg) of the S5 platform; names and
#: sketches in docs/ftc.md
CONFIGS: dict[int, tuple[float, float, float, float]] = {
    1: (-45.0, 45.0, 45.0, -45.0),   # "X": standard, contact rollers form a diamond
    2: (45.0, 45.0, -45.0, -45.0),   # front pair / rear pair alike
    3: (45.0, -45.0, -45.0, 45.0),   # "O": mirror of 1; singular for a square wheel layout
    4: (45.0, -45.0, 45.0, -45.0),   # left pair / right pair alike
}


def config_matrix(config: int, R: float, lx: float, ly: float) -> np.ndarray:
    """``B`` (4x3) of roller configuration 1..4 (:data:`CONFIGS`); ConfigError when singular
    (rank < 3) or for a non-positive geometry."""
    if config not in CONFIGS:
        raise ConfigError(f"unknown wheel configuration {config}; valid: 1, 2, 3, 4", element="config")
    if R <= 0 or lx <= 0 or ly <= 0:
        raise ConfigError(f"wheel_radius, lx, ly must be > 0, got {R}, {lx}, {ly}", element="geometry")
    B = allocation_matrix(R, lx, ly, np.deg2rad(CONFIGS[config]))
    s = np.linalg.svd(B, compute_uv=False)
    if s[-1] < 1e-9 * s[0]:
        raise ConfigError(f"wheel configuration {config} with aspect ratio ly/lx = {ly / lx:.6g} is singular: "
                          "B has rank 2, the wheels cannot control the yaw rate", element="config")
    return B


def pinv(B: np.ndarray) -> np.ndarray:
    """Moore–Penrose inverse B⁺ (3x4): body twist from wheel speeds."""
    return np.linalg.pinv(B)


def weighted_inverse(B: np.ndarray, health) -> np.ndarray:
    """(H B)⁺ (3x4) with ``health`` the diagonal of H (4,), values in [0, 1].

    Raises ``np.linalg.LinAlgError`` when the live wheels cannot produce a full planar
    twist (rank < 3), so callers get a clear error instead of NaN.
    """
    H = np.diag(np.asarray(health, dtype=float))
    HB = H @ B
    if np.linalg.matrix_rank(HB, tol=1e-9) < 3:
        raise np.linalg.LinAlgError(f"live wheels {np.nonzero(np.asarray(health) > 0)[0] + 1} "
                                    "cannot realise a planar twist (rank < 3)")
    return np.linalg.pinv(HB)


def wheel_speeds_for_twist(B: np.ndarray, xi, health=None) -> np.ndarray:
    """Minimum-norm wheel speeds realising body twist ``xi`` with the healthy wheels.

    Without ``health`` this is simply ``B @ xi``. With a health vector, a failed wheel
    gets speed 0 and the live wheels the least-squares allocation: the generalised
    inverse of ``B⁺`` restricted to the live wheels, i.e. ``w = ((H B)⁺)⁺`` solves
    ``(H B)⁺ w = xi`` on the live wheel subspace.
    """
    xi = np.asarray(xi, dtype=float)
    if health is None:
        return B @ xi
    h = np.asarray(health, dtype=float)
    live = h > 0
    # columns of B+ for live wheels; minimum-norm w_live with B+_live w_live = xi
    Bp = np.linalg.pinv(B)[:, live]
    w = np.zeros(4)
    w[live] = np.linalg.lstsq(Bp, xi, rcond=None)[0]
    return w


def reduced_inverse(B: np.ndarray, health) -> np.ndarray:
    """Plain inverse of the reduced B (3x4): drop the failed wheels' rows and invert (or
    pseudo-invert) what is left; failed wheels get a zero column. With exactly three live
    wheels this is the square inverse the thesis compares against (S5, one fault)."""
    h = np.asarray(health, dtype=float)
    live = h > 0
    Br = B[live]
    if np.linalg.matrix_rank(Br, tol=1e-9) < 3:
        raise np.linalg.LinAlgError(f"live wheels {np.nonzero(live)[0] + 1} cannot realise a "
                                    "planar twist (rank < 3)")
    out = np.zeros((3, B.shape[0]))
    out[:, live] = np.linalg.inv(Br) if Br.shape[0] == 3 else np.linalg.pinv(Br)
    return out
