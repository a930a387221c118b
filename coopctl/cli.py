"""Command line.

``coopctl run EXPERIMENT.toml --out DIR [--set section.key=value ...]`` simulates;
``coopctl analyze EXPERIMENT.toml --out DIR`` writes the stability analysis;
``coopctl sweep EXPERIMENT.toml --out DIR [--jobs N] [--executor dask --scheduler ADDR]`` runs a grid;
``coopctl animate DIR`` writes an animated GIF of a run;
``coopctl export EXPERIMENT.toml --out DIR`` writes the governor (the bisection RG, or the ERG with the
trajectory DSM) as a standalone C99 library;
``coopctl --version`` prints the installed version.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Mapping, Sequence
from typing import NoReturn

from .spec import ConfigError

__all__ = ["main"]


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (``coopctl: error: ...``), exit code 2."""

    def error(self, message: str) -> NoReturn:
        where = self.prog.partition(" ")[2]  # the subcommand, if any
        prefix = f"{where}: " if where else ""
        self.exit(2, f"coopctl: error: {prefix}{' '.join(message.split())}\n")


def _positive_int(text: str) -> int:
    """An argparse type: a whole number >= 1 (its message follows ``argument --flag:``)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number; allowed >= 1") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} is out of range; allowed a whole number >= 1")
    return value


def _speed(text: str) -> float:
    """An argparse type: a finite number in (0, MAX_SPEED]."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number; allowed (0, {MAX_SPEED:g}]") from None
    if not (0 < value <= MAX_SPEED):  # also false for nan
        raise argparse.ArgumentTypeError(f"{value:g} is out of range; allowed (0, {MAX_SPEED:g}]")
    return value


def _fps(text: str) -> int:
    """An argparse type: whole frames per second in [1, MAX_FPS]."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number; allowed 1 to {MAX_FPS}") from None
    if not 1 <= value <= MAX_FPS:
        raise argparse.ArgumentTypeError(f"{value} is out of range; allowed 1 to {MAX_FPS} "
                                         "(a GIF's frame delay is counted in hundredths of a second)")
    return value


MAX_FPS = 100
MAX_SPEED = 1000.0


def _warn(text: str) -> None:
    print(f"coopctl: warning: {text}", file=sys.stderr)


def _warn_ignored_sweep(path: str, command: str) -> None:
    """A ``[sweep]`` section is ignored by ``run`` and ``analyze`` (they use the base experiment): say so."""
    from .config import read_toml

    if "sweep" in read_toml(path):
        _warn(f"{path} has a [sweep] section: '{command}' ignores it and uses the base experiment "
              "(use 'coopctl sweep' to run the grid)")


def _progress_bar(desc: str):
    from tqdm import tqdm

    bar = tqdm(total=100, desc=desc, unit="%", leave=False, disable=not sys.stderr.isatty())

    def update(fraction: float) -> None:
        bar.n = round(100 * fraction)
        bar.refresh()

    return bar, update


def _warn_unstable_sampling(exp) -> None:
    """One warning line when the sampled controller is linearly unstable; the run still goes on."""
    if not exp.disturbances.sampled:
        return  # without importing the analysis (python-control: about 1 s)
    skipped = exp.disturbances.delay_too_long("the sampled-loop check")
    if skipped:
        _warn(f"sampled-loop check skipped: {skipped}")
        return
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


def _experiment_data(args: argparse.Namespace) -> dict:
    """The experiment file's data with its ``--set`` overrides and ``--plugin-path`` folders.

    ``--plugin-path`` folders (relative: to the current directory) come after the file's own
    ``governor.plugin_path`` (relative: to the file's folder).
    """
    import os

    from .config import apply_overrides, read_experiment_data

    data = apply_overrides(read_experiment_data(args.experiment), args.set or ())
    folders = getattr(args, "plugin_path", None) or ()
    for folder in folders:
        if not os.path.isdir(folder):
            raise ConfigError(f"--plugin-path {folder}: not a folder; allowed an existing folder of plug-in modules")
    if folders:
        gov = data.setdefault("governor", {})
        if not isinstance(gov, dict):
            raise ConfigError("[governor] must be a table")
        given = gov.get("plugin_path", [])
        if not isinstance(given, list):
            raise ConfigError(f"governor.plugin_path = {given!r}: expected a list of folders")
        gov["plugin_path"] = [*given, *(os.path.abspath(f) for f in folders)]
    return data


def _load(args: argparse.Namespace):
    """The experiment of a command's arguments (see :func:`_experiment_data`)."""
    from .config import parse_experiment

    return parse_experiment(_experiment_data(args))


def _cmd_run(args: argparse.Namespace) -> int:
    from .outdir import OutputFolder, staged_output

    exp = _load(args)
    out = OutputFolder(args.out, "run")
    out.check()  # before the simulation: a bad --out must not cost a run
    from governors import GovernorError

    from .results import write_run
    from .simulation import simulate

    with staged_output(out, "run") as stage:
        bar, update = _progress_bar(exp.title or str(args.experiment))
        try:
            traj = simulate(exp, progress=update)
        except GovernorError as exc:
            raise ConfigError(f"governor error: {' '.join(str(exc).split())}") from None
        finally:
            bar.close()
        m = write_run(traj, stage)
    # warnings only once the run succeeded: a failed command's stderr stays one line
    _warn_unstable_sampling(exp)
    _warn_ignored_sweep(args.experiment, "run")
    _warn_if_governor_held(traj)
    print(f"wrote {args.out}: {_summary(m)}")
    return 0


def _summary(m: Mapping) -> str:
    """The run's one-line summary: ISE/IAE, max alpha, settling, fall, violations and success."""
    settle = "never" if m["settling_time"] is None else f"{m['settling_time']:.3f} s"
    fell = f"at t = {m['fall_time']:.3f} s" if m.get("fall_time") is not None else "no"
    return (f"ISE/IAE = {m['ise_alpha']:.4f}/{m['iae_alpha']:.4f}, max alpha = {m['max_alpha']:.4f} rad, "
            f"settling time = {settle}, fell = {fell}, violated = {m['violated']}, "
            f"constraint_violated = {m['constraint_violated']}, success = {m['success']}")


def _warn_if_governor_held(traj) -> None:
    """A governor that never moves the applied reference toward a different desired one ran
    correctly but did nothing: say so, since exit 0 alone reads as success."""
    import numpy as np

    exp = traj.experiment
    v0 = traj.applied[0]
    if exp.governor.kind == "none" or not np.all(traj.applied == v0) or np.allclose(v0, traj.desired):
        return
    hint = ""
    opts = exp.governor.options.get(exp.governor.kind)
    if exp.governor.kind == "bisection" and opts is not None:
        step = float(np.max(np.abs(traj.desired - v0))) * opts.tolerance
        hint = (f"; its smallest step is governor.bisection.tolerance = {opts.tolerance:g} of the distance "
                f"({step:.3g})")
    _warn(f"governor.kind = {exp.governor.kind!r} held the applied reference at its start "
          f"(x, alpha) = ({v0[0]:.4g}, {v0[1]:.4g}) for the whole run: no step toward reference "
          f"({traj.desired[0]:.4g}, {traj.desired[1]:.4g}) was admissible{hint}; bring reference.x / "
          "reference.alpha closer to the initial state")


def _cmd_analyze(args: argparse.Namespace) -> int:
    from .outdir import OutputFolder, staged_output

    exp = _load(args)
    # refused before anything slow is imported or computed: the analysis' cost grows as the cube of the delay
    too_long = exp.disturbances.delay_too_long("coopctl analyze")
    if too_long:
        raise ConfigError(too_long)
    out = OutputFolder(args.out, "analyze")
    out.check()
    from tqdm import tqdm

    # every step that can take a second shows on a terminal: the import of python-control (about 2 s),
    # the sampled loop's searches (0.5-2 s), the figures
    bar = tqdm(total=1 + _analysis_step_count(), desc="analyze: importing python-control", unit="step",
               leave=False, disable=not sys.stderr.isatty())

    def step(name: str) -> None:
        bar.update(1)
        bar.set_description(f"analyze: {name}")

    try:
        from .results import write_analysis

        with staged_output(out, "analyze") as stage:
            r = write_analysis(exp, stage, progress=step)
    finally:
        bar.close()
    _warn_ignored_sweep(args.experiment, "analyze")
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


def _analysis_step_count() -> int:
    from .results import ANALYSIS_STEPS

    return len(ANALYSIS_STEPS)


MAX_SWEEP_POINTS = 100_000
"""Most points of any sweep, even with --yes: the sweep holds every point's data in memory."""


def sweep_size(data: Mapping[str, object]) -> int:
    """The number of points of a ``[sweep]`` section, counted from the raw table (no value list
    and no cartesian product is built), so that a huge grid is refused before it takes memory.

    Entries this count cannot read are counted as one point and left to
    :func:`coopctl.sweep.parse_sweep` to reject with its own message.

    Raises
    ------
    ConfigError
        A ``linspace`` whose count is not a whole number >= 1.
    """
    table = data.get("sweep")
    if not isinstance(table, dict):
        return 0
    total = 1
    grid = table.get("grid", {})
    for key, spec in (grid.items() if isinstance(grid, dict) else ()):
        n = 1
        if isinstance(spec, list):
            n = len(spec)
        elif isinstance(spec, dict) and isinstance(spec.get("linspace"), list) and len(spec["linspace"]) == 3:
            n = spec["linspace"][2]
            if isinstance(n, bool) or not isinstance(n, int) or n < 1:
                raise ConfigError(f"sweep.grid.{key}.linspace = {spec['linspace']!r}: the count n must be "
                                  "a whole number >= 1")
        total *= max(n, 1)
    cases = table.get("cases")
    if isinstance(cases, list):
        total *= max(len(cases), 1)
    return total


def _check_sweep_size(data: Mapping[str, object], yes: bool) -> None:
    """Refuse a sweep above the hard cap, or above ``sweep.max_points`` without ``--yes``, from the
    raw counts (before :func:`coopctl.sweep.parse_sweep` builds any value list)."""
    n = sweep_size(data)
    table = data.get("sweep")
    limit = table.get("max_points", 5000) if isinstance(table, dict) else 5000
    if isinstance(limit, bool) or not isinstance(limit, int) or limit < 1:
        limit = None  # parse_sweep rejects it with its own message
    if n > MAX_SWEEP_POINTS:
        raise ConfigError(f"the sweep grid has {n} points (product of the sweep.grid sizes and sweep.cases), "
                          f"above the {MAX_SWEEP_POINTS} any sweep may have, even with --yes; split it")
    if limit is not None and n > limit and not yes:
        raise ConfigError(f"the sweep has {n} points, more than sweep.max_points = {limit}; "
                          "pass --yes to run it anyway")


def _cmd_sweep(args: argparse.Namespace) -> int:
    import shutil
    from pathlib import Path

    from .outdir import check_writable_folder
    from .sweep import parse_sweep, run_sweep, write_outputs

    data = _experiment_data(args)
    _check_sweep_size(data, args.yes)  # before parse_sweep builds the value lists
    if args.executor != "dask" and args.scheduler is not None:
        raise ConfigError("--scheduler: allowed only with --executor dask")
    if args.executor == "dask":
        import importlib.util

        if args.scheduler is None:
            raise ConfigError("--executor dask needs --scheduler ADDRESS (e.g. tcp://127.0.0.1:8786)")
        if importlib.util.find_spec("distributed") is None:
            raise ConfigError("--executor dask needs the 'dask' extra: pip install 'coopctl[dask]'")
    check_writable_folder(args.out)
    out = Path(args.out)
    created = not out.exists()
    try:
        spec = parse_sweep(data)  # the whole [sweep] (plot included) is checked before any point runs
        rows = run_sweep(spec, args.out, jobs=args.jobs, executor=args.executor, scheduler=args.scheduler,
                         yes=args.yes, retry_failed=args.retry_failed, wait=not args.no_wait)
    except ConfigError:
        # a refused sweep leaves no folder behind, unless points already ran (a resumable cache)
        if created and out.is_dir() and not any(out.glob("points/*.json")):
            shutil.rmtree(out, ignore_errors=True)
        raise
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

    path = animate_run(args.run, fps=args.fps, speed=args.speed, progress=True)
    print(f"wrote {path}")
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from .export import export_experiment
    from .outdir import check_writable_folder

    exp = _load(args)
    # export writes into --out on purpose (e.g. a firmware tree): checked before the work, not staged
    check_writable_folder(args.out)
    res = export_experiment(exp, args.out, source=str(args.experiment))
    w = res.worst
    print(f"wrote {args.out}: {len(res.files)} files (coopgov.h, coopgov.c, coopgov_model.c, coopgov_table.c, "
          f"main.c, Makefile, README.md, simulink/sfun_coopgov.c, the S-function not compiled); worst case per "
          f"update {w.rollouts} rollouts x {w.horizon_steps} steps x {w.evals_per_step} step evaluations "
          f"= {w.step_evals}")
    return 0


def _plugin_path_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--plugin-path", action="append", metavar="DIR",
                        help="folder searched for a 'module:Class' governor.kind (never the current directory "
                             "implicitly); repeatable")


def _experiment_command(sub: argparse._SubParsersAction, name: str, help_text: str,
                        experiment_help: str) -> argparse.ArgumentParser:
    """A subcommand taking an experiment file, ``--out``, ``--set`` and ``--plugin-path``."""
    cmd = sub.add_parser(name, help=help_text, description=help_text)
    cmd.add_argument("experiment", help=experiment_help)
    cmd.add_argument("--out", required=True, help="output folder")
    cmd.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help="override a key; repeatable")
    _plugin_path_argument(cmd)
    return cmd


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``coopctl`` command."""
    from . import __version__

    parser = _Parser(prog="coopctl", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"coopctl {__version__}",
                        help="print the installed version (the package's metadata) and exit")
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="simulate one experiment file")
    run.add_argument("experiment", help="experiment TOML file")
    run.add_argument("--out", required=True, help="output folder")
    run.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                     help="override a key (value parsed as TOML, else a string); repeatable")
    _plugin_path_argument(run)
    run.set_defaults(func=_cmd_run)
    ana = _experiment_command(sub, "analyze", "stability analysis at the experiment's reference",
                              "experiment TOML file")
    ana.set_defaults(func=_cmd_analyze)
    sw = sub.add_parser("sweep", help="run the [sweep] grid of an experiment file (parallel, resumable)")
    sw.add_argument("experiment", help="experiment TOML file with a [sweep] section")
    sw.add_argument("--out", required=True, help="output folder (re-running it resumes)")
    sw.add_argument("--jobs", type=_positive_int, default=None,
                    help="worker processes, >= 1 (default: all CPUs)")
    sw.add_argument("--executor", default="process", choices=("process", "serial", "dask"))
    sw.add_argument("--scheduler", default=None, help="Dask scheduler address, with --executor dask")
    sw.add_argument("--yes", action="store_true", help="allow a grid larger than sweep.max_points")
    sw.add_argument("--retry-failed", action="store_true", help="recompute the points that failed before")
    sw.add_argument("--no-wait", action="store_true",
                    help="if another sweep is writing into --out, stop (exit 2) instead of waiting for it")
    sw.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help="override a key; repeatable")
    _plugin_path_argument(sw)
    sw.set_defaults(func=_cmd_sweep)
    an = sub.add_parser("animate", help="write animation.gif of a run folder (from trajectory.csv)")
    an.add_argument("run", help="a folder written by 'coopctl run'")
    an.add_argument("--fps", type=_fps, default=20, help=f"frames per second, 1 to {MAX_FPS}")
    an.add_argument("--speed", type=_speed, default=2.0,
                    help=f"simulated seconds per wall second, in (0, {MAX_SPEED:g}]")
    an.set_defaults(func=_cmd_animate)
    ex = _experiment_command(sub, "export", "write the experiment's governor (bisection RG, or ERG with the "
                             "trajectory DSM) as a standalone C99 library",
                             "experiment TOML file (governor.kind = 'bisection', or 'erg' with "
                             "governor.erg.dsm = 'trajectory')")
    ex.set_defaults(func=_cmd_export)
    return parser


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """``warnings.showwarning`` for the command line: one ``coopctl: warning: ...`` line on stderr."""
    _warn(" ".join(str(message).split()))


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code.

    Bad input (a configuration value, a flag, an output folder, an experiment file) is one line
    on stderr, ``coopctl: error: ...``, naming the key or flag and what is allowed, and exit code
    2; nothing is written then.  An interrupt is exit code 130, an operating-system failure
    (a full disk) one line and exit code 1.
    """
    args = build_parser().parse_args(argv)
    import warnings

    try:
        from .native import check_backend

        check_backend()
        with warnings.catch_warnings():
            # the library's warnings (a true plant outside its declared box, unbounded noise) as one
            # 'coopctl: warning:' line, like the command's own, not Python's with a source path
            warnings.showwarning = _show_warning
            return args.func(args)
    except ConfigError as exc:
        print(f"coopctl: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("coopctl: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:
        print(f"coopctl: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
