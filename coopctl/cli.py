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
import importlib
import sys
import warnings
from collections.abc import Sequence
from types import ModuleType
from typing import Any, NoReturn

from . import __version__
from .spec import ConfigError

__all__ = ["main", "build_parser"]


def _commands() -> ModuleType:
    """:mod:`coopctl.commands`, loaded once a command is to run."""
    # lazy: the commands import the whole package (about 2 s), which --help and a bad flag do not need
    return importlib.import_module(".commands", __package__)


def __getattr__(name: str) -> Any:
    """The commands' names (``sweep_size``, the ``_warn_*`` checks) as attributes of this module."""
    if name.startswith("__"):  # the import system asks for __path__ and the like: not a command
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    try:
        return getattr(_commands(), name)
    except AttributeError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None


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
    run.set_defaults(func="_cmd_run")
    ana = _experiment_command(sub, "analyze", "stability analysis at the experiment's reference",
                              "experiment TOML file")
    ana.set_defaults(func="_cmd_analyze")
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
    sw.set_defaults(func="_cmd_sweep")
    an = sub.add_parser("animate", help="write animation.gif of a run folder (from trajectory.csv)")
    an.add_argument("run", help="a folder written by 'coopctl run'")
    an.add_argument("--fps", type=_fps, default=20, help=f"frames per second, 1 to {MAX_FPS}")
    an.add_argument("--speed", type=_speed, default=2.0,
                    help=f"simulated seconds per wall second, in (0, {MAX_SPEED:g}]")
    an.set_defaults(func="_cmd_animate")
    ex = _experiment_command(sub, "export", "write the experiment's governor (bisection RG, or ERG with the "
                             "trajectory DSM) as a standalone C99 library",
                             "experiment TOML file (governor.kind = 'bisection', or 'erg' with "
                             "governor.erg.dsm = 'trajectory')")
    ex.set_defaults(func="_cmd_export")
    return parser


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """``warnings.showwarning`` for the command line: one ``coopctl: warning: ...`` line on stderr."""
    print(f"coopctl: warning: {' '.join(str(message).split())}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code.

    Bad input (a configuration value, a flag, an output folder, an experiment file) is one line
    on stderr, ``coopctl: error: ...``, naming the key or flag and what is allowed, and exit code
    2; nothing is written then.  An interrupt is exit code 130, an operating-system failure
    (a full disk) one line and exit code 1.
    """
    args = build_parser().parse_args(argv)
    try:
        commands = _commands()
        commands.check_backend()
        with warnings.catch_warnings():
            # the library's warnings (a true plant outside its declared box, unbounded noise) as one
            # 'coopctl: warning:' line, like the command's own, not Python's with a source path
            warnings.showwarning = _show_warning
            return getattr(commands, args.func)(args)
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
