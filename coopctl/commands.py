"""The command line's commands: what ``coopctl run``, ``analyze``, ``sweep``, ``animate`` and ``export`` do.

:mod:`coopctl.cli` parses the arguments and loads this module only once it has
a command to run, since this one imports the whole package (CasADi, SciPy,
the governors: about 2 s), which ``coopctl --help`` and a bad flag do not need.
Each ``_cmd_*`` takes the parsed arguments and returns the exit code.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import math
import os
import shutil
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from governors import GovernorError

from . import simulation
from .config import apply_overrides, parse_experiment, read_experiment_data, read_toml, run_plant
from .export import export_experiment
from .horizon import LONGEST, held_for_the_horizon
from .native import check_backend
from .outdir import OutputFolder, check_writable_folder, staged_output
from .results import write_run
from .spec import ConfigError
from .sweep import SweepOptions, parse_sweep, run_sweep, write_outputs

__all__ = ["check_backend", "sweep_size", "MAX_SWEEP_POINTS"]


def _warn(text: str) -> None:
    print(f"coopctl: warning: {text}", file=sys.stderr)


def _warn_ignored_sweep(path: str, command: str) -> None:
    """A ``[sweep]`` section is ignored by ``run`` and ``analyze`` (they use the base experiment): say so."""
    if "sweep" in read_toml(path):
        _warn(f"{path} has a [sweep] section: '{command}' ignores it and uses the base experiment "
              "(use 'coopctl sweep' to run the grid)")


def _progress_bar(desc: str):
    bar = tqdm(total=100, desc=desc, unit="%", leave=False, disable=not sys.stderr.isatty())

    def update(fraction: float) -> None:
        bar.n = round(100 * fraction)
        bar.refresh()

    return bar, update


def _warn_unstable_sampling(exp) -> None:
    """One warning line when the sampled controller is linearly unstable; the run still goes on."""
    if not exp.disturbances.sampled:
        return  # a continuous controller: no sampled loop to check
    skipped = exp.disturbances.delay_too_long("the sampled-loop check")
    if skipped:
        _warn(f"sampled-loop check skipped: {skipped}")
        return
    check = exp.plant.definition.sampled_check(exp)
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
    ``governor.plugin_path`` (relative: to the file's folder), and after ``plant.plugin_path`` when
    the file has a ``[plant]`` section (without one the plant is the built-in default).
    """
    data = apply_overrides(read_experiment_data(args.experiment), args.set or ())
    folders = getattr(args, "plugin_path", None) or ()
    for folder in folders:
        if not os.path.isdir(folder):
            raise ConfigError(f"--plugin-path {folder}: not a folder; allowed an existing folder of plug-in modules")
    if folders:
        for section in ("governor", *(("plant",) if "plant" in data else ())):
            table = data.setdefault(section, {})
            if not isinstance(table, dict):
                raise ConfigError(f"[{section}] must be a table")
            given = table.get("plugin_path", [])
            if not isinstance(given, list):
                raise ConfigError(f"{section}.plugin_path = {given!r}: expected a list of folders")
            table["plugin_path"] = [*given, *(os.path.abspath(f) for f in folders)]
    return data


def _load(args: argparse.Namespace):
    """The experiment of a command's arguments (see :func:`_experiment_data`)."""
    return parse_experiment(_experiment_data(args))


def _cmd_run(args: argparse.Namespace) -> int:
    exp = _load(args)
    out = OutputFolder(args.out, "run")
    out.check()  # before the simulation: a bad --out must not cost a run

    with staged_output(out, "run") as stage:
        bar, update = _progress_bar(exp.title or str(args.experiment))
        try:
            traj = simulation.simulate(exp, progress=update)  # looked up at the call: tests stand a failing one in
        except GovernorError as exc:
            raise ConfigError(f"governor error: {' '.join(str(exc).split())}") from None
        finally:
            bar.close()
        m = write_run(traj, stage)
    # warnings only once the run succeeded: a failed command's stderr stays one line
    _warn_unstable_sampling(exp)
    _warn_ignored_sweep(args.experiment, "run")
    if not _warn_if_horizon_short(traj):
        _warn_if_governor_held(traj)
    print(f"wrote {args.out}: {_summary(m, exp.plant.definition)}")
    return 0


def _summary(m: Mapping, plant: Any) -> str:
    """The run's one-line summary: the plant's part (:meth:`coopctl.plants.Plant.run_summary`), the
    violations and success."""
    return f"{plant.run_summary(m)}, constraint_violated = {m['constraint_violated']}, success = {m['success']}"


def _warn_if_horizon_short(traj) -> bool:
    """One warning line when the governor held because its predictions did not enter their certified
    sets within the horizon (the terminal condition), naming the horizon that would do; True if said."""
    needed = held_for_the_horizon(traj)
    if needed is None:
        return False
    horizon = traj.experiment.governor.horizon
    # entry at a prediction's last step is not seen: the horizon must exceed the entry time
    would = (f"governor.horizon >= {math.floor(needed) + 1} s would let them" if math.isfinite(needed)
             else f"none entered within {LONGEST:g} s")
    _warn(f"the governor held the applied reference because its predictions did not enter their certified "
          f"sets within governor.horizon = {horizon:g} s (the terminal condition): from the run's last state "
          f"{would}")
    return True


def _warn_if_governor_held(traj) -> None:
    """A governor that never moves the applied reference toward a different desired one ran
    correctly but did nothing: say so, since exit 0 alone reads as success."""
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
    exp = _load(args)
    plant = exp.plant.definition
    # refused before anything slow is computed: the analysis' cost grows as the cube of the delay
    too_long = exp.disturbances.delay_too_long("coopctl analyze")
    if too_long:
        raise ConfigError(too_long)
    out = OutputFolder(args.out, "analyze")
    out.check()
    # named by the plant at run time (its analysis stands above its layer), else any plant's (coopctl.analysis,
    # from the plant's CasADi model); lazy as well: python-control
    analysis = importlib.import_module(plant.analysis or "coopctl.analysis")
    # every step that can take a second shows on a terminal: the sampled loop's searches (0.5-2 s),
    # the horizon verdict's predictions, the figures
    bar = tqdm(total=len(analysis.STEPS), desc="analyze", unit="step", leave=False,
               disable=not sys.stderr.isatty())

    def step(name: str) -> None:
        bar.update(1)
        bar.set_description(f"analyze: {name}")

    try:
        with staged_output(out, "analyze") as stage:
            r = analysis.write_analysis(exp, stage, progress=step)
    finally:
        bar.close()
    _warn_ignored_sweep(args.experiment, "analyze")
    print(f"wrote {args.out}: {analysis.summary(r)}")
    hz = r["horizon"]
    if not hz.get("governor_uses_horizon", True):
        print(f"horizon verdict: governor.kind = {exp.governor.kind!r} predicts over no horizon: its set covers all "
              "time (governor.horizon is used by its start check only)")
    elif hz["applies"]:
        entry = ", ".join(f"{k} {v:.4g} s" if v is not None else f"{k} violates" for k, v in hz["entry_s"].items())
        need = hz["needed_horizon_s"]
        print(f"horizon verdict: slowest mode {hz['slowest_mode'][0]:.4g} +- {hz['slowest_mode'][1]:.4g}i 1/s; "
              f"entry into the certified set from {entry}; needed horizon "
              f"{'none found' if need is None else f'{need:.4g} s'}, governor.horizon = {hz['horizon_s']:g} s "
              f"{'covers it' if hz['covers'] else 'does not cover it'}")
    else:
        print(f"horizon verdict: slowest mode {hz['slowest_mode'][0]:.4g} 1/s; the terminal condition does not "
              f"apply ({hz['reason']}): the governor's verdict is the finite horizon's")
    for line in analysis.lines(r):
        print(line)
    return 0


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


def _check_sweep_size(data: Mapping[str, object], yes: bool, default_limit: int) -> None:
    """Refuse a sweep above the hard cap, or above ``sweep.max_points`` (``default_limit`` when
    unset) without ``--yes``, from the raw counts (before :func:`coopctl.sweep.parse_sweep` builds
    any value list)."""
    n = sweep_size(data)
    table = data.get("sweep")
    limit = table.get("max_points", default_limit) if isinstance(table, dict) else default_limit
    if isinstance(limit, bool) or not isinstance(limit, int) or limit < 1:
        limit = None  # parse_sweep rejects it with its own message
    if n > MAX_SWEEP_POINTS:
        raise ConfigError(f"the sweep grid has {n} points (product of the sweep.grid sizes and sweep.cases), "
                          f"above the {MAX_SWEEP_POINTS} any sweep may have, even with --yes; split it")
    if limit is not None and n > limit and not yes:
        raise ConfigError(f"the sweep has {n} points, more than sweep.max_points = {limit}; "
                          "pass --yes to run it anyway")


def _cmd_sweep(args: argparse.Namespace) -> int:
    data = _experiment_data(args)
    _check_sweep_size(data, args.yes, SweepOptions.max_points)  # before parse_sweep builds the value lists
    if args.executor != "dask" and args.scheduler is not None:
        raise ConfigError("--scheduler: allowed only with --executor dask")
    if args.executor == "dask":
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
    plant = run_plant(args.run)
    if plant.animation is None:
        raise ConfigError(f"plant {plant.name!r} has no animation (its `animation` is None)")
    module, _, function = plant.animation.partition(":")
    # named by the plant at run time; lazy as well: an animation loads matplotlib's pyplot and PIL
    # (about 0.5 s), which no other command needs
    animate_run = getattr(importlib.import_module(module), function)
    path = animate_run(args.run, fps=args.fps, speed=args.speed, progress=True)
    print(f"wrote {path}")
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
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
