"""The ``[sweep]`` section: its schema (``spec.param`` records), ``[sweep.plot]`` and :func:`parse_sweep`.

Everything a sweep can get wrong in its file is checked here, before any
point runs: unknown keys, types and ranges (with the same messages as the
rest of the experiment file), grid keys that are no experiment key, and a
``[sweep.plot]`` whose axes are no swept key or whose values are no metric.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from types import MappingProxyType
from typing import Any

from ..config import apply_overrides, parse_experiment, plant_of
from ..plants import Plant
from ..plants.registry import DEFAULT as DEFAULT_PLANT
from ..plants.registry import REGISTRY as PLANTS
from ..spec import ConfigError, from_mapping, param, validate
from .grid import count_points, grid_values, iter_assignments, parse_cases, point_data

__all__ = ["SweepOptions", "PlotSpec", "SweepSpec", "parse_sweep", "METRIC_NAMES", "TIMING_COLUMNS", "metric_names"]

TIMING_COLUMNS = ("wall_s", "governor_update_mean_s", "governor_update_max_s")
"""Columns that vary from run to run (excluded when comparing tables)."""

SHARED_METRIC_NAMES = (
    "constraint_violated", "min_constraint_margin", "fine_step_s", "governor",
    "success", "wall_s", "governor_updates", "governor_update_mean_s", "governor_update_max_s",
    "governor_rollouts_mean", "governor_rollouts_max", "inadmissible_events", "projected_reference_events",
    "rejected_references", "qp_unsolved_events", "coopctl_version", "git_commit",
    "time_in_violation_s", "scenarios", "scenario_steps",
)
"""The metrics every plant's runs have (:func:`coopctl.metrics.compute_metrics`), besides its own."""


def metric_names(plant: type[Plant]) -> tuple[str, ...]:
    """The table's metric columns of a plant's runs (``compute_metrics``, flattened): the plant's own
    (its ``metric_names``), the shared ones and each constraint's smallest margin.  ``[sweep.plot]``
    values must be one of them; tests/test_sweep.py checks that they cover what ``compute_metrics``
    returns, so a new metric fails that test until it is declared."""
    return (*plant.metric_names, *SHARED_METRIC_NAMES, *(f"min_margins.{name}" for name in plant.constraint_names))


METRIC_NAMES = metric_names(PLANTS[DEFAULT_PLANT])
"""The metric columns of the default plant's runs (:func:`metric_names`)."""

PLOT_KINDS = ("heatmap", "lines", "overlay")
# which [sweep.plot] keys each kind reads (a key a kind ignores is an error, not silently dropped)
PLOT_KEYS = {
    "heatmap": {"x", "y", "values", "facet"},
    "lines": {"x", "values", "facet", "series"},
    "overlay": {"series"},
}


@dataclasses.dataclass(frozen=True)
class PlotSpec:
    """The ``[sweep.plot]`` table: a figure of the sweep's table.

    ``kind = "heatmap"`` needs ``x`` and ``y``; ``"lines"`` needs ``x``;
    ``"overlay"`` draws alpha(t) of every point from its saved trajectory
    (``sweep.save_trajectories = true``), one colour per ``series`` value.
    """

    SECTION = "sweep.plot"

    kind: str = param("heatmap", "figure kind", choices=PLOT_KINDS)
    x: str = param("", "swept key on the x axis (heatmap, lines)")
    y: str = param("", "swept key on the y axis (heatmap)")
    values: tuple = param(("success",), "metric columns of the table, one panel each (heatmap, lines)")
    facet: str = param("", "swept key: one row of panels per value (heatmap, lines)")
    series: str = param("", "swept key: one line per value (lines, overlay; overlay default: the first key)")

    def __post_init__(self) -> None:
        validate(self, "sweep.plot")

    def as_dict(self) -> dict[str, Any]:
        """The keys :func:`coopctl.plotting.plot_sweep` reads (unset optional keys left out)."""
        out: dict[str, Any] = {"kind": self.kind, "values": list(self.values)}
        out.update({k: getattr(self, k) for k in ("x", "y", "facet", "series") if getattr(self, k)})
        return out


@dataclasses.dataclass(frozen=True)
class SweepOptions:
    """The ``[sweep]`` table.  ``grid``, ``cases`` and ``plot`` are parsed by :func:`parse_sweep`."""

    SECTION = "sweep"

    max_points: int = param(5000, "largest grid run without --yes", ge=1)
    save_trajectories: bool = param(False, "write trajectory.csv of every point into points/<key>/")
    grid: Mapping[str, Any] = dataclasses.field(default_factory=lambda: MappingProxyType({}))
    cases: Any = None
    plot: Any = None

    def __post_init__(self) -> None:
        validate(self, "sweep")


class SweepSpec:
    """A parsed ``[sweep]`` section: the base data, the swept keys and their values.

    Attributes
    ----------
    base
        The experiment data without ``[sweep]``.
    keys
        The swept keys in file order (``"case"`` first when there are cases).
    values
        The values of each key.
    cases
        Case label -> its ``"section.key" = value`` overrides.
    max_points, save_trajectories
        From ``[sweep]``.
    plot
        ``[sweep.plot]`` as a dict of the keys it sets, or ``None``.
    """

    def __init__(self, base: dict[str, Any], grid: dict[str, list[Any]], options: SweepOptions,
                 plot: PlotSpec | None, cases: list[tuple[str, dict[str, Any]]] | None = None) -> None:
        self.base = base
        self.cases = dict(cases or [])
        self.keys = (["case"] if cases else []) + list(grid)
        self.values = ([[label for label, _ in cases]] if cases else []) + [grid[k] for k in grid]
        self.max_points = options.max_points
        self.save_trajectories = options.save_trajectories
        self.plot_spec = plot
        self.plot = plot.as_dict() if plot is not None else None

    @property
    def n_points(self) -> int:
        """Number of points, counted without building the product."""
        return count_points(self.values)

    @property
    def points(self) -> list[tuple[Any, ...]]:
        """One tuple of values per point, in grid order (built on each call: check :attr:`n_points` first)."""
        return list(iter_assignments(self.values))

    def point_data(self, values: Sequence[Any]) -> dict[str, Any]:
        """The experiment data (TOML-like dict) of one point."""
        return point_data(self.base, self.keys, values, self.cases)


def _parse_plot(table: Any, keys: list[str], options: SweepOptions, names: tuple[str, ...]) -> PlotSpec | None:
    if table is None:
        return None
    if not isinstance(table, dict):
        raise ConfigError("[sweep.plot] must be a table")
    plot = from_mapping(PlotSpec, table, "sweep.plot")
    unused = sorted(set(table) - PLOT_KEYS[plot.kind] - {"kind"})
    if unused:
        raise ConfigError(f"sweep.plot.{unused[0]} is not used by kind = {plot.kind!r}; "
                          f"its keys: {', '.join(sorted(PLOT_KEYS[plot.kind]))}")
    allowed = ", ".join(repr(k) for k in keys)
    required = {"heatmap": ("x", "y"), "lines": ("x",), "overlay": ()}[plot.kind]
    for name in required:
        if not getattr(plot, name):
            raise ConfigError(f"sweep.plot.{name} is required for kind = {plot.kind!r}: one of the swept keys "
                              f"{allowed}")
    for name in ("x", "y", "facet", "series"):
        value = getattr(plot, name)
        if value and value not in keys:
            raise ConfigError(f"sweep.plot.{name} = {value!r}: must be one of the swept keys {allowed}")
    if "values" in PLOT_KEYS[plot.kind]:
        if not plot.values:
            raise ConfigError("sweep.plot.values is empty: give at least one metric, e.g. [\"success\"]")
        for v in plot.values:
            if v not in names:
                raise ConfigError(f"sweep.plot.values: {v!r} is not a metric; allowed: {', '.join(names)}")
    if plot.kind == "overlay" and not options.save_trajectories:
        raise ConfigError("sweep.plot.kind = 'overlay' reads every point's trajectory: it needs "
                          "sweep.save_trajectories = true")
    return plot


def parse_sweep(data: Mapping[str, Any]) -> SweepSpec:
    """Parse and check the ``[sweep]`` section of experiment data.

    Raises
    ------
    ConfigError
        No or an empty grid, an unknown ``[sweep]`` or ``[sweep.plot]`` key,
        a value of the wrong type or out of range, a grid key that is not an
        experiment key, a case that makes an invalid experiment, or a plot axis
        that is not a swept key (each message names the key).
    """
    table = data.get("sweep")
    if not isinstance(table, dict):
        raise ConfigError("the experiment file has no [sweep] section")
    options = from_mapping(SweepOptions, table, "sweep")
    base = {k: v for k, v in data.items() if k != "sweep"}
    grid_spec = table.get("grid", {})
    cases = parse_cases(table.get("cases"))
    if not isinstance(grid_spec, dict) or (not grid_spec and not cases):
        raise ConfigError("sweep.grid is empty: give at least one key, e.g. \"model.T_max\" = [0.6, 0.85]")
    if "case" in grid_spec and cases:
        raise ConfigError("sweep.grid key 'case' clashes with the [[sweep.cases]] column of the same name")
    grid = {key: grid_values(key, spec, base) for key, spec in grid_spec.items()}
    for label, sets in cases or []:
        try:
            parse_experiment(apply_overrides(base, sets))
        except ConfigError as exc:
            raise ConfigError(f"sweep case {label!r} is not valid: {exc}") from None
    # every key must be a real experiment key: validate each key with its first value
    for key, values in grid.items():
        try:
            parse_experiment(apply_overrides(base, {key: values[0]}))
        except ConfigError as exc:
            raise ConfigError(f"sweep.grid key {key!r} is not valid: {exc}") from None
    keys = (["case"] if cases else []) + list(grid)
    plot = _parse_plot(table.get("plot"), keys, options, metric_names(plant_of(base)))
    return SweepSpec(base, grid, options, plot, cases)
