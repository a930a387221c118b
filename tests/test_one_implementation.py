"""One implementation per algorithm: the package's C and Python hold each search and update once.

Each algorithm has a few lines that any copy of it must contain (its loop's condition, its step
rule); the test reads every C and Python file of the package (``coopctl/``, ``governors/``, the C
export's templates) and requires each such line in exactly one file, its home.  The Python oracles in
``tests/oracles/`` must hold the same lines in their own spelling: the check would find a copy.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = [p for top in ("coopctl", "governors") for p in sorted((ROOT / top).rglob("*"))
           if p.suffix in (".c", ".py", ".in", ".h") and "__pycache__" not in p.parts]
ORACLES = ROOT / "tests" / "oracles"

# (algorithm, pattern in any language, its one home in the package, the oracle that must match it too)
SIGNATURES = [
    ("the plain bisection on [0, 1]", r"while\s*\(?\s*hi\s*-\s*lo\s*>\s*(tol|self\.options\.tolerance)",
     "coopctl/native/search.c", "bisection.py"),
    ("the gallop of the small-first search", r"stride\s*\*=\s*2", "coopctl/native/search.c", "bisection.py"),
    ("the geometric bracket below hi", r"c\s*=\s*0\.5\s*\*\s*hi", "coopctl/native/search.c", "bisection.py"),
    ("the skewed split of a robust search", r"split\s*\*\s*\(\s*hi\s*-\s*lo\s*\)", "coopctl/native/search.c",
     "bisection.py"),
    ("the c = 1 tried last while led", r"full_last\s*=", "coopctl/native/search.c", "bisection.py"),
    ("the navigation field's repulsion", r"\(\s*(o\.influence|infl)\s*-\s*\(\s*b\s*-\s*av\s*\)\s*\)",
     "coopctl/native/navigation.c", "erg.py"),
    ("the clip at the target", r"(hypot\(\*step\)|coop_py_norm\(step,\s*m\))\s*>\s*dist",
     "coopctl/native/navigation.c", "erg.py"),
    ("the Lyapunov DSM's quadratic form", r"VdP\s*=", "coopctl/native/erg.c", "erg.py"),
    ("the linear loop's Lyapunov threshold", r"g\s*\*\s*g\s*/\s*(a->)?w", "coopctl/native/erg.c", "erg.py"),
    ("the trajectory ERG's back-off halving", r"backoff\s*\*=\s*0\.5", "coopctl/native/trajectory.c", "erg.py"),
]


def _hits(pattern: str, files: list[Path]) -> list[str]:
    return [str(p.relative_to(ROOT)) for p in files if re.search(pattern, p.read_text(encoding="utf-8"))]


@pytest.mark.parametrize(("name", "pattern", "home", "oracle"), SIGNATURES, ids=[s[0] for s in SIGNATURES])
def test_each_algorithm_exists_once_in_the_package(name, pattern, home, oracle):
    hits = _hits(pattern, PACKAGE)
    assert hits == [home], f"{name}: found in {hits}, expected only in {home}"
    if oracle is not None:  # the pattern is not blind to Python: the oracle's copy matches it
        assert _hits(pattern, [ORACLES / oracle]) == [f"tests/oracles/{oracle}"], name


def test_the_export_runs_the_shared_updates_not_its_own():
    """coopgov.c calls the shared search and trajectory update (through coopgov_glue.c) and has no loop of its own."""
    gov = (ROOT / "coopctl" / "c_export" / "coopgov.c").read_text(encoding="utf-8")
    glue = (ROOT / "coopctl" / "c_export" / "coopgov_glue.c").read_text(encoding="utf-8")
    assert "coop_bisection_update(" in glue and "coop_trajectory_update(" in glue
    assert "while" not in gov and "for (;;)" not in gov
