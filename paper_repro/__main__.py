"""``python -m paper_repro [--out DIR]``: regenerate the section "Simulations"."""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from coopctl.config import load_experiment, read_toml
from coopctl.outdir import OutputFolder, staged_output
from coopctl.plants.rod.analysis import write_analysis
from coopctl.plants.rod.figures import plot_states
from coopctl.plotting import save_figure
from coopctl.results import json_safe, write_run
from coopctl.simulation import simulate
from coopctl.spec import ConfigError
from coopctl.sweep import parse_sweep, run_sweep, write_outputs

from . import GOVERNOR_CASES, PAPER_CASES, PUBLISHED, STUDIES, experiments_dir
from .figures import ft_cot_theta_figure, governor_comparison_figure, system_figure


def _table(cases: dict) -> str:
    rows = [f"{'case':<16}{'figure':<12}{'published':>12}{'reproduced':>14}{'rel. err':>10}"]
    for name, m in cases.items():
        for key, pub in m["published"].items():
            ours = m[key]
            if isinstance(pub, bool):
                rows.append(f"{name:<16}{key:<12}{str(pub):>12}{str(ours):>14}{'':>10}")
            else:
                rows.append(f"{name:<16}{key:<12}{pub:>12.3f}{ours:>14.4f}{(ours - pub) / pub:>+10.2%}")
    return "\n".join(rows)


def _governor_table(cases: dict) -> str:
    rows = ["governors on the RG case (T_max = 0.85 N, feedforward law)",
            f"{'case':<16}{'settling [s]':>13}{'max alpha':>11}{'violated':>10}{'min margin':>12}"
            f"{'update mean [ms]':>18}{'max [ms]':>10}{'rollouts':>10}"]
    for name, m in cases.items():
        st = m["settling_time"]
        rows.append(f"{name:<16}{(f'{st:.3f}' if st is not None else 'never'):>13}{m['max_alpha']:>11.4f}"
                    f"{str(m['constraint_violated']):>10}{m['min_constraint_margin']:>12.4g}"
                    f"{m['governor_update_mean_s'] * 1e3:>18.3f}{m['governor_update_max_s'] * 1e3:>10.3f}"
                    f"{m['governor_rollouts_mean']:>10.2f}")
    return "\n".join(rows)


def _analysis_table(analysis: dict) -> str:
    rows = ["small-gain analysis at alpha_d = 3 pi/4 (paper's gains)",
            f"{'law, T_max':<22}{'gamma_in':>10}{'g_out lin':>11}{'g_out bnd':>11}{'prod lin':>10}"
            f"{'holds lin':>11}{'holds bnd':>11}{'max Re eig':>12}"]
    for key, r in analysis.items():
        slow = max(e[0] for e in r["eigenvalues"])
        rows.append(f"{key:<22}{r['gamma_in']:>10.4f}{r['gamma_out_linearized']:>11.4g}{r['gamma_out_bound']:>11.4g}"
                    f"{r['small_gain_product_linearized']:>10.4g}{str(r['small_gain_holds_linearized']):>11}"
                    f"{str(r['small_gain_holds_bound']):>11}{slow:>12.4f}")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``python -m paper_repro``; returns the exit code.

    ``--out`` is checked as ``coopctl run --out`` checks it (:class:`coopctl.outdir.OutputFolder`)
    before any simulation, and the outputs are staged and moved into place at the end: a refused
    folder or a failed run leaves it as it was.  Bad input is one line on stderr and exit code 2.
    """
    parser = argparse.ArgumentParser(prog="python -m paper_repro", description=__doc__)
    parser.add_argument("--out", default="results/paper", help="output folder (default: results/paper)")
    parser.add_argument("--full", action="store_true",
                        help="also run the studies of experiments/studies (several minutes)")
    parser.add_argument("--jobs", type=int, default=None, help="worker processes for the studies' sweeps")
    args = parser.parse_args(argv)
    # the same checks as 'coopctl run --out' (coopctl.outdir), before any simulation: a new folder, an
    # empty one or one coopctl wrote; never the source checkout or a folder of the user's own files
    folder_out = OutputFolder(args.out, "paper_repro")
    try:
        folder_out.check()
        with staged_output(folder_out, "paper_repro") as stage:
            code = _reproduce(args, stage, folder_out)
            if code:
                raise _RefusedError(code)  # discards the stage: the folder stays as it was
    except ConfigError as exc:
        print(f"paper_repro: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except _RefusedError as exc:
        return exc.code
    print(f"results in {folder_out.path}")
    return 0


class _RefusedError(Exception):
    """Raised inside the staged output to discard it; carries the exit code."""

    def __init__(self, code: int) -> None:
        super().__init__(code)
        self.code = code


def _reproduce(args: argparse.Namespace, out: Path, target: OutputFolder) -> int:
    """Write everything into the staging folder ``out``; the exit code (0, or 2 for a configuration error)."""
    if args.full:
        _reuse_study_points(target, out)
    folder = experiments_dir() / "paper"
    cases, runs = {}, {}
    try:
        for name in dict.fromkeys(PAPER_CASES + GOVERNOR_CASES):
            exp = load_experiment(folder / f"{name}.toml")
            traj = simulate(exp)
            m = write_run(traj, out / name, figure=False)
            m["published"] = PUBLISHED.get(name, {})
            cases[name] = m
            runs[name] = traj
            print(f"  {name}: done in {traj.wall_s:.2f} s", file=sys.stderr)
    except ConfigError as exc:
        print(f"paper_repro: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    labels = {"no_feedforward": "No feedforward", "feedforward": "Feedforward", "no_rg": "No RG", "rg": "RG"}
    fig = plot_states([(labels[n], runs[n]) for n in PAPER_CASES],
                      "Numerical simulations (the paper's Fig. 3): solid states, dashed the RG's applied "
                      "reference", details=False)
    save_figure(fig, out / "fig_simulations", ("png", "pdf"))
    save_figure(ft_cot_theta_figure(runs["feedforward"].experiment.model), out / "fig_ft_cot_theta",
                ("png", "pdf"))
    save_figure(governor_comparison_figure({n: runs[n] for n in GOVERNOR_CASES}), out / "fig_governors",
                ("png", "pdf"))
    save_figure(system_figure(runs["rg"].experiment.model), out / "fig_system", ("png", "pdf"))
    analysis = {}
    for name in ("no_feedforward", "feedforward"):
        base = load_experiment(folder / f"{name}.toml")
        for T_max in (5.0, 0.85):
            exp = load_experiment(folder / f"{name}.toml", [f"model.T_max={T_max}"])
            key = f"{exp.controller.thrust_law}_T{T_max:g}"
            analysis[key] = write_analysis(exp, out / "analysis" / key, figure=T_max == base.model.T_max)
    (out / "metrics.json").write_text(json.dumps(json_safe({"cases": cases, "analysis": analysis}), indent=2)
                                      + "\n")
    table = (_table(cases) + "\n\n" + _governor_table({n: cases[n] for n in GOVERNOR_CASES}) + "\n\n"
             + _analysis_table(analysis))
    (out / "table.txt").write_text(table + "\n")
    print(table)
    if args.full:
        _run_studies(out / "studies", args.jobs)
    return 0


def _reuse_study_points(target: OutputFolder, stage: Path) -> None:
    """Copy the studies' finished points of an earlier run into the stage, so that ``--full`` resumes.

    The outputs are staged and replace the folder as a whole; the sweeps' point files are validated
    by their hashes when read, so a copied point is reused only if it still matches the code.
    """
    if target.mode not in ("replace", "adopt"):
        return
    for points in sorted((target.path / "studies").glob("*/points")):
        if points.is_dir() and not points.is_symlink():
            shutil.copytree(points, stage / "studies" / points.parent.name / "points")


def _run_studies(out: Path, jobs: int | None) -> None:
    folder = experiments_dir() / "studies"
    for name in STUDIES:
        path = folder / f"{name}.toml"
        data = read_toml(path)
        print(f"study {name} ...", file=sys.stderr)
        if "sweep" in data:
            spec = parse_sweep(data)
            rows = run_sweep(spec, out / name, jobs=jobs, yes=True)
            write_outputs(spec, rows, out / name, data.get("title", ""))
        else:
            exp = load_experiment(path)
            traj = simulate(exp)
            write_run(traj, out / name)


if __name__ == "__main__":
    raise SystemExit(main())
