"""Running a sweep: resolve every point once, serve valid stored results, run the rest on one executor path.

Every executor is a :class:`concurrent.futures.Executor`: :class:`InlineExecutor`
(``"serial"``), :class:`concurrent.futures.ProcessPoolExecutor` (``"process"``)
or a Dask client's ``get_executor()`` (``"dask"``).  Workers receive the
frozen :class:`coopctl.config.Experiment` (pickled once in the parent), never
experiment data to parse again (:mod:`.worker`).

A worker process that dies (SIGKILL, out of memory) breaks a process pool
and every point in flight with it.  The pool is recreated; the points that
were in flight are re-run one at a time in a pool of their own, and a point
whose worker dies while it runs alone is recorded as failed.  The others
complete normally.
"""

from __future__ import annotations

import concurrent.futures
import json
import os
import sys
import time
from collections import deque
from collections.abc import Callable, Iterator, Mapping
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqdm import tqdm

from .. import __version__, metrics
from ..spec import ConfigError
from .grid import Point, invalid_point_key, resolve_point
from .keys import code_fingerprint, plugin_fingerprint, point_key
from .outputs import build_rows, write_table
from .spec import SweepSpec
from .store import PointStore, atomic_write, folder_lock
from .worker import freeze, run_point

__all__ = ["run_sweep", "execute", "SweepRows", "InlineExecutor", "EXECUTORS", "WORKER_LOST"]

EXECUTORS = ("process", "serial", "dask")
MAX_NOTICES = 20
"""Unusable point files named one line each on stderr; beyond, one summary line (all are in the manifest)."""
WORKER_LOST = "WorkerLost: the worker process died while running this point (killed by a signal, or out of memory)"


# --- executors ----------------------------------------------------------------------------------------------

class InlineExecutor(concurrent.futures.Executor):
    """An executor that runs each call at submission, in this process (``--executor serial``)."""

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> concurrent.futures.Future:
        fut: concurrent.futures.Future = concurrent.futures.Future()
        try:
            fut.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # run_point does not raise; anything else is the caller's to see
            fut.set_exception(exc)
        return fut


@dataclass
class _Backend:
    """How to make executors of one kind, and how many calls to keep in flight."""

    make: Callable[[int | None], concurrent.futures.Executor]
    window: int


def _backend(executor: str, jobs: int | None, scheduler: Any) -> tuple[_Backend, Callable[[], None]]:
    """The executor factory of ``--executor`` and a function releasing what it opened."""
    if executor == "serial":
        return _Backend(lambda n: InlineExecutor(), 1), lambda: None
    if executor == "process":
        workers = jobs or os.cpu_count() or 1
        # at most `workers` points in flight: a dying worker then implicates no more than that many
        return (_Backend(lambda n: concurrent.futures.ProcessPoolExecutor(max_workers=n or workers), workers),
                lambda: None)
    try:
        from distributed import Client  # optional: the 'dask' extra
    except ImportError:
        raise ConfigError("--executor dask needs the 'dask' extra: pip install 'coopctl[dask]'") from None
    if scheduler is None:
        raise ConfigError("--executor dask needs --scheduler ADDRESS (e.g. tcp://127.0.0.1:8786)")
    client = scheduler if isinstance(scheduler, Client) else Client(scheduler)
    threads = sum(client.nthreads().values()) or 1
    # pure=False: Dask must not deduplicate two points by their arguments; the store does that
    backend = _Backend(lambda n: client.get_executor(pure=False), 2 * threads)
    return backend, (lambda: None) if client is scheduler else client.close


Task = tuple[int, bytes, str | None]


def execute(tasks: list[Task], backend: _Backend, version: Mapping[str, Any],
            finish: Callable[[int, dict[str, Any]], None]) -> None:
    """Run ``tasks`` (point index, frozen experiment, trajectory dir); call ``finish`` with each result.

    One loop for every executor: keep up to ``backend.window`` calls in
    flight, record each result as it arrives.  An exception from a future is
    the point's failure (e.g. Dask's ``KilledWorker``), except a broken
    process pool, which implicates every call in flight: see the module
    docstring.
    """
    pending: deque[Task] = deque(tasks)
    idle_pools = 0
    while pending:
        before = len(pending)
        suspects = _run_pool(pending, backend, version, finish)
        for task in suspects:  # alone in a pool of one: a death now is this point's
            lone: deque[Task] = deque([task])
            if _run_pool(lone, backend, version, finish, workers=1):
                finish(task[0], {"metrics": {}, "error": WORKER_LOST})
            elif lone:  # that pool broke before the point started: it goes back in the queue
                pending.appendleft(task)
        # a pool that breaks before running anything (e.g. no process can start) must not loop forever
        idle_pools = idle_pools + 1 if len(pending) >= before else 0
        if idle_pools >= 3:
            raise RuntimeError(f"the worker pool broke three times before running a point; {len(pending)} "
                               "points not run (re-run the sweep to resume)")


def _run_pool(pending: deque[Task], backend: _Backend, version: Mapping[str, Any],
              finish: Callable[[int, dict[str, Any]], None], workers: int | None = None) -> list[Task]:
    """Run from ``pending`` until it is empty or the pool breaks; return the tasks the break caught."""
    broken: list[Task] = []
    ex = backend.make(workers)
    inflight: dict[concurrent.futures.Future, Task] = {}
    refused = False
    try:
        while (pending and not broken and not refused) or inflight:
            while pending and not (broken or refused) and len(inflight) < (workers or backend.window):
                try:
                    fut = ex.submit(run_point, pending[0][1], pending[0][2], version)
                except BrokenProcessPool:
                    # an in-flight point broke the pool first; this one never ran: it stays queued
                    refused = True
                    break
                inflight[fut] = pending.popleft()
            done, _ = concurrent.futures.wait(inflight, return_when=concurrent.futures.FIRST_COMPLETED)
            for fut in done:
                task = inflight.pop(fut)
                try:
                    result = fut.result()
                except BrokenProcessPool:
                    broken.append(task)
                    continue
                except Exception as exc:  # the executor lost the call (e.g. Dask's KilledWorker)
                    result = {"metrics": {}, "error": f"{type(exc).__name__}: {exc}"}
                finish(task[0], result)
    finally:
        for fut in inflight:  # only left on an exception (e.g. Ctrl-C): do not start them
            fut.cancel()
        ex.shutdown(wait=True)  # Dask's executor knows no cancel_futures argument
    return broken


# --- the sweep ----------------------------------------------------------------------------------------------

class SweepRows(list):
    """The table rows of a sweep (a list of dicts, in grid order), with what the run did.

    Attributes
    ----------
    computed
        Keys of the points computed by this run, in completion order.
    reused
        Number of points served from the store.
    invalid_files
        ``(path, reason)`` of every point file found unusable (and recomputed).
    failed
        Number of failed points (status ``"failed"``).
    """

    def __init__(self, rows: Iterator[dict[str, Any]] | list[dict[str, Any]] = ()) -> None:
        super().__init__(rows)
        self.computed: list[str] = []
        self.reused = 0
        self.invalid_files: list[tuple[str, str]] = []

    @property
    def failed(self) -> int:
        """Number of rows with status ``"failed"``."""
        return sum(r["status"] == "failed" for r in self)


def _stderr(message: str) -> None:
    print(f"coopctl: {message}", file=sys.stderr)


def _progress(total: int, initial: int):
    return tqdm(total=total, initial=initial, unit="pt", desc="sweep", file=sys.stderr, dynamic_ncols=True,
                mininterval=0.5 if sys.stderr.isatty() else 5.0,
                bar_format="{desc}: {n_fmt}/{total_fmt} points [{elapsed}<{remaining}, {rate_fmt}]")


def run_sweep(spec: SweepSpec, out: str | Path, jobs: int | None = None, executor: str = "process",
              scheduler: Any = None, yes: bool = False, retry_failed: bool = False, wait: bool = True,
              on_result: Callable[[str], None] | None = None,
              report: Callable[[str], None] = _stderr) -> SweepRows:
    """Run every point without a valid stored result; write ``points/``, ``table.csv`` and ``manifest.json``.

    Parameters
    ----------
    spec
        The parsed sweep.
    out
        Output folder.
    jobs
        Worker processes of ``"process"`` (default: the number of CPUs).
    executor
        ``"process"`` (default), ``"serial"`` or ``"dask"`` (with ``scheduler``,
        the address of a Dask distributed scheduler, or a ``distributed.Client``).
    yes
        Allow a grid larger than ``max_points``.
    retry_failed
        Recompute the points stored as failed (otherwise their failure is reused).
    wait
        If another sweep holds the folder: wait for it (default), else raise
        :class:`coopctl.sweep.store.SweepBusyError`.
    on_result
        Called with each computed point's key (tests use it to count and interrupt).
    report
        Called with each notice (an unusable point file, waiting for the lock).

    Returns
    -------
    SweepRows
        The rows of the table, in grid order.

    Raises
    ------
    ConfigError
        A grid over ``max_points`` without ``yes``, an unknown executor or bad ``jobs``.
    """
    n = spec.n_points
    if n > spec.max_points and not yes:
        raise ConfigError(f"the sweep has {n} points, more than sweep.max_points = {spec.max_points}; "
                          "pass --yes to run it anyway")
    if executor not in EXECUTORS:
        raise ConfigError(f"--executor {executor!r}: allowed {', '.join(EXECUTORS)}")
    if jobs is not None and (isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1):
        raise ConfigError(f"--jobs {jobs!r}: must be a positive integer")
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:  # e.g. --out names a file
        raise ConfigError(f"--out {out}: cannot create the output folder ({exc.strerror})") from None
    with folder_lock(out, wait=wait, report=report):
        return _run_locked(spec, out, jobs, executor, scheduler, retry_failed, on_result, report)


def _run_locked(spec: SweepSpec, out: Path, jobs: int | None, executor: str, scheduler: Any, retry_failed: bool,
                on_result: Callable[[str], None] | None, report: Callable[[str], None]) -> SweepRows:
    store = PointStore(out)
    # the sweep's single git call; its points reuse the answer
    version = metrics.version_info() if hasattr(metrics, "version_info") else {"git_commit": None}
    code = code_fingerprint()
    points: list[Point] = []
    keys: list[str] = []
    plugins: dict[str, str | None] = {}
    for i, values in enumerate(spec.points):
        data = spec.point_data(values)
        point = resolve_point(i, values, data)
        points.append(point)
        if point.experiment is None:
            keys.append(invalid_point_key(data))
            continue
        gov, plant = point.experiment.governor, point.experiment.plant
        kind, plant_kind = gov.kind, f"plant:{plant.kind}"
        if kind not in plugins:
            plugins[kind] = plugin_fingerprint(kind, gov.plugin_path)
        if plant_kind not in plugins:
            plugins[plant_kind] = plugin_fingerprint(plant.kind, plant.plugin_path, "plant")
        # a plug-in plant's source keys its points too (None for the built-ins: their keys as before)
        fingerprint = plugins[kind] if plugins[plant_kind] is None else f"{plugins[kind]}+{plugins[plant_kind]}"
        keys.append(point_key(point.config, code, fingerprint))
    manifest = {"coopctl_version": __version__, "git_commit": version.get("git_commit"),
                "code_fingerprint": code, "plugin_fingerprints": {k: v for k, v in plugins.items() if v},
                "python": sys.version.split()[0], "executor": executor, "points": len(points),
                "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    atomic_write(out / "manifest.json", json.dumps(manifest, indent=2) + "\n")

    # by key: two grid points that resolve to the same experiment (e.g. a key the governor ignores) run once
    results: dict[str, dict[str, Any]] = {}
    rows = SweepRows()
    todo: list[int] = []
    seen: set[str] = set()
    for point, key in zip(points, keys, strict=True):
        if key in seen:
            continue
        seen.add(key)
        if point.experiment is None:
            results[key] = {"metrics": {}, "error": point.error}
            continue
        result, problem = store.load(key, point.config)
        if problem is not None:
            rows.invalid_files.append((str(store.path(key)), problem))
            if len(rows.invalid_files) <= MAX_NOTICES:
                report(f"sweep point file {store.path(key)} {problem}: recomputing it")
        if result is None or (retry_failed and result.get("error")):
            todo.append(point.index)
        else:
            results[key] = result
            rows.reused += 1

    if len(rows.invalid_files) > MAX_NOTICES:  # a mass corruption: name them all in the manifest, not on screen
        report(f"... and {len(rows.invalid_files) - MAX_NOTICES} more unusable point files (listed in "
               f"{out / 'manifest.json'}): recomputing them")
    if rows.invalid_files:
        manifest["invalid_point_files"] = [{"file": f, "problem": p} for f, p in rows.invalid_files]

    def trajectory_dir(i: int) -> str | None:
        return str(store.trajectory_dir(keys[i])) if spec.save_trajectories else None

    tasks = [(i, freeze(points[i].experiment), trajectory_dir(i)) for i in todo]
    bar = _progress(len(seen), len(seen) - len(todo))

    def finish(i: int, result: dict[str, Any]) -> None:
        # the table uses the stored (JSON) form, so a fresh and a resumed sweep write the same table
        results[keys[i]] = store.save(keys[i], points[i], code, plugins[points[i].experiment.governor.kind],
                                      result)
        rows.computed.append(keys[i])
        bar.update(1)
        if on_result is not None:
            on_result(keys[i])

    backend, close = _backend(executor, jobs, scheduler)
    try:
        if tasks:
            execute(tasks, backend, {"coopctl_version": __version__, "git_commit": version.get("git_commit")},
                    finish)
    finally:
        bar.close()
        close()
    rows.extend(build_rows(spec, keys, [results[key] for key in keys]))
    write_table(rows, out)
    manifest.update({"finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "computed": len(rows.computed),
                     "reused": rows.reused, "failed": rows.failed})
    atomic_write(out / "manifest.json", json.dumps(manifest, indent=2) + "\n")
    return rows
