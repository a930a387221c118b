"""``kind = "erg"``: the Explicit Reference Governor (Nicotra and Garone, IEEE CSM 2018).

The applied reference moves as ``v' = Delta(x, v) rho(r, v)``:

- **navigation field** rho: attraction ``(r - v) / max(||r - v||, eta)`` towards
  the (projected) desired reference, plus a repulsion from each row ``a_i' v <= b_i``
  of the steady-state admissible set (:meth:`coopctl.plants.Plant.reference_rows`),
  along ``-a_i``, growing linearly from 0 at ``influence`` from the row to 1 at
  ``static_margin`` from it, in the references' units: for the rod the rows of its
  alpha_v interval and, when on, its x bounds [rad, m]; for a linear plant its polytope
  (:mod:`coopctl.plants.linear`), over its m references;
- **dynamic safety margin** Delta:

  - ``dsm = "lyapunov"``: ``kappa * g_bar(v) * max(Gamma(v) - V(x, v), 0) / Gamma(v)``
    with ``V = (x - x_bar(v))' P(v) (x - x_bar(v))`` and ``Gamma(v)`` the largest
    level set inside the linearized constraints and g_bar(v) the smallest
    margin at the equilibrium of v (so kappa means the same for both DSMs).
    P is tabulated ahead of the run over the admissible alpha_v (Lyapunov
    equation ``A'P + PA = -Q``) and interpolated: an update never solves one.
    On a plant whose loop is linear (:func:`coopctl.affine.nonaffine_parts`, the
    general kernel) one P holds at every reference, the steady state is ``S v`` and
    the margins at it affine in v, so Gamma(v) is exact per update
    (``governor.erg.state_weights``: Q's diagonal, one per state); another plant on
    the general kernel is refused this DSM in one line.
  - ``dsm = "trajectory"``: ``kappa * (smallest margin)`` along one rollout
    with v held; with ``[uncertainty]``, the smallest margin over every
    scenario's rollout (one compiled ensemble call).  The Lyapunov DSM refuses
    ``[uncertainty]``: a P valid for every scenario's linearization would need
    an LMI, which the loop's 3000:1 stiffness defeats (see the MPC/ERG notes).

Discrete-time update, correct at the period: the Lyapunov ERG takes
``v+ = v + b t_s Delta rho`` and halves the step until the current state lies
in the new reference's threshold level set (no rollout; the back-off b
remembers the fraction that worked).  The trajectory ERG
rolls the candidate ``v+ = v + b t_s Delta_prev rho`` out once: accepted if
admissible (its smallest margin gives the next Delta, and the back-off b
doubles back towards 1), else v is held and b is halved.  So no applied reference is ever unchecked,
and each update costs at most one rollout.

Each update exists once, in C: the navigation field and its clip in ``native/navigation.c`` (with
CPython's ``math.hypot`` ported), the Lyapunov update in ``native/erg.c``, the trajectory update in
``native/trajectory.c`` (the C export's text too; its check, the candidate's prediction, is called
back).  Their Python oracles are in ``tests/oracles/erg.py``.

The two DSMs are two classes, :class:`LyapunovERG` and :class:`TrajectoryERG`,
sharing the navigation field of :class:`ExplicitRG`; ``kind = "erg"`` with
``governor.erg.dsm`` picks one.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, ClassVar

import numpy as np
import scipy.linalg

from coopctl.spec import ConfigError, param, validate

from .base import Event, Governor, GovernorError, Status, UpdateInfo

__all__ = ["ErgOptions", "ExplicitRG", "LyapunovERG", "TrajectoryERG"]

_NAV_MAX_REF, _NAV_MAX_ROWS = 8, 64  # COOP_NAV_MAX_REF and COOP_NAV_MAX_ROWS of native/navigation.c
_ROD_WEIGHTS_DEFAULT = (1.0,) * 6


@dataclasses.dataclass(frozen=True)
class ErgOptions:
    """The ``[governor.erg]`` section."""

    dsm: str = param("trajectory", "dynamic safety margin", choices=("lyapunov", "trajectory"))
    kappa: float = param(2.0, "DSM gain: Delta = kappa * (a margin) [1/s]", gt=0)
    attraction_smoothing: float = param(0.05, "eta of the attraction field", unit="rad", gt=0)
    influence: float = param(0.03, "distance from the admissible bounds where repulsion starts",
                             unit="rad", gt=0)
    static_margin: float = param(0.005, "distance from the bounds where repulsion equals attraction",
                                 unit="rad", ge=0)
    lyapunov_weights: tuple = param(_ROD_WEIGHTS_DEFAULT,
                                    "diagonal of Q in A'P + PA = -Q, one per state (lyapunov dsm)")
    state_weights: tuple = param((), "diagonal of Q, one per state, for a plant other than the rod (lyapunov "
                                     "dsm); empty: all 1")
    grid_points: int = param(25, "alpha_v points at which P is tabulated (lyapunov dsm)", ge=2)
    threshold_scale: float = param(0.25, "fraction of the linearized threshold Gamma used (lyapunov dsm)",
                                   gt=0, le=1)
    trajectory_horizon: float = param(0.0, "rollout horizon of the trajectory dsm; 0: the governor horizon",
                                      unit="s", ge=0)

    def __post_init__(self) -> None:
        validate(self, "governor.erg")
        if not self.influence > self.static_margin:
            raise ConfigError(f"governor.erg.influence = {self.influence!r} rad must exceed "
                              f"governor.erg.static_margin = {self.static_margin!r} rad")
        q = self.lyapunov_weights
        if len(q) != 6 or not all(isinstance(w, (int, float)) and not isinstance(w, bool) and w > 0
                                  and math.isfinite(w) for w in q):
            raise ConfigError(f"governor.erg.lyapunov_weights = {list(q)!r}: allowed 6 finite numbers > 0, one "
                              "per state x, x_dot, alpha, alpha_dot, beta, beta_dot (Q must be positive definite)")
        object.__setattr__(self, "lyapunov_weights", tuple(float(w) for w in q))
        sw = self.state_weights
        if not all(isinstance(w, (int, float)) and not isinstance(w, bool) and w > 0 and math.isfinite(w) for w in sw):
            raise ConfigError(f"governor.erg.state_weights = {list(sw)!r}: allowed finite numbers > 0, one per state "
                              "(Q must be positive definite)")
        object.__setattr__(self, "state_weights", tuple(float(w) for w in sw))


class ExplicitRG(Governor):
    """Explicit Reference Governor: the navigation field shared by both dynamic safety margins.

    ``ExplicitRG(context, options)`` builds the class that ``options.dsm`` names:
    :class:`LyapunovERG` or :class:`TrajectoryERG`.
    """

    name = "erg"
    Options = ErgOptions
    variants = ({"dsm": "lyapunov"}, {"dsm": "trajectory"})
    _by_dsm: ClassVar[dict[str, type[ExplicitRG]]] = {}

    def __new__(cls, context: Any = None, options: ErgOptions | None = None) -> ExplicitRG:
        if cls is ExplicitRG:
            cls = ExplicitRG._by_dsm[(options or ErgOptions()).dsm]
        return super().__new__(cls)

    def __init__(self, context: Any, options: ErgOptions) -> None:
        super().__init__(context, options)
        context.compiled.algorithms()  # the updates are compiled C: without a compiler, refused here, not later
        cs = context.constraints
        H, h = context.plant.reference_rows(cs)
        self.reference_rows = (np.asarray(H, dtype=float), np.asarray(h, dtype=float))
        """The steady-state admissible set the field repels from: unit rows ``H v <= h``, H (k, m), h (k,)
        (:meth:`coopctl.plants.Plant.reference_rows`)."""
        m = len(context.plant.references)
        if m > _NAV_MAX_REF or len(h) > _NAV_MAX_ROWS:
            raise ConfigError(f"governor.kind = 'erg': plant {context.plant.name!r} has {m} references and {len(h)} "
                              f"rows of its steady admissible set; allowed at most {_NAV_MAX_REF} and {_NAV_MAX_ROWS}")
        o = self.options
        self._nav = np.ascontiguousarray(np.concatenate([
            [m, len(h), o.attraction_smoothing, o.influence, o.static_margin],
            np.column_stack([self.reference_rows[0], self.reference_rows[1]]).ravel()]), dtype=float)
        self.backoff = 1.0
        """Fraction of the full step tried (halved on a failed check, doubled back on success)."""

    @classmethod
    def check_options(cls, options: ErgOptions, governor: Any, robust: bool) -> None:
        if options.dsm == "lyapunov" and robust:
            raise ConfigError(_LYAPUNOV_ROBUST)

    # navigation field ----------------------------------------------------
    def navigation_constants(self) -> np.ndarray:
        """The navigation field's constants as the C updates take them (``coop_nav_from`` of
        ``native/entry.c``), shape (5 + k (m + 1),): m, k, eta, influence and static margin (in the
        references' units), then the k rows ``(a_i, b_i)`` of :attr:`reference_rows`.  Built once."""
        return self._nav

    def navigation(self, r: np.ndarray, v: np.ndarray) -> np.ndarray:
        """rho(r, v) in reference space, shape (m,): ``native/navigation.c``'s field."""
        rho = np.empty(len(self.context.plant.references))
        args = [np.ascontiguousarray(a, dtype=float) for a in (r, v)]
        self.context.compiled.algorithms().navigation(*(a.ctypes.data for a in args), self._nav.ctypes.data,
                                                       rho.ctypes.data)
        return rho

    @property
    def projection_inset(self) -> float:
        """The desired reference is projected inside the repulsion zone, so attraction alone brings v there."""
        return self.options.influence


_LYAPUNOV_ROBUST = ("governor.erg.dsm = 'lyapunov' does not support [uncertainty]: its P and "
                    "threshold come from one linearization; use dsm = 'trajectory' (robust over "
                    "the scenarios) or remove [uncertainty]")


class LyapunovERG(ExplicitRG):
    """The ERG with the Lyapunov DSM (no rollout per update; P tabulated over alpha_v, see the module)."""

    def __init__(self, context: Any, options: ErgOptions) -> None:
        super().__init__(context, options)
        if context.robust:  # also refused at parse time (check_options); here for a context built by hand
            raise ConfigError(_LYAPUNOV_ROBUST)
        plant = context.plant
        rod = context.kernel.certifies  # the rod's kernel (the one with the certificate) or the general one
        self.affine = not rod
        """True on a plant other than the rod (its loop must be linear, :meth:`GovernorContext.nonlinear_parts`): one P
        and an exact threshold at every
        reference (:meth:`_setup_affine`); False on the rod: P tabulated over alpha_v (:meth:`_tabulate`)."""
        check_weights(options, plant, rod)
        if self.affine:
            if bad := context.nonlinear_parts():  # also refused at parse time (config); here for a hand-built context
                raise ConfigError(lyapunov_refusal(plant, bad))
            self._setup_affine()
            return
        cs = context.constraints
        self.alpha_range = cs.admissible_reference_alpha()
        self._x_bounds = cs.x_vector_bounds()
        self._tabulate()

    def _setup_affine(self) -> None:
        """The linear loop's tables for ``coop_lyapunov_affine_update`` (``native/entry.c``, ``native/erg.c``).

        The loop is linear, so its one linearization (at v = 0) holds at every reference: the steady state is
        ``S v`` (S (n, m), from the plant's steady-state map), P solves ``A'P + PA = -Q`` once, and each enabled
        margin at the steady state of v is ``c0 + D v`` (D = Gs S + Gv), its state gradient ``Gs`` giving
        ``w = Gs P^-1 Gs'``; the threshold ``Gamma(v) = threshold_scale min g^2 / w`` is then exact per update.
        """
        ctx = self.context
        m = len(ctx.plant.references)
        zero = np.zeros(m)
        s0 = ctx.equilibrium(zero)
        S = np.column_stack([ctx.equilibrium(np.eye(m)[k]) - s0 for k in range(m)])
        A, _, _, g, Gs, Gv = (np.asarray(x, dtype=float) for x in ctx.linear.linearize(s0, zero))
        n = A.shape[0]
        active = ctx.linear.enabled_constraints
        g, Gs, Gv = g[active], Gs[active].reshape(-1, n), Gv[active].reshape(-1, m)
        self.n = n
        self.P = self._solve_P(A)
        Pinv = np.linalg.inv(self.P)
        w = np.einsum("ij,jk,ik->i", Gs, Pinv, Gs)
        w[np.all(Gs == 0.0, axis=1)] = 0.0
        c0 = g - Gs @ s0  # the margins at (S v, v): g + Gs (S v - s0) + Gv v
        D = Gs @ S + Gv
        o = self.options
        self._affine_arrays = [np.ascontiguousarray(a, dtype=float).ravel() for a in
                               (self.P, S, D, c0, w, self._nav, [o.kappa, o.threshold_scale, ctx.period],
                                np.zeros(n), np.zeros(2 * m + 2))]
        self._s_buf, self._io = self._affine_arrays[-2:]
        self._affine_args = (n, m, len(c0), *(a.ctypes.data for a in self._affine_arrays))
        self._affine_update = ctx.compiled.algorithms().lyapunov_affine
        self.affine_tables = {"S": S, "D": D, "c0": c0, "w": w}
        """The linear loop's tables (for the tests' oracle)."""

    def _tabulate(self) -> None:
        ctx = self.context
        lo, hi = self.alpha_range
        # the bounds themselves have zero margin; the field keeps v inside by static_margin
        inset = max(self.options.static_margin, 1e-3)
        grid = np.linspace(lo + inset, hi - inset, self.options.grid_points)
        keep = ctx.linear.n_states
        self.n = keep
        self.grid = grid
        self.s_bar = np.empty((len(grid), 7))
        self.P = np.empty((len(grid), keep, keep))
        self.Gamma = np.empty(len(grid))
        self.g_bar = np.empty(len(grid))
        for i, a in enumerate(grid):
            v = np.array([0.0, a])
            s_bar = ctx.equilibrium(v)
            A = ctx.linear.state_jacobian(v)
            g, dg = ctx.linear.active_margins(s_bar, v)
            dg = dg[:, :keep]
            if np.any(g <= 0):
                raise GovernorError(f"the equilibrium of alpha_v = {a:.4g} rad is not strictly admissible")
            P = self._solve_P(A)
            self.s_bar[i] = s_bar
            self.P[i] = P
            Pinv = np.linalg.inv(P)
            levels = [gi**2 / float(ci @ Pinv @ ci) for gi, ci in zip(g, dg, strict=True) if np.any(ci)]
            self.Gamma[i] = self.options.threshold_scale * min(levels)
            self.g_bar[i] = float(g.min())
        # slopes for the linear interpolation in alpha_v
        self.ds_bar = np.diff(self.s_bar[:, :keep], axis=0)
        self.dP = np.diff(self.P, axis=0)
        # per cell j, what the update reads: s_bar_j, P_j over dP_j, and the constants of the
        # quadratic forms in the slope d_j (erg.c's coop_erg_delta); d_j[0] is 0 since e_0 = x - x_v
        self._cells = []
        for j in range(len(grid) - 1):
            d = self.ds_bar[j].copy()
            d[0] = 0.0
            consts = [(float(d @ M @ d), float(M[0, 0]), float((M @ d)[0])) for M in (self.P[j], self.dP[j])]
            self._cells.append((self.s_bar[j, :keep].copy(), np.concatenate([self.P[j], self.dP[j]]),
                                d.tolist(), consts))
        self._setup_native()

    def _setup_native(self) -> None:
        """The tables packed for the compiled update (``coop_lyapunov_update`` in ``native/erg.c``).

        The update exists in C only (its Python oracle is ``tests/oracles/erg.py``).
        """
        self._native_update = self.context.compiled.lyapunov_update
        o = self.options
        cells = np.concatenate([np.concatenate([sb, PdP.ravel(), d, np.ravel(consts)])
                                for sb, PdP, d, consts in self._cells])
        xlo, xhi = self._x_bounds
        lo, hi = self.alpha_range
        opt = [o.kappa, o.attraction_smoothing, o.influence, o.static_margin, lo, hi, xlo, xhi,
               self.context.period]
        self._native_arrays = [np.ascontiguousarray(a, dtype=float) for a in
                               (self.grid, self.Gamma, self.g_bar, cells, opt, np.zeros(self.n), np.zeros(6))]
        self._s_buf, self._io = self._native_arrays[-2:]
        self._native_args = (self.n, len(self.grid), *(a.ctypes.data for a in self._native_arrays))

    def _solve_P(self, A: np.ndarray) -> np.ndarray:
        n = A.shape[0]
        if self.affine:  # one weight per state of the plant (check_weights), all 1 by default
            Q = np.diag(np.array(self.options.state_weights or (1.0,) * n, dtype=float))
        else:
            q = np.array(self.options.lyapunov_weights, dtype=float)  # 6 positive numbers (ErgOptions)
            Q = np.diag(np.append(q, 1.0)[:n])
        P = scipy.linalg.solve_continuous_lyapunov(A.T, -Q)
        P = 0.5 * (P + P.T)
        ev = np.linalg.eigvalsh(P)
        decay = np.linalg.eigvalsh(A.T @ P + P @ A)
        if not (np.all(ev > 0) and np.all(decay < 0)):
            raise GovernorError(f"P is not a Lyapunov matrix of the linearized loop (eigenvalues of P from "
                                f"{ev.min():.3g}; of A'P + PA up to {decay.max():.3g}): refusing to use it")
        return P

    def _reset(self, t0: float, s0: np.ndarray, r: np.ndarray, start: Any) -> None:
        self.backoff = 1.0

    def _update(self, t: float, s: np.ndarray, target: np.ndarray) -> UpdateInfo:
        if self.affine:
            return self._update_affine(s, target)
        io = self._io
        self._s_buf[:] = s[: self.n]
        io[0], io[1] = self.v
        io[2], io[3] = target
        io[4] = self.backoff
        accepted = self._native_update(*self._native_args)
        if accepted < 0:
            raise RuntimeError(f"coop_lyapunov_update: {self.n} states, at most 16 allowed")
        self.backoff = float(io[4])
        if accepted:
            self.v = io[:2].copy()
            return UpdateInfo(rollouts=0, extra={"delta": float(io[5])})
        return UpdateInfo(rollouts=0, status=Status.HOLD, extra={"delta": float(io[5])})


    def _update_affine(self, s: np.ndarray, target: np.ndarray) -> UpdateInfo:
        io, m = self._io, len(self.v)
        self._s_buf[:] = s[: self.n]
        io[:m] = self.v
        io[m:2 * m] = target
        io[2 * m] = self.backoff
        accepted = self._affine_update(*self._affine_args)
        if accepted < 0:
            raise RuntimeError(f"coop_lyapunov_affine_update: outcome {accepted} ({self.n} states, {m} references)")
        self.backoff = float(io[2 * m])
        delta = float(io[2 * m + 1])
        if accepted:
            self.v = io[:m].copy()
            return UpdateInfo(rollouts=0, extra={"delta": delta})
        return UpdateInfo(rollouts=0, status=Status.HOLD, extra={"delta": delta})


def lyapunov_refusal(plant: Any, nonlinear: tuple[str, ...]) -> str:
    """The one-line refusal of the Lyapunov DSM on a plant whose loop is not linear (``nonlinear``: its parts that are
    not affine, :func:`coopctl.affine.nonaffine_parts`)."""
    return (f"governor.erg.dsm = 'lyapunov': plant {plant.name!r} is on the general kernel and its closed loop is "
            f"not linear ({nonlinear[0]} is not affine in the state and the reference), so no single P and threshold "
            "hold at every reference; allowed dsm = 'trajectory'")


def check_weights(options: ErgOptions, plant: Any, rod: bool) -> None:
    """The Lyapunov weights' keys for ``plant``: the rod's ``lyapunov_weights`` (its six states), any other
    plant's ``state_weights`` (one per state); ``rod``: the plant runs on the rod's kernel
    (:func:`coopctl.kernel.has_certificate`).

    Raises
    ------
    ConfigError
        One line naming the key and the plant.
    """
    n = len(plant.states)
    if rod and options.state_weights:
        raise ConfigError(f"governor.erg.state_weights: plant {plant.name!r} takes governor.erg.lyapunov_weights "
                          "(one per x, x_dot, alpha, alpha_dot, beta, beta_dot); allowed [] here")
    if not rod and options.lyapunov_weights != _ROD_WEIGHTS_DEFAULT:
        raise ConfigError(f"governor.erg.lyapunov_weights: the rod's six states; plant {plant.name!r} takes "
                          f"governor.erg.state_weights ({n} numbers > 0, one per state)")
    if not rod and options.grid_points != ErgOptions().grid_points:
        raise ConfigError(f"governor.erg.grid_points: the rod's table of P over alpha_v; plant {plant.name!r} needs "
                          "none (its loop is linear: one P); allowed the default 25")
    if not rod and options.state_weights and len(options.state_weights) != n:
        raise ConfigError(f"governor.erg.state_weights = {list(options.state_weights)!r}: allowed {n} numbers > 0, "
                          f"one per state of plant {plant.name!r} (or [] for all 1)")


class TrajectoryERG(ExplicitRG):
    """The ERG with the trajectory DSM: one rollout per update (every scenario's, if robust)."""

    def __init__(self, context: Any, options: ErgOptions) -> None:
        super().__init__(context, options)
        steps = options.trajectory_horizon or context.horizon
        self.prediction_steps = int(round(steps / context.prediction_step))
        if context.sampled is not None and self.prediction_steps != context.horizon_steps:
            raise ConfigError("governor.erg.trajectory_horizon must be 0 (the governor horizon) with "
                              "governor.predict_sampled = true: the sampled prediction spans the horizon")
        self.delta = 0.0
        """The DSM: kappa times the smallest margin of the last accepted rollout [1/s]."""

    def _reset(self, t0: float, s0: np.ndarray, r: np.ndarray, start: Any) -> None:
        self.delta = self.options.kappa * float(start.min_margins.min())
        self.backoff = 1.0

    def _update(self, t: float, s: np.ndarray, target: np.ndarray) -> UpdateInfo:
        # with [uncertainty], every scenario: the DSM is the worst margin over them.  The candidate is
        # accepted only if its prediction enters its certified set (the terminal condition): that is
        # the safety rule; the DSM, the smallest margin up to entry, only sizes the next step
        ctx = self.context
        accepted, v, self.delta, self.backoff = ctx.compiled.trajectory(
            s, self.v, target, self.prediction_steps, self.navigation_constants(), ctx.period, self.options.kappa,
            self.delta, self.backoff)
        if accepted:
            self.v = v
            return UpdateInfo(rollouts=1, extra={"delta": self.delta})
        # the rollout found the candidate inadmissible: v held (admissible by induction), and a
        # shorter step next period
        return UpdateInfo(rollouts=1, status=Status.HOLD, events=(Event.REJECTED_REFERENCE,),
                          extra={"delta": self.delta, "backoff": self.backoff})


ExplicitRG._by_dsm.update(lyapunov=LyapunovERG, trajectory=TrajectoryERG)
