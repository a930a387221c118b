"""Closed-loop simulation: plant, pre-stabilizing controller and governor.

The applied reference is piecewise constant: a governor changes it at its
period; without one it is the desired reference.  The plant runs on the
compiled stiff-aware rollout (:mod:`coopctl.rollout`), whose steps are the
fine grid on which constraints and metrics are evaluated.  What the simulator
knows of the plant comes from the run's plant definition (``exp.plant.definition``,
:class:`coopctl.plants.Plant`): its state names, its command margins, its constraint
set and its steady-state admissible set.  (The rod's tight-tolerance reference
solution, for accuracy checks, is :func:`coopctl.plants.rod.reference.reference_solution`.)
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from governors import GovernorContext, options_for, resolve_kind

from .config import Experiment
from .kernel import run_kernel, sampled_functions, signal_function
from .params import ClosedLoopParams
from .rollout import DelayLine, MarginsAt, Rollout, margins_batch
from .spec import ConfigError
from .uncertainty import scenario_models

__all__ = ["Trajectory", "Update", "simulate", "build_governor", "signals_at"]


class Update(NamedTuple):
    """One governor update of a run (a named tuple: ``u.rollouts`` or, as before, ``u[2]``).

    ``status`` and ``events`` are :class:`governors.Status` / :class:`governors.Event`
    (str-valued enums, so they compare with and print as their strings).
    """

    t: float
    """Time of the update [s]."""
    time_s: float
    """Wall time of the update [s]."""
    rollouts: int
    """Nonlinear rollouts it ran."""
    status: str
    """What it did (:class:`governors.Status`)."""
    events: tuple[str, ...]
    """Its events (:class:`governors.Event`)."""
    detail: str = ""
    """Specifics of the status (e.g. the QP solver's status of an MPC hold)."""


@dataclasses.dataclass
class Trajectory:
    """A simulated run on the fine grid.

    Attributes
    ----------
    t
        Times [s], shape (N+1,).
    states
        States, shape (N+1, n) (in the order of the plant's ``states``).
    applied
        Applied reference (x_a, alpha_a), shape (N+1, 2).
    margins
        Constraint margins, shape (N+1, 8), in
        :data:`coopctl.plants.rod.constraints.CONSTRAINT_NAMES` order.
    desired
        Desired reference (x_d, alpha_d), shape (2,).
    switch_margins
        Margins at the start of each reference period with the new reference
        applied (signals such as f_t jump there), shape (n_periods, 8).
    updates
        One :class:`Update` per governor update (t, wall time [s], rollouts, status, events, detail).
    """

    t: np.ndarray
    states: np.ndarray
    applied: np.ndarray
    margins: np.ndarray
    desired: np.ndarray
    updates: list[Update]
    switch_margins: np.ndarray
    wall_s: float
    experiment: Experiment
    target: np.ndarray | None = None
    """The governor's projection of the desired reference (robust with ``[uncertainty]``), shape (2,)."""
    scenario_steps: int = 0
    """Integrator steps the governor's ensemble ran (summed over scenarios and updates)."""
    params: ClosedLoopParams | None = None
    """The run's closed-loop parameters (built once by :func:`simulate`); :attr:`loop` builds them if absent."""
    governor_metrics: dict = dataclasses.field(default_factory=dict)
    """The governor's own numbers of the run (:meth:`governors.base.Governor.run_metrics`)."""

    @property
    def loop(self) -> ClosedLoopParams:
        """The run's :class:`coopctl.params.ClosedLoopParams` (those of :func:`simulate`, else built once here)."""
        if self.params is None:
            self.params = ClosedLoopParams.from_experiment(self.experiment)
        return self.params


class MeasurementNoise:
    """Seeded measurement noise on the measured states (``[disturbances]``).

    Gaussian with ``noise_std`` on ``noise_states``, and uniform within
    ``+-noise_bound`` on the states of that table (a state has one or the
    other).  The uniform draws come from a stream of their own, so adding a
    bound on one state leaves the Gaussian draws of the others unchanged.
    """

    def __init__(self, exp: Experiment, stream: int = 0) -> None:
        d = exp.disturbances
        names = exp.plant.definition.state_names()
        self.std = np.zeros(len(names))
        for name, sd in zip(d.noise_states, d.noise_std, strict=True):
            self.std[names.index(name)] = sd
        self.bound = np.zeros(len(names))
        for name, b in d.noise_bound.items():
            self.bound[names.index(name)] = b
        # independent streams for the governor's and the controller's readings
        self.rng = np.random.default_rng([d.noise_seed, stream])
        self.rng_uniform = np.random.default_rng([d.noise_seed, stream, 1])
        self.gaussian = bool(np.any(self.std > 0))
        self.uniform = bool(np.any(self.bound > 0))
        self.on = self.gaussian or self.uniform

    def draw(self, n: int) -> np.ndarray:
        """``n`` noise vectors, shape (n, n_states)."""
        k = len(self.std)
        out = self.std * self.rng.standard_normal((n, k)) if self.gaussian else np.zeros((n, k))
        if self.uniform:
            out += self.bound * self.rng_uniform.uniform(-1.0, 1.0, (n, k))
        return out

    def measure(self, s: np.ndarray) -> np.ndarray:
        """The measured state: ``s`` plus a fresh noise draw, shape (n_states,)."""
        if not self.on:
            return s.copy()
        k = len(self.std)
        out = s + self.std * self.rng.standard_normal(k) if self.gaussian else s.copy()
        if self.uniform:
            out += self.bound * self.rng_uniform.uniform(-1.0, 1.0, k)
        return out


def build_context(exp: Experiment, params: ClosedLoopParams | None = None):
    """The governor's :class:`governors.GovernorContext` for an experiment (built once per run).

    The constraint set is resolved for the governor's prediction model and
    tightened by ``governor.prediction_margin``.  Its steady-state interval of
    applied inclinations is computed under the controller's model; with
    ``[uncertainty]`` it is the intersection over the nominal model and every
    scenario (each with its own constraint set), inset by ``uncertainty.inset``,
    else inset by ``governor.projection_inset``.

    Parameters
    ----------
    exp
        The experiment.
    params
        The run's closed-loop parameters (:meth:`ClosedLoopParams.from_experiment`); built here if
        not given.  The context's loop derives from its prediction loop: same controller vector,
        only the tightened constraint vector is new.

    Raises
    ------
    ConfigError
        If the (robust) steady-state admissible set is empty.
    """
    if params is None:
        params = ClosedLoopParams.from_experiment(exp)
    plant = exp.plant.definition
    nominal = params.predicted
    pred = nominal.model
    gov = exp.governor
    delta = gov.prediction_margin
    cset = nominal.constraints.tightened(delta)
    estimate = nominal.estimate
    scenarios: tuple = ()
    unc = exp.robust

    def steady(loops) -> tuple[float, float]:
        iv = plant.steady_references(np.array([p.pm for p in loops]), np.array([p.pk for p in loops]),
                                     exp.controller, estimate, pc=nominal.pc)
        return float(iv[:, 0].max()), float(iv[:, 1].min())

    if unc is not None:
        scenarios = tuple(nominal.with_model(m, plant.constraint_set(exp.constraints, m).tightened(delta))
                          for m in scenario_models(unc, pred))
        inset = unc.inset
        if unc.noise:
            # sample the transients where the governor works: the robust set before the noise
            lo0, hi0 = steady([nominal.with_constraints(cset), *scenarios])
            dn = plant.noise_tightening(pred, exp.controller, estimate, cset, (lo0, hi0), dict(unc.noise),
                                        gov.prediction_step, int(round(gov.horizon / gov.prediction_step)),
                                        noisy_controller=exp.disturbances.sampled,
                                        scenarios=[(p.model, p.constraints) for p in scenarios])
            cset = plant.tighten(cset, dn)
            scenarios = tuple(p.with_constraints(plant.tighten(p.constraints, dn)) for p in scenarios)
    else:
        inset = gov.projection_inset
    # a set may carry its steady interval (the rod's does); else it is computed from the plant's steady set
    carried = plant.reference_interval(cset)
    if scenarios or estimate != pred or unc is not None or carried is None:
        lo, hi = steady([nominal.with_constraints(cset), *scenarios])
    else:
        lo, hi = carried
    if not lo + inset <= hi - inset:
        what = "robust " if scenarios else ""
        ref = next(q for q in plant.references if q.name == plant.projected_reference)
        raise ConfigError(f"the {what}steady-state admissible set of applied {ref.name} is empty "
                          f"([{lo:.4g}, {hi:.4g}] {ref.unit} before the inset of {inset:g} {ref.unit}): narrow "
                          "[uncertainty.model] or lower uncertainty.inset / governor.projection_inset")
    # the steady interval does not enter the constraint vector: the vector of the tightened set is reused
    cset = plant.with_reference_interval(cset, (lo + inset, hi - inset))
    cset = plant.with_reference_inset(cset, inset)  # a polytope of several references (identity for an interval)
    ctx = GovernorContext(nominal.with_constraints(cset), period=gov.period, horizon=gov.horizon,
                          prediction_step=gov.prediction_step, scenarios=scenarios,
                          early_termination=gov.early_termination, terminal=gov.terminal_condition,
                          plant=plant)
    if gov.kind != "none" and gov.terminal_condition and exp.controller.integral_action:
        # never silent: the terminal condition was asked for and cannot apply
        warnings.warn(f"the governor's verdict is the finite horizon's (governor.horizon = {gov.horizon:g} s), not "
                      "the terminal condition: integral action (controller.k_i > 0: the certified set leaves the "
                      "integral state out); set governor.terminal_condition = false to say so",
                      UserWarning, stacklevel=2)
    if ctx.terminal and gov.kind != "none" and not ctx.rollout._native.compiled:
        raise ConfigError("governor.terminal_condition = true needs the compiled library (no C compiler, or "
                          "COOPCTL_BACKEND=casadi): CasADi's VM fallback has the finite-horizon verdict only; "
                          "install a C compiler, or set governor.terminal_condition = false for that verdict")
    if gov.predict_sampled:
        dist = exp.disturbances
        ctx.use_sampled_prediction(dist.controller_sample_time,
                                   int(round(dist.actuator_delay / dist.controller_sample_time)),
                                   gov.sampled_horizon)
    return ctx


def build_governor(exp: Experiment, params: ClosedLoopParams | None = None):
    """Instantiate the experiment's governor with its context (built once), from the run's ``params`` if given."""
    cls = resolve_kind(exp.governor.kind, exp.governor.plugin_path)
    return cls(build_context(exp, params), options_for(cls, dict(exp.governor.options)))


def governor_chunk(governor, exp: Experiment, h: float, n_total: int) -> int:
    """Fine steps between two calls of the governor: its period (asked of it) over the fine step ``h``.

    A governor without a period (the pass-through) is never called: one chunk of ``n_total``.

    Raises
    ------
    ConfigError
        If the governor's period differs from the experiment's ``governor.period`` (a governor built
        for another experiment would run out of step with the predictions it was built for), or is
        not a whole multiple of the fine step.
    """
    period = governor.period
    if period is None:
        return n_total
    expected = exp.governor.period
    if not math.isclose(period, expected, rel_tol=1e-12, abs_tol=0.0):
        raise ConfigError(f"the governor's period ({period!r} s) does not match the simulation's schedule "
                          f"governor.period = {expected!r} s: build the governor from this experiment "
                          "(simulation.build_governor) or set governor.period to its period")
    ratio = period / h
    if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio) or round(ratio) < 1:
        raise ConfigError(f"the governor's period ({period!r} s) is not a whole multiple of the plant step "
                          f"({h!r} s: simulation.step, or the sampled controller's)")
    return int(round(ratio))


def signals_at(states: np.ndarray, applied: np.ndarray, exp: Experiment | ClosedLoopParams) -> np.ndarray:
    """Controller signals at given states, shape (n, 6) in :data:`coopctl.kernel.SIGNAL_NAMES` order.

    Parameters
    ----------
    states
        States, shape (n, 7).
    applied
        Applied references, shape (n, 2).
    exp
        The run's :class:`ClosedLoopParams` (``Trajectory.loop``), or an experiment (its
        parameters are then assembled here).
    """
    params = exp if isinstance(exp, ClosedLoopParams) else ClosedLoopParams.from_experiment(exp)
    f = signal_function().map(states.shape[0])
    out = f(states.T, applied.T, params.pm, params.pc)
    return np.asarray(out).T


def simulate(exp: Experiment, governor=None, progress: Callable[[float], None] | None = None) -> Trajectory:
    """Simulate an experiment.

    Parameters
    ----------
    exp
        The experiment.
    governor
        A governor instance; default: built from ``exp.governor``.
    progress
        Called with the fraction done after each governor period.

    Returns
    -------
    Trajectory
        States, applied references and margins on the fine grid
        (``exp.simulation.step``).
    """
    wall0 = time.perf_counter()
    sim = exp.simulation
    h = exp.fine_step
    n_total = int(round(sim.duration / h))
    # the run's parameters, assembled once: the plant, the governor's context and the metrics share them
    params = ClosedLoopParams.from_experiment(exp)
    pm, pc, pk = params.pm, params.pc, params.pk
    # the plant's compiled kernel: the rod's, or the general one generated for this plant and its steps
    kernel = run_kernel(exp.plant.definition, params)
    plant = Rollout(pm, pc, pk, h, kernel=kernel)
    noise = MeasurementNoise(exp)
    s = exp.initial.vector()
    r = exp.reference.vector()
    if governor is None:
        governor = build_governor(exp, params)
    ctx = getattr(governor, "context", None)
    chunk = governor_chunk(governor, exp, h, n_total)  # before reset: a mismatch costs nothing
    dist = exp.disturbances
    y0 = noise.measure(s)
    if dist.sampled:
        n_sub = int(round(dist.controller_sample_time / h))
        ctrl, _ = sampled_functions()
        d_samples = int(round(dist.actuator_delay / dist.controller_sample_time))
        # before the start the controller held (x(0), alpha(0)), the v0 of every governor
        v_pre = exp.plant.definition.reference_of(y0)
        delay = DelayLine(d_samples, np.asarray(ctrl(s, v_pre, pm, pc)).ravel())
        ctrl_noise = MeasurementNoise(exp, stream=1)
        if ctx is not None:
            governor.follow_commands(delay)  # the controller's own command history: the governor may predict it
    v = governor.reset(0.0, y0, r)
    if dist.sampled:
        if not np.array_equal(v, v_pre):  # a pass-through governor starts at r
            v_pre = v
            delay.restart(np.asarray(ctrl(s, v, pm, pc)).ravel())  # in place: the governor holds this FIFO
        # the command margins of what the FIFO holds at the start (applied during the first samples)
        g_pre = margins_batch(s[None, :], v_pre, pm, pc, pk, kernel)[0]
        rows = command_rows(exp)
        cmd_tail = np.repeat(g_pre[None, rows], d_samples, axis=0)
    # the compiled margins (one C call): the VM's call costs about 150 us, once per period
    margins_at = MarginsAt(pm, pc, pk, kernel)

    S = [s[None, :]]
    V = [v[None, :]]
    G = [margins_at(s, v).reshape(1, -1)]
    updates = []
    switch = []
    k = 0
    while k < n_total:
        if k > 0:
            v, info = governor.timed_update(k * h, noise.measure(s), r)
            updates.append(Update(k * h, info.time_s, info.rollouts, info.status, info.events,
                                  getattr(info, "detail", "")))
        n = min(chunk, n_total - k)
        if dist.sampled:
            samples = n // n_sub
            reading_noise = ctrl_noise.draw(samples) if ctrl_noise.on else None
            res = plant.run_sampled(s, v, samples, n_sub, delay, reading_noise)
            n = samples * n_sub
            cmd_tail = _command_margins(res, s, v, n_sub, reading_noise, pm, pc, pk, cmd_tail, rows, kernel)
        else:
            res = plant.run(s, v, n, record=True)
        switch.append(margins_at(s, v))
        S.append(res.states)
        G.append(res.margins)
        V.append(np.repeat(v[None, :], n, axis=0))
        s = res.s_end
        k += n
        if progress is not None:
            progress(k / n_total)
    # the governor's own target (the ERG keeps v inside its repulsion zone)
    target = (np.asarray(governor.target(r), float) if ctx is not None and governor.period is not None
              else None)
    return Trajectory(t=np.arange(n_total + 1) * h, states=np.vstack(S), applied=np.vstack(V),
                      margins=np.vstack(G), desired=r, updates=updates, switch_margins=np.array(switch),
                      wall_s=time.perf_counter() - wall0, experiment=exp, target=target,
                      scenario_steps=getattr(ctx, "scenario_steps", 0), params=params,
                      governor_metrics=dict(getattr(governor, "run_metrics", dict)()))


def command_rows(exp: Experiment) -> list[int]:
    """Rows of the plant's command margins (its ``command_margins``) in its margin vector."""
    plant = exp.plant.definition
    return [plant.constraint_names.index(n) for n in plant.command_margins]


def _command_margins(res, s0: np.ndarray, v: np.ndarray, n_sub: int, reading_noise: np.ndarray | None,
                     pm: np.ndarray, pc: np.ndarray, pk: np.ndarray, tail: np.ndarray,
                     rows: list[int], kernel=None) -> np.ndarray:
    """Judge the command margins of a sampled run on the controller's actual commands.

    A sampled controller computes f_t and its requests from its reading (the
    true state at the sample plus the measurement noise); with d samples of
    delay the command applied during sample k is the one computed at k - d.
    The rollout's margins are of the true state; each command row becomes the
    smaller of the two, the command's held over the sample it is applied in
    (``res.margins`` in place).  ``tail``, shape (d, 4), holds the margins of
    the commands computed but not yet applied (carried across calls); the new
    tail is returned.  ``rows``: the command margins' rows (:func:`command_rows`).
    """
    n_samples = res.states.shape[0] // n_sub
    at_sample = np.vstack([s0[None, :], res.states[n_sub - 1:-1:n_sub]])[:n_samples]
    reading = at_sample if reading_noise is None else at_sample + reading_noise
    g = margins_batch(reading, v, pm, pc, pk, kernel)[:, rows]
    queue = np.vstack([tail, g])
    applied, tail = queue[:n_samples], queue[n_samples:]
    held = np.repeat(applied, n_sub, axis=0)
    res.margins[:, rows] = np.minimum(res.margins[:, rows], held)
    return tail
