"""Every Python code block of README.md runs, in order, in one namespace (issue 33's API section)."""

from __future__ import annotations

import re
import sys
import types
from pathlib import Path

from governors import REGISTRY

README = Path(__file__).resolve().parent.parent / "README.md"


def python_blocks(text: str) -> list[str]:
    """The ```python fenced blocks of a Markdown text, in order."""
    return re.findall(r"^```python\n(.*?)^```", text, flags=re.S | re.M)


def test_readme_python_blocks_run(tmp_path, monkeypatch, capsys):
    blocks = python_blocks(README.read_text())
    assert len(blocks) >= 3
    monkeypatch.chdir(tmp_path)  # the snippets write output folders
    # a real module, as a user's script is (dataclasses look their module up in sys.modules)
    module = types.ModuleType("readme_snippets")
    monkeypatch.setitem(sys.modules, module.__name__, module)
    saved = dict(REGISTRY)  # the snippets register a governor: leave no trace for later tests
    try:
        for i, block in enumerate(blocks):
            exec(compile(block, f"README.md python block {i + 1}", "exec"), module.__dict__)
    finally:
        REGISTRY.clear()
        REGISTRY.update(saved)
    out = capsys.readouterr().out
    assert "settles at" in out
    assert (tmp_path / "out_mpc" / "metrics.json").exists()


def test_readme_is_a_guide_within_its_limits():
    """Issue 33: the README is a user's guide, at most 350 lines of at most 120 characters."""
    lines = README.read_text(encoding="utf-8").splitlines()
    assert len(lines) <= 350, f"README.md has {len(lines)} lines, at most 350"
    long = [(i + 1, len(line)) for i, line in enumerate(lines) if len(line) > 120]
    assert not long, f"README.md lines over 120 characters (line, length): {long}"


def test_readme_keeps_the_two_commands_and_its_links():
    text = README.read_text(encoding="utf-8")
    # .ci/run runs the second exactly
    assert "pip install . && python -m paper_repro\n" in text
    assert "pip install '.[test]' && python -m pytest\n" in text
    root = README.parent
    for target in re.findall(r"\]\(([^)#]+)\)", text):
        assert (root / target).exists(), f"README.md links {target}, which does not exist"
