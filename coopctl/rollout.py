"""Rollouts of the closed loop: the Python API over the native layer.

:class:`Rollout` integrates one plant from one state with a held reference
(:mod:`coopctl.kernel`'s step, whole rollouts in one C call), optionally
sampled with an actuator FIFO (:class:`DelayLine`); :class:`EnsembleRollout`
and :class:`SampledEnsemble` run many scenario plants in one call (the
robust governors); :class:`Linearizer` gives the compiled Jacobians;
:func:`margins_batch` and :func:`rest_batch` evaluate many points at once.
Every class holds one backend, chosen once (:func:`coopctl.native.kernels`): the compiled
library, or without one CasADi's virtual machine running the same CasADi functions behind the
same entry points (:class:`coopctl.native.vm.VMKernels`); none branches on which.
"""

from __future__ import annotations

import ctypes
import os
from dataclasses import dataclass

import numpy as np

from .kernel import N_CONSTRAINTS, PlantKernel
from .native import kernels

__all__ = ["NOT_ENTERED", "Rollout", "RolloutResult", "EnsembleRollout", "EnsembleResult", "SampledEnsemble",
           "Linearizer", "DelayLine", "MarginsAt", "ReferenceRhs", "ensemble_threads", "margins_batch", "rest_batch"]


def margins_batch(S: np.ndarray, v: np.ndarray, pm: np.ndarray, pc: np.ndarray, pk: np.ndarray,
                  kernel: PlantKernel | None = None) -> np.ndarray:
    """Constraint margins at the states ``S`` (n, n_state) with the reference ``v`` held, shape (n, n_margins).

    One backend call for all states; ``kernel`` the plant's (:func:`coopctl.kernel.run_kernel`), default
    the rod's (7 states, 8 margins).
    """
    S = np.ascontiguousarray(S, dtype=float)
    n = S.shape[0]
    native = kernels(kernel)
    if S.ndim != 2 or S.shape[1] != native.kernel.n_state:
        raise ValueError(f"margins_batch: S has shape {S.shape}, expected (n, {native.kernel.n_state})")
    G = np.empty((n, native.kernel.n_constraints))
    vv, pmv, pcv, pkv = (np.ascontiguousarray(a, dtype=float) for a in (v, pm, pc, pk))
    native.margins(n, _ptr(S), _ptr(vv), _ptr(pmv), _ptr(pcv), _ptr(pkv), _ptr(G))
    return G


class MarginsAt:
    """The constraint margins at one state for fixed parameter vectors, compiled (a callable).

    :func:`margins_batch` for one state without its per-call conversions (the simulator asks
    once per governor period).

    Parameters
    ----------
    pm, pc, pk
        Plant (15,), controller (14,) and constraint (13,) parameter vectors (the rod's sizes).
    kernel
        The plant's kernel (:func:`coopctl.kernel.run_kernel`); default the rod's.
    """

    def __init__(self, pm: np.ndarray, pc: np.ndarray, pk: np.ndarray, kernel: PlantKernel | None = None) -> None:
        self.pm, self.pc, self.pk = (np.ascontiguousarray(a, dtype=float) for a in (pm, pc, pk))
        self._native = kernels(kernel)
        k = self._native.kernel
        _check_vectors("MarginsAt", k, pm=self.pm, pc=self.pc, pk=self.pk)
        self._s, self._v, self._g = np.empty(k.n_state), np.empty(k.n_ref), np.empty(k.n_constraints)
        self._addr = tuple(_ptr(a) for a in (self._s, self._v, self.pm, self.pc, self.pk, self._g))

    def __call__(self, s: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The margins at state ``s`` (7,) with reference ``v`` (2,) held, shape (8,)."""
        self._s[:] = s
        self._v[:] = v
        self._native.margins(1, *self._addr)
        return self._g.copy()


class ReferenceRhs:
    """The closed loop with ground contact and its Jacobian at (s, v), compiled, for fixed parameters.

    :func:`coopctl.kernel.reference_rhs_function` in the native library (its CasADi-VM call
    without a compiler); the reference integrator calls it thousands of times a run.

    Parameters
    ----------
    v
        The held reference, shape (2,) [m, rad].
    pm, pc
        Plant (15,) and controller (14,) parameter vectors.
    """

    def __init__(self, v: np.ndarray, pm: np.ndarray, pc: np.ndarray, kernel: PlantKernel | None = None) -> None:
        self.v, self.pm, self.pc = (np.ascontiguousarray(a, dtype=float).ravel() for a in (v, pm, pc))
        self._native = kernels(kernel)
        k = self._native.kernel
        for name, a, n in (("v", self.v, k.n_ref), ("pm", self.pm, k.n_pm), ("pc", self.pc, k.n_pc)):
            if a.size != n:  # the C layer reads exactly n values through a raw pointer
                raise ValueError(f"ReferenceRhs: {name} has {a.size} values, expected {n}")
        self._s = np.empty(k.n_state)
        self._f, self._J = np.empty(k.n_state), np.empty((k.n_state, k.n_state), order="F")
        self._addr = tuple(_ptr(a) for a in (self._s, self.v, self.pm, self.pc, self._f, self._J))

    def __call__(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(s_dot, J)`` at state ``s`` (7,): copies, shapes (7,) [SI rates] and (7, 7)."""
        self._s[:] = s
        if self._native.rhs(*self._addr) != 0:
            raise RuntimeError("the compiled closed-loop right-hand side failed")
        return self._f.copy(), self._J.copy()


def rest_batch(alphas: np.ndarray, Z: np.ndarray, V: np.ndarray, PM: np.ndarray, pc: np.ndarray,
               PK: np.ndarray) -> tuple[np.ndarray, ...]:
    """:func:`coopctl.kernel.rest_batch_function` at n points, compiled (CasADi's VM without a compiler).

    Parameters
    ----------
    alphas, Z
        Rest inclinations [rad] and integral states, shape (n,).
    V
        Applied references, shape (2, n).
    PM, PK
        Plant and constraint vectors per point, shapes (n, 15) and (n, 13).
    pc
        Controller vector, shape (14,).

    Returns
    -------
    acc, dacc, dz, ratio, G
        alpha_dd [rad/s^2], its derivatives by v_alpha and z, the thrust ratio (each (n,)) and the
        margins, shape (n, 8).
    """
    n = alphas.size
    native = kernels()
    a = np.ascontiguousarray(alphas, dtype=float)
    z = np.ascontiguousarray(Z, dtype=float)
    v = np.ascontiguousarray(np.asarray(V, dtype=float).T)
    pm = np.ascontiguousarray(PM, dtype=float)
    pk = np.ascontiguousarray(PK, dtype=float)
    pcv = np.ascontiguousarray(pc, dtype=float)
    acc, dacc, dz, ratio = (np.empty(n) for _ in range(4))
    G = np.empty((n, N_CONSTRAINTS))
    native.rest(n, _ptr(a), _ptr(z), _ptr(v), _ptr(pm), _ptr(pcv), _ptr(pk), _ptr(acc), _ptr(dacc), _ptr(dz),
                _ptr(ratio), _ptr(G))
    return acc, dacc, dz, ratio, G




NOT_ENTERED = -1e-300
"""What every ``min_margins`` entry is at most when a rollout with the terminal condition never
entered its certified set (``COOP_NOT_ENTERED`` of ``native/rollout.c``): below 0, so inadmissible."""


@dataclass
class RolloutResult:
    """Result of one rollout.

    Attributes
    ----------
    steps
        Steps taken (fewer than asked when stopped at a violation).
    s_end
        Last state, shape (7,).
    min_margins
        Running minimum of each margin over the start and every step, shape (8,).
    states, margins
        Per-step states (steps, 7) and margins (steps, 8) when recorded.
    """

    steps: int
    s_end: np.ndarray
    min_margins: np.ndarray
    states: np.ndarray | None = None
    margins: np.ndarray | None = None

    @property
    def admissible(self) -> bool:
        """True when no margin went negative."""
        return bool((self.min_margins >= 0.0).all())  # the method: numpy's np.all wrapper costs ~1 us


class DelayLine:
    """FIFO of actuator commands for a delay of ``samples`` controller samples.

    Parameters
    ----------
    samples
        The delay in samples (0: the command is applied at once).
    initial
        The command assumed before the start, shape (4,) (u1, u2, u3, integral rate).
    """

    def __init__(self, samples: int, initial: np.ndarray) -> None:
        self.samples = int(samples)
        self.buffer = np.ascontiguousarray(np.tile(np.asarray(initial, float), self.samples + 1))
        self.pos = 0

    def restart(self, initial: np.ndarray) -> None:
        """Hold ``initial`` in every place again, as a new line would: the same FIFO, its holders keep it."""
        self.buffer[:] = np.tile(np.asarray(initial, float), self.samples + 1)
        self.pos = 0

    def push(self, w: np.ndarray) -> np.ndarray:
        """Store the newest command; return the one applied now (the oldest)."""
        self.buffer[4 * self.pos: 4 * self.pos + 4] = w
        self.pos = (self.pos + 1) % (self.samples + 1)
        return self.buffer[4 * self.pos: 4 * self.pos + 4].copy()


def _check_vectors(who: str, kernel: PlantKernel, **vectors: np.ndarray) -> None:
    """Raise ``ValueError`` unless each of ``pm``, ``pc``, ``pk`` has the kernel's size (the C layer reads
    exactly that many values through a raw pointer)."""
    for name, a in vectors.items():
        n = getattr(kernel, f"n_{name}")
        if a.shape != (n,):
            raise ValueError(f"{who}: {name} has shape {a.shape}, expected ({n},) for plant {kernel.plant!r}")


def _ptr(a: np.ndarray) -> int:
    """The address of a contiguous array's data, as the native layer's ``c_void_p`` arguments take it."""
    return a.ctypes.data


class Rollout:
    """A compiled closed-loop rollout for fixed parameter vectors.

    Parameters
    ----------
    pm, pc, pk
        Plant (15,), controller (14,) and constraint (13,) parameter vectors.
    h
        Integrator step [s].
    kernel
        The plant's kernel (:func:`coopctl.kernel.run_kernel`); default the rod's.  Its sizes are
        :attr:`n_state`, :attr:`n_ref` and :attr:`n_margins`.
    """

    def __init__(self, pm: np.ndarray, pc: np.ndarray, pk: np.ndarray, h: float,
                 kernel: PlantKernel | None = None) -> None:
        self.pm = np.ascontiguousarray(pm, dtype=float)
        self.pc = np.ascontiguousarray(pc, dtype=float)
        self.pk = np.ascontiguousarray(pk, dtype=float)
        if not h > 0:
            raise ValueError(f"integrator step h = {h!r} s must be > 0")
        self.h = float(h)
        self._native = kernels(kernel)
        k = self._native.kernel
        if self.pm.shape != (k.n_pm,) or self.pc.shape != (k.n_pc,) or self.pk.shape != (k.n_pk,):
            raise ValueError("parameter vectors have the wrong shapes")
        self.n_state, self.n_ref, self.n_margins = k.n_state, k.n_ref, k.n_constraints
        self._gmin = np.empty(k.n_constraints)
        self._s_end = np.empty(k.n_state)
        # the inputs are copied into buffers whose addresses are taken once: a numpy array's
        # ``ctypes`` attribute costs about a microsecond, the rollout of a rejected candidate ~100
        self._s0 = np.empty(k.n_state)
        self._v = np.empty(k.n_ref)
        self._addr = tuple(_ptr(a) for a in (self._s0, self._v, self.pm, self.pc, self.pk))
        self._out = (_ptr(self._gmin), _ptr(self._s_end))
        self.last_steps = 0
        """Steps taken by the last :meth:`admissible` call."""
        self._target = np.empty(k.n_ref)
        self._c = np.zeros(1)
        self._rollouts = np.zeros(1, dtype=np.intc)
        self._target_addr, self._c_addr, self._rollouts_addr = (_ptr(a) for a in (self._target, self._c,
                                                                               self._rollouts))

    def run(self, s0: np.ndarray, v: np.ndarray, n_steps: int, record: bool = False,
            stop_on_violation: bool = False, certify: bool = False, run_on: bool = False) -> RolloutResult:
        """Integrate ``n_steps`` steps from ``s0`` with the applied reference ``v`` held.

        Parameters
        ----------
        s0
            Initial state, shape (7,).
        v
            Applied reference (x_a [m], alpha_a [rad]), shape (2,).
        n_steps
            Number of steps of length ``h``.
        record
            Return the per-step states and margins.
        stop_on_violation
            Stop after the first step with a negative margin.
        certify
            The terminal condition (compiled backend, no ``record``, loops without integral action):
            the rollout is admissible only if it enters the certified invariant set of ``v`` (the
            equilibrium's Lyapunov ellipsoid, see ``native/certificate.c``) within ``n_steps`` with every
            margin kept up to entry.  It stops at entry (``steps`` and ``min_margins`` then cover
            the steps run); one that never enters has every ``min_margins`` entry at most
            :data:`NOT_ENTERED` (< 0).
        run_on
            With ``certify``: run on to ``n_steps`` after entry, its margins checked too.
        """
        s0 = np.ascontiguousarray(s0, dtype=float)
        v = np.ascontiguousarray(v, dtype=float)
        if s0.shape != (self.n_state,) or v.shape != (self.n_ref,):
            raise ValueError(f"s0 must have shape ({self.n_state},) and v shape ({self.n_ref},), got {s0.shape}, "
                             f"{v.shape}")
        n_steps = int(n_steps)
        if certify and record:
            # the terminal condition exists without recording only (and in the compiled rollout only:
            # the VM's raises): never let a caller get the finite-horizon verdict where it asked for it
            raise ValueError("certify (the terminal condition) needs the compiled library and record=False")
        S = np.empty((n_steps, self.n_state)) if record else None
        G = np.empty((n_steps, self.n_margins)) if record else None
        self._s0[:] = s0
        self._v[:] = v
        k = self._native.fn(*self._addr, self.h, n_steps, _ptr(S) if record else None,
                            _ptr(G) if record else None, *self._out,
                            int(stop_on_violation) | (2 if certify else 0) | (16 if run_on else 0))
        if record:
            S, G = S[:k], G[:k]
        return RolloutResult(k, self._s_end.copy(), self._gmin.copy(), S, G)

    def admissible(self, s0: np.ndarray, v: np.ndarray, n_steps: int, certify: bool = False,
                   run_on: bool = False) -> bool:
        """``run(s0, v, n_steps, stop_on_violation=True, certify=certify).admissible``, without the result.

        The governors' hot path: a bisection update asks this of about six candidates, and building
        and copying a :class:`RolloutResult` costs several microseconds of a rejected candidate's ~30.
        The steps it took are left in :attr:`last_steps`.
        """
        if np.shape(s0) != (self.n_state,) or np.shape(v) != (self.n_ref,):
            res = self.run(s0, v, n_steps, stop_on_violation=True, certify=certify, run_on=run_on)
            self.last_steps = res.steps
            return res.admissible
        self._s0[:] = s0
        self._v[:] = v
        self.last_steps = self._native.fn(*self._addr, self.h, int(n_steps), None, None, *self._out,
                                          (3 | (16 if run_on else 0)) if certify else 1)
        return bool((self._gmin >= 0.0).all())

    def bisection_update(self, s0: np.ndarray, v: np.ndarray, target: np.ndarray, n_steps: int, certify: bool,
                         run_on: bool, warm_start: bool, grid: int, tolerance: float, min_step: float,
                         memory: np.ndarray) -> tuple[int, float, int, np.ndarray] | None:
        """The bisection RG's update over this rollout, in one compiled call (``coop_bisection``, ``library.c``).

        The search of ``native/search.c`` (``coop_bisection_update``, documented in
        :mod:`governors.bisection`) with every candidate checked as :meth:`admissible` checks it
        (``n_steps`` steps, stopped at a violation; with ``certify`` the terminal condition, ``run_on``
        past entry).

        Parameters
        ----------
        s0, v, target
            The state (7,), the applied reference (2,) and the projected desired reference (2,).
        memory
            The last update's ``(last_small, last_partial, last_hold)``, a C-int array (3,), updated.

        Returns
        -------
        (outcome, c, checks, v_new) or None
            ``COOP_BIS_*`` of ``search.c`` (0 moved, 1 the inadmissible hold, 2 at the target), the
            accepted fraction c of ``target - v``, the candidates checked and the new reference (2,):
            ``target`` for c = 1, else ``v + c (target - v)``.  ``None`` on the VM (no compiled rollout
            to run the search over in one call: the governors call its checks back instead).
        """
        if not self._native.compiled:
            return None
        if not 1 <= grid <= 2**30:
            raise ValueError(f"grid = {grid!r}: allowed 1 to 2**30 points (a C int)")
        self._s0[:] = s0
        self._v[:] = v
        self._target[:] = target
        outcome = self._native.bisection(self._addr[0], self._addr[1], self._target_addr, *self._addr[2:], self.h,
                                         int(n_steps), (2 if certify else 0) | (16 if run_on else 0),
                                         int(warm_start), int(grid), float(tolerance), float(min_step),
                                         memory.ctypes.data, self._c_addr, self._rollouts_addr)
        if outcome < 0:
            raise RuntimeError(f"coop_bisection: outcome {outcome} (grid {grid})")
        return int(outcome), float(self._c[0]), int(self._rollouts[0]), self._v.copy()

    def trajectory_update(self, s0: np.ndarray, v: np.ndarray, target: np.ndarray, n_steps: int, certify: bool,
                          run_on: bool, navigation: np.ndarray, period: float, kappa: float,
                          io: np.ndarray) -> tuple[bool, np.ndarray] | None:
        """The trajectory ERG's update over this rollout, in one compiled call (``coop_trajectory``, ``library.c``).

        ``native/trajectory.c``'s update, the candidate checked as :meth:`run` checks it with
        ``stop_on_violation`` (``n_steps`` steps; ``certify``, ``run_on`` the terminal condition).
        ``navigation`` the field's constants (:meth:`governors.erg.ExplicitRG.navigation_constants`); ``io`` the
        DSM [1/s] and back-off, (2,), updated.
        Returns ``(accepted, v_new)``, or ``None`` on the VM (see :meth:`bisection_update`).
        """
        if not self._native.compiled:
            return None
        self._s0[:] = s0
        self._v[:] = v
        self._target[:] = target
        accepted = self._native.trajectory(self._addr[0], self._addr[1], self._target_addr, *self._addr[2:], self.h,
                                           int(n_steps), (2 if certify else 0) | (16 if run_on else 0),
                                           navigation.ctypes.data, float(period), float(kappa), io.ctypes.data)
        if accepted < 0:
            raise RuntimeError(f"coop_trajectory: outcome {accepted} (navigation constants beyond the C field's room)")
        return bool(accepted), self._v.copy()

    def run_sampled(self, s0: np.ndarray, v: np.ndarray, n_samples: int, n_sub: int, delay: DelayLine,
                    noise: np.ndarray | None = None) -> RolloutResult:
        """Sampled-data controller: ``n_samples`` samples of ``n_sub`` plant steps each, states recorded.

        Parameters
        ----------
        s0, v
            Initial state (7,) and applied reference (2,).
        n_samples, n_sub
            Controller samples, and plant steps of length ``h`` per sample.
        delay
            The actuator FIFO (:class:`DelayLine`), carried across calls.
        noise
            Measurement noise added to the controller's reading, shape (n_samples, 7), or ``None``.
        """
        s0 = np.ascontiguousarray(s0, dtype=float)
        v = np.ascontiguousarray(v, dtype=float)
        n = n_samples * n_sub
        S = np.empty((n, self.n_state))
        G = np.empty((n, self.n_margins))
        if noise is not None:
            noise = np.ascontiguousarray(noise, dtype=float)
            if noise.shape != (n_samples, self.n_state):
                raise ValueError(f"noise must have shape ({n_samples}, 7)")
        pos = ctypes.c_int(delay.pos)
        k = self._native.sampled(_ptr(s0), _ptr(v), _ptr(self.pm), _ptr(self.pc), _ptr(self.pk), self.h, n_sub,
                                 n_samples, _ptr(noise) if noise is not None else None, delay.samples,
                                 _ptr(delay.buffer), ctypes.pointer(pos), _ptr(S), _ptr(G), _ptr(self._gmin),
                                 _ptr(self._s_end))
        delay.pos = pos.value
        return RolloutResult(k, self._s_end.copy(), self._gmin.copy(), S, G)


def ensemble_threads() -> int:
    """Threads an ensemble call may use: ``$COOPCTL_THREADS`` (1 to 8), default 1.

    One by default: with early termination an accepted check is short, and a rejected one,
    the common case, stops at its first violating scenario, which a second thread cannot
    shorten but can add to (it runs another scenario meanwhile); measured on rg.toml's robust
    case, two threads cost more than one.  Sweeps run one process per core anyway.

    Raises
    ------
    ValueError
        If the variable is set to anything but a whole number from 1 to 8.
    """
    raw = os.environ.get("COOPCTL_THREADS", "").strip()
    if not raw:
        return 1
    if not raw.isdigit() or not 1 <= int(raw) <= 8:
        raise ValueError(f"COOPCTL_THREADS = {raw!r}: allowed a whole number from 1 to 8")
    return int(raw)


@dataclass
class EnsembleResult:
    """Result of one ensemble rollout (every scenario from the same reference).

    Attributes
    ----------
    admissible
        True when every scenario kept every margin >= 0 over the horizon.
    violator
        Index of the scenario that violated first (the call stopped there), or -1.
    ran
        Which scenarios were rolled out, shape (N,) bool (those after the violator in the
        order tried were not).
    steps
        Steps taken by each scenario, shape (N,) (0 if not run).
    min_margins_per_scenario
        Running margin minimum of each run scenario, shape (N, 8) (``inf`` rows if not run).
    s_end
        Last state of each scenario, shape (N, 7).
    """

    admissible: bool
    violator: int
    ran: np.ndarray
    steps: np.ndarray
    min_margins_per_scenario: np.ndarray
    s_end: np.ndarray

    @property
    def min_margins(self) -> np.ndarray:
        """Smallest margin over the scenarios run, shape (8,)."""
        return self.min_margins_per_scenario[self.ran].min(axis=0)

    @property
    def total_steps(self) -> int:
        """Integrator steps over all scenarios (the cost of the call)."""
        return int(self.steps.sum())


class EnsembleRollout:
    """N scenario rollouts from one state and reference in one compiled call.

    Each scenario has its own plant vector and constraint vector (the
    constraint bounds depend on the plant: alpha_max and T_max L); the
    controller vector is shared (the controller's belief does not change with
    the plant).  The scenarios run one after the other and the call stops at
    the first violation; the last scenario that violated is tried first on the
    next call (move to front), so a rejected candidate usually costs one
    scenario's rollout up to its violation.

    Parameters
    ----------
    PM
        Plant parameter vectors, shape (N, 15).
    pc
        Controller parameter vector, shape (14,).
    PK
        Constraint vectors, shape (N, 13).
    h
        Integrator step [s].
    kernel
        The plant's kernel (:func:`coopctl.kernel.run_kernel`); default the rod's.
    """

    def __init__(self, PM: np.ndarray, pc: np.ndarray, PK: np.ndarray, h: float,
                 kernel: PlantKernel | None = None) -> None:
        self.PM = np.ascontiguousarray(np.atleast_2d(PM), dtype=float)
        self.PK = np.ascontiguousarray(np.atleast_2d(PK), dtype=float)
        self.pc = np.ascontiguousarray(pc, dtype=float)
        self._native = kernels(kernel)
        k = self._native.kernel
        n = self.PM.shape[0]
        if self.PM.shape != (n, k.n_pm) or self.PK.shape != (n, k.n_pk) or self.pc.shape != (k.n_pc,) or n < 1:
            raise ValueError("ensemble parameter arrays have the wrong shapes")
        if not h > 0:
            raise ValueError(f"integrator step h = {h!r} s must be > 0")
        self.n = n
        self.h = float(h)
        self.n_state, self.n_ref = k.n_state, k.n_ref
        self.threads = ensemble_threads()
        """Threads over the scenarios (:func:`ensemble_threads`)."""
        self.order = np.arange(n, dtype=np.intc)
        self._steps = np.zeros(n, dtype=np.intc)
        self._gmin = np.empty((n, k.n_constraints))
        self._s_end = np.empty((n, k.n_state))
        self._S0 = np.empty((n, k.n_state))
        self._v = np.empty(k.n_ref)
        self._fixed = [_ptr(self.PM), _ptr(self.pc), _ptr(self.PK)]
        # addresses taken once (see Rollout): S0, v, PM, pc, PK, order / GMIN, steps, S_END
        self._addr = (_ptr(self._S0), _ptr(self._v), *self._fixed, _ptr(self.order))
        self._out = (_ptr(self._gmin), _ptr(self._steps), _ptr(self._s_end))

    def run(self, s0: np.ndarray, v: np.ndarray, n_steps: int, stop_on_violation: bool = True,
            certify: bool = False, run_on: bool = False) -> EnsembleResult:
        """Roll every scenario out ``n_steps`` steps from ``s0`` with ``v`` held.

        Parameters
        ----------
        s0
            Initial state, shape (7,) (shared), or one per scenario, shape (N, 7).
        v
            Applied reference (x_a [m], alpha_a [rad]), shape (2,).
        n_steps
            Steps of length ``h``.
        stop_on_violation
            Stop the whole call at the first violation in any scenario.
        certify
            The terminal condition for each scenario: it must enter its own scenario's certified set
            (see :meth:`Rollout.run`); each stops at entry.
        run_on
            With ``certify``: each scenario runs on to ``n_steps`` after entry.
        """
        s0 = np.asarray(s0, dtype=float)
        if s0.shape == (self.n_state,):
            self._S0[:] = s0
        elif s0.shape == (self.n, self.n_state):
            self._S0[:] = s0
        else:
            raise ValueError(f"s0 must have shape (7,) or ({self.n}, 7), got {s0.shape}")
        v = np.ascontiguousarray(v, dtype=float)
        if v.shape != (self.n_ref,):
            raise ValueError(f"v must have shape (2,), got {v.shape}")
        if int(n_steps) < 1:
            raise ValueError(f"n_steps = {n_steps!r} must be >= 1")
        self._gmin.fill(np.inf)
        self._steps.fill(0)
        self._v[:] = v
        bad = self._native.ensemble_mt(*self._addr, self.n, self.h, int(n_steps), *self._out,
                                       int(stop_on_violation) | (2 if certify else 0) | (16 if run_on else 0),
                                       self.threads)
        return self._finish(bad)

    def _finish(self, bad: int) -> EnsembleResult:
        ran = self._steps > 0
        if bad >= 0:
            # move to front: the scenario that violated is the likeliest to violate next time
            pos = int(np.flatnonzero(self.order == bad)[0])
            self.order[1:pos + 1] = self.order[:pos].copy()
            self.order[0] = bad
        return EnsembleResult(admissible=bool(bad < 0 and np.all(self._gmin[ran] >= 0.0)), violator=int(bad),
                              ran=ran.copy(), steps=self._steps.astype(int), min_margins_per_scenario=self._gmin.copy(),
                              s_end=self._s_end.copy())


class SampledEnsemble:
    """Sampled, delayed prediction over the scenarios (``[governor] predict_sampled``), one C call.

    Every scenario starts from the same state and a copy of the actuator
    FIFO's current contents, runs the sampled controller (zero-order hold,
    ``delay`` samples of delay) for ``n_samples`` samples of ``n_sub`` plant
    steps of ``h``, then the continuous closed loop for ``n_cont`` steps of
    ``h_cont`` (the hybrid horizon, see :class:`coopctl.config.GovernorConfig`).

    Parameters
    ----------
    ensemble
        The continuous ensemble (parameter arrays and the scenario order are shared).
    h, n_sub, n_samples
        Plant step [s], plant steps per sample and sampled samples.
    h_cont, n_cont
        Continuous step [s] and steps after the sampled part.
    """

    def __init__(self, ensemble: EnsembleRollout, h: float, n_sub: int, n_samples: int, h_cont: float,
                 n_cont: int) -> None:
        self.e = ensemble
        self.h, self.n_sub, self.n_samples = float(h), int(n_sub), int(n_samples)
        self.h_cont, self.n_cont = float(h_cont), int(n_cont)

    def run(self, s0: np.ndarray, v: np.ndarray, delay: DelayLine, stop_on_violation: bool = True,
            certify: bool = False, run_on: bool = False) -> EnsembleResult:
        """Every scenario's sampled prediction from ``s0`` with ``v`` held and the FIFO ``delay`` (not modified).

        ``certify``: the terminal condition on the continuous rest of each prediction (it must enter
        the continuous loop's certified set of ``v``; see :meth:`Rollout.run`); ``run_on``: that rest
        runs on to its end after entry.
        """
        e = self.e
        e._S0[:] = np.asarray(s0, dtype=float)
        v = np.ascontiguousarray(v, dtype=float)
        e._gmin.fill(np.inf)
        e._steps.fill(0)
        buf = np.ascontiguousarray(delay.buffer, dtype=float)
        bad = e._native.ensemble_sampled(_ptr(e._S0), _ptr(v), e._fixed[0], e._fixed[1], e._fixed[2],
                                         e.order.ctypes.data, e.n, self.h, self.n_sub, self.n_samples,
                                         _ptr(buf), int(delay.pos), int(delay.samples), self.h_cont, self.n_cont,
                                         _ptr(e._gmin), e._steps.ctypes.data, _ptr(e._s_end),
                                         int(stop_on_violation) | (2 if certify else 0) | (16 if run_on else 0))
        if bad == -2:
            raise ValueError(f"actuator delay of {delay.samples} samples exceeds the sampled prediction's limit of 256")
        return e._finish(bad)


class Linearizer:
    """Dense closed-loop and margin Jacobians at any (s, v), compiled (see :func:`linearization_function`).

    The project's one linearization (:func:`coopctl.kernel.linearization_function`) in the native
    library; :func:`coopctl.plants.rod.equilibria.jacobians` and the governors' context evaluate its halves on
    CasADi's VM.

    Parameters
    ----------
    pm, pc, pk
        Plant (15,), controller (14,) and constraint (13,) parameter vectors (the rod's sizes).
    kernel
        The plant's kernel (:func:`coopctl.kernel.run_kernel`); default the rod's.
    """

    def __init__(self, pm: np.ndarray, pc: np.ndarray, pk: np.ndarray, kernel: PlantKernel | None = None) -> None:
        self.pm = np.ascontiguousarray(pm, dtype=float)
        self.pc = np.ascontiguousarray(pc, dtype=float)
        self.pk = np.ascontiguousarray(pk, dtype=float)
        self._native = kernels(kernel)
        k = self._native.kernel
        _check_vectors("Linearizer", k, pm=self.pm, pc=self.pc, pk=self.pk)
        n, m, ng = k.n_state, k.n_ref, k.n_constraints
        # casadi's dense outputs are column-major: Fortran-ordered buffers read them as is
        self._bufs = [np.empty((n, n), order="F"), np.empty((n, m), order="F"), np.empty(n), np.empty(ng),
                      np.empty((ng, n), order="F"), np.empty((ng, m), order="F")]
        # pointers of the fixed arrays, made once (ctypes conversions cost about 1 us each)
        self._fixed = [_ptr(self.pm), _ptr(self.pc), _ptr(self.pk)]
        self._outs = [_ptr(b) for b in self._bufs]

    def __call__(self, s: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, ...]:
        """``(A, B, f, g, Gs, Gv)`` at (s, v); copies, shapes (7,7), (7,2), (7,), (8,), (8,7), (8,2)."""
        s = np.ascontiguousarray(s, dtype=float)
        v = np.ascontiguousarray(v, dtype=float)
        self._native.linearize(_ptr(s), _ptr(v), *self._fixed, *self._outs)
        return tuple(b.copy() for b in self._bufs)

