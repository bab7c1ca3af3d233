"""The documented Python API (docs/api.md): everything a script needs, importable from
``mm_cosim`` directly.

>>> import mm_cosim
>>> res = mm_cosim.run_ssp("ssp/demo_pid", ssv="gains", stop_time=0.5, out=OUT)
>>> res.status, res.manifest["n_steps"]
('complete', 500)
>>> df = mm_cosim.load_results(OUT)                      # pandas DataFrame, time first
>>> list(df.columns[:3]), df.attrs["units"]["time"]
(['time', 'ref.r', 'pid.u'], 's')
>>> round(float(df["plant.x"].iloc[-1]), 6) == round(float(res.columns["plant.x"][-1]), 6)
True
>>> tab = mm_cosim.load_results(OUT, kind="arrow", variables=["plant.x"])  # pyarrow Table
>>> tab.column_names
['time', 'plant.x']
>>> sorted(mm_cosim.load_results(OUT).attrs["metrics"])[:2]
['final_position', 'itae']
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Iterable

from .errors import ConfigError


def load_results(path: str | os.PathLike, *, kind: str = "pandas", variables: Iterable[str] | None = None):
    """A results folder (``mm-cosim run -o DIR``, ``run_ssp(out=DIR)``) as a table.

    ``kind="pandas"`` (default): a :class:`pandas.DataFrame` with ``time`` (s) first and one
    column per recorded ``component.variable``; ``df.attrs`` holds ``units`` (column ->
    unit), ``manifest`` and ``metrics`` (the folder's JSON files). ``kind="arrow"``: the
    :class:`pyarrow.Table` as stored (units in the schema metadata ``mm_cosim.units``).
    ``variables``: column names or vector base names (``plant.ee_pose`` selects
    ``plant.ee_pose[1]`` ..); ``time`` is always kept. Bad input raises ConfigError.
    """
    import pyarrow.parquet as pq

    from .results import MANIFEST, METRICS, TIMESERIES, recover_results

    p = Path(path)
    f = p / TIMESERIES
    recover_results(p)  # a killed run's spill becomes its timeseries.parquet (no-op otherwise)
    if not f.is_file():
        raise ConfigError(f"not a results folder (no {TIMESERIES})", source=str(p))
    if kind not in ("pandas", "arrow"):
        raise ConfigError(f"kind must be 'pandas' or 'arrow', got {kind!r}", element="kind")
    table = pq.read_table(f)
    if variables is not None:
        names = table.column_names
        keep = ["time"]
        for v in variables:
            hit = [n for n in names if n == v or n.startswith(v + "[")]
            if not hit:
                from .cli.common import suggest

                close = suggest(v, names)
                hint = f"; did you mean {' or '.join(close)}?" if close else ""
                raise ConfigError(f"no column '{v}' in the results{hint}", source=str(f), element=v)
            keep += [n for n in hit if n not in keep]
        table = table.select(keep)
    if kind == "arrow":
        return table
    try:
        import pandas  # noqa: F401
    except ImportError:
        raise ConfigError("kind='pandas' needs pandas (pip install 'mm-cosim[pandas]'); "
                          "kind='arrow' returns the pyarrow Table", element="kind") from None
    df = table.to_pandas()
    md = table.schema.metadata or {}
    df.attrs["units"] = json.loads(md.get(b"mm_cosim.units", b"{}"))
    for key, name in (("manifest", MANIFEST), ("metrics", METRICS)):
        q = p / name
        df.attrs[key] = json.loads(q.read_text(encoding="utf-8")) if q.is_file() else {}
    return df
