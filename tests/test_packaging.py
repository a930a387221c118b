"""What ``pip install .`` installs: every package of the source tree (issue 33: ``coopctl.analysis`` was left
out, so an installed ``coopctl run`` failed with ModuleNotFoundError while the tests, run from the checkout,
passed)."""

from __future__ import annotations

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_every_source_package_is_installed():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(config["packages"])
    found = set()
    for top in ("coopctl", "governors", "paper_repro"):
        for init in (ROOT / top).rglob("__init__.py"):
            if "__pycache__" not in init.parts:
                found.add(".".join(init.parent.relative_to(ROOT).parts))
    assert not found - listed, f"packages pip install . would leave out: {sorted(found - listed)}"
