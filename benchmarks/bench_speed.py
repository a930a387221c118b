"""The speed issue's table: this tree against a baseline commit, and a fixed LSODA yardstick, in one run.

The paper's RG case (``experiments/paper/rg.toml``: T_max = 0.85 N, feedforward
law, 30 s, 149 updates) run with

- the bisection RG as is (mean update, and mean per active update: the updates that ran a rollout);
- the robust bisection RG over the 16 vertices of the acceptance box (m_a, m_b, m_s +-20 %,
  T_max in [0.68, 1.02] N; the governor's nominal T_max 0.85 N), one thread;
- the MPC governor, ``decision = "constant"``, ``linearize_at = "reference"``;
- the MPC governor, ``decision = "sequence"``, ``linearize_at = "state"``;
- both MPC cases again with ``qp_solver = "osqp"`` and ``polish = false`` (the baseline's only solver, at
  the same eps; the MPC rows above run the default, OSQP polished to the exact optimum since issue 31);
- the Lyapunov ERG (``dsm = "lyapunov"``),

once with this tree and once with the baseline commit (a git worktree, checked
out if absent), each in a child process whose ``PYTHONPATH`` points at its
tree.  The trees alternate, so a drift of the machine's speed hits both alike,
and after each pair the yardstick runs in this process: scipy's
``solve_ivp(method="LSODA", rtol=1e-6)`` over the paper's 30 s feedforward case
(T_max = 5 N, no governor) on a numpy right-hand side frozen from the CasADi
closed loop, timed as the fastest of three runs like each case (before 2026-12-14 as a single
run, which the machine's noise can only make slower).  What it computes never changes, so
``update / LSODA-30s`` compares runs made on different days or machines.  Each figure is the
median over the repetitions (each the fastest of three runs in its process), with the range; ratios are
baseline / current per repetition (median and range), and, in the last column, the fastest repetition
of one against the fastest of the other (the machine's noise only ever adds time, so the fastest
repetitions are the least disturbed estimates).

With ``--long`` it also times, once per tree and repetition, the whole 41 x 41 basin study
(``coopctl sweep experiments/studies/basin.toml --jobs 2``), ``python -m paper_repro --full``
without study 4 (robustness, added after the speed issue; see :func:`run_long`) and
``coopctl animate`` of a 30 s run.

Run: ``python benchmarks/bench_speed.py [repeats] [--long] [--baseline COMMIT] [--baseline-dir DIR]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BASELINE = "5a52850"
BOX = {"m_a": [0.08, 0.12], "m_b": [0.024, 0.036], "m_s": [0.8, 1.2], "T_max": [0.68, 1.02]}
CASES: dict[str, dict[str, object]] = {
    "bisection": {},
    "bisection (robust, 16)": {"nominal_model": {"T_max": 0.85}, "uncertainty": {"model": BOX}},
    "mpc (constant, reference)": {"governor.kind": "mpc"},
    "mpc (sequence, state)": {"governor.kind": "mpc", "governor.mpc.decision": "sequence",
                              "governor.mpc.linearize_at": "state"},
    "mpc (constant, reference), OSQP": {"governor.kind": "mpc", "governor.mpc.qp_solver": "osqp",
                                        "governor.mpc.polish": False},
    "mpc (sequence, state), OSQP": {"governor.kind": "mpc", "governor.mpc.decision": "sequence",
                                    "governor.mpc.linearize_at": "state", "governor.mpc.qp_solver": "osqp",
                                    "governor.mpc.polish": False},
    "erg (lyapunov)": {"governor.kind": "erg", "governor.erg.dsm": "lyapunov"},
}
"""Case name -> overrides of rg.toml."""

NEWER_KEYS = ("governor.mpc.qp_solver", "governor.mpc.polish")
"""Keys a baseline tree may not know: dropped there (its MPC had OSQP only, at the same eps), so the
OSQP rows compare the same solver in both trees."""


def child() -> None:
    """One repetition of every case in this process's tree; prints {case: mean update [s]} as JSON."""
    import coopctl
    from coopctl.config import apply_overrides, parse_experiment, read_toml
    from coopctl.metrics import compute_metrics
    from coopctl.simulation import simulate

    try:
        from coopctl.native import warm_up
    except ImportError:  # the trees before the integrator split
        from coopctl.integrator import warm_up

    os.environ["COOPCTL_THREADS"] = "1"
    warm_up()
    base = read_toml(Path(os.environ["BENCH_TREE"]) / "experiments" / "paper" / "rg.toml")
    out: dict[str, object] = {"tree": str(Path(coopctl.__file__).resolve().parents[1])}
    for name, sets in CASES.items():
        try:
            exp = _experiment(base, sets, apply_overrides, parse_experiment)
        except Exception:  # (the baseline's ConfigError) a key of NEWER_KEYS the baseline does not know
            if Path(os.environ["BENCH_TREE"]).resolve() == ROOT:
                raise  # this tree knows every key: a failure here is a real error
            exp = _experiment(base, {k: v for k, v in sets.items() if k not in NEWER_KEYS}, apply_overrides,
                              parse_experiment)
        simulate(exp)  # first run: lazy builds (linearizer, OSQP, tables) stay out of the figure
        # the fastest of three runs: the machine's other load only ever adds time
        runs = [simulate(exp) for _ in range(3)]
        out[name] = min(compute_metrics(traj)["governor_update_mean_s"] for traj in runs)
        if name.startswith("bisection"):
            per_active = []
            for traj in runs:
                active = [u.time_s for u in traj.updates if u.rollouts > 0]
                per_active.append(sum(active) / max(len(active), 1))
            out[name + " per active update"] = min(per_active)
    print(json.dumps(out))


def _experiment(base: dict, sets: dict, apply_overrides, parse_experiment):
    """rg.toml's data with a case's overrides (dotted keys) and tables (plain keys), parsed."""
    data = apply_overrides(base, {k: v for k, v in sets.items() if "." in k})
    data.update({k: v for k, v in sets.items() if "." not in k})
    return parse_experiment(data)


def _timed(cmd: list[str], cwd: Path, env: dict[str, str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, cwd=cwd, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def run_long(tree: Path) -> dict[str, float]:
    """The whole-study rows with ``tree`` on the path [s].

    ``paper_repro --full`` without the studies added after the speed issue was filed (study 4,
    robustness): the paper run, the governor comparison, T_max and basin sweeps (2 jobs) and the
    experimental-testbed run, each as its command-line call; the basin sweep is also its own row.
    """
    import tempfile

    env = dict(os.environ, PYTHONPATH=str(tree), COOPCTL_THREADS="1")
    py = sys.executable
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        total = _timed([py, "-m", "paper_repro", "--out", f"{tmp}/repro"], tree, env)
        for study in ("governor_comparison", "tmax_sweep", "basin"):
            dt = _timed([py, "-m", "coopctl", "sweep", f"experiments/studies/{study}.toml", "--out",
                         f"{tmp}/{study}", "--jobs", "2", "--yes"], tree, env)
            total += dt
            if study == "basin":
                out["basin study, 41 x 41 x 2 (2 jobs)"] = dt
        total += _timed([py, "-m", "coopctl", "run", "experiments/studies/experimental.toml", "--out",
                         f"{tmp}/experimental"], tree, env)
        out["paper_repro --full without study 4"] = total
        subprocess.run([py, "-m", "coopctl", "run", "experiments/paper/rg.toml", "--out", f"{tmp}/run"], cwd=tree,
                       env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        out["coopctl animate (30 s run)"] = _timed([py, "-m", "coopctl", "animate", f"{tmp}/run"], tree, env)
    return out


def lsoda_yardstick() -> float:
    """Wall time [s] of ``solve_ivp(LSODA, rtol=1e-6)`` over the 30 s feedforward case (T_max = 5 N)."""
    import numpy as np
    from scipy.integrate import solve_ivp

    from coopctl.config import load_experiment
    from coopctl.kernel import closed_loop_rhs
    from coopctl.plants.rod.control_laws import controller_vector

    exp = load_experiment(ROOT / "experiments" / "paper" / "feedforward.toml")
    f = closed_loop_rhs()  # the CasADi model's closed loop, frozen at this experiment's parameters
    pm, pc, v = exp.model.vector(), controller_vector(exp.controller, exp.model), exp.reference.vector()

    def rhs(_t: float, s: np.ndarray) -> np.ndarray:
        return np.asarray(f(s, v, pm, pc)).ravel()

    t0 = time.perf_counter()
    solve_ivp(rhs, (0.0, exp.simulation.duration), exp.initial.vector(), method="LSODA", rtol=1e-6, atol=1e-8)
    return time.perf_counter() - t0


def baseline_tree(commit: str, where: Path) -> Path:
    """A worktree of ``commit`` at ``where`` (added, detached, when absent)."""
    if not (where / "governors").is_dir():
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(where), commit], check=True)
    return where


def run_tree(tree: Path) -> dict[str, float]:
    """One repetition of every case with ``tree`` on the path (a child process)."""
    env = dict(os.environ, PYTHONPATH=str(tree), BENCH_TREE=str(tree))
    proc = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--child"], cwd=tree, env=env,
                          capture_output=True, text=True, check=True)
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    if Path(out.pop("tree")) != tree.resolve():
        raise RuntimeError(f"the child imported coopctl from elsewhere than {tree}")
    return out


def _fmt(values: list[float], scale: float, unit: str) -> str:
    return f"{statistics.median(values) * scale:9.1f} [{min(values) * scale:.1f}, {max(values) * scale:.1f}] {unit}"


def main(argv: list[str] | None = None) -> None:
    """Run the comparison and print one row per case."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("repeats", nargs="?", type=int, default=3)
    ap.add_argument("--baseline", default=BASELINE)
    ap.add_argument("--baseline-dir", type=Path, default=Path("/tmp/coopctl_base"))
    ap.add_argument("--long", action="store_true", help="also the basin study, paper_repro --full and animate")
    args = ap.parse_args(argv)
    base = baseline_tree(args.baseline, args.baseline_dir)
    runs: dict[str, list[dict[str, float]]] = {"baseline": [], "current": []}
    yard: list[float] = []
    lsoda_yardstick()  # first call: CasADi and scipy warm-up
    for _ in range(args.repeats):
        for label, tree in (("baseline", base), ("current", ROOT)):
            r = run_tree(tree)
            if args.long:
                r.update(run_long(tree))
            runs[label].append(r)
        yard.append(min(lsoda_yardstick() for _ in range(3)))  # the fastest of three, as each case
    print(f"rg.toml, 30 s; median [min, max] over {args.repeats} alternating runs")
    print(f"baseline {args.baseline} at {base}; current {ROOT}")
    print(f"yardstick LSODA-30s (feedforward, T_max = 5 N, rtol 1e-6): {_fmt(yard, 1e3, 'ms')}")
    print(f"  {'row':<44}{'baseline':>30}{'current':>30}{'baseline/current':>22}{'LSODA-30s / current':>24}"
          f"{'fastest: base/cur, LSODA/cur':>30}")
    for name in runs["current"][0]:
        b = [r[name] for r in runs["baseline"]]
        c = [r[name] for r in runs["current"]]
        long_row = not name.startswith(tuple(CASES))
        scale, unit = (1.0, "s") if long_row else (1e6, "us")
        ratio = [x / y for x, y in zip(b, c, strict=True)]
        yard_ratio = [x / y for x, y in zip(yard, c, strict=True)]
        yard_txt = (f"LSODA x {statistics.median(c) / statistics.median(yard):.0f}" if long_row else
                    f"{statistics.median(yard_ratio):.0f} [{min(yard_ratio):.0f}, {max(yard_ratio):.0f}]")
        # the fastest repetition of each against the fastest of the other: the machine's noise only adds time
        yard_fastest = f"x {min(c) / min(yard):.0f}" if long_row else f"{min(yard) / min(c):.0f}"
        fastest = f"{min(b) / min(c):.2f}, {yard_fastest}"
        print(f"  {name:<44}{_fmt(b, scale, unit):>30}{_fmt(c, scale, unit):>30}"
              f"{statistics.median(ratio):>11.2f} [{min(ratio):.2f}, {max(ratio):.2f}]{yard_txt:>24}{fastest:>30}")


if __name__ == "__main__":
    if "--child" in sys.argv:
        child()
    else:
        main()
