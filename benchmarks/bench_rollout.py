"""Benchmarks, side by side in one run (these machines are noisy: compare ratios).

1. The 30 s feedforward case: our compiled stiff-aware rollout against
   ``scipy.integrate.solve_ivp(method="LSODA")`` on a numpy right-hand side of
   the same closed loop (the same CasADi expression, evaluated per call), the
   baseline's rtol chosen so its alpha error against a tight Radau reference is
   no smaller than ours.  Both errors are printed.
2. One 15 s rollout (governor prediction, default step) against one LSODA
   rollout of the same closed loop at equal accuracy.
3. Every governor of ``paper_repro.GOVERNOR_CASES`` on the ``rg`` scenario: mean / max
   update time and rollouts per update.
4. The MPC's two QP solvers side by side on ``experiments/paper/mpc.toml`` (and on its
   ``decision = "sequence"`` variant): OSQP polished to the exact optimum (the default) and DAQP,
   alternating, each repetition the fastest of three runs; the mean update of each, the per-pair
   ratio OSQP / DAQP, and the largest difference of their applied references.

Run: ``python benchmarks/bench_rollout.py [--mpc-only] [--repeats N]``.
"""

from __future__ import annotations

import statistics
import time

import numpy as np
from scipy.integrate import solve_ivp

from coopctl.config import load_experiment
from coopctl.kernel import closed_loop_rhs
from coopctl.metrics import compute_metrics
from coopctl.native import compiled_backend, warm_up
from coopctl.plants.rod.constraints import ConstraintSet
from coopctl.plants.rod.control_laws import controller_vector
from coopctl.plants.rod.model import IA
from coopctl.plants.rod.reference import reference_solution
from coopctl.rollout import Rollout
from coopctl.simulation import simulate
from paper_repro import GOVERNOR_CASES, experiments_dir


def median_time(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def lsoda(exp, t_eval, rtol):
    f = closed_loop_rhs()
    pm, pc, v = exp.model.vector(), controller_vector(exp.controller, exp.model), exp.reference.vector()

    def rhs(_t, s):
        return np.asarray(f(s, v, pm, pc)).ravel()

    return solve_ivp(rhs, (t_eval[0], t_eval[-1]), exp.initial.vector(), method="LSODA", rtol=rtol,
                     atol=rtol * 1e-2, t_eval=t_eval).y.T


def mpc_solvers(repeats: int) -> None:
    """Section 4: OSQP (polished) against DAQP on mpc.toml, alternating in this process."""
    paper = experiments_dir() / "paper"
    variants = {"constant (mpc.toml)": [],
                "sequence, linearized at the state": ["governor.mpc.decision='sequence'",
                                                      "governor.mpc.linearize_at='state'"]}
    print(f"\nthe MPC's QP solvers on mpc.toml, side by side ({repeats} alternating repetitions, each the "
          "fastest of 3 runs)")
    for label, sets in variants.items():
        means: dict[str, list[float]] = {"osqp": [], "daqp": []}
        last = {}
        for _ in range(repeats):
            for solver in means:
                exp = load_experiment(paper / "mpc.toml", [f"governor.mpc.qp_solver='{solver}'", *sets])
                runs = [simulate(exp) for _ in range(3)]
                metrics = [compute_metrics(r) for r in runs]
                means[solver].append(min(m["governor_update_mean_s"] for m in metrics))
                last[solver] = (runs[0], metrics[0])
        ratios = [a / b for a, b in zip(means["osqp"], means["daqp"], strict=True)]
        diff = float(np.max(np.abs(last["osqp"][0].applied - last["daqp"][0].applied)))
        print(f"  {label}")
        for solver, values in means.items():
            m = last[solver][1]
            print(f"    {solver:<5} mean update: median {statistics.median(values) * 1e6:7.1f} us, fastest "
                  f"{min(values) * 1e6:7.1f} us   settling {m['settling_time']} s, min margin "
                  f"{m['min_constraint_margin']:.5f}")
        print(f"    OSQP / DAQP: median {statistics.median(ratios):.2f} [{min(ratios):.2f}, {max(ratios):.2f}], "
              f"fastest / fastest {min(means['osqp']) / min(means['daqp']):.2f}; "
              f"largest |applied OSQP - DAQP| {diff:.1e}")


def main() -> None:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mpc-only", action="store_true", help="run section 4 only")
    parser.add_argument("--repeats", type=int, default=7, help="repetitions of section 4 (default 7)")
    args = parser.parse_args()
    print(f"one-time build/load of the compiled rollout: {warm_up():.3f} s (backend: {compiled_backend()})")
    if args.mpc_only:
        mpc_solvers(args.repeats)
        return
    paper = experiments_dir() / "paper"

    # 1. the 30 s feedforward case
    exp = load_experiment(paper / "feedforward.toml")
    h = exp.simulation.step
    n = int(round(exp.simulation.duration / h))
    t = np.arange(n + 1) * h
    ref = reference_solution(exp, t)
    cset = ConstraintSet.build(exp.constraints, exp.model)
    roll = Rollout(exp.model.vector(), controller_vector(exp.controller, exp.model), cset.vector(), h)
    s0, v = exp.initial.vector(), exp.reference.vector()
    ours = np.vstack([s0, roll.run(s0, v, n, record=True).states])
    err_ours = np.max(np.abs(ours[:, IA] - ref[:, IA]))
    t_ours = median_time(lambda: roll.run(s0, v, n, record=True), 50)
    # loosest rtol whose error is still no smaller than ours... i.e. pick the
    # tightest that is not more accurate than ours, so the baseline is not handicapped
    chosen = None
    for rtol in (1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9):
        err = np.max(np.abs(lsoda(exp, t, rtol)[:, IA] - ref[:, IA]))
        if err >= err_ours:
            chosen = (rtol, err)
        else:
            break
    if chosen is None:
        chosen = (1e-4, np.max(np.abs(lsoda(exp, t, 1e-4)[:, IA] - ref[:, IA])))
    rtol, err_base = chosen
    t_base = median_time(lambda: lsoda(exp, t, rtol), 5)
    print("\n30 s feedforward case")
    print(f"  ours   : {t_ours * 1e3:8.3f} ms   max |alpha err| = {err_ours:.2e} rad  (step {h * 1e3:g} ms)")
    print(f"  LSODA  : {t_base * 1e3:8.3f} ms   max |alpha err| = {err_base:.2e} rad  (rtol {rtol:g})")
    print(f"  speed-up: {t_base / t_ours:.1f}x")

    # 2. one 15 s governor rollout
    rg = load_experiment(paper / "rg.toml")
    hp = rg.governor.prediction_step
    n15 = int(round(15.0 / hp))
    cset = ConstraintSet.build(rg.constraints, rg.model)
    pred = Rollout(rg.model.vector(), controller_vector(rg.controller, rg.model), cset.vector(), hp)
    s0, v = rg.initial.vector(), np.array([0.4, 2.2])
    t15 = np.arange(n15 + 1) * hp
    exp15 = load_experiment(paper / "rg.toml", ["reference.x=0.4", "reference.alpha=2.2", "simulation.duration=15.0"])
    ref15 = reference_solution(exp15, t15)
    out15 = np.vstack([s0, pred.run(s0, v, n15, record=True).states])
    e15 = np.max(np.abs(out15[:, IA] - ref15[:, IA]))
    t_roll = median_time(lambda: pred.run(s0, v, n15), 200)
    chosen = (1e-4, None)
    for rtol in (1e-4, 1e-5, 1e-6, 1e-7, 1e-8):
        err = np.max(np.abs(lsoda(exp15, t15, rtol)[:, IA] - ref15[:, IA]))
        if err >= e15:
            chosen = (rtol, err)
        else:
            break
    t_l15 = median_time(lambda: lsoda(exp15, t15, chosen[0]), 5)
    print("\none 15 s rollout (prediction step %g ms)" % (hp * 1e3))
    print(f"  ours   : {t_roll * 1e3:8.3f} ms   max |alpha err| = {e15:.2e} rad")
    print(f"  LSODA  : {t_l15 * 1e3:8.3f} ms   (rtol {chosen[0]:g}, err {chosen[1]})")
    print(f"  speed-up: {t_l15 / t_roll:.1f}x")

    # 3. every governor on the rg scenario, side by side (best of 5 runs each)
    print("\ngovernors on the rg scenario (best of 5 runs each)")
    print(f"  {'case':<16}{'mean update':>14}{'max update':>13}{'rollouts mean/max':>19}{'whole run':>11}")
    for case in GOVERNOR_CASES:
        exp = load_experiment(paper / f"{case}.toml")
        runs = [compute_metrics(simulate(exp)) for _ in range(5)]
        best = min(runs, key=lambda m: m["governor_update_mean_s"])
        mean_us, max_us = best["governor_update_mean_s"] * 1e6, best["governor_update_max_s"] * 1e6
        print(f"  {case:<16}{mean_us:>11.1f} us{max_us:>10.1f} us"
              f"{best['governor_rollouts_mean']:>13.2f} / {best['governor_rollouts_max']:<3}"
              f"{min(m['wall_s'] for m in runs):>9.3f} s")

    mpc_solvers(args.repeats)


if __name__ == "__main__":
    main()
