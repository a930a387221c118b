"""Writing a run's results (metrics.json, trajectory.csv, config.toml, a figure) and an analysis's."""

from __future__ import annotations

import contextlib
import json
import math
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from . import analysis
from .analysis import sampled_loop_check, sampled_loops, sampled_stability_map
from .config import dump_experiment
from .horizon import horizon_verdict
from .kernel import SIGNAL_NAMES
from .metrics import compute_metrics
from .plants.rod.model import II, INPUTS, MEASURED_STATES, STATE
from .simulation import signals_at

__all__ = ["write_run", "write_analysis", "write_sampled_map", "sampled_loop_stable", "json_safe",
           "atomic_path", "TRAJECTORY_COLUMNS", "SAMPLED_MAP_COLUMNS"]

TRAJECTORY_COLUMNS = ("t", *MEASURED_STATES, "x_applied", "alpha_applied", *INPUTS, STATE[-1])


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


def _plotting() -> ModuleType:
    """:mod:`coopctl.plotting`, imported when a figure is drawn."""
    # lazy: matplotlib takes about 0.7 s to import, and a sweep's points draw no figure
    from . import plotting

    return plotting


def _write_text(path: Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_run(traj, out: str | Path, figure: bool = True) -> dict[str, Any]:
    """Write a trajectory's results into the folder ``out``; return the metrics.

    trajectory.csv's u1, u2, u3 are the control law at the recorded state
    (with a sampled or delayed controller: the law's value there, not the
    held command).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    exp = traj.experiment
    metrics = compute_metrics(traj)
    metrics["sampled_loop_stable"] = sampled_loop_stable(exp)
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
        plotting = _plotting()
        draw = plotting.plant_figure(exp.plant.definition, "run")
        fig = draw([(plotting.governor_caption(exp), traj)], plotting.figure_title(exp))
        with atomic_path(out / "states.png") as tmp:
            plotting.save_figure(fig, tmp.with_suffix(""))
    return metrics


def sampled_loop_stable(exp) -> bool | None:
    """``sampled_loop_stable`` of metrics.json: the sampled loop's linear verdict, ``None`` if continuous.

    See :func:`coopctl.analysis.sampled_loop_check`.
    """
    if not exp.disturbances.sampled or exp.disturbances.delay_too_long("the sampled-loop check"):
        # a delay too long for the analysis is no verdict (the command line says so in a warning)
        return None
    try:
        check = sampled_loop_check(exp, limits=False)
    except (FloatingPointError, np.linalg.LinAlgError):
        # no linearization there: the run's own metrics still get written
        return None
    return None if check is None else check["stable"]


SAMPLED_MAP_COLUMNS = ("sample_time_s", "delay_samples", "delay_s", "spectral_radius", "stable")
SAMPLED_MAP_DELAYS = np.arange(0, 9)
"""Delays [samples] of the sampled-stability map."""


def _sampled_map_grid(report: dict[str, Any], loop) -> np.ndarray:
    """Sample times [s] of the map: up to twice the no-delay limit, and past the experiment's own."""
    limit = report["max_stable_sample_time_s"]["no_delay"]
    if limit is None:
        # no limit (unstable or stable everywhere): span a few fastest time constants
        limit = 2.0 / float(np.max(np.abs(np.linalg.eigvals(loop.continuous))))
    hi = 2.0 * limit
    ts = report["sampled"]["sample_time_s"]
    if ts is not None:
        hi = max(hi, 1.25 * ts)
    return np.linspace(hi / 120, hi, 120)


def write_sampled_map(exp, report: dict[str, Any], out: str | Path, figure: bool = True) -> np.ndarray:
    """Write ``sampled_stability.csv`` (and ``.png``): the closed loop's spectral radius over (T, delay).

    Parameters
    ----------
    exp
        The experiment (its operating point and controller model).
    report
        Its :func:`coopctl.analysis.analyze` report (the limits and the experiment's point).
    out
        Output folder.

    Returns
    -------
    np.ndarray
        The table, shape (n, 5), columns :data:`SAMPLED_MAP_COLUMNS`.
    """
    out = Path(out)
    loop = sampled_loops(exp.reference.vector(), exp.model, exp.controller, exp.controller_estimate)["closed_loop"]
    T = _sampled_map_grid(report, loop)
    rho = sampled_stability_map(loop, T, SAMPLED_MAP_DELAYS)
    TT, DD = np.meshgrid(T, SAMPLED_MAP_DELAYS)
    table = np.column_stack([TT.ravel(), DD.ravel(), (TT * DD).ravel(), rho.ravel(), (rho < 1).ravel()])
    with atomic_path(out / "sampled_stability.csv") as tmp:
        np.savetxt(tmp, table, delimiter=",", header=",".join(SAMPLED_MAP_COLUMNS),
                   comments="", fmt=["%.6g", "%d", "%.6g", "%.8g", "%d"])
    if figure:
        plotting = _plotting()
        fig = plotting.plot_sampled_map(T, SAMPLED_MAP_DELAYS, rho, _row_limits(loop, T, rho), report, exp)
        with atomic_path(out / "sampled_stability.png") as tmp:
            plotting.save_figure(fig, tmp.with_suffix(""))
    return table


def _row_limits(loop, T: np.ndarray, rho: np.ndarray) -> list[tuple[float, int]]:
    """Per delay row, the first unstable sample time [s], bisected between the map's cells."""
    out = []
    for i, d in enumerate(SAMPLED_MAP_DELAYS):
        bad = np.flatnonzero(rho[i] >= 1.0)
        if bad.size == 0 or bad[0] == 0:
            continue
        lo, hi = float(T[bad[0] - 1]), float(T[bad[0]])
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if loop.spectral_radius(mid, int(d)) < 1.0 else (lo, mid)
        out.append((0.5 * (lo + hi), int(d)))
    return out


ANALYSIS_STEPS = ("continuous loops", "sampled loop: limits and delay", "horizon verdict", "gain map",
                  "sampled-stability map", "small-gain figure")
"""The steps :func:`write_analysis` reports to its ``progress`` callback, in order."""


def write_analysis(exp, out: str | Path, figure: bool = True,
                   progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Write analysis.json, config.toml, the gain-map figure and the sampled-stability map into ``out``.

    Parameters
    ----------
    exp
        The experiment.
    out
        Output folder.
    figure
        Also draw the figures.
    progress
        Called with each of :data:`ANALYSIS_STEPS` as it starts.

    Returns
    -------
    dict
        The report of :func:`coopctl.analysis.analyze`, with ``gain_sweep`` and ``horizon``
        (:func:`coopctl.horizon.horizon_verdict`).
    """
    step = progress or (lambda _name: None)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    report = analysis.analyze(exp, progress=step)
    step("horizon verdict")
    report["horizon"] = horizon_verdict(exp)
    step("gain map")
    k_p = np.geomspace(0.1, 100.0, 61)
    k_v = np.geomspace(0.01, 30.0, 61)
    sweep = analysis.gain_sweep(exp.model, exp.controller, k_p, k_v)
    fraction = float(np.mean(sweep * report["gamma_out_linearized"] < 1))
    report["gain_sweep"] = {"k_pbeta": [k_p[0], k_p[-1], len(k_p)], "k_vbeta": [k_v[0], k_v[-1], len(k_v)],
                            "fraction_small_gain_holds_linearized": fraction}
    _write_text(out / "analysis.json", json.dumps(json_safe(report), indent=2) + "\n")
    _write_text(out / "config.toml", dump_experiment(exp))
    step("sampled-stability map")
    write_sampled_map(exp, report, out, figure)
    if figure:
        step("small-gain figure")
        g_out = analysis.gamma_out_linearized(exp.reference.vector(), exp.model, exp.controller)
        plotting = _plotting()
        gain_map = plotting.plant_figure(exp.plant.definition, "gain_map")
        fig = gain_map(k_p, k_v, sweep, g_out, (exp.controller.k_pbeta, exp.controller.k_vbeta),
                       f"{exp.controller.thrust_law} law, T_max = {exp.model.T_max:g} N, "
                       f"alpha_d = {exp.reference.alpha:.4g} rad")
        with atomic_path(out / "small_gain_map.png") as tmp:
            plotting.save_figure(fig, tmp.with_suffix(""))
    return report
