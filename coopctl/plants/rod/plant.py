"""The rod behind the plant interface: :class:`RodPlant`, ``[plant] kind = "rod"``.

It names what the rod's modules define (:mod:`coopctl.plants.rod`): the records, the
symbolic closed loop compiled by :mod:`coopctl.kernel`, the margins and the steady-state
maps of :mod:`coopctl.plants.rod.equilibria`.  Nothing is computed here.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import numpy as np

from ...kernel import beta_d_function, closed_loop_rhs, margin_function, sampled_functions
from ...params import loop_vectors
from ...spec import ConfigError
from .. import Plant, PlantMetrics, Quantity
from .attainable import attainable_interval
from .closed_loop import CERTIFICATE_BOX
from .constraints import COMMAND_ROWS, CONSTRAINT_NAMES, ConstraintConfig, ConstraintSet
from .control_laws import THRUST_LAW_EQUATIONS, ControllerParams
from .equilibria import check_attainable, equilibrium_state, jacobians, steady_reference_intervals
from .metrics import METRIC_LABELS, METRIC_NAMES, ROBUST_METRIC_NAMES, rod_metrics
from .model import INPUTS, MEASURED_STATES, REFERENCE, STATE, ModelParams
from .noise import check_noise_tightening, noise_tightening, tighten
from .records import EQUILIBRIUM_DERIVED, InitialState, RodDisturbances, RodUncertainty
from .records import Reference as RodReference
from .sampled import sampled_loop_check

__all__ = ["RodPlant", "CERTIFICATE_BOX"]

_UNITS = {"x": "m", "x_dot": "m/s", "alpha": "rad", "alpha_dot": "rad/s", "beta": "rad", "beta_dot": "rad/s",
          "alpha_integral": "rad s", "u1": "N", "u2": "N m", "u3": "N"}
_DOCS = {"x": "object (UGV joint) position", "x_dot": "object velocity", "alpha": "object inclination",
         "alpha_dot": "inclination rate", "beta": "UAV attitude", "beta_dot": "UAV attitude rate",
         "alpha_integral": "the controller's integral of the inclination error", "u1": "UAV thrust",
         "u2": "UAV torque", "u3": "UGV force"}

def _quantities(names: tuple[str, ...]) -> tuple[Quantity, ...]:
    return tuple(Quantity(n, _UNITS[n], _DOCS[n]) for n in names)


class RodPlant(Plant):
    """The UAV-UGV rod of the paper, pre-stabilized by its inner attitude and outer rod loops."""

    name: ClassVar[str] = "rod"
    states: ClassVar[tuple[Quantity, ...]] = _quantities(STATE)
    references: ClassVar[tuple[Quantity, ...]] = _quantities(REFERENCE)
    inputs: ClassVar[tuple[Quantity, ...]] = _quantities(INPUTS)
    measured: ClassVar[tuple[str, ...]] = MEASURED_STATES
    Params: ClassVar[type] = ModelParams
    Controller: ClassVar[type] = ControllerParams
    Constraints: ClassVar[type] = ConstraintConfig
    Initial: ClassVar[type] = InitialState
    Reference: ClassVar[type] = RodReference
    Disturbances: ClassVar[type] = RodDisturbances
    Uncertainty: ClassVar[type] = RodUncertainty
    constraint_names: ClassVar[tuple[str, ...]] = CONSTRAINT_NAMES
    command_margins: ClassVar[tuple[str, ...]] = tuple(CONSTRAINT_NAMES[i] for i in COMMAND_ROWS)
    projected_reference: ClassVar[str] = REFERENCE[1]
    # the inner attitude loop relaxes at about 2860 1/s (kernel.attitude_relaxation_rate)
    stiff_state: ClassVar[str | None] = STATE[5]
    certificate_box: ClassVar[tuple[float, ...] | None] = CERTIFICATE_BOX
    animation: ClassVar[str | None] = "coopctl.plants.rod.animation:animate_run"
    analysis: ClassVar[str | None] = "coopctl.plants.rod.analysis"
    figures: ClassVar[dict[str, str]] = {"run": "coopctl.plants.rod.figures:plot_states",
                                         "overlay": "coopctl.plants.rod.figures:overlay_figure"}
    metric_names: ClassVar[tuple[str, ...]] = (*METRIC_NAMES, *ROBUST_METRIC_NAMES)
    metric_labels: ClassVar[dict[str, str]] = METRIC_LABELS

    @classmethod
    def initial_state(cls, initial: Any, table: dict[str, Any], params: Any, controller: Any, estimate: Any) -> Any:
        """With ``initial.at_equilibrium = true``: beta and the rates derived at the equilibrium of
        (x, alpha) (under a mismatched controller: at rest with the attitude loop settled)."""
        if not initial.at_equilibrium:
            return initial
        model = params
        given = sorted(set(table) & set(EQUILIBRIUM_DERIVED))
        if given:
            raise ConfigError(f"initial.{given[0]} cannot be given with initial.at_equilibrium = true "
                              "(it is derived from the equilibrium)")
        # checked first so that the message names initial.alpha, not the reference
        check_attainable(initial.alpha, model, "initial.alpha (with initial.at_equilibrium = true)")
        v = np.array([initial.x, initial.alpha])
        if estimate == model:
            beta = float(equilibrium_state(v, model, controller, estimate)[4])
        else:
            # under a mismatched controller the rest point of v = (x, alpha) lies elsewhere
            # (equilibria.equilibrium_alpha); the run starts at alpha at rest with the attitude
            # loop settled (beta = beta_d, u2 = 0), and the rod moves towards that rest point
            s = np.array([initial.x, 0.0, initial.alpha, 0.0, 0.0, 0.0, 0.0])
            beta = float(beta_d_function()(s, v, *loop_vectors(model, controller, estimate)))
        return dataclasses.replace(initial, beta=beta, x_dot=0.0, alpha_dot=0.0, beta_dot=0.0)

    @classmethod
    def sampled_check(cls, exp: Any, limits: bool = True) -> dict[str, Any] | None:
        """:func:`coopctl.plants.rod.sampled.sampled_loop_check`: the linearized sampled loop's verdict."""
        return sampled_loop_check(exp, limits=limits)

    @classmethod
    def noise_tightening(cls, params: Any, controller: Any, estimate: Any, constraints: Any,
                         interval: tuple[float, float], bounds: dict[str, float], h: float, n_steps: int, *,
                         noisy_controller: bool, scenarios: list[tuple[Any, Any]]) -> np.ndarray:
        """:func:`coopctl.plants.rod.noise.noise_tightening` (8,), after its check of the
        ``[constraints]`` section (:func:`~coopctl.plants.rod.noise.check_noise_tightening`)."""
        check_noise_tightening(constraints.config)
        return noise_tightening(params, controller, estimate, constraints, interval, bounds, h, n_steps,
                                noisy_controller=noisy_controller, scenarios=scenarios)

    @classmethod
    def tighten(cls, constraints: Any, delta: np.ndarray) -> Any:
        """:func:`coopctl.plants.rod.noise.tighten`."""
        return tighten(constraints, delta)

    @classmethod
    def reference_interval(cls, constraints: Any) -> tuple[float, float]:
        """The steady-state admissible inclinations [rad] (``ConstraintSet.steady_alpha``)."""
        return constraints.steady_alpha

    @classmethod
    def with_reference_interval(cls, constraints: Any, interval: tuple[float, float]) -> Any:
        """``constraints`` with ``steady_alpha = interval`` [rad] (not in the constraint vector)."""
        return dataclasses.replace(constraints, steady_alpha=(float(interval[0]), float(interval[1])))

    @classmethod
    def reference_rows(cls, constraints: Any) -> tuple[np.ndarray, np.ndarray]:
        """The rows of ``steady_alpha`` [rad] and, when the x bounds are on, of ``x_lo <= x_a <= x_hi`` [m]
        (lower before upper, alpha's first: the navigation field's order)."""
        lo, hi = constraints.admissible_reference_alpha()
        xlo, xhi = constraints.x_vector_bounds()
        rows = [([0.0, -1.0], -lo), ([0.0, 1.0], hi)]
        if np.isfinite(xlo):
            rows += [([-1.0, 0.0], -xlo), ([1.0, 0.0], xhi)]
        return np.array([r for r, _ in rows]), np.array([b for _, b in rows])

    @classmethod
    def run_summary(cls, metrics: dict[str, Any]) -> str:
        """ISE/IAE of alpha, its maximum, the settling time, the fall and the alpha bounds' violation (see
        :meth:`Plant.run_summary`)."""
        m = metrics
        settle = "never" if m["settling_time"] is None else f"{m['settling_time']:.3f} s"
        fell = f"at t = {m['fall_time']:.3f} s" if m.get("fall_time") is not None else "no"
        return (f"ISE/IAE = {m['ise_alpha']:.4f}/{m['iae_alpha']:.4f}, max alpha = {m['max_alpha']:.4f} rad, "
                f"settling time = {settle}, fell = {fell}, violated = {m['violated']}")

    @classmethod
    def caption(cls, exp: Any) -> str:
        """``"T_max = 0.85 N, feedforward thrust law (eq. (16))"``: the run's thrust limit and law."""
        law = exp.controller.thrust_law
        return f"T_max = {exp.model.T_max:g} N, {law} thrust law ({THRUST_LAW_EQUATIONS.get(law, law)})"

    @classmethod
    def named_values(cls, params: Any) -> dict[str, tuple[float, int]]:
        """``alpha_min`` and ``alpha_max``: the attainable interval of inclinations [rad]
        (:func:`coopctl.plants.rod.attainable.attainable_interval`)."""
        lo, hi = attainable_interval(params)
        return {"alpha_min": (lo, 1), "alpha_max": (hi, -1)}

    @classmethod
    def metrics(cls, traj: Any, target: np.ndarray, robust: bool) -> PlantMetrics:
        """The paper's metrics of the rod (:func:`coopctl.plants.rod.metrics.rod_metrics`)."""
        return rod_metrics(traj, target, robust)

    @classmethod
    def closed_loop(cls) -> Any:
        """``f(s[7], v[2], pm[15], pc[14]) -> s_dot[7]``: the closed loop with ground contact
        (:func:`coopctl.kernel.closed_loop_rhs`)."""
        return closed_loop_rhs()

    @classmethod
    def parts(cls) -> tuple[Any, Any]:
        """The controller ``(s, v, pm, pc) -> w[4]`` and the plant ``(s, w, pm) -> s_dot[7]``
        (:func:`coopctl.kernel.sampled_functions`)."""
        return sampled_functions()

    @classmethod
    def margins(cls) -> Any:
        """``(s, v, pm, pc, pk) -> margins[8]`` (:func:`coopctl.kernel.margin_function`)."""
        return margin_function()

    @classmethod
    def steady_state(cls, v: np.ndarray, params: Any, controller: Any, estimate: Any = None,
                     vectors: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """The equilibrium at ``v`` = (x_a [m], alpha_a [rad]), shape (7,)
        (:func:`coopctl.plants.rod.equilibria.equilibrium_state`)."""
        return equilibrium_state(v, params, controller, estimate, vectors)

    @classmethod
    def linearization(cls, v: np.ndarray, params: Any, controller: Any, estimate: Any = None, *,
                      include_integral: bool | None = None,
                      vectors: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``A`` (6, 6) or (7, 7) and ``B`` (6, 2) or (7, 2) at the equilibrium of ``v``
        (:func:`coopctl.plants.rod.equilibria.jacobians`)."""
        return jacobians(v, params, controller, estimate, include_integral=include_integral, vectors=vectors)

    @classmethod
    def constraint_set(cls, config: Any, params: Any) -> ConstraintSet:
        """:meth:`coopctl.plants.rod.constraints.ConstraintSet.build` for the plant ``params``."""
        return ConstraintSet.build(config, params)

    @classmethod
    def steady_references(cls, pm_rows: np.ndarray, pk_rows: np.ndarray, controller: Any, estimate: Any,
                          pc: np.ndarray | None = None) -> np.ndarray:
        """Admissible applied inclinations [rad] per plant, shape (N, 2)
        (:func:`coopctl.plants.rod.equilibria.steady_reference_intervals`)."""
        return steady_reference_intervals(pm_rows, pk_rows, controller, estimate, pc=pc)
