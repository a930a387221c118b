"""Figures of a run (matplotlib, no display needed)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import BoundaryNorm, ListedColormap  # noqa: E402

from .model import IA, IB, IX  # noqa: E402

if TYPE_CHECKING:
    from .config import Experiment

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


def plot_states(runs: Sequence[tuple[str, object]], title: str = "") -> plt.Figure:
    """A plot in the style of the paper's Fig. 3: x, alpha, beta against time.

    States are solid lines, applied references dashed, alpha_max red dash-dot
    (drawn when the thrust limits the attainable interval).

    Parameters
    ----------
    runs
        (label, :class:`coopctl.simulation.Trajectory`) pairs.
    """
    fig, axes = plt.subplots(3, 1, figsize=(7.5, 7.5), sharex=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    drawn_limits = set()
    for i, (label, traj) in enumerate(runs):
        c = colors[i % len(colors)]
        t, S, V = traj.t, traj.states, traj.applied
        axes[0].plot(t, S[:, IX], color=c, label=label)
        axes[0].plot(t, V[:, 0], color=c, ls="--", lw=1)
        axes[1].plot(t, S[:, IA], color=c, label=label)
        axes[1].plot(t, V[:, 1], color=c, ls="--", lw=1)
        axes[2].plot(t, S[:, IB], color=c, label=label)
        _, a_max = traj.loop.attainable
        if a_max < np.pi and a_max not in drawn_limits:
            drawn_limits.add(a_max)
            axes[1].axhline(a_max, color="red", ls="-.", lw=1.2,
                            label=rf"$\alpha_{{max}}$ (T_max = {traj.experiment.model.T_max:g} N)")
    axes[0].set_ylabel("x [m]")
    axes[1].set_ylabel(r"$\alpha$ [rad]")
    axes[2].set_ylabel(r"$\beta$ [rad]")
    axes[2].set_xlabel("t [s]")
    axes[1].legend(fontsize=8, loc="lower right")
    for ax in axes:
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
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


def plot_sweep(rows: list[dict], plot: dict, title: str = "") -> plt.Figure:
    """Figure of a sweep table as ``[sweep.plot]`` asks: ``kind = "heatmap"`` or ``"lines"``.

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
    height = max(3.6, 0.075 * min(n_y, 30) + 1.5)
    fig, axes = plt.subplots(len(facets), len(values), figsize=(4.6 * len(values), height * len(facets)),
                             squeeze=False)
    x = plot["x"]
    for i, fv in enumerate(facets):
        sub = [r for r in rows if facet is None or r[facet] == fv]
        for j, metric in enumerate(values):
            ax = axes[i, j]
            if kind == "heatmap":
                y = plot["y"]
                # labelled axes (cases, kinds) keep the file's order; numbers are sorted
                xs = _axis_values([r[x] for r in sub])
                ys = _axis_values([r[y] for r in sub])
                Z = np.full((len(ys), len(xs)), np.nan)
                boolean = all(isinstance(r.get(metric), bool) for r in sub)
                for r in sub:
                    Z[ys.index(r[y]), xs.index(r[x])] = _as_float(r.get(metric))
                if boolean:
                    cmap = matplotlib.colors.ListedColormap(["0.85", "tab:green" if metric == "success" else "tab:red"])
                    mesh = ax.pcolormesh(range(len(xs)) if isinstance(xs[0], str) else xs,
                                         range(len(ys)) if isinstance(ys[0], str) else ys, Z,
                                         shading="nearest", cmap=cmap, vmin=0, vmax=1)
                    cb = fig.colorbar(mesh, ax=ax, ticks=[0.25, 0.75])
                    cb.ax.set_yticklabels(["false", "true"])
                    ax.set_title(f"{metric}: {int(np.nansum(Z))} of {np.isfinite(Z).sum()} true", fontsize=9)
                else:
                    mesh = ax.pcolormesh(range(len(xs)) if isinstance(xs[0], str) else xs,
                                         range(len(ys)) if isinstance(ys[0], str) else ys, Z,
                                         shading="nearest", cmap="viridis")
                    fig.colorbar(mesh, ax=ax)
                if isinstance(xs[0], str):
                    ax.set_xticks(range(len(xs)), xs, rotation=30, fontsize=7)
                if isinstance(ys[0], str):
                    # at most about 30 labels, so that long case lists stay legible
                    every = max(1, -(-len(ys) // 30))
                    ax.set_yticks(range(0, len(ys), every), ys[::every], fontsize=7 if every == 1 else 6)
                ax.set_ylabel(y)
            else:
                series = plot.get("series")
                groups = list(dict.fromkeys(r[series] for r in sub)) if series else [None]
                for g in groups:
                    pts = sorted((r[x], _as_float(r.get(metric))) for r in sub if series is None or r[series] == g)
                    ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", ms=3, label=str(g))
                if series:
                    ax.legend(fontsize=7)
                ax.set_ylabel(metric)
                ax.grid(alpha=0.3)
            ax.set_xlabel(x)
            head = ax.get_title() or metric
            ax.set_title(head + (f" ({facet} = {fv})" if facet else ""), fontsize=9)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_overlay(runs: list[tuple[str, np.ndarray]], alpha_max: float | None, title: str = "") -> plt.Figure:
    """alpha(t) (solid) and alpha_applied(t) (dashed) of several runs from their trajectory tables.

    Parameters
    ----------
    runs
        (label, trajectory table with columns t, ..., alpha (index 3), ..., alpha_applied (index 8)).
    """
    fig, ax = plt.subplots(figsize=(7.5, 4))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, (label, table) in enumerate(runs):
        c = colors[k % len(colors)]
        ax.plot(table[:, 0], table[:, 3], color=c, label=label)
        ax.plot(table[:, 0], table[:, 8], color=c, ls="--", lw=1)
    if alpha_max is not None and alpha_max < np.pi:
        ax.axhline(alpha_max, color="red", ls="-.", lw=1.2, label=r"$\alpha_{max}$")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$\alpha$ [rad]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title)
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
