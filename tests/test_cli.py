"""The command line under bad input: one line, exit code 2, nothing written, nothing exhausted.

Most cases call :func:`coopctl.cli.main` in-process with captured output (a table below); a few
run real subprocesses, to see the process's exit code, its stderr as a user sees it and its peak
memory (``resource.getrusage(RUSAGE_CHILDREN)`` of a wrapper whose only child is coopctl).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from coopctl.cli import main, sweep_size
from coopctl.config import dump_experiment, parse_experiment
from coopctl.outdir import MARKER

REPO = Path(__file__).resolve().parent.parent

SWEEP_4X1000 = """
[sweep.grid]
"model.T_max" = { linspace = [0.6, 1.5, 1000] }
"reference.alpha" = { linspace = [0.5, 2.5, 1000] }
"reference.x" = { linspace = [0.0, 1.0, 1000] }
"initial.alpha" = { linspace = [1.0, 2.0, 1000] }
"""


def snapshot(root: Path) -> dict[str, tuple]:
    """Every entry under ``root``: kind, size and modification time (a changed or new file shows)."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = Path(dirpath, name)
            st = p.lstat()
            out[str(p.relative_to(root))] = (p.is_dir(), st.st_size if not p.is_dir() else 0, st.st_mtime_ns)
    return out


def call(argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as exc:  # argparse exits
        return int(exc.code)


def fake_run_folder(path: Path, rows: str | None = None) -> Path:
    """A folder as 'coopctl run' writes it, without simulating (config, a short trajectory, marker)."""
    path.mkdir(parents=True, exist_ok=True)
    (path / "config.toml").write_text(dump_experiment(parse_experiment({})))
    header = "t,x,x_dot,alpha,alpha_dot,beta,beta_dot,x_applied,alpha_applied,u1,u2,u3,alpha_integral"
    if rows is None:
        rows = "\n".join(f"{0.5 * i},0,0,1.5,0,1.5,0,0.5,2.3,1,0,0,0" for i in range(3))
    (path / "trajectory.csv").write_text(header + "\n" + rows + "\n")
    (path / "metrics.json").write_text("{}\n")
    files = ["config.toml", "metrics.json", "trajectory.csv"]
    (path / MARKER).write_text(json.dumps({"written_by": "coopctl", "command": "run", "created_folder": True,
                                           "files": files}))
    return path


@pytest.fixture
def work(tmp_path, paper_dir):
    """A working folder: the paper's RG file, a sweep file, bad files, an earlier run's folder."""
    shutil.copy(paper_dir / "rg.toml", tmp_path / "rg.toml")
    rg = (paper_dir / "rg.toml").read_text()
    (tmp_path / "sweep4x1000.toml").write_text(SWEEP_4X1000)
    (tmp_path / "sweep6000.toml").write_text('[sweep.grid]\n"model.T_max" = { linspace = [0.6, 1.5, 6000] }\n')
    (tmp_path / "sweep_neg.toml").write_text('[sweep.grid]\n"model.T_max" = { linspace = [0.6, 1.5, -3] }\n')
    (tmp_path / "sweep_zero.toml").write_text('[sweep.grid]\n"model.T_max" = { linspace = [0.6, 1.5, 0] }\n')
    (tmp_path / "sweep_small.toml").write_text('[sweep.grid]\n"model.T_max" = [0.8, 0.9]\n')
    (tmp_path / "latin1.toml").write_bytes('title = "r\xe9gulateur"\n'.encode("latin-1"))
    (tmp_path / "binary.toml").write_bytes(bytes(range(256)))
    (tmp_path / "syntax.toml").write_text("[model\nT_max = 1\n")
    (tmp_path / "deep.toml").write_text("v = " + "[" * 5000 + "]" * 5000 + "\n")
    with open(tmp_path / "huge.toml", "wb") as fh:
        fh.truncate(2 << 20)  # 2 MiB (sparse: refused by its size, never read)
    (tmp_path / "unknown_section.toml").write_text("[modell]\nT_max = 1\n")
    (tmp_path / "kind_colon.toml").write_text(rg.replace('kind = "bisection"', 'kind = ":"'))
    (tmp_path / "kind_abstract.toml").write_text(rg.replace('kind = "bisection"', 'kind = "governors.base:Governor"'))
    (tmp_path / "adir.toml").mkdir()
    os.mkfifo(tmp_path / "fifo.toml")
    (tmp_path / "afile").write_text("not a folder\n")
    (tmp_path / "with_dir" / "metrics.json").mkdir(parents=True)
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "notes.txt").write_text("mine\n")
    os.symlink(tmp_path / "foreign", tmp_path / "link")
    fake_run_folder(tmp_path / "prev")
    fake_run_folder(tmp_path / "truncated", "0,0,0,1.5,0,1.5,0,0.5,2.3,1,0,0,0\n0.5,0,0,1.5,0,1.")
    fake_run_folder(tmp_path / "headeronly", "")
    fake_run_folder(tmp_path / "nonnumeric", "0,0,0,abc,0,1.5,0,0.5,2.3,1,0,0,0")
    fake_run_folder(tmp_path / "nocolumn", "0,0,0,1.5,0,1.5,0,0.5,2.3,1,0,0,0")
    (tmp_path / "nocolumn" / "trajectory.csv").write_text("t,x\n0,0\n")
    fake_run_folder(tmp_path / "empty_csv")
    (tmp_path / "empty_csv" / "trajectory.csv").write_text("")
    fake_run_folder(tmp_path / "backwards", "1,0,0,1.5,0,1.5,0,0.5,2.3,1,0,0,0\n0,0,0,1.5,0,1.5,0,0.5,2.3,1,0,0,0")
    fake_run_folder(tmp_path / "long", "0,0,0,1.5,0,1.5,0,0.5,2.3,1,0,0,0\n1000,0,0,1.5,0,1.5,0,0.5,2.3,1,0,0,0")
    (tmp_path / "noconfig").mkdir()
    (tmp_path / "noconfig" / "trajectory.csv").write_text("t,x\n0,0\n")
    return tmp_path


RUN = ["run", "{w}/rg.toml", "--out", "{out}"]


def run_set(*sets: str) -> list[str]:
    out = list(RUN)
    for s in sets:
        out += ["--set", s]
    return out


# (id, argv, env, a text the one line must contain); {w} is the working folder, {out} the output
# folder (an earlier run's folder, or a new one: each case runs with both)
CASES = [
    # --- the issue's inputs that took the machine ---
    ("duration_1e9", run_set("simulation.duration=1e9"), None, "simulation.max_steps"),
    ("step_1e-9", run_set("simulation.step=1e-9"), None, "simulation.step"),
    ("sweep_4x1000", ["sweep", "{w}/sweep4x1000.toml", "--out", "{out}"], None, "sweep"),
    # --- the issue's tracebacks ---
    ("out_is_file", ["run", "{w}/rg.toml", "--out", "{w}/afile"], None, "--out"),
    ("out_holds_dir_metrics_json", ["run", "{w}/rg.toml", "--out", "{w}/with_dir"], None, "--out"),
    ("out_read_only_place", ["run", "{w}/rg.toml", "--out", "/proc/coopctl-test-out"], None, "--out"),
    ("experiment_is_dir", ["run", "{w}/adir.toml", "--out", "{out}"], None, "directory"),
    ("experiment_not_utf8", ["run", "{w}/latin1.toml", "--out", "{out}"], None, "UTF-8"),
    ("kind_colon", ["run", "{w}/kind_colon.toml", "--out", "{out}"], None, "governor.kind"),
    ("kind_abstract", ["run", "{w}/kind_abstract.toml", "--out", "{out}"], None, "abstract"),
    ("sweep_jobs_-3", ["sweep", "{w}/sweep_small.toml", "--out", "{out}", "--jobs", "-3"], None, "--jobs"),
    ("sweep_jobs_0", ["sweep", "{w}/sweep_small.toml", "--out", "{out}", "--jobs", "0"], None, "--jobs"),
    ("animate_fps_0", ["animate", "{w}/prev", "--fps", "0"], None, "--fps"),
    ("animate_fps_-5", ["animate", "{w}/prev", "--fps", "-5"], None, "--fps"),
    ("animate_speed_0", ["animate", "{w}/prev", "--speed", "0"], None, "--speed"),
    ("animate_speed_-2", ["animate", "{w}/prev", "--speed", "-2"], None, "--speed"),
    ("animate_truncated_csv", ["animate", "{w}/truncated"], None, "line 3"),
    # --- the issue's wrong messages (that are errors) ---
    ("T_max_25", run_set("model.T_max=25"), None, "model.T_max = 25 N is not below model.F_max = 20 N"),
    ("at_equilibrium_alpha_2.9", run_set("initial.at_equilibrium=true", "initial.alpha=2.9"), None,
     "initial.alpha"),
    ("m_a_1e300", run_set("model.m_a=1e300"), None, "model.m_a"),
    ("T_max_1e-300", run_set("model.T_max=1e-300"), None, "model.T_max = 1e-300"),
    ("analyze_unreachable", ["analyze", "{w}/rg.toml", "--out", "{out}", "--set", "reference.alpha=2.6"], None,
     "reference.alpha"),
    ("backend_bogus", RUN, {"COOPCTL_BACKEND": "bogus"}, "COOPCTL_BACKEND"),
    ("kind_this_x", run_set('governor.kind="this:x"'), None, "governor.kind"),
    # --- more: limits ---
    ("duration_1e5_memory", run_set("simulation.duration=1e5"), None, "simulation.max_memory_gib"),
    ("max_steps_small", run_set("simulation.max_steps=100"), None, "simulation.max_steps"),
    ("max_steps_zero", run_set("simulation.max_steps=0"), None, "simulation.max_steps"),
    ("max_steps_float", run_set("simulation.max_steps=2e7"), None, "simulation.max_steps"),
    ("max_memory_tiny", run_set("simulation.max_memory_gib=1e-9"), None, "simulation.max_memory_gib"),
    ("duration_nan", run_set("simulation.duration=nan"), None, "simulation.duration"),
    ("duration_inf", run_set("simulation.duration=inf"), None, "simulation.duration"),
    ("duration_negative", run_set("simulation.duration=-1"), None, "simulation.duration"),
    ("step_too_large", run_set("simulation.step=0.03"), None, "simulation.step"),
    ("output_step_not_multiple", run_set("simulation.output_step=0.007"), None, "simulation.output_step"),
    ("governor_horizon_1e9", run_set("governor.horizon=1e9"), None, "governor.horizon"),
    ("prediction_step_1e-9", run_set("governor.prediction_step=1e-9"), None, "governor.prediction_step"),
    ("sample_time_1e-9", run_set("disturbances.controller_sample_time=1e-9"), None,
     "disturbances.controller_sample_time"),
    # --- more: experiment files ---
    ("experiment_missing", ["run", "{w}/nope.toml", "--out", "{out}"], None, "not found"),
    ("experiment_binary", ["run", "{w}/binary.toml", "--out", "{out}"], None, "UTF-8"),
    ("experiment_fifo", ["run", "{w}/fifo.toml", "--out", "{out}"], None, "not a regular file"),
    ("experiment_dev_null", ["run", "/dev/null", "--out", "{out}"], None, "not a regular file"),
    ("experiment_huge", ["run", "{w}/huge.toml", "--out", "{out}"], None, "bytes"),
    ("experiment_syntax", ["run", "{w}/syntax.toml", "--out", "{out}"], None, "invalid TOML"),
    ("experiment_deep", ["run", "{w}/deep.toml", "--out", "{out}"], None, "invalid TOML"),
    ("unknown_section", ["run", "{w}/unknown_section.toml", "--out", "{out}"], None, "[modell]"),
    # --- more: --set and keys ---
    ("set_no_equals", run_set("model.T_max"), None, "--set"),
    ("set_no_section", run_set("T_max=1"), None, "--set"),
    ("set_unknown_key", run_set("model.nosuch=1"), None, "model.nosuch"),
    ("set_not_a_table", run_set("model.T_max.x=1"), None, "model.T_max.x"),
    ("F_max_below", run_set("model.F_max=0.5"), None, "model.F_max"),
    ("d_G_above_L", run_set("model.d_G=2"), None, "model.d_G"),
    ("m_a_overflow", run_set("model.m_a=1e308", "model.g=100"), None, "model.m_a"),
    ("reference_alpha_4", run_set("reference.alpha=4"), None, "reference.alpha"),
    ("at_equilibrium_with_beta", run_set("initial.at_equilibrium=true", "initial.beta=1"), None, "initial.beta"),
    ("alpha_margin_too_big", run_set("constraints.alpha_margin=1.0"), None, "constraints.alpha_margin"),
    ("noise_unknown_state", run_set('disturbances.noise_states=["q"]'), None, "disturbances.noise_states"),
    ("title_number", run_set("title=5"), None, "title"),
    # --- more: governor kinds (nothing imported merely to reject it) ---
    ("kind_spaces", run_set('governor.kind="a b:C"'), None, "governor.kind"),
    ("kind_missing_module", run_set('governor.kind="no_such_module_xyz:C"'), None, "no_such_module_xyz"),
    ("kind_no_class", run_set('governor.kind="json:X"'), None, "no top-level class"),
    ("kind_builtin_module", run_set('governor.kind="sys:x"'), None, "no Python source"),
    ("kind_not_governor", run_set('governor.kind="coopctl.spec:ConfigError"'), None, "Governor"),
    ("kind_module_not_package", run_set('governor.kind="governors.base.x:Y"'), None, "not a package"),
    ("kind_unknown_name", run_set('governor.kind="nosuch"'), None, "known kinds"),
    ("kind_number", run_set("governor.kind=5"), None, "governor.kind"),
    # --- more: --out ---
    ("out_under_file", ["run", "{w}/rg.toml", "--out", "{w}/afile/sub"], None, "--out"),
    ("out_foreign_folder", ["run", "{w}/rg.toml", "--out", "{w}/foreign"], None, "--out"),
    ("out_symlink", ["run", "{w}/rg.toml", "--out", "{w}/link"], None, "symbolic link"),
    ("analyze_out_is_file", ["analyze", "{w}/rg.toml", "--out", "{w}/afile"], None, "--out"),
    ("export_out_is_file", ["export", "{w}/rg.toml", "--out", "{w}/afile"], None, "--out"),
    ("sweep_out_is_file", ["sweep", "{w}/sweep_small.toml", "--out", "{w}/afile"], None, "--out"),
    # --- more: arguments ---
    ("no_command", [], None, "command"),
    ("unknown_command", ["bogus"], None, "bogus"),
    ("run_missing_out", ["run", "{w}/rg.toml"], None, "--out"),
    ("unknown_flag", [*RUN, "--bogus"], None, "--bogus"),
    ("backend_typo", RUN, {"COOPCTL_BACKEND": "nativ"}, "COOPCTL_BACKEND"),
    # --- more: sweeps ---
    ("sweep_jobs_text", ["sweep", "{w}/sweep_small.toml", "--out", "{out}", "--jobs", "many"], None, "--jobs"),
    ("sweep_no_section", ["sweep", "{w}/rg.toml", "--out", "{out}"], None, "[sweep]"),
    ("sweep_over_max_points", ["sweep", "{w}/sweep6000.toml", "--out", "{out}"], None, "--yes"),
    ("sweep_4x1000_yes", ["sweep", "{w}/sweep4x1000.toml", "--out", "{out}", "--yes"], None, "even with --yes"),
    ("sweep_linspace_negative", ["sweep", "{w}/sweep_neg.toml", "--out", "{out}"], None, "linspace"),
    ("sweep_linspace_zero", ["sweep", "{w}/sweep_zero.toml", "--out", "{out}"], None, "linspace"),
    ("sweep_scheduler_without_dask", ["sweep", "{w}/sweep_small.toml", "--out", "{out}", "--scheduler", "x"],
     None, "--scheduler"),
    ("sweep_dask_without_scheduler", ["sweep", "{w}/sweep_small.toml", "--out", "{out}", "--executor", "dask"],
     None, "dask"),
    ("sweep_executor_bogus", ["sweep", "{w}/sweep_small.toml", "--out", "{out}", "--executor", "x"], None,
     "--executor"),
    # --- more: animate ---
    ("animate_fps_1000", ["animate", "{w}/prev", "--fps", "1000"], None, "--fps"),
    ("animate_fps_fraction", ["animate", "{w}/prev", "--fps", "2.5"], None, "--fps"),
    ("animate_speed_nan", ["animate", "{w}/prev", "--speed", "nan"], None, "--speed"),
    ("animate_speed_inf", ["animate", "{w}/prev", "--speed", "inf"], None, "--speed"),
    ("animate_too_many_frames", ["animate", "{w}/long", "--fps", "100", "--speed", "0.001"], None, "frames"),
    ("animate_missing_folder", ["animate", "{w}/nope"], None, "trajectory.csv"),
    ("animate_header_only", ["animate", "{w}/headeronly"], None, "no rows"),
    ("animate_empty_csv", ["animate", "{w}/empty_csv"], None, "empty"),
    ("animate_non_numeric", ["animate", "{w}/nonnumeric"], None, "not numeric"),
    ("animate_missing_column", ["animate", "{w}/nocolumn"], None, "column"),
    ("animate_time_backwards", ["animate", "{w}/backwards"], None, "increasing"),
    ("animate_no_config", ["animate", "{w}/noconfig"], None, "config.toml"),
]


# each case whose --out is the generic one runs twice: into an earlier run's folder and a new one
PARAMS = [pytest.param(*c[1:], out, id=f"{c[0]}-{out}") for c in CASES
          for out in (("prev", "new") if "{out}" in c[1] else ("prev",))]


@pytest.mark.parametrize(("argv", "env", "expected", "out_name"), PARAMS)
def test_bad_input_is_one_line_exit_2_and_writes_nothing(work, capsys, monkeypatch, argv, env, expected,
                                                         out_name):
    for key, value in (env or {}).items():
        monkeypatch.setenv(key, value)
    sys.modules.pop("this", None)  # so that an import of it would show
    argv = [a.format(w=work, out=work / out_name) for a in argv]
    before = snapshot(work)
    code = call(argv)
    cap = capsys.readouterr()
    lines = cap.err.splitlines()
    assert code == 2, cap.err
    assert len(lines) == 1, cap.err
    assert lines[0].startswith("coopctl: error: ") and "Traceback" not in cap.err
    assert expected in lines[0], lines[0]
    assert "{" not in lines[0].replace("{}", "").replace("{linspace", ""), lines[0]  # no unformatted placeholder
    assert cap.out == ""  # nothing printed (e.g. no Zen of Python)
    assert "this" not in sys.modules
    assert snapshot(work) == before  # no new folder, no temporary left, the earlier run unchanged


def test_table_covers_the_issue_and_30_more():
    issue = {"duration_1e9", "step_1e-9", "sweep_4x1000", "out_is_file", "out_holds_dir_metrics_json",
             "out_read_only_place", "experiment_is_dir", "experiment_not_utf8", "kind_colon", "kind_abstract",
             "sweep_jobs_-3", "sweep_jobs_0", "animate_fps_0", "animate_fps_-5", "animate_speed_0",
             "animate_speed_-2", "animate_truncated_csv", "T_max_25", "at_equilibrium_alpha_2.9", "m_a_1e300",
             "T_max_1e-300", "analyze_unreachable", "backend_bogus", "kind_this_x"}
    ids = [c[0] for c in CASES]
    assert len(ids) == len(set(ids))
    assert issue <= set(ids)
    assert len(set(ids) - issue) >= 30


def test_read_only_folder(work, capsys):
    """An existing, empty, read-only folder (not checkable as root, who may write anywhere)."""
    ro = work / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        if os.access(ro, os.W_OK):
            pytest.skip("running as root: a read-only mode does not stop writing")
        before = snapshot(work)
        assert call(["run", str(work / "rg.toml"), "--out", str(ro)]) == 2
        err = capsys.readouterr().err.splitlines()
        assert len(err) == 1 and "--out" in err[0]
        assert snapshot(work) == before
    finally:
        ro.chmod(0o755)


def test_sweep_size_is_counted_without_building_the_grid():
    data = {"sweep": {"grid": {f"k{i}": {"linspace": [0, 1, 1000]} for i in range(4)},
                      "cases": [{"label": "a"}, {"label": "b"}]}}
    assert sweep_size(data) == 2 * 1000**4
    assert sweep_size({"sweep": {"grid": {"a": [1, 2, 3], "b": {"linspace": [0, 1, 5]}}}}) == 15
    assert sweep_size({}) == 0


# --- real subprocesses ---------------------------------------------------------------------------

WRAPPER = textwrap.dedent("""
    import json, resource, subprocess, sys, time
    t0 = time.perf_counter()
    p = subprocess.run(sys.argv[1:], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    peak_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss  # of coopctl, the only child
    print(json.dumps({"code": p.returncode, "out": p.stdout, "err": p.stderr, "wall_s": wall,
                      "peak_mb": peak_kb / 1024}))
""")


def measured(args: list[str], **kw) -> dict:
    """Run ``python -m coopctl ARGS`` in a fresh wrapper process; its exit code, output, wall time
    and peak memory (the wrapper's only child is coopctl, so RUSAGE_CHILDREN is coopctl's)."""
    proc = subprocess.run([sys.executable, "-c", WRAPPER, sys.executable, "-m", "coopctl", *args],
                          capture_output=True, text=True, cwd=REPO, timeout=120, **kw)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


@pytest.mark.parametrize("case", ["duration_1e9", "sweep_4x1000"])
def test_exhausting_inputs_are_refused_fast_and_small(work, case):
    """The issue's acceptance: refused in under 1 s with a peak memory under 500 MB.  The wall time
    is asserted loosely (10 s, a shared machine); the note reports the figures measured."""
    if case == "duration_1e9":
        args = ["run", str(work / "rg.toml"), "--out", str(work / "new"), "--set", "simulation.duration=1e9"]
    else:
        args = ["sweep", str(work / "sweep4x1000.toml"), "--out", str(work / "new")]
    before = snapshot(work)
    r = measured(args)
    print(f"{case}: refused in {r['wall_s']:.2f} s, peak {r['peak_mb']:.0f} MB")
    assert r["code"] == 2
    assert len(r["err"].splitlines()) == 1 and "Traceback" not in r["err"]
    assert r["peak_mb"] < 500
    assert r["wall_s"] < 10
    assert snapshot(work) == before


def test_subprocess_kind_this_imports_nothing(work):
    r = measured(["run", str(work / "rg.toml"), "--out", str(work / "new"), "--set", 'governor.kind="this:x"'])
    assert r["code"] == 2 and len(r["err"].splitlines()) == 1
    assert "Zen" not in r["out"] + r["err"] and r["out"] == ""


def test_subprocess_bogus_backend_and_bad_flag(work):
    env = {**os.environ, "COOPCTL_BACKEND": "bogus"}
    r = measured(["run", str(work / "rg.toml"), "--out", str(work / "new")], env=env)
    assert r["code"] == 2 and r["err"].startswith("coopctl: error: COOPCTL_BACKEND") and len(r["err"].splitlines()) == 1
    r = measured(["sweep", str(work / "sweep_small.toml"), "--out", str(work / "new"), "--jobs", "-3"])
    assert r["code"] == 2 and len(r["err"].splitlines()) == 1 and "--jobs" in r["err"]
    assert not (work / "new").exists()


# --- what a good run does with its folder -------------------------------------------------------

SHORT = ["--set", "simulation.duration=0.5", "--set", "governor.kind=none"]


def test_rerun_replaces_the_folder_and_drops_a_stale_gif(work, capsys):
    out = work / "run"
    assert call(["run", str(work / "rg.toml"), "--out", str(out), *SHORT]) == 0
    marker = json.loads((out / MARKER).read_text())
    assert marker["created_folder"] and set(marker["files"]) >= {"metrics.json", "trajectory.csv", "config.toml"}
    assert call(["animate", str(out), "--fps", "2", "--speed", "1"]) == 0
    assert "animation.gif" in json.loads((out / MARKER).read_text())["files"]
    assert call(["run", str(work / "rg.toml"), "--out", str(out), *SHORT]) == 0
    assert not (out / "animation.gif").exists()  # the new run's folder holds only the new run's files
    assert not [p for p in work.iterdir() if ".coopctl-" in p.name]  # no temporary left beside it


def test_existing_empty_folder_is_filled_and_kept(work, capsys):
    out = work / "mine"
    out.mkdir()
    inode = out.stat().st_ino
    assert call(["run", str(work / "rg.toml"), "--out", str(out), *SHORT]) == 0
    assert call(["run", str(work / "rg.toml"), "--out", str(out), *SHORT]) == 0  # a re-run is allowed
    assert out.stat().st_ino == inode  # the user's folder itself was never replaced
    assert not json.loads((out / MARKER).read_text())["created_folder"]
    (out / "notes.txt").write_text("mine")
    assert call(["run", str(work / "rg.toml"), "--out", str(out), *SHORT]) == 2  # now it holds a user's file
    assert (out / "notes.txt").read_text() == "mine"


def test_run_warns_that_it_ignores_the_sweep(work, capsys, paper_dir):
    path = work / "with_sweep.toml"
    path.write_text((paper_dir / "rg.toml").read_text() + '\n[sweep.grid]\n"model.T_max" = [0.8, 0.9]\n')
    assert call(["run", str(path), "--out", str(work / "o"), *SHORT]) == 0
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "warning" in err[0] and "[sweep]" in err[0] and "coopctl sweep" in err[0]


def test_far_reference_holds_with_one_warning(work, capsys):
    """reference.x = 1e6 with the bisection RG: no step toward it lets a 15 s prediction enter its
    certified set (the terminal condition), so the governor holds its start and says so in one
    warning line; the run is a normal exit 0.  (The finite-horizon verdict moved x to 226,576 m by
    t = 3 s, the cart then driving at its force limit.)"""
    out = work / "far"
    assert call(["run", str(work / "rg.toml"), "--out", str(out), "--set", "reference.x=1e6",
                 "--set", "simulation.duration=0.6"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("coopctl: warning:") and "held" in err[0]
    x_applied = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)[:, 7]
    assert x_applied[-1] == 0.0


def test_governor_that_never_moves_is_reported(capsys):
    """A governor that holds its start for the whole run gets one warning line naming the keys."""
    from types import MappingProxyType, SimpleNamespace

    from coopctl.cli import _warn_if_governor_held
    from governors.bisection import BisectionRG

    exp = SimpleNamespace(governor=SimpleNamespace(kind="bisection",
                                                   options=MappingProxyType({"bisection": BisectionRG.Options()})))
    applied = np.tile([0.0, 1.5708], (5, 1))
    _warn_if_governor_held(SimpleNamespace(experiment=exp, applied=applied, desired=np.array([1e6, 2.356])))
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("coopctl: warning:") and "governor.bisection.tolerance" in err[0]
    _warn_if_governor_held(SimpleNamespace(experiment=exp, applied=applied, desired=applied[0]))
    assert capsys.readouterr().err == ""  # at its reference already: nothing to say


def test_projected_reference_success_needs_its_settling_time(work):
    """alpha_d = 3.13 rad lies beyond the steady-state admissible set (pi - alpha_margin): the
    bisection RG settles on the projected target, which counts, with its settling time."""
    out = work / "proj"
    assert call(["run", str(work / "rg.toml"), "--out", str(out), "--set", "model.T_max=5",
                 "--set", "reference.alpha=3.13", "--set", "simulation.duration=20"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["reference_projected"] is True and m["target_alpha"] < 3.13
    assert m["settled_on_target"] is m["success"] is True
    assert m["settling_time"] is not None and 0 < m["settling_time"] < 20


@pytest.mark.parametrize("failure", [KeyboardInterrupt, RuntimeError])
def test_a_run_that_fails_midway_leaves_the_earlier_folder(work, monkeypatch, capsys, failure):
    """An interrupt (exit 130, one line) or a crash during the simulation: the earlier run's folder
    is as it was and no temporary folder is left beside it."""
    import coopctl.simulation

    def boom(*args, **kwargs):
        raise failure("stop")

    monkeypatch.setattr(coopctl.simulation, "simulate", boom)
    before = snapshot(work)
    argv = ["run", str(work / "rg.toml"), "--out", str(work / "prev")]
    if failure is KeyboardInterrupt:
        assert call(argv) == 130
        assert capsys.readouterr().err.splitlines() == ["coopctl: interrupted"]
    else:
        with pytest.raises(RuntimeError):
            call(argv)
    assert snapshot(work) == before


# --- issue 31: help, version, messages and the summary line ---------------------------------------------

def test_version_comes_from_the_package_metadata(capsys):
    from importlib.metadata import version

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"coopctl {version('coopctl')}"


def test_help_says_the_erg_is_exported_too():
    from coopctl.cli import build_parser

    parser = build_parser()
    assert "ERG" in parser.format_help()
    export = parser._subparsers._group_actions[0].choices["export"]
    text = " ".join(export.format_help().split())
    assert "ERG with the trajectory DSM" in text and "'erg'" in text


def test_fps_zero_names_the_documented_range(tmp_path, capsys):
    assert _exit_code(["animate", str(tmp_path), "--fps", "0"]) == 2
    err = capsys.readouterr().err
    assert "--fps: 0 is out of range; allowed 1 to 100" in err   # the README: `--fps` 1 to 100


def _exit_code(argv):
    try:
        return main(argv)
    except SystemExit as exc:
        return exc.code


@pytest.mark.parametrize(("data", "present", "absent"), [
    ({"governor": {"kindd": "mpc"}}, ["unknown key governor.kindd", "[governor.NAME] for prediction_model, bisection"],
     ["<kind>"]),
    ({"model": {"T_maxx": 1.0}}, ["unknown key model.T_maxx", "tau_max"], ["rod_torque"]),
    ({"nominal_model": {"T_maxx": 1.0}}, ["unknown key nominal_model.T_maxx"], ["rod_torque"]),
    ({"modell": {}}, ["unknown section [modell]; known sections: plant, model,", "top-level key title"],
     ["sections: title"]),
])
def test_unknown_key_messages_list_what_a_file_may_hold(data, present, absent):
    with pytest.raises(Exception) as exc:
        parse_experiment(data)
    text = str(exc.value)
    for p in present:
        assert p in text, text
    for a in absent:
        assert a not in text, text


def test_model_rod_torque_is_still_refused_with_its_own_message():
    with pytest.raises(Exception, match=r"model\.rod_torque: set the plant's rod torque with disturbances\.rod_torque"):
        parse_experiment({"model": {"rod_torque": 0.01}})


def test_summary_line_has_the_settling_time_success_and_the_fall(tmp_path, capsys, paper_dir):
    assert main(["run", str(paper_dir / "rg.toml"), "--out", str(tmp_path / "rg")]) == 0
    out = capsys.readouterr().out
    assert "settling time = 10.200 s" in out and "fell = no" in out and "success = True" in out
    assert main(["run", str(paper_dir / "no_rg.toml"), "--out", str(tmp_path / "no_rg")]) == 0
    out = capsys.readouterr().out
    # the README's "falls at t = 5.865 s" is this line's
    assert "settling time = never" in out and "fell = at t = 5.865 s" in out and "success = False" in out
    assert "falls at t = 5.865 s" in (REPO / "README.md").read_text()
    metrics = json.loads((tmp_path / "no_rg" / "metrics.json").read_text())
    assert metrics["fall_time"] == pytest.approx(5.865) and metrics["coopctl_version"]


def test_a_true_plant_outside_its_box_is_one_warning_line(tmp_path):
    """Before: Python's UserWarning with a source path and the code line (two lines)."""
    exp = tmp_path / "outside.toml"
    exp.write_text('[model]\nm_a = 0.2\n[nominal_model]\nT_max = 0.85\n[uncertainty.model]\nm_a = [0.08, 0.12]\n'
                   '[governor]\nkind = "bisection"\n[simulation]\nduration = 0.4\n')
    proc = subprocess.run([sys.executable, "-m", "coopctl", "run", str(exp), "--out", str(tmp_path / "out")],
                          capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.splitlines()
    assert lines == ["coopctl: warning: model.m_a = 0.2 lies outside uncertainty.model.m_a = [0.08, 0.12]: the "
                     "robust guarantee does not cover this plant"], proc.stderr


def test_git_commit_only_for_the_source_checkout_itself(monkeypatch):
    """An installed package whose site-packages lies inside another repository (a venv in a checkout):
    git answers for that repository, and its commit is not coopctl's."""
    import coopctl.metrics as metrics

    def other_repo(cmd, **kwargs):
        return subprocess.CompletedProcess(cmd, 0, stdout="/somewhere/else\n" + "ab" * 20 + "\n", stderr="")

    monkeypatch.setattr(metrics.subprocess, "run", other_repo)
    info = metrics.version_info()
    assert info["git_commit"] is None and info["coopctl_version"]
