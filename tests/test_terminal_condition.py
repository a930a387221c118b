"""The terminal condition (issue 28): on lightly damped rods whose 15 s predictions are admissible but
whose rods peak after the horizon, no governor violates on the true plant, judged by this test's own
arithmetic (``tests/judge.py``), and every run reaches its target.

Cases A-D are ``experiments/sound/case_*.toml`` (15 s horizon, 800 s runs) and
``case_*_horizon40.toml`` (40 s, 600 s runs).  The certified set is the modal Lyapunov ellipsoid
(``native/certificate.c``), which a prediction from the paper's start enters within a few seconds for a
small first step (case A: 2.6 s for 1/16 of the way; the A'P + PA = -I ellipsoid of before needed
74.6 s at the soonest, and every case held its start).  With the slowest modes at -0.019 to -0.027 1/s
the runs still take minutes to settle.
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
IDS = [f"{c}{'-' + s[0] if s else ''}" for c, s in CASES]


def _settled(traj) -> tuple[bool, float | None]:
    """Whether the run ended at rest on its target (the robust target under ``[uncertainty]``), by this
    test's arithmetic: the applied reference within 1e-6 of the governor's target, held over the run's
    last 5 s, and |x_dot|, |alpha_dot| < 1e-3 at its end; and the first time the applied reference was
    the target.  Under mismatch the rod rests at the true plant's equilibrium for the target, not at it."""
    target = np.asarray(traj.target, dtype=float)
    on = np.all(np.abs(traj.applied - target) <= 1e-6, axis=1)
    tail = traj.t >= traj.t[-1] - 5.0
    s = traj.states[-1]
    settled = bool(np.all(on[tail]) and abs(s[1]) < 1e-3 and abs(s[3]) < 1e-3)
    return settled, (float(traj.t[np.argmax(on)]) if on.any() else None)


@pytest.mark.parametrize("horizon", ["", "_horizon40"], ids=["15s", "40s"])
@pytest.mark.parametrize("case,sets", CASES, ids=IDS)
def test_no_violation_and_the_target_reached(case, sets, horizon):
    """0 violations and 0 falls on the true plant, and the run settles on its target, with the 15 s horizon
    and with 40 s (settling times measured: 93-484 s with 40 s, 158-645 s with 15 s)."""
    traj, margins, fell = _judged(SOUND / f"{case}{horizon}.toml", sets)
    bad = {k: v for k, v in margins.items() if v < -ROUND_OFF}
    assert not bad and not fell, (bad, fell)
    settled, reached = _settled(traj)
    assert settled, (reached, traj.applied[-1], traj.target)


def test_the_finite_horizon_verdict_breaks_case_a():
    """The violation issue 28 reported (f_t -0.027 N m): the 15 s finite-horizon verdict on case A."""
    _, margins, _ = _judged(SOUND / "case_a.toml", ("governor.terminal_condition=false", "simulation.duration=80.0"))
    assert margins["tangential_force"] < -0.02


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
