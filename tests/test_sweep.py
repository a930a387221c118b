"""Sweeps: bad input, failed points, resuming a killed sweep, Dask equals the process pool."""

import json
import signal
import subprocess
import sys
import time

import pytest

from coopctl.config import read_toml
from coopctl.spec import ConfigError
from coopctl.sweep import TIMING_COLUMNS, parse_sweep, run_sweep

BASE = {"model": {"T_max": 0.85}, "governor": {"kind": "bisection"}, "simulation": {"duration": 6.0}}


def sweep_data(grid, **extra):
    return {**BASE, "sweep": {"grid": grid, **extra}}


@pytest.mark.parametrize(("data", "pattern"), [
    (sweep_data({"model.T_maxx": [0.8]}), r"model\.T_maxx.*not valid.*unknown key model\.T_maxx"),
    (sweep_data({"modle.T_max": [0.8]}), r"unknown section \[modle\]"),
    (sweep_data({}), r"sweep\.grid is empty"),
    (sweep_data({"model.T_max": []}), r"sweep\.grid\.model\.T_max is empty"),
    (sweep_data({"model.T_max": {"linspace": [0.6, 1.0]}}), r"linspace must be \[start, stop, n\]"),
    (sweep_data({"model.T_max": [0.8]}, speed=2), r"unknown key sweep\.speed"),
    ({**BASE}, r"no \[sweep\] section"),
])
def test_bad_sweeps(data, pattern):
    with pytest.raises(ConfigError, match=pattern):
        parse_sweep(data)


def test_grid_larger_than_max_needs_yes(tmp_path):
    spec = parse_sweep(sweep_data({"model.T_max": [0.8, 0.9, 1.0]}, max_points=2))
    with pytest.raises(ConfigError, match="3 points, more than sweep.max_points = 2; pass --yes"):
        run_sweep(spec, tmp_path, executor="serial")
    assert len(run_sweep(spec, tmp_path, executor="serial", yes=True)) == 3


def test_failed_point_is_recorded_and_the_sweep_goes_on(tmp_path):
    # alpha_margin = 0.9 rad leaves no admissible alpha at T_max = 0.85 N: that point fails
    spec = parse_sweep(sweep_data({"constraints.alpha_margin": [0.02, 0.9]}))
    rows = run_sweep(spec, tmp_path, executor="serial")
    assert [r["status"] for r in rows] == ["ok", "failed"]
    assert "alpha_margin" in rows[1]["error"]
    assert (tmp_path / "table.csv").read_text().count("\n") == 3


def test_linspace_over_attainable_interval():
    spec = parse_sweep(sweep_data({"initial.alpha": {"linspace": ["alpha_min", "alpha_max", 3], "inset": 0.1}}))
    lo, mid, hi = (p[0] for p in spec.points)
    assert lo == pytest.approx(0.7175 + 0.1, abs=1e-4) and hi == pytest.approx(2.4241 - 0.1, abs=1e-4)


def test_killed_sweep_resumes_without_recomputing(tmp_path):
    exp = tmp_path / "sweep.toml"
    exp.write_text('[model]\nT_max = 0.85\n[governor]\nkind = "bisection"\n[simulation]\nduration = 30.0\n'
                   '[sweep.grid]\n"reference.alpha" = { linspace = [1.0, 2.3, 24] }\n')
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "coopctl", "sweep", str(exp), "--out", str(out),
                             "--executor", "serial"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 60
    while time.time() < deadline and len(list((out / "points").glob("*.json"))) < 3:
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = {p.name: p.stat().st_mtime_ns for p in (out / "points").glob("*.json")}
    assert 3 <= len(done) < 24, "the sweep was not interrupted mid-way"
    computed = []
    spec = parse_sweep(read_toml(exp))
    rows = run_sweep(spec, out, executor="serial", on_result=computed.append)
    assert len(computed) == 24 - len(done)                     # only the missing points ran
    assert set(computed).isdisjoint(p.removesuffix(".json") for p in done)
    assert all((out / "points" / name).stat().st_mtime_ns == t for name, t in done.items())
    assert len(rows) == 24 and all(r["status"] == "ok" for r in rows)


def _comparable(rows):
    drop = set(TIMING_COLUMNS) | {"wall_s"}
    return [{k: v for k, v in r.items() if k not in drop} for r in rows]


def test_dask_local_cluster_matches_process_pool(tmp_path):
    distributed = pytest.importorskip("distributed")
    spec = parse_sweep(sweep_data({"reference.alpha": [1.2, 2.0], "governor.kind": ["none", "bisection"]}))
    rows_proc = run_sweep(spec, tmp_path / "proc", jobs=2, executor="process")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        rows_dask = run_sweep(spec, tmp_path / "dask", executor="dask", scheduler=client)
    assert _comparable(rows_dask) == _comparable(rows_proc)
    meta = json.loads((tmp_path / "dask" / "points" / f"{rows_dask[0]['point']}.json").read_text())
    assert meta["error"] is None
