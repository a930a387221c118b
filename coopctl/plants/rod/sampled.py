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

import math
from typing import Any

import numpy as np

from ...kernel import sampled_jacobian_functions
from ...params import loop_vectors
from ...sampled_loop import SampledLoop, max_stable_sample_time, sampled_stability_map, unstable_delay_samples
from ...spec import ConfigError
from .attainable import attainable_interval
from .control_laws import ControllerParams
from .equilibria import equilibrium_state
from .model import IA, IB, IBD, STATE, ModelParams

__all__ = [
    "check_analysable_delay",
    "SampledLoop", "sampled_loops", "max_stable_sample_time", "unstable_delay_samples", "sampled_stability_map",
    "sampled_loop_check",
]


SAMPLED_INPUTS = ("u1", "u2", "u3", "integral_rate")
"""The controller outputs held by the zero-order hold, in :func:`coopctl.kernel.sampled_functions` order."""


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
