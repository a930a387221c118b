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

from collections.abc import Sequence

from ..kernel import plant_kernel
from ..plugins import Registry
from . import Plant
from .double_integrator import DoubleIntegratorPlant
from .rod.plant import RodPlant

__all__ = ["REGISTRY", "BUILTIN", "ENTRY_POINT_GROUP", "DEFAULT", "register", "resolve_kind"]

BUILTIN: dict[str, type[Plant]] = {"rod": RodPlant, "double_integrator": DoubleIntegratorPlant}
"""The built-in kinds; no plug-in may take one of these names."""

ENTRY_POINT_GROUP = "coopctl.plants"
"""The entry-point group of installed plant plug-ins."""

_KINDS = Registry("plant", Plant, "coopctl.plants.Plant", BUILTIN, ENTRY_POINT_GROUP)

REGISTRY: dict[str, type[Plant]] = _KINDS.kinds
"""Every kind known by name in this process: the built-ins and those added by :func:`register`."""

DEFAULT = "rod"
"""The kind of a file without a ``[plant]`` section."""

register = _KINDS.register
"""Add a plant class to :data:`REGISTRY` under ``cls.name`` (usable as a decorator); see
:meth:`coopctl.plugins.Registry.register`."""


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
    return _KINDS.resolve(kind, plugin_path)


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
