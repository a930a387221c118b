"""Every registered governor keeps the constraint set on the fine grid (one parametrized suite)."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from coopctl.config import load_experiment
from coopctl.constraints import ConstraintSet
from coopctl.equilibria import equilibrium_state
from coopctl.metrics import compute_metrics
from coopctl.simulation import build_governor, simulate
from governors import REGISTRY, Governor, GovernorError, UpdateInfo, register, resolve_kind


def _configs():
    """(id, --set list) for every registered governor and each of its declared variants."""
    out = []
    for kind in sorted(k for k in REGISTRY if k != "none"):
        for variant in REGISTRY[kind].variants:
            sets = [f"governor.kind={kind!r}"] + [f"governor.{kind}.{k}={v!r}" for k, v in variant.items()]
            out.append(pytest.param(sets, id="-".join([kind, *map(str, variant.values())])))
    return out


GOVERNED = _configs()


def run(paper_dir, config, *sets):
    exp = load_experiment(paper_dir / "rg.toml", [*config, *sets])
    traj = simulate(exp)
    return traj, compute_metrics(traj)


def assert_safe(traj, m):
    """No constraint of the set violated on any fine-grid step, no fall, alpha within [alpha_min, alpha_max]."""
    margins = np.vstack([traj.margins, traj.switch_margins])
    enabled = margins < 500
    assert np.all(margins[enabled] >= 0.0), margins[enabled].min()
    assert not m["fell"] and not m["violated"] and not m["constraint_violated"]


@pytest.mark.parametrize("kind", GOVERNED)
@pytest.mark.parametrize("law", ["feedforward", "nominal"])
def test_paper_rg_case(paper_dir, kind, law):
    if law == "nominal" and "governor.erg.dsm='lyapunov'" in kind:
        # the nominal law's linearization is unstable near alpha = pi/2: no Lyapunov P exists there
        with pytest.raises(GovernorError, match="not a Lyapunov matrix"):
            run(paper_dir, kind, f"controller.thrust_law={law!r}")
        return
    traj, m = run(paper_dir, kind, f"controller.thrust_law={law!r}")
    assert_safe(traj, m)
    assert m["max_alpha"] < m["alpha_max"]
    assert abs(m["final_alpha"] - 3 * math.pi / 4) < 0.01
    assert abs(m["final_x"] - 0.5) < 0.01


def test_none_fails_the_rg_case(paper_dir):
    traj, m = run(paper_dir, ["governor.kind='none'"])
    assert m["fell"] and m["constraint_violated"]


@pytest.mark.parametrize("kind", GOVERNED)
@pytest.mark.parametrize("sets", [
    ("reference.alpha=0.7853981633974483",),               # alpha_min side
    ("reference.x=5.0",),                                   # large step in x
    ("reference.x=-3.0", "reference.alpha=1.0"),
])
def test_scenarios(paper_dir, kind, sets):
    # 60 s: a 5 m step takes the Lyapunov ERG about 33 s
    traj, m = run(paper_dir, kind, *sets, "simulation.duration=60.0")
    assert_safe(traj, m)
    assert abs(m["final_error_alpha"]) < 0.01 and abs(m["final_error_x"]) < 0.01


@pytest.mark.parametrize("kind", GOVERNED)
@pytest.mark.parametrize("alpha_d", [2.6, 0.3])
def test_unreachable_reference_is_projected(paper_dir, kind, alpha_d):
    traj, m = run(paper_dir, kind, f"reference.alpha={alpha_d}")
    assert_safe(traj, m)
    exp = traj.experiment
    target = ConstraintSet.build(exp.constraints, exp.model).project_reference(exp.reference.vector())
    inset = getattr(build_governor(exp), "target_inset", 0.0)  # e.g. the ERG's repulsion zone
    assert abs(m["final_alpha"] - target[1]) < 0.01 + inset
    assert m["projected_reference_events"] > 0


@pytest.mark.parametrize("kind", GOVERNED)
@given(alpha0=st.floats(0.0, 1.0), alpha_d=st.floats(0.0, math.pi), x_d=st.floats(-2.0, 2.0))
def test_property_admissible_equilibria(paper_dir, kind, alpha0, alpha_d, x_d):
    """From any admissible equilibrium at rest, any desired alpha in [0, pi]: no violation, no fall."""
    base = load_experiment(paper_dir / "rg.toml", kind)
    lo, hi = ConstraintSet.build(base.constraints, base.model).admissible_reference_alpha()
    a0 = lo + 2e-3 + alpha0 * (hi - lo - 4e-3)
    s0 = equilibrium_state(np.array([0.0, a0]), base.model, base.controller)
    sets = [*kind, f"initial.alpha={a0}", f"initial.beta={s0[4]}",
            f"reference.alpha={alpha_d}", f"reference.x={x_d}", "simulation.duration=12.0"]
    traj = simulate(load_experiment(paper_dir / "rg.toml", sets))
    assert_safe(traj, compute_metrics(traj))


def test_margin_prevents_creep_and_stall(paper_dir):
    """Without margins the loop creeps to alpha_max and stalls there; the default margins prevent it."""
    bisection = ["governor.kind='bisection'"]
    _, bare = run(paper_dir, bisection, "constraints.alpha_margin=0.0", "constraints.tangential_force=false")
    assert abs(bare["final_alpha"] - bare["alpha_max"]) < 1e-3   # stalled at alpha_max ...
    assert bare["settling_time"] is None                           # ... never reaching 3 pi / 4
    _, default = run(paper_dir, bisection)
    assert default["settling_time"] is not None and default["settling_time"] < 30.0


def test_inadmissible_start_is_refused(paper_dir):
    exp = load_experiment(paper_dir / "rg.toml", ["initial.alpha=2.5", "initial.beta=2.5"])
    with pytest.raises(GovernorError, match="not admissible"):
        simulate(exp)


def test_mismatch_hold_is_recorded(paper_dir):
    """A prediction model lighter than the plant: the governor may find v inadmissible, holds it and counts it."""
    traj, m = run(paper_dir, ["governor.kind='bisection'"], "governor.prediction_model.T_max=0.95")
    assert "inadmissible_events" in m and m["inadmissible_events"] >= 0
    assert m["governor_updates"] == 149


def test_info_records_rollouts(paper_dir):
    traj, m = run(paper_dir, ["governor.kind='bisection'"])
    assert m["governor_rollouts_mean"] >= 1
    assert m["governor_update_mean_s"] > 0


class HalfwayGovernor(Governor):
    """A user governor: moves halfway to the projected reference each period (unsafe in general)."""

    name = "halfway"

    def reset(self, t0, s0, r):
        self.v = np.array([s0[0], s0[2]])
        return self.v.copy()

    def update(self, t, s, r):
        self.v = self.v + 0.5 * (self.context.constraints.project_reference(r) - self.v)
        return self.v.copy(), UpdateInfo(rollouts=0)


def test_user_governor_by_import_path(paper_dir):
    repo = str(paper_dir.parent.parent)  # explicit: the current directory is never searched (issue 11)
    cls = resolve_kind("tests.test_governors:HalfwayGovernor", [repo])
    assert cls.__name__ == "HalfwayGovernor"
    exp = load_experiment(paper_dir / "rg.toml", ["governor.kind='tests.test_governors:HalfwayGovernor'",
                                                  f"governor.plugin_path=[{repo!r}]", "model.T_max=5.0"])
    gov = build_governor(exp)
    assert type(gov).__name__ == "HalfwayGovernor" and gov.context.horizon == 15.0
    m = compute_metrics(simulate(exp))
    assert abs(m["final_error_alpha"]) < 0.01


def test_register_rejects_non_governors():
    with pytest.raises(TypeError):
        register(object)
