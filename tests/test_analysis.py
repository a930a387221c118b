"""Stability analysis with python-control: gamma_in, eigenvalues, small-gain verdicts, margins, bad input."""

import json
import math

import numpy as np
import pytest

from coopctl.cli import main
from coopctl.config import parse_experiment
from coopctl.plants.rod.control_laws import ControllerParams
from coopctl.plants.rod.model import ModelParams, mass_matrix
from coopctl.plants.rod.report import analyze
from coopctl.plants.rod.small_gain import (
    analytic_bounds,
    eigenvalue_check,
    gamma_in,
    gamma_in_closed_form,
    gamma_out_linearized,
    linearized_closed_loop,
    loop_margins,
)
from coopctl.spec import ConfigError

ALPHA_D = 3 * math.pi / 4
V = np.array([0.5, ALPHA_D])


def test_gamma_in_equals_closed_form():
    model, ctrl = ModelParams(), ControllerParams()
    g = gamma_in(V, model, ctrl)
    assert g == pytest.approx((ctrl.k_vbeta + model.zeta_beta) / ctrl.k_pbeta, rel=1e-6)  # 0.9667, peak at w = 0
    assert g == pytest.approx(0.967, abs=5e-4)
    assert gamma_in_closed_form(model, ctrl) == pytest.approx(g, rel=1e-6)
    # an underdamped attitude loop resonates: the closed form finds the peak away from w = 0
    light = ControllerParams(k_vbeta=0.01)
    assert gamma_in(V, model, light) == pytest.approx(gamma_in_closed_form(model, light), rel=1e-5)
    assert gamma_in_closed_form(model, light) > (0.01 + model.zeta_beta) / light.k_pbeta


def test_gamma_in_small_only_if_k_p_outgrows_k_v():
    """The lemma's 'arbitrarily small for large gains' needs k_pbeta / k_vbeta -> inf."""
    model = ModelParams()
    both = ControllerParams(k_pbeta=300.0, k_vbeta=285.0)
    only_p = ControllerParams(k_pbeta=300.0)
    assert gamma_in_closed_form(model, both) > 0.9
    assert gamma_in_closed_form(model, only_p) < 0.01


def _feedforward_poles_by_hand(v, model, ctrl):
    """Closed-loop poles of the feedforward law at rest, from the matrices (PAPER_NOTES: unsaturated, the
    torque on the rod is exactly f_t and force_x = u_ff, so beta decouples): the attitude loop's
    I_a s^2 + (k_vbeta + zeta_beta) s + k_pbeta, and det(M s^2 + (K_v + Z) s + K_p) = 0 for (x, alpha)
    (the gravity compensation cancels gravity's derivative when the controller's model is the plant)."""
    att = np.roots([model.I_a, ctrl.k_vbeta + model.zeta_beta, ctrl.k_pbeta])
    M = mass_matrix(v[1], model)
    K = np.diag([ctrl.k_px, ctrl.k_palpha])
    D = np.diag([ctrl.k_vx + model.zeta_x, ctrl.k_valpha + model.zeta_alpha])
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [-np.linalg.solve(M, K), -np.linalg.solve(M, D)]])
    return np.concatenate([att, np.linalg.eigvals(A)])


@pytest.mark.parametrize("T_max", [5.0, 0.85])
def test_feedforward_eigenvalues_match_the_closed_form(T_max):
    model, ctrl = ModelParams(T_max=T_max), ControllerParams(thrust_law="feedforward")
    check = eigenvalue_check(V, model, ctrl)
    assert check["max_relative_difference"] < 1e-5  # python-control against CasADi's Jacobian
    ev = np.sort_complex(check["eigenvalues"])
    hand = np.sort_complex(_feedforward_poles_by_hand(V, model, ctrl))
    assert ev.shape == hand.shape and np.allclose(ev, hand, rtol=1e-8, atol=1e-9)
    # the attitude loop's two poles: -2859 rad/s and -1.03 rad/s (~ -k_pbeta / (k_vbeta + zeta_beta))
    assert np.any(np.isclose(ev.real, -2858.93, rtol=1e-5))
    assert np.any(np.isclose(ev.real, -3 / 2.9, rtol=5e-4))


def test_nominal_eigenvalues_pinned():
    """REGRESSION PIN: the nominal law couples beta into the rod loop, no closed form here; the slow real
    pole -0.85 was read from eigenvalue_check's own output (commit 09c3125) and is cross-checked only
    against CasADi's Jacobian (max_relative_difference)."""
    model, ctrl = ModelParams(T_max=5.0), ControllerParams(thrust_law="nominal")
    check = eigenvalue_check(V, model, ctrl)
    assert check["max_relative_difference"] < 1e-5
    ev = check["eigenvalues"]
    assert np.any(np.isclose(ev.real, -2859, rtol=2e-3))
    real = ev[np.abs(ev.imag) < 1e-9].real
    assert np.min(np.abs(real + 0.85)) < 0.01


def test_singular_point_uses_regular_branch():
    model, ctrl = ModelParams(), ControllerParams(thrust_law="feedforward")
    lin = linearized_closed_loop(np.array([0.0, math.pi / 2]), model, ctrl)
    assert np.all(np.isfinite(lin.A))
    report = analyze(parse_experiment({"reference": {"alpha": math.pi / 2}}))
    assert all(np.isfinite(e).all() for e in np.array(report["eigenvalues"]))
    assert any("regular branch" in n for n in report["notes"])


def test_feedforward_gamma_out_is_trivial():
    assert gamma_out_linearized(V, ModelParams(), ControllerParams(thrust_law="feedforward")) == 0.0


def test_small_gain_verdicts_pinned():
    """Nominal law (gamma_out not trivially 0): the paper's gains satisfy it, a soft k_pbeta does not.

    REGRESSION PIN: the product 0.108 was read from the code's own output (gamma_in 0.967 is checked
    against its closed form above; gamma_out_linearized has no independent value here)."""
    model = ModelParams()
    paper = ControllerParams(thrust_law="nominal")
    g = gamma_in(V, model, paper) * gamma_out_linearized(V, model, paper)
    assert g == pytest.approx(0.108, abs=2e-3) and g < 1
    soft = ControllerParams(thrust_law="nominal", k_pbeta=0.2)
    g_soft = gamma_in(V, model, soft) * gamma_out_linearized(V, model, soft)
    assert g_soft > 1
    # the verdict is only sufficient; at alpha_d = pi/2 the nominal law's linearization is even unstable
    r = analyze(parse_experiment({"controller": {"thrust_law": "nominal"}, "reference": {"alpha": math.pi / 2}}))
    assert not r["small_gain_holds_linearized"] and not r["closed_loop_stable"]


def test_analytic_bound_worked_by_hand():
    """gamma_out of eq. gammaout at the paper's parameters, worked by hand from Appendix outerloopISSproof.

    Derived quantities (section "Problem Statement"): M_t = 1.13 kg, M_a = 0.03 * 0.625 / 1.25 + 0.1
    = 0.115 kg, I_0 = (0.03 * 0.625^2 + 2) / 1.25 + 0.1 * 1.25 = 1.734375 kg m, so
    M(alpha) = [[1.13, -0.14375 sin(alpha)], [-0.14375 sin(alpha), 2.16796875]].  Its extreme eigenvalues
    over alpha are at |sin alpha| = 1: trace 3.29796875, det 1.13 * 2.16796875 - 0.14375^2 = 2.429140625,
    lambda_M = 2.18750907, lambda_m = 1.11045968.  k_c = M_a L = 0.14375 (||C q_dot|| <= M_a L ||q_dot||^2).
    xi = 0.1: lambda_m{K_v} = min(k_vx, k_valpha sin xi) = 1.5 sin 0.1 = 0.14975012, lambda_M{K_v} = 8.5,
    lambda_M{K_p} = 20, b = k_palpha / 2 = 0.5, b' = k_palpha sin xi = 0.09983342.
    Eq. alpha: gamma_p < min(sqrt(2 b / lambda_M) = 0.67612, 2 b' / 8.5 = 0.02349,
    0.14975 / (2 (0.14375 + 2 * 2.18751)) = 0.016570) = 0.016570; half of it: gamma_p = 0.0082849.
    Eq. mucond: mu < min(0.14975 / 2 - 2 gamma_p lambda_M - gamma_p k_c = 0.037438,
    20 gamma_p - 8.5 gamma_p^2 / 2 = 0.16541, gamma_p - 1.5 gamma_p^2 / 2 = 0.0082334); half: mu = 0.0041167.
    rho = gamma_p sqrt(1 + mu^2) (2/pi + 2 M_a L g) / mu with M_a L g = 1.4101875: 2/pi + 2.820375 = 3.456995,
    rho = 6.95728.  lambda_qdot = eps (k_palpha + M_a L g) + 1 + eps k_valpha (k_c + 8.5) / lambda_m = 34.80663,
    lambda_qtilde = eps k_valpha 20 / lambda_m = 64.83801, lambda_delta = eps k_valpha / lambda_m = 3.241901.
    gamma_out = (34.80663 + 64.83801) * 6.95728 + 3.241901 * 3.456995 = 693.2553 + 11.2074 = 704.463.
    """
    b = analytic_bounds(ModelParams(), ControllerParams())  # xi = 0.1, both fractions 0.5
    assert b["lambda_M_M"] == pytest.approx(2.18750907, rel=1e-7)
    assert b["lambda_m_M"] == pytest.approx(1.11045968, rel=1e-7)
    assert b["gamma_p"] == pytest.approx(0.0082849, rel=1e-4)
    assert b["mu"] == pytest.approx(0.0041167, rel=1e-4)
    assert b["rho"] == pytest.approx(6.95728, rel=1e-5)
    assert b["lambda_qdot"] == pytest.approx(34.80663, rel=1e-6)
    assert b["lambda_qtilde"] == pytest.approx(64.83801, rel=1e-6)
    assert b["lambda_delta"] == pytest.approx(3.241901, rel=1e-6)
    assert b["gamma_out_bound"] == pytest.approx(704.463, rel=1e-5)
    assert b["valid"]
    # q_tilde_max of eqs. condqmax1, condqmax2 and theta_tilde_max of eq. thetamax1 (q at half of
    # q_tilde_max,2), by hand from gamma_p and mu above
    gp, mu = 0.00828489759, 0.00411670897
    q1 = 2 * gp * 20 / (2 * mu + gp**2 * 8.5) - 1
    q2 = 2 * gp * 1 / (2 * mu + gp**2 * 1.5) - 1
    assert b["q_tilde_max"] == pytest.approx(min(q1, q2), rel=1e-6)
    th1 = math.acos((1 + mu) / (gp / (1 + 0.5 * q2) - gp**2 * 1.5 / 2 + 1))
    assert b["theta_tilde_max"] == pytest.approx(min(th1, math.pi / 2 - 0.1), rel=1e-6)
    # the paper's bound is far too conservative to close the loop with gamma_in = 0.967
    assert b["gamma_out_bound"] * gamma_in_closed_form(ModelParams(), ControllerParams()) > 600


def test_margins_report_inf_as_string():
    r = analyze(parse_experiment({}))
    assert r["margins"]["inner_u2"]["gain_margin"] == "inf"
    assert 80 < r["margins"]["inner_u2"]["phase_margin_deg"] < 100
    m = loop_margins(V, ModelParams(), ControllerParams())
    assert math.isinf(m["inner_u2"]["gain_margin"])


def test_unattainable_equilibrium_names_interval():
    with pytest.raises(ConfigError, match=r"\[0.717509, 2.42408\]"):
        analyze(parse_experiment({"model": {"T_max": 0.85}, "reference": {"alpha": 2.6}}))


def test_cli_analyze_writes_report(paper_dir, tmp_path):
    out = tmp_path / "an"
    assert main(["analyze", str(paper_dir / "no_feedforward.toml"), "--out", str(out)]) == 0
    report = json.loads((out / "analysis.json").read_text())
    for key in ("gamma_in", "gamma_out_linearized", "gamma_out_bound", "small_gain_product_linearized",
                "small_gain_holds_linearized", "small_gain_holds_bound", "eigenvalues", "margins"):
        assert key in report
    assert all(len(pair) == 2 for pair in report["eigenvalues"])
    assert (out / "small_gain_map.png").exists()


def test_gain_sweep_is_the_closed_form_pointwise_and_the_hinf_norm():
    """The vectorized sweep equals the scalar closed form at every grid point, and python-control's
    H-infinity norm of the attitude loop at an underdamped and an overdamped corner."""
    import dataclasses

    import control

    from coopctl.plants.rod.small_gain import gain_sweep

    model, ctrl = ModelParams(), ControllerParams()
    kp = np.array([0.2, 1.0, 5.0]) * ctrl.k_pbeta
    kv = np.array([1e-4, 0.3, 3.0]) * ctrl.k_vbeta
    G = gain_sweep(model, ctrl, kp, kv)
    for i, v in enumerate(kv):
        for j, p in enumerate(kp):
            c = dataclasses.replace(ctrl, k_pbeta=float(p), k_vbeta=float(v))
            assert G[i, j] == pytest.approx(gamma_in_closed_form(model, c), rel=1e-12)
            if (i, j) in ((0, 2), (2, 0)):
                cv = v + model.zeta_beta
                tf = control.tf([model.I_a, cv], [model.I_a, cv, p])
                assert G[i, j] == pytest.approx(control.norm(tf, p="inf", tol=1e-10), rel=1e-6)
