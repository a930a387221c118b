"""The pre-stabilized closed loop as CasADi expressions.

Assembles :mod:`coopctl.plants.rod.model` and :mod:`coopctl.plants.rod.control_laws` into one
right-hand side ``s_dot = f(s, v, p_model, p_ctrl)`` with ground contact, and
exposes the symbols so that the integrator, the Jacobians, the constraint set
and the ``control`` systems all derive from this single expression.  The
CasADi functions built from it live in :mod:`coopctl.kernel`.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import casadi as ca

from .control_laws import CONTROLLER_PARAM_NAMES, control_signals
from .model import (
    IA,
    IAD,
    IBD,
    IXD,
    MODEL_PARAM_NAMES,
    STATE,
    accelerations,
    as_named,
    resting_x_acceleration,
)

__all__ = ["Symbols", "symbols", "dynamics", "attitude_relaxation_rate"]

N_STATE = len(STATE)
N_REF = 2
N_PM = len(MODEL_PARAM_NAMES)
N_PC = len(CONTROLLER_PARAM_NAMES)

CERTIFICATE_BOX = (0.3, 1.0, 0.3, 2.0, 0.3, 30.0)
"""Half-widths around an equilibrium (x, x_dot, alpha, alpha_dot, beta, beta_dot; SI units) inside
which the terminal condition's certified set is looked for: the rod's hint
(:attr:`coopctl.plants.Plant.certificate_box`), generated into the compiled driver as
``COOP_CERT_BOX_INIT`` (:func:`coopctl.native.size_defines`)."""


@dataclass(frozen=True)
class Symbols:
    """The symbolic closed loop: inputs and the expressions built from them."""

    s: ca.SX
    v: ca.SX
    pm: ca.SX
    pc: ca.SX
    rhs: ca.SX
    rhs_free: ca.SX
    signals: dict
    mode: ca.SX
    rhs_modal: ca.SX
    fast_rate_modal: ca.SX
    u2_regime: ca.SX


def _rhs(s: ca.SX, v: ca.SX, pm: ca.SX, pc: ca.SX, contact: bool,
         u2_mode: ca.SX | None = None) -> tuple[ca.SX, dict]:
    sig = control_signals(s, v, pm, pc, u2_mode)
    return dynamics(s, sig["force_x"], sig["torque_alpha"], sig["u2"], sig["integral_rate"], pm, contact), sig


def dynamics(s: ca.SX, force_x: ca.SX, torque_alpha: ca.SX, u2: ca.SX, integral_rate: ca.SX, pm: ca.SX,
             contact: bool = True) -> ca.SX:
    """State derivative from the generalized forces, with ground contact, shape (7,).

    The closed loop feeds it the controller's forces; the sampled-data plant
    feeds it held inputs.
    """
    x_dd, alpha_dd, beta_dd = accelerations(s, force_x, torque_alpha, u2, pm)
    alpha_rate = s[IAD]
    if contact:
        # resting on the ground: no bounce, lifts off only if the free
        # acceleration turns the rod away from the ground
        rest_top = ca.logic_and(s[IA] >= math.pi, alpha_dd >= 0)
        rest_bottom = ca.logic_and(s[IA] <= 0.0, alpha_dd <= 0)
        resting = ca.logic_or(rest_top, rest_bottom)
        x_dd = ca.if_else(resting, resting_x_acceleration(s, force_x, pm), x_dd)
        alpha_dd = ca.if_else(resting, 0.0, alpha_dd)
        alpha_rate = ca.if_else(resting, 0.0, alpha_rate)
    return ca.vertcat(s[IXD], x_dd, alpha_rate, alpha_dd, s[IBD], beta_dd, integral_rate)


@functools.lru_cache(maxsize=1)
def symbols() -> Symbols:
    """Build (once per process) the symbolic closed loop."""
    s = ca.SX.sym("s", N_STATE)
    v = ca.SX.sym("v", N_REF)
    pm = ca.SX.sym("pm", N_PM)
    pc = ca.SX.sym("pc", N_PC)
    rhs, sig = _rhs(s, v, pm, pc, contact=True)
    rhs_free, _ = _rhs(s, v, pm, pc, contact=False)
    mode = ca.SX.sym("u2_mode")
    rhs_modal, _ = _rhs(s, v, pm, pc, contact=True, u2_mode=mode)
    p = as_named(pm)
    req = sig["u2_request"]
    regime = ca.if_else(req > p.tau_max, 1.0, ca.if_else(req < -p.tau_max, -1.0, 0.0))
    return Symbols(s=s, v=v, pm=pm, pc=pc, rhs=rhs, rhs_free=rhs_free, signals=sig, mode=mode,
                   rhs_modal=rhs_modal, fast_rate_modal=attitude_relaxation_rate(rhs_modal, s),
                   u2_regime=regime)


def attitude_relaxation_rate(rhs_modal: ca.SX, s: ca.SX) -> ca.SX:
    """Rate lambda [1/s] of the stiff beta_dot mode: ``-d beta_dd / d beta_dot`` of the modal right-hand side.

    Taken from the model rather than written out, so that it follows any
    change of the attitude dynamics or of the inner loop's law.  In a torque
    saturation regime held over a step, the beta equation is linear in
    beta_dot: unsaturated it is ``(k_vbeta + zeta_beta) / I_a`` (about
    2860 1/s with the paper's values), saturated ``zeta_beta / I_a``.
    CasADi's derivative reads ``-(((mode == 0) ? -k_vbeta : 0) - zeta_beta) / I_a``,
    which rounds exactly as those two formulas (negation is exact and rounding
    is symmetric), so the integrator computes the same numbers as with the rate
    written by hand.

    Parameters
    ----------
    rhs_modal
        The right-hand side with the torque regime as a symbol (``Symbols.rhs_modal``), shape (7,).
    s
        The state symbol it is written in, shape (7,).

    Returns
    -------
    ca.SX
        lambda, shape (1, 1), a function of the regime symbol and the parameters.
    """
    return -ca.jacobian(rhs_modal[IBD], s[IBD])
