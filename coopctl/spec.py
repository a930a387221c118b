"""Validated, frozen configuration records.

Every configuration section of an experiment is a frozen dataclass whose
fields are declared with :func:`param`.  A field carries its unit, its
documentation and its admissible range; :func:`validate` checks an instance
and :func:`from_mapping` builds one from a TOML table, rejecting unknown keys,
wrong types and out-of-range values with a :class:`ConfigError` that names the
key and the allowed range.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any, TypeVar

T = TypeVar("T")

__all__ = ["ConfigError", "param", "validate", "from_mapping", "to_mapping", "to_table", "table_value", "state_bounds"]


class ConfigError(ValueError):
    """A configuration value is missing, unknown, of the wrong type or out of range."""


def param(
    default: Any,
    doc: str,
    *,
    unit: str = "",
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    choices: tuple[Any, ...] | None = None,
    kind: type | None = None,
) -> Any:
    """Declare a configuration field.

    Parameters
    ----------
    default
        Default value (the paper's value where the paper gives one).
    doc
        One-line description.
    unit
        SI unit, e.g. ``"kg"``, ``"rad/s"``; empty for dimensionless values.
    gt, ge, lt, le
        Exclusive / inclusive bounds for numeric fields.
    choices
        Allowed values for string fields.
    kind
        The field's value type (``float``, ``int``, ``bool``, ``str``, ``tuple``);
        inferred from ``default`` when omitted.
    """
    if kind is None:
        kind = type(default)
    meta = {"doc": doc, "unit": unit, "gt": gt, "ge": ge, "lt": lt, "le": le,
            "choices": choices, "kind": kind}
    if isinstance(default, (list, dict)):
        raise TypeError("mutable defaults are not allowed")
    return dataclasses.field(default=default, metadata=meta)


def _range_text(meta: Mapping[str, Any]) -> str:
    if meta["choices"] is not None:
        return "one of " + ", ".join(repr(c) for c in meta["choices"])
    lo = "-inf"
    hi = "inf"
    left, right = "(", ")"
    if meta["gt"] is not None:
        lo = f"{meta['gt']:g}"
    if meta["ge"] is not None:
        lo, left = f"{meta['ge']:g}", "["
    if meta["lt"] is not None:
        hi = f"{meta['lt']:g}"
    if meta["le"] is not None:
        hi, right = f"{meta['le']:g}", "]"
    unit = f" {meta['unit']}" if meta["unit"] else ""
    return f"{left}{lo}, {hi}{right}{unit}"


def _check_value(section: str, name: str, value: Any, meta: Mapping[str, Any]) -> Any:
    key = f"{section}.{name}" if section else name
    kind = meta["kind"]
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}: expected a number, got {type(value).__name__} {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{key}: must be finite, got {value!r}; allowed range {_range_text(meta)}")
    elif kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected an integer, got {type(value).__name__} {value!r}")
    elif kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true or false, got {type(value).__name__} {value!r}")
    elif kind is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {type(value).__name__} {value!r}")
    elif kind is tuple:
        if isinstance(value, list):
            value = tuple(value)
        if not isinstance(value, tuple):
            raise ConfigError(f"{key}: expected a list, got {type(value).__name__} {value!r}")
    if meta["choices"] is not None and value not in meta["choices"]:
        raise ConfigError(f"{key} = {value!r}: must be {_range_text(meta)}")
    if kind in (float, int):
        bad = (
            (meta["gt"] is not None and not value > meta["gt"])
            or (meta["ge"] is not None and not value >= meta["ge"])
            or (meta["lt"] is not None and not value < meta["lt"])
            or (meta["le"] is not None and not value <= meta["le"])
        )
        if bad:
            raise ConfigError(f"{key} = {value!r}: out of range, allowed {_range_text(meta)}")
    return value


def validate(obj: Any, section: str) -> None:
    """Check every declared field of the dataclass instance ``obj``.

    Normalizes ints to floats and lists to tuples in place (frozen dataclasses
    are updated through ``object.__setattr__``).

    Raises
    ------
    ConfigError
        On the first field whose type or range is wrong.
    """
    for f in dataclasses.fields(obj):
        if "kind" not in f.metadata:
            continue
        value = _check_value(section, f.name, getattr(obj, f.name), f.metadata)
        object.__setattr__(obj, f.name, value)


def from_mapping(cls: type[T], table: Mapping[str, Any] | None, section: str, *, owner: str = "",
                 **overrides: Any) -> T:
    """Build the dataclass ``cls`` from a TOML table.

    Parameters
    ----------
    cls
        A dataclass declared with :func:`param` fields.
    table
        The TOML table (``None`` means all defaults).
    section
        Dotted name of the table, used in error messages.
    owner
        Who declares the table's keys (e.g. ``"plant 'rod'"``), named in the message of an unknown key.
    overrides
        Values used in place of the field defaults for keys the table omits.

    Raises
    ------
    ConfigError
        For a key that ``cls`` does not declare (the message lists the known
        keys), a wrong type or an out-of-range value.
    """
    table = dict(table or {})
    if not isinstance(table, dict):
        raise ConfigError(f"[{section}] must be a table")
    # fields set only by the code (a class's NOT_IN_FILES, e.g. ModelParams.rod_torque, which comes from
    # disturbances.rod_torque) are neither accepted from a file nor listed as its keys
    known = {f.name for f in dataclasses.fields(cls) if f.init} - set(getattr(cls, "NOT_IN_FILES", ()))
    unknown = sorted(set(table) - known)
    if unknown:
        of = f" of {owner}" if owner else ""
        raise ConfigError(
            f"unknown key {section}.{unknown[0]}{of}; known keys of [{section}]: {', '.join(sorted(known))}"
        )
    kwargs = {**overrides, **table}
    try:
        return cls(**kwargs)
    except TypeError as exc:  # a missing required field
        raise ConfigError(f"[{section}]: {exc}") from None
    except ConfigError as exc:
        # a record validated under its usual section name, used under another (e.g. [controller_model])
        own = getattr(cls, "SECTION", None)
        if own and section != own:
            raise ConfigError(str(exc).replace(f"{own}.", f"{section}.")) from None
        raise


def to_mapping(obj: Any) -> dict[str, Any]:
    """Return the declared fields of ``obj`` as a plain dict (tuples become lists)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            value = to_mapping(value)
        elif isinstance(value, tuple):
            value = list(value)
        out[f.name] = value
    return out


def to_table(obj: Any) -> dict[str, Any]:
    """Every field of the record ``obj`` as TOML-able data, generated from its fields (never a key list).

    Nested records become sub-tables (a record's own ``to_table`` method, where it has one, lays its
    sub-tables out), mappings become tables, tuples lists; ``None`` (absent in TOML) is left out, and
    so are the keys the record names in ``derived_keys()`` (values the record derives from other
    keys or sections, which its section may not set).  A new field is written as soon as it is
    declared, so a record always reparses to itself.
    """
    derived = set(obj.derived_keys()) if hasattr(obj, "derived_keys") else set()
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        if f.name in derived:
            continue
        value = table_value(getattr(obj, f.name))
        if value is not None:
            out[f.name] = value
    return out


def table_value(value: Any) -> Any:
    """A configuration value as TOML-able data (a record as its table: its own ``to_table`` first)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        own = getattr(value, "to_table", None)
        return own() if callable(own) else to_table(value)
    if isinstance(value, Mapping):
        return {str(k): table_value(v) for k, v in value.items()}
    if isinstance(value, (tuple, list)):
        return [table_value(v) for v in value]
    return value


def state_bounds(table: Any, key: str, names: tuple[str, ...]) -> dict[str, float]:
    """Validate a ``{name: bound}`` table (bounds finite and >= 0, in each name's unit).

    Parameters
    ----------
    table
        The TOML table, e.g. ``{alpha = 0.005}``.
    key
        Its dotted name, used in the messages.
    names
        The names allowed as keys (e.g. :data:`coopctl.plants.rod.model.MEASURED_STATES`).

    Raises
    ------
    ConfigError
        For a table that is not one, an unknown name or a bound that is not a finite number >= 0.
    """
    if not isinstance(table, Mapping):
        raise ConfigError(f"{key}: expected a table of state = bound, e.g. {{ alpha = 0.005 }}, got {table!r}")
    out = {}
    for name, value in table.items():
        if name not in names:
            raise ConfigError(f"unknown key {key}.{name}; allowed states: {', '.join(names)}")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
            raise ConfigError(f"{key}.{name} = {value!r}: out of range, allowed [0, inf) in the state's unit")
        out[name] = float(value)
    return out
