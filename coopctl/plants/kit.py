"""A kit for a short plant file: the records and the maps of a :class:`coopctl.plants.Plant` from declarations.

A plant written with the kit (see ``docs/byo_plant/two_tank.py``) declares

- its records with :func:`record` (``[model]``, ``[initial]``, ``[reference]``), :func:`controller`
  (``[controller]``, with the model parameters the controller believes) and :func:`constraints`
  (``[constraints]``: bounds named ``QUANTITY_max`` / ``QUANTITY_min``, each a margin ``>= 0``);
- a subclass of :class:`KitPlant` with its quantities and three symbolic maps written once, in CasADi:
  ``control(s, v, p, c) -> u`` (the pre-stabilizing controller), ``dynamics(s, u, p) -> s_dot`` (the plant)
  and ``outputs(s, u) -> {quantity: expression}`` (what the bounds bound), with ``p`` and ``c`` the
  parameters by name (``p.area1``, ``c.k_p``; a believed parameter is ``c.NAME``); and its exact
  steady-state map ``equilibrium(v, p, c) -> s`` in numpy (the same names, numbers).

:class:`KitPlant` derives the rest: the closed loop and the split (:meth:`~coopctl.plants.Plant.parts`), the
margins and their names, the linearization (CasADi's Jacobians at the equilibrium), the steady-state
admissible interval (sampled over :attr:`KitPlant.span`, its ends bisected), the ``[disturbances]`` and
``[uncertainty]`` records, and the constraint set.
"""

from __future__ import annotations

import dataclasses
import functools
import sys
from collections.abc import Sequence
from typing import Any, ClassVar

import casadi as ca
import numpy as np

from ..disturbances import DisturbanceConfig
from ..spec import validate
from ..uncertainty import UncertaintyConfig
from . import Plant

__all__ = ["record", "controller", "constraints", "BoundSet", "KitPlant", "Named"]

SPAN_POINTS = 201
"""Grid points of :attr:`KitPlant.span` at which the steady-state admissible interval is sampled."""
BISECTIONS = 40
"""Bisections of each end of the sampled interval (to ``span / 200 / 2^40``)."""


class _Validated:
    """What every kit record does: validated as its section on construction."""

    SECTION: ClassVar[str] = ""

    def __post_init__(self) -> None:
        validate(self, self.SECTION)

    def replace(self, **changes: Any) -> Any:
        return dataclasses.replace(self, **changes)


class _Record(_Validated):
    """A record with its numbers in field order."""

    BELIEVES: ClassVar[tuple[str, ...]] = ()

    def vector(self, estimate: Any = None) -> np.ndarray:
        """The record's numbers in field order, shape (fields,), then a controller's believed parameters of
        ``estimate`` (its ``[controller_model]``, default the true ``[model]``, given by the caller)."""
        own = [float(getattr(self, f.name)) for f in dataclasses.fields(self)]
        return np.array(own + [float(getattr(estimate, b)) for b in self.BELIEVES])


def _make(section: str, name: str, fields: dict[str, Any], base: type = _Record, **attrs: Any) -> type:
    # the caller's module and the record's name: pickle (a sweep's workers) finds the record where it is defined
    module = sys._getframe(2).f_globals.get("__name__", __name__)
    cls = dataclasses.make_dataclass(name, [(k, f.metadata["kind"], f) for k, f in fields.items()],
                                     bases=(base,), frozen=True, namespace={"SECTION": section, **attrs})
    cls.__module__ = module
    return cls


def record(section: str, name: str = "", **fields: Any) -> type:
    """A frozen record of :func:`coopctl.spec.param` ``fields`` (in order), validated as ``[section]``.

    Parameters
    ----------
    section
        Its table's name (``"model"``, ``"initial"``, ``"reference"``), named in its errors.
    name
        The class name (default the section's, capitalized: bind it to that module name for pickling).
    fields
        ``key=param(default, doc, unit=..., gt=...)``: its keys.

    Returns
    -------
    type
        A frozen dataclass with ``vector()`` (its numbers, shape (fields,)) and ``replace(**changes)``.
    """
    return _make(section, name or section.capitalize(), fields)


def controller(believes: Sequence[str] = (), name: str = "Controller", **fields: Any) -> type:
    """The ``[controller]`` record of a static controller (no states of its own).

    ``believes``: names of ``[model]`` parameters the controller uses (a feed-forward's model), read from the
    controller's model (``[controller_model]``, else the plant); ``vector(estimate)`` appends them after the
    fields, and :meth:`KitPlant.control` reads them as ``c.NAME``.
    """
    clash = set(believes) & set(fields)
    if clash:
        raise TypeError(f"kit.controller: {sorted(clash)} are both gains and believed parameters")
    return _make("controller", name, fields, integral_action=False, BELIEVES=tuple(believes))


@dataclasses.dataclass(frozen=True)
class BoundSet:
    """A resolved kit constraint set: bounds, each the margin ``bound - quantity`` (``_max``) or
    ``quantity - bound`` (``_min``), tightened inward, with the steady-state interval of the projected
    reference.

    Attributes
    ----------
    names
        The bound keys (``QUANTITY_max`` / ``QUANTITY_min``), the plant's constraint names.
    bounds
        Their values (n,) in the quantities' units, untightened.
    delta
        The tightening of each margin (n,), in the same units.
    steady_interval
        The admissible ``(lo, hi)`` of the projected reference, ``None`` until set.
    at
        The projected reference's index in the reference vector.
    """

    names: tuple[str, ...]
    bounds: tuple[float, ...]
    delta: tuple[float, ...]
    steady_interval: tuple[float, float] | None = None
    at: int = 0

    @property
    def enabled(self) -> tuple[bool, ...]:
        return (True,) * len(self.names)

    def vector(self) -> np.ndarray:
        """The margins' ``pk`` (n,): each bound moved inward by its tightening."""
        sign = np.array([1.0 if n.endswith("_max") else -1.0 for n in self.names])
        return np.asarray(self.bounds) - sign * np.asarray(self.delta)

    def tightened(self, delta: Any) -> BoundSet:
        """This set with every margin tightened by ``delta`` more (scalar or (n,))."""
        more = np.broadcast_to(np.asarray(delta, dtype=float), (len(self.names),))
        return dataclasses.replace(self, delta=tuple(np.asarray(self.delta) + more))

    def with_steady_interval(self, lo: float, hi: float) -> BoundSet:
        return dataclasses.replace(self, steady_interval=(float(lo), float(hi)))

    def project_reference(self, r: np.ndarray, inset: float = 0.0) -> np.ndarray:
        """The reference (m,) with its projected component clipped to the steady interval, less ``inset``."""
        out = np.array(r, dtype=float)
        if self.steady_interval is not None:
            lo, hi = self.steady_interval
            out[self.at] = np.clip(out[self.at], lo + inset, hi - inset)
        return out


class _Bounds(_Validated):
    # no vector(): a [constraints] record is resolved for its model first (ClosedLoopParams.build)
    AT: ClassVar[int] = 0

    def resolve(self, model: Any) -> BoundSet:
        names = tuple(f.name for f in dataclasses.fields(self))
        return BoundSet(names, tuple(float(getattr(self, n)) for n in names), (0.0,) * len(names), at=self.AT)


def constraints(name: str = "Constraints", **bounds: Any) -> type:
    """The ``[constraints]`` record: ``QUANTITY_max=param(...)`` / ``QUANTITY_min=param(...)``, one margin each
    (``QUANTITY`` a key of :meth:`KitPlant.outputs`), in order; ``resolve(model)`` gives the :class:`BoundSet`."""
    bad = [k for k in bounds if not (k.endswith("_max") or k.endswith("_min"))]
    if bad or not bounds:
        raise TypeError(f"kit.constraints: bound keys end in _max or _min, got {bad or 'none'}")
    return _make("constraints", name, bounds, base=_Bounds)


class Named:
    """A parameter vector read by name: ``Named(vector, names).area1`` is ``vector[names.index("area1")]``."""

    def __init__(self, vector: Any, names: Sequence[str]) -> None:
        self._vector, self._names = vector, tuple(names)

    def __getattr__(self, key: str) -> Any:
        if key.startswith("_") or key not in self._names:
            raise AttributeError(f"no parameter {key!r}; known: {', '.join(self._names)}")
        return self._vector[self._names.index(key)]


class KitPlant(Plant):
    """A plant from the kit's declarations: implement :meth:`control`, :meth:`dynamics`, :meth:`outputs`
    and :meth:`equilibrium`; set :attr:`span`.  ``Disturbances`` and ``Uncertainty`` are made for it, the
    constraint names are its ``[constraints]`` keys and the projected reference its first, unless set.

    Attributes
    ----------
    span
        ``(lo, hi)``: where the projected reference's admissible steady interval is looked for, in its unit.
    """

    span: ClassVar[tuple[float, float]] = (-1.0, 1.0)

    def __init_subclass__(cls, **kw: Any) -> None:
        super().__init_subclass__(**kw)
        for attr in ("Params", "Controller", "Constraints", "Initial", "Reference"):
            rec = cls.__dict__.get(attr)
            if isinstance(rec, type) and issubclass(rec, _Validated):
                # pickle (a sweep's workers) finds a kit record as an attribute of its plant, whatever it is named
                rec.__module__, rec.__qualname__ = cls.__module__, f"{cls.__qualname__}.{attr}"
        if "Disturbances" not in cls.__dict__:
            cls.Disturbances = _nested(cls, "Disturbances", DisturbanceConfig, MEASURED=tuple(cls.measured))
        if "Uncertainty" not in cls.__dict__ and "Params" in cls.__dict__:
            cls.Uncertainty = _nested(cls, "Uncertainty", UncertaintyConfig, PARAMS=cls.Params,
                                      MEASURED=tuple(cls.measured))
        if "Constraints" in cls.__dict__:
            cls.constraint_names = tuple(f.name for f in dataclasses.fields(cls.Constraints))
        if cls.references and not cls.__dict__.get("projected_reference"):
            cls.projected_reference = cls.references[0].name
        if "Constraints" in cls.__dict__ and cls.references:
            cls.Constraints.AT = cls.reference_names().index(cls.projected_reference)

    @staticmethod
    def control(s: Any, v: Any, p: Named, c: Named) -> Any:
        """The controller's command ``u`` (inputs,) at state ``s`` (n,) and reference ``v`` (m,), in CasADi."""
        raise NotImplementedError

    @staticmethod
    def dynamics(s: Any, u: Any, p: Named) -> Any:
        """The plant's ``s_dot`` (n,) under the command ``u``, in CasADi (a list of expressions or a vector)."""
        raise NotImplementedError

    @staticmethod
    def outputs(s: Any, u: Any) -> dict[str, Any]:
        """The bounded quantities by name (the ``QUANTITY`` of the bound keys), in CasADi."""
        raise NotImplementedError

    @staticmethod
    def equilibrium(v: np.ndarray, p: Named, c: Named) -> Any:
        """The exact steady state (n,) at the constant reference ``v`` (m,), in numpy."""
        raise NotImplementedError

    @classmethod
    def _names(cls) -> tuple[tuple[str, ...], tuple[str, ...]]:
        pnames = tuple(f.name for f in dataclasses.fields(cls.Params))
        return pnames, (*(f.name for f in dataclasses.fields(cls.Controller)), *cls.Controller.BELIEVES)

    @classmethod
    def _symbols(cls) -> tuple[Any, ...]:
        pnames, cnames = cls._names()
        s, v = ca.SX.sym("s", len(cls.states)), ca.SX.sym("v", len(cls.references))
        pm, pc = ca.SX.sym("pm", len(pnames)), ca.SX.sym("pc", len(cnames))
        u = ca.vertcat(cls.control(s, v, Named(pm, pnames), Named(pc, cnames)))
        return s, v, pm, pc, u, Named(pm, pnames)

    @classmethod
    def closed_loop(cls) -> ca.Function:
        s, v, pm, pc, u, p = cls._symbols()
        return ca.Function(cls.name + "_loop", [s, v, pm, pc], [ca.vertcat(*cls._listed(cls.dynamics(s, u, p)))])

    @classmethod
    def parts(cls) -> tuple[ca.Function, ca.Function]:
        s, v, pm, pc, u, p = cls._symbols()
        w = ca.SX.sym("u", u.size1())
        return (ca.Function(cls.name + "_control", [s, v, pm, pc], [u]),
                ca.Function(cls.name + "_plant", [s, w, pm], [ca.vertcat(*cls._listed(cls.dynamics(s, w, p)))]))

    @staticmethod
    def _listed(x: Any) -> list[Any]:
        return list(x) if isinstance(x, (list, tuple)) else [x]

    @classmethod
    def margins(cls) -> ca.Function:
        s, v, pm, pc, u, _ = cls._symbols()
        pk = ca.SX.sym("pk", len(cls.constraint_names))
        out = cls.outputs(s, u)
        g = [pk[i] - out[n[:-4]] if n.endswith("_max") else out[n[:-4]] - pk[i]
             for i, n in enumerate(cls.constraint_names)]
        return ca.Function(cls.name + "_margins", [s, v, pm, pc, pk], [ca.vertcat(*g)])

    @classmethod
    def _vectors(cls, params: Any, controller: Any, estimate: Any, vectors: Any) -> tuple[np.ndarray, np.ndarray]:
        if vectors is not None:
            return np.asarray(vectors[0], dtype=float), np.asarray(vectors[1], dtype=float)
        return cls.param_vector(params), np.asarray(controller.vector(estimate or params), dtype=float)

    @classmethod
    def steady_state(cls, v: np.ndarray, params: Any, controller: Any, estimate: Any = None,
                     vectors: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        pm, pc = cls._vectors(params, controller, estimate, vectors)
        pnames, cnames = cls._names()
        return np.asarray(cls.equilibrium(np.asarray(v, dtype=float), Named(pm, pnames), Named(pc, cnames)),
                          dtype=float)

    @classmethod
    def linearization(cls, v: np.ndarray, params: Any, controller: Any, estimate: Any = None, *,
                      include_integral: bool | None = None,
                      vectors: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """CasADi's Jacobians of :meth:`closed_loop` in ``s`` (n, n) and ``v`` (n, m) at the equilibrium of ``v``
        (a kit controller has no integral states: ``include_integral`` changes nothing)."""
        pm, pc = cls._vectors(params, controller, estimate, vectors)
        s_bar = cls.steady_state(v, params, controller, estimate, vectors=(pm, pc))
        A, B = _jacobians(cls)(s_bar, np.asarray(v, dtype=float), pm, pc)
        return np.asarray(A, dtype=float), np.asarray(B, dtype=float)

    @classmethod
    def constraint_set(cls, config: Any, params: Any) -> BoundSet:
        return config.resolve(params)

    @classmethod
    def steady_references(cls, pm_rows: np.ndarray, pk_rows: np.ndarray, controller: Any, estimate: Any,
                          pc: np.ndarray | None = None) -> np.ndarray:
        """Per row, the interval (lo, hi) of the projected reference in :attr:`span` whose equilibrium keeps
        every margin (the longest run of the sampled grid, its ends bisected; the other reference components
        at their defaults); ``(inf, -inf)`` where none does.  Shape (N, 2)."""
        pc = np.asarray(controller.vector(estimate) if pc is None else pc, dtype=float)
        at = cls.reference_names().index(cls.projected_reference)
        base = np.asarray(cls.Reference().vector(), dtype=float)
        g = cls.margins()

        def admissible(value: float, pm: np.ndarray, pk: np.ndarray) -> bool:
            v = base.copy()
            v[at] = value
            try:
                s = cls.steady_state(v, None, controller, estimate, vectors=(pm, pc))
            except (ArithmeticError, ValueError):
                return False
            m = np.asarray(g(s, v, pm, pc, pk), dtype=float).ravel()
            return bool(np.all(np.isfinite(s)) and np.all(m >= 0.0))

        grid = np.linspace(cls.span[0], cls.span[1], SPAN_POINTS)
        out = []
        for pm, pk in zip(np.atleast_2d(pm_rows), np.atleast_2d(pk_rows), strict=True):
            ok = np.array([admissible(x, pm, pk) for x in grid])
            if not ok.any():
                out.append((np.inf, -np.inf))
                continue
            # the longest run of admissible grid points
            edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(int), [0]])))
            starts, stops = edges[::2], edges[1::2] - 1
            k = int(np.argmax(stops - starts))
            ends = []
            for i, j in ((starts[k], starts[k] - 1), (stops[k], stops[k] + 1)):
                if j < 0 or j >= grid.size:
                    ends.append(float(grid[i]))
                    continue
                good, bad = float(grid[i]), float(grid[j])
                for _ in range(BISECTIONS):
                    mid = 0.5 * (good + bad)
                    good, bad = (mid, bad) if admissible(mid, pm, pk) else (good, mid)
                ends.append(good)
            out.append((ends[0], ends[1]))
        return np.array(out, dtype=float)


@functools.lru_cache(maxsize=64)
def _jacobians(cls: type[KitPlant]) -> ca.Function:
    f = cls.closed_loop()
    s, v, pm, pc = (ca.SX.sym(n, f.size1_in(i)) for i, n in enumerate(("s", "v", "pm", "pc")))
    rhs = f(s, v, pm, pc)
    return ca.Function(cls.name + "_jac", [s, v, pm, pc], [ca.jacobian(rhs, s), ca.jacobian(rhs, v)])


def _nested(owner: type, name: str, base: type, **attrs: Any) -> type:
    """A frozen subclass of a shared record, named ``owner.name`` for pickle."""
    cls = dataclasses.dataclass(frozen=True)(type(name, (base,), {"__annotations__": {}, **attrs}))
    cls.__module__, cls.__qualname__ = owner.__module__, f"{owner.__qualname__}.{name}"
    return cls
