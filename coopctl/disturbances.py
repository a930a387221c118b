"""The ``[disturbances]`` section's part that every plant shares, and the checks of its time steps.

Measurement noise (Gaussian or bounded, seeded), a sampled controller and an actuator delay of whole
samples: :class:`DisturbanceConfig`.  A plant's own ``Disturbances`` record subclasses it with its
measured states and the disturbance parameters of its own (the rod: a torque on its joint).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from types import MappingProxyType
from typing import ClassVar

from .spec import ConfigError, param, state_bounds, validate

__all__ = ["DisturbanceConfig", "MAX_DELAY_SAMPLES", "MIN_STEP", "check_multiple"]

MIN_STEP = 1e-5
"""Smallest integrator step [s]: below it a run's step count (and the float grid) stops making sense."""


def check_multiple(name: str, value: float, base_name: str, base: float) -> None:
    """Refuse ``value`` [s] unless it is a whole multiple (>= 1) of ``base`` [s], naming both keys."""
    ratio = value / base
    if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio) or round(ratio) < 1:
        raise ConfigError(f"{name} = {value!r} s must be a whole multiple of {base_name} = {base!r} s")


MAX_DELAY_SAMPLES = 256
"""Most samples of actuator delay that ``governor.predict_sampled`` and the sampled-loop analysis
(``coopctl analyze``, ``coopctl run``'s post-run check) handle.  The analysis' closed-loop matrix gains
three states (u1, u2, u3) per sample of delay and its eigenvalues cost the cube of that: 256 samples
take about 2 s, 4,000 samples (1 s at 0.25 ms) hours and gigabytes."""


@dataclasses.dataclass(frozen=True)
class DisturbanceConfig:
    """The ``[disturbances]`` section's keys every plant shares: measurement noise, actuator delay, a
    sampled controller.

    A plant's own record (its ``Disturbances``, e.g. the rod's
    :class:`coopctl.plants.rod.records.RodDisturbances`) subclasses it: it sets :attr:`MEASURED`, the
    states a sensor reads (the names the noise tables take), and may add fields named like fields of
    its ``Params`` that the model tables do not take (its ``NOT_IN_FILES``): their values are set on
    the simulated plant only.
    """

    MEASURED: ClassVar[tuple[str, ...]] = ()
    """The states a sensor reads: the names ``noise_states`` and ``noise_bound`` may use."""

    noise_states: tuple = param((), "states with seeded Gaussian measurement noise (names from the plant's "
                                    "measured states)")
    noise_std: tuple = param((), "standard deviation of each noisy state, in its unit")
    noise_seed: int = param(0, "seed of the measurement noise", ge=0)
    actuator_delay: float = param(0.0, "delay of every actuator command; needs a sampled controller",
                                  unit="s", ge=0)
    controller_sample_time: float = param(0.0, "controller sample time; 0 = continuous", unit="s", ge=0)
    noise_bound: Mapping[str, float] = dataclasses.field(default_factory=lambda: MappingProxyType({}))
    """``{state: bound}``: seeded uniform measurement noise within +-bound (the state's unit)."""

    def __post_init__(self) -> None:
        validate(self, "disturbances")
        names = self.MEASURED
        object.__setattr__(self, "noise_bound", MappingProxyType(
            state_bounds(self.noise_bound, "disturbances.noise_bound", names)))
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
            check_multiple("disturbances.actuator_delay", self.actuator_delay or self.controller_sample_time,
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
