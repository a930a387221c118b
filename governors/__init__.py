"""Governors behind one interface, with a registry by name.

``REGISTRY`` maps a kind (the ``[governor] kind`` key) to its class, like
scipy's ``solve_ivp`` methods.  A user's governor loads by
``kind = "package.module:ClassName"`` when it subclasses
:class:`governors.base.Governor`.
"""

from __future__ import annotations

import importlib
from typing import Any

from coopctl.spec import ConfigError

from .base import Governor, GovernorContext, GovernorError, NoOptions, UpdateInfo
from .bisection import BisectionRG
from .erg import ExplicitRG
from .mpc import MpcGovernor
from .none import NoGovernor

__all__ = ["REGISTRY", "Governor", "GovernorContext", "GovernorError", "NoOptions", "UpdateInfo", "resolve_kind",
           "options_class", "options_for", "register"]

REGISTRY: dict[str, type[Governor]] = {
    "none": NoGovernor,
    "bisection": BisectionRG,
    "erg": ExplicitRG,
    "mpc": MpcGovernor,
}


def register(cls: type[Governor]) -> type[Governor]:
    """Add a governor class to :data:`REGISTRY` under ``cls.name`` (usable as a decorator)."""
    if not (isinstance(cls, type) and issubclass(cls, Governor)) or not cls.name:
        raise TypeError("a governor must subclass governors.base.Governor and set a name")
    REGISTRY[cls.name] = cls
    return cls


def resolve_kind(kind: str) -> type[Governor]:
    """The governor class of a kind: a registry name or ``"package.module:ClassName"``.

    Raises
    ------
    ConfigError
        For an unknown kind (listing the known ones) or a class that does not
        implement the interface.
    """
    if kind in REGISTRY:
        return REGISTRY[kind]
    if ":" in kind:
        module_name, _, attr = kind.partition(":")
        try:
            cls: Any = getattr(importlib.import_module(module_name), attr)
        except (ImportError, AttributeError) as exc:
            raise ConfigError(f"governor.kind = {kind!r}: cannot load it ({exc})") from None
        if not (isinstance(cls, type) and issubclass(cls, Governor)):
            raise ConfigError(f"governor.kind = {kind!r} does not subclass governors.base.Governor")
        return cls
    raise ConfigError(f"unknown governor.kind = {kind!r}; known kinds: {', '.join(sorted(REGISTRY))}, "
                      "or 'package.module:ClassName'")


def options_class(name: str) -> type:
    """Options dataclass of the ``[governor.<name>]`` sub-table."""
    cls = REGISTRY.get(name)
    if cls is None:
        raise ConfigError(f"unknown section [governor.{name}]; known: "
                          f"{', '.join(sorted(REGISTRY))}, prediction_model")
    return cls.Options


def options_for(cls: type[Governor], options: dict[str, Any]) -> Any:
    """The validated options of ``cls`` from the experiment's sub-tables (defaults if absent)."""
    return options.get(cls.name) or cls.Options()



