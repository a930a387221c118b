"""Figures and files a user looks at: the animation, the system drawing, paper_repro's outputs."""

import json

from coopctl.cli import main
from paper_repro.figures import system_figure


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
    from coopctl.model import ModelParams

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
    assert metrics["cases"]["no_feedforward"]["published"] == {"ise_alpha": 1.18, "iae_alpha": 2.47}
    assert len(metrics["analysis"]) == 4
    for name in ("fig_simulations.png", "fig_simulations.pdf", "fig_ft_cot_theta.png", "fig_governors.png",
                 "fig_system.png", "table.txt"):
        assert (tmp_path / name).exists()
    for case in ("rg", "mpc"):
        assert (tmp_path / case / "config.toml").exists()
