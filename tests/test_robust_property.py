"""Property tests of the robust governors on the true plant (hypothesis; ``ci`` profile: 20
examples per governor, ``thorough``: 500).  Kept in a file of their own so that a parallel run
can put them beside the other robust tests."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from test_robust import true_plant_checks

from coopctl.config import parse_experiment
from coopctl.metrics import compute_metrics
from coopctl.plants.rod.model import ModelParams
from coopctl.simulation import build_context, simulate

# --- property test ------------------------------------------------------------------------------

KEYS = ("m_a", "m_b", "m_s", "T_max", "I_b", "zeta_alpha")
NOMINAL = ModelParams(T_max=0.85)
MOVES: dict[str, list[float]] = {}
"""Filled by the property test, read by the test after it: both run on one xdist worker, in order
(their xdist_group; the default run uses --dist loadgroup)."""
ROBUST_KINDS = ("bisection", "erg", "mpc")


@st.composite
def robust_cases(draw):
    keys = draw(st.lists(st.sampled_from(KEYS), min_size=2, max_size=2, unique=True))
    box, plant = {}, {}
    for k in keys:
        half = getattr(NOMINAL, k) * draw(st.floats(0.05, 0.2))
        lo, hi = getattr(NOMINAL, k) - half, getattr(NOMINAL, k) + half
        box[k] = [lo, hi]
        plant[k] = draw(st.floats(lo, hi))
    torque = draw(st.sampled_from([0.0, 0.005, 0.01]))
    box["__torque"] = [-torque, torque]
    plant["__torque"] = draw(st.floats(-torque, torque)) if torque else 0.0
    noise = draw(st.sampled_from([{}, {"alpha": 0.005}, {"x": 0.002, "alpha": 0.005, "beta": 0.005}]))
    if noise:
        noise = {k: v * draw(st.floats(0.2, 1.0)) for k, v in noise.items()}
    start = draw(st.floats(0.0, 1.0))
    reach = draw(st.floats(0.1, 1.5))
    seed = draw(st.integers(0, 2**16))
    return box, plant, noise, start, reach, seed


def _property_case(kind, case):
    box, plant, noise, start, reach, seed = case
    box, plant = dict(box), dict(plant)
    torque_box, torque = box.pop("__torque"), plant.pop("__torque")
    data = {"nominal_model": {"T_max": 0.85}, "model": plant, "controller": {"thrust_law": "feedforward"},
            "governor": {"kind": kind}, "uncertainty": {"model": box, "noise": noise},
            "disturbances": {"rod_torque": torque}, "simulation": {"duration": 6.0}}
    if torque_box[1] > 0:
        data["uncertainty"]["disturbance_torque"] = torque_box
    if noise:
        # the noise reaches the controller too: sampled at 0.25 ms with one sample of delay
        # (linearly stable, see the README); the governor predicts it as continuous
        data["disturbances"].update({"noise_bound": noise, "noise_seed": seed, "controller_sample_time": 0.00025,
                                     "actuator_delay": 0.00025})
    probe = parse_experiment({**data, "initial": {}})
    lo, hi = build_context(probe).constraints.admissible_reference_alpha()
    v0 = lo + start * (hi - lo)
    far = hi if hi - v0 > v0 - lo else lo
    r = float(np.clip(v0 + math.copysign(reach, far - v0), 0.0, math.pi))
    data["initial"] = {"alpha": v0, "at_equilibrium": True}
    data["reference"] = {"x": 0.3, "alpha": r}
    return parse_experiment(data)


@pytest.mark.xdist_group("robust_moves")
@pytest.mark.parametrize("kind", ROBUST_KINDS)
@settings(deadline=None)
@given(case=robust_cases())
def test_property_robust_governors_never_violate_on_the_true_plant(kind, case):
    """Random box (two keys, each half-width 5-20 % of the nominal value, and a rod torque interval
    of 0, +-0.005 or +-0.01 N m), a random true plant and torque inside, bounded noise (none, on
    alpha, or on x, alpha and beta, up to the study's bounds) read by the governor and by a
    controller sampled at 0.25 ms with one sample of delay, a random start at rest in the robust
    set and a desired alpha towards its far side (possibly beyond it).  Judged on the true plant.
    Budget: 20 examples per governor at about 0.3-1.5 s each on 2 cores (6 s runs, 4-8 scenarios)."""
    from governors import GovernorError

    exp = _property_case(kind, case)
    try:
        traj = simulate(exp)
    except GovernorError:  # an inadmissible start is the only refusal allowed
        assume(False)
    margins = np.vstack([traj.margins, traj.switch_margins])
    assert margins.min() >= 0.0
    assert true_plant_checks(traj) >= -1e-9
    m = compute_metrics(traj)
    assert not m["fell"] and not m["violated"]
    MOVES.setdefault(kind, []).append(abs(traj.applied[-1, 1] - traj.applied[0, 1]))


@pytest.mark.xdist_group("robust_moves")
@pytest.mark.parametrize("kind", ROBUST_KINDS)
def test_property_examples_moved_the_reference(kind):
    """At least half of each property test's examples moved the reference by more than 0.1 rad."""
    if kind not in MOVES:
        pytest.skip("the property test did not run in this session")
    assert np.mean(np.array(MOVES[kind]) > 0.1) >= 0.5, MOVES[kind]


