"""The closed loop's parameters, assembled once per run.

:class:`ClosedLoopParams` holds what every consumer of a run needs: the plant
model, the controller and the model it believes in, the constraint set, the
governor's prediction loop when its model differs, the steps and the
attainable interval, with the three parameter vectors of the compiled
functions (``pm``, ``pc``, ``pk``) as read-only arrays.  The simulator, the
governor's context, the metrics, plots and the analysis take the vectors from
here, so that each is built once (``tests/test_params.py`` counts the builders).

The vectors' layouts are the name-to-index maps generated from the dataclass
fields (:data:`PM_INDEX`, :data:`PC_INDEX`, :data:`PK_INDEX`, re-exported from
the modules that own them); index a vector by name, never by number.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Protocol

import numpy as np

from .plants.rod.attainable import attainable_interval
from .plants.rod.constraints import CONSTRAINT_PARAM_INDEX, ConstraintConfig, ConstraintSet
from .plants.rod.control_laws import CONTROLLER_PARAM_INDEX, ControllerParams, controller_vector
from .plants.rod.model import MODEL_PARAM_INDEX, ModelParams

__all__ = ["ClosedLoopParams", "loop_vectors", "PM_INDEX", "PC_INDEX", "PK_INDEX"]

PM_INDEX = MODEL_PARAM_INDEX
"""Model vector ``pm``: name to position (the fields of :class:`coopctl.plants.rod.model.ModelParams`)."""
PC_INDEX = CONTROLLER_PARAM_INDEX
"""Controller vector ``pc``: name to position (see :data:`coopctl.plants.rod.control_laws.CONTROLLER_PARAM_NAMES`)."""
PK_INDEX = CONSTRAINT_PARAM_INDEX
"""Constraint vector ``pk``: name to position (see :data:`coopctl.plants.rod.constraints.CONSTRAINT_PARAM_NAMES`)."""


class _PredictionSection(Protocol):
    prediction_step: float


class RunParts(Protocol):
    """What :meth:`ClosedLoopParams.from_experiment` reads of a run: the fields of a :class:`coopctl.config.Experiment`.

    A protocol rather than the class itself, since the experiment file's layer
    (which knows the governors' options) stands above this one.
    """

    model: ModelParams
    controller: ControllerParams
    constraints: ConstraintConfig

    @property
    def fine_step(self) -> float: ...

    @property
    def controller_estimate(self) -> ModelParams: ...

    @property
    def prediction_model(self) -> ModelParams: ...

    @property
    def governor(self) -> _PredictionSection: ...


def _frozen(a: np.ndarray) -> np.ndarray:
    # read-only, so that no consumer can change a vector another one shares
    out = np.ascontiguousarray(a, dtype=float)
    out.flags.writeable = False
    return out


@dataclasses.dataclass(frozen=True, eq=False)
class ClosedLoopParams:
    """One closed loop's parameters and its three vectors, built once.

    Build it with :meth:`from_experiment` (a run) or :meth:`build` (a loop
    outside an experiment); derive related loops with :meth:`with_constraints`
    and :meth:`with_model`, which share the vectors that do not change.

    Attributes
    ----------
    model
        The plant (its physics and saturations).
    controller
        The pre-stabilizing controller's gains and thrust law.
    estimate
        The model the controller believes in (gravity compensation, gamma).
    constraints
        The constraint set resolved for ``model``.
    pm, pc, pk
        The model (15,), controller (14,) and constraint (13,) vectors, read-only.
    attainable
        ``(alpha_min, alpha_max)`` [rad], the plant's attainable equilibrium inclinations.
    fine_step
        The plant's integrator step [s] (``Experiment.fine_step``); ``None`` outside a run.
    prediction_step
        The governor's prediction step [s]; ``None`` outside a run.
    prediction
        The governor's prediction loop (its model, the same controller, the set resolved
        for it, untightened): ``None`` when it is this loop (see :attr:`predicted`).
    """

    model: ModelParams
    controller: ControllerParams
    estimate: ModelParams
    constraints: ConstraintSet
    pm: np.ndarray
    pc: np.ndarray
    pk: np.ndarray
    attainable: tuple[float, float]
    fine_step: float | None = None
    prediction_step: float | None = None
    prediction: ClosedLoopParams | None = None

    @classmethod
    def build(cls, model: ModelParams, controller: ControllerParams, estimate: ModelParams | None = None,
              constraints: ConstraintSet | ConstraintConfig | None = None, *, fine_step: float | None = None,
              prediction_step: float | None = None) -> ClosedLoopParams:
        """Assemble a loop from its parts, building each vector once.

        Parameters
        ----------
        model, controller
            Plant and controller.
        estimate
            The controller's model; default the plant.
        constraints
            A resolved set, or a ``[constraints]`` section to resolve for ``model``
            (default: the default section).
        fine_step, prediction_step
            Plant and prediction integrator steps [s], if known.
        """
        estimate = estimate or model
        attainable = attainable_interval(model)
        if not isinstance(constraints, ConstraintSet):
            constraints = ConstraintSet.build(constraints or ConstraintConfig(), model, attainable)
        return cls(model=model, controller=controller, estimate=estimate, constraints=constraints,
                   pm=_frozen(model.vector()), pc=_frozen(controller_vector(controller, estimate)),
                   pk=_frozen(constraints.vector()), attainable=attainable,
                   fine_step=fine_step, prediction_step=prediction_step)

    @classmethod
    def from_experiment(cls, exp: RunParts) -> ClosedLoopParams:
        """The run's loop: the experiment's plant, controller, controller model and constraint set.

        With a ``[governor.prediction_model]`` different from the plant, :attr:`prediction`
        holds the governor's loop (sharing ``pc``).
        """
        out = cls.build(exp.model, exp.controller, exp.controller_estimate, exp.constraints,
                        fine_step=exp.fine_step, prediction_step=exp.governor.prediction_step)
        pred = exp.prediction_model
        if pred != exp.model:
            out = dataclasses.replace(
                out, prediction=out.with_model(pred, ConstraintSet.build(exp.constraints, pred)))
        return out

    @property
    def predicted(self) -> ClosedLoopParams:
        """The governor's prediction loop: :attr:`prediction`, or this loop when the governor predicts the plant."""
        return self.prediction or self

    def with_constraints(self, constraints: ConstraintSet) -> ClosedLoopParams:
        """This loop with another constraint set (e.g. tightened): only ``pk`` is built anew."""
        if constraints == self.constraints:
            return self
        return dataclasses.replace(self, constraints=constraints, pk=_frozen(constraints.vector()), prediction=None)

    def with_model(self, model: ModelParams, constraints: ConstraintSet) -> ClosedLoopParams:
        """The same controller (and controller model) on another plant, e.g. a scenario of ``[uncertainty]``.

        ``pc`` is shared; ``pm`` and ``pk`` are built for the new plant and set.
        """
        return dataclasses.replace(self, model=model, constraints=constraints, pm=_frozen(model.vector()),
                                   pk=_frozen(constraints.vector()), attainable=attainable_interval(model),
                                   prediction=None)

    @property
    def integral_action(self) -> bool:
        """True when the controller has an integral state (``k_i > 0``)."""
        return self.controller.integral_action

    @property
    def n_states(self) -> int:
        """States of the loop that feed back: 7 with integral action, else 6 (see :attr:`ControllerParams.n_states`)."""
        return self.controller.n_states


@functools.lru_cache(maxsize=32)
def loop_vectors(model: ModelParams, controller: ControllerParams,
                 estimate: ModelParams | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(pm, pc)`` of a loop given by its parts, read-only, built once per process per loop.

    For the functions called with a model and a controller rather than a run
    (the analysis, the linearizations of :mod:`coopctl.plants.rod.equilibria`): a report
    calls a dozen of them on the same loop, and they share these vectors.

    Returns
    -------
    pm, pc
        Shapes (15,) and (14,).
    """
    return _frozen(model.vector()), _frozen(controller_vector(controller, estimate or model))
