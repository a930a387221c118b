"""The rod's analysis files (``coopctl analyze``): analysis.json, the gain map and the sampled-stability map.

The rod's plant names this module (:attr:`coopctl.plants.rod.plant.RodPlant.analysis`): the command
reads :data:`STEPS`, calls :func:`write_analysis` and prints :func:`summary`.  The continuous small-gain
report is :mod:`coopctl.plants.rod.report`'s, the sampled loops :mod:`coopctl.plants.rod.sampled`'s.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ...config import dump_experiment
from ...horizon import horizon_verdict
from ...results import atomic_path, json_safe, plotting_module, write_text
from .figures import plot_gain_map
from .report import analyze
from .sampled import sampled_loops, sampled_stability_map
from .small_gain import gain_sweep, gamma_out_linearized

__all__ = ["write_analysis", "write_sampled_map", "summary", "lines", "STEPS", "SAMPLED_MAP_COLUMNS"]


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
        Its :func:`coopctl.plants.rod.report.analyze` report (the limits and the experiment's point).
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
        plotting = plotting_module()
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


STEPS = ("continuous loops", "sampled loop: limits and delay", "horizon verdict", "gain map",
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
        Called with each of :data:`STEPS` as it starts.

    Returns
    -------
    dict
        The report of :func:`coopctl.plants.rod.report.analyze`, with ``gain_sweep`` and ``horizon``
        (:func:`coopctl.horizon.horizon_verdict`).
    """
    step = progress or (lambda _name: None)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    report = analyze(exp, progress=step)
    step("horizon verdict")
    report["horizon"] = horizon_verdict(exp)
    step("gain map")
    k_p = np.geomspace(0.1, 100.0, 61)
    k_v = np.geomspace(0.01, 30.0, 61)
    sweep = gain_sweep(exp.model, exp.controller, k_p, k_v)
    fraction = float(np.mean(sweep * report["gamma_out_linearized"] < 1))
    report["gain_sweep"] = {"k_pbeta": [k_p[0], k_p[-1], len(k_p)], "k_vbeta": [k_v[0], k_v[-1], len(k_v)],
                            "fraction_small_gain_holds_linearized": fraction}
    write_text(out / "analysis.json", json.dumps(json_safe(report), indent=2) + "\n")
    write_text(out / "config.toml", dump_experiment(exp))
    step("sampled-stability map")
    write_sampled_map(exp, report, out, figure)
    if figure:
        step("small-gain figure")
        g_out = gamma_out_linearized(exp.reference.vector(), exp.model, exp.controller)
        plotting = plotting_module()
        fig = plot_gain_map(k_p, k_v, sweep, g_out, (exp.controller.k_pbeta, exp.controller.k_vbeta),
                            f"{exp.controller.thrust_law} law, T_max = {exp.model.T_max:g} N, "
                            f"alpha_d = {exp.reference.alpha:.4g} rad")
        with atomic_path(out / "small_gain_map.png") as tmp:
            plotting.save_figure(fig, tmp.with_suffix(""))
    return report


def summary(report: dict[str, Any]) -> str:
    """The command's line of the analysis: the small-gain quantities and verdicts."""
    r = report
    return (f"gamma_in = {r['gamma_in']:.4g}, gamma_out (linearized) = {r['gamma_out_linearized']:.4g}, "
            f"gamma_out (bound) = {r['gamma_out_bound']:.4g}; small gain holds: linearized "
            f"{r['small_gain_holds_linearized']}, bound {r['small_gain_holds_bound']}")


def lines(report: dict[str, Any]) -> list[str]:
    """The command's further line: the sampled loop's limits and delay margins, and its verdict at the
    experiment's sampling."""
    r = report
    lim, dm = r["max_stable_sample_time_s"], r["delay_margin_s"]

    def ms(t: float | None) -> str:
        return "null" if t is None else f"{1e3 * t:.3g} ms"

    cl = r["sampled"]["closed_loop"]
    here = ("continuous controller" if cl["stable"] is None else
            f"at the experiment's sampling: spectral radius {cl['spectral_radius']:.4g}, stable {cl['stable']}")
    return [f"sampled loop: largest stable sample time {ms(lim['no_delay'])} ({ms(lim['one_sample_delay'])} with "
            f"one sample of delay), delay margin inner {ms(dm['inner'])}, outer {ms(dm['outer'])}; {here}"]
