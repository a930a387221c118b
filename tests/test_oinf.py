"""The O-infinity reference governor (``kind = "oinf"``) against the bisection RG under matched conditions.

The plant is the linear benchmark (``plant.kind = "double_integrator"``): a mass under PD feedback,
``p'' = (k_p (v - p) - k_d w) / m``, with position limits ``p_min <= p <= p_max`` and force limits ``|u| <= u_max``,
at its default records (typed again here, as the test's own numbers).  The test
steps it with its own exact zero-order hold (its own matrices, ``scipy.linalg.expm``) and judges every margin
with its own arithmetic, on the fine grid and on both sides of every reference switch.

Matched conditions: the same tightening on every row (``governor.prediction_margin``, the margins both governors
read), the same projection, targets whose equilibria keep every margin far above O-infinity's epsilon (so the
steady rows never bind for either), ``warm_start = false`` and a bisection horizon longer than the determination
index times the step.  The bisection's c is then O-infinity's kappa less at most one grid step of c (its grid of
2**10 points at tolerance 1e-3): the test asserts that, one-sided, which is tighter than the issue's twice the
bisection tolerance.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from coopctl.config import parse_experiment
from coopctl.metrics import compute_metrics
from coopctl.simulation import build_governor, simulate
from coopctl.spec import ConfigError
from governors.oinf import OinfRG, maximal_admissible_set

H = 0.01          # prediction step = fine step [s]
PERIOD = 0.1      # governor period [s]
MASS, K_P, K_D = 1.0, 1.0, 1.2
P_MIN, P_MAX, U_MAX = -1.0, 1.0, 0.5
MARGIN = 1e-4     # governor.prediction_margin, on every row of both governors
TOLERANCE = 1e-3  # the bisection's tolerance on c
GRID_STEP = 1.0 / 1024  # its grid of c: 2**10 points, the first halving count below TOLERANCE


def _experiment(kind: str, **governor) -> object:
    return parse_experiment({
        "plant": {"kind": "double_integrator"},
        "governor": {"kind": kind, "terminal_condition": False, "period": PERIOD, "prediction_step": H,
                     "prediction_margin": MARGIN, **governor},
        "simulation": {"duration": 15.0, "step": H, "output_step": H},
    })


@pytest.fixture(scope="module")
def governors():
    oinf = build_governor(_experiment("oinf"))
    horizon = round((oinf.set.index + 50) * H, 2)
    bis = build_governor(_experiment("bisection", horizon=horizon,
                                     bisection={"tolerance": TOLERANCE, "warm_start": False}))
    return oinf, bis


def _zoh():
    """The test's own exact discretization of the loop at the step H: s+ = Ad s + Bd v."""
    A = np.array([[0.0, 1.0], [-K_P / MASS, -K_D / MASS]])
    B = np.array([[0.0], [K_P / MASS]])
    phi = expm(np.block([[A, B], [np.zeros((1, 3))]]) * H)
    return phi[:2, :2], phi[:2, 2:]


def _margins(s, v):
    """p_max - p, p - p_min, u_max - u, u + u_max (untightened), by the test's own arithmetic."""
    u = K_P * (v - s[0]) - K_D * s[1]
    return np.array([P_MAX - s[0], s[0] - P_MIN, U_MAX - u, U_MAX + u])


def _drive(leader, other, s0, setpoints, hold_s, zoh=None, margins=None):
    """Run ``leader``'s closed loop on the test's plant through ``setpoints`` (each held ``hold_s``); at every update
    also ask ``other`` at the same (state, applied reference, desired reference).  Returns the pairs of c and the
    smallest judged margin.  ``zoh`` (Ad, Bd) and ``margins(s, v)`` are the test's plant (default the benchmark's)."""
    Ad, Bd = _zoh() if zoh is None else zoh
    margins = margins or (lambda s, v: _margins(s, v[0]))
    s = np.array(s0, dtype=float)
    v = leader.reset(0.0, s, np.atleast_1d(setpoints[0]))
    other.reset(0.0, s, np.atleast_1d(setpoints[0]))
    steps = round(PERIOD / H)
    pairs, worst, t = [], np.inf, 0.0
    for r in setpoints:
        for _ in range(round(hold_s / PERIOD)):
            other.v = v.copy()  # the same applied reference: the same question
            v_new, info = leader.update(t, s, np.atleast_1d(r))
            _, info_other = other.update(t, s, np.atleast_1d(r))
            pairs.append((info.extra["c"], info_other.extra["c"]))
            worst = min(worst, margins(s, v).min(), margins(s, v_new).min())  # both sides of the switch
            v = v_new
            for _ in range(steps):
                s = Ad @ s + Bd @ v
                worst = min(worst, margins(s, v).min())
            t += PERIOD
    return np.array(pairs), worst


def test_the_set_is_built_and_reported(governors):
    oinf, _ = governors
    print(f"O-infinity: determination index {oinf.set.index} steps, {len(oinf.set.q)} rows "
          f"({oinf.set.generated} generated)")
    assert 100 < oinf.set.index < 2000 and 10 < len(oinf.set.q) < oinf.set.generated
    m = compute_metrics(simulate(_experiment("oinf")))
    assert m["oinf_index_steps"] == oinf.set.index and m["oinf_rows"] == len(oinf.set.q)
    assert not m["constraint_violated"]


def test_the_set_is_invariant_and_admissible_by_the_tests_arithmetic(governors):
    """Pairs sampled in the set stay in it one step later (exact ZOH), and their predictions keep every margin
    (less the tightening) for twice the determination index; every pair sampled outside it is inadmissible."""
    oinf, _ = governors
    Ad, Bd = _zoh()
    rng = np.random.default_rng(1)
    z = np.column_stack([rng.uniform(-1.0, 1.0, 20000), rng.uniform(-1.0, 1.0, 20000), rng.uniform(-1.0, 1.0, 20000)])
    inside = z[[oinf.set.contains(p) for p in z]]
    assert len(inside) > 200
    for p in inside[:300]:
        s, v = p[:2].copy(), p[2]
        nxt = np.concatenate([Ad @ s + Bd[:, 0] * v, [v]])
        assert oinf.set.contains(nxt, tol=1e-9)
        for _ in range(2 * oinf.set.index):
            assert _margins(s, v).min() >= MARGIN - 1e-9
            s = Ad @ s + Bd[:, 0] * v
    # and the set is the largest: a pair outside it breaks a margin (less the tightening) within twice the index, or
    # its reference's equilibrium keeps a margin below epsilon (the steady rows)
    outside = z[[not oinf.set.contains(p) for p in z]]
    assert len(outside) > 200
    eps = OinfRG.Options().epsilon
    for p in outside[:300]:
        s, v = p[:2].copy(), p[2]
        broken = _margins(np.array([v, 0.0]), v).min() < MARGIN + eps - 1e-9
        for _ in range(2 * oinf.set.index):
            if broken:
                break
            broken = _margins(s, v).min() < MARGIN - 1e-9
            s = Ad @ s + Bd[:, 0] * v
        assert broken, p


@pytest.mark.parametrize("leader", ["oinf", "bisection"])
def test_bisection_matches_oinf_on_random_setpoint_sequences(governors, leader):
    """20 random sequences of 3 setpoints from random equilibria: at every update c agrees within twice the
    bisection tolerance, and the leading governor keeps every judged margin >= 0."""
    oinf, bis = governors
    lead, other = (oinf, bis) if leader == "oinf" else (bis, oinf)
    rng = np.random.default_rng(2026 if leader == "oinf" else 36)
    worst_gap, worst_margin, moved, beyond = 0.0, np.inf, 0, -np.inf
    for _ in range(20):
        start = rng.uniform(-0.85, 0.85)
        setpoints = rng.uniform(-0.9, 0.9, 3)
        pairs, margin = _drive(lead, other, [start, 0.0], setpoints, hold_s=6.0)
        kappa, c = (pairs[:, 0], pairs[:, 1]) if leader == "oinf" else (pairs[:, 1], pairs[:, 0])
        worst_gap = max(worst_gap, float((kappa - c).max()))
        beyond = max(beyond, float((c - kappa).max()))
        worst_margin = min(worst_margin, margin)
        moved += int(np.sum((pairs[:, 0] > 0.0) & (pairs[:, 0] < 1.0)))
    print(f"led by {leader}: largest kappa_oinf - c_bisection = {worst_gap:.3e} (grid step {GRID_STEP:.3e}), largest "
          f"c_bisection - kappa_oinf = {beyond:.1e}, smallest judged margin "
          f"{worst_margin:.3g}, {moved} updates with 0 < c < 1")
    assert moved > 100  # the constraints were active: the comparison is not all c = 1
    assert worst_gap <= GRID_STEP + 1e-12 and worst_gap <= 2 * TOLERANCE
    assert beyond <= 1e-9  # the bisection never accepts beyond O-infinity's edge
    assert worst_margin >= 0.0


def test_the_build_refuses_an_unstable_loop():
    with pytest.raises(Exception, match="spectral radius is 1.01 >= 1"):
        maximal_admissible_set(np.array([[1.01]]), np.array([[1.0]]), np.zeros(1), np.array([[-1.0]]),
                               np.zeros((1, 1)), np.array([1.0]), 1e-3, 100)


def test_a_nonlinear_plant_is_refused_in_one_line():
    with pytest.raises(ConfigError) as err:
        parse_experiment({"governor": {"kind": "oinf"}})
    msg = str(err.value)
    assert msg.startswith("governor.kind = 'oinf': plant 'rod' is not linear (the rate of state 'x_dot' is not affine")
    assert "\n" not in msg


@pytest.mark.parametrize("table, text", [
    ({"uncertainty": {"model": {"mass": [0.8, 1.2]}}, "nominal_model": {"mass": 1.0}},
     "governor.kind = 'oinf' is nominal"),
    ({"governor": {"oinf": {"epsilon": 0.0}}}, "governor.oinf.epsilon"),
    ({"governor": {"oinf": {"max_index": 0}}}, "governor.oinf.max_index"),
    ({"governor": {"oinf": {"epsilonn": 1.0}}}, "epsilonn"),
])
def test_bad_options_are_refused_in_one_line(table, text):
    data = {"plant": {"kind": "double_integrator"},
            "governor": {"kind": "oinf", "terminal_condition": False}}
    for key, sub in table.items():
        for k, val in sub.items():
            data.setdefault(key, {})[k] = val
    with pytest.raises(ConfigError) as err:
        parse_experiment(data)
    assert text in str(err.value) and "\n" not in str(err.value)


def test_the_oinf_class_is_registered():
    from governors import REGISTRY
    assert REGISTRY["oinf"] is OinfRG


def test_oinf_matches_bisection_on_a_plant_of_the_random_linear_family():
    """A plant of the random linear family (tests/test_linear_property.py: 4 states, 1 reference, 2 inputs, LQR
    feedback, boxes on states and inputs), the same matched comparison on 10 sequences of setpoints inside its
    steady set, the plant stepped and judged by the test's own matrices."""
    from test_linear_property import _build  # (the family's generator, shared by its tests)

    from coopctl.plants.registry import REGISTRY, register

    case = _build(4, 1, 2, 9)
    A, B, K, Mx, Mu, lo, hi = (case[k] for k in ("A", "B", "K", "Mx", "Mu", "lower", "upper"))
    n = A.shape[0]
    phi = expm(np.block([[A - B @ K, B @ (Mu + K @ Mx)], [np.zeros((1, n + 1))]]) * H)
    zoh = (phi[:n, :n], phi[:n, n:])

    def margins(s, v):
        u = Mu @ v + K @ (Mx @ v - s)
        g = np.concatenate([s - lo[:n], hi[:n] - s, u - lo[n:], hi[n:] - u])
        return g[np.isfinite(g)]

    register(case["plant"])
    try:
        data = {"plant": {"kind": case["name"]},
                "governor": {"terminal_condition": False, "period": PERIOD, "prediction_step": H,
                             "prediction_margin": MARGIN},
                "simulation": {"step": H, "output_step": H}}
        oinf = build_governor(parse_experiment({**data, "governor": {**data["governor"], "kind": "oinf"}}))
        horizon = round((oinf.set.index + 50) * H, 2)
        bis = build_governor(parse_experiment({**data, "governor": {
            **data["governor"], "kind": "bisection", "horizon": horizon,
            "bisection": {"tolerance": TOLERANCE, "warm_start": False}}}))
        v0, target = case["v0"], oinf.target(case["r"])
        rng = np.random.default_rng(9)
        worst_gap, worst_margin, moved, beyond = 0.0, np.inf, 0, -np.inf
        for _ in range(10):
            # back and forth along the steady set: from near one end to near the other (the limits bind)
            setpoints = [v0 + f * (target - v0) for f in (rng.uniform(0.85, 0.95), rng.uniform(0.05, 0.15),
                                                           rng.uniform(0.85, 0.95))]
            for r in setpoints:  # deep inside the steady set: O-infinity's steady rows bind for neither
                assert margins(Mx @ r, r).min() > 10 * OinfRG.Options().epsilon
            pairs, margin = _drive(oinf, bis, case["x0"], setpoints, hold_s=4.0, zoh=zoh, margins=margins)
            worst_gap = max(worst_gap, float((pairs[:, 0] - pairs[:, 1]).max()))
            beyond = max(beyond, float((pairs[:, 1] - pairs[:, 0]).max()))
            worst_margin = min(worst_margin, margin)
            moved += int(np.sum((pairs[:, 0] > 0.0) & (pairs[:, 0] < 1.0)))
    finally:
        REGISTRY.pop(case["name"], None)
    print(f"{case['name']}: O-infinity index {oinf.set.index} steps, {len(oinf.set.q)} rows; largest "
          f"kappa_oinf - c_bisection = {worst_gap:.3e}, c_bisection - kappa_oinf = {beyond:.1e}, smallest judged "
          f"margin {worst_margin:.3g}, {moved} updates with 0 < c < 1")
    assert moved > 30
    assert worst_gap <= GRID_STEP + 1e-12 and beyond <= 1e-9
    assert worst_margin >= 0.0


def test_a_pair_that_leaves_the_set_holds_and_a_start_outside_is_refused():
    """A plant heavier than the governor believes (2 kg against 1 kg) carries (x, v) out of the set and breaks the
    force limit (the governor's guarantee is for its model): each update that finds the pair outside records an
    inadmissible_hold, the one at the target too; a start outside the set (at rest 0.5 mm from the position limit:
    admissible for all time, but its equilibrium's margin 4e-4 below epsilon) is refused in one message."""
    from governors import GovernorError

    exp = parse_experiment({"plant": {"kind": "double_integrator"}, "model": {"mass": 2.0},
                            "nominal_model": {"mass": 1.0},
                            "governor": {"kind": "oinf", "terminal_condition": False, "period": PERIOD,
                                         "prediction_step": H},
                            "simulation": {"duration": 15.0, "step": H, "output_step": H}})
    m = compute_metrics(simulate(exp))
    print(f"mismatched plant: {m['inadmissible_events']} inadmissible holds, min margin "
          f"{m['min_constraint_margin']:.3g}")
    assert m["inadmissible_events"] > 0 and m["constraint_violated"]
    gov = build_governor(_experiment("oinf"))
    with pytest.raises(GovernorError, match="the initial state is not in O-infinity with v0 held"):
        gov.reset(0.0, np.array([0.9995, 0.0]), np.array([0.9]))


def test_a_piecewise_plant_is_not_linear():
    """Coulomb friction, ``- 0.3 sign(w)``: its Jacobian is that of the linear plant wherever it is defined, yet it
    jumps; the symbolic test reads the operation and refuses O-infinity on it in one line."""
    import casadi as ca

    from coopctl.affine import nonaffine_parts
    from coopctl.plants.double_integrator import DoubleIntegratorPlant
    from coopctl.plants.registry import REGISTRY, register

    class Friction(DoubleIntegratorPlant):
        name = "di_friction_test"

        @staticmethod
        def dynamics(s, u, p):
            return [s[1], u[0] / p.mass - 0.3 * ca.sign(s[1])]

    assert nonaffine_parts(DoubleIntegratorPlant) == ()
    assert nonaffine_parts(Friction) == ("the rate of state 'w'",)
    register(Friction)
    try:
        with pytest.raises(ConfigError, match=r"^governor.kind = 'oinf': plant 'di_friction_test' is not linear "
                                              r"\(the rate of state 'w' is not affine"):
            parse_experiment({"plant": {"kind": "di_friction_test"},
                              "governor": {"kind": "oinf", "terminal_condition": False}})
    finally:
        REGISTRY.pop("di_friction_test", None)


def test_a_projection_reaching_past_epsilon_is_refused():
    """With no projection inset the targets reach the steady set's edge, whose margins are below epsilon: O-infinity
    would stop short of such a target for good (c = 0 every update); refused when the governor is built, in one
    line naming the keys, and run with the inset the message asks for."""
    data = {"plant": {"kind": "double_integrator"}, "reference": {"p": 5.0},
            "governor": {"kind": "oinf", "terminal_condition": False, "projection_inset": 0.0},
            "simulation": {"duration": 1.0}}
    with pytest.raises(ConfigError, match=r"governor.projection_inset raised by at least 0.001") as err:
        build_governor(parse_experiment(data))
    assert "\n" not in str(err.value)
    data["governor"]["projection_inset"] = 0.0011
    assert build_governor(parse_experiment(data)).set.index > 0


def test_governor_metrics_never_overwrite_the_runs():
    class Liar(OinfRG):
        def run_metrics(self):
            return {"success": True}

    exp = _experiment("oinf")
    traj = simulate(exp, governor=Liar(build_governor(exp).context, OinfRG.Options()))
    with pytest.raises(ValueError, match=r"reuses the run's keys \['success'\]"):
        compute_metrics(traj)


def test_analyze_says_oinf_predicts_over_no_horizon(tmp_path, capsys):
    """``coopctl analyze`` of the benchmark: the loop's figures, and for O-infinity no horizon judged (its set covers
    all time), where the bisection RG's horizon is judged against the slowest mode's settling."""
    import json

    from coopctl.cli import main
    from paper_repro import experiments_dir

    folder = experiments_dir() / "linear"
    assert main(["analyze", str(folder / "oinf.toml"), "--out", str(tmp_path / "oinf")]) == 0
    out = capsys.readouterr().out
    assert "the governor predicts over no horizon" in out and "covers it" not in out
    report = json.loads((tmp_path / "oinf" / "analysis.json").read_text())
    assert report["horizon"]["governor_uses_horizon"] is False
    assert main(["analyze", str(folder / "bisection.toml"), "--out", str(tmp_path / "bisection")]) == 0
    assert "governor.horizon = 6 s does not cover it" in capsys.readouterr().out
