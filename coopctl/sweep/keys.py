"""Cache keys: what a point's result depends on, hashed.

A point's key covers its resolved configuration and a fingerprint of the
code that computes it: every source file of the ``coopctl`` and
``governors`` packages (hashed once per sweep), and, for a plug-in governor
(``kind = "package.module:ClassName"``), that module's source file.  Editing
any of them changes the key, so a re-run recomputes instead of serving a
stale result.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import coopctl
import governors
from coopctl.plugins import LOADED_SOURCES, locate

from .grid import canonical_json

__all__ = ["code_fingerprint", "plugin_fingerprint", "point_key"]

# Source files hashed into the code fingerprint.  ".c" / ".h": compiled kernels may live beside the Python.
SOURCE_SUFFIXES = (".py", ".c", ".h")

_loaded_plugins: dict[str, str] = {}
"""Plug-in module -> hash of the source it was last (re)loaded from in this process."""


def _package_dirs() -> list[Path]:
    return [Path(coopctl.__file__).resolve().parent, Path(governors.__file__).resolve().parent]


def code_fingerprint() -> str:
    """Hash of the coopctl and governors sources (relative paths and contents).

    Reads a few dozen small files: called once per sweep, never per point.
    """
    digest = hashlib.sha256()
    for root in _package_dirs():
        files = sorted(p for p in root.rglob("*") if p.suffix in SOURCE_SUFFIXES and p.is_file()
                       and "__pycache__" not in p.parts)
        for path in files:
            digest.update(f"{root.name}/{path.relative_to(root).as_posix()}\0".encode())
            digest.update(path.read_bytes())
            digest.update(b"\0")
    return digest.hexdigest()[:16]


def plugin_fingerprint(kind: str, plugin_path: Sequence[str] = (), section: str = "governor") -> str | None:
    """Hash of a plug-in's module source (a governor's, or with ``section = "plant"`` a plant's), or ``None``
    for a registry kind (or an entry point).

    The module file is located as the registries locate it (:func:`coopctl.plugins.locate`:
    ``plugin_path``, then the installed import path).  When the
    module is already imported in this process from another version of the
    source (edited since), it is reloaded, so that the serial executor and
    forked workers run the code whose hash keys their results.  Only the
    module itself is hashed, not helpers it imports from elsewhere.
    """
    if ":" not in kind:
        return None

    module = kind.partition(":")[0]
    origin = locate(kind, plugin_path, section)
    if origin is None or not Path(origin).is_file():
        # nothing to hash: the point resolves (and fails) in the worker with the loader's message
        return hashlib.sha256(f"unlocated:{module}".encode()).hexdigest()[:16]
    source_hash = hashlib.sha256(Path(origin).read_bytes()).hexdigest()[:16]
    own = any(Path(origin).resolve().is_relative_to(d) for d in _package_dirs())  # reloading those is never needed
    # the source the loader ran is known (coopctl.plugins.LOADED_SOURCES): never re-run that same source, whose
    # classes the parsed experiments hold (a re-run makes new classes: pickling those experiments fails)
    loaded = _loaded_plugins.get(module, LOADED_SOURCES.get(module))
    if module in sys.modules and loaded != source_hash and not own:
        _reexecute(sys.modules[module])
    _loaded_plugins[module] = source_hash
    return source_hash


def _reexecute(module: Any) -> None:
    """Run ``module``'s source again in its own namespace, from the file it was loaded from.

    Not :func:`importlib.reload`: that looks the module up again on ``sys.path``, where a plug-in
    found through ``governor.plugin_path`` / ``--plugin-path`` is not (``ModuleNotFoundError: spec
    not found``, issue 31).  The module's own spec knows its file and loader, found as
    :func:`coopctl.plugins.locate` found them.
    """
    spec = getattr(module, "__spec__", None)
    if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
        importlib.reload(module)  # not loaded from a file by a path finder: the ordinary reload
        return
    spec.loader.exec_module(module)


def point_key(config: Mapping[str, Any], code: str, plugin: str | None) -> str:
    """Key of a point: hash of its resolved configuration and the code fingerprints."""
    text = canonical_json({"config": config, "code": code, "plugin": plugin})
    return hashlib.sha256(text.encode()).hexdigest()[:16]
