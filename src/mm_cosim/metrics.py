"""Tracking quantifiers (thesis eq. 4.58-4.59), computed from recorded results only.

``p̃ = |p_d - p|`` (m), ``õ = |log(R_d Rᵀ)|`` (rad, the SO(3) angle, no Euler wrap-around),
per-axis RMS and ``ITAE = ∫ t |e| dt`` (trapezoid over the recorded samples, time measured
from the first sample). Orientation per-axis errors are the components of the rotation
vector ``log(R_d Rᵀ)`` (world frame), which equal roll/pitch/yaw differences for small
errors. Poses are ``[x, y, z, roll, pitch, yaw]`` with ``R = Rz(yaw) Ry(pitch) Rx(roll)``.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def rpy_to_matrix(rpy: np.ndarray) -> np.ndarray:
    """(N,3) roll, pitch, yaw -> (N,3,3) with R = Rz Ry Rx."""
    return Rotation.from_euler("ZYX", np.asarray(rpy)[:, ::-1]).as_matrix()


def orientation_error(rpy_d: np.ndarray, rpy: np.ndarray) -> np.ndarray:
    """(N,3) rotation vector of R_d Rᵀ (rad)."""
    rd = Rotation.from_euler("ZYX", np.asarray(rpy_d)[:, ::-1])
    r = Rotation.from_euler("ZYX", np.asarray(rpy)[:, ::-1])
    return (rd * r.inv()).as_rotvec()


def _trapz(y: np.ndarray, t: np.ndarray) -> np.ndarray:
    if len(t) < 2:
        return np.zeros(y.shape[1:])
    return np.trapezoid(y, t, axis=0)


def error_block(t: np.ndarray, e: np.ndarray) -> dict:
    """rms/itae per axis, max of the norm, final norm, for an (N,k) error."""
    tt = t - t[0]
    norm = np.linalg.norm(e, axis=1)
    return {
        "rms": np.sqrt(np.mean(e ** 2, axis=0)).tolist(),
        "itae": _trapz(tt[:, None] * np.abs(e), t).tolist(),
        "max_norm": float(norm.max()) if len(norm) else 0.0,
        "rms_norm": float(np.sqrt(np.mean(norm ** 2))) if len(norm) else 0.0,
        "final_norm": float(norm[-1]) if len(norm) else 0.0,
    }


def tracking_metrics(t: np.ndarray, desired: np.ndarray, actual: np.ndarray,
                     t_from: float | None = None) -> dict:
    """Metrics of ``actual`` against ``desired`` ((N,3) position or (N,6) pose).

    ``t_from`` restricts the error windows (e.g. after the initial transient); the
    keys with the full run are always present under ``position``/``orientation``,
    the windowed ones under ``after_transient`` when ``t_from`` is given.
    """
    t = np.asarray(t, dtype=float)
    desired, actual = np.atleast_2d(desired), np.atleast_2d(actual)
    if desired.shape != actual.shape:
        raise ValueError(f"desired {desired.shape} and actual {actual.shape} differ")
    out: dict = {}

    def fill(mask, dest):
        ep = desired[mask, :3] - actual[mask, :3]
        dest["position"] = error_block(t[mask], ep)
        if desired.shape[1] >= 6:
            eo = orientation_error(desired[mask, 3:6], actual[mask, 3:6])
            dest["orientation"] = error_block(t[mask], eo)

    fill(np.ones(len(t), dtype=bool), out)
    if t_from is not None:
        out["after_transient"] = {"t_from": float(t_from)}
        fill(t >= t_from, out["after_transient"])
    return out
