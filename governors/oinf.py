"""``kind = "oinf"``: the exact scalar reference governor of a linear plant (Gilbert and Tan 1991).

The plant's closed loop, discretized by the exact zero-order hold at ``governor.prediction_step`` with
the reference held, is ``x[k+1] = Ad x[k] + Bd v + cd``; its margins ``g = G x + H v + g0 >= 0`` must hold
at every step.  The maximal output admissible set O-infinity is the set of pairs ``z = (x, v)`` whose
prediction holding v keeps every margin for all time.  With the steady-state tightening epsilon (the
equilibrium of v keeps every margin >= epsilon) it is finitely determined: the rows of steps
0 .. k* and the steady rows define it, k* the first k whose next step's rows are all redundant
(``O_k = O_{k+1}``).  Each redundancy test is a linear program, solved by HiGHS
(``highspy``, one warm-started model): exact where a first-order QP solver such as OSQP is not.  Once
built, the rows redundant among the kept ones are removed the same way.

Each update, ``v+ = v + kappa (r - v)`` with the largest kappa in [0, 1] such that ``(x, v+)`` lies in
O-infinity: a ratio test over its rows, ``kappa = min(1, min_i slack_i / rate_i)`` over the rows whose
slack shrinks along the step.  No prediction is run.

The matrices are read off the plant's CasADi model (:mod:`coopctl.affine`): a plant whose closed loop
or margins are not affine in the state and the reference is refused when the experiment is parsed.
The margins are the governor's (tightened by ``governor.prediction_margin``), so a bisection RG with a
horizon of at least k* steps and the same tightening checks the same rows, where the steady rows bind for
neither (targets whose equilibrium keeps its margins above epsilon): the two agree to one grid step of the
bisection's c (``tests/test_oinf.py``).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import highspy
import numpy as np

from coopctl.spec import ConfigError, param, validate

from .base import Event, Governor, GovernorError, Status, UpdateInfo

__all__ = ["OinfOptions", "OinfRG", "OinfSet", "maximal_admissible_set"]

LP_TOLERANCE = 1e-9
"""A row is redundant when its largest value over the other rows exceeds its bound by at most this, relative
to the row's norm (rows are normalized to unit norm in z = (x, v))."""


@dataclasses.dataclass(frozen=True)
class OinfOptions:
    """The ``[governor.oinf]`` section."""

    epsilon: float = param(1e-3, "steady-state tightening: the equilibrium of every reference in the set keeps every "
                                 "margin >= epsilon (in the margins' units; > 0 makes the set finitely determined)",
                           gt=0, lt=1e3)
    max_index: int = param(20000, "largest determination index tried [prediction steps]: the build stops with an "
                                  "error beyond it", ge=1, le=1000000)

    def __post_init__(self) -> None:
        validate(self, "governor.oinf")


STATE_TOLERANCE = 1e-9
"""How far outside a row (in the row's unit-norm scale) the measured pair may lie and count as on it: a reference
moved to the set's edge keeps the state on it up to the simulation's integration error."""


@dataclasses.dataclass(frozen=True)
class OinfSet:
    """The maximal output admissible set ``{z = (x, v): P z <= q}``.

    Attributes
    ----------
    P, q
        Its non-redundant rows, shapes (rows, n + m) and (rows,), each row of unit norm.
    index
        The determination index k* [prediction steps]: the rows of steps 0 .. k* (and the steady rows) define it.
    generated
        The rows generated up to k* (steps 0 .. k* times the margins, plus the steady rows), before pruning.
    """

    P: np.ndarray
    q: np.ndarray
    index: int
    generated: int

    def contains(self, z: np.ndarray, tol: float = 0.0) -> bool:
        """Whether ``z`` (n + m,) satisfies every row to within ``tol``."""
        return bool((self.P @ z - self.q).max() <= tol)

    def step(self, z: np.ndarray, d: np.ndarray, tol: float = 0.0) -> float:
        """The largest kappa in [0, 1] with ``z + kappa d`` in the set (the ratio test); NaN if z is not in it.

        Parameters
        ----------
        z, d
            The pair (x, v) and the direction (0, r - v), shapes (n + m,).
        tol
            How far outside a row ``z`` may lie and count as on it (the plant's integration error).
        """
        both = self.P @ np.column_stack([z, d])  # (one product for the slacks and the rates)
        slack = self.q - both[:, 0]
        if slack.min() < -tol:
            return math.nan
        rate = both[:, 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            ratios = np.where(rate > 0.0, np.maximum(slack, 0.0) / rate, np.inf)
        return float(min(1.0, ratios.min()))


def _normalized(P: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    norm = np.linalg.norm(P, axis=1)
    norm[norm == 0.0] = 1.0
    return P / norm[:, None], q / norm


class _Polytope:
    """``{z: P z <= q}`` as one HiGHS model, its rows added as they come: each redundancy test is an LP warm
    started from the last one's basis (a fraction of a millisecond), where a fresh solve per test would
    rebuild the model every time."""

    def __init__(self, dim: int) -> None:
        self._h = highspy.Highs()
        self._h.setOptionValue("output_flag", False)
        self._h.setOptionValue("presolve", "off")  # (an unbounded LP must say unbounded, not "or infeasible")
        # feasibility to well below LP_TOLERANCE (HiGHS's default 1e-7 would blur the redundancy verdicts)
        self._h.setOptionValue("primal_feasibility_tolerance", 1e-10)
        self._h.setOptionValue("dual_feasibility_tolerance", 1e-10)
        self._inf = highspy.kHighsInf
        self._h.addVars(dim, np.full(dim, -self._inf), np.full(dim, self._inf))
        self._h.changeObjectiveSense(highspy.ObjSense.kMaximize)
        self._cols = np.arange(dim, dtype=np.int32)
        self.P: list[np.ndarray] = []
        self.q: list[float] = []

    def add(self, row: np.ndarray, bound: float) -> None:
        self._h.addRow(-self._inf, float(bound), len(self._cols), self._cols, np.asarray(row, dtype=float))
        self.P.append(np.asarray(row, dtype=float))
        self.q.append(float(bound))

    def largest(self, row: np.ndarray) -> float | None:
        """``max row @ z`` over the polytope, ``None`` where unbounded (or no rows)."""
        if not self.q or not self.implies(row, np.inf):
            return None
        return float(self._h.getInfo().objective_function_value)

    def implies(self, row: np.ndarray, bound: float, without: int | None = None) -> bool:
        """Whether every z of the polytope (less its row ``without``) has ``row @ z <= bound``: an LP."""
        if not self.q:
            return False
        h = self._h
        h.changeColsCost(len(self._cols), self._cols, np.asarray(row, dtype=float))
        if without is not None:
            h.changeRowBounds(without, -self._inf, self._inf)
        h.run()
        status = h.getModelStatus()
        value = h.getInfo().objective_function_value
        if without is not None:
            h.changeRowBounds(without, -self._inf, self.q[without])
        if status == highspy.HighsModelStatus.kUnbounded:  # the row cuts the set
            return False
        if status == highspy.HighsModelStatus.kInfeasible:
            raise GovernorError("the O-infinity rows admit no (state, reference) pair: lower [governor.oinf] epsilon "
                                "or governor.prediction_margin, or widen the constraints")
        if status != highspy.HighsModelStatus.kOptimal:
            raise GovernorError(f"an O-infinity redundancy LP stopped: {h.modelStatusToString(status)}")
        return value <= bound + LP_TOLERANCE

    def pruned(self) -> tuple[np.ndarray, np.ndarray]:
        """The rows not implied by the others (each tested with itself relaxed; a row found redundant stays
        relaxed, so a pair of equal rows keeps one)."""
        keep = np.ones(len(self.q), dtype=bool)
        for i in range(len(self.q)):
            if self.implies(self.P[i], self.q[i], without=i):
                keep[i] = False
                self._h.changeRowBounds(i, -self._inf, self._inf)
                self.q[i] = self._inf
        P, q = np.array(self.P), np.array(self.q)
        return P[keep], q[keep]


def steady_rows(Ad: np.ndarray, Bd: np.ndarray, cd: np.ndarray, G: np.ndarray, H: np.ndarray, g0: np.ndarray,
                epsilon: float) -> tuple[np.ndarray, np.ndarray]:
    """The references whose equilibrium keeps every margin >= ``epsilon``: unit rows ``S v <= s`` in v alone.

    The equilibrium of v is ``x_ss = (I - Ad)^-1 (Bd v + cd)``; arguments as :func:`maximal_admissible_set`.

    Returns
    -------
    (S, s)
        Shapes (k, m) and (k,), k the margins that depend on v.
    """
    n, m = Bd.shape
    inv = np.linalg.solve(np.eye(n) - Ad, np.column_stack([Bd, cd]))
    S = -(G @ inv[:, :m] + H)
    s = g0 + G @ inv[:, m] - epsilon
    has_v = np.linalg.norm(S, axis=1) > 0.0
    if np.any(s[~has_v] < 0.0):  # a steady row without v is a constant
        raise GovernorError("a margin is below epsilon at every equilibrium: lower [governor.oinf] epsilon")
    return _normalized(S[has_v], s[has_v])


def maximal_admissible_set(Ad: np.ndarray, Bd: np.ndarray, cd: np.ndarray, G: np.ndarray, H: np.ndarray,
                           g0: np.ndarray, epsilon: float, max_index: int) -> OinfSet:
    """O-infinity of ``x+ = Ad x + Bd v + cd`` (v held) with ``G x + H v + g0 >= 0`` at every step.

    Parameters
    ----------
    Ad, Bd, cd
        The discretized loop, shapes (n, n), (n, m), (n,).
    G, H, g0
        The margins, shapes (q, n), (q, m), (q,).
    epsilon
        The steady-state tightening (margins' units), > 0.
    max_index
        The largest determination index tried [steps].

    Returns
    -------
    OinfSet
        Its rows in ``z = (x, v)``.

    Raises
    ------
    GovernorError
        For a loop that is not asymptotically stable (no finite determination), rows that admit no pair,
        or no determination within ``max_index`` steps.
    """
    n, m = Bd.shape
    rho = float(np.max(np.abs(np.linalg.eigvals(Ad)))) if n else 0.0
    if rho >= 1.0:
        raise GovernorError(f"the discretized closed loop's spectral radius is {rho:.6g} >= 1: O-infinity is finitely "
                            "determined only for an asymptotically stable loop")
    poly = _Polytope(n + m)
    for row, bound in zip(*steady_rows(Ad, Bd, cd, G, H, g0, epsilon), strict=True):
        poly.add(np.concatenate([np.zeros(n), row]), bound)
    generated = len(poly.q)
    # step k: x_k = Ad^k x + S_k (Bd v + cd), S_k = I + Ad + ... + Ad^(k-1); O_k = O_(k+1) ends the search
    Ak, Sk = np.eye(n), np.zeros((n, n))
    for k in range(max_index + 2):
        rows_P, rows_q = _normalized(-np.hstack([G @ Ak, G @ Sk @ Bd + H]), g0 + G @ Sk @ cd)
        new = [i for i in range(len(rows_q)) if not poly.implies(rows_P[i], rows_q[i])]
        if not new and k > 0:
            P, q = poly.pruned()
            return OinfSet(P, q, index=k - 1, generated=generated)
        generated += len(rows_q)
        for i in new:
            poly.add(rows_P[i], rows_q[i])
        Sk = Sk + Ak
        Ak = Ad @ Ak
    raise GovernorError(f"O-infinity is not determined within {max_index} steps: raise [governor.oinf] max_index, "
                        "or epsilon")


class OinfRG(Governor):
    """The scalar reference governor of a linear plant over its maximal output admissible set.

    Built once per run (the LPs); each update is one ratio test.  When ``(x, v)`` is no longer in the
    set (model mismatch, noise, a disturbance), the reference is held and ``inadmissible_hold``
    recorded.
    """

    name = "oinf"
    Options = OinfOptions
    linear_only = True
    uses_horizon = False

    def __init__(self, context, options: OinfOptions) -> None:
        super().__init__(context, options)
        loop = context.affine_loop()
        Ad, Bd, cd = loop.discretize(context.prediction_step)
        self._check_projection(*steady_rows(Ad, Bd, cd, loop.G, loop.H, loop.g0, options.epsilon))
        self.set = maximal_admissible_set(Ad, Bd, cd, loop.G, loop.H, loop.g0, options.epsilon, options.max_index)
        """The governor's :class:`OinfSet`."""

    def _check_projection(self, S: np.ndarray, s: np.ndarray) -> None:
        """Refuse a projection that allows targets O-infinity cannot reach: every reference of the projection's set
        (``Plant.reference_rows``) must keep its equilibrium's margins >= epsilon (an LP per steady row), else the
        governor would stop short of such a target for good, each update a c = 0."""
        ctx = self.context
        Hr, hr = ctx.plant.reference_rows(ctx.constraints)
        poly = _Polytope(S.shape[1])
        for row, bound in zip(Hr, hr, strict=True):
            poly.add(row, bound)
        beyond = 0.0
        for row, bound in zip(S, s, strict=True):
            if not poly.implies(row, bound):
                res = poly.largest(row)
                beyond = max(beyond, (np.inf if res is None else res - bound))
        if beyond > LP_TOLERANCE:
            raise ConfigError(f"governor.kind = 'oinf': the projection's set of targets reaches {beyond:.3g} beyond "
                              "the references whose equilibrium keeps every margin >= governor.oinf.epsilon = "
                              f"{self.options.epsilon:g}, where O-infinity would stop short for good; allowed "
                              f"governor.projection_inset raised by at least {beyond:.3g}, or a smaller epsilon")

    @classmethod
    def check_options(cls, options: Any, governor: Any, robust: bool) -> None:
        if robust:
            raise ConfigError("governor.kind = 'oinf' is nominal: O-infinity is built for one linear model; remove "
                              "[uncertainty] (or set its enabled = false), or use a robust bisection RG")
        if governor.predict_sampled:
            raise ConfigError("governor.predict_sampled = true: governor.kind = 'oinf' predicts the continuous loop's "
                              "exact discretization; allowed false")

    def run_metrics(self) -> dict[str, float]:
        return {"oinf_index_steps": self.set.index, "oinf_rows": len(self.set.q),
                "oinf_rows_generated": self.set.generated}

    def _z(self, s: np.ndarray, v: np.ndarray) -> np.ndarray:
        return np.concatenate([np.asarray(s, dtype=float), np.asarray(v, dtype=float)])

    def _reset(self, t0, s0, r, start) -> None:
        if not self.set.contains(self._z(s0, self.v), tol=STATE_TOLERANCE):
            raise GovernorError("the initial state is not in O-infinity with v0 held: its motion holding v0 breaks a "
                                "margin, or v0's equilibrium keeps one below governor.oinf.epsilon; start from an "
                                "equilibrium whose margins are >= epsilon")

    def _update(self, t: float, s: np.ndarray, target: np.ndarray) -> UpdateInfo:
        z = self._z(s, self.v)
        if target.tolist() == self.v.tolist():
            # nothing to move, but a pair that left the set is reported (one product: the plant is not the model)
            if not self.set.contains(z, tol=STATE_TOLERANCE):
                return UpdateInfo(status=Status.HOLD, events=(Event.INADMISSIBLE_HOLD,), extra={"c": 0.0})
            return UpdateInfo(status=Status.AT_TARGET, extra={"c": 1.0})
        d = np.concatenate([np.zeros(len(s)), target - self.v])
        kappa = self.set.step(z, d, tol=STATE_TOLERANCE)
        if math.isnan(kappa):  # (x, v) left the set: the plant is not the model
            return UpdateInfo(status=Status.HOLD, events=(Event.INADMISSIBLE_HOLD,), extra={"c": 0.0})
        self.v = target if kappa == 1.0 else self.v + kappa * (target - self.v)
        return UpdateInfo(extra={"c": kappa})
