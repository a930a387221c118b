"""Writing a run's results: metrics.json, trajectory.csv, config.toml and a figure."""

from __future__ import annotations

import contextlib
import json
import math
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from .config import dump_experiment
from .metrics import compute_metrics
from .model import II
from .simulation import SIGNAL_NAMES, signals_at

__all__ = ["write_run", "write_analysis", "json_safe", "atomic_path", "TRAJECTORY_COLUMNS"]

TRAJECTORY_COLUMNS = ("t", "x", "x_dot", "alpha", "alpha_dot", "beta", "beta_dot", "x_applied",
                      "alpha_applied", "u1", "u2", "u3", "alpha_integral")


def json_safe(obj: Any) -> Any:
    """Replace non-finite floats by strings ("inf", "-inf", "nan") recursively."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        return f if math.isfinite(f) else ("nan" if math.isnan(f) else ("inf" if f > 0 else "-inf"))
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; when the block ends without error, rename it onto
    ``path`` (one ``os.replace``), so that a reader never sees a half-written file.

    The temporary name keeps the suffix, so that writers that pick a format by it (matplotlib,
    Pillow) still do.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.stem}-{os.getpid()}-tmp{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _write_text(path: Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_run(traj, out: str | Path, figure: bool = True) -> dict[str, Any]:
    """Write a trajectory's results into the folder ``out``; return the metrics.

    trajectory.csv's u1, u2, u3 are the control law at the recorded state
    (with a sampled or delayed controller: the law's value there, not the
    held command).
    """
    from .plotting import plot_states, save_figure

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    exp = traj.experiment
    metrics = compute_metrics(traj)
    _write_text(out / "metrics.json", json.dumps(json_safe(metrics), indent=2) + "\n")
    _write_text(out / "config.toml", dump_experiment(exp))
    stride = int(round(exp.simulation.output_step / exp.fine_step))
    S, V = traj.states[::stride], traj.applied[::stride]
    sig = signals_at(S, V, exp)
    u = sig[:, [SIGNAL_NAMES.index(n) for n in ("u1", "u2", "u3")]]
    table = np.column_stack([traj.t[::stride], S[:, :II], V, u, S[:, II]])
    header = ",".join(TRAJECTORY_COLUMNS)
    with atomic_path(out / "trajectory.csv") as tmp:
        np.savetxt(tmp, table, delimiter=",", header=header, comments="", fmt="%.10g")
    if figure:
        fig = plot_states([(exp.title or exp.governor.kind, traj)], exp.title)
        with atomic_path(out / "states.png") as tmp:
            save_figure(fig, tmp.with_suffix(""))
    return metrics


def write_analysis(exp, out: str | Path, figure: bool = True) -> dict[str, Any]:
    """Write analysis.json, config.toml and the gain-map figure of an experiment into ``out``."""
    from .analysis import analyze, gain_sweep, gamma_out_linearized
    from .plotting import plot_gain_map, save_figure

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    report = analyze(exp)
    k_p = np.geomspace(0.1, 100.0, 61)
    k_v = np.geomspace(0.01, 30.0, 61)
    sweep = gain_sweep(exp.model, exp.controller, k_p, k_v)
    fraction = float(np.mean(sweep * report["gamma_out_linearized"] < 1))
    report["gain_sweep"] = {"k_pbeta": [k_p[0], k_p[-1], len(k_p)], "k_vbeta": [k_v[0], k_v[-1], len(k_v)],
                            "fraction_small_gain_holds_linearized": fraction}
    _write_text(out / "analysis.json", json.dumps(json_safe(report), indent=2) + "\n")
    _write_text(out / "config.toml", dump_experiment(exp))
    if figure:
        g_out = gamma_out_linearized(exp.reference.vector(), exp.model, exp.controller)
        fig = plot_gain_map(k_p, k_v, sweep, g_out, (exp.controller.k_pbeta, exp.controller.k_vbeta),
                            f"{exp.controller.thrust_law} law, T_max = {exp.model.T_max:g} N, "
                            f"alpha_d = {exp.reference.alpha:.4g} rad")
        with atomic_path(out / "small_gain_map.png") as tmp:
            save_figure(fig, tmp.with_suffix(""))
    return report
