"""The exported C governors beside the library's governors, in one run (``coopctl export``).

For ``experiments/paper/rg.toml`` (bisection) and ``erg_trajectory.toml`` (trajectory ERG):

1. Exports the case and compiles it with the strict flags.
2. Simulates the case ``REPEAT`` times with each governor, alternating, and
   prints the mean and worst update time, the mean per active update (at least
   one rollout) and the rollouts; the C governor is called through ctypes, so
   its times include the call (the ``at_target`` updates, which run nothing,
   show that floor).  Checks that both gave the same applied references.
3. Times one full admissible rollout in C to give the cost of one step
   evaluation, and from it the header's worst case (``COOPGOV_MAX_STEP_EVALS``)
   in time.

Run: ``python benchmarks/bench_export.py`` (``PYTHONPATH=.`` first when another checkout is installed).
"""

from __future__ import annotations

import ctypes
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from coopctl.config import load_experiment
from coopctl.export import ExportedGovernor, compile_export, export_experiment
from coopctl.simulation import build_context, build_governor, simulate
from paper_repro import experiments_dir

REPEAT = 5


def _stats(updates: list[tuple]) -> dict[str, float]:
    times = [u[1] for u in updates]
    active = [u[1] for u in updates if u[2] > 0]
    idle = [u[1] for u in updates if u[2] == 0]
    return {"mean": statistics.fmean(times), "max": max(times), "active": statistics.fmean(active),
            "idle": statistics.fmean(idle) if idle else None, "n": len(times), "n_active": len(active),
            "rollouts": sum(u[2] for u in updates)}


def bench_case(case: str) -> None:
    """Print the side-by-side timings of one paper case."""
    # the case as it is (the terminal condition on, the default search): the export runs the library's C
    exp = load_experiment(experiments_dir() / "paper" / f"{case}.toml")
    with tempfile.TemporaryDirectory() as tmp:
        res = export_experiment(exp, Path(tmp) / case, f"experiments/paper/{case}.toml")
        built = compile_export(res.out)
        py_updates, c_updates, same, most = [], [], True, 0
        for _ in range(REPEAT):
            py = simulate(exp, governor=build_governor(exp))
            gov = ExportedGovernor(built.library, build_context(exp))
            c = simulate(exp, governor=gov)
            most = max(most, *(rollouts for rollouts, _, _ in gov.work))
            py_updates += py.updates
            c_updates += c.updates
            same &= bool(np.array_equal(py.applied, c.applied))
        p, q = _stats(py_updates), _stats(c_updates)
        print(f"\n{case}.toml ({exp.governor.kind}), {REPEAT} runs x {p['n'] // REPEAT} updates each "
              f"({p['n_active'] // REPEAT} active); applied references bit-identical: {same}")
        print(f"{'':10s} {'mean':>10s} {'worst':>10s} {'active':>10s} {'idle':>10s} {'rollouts/run':>13s}")
        for name, st in (("library", p), ("C (ctypes)", q)):
            idle = f"{st['idle'] * 1e6:8.2f}us" if st["idle"] is not None else f"{'(none)':>10s}"
            print(f"{name:10s} {st['mean'] * 1e3:8.4f}ms {st['max'] * 1e3:8.4f}ms {st['active'] * 1e3:8.4f}ms "
                  f"{idle} {st['rollouts'] / REPEAT:13.1f}")
        print(f"C / library: mean {q['mean'] / p['mean']:.2f}x, active {q['active'] / p['active']:.2f}x, "
              f"worst {q['max'] / p['max']:.2f}x (the acceptance: mean at most 1.2x)")

        # one full rollout in C: the cost of a step evaluation
        lib = ctypes.CDLL(str(built.library))
        dp = ctypes.POINTER(ctypes.c_double)
        lib.coopgov_state_size.restype = ctypes.c_size_t
        lib.coopgov_admissible.argtypes = [ctypes.c_void_p, dp, dp, dp, ctypes.POINTER(ctypes.c_long)]
        lib.coopgov_init.argtypes = [ctypes.c_void_p, ctypes.c_void_p, dp, dp]
        state = ctypes.create_string_buffer(int(lib.coopgov_state_size()))
        s0 = np.ascontiguousarray(exp.initial.vector())
        v0 = np.empty(2)
        lib.coopgov_init(state, None, s0.ctypes.data_as(dp), v0.ctypes.data_as(dp))
        steps = ctypes.c_long()
        times = []
        for _ in range(20):
            t0 = time.perf_counter()
            lib.coopgov_admissible(state, s0.ctypes.data_as(dp), v0.ctypes.data_as(dp), None, ctypes.byref(steps))
            times.append(time.perf_counter() - t0)
        per_step = statistics.median(times) / steps.value
        w = res.worst
        print(f"one rollout: {steps.value} steps in {statistics.median(times) * 1e3:.3f} ms "
              f"({per_step * 1e6:.3f} us per step, no substep redo)")
        print(f"header worst case: {w.rollouts} rollouts x {w.horizon_steps} steps x {w.evals_per_step} evaluations "
              f"= {w.step_evals} step evaluations, about {w.step_evals * per_step * 1e3:.1f} ms at that rate "
              f"(governor period {exp.governor.period:g} s); most rollouts in one update observed: "
              f"{most} of the bound's {w.rollouts}")


def main() -> None:
    """Both exported paper cases."""
    for case in ("rg", "erg_trajectory"):
        bench_case(case)


if __name__ == "__main__":
    main()
