"""``kind = "bisection"``: the scalar reference governor of the paper (after Bemporad 1998).

At each period, ``v_{k+1} = v_k + c (r - v_k)`` with the largest c in [0, 1]
such that holding v_{k+1} keeps the predicted closed loop admissible over
the horizon on the fine grid; c is found by bisection.

The search exists once, in C (``coopctl/native/search.c``, ``coop_bisection_update``), the C export's
text too.  Where the check is the context's own nominal prediction, the whole update is one compiled
call; otherwise (a robust ensemble, a sampled prediction, the CasADi backend, a subclass that overrides
:meth:`BisectionRG._admissible`) the same search calls the check back for each candidate.  Its Python
oracle is ``tests/oracles/bisection.py``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from coopctl.spec import param, validate

from .base import Event, Governor, Status, UpdateInfo


@dataclasses.dataclass(frozen=True)
class BisectionOptions:
    """The ``[governor.bisection]`` section."""

    tolerance: float = param(0.01, "bisection tolerance on c (from 1e-9: the grid of c, 2**n points, "
                                   "is a C int)", ge=1e-9, lt=1)
    min_step: float = param(1e-4, "smallest reference step tried when no c >= tolerance is admissible: "
                                  "c keeps halving while c * max|r - v| >= min_step", unit="rad or m",
                            ge=0)
    warm_start: bool = param(True, "order the search by the last update: after one that stopped short of "
                                   "c = 1, try c = 1 last (only when every grid point below is admissible); "
                                   "after one that found no grid point admissible, try the smallest grid "
                                   "point first and gallop up; after a hold (c = 0, v admissible), try the "
                                   "smallest step of the geometric bracket first.  The same c as the plain "
                                   "bisection when admissibility is monotone in c, in fewer rollouts")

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

    def __init__(self, context, options: BisectionOptions) -> None:
        super().__init__(context, options)
        context.compiled.algorithms()  # the search is compiled C: without a compiler, refused here, not later

    def _reset(self, t0, s0, r, start) -> None:
        # what one update leaves for the next one's order (search.c's coop_bis_memory: last_small,
        # last_partial, last_hold), read and written by the compiled search
        self._memory = np.zeros(3, dtype=np.intc)
        self._grid_points = self._grid()
        # where the search splits its bracket: at half for a nominal check; for a robust one, whose
        # acceptance rolls every scenario out (to its certificate) and rejection usually one, at
        # the x that minimizes the expected cost per bit, ((1 - x) r + x) / H(x), with r the
        # measured cost of an acceptance over a rejection (scenario steps; prior N / 4)
        n = len(self.context.scenarios) if self.context.robust else 1
        self._costs = {True: [n / 4.0, 1.0], False: [1.0, 1.0]}  # outcome -> [sum, count]
        self._split = self._best_split() if n > 2 else 0.5

    def _best_split(self) -> float:
        """The split minimizing ((1 - x) r + x) / H(x), r the mean cost of an acceptance over a rejection."""
        r = (self._costs[True][0] / self._costs[True][1]) / (self._costs[False][0] / self._costs[False][1])
        xs = np.linspace(0.5, 0.95, 46)
        entropy = -(xs * np.log(xs) + (1 - xs) * np.log(1 - xs))
        return float(xs[np.argmin(((1 - xs) * r + xs) / entropy)])

    def _admissible(self, s: np.ndarray, v: np.ndarray) -> bool:
        """``context.admissible``, with a robust check's cost (scenario steps) recorded by its outcome.

        A subclass may override it: the same search (``native/search.c``) then calls it for every
        candidate.
        """
        ctx = self.context
        if not ctx.robust:
            return ctx.admissible(s, v)
        before = ctx.scenario_steps
        ok = ctx.admissible(s, v)
        cost = self._costs[bool(ok)]
        cost[0] += ctx.scenario_steps - before
        cost[1] += 1.0
        return ok

    def _grid(self) -> int:
        """Points of the bisection's grid of c: 2**n, n the halvings of [0, 1] that reach the tolerance."""
        n, width = 0, 1.0
        while width > self.options.tolerance:
            width *= 0.5
            n += 1
        return 2**n

    def _update(self, t: float, s: np.ndarray, target: np.ndarray) -> UpdateInfo:
        if target.tolist() == self.v.tolist():  # (the C update's first test, without the call; any length)
            return UpdateInfo(rollouts=0, status=Status.AT_TARGET, extra={"c": 1.0})
        if self._split != 0.5:
            self._split = self._best_split()
        # the context's own nominal check runs inside the compiled search; a robust one (which records
        # its costs) or a subclass's own _admissible is called back for each candidate
        own = type(self)._admissible is _OWN_CHECK and not self.context.robust
        o = self.options
        outcome, c, checks, v = self.context.compiled.bisection(
            s, self.v, target, o.warm_start, self._grid_points, o.tolerance, o.min_step, self._memory, self._split,
            check=None if own else (lambda cand: self._admissible(s, cand)))
        if outcome == AT_TARGET:
            return UpdateInfo(rollouts=0, status=Status.AT_TARGET, extra={"c": 1.0})
        if not math.isfinite(c):
            raise RuntimeError(f"coop_bisection_update returned c = {c!r}")
        self.v = target if c == 1.0 else v
        if outcome == INADMISSIBLE:
            return UpdateInfo(rollouts=checks, status=Status.HOLD, events=(Event.INADMISSIBLE_HOLD,),
                              extra={"c": c})
        return UpdateInfo(rollouts=checks, extra={"c": c})


_OWN_CHECK = BisectionRG._admissible
"""The class's own check: the compiled search runs the context's nominal check itself where it is in place."""

INADMISSIBLE, AT_TARGET = 1, 2
"""The outcomes of ``coop_bisection_update`` (``native/search.c``) besides 0, moved."""
