"""Tracking quantifiers (thesis eq. 4.58-4.59), computed from recorded results only.

``p̃ = |p_d - p|`` (m), ``õ = |log(R_d Rᵀ)|`` (rad, the SO(3) angle, no Euler wrap-around),
per-axis RMS and ``ITAE = ∫ t |e| dt`` (trapezoid over the recorded samples, time measured
from the first sample). Orientation per-axis errors are the components of the rotation
vector ``log(R_d Rᵀ)`` (world frame), which equal roll/pitch/yaw differences for small
errors. Poses are ``[x, y, z, roll, pitch, yaw]`` with ``R = Rz(yaw) Ry(pitch) Rx(roll)``.
"""
from __future__ import annotations

import numpy as np


def _quat_rpy(rpy: np.ndarray) -> np.ndarray:
    """(N,3) roll, pitch, yaw -> (N,4) unit quaternions ``[x, y, z, w]`` of Rz Ry Rx."""
    h = 0.5 * np.asarray(rpy, dtype=float)
    cr, sr = np.cos(h[:, 0]), np.sin(h[:, 0])
    cp, sp = np.cos(h[:, 1]), np.sin(h[:, 1])
    cy, sy = np.cos(h[:, 2]), np.sin(h[:, 2])
    return np.stack([sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
                     cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy], axis=1)


def rpy_to_matrix(rpy: np.ndarray) -> np.ndarray:
    """(N,3) roll, pitch, yaw -> (N,3,3) with R = Rz Ry Rx."""
    x, y, z, w = _quat_rpy(rpy).T
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
                     np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
                     np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)],
                    axis=1)


def orientation_error(rpy_d: np.ndarray, rpy: np.ndarray) -> np.ndarray:
    """(N,3) rotation vector of R_d Rᵀ (rad), angle in [0, π].

    Quaternions in numpy (not scipy's Rotation: importing scipy.spatial costs ~0.4 s per
    process, paid by every sweep worker); the same formulas as scipy's ``as_rotvec``
    (tests/test_metrics_json.py compares them).
    """
    a, b = _quat_rpy(rpy_d), _quat_rpy(rpy)
    ax, ay, az, aw = a.T
    bx, by, bz, bw = -b[:, 0], -b[:, 1], -b[:, 2], b[:, 3]  # conjugate: the inverse
    q = np.stack([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                  aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz], axis=1)
    q[q[:, 3] < 0] *= -1.0  # the short way round
    v = q[:, :3]
    n = np.linalg.norm(v, axis=1)
    angle = 2.0 * np.arctan2(n, q[:, 3])
    small = angle <= 1e-3  # Taylor series of angle / sin(angle / 2) where the ratio is 0/0
    a2 = angle * angle
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(small, 2.0 + a2 / 12.0 + 7.0 * a2 * a2 / 2880.0, angle / np.sin(angle / 2.0))
    return v * scale[:, None]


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
        if np.any(t >= t_from):  # a run stopped before t_from has no such window
            fill(t >= t_from, out["after_transient"])
    return out


# -- scalar metrics declared in an SSD (``mm:Metric kind=...``) -----------------------------
def signal_matrix(columns: dict, name: str) -> np.ndarray:
    """(N, k) array of the columns of signal ``name``: ``name`` itself or ``name[1..k]``."""
    if name in columns:
        return np.asarray(columns[name], dtype=float)[:, None]
    cols, i = [], 1
    while f"{name}[{i}]" in columns:
        cols.append(np.asarray(columns[f"{name}[{i}]"], dtype=float))
        i += 1
    if not cols:
        raise KeyError(name)
    return np.stack(cols, axis=1)


def _window(columns: dict, attrs: dict, name: str) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(columns["time"], dtype=float)
    x = signal_matrix(columns, name)
    m = t >= float(attrs.get("t_from", t[0] if len(t) else 0.0))
    return t[m], x[m]


def _error(columns: dict, attrs: dict) -> tuple[np.ndarray, np.ndarray]:
    t, d = _window(columns, attrs, attrs["desired"])
    _, a = _window(columns, attrs, attrs["actual"])
    return t, d - a


def _peak_abs(columns, attrs):
    _, x = _window(columns, attrs, attrs["signal"])
    return float(np.max(np.abs(x))) if x.size else None


def _rms(columns, attrs):
    _, x = _window(columns, attrs, attrs["signal"])
    return float(np.sqrt(np.mean(x ** 2))) if x.size else None


def _final(columns, attrs):
    _, x = _window(columns, attrs, attrs["signal"])
    if len(x) == 0:
        return None
    v = x[-1]
    return float(v[0]) if v.size == 1 else v.tolist()


def _rms_error(columns, attrs):
    _, e = _error(columns, attrs)
    return float(np.sqrt(np.mean(np.sum(e ** 2, axis=1)))) if e.size else None


def _itae(columns, attrs):
    t, e = _error(columns, attrs)
    return float(_trapz((t - t[0])[:, None] * np.abs(e), t).sum()) if len(t) else None


def _overshoot(columns, attrs):
    """Peak of (actual - final desired) beyond the final desired value, in % of the step."""
    t, d = _window(columns, attrs, attrs["desired"])
    _, a = _window(columns, attrs, attrs["actual"])
    if len(t) == 0:
        return None
    step = d[-1, 0] - d[0, 0]
    if step == 0:
        return 0.0
    over = (a[:, 0] - d[-1, 0]) / step
    return float(max(0.0, over.max()) * 100.0)


def _min_planar_distance(columns, attrs):
    """min over time of the horizontal (x, y) distance between signals ``a`` and ``b``
    (their first two elements), e.g. the EE and the vehicle frame (S3 ``min_ee_vehicle_distance``)."""
    _, a = _window(columns, attrs, attrs["a"])
    _, b = _window(columns, attrs, attrs["b"])
    return float(np.min(np.hypot(a[:, 0] - b[:, 0], a[:, 1] - b[:, 1]))) if len(a) else None


def _peak_abs_elements(columns, attrs):
    """peak |x| over elements ``first``..``last`` (1-based, inclusive) of ``signal``."""
    _, x = _window(columns, attrs, attrs["signal"])
    x = x[:, int(attrs["first"]) - 1:int(attrs["last"])]
    return float(np.max(np.abs(x))) if x.size else None


def _tracking_position(columns, attrs):
    """:func:`error_block` (rms/itae per axis, max_norm, ...) of the position part (first 3
    elements) of ``desired - actual``: the issue-4 ``metrics.json`` "position" block."""
    t, e = _error(columns, attrs)
    return error_block(t, e[:, :3]) if len(t) else None


def _tracking_orientation(columns, attrs):
    """:func:`error_block` of the SO(3) orientation error (elements 4..6 as roll, pitch, yaw)."""
    t, d = _window(columns, attrs, attrs["desired"])
    _, a = _window(columns, attrs, attrs["actual"])
    return error_block(t, orientation_error(d[:, 3:6], a[:, 3:6])) if len(t) else None


#: An empty window (``t_from`` after the end) gives None.
#: ``kind -> fn(columns, attrs) -> value`` for ``mm:Metric`` elements; ``columns`` maps
#: column names (incl. ``time``) to arrays, ``attrs`` is the element's attribute dict
#: (``signal`` or ``desired``/``actual``, optional ``t_from``). Register new kinds here.
METRIC_KINDS: dict = {
    "peak_abs": _peak_abs,
    "rms": _rms,
    "final": _final,
    "rms_error": _rms_error,
    "itae": _itae,
    "overshoot_percent": _overshoot,
    "min_planar_distance": _min_planar_distance,
    "peak_abs_elements": _peak_abs_elements,
    "tracking_position": _tracking_position,
    "tracking_orientation": _tracking_orientation,
}


def _signal_unit(units: dict, name: str | None) -> str | None:
    if not name:
        return None
    u = units.get(name) or units.get(f"{name}[1]")
    return None if u in (None, "") else u


def _times_s2(u: str | None) -> str | None:
    return None if u is None else ("s2" if u == "1" else f"{u}.s2")


def metric_unit(kind: str, attrs: dict, units: dict) -> str | None:
    """Unit of a ``mm:Metric`` of ``kind`` (attributes ``attrs``) from the results'
    column units: a peak/RMS/final has its signal's unit, an ITAE ``∫ t|e| dt`` that
    unit times s², a planar distance m, an overshoot %. None when unknown."""
    if kind == "peak_abs_elements":  # the unit of its first element
        sig = attrs.get("signal")
        return _signal_unit(units, f"{sig}[{attrs.get('first', 1)}]") if sig else None
    if kind in ("peak_abs", "rms", "final"):
        return _signal_unit(units, attrs.get("signal"))
    if kind == "rms_error":
        return _signal_unit(units, attrs.get("actual"))
    if kind == "itae":
        return _times_s2(_signal_unit(units, attrs.get("actual")))
    if kind == "min_planar_distance":
        return "m"
    if kind == "overshoot_percent":
        return "%"
    return None


#: units of the tracking blocks (:func:`tracking_metrics`): position error in m,
#: orientation error in rad; ITAE ∫ t|e| dt adds s²
TRACKING_UNITS = {"position": {"rms": "m", "itae": "m.s2", "max_norm": "m", "rms_norm": "m", "final_norm": "m"},
                  "orientation": {"rms": "rad", "itae": "rad.s2", "max_norm": "rad", "rms_norm": "rad",
                                  "final_norm": "rad"}}


def dedupe(mets: dict) -> dict:
    """``mets`` without top-level ``position``/``orientation`` blocks that repeat the
    ``tracking`` block's numbers (each family is stored once, under ``tracking``)."""
    tr = mets.get("tracking")
    if not isinstance(tr, dict):
        return mets
    out = dict(mets)
    for key in ("position", "orientation"):
        if key in out and key in tr and same_values(out[key], tr[key]):
            del out[key]
    return out


def same_values(a, b) -> bool:
    """``a == b`` for nested metrics (dicts, lists, floats; NaN equals NaN)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(same_values(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(same_values(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (a != a and b != b)
    return a == b


#: short names that mean the tracking block's (``position.itae`` = ``tracking.position.itae``)
TRACKING_ALIASES = ("position.", "orientation.", "after_transient.")


def flat_metric_unit(name: str, specs: dict | None = None, units: dict | None = None) -> str | None:
    """Unit of a flattened metric name (``tracking.position.itae[2]``, ``peak_wheel_speed``):
    the tracking blocks' from :data:`TRACKING_UNITS`, a declared ``mm:Metric``'s from
    ``specs`` (``{name: (kind, attrs)}``) and the results' column ``units``. None when unknown."""
    parts = name.split("[", 1)[0].split(".")
    if parts and parts[0] == "tracking":
        parts = parts[1:]
    if parts and parts[0] == "after_transient":
        parts = parts[1:]
    if len(parts) >= 2 and parts[0] in TRACKING_UNITS:
        return TRACKING_UNITS[parts[0]].get(parts[1])
    kind, attrs = (specs or {}).get(parts[0], (None, {})) if parts else (None, {})
    return metric_unit(kind, attrs, units or {}) if kind else None
