"""``kind = "mpc"``: a linearized MPC governor on OSQP (polished) or DAQP, certified by a nonlinear rollout.

At each period the pre-stabilized closed loop is linearized (the CasADi
Jacobians of the single model) about the equilibrium of the current applied
reference (``linearize_at = "reference"``) or about the current state
(``"state"``, with the drift term), discretized exactly at the period
(matrix exponential, zero-order hold on the reference) and split into
``constraint_substeps`` substeps, so the linearized margins are imposed at
every predicted sample and between samples.  The QP's decision is the
applied reference: one value held over the horizon (``decision =
"constant"``, a command governor) or one value per period (``"sequence"``);
it minimizes ``sum (v_k - r)' W (v_k - r) + (v_k - v_{k-1})' R (v_k - v_{k-1})``
inside a trust region around the current reference.

The QP is small and dense (2 or 2 N variables, a few hundred rows).  By default
(``qp_solver = "osqp"``, ``polish = true``) OSQP solves it to its exact
optimum: set up once per run with a fixed sparsity pattern, each update
changes matrix values and vectors and warm-starts from the last solution;
ADMM stops within ``eps`` and the answer is polished, then checked against the
QP's optimality conditions (feasible to 1e-9, multipliers of the right sign,
stationary), the iterations going on at tighter tolerances until it passes.
The sequence uses OSQP's own polishing; the constant decision's two variables
are polished in closed form from OSQP's iterate (the optimum on one or two of
the rows nearest it), where OSQP's polishing fails on more active rows than
variables (one margin at neighbouring constraint points), and from an early
iterate (20 ADMM iterations) first.  ``qp_solver = "daqp"`` is DAQP's dual
active set, warm-started from the last update's multipliers (13 us for the
constant decision's QP and 0.4 ms for the sequence's on the paper's case);
it accepts rows broken by up to its ``primal_tol`` of 1e-6, which moves its
answer by up to 1.2e-4 from the exact optimum where rows are nearly parallel
(the decisions and trajectories of the golden cases agree with the polished
OSQP's to 3e-11).  ``polish = false`` is OSQP's ADMM answer within ``eps``.
The sequence QP is handed to OSQP in the increments ``u_0 = v_0``,
``u_k = v_k - v_{k-1}`` (the same QP; its rate penalty is diagonal there,
which cuts ADMM's iterations 4-6x on the paper's cases);
``last_qp`` states it in v, whichever solver.  When the unconstrained
minimizer is feasible it is the QP's exact optimum and no solver is called.
A move of an unpolished OSQP answer smaller than ``min(eps, trust / 10)``
(inf-norm) is within that solver's tolerance and holds the reference without
a rollout.
Before it is applied, the QP's first reference, held, is certified by one
nonlinear rollout over the governor horizon; if the rollout violates a
constraint, the halfway point is certified once more (the linear model is
better for the shorter move); if that fails too, or the QP is infeasible or
stops unsolved, the previous reference (admissible by induction) is kept
and the reason recorded.  Margin rows that the linear prediction already
breaks at the current reference are dropped from that period's QP, so the
QP stays feasible and cannot pin the reference (safety rests on the
certification).  With ``[uncertainty]`` the QP stays on the nominal model,
its bounds on v are the robust steady-state set, and the certification runs
over every scenario (one compiled ensemble call): the robust MPC governor.

Any plant runs it, over its m references: the decision holds m values per period, the weights
are the rod's ``weight_x`` and ``weight_alpha`` or, for another plant, ``weights`` (one per
reference), and the box on v is the rod's x bounds and steady alpha interval or another plant's
bounding box of its steady set (:meth:`coopctl.plants.Plant.reference_rows`, a linear program per
side, once per run).
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
from collections.abc import Iterator
from typing import Any

import daqp
import numpy as np
import osqp
import scipy.linalg
import scipy.sparse as sp

from coopctl.spec import ConfigError, param, validate

from .base import Event, Governor, Status, UpdateInfo

__all__ = ["MpcGovernor", "MpcOptions", "qp_reference_solution", "check_weights"]


@dataclasses.dataclass(frozen=True)
class MpcOptions:
    """The ``[governor.mpc]`` section."""

    horizon: float = param(6.0, "QP prediction horizon (N = horizon / period steps)", unit="s", gt=0)
    decision: str = param("constant", "QP decision: one held reference or one per period",
                          choices=("constant", "sequence"))
    linearize_at: str = param("reference", "linearization point: equilibrium of the applied reference, "
                                           "or the current state", choices=("reference", "state"))
    weight_x: float = param(1.0, "weight on (x_a - x_d)^2 (the rod)", unit="1/m^2", gt=0)
    weight_alpha: float = param(10.0, "weight on (alpha_a - alpha_d)^2 (the rod)", unit="1/rad^2", gt=0)
    weights: tuple = param((), "weight on (v_k - r_k)^2 per reference, for a plant other than the rod; "
                               "empty: all 1")
    weight_rate: float = param(0.1, "weight on the change of the reference per period (>= 0)", ge=0)
    constraint_substeps: int = param(2, "constraint points per period (between-sample tightening)", ge=1)
    qp_margin: float = param(0.01, "tightening of the linearized margins in the QP", ge=0)
    trust_region: float = param(0.5, "largest change of the reference per update (inf-norm; halves on "
                                     "a rejected reference)", unit="rad or m", gt=0)
    qp_solver: str = param("osqp", "QP solver: OSQP's ADMM, polished to the exact optimum (polish = true), or "
                                   "DAQP's dual active set", choices=("daqp", "osqp"))
    eps: float = param(1e-4, "OSQP absolute and relative tolerance (polishing then makes its answer exact); an "
                             "unpolished OSQP answer that moves the reference by less than min(eps, trust "
                             "region / 10) (inf-norm) holds it", gt=0, lt=1)
    polish: bool = param(True, "OSQP: polish each answer to the QP's exact optimum, checked against its "
                               "optimality conditions (false: ADMM's answer within eps)")
    max_iter: int = param(0, "QP solver's iteration limit (an unsolved QP holds the reference); 0: DAQP's "
                             "1000, OSQP's 1000 for the constant decision and 4000 for the sequence", ge=0)

    def __post_init__(self) -> None:
        validate(self, "governor.mpc")
        w = self.weights
        if not all(isinstance(x, (int, float)) and not isinstance(x, bool) and x > 0 and np.isfinite(x) for x in w):
            raise ConfigError(f"governor.mpc.weights = {list(w)!r}: allowed finite numbers > 0, one per reference")
        object.__setattr__(self, "weights", tuple(float(x) for x in w))


def check_weights(options: MpcOptions, plant: Any, rod: bool) -> None:
    """The reference weights' keys for ``plant``: the rod's ``weight_x`` and ``weight_alpha``, any other
    plant's ``weights`` (one per reference); ``rod``: the plant runs on the rod's kernel
    (:func:`coopctl.kernel.has_certificate`).

    Raises
    ------
    ConfigError
        One line naming the key and the plant.
    """
    m = len(plant.references)
    if rod:
        if options.weights:
            raise ConfigError(f"governor.mpc.weights: plant {plant.name!r} takes governor.mpc.weight_x and "
                              "governor.mpc.weight_alpha; allowed [] here")
        return
    defaults = MpcOptions()
    for key in ("weight_x", "weight_alpha"):
        if getattr(options, key) != getattr(defaults, key):
            raise ConfigError(f"governor.mpc.{key}: the rod's reference weight; plant {plant.name!r} takes "
                              f"governor.mpc.weights (one number > 0 per reference, {m})")
    if options.weights and len(options.weights) != m:
        raise ConfigError(f"governor.mpc.weights = {list(options.weights)!r}: allowed {m} numbers > 0, one per "
                          f"reference of plant {plant.name!r} (or [] for all 1)")


class MpcGovernor(Governor):
    """Linearized MPC governor (see the module docstring)."""

    name = "mpc"
    Options = MpcOptions
    variants = ({"decision": "constant"}, {"decision": "sequence", "linearize_at": "state"})
    AT_OPTIMUM_TOL: float = 1e-9
    """A QP decision this close to the current reference (inf-norm) leaves it in place (an OSQP answer also
    within ``min(eps, trust / 10)``)."""

    def __init__(self, context: Any, options: MpcOptions) -> None:
        super().__init__(context, options)
        self.check_options(options, context, context.robust)  # also at parse time; here for a hand-built context
        self.N = int(round(options.horizon / context.period))
        self.m = options.constraint_substeps
        self.M = self.N * self.m
        self.n = context.linear.n_states
        self.nr = len(context.plant.references)
        """The references (the decision's values per period)."""
        self.rod = context.kernel.certifies
        """Whether the plant runs on the rod's kernel (its two named references' weights and bounds)."""
        check_weights(options, context.plant, self.rod)
        self.nv = self.nr if options.decision == "constant" else self.nr * self.N
        self._linearize = context.linear.linearizer  # compiled once, with the rollout
        self.active = context.linear.enabled_constraints
        self.trust = options.trust_region
        """Largest change of the reference in this update's QP (inf-norm)."""
        self._setup_qp()

    @classmethod
    def check_options(cls, options: MpcOptions, governor: Any, robust: bool) -> None:
        if options.horizon < governor.period:
            raise ConfigError(f"governor.mpc.horizon = {options.horizon!r} s is shorter than one governor "
                              f"period (governor.period = {governor.period!r} s); allowed [period, inf) s")

    # QP structure ----------------------------------------------------------
    def _setup_qp(self) -> None:
        o = self.options
        nr = self.nr
        if self.rod:
            W = np.diag([o.weight_x, o.weight_alpha])
        else:
            W = np.diag(np.array(o.weights or (1.0,) * nr, dtype=float))
        N = self.N
        if o.decision == "constant":
            P = 2 * W
        else:
            R = o.weight_rate * np.eye(nr)
            D = np.eye(N) - np.eye(N, k=-1)  # v_k - v_{k-1}; the first row uses v_{-1} in q
            P = 2 * (np.kron(np.eye(N), W) + np.kron(D.T @ D, R))
        if o.decision == "constant":
            P = P + 2 * o.weight_rate * np.eye(nr)
        self.W = W
        self.P = sp.csc_matrix(np.triu(P))
        """The QP's cost matrix in the decision v (upper triangle), as :attr:`last_qp` states the QP."""
        # the unconstrained minimizer -P^-1 q: the QP's optimum whenever it is feasible (solve_qp)
        self._P_inv = np.linalg.inv(P)
        self._P_dense = np.ascontiguousarray(P)
        n_rows = self.M * len(self.active)
        self._rows = n_rows
        self._lam: np.ndarray | None = None
        """DAQP's multipliers of its last solved QP (bounds first, then rows): the next QP's warm start."""
        self._daqp_limit = o.max_iter or 1000
        self._T = None
        self.solver = None
        self._early_polish = False
        self._quiet = False
        if o.qp_solver == "osqp":
            self._setup_osqp(P, n_rows)
        self.last_qp: dict[str, Any] | None = None
        self._cache: tuple | None = None
        self._rows_cache: tuple | None = None
        self._sent_rows: tuple | None = None
        self._vertex_rows: tuple | None = None
        """(:attr:`_rows_cache` entry, rows as G z >= h, their norms) for :meth:`_vertex_polish`."""
        """The :attr:`_rows_cache` entry whose matrix values OSQP holds."""
        """(linear-model cache entry, L, L @ hold, [L; I], OSQP's matrix values: those of [L; I], or of
        [L T; T] in the increments), reused with the entry."""
        self._bounds: tuple[float, float, float, float] | None = None
        # sequence rows, gathered per (sample i, period j) from the per-lag products (see _margin_rows)
        self._lag_offset = (N - 1) * self.m
        samples = np.arange(1, self.M + 1)
        self._lag_index = self._lag_offset + samples[:, None] - self.m * np.arange(N)[None, :]
        self._period_of = np.minimum((samples - 1) // self.m, N - 1)

    def _setup_osqp(self, P: np.ndarray, n_rows: int) -> None:
        """Set up OSQP once per run, with the fixed sparsity pattern of every update's QP."""
        o, nv, N = self.options, self.nv, self.N
        # OSQP solves the sequence QP in the increments u (v = T u, u_0 = v_0, u_k = v_k - v_{k-1}):
        # the same QP, but the rate penalty is diagonal there and ADMM needs 4-6x fewer iterations
        # on the paper's cases (5,025 against 28,850 over the property test's 12 s run)
        self._T = None if o.decision == "constant" else np.kron(np.tril(np.ones((N, N))), np.eye(self.nr))
        T = np.eye(nv) if self._T is None else self._T
        P_solver = T.T @ P @ T
        # dense constraint block (every entry stored, so new values never change the pattern)
        # followed by the box rows of each decision value (rows of T in the increments)
        pattern = np.vstack([np.ones((n_rows, nv)), np.where(T != 0, 1.0, 0.0)])
        self.A_pattern = sp.csc_matrix(pattern)
        self._A_order = (self.A_pattern.indices, np.repeat(np.arange(nv), np.diff(self.A_pattern.indptr)))
        self.solver = osqp.OSQP()
        m_rows = n_rows + nv
        self._max_iter = o.max_iter or (1000 if o.decision == "constant" else 4000)
        # the constant decision is polished from an early iterate when the budget leaves room to go on
        self._early_polish = o.polish and o.decision == "constant" and self._max_iter > self.EARLY_POLISH_ITER
        self._quiet = o.polish and o.decision != "constant"   # OSQP's own polishing runs (and may print)
        self.solver.setup(sp.csc_matrix(np.triu(P_solver)), np.zeros(nv), self.A_pattern, -np.inf * np.ones(m_rows),
                          np.inf * np.ones(m_rows), verbose=False, eps_abs=o.eps, eps_rel=o.eps,
                          max_iter=self.EARLY_POLISH_ITER if self._early_polish else self._max_iter,
                          # the constant decision's two variables are polished by _vertex_polish (exact,
                          # cheaper, and it handles more active rows than variables, where OSQP's fails)
                          polishing=o.polish and o.decision != "constant",
                          # termination checked every 10 iterations, not 25: a warm-started QP that is
                          # solved early stops early (9-27 % fewer iterations on the paper's cases)
                          warm_starting=True, check_termination=10,
                          # two variables, polished: OSQP's Ruiz scaling only slowed ADMM (176 -> 74
                          # iterations per QP without it on mpc.toml, the same optima); the sequence and
                          # the unpolished solver keep it
                          scaling=0 if o.decision == "constant" and o.polish else 10,
                          # rho adapted every ADAPTIVE_RHO_INTERVAL iterations, never by OSQP's default
                          # timing rule (interval 0: a fraction of the setup's measured time), under which
                          # the same QPs gave different iterates, statuses and decisions from run to run
                          adaptive_rho_interval=self.ADAPTIVE_RHO_INTERVAL)

    def _prediction(self, s: np.ndarray) -> tuple[np.ndarray, ...]:
        """Linearize, discretize and build the constraint rows L z >= b."""
        ctx = self.context
        v = self.v
        n, nr = self.n, self.nr
        key = tuple(float(x) for x in v)
        if self.options.linearize_at == "reference" and self._cache is not None and self._cache[0] == key:
            # same applied reference: the linear model is the same, only x0 moves
            _, s_lin, g, Gs, Gv, powers, C = self._cache
            free = powers[1:] @ (np.asarray(s, float)[:n] - s_lin[:n]) + C[1:, :, nr]
            return g, Gs, Gv, free, C
        if self.options.linearize_at == "reference":
            s_lin = ctx.equilibrium(v)
        else:
            s_lin = np.asarray(s, float)
        A, B, f, g, Gs, Gv = self._linearize(s_lin, v)
        A, B = A[:n, :n], B[:n]
        drift = f[:n] if self.options.linearize_at == "state" else np.zeros(n)
        g = g[self.active]
        Gs = Gs[self.active][:, :n]
        Gv = Gv[self.active]
        # exact ZOH over one substep of [B, drift] (the drift as a constant input)
        hs = ctx.period / self.m
        aug = np.zeros((n + nr + 1, n + nr + 1))
        aug[:n, :n], aug[:n, n:n + nr], aug[:n, n + nr] = A, B, drift
        E = scipy.linalg.expm(aug * hs)
        As, Gam = E[:n, :n], E[:n, n:]
        powers = _matrix_powers(As, self.M)
        H = powers[:-1] @ Gam                       # (M, n, nr + 1): A_s^l Gamma
        C = np.concatenate([np.zeros((1, n, nr + 1)), np.cumsum(H, axis=0)])  # C_i = sum_{l<i} H_l
        x0 = np.asarray(s, float)[:n] - s_lin[:n]
        free = powers[1:] @ x0 + C[1:, :, nr]       # (M, n): response to x0 and the drift
        self._cache = (key, s_lin, g, Gs, Gv, powers, C)
        return g, Gs, Gv, free, C

    def _hold(self) -> np.ndarray:
        """The decision that holds the current reference over the horizon, shape (nv,)."""
        return self.v if self.options.decision == "constant" else np.tile(self.v, self.N)

    def _margin_rows(self, Gs: np.ndarray, Gv: np.ndarray, C: np.ndarray) -> np.ndarray:
        """The margin rows L (M * n_c, nv): the linearized margins' dependence on the decision."""
        M, nc, nr = self.M, len(Gs), self.nr
        if self.options.decision == "constant":
            rows = np.einsum("cn,inv->icv", Gs, C[1:, :, :nr]) + Gv[None]   # (M, nc, nr)
            return rows.reshape(M * nc, nr)
        # the response at sample i to the reference of period j depends on i - j m only
        # (C[k] - C[k - m], clipped at 0): one product per lag k = 1..M, gathered per (i, j)
        k = np.arange(1, M + 1)
        lagged = C[k, :, :nr] - C[np.clip(k - self.m, 0, None), :, :nr]      # (M, n, nr)
        per_lag = np.concatenate([np.zeros((self._lag_offset + 1, nc, nr)),
                                  np.einsum("cn,inv->icv", Gs, lagged)])
        L = per_lag[self._lag_index].transpose(0, 2, 1, 3)                  # (M, nc, N, nr)
        # the margin's direct dependence on the reference applied at sample i
        L[np.arange(M), :, self._period_of, :] += Gv[None]
        return L.reshape(M * nc, nr * self.N)

    def _box(self) -> tuple[np.ndarray, np.ndarray]:
        if self._bounds is None:  # the constraint set is fixed for the governor's life
            cs = self.context.constraints
            if self.rod:  # the rod's x bounds and steady alpha interval
                (lo_x, hi_x), (lo_a, hi_a) = cs.x_vector_bounds(), cs.admissible_reference_alpha()
                self._bounds = ([lo_x, lo_a], [hi_x, hi_a])
            else:  # any other plant's bounding box of its steady set
                self._bounds = self.context.reference_box()
        lows, highs = self._bounds
        t = self.trust
        lo = [max(b, float(x) - t) for b, x in zip(lows, self.v, strict=True)]
        hi = [min(b, float(x) + t) for b, x in zip(highs, self.v, strict=True)]
        reps = self.nv // self.nr
        return np.array(lo * reps), np.array(hi * reps)

    def solve_qp(self, s: np.ndarray, target: np.ndarray) -> tuple[str, np.ndarray | None]:
        """Set up the values of this period's QP and solve it; returns (status, decision).

        Parameters
        ----------
        s
            The measured state, shape (7,).
        target
            The projected desired reference, shape (m,).

        Returns
        -------
        status : str
            OSQP's status (``"solved"`` when it, or the closed form below, found the optimum).
        decision : numpy.ndarray or None
            The first applied reference of the optimum, shape (m,); ``None`` unless solved.

        Notes
        -----
        When the unconstrained minimizer ``-P^-1 q`` satisfies every kept row and the box, it is
        the QP's unique optimum (the cost is strictly convex): it is returned without calling
        OSQP, exact where OSQP's iterates would stop within ``eps`` of it.
        """
        o = self.options
        if o.decision == "constant":
            q = -2 * self.W @ target - 2 * o.weight_rate * self.v
        else:
            q = -2 * np.tile(self.W @ target, self.N)
            q[:self.nr] -= 2 * o.weight_rate * self.v
        z = -(self._P_inv @ q)
        g, Gs, Gv, free, C = self._prediction(s)
        entry = self._cache
        if self._rows_cache is not None and self._rows_cache[0] is entry:
            # same linear model and same reference: the rows and OSQP's matrix values are unchanged
            _, L, L_hold, full, Ax = self._rows_cache
        else:
            L = np.ascontiguousarray(self._margin_rows(Gs, Gv, C))
            L_hold = L @ self._hold()
            full = np.vstack([L, np.eye(self.nv)])
            Ax = None
            if self.solver is not None:
                solver_rows = full if self._T is None else np.vstack([self._times_T(L), self._T])
                Ax = solver_rows[self._A_order[0], self._A_order[1]]
            self._rows_cache = (entry, L, L_hold, full, Ax)
        base = g[None, :] + free @ Gs.T             # (M, nc)
        rhs = (o.qp_margin - base).reshape(-1) + L_hold
        # keep holding the current reference feasible: rows that the linearized prediction
        # already breaks at the current reference are dropped (pinning v there would deadlock
        # the governor; the rollout certification, not the linear model, guards safety)
        rhs = np.where(L_hold < rhs, -np.inf, rhs)
        box_lo, box_hi = self._box()
        l = np.concatenate([rhs, box_lo])
        u = np.concatenate([np.full(len(rhs), np.inf), box_hi])
        if (z >= box_lo).all() and (z <= box_hi).all() and (L @ z >= rhs).all():
            self.last_qp = {"P": self.P, "q": q, "A": full, "l": l, "u": u, "x": z, "status": "solved",
                            "closed_form": True}
            # OSQP keeps its own last iterate as the next warm start: starting it from this optimum instead
            # (with zero multipliers) cost more iterations in the property tests
            return "solved", z[:self.nr].copy()
        if self.solver is None:
            return self._solve_daqp(q, L, rhs, box_lo, box_hi, full, l, u)
        # unpolished, the matrix values are sent every time, even unchanged: OSQP re-scales the problem
        # on a matrix update, so skipping one would move its iterates (by up to 1e-9 in the golden runs).
        # Polished answers are the exact optimum wherever the iterates stop, so an unchanged matrix is
        # not sent again (each update refactors OSQP's KKT system: about a third of its time here)
        resend = not o.polish or self._sent_rows is not self._rows_cache
        self._sent_rows = self._rows_cache
        solver_q = q if self._T is None else self._times_T(q[None])[0]
        if resend:
            self.solver.update(q=solver_q, l=l, u=u, Ax=Ax)
        else:
            self.solver.update(q=solver_q, l=l, u=u)
        res = self._osqp_solve()
        iterations, exact = int(res.info.iter), False
        if self._early_polish:
            # the constant decision, stopped early on purpose: polish from that iterate, else go on
            finite = res.x is not None and bool(np.all(np.isfinite(res.x)))
            # only an iterate stopped by the budget or converged: never one OSQP found infeasible
            stopped = res.info.status in ("solved", "maximum iterations reached")
            exact = finite and stopped and self._vertex_polish(res, q, full, l, u)
            if not exact and res.info.status != "solved":
                self.solver.update_settings(max_iter=self._max_iter)
                res = self._osqp_solve()   # warm: on from the early iterate
                self.solver.update_settings(max_iter=self.EARLY_POLISH_ITER)
                iterations += int(res.info.iter)
        finite = res.x is not None and bool(np.all(np.isfinite(res.x)))
        solved = (res.info.status == "solved" or exact) and finite
        status = "solved" if solved else res.info.status
        polish = int(res.info.status_polish)
        if solved and o.polish and not exact:
            res, exact, more = self._polish_exactly(res, q, full, l, u)
            iterations += more
            polish = int(res.info.status_polish)
        # OSQP's answer in v (its iterate in the increments is mapped back whenever finite)
        z = (res.x if self._T is None or not finite
             else np.cumsum(res.x.reshape(-1, self.nr), axis=0).reshape(-1))
        self.last_qp = {"P": self.P, "q": q, "A": full, "l": l, "u": u, "x": z, "status": status,
                        "polish": polish, "exact": exact, "iterations": iterations}
        if not solved:
            return status, None
        self.solver.warm_start(x=res.x)
        return "solved", np.asarray(z[:self.nr], float)

    def _osqp_solve(self) -> Any:
        """``self.solver.solve()``, with OSQP's polishing message kept off the terminal.

        OSQP prints "Polishing not needed - no active set detected at optimal point" (through Python's
        ``sys.stdout``) even with ``verbose = False``; when its own polishing is on (the sequence
        decision) the solve runs with ``sys.stdout`` discarding (a context manager: about 1 us).
        """
        if not self._quiet:
            return self.solver.solve(raise_error=False)
        with _c_stdout_silenced():
            return self.solver.solve(raise_error=False)

    ADAPTIVE_RHO_INTERVAL = 25
    """ADMM iterations between OSQP's rho adaptations: a fixed count, so that a run's decisions do not depend
    on the machine's speed (OSQP's default, 0, times its setup and adapts by that)."""
    EARLY_POLISH_ITER = 20
    """ADMM iterations before the constant decision's first polish (:meth:`_vertex_polish`); where that
    iterate does not give the exact optimum, ADMM goes on to ``eps`` (76 iterations a QP on mpc.toml
    before; 20 then suffice for 26 of its 28 solved QPs)."""
    POLISH_SUCCESS = 1
    """OSQP's ``info.status_polish`` when polishing solved the guessed active set with smaller residuals
    (-1: failed, 0: not performed, 2: no active constraint found in the iterate)."""
    EXACT_EPS_FLOOR = 1e-10
    """The tightest tolerance :meth:`_polish_exactly` asks of OSQP."""
    KKT_TOL = 1e-9
    """Relative tolerance of :meth:`_is_optimum`'s optimality conditions."""
    VERTEX_CANDIDATES = 12
    """Rows :meth:`_vertex_polish` tries (12 rows: 78 single rows and pairs); where the answer lies
    elsewhere it finds none, and the ADMM iterations go on."""
    _PAIRS = np.triu_indices(VERTEX_CANDIDATES, 1)

    def _polish_exactly(self, res: Any, q: np.ndarray, full: np.ndarray, l: np.ndarray,
                        u: np.ndarray) -> tuple[Any, bool, int]:
        """Continue OSQP at 100x tighter tolerances until its polished answer is the exact optimum.

        Polishing solves the ADMM iterate's guessed active set exactly and keeps the result when its
        residuals are smaller, which does not check the multipliers' signs: where the QP's rows are
        nearly parallel (one margin at constraint points a substep apart) or barely active, the guess at
        ``eps`` can hold a row that should be inactive (a "successful" polish that is not the optimum) or
        miss one (a failed polish).  Each answer is therefore checked against the QP's optimality
        conditions (:meth:`_is_optimum`); while it fails, the ADMM iterations go on, warm from where they
        stopped, at a tolerance 100x tighter, down to :data:`EXACT_EPS_FLOOR`.  Returns the last solved
        result, whether it is the exact optimum, and the extra ADMM iterations.
        """
        o = self.options
        eps, more = o.eps, 0
        exact = self._is_optimum(res, q, full, l, u) or self._vertex_polish(res, q, full, l, u)
        try:
            while not exact and eps > self.EXACT_EPS_FLOOR:
                eps = max(1e-2 * eps, self.EXACT_EPS_FLOOR)
                self.solver.update_settings(eps_abs=eps, eps_rel=eps, max_iter=self._max_iter)
                again = self._osqp_solve()  # warm: from the last ADMM iterate
                more += int(again.info.iter)
                if not (again.info.status == "solved" and again.x is not None and np.all(np.isfinite(again.x))):
                    break  # keep the last solved answer
                res = again
                exact = self._is_optimum(res, q, full, l, u) or self._vertex_polish(res, q, full, l, u)
        finally:
            if eps != o.eps:
                self.solver.update_settings(eps_abs=o.eps, eps_rel=o.eps,
                                            max_iter=self.EARLY_POLISH_ITER if self._early_polish else self._max_iter)
        return res, exact, more

    def _vertex_polish(self, res: Any, q: np.ndarray, full: np.ndarray, l: np.ndarray, u: np.ndarray) -> bool:
        """The constant decision's exact optimum from OSQP's iterate, where OSQP's own polish fails.

        In two variables the optimum is the unconstrained minimizer, the minimizer on one row, or the
        intersection of two rows; OSQP's polish fails there when its iterate marks three or more nearly
        parallel rows active (one margin at neighbouring constraint points: more active rows than
        variables, so its reduced system has no exact solution).  The candidates are the
        :data:`VERTEX_CANDIDATES` rows closest to their bound at OSQP's iterate; every single row and
        pair of them is solved in closed form (all at once), and the lowest-cost one that meets the
        optimality conditions over all rows (feasible to :data:`KKT_TOL`, multipliers >= 0) replaces
        ``res.x``.  Returns whether one did (always false for the sequence).
        """
        if self.nv != 2:
            return False
        entry = self._rows_cache
        if self._vertex_rows is None or self._vertex_rows[0] is not entry:
            # every row as G z >= h: the margin and box rows' lower bounds, then the box rows' upper ones
            G = np.vstack([full, -full[-2:]])
            self._vertex_rows = (entry, G, np.maximum(np.linalg.norm(G, axis=1), 1e-300))
        _, G, norms = self._vertex_rows
        h = np.concatenate([l, -u[-2:]])   # a dropped row's -inf bound: never a candidate, never binding
        dist = (G @ np.asarray(res.x, float) - h) / norms
        k = min(self.VERTEX_CANDIDATES, len(dist) - 1)
        near = np.argpartition(dist, k)[:k] if k < len(dist) - 1 else np.arange(len(dist))
        P, P_inv = self._P_dense, self._P_inv
        g, b = G[near], h[near]
        # one active row: z = z_u + P^-1 g lam, lam = (b - g' z_u) / (g' P^-1 g)
        z_u = -(P_inv @ q)
        Pg = g @ P_inv                                   # (k, 2): P^-1 g for each row (P symmetric)
        lam1 = (b - g @ z_u) / (g * Pg).sum(axis=1)
        Z1 = z_u[None] + lam1[:, None] * Pg
        ok1 = lam1 >= 0
        # two active rows: z from the 2x2 system, lam from P z + q = G_S' lam
        i, j = self._PAIRS if len(near) == self.VERTEX_CANDIDATES else np.triu_indices(len(near), 1)
        a, c = g[i], g[j]
        det = a[:, 0] * c[:, 1] - a[:, 1] * c[:, 0]
        good = np.abs(det) > 1e-12 * norms[near][i] * norms[near][j]   # not (nearly) dependent
        det = np.where(good, det, 1.0)
        Z2 = np.column_stack([(b[i] * c[:, 1] - b[j] * a[:, 1]) / det, (a[:, 0] * b[j] - c[:, 0] * b[i]) / det])
        w = Z2 @ P + q[None]                             # P z + q = lam_a a + lam_c c
        lam_a = (w[:, 0] * c[:, 1] - w[:, 1] * c[:, 0]) / det
        lam_c = (a[:, 0] * w[:, 1] - a[:, 1] * w[:, 0]) / det
        lam_tol = -self.KKT_TOL * (1.0 + float(np.max(np.abs(q))))
        ok2 = good & (lam_a >= lam_tol) & (lam_c >= lam_tol)
        Z = np.vstack([Z1[ok1], Z2[ok2]])
        if not len(Z):
            return False
        feasible = np.all(Z @ G.T >= h - self.KKT_TOL * self._bound_scale(l, u), axis=1)
        if not feasible.any():
            return False
        Z = Z[feasible]
        cost = 0.5 * ((Z @ P) * Z).sum(axis=1) + Z @ q
        res.x[:] = Z[int(np.argmin(cost))]  # the constant decision is v itself (no increments)
        return True

    @staticmethod
    def _bound_scale(l: np.ndarray, u: np.ndarray) -> float:
        """1 + the largest finite bound: the scale of the primal tolerances."""
        big = max(float(np.max(np.abs(l), where=np.isfinite(l), initial=0.0)),
                  float(np.max(np.abs(u), where=np.isfinite(u), initial=0.0)))
        return 1.0 + big

    def _is_optimum(self, res: Any, q: np.ndarray, full: np.ndarray, l: np.ndarray, u: np.ndarray) -> bool:
        """Whether OSQP's polished ``(x, y)`` meets the QP's optimality (KKT) conditions to :data:`KKT_TOL`.

        Checked in the decision v (OSQP's increments map back through the invertible T, and its rows'
        multipliers are the same): ``l <= A v <= u``; a row with ``y < 0`` at its lower bound and with
        ``y > 0`` at its upper one; ``P v + q + A' y = 0``.  Strict convexity makes such a point the
        unique optimum.
        """
        if int(res.info.status_polish) != self.POLISH_SUCCESS or res.y is None:
            return False
        z = res.x if self._T is None else np.cumsum(res.x.reshape(-1, self.nr), axis=0).reshape(-1)
        y = res.y
        r = full @ z
        tol = self.KKT_TOL * self._bound_scale(l, u)
        # infinite bounds compare as they should: r >= -inf, r <= inf
        if not (np.all(r >= l - tol) and np.all(r <= u + tol)):
            return False
        lower, upper = y < 0, y > 0
        if np.any(np.abs(r[lower] - l[lower]) > tol) or np.any(np.abs(u[upper] - r[upper]) > tol):
            return False  # a multiplier on a row that is not at that bound: not the optimum
        grad = self._P_dense @ z + q + y @ full
        return bool(np.max(np.abs(grad)) <= self.KKT_TOL * (1.0 + float(np.max(np.abs(q)))))

    DAQP_STATUS = {1: "solved", 2: "solved", -1: "primal infeasible", -2: "cycling", -3: "unbounded",
                   -4: "maximum iterations reached", -5: "nonconvex", -6: "overdetermined initial active set"}
    """DAQP's exit flags by name (2, optimal with soft constraints, cannot occur: none are soft)."""

    def _solve_daqp(self, q: np.ndarray, L: np.ndarray, rhs: np.ndarray, box_lo: np.ndarray, box_hi: np.ndarray,
                    full: np.ndarray, l: np.ndarray, u: np.ndarray) -> tuple[str, np.ndarray | None]:
        """DAQP on ``min 1/2 v'Pv + q'v`` s.t. ``box_lo <= v <= box_hi`` (simple bounds), ``L v >= rhs``."""
        upper = np.concatenate([box_hi, np.full(len(rhs), np.inf)])
        lower = np.concatenate([box_lo, rhs])
        # the last solved QP's multipliers set the initial active set: the active rows change little
        # from one period to the next (6.9 iterations instead of 59 on the paper's sequence QPs)
        x, flag, info = self._daqp_call(q, L, upper, lower, self._lam)
        if self._lam is not None and not (flag == 1 and np.all(np.isfinite(x))):
            x, flag, info = self._daqp_call(q, L, upper, lower, None)  # a warm start must never decide
        status = self.DAQP_STATUS.get(int(flag), f"daqp exit flag {int(flag)}")
        solved = status == "solved" and bool(np.all(np.isfinite(x)))
        self.last_qp = {"P": self.P, "q": q, "A": full, "l": l, "u": u, "x": np.asarray(x, float),
                        "status": status, "iterations": int(info["iterations"])}
        if not solved:
            return status, None
        self._lam = np.array(info["lam"], float)
        return "solved", np.asarray(x[:self.nr], float)

    def _daqp_call(self, q: np.ndarray, L: np.ndarray, upper: np.ndarray, lower: np.ndarray,
                   lam: np.ndarray | None) -> tuple[np.ndarray, int, dict]:
        """One DAQP solve, warm-started from the multipliers ``lam`` (or cold)."""
        warm = {}
        if lam is not None:
            # a multiplier on a row dropped from this QP (bound now infinite) would put a void row into
            # DAQP's initial active set, and it answers NaN then: only rows that still bind may start active
            lam = np.where(np.isfinite(np.where(lam < 0, lower, upper)), lam, 0.0)  # lam < 0: lower bound
            warm = {"dual_start": lam}
        x, _, flag, info = daqp.solve(self._P_dense, q, L, upper, lower, iter_limit=self._daqp_limit, **warm)
        return x, int(flag), info

    def _times_T(self, rows: np.ndarray) -> np.ndarray:
        """``rows @ T`` for the increments' map T, shape (k, nv): a reverse cumulative sum over the periods."""
        k, nv = rows.shape
        nr = self.nr
        # contiguous: with one reference the reversed view reshapes without a copy, its strides negative, and
        # OSQP's update reads a vector's raw buffer forwards (past the end: valgrind's invalid reads)
        return np.ascontiguousarray(rows.reshape(k, nv // nr, nr)[:, ::-1].cumsum(axis=1)[:, ::-1].reshape(k, nv))

    # interface ---------------------------------------------------------------
    def _reset(self, t0: float, s0: np.ndarray, r: np.ndarray, start: Any) -> None:
        self.trust = self.options.trust_region
        self._lam = None  # a new run starts DAQP cold, as a freshly built governor does

    def _update(self, t: float, s: np.ndarray, target: np.ndarray) -> UpdateInfo:
        status, cand = self.solve_qp(s, target)
        if cand is None:
            self.trust = max(0.5 * self.trust, 1e-3)
            return UpdateInfo(rollouts=0, status=Status.HOLD, events=(Event.QP_UNSOLVED,), detail=status)
        tol = self.AT_OPTIMUM_TOL
        if self.solver is not None and not self.last_qp.get("closed_form") and not self.last_qp.get("exact"):
            # an OSQP answer this close to the current reference is within the solver's tolerance, not a
            # decision (certifying it would cost a rollout per update near the target); capped by the
            # trust region, so that an eps above it cannot hold every move
            tol = max(tol, min(self.options.eps, 0.1 * self.trust))
        if np.max(np.abs(cand - self.v)) < tol:
            # nothing to move: the current reference is admissible by induction
            return UpdateInfo(rollouts=0, status=Status.AT_OPTIMUM)
        if self.context.admissible(s, cand):
            self.v = cand
            self.trust = min(self.options.trust_region, 1.5 * self.trust)
            return UpdateInfo(rollouts=1)
        self.trust = max(0.5 * self.trust, 1e-3)
        # one more certified try, halfway: the linear model is better for the shorter move
        half = 0.5 * (self.v + cand)
        if self.context.admissible(s, half):
            self.v = half
            return UpdateInfo(rollouts=2, events=(Event.REJECTED_REFERENCE,), detail="halfway")
        return UpdateInfo(rollouts=2, status=Status.HOLD, events=(Event.REJECTED_REFERENCE,),
                          detail="certification failed")


class _Discard(io.TextIOBase):
    """A text stream that drops what is written to it."""

    def write(self, text: str) -> int:
        return len(text)


@contextlib.contextmanager
def _c_stdout_silenced() -> Iterator[None]:
    """OSQP's messages dropped for the duration: its extension prints through Python's ``sys.stdout``."""
    with contextlib.redirect_stdout(_Discard()):
        yield


def _matrix_powers(A: np.ndarray, m: int) -> np.ndarray:
    """``A^0 .. A^m``, shape (m + 1, n, n), by doubling: log2(m) batched products instead of m."""
    out = np.empty((m + 1, *A.shape))
    out[0] = np.eye(A.shape[0])
    out[1] = A
    have = 1
    while have < m:
        take = min(have, m - have)
        out[have + 1: have + 1 + take] = out[1: 1 + take] @ out[have]
        have += take
    return out


def qp_reference_solution(qp: dict[str, Any]) -> np.ndarray:
    """Solve a stored QP (``MpcGovernor.last_qp``) with cvxpy and Clarabel, for cross-checks."""
    import cvxpy as cp  # lazy: cvxpy takes about 0.9 s to import, and only the cross-checks use it

    P = qp["P"].toarray()
    P = P + np.triu(P, 1).T
    z = cp.Variable(len(qp["q"]))
    A = np.asarray(qp["A"])
    finite_u = np.isfinite(qp["u"])
    cons = [A @ z >= qp["l"], A[finite_u] @ z <= qp["u"][finite_u]]
    prob = cp.Problem(cp.Minimize(0.5 * cp.quad_form(z, cp.psd_wrap(P)) + qp["q"] @ z), cons)
    prob.solve(solver=cp.CLARABEL)
    if prob.status != "optimal":
        raise RuntimeError(f"cvxpy/Clarabel: {prob.status}")
    return np.asarray(z.value)


