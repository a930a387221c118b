"""Parameter sweeps: a grid over any experiment keys, run in parallel, resumable.

An experiment file may carry a ``[sweep]`` section::

    [sweep]
    max_points = 5000            # a larger grid needs --yes
    save_trajectories = false    # write trajectory.csv of every point

    [sweep.grid]
    "model.T_max" = [0.6, 0.85, 1.2]
    "reference.alpha" = { linspace = [0.2, 2.9416, 41] }
    "initial.alpha" = { linspace = ["alpha_min", "alpha_max", 41], inset = 0.025 }
    "governor.kind" = ["none", "bisection"]

    [sweep.plot]                 # optional figure of the table
    kind = "heatmap"             # or "lines"
    x = "initial.alpha"
    y = "reference.alpha"        # heatmap only
    values = ["success", "violated", "fell"]
    facet = "governor.kind"      # one panel row per value of this key

``"alpha_min"`` / ``"alpha_max"`` stand for the attainable interval of the
base experiment's model.  Every point is the base experiment with the grid
values applied, validated like any experiment file.  Results are keyed by a
hash of the resolved point and the coopctl version: re-running skips the
points already done, so an interrupted sweep resumes.
"""

from __future__ import annotations

import concurrent.futures
import csv
import hashlib
import itertools
import json
import os
import sys
import traceback
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__
from .config import apply_overrides, dump_experiment, parse_experiment
from .equilibria import attainable_interval
from .spec import ConfigError

__all__ = ["SweepSpec", "parse_sweep", "run_sweep", "run_point", "write_outputs", "TIMING_COLUMNS"]

TIMING_COLUMNS = ("wall_s", "governor_update_mean_s", "governor_update_max_s")
"""Columns that vary from run to run (excluded when comparing tables)."""
SWEEP_KEYS = ("grid", "cases", "max_points", "save_trajectories", "plot")


class SweepSpec:
    """A parsed ``[sweep]`` section: the base data and the list of points.

    Attributes
    ----------
    keys
        The swept dotted keys, in file order.
    points
        One tuple of values per point (cartesian product of the grid).
    """

    def __init__(self, base: dict[str, Any], grid: dict[str, list[Any]], max_points: int,
                 save_trajectories: bool, plot: dict[str, Any] | None,
                 cases: list[tuple[str, dict[str, Any]]] | None = None) -> None:
        self.base = base
        self.cases = dict(cases or [])
        self.keys = (["case"] if cases else []) + list(grid)
        self.values = ([[label for label, _ in cases]] if cases else []) + [grid[k] for k in grid]
        self.points = list(itertools.product(*self.values))
        self.max_points = max_points
        self.save_trajectories = save_trajectories
        self.plot = plot

    def point_data(self, values: Sequence[Any]) -> dict[str, Any]:
        """The experiment data (TOML-like dict) of one point."""
        assignments = dict(zip(self.keys, values, strict=True))
        data = self.base
        if "case" in assignments and self.cases:
            data = apply_overrides(data, self.cases[assignments.pop("case")])
        return apply_overrides(data, assignments)


def _grid_values(key: str, spec: Any, base: Mapping[str, Any]) -> list[Any]:
    if isinstance(spec, list):
        values = spec
    elif isinstance(spec, dict):
        unknown = sorted(set(spec) - {"linspace", "inset"})
        if unknown or "linspace" not in spec:
            raise ConfigError(f"sweep.grid.{key}: expected a list or {{linspace = [start, stop, n], inset = ...}}")
        lin = spec["linspace"]
        if not (isinstance(lin, list) and len(lin) == 3 and isinstance(lin[2], int) and not isinstance(lin[2], bool)):
            raise ConfigError(f"sweep.grid.{key}.linspace must be [start, stop, n] with an integer n")
        model = parse_experiment({k: v for k, v in base.items() if k == "model"}).model
        lo, hi = attainable_interval(model)
        inset = float(spec.get("inset", 0.0))
        ends = []
        for end, sign in ((lin[0], 1), (lin[1], -1)):
            if end == "alpha_min":
                ends.append(lo + inset)
            elif end == "alpha_max":
                ends.append(hi - inset)
            elif isinstance(end, (int, float)) and not isinstance(end, bool):
                ends.append(float(end) + sign * inset)
            else:
                raise ConfigError(f"sweep.grid.{key}.linspace: {end!r} is not a number, 'alpha_min' or 'alpha_max'")
        values = [float(x) for x in np.linspace(ends[0], ends[1], lin[2])]
    else:
        raise ConfigError(f"sweep.grid.{key}: expected a list of values, got {spec!r}")
    if not values:
        raise ConfigError(f"sweep.grid.{key} is empty: a grid needs at least one value per key")
    return values


def parse_sweep(data: Mapping[str, Any]) -> SweepSpec:
    """Parse and check the ``[sweep]`` section of experiment data.

    Raises
    ------
    ConfigError
        No or an empty grid, a grid key that is not an experiment key (the
        error names it), or a value that makes an invalid experiment.
    """
    table = data.get("sweep")
    if not isinstance(table, dict):
        raise ConfigError("the experiment file has no [sweep] section")
    unknown = sorted(set(table) - set(SWEEP_KEYS))
    if unknown:
        raise ConfigError(f"unknown key sweep.{unknown[0]}; known keys of [sweep]: {', '.join(SWEEP_KEYS)}")
    base = {k: v for k, v in data.items() if k != "sweep"}
    grid_spec = table.get("grid", {})
    cases = _cases(table.get("cases"))
    if not isinstance(grid_spec, dict) or (not grid_spec and not cases):
        raise ConfigError("sweep.grid is empty: give at least one key, e.g. \"model.T_max\" = [0.6, 0.85]")
    grid = {key: _grid_values(key, spec, base) for key, spec in grid_spec.items()}
    max_points = table.get("max_points", 5000)
    if isinstance(max_points, bool) or not isinstance(max_points, int) or max_points < 1:
        raise ConfigError(f"sweep.max_points = {max_points!r}: must be a positive integer")
    save = table.get("save_trajectories", False)
    if not isinstance(save, bool):
        raise ConfigError(f"sweep.save_trajectories = {save!r}: expected true or false")
    plot = table.get("plot")
    if plot is not None and not isinstance(plot, dict):
        raise ConfigError("[sweep.plot] must be a table")
    spec = SweepSpec(base, grid, max_points, save, plot, cases)
    for label, sets in cases or []:
        try:
            parse_experiment(apply_overrides(base, sets))
        except ConfigError as exc:
            raise ConfigError(f"sweep case {label!r} is not valid: {exc}") from None
    # every key must be a real experiment key: validate each key with its first value
    for key, values in grid.items():
        try:
            parse_experiment(apply_overrides(base, {key: values[0]}))
        except ConfigError as exc:
            raise ConfigError(f"sweep.grid key {key!r} is not valid: {exc}") from None
    return spec


def _cases(cases: Any) -> list[tuple[str, dict[str, Any]]] | None:
    """``[[sweep.cases]]``: a list of ``{label = "...", set = {"section.key" = value, ...}}``."""
    if cases is None:
        return None
    if not isinstance(cases, list) or not cases:
        raise ConfigError("sweep.cases must be a non-empty list of tables {label = ..., set = {...}}")
    out = []
    for i, case in enumerate(cases):
        if not isinstance(case, dict) or set(case) - {"label", "set"} or not isinstance(case.get("label"), str):
            raise ConfigError(f"sweep.cases[{i}] must be a table with a string label and a set table")
        sets = case.get("set", {})
        if not isinstance(sets, dict):
            raise ConfigError(f"sweep.cases[{i}].set must be a table of \"section.key\" = value")
        out.append((case["label"], sets))
    labels = [c[0] for c in out]
    if len(set(labels)) != len(labels):
        raise ConfigError("sweep.cases labels must be unique")
    return out


def point_hash(data: Mapping[str, Any]) -> str:
    """Key of a point: hash of its resolved experiment and the coopctl version."""
    text = dump_experiment(parse_experiment(data)) + __version__
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def run_point(data: dict[str, Any], trajectory_dir: str | None = None) -> dict[str, Any]:
    """Run one point; never raises: an error is returned as ``{"error": ...}``.

    Top level so that process pools and Dask workers can pickle it.
    """
    from .metrics import compute_metrics
    from .results import write_run
    from .simulation import simulate

    try:
        exp = parse_experiment(data)
        traj = simulate(exp)
        if trajectory_dir is not None:
            metrics = write_run(traj, trajectory_dir, figure=False)
        else:
            metrics = compute_metrics(traj)
        return {"metrics": metrics, "error": None}
    except Exception as exc:  # a failed point is recorded, the sweep goes on
        return {"metrics": {}, "error": f"{type(exc).__name__}: {exc}",
                "traceback": traceback.format_exc(limit=3)}


def _flat(metrics: Mapping[str, Any]) -> dict[str, Any]:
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


def _progress(total: int, initial: int):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit="pt", desc="sweep", file=sys.stderr, dynamic_ncols=True,
                mininterval=0.5 if sys.stderr.isatty() else 5.0,
                bar_format="{desc}: {n_fmt}/{total_fmt} points [{elapsed}<{remaining}, {rate_fmt}]")


def run_sweep(spec: SweepSpec, out: str | Path, jobs: int | None = None, executor: str = "process",
              scheduler: str | None = None, yes: bool = False,
              on_result: Callable[[str], None] | None = None) -> list[dict[str, Any]]:
    """Run every point not yet done; write ``points/``, ``table.csv`` (and ``table.parquet``).

    Parameters
    ----------
    spec
        The parsed sweep.
    out
        Output folder.
    jobs
        Worker processes (default: the number of CPUs).
    executor
        ``"process"`` (default), ``"serial"`` or ``"dask"`` (with ``scheduler``,
        the address of a Dask distributed scheduler, or a ``distributed.Client``).
    yes
        Allow a grid larger than ``max_points``.
    on_result
        Called with each finished point's hash (tests use it to interrupt).

    Returns
    -------
    list of dict
        The rows of the table, in grid order.
    """
    n = len(spec.points)
    if n > spec.max_points and not yes:
        raise ConfigError(f"the sweep has {n} points, more than sweep.max_points = {spec.max_points}; "
                          "pass --yes to run it anyway")
    if executor not in ("process", "serial", "dask"):
        raise ConfigError(f"--executor {executor!r}: allowed process, serial, dask")
    out = Path(out)
    (out / "points").mkdir(parents=True, exist_ok=True)
    datas = [spec.point_data(p) for p in spec.points]
    hashes = []
    for data in datas:
        try:
            hashes.append(point_hash(data))
        except ConfigError as exc:  # an invalid combination is a failed point, not a failed sweep
            hashes.append(hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()[:16])
            _store(out, hashes[-1], {"metrics": {}, "error": f"ConfigError: {exc}"})
    todo = [i for i, hsh in enumerate(hashes) if not (out / "points" / f"{hsh}.json").exists()]
    bar = _progress(n, n - len(todo))
    traj_dir = (lambda h: str(out / "points" / h)) if spec.save_trajectories else (lambda h: None)

    def finish(i: int, result: dict[str, Any]) -> None:
        _store(out, hashes[i], result)
        bar.update(1)
        if on_result is not None:
            on_result(hashes[i])

    try:
        if executor == "serial" or (executor == "process" and (jobs or os.cpu_count() or 1) == 1):
            for i in todo:
                finish(i, run_point(datas[i], traj_dir(hashes[i])))
        elif executor == "process":
            with concurrent.futures.ProcessPoolExecutor(max_workers=jobs or os.cpu_count()) as pool:
                futures = {pool.submit(run_point, datas[i], traj_dir(hashes[i])): i for i in todo}
                for fut in concurrent.futures.as_completed(futures):
                    finish(futures[fut], fut.result())
        else:
            _run_dask(scheduler, todo, datas, hashes, traj_dir, finish)
    finally:
        bar.close()
    rows = _table(spec, out, hashes)
    for i, data in enumerate(datas):
        cfg = out / "points" / f"{hashes[i]}.toml"
        if not cfg.exists():
            try:
                cfg.write_text(dump_experiment(parse_experiment(data)))
            except ConfigError:
                pass
    return rows


def _run_dask(scheduler: Any, todo, datas, hashes, traj_dir, finish) -> None:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise ConfigError("--executor dask needs the 'dask' extra: pip install 'coopctl[dask]'") from None
    if scheduler is None:
        raise ConfigError("--executor dask needs --scheduler ADDRESS (e.g. tcp://127.0.0.1:8786)")
    client = scheduler if isinstance(scheduler, Client) else Client(scheduler)
    try:
        futures = {client.submit(run_point, datas[i], traj_dir(hashes[i]), pure=False): i for i in todo}
        for fut in as_completed(list(futures)):
            finish(futures[fut], fut.result())
    finally:
        if client is not scheduler:
            client.close()


def _store(out: Path, hsh: str, result: dict[str, Any]) -> None:
    from .results import json_safe

    path = out / "points" / f"{hsh}.json"
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    tmp.write_text(json.dumps(json_safe(result), indent=1))
    os.replace(tmp, path)  # a killed sweep never leaves a half-written point


def _table(spec: SweepSpec, out: Path, hashes: list[str]) -> list[dict[str, Any]]:
    rows = []
    for values, hsh in zip(spec.points, hashes, strict=True):
        result = json.loads((out / "points" / f"{hsh}.json").read_text())
        row = {k: v for k, v in zip(spec.keys, values, strict=True)}
        row["point"] = hsh
        row["status"] = "failed" if result.get("error") else "ok"
        row["error"] = result.get("error") or ""
        row.update(_flat(result.get("metrics", {})))
        rows.append(row)
    columns = list(dict.fromkeys(c for row in rows for c in row))
    with open(out / "table.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        pass
    else:
        arrays = {}
        for c in columns:
            values = [r.get(c) for r in rows]
            try:
                arrays[c] = pa.array(values)
            except (pa.ArrowInvalid, pa.ArrowTypeError):  # mixed types (e.g. "inf" markers): as text
                arrays[c] = pa.array([None if v is None else str(v) for v in values])
        pq.write_table(pa.table(arrays), out / "table.parquet")
    return rows


def write_outputs(spec: SweepSpec, rows: list[dict[str, Any]], out: str | Path, title: str = "") -> int:
    """Write the sweep's figure (as ``[sweep.plot]`` asks) and ``sweep.json``; return the failed count."""
    from .plotting import plot_overlay, plot_sweep, save_figure

    out = Path(out)
    failed = sum(r["status"] == "failed" for r in rows)
    if spec.plot:
        if spec.plot.get("kind") == "overlay":
            series = spec.plot.get("series", spec.keys[0])
            runs = []
            for r in rows:
                path = out / "points" / r["point"] / "trajectory.csv"
                if r["status"] == "ok" and path.exists():
                    runs.append((str(r[series]), np.loadtxt(path, delimiter=",", skiprows=1)))
            a_max = attainable_interval(parse_experiment(spec.point_data(spec.points[0])).model)[1]
            save_figure(plot_overlay(runs, a_max, title), out / "figure")
        else:
            save_figure(plot_sweep([r for r in rows if r["status"] == "ok"], spec.plot, title), out / "figure")
    (out / "sweep.json").write_text(json.dumps({"title": title, "keys": spec.keys, "points": len(rows),
                                                "failed": failed}, indent=2) + "\n")
    return failed
