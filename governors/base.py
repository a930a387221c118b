"""The governor interface.

A governor sits between the desired reference r = (x_d, alpha_d) and the
pre-stabilized loop: at each period it maps (time, measured state, r) to the
applied reference v = (x_a, alpha_a).  Every governor implements
:class:`Governor`; :class:`GovernorContext` gives it the prediction model,
the constraint set and a compiled rollout built once.
"""

from __future__ import annotations

import dataclasses
import math
import time
from abc import ABC, abstractmethod
from typing import Any, ClassVar

import numpy as np

from coopctl.constraints import ConstraintSet
from coopctl.control_laws import ControllerParams, controller_vector
from coopctl.equilibria import equilibrium_state
from coopctl.integrator import EnsembleResult, EnsembleRollout, Rollout, RolloutResult
from coopctl.model import ModelParams

__all__ = ["Governor", "GovernorContext", "UpdateInfo", "GovernorError", "NoOptions"]


class GovernorError(RuntimeError):
    """A governor cannot proceed (e.g. the initial state is not admissible)."""


@dataclasses.dataclass(frozen=True)
class NoOptions:
    """A governor without options of its own."""


@dataclasses.dataclass
class UpdateInfo:
    """What one update did.

    Attributes
    ----------
    rollouts
        Nonlinear rollouts run.
    status
        Short solver status (``"ok"``, ``"hold"``, ``"infeasible"``, ...).
    events
        Notable events (``"projected_reference"``, ``"inadmissible_hold"``, ...).
    time_s
        Wall time of the update [s] (filled in by :meth:`Governor.timed_update`).
    extra
        Governor-specific numbers (e.g. the bisection's c).
    """

    rollouts: int = 0
    status: str = "ok"
    events: tuple[str, ...] = ()
    time_s: float = 0.0
    extra: dict[str, float] = dataclasses.field(default_factory=dict)


class GovernorContext:
    """Everything a governor may use, built once per run.

    Parameters
    ----------
    model
        The governor's nominal prediction model.
    controller
        The pre-stabilizing controller (known to the governor).
    controller_estimate
        The model the controller uses for gravity compensation and gamma.
    constraints
        The constraint set, resolved for the prediction model; its
        steady-state interval is the (robust, when scenarios are given) set of
        admissible applied inclinations, already inset.
    period, horizon, prediction_step
        Governor period t_s, horizon t_h and the predictions' integrator step [s].
    scenarios
        Robust governors: the scenario plants of ``[uncertainty]`` with their
        constraint sets (same tightening as ``constraints``).  When given,
        :meth:`admissible` and :meth:`predict_robust` check every scenario in one
        compiled call (:class:`coopctl.integrator.EnsembleRollout`).
    """

    def __init__(self, model: ModelParams, controller: ControllerParams, controller_estimate: ModelParams,
                 constraints: ConstraintSet, period: float, horizon: float, prediction_step: float,
                 scenarios: tuple[tuple[ModelParams, ConstraintSet], ...] = ()) -> None:
        self.model = model
        self.controller = controller
        self.controller_estimate = controller_estimate
        self.constraints = constraints
        self.period = period
        self.horizon = horizon
        self.prediction_step = prediction_step
        self.horizon_steps = int(round(horizon / prediction_step))
        pc = controller_vector(controller, controller_estimate)
        self.rollout = Rollout(model.vector(), pc, constraints.vector(), prediction_step)
        self.scenarios = tuple(scenarios)
        self.ensemble = (EnsembleRollout(np.array([m.vector() for m, _ in self.scenarios]), pc,
                                         np.array([c.vector() for _, c in self.scenarios]), prediction_step)
                         if self.scenarios else None)
        self.scenario_steps = 0
        """Integrator steps run by the ensemble so far (its cost, summed over scenarios)."""
        self.sampled = None
        """:class:`coopctl.integrator.SampledEnsemble` when the governor predicts the sampled controller."""
        self.delay_line = None
        """The actuator FIFO of the sampled controller, set by the simulator before each update."""

    def use_sampled_prediction(self, sample_time: float, delay_samples: int, sampled_horizon: float) -> None:
        """Predict the controller as sampled at ``sample_time`` [s] with ``delay_samples`` of delay.

        The first ``sampled_horizon`` [s] of each prediction (0: all of it) run the
        sampled controller from the actuator FIFO's contents (:attr:`delay_line`),
        the rest the continuous closed loop; until the simulator provides the FIFO
        (at the start check), predictions are continuous.
        """
        from coopctl.integrator import SampledEnsemble

        if self.ensemble is None:  # a nominal governor: an ensemble of one
            self.ensemble = EnsembleRollout(self.rollout.pm[None], self.rollout.pc, self.rollout.pk[None],
                                            self.prediction_step)
        n_sub = max(1, int(math.ceil(sample_time / self.prediction_step - 1e-9)))
        span = sampled_horizon if sampled_horizon > 0 else self.horizon
        n_samples = int(round(span / sample_time))
        n_cont = self.horizon_steps - int(round(span / self.prediction_step))
        self.sampled = SampledEnsemble(self.ensemble, sample_time / n_sub, n_sub, n_samples, self.prediction_step,
                                       max(n_cont, 0))
        self.delay_samples = int(delay_samples)

    @property
    def robust(self) -> bool:
        """True when predictions run over the ``[uncertainty]`` scenarios."""
        return bool(self.scenarios)

    def predict(self, s: np.ndarray, v: np.ndarray, record: bool = False,
                stop_on_violation: bool = True, steps: int | None = None) -> RolloutResult:
        """Roll the nominal prediction model out from ``s`` with ``v`` held over the horizon."""
        return self.rollout.run(s, v, self.horizon_steps if steps is None else steps,
                                record=record, stop_on_violation=stop_on_violation)

    def predict_robust(self, s: np.ndarray, v: np.ndarray, stop_on_violation: bool = True,
                       steps: int | None = None) -> EnsembleResult | RolloutResult:
        """Every scenario's prediction (robust), else the nominal one; both have ``admissible`` and ``min_margins``."""
        if self.sampled is not None and self.delay_line is not None and steps in (None, self.horizon_steps):
            res = self.sampled.run(s, v, self.delay_line, stop_on_violation)
            self.scenario_steps += res.total_steps
            return res
        if self.ensemble is None or (self.sampled is not None and len(self.scenarios) == 0):
            return self.predict(s, v, stop_on_violation=stop_on_violation, steps=steps)
        res = self.ensemble.run(s, v, self.horizon_steps if steps is None else steps, stop_on_violation)
        self.scenario_steps += res.total_steps
        return res

    def admissible(self, s: np.ndarray, v: np.ndarray) -> bool:
        """True if holding ``v`` from ``s`` keeps every margin >= 0 over the horizon (every scenario, if robust)."""
        return self.predict_robust(s, v).admissible

    def equilibrium(self, v: np.ndarray) -> np.ndarray:
        """Equilibrium state of the prediction model for the reference ``v``, shape (7,)."""
        return equilibrium_state(v, self.model, self.controller, self.controller_estimate)

    def project(self, r: np.ndarray, inset: float = 0.0) -> np.ndarray:
        """The desired reference projected on the (robust) steady-state admissible set, shape (2,)."""
        return self.constraints.project_reference(r, inset=inset)


class Governor(ABC):
    """Base class of every governor.

    Subclasses set :attr:`name` and :attr:`Options` (a frozen dataclass of
    their ``[governor.<name>]`` keys) and implement :meth:`reset` and
    :meth:`update`.
    """

    name: ClassVar[str] = ""
    Options: ClassVar[type] = NoOptions
    variants: ClassVar[tuple[dict[str, Any], ...]] = ({},)
    """Option sets under which the shared governor test suite runs this governor."""

    def __init__(self, context: GovernorContext, options: Any) -> None:
        self.context = context
        self.options = options

    @abstractmethod
    def reset(self, t0: float, s0: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Start a run; return the initial applied reference, shape (2,).

        Raises
        ------
        GovernorError
            If the governor cannot start from ``s0``.
        """

    @abstractmethod
    def update(self, t: float, s: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, UpdateInfo]:
        """New applied reference (shape (2,)) from time t [s], state s (7,) and desired r (2,)."""

    def target(self, r: np.ndarray) -> np.ndarray:
        """Where the governor leads the applied reference for the desired ``r``, shape (2,).

        The projection of ``r`` on the (robust) steady-state admissible set; a
        governor that keeps v further inside (the ERG's repulsion) overrides it.
        """
        return self.context.project(r)

    def timed_update(self, t: float, s: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, UpdateInfo]:
        """:meth:`update`, with its wall time recorded in the info."""
        t0 = time.perf_counter()
        v, info = self.update(t, s, r)
        info.time_s = time.perf_counter() - t0
        return np.asarray(v, dtype=float), info
