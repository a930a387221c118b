"""Figures and files a user looks at: the animation, the system drawing, paper_repro's outputs."""

import json
import math

import numpy as np
import pytest

from coopctl.cli import main
from paper_repro.figures import system_figure

ALPHA_D = 3 * math.pi / 4


def recompute_from_csv(path, x_d, alpha_d):
    """ISE, IAE (trapezoid rule) and the settling time (0.01 rad and 0.01 m bands) from trajectory.csv."""
    data = np.genfromtxt(path, delimiter=",", names=True)
    t, alpha, x = data["t"], data["alpha"], data["x"]
    e = alpha - alpha_d
    ise = float(sum(0.5 * (e[i] ** 2 + e[i + 1] ** 2) * (t[i + 1] - t[i]) for i in range(len(t) - 1)))
    iae = float(sum(0.5 * (abs(e[i]) + abs(e[i + 1])) * (t[i + 1] - t[i]) for i in range(len(t) - 1)))
    settle = None
    for i in range(len(t) - 1, -1, -1):  # walk back while inside both bands
        if abs(alpha[i] - alpha_d) >= 0.01 or abs(x[i] - x_d) >= 0.01:
            settle = t[i + 1] if i + 1 < len(t) else None
            break
    else:
        settle = t[0]
    return {"ise_alpha": ise, "iae_alpha": iae, "settling_time": settle, "max_alpha": float(alpha.max())}


def test_animate_writes_a_gif(paper_dir, tmp_path):
    run = tmp_path / "run"
    assert main(["run", str(paper_dir / "rg.toml"), "--out", str(run), "--set", "simulation.duration=1.0"]) == 0
    assert main(["animate", str(run), "--fps", "5", "--speed", "1"]) == 0
    gif = (run / "animation.gif").read_bytes()
    assert gif[:6] in (b"GIF87a", b"GIF89a")


def test_animate_bad_folder(tmp_path, capsys):
    assert main(["animate", str(tmp_path)]) == 2
    assert "trajectory.csv" in capsys.readouterr().err


def test_system_figure_is_to_scale():
    from coopctl.plants.rod.model import ModelParams

    fig = system_figure(ModelParams())
    ax = fig.axes[0]
    assert ax.get_aspect() == 1.0
    rod = [line for line in ax.lines if line.get_color() == "saddlebrown"][0]
    (x0, x1), (y0, y1) = rod.get_xdata(), rod.get_ydata()
    assert abs(((x1 - x0) ** 2 + (y1 - y0) ** 2) ** 0.5 - 1.25) < 1e-12


def test_paper_repro_quick_run(tmp_path):
    from paper_repro.__main__ import main as repro

    assert repro(["--out", str(tmp_path)]) == 0
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert set(metrics["cases"]) >= {"no_feedforward", "feedforward", "no_rg", "rg", "erg_lyapunov",
                                      "erg_trajectory", "mpc"}
    cases = metrics["cases"]
    # the paper's numbers (section "Simulations", typed here from the paper, not from PUBLISHED)
    for case, ise, iae in (("no_feedforward", 1.18, 2.47), ("feedforward", 0.91, 1.93)):
        assert cases[case]["ise_alpha"] == pytest.approx(ise, rel=0.02)
        assert cases[case]["iae_alpha"] == pytest.approx(iae, rel=0.02)
    assert cases["no_rg"]["violated"] and cases["no_rg"]["fell"]
    assert not cases["rg"]["violated"] and not cases["rg"]["fell"]
    # every figure a user reads, recomputed from the trajectory.csv written beside it
    for case in ("no_feedforward", "feedforward", "rg", "mpc"):
        ours = recompute_from_csv(tmp_path / case / "trajectory.csv", x_d=0.5, alpha_d=ALPHA_D)
        written = json.loads((tmp_path / case / "metrics.json").read_text())
        # the csv is every 0.01 s, the metrics' fine grid every 0.005 s: trapezoid error well below 1e-3
        assert written["ise_alpha"] == pytest.approx(ours["ise_alpha"], rel=1e-3)
        assert written["iae_alpha"] == pytest.approx(ours["iae_alpha"], rel=1e-3)
        assert written["max_alpha"] == pytest.approx(ours["max_alpha"], abs=1e-3)
        assert written["settling_time"] is not None
        assert abs(written["settling_time"] - ours["settling_time"]) <= 0.01 + 1e-9
        assert cases[case]["ise_alpha"] == written["ise_alpha"]
    assert len(metrics["analysis"]) == 4
    for name in ("fig_simulations.png", "fig_simulations.pdf", "fig_ft_cot_theta.png", "fig_governors.png",
                 "fig_system.png", "table.txt"):
        assert (tmp_path / name).exists()
    for case in ("rg", "mpc"):
        assert (tmp_path / case / "config.toml").exists()


def _checkout_like(folder):
    """A folder like a source checkout: the user's files, no coopctl marker."""
    folder.mkdir()
    (folder / "pyproject.toml").write_text("[project]\nname = 'x'\n")
    (folder / ".git").mkdir()
    return folder


@pytest.mark.parametrize("case", ["own_table", "checkout", "file", "symlink", "under_a_file"])
def test_paper_repro_out_refuses_what_coopctl_run_refuses(tmp_path, capsys, paper_dir, case):
    """Issue 31: ``paper_repro --out`` wrote 19 entries into the source checkout and overwrote a user's
    ``table.txt``.  Now it gives the same one-line refusal as ``coopctl run --out``, before any run,
    and leaves the place as it was."""
    from paper_repro.__main__ import main as repro

    target = tmp_path / "target"
    if case == "own_table":
        target.mkdir()
        (target / "table.txt").write_text("my own table\n")
    elif case == "checkout":
        _checkout_like(target)
    elif case == "file":
        target.write_text("a file\n")
    elif case == "symlink":
        _checkout_like(tmp_path / "real")
        target.symlink_to(tmp_path / "real")
    else:
        (tmp_path / "afile").write_text("")
        target = tmp_path / "afile" / "sub"

    def snapshot():
        return sorted((str(p.relative_to(tmp_path)), p.is_dir() or p.read_bytes()) for p in tmp_path.rglob("*"))

    before = snapshot()
    assert main(["run", str(paper_dir / "rg.toml"), "--out", str(target)]) == 2
    run_err = capsys.readouterr().err.strip()
    assert repro(["--out", str(target)]) == 2
    repro_err = capsys.readouterr().err.strip()
    assert run_err.startswith("coopctl: error: --out ") and "\n" not in repro_err
    assert repro_err == run_err.replace("coopctl: error:", "paper_repro: error:", 1)
    assert snapshot() == before


def test_paper_repro_out_accepts_an_empty_folder_and_its_own(tmp_path, monkeypatch):
    """An empty folder and a folder paper_repro (or coopctl) wrote are accepted, as by coopctl run."""
    import paper_repro.__main__ as pr

    calls = []

    def fake(args, out, target):   # the checks and the staging only, without the simulations
        calls.append(target.mode)
        (out / "table.txt").write_text(f"run {len(calls)}\n")
        return 0

    monkeypatch.setattr(pr, "_reproduce", fake)
    target = tmp_path / "empty"
    target.mkdir()
    assert pr.main(["--out", str(target)]) == 0
    assert pr.main(["--out", str(target)]) == 0       # its own folder: replaced
    assert calls == ["adopt", "adopt"] and (target / "table.txt").read_text() == "run 2\n"
    assert pr.main(["--out", str(tmp_path / "new" / "sub")]) == 0
    assert (tmp_path / "new" / "sub" / ".coopctl-output").exists()


@pytest.mark.parametrize(("overrides", "wanted", "unwanted"), [
    ([], ["bisection reference governor", "feedforward thrust law", "T_max = 0.85 N"], ["no governor"]),
    (["governor.kind=\"none\""], ["no governor", "feedforward thrust law"], ["bisection"]),
    (["controller.thrust_law=\"nominal\""], ["nominal thrust law (eq. (10))", "bisection reference governor"],
     ["feedforward"]),
    (["model.T_max=1.0", "governor.kind=\"mpc\"", "governor.mpc.qp_solver=\"osqp\""],
     ["T_max = 1 N", "MPC governor (QP on OSQP)"], ["0.85", "bisection"]),
])
def test_figure_titles_follow_the_resolved_experiment(tmp_path, monkeypatch, paper_dir, overrides, wanted, unwanted):
    """Issue 31: with --set governor.kind=none states.png still said "bisection reference governor", and with
    --set controller.thrust_law=nominal "feedforward".  The title is read from the figure object itself."""
    import coopctl.plotting

    saved = {}
    real = coopctl.plotting.save_figure

    def keep(fig, stem, *args, **kwargs):
        saved[stem.name] = (fig._suptitle.get_text() if fig._suptitle is not None else "",
                            [ax.get_title() for ax in fig.axes])
        return real(fig, stem, *args, **kwargs)

    monkeypatch.setattr(coopctl.plotting, "save_figure", keep)
    sets = [x for o in ["simulation.duration=0.4", *overrides] for x in ("--set", o)]
    assert main(["run", str(paper_dir / "rg.toml"), "--out", str(tmp_path / "run"), *sets]) == 0
    (title, _), = [v for k, v in saved.items() if "states" in k]
    assert title.startswith('Paper case "RG": ')
    for text in wanted:
        assert text in title, title
    for text in unwanted:
        assert text not in title, title


def test_paper_repro_full_resumes_its_studies_from_its_own_folder(tmp_path):
    """The outputs are staged and replace the folder as a whole; --full first copies the studies' finished
    point files of the folder it replaces (only one coopctl wrote), so a re-run reuses them."""
    from coopctl.outdir import OutputFolder
    from paper_repro.__main__ import _reuse_study_points

    old = tmp_path / "paper"
    (old / "studies" / "basin" / "points").mkdir(parents=True)
    (old / "studies" / "basin" / "points" / "abc.json").write_text("{}")
    (old / ".coopctl-output").write_text(json.dumps({"written_by": "coopctl", "files": ["studies"],
                                                     "created_folder": True}))
    target = OutputFolder(old, "paper_repro")
    target.check()
    assert target.mode == "replace"
    stage = tmp_path / "stage"
    stage.mkdir()
    _reuse_study_points(target, stage)
    assert (stage / "studies" / "basin" / "points" / "abc.json").read_text() == "{}"
    fresh = OutputFolder(tmp_path / "new", "paper_repro")
    fresh.check()
    other = tmp_path / "stage2"
    other.mkdir()
    _reuse_study_points(fresh, other)
    assert not any(other.iterdir())
