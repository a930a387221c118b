"""Continuous small-gain analysis with python-control: linearization, loop gains and margins.

Section "Stability Properties" of the paper shows local asymptotic stability
by a small-gain argument: the inner attitude loop has gain gamma_in from
beta_d_dot to beta_tilde (Lemma UAVAttitudeProposition), the outer loop has
gain gamma_out from beta_tilde to beta_d_dot (Lemma outerloopISS), and
gamma_in * gamma_out < 1 closes the argument (Theorem smallgainproposition).

Everything here derives from the single CasADi closed loop
(:mod:`coopctl.plants.rod.closed_loop`): the ``control`` systems are built from its
expressions and Jacobians, never from re-typed equations.  The closed loop's
Jacobians are the project's one linearization
(:func:`coopctl.kernel.linearization_function`, through
:func:`coopctl.plants.rod.equilibria.jacobians`), the one the governors use; the outer-loop
and sampled-data splits are other systems, linearized by their own kernel
functions (:func:`coopctl.kernel.outer_loop_functions`; the sampled split's in
:mod:`coopctl.plants.rod.sampled`).  Two estimates of
gamma_out are given: the H-infinity norm of the outer loop linearized at the
equilibrium, and the paper's analytic bound (eq. (C.77), ``gammaout``) with its free
choices made by the rule of :func:`analytic_bounds`.
"""

from __future__ import annotations

import math
from typing import Any

import control
import numpy as np

from ...kernel import OUTER_STATES, closed_loop_rhs, outer_loop_functions
from ...params import loop_vectors
from .attainable import check_attainable
from .control_laws import ControllerParams
from .equilibria import equilibrium_state, jacobians
from .model import IA, IAD, IB, IBD, II, IX, IXD, STATE, ModelParams, derived, mass_matrix
from .sampled import sampled_loops

__all__ = [
    "closed_loop_system", "linearized_closed_loop", "eigenvalue_check", "inner_loop", "gamma_in",
    "gamma_in_closed_form", "outer_loop", "gamma_out_linearized", "loop_transfer_functions", "loop_margins",
    "delay_margin", "analytic_bounds", "gain_sweep",
]


def closed_loop_system(model: ModelParams, ctrl: ControllerParams,
                       estimate: ModelParams | None = None) -> control.NonlinearIOSystem:
    """The pre-stabilized closed loop as a ``control`` nonlinear system.

    States x, x_dot, alpha, alpha_dot, beta, beta_dot (plus alpha_integral
    when ``k_i > 0``); inputs the applied reference (x_a [m], alpha_a [rad]);
    outputs the states.  ``estimate`` is the controller's model (default: the plant).
    """
    f = closed_loop_rhs()
    pm, pc = loop_vectors(model, ctrl, estimate)
    n = ctrl.n_states

    def update(_t, x, u, _params):
        s = np.zeros(7)
        s[:n] = x
        return np.asarray(f(s, u, pm, pc)).ravel()[:n]

    names = list(STATE[:n])
    return control.nlsys(update, None, inputs=["x_a", "alpha_a"], outputs=names, states=names,
                         name="closed_loop")


def linearized_closed_loop(v: np.ndarray, model: ModelParams, ctrl: ControllerParams,
                           estimate: ModelParams | None = None) -> control.StateSpace:
    """Closed loop linearized at the equilibrium of ``v`` from the CasADi Jacobians.

    The feedforward law is linearized on its regular branch (torque = f_t),
    which is also what makes theta_bar = 0 (alpha_bar = pi/2) well defined.
    ``estimate`` is the controller's model (default: the plant); with a
    mismatch the equilibrium is the one the mismatched controller settles at.

    Raises
    ------
    coopctl.spec.ConfigError
        If alpha_a is outside the attainable interval (the message names it).
    """
    check_attainable(float(v[1]), model, "equilibrium alpha")
    A, B = jacobians(np.asarray(v, float), model, ctrl, estimate)
    n = A.shape[0]
    return control.ss(A, B, np.eye(n), np.zeros((n, 2)))


def eigenvalue_check(v: np.ndarray, model: ModelParams, ctrl: ControllerParams,
                     estimate: ModelParams | None = None) -> dict[str, Any]:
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
    lin = linearized_closed_loop(v, model, ctrl, estimate)
    xeq = equilibrium_state(np.asarray(v, float), model, ctrl, estimate)[: lin.nstates]
    numeric = control.linearize(closed_loop_system(model, ctrl, estimate), xeq, np.asarray(v, float), eps=1e-7)
    ev = _sorted(np.linalg.eigvals(lin.A))
    ev_c = _sorted(np.linalg.eigvals(numeric.A))
    rel = float(np.max(np.abs(ev - ev_c) / np.maximum(np.abs(ev), 1e-12)))
    return {"eigenvalues": ev, "eigenvalues_control": ev_c, "max_relative_difference": rel,
            "agrees": rel < 1e-5}


def _sorted(ev: np.ndarray) -> np.ndarray:
    return ev[np.lexsort((ev.imag, ev.real))]


def inner_loop(v: np.ndarray, model: ModelParams, ctrl: ControllerParams,
               estimate: ModelParams | None = None) -> control.StateSpace:
    """Attitude loop of eq. ``attitudedynamics`` (with friction), input beta_d_dot, output beta_tilde.

    States (beta_tilde, beta_dot): ``beta_tilde' = beta_dot - beta_d_dot`` and
    the beta_dot row of the closed-loop Jacobian, whose entries are
    ``-k_pbeta / I_a`` and ``-(k_vbeta + zeta_beta) / I_a``.
    """
    A, _ = jacobians(np.asarray(v, float), model, ctrl, estimate)
    a_b, a_bd = A[IBD, IB], A[IBD, IBD]
    return control.ss([[0.0, 1.0], [a_b, a_bd]], [[-1.0], [0.0]], [[1.0, 0.0]], [[0.0]], name="inner_loop")


def gamma_in(v: np.ndarray, model: ModelParams, ctrl: ControllerParams,
             estimate: ModelParams | None = None) -> float:
    """H-infinity norm of :func:`inner_loop` (dimensionless, s)."""
    return float(control.norm(inner_loop(v, model, ctrl, estimate), p="inf", tol=1e-9))


def gamma_in_closed_form(model: ModelParams, ctrl: ControllerParams) -> float:
    """Closed form of gamma_in: ``sup_w |(I_a jw + c) / (k_p - I_a w^2 + c jw)|``, c = k_vbeta + zeta_beta.

    The peak is at w = 0, ``c / k_p``, unless the loop is underdamped enough
    to resonate; then at the stationary point of ``|G(jw)|^2``.
    """
    return float(_gamma_in_closed_form(model.I_a, np.float64(ctrl.k_pbeta),
                                       np.float64(ctrl.k_vbeta + model.zeta_beta)))


def _gamma_in_closed_form(Ia: float, kp: np.ndarray, c: np.ndarray) -> np.ndarray:
    """:func:`gamma_in_closed_form` at arrays of k_pbeta and c = k_vbeta + zeta_beta (broadcast)."""
    def mag2(w2: np.ndarray) -> np.ndarray:
        return (c**2 + Ia**2 * w2) / ((kp - Ia * w2) ** 2 + c**2 * w2)

    # d/dw2 of mag2 = 0  <=>  Ia^2 ((kp - Ia w2)^2 + c^2 w2) = (c^2 + Ia^2 w2)(-2 Ia (kp - Ia w2) + c^2)
    # a quadratic in w2: Ia^4 w2^2 + 2 Ia^2 c^2 w2 + (c^4 - 2 Ia kp c^2 - Ia^2 kp^2) = 0; its roots
    # in the cancellation-free form (b >= 0), a stationary point where one is real and positive
    a, b, cc = Ia**4, 2 * Ia**2 * c**2, c**4 - 2 * Ia * kp * c**2 - Ia**2 * kp**2
    disc = b**2 - 4 * a * cc
    q = -0.5 * (b + np.sqrt(np.maximum(disc, 0.0)))
    with np.errstate(divide="ignore", invalid="ignore"):
        roots = (q / a, np.where(q != 0, cc / q, 0.0))
    best = mag2(np.zeros(np.broadcast(kp, c).shape))
    for r in roots:
        stationary = (disc >= 0) & (r > 0)
        best = np.where(stationary, np.maximum(best, mag2(np.where(stationary, r, 0.0))), best)
    return np.sqrt(best)


def _z_equilibrium(v: np.ndarray, model: ModelParams, ctrl: ControllerParams,
                   estimate: ModelParams | None = None) -> np.ndarray:
    s = equilibrium_state(np.asarray(v, float), model, ctrl, estimate)
    return np.array([s[IX], s[IXD], s[IA], s[IAD], s[II]])


def _keep(ctrl: ControllerParams) -> list[int]:
    # the integral state only when it feeds back
    return [i for i, n in enumerate(OUTER_STATES) if n != "alpha_integral" or ctrl.integral_action]


def outer_loop(v: np.ndarray, model: ModelParams, ctrl: ControllerParams,
               estimate: ModelParams | None = None) -> control.StateSpace:
    """Outer loop linearized at the equilibrium: input beta_tilde [rad], output beta_d_dot [rad/s].

    With the feedforward law (unsaturated) the rod dynamics do not depend on
    beta, so B = 0 and D = 0: gamma_out is trivially 0 there.
    """
    lin_beta, _ = outer_loop_functions()
    pm, pc = loop_vectors(model, ctrl, estimate)
    A, B, C, D = (np.asarray(m) for m in lin_beta(_z_equilibrium(v, model, ctrl, estimate), 0.0, v, pm, pc))
    k = _keep(ctrl)
    return control.ss(A[np.ix_(k, k)], B[k], C[:, k], D, name="outer_loop")


def gamma_out_linearized(v: np.ndarray, model: ModelParams, ctrl: ControllerParams,
                         estimate: ModelParams | None = None) -> float:
    """H-infinity norm of :func:`outer_loop` (rad/s per rad)."""
    sys = outer_loop(v, model, ctrl, estimate)
    if not np.any(sys.B) and not np.any(sys.D):
        return 0.0
    return float(control.norm(sys, p="inf", tol=1e-9))


def loop_transfer_functions(v: np.ndarray, model: ModelParams, ctrl: ControllerParams,
                            estimate: ModelParams | None = None) -> dict[str, control.StateSpace]:
    """The two SISO loops, broken at the actuator, in the negative-feedback convention.

    ``inner_u2``: the attitude loop broken at u2 (plant u2 [N m] -> (beta,
    beta_dot) from the held-input plant Jacobian, controller
    ``u2 = -k_pbeta beta - k_vbeta beta_dot`` from the controller Jacobian).
    ``outer_f_t``: the rod and UGV loop broken at f_t (torque on the rod [N m]
    as input, attitude perfect; the torque the controller commands as feedback).
    """
    loops = sampled_loops(v, model, ctrl, estimate)
    inner = loops["inner"]
    L_in = control.ss(inner.A, inner.B, -inner.K, np.zeros((1, 1)), name="inner_u2")
    pm, pc = loop_vectors(model, ctrl, estimate)
    _, lin_ft = outer_loop_functions()
    Ao, Bo, Ko = (np.asarray(m) for m in lin_ft(_z_equilibrium(v, model, ctrl, estimate), 0.0, v, pm, pc))
    k = _keep(ctrl)
    L_out = control.ss(Ao[np.ix_(k, k)], Bo[k], -Ko[:, k], [[0.0]], name="outer_f_t")
    return {"inner_u2": L_in, "outer_f_t": L_out}


def loop_margins(v: np.ndarray, model: ModelParams, ctrl: ControllerParams,
                 estimate: ModelParams | None = None) -> dict[str, dict[str, Any]]:
    """SISO gain and phase margins of :func:`loop_transfer_functions` with ``control.stability_margins``.

    Returns
    -------
    dict
        Per loop (``inner_u2``, ``outer_f_t``): ``gain_margin``,
        ``phase_margin_deg`` [deg], ``gain_crossover_rad_s`` and
        ``phase_crossover_rad_s`` [rad/s]; an infinite margin is ``inf``.
    """
    out = {}
    for name, L in loop_transfer_functions(v, model, ctrl, estimate).items():
        gm, pm_deg, _, wg, wp, _ = control.stability_margins(L)
        out[name] = {"gain_margin": float(gm), "phase_margin_deg": float(pm_deg),
                     "gain_crossover_rad_s": float(wp), "phase_crossover_rad_s": float(wg)}
    return out


def delay_margin(L: control.StateSpace) -> tuple[float | None, str | None]:
    """Delay margin [s] of a continuous SISO loop: phase margin over its gain crossover frequency.

    Over all gain crossovers of ``control.stability_margins(L, returnall=True)``
    the smallest ``PM_i / w_i`` (one crossover: the plain PM / w_c), each phase
    margin taken in (0, 2 pi].

    Returns
    -------
    margin, reason
        The margin [s], or ``None`` with the reason when it does not exist:
        the closed loop ``L / (1 + L)`` is already unstable, or ``|L(jw)|``
        never crosses 1 (then no delay destabilizes the loop).
    """
    cl = control.feedback(L, 1)
    if np.any(np.real(cl.poles()) >= 0):
        return None, "the continuous loop is already unstable: no delay margin"
    _, pm, _, _, wgc, _ = control.stability_margins(L, returnall=True)
    pm, wgc = np.atleast_1d(pm).astype(float), np.atleast_1d(wgc).astype(float)
    keep = np.isfinite(pm) & np.isfinite(wgc) & (wgc > 0)
    if not np.any(keep):
        return None, "no gain crossover (|L(jw)| never crosses 1): no delay destabilizes this loop"
    # a delay tau adds the lag w tau; the loop loses stability when it uses up the phase margin
    pm_rad = np.mod(np.deg2rad(pm[keep]), 2 * math.pi)
    pm_rad[pm_rad == 0] = 2 * math.pi
    return float(np.min(pm_rad / wgc[keep])), None


# -- sampled-data loop ----------------------------------------------------------------------------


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
    # the closed form on the whole grid at once (one call per point cost ~90 us in validation alone)
    kp = np.asarray(k_pbeta, dtype=float)[None, :]
    c = np.asarray(k_vbeta, dtype=float)[:, None] + model.zeta_beta
    return _gamma_in_closed_form(model.I_a, kp, c)


