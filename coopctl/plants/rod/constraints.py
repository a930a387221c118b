"""The explicit constraint set shared by governors, metrics and tests.

Each constraint is a margin ``g_i(s, v) >= 0``; the margins are CasADi
expressions of the closed loop (:func:`margins_expr`; the functions built from
them are in :mod:`coopctl.kernel`), so the compiled rollouts evaluate them on
every integrator step (the fine grid).  Margins are in rad for the angle
bounds, in m for the position bounds, and relative (fraction of the limit)
for the force bounds.  A disabled constraint reads as :data:`DISABLED`.

Default set (see the README): ``alpha`` in ``[alpha_min + 0.02, alpha_max - 0.02]``
rad and ``|f_t| <= (1 - 0.02) T_max L``.  The alpha margin keeps the governed
loop off alpha_max, where the feedforward loop under a saturated thrust has an
equilibrium and a margin-free governor stalls; the f_t bound keeps the
outer-loop request inside what the thrust can deliver.  Both margins stay
below what the paper's RG case leaves (0.068 rad and 6 % at alpha_d = 3 pi/4
with T_max = 0.85 N).
"""

from __future__ import annotations

import dataclasses
import math

import casadi as ca
import numpy as np

from ...spec import ConfigError, param, validate
from .. import DISABLED_MARGIN
from .attainable import attainable_interval
from .model import IA, IX, ModelParams, Named, as_named, derived

__all__ = ["ConstraintConfig", "ConstraintSet", "CONSTRAINT_NAMES", "COMMAND_ROWS", "CONSTRAINT_PARAM_NAMES",
           "CONSTRAINT_PARAM_INDEX", "DISABLED", "margins_expr"]

CONSTRAINT_NAMES = (
    "alpha_upper", "alpha_lower", "tangential_force", "thrust_request",
    "torque_request", "force_request", "x_upper", "x_lower",
)
"""Names of the margins, in the order of the margin vector."""
COMMAND_ROWS = tuple(CONSTRAINT_NAMES.index(n) for n in
                     ("tangential_force", "thrust_request", "torque_request", "force_request"))
"""Rows of the margins of the controller's commands (f_t and the input requests): a sampled
controller's held, delayed commands are judged on these."""
DISABLED = DISABLED_MARGIN
"""Value a disabled margin takes (the plant interface's :data:`coopctl.plants.DISABLED_MARGIN`)."""
N_CONSTRAINTS = len(CONSTRAINT_NAMES)


@dataclasses.dataclass(frozen=True)
class ConstraintConfig:
    """The ``[constraints]`` section."""

    alpha_bounds: bool = param(True, "keep alpha in [alpha_min + alpha_margin, alpha_max - alpha_margin]")
    alpha_margin: float = param(0.02, "tightening of the attainable alpha interval", unit="rad", ge=0)
    tangential_force: bool = param(True, "keep |f_t| <= (1 - tangential_margin) T_max L")
    tangential_margin: float = param(0.02, "relative tightening of the tangential force bound",
                                     ge=0, lt=1)
    input_requests: bool = param(False, "keep the unsaturated thrust, torque and force requests "
                                        "within the saturations (1)")
    x_bounds: bool = param(False, "keep x in [x_min, x_max]")
    x_min: float = param(-10.0, "lower bound on x", unit="m")
    x_max: float = param(10.0, "upper bound on x", unit="m")

    def __post_init__(self) -> None:
        validate(self, "constraints")
        if not self.x_min < self.x_max:
            raise ConfigError(f"constraints.x_min = {self.x_min!r} must be below constraints.x_max = "
                              f"{self.x_max!r}")

    def resolve(self, model: ModelParams, attainable: tuple[float, float] | None = None) -> ConstraintSet:
        """This section resolved for the plant ``model`` (:meth:`ConstraintSet.build`)."""
        return ConstraintSet.build(self, model, attainable)


@dataclasses.dataclass(frozen=True)
class ConstraintSet:
    """The constraint set resolved for one plant: bounds as numbers.

    Attributes
    ----------
    alpha_lo, alpha_hi
        Tightened inclination bounds [rad].
    f_t_limit
        Bound on |f_t| [N m].
    enabled
        Which margins are active, shape (8,), in :data:`CONSTRAINT_NAMES` order.
    attainable
        ``(alpha_min, alpha_max)`` [rad], the plant's attainable equilibrium inclinations the set was
        resolved from (not in the constraint vector).
    """

    config: ConstraintConfig
    alpha_lo: float
    alpha_hi: float
    f_t_limit: float
    x_lo: float
    x_hi: float
    enabled: tuple[bool, ...]
    steady_alpha: tuple[float, float]
    attainable: tuple[float, float]

    @classmethod
    def build(cls, config: ConstraintConfig, model: ModelParams,
              attainable: tuple[float, float] | None = None) -> ConstraintSet:
        """Resolve ``config`` for the plant ``model``.

        ``attainable`` is the plant's attainable interval [rad] when the caller has it
        (:class:`coopctl.params.ClosedLoopParams`); computed here otherwise.

        Raises
        ------
        ConfigError
            If the margin leaves an empty alpha interval.
        """
        lo, hi = attainable_interval(model) if attainable is None else attainable
        m = config.alpha_margin
        if lo + m >= hi - m:
            raise ConfigError(f"constraints.alpha_margin = {m!r} rad leaves no admissible alpha: "
                              f"allowed [0, {(hi - lo) / 2:.6g}) rad for this T_max")
        req = config.input_requests
        enabled = (config.alpha_bounds, config.alpha_bounds, config.tangential_force,
                   req, req, req, config.x_bounds, config.x_bounds)
        f_t_limit = (1.0 - config.tangential_margin) * model.T_max * model.L
        # steady state: alpha within its bounds and the equilibrium f_t =
        # M_a L g cos(alpha) within the tangential bound
        ss_lo, ss_hi = (lo + m, hi - m) if config.alpha_bounds else (lo, hi)
        if config.tangential_force:
            c = min(1.0, f_t_limit / (derived(model)["M_a"] * model.L * model.g))
            ss_lo, ss_hi = max(ss_lo, math.acos(c)), min(ss_hi, math.acos(-c))
        return cls(config=config, alpha_lo=lo + m, alpha_hi=hi - m, f_t_limit=f_t_limit,
                   x_lo=config.x_min, x_hi=config.x_max, enabled=enabled, steady_alpha=(ss_lo, ss_hi),
                   attainable=(lo, hi))

    @classmethod
    def vector_names(cls) -> tuple[str, ...]:
        """Names of the constraint vector's entries: the numeric bounds (the float fields), then the enable flags."""
        bounds = tuple(f.name for f in dataclasses.fields(cls) if f.type in ("float", float))
        return (*bounds, *(f"enabled_{n}" for n in CONSTRAINT_NAMES))

    def tightened(self, delta: float) -> ConstraintSet:
        """A copy with every bound tightened by ``delta`` (rad, m, or relative for forces).

        Governors check their predictions against a slightly tightened set so
        that the prediction's discretization error (below 2e-5 rad with the
        default steps) cannot turn a predicted-admissible move into a
        violation of the plant.
        """
        if delta == 0:
            return self
        lo, hi = self.steady_alpha
        return dataclasses.replace(
            self, alpha_lo=self.alpha_lo + delta, alpha_hi=self.alpha_hi - delta,
            f_t_limit=self.f_t_limit * (1 - delta), x_lo=self.x_lo + delta, x_hi=self.x_hi - delta,
            steady_alpha=(lo + delta, hi - delta))

    def vector(self) -> np.ndarray:
        """Constraint vector of the compiled rollouts, shape (13,), in :data:`CONSTRAINT_PARAM_NAMES` order.

        Built once per run, by :class:`coopctl.params.ClosedLoopParams`: take it from there.
        """
        return np.array([*(getattr(self, n) for n in CONSTRAINT_PARAM_NAMES[:N_BOUNDS]), *map(float, self.enabled)])

    def admissible_reference_alpha(self) -> tuple[float, float]:
        """Steady-state admissible interval for the reference inclination [rad].

        The alpha bounds intersected with the inclinations whose equilibrium
        tangential force ``M_a L g cos(alpha)`` meets the f_t bound.
        """
        return self.steady_alpha

    def project_reference(self, r: np.ndarray, inset: float = 0.0) -> np.ndarray:
        """Clip a desired reference onto the steady-state admissible set, shape (2,).

        ``inset`` [rad, m] shrinks the set first (a governor whose navigation
        field repels from the bounds projects inside its repulsion zone).
        """
        lo, hi = self.admissible_reference_alpha()
        out = np.array(r, dtype=float)
        out[1] = min(max(out[1], lo + inset), hi - inset)
        if self.config.x_bounds:
            out[0] = min(max(out[0], self.x_lo + inset), self.x_hi - inset)
        return out

    def x_vector_bounds(self) -> tuple[float, float]:
        """x bounds [m] (infinite when disabled)."""
        if self.config.x_bounds:
            return self.x_lo, self.x_hi
        return -np.inf, np.inf


CONSTRAINT_PARAM_NAMES = ConstraintSet.vector_names()
"""Names of the constraint vector's entries, in order (generated from :class:`ConstraintSet`'s fields)."""
CONSTRAINT_PARAM_INDEX = {n: i for i, n in enumerate(CONSTRAINT_PARAM_NAMES)}
"""Position of each entry in the constraint vector (``pk[CONSTRAINT_PARAM_INDEX["f_t_limit"]]``)."""
N_BOUNDS = len(CONSTRAINT_PARAM_NAMES) - N_CONSTRAINTS
N_PK = len(CONSTRAINT_PARAM_NAMES)


def margins_expr(s: ca.SX, signals: dict, pm: ca.SX, pk: ca.SX) -> ca.SX:
    """Symbolic margin vector, shape (8,), in :data:`CONSTRAINT_NAMES` order.

    Parameters
    ----------
    s
        State, shape (7,).
    signals
        Output of :func:`coopctl.plants.rod.control_laws.control_signals` at ``s``.
    pm
        Plant parameter vector (for the saturation levels).
    pk
        Constraint vector of :meth:`ConstraintSet.vector`, shape (13,).
    """

    p = as_named(pm)
    k = Named(CONSTRAINT_PARAM_INDEX, pk)
    ratio = signals["thrust_ratio"]
    raw = {
        "alpha_upper": k.alpha_hi - s[IA],
        "alpha_lower": s[IA] - k.alpha_lo,
        "tangential_force": 1.0 - ca.fabs(signals["f_t"]) / k.f_t_limit,
        "thrust_request": ca.fmin(ratio, 1.0 - ratio),
        "torque_request": 1.0 - ca.fabs(signals["u2_request"]) / p.tau_max,
        "force_request": 1.0 - ca.fabs(signals["u3_request"]) / p.F_max,
        "x_upper": k.x_hi - s[IX],
        "x_lower": s[IX] - k.x_lo,
    }
    return ca.vertcat(*[ca.if_else(getattr(k, f"enabled_{n}") > 0.5, raw[n], DISABLED) for n in CONSTRAINT_NAMES])
