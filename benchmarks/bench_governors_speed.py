"""Governor update times of this tree against a baseline commit, and a fixed LSODA yardstick.

The paper's RG case (``experiments/paper/rg.toml``: T_max = 0.85 N, feedforward
law, 30 s, 149 updates) run with

- the MPC governor, ``decision = "constant"``, ``linearize_at = "reference"``;
- the MPC governor, ``decision = "sequence"``, ``linearize_at = "state"``;
- the Lyapunov ERG (``dsm = "lyapunov"``),

once with this tree and once with the baseline commit (a git worktree, checked
out if absent), each in a child process whose ``PYTHONPATH`` points at its
tree.  The trees alternate, so a drift of the machine's speed hits both alike,
and after each pair the yardstick runs in this process: scipy's
``solve_ivp(method="LSODA", rtol=1e-6)`` over the paper's 30 s feedforward case
(T_max = 5 N, no governor) on a numpy right-hand side frozen from the CasADi
closed loop.  The yardstick never changes, so ``update / LSODA-30s`` compares
runs made on different days or machines.  Each figure is the median over the
repetitions, with the range; ratios are baseline / current per repetition.

Run: ``python benchmarks/bench_governors_speed.py [repeats] [--baseline COMMIT] [--baseline-dir DIR]``.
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
CASES: dict[str, dict[str, object]] = {
    "mpc (constant, reference)": {"governor.kind": "mpc"},
    "mpc (sequence, state)": {"governor.kind": "mpc", "governor.mpc.decision": "sequence",
                              "governor.mpc.linearize_at": "state"},
    "erg (lyapunov)": {"governor.kind": "erg", "governor.erg.dsm": "lyapunov"},
}
"""Case name -> overrides of rg.toml."""


def child() -> None:
    """One repetition of every case in this process's tree; prints {case: mean update [s]} as JSON."""
    import coopctl
    from coopctl.config import apply_overrides, parse_experiment, read_toml
    from coopctl.integrator import warm_up
    from coopctl.metrics import compute_metrics
    from coopctl.simulation import simulate

    warm_up()
    base = read_toml(Path(os.environ["BENCH_TREE"]) / "experiments" / "paper" / "rg.toml")
    out: dict[str, object] = {"tree": str(Path(coopctl.__file__).resolve().parents[1])}
    for name, sets in CASES.items():
        exp = parse_experiment(apply_overrides(base, sets))
        simulate(exp)  # first run: lazy builds (linearizer, OSQP, tables) stay out of the figure
        m = compute_metrics(simulate(exp))
        out[name] = m["governor_update_mean_s"]
    print(json.dumps(out))


def lsoda_yardstick() -> float:
    """Wall time [s] of ``solve_ivp(LSODA, rtol=1e-6)`` over the 30 s feedforward case (T_max = 5 N)."""
    import numpy as np
    from scipy.integrate import solve_ivp

    from coopctl.closed_loop import closed_loop_rhs
    from coopctl.config import load_experiment
    from coopctl.control_laws import controller_vector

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
    args = ap.parse_args(argv)
    base = baseline_tree(args.baseline, args.baseline_dir)
    runs: dict[str, list[dict[str, float]]] = {"baseline": [], "current": []}
    yard: list[float] = []
    lsoda_yardstick()  # first call: CasADi and scipy warm-up
    for _ in range(args.repeats):
        runs["baseline"].append(run_tree(base))
        runs["current"].append(run_tree(ROOT))
        yard.append(lsoda_yardstick())
    print(f"rg.toml, 30 s, mean governor update; median [min, max] over {args.repeats} alternating runs")
    print(f"baseline {args.baseline} at {base}; current {ROOT}")
    print(f"yardstick LSODA-30s (feedforward, T_max = 5 N, rtol 1e-6): {_fmt(yard, 1e3, 'ms')}")
    print(f"  {'governor':<28}{'baseline':>28}{'current':>28}{'baseline/current':>26}{'LSODA-30s / current':>24}")
    for name in CASES:
        b = [r[name] for r in runs["baseline"]]
        c = [r[name] for r in runs["current"]]
        ratio = [x / y for x, y in zip(b, c, strict=True)]
        yard_ratio = [x / y for x, y in zip(yard, c, strict=True)]
        print(f"  {name:<28}{_fmt(b, 1e6, 'us'):>28}{_fmt(c, 1e6, 'us'):>28}"
              f"{statistics.median(ratio):>11.2f} [{min(ratio):.2f}, {max(ratio):.2f}]"
              f"{statistics.median(yard_ratio):>13.0f} [{min(yard_ratio):.0f}, {max(yard_ratio):.0f}]")


if __name__ == "__main__":
    if "--child" in sys.argv:
        child()
    else:
        main()
