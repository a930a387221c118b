"""A family of linear plants built from numpy data: :func:`linear_plant` returns a :class:`~coopctl.plants.Plant`.

The plant is ``x' = time_scale (A x + B u)`` (``A`` (n, n), ``B`` (n, p)), pre-stabilized by a state feedback with
a reference feed-forward in the steady-state form

    ``u = u_ss(v) + gain_scale K (x_ss(v) - x)``,  ``x_ss(v) = Mx v``,  ``u_ss(v) = Mu v``,

where ``(Mx, Mu)`` solve ``A Mx + B Mu = 0`` and ``C Mx = I`` (``C`` selects the output states the m references
set): the minimum-norm solution of that linear system, which must hold exactly (the factory checks its residual).
So the steady state at the constant reference ``v`` is ``Mx v`` whatever ``time_scale`` and ``gain_scale`` (the
steady-state map is exact), the linearization is the loop itself (exact), and every margin at a steady state is
affine in ``v``: the admissible steady-state set of the references is the polytope ``H v <= h`` of the enabled
bounds' rows (:meth:`LinearConstraintSet.polytope`), onto which the desired reference is projected exactly
(:func:`project_onto_polytope`).

Records (validated frozen dataclasses of :func:`coopctl.spec.param` fields, generated per plant):

- ``Params`` (``[model]``): ``time_scale`` (> 0, the plant's speed; the steady states do not depend on it);
- ``Controller`` (``[controller]``): ``gain_scale`` (> 0, multiplies ``K``; an LQR gain stays stabilizing for
  ``gain_scale >= 0.5``; any other value is the user's to check);
- ``Constraints`` (``[constraints]``): ``{q}_min`` and ``{q}_max`` for every state and input ``q`` whose bound
  was finite at the factory (an infinite bound has no field and no margin); margins ``{q}_lower`` and
  ``{q}_upper`` in that order, the inputs' after the states';
- ``Initial``, ``Reference``: one field per state, one per reference (named after the output state it sets).
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
from collections.abc import Sequence
from typing import Any, ClassVar

import casadi as ca
import numpy as np
from scipy.optimize import linprog

from ..disturbances import DisturbanceConfig
from ..spec import ConfigError, param, validate
from ..uncertainty import UncertaintyConfig
from . import Plant, Quantity

__all__ = ["linear_plant", "LinearPlant", "LinearConstraintSet", "project_onto_polytope", "polytope_interval"]

_ROW_TOL = 1e-12
"""A polytope row whose coefficients' norm is below this (relative to the data's scale) is constant in v."""


def project_onto_polytope(r: np.ndarray, H: np.ndarray, h: np.ndarray, tol: float = 1e-10) -> np.ndarray:
    """The Euclidean projection of ``r`` (m,) onto ``{v : H v <= h}`` (H (k, m), h (k,)), exactly.

    The projection lies on a face whose affine hull is cut out by at most m linearly independent active rows,
    and it is the projection of ``r`` onto that hull; so the feasible point nearest to ``r`` among the
    projections onto the hulls of every set of at most m rows is the projection (an exact active-set
    enumeration: with m <= 3 and a few tens of rows, a few thousand small solves, once per desired reference).

    Parameters
    ----------
    r
        The point, shape (m,), in the references' units.
    H, h
        The rows, shapes (k, m) and (k,).
    tol
        Feasibility tolerance of a candidate, in the rows' units.

    Raises
    ------
    ConfigError
        When the polytope is empty (no candidate is feasible).
    """
    r = np.asarray(r, dtype=float)
    H, h = np.asarray(H, dtype=float).reshape(-1, r.size), np.asarray(h, dtype=float)
    if np.all(H @ r <= h + tol):
        return r.copy()
    best, best_d = None, math.inf
    for size in range(1, min(r.size, len(h)) + 1):
        for rows in itertools.combinations(range(len(h)), size):
            Hs, hs = H[list(rows)], h[list(rows)]
            G = Hs @ Hs.T
            if np.linalg.cond(G) > 1e10:
                continue  # dependent rows: their hull is another subset's
            cand = r - Hs.T @ np.linalg.solve(G, Hs @ r - hs)
            d = float(np.sum((cand - r) ** 2))
            if d < best_d and np.all(H @ cand <= h + tol):
                best, best_d = cand, d
    if best is None:
        raise ConfigError(f"the steady-state admissible set of the references is empty ({len(h)} rows): no "
                          "reference keeps every margin at its steady state; widen [constraints]")
    return best


def polytope_interval(H: np.ndarray, h: np.ndarray, k: int) -> tuple[float, float]:
    """The interval of component ``k`` over ``{v : H v <= h}``: (min, max), ``(inf, -inf)`` when it is empty.

    A linear program each way (scipy's HiGHS); an unbounded side is infinite.
    """
    m = H.shape[1]
    out = []
    for sign in (1.0, -1.0):
        c = np.zeros(m)
        c[k] = sign
        res = linprog(c, A_ub=H, b_ub=h, bounds=[(None, None)] * m, method="highs")
        if res.status == 2:
            return math.inf, -math.inf
        out.append(-sign * math.inf if res.status == 3 else float(res.x[k]))
    return out[0], out[1]


@dataclasses.dataclass(frozen=True)
class LinearConstraintSet:
    """A linear plant's resolved constraint set (:meth:`LinearPlant.constraint_set`).

    Attributes
    ----------
    bounds
        The finite bounds in :attr:`LinearPlant.constraint_names` order, in their quantities' units.
    upper
        Per bound: True for an upper bound (margin ``bound - q``), False for a lower one (``q - bound``).
    steady_rows
        Per bound: the row ``d q_ss / d v`` (m,) of the bounded quantity at the steady state (of ``Mx`` or ``Mu``).
    delta
        The tightening of every bound, in its quantity's unit (:meth:`tightened`).
    inset
        The governor's inset of the steady-state set of the references, in their units
        (:meth:`LinearPlant.with_reference_inset`).
    steady_interval
        The interval of the first reference the run's steady set carries (``None`` until set).
    """

    bounds: tuple[float, ...]
    upper: tuple[bool, ...]
    steady_rows: tuple[tuple[float, ...], ...]
    delta: float = 0.0
    inset: float = 0.0
    steady_interval: tuple[float, float] | None = None

    @property
    def enabled(self) -> tuple[bool, ...]:
        """Every margin is enabled (an infinite bound has none)."""
        return (True,) * len(self.bounds)

    def vector(self) -> np.ndarray:
        """The constraint vector ``pk`` of the margins: each bound moved inwards by :attr:`delta`, shape (k,)."""
        return np.array([b - self.delta if up else b + self.delta for b, up in zip(self.bounds, self.upper,
                                                                                   strict=True)])

    def tightened(self, delta: float) -> LinearConstraintSet:
        """The set with every bound moved inwards by ``delta`` more."""
        return self if delta == 0 else dataclasses.replace(self, delta=self.delta + float(delta))

    def with_steady_interval(self, lo: float, hi: float) -> LinearConstraintSet:
        """The set carrying the first reference's steady interval (the polytope stays the projection's set)."""
        return dataclasses.replace(self, steady_interval=(float(lo), float(hi)))

    def polytope(self, inset: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """The steady-state admissible references as unit rows ``H v <= h`` (H (k', m), h (k',)), shrunk by
        :attr:`inset` plus ``inset``; rows constant in v are left out when they hold, kept (as ``0 <= h < 0``,
        an empty set) when they do not."""
        return _polytope(self.vector(), self.upper, self.steady_rows, self.inset + inset)

    def project_reference(self, r: np.ndarray, inset: float = 0.0) -> np.ndarray:
        """The desired reference (m,) projected onto :meth:`polytope` shrunk by ``inset`` (exact)."""
        H, h = self.polytope(inset)
        return project_onto_polytope(np.asarray(r, dtype=float), H, h)


def _polytope(pk: np.ndarray, upper: Sequence[bool], rows: Sequence[Sequence[float]],
              inset: float) -> tuple[np.ndarray, np.ndarray]:
    m = len(rows[0]) if rows else 0
    H, h = [], []
    for b, up, a in zip(pk, upper, rows, strict=True):
        a = np.asarray(a, dtype=float) * (1.0 if up else -1.0)
        b = float(b) if up else -float(b)
        norm = float(np.linalg.norm(a))
        if norm <= _ROW_TOL:
            if b < 0:  # a bound no steady state meets: the set is empty
                H.append(np.zeros(m))
                h.append(b)
            continue
        H.append(a / norm)
        h.append(b / norm - inset)
    return np.array(H).reshape(-1, m), np.array(h)


class LinearPlant(Plant):
    """The base of the plants :func:`linear_plant` makes: its class data are ``A``, ``B``, ``K``, ``Mx``, ``Mu``."""

    A: ClassVar[np.ndarray]
    B: ClassVar[np.ndarray]
    K: ClassVar[np.ndarray]
    Mx: ClassVar[np.ndarray]
    Mu: ClassVar[np.ndarray]
    outputs: ClassVar[tuple[int, ...]]
    bound_names: ClassVar[tuple[str, ...]]
    """Per margin: the quantity it bounds (a state's or an input's name)."""

    @classmethod
    def _symbols(cls) -> tuple[ca.SX, ...]:
        n, p = cls.B.shape
        m = len(cls.references)
        s, v, pm, pc = ca.SX.sym("s", n), ca.SX.sym("v", m), ca.SX.sym("pm", 1), ca.SX.sym("pc", 1)
        u = ca.DM(cls.Mu) @ v + pc[0] * (ca.DM(cls.K) @ (ca.DM(cls.Mx) @ v - s))
        return s, v, pm, pc, u

    @classmethod
    def closed_loop(cls) -> ca.Function:
        """``f(s[n], v[m], pm[1], pc[1]) -> s_dot[n]``: ``time_scale (A s + B u)``."""
        return _closed_loop(cls)

    @classmethod
    def margins(cls) -> ca.Function:
        """``(s, v, pm, pc, pk) -> margins``: ``bound - q`` (upper) or ``q - bound`` (lower), q a state or input."""
        return _margins(cls)

    @classmethod
    def steady_state(cls, v: np.ndarray, params: Any, controller: Any, estimate: Any = None,
                     vectors: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """``Mx v`` (n,): the loop's equilibrium at ``v`` (m,) for every time and gain scale."""
        return cls.Mx @ np.asarray(v, dtype=float)

    @classmethod
    def linearization(cls, v: np.ndarray, params: Any, controller: Any, estimate: Any = None, *,
                      include_integral: bool | None = None,
                      vectors: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The loop's matrices (exact): ``time_scale (A - g B K)`` (n, n), ``time_scale B (Mu + g K Mx)`` (n, m),
        g the gain scale."""
        ts, g = (float(vectors[0][0]), float(vectors[1][0])) if vectors is not None else (
            params.time_scale, controller.gain_scale)
        return ts * (cls.A - g * cls.B @ cls.K), ts * cls.B @ (cls.Mu + g * cls.K @ cls.Mx)

    @classmethod
    def constraint_set(cls, config: Any, params: Any) -> LinearConstraintSet:
        """The ``[constraints]`` record's finite bounds with each bounded quantity's steady-state row."""
        names = cls.state_names()
        rows = []
        for q in cls.bound_names:
            M = cls.Mx[names.index(q)] if q in names else cls.Mu[[i.name for i in cls.inputs].index(q)]
            rows.append(tuple(map(float, M)))
        bounds = tuple(float(getattr(config, f"{q}_{'max' if c.endswith('_upper') else 'min'}"))
                       for q, c in zip(cls.bound_names, cls.constraint_names, strict=True))
        upper = tuple(c.endswith("_upper") for c in cls.constraint_names)
        return LinearConstraintSet(bounds=bounds, upper=upper, steady_rows=tuple(rows))

    @classmethod
    def steady_references(cls, pm_rows: np.ndarray, pk_rows: np.ndarray, controller: Any, estimate: Any,
                          pc: np.ndarray | None = None) -> np.ndarray:
        """Per constraint vector (row of ``pk_rows``), the interval of the first reference over the polytope,
        shape (N, 2) (the steady states do not depend on the plant's ``time_scale``)."""
        cs = cls.constraint_set(cls.Constraints(), cls.Params())
        out = []
        for pk in np.atleast_2d(pk_rows):
            H, h = _polytope(np.asarray(pk, dtype=float), cs.upper, cs.steady_rows, 0.0)
            out.append(polytope_interval(H, h, 0))
        return np.array(out, dtype=float).reshape(-1, 2)

    @classmethod
    def reference_interval(cls, constraints: Any) -> tuple[float, float]:
        """The first reference's interval over the set's polytope (before any inset)."""
        H, h = _polytope(constraints.vector(), constraints.upper, constraints.steady_rows, 0.0)
        return polytope_interval(H, h, 0)

    @classmethod
    def with_reference_interval(cls, constraints: Any, interval: tuple[float, float]) -> Any:
        """The set carrying ``interval``; the projection keeps to the polytope (:meth:`with_reference_inset`)."""
        return constraints.with_steady_interval(*interval)

    @classmethod
    def with_reference_inset(cls, constraints: Any, inset: float) -> LinearConstraintSet:
        """The set with its polytope shrunk by ``inset`` (in the references' units), checked not empty.

        Raises
        ------
        ConfigError
            Naming the plant, when no reference keeps ``inset`` from every row.
        """
        out = dataclasses.replace(constraints, inset=float(inset))
        H, h = out.polytope()
        lo, hi = polytope_interval(H, h, 0)
        if not lo <= hi:
            raise ConfigError(f"plant {cls.name!r}: its steady-state admissible set of the references is empty with "
                              f"the inset of {inset:g} (governor.projection_inset, uncertainty.inset); widen "
                              "[constraints] or lower the inset")
        return out

    @classmethod
    def reference_rows(cls, constraints: Any) -> tuple[np.ndarray, np.ndarray]:
        """The polytope's unit rows, the inset included (:meth:`LinearConstraintSet.polytope`)."""
        return constraints.polytope()


@functools.lru_cache(maxsize=64)
def _closed_loop(cls: type[LinearPlant]) -> ca.Function:
    s, v, pm, pc, u = cls._symbols()
    rhs = pm[0] * (ca.DM(cls.A) @ s + ca.DM(cls.B) @ u)
    return ca.Function(f"{cls.name}_rhs", [s, v, pm, pc], [rhs], ["s", "v", "pm", "pc"], ["s_dot"])


@functools.lru_cache(maxsize=64)
def _margins(cls: type[LinearPlant]) -> ca.Function:
    s, v, pm, pc, u = cls._symbols()
    pk = ca.SX.sym("pk", len(cls.constraint_names))
    names = cls.state_names()
    inputs = [q.name for q in cls.inputs]
    out = []
    for j, (q, c) in enumerate(zip(cls.bound_names, cls.constraint_names, strict=True)):
        val = s[names.index(q)] if q in names else u[inputs.index(q)]
        out.append(pk[j] - val if c.endswith("_upper") else val - pk[j])
    return ca.Function(f"{cls.name}_margins", [s, v, pm, pc, pk], [ca.vertcat(*out)])


def _steady_maps(A: np.ndarray, B: np.ndarray, outputs: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """``(Mx (n, m), Mu (p, m))``: the minimum-norm solution of ``A Mx + B Mu = 0``, ``Mx[outputs] = I``."""
    n, p = B.shape
    m = len(outputs)
    C = np.zeros((m, n))
    C[np.arange(m), list(outputs)] = 1.0
    M = np.block([[A, B], [C, np.zeros((m, p))]])
    rhs = np.vstack([np.zeros((n, m)), np.eye(m)])
    sol = np.linalg.lstsq(M, rhs, rcond=None)[0]
    residual = float(np.abs(M @ sol - rhs).max())
    if residual > 1e-9 * max(1.0, float(np.abs(M).max())):
        raise ValueError(f"linear_plant: no steady state sets the outputs {list(outputs)} (residual {residual:.3g} "
                         "of [A B; C 0] [Mx; Mu] = [0; I]); allowed outputs the inputs can hold at any value")
    return sol[:n], sol[n:]


def _bound_field(q: Quantity, side: str, value: float) -> Any:
    return param(float(value), f"{'largest' if side == 'max' else 'smallest'} {q.name}", unit=q.unit)


def linear_plant(name: str, A: np.ndarray, B: np.ndarray, K: np.ndarray, outputs: Sequence[int], *,
                 state_lower: Sequence[float] | None = None, state_upper: Sequence[float] | None = None,
                 input_lower: Sequence[float] | None = None, input_upper: Sequence[float] | None = None,
                 initial: Sequence[float] | None = None, reference: Sequence[float] | None = None,
                 state_names: Sequence[str] | None = None, input_names: Sequence[str] | None = None,
                 state_units: Sequence[str] | None = None,
                 input_units: Sequence[str] | None = None) -> type[LinearPlant]:
    """A :class:`~coopctl.plants.Plant` subclass of the linear plant ``x' = A x + B u`` under ``u = u_ss(v) +
    K (x_ss(v) - x)`` (see the module), its references setting the states ``outputs``.

    Parameters
    ----------
    name
        The plant's kind (``[plant] kind`` once registered with :func:`coopctl.plants.registry.register`).
    A, B
        The plant's matrices, shapes (n, n) and (n, p), per second.
    K
        The stabilizing state feedback, shape (p, n): ``A - B K`` must be Hurwitz (checked).
    outputs
        The indices of the m (1 to :data:`governors.erg._NAV_MAX_REF`) states the references set, distinct.
    state_lower, state_upper, input_lower, input_upper
        Box bounds (n,) and (p,), in the quantities' units; ``-inf`` / ``inf`` (the default) for none.
    initial, reference
        The defaults of ``[initial]`` (n,) and ``[reference]`` (m,); default zeros and ones.
    state_names, input_names, state_units, input_units
        Default ``x0 ..`` and ``u0 ..``, units empty.

    Returns
    -------
    type[LinearPlant]
        A new class (each call its own records and compiled functions).

    Raises
    ------
    ValueError
        One line naming the argument: wrong shapes, a feedback that does not stabilize, outputs that no steady
        state sets, lower bounds not below upper ones, no finite bound at all.
    """
    A, B, K = (np.array(x, dtype=float) for x in (A, B, K))
    if A.ndim != 2 or A.shape[0] != A.shape[1] or B.ndim != 2 or B.shape[0] != A.shape[0]:
        raise ValueError(f"linear_plant: A {A.shape} and B {B.shape}: allowed A (n, n) and B (n, p)")
    n, p = B.shape
    if K.shape != (p, n):
        raise ValueError(f"linear_plant: K {K.shape}: allowed ({p}, {n}) (inputs by states)")
    if not (np.isfinite(A).all() and np.isfinite(B).all() and np.isfinite(K).all()):
        raise ValueError("linear_plant: A, B and K must be finite")
    eig = np.linalg.eigvals(A - B @ K)
    if not eig.real.max() < 0:
        raise ValueError(f"linear_plant: A - B K has an eigenvalue with real part {eig.real.max():.3g} >= 0; allowed a "
                         "stabilizing K")
    outputs = tuple(int(i) for i in outputs)
    if not 1 <= len(outputs) <= 8 or len(set(outputs)) != len(outputs) or not all(0 <= i < n for i in outputs):
        raise ValueError(f"linear_plant: outputs {list(outputs)}: allowed 1 to 8 distinct state indices in [0, {n})")
    m = len(outputs)
    Mx, Mu = _steady_maps(A, B, outputs)
    snames = tuple(state_names or (f"x{i}" for i in range(n)))
    inames = tuple(input_names or (f"u{j}" for j in range(p)))
    sunits = tuple(state_units or ("",) * n)
    iunits = tuple(input_units or ("",) * p)
    if len(snames) != n or len(inames) != p or len(set(snames + inames)) != n + p:
        raise ValueError(f"linear_plant: state_names and input_names: allowed {n} and {p} distinct names")
    states = tuple(Quantity(nm, u, "state") for nm, u in zip(snames, sunits, strict=True))
    inputs = tuple(Quantity(nm, u, "input") for nm, u in zip(inames, iunits, strict=True))
    references = tuple(states[i] for i in outputs)

    def vec(x, size, fill, what):
        out = np.full(size, fill, dtype=float) if x is None else np.array(x, dtype=float).ravel()
        if out.shape != (size,) or np.isnan(out).any():
            raise ValueError(f"linear_plant: {what}: allowed {size} numbers (+-inf for none)")
        return out

    lows = np.concatenate([vec(state_lower, n, -np.inf, "state_lower"), vec(input_lower, p, -np.inf, "input_lower")])
    highs = np.concatenate([vec(state_upper, n, np.inf, "state_upper"), vec(input_upper, p, np.inf, "input_upper")])
    if not np.all(lows < highs):
        raise ValueError("linear_plant: every lower bound must lie below its upper bound")
    quantities = states + inputs
    fields, cnames, bnames = [], [], []
    for q, lo, hi in zip(quantities, lows, highs, strict=True):
        for side, value, margin in (("min", lo, "lower"), ("max", hi, "upper")):
            if math.isfinite(value):
                fields.append((f"{q.name}_{side}", float, _bound_field(q, side, value)))
                cnames.append(f"{q.name}_{margin}")
                bnames.append(q.name)
    if not cnames:
        raise ValueError("linear_plant: no finite bound: allowed at least one (a plant needs a margin)")
    x0 = vec(initial, n, 0.0, "initial")
    r0 = vec(reference, m, 1.0, "reference")

    def checked_bounds(self):
        validate(self, "constraints")
        for q in quantities:
            lo, hi = getattr(self, f"{q.name}_min", -math.inf), getattr(self, f"{q.name}_max", math.inf)
            if not lo < hi:
                raise ConfigError(f"constraints.{q.name}_min = {lo!r}: allowed below constraints.{q.name}_max = {hi!r}")

    made: list[type[LinearPlant]] = []  # the plant class, once made: the record resolves against it

    Constraints = dataclasses.make_dataclass("Constraints", fields, frozen=True, namespace={
        "__post_init__": checked_bounds,
        "resolve": lambda self, model: made[0].constraint_set(self, model),
        "__doc__": f"The ``[constraints]`` of plant {name!r}: its finite bounds."})

    def record(cls_name, section, names, values, units, doc):
        flds = [(nm, float, param(float(x), f"{doc} {nm}", unit=u)) for nm, x, u in zip(names, values, units,
                                                                                          strict=True)]
        ns = {"__post_init__": lambda self: validate(self, section),
              "vector": lambda self: np.array([getattr(self, nm) for nm in names], dtype=float),
              "__doc__": f"The ``[{section}]`` of plant {name!r}."}
        return dataclasses.make_dataclass(cls_name, flds, frozen=True, namespace=ns)

    Initial = record("Initial", "initial", snames, x0, sunits, "start")
    Reference = record("Reference", "reference", tuple(q.name for q in references), r0,
                       tuple(q.unit for q in references), "desired")
    Params = dataclasses.make_dataclass(
        "Params", [("time_scale", float, param(1.0, "the plant's speed: x' = time_scale (A x + B u)", gt=0))],
        frozen=True, namespace={"__post_init__": lambda self: validate(self, "model"),
                                "vector": lambda self: [self.time_scale],
                                "replace": lambda self, **kw: dataclasses.replace(self, **kw),
                                "__doc__": f"The ``[model]`` of plant {name!r}."})
    Controller = dataclasses.make_dataclass(
        "Controller", [("gain_scale", float, param(1.0, "multiplies the state feedback K", gt=0))],
        frozen=True, namespace={"__post_init__": lambda self: validate(self, "controller"),
                                "vector": lambda self, estimate=None: [self.gain_scale],
                                "integral_action": False, "n_states": n,
                                "__doc__": f"The ``[controller]`` of plant {name!r}."})
    Disturbances = dataclasses.make_dataclass("Disturbances", [], bases=(DisturbanceConfig,), frozen=True)
    Uncertainty = dataclasses.make_dataclass("Uncertainty", [], bases=(UncertaintyConfig,), frozen=True,
                                             namespace={"PARAMS": Params})
    attrs = {
        "name": name, "states": states, "references": references, "inputs": inputs,
        "Params": Params, "Controller": Controller, "Constraints": Constraints, "Initial": Initial,
        "Reference": Reference, "Disturbances": Disturbances, "Uncertainty": Uncertainty,
        "constraint_names": tuple(cnames), "bound_names": tuple(bnames),
        "command_margins": tuple(c for c, b in zip(cnames, bnames, strict=True) if b in inames),
        "projected_reference": references[0].name,
        "A": A, "B": B, "K": K, "Mx": Mx, "Mu": Mu, "outputs": outputs,
        "__doc__": f"The linear plant {name!r}: {n} states, {p} inputs, {m} references (coopctl.plants.linear).",
    }
    made.append(type(f"LinearPlant_{name}", (LinearPlant,), attrs))
    return made[0]
