"""Writing a run's results (metrics.json, trajectory.csv, config.toml, a figure) and an analysis's."""

from __future__ import annotations

import contextlib
import json
import math
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from .config import dump_experiment
from .kernel import SIGNAL_NAMES
from .metrics import compute_metrics
from .model import II
from .simulation import signals_at

__all__ = ["write_run", "write_analysis", "write_sampled_map", "sampled_loop_stable", "json_safe",
           "atomic_path", "TRAJECTORY_COLUMNS", "SAMPLED_MAP_COLUMNS"]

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
    from .plotting import figure_title, governor_caption, plot_states, save_figure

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
        fig = plot_states([(governor_caption(exp), traj)], figure_title(exp))
        with atomic_path(out / "states.png") as tmp:
            save_figure(fig, tmp.with_suffix(""))
    return metrics


def sampled_loop_stable(exp) -> bool | None:
    """``sampled_loop_stable`` of metrics.json: the sampled loop's linear verdict, ``None`` if continuous.

    See :func:`coopctl.analysis.sampled_loop_check`.
    """
    if not exp.disturbances.sampled or exp.disturbances.delay_too_long("the sampled-loop check"):
        # without importing the analysis (python-control and scipy.signal: about 1 s); a delay too long
        # for the analysis is no verdict (the command line says so in a warning)
        return None
    from .analysis import sampled_loop_check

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
    from .analysis import sampled_loops, sampled_stability_map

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
        from .plotting import save_figure

        fig = _plot_sampled_map(T, rho, _row_limits(loop, T, rho), report, exp)
        with atomic_path(out / "sampled_stability.png") as tmp:
            save_figure(fig, tmp.with_suffix(""))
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


def _plot_sampled_map(T: np.ndarray, rho: np.ndarray, limits: list[tuple[float, int]], report: dict[str, Any],
                      exp):
    from matplotlib.colors import BoundaryNorm, ListedColormap

    from .plotting import figure_title, plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    ms = 1e3 * T
    # the slow rod modes keep a stable loop's spectral radius within 1e-3 of 1, so colour
    # the verdict, and the growth per sample where unstable
    levels = [0.0, 1.0, 1.05, 1.2, 1.5, 2.0, max(3.0, 1.01 * float(np.max(rho)))]
    cmap = ListedColormap(["#cfe3f0", "#fddbc7", "#f4a582", "#d6604d", "#b2182b", "#67001f"])
    mesh = ax.pcolormesh(ms, SAMPLED_MAP_DELAYS, rho, shading="nearest", cmap=cmap,
                         norm=BoundaryNorm(levels, cmap.N))
    cb = fig.colorbar(mesh, ax=ax, ticks=[0.5 * (a + b) for a, b in zip(levels[:-1], levels[1:], strict=True)],
                      label="spectral radius")
    cb.ax.set_yticklabels(["< 1 (stable)", "1-1.05", "1.05-1.2", "1.2-1.5", "1.5-2", "> 2"], fontsize=7)
    if limits:
        ax.plot([1e3 * t for t, _ in limits], [d for _, d in limits], "k|", ms=14, mew=2,
                label="first unstable T per delay")
    dm = report["delay_margin_s"]["inner"]
    if dm is not None:
        # a ZOH acts roughly as half a sample of delay: (d + 1/2) T = delay margin
        d = np.linspace(0, SAMPLED_MAP_DELAYS[-1], 200)
        ax.plot(1e3 * dm / (d + 0.5), d, "k--", lw=1,
                label=f"(d + 1/2) T = inner delay margin {1e3 * dm:.3g} ms")
    ts = report["sampled"]["sample_time_s"]
    if ts is not None:
        ax.plot(1e3 * ts, report["sampled"]["delay_samples"], "*", color="gold", ms=15, mec="k",
                label=f"experiment: T = {1e3 * ts:.3g} ms, {report['sampled']['delay_samples']} samples of delay")
    lim = report["max_stable_sample_time_s"]
    head = "linearized closed loop, ZOH, delay in whole samples"
    if lim["no_delay"] is not None:
        one = lim["one_sample_delay"]
        head += (f"\nlargest stable T: {1e3 * lim['no_delay']:.3g} ms without delay"
                 + (f", {1e3 * one:.3g} ms with one sample" if one is not None else ""))
    ax.set_xlim(0, ms[-1] + 0.5 * (ms[1] - ms[0]))
    ax.set_ylim(-0.5, SAMPLED_MAP_DELAYS[-1] + 0.5)
    ax.set_xlabel("controller sample time T [ms]")
    ax.set_ylabel("actuator delay d [samples]")
    ax.set_title(figure_title(exp) + "\n" + head, fontsize=8)
    ax.legend(loc="upper right", fontsize=7, framealpha=0.9)
    fig.tight_layout()
    return fig


ANALYSIS_STEPS = ("continuous loops", "sampled loop: limits and delay", "gain map", "sampled-stability map",
                  "small-gain figure")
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
        The report of :func:`coopctl.analysis.analyze`, with ``gain_sweep``.
    """
    from .analysis import analyze, gain_sweep, gamma_out_linearized
    from .plotting import plot_gain_map, save_figure

    step = progress or (lambda _name: None)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    report = analyze(exp, progress=step)
    step("gain map")
    k_p = np.geomspace(0.1, 100.0, 61)
    k_v = np.geomspace(0.01, 30.0, 61)
    sweep = gain_sweep(exp.model, exp.controller, k_p, k_v)
    fraction = float(np.mean(sweep * report["gamma_out_linearized"] < 1))
    report["gain_sweep"] = {"k_pbeta": [k_p[0], k_p[-1], len(k_p)], "k_vbeta": [k_v[0], k_v[-1], len(k_v)],
                            "fraction_small_gain_holds_linearized": fraction}
    _write_text(out / "analysis.json", json.dumps(json_safe(report), indent=2) + "\n")
    _write_text(out / "config.toml", dump_experiment(exp))
    step("sampled-stability map")
    write_sampled_map(exp, report, out, figure)
    if figure:
        step("small-gain figure")
        g_out = gamma_out_linearized(exp.reference.vector(), exp.model, exp.controller)
        fig = plot_gain_map(k_p, k_v, sweep, g_out, (exp.controller.k_pbeta, exp.controller.k_vbeta),
                            f"{exp.controller.thrust_law} law, T_max = {exp.model.T_max:g} N, "
                            f"alpha_d = {exp.reference.alpha:.4g} rad")
        with atomic_path(out / "small_gain_map.png") as tmp:
            save_figure(fig, tmp.with_suffix(""))
    return report
