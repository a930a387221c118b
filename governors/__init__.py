"""Governors behind one interface, with a registry by name.

``REGISTRY`` maps a kind (the ``[governor] kind`` key) to its class, like
scipy's ``solve_ivp`` methods.  A user's governor loads by
``kind = "package.module:ClassName"`` when it subclasses
:class:`governors.base.Governor`.
"""

from __future__ import annotations

import ast
import importlib
import importlib.machinery
import inspect
import keyword
import sys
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

    A ``module:Class`` kind is checked before anything is imported: the string's form, the
    module's location (found without executing it or its parent packages) and, in its source, a
    top-level ``class ClassName``.  Only then is the module imported, so that a wrong kind such as
    ``"this:x"`` never runs a module merely to be rejected.

    Raises
    ------
    ConfigError
        For an unknown kind (listing the known ones), a malformed ``module:Class`` string, a module
        that cannot be found or has no Python source, a source without that class, a module that
        fails to import, or a class that does not implement the interface (or is abstract).
    """
    if kind in REGISTRY:
        return REGISTRY[kind]
    if ":" not in kind:
        raise ConfigError(f"unknown governor.kind = {kind!r}; known kinds: {', '.join(sorted(REGISTRY))}, "
                          "or 'package.module:ClassName'")
    module_name, _, attr = kind.partition(":")
    parts = module_name.split(".")
    if not (all(p.isidentifier() and not keyword.iskeyword(p) for p in parts)
            and attr.isidentifier() and not keyword.iskeyword(attr)):
        raise ConfigError(f"governor.kind = {kind!r}: allowed a registry name ({', '.join(sorted(REGISTRY))}) or "
                          "'package.module:ClassName' (dotted Python names, one colon, a class name)")
    source = _module_source(kind, module_name)
    if not _defines_class(source, attr):
        raise ConfigError(f"governor.kind = {kind!r}: module {module_name!r} defines no top-level class {attr!r}")
    try:
        cls: Any = getattr(importlib.import_module(module_name), attr)
    except Exception as exc:  # any failure of the plug-in's own code is a configuration error here
        raise ConfigError(f"governor.kind = {kind!r}: cannot load it ({type(exc).__name__}: "
                          f"{' '.join(str(exc).split())})") from None
    if not (isinstance(cls, type) and issubclass(cls, Governor)):
        raise ConfigError(f"governor.kind = {kind!r} does not subclass governors.base.Governor")
    if inspect.isabstract(cls):
        missing = ", ".join(sorted(getattr(cls, "__abstractmethods__", ())))
        raise ConfigError(f"governor.kind = {kind!r} is an abstract class (does not implement {missing}): "
                          "allowed a concrete subclass of governors.base.Governor")
    return cls


def _module_source(kind: str, module_name: str) -> str:
    """The source text of ``module_name``, located without executing it or its parent packages."""
    if module_name in sys.modules:  # already imported: nothing new runs
        spec = getattr(sys.modules[module_name], "__spec__", None)
    else:
        spec, path = None, None
        parts = module_name.split(".")
        for i in range(len(parts)):
            name = ".".join(parts[: i + 1])
            if name in sys.modules:
                spec = getattr(sys.modules[name], "__spec__", None)
            else:
                # PathFinder only looks at files: unlike importlib.util.find_spec it never imports
                # the parent package to read its __path__
                spec = importlib.machinery.PathFinder.find_spec(name, path)
            if spec is None:
                raise ConfigError(f"governor.kind = {kind!r}: cannot load it (no module {name!r} on the import path)")
            path = spec.submodule_search_locations
            if i < len(parts) - 1 and path is None:
                raise ConfigError(f"governor.kind = {kind!r}: {name!r} is a module, not a package")
    origin = getattr(spec, "origin", None) if spec is not None else None
    if not origin or not str(origin).endswith(".py"):
        raise ConfigError(f"governor.kind = {kind!r}: module {module_name!r} has no Python source file; "
                          "a governor plug-in is a .py module")
    try:
        with open(origin, "rb") as fh:
            return fh.read().decode("utf-8", errors="replace")
    except OSError as exc:
        raise ConfigError(f"governor.kind = {kind!r}: cannot read {origin} ({exc.strerror})") from None


def _defines_class(source: str, name: str) -> bool:
    try:
        tree = ast.parse(source)
    except (SyntaxError, ValueError, RecursionError):
        return False
    return any(isinstance(node, ast.ClassDef) and node.name == name for node in tree.body)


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



