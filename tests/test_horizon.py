"""The horizon verdict (issue 30): how long a prediction needs to enter its certified set, in
``coopctl analyze`` and as ``coopctl run``'s one warning line when the horizon was why it held."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from coopctl.cli import main
from coopctl.config import load_experiment
from coopctl.horizon import horizon_verdict
from coopctl.metrics import compute_metrics
from coopctl.simulation import build_governor, simulate

ROOT = Path(__file__).resolve().parent.parent
RG = ROOT / "experiments" / "paper" / "rg.toml"
CASE_A = ROOT / "experiments" / "sound" / "case_a.toml"
SHORT = ("controller.thrust_law='nominal'", "governor.horizon=5.0")
"""rg.toml under the nominal thrust law with a 5 s horizon: near the upright start the law's equilibria are
unstable (no certified set), so the first move must be a long step, whose prediction enters at 6.44 s."""


def _measured_start_entry(path, sets=()) -> float:
    """The test's own measurement: from the start, each halving step toward the target (1 to 1/64 of
    the way) whose plain 600 s prediction keeps its margins, predicted with the terminal condition;
    the soonest entry (the horizon the governor needs for its first move)."""
    exp = load_experiment(path, list(sets))
    gov = build_governor(exp)
    ctx = gov.context
    s0 = exp.initial.vector()
    v0 = np.array([s0[0], s0[2]])
    target = gov.target(exp.reference.vector())
    n = 60_000
    entries = []
    for k in range(7):
        v = v0 + 0.5**k * (target - v0)
        if ctx.rollout.run(s0, v, n, stop_on_violation=True).admissible:
            res = ctx.rollout.run(s0, v, n, stop_on_violation=True, certify=True)
            if res.admissible:
                entries.append(res.steps * ctx.prediction_step)
    assert entries, "no step keeps its margins and enters"
    return min(entries)


@pytest.mark.parametrize("path,sets,covers", [(RG, (), True), (CASE_A, (), True), (RG, SHORT, False)],
                         ids=["rg", "case_a", "nominal_law_5s"])
def test_needed_horizon_matches_a_direct_measurement(path, sets, covers):
    """Case A is covered now (the modal certificate: the start's entry 1.00 s, needed 1.04 s with the set's
    extremes; the start's entry was 74.6 s with the A'P + PA = -I one)."""
    verdict = horizon_verdict(load_experiment(path, list(sets)))
    assert verdict["applies"] and verdict["reason"] is None
    assert verdict["entry_s"]["start"] == pytest.approx(_measured_start_entry(path, sets), abs=1e-9)
    assert all(verdict["entry_s"][k] is not None for k in ("lower_extreme", "upper_extreme"))
    # the verdict's meaning, tested on the governor itself: a horizon just over the start's entry time
    # lets its first update move, one a second under it does not
    start = verdict["entry_s"]["start"]
    for horizon, moves in ((math.floor(start) + 1.0, True), (start - 1.0, False)):
        if horizon < 1.1:
            continue
        # (a 0.4 s run: one update, at 0.2 s)
        exp = load_experiment(path, [*sets, f"governor.horizon={horizon!r}", "simulation.duration=0.4"])
        traj = simulate(exp)
        assert bool(np.any(traj.applied[-1] != traj.applied[0])) is moves, horizon
    assert verdict["covers"] is covers
    horizon = load_experiment(path, list(sets)).governor.horizon
    if covers:
        assert verdict["needed_horizon_s"] < horizon
    else:
        needed = verdict["needed_horizon_s"]
        assert horizon < needed < math.inf
        # the horizon it names is enough: the governor then reaches its target
        traj = simulate(load_experiment(path, [*sets, f"governor.horizon={math.ceil(needed)}.0",
                                               "simulation.duration=150.0"]))
        assert compute_metrics(traj)["success"]


def test_case_a_slowest_mode_is_the_lightly_damped_rods():
    re, im = horizon_verdict(load_experiment(CASE_A))["slowest_mode"]
    assert -0.03 < re < -0.02 and 0.1 < im < 0.25


def test_integral_action_has_no_terminal_verdict():
    v = horizon_verdict(load_experiment(ROOT / "experiments" / "studies" / "experimental.toml"))
    assert v["applies"] is False and v["needed_horizon_s"] is None
    assert v["reason"] == "governor.terminal_condition = false"  # the study's file says so
    assert -0.002 < v["slowest_mode"][0] < 0
    v = horizon_verdict(load_experiment(RG, ["controller.k_i=0.001"]))
    assert v["applies"] is False and v["reason"].startswith("integral action")


@pytest.mark.parametrize("sets,match", [
    (["governor.horizon=1.0"], r"governor.horizon = 1 s: the terminal condition needs at least 101 prediction steps"),
    (["governor.predict_sampled=true", "governor.sampled_horizon=14.5",
      "disturbances.controller_sample_time=0.00025"],
     r"governor.horizon - governor.sampled_horizon .* = 0.5 s: the terminal condition needs"),
])
def test_horizons_too_short_to_see_an_entry_are_refused(sets, match):
    from coopctl.spec import ConfigError

    with pytest.raises(ConfigError, match=match):
        load_experiment(RG, sets)
    load_experiment(RG, [*sets, "governor.terminal_condition=false"])


def test_certify_never_falls_back_to_the_finite_verdict():
    """A recorded rollout, or one on the VM, cannot apply the terminal condition: asking is an error."""
    exp = load_experiment(RG)
    ctx = build_governor(exp).context
    s0, v = exp.initial.vector(), np.array([0.1, 1.8])
    with pytest.raises(ValueError, match="terminal condition"):
        ctx.rollout.run(s0, v, 200, record=True, certify=True)


def test_analyze_without_a_compiler_says_why(tmp_path):
    import json
    import os
    import subprocess
    import sys

    env = {**os.environ, "COOPCTL_BACKEND": "casadi"}
    r = subprocess.run([sys.executable, "-m", "coopctl", "analyze", str(ROOT / "experiments" / "paper" / "no_rg.toml"),
                        "--out", str(tmp_path / "an")], env=env, capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    report = json.loads((tmp_path / "an" / "analysis.json").read_text())
    assert report["horizon"]["applies"] is False and "no compiled library" in report["horizon"]["reason"]


def test_run_warns_once_when_the_horizon_held_it_and_never_on_rg(tmp_path, capsys):
    sets = [a for kv in SHORT for a in ("--set", kv)]
    assert main(["run", str(RG), "--out", str(tmp_path / "a"), *sets, "--set", "simulation.duration=20.0"]) == 0
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("coopctl:")]
    assert len(err) == 1 and "did not enter their certified sets within governor.horizon = 5 s" in err[0]
    assert "governor.horizon >= 7 s" in err[0]
    assert main(["run", str(RG), "--out", str(tmp_path / "rg")]) == 0
    assert not [line for line in capsys.readouterr().err.splitlines() if line.startswith("coopctl:")]


def test_analyze_reports_the_verdict(tmp_path, capsys):
    import json

    sets = [a for kv in SHORT for a in ("--set", kv)]
    assert main(["analyze", str(RG), "--out", str(tmp_path / "an"), *sets]) == 0
    out = capsys.readouterr().out
    assert "horizon verdict" in out and "does not cover it" in out
    report = json.loads((tmp_path / "an" / "analysis.json").read_text())
    assert report["horizon"]["covers"] is False


def test_finite_horizon_is_said_where_the_terminal_condition_does_not_apply(tmp_path, capsys):
    """k_i > 0 with the terminal condition asked for: one warning line; said in the file: none."""
    assert main(["run", str(RG), "--out", str(tmp_path / "ki"), "--set", "controller.k_i=0.001",
                 "--set", "simulation.duration=2.0"]) == 0
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("coopctl:")]
    assert len(err) == 1 and "finite horizon's" in err[0] and "controller.k_i" in err[0]
    assert main(["run", str(RG), "--out", str(tmp_path / "ki2"), "--set", "controller.k_i=0.001",
                 "--set", "simulation.duration=2.0", "--set", "governor.terminal_condition=false"]) == 0
    assert not [line for line in capsys.readouterr().err.splitlines() if line.startswith("coopctl:")]


def test_vm_fallback_refuses_the_terminal_condition_in_one_line(tmp_path):
    import os
    import subprocess
    import sys

    env = {**os.environ, "COOPCTL_BACKEND": "casadi"}
    cmd = [sys.executable, "-m", "coopctl", "run", str(RG), "--out", str(tmp_path / "vm"),
           "--set", "simulation.duration=1.0"]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "governor.terminal_condition = true needs the compiled library" in r.stderr
    r = subprocess.run([*cmd, "--set", "governor.terminal_condition=false"], env=env, capture_output=True,
                       text=True, cwd=tmp_path)
    assert r.returncode == 0, r.stderr


def test_whole_horizon_sampled_prediction_needs_the_finite_verdict_said():
    from coopctl.config import parse_experiment
    from coopctl.spec import ConfigError

    data = {"governor": {"kind": "bisection", "predict_sampled": True, "sampled_horizon": 0.0},
            "disturbances": {"controller_sample_time": 0.00025}}
    with pytest.raises(ConfigError, match=r"governor.sampled_horizon = 0.0 s .* allowed \(0, governor.horizon"):
        parse_experiment(data)
    data["governor"]["terminal_condition"] = False
    assert parse_experiment(data).governor.sampled_horizon == 0.0
