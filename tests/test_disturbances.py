"""Mismatch, measurement noise, actuator delay and a sampled controller as experiment keys."""

import math

import numpy as np
import pytest

from coopctl.config import load_experiment, parse_experiment
from coopctl.metrics import compute_metrics
from coopctl.rollout import DelayLine
from coopctl.simulation import simulate
from coopctl.spec import ConfigError


@pytest.mark.parametrize(("data", "pattern"), [
    ({"disturbances": {"noise_states": ["gamma"], "noise_std": [0.1]}}, r"unknown state 'gamma'"),
    ({"disturbances": {"noise_states": ["alpha"], "noise_std": []}}, r"one value per noise state"),
    ({"disturbances": {"noise_states": ["alpha"], "noise_std": [-0.1]}}, r"must be a finite number >= 0"),
    ({"disturbances": {"actuator_delay": 0.002}}, r"needs disturbances\.controller_sample_time > 0"),
    ({"disturbances": {"controller_sample_time": 0.001, "actuator_delay": 0.0015}}, r"whole multiple"),
    ({"disturbances": {"controller_sample_time": -0.001}}, r"controller_sample_time"),
    ({"controller_model": {"T_max": -1.0}}, r"controller_model\.T_max"),
    ({"initial": {"at_equilibrium": True, "beta": 1.0}}, r"initial\.beta cannot be given"),
])
def test_bad_disturbances(data, pattern):
    with pytest.raises(ConfigError, match=pattern):
        parse_experiment(data)


def test_sampled_controller_converges_to_continuous(paper_dir):
    cont = compute_metrics(simulate(load_experiment(paper_dir / "feedforward.toml")))
    fast = compute_metrics(simulate(load_experiment(paper_dir / "feedforward.toml",
                                                    ["disturbances.controller_sample_time=0.0005"])))
    assert fast["ise_alpha"] == pytest.approx(cont["ise_alpha"], rel=2e-3)
    assert fast["final_alpha"] == pytest.approx(cont["final_alpha"], abs=1e-4)


def test_delay_line_is_a_fifo():
    d = DelayLine(2, np.zeros(4))
    out = [d.push(np.full(4, k))[0] for k in (1.0, 2.0, 3.0, 4.0)]
    assert out == [0.0, 0.0, 1.0, 2.0]


def _onset(traj) -> int:
    """First fine-grid index at which the state leaves its initial rest."""
    return int(np.flatnonzero(np.abs(traj.states - traj.states[0]).max(axis=1) > 0)[0])


@pytest.mark.parametrize("d", [1, 7])
def test_actuator_delay_shifts_the_response_by_exactly_d_samples(paper_dir, d):
    """At rest at an equilibrium, the governor's first update (t = 0.2 s) steps the reference; the command
    computed then reaches the plant d samples later: the rod leaves its rest exactly d samples (d ms) later,
    and the first moved sample is the undelayed one's, shifted (the same command acting on the same rest)."""
    base = ["initial.alpha=2.0", "initial.at_equilibrium=true", "initial.x=0.0", "simulation.duration=0.4",
            "disturbances.controller_sample_time=0.001"]
    now = simulate(load_experiment(paper_dir / "rg.toml", base))
    late = simulate(load_experiment(paper_dir / "rg.toml", [*base, f"disturbances.actuator_delay={d * 0.001}"]))
    per_sample = int(round(0.001 / now.experiment.fine_step))
    k0 = _onset(now)
    assert now.t[k0 - 1] == pytest.approx(0.2)  # the step is the governor's first update
    assert _onset(late) == k0 + d * per_sample
    assert np.array_equal(late.states[k0 + d * per_sample], now.states[k0])


def test_gaussian_noise_statistics_match_the_configured_std(paper_dir):
    """The draws: zero mean and the configured std per state (20000 draws: 3-sigma bands), zero elsewhere;
    and in a run, the governor's readings minus the true states (149 readings) have that std too."""
    from coopctl.simulation import MeasurementNoise, build_governor

    sets = ["governor.kind='bisection'", "disturbances.noise_states=['alpha','beta']",
            "disturbances.noise_std=[0.003,0.001]", "disturbances.noise_seed=4"]
    exp = load_experiment(paper_dir / "rg.toml", sets)
    n = 20000
    draws = MeasurementNoise(exp).draw(n)
    for col, sd in ((2, 0.003), (4, 0.001)):
        assert abs(draws[:, col].mean()) < 3 * sd / math.sqrt(n)
        assert abs(draws[:, col].std() / sd - 1) < 3 / math.sqrt(2 * n)
    assert np.all(draws[:, [0, 1, 3, 5, 6]] == 0)
    assert abs(np.corrcoef(draws[:, 2], draws[:, 4])[0, 1]) < 3 / math.sqrt(n)
    # end to end: what the governor reads
    gov = build_governor(exp)
    readings = []
    real = gov.update

    def update(t, s, r):
        readings.append((t, s.copy()))
        return real(t, s, r)

    gov.update = update
    traj = simulate(exp, governor=gov)
    h = exp.fine_step
    err = np.array([s - traj.states[int(round(t / h))] for t, s in readings])
    assert len(err) == 149
    assert np.all(err[:, [0, 1, 3, 5, 6]] == 0)
    for col, sd in ((2, 0.003), (4, 0.001)):
        assert abs(err[:, col].std() / sd - 1) < 0.25  # 149 readings: sd of the ratio about 0.06


def test_noise_is_seeded(paper_dir):
    sets = ["governor.kind='bisection'", "disturbances.noise_states=['alpha','beta']",
            "disturbances.noise_std=[0.003,0.003]", "disturbances.controller_sample_time=0.001"]
    runs = [simulate(load_experiment(paper_dir / "rg.toml", [*sets, f"disturbances.noise_seed={s}"]))
            for s in (1, 1, 2)]
    assert np.array_equal(runs[0].states, runs[1].states)
    # another seed: another noise, so another run; its effect is of the noise's size (3 mrad), not more
    diff = np.abs(runs[0].states[:, 2] - runs[2].states[:, 2]).max()
    assert 1e-6 < diff < 0.05


def test_controller_mismatch_offsets_alpha_and_integral_removes_it(paper_dir):
    sets = ["controller_model.m_a=0.12", "simulation.duration=60.0"]
    off = compute_metrics(simulate(load_experiment(paper_dir / "feedforward.toml", sets)))
    assert abs(off["final_error_alpha"]) > 0.01  # wrong gravity compensation: a steady offset
    fixed = compute_metrics(simulate(load_experiment(paper_dir / "feedforward.toml",
                                                     [*sets, "controller.k_i=0.5"])))
    assert abs(fixed["final_error_alpha"]) < abs(off["final_error_alpha"]) / 5


def test_initial_at_equilibrium(paper_dir):
    exp = load_experiment(paper_dir / "rg.toml", ["initial.alpha=2.0", "initial.at_equilibrium=true"])
    traj = simulate(load_experiment(paper_dir / "rg.toml", ["initial.alpha=2.0", "initial.at_equilibrium=true",
                                                            "reference.alpha=2.0", "reference.x=0.0",
                                                            "simulation.duration=2.0"]))
    assert np.max(np.abs(traj.states[:, 2] - 2.0)) < 1e-9  # at rest, nothing moves
    assert exp.initial.beta != math.pi / 2
