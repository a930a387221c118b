"""A linearized sampled-data loop: the continuous plant with held inputs under a static controller.

Any plant's: the rod's sampled verdicts (:mod:`coopctl.plants.rod.sampled`) and the generic analysis
(:mod:`coopctl.analysis`) build a :class:`SampledLoop` from their Jacobians.  The exact ZOH discretization
(one matrix exponential), the spectral radius with whole samples of delay, the largest stable sample
time and the destabilizing delay.  NumPy and SciPy only, so that ``coopctl run`` can check its sampled
loop without python-control; :meth:`SampledLoop.control_system` builds the same loop with python-control
for a report's cross-check.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np
from scipy.linalg import expm

if TYPE_CHECKING:
    import control

__all__ = ["SampledLoop", "max_stable_sample_time", "unstable_delay_samples", "sampled_stability_map",
           "MAX_SEARCH_SAMPLE_TIME", "SEARCH_STEPS_PER_OCTAVE", "MAX_DELAY_SAMPLES"]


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


MAX_SEARCH_SAMPLE_TIME = 1.0
"""[s]: the sample-time search stops here."""


SEARCH_STEPS_PER_OCTAVE = 100
"""Resolution of the upward search: between 1/200 and 1/100 of the sample time."""


MAX_DELAY_SAMPLES = 64
"""Largest delay [samples] tried by :func:`unstable_delay_samples`."""


def max_stable_sample_time(loop: SampledLoop, delay_samples: int = 0, rtol: float = 1e-6,
                           longest: float = MAX_SEARCH_SAMPLE_TIME) -> tuple[float | None, str | None]:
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
        Its Jacobians (the rod's: :func:`coopctl.plants.rod.sampled.sampled_loops`).
    delay_samples
        Actuator delay, in whole samples (so the delay in seconds scales with the sample time).
    rtol
        Relative tolerance of the bisection.
    longest
        Where the search stops [s].

    Returns
    -------
    sample_time, reason
        The limit [s], or ``None`` with the reason: the continuous loop is
        already unstable, or the loop is stable up to ``longest`` [s] (default :data:`MAX_SEARCH_SAMPLE_TIME`).
    """
    ev = np.linalg.eigvals(loop.continuous)
    if np.any(ev.real >= 0):
        return None, "the continuous closed loop is already unstable: no sample time is stable"
    n = loop.A.shape[0]
    h = 0.01 / float(np.max(np.abs(ev)))
    step = _augmented_expm(loop, h)
    E = np.eye(step.shape[0])
    T, stable_at, k, size = 0.0, 0.0, 0, h
    while T < longest:
        E, T, k = E @ step, T + size, k + 1
        if loop.spectral_radius(T, delay_samples, (E[:n, :n], E[:n, n:])) >= 1.0:
            break
        stable_at = T
        if k >= 2 * SEARCH_STEPS_PER_OCTAVE and k % SEARCH_STEPS_PER_OCTAVE == 0:
            # one octave done: double the step (expm(2 M h) = expm(M h)^2)
            step, size = step @ step, 2 * size
    else:
        return None, f"stable at every sample time tried up to {longest:g} s"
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
