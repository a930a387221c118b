"""The O-infinity governor beside the bisection RG on the linear benchmark, in one run.

For ``experiments/linear/oinf.toml`` and ``bisection.toml`` (the double integrator, matched conditions):

1. Builds O-infinity ``REPEAT`` times with its warm-started HiGHS model and, beside it, once with a fresh
   :func:`scipy.optimize.linprog` (HiGHS too) per redundancy test, the plain scipy alternative: the same
   algorithm (``governors/oinf.py``), only the LP calls differ.  Prints the build times and checks that both
   give the same rows.
2. Simulates both experiments ``REPEAT`` times, alternating, and prints each governor's mean and worst update
   time and its mean over the updates that moved the reference (0 < c < 1 or c = 1 from afar: every update
   that was not at the target), with the ratio.

Run: ``python benchmarks/bench_oinf.py`` (``PYTHONPATH=.`` first when another checkout is installed).
"""

from __future__ import annotations

import statistics
import time

import numpy as np
from scipy.optimize import linprog

import governors.oinf as oinf
from coopctl.config import load_experiment
from coopctl.simulation import build_governor, simulate
from paper_repro import experiments_dir

REPEAT = 5


class _FreshLinprog(oinf._Polytope):
    """The same polytope, each redundancy test a fresh ``scipy.optimize.linprog`` over its rows."""

    def implies(self, row, bound, without=None):
        if not self.q:
            return False
        keep = [i for i in range(len(self.q)) if i != without and np.isfinite(self.q[i])]
        res = linprog(-np.asarray(row), A_ub=np.array(self.P)[keep], b_ub=np.array(self.q)[keep],
                      bounds=(None, None), method="highs")
        if res.status == 3:
            return False
        if res.status != 0:
            raise RuntimeError(f"linprog stopped: {res.message}")
        return -res.fun <= bound + oinf.LP_TOLERANCE


def _build(exp) -> tuple[float, oinf.OinfSet]:
    t0 = time.perf_counter()
    gov = build_governor(exp)
    return time.perf_counter() - t0, gov.set


def main() -> None:
    folder = experiments_dir() / "linear"
    exp_o, exp_b = load_experiment(folder / "oinf.toml"), load_experiment(folder / "bisection.toml")
    builds = [_build(exp_o) for _ in range(REPEAT)]
    warm, sets = [b[0] for b in builds], [b[1] for b in builds]
    plain = oinf._Polytope
    oinf._Polytope = _FreshLinprog
    try:
        t_fresh, fresh = _build(exp_o)
    finally:
        oinf._Polytope = plain
    same = (fresh.index == sets[0].index and fresh.P.shape == sets[0].P.shape
            and np.allclose(fresh.P, sets[0].P) and np.allclose(fresh.q, sets[0].q))
    print(f"O-infinity: index {sets[0].index} steps, {len(sets[0].q)} rows of {sets[0].generated} generated")
    print(f"  build, one warm-started HiGHS model: median {statistics.median(warm):.2f} s over {REPEAT}")
    print(f"  build, a fresh scipy linprog per LP:  {t_fresh:.2f} s (x{t_fresh / statistics.median(warm):.1f}); "
          f"same rows: {same}")
    times = {"oinf": [], "bisection": []}
    for _ in range(REPEAT):
        for name, exp in (("oinf", exp_o), ("bisection", exp_b)):
            traj = simulate(exp)
            times[name] += [(u.time_s, u.status != "at_target") for u in traj.updates]
    print(f"updates over {REPEAT} runs of {exp_o.simulation.duration:g} s each (alternating):")
    rows = {}
    for name, ts in times.items():
        all_t = [t for t, _ in ts]
        moved = [t for t, m in ts if m]
        rows[name] = statistics.fmean(moved)
        print(f"  {name:9s}: mean {statistics.fmean(all_t) * 1e6:7.2f} us, max {max(all_t) * 1e6:7.1f} us, "
              f"mean of the {len(moved)} not at the target {rows[name] * 1e6:7.2f} us")
    print(f"  bisection / oinf per update not at the target: {rows['bisection'] / rows['oinf']:.1f}x")


if __name__ == "__main__":
    main()
