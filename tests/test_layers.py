"""The package's layers: every module imports only from its own layer or below, and no circle.

The layer table is the one of README.md's "## Layout" section: it is this test's data.  Imports
are read with ``ast`` from the source (nothing is imported): ``import`` and ``from ... import``
statements anywhere in a module (inside functions and ``if TYPE_CHECKING:`` too), and
``importlib.import_module`` calls.  A call whose module is not a literal (a module ``__getattr__``
that looks the module up in a table) counts every string constant of the module that names a
module of the package as imported.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("coopctl", "governors", "paper_repro")
MAX_FUNCTION_IMPORTS = 15


def _layers() -> list[tuple[int, str, list[str]]]:
    """``(number, name, [path, ...])`` rows of the README's layer table (a path ending in / is a folder)."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text.split("\n## Layout\n", 1)[1].split("\n## ", 1)[0]
    rows = []
    for line in section.splitlines():
        m = re.match(r"\|\s*(\d+)\s+(\w+)\s*\|([^|]*)\|", line)
        if m:
            rows.append((int(m[1]), m[2], re.findall(r"`([^`]+)`", m[3])))
    assert rows, "README.md's Layout section has no layer table (| 1 name | `path`, ... | job |)"
    return rows


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    """Every Python module of the package (its installed parts), by dotted name."""
    out = {}
    for top in PACKAGES:
        for path in sorted((ROOT / top).rglob("*.py")):
            if "__pycache__" not in path.parts:
                out[_module_name(path)] = path
    # paper_repro.experiments is experiments/ (TOML data only)
    return out


MODULES = _modules()


def _resolve(name: str, level: int, here: str, is_package: bool) -> str:
    """The absolute module of an import of ``name`` at ``level`` (relative dots) from ``here``."""
    if level == 0:
        return name
    base = here.split(".") if is_package else here.split(".")[:-1]
    base = base[:len(base) - (level - 1)]
    return ".".join(base + ([name] if name else []))


def _own(name: str) -> str | None:
    """The package module that importing ``name`` loads (its longest prefix that is one), or None."""
    parts = name.split(".")
    while parts:
        if ".".join(parts) in MODULES:
            return ".".join(parts)
        parts.pop()
    return None


def _is_import_module(node: ast.AST) -> bool:
    return (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
            and node.func.attr == "import_module" and isinstance(node.func.value, ast.Name)
            and node.func.value.id == "importlib")


def _imports(name: str) -> set[str]:
    """The package modules that module ``name`` imports."""
    path = MODULES[name]
    tree = ast.parse(path.read_text(encoding="utf-8"))
    is_package = path.name == "__init__.py"
    found: set[str] = set()
    dynamic = False
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            mod = _resolve(node.module or "", node.level, name, is_package)
            found.add(mod)
            # `from pkg import sub` imports the submodule pkg.sub
            found.update(f"{mod}.{a.name}" for a in node.names if f"{mod}.{a.name}" in MODULES)
        elif _is_import_module(node):
            arg = node.args[0] if node.args else None
            if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
                found.add(_resolve(arg.value.lstrip("."), len(arg.value) - len(arg.value.lstrip(".")),
                                   name, is_package))
            else:
                dynamic = True
    if dynamic:
        found.update(n.value for n in ast.walk(tree)
                     if isinstance(n, ast.Constant) and isinstance(n.value, str) and n.value in MODULES)
    return {m for m in map(_own, found) if m is not None and m != name}


def _layer_of() -> dict[str, tuple[int, str]]:
    table = _layers()
    out = {}
    for name, path in MODULES.items():
        rel = path.relative_to(ROOT).as_posix()
        best = None
        for number, layer, entries in table:
            for entry in entries:
                hit = rel == entry if not entry.endswith("/") else rel.startswith(entry)
                if hit and (best is None or len(entry) > best[0]):
                    best = (len(entry), number, layer)
        if best is not None:
            out[name] = (best[1], best[2])
    return out


def test_every_module_has_a_layer():
    layer = _layer_of()
    missing = sorted(MODULES[n].relative_to(ROOT).as_posix() for n in MODULES if n not in layer)
    assert not missing, f"modules in no row of README.md's layer table: {missing}"


def test_the_readme_names_no_module_that_is_not_there():
    for _, layer, entries in _layers():
        for entry in entries:
            assert (ROOT / entry).exists(), f"README.md's layer {layer} names {entry}, which does not exist"


def test_every_module_imports_only_its_own_layer_or_below():
    layer = _layer_of()
    wrong = []
    for name in MODULES:
        for other in sorted(_imports(name)):
            if layer[other][0] > layer[name][0]:
                wrong.append(f"{name} (layer {layer[name][0]} {layer[name][1]}) imports {other} "
                             f"(layer {layer[other][0]} {layer[other][1]})")
    assert not wrong, "imports up the layers:\n" + "\n".join(wrong)


def test_the_import_graph_has_no_circle():
    graph = {name: _imports(name) for name in MODULES}
    state: dict[str, int] = {}  # 1: on the path, 2: done
    path: list[str] = []

    def visit(node: str) -> None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                circle = path[path.index(nxt):] + [nxt]
                pytest.fail("import circle: " + " -> ".join(circle))
            if nxt not in state:
                visit(nxt)
        path.pop()
        state[node] = 2

    for name in sorted(graph):
        if name not in state:
            visit(name)


def test_the_reader_sees_the_lazy_imports(tmp_path, monkeypatch):
    """A module ``__getattr__`` over a table of module names (a probe module) and the commands of
    coopctl.cli are edges."""
    probe = tmp_path / "probe.py"
    probe.write_text('import importlib\n_LAZY = {"gain_sweep": "coopctl.plants.rod.small_gain"}\n\n\n'
                     'def __getattr__(name):\n    return getattr(importlib.import_module(_LAZY[name]), name)\n')
    monkeypatch.setitem(MODULES, "coopctl.probe", probe)
    assert "coopctl.plants.rod.small_gain" in _imports("coopctl.probe")
    assert "coopctl.commands" in _imports("coopctl.cli")


def _function_imports() -> list[tuple[str, int, str]]:
    """``(path, line, source line)`` of every import inside a function (``importlib.import_module`` too)."""
    out = []
    for path in MODULES.values():
        text = path.read_text(encoding="utf-8")
        lines = text.splitlines()
        tree = ast.parse(text)
        for fn in ast.walk(tree):
            if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
                continue
            for node in ast.walk(fn):
                if node is not fn and isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
                    continue  # counted with its own function (ast.walk reaches it)
                if isinstance(node, (ast.Import, ast.ImportFrom)) or _is_import_module(node):
                    out.append((path.relative_to(ROOT).as_posix(), node.lineno, lines[node.lineno - 1]))
    return sorted(set(out))


def test_few_imports_inside_functions_each_with_its_reason():
    found = _function_imports()
    assert len(found) <= MAX_FUNCTION_IMPORTS, (
        f"{len(found)} imports inside functions, more than {MAX_FUNCTION_IMPORTS}:\n"
        + "\n".join(f"{p}:{n}: {s.strip()}" for p, n, s in found))
    silent = []
    for path, line, source in found:
        above = (ROOT / path).read_text(encoding="utf-8").splitlines()[line - 2].strip()
        if "#" not in source and not above.startswith("#"):
            silent.append(f"{path}:{line}: {source.strip()}")
    assert not silent, "imports inside functions without their reason in a comment:\n" + "\n".join(silent)
