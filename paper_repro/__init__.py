"""Regenerates the figures and numbers of the paper's section "Simulations".

``python -m paper_repro [--out DIR]`` runs the experiment files in
``experiments/paper/`` (shipped with the package) and writes the figures,
``metrics.json`` and a table of published against reproduced figures.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["experiments_dir", "PAPER_CASES", "GOVERNOR_CASES", "STUDIES", "PUBLISHED"]


def experiments_dir() -> Path:
    """Folder of the experiment files (installed copy, else the source tree's)."""
    here = Path(__file__).resolve().parent
    for candidate in (here / "experiments", here.parent / "experiments"):
        if (candidate / "paper").is_dir():
            return candidate
    raise FileNotFoundError("experiment files not found next to paper_repro")


PAPER_CASES = ("no_feedforward", "feedforward", "no_rg", "rg")
"""The cases of section "Simulations", in the paper's order."""

GOVERNOR_CASES = ("rg", "erg_lyapunov", "erg_trajectory", "mpc")
"""Governed runs of the paper's RG scenario compared in the extra figure (rg is the paper's)."""

STUDIES = ("governor_comparison", "tmax_sweep", "basin", "robustness", "experimental")
"""The studies of ``experiments/studies/`` that ``python -m paper_repro --full`` runs (sweeps, then a run)."""

PUBLISHED = {
    "no_feedforward": {"ise_alpha": 1.18, "iae_alpha": 2.47},
    "feedforward": {"ise_alpha": 0.91, "iae_alpha": 1.93},
    "no_rg": {"violated": True, "fell": True},
    "rg": {"violated": False, "fell": False},
}
"""Published values (section "Simulations")."""
