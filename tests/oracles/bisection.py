"""The bisection RG's search in Python: the oracle of the one search, ``coopctl/native/search.c``.

:class:`PythonSearchRG` is :class:`governors.bisection.BisectionRG` with its update written out in
Python, the candidates, their order and the answer as the C search's; the tests run both on the same
cases and compare every decision, rollout count and applied reference bit for bit.  Only a test
oracle: the package runs the C search.
"""

from __future__ import annotations

import numpy as np

from governors.base import Event, Status, UpdateInfo
from governors.bisection import BisectionRG


class PythonSearchRG(BisectionRG):
    """The bisection RG with the search in Python (the oracle)."""

    def _reset(self, t0, s0, r, start) -> None:
        super()._reset(t0, s0, r, start)
        # whether the last update that searched found no grid point of c admissible (a hold or a
        # step of the geometric bracket); the next one then tries the smallest grid point first
        self._last_small = False
        # whether the last update that searched stopped short of c = 1
        self._last_partial = False
        # whether the last update that searched held the reference (c = 0) with v admissible
        self._last_hold = False

    def _small_first_search(self, s: np.ndarray, direction: np.ndarray, grid: int) -> tuple[int, int]:
        """The largest admissible k / grid of c, trying the smallest grid point first (c = 1 is known inadmissible).

        k = 1 first: rejected (another hold), the answer is 0 at once; else the search gallops up
        with doubling strides until a rejection, then bisects the bracket.  When admissibility is
        monotone in c this is the plain bisection's answer.  Returns (k, candidates tried).
        """
        tried = 0

        def ok(k: int) -> bool:
            nonlocal tried
            tried += 1
            return self._admissible(s, self.v + (k / grid) * direction)

        if not ok(1):
            return 0, tried
        lo, hi, stride = 1, grid, 1
        while lo + stride < hi:
            if ok(lo + stride):
                lo += stride
                stride *= 2
            else:
                hi = lo + stride
                break
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if ok(mid):
                lo = mid
            else:
                hi = mid
        return lo, tried

    def _skewed_search(self, s: np.ndarray, direction: np.ndarray, grid: int) -> tuple[int, int]:
        """The largest admissible k / grid of c by a search that splits at :attr:`_split`, not at half.

        A robust check that accepts rolls every scenario out, one that rejects usually one
        (move to front): with those costs the cheapest search tests high in the bracket.  Under
        monotone admissibility it finds the plain bisection's grid point.  Returns (k, tried).
        """
        lo, hi, tried = 0, grid, 0  # c = lo / grid admissible (or the hold), hi / grid not
        while hi - lo > 1:
            m = lo + min(max(int(round(self._split * (hi - lo))), 1), hi - lo - 1)
            tried += 1
            if self._admissible(s, self.v + (m / grid) * direction):
                lo = m
            else:
                hi = m
        return lo, tried

    def _geometric_steps(self, hi: float, span: float) -> list[float]:
        """The geometric bracket below ``hi``: c = hi/2, hi/4, ... while ``c * span >= min_step`` (decreasing)."""
        steps = []
        c = 0.5 * hi
        while c * span >= self.options.min_step and c > 0.0:
            steps.append(c)
            c *= 0.5
        return steps

    def _largest_admissible(self, s: np.ndarray, direction: np.ndarray, steps: list[float],
                            smallest_known: bool = False) -> tuple[int, int]:
        """Index of the largest admissible c in ``steps`` (decreasing), -1 if none; and the candidates tried.

        The smallest is tried first (or, with ``smallest_known``, known admissible already); if
        admissible, the boundary is bisected on the list: the plain search's answer (the first
        admissible in decreasing order) when admissibility is monotone in c.
        """
        if not steps:
            return -1, 0
        tried = 0
        if not smallest_known:
            tried += 1
            if not self._admissible(s, self.v + steps[-1] * direction):
                return -1, tried
        ok, bad = len(steps) - 1, -1  # steps[ok] admissible; steps[bad] (if >= 0) not
        while ok - bad > 1:
            mid = (ok + bad) // 2
            tried += 1
            if self._admissible(s, self.v + steps[mid] * direction):
                ok = mid
            else:
                bad = mid
        return ok, tried

    def _update(self, t: float, s: np.ndarray, target: np.ndarray) -> UpdateInfo:
        self._target = target
        direction = target - self.v
        if direction[0] == 0.0 and direction[1] == 0.0:  # (np.any costs a microsecond)
            return UpdateInfo(rollouts=0, status=Status.AT_TARGET, extra={"c": 1.0})
        grid = self._grid()
        span = float(np.max(np.abs(direction)))
        if self._split != 0.5:
            self._split = self._best_split()
        # while the reference is being led (the last search stopped short of c = 1), c = 1 is
        # tried last, and only if every grid point below it is admissible: the same answer when
        # admissibility is monotone in c, one rejected rollout fewer per update
        # (a nominal check costs about the same either way; a robust rejection is cheap and an
        # acceptance dear, so robust checks keep c = 1 first)
        full_last = self.options.warm_start and self._last_partial and self._split == 0.5
        rollouts = 0
        if not full_last:
            rollouts += 1
            if self._admissible(s, target):
                return self._moved(1.0, grid, rollouts)
        # after a hold, the smallest step the search can take first: rejected, so is every larger
        # one under monotone admissibility, and the update holds (one rollout fewer: a nominal check
        # two instead of three, a robust one, which tries c = 1 first, three instead of four)
        smallest_ok = False
        if self.options.warm_start and self._last_small and self._last_hold:
            smallest = self._geometric_steps(1.0 / grid, span)
            if smallest:
                rollouts += 1
                if not self._admissible(s, self.v + smallest[-1] * direction):
                    return self._held(s, grid, rollouts)
                smallest_ok = True
        if self.options.warm_start and self._last_small:
            k, tried = self._small_first_search(s, direction, grid)
            rollouts += tried
            lo, hi = k / grid, (k + 1) / grid
        elif self.options.warm_start and self._split > 0.5:
            k, tried = self._skewed_search(s, direction, grid)
            rollouts += tried
            lo, hi = k / grid, (k + 1) / grid
        else:
            lo, hi = 0.0, 1.0
            tol = self.options.tolerance
            while hi - lo > tol:
                mid = 0.5 * (lo + hi)
                rollouts += 1
                if self._admissible(s, self.v + mid * direction):
                    lo = mid
                else:
                    hi = mid
        if full_last and lo == (grid - 1) / grid:
            rollouts += 1
            if self._admissible(s, target):
                return self._moved(1.0, grid, rollouts)
        if lo == 0.0:
            # geometric bracket towards 0, see the class docstring
            steps = self._geometric_steps(hi, span)
            if self.options.warm_start:
                # smallest first: when it is rejected (a hold) so is every larger one, under
                # monotone admissibility; else the largest admissible by bisection on the list
                # (with smallest_ok the small-first search found k = 0: hi = 1 / grid, the pre-probe's bracket)
                j, tried = self._largest_admissible(s, direction, steps, smallest_ok)
                rollouts += tried
                lo = steps[j] if j >= 0 else 0.0
            else:
                for c in steps:
                    rollouts += 1
                    if self._admissible(s, self.v + c * direction):
                        lo = c
                        break
        if lo == 0.0:
            return self._held(s, grid, rollouts)
        return self._moved(lo, grid, rollouts)

    def _held(self, s: np.ndarray, grid: int, rollouts: int) -> UpdateInfo:
        """Hold the reference (c = 0), recording ``inadmissible_hold`` when not even v is admissible."""
        if self._admissible(s, self.v):
            return self._moved(0.0, grid, rollouts + 1)
        return self._moved(0.0, grid, rollouts + 1, Status.HOLD, (Event.INADMISSIBLE_HOLD,))

    def _moved(self, c: float, grid: int, rollouts: int, status: Status = Status.OK,
               events: tuple[Event, ...] = ()) -> UpdateInfo:
        """Apply v + c (target - v) (c = 1: the target itself) and record what the next search starts from."""
        self.v = self._target if c == 1.0 else self.v + c * (self._target - self.v)
        self._last_small = c * grid < 1.0
        self._last_partial = c < 1.0
        self._last_hold = c == 0.0 and not events  # held with v admissible (an inadmissible hold breaks monotonicity)
        return UpdateInfo(rollouts=rollouts, status=status, events=events, extra={"c": c})
