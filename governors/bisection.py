"""``kind = "bisection"``: the scalar reference governor of the paper (after Bemporad 1998).

At each period, ``v_{k+1} = v_k + c (r - v_k)`` with the largest c in [0, 1]
such that holding v_{k+1} keeps the predicted closed loop admissible over
the horizon on the fine grid; c is found by bisection.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from coopctl.spec import param, validate

from .base import Event, Governor, Status, UpdateInfo


@dataclasses.dataclass(frozen=True)
class BisectionOptions:
    """The ``[governor.bisection]`` section."""

    tolerance: float = param(0.01, "bisection tolerance on c", gt=0, lt=1)
    min_step: float = param(1e-4, "smallest reference step tried when no c >= tolerance is admissible: "
                                  "c keeps halving while c * max|r - v| >= min_step", unit="rad or m",
                            ge=0)

    def __post_init__(self) -> None:
        validate(self, "governor.bisection")


class BisectionRG(Governor):
    """Scalar reference governor with c found by bisection.

    The desired reference is first projected on the steady-state admissible
    set (event ``projected_reference``; robust with ``[uncertainty]``).  c = 1
    is tried first (one rollout when the reference is reachable at once);
    otherwise bisection on [0, 1] to :attr:`BisectionOptions.tolerance`.  When
    that finds no c >= tolerance, the bracket shrinks geometrically towards 0
    (c = hi/2, hi/4, ...) while the step ``c * max|r - v|`` stays at least
    :attr:`BisectionOptions.min_step`: near the admissible edge the largest
    admissible step can be far below the tolerance, and a plain bisection
    would hold there forever; ordinary updates never reach this branch, so it
    costs nothing there.  When no c > 0 is admissible and the current
    reference is no longer admissible either (model mismatch, noise), the
    reference is held and ``inadmissible_hold`` recorded.  With
    ``[uncertainty]`` every check runs over all scenarios (the robust RG).
    """

    name = "bisection"
    Options = BisectionOptions

    def _update(self, t: float, s: np.ndarray, target: np.ndarray) -> UpdateInfo:
        ctx = self.context
        direction = target - self.v
        if not np.any(direction):
            return UpdateInfo(rollouts=0, status=Status.AT_TARGET, extra={"c": 1.0})
        rollouts = 1
        if ctx.admissible(s, target):
            self.v = target
            return UpdateInfo(rollouts=1, extra={"c": 1.0})
        lo, hi = 0.0, 1.0
        tol = self.options.tolerance
        while hi - lo > tol:
            mid = 0.5 * (lo + hi)
            rollouts += 1
            if ctx.admissible(s, self.v + mid * direction):
                lo = mid
            else:
                hi = mid
        if lo == 0.0:
            # geometric bracket towards 0, see the class docstring
            span = float(np.max(np.abs(direction)))
            c = 0.5 * hi
            while c * span >= self.options.min_step and c > 0.0:
                rollouts += 1
                if ctx.admissible(s, self.v + c * direction):
                    lo = c
                    break
                c *= 0.5
        status, events = Status.OK, ()
        if lo == 0.0:
            rollouts += 1
            if not ctx.admissible(s, self.v):
                events = (Event.INADMISSIBLE_HOLD,)
                status = Status.HOLD
        self.v = self.v + lo * direction
        return UpdateInfo(rollouts=rollouts, status=status, events=events, extra={"c": lo})
