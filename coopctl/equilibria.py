"""Attainable equilibria, steady-state inputs and closed-loop Jacobians.

Section "Attainable Configurations of Equilibrium", with the corrected
attitude interval of ``PAPER_NOTES.md``: from
``u1 sin(theta_bar) = M_a g cos(alpha_bar)`` and ``0 <= u1 <= T_max``,
``theta_bar = beta_bar - alpha_bar`` lies in ``[asin(s), pi - asin(s)]`` with
``s = M_a g cos(alpha_bar) / T_max`` when ``alpha_bar <= pi/2`` and in
``[-pi + asin(s'), -asin(s')]`` with ``s' = -s`` when ``alpha_bar > pi/2``.
"""

from __future__ import annotations

import functools
import math

import casadi as ca
import numpy as np

from .closed_loop import symbols
from .control_laws import ControllerParams, controller_vector, gamma_of, theta_d_of
from .model import IA, IB, II, IX, ModelParams, derived
from .spec import ConfigError

__all__ = [
    "attainable_interval",
    "theta_interval",
    "beta_interval",
    "steady_state_inputs",
    "equilibrium_state",
    "check_attainable",
    "jacobians",
    "linearize",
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


def equilibrium_state(v: np.ndarray, model: ModelParams, ctrl: ControllerParams,
                      estimate: ModelParams | None = None) -> np.ndarray:
    """Closed-loop equilibrium for the constant applied reference ``v``, shape (7,).

    Parameters
    ----------
    v
        Applied reference (x_a [m], alpha_a [rad]), shape (2,).
    model
        The plant.
    ctrl
        The controller gains.
    estimate
        The controller's model (defaults to the plant).  With a mismatch and
        no integral action the equilibrium inclination differs from alpha_a;
        it is then found by Newton's method on the closed-loop right-hand side.

    Raises
    ------
    ConfigError
        If alpha_a is outside the attainable interval.
    """
    estimate = estimate or model
    x_a, alpha_a = float(v[0]), float(v[1])
    check_attainable(alpha_a, model, "reference alpha")
    s = np.zeros(7)
    s[IX], s[IA] = x_a, alpha_a
    s[IB] = alpha_a + equilibrium_theta(alpha_a, ctrl, estimate)
    if estimate == model:
        return s
    return _newton_equilibrium(s, np.asarray(v, float), model, ctrl, estimate)


@functools.lru_cache(maxsize=1)
def _residual_function() -> ca.Function:
    y = symbols()
    # unknowns: alpha, beta, integral; x and the velocities are fixed at rest
    z = ca.SX.sym("z", 3)
    k_i = y.pc[7]
    s = ca.vertcat(y.s[IX], 0, z[0], 0, z[1], 0, z[2])
    rhs = ca.substitute(y.rhs_free, y.s, s)
    # with k_i = 0 the integral state is free: pin it to 0
    r = ca.vertcat(rhs[3], rhs[5], ca.if_else(k_i > 0, rhs[6], z[2]))
    return ca.Function("eq_residual", [z, y.s, y.v, y.pm, y.pc], [r, ca.jacobian(r, z)])


def _newton_equilibrium(s0: np.ndarray, v: np.ndarray, model: ModelParams, ctrl: ControllerParams,
                        estimate: ModelParams) -> np.ndarray:
    fun = _residual_function()
    pm, pc = model.vector(), controller_vector(ctrl, estimate)
    z = np.array([s0[IA], s0[IB], s0[II]])
    for _ in range(50):
        r, J = fun(z, s0, v, pm, pc)
        r, J = np.asarray(r).ravel(), np.asarray(J)
        if np.max(np.abs(r)) < 1e-12:
            break
        z = z - np.linalg.solve(J, r)
    else:
        raise ConfigError(f"no closed-loop equilibrium found near reference {v.tolist()} "
                          "(model mismatch too large?)")
    s = s0.copy()
    s[IA], s[IB], s[II] = z
    return s


@functools.lru_cache(maxsize=1)
def _jacobian_function() -> ca.Function:
    y = symbols()
    return ca.Function("cl_jacobians", [y.s, y.v, y.pm, y.pc],
                       [ca.jacobian(y.rhs_free, y.s), ca.jacobian(y.rhs_free, y.v), y.rhs_free])


def linearize(s: np.ndarray, v: np.ndarray, pm: np.ndarray, pc: np.ndarray) -> tuple[np.ndarray, ...]:
    """Closed-loop right-hand side and its Jacobians at any (s, v), for parameter vectors.

    Returns
    -------
    A, B, f
        ``d f / d s`` (7, 7), ``d f / d v`` (7, 2) and ``f(s, v)`` (7,), from the
        free (no ground contact) closed loop, feedforward law on its regular branch.
    """
    A, B, f = _jacobian_function()(s, v, pm, pc)
    return np.asarray(A), np.asarray(B), np.asarray(f).ravel()


def jacobians(v: np.ndarray, model: ModelParams, ctrl: ControllerParams,
              estimate: ModelParams | None = None, state: np.ndarray | None = None,
              include_integral: bool | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians of the closed loop at an equilibrium (or at ``state``).

    The feedforward law is linearized on its regular, unsaturated branch
    (torque on the rod = f_t), which also covers theta_bar = 0.

    Parameters
    ----------
    v
        Applied reference, shape (2,).
    model, ctrl, estimate
        Plant, controller and the controller's model (default: the plant).
    state
        Linearization state, shape (7,); default the equilibrium of ``v``.
    include_integral
        Keep the integral state; default: only when ``k_i > 0`` (with
        ``k_i = 0`` it is a pure integrator that feeds nothing back).

    Returns
    -------
    A, B
        ``d s_dot / d s`` of shape (n, n) and ``d s_dot / d v`` of shape (n, 2),
        n = 7 with the integral state, else 6.
    """
    if state is None:
        state = equilibrium_state(v, model, ctrl, estimate)
    A, B, _ = linearize(state, v, model.vector(), controller_vector(ctrl, estimate or model))
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        raise FloatingPointError(f"non-finite Jacobian at state {np.asarray(state).tolist()}")
    if include_integral is None:
        include_integral = ctrl.k_i > 0
    if not include_integral:
        A, B = A[:6, :6], B[:6]
    return A, B
