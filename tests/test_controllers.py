"""The pre-stabilizing controllers: inner-loop sign, mapping, both thrust laws, saturations."""

import functools
import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from coopctl.plants.rod.closed_loop import symbols
from coopctl.plants.rod.control_laws import ControllerParams, controller_vector, gamma_of
from coopctl.plants.rod.model import ModelParams

MODEL = ModelParams()


@functools.lru_cache(maxsize=1)
def signals():
    y = symbols()
    names = ("f_t", "theta_d", "beta_d", "u1", "u2", "u3", "u2_request", "torque_alpha", "force_x", "u_ff")
    return names, ca.Function("sig_test", [y.s, y.v, y.pm, y.pc], [ca.vertcat(*[y.signals[n] for n in names])])


def evaluate(state, ref=(0.5, 3 * math.pi / 4), law="feedforward", model=MODEL):
    names, f = signals()
    ctrl = ControllerParams(thrust_law=law)
    out = np.asarray(f(np.asarray(state, float), np.asarray(ref, float), model.vector(),
                       controller_vector(ctrl, model))).ravel()
    return dict(zip(names, out, strict=True))


def test_inner_loop_stable_sign():
    # beta below beta_d must give a positive torque (u2 = -k_pbeta (beta - beta_d) - k_vbeta beta_dot)
    sig = evaluate([0, 0, math.pi / 2, 0, math.pi / 2, 0, 0])
    assert sig["beta_d"] > math.pi / 2
    assert sig["u2"] > 0
    assert sig["u2"] == pytest.approx(MODEL.tau_max)  # the request (about 3.4 N m) saturates


def test_mapping_and_gamma():
    sig = evaluate([0, 0, math.pi / 2, 0, math.pi / 2, 0, 0])
    gamma = gamma_of(2.4, MODEL.T_max, MODEL.L)
    assert sig["f_t"] == pytest.approx(1.0 * math.pi / 4)  # k_palpha * alpha_err, no gravity at pi/2
    assert sig["theta_d"] == pytest.approx(gamma * math.atan(2.4 * sig["f_t"]))


def test_nominal_law_limit_at_zero_force():
    # alpha = alpha_d = pi/2 at rest: f_t = 0, u_n -> 1/(gamma eps), u1 = u_n / L
    sig = evaluate([0.5, 0, math.pi / 2, 0, math.pi / 2, 0, 0], ref=(0.5, math.pi / 2), law="nominal")
    gamma = gamma_of(2.4, MODEL.T_max, MODEL.L)
    assert sig["u1"] == pytest.approx(1 / (gamma * 2.4 * MODEL.L))


@given(st.floats(0.3, 2.8), st.floats(-0.4, 0.4), st.floats(-0.5, 0.5))
def test_feedforward_torque_equals_f_t_when_unsaturated(alpha, dtheta, alpha_dot):
    sig = evaluate([0, 0, alpha, alpha_dot, 0, 0, 0])
    theta = sig["theta_d"] + dtheta
    sig = evaluate([0, 0, alpha, alpha_dot, alpha + theta, 0, 0])
    ratio = sig["f_t"] / math.sin(theta) if abs(math.sin(theta)) > 1e-9 else math.inf
    if 0 <= ratio <= MODEL.T_max * MODEL.L:
        assert sig["torque_alpha"] == pytest.approx(sig["f_t"], abs=1e-12)
    # the thrust stays within its saturation whatever theta
    assert 0 <= sig["u1"] <= MODEL.T_max + 1e-12


def test_ugv_feedforward_cancels_thrust():
    sig = evaluate([0.1, 0.2, 2.0, 0.1, 1.2, 0.0, 0])
    assert sig["force_x"] == pytest.approx(sig["u_ff"])  # u3 + u1 cos(beta) = u_ff while u3 is unsaturated
    assert sig["u_ff"] == pytest.approx(20 * (0.5 - 0.1) - 8.5 * 0.2)


def test_saturations_hold():
    low = ModelParams(T_max=0.85)
    sig = evaluate([-5.0, 0, 1.0, 0, 1.0 + 1.4, 0, 0], ref=(5.0, 2.2), model=low)
    assert abs(sig["u3"]) <= low.F_max and abs(sig["u2"]) <= low.tau_max and 0 <= sig["u1"] <= low.T_max
