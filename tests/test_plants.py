"""The plant interface: ``[plant] kind`` selection, the rod behind it, and plug-in plants.

An explicit ``[plant] kind = "rod"`` must change nothing (the paper's RG case, bit for bit); an
unknown kind and a ``[model]`` key the plant does not declare are one-line errors naming the plant;
a plug-in plant (``module:Class`` in ``plant.plugin_path``, or :func:`register`) has its ``[model]``
validated by its own record and its closed loop checked for the kernel generated from it (a plant that
gives none is refused in one line; plug-in plants that run are ``tests/test_plant_kernel.py``'s).
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from coopctl.config import dump_experiment, load_experiment, parse_experiment
from coopctl.plants import Plant
from coopctl.plants.registry import BUILTIN, REGISTRY, register, resolve_kind
from coopctl.plants.rod.plant import RodPlant
from coopctl.simulation import simulate
from coopctl.spec import ConfigError

ROOT = Path(__file__).resolve().parent.parent
RG = ROOT / "experiments" / "paper" / "rg.toml"

PENDULUM = '''
import dataclasses
from coopctl.plants import Plant, Quantity
from coopctl.spec import param, validate


@dataclasses.dataclass(frozen=True)
class PendulumParams:
    length: float = param(1.0, "pendulum length", unit="m", gt=0)
    mass: float = param(0.2, "bob mass", unit="kg", gt=0)

    def __post_init__(self):
        validate(self, "model")

    def vector(self):
        return [self.length, self.mass]


class Pendulum(Plant):
    name = "pendulum"
    states = (Quantity("angle", "rad"), Quantity("rate", "rad/s"))
    references = (Quantity("angle", "rad"),)
    Params = PendulumParams
    Controller = PendulumParams
    constraint_names = ("angle_upper",)
    projected_reference = "angle"

    @classmethod
    def closed_loop(cls):
        return None

    @classmethod
    def margins(cls):
        return None

    @classmethod
    def steady_state(cls, v, params, controller, estimate=None):
        return [v[0], 0.0]

    @classmethod
    def steady_references(cls, pm_rows, pk_rows, controller, estimate, pc=None):
        return [[-1.0, 1.0] for _ in pm_rows]

    @classmethod
    def linearization(cls, v, params, controller, estimate=None, *, include_integral=None, vectors=None):
        return [[0.0, 1.0], [-1.0, -1.0]], [[0.0], [1.0]]

    @classmethod
    def constraint_set(cls, config, params):
        return None


class HalfPendulum(Plant):
    name = "half_pendulum"
    Params = PendulumParams
'''


def test_the_rod_is_the_default_and_registered():
    assert BUILTIN["rod"] is RodPlant and REGISTRY["rod"] is RodPlant and resolve_kind("rod") is RodPlant
    exp = load_experiment(RG)
    assert exp.plant.kind == "rod" and exp.plant.definition is RodPlant
    # the rod's declarations are its records', not a second list
    assert RodPlant.param_names() == tuple(f.name for f in dataclasses.fields(exp.model) if f.name != "rod_torque")
    assert len(RodPlant.states) == 7 and RodPlant.state_names()[RodPlant.state_names().index("alpha")] == "alpha"
    assert RodPlant.stiff_state in RodPlant.state_names()
    assert np.array_equal(RodPlant.param_vector(exp.model), exp.model.vector())


def test_rod_maps_are_the_library_s():
    exp = load_experiment(RG)
    v = np.array([0.5, 2.0])
    s = RodPlant.steady_state(v, exp.model, exp.controller)
    f = RodPlant.closed_loop()
    from coopctl.params import loop_vectors
    pm, pc = loop_vectors(exp.model, exp.controller)
    assert float(np.max(np.abs(np.asarray(f(s, v, pm, pc))))) < 1e-9
    assert RodPlant.margins().numel_out() == len(RodPlant.constraint_names)


def test_explicit_plant_kind_rod_gives_identical_results(tmp_path):
    """rg.toml with an explicit [plant] kind = "rod" is the same experiment and the same run, bit for bit."""
    explicit = tmp_path / "rg_rod.toml"
    explicit.write_text(RG.read_text() + '\n[plant]\nkind = "rod"\n')
    a, b = load_experiment(RG), load_experiment(explicit)
    assert a == b and dump_experiment(a) == dump_experiment(b)
    assert '[plant]\nkind = "rod"' in dump_experiment(a)
    ta, tb = simulate(a), simulate(b)
    for name in ("t", "states", "applied", "margins"):
        assert np.array_equal(getattr(ta, name), getattr(tb, name)), name
    assert [u.rollouts for u in ta.updates] == [u.rollouts for u in tb.updates]


@pytest.mark.parametrize(("sets", "text"), [
    (["plant.kind=pendulumx"], "unknown plant.kind = 'pendulumx'; known kinds: double_integrator, rod"),
    (["model.length=1.0"], "unknown key model.length of plant 'rod'; known keys of [model]: F_max"),
    (["nominal_model.length=1.0"], "unknown key nominal_model.length of plant 'rod'"),
    (["governor.prediction_model.length=1.0"], "unknown key governor.prediction_model.length of plant 'rod'"),
    (["plant.kindd=rod"], "unknown key plant.kindd; known keys of [plant]: kind, plugin_path"),
    (["plant.kind=3"], "plant.kind: expected a string"),
])
def test_plant_errors_are_one_line_naming_the_plant(sets, text):
    with pytest.raises(ConfigError) as exc:
        load_experiment(RG, sets)
    assert text in str(exc.value) and len(str(exc.value).splitlines()) == 1, str(exc.value)


def test_plant_errors_on_the_command_line(tmp_path):
    for sets, text in ((["plant.kind=nosuch"], "unknown plant.kind = 'nosuch'"),
                       (["model.nosuch=1"], "unknown key model.nosuch of plant 'rod'")):
        r = subprocess.run([sys.executable, "-m", "coopctl", "run", str(RG), "--out", str(tmp_path / "o"),
                            *(a for s in sets for a in ("--set", s))],
                           capture_output=True, text=True, timeout=300, cwd=tmp_path)
        assert r.returncode == 2 and len(r.stderr.splitlines()) == 1 and text in r.stderr, r.stderr
        assert not (tmp_path / "o").exists()


@pytest.fixture
def pendulum_dir(tmp_path):
    name = f"pend_{os.getpid()}_{abs(hash(str(tmp_path))) % 10**8}"
    (tmp_path / "plants").mkdir()
    (tmp_path / "plants" / f"{name}.py").write_text(PENDULUM)
    return tmp_path, name


def test_a_plug_in_plant_validates_its_own_model_and_its_closed_loop(pendulum_dir):
    tmp, name = pendulum_dir
    path = tmp / "exp.toml"
    path.write_text(f'[plant]\nkind = "{name}:Pendulum"\nplugin_path = ["plants"]\n\n[model]\nlength = 0.5\n')
    with pytest.raises(ConfigError) as exc:
        load_experiment(path)
    text = str(exc.value)
    # the [model] is valid; the closed loop (None here) is what the kernel cannot be generated from
    assert text == ("plant.kind = 'pendulum': its closed_loop() must return a casadi.Function with 4 inputs and one "
                    "output, got NoneType"), text
    with pytest.raises(ConfigError, match=r"unknown key model\.T_max of plant 'pendulum'; known keys of "
                                          r"\[model\]: length, mass"):
        load_experiment(path, ["model.T_max=1.0"])
    with pytest.raises(ConfigError, match=r"model\.length = -1\.0: out of range, allowed \(0, inf\) m"):
        load_experiment(path, ["model.length=-1.0"])
    # a module not on the plug-in path: the message says where to put it, as for governors
    with pytest.raises(ConfigError, match="current directory is not searched.*plant.plugin_path"):
        parse_experiment({"plant": {"kind": f"{name}_absent:Pendulum"}})
    with pytest.raises(ConfigError, match=r"is an abstract class \(does not implement closed_loop, constraint_set"):
        parse_experiment({"plant": {"kind": f"{name}:HalfPendulum", "plugin_path": [str(tmp / "plants")]}})
    with pytest.raises(ConfigError, match="defines no top-level class 'Nope'"):
        parse_experiment({"plant": {"kind": f"{name}:Nope", "plugin_path": [str(tmp / "plants")]}})


def test_register_a_plant():
    class Toy(RodPlant):
        name = "toy_rod_variant"

    try:
        assert register(Toy) is Toy and resolve_kind("toy_rod_variant") is Toy
        # the rod's closed loop under another name: the rod's kernel, so it runs
        assert parse_experiment({"plant": {"kind": "toy_rod_variant"}}).plant.definition is Toy
    finally:
        REGISTRY.pop("toy_rod_variant", None)

    class Clash(RodPlant):
        name = "rod"

    with pytest.raises(ValueError, match="built-in kind"):
        register(Clash)
    with pytest.raises(TypeError):
        register(int)
    assert issubclass(RodPlant, Plant)


def test_the_rod_s_certificate_box_is_the_compiled_driver_s():
    """The C driver's box is generated from the hint the plant declares (``COOP_CERT_BOX_INIT``)."""
    import re

    from coopctl.kernel import plant_kernel
    from coopctl.native import size_defines
    c = (ROOT / "coopctl" / "native" / "certificate.c").read_text()
    assert re.search(r"COOP_CERT_BOX\[COOP_CN\]\s*=\s*COOP_CERT_BOX_INIT;", c)
    m = re.search(r"#define COOP_CERT_BOX_INIT \{([^}]*)\}", size_defines(kernel=plant_kernel(RodPlant)))
    assert m and tuple(float(z) for z in m[1].split(",")) == RodPlant.certificate_box


def test_the_stiff_hint_is_the_mode_the_integrator_treats_exactly():
    """The rod's stiff_state is the state whose rate the kernel's exponential integrator takes from the
    model (closed_loop.attitude_relaxation_rate differentiates that state's equation in that state)."""
    import casadi as ca

    from coopctl.plants.rod.closed_loop import attitude_relaxation_rate, symbols

    y = symbols()
    i = RodPlant.state_names().index(RodPlant.stiff_state)
    by_hint = ca.Function("h", [y.s, y.mode, y.pm, y.pc], [-ca.jacobian(y.rhs_modal[i], y.s[i])])
    kernel = ca.Function("k", [y.s, y.mode, y.pm, y.pc], [attitude_relaxation_rate(y.rhs_modal, y.s)])
    exp = load_experiment(RG)
    from coopctl.params import loop_vectors
    pm, pc = loop_vectors(exp.model, exp.controller)
    s = RodPlant.steady_state(np.array([0.5, 2.0]), exp.model, exp.controller)
    for mode in (-1.0, 0.0, 1.0):
        assert float(by_hint(s, mode, pm, pc)) == float(kernel(s, mode, pm, pc)) > 0


def test_rod_hooks_match_the_library():
    exp = load_experiment(RG)
    from coopctl.plants.rod.attainable import attainable_interval
    lo, hi = attainable_interval(exp.model)
    assert RodPlant.named_values(exp.model) == {"alpha_min": (lo, 1), "alpha_max": (hi, -1)}
    assert set(RodPlant.command_margins) <= set(RodPlant.constraint_names)
    s = RodPlant.steady_state(np.array([0.3, 2.0]), exp.model, exp.controller)
    assert np.array_equal(RodPlant.reference_of(s), [0.3, 2.0])
    A, B = RodPlant.linearization(np.array([0.3, 2.0]), exp.model, exp.controller)
    assert A.shape == (6, 6) and B.shape == (6, 2)
    iv = RodPlant.steady_references(exp.model.vector()[None, :], RodPlant.constraint_set(exp.constraints,
                                    exp.model).vector()[None, :], exp.controller, exp.model)
    assert iv.shape == (1, 2) and iv[0, 0] < 2.0 < iv[0, 1]
    module, _, function = RodPlant.animation.partition(":")
    import importlib
    assert callable(getattr(importlib.import_module(module), function))


def test_a_plant_without_animation_is_one_line(tmp_path, monkeypatch):
    """coopctl animate asks the run's plant for its animation; one without says so in one line."""
    from coopctl import commands

    class Still(RodPlant):
        name = "still_rod"
        animation = None

    monkeypatch.setattr(commands, "run_plant", lambda _run: Still)
    with pytest.raises(ConfigError, match="plant 'still_rod' has no animation"):
        commands._cmd_animate(type("A", (), {"run": str(tmp_path), "fps": 20, "speed": 2.0})())
