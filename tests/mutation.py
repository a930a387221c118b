"""Sampled mutation testing with cosmic-ray (not run in CI; see docs/mutation.md).

    python tests/mutation.py --sample 12 --out /tmp/coopctl-mutation [--tests-from REV] [--module NAME ...]

For each module of MODULES: a scratch copy of the tree (``git archive HEAD``; with ``--tests-from REV`` the
tests/ folder is taken from that revision instead, for a "before" score), ``cosmic-ray init`` of all its
mutants, a seeded sample of ``--sample`` of them kept (the rest dropped from the session), and
``cosmic-ray exec`` with the module's own test subset (-x, one process, a private COOPCTL_CACHE).
Prints killed / survived / total per module and writes ``results.json`` and the survivors' diffs to
``--out``.  cosmic-ray mutates every line, decorated functions and module-level code included (where
mutmut 3 cannot reach).
"""

from __future__ import annotations

import argparse
import json
import random
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# module -> the tests relevant to it (kept small: the machine has 2 cores)
MODULES = {
    "model": ("coopctl/plants/rod/model.py", "tests/test_model.py tests/test_controllers.py tests/test_analysis.py"),
    "control_laws": ("coopctl/plants/rod/control_laws.py",
                     "tests/test_controllers.py tests/test_model.py tests/test_simulation.py"),
    "constraints": ("coopctl/plants/rod/constraints.py",
                    "tests/test_governors.py tests/test_config.py -k 'not property and not mpc and not erg'"),
    "metrics": ("coopctl/metrics.py", "tests/test_simulation.py tests/test_disturbances.py "
                "tests/test_governors.py -k 'not property and not mpc and not erg'"),
    "small_gain": ("coopctl/plants/rod/small_gain.py", "tests/test_analysis.py tests/test_sampled_analysis.py"),
    "sampled": ("coopctl/plants/rod/sampled.py", "tests/test_sampled_analysis.py tests/test_analysis.py"),
    # the sampled loop's algebra, moved out of the rod's sampled.py by issue 35 (any plant's analysis uses it)
    "sampled_loop": ("coopctl/sampled_loop.py",
                     "tests/test_sampled_analysis.py tests/test_analysis.py tests/test_two_tank.py"),
    "bisection": ("governors/bisection.py", "tests/test_governors.py -k 'not property and not mpc and not erg'"),
    "erg": ("governors/erg.py", "tests/test_erg.py tests/test_governors.py -k 'not property and not mpc "
            "and not bisection'"),
    "mpc": ("governors/mpc.py", "tests/test_mpc.py tests/test_governors.py -k 'not property and not erg "
            "and not bisection'"),
}


def scratch_copy(dest: Path, tests_from: str | None) -> None:
    dest.mkdir(parents=True, exist_ok=True)
    subprocess.run(f"git -C {ROOT} archive HEAD | tar -x -C {dest}", shell=True, check=True)
    if tests_from:
        subprocess.run(f"rm -rf {dest}/tests && mkdir {dest}/tests && "
                       f"git -C {ROOT} archive {tests_from} tests | tar -x -C {dest}", shell=True, check=True)


def run_module(name: str, work: Path, out: Path, sample: int, seed: int) -> dict:
    path, tests = MODULES[name]
    cfg = work / f"cr_{name}.toml"
    db = work / f"cr_{name}.sqlite"
    cfg.write_text(
        "[cosmic-ray]\n"
        f'module-path = "{path}"\n'
        "timeout = 300.0\n"
        "excluded-modules = []\n"
        f'test-command = "env COOPCTL_CACHE={work}/.cache python -m pytest -x -q -n 0 -p no:randomly {tests}"\n'
        "\n[cosmic-ray.distributor]\nname = \"local\"\n"
    )
    db.unlink(missing_ok=True)
    subprocess.run(["cosmic-ray", "init", str(cfg), str(db)], cwd=work, check=True)
    con = sqlite3.connect(db)
    rows = con.execute("SELECT job_id, start_pos_row, start_pos_col, operator_name, occurrence "
                       "FROM mutation_specs ORDER BY start_pos_row, start_pos_col, operator_name, occurrence"
                       ).fetchall()
    total = len(rows)
    keep = set(r[0] for r in random.Random(seed).sample(rows, min(sample, total)))
    drop = [(r[0],) for r in rows if r[0] not in keep]
    con.executemany("DELETE FROM mutation_specs WHERE job_id = ?", drop)
    con.executemany("DELETE FROM work_items WHERE job_id = ?", drop)
    con.commit()
    t0 = time.perf_counter()
    subprocess.run(["cosmic-ray", "exec", str(cfg), str(db)], cwd=work, check=True)
    wall = time.perf_counter() - t0
    return {**summarize(name, db, out), "mutants_total": total, "wall_s": round(wall, 1)}


def summarize(name: str, db: Path, out: Path) -> dict:
    """Killed / survived counts of a session, and the survivors' diffs written to ``out``."""
    con = sqlite3.connect(db)
    res = con.execute("SELECT r.test_outcome, r.worker_outcome, r.diff, s.start_pos_row, s.operator_name "
                      "FROM work_results r JOIN mutation_specs s USING (job_id)").fetchall()
    killed = sum(1 for r in res if str(r[0]).lower().endswith("killed"))
    survivors = [r for r in res if not str(r[0]).lower().endswith("killed")]
    (out / f"survivors_{name}.diff").write_text(
        "\n".join(f"# line {r[3]} {r[4]} ({r[0]}, {r[1]})\n{r[2]}" for r in survivors))
    return {"module": MODULES[name][0], "sampled": len(res), "killed": killed, "survived": len(survivors)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sample", type=int, default=12)
    ap.add_argument("--seed", type=int, default=15)
    ap.add_argument("--out", type=Path, default=Path("/tmp/coopctl-mutation"))
    ap.add_argument("--tests-from", default=None, help="git revision whose tests/ to use (a 'before' score)")
    ap.add_argument("--module", action="append", choices=sorted(MODULES), help="default: all")
    ap.add_argument("--report", action="store_true", help="only summarize the sessions already in --out")
    args = ap.parse_args(argv)
    out = args.out
    work = out / "tree"
    if args.report:
        for name in args.module or list(MODULES):
            db = work / f"cr_{name}.sqlite"
            if db.exists():
                print(json.dumps(summarize(name, db, out)))
        return 0
    scratch_copy(work, args.tests_from)
    results = []
    for name in args.module or list(MODULES):
        r = run_module(name, work, out, args.sample, args.seed)
        results.append(r)
        print(json.dumps(r), flush=True)
    (out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
