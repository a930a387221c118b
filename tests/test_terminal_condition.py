"""The terminal condition (issue 28): on lightly damped rods whose 15 s predictions are admissible but
whose rods peak after the horizon, no governor violates on the true plant, judged by this test's own
arithmetic (``tests/judge.py``), and where the horizon suffices the target is reached.

Cases A-D are ``experiments/sound/case_*.toml``: with a 15 s horizon none of their predictions from the
paper's start enters a certified set (the slowest modes decay at 0.019-0.027 1/s), so each governor
holds its start, at rest, which the start check accepts.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from judge import ROUND_OFF, independent_margins

from coopctl.config import load_experiment, parse_experiment
from coopctl.metrics import compute_metrics
from coopctl.simulation import simulate
from coopctl.spec import ConfigError
from governors.base import GovernorError

SOUND = Path(__file__).resolve().parent.parent / "experiments" / "sound"


def _judged(path, sets=()):
    traj = simulate(load_experiment(path, list(sets)))
    margins = independent_margins(traj)
    alpha = traj.states[:, 2]
    fell = bool(np.any(alpha >= math.pi - 1e-9) or np.any(alpha <= 1e-9))
    return traj, margins, fell


CASES = [("case_a", ()), ("case_b", ()), ("case_c", ()), ("case_d", ()),
         ("case_b", ("model.I_b=20.0",)), ("case_c", ("model.I_b=20.0",)), ("case_c", ("model.I_b=35.0",)),
         ("case_d", ("model.I_b=20.0",)), ("case_d", ("model.I_b=35.0",))]


@pytest.mark.parametrize("case,sets", CASES, ids=[f"{c}{'-' + s[0] if s else ''}" for c, s in CASES])
def test_no_violation_on_the_true_plant(case, sets):
    traj, margins, fell = _judged(SOUND / f"{case}.toml", sets)
    bad = {k: v for k, v in margins.items() if v < -ROUND_OFF}
    assert not bad and not fell, (bad, fell)
    # the reason it holds: no 15 s prediction from the start enters a certified set; the start is at rest
    assert np.array_equal(traj.applied[-1], traj.applied[0])


SAMPLED = ("disturbances.controller_sample_time=0.00025", "disturbances.actuator_delay=0.00025",
           "governor.predict_sampled=true", "simulation.duration=40.0")


@pytest.mark.parametrize("case", ["case_b", "case_c"])
def test_sampled_delayed_predictions_keep_the_true_plant_admissible(case):
    """Issue 30: a 0.25 ms controller with one sample of delay, predicted as sampled for 1 s and
    continuous after, the terminal condition on the continuous rest.  With the finite-horizon verdict
    case C broke the f_t bound (-0.099 N m within 40 s)."""
    traj, margins, fell = _judged(SOUND / f"{case}.toml", SAMPLED)
    assert min(margins.values()) >= -ROUND_OFF and not fell, margins
    if case == "case_c":
        _, finite, _ = _judged(SOUND / f"{case}.toml", (*SAMPLED, "governor.terminal_condition=false"))
        assert finite["tangential_force"] < -0.05


def test_case_a_reaches_its_target_when_the_horizon_suffices():
    """With a 100 s horizon the predictions enter (measured: 74.6 s from the start at the soonest), and the
    run settles on the target with no violation; the finite-horizon verdict broke the f_t bound here."""
    traj, margins, fell = _judged(SOUND / "case_a.toml", ("governor.horizon=100.0", "simulation.duration=150.0"))
    assert min(margins.values()) >= -ROUND_OFF and not fell
    m = compute_metrics(traj)
    assert m["success"] and m["settling_time"] < 100.0
    finite, fmargins, _ = _judged(SOUND / "case_a.toml", ("governor.terminal_condition=false",))
    assert fmargins["tangential_force"] < -0.02  # the violation issue 28 reported (-0.027 N m)


@st.composite
def slow_rods(draw):
    """A slow, lightly damped rod at rest at an admissible equilibrium, and a random desired reference."""
    law = draw(st.sampled_from(["feedforward", "nominal"]))
    data = {
        "model": {"T_max": 0.85, "I_b": draw(st.floats(10.0, 45.0)), "zeta_alpha": draw(st.floats(0.0, 0.05))},
        "controller": {"thrust_law": law, "k_valpha": draw(st.floats(0.7, 1.5))},
        "initial": {"x": draw(st.floats(-0.5, 0.5)), "alpha": draw(st.floats(0.8, 2.3)), "at_equilibrium": True},
        "reference": {"x": draw(st.floats(-1.0, 1.0)), "alpha": draw(st.floats(0.3, 2.8))},
        "governor": {"kind": "bisection", "period": 0.2, "horizon": 15.0, "prediction_step": 0.01},
        "simulation": {"duration": 12.0, "step": 0.01, "output_step": 0.01},
    }
    return data


@settings(max_examples=10)
@given(data=slow_rods())
def test_recursive_feasibility_on_the_exact_model(data):
    """The plant steps as the prediction does (simulation.step = governor.prediction_step, exact model):
    before every update, the reference held since the last one is still admissible from the state the
    plant reached (recursive feasibility: what was accepted stays acceptable), and nothing violates on
    the plant (the judge's arithmetic)."""
    from coopctl.simulation import build_governor

    try:
        exp = parse_experiment(data)
        governor = build_governor(exp)
    except ConfigError:
        assume(False)
    checks = []
    update = governor.update

    def checked(t, s, r):
        held = governor.v.copy()
        checks.append(governor.context.admissible(s, held) or _at_rest_start(governor, s, held))
        return update(t, s, r)

    governor.update = checked
    try:
        traj = simulate(exp, governor=governor)
    except GovernorError:
        assume(False)  # a start the start check refuses: not this property's business
    margins = independent_margins(traj)
    assert min(margins.values()) >= -ROUND_OFF, margins
    assert checks and all(checks)


def _at_rest_start(governor, s, v) -> bool:
    """v is the start, held at rest (the start check's second rule)."""
    return bool(governor.context.at_rest(s, v))


@pytest.mark.slow
@settings(max_examples=60)
@given(data=slow_rods())
def test_recursive_feasibility_on_the_exact_model_60(data):
    """The property above over 60 rods (``pytest -m slow``)."""
    test_recursive_feasibility_on_the_exact_model.hypothesis.inner_test(data)
