"""Pre-stabilizing control laws of section "Control Scheme".

UGV: PD law (eq. ``u3``) with the feed-forward of ``u1 cos(beta)``.
UAV: cascade of an inner attitude PD (eq. ``u2control``, the stable sign of
the errata: ``u2 = -k_pbeta (beta - beta_d) - k_vbeta beta_dot``) and an outer
PD with gravity compensation (eq. ``ftexplicit``), the arctan mapping
(eq. ``maptheta`` with gamma of eq. ``gamma``) and one of two thrust laws:
``"nominal"`` (eq. (10), ``mapu1``) or ``"feedforward"`` (eq. (16), ``u1new``).  An
optional saturated integral term (section "Experimental Results") adds
``clip(k_i * alpha_integral, -integral_limit, integral_limit)`` to f_t.

The controller uses its own estimates of M_a, L, g and T_max (by default
the plant's), so that model mismatch can be studied.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import casadi as ca
import numpy as np

from ...spec import param, validate
from .model import IA, IAD, IB, IBD, II, IX, IXD, STATE, ModelParams, Named, as_named, derived, input_map

__all__ = ["ControllerParams", "controller_vector", "CONTROLLER_PARAM_NAMES", "CONTROLLER_PARAM_INDEX",
           "gamma_of", "theta_d_of", "control_signals"]

THRUST_LAWS = ("nominal", "feedforward")
THRUST_LAW_EQUATIONS = {"nominal": "eq. (10)", "feedforward": "eq. (16)"}
"""The paper's equation of each thrust law (its published numbering: ``mapu1`` is (10), ``u1new`` (16))."""


@dataclasses.dataclass(frozen=True)
class ControllerParams:
    """Gains of the pre-stabilizing controller, defaults from section "Simulations"."""

    k_px: float = param(20.0, "UGV proportional gain", unit="N/m", gt=0)
    k_vx: float = param(8.5, "UGV derivative gain", unit="N s/m", gt=0)
    k_palpha: float = param(1.0, "outer-loop proportional gain", unit="N m/rad", gt=0)
    k_valpha: float = param(1.5, "outer-loop derivative gain", unit="N m s/rad", gt=0)
    k_pbeta: float = param(3.0, "attitude proportional gain", unit="N m/rad", gt=0)
    k_vbeta: float = param(2.85, "attitude derivative gain", unit="N m s/rad", gt=0)
    epsilon: float = param(2.4, "arctan mapping slope eps of the paper's eq. (9)", unit="1/(N m)", gt=0)
    thrust_law: str = param("feedforward", "thrust law: the paper's eq. (10) (nominal) or eq. (16) (feedforward)",
                            choices=THRUST_LAWS)
    k_i: float = param(0.0, "integral gain on the alpha error", unit="N m/(rad s)", ge=0)
    integral_limit: float = param(0.2, "bound on the integral term's contribution to f_t",
                                  unit="N m", gt=0)

    def __post_init__(self) -> None:
        validate(self, "controller")

    @property
    def integral_action(self) -> bool:
        """True when the loop has an integral state that feeds back (``k_i > 0``)."""
        return self.k_i > 0

    @property
    def n_states(self) -> int:
        """States of the closed loop that feed back: all of :data:`coopctl.plants.rod.model.STATE` with integral
        action, else without ``alpha_integral`` (with ``k_i = 0`` a pure integrator that feeds nothing back)."""
        return len(STATE) if self.integral_action else II

    def vector(self, estimate: ModelParams) -> np.ndarray:
        """The controller vector ``pc`` under the model ``estimate``, shape (14,) (:func:`controller_vector`)."""
        return controller_vector(self, estimate)


GAIN_NAMES = tuple(f.name for f in dataclasses.fields(ControllerParams) if f.name != "thrust_law")
"""The numeric fields of :class:`ControllerParams`, in field order (the thrust law enters as a flag)."""
ESTIMATE_NAMES = {"M_a_hat": "M_a", "L_hat": "L", "g_hat": "g", "T_max_hat": "T_max"}
"""Controller-vector entries taken from the controller's model, and the :class:`ModelParams` quantity each is."""
CONTROLLER_PARAM_NAMES = (*GAIN_NAMES, "feedforward", *ESTIMATE_NAMES)
"""Names of the controller parameter vector's entries, in order: the gains (the fields of
:class:`ControllerParams`), the thrust-law flag, the controller's model estimates."""
CONTROLLER_PARAM_INDEX = {n: i for i, n in enumerate(CONTROLLER_PARAM_NAMES)}
"""Position of each controller parameter in the vector (``pc[CONTROLLER_PARAM_INDEX["k_i"]]``)."""


def controller_vector(ctrl: ControllerParams, estimate: ModelParams) -> np.ndarray:
    """Controller parameter vector, shape (14,), in :data:`CONTROLLER_PARAM_NAMES` order.

    Built once per run, by :class:`coopctl.params.ClosedLoopParams`: take it from there.

    Parameters
    ----------
    ctrl
        Gains and thrust law.
    estimate
        The model the controller believes in (gravity compensation and gamma use
        its M_a, L, g and T_max).
    """
    d = derived(estimate)
    believed = {n: d[q] if q in d else getattr(estimate, q) for n, q in ESTIMATE_NAMES.items()}
    return np.array([*(getattr(ctrl, n) for n in GAIN_NAMES),
                     1.0 if ctrl.thrust_law == "feedforward" else 0.0,
                     *believed.values()], dtype=float)


def gamma_of(epsilon: Any, T_max: Any, L: Any) -> Any:
    """gamma of eq. ``gamma``: ``pi / (2 atan(eps T_max L))`` (dimensionless)."""
    atan = ca.atan if isinstance(epsilon, (ca.SX, ca.MX)) else math.atan
    return math.pi / (2 * atan(epsilon * T_max * L))


def theta_d_of(f_t: Any, epsilon: Any, gamma: Any) -> Any:
    """Desired relative attitude of eq. ``maptheta`` [rad]: ``sat_{pi/2}(gamma atan(eps f_t))``.

    Works on CasADi symbols and on floats (then returns a float).
    """
    symbolic = any(isinstance(z, (ca.SX, ca.MX)) for z in (f_t, epsilon, gamma))
    m = ca if symbolic else _FloatOps
    return m.fmin(m.fmax(gamma * m.atan(epsilon * f_t), -math.pi / 2), math.pi / 2)


class _FloatOps:
    """The few CasADi operations the mapping uses, on floats (no DM round trip)."""

    fmin = staticmethod(min)
    fmax = staticmethod(max)
    atan = staticmethod(math.atan)


def _safe_div(a: ca.SX, b: ca.SX) -> ca.SX:
    # keeps NaN out of both the value and its derivatives where b = 0
    return a / ca.if_else(b == 0, 1.0, b)


def control_signals(state: ca.SX, ref: ca.SX, pm: ca.SX, pc: ca.SX,
                    u2_mode: ca.SX | None = None) -> dict[str, ca.SX]:
    """Controller outputs and internal signals, symbolically.

    Parameters
    ----------
    state
        Closed-loop state, shape (7,).
    ref
        Applied reference (x_a [m], alpha_a [rad]), shape (2,).
    pm
        Plant model parameter vector, shape (15,) (actuator saturations and the
        plant's L, for the generalized forces).
    pc
        Controller parameter vector, shape (14,).
    u2_mode
        For the integrator only: the torque saturation regime held over a step
        (0: unsaturated, +1 / -1: saturated at +tau_max / -tau_max).  ``None``
        applies the saturation itself.

    Returns
    -------
    dict
        ``f_t`` [N m], ``theta_d``, ``beta_d`` [rad], ``theta_request`` (theta_d before its
        saturation) [rad], the unsaturated requests
        ``u1_request`` [N] (finite; for the feedforward law ``|f_t|/(L |sin theta|)``
        is encoded as the relative request ``thrust_ratio``), ``u2_request`` [N m],
        ``u3_request`` [N], the applied inputs ``u1``, ``u2``, ``u3``, the generalized
        forces ``force_x`` [N], ``torque_alpha`` [N m], and ``integral_rate`` [rad].
    """
    c = Named(CONTROLLER_PARAM_INDEX, pc)
    P = as_named(pm)
    x, x_dot, alpha, alpha_dot = state[IX], state[IXD], state[IA], state[IAD]
    beta, beta_dot, integ = state[IB], state[IBD], state[II]
    x_a, alpha_a = ref[0], ref[1]

    # UGV PD (eq. u3): the force on x that the feed-forward of u1 cos(beta) aims at
    u_ff = c.k_px * (x_a - x) - c.k_vx * x_dot

    # outer loop (eq. ftexplicit) with the saturated integral term
    alpha_err = alpha_a - alpha
    integral_term = ca.fmin(ca.fmax(c.k_i * integ, -c.integral_limit), c.integral_limit)
    f_t = (c.k_palpha * alpha_err - c.k_valpha * alpha_dot
           + c.M_a_hat * c.L_hat * c.g_hat * ca.cos(alpha) + integral_term)
    # conditional integration: stop winding up once the term is saturated
    winding_out = ca.logic_or(ca.logic_and(c.k_i * integ >= c.integral_limit, alpha_err > 0),
                              ca.logic_and(c.k_i * integ <= -c.integral_limit, alpha_err < 0))
    integral_rate = ca.if_else(winding_out, 0.0, alpha_err)

    gamma = gamma_of(c.epsilon, c.T_max_hat, c.L_hat)
    theta_d = theta_d_of(f_t, c.epsilon, gamma)
    theta_request = gamma * ca.atan(c.epsilon * f_t)  # theta_d before its saturation at +-pi/2
    beta_d = theta_d + alpha

    # inner loop (eq. u2control, stable sign)
    u2_request = -c.k_pbeta * (beta - beta_d) - c.k_vbeta * beta_dot
    u2 = ca.fmin(ca.fmax(u2_request, -P.tau_max), P.tau_max)
    if u2_mode is not None:
        u2 = ca.if_else(u2_mode == 0, u2_request, u2_mode * P.tau_max)

    theta = beta - alpha
    sin_theta = ca.sin(theta)
    L = P.L

    # nominal law (eq. (10), mapu1): u_n = f_t / sin(theta_d), limit 1/(gamma eps) at f_t = 0
    small = ca.fabs(f_t) < 1e-9
    un_nominal = ca.if_else(small, 1.0 / (gamma * c.epsilon), _safe_div(f_t, ca.sin(theta_d)))
    u1_nominal_req = un_nominal / c.L_hat
    u1_nominal = ca.fmin(ca.fmax(u1_nominal_req, 0.0), P.T_max)
    _, torque_nominal = input_map(state, u1_nominal, 0.0, P)

    # feedforward law (eq. (16), u1new): u_n = sat_{0, T L}(f_t / sin(theta)).  The
    # torque is written branch by branch, so that on the unsaturated branch it
    # is exactly f_t (the regular branch at theta = 0, f_t = 0) with no 0/0.
    U = ca.fmin(c.T_max_hat * c.L_hat, P.T_max * c.L_hat)
    ft_s = f_t * sin_theta
    abs_s = ca.fabs(sin_theta)
    in_range = ca.logic_and(ft_s >= 0, ca.fabs(f_t) <= U * abs_s)
    over = ca.logic_and(ft_s > 0, ca.fabs(f_t) > U * abs_s)
    un_ff = ca.if_else(in_range, _safe_div(f_t, sin_theta), ca.if_else(over, U, 0.0))
    torque_ff = (L / c.L_hat) * ca.if_else(in_range, f_t, ca.if_else(over, U * sin_theta, 0.0))
    u1_ff = un_ff / c.L_hat

    ff = c.feedforward > 0.5
    u1 = ca.if_else(ff, u1_ff, u1_nominal)
    torque_alpha = ca.if_else(ff, torque_ff, torque_nominal)

    # thrust request relative to the controller's limit; for the feedforward law,
    # a request outside [0, T L] shows as a ratio outside [0, 1]
    ratio_ff = ca.if_else(in_range, _safe_div(f_t, U * sin_theta),
                          ca.if_else(over, 1.0 + (ca.fabs(f_t) - U * abs_s) / U, -1.0))
    ratio_nominal = u1_nominal_req / P.T_max
    thrust_ratio = ca.if_else(ff, ratio_ff, ratio_nominal)

    u3_request = u_ff - u1 * ca.cos(beta)
    u3 = ca.fmin(ca.fmax(u3_request, -P.F_max), P.F_max)
    force_x, _ = input_map(state, u1, u3, P)
    return {
        "u_ff": u_ff, "f_t": f_t, "theta_d": theta_d, "theta_request": theta_request, "beta_d": beta_d,
        "gamma": gamma,
        "u1": u1, "u2": u2, "u3": u3, "u2_request": u2_request, "u3_request": u3_request,
        "thrust_ratio": thrust_ratio, "force_x": force_x, "torque_alpha": torque_alpha,
        "integral_rate": integral_rate, "U": U,
    }
