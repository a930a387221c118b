"""A nonlinear plant of a user's own, outside the package: the two-tank level system of ``docs/byo_plant``.

Two tanks in series with square-root (Torricelli) outflow, a pump into tank 1, a proportional level
controller with feed-forward on tank 2's level (``q = k_p (v - h2) + ff a2 sqrt(2 g v)``), level limits on
both tanks and pump-flow limits (``0 <= q <= q_max``), written with the kit (:mod:`coopctl.plants.kit`) in
under 80 lines.  The file and its experiment are copied to a temporary folder and run there, compiled
(``COOPCTL_BACKEND=native``), with the command line.  Judged here, by this file's own arithmetic:

- ``coopctl run`` with the bisection RG: every limit kept at every recorded step (both sides of each
  reference switch for the pump flow), recomputed from trajectory.csv; without a governor both limits break;
- ``coopctl analyze``: the eigenvalues against the Jacobian written out by hand here, the phase margin
  against a frequency sweep of the loop written out here, the sampled-data limit against this file's own
  zero-order-hold spectral radius;
- ``coopctl sweep``: every point runs, keeps its limits and the overlay is drawn;
- ``coopctl export``: the C compiles with the strict flags and decides as the library, bit for bit;
- the kit's exact steady-state map (also under a mismatched controller model) and its admissible interval
  against the closed form;
- bad input, each one line naming the plant and the key: no margins, margins of the wrong size, a steady-state
  map off the dynamics (the residual named), a plant module in the current folder only.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

from coopctl.config import parse_experiment
from coopctl.plants.registry import resolve_kind
from coopctl.spec import ConfigError

ROOT = Path(__file__).resolve().parent.parent
BYO = ROOT / "docs" / "byo_plant"
# the plant's default numbers, typed here for the judge (the plant file is not read by the arithmetic)
A1 = A2 = 0.01
O1, O2, G = 0.002, 0.0015, 9.81
K_P, FF = 0.01, 1.0
H1_MIN, H1_MAX, H2_MIN, H2_MAX, Q_MIN, Q_MAX = 0.05, 0.6, 0.05, 0.8, 0.0, 0.008
C1, C2 = O1 * np.sqrt(2 * G), O2 * np.sqrt(2 * G)


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    """The user's folder: the plant file and its experiment, copied out of the package's tree."""
    tmp = tmp_path_factory.mktemp("byo_plant")
    for name in ("two_tank.py", "two_tank.toml"):
        shutil.copy(BYO / name, tmp / name)
    return tmp


def _coopctl(folder: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "COOPCTL_BACKEND": "native"}  # compiled, or an error: never the VM
    return subprocess.run([sys.executable, "-m", "coopctl", *args], capture_output=True, text=True, timeout=600,
                          cwd=folder, env=env)


def _pump(v: np.ndarray, h2: np.ndarray) -> np.ndarray:
    return K_P * (v - h2) + FF * C2 * np.sqrt(np.maximum(v, 0.0))


def _judged(run: Path) -> dict[str, np.ndarray]:
    """Each limit's margin at every recorded step, from trajectory.csv's levels and applied references."""
    data = np.genfromtxt(run / "trajectory.csv", delimiter=",", names=True)
    h1, h2, v = data["h1"], data["h2"], data["h2_applied"]
    v_next = np.append(v[1:], v[-1])  # the flow jumps at a switch: the reference held and the one applied next
    q_hi = np.maximum(_pump(v, h2), _pump(v_next, h2))
    q_lo = np.minimum(_pump(v, h2), _pump(v_next, h2))
    return {"h1_max": H1_MAX - h1, "h1_min": h1 - H1_MIN, "h2_max": H2_MAX - h2, "h2_min": h2 - H2_MIN,
            "q_max": Q_MAX - q_hi, "q_min": q_lo - Q_MIN, "q": data["q"], "q_judged": _pump(v, h2), "h2": h2}


def test_the_plant_file_is_short():
    lines = (BYO / "two_tank.py").read_text().splitlines()
    print(f"docs/byo_plant/two_tank.py: {len(lines)} lines")
    assert len(lines) < 80


def test_run_keeps_every_limit_and_without_a_governor_breaks_them(folder):
    r = _coopctl(folder, "run", "two_tank.toml", "--out", "run")
    assert r.returncode == 0, r.stderr
    print(r.stdout.strip())
    assert "constraint_violated = False" in r.stdout and "success = True" in r.stdout
    m = _judged(folder / "run")
    assert len(m["h2"]) == round(30.0 / 0.02) + 1
    # the recorded pump flow is the controller's, as this file computes it
    assert np.abs(m["q"] - m["q_judged"]).max() < 1e-9
    worst = {k: float(m[k].min()) for k in ("h1_max", "h1_min", "h2_max", "h2_min", "q_max", "q_min")}
    print("judged smallest margins:", {k: f"{v:.3g}" for k, v in worst.items()})
    assert min(worst.values()) >= 0.0
    # the desired 1 m is above h2_max: the governor brings the level up to the projected target (0.8 m less insets)
    assert abs(m["h2"][-1] - (H2_MAX - 0.005 - 1e-4)) < 2e-3
    # the plant draws no animation: refused in one line
    r = _coopctl(folder, "animate", "run")
    assert r.returncode == 2 and r.stderr.strip() == ("coopctl: error: plant 'two_tank' has no animation "
                                                      "(its `animation` is None)")
    # no governor: the step to 1 m overflows tank 2 and asks the pump for more than it gives
    r = _coopctl(folder, "run", "two_tank.toml", "--out", "none", "--set", "governor.kind=none")
    assert r.returncode == 0, r.stderr
    m = _judged(folder / "none")
    print(f"no governor: h2_max margin {m['h2_max'].min():.3g} m, q_max margin {m['q_max'].min():.3g} m^3/s")
    assert m["h2_max"].min() < -0.1 and m["q_max"].min() < -0.003


def _hand_jacobian(h2: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The closed loop's Jacobian at rest at ``h2`` (with h1 = h2 (O2/O1)^2), written out here: the plant
    (A, b) with the pump held and the controller's gain k (u = k s)."""
    h1 = h2 * (O2 / O1) ** 2
    d1, d2 = C1 / (2 * np.sqrt(h1)), C2 / (2 * np.sqrt(h2))
    A = np.array([[-d1 / A1, 0.0], [d1 / A2, -d2 / A2]])
    b = np.array([[1.0 / A1], [0.0]])
    k = np.array([[0.0, -K_P]])
    return A, b, k


def test_analyze_agrees_with_the_hand_linearization(folder):
    r = _coopctl(folder, "analyze", "two_tank.toml", "--out", "analysis")
    assert r.returncode == 0, r.stderr
    print(r.stdout.strip())
    out = folder / "analysis"
    assert {"analysis.json", "config.toml", "linearization.png"} <= {p.name for p in out.iterdir()}
    assert r.stdout.startswith("wrote analysis: plant 'two_tank': stable at the target")
    rep = json.loads((out / "analysis.json").read_text())
    target = rep["target"]["h2"]
    assert abs(target - (H2_MAX - 0.005 - 1e-4)) < 1e-6  # the steady set's top less the governor's insets
    A, b, k = _hand_jacobian(target)
    cl = A + b @ k
    ev = sorted(np.linalg.eigvals(cl), key=lambda e: (e.real, e.imag))
    got = sorted((complex(*e) for e in rep["linearization"]["eigenvalues"]), key=lambda e: (e.real, e.imag))
    assert np.allclose(got, ev, rtol=1e-9, atol=1e-12)
    assert rep["linearization"]["stable"] and rep["loop"]["split_agrees"] and rep["linearization"]["static_gain_agrees"]
    assert abs(rep["linearization"]["settling_time_s"] - 4.0 / -max(e.real for e in ev)) < 1e-9
    assert rep["horizon"]["covers_settling"] == (rep["linearization"]["settling_time_s"] <= 10.0)
    # the phase margin: where |L(jw)| = 1 for L = -k (jw - A)^-1 b, on a fine grid here
    w = np.geomspace(1e-3, 1e3, 200001)
    L = np.array([(-k @ np.linalg.solve(1j * x * np.eye(2) - A, b))[0, 0] for x in w[::100]])
    i = int(np.argmin(np.abs(np.abs(L) - 1.0)))
    lo, hi = w[::100][max(i - 1, 0)], w[::100][i + 1]
    ws = np.linspace(lo, hi, 20001)
    Ls = np.array([(-k @ np.linalg.solve(1j * x * np.eye(2) - A, b))[0, 0] for x in ws])
    j = int(np.argmin(np.abs(np.abs(Ls) - 1.0)))
    pm = 180.0 + np.degrees(np.angle(Ls[j]))
    margins = rep["loop"]["margins"]["q"]
    print(f"phase margin: report {margins['phase_margin_deg']:.4f} deg, judged {pm:.4f} deg at {ws[j]:.4f} rad/s")
    assert abs(margins["phase_margin_deg"] - pm) < 1e-2 and abs(margins["gain_crossover_rad_s"] - ws[j]) < 1e-3
    assert margins["gain_margin"] == "inf"  # a second-order loop's phase never reaches -180 deg
    # the sampled limit: this file's own ZOH spectral radius just below and just above it
    limit = rep["sampled"]["max_stable_sample_time_s"]["no_delay"]

    def rho(T: float) -> float:
        E = expm(np.block([[A, b], [np.zeros((1, 3))]]) * T)
        return float(np.abs(np.linalg.eigvals(E[:2, :2] + E[:2, 2:] @ k)).max())

    print(f"largest stable sample time {limit:.4g} s: rho {rho(0.99 * limit):.4f} below, {rho(1.01 * limit):.4f} above")
    assert rho(0.99 * limit) < 1.0 < rho(1.01 * limit)


def test_sweep_runs_every_point_and_draws_the_overlay(folder):
    r = _coopctl(folder, "sweep", "two_tank.toml", "--out", "sweep", "--jobs", "1")
    assert r.returncode == 0, r.stderr
    print(r.stdout.strip())
    assert "3 points (3 computed, 0 reused, 0 failed), table.csv, figure.png" in r.stdout
    assert (folder / "sweep" / "figure.png").stat().st_size > 10_000
    rows = np.genfromtxt(folder / "sweep" / "table.csv", delimiter=",", names=True, dtype=None, encoding="utf-8")
    for row in rows:
        m = _judged(folder / "sweep" / row["folder"])
        assert min(float(m[k].min()) for k in ("h1_max", "h1_min", "h2_max", "h2_min", "q_max", "q_min")) >= 0.0
        # each point settles at its desired level, or the steady set's top when that is above it
        assert abs(m["h2"][-1] - min(row["referenceh2"], H2_MAX - 0.005 - 1e-4)) < 2e-3


def test_export_compiles_strictly_and_decides_as_the_library(folder):
    """``coopctl export`` of the two-tank plant's bisection RG: the folder compiles with the strict flags without
    a diagnostic, its applied references are the library's bit for bit (every update's rollouts and status
    too), and the replay example reads the run's trajectory.csv by the plant's own columns."""
    from coopctl.config import load_experiment
    from coopctl.export import STRICT_CFLAGS, ExportedGovernor, compile_export
    from coopctl.simulation import build_context, simulate

    r = _coopctl(folder, "export", "two_tank.toml", "--out", "export")
    assert r.returncode == 0, r.stderr
    print(r.stdout.strip())
    assert "worst case per update 23 rollouts x 200 steps x 1 step evaluations = 4600" in r.stdout
    header = (folder / "export" / "coopgov.h").read_text()
    for line in ("#define COOPGOV_NS 2 ", "#define COOPGOV_NREF 1 ", "#define COOPGOV_NG 6 ",
                 "#define COOPGOV_SUBSTEPS 0"):
        assert line in header
    built = compile_export(folder / "export")
    assert built.diagnostics == "" and "-Werror" in STRICT_CFLAGS
    exp = load_experiment(folder / "two_tank.toml")
    py = simulate(exp)
    c = simulate(exp, governor=ExportedGovernor(built.library, build_context(exp)))
    assert len(py.updates) == len(c.updates) == 149
    assert np.array_equal(py.applied, c.applied)
    assert [u[2:] for u in py.updates] == [u[2:] for u in c.updates]
    # the exported governor's run keeps every limit as the library's does (judged from its own trajectory)
    assert float(np.min(c.margins)) >= 0.0
    run = folder / "run" / "trajectory.csv"
    if not run.exists():
        assert _coopctl(folder, "run", "two_tank.toml", "--out", "run").returncode == 0
    out = subprocess.run([str(built.library.parent / "coopgov_replay"), str(run)], capture_output=True, text=True,
                         check=True)
    rows = out.stdout.strip().splitlines()
    assert rows[0] == "t,h2_applied,status,rollouts,recorded_h2_applied" and len(rows) == 1 + 149
    assert "149 updates" in out.stderr


@pytest.fixture(scope="module")
def plants(tmp_path_factory):
    """The plant file under a module name of this process's own, with wrong plants beside it, on a plugin path."""
    tmp = tmp_path_factory.mktemp("two_tank_variants")
    name = f"two_tank_variants_{os.getpid()}"
    wrong = '''

class NoMargins(TwoTank):
    name = "no_margins"
    constraint_names = ()


class WrongSize(TwoTank):
    name = "wrong_size"

    @classmethod
    def margins(cls):
        s, v, pm, pc, pk = (ca.SX.sym(n, k) for n, k in (("s", 2), ("v", 1), ("pm", 5), ("pc", 4), ("pk", 6)))
        return ca.Function("g", [s, v, pm, pc, pk], [pk[:5] - s[0]])


class OffMap(TwoTank):
    name = "off_map"

    @staticmethod
    def equilibrium(v, p, c):
        return np.array([v[0], v[0]])  # tank 1's level taken equal to tank 2's: its outflow is then too large
'''
    (tmp / f"{name}.py").write_text((BYO / "two_tank.py").read_text() + wrong)
    return tmp, name


def _kind(plants, cls: str) -> dict:
    tmp, name = plants
    return {"plant": {"kind": f"{name}:{cls}", "plugin_path": [str(tmp)]},
            "governor": {"kind": "bisection", "terminal_condition": False, "horizon": 10.0, "prediction_step": 0.05},
            "simulation": {"duration": 5.0, "step": 0.02, "output_step": 0.02}}


def test_the_steady_state_map_is_exact_and_the_admissible_interval_is_the_closed_forms(plants):
    plant = resolve_kind(_kind(plants, "TwoTank")["plant"]["kind"], _kind(plants, "TwoTank")["plant"]["plugin_path"])
    f = plant.closed_loop()
    # under a controller model whose drain is wider than the plant's: the level settles off the reference
    est = plant.Params(outlet2=0.0018)
    for h in (0.1, 0.5, 1.3):
        s = plant.steady_state(np.array([h]), plant.Params(), plant.Controller(), est)
        assert s[1] > h + 1e-3  # more feed-forward than the drain takes: above the reference
        pc = plant.Controller().vector(est)
        assert np.abs(np.asarray(f(s, [h], plant.Params().vector(), pc))).max() < 1e-14
    cset = plant.constraint_set(plant.Constraints(), plant.Params()).tightened(1e-4)
    iv = plant.steady_references(np.array([plant.Params().vector()]), np.array([cset.vector()]),
                                 plant.Controller(), plant.Params())[0]
    # matched feed-forward: h2 = v at rest, h1 = v (O2/O1)^2, q = C2 sqrt(v)
    lo = max(H2_MIN + 1e-4, (H1_MIN + 1e-4) / (O2 / O1) ** 2)
    hi = min(H2_MAX - 1e-4, (H1_MAX - 1e-4) / (O2 / O1) ** 2, ((Q_MAX - 1e-4) / C2) ** 2)
    print(f"admissible h2 at rest: [{iv[0]:.9f}, {iv[1]:.9f}] m, closed form [{lo:.9f}, {hi:.9f}] m")
    assert abs(iv[0] - lo) < 1e-9 and abs(iv[1] - hi) < 1e-9


@pytest.mark.parametrize("cls, text", [
    ("NoMargins", "plant.kind = 'no_margins': constraint_names is empty; allowed at least one named margin"),
    ("WrongSize", "plant.kind = 'wrong_size': margins() returns 5 margins; allowed one per constraint_names entry (6)"),
    ("OffMap", "plant.kind = 'off_map': steady_state() disagrees with closed_loop() at the default reference v = "
               "[1.0]: the residual |f(steady_state(v), v)| is 0.221 m/s in state 'h1'"),
])
def test_a_wrong_plant_is_refused_in_one_line(plants, cls, text):
    with pytest.raises(ConfigError) as err:
        parse_experiment(_kind(plants, cls))
    print(err.value)
    assert text in str(err.value) and "\n" not in str(err.value)


def test_a_plant_module_in_the_current_folder_only_says_to_add_it(tmp_path, monkeypatch):
    name = f"cwd_two_tank_{os.getpid()}"
    (tmp_path / f"{name}.py").write_text((BYO / "two_tank.py").read_text())
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError) as err:
        parse_experiment({"plant": {"kind": f"{name}:TwoTank"}})
    print(err.value)
    assert str(err.value).startswith(f"plant.kind = '{name}:TwoTank': module '{name}' is in the current folder (")
    assert 'add plant.plugin_path = ["."] to the experiment file' in str(err.value) and "\n" not in str(err.value)
    assert name not in sys.modules
    # and with it the plant runs
    exp = parse_experiment({"plant": {"kind": f"{name}:TwoTank", "plugin_path": ["."]},
                            "governor": {"terminal_condition": False}})
    assert exp.plant.definition.name == "two_tank"
