"""No module outside the rod's package names the rod's states, parameters or constraints.

Every module of the installed packages (``coopctl``, ``governors``, ``paper_repro``) outside
``coopctl/plants/rod/`` is read with ``ast`` (nothing is imported from it) and fails the test if it

- names one of the rod's declared names: its states, references and inputs, the fields of its
  ``[model]``, ``[controller]``, ``[constraints]``, ``[initial]`` and ``[reference]`` records and
  the fields its ``[disturbances]`` and ``[uncertainty]`` records add to the shared ones, its
  constraint margins and its controller's signals, all taken from the rod's own records
  (:class:`RodPlant` and the records and symbols it declares), never from a list written here.  A
  name counts as an identifier (a variable, an attribute, an argument, a keyword) or as a string
  constant equal to it (a table key, a ``getattr`` name); prose in docstrings and messages does not;
- or imports a module of the rod's package, or names one in a string (a lazy import's table); the
  registry, which lists the built-in plants, excepted.

One-letter names (the rod's ``x``, ``g`` and ``L``) are left out of the first check: they are every
module's loop variables and math symbols, and an identifier check cannot tell them apart; the import
check catches the modules that use the rod's ``x``.  Neither check sees a module that relies on the
rod's structure without naming it: the ERG and the MPC governors (``governors/erg.py``,
``governors/mpc.py``) still index a two-component reference (x_a, alpha_a) by number and use the
rod loop's invariance in x; ``plotting.py`` draws the
rod's sampled-stability map with its unit labels.  The check cannot see those, and says so here.

Besides the declared names it takes the rod package's own upper-case module constants (its indices
and sizes, such as ``IA`` and ``N_STATE``, wherever they are re-exported from; a namesake defined
outside the package too is left out), the members of its constraint set beyond what the plant
interface promises of one, and its metrics named after its states (``ise_alpha``).

:data:`ALLOWED` holds the modules that are not plant-agnostic yet, each with its reason; the test
prints it, and fails as well when a listed module has become plant-agnostic (so the list only shrinks).
"""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path

from coopctl.disturbances import DisturbanceConfig
from coopctl.plants.rod.closed_loop import symbols
from coopctl.plants.rod.constraints import ConstraintSet
from coopctl.plants.rod.metrics import ROBUST_METRIC_NAMES
from coopctl.plants.rod.plant import RodPlant
from coopctl.uncertainty import UncertaintyConfig

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("coopctl", "governors", "paper_repro")
ROD = "coopctl/plants/rod/"
ROD_MODULE = "coopctl.plants.rod"
MAY_IMPORT_ROD = {"coopctl/plants/registry.py": "the registry lists the built-in plants"}

ALLOWED = {
    # the compiled stack: the rod's kernel builders beside the general one (native/ takes any plant's kernel)
    "coopctl/kernel.py": "the rod's kernel (its ETD2RK step, rest points, loop splits) beside the general RK4 one",
    "coopctl/export.py": "the rod's export (its table's x and alpha fields, its vectors' names) beside the general one",
    # the rod's parts of the prediction layer (the rollouts themselves take the run's plant's kernel)
    "coopctl/rollout.py": "rest_batch, the rod's rest points in a batch, sizes its margins by the rod's count",
    "coopctl/native/vm.py": "the VM backend is the rod's (refused for other plants): the rod's sizes",
    # the governors that move the reference in the rod's two components, bounded by its intervals
    "governors/erg.py": "the navigation field repels from the rod's alpha interval and x bounds",
    "governors/mpc.py": "the QP bounds the reference by the rod's alpha interval and x bounds",
    # a false positive of the identifier check
    "coopctl/plotting.py": "plant-agnostic, but matplotlib's alpha= keyword (transparency) is the rod's name",
    # the paper's own application
    "paper_repro/__main__.py": "the paper's reproduction: the rod's own application",
    "paper_repro/figures.py": "the paper's figures: the rod's own application",
    "paper_repro/__init__.py": "the paper's published metrics, the rod's ISE/IAE of alpha",
}
"""Modules outside the rod's package that still name it, with the reason."""

NAMESAKES = {
    "governors/oinf.py": {"epsilon": "Gilbert and Tan's steady-state tightening of O-infinity ([governor.oinf] epsilon,"
                                     " issue 36's key), not the rod controller's epsilon"},
}
"""Names a plant-agnostic module shares with the rod by coincidence, each with the reason: only these names are
passed over in that module, every other rod name still fails it."""


def rod_names() -> set[str]:
    """Every name the rod declares, from its own records (more than one letter; see the module's doc)."""
    names = {*RodPlant.state_names(), *RodPlant.reference_names(), *(q.name for q in RodPlant.inputs),
             *RodPlant.constraint_names, *symbols().signals}
    for record in (RodPlant.Params, RodPlant.Controller, RodPlant.Constraints, RodPlant.Initial, RodPlant.Reference):
        names |= {f.name for f in dataclasses.fields(record)}
    for record, shared in ((RodPlant.Disturbances, DisturbanceConfig), (RodPlant.Uncertainty, UncertaintyConfig)):
        names |= {f.name for f in dataclasses.fields(record)} - {f.name for f in dataclasses.fields(shared)}
    names = {n for n in names if len(n) > 1}
    names |= rod_module_names() | rod_class_members()
    # the rod's metrics named after its states (ise_alpha, max_alpha, ...; not the shared settling_time)
    names |= {m for m in (*RodPlant.metric_names, *ROBUST_METRIC_NAMES) if set(m.split("_")) & names}
    return names


def _constants(paths) -> set[str]:
    out: set[str] = set()
    for path in paths:
        for node in ast.parse(path.read_text(encoding="utf-8")).body:
            targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(
                node, ast.AnnAssign) else []
            for target in targets:
                for n in ast.walk(target):
                    if isinstance(n, ast.Name) and n.id.isupper() and not n.id.startswith("_"):
                        out.add(n.id)
    return out


def rod_module_names() -> set[str]:
    """The rod package's module-level constants (upper-case names: its indices, sizes and name tables,
    ``IA``, ``N_STATE``, ``SIGNAL_NAMES``, ...), read from its sources with ``ast``: a module that
    imports one of them (through a re-export, too) depends on the rod's layout.  Names that a module
    outside the package defines too (``STEPS``, ``METRIC_NAMES``, ...) are namesakes, left out."""
    return _constants(sorted((ROOT / ROD).glob("*.py"))) - _constants(_modules().values())


def rod_class_members() -> set[str]:
    """Fields and public methods of the rod's constraint set beyond what the plant interface promises
    of it (``vector``, ``tightened``, ``build``, ``config``, ``project_reference``): ``steady_alpha``,
    ``admissible_reference_alpha``, ..."""
    members = {f.name for f in dataclasses.fields(ConstraintSet)}
    members |= {n for n, v in vars(ConstraintSet).items() if callable(v) or isinstance(v, (classmethod, property))}
    return {n for n in members if not n.startswith("_")} - PROMISED


PROMISED = {"vector", "tightened", "build", "config", "vector_names", "enabled", "project_reference"}
"""What the plant interface promises of a constraint set (``Plant.constraint_set``, ``Plant.tighten``; its
steady-state interval through ``Plant.reference_interval`` and ``Plant.with_reference_interval``)."""


def _modules() -> dict[str, Path]:
    out = {}
    for top in PACKAGES:
        for path in sorted((ROOT / top).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            if "__pycache__" not in path.parts and not rel.startswith(ROD):
                out[rel] = path
    return out


def _resolve(node: ast.ImportFrom, rel: str) -> str:
    if node.level == 0:
        return node.module or ""
    parts = rel[:-3].split("/")
    if parts[-1] == "__init__":
        parts.pop()
    base = parts[:len(parts) - node.level]
    return ".".join(base + ([node.module] if node.module else []))


def violations(rel: str, source: str, names: set[str]) -> list[str]:
    """What module ``rel`` names of the rod (sorted names, then ``import <module>`` entries)."""
    tree = ast.parse(source)
    found: set[str] = set()
    imports: set[str] = set()
    for n in ast.walk(tree):
        if isinstance(n, ast.Name):
            hit = n.id
        elif isinstance(n, ast.Attribute):
            hit = n.attr
        elif isinstance(n, (ast.keyword, ast.arg)):
            hit = n.arg
        elif isinstance(n, ast.Constant) and isinstance(n.value, str):
            hit = n.value
            if hit.startswith(ROD_MODULE + "."):  # a module named for a lazy import (a table of modules)
                imports.add(hit)
        elif isinstance(n, ast.ImportFrom):
            mod = _resolve(n, rel)
            if mod == ROD_MODULE or mod.startswith(ROD_MODULE + "."):
                imports.add(mod)
            elif mod == ROD_MODULE.rpartition(".")[0] and any(a.name == "rod" for a in n.names):
                imports.add(ROD_MODULE)
            continue
        elif isinstance(n, ast.Import):
            imports |= {a.name for a in n.names if a.name.startswith(ROD_MODULE)}
            continue
        else:
            continue
        if hit in names:
            found.add(hit)
    if rel in MAY_IMPORT_ROD:
        imports = set()
    return [*sorted(found), *(f"import {m}" for m in sorted(imports))]


def test_the_names_come_from_the_rod_s_records():
    names = rod_names()
    for expected in ("alpha", "beta", "T_max", "m_a", "f_t", "alpha_upper", "tangential_margin", "k_pbeta"):
        assert expected in names


def test_the_check_can_fail():
    names = rod_names()
    assert violations("coopctl/x.py", "def f(p):\n    return p.T_max\n", names) == ["T_max"]
    assert violations("coopctl/x.py", "d = {'alpha': 1}\n", names) == ["alpha"]
    assert violations("coopctl/x.py", "from .plants.rod.model import STATE\n", names) == [
        "import coopctl.plants.rod.model"]
    assert violations("coopctl/x.py", '"""alpha and beta in prose."""\nmsg = "max alpha"\n', names) == []
    # the rod's layout through a re-export, its constraint set's own members, its metrics by key
    assert violations("coopctl/x.py", "from .kernel import IA\ny = s[IA]\n", names) == ["IA"]
    assert violations("coopctl/x.py", "lo, hi = cset.steady_alpha\n", names) == ["steady_alpha"]
    assert violations("coopctl/x.py", "e = m['ise_alpha']\n", names) == ["ise_alpha"]
    # not the interface's promises, nor a namesake constant defined outside the package too
    assert violations("coopctl/x.py", "g = cset.vector(); STEPS = 3\n", names) == []


def test_no_module_outside_the_rod_package_names_the_rod():
    names = rod_names()
    print("\nmodules outside coopctl/plants/rod/ allowed to name the rod (not plant-agnostic yet):")
    for rel, why in ALLOWED.items():
        print(f"  {rel}: {why}")
    bad, stale = {}, []
    for rel, path in _modules().items():
        found = [n for n in violations(rel, path.read_text(encoding="utf-8"), names) if n not in NAMESAKES.get(rel, {})]
        if found and rel not in ALLOWED:
            bad[rel] = found
        elif not found and rel in ALLOWED:
            stale.append(rel)
    assert not bad, f"modules outside {ROD} that name the rod's states, parameters or constraints: {bad}"
    assert not stale, f"plant-agnostic now: remove from ALLOWED: {stale}"
    assert set(ALLOWED) <= set(_modules()), "ALLOWED names a module that does not exist"
    for rel, shared in NAMESAKES.items():  # a namesake that no longer occurs, or is no rod name, is stale
        assert set(shared) <= set(violations(rel, _modules()[rel].read_text(encoding="utf-8"), names)), rel
