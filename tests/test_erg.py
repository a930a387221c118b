"""The explicit reference governor: options, its DSMs, one rollout per update at most."""

import math

import numpy as np
import pytest
from judge import alpha_bounds, assert_independently_safe, recompute_signals
from oracles.erg import LyapunovOracle, clip_step, navigation

from coopctl.config import load_experiment, parse_experiment
from coopctl.metrics import compute_metrics
from coopctl.simulation import build_governor, simulate
from coopctl.spec import ConfigError


@pytest.mark.parametrize(("table", "pattern"), [
    ({"kappa": 0.0}, r"governor\.erg\.kappa.*\(0, inf\)"),
    ({"kappa": -1.0}, r"governor\.erg\.kappa"),
    ({"static_margin": -0.01}, r"governor\.erg\.static_margin.*\[0, inf\)"),
    ({"influence": -0.1}, r"governor\.erg\.influence"),
    ({"influence": 0.01, "static_margin": 0.02}, r"influence.*must exceed.*static_margin"),
    ({"dsm": "barrier"}, r"governor\.erg\.dsm.*'lyapunov', 'trajectory'"),
    ({"grid_points": 1}, r"governor\.erg\.grid_points"),
    ({"threshold_scale": 1.5}, r"governor\.erg\.threshold_scale"),
])
def test_bad_options(table, pattern):
    with pytest.raises(ConfigError, match=pattern):
        parse_experiment({"governor": {"kind": "erg", "erg": table}})


def test_non_positive_definite_weights_are_an_error(paper_dir):
    with pytest.raises(ConfigError, match="positive definite"):  # at parse time (issue 11)
        load_experiment(paper_dir / "erg_lyapunov.toml", ["governor.erg.lyapunov_weights=[1,1,-1,1,1,1]"])


@pytest.mark.parametrize(("case", "rollouts"), [("erg_trajectory", 1.0), ("erg_lyapunov", 0.0)])
def test_paper_case_and_rollouts_per_update(paper_dir, case, rollouts):
    traj = simulate(load_experiment(paper_dir / f"{case}.toml"))
    m = compute_metrics(traj)
    assert not m["constraint_violated"] and not m["fell"]
    assert abs(m["final_alpha"] - 3 * np.pi / 4) < 0.01
    assert m["governor_rollouts_max"] <= 1 and m["governor_rollouts_mean"] == rollouts


def test_lyapunov_tables_are_sound(paper_dir):
    gov = build_governor(load_experiment(paper_dir / "erg_lyapunov.toml"))
    for P in gov.P:
        assert np.all(np.linalg.eigvalsh(P) > 0)
    # Gamma(v) = threshold_scale * the largest level of V tangent to a linearized constraint:
    # g^2 / (c' P^-1 c) with the margin g and its gradient c recomputed here (tests/judge.py arithmetic,
    # central differences in the state), for the alpha bounds and the tangential force, each tightened
    # by the documented governor.prediction_margin
    run_exp = load_experiment(paper_dir / "erg_lyapunov.toml")
    p, cfg, delta = run_exp.model, run_exp.constraints, run_exp.governor.prediction_margin
    lo, hi = alpha_bounds(p, cfg.alpha_margin + delta)
    limit = (1 - cfg.tangential_margin) * p.T_max * p.L * (1 - delta)

    def own(s, v):  # alpha margins and the signed f_t (|f_t| is not differentiable at f_t = 0)
        f_t = recompute_signals(run_exp, s[None, :], v[None, :])["f_t"][0]
        return np.array([s[2] - lo, hi - s[2], f_t])

    for i in (0, len(gov.grid) // 2, len(gov.grid) - 1):
        v = np.array([0.0, gov.grid[i]])
        s_bar = gov.s_bar[i]
        a_lo, a_hi, f_t = own(s_bar, v)
        g = np.array([a_lo, a_hi, limit - abs(f_t)])
        assert np.all(g > 0)
        c = np.array([(own(s_bar + d, v) - own(s_bar - d, v)) / 2e-7 for d in np.eye(7)[:6] * 1e-7]).T
        c[2] *= -np.sign(f_t)  # gradient of limit - |f_t| (either side at f_t = 0: same level)
        Pinv = np.linalg.inv(gov.P[i])
        levels = g**2 / np.einsum("ij,jk,ik->i", c, Pinv, c)
        assert gov.Gamma[i] == pytest.approx(gov.options.threshold_scale * levels.min(), rel=1e-5)
    # at the equilibrium of v the DSM is kappa times the equilibrium margin (up to the table's
    # linear interpolation of the equilibrium attitude)
    v = np.array([0.5, 2.0])
    s = gov.context.equilibrium(v)
    delta = LyapunovOracle(gov).delta(s[:gov.n], float(v[0]), float(v[1]), {})
    assert delta == pytest.approx(gov.options.kappa * np.interp(2.0, gov.grid, gov.g_bar),
                                  rel=1e-3)


def test_lyapunov_tables_with_an_integral_term(paper_dir):
    """With k_i > 0 (section "Experimental Results") the integral state joins the Lyapunov function: 7 x 7
    tables, still positive definite, and a short governed run stays admissible (judged independently)."""
    exp = load_experiment(paper_dir / "erg_lyapunov.toml", ["controller.k_i=0.001", "simulation.duration=4.0"])
    gov = build_governor(exp)
    assert gov.P.shape[1:] == (7, 7)
    assert all(np.all(np.linalg.eigvalsh(P) > 0) for P in gov.P)
    traj = simulate(exp)
    assert_independently_safe(traj)


@pytest.mark.parametrize(("step", "expected"), [
    ((0.3, 0.4), "target"),        # longer than the distance (0.25) and towards the target: stop there
    ((0.15, 0.2), "step"),         # exactly the distance: v + step is the target anyway
    ((0.06, 0.08), "step"),        # shorter: taken as is
    ((-0.3, -0.4), "step"),        # long but away from the target (repulsion): taken as is
    ((0.4, -0.31), "step"),        # long and (just) away from the target sideways: taken as is
])
def test_clip_step_never_overshoots_the_target(step, expected):
    """The C clip (navigation.c) on hand-made cases, and equal to its oracle bit for bit."""
    from coopctl.native import algorithms

    algo = algorithms()

    def clip(v, step, target):
        out = np.empty(2)
        args = [np.ascontiguousarray(a, dtype=float) for a in (v, step, target)]
        algo.clip_step(2, *(a.ctypes.data for a in args), out.ctypes.data)
        return out

    v, target = np.array([0.1, 1.0]), np.array([0.25, 1.2])
    out = clip(v, np.array(step), target)
    want = target if expected == "target" else v + np.array(step)
    np.testing.assert_allclose(out, want, rtol=0, atol=1e-15)
    assert np.array_equal(out, clip_step(v, np.array(step), target))
    # at the target already (distance 0) any step is taken as is
    np.testing.assert_allclose(clip(target, np.array(step), target), target + np.array(step))


def test_navigation_field_is_its_oracle(paper_dir):
    """rho(r, v) of the C field (navigation.c) equals the Python oracle bit for bit on 2,000 random pairs,
    both edges of the repulsion zone and the x bounds included."""
    exp = load_experiment(paper_dir / "erg_trajectory.toml", ["constraints.x_bounds=true", "constraints.x_max=1.0"])
    gov = build_governor(exp)
    lo, hi = -gov.reference_rows[1][0], gov.reference_rows[1][1]
    o = gov.options
    xlo, xhi = -gov.reference_rows[1][2], gov.reference_rows[1][3]
    span = o.influence - o.static_margin
    rng = np.random.default_rng(3)
    for _ in range(2000):
        r = np.array([rng.uniform(-1.5, 1.5), rng.uniform(lo, hi)])
        v = np.array([rng.uniform(-1.05, 1.05), rng.uniform(lo - 0.01, hi + 0.01)])
        rho = tuple(gov.navigation(r, v))
        assert rho == navigation(gov, *r, *v)
        # the rod's field as it was written for its two coordinates, before the polytope's rows: the same bits
        dx, da = r[0] - v[0], r[1] - v[1]
        scale = max(math.hypot(dx, da), o.attraction_smoothing)
        def ramp(x):
            return max(x / span, 0.0)
        ra = da / scale + (ramp(o.influence - (v[1] - lo)) - ramp(o.influence - (hi - v[1])))
        rx = dx / scale + (ramp(o.influence - (v[0] - xlo)) - ramp(o.influence - (xhi - v[0])))
        assert rho == (rx, ra)


@pytest.mark.parametrize("sets", [[], ["constraints.x_bounds=true", "constraints.x_max=1.0", "reference.x=3.0"],
                                  ["controller.k_i=0.5"]], ids=["paper", "x_bounds", "integral"])
def test_compiled_lyapunov_update_is_its_oracle(paper_dir, sets):
    """The Lyapunov update (native/erg.c) against its Python oracle (tests/oracles/erg.py): a whole run takes
    the same decisions with references equal to 1e-12, and so do 2,000 random (state, reference, target,
    back-off) updates, spread over every cell, both edges of the repulsion zone and the x bounds."""
    exp = load_experiment(paper_dir / "erg_lyapunov.toml", sets)
    native, python = build_governor(exp), build_governor(exp)
    oracle = LyapunovOracle(python)
    python._update = lambda t, s, target: oracle.update(s, target)
    runs = [simulate(exp, governor=g) for g in (native, python)]
    assert [(u[3], u[4]) for u in runs[0].updates] == [(u[3], u[4]) for u in runs[1].updates]
    np.testing.assert_allclose(runs[0].applied, runs[1].applied, rtol=0, atol=1e-12)
    rng = np.random.default_rng(7)
    lo, hi = native.alpha_range
    states = runs[0].states
    held = 0
    for _ in range(2000):
        s = states[rng.integers(len(states))] + rng.normal(0.0, 0.05, states.shape[1])
        v = np.array([rng.uniform(-1.5, 1.5), rng.uniform(lo - 0.01, hi + 0.01)])
        target = np.array([rng.uniform(-1.5, 1.5), rng.uniform(lo, hi)])
        backoff = float(rng.choice([1.0, 0.5, 0.125, 1e-4]))
        infos = []
        for g in (native, python):
            g.v, g.backoff = v.copy(), backoff
            infos.append(g._update(0.0, s, target))
        assert infos[0].status == infos[1].status
        held += infos[0].status == "hold"
        np.testing.assert_allclose(native.v, python.v, rtol=0, atol=1e-12)
        assert abs(native.backoff - python.backoff) <= 1e-15
        assert abs(infos[0].extra["delta"] - infos[1].extra["delta"]) <= 1e-12
    assert 0 < held < 2000  # both outcomes are exercised


@pytest.mark.parametrize("sets", [[], ["constraints.x_bounds=true", "constraints.x_max=1.0", "reference.x=3.0"],
                                  ["governor.early_termination=false"]], ids=["paper", "x_bounds", "run_on"])
def test_trajectory_update_is_its_oracle_compiled_and_called_back(paper_dir, sets):
    """The trajectory ERG's update (native/trajectory.c) in one compiled call, the same C with the check
    called back, and the Python oracle (tests/oracles/erg.py): the same decisions and applied references,
    bit for bit, over a whole run."""
    from oracles.erg import trajectory_update

    exp = load_experiment(paper_dir / "erg_trajectory.toml", [*sets, "simulation.duration=12.0"])
    compiled, called_back, oracle = (build_governor(exp) for _ in range(3))
    called_back.context.predict_robust = called_back.context.predict_robust  # a replaced check: called back
    assert compiled.context.compiled.checks_are_nominal_compiled()
    assert not called_back.context.compiled.checks_are_nominal_compiled()
    oracle._update = lambda t, s, target: trajectory_update(oracle, s, target)
    runs = [simulate(exp, governor=g) for g in (compiled, called_back, oracle)]
    assert [u[2:] for u in runs[0].updates] == [u[2:] for u in runs[1].updates] == [u[2:] for u in runs[2].updates]
    assert np.array_equal(runs[0].applied, runs[1].applied) and np.array_equal(runs[0].applied, runs[2].applied)
    assert len({tuple(v) for v in runs[0].applied}) > 50  # the reference moved: the update ran, not held
