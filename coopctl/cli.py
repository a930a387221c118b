"""Command line.

``coopctl run EXPERIMENT.toml --out DIR [--set section.key=value ...]`` simulates;
``coopctl analyze EXPERIMENT.toml --out DIR`` writes the stability analysis;
``coopctl sweep EXPERIMENT.toml --out DIR [--jobs N] [--executor dask --scheduler ADDR]`` runs a grid;
``coopctl animate DIR`` writes an animated GIF of a run;
``coopctl export EXPERIMENT.toml --out DIR`` writes the bisection governor as a standalone C99 library.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from .spec import ConfigError

__all__ = ["main"]


def _progress_bar(desc: str):
    from tqdm import tqdm

    bar = tqdm(total=100, desc=desc, unit="%", leave=False, disable=not sys.stderr.isatty())

    def update(fraction: float) -> None:
        bar.n = round(100 * fraction)
        bar.refresh()

    return bar, update


def _warn_unstable_sampling(exp) -> None:
    """One warning line when the sampled controller is linearly unstable; the run still goes on."""
    from .analysis import sampled_loop_check

    check = sampled_loop_check(exp)
    if check is None or check["stable"]:
        return
    lim = check["max_stable_sample_time_s"]

    def ms(t: float | None) -> str:
        return "none" if t is None else f"{1e3 * t:.3g} ms"

    print(f"coopctl: warning: the sampled loop is linearly unstable ({check['loop']}, spectral radius "
          f"{check['spectral_radius']:.3g} at controller_sample_time = {ms(check['sample_time_s'])} with "
          f"{check['delay_samples']} samples of delay); largest stable sample time {ms(lim['no_delay'])} "
          f"without delay, {ms(lim['one_sample_delay'])} with one sample of delay", file=sys.stderr)


def _cmd_run(args: argparse.Namespace) -> int:
    from governors import GovernorError

    from .config import load_experiment
    from .results import write_run
    from .simulation import simulate

    exp = load_experiment(args.experiment, args.set or ())
    _warn_unstable_sampling(exp)
    bar, update = _progress_bar(exp.title or str(args.experiment))
    try:
        traj = simulate(exp, progress=update)
    except GovernorError as exc:
        bar.close()
        print(f"coopctl: governor error: {exc}", file=sys.stderr)
        return 2
    bar.close()
    m = write_run(traj, args.out)
    print(f"wrote {args.out}: ISE/IAE = {m['ise_alpha']:.4f}/{m['iae_alpha']:.4f}, "
          f"max alpha = {m['max_alpha']:.4f} rad, fell = {m['fell']}, violated = {m['violated']}, "
          f"constraint_violated = {m['constraint_violated']}")
    return 0


def _cmd_analyze(args: argparse.Namespace) -> int:
    from .config import load_experiment
    from .results import write_analysis

    exp = load_experiment(args.experiment, args.set or ())
    r = write_analysis(exp, args.out)
    print(f"wrote {args.out}: gamma_in = {r['gamma_in']:.4g}, gamma_out (linearized) = "
          f"{r['gamma_out_linearized']:.4g}, gamma_out (bound) = {r['gamma_out_bound']:.4g}; small gain holds: "
          f"linearized {r['small_gain_holds_linearized']}, bound {r['small_gain_holds_bound']}")
    lim, dm = r["max_stable_sample_time_s"], r["delay_margin_s"]

    def ms(t: float | None) -> str:
        return "null" if t is None else f"{1e3 * t:.3g} ms"

    cl = r["sampled"]["closed_loop"]
    here = ("continuous controller" if cl["stable"] is None else
            f"at the experiment's sampling: spectral radius {cl['spectral_radius']:.4g}, stable {cl['stable']}")
    print(f"sampled loop: largest stable sample time {ms(lim['no_delay'])} ({ms(lim['one_sample_delay'])} with one "
          f"sample of delay), delay margin inner {ms(dm['inner'])}, outer {ms(dm['outer'])}; {here}")
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from .config import apply_overrides, read_toml
    from .sweep import parse_sweep, run_sweep, write_outputs

    data = apply_overrides(read_toml(args.experiment), args.set or ())
    spec = parse_sweep(data)  # the whole [sweep] (plot included) is checked before any point runs
    rows = run_sweep(spec, args.out, jobs=args.jobs, executor=args.executor, scheduler=args.scheduler,
                     yes=args.yes, retry_failed=args.retry_failed, wait=not args.no_wait)
    failed = write_outputs(spec, rows, args.out, data.get("title", ""))
    print(f"wrote {args.out}: {len(rows)} points ({len(rows.computed)} computed, {rows.reused} reused, "
          f"{failed} failed), table.csv" + (", figure.png" if spec.plot else ""))
    if failed:
        print(f"coopctl: {failed} of {len(rows)} points failed (their errors are in table.csv); "
              "--retry-failed recomputes them", file=sys.stderr)
        return 1
    return 0


def _cmd_animate(args: argparse.Namespace) -> int:
    from .animation import animate_run

    path = animate_run(args.run, fps=args.fps, speed=args.speed)
    print(f"wrote {path}")
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from .config import load_experiment
    from .export import export_experiment

    exp = load_experiment(args.experiment, args.set or ())
    res = export_experiment(exp, args.out, source=str(args.experiment))
    w = res.worst
    print(f"wrote {args.out}: {len(res.files)} files (coopgov.h, coopgov.c, coopgov_model.c, coopgov_table.c, "
          f"main.c, Makefile, README.md, simulink/sfun_coopgov.c, the S-function not compiled); worst case per "
          f"update {w.rollouts} rollouts x {w.horizon_steps} steps x {w.evals_per_step} step evaluations "
          f"= {w.step_evals}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``coopctl`` command."""
    parser = argparse.ArgumentParser(prog="coopctl", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="simulate one experiment file")
    run.add_argument("experiment", help="experiment TOML file")
    run.add_argument("--out", required=True, help="output folder")
    run.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                     help="override a key (value parsed as TOML, else a string); repeatable")
    run.set_defaults(func=_cmd_run)
    ana = sub.add_parser("analyze", help="stability analysis at the experiment's reference")
    ana.add_argument("experiment", help="experiment TOML file")
    ana.add_argument("--out", required=True, help="output folder")
    ana.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help="override a key; repeatable")
    ana.set_defaults(func=_cmd_analyze)
    sw = sub.add_parser("sweep", help="run the [sweep] grid of an experiment file (parallel, resumable)")
    sw.add_argument("experiment", help="experiment TOML file with a [sweep] section")
    sw.add_argument("--out", required=True, help="output folder (re-running it resumes)")
    sw.add_argument("--jobs", type=int, default=None, help="worker processes (default: all CPUs)")
    sw.add_argument("--executor", default="process", choices=("process", "serial", "dask"))
    sw.add_argument("--scheduler", default=None, help="Dask scheduler address, with --executor dask")
    sw.add_argument("--yes", action="store_true", help="allow a grid larger than sweep.max_points")
    sw.add_argument("--retry-failed", action="store_true", help="recompute the points that failed before")
    sw.add_argument("--no-wait", action="store_true",
                    help="if another sweep is writing into --out, stop (exit 2) instead of waiting for it")
    sw.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help="override a key; repeatable")
    sw.set_defaults(func=_cmd_sweep)
    an = sub.add_parser("animate", help="write animation.gif of a run folder (from trajectory.csv)")
    an.add_argument("run", help="a folder written by 'coopctl run'")
    an.add_argument("--fps", type=int, default=20)
    an.add_argument("--speed", type=float, default=2.0, help="simulated seconds per wall second")
    an.set_defaults(func=_cmd_animate)
    ex = sub.add_parser("export", help="write the experiment's bisection governor as a standalone C99 library")
    ex.add_argument("experiment", help="experiment TOML file (governor.kind = 'bisection')")
    ex.add_argument("--out", required=True, help="output folder")
    ex.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help="override a key; repeatable")
    ex.set_defaults(func=_cmd_export)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code (2 for bad input, printed without a traceback)."""
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"coopctl: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
