"""Figures of a run (matplotlib, no display needed)."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import BoundaryNorm, ListedColormap  # noqa: E402

from .config import Experiment, UncertaintyConfig  # noqa: E402
from .kernel import SIGNAL_NAMES  # noqa: E402
from .plants.rod.constraints import CONSTRAINT_NAMES, DISABLED  # noqa: E402
from .plants.rod.model import IA, IB, IX, ModelParams  # noqa: E402
from .simulation import signals_at  # noqa: E402

__all__ = ["plot_states", "save_figure", "experiment_caption", "governor_caption", "figure_title"]

THRUST_LAW_EQUATIONS = {"nominal": "eq. (10)", "feedforward": "eq. (16)"}
"""The paper's equation of each thrust law (its published numbering: ``mapu1`` is (10), ``u1new`` (16))."""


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
    """One line describing the resolved experiment: T_max, thrust law, governor.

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
    law = exp.controller.thrust_law
    return (f"T_max = {exp.model.T_max:g} N, {law} thrust law ({THRUST_LAW_EQUATIONS.get(law, law)}), "
            f"{governor_caption(exp)}")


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


def _distinct(values: Sequence[float]) -> list[float]:
    out: list[float] = []
    for v in values:
        if all(abs(v - w) > 1e-9 for w in out):
            out.append(v)
    return out


def _legend_outside(ax: plt.Axes) -> None:
    if any(not h.get_label().startswith("_") for h in ax.get_lines()):
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)


def plot_states(runs: Sequence[tuple[str, object]], title: str = "", details: bool = True) -> plt.Figure:
    """A plot in the style of the paper's Fig. 3: x, alpha, beta against time (and margins, inputs).

    Each run's states are solid lines, its applied reference (x_a, alpha_a) dashed in the same
    colour (drawn for governed runs; without a governor it is the desired reference), the desired
    references black dotted, each distinct attainable alpha_max red dash-dot with the T_max and the
    runs it belongs to.  Every line but the states' of the beta panel is in its panel's legend; the
    lines carry a ``gid`` (``"state"``, ``"applied"``, ``"desired"``, ``"limit"``, ``"margin"``,
    ``"input"``) that the tests read.

    Parameters
    ----------
    runs
        (label, :class:`coopctl.simulation.Trajectory`) pairs; each label gets its run's T_max.
    title
        The figure's title (:func:`figure_title` of the resolved experiment for a single run).
    details
        Add the binding margins (the alpha margin and the f_t margin against time, 0 marked) and the
        inputs (u1, u2, u3 over their saturations).
    """
    n = 5 if details else 3
    fig, axes = plt.subplots(n, 1, figsize=(9.5, 2.2 * n + 0.8), sharex=True)
    limits: list[tuple[float, float, list[str]]] = []  # (alpha_max, T_max, run labels)
    desired: dict[int, list[float]] = {0: [], 1: []}
    for i, (label, traj) in enumerate(runs):
        c = RUN_COLORS[i % len(RUN_COLORS)]
        exp = traj.experiment
        T_max = exp.model.T_max
        name = label if "T_max" in label else f"{label} (T_max = {T_max:g} N)"
        t, S, V = traj.t, traj.states, traj.applied
        governed = exp.governor.kind != "none"
        axes[0].plot(t, S[:, IX], color=c, label=f"{name}: x", gid="state")
        axes[1].plot(t, S[:, IA], color=c, label=f"{name}: alpha", gid="state")
        if governed:
            axes[0].plot(t, V[:, 0], color=c, ls="--", lw=1, label=f"{label}: applied x_a", gid="applied")
            axes[1].plot(t, V[:, 1], color=c, ls="--", lw=1, label=f"{label}: applied alpha_a", gid="applied")
        axes[2].plot(t, S[:, IB], color=c, label=name, gid="state")
        desired[0].append(float(traj.desired[0]))
        desired[1].append(float(traj.desired[1]))
        _, a_max = traj.loop.constraints.attainable
        for entry in limits:
            if abs(entry[0] - a_max) < 1e-9:
                entry[2].append(label)
                break
        else:
            limits.append((a_max, T_max, [label]))
        if details:
            M = traj.margins
            ia, ib, it = (CONSTRAINT_NAMES.index(k) for k in ("alpha_upper", "alpha_lower", "tangential_force"))
            if np.all(M[:, ia] < DISABLED) or np.all(M[:, ib] < DISABLED):
                axes[3].plot(t, np.minimum(M[:, ia], M[:, ib]), color=c, lw=1.2,
                             label=f"{label}: alpha margin [rad]", gid="margin")
            if np.all(M[:, it] < DISABLED):
                axes[3].plot(t, M[:, it], color=c, ls="--", lw=1.2, label=f"{label}: f_t margin [N m]",
                             gid="margin")
            stride = max(1, len(t) // 3000)
            sig = signals_at(S[::stride], V[::stride], traj.loop)
            m = exp.model
            for sym, lim, ls in (("u1", m.T_max, "-"), ("u2", m.tau_max, "--"), ("u3", m.F_max, ":")):
                axes[4].plot(t[::stride], sig[:, SIGNAL_NAMES.index(sym)] / lim, color=c, ls=ls, lw=1,
                             label=f"{label}: {sym} / {lim:g} {'N m' if sym == 'u2' else 'N'}", gid="input")
    ungoverned = [label for label, traj in runs if traj.experiment.governor.kind == "none"]
    note = f" (applied{' in ' + ', '.join(ungoverned) if len(ungoverned) < len(runs) else ''}: no governor)"
    for k, sym in ((0, "x_d"), (1, "alpha_d")):
        for v in _distinct(desired[k]):
            unit = "m" if k == 0 else "rad"
            axes[k].axhline(v, color="k", ls=":", lw=1, gid="desired",
                            label=f"desired {sym} = {v:.4g} {unit}" + (note if ungoverned else ""))
    limit_styles = ("-.", (0, (6, 2)), (0, (1, 1)), (0, (3, 1, 1, 1, 1, 1)))
    for k, (a_max, T_max, labels) in enumerate(limits):
        which = ", ".join(labels) if len(limits) > 1 else "all runs" if len(labels) > 1 else labels[0]
        axes[1].axhline(a_max, color=LIMIT_COLOR, ls=limit_styles[k % len(limit_styles)], lw=1.2, gid="limit",
                        label=rf"$\alpha_{{max}}$ = {a_max:.4g} rad (T_max = {T_max:g} N: {which})")
    axes[0].set_ylabel("x [m]")
    axes[1].set_ylabel(r"$\alpha$ [rad]")
    axes[2].set_ylabel(r"$\beta$ [rad]")
    if details:
        axes[3].axhline(0.0, color=LIMIT_COLOR, lw=1, label="margin = 0 (the bound)", gid="limit")
        axes[3].set_ylabel("margin [rad | N m]")
        axes[3].set_title("binding margins: alpha (solid, rad) and f_t (dashed, N m); below 0 is a violation",
                          fontsize=8)
        for v in (-1.0, 1.0):
            axes[4].axhline(v, color=LIMIT_COLOR, lw=0.8, ls="-",
                            label="saturation (input = its limit)" if v > 0 else "_nolegend_", gid="limit")
        axes[4].set_ylabel("input / its limit [-]")
        axes[4].set_title("inputs over their saturations: u1 / T_max (solid), u2 / tau_max (dashed), "
                          "u3 / F_max (dotted)", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    for k, ax in enumerate(axes):
        ax.grid(alpha=0.3)
        if k != 2:
            _legend_outside(ax)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def plot_gain_map(k_pbeta: np.ndarray, k_vbeta: np.ndarray, gamma_in: np.ndarray, gamma_out: float,
                  paper_gains: tuple[float, float], title: str = "") -> plt.Figure:
    """Map of gamma_in over attitude gains with the small-gain boundary gamma_in * gamma_out = 1.

    Parameters
    ----------
    gamma_in
        Shape (len(k_vbeta), len(k_pbeta)).
    gamma_out
        The outer-loop gain at the equilibrium (0: the test holds everywhere).
    paper_gains
        (k_pbeta, k_vbeta) to mark.
    """
    fig, ax = plt.subplots(figsize=(6.5, 5))
    KP, KV = np.meshgrid(k_pbeta, k_vbeta)
    mesh = ax.pcolormesh(KP, KV, np.log10(gamma_in), shading="auto", cmap="viridis")
    fig.colorbar(mesh, ax=ax, label=r"$\log_{10}\gamma_{in}$")
    if gamma_out > 0:
        prod = gamma_in * gamma_out
        cs = ax.contour(KP, KV, prod, levels=[1.0], colors="red", linewidths=1.5)
        ax.clabel(cs, fmt={1.0: r"$\gamma_{in}\gamma_{out}=1$"}, fontsize=8)
        ax.contourf(KP, KV, prod, levels=[1.0, np.inf], colors="none", hatches=["//"])
        subtitle = rf"$\gamma_{{out}}$ = {gamma_out:.3g}; hatched: small gain fails"
    else:
        subtitle = r"$\gamma_{out}$ = 0 (feedforward law): the linearized test holds everywhere"
    ax.plot(*paper_gains, "w*", ms=12, mec="k", label="paper gains")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(r"$k_{p,\beta}$ [N m/rad]")
    ax.set_ylabel(r"$k_{v,\beta}$ [N m s/rad]")
    ax.set_title((title + "\n" if title else "") + subtitle, fontsize=9)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    return fig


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
    "violated": "violated (alpha left [alpha_min, alpha_max])",
    "fell": "the rod fell",
    "settled_on_target": "settled on its target",
    "settled_on_robust_target": "settled on the robust target",
    "reference_projected": "desired reference projected",
    "settling_time": "settling time [s]",
    "fall_time": "fall time [s]",
    "max_alpha": "max alpha [rad]",
    "min_constraint_margin": "smallest margin [rad | N m]",
    "ise_alpha": "ISE of alpha [rad^2 s]",
    "iae_alpha": "IAE of alpha [rad s]",
    "governor_update_mean_s": "mean governor update [s]",
    "governor_rollouts_mean": "rollouts per update",
}
"""Axis labels of the metrics a sweep figure may plot (names and units, not the table's keys)."""

SECTION_WORDS = {"reference": "desired", "initial": "initial", "model": "", "controller": "",
                 "governor": "governor", "uncertainty": "uncertainty", "disturbances": "", "constraints": ""}


def axis_label(key: str) -> str:
    """A sweep key or metric as an axis label: its name and unit (``"model.T_max"`` -> ``"T_max [N]"``).

    Parameters
    ----------
    key
        A metric column, ``"case"``, or a dotted experiment key (its unit read from its declaration).
    """
    if key in METRIC_LABELS:
        return METRIC_LABELS[key]
    if key == "case":
        return "case"
    if key == "governor.kind":
        return "governor"
    if key == "uncertainty.enabled":
        return "robust governor (uncertainty.enabled)"
    parts = key.split(".")
    if len(parts) == 2:
        section, name = parts
        cls = {"controller_model": ModelParams, "nominal_model": ModelParams,
               "uncertainty": UncertaintyConfig}.get(section)
        if cls is None:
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


def plot_sweep(rows: list[dict], plot: dict, title: str = "") -> plt.Figure:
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
                    ax.set_title(f"{axis_label(metric)}: {int(np.nansum(Z))} of {np.isfinite(Z).sum()} true",
                                 fontsize=9)
                else:
                    mesh = ax.pcolormesh(range(len(xs)) if isinstance(xs[0], str) else xs,
                                         range(len(ys)) if isinstance(ys[0], str) else ys, Z,
                                         shading="nearest", cmap="viridis")
                    fig.colorbar(mesh, ax=ax, label=axis_label(metric))
                if isinstance(xs[0], str):
                    ax.set_xticks(range(len(xs)), xs, rotation=30, fontsize=7)
                if isinstance(ys[0], str):
                    ax.set_yticks(range(len(ys)), ys, fontsize=6 if len(ys) > 30 else 7)
                ax.set_ylabel(axis_label(y))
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
                ax.set_ylabel(axis_label(metric))
                ax.grid(alpha=0.3)
            ax.set_xlabel(axis_label(x))
            head = ax.get_title() or axis_label(metric)
            ax.set_title(head + (f"\n{axis_label(facet)} = {fv}" if facet else ""), fontsize=9)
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


def plot_overlay(runs: list[tuple[str, np.ndarray]], alpha_max: float | None, title: str = "") -> plt.Figure:
    """alpha(t) (solid) and alpha_applied(t) (dashed) of several runs from their trajectory tables.

    Every line is in the legend (each run's applied reference too; without a governor it is the
    desired reference) and alpha_max is red with its value, in a colour no run uses.

    Parameters
    ----------
    runs
        (label, trajectory table with columns t, ..., alpha (index 3), ..., alpha_applied (index 8)).
    """
    fig, ax = plt.subplots(figsize=(9.5, 4))
    for k, (label, table) in enumerate(runs):
        c = RUN_COLORS[k % len(RUN_COLORS)]
        ax.plot(table[:, 0], table[:, 3], color=c, label=f"{label}: alpha", gid="state")
        ax.plot(table[:, 0], table[:, 8], color=c, ls="--", lw=1, label=f"{label}: applied alpha_a", gid="applied")
    if alpha_max is not None and alpha_max < np.pi:
        ax.axhline(alpha_max, color=LIMIT_COLOR, ls="-.", lw=1.2, label=rf"$\alpha_{{max}}$ = {alpha_max:.4g} rad",
                   gid="limit")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$\alpha$ [rad]")
    ax.grid(alpha=0.3)
    _legend_outside(ax)
    if title:
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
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
        The :func:`coopctl.analysis.analyze` report (its limits, delay margin and the experiment's sampling).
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
