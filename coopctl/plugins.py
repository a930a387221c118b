"""Finding a plug-in class named by an experiment file, without running anything merely to reject it.

The governors (``[governor] kind``) and the plants (``[plant] kind``) are plug-ins named the same three
ways: a registry name, an installed entry point, or ``"package.module:ClassName"``.  This module holds
the rules they share, written once, so that both kinds of plug-in are found under the same rules:

- a ``module:Class`` kind's module is located on :func:`plugin_search_path` (the folders given, then
  the installed import path, never the current directory) without executing it or its parent
  packages, and its source must define a top-level ``class ClassName`` before it is imported;
- an entry point must be unique in its group and of the form ``package.module:Class``.

Every failure is a one-line :class:`coopctl.spec.ConfigError` naming the key (``governor.kind``,
``plant.kind``).
"""

from __future__ import annotations

import ast
import hashlib
import importlib
import importlib.machinery
import importlib.metadata
import importlib.util
import inspect
import keyword
import os
import re
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from .spec import ConfigError

__all__ = ["Registry", "plugin_search_path", "load_class", "load_entry_point", "locate", "valid_kind", "ENTRY_NAME"]

ENTRY_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_\-]*\Z")
"""The form of a bare (entry-point) kind name."""


LOADED_SOURCES: dict[str, str] = {}
"""Module name to the hash (sha256, 16 hex digits) of the source a ``module:Class`` kind's module was first
imported from in this process, by :func:`load_class`."""


def plugin_search_path(plugin_path: Iterable[str] = ()) -> list[str]:
    """Where a ``module:Class`` kind's top-level module is looked for, in order.

    The folders of ``plugin_path``, then ``sys.path`` without the current directory (``""``, ``"."``
    or any entry that is the current directory: ``python -m`` and ``python -c`` put it there, a
    console script does not; leaving it out makes both behave the same).
    """
    cwd = os.path.realpath(os.getcwd())
    explicit = [os.path.abspath(p) for p in plugin_path]
    installed = [p for p in sys.path if isinstance(p, str) and p not in ("", ".")
                 and os.path.realpath(p) != cwd]
    return [*explicit, *(p for p in installed if p not in explicit)]


def valid_kind(kind: str) -> bool:
    """True when ``kind`` has the form ``package.module:ClassName`` (dotted Python names, one colon)."""
    module_name, _, attr = kind.partition(":")
    parts = module_name.split(".")
    return (all(p.isidentifier() and not keyword.iskeyword(p) for p in parts)
            and attr.isidentifier() and not keyword.iskeyword(attr))


def load_class(kind: str, plugin_path: Sequence[str], section: str) -> Any:
    """The object ``ClassName`` of a ``"package.module:ClassName"`` kind, checked before it is imported.

    Parameters
    ----------
    kind
        The kind string; :func:`valid_kind` must hold.
    plugin_path
        Folders searched first (``<section>.plugin_path``, ``--plugin-path``).
    section
        The experiment file's section that names the kind (``"governor"``, ``"plant"``): the messages
        name ``<section>.kind``.

    Raises
    ------
    ConfigError
        A module that cannot be found or has no Python source, a source without that class, or a
        module that fails to import.
    """
    module_name, _, attr = kind.partition(":")
    search = plugin_search_path(plugin_path)
    spec, source = _module_source(kind, module_name, search, section)
    if not _defines_class(source, attr):
        raise ConfigError(f"{section}.kind = {kind!r}: module {module_name!r} defines no top-level class {attr!r}")
    fresh = module_name not in sys.modules
    try:
        module = _import(module_name, spec, search)
        if fresh and getattr(spec, "origin", None):
            # what was run, so that a sweep's fingerprint re-runs a module only once edited (sweep/keys.py)
            LOADED_SOURCES[module_name] = hashlib.sha256(Path(spec.origin).read_bytes()).hexdigest()[:16]
        return getattr(module, attr)
    except Exception as exc:  # any failure of the plug-in's own code is a configuration error here
        raise ConfigError(f"{section}.kind = {kind!r}: cannot load it ({type(exc).__name__}: "
                          f"{' '.join(str(exc).split())})") from None


def load_entry_point(kind: str, group: str, section: str, known: str) -> tuple[str, Any] | None:
    """``(value, object)`` of the installed entry point named ``kind`` in ``group``; ``None`` when there is none.

    Parameters
    ----------
    kind
        A bare name.
    group
        The entry-point group (``"coopctl.governors"``, ``"coopctl.plants"``).
    section
        The section naming the kind, for the messages.
    known
        The text listing the known kinds, for the message of a malformed name.

    Raises
    ------
    ConfigError
        A malformed name, several entry points of that name, one not of the form
        ``package.module:Class``, or one that fails to load.
    """
    if not ENTRY_NAME.match(kind):
        raise ConfigError(f"unknown {section}.kind = {kind!r}; {known}")
    found = [ep for ep in importlib.metadata.entry_points(group=group) if ep.name == kind]
    if not found:
        return None
    if len({ep.value for ep in found}) > 1:
        raise ConfigError(f"{section}.kind = {kind!r}: {len(found)} installed entry points of that name in "
                          f"{group!r} ({', '.join(sorted({ep.value for ep in found}))}); allowed one")
    ep = found[0]
    if not re.fullmatch(r"[\w.]+:[\w]+", ep.value.replace(" ", "")):
        raise ConfigError(f"{section}.kind = {kind!r}: its entry point {ep.value!r} is not 'package.module:Class'")
    try:
        return ep.value, ep.load()
    except Exception as exc:  # the plug-in's own failure, reported as configuration
        raise ConfigError(f"{section}.kind = {kind!r}: cannot load its entry point {ep.value!r} "
                          f"({type(exc).__name__}: {' '.join(str(exc).split())})") from None


def locate(kind: str, plugin_path: Sequence[str] = (), section: str = "governor") -> Path | None:
    """The source file of a ``module:Class`` kind's module, located as :func:`load_class` does
    (nothing imported); ``None`` for a registry name, an entry point or a module not found."""
    if ":" not in kind:
        return None
    module_name = kind.partition(":")[0]
    try:
        spec, _ = _module_source(kind, module_name, plugin_search_path(plugin_path), section)
    except ConfigError:
        return None
    return Path(spec.origin) if spec is not None and spec.origin else None


def _module_source(kind: str, module_name: str, search: list[str], section: str) -> tuple[Any, str]:
    """The spec and source text of ``module_name``, located on ``search`` without executing it or its
    parent packages (already imported ones are taken as they are: nothing new runs)."""
    if module_name in sys.modules:
        spec = getattr(sys.modules[module_name], "__spec__", None)
        where = getattr(spec, "origin", None)
        found = importlib.machinery.PathFinder.find_spec(module_name, search) if "." not in module_name else None
        if where and found is not None and found.origin and Path(found.origin).resolve() != Path(where).resolve():
            # one module name per process: never hand back another folder's module under this name
            raise ConfigError(f"{section}.kind = {kind!r}: module {module_name!r} is loaded from {where} already; "
                              f"a second module of that name ({found.origin}) cannot be loaded in this process: "
                              "rename one")
    else:
        spec, path = None, search
        parts = module_name.split(".")
        for i in range(len(parts)):
            name = ".".join(parts[: i + 1])
            if name in sys.modules:
                spec = getattr(sys.modules[name], "__spec__", None)
            else:
                # PathFinder only looks at files: unlike importlib.util.find_spec it never imports
                # the parent package to read its __path__
                spec = importlib.machinery.PathFinder.find_spec(name, path)
            if spec is None:
                here = importlib.machinery.PathFinder.find_spec(name, [os.getcwd()]) if i == 0 else None
                if here is not None and here.origin:
                    # found only in the current folder, which is never searched (see plugin_search_path)
                    raise ConfigError(f"{section}.kind = {kind!r}: module {name!r} is in the current folder "
                                      f"({here.origin}), but the current directory is not searched; add "
                                      f'{section}.plugin_path = ["."] to the experiment file (relative to its '
                                      "folder) or pass --plugin-path .")
                where = "the plug-in path or the installed import path" if i == 0 else f"package {parts[i - 1]!r}"
                raise ConfigError(f"{section}.kind = {kind!r}: cannot load it (no module {name!r} on {where}; "
                                  "the current directory is not searched: give its folder with "
                                  f"--plugin-path DIR or {section}.plugin_path)")
            path = spec.submodule_search_locations
            if i < len(parts) - 1 and path is None:
                raise ConfigError(f"{section}.kind = {kind!r}: {name!r} is a module, not a package")
    origin = getattr(spec, "origin", None) if spec is not None else None
    if not origin or not str(origin).endswith(".py"):
        raise ConfigError(f"{section}.kind = {kind!r}: module {module_name!r} has no Python source file; "
                          f"a {section} plug-in is a .py module")
    try:
        with open(origin, "rb") as fh:
            return spec, fh.read().decode("utf-8", errors="replace")
    except OSError as exc:
        raise ConfigError(f"{section}.kind = {kind!r}: cannot read {origin} ({exc.strerror})") from None


def _import(module_name: str, spec: Any, search: list[str]) -> Any:
    """Import ``module_name`` from where :func:`_module_source` found it.

    Its top-level package is loaded from the spec found on ``search`` (so a plug-in folder need not be
    on ``sys.path``, and the current directory is never consulted); the rest of the dotted name then
    imports through that package's ``__path__`` as usual.
    """
    if module_name in sys.modules:
        return sys.modules[module_name]
    top = module_name.split(".")[0]
    if top not in sys.modules:
        top_spec = spec if top == module_name else importlib.machinery.PathFinder.find_spec(top, search)
        module = importlib.util.module_from_spec(top_spec)
        sys.modules[top] = module
        try:
            top_spec.loader.exec_module(module)
        except BaseException:
            sys.modules.pop(top, None)
            raise
    return importlib.import_module(module_name)  # a plug-in: its module is named by the experiment file


def _defines_class(source: str, name: str) -> bool:
    try:
        tree = ast.parse(source)
    except (SyntaxError, ValueError, RecursionError):
        return False
    return any(isinstance(node, ast.ClassDef) and node.name == name for node in tree.body)


class Registry:
    """Kinds of one plug-in section by name: the built-ins, those registered from Python, installed entry
    points and ``"package.module:ClassName"`` (the rules of this module), for ``[governor]`` and ``[plant]``.

    Parameters
    ----------
    section
        The file's section, as messages name it (``"governor"``: ``governor.kind``).
    base, base_name
        The class every kind must subclass, and how messages name it.
    builtin
        The built-in kinds, ``{name: class}``; no plug-in may take one of these names.
    group
        The entry-point group of installed plug-ins.
    entry_hint
        What a message about an entry point named unlike its class adds (why the names must agree).
    clashes
        ``clashes(cls, builtin_cls)``: whether a plug-in ``cls`` whose ``name`` is a built-in's takes that
        name from it (by default: any other class does).
    """

    def __init__(self, section: str, base: type, base_name: str, builtin: dict[str, type], group: str,
                 entry_hint: str = "", clashes: Any = None) -> None:
        self.section, self.base, self.base_name, self.group, self.entry_hint = (section, base, base_name, group,
                                                                                entry_hint)
        self.builtin = dict(builtin)
        """The built-in kinds."""
        self.kinds = dict(builtin)
        """Every kind known by name in this process: the built-ins and those added by :meth:`register`."""
        self._clashes = clashes or (lambda cls, builtin_cls: cls is not builtin_cls)

    def register(self, cls: type) -> type:
        """Add a class under ``cls.name`` (usable as a decorator).

        Raises
        ------
        TypeError
            If ``cls`` is not a named subclass of the base.
        ValueError
            If ``cls.name`` is a built-in kind of another class.
        """
        if not (isinstance(cls, type) and issubclass(cls, self.base)) or not getattr(cls, "name", ""):
            raise TypeError(f"a {self.section} must subclass {self.base_name} and set a name")
        if cls.name in self.builtin and self.builtin[cls.name] is not cls:
            raise ValueError(f"{self.section} name {cls.name!r} is a built-in kind; allowed any other name "
                             f"(built-in: {', '.join(sorted(self.builtin))})")
        self.kinds[cls.name] = cls
        return cls

    def known_text(self) -> str:
        """The known kinds, as an unknown kind's message lists them."""
        return (f"known kinds: {', '.join(sorted(self.kinds))}, an installed plug-in (entry-point group "
                f"{self.group!r}), or 'package.module:ClassName'")

    def resolve(self, kind: str, plugin_path: Sequence[str] = ()) -> type:
        """The class of a kind: a registered name, an entry point, or ``"package.module:ClassName"``.

        Raises
        ------
        ConfigError
            One line naming ``<section>.kind``: an unknown kind (listing the known ones), a malformed
            string, a module that cannot be found or loaded, a class that is not a concrete subclass of
            the base, or a plug-in named like a built-in.
        """
        if kind in self.kinds:
            return self.kinds[kind]
        key = f"{self.section}.kind = {kind!r}"
        if ":" not in kind:
            found = load_entry_point(kind, self.group, self.section, self.known_text())
            if found is None:
                raise ConfigError(f"unknown {key}; {self.known_text()}")
            value, cls = found
            cls = self.check(kind, cls)
            if cls.name != kind:
                raise ConfigError(f"{key}: the entry point's class {value!r} is named {cls.name!r}; allowed an "
                                  f"entry point named as its class's `name`{self.entry_hint}")
            return cls
        if not valid_kind(kind):
            raise ConfigError(f"{key}: allowed a registry name ({', '.join(sorted(self.kinds))}) or "
                              "'package.module:ClassName' (dotted Python names, one colon, a class name)")
        return self.check(kind, load_class(kind, plugin_path, self.section))

    def check(self, kind: str, cls: Any) -> type:
        """``cls``, a plug-in loaded for ``kind``, if it is a concrete, named subclass of the base that
        takes no built-in's name; else a :class:`ConfigError` naming ``<section>.kind``."""
        key = f"{self.section}.kind = {kind!r}"
        if not (isinstance(cls, type) and issubclass(cls, self.base)):
            raise ConfigError(f"{key} does not subclass {self.base_name}")
        if inspect.isabstract(cls):
            missing = ", ".join(sorted(getattr(cls, "__abstractmethods__", ())))
            raise ConfigError(f"{key} is an abstract class (does not implement {missing}): allowed a concrete "
                              f"subclass of {self.base_name}")
        if not getattr(cls, "name", ""):
            raise ConfigError(f"{key}: the class sets no `name`; allowed a named {self.section}")
        builtin = self.builtin.get(cls.name)
        if builtin is not None and self._clashes(cls, builtin):
            raise ConfigError(f"{key}: its name {cls.name!r} is a built-in kind; allowed any other name "
                              f"(built-in: {', '.join(sorted(self.builtin))})")
        return cls
