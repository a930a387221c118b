"""Grid expansion: ``[sweep.grid]`` values, ``[[sweep.cases]]`` and the resolved points.

A grid value is a list, or ``{linspace = [start, stop, n], inset = ...}`` where
start and stop may be values the base experiment's plant names (the rod's ``"alpha_min"`` /
``"alpha_max"``: the attainable interval of its model; :meth:`coopctl.plants.Plant.named_values`).
Every point is the base experiment with the case's and the grid's values applied, resolved once into a frozen
:class:`coopctl.config.Experiment`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np

from ..config import Experiment, apply_overrides, parse_experiment
from ..results import json_safe
from ..spec import ConfigError

__all__ = ["Point", "grid_values", "parse_cases", "count_points", "iter_assignments", "resolve_point",
           "canonical_json"]


def canonical_json(obj: Any) -> str:
    """JSON text that is the same for equal data (sorted keys, no spaces, non-finite floats as text).

    Used for every hash of the sweep, so that equal configurations and results
    hash equally whatever their key order or container types (tuple / list).
    """
    return json.dumps(json_safe(obj), sort_keys=True, separators=(",", ":"), allow_nan=False)


@dataclasses.dataclass(frozen=True)
class Point:
    """One point of the grid, resolved.

    Attributes
    ----------
    index
        Position in grid order (the table's row order).
    values
        The point's value of each swept key (``case`` label first, if any).
    experiment
        The resolved experiment; ``None`` when the combination is invalid.
    config
        ``experiment.to_dict()`` as JSON data (what the point file stores and
        compares against); ``None`` when invalid.
    error
        The :class:`ConfigError` text of an invalid combination, else ``None``.
    """

    index: int
    values: tuple[Any, ...]
    experiment: Experiment | None
    config: dict[str, Any] | None
    error: str | None


def grid_values(key: str, spec: Any, base: Mapping[str, Any]) -> list[Any]:
    """The values of one ``[sweep.grid]`` entry.

    Raises
    ------
    ConfigError
        For a malformed entry or an empty list (the message names the key).
    """
    if isinstance(spec, list):
        values = spec
    elif isinstance(spec, dict):
        unknown = sorted(set(spec) - {"linspace", "inset"})
        if unknown or "linspace" not in spec:
            raise ConfigError(f"sweep.grid.{key}: expected a list or {{linspace = [start, stop, n], inset = ...}}")
        lin = spec["linspace"]
        if not (isinstance(lin, list) and len(lin) == 3 and isinstance(lin[2], int) and not isinstance(lin[2], bool)
                and lin[2] >= 1):
            raise ConfigError(f"sweep.grid.{key}.linspace must be [start, stop, n] with an integer n >= 1")
        inset = spec.get("inset", 0.0)
        if isinstance(inset, bool) or not isinstance(inset, (int, float)) or not math.isfinite(inset):
            raise ConfigError(f"sweep.grid.{key}.inset = {inset!r}: expected a finite number")
        ends = []
        for end, sign in ((lin[0], 1), (lin[1], -1)):
            if isinstance(end, (int, float)) and not isinstance(end, bool):
                ends.append(float(end) + sign * inset)
                continue
            named = _named_values(base)
            if isinstance(end, str) and end in named:
                value, inward = named[end]
                ends.append(value + inward * inset)
            else:
                names = [repr(n) for n in named]
                allowed = ", ".join(names[:-1]) + " or " + names[-1] if len(names) > 1 else "".join(names)
                raise ConfigError(f"sweep.grid.{key}.linspace: {end!r} is not a number"
                                  + (f", {allowed}" if allowed else ""))
        values = [float(x) for x in np.linspace(ends[0], ends[1], lin[2])]
    else:
        raise ConfigError(f"sweep.grid.{key}: expected a list of values, got {spec!r}")
    if not values:
        raise ConfigError(f"sweep.grid.{key} is empty: a grid needs at least one value per key")
    return values


def _named_values(base: Mapping[str, Any]) -> dict[str, tuple[float, int]]:
    """The values the base experiment's plant lets a grid name (:meth:`coopctl.plants.Plant.named_values`)."""
    # only the plant and its model decide them: parse just those sections
    exp = parse_experiment({k: v for k, v in base.items() if k in ("plant", "model")})
    return exp.plant.definition.named_values(exp.model)


def parse_cases(cases: Any) -> list[tuple[str, dict[str, Any]]] | None:
    """``[[sweep.cases]]``: a list of ``{label = "...", set = {"section.key" = value, ...}}``."""
    if cases is None:
        return None
    if not isinstance(cases, list) or not cases:
        raise ConfigError("sweep.cases must be a non-empty list of tables {label = ..., set = {...}}")
    out = []
    for i, case in enumerate(cases):
        if not isinstance(case, dict) or set(case) - {"label", "set"} or not isinstance(case.get("label"), str):
            raise ConfigError(f"sweep.cases[{i}] must be a table with a string label and a set table")
        sets = case.get("set", {})
        if not isinstance(sets, dict):
            raise ConfigError(f"sweep.cases[{i}].set must be a table of \"section.key\" = value")
        out.append((case["label"], sets))
    labels = [c[0] for c in out]
    if len(set(labels)) != len(labels):
        raise ConfigError("sweep.cases labels must be unique")
    return out


def count_points(values: Sequence[Sequence[Any]]) -> int:
    """Number of points of the cartesian product, counted without building it."""
    return math.prod(len(v) for v in values)


def iter_assignments(values: Sequence[Sequence[Any]]) -> Iterator[tuple[Any, ...]]:
    """The points' value tuples in grid order (the first key varies slowest)."""
    return itertools.product(*values)


def point_data(base: Mapping[str, Any], keys: Sequence[str], values: Sequence[Any],
               cases: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """The experiment data (TOML-like dict) of one point: base, then its case, then the grid values."""
    assignments = dict(zip(keys, values, strict=True))
    data = dict(base)
    if "case" in assignments and cases:
        data = apply_overrides(data, cases[assignments.pop("case")])
    return apply_overrides(data, assignments)


def resolve_point(index: int, values: tuple[Any, ...], data: Mapping[str, Any]) -> Point:
    """Resolve one point's data; an invalid combination becomes a point with ``error`` set.

    An invalid combination is a failed point, not a failed sweep: a grid over
    two keys may hold a few corners that no experiment allows.
    """
    try:
        exp = parse_experiment(data)
    except ConfigError as exc:
        return Point(index, values, None, None, f"ConfigError: {exc}")
    return Point(index, values, exp, json.loads(canonical_json(exp.to_dict())), None)


def invalid_point_key(data: Mapping[str, Any]) -> str:
    """Row id of an invalid point (it has no resolved config to key it by); never stored."""
    return "invalid-" + hashlib.sha256(canonical_json(data).encode()).hexdigest()[:12]
