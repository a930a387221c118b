"""The model: M(q), skew symmetry, equilibria, the corrected theta interval, the mapping lemma, Jacobians."""

import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from coopctl.kernel import closed_loop_rhs, first_stage_function, margin_jacobian_function
from coopctl.plants.rod.closed_loop import dynamics, symbols
from coopctl.plants.rod.constraints import ConstraintConfig, ConstraintSet
from coopctl.plants.rod.control_laws import CONTROLLER_PARAM_INDEX as PC_INDEX
from coopctl.plants.rod.control_laws import ControllerParams, controller_vector, gamma_of, theta_d_of
from coopctl.plants.rod.equilibria import (
    attainable_interval,
    equilibrium_state,
    equilibrium_theta,
    jacobians,
    linearize,
    steady_state_inputs,
    theta_interval,
)
from coopctl.plants.rod.model import MODEL_PARAM_INDEX as PM_INDEX
from coopctl.plants.rod.model import ModelParams, accelerations, coriolis_matrix, derived, gravity_vector, mass_matrix
from coopctl.rollout import Linearizer
from coopctl.spec import ConfigError

PAPER = ModelParams()
LOW = ModelParams(T_max=0.85)


def test_derived_quantities():
    d = derived(PAPER)
    assert d["M_t"] == pytest.approx(1.13)
    assert d["M_a"] == pytest.approx(0.03 * 0.625 / 1.25 + 0.1)
    assert d["I_0"] == pytest.approx((0.03 * 0.625**2 + 2.0) / 1.25 + 0.1 * 1.25)


@given(st.floats(0, math.pi), st.floats(-20, 20))
def test_mass_matrix_spd_and_skew_symmetry(alpha, alpha_dot):
    M = mass_matrix(alpha, PAPER)
    assert np.allclose(M, M.T)
    assert np.all(np.linalg.eigvalsh(M) > 0)
    # dM/dt = dM/dalpha * alpha_dot
    da = 1e-6
    Mdot = (mass_matrix(alpha + da, PAPER) - mass_matrix(alpha - da, PAPER)) / (2 * da) * alpha_dot
    N = Mdot - 2 * coriolis_matrix(alpha, alpha_dot, PAPER)
    assert np.allclose(N, -N.T, atol=1e-6 * (1 + abs(alpha_dot)))


def test_matrices_by_hand():
    """M, C and g of eq. roboticsystem1 at hand-computed points (M_a L = 0.14375, I_0 L = 2.16796875)."""
    assert np.allclose(mass_matrix(math.pi / 2, PAPER), [[1.13, -0.14375], [-0.14375, 2.16796875]])
    assert np.allclose(mass_matrix(0.0, PAPER), [[1.13, 0.0], [0.0, 2.16796875]])
    assert np.allclose(coriolis_matrix(0.0, 2.0, PAPER), [[0.0, -0.2875], [0.0, 0.0]])
    assert np.allclose(gravity_vector(0.0, PAPER), [0.0, 0.14375 * 9.81])
    assert np.allclose(gravity_vector(math.pi, PAPER), [0.0, -0.14375 * 9.81])
    # the CasADi branches (symbolic use) agree with the numpy ones
    for a in (0.3, math.pi / 2, 2.8):
        assert np.allclose(np.array(mass_matrix(ca.DM(a), PAPER)), mass_matrix(a, PAPER), rtol=1e-14)
        assert np.allclose(np.array(coriolis_matrix(ca.DM(a), ca.DM(1.7), PAPER)), coriolis_matrix(a, 1.7, PAPER))
        assert np.allclose(np.array(gravity_vector(ca.DM(a), PAPER)).ravel(), gravity_vector(a, PAPER))


# physical quantities that must be positive (typed here from their meaning, not read from the metadata)
POSITIVE = [(ModelParams, n) for n in ("m_a", "I_a", "m_s", "m_b", "L", "I_b", "d_G", "g", "T_max", "tau_max")] + [
    (ControllerParams, n) for n in ("k_px", "k_vx", "k_palpha", "k_valpha", "k_pbeta", "k_vbeta", "epsilon",
                                    "integral_limit")]


@pytest.mark.parametrize(("cls", "name"), POSITIVE, ids=[n for _, n in POSITIVE])
def test_non_positive_physical_parameters_are_refused(cls, name):
    for bad in (0.0, -1e-3):
        with pytest.raises(ConfigError, match=name):
            cls(**{name: bad})


@given(st.floats(0.0, math.pi), st.floats(-5, 5), st.floats(-3, 3), st.floats(-20, 20), st.floats(-3, 3),
       st.floats(-0.2, 0.2), st.floats(-0.1, 0.1))
def test_accelerations_solve_the_euler_lagrange_equations(alpha, x_dot, alpha_dot, force_x, torque, u2, rod):
    """accelerations (written in closed form) against M^-1 (tau - C q_dot - g - friction) from the matrices,
    and I_a beta_dd = u2 - zeta_beta beta_dot."""
    p = PAPER.replace(rod_torque=rod)
    s = np.array([0.3, x_dot, alpha, alpha_dot, 1.0, 0.7, 0.0])
    x_dd, a_dd, b_dd = accelerations(s, force_x, torque, u2, p)
    qd = np.array([x_dot, alpha_dot])
    tau = np.array([force_x - p.zeta_x * x_dot, torque - p.zeta_alpha * alpha_dot + rod])
    want = np.linalg.solve(mass_matrix(alpha, p), tau - coriolis_matrix(alpha, alpha_dot, p) @ qd
                           - gravity_vector(alpha, p))
    assert np.allclose([x_dd, a_dd], want, rtol=1e-10, atol=1e-10)
    assert b_dd == pytest.approx((u2 - p.zeta_beta * 0.7) / p.I_a, rel=1e-12)


def _rhs(s, force_x, torque, p=PAPER):
    return np.asarray(dynamics(ca.DM(s), force_x, torque, 0.0, 0.0, ca.DM(p.vector()))).ravel()


@pytest.mark.parametrize(("alpha", "push"), [(math.pi, 1.0), (0.0, -1.0)])
def test_ground_contact_holds_or_lifts(alpha, push):
    """Resting on the ground (alpha = pi or 0): a torque pressing the rod further into the ground leaves
    alpha_dot = alpha_dd = 0 and x_dd = (force_x - zeta_x x_dot) / M_t (the normal force does no work on
    x); a torque turning it away lifts it off with the free accelerations."""
    s = np.array([0.0, 0.4, alpha, 0.0, alpha, 0.0, 0.0])
    # pressing: gravity alone already presses (M_a L g cos alpha has the sign of -push); add to it
    rest = _rhs(s, 2.0, push * 0.5)
    assert rest[2] == 0.0 and rest[3] == 0.0
    assert rest[1] == pytest.approx((2.0 - 1.5 * 0.4) / 1.13, rel=1e-12)
    # lifting: a torque larger than gravity's 1.41 N m, away from the ground
    lift = _rhs(s, 2.0, -push * 3.0)
    free = accelerations(s, 2.0, -push * 3.0, 0.0, PAPER)
    assert lift[3] == pytest.approx(free[1]) and np.sign(lift[3]) == -push
    assert lift[1] == pytest.approx(free[0])
    # moving away from the ground with alpha_dot: alpha_rate is kept
    s_up = s.copy()
    s_up[3] = -push * 0.1
    assert _rhs(s_up, 0.0, -push * 3.0)[2] == pytest.approx(-push * 0.1)


def test_attainable_interval_published():
    assert attainable_interval(PAPER) == (0.0, math.pi)
    lo, hi = attainable_interval(LOW)
    assert lo == pytest.approx(0.7175, abs=1e-4)
    assert hi == pytest.approx(2.4241, abs=1e-4)


@given(st.floats(0.72, 2.42), st.sampled_from(["nominal", "feedforward"]))
def test_equilibria_satisfy_equilibrium1(alpha, law):
    ctrl = ControllerParams(thrust_law=law)
    s = equilibrium_state(np.array([0.3, alpha]), LOW, ctrl)
    rhs = np.asarray(closed_loop_rhs()(s, [0.3, alpha], LOW.vector(), controller_vector(ctrl, LOW))).ravel()
    assert np.allclose(rhs[:6], 0.0, atol=1e-9)
    u1, u2, u3 = steady_state_inputs(alpha, s[4], LOW, ctrl)
    d = derived(LOW)
    assert u1 * math.sin(s[4] - alpha) == pytest.approx(d["M_a"] * LOW.g * math.cos(alpha), abs=1e-9)
    assert u2 == 0.0
    assert u3 == pytest.approx(-u1 * math.cos(s[4]))


@given(st.floats(0.7176, 2.424))
def test_corrected_theta_interval(alpha):
    lo, hi = theta_interval(alpha, LOW)
    w = derived(LOW)["M_a"] * LOW.g * math.cos(alpha)
    # at both ends the thrust is exactly T_max, in between it is below
    for th in (lo, hi):
        assert w / math.sin(th) == pytest.approx(LOW.T_max, rel=1e-6, abs=1e-9) or abs(w) < 1e-12
    mid = 0.5 * (lo + hi)
    if abs(w) > 1e-9:
        assert 0 <= w / math.sin(mid) <= LOW.T_max + 1e-12
    if alpha > math.pi / 2:
        assert hi <= 0.0  # the paper's interval is wrong on this side: theta is negative here


def test_theta_interval_rejects_unattainable():
    with pytest.raises(ConfigError, match=r"\[0.717"):
        theta_interval(2.6, LOW)


@given(st.floats(1e-3, 1e3), st.floats(0.0, math.pi), st.floats(0.3, 10.0))
def test_mapping_lemma_epsilontuning(eps, alpha, T_max):
    """Lemma epsilontuning: with gamma of eq. gamma, the steady-state thrust is within T_max for any eps."""
    model = ModelParams(T_max=T_max)
    lo, hi = attainable_interval(model)
    alpha = min(max(alpha, lo), hi)
    ctrl = ControllerParams(epsilon=eps)
    theta = equilibrium_theta(alpha, ctrl, model)
    u1 = steady_state_inputs(alpha, theta + alpha, model, ctrl)[0]
    assert 0.0 <= u1 <= T_max * (1 + 1e-9)


@given(st.floats(0.1, 10.0), st.floats(0.3, 10.0))
def test_gamma_maps_the_largest_force_to_a_right_angle(eps, T_max):
    """Eq. gamma's purpose: theta_d = gamma atan(eps f_t) reaches pi/2 exactly at f_t = T_max L (the
    largest tangential force the thrust can make), is below it for smaller forces and odd in f_t."""
    g = gamma_of(eps, T_max, 1.25)
    U = T_max * 1.25
    assert gamma_of(2.4, 5.0, 1.25) == pytest.approx(1.04425, abs=1e-5)  # by hand: pi / (2 atan 15)
    assert g * math.atan(eps * U) == pytest.approx(math.pi / 2, rel=1e-12)
    assert theta_d_of(0.99 * U, eps, g) < math.pi / 2
    assert theta_d_of(-0.5 * U, eps, g) == pytest.approx(-theta_d_of(0.5 * U, eps, g))
    assert theta_d_of(3 * U, eps, g) == math.pi / 2  # saturated beyond


@pytest.mark.parametrize(("law", "alpha"), [("nominal", 1.0), ("nominal", math.pi / 2), ("nominal", 2.3),
                                            ("feedforward", 1.0), ("feedforward", 2.3)])
def test_jacobians_against_finite_differences(law, alpha):
    # (feedforward, pi/2) is the non-differentiable 0/0 point: see the regular-branch test
    ctrl = ControllerParams(thrust_law=law)
    v = np.array([0.2, alpha])
    A, B = jacobians(v, LOW, ctrl, include_integral=True)
    f = closed_loop_rhs()
    pm, pc = LOW.vector(), controller_vector(ctrl, LOW)
    s0 = equilibrium_state(v, LOW, ctrl)
    eps = 1e-7
    for j in range(7):
        ds = np.zeros(7)
        ds[j] = eps
        fd = (np.asarray(f(s0 + ds, v, pm, pc)) - np.asarray(f(s0 - ds, v, pm, pc))).ravel() / (2 * eps)
        assert np.allclose(A[:, j], fd, rtol=1e-5, atol=1e-4), j
    for j in range(2):
        dv = np.zeros(2)
        dv[j] = eps
        fd = (np.asarray(f(s0, v + dv, pm, pc)) - np.asarray(f(s0, v - dv, pm, pc))).ravel() / (2 * eps)
        assert np.allclose(B[:, j], fd, rtol=1e-5, atol=1e-4)


def test_jacobian_regular_branch_at_theta_zero():
    """At alpha_bar = pi/2 the feedforward law is 0/0; the torque's Jacobian is that of f_t, finite."""
    ctrl = ControllerParams(thrust_law="feedforward")
    A, _ = jacobians(np.array([0.0, math.pi / 2]), PAPER, ctrl)
    assert np.all(np.isfinite(A))
    I0L = derived(PAPER)["I_0"] * PAPER.L
    # d alpha_dd / d alpha = (-k_palpha + d/dalpha of the gravity terms, which cancel) / (I_0 L) at sin = 1
    M = mass_matrix(math.pi / 2, PAPER)
    Minv = np.linalg.inv(M)
    assert A[3, 2] == pytest.approx(Minv[1, 1] * (-ctrl.k_palpha) + Minv[1, 0] * 0.0, rel=1e-6)
    # by hand: (M^-1)_22 = M_t / det M = 1.13 / (1.13 I_0 L - (M_a L)^2) = 1.13 / 2.429140625 at sin = 1
    assert A[3, 2] == pytest.approx(-1.13 / 2.429140625, rel=1e-9)
    assert I0L == pytest.approx(2.16796875)


def test_closed_loop_poles_of_attitude_loop():
    ctrl = ControllerParams()
    A, _ = jacobians(np.array([0.5, 3 * math.pi / 4]), PAPER, ctrl)
    ev = np.sort(np.linalg.eigvals(A).real)
    assert ev[0] == pytest.approx(-2859, rel=2e-3)
    assert np.any(np.isclose(ev, -1.03, atol=0.01))
    assert np.all(ev < 0)


def test_stiff_rate_is_the_jacobian_of_the_beta_equation():
    """The integrator's lambda (taken from the model's Jacobian) equals the hand formula, every regime.

    Unsaturated ``(k_vbeta + zeta_beta) / I_a``, saturated ``zeta_beta / I_a``, at random
    parameters; and the rate the integrator's first stage hands out is the same number.
    """
    y = symbols()
    rate = ca.Function("rate", [y.s, y.v, y.pm, y.pc, y.mode], [y.fast_rate_modal])
    first = first_stage_function()
    rng = np.random.default_rng(7)
    base_pm, base_pc = PAPER.vector(), controller_vector(ControllerParams(), PAPER)
    for _ in range(200):
        pm = base_pm * rng.uniform(0.1, 10.0, base_pm.size)
        pc = base_pc * rng.uniform(0.1, 10.0, base_pc.size)
        s, v = rng.normal(size=7), rng.normal(size=2)
        k_vbeta, zeta_beta, I_a = pc[PC_INDEX["k_vbeta"]], pm[PM_INDEX["zeta_beta"]], pm[PM_INDEX["I_a"]]
        hand = {0.0: (k_vbeta + zeta_beta) / I_a, 1.0: zeta_beta / I_a, -1.0: zeta_beta / I_a}
        for mode, expected in hand.items():
            assert float(rate(s, v, pm, pc, mode)) == pytest.approx(expected, rel=1e-12, abs=0)
        _, lam, mode = first(s, v, pm, pc)
        assert float(lam) == pytest.approx(hand[float(mode)], rel=1e-12, abs=0)


def test_one_linearization_for_every_consumer():
    """The compiled linearizer (the MPC's), ``equilibria.linearize`` (the ERG's and the analysis')
    and the margin Jacobian (the ERG's) are the same function's outputs: equal to rounding."""
    ctrl = ControllerParams(thrust_law="feedforward")
    pm, pc = LOW.vector(), controller_vector(ctrl, LOW)
    pk = ConstraintSet.build(ConstraintConfig(input_requests=True), LOW).vector()
    lin = Linearizer(pm, pc, pk)
    rng = np.random.default_rng(3)
    for _ in range(20):
        v = np.array([rng.uniform(-1, 1), rng.uniform(1.0, 2.2)])
        s = equilibrium_state(v, LOW, ctrl) + 0.05 * rng.normal(size=7)
        A, B, f, g, Gs, Gv = lin(s, v)
        for got, want in zip((*linearize(s, v, pm, pc), *margin_jacobian_function()(s, v, pm, pc, pk)),
                             (A, B, f, g, Gs, Gv), strict=True):
            assert np.allclose(np.asarray(got).reshape(want.shape), want, rtol=1e-13, atol=1e-13)
