"""The ERG's C algorithms in Python: the oracles of ``native/navigation.c`` and ``native/erg.c``.

The navigation field and its clip (``coop_navigation``, ``coop_clip_step``), and the Lyapunov ERG's
update (``coop_lyapunov_update``), written out in Python with the same arithmetic in the same order;
the tests compare the package's C against them.  Only test oracles: the package runs the C.
"""

from __future__ import annotations

import bisect
import math
import operator

import numpy as np

from governors.base import Status, UpdateInfo


def navigation(gov, r_x: float, r_alpha: float, vx: float, va: float) -> tuple[float, float]:
    """rho(r, v) of ``gov``'s navigation field (an :class:`governors.erg.ExplicitRG`)."""
    o = gov.options
    dx, da = r_x - vx, r_alpha - va
    scale = max(math.hypot(dx, da), o.attraction_smoothing)
    rx, ra = dx / scale, da / scale
    lo, hi = gov.alpha_range
    span = o.influence - o.static_margin
    ra += max((o.influence - (va - lo)) / span, 0.0) - max((o.influence - (hi - va)) / span, 0.0)
    xlo, xhi = gov._x_bounds
    if math.isfinite(xlo):
        rx += max((o.influence - (vx - xlo)) / span, 0.0) - max((o.influence - (xhi - vx)) / span, 0.0)
    return rx, ra


def clip_step(v: np.ndarray, step: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The candidate v + step, or the target where the step would overshoot it along the attraction."""
    dx, da = target[0] - v[0], target[1] - v[1]
    dist = math.hypot(dx, da)
    if math.hypot(step[0], step[1]) > dist > 0 and step[0] * dx + step[1] * da > 0:
        return target.copy()
    return v + step


class LyapunovOracle:
    """The Lyapunov ERG's update of ``gov`` (a :class:`governors.erg.LyapunovERG`) in Python, on its tables."""

    def __init__(self, gov) -> None:
        self.gov = gov
        self.grid = [float(a) for a in gov.grid]
        self.Gamma = [float(g) for g in gov.Gamma]
        self.g_bar = [float(g) for g in gov.g_bar]

    def cell_forms(self, s_n: np.ndarray, j: int) -> tuple[float, ...]:
        """The parts of V in cell j that depend on the state only (see ``coop_erg_delta``)."""
        s_bar, PdP, d, consts = self.gov._cells[j]
        f = s_n - s_bar
        f[0] = 0.0
        y = (PdP @ f).tolist()
        fl = f.tolist()
        n = self.gov.n
        out = []
        for yM, (dd, m00, md0) in ((y[:n], consts[0]), (y[n:], consts[1])):
            out += [sum(map(operator.mul, yM, fl)), sum(map(operator.mul, yM, d)), yM[0], dd, m00, md0]
        return tuple(out)

    def delta(self, s_n: np.ndarray, vx: float, va: float, forms: dict[int, tuple[float, ...]]) -> float:
        """Delta(s, v) of the Lyapunov DSM."""
        grid = self.grid
        a = min(max(va, grid[0]), grid[-1])
        j = min(max(bisect.bisect_right(grid, a) - 1, 0), len(grid) - 2)
        w = (a - grid[j]) / (grid[j + 1] - grid[j])
        c = forms.get(j)
        if c is None:
            c = forms[j] = self.cell_forms(s_n, j)
        e0 = float(s_n[0]) - vx
        ww = w * w
        VP = c[0] - 2.0 * w * c[1] + ww * c[3] + 2.0 * e0 * (c[2] - w * c[5]) + e0 * e0 * c[4]
        VdP = c[6] - 2.0 * w * c[7] + ww * c[9] + 2.0 * e0 * (c[8] - w * c[11]) + e0 * e0 * c[10]
        V = VP + w * VdP
        G, gb = self.Gamma, self.g_bar
        Gamma = G[j] + w * (G[j + 1] - G[j])
        g_bar = gb[j] + w * (gb[j + 1] - gb[j])
        return self.gov.options.kappa * g_bar * max(Gamma - V, 0.0) / Gamma

    def update(self, s: np.ndarray, target: np.ndarray) -> UpdateInfo:
        """One update of the governor (its ``v`` and ``backoff`` read and written), as ``coop_lyapunov_update``."""
        gov = self.gov
        s_n = np.asarray(s, dtype=float)[: gov.n]
        forms: dict[int, tuple[float, ...]] = {}
        vx, va = float(gov.v[0]), float(gov.v[1])
        delta = self.delta(s_n, vx, va, forms)
        rx, ra = navigation(gov, float(target[0]), float(target[1]), vx, va)
        k = gov.context.period * delta * gov.backoff
        sx, sa = k * rx, k * ra
        tx, ta = float(target[0]), float(target[1])
        dx, da = tx - vx, ta - va
        dist = math.hypot(dx, da)
        for _ in range(12):
            if math.hypot(sx, sa) > dist > 0 and sx * dx + sa * da > 0:
                cx, ca = tx, ta
            else:
                cx, ca = vx + sx, va + sa
            if self.delta(s_n, cx, ca, forms) > 0:
                gov.v = np.array([cx, ca])
                gov.backoff = min(1.0, 2.0 * gov.backoff)
                return UpdateInfo(rollouts=0, extra={"delta": delta})
            sx, sa = 0.5 * sx, 0.5 * sa
            gov.backoff = max(0.5 * gov.backoff, 1e-4)
        return UpdateInfo(rollouts=0, status=Status.HOLD, extra={"delta": delta})


def trajectory_update(gov, s: np.ndarray, target: np.ndarray) -> UpdateInfo:
    """One update of ``gov`` (a :class:`governors.erg.TrajectoryERG`) as ``coop_trajectory_update``."""
    from governors.base import Event

    rho = np.array(navigation(gov, float(target[0]), float(target[1]), float(gov.v[0]), float(gov.v[1])))
    step = gov.context.period * gov.backoff * gov.delta * rho
    cand = clip_step(gov.v, step, target)
    res = gov.context.predict_robust(s, cand, steps=gov.prediction_steps, certify=True)
    if res.admissible:
        gov.v = cand
        gov.delta = gov.options.kappa * float(res.min_margins.min())
        gov.backoff = min(1.0, 2.0 * gov.backoff)
        return UpdateInfo(rollouts=1, extra={"delta": gov.delta})
    gov.backoff *= 0.5
    return UpdateInfo(rollouts=1, status=Status.HOLD, events=(Event.REJECTED_REFERENCE,),
                      extra={"delta": gov.delta, "backoff": gov.backoff})
