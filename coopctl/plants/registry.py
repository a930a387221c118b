"""The plant registry: ``[plant] kind`` to a :class:`coopctl.plants.Plant` subclass.

Plants are selected like governors (:mod:`governors`), under the same rules (:mod:`coopctl.plugins`):

- ``kind = "rod"`` (the default) or any name in :data:`REGISTRY` (the built-ins and those added by
  :func:`register` from Python);
- ``kind = "myplant"``: an entry point named ``myplant`` in the group ``coopctl.plants`` of an
  installed distribution, e.g. ``[project.entry-points."coopctl.plants"] myplant =
  "mypkg.plant:MyPlant"``;
- ``kind = "package.module:ClassName"``: a module found in a folder named explicitly
  (``plant.plugin_path``, ``--plugin-path``) or on the installed import path (``sys.path`` without
  the current directory), checked in its source before it is imported.

A plug-in's name must differ from the built-in kinds (:data:`BUILTIN`).
"""

from __future__ import annotations

import inspect
from collections.abc import Sequence
from typing import Any

from ..kernel import plant_kernel
from ..plugins import load_class, load_entry_point, valid_kind
from ..spec import ConfigError
from . import Plant
from .rod.plant import RodPlant

__all__ = ["REGISTRY", "BUILTIN", "ENTRY_POINT_GROUP", "DEFAULT", "register", "resolve_kind"]

BUILTIN: dict[str, type[Plant]] = {"rod": RodPlant}
"""The built-in kinds; no plug-in may take one of these names."""

REGISTRY: dict[str, type[Plant]] = dict(BUILTIN)
"""Every kind known by name in this process: the built-ins and those added by :func:`register`."""

ENTRY_POINT_GROUP = "coopctl.plants"
"""The entry-point group of installed plant plug-ins."""

DEFAULT = "rod"
"""The kind of a file without a ``[plant]`` section."""


def register(cls: type[Plant]) -> type[Plant]:
    """Add a plant class to :data:`REGISTRY` under ``cls.name`` (usable as a decorator).

    Raises
    ------
    TypeError
        If ``cls`` is not a named :class:`~coopctl.plants.Plant` subclass.
    ValueError
        If ``cls.name`` is a built-in kind of another class.
    """
    if not (isinstance(cls, type) and issubclass(cls, Plant)) or not cls.name:
        raise TypeError("a plant must subclass coopctl.plants.Plant and set a name")
    if cls.name in BUILTIN and BUILTIN[cls.name] is not cls:
        raise ValueError(f"plant name {cls.name!r} is a built-in kind; allowed any other name "
                         f"(built-in: {', '.join(sorted(BUILTIN))})")
    REGISTRY[cls.name] = cls
    return cls


def _known_text() -> str:
    return (f"known kinds: {', '.join(sorted(REGISTRY))}, an installed plug-in (entry-point group "
            f"{ENTRY_POINT_GROUP!r}), or 'package.module:ClassName'")


def resolve_kind(kind: str, plugin_path: Sequence[str] = ()) -> type[Plant]:
    """The plant class of a kind: a registry name, an entry point, or ``"package.module:ClassName"``.

    Parameters
    ----------
    kind
        The ``plant.kind`` value.
    plugin_path
        Folders searched first for a ``module:Class`` kind (``plant.plugin_path``, ``--plugin-path``).

    Raises
    ------
    ConfigError
        One line naming ``plant.kind``: an unknown kind (listing the known ones), a malformed string, a
        module that cannot be found or loaded, a class that is not a concrete :class:`Plant`, or a
        plug-in named like a built-in.
    """
    if kind in REGISTRY:
        return REGISTRY[kind]
    if ":" not in kind:
        found = load_entry_point(kind, ENTRY_POINT_GROUP, "plant", _known_text())
        if found is None:
            raise ConfigError(f"unknown plant.kind = {kind!r}; {_known_text()}")
        value, cls = found
        cls = _check_plugin(kind, cls)
        if cls.name != kind:
            raise ConfigError(f"plant.kind = {kind!r}: the entry point's class {value!r} is named {cls.name!r}; "
                              "allowed an entry point named as its class's `name`")
        return cls
    if not valid_kind(kind):
        raise ConfigError(f"plant.kind = {kind!r}: allowed a registry name ({', '.join(sorted(REGISTRY))}) or "
                          "'package.module:ClassName' (dotted Python names, one colon, a class name)")
    return _check_plugin(kind, load_class(kind, plugin_path, "plant"))


def _check_plugin(kind: str, cls: Any) -> type[Plant]:
    if not (isinstance(cls, type) and issubclass(cls, Plant)):
        raise ConfigError(f"plant.kind = {kind!r} does not subclass coopctl.plants.Plant")
    if inspect.isabstract(cls):
        missing = ", ".join(sorted(getattr(cls, "__abstractmethods__", ())))
        raise ConfigError(f"plant.kind = {kind!r} is an abstract class (does not implement {missing}): "
                          "allowed a concrete subclass of coopctl.plants.Plant")
    if not cls.name:
        raise ConfigError(f"plant.kind = {kind!r}: the class sets no `name`; allowed a named plant")
    if cls.name in BUILTIN and cls is not BUILTIN[cls.name]:
        raise ConfigError(f"plant.kind = {kind!r}: its name {cls.name!r} is a built-in kind; allowed any "
                          f"other name (built-in: {', '.join(sorted(BUILTIN))})")
    return cls


def check_runnable(cls: type[Plant]) -> None:
    """Check that a plant's compiled kernel can be generated, in one line naming it.

    The built-ins pass; a plug-in plant gets the general kernel (:func:`coopctl.kernel.plant_kernel`):
    its closed loop and margins must be ``casadi.Function`` objects of its sizes, and it may not ask for
    the exponential integrator (``stiff_state``), which is the rod's.

    Raises
    ------
    ConfigError
        Naming ``plant.kind`` and what is wrong.
    """
    if cls not in BUILTIN.values():
        plant_kernel(cls)
