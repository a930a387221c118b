"""Robust governors against their nominal versions, and sampled prediction, side by side in one run.

The paper's RG case (``experiments/paper/rg.toml``: T_max = 0.85 N, feedforward
law, desired (0.5 m, 3 pi/4), t_s = 0.2 s, t_h = 15 s) with the true plant at
the nominal point, governed by the nominal bisection RG and by the robust one
over the acceptance box of the robust-governor issue (m_a, m_b, m_s +-20 %,
T_max in [0.68, 1.02] N: 16 vertex scenarios).  The runs alternate, so a
drift of the machine's speed hits both alike; each figure is the median over
the repetitions, with the range.  The sampled rows run the plant's controller
at 0.25 ms with one sample of delay: the nominal bisection RG with its usual
continuous prediction, with ``predict_sampled`` over the first 1 s of each
prediction (the default ``sampled_horizon``), and over the whole 15 s.

Run: ``python benchmarks/bench_robust.py [repeats]``.
"""

from __future__ import annotations

import os
import statistics
import sys

from coopctl.config import apply_overrides, parse_experiment, read_toml
from coopctl.metrics import compute_metrics
from coopctl.native import warm_up
from coopctl.simulation import simulate
from paper_repro import experiments_dir

BOX = {"m_a": [0.08, 0.12], "m_b": [0.024, 0.036], "m_s": [0.8, 1.2], "T_max": [0.68, 1.02]}


def cases() -> dict[str, object]:
    """The experiments compared: name -> Experiment."""
    base = read_toml(experiments_dir() / "paper" / "rg.toml")
    robust = apply_overrides(base, {})
    robust["nominal_model"] = {"T_max": 0.85}  # the governor's belief; the plant stays rg.toml's
    robust["uncertainty"] = {"model": BOX}
    out = {"bisection (nominal)": parse_experiment(base), "bisection (robust, 16)": parse_experiment(robust),
           "bisection (robust, 16, 2 threads)": parse_experiment(robust)}
    sampled = apply_overrides(base, {"disturbances.controller_sample_time": 0.00025,
                                     "disturbances.actuator_delay": 0.00025})
    out["bisection (nominal), sampled plant"] = parse_experiment(sampled)
    out["bisection (nominal, predict_sampled 1 s)"] = parse_experiment(
        apply_overrides(sampled, {"governor.predict_sampled": True}))
    out["bisection (nominal, predict_sampled 15 s)"] = parse_experiment(
        apply_overrides(sampled, {"governor.predict_sampled": True, "governor.sampled_horizon": 0.0,
                                  # the terminal condition needs a continuous rest: this row is the finite horizon's
                                  "governor.terminal_condition": False}))
    for kind in ("erg", "mpc"):
        nominal = apply_overrides(base, {"governor.kind": kind})
        out[f"{kind} (nominal)"] = parse_experiment(nominal)
        nominal["nominal_model"] = {"T_max": 0.85}
        nominal["uncertainty"] = {"model": BOX}
        try:
            out[f"{kind} (robust, 16)"] = parse_experiment(nominal)
        except Exception as exc:  # a governor that refuses [uncertainty] says so
            print(f"{kind} robust: {exc}")
    return out


def main(repeats: int = 5) -> None:
    print(f"one-time build/load of the compiled rollout: {warm_up():.3f} s")
    exps = cases()
    results: dict[str, list[dict]] = {name: [] for name in exps}
    for _ in range(repeats):
        for name, exp in exps.items():
            # the ensemble's threads (COOPCTL_THREADS) are read when the governor is built
            os.environ["COOPCTL_THREADS"] = "2" if "2 threads" in name else "1"
            traj = simulate(exp)
            m = compute_metrics(traj)
            m["_steps_per_update"] = traj.scenario_steps / max(len(traj.updates), 1)
            results[name].append(m)
    print(f"\nrg.toml, true plant nominal; median [min, max] over {repeats} alternating runs")
    print(f"  {'governor':<42}{'mean update':>22}{'max update':>22}{'scenario steps/update':>24}"
          f"{'settles':>10}")
    base = {}
    for name, runs in results.items():
        mean = [m["governor_update_mean_s"] * 1e3 for m in runs]
        mx = [m["governor_update_max_s"] * 1e3 for m in runs]
        med = statistics.median(mean)
        kind = name.split()[0]
        ratio = ""
        if name.endswith("(nominal)"):
            base[kind] = mean
        elif name.endswith("sampled plant"):
            base["sampled"] = mean
        elif "predict_sampled" in name:
            ratios = [a / b for a, b in zip(mean, base["sampled"], strict=True)]
            ratio = (f"  ratio to continuous prediction {statistics.median(ratios):.2f} "
                     f"[{min(ratios):.2f}, {max(ratios):.2f}]")
        elif "robust" in name and kind in base and "bisection" in base:
            ratios = [a / b for a, b in zip(mean, base[kind], strict=True)]
            ratio = f"  ratio robust/nominal {statistics.median(ratios):.2f} [{min(ratios):.2f}, {max(ratios):.2f}]"
        st = runs[0]["settling_time"]
        print(f"  {name:<42}{med:>9.3f} [{min(mean):.3f}, {max(mean):.3f}] ms"
              f"{statistics.median(mx):>9.2f} [{min(mx):.2f}, {max(mx):.2f}] ms"
              f"{runs[0]['_steps_per_update']:>20.0f}{'' if st is None else f'{st:>8.2f} s'}{ratio}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 5)
