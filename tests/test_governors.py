"""Every registered governor keeps the constraint set on the fine grid (one parametrized suite)."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from judge import alpha_bounds, apparent_mass, assert_independently_safe, independent_margins

from coopctl.config import load_experiment
from coopctl.metrics import compute_metrics
from coopctl.plants.rod.constraints import ConstraintSet
from coopctl.plants.rod.equilibria import equilibrium_state
from coopctl.simulation import build_governor, simulate
from governors import REGISTRY, Governor, GovernorError, UpdateInfo, register, resolve_kind
from governors.base import GovernorContext
from governors.bisection import BisectionRG


def _configs():
    """(id, --set list) for every registered governor and each of its declared variants (on the rod: the governors
    for linear plants only, ``linear_only``, run their suite on linear plants, tests/test_oinf.py)."""
    out = []
    for kind in sorted(k for k in REGISTRY if k != "none" and not REGISTRY[k].linear_only):
        for variant in REGISTRY[kind].variants:
            sets = [f"governor.kind={kind!r}"] + [f"governor.{kind}.{k}={v!r}" for k, v in variant.items()]
            out.append(pytest.param(sets, id="-".join([kind, *map(str, variant.values())])))
    return out


GOVERNED = _configs()


def run(paper_dir, config, *sets):
    exp = load_experiment(paper_dir / "rg.toml", [*config, *sets])
    traj = simulate(exp)
    return traj, compute_metrics(traj)


def assert_safe(traj, m):
    """No constraint of the set violated on any fine-grid step or at a switch, no fall: judged twice, by
    the library's margins and metrics and by the test's own arithmetic from the recorded signals
    (tests/judge.py: closed-form alpha bounds, f_t recomputed from the outer-loop law, saturations)."""
    margins = np.vstack([traj.margins, traj.switch_margins])
    enabled = margins < 500
    assert np.all(margins[enabled] >= 0.0), margins[enabled].min()
    assert not m["fell"] and not m["violated"] and not m["constraint_violated"]
    assert_independently_safe(traj)


@pytest.mark.parametrize("kind", GOVERNED)
@pytest.mark.parametrize("law", ["feedforward", "nominal"])
def test_paper_rg_case(paper_dir, kind, law):
    if law == "nominal" and "governor.erg.dsm='lyapunov'" in kind:
        # the nominal law's linearization is unstable near alpha = pi/2: no Lyapunov P exists there
        with pytest.raises(GovernorError, match="not a Lyapunov matrix"):
            run(paper_dir, kind, f"controller.thrust_law={law!r}")
        return
    traj, m = run(paper_dir, kind, f"controller.thrust_law={law!r}")
    assert_safe(traj, m)
    assert m["max_alpha"] < m["alpha_max"]
    assert m["projected_reference_events"] == 0  # 3 pi / 4 is admissible: nothing to project
    assert abs(m["final_alpha"] - 3 * math.pi / 4) < 0.01
    assert abs(m["final_x"] - 0.5) < 0.01


def test_none_fails_the_rg_case(paper_dir):
    traj, m = run(paper_dir, ["governor.kind='none'"])
    assert m["fell"] and m["constraint_violated"]
    judged = independent_margins(traj)
    assert judged["alpha_upper"] < 0 and judged["tangential_force"] < 0
    assert not m["success"]


@pytest.mark.parametrize("kind", GOVERNED)
@pytest.mark.parametrize("sets", [
    ("reference.alpha=0.7853981633974483",),               # alpha_min side
    ("reference.x=5.0",),                                   # large step in x
    ("reference.x=-3.0", "reference.alpha=1.0"),
])
def test_scenarios(paper_dir, kind, sets):
    # 60 s: a 5 m step takes the Lyapunov ERG about 33 s
    traj, m = run(paper_dir, kind, *sets, "simulation.duration=60.0")
    assert_safe(traj, m)
    assert abs(m["final_error_alpha"]) < 0.01 and abs(m["final_error_x"]) < 0.01


@pytest.mark.parametrize("kind", GOVERNED)
@pytest.mark.parametrize("alpha_d", [2.6, 0.3])
def test_unreachable_reference_is_projected(paper_dir, kind, alpha_d):
    traj, m = run(paper_dir, kind, f"reference.alpha={alpha_d}")
    assert_safe(traj, m)
    exp = traj.experiment
    # the steady-state admissible interval from its closed forms: alpha within the tightened attainable
    # interval and the equilibrium f_t = M_a L g cos(alpha) within (1 - tangential_margin) T_max L
    p, cfg = exp.model, exp.constraints
    lo, hi = alpha_bounds(p, cfg.alpha_margin)
    c = min(1.0, (1 - cfg.tangential_margin) * p.T_max * p.L / (apparent_mass(p) * p.L * p.g))
    lo, hi = max(lo, math.acos(c)), min(hi, math.acos(-c))
    edge = hi if alpha_d > hi else lo
    # each governor's documented inset of a projected reference (an option, not a derived value):
    # none for the bisection, the ERG's repulsion zone ``influence``; the MPC's QP tightening
    # ``qp_margin`` leaves v "about" 2 qp_margin inside, so for it only a band [edge - 2 qp_margin, edge]
    opts = build_governor(exp).options
    final_inset = (hi - m["final_alpha"]) if edge == hi else (m["final_alpha"] - lo)
    assert final_inset >= 0  # never outside the steady-state admissible set ...
    if exp.governor.kind == "mpc":
        assert final_inset < 2 * opts.qp_margin + 0.01  # ... and at its edge
    else:
        inset = opts.influence if exp.governor.kind == "erg" else 0.0
        assert abs(final_inset - inset) < 0.01  # ... and at its edge, less the inset
    # the desired reference lies outside the set: every update projects it
    assert m["projected_reference_events"] == m["governor_updates"] == len(traj.updates)


@pytest.mark.parametrize("kind", GOVERNED)
@given(alpha0=st.floats(0.0, 1.0), alpha_d=st.floats(0.0, math.pi), x_d=st.floats(-2.0, 2.0))
def test_property_admissible_equilibria(paper_dir, kind, alpha0, alpha_d, x_d):
    """From any admissible equilibrium at rest, any desired alpha in [0, pi]: no violation, no fall."""
    base = load_experiment(paper_dir / "rg.toml", kind)
    lo, hi = ConstraintSet.build(base.constraints, base.model).admissible_reference_alpha()
    a0 = lo + 2e-3 + alpha0 * (hi - lo - 4e-3)
    s0 = equilibrium_state(np.array([0.0, a0]), base.model, base.controller)
    sets = [*kind, f"initial.alpha={a0}", f"initial.beta={s0[4]}",
            f"reference.alpha={alpha_d}", f"reference.x={x_d}", "simulation.duration=12.0"]
    traj = simulate(load_experiment(paper_dir / "rg.toml", sets))
    assert_safe(traj, compute_metrics(traj))


@pytest.mark.parametrize("alpha_d", [2.6, 0.3])
def test_alpha_margin_alone_is_enforced(paper_dir, alpha_d):
    """With the tangential bound off, the alpha bounds bind: the rod stays alpha_margin = 0.02 rad inside
    the attainable interval (closed form, judged independently) and ends at that edge."""
    traj, m = run(paper_dir, ["governor.kind='bisection'"], "constraints.tangential_force=false",
                  f"reference.alpha={alpha_d}")
    assert_safe(traj, m)
    lo, hi = alpha_bounds(traj.experiment.model, 0.02)
    edge = hi if alpha_d > hi else lo
    assert abs(m["final_alpha"] - edge) < 0.01


def test_tangential_bound_alone_is_enforced(paper_dir):
    """With the alpha bounds off, the f_t bound alone binds: |f_t| <= 0.98 T_max L judged independently, and
    the rod ends where the equilibrium f_t = M_a L g cos(alpha) meets it."""
    traj, m = run(paper_dir, ["governor.kind='bisection'"], "constraints.alpha_bounds=false", "reference.alpha=2.6")
    assert_safe(traj, m)
    p = traj.experiment.model
    edge = math.acos(-0.98 * p.T_max * p.L / (apparent_mass(p) * p.L * p.g))
    assert abs(m["final_alpha"] - edge) < 0.01


def test_x_bounds_are_enforced(paper_dir):
    """x bounds on, a desired x beyond x_max: x never above it (judged independently) and ends at it."""
    traj, m = run(paper_dir, ["governor.kind='bisection'"], "constraints.x_bounds=true", "constraints.x_max=1.0",
                  "reference.x=3.0", "simulation.duration=20.0")
    assert_safe(traj, m)
    assert "x_upper" in independent_margins(traj)
    assert abs(m["final_x"] - 1.0) < 0.01


def test_input_requests_are_enforced(paper_dir):
    """The unsaturated requests kept within the saturations (1), from an equilibrium start: the torque and
    force requests recomputed by the judge stay within tau_max and F_max, and the reference is reached."""
    sets = ("constraints.input_requests=true", "initial.alpha=2.0", "initial.at_equilibrium=true",
            "reference.alpha=2.2", "reference.x=0.5")
    traj, m = run(paper_dir, ["governor.kind='bisection'"], "governor.terminal_condition=false", *sets)
    assert_safe(traj, m)
    assert {"torque_request", "force_request"} <= set(independent_margins(traj))
    assert abs(m["final_alpha"] - 2.2) < 0.01 and abs(m["final_x"] - 0.5) < 0.01
    # with the terminal condition too: under A'P + PA = -I no certificate was set up here (the governor
    # held its start); the modal P's is, and the reference is reached
    traj, m = run(paper_dir, ["governor.kind='bisection'"], *sets)
    assert_safe(traj, m)
    assert abs(m["final_alpha"] - 2.2) < 0.01 and abs(m["final_x"] - 0.5) < 0.01


def test_margin_prevents_creep_and_stall(paper_dir):
    """Without margins the loop creeps to alpha_max and stalls there; the default margins prevent it."""
    bisection = ["governor.kind='bisection'"]
    _, bare = run(paper_dir, bisection, "constraints.alpha_margin=0.0", "constraints.tangential_force=false")
    assert abs(bare["final_alpha"] - bare["alpha_max"]) < 1e-3   # stalled at alpha_max ...
    assert bare["settling_time"] is None                           # ... never reaching 3 pi / 4
    _, default = run(paper_dir, bisection)
    assert default["settling_time"] is not None and default["settling_time"] < 30.0


def test_inadmissible_start_is_refused(paper_dir):
    exp = load_experiment(paper_dir / "rg.toml", ["initial.alpha=2.5", "initial.beta=2.5"])
    with pytest.raises(GovernorError, match="not admissible"):
        simulate(exp)


def test_update_times_follow_the_period(paper_dir):
    """One update per period after the start: t = 0.2 k for k = 1 .. 30 / 0.2 - 1 (from the setup)."""
    traj, m = run(paper_dir, ["governor.kind='bisection'"])
    times = np.array([u[0] for u in traj.updates])
    assert np.allclose(times, 0.2 * np.arange(1, 150), rtol=0, atol=1e-9)
    assert m["governor_updates"] == len(times)
    assert m["success"] and m["settled_on_target"]  # safe and at the target: what the sweeps count
    # the smallest margins metrics.json reports: exactly the enabled constraints, each equal to the
    # judge's own (alpha margins in rad; the f_t margin relative to its bound)
    own = independent_margins(traj)
    assert set(m["min_margins"]) == {"alpha_upper", "alpha_lower", "tangential_force"} == set(own)
    p = traj.experiment.model
    assert m["min_margins"]["alpha_upper"] == pytest.approx(own["alpha_upper"], abs=1e-9)
    assert m["min_margins"]["alpha_lower"] == pytest.approx(own["alpha_lower"], abs=1e-9)
    assert m["min_margins"]["tangential_force"] == pytest.approx(own["tangential_force"] / (0.98 * p.T_max * p.L),
                                                               abs=1e-9)


def test_forced_hold_count_is_known_from_the_setup(paper_dir):
    """The prediction finds nothing admissible (not even the current v) during updates 10 .. 19 only:
    exactly 10 holds, the applied reference frozen over them, and the metric counts exactly those."""
    exp = load_experiment(paper_dir / "rg.toml")
    gov = build_governor(exp)
    calls = {"n": 0}
    real_update, real_admissible = gov.update, gov.context.admissible

    def update(t, s, r):
        calls["n"] += 1
        return real_update(t, s, r)

    gov.update = update
    gov.context.admissible = lambda s, v: False if 10 <= calls["n"] <= 19 else real_admissible(s, v)
    traj = simulate(exp, governor=gov)
    m = compute_metrics(traj)
    holds = [i for i, u in enumerate(traj.updates, start=1) if "inadmissible_hold" in u[4]]
    assert holds == list(range(10, 20))
    assert m["inadmissible_events"] == 10
    # v held from the update before the window to its end
    h = exp.fine_step
    k0, k1 = int(round(traj.updates[8][0] / h)), int(round(traj.updates[19][0] / h))
    assert np.all(traj.applied[k0 + 1:k1 + 1] == traj.applied[k0 + 1])


@pytest.mark.parametrize("path", ["compiled", "callback", "oracle"])
def test_a_repeated_hold_costs_two_rollouts(paper_dir, path):
    """rg.toml holds (c = 0) at a run of updates from 0.8 s on: after a hold, the next update tries the
    geometric bracket's smallest step first, and when that is rejected it holds at once (that step, then
    v itself: two rollouts, not three).  The same through the compiled check, a Python check called back,
    and the Python oracle of the search."""
    from oracles.bisection import PythonSearchRG

    exp = load_experiment(paper_dir / "rg.toml")
    gov = build_governor(exp)
    if path == "callback":
        gov = _Delegating(gov.context, gov.options)
    elif path == "oracle":
        gov = PythonSearchRG(gov.context, gov.options)
    cs = []
    real = gov._update

    def update(t, s, target):
        info = real(t, s, target)
        cs.append((info.extra["c"], info.rollouts))
        return info

    gov._update = update
    simulate(exp, governor=gov)
    after_hold = [(c, n) for (c0, _), (c, n) in zip(cs[:-1], cs[1:], strict=True) if c0 == 0.0]
    repeated = [n for c, n in after_hold if c == 0.0]
    assert len(repeated) >= 8 and set(repeated) == {2}, after_hold
    # a hold that ends: the smallest step accepted first, then the search as before (4 rollouts here)
    assert any(c > 0.0 for c, _ in after_hold)


class _Delegating(BisectionRG):
    """A subclass with its own check (the base class's): the search calls it back for every candidate."""

    calls = 0

    def _admissible(self, s, v):
        type(self).calls += 1
        return super()._admissible(s, v)


def test_mismatch_hold_is_recorded(paper_dir):
    """A prediction model lighter than the plant (m_a 0.08 kg for 0.1 kg): the governor leads the rod
    past what the plant can hold and it falls to pi; from then on no reference, not even the current one,
    is admissible (a rod on the ground is outside the alpha bounds), so every later update holds."""
    traj, m = run(paper_dir, ["governor.kind='bisection'"], "governor.prediction_model.m_a=0.08")
    assert m["fell"]
    t_fall = traj.t[np.argmax(traj.states[:, 2] >= math.pi)]
    after = [u for u in traj.updates if u[0] > t_fall]
    assert after and all("inadmissible_hold" in u[4] for u in after)
    assert m["inadmissible_events"] >= len(after)
    assert independent_margins(traj)["alpha_upper"] < 0  # and the judge sees the violation too


def test_info_records_rollouts(paper_dir):
    traj, m = run(paper_dir, ["governor.kind='bisection'"])
    assert m["governor_rollouts_mean"] >= 1
    assert m["governor_update_mean_s"] > 0


class HalfwayGovernor(Governor):
    """A user governor: moves halfway to the projected reference each period (unsafe in general)."""

    name = "halfway"

    def reset(self, t0, s0, r):
        self.v = np.array([s0[0], s0[2]])
        return self.v.copy()

    def update(self, t, s, r):
        self.v = self.v + 0.5 * (self.context.constraints.project_reference(r) - self.v)
        return self.v.copy(), UpdateInfo(rollouts=0)


def test_user_governor_by_import_path(paper_dir):
    repo = str(paper_dir.parent.parent)  # explicit: the current directory is never searched (issue 11)
    cls = resolve_kind("tests.test_governors:HalfwayGovernor", [repo])
    assert cls.__name__ == "HalfwayGovernor"
    exp = load_experiment(paper_dir / "rg.toml", ["governor.kind='tests.test_governors:HalfwayGovernor'",
                                                  f"governor.plugin_path=[{repo!r}]", "model.T_max=5.0"])
    gov = build_governor(exp)
    assert type(gov).__name__ == "HalfwayGovernor" and gov.context.horizon == 15.0
    m = compute_metrics(simulate(exp))
    assert abs(m["final_error_alpha"]) < 0.01


def test_register_rejects_non_governors():
    with pytest.raises(TypeError):
        register(object)


@pytest.mark.parametrize("kind", sorted(REGISTRY))
def test_default_options_are_valid(kind):
    """Each governor builds from its defaults alone (the paper files set some options explicitly)."""
    from coopctl.config import parse_experiment

    if REGISTRY[kind].linear_only:  # (on the linear benchmark, which has no certificate)
        exp = {"plant": {"kind": "double_integrator"}, "governor": {"kind": kind, "terminal_condition": False}}
    else:
        exp = {"model": {"T_max": 0.85}, "governor": {"kind": kind}}
    gov = build_governor(parse_experiment(exp))
    assert type(gov).name == kind
    if kind == "bisection":
        assert gov.options.tolerance == 0.01  # the paper's RG case uses this tolerance too


@pytest.mark.parametrize("sets", [
    (),                                                     # the paper's RG case: led, held, bracketed
    ("governor.bisection.warm_start=false",),               # the plain search
    ("controller.thrust_law='nominal'", "reference.alpha=2.6"),   # projected, the other law
    ("constraints.x_bounds=true", "constraints.x_max=1.0", "reference.x=3.0"),
    ("governor.prediction_model.m_a=0.08",),                # mismatch: inadmissible holds after the fall
    ("governor.early_termination=false", "simulation.duration=10.0"),
    ("governor.bisection.tolerance=1e-9", "simulation.duration=6.0"),   # the finest grid, 2**30 points
], ids=["paper", "plain", "nominal_law_projected", "x_bounds", "mismatch_holds", "no_early_termination", "finest"])
def test_the_one_search_is_its_python_oracle(paper_dir, sets):
    """The bisection RG's search (native/search.c) against its Python oracle (tests/oracles/bisection.py):
    through the compiled check and through a subclass's check called back, the same status, events and
    rollout count at every update, and the same applied references, bit for bit."""
    from oracles.bisection import PythonSearchRG

    exp = load_experiment(paper_dir / "rg.toml", ["governor.kind='bisection'", *sets])
    govs = [build_governor(exp) for _ in range(3)]
    assert govs[0].context.compiled.checks_are_nominal_compiled()
    oracle = PythonSearchRG(govs[1].context, govs[1].options)
    _Delegating.calls = 0
    called_back = _Delegating(govs[2].context, govs[2].options)
    runs = [simulate(exp, governor=g) for g in (govs[0], oracle, called_back)]
    decisions = [[(u[2], u[3], u[4]) for u in r.updates] for r in runs]
    assert decisions[0] == decisions[1] == decisions[2]
    assert np.array_equal(runs[0].applied, runs[1].applied) and np.array_equal(runs[0].applied, runs[2].applied)
    # the callback ran once per candidate, plus each start check's
    assert _Delegating.calls == sum(u[2] for u in runs[2].updates)
    if "mismatch" in " ".join(sets):
        assert any("inadmissible_hold" in u[4] for u in runs[0].updates)


def test_a_finer_tolerance_than_the_c_grid_is_refused_naming_the_key(paper_dir):
    from coopctl.spec import ConfigError

    with pytest.raises(ConfigError, match=r"governor\.bisection\.tolerance.*1e-09"):
        load_experiment(paper_dir / "rg.toml", ["governor.kind='bisection'", "governor.bisection.tolerance=1e-10"])


def test_an_exception_in_a_called_back_check_propagates(paper_dir):
    """A check that raises aborts the C search (it does not read as a rejection) and the exception
    reaches the caller, the governor's reference unchanged."""

    class Broken(BisectionRG):
        def _admissible(self, s, v):
            raise ZeroDivisionError("the user's check")

    exp = load_experiment(paper_dir / "rg.toml", ["simulation.duration=1.0"])
    gov = build_governor(exp)
    broken = Broken(gov.context, gov.options)
    broken.reset(0.0, exp.initial.vector(), exp.reference.vector())
    v = broken.v.copy()
    with pytest.raises(ZeroDivisionError, match="the user's check"):
        broken._update(0.2, exp.initial.vector(), exp.reference.vector())
    assert np.array_equal(broken.v, v)


def test_the_context_hooks_route_through_the_one_search(paper_dir, monkeypatch):
    """A context whose check was replaced on its class is called back by the same search."""
    exp = load_experiment(paper_dir / "rg.toml", ["governor.kind='bisection'", "simulation.duration=4.0"])
    original = GovernorContext.admissible
    seen = []
    monkeypatch.setattr(GovernorContext, "admissible", lambda self, s, v: seen.append(1) or original(self, s, v))
    simulate(exp)
    assert len(seen) > 0


def test_a_check_that_writes_no_verdict_aborts_the_search():
    """A Python check whose verdict is never written (as when ctypes swallows an exception raised before
    the callback's handler) aborts the C search: outcome -2, v and the memory unchanged; never a verdict."""
    from coopctl.native import CHECK_FN, algorithms

    algo = algorithms()
    calls = []
    silent = CHECK_FN(lambda key, cand, g, verdict: calls.append(1))
    v, target = np.array([0.0, 1.6]), np.array([0.5, 2.3])
    memory = np.array([0, 1, 0], dtype=np.intc)
    c, checks = np.zeros(1), np.zeros(1, dtype=np.intc)
    v_before = v.copy()
    outcome = algo.bisection(silent, 1, 2, v.ctypes.data, target.ctypes.data, 1, 128, 0.01, 1e-4, memory.ctypes.data,
                             0.5, c.ctypes.data, checks.ctypes.data)
    assert outcome == -2 and calls == [1] and checks[0] == 1
    assert np.array_equal(v, v_before) and list(memory) == [0, 1, 0]
    # and a grid beyond 2**30 is refused by the C search itself (its gallop's sums are C ints)
    outcome = algo.bisection(silent, 1, 2, v.ctypes.data, target.ctypes.data, 1, 2**30 + 1, 1e-9, 1e-4,
                             memory.ctypes.data, 0.5, c.ctypes.data, checks.ctypes.data)
    assert outcome == -1 and calls == [1]


def test_a_check_may_run_a_search_of_its_own_on_the_same_context(paper_dir):
    """A subclass's check that runs another search on the same context (a nested C call through the same
    callback) leaves the outer search intact: the same decisions as without the inner search."""
    exp = load_experiment(paper_dir / "rg.toml", ["simulation.duration=4.0"])
    plain = build_governor(exp)
    inner_runs = []

    class Nested(BisectionRG):
        def _admissible(self, s, v):
            memory = np.zeros(3, dtype=np.intc)
            inner = self.context.compiled.bisection(s, v, v + 0.01, True, 128, 0.01, 1e-4, memory,
                                                    check=lambda cand: self.context.admissible(s, cand))
            inner_runs.append(inner[0])
            return super()._admissible(s, v)

    gov = build_governor(exp)
    nested = Nested(gov.context, gov.options)
    runs = [simulate(exp, governor=g) for g in (plain, nested)]
    assert len(inner_runs) > 10
    assert [u[2:] for u in runs[0].updates] == [u[2:] for u in runs[1].updates]
    assert np.array_equal(runs[0].applied, runs[1].applied)
