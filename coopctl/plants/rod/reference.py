"""The rod's reference solution: its closed loop with scipy's Radau at tight tolerance, for accuracy checks.

The ground contact (the rod reaching alpha = 0 or pi) is an event here, where the compiled rollout
projects after each stage (:mod:`coopctl.kernel`): the two meet only if both are right.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp

from ...params import ClosedLoopParams
from ...rollout import ReferenceRhs
from .model import IA, IAD

__all__ = ["reference_solution"]


def reference_solution(exp: Any, t_eval: np.ndarray, rtol: float = 1e-10,
                       atol: float = 1e-12, v: np.ndarray | None = None) -> np.ndarray:
    """Tight-tolerance solution of the ungoverned closed loop with scipy's Radau.

    The ground contact is an event: at alpha = 0 or pi the integration stops,
    the rod is set at rest on the ground and integration resumes; the resting
    dynamics come from the same closed-loop expression.

    Parameters
    ----------
    exp
        The experiment (its reference is held, or ``v``).
    t_eval
        Output times [s], increasing, starting at 0.
    rtol, atol
        Tolerances of Radau.

    Returns
    -------
    np.ndarray
        States at ``t_eval``, shape (len(t_eval), 7).
    """
    params = ClosedLoopParams.from_experiment(exp)
    closed_loop = ReferenceRhs(exp.reference.vector() if v is None else v, params.pm, params.pc)

    def rhs(_t, s):
        return closed_loop(s)[0]

    def jacobian(_t, s):
        return closed_loop(s)[1]

    def hit_top(_t, s):
        return s[IA] - math.pi

    def hit_bottom(_t, s):
        return s[IA]

    for ev in (hit_top, hit_bottom):
        ev.terminal = True
    hit_top.direction = 1
    hit_bottom.direction = -1

    out = np.empty((len(t_eval), 7))
    t0, s0 = 0.0, exp.initial.vector()
    t_end = float(t_eval[-1])
    resting = False
    while True:
        mask = (t_eval >= t0) & (t_eval <= t_end)
        events = () if resting else (hit_top, hit_bottom)
        sol = solve_ivp(rhs, (t0, t_end), s0, method="Radau", rtol=rtol, atol=atol,
                        t_eval=t_eval[mask], jac=jacobian, events=events or None)
        out[mask] = sol.y.T[: mask.sum()] if sol.status == 0 else np.nan
        if sol.status != 1:
            if sol.status == 0:
                break
            raise RuntimeError(f"reference solution failed: {sol.message}")
        # contact: put the rod at rest on the ground, then continue (the
        # contact logic of the right-hand side keeps it there or lifts it off)
        t_hit = float(sol.t_events[0][0] if sol.t_events[0].size else sol.t_events[1][0])
        s_hit = (sol.y_events[0][0] if sol.t_events[0].size else sol.y_events[1][0]).copy()
        done = t_eval[mask] <= t_hit
        out[np.flatnonzero(mask)[done]] = sol.y.T[: done.sum()]
        s_hit[IA] = math.pi if s_hit[IA] > 1.0 else 0.0
        s_hit[IAD] = 0.0
        t0, s0, resting = t_hit, s_hit, True
    return out
