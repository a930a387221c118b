"""The worker side of a sweep: the frozen experiment it receives and :func:`run_point`.

Workers receive the resolved :class:`coopctl.config.Experiment`, pickled once
in the parent by :func:`freeze`, never experiment data to parse again, and
the sweep's version record, so that no point starts a git subprocess.
"""

from __future__ import annotations

import contextlib
import copyreg
import io
import os
import pickle
import threading
import traceback
from collections.abc import Iterator, Mapping
from types import MappingProxyType
from typing import Any

from .. import metrics
from ..config import Experiment
from ..metrics import compute_metrics
from ..results import write_run
from ..simulation import simulate

__all__ = ["freeze", "run_point"]


def _mappingproxy(data: dict[str, Any]) -> MappingProxyType:
    return MappingProxyType(data)


def freeze(exp: Experiment) -> bytes:
    """Pickle a resolved experiment for a worker.

    ``Experiment`` holds read-only ``MappingProxyType`` tables, which pickle
    cannot handle; this pickler writes them as a call rebuilding the proxy,
    so the worker gets the same frozen records without parsing anything, and
    no process-wide pickle registration is needed.
    """
    buf = io.BytesIO()
    pickler = pickle.Pickler(buf, protocol=pickle.HIGHEST_PROTOCOL)
    pickler.dispatch_table = copyreg.dispatch_table.copy()
    pickler.dispatch_table[MappingProxyType] = lambda m: (_mappingproxy, (dict(m),))
    pickler.dump(exp)
    return buf.getvalue()


_version_lock = threading.Lock()
_version_depth = 0
_version_saved: Any = None


@contextlib.contextmanager
def _known_version(info: Mapping[str, Any]) -> Iterator[None]:
    """Serve ``coopctl.metrics.version_info`` from the sweep's manifest while a point runs.

    ``compute_metrics`` asks git for the commit on every call; the sweep has
    already recorded it once, so a point must not start a git subprocess.
    Reference-counted under a lock: Dask may run several points per process
    on threads.
    """
    global _version_depth, _version_saved

    if not hasattr(metrics, "version_info"):  # metrics no longer asks git: nothing to stand in for
        yield
        return
    with _version_lock:
        if _version_depth == 0:
            _version_saved = metrics.version_info
            metrics.version_info = lambda: dict(info)
        _version_depth += 1
    try:
        yield
    finally:
        with _version_lock:
            _version_depth -= 1
            if _version_depth == 0:
                metrics.version_info = _version_saved


def run_point(frozen: bytes, trajectory_dir: str | None, version: Mapping[str, Any]) -> dict[str, Any]:
    """Run one point; never raises: an error is returned as ``{"metrics": {}, "error": ...}``.

    Top level so that process pools and Dask workers can pickle it.

    Parameters
    ----------
    frozen
        The resolved experiment from :func:`freeze`.
    trajectory_dir
        Folder for trajectory.csv, metrics.json and config.toml, or ``None``.
    version
        ``coopctl_version`` / ``git_commit`` of the sweep's manifest.
    """
    # the sweep runs one worker per core: a robust point's ensemble stays on one thread
    os.environ.setdefault("COOPCTL_THREADS", "1")
    try:
        exp = pickle.loads(frozen)
        with _known_version(version):
            traj = simulate(exp)
            if trajectory_dir is not None:
                metrics = write_run(traj, trajectory_dir, figure=False)
            else:
                metrics = compute_metrics(traj)
        return {"metrics": metrics, "error": None}
    except Exception as exc:  # a failed point is recorded, the sweep goes on
        return {"metrics": {}, "error": f"{type(exc).__name__}: {exc}",
                "traceback": traceback.format_exc(limit=3)}
