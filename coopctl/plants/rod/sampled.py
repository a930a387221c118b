"""Sampled-data analysis: the controller read at samples and held, with actuator delay.

The simulator's sampled controller (``disturbances.controller_sample_time``,
``actuator_delay``) linearized at an equilibrium: the continuous plant with
held inputs and the static controller, discretized exactly (one matrix
exponential), the largest stable sample time and the delay that destabilizes.
NumPy and SciPy only, so that ``coopctl run`` can check its sampled loop
without python-control; :meth:`SampledLoop.control_system` builds the same loop
with python-control for the report's cross-check.
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.linalg import expm

from ...kernel import sampled_jacobian_functions
from ...params import loop_vectors
from ...spec import ConfigError
from .attainable import attainable_interval
from .control_laws import ControllerParams
from .equilibria import equilibrium_state
from .model import IA, IB, IBD, STATE, ModelParams

if TYPE_CHECKING:
    import control

__all__ = [
    "check_analysable_delay",
    "SampledLoop", "sampled_loops", "max_stable_sample_time", "unstable_delay_samples", "sampled_stability_map",
    "sampled_loop_check",
]


SAMPLED_INPUTS = ("u1", "u2", "u3", "integral_rate")
"""The controller outputs held by the zero-order hold, in :func:`coopctl.kernel.sampled_functions` order."""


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
        import control  # lazy: python-control takes about 1.8 s to import, the sampled checks of a run need numpy only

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
    pm, pc = loop_vectors(model, ctrl, estimate)
    plant_jac, ctrl_jac = sampled_jacobian_functions()
    w, K = ctrl_jac(s, v, pm, pc)
    A, B = (np.asarray(m) for m in plant_jac(s, w, pm))
    K = np.asarray(K)
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B)) and np.all(np.isfinite(K))):
        raise FloatingPointError(f"non-finite sampled-loop Jacobian at state {s.tolist()}")
    n = ctrl.n_states
    # the integral state's rate is a held input only when the state feeds back
    m = len(SAMPLED_INPUTS) if ctrl.integral_action else SAMPLED_INPUTS.index("integral_rate")
    whole = SampledLoop(A[:n, :n], B[:n, :m], K[:m, :n], STATE[:n], SAMPLED_INPUTS[:m])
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


def sampled_loop_check(exp: Any, limits: bool = True) -> dict[str, Any] | None:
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
        A delay of more than :data:`coopctl.disturbances.MAX_DELAY_SAMPLES` samples (callers that only
        inform, such as ``coopctl run``, test :meth:`~coopctl.disturbances.DisturbanceConfig.delay_too_long`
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


def check_analysable_delay(exp: Any, what: str = "the sampled-loop analysis") -> None:
    """Refuse an actuator delay of more than :data:`coopctl.disturbances.MAX_DELAY_SAMPLES` samples.

    Raises
    ------
    ConfigError
        One line naming ``disturbances.actuator_delay``, its length in samples and the limit.
    """
    problem = exp.disturbances.delay_too_long(what)
    if problem is not None:
        raise ConfigError(problem)
