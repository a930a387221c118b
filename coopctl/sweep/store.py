"""The point store: ``DIR/points/<key>.json``, validated on every read, and the folder's lock.

A point file holds::

    {"format": 2, "key": ..., "config": {resolved experiment}, "code": ..., "plugin": ...,
     "result": {"metrics": {...}, "error": null | "...", "traceback": ...},
     "content_hash": sha256 of the canonical JSON of everything above}

:meth:`PointStore.load` returns the result only if the file parses, has that
schema, its content hash matches and it holds the expected point; otherwise
it says why, and the sweep recomputes the point.  Files are written to a
temporary name and renamed, so a killed sweep never leaves half a file.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

from ..config import dump_experiment
from ..results import json_safe
from ..spec import ConfigError
from .grid import Point, canonical_json

__all__ = ["PointStore", "SweepBusyError", "atomic_write", "folder_lock"]

FORMAT = 2
"""Point file format (1: the metrics alone, before the store validated its files)."""
LOCK_NAME = ".sweep.lock"


class SweepBusyError(ConfigError):
    """Another sweep holds the output folder's lock (and waiting was not allowed)."""


def atomic_write(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename (readers never see half a file)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _content_hash(payload: Mapping[str, Any]) -> str:
    return hashlib.sha256(canonical_json(payload).encode()).hexdigest()


class PointStore:
    """The ``points/`` folder of a sweep.

    Parameters
    ----------
    out
        The sweep's output folder (``points/`` is created inside it).
    """

    def __init__(self, out: Path) -> None:
        self.dir = Path(out) / "points"
        self.dir.mkdir(parents=True, exist_ok=True)

    def path(self, key: str) -> Path:
        """The point file of ``key``."""
        return self.dir / f"{key}.json"

    def trajectory_dir(self, key: str) -> Path:
        """Where a point's trajectory.csv goes when the sweep saves trajectories."""
        return self.dir / key

    def load(self, key: str, config: Mapping[str, Any]) -> tuple[dict[str, Any] | None, str | None]:
        """Read the stored result of a point.

        Returns
        -------
        (result, problem)
            ``(result, None)`` for a valid file; ``(None, None)`` when there is
            no file; ``(None, reason)`` for a file that must be recomputed.
        """
        path = self.path(key)
        try:
            text = path.read_text()
        except FileNotFoundError:
            return None, None
        except (OSError, UnicodeDecodeError) as exc:
            return None, f"cannot be read ({exc})"
        if not text.strip():
            return None, "is empty"
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as exc:
            return None, f"is not valid JSON ({exc})"
        problem = _schema_problem(doc)
        if problem:
            return None, problem
        body = {k: v for k, v in doc.items() if k != "content_hash"}
        if _content_hash(body) != doc["content_hash"]:
            return None, "does not match its content hash (edited or corrupted)"
        if doc["key"] != key or canonical_json(doc["config"]) != canonical_json(config):
            return None, "holds another point's result"
        return doc["result"], None

    def save(self, key: str, point: Point, code: str, plugin: str | None,
             result: Mapping[str, Any]) -> dict[str, Any]:
        """Store a point's result with its resolved config and content hash (and its config.toml).

        Returns
        -------
        dict
            The result as stored (JSON types, non-finite floats as text), the
            same as :meth:`load` will return.
        """
        # key order kept (it is the table's column order); the hash is over the sorted form
        body = json.loads(json.dumps(json_safe({"format": FORMAT, "key": key, "config": point.config, "code": code,
                                                "plugin": plugin, "result": result}), allow_nan=False))
        doc = {**body, "content_hash": _content_hash(body)}
        # the human-readable resolved config, e.g. to re-run the point with `coopctl run`; written first,
        # because the JSON file is what marks the point done
        atomic_write(self.dir / f"{key}.toml", dump_experiment(point.experiment))
        atomic_write(self.path(key), json.dumps(doc, indent=1) + "\n")
        return body["result"]


def _schema_problem(doc: Any) -> str | None:
    """Why ``doc`` is not a point file of the current format, or ``None``."""
    if not isinstance(doc, dict):
        return f"is not a point file (a JSON {type(doc).__name__}, expected an object)"
    if doc.get("format") != FORMAT:
        return f"has format {doc.get('format')!r}, expected {FORMAT} (written by another coopctl version)"
    for name, kind in (("key", str), ("config", dict), ("code", str), ("result", dict), ("content_hash", str)):
        if not isinstance(doc.get(name), kind):
            return f"has no valid {name!r} field"
    result = doc["result"]
    if not isinstance(result.get("metrics"), dict):
        return "has no metrics table in its result"
    error = result.get("error")
    if error is not None and not isinstance(error, str):
        return "has an error field that is not text"
    if error is None and not result["metrics"]:
        return "has neither metrics nor an error"
    return None


@contextlib.contextmanager
def folder_lock(out: Path, wait: bool = True, report: Callable[[str], None] | None = None) -> Iterator[None]:
    """Hold ``DIR/.sweep.lock`` (``fcntl.flock``) while a sweep writes into ``DIR``.

    A second sweep into the same folder waits for the first (``wait=True``,
    saying so once through ``report``) and then reuses its points; with
    ``wait=False`` it raises :class:`SweepBusyError`.  The lock goes with the
    process, so a killed sweep never leaves the folder locked.  (``flock`` is
    advisory and local: it does not guard a folder shared over NFS between
    hosts.)
    """
    path = Path(out) / LOCK_NAME
    with open(path, "a+") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.seek(0)
            holder = fh.read().strip() or "unknown"
            message = f"{out} is in use by another sweep (pid {holder})"
            if not wait:
                raise SweepBusyError(f"{message}; wait for it to finish, or choose another --out") from None
            if report is not None:
                report(f"{message}; waiting for it to finish")
            fcntl.flock(fh, fcntl.LOCK_EX)
        fh.seek(0)
        fh.truncate()
        fh.write(f"{os.getpid()}\n")
        fh.flush()
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)
