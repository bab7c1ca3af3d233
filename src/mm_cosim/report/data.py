"""Read result folders (one run, or a sweep) for reports and sweep plots.

A run folder holds ``manifest.json``, ``metrics.json`` and ``timeseries.parquet``
(``time`` + ``component.variable`` columns). The tracking pair (desired vs actual pose)
is taken from, in order: the manifest's or metrics' ``tracking`` entry, the SSD's
``org.mm-cosim.metrics`` annotation (``mm:Tracking desired=... actual=...``) of the SSP
named in the manifest, or columns named ``*.pose_d[i]`` / ``*.ee_pose[i]``.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..metrics import orientation_error


@dataclass
class RunData:
    path: Path
    manifest: dict
    metrics: dict
    columns: dict[str, np.ndarray]
    desired: str | None = None  # component.port base name
    actual: str | None = None
    label: str = ""
    events: list = field(default_factory=list)  # {"t", "label"} dicts or (t, target, kind, phase)
    units: dict = field(default_factory=dict)  # column -> unit (the parquet metadata)

    @property
    def time(self) -> np.ndarray:
        return self.columns.get("time", np.zeros(0))

    def port(self, base: str) -> np.ndarray | None:
        """``comp.port`` -> (N, n) array of ``comp.port[1..n]`` (or the scalar column)."""
        if base in self.columns:
            return self.columns[base][:, None]
        cols, i = [], 1
        while f"{base}[{i}]" in self.columns:
            cols.append(self.columns[f"{base}[{i}]"])
            i += 1
        return np.column_stack(cols) if cols else None

    def tracking(self) -> tuple[np.ndarray, np.ndarray] | None:
        if not (self.desired and self.actual):
            return None
        d, a = self.port(self.desired), self.port(self.actual)
        if d is None or a is None:
            return None
        n = min(d.shape[1], a.shape[1])
        return d[:, :n], a[:, :n]

    def error_norms(self) -> dict[str, np.ndarray]:
        """``position`` |p_d - p| (m) and, for 6-element poses, ``orientation`` |log(R_d Rᵀ)| (rad)."""
        tr = self.tracking()
        if tr is None:
            return {}
        d, a = tr
        out = {"position": np.linalg.norm(d[:, :3] - a[:, :3], axis=1)}
        if d.shape[1] >= 6:
            out["orientation"] = np.linalg.norm(orientation_error(d[:, 3:6], a[:, 3:6]), axis=1)
        return out


def _read_json(p: Path) -> dict:
    if not p.is_file():
        return {}
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise ConfigError(f"invalid JSON: {e}", source=str(p)) from e


def read_timeseries(path: Path) -> dict[str, np.ndarray]:
    import pyarrow.parquet as pq

    t = pq.read_table(path)
    return {n: np.asarray(t.column(n).to_numpy(zero_copy_only=False), dtype=float)
            for n in t.column_names if _numeric(t.schema.field(n).type)}


def _numeric(tp) -> bool:
    import pyarrow as pa

    return pa.types.is_floating(tp) or pa.types.is_integer(tp) or pa.types.is_boolean(tp)


def tracking_from_ssd(ssp: str | Path | None) -> tuple[str, str] | None:
    if not ssp:
        return None
    p = Path(ssp)
    ssd = p / "SystemStructure.ssd" if p.is_dir() else p
    if ssd.suffix != ".ssd" or not ssd.is_file():
        return None
    from lxml import etree

    try:
        root = etree.parse(str(ssd)).getroot()
    except etree.XMLSyntaxError:
        return None
    for tag in ("{*}Tracking", "{*}Metric"):  # a Tracking pair first, else a metric's pair
        for el in root.iter(tag):
            if el.get("desired") and el.get("actual"):
                return el.get("desired"), el.get("actual")
    return None


def _guess_tracking(columns: dict) -> tuple[str, str] | None:
    bases = {c.split("[", 1)[0] for c in columns if c.endswith("[1]")}
    des = sorted(b for b in bases if b.endswith("_d") or b.endswith(".pose_d") or b.endswith(".mu_d"))
    act = sorted(b for b in bases if b.endswith("ee_pose") or b.endswith(".mu"))
    return (des[0], act[0]) if des and act else None


def load_run(path: str | Path, label: str | None = None) -> RunData:
    """Read one run folder. Raises :class:`ConfigError` naming the folder when it is not one."""
    from ..results import recover_results

    p = Path(path)
    ts = p / "timeseries.parquet"
    if p.is_dir():
        recover_results(p)  # a killed run's spill becomes its timeseries.parquet (no-op otherwise)
    if not p.is_dir() or not (ts.is_file() or (p / "manifest.json").is_file()):
        raise ConfigError("not a run folder (no timeseries.parquet / manifest.json)", source=str(p))
    manifest = _read_json(p / "manifest.json")
    metrics = _read_json(p / "metrics.json")
    columns = read_timeseries(ts) if ts.is_file() else {}
    pair = None
    for tr in (manifest.get("tracking"), metrics.get("tracking")):
        if isinstance(tr, dict) and isinstance(tr.get("desired"), str) and isinstance(tr.get("actual"), str):
            pair = (tr["desired"], tr["actual"])
            break
    pair = pair or tracking_from_ssd(manifest.get("ssp")) or _guess_tracking(columns)
    events = manifest.get("events") or manifest.get("faults") or []
    if not isinstance(events, list):
        events = []
    events = [e for e in events if isinstance(e, dict) or (isinstance(e, (list, tuple)) and len(e) >= 2)]
    units = {}
    if ts.is_file():
        try:
            from ..results import read_units

            units = read_units(p)
        except Exception:  # noqa: BLE001 - a report without units is still a report
            units = {}
    return RunData(p, manifest, metrics, columns, *(pair or (None, None)),
                   label=label or p.name, events=events, units=units)


def is_sweep(path: str | Path) -> bool:
    p = Path(path)
    return p.is_dir() and (p / "sweep_manifest.json").is_file()
