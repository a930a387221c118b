"""Figures show what they claim (issue 33): read the figure objects, not the pixels.

Every drawn reference and limit is in its panel's legend, axes carry units, titles come from the
resolved experiment, sweep axes are named with units and boolean metrics are markers.
"""

from __future__ import annotations

import re

import matplotlib
import pytest

matplotlib.use("Agg")

from coopctl.config import load_experiment  # noqa: E402
from coopctl.plants.rod.figures import plot_overlay, plot_states  # noqa: E402
from coopctl.plants.rod.model import ModelParams  # noqa: E402
from coopctl.plotting import (  # noqa: E402
    axis_label,
    figure_title,
    governor_caption,
    plot_sweep,
)
from coopctl.simulation import simulate  # noqa: E402
from paper_repro import experiments_dir  # noqa: E402
from paper_repro.figures import ft_cot_theta_figure, governor_comparison_figure, system_figure  # noqa: E402

UNIT = re.compile(r"\[[^\]]+\]")


def legend_texts(ax) -> list[str]:
    legend = ax.get_legend()
    return [t.get_text() for t in legend.get_texts()] if legend else []


def drawn(ax, *gids) -> list:
    return [line for line in ax.get_lines() if line.get_gid() in gids]


@pytest.fixture(scope="module")
def runs():
    folder = experiments_dir() / "paper"
    short = ["simulation.duration=8.0"]
    return {name: simulate(load_experiment(folder / f"{name}.toml", short))
            for name in ("feedforward", "no_rg", "rg", "mpc")}


def test_states_figure_legends_every_reference_limit_margin_and_input(runs):
    traj = runs["rg"]
    exp = traj.experiment
    fig = plot_states([(governor_caption(exp), traj)], figure_title(exp))
    axes = fig.axes
    assert len(axes) == 5
    assert fig.get_suptitle() == figure_title(exp) and "T_max = 0.85 N" in fig.get_suptitle()
    for ax in axes:
        labels = legend_texts(ax)
        for line in drawn(ax, "applied", "desired", "limit", "margin", "input"):
            if not line.get_label().startswith("_"):
                assert line.get_label() in labels, (ax.get_ylabel(), line.get_label())
    x_ax, a_ax, _, m_ax, u_ax = axes
    assert any("applied x_a" in t for t in legend_texts(x_ax)) and any("desired x_d" in t for t in legend_texts(x_ax))
    texts = legend_texts(a_ax)
    assert any("applied alpha_a" in t for t in texts) and any("desired alpha_d" in t for t in texts)
    assert any("alpha_{max}" in t and "T_max = 0.85 N" in t for t in texts)
    assert {"alpha margin [rad]", "f_t margin [N m]"} <= {t.split(": ")[-1] for t in legend_texts(m_ax)}
    assert {t.split(": ")[-1].split(" /")[0] for t in legend_texts(u_ax) if ": " in t} == {"u1", "u2", "u3"}
    for ax in axes:
        assert UNIT.search(ax.get_ylabel()), ax.get_ylabel()
    assert axes[-1].get_xlabel() == "t [s]"


def test_simulations_figure_names_t_max_and_each_limit_in_its_own_colour(runs):
    names = {"feedforward": "Feedforward", "no_rg": "No RG", "rg": "RG"}
    fig = plot_states([(names[n], runs[n]) for n in names], "Fig. 3", details=False)
    x_ax, a_ax, _ = fig.axes
    texts = legend_texts(a_ax)
    assert "Feedforward (T_max = 5 N): alpha" in texts and "RG (T_max = 0.85 N): alpha" in texts
    limits = drawn(a_ax, "limit")
    assert len(limits) == 2  # pi for 5 N, 2.424 for 0.85 N: each case's own
    assert any("T_max = 5 N: Feedforward" in t for t in texts)
    assert any("T_max = 0.85 N: No RG, RG" in t for t in texts)
    rg = [line for line in drawn(a_ax, "state") if line.get_label().startswith("RG")][0]
    assert matplotlib.colors.to_hex(rg.get_color()) != matplotlib.colors.to_hex(limits[0].get_color())
    # without a governor the applied reference is the desired one: only RG's is drawn
    assert [line.get_label() for line in drawn(x_ax, "applied")] == ["RG: applied x_a"]


def test_governor_figure_by_governor_name_in_the_state_panel_order(runs):
    fig = governor_comparison_figure({n: runs[n] for n in ("rg", "mpc")})
    x_ax, a_ax, b_ax = fig.axes
    assert (x_ax.get_ylabel(), a_ax.get_ylabel(), b_ax.get_ylabel()) == ("x [m]", r"$\alpha$ [rad]",
                                                                            r"$\beta$ [rad]")
    texts = legend_texts(a_ax)
    assert any(t.startswith("bisection reference governor") for t in texts)
    assert any(t.startswith("MPC governor (QP on OSQP)") for t in texts)
    assert not any(t.startswith(("rg", "mpc")) for t in texts)  # no file names
    assert any(t.startswith("desired alpha_d") for t in texts)
    assert "T_max = 0.85 N" in fig.get_suptitle()


def test_ft_cot_theta_labels_the_thrust_limit_lines():
    fig = ft_cot_theta_figure(ModelParams(T_max=5.0))
    ax = fig.axes[0]
    assert any("T_{max} L" in t and "6.25 N m" in t for t in legend_texts(ax))
    assert UNIT.search(ax.get_xlabel()) and UNIT.search(ax.get_ylabel())
    assert "T_max = 5 N" in ax.get_title()


def test_system_figure_has_axis_labels_and_no_overlapping_labels():
    fig = system_figure(ModelParams())
    ax = fig.axes[0]
    assert UNIT.search(ax.get_xlabel()) and UNIT.search(ax.get_ylabel())
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    boxes = [(t.get_text(), t.get_window_extent(renderer)) for t in ax.texts if t.get_text()]
    assert len(boxes) >= 7
    for i, (a, box_a) in enumerate(boxes):
        for b, box_b in boxes[i + 1:]:
            assert not box_a.overlaps(box_b), (a, b)


def test_axis_labels_name_and_unit_the_sweep_keys():
    assert axis_label("model.T_max") == "T_max [N]"
    assert axis_label("reference.alpha") == "desired alpha [rad]"
    assert axis_label("initial.alpha") == "initial alpha [rad]"
    assert axis_label("settling_time") == "settling time [s]"
    assert axis_label("governor.kind") == "governor"


def tmax_rows():
    rows = []
    for T in (0.6, 0.7, 0.8, 0.9, 1.0):
        for case in ("none", "bisection"):
            projected = T < 0.85
            rows.append({"model.T_max": T, "case": case, "settled_on_target": case == "bisection",
                         "fell": case == "none" and T < 1.0, "settling_time": 10.0 if case == "bisection" else None,
                         "reference_projected": projected})
    return rows


def test_lines_sweep_booleans_are_markers_offset_and_projection_is_shaded():
    plot = {"kind": "lines", "x": "model.T_max", "series": "case", "values": ["settled_on_target", "settling_time"]}
    fig = plot_sweep(tmax_rows(), plot, "Study 2")
    bool_ax, time_ax = fig.axes
    assert bool_ax.get_xlabel() == "T_max [N]" and time_ax.get_ylabel() == "settling time [s]"
    series = drawn(bool_ax, "series")
    assert all(line.get_linestyle() == "None" for line in series)  # markers, no line hiding another
    ys = [tuple(line.get_ydata()) for line in series]
    assert len(set(ys)) == len(ys)  # offset per series
    assert [t.get_text() for t in bool_ax.get_yticklabels()] == ["false", "true"]
    shaded = [p for p in bool_ax.patches if p.get_gid() == "projected"]
    figure_legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert shaded and any("projected" in t for t in figure_legend)
    assert {"none", "bisection"} <= set(figure_legend)
    hollow = [line for line in series if line.get_markerfacecolor() == "none"]
    assert hollow and all(max(line.get_xdata()) < 0.85 for line in hollow)  # the projected points
    x0 = min(p.get_x() for p in shaded)
    x1 = max(p.get_x() + p.get_width() for p in shaded)
    assert x0 == pytest.approx(0.6) and x1 == pytest.approx(0.85)


def test_heatmap_of_cases_labels_every_case():
    cases = [f"case {i:02d}" for i in range(87)]
    rows = [{"governor.kind": g, "case": c, "success": True} for c in cases for g in ("none", "bisection")]
    fig = plot_sweep(rows, {"kind": "heatmap", "x": "governor.kind", "y": "case", "values": ["success"]})
    ax = fig.axes[0]
    assert [t.get_text() for t in ax.get_yticklabels()] == cases
    assert ax.get_xlabel() == "governor" and ax.get_ylabel() == "case"


def test_overlay_legends_every_applied_reference_and_the_limit(runs):
    import numpy as np

    tables = []
    for name in ("no_rg", "rg"):
        traj = runs[name]
        table = np.zeros((len(traj.t), 13))
        table[:, 0], table[:, 3], table[:, 8] = traj.t, traj.states[:, 2], traj.applied[:, 1]
        tables.append((name, table))
    fig = plot_overlay(tables, 2.4241, "Study 1")
    ax = fig.axes[0]
    labels = legend_texts(ax)
    for line in drawn(ax, "applied", "limit"):
        assert line.get_label() in labels
    assert "rg: applied alpha_a" in labels and any("2.424 rad" in t for t in labels)
    limit = drawn(ax, "limit")[0]
    assert all(matplotlib.colors.to_hex(line.get_color()) != matplotlib.colors.to_hex(limit.get_color())
               for line in drawn(ax, "state"))
    assert ax.get_xlabel() == "t [s]" and UNIT.search(ax.get_ylabel())


def test_an_ungoverned_runs_desired_reference_says_it_is_the_applied_one(runs):
    fig = plot_states([("No RG", runs["no_rg"])], "", details=False)
    assert any(t.startswith("desired alpha_d") and "applied" in t for t in legend_texts(fig.axes[1]))
