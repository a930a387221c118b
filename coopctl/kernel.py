"""The closed loop's CasADi functions for the compiled rollout: the step, the plant step, the linearization.

The inner attitude loop is stiff: ``beta_dot`` relaxes at about 2860 1/s
while every other mode is slower than about 10 1/s.  The scheme is a
second-order exponential Runge-Kutta method (ETD2RK of Cox and Matthews) with
the linear part ``-lambda beta_dot`` of the beta equation treated exactly
(lambda by saturation regime, frozen over the step, see
:func:`coopctl.closed_loop.attitude_relaxation_rate`) and Heun's method on the
other states.  It is L-stable in the stiff mode, so steps of a few ms are
accurate where explicit schemes need less than 1 ms.  Ground contact is a
projection after each stage (no bounce).

Every function here is an expression of the single closed-loop model
(:mod:`coopctl.closed_loop`); :mod:`coopctl.native` generates them to C with
the rollout driver, and :mod:`coopctl.rollout` calls them (on CasADi's VM
when no compiler is available).
"""

from __future__ import annotations

import functools
import math

import casadi as ca

from .closed_loop import N_STATE, sampled_functions, symbols
from .constraints import N_PK, margins_expr
from .model import IA, IAD, IB, IBD

__all__ = ["SUBSTEPS", "step_function", "fsal_step_function", "first_stage_function", "plant_step_function",
           "linearization_function",
           "margins_named_function", "native_functions"]


SUBSTEPS = 16
"""Substeps of a step in which the torque saturation regime changes."""


def _project(s: ca.SX) -> ca.SX:
    """Ground contact: clamp alpha to [0, pi]; an impact kills the inward velocity."""
    alpha, alpha_dot = s[IA], s[IAD]
    over = alpha > math.pi
    under = alpha < 0.0
    new_alpha = ca.if_else(over, math.pi, ca.if_else(under, 0.0, alpha))
    new_rate = ca.if_else(over, ca.fmin(alpha_dot, 0.0), ca.if_else(under, ca.fmax(alpha_dot, 0.0), alpha_dot))
    out = ca.SX(s)
    out[IA] = new_alpha
    out[IAD] = new_rate
    return out


def _phi(x: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
    """phi_1, phi_2, phi_3 of exponential integrators at -x (x = lambda h >= 0)."""
    small = x < 1e-2
    xs = ca.if_else(small, 1.0, x)
    E = ca.exp(-x)
    phi1 = ca.if_else(small, 1 - x / 2 + x**2 / 6 - x**3 / 24, (1 - E) / xs)
    phi2 = ca.if_else(small, 0.5 - x / 6 + x**2 / 24 - x**3 / 120, (1 - phi1) / xs)
    phi3 = ca.if_else(small, 1 / 6 - x / 24 + x**2 / 120 - x**3 / 720, (0.5 - phi2) / xs)
    return phi1, phi2, phi3


@functools.lru_cache(maxsize=1)
def _scheme() -> tuple:
    """The pieces of a step: symbols, ``h``, ``pk``, the regime, the modal right-hand side, the margins."""
    y = symbols()
    h = ca.SX.sym("h")
    pk = ca.SX.sym("pk", N_PK)
    regime = ca.Function("regime", [y.s, y.v, y.pm, y.pc], [y.u2_regime])
    f = ca.Function("f", [y.s, y.v, y.pm, y.pc, y.mode], [y.rhs_modal, y.fast_rate_modal])
    gfun = ca.Function("g", [y.s, y.v, y.pm, y.pc, pk], [margins_expr(y.s, y.signals, y.pm, pk)])
    return y, h, pk, regime, f, gfun


def _advance(s0: ca.SX, mode: ca.SX, f0: ca.SX, lam: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
    """ETD2RK from s0 in the regime ``mode`` with ``f0, lam = f(s0, mode)``: (s1, margins, switched, regime(s1))."""
    y, h, pk, regime, f, gfun = _scheme()
    phi1, phi2, phi3 = _phi(lam * h)
    n0 = f0[IBD] + lam * s0[IBD]

    # predictor: exact for N frozen at n0, Euler on the slow states
    a = s0 + h * f0
    a[IBD] = (1 - lam * h * phi1) * s0[IBD] + h * phi1 * n0
    a[IB] = s0[IB] + h * phi1 * s0[IBD] + h**2 * phi2 * n0
    a_alpha = a[IA]
    a = _project(a)
    f1, _ = f(a, y.v, y.pm, y.pc, mode)
    n1 = f1[IBD] + lam * a[IBD]
    # corrector: Heun on the slow states; for (beta, beta_dot) the exact
    # solution with N linear in time over the step (ETD2RK), which keeps
    # beta second order when beta_dot sits on its slow manifold
    s1 = s0 + 0.5 * h * (f0 + f1)
    s1[IBD] = a[IBD] + h * phi2 * (n1 - n0)
    s1[IB] = a[IB] + h**2 * phi3 * (n1 - n0)
    s1 = _project(s1)

    g = gfun(s1, y.v, y.pm, y.pc, pk)
    # redo in substeps where the torque regime changes or the rod hits the
    # ground inside the step, so both events are located to h / SUBSTEPS
    reach = ca.fmax(a_alpha, s1[IA])
    dip = ca.fmin(a_alpha, s1[IA])
    hit = ca.logic_or(ca.logic_and(s0[IA] < math.pi, reach >= math.pi),
                      ca.logic_and(s0[IA] > 0.0, dip <= 0.0))
    mode1 = regime(s1, y.v, y.pm, y.pc)
    switched = ca.logic_or(mode1 != mode, hit)
    return s1, g, switched, mode1


@functools.lru_cache(maxsize=1)
def step_function() -> ca.Function:
    """One ETD2RK step: ``(s, v, pm, pc, pk, h) -> (s_next[7], margins[8], switched, margins_start[8])``.

    ``switched`` is 1 when the torque saturation regime at the end of the step
    differs from the one the step assumed, or when the rod reached the ground
    in the step; the driver then redoes that step in :data:`SUBSTEPS`
    substeps, so the event is located to h / SUBSTEPS.
    """
    y, h, pk, regime, f, gfun = _scheme()
    # the torque saturation regime is decided once per step, at its start, so
    # that both stages share one linear part (a regime change between stages
    # would put the stiff term on the explicit side)
    s0 = ca.SX.sym("s0", N_STATE)
    mode = regime(s0, y.v, y.pm, y.pc)
    f0, lam = f(s0, y.v, y.pm, y.pc, mode)
    s1, g, switched, _ = _advance(s0, mode, f0, lam)
    # margins at the start: a new reference can make signals such as f_t jump
    g0 = gfun(s0, y.v, y.pm, y.pc, pk)
    s1, g, switched, g0 = ca.cse([s1, g, switched, g0])
    return ca.Function("coop_step", [s0, y.v, y.pm, y.pc, pk, h], [s1, g, switched, g0],
                       ["s", "v", "pm", "pc", "pk", "h"], ["s_next", "margins", "switched", "margins_start"])


@functools.lru_cache(maxsize=1)
def fsal_step_function() -> ca.Function:
    """:func:`step_function` with its first stage passed in and the next step's handed out ("first same as last").

    ``(s, v, pm, pc, pk, h, f0[7], lam, mode) -> (s_next[7], margins[8], switched, f_next[7], lam_next,
    mode_next)``, where ``f0, lam, mode`` are the regime at ``s`` and the right-hand side and stiff
    rate in it (:func:`first_stage_function`), and the outputs are the same at ``s_next``.  The
    regime and the right-hand side at the end of a step are those the next step starts with, and
    share the controller's signals (the trigonometry) with the margins there: a step costs two
    evaluations of the closed loop instead of three.  The numbers are :func:`step_function`'s,
    bit for bit: the same expressions of the same inputs.
    """
    y, h, pk, regime, f, gfun = _scheme()
    s0 = ca.SX.sym("s0", N_STATE)
    f0 = ca.SX.sym("f0", N_STATE)
    lam = ca.SX.sym("lam")
    mode = ca.SX.sym("mode")
    s1, g, switched, mode1 = _advance(s0, mode, f0, lam)
    f1, lam1 = f(s1, y.v, y.pm, y.pc, mode1)
    outs = ca.cse([s1, g, switched, f1, lam1, mode1])
    return ca.Function("coop_fsal", [s0, y.v, y.pm, y.pc, pk, h, f0, lam, mode], outs)


@functools.lru_cache(maxsize=1)
def first_stage_function() -> ca.Function:
    """``(s, v, pm, pc) -> (f[7], lam, mode)``: the regime at ``s``, and the right-hand side and stiff rate in it."""
    y, _, _, regime, f, _ = _scheme()
    mode = regime(y.s, y.v, y.pm, y.pc)
    f0, lam = f(y.s, y.v, y.pm, y.pc, mode)
    return ca.Function("coop_first", [y.s, y.v, y.pm, y.pc], ca.cse([f0, lam, mode]))


@functools.lru_cache(maxsize=1)
def plant_step_function() -> ca.Function:
    """One Heun step of the plant with held inputs: ``(s, w, v, pm, pc, pk, h) -> (s_next, margins)``.

    For the sampled-data controller: the plant alone is not stiff (its
    fastest rate is zeta_beta / I_a, about 49 1/s), so an explicit step of
    at most the simulation step is accurate.  Margins are those of the
    constraint set at the new state (f_t and the requests as the controller
    would compute them from the true state).
    """
    _, plant = sampled_functions()
    y = symbols()
    pk = ca.SX.sym("pk", N_PK)
    h = ca.SX.sym("h")
    w = ca.SX.sym("w", 4)
    s0 = ca.SX.sym("s0", N_STATE)
    f0 = plant(s0, w, y.pm)
    a = _project(s0 + h * f0)
    s1 = _project(s0 + 0.5 * h * (f0 + plant(a, w, y.pm)))
    g = ca.Function("g", [y.s, y.v, y.pm, y.pc, pk], [margins_expr(y.s, y.signals, y.pm, pk)])(
        s1, y.v, y.pm, y.pc, pk)
    s1, g = ca.cse([s1, g])
    return ca.Function("coop_plant_step", [s0, w, y.v, y.pm, y.pc, pk, h], [s1, g])


@functools.lru_cache(maxsize=1)
def linearization_function() -> ca.Function:
    """``(s, v, pm, pc, pk) -> (A[7x7], B[7x2], f[7], g[8], Gs[8x7], Gv[8x2])``, all dense.

    The free closed loop (no ground contact; the feedforward law on its
    regular branch) and the constraint margins with their Jacobians: what a
    linearizing governor needs at every period, compiled with the rollout.
    """
    y = symbols()
    pk = ca.SX.sym("pk", N_PK)
    g = margins_expr(y.s, y.signals, y.pm, pk)
    outs = [ca.jacobian(y.rhs_free, y.s), ca.jacobian(y.rhs_free, y.v), y.rhs_free,
            g, ca.jacobian(g, y.s), ca.jacobian(g, y.v)]
    outs = ca.cse([ca.densify(o) for o in outs])
    return ca.Function("coop_lin", [y.s, y.v, y.pm, y.pc, pk], outs)



@functools.lru_cache(maxsize=1)
def margins_named_function() -> ca.Function:
    """The project's margin function under the name the native layer calls (``coop_margins``)."""
    from .constraints import margin_function

    f = margin_function()
    return ca.Function("coop_margins", f.sx_in(), f.call(f.sx_in()))



def native_functions() -> tuple[ca.Function, ...]:
    """The functions the C driver calls, in code-generation order.

    ``coop_step`` comes first: its body is ``casadi_f0`` of the generated
    file, which the C export compares against its own copy.
    """
    from .equilibria import rest_batch_function

    ctrl, _ = sampled_functions()
    return (step_function(), ctrl, plant_step_function(), linearization_function(), rest_batch_function(),
            margins_named_function(), fsal_step_function(), first_stage_function())
