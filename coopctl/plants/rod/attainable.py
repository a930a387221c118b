"""Attainable equilibria in closed form: the inclinations, attitudes and inputs at rest.

Section "Attainable Configurations of Equilibrium", with the paper's attitude
interval corrected on the ``alpha_bar > pi/2`` side: from
``u1 sin(theta_bar) = M_a g cos(alpha_bar)`` and ``0 <= u1 <= T_max``,
``theta_bar = beta_bar - alpha_bar`` lies in ``[asin(s), pi - asin(s)]`` with
``s = M_a g cos(alpha_bar) / T_max`` when ``alpha_bar <= pi/2`` and in
``[-pi + asin(s'), -asin(s')]`` with ``s' = -s`` when ``alpha_bar > pi/2``.

Pure arithmetic on the parameter records: the constraint set and the run's
parameters build on it; the numerical rest points under a mismatched
controller, which need the compiled closed loop, are in
:mod:`coopctl.plants.rod.equilibria`.
"""

from __future__ import annotations

import math

import numpy as np

from ...spec import ConfigError
from .control_laws import ControllerParams, gamma_of, theta_d_of
from .model import ModelParams, derived

__all__ = [
    "attainable_interval",
    "check_attainable",
    "theta_interval",
    "beta_interval",
    "equilibrium_theta",
    "steady_state_inputs",
]


def attainable_interval(model: ModelParams) -> tuple[float, float]:
    """Interval [alpha_min, alpha_max] [rad] of attainable equilibrium inclinations.

    ``[0, pi]`` when ``T_max >= M_a g``; else ``acos(+-T_max / (M_a g))``.
    """
    weight = derived(model)["M_a"] * model.g
    if model.T_max >= weight:
        return 0.0, math.pi
    return math.acos(model.T_max / weight), math.acos(-model.T_max / weight)


def check_attainable(alpha_bar: float, model: ModelParams, what: str = "alpha") -> None:
    """Raise :class:`ConfigError` naming the interval if alpha_bar is not attainable."""
    lo, hi = attainable_interval(model)
    if not (lo - 1e-12 <= alpha_bar <= hi + 1e-12):
        raise ConfigError(
            f"{what} = {alpha_bar!r} rad is not an attainable equilibrium inclination: "
            f"allowed [alpha_min, alpha_max] = [{lo:.6g}, {hi:.6g}] rad for T_max = {model.T_max:g} N"
        )


def theta_interval(alpha_bar: float, model: ModelParams) -> tuple[float, float]:
    """Attainable relative attitudes theta_bar [rad] at the inclination alpha_bar (corrected)."""
    check_attainable(alpha_bar, model)
    s = derived(model)["M_a"] * model.g * math.cos(alpha_bar) / model.T_max
    s = min(1.0, max(-1.0, s))
    if alpha_bar <= math.pi / 2:
        return math.asin(s), math.pi - math.asin(s)
    return -math.pi + math.asin(-s), -math.asin(-s)


def beta_interval(alpha_bar: float, model: ModelParams) -> tuple[float, float]:
    """Attainable UAV attitudes beta_bar = theta_bar + alpha_bar [rad]."""
    lo, hi = theta_interval(alpha_bar, model)
    return lo + alpha_bar, hi + alpha_bar


def equilibrium_theta(alpha_bar: float, ctrl: ControllerParams, estimate: ModelParams) -> float:
    """theta_bar [rad] that the mapping (eq. maptheta) gives at the equilibrium alpha_bar."""
    d = derived(estimate)
    f_t = d["M_a"] * estimate.L * estimate.g * math.cos(alpha_bar)
    gamma = gamma_of(ctrl.epsilon, estimate.T_max, estimate.L)
    return theta_d_of(f_t, ctrl.epsilon, gamma)


def steady_state_inputs(alpha_bar: float, beta_bar: float, model: ModelParams,
                        ctrl: ControllerParams | None = None) -> np.ndarray:
    """Steady-state inputs (u1 [N], u2 [N m], u3 [N]) of eq. ``equilibrium1``, shape (3,).

    At theta_bar = 0 (alpha_bar = pi/2) u1 is the mapping's limit
    ``1 / (gamma eps L)`` when ``ctrl`` is given, else 0.
    """
    theta = beta_bar - alpha_bar
    weight = derived(model)["M_a"] * model.g * math.cos(alpha_bar)
    if abs(math.sin(theta)) > 1e-12:
        u1 = weight / math.sin(theta)
    elif ctrl is not None:
        u1 = 1.0 / (gamma_of(ctrl.epsilon, model.T_max, model.L) * ctrl.epsilon * model.L)
    else:
        u1 = 0.0
    return np.array([u1, 0.0, -u1 * math.cos(beta_bar)])
