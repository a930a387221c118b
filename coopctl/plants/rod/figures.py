"""The rod's figures: its states in the style of the paper's Fig. 3, the small-gain map, a sweep's overlay.

The framework draws them through the plant (:attr:`coopctl.plants.rod.plant.RodPlant.figures`); the
helpers every figure shares (colours, legends, saving) are :mod:`coopctl.plotting`'s.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import matplotlib.pyplot as plt
import numpy as np

from ...kernel import SIGNAL_NAMES
from ...plotting import LIMIT_COLOR, RUN_COLORS, distinct, legend_outside
from ...simulation import signals_at
from .constraints import CONSTRAINT_NAMES, DISABLED
from .model import IA, IB, IX

__all__ = ["plot_states", "plot_gain_map", "plot_overlay", "overlay_figure"]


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
        for v in distinct(desired[k]):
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
            legend_outside(ax)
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
    legend_outside(ax)
    if title:
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return fig


def overlay_figure(runs: list[tuple[str, np.ndarray]], first: dict[str, Any], title: str = "") -> plt.Figure:
    """A sweep's overlay (``[sweep.plot] kind = "overlay"``): :func:`plot_overlay` with the attainable
    alpha_max of the first point, as its metrics recorded it (``first``: its table row)."""
    a_max = float(first["alpha_max"]) if "alpha_max" in first else None
    return plot_overlay(runs, a_max, title)
