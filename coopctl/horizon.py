"""The horizon verdict: how long a prediction needs to enter a certified set, against the horizon.

Under the terminal condition (``governor.terminal_condition``) a governor accepts a reference only if
its prediction enters the certified invariant set of that reference within ``governor.horizon``.  On a
slow plant that can take far longer than the horizon, and the governor then holds.  This module
measures it by rollout (the governor's own compiled prediction, run up to :data:`LONGEST` seconds):

- the loop's slowest mode over the steady-state admissible set of applied inclinations;
- the entry time of a prediction from the experiment's start: the soonest over the steps toward the
  target of 1, 1/2, 1/4, ... 1/64 of the way whose predictions keep their margins (the horizon the
  governor needs to make its first move);
- the entry time from rest at each extreme of the steady-state set, holding the largest step inward
  (a tenth of the set's width, halved down to a thousandth) whose prediction keeps its margins (near
  the edges the certified sets are smallest).

Robust governors' predictions run over every scenario: the entry time is the last scenario's.

The needed horizon is the largest of these entry times; the verdict says whether the experiment's
horizon covers it.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from .config import Experiment
from .native import library
from .rollout import NOT_ENTERED
from .simulation import build_context, build_governor
from .spec import ConfigError

__all__ = ["LONGEST", "entry_time", "horizon_verdict", "held_for_the_horizon"]

LONGEST = 600.0
"""Longest prediction the verdict runs [s]: an entry later than this is reported as not found."""
HELD_UPDATES = 5
"""Periods without a move at the end of a run for :func:`held_for_the_horizon` to call it held."""
STEPS = (1.0, 0.5, 0.25, 0.125, 0.0625, 0.03125, 0.015625)
"""Fractions of the way to the target whose predictions the verdict runs (a governor's first steps)."""


def entry_time(context: Any, s: np.ndarray, v: np.ndarray, longest: float = LONGEST) -> float | None:
    """Time [s] the prediction holding ``v`` from ``s`` takes to enter the certified set of ``v``.

    Parameters
    ----------
    context
        The governor's :class:`governors.GovernorContext` (its nominal prediction model).
    s, v
        State, shape (7,), and held reference (x_a [m], alpha_a [rad]), shape (2,).
    longest
        Longest prediction run [s].

    Returns
    -------
    float or None
        The entry time; ``math.inf`` when the prediction keeps its margins but does not enter within
        ``longest``; ``None`` when it violates a margin first.
    """
    n = int(round(longest / context.prediction_step))
    if context.ensemble is not None:  # robust: every scenario must enter its own scenario's set
        res = context.ensemble.run(s, v, n, stop_on_violation=True, certify=True)
        steps = int(res.steps.max())
    else:
        res = context.rollout.run(s, v, n, stop_on_violation=True, certify=True)
        steps = res.steps
    if res.admissible:
        return steps * context.prediction_step
    return math.inf if bool(np.all(res.min_margins >= NOT_ENTERED)) else None


def horizon_verdict(exp: Experiment, longest: float = LONGEST, n_alpha: int = 9) -> dict[str, Any]:
    """The slowest mode, the entry times and whether ``governor.horizon`` covers them.

    Parameters
    ----------
    exp
        The experiment (its governor's prediction model, constraints and start).
    longest
        Longest prediction run [s].
    n_alpha
        Applied inclinations of the steady-state set at which the slowest mode is taken.

    Returns
    -------
    dict
        ``applies`` and ``reason`` (why not: ``governor.terminal_condition = false``, integral action, or
        no compiled library), ``slowest_mode``
        (the eigenvalue with the largest real part over the set and every scenario plant [1/s], as
        ``[re, |im|]``),
        ``entry_s`` (``start``, ``lower_extreme``, ``upper_extreme``: seconds, ``inf`` not found within
        ``longest``, ``None`` a violation first), ``needed_horizon_s`` (their largest finite one, or
        ``inf``), ``horizon_s`` and ``covers``.
    """
    reason = _not_applying(exp)
    governor = build_governor(_predicting(exp, finite=reason is not None))
    ctx = governor.context
    plant = ctx.plant
    lo, hi = plant.reference_interval(ctx.constraints)
    target = governor.target(exp.reference.vector())
    # the component the steady-state admissible set bounds; the others stay at the target's
    at = plant.reference_names().index(plant.projected_reference)

    def reference(value: float) -> np.ndarray:
        v = np.array(target, dtype=float)
        v[at] = value
        return v

    slowest = None
    models = [ctx.model, *(m for m, _ in ctx.scenarios)]  # robust: every scenario plant
    for model in models:
        for a in np.linspace(lo, hi, n_alpha):
            try:
                A, _ = plant.linearization(reference(a), model, ctx.controller, ctx.controller_estimate,
                                           include_integral=ctx.linear.integral_action)
            except ConfigError:  # a scenario without a rest point there
                continue
            ev = np.linalg.eigvals(A)
            top = ev[np.argmax(ev.real)]
            if slowest is None or top.real > slowest.real:
                slowest = top
    out: dict[str, Any] = {"applies": reason is None, "reason": reason, "horizon_s": exp.governor.horizon,
                           "slowest_mode": [float(slowest.real), float(abs(slowest.imag))],
                           "longest_s": longest}
    if reason is not None:
        out.update(entry_s={}, needed_horizon_s=None, covers=None)
        return out
    s0 = exp.initial.vector()
    v0 = plant.reference_of(s0)
    entries: dict[str, float | None] = {}
    # the governor may take any of these steps first: the soonest entry is the horizon it needs to move
    times = [entry_time(ctx, s0, v0 + c * (target - v0), longest) for c in STEPS]
    finite = [t for t in times if t is not None]
    entries["start"] = min(finite) if finite else None
    width = hi - lo
    for name, edge, sign in (("lower_extreme", lo, 1.0), ("upper_extreme", hi, -1.0)):
        s_edge = ctx.equilibrium(reference(edge))
        t = None
        for frac in (0.1, 0.05, 0.025, 0.01, 0.005, 0.0025, 0.001):
            t = entry_time(ctx, s_edge, reference(edge + sign * frac * width), longest)
            if t is not None:
                break
        entries[name] = t
    finite = [t for t in entries.values() if t is not None]
    needed = max(finite) if finite else None
    # entry at a prediction's last step is not seen (native/rollout.c): the horizon must exceed the entry time
    out.update(entry_s=entries, needed_horizon_s=needed,
               covers=None if needed is None else bool(needed < exp.governor.horizon))
    return out


def _not_applying(exp: Experiment) -> str | None:
    """Why the terminal condition does not apply to ``exp``'s governor, or ``None`` where it does."""
    if not exp.governor.terminal_condition:
        return "governor.terminal_condition = false"
    if exp.controller.integral_action:
        return "integral action (controller.k_i > 0: the certified set leaves the integral state out)"
    if library() is None:
        return "no compiled library (no C compiler, or COOPCTL_BACKEND=casadi)"
    return None


def _predicting(exp: Experiment, finite: bool = False) -> Experiment:
    """The experiment with a predicting governor (the bisection RG) when it has none: the verdict is
    about the predictions any governor would make with its ``[governor]`` keys.  ``finite``: with the
    finite-horizon verdict (where the terminal condition does not apply: its context is then built
    without asking for it)."""
    gov = exp.governor
    if gov.kind == "none":
        gov = dataclasses.replace(gov, kind="bisection", options={})
    if finite:
        gov = dataclasses.replace(gov, terminal_condition=False)
    return dataclasses.replace(exp, governor=gov)


def held_for_the_horizon(traj: Any, longest: float = LONGEST) -> float | None:
    """Whether a governed run that did not settle held because predictions did not enter in time.

    From the run's last state, the governor's next candidates toward its target (:data:`STEPS` of
    the way) are predicted up to ``longest``; the soonest entry of those that keep their margins is
    the horizon it needed.

    Parameters
    ----------
    traj
        The run (:class:`coopctl.simulation.Trajectory`).
    longest
        Longest prediction run [s].

    Returns
    -------
    float or None
        The entry time [s] (``math.inf``: not within ``longest``) when it exceeds ``governor.horizon``
        (the horizon was the reason); ``None`` otherwise (no governor, no terminal condition, the
        target reached, or the candidates violate: another reason).
    """
    exp = traj.experiment
    if exp.governor.kind == "none" or traj.target is None or np.allclose(traj.applied[-1], traj.target):
        return None
    # held: the applied reference did not move over the last HELD_UPDATES periods (a governor still
    # creeping toward its target by small steps is not held by its horizon)
    period_steps = max(1, int(round(exp.governor.period / exp.fine_step)))
    tail = traj.applied[-min(len(traj.applied), HELD_UPDATES * period_steps + 1):]
    if not np.all(tail == tail[-1]) or _not_applying(exp) is not None:
        return None
    ctx = build_context(exp)
    if not ctx.terminal:
        return None
    s, v = traj.states[-1], traj.applied[-1]
    target = np.asarray(traj.target, dtype=float)
    times = [t for t in (entry_time(ctx, s, v + c * (target - v), longest) for c in STEPS) if t is not None]
    if not times:
        return None
    return min(times) if min(times) >= exp.governor.horizon else None
