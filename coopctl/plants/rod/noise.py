"""The rod's constraint tightening for bounded measurement noise (``[uncertainty.noise]``).

A governor predicts from the *measured* state; the true state lies in the
noise box ``|s_i - y_i| <= b_i`` around it.  Rolling every corner of that box
out for every model scenario would multiply the ensemble by 2^k (k noisy
states: 8 for x, alpha and beta, 256 scenarios with the study's box), so the
noise is handled by a constant tightening of each margin instead, after the
first-order sensitivity argument of Sun and Kolmanovsky's robust nonlinear
reference governor (2005):

- **propagated**: along a rollout, a margin g_k moves by at most about
  ``sum_i |g_k(y + b_i e_i) - g_k(y - b_i e_i)| / 2`` when the initial state
  moves within the box (first order: exact for the linearized loop);
- **direct**: f_t and the input requests are computed by the controller from
  its reading, so they also move by ``sum_i |d g / d s_i| b_i`` at every
  sample when the noise reaches the controller.

Both are maximized over the horizon and over sampled transients: on the
nominal prediction model, 5 references across the robust steady-state set
(computed without the noise) from rest at the reference and 0.15 rad on
either side, with x steps of +-0.3 m; and on every scenario of the box, its
two edge references from rest there and 0.15 rad inside.  Only admissible
transients count (the governor accepts no other; an inadmissible one's
nonlinear spread is irrelevant).  The sum is multiplied by :data:`SAFETY` for
the second-order remainder.  The input-request margins have no bound to
move, so ``constraints.input_requests`` with noise is refused.

What it certifies and what it does not: to first order in the noise bound,
a reference accepted on the tightened set is admissible for every true state
in the box, for the nominal model and the sampled starts; the scenarios of
``[uncertainty.model]`` are then checked against the same tightened bounds.
It is not a proof for every state (the tightening is sampled, and the
remainder is covered by the safety factor only); the property tests and the
robustness study check it on the true plant.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from ...kernel import mapped_margin_jacobian_function
from ...params import loop_vectors
from ...rollout import Rollout
from ...spec import ConfigError
from .constraints import COMMAND_ROWS, CONSTRAINT_NAMES, DISABLED, ConstraintConfig, ConstraintSet
from .control_laws import ControllerParams
from .equilibria import equilibrium_state
from .model import STATE, ModelParams

__all__ = ["noise_tightening", "check_noise_tightening", "tighten", "SAFETY"]

SAFETY = 1.5
"""Factor on the first-order tightening, for the second-order remainder."""


def check_noise_tightening(config: ConstraintConfig) -> None:
    """Refuse a ``[constraints]`` section whose margins the noise tightening cannot bound.

    Raises
    ------
    ConfigError
        With ``input_requests = true``: the request margins have no bound to tighten for the noise.
    """
    if config.input_requests:
        raise ConfigError("constraints.input_requests = true with [uncertainty.noise]: the request margins "
                          "have no bound to tighten for the noise; allowed false")


def noise_tightening(model: ModelParams, ctrl: ControllerParams, estimate: ModelParams, cset: ConstraintSet,
                     alpha_range: tuple[float, float], bounds: dict[str, float], h: float, n_steps: int,
                     noisy_controller: bool = True,
                     scenarios: list[tuple[ModelParams, ConstraintSet]] | None = None) -> np.ndarray:
    """Tightening of each margin that covers the measurement-noise box, shape (8,).

    Parameters
    ----------
    model, ctrl, estimate
        The governor's nominal model, the controller and the controller's model.
    cset
        The constraint set the governor checks (its margins are differenced).
    alpha_range
        The (robust) steady-state interval of applied inclinations [rad] the references are sampled from.
    bounds
        ``{state: bound}`` (the state's unit).
    h, n_steps
        Prediction step [s] and horizon in steps.
    noisy_controller
        Whether the noise also reaches the controller (a sampled controller reads the
        measurement): adds the direct term on the command margins.
    scenarios
        The ``[uncertainty.model]`` scenarios with their constraint sets: each is also
        sampled at both edges of ``alpha_range``, from rest there and 0.15 rad inside.

    Returns
    -------
    np.ndarray
        Tightening in each margin's unit (rad, relative, m), :data:`CONSTRAINT_NAMES` order.
    """
    # a sweep's points share the box: compute once per process for the same inputs
    key = (model, ctrl, estimate, cset, tuple(map(float, alpha_range)), tuple(sorted(bounds.items())), float(h),
           int(n_steps), bool(noisy_controller), tuple(scenarios or ()))
    return _noise_tightening_cached(key).copy()


@functools.lru_cache(maxsize=16)
def _noise_tightening_cached(key: tuple) -> np.ndarray:
    model, ctrl, estimate, cset, alpha_range, bounds, h, n_steps, noisy_controller, scenarios = key
    bounds = dict(bounds)
    idx = [STATE.index(k) for k, b in bounds.items() if b > 0]
    b = np.array([bounds[STATE[i]] for i in idx])
    out = np.zeros(len(CONSTRAINT_NAMES))
    if not idx:
        return out
    pc = loop_vectors(model, ctrl, estimate)[1]  # the controller vector does not depend on the plant
    lo, hi = alpha_range
    jac = mapped_margin_jacobian_function(n_steps)
    # (plant, its constraint set, reference alpha, start alpha, start x)
    cases = []
    for i, va in enumerate(np.linspace(lo, hi, 5)):
        for start in (va - 0.15, va, va + 0.15):
            cases.append((model, cset, va, min(max(start, lo), hi), -0.3 if i % 2 else 0.3))
    for m, c in scenarios or ():
        cases += [(m, c, lo, lo + 0.15, -0.3), (m, c, lo, lo, 0.3), (m, c, hi, hi - 0.15, 0.3), (m, c, hi, hi, -0.3)]
    used = 0
    for m, c, va, start, x0 in cases:
        pm, pk = loop_vectors(m, ctrl, estimate)[0], c.vector()
        roll = Rollout(pm, pc, pk, h)
        v = np.array([0.0, va])
        try:
            s0 = equilibrium_state(np.array([x0, start]), m, ctrl, estimate)
        except ValueError:  # no rest point there for this plant: nothing to sample
            continue
        center = roll.run(s0, v, n_steps, record=True)
        if not center.admissible:
            # the governor never accepts such a move: its (nonlinear) spread is irrelevant
            continue
        used += 1
        prop = np.zeros_like(center.margins)
        for i, bi in zip(idx, b, strict=True):
            e = np.zeros(7)
            e[i] = bi
            up = roll.run(s0 + e, v, n_steps, record=True).margins
            down = roll.run(s0 - e, v, n_steps, record=True).margins
            prop += 0.5 * np.abs(up - down)
        total = prop
        if noisy_controller:
            _, dg, _ = jac(center.states.T, v, pm, pc, pk)
            # the mapped Jacobian is (8, 7 n): one 8 x 7 block per step, side by side
            dg = np.asarray(dg).reshape(len(CONSTRAINT_NAMES), n_steps, 7)
            direct = np.einsum("jki,i->kj", np.abs(dg[:, :, idx]), b)
            direct[:, [j for j in range(len(CONSTRAINT_NAMES)) if j not in COMMAND_ROWS]] = 0.0
            total = prop + direct
        enabled = center.margins < 0.5 * DISABLED
        out = np.maximum(out, np.where(enabled, total, 0.0).max(axis=0))
    if used == 0:
        raise ValueError("no admissible transient to sample the noise tightening from")
    return SAFETY * out


def tighten(cset: ConstraintSet, delta: np.ndarray) -> ConstraintSet:
    """``cset`` with each bound moved inwards by its margin's tightening (see :func:`noise_tightening`).

    The alpha bounds move by the alpha rows [rad], the f_t limit shrinks by the
    relative f_t row, the x bounds by the x rows [m].  The input-request
    margins have no bound of their own to move (they are relative to the
    saturations): their rows are not applied.
    """
    names = {n: i for i, n in enumerate(CONSTRAINT_NAMES)}
    return dataclasses.replace(
        cset, alpha_lo=cset.alpha_lo + delta[names["alpha_lower"]],
        alpha_hi=cset.alpha_hi - delta[names["alpha_upper"]],
        f_t_limit=cset.f_t_limit * (1.0 - delta[names["tangential_force"]]),
        x_lo=cset.x_lo + delta[names["x_lower"]], x_hi=cset.x_hi - delta[names["x_upper"]])

