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


def navigation_rows(gov, r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """rho(r, v) of ``gov``'s navigation field (an :class:`governors.erg.ExplicitRG`) over its m references:
    the attraction, then each row's repulsion summed per component apart, as ``coop_navigation_n``."""
    o = gov.options
    H, h = gov.reference_rows
    m = len(v)
    d = [float(r[k]) - float(v[k]) for k in range(m)]
    scale = max(math.hypot(*d), o.attraction_smoothing)
    span = o.influence - o.static_margin
    rep = [0.0] * m
    for a, b in zip(H.tolist(), h.tolist(), strict=True):
        av = 0.0
        for k in range(m):
            av += a[k] * float(v[k])
        push = max((o.influence - (b - av)) / span, 0.0)
        for k in range(m):
            rep[k] += -a[k] * push
    return np.array([d[k] / scale + rep[k] for k in range(m)])


def navigation(gov, r_x: float, r_alpha: float, vx: float, va: float) -> tuple[float, float]:
    """rho(r, v) of the rod's two references (:func:`navigation_rows`)."""
    rho = navigation_rows(gov, np.array([r_x, r_alpha]), np.array([vx, va]))
    return float(rho[0]), float(rho[1])


def clip_step(v: np.ndarray, step: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The candidate v + step, or the target where the step would overshoot it along the attraction."""
    d = [float(target[k]) - float(v[k]) for k in range(len(v))]
    dist = math.hypot(*d)
    dot = 0.0
    for k in range(len(v)):
        dot += float(step[k]) * d[k]
    if math.hypot(*step) > dist > 0 and dot > 0:
        return np.array(target, dtype=float).copy()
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

    rho = navigation_rows(gov, target, gov.v)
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


class AffineLyapunovOracle:
    """The Lyapunov ERG's update on a linear loop (``coop_lyapunov_affine_update``: ``coop_affine_delta`` and
    ``coop_lyapunov_search`` of ``native/erg.c``) in Python, on ``gov``'s tables (a :class:`governors.erg.LyapunovERG`
    with ``affine``), with the same arithmetic in the same order."""

    def __init__(self, gov) -> None:
        self.gov = gov
        t = gov.affine_tables
        self.P, self.S, self.D = gov.P.tolist(), t["S"].tolist(), t["D"].tolist()
        self.c0, self.w = t["c0"].tolist(), t["w"].tolist()

    def delta(self, s: np.ndarray, v: list[float]) -> float:
        """Delta(s, v): kappa g_min max(Gamma - V, 0) / Gamma, 0 where a margin is not positive."""
        o = self.gov.options
        n, m = len(self.P), len(v)
        e = []
        for i in range(n):
            x = float(s[i])
            for k in range(m):
                x -= self.S[i][k] * v[k]
            e.append(x)
        quad = 0.0
        for i in range(n):
            row = 0.0
            for j in range(n):
                row += self.P[i][j] * e[j]
            quad += e[i] * row
        gmin = gam = math.inf
        for c0, D, w in zip(self.c0, self.D, self.w, strict=True):
            g = c0
            for k in range(m):
                g += D[k] * v[k]
            if not g > 0.0:
                return 0.0
            gmin = min(gmin, g)
            if w > 0.0 and g * g / w < gam:
                gam = g * g / w
        if gmin == math.inf:
            return 0.0
        if gam == math.inf:
            return o.kappa * gmin
        gam *= o.threshold_scale
        return o.kappa * gmin * max(gam - quad, 0.0) / gam

    def update(self, s: np.ndarray, target: np.ndarray) -> tuple[bool, float]:
        """One update of the governor (its ``v`` and ``backoff`` read and written); (accepted, Delta at the old v)."""
        gov = self.gov
        v = [float(x) for x in gov.v]
        t = [float(x) for x in target]
        m = len(v)
        delta = self.delta(s, v)
        rho = navigation_rows(gov, np.array(t), np.array(v)).tolist()
        kk = gov.context.period * delta * gov.backoff
        step = [kk * rho[k] for k in range(m)]
        backoff = gov.backoff
        for _ in range(12):
            cand = clip_step(np.array(v), np.array(step), np.array(t)).tolist()
            if self.delta(s, cand) > 0:
                gov.v = np.array(cand)
                gov.backoff = min(1.0, 2.0 * backoff)
                return True, delta
            step = [0.5 * x for x in step]
            backoff = max(0.5 * backoff, 1e-4)
        gov.backoff = backoff
        return False, delta
