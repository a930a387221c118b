"""The simulator: accuracy against a tight Radau reference, the paper's golden values, contact, reproducibility."""

import math

import numpy as np
import pytest

from coopctl.config import load_experiment
from coopctl.metrics import compute_metrics
from coopctl.native.vm import VMKernels
from coopctl.plants.rod.constraints import ConstraintSet
from coopctl.plants.rod.control_laws import controller_vector
from coopctl.plants.rod.model import IA
from coopctl.plants.rod.reference import reference_solution
from coopctl.rollout import Rollout
from coopctl.simulation import simulate

UNGOVERNED = ["no_feedforward", "feedforward", "no_rg"]


@pytest.fixture(scope="module")
def runs(paper_dir):
    return {name: simulate(load_experiment(paper_dir / f"{name}.toml")) for name in UNGOVERNED}


@pytest.mark.parametrize("case", UNGOVERNED)
def test_accuracy_against_tight_radau(case, runs):
    """alpha within 1e-4 rad of solve_ivp(Radau, rtol=1e-10) with contact events, on every fine step."""
    traj = runs[case]
    ref = reference_solution(traj.experiment, traj.t, rtol=1e-10, atol=1e-12)
    err = np.max(np.abs(traj.states[:, IA] - ref[:, IA]))
    assert err < 1e-4, err


# published values, tolerance 2 % (issue 2)
@pytest.mark.parametrize(("case", "ise", "iae"), [("no_feedforward", 1.18, 2.47), ("feedforward", 0.91, 1.93)])
def test_paper_ise_iae(case, ise, iae, runs):
    m = compute_metrics(runs[case])
    assert m["ise_alpha"] == pytest.approx(ise, rel=0.02)
    assert m["iae_alpha"] == pytest.approx(iae, rel=0.02)
    assert not m["violated"] and not m["fell"]
    assert m["final_alpha"] == pytest.approx(3 * math.pi / 4, abs=1e-3)


def test_no_rg_passes_alpha_max_and_falls(runs):
    m = compute_metrics(runs["no_rg"])
    assert m["max_alpha"] > m["alpha_max"]
    assert m["violated"] and m["fell"]
    # the rod rests on the ground, no bounce
    alpha = runs["no_rg"].states[:, IA]
    first = np.flatnonzero(alpha >= math.pi)[0]
    assert np.all(alpha[first:] == math.pi)


def test_same_file_same_numbers(paper_dir):
    exp = load_experiment(paper_dir / "rg.toml")
    a, b = compute_metrics(simulate(exp)), compute_metrics(simulate(exp))
    timing = {"wall_s", "governor_update_mean_s", "governor_update_max_s"}
    assert {k: v for k, v in a.items() if k not in timing} == {k: v for k, v in b.items() if k not in timing}


def test_vm_backend_matches_compiled(paper_dir):
    exp = load_experiment(paper_dir / "feedforward.toml")
    cset = ConstraintSet.build(exp.constraints, exp.model)
    r = Rollout(exp.model.vector(), controller_vector(exp.controller, exp.model), cset.vector(), 0.005)
    s0, v = exp.initial.vector(), exp.reference.vector()
    fast = r.run(s0, v, 200, record=True)
    vm = Rollout(r.pm, r.pc, r.pk, r.h)
    vm._native = VMKernels()
    slow = vm.run(s0, v, 200, record=True)
    assert np.allclose(fast.states, slow.states, rtol=1e-10, atol=1e-12)
    assert np.allclose(fast.min_margins, slow.min_margins)
    with pytest.raises(ValueError, match="terminal condition"):  # never the finite verdict in its place
        vm.run(s0, v, 200, certify=True)


def test_stop_on_violation_stops_early(paper_dir):
    exp = load_experiment(paper_dir / "no_rg.toml")
    cset = ConstraintSet.build(exp.constraints, exp.model)
    r = Rollout(exp.model.vector(), controller_vector(exp.controller, exp.model), cset.vector(), 0.01)
    res = r.run(exp.initial.vector(), exp.reference.vector(), 1500, stop_on_violation=True)
    assert not res.admissible and res.steps < 1500


def test_integral_term_state_and_bound(paper_dir):
    # a strong integral with a small bound: the state stops winding up at the bound
    exp = load_experiment(paper_dir / "feedforward.toml", ["controller.k_i=0.5", "controller.integral_limit=0.05"])
    integ = simulate(exp).states[:, 6]
    assert integ[0] == 0.0
    assert np.max(np.abs(0.5 * integ)) == pytest.approx(0.05, abs=2e-3)
    # the paper's k_i = 0.001 barely changes the feedforward run
    paper = simulate(load_experiment(paper_dir / "feedforward.toml", ["controller.k_i=0.001"]))
    assert compute_metrics(paper)["final_alpha"] == pytest.approx(3 * math.pi / 4, abs=1e-2)


def test_fine_grid_no_coarser_than_step(paper_dir):
    traj = simulate(load_experiment(paper_dir / "rg.toml"))
    assert np.allclose(np.diff(traj.t), traj.experiment.simulation.step)
    assert traj.margins.shape[0] == traj.t.shape[0]


@pytest.mark.parametrize("case", ["no_feedforward", "feedforward"])
def test_metrics_recomputed_on_the_fine_grid(case, runs):
    """ISE, IAE (trapezoid), extremes and the settling time (last exit from the 0.01 rad / 0.01 m bands,
    plus one step) recomputed here from the recorded states, to the last bit of the definition."""
    traj = runs[case]
    m = compute_metrics(traj)
    t, x, alpha = traj.t, traj.states[:, 0], traj.states[:, IA]
    e = alpha - 3 * math.pi / 4
    h = np.diff(t)
    assert m["ise_alpha"] == pytest.approx(float(np.sum(h * (e[1:] ** 2 + e[:-1] ** 2) / 2)), rel=1e-12)
    assert m["iae_alpha"] == pytest.approx(float(np.sum(h * (abs(e[1:]) + abs(e[:-1])) / 2)), rel=1e-12)
    assert m["max_alpha"] == alpha.max() and m["min_alpha"] == alpha.min()
    outside = [i for i in range(len(t)) if abs(e[i]) >= 0.01 or abs(x[i] - 0.5) >= 0.01]
    assert outside[-1] < len(t) - 1  # it settles
    assert m["settling_time"] == t[outside[-1] + 1]
    assert 1.0 < m["settling_time"] < 30.0
    assert m["final_error_alpha"] == e[-1] and m["final_error_x"] == x[-1] - 0.5


def test_version_info_records_the_source_commit():
    """metrics.json's git_commit is the source tree's HEAD (None outside a git checkout)."""
    import subprocess
    from pathlib import Path

    from coopctl.metrics import version_info

    root = Path(__file__).resolve().parent.parent
    head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True)
    info = version_info()
    assert info["git_commit"] == (head.stdout.strip() if head.returncode == 0 else None)
