"""The ``[uncertainty]`` section: what a robust governor must be robust to.

A box of absolute intervals on model parameters (``[uncertainty.model]``,
``key = [lo, hi]`` for any ``[model]`` key) around the governor's nominal
prediction model.  The governor checks its predictions on a finite set of
*scenarios* drawn from the box: every vertex (``scenarios = "vertices"``, the
default), ``samples`` seeded uniform draws (``"samples"``), or both.  Keys the
box does not list keep the value of the governor's nominal model, never the
true plant's: the true plant reaches the governor only through the measured
state.

What the scenarios certify: a reference is accepted only when the prediction
of *every* scenario keeps every margin >= 0 over the horizon.  Vertices are
exact for the worst case only where the worst margin is reached at a vertex
of the box; for the masses and T_max the steady-state constraints appear
monotone in each parameter (the extreme rest points are then at vertices; this
is observed, not proved), and the transients in between are covered by the
projection inset (:attr:`UncertaintyConfig.inset`).  With ``scenarios =
"samples"`` no vertex need be in the set: the check is statistical.  The guarantee does not extend to a true
plant outside the box (a warning says so).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any, ClassVar

import numpy as np

from .spec import ConfigError, param, state_bounds, validate

__all__ = ["UncertaintyConfig", "scenario_models", "check_plant_in_box", "SCENARIO_MODES"]

SCENARIO_MODES = ("vertices", "samples", "vertices+samples")


@dataclasses.dataclass(frozen=True)
class UncertaintyConfig:
    """The ``[uncertainty]`` section (absent: no robustness, today's nominal governors): its keys every
    plant shares.

    A plant's own record (its ``Uncertainty``, e.g. the rod's
    :class:`coopctl.plants.rod.records.RodUncertainty`) subclasses it: it sets :attr:`PARAMS` (its
    ``[model]`` record, whose keys the box takes), :attr:`MEASURED` (the noise table's names) and
    :attr:`DISTURBANCES`, and adds one interval field per disturbance parameter.

    Attributes
    ----------
    model
        ``{key: (lo, hi)}``: absolute intervals on ``[model]`` keys, in each key's unit.
    """

    PARAMS: ClassVar[type | None] = None
    """The plant's ``[model]`` record: the keys ``[uncertainty.model]`` takes (its fields less ``NOT_IN_FILES``)."""
    MEASURED: ClassVar[tuple[str, ...]] = ()
    """The states a sensor reads: the names ``noise`` takes."""
    DISTURBANCES: ClassVar[dict[str, str]] = {}
    """Interval field of this record to the ``PARAMS`` field it bounds (a parameter the model tables do not
    take, set on the simulated plant by the ``[disturbances]`` key of the same name)."""

    enabled: bool = param(True, "the governor predicts over the box; false keeps the box declared (e.g. for "
                                "a study's plants) and runs the nominal governor")
    scenarios: str = param("vertices", "which points of the box the governor predicts with",
                           choices=SCENARIO_MODES)
    samples: int = param(0, "number of seeded uniform draws inside the box (scenarios 'samples', "
                            "'vertices+samples')", ge=0)
    seed: int = param(0, "seed of the scenario draws", ge=0)
    max_scenarios: int = param(64, "largest scenario set accepted (each scenario is one rollout per check)",
                               ge=1, le=4096)
    inset: float = param(0.03, "inset of the robust projection of the desired reference inside the robust "
                               "steady-state admissible set; covers the transients between scenarios",
                         unit="rad", ge=0, lt=0.5)
    model: Mapping[str, tuple[float, float]] = dataclasses.field(default_factory=lambda: MappingProxyType({}))
    noise: Mapping[str, float] = dataclasses.field(default_factory=lambda: MappingProxyType({}))
    """``{state: bound}``: the measurement-noise bound the governor assumes (the state's unit)."""

    def __post_init__(self) -> None:
        validate(self, "uncertainty")
        object.__setattr__(self, "noise", MappingProxyType(state_bounds(self.noise, "uncertainty.noise",
                                                                        self.MEASURED)))
        for key in self.DISTURBANCES:
            dt = getattr(self, key)
            if not dt:
                continue
            unit = next(f.metadata["unit"] for f in dataclasses.fields(self) if f.name == key)
            if (len(dt) != 2 or any(isinstance(z, bool) or not isinstance(z, (int, float)) or not math.isfinite(z)
                                    for z in dt)):
                raise ConfigError(f"uncertainty.{key}: expected an interval [lo, hi] of two finite "
                                  f"numbers in {unit}, got {list(dt)!r}")
            if dt[0] > dt[1]:
                raise ConfigError(f"uncertainty.{key} = {list(dt)!r}: lo > hi; allowed lo <= hi")
            object.__setattr__(self, key, (float(dt[0]), float(dt[1])))
        hidden = set(getattr(self.PARAMS, "NOT_IN_FILES", ()))
        model_keys = tuple(f.name for f in dataclasses.fields(self.PARAMS)) if self.PARAMS is not None else ()
        by_param = {v: k for k, v in self.DISTURBANCES.items()}
        box = {}
        for key, value in dict(self.model).items():
            name = f"uncertainty.model.{key}"
            if key not in model_keys:
                listed = ", ".join(k for k in model_keys if k not in hidden)
                also = "".join(f" (the {p} interval is uncertainty.{k})" for p, k in by_param.items())
                raise ConfigError(f"unknown key {name}; known keys of [uncertainty.model]: {listed}{also}")
            if (not isinstance(value, (list, tuple)) or len(value) != 2
                    or any(isinstance(z, bool) or not isinstance(z, (int, float)) for z in value)):
                raise ConfigError(f"{name}: expected an interval [lo, hi] of two numbers, got {value!r}")
            lo, hi = float(value[0]), float(value[1])
            if not (math.isfinite(lo) and math.isfinite(hi)):
                raise ConfigError(f"{name} = {list(value)!r}: the bounds must be finite")
            if lo > hi:
                raise ConfigError(f"{name} = {list(value)!r}: lo > hi; allowed lo <= hi")
            box[key] = (lo, hi)
        for param_name, key in by_param.items():
            if param_name in box:
                raise ConfigError(f"uncertainty.model.{param_name}: give its interval as uncertainty.{key}")
        object.__setattr__(self, "model", MappingProxyType(box))
        if self.scenarios == "vertices" and self.samples > 0:
            raise ConfigError(f"uncertainty.samples = {self.samples!r} is used only with scenarios = 'samples' "
                              "or 'vertices+samples'; allowed 0 with 'vertices'")
        if self.scenarios != "vertices" and self.samples < 1:
            raise ConfigError(f"uncertainty.samples = {self.samples!r}: scenarios = {self.scenarios!r} needs "
                              "samples >= 1")
        n = self.count()
        if n > self.max_scenarios:
            raise ConfigError(f"[uncertainty] gives {n} scenarios ({self._count_text()}), more than "
                              f"uncertainty.max_scenarios = {self.max_scenarios}; allowed at most "
                              f"{self.max_scenarios}: raise it, or use scenarios = 'samples'")

    @property
    def box(self) -> dict[str, tuple[float, float]]:
        """Every interval of the box by model key (a disturbance interval by the parameter it bounds)."""
        out = dict(self.model)
        for key, param_name in self.DISTURBANCES.items():
            if getattr(self, key):
                out[param_name] = getattr(self, key)
        return out

    def _free_keys(self) -> list[str]:
        return [k for k, (lo, hi) in self.box.items() if hi > lo]

    def _count_text(self) -> str:
        parts = []
        if "vertices" in self.scenarios:
            parts.append(f"2^{len(self._free_keys())} vertices")
        if "samples" in self.scenarios:
            parts.append(f"{self.samples} samples")
        return " + ".join(parts)

    def count(self) -> int:
        """Number of scenarios."""
        n = 0
        if "vertices" in self.scenarios:
            n += 2 ** len(self._free_keys())
        if "samples" in self.scenarios:
            n += self.samples
        return n


def uncertainty_from_table(table: Mapping[str, Any], cls: type[UncertaintyConfig]) -> UncertaintyConfig:
    """Build the plant's uncertainty record ``cls`` (its ``Uncertainty``) from the TOML table (unknown keys
    are errors naming the key)."""
    if not isinstance(table, Mapping):
        raise ConfigError("[uncertainty] must be a table")
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(table) - known)
    if unknown:
        raise ConfigError(f"unknown key uncertainty.{unknown[0]}; known keys of [uncertainty]: "
                          f"{', '.join(sorted(known))}")
    model = table.get("model", {})
    if not isinstance(model, Mapping):
        raise ConfigError("[uncertainty.model] must be a table of key = [lo, hi]")
    noise = table.get("noise", {})
    return cls(**{**dict(table), "model": dict(model), "noise": noise})


def scenario_models(unc: UncertaintyConfig, nominal: Any) -> tuple[Any, ...]:
    """The scenario plants: the box's vertices and/or seeded draws, other keys from ``nominal``.

    Parameters
    ----------
    unc
        The uncertainty box.
    nominal
        The governor's nominal (prediction) model.

    Returns
    -------
    tuple of the nominal's record type
        Vertices first (in binary order of the box's keys, lo before hi), then the draws.

    Raises
    ------
    ConfigError
        If a scenario is not a valid model (e.g. T_max above F_max), naming the box key.
    """
    box = unc.box
    keys = list(box)
    out: list[Any] = []
    points: list[dict[str, float]] = []
    if "vertices" in unc.scenarios:
        free = [k for k in keys if box[k][1] > box[k][0]]
        fixed = {k: box[k][0] for k in keys if k not in free}
        for corner in itertools.product((0, 1), repeat=len(free)):
            points.append({**fixed, **{k: box[k][c] for k, c in zip(free, corner, strict=True)}})
    if "samples" in unc.scenarios:
        rng = np.random.default_rng(unc.seed)
        for _ in range(unc.samples):
            points.append({k: float(rng.uniform(*box[k])) for k in keys})
    for point in points:
        try:
            out.append(nominal.replace(**point))
        except ConfigError as exc:
            raise ConfigError(f"[uncertainty.model] gives an invalid scenario {point}: {exc}") from None
    return tuple(out)


def check_plant_in_box(unc: UncertaintyConfig, plant: Any, nominal: Any) -> list[str]:
    """Warn (and return the messages) where the true plant lies outside the declared box.

    A key the box declares must lie in its interval; a key it does not declare
    must equal the governor's nominal value.  Either way the robust guarantee
    does not cover the plant.
    """
    messages = []
    box = unc.box
    by_param = {v: k for k, v in unc.DISTURBANCES.items()}
    for key in (f.name for f in dataclasses.fields(plant)):
        value = getattr(plant, key)
        # a disturbance parameter: its interval is the record's own key, its value [disturbances]'
        name = by_param.get(key, f"model.{key}")
        plant_key = f"disturbances.{key}" if key in by_param else f"model.{key}"
        if key in box:
            lo, hi = box[key]
            if not lo - 1e-12 * max(1.0, abs(lo)) <= value <= hi + 1e-12 * max(1.0, abs(hi)):
                messages.append(f"{plant_key} = {value!r} lies outside uncertainty.{name} = [{lo!r}, {hi!r}]: "
                                "the robust guarantee does not cover this plant")
        elif value != getattr(nominal, key):
            messages.append(f"{plant_key} = {value!r} differs from the governor's nominal value "
                            f"{getattr(nominal, key)!r} and is not in [uncertainty.model]: the robust guarantee "
                            "does not cover this plant")
    return messages


def check_noise_in_box(unc: UncertaintyConfig, noise_bound: Mapping[str, float], gaussian: tuple) -> list[str]:
    """Messages where the simulated measurement noise exceeds what the governor assumes."""
    messages = []
    for state, bound in noise_bound.items():
        if bound > unc.noise.get(state, 0.0) + 1e-15:
            messages.append(f"disturbances.noise_bound.{state} = {bound!r} exceeds uncertainty.noise.{state} = "
                            f"{unc.noise.get(state, 0.0)!r}: the robust guarantee does not cover this noise")
    for state in gaussian:
        messages.append(f"disturbances.noise_states has Gaussian noise on {state!r}: unbounded, so the robust "
                        "guarantee does not cover it (use disturbances.noise_bound)")
    return messages
