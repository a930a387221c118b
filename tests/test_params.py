"""The closed-loop parameters are assembled once per run (coopctl/params.py).

One simulate() of the paper's RG case builds each parameter vector once and
each CasADi function at most once per process; the vectors' layouts come from
the dataclass fields; M, C and g agree with the accelerations.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import pkgutil
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import coopctl
import coopctl.plants.rod.control_laws as control_laws
from coopctl.config import load_experiment
from coopctl.params import ClosedLoopParams
from coopctl.plants.rod.constraints import CONSTRAINT_NAMES, CONSTRAINT_PARAM_NAMES, ConstraintConfig, ConstraintSet
from coopctl.plants.rod.constraints import CONSTRAINT_PARAM_INDEX as PK_INDEX
from coopctl.plants.rod.control_laws import CONTROLLER_PARAM_INDEX as PC_INDEX
from coopctl.plants.rod.control_laws import CONTROLLER_PARAM_NAMES, ControllerParams
from coopctl.plants.rod.model import (
    IA,
    IAD,
    IXD,
    MODEL_PARAM_NAMES,
    ModelParams,
    accelerations,
    coriolis_matrix,
    gravity_vector,
    mass_matrix,
)
from coopctl.plants.rod.model import MODEL_PARAM_INDEX as PM_INDEX
from coopctl.simulation import simulate

RG = Path(__file__).resolve().parents[1] / "experiments" / "paper" / "rg.toml"


def _cached_builders() -> dict[str, functools._lru_cache_wrapper]:
    """Every ``lru_cache``d function defined in a coopctl module, by qualified name."""
    out = {}
    for info in pkgutil.walk_packages(coopctl.__path__, "coopctl."):
        if info.name.startswith(("coopctl.sweep", "coopctl.cli", "coopctl.plants.rod.animation", "coopctl.__main__")):
            continue
        mod = importlib.import_module(info.name)
        for name, obj in vars(mod).items():
            if hasattr(obj, "cache_info") and getattr(obj, "__module__", None) == info.name:
                out[f"{info.name}.{name}"] = obj
    return out


class _Counter:
    def __init__(self) -> None:
        self.calls: dict[str, int] = {}

    def wrap(self, name: str, fun):
        @functools.wraps(fun)
        def counted(*args, **kwargs):
            self.calls[name] = self.calls.get(name, 0) + 1
            return fun(*args, **kwargs)

        return counted


def _count_builders(monkeypatch: pytest.MonkeyPatch) -> _Counter:
    """Wrap the vector builders and CasADi's Function constructor with counters."""
    c = _Counter()
    monkeypatch.setattr(ModelParams, "vector", c.wrap("ModelParams.vector", ModelParams.vector))
    monkeypatch.setattr(ConstraintSet, "vector", c.wrap("ConstraintSet.vector", ConstraintSet.vector))
    build = ConstraintSet.build.__func__
    monkeypatch.setattr(ConstraintSet, "build", classmethod(c.wrap("ConstraintSet.build", build)))
    # controller_vector is imported by name into several modules: patch every binding
    original = control_laws.controller_vector
    counted = c.wrap("controller_vector", original)
    for mod in list(importlib.sys.modules.values()):
        if getattr(mod, "__name__", "").startswith(("coopctl", "governors")) \
                and getattr(mod, "controller_vector", None) is original:
            monkeypatch.setattr(mod, "controller_vector", counted)
    monkeypatch.setattr(ca, "Function", c.wrap("casadi.Function", ca.Function))
    return c


def test_simulate_builds_each_vector_once(monkeypatch):
    exp = load_experiment(RG)
    builders = _cached_builders()
    before = {k: f.cache_info().misses for k, f in builders.items()}
    counter = _count_builders(monkeypatch)
    traj = simulate(exp)
    calls = dict(counter.calls)
    ran = {k: f.cache_info().misses - before[k] for k, f in builders.items()}
    print("builder calls in one simulate():", calls, "cached builders run:", {k: n for k, n in ran.items() if n})
    # once per run: the plant's model vector, the controller vector, the plant's constraint set
    assert calls.get("ModelParams.vector") == 1, calls
    assert calls.get("controller_vector") == 1, calls
    assert calls.get("ConstraintSet.build") == 1, calls
    # two constraint sets, each vectorized once: the plant's and the governor's (tightened)
    assert calls.get("ConstraintSet.vector") == 2, calls
    # the cached CasADi builders: at most once per process (a first test in the process builds them)
    assert all(n <= 1 for n in ran.values()), ran
    once = {k: f for k, f in builders.items() if f.cache_info().maxsize == 1}
    assert all(f.cache_info().misses <= 1 for f in once.values()), {k: f.cache_info() for k, f in once.items()}
    # every CasADi function built during the run came from a cached builder
    built = calls.get("casadi.Function", 0)
    assert built == 0 or sum(ran.values()) > 0, (built, ran)
    # the metrics and the plots take the run's parameters: nothing more is built
    from coopctl.metrics import compute_metrics

    counter.calls.clear()
    compute_metrics(traj)
    assert traj.loop is traj.params
    assert not {k: n for k, n in counter.calls.items() if k != "casadi.Function"}, counter.calls


def test_second_run_builds_no_casadi_function(monkeypatch):
    exp = load_experiment(RG)
    simulate(dataclasses.replace(exp, simulation=dataclasses.replace(exp.simulation, duration=1.0)))
    counter = _count_builders(monkeypatch)
    builders = _cached_builders()
    before = {k: f.cache_info().misses for k, f in builders.items()}
    simulate(dataclasses.replace(exp, simulation=dataclasses.replace(exp.simulation, duration=1.0)))
    assert counter.calls.get("casadi.Function", 0) == 0, counter.calls
    assert all(f.cache_info().misses == before[k] for k, f in builders.items())


def test_controller_names_follow_the_fields():
    gains = [f.name for f in dataclasses.fields(ControllerParams) if f.name != "thrust_law"]
    assert list(CONTROLLER_PARAM_NAMES) == [*gains, "feedforward", "M_a_hat", "L_hat", "g_hat", "T_max_hat"]
    assert MODEL_PARAM_NAMES == tuple(f.name for f in dataclasses.fields(ModelParams))
    assert CONSTRAINT_PARAM_NAMES[-len(CONSTRAINT_NAMES):] == tuple(f"enabled_{n}" for n in CONSTRAINT_NAMES)


def test_vectors_read_by_name():
    model = ModelParams(T_max=0.85, L=1.1)
    estimate = ModelParams(T_max=0.9, L=1.3)
    ctrl = ControllerParams(k_i=0.3, thrust_law="nominal")
    p = ClosedLoopParams.build(model, ctrl, estimate, ConstraintConfig())
    for a in (p.pm, p.pc, p.pk):
        assert not a.flags.writeable
        with pytest.raises(ValueError):
            a[0] = 1.0
    for name in MODEL_PARAM_NAMES:
        assert p.pm[PM_INDEX[name]] == getattr(model, name)
    assert p.pc[PC_INDEX["k_i"]] == 0.3 and p.pc[PC_INDEX["feedforward"]] == 0.0
    assert p.pc[PC_INDEX["L_hat"]] == 1.3 and p.pc[PC_INDEX["T_max_hat"]] == 0.9
    assert p.pc[PC_INDEX["M_a_hat"]] == estimate.M_a
    assert p.pk[PK_INDEX["alpha_lo"]] == p.constraints.alpha_lo
    assert p.pk[PK_INDEX["f_t_limit"]] == p.constraints.f_t_limit
    assert p.constraints.attainable == pytest.approx((p.constraints.alpha_lo - 0.02, p.constraints.alpha_hi + 0.02))
    assert p.n_states == 7 and ClosedLoopParams.build(model, ControllerParams(), None, ConstraintConfig()).n_states == 6
    # a derived loop shares what does not change
    tight = p.with_constraints(p.constraints.tightened(1e-3))
    assert tight.pc is p.pc and tight.pm is p.pm and tight.pk is not p.pk


def test_mass_coriolis_gravity_match_accelerations():
    """M q_dd + C q_dot + g + friction = tau, with M, C, g of model.py and q_dd of accelerations()."""
    rng = np.random.default_rng(7)
    for _ in range(200):
        L = rng.uniform(0.5, 2.0)
        p = ModelParams(m_a=rng.uniform(0.05, 0.5), m_b=rng.uniform(0.01, 0.2), L=L, d_G=rng.uniform(0.1, 1.0) * L,
                        I_b=rng.uniform(0.1, 3.0), zeta_x=rng.uniform(0, 2), zeta_alpha=rng.uniform(0, 1),
                        rod_torque=rng.uniform(-0.1, 0.1), T_max=5.0)
        s = rng.uniform(-2, 2, 7)
        s[IA] = rng.uniform(0, np.pi)
        fx, ta = rng.uniform(-5, 5, 2)
        x_dd, a_dd, _ = accelerations(s, fx, ta, 0.0, p)
        qd = np.array([s[IXD], s[IAD]])
        lhs = mass_matrix(s[IA], p) @ np.array([x_dd, a_dd]) + coriolis_matrix(s[IA], s[IAD], p) @ qd \
            + gravity_vector(s[IA], p) + np.array([p.zeta_x * qd[0], p.zeta_alpha * qd[1] - p.rod_torque])
        tau = np.array([fx, ta])
        scale = max(1.0, float(np.max(np.abs(tau))), float(np.max(np.abs(lhs))))
        np.testing.assert_allclose(lhs, tau, rtol=0, atol=1e-12 * scale)
