"""The paper's figures, drawn from simulation results."""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from coopctl.animation import draw_system
from coopctl.control_laws import ControllerParams, gamma_of, theta_d_of  # noqa: E402
from coopctl.equilibria import equilibrium_state, steady_state_inputs
from coopctl.model import (
    IA,
    IX,
    ModelParams,  # noqa: E402
)

__all__ = ["ft_cot_theta_figure", "governor_comparison_figure", "system_figure"]


def ft_cot_theta_figure(model: ModelParams, epsilons=(0.05, 0.5, 2.4, 10.0, 100.0)) -> plt.Figure:
    """Fig. ``u1costhetafig``: ``f_t cot(theta_bar)`` against f_t for several eps.

    theta_bar is the mapping of eq. ``maptheta`` with gamma of eq. ``gamma``;
    the limit at f_t = 0 is ``1/(gamma eps)`` (bounded by 2/pi as eps -> 0).
    """
    TL = model.T_max * model.L
    f = np.linspace(-1.2 * TL, 1.2 * TL, 1201)
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for eps in epsilons:
        gamma = gamma_of(eps, model.T_max, model.L)
        theta = np.array([theta_d_of(fi, eps, gamma) for fi in f])
        with np.errstate(divide="ignore", invalid="ignore"):
            y = np.where(np.abs(f) < 1e-12, 1.0 / (gamma * eps), f / np.tan(theta))
        ax.plot(f, y, label=rf"$\epsilon$ = {eps:g}")
    ax.axhline(2 / math.pi, color="k", ls=":", lw=1, label=r"$2/\pi$")
    ax.axvline(TL, color="gray", ls="--", lw=0.8)
    ax.axvline(-TL, color="gray", ls="--", lw=0.8)
    ax.set_xlabel(r"$f_t$ [N m]")
    ax.set_ylabel(r"$f_t \cot\bar\theta$ [N m]")
    ax.set_title(rf"$T_{{max}} L$ = {TL:g} N m")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def governor_comparison_figure(runs: dict) -> plt.Figure:
    """Applied references (dashed) and alpha (solid) of the governed runs, with alpha_max."""
    fig, axes = plt.subplots(2, 1, figsize=(7.5, 6), sharex=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (label, traj) in enumerate(runs.items()):
        c = colors[i % len(colors)]
        axes[0].plot(traj.t, traj.states[:, IA], color=c, label=label)
        axes[0].plot(traj.t, traj.applied[:, 1], color=c, ls="--", lw=1)
        axes[1].plot(traj.t, traj.states[:, IX], color=c, label=label)
        axes[1].plot(traj.t, traj.applied[:, 0], color=c, ls="--", lw=1)
    first = next(iter(runs.values()))
    exp = first.experiment
    _, a_max = first.loop.attainable
    axes[0].axhline(a_max, color="red", ls="-.", lw=1.2, label=r"$\alpha_{max}$")
    axes[0].axhline(exp.reference.alpha, color="k", ls=":", lw=0.8)
    axes[0].set_ylabel(r"$\alpha$ [rad]")
    axes[1].set_ylabel("x [m]")
    axes[1].set_xlabel("t [s]")
    axes[0].legend(fontsize=8, loc="lower right")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle("Governors on the paper's RG case (T_max = 0.85 N): solid states, dashed applied references")
    fig.tight_layout()
    return fig


def system_figure(model: ModelParams) -> plt.Figure:
    """A labelled, to-scale drawing of the system (Fig. ``model`` of the paper)."""
    ctrl = ControllerParams()
    alpha = 2.1
    s = equilibrium_state(np.array([0.6, alpha]), model, ctrl)
    u1, _, u3 = steady_state_inputs(alpha, s[4], model, ctrl)
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    ax.axhline(0, color="k", lw=1)
    draw_system(ax, 0.6, alpha, s[4], u1, u3, model, labels=True)
    ax.set_xlim(-1.0, 1.6)
    ax.set_ylim(-0.25, 1.6)
    ax.set_aspect("equal")
    ax.set_xlabel("m")
    ax.set_title(f"The system to scale (L = {model.L:g} m, d_G = {model.d_G:g} m), at equilibrium alpha = "
                 f"{alpha:g} rad", fontsize=9)
    fig.tight_layout()
    return fig
