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

import functools
from collections.abc import Sequence

import numpy as np

from ..kernel import plant_kernel
from ..plugins import Registry
from ..spec import ConfigError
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
    its closed loop and margins must be ``casadi.Function`` objects of its sizes, it must name at least one
    margin, it may not ask for the exponential integrator (``stiff_state``), which is the rod's, and its
    steady-state map must be an equilibrium of its closed loop at the default records and reference
    (``|f(steady_state(v), v)|`` within :data:`STEADY_TOL`, the worst state named).

    Raises
    ------
    ConfigError
        Naming ``plant.kind`` and what is wrong.
    """
    if cls not in BUILTIN.values():
        _check_plug_in(cls)


STEADY_TOL = 1e-6
"""Largest ``|f(steady_state(v), v)|`` accepted at the default reference, per state and per unit of
``1 + max|steady_state(v)|`` (in the states' units per second): a map off the dynamics by more is refused."""


@functools.lru_cache(maxsize=64)
def _check_plug_in(cls: type[Plant]) -> None:
    """The checks of :func:`check_runnable` for a plug-in plant, once per class (a sweep resolves it per point)."""
    if not cls.constraint_names:
        raise ConfigError(f"plant.kind = {cls.name!r}: constraint_names is empty; allowed at least one named margin "
                          "(margins() >= 0 where a constraint holds: the governors keep them)")
    kernel = plant_kernel(cls)  # sizes of the closed loop and the margins, checked in one line there
    # the steady-state map against the dynamics at the default records (the governors trust the map)
    params, controller = cls.Params(), cls.Controller()
    v = np.asarray(cls.Reference().vector(), dtype=float)
    try:
        s = np.asarray(cls.steady_state(v, params, controller), dtype=float).ravel()
    except (ConfigError, ArithmeticError, ValueError) as exc:
        raise ConfigError(f"plant.kind = {cls.name!r}: steady_state() fails at the default reference v = {v.tolist()} "
                          f"({type(exc).__name__}: {' '.join(str(exc).split())})") from None
    if s.shape != (kernel.n_state,):
        raise ConfigError(f"plant.kind = {cls.name!r}: steady_state() returns shape {s.shape}; allowed "
                          f"({kernel.n_state},), one value per state")
    pm, pc = cls.param_vector(params), np.asarray(controller.vector(params), dtype=float)
    f = np.abs(np.asarray(cls.closed_loop()(s, v, pm, pc), dtype=float).ravel())
    worst = int(np.argmax(f)) if np.isfinite(f).all() else int(np.argmax(~np.isfinite(f)))
    bound = STEADY_TOL * (1.0 + float(np.abs(s).max(initial=0.0)))
    if not f[worst] <= bound:
        q = cls.states[worst]
        raise ConfigError(f"plant.kind = {cls.name!r}: steady_state() disagrees with closed_loop() at the default "
                          f"reference v = {v.tolist()}: the residual |f(steady_state(v), v)| is {f[worst]:.3g} "
                          f"{q.unit}/s in state {q.name!r} (allowed <= {bound:.3g}); the map must be the dynamics' "
                          "exact equilibrium")
