"""The plant interface: what the framework needs to know of a pre-stabilized plant.

A plant is a subclass of :class:`Plant`, in the style of the governors' plug-ins
(:class:`governors.base.Governor`): a class with a ``name``, declared records and a few
methods, registered by name in :mod:`coopctl.plants.registry` and selected by an
experiment file's ``[plant] kind`` (default ``"rod"``, the paper's UAV-UGV rod, in
:mod:`coopctl.plants.rod`).  It carries

- its named states, references and inputs, each with a unit (:class:`Quantity`);
- its parameter record ``Params``: a frozen dataclass of :func:`coopctl.spec.param` fields,
  so that the ``[model]`` tables, ``--set model.KEY=...``, the ``[uncertainty.model]`` box
  and sweeps work over any of its parameters, validated by the plant's own declarations;
  the pre-stabilizing controller's record ``Controller`` (``[controller]``) and the records
  of the other sections that are the plant's (``[constraints]``, ``[initial]``,
  ``[reference]``, ``[disturbances]``, ``[uncertainty]``);
- the closed-loop dynamics in CasADi, the pre-stabilizing controller included
  (:meth:`Plant.closed_loop`), and optionally the plant and the controller apart
  (:meth:`Plant.parts`, for sampled-data runs, noise and delay);
- its named constraint margins (:attr:`Plant.constraint_names`, :meth:`Plant.margins`);
- the steady-state map (the equilibrium at a constant reference, :meth:`Plant.steady_state`)
  and the admissible steady-state set the projection of the desired reference uses
  (:meth:`Plant.steady_references`, the interval of :attr:`Plant.projected_reference`; a plant whose
  set is a polytope of several references gives its rows, :meth:`Plant.reference_rows`, and takes the
  governor's inset in :meth:`Plant.with_reference_inset`, as :mod:`coopctl.plants.linear` does);
- optional hints: the state whose mode is stiff (:attr:`Plant.stiff_state`, treated exactly by
  the exponential integrator) and the certificate's box (:attr:`Plant.certificate_box`);
- optionally its own metrics, figures, analysis, animation, sampled-data verdict and noise
  tightening (:meth:`Plant.metrics`, :attr:`Plant.figures`, :attr:`Plant.analysis`,
  :attr:`Plant.animation`, :meth:`Plant.sampled_check`, :meth:`Plant.noise_tightening`).

The compiled kernel is generated per plant (:func:`coopctl.kernel.plant_kernel`, :mod:`coopctl.native`):
the rod's with its exponential integrator and certificate, any other plant's (without a stiff-mode hint)
with the general RK4 step from its :meth:`Plant.closed_loop` and :meth:`Plant.margins`, where the
bisection RG, both ERGs (the Lyapunov one for a linear loop, :func:`coopctl.affine.nonaffine_parts`) and the MPC
run; what that kernel does not have yet (the terminal condition's certificate, the sampled split) is refused in
one line.

A short plant file declares its records and its model with the kit (:mod:`coopctl.plants.kit`), which derives
the rest (the closed loop and its split, the margins, the Jacobians, the steady-state admissible set): see
``docs/byo_plant/two_tank.py``.

This module holds the interface only and imports nothing of any plant: a plant's own modules
live below ``coopctl.plants`` and are imported from low layers, which runs this file first.
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from typing import Any, ClassVar

import numpy as np

from ..spec import ConfigError

__all__ = ["Plant", "Quantity", "PlantMetrics", "DISABLED_MARGIN"]

DISABLED_MARGIN = 1.0e3
"""The value a disabled constraint's margin takes, in every plant's margin vector (far above any
enabled margin: a consumer tells them apart by ``margin < DISABLED_MARGIN / 2``)."""


@dataclasses.dataclass(frozen=True)
class Quantity:
    """A named, unit-carrying component of a plant's state, reference or input.

    Attributes
    ----------
    name
        The identifier used in files, tables and trajectory columns.
    unit
        SI unit (``"rad/s"``); empty for dimensionless quantities.
    doc
        One-line description.
    """

    name: str
    unit: str
    doc: str = ""


@dataclasses.dataclass(frozen=True)
class PlantMetrics:
    """A plant's own metrics of a run (:meth:`Plant.metrics`), merged into ``metrics.json``.

    Attributes
    ----------
    values
        The plant's metrics, first in ``metrics.json`` (JSON-able values).
    robust_values
        With a robust governor: the plant's metrics of the robust target.
    success
        The plant's part of the run's ``success``: settled on the target, nothing physical broken
        (``success`` also needs every enabled constraint margin >= 0).
    """

    values: dict[str, Any]
    robust_values: dict[str, Any]
    success: bool


class Plant(ABC):
    """A pre-stabilized plant: the records, the symbolic closed loop and the maps the governors use.

    Subclass it, set the class attributes and implement the abstract methods; register the class
    with :func:`coopctl.plants.registry.register` (or an entry point of the group
    ``coopctl.plants``, or ``[plant] kind = "package.module:ClassName"``).  Every method is a
    class method: a plant holds no state of its own; its numbers come in as records or vectors.

    Attributes
    ----------
    name
        The kind an experiment file's ``[plant] kind`` names.
    states, references, inputs
        The closed loop's state (shape (n,)), the applied reference (shape (m,)) and the plant's
        inputs, in vector order, each a :class:`Quantity`.
    measured
        The names of the states a sensor reads (the keys of the noise tables).
    Params
        The ``[model]`` record (frozen dataclass of :func:`coopctl.spec.param` fields, with a
        ``vector()`` method in field order).  Its ``NOT_IN_FILES`` fields are set by the code only.
    Controller
        The ``[controller]`` record of the pre-stabilizing controller.
    Constraints, Initial, Reference
        The ``[constraints]``, ``[initial]`` and ``[reference]`` records (``Initial`` and ``Reference``
        with a ``vector()`` method: the start state (n,) and the desired reference (m,)).
    Disturbances, Uncertainty
        The ``[disturbances]`` and ``[uncertainty]`` records: subclasses of
        :class:`coopctl.disturbances.DisturbanceConfig` and :class:`coopctl.uncertainty.UncertaintyConfig`
        with the plant's measured states and disturbance parameters.
    constraint_names
        The names of the margins :meth:`margins` returns, in order (>= 0 admissible).
    command_margins
        The names (among :attr:`constraint_names`) of the margins on the controller's commands: a
        sampled controller's held, delayed commands are judged on these.
    projected_reference
        The reference component the steady-state admissible set bounds (:meth:`steady_references`).
    stiff_state
        Optional hint: the state whose relaxation is stiff (the exponential integrator treats its
        linear part exactly); ``None`` for none.
    certificate_box
        Optional hint: half-widths around an equilibrium, one per fed-back state, inside which the
        terminal condition's certified set is looked for; ``None`` for none.
    metric_names
        The keys of the plant's own metrics (:meth:`metrics`: its values, then its robust values).
    metric_labels
        Axis labels (with units) of its metrics in a sweep's figure, by metric key.
    figures
        Optional: the plant's figures by role, each ``"package.module:function"`` (named, not imported:
        figures stand above the plant's layer): ``"run"`` draws a run's states
        (``function(runs, title) -> Figure``, runs as ``(label, Trajectory)`` pairs), ``"overlay"`` a
        sweep's runs from their trajectory tables (``function(runs, first_row, title)``).
    analysis
        Optional: the module of its analysis (``coopctl analyze``), named, not imported: it holds
        ``STEPS`` (the progress steps' names), ``write_analysis(exp, out, figure=True, progress=None)
        -> dict`` (writes the folder, returns the report), ``summary(report) -> str`` (the command's
        line) and ``lines(report) -> list[str]`` (its further lines); ``None``: any plant's analysis,
        :mod:`coopctl.analysis` (linearization, loop margins where :meth:`parts` is given, the horizon).
    animation
        Optional: ``"package.module:function"`` that animates a run folder (``coopctl animate``), called
        as ``function(run_dir, fps=, speed=, progress=) -> Path``; named, not imported, since a drawing
        stands above the plant's layer; ``None`` for none.
    """

    name: ClassVar[str] = ""
    states: ClassVar[tuple[Quantity, ...]] = ()
    references: ClassVar[tuple[Quantity, ...]] = ()
    inputs: ClassVar[tuple[Quantity, ...]] = ()
    measured: ClassVar[tuple[str, ...]] = ()
    Params: ClassVar[type]
    Controller: ClassVar[type]
    Constraints: ClassVar[type]
    Initial: ClassVar[type]
    Reference: ClassVar[type]
    Disturbances: ClassVar[type]
    Uncertainty: ClassVar[type]
    constraint_names: ClassVar[tuple[str, ...]] = ()
    command_margins: ClassVar[tuple[str, ...]] = ()
    projected_reference: ClassVar[str] = ""
    stiff_state: ClassVar[str | None] = None
    certificate_box: ClassVar[tuple[float, ...] | None] = None
    animation: ClassVar[str | None] = None
    analysis: ClassVar[str | None] = None
    metric_names: ClassVar[tuple[str, ...]] = ()
    figures: ClassVar[dict[str, str]] = {}
    metric_labels: ClassVar[dict[str, str]] = {}

    @classmethod
    def state_names(cls) -> tuple[str, ...]:
        """The names of :attr:`states`, in order."""
        return tuple(q.name for q in cls.states)

    @classmethod
    def reference_names(cls) -> tuple[str, ...]:
        """The names of :attr:`references`, in order."""
        return tuple(q.name for q in cls.references)

    @classmethod
    def trajectory_columns(cls) -> tuple[str, ...]:
        """trajectory.csv's columns for the plant's runs: ``t``, its measured states, each reference component
        applied (``<name>_applied``), its inputs, then its other states (the rod's: ``t, x, ..., beta_dot,
        x_applied, alpha_applied, u1, u2, u3, alpha_integral``).  The inputs are the controller's of
        :meth:`parts`: a plant that gives only its closed loop has no input columns."""
        others = tuple(n for n in cls.state_names() if n not in cls.measured)
        inputs = tuple(q.name for q in cls.inputs) if cls.parts() is not None else ()
        return ("t", *cls.measured, *(f"{r}_applied" for r in cls.reference_names()), *inputs, *others)

    @classmethod
    def param_names(cls) -> tuple[str, ...]:
        """The ``[model]`` keys a file may set: the fields of :attr:`Params` less its ``NOT_IN_FILES``."""
        hidden = set(getattr(cls.Params, "NOT_IN_FILES", ()))
        return tuple(f.name for f in dataclasses.fields(cls.Params) if f.init and f.name not in hidden)

    @classmethod
    def param_vector(cls, params: Any) -> np.ndarray:
        """The parameter vector ``pm`` of the compiled functions, shape (len(fields of Params),)."""
        return np.asarray(params.vector(), dtype=float)

    @classmethod
    def initial_state(cls, initial: Any, table: dict[str, Any], params: Any, controller: Any, estimate: Any) -> Any:
        """The ``[initial]`` record resolved against the loop (e.g. derived at an equilibrium); ``table``
        is the file's ``[initial]`` table.  By default the record as it is."""
        return initial

    @classmethod
    def sampled_check(cls, exp: Any, limits: bool = True) -> dict[str, Any] | None:
        """Optional: the sampled-data verdict of the resolved experiment ``exp`` (its controller sampled,
        its commands delayed): a dict with at least ``stable`` (bool), or ``None`` (a continuous
        controller, or no verdict: the default).  ``limits``: also the largest stable sample times."""
        return None

    @classmethod
    def noise_tightening(cls, params: Any, controller: Any, estimate: Any, constraints: Any,
                         interval: tuple[float, float], bounds: dict[str, float], h: float, n_steps: int, *,
                         noisy_controller: bool, scenarios: list[tuple[Any, Any]]) -> np.ndarray:
        """Optional: how much each margin must be tightened for bounded measurement noise
        (``[uncertainty.noise]``: ``bounds`` by state), one entry per :attr:`constraint_names`;
        ``interval``: the steady-state admissible interval of :attr:`projected_reference`; ``h``,
        ``n_steps``: the predictions' step [s] and length.  By default the plant has none."""
        raise ConfigError(f"plant {cls.name!r} has no noise tightening: [uncertainty.noise] is not available for it")

    @classmethod
    def tighten(cls, constraints: Any, delta: np.ndarray) -> Any:
        """The constraint set with each bound moved inwards by its margin's entry of ``delta``
        (:meth:`noise_tightening`)."""
        raise ConfigError(f"plant {cls.name!r} has no noise tightening: [uncertainty.noise] is not available for it")

    @classmethod
    def caption(cls, exp: Any) -> str:
        """What a figure's title says of the plant's records in the resolved experiment ``exp`` (one
        phrase, e.g. the rod's thrust limit and thrust law); empty by default."""
        return ""

    @classmethod
    def named_values(cls, params: Any) -> dict[str, tuple[float, int]]:
        """Values a sweep grid's ``linspace`` may name instead of a number, for the plant ``params``:
        ``{name: (value, inward)}``, where ``inward`` (+1 a lower end, -1 an upper end) is the direction
        a grid's ``inset`` moves it.  None by default."""
        return {}

    @classmethod
    def reference_interval(cls, constraints: Any) -> tuple[float, float] | None:
        """The steady-state admissible interval of :attr:`projected_reference` that the constraint set
        ``constraints`` (:meth:`constraint_set`'s) carries, in that reference's unit, or ``None`` where
        it carries none yet (then it is computed from :meth:`steady_references`).  By default the
        set's ``steady_interval`` attribute, if it has one."""
        iv = getattr(constraints, "steady_interval", None)
        return None if iv is None else (float(iv[0]), float(iv[1]))

    @classmethod
    def with_reference_interval(cls, constraints: Any, interval: tuple[float, float]) -> Any:
        """``constraints`` with its steady-state interval of :attr:`projected_reference` set to ``interval``
        (the robust or inset projection's), its constraint vector unchanged: by default the set's
        ``with_steady_interval(lo, hi)``."""
        return constraints.with_steady_interval(float(interval[0]), float(interval[1]))

    @classmethod
    def reference_rows(cls, constraints: Any) -> tuple[np.ndarray, np.ndarray]:
        """The steady-state admissible set of the applied references that ``constraints`` carries (the
        governor's inset included), as unit rows ``H v <= h``: ``H`` (k, m), ``h`` (k,), in the references'
        units.  The ERG's navigation field repels from these rows.

        By default the finite ends of :meth:`reference_interval` on :attr:`projected_reference` (no rows
        where the set carries no interval); a plant whose set is a polytope of several references returns
        its rows (:mod:`coopctl.plants.linear`)."""
        m = len(cls.references)
        iv = cls.reference_interval(constraints)
        H, h = np.zeros((0, m)), np.zeros(0)
        if iv is None:
            return H, h
        k = cls.reference_names().index(cls.projected_reference)
        rows, ends = [], []
        for sign, end in ((-1.0, iv[0]), (1.0, iv[1])):
            if np.isfinite(end):
                a = np.zeros(m)
                a[k] = sign
                rows.append(a)
                ends.append(sign * end)
        return (np.array(rows), np.array(ends)) if rows else (H, h)

    @classmethod
    def with_reference_inset(cls, constraints: Any, inset: float) -> Any:
        """``constraints`` with its steady-state admissible set of the references shrunk by ``inset`` (in the
        references' units: the governor's projection inset), for a set that is not the interval of
        :meth:`with_reference_interval`; by default ``constraints`` as it is (the interval carries the inset)."""
        return constraints

    @classmethod
    def run_summary(cls, metrics: dict[str, Any]) -> str:
        """The plant's part of ``coopctl run``'s one-line summary, from the run's ``metrics`` (``metrics.json``'s
        table): by default the smallest margin and the time in violation; the shared part
        (``constraint_violated``, ``success``) follows it."""
        return (f"min margin = {metrics['min_constraint_margin']:.6g}, "
                f"time in violation = {metrics['time_in_violation_s']:g} s")

    @classmethod
    def metrics(cls, traj: Any, target: np.ndarray, robust: bool) -> PlantMetrics:
        """The plant's own metrics of a run (:class:`coopctl.simulation.Trajectory` ``traj``) against
        the projected ``target`` reference (m,); ``robust`` when a robust governor ran.  By default
        none, and the run's success is the constraint margins' alone."""
        return PlantMetrics({}, {}, True)

    @classmethod
    @abstractmethod
    def closed_loop(cls) -> Any:
        """The pre-stabilized closed loop as a ``casadi.Function``
        ``f(s[n], v[m], pm, pc) -> s_dot[n]`` (units of :attr:`states` per second)."""

    @classmethod
    def parts(cls) -> tuple[Any, Any] | None:
        """Optionally the plant and the controller apart (``casadi.Function`` each), for sampled-data
        runs, noise and delay: the controller ``(s, v, pm, pc) -> u`` and the plant
        ``(s, u, pm) -> s_dot``; ``None`` when the plant offers only the closed loop."""
        return None

    @classmethod
    @abstractmethod
    def margins(cls) -> Any:
        """The constraint margins as a ``casadi.Function`` ``(s, v, pm, pc, pk) -> margins``, one per
        :attr:`constraint_names` entry, >= 0 where the constraint holds."""

    @classmethod
    @abstractmethod
    def steady_state(cls, v: np.ndarray, params: Any, controller: Any, estimate: Any = None,
                     vectors: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """The steady-state map: the closed loop's equilibrium at the constant reference ``v`` (m,),
        shape (n,), for the plant ``params`` under ``controller`` (believing ``estimate``); ``vectors``
        are their ``(pm, pc)`` when the caller holds them."""

    @classmethod
    @abstractmethod
    def linearization(cls, v: np.ndarray, params: Any, controller: Any, estimate: Any = None, *,
                      include_integral: bool | None = None,
                      vectors: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The closed loop's Jacobians ``d s_dot / d s`` (k, k) and ``d s_dot / d v`` (k, m) at the
        equilibrium of ``v``, over the k states that feed back (``include_integral``: keep a
        controller's integral states; default when the controller has integral action)."""

    @classmethod
    def reference_of(cls, s: np.ndarray) -> np.ndarray:
        """The reference (m,) that a state ``s`` (n,) holds at: by default the states named like the
        references (a reference component sets the state it is named after)."""
        names = cls.state_names()
        return np.asarray([s[names.index(r)] for r in cls.reference_names()], dtype=float)

    @classmethod
    @abstractmethod
    def constraint_set(cls, config: Any, params: Any) -> Any:
        """The constraint set of the ``[constraints]`` record ``config`` resolved for the plant ``params``:
        an object with ``vector()`` (the ``pk`` of :meth:`margins`), ``tightened(delta)``, ``enabled`` (one
        bool per margin), ``project_reference(r, inset=0.0)`` (the desired reference (m,) onto the steady
        admissible set) and ``with_steady_interval(lo, hi)`` (the set with that interval of
        :attr:`projected_reference`, from :meth:`steady_references` less the governor's inset, as the one
        ``project_reference`` clips to); the rod's carries its interval as ``steady_alpha`` instead."""

    @classmethod
    @abstractmethod
    def steady_references(cls, pm_rows: np.ndarray, pk_rows: np.ndarray, controller: Any, estimate: Any,
                          pc: np.ndarray | None = None) -> np.ndarray:
        """The admissible steady-state set the projection uses: per plant (row of ``pm_rows``, with its
        constraint vector, row of ``pk_rows``), the interval of :attr:`projected_reference` whose
        equilibrium keeps every margin, shape (N, 2)."""
