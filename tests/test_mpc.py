"""The MPC governor: QP cross-check with cvxpy for both solvers, forced solver failure, options, the paper case."""

import numpy as np
import pytest
from judge import assert_independently_safe

from coopctl.config import load_experiment, parse_experiment
from coopctl.metrics import compute_metrics
from coopctl.simulation import build_governor, simulate
from coopctl.spec import ConfigError
from governors.mpc import qp_reference_solution


@pytest.mark.parametrize(("table", "pattern"), [
    ({"weight_x": 0.0}, r"governor\.mpc\.weight_x.*\(0, inf\)"),
    ({"weight_alpha": -1.0}, r"governor\.mpc\.weight_alpha"),
    ({"weight_rate": -0.1}, r"governor\.mpc\.weight_rate"),
    ({"linearize_at": "origin"}, r"governor\.mpc\.linearize_at.*'reference', 'state'"),
    ({"decision": "tree"}, r"governor\.mpc\.decision.*'constant', 'sequence'"),
    ({"qp_solver": "quadprog"}, r"governor\.mpc\.qp_solver.*'daqp', 'osqp'"),
    ({"constraint_substeps": 0}, r"governor\.mpc\.constraint_substeps"),
    ({"horizon": 0.0}, r"governor\.mpc\.horizon"),
])
def test_bad_options(table, pattern):
    with pytest.raises(ConfigError, match=pattern):
        parse_experiment({"governor": {"kind": "mpc", "mpc": table}})


def test_horizon_shorter_than_one_period(paper_dir):
    with pytest.raises(ConfigError, match="shorter than one governor period"):  # at parse time (issue 11)
        load_experiment(paper_dir / "mpc.toml", ["governor.mpc.horizon=0.1"])


def test_paper_case(paper_dir):
    traj = simulate(load_experiment(paper_dir / "mpc.toml"))
    m = compute_metrics(traj)
    assert not m["constraint_violated"] and not m["fell"]
    assert_independently_safe(traj)
    assert abs(m["final_alpha"] - 3 * np.pi / 4) < 0.01 and abs(m["final_x"] - 0.5) < 0.01
    assert m["governor_rollouts_max"] <= 2  # the certification, and one halfway retry after a rejection
    # the counts against the update records: a rejection is exactly an update that needed the second
    # (halfway) rollout; the QP solves at every update of the paper case
    assert m["rejected_references"] == sum(1 for u in traj.updates if u[2] == 2)
    assert m["qp_unsolved_events"] == 0 == sum(1 for u in traj.updates if u[2] == 0 and u[3].startswith("hold"))
    # a reference the governor applies changes only at updates, and only to a certified one
    moved = np.flatnonzero(np.any(np.diff(traj.applied, axis=0) != 0, axis=1)) + 1
    switches = {round(u[0], 9) for u in traj.updates if u[2] > 0}
    assert {round(t, 9) for t in traj.t[moved - 1]} <= switches


def test_every_rejection_is_counted(paper_dir, monkeypatch):
    """Certification rejects everything: v0 held throughout, and every update that reached the
    certification (all but QP holds and 'at optimum') counts one rejected reference."""
    exp = load_experiment(paper_dir / "mpc.toml", ["simulation.duration=2.0"])
    gov = build_governor(exp)
    real_reset = gov.reset

    def reset(t0, s0, r):
        v0 = real_reset(t0, s0, r)  # the start is admissible; from then on nothing is
        monkeypatch.setattr(gov.context, "admissible", lambda s, v: False)
        return v0

    gov.reset = reset
    traj = simulate(exp, governor=gov)
    m = compute_metrics(traj)
    assert np.all(traj.applied == traj.applied[0])
    certified = [u for u in traj.updates if u[2] > 0]
    assert len(certified) == m["rejected_references"] == m["governor_updates"] == 9


SOLVERS = ["governor.mpc.qp_solver='daqp'", "governor.mpc.qp_solver='osqp'"]


@pytest.mark.parametrize("solver", SOLVERS, ids=["daqp", "osqp"])
@pytest.mark.parametrize("sets", [[], ["governor.mpc.decision='sequence'", "governor.mpc.linearize_at='state'"]],
                         ids=["constant", "sequence"])
def test_qp_agrees_with_cvxpy_clarabel(paper_dir, sets, solver):
    """Away from the target the QP's box binds (the unconstrained minimizer is infeasible), so the
    solver, not the closed form, answers: its optimum agrees with cvxpy/Clarabel's."""
    exp = load_experiment(paper_dir / "mpc.toml", ["governor.mpc.eps=1e-8", "governor.mpc.max_iter=100000",
                                                   solver, *sets])
    gov = build_governor(exp)
    s = exp.initial.vector()
    gov.reset(0.0, s, exp.reference.vector())
    status, _ = gov.solve_qp(s, exp.reference.vector())
    assert status == "solved"
    qp = gov.last_qp
    assert not qp.get("closed_form")
    z = qp_reference_solution(qp)
    assert np.allclose(qp["x"], z, atol=1e-4)


@pytest.mark.parametrize("solver", SOLVERS, ids=["daqp", "osqp"])
def test_forced_solver_failure_never_applies_an_unchecked_reference(paper_dir, solver):
    """One iteration allowed: every QP that needs the solver stops unsolved, and the reference is held."""
    exp = load_experiment(paper_dir / "mpc.toml", ["governor.mpc.max_iter=1", "simulation.duration=4.0", solver])
    traj = simulate(exp)
    m = compute_metrics(traj)
    assert m["qp_unsolved_events"] == m["governor_updates"]
    assert np.all(traj.applied == traj.applied[0])  # v0 held throughout
    assert not m["constraint_violated"]


def test_rejected_reference_keeps_previous(paper_dir, monkeypatch):
    exp = load_experiment(paper_dir / "mpc.toml", ["simulation.duration=2.0"])
    gov = build_governor(exp)
    s = exp.initial.vector()
    v0 = gov.reset(0.0, s, exp.reference.vector())
    monkeypatch.setattr(gov.context, "admissible", lambda s, v: False)  # certification rejects everything
    v, info = gov.update(0.2, s, exp.reference.vector())
    assert np.array_equal(v, v0) and "rejected_reference" in info.events


def test_linear_prediction_follows_the_nonlinear_rollout(paper_dir):
    """The QP's prediction (linearized at the moving state, drift included, exact ZOH) against the nonlinear
    rollout of the same loop over the first sample (0.1 s): x, x_dot, alpha, alpha_dot agree to 3e-3 (beta
    is left out, and later samples drift apart: the nonlinear torque saturates at tau_max, the linear model
    does not)."""
    exp = load_experiment(paper_dir / "mpc.toml", ["governor.mpc.decision='sequence'",
                                                   "governor.mpc.linearize_at='state'"])
    gov = build_governor(exp)
    s = exp.initial.vector().copy()
    gov.reset(0.0, s, exp.reference.vector())
    s[1], s[3] = 0.1, 0.2  # moving: x_dot = 0.1 m/s, alpha_dot = 0.2 rad/s
    _, _, _, free, _ = gov._prediction(s)
    steps = int(round(exp.governor.period / gov.m / gov.context.prediction_step))
    res = gov.context.predict(s, gov.v, record=True, stop_on_violation=False, steps=steps)
    assert np.allclose(s[:4] + free[0][:4], res.states[steps - 1][:4], atol=3e-3)


@pytest.mark.parametrize("decision", ["constant", "sequence"])
def test_qp_rows_at_the_held_reference_are_the_equilibrium_margins(paper_dir, decision):
    """At rest at the equilibrium of the current reference the linearized loop stays there, so each
    margin row of the QP, evaluated at the decision that holds v, is that margin at the state (from
    the compiled margins, not the QP's code) less qp_margin, at every constraint point."""
    exp = load_experiment(paper_dir / "mpc.toml", [f"governor.mpc.decision='{decision}'"])
    gov = build_governor(exp)
    s = exp.initial.vector()
    v0 = gov.reset(0.0, s, exp.reference.vector())
    gov.solve_qp(s, exp.reference.vector())
    qp = gov.last_qp
    n_rows = len(qp["l"]) - gov.nv
    hold = v0 if decision == "constant" else np.tile(v0, gov.N)
    got = np.asarray(qp["A"])[:n_rows] @ hold - qp["l"][:n_rows]
    g = gov.context.linear.linearize(s, v0)[3][gov.active]
    want = np.tile(g - gov.options.qp_margin, gov.M)
    kept = np.isfinite(qp["l"][:n_rows])
    assert kept.all()  # nothing is dropped at an admissible rest
    np.testing.assert_allclose(got[kept], want[kept], rtol=0, atol=1e-9)


@pytest.mark.parametrize("solver", ["daqp", "osqp"])
@pytest.mark.parametrize("answer", ["nan_in_part", "unsolved_but_finite"])
def test_qp_answer_is_applied_only_if_solved_and_finite(paper_dir, monkeypatch, answer, solver):
    """The solver reporting "solved" with a partly non-finite answer, or another status with a finite one:
    the reference is held and the event recorded."""
    from types import SimpleNamespace

    import governors.mpc

    exp = load_experiment(paper_dir / "mpc.toml", ["simulation.duration=2.0", f"governor.mpc.qp_solver='{solver}'"])
    gov = build_governor(exp)
    s = exp.initial.vector()
    v0 = gov.reset(0.0, s, exp.reference.vector())
    x = np.tile(v0 + 0.01, gov.nv // 2)
    solved = answer == "nan_in_part"
    if solved:
        x[1] = np.nan  # every entry must be checked, not just one
    if solver == "osqp":
        status = "solved" if solved else "primal infeasible"
        monkeypatch.setattr(gov.solver, "solve",
                            lambda raise_error=False: SimpleNamespace(
                                info=SimpleNamespace(status=status, iter=1, status_polish=0), x=x, y=None))
    else:
        flag = 1 if solved else -1
        monkeypatch.setattr(governors.mpc.daqp, "solve",
                            lambda *a, **k: (x, 0.0, flag, {"iterations": 1, "lam": np.zeros(len(a[3]))}))
    v, info = gov.update(0.2, s, exp.reference.vector())
    assert np.array_equal(v, v0) and "qp_unsolved" in info.events and info.status == "hold"


SEQUENCE = ("governor.mpc.decision='sequence'", "governor.mpc.linearize_at='state'")


@pytest.mark.parametrize("decision", [(), SEQUENCE], ids=["constant", "sequence"])
@pytest.mark.parametrize("sets", [
    # eps above the trust region: a hold threshold of eps would hold every move (trust <= 0.01 < eps)
    ("governor.mpc.eps=0.05", "governor.mpc.trust_region=0.01", "simulation.duration=80.0"),
    # a heavy rate penalty: the closed-form optimum's steps near the target are far below eps
    ("governor.mpc.weight_rate=10.0", "governor.mpc.eps=1e-3", "simulation.duration=40.0"),
], ids=["eps_above_trust", "heavy_rate_weight"])
def test_small_moves_still_reach_the_target(paper_dir, decision, sets):
    """Moves below OSQP's eps hold the reference only for OSQP's answers and below a tenth of the trust
    region: the governor reaches the target, not a band of width eps around it."""
    traj = simulate(load_experiment(paper_dir / "rg.toml", ["governor.kind='mpc'", "governor.mpc.qp_solver='osqp'",
                                                            *decision, *sets]))
    m = compute_metrics(traj)
    assert not m["violated"] and not m["fell"]
    assert abs(m["final_error_x"]) < 1e-4 and abs(m["final_error_alpha"]) < 1e-4
    assert_independently_safe(traj)


def test_daqp_warm_start_clears_dropped_rows_and_retries_cold(paper_dir, monkeypatch):
    """A multiplier on a row dropped from the next QP (its bound now infinite) is cleared before DAQP starts
    from it, and a warm solve that fails is repeated cold: the answer is the cold solve's either way."""
    import governors.mpc

    exp = load_experiment(paper_dir / "mpc.toml", [*SEQUENCE, "simulation.duration=2.0",
                                                   "governor.mpc.qp_solver='daqp'"])
    gov = build_governor(exp)
    s = exp.initial.vector()
    gov.reset(0.0, s, exp.reference.vector())
    gov.solve_qp(s, exp.reference.vector())
    qp = gov.last_qp
    nv = gov.nv
    L, lower_rows = np.asarray(qp["A"])[:-nv], np.array(qp["l"][:-nv])
    q, box_lo, box_hi = qp["q"], qp["l"][-nv:], qp["u"][-nv:]
    upper = np.concatenate([box_hi, np.full(len(lower_rows), np.inf)])
    cold, flag, _ = gov._daqp_call(q, L, upper, np.concatenate([box_lo, lower_rows]), None)
    assert flag == 1
    # a warm start naming row 0 as active at its lower bound, with row 0 then dropped
    lam = np.zeros(nv + len(lower_rows))
    lam[nv] = -1.0
    dropped = lower_rows.copy()
    dropped[0] = -np.inf
    lower = np.concatenate([box_lo, dropped])
    seen = []
    real = governors.mpc.daqp.solve
    monkeypatch.setattr(governors.mpc.daqp, "solve", lambda *a, **k: seen.append(k.get("dual_start")) or real(*a, **k))
    x_warm, flag, _ = gov._daqp_call(q, L, upper, lower, lam)
    assert flag == 1 and np.all(np.isfinite(x_warm))
    assert seen[-1][nv] == 0.0  # the dropped row's multiplier was cleared
    x_cold, _, _ = gov._daqp_call(q, L, upper, lower, None)
    np.testing.assert_allclose(x_warm, x_cold, atol=1e-9)
    # a warm solve that answers NaN is repeated cold
    calls = []

    def flaky(*a, **k):
        calls.append("warm" if "dual_start" in k else "cold")
        x, f, flag, info = real(*a, **k)
        return (np.full_like(x, np.nan), f, 1, info) if "dual_start" in k else (x, f, flag, info)

    monkeypatch.setattr(governors.mpc.daqp, "solve", flaky)
    gov._lam = np.zeros(nv + len(lower_rows))
    status, first = gov.solve_qp(s, exp.reference.vector())
    assert not gov.last_qp.get("closed_form")  # away from the target the box binds: DAQP answers
    assert calls == ["warm", "cold"] and status == "solved" and np.all(np.isfinite(first))
    # and a reset starts the next run cold
    gov.reset(0.0, s, exp.reference.vector())
    assert gov._lam is None


# --- issue 31: OSQP, the default again, polished to the exact optimum ----------------------------------

SUITE_SCENARIOS = [   # tests/test_governors.py's scenarios on the RG case
    ("controller.thrust_law='feedforward'",), ("controller.thrust_law='nominal'",),
    ("reference.alpha=0.7853981633974483", "simulation.duration=60.0"),
    ("reference.x=5.0", "simulation.duration=60.0"),
    ("reference.x=-3.0", "reference.alpha=1.0", "simulation.duration=60.0"),
    ("reference.alpha=2.6",), ("reference.alpha=0.3",),
]


def test_osqp_is_the_default(paper_dir):
    opts = build_governor(load_experiment(paper_dir / "rg.toml", ["governor.kind='mpc'"])).options
    assert opts.qp_solver == "osqp" and opts.polish


@pytest.mark.parametrize("decision", [(), SEQUENCE], ids=["constant", "sequence"])
def test_polished_osqp_equals_the_exact_optimum_over_the_suite(paper_dir, monkeypatch, decision):
    """Every QP the polished OSQP answers over the governor suite's MPC scenarios is the exact optimum:
    it meets the optimality conditions (``exact``), and equals DAQP's answer to the same QP to 1e-6.

    DAQP is asked with ``primal_tol = 1e-12``: at its default (1e-6) it accepts rows broken by up to 1e-6,
    and where rows are nearly parallel (one margin at neighbouring constraint points) that moves its
    answer by up to 1.2e-4 from the exact optimum (measured over this suite); the polished OSQP answers are
    feasible to 1e-9.  Measured: 1,121 solver QPs, largest difference 6.2e-7."""
    import daqp

    import governors.mpc

    seen, worst = [], [0.0]
    real = governors.mpc.MpcGovernor.solve_qp

    def checked(self, s, target):
        status, first = real(self, s, target)
        qp = self.last_qp
        if status == "solved" and not qp.get("closed_form"):
            nv = self.nv
            A = np.asarray(qp["A"])
            upper = np.concatenate([qp["u"][-nv:], np.full(len(A) - nv, np.inf)])
            lower = np.concatenate([qp["l"][-nv:], qp["l"][:-nv]])
            x, _, flag, _ = daqp.solve(self._P_dense, qp["q"], A[:-nv], upper, lower, primal_tol=1e-12)
            assert flag == 1
            seen.append(bool(qp["exact"]))
            worst[0] = max(worst[0], float(np.max(np.abs(qp["x"] - x))))
        return status, first

    monkeypatch.setattr(governors.mpc.MpcGovernor, "solve_qp", checked)
    for sets in SUITE_SCENARIOS:
        simulate(load_experiment(paper_dir / "rg.toml", ["governor.kind='mpc'", *decision, *sets]))
    assert len(seen) > 400 and all(seen)   # every solver QP of the suite, each one exact
    assert worst[0] < 1e-6, worst[0]


def test_polished_osqp_and_daqp_take_the_same_decisions(paper_dir):
    """The paper's MPC case on both solvers: the same updates, references within 1e-9, the exact QP's
    settling time (11.215 s; OSQP unpolished at eps 1e-4 stops at 10.955 s, its rho adapted every 25 iterations:
    10.97 s under OSQP's default interval, which is set from the measured setup time)."""
    runs = {s: simulate(load_experiment(paper_dir / "mpc.toml", [f"governor.mpc.qp_solver='{s}'"]))
            for s in ("osqp", "daqp")}
    a, b = runs["osqp"], runs["daqp"]
    assert [u[2:4] for u in a.updates] == [u[2:4] for u in b.updates]
    np.testing.assert_allclose(a.applied, b.applied, rtol=0, atol=1e-9)
    assert compute_metrics(a)["settling_time"] == pytest.approx(11.215, abs=1e-9)
    unpolished = simulate(load_experiment(paper_dir / "mpc.toml", ["governor.mpc.polish=false"]))
    assert compute_metrics(unpolished)["settling_time"] == pytest.approx(10.955, abs=0.01)


def test_osqp_prints_nothing(paper_dir, capfd):
    """OSQP's C code prints "Polishing not needed ..." on standard output even with verbose = False (twice in
    this run before it was silenced); a run's output is coopctl's alone."""
    simulate(load_experiment(paper_dir / "rg.toml", ["governor.kind='mpc'", *SEQUENCE, "reference.alpha=2.6"]))
    assert capfd.readouterr().out == ""
