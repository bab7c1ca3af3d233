"""Rotation/transform helpers shared by FK, IK and the URDF generator.

Orientation convention (every pose in mm_cosim): ``[x, y, z, roll, pitch, yaw]`` with
``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (extrinsic x-y-z = URDF ``rpy``); pitch in
[-π/2, π/2], roll and yaw in (-π, π].
"""
from __future__ import annotations

import math

import numpy as np


def rotx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def roty(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rotz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rpy_to_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll)."""
    return rotz(yaw) @ roty(pitch) @ rotx(roll)


def matrix_to_rpy(R: np.ndarray) -> np.ndarray:
    """Inverse of :func:`rpy_to_matrix` (pitch in [-π/2, π/2]); at pitch = ±π/2 roll is set to 0."""
    # atan2 of the pitch (not asin of R[2, 0]) keeps full precision near ±π/2
    pitch = math.atan2(-float(R[2, 0]), math.hypot(float(R[0, 0]), float(R[1, 0])))
    if abs(R[2, 0]) > 1.0 - 1e-12:
        return np.array([0.0, pitch, math.atan2(-R[0, 1], R[1, 1])])
    return np.array([math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0])])


def transform(R: np.ndarray | None = None, p=None) -> np.ndarray:
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if p is not None:
        T[:3, 3] = p
    return T


def dh_modified(alpha: float, a: float, theta: float, d: float) -> np.ndarray:
    """Craig's modified DH: Rx(alpha) Tx(a) Rz(theta) Tz(d)."""
    ca, sa = math.cos(alpha), math.sin(alpha)
    ct, st = math.cos(theta), math.sin(theta)
    return np.array([[ct, -st, 0.0, a],
                     [st * ca, ct * ca, -sa, -sa * d],
                     [st * sa, ct * sa, ca, ca * d],
                     [0.0, 0.0, 0.0, 1.0]])


def pose_from_transform(T: np.ndarray) -> np.ndarray:
    """[x, y, z, roll, pitch, yaw] of a 4x4 transform."""
    return np.concatenate([T[:3, 3], matrix_to_rpy(T[:3, :3])])


def transform_from_pose(pose) -> np.ndarray:
    pose = np.asarray(pose, dtype=float)
    return transform(rpy_to_matrix(*pose[3:6]), pose[:3])


def rpy_rate_matrix(rpy) -> np.ndarray:
    """E(rpy) with ω (world) = E @ d/dt[roll, pitch, yaw] for R = Rz Ry Rx."""
    _, p, y = rpy
    cp, sp, cy, sy = math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([[cy * cp, -sy, 0.0], [sy * cp, cy, 0.0], [-sp, 0.0, 1.0]])


def rpy_rate_matrix_dot(rpy, rpy_dot) -> np.ndarray:
    """dE/dt for :func:`rpy_rate_matrix`."""
    _, p, y = rpy
    _, pd, yd = rpy_dot
    cp, sp, cy, sy = math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([[-sy * yd * cp - cy * sp * pd, -cy * yd, 0.0],
                     [cy * yd * cp - sy * sp * pd, -sy * yd, 0.0],
                     [-cp * pd, 0.0, 0.0]])


def wrap_angle(a):
    """Wrap to (-π, π]."""
    return -((-np.asarray(a) + math.pi) % (2 * math.pi) - math.pi)
