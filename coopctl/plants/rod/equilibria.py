"""Equilibria of the closed loop found numerically, and the Jacobians at them.

The rest points under a mismatched controller (the plant's model differs from
the controller's), the steady references of a run's scenarios, and the
closed-loop Jacobians at an equilibrium, from the compiled functions of
:mod:`coopctl.kernel` and the batched rest evaluations of
:mod:`coopctl.rollout`.  The closed-form attainable set is in
:mod:`coopctl.plants.rod.attainable` (re-exported here).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq

from ...kernel import beta_d_function, rest_function, state_linearization_function
from ...params import loop_vectors
from ...rollout import rest_batch
from ...spec import ConfigError
from .attainable import (
    attainable_interval,
    beta_interval,
    check_attainable,
    equilibrium_theta,
    steady_state_inputs,
    theta_interval,
)
from .constraints import CONSTRAINT_PARAM_INDEX, N_PK
from .control_laws import ControllerParams
from .model import IA, IB, II, IX, ModelParams

__all__ = [
    "attainable_interval",
    "theta_interval",
    "beta_interval",
    "steady_state_inputs",
    "equilibrium_state",
    "check_attainable",
    "jacobians",
    "linearize",
]


def _loop_vectors(model: ModelParams, ctrl: ControllerParams, estimate: ModelParams) -> tuple[np.ndarray, np.ndarray]:
    # callers without a ClosedLoopParams (tests, scripts): the vectors cached per loop, built once per process
    return loop_vectors(model, ctrl, estimate)


def equilibrium_state(v: np.ndarray, model: ModelParams, ctrl: ControllerParams,
                      estimate: ModelParams | None = None,
                      vectors: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Closed-loop equilibrium for the constant applied reference ``v``, shape (7,).

    Parameters
    ----------
    v
        Applied reference (x_a [m], alpha_a [rad]), shape (2,).
    model
        The plant.
    ctrl
        The controller gains.
    estimate
        The controller's model (defaults to the plant).  With a mismatch and
        no integral action the equilibrium inclination differs from alpha_a:
        it solves the one-dimensional torque balance of
        :func:`equilibrium_alpha` (with integral action alpha = alpha_a and the
        integral state solves it).
    vectors
        ``(pm, pc)`` of these parameters when the caller holds them (from
        :class:`coopctl.params.ClosedLoopParams`), so that they are not rebuilt.

    Raises
    ------
    ConfigError
        If alpha_a is outside the attainable interval, or if the plant has no
        rest point for ``v`` under the mismatched controller (thrust saturates).
    """
    estimate = estimate or model
    x_a, alpha_a = float(v[0]), float(v[1])
    s = np.zeros(7)
    s[IX], s[IA] = x_a, alpha_a
    if estimate == model:
        check_attainable(alpha_a, model, "reference alpha")
        s[IB] = alpha_a + equilibrium_theta(alpha_a, ctrl, estimate)
        return s
    pm, pc = vectors if vectors is not None else _loop_vectors(model, ctrl, estimate)
    if ctrl.integral_action:
        s[II] = _integral_equilibrium(alpha_a, x_a, pm, pc, ctrl)
    else:
        s[IA] = equilibrium_alpha(alpha_a, x_a, pm, pc)
    s[IB] = float(beta_d_function()(s, np.asarray(v, float), pm, pc))
    return s


def _rest_acc(alpha: float, z: float, v: np.ndarray, pm: np.ndarray, pc: np.ndarray) -> float:
    return float(rest_function()(alpha, z, v, pm, pc)[0])


def equilibrium_alpha(v_alpha: float, x_a: float, pm: np.ndarray, pc: np.ndarray) -> float:
    """Equilibrium inclination [rad] of the plant ``pm`` under the controller ``pc`` (no integral action).

    Solves the torque balance ``alpha_dd(alpha) = 0`` at rest (see
    :func:`coopctl.kernel.rest_function`), for the feedforward law
    ``k_palpha (v_alpha - alpha) = (M_a - M_a_hat) L g cos(alpha)``.  The
    stable root (``d alpha_dd / d alpha < 0``) nearest ``v_alpha`` is taken, on a
    grid of [0, pi] refined by Brent's method.

    Raises
    ------
    ConfigError
        If no stable rest point exists or the thrust it needs saturates.
    """

    v = np.array([x_a, v_alpha])
    grid = np.linspace(0.0, math.pi, 721)
    n = grid.size
    # the compiled rest batch; its margins are not needed here: constraints disabled
    # (f_t limit 1, so that no unselected branch divides by zero)
    pk = np.zeros(N_PK)
    pk[CONSTRAINT_PARAM_INDEX["f_t_limit"]] = 1.0
    acc = _eval_rest(grid, np.zeros(n), np.tile(v[:, None], (1, n)), np.tile(pm, (n, 1)),
                     pc, np.tile(pk, (n, 1)))[0]
    # stable roots: alpha_dd goes from + to - as alpha increases
    idx = np.flatnonzero((acc[:-1] > 0) & (acc[1:] <= 0))
    roots = []
    for i in idx:
        a = brentq(_rest_acc, grid[i], grid[i + 1], args=(0.0, v, pm, pc), xtol=1e-14, rtol=1e-15)
        ratio = float(rest_function()(a, 0.0, v, pm, pc)[2])
        if 0.0 < a < math.pi and -1e-12 <= ratio <= 1.0 + 1e-12:
            roots.append(a)
    if not roots:
        raise ConfigError(f"reference alpha = {v_alpha!r} rad: the plant has no rest point under the "
                          "controller's model (the thrust it needs saturates, or the rod falls); "
                          "choose a reference further inside the attainable interval")
    return float(min(roots, key=lambda a: abs(a - v_alpha)))


def _integral_equilibrium(alpha_a: float, x_a: float, pm: np.ndarray, pc: np.ndarray,
                          ctrl: ControllerParams) -> float:

    v = np.array([x_a, alpha_a])
    z_max = ctrl.integral_limit / ctrl.k_i
    lo, hi = _rest_acc(alpha_a, -z_max, v, pm, pc), _rest_acc(alpha_a, z_max, v, pm, pc)
    if lo * hi > 0:
        raise ConfigError(f"reference alpha = {alpha_a!r} rad: the integral term, limited to "
                          f"controller.integral_limit = {ctrl.integral_limit!r} N m, cannot balance the "
                          "controller's model error there")
    return float(brentq(lambda z: _rest_acc(alpha_a, z, v, pm, pc), -z_max, z_max, xtol=1e-14))


def steady_reference_intervals(PM: np.ndarray, PK: np.ndarray, ctrl: ControllerParams,
                               estimate: ModelParams, n_grid: int = 181, pc: np.ndarray | None = None) -> np.ndarray:
    """Intervals of applied inclinations v_alpha [rad] whose rest point is admissible, per plant.

    For each plant (row of ``PM``) and each inclination alpha on a grid of
    [0, pi], the reference v_alpha that makes alpha a rest point of that plant
    under the (possibly mismatched) controller is found by Newton's method on
    the torque balance (alpha_dd is affine in f_t, and f_t in v_alpha, on the
    unsaturated branch, so a few steps converge); the rest point is admissible
    when the thrust is unsaturated and every margin of the plant's constraint
    vector (row of ``PK``) is >= 0.  The admissible inclinations form an
    interval; its edges are refined on nested grids (to about 1e-9 rad) and
    mapped to v_alpha.  With integral action the rest point has alpha = v_alpha
    and the integral state balances the torque.  All plants and grid points
    go through one vectorized CasADi call per refinement.

    Parameters
    ----------
    PM
        Plant parameter vectors, shape (N, 15).
    PK
        Constraint vectors of each plant, shape (N, 13) (see :meth:`ConstraintSet.vector`).
    ctrl, estimate
        The controller and the controller's model (shared by every plant).
    n_grid
        Grid points on [0, pi].
    pc
        The controller vector of ``ctrl`` and ``estimate``, shape (14,), when the caller holds it.

    Returns
    -------
    np.ndarray
        ``[[lo, hi], ...]`` [rad], shape (N, 2).

    Raises
    ------
    ConfigError
        If no inclination is admissible for some plant, or the map from rest
        inclination to reference is not monotone (the mismatch is too large for
        a unique rest point).
    """
    PM, PK = np.atleast_2d(PM), np.atleast_2d(PK)
    pc = _loop_vectors(estimate, ctrl, estimate)[1] if pc is None else pc  # pc does not depend on the plant
    n_p = PM.shape[0]
    out = np.empty((n_p, 2))
    grid = np.linspace(0.0, math.pi, n_grid)
    v_all, ok_all = _rest_references(np.tile(grid, n_p), np.repeat(PM, n_grid, 0), np.repeat(PK, n_grid, 0),
                                     pc, ctrl)
    lo_in, lo_out, hi_in, hi_out = [], [], [], []
    for j in range(n_p):
        vg, ok = v_all[j * n_grid:(j + 1) * n_grid], ok_all[j * n_grid:(j + 1) * n_grid]
        if not ok.any():
            raise ConfigError("no admissible rest point for any reference inclination: the constraint set, "
                              "the thrust limit and the controller's model leave nothing "
                              f"(plant {j}: {PM[j].tolist()})")
        edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(int), [0]]))).reshape(-1, 2)
        i0, i1 = max(edges, key=lambda r: r[1] - r[0])
        i1 -= 1
        if np.any(np.diff(vg[i0:i1 + 1]) <= 0):
            raise ConfigError("the reference that holds the rod at a given inclination is not monotone in the "
                              "inclination: the controller's model error is too large for a unique rest point")
        lo_in.append(grid[i0])
        lo_out.append(grid[max(i0 - 1, 0)])
        hi_in.append(grid[i1])
        hi_out.append(grid[min(i1 + 1, n_grid - 1)])
    # nested grids between the last admissible and the first inadmissible point of each edge
    inside = np.array(lo_in + hi_in)
    outside = np.array(lo_out + hi_out)
    PM2, PK2 = np.vstack([PM, PM]), np.vstack([PK, PK])
    m = 33
    for _ in range(5):
        frac = np.linspace(0.0, 1.0, m)
        pts = inside[:, None] + frac[None, :] * (outside - inside)[:, None]
        _, ok = _rest_references(pts.ravel(), np.repeat(PM2, m, 0), np.repeat(PK2, m, 0), pc, ctrl)
        ok = ok.reshape(-1, m)
        # first inadmissible point along each segment (index 0 is admissible)
        first_bad = np.where(ok.all(axis=1), m - 1, np.argmin(ok, axis=1))
        k = np.maximum(first_bad - 1, 0)
        rows = np.arange(pts.shape[0])
        inside, outside = pts[rows, k], pts[rows, first_bad]
    v_edges, _ = _rest_references(inside, PM2, PK2, pc, ctrl)
    out[:, 0], out[:, 1] = v_edges[:n_p], v_edges[n_p:]
    return out


def _eval_rest(alphas: np.ndarray, Z: np.ndarray, V: np.ndarray, PM: np.ndarray, pc: np.ndarray,
               PK: np.ndarray) -> tuple[np.ndarray, ...]:
    return rest_batch(alphas, Z, V, PM, pc, PK)


def _rest_references(alphas: np.ndarray, PM: np.ndarray, PK: np.ndarray, pc: np.ndarray,
                     ctrl: ControllerParams) -> tuple[np.ndarray, np.ndarray]:
    """Reference v_alpha making each alpha a rest point of plant PM[i], and whether it is admissible."""
    n = alphas.size
    V = np.vstack([np.zeros(n), alphas])
    Z = np.zeros(n)
    integral = ctrl.integral_action
    for _ in range(8):
        acc, dacc, dz, _, _ = _eval_rest(alphas, Z, V, PM, pc, PK)
        if np.all(np.abs(acc) < 1e-13):
            break
        if integral:
            Z = Z - acc / np.where(dz == 0, 1.0, dz)
        else:
            V[1] = V[1] - acc / np.where(dacc == 0, 1.0, dacc)
    acc, _, _, ratio, g = _eval_rest(alphas, Z, V, PM, pc, PK)
    ok = (np.abs(acc) < 1e-9) & np.isfinite(V[1])
    ok &= (ratio >= -1e-12) & (ratio <= 1.0 + 1e-12) & (alphas > 0) & (alphas < math.pi)
    if integral:
        ok &= np.abs(ctrl.k_i * Z) <= ctrl.integral_limit
    ok &= np.all(g >= 0.0, axis=1)
    return V[1], ok


def linearize(s: np.ndarray, v: np.ndarray, pm: np.ndarray, pc: np.ndarray) -> tuple[np.ndarray, ...]:
    """Closed-loop right-hand side and its Jacobians at any (s, v), for parameter vectors.

    The closed-loop half of the project's one linearization
    (:func:`coopctl.kernel.linearization_function`), on CasADi's VM.

    Returns
    -------
    A, B, f
        ``d f / d s`` (7, 7), ``d f / d v`` (7, 2) and ``f(s, v)`` (7,), from the
        free (no ground contact) closed loop, feedforward law on its regular branch.
    """
    A, B, f = state_linearization_function()(s, v, pm, pc)
    return np.asarray(A), np.asarray(B), np.asarray(f).ravel()


def jacobians(v: np.ndarray, model: ModelParams, ctrl: ControllerParams,
              estimate: ModelParams | None = None, state: np.ndarray | None = None,
              include_integral: bool | None = None,
              vectors: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians of the closed loop at an equilibrium (or at ``state``).

    The feedforward law is linearized on its regular, unsaturated branch
    (torque on the rod = f_t), which also covers theta_bar = 0.

    Parameters
    ----------
    v
        Applied reference, shape (2,).
    model, ctrl, estimate
        Plant, controller and the controller's model (default: the plant).
    state
        Linearization state, shape (7,); default the equilibrium of ``v``.
    include_integral
        Keep the integral state; default: only when ``k_i > 0`` (with
        ``k_i = 0`` it is a pure integrator that feeds nothing back).
    vectors
        ``(pm, pc)`` of these parameters when the caller holds them (see :func:`equilibrium_state`).

    Returns
    -------
    A, B
        ``d s_dot / d s`` of shape (n, n) and ``d s_dot / d v`` of shape (n, 2),
        n = 7 with the integral state, else 6.
    """
    if vectors is None:
        vectors = _loop_vectors(model, ctrl, estimate or model)
    if state is None:
        state = equilibrium_state(v, model, ctrl, estimate, vectors)
    A, B, _ = linearize(state, v, *vectors)
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        raise FloatingPointError(f"non-finite Jacobian at state {np.asarray(state).tolist()}")
    if include_integral is None:
        include_integral = ctrl.integral_action
    if not include_integral:
        A, B = A[:II, :II], B[:II]  # the states before the integral state
    return A, B
