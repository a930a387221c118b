"""The explicit reference governor: options, its DSMs, one rollout per update at most."""

import numpy as np
import pytest

from coopctl.config import load_experiment, parse_experiment
from coopctl.metrics import compute_metrics
from coopctl.simulation import build_governor, simulate
from coopctl.spec import ConfigError


@pytest.mark.parametrize(("table", "pattern"), [
    ({"kappa": 0.0}, r"governor\.erg\.kappa.*\(0, inf\)"),
    ({"kappa": -1.0}, r"governor\.erg\.kappa"),
    ({"static_margin": -0.01}, r"governor\.erg\.static_margin.*\[0, inf\)"),
    ({"influence": -0.1}, r"governor\.erg\.influence"),
    ({"influence": 0.01, "static_margin": 0.02}, r"influence.*must exceed.*static_margin"),
    ({"dsm": "barrier"}, r"governor\.erg\.dsm.*'lyapunov', 'trajectory'"),
    ({"grid_points": 1}, r"governor\.erg\.grid_points"),
    ({"threshold_scale": 1.5}, r"governor\.erg\.threshold_scale"),
])
def test_bad_options(table, pattern):
    with pytest.raises(ConfigError, match=pattern):
        parse_experiment({"governor": {"kind": "erg", "erg": table}})


def test_non_positive_definite_weights_are_an_error(paper_dir):
    with pytest.raises(ConfigError, match="positive definite"):  # at parse time (issue 11)
        load_experiment(paper_dir / "erg_lyapunov.toml", ["governor.erg.lyapunov_weights=[1,1,-1,1,1,1]"])


@pytest.mark.parametrize(("case", "rollouts"), [("erg_trajectory", 1.0), ("erg_lyapunov", 0.0)])
def test_paper_case_and_rollouts_per_update(paper_dir, case, rollouts):
    traj = simulate(load_experiment(paper_dir / f"{case}.toml"))
    m = compute_metrics(traj)
    assert not m["constraint_violated"] and not m["fell"]
    assert abs(m["final_alpha"] - 3 * np.pi / 4) < 0.01
    assert m["governor_rollouts_max"] <= 1 and m["governor_rollouts_mean"] == rollouts


def test_lyapunov_tables_are_sound(paper_dir):
    gov = build_governor(load_experiment(paper_dir / "erg_lyapunov.toml"))
    for P in gov.P:
        assert np.all(np.linalg.eigvalsh(P) > 0)
    assert np.all(gov.Gamma > 0)
    # at the equilibrium of v the DSM is kappa times the equilibrium margin (up to the table's
    # linear interpolation of the equilibrium attitude)
    v = np.array([0.5, 2.0])
    s = gov.context.equilibrium(v)
    assert gov._lyapunov_delta(s, v) == pytest.approx(gov.options.kappa * np.interp(2.0, gov.grid, gov.g_bar),
                                                      rel=1e-3)
