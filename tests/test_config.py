"""Experiment files and the command line: every bad input gets a clear error naming the key."""

import math
import subprocess
import sys

import pytest

from coopctl.cli import main
from coopctl.config import apply_overrides, dump_experiment, load_experiment, parse_experiment, parse_set
from coopctl.spec import ConfigError
from paper_repro import PAPER_CASES


@pytest.mark.parametrize(("data", "pattern"), [
    ({"model": {"m_a": -1.0}}, r"model\.m_a.*\(0, inf\) kg"),
    ({"model": {"m_s": 0}}, r"model\.m_s"),
    ({"model": {"L": 0.0}}, r"model\.L"),
    ({"model": {"d_G": 2.0}}, r"model\.d_G.*\(0, L\]"),
    ({"model": {"d_G": 0.0}}, r"model\.d_G"),
    ({"model": {"T_max": 0.0}}, r"model\.T_max"),
    ({"model": {"T_max": -1.0}}, r"model\.T_max"),
    ({"model": {"F_max": 4.0}}, r"model\.F_max.*T_max"),
    ({"model": {"g": math.nan}}, r"model\.g.*finite"),
    ({"model": {"I_b": math.inf}}, r"model\.I_b.*finite"),
    ({"initial": {"alpha": 3.5}}, r"initial\.alpha.*\[0, 3\.14159\]"),
    ({"initial": {"alpha": -0.1}}, r"initial\.alpha"),
    ({"reference": {"alpha": 4.0}}, r"reference\.alpha"),
    ({"model": {"masss": 1.0}}, r"unknown key model\.masss.*known keys"),
    ({"modle": {}}, r"unknown section \[modle\]"),
    ({"model": {"T_max": "high"}}, r"model\.T_max: expected a number"),
    ({"model": {"T_max": True}}, r"model\.T_max: expected a number"),
    ({"controller": {"thrust_law": "magic"}}, r"controller\.thrust_law.*'nominal', 'feedforward'"),
    ({"controller": {"k_px": -2.0}}, r"controller\.k_px"),
    ({"governor": {"period": 0.0}}, r"governor\.period"),
    ({"governor": {"period": -0.2}}, r"governor\.period"),
    ({"governor": {"horizon": 0.0}}, r"governor\.horizon"),
    ({"governor": {"period": 0.5, "horizon": 0.2}}, r"governor\.horizon.*shorter than governor\.period"),
    ({"governor": {"kind": "bisection", "bisection": {"tolerance": 0.0}}},
     r"governor\.bisection\.tolerance.*\[1e-09, 1\)"),
    ({"governor": {"kind": "bisection", "bisection": {"tolerance": 1.5}}}, r"governor\.bisection\.tolerance"),
    ({"governor": {"kind": "bisection", "bisection": {"tol": 0.1}}}, r"unknown key governor\.bisection\.tol"),
    ({"governor": {"kind": "simplex"}}, r"unknown governor\.kind = 'simplex'; known kinds: bisection, erg, mpc, none"),
    ({"governor": {"kind": "nosuchmodule:Thing"}}, r"cannot load"),
    ({"governor": {"speed": 1}}, r"unknown key governor\.speed"),
    ({"governor": {"frobnicate": {}}}, r"unknown section \[governor\.frobnicate\]"),
    ({"governor": {"prediction_model": {"T_max": -1.0}}}, r"model\.T_max"),
    ({"constraints": {"alpha_margin": -0.01}}, r"constraints\.alpha_margin.*\[0, inf\) rad"),
    ({"constraints": {"tangential_margin": -0.1}}, r"constraints\.tangential_margin"),
    ({"simulation": {"duration": 0.0}}, r"simulation\.duration"),
    ({"simulation": {"output_step": 0.0123}}, r"simulation\.output_step.*multiple"),
    ({"model": 3}, r"\[model\] must be a table"),
])
def test_bad_input_errors(data, pattern):
    with pytest.raises(ConfigError, match=pattern):
        parse_experiment(data)


def test_other_kinds_subtables_are_allowed():
    exp = parse_experiment({"governor": {"kind": "none", "bisection": {"tolerance": 0.05}}})
    assert exp.governor.options["bisection"].tolerance == 0.05


def test_set_parsing():
    assert parse_set("model.T_max=0.85") == (["model", "T_max"], 0.85)
    assert parse_set("controller.thrust_law=nominal") == (["controller", "thrust_law"], "nominal")
    assert parse_set("governor.bisection.tolerance=1e-3") == (["governor", "bisection", "tolerance"], 1e-3)
    with pytest.raises(ConfigError, match="section.key=value"):
        parse_set("T_max")
    data = apply_overrides({"model": {"T_max": 5.0}}, ["model.T_max=0.85", "governor.kind=bisection"])
    assert data == {"model": {"T_max": 0.85}, "governor": {"kind": "bisection"}}


@pytest.mark.parametrize("case", PAPER_CASES)
def test_paper_files_roundtrip(case, paper_dir, tmp_path):
    exp = load_experiment(paper_dir / f"{case}.toml")
    path = tmp_path / "resolved.toml"
    path.write_text(dump_experiment(exp))
    assert load_experiment(path) == exp


def test_cli_bad_input_exits_2_without_traceback(paper_dir, tmp_path, capsys):
    code = main(["run", str(paper_dir / "rg.toml"), "--out", str(tmp_path), "--set", "model.T_max=-1"])
    err = capsys.readouterr().err
    assert code == 2
    assert "model.T_max" in err and "Traceback" not in err


def test_cli_run_writes_outputs(paper_dir, tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "coopctl", "run", str(paper_dir / "rg.toml"), "--out", str(out),
                           "--set", "simulation.duration=2.0"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    for name in ("metrics.json", "trajectory.csv", "config.toml", "states.png"):
        assert (out / name).exists()
    header = (out / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert header[:12] == ["t", "x", "x_dot", "alpha", "alpha_dot", "beta", "beta_dot", "x_applied",
                           "alpha_applied", "u1", "u2", "u3"]
    assert "alpha_integral" in header
    assert load_experiment(out / "config.toml").simulation.duration == 2.0
