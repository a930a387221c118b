"""The README's other code blocks (issue 33): every ``coopctl`` command line of its ``bash`` blocks runs (in a
scratch folder beside the repository's experiment files), the run's summary line is the one the ``text`` block
shows, and its ``toml`` block is a valid experiment section.

The install, clone, venv, viewer and build lines are not run here: CI runs the two headline commands itself
(``.ci/run``), and the C export's build and replay are ``tests/test_export.py``'s.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

from coopctl.config import parse_experiment

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()


def _blocks(lang: str) -> list[str]:
    return re.findall(rf"^```{lang}\n(.*?)^```", README, flags=re.S | re.M)


def _command_lines() -> list[str]:
    lines = []
    for block in _blocks("bash"):
        for line in block.splitlines():
            line = line.split("#")[0].strip()
            if line.startswith("coopctl "):
                lines.append(line)
    return lines


def test_every_coopctl_line_of_the_readme_runs(tmp_path):
    lines = _command_lines()
    assert any(" run " in f" {c} " for c in lines) and any("analyze" in c for c in lines)
    (tmp_path / "experiments").symlink_to(ROOT / "experiments")
    (tmp_path / "docs").symlink_to(ROOT / "docs")  # (the plant of one's own, docs/byo_plant/)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    outputs = {}
    for line in lines:
        args = line.split()[1:]
        r = subprocess.run([sys.executable, "-m", "coopctl", *args], cwd=tmp_path, env=env,
                           capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, (line, r.stderr[-2000:])
        outputs[line] = r.stdout
    # the quick start's summary line is the one the README shows (up to its ellipsis)
    shown = _blocks("text")[0].strip().removesuffix("...").rstrip()
    run_rg = next(out for cmd, out in outputs.items() if cmd.endswith("--out results/rg"))
    assert run_rg.strip().splitlines()[-1].startswith(shown), (shown, run_rg)
    assert (tmp_path / "results" / "rg" / "animation.gif").exists()


def test_the_readme_toml_block_is_a_valid_section():
    for block in _blocks("toml"):
        data = tomllib.loads(block)
        data.setdefault("governor", {"kind": "bisection"})
        parse_experiment(data)
