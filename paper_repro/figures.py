"""The paper's figures, drawn from simulation results."""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from coopctl.plants.rod.animation import draw_system
from coopctl.plants.rod.control_laws import THRUST_LAW_EQUATIONS, ControllerParams, gamma_of, theta_d_of  # noqa: E402
from coopctl.plants.rod.equilibria import equilibrium_state, steady_state_inputs
from coopctl.plants.rod.figures import plot_states
from coopctl.plants.rod.model import ModelParams
from coopctl.plotting import governor_caption

__all__ = ["ft_cot_theta_figure", "governor_comparison_figure", "system_figure"]


def ft_cot_theta_figure(model: ModelParams, epsilons=(0.05, 0.5, 2.4, 10.0, 100.0)) -> plt.Figure:
    """Fig. ``u1costhetafig``: ``f_t cot(theta_bar)`` against f_t for several eps.

    theta_bar is the mapping of eq. ``maptheta`` with gamma of eq. ``gamma``;
    the limit at f_t = 0 is ``1/(gamma eps)`` (bounded by 2/pi as eps -> 0).
    """
    TL = model.T_max * model.L
    f = np.linspace(-1.2 * TL, 1.2 * TL, 1201)
    fig, ax = plt.subplots(figsize=(8.5, 4))
    for eps in epsilons:
        gamma = gamma_of(eps, model.T_max, model.L)
        theta = np.array([theta_d_of(fi, eps, gamma) for fi in f])
        with np.errstate(divide="ignore", invalid="ignore"):
            y = np.where(np.abs(f) < 1e-12, 1.0 / (gamma * eps), f / np.tan(theta))
        ax.plot(f, y, label=rf"$\epsilon$ = {eps:g}")
    ax.axhline(2 / math.pi, color="k", ls=":", lw=1, label=r"$2/\pi$")
    ax.axvline(TL, color="gray", ls="--", lw=0.8, label=rf"$\pm T_{{max}} L$ = $\pm${TL:g} N m (thrust limit)")
    ax.axvline(-TL, color="gray", ls="--", lw=0.8)
    ax.set_xlabel(r"$f_t$ [N m]")
    ax.set_ylabel(r"$f_t \cot\bar\theta$ [N m]")
    ax.set_title(rf"$f_t \cot\bar\theta$ of the mapping (eq. (9)), T_max = {model.T_max:g} N, L = {model.L:g} m",
                 fontsize=9)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def governor_comparison_figure(runs: dict) -> plt.Figure:
    """The governed runs of one scenario, drawn as the other state figures (:func:`plot_states`).

    Each curve is named by its governor as the resolved experiment has it
    (:func:`coopctl.plotting.governor_caption`), not by its file; the title names the resolved
    T_max and thrust law of the first run.
    """
    first = next(iter(runs.values())).experiment
    law = first.controller.thrust_law
    title = (f"Governors on the paper's RG case (T_max = {first.model.T_max:g} N, {law} thrust law, "
             f"{THRUST_LAW_EQUATIONS.get(law, law)}): solid states, dashed applied references")
    return plot_states([(governor_caption(traj.experiment), traj) for traj in runs.values()], title,
                       details=False)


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
    ax.set_xlabel("horizontal position [m]")
    ax.set_ylabel("height [m]")
    ax.set_title(f"The system to scale (L = {model.L:g} m, d_G = {model.d_G:g} m), at equilibrium alpha = "
                 f"{alpha:g} rad", fontsize=9)
    fig.tight_layout()
    return fig
