"""Sweeps: bad input, the validated store, stale code, failed and lost points, the lock, the executors."""

import csv
import json
import os
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from coopctl.cli import main
from coopctl.config import read_toml
from coopctl.spec import ConfigError
from coopctl.sweep import METRIC_NAMES, TIMING_COLUMNS, SweepBusyError, parse_sweep, run_sweep
from coopctl.sweep.outputs import _flat
from coopctl.sweep.store import folder_lock
from coopctl.sweep.worker import freeze, run_point

BASE = {"model": {"T_max": 0.85}, "governor": {"kind": "bisection"}, "simulation": {"duration": 1.0}}
ROOT = Path(__file__).resolve().parent.parent


def sweep_data(grid, base=BASE, **extra):
    return {**base, "sweep": {"grid": grid, **extra}}


def write_toml(path, data):
    import tomli_w

    path.write_text(tomli_w.dumps(data))
    return path


PLUGIN = '''
"""A test governor: the pass-through, with a hook on the desired reference in reset()."""
import os, signal, time
from governors.none import NoGovernor

VERSION = {version!r}


class Plugin(NoGovernor):
    def reset(self, t0, s0, r):
        alpha_d = round(float(r[1]), 6)
        if alpha_d in {kill!r}:
            os.kill(os.getpid(), signal.SIGKILL)   # a worker lost without a word
        if alpha_d in {fail!r} and os.path.exists({flag!r}):
            raise RuntimeError("planned failure")
        time.sleep({sleep!r})
        deadline = time.time() + 30
        while {gate!r} and not os.path.exists({gate!r}) and time.time() < deadline:
            time.sleep(0.01)   # held until the test opens the gate
        return super().reset(t0, s0, r)
'''


@pytest.fixture
def plugin(tmp_path, monkeypatch, request):
    """Write a plug-in governor module; returns (kind, write(**behaviour), flag path, its folder)."""
    folder = tmp_path / "plugins"
    folder.mkdir()
    name = f"sweep_plugin_{request.node.name.replace('[', '_').replace(']', '_').replace('-', '_')}"
    flag = tmp_path / "fail.flag"

    def write(version=1, kill=(), fail=(), sleep=0.0, gate=""):
        (folder / f"{name}.py").write_text(PLUGIN.format(version=version, kill=set(kill), fail=set(fail),
                                                         flag=str(flag), sleep=sleep, gate=str(gate)))

    write()
    monkeypatch.syspath_prepend(str(folder))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(folder), str(ROOT), os.environ.get("PYTHONPATH", "")]))
    yield f"{name}:Plugin", write, flag, folder
    sys.modules.pop(name, None)


def comparable(rows):
    drop = set(TIMING_COLUMNS)
    return [{k: v for k, v in r.items() if k not in drop} for r in rows]


def read_csv(path):
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


# --- bad input: errors name the key, before any point runs ---------------------------------------------

PLOT = {"kind": "heatmap", "x": "reference.alpha", "y": "model.T_max", "values": ["success"]}
GRID2 = {"reference.alpha": [1.2, 2.0], "model.T_max": [0.85, 1.0]}


@pytest.mark.parametrize(("data", "pattern"), [
    (sweep_data({"model.T_maxx": [0.8]}), r"model\.T_maxx.*not valid.*unknown key model\.T_maxx"),
    (sweep_data({"modle.T_max": [0.8]}), r"unknown section \[modle\]"),
    (sweep_data({}), r"sweep\.grid is empty"),
    (sweep_data({"model.T_max": []}), r"sweep\.grid\.model\.T_max is empty"),
    (sweep_data({"model.T_max": {"linspace": [0.6, 1.0]}}), r"linspace must be \[start, stop, n\]"),
    (sweep_data({"model.T_max": [0.8]}, speed=2), r"unknown key sweep\.speed; known keys of \[sweep\]: cases, grid"),
    (sweep_data({"model.T_max": [0.8]}, max_points=0), r"sweep\.max_points = 0: out of range, allowed \[1, inf\)"),
    (sweep_data({"model.T_max": [0.8]}, save_trajectories="yes"), r"sweep\.save_trajectories: expected true"),
    ({**BASE}, r"no \[sweep\] section"),
    # [sweep.plot]
    (sweep_data(GRID2, plot={"kind": "heatmap", "y": "model.T_max"}),
     r"sweep\.plot\.x is required for kind = 'heatmap': one of the swept keys 'reference\.alpha', 'model\.T_max'"),
    (sweep_data(GRID2, plot={**PLOT, "kind": "bar"}),
     r"sweep\.plot\.kind = 'bar': must be one of 'heatmap', 'lines', 'overlay'"),
    (sweep_data(GRID2, plot={**PLOT, "values": ["success", "ise"]}), r"sweep\.plot\.values: 'ise' is not a metric"),
    (sweep_data(GRID2, plot={**PLOT, "x": "initial.alpha"}),
     r"sweep\.plot\.x = 'initial\.alpha': must be one of the swept keys"),
    (sweep_data(GRID2, plot={**PLOT, "colour": "red"}), r"unknown key sweep\.plot\.colour"),
    (sweep_data(GRID2, plot={**PLOT, "series": "model.T_max"}), r"sweep\.plot\.series is not used by kind = 'heatmap'"),
    (sweep_data(GRID2, plot={"kind": "overlay"}), r"overlay.*needs sweep\.save_trajectories = true"),
    (sweep_data(GRID2, plot={**PLOT, "values": "success"}), r"sweep\.plot\.values: expected a list"),
])
def test_bad_sweeps(data, pattern):
    with pytest.raises(ConfigError, match=pattern):
        parse_sweep(data)


def test_bad_plot_is_an_error_before_any_point_runs(tmp_path, capsys):
    exp = write_toml(tmp_path / "s.toml", sweep_data(GRID2, plot={"kind": "heatmap", "y": "model.T_max"}))
    assert main(["sweep", str(exp), "--out", str(tmp_path / "out"), "--executor", "serial"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("coopctl: error: sweep.plot.x is required") and err.count("\n") == 1
    assert not (tmp_path / "out").exists()  # nothing ran, nothing written


def test_good_plot_is_accepted_and_drawn(tmp_path):
    spec = parse_sweep(sweep_data(GRID2, plot={**PLOT, "facet": "model.T_max"}))
    assert spec.plot == {**PLOT, "facet": "model.T_max"}
    assert main(["sweep", str(write_toml(tmp_path / "s.toml", sweep_data(GRID2, plot=PLOT))),
                 "--out", str(tmp_path / "out"), "--executor", "serial"]) == 0
    assert (tmp_path / "out" / "figure.png").stat().st_size > 1000
    assert json.loads((tmp_path / "out" / "sweep.json").read_text())["points"] == 4


def test_metric_names_cover_what_compute_metrics_returns():
    # the [sweep.plot] values check must know every metric column of the table
    exp = parse_sweep(sweep_data({"reference.alpha": [2.0]})).base
    from coopctl.config import parse_experiment

    result = run_point(freeze(parse_experiment({**exp, "simulation": {"duration": 0.4}})), None,
                       {"coopctl_version": "x", "git_commit": None})
    assert result["error"] is None
    columns = set(_flat(result["metrics"]))
    assert columns <= set(METRIC_NAMES), sorted(columns - set(METRIC_NAMES))
    assert "ise_alpha" in columns and "min_margins.alpha_upper" in columns


def test_each_row_names_its_points_files(tmp_path):
    """Issue 33: sweep points sat in hash-named folders only; each row now says where its files are."""
    # predict_sampled without a sampled controller: an invalid combination, never stored
    data = sweep_data({"reference.alpha": [1.2, 2.0], "governor.predict_sampled": [False, True]},
                      save_trajectories=True)
    assert main(["sweep", str(write_toml(tmp_path / "s.toml", data)), "--out", str(tmp_path / "out"),
                 "--executor", "serial"]) == 1
    rows = read_csv(tmp_path / "out" / "table.csv")
    assert list(rows[0])[list(rows[0]).index("point") + 1:][:2] == ["point_file", "folder"]
    good = [r for r in rows if r["status"] == "ok"]
    assert len(good) == 2
    for r in good:
        assert r["point_file"] == f"points/{r['point']}.toml" and r["folder"] == f"points/{r['point']}/"
        assert (tmp_path / "out" / r["point_file"]).is_file()
        assert (tmp_path / "out" / r["folder"] / "trajectory.csv").is_file()
        # the point file reruns the point: the same experiment
        assert read_toml(tmp_path / "out" / r["point_file"])["reference"]["alpha"] == float(r["reference.alpha"])
    invalid = [r for r in rows if r["point"].startswith("invalid-")]
    assert invalid and all(r["point_file"] == r["folder"] == "" for r in invalid)
    plain = run_sweep(parse_sweep(sweep_data({"reference.alpha": [1.2]})), tmp_path / "plain", executor="serial")
    assert plain[0]["folder"] == "" and plain[0]["point_file"] == f"points/{plain[0]['point']}.toml"


def test_grid_larger_than_max_needs_yes(tmp_path):
    spec = parse_sweep(sweep_data({"model.T_max": [0.8, 0.9, 1.0]}, max_points=2))
    with pytest.raises(ConfigError, match="3 points, more than sweep.max_points = 2; pass --yes"):
        run_sweep(spec, tmp_path, executor="serial")
    assert len(run_sweep(spec, tmp_path, executor="serial", yes=True)) == 3


def test_points_that_resolve_alike_run_once(tmp_path):
    spec = parse_sweep(sweep_data({"reference.alpha": [1.2, 2.0, 1.2]}))
    rows = run_sweep(spec, tmp_path, executor="serial")
    assert len(rows) == 3 and len(rows.computed) == 2 and rows[0]["point"] == rows[2]["point"]
    assert comparable([rows[0]]) == comparable([rows[2]]) and rows[0]["ise_alpha"] != rows[1]["ise_alpha"]


def test_a_sweep_over_early_termination_computes_two_points(tmp_path):
    """Issue 27: the key once left governor.early_termination out, so the second point was served
    the first one's result."""
    spec = parse_sweep(sweep_data({"governor.early_termination": [True, False]}))
    rows = run_sweep(spec, tmp_path, executor="serial")
    assert len(rows) == 2 and len(rows.computed) == 2 and rows[0]["point"] != rows[1]["point"]
    stored = [json.loads((tmp_path / "points" / f"{r['point']}.json").read_text()) for r in rows]
    assert [s["config"]["governor"]["early_termination"] for s in stored] == [True, False]


def test_linspace_over_attainable_interval():
    spec = parse_sweep(sweep_data({"initial.alpha": {"linspace": ["alpha_min", "alpha_max", 3], "inset": 0.1}}))
    lo, mid, hi = (p[0] for p in spec.points)
    assert lo == pytest.approx(0.7175 + 0.1, abs=1e-4) and hi == pytest.approx(2.4241 - 0.1, abs=1e-4)


# --- failed points, exit codes, --retry-failed -------------------------------------------------------------

def test_failed_points_exit_1_with_their_count(tmp_path, capsys):
    # alpha_margin = 0.9 rad leaves no admissible alpha at T_max = 0.85 N: those points fail
    exp = write_toml(tmp_path / "s.toml", sweep_data({"constraints.alpha_margin": [0.02, 0.9, 0.95]}))
    assert main(["sweep", str(exp), "--out", str(tmp_path / "out"), "--executor", "serial"]) == 1
    captured = capsys.readouterr()
    assert "3 points (3 computed, 0 reused, 2 failed)" in captured.out
    assert "coopctl: 2 of 3 points failed" in captured.err and "--retry-failed" in captured.err
    rows = read_csv(tmp_path / "out" / "table.csv")
    assert [r["status"] for r in rows] == ["ok", "failed", "failed"]
    assert "alpha_margin" in rows[1]["error"] and rows[0]["error"] == ""


def test_retry_failed_recomputes_only_failed_points(tmp_path, plugin):
    kind, write, flag, _ = plugin
    write(fail=[2.0])
    flag.touch()  # the plug-in fails at alpha_d = 2.0 while the flag exists
    spec = parse_sweep(sweep_data({"reference.alpha": [1.2, 2.0, 2.2]}, base={**BASE, "governor": {"kind": kind}}))
    first = run_sweep(spec, tmp_path, executor="serial")
    assert [r["status"] for r in first] == ["ok", "failed", "ok"] and "planned failure" in first[1]["error"]
    flag.unlink()
    computed = []
    again = run_sweep(spec, tmp_path, executor="serial", on_result=computed.append)
    assert computed == [] and again[1]["status"] == "failed"   # a failure is a result: reused by default
    retried = run_sweep(spec, tmp_path, executor="serial", retry_failed=True, on_result=computed.append)
    assert computed == [first[1]["point"]]
    assert [r["status"] for r in retried] == ["ok", "ok", "ok"]
    assert comparable([retried[0], retried[2]]) == comparable([first[0], first[2]])


# --- the store validates what it reads ---------------------------------------------------------------------

def test_bad_point_files_are_named_and_recomputed(tmp_path):
    spec = parse_sweep(sweep_data({"reference.alpha": [1.2, 1.6, 2.0, 2.4, 2.6]}))
    first = run_sweep(spec, tmp_path, executor="serial")
    keys = [r["point"] for r in first]
    path = {k: tmp_path / "points" / f"{k}.json" for k in keys}
    path[keys[0]].write_text(path[keys[0]].read_text()[:100])          # truncated
    path[keys[1]].write_text("")                                       # emptied
    doc = json.loads(path[keys[2]].read_text())                        # tampered: valid JSON, wrong numbers
    doc["result"]["metrics"]["ise_alpha"] = 999.0
    path[keys[2]].write_text(json.dumps(doc))
    path[keys[3]].write_text(path[keys[4]].read_text())                # another point's (valid) file
    notices, computed = [], []
    again = run_sweep(spec, tmp_path, executor="serial", on_result=computed.append, report=notices.append)
    assert sorted(computed) == sorted(keys[:4])
    reasons = dict(again.invalid_files)
    assert "is not valid JSON" in reasons[str(path[keys[0]])]
    assert reasons[str(path[keys[1]])] == "is empty"
    assert "does not match its content hash" in reasons[str(path[keys[2]])]
    assert reasons[str(path[keys[3]])] == "holds another point's result"
    assert len(notices) == 4 and all(str(path[k]) in n for k, n in zip(keys, notices, strict=False))
    assert comparable(again) == comparable(first)
    listed = json.loads((tmp_path / "manifest.json").read_text())["invalid_point_files"]
    assert [entry["file"] for entry in listed] == [str(path[k]) for k in keys[:4]]
    table = read_csv(tmp_path / "table.csv")
    assert "999.0" not in {r["ise_alpha"] for r in table} and len(table) == 5
    computed.clear()
    run_sweep(spec, tmp_path, executor="serial", on_result=computed.append)
    assert computed == []  # the recomputed files are valid again


def test_a_schema_violation_is_recomputed(tmp_path):
    spec = parse_sweep(sweep_data({"reference.alpha": [1.2]}))
    key = run_sweep(spec, tmp_path, executor="serial")[0]["point"]
    (tmp_path / "points" / f"{key}.json").write_text('{"metrics": {"ise_alpha": 999}, "error": null}')  # format 1
    rows = run_sweep(spec, tmp_path, executor="serial", report=lambda m: None)
    assert "has format None, expected 2" in rows.invalid_files[0][1] and rows.computed == [key]


def test_plugin_source_change_recomputes_its_points_only(tmp_path, plugin):
    kind, write, _, _ = plugin
    spec = parse_sweep(sweep_data({"governor.kind": ["bisection", kind], "reference.alpha": [1.2, 2.0]}))
    first = run_sweep(spec, tmp_path, executor="serial")
    plugin_keys = {r["point"] for r in first if r["governor.kind"] == kind}
    computed = []
    run_sweep(spec, tmp_path, executor="serial", on_result=computed.append)
    assert computed == []                      # unchanged source: everything reused
    write(version=2)                           # an edit of the plug-in's code
    rows = run_sweep(spec, tmp_path, executor="serial", on_result=computed.append)
    assert len(computed) == 2 and not set(computed) & plugin_keys  # new keys for the plug-in points only
    assert [r["point"] for r in rows if r["governor.kind"] == "bisection"] == \
           [r["point"] for r in first if r["governor.kind"] == "bisection"]
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert set(manifest["plugin_fingerprints"]) == {kind}


def test_a_change_of_coopctl_code_recomputes_every_point(tmp_path, monkeypatch):
    from coopctl.sweep import runner

    spec = parse_sweep(sweep_data({"reference.alpha": [1.2, 2.0]}))
    run_sweep(spec, tmp_path, executor="serial")
    monkeypatch.setattr(runner, "code_fingerprint", lambda: "edited-source")
    computed = []
    run_sweep(spec, tmp_path, executor="serial", on_result=computed.append)
    assert len(computed) == 2


def test_code_fingerprint_follows_the_sources(tmp_path, monkeypatch):
    from coopctl.sweep import keys

    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "a.py").write_text("x = 1\n")
    monkeypatch.setattr(keys, "_package_dirs", lambda: [pkg])
    before = keys.code_fingerprint()
    (pkg / "notes.txt").write_text("not code")
    assert keys.code_fingerprint() == before
    (pkg / "a.py").write_text("x = 2\n")
    assert keys.code_fingerprint() != before


def test_points_are_resolved_once_and_git_runs_once_per_sweep(tmp_path, monkeypatch):
    import coopctl.metrics
    from coopctl.sweep import grid

    spec = parse_sweep(sweep_data({"reference.alpha": [1.2, 1.6, 2.0]}))
    real_parse, real_run = grid.parse_experiment, coopctl.metrics.subprocess.run
    calls = {"parse": 0, "git": 0}

    def counting_parse(data):
        calls["parse"] += 1
        return real_parse(data)

    def counting_run(*args, **kwargs):
        calls["git"] += 1
        return real_run(*args, **kwargs)

    monkeypatch.setattr(grid, "parse_experiment", counting_parse)
    monkeypatch.setattr(coopctl.metrics.subprocess, "run", counting_run)
    rows = run_sweep(spec, tmp_path, executor="serial")
    assert calls == {"parse": 3, "git": 1}
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["coopctl_version"] == rows[0]["coopctl_version"]
    assert manifest["git_commit"] == rows[0]["git_commit"] and manifest["computed"] == 3
    assert coopctl.metrics.version_info is not None and callable(coopctl.metrics.version_info)
    assert coopctl.metrics.version_info.__module__ == "coopctl.metrics"  # restored after the sweep


# --- lost workers, interrupted sweeps, the lock -------------------------------------------------------------

def test_a_worker_killed_by_sigkill_loses_only_its_point(tmp_path, plugin, capsys):
    kind, write, _, _ = plugin
    write(kill=[1.6], sleep=0.3)  # slow points: another point is surely in flight when the killer dies
    exp = write_toml(tmp_path / "s.toml", sweep_data({"reference.alpha": [1.2, 1.6, 2.0, 2.2, 2.4]},
                                                     base={**BASE, "governor": {"kind": kind}}))
    code = main(["sweep", str(exp), "--out", str(tmp_path / "out"), "--jobs", "2"])
    captured = capsys.readouterr()
    assert code == 1 and "coopctl: 1 of 5 points failed" in captured.err
    rows = read_csv(tmp_path / "out" / "table.csv")
    assert [r["status"] for r in rows] == ["ok", "failed", "ok", "ok", "ok"]
    assert rows[1]["error"].startswith("WorkerLost") and all(r["ise_alpha"] for r in rows if r["status"] == "ok")


def test_killed_sweep_resumes_without_recomputing(tmp_path):
    exp = write_toml(tmp_path / "sweep.toml", sweep_data({"reference.alpha": {"linspace": [1.0, 2.3, 12]}},
                                                         base={**BASE, "simulation": {"duration": 8.0}}))
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "coopctl", "sweep", str(exp), "--out", str(out),
                             "--executor", "serial"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            cwd=ROOT)
    deadline = time.time() + 60
    while time.time() < deadline and len(list((out / "points").glob("*.json"))) < 3:
        time.sleep(0.005)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = {p.name: p.stat().st_mtime_ns for p in (out / "points").glob("*.json")}
    assert 3 <= len(done) < 12, "the sweep was not interrupted mid-way"
    computed = []
    rows = run_sweep(parse_sweep(read_toml(exp)), out, executor="serial", on_result=computed.append)
    assert len(computed) == 12 - len(done)                     # only the missing points ran
    assert set(computed).isdisjoint(p.removesuffix(".json") for p in done)
    assert all((out / "points" / name).stat().st_mtime_ns == t for name, t in done.items())
    assert len(rows) == 12 and all(r["status"] == "ok" for r in rows)


def test_lock_refuses_or_waits(tmp_path):
    spec = parse_sweep(sweep_data({"reference.alpha": [1.2]}))
    release = threading.Event()
    held = threading.Event()

    def hold():
        with folder_lock(tmp_path):
            held.set()
            release.wait(10)

    holder = threading.Thread(target=hold)
    holder.start()
    held.wait(10)
    try:
        with pytest.raises(SweepBusyError, match=rf"{tmp_path} is in use by another sweep \(pid {os.getpid()}\)"):
            run_sweep(spec, tmp_path, executor="serial", wait=False)
        assert not (tmp_path / "table.csv").exists()
        notices = []
        threading.Timer(0.3, release.set).start()
        rows = run_sweep(spec, tmp_path, executor="serial", report=notices.append)
    finally:
        release.set()
        holder.join()
    assert len(rows) == 1 and rows[0]["status"] == "ok"
    assert notices == [f"{tmp_path} is in use by another sweep (pid {os.getpid()}); waiting for it to finish"]


def test_two_concurrent_sweeps_into_one_folder(tmp_path, plugin):
    kind, write, _, _ = plugin
    gate = tmp_path / "gate"
    write(gate=gate)  # the first sweep's points wait at the gate: the second surely starts while it runs
    exp = write_toml(tmp_path / "s.toml", sweep_data({"reference.alpha": [1.2, 1.6, 2.0, 2.4]},
                                                     base={**BASE, "governor": {"kind": kind}}))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "coopctl", "sweep", str(exp), "--out", str(out), "--executor", "serial"]
    first = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    deadline = time.time() + 60
    while time.time() < deadline and not (out / "manifest.json").exists():
        time.sleep(0.01)
    second = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    waited = ""
    while time.time() < deadline and select.select([second.stderr], [], [], deadline - time.time())[0]:
        waited = second.stderr.readline()   # the second sweep's first word: it waits for the lock
        break
    gate.touch()
    outs = [p.communicate(timeout=120) for p in (first, second)]
    assert [p.returncode for p in (first, second)] == [0, 0], outs
    assert waited == f"coopctl: {out} is in use by another sweep (pid {first.pid}); waiting for it to finish\n"
    # every point computed once in all: the first sweep computed them, the second reused them
    assert "4 points (4 computed, 0 reused, 0 failed)" in outs[0][0]
    assert "4 points (0 computed, 4 reused, 0 failed)" in outs[1][0]
    table = read_csv(out / "table.csv")
    assert len(table) == 4 and all(r["status"] == "ok" for r in table)
    assert len(list((out / "points").glob("*.json"))) == 4


# --- executors ---------------------------------------------------------------------------------------------

def test_process_serial_and_dask_write_the_same_table(tmp_path):
    distributed = pytest.importorskip("distributed")
    spec = parse_sweep(sweep_data({"reference.alpha": [1.2, 2.0], "governor.kind": ["none", "bisection"],
                                   "constraints.alpha_margin": [0.02, 0.9]}))
    rows_proc = run_sweep(spec, tmp_path / "proc", jobs=2, executor="process")
    rows_serial = run_sweep(spec, tmp_path / "serial", executor="serial")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        rows_dask = run_sweep(spec, tmp_path / "dask", executor="dask", scheduler=client)
    assert sum(r["status"] == "failed" for r in rows_proc) == 4   # the failures are part of the comparison
    assert comparable(rows_dask) == comparable(rows_proc) == comparable(rows_serial)
    tables = [read_csv(tmp_path / name / "table.csv") for name in ("proc", "serial", "dask")]
    assert tables[0] == tables[1] == tables[2]
    assert list(tables[0][0])[:4] == ["reference.alpha", "governor.kind", "constraints.alpha_margin", "point"]


def test_bad_jobs_and_executor_are_config_errors(tmp_path):
    spec = parse_sweep(sweep_data({"reference.alpha": [1.2]}))
    with pytest.raises(ConfigError, match=r"--jobs 0: must be a positive integer"):
        run_sweep(spec, tmp_path, jobs=0)
    with pytest.raises(ConfigError, match=r"--executor 'threads': allowed process, serial, dask"):
        run_sweep(spec, tmp_path, executor="threads")


# --- issue 31: a plug-in found through a plug-in path, not on sys.path ----------------------------------

PATH_PLUGIN = '''
from governors.none import NoGovernor

VERSION = {version!r}


class RateLimit(NoGovernor):
    name = "ratelimit_{tag}"
'''


@pytest.mark.parametrize("executor", ["serial", "process"])
@pytest.mark.parametrize("how", ["file", "flag"])
def test_sweep_over_a_plugin_found_through_the_plugin_path(tmp_path, capsys, executor, how):
    """``governor.plugin_path`` / ``--plugin-path`` only (the module on no import path): the sweep runs, and
    an edit of the plug-in recomputes its points.  Before the fix ``plugin_fingerprint`` reloaded the module
    with ``importlib.reload``, which looks it up on ``sys.path`` again: ModuleNotFoundError."""
    module = f"pathplug_{executor}_{how}"
    folder = tmp_path / "plug"
    folder.mkdir()
    source = folder / f"{module}.py"
    source.write_text(PATH_PLUGIN.format(version=1, tag=f"{executor}_{how}"))
    work = tmp_path / "work"
    work.mkdir()
    data = sweep_data({"governor.kind": ["bisection", f"{module}:RateLimit"], "reference.alpha": [1.2]})
    argv = []
    if how == "file":
        data["governor"] = {**data["governor"], "plugin_path": ["../plug"]}
    else:
        argv = ["--plugin-path", str(folder)]
    exp = write_toml(work / "sweep.toml", data)
    assert str(folder) not in sys.path
    try:
        for version in (1, 2):   # the second run: an edited plug-in, already imported in this process
            source.write_text(PATH_PLUGIN.format(version=version, tag=f"{executor}_{how}"))
            out = tmp_path / f"out{version}"
            code = main(["sweep", str(exp), "--out", str(out), "--executor", executor, "--jobs", "1", *argv])
            err = capsys.readouterr().err
            assert code == 0, err
            rows = read_csv(out / "table.csv")
            assert [r["governor.kind"] for r in rows] == ["bisection", f"{module}:RateLimit"]
            assert all(r["error"] == "" for r in rows), rows
        if module in sys.modules:   # the serial executor ran the edited source
            assert sys.modules[module].VERSION == 2
    finally:
        sys.modules.pop(module, None)
