"""The governor interface.

A governor sits between the desired reference r = (x_d, alpha_d) and the
pre-stabilized loop: at each period it maps (time, measured state, r) to the
applied reference v = (x_a, alpha_a).  Every governor implements
:class:`Governor`; :class:`GovernorContext` gives it the prediction model,
the constraint set, a compiled rollout built once, and the linearizations it
may need.  The context is the governors' only door into the core: the
governor modules import from :mod:`coopctl` nothing but :mod:`coopctl.spec`
(tests/test_governor_api.py checks it), so the core's layout (parameter
vectors, the constraint vector, the compiled functions) can change behind it.

:class:`Governor` is a template method, in the spirit of scipy's
``OdeSolver.step()`` / ``_step_impl()``: :meth:`Governor.reset` sets v0 from
the initial state and checks that holding it is admissible (one message for
every governor), :meth:`Governor.update` projects the desired reference and
records the ``projected_reference`` event, and :meth:`Governor.timed_update`
times the call; a subclass implements :meth:`Governor._update` (and, if it
keeps state, :meth:`Governor._reset`).
"""

from __future__ import annotations

import abc
import dataclasses
import enum
import math
import time
from abc import ABC, abstractmethod
from typing import Any, ClassVar

import numpy as np

from coopctl.affine import AffineLoop, affine_loop, nonaffine_parts
from coopctl.kernel import margin_jacobian_function, run_kernel
from coopctl.native import CHECK_FN, algorithms
from coopctl.params import ClosedLoopParams
from coopctl.plants import DISABLED_MARGIN, Plant
from coopctl.plants.linear import polytope_interval
from coopctl.plants.registry import DEFAULT as DEFAULT_PLANT
from coopctl.plants.registry import REGISTRY as PLANTS
from coopctl.rollout import (
    DelayLine,
    EnsembleResult,
    EnsembleRollout,
    Linearizer,
    Rollout,
    RolloutResult,
    SampledEnsemble,
)

__all__ = ["Governor", "GovernorContext", "UpdateInfo", "GovernorError", "NoOptions", "Status", "Event"]


class Status(enum.StrEnum):
    """What an update did, in one word (str-valued: JSON and CSV output read as before).

    ``UpdateInfo.detail`` carries the specifics (the QP solver's status, "halfway").
    """

    OK = "ok"
    """The applied reference moved (or, for the pass-through, was the desired one)."""
    AT_TARGET = "at_target"
    """The applied reference is already the (projected) target: nothing ran."""
    AT_OPTIMUM = "at_optimum"
    """The MPC's decision is the current reference: nothing to certify."""
    HOLD = "hold"
    """The applied reference was held (no admissible move, an unsolved QP, a failed certification)."""
    PASS_THROUGH = "pass-through"
    """``kind = "none"``."""
    INADMISSIBLE_START = "inadmissible_start"
    """The exported C governor refused its initial state."""
    BAD_INPUT = "bad_input"
    """The exported C governor refused its arguments (e.g. a NaN)."""
    NOT_INITIALIZED = "not_initialized"
    """The exported C governor was updated before it was initialized."""


class Event(enum.StrEnum):
    """Notable events of an update, counted by :func:`coopctl.metrics.compute_metrics`."""

    PROJECTED_REFERENCE = "projected_reference"
    """The desired reference lies outside the (robust) steady-state admissible set: it was projected."""
    INADMISSIBLE_HOLD = "inadmissible_hold"
    """No step was admissible and the current reference no longer is either (model mismatch, noise)."""
    REJECTED_REFERENCE = "rejected_reference"
    """A candidate reference failed its rollout check."""
    QP_UNSOLVED = "qp_unsolved"
    """The MPC's QP was infeasible or stopped unsolved."""


class GovernorError(RuntimeError):
    """A governor cannot proceed (e.g. the initial state is not admissible)."""


@dataclasses.dataclass(frozen=True)
class NoOptions:
    """A governor without options of its own."""


@dataclasses.dataclass
class UpdateInfo:
    """What one update did.

    Attributes
    ----------
    rollouts
        Nonlinear rollouts run.
    status
        What the update did (:class:`Status`).
    events
        Notable events (:class:`Event`), in the order they happened.
    time_s
        Wall time of the update [s] (filled in by :meth:`Governor.timed_update`).
    extra
        Governor-specific numbers (e.g. the bisection's c).
    detail
        Specifics of the status, e.g. the QP solver's status of an MPC hold; empty if none.
    """

    rollouts: int = 0
    status: Status = Status.OK
    events: tuple[Event, ...] = ()
    time_s: float = 0.0
    extra: dict[str, float] = dataclasses.field(default_factory=dict)
    detail: str = ""


class GovernorContext:
    """Everything a governor may use, built once per run.

    Parameters
    ----------
    params
        The governor's nominal prediction loop (:class:`coopctl.params.ClosedLoopParams`): its
        prediction model, the pre-stabilizing controller (known to the governor), the model the
        controller uses for gravity compensation and gamma, and the constraint set resolved for
        the prediction model, whose steady-state interval is the (robust, when scenarios are
        given) set of admissible applied inclinations, already inset.  Its vectors feed the
        rollout, the ensemble and the linearizer; none is rebuilt here.
    period, horizon, prediction_step
        Governor period t_s, horizon t_h and the predictions' integrator step [s].
    scenarios
        Robust governors: the scenario loops of ``[uncertainty]`` (each the controller of
        ``params`` on a scenario plant, with its constraint set, same tightening as
        ``params.constraints``).  When given, :meth:`admissible` and :meth:`predict_robust`
        check every scenario in one compiled call (:class:`coopctl.rollout.EnsembleRollout`);
        :attr:`scenarios` lists them as (model, constraint set) pairs.
    early_termination
        Stop an admissibility check's prediction when it enters the certified set of its reference
        (the terminal condition's verdict is then known); ``False`` runs it on to the horizon's end,
        the margins after entry checked too (see ``native/rollout.c``).
    terminal
        Apply the terminal condition (``governor.terminal_condition``); ``False``: the finite-horizon
        verdict over ``horizon``.
    plant
        The plant's definition (:class:`coopctl.plants.Plant`): its steady-state map and
        linearization; default the registry's default plant.
    """

    def __init__(self, params: ClosedLoopParams, period: float, horizon: float, prediction_step: float,
                 scenarios: tuple[ClosedLoopParams, ...] = (), early_termination: bool = True,
                 terminal: bool = True, plant: type[Plant] | None = None) -> None:
        self.plant = plant or PLANTS[DEFAULT_PLANT]
        self.params = params
        self.model = params.model
        self.controller = params.controller
        self.controller_estimate = params.estimate
        self.constraints = params.constraints
        self.period = period
        self.horizon = horizon
        self.prediction_step = prediction_step
        self.horizon_steps = int(round(horizon / prediction_step))
        self.kernel = run_kernel(self.plant, params, prediction_step, scenarios=scenarios)
        """The plant's compiled kernel (:func:`coopctl.kernel.run_kernel`): every rollout of the context runs it."""
        self.rollout = Rollout(params.pm, params.pc, params.pk, prediction_step, kernel=self.kernel)
        self.scenario_params = tuple(scenarios)
        self.scenarios = tuple((p.model, p.constraints) for p in self.scenario_params)
        self.ensemble = (EnsembleRollout(np.array([p.pm for p in self.scenario_params]), params.pc,
                                         np.array([p.pk for p in self.scenario_params]), prediction_step,
                                         kernel=self.kernel)
                         if self.scenarios else None)
        self.scenario_steps = 0
        """Integrator steps run by the ensemble so far (its cost, summed over scenarios)."""
        self.sampled = None
        """:class:`coopctl.rollout.SampledEnsemble` when the governor predicts the sampled controller."""
        self.delay_line = None
        """The actuator FIFO of the sampled controller, handed over by :meth:`Governor.follow_commands`."""
        self.linear = LinearModel(self)
        """The prediction model's linearizations (:class:`LinearModel`), for the governors that linearize."""
        self.compiled = CompiledSearches(self)
        """Whole updates in one compiled call (:class:`CompiledSearches`), for the built-in governors."""
        self._rhs: Any = None
        self.terminal = bool(terminal) and not self.controller.integral_action
        """Whether admissibility checks apply the terminal condition: a prediction is admissible only
        if it enters the certified invariant set of its reference within the horizon, every margin
        kept up to entry (loops without integral action: the certificate leaves the integral state
        out; with it, the finite-horizon verdict stays)."""
        self.early_termination = bool(early_termination) and self.terminal
        """Whether a prediction stops at entry (the ``[governor] early_termination`` key); else it runs
        on to the horizon's end after entry, its later margins checked too."""

    def use_sampled_prediction(self, sample_time: float, delay_samples: int, sampled_horizon: float) -> None:
        """Predict the controller as sampled at ``sample_time`` [s] with ``delay_samples`` of delay.

        The first ``sampled_horizon`` [s] of each prediction (0: all of it) run the
        sampled controller from the actuator FIFO's contents (:attr:`delay_line`),
        the rest the continuous closed loop; until the governor is given the FIFO
        (:meth:`Governor.follow_commands`, before the start check), predictions are continuous.
        """
        if self.ensemble is None:  # a nominal governor: an ensemble of one
            self.ensemble = EnsembleRollout(self.rollout.pm[None], self.rollout.pc, self.rollout.pk[None],
                                            self.prediction_step, kernel=self.kernel)
        n_sub = max(1, int(math.ceil(sample_time / self.prediction_step - 1e-9)))
        span = sampled_horizon if sampled_horizon > 0 else self.horizon
        n_samples = int(round(span / sample_time))
        n_cont = self.horizon_steps - int(round(span / self.prediction_step))
        self.sampled = SampledEnsemble(self.ensemble, sample_time / n_sub, n_sub, n_samples, self.prediction_step,
                                       max(n_cont, 0))
        # the terminal condition is checked on the continuous rest of each sampled prediction: its
        # certified set is the continuous loop's, evidence (not proof) that the sampled loop keeps it
        self.delay_samples = int(delay_samples)

    @property
    def robust(self) -> bool:
        """True when predictions run over the ``[uncertainty]`` scenarios."""
        return bool(self.scenarios)

    def predict(self, s: np.ndarray, v: np.ndarray, record: bool = False,
                stop_on_violation: bool = True, steps: int | None = None) -> RolloutResult:
        """Roll the nominal prediction model out from ``s`` with ``v`` held over the horizon.

        The plain finite-horizon prediction (margins over ``steps``, recorded if asked), for inspection
        and plots; a governor's acceptance test is :meth:`admissible` (the terminal condition).
        """
        return self.rollout.run(s, v, self.horizon_steps if steps is None else steps,
                                record=record, stop_on_violation=stop_on_violation)

    def predict_robust(self, s: np.ndarray, v: np.ndarray, stop_on_violation: bool = True,
                       steps: int | None = None, certify: bool = False) -> EnsembleResult | RolloutResult:
        """Every scenario's prediction (robust), else the nominal one; both have ``admissible`` and ``min_margins``.

        ``certify`` applies the terminal condition (:attr:`terminal`): each prediction must enter its
        own scenario's certified set within the horizon; it stops there (:attr:`early_termination`),
        the margins and steps then covering the part run.
        """
        run_on = certify and self.terminal and not self.early_termination
        certify = certify and self.terminal
        if self.sampled is not None and self.delay_line is not None and steps in (None, self.horizon_steps):
            res = self.sampled.run(s, v, self.delay_line, stop_on_violation, certify=certify, run_on=run_on)
            self.scenario_steps += res.total_steps
            return res
        if self.ensemble is None or (self.sampled is not None and len(self.scenarios) == 0):
            n = self.horizon_steps if steps is None else steps
            return self.rollout.run(s, v, n, stop_on_violation=stop_on_violation, certify=certify, run_on=run_on)
        res = self.ensemble.run(s, v, self.horizon_steps if steps is None else steps, stop_on_violation,
                                certify=certify, run_on=run_on)
        self.scenario_steps += res.total_steps
        return res

    def admissible(self, s: np.ndarray, v: np.ndarray) -> bool:
        """True if holding ``v`` from ``s`` keeps every margin >= 0 until the prediction enters the
        certified invariant set of ``v``, and it enters within the horizon (every scenario in its own
        scenario's set, if robust): the terminal condition (:attr:`terminal`).

        Predictions stop at entry (:attr:`early_termination`).
        """
        if self.ensemble is None and self.sampled is None:  # the nominal prediction (predict_robust's branch)
            return self.rollout.admissible(s, v, self.horizon_steps, certify=self.terminal,
                                           run_on=self.terminal and not self.early_termination)
        return self.predict_robust(s, v, certify=True).admissible

    AT_REST_TOL = 1e-9
    """Largest |s_dot| entry [SI units per s] at which :meth:`at_rest` calls a state at rest (round-off)."""

    def at_rest(self, s: np.ndarray, v: np.ndarray) -> bool:
        """True when ``s`` is an equilibrium of holding ``v`` in every prediction loop (nominal and
        scenarios): every entry of the closed loop's right-hand side within :attr:`AT_REST_TOL`."""
        if self._rhs is None:
            self._rhs = self.plant.closed_loop()
        loops = self.scenario_params or (self.params,)
        return all(float(np.max(np.abs(np.asarray(self._rhs(s, v, p.pm, p.pc))))) <= self.AT_REST_TOL
                   for p in loops)

    def equilibrium(self, v: np.ndarray) -> np.ndarray:
        """Equilibrium state of the prediction model for the reference ``v``, shape (7,)."""
        return self.plant.steady_state(v, self.model, self.controller, self.controller_estimate,
                                       (self.params.pm, self.params.pc))

    def project(self, r: np.ndarray, inset: float = 0.0) -> np.ndarray:
        """The desired reference projected on the (robust) steady-state admissible set, shape (2,)."""
        return self.constraints.project_reference(r, inset=inset)

    def reference_box(self) -> tuple[list[float], list[float]]:
        """The bounding box of the steady-state admissible set of the references (:meth:`Plant.reference_rows`,
        the governor's inset included): per reference its (lowest, highest) value, infinite where a side is
        unbounded (:func:`coopctl.plants.linear.polytope_interval`, a linear program per side)."""
        H, h = self.plant.reference_rows(self.constraints)
        m = len(self.plant.references)
        if not len(h):
            return [-np.inf] * m, [np.inf] * m
        ends = [polytope_interval(H, h, k) for k in range(m)]
        return [lo for lo, _ in ends], [hi for _, hi in ends]

    def nonlinear_parts(self) -> tuple[str, ...]:
        """The parts of the plant's closed loop and margins that are not affine in the state and the reference
        (:func:`coopctl.affine.nonaffine_parts`); empty for a linear plant."""
        return nonaffine_parts(self.plant)

    def affine_loop(self) -> AffineLoop:
        """The prediction model as matrices, for a linear plant (:func:`coopctl.affine.affine_loop`): its
        closed loop and enabled margins (tightened as the governor's), read off the plant's CasADi model.

        Raises
        ------
        coopctl.spec.ConfigError
            For a plant that is not linear, naming its first part that is not affine.
        """
        return affine_loop(self.plant, self.params.pm, self.params.pc, self.params.pk)


class LinearModel:
    """The prediction model's linearizations: what the governors that linearize (the MPC, the Lyapunov
    ERG) use, as ``context.linear``.

    Parameters
    ----------
    context
        The :class:`GovernorContext` whose prediction model is linearized.
    """

    def __init__(self, context: GovernorContext) -> None:
        self._ctx = context
        self._linearizer: Linearizer | None = None
        self._margin_jacobian: Any = None

    @property
    def integral_action(self) -> bool:
        """True when the controller has an integral state (k_i > 0): the loop then has 7 states, else 6."""
        return self._ctx.params.integral_action

    @property
    def n_states(self) -> int:
        """States of the loop that feed back: 7 with integral action, else 6 (the integral state dropped)."""
        return self._ctx.params.n_states

    @property
    def enabled_constraints(self) -> np.ndarray:
        """Indices of the enabled constraints, in the order of the plant's ``constraint_names``."""
        return np.flatnonzero(np.asarray(self._ctx.constraints.enabled, dtype=bool))

    @property
    def linearizer(self) -> Linearizer:
        """Compiled ``(s, v) -> (A, B, f, g, Gs, Gv)`` of the prediction model (built once, on first use).

        ``A, B, f``: closed-loop Jacobians and right-hand side, shapes (7,7), (7,2), (7,); ``g, Gs, Gv``:
        every margin (8,) and its Jacobians in s (8,7) and v (8,2).
        """
        if self._linearizer is None:
            r = self._ctx.rollout
            self._linearizer = Linearizer(r.pm, r.pc, r.pk, kernel=self._ctx.kernel)
        return self._linearizer

    def linearize(self, s: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, ...]:
        """``(A, B, f, g, Gs, Gv)`` at (s, v), see :attr:`linearizer`."""
        return self.linearizer(s, v)

    def state_jacobian(self, v: np.ndarray) -> np.ndarray:
        """The closed loop's Jacobian in the state at the equilibrium of ``v``, shape (n, n).

        n is 7 with integral action, else 6 (the integral state dropped).  The ``A`` of
        :attr:`linearizer` (the one linearization, :func:`coopctl.kernel.linearization_function`),
        through its closed-loop half on CasADi's VM.
        """
        ctx = self._ctx
        A, _ = ctx.plant.linearization(v, ctx.model, ctx.controller, ctx.controller_estimate,
                                       include_integral=self.integral_action, vectors=(ctx.params.pm, ctx.params.pc))
        return A

    def active_margins(self, s: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The enabled margins at (s, v) and their Jacobian in the state: shapes (m,) and (m, 7).

        The ``g, Gs`` of :attr:`linearizer`, through the margin half of the one linearization
        (:func:`coopctl.kernel.margin_jacobian_function`) on CasADi's VM.
        """
        if self._margin_jacobian is None:
            self._margin_jacobian = margin_jacobian_function()
        r = self._ctx.rollout
        g, dg, _ = self._margin_jacobian(s, v, r.pm, r.pc, r.pk)
        g, dg = np.asarray(g).ravel(), np.asarray(dg)
        # a disabled margin is a large constant (DISABLED_MARGIN), not a constraint
        active = g < DISABLED_MARGIN * 0.5
        return g[active], dg[active]


class CompiledSearches:
    """The governors' algorithms, each once in C, as ``context.compiled``: the bisection RG's update
    (``native/search.c``), the trajectory ERG's (``native/trajectory.c``) and the Lyapunov ERG's
    (``native/erg.c``).

    A search runs over a check: the compiled rollout itself where the check is the context's own
    nominal one (one C call per update, no Python between candidates), else a Python callback (a
    robust ensemble, a sampled prediction, the CasADi backend's rollout, a subclass's own check).  The
    search is the same text either way.

    Parameters
    ----------
    context
        The :class:`GovernorContext` whose checks the searches apply.
    """

    def __init__(self, context: GovernorContext) -> None:
        self._ctx = context
        self._callback = _Callback()

    @staticmethod
    def algorithms() -> Any:
        """The compiled algorithms (:func:`coopctl.native.algorithms`); a :class:`GovernorError` without a C
        compiler (the governors' algorithms exist in C only)."""
        algo = algorithms()
        if algo is None:
            raise GovernorError("the governors' searches are compiled C (coopctl/native/search.c, trajectory.c, "
                                "erg.c) and no C compiler was found: install one (cc, gcc or clang, or set CC)")
        return algo

    def bisection(self, s: np.ndarray, v: np.ndarray, target: np.ndarray, warm_start: bool, grid: int,
                  tolerance: float, min_step: float, memory: np.ndarray, split: float = 0.5,
                  check: Any = None) -> tuple[int, float, int, np.ndarray]:
        """The bisection RG's update (``coop_bisection_update`` of ``native/search.c``).

        Parameters
        ----------
        s, v, target
            The state (7,), the applied reference (2,) and the projected desired reference (2,).
        warm_start, grid, tolerance, min_step
            The search's options (:class:`governors.bisection.BisectionOptions`; grid 2**n points).
        memory
            The last update's ``(last_small, last_partial, last_hold)``, a C-int array (3,), updated.
        split
            Where a bracket splits: 0.5, or the robust split in (0.5, 1).
        check
            ``check(candidate) -> bool``; ``None``: the context's :meth:`GovernorContext.admissible` at ``s``,
            through the compiled rollout where that is the library's nominal check.

        Returns
        -------
        (outcome, c, checks, v_new)
            0 moved (c = 0: held with v admissible), 1 the inadmissible hold, 2 at the target; the
            fraction c of ``target - v``; the candidates checked; the new reference (2,).
        """
        ctx = self._ctx
        if not 1 <= grid <= 2**30:  # (a C int)
            raise GovernorError(f"grid = {grid!r}: allowed 1 to 2**30 points")
        if check is None and split == 0.5 and self.checks_are_nominal_compiled():
            return ctx.rollout.bisection_update(s, v, target, ctx.horizon_steps, ctx.terminal,
                                                ctx.terminal and not ctx.early_termination, warm_start, grid,
                                                tolerance, min_step, memory)
        if check is None:
            def check(cand: np.ndarray) -> bool:
                return ctx.admissible(s, cand)
        key = self._callback.arm(lambda cand: (bool(check(cand)), 0.0), len(v))
        v_new = np.array(v, dtype=float)
        c, checks = np.zeros(1), np.zeros(1, dtype=np.intc)
        try:
            outcome = self.algorithms().bisection(self._callback.fn, key, len(v_new), v_new.ctypes.data,
                                                  np.ascontiguousarray(target, dtype=float).ctypes.data,
                                                  int(warm_start), int(grid), float(tolerance), float(min_step),
                                                  memory.ctypes.data, float(split), c.ctypes.data,
                                                  checks.ctypes.data)
        except BaseException:
            self._callback.done(key, 0, "coop_bisection_cb")
            raise
        self._callback.done(key, outcome, "coop_bisection_cb")
        return outcome, float(c[0]), int(checks[0]), v_new

    def trajectory(self, s: np.ndarray, v: np.ndarray, target: np.ndarray, steps: int, navigation: np.ndarray,
                   period: float, kappa: float, delta: float, backoff: float) -> tuple[bool, np.ndarray, float, float]:
        """The trajectory ERG's update (``coop_trajectory_update`` of ``native/trajectory.c``).

        The candidate's check is the context's prediction over ``steps`` steps with the terminal
        condition (:meth:`GovernorContext.predict_robust` with ``certify``; every scenario's, if robust):
        the compiled rollout inside the C update where that is the library's nominal one, else called back.

        Parameters
        ----------
        s, v, target
            The state (n,), the applied and the projected desired reference (m,).
        steps
            The prediction's steps.
        navigation
            The navigation field's constants (:meth:`governors.erg.ExplicitRG.navigation_constants`).
        period, kappa, delta, backoff
            The governor period [s], the DSM gain [1/s], the DSM [1/s] and the back-off of the last update.

        Returns
        -------
        (accepted, v_new, delta, backoff)
        """
        ctx = self._ctx
        io = np.array([delta, backoff], dtype=float)
        nav = np.ascontiguousarray(navigation, dtype=float)
        if self.checks_are_nominal_compiled():
            accepted, v_new = ctx.rollout.trajectory_update(s, v, target, steps, ctx.terminal,
                                                            ctx.terminal and not ctx.early_termination, nav,
                                                            period, kappa, io)
            return accepted, v_new, float(io[0]), float(io[1])

        def check(cand: np.ndarray) -> tuple[bool, float]:
            res = ctx.predict_robust(s, cand, steps=steps, certify=True)
            return res.admissible, float(res.min_margins.min())

        key = self._callback.arm(check, len(v))
        v_new = np.array(v, dtype=float)
        try:
            outcome = self.algorithms().trajectory(self._callback.fn, key, v_new.ctypes.data,
                                                   np.ascontiguousarray(target, dtype=float).ctypes.data,
                                                   nav.ctypes.data, float(period), float(kappa), io.ctypes.data)
        except BaseException:
            self._callback.done(key, 0, "coop_trajectory_cb")
            raise
        self._callback.done(key, outcome, "coop_trajectory_cb")
        return bool(outcome), v_new, float(io[0]), float(io[1])

    def checks_are_nominal_compiled(self) -> bool:
        """Whether :meth:`GovernorContext.admissible` is the compiled nominal rollout's check: the library
        is loaded, no ensemble, no sampled prediction, and neither ``admissible`` nor ``predict_robust``
        replaced (instance, subclass or patch)."""
        ctx = self._ctx
        cls = type(ctx)
        return (ctx.rollout._native.compiled and ctx.ensemble is None and ctx.sampled is None
                and "admissible" not in ctx.__dict__ and "predict_robust" not in ctx.__dict__
                and cls.admissible is _LIBRARY_CHECKS[0] and cls.predict_robust is _LIBRARY_CHECKS[1])

    @property
    def lyapunov_update(self) -> Any:
        """The compiled Lyapunov ERG update (``coop_lyapunov_update`` of ``native/erg.c``, a ctypes
        function; see :class:`governors.erg.LyapunovERG`)."""
        return self.algorithms().lyapunov


class _Callback:
    """A :data:`coopctl.native.CHECK_FN` built once per context, calling the check armed for each C update.

    :meth:`arm` pushes ``check(candidate) -> (admissible, smallest margin)`` (the candidate an array
    (nref,)) and returns the key that the C update passes back to every call; :meth:`done` pops it.  So
    a check that itself runs an update on the same context (a nested search) has its own entry.  An
    exception raised by a check is kept and raised by :meth:`done`; the verdict is written last, so a
    check that raises (or is interrupted before its handler runs, where ctypes swallows the
    exception) leaves the C side's preset -1, which aborts the update rather than reading as a verdict.
    """

    def __init__(self) -> None:
        self._armed: list[tuple[Any, int, list[BaseException]]] = []
        self.fn = CHECK_FN(self._call)

    def arm(self, check: Any, nref: int) -> int:
        self._armed.append((check, nref, []))
        return len(self._armed)

    def _call(self, key: int, cand: Any, min_margin: Any, verdict: Any) -> None:
        check, nref, errors = self._armed[key - 1]
        try:
            ok, g = check(np.array(cand[:nref]))
            min_margin[0] = g
            verdict[0] = 1 if ok else 0
        except BaseException as e:  # noqa: BLE001 -- re-raised by done(), KeyboardInterrupt included
            errors.append(e)

    def done(self, key: int, outcome: int, name: str) -> None:
        _, _, errors = self._armed.pop()
        if len(self._armed) != key - 1:
            raise RuntimeError(f"{name}: callback {key} finished out of order")
        if errors:
            raise errors[0]
        if outcome < 0:
            raise RuntimeError(f"{name}: outcome {outcome} (a check aborted the update: interrupted, or "
                               "failed where its exception could not be kept)")


class _GovernorMeta(abc.ABCMeta):
    """Lets a governor written against the older interface (overriding :meth:`Governor.update`
    itself, not :meth:`Governor._update`) stay concrete."""

    def __new__(mcls, name: str, bases: tuple[type, ...], ns: dict[str, Any], **kw: Any) -> type:
        cls = super().__new__(mcls, name, bases, ns, **kw)
        base = next((b for b in cls.__mro__ if b.__dict__.get("_template_root")), None)
        if base is not None and cls is not base and cls.update is not base.update:
            cls.__abstractmethods__ = frozenset(cls.__abstractmethods__ - {"_update"})
        return cls


_LIBRARY_CHECKS = (GovernorContext.admissible, GovernorContext.predict_robust)
"""The context's own checks, as defined here: a compiled search that replaces them is used only while
they are in place."""


class Governor(ABC, metaclass=_GovernorMeta):
    """Base class of every governor (a template method).

    Subclasses set :attr:`name` and :attr:`Options` (a frozen dataclass of
    their ``[governor.<name>]`` keys, validated when the experiment file is
    parsed) and implement :meth:`_update`; a governor that keeps state besides
    the applied reference :attr:`v` initializes it in :meth:`_reset`.

    The base class does what every governor shares:

    - :meth:`reset`: v0 = (x(0), alpha(0)), the start admissibility check
      (:class:`GovernorError`, one message) and :attr:`v`;
    - :meth:`update`: the projection of the desired reference on the (robust)
      steady-state admissible set, :attr:`projection_inset` inside it, and the
      ``projected_reference`` event; :meth:`_update` gets the projection;
    - :meth:`timed_update`: the update's wall time;
    - :attr:`period`: when the simulator calls :meth:`update` (``None``: never,
      a pass-through).

    A class that overrides :meth:`reset` and :meth:`update` themselves (older
    plug-ins, :class:`governors.none.NoGovernor`, the exported C governor)
    bypasses the template and does all of that itself.
    """

    _template_root: ClassVar[bool] = True
    name: ClassVar[str] = ""
    Options: ClassVar[type] = NoOptions
    variants: ClassVar[tuple[dict[str, Any], ...]] = ({},)
    """Option sets under which the shared governor test suite runs this governor."""
    prediction_steps: int | None = None
    """Steps of the start check's prediction (``None``: the governor horizon)."""
    uses_horizon: ClassVar[bool] = True
    """The governor's verdicts come from predictions over ``governor.horizon`` (``coopctl analyze`` judges that
    horizon); ``False`` for one whose set covers all time (O-infinity)."""
    linear_only: ClassVar[bool] = False
    """The governor needs a linear plant (its closed loop and margins affine in the state and the reference,
    :func:`coopctl.affine.nonaffine_parts`): another plant is refused in one line when the file is parsed."""

    def __init__(self, context: GovernorContext, options: Any) -> None:
        self.context = context
        self.options = options
        self.v = np.full(2, np.nan)
        """The applied reference (x_a [m], alpha_a [rad]); set by :meth:`reset`."""
        self._projection: tuple[tuple[float, float], np.ndarray, bool] | None = None

    @classmethod
    def check_options(cls, options: Any, governor: Any, robust: bool) -> None:
        """Check options against the rest of the experiment, when the file is parsed.

        Parameters
        ----------
        options
            This governor's validated :attr:`Options` (defaults when the file has no table).
        governor
            The ``[governor]`` section (:class:`coopctl.config.GovernorConfig`: ``period``,
            ``horizon``, ``prediction_step``, ...).
        robust
            True when the experiment has an enabled ``[uncertainty]`` section.

        Raises
        ------
        coopctl.spec.ConfigError
            Naming the key and its allowed range.  The default checks nothing.
        """

    @property
    def period(self) -> float | None:
        """The governor period [s]: the simulator calls :meth:`update` every period; ``None``: never."""
        return self.context.period

    @property
    def projection_inset(self) -> float:
        """How far inside the steady-state admissible bounds the desired reference is projected [rad]."""
        return 0.0

    def follow_commands(self, commands: DelayLine) -> None:
        """The actuator FIFO of the sampled controller: the commands the plant's actuators hold.

        The simulator hands it over once, before :meth:`reset`, when the controller is sampled
        (``disturbances.controller_sample_time > 0``); the plant pushes through it as the run
        goes on, and it is read in place.  A context that predicts the sampled controller
        (``governor.predict_sampled``) starts each prediction from its contents; until it is
        given, predictions are continuous.
        """
        self.context.delay_line = commands

    # the template ------------------------------------------------------------
    def reset(self, t0: float, s0: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Start a run from v0 = (x(0), alpha(0)); return it, shape (2,).

        The start check accepts v0 when holding it from ``s0`` is admissible by the terminal
        condition (the prediction enters the certified set of v0; every scenario, if robust), or,
        where v0 has no certified set (the paper's start: the rod upright at rest, its equilibrium
        on the thrust's lower bound, u1 = 0), when ``s0`` is at rest at an equilibrium of v0 in
        every prediction loop with every margin kept over the horizon: the state then does not
        move while v0 is held, so holding v0 is safe for all time (exactly, for a plant that is
        one of the prediction loops and starts exactly there).

        Raises
        ------
        GovernorError
            If neither holds.
        """
        s0 = np.asarray(s0, dtype=float)
        ctx = self.context
        v0 = ctx.plant.reference_of(s0)  # the reference that holds the start where it is
        res = ctx.predict_robust(s0, v0, steps=self.prediction_steps, certify=True)
        if not res.admissible and ctx.terminal:
            plain = ctx.predict_robust(s0, v0, steps=self.prediction_steps)
            if plain.admissible and ctx.at_rest(s0, v0):
                res = plain
        if not res.admissible:
            plant = ctx.plant
            lo, hi = plant.reference_interval(ctx.constraints)
            refs = plant.references
            unit = next(q.unit for q in refs if q.name == plant.projected_reference)
            raise GovernorError(
                f"the initial state is not admissible for v0 = ({', '.join(f'{q.name}(0)' for q in refs)}) = "
                f"({', '.join(f'{x:.4g} {q.unit}' for x, q in zip(v0, refs, strict=True))}): the prediction from "
                "it violates a constraint or never enters a certified set of v0, and the state given is not at "
                "rest there (measurement noise on a velocity makes a start at rest look moving; tightened "
                f"{plant.projected_reference} interval [{lo:.4g}, {hi:.4g}] {unit}); start from an admissible "
                "equilibrium, or set governor.terminal_condition = false"
            )
        self.v = v0
        self._reset(t0, s0, r, res)
        return self.v.copy()

    def _reset(self, t0: float, s0: np.ndarray, r: np.ndarray, start: EnsembleResult | RolloutResult) -> None:
        """Initialize the governor's own state; :attr:`v` is v0, ``start`` the start check's prediction."""

    def run_metrics(self) -> dict[str, Any]:
        """The governor's own numbers of a run (JSON-able), merged into ``metrics.json`` after a run; none by
        default."""
        return {}

    def update(self, t: float, s: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, UpdateInfo]:
        """New applied reference (shape (2,)) from time t [s], state s (7,) and desired r (2,)."""
        target, projected = self._project(r)
        info = self._update(t, s, target)
        if projected:
            info.events = (Event.PROJECTED_REFERENCE, *info.events)
        return self.v.copy(), info

    @abstractmethod
    def _update(self, t: float, s: np.ndarray, target: np.ndarray) -> UpdateInfo:
        """Move :attr:`v` towards ``target`` (the projected desired reference, shape (2,)) from state s.

        ``target`` is the governor's own copy; return what the update did.
        """

    def target(self, r: np.ndarray) -> np.ndarray:
        """Where the governor leads the applied reference for the desired ``r``, shape (2,).

        The projection of ``r`` on the (robust) steady-state admissible set,
        :attr:`projection_inset` inside it.
        """
        return self._project(r)[0]

    def _project(self, r: np.ndarray) -> tuple[np.ndarray, bool]:
        """(the projection of ``r``, whether it moved r); cached, since the desired reference rarely changes."""
        key = tuple(np.asarray(r, dtype=float).tolist())  # (any number of references: the plant's)
        if self._projection is None or self._projection[0] != key:
            target = self.context.project(r, inset=self.projection_inset)
            self._projection = (key, target, any(float(a) != b for a, b in zip(target, key, strict=True)))
        return self._projection[1].copy(), self._projection[2]

    def timed_update(self, t: float, s: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, UpdateInfo]:
        """:meth:`update`, with its wall time recorded in the info."""
        t0 = time.perf_counter()
        v, info = self.update(t, s, r)
        info.time_s = time.perf_counter() - t0
        return np.asarray(v, dtype=float), info
