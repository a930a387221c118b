"""The governor interface of issue 11: the template method, the period the simulator asks for, the
context as the governors' only door into the core, status and events as enums, the ERG's two
classes, and options checked when the file is parsed."""

from __future__ import annotations

import ast
import json
from pathlib import Path

import numpy as np
import pytest

from coopctl.config import load_experiment, parse_experiment
from coopctl.simulation import Update, build_governor, simulate
from coopctl.spec import ConfigError
from governors import (
    BUILTIN,
    REGISTRY,
    Event,
    ExplicitRG,
    Governor,
    GovernorError,
    LyapunovERG,
    Status,
    TrajectoryERG,
    UpdateInfo,
    register,
)

GOVERNORS = Path(__file__).resolve().parent.parent / "governors"
SHORT = ["simulation.duration=2.0"]


# --- the context is the only door ------------------------------------------------------------------

def _coopctl_imports(path: Path) -> list[str]:
    """Every ``coopctl`` module a file imports (``import coopctl.x`` and ``from coopctl.x import y``)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module \
                and node.module.split(".")[0] == "coopctl":
            out.append(node.module)
        elif isinstance(node, ast.Import):
            out += [a.name for a in node.names if a.name.split(".")[0] == "coopctl"]
    return out


@pytest.mark.parametrize("path", sorted(GOVERNORS.glob("*.py")), ids=lambda p: p.name)
def test_governor_modules_import_only_spec_from_coopctl(path):
    """The governors reach the core through GovernorContext (base.py, the door itself) only; they
    import nothing from coopctl but the options machinery in coopctl.spec (and the registry, the
    plug-in finder it shares with the plants' registry, coopctl.plugins)."""
    imports = _coopctl_imports(path)
    if path.name == "base.py":
        assert imports, "base.py holds GovernorContext, the one module that wraps the core"
        return
    allowed = {"coopctl.spec", *(("coopctl.plugins",) if path.name == "__init__.py" else ())}
    assert set(imports) <= allowed, imports


def test_the_import_check_can_fail(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("import numpy\nfrom coopctl.plants.rod.constraints import DISABLED\nimport coopctl.rollout as i\n")
    assert _coopctl_imports(bad) == ["coopctl.plants.rod.constraints", "coopctl.rollout"]


# --- the period belongs to the governor --------------------------------------------------------------

def test_period_mismatch_is_an_error(paper_dir):
    built_for = load_experiment(paper_dir / "rg.toml", [*SHORT, "governor.period=0.4"])
    gov = build_governor(built_for)
    assert gov.period == 0.4
    run_with = load_experiment(paper_dir / "rg.toml", SHORT)
    with pytest.raises(ConfigError, match=r"period \(0\.4 s\) does not match .*governor\.period = 0\.2 s"):
        simulate(run_with, governor=gov)
    # and the reverse: the same governor runs on its own schedule
    traj = simulate(built_for, governor=gov)
    assert [round(u.t, 9) for u in traj.updates] == [round(0.4 * k, 9) for k in range(1, 5)]


def test_pass_through_has_no_period_and_no_updates(paper_dir):
    exp = load_experiment(paper_dir / "no_rg.toml", SHORT)
    gov = build_governor(exp)
    assert gov.period is None
    traj = simulate(exp, governor=gov)
    assert traj.updates == [] and traj.target is None
    assert np.all(traj.applied == exp.reference.vector())


def test_a_governed_governor_in_an_ungoverned_experiment_runs_on_its_period(paper_dir):
    """The simulator asks the governor, not governor.kind: a bisection RG handed to a 'none'
    experiment of the same period is called every period (formerly it was silently never called)."""
    gov = build_governor(load_experiment(paper_dir / "rg.toml", SHORT))
    traj = simulate(load_experiment(paper_dir / "rg.toml", [*SHORT, "governor.kind='none'"]), governor=gov)
    assert len(traj.updates) == 9


# --- the template method -----------------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["bisection", "erg", "mpc"])
def test_one_start_check_and_message_for_every_governor(paper_dir, kind):
    exp = load_experiment(paper_dir / "rg.toml", [f"governor.kind='{kind}'", "initial.alpha=2.5",
                                                  "initial.beta=2.5"])
    with pytest.raises(GovernorError) as err:
        simulate(exp)
    assert str(err.value).startswith("the initial state is not admissible for v0 = (x(0), alpha(0)) = (0 m, 2.5 rad)")
    assert "tightened alpha interval" in str(err.value)


class StepGovernor(Governor):
    """Only what differs: a fixed fraction of the way to the target each period."""

    name = "step_test"

    def _reset(self, t0, s0, r, start):
        self.started_admissible = bool(start.admissible)

    def _update(self, t, s, target):
        self.v = self.v + 0.1 * (target - self.v)
        return UpdateInfo(rollouts=0)


def test_template_does_v0_projection_and_timing(paper_dir):
    exp = load_experiment(paper_dir / "rg.toml", [*SHORT, "reference.alpha=3.1"])  # beyond the admissible set
    from coopctl.simulation import build_context

    gov = StepGovernor(build_context(exp), None)
    traj = simulate(exp, governor=gov)
    assert gov.started_admissible
    np.testing.assert_array_equal(traj.applied[0], [exp.initial.x, exp.initial.alpha])
    assert all(u.events == (Event.PROJECTED_REFERENCE,) for u in traj.updates)
    assert all(u.time_s > 0 and u.status is Status.OK for u in traj.updates)
    target = gov.target(exp.reference.vector())
    assert target[1] < 3.1 and traj.target is not None and np.array_equal(traj.target, target)


def test_an_older_governor_overriding_update_stays_concrete():
    class Old(Governor):
        name = "old_test"

        def reset(self, t0, s0, r):
            return np.zeros(2)

        def update(self, t, s, r):
            return np.zeros(2), UpdateInfo()

    class Nothing(Governor):
        name = "nothing_test"

    assert not getattr(Old, "__abstractmethods__", frozenset())
    assert Nothing.__abstractmethods__ == frozenset({"_update"})


# --- status and events ----------------------------------------------------------------------------------

def test_updates_are_records_with_enum_status_and_events(paper_dir):
    traj = simulate(load_experiment(paper_dir / "rg.toml", [*SHORT, "reference.alpha=3.1"]))
    u = traj.updates[0]
    assert isinstance(u, Update) and u[2] == u.rollouts and u[3] is u.status and u[4] is u.events
    assert isinstance(u.status, Status) and all(isinstance(e, Event) for e in u.events)
    assert Event.PROJECTED_REFERENCE in u.events
    # str-valued: JSON and CSV read as the words they were
    assert json.dumps([u.status, *u.events]) == json.dumps([str(u.status), *map(str, u.events)])
    assert str(Status.HOLD) == "hold" and f"{Event.QP_UNSOLVED}" == "qp_unsolved"


def test_mpc_hold_keeps_the_solver_status_as_detail(paper_dir):
    exp = load_experiment(paper_dir / "mpc.toml", [*SHORT, "governor.mpc.max_iter=1"])
    traj = simulate(exp)
    held = [u for u in traj.updates if Event.QP_UNSOLVED in u.events]
    assert held and all(u.status is Status.HOLD and u.detail for u in held)
    assert all("(" not in u.status for u in traj.updates)  # no free text in the status


# --- the ERG as two classes -------------------------------------------------------------------------------

@pytest.mark.parametrize(("case", "cls"), [("erg_lyapunov", LyapunovERG), ("erg_trajectory", TrajectoryERG)])
def test_erg_dsm_picks_a_class(paper_dir, case, cls):
    gov = build_governor(load_experiment(paper_dir / f"{case}.toml", SHORT))
    assert type(gov) is cls and isinstance(gov, ExplicitRG) and REGISTRY["erg"] is ExplicitRG
    assert not hasattr(gov, "traj_steps")
    assert (gov.prediction_steps is None) == (cls is LyapunovERG)


# --- options checked when the file is parsed -------------------------------------------------------------

@pytest.mark.parametrize(("data", "pattern"), [
    ({"governor": {"kind": "erg", "erg": {"lyapunov_weights": [1, 1, 1, 1, 1]}}},
     r"governor\.erg\.lyapunov_weights = \[1, 1, 1, 1, 1\]: allowed 6 finite numbers > 0"),
    ({"governor": {"kind": "erg", "erg": {"lyapunov_weights": [1, 1, -1, 1, 1, 1]}}}, r"positive definite"),
    ({"governor": {"kind": "mpc", "period": 0.2, "mpc": {"horizon": 0.1}}},
     r"governor\.mpc\.horizon = 0\.1 s is shorter .*governor\.period = 0\.2 s.*allowed \[period, inf\)"),
    ({"governor": {"kind": "mpc", "period": 0.5, "horizon": 15.0}},  # the default QP horizon of 6 s passes
     None),
    ({"governor": {"kind": "erg", "erg": {"dsm": "lyapunov"}}, "nominal_model": {"T_max": 0.85},
      "uncertainty": {"model": {"T_max": [0.8, 0.9]}}}, r"does not support \[uncertainty\]"),
])
def test_options_are_checked_at_parse_time(data, pattern):
    if pattern is None:
        parse_experiment(data)
        return
    with pytest.raises(ConfigError, match=pattern):
        parse_experiment(data)


def test_register_refuses_a_builtin_name():
    class Clash(Governor):
        name = "erg"

        def _update(self, t, s, target):
            return UpdateInfo()

    with pytest.raises(ValueError, match="built-in kind"):
        register(Clash)
    assert REGISTRY["erg"] is BUILTIN["erg"]
