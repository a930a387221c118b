"""Stability analysis with python-control: gamma_in, eigenvalues, small-gain verdicts, margins, bad input."""

import json
import math

import numpy as np
import pytest

from coopctl.analysis import (
    analytic_bounds,
    analyze,
    eigenvalue_check,
    gamma_in,
    gamma_in_closed_form,
    gamma_out_linearized,
    linearized_closed_loop,
    loop_margins,
)
from coopctl.cli import main
from coopctl.config import parse_experiment
from coopctl.control_laws import ControllerParams
from coopctl.model import ModelParams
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


@pytest.mark.parametrize(("T_max", "law", "slow"), [(5.0, "feedforward", -1.03), (0.85, "feedforward", -1.03),
                                                    (5.0, "nominal", -0.85)])
def test_eigenvalues_control_vs_casadi(T_max, law, slow):
    model, ctrl = ModelParams(T_max=T_max), ControllerParams(thrust_law=law)
    check = eigenvalue_check(V, model, ctrl)
    assert check["max_relative_difference"] < 1e-5
    ev = check["eigenvalues"]
    assert np.any(np.isclose(ev.real, -2859, rtol=2e-3))
    real = ev[np.abs(ev.imag) < 1e-9].real
    assert np.min(np.abs(real - slow)) < 0.01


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
    """Nominal law (gamma_out not trivially 0): the paper's gains satisfy it, a soft k_pbeta does not."""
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


def test_analytic_bounds_follow_the_rule():
    b = analytic_bounds(ModelParams(), ControllerParams())
    assert b["gamma_p"] == pytest.approx(0.5 * b["gamma_p_max"])
    assert b["mu"] == pytest.approx(0.5 * b["mu_max"])
    assert b["valid"] and b["q_tilde_max"] > 0 and b["theta_tilde_max"] > 0
    assert b["rho"] == pytest.approx(b["gamma_p"] * math.sqrt(1 + b["mu"] ** 2)
                                     * (2 / math.pi + 2 * ModelParams().M_a * 1.25 * 9.81) / b["mu"])
    assert b["gamma_out_bound"] > 1  # the paper's bound is far too conservative to close the loop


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
