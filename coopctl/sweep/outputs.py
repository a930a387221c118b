"""A sweep's outputs: ``table.csv`` (and ``table.parquet``), the ``[sweep.plot]`` figure and ``sweep.json``."""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..config import plant_of
from ..results import trajectory_columns
from .spec import SweepSpec
from .store import atomic_write

__all__ = ["build_rows", "write_table", "write_outputs"]


def _flat(metrics: Mapping[str, Any]) -> dict[str, Any]:
    """One level of nested tables flattened to ``outer.inner`` columns; lists (no scalar) left out."""
    out = {}
    for k, v in metrics.items():
        if isinstance(v, dict):
            for k2, v2 in v.items():
                out[f"{k}.{k2}"] = v2
        elif isinstance(v, (list, tuple)):
            continue
        else:
            out[k] = v
    return out


def build_rows(spec: SweepSpec, keys: Sequence[str], results: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The table rows, in grid order: swept values, ``point`` (its key), where its files are, ``status``,
    ``error``, metrics.

    ``point_file`` is the point's resolved experiment relative to the sweep's folder
    (``points/<key>.toml``, beside its result ``points/<key>.json``; ``coopctl run`` reruns it);
    ``folder`` is ``points/<key>/``, which holds its ``trajectory.csv`` when the sweep saves
    trajectories (``""`` otherwise, and both ``""`` for an invalid combination of keys,
    which is never stored).
    """
    rows = []
    for values, key, result in zip(spec.points, keys, results, strict=True):
        row = dict(zip(spec.keys, values, strict=True))
        row["point"] = key
        stored = not key.startswith("invalid-")  # an invalid combination of keys is never stored
        row["point_file"] = f"points/{key}.toml" if stored else ""
        row["folder"] = f"points/{key}/" if stored and spec.save_trajectories else ""
        row["status"] = "failed" if result.get("error") else "ok"
        row["error"] = result.get("error") or ""
        row.update(_flat(result.get("metrics", {})))
        rows.append(row)
    return rows


def write_table(rows: Sequence[Mapping[str, Any]], out: Path) -> None:
    """Write ``table.csv`` (and ``table.parquet`` where pyarrow is installed), each atomically."""
    columns = list(dict.fromkeys(c for row in rows for c in row))
    buf = io.StringIO(newline="")
    writer = csv.DictWriter(buf, fieldnames=columns)
    writer.writeheader()
    writer.writerows(rows)
    atomic_write(out / "table.csv", buf.getvalue())
    try:  # optional: the 'parquet' extra
        import pyarrow as pa  # optional: the 'parquet' extra writes table.parquet too
        import pyarrow.parquet as pq  # optional: the 'parquet' extra (its writer)
    except ImportError:
        return
    arrays = {}
    for c in columns:
        values = [r.get(c) for r in rows]
        try:
            arrays[c] = pa.array(values)
        except (pa.ArrowInvalid, pa.ArrowTypeError):  # mixed types (e.g. "inf" markers): as text
            arrays[c] = pa.array([None if v is None else str(v) for v in values])
    tmp = out / ".table.parquet.tmp"
    pq.write_table(pa.table(arrays), tmp)
    tmp.replace(out / "table.parquet")


def write_outputs(spec: SweepSpec, rows: Sequence[Mapping[str, Any]], out: str | Path, title: str = "") -> int:
    """Write the sweep's figure (as ``[sweep.plot]`` asks) and ``sweep.json``; return the failed count."""
    from ..plotting import plant_figure, plot_overlay, plot_sweep, save_figure  # lazy: matplotlib (0.7 s), in no worker

    out = Path(out)
    failed = sum(r["status"] == "failed" for r in rows)
    ok = [r for r in rows if r["status"] == "ok"]
    if spec.plot and ok:
        if spec.plot["kind"] == "overlay":
            series = spec.plot.get("series", spec.keys[0])
            runs = []
            for r in ok:
                path = out / "points" / r["point"] / "trajectory.csv"
                if path.exists():
                    runs.append((str(r[series]), np.loadtxt(path, delimiter=",", skiprows=1)))
            plant = plant_of(spec.base)
            if "overlay" in plant.figures:
                # the base experiment's plant draws it; its limits from the first point's metrics row
                save_figure(plant_figure(plant, "overlay")(runs, ok[0], title), out / "figure")
            else:  # any plant's: its trajectory columns by name
                save_figure(plot_overlay(runs, trajectory_columns(plant), plant, title), out / "figure")
        else:
            save_figure(plot_sweep(ok, spec.plot, title, plant_of(spec.base)), out / "figure")
    atomic_write(out / "sweep.json", json.dumps({"title": title, "keys": spec.keys, "points": len(rows),
                                                 "failed": failed}, indent=2) + "\n")
    return failed
