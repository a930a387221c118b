"""Stability analysis with python-control: linearization, loop gains and margins, small gain.

Section "Stability Properties" of the paper shows local asymptotic stability
by a small-gain argument: the inner attitude loop has gain gamma_in from
beta_d_dot to beta_tilde (Lemma UAVAttitudeProposition), the outer loop has
gain gamma_out from beta_tilde to beta_d_dot (Lemma outerloopISS), and
gamma_in * gamma_out < 1 closes the argument (Theorem smallgainproposition).

Everything here derives from the single CasADi closed loop
(:mod:`coopctl.closed_loop`): the ``control`` systems are built from its
expressions and Jacobians, never from re-typed equations.  The closed loop's
Jacobians are the project's one linearization
(:func:`coopctl.kernel.linearization_function`, through
:func:`coopctl.equilibria.jacobians`), the one the governors use; the outer-loop
and sampled-data splits are other systems, linearized by their own kernel
functions (:func:`coopctl.kernel.outer_loop_functions`,
:func:`coopctl.kernel.sampled_jacobian_functions`).  Two estimates of
gamma_out are given: the H-infinity norm of the outer loop linearized at the
equilibrium, and the paper's analytic bound (eq. (C.77), ``gammaout``) with its free
choices made by the rule of :func:`analytic_bounds`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import control
import numpy as np
from scipy.linalg import expm

from .config import Experiment
from .control_laws import ControllerParams
from .equilibria import attainable_interval, check_attainable, equilibrium_state, jacobians
from .kernel import OUTER_STATES, closed_loop_rhs, outer_loop_functions, sampled_jacobian_functions
from .model import (
    IA,
    IAD,
    IB,
    IBD,
    II,
    IX,
    IXD,
    ModelParams,
    derived,
    mass_matrix,
)
from .params import loop_vectors
from .spec import ConfigError

__all__ = [
    "closed_loop_system", "linearized_closed_loop", "eigenvalue_check", "inner_loop", "gamma_in",
    "outer_loop", "gamma_out_linearized", "loop_transfer_functions", "loop_margins", "delay_margin",
    "SampledLoop", "sampled_loops", "max_stable_sample_time", "unstable_delay_samples", "sampled_stability_map",
    "sampled_analysis", "sampled_loop_check", "check_analysable_delay", "analytic_bounds", "gain_sweep", "analyze",
]


def _vectors(model: ModelParams, ctrl: ControllerParams,
             estimate: ModelParams | None = None) -> tuple[np.ndarray, np.ndarray]:
    # the plant's parameters for the physics, the controller's model (its
    # belief: gravity compensation, gamma, the thrust law's L and T_max) for the controller;
    # shared by every function of a report (built once per loop)
    return loop_vectors(model, ctrl, estimate or model)


def closed_loop_system(model: ModelParams, ctrl: ControllerParams,
                       estimate: ModelParams | None = None) -> control.NonlinearIOSystem:
    """The pre-stabilized closed loop as a ``control`` nonlinear system.

    States x, x_dot, alpha, alpha_dot, beta, beta_dot (plus alpha_integral
    when ``k_i > 0``); inputs the applied reference (x_a [m], alpha_a [rad]);
    outputs the states.  ``estimate`` is the controller's model (default: the plant).
    """
    f = closed_loop_rhs()
    pm, pc = _vectors(model, ctrl, estimate)
    n = ctrl.n_states

    def update(_t, x, u, _params):
        s = np.zeros(7)
        s[:n] = x
        return np.asarray(f(s, u, pm, pc)).ravel()[:n]

    names = list(_STATE_NAMES[:n])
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
    pm, pc = _vectors(model, ctrl, estimate)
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
    pm, pc = _vectors(model, ctrl, estimate)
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

SAMPLED_INPUTS = ("u1", "u2", "u3", "integral_rate")
"""The controller outputs held by the zero-order hold, in :func:`coopctl.kernel.sampled_functions` order."""
_STATE_NAMES = ("x", "x_dot", "alpha", "alpha_dot", "beta", "beta_dot", "alpha_integral")


@dataclasses.dataclass(frozen=True)
class SampledLoop:
    """A linearized sampled-data loop: continuous plant with held inputs, static controller.

    The simulator's sampled controller (:func:`coopctl.simulation.simulate`)
    reads the state at each sample, computes ``w`` and holds it (after
    ``d`` samples of delay) over the next sample: linearized,
    ``s_dot = A s + B w_held`` and ``w = K s``.

    Attributes
    ----------
    A
        Plant Jacobian with respect to the state with the inputs held, shape (n, n) [1/s].
    B
        Plant Jacobian with respect to the held inputs, shape (n, m).
    K
        Controller Jacobian with respect to the measured state, shape (m, n).
    states, inputs
        Names of the n states and m inputs.
    """

    A: np.ndarray
    B: np.ndarray
    K: np.ndarray
    states: tuple[str, ...]
    inputs: tuple[str, ...]

    @property
    def continuous(self) -> np.ndarray:
        """The continuous closed-loop matrix ``A + B K``, shape (n, n) [1/s]."""
        return self.A + self.B @ self.K

    def discretize(self, sample_time: float) -> tuple[np.ndarray, np.ndarray]:
        """Zero-order-hold ``(Phi, Gamma)`` at ``sample_time`` [s], shapes (n, n) and (n, m).

        One ``scipy.linalg.expm`` of ``[[A, B], [0, 0]] T``.
        """
        n = self.A.shape[0]
        E = _augmented_expm(self, sample_time)
        return E[:n, :n], E[:n, n:]

    def closed_loop_matrix(self, sample_time: float, delay_samples: int = 0,
                           zoh: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """Sampled closed-loop matrix, shape (n + m d, n + m d).

        State ``(s[k], w[k-1], ..., w[k-d])``: ``s[k+1] = Phi s[k] + Gamma w[k-d]``,
        ``w[k] = K s[k]``; the delay is the simulator's FIFO of whole samples.
        ``zoh`` reuses a :meth:`discretize` result.
        """
        Phi, Gam = zoh if zoh is not None else self.discretize(sample_time)
        n, m = Gam.shape
        d = int(delay_samples)
        if d == 0:
            return Phi + Gam @ self.K
        N = n + m * d
        F = np.zeros((N, N))
        F[:n, :n] = Phi
        F[:n, N - m:] = Gam
        F[n:n + m, :n] = self.K
        for j in range(1, d):
            F[n + m * j:n + m * (j + 1), n + m * (j - 1):n + m * j] = np.eye(m)
        return F

    def spectral_radius(self, sample_time: float, delay_samples: int = 0,
                        zoh: tuple[np.ndarray, np.ndarray] | None = None) -> float:
        """Spectral radius of :meth:`closed_loop_matrix` (stable when < 1)."""
        return float(np.max(np.abs(np.linalg.eigvals(self.closed_loop_matrix(sample_time, delay_samples, zoh)))))

    def control_system(self, sample_time: float, delay_samples: int = 0) -> control.StateSpace:
        """The sampled closed loop built with python-control, outputs the plant states.

        ``control.sample_system`` (ZOH) of the plant, a shift register of
        ``delay_samples`` on every input, and ``control.feedback`` with the
        static controller ``K`` (positive sign: ``w = K s`` carries its own signs).
        """
        n, m = self.B.shape
        plant = control.sample_system(control.ss(self.A, self.B, np.eye(n), np.zeros((n, m))),
                                      sample_time, method="zoh")
        if delay_samples > 0:
            d = int(delay_samples)
            Ad = np.zeros((m * d, m * d))
            for j in range(1, d):
                Ad[m * j:m * (j + 1), m * (j - 1):m * j] = np.eye(m)
            Bd = np.zeros((m * d, m))
            Bd[:m] = np.eye(m)
            Cd = np.zeros((m, m * d))
            Cd[:, m * (d - 1):] = np.eye(m)
            plant = plant * control.ss(Ad, Bd, Cd, np.zeros((m, m)), dt=sample_time)
        gain = control.ss(np.zeros((0, 0)), np.zeros((0, n)), np.zeros((m, 0)), self.K, dt=sample_time)
        return control.feedback(plant, gain, sign=1)


_SINGULAR_NUDGE = 1e-5
"""[rad]: distance from alpha = pi/2 at which the feedforward law's sampled split is linearized."""


def sampled_loops(v: np.ndarray, model: ModelParams, ctrl: ControllerParams,
                  estimate: ModelParams | None = None) -> dict[str, SampledLoop]:
    """The sampled-data loops linearized at the equilibrium of the applied reference ``v``.

    Parameters
    ----------
    v
        Applied reference (x_a [m], alpha_a [rad]), shape (2,).
    model, ctrl, estimate
        Plant, gains, and the controller's model (default: the plant).

    Returns
    -------
    dict
        ``closed_loop``: every state (the integral state and its rate only
        when ``k_i > 0``) and the held inputs; ``inner``: the relative
        attitude loop, states (beta, beta_dot), input u2, the beta and
        beta_dot rows and columns of the same Jacobians
        (``I_a beta_dd = u2 - zeta_beta beta_dot``, ``u2 = -k_pbeta beta - k_vbeta beta_dot``).

    Notes
    -----
    At theta_bar = 0 (feedforward law, alpha_a = pi/2) the held thrust
    ``u1 = f_t / (L sin theta)`` is 0/0: the split is linearized at alpha_a
    moved by 1e-5 rad, on the regular branch the simulator takes as soon as
    the state leaves that point (the whole loop's matrix is continuous there).
    """
    v = np.asarray(v, float).copy()
    s = equilibrium_state(v, model, ctrl, estimate)
    if abs(math.sin(s[IB] - s[IA])) < 1e-9:
        lo, hi = attainable_interval(model)
        v[1] += _SINGULAR_NUDGE if v[1] + _SINGULAR_NUDGE <= hi else -_SINGULAR_NUDGE
        s = equilibrium_state(v, model, ctrl, estimate)
    pm, pc = _vectors(model, ctrl, estimate)
    plant_jac, ctrl_jac = sampled_jacobian_functions()
    w, K = ctrl_jac(s, v, pm, pc)
    A, B = (np.asarray(m) for m in plant_jac(s, w, pm))
    K = np.asarray(K)
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B)) and np.all(np.isfinite(K))):
        raise FloatingPointError(f"non-finite sampled-loop Jacobian at state {s.tolist()}")
    n = ctrl.n_states
    # the integral state's rate is a held input only when the state feeds back
    m = len(SAMPLED_INPUTS) if ctrl.integral_action else SAMPLED_INPUTS.index("integral_rate")
    whole = SampledLoop(A[:n, :n], B[:n, :m], K[:m, :n], _STATE_NAMES[:n], SAMPLED_INPUTS[:m])
    ib = [IB, IBD]
    inner = SampledLoop(A[np.ix_(ib, ib)], B[np.ix_(ib, [1])], K[np.ix_([1], ib)], ("beta", "beta_dot"), ("u2",))
    return {"closed_loop": whole, "inner": inner}


MAX_SEARCH_SAMPLE_TIME = 1.0
"""[s]: the sample-time search stops here."""
SEARCH_STEPS_PER_OCTAVE = 100
"""Resolution of the upward search: between 1/200 and 1/100 of the sample time."""
MAX_DELAY_SAMPLES = 64
"""Largest delay [samples] tried by :func:`unstable_delay_samples`."""


def max_stable_sample_time(loop: SampledLoop, delay_samples: int = 0, rtol: float = 1e-6) -> tuple[float | None,
                                                                                                    str | None]:
    """The first sample time [s] at which the sampled loop becomes unstable, searching up from 0.

    Stability need not be monotone in the sample time, so the search climbs
    from ``h = 0.01 / max|eig(A + B K)|`` in steps of ``h`` up to ``200 h``,
    then octave by octave in steps that double with each octave (between
    1/200 and 1/100 of the sample time), stops at the first unstable point
    and bisects between it and the last stable one to ``rtol``.  A window of
    instability narrower than the step could be stepped over.  On this grid
    the ZOH needs no new exponential: ``expm(M k h) = expm(M h)^k``.

    Parameters
    ----------
    loop
        From :func:`sampled_loops`.
    delay_samples
        Actuator delay, in whole samples (so the delay in seconds scales with the sample time).
    rtol
        Relative tolerance of the bisection.

    Returns
    -------
    sample_time, reason
        The limit [s], or ``None`` with the reason: the continuous loop is
        already unstable, or the loop is stable up to :data:`MAX_SEARCH_SAMPLE_TIME`.
    """
    ev = np.linalg.eigvals(loop.continuous)
    if np.any(ev.real >= 0):
        return None, "the continuous closed loop is already unstable: no sample time is stable"
    n = loop.A.shape[0]
    h = 0.01 / float(np.max(np.abs(ev)))
    step = _augmented_expm(loop, h)
    E = np.eye(step.shape[0])
    T, stable_at, k, size = 0.0, 0.0, 0, h
    while T < MAX_SEARCH_SAMPLE_TIME:
        E, T, k = E @ step, T + size, k + 1
        if loop.spectral_radius(T, delay_samples, (E[:n, :n], E[:n, n:])) >= 1.0:
            break
        stable_at = T
        if k >= 2 * SEARCH_STEPS_PER_OCTAVE and k % SEARCH_STEPS_PER_OCTAVE == 0:
            # one octave done: double the step (expm(2 M h) = expm(M h)^2)
            step, size = step @ step, 2 * size
    else:
        return None, f"stable at every sample time tried up to {MAX_SEARCH_SAMPLE_TIME:g} s"
    if stable_at == 0.0:
        return None, "unstable even at the smallest sample time tried"
    lo, hi = stable_at, T
    while hi - lo > rtol * lo:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if loop.spectral_radius(mid, delay_samples) < 1.0 else (lo, mid)
    return 0.5 * (lo + hi), None


def _augmented_expm(loop: SampledLoop, sample_time: float) -> np.ndarray:
    n, m = loop.B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = loop.A, loop.B
    return expm(M * sample_time)


def unstable_delay_samples(loop: SampledLoop, sample_time: float,
                           max_samples: int = MAX_DELAY_SAMPLES) -> tuple[int | None, str | None]:
    """Smallest whole number of samples of delay that destabilizes the loop at ``sample_time`` [s].

    Returns
    -------
    samples, reason
        0 when the loop is unstable without delay; ``None`` with the reason
        when it is stable for every delay up to ``max_samples``.
    """
    zoh = loop.discretize(sample_time)
    for d in range(max_samples + 1):
        if loop.spectral_radius(sample_time, d, zoh) >= 1.0:
            return d, None
    return None, f"stable with every delay up to {max_samples} samples"


def sampled_stability_map(loop: SampledLoop, sample_times: np.ndarray, delays: np.ndarray) -> np.ndarray:
    """Spectral radius over (delay [samples], sample time [s]), shape (len(delays), len(sample_times))."""
    out = np.empty((len(delays), len(sample_times)))
    for j, ts in enumerate(sample_times):
        zoh = loop.discretize(float(ts))
        for i, d in enumerate(delays):
            out[i, j] = loop.spectral_radius(float(ts), int(d), zoh)
    return out


def sampled_analysis(exp: Experiment, v: np.ndarray | None = None) -> dict[str, Any]:
    """The sampled-data and delay quantities of an experiment, as in ``analysis.json``.

    Parameters
    ----------
    exp
        The experiment: its plant, gains, controller model (``[controller_model]``),
        ``disturbances.controller_sample_time`` and ``actuator_delay``.
    v
        Operating point (applied reference), shape (2,); default the experiment's reference.

    Returns
    -------
    dict
        ``sampled`` (``sample_time_s``, ``delay_samples`` and, for ``inner``
        and ``closed_loop``, ``spectral_radius`` and ``stable`` at the
        experiment's sampling; the spectral radii from python-control),
        ``max_stable_sample_time_s`` (whole closed loop; ``no_delay``,
        ``one_sample_delay``) and ``max_stable_sample_time_inner_s``,
        ``delay_margin_s`` (``inner``, ``outer``), ``unstable_delay_samples``
        and ``reasons`` (for each ``null``, why).
    """
    check_analysable_delay(exp)
    v = exp.reference.vector() if v is None else np.asarray(v, float)
    est = exp.controller_estimate
    loops = sampled_loops(v, exp.model, exp.controller, est)
    reasons: dict[str, str] = {}
    dist = exp.disturbances
    ts = dist.controller_sample_time if dist.sampled else None
    d = dist.delay_samples
    sampled: dict[str, Any] = {"sample_time_s": ts, "delay_samples": d}
    for name, loop in loops.items():
        if ts is None:
            sampled[name] = {"spectral_radius": None, "stable": None}
            continue
        rho = float(np.max(np.abs(loop.control_system(ts, d).poles())))
        sampled[name] = {"spectral_radius": rho, "stable": bool(rho < 1.0)}
    if ts is None:
        reasons["sampled"] = "no sampling configured (disturbances.controller_sample_time = 0): continuous controller"
    limits: dict[str, dict[str, float | None]] = {}
    for name, key in (("closed_loop", "max_stable_sample_time_s"), ("inner", "max_stable_sample_time_inner_s")):
        limits[key] = {}
        for label, delay in (("no_delay", 0), ("one_sample_delay", 1)):
            value, why = max_stable_sample_time(loops[name], delay)
            limits[key][label] = value
            if why:
                reasons[f"{key}.{label}"] = why
    margins = {}
    for label, L in (("inner", "inner_u2"), ("outer", "outer_f_t")):
        value, why = delay_margin(loop_transfer_functions(v, exp.model, exp.controller, est)[L])
        margins[label] = value
        if why:
            reasons[f"delay_margin_s.{label}"] = why
    if ts is None:
        n_delay = None
        reasons["unstable_delay_samples"] = "no sampling configured: the delay is counted in controller samples"
    else:
        n_delay, why = unstable_delay_samples(loops["closed_loop"], ts)
        if why:
            reasons["unstable_delay_samples"] = why
    return {"sampled": sampled, **limits, "delay_margin_s": margins, "unstable_delay_samples": n_delay,
            "reasons": reasons}


def sampled_loop_check(exp: Experiment, limits: bool = True) -> dict[str, Any] | None:
    """Is the experiment's sampled loop linearly stable?  ``None`` for a continuous controller.

    Linearized at the experiment's reference; when that is not an attainable
    equilibrium (a governed run towards an unreachable reference) the inner
    attitude loop, which does not depend on the operating point, decides.

    Parameters
    ----------
    exp
        The experiment.
    limits
        Also search the loop's largest stable sample times (about 0.1 s).

    Returns
    -------
    dict or None
        ``stable`` (bool), ``loop`` (``"closed_loop"`` or ``"inner"``),
        ``spectral_radius``, ``sample_time_s``, ``delay_samples`` and, with
        ``limits``, the loop's ``max_stable_sample_time_s`` (``no_delay``,
        ``one_sample_delay``; [s] or ``None``).

    Raises
    ------
    ConfigError
        A delay of more than :data:`coopctl.config.MAX_DELAY_SAMPLES` samples (callers that only
        inform, such as ``coopctl run``, test :meth:`~coopctl.config.DisturbanceConfig.delay_too_long`
        first and skip the check).
    """
    dist = exp.disturbances
    if not dist.sampled:
        return None
    check_analysable_delay(exp, "the sampled-loop check")
    ts = dist.controller_sample_time
    d = dist.delay_samples
    try:
        loops = sampled_loops(exp.reference.vector(), exp.model, exp.controller, exp.controller_estimate)
        name = "closed_loop"
    except (ConfigError, np.linalg.LinAlgError):
        # the inner loop's matrices do not depend on where it is linearized
        lo, hi = attainable_interval(exp.model)
        loops = sampled_loops(np.array([exp.reference.x, 0.5 * (lo + hi)]), exp.model, exp.controller)
        name = "inner"
    loop = loops[name]
    rho = loop.spectral_radius(ts, d)
    out = {"stable": bool(rho < 1.0), "loop": name, "spectral_radius": rho, "sample_time_s": ts,
           "delay_samples": d}
    if limits:
        out["max_stable_sample_time_s"] = {label: max_stable_sample_time(loop, k)[0]
                                           for label, k in (("no_delay", 0), ("one_sample_delay", 1))}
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
    # the closed form on the whole grid at once (one call per point cost ~90 us in validation alone)
    kp = np.asarray(k_pbeta, dtype=float)[None, :]
    c = np.asarray(k_vbeta, dtype=float)[:, None] + model.zeta_beta
    return _gamma_in_closed_form(model.I_a, kp, c)


def _pairs(ev: np.ndarray) -> list[list[float]]:
    return [[float(e.real), float(e.imag)] for e in ev]


def _inf(x: float) -> Any:
    return "inf" if math.isinf(x) else x


def check_analysable_delay(exp: Experiment, what: str = "the sampled-loop analysis") -> None:
    """Refuse an actuator delay of more than :data:`coopctl.config.MAX_DELAY_SAMPLES` samples.

    Raises
    ------
    ConfigError
        One line naming ``disturbances.actuator_delay``, its length in samples and the limit.
    """
    problem = exp.disturbances.delay_too_long(what)
    if problem is not None:
        raise ConfigError(problem)


def analyze(exp: Experiment, progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """The full report for an experiment's model, gains and reference as its equilibrium.

    The plant is ``[model]``; the controller's belief (gravity compensation,
    gamma, the thrust law's L and T_max) is ``[controller_model]`` when
    given, so that the equilibrium and the loops are those of the mismatched
    closed loop.  The paper's analytic bound assumes a controller that knows
    the plant and is evaluated on the plant.

    Returns
    -------
    dict
        JSON-able: the equilibrium, gamma_in (norm and closed form),
        gamma_out_linearized, gamma_out_bound, the products and verdicts,
        eigenvalues as [re, im] pairs, margins, the analytic quantities, the
        sampled-data and delay quantities of :func:`sampled_analysis`
        (``sampled``, ``max_stable_sample_time_s``, ``delay_margin_s``,
        ``unstable_delay_samples``, ``reasons``), and notes.

    Other Parameters
    ----------------
    progress
        Called with the name of each step as it starts (the sampled-loop step takes about 0.5 s, up to
        about 2 s with a long delay): ``coopctl analyze`` shows them.

    Raises
    ------
    ConfigError
        An unattainable reference, or an actuator delay longer than :data:`coopctl.config.MAX_DELAY_SAMPLES`
        samples (refused before any work: the sampled loop's eigenvalues cost the cube of the delay).
    """
    check_analysable_delay(exp)
    step = progress or (lambda _name: None)
    model, ctrl, est = exp.model, exp.controller, exp.controller_estimate
    v = exp.reference.vector()
    step("continuous loops")
    check_attainable(float(v[1]), model, "reference.alpha (the equilibrium analysed)")
    s_eq = equilibrium_state(v, model, ctrl, est)
    g_in = gamma_in(v, model, ctrl, est)
    g_out = gamma_out_linearized(v, model, ctrl, est)
    bounds = analytic_bounds(model, ctrl)
    eig = eigenvalue_check(v, model, ctrl, est)
    margins = loop_margins(v, model, ctrl, est)
    step("sampled loop: limits and delay")
    sampled = sampled_analysis(exp, v)
    notes = []
    singular = ctrl.thrust_law == "feedforward" and abs(math.sin(s_eq[IB] - s_eq[IA])) < 1e-9
    if exp.controller_model is not None and exp.controller_model != model:
        notes.append("[controller_model] differs from the plant: the controller's gravity compensation and "
                     "mapping use it, the equilibrium is where the mismatched closed loop settles")
    if ctrl.thrust_law == "feedforward":
        notes.append("feedforward law: on its unsaturated branch the torque on the rod is f_t whatever beta, "
                     "so the linearized rod dynamics do not depend on beta_tilde and gamma_out_linearized = 0; "
                     "the linearized small-gain test holds trivially")
    if singular:
        notes.append("theta_bar = 0 (alpha_bar = pi/2): the feedforward law is 0/0 there; linearized on its "
                     "regular branch (torque = f_t); the sampled split (held u1) at alpha_a moved by 1e-5 rad")
    product_lin = g_in * g_out
    product_bound = g_in * bounds["gamma_out_bound"]
    for name, m in margins.items():
        margins[name] = {k: _inf(val) for k, val in m.items()}
    return {
        "equilibrium": {"x": float(s_eq[IX]), "alpha": float(s_eq[IA]), "beta": float(s_eq[IB]),
                        "x_applied": float(v[0]), "alpha_applied": float(v[1]), "T_max": model.T_max,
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
        **sampled,
        "notes": notes,
    }
