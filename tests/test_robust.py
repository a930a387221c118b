"""Robust constraint enforcement, part 1: the [uncertainty] box, the ensemble rollout,
equilibria under a mismatched controller, the robust projection and the robust bisection RG.

Every safety check here is made on the *true* plant (the simulated ``[model]``),
on the fine grid and at every reference switch, with the plant's own bounds
recomputed from their closed forms in the test.
"""

from __future__ import annotations

import itertools
import math
import warnings

import numpy as np
import pytest
from scipy.optimize import brentq

from coopctl.config import load_experiment, parse_experiment
from coopctl.metrics import compute_metrics
from coopctl.native.vm import VMKernels
from coopctl.plants.rod.constraints import ConstraintConfig, ConstraintSet
from coopctl.plants.rod.control_laws import ControllerParams, controller_vector
from coopctl.plants.rod.equilibria import equilibrium_state
from coopctl.plants.rod.model import ModelParams
from coopctl.rollout import EnsembleRollout, Rollout
from coopctl.simulation import build_context, build_governor, simulate
from coopctl.spec import ConfigError

G = 9.81
L = 1.25
BOX = {"m_a": (0.08, 0.12), "m_b": (0.024, 0.036), "m_s": (0.8, 1.2), "T_max": (0.68, 1.02)}
ALPHA_D = 3 * math.pi / 4


def robust_file(**extra):
    """The acceptance box around the paper's model (T_max = 0.85 N), feedforward law, the paper's RG."""
    data = {
        "nominal_model": {"T_max": 0.85},
        "controller": {"thrust_law": "feedforward"},
        "reference": {"x": 0.5, "alpha": ALPHA_D},
        "governor": {"kind": "bisection", "period": 0.2, "horizon": 15.0},
        "uncertainty": {"model": {k: list(v) for k, v in BOX.items()}},
        "simulation": {"duration": 30.0},
    }
    for section, table in extra.items():
        data.setdefault(section, {}).update(table)
    return data


def apparent_mass(m_a, m_b, d_G=0.625, L_=L):
    return m_b * d_G / L_ + m_a


def true_plant_checks(traj):
    """Recompute the constraints on the true plant from the recorded states, independently of the
    project's margin function: alpha within the plant's attainable interval tightened by 0.02 rad
    (closed form acos(+-T_max / (M_a g))) and |f_t| <= 0.98 T_max L with f_t recomputed from the
    outer-loop law; returns the smallest margin."""
    exp = traj.experiment
    p = exp.model
    Ma = apparent_mass(p.m_a, p.m_b, p.d_G, p.L)
    c = min(1.0, p.T_max / (Ma * p.g))
    a_lo, a_hi = math.acos(c) + 0.02, math.acos(-c) - 0.02
    S, V = traj.states, traj.applied
    est = exp.controller_estimate
    k = exp.controller
    Ma_hat = apparent_mass(est.m_a, est.m_b, est.d_G, est.L)
    f_t = k.k_palpha * (V[:, 1] - S[:, 2]) - k.k_valpha * S[:, 3] + Ma_hat * est.L * est.g * np.cos(S[:, 2])
    ft_margin = 1 - np.abs(f_t) / (0.98 * p.T_max * p.L)
    return min((S[:, 2] - a_lo).min(), (a_hi - S[:, 2]).min(), ft_margin.min())


# --- configuration ------------------------------------------------------------------------------

@pytest.mark.parametrize("uncertainty, match", [
    ({"model": {"m_a": [0.12, 0.08]}}, r"uncertainty\.model\.m_a .*lo > hi"),
    ({"model": {"mass": [0.1, 0.2]}}, r"unknown key uncertainty\.model\.mass"),
    ({"model": {"m_a": 0.1}}, r"uncertainty\.model\.m_a: expected an interval"),
    ({"model": {"m_a": [0.1, "x"]}}, r"uncertainty\.model\.m_a: expected an interval"),
    ({"modle": {}}, r"unknown key uncertainty\.modle"),
    ({"model": {k: [1.0, 2.0] for k in ("m_a", "m_b", "m_s", "I_b", "d_G", "zeta_x", "zeta_alpha")}},
     r"128 scenarios .*uncertainty\.max_scenarios = 64"),
    ({"scenarios": "samples"}, r"uncertainty\.samples = 0"),
    ({"scenarios": "corners"}, r"uncertainty\.scenarios"),
    ({"max_scenarios": 0}, r"uncertainty\.max_scenarios"),
    ({"inset": -0.1}, r"uncertainty\.inset"),
    ({"model": {"T_max": [0.5, 30.0]}}, r"invalid scenario .*F_max"),
])
def test_bad_uncertainty_is_named(uncertainty, match):
    data = robust_file()
    data["uncertainty"] = uncertainty
    with pytest.raises(ConfigError, match=match):
        parse_experiment(data)


def test_plant_outside_its_box_warns():
    with pytest.warns(UserWarning, match=r"model\.m_a = 0\.2 lies outside uncertainty\.model\.m_a"):
        parse_experiment(robust_file(model={"m_a": 0.2}))
    with pytest.warns(UserWarning, match=r"model\.I_b = 2\.5 differs from the governor's nominal value"):
        parse_experiment(robust_file(model={"I_b": 2.5}))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parse_experiment(robust_file(model={"m_a": 0.11, "T_max": 0.7}))


def test_scenarios_are_the_vertices_and_seeded_samples():
    exp = parse_experiment(robust_file())
    ctx = build_context(exp)
    models = [m for m, _ in ctx.scenarios]
    assert len(models) == 16
    corners = {tuple(getattr(m, k) for k in BOX) for m in models}
    assert corners == set(itertools.product(*BOX.values()))
    # undeclared keys come from the governor's nominal model, never from the plant
    with pytest.warns(UserWarning, match="model.I_b"):
        exp2 = parse_experiment(robust_file(model={"I_b": 2.5}, uncertainty={"scenarios": "vertices+samples",
                                                                             "samples": 5, "seed": 3}))
    models2 = [m for m, _ in build_context(exp2).scenarios]
    assert len(models2) == 21 and all(m.I_b == 2.0 for m in models2)
    for m in models2[16:]:
        assert all(BOX[k][0] <= getattr(m, k) <= BOX[k][1] for k in BOX)
    again = [m for m, _ in build_context(parse_experiment(robust_file(
        uncertainty={"scenarios": "vertices+samples", "samples": 5, "seed": 3}))).scenarios]
    assert again == models2


def test_nominal_model_keeps_the_plant_out_of_the_beliefs():
    """Varying the true plant (as a sweep does) changes nothing the governor or the controller
    believes: its decisions change only through the measured state."""
    base = {"nominal_model": {"T_max": 0.85}, "governor": {"kind": "bisection"}}
    a = parse_experiment({**base, "model": {"I_b": 2.0, "zeta_alpha": 0.1, "d_G": 0.625}})
    b = parse_experiment({**base, "model": {"I_b": 2.6, "zeta_alpha": 0.2, "d_G": 0.6}})
    assert a.model != b.model
    assert a.prediction_model == b.prediction_model == ModelParams(T_max=0.85)
    assert a.controller_estimate == b.controller_estimate == ModelParams(T_max=0.85)
    ga, gb = build_governor(a), build_governor(b)
    s = np.array([0.1, 0.0, 1.7, 0.05, 1.2, 0.0, 0.0])
    r = np.array([0.5, ALPHA_D])
    ga.reset(0.0, s, r)
    gb.reset(0.0, s, r)
    for t in (0.2, 0.4):
        va, _ = ga.update(t, s, r)
        vb, _ = gb.update(t, s, r)
        assert np.array_equal(va, vb)
    # an old file (no [nominal_model]) keeps the old rule: the beliefs inherit the plant's keys
    old = parse_experiment({"model": {"I_b": 2.6}, "controller_model": {"m_a": 0.12}})
    assert old.controller_estimate.I_b == 2.6 and old.controller_estimate.m_a == 0.12
    # ... except the rod torque, a disturbance of the plant alone, even in an old file
    torque = parse_experiment({"model": {"T_max": 0.85}, "disturbances": {"rod_torque": 0.01},
                               "governor": {"kind": "bisection"}})
    assert torque.model.rod_torque == 0.01
    assert torque.prediction_model.rod_torque == 0.0 and torque.controller_estimate.rod_torque == 0.0
    # and an old file cannot declare a box: its centre would be the true plant
    with pytest.raises(ConfigError, match=r"\[uncertainty\] needs the governor's nominal model"):
        parse_experiment({"model": {"T_max": 0.85}, "uncertainty": {"model": {"m_a": [0.08, 0.12]}}})


# --- ensemble rollout ---------------------------------------------------------------------------

def _ensemble_case():
    exp = parse_experiment(robust_file())
    ctx = build_context(exp)
    PM = np.array([m.vector() for m, _ in ctx.scenarios])
    PK = np.array([c.vector() for _, c in ctx.scenarios])
    pc = controller_vector(exp.controller, exp.controller_estimate)
    return PM, PK, pc


def test_ensemble_matches_one_rollout_per_scenario():
    PM, PK, pc = _ensemble_case()
    ens = EnsembleRollout(PM, pc, PK, 0.01)
    s0 = np.array([0.0, 0.0, math.pi / 2, 0.0, math.pi / 2, 0.0, 0.0])
    v = np.array([0.5, 1.8])  # admissible for every scenario
    res = ens.run(s0, v, 1500)
    assert res.admissible and res.violator == -1 and res.ran.all()
    for j in range(PM.shape[0]):
        one = Rollout(PM[j], pc, PK[j], 0.01).run(s0, v, 1500, stop_on_violation=True)
        assert np.array_equal(res.min_margins_per_scenario[j], one.min_margins)
        assert np.array_equal(res.s_end[j], one.s_end)
        assert res.steps[j] == one.steps == 1500


def test_ensemble_stops_at_the_first_violation_and_moves_it_to_front():
    PM, PK, pc = _ensemble_case()
    ens = EnsembleRollout(PM, pc, PK, 0.01)
    ens.threads = 1  # the order of the scenarios tried is the point here
    s0 = np.array([0.0, 0.0, math.pi / 2, 0.0, math.pi / 2, 0.0, 0.0])
    v = np.array([0.5, 2.2])  # admissible for the light, strong plants; not for the heavy, weak ones
    res = ens.run(s0, v, 1500)
    assert not res.admissible and res.violator >= 0
    j = res.violator
    assert res.min_margins_per_scenario[j].min() < 0
    # every scenario tried before the violator ran to the end and was admissible
    tried = list(range(j))
    assert all(res.steps[i] == 1500 and res.min_margins_per_scenario[i].min() >= 0 for i in tried)
    assert not res.ran[j + 1:].any()
    assert ens.order[0] == j
    # the violator is tried first next time: the second call runs one scenario only
    res2 = ens.run(s0, v, 1500)
    assert res2.violator == j and res2.ran.sum() == 1 and res2.steps[j] == res.steps[j]
    # the nominal-independent truth: that scenario's own rollout violates too
    one = Rollout(PM[j], pc, PK[j], 0.01).run(s0, v, 1500, stop_on_violation=True)
    assert not one.admissible and one.steps == res.steps[j]


@pytest.mark.parametrize("threads", [2, 3])
def test_threads_give_the_same_verdicts(threads):
    """Threads change which scenarios a rejected call ran, never the verdict; an admissible call
    runs every scenario to the end, so its margins are the single thread's bit for bit."""
    PM, PK, pc = _ensemble_case()
    one, many = EnsembleRollout(PM, pc, PK, 0.01), EnsembleRollout(PM, pc, PK, 0.01)
    one.threads, many.threads = 1, threads
    s0 = np.array([0.0, 0.0, math.pi / 2, 0.0, math.pi / 2, 0.0, 0.0])
    for va in np.linspace(1.6, 2.4, 9):
        v = np.array([0.5, va])
        a, b = one.run(s0, v, 1500), many.run(s0, v, 1500)
        assert a.admissible == b.admissible
        if a.admissible:
            assert np.array_equal(a.min_margins_per_scenario, b.min_margins_per_scenario)
        else:
            assert b.min_margins_per_scenario[b.violator].min() < 0


def test_threads_setting_is_checked(monkeypatch):
    from coopctl.rollout import ensemble_threads

    monkeypatch.setenv("COOPCTL_THREADS", "0")
    with pytest.raises(ValueError, match="COOPCTL_THREADS = '0': allowed a whole number from 1 to 8"):
        ensemble_threads()
    monkeypatch.setenv("COOPCTL_THREADS", "2")
    assert ensemble_threads() == 2
    monkeypatch.delenv("COOPCTL_THREADS")
    assert ensemble_threads() == 1


def test_ensemble_fallback_matches_compiled():
    PM, PK, pc = _ensemble_case()
    compiled = EnsembleRollout(PM[:3], pc, PK[:3], 0.01)
    compiled.threads = 1
    fallback = EnsembleRollout(PM[:3], pc, PK[:3], 0.01)
    fallback._native = VMKernels()
    s0 = np.array([0.0, 0.0, 1.6, 0.0, 1.6, 0.0, 0.0])
    for v in (np.array([0.5, 1.8]), np.array([0.5, 2.3])):
        a, b = compiled.run(s0, v, 300), fallback.run(s0, v, 300)
        assert a.violator == b.violator
        assert np.array_equal(a.ran, b.ran) and np.array_equal(a.steps, b.steps)
        np.testing.assert_allclose(a.min_margins_per_scenario[a.ran], b.min_margins_per_scenario[b.ran],
                                   rtol=0, atol=1e-10)


# --- equilibria under a mismatched controller ---------------------------------------------------

def _closed_form_alpha(v_alpha, plant, estimate, k_palpha=1.0):
    """Feedforward law, no integral: k_palpha (v - alpha) = (M_a - M_a_hat) L g cos(alpha), the
    root nearest v_alpha (derived by hand from the torque balance at rest)."""
    dM = apparent_mass(plant.m_a, plant.m_b) - apparent_mass(estimate.m_a, estimate.m_b)

    def f(a):
        return k_palpha * (v_alpha - a) - dM * L * G * math.cos(a)

    return brentq(f, 0.0, math.pi, xtol=1e-14)


@pytest.mark.parametrize("corner", list(itertools.product(*BOX.values())))
def test_mismatched_equilibrium_matches_closed_form_over_the_box(corner):
    plant = ModelParams(**dict(zip(BOX, corner, strict=True)))
    estimate = ModelParams(T_max=0.85)
    ctrl = ControllerParams(thrust_law="feedforward")
    Ma, G_ = apparent_mass(plant.m_a, plant.m_b), plant.g
    for v_alpha in np.linspace(1.2, 2.0, 9):
        a_ref = _closed_form_alpha(v_alpha, plant, estimate)
        # the closed form holds only where the plant can carry the rod there
        f_t = Ma * L * G_ * math.cos(a_ref)
        gamma = math.pi / (2 * math.atan(2.4 * 0.85 * L))
        theta = gamma * math.atan(2.4 * f_t)
        thrust = abs(f_t) / (L * abs(math.sin(theta)))
        if thrust > min(plant.T_max, 0.85):
            with pytest.raises(ConfigError, match="no rest point"):
                equilibrium_state(np.array([0.5, v_alpha]), plant, ctrl, estimate)
            continue
        s = equilibrium_state(np.array([0.5, v_alpha]), plant, ctrl, estimate)
        assert abs(s[2] - a_ref) < 1e-9
        assert abs(s[4] - (a_ref + theta)) < 1e-9


def test_at_equilibrium_start_on_a_mismatched_plant_runs():
    """Used to end in a traceback (singular Newton step)."""
    data = robust_file(model={"m_a": 0.12, "m_b": 0.036, "m_s": 1.2, "T_max": 0.68},
                       initial={"at_equilibrium": True, "alpha": 1.9},
                       simulation={"duration": 1.0})
    exp = parse_experiment(data)
    s = exp.initial.vector()
    assert abs(s[2] - 1.9) < 1e-12
    traj = simulate(exp)
    assert np.all(np.isfinite(traj.states))


# --- robust projection --------------------------------------------------------------------------

def _independent_robust_upper_edge(inset_margin=0.02, delta=1e-4):
    """The robust steady-state boundary from the closed forms, worked independently of the module:
    per vertex, the highest admissible rest inclination (alpha bound and f_t bound, tightened by
    the prediction margin) mapped to v by k_palpha (v - a) = (M_a - M_a_hat) L g cos(a); the
    smallest over the vertices."""
    Ma_hat = apparent_mass(0.1, 0.03)
    edges = []
    for m_a, m_b, _m_s, T in itertools.product(*BOX.values()):
        Ma = apparent_mass(m_a, m_b)
        c = min(1.0, T / (Ma * G))
        a_alpha = math.acos(-c) - inset_margin - delta
        a_ft = math.acos(-min(1.0, (0.98 * T * L * (1 - delta)) / (Ma * L * G)))
        a = min(a_alpha, a_ft)
        edges.append(a + (Ma - Ma_hat) * L * G * math.cos(a))
    return min(edges)


def test_robust_projection_is_near_the_exact_robust_boundary():
    exp = parse_experiment(robust_file())
    ctx = build_context(exp)
    independent = _independent_robust_upper_edge()
    assert 1.93 < independent < 1.95  # about 1.940 rad
    lo, hi = ctx.constraints.admissible_reference_alpha()
    assert abs((hi + exp.uncertainty.inset) - independent) < 1e-3
    target = ctx.project(np.array([0.5, ALPHA_D]))
    assert abs(target[1] - independent) < 0.05 and target[1] < independent
    assert target[0] == 0.5


def test_nominal_steady_set_agrees_with_the_general_solver():
    """Without mismatch the closed-form steady set (v = alpha) and the general solver agree."""
    from coopctl.plants.rod.equilibria import steady_reference_intervals

    m = ModelParams(T_max=0.85)
    cs = ConstraintSet.build(ConstraintConfig(), m)
    iv = steady_reference_intervals(m.vector()[None], cs.vector()[None], ControllerParams(), m)
    np.testing.assert_allclose(iv[0], cs.steady_alpha, atol=1e-8)


def test_nominal_projection_is_inset():
    exp = load_experiment_from({"model": {"T_max": 0.85}, "governor": {"kind": "bisection"},
                                "reference": {"alpha": 3.0}})
    raw = ConstraintSet.build(exp.constraints, exp.model).tightened(1e-4).steady_alpha[1]
    target = build_context(exp).project(np.array([0.5, 3.0]))
    assert abs(target[1] - (raw - 0.005)) < 1e-12


def load_experiment_from(data):
    return parse_experiment(data)


# --- the robust bisection RG on the true plant --------------------------------------------------

def _run_on_plant(plant, **extra):
    exp = parse_experiment(robust_file(model=plant, **extra))
    traj = simulate(exp)
    return traj, compute_metrics(traj)


def _assert_robust_success(traj, m):
    margins = np.vstack([traj.margins, traj.switch_margins])
    assert margins.min() >= 0.0
    assert true_plant_checks(traj) >= -1e-9
    assert not m["fell"] and not m["violated"]
    assert m["settled_on_robust_target"], (traj.applied[-1], m["robust_target_alpha"])
    assert abs(m["final_x"] - 0.5) < 1e-3


EXTREMES = [dict(zip(BOX, c, strict=True)) for c in [(0.12, 0.036, 1.2, 0.68), (0.08, 0.024, 0.8, 1.02),
                                                     (0.12, 0.036, 0.8, 1.02), (0.08, 0.024, 1.2, 0.68)]]


@pytest.mark.parametrize("plant", [*EXTREMES, {"m_a": 0.1, "m_b": 0.03, "m_s": 1.0, "T_max": 0.85}],
                         ids=["heavy-weak", "light-strong", "heavy-strong", "light-weak", "nominal"])
def test_robust_bisection_keeps_the_rod_up(plant):
    traj, m = _run_on_plant(plant)
    _assert_robust_success(traj, m)


def test_nominal_bisection_drops_the_rod_on_the_heavy_weak_plant():
    """The failure the robust RG removes: the nominal RG, same plant, no [uncertainty]."""
    data = robust_file(model=EXTREMES[0])
    del data["uncertainty"]
    traj = simulate(parse_experiment(data))
    m = compute_metrics(traj)
    assert m["fell"] or m["constraint_violated"]


@pytest.mark.slow
def test_robust_bisection_over_the_box():
    """The acceptance: 16 vertices, the nominal point and 50 seeded random plants in the box."""
    plants = [dict(zip(BOX, c, strict=True)) for c in itertools.product(*BOX.values())]
    plants.append({"m_a": 0.1, "m_b": 0.03, "m_s": 1.0, "T_max": 0.85})
    rng = np.random.default_rng(2026)
    plants += [{k: float(rng.uniform(*b)) for k, b in BOX.items()} for _ in range(50)]
    for plant in plants:
        traj, m = _run_on_plant(plant)
        _assert_robust_success(traj, m)


def test_without_uncertainty_the_paper_rg_case_is_unchanged(paper_dir):
    traj = simulate(load_experiment(paper_dir / "rg.toml"))
    m = compute_metrics(traj)
    assert abs(m["max_alpha"] - 2.37475) < 1e-4  # regression pin: README table, before this work
    assert abs(m["settling_time"] - 10.2) < 1e-9


def test_geometric_bracket_removes_the_edge_stall(paper_dir):
    """At rest 0.005 rad inside the admissible edge the largest admissible first step is about
    c = 2e-3, below what tolerance 0.01 can return: plain bisection holds forever."""
    from coopctl.plants.rod.equilibria import attainable_interval

    lo, _ = attainable_interval(ModelParams(T_max=0.85))
    sets = [f"initial.alpha={lo + 0.025!r}", "reference.alpha=1.6", "governor.kind='bisection'",
            "simulation.duration=40.0"]
    path = paper_dir.parent / "studies" / "basin.toml"
    m_new = compute_metrics(simulate(load_experiment(path, sets)))
    m_old = compute_metrics(simulate(load_experiment(path, [*sets, "governor.bisection.min_step=100.0"])))
    assert m_new["success"] and abs(m_new["final_alpha"] - 1.6) < 0.01
    assert not m_old["success"] and abs(m_old["final_alpha"] - (lo + 0.025)) < 0.01


# --- part 2: bad input, ERG and MPC over the box, noise, rod torque ------------------------------

@pytest.mark.parametrize("change, match", [
    ({"uncertainty": {"noise": {"alpha": -0.1}}}, r"uncertainty\.noise\.alpha = -0\.1: out of range"),
    ({"uncertainty": {"noise": {"gamma": 0.1}}}, r"unknown key uncertainty\.noise\.gamma"),
    ({"uncertainty": {"noise": 0.1}}, r"uncertainty\.noise: expected a table"),
    ({"disturbances": {"noise_bound": {"alpha": -0.01}}}, r"disturbances\.noise_bound\.alpha = -0\.01"),
    ({"disturbances": {"noise_bound": {"theta": 0.01}}}, r"unknown key disturbances\.noise_bound\.theta"),
    ({"disturbances": {"noise_bound": {"alpha": 0.01}, "noise_states": ["alpha"], "noise_std": [0.01]}},
     r"disturbances\.noise_bound\.alpha: the state already has Gaussian noise"),
    ({"uncertainty": {"disturbance_torque": [0.01, -0.01]}}, r"uncertainty\.disturbance_torque .*lo > hi"),
    ({"uncertainty": {"disturbance_torque": [0.01]}}, r"uncertainty\.disturbance_torque: expected an interval"),
    ({"uncertainty": {"model": {"rod_torque": [0, 1]}}}, r"uncertainty\.model\.rod_torque"),
    ({"model": {"rod_torque": 0.01}}, r"model\.rod_torque: set the plant's rod torque with disturbances"),
    ({"uncertainty": {"enabled": "yes"}}, r"uncertainty\.enabled: expected true or false"),
])
def test_bad_part2_input_is_named(change, match):
    data = robust_file()
    for section, table in change.items():
        if section == "uncertainty":
            data["uncertainty"] = {**data["uncertainty"], **table}
        else:
            data[section] = table
    with pytest.raises(ConfigError, match=match):
        parse_experiment(data)


def test_lyapunov_erg_refuses_uncertainty():
    data = robust_file(governor={"kind": "erg", "erg": {"dsm": "lyapunov"}})
    with pytest.raises(ConfigError, match="does not support \\[uncertainty\\]"):
        build_governor(parse_experiment(data))


@pytest.mark.parametrize("kind", ["erg", "mpc"])
def test_robust_erg_and_mpc_keep_the_rod_up_on_the_worst_plant(kind):
    """The heavy, weak plant with the rod torque pushing it over: the nominal governor drops it or
    breaks a bound, the robust one (same plant, box of the study) does not."""
    plant = {**EXTREMES[0]}
    extra = {"governor": {"kind": kind}, "disturbances": {"rod_torque": 0.01}}
    data = robust_file(model=plant, **extra)
    data["uncertainty"]["disturbance_torque"] = [-0.01, 0.01]
    traj = simulate(parse_experiment(data))
    _assert_robust_success(traj, compute_metrics(traj))
    data["uncertainty"]["enabled"] = False
    m = compute_metrics(simulate(parse_experiment(data)))
    assert m["fell"] or m["constraint_violated"]


def test_rod_torque_moves_the_rest_point_as_the_torque_balance_says():
    """Feedforward law, controller model = plant, torque tau_d on the joint: at rest
    k_palpha (v - alpha) + tau_d = 0, so alpha = v + tau_d / k_palpha (hand-derived)."""
    data = {"model": {"T_max": 5.0}, "disturbances": {"rod_torque": 0.05}, "reference": {"alpha": 1.2},
            "simulation": {"duration": 30.0}}
    traj = simulate(parse_experiment(data))
    assert abs(traj.states[-1, 2] - (1.2 + 0.05)) < 1e-4


def test_uniform_noise_statistics_and_bounds():
    """Uniform within +-bound: never outside, mean about 0, variance about bound^2 / 3."""
    from coopctl.simulation import MeasurementNoise

    exp = parse_experiment({"disturbances": {"noise_bound": {"alpha": 0.004, "x": 0.001}, "noise_seed": 3}})
    d = MeasurementNoise(exp).draw(20000)
    assert np.all(np.abs(d[:, 2]) <= 0.004) and np.all(np.abs(d[:, 0]) <= 0.001)
    assert np.all(d[:, [1, 3, 4, 5, 6]] == 0)
    assert abs(d[:, 2].mean()) < 3 * 0.004 / math.sqrt(3 * 20000)
    assert abs(d[:, 2].var() / (0.004**2 / 3) - 1) < 0.05
    assert np.array_equal(MeasurementNoise(exp).draw(5), MeasurementNoise(exp).draw(5))


def test_noise_tightening_covers_the_direct_effect_on_f_t():
    """The f_t tightening is at least the first-order direct effect of the alpha noise on f_t
    worked by hand: (k_palpha + M_a L g |sin alpha|) b / (0.98 T_max L), at its smallest alpha."""
    data = robust_file(disturbances={"controller_sample_time": 0.00025})
    data["uncertainty"]["noise"] = {"alpha": 0.005}
    exp = parse_experiment(data)
    ctx = build_context(exp)
    nominal = build_context(parse_experiment(robust_file(disturbances={"controller_sample_time": 0.00025})))
    ratio = ctx.constraints.f_t_limit / nominal.constraints.f_t_limit
    direct = 1.0 * 0.005 / (0.98 * 0.85 * L)  # k_palpha b at sin(alpha) -> 0, the least it can be
    assert 1 - ratio >= direct
    assert 1 - ratio < 0.1  # and not absurdly conservative
    assert ctx.constraints.alpha_hi <= nominal.constraints.alpha_hi - 0.005


def test_robust_update_cost_is_reported():
    traj, m = _run_on_plant({"m_a": 0.1, "m_b": 0.03, "m_s": 1.0, "T_max": 0.85},
                            simulation={"duration": 4.0})
    assert m["scenarios"] == 16
    assert m["scenario_steps"] == traj.scenario_steps > 0
    # every update's rollouts ran at most 16 scenarios of 1500 steps (plus the ones stopped early)
    assert m["scenario_steps"] <= sum(u[2] for u in traj.updates) * 16 * 1500 + 16 * 1500


# --- sampled, delayed prediction ------------------------------------------------------------------

@pytest.mark.parametrize("governor, disturbances, match", [
    ({"predict_sampled": True}, {}, r"governor\.predict_sampled = true needs a sampled controller"),
    ({"predict_sampled": True, "sampled_horizon": 20.0}, {"controller_sample_time": 0.00025},
     r"governor\.sampled_horizon = 20\.0 s: out of range"),
    ({"predict_sampled": True, "sampled_horizon": 0.0123}, {"controller_sample_time": 0.00025},
     r"governor\.sampled_horizon .* whole multiple"),
])
def test_bad_sampled_prediction_input(governor, disturbances, match):
    data = {"governor": {"kind": "bisection", **governor}, "disturbances": disturbances}
    with pytest.raises(ConfigError, match=match):
        parse_experiment(data)


def test_sampled_prediction_matches_the_sampled_plant():
    """The governor's sampled prediction from the actuator FIFO's contents is the simulator's own
    sampled loop (same functions, same step): identical end state and margins."""
    from coopctl.kernel import sampled_functions
    from coopctl.rollout import DelayLine

    data = {"model": {"T_max": 0.85}, "governor": {"kind": "bisection", "predict_sampled": True,
                                                   "sampled_horizon": 0.0, "horizon": 2.0,
                                                   "terminal_condition": False},
            "disturbances": {"controller_sample_time": 0.00025, "actuator_delay": 0.0005}}
    exp = parse_experiment(data)
    ctx = build_context(exp)
    s0 = np.array([0.0, 0.0, 1.6, 0.1, 1.5, 0.2, 0.0])
    v_old, v = np.array([0.0, 1.6]), np.array([0.3, 2.0])
    pm = exp.model.vector()
    pc = controller_vector(exp.controller, exp.controller_estimate)
    ctrl, _ = sampled_functions()
    delay = DelayLine(2, np.asarray(ctrl(s0, v_old, pm, pc)).ravel())
    ctx.delay_line = delay
    res = ctx.predict_robust(s0, v, stop_on_violation=False)
    assert delay.pos == 0  # the prediction does not touch the controller's FIFO
    plant = Rollout(pm, pc, ctx.constraints.vector(), 0.00025)
    ref = plant.run_sampled(s0, v, 8000, 1, DelayLine(2, np.asarray(ctrl(s0, v_old, pm, pc)).ravel()))
    assert res.steps[0] == 8000
    assert np.array_equal(res.s_end[0], ref.s_end)
    np.testing.assert_array_equal(res.min_margins, ref.min_margins)


def test_sampled_prediction_run_is_safe_and_reports_its_cost():
    data = robust_file(governor={"predict_sampled": True},
                       disturbances={"controller_sample_time": 0.00025, "actuator_delay": 0.00025},
                       model=EXTREMES[0], simulation={"duration": 8.0})
    exp = parse_experiment(data)
    governor = build_governor(exp)
    traj = simulate(exp, governor=governor)
    m = compute_metrics(traj)
    assert np.vstack([traj.margins, traj.switch_margins]).min() >= 0 and not m["fell"]
    # an accepted check runs every scenario: 1 s sampled = 4000 plant steps, then 1400 continuous steps
    ctx = governor.context
    res = ctx.predict_robust(traj.states[-1], traj.applied[-1])
    assert res.admissible and np.all(res.steps == 4000 + 1400)
    assert res.steps.size == 16


def test_erg_predicts_sampled_too():
    data = robust_file(governor={"kind": "erg", "predict_sampled": True},
                       disturbances={"controller_sample_time": 0.00025, "actuator_delay": 0.00025},
                       simulation={"duration": 1.0})
    governor = build_governor(parse_experiment(data))
    assert governor.context.sampled is not None
    traj = simulate(parse_experiment(data), governor=governor)
    # one check per update, 16 scenarios of 5400 steps when accepted
    assert traj.scenario_steps >= 16 * 5400
    with pytest.raises(ConfigError, match="trajectory_horizon must be 0"):
        build_governor(parse_experiment(robust_file(
            governor={"kind": "erg", "predict_sampled": True, "erg": {"trajectory_horizon": 5.0}},
            disturbances={"controller_sample_time": 0.00025})))


def test_time_in_violation_matches_the_fall(paper_dir):
    """Ungoverned at T_max = 0.85 N the rod passes alpha_max - 0.02 (closed form) and stays fallen:
    the time in violation is at least the time from that crossing to the end."""
    traj = simulate(load_experiment(paper_dir / "no_rg.toml"))
    m = compute_metrics(traj)
    Ma = apparent_mass(0.1, 0.03)
    a_hi = math.acos(-0.85 / (Ma * G)) - 0.02
    t_cross = traj.t[np.argmax(traj.states[:, 2] > a_hi)]
    h = traj.t[1] - traj.t[0]
    assert traj.t[-1] - t_cross - h <= m["time_in_violation_s"] <= traj.t[-1]
    assert m["time_in_violation_s"] > 20.0  # the fall happens at 5.9 s of 30 s
