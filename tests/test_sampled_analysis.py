"""Sampled-data and delay analysis: independent values, the simulator's verdict, nulls, the run warning.

The reference values are derived here from first principles of the relative
attitude loop, ``I_a beta_dd = u2 - zeta_beta beta_dot`` with
``u2 = -k_pbeta beta - k_vbeta beta_dot`` held by a zero-order hold: the ZOH
in closed form and with ``scipy.linalg.expm`` on the augmented matrices
written out below, the crossover by root finding on ``|L(jw)| = 1``.
Nothing is taken from the module's matrices.
"""

import json
import math

import control
import numpy as np
import pytest
import scipy.linalg
from scipy.optimize import brentq

from coopctl.cli import main
from coopctl.config import parse_experiment
from coopctl.plants.rod.equilibria import equilibrium_state, jacobians
from coopctl.plants.rod.model import ModelParams
from coopctl.plants.rod.report import analyze, sampled_analysis
from coopctl.plants.rod.sampled import max_stable_sample_time, sampled_loop_check, sampled_loops
from coopctl.plants.rod.small_gain import delay_margin, loop_transfer_functions
from coopctl.simulation import simulate
from coopctl.spec import ConfigError

PAPER = ModelParams()
I_A, ZETA = PAPER.I_a, PAPER.zeta_beta
K_P, K_V = 3.0, 2.85  # the paper's attitude gains


def zoh_closed_form(T: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH of beta_dd = (u2 - zeta beta_dot) / I_a, by integrating the ODE by hand."""
    a = ZETA / I_A
    e = math.exp(-a * T)
    phi = np.array([[1.0, (1 - e) / a], [0.0, e]])
    gam = np.array([[(T - (1 - e) / a) / (a * I_A)], [(1 - e) / (a * I_A)]])
    return phi, gam


def zoh_expm(T: float) -> tuple[np.ndarray, np.ndarray]:
    """The same ZOH from scipy's expm of [[A, B], [0, 0]] T, A and B written from the ODE."""
    M = np.array([[0.0, 1.0, 0.0], [0.0, -ZETA / I_A, 1.0 / I_A], [0.0, 0.0, 0.0]])
    E = scipy.linalg.expm(M * T)
    return E[:2, :2], E[:2, 2:]


def rho_inner(T: float, delay: int = 0, zoh=zoh_closed_form) -> float:
    """Spectral radius of the sampled PD loop with ``delay`` samples of actuator delay."""
    phi, gam = zoh(T)
    K = np.array([[-K_P, -K_V]])
    if delay == 0:
        F = phi + gam @ K
    else:
        # state (beta, beta_dot, u[k-1], ..., u[k-delay])
        n = 2 + delay
        F = np.zeros((n, n))
        F[:2, :2], F[:2, n - 1:] = phi, gam
        F[2, :2] = K
        for j in range(3, n):
            F[j, j - 1] = 1.0
    return float(np.max(np.abs(np.linalg.eigvals(F))))


def independent_limit(delay: int) -> float:
    # the sampled PD loop is stable for small T and loses it once, between 0.1 and 1 ms
    return brentq(lambda T: rho_inner(T, delay, zoh_expm) - 1.0, 1e-4, 1e-3, xtol=1e-12)


def independent_delay_margin() -> float:
    def L(w: float) -> complex:
        s = 1j * w
        return (K_P + K_V * s) / (s * (I_A * s + ZETA))

    wc = brentq(lambda w: abs(L(w)) - 1.0, 1.0, 1e5, xtol=1e-10)
    pm = math.pi + np.angle(L(wc))
    return pm / wc


@pytest.fixture(scope="module")
def report_1ms():
    return analyze(parse_experiment({"disturbances": {"controller_sample_time": 0.001}}))


def test_closed_form_and_expm_agree():
    """The two independent ZOHs agree, so either can serve as the reference."""
    for T in (1e-4, 7e-4, 1e-3):
        for a, b in zip(zoh_closed_form(T), zoh_expm(T), strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-15)


def test_spectral_radius_at_1ms(report_1ms):
    ref = rho_inner(1e-3)
    inner = report_1ms["sampled"]["inner"]["spectral_radius"]
    whole = report_1ms["sampled"]["closed_loop"]["spectral_radius"]
    assert inner == pytest.approx(ref, rel=1e-6)
    assert whole == pytest.approx(ref, rel=0.02)  # acceptance: within 2 %
    assert ref > 1.7 and not report_1ms["sampled"]["closed_loop"]["stable"]
    assert report_1ms["unstable_delay_samples"] == 0  # already unstable without delay


@pytest.mark.parametrize(("key", "delay"), [("no_delay", 0), ("one_sample_delay", 1)])
def test_max_stable_sample_time(report_1ms, key, delay):
    ref = independent_limit(delay)
    assert report_1ms["max_stable_sample_time_s"][key] == pytest.approx(ref, rel=0.05)  # acceptance
    assert report_1ms["max_stable_sample_time_inner_s"][key] == pytest.approx(ref, rel=1e-4)
    # "first instability searching up from 0": stable all the way below, unstable just above
    below = np.linspace(0.02, 0.99, 40) * ref
    assert all(rho_inner(T, delay) < 1 for T in below)
    assert rho_inner(1.01 * ref, delay) > 1


def test_inner_delay_margin(report_1ms):
    ref = independent_delay_margin()
    assert report_1ms["delay_margin_s"]["inner"] == pytest.approx(ref, rel=0.05)  # acceptance
    assert report_1ms["delay_margin_s"]["inner"] == pytest.approx(ref, rel=1e-5)
    # the outer loop (rod, broken at f_t) is three orders of magnitude slower
    assert report_1ms["delay_margin_s"]["outer"] > 100 * ref


def test_unstable_delay_samples_at_a_stable_rate():
    T = 2.5e-4
    r = sampled_analysis(parse_experiment({"disturbances": {"controller_sample_time": T}}))
    ref = next(d for d in range(50) if rho_inner(T, d) >= 1)
    assert r["unstable_delay_samples"] == ref
    assert ref >= 2  # 0.25 ms tolerates one sample of delay
    assert r["sampled"]["closed_loop"]["stable"] and r["sampled"]["inner"]["stable"]
    assert r["reasons"] == {}


@pytest.mark.parametrize("law", ["feedforward", "nominal"])
def test_split_is_the_model(law):
    """The held-input split closes to the continuous Jacobian, and python-control agrees with the matrices."""
    exp = parse_experiment({"controller": {"thrust_law": law}})
    v = exp.reference.vector()
    loop = sampled_loops(v, exp.model, exp.controller)["closed_loop"]
    A, _ = jacobians(v, exp.model, exp.controller)
    np.testing.assert_allclose(loop.continuous, A, rtol=1e-12, atol=1e-9)
    for T, d in ((1e-3, 0), (3e-4, 1), (1e-4, 4)):
        rho_ctrl = float(np.max(np.abs(loop.control_system(T, d).poles())))
        assert loop.spectral_radius(T, d) == pytest.approx(rho_ctrl, rel=1e-9)


def test_nulls_have_reasons():
    r = analyze(parse_experiment({}))
    assert r["sampled"]["closed_loop"] == {"spectral_radius": None, "stable": None}
    assert r["unstable_delay_samples"] is None
    assert "controller_sample_time" in r["reasons"]["sampled"]
    assert "unstable_delay_samples" in r["reasons"]
    # a continuous loop that is already unstable has no stable sample time and no delay margin
    bad = analyze(parse_experiment({"controller": {"thrust_law": "nominal"}, "reference": {"alpha": math.pi / 2}}))
    assert not bad["closed_loop_stable"]
    assert bad["max_stable_sample_time_s"] == {"no_delay": None, "one_sample_delay": None}
    assert "already unstable" in bad["reasons"]["max_stable_sample_time_s.no_delay"]
    # no crossover: |L| < 1 everywhere, no delay destabilizes
    margin, why = delay_margin(control.ss(-1.0, 1.0, 0.5, 0.0))
    assert margin is None and "no gain crossover" in why
    # the singular point theta_bar = 0 of the feedforward law still gives finite numbers
    sing = analyze(parse_experiment({"reference": {"alpha": math.pi / 2},
                                     "disturbances": {"controller_sample_time": 0.0005}}))
    assert sing["max_stable_sample_time_s"]["no_delay"] == pytest.approx(independent_limit(0), rel=0.02)
    assert sing["sampled"]["closed_loop"]["stable"]


def _sampled_run(T: float, delay: int) -> np.ndarray:
    """beta_dot at every sample of a short run from the equilibrium with beta off by 0.02 rad."""
    base = parse_experiment({})
    s = equilibrium_state(base.reference.vector(), base.model, base.controller)
    exp = parse_experiment({
        "governor": {"kind": "none"},
        "initial": {"x": float(s[0]), "alpha": float(s[2]), "beta": float(s[4]) + 0.02},
        "disturbances": {"controller_sample_time": T, "actuator_delay": delay * T},
        "simulation": {"step": T, "output_step": 10 * T, "duration": 1000 * T},
    })
    assert exp.fine_step == pytest.approx(T)
    return simulate(exp).states[:, 5]


@pytest.mark.parametrize("delay", [0, 1])
def test_simulator_agrees_with_the_limit(delay):
    """5 % above the analysed limit the fast mode grows into a limit cycle; 5 % below it dies out."""
    key = "no_delay" if delay == 0 else "one_sample_delay"
    limit = sampled_analysis(parse_experiment({}))["max_stable_sample_time_s"][key]
    for factor, settles in ((0.95, True), (1.05, False)):
        beta_dot = _sampled_run(factor * limit, delay)
        # the sampled loop's fast mode alternates in sign from sample to sample; the second
        # difference keeps it and removes the slow (1 rad/s) attitude mode
        jump = np.abs(np.diff(beta_dot, 2))
        first, last = np.max(jump[:20]), np.max(jump[-100:])
        if settles:
            assert last < 1e-3 * first, (factor, first, last)
        else:
            assert last > 0.5 * first, (factor, first, last)


def test_run_warns_and_records(tmp_path, capsys):
    base = ["--set", "governor.kind=\"none\"", "--set", "simulation.duration=0.05"]
    out = tmp_path / "fast"
    assert main(["run", "experiments/paper/rg.toml", "--out", str(out), *base,
                 "--set", "disturbances.controller_sample_time=0.001", "--set", "simulation.step=0.001"]) == 0
    err = capsys.readouterr().err
    warnings = [line for line in err.splitlines() if "warning" in line]
    assert len(warnings) == 1 and "0.712 ms" in warnings[0] and "0.359 ms" in warnings[0]
    assert json.loads((out / "metrics.json").read_text())["sampled_loop_stable"] is False
    ok = tmp_path / "ok"
    assert main(["run", "experiments/paper/rg.toml", "--out", str(ok), *base,
                 "--set", "disturbances.controller_sample_time=0.00025", "--set", "disturbances.actuator_delay=0.00025",
                 "--set", "simulation.step=0.00025"]) == 0
    assert "warning" not in capsys.readouterr().err
    assert json.loads((ok / "metrics.json").read_text())["sampled_loop_stable"] is True


def test_analyze_writes_the_map(tmp_path):
    out = tmp_path / "an"
    assert main(["analyze", "experiments/paper/rg.toml", "--out", str(out),
                 "--set", "disturbances.controller_sample_time=0.001"]) == 0
    report = json.loads((out / "analysis.json").read_text())
    for key in ("sampled", "max_stable_sample_time_s", "delay_margin_s", "unstable_delay_samples", "reasons"):
        assert key in report
    table = np.loadtxt(out / "sampled_stability.csv", delimiter=",", skiprows=1)
    assert table.shape[1] == 5 and (out / "sampled_stability.png").exists()
    no_delay = table[table[:, 1] == 0]
    stable_T = no_delay[no_delay[:, 4] == 1, 0]
    assert stable_T.max() < report["max_stable_sample_time_s"]["no_delay"] < no_delay[no_delay[:, 4] == 0, 0].min()


@pytest.mark.parametrize(("plant", "side"), [
    ({"m_a": 0.12, "m_b": 0.036, "m_s": 1.2}, +1),  # heavier than believed: alpha sits above alpha_a
    ({"m_a": 0.08, "m_b": 0.024, "m_s": 0.8, "T_max": 0.85}, -1),  # lighter (study 4's case): below
])
def test_controller_model_moves_equilibrium_and_outer_gain(plant, side):
    """With a plant other than the controller believes, alpha settles where
    k_palpha (alpha_a - alpha) = (M_a - M_a_hat) L g cos(alpha) (feedforward law, unsaturated),
    and the outer loop's DC gain uses the controller's M_a_hat in its gravity compensation."""
    believed_masses = {"m_a": 0.1, "m_b": 0.03, "m_s": 1.0, "T_max": plant.get("T_max", 5.0)}
    exp = parse_experiment({"model": plant, "controller_model": believed_masses})
    true, believed = exp.model, exp.controller_model
    L, g, k_p = true.L, true.g, exp.controller.k_palpha
    alpha_a = exp.reference.alpha
    alpha = brentq(lambda a: k_p * (alpha_a - a) - (true.M_a - believed.M_a) * L * g * math.cos(a), 1.9, 2.7)
    r = analyze(exp)
    assert r["equilibrium"]["alpha"] == pytest.approx(alpha, abs=1e-9)
    assert side * (r["equilibrium"]["alpha"] - alpha_a) > 0.05
    # outer loop broken at the rod torque: at DC the rod gives d alpha = -d torque / (M_a L g sin alpha)
    # and the controller feeds back d torque = -(k_palpha + M_a_hat L g sin alpha) d alpha
    dc = -(k_p + believed.M_a * L * g * math.sin(alpha)) / (true.M_a * L * g * math.sin(alpha))
    L_out = loop_transfer_functions(exp.reference.vector(), true, exp.controller, believed)["outer_f_t"]
    assert float(np.real(L_out.dcgain())) == pytest.approx(dc, rel=1e-6)
    assert r["margins"]["outer_f_t"]["gain_margin"] == pytest.approx(1 / abs(dc), rel=1e-4)
    # a controller that knew the plant would have another equilibrium and gain margin
    known = analyze(parse_experiment({"model": plant}))
    assert known["equilibrium"]["alpha"] == pytest.approx(alpha_a, abs=1e-12)
    assert abs(known["margins"]["outer_f_t"]["gain_margin"] - 1 / abs(dc)) > 1e-3


def test_run_check_falls_back_to_the_inner_loop():
    """A governed run towards an unreachable reference: the inner loop (the same everywhere) decides."""
    exp = parse_experiment({"model": {"T_max": 0.85}, "reference": {"alpha": 2.6},
                            "disturbances": {"controller_sample_time": 0.001}})
    check = sampled_loop_check(exp)
    assert check["loop"] == "inner" and not check["stable"]
    assert check["spectral_radius"] == pytest.approx(rho_inner(1e-3), rel=1e-6)
    assert check["max_stable_sample_time_s"]["no_delay"] == pytest.approx(independent_limit(0), rel=1e-4)
    assert sampled_loop_check(parse_experiment({})) is None


def test_search_respects_a_loop_unstable_at_once():
    exp = parse_experiment({"controller": {"thrust_law": "nominal"}, "reference": {"alpha": math.pi / 2}})
    loop = sampled_loops(exp.reference.vector(), exp.model, exp.controller)["closed_loop"]
    value, why = max_stable_sample_time(loop)
    assert value is None and "unstable" in why


# --- issue 31: a delay longer than the analysis handles ------------------------------------------------

LONG_DELAY = ["--set", "disturbances.controller_sample_time=0.00025", "--set", "disturbances.actuator_delay=1"]


def test_analyze_refuses_a_delay_too_long_at_once(tmp_path):
    """1 s at 0.25 ms is 4,000 samples (a 12,000-state matrix): the code before ran >10 min in eigvals.

    In a child process, so that the old code fails on the timeout instead of hanging the suite.  The
    bound of 5 s (process start and imports included; the refusal itself takes about 0.6 s here) is
    generous for a loaded 2-core machine: the issue asks for "at once".
    """
    import subprocess
    import sys
    import time

    out = tmp_path / "an"
    start = time.perf_counter()
    try:
        proc = subprocess.run([sys.executable, "-m", "coopctl", "analyze", "experiments/paper/rg.toml",
                               "--out", str(out), *LONG_DELAY], capture_output=True, text=True, timeout=60)
    except subprocess.TimeoutExpired:
        pytest.fail("coopctl analyze did not refuse the 4,000-sample delay within 60 s")
    elapsed = time.perf_counter() - start
    lines = proc.stderr.splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert lines[0].startswith("coopctl: error: disturbances.actuator_delay = 1") and "4000 samples" in lines[0]
    assert "at most 256 samples" in lines[0] and "in seconds" in lines[0]
    assert not out.exists()
    assert elapsed < 5.0, elapsed


def test_analysis_api_refuses_it_too():
    exp = parse_experiment({"disturbances": {"controller_sample_time": 0.00025, "actuator_delay": 1.0}})
    for call in (analyze, sampled_analysis, sampled_loop_check):
        with pytest.raises(ConfigError, match=r"4000 samples.*at most 256"):
            call(exp)


def test_run_skips_its_sampled_check_with_one_warning(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "experiments/paper/rg.toml", "--out", str(out), *LONG_DELAY,
                 "--set", "governor.kind=\"none\"", "--set", "simulation.step=0.00025",
                 "--set", "simulation.duration=0.05"]) == 0
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("coopctl: warning: sampled-loop check skipped: "), err
    assert "4000 samples" in err[0] and "at most 256" in err[0]
    assert json.loads((out / "metrics.json").read_text())["sampled_loop_stable"] is None
