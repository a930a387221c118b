"""``coopctl export``: the C library compiles strictly, allocates nothing, matches the library's governor bit for bit.

The export runs the library's own C (``coopctl/native``'s shared files, copied into ``coopgov_model.c``): the
rollout with the terminal condition and its early termination, and the bisection search with its orders; the
tests compare its decisions with the library's for every value of the options (``warm_start``,
``terminal_condition``, ``early_termination``)."""

import ctypes
import math
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from coopctl import export, native
from coopctl.cli import main
from coopctl.config import load_experiment
from coopctl.export import (
    EXPORT_FUNCTIONS,
    LIBRARY_SOURCES,
    STRICT_CFLAGS,
    TABLE_FIELDS,
    ExportedGovernor,
    _Table,
    casadi_step_body,
    compile_export,
    export_experiment,
    model_source,
    table_values,
)
from coopctl.results import write_run
from coopctl.simulation import build_context, simulate

CC = shutil.which("cc") or shutil.which("gcc")
pytestmark = pytest.mark.skipif(CC is None, reason="needs a C compiler")

FORBIDDEN = {"malloc", "calloc", "realloc", "free", "printf", "puts", "fprintf", "fopen"}

FINITE = "governor.terminal_condition=false"
"""The finite-horizon verdict (the default is the terminal condition): exported alike."""
OPTIONS = {"default": (), "plain": ("governor.bisection.warm_start=false",), "finite": (FINITE,),
           "finite-plain": (FINITE, "governor.bisection.warm_start=false"),
           "run_on": ("governor.early_termination=false",),
           "run_on-plain": ("governor.early_termination=false", "governor.bisection.warm_start=false")}
"""Every value of the options the export takes (bisection; the ERG has no search option)."""

# the paper's RG case and the governor suite's scenarios (tests/test_governors.py), both thrust laws,
# plus a mismatched prediction model (hold branch) and a mismatched controller model
SCENARIOS = {
    "rg": (),
    "alpha_pi_4": ("reference.alpha=0.7853981633974483", "simulation.duration=60.0"),
    "x_5": ("reference.x=5.0", "simulation.duration=60.0"),
    "x_-3": ("reference.x=-3.0", "reference.alpha=1.0", "simulation.duration=60.0"),
    "unreachable_2.6": ("reference.alpha=2.6",),
    "unreachable_0.3": ("reference.alpha=0.3",),
}
ERG = ("governor.kind='erg'", "governor.erg.dsm='trajectory'")
CASES = [pytest.param(law, sets, id=f"{law}-{name}") for law in ("feedforward", "nominal")
         for name, sets in SCENARIOS.items()]
CASES += [pytest.param("feedforward", ("governor.prediction_model.T_max=0.95",), id="feedforward-mismatch_hold"),
          pytest.param("feedforward", ("controller_model.m_a=0.12", "simulation.duration=20.0"),
                       id="feedforward-controller_model")]
CASES += [pytest.param(law, (*ERG, *sets), id=f"erg-{law}-{name}") for law in ("feedforward", "nominal")
          for name, sets in SCENARIOS.items()]
CASES += [pytest.param("feedforward", (*ERG, "governor.erg.kappa=50.0"), id="erg-feedforward-rejections"),
          pytest.param("feedforward", (*ERG, "governor.prediction_model.T_max=0.95"), id="erg-feedforward-mismatch")]
X_BOUNDS = ("constraints.x_bounds=true", "constraints.x_max=1.0", "reference.x=5.0")
CASES += [pytest.param("feedforward", X_BOUNDS, id="feedforward-x_bounds"),
          pytest.param("feedforward", (*ERG, *X_BOUNDS), id="erg-feedforward-x_bounds")]


@pytest.fixture(scope="module")
def base(tmp_path_factory, paper_dir):
    """The paper's RG case exported and compiled with the strict flags."""
    folder = tmp_path_factory.mktemp("export_rg")
    exp = load_experiment(paper_dir / "rg.toml")
    res = export_experiment(exp, folder, "rg.toml")
    return res, compile_export(folder)


def _library_for(exp, base, tmp_path):
    """Export ``exp``; compile its own table, reusing the base build's objects for the shared sources."""
    res, built = base
    folder = tmp_path / "export"
    export_experiment(exp, folder)
    for name in ("coopgov.c", "coopgov_model.c"):  # the same for every experiment: reuse their objects
        assert (folder / name).read_text() == (res.out / name).read_text()
    table = tmp_path / "coopgov_table.o"
    subprocess.run([CC, *STRICT_CFLAGS, "-fPIC", "-c", str(folder / "coopgov_table.c"), "-o", str(table)],
                   check=True, capture_output=True)
    lib = tmp_path / "libcoopgov.so"
    objs = [o for o in built.objects if o.stem != "coopgov_table"]
    subprocess.run([CC, "-shared", "-o", str(lib), *map(str, objs), str(table), "-lm"], check=True)
    return lib


def test_compiles_strictly_without_warnings(base):
    res, built = base
    assert built.diagnostics == ""  # -Werror: any warning would have failed the build anyway
    for path in res.files:
        text = path.read_text()
        assert "#pragma" not in text and "-Wno-" not in text, path.name
    assert {p.name for p in res.files} >= {*LIBRARY_SOURCES, "coopgov.h", "main.c", "README.md", "Makefile"}
    assert "NOT COMPILED" in (res.out / "simulink" / "sfun_coopgov.c").read_text()


def test_objects_allocate_nothing_and_prefix_every_symbol(base):
    _, built = base
    undefined, defined = set(), set()
    for obj in built.objects:
        out = subprocess.run(["nm", "-u", str(obj)], capture_output=True, text=True, check=True).stdout
        undefined |= {line.split()[-1] for line in out.splitlines() if line.strip()}
        out = subprocess.run(["nm", "-g", "--defined-only", str(obj)], capture_output=True, text=True,
                             check=True).stdout
        defined |= {line.split()[-1] for line in out.splitlines() if line.strip()}
    assert not undefined & FORBIDDEN, undefined & FORBIDDEN
    assert undefined - {"_GLOBAL_OFFSET_TABLE_"} <= {"atan", "cos", "sin", "sincos", "exp", "fmax", "fmin", "fabs",
                                                      "sqrt", "frexp", "ldexp", "memcpy", "memset", "memcmp",
                                                      "coopgov_model_step", "coopgov_params", "coopgov_native_rollout",
                                                      "coopgov_native_bisection", "coopgov_native_at_rest",
                                                      "coopgov_native_trajectory"}
    assert defined and all(s.startswith("coopgov_") for s in defined), defined
    # no mutable static state: the certificates' cache lives in the caller's struct, CasADi's work arrays
    # on the stack: no writable data in the objects
    for obj in built.objects:
        out = subprocess.run(["nm", str(obj)], capture_output=True, text=True, check=True).stdout
        assert not re.search(r" [bBdD] ", out), out


def test_step_is_the_backends_step():
    """The generated step body is CasADi's text for the same function the Python backend compiles."""
    assert casadi_step_body(model_source()[0]).replace("  (void)iw; (void)w; (void)mem;\n", "") == \
        casadi_step_body(native.generated_source())


def test_runs_the_librarys_source():
    """One source per algorithm: the export's model holds the library's shared files verbatim (the rollout,
    the certificate and terminal condition, the bisection search), and every CasADi body it calls is the
    library's text; coopgov.c has no search or rollout loop of its own."""
    model = model_source()[0]
    library = native.generated_source()
    assert native.driver_source(native.SHARED_FILES) in model
    assert all(native.driver_source((name,)) in library for name in native.SHARED_FILES)
    bodies = re.findall(r"static int casadi_f\d+\(.*?\n}\n", model, flags=re.S)
    assert len(bodies) == len(EXPORT_FUNCTIONS)
    for body in bodies:
        body = body.replace("  (void)iw; (void)w; (void)mem;\n", "")
        assert re.sub(r"casadi_f\d+", "F", body.split("\n", 1)[1]) in re.sub(r"casadi_f\d+", "F", library)
    gov = (Path(export.__file__).parent / "c_export" / "coopgov.c").read_text()
    assert "while (hi - lo" not in gov and "coopgov_model_step" not in gov and "hypot" not in gov
    for name in native.SHARED_FILES:
        assert "__thread" not in (Path(native.__file__).parent / name).read_text(), name
    # one copy of each algorithm in the package: tests/test_one_implementation.py


def _same_decisions(exp, lib, tmp_path=None):
    """The export's run and the library's: every applied reference, rollout count, status and event equal."""
    py = simulate(exp)
    c = simulate(exp, governor=ExportedGovernor(lib, build_context(exp)))
    assert len(py.updates) == len(c.updates) > 0
    # every update's applied reference, compared exactly (the fine grid holds v over each period)
    assert np.array_equal(py.applied, c.applied)
    assert [u[2:] for u in py.updates] == [u[2:] for u in c.updates]  # rollouts, status, events
    return c


def _max_rollouts(folder):
    return int(re.search(r"#define COOPGOV_MAX_ROLLOUTS (\d+)", (folder / "coopgov.h").read_text())[1])


@pytest.mark.parametrize("law,sets", CASES)
def test_bit_identical_applied_references(paper_dir, base, tmp_path, law, sets):
    """The default options (the terminal condition, the warm-started search) on every case."""
    exp = load_experiment(paper_dir / "rg.toml", [f"controller.thrust_law={law!r}", *sets])
    c = _same_decisions(exp, _library_for(exp, base, tmp_path))
    assert max(u[2] for u in c.updates) <= _max_rollouts(tmp_path / "export")


@pytest.mark.parametrize("sets", [(), ("governor.kind='erg'", "governor.erg.dsm='trajectory'"),
                                  ("governor.horizon=40.0",)],
                         ids=["bisection", "erg", "bisection-horizon40"])
def test_bit_identical_on_the_lightly_damped_rod(base, tmp_path, sets):
    """Issue 30: case A of issue 28 (experiments/sound/case_a.toml: I_b = 30, the exact model; cases B-D
    are robust, which the export refuses), its first 80 s: the export holds where the library holds and
    moves where it moves, decision for decision (the modal certificate, ``modal.c``, compiled in both)."""
    exp = load_experiment(Path(__file__).resolve().parent.parent / "experiments" / "sound" / "case_a.toml",
                          [*sets, "simulation.duration=80.0"])
    _same_decisions(exp, _library_for(exp, base, tmp_path))


@pytest.mark.parametrize("options", list(OPTIONS), ids=list(OPTIONS))
@pytest.mark.parametrize("case", ["rg", "unreachable_2.6", "mismatch_hold", "erg"])
def test_bit_identical_for_every_option(paper_dir, base, tmp_path, options, case):
    """warm_start true and false, the terminal condition on and off, early termination on and off."""
    sets = {"rg": (), "unreachable_2.6": SCENARIOS["unreachable_2.6"],
            "mismatch_hold": ("governor.prediction_model.T_max=0.95",), "erg": ERG}[case]
    if case == "erg" and "warm_start" in " ".join(OPTIONS[options]):
        pytest.skip("the ERG has no search option")
    exp = load_experiment(paper_dir / "rg.toml", [*sets, *OPTIONS[options]])
    c = _same_decisions(exp, _library_for(exp, base, tmp_path))
    assert max(u[2] for u in c.updates) <= _max_rollouts(tmp_path / "export")


@pytest.mark.parametrize("sets", [(), (FINITE,), ("governor.early_termination=false",)],
                         ids=["terminal", "finite", "run_on"])
def test_prediction_margins_bit_identical(paper_dir, base, tmp_path, sets):
    """The rollout itself: running margin minima, steps and verdicts equal to the library's, bit for bit.

    Applied references only move when a verdict flips; the margins show every last bit of the
    arithmetic (a -ffast-math or FMA-contracted build fails here while its references may still agree).
    With the terminal condition the rollout stops at entry into the certified set, as the library's.
    """
    exp = load_experiment(paper_dir / "rg.toml", list(sets))
    ctx = build_context(exp)
    traj = simulate(exp)
    lib = ctypes.CDLL(str(_library_for(exp, base, tmp_path)))
    dp = ctypes.POINTER(ctypes.c_double)
    lib.coopgov_state_size.restype = ctypes.c_size_t
    lib.coopgov_init.argtypes = [ctypes.c_void_p, ctypes.c_void_p, dp, dp]
    lib.coopgov_admissible.argtypes = [ctypes.c_void_p, dp, dp, dp, ctypes.POINTER(ctypes.c_long)]
    st = ctypes.create_string_buffer(int(lib.coopgov_state_size()))
    s0, v0 = np.ascontiguousarray(exp.initial.vector()), np.empty(2)
    assert lib.coopgov_init(st, None, s0.ctypes.data_as(dp), v0.ctypes.data_as(dp)) == 0
    checked = 0
    for k in range(0, len(traj.t), 40):
        s = np.ascontiguousarray(traj.states[k])
        for v in (traj.applied[k], exp.reference.vector(), np.array([0.4, 2.2])):
            v = np.ascontiguousarray(v, dtype=float)
            ref = ctx.rollout.run(s, v, ctx.horizon_steps, stop_on_violation=True, certify=ctx.terminal,
                                  run_on=ctx.terminal and not ctx.early_termination)
            g, n = np.empty(8), ctypes.c_long()
            ok = lib.coopgov_admissible(st, s.ctypes.data_as(dp), v.ctypes.data_as(dp), g.ctypes.data_as(dp),
                                        ctypes.byref(n))
            assert np.array_equal(g, ref.min_margins) and n.value == ref.steps and bool(ok) == ref.admissible
            checked += 1
    assert checked > 400


def test_runtime_table(paper_dir, base):
    """coopgov_init with a table built at run time (the library's code is the same for every experiment)."""
    exp = load_experiment(paper_dir / "rg.toml", ["controller.thrust_law='nominal'"])
    gov = ExportedGovernor(base[1].library, build_context(exp), table=table_values(exp))
    assert np.array_equal(simulate(exp).applied, simulate(exp, governor=gov).applied)


@pytest.mark.parametrize("sets", [(), ERG], ids=["bisection", "erg"])
def test_compiled_table_is_the_python_context(paper_dir, base, tmp_path, sets):
    """Every value of the compiled coopgov_params equals the Python governor's, bit for bit."""
    exp = load_experiment(paper_dir / "rg.toml", list(sets))
    lib = ctypes.CDLL(str(_library_for(exp, base, tmp_path)))
    table = _Table.in_dll(lib, "coopgov_params")
    values = table_values(exp)
    for name, typ, _ in TABLE_FIELDS:
        got = list(getattr(table, name)) if isinstance(typ, int) else getattr(table, name)
        want = [float(x) for x in values[name]] if isinstance(typ, int) else values[name]
        assert got == want, name
    lib.coopgov_state_size.restype = ctypes.c_size_t
    assert lib.coopgov_state_size() > 0


def test_hypot_is_pythons(base):
    """The ERG's norms: the C port equals math.hypot (the C library's hypot does not, in the last bit)."""
    lib = ctypes.CDLL(str(base[1].library))
    lib.coopgov_py_hypot.argtypes = [ctypes.c_double, ctypes.c_double]
    lib.coopgov_py_hypot.restype = ctypes.c_double
    rng = np.random.default_rng(7)
    n = 100_000
    a = rng.uniform(-20, 20, n) * 10.0 ** rng.uniform(-8, 0, n)
    b = rng.uniform(-3.2, 3.2, n) * 10.0 ** rng.uniform(-8, 0, n)
    pairs = [*zip(a.tolist(), b.tolist(), strict=True), (0.0, 0.0), (3.0, 4.0), (-0.0, 1e-310), (5e-324, 5e-324)]
    assert all(lib.coopgov_py_hypot(x, y) == math.hypot(x, y) for x, y in pairs)


def test_bad_input_holds_and_reports(paper_dir, base):
    exp = load_experiment(paper_dir / "rg.toml")
    gov = ExportedGovernor(base[1].library, build_context(exp))
    s0 = exp.initial.vector()
    v0 = gov.reset(0.0, s0, exp.reference.vector())
    s = s0.copy()
    s[2] = math.nan
    v, info = gov.update(0.2, s, exp.reference.vector())
    assert info.status == "bad_input" and info.rollouts == 0 and np.array_equal(v, v0)


def test_replay_example(paper_dir, base, tmp_path):
    exp = load_experiment(paper_dir / "rg.toml")
    write_run(simulate(exp), tmp_path, figure=False)
    out = subprocess.run([str(base[1].library.parent / "coopgov_replay"), str(tmp_path / "trajectory.csv")],
                         capture_output=True, text=True, check=True)
    rows = out.stdout.strip().splitlines()
    assert rows[0].startswith("t,x_applied") and len(rows) == 1 + 149
    assert "149 updates" in out.stderr


@pytest.mark.parametrize("sets,match", [
    (["governor.kind='mpc'"], "governor.kind = 'mpc' cannot be exported"),
    (["governor.kind='erg'", "governor.erg.dsm='lyapunov'"], "governor.erg.dsm = 'lyapunov' cannot be exported"),
    (["governor.kind='none'"], "cannot be exported"),
    (["uncertainty.model.T_max=[0.8, 0.9]"], r"\[uncertainty\]"),
])
def test_refuses_what_it_cannot_export(paper_dir, tmp_path, capsys, sets, match):
    argv = ["export", str(paper_dir / "rg.toml"), "--out", str(tmp_path / "out")]
    for s in sets:
        argv += ["--set", s]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and re.search(match, err), err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("case,sets,bound", [
    ("rg", (), "28 rollouts x 1500 steps x 17 step evaluations = 714000"),
    ("rg", ("governor.bisection.warm_start=false",), "19 rollouts x 1500 steps x 17 step evaluations = 484500"),
    ("erg_trajectory", (), "1 rollouts x 1500 steps x 17 step evaluations = 25500")])
def test_cli_export(paper_dir, tmp_path, capsys, case, sets, bound):
    argv = ["export", str(paper_dir / f"{case}.toml"), "--out", str(tmp_path / "out")]
    for s in sets:
        argv += ["--set", s]
    assert main(argv) == 0
    assert f"worst case per update {bound}" in capsys.readouterr().out
    header = (tmp_path / "out" / "coopgov.h").read_text()
    assert f"#define COOPGOV_MAX_STEP_EVALS {bound.split()[-1]}L" in header
