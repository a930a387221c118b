"""Figures of a run (matplotlib, no display needed)."""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import BoundaryNorm, ListedColormap  # noqa: E402
from scipy.linalg import expm  # noqa: E402

from .config import Experiment  # noqa: E402
from .plants import DISABLED_MARGIN, Plant  # noqa: E402
from .spec import ConfigError  # noqa: E402

__all__ = ["save_figure", "plot_run", "experiment_caption", "governor_caption", "figure_title", "plant_figure",
           "plot_sweep", "plot_sampled_map", "RUN_COLORS", "LIMIT_COLOR", "distinct", "legend_outside"]

def governor_caption(exp: Experiment) -> str:
    """What governs the resolved experiment, in words.

    Parameters
    ----------
    exp
        The resolved experiment (overrides applied).

    Returns
    -------
    str
        E.g. ``"bisection reference governor"``, ``"ERG (trajectory DSM)"``, ``"MPC governor (QP on OSQP)"``,
        ``"no governor"``; ``"robust ..."`` with an enabled ``[uncertainty]`` box.
    """
    gov = exp.governor
    opts = gov.options.get(gov.kind)
    if gov.kind == "none":
        text = "no governor"
    elif gov.kind == "bisection":
        text = "bisection reference governor"
    elif gov.kind == "erg":
        text = f"ERG ({opts.dsm} DSM)" if opts is not None else "ERG"
    elif gov.kind == "mpc":
        text = f"MPC governor (QP on {opts.qp_solver.upper()})" if opts is not None else "MPC governor"
    else:
        text = f"governor {gov.kind}"
    if gov.kind != "none" and exp.robust is not None:
        text = f"robust {text}"
    return text


def experiment_caption(exp: Experiment) -> str:
    """One line describing the resolved experiment: the plant's caption (:meth:`coopctl.plants.Plant.caption`,
    the rod's: T_max and the thrust law), then the governor (:func:`governor_caption`).

    Built from the experiment as run (``--set`` overrides included), never from the file's free-text
    ``title``, so a figure cannot claim a governor or a law the run did not use.

    Parameters
    ----------
    exp
        The resolved experiment.

    Returns
    -------
    str
        E.g. ``"T_max = 0.85 N, feedforward thrust law (eq. (16)), bisection reference governor"``.
    """
    return ", ".join(p for p in (exp.plant.definition.caption(exp), governor_caption(exp)) if p)


def figure_title(exp: Experiment) -> str:
    """A figure's title: the file's ``title`` (a label) and :func:`experiment_caption` after it.

    Parameters
    ----------
    exp
        The resolved experiment.

    Returns
    -------
    str
        ``"<title>: <caption>"``, or the caption alone for an untitled experiment.
    """
    caption = experiment_caption(exp)
    return f"{exp.title}: {caption}" if exp.title else caption


def plant_figure(plant: type[Plant], role: str) -> Callable[..., plt.Figure]:
    """The plant's figure function for ``role`` (:attr:`coopctl.plants.Plant.figures`: ``"run"``, a run's
    states; ``"overlay"``, a sweep's runs from their trajectory tables).

    Raises
    ------
    ConfigError
        When the plant draws no such figure (a run's falls back to :func:`plot_run`).
    """
    named = plant.figures.get(role)
    if named is None and role == "run":
        return plot_run
    if named is None:
        raise ConfigError(f"plant {plant.name!r} draws no {role!r} figure (its `figures` has none)")
    module, _, function = named.partition(":")
    # named by the plant at run time: its figures stand in its own package
    return getattr(importlib.import_module(module), function)


def plot_run(runs: Sequence[tuple[str, Any]], title: str = "") -> plt.Figure:
    """Any plant's run figure: its states over time with the applied references (dashed), and its
    enabled margins (below 0 a violation).

    Parameters
    ----------
    runs
        ``(label, Trajectory)`` pairs (:class:`coopctl.simulation.Trajectory`): ``t`` (N+1,) s, ``states``
        (N+1, n), ``applied`` (N+1, m) and ``margins`` (N+1, n_margins) in the plant's units.
    title
        The figure's title.
    """
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for label, traj in runs:
        plant = traj.experiment.plant.definition
        for i, q in enumerate(plant.states):
            top.plot(traj.t, traj.states[:, i], label=f"{q.name} [{q.unit}] ({label})")
        for j, q in enumerate(plant.references):
            top.plot(traj.t, traj.applied[:, j], "--", label=f"{q.name} applied ({label})")
        for k, name in enumerate(plant.constraint_names):
            g = traj.margins[:, k]
            if (g < DISABLED_MARGIN / 2).any():
                bottom.plot(traj.t, g, label=f"{name} ({label})")
    bottom.axhline(0.0, color="k", lw=0.8)
    top.set_ylabel("states, applied references")
    bottom.set_ylabel("margins (< 0: violated)")
    bottom.set_xlabel("t [s]")
    legend_outside(top)
    legend_outside(bottom)
    fig.suptitle(title)
    return fig


def save_figure(fig: plt.Figure, stem: Path, formats: Sequence[str] = ("png",)) -> list[Path]:
    """Save ``fig`` as ``stem.<fmt>`` for each format; return the paths."""
    paths = []
    for fmt in formats:
        path = stem.with_suffix(f".{fmt}")
        fig.savefig(path, dpi=150, bbox_inches="tight")
        paths.append(path)
    plt.close(fig)
    return paths


RUN_COLORS = ("tab:blue", "tab:green", "tab:orange", "tab:purple", "tab:brown", "tab:cyan", "tab:olive",
              "tab:pink", "tab:gray")
"""Colours of the runs' curves: every one but red, which marks limits."""
LIMIT_COLOR = "tab:red"


def distinct(values: Sequence[float]) -> list[float]:
    """``values`` without repeats (within 1e-9), in first-seen order."""
    out: list[float] = []
    for v in values:
        if all(abs(v - w) > 1e-9 for w in out):
            out.append(v)
    return out


def legend_outside(ax: plt.Axes) -> None:
    """The panel's legend to the right of it, when it has a labelled line."""
    if any(not h.get_label().startswith("_") for h in ax.get_lines()):
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)


def _as_float(v) -> float:
    if isinstance(v, bool):
        return float(v)
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def _axis_values(values: list) -> list:
    """Distinct values of a heatmap axis: in first-seen order for labels, sorted for numbers."""
    distinct = list(dict.fromkeys(values))
    return distinct if any(isinstance(v, str) for v in distinct) else sorted(distinct)


METRIC_LABELS = {
    "success": "success (settled, no violation, no fall)",
    "constraint_violated": "a constraint violated",
    "min_constraint_margin": "smallest margin [rad | N m]",
    "governor_update_mean_s": "mean governor update [s]",
    "governor_rollouts_mean": "rollouts per update",
}
"""Axis labels of the shared metrics a sweep figure may plot (names and units, not the table's keys); a
plant labels its own (:attr:`coopctl.plants.Plant.metric_labels`)."""

SECTION_WORDS = {"reference": "desired", "initial": "initial", "model": "", "controller": "",
                 "governor": "governor", "uncertainty": "uncertainty", "disturbances": "", "constraints": ""}


def axis_label(key: str, plant: type[Plant] | None = None) -> str:
    """A sweep key or metric as an axis label: its name and unit (``"model.T_max"`` -> ``"T_max [N]"``).

    Parameters
    ----------
    key
        A metric column, ``"case"``, or a dotted experiment key (its unit read from its declaration).
    plant
        The plant whose metrics and records the key names (default: the default plant's).
    """
    if plant is None:
        plant = Experiment().plant.definition  # the default plant
    labels = {**METRIC_LABELS, **plant.metric_labels}
    if key in labels:
        return labels[key]
    if key == "case":
        return "case"
    if key == "governor.kind":
        return "governor"
    if key == "uncertainty.enabled":
        return "robust governor (uncertainty.enabled)"
    parts = key.split(".")
    if len(parts) == 2:
        section, name = parts
        cls = {"controller_model": plant.Params, "nominal_model": plant.Params, "model": plant.Params,
               "uncertainty": plant.Uncertainty, "controller": plant.Controller, "initial": plant.Initial,
               "reference": plant.Reference, "constraints": plant.Constraints,
               "disturbances": plant.Disturbances}.get(section)
        if cls is None:  # a section of every plant's ([governor], [simulation], [plant])
            default = getattr(Experiment(), section, None)
            cls = type(default) if dataclasses.is_dataclass(default) else None
        unit = ""
        if cls is not None:
            for f in dataclasses.fields(cls):
                if f.name == name:
                    unit = f.metadata.get("unit", "")
        word = SECTION_WORDS.get(section, section.replace("_", " "))
        return f"{word} {name}".strip() + (f" [{unit}]" if unit else "")
    return key.replace("_", " ")


def _projected_spans(sub: list[dict], x: str) -> list[tuple[float, float]]:
    """x ranges (between neighbouring grid values) where every row has ``reference_projected`` true."""
    xs = sorted(set(r[x] for r in sub if isinstance(r[x], (int, float))))
    flag = {v: all(bool(r.get("reference_projected")) for r in sub if r[x] == v) for v in xs}
    spans, start = [], None
    for k, v in enumerate(xs):
        lo = v if k == 0 else 0.5 * (xs[k - 1] + v)
        hi = v if k == len(xs) - 1 else 0.5 * (v + xs[k + 1])
        if flag[v] and start is None:
            start = lo
        if start is not None and (not flag[v] or k == len(xs) - 1):
            spans.append((start, hi if flag[v] else lo))
            start = None
    return spans


def plot_sweep(rows: list[dict], plot: dict, title: str = "", plant: type[Plant] | None = None) -> plt.Figure:
    """Figure of a sweep table as ``[sweep.plot]`` asks: ``kind = "heatmap"`` or ``"lines"``.

    Axes are labelled with names and units (:func:`axis_label`); a boolean metric of a ``"lines"``
    plot is drawn as markers at false / true, each series offset a little, so none hides another;
    where the desired reference was projected (``reference_projected``: it is not reachable, the
    target moved), a ``"lines"`` plot shades that range; a heatmap of labelled cases names every case.

    Parameters
    ----------
    rows
        Table rows (dicts of grid keys and metrics).
    plot
        ``kind``, ``x``, ``y`` (heatmap), ``values`` (metric names), ``facet``
        (optional grid key: one row of panels per value).
    """
    kind = plot.get("kind", "heatmap")
    values = list(plot.get("values", ["success"]))
    facet = plot.get("facet")
    facets = list(dict.fromkeys(r[facet] for r in rows)) if facet else [None]
    n_y = len(set(r[plot["y"]] for r in rows)) if kind == "heatmap" and plot.get("y") else 0
    labelled_y = kind == "heatmap" and any(isinstance(r[plot["y"]], str) for r in rows)
    height = max(3.6, (0.12 * n_y if labelled_y else 0.075 * min(n_y, 30)) + 1.5)
    width = 4.6 + (1.6 if labelled_y else 0.0)
    fig, axes = plt.subplots(len(facets), len(values), figsize=(width * len(values), height * len(facets)),
                             squeeze=False)
    x = plot["x"]
    for i, fv in enumerate(facets):
        sub = [r for r in rows if facet is None or r[facet] == fv]
        for j, metric in enumerate(values):
            ax = axes[i, j]
            boolean = all(isinstance(r.get(metric), bool) for r in sub)
            if kind == "heatmap":
                y = plot["y"]
                # labelled axes (cases, kinds) keep the file's order; numbers are sorted
                xs = _axis_values([r[x] for r in sub])
                ys = _axis_values([r[y] for r in sub])
                Z = np.full((len(ys), len(xs)), np.nan)
                for r in sub:
                    Z[ys.index(r[y]), xs.index(r[x])] = _as_float(r.get(metric))
                if boolean:
                    cmap = matplotlib.colors.ListedColormap(["0.85", "tab:green" if metric == "success" else "tab:red"])
                    mesh = ax.pcolormesh(range(len(xs)) if isinstance(xs[0], str) else xs,
                                         range(len(ys)) if isinstance(ys[0], str) else ys, Z,
                                         shading="nearest", cmap=cmap, vmin=0, vmax=1)
                    cb = fig.colorbar(mesh, ax=ax, ticks=[0.25, 0.75])
                    cb.ax.set_yticklabels(["false", "true"])
                    ax.set_title(f"{axis_label(metric, plant)}: {int(np.nansum(Z))} of {np.isfinite(Z).sum()} true",
                                 fontsize=9)
                else:
                    mesh = ax.pcolormesh(range(len(xs)) if isinstance(xs[0], str) else xs,
                                         range(len(ys)) if isinstance(ys[0], str) else ys, Z,
                                         shading="nearest", cmap="viridis")
                    fig.colorbar(mesh, ax=ax, label=axis_label(metric, plant))
                if isinstance(xs[0], str):
                    ax.set_xticks(range(len(xs)), xs, rotation=30, fontsize=7)
                if isinstance(ys[0], str):
                    ax.set_yticks(range(len(ys)), ys, fontsize=6 if len(ys) > 30 else 7)
                ax.set_ylabel(axis_label(y, plant))
            else:
                series = plot.get("series")
                groups = list(dict.fromkeys(r[series] for r in sub)) if series else [None]
                for a, b in _projected_spans(sub, x):
                    ax.axvspan(a, b, color="0.88", zorder=0, gid="projected",
                               label="desired reference projected: unreachable, the target moved")
                for k, g in enumerate(groups):
                    pts = sorted((r[x], _as_float(r.get(metric)), bool(r.get("reference_projected")))
                                 for r in sub if series is None or r[series] == g)
                    px, py = np.array([p[0] for p in pts]), np.array([p[1] for p in pts])
                    color = RUN_COLORS[k % len(RUN_COLORS)]
                    if boolean:
                        # markers, each series a little apart; hollow where the target is a projection
                        offset = 0.08 * (k - 0.5 * (len(groups) - 1))
                        moved = np.array([p[2] for p in pts], dtype=bool)
                        ax.plot(px[~moved], py[~moved] + offset, "o", ms=4, color=color, label=str(g), gid="series")
                        if moved.any():
                            ax.plot(px[moved], py[moved] + offset, "o", ms=4, mfc="none", color=color,
                                    label="_nolegend_", gid="series")
                    else:
                        ax.plot(px, py, "o-", ms=3, color=color, label=str(g), gid="series")
                if boolean:
                    ax.set_yticks([0, 1], ["false", "true"])
                    ax.set_ylim(-0.5, 1.5)
                ax.set_ylabel(axis_label(metric, plant))
                ax.grid(alpha=0.3)
            ax.set_xlabel(axis_label(x, plant))
            head = ax.get_title() or axis_label(metric, plant)
            ax.set_title(head + (f"\n{axis_label(facet, plant)} = {fv}" if facet else ""), fontsize=9)
    if title:
        fig.suptitle(title, y=1.0 - 0.25 / fig.get_figheight(), va="top")
    if kind != "heatmap":
        # one legend for every panel, under them, so that it hides no marker
        handles, labels = axes[0, 0].get_legend_handles_labels()
        if any(p.get_gid() == "projected" for ax in axes.flat for p in ax.patches):
            handles.append(matplotlib.lines.Line2D([], [], ls="none", marker="o", mfc="none", color="k"))
            labels.append("hollow marker: the run's target is the projection, not the desired reference")
        if handles:
            fig.legend(handles, labels, loc="lower center", ncol=min(4, len(labels)), fontsize=7, frameon=False)
            fig.tight_layout(rect=(0, 0.06 * (1 + (len(labels) - 1) // 4), 1, 1.0 - (0.5 / fig.get_figheight()
                                                                                      if title else 0.0)))
            return fig
    fig.tight_layout(rect=(0, 0, 1, 1.0 - (0.5 / fig.get_figheight() if title else 0.0)))
    return fig


def plot_sampled_map(T: np.ndarray, delays: np.ndarray, rho: np.ndarray, limits: list[tuple[float, int]],
                     report: dict[str, Any], exp) -> plt.Figure:
    """The sampled closed loop's spectral radius over (sample time, delay): ``sampled_stability.png``.

    Parameters
    ----------
    T, delays
        Sample times [s] and delays [samples] of the map.
    rho
        Spectral radii, shape ``(len(delays), len(T))``.
    limits
        ``(first unstable T [s], delay)`` per delay row that has one.
    report
        The plant's analysis report (the rod's: :func:`coopctl.plants.rod.report.analyze`): its limits,
        delay margin and the experiment's sampling.
    exp
        The experiment (its title from the resolved experiment, :func:`figure_title`).
    """
    fig, ax = plt.subplots(figsize=(7, 4.5))
    ms = 1e3 * T
    # the slow rod modes keep a stable loop's spectral radius within 1e-3 of 1, so colour
    # the verdict, and the growth per sample where unstable
    levels = [0.0, 1.0, 1.05, 1.2, 1.5, 2.0, max(3.0, 1.01 * float(np.max(rho)))]
    cmap = ListedColormap(["#cfe3f0", "#fddbc7", "#f4a582", "#d6604d", "#b2182b", "#67001f"])
    mesh = ax.pcolormesh(ms, delays, rho, shading="nearest", cmap=cmap,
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
        d = np.linspace(0, delays[-1], 200)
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
    ax.set_ylim(-0.5, delays[-1] + 0.5)
    ax.set_xlabel("controller sample time T [ms]")
    ax.set_ylabel("actuator delay d [samples]")
    ax.set_title(figure_title(exp) + "\n" + head, fontsize=8)
    ax.legend(loc="upper right", fontsize=7, framealpha=0.9)
    fig.tight_layout()
    return fig


def plot_linearization(report: dict[str, Any], plant: type[Plant], title: str = "") -> plt.Figure:
    """Any plant's analysis figure (:mod:`coopctl.analysis`): the closed loop's eigenvalues at the target's
    equilibrium, and the linearized loop's response to the step from the start's reference to the target.

    Parameters
    ----------
    report
        The :func:`coopctl.analysis.analyze` report (``A`` (n, n), ``B`` (n, m), ``eigenvalues`` [1/s]).
    plant
        The plant class (its states' names and units).
    title
        The figure's title.
    """
    lin = report["linearization"]
    A, B = np.asarray(lin["A"], dtype=float), np.asarray(lin["B"], dtype=float)
    ev = np.asarray(lin["eigenvalues"], dtype=float)
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4))
    left.plot(ev[:, 0], ev[:, 1], "x", color=RUN_COLORS[0], ms=9)
    left.axvline(0.0, color="k", lw=0.8)
    left.axhline(0.0, color="k", lw=0.5)
    left.set_xlabel("Re [1/s]")
    left.set_ylabel("Im [1/s]")
    left.set_title("closed-loop eigenvalues at the target")
    # the step of the linearized loop: s' = A s + B dv from 0, dv the target's offset from a unit step
    settle = lin["settling_time_s"]
    t_end = 1.5 * settle if np.isfinite(settle) and settle > 0 else 10.0
    t = np.linspace(0.0, t_end, 400)
    n = A.shape[0]
    # exact at the samples: one matrix exponential of [[A, B dv], [0, 0]] dt, then its powers
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n] = A, B @ np.ones(B.shape[1])
    E, x, rows = expm(M * (t[1] - t[0])), np.zeros(n + 1), []
    x[n] = 1.0
    for _ in t:
        rows.append(x[:n].copy())
        x = E @ x
    S = np.array(rows)
    for i, q in enumerate(plant.states):
        right.plot(t, S[:, i], color=RUN_COLORS[i % len(RUN_COLORS)], label=f"{q.name} [{q.unit}]")
    right.set_xlabel("t [s]")
    right.set_ylabel("state deviation per unit reference step")
    right.set_title("linearized step response")
    legend_outside(right)
    fig.suptitle(title)
    return fig


def plot_overlay(runs: Sequence[tuple[str, np.ndarray]], columns: Sequence[str], plant: type[Plant],
                 title: str = "") -> plt.Figure:
    """Any plant's sweep overlay (a plant without ``figures["overlay"]``): one panel per state, each run's
    curve with its applied reference (dashed) where a reference is named like the state, then one panel
    of the inputs when trajectory.csv has them.

    Parameters
    ----------
    runs
        ``(label, table)`` pairs: a point's ``trajectory.csv`` rows, shape (N, len(columns)).
    columns
        The table's columns (:func:`coopctl.results.trajectory_columns`), ``t`` [s] first.
    plant
        The plant class (its states', references' and inputs' names and units).
    title
        The figure's title.
    """
    inputs = [q for q in plant.inputs if q.name in columns]
    panels = [*plant.states, *([None] if inputs else [])]
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 2.2 * len(panels) + 0.6), sharex=True, squeeze=False)
    refs = set(plant.reference_names())
    for k, (label, table) in enumerate(runs):
        table = np.atleast_2d(table)
        t, color = table[:, columns.index("t")], RUN_COLORS[k % len(RUN_COLORS)]
        for ax, q in zip(axes[:, 0], panels, strict=True):
            if q is None:
                for j, u in enumerate(inputs):
                    ax.plot(t, table[:, columns.index(u.name)], color=color, ls=("-", ":", "-.")[j % 3],
                            label=f"{u.name} ({label})")
                continue
            ax.plot(t, table[:, columns.index(q.name)], color=color, label=label)
            if q.name in refs:
                ax.plot(t, table[:, columns.index(f"{q.name}_applied")], "--", color=color, lw=0.8)
    for ax, q in zip(axes[:, 0], panels, strict=True):
        ax.set_ylabel("inputs" if q is None else f"{q.name} [{q.unit}]")
        legend_outside(ax)
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle(f"{title}\n(dashed: applied reference)" if title else "dashed: applied reference")
    return fig
