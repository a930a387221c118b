"""A plant other than the rod, compiled: the general RK4 kernel and a plug-in plant run with ``coopctl run``.

The plant is written into a temporary folder outside the package (``module:Class`` on
``plant.plugin_path``): a mass-spring-damper under state feedback with a spring feed-forward
(``u = k_p (v - p) - k_d w + k_ff v``), a position limit and a force limit, and the same records with
a nonlinear closed loop (a damped pendulum, ``sin`` gravity).  Judged here:

- the RK4 kernel (:func:`coopctl.kernel.rk4_functions`) against scipy's Radau at tight tolerances, with
  its substeps from the linearization's fastest mode (:func:`coopctl.kernel.rk4_substeps`), and a stiff
  gain that one substep a step cannot integrate but the chosen count does;
- ``coopctl run`` with the bisection RG, compiled (``COOPCTL_BACKEND=native``): 0 violations, the margins
  recomputed in numpy from the recorded states and applied references (not the run's own margins), and
  the same plant without a governor violating (so the check can fail);
- what the general kernel does not have, refused in one line naming the key and the plant.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from coopctl.config import parse_experiment
from coopctl.kernel import RK4_STEP_BOUND, plant_kernel, rk4_functions, rk4_substeps, run_kernel
from coopctl.native import generated_source, library, size_defines
from coopctl.params import ClosedLoopParams
from coopctl.plants.registry import resolve_kind
from coopctl.rollout import Rollout
from coopctl.spec import ConfigError

ROOT = Path(__file__).resolve().parent.parent

PLANT = '''
import dataclasses

import casadi as ca
import numpy as np

from coopctl.disturbances import DisturbanceConfig
from coopctl.plants import Plant, Quantity
from coopctl.spec import param, validate
from coopctl.uncertainty import UncertaintyConfig


@dataclasses.dataclass(frozen=True)
class Params:
    mass: float = param(1.0, "mass", unit="kg", gt=0)
    stiffness: float = param(2.0, "spring stiffness", unit="N/m", ge=0)
    damping: float = param(0.4, "damper", unit="N s/m", ge=0)

    def __post_init__(self):
        validate(self, "model")

    def vector(self):
        return [self.mass, self.stiffness, self.damping]

    def replace(self, **kw):
        return dataclasses.replace(self, **kw)


@dataclasses.dataclass(frozen=True)
class Controller:
    k_p: float = param(20.0, "position gain", unit="N/m", gt=0)
    k_d: float = param(3.0, "velocity gain", unit="N s/m", ge=0)
    integral_action = False
    n_states = 2

    def __post_init__(self):
        validate(self, "controller")

    def vector(self, estimate=None):
        # the spring's feed-forward: the controller's belief of the stiffness
        return [self.k_p, self.k_d, (estimate or Params()).stiffness]


@dataclasses.dataclass(frozen=True)
class ConstraintSet:
    p_max: float
    u_max: float
    delta: float = 0.0
    steady_interval: tuple | None = None  # the name Plant.reference_interval reads (None: not computed yet)
    enabled = (True, True)

    def vector(self):
        return np.array([self.p_max - self.delta, self.u_max * (1.0 - self.delta)])

    def tightened(self, delta):
        return dataclasses.replace(self, delta=self.delta + delta)

    def with_steady_interval(self, lo, hi):
        return dataclasses.replace(self, steady_interval=(lo, hi))

    def project_reference(self, r, inset=0.0):
        lo, hi = self.steady_interval or (-np.inf, np.inf)
        return np.clip(np.asarray(r, float), lo + inset, hi - inset)


@dataclasses.dataclass(frozen=True)
class Constraints:
    p_max: float = param(1.0, "largest position", unit="m")
    u_max: float = param(12.0, "largest force magnitude", unit="N", gt=0)

    def __post_init__(self):
        validate(self, "constraints")

    def resolve(self, model):
        return ConstraintSet(self.p_max, self.u_max)


@dataclasses.dataclass(frozen=True)
class Initial:
    p: float = param(0.0, "start position", unit="m")
    w: float = param(0.0, "start velocity", unit="m/s")

    def __post_init__(self):
        validate(self, "initial")

    def vector(self):
        return np.array([self.p, self.w])


@dataclasses.dataclass(frozen=True)
class Reference:
    p: float = param(2.0, "desired position", unit="m")

    def __post_init__(self):
        validate(self, "reference")

    def vector(self):
        return np.array([self.p])


@dataclasses.dataclass(frozen=True)
class Disturbances(DisturbanceConfig):
    pass


@dataclasses.dataclass(frozen=True)
class Uncertainty(UncertaintyConfig):
    PARAMS = Params


def spring(p):
    return p


def symbols(restoring):
    s, v = ca.SX.sym("s", 2), ca.SX.sym("v", 1)
    pm, pc = ca.SX.sym("pm", 3), ca.SX.sym("pc", 3)
    u = pc[0] * (v[0] - s[0]) - pc[1] * s[1] + pc[2] * restoring(v[0])
    return s, v, pm, pc, u


class MassSpringDamper(Plant):
    name = "msd"
    states = (Quantity("p", "m"), Quantity("w", "m/s"))
    references = (Quantity("p", "m"),)
    inputs = (Quantity("u", "N"),)
    Params, Controller, Constraints, Initial, Reference = Params, Controller, Constraints, Initial, Reference
    Disturbances, Uncertainty = Disturbances, Uncertainty
    constraint_names = ("p_below_max", "force_within_limit")
    projected_reference = "p"
    restoring = staticmethod(spring)

    @classmethod
    def closed_loop(cls):
        s, v, pm, pc, u = symbols(cls.restoring)
        acc = (u - pm[1] * cls.restoring(s[0]) - pm[2] * s[1]) / pm[0]
        return ca.Function(cls.name + "_rhs", [s, v, pm, pc], [ca.vertcat(s[1], acc)])

    @classmethod
    def margins(cls):
        s, v, pm, pc, u = symbols(cls.restoring)
        pk = ca.SX.sym("pk", 2)
        return ca.Function(cls.name + "_margins", [s, v, pm, pc, pk], [ca.vertcat(pk[0] - s[0], pk[1] - ca.fabs(u))])

    @classmethod
    def steady_state(cls, v, params, controller, estimate=None, vectors=None):
        pm, pc = vectors if vectors is not None else (params.vector(), controller.vector(estimate or params))
        return np.array([(pc[0] + pc[2]) * v[0] / (pc[0] + pm[1]), 0.0])

    @classmethod
    def linearization(cls, v, params, controller, estimate=None, *, include_integral=None, vectors=None):
        pm, pc = vectors if vectors is not None else (params.vector(), controller.vector(estimate or params))
        A = np.array([[0.0, 1.0], [-(pc[0] + pm[1]) / pm[0], -(pc[1] + pm[2]) / pm[0]]])
        return A, np.array([[0.0], [(pc[0] + pc[2]) / pm[0]]])

    @classmethod
    def constraint_set(cls, config, params):
        return config.resolve(params)

    @classmethod
    def steady_references(cls, pm_rows, pk_rows, controller, estimate, pc=None):
        return np.array([[-np.inf, pk[0]] for pk in pk_rows])


class Pendulum(MassSpringDamper):
    """The same records, gravity instead of the spring: nonlinear (its steady state is v at matched gains)."""

    name = "damped_pendulum"
    restoring = staticmethod(ca.sin)

    @classmethod
    def steady_state(cls, v, params, controller, estimate=None, vectors=None):
        return np.array([float(v[0]), 0.0])


class StiffHinted(MassSpringDamper):
    name = "stiff_hinted"
    stiff_state = "w"


class Blended(MassSpringDamper):
    """Its reference is read from a blend of the states: C cannot start as the library does."""

    name = "blended_reference"

    @classmethod
    def reference_of(cls, s):
        return np.array([s[0] + 0.5 * s[1]])
'''


@pytest.fixture(scope="module")
def plant_dir(tmp_path_factory):
    """A folder outside the package with the plug-in plants' module (a unique module name per process)."""
    tmp = tmp_path_factory.mktemp("plug_in_plant")
    name = f"msd_plant_{os.getpid()}"
    (tmp / "plants").mkdir()
    (tmp / "plants" / f"{name}.py").write_text(PLANT)
    return tmp, name


def _plant(plant_dir, cls="MassSpringDamper"):
    tmp, name = plant_dir
    return resolve_kind(f"{name}:{cls}", [str(tmp / "plants")])


def _loop(plant, h, **controller):
    return ClosedLoopParams.build(plant.Params(), plant.Controller(**controller),
                                  constraints=plant.Constraints(), fine_step=h, prediction_step=h)


def _radau(plant, params, s0, v, t_end, n):
    f = plant.closed_loop()
    sol = solve_ivp(lambda t, s: np.asarray(f(s, v, params.pm, params.pc)).ravel(), (0.0, t_end), s0,
                    method="Radau", rtol=1e-11, atol=1e-13, t_eval=np.linspace(0.0, t_end, n + 1)[1:])
    assert sol.success
    return sol.y.T


@pytest.mark.parametrize("cls", ["MassSpringDamper", "Pendulum"])
def test_rk4_matches_radau(plant_dir, cls):
    """The compiled RK4 kernel at a run's step, against Radau at rtol 1e-11: within 1e-7 over 4 s."""
    plant = _plant(plant_dir, cls)
    h, n = 0.005, 800
    params = _loop(plant, h)
    kernel = run_kernel(plant, params)
    assert kernel.integrator == "rk4" and kernel.substeps == 1 and not kernel.certifies
    s0, v = np.array([0.0, 0.0]), np.array([1.2])
    res = Rollout(params.pm, params.pc, params.pk, h, kernel=kernel).run(s0, v, n, record=True)
    err = np.abs(res.states - _radau(plant, params, s0, v, n * h, n)).max()
    print(f"{cls}: max |RK4 - Radau| = {err:.2e} over {n * h:g} s at h = {h} s")
    assert err < 1e-7  # RK4: about n (|lambda| h)^5 / 120 |s| = 800 x 5e-11 x 1.2 = 5e-8
    # the margins the kernel records are the plant's margins at the recorded states
    g = np.asarray(plant.margins().map(n)(res.states.T, v, params.pm, params.pc, params.pk)).T
    assert np.abs(res.margins - g).max() < 1e-12


def test_rk4_substeps_from_the_fastest_mode(plant_dir):
    """A stiff, lightly damped gain (|lambda| about 100 1/s, 19 periods in 1.2 s) at a 0.03 s step: the chosen
    substeps keep |lambda h_sub| <= RK4_STEP_BOUND and match Radau to 1 %; one substep a step (|lambda h|
    about 3, outside RK4's stability region) blows up; a step needing more than RK4_MAX_SUBSTEPS is refused."""
    plant = _plant(plant_dir)
    h, n = 0.03, 40
    params = _loop(plant, h, k_p=10000.0, k_d=20.0)
    A, _ = plant.linearization(np.array([1.0]), params.model, params.controller, vectors=(params.pm, params.pc))
    rate = np.abs(np.linalg.eigvals(A)).max()
    m = rk4_substeps(plant, np.array([1.0]), params, h)
    assert m == int(np.ceil(rate * h / RK4_STEP_BOUND)) and m > 1 and rate * h / m <= RK4_STEP_BOUND
    assert run_kernel(plant, params).substeps == m
    s0, v = np.array([0.0, 0.0]), np.array([0.5])
    ref = _radau(plant, params, s0, v, n * h, n)
    good = Rollout(params.pm, params.pc, params.pk, h, kernel=plant_kernel(plant, m)).run(s0, v, n, record=True)
    bad = Rollout(params.pm, params.pc, params.pk, h, kernel=plant_kernel(plant, 1)).run(s0, v, n, record=True)
    err_good = np.abs(good.states - ref).max() / np.abs(ref).max()
    print(f"|lambda| = {rate:.1f} 1/s, {m} substeps: relative error {err_good:.1e}")
    assert err_good < 1e-3  # (measured 2.1e-4; half the substeps give 3.2e-3)
    assert not np.all(np.abs(bad.states - ref).max(axis=0) < 1.0)
    with pytest.raises(ConfigError, match=r"plant.kind = 'msd': its fastest mode \(100 1/s\) needs \d+ RK4 substeps "
                                          r"of a 1.5 s step \(allowed at most 64\); shorten simulation.step"):
        rk4_substeps(plant, np.array([1.0]), params, 1.5)


def test_the_library_is_generated_per_plant(plant_dir):
    """Sizes and constants come from the plant: the rod's source names its certificate box, the plug-in's
    none of the rod's sizes; each is its own cached library."""
    plant = _plant(plant_dir)
    kernel = plant_kernel(plant, 3)
    defines = size_defines(kernel=kernel)
    for line in ("#define COOP_NS 2\n", "#define COOP_NREF 1\n", "#define COOP_NG 2\n", "#define COOP_NPM 3\n",
                 "#define COOP_NPK 2\n", "#define COOP_CERTIFIES 0\n", "#define COOP_SUB 1\n"):
        assert line in defines
    rod = size_defines()
    assert "#define COOP_CERT_BOX_INIT {0.3, 1.0, 0.3, 2.0, 0.3, 30.0}\n" in rod and "#define COOP_CERTIFIES 1\n" in rod
    assert generated_source(kernel) != generated_source()
    lib = library(kernel=kernel)
    assert lib is not None and lib.kernel is kernel and library(kernel=kernel) is lib
    assert len(rk4_functions(plant, 2)) == 15


def _run(tmp, toml: str, *sets: str) -> subprocess.CompletedProcess:
    path = tmp / "exp.toml"
    path.write_text(toml)
    out = tmp / "out"
    if out.exists():
        import shutil  # (only to rerun into the same folder)
        shutil.rmtree(out)
    env = {**os.environ, "COOPCTL_BACKEND": "native"}  # compiled, or an error: never the VM
    return subprocess.run([sys.executable, "-m", "coopctl", "run", str(path), "--out", str(out),
                           *(a for s in sets for a in ("--set", s))],
                          capture_output=True, text=True, timeout=600, cwd=tmp, env=env)


def _experiment(name: str, governor: str) -> str:
    return (f'title = "mass-spring-damper"\n[plant]\nkind = "{name}:MassSpringDamper"\nplugin_path = ["plants"]\n'
            f'[governor]\nkind = "{governor}"\nterminal_condition = false\n'
            '[simulation]\nduration = 6.0\nstep = 0.005\noutput_step = 0.005\n')


def _judged_margins(tmp) -> tuple[np.ndarray, np.ndarray]:
    """The margins recomputed in numpy from trajectory.csv: p_max - p, and u_max - |u| with the controller's
    u = k_p (v - p) - k_d w + k v at the default records (k_p 20, k_d 3, k 2; p_max 1 m, u_max 12 N)."""
    data = np.genfromtxt(tmp / "out" / "trajectory.csv", delimiter=",", names=True)
    p, w, v = data["p"], data["w"], data["p_applied"]
    # each state with the reference held into it and with the one applied from it (the next row's): the
    # force jumps at every reference switch, and both sides of the switch must keep the limit
    v_next = np.append(v[1:], v[-1])
    u = np.maximum(np.abs(20.0 * (v - p) - 3.0 * w + 2.0 * v), np.abs(20.0 * (v_next - p) - 3.0 * w + 2.0 * v_next))
    return 1.0 - p, 12.0 - u


def test_a_plug_in_plant_runs_compiled_with_the_bisection_rg(plant_dir):
    tmp, name = plant_dir
    r = _run(tmp, _experiment(name, "bisection"))
    assert r.returncode == 0, r.stderr
    print(r.stdout.strip())
    assert "constraint_violated = False" in r.stdout and "success = True" in r.stdout
    position, force = _judged_margins(tmp)
    assert len(position) == 6.0 / 0.005 + 1
    print(f"judged: min p margin {position.min():.3g} m, min force margin {force.min():.3g} N")
    assert position.min() >= 0.0 and force.min() >= 0.0
    # and the governor did its job: the projected target (p_max = 1 m) is nearly reached
    assert position[-1] < 0.02
    # without a governor the step to 2 m breaks both limits: the judge can fail
    r = _run(tmp, _experiment(name, "none"))
    assert r.returncode == 0, r.stderr
    position, force = _judged_margins(tmp)
    assert position.min() < -0.5 and force.min() < 0.0


@pytest.mark.parametrize("sets, text", [
    (["governor.terminal_condition=true"],
     "governor.terminal_condition = true: plant 'msd' has no compiled certificate"),
    (["governor.kind=erg", "governor.erg.dsm=lyapunov"],
     "governor.erg.dsm = 'lyapunov': plant 'msd' is on the general kernel and its closed loop is not linear "
     "(margin 'force_within_limit' is not affine"),
    (["governor.kind=erg", "governor.erg.lyapunov_weights=2"],
     "governor.erg.lyapunov_weights: the rod's six states; plant 'msd' takes governor.erg.state_weights (2 numbers"),
    (["governor.kind=mpc", "governor.mpc.weight_alpha=2.0"],
     "governor.mpc.weight_alpha: the rod's reference weight; plant 'msd' takes governor.mpc.weights (one number"),
    (["disturbances.controller_sample_time=0.01"],
     "disturbances.controller_sample_time = 0.01 s: plant 'msd' runs its continuous closed loop only"),
])
def test_what_the_general_kernel_lacks_is_refused_in_one_line(plant_dir, sets, text):
    tmp, name = plant_dir
    data = {"plant": {"kind": f"{name}:MassSpringDamper", "plugin_path": [str(tmp / "plants")]},
            "governor": {"kind": "bisection", "terminal_condition": False}}
    for s in sets:
        key, value = s.split("=")
        *path, field = key.split(".")
        table = data
        for section in path:
            table = table.setdefault(section, {})
        table[field] = (float(value) if "." in value else value == "true" if value in ("true", "false")
                        else [2.0] * 6 if field == "lyapunov_weights" else value)
    with pytest.raises(ConfigError) as err:
        parse_experiment(data)
    assert text in str(err.value) and "\n" not in str(err.value)


def test_a_stiff_hint_on_another_plant_is_refused(plant_dir):
    tmp, name = plant_dir
    with pytest.raises(ConfigError, match=r"plant.kind = 'stiff_hinted': stiff_state = 'w', but the exponential "
                                          r"integrator is the rod's"):
        parse_experiment({"plant": {"kind": f"{name}:StiffHinted", "plugin_path": [str(tmp / "plants")]},
                          "governor": {"terminal_condition": False}})


def test_export_of_a_plant_on_the_general_kernel(plant_dir):
    """The bisection RG of a plant on the general kernel is exportable (its C is compiled and compared with the
    library in tests/test_two_tank.py); a plant whose start's reference the C cannot read is refused in one line."""
    from coopctl.export import check_exportable

    tmp, name = plant_dir
    governor = {"kind": "bisection", "terminal_condition": False}
    check_exportable(parse_experiment({"plant": {"kind": f"{name}:MassSpringDamper",
                                                 "plugin_path": [str(tmp / "plants")]}, "governor": governor}))
    exp = parse_experiment({"plant": {"kind": f"{name}:Blended", "plugin_path": [str(tmp / "plants")]},
                            "governor": governor})
    with pytest.raises(ConfigError, match=r"^export: plant.kind = 'blended_reference' cannot be exported: its "
                                          r"reference_of\(\) is not a selection of states[^\n]*$"):
        check_exportable(exp)


def test_a_robust_ensemble_takes_the_substeps_its_stiffest_scenario_needs(plant_dir):
    """The kernel of a context with scenarios integrates each as accurately as the nominal loop: its RK4
    substeps are the largest any scenario needs (a stiffer scenario on the nominal count drifts)."""
    plant = _plant(plant_dir)
    h = 0.03
    nominal, stiff = _loop(plant, h), _loop(plant, h, k_p=10000.0, k_d=20.0)
    m_nominal, m_stiff = run_kernel(plant, nominal).substeps, run_kernel(plant, stiff).substeps
    assert m_stiff > m_nominal
    assert run_kernel(plant, nominal, scenarios=[stiff]).substeps == m_stiff


def test_an_edited_plug_in_plant_moves_the_sweep_keys(tmp_path):
    """A sweep keys its points by a plug-in plant's source as by a plug-in governor's: edited, recomputed."""
    from coopctl.sweep.keys import plugin_fingerprint

    folder = tmp_path / "plants"
    folder.mkdir()
    module = f"edited_plant_{os.getpid()}"
    (folder / f"{module}.py").write_text(PLANT)
    kind = f"{module}:MassSpringDamper"
    before = plugin_fingerprint(kind, [str(folder)], "plant")
    (folder / f"{module}.py").write_text(PLANT + "\n# edited\n")
    after = plugin_fingerprint(kind, [str(folder)], "plant")
    assert before is not None and after is not None and before != after
    assert plugin_fingerprint("rod", [], "plant") is None


def test_a_second_module_of_a_loaded_name_is_refused_in_one_line(tmp_path):
    """Two plug-in folders with a module of the same name: the second is refused, never given the first's class."""
    module = f"twin_plant_{os.getpid()}"
    for side in ("a", "b"):
        (tmp_path / side).mkdir()
        (tmp_path / side / f"{module}.py").write_text(PLANT)
    resolve_kind(f"{module}:MassSpringDamper", [str(tmp_path / "a")])
    with pytest.raises(ConfigError, match=r"is loaded from .* already; a second module of that name") as err:
        resolve_kind(f"{module}:MassSpringDamper", [str(tmp_path / "b")])
    assert "\n" not in str(err.value)


def test_analyze_and_sweep_a_plant_without_its_parts(plant_dir):
    """``coopctl analyze`` of a plant with neither an analysis of its own nor the plant and controller apart: the
    eigenvalues of the Jacobian written out here (m w' = k_p (v - p) - k_d w + k v - k p - c w), no loop margins
    or sampled verdict (said in one line), the horizon verdict; ``coopctl sweep`` draws the generic overlay."""
    import json

    tmp, name = plant_dir
    (tmp / "exp.toml").write_text(_experiment(name, "bisection") + '[sweep]\nsave_trajectories = true\n'
                                  '[sweep.grid]\n"reference.p" = [0.5, 2.0]\n[sweep.plot]\nkind = "overlay"\n')
    env = {**os.environ, "COOPCTL_BACKEND": "native"}
    for out in ("analysis", "sweep"):
        if (tmp / out).exists():
            import shutil  # (only to rerun into the same folder)
            shutil.rmtree(tmp / out)
    r = subprocess.run([sys.executable, "-m", "coopctl", "analyze", "exp.toml", "--out", "analysis"],
                       capture_output=True, text=True, timeout=600, cwd=tmp, env=env)
    assert r.returncode == 0, r.stderr
    print(r.stdout.strip())
    assert "sampled loop: no verdict (the plant gives no plant and controller apart" in r.stdout
    rep = json.loads((tmp / "analysis" / "analysis.json").read_text())
    assert rep["loop"] is None and rep["sampled"] is None and rep["target"]["p"] < 1.0
    A = np.array([[0.0, 1.0], [-(20.0 + 2.0) / 1.0, -(3.0 + 0.4) / 1.0]])
    ev = sorted(np.linalg.eigvals(A), key=lambda e: e.imag)
    got = sorted((complex(*e) for e in rep["linearization"]["eigenvalues"]), key=lambda e: e.imag)
    assert np.allclose(got, ev, rtol=1e-12)
    # the static gain -A^-1 B: p moves (k_p + k) / (k_p + k) = 1 per unit of v, as the steady-state map
    lin = rep["linearization"]
    assert np.allclose(lin["static_gain"], [[1.0], [0.0]]) and lin["static_gain_agrees"]
    r = subprocess.run([sys.executable, "-m", "coopctl", "sweep", "exp.toml", "--out", "sweep", "--jobs", "1"],
                       capture_output=True, text=True, timeout=600, cwd=tmp, env=env)
    assert r.returncode == 0, r.stderr
    assert "2 points (2 computed, 0 reused, 0 failed), table.csv, figure.png" in r.stdout
