"""Experiment files: TOML in, a frozen, validated :class:`Experiment` out.

Sections and keys (defaults are the paper's):

- ``[plant]``: :class:`PlantConfig`, which plant (:mod:`coopctl.plants.registry`; default the rod)
- ``[model]``: the selected plant's ``Params`` record (the rod's:
  :class:`coopctl.plants.rod.model.ModelParams`); so are ``[nominal_model]``,
  ``[controller_model]``, ``[governor.prediction_model]`` and the keys of ``[uncertainty.model]``
- ``[controller]``: :class:`coopctl.plants.rod.control_laws.ControllerParams`
- ``[initial]``: :class:`InitialState`
- ``[reference]``: :class:`Reference` (the desired set-point)
- ``[governor]``: :class:`GovernorConfig`; each kind's own keys go in
  ``[governor.<kind>]`` and ``[governor.prediction_model]`` overrides model
  keys for the governor's prediction
- ``[constraints]``: :class:`coopctl.plants.rod.constraints.ConstraintConfig`
- ``[simulation]``: :class:`SimulationConfig`
- ``[nominal_model]``: the model the controller and the governor believe in;
  when present, ``[model]`` (the true plant), ``[controller_model]`` and
  ``[governor.prediction_model]`` each start from it, so varying a ``[model]``
  key changes the plant only.  When absent (older files), all three start from
  ``[model]``: the beliefs then inherit every plant key they do not list.
- ``[uncertainty]``: :class:`coopctl.uncertainty.UncertaintyConfig`, the box a
  robust governor predicts over

Unknown sections or keys, wrong types and out-of-range values raise
:class:`coopctl.spec.ConfigError` naming the key and its allowed range.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import tomllib
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
import tomli_w

from governors import REGISTRY, options_class, options_for, resolve_kind

from .kernel import CERT_FIRST_STEPS, beta_d_function
from .params import loop_vectors
from .plants import Plant
from .plants.registry import DEFAULT as DEFAULT_PLANT
from .plants.registry import check_runnable
from .plants.registry import resolve_kind as resolve_plant
from .plants.rod.constraints import ConstraintConfig
from .plants.rod.control_laws import ControllerParams
from .plants.rod.equilibria import check_attainable, equilibrium_state
from .plants.rod.model import MEASURED_STATES, ModelParams
from .spec import ConfigError, from_mapping, param, state_bounds, table_value, to_mapping, to_table, validate
from .uncertainty import (
    UncertaintyConfig,
    check_noise_in_box,
    check_plant_in_box,
    scenario_models,
    uncertainty_from_table,
)

__all__ = [
    "Experiment", "PlantConfig", "InitialState", "Reference", "GovernorConfig", "SimulationConfig", "DisturbanceConfig",
    "load_experiment", "parse_experiment", "plant_of", "run_plant", "apply_overrides", "parse_set", "dump_experiment",
]

SECTIONS = ("title", "plant", "model", "nominal_model", "controller", "controller_model", "initial", "reference",
            "governor", "constraints", "disturbances", "uncertainty", "simulation", "sweep")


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
class GovernorConfig:
    """The ``[governor]`` section.

    ``options`` holds the validated option records of every ``[governor.<kind>]``
    sub-table present (by kind name); ``prediction_model`` the governor's own
    model (``None``: the plant's).
    """

    kind: str = param("none", "governor name in the registry, or 'package.module:ClassName'")
    period: float = param(0.2, "governor period t_s", unit="s", gt=0)
    horizon: float = param(15.0, "prediction horizon t_h", unit="s", gt=0)
    prediction_step: float = param(0.01, "integrator step of the governor's predictions",
                                   unit="s", gt=0, le=0.05)
    prediction_margin: float = param(1e-4, "extra tightening of every constraint in the governor's "
                                           "predictions (rad, m, or relative)", ge=0, lt=0.1)
    projection_inset: float = param(0.005, "how far inside the steady-state admissible set an unreachable "
                                           "desired reference is projected (without [uncertainty]; with it, "
                                           "uncertainty.inset)", unit="rad", ge=0, lt=0.5)
    predict_sampled: bool = param(False, "predict the controller as sampled and its commands as delayed "
                                         "(disturbances.controller_sample_time, actuator_delay), from the "
                                         "actuator FIFO's current contents")
    sampled_horizon: float = param(1.0, "with predict_sampled: the sampled part of each prediction, the rest "
                                        "of the horizon continuous; 0 = the whole horizon sampled", unit="s",
                                   ge=0)
    terminal_condition: bool = param(True, "a prediction is admissible only if it enters a certified invariant "
                                           "set of its reference (the equilibrium's Lyapunov ellipsoid) within "
                                           "the horizon, every margin kept up to entry (loops without integral "
                                           "action); false: the paper's finite-horizon verdict, which checks "
                                           "nothing after the horizon (for comparison and the C export)")
    early_termination: bool = param(True, "stop a prediction at its entry into the certified set (the terminal "
                                          "condition's verdict is then known); false runs it on to the horizon's "
                                          "end, the margins after entry checked too")
    plugin_path: tuple = param((), "folders searched for a 'module:Class' kind's module before the installed "
                                   "import path (relative: to the experiment file's folder); the current "
                                   "directory is never searched unless listed here")
    options: Mapping[str, Any] = dataclasses.field(default_factory=lambda: MappingProxyType({}))
    prediction_model: ModelParams | None = None

    def __post_init__(self) -> None:
        validate(self, "governor")
        for p in self.plugin_path:
            if not isinstance(p, str) or not p:
                raise ConfigError(f"governor.plugin_path: {p!r} is not a folder name; allowed a list of folder paths")
        # absolute from here on: a sweep worker or a dumped experiment finds the same folders
        object.__setattr__(self, "plugin_path", tuple(os.path.abspath(p) for p in self.plugin_path))
        if self.horizon < self.period:
            raise ConfigError(f"governor.horizon = {self.horizon!r} s is shorter than governor.period = "
                              f"{self.period!r} s; allowed [period, inf) s")
        object.__setattr__(self, "options", MappingProxyType(dict(self.options)))

    def to_table(self) -> dict[str, Any]:
        """The section as TOML data: its keys, each kind's options as ``[governor.<kind>]`` and the
        prediction model as ``[governor.prediction_model]``."""
        table = to_table(dataclasses.replace(self, options={}))
        table.pop("options")
        table.update((kind, to_table(opts)) for kind, opts in self.options.items())
        return table


@dataclasses.dataclass(frozen=True)
class PlantConfig:
    """The ``[plant]`` section: which plant the experiment runs (its ``[model]`` keys are that plant's)."""

    kind: str = param(DEFAULT_PLANT, "plant name in the registry, or 'package.module:ClassName'")
    plugin_path: tuple = param((), "folders searched for a 'module:Class' kind's module before the installed "
                                   "import path (relative: to the experiment file's folder); the current "
                                   "directory is never searched unless listed here")

    def __post_init__(self) -> None:
        validate(self, "plant")
        for p in self.plugin_path:
            if not isinstance(p, str) or not p:
                raise ConfigError(f"plant.plugin_path: {p!r} is not a folder name; allowed a list of folder paths")
        object.__setattr__(self, "plugin_path", tuple(os.path.abspath(p) for p in self.plugin_path))

    @property
    def definition(self) -> type[Plant]:
        """The plant's class (:func:`coopctl.plants.registry.resolve_kind`)."""
        return resolve_plant(self.kind, self.plugin_path)


MIN_STEP = 1e-5
"""Smallest integrator step [s]: below it a run's step count (and the float grid) stops making sense."""
FINE_STEP_BYTES = 360
"""Estimated peak memory per fine-grid step [bytes]: the recorded states, applied reference and
margins (18 doubles), their stacking copy and the metrics' temporaries (measured: 310 B)."""
OUTPUT_ROW_BYTES = 900
"""Estimated peak memory per trajectory.csv row [bytes]: the controller signals, the table and its
text (measured: about 860 B)."""


@dataclasses.dataclass(frozen=True)
class SimulationConfig:
    """The ``[simulation]`` section.

    ``max_steps`` and ``max_memory_gib`` are guards, not physics: a run of more fine steps, or
    whose recorded trajectory is estimated above that memory, is refused before it starts
    (raise them explicitly to run it anyway).
    """

    duration: float = param(30.0, "simulated time", unit="s", gt=0)
    output_step: float = param(0.01, "time step of trajectory.csv", unit="s", gt=0)
    step: float = param(0.005, "integrator step (the fine grid of constraint checks and metrics)",
                        unit="s", ge=MIN_STEP, le=0.02)
    max_steps: int = param(20_000_000, "most fine steps (duration / step) a run may take", ge=1)
    max_memory_gib: float = param(2.0, "most memory the recorded trajectory may take (estimated)",
                                  unit="GiB", gt=0)

    def __post_init__(self) -> None:
        validate(self, "simulation")
        _check_multiple("simulation.output_step", self.output_step, "simulation.step", self.step)
        _check_multiple("simulation.duration", self.duration, "simulation.output_step", self.output_step)
        check_run_size(self, self.step)


def check_run_size(sim: SimulationConfig, fine_step: float, what: str = "simulation.step") -> None:
    """Refuse a run whose step count or recorded-trajectory memory is above the guards.

    Parameters
    ----------
    sim
        The ``[simulation]`` section (duration, output step and the guards).
    fine_step
        The plant's integrator step [s] (``simulation.step``, or smaller with a sampled controller).
    what
        The key that sets ``fine_step``, named in the message.

    Raises
    ------
    ConfigError
        Naming the keys and the largest duration allowed, before any array is allocated.
    """
    steps = sim.duration / fine_step
    if steps > sim.max_steps:
        raise ConfigError(
            f"simulation.duration = {sim.duration!r} s / {what} = {fine_step!r} s is {steps:.3g} steps, "
            f"above simulation.max_steps = {sim.max_steps}: allowed duration <= {sim.max_steps * fine_step:.6g} s "
            "(or set simulation.max_steps explicitly)")
    gib = (steps * FINE_STEP_BYTES + sim.duration / sim.output_step * OUTPUT_ROW_BYTES) / 2**30
    if gib > sim.max_memory_gib:
        per_s = (FINE_STEP_BYTES / fine_step + OUTPUT_ROW_BYTES / sim.output_step) / 2**30
        raise ConfigError(
            f"simulation.duration = {sim.duration!r} s would record about {gib:.3g} GiB "
            f"(at {what} = {fine_step!r} s, simulation.output_step = {sim.output_step!r} s), above "
            f"simulation.max_memory_gib = {sim.max_memory_gib!r}: allowed duration <= "
            f"{sim.max_memory_gib / per_s:.6g} s (or a larger output_step, or set simulation.max_memory_gib)")


def _check_multiple(name: str, value: float, base_name: str, base: float) -> None:
    ratio = value / base
    if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio) or round(ratio) < 1:
        raise ConfigError(f"{name} = {value!r} s must be a whole multiple of {base_name} = {base!r} s")


def _check_experiment_size(exp: Experiment) -> None:
    """The size guards that need more than ``[simulation]``: a sampled controller's finer plant
    step, and the governor's predictions (about one horizon per update)."""
    sim = exp.simulation
    if exp.fine_step < sim.step:
        check_run_size(sim, exp.fine_step, "the plant step set by disturbances.controller_sample_time")
    gov = exp.governor
    if gov.kind != "none":
        predicted = sim.duration / gov.period * gov.horizon / gov.prediction_step
        if predicted > sim.max_steps:
            raise ConfigError(
                f"the governor would predict about {predicted:.3g} steps (simulation.duration / governor.period "
                f"updates x governor.horizon / governor.prediction_step), above simulation.max_steps = "
                f"{sim.max_steps}: allowed governor.horizon <= "
                f"{sim.max_steps * gov.prediction_step * gov.period / sim.duration:.6g} s at these values "
                "(or set simulation.max_steps explicitly)")


MAX_DELAY_SAMPLES = 256
"""Most samples of actuator delay that ``governor.predict_sampled`` and the sampled-loop analysis
(``coopctl analyze``, ``coopctl run``'s post-run check) handle.  The analysis' closed-loop matrix gains
three states (u1, u2, u3) per sample of delay and its eigenvalues cost the cube of that: 256 samples
take about 2 s, 4,000 samples (1 s at 0.25 ms) hours and gigabytes."""


@dataclasses.dataclass(frozen=True)
class DisturbanceConfig:
    """The ``[disturbances]`` section: measurement noise, actuator delay, a sampled controller."""

    noise_states: tuple = param((), "states with seeded Gaussian measurement noise (names from "
                                    f"{', '.join(MEASURED_STATES)})")
    noise_std: tuple = param((), "standard deviation of each noisy state, in its unit")
    noise_seed: int = param(0, "seed of the measurement noise", ge=0)
    actuator_delay: float = param(0.0, "delay of every actuator command; needs a sampled controller",
                                  unit="s", ge=0)
    controller_sample_time: float = param(0.0, "controller sample time; 0 = continuous", unit="s", ge=0)
    rod_torque: float = param(0.0, "constant unmodelled torque on the rod joint of the simulated plant, "
                                   "positive towards larger alpha", unit="N m")
    noise_bound: Mapping[str, float] = dataclasses.field(default_factory=lambda: MappingProxyType({}))
    """``{state: bound}``: seeded uniform measurement noise within +-bound (the state's unit)."""

    def __post_init__(self) -> None:
        validate(self, "disturbances")
        names = MEASURED_STATES
        object.__setattr__(self, "noise_bound", MappingProxyType(
            state_bounds(self.noise_bound, "disturbances.noise_bound", MEASURED_STATES)))
        both = sorted(set(self.noise_bound) & set(self.noise_states))
        if both:
            raise ConfigError(f"disturbances.noise_bound.{both[0]}: the state already has Gaussian noise "
                              "(disturbances.noise_states / noise_std); allowed one noise model per state")
        for n in self.noise_states:
            if n not in names:
                raise ConfigError(f"disturbances.noise_states: unknown state {n!r}; allowed {', '.join(names)}")
        if len(self.noise_std) != len(self.noise_states):
            raise ConfigError(f"disturbances.noise_std must have one value per noise state "
                              f"({len(self.noise_states)}), got {len(self.noise_std)}")
        for v in self.noise_std:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not v >= 0 or not math.isfinite(v):
                raise ConfigError(f"disturbances.noise_std: {v!r} must be a finite number >= 0")
        if 0 < self.controller_sample_time < MIN_STEP:
            raise ConfigError(f"disturbances.controller_sample_time = {self.controller_sample_time!r} s: "
                              f"out of range, allowed 0 (continuous) or [{MIN_STEP:g}, inf) s")
        if self.actuator_delay > 0 and self.controller_sample_time == 0:
            raise ConfigError("disturbances.actuator_delay > 0 needs disturbances.controller_sample_time > 0 "
                              "(the delay, in seconds, is a whole number of controller samples)")
        if self.controller_sample_time > 0:
            _check_multiple("disturbances.actuator_delay", self.actuator_delay or self.controller_sample_time,
                            "disturbances.controller_sample_time", self.controller_sample_time)

    @property
    def sampled(self) -> bool:
        """True when the controller runs at a sample rate (with optional delay and noise)."""
        return self.controller_sample_time > 0

    @property
    def delay_samples(self) -> int:
        """The actuator delay in whole controller samples (0 for a continuous controller)."""
        if not self.sampled:
            return 0
        return int(round(self.actuator_delay / self.controller_sample_time))

    def delay_too_long(self, what: str) -> str | None:
        """Why ``what`` cannot handle this delay (more than :data:`MAX_DELAY_SAMPLES` samples), or ``None``.

        Parameters
        ----------
        what
            Who refuses, e.g. ``"coopctl analyze"``: the message names it.
        """
        d = self.delay_samples
        if d <= MAX_DELAY_SAMPLES:
            return None
        return (f"disturbances.actuator_delay = {self.actuator_delay!r} s is {d} samples of "
                f"controller_sample_time = {self.controller_sample_time!r} s; {what} allows at most "
                f"{MAX_DELAY_SAMPLES} samples of delay (actuator_delay is in seconds)")

    @property
    def noisy(self) -> bool:
        """True when any measurement noise is on."""
        return any(v > 0 for v in self.noise_std) or any(v > 0 for v in self.noise_bound.values())


@dataclasses.dataclass(frozen=True)
class Experiment:
    """A fully resolved experiment."""

    title: str = ""
    plant: PlantConfig = dataclasses.field(default_factory=PlantConfig)
    model: ModelParams = dataclasses.field(default_factory=ModelParams)
    controller: ControllerParams = dataclasses.field(default_factory=ControllerParams)
    initial: InitialState = dataclasses.field(default_factory=InitialState)
    reference: Reference = dataclasses.field(default_factory=Reference)
    governor: GovernorConfig = dataclasses.field(default_factory=GovernorConfig)
    constraints: ConstraintConfig = dataclasses.field(default_factory=ConstraintConfig)
    disturbances: DisturbanceConfig = dataclasses.field(default_factory=DisturbanceConfig)
    simulation: SimulationConfig = dataclasses.field(default_factory=SimulationConfig)
    controller_model: ModelParams | None = None
    nominal_model: ModelParams | None = None
    uncertainty: UncertaintyConfig | None = None

    def __post_init__(self) -> None:
        if self.disturbances.sampled:
            _check_multiple("simulation.output_step", self.simulation.output_step,
                            "disturbances.controller_sample_time", self.disturbances.controller_sample_time)
            if self.governor.kind != "none":
                _check_multiple("governor.period", self.governor.period, "disturbances.controller_sample_time",
                                self.disturbances.controller_sample_time)
        gov = self.governor
        if gov.predict_sampled:
            if not self.disturbances.sampled:
                raise ConfigError("governor.predict_sampled = true needs a sampled controller: set "
                                  "disturbances.controller_sample_time > 0 s")
            if gov.sampled_horizon > gov.horizon:
                raise ConfigError(f"governor.sampled_horizon = {gov.sampled_horizon!r} s: out of range, allowed "
                                  f"[0, governor.horizon = {gov.horizon!r}] s")
            delay = self.disturbances.delay_samples
            if delay > MAX_DELAY_SAMPLES:
                raise ConfigError(f"disturbances.actuator_delay = {self.disturbances.actuator_delay!r} s is "
                                  f"{delay} samples; governor.predict_sampled allows at most {MAX_DELAY_SAMPLES}")
            if gov.terminal_condition and not self.controller.integral_action and not (
                    0 < gov.sampled_horizon < gov.horizon):
                raise ConfigError(f"governor.sampled_horizon = {gov.sampled_horizon!r} s with governor.predict_sampled"
                                  ": the terminal condition is checked on the prediction's continuous rest; allowed "
                                  f"(0, governor.horizon = {gov.horizon!r}) s, or governor.terminal_condition = false")
            if gov.sampled_horizon > 0:
                _check_multiple("governor.sampled_horizon", gov.sampled_horizon, "governor.prediction_step",
                                gov.prediction_step)
                _check_multiple("governor.sampled_horizon", gov.sampled_horizon,
                                "disturbances.controller_sample_time", self.disturbances.controller_sample_time)
        if gov.kind != "none" and gov.terminal_condition and not self.controller.integral_action:
            # the certificate is set up from step CERT_FIRST_STEPS on: a shorter prediction can never enter
            shortest = (CERT_FIRST_STEPS + 1) * gov.prediction_step
            rest = gov.horizon - (gov.sampled_horizon if gov.predict_sampled else 0.0)
            if rest < shortest - 1e-9:
                what = ("governor.horizon - governor.sampled_horizon (the continuous rest of a sampled prediction)"
                        if gov.predict_sampled else "governor.horizon")
                raise ConfigError(f"{what} = {rest:g} s: the terminal condition needs at least "
                                  f"{CERT_FIRST_STEPS + 1} prediction steps ({shortest:g} s at "
                                  f"governor.prediction_step = {gov.prediction_step:g} s) to see a prediction enter; "
                                  f"allowed >= {shortest:g} s, or governor.terminal_condition = false")
        if self.governor.kind != "none":
            _check_multiple("governor.period", self.governor.period, "simulation.step", self.simulation.step)
            _check_multiple("governor.period", self.governor.period, "governor.prediction_step",
                            self.governor.prediction_step)
        _check_experiment_size(self)

    @property
    def robust(self) -> UncertaintyConfig | None:
        """The ``[uncertainty]`` box the governor predicts over, or ``None`` (absent or ``enabled = false``)."""
        return self.uncertainty if self.uncertainty is not None and self.uncertainty.enabled else None

    @property
    def fine_step(self) -> float:
        """The plant's integrator step [s]: ``simulation.step``, or with a sampled controller the
        largest divisor of its sample time not above ``simulation.step``."""
        ts = self.disturbances.controller_sample_time
        if ts <= 0:
            return self.simulation.step
        return ts / math.ceil(ts / self.simulation.step - 1e-9)

    @property
    def controller_estimate(self) -> ModelParams:
        """The model the controller uses for gravity compensation and gamma (the plant unless overridden)."""
        return self.controller_model or self.model

    def controller_vector(self) -> Any:
        """The controller parameter vector of the compiled closed loop, shape (14,) (read-only).

        A run takes it from its :class:`coopctl.params.ClosedLoopParams`; this is for scripts.
        """
        return loop_vectors(self.model, self.controller, self.controller_estimate)[1]

    @property
    def prediction_model(self) -> ModelParams:
        """The governor's prediction model (the plant unless overridden)."""
        return self.governor.prediction_model or self.model

    def to_dict(self) -> dict[str, Any]:
        """The resolved experiment as plain TOML-able data, generated from every section's fields.

        ``parse_experiment(e.to_dict()) == e`` for every experiment, and every field is in it, so a
        sweep point's key (a hash of this) changes with any field.  Absent optional sections
        (``None``) and an empty title are left out.
        """
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if value is None or (f.name == "title" and not value):
                continue
            out[f.name] = table_value(value)
        return out


def _governor_from_table(table: Mapping[str, Any] | None, model: ModelParams, plant: type[Plant]) -> GovernorConfig:
    table = dict(table or {})
    if not isinstance(table, dict):
        raise ConfigError("[governor] must be a table")
    sub = {k: v for k, v in table.items() if isinstance(v, dict)}
    flat = {k: v for k, v in table.items() if not isinstance(v, dict)}
    pred = sub.pop("prediction_model", None)
    prediction_model = from_mapping(plant.Params, pred, "governor.prediction_model", owner=_owner(plant),
                                    **to_mapping(model)) if pred is not None else None
    known = {f.name for f in dataclasses.fields(GovernorConfig) if f.name not in ("options", "prediction_model")}
    unknown = sorted(set(flat) - known)
    if unknown:
        tables = ", ".join(["prediction_model", *sorted(k for k in REGISTRY if k != "none")])
        raise ConfigError(f"unknown key governor.{unknown[0]}; known keys of [governor]: {', '.join(sorted(known))}; "
                          f"its tables: [governor.NAME] for {tables} (a plug-in's by its class's name)")
    kind = flat.get("kind", "none")
    if not isinstance(kind, str):
        raise ConfigError(f"governor.kind: expected a string, got {kind!r}")
    plugin_path = flat.get("plugin_path", ())
    if isinstance(plugin_path, str):
        raise ConfigError(f"governor.plugin_path = {plugin_path!r}: expected a list of folders, e.g. [{plugin_path!r}]")
    config = GovernorConfig(**flat, prediction_model=prediction_model)  # the keys' own checks first
    kind_class = resolve_kind(kind, config.plugin_path)  # raises, listing the known kinds
    options = {}
    for name, opts in sub.items():
        cls = options_class(name, kind_class)
        options[name] = from_mapping(cls, opts, f"governor.{name}")
    return dataclasses.replace(config, options=options)


def _owner(plant: type[Plant]) -> str:
    return f"plant {plant.name!r}"


def _plant_from_table(table: Mapping[str, Any] | None) -> PlantConfig:
    table = dict(table or {})
    kind = table.get("kind", DEFAULT_PLANT)
    if not isinstance(kind, str):
        raise ConfigError(f"plant.kind: expected a string, got {kind!r}")
    if isinstance(table.get("plugin_path"), str):
        raise ConfigError(f"plant.plugin_path = {table['plugin_path']!r}: expected a list of folders, "
                          f"e.g. [{table['plugin_path']!r}]")
    config = from_mapping(PlantConfig, table, "plant")
    config.definition  # noqa: B018 -- resolved here so that an unknown kind is the file's error
    return config


def plant_of(data: Mapping[str, Any]) -> type[Plant]:
    """The plant class of experiment data (its ``[plant]`` section, or the default plant).

    Raises
    ------
    ConfigError
        For a ``[plant]`` section that is not valid (an unknown kind, an unknown key).
    """
    table = data.get("plant")
    if table is not None and not isinstance(table, dict):
        raise ConfigError(f"[plant] must be a table, got {type(table).__name__}")
    return _plant_from_table(table).definition


def run_plant(run_dir: str | Path) -> type[Plant]:
    """The plant of a run folder: the ``[plant]`` of its ``config.toml`` (the default plant when the
    file is absent: the caller's own checks then name what is missing)."""
    path = Path(run_dir) / "config.toml"
    return plant_of(read_toml(path) if path.is_file() else {})


def _check_governor_options(governor: GovernorConfig, robust: bool) -> None:
    """The experiment's governor checks its options against the rest of the file (parse time)."""
    cls = resolve_kind(governor.kind, governor.plugin_path)
    cls.check_options(options_for(cls, dict(governor.options)), governor, robust)


def parse_experiment(data: Mapping[str, Any]) -> Experiment:
    """Build an :class:`Experiment` from parsed TOML data.

    Raises
    ------
    ConfigError
        For an unknown section or key, a wrong type, an out-of-range value or an
        inconsistent combination (each message names the key).
    """
    unknown = sorted(set(data) - set(SECTIONS))
    if unknown:
        raise ConfigError(f"unknown section [{unknown[0]}]; known sections: {', '.join(SECTIONS[1:])}, "
                          "and the top-level key title (a label)")
    for name in SECTIONS[1:]:
        if name in data and not isinstance(data[name], dict):
            raise ConfigError(f"[{name}] must be a table, got {type(data[name]).__name__}")
    title = data.get("title", "")
    if not isinstance(title, str):
        raise ConfigError(f"title: expected a string, got {title!r}")
    # first: the size guards of [simulation] refuse a run before the governors (scipy) load
    simulation = from_mapping(SimulationConfig, data.get("simulation"), "simulation")
    plant_config = _plant_from_table(data.get("plant"))
    plant = plant_config.definition
    owner = _owner(plant)
    for section in ("model", "nominal_model", "controller_model"):
        if isinstance(data.get(section), dict) and "rod_torque" in data[section]:
            raise ConfigError(f"{section}.rod_torque: set the plant's rod torque with disturbances.rod_torque "
                              "and the governor's interval with uncertainty.disturbance_torque")
    gtable = data.get("governor")
    if isinstance(gtable, dict) and isinstance(gtable.get("prediction_model"), dict) \
            and "rod_torque" in gtable["prediction_model"]:
        raise ConfigError("governor.prediction_model.rod_torque: the governor's rod torque is the interval "
                          "uncertainty.disturbance_torque")
    nm = data.get("nominal_model")
    nominal = from_mapping(plant.Params, nm, "nominal_model", owner=owner) if nm is not None else None
    model = from_mapping(plant.Params, data.get("model"), "model", owner=owner,
                         **(to_mapping(nominal) if nominal else {}))
    # the beliefs start from the nominal model when there is one, else (older files) from the plant
    belief = nominal or model
    cm = data.get("controller_model")
    controller_model = (from_mapping(plant.Params, cm, "controller_model", owner=owner, **to_mapping(belief))
                        if cm is not None else nominal)
    # the plant's records are validated above; what follows runs it, which needs its compiled kernel
    check_runnable(plant)
    controller = from_mapping(ControllerParams, data.get("controller"), "controller")
    initial = from_mapping(InitialState, data.get("initial"), "initial")
    if initial.at_equilibrium:
        initial = _initial_at_equilibrium(initial, data.get("initial") or {}, model, controller,
                                          controller_model or model)
    disturbances = from_mapping(DisturbanceConfig, data.get("disturbances"), "disturbances")
    governor = _governor_from_table(data.get("governor"), belief, plant)
    if nominal is not None and governor.prediction_model is None:
        governor = dataclasses.replace(governor, prediction_model=nominal)
    if disturbances.rod_torque != 0.0:
        # the torque is a disturbance of the plant only: the beliefs keep the model without it
        if governor.prediction_model is None:
            governor = dataclasses.replace(governor, prediction_model=belief)
        if controller_model is None:
            controller_model = belief
        model = model.replace(rod_torque=disturbances.rod_torque)
    uncertainty = uncertainty_from_table(data["uncertainty"]) if "uncertainty" in data else None
    if uncertainty is not None and nominal is None and governor.prediction_model is None:
        raise ConfigError("[uncertainty] needs the governor's nominal model: add [nominal_model] (or "
                          "[governor.prediction_model]); without it the true plant's [model] would be the "
                          "governor's belief and the centre of its box")
    if uncertainty is not None:
        prediction = governor.prediction_model or model
        scenario_models(uncertainty, prediction)  # every scenario must be a valid model
        if uncertainty.enabled:
            gaussian = tuple(n for n, sd in zip(disturbances.noise_states, disturbances.noise_std, strict=True)
                             if sd > 0)
            for msg in (check_plant_in_box(uncertainty, model, prediction)
                        + check_noise_in_box(uncertainty, disturbances.noise_bound, gaussian)):
                warnings.warn(msg, UserWarning, stacklevel=2)
    _check_governor_options(governor, uncertainty is not None and uncertainty.enabled)
    return Experiment(
        title=title,
        plant=plant_config,
        model=model,
        nominal_model=nominal,
        uncertainty=uncertainty,
        controller=controller,
        controller_model=controller_model,
        initial=initial,
        reference=from_mapping(Reference, data.get("reference"), "reference"),
        governor=governor,
        constraints=from_mapping(ConstraintConfig, data.get("constraints"), "constraints"),
        disturbances=disturbances,
        simulation=simulation,
    )


def _initial_at_equilibrium(initial: InitialState, table: Mapping[str, Any], model: ModelParams,
                            controller: ControllerParams, estimate: ModelParams) -> InitialState:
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


def parse_set(assignment: str) -> tuple[list[str], Any]:
    """Parse one ``section.key=value`` override; the value is TOML, else a string.

    Returns
    -------
    path, value
        The dotted key split into parts, and the parsed value.
    """
    if "=" not in assignment:
        raise ConfigError(f"--set {assignment!r}: expected section.key=value")
    key, raw = assignment.split("=", 1)
    path = [p.strip() for p in key.strip().split(".")]
    if len(path) < 2 or not all(path):
        raise ConfigError(f"--set {assignment!r}: the key must be section.key (e.g. model.T_max)")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except (tomllib.TOMLDecodeError, RecursionError):  # not a TOML value: the text itself
        value = raw.strip()
    return path, value


def apply_overrides(data: Mapping[str, Any], assignments: Sequence[str] | Mapping[str, Any]) -> dict[str, Any]:
    """Return a deep copy of TOML data with ``section.key=value`` overrides applied."""
    out = copy.deepcopy(dict(data))
    items = (assignments.items() if isinstance(assignments, Mapping)
             else (parse_set(a) for a in assignments))
    for path, value in items:
        if isinstance(path, str):
            path = path.split(".")
        node = out
        for part in path[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"cannot set {'.'.join(path)}: {part} is not a table")
        node[path[-1]] = value
    return out


MAX_FILE_BYTES = 1 << 20
"""Largest experiment file read [bytes]: experiment files are a few hundred bytes; a bigger one
is a wrong path (an output, a device), not something to load into memory."""


def read_toml(path: str | Path) -> dict[str, Any]:
    """Read an experiment TOML file.

    Raises
    ------
    ConfigError
        A missing path, a directory or another non-regular file (a FIFO or a device would block
        or never end), a file above 1 MiB, unreadable or non-UTF-8 bytes, or invalid TOML; each as
        one line naming the path.
    """
    path = Path(path)
    try:
        info = path.stat()
    except FileNotFoundError:
        raise ConfigError(f"experiment file not found: {path}") from None
    except OSError as exc:
        raise ConfigError(f"experiment file {path}: cannot read it ({exc.strerror})") from None
    if path.is_dir():
        raise ConfigError(f"experiment file {path} is a directory: give a .toml file")
    if not path.is_file():
        raise ConfigError(f"experiment file {path} is not a regular file: give a .toml file")
    if info.st_size > MAX_FILE_BYTES:
        raise ConfigError(f"experiment file {path} is {info.st_size} bytes: allowed at most "
                          f"{MAX_FILE_BYTES} bytes (an experiment file is a few hundred)")
    try:
        raw = path.read_bytes()[: MAX_FILE_BYTES + 1]
    except OSError as exc:
        raise ConfigError(f"experiment file {path}: cannot read it ({exc.strerror})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"experiment file {path} is not UTF-8 text (byte {exc.start}): "
                          "an experiment file is TOML, UTF-8 encoded") from None
    return _loads(text, str(path))


def _loads(text: str, where: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{where}: invalid TOML: {_one_line(str(exc))}") from None
    except RecursionError:  # arrays or inline tables nested thousands deep
        raise ConfigError(f"{where}: invalid TOML: nested too deeply") from None


def _one_line(text: str) -> str:
    return " ".join(text.split())


def load_experiment(path: str | Path, overrides: Sequence[str] = ()) -> Experiment:
    """Load and validate an experiment file, with optional ``section.key=value`` overrides.

    A relative ``governor.plugin_path`` folder in the file is relative to the file's folder; one
    given by an override, to the current directory.
    """
    return parse_experiment(apply_overrides(read_experiment_data(path), overrides))


def read_experiment_data(path: str | Path) -> dict[str, Any]:
    """:func:`read_toml`, with the file's relative ``governor.plugin_path`` and ``plant.plugin_path``
    folders made absolute."""
    data = read_toml(path)
    for section in ("governor", "plant"):
        table = data.get(section)
        if isinstance(table, dict) and isinstance(table.get("plugin_path"), list):
            base = Path(path).resolve().parent
            table["plugin_path"] = [str(base / p) if isinstance(p, str) and p and not os.path.isabs(p) else p
                                    for p in table["plugin_path"]]
    return data


def dump_experiment(exp: Experiment) -> str:
    """The fully resolved experiment as TOML text."""
    return tomli_w.dumps(exp.to_dict())
