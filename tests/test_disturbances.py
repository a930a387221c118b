"""Mismatch, measurement noise, actuator delay and a sampled controller as experiment keys."""

import math

import numpy as np
import pytest

from coopctl.config import load_experiment, parse_experiment
from coopctl.integrator import DelayLine
from coopctl.metrics import compute_metrics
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


def test_actuator_delay_changes_the_response(paper_dir):
    base = ["disturbances.controller_sample_time=0.001"]
    a = compute_metrics(simulate(load_experiment(paper_dir / "feedforward.toml", base)))
    b = compute_metrics(simulate(load_experiment(paper_dir / "feedforward.toml",
                                                 [*base, "disturbances.actuator_delay=0.01"])))
    assert a["ise_alpha"] != b["ise_alpha"]


def test_noise_is_seeded(paper_dir):
    sets = ["governor.kind='bisection'", "disturbances.noise_states=['alpha','beta']",
            "disturbances.noise_std=[0.003,0.003]", "disturbances.controller_sample_time=0.001"]
    runs = [simulate(load_experiment(paper_dir / "rg.toml", [*sets, f"disturbances.noise_seed={s}"]))
            for s in (1, 1, 2)]
    assert np.array_equal(runs[0].states, runs[1].states)
    assert not np.array_equal(runs[0].states, runs[2].states)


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
