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
(1 = healthy, 0 = failed wheel) the weighted inverse ``(H B)⁺`` allocates the twist to
the live wheels only and gives a failed wheel a zero command (the thesis writes it
(B·H)⁺ with its own index order; with ``B`` 4x3 the health weights act on the wheel
rows, so we write ``H B``).
"""
from __future__ import annotations

import numpy as np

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
