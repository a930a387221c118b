"""The closed loop's parameters, assembled once per run.

:class:`ClosedLoopParams` holds what every consumer of a run needs: the plant
model, the controller and the model it believes in, the constraint set, the
governor's prediction loop when its model differs, the steps and the
attainable interval, with the three parameter vectors of the compiled
functions (``pm``, ``pc``, ``pk``) as read-only arrays.  The simulator, the
governor's context, the metrics, plots and the analysis take the vectors from
here, so that each is built once (``tests/test_params.py`` counts the builders).

The records are the plant's (:class:`coopctl.plants.Plant`): this module only calls their
methods, ``model.vector()``, ``controller.vector(estimate)``, ``section.resolve(model)`` (a
``[constraints]`` record to its resolved set) and ``constraints.vector()``.  The vectors' layouts
are the plant's, generated from its records' fields (the rod's: ``MODEL_PARAM_INDEX`` of
:mod:`coopctl.plants.rod.model`, ``CONTROLLER_PARAM_INDEX``, ``CONSTRAINT_PARAM_INDEX``); index a
vector by name, never by number.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Protocol

import numpy as np

__all__ = ["ClosedLoopParams", "loop_vectors"]


class _PredictionSection(Protocol):
    prediction_step: float


class RunParts(Protocol):
    """What :meth:`ClosedLoopParams.from_experiment` reads of a run: the fields of a :class:`coopctl.config.Experiment`.

    A protocol rather than the class itself, since the experiment file's layer
    (which knows the governors' options) stands above this one.
    """

    model: Any
    controller: Any
    constraints: Any

    @property
    def fine_step(self) -> float: ...

    @property
    def controller_estimate(self) -> Any: ...

    @property
    def prediction_model(self) -> Any: ...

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
        The plant's parameters (its ``Params`` record: physics and saturations).
    controller
        The pre-stabilizing controller's record (its ``Controller``).
    estimate
        The model the controller believes in.
    constraints
        The constraint set resolved for ``model``.
    pm, pc, pk
        The model, controller and constraint vectors, read-only (the rod's: (15,), (14,) and (13,)).
    fine_step
        The plant's integrator step [s] (``Experiment.fine_step``); ``None`` outside a run.
    prediction_step
        The governor's prediction step [s]; ``None`` outside a run.
    prediction
        The governor's prediction loop (its model, the same controller, the set resolved
        for it, untightened): ``None`` when it is this loop (see :attr:`predicted`).
    """

    model: Any
    controller: Any
    estimate: Any
    constraints: Any
    pm: np.ndarray
    pc: np.ndarray
    pk: np.ndarray
    fine_step: float | None = None
    prediction_step: float | None = None
    prediction: ClosedLoopParams | None = None

    @classmethod
    def build(cls, model: Any, controller: Any, estimate: Any = None, constraints: Any = None, *,
              fine_step: float | None = None, prediction_step: float | None = None) -> ClosedLoopParams:
        """Assemble a loop from its parts, building each vector once.

        Parameters
        ----------
        model, controller
            Plant and controller.
        estimate
            The controller's model; default the plant.
        constraints
            A resolved set (with ``vector()``), or a ``[constraints]`` record to resolve for ``model``
            (with ``resolve(model)``).
        fine_step, prediction_step
            Plant and prediction integrator steps [s], if known.

        Raises
        ------
        TypeError
            Without ``constraints``.
        """
        estimate = estimate or model
        if constraints is None:
            raise TypeError("ClosedLoopParams.build needs the constraints: a resolved set or a [constraints] record")
        if not hasattr(constraints, "vector"):
            constraints = constraints.resolve(model)
        return cls(model=model, controller=controller, estimate=estimate, constraints=constraints,
                   pm=_frozen(model.vector()), pc=_frozen(controller.vector(estimate)),
                   pk=_frozen(constraints.vector()), fine_step=fine_step, prediction_step=prediction_step)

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
                out, prediction=out.with_model(pred, exp.constraints.resolve(pred)))
        return out

    @property
    def predicted(self) -> ClosedLoopParams:
        """The governor's prediction loop: :attr:`prediction`, or this loop when the governor predicts the plant."""
        return self.prediction or self

    def with_constraints(self, constraints: Any) -> ClosedLoopParams:
        """This loop with another constraint set (e.g. tightened): only ``pk`` is built anew."""
        if constraints == self.constraints:
            return self
        return dataclasses.replace(self, constraints=constraints, pk=_frozen(constraints.vector()), prediction=None)

    def with_model(self, model: Any, constraints: Any) -> ClosedLoopParams:
        """The same controller (and controller model) on another plant, e.g. a scenario of ``[uncertainty]``.

        ``pc`` is shared; ``pm`` and ``pk`` are built for the new plant and set.
        """
        return dataclasses.replace(self, model=model, constraints=constraints, pm=_frozen(model.vector()),
                                   pk=_frozen(constraints.vector()), prediction=None)

    @property
    def integral_action(self) -> bool:
        """True when the controller has an integral state (``k_i > 0``)."""
        return self.controller.integral_action

    @property
    def n_states(self) -> int:
        """States of the loop that feed back (the controller's ``n_states``; the rod's: 7 with integral action,
        else 6)."""
        return self.controller.n_states


@functools.lru_cache(maxsize=32)
def loop_vectors(model: Any, controller: Any, estimate: Any = None) -> tuple[np.ndarray, np.ndarray]:
    """``(pm, pc)`` of a loop given by its parts, read-only, built once per process per loop.

    For the functions called with a model and a controller rather than a run
    (the analysis, the linearizations of :mod:`coopctl.plants.rod.equilibria`): a report
    calls a dozen of them on the same loop, and they share these vectors.

    Returns
    -------
    pm, pc
        The plant's vectors (the rod's: shapes (15,) and (14,)).
    """
    return _frozen(model.vector()), _frozen(controller.vector(estimate or model))
