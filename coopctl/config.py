"""Experiment files: TOML in, a frozen, validated :class:`Experiment` out.

Sections and keys (defaults are the paper's):

- ``[plant]``: :class:`PlantConfig`, which plant (:mod:`coopctl.plants.registry`; default the rod)
- ``[model]``: the selected plant's ``Params`` record (the rod's:
  :class:`coopctl.plants.rod.model.ModelParams`); so are ``[nominal_model]``,
  ``[controller_model]``, ``[governor.prediction_model]`` and the keys of ``[uncertainty.model]``;
  ``[controller]``, ``[initial]``, ``[reference]``, ``[constraints]``, ``[disturbances]`` and
  ``[uncertainty]`` are the plant's records too (the rod's: :mod:`coopctl.plants.rod.records`)
- ``[controller]``: the plant's ``Controller`` (the rod's:
  :class:`coopctl.plants.rod.control_laws.ControllerParams`)
- ``[initial]``, ``[reference]``: the plant's ``Initial`` and ``Reference`` (the desired set-point)
- ``[governor]``: :class:`GovernorConfig`; each kind's own keys go in
  ``[governor.<kind>]`` and ``[governor.prediction_model]`` overrides model
  keys for the governor's prediction
- ``[constraints]``, ``[disturbances]``: the plant's ``Constraints`` and ``Disturbances``
- ``[simulation]``: :class:`SimulationConfig`
- ``[nominal_model]``: the model the controller and the governor believe in;
  when present, ``[model]`` (the true plant), ``[controller_model]`` and
  ``[governor.prediction_model]`` each start from it, so varying a ``[model]``
  key changes the plant only.  When absent (older files), all three start from
  ``[model]``: the beliefs then inherit every plant key they do not list.
- ``[uncertainty]``: the plant's ``Uncertainty`` (a :class:`coopctl.uncertainty.UncertaintyConfig`),
  the box a robust governor predicts over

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

import tomli_w

from governors import REGISTRY, options_class, options_for, resolve_kind
from governors.erg import check_weights, lyapunov_refusal
from governors.mpc import check_weights as check_mpc_weights

from .affine import nonaffine_parts
from .disturbances import MAX_DELAY_SAMPLES, MIN_STEP, DisturbanceConfig
from .disturbances import check_multiple as _check_multiple
from .kernel import CERT_FIRST_STEPS, has_certificate
from .params import loop_vectors
from .plants import Plant
from .plants.registry import DEFAULT as DEFAULT_PLANT
from .plants.registry import REGISTRY as PLANTS
from .plants.registry import check_runnable
from .plants.registry import resolve_kind as resolve_plant
from .spec import ConfigError, from_mapping, param, table_value, to_mapping, to_table, validate
from .uncertainty import (
    UncertaintyConfig,
    check_noise_in_box,
    check_plant_in_box,
    scenario_models,
    uncertainty_from_table,
)

__all__ = [
    "Experiment", "PlantConfig", "GovernorConfig", "SimulationConfig", "DisturbanceConfig",
    "load_experiment", "parse_experiment", "plant_of", "run_plant", "apply_overrides", "parse_set", "dump_experiment",
]

SECTIONS = ("title", "plant", "model", "nominal_model", "controller", "controller_model", "initial", "reference",
            "governor", "constraints", "disturbances", "uncertainty", "simulation", "sweep")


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
    prediction_model: Any | None = None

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


def _default_plant() -> type[Plant]:
    return PLANTS[DEFAULT_PLANT]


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


@dataclasses.dataclass(frozen=True)
class Experiment:
    """A fully resolved experiment.

    The plant's sections (``model``, ``controller``, ``initial``, ``reference``, ``constraints``,
    ``disturbances``, ``uncertainty`` and the model variants) are the records of ``plant.definition``
    (:class:`coopctl.plants.Plant`); their defaults are the default plant's.
    """

    title: str = ""
    plant: PlantConfig = dataclasses.field(default_factory=PlantConfig)
    model: Any = dataclasses.field(default_factory=lambda: _default_plant().Params())
    controller: Any = dataclasses.field(default_factory=lambda: _default_plant().Controller())
    initial: Any = dataclasses.field(default_factory=lambda: _default_plant().Initial())
    reference: Any = dataclasses.field(default_factory=lambda: _default_plant().Reference())
    governor: GovernorConfig = dataclasses.field(default_factory=GovernorConfig)
    constraints: Any = dataclasses.field(default_factory=lambda: _default_plant().Constraints())
    disturbances: DisturbanceConfig = dataclasses.field(default_factory=lambda: _default_plant().Disturbances())
    simulation: SimulationConfig = dataclasses.field(default_factory=SimulationConfig)
    controller_model: Any | None = None
    nominal_model: Any | None = None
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
        plant = self.plant.definition
        if resolve_kind(gov.kind, gov.plugin_path).linear_only and (bad := nonaffine_parts(plant)):
            raise ConfigError(f"governor.kind = {gov.kind!r}: plant {plant.name!r} is not linear ({bad[0]} is not "
                              "affine in the state and the reference), and this governor is built for a linear loop; "
                              "allowed a governor for any plant ('bisection', 'erg', 'mpc' or 'none')")
        if gov.kind == "erg" and gov.options.get("erg") is not None:
            check_weights(gov.options["erg"], plant, has_certificate(plant))
        if gov.kind == "mpc" and gov.options.get("mpc") is not None:
            check_mpc_weights(gov.options["mpc"], plant, has_certificate(plant))
        if not has_certificate(plant):
            # a plant on the general kernel: what its generated library does not have is refused by name
            erg = gov.options.get("erg")
            if gov.kind == "erg" and erg is not None and erg.dsm == "lyapunov" and (bad := nonaffine_parts(plant)):
                raise ConfigError(lyapunov_refusal(plant, bad))
            if gov.terminal_condition and resolve_kind(gov.kind, gov.plugin_path).linear_only:
                raise ConfigError(f"governor.terminal_condition = true: governor.kind = {gov.kind!r} is built on a set "
                                  "that is its own invariant admissible set and takes no terminal condition; allowed "
                                  "governor.terminal_condition = false")
            if gov.kind != "none" and gov.terminal_condition:  # (with integral action too: no warning naming k_i)
                raise ConfigError(f"governor.terminal_condition = true: plant {plant.name!r} has no compiled "
                                  "certificate (the terminal condition's certified set is written for the rod's six "
                                  "fed-back states); allowed governor.terminal_condition = false")
            if self.disturbances.sampled:
                raise ConfigError(f"disturbances.controller_sample_time = {self.disturbances.controller_sample_time!r}"
                                  f" s: plant {plant.name!r} runs its continuous closed loop only (its sampled split "
                                  "is not generated); allowed 0")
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
    def controller_estimate(self) -> Any:
        """The model the controller uses for gravity compensation and gamma (the plant unless overridden)."""
        return self.controller_model or self.model

    def controller_vector(self) -> Any:
        """The controller parameter vector of the compiled closed loop, shape (14,) (read-only).

        A run takes it from its :class:`coopctl.params.ClosedLoopParams`; this is for scripts.
        """
        return loop_vectors(self.model, self.controller, self.controller_estimate)[1]

    @property
    def prediction_model(self) -> Any:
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


def _governor_from_table(table: Mapping[str, Any] | None, model: Any, plant: type[Plant]) -> GovernorConfig:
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
    # the plant's parameters set only by the code (its Params' NOT_IN_FILES, each with where it is set)
    hidden = getattr(plant.Params, "NOT_IN_FILES", {})
    gtable = data.get("governor")
    tables = {section: data.get(section) for section in ("model", "nominal_model", "controller_model")}
    tables["governor.prediction_model"] = gtable.get("prediction_model") if isinstance(gtable, dict) else None
    for section, table in tables.items():
        for key in (k for k in hidden if isinstance(table, dict) and k in table):
            why = hidden[key] if isinstance(hidden, Mapping) else "set by the code, not in a model table"
            raise ConfigError(f"{section}.{key}: {why}")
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
    controller = from_mapping(plant.Controller, data.get("controller"), "controller")
    initial = from_mapping(plant.Initial, data.get("initial"), "initial")
    initial = plant.initial_state(initial, data.get("initial") or {}, model, controller, controller_model or model)
    disturbances = from_mapping(plant.Disturbances, data.get("disturbances"), "disturbances")
    governor = _governor_from_table(data.get("governor"), belief, plant)
    if nominal is not None and governor.prediction_model is None:
        governor = dataclasses.replace(governor, prediction_model=nominal)
    # [disturbances] keys named like a hidden parameter set it on the simulated plant (the rod's torque)
    disturbed = {k: getattr(disturbances, k) for k in hidden
                 if hasattr(disturbances, k) and getattr(disturbances, k) != getattr(model, k)}
    if disturbed:
        # a disturbance of the plant only: the beliefs keep the model without it
        if governor.prediction_model is None:
            governor = dataclasses.replace(governor, prediction_model=belief)
        if controller_model is None:
            controller_model = belief
        model = model.replace(**disturbed)
    uncertainty = (uncertainty_from_table(data["uncertainty"], plant.Uncertainty) if "uncertainty" in data
                   else None)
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
        reference=from_mapping(plant.Reference, data.get("reference"), "reference"),
        governor=governor,
        constraints=from_mapping(plant.Constraints, data.get("constraints"), "constraints"),
        disturbances=disturbances,
        simulation=simulation,
    )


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
