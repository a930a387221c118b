"""Every CasADi function of the project, built from the one symbolic closed loop.

:func:`coopctl.plants.rod.closed_loop.symbols` assembles the model and the control laws
into symbolic expressions; this module is the only place that turns them into
``casadi.Function`` objects.  Each builder is cached (built once per process).
The builders, by job:

- the closed loop and its signals: :func:`closed_loop_rhs`,
  :func:`closed_loop_rhs_jacobian_function`, :func:`signal_function`,
  :func:`beta_d_function`, and the sampled-data split :func:`sampled_functions`;
- the constraint margins: :func:`margin_function` (and
  :func:`margins_named_function`, the same under the native layer's name);
- **the** linearization, :func:`linearization_function`: the free closed
  loop's ``A, B, f`` and the margins with their Jacobians.  The MPC calls it
  compiled (:class:`coopctl.rollout.Linearizer`); the ERG, the equilibria and
  the analysis call its two halves, :func:`state_linearization_function` and
  :func:`margin_jacobian_function`, which are its own output expressions;
- rest points under a mismatched controller: :func:`rest_function`,
  :func:`rest_integral_function`, :func:`rest_batch_function`;
- the stability analysis' loop splits, which linearize other systems than the
  closed loop (:func:`outer_loop_functions`, :func:`sampled_jacobian_functions`);
- the compiled rollout's integrator: :func:`step_function`, the FSAL step
  (:func:`_fsal_graph`) in its per-rollout split :func:`hoisted_fsal_functions`,
  :func:`first_stage_function`, :func:`plant_step_function`, and
  :func:`native_functions`, the list the C driver is generated from.

The integrator
--------------
The inner attitude loop is stiff: ``beta_dot`` relaxes at about 2860 1/s
while every other mode is slower than about 10 1/s.  The scheme is a
second-order exponential Runge-Kutta method (ETD2RK of Cox and Matthews) with
the linear part ``-lambda beta_dot`` of the beta equation treated exactly
(lambda by saturation regime, frozen over the step, taken from the Jacobian of
the modal right-hand side: :func:`coopctl.plants.rod.closed_loop.attitude_relaxation_rate`)
and Heun's method on the other states.  It is L-stable in the stiff mode, so
steps of a few ms are accurate where explicit schemes need less than 1 ms.
Ground contact is a projection after each stage (no bounce).
:mod:`coopctl.native` generates the integrator's functions to C with the
rollout driver, and :mod:`coopctl.rollout` calls them (on CasADi's VM when no
compiler is available).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import casadi as ca
import numpy as np

# the sizes of the compiled functions' arguments (state, reference, model, controller and constraint
# vectors, margins) are re-exported: the rollouts read them from the kernel they run, not from a plant
from .plants.rod.closed_loop import CERTIFICATE_BOX, N_PC, N_PM, N_REF, N_STATE, dynamics, symbols
from .plants.rod.constraints import N_CONSTRAINTS, N_PK, margins_expr
from .plants.rod.control_laws import CONTROLLER_PARAM_NAMES, THRUST_LAWS
from .plants.rod.model import IA, IAD, IB, IBD, II, IX, IXD, accelerations, input_map
from .spec import ConfigError

__all__ = [
    "N_STATE", "N_REF", "N_PM", "N_PC", "N_PK", "N_CONSTRAINTS",
    "SUBSTEPS", "CERT_FIRST_STEPS", "SIGNAL_NAMES", "OUTER_STATES",
    "closed_loop_rhs", "closed_loop_rhs_jacobian_function", "reference_rhs_function", "signal_function",
    "beta_d_function",
    "sampled_functions",
    "margin_function", "margins_named_function",
    "linearization_function", "state_linearization_function", "margin_jacobian_function",
    "mapped_margin_jacobian_function", "BRANCH_MARGIN_NAMES", "branch_margins_function",
    "branch_values_function",
    "rest_function", "rest_integral_function", "rest_batch_function",
    "outer_loop_functions", "sampled_jacobian_functions",
    "step_function", "hoisted_fsal_functions", "first_stage_function", "plant_step_function",
    "native_functions",
    "PlantKernel", "RK4_STEP_BOUND", "RK4_MAX_SUBSTEPS", "rod_kernel", "plant_kernel", "run_kernel", "rk4_substeps",
    "rk4_functions", "has_certificate",
]


# the closed loop and its signals ------------------------------------------------------------------

SIGNAL_NAMES = ("u1", "u2", "u3", "f_t", "beta_d", "theta_d")
"""The controller signals of :func:`signal_function`, in order."""


@functools.lru_cache(maxsize=1)
def closed_loop_rhs() -> ca.Function:
    """``f(s[7], v[2], pm[15], pc[14]) -> s_dot[7]``: the closed loop with ground contact."""
    y = symbols()
    return ca.Function("closed_loop_rhs", [y.s, y.v, y.pm, y.pc], [y.rhs],
                       ["s", "v", "pm", "pc"], ["s_dot"])


@functools.lru_cache(maxsize=1)
def closed_loop_rhs_jacobian_function() -> ca.Function:
    """``(s, v, pm, pc) -> d s_dot / d s [7x7]`` of :func:`closed_loop_rhs`, with ground contact.

    For the implicit reference integrator (scipy's Radau), which integrates the
    contact model itself; the governors and the analysis linearize the free
    loop (:func:`linearization_function`).
    """
    y = symbols()
    return ca.Function("cl_rhs_jacobian", [y.s, y.v, y.pm, y.pc], [ca.jacobian(y.rhs, y.s)])


@functools.lru_cache(maxsize=1)
def reference_rhs_function() -> ca.Function:
    """``(s, v, pm, pc) -> (s_dot[7], d s_dot / d s [7x7], dense)``: :func:`closed_loop_rhs` and
    :func:`closed_loop_rhs_jacobian_function` in one function, for the native layer (the reference
    integrator's right-hand side, compiled: a CasADi-VM call costs about 65 us)."""
    y = symbols()
    outs = ca.cse([ca.densify(y.rhs), ca.densify(ca.jacobian(y.rhs, y.s))])
    return ca.Function("coop_rhs", [y.s, y.v, y.pm, y.pc], outs)


@functools.lru_cache(maxsize=1)
def signal_function() -> ca.Function:
    """``(s, v, pm, pc) -> signals[6]``: the controller's signals in :data:`SIGNAL_NAMES` order."""
    y = symbols()
    return ca.Function("signals", [y.s, y.v, y.pm, y.pc], [ca.vertcat(*[y.signals[n] for n in SIGNAL_NAMES])])


@functools.lru_cache(maxsize=1)
def beta_d_function() -> ca.Function:
    """``(s, v, pm, pc) -> beta_d``: the attitude the controller commands (it does not depend on beta)."""
    y = symbols()
    return ca.Function("beta_d", [y.s, y.v, y.pm, y.pc], [y.signals["beta_d"]])


@functools.lru_cache(maxsize=1)
def sampled_functions() -> tuple[ca.Function, ca.Function]:
    """For a sampled controller: ``controller(s, v, pm, pc) -> w[4]`` and ``plant(s, w, pm) -> s_dot[7]``.

    ``w = (u1 [N], u2 [N m], u3 [N], integral rate [rad])`` are the applied
    (saturated) inputs and the controller's integrator input, held between samples.
    """
    y = symbols()
    sig = y.signals
    w = ca.SX.sym("w", 4)
    # the held inputs act through the same input map as the continuous controller's
    force_x, torque = input_map(y.s, w[0], w[2], y.pm)
    ctrl = ca.Function("coop_ctrl", [y.s, y.v, y.pm, y.pc],
                       [ca.vertcat(sig["u1"], sig["u2"], sig["u3"], sig["integral_rate"])])
    plant = ca.Function("coop_plant", [y.s, w, y.pm], [dynamics(y.s, force_x, torque, w[1], w[3], y.pm)])
    return ctrl, plant


# the constraint margins -------------------------------------------------------------------------

@functools.lru_cache(maxsize=1)
def margin_function() -> ca.Function:
    """``(s, v, pm, pc, pk) -> margins[8]``: the constraint set's margins
    (:func:`coopctl.plants.rod.constraints.margins_expr`)."""
    y = symbols()
    pk = ca.SX.sym("pk", N_PK)
    return ca.Function("margins", [y.s, y.v, y.pm, y.pc, pk], [margins_expr(y.s, y.signals, y.pm, pk)])


@functools.lru_cache(maxsize=1)
def margins_named_function() -> ca.Function:
    """:func:`margin_function` under the name the native layer calls (``coop_margins``)."""
    f = margin_function()
    return ca.Function("coop_margins", f.sx_in(), f.call(f.sx_in()))


# the linearization --------------------------------------------------------------------------------

@functools.lru_cache(maxsize=1)
def linearization_function() -> ca.Function:
    """``(s, v, pm, pc, pk) -> (A[7x7], B[7x2], f[7], g[8], Gs[8x7], Gv[8x2])``, all dense: the linearization.

    The free closed loop (no ground contact; the feedforward law on its
    regular, unsaturated branch, which also covers theta_bar = 0) and the
    constraint margins with their Jacobians.  The project's one linearization:
    the MPC calls it compiled at every period (:class:`coopctl.rollout.Linearizer`),
    the ERG, :func:`coopctl.plants.rod.equilibria.jacobians` and the analysis call its
    halves :func:`state_linearization_function` and :func:`margin_jacobian_function`.
    """
    y = symbols()
    pk = ca.SX.sym("pk", N_PK)
    g = margins_expr(y.s, y.signals, y.pm, pk)
    outs = [ca.jacobian(y.rhs_free, y.s), ca.jacobian(y.rhs_free, y.v), y.rhs_free,
            g, ca.jacobian(g, y.s), ca.jacobian(g, y.v)]
    outs = ca.cse([ca.densify(o) for o in outs])
    return ca.Function("coop_lin", [y.s, y.v, y.pm, y.pc, pk], outs)


def _linearization_outputs() -> tuple[list[ca.SX], list[ca.SX]]:
    # the inputs and output expressions of the one linearization: its halves are
    # these expressions, not a second derivation of the model
    lin = linearization_function()
    ins = lin.sx_in()
    return ins, lin.call(ins)


@functools.lru_cache(maxsize=1)
def state_linearization_function() -> ca.Function:
    """``(s, v, pm, pc) -> (A[7x7], B[7x2], f[7])``: the closed-loop half of :func:`linearization_function`.

    Its first three outputs, which do not depend on the constraint vector:
    for callers that linearize the loop without a constraint set (the
    equilibria's Jacobians, the ERG's Lyapunov matrices, the analysis).
    """
    (s, v, pm, pc, _), (A, B, f, *_) = _linearization_outputs()
    return ca.Function("coop_lin_state", [s, v, pm, pc], [A, B, f])


@functools.lru_cache(maxsize=1)
def margin_jacobian_function() -> ca.Function:
    """``(s, v, pm, pc, pk) -> (g[8], Gs[8x7], Gv[8x2])``: the margin half of :func:`linearization_function`."""
    ins, (*_, g, Gs, Gv) = _linearization_outputs()
    return ca.Function("margin_jacobian", ins, [g, Gs, Gv])


@functools.lru_cache(maxsize=4)
def mapped_margin_jacobian_function(n: int) -> ca.Function:
    """:func:`margin_jacobian_function` mapped over ``n`` states (columns); the outputs side by side."""
    return margin_jacobian_function().map(n)


# rest points under a mismatched controller -------------------------------------------------------

@functools.lru_cache(maxsize=1)
def rest_function() -> ca.Function:
    """``(alpha, z, v, pm, pc) -> (alpha_dd, d alpha_dd/d v_alpha, thrust_ratio, s_rest[7])`` at rest.

    The rest state at inclination ``alpha`` with integral state ``z``: x at
    x_a, every rate 0 and beta at the controller's beta_d (so u2 = 0).  Its
    alpha acceleration is zero exactly when the state is an equilibrium
    (x_dd = 0 holds by the UGV law's feed-forward, beta_dd = 0 by u2 = 0).
    beta_d does not depend on beta, so it is evaluated at beta = 0 first.
    """
    y = symbols()
    alpha, z = ca.SX.sym("alpha"), ca.SX.sym("z")
    base = ca.vertcat(y.v[0], 0, alpha, 0, 0, 0, z)
    beta_d = ca.substitute(y.signals["beta_d"], y.s, base)
    s_rest = ca.vertcat(y.v[0], 0, alpha, 0, beta_d, 0, z)
    acc = ca.substitute(y.rhs_free[IAD], y.s, s_rest)
    ratio = ca.substitute(y.signals["thrust_ratio"], y.s, s_rest)
    return ca.Function("rest", [alpha, z, y.v, y.pm, y.pc],
                       [acc, ca.jacobian(acc, y.v)[1], ratio, s_rest])


@functools.lru_cache(maxsize=1)
def rest_integral_function() -> ca.Function:
    """``(alpha, z, v, pm, pc) -> d alpha_dd / d z`` at rest (see :func:`rest_function`)."""
    y = symbols()
    alpha, z = ca.SX.sym("alpha"), ca.SX.sym("z")
    acc = rest_function()(alpha, z, y.v, y.pm, y.pc)[0]
    return ca.Function("rest_dz", [alpha, z, y.v, y.pm, y.pc], [ca.jacobian(acc, z)])


@functools.lru_cache(maxsize=1)
def rest_batch_function() -> ca.Function:
    """``(alpha, z, v, pm, pc, pk) -> (alpha_dd, d/dv_alpha, d/dz, thrust_ratio, margins[8])`` at rest.

    One point of :func:`rest_function` with its constraint margins; compiled
    into the native library (``coop_rest_batch`` evaluates it over arrays).
    """
    y = symbols()
    alpha, z = ca.SX.sym("alpha"), ca.SX.sym("z")
    pk = ca.SX.sym("pk", N_PK)
    acc, dacc, ratio, s_rest = rest_function()(alpha, z, y.v, y.pm, y.pc)
    g = margin_function()(s_rest, y.v, y.pm, y.pc, pk)
    dz = rest_integral_function()(alpha, z, y.v, y.pm, y.pc)
    outs = ca.cse([acc, dacc, dz, ratio, g])
    return ca.Function("coop_rest", [alpha, z, y.v, y.pm, y.pc, pk], outs)


# the stability analysis' loop splits -------------------------------------------------------------

OUTER_STATES = ("x", "x_dot", "alpha", "alpha_dot", "alpha_integral")
"""States of the outer loop (the ``z`` of :func:`outer_loop_functions`)."""


@functools.lru_cache(maxsize=1)
def outer_loop_functions() -> tuple[ca.Function, ca.Function]:
    """The outer loop with the attitude error as input, and the outer loop broken at f_t.

    Not the closed loop's linearization (:func:`linearization_function`): the
    small-gain argument of :mod:`coopctl.plants.rod.small_gain` needs the outer loop on its
    own, with the attitude loop cut out, so these linearize other systems.

    Returns
    -------
    outer_beta
        ``(z[5], beta_tilde, v, pm, pc) -> (A, B, C, D)``: states
        :data:`OUTER_STATES`, input the attitude error beta_tilde = beta - beta_d,
        output beta_d_dot.
    outer_ft
        ``(z[5], torque, v, pm, pc) -> (d z_dot/d z, d z_dot/d torque, d f_t/d z)``: the
        loop broken at the torque on the rod, attitude perfect.
    """
    y = symbols()
    b_err = ca.SX.sym("beta_tilde")
    z = ca.SX.sym("z", len(OUTER_STATES))
    beta_d = ca.substitute(y.signals["beta_d"], y.s, ca.vertcat(z[0], z[1], z[2], z[3], 0, 0, z[4]))
    s = ca.vertcat(z[0], z[1], z[2], z[3], beta_d + b_err, 0, z[4])
    sub = ca.Function("sub", [y.s, y.v, y.pm, y.pc], [y.rhs_free, y.signals["beta_d"]])
    rhs, bd = sub(s, y.v, y.pm, y.pc)
    zdot = ca.vertcat(rhs[IX], rhs[IXD], rhs[IA], rhs[IAD], rhs[II])
    # output beta_d_dot = d beta_d / dz * z_dot
    bd_dot = ca.jtimes(bd, z, zdot)
    lin_beta = ca.Function("outer_beta", [z, b_err, y.v, y.pm, y.pc],
                           [ca.jacobian(zdot, z), ca.jacobian(zdot, b_err),
                            ca.jacobian(bd_dot, z), ca.jacobian(bd_dot, b_err)])
    # loop broken at f_t: the torque on the rod becomes an input, attitude perfect.  The
    # feedback is the torque the controller commands on the rod at perfect attitude,
    # (L / L_hat) f_t on the unsaturated branch of either thrust law: with the
    # controller's own L_hat the loop gain then keeps the plant's L
    torque = ca.SX.sym("torque")
    s0 = ca.vertcat(z[0], z[1], z[2], z[3], beta_d, 0, z[4])
    f_t0, force_x0, u20 = ca.Function("sig0", [y.s, y.v, y.pm, y.pc], [y.signals["torque_alpha"],
                                                                        y.signals["force_x"],
                                                                        y.signals["u2"]])(s0, y.v, y.pm, y.pc)
    x_dd, a_dd, _ = accelerations(s0, force_x0, torque, u20, y.pm)
    zdot_open = ca.vertcat(z[1], x_dd, z[3], a_dd, rhs[II])
    zdot_open = ca.substitute(zdot_open, b_err, 0)
    # linearize the open loop where the closed loop sits: at the torque the controller
    # applies there (with torque = 0 instead, M(alpha)^-1 times the unbalanced gravity
    # torque would leak into d zdot / d alpha)
    jac_z, jac_torque = (ca.substitute(ca.jacobian(zdot_open, arg), torque, f_t0) for arg in (z, torque))
    lin_ft = ca.Function("outer_ft", [z, torque, y.v, y.pm, y.pc], [jac_z, jac_torque, ca.jacobian(f_t0, z)])
    return lin_beta, lin_ft


@functools.lru_cache(maxsize=1)
def sampled_jacobian_functions() -> tuple[ca.Function, ca.Function]:
    """``(s, w, pm) -> (d plant/d s, d plant/d w)`` and ``(s, v, pm, pc) -> (w, d w/d s)``.

    The sampled-data split of :func:`sampled_functions` (plant with held
    inputs, static controller), linearized separately for the zero-order-hold
    analysis: other systems than the continuous loop of
    :func:`linearization_function` (whose ``A`` is ``A_plant + B_plant K`` at
    the same point, off the ground).
    """
    ctrl, plant = sampled_functions()
    s, w = ca.SX.sym("s", N_STATE), ca.SX.sym("w", 4)
    v, pm, pc = ca.SX.sym("v", N_REF), ca.SX.sym("pm", N_PM), ca.SX.sym("pc", N_PC)
    f = plant(s, w, pm)
    u = ctrl(s, v, pm, pc)
    return (ca.Function("plant_jac", [s, w, pm], [ca.jacobian(f, s), ca.jacobian(f, w)]),
            ca.Function("ctrl_jac", [s, v, pm, pc], [u, ca.jacobian(u, s)]))


BRANCH_MARGIN_NAMES = ("alpha_above_0", "alpha_below_pi", "theta_request_above_-pi/2",
                       "theta_request_below_pi/2", "thrust_ratio_above_0", "thrust_ratio_below_1")
"""The margins of :func:`branch_margins_function`, in order."""


@functools.lru_cache(maxsize=1)
def branch_margins_function() -> ca.Function:
    """``(s, v, pm, pc) -> (h[6], dh/ds [6x7])``: how far the loop is from the branch boundaries of its outer loop.

    ``h > 0`` (:data:`BRANCH_MARGIN_NAMES`) where the rod is off the ground, the mapping's theta
    request is inside +-pi/2 and the thrust request inside [0, its limit]: there the outer loop
    is the smooth branch the linearization describes.  The early-termination certificate keeps its
    ellipsoid inside that region to first order, as it does for the constraint margins.  Not
    included: the attitude torque's and the UGV force's saturations (the torque request's
    gradient in beta_dot is large, so such a margin bound every equilibrium's ellipsoid and left
    no certificate in the paper's run: 27 of 73 accepted predictions uncertified, the rest 5x
    longer); the certificate's nonlinear checks cover them, as evidence, not proof.
    """
    y = symbols()
    sig = y.signals
    z, ratio = sig["theta_request"], sig["thrust_ratio"]
    h = ca.vertcat(y.s[IA], math.pi - y.s[IA], math.pi / 2 + z, math.pi / 2 - z, ratio, 1.0 - ratio)
    outs = ca.cse([ca.densify(h), ca.densify(ca.jacobian(h, y.s))])
    return ca.Function("coop_branch", [y.s, y.v, y.pm, y.pc], outs)


@functools.lru_cache(maxsize=1)
def branch_values_function() -> ca.Function:
    """``(s, v, pm, pc) -> h[6]``: :func:`branch_margins_function`'s values alone (the certificate's test points)."""
    f = branch_margins_function()
    ins = f.sx_in()
    return ca.Function("coop_branch_h", ins, [f.call(ins)[0]])


# the compiled rollout's integrator ---------------------------------------------------------------

SUBSTEPS = 16
"""Substeps of a step in which the torque saturation regime changes."""

CERT_FIRST_STEPS = 100
"""First step of a prediction at which its certificate is set up and entry can be seen (``COOP_CERT_FIRST``
of ``native/rollout.c``, generated from this): a horizon under the terminal condition must be longer."""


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
    """The pieces of a step: symbols, ``h``, ``pk``, the regime, the modal right-hand side and rate, the margins."""
    y = symbols()
    h = ca.SX.sym("h")
    pk = ca.SX.sym("pk", N_PK)
    regime = ca.Function("regime", [y.s, y.v, y.pm, y.pc], [y.u2_regime])
    f = ca.Function("f", [y.s, y.v, y.pm, y.pc, y.mode], [y.rhs_modal, y.fast_rate_modal])
    return y, h, pk, regime, f, margin_function()


def _advance(s0: ca.SX, mode: ca.SX, f0: ca.SX, lam: ca.SX,
             phi_by_regime: bool = False) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
    """ETD2RK from s0 in the regime ``mode`` with ``f0, lam = f(s0, mode)``: (s1, margins, switched, regime(s1)).

    With ``phi_by_regime`` the phi functions are those of the regime's rate written from the
    parameters (lambda takes one value unsaturated and one saturated), selected by ``mode``: the same
    numbers as from ``lam`` (the same operations on the same values), but free of the state, so
    that :func:`hoisted_fsal_functions` computes them once per rollout.
    """
    y, h, pk, regime, f, gfun = _scheme()
    if phi_by_regime:
        free = _phi(ca.substitute(y.fast_rate_modal, y.mode, ca.SX(0.0)) * h)
        saturated = _phi(ca.substitute(y.fast_rate_modal, y.mode, ca.SX(1.0)) * h)
        phi1, phi2, phi3 = (ca.if_else(mode == 0, a, b) for a, b in zip(free, saturated, strict=True))
    else:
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


def _fsal_graph(law: str | None, phi_by_regime: bool) -> tuple[list[ca.SX], list[ca.SX]]:
    """The FSAL step's inputs ``(s, v, pm, pc, pk, h, f0, lam, mode)`` and outputs, for ``law`` (or either).

    The FSAL step: :func:`step_function` with its first stage passed in and the next step's handed out
    ("first same as last"): ``(s, v, pm, pc, pk, h, f0[7], lam, mode) -> (s_next[7], margins[8],
    switched, f_next[7], lam_next, mode_next)``, the numbers :func:`step_function`'s, bit for bit.
    With ``law`` specialized to that thrust law.  :func:`hoisted_fsal_functions` splits it;
    ``phi_by_regime`` as in :func:`_advance`.
    """
    y, h, pk, regime, f, gfun = _scheme()
    s0 = ca.SX.sym("s0", N_STATE)
    f0 = ca.SX.sym("f0", N_STATE)
    lam = ca.SX.sym("lam")
    mode = ca.SX.sym("mode")
    s1, g, switched, mode1 = _advance(s0, mode, f0, lam, phi_by_regime)
    f1, lam1 = f(s1, y.v, y.pm, y.pc, mode1)
    outs = [s1, g, switched, f1, lam1, mode1]
    if law is not None:
        if law not in THRUST_LAWS:
            raise ValueError(f"law = {law!r}: allowed one of {THRUST_LAWS}")
        # the law's flag as a constant: CasADi folds the other law's branches away (for the feedforward
        # law 579 instructions instead of 635, two sines fewer a step); the chosen branch's numbers are
        # those of the general function
        flag = y.pc[CONTROLLER_PARAM_NAMES.index("feedforward")]
        outs = ca.substitute(outs, [flag], [ca.SX(1.0 if law == "feedforward" else 0.0)])
    return [s0, y.v, y.pm, y.pc, pk, h, f0, lam, mode], outs


@functools.lru_cache(maxsize=2)
def hoisted_fsal_functions(law: str) -> tuple[ca.Function, ca.Function]:
    """The FSAL step (:func:`_fsal_graph`) for ``law`` split into what a rollout computes once and what each step does.

    A rollout holds ``v, pm, pc, pk`` and ``h``; about a seventh of a step's instructions depend on
    them only (gamma's arctan, the phi functions of the stiff rate with their exponential, the
    quotients of parameters: for the feedforward law 499 instructions a step instead of 579, one
    arctan, the exponential and 16 divisions fewer).  CasADi's ``extract_parametric`` cuts those out of the expression
    graph: ``pre(v, pm, pc, pk, h) -> q`` computes them, and ``step(s, v, pm, pc, pk, h, f0, lam, mode, q)``
    is the FSAL step with them read from ``q``.  The same operations on the same values: the
    numbers are the unsplit FSAL step's, bit for bit, for every input whose ``lam`` is the
    stiff rate of ``mode``, as the driver's always are (both come from :func:`first_stage_function`
    or the previous step): the phi functions are taken by ``mode`` from the rates written from the
    parameters, and ``lam`` itself enters only the rest of the step.

    Returns
    -------
    (pre, step)
        ``coop_pre_<law>`` and ``coop_fsal_<law>``; ``q`` has ``pre.size1_out(0)`` entries.
    """
    if law not in THRUST_LAWS:  # (None, which _fsal_graph allows, has no hoisted form)
        raise ValueError(f"law = {law!r}: allowed one of {THRUST_LAWS}")
    ins, outs = _fsal_graph(law, phi_by_regime=True)
    held = ins[1:6]  # v, pm, pc, pk, h
    # common subexpressions first: a parametric part written twice would be cut out once and kept once
    outs, extracted, parametric = ca.extract_parametric(ca.cse(outs), held)
    q = ca.vcat(extracted)
    pre = ca.Function(f"coop_pre_{law}", held, [ca.vcat(parametric)], ["v", "pm", "pc", "pk", "h"], ["q"])
    step = ca.Function(f"coop_fsal_{law}", [*ins, q], ca.cse(outs))
    return pre, step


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
    g = margin_function()(s1, y.v, y.pm, y.pc, pk)
    s1, g = ca.cse([s1, g])
    return ca.Function("coop_plant_step", [s0, w, y.v, y.pm, y.pc, pk, h], [s1, g])


def native_functions() -> tuple[ca.Function, ...]:
    """The functions the C driver calls, in code-generation order.

    ``coop_step`` comes first: its body is ``casadi_f0`` of the generated
    file, which the C export compares against its own copy.
    """
    ctrl, _ = sampled_functions()
    beta_d = beta_d_function()
    pre_ff, fsal_ff = hoisted_fsal_functions("feedforward")
    pre_nominal, fsal_nominal = hoisted_fsal_functions("nominal")
    return (step_function(), ctrl, plant_step_function(), linearization_function(), rest_batch_function(),
            margins_named_function(), fsal_ff, first_stage_function(), reference_rhs_function(), fsal_nominal,
            ca.Function("coop_beta_d", beta_d.sx_in(), beta_d.call(beta_d.sx_in())), branch_margins_function(),
            branch_values_function(), pre_ff, pre_nominal)


# the kernel of a run's plant ---------------------------------------------------------------------

RK4_STEP_BOUND = 0.2
"""The largest ``|lambda| h_sub`` the general integrator allows (lambda the fastest eigenvalue of the
closed loop's linearization, ``h_sub`` its substep).  Stability needs only 2.6 (the left half-disk
``|z| <= 2.6`` lies inside RK4's stability region); accuracy needs less: a mode's error per substep is
about ``|z|^5 / 120`` of its size, 3e-6 at 0.2, so a lightly damped mode keeps its phase to about
``1.3e-5 |lambda| T`` over a time ``T`` (at 1.0 it drifted by 0.1 of its amplitude over 80 periods)."""

RK4_MAX_SUBSTEPS = 64
"""The most substeps a step of the general integrator may take.  They are unrolled in the generated
code (its size grows with them); a stiffer plant or a longer step is refused: shorten the steps, or the
plant needs a stiff-mode hint and a scheme for it (the rod's exponential integrator)."""


@dataclasses.dataclass(frozen=True, eq=False)
class PlantKernel:
    """The compiled layer's view of one plant: its generated functions, their sizes and constants.

    :func:`coopctl.native.generated_source` generates the C driver from it (the functions of
    :attr:`functions` under the names the driver calls, the ``COOP_*`` sizes from the others), so
    the compile cache, keyed by that source, holds one library per plant kernel.

    Attributes
    ----------
    plant
        The plant's name (:attr:`coopctl.plants.Plant.name`).
    integrator
        ``"etd2rk"`` (the rod's exponential integrator, its stiff mode exact) or ``"rk4"`` (the
        general explicit integrator of :func:`rk4_functions`).
    functions
        The 15 ``casadi.Function`` objects the driver calls, in :func:`native_functions` order.
    n_state, n_ref, n_pm, n_pc, n_pk, n_constraints
        The sizes of ``s`` (n,), ``v`` (m,), ``pm``, ``pc``, ``pk`` and the margins.
    substeps
        ``COOP_SUB``: the rod's substeps of a step in which its regime changes (:data:`SUBSTEPS`); for
        RK4 the substeps every step takes (:func:`rk4_substeps`).
    certificate_box
        The terminal condition's box (the plant's hint), or ``None``: then no certificate is generated
        and the terminal condition is refused (:attr:`certifies` is false).
    law_index, integral_index
        Indices in ``pc`` of the rod's thrust-law flag and integral gain (``COOP_PC_FF``,
        ``COOP_PC_KI``); ``None`` for a plant without them.
    """

    plant: str
    integrator: str
    functions: tuple
    n_state: int
    n_ref: int
    n_pm: int
    n_pc: int
    n_pk: int
    n_constraints: int
    substeps: int
    certificate_box: tuple[float, ...] | None
    law_index: int | None
    integral_index: int | None

    @property
    def certifies(self) -> bool:
        """Whether the compiled terminal condition (``native/certificate.c``) exists for this plant: the
        rod's only, whose certificate is written for its six fed-back states and attitude guess."""
        return self.integrator == "etd2rk" and self.certificate_box is not None


@functools.lru_cache(maxsize=1)
def rod_kernel() -> PlantKernel:
    """The rod's kernel: :func:`native_functions` (the ETD2RK step) and the rod's sizes and certificate box."""
    return PlantKernel(plant="rod", integrator="etd2rk", functions=native_functions(), n_state=N_STATE,
                       n_ref=N_REF, n_pm=N_PM, n_pc=N_PC, n_pk=N_PK, n_constraints=N_CONSTRAINTS,
                       substeps=SUBSTEPS, certificate_box=tuple(CERTIFICATE_BOX),
                       law_index=CONTROLLER_PARAM_NAMES.index("feedforward"),
                       integral_index=CONTROLLER_PARAM_NAMES.index("k_i"))


@functools.lru_cache(maxsize=8)
def _rod_kernel_with_box(box: tuple[float, ...]) -> PlantKernel:
    """:func:`rod_kernel` with another certificate box (a rod variant's hint; six half-widths)."""
    if len(box) != len(CERTIFICATE_BOX):
        raise ConfigError(f"certificate_box = {box!r}: allowed {len(CERTIFICATE_BOX)} half-widths, one per fed-back "
                          "state of the rod's certificate")
    return dataclasses.replace(rod_kernel(), certificate_box=box)


def _plant_functions(plant) -> tuple[ca.Function, ca.Function]:
    """The plant's closed loop ``(s, v, pm, pc) -> s_dot`` and margins ``(s, v, pm, pc, pk) -> g``, checked."""
    f, g = plant.closed_loop(), plant.margins()
    for what, fun, n_in in (("closed_loop()", f, 4), ("margins()", g, 5)):
        if not isinstance(fun, ca.Function) or fun.n_in() != n_in or fun.n_out() != 1:
            raise ConfigError(f"plant.kind = {plant.name!r}: its {what} must return a casadi.Function with {n_in} "
                              f"inputs and one output, got {type(fun).__name__}")
    n = len(plant.states)
    if f.size1_in(0) != n or f.size1_out(0) != n or f.size1_in(1) != len(plant.references):
        raise ConfigError(f"plant.kind = {plant.name!r}: closed_loop() maps s[{f.size1_in(0)}], v[{f.size1_in(1)}] "
                          f"to s_dot[{f.size1_out(0)}]; allowed s and s_dot of its {n} states, v of its "
                          f"{len(plant.references)} references")
    if g.size1_out(0) != len(plant.constraint_names):
        raise ConfigError(f"plant.kind = {plant.name!r}: margins() returns {g.size1_out(0)} margins; allowed one per "
                          f"constraint_names entry ({len(plant.constraint_names)})")
    return f, g


def rk4_substeps(plant, v, params, h: float) -> int:
    """The substeps of one RK4 step of length ``h`` [s]: ``ceil(|lambda_max| h / RK4_STEP_BOUND)``, at least 1.

    ``lambda_max`` is the closed loop's fastest eigenvalue, of its Jacobian ``d s_dot / d s`` (n, n) at
    the steady state of the reference ``v`` (m,) for the loop ``params``
    (:class:`coopctl.params.ClosedLoopParams`).  Exact for a linear plant; for a nonlinear one the
    linearization at that equilibrium (a stiffer region elsewhere is not seen: give such a plant a
    stiff-mode hint).

    Raises
    ------
    ConfigError
        Naming the plant and the steps' keys, when more than :data:`RK4_MAX_SUBSTEPS` would be needed; naming
        the plant, when the Jacobian is not finite.
    """
    f, _ = _plant_functions(plant)
    s = ca.SX.sym("s", f.size1_in(0))
    rest = f.sx_in()[1:]
    jac = ca.Function("coop_jac", [s, *rest], [ca.jacobian(f(s, *rest), s)])
    v = np.asarray(v, dtype=float)
    s_bar = np.asarray(plant.steady_state(v, params.model, params.controller, params.estimate,
                                          vectors=(params.pm, params.pc)), dtype=float)
    A = np.asarray(jac(s_bar, v, params.pm, params.pc), dtype=float)
    if not np.isfinite(A).all():
        raise ConfigError(f"plant.kind = {plant.name!r}: the closed loop's Jacobian at the steady state of v = "
                          f"{v.tolist()} is not finite")
    rate = float(np.abs(np.linalg.eigvals(A)).max()) if A.size else 0.0
    m = max(1, math.ceil(rate * float(h) / RK4_STEP_BOUND - 1e-12))
    if m > RK4_MAX_SUBSTEPS:
        raise ConfigError(f"plant.kind = {plant.name!r}: its fastest mode ({rate:.3g} 1/s) needs {m} RK4 substeps of a "
                          f"{h:g} s step (allowed at most {RK4_MAX_SUBSTEPS}); shorten simulation.step and "
                          "governor.prediction_step")
    return m


def rk4_functions(plant, substeps: int) -> tuple[ca.Function, ...]:
    """The driver's 15 functions for a plant without a stiff-mode hint: RK4 in ``substeps`` substeps a step.

    The same names, inputs and outputs as :func:`native_functions` (the C driver calls them alike):
    ``coop_step``, ``coop_fsal_*`` (both laws the same step: ``f0`` is the first stage, ``lam`` and
    ``mode`` are 0, ``switched`` is 0, so the driver never redoes a step), ``coop_first``,
    ``coop_margins``, ``coop_lin`` (the closed loop's and the margins' Jacobians), ``coop_rhs`` (the
    reference integrator's right-hand side and Jacobian).  What the plant does not have is generated as
    NaN (the rod's rest points, attitude guess and branch margins, the sampled split ``coop_ctrl`` and
    ``coop_plant_step``): the configuration refuses what would call them (the terminal condition,
    sampled runs), and a NaN margin counts as a violation if anything did.
    """
    f, gfun = _plant_functions(plant)
    n, m = f.size1_in(0), f.size1_in(1)
    npm, npc = f.size1_in(2), f.size1_in(3)
    npk = gfun.size1_in(4)
    ng = gfun.size1_out(0)
    s, v = ca.SX.sym("s", n), ca.SX.sym("v", m)
    pm, pc, pk = ca.SX.sym("pm", npm), ca.SX.sym("pc", npc), ca.SX.sym("pk", npk)
    h = ca.SX.sym("h")
    nan = ca.SX(float("nan"))

    def rhs(x):
        return f(x, v, pm, pc)

    def advance(x, k1):
        hs = h / substeps
        for i in range(substeps):
            k1 = rhs(x) if i > 0 else k1
            k2 = rhs(x + 0.5 * hs * k1)
            k3 = rhs(x + 0.5 * hs * k2)
            k4 = rhs(x + hs * k3)
            x = x + hs / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return x

    f0_s = rhs(s)
    s1 = advance(s, f0_s)
    g1, g0 = gfun(s1, v, pm, pc, pk), gfun(s, v, pm, pc, pk)
    step = ca.Function("coop_step", [s, v, pm, pc, pk, h], ca.cse([s1, g1, ca.SX(0.0), g0]),
                       ["s", "v", "pm", "pc", "pk", "h"], ["s_next", "margins", "switched", "margins_start"])
    f0, lam, mode = ca.SX.sym("f0", n), ca.SX.sym("lam"), ca.SX.sym("mode")
    q = ca.SX.sym("q", 1)
    s1f = advance(s, f0)
    fsal_outs = ca.cse([s1f, gfun(s1f, v, pm, pc, pk), ca.SX(0.0), rhs(s1f), ca.SX(0.0), ca.SX(0.0)])
    fsal = [ca.Function(f"coop_fsal_{law}", [s, v, pm, pc, pk, h, f0, lam, mode, q], fsal_outs)
            for law in ("feedforward", "nominal")]
    pre = [ca.Function(f"coop_pre_{law}", [v, pm, pc, pk, h], [ca.SX(0.0)], ["v", "pm", "pc", "pk", "h"], ["q"])
           for law in ("feedforward", "nominal")]
    first = ca.Function("coop_first", [s, v, pm, pc], ca.cse([f0_s, ca.SX(0.0), ca.SX(0.0)]))
    w = ca.SX.sym("w", 4)  # the driver's held command has 4 values (the sampled split: not generated)
    ctrl = ca.Function("coop_ctrl", [s, v, pm, pc], [ca.repmat(nan, 4, 1)])
    pstep = ca.Function("coop_plant_step", [s, w, v, pm, pc, pk, h], [ca.repmat(nan, n, 1), ca.repmat(nan, ng, 1)])
    g = gfun(s, v, pm, pc, pk)
    rhs_s = rhs(s)
    lin = ca.Function("coop_lin", [s, v, pm, pc, pk],
                      ca.cse([ca.densify(o) for o in (ca.jacobian(rhs_s, s), ca.jacobian(rhs_s, v), rhs_s, g,
                                                      ca.jacobian(g, s), ca.jacobian(g, v))]))
    alpha, z = ca.SX.sym("alpha"), ca.SX.sym("z")
    v2 = ca.SX.sym("v", 2)  # batch.c's rest points stride their references by 2 (the rod's): not generated
    rest = ca.Function("coop_rest", [alpha, z, v2, pm, pc, pk], [nan, nan, nan, nan, ca.repmat(nan, ng, 1)])
    marg = ca.Function("coop_margins", [s, v, pm, pc, pk], [g])
    ref = ca.Function("coop_rhs", [s, v, pm, pc], ca.cse([ca.densify(rhs_s), ca.densify(ca.jacobian(rhs_s, s))]))
    beta_d = ca.Function("coop_beta_d", [s, v, pm, pc], [nan])
    branch = ca.Function("coop_branch", [s, v, pm, pc], [ca.SX(1.0), ca.SX(1, n)])
    branch_h = ca.Function("coop_branch_h", [s, v, pm, pc], [ca.SX(1.0)])
    return (step, ctrl, pstep, lin, rest, marg, fsal[0], first, ref, fsal[1], beta_d, branch, branch_h,
            pre[0], pre[1])


@functools.lru_cache(maxsize=32)
def _rk4_kernel(plant, substeps: int) -> PlantKernel:
    f, g = _plant_functions(plant)
    return PlantKernel(plant=plant.name, integrator="rk4", functions=rk4_functions(plant, substeps),
                       n_state=f.size1_in(0), n_ref=f.size1_in(1), n_pm=f.size1_in(2), n_pc=f.size1_in(3),
                       n_pk=g.size1_in(4), n_constraints=g.size1_out(0), substeps=substeps,
                       certificate_box=None, law_index=None, integral_index=None)


def has_certificate(plant) -> bool:
    """Whether the plant class's kernel has the compiled terminal condition (:attr:`PlantKernel.certifies`):
    the rod's closed loop only (``None``, the default plant, included).  Cheap: nothing is generated."""
    return plant is None or plant.closed_loop() is closed_loop_rhs()


def plant_kernel(plant=None, substeps: int = 1) -> PlantKernel:
    """The kernel of a plant class (:class:`coopctl.plants.Plant`); ``None``: the rod's.

    A plant whose closed loop is the rod's (:func:`closed_loop_rhs`) gets :func:`rod_kernel`, its
    exponential integrator and certificate, the box its own hint (``substeps`` ignored); a plant without
    a stiff-mode hint the general RK4 kernel (:func:`rk4_functions`) in ``substeps`` substeps a step,
    built once per plant and count.

    Raises
    ------
    ConfigError
        Naming the plant: a stiff-mode hint on another closed loop than the rod's (the exponential
        integrator is written for the rod's attitude mode), or a closed loop or margins of the wrong form.
    """
    if has_certificate(plant):
        box = None if plant is None else plant.certificate_box
        if box is None or tuple(map(float, box)) == rod_kernel().certificate_box:
            return rod_kernel()
        return _rod_kernel_with_box(tuple(map(float, box)))
    if plant.stiff_state is not None:
        raise ConfigError(f"plant.kind = {plant.name!r}: stiff_state = {plant.stiff_state!r}, but the exponential "
                          "integrator is the rod's (its attitude mode); allowed stiff_state = None (the general RK4 "
                          "integrator)")
    return _rk4_kernel(plant, int(substeps))


def run_kernel(plant, params, h: float | None = None, v=None, scenarios=()) -> PlantKernel:
    """The kernel of a run: :func:`plant_kernel` with the RK4 substeps of the run's longest step.

    Parameters
    ----------
    plant
        The plant class (``None``: the rod's kernel).
    params
        The run's loop (:class:`coopctl.params.ClosedLoopParams`): its records, ``pm``, ``pc`` and its
        steps ``fine_step`` and ``prediction_step`` [s] (the longer sets the substeps; one library serves
        both).
    h
        Another step the caller takes [s] (a governor's prediction step outside a run), or ``None``.
    v
        The reference (m,) whose steady state is linearized; default the plant's default ``[reference]``.
    scenarios
        Other loops the kernel integrates too (a robust ensemble's scenarios,
        :class:`coopctl.params.ClosedLoopParams`): the substeps are the largest any of them needs, so a
        stiffer scenario is integrated as accurately as the nominal loop.
    """
    if has_certificate(plant):
        return plant_kernel(plant)
    if v is None:
        v = plant.Reference().vector()
    steps = [x for x in (params.fine_step, params.prediction_step, h) if x is not None]
    if not steps:
        raise ValueError("run_kernel: the loop has no integrator step (ClosedLoopParams.fine_step)")
    return plant_kernel(plant, max(rk4_substeps(plant, v, p, max(steps)) for p in (params, *scenarios)))
