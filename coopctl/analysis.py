"""Stability analysis with python-control: linearization, loop gains and margins, small gain.

Section "Stability Properties" of the paper shows local asymptotic stability
by a small-gain argument: the inner attitude loop has gain gamma_in from
beta_d_dot to beta_tilde (Lemma UAVAttitudeProposition), the outer loop has
gain gamma_out from beta_tilde to beta_d_dot (Lemma outerloopISS), and
gamma_in * gamma_out < 1 closes the argument (Theorem smallgainproposition).

Everything here derives from the single CasADi closed loop
(:mod:`coopctl.closed_loop`): the ``control`` systems are built from its
expressions and Jacobians, never from re-typed equations.  Two estimates of
gamma_out are given: the H-infinity norm of the outer loop linearized at the
equilibrium, and the paper's analytic bound (eq. ``gammaout``) with its free
choices made by the rule of :func:`analytic_bounds`.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import casadi as ca
import control
import numpy as np

from .closed_loop import closed_loop_rhs, symbols
from .config import Experiment
from .control_laws import CONTROLLER_PARAM_NAMES, ControllerParams, controller_vector
from .equilibria import check_attainable, equilibrium_state, jacobians
from .model import IA, IAD, IB, IBD, II, IX, IXD, ModelParams, accelerations, derived, mass_matrix

__all__ = [
    "closed_loop_system", "linearized_closed_loop", "eigenvalue_check", "inner_loop", "gamma_in",
    "outer_loop", "gamma_out_linearized", "loop_margins", "analytic_bounds", "gain_sweep", "analyze",
]


def _vectors(model: ModelParams, ctrl: ControllerParams) -> tuple[np.ndarray, np.ndarray]:
    return model.vector(), controller_vector(ctrl, model)


def closed_loop_system(model: ModelParams, ctrl: ControllerParams) -> control.NonlinearIOSystem:
    """The pre-stabilized closed loop as a ``control`` nonlinear system.

    States x, x_dot, alpha, alpha_dot, beta, beta_dot (plus alpha_integral
    when ``k_i > 0``); inputs the applied reference (x_a [m], alpha_a [rad]);
    outputs the states.
    """
    f = closed_loop_rhs()
    pm, pc = _vectors(model, ctrl)
    n = 7 if ctrl.k_i > 0 else 6

    def update(_t, x, u, _params):
        s = np.zeros(7)
        s[:n] = x
        return np.asarray(f(s, u, pm, pc)).ravel()[:n]

    names = ["x", "x_dot", "alpha", "alpha_dot", "beta", "beta_dot", "alpha_integral"][:n]
    return control.nlsys(update, None, inputs=["x_a", "alpha_a"], outputs=names, states=names,
                         name="closed_loop")


def linearized_closed_loop(v: np.ndarray, model: ModelParams, ctrl: ControllerParams) -> control.StateSpace:
    """Closed loop linearized at the equilibrium of ``v`` from the CasADi Jacobians.

    The feedforward law is linearized on its regular branch (torque = f_t),
    which is also what makes theta_bar = 0 (alpha_bar = pi/2) well defined.

    Raises
    ------
    coopctl.spec.ConfigError
        If alpha_a is outside the attainable interval (the message names it).
    """
    check_attainable(float(v[1]), model, "equilibrium alpha")
    A, B = jacobians(np.asarray(v, float), model, ctrl)
    n = A.shape[0]
    return control.ss(A, B, np.eye(n), np.zeros((n, 2)))


def eigenvalue_check(v: np.ndarray, model: ModelParams, ctrl: ControllerParams) -> dict[str, Any]:
    """Closed-loop eigenvalues from ``control.linearize`` beside those of the CasADi Jacobians.

    Returns
    -------
    dict
        ``eigenvalues`` (CasADi, sorted by real part), ``eigenvalues_control``,
        ``max_relative_difference`` and ``agrees`` (within 1e-5 relative).
        At the feedforward law's singular point the finite differences of
        ``control.linearize`` straddle the non-differentiable branch point and
        may disagree: the regular-branch Jacobian is the one reported.
    """
    lin = linearized_closed_loop(v, model, ctrl)
    xeq = equilibrium_state(np.asarray(v, float), model, ctrl)[: lin.nstates]
    numeric = control.linearize(closed_loop_system(model, ctrl), xeq, np.asarray(v, float), eps=1e-7)
    ev = _sorted(np.linalg.eigvals(lin.A))
    ev_c = _sorted(np.linalg.eigvals(numeric.A))
    rel = float(np.max(np.abs(ev - ev_c) / np.maximum(np.abs(ev), 1e-12)))
    return {"eigenvalues": ev, "eigenvalues_control": ev_c, "max_relative_difference": rel,
            "agrees": rel < 1e-5}


def _sorted(ev: np.ndarray) -> np.ndarray:
    return ev[np.lexsort((ev.imag, ev.real))]


def inner_loop(v: np.ndarray, model: ModelParams, ctrl: ControllerParams) -> control.StateSpace:
    """Attitude loop of eq. ``attitudedynamics`` (with friction), input beta_d_dot, output beta_tilde.

    States (beta_tilde, beta_dot): ``beta_tilde' = beta_dot - beta_d_dot`` and
    the beta_dot row of the closed-loop Jacobian, whose entries are
    ``-k_pbeta / I_a`` and ``-(k_vbeta + zeta_beta) / I_a``.
    """
    A, _ = jacobians(np.asarray(v, float), model, ctrl)
    a_b, a_bd = A[IBD, IB], A[IBD, IBD]
    return control.ss([[0.0, 1.0], [a_b, a_bd]], [[-1.0], [0.0]], [[1.0, 0.0]], [[0.0]], name="inner_loop")


def gamma_in(v: np.ndarray, model: ModelParams, ctrl: ControllerParams) -> float:
    """H-infinity norm of :func:`inner_loop` (dimensionless, s)."""
    return float(control.norm(inner_loop(v, model, ctrl), p="inf", tol=1e-9))


def gamma_in_closed_form(model: ModelParams, ctrl: ControllerParams) -> float:
    """Closed form of gamma_in: ``sup_w |(I_a jw + c) / (k_p - I_a w^2 + c jw)|``, c = k_vbeta + zeta_beta.

    The peak is at w = 0, ``c / k_p``, unless the loop is underdamped enough
    to resonate; then at the stationary point of ``|G(jw)|^2``.
    """
    Ia, kp, c = model.I_a, ctrl.k_pbeta, ctrl.k_vbeta + model.zeta_beta

    def mag2(w2: float) -> float:
        return (c**2 + Ia**2 * w2) / ((kp - Ia * w2) ** 2 + c**2 * w2)

    # d/dw2 of mag2 = 0  <=>  Ia^2 ((kp - Ia w2)^2 + c^2 w2) = (c^2 + Ia^2 w2)(-2 Ia (kp - Ia w2) + c^2)
    # a quadratic in w2: Ia^4 w2^2 + 2 Ia^2 c^2 w2 + (c^4 - 2 Ia kp c^2 - Ia^2 kp^2) = 0
    roots = np.roots([Ia**4, 2 * Ia**2 * c**2, c**4 - 2 * Ia * kp * c**2 - Ia**2 * kp**2])
    candidates = [0.0] + [float(r.real) for r in roots if abs(r.imag) < 1e-12 and r.real > 0]
    return math.sqrt(max(mag2(w2) for w2 in candidates))


@functools.lru_cache(maxsize=1)
def _outer_functions() -> tuple[ca.Function, ca.Function]:
    """Outer loop with the attitude error as input, and the loop broken at f_t."""
    y = symbols()
    b_err = ca.SX.sym("beta_tilde")
    z = ca.SX.sym("z", 5)  # x, x_dot, alpha, alpha_dot, alpha_integral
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
    # loop broken at f_t: the torque on the rod becomes an input, attitude perfect
    torque = ca.SX.sym("torque")
    s0 = ca.vertcat(z[0], z[1], z[2], z[3], beta_d, 0, z[4])
    f_t0, force_x0, u20 = ca.Function("sig0", [y.s, y.v, y.pm, y.pc], [y.signals["f_t"], y.signals["force_x"],
                                                                        y.signals["u2"]])(s0, y.v, y.pm, y.pc)
    x_dd, a_dd, _ = accelerations(s0, force_x0, torque, u20, y.pm)
    zdot_open = ca.vertcat(z[1], x_dd, z[3], a_dd, rhs[II])
    zdot_open = ca.substitute(zdot_open, b_err, 0)
    lin_ft = ca.Function("outer_ft", [z, torque, y.v, y.pm, y.pc],
                         [ca.jacobian(zdot_open, z), ca.jacobian(zdot_open, torque), ca.jacobian(f_t0, z)])
    return lin_beta, lin_ft


def _z_equilibrium(v: np.ndarray, model: ModelParams, ctrl: ControllerParams) -> np.ndarray:
    s = equilibrium_state(np.asarray(v, float), model, ctrl)
    return np.array([s[IX], s[IXD], s[IA], s[IAD], s[II]])


def _keep(ctrl: ControllerParams) -> list[int]:
    return [0, 1, 2, 3, 4] if ctrl.k_i > 0 else [0, 1, 2, 3]


def outer_loop(v: np.ndarray, model: ModelParams, ctrl: ControllerParams) -> control.StateSpace:
    """Outer loop linearized at the equilibrium: input beta_tilde [rad], output beta_d_dot [rad/s].

    With the feedforward law (unsaturated) the rod dynamics do not depend on
    beta, so B = 0 and D = 0: gamma_out is trivially 0 there.
    """
    lin_beta, _ = _outer_functions()
    pm, pc = _vectors(model, ctrl)
    A, B, C, D = (np.asarray(m) for m in lin_beta(_z_equilibrium(v, model, ctrl), 0.0, v, pm, pc))
    k = _keep(ctrl)
    return control.ss(A[np.ix_(k, k)], B[k], C[:, k], D, name="outer_loop")


def gamma_out_linearized(v: np.ndarray, model: ModelParams, ctrl: ControllerParams) -> float:
    """H-infinity norm of :func:`outer_loop` (rad/s per rad)."""
    sys = outer_loop(v, model, ctrl)
    if not np.any(sys.B) and not np.any(sys.D):
        return 0.0
    return float(control.norm(sys, p="inf", tol=1e-9))


def loop_margins(v: np.ndarray, model: ModelParams, ctrl: ControllerParams) -> dict[str, dict[str, Any]]:
    """SISO gain and phase margins with ``control.stability_margins``.

    Inner loop broken at u2 (plant u2 -> (beta, beta_dot), controller
    u2 = -k_pbeta beta - k_vbeta beta_dot); outer loop broken at f_t (rod and
    UGV loop with the torque on the rod as input, attitude perfect; the
    controller's f_t as feedback).  Negative-feedback convention; an
    infinite margin is ``inf``.
    """
    pm, pc = _vectors(model, ctrl)
    A, _ = jacobians(np.asarray(v, float), model, ctrl)
    k_p = pc[CONTROLLER_PARAM_NAMES.index("k_pbeta")]
    k_v = pc[CONTROLLER_PARAM_NAMES.index("k_vbeta")]
    # plant of the inner loop from the model: beta_dd = (u2 - zeta_beta beta_dot) / I_a
    b_u2 = 1.0 / model.I_a
    a_fric = A[IBD, IBD] + k_v * b_u2
    inner = control.ss([[0.0, 1.0], [0.0, a_fric]], [[0.0], [b_u2]], [[k_p, k_v]], [[0.0]])
    _, lin_ft = _outer_functions()
    Ao, Bo, Ko = (np.asarray(m) for m in lin_ft(_z_equilibrium(v, model, ctrl), 0.0, v, pm, pc))
    k = _keep(ctrl)
    outer = control.ss(Ao[np.ix_(k, k)], Bo[k], -Ko[:, k], [[0.0]])
    out = {}
    for name, L in (("inner_u2", inner), ("outer_f_t", outer)):
        gm, pm_deg, _, wg, wp, _ = control.stability_margins(L)
        out[name] = {"gain_margin": float(gm), "phase_margin_deg": float(pm_deg),
                     "gain_crossover_rad_s": float(wp), "phase_crossover_rad_s": float(wg)}
    return out


def analytic_bounds(model: ModelParams, ctrl: ControllerParams, xi: float = 0.1,
                    gamma_p_fraction: float = 0.5, mu_fraction: float = 0.5,
                    q_fraction: float = 0.5) -> dict[str, Any]:
    """The paper's analytic quantities of Appendix ``outerloopISSproof``.

    Free choices, by rule: ``xi`` (restriction |theta_tilde| <= pi/2 - xi),
    gamma_p a fraction of its upper bound (eq. ``alpha``), mu a fraction of its
    upper bound (eq. ``mucond``), and theta_tilde_max,1 (eq. ``thetamax1``)
    evaluated at ``q_fraction * q_tilde_max,2``: at q_tilde_max,2 itself that
    formula gives 0, as the inequality is then tight.  lambda_M{M} and lambda_m{M} are taken over
    alpha in [0, pi]; k_c = M_a L bounds ||C q_dot|| / ||q_dot||^2.

    Returns
    -------
    dict
        ``gamma_p``, ``mu``, ``q_tilde_max``, ``theta_tilde_max``, ``rho``,
        ``gamma_out_bound`` and the intermediate quantities; ``valid`` is false
        when a restriction is empty (e.g. q_tilde_max <= 0 or mu has no room).
    """
    d = derived(model)
    L, g = model.L, model.g
    MaLg = d["M_a"] * L * g
    eig = np.array([np.linalg.eigvalsh(mass_matrix(a, model)) for a in np.linspace(0, math.pi, 181)])
    lam_M, lam_m = float(eig.max()), float(eig.min())
    k_c = d["M_a"] * L
    kpx, kvx, kpa, kva = ctrl.k_px, ctrl.k_vx, ctrl.k_palpha, ctrl.k_valpha
    lam_m_Kv = min(kvx, kva * math.sin(xi))
    lam_M_Kv = max(kvx, kva)
    lam_M_Kp = max(kpx, kpa)
    b, b_prime = 0.5 * kpa, kpa * math.sin(xi)
    gp_max = min(math.sqrt(2 * b / lam_M), 2 * b_prime / lam_M_Kv, lam_m_Kv / (2 * (k_c + 2 * lam_M)))
    gamma_p = gamma_p_fraction * gp_max
    p33 = 0.5 * lam_m_Kv - 2 * gamma_p * lam_M - gamma_p * k_c
    mu_max = min(p33, gamma_p * kpx - gamma_p**2 * kvx / 2, gamma_p * kpa - gamma_p**2 * kva / 2)
    mu = mu_fraction * mu_max
    q1 = 2 * gamma_p * kpx / (2 * mu + gamma_p**2 * kvx) - 1
    q2 = 2 * gamma_p * kpa / (2 * mu + gamma_p**2 * kva) - 1
    q_max = min(q1, q2)

    def acos_clip(x: float) -> float:
        return abs(math.acos(x)) if -1 <= x <= 1 else float("nan")

    q_used = q_fraction * q2
    th1 = acos_clip((kpa + mu) / (gamma_p * kpa / (1 + q_used) - gamma_p**2 * kva / 2 + kpa))
    th2 = math.pi / 2 - xi if p33 - mu > kpa else acos_clip((-p33) / kpa + (mu + kpa) / kpa)
    theta_max = min(th1, th2, math.pi / 2 - xi)
    delta_gain = 2 / math.pi + 2 * MaLg
    rho = gamma_p * math.sqrt(1 + mu**2) * delta_gain / mu if mu > 0 else float("inf")
    eps = ctrl.epsilon
    lam_qd = eps * (kpa + MaLg) + 1 + eps * kva * (k_c + lam_M_Kv) / lam_m
    lam_qt = eps * kva * lam_M_Kp / lam_m
    lam_d = eps * kva / lam_m
    gamma_out = (lam_qd + lam_qt) * rho + lam_d * delta_gain
    valid = bool(mu > 0 and q_max > 0 and math.isfinite(theta_max) and theta_max > 0)
    return {
        "xi": xi, "gamma_p_fraction": gamma_p_fraction, "mu_fraction": mu_fraction,
        "lambda_M_M": lam_M, "lambda_m_M": lam_m, "k_c": k_c, "gamma_p": gamma_p, "gamma_p_max": gp_max,
        "mu": mu, "mu_max": mu_max, "q_tilde_max": q_max, "q_fraction": q_fraction,
        "q_tilde_restriction": min(q_used, q1), "theta_tilde_max": theta_max, "rho": rho,
        "lambda_qdot": lam_qd, "lambda_qtilde": lam_qt, "lambda_delta": lam_d,
        "gamma_out_bound": gamma_out, "valid": valid,
    }


def gain_sweep(model: ModelParams, ctrl: ControllerParams, k_pbeta: np.ndarray,
               k_vbeta: np.ndarray) -> np.ndarray:
    """gamma_in over a grid of attitude gains, shape (len(k_vbeta), len(k_pbeta))."""
    out = np.empty((len(k_vbeta), len(k_pbeta)))
    for i, kv in enumerate(k_vbeta):
        for j, kp in enumerate(k_pbeta):
            c = ControllerParams(**{**ctrl.__dict__, "k_pbeta": float(kp), "k_vbeta": float(kv)})
            out[i, j] = gamma_in_closed_form(model, c)
    return out


def _pairs(ev: np.ndarray) -> list[list[float]]:
    return [[float(e.real), float(e.imag)] for e in ev]


def _inf(x: float) -> Any:
    return "inf" if math.isinf(x) else x


def analyze(exp: Experiment) -> dict[str, Any]:
    """The full report for an experiment's model, gains and reference as its equilibrium.

    Returns
    -------
    dict
        JSON-able: gamma_in (norm and closed form), gamma_out_linearized,
        gamma_out_bound, the products and verdicts, eigenvalues as [re, im]
        pairs, margins, the analytic quantities, and notes.
    """
    model, ctrl = exp.model, exp.controller
    v = exp.reference.vector()
    check_attainable(float(v[1]), model, "reference.alpha (the equilibrium analysed)")
    g_in = gamma_in(v, model, ctrl)
    g_out = gamma_out_linearized(v, model, ctrl)
    bounds = analytic_bounds(model, ctrl)
    eig = eigenvalue_check(v, model, ctrl)
    margins = loop_margins(v, model, ctrl)
    notes = []
    singular = ctrl.thrust_law == "feedforward" and abs(v[1] - math.pi / 2) < 1e-9
    if ctrl.thrust_law == "feedforward":
        notes.append("feedforward law: on its unsaturated branch the torque on the rod is f_t whatever beta, "
                     "so the linearized rod dynamics do not depend on beta_tilde and gamma_out_linearized = 0; "
                     "the linearized small-gain test holds trivially")
    if singular:
        notes.append("theta_bar = 0 (alpha_bar = pi/2): the feedforward law is 0/0 there; linearized on its "
                     "regular branch (torque = f_t)")
    if not eig["agrees"]:
        notes.append("control.linearize (finite differences) differs from the CasADi Jacobian by "
                     f"{eig['max_relative_difference']:.2e} relative; the regular-branch Jacobian is reported")
    if not bounds["valid"]:
        notes.append("the analytic restrictions are empty with these gains and choices (see bounds)")
    product_lin = g_in * g_out
    product_bound = g_in * bounds["gamma_out_bound"]
    for name, m in margins.items():
        margins[name] = {k: _inf(val) for k, val in m.items()}
    return {
        "equilibrium": {"x": float(v[0]), "alpha": float(v[1]), "T_max": model.T_max,
                        "thrust_law": ctrl.thrust_law},
        "gamma_in": g_in,
        "gamma_in_closed_form": gamma_in_closed_form(model, ctrl),
        "gamma_out_linearized": g_out,
        "gamma_out_bound": bounds["gamma_out_bound"],
        "small_gain_product_linearized": product_lin,
        "small_gain_product_bound": product_bound,
        "small_gain_holds_linearized": bool(product_lin < 1),
        "small_gain_holds_bound": bool(bounds["valid"] and product_bound < 1),
        "eigenvalues": _pairs(eig["eigenvalues"]),
        "eigenvalues_control_linearize": _pairs(eig["eigenvalues_control"]),
        "eigenvalue_relative_difference": eig["max_relative_difference"],
        "closed_loop_stable": bool(np.all(eig["eigenvalues"].real < 0)),
        "margins": margins,
        "bounds": bounds,
        "notes": notes,
    }
