"""The rod's records of the sections that are the plant's: ``[initial]``, ``[reference]``, ``[disturbances]``
and ``[uncertainty]`` (the rod's additions to the shared parts).

The framework reads them through :class:`coopctl.plants.rod.plant.RodPlant` (its ``Initial``,
``Reference``, ``Disturbances`` and ``Uncertainty``); their fields are the rod's.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, ClassVar

import numpy as np

from ...disturbances import DisturbanceConfig
from ...spec import param, validate
from ...uncertainty import UncertaintyConfig
from .model import MEASURED_STATES, ModelParams

__all__ = ["InitialState", "Reference", "RodDisturbances", "RodUncertainty", "EQUILIBRIUM_DERIVED"]


EQUILIBRIUM_DERIVED = ("beta", "x_dot", "alpha_dot", "beta_dot")
"""The ``[initial]`` keys that ``at_equilibrium = true`` derives (and that may not be given with it)."""


@dataclasses.dataclass(frozen=True)
class InitialState:
    """The ``[initial]`` section: the initial state, defaults from section "Simulations"."""

    x: float = param(0.0, "object position", unit="m")
    x_dot: float = param(0.0, "object velocity", unit="m/s")
    alpha: float = param(math.pi / 2, "object inclination, in [0, pi]", unit="rad", ge=0, le=math.pi)
    alpha_dot: float = param(0.0, "inclination rate", unit="rad/s")
    beta: float = param(math.pi / 2, "UAV attitude", unit="rad", ge=-2 * math.pi, le=2 * math.pi)
    beta_dot: float = param(0.0, "UAV attitude rate", unit="rad/s")
    at_equilibrium: bool = param(False, "start at rest at the closed-loop equilibrium of (x, alpha): beta "
                                        "and the rates are derived, and must not be given")

    def __post_init__(self) -> None:
        validate(self, "initial")

    def derived_keys(self) -> tuple[str, ...]:
        """Fields derived from the equilibrium when ``at_equilibrium`` (the file may not set them)."""
        return EQUILIBRIUM_DERIVED if self.at_equilibrium else ()

    def vector(self) -> Any:
        """The closed-loop initial state, shape (7,) (integral state 0)."""
        return np.array([self.x, self.x_dot, self.alpha, self.alpha_dot, self.beta, self.beta_dot, 0.0])


@dataclasses.dataclass(frozen=True)
class Reference:
    """The ``[reference]`` section: the desired set-point (x_d, alpha_d)."""

    x: float = param(0.5, "desired object position x_d", unit="m")
    alpha: float = param(3 * math.pi / 4, "desired inclination alpha_d, in [0, pi]", unit="rad",
                         ge=0, le=math.pi)

    def __post_init__(self) -> None:
        validate(self, "reference")

    def vector(self) -> Any:
        """(x_d [m], alpha_d [rad]), shape (2,)."""
        return np.array([self.x, self.alpha])


@dataclasses.dataclass(frozen=True)
class RodDisturbances(DisturbanceConfig):
    """The rod's ``[disturbances]``: the shared keys and a constant torque on the rod joint."""

    MEASURED: ClassVar[tuple[str, ...]] = MEASURED_STATES

    rod_torque: float = param(0.0, "constant unmodelled torque on the rod joint of the simulated plant, "
                                   "positive towards larger alpha", unit="N m")


@dataclasses.dataclass(frozen=True)
class RodUncertainty(UncertaintyConfig):
    """The rod's ``[uncertainty]``: the shared keys and the interval of the torque on the rod joint."""

    PARAMS: ClassVar[type | None] = ModelParams
    MEASURED: ClassVar[tuple[str, ...]] = MEASURED_STATES
    DISTURBANCES: ClassVar[dict[str, str]] = {"disturbance_torque": "rod_torque"}

    disturbance_torque: tuple = param((), "interval [lo, hi] of a constant torque on the rod joint that the "
                                          "governor must be robust to (a box key, like [uncertainty.model])",
                                      unit="N m")
