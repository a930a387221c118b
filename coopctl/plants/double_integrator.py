"""``kind = "double_integrator"``: the linear benchmark plant, a mass under PD position feedback.

``p'' = u / mass`` with ``u = k_p (v - p) - k_d w``: states p [m] and w [m/s], one reference (the position
setpoint v [m]), position limits ``p_min <= p <= p_max`` and a force limit ``|u| <= u_max``, each a margin
of its own (four affine margins).  The equilibrium of v is (v, 0) with u = 0, so the steady-state admissible
set is ``[p_min, p_max]`` less the tightening.  It is the yardstick of the reference-governor literature:
its exact reference governor is O-infinity's (``governor.kind = "oinf"``, :mod:`governors.oinf`), against
which the governors that predict are compared (``experiments/linear/``, ``tests/test_oinf.py``).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import casadi as ca
import numpy as np

from ..disturbances import DisturbanceConfig
from ..spec import ConfigError, param, validate
from ..uncertainty import UncertaintyConfig
from . import Plant, Quantity

__all__ = ["DoubleIntegratorPlant"]


@dataclasses.dataclass(frozen=True)
class Params:
    """The ``[model]`` section."""

    mass: float = param(1.0, "the moving mass", unit="kg", gt=0)

    def __post_init__(self) -> None:
        validate(self, "model")

    def vector(self) -> list[float]:
        """``pm``: (mass,)."""
        return [self.mass]

    def replace(self, **changes: Any) -> Params:
        """A copy with ``changes`` applied (validated)."""
        return dataclasses.replace(self, **changes)


@dataclasses.dataclass(frozen=True)
class Controller:
    """The ``[controller]`` section: the PD position law."""

    k_p: float = param(1.0, "position gain", unit="N/m", gt=0)
    k_d: float = param(1.2, "velocity gain", unit="N s/m", gt=0)
    integral_action = False
    n_states = 2

    def __post_init__(self) -> None:
        validate(self, "controller")

    def vector(self, estimate: Any = None) -> list[float]:
        """``pc``: (k_p, k_d); the law needs no model estimate."""
        return [self.k_p, self.k_d]


@dataclasses.dataclass(frozen=True)
class ConstraintSet:
    """The limits resolved for a run, tightened by ``delta`` (m and N alike) and with the steady interval of p."""

    p_min: float
    p_max: float
    u_max: float
    delta: float = 0.0
    interval: tuple[float, float] = (-np.inf, np.inf)
    enabled = (True, True, True, True)

    def vector(self) -> np.ndarray:
        """``pk``, shape (4,): the bounds of ``p_max - p``, ``p - p_min``, ``u_max - u``, ``u_max + u``."""
        d = self.delta
        return np.array([self.p_max - d, -self.p_min - d, self.u_max - d, self.u_max - d])

    def tightened(self, delta: float) -> ConstraintSet:
        """Every bound moved inwards by ``delta`` more."""
        return dataclasses.replace(self, delta=self.delta + float(np.max(delta)))

    def with_steady_interval(self, lo: float, hi: float) -> ConstraintSet:
        """The set with the steady interval of the setpoint [m]."""
        return dataclasses.replace(self, interval=(lo, hi))

    def project_reference(self, r: np.ndarray, inset: float = 0.0) -> np.ndarray:
        """The setpoint (1,) clipped to the steady interval, ``inset`` [m] inside it."""
        lo, hi = self.interval
        return np.clip(np.asarray(r, dtype=float), lo + inset, hi - inset)


@dataclasses.dataclass(frozen=True)
class Constraints:
    """The ``[constraints]`` section."""

    p_min: float = param(-1.0, "smallest position", unit="m")
    p_max: float = param(1.0, "largest position", unit="m")
    u_max: float = param(0.5, "largest force magnitude", unit="N", gt=0)

    def __post_init__(self) -> None:
        validate(self, "constraints")
        if self.p_min >= self.p_max:
            raise ConfigError(f"constraints.p_min = {self.p_min!r} m: allowed below constraints.p_max = "
                              f"{self.p_max!r} m")

    def resolve(self, model: Params) -> ConstraintSet:
        """The constraint set of a run (the limits do not depend on the model)."""
        return ConstraintSet(self.p_min, self.p_max, self.u_max)


@dataclasses.dataclass(frozen=True)
class Initial:
    """The ``[initial]`` section."""

    p: float = param(0.0, "start position", unit="m")
    w: float = param(0.0, "start velocity", unit="m/s")

    def __post_init__(self) -> None:
        validate(self, "initial")

    def vector(self) -> np.ndarray:
        """The start state (p, w), shape (2,)."""
        return np.array([self.p, self.w])


@dataclasses.dataclass(frozen=True)
class Reference:
    """The ``[reference]`` section."""

    p: float = param(0.9, "desired position", unit="m")

    def __post_init__(self) -> None:
        validate(self, "reference")

    def vector(self) -> np.ndarray:
        """The desired setpoint, shape (1,)."""
        return np.array([self.p])


@dataclasses.dataclass(frozen=True)
class Disturbances(DisturbanceConfig):
    """The ``[disturbances]`` section (the shared keys)."""


@dataclasses.dataclass(frozen=True)
class Uncertainty(UncertaintyConfig):
    """The ``[uncertainty]`` section: a box over ``[model]`` (the mass)."""

    PARAMS = Params


def _symbols() -> tuple[ca.SX, ca.SX, ca.SX, ca.SX, ca.SX]:
    """(s, v, pm, pc, u): the symbols and the PD law's force, written once for the loop and the margins."""
    s, v = ca.SX.sym("s", 2), ca.SX.sym("v", 1)
    pm, pc = ca.SX.sym("pm", 1), ca.SX.sym("pc", 2)
    return s, v, pm, pc, pc[0] * (v[0] - s[0]) - pc[1] * s[1]


class DoubleIntegratorPlant(Plant):
    """The double integrator under PD feedback (see the module)."""

    name = "double_integrator"
    states = (Quantity("p", "m", "position"), Quantity("w", "m/s", "velocity"))
    references = (Quantity("p", "m", "position setpoint"),)
    inputs = (Quantity("u", "N", "force"),)
    Params, Controller, Constraints, Initial, Reference = Params, Controller, Constraints, Initial, Reference
    Disturbances, Uncertainty = Disturbances, Uncertainty
    constraint_names = ("p_below_max", "p_above_min", "u_below_max", "u_above_min")
    command_margins = ("u_below_max", "u_above_min")
    projected_reference = "p"

    @classmethod
    def closed_loop(cls) -> ca.Function:
        s, v, pm, pc, u = _symbols()
        return ca.Function("double_integrator_rhs", [s, v, pm, pc], [ca.vertcat(s[1], u / pm[0])])

    @classmethod
    def margins(cls) -> ca.Function:
        s, v, pm, pc, u = _symbols()
        pk = ca.SX.sym("pk", 4)
        g = ca.vertcat(pk[0] - s[0], pk[1] + s[0], pk[2] - u, pk[3] + u)
        return ca.Function("double_integrator_margins", [s, v, pm, pc, pk], [g])

    @classmethod
    def steady_state(cls, v: np.ndarray, params: Any, controller: Any, estimate: Any = None,
                     vectors: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        return np.array([float(v[0]), 0.0])

    @classmethod
    def linearization(cls, v: np.ndarray, params: Any, controller: Any, estimate: Any = None, *,
                      include_integral: bool | None = None,
                      vectors: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
        f = cls.closed_loop()
        pm, pc = vectors if vectors is not None else (params.vector(), controller.vector())
        s, vs = ca.SX.sym("s", 2), ca.SX.sym("v", 1)
        rhs = f(s, vs, pm, pc)
        jac = ca.Function("j", [s, vs], [ca.jacobian(rhs, s), ca.jacobian(rhs, vs)])
        A, B = jac(cls.steady_state(v, params, controller), v)
        return np.asarray(A, dtype=float), np.asarray(B, dtype=float)

    @classmethod
    def constraint_set(cls, config: Constraints, params: Params) -> ConstraintSet:
        return config.resolve(params)

    @classmethod
    def steady_references(cls, pm_rows: np.ndarray, pk_rows: np.ndarray, controller: Any, estimate: Any,
                          pc: np.ndarray | None = None) -> np.ndarray:
        # the equilibrium (v, 0) has u = 0: only the position margins bound v
        return np.array([[-pk[1], pk[0]] for pk in np.atleast_2d(pk_rows)])
