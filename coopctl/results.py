"""Writing a run's results: metrics.json, trajectory.csv, config.toml and the plant's figure.

(An analysis's files are the plant's: :attr:`coopctl.plants.Plant.analysis`; the rod's are
:mod:`coopctl.plants.rod.analysis`.)
"""

from __future__ import annotations

import contextlib
import json
import math
import os
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from .config import dump_experiment
from .kernel import SIGNAL_NAMES, has_certificate
from .metrics import compute_metrics
from .params import ClosedLoopParams
from .plants import Plant
from .simulation import signals_at

__all__ = ["write_run", "sampled_loop_stable", "json_safe", "atomic_path", "write_text", "trajectory_columns",
           "plotting_module"]


def trajectory_columns(plant: type[Plant]) -> tuple[str, ...]:
    """trajectory.csv's columns for a plant's runs (:meth:`coopctl.plants.Plant.trajectory_columns`)."""
    return plant.trajectory_columns()


def json_safe(obj: Any) -> Any:
    """Replace non-finite floats by strings ("inf", "-inf", "nan") recursively."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        return f if math.isfinite(f) else ("nan" if math.isnan(f) else ("inf" if f > 0 else "-inf"))
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; when the block ends without error, rename it onto
    ``path`` (one ``os.replace``), so that a reader never sees a half-written file.

    The temporary name keeps the suffix, so that writers that pick a format by it (matplotlib,
    Pillow) still do.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.stem}-{os.getpid()}-tmp{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def plotting_module() -> ModuleType:
    """:mod:`coopctl.plotting`, imported when a figure is drawn."""
    # lazy: matplotlib takes about 0.7 s to import, and a sweep's points draw no figure
    from . import plotting

    return plotting


def write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through :func:`atomic_path`."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_run(traj, out: str | Path, figure: bool = True) -> dict[str, Any]:
    """Write a trajectory's results into the folder ``out``; return the metrics.

    trajectory.csv's inputs (the rod's u1, u2, u3) are the control law at the recorded state
    (with a sampled or delayed controller: the law's value there, not the
    held command).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    exp = traj.experiment
    metrics = compute_metrics(traj)
    metrics["sampled_loop_stable"] = sampled_loop_stable(exp)
    write_text(out / "metrics.json", json.dumps(json_safe(metrics), indent=2) + "\n")
    write_text(out / "config.toml", dump_experiment(exp))
    stride = int(round(exp.simulation.output_step / exp.fine_step))
    S, V = traj.states[::stride], traj.applied[::stride]
    plant = exp.plant.definition
    names = plant.state_names()
    u = _inputs_at(S, V, exp)
    measured = [names.index(n) for n in plant.measured]
    others = [i for i, n in enumerate(names) if n not in plant.measured]
    table = np.column_stack([traj.t[::stride], S[:, measured], V, u, S[:, others]])
    header = ",".join(trajectory_columns(plant))
    with atomic_path(out / "trajectory.csv") as tmp:
        np.savetxt(tmp, table, delimiter=",", header=header, comments="", fmt="%.10g")
    if figure:
        plotting = plotting_module()
        draw = plotting.plant_figure(exp.plant.definition, "run")
        fig = draw([(plotting.governor_caption(exp), traj)], plotting.figure_title(exp))
        with atomic_path(out / "states.png") as tmp:
            plotting.save_figure(fig, tmp.with_suffix(""))
    return metrics


def _inputs_at(S: np.ndarray, V: np.ndarray, exp) -> np.ndarray:
    """The plant's inputs at the recorded states ``S`` (n, n_state) under ``V`` (n, m), shape (n, inputs):
    the rod's signals, another plant's controller of its :meth:`~coopctl.plants.Plant.parts` (its first
    outputs), none (n, 0) for a plant without the parts."""
    plant = exp.plant.definition
    if has_certificate(plant):
        return signals_at(S, V, exp)[:, [SIGNAL_NAMES.index(q.name) for q in plant.inputs]]
    parts = plant.parts()
    if parts is None:
        return np.empty((S.shape[0], 0))
    params = ClosedLoopParams.from_experiment(exp)
    out = np.asarray(parts[0].map(S.shape[0])(S.T, V.T, params.pm, params.pc)).T
    return out[:, :len(plant.inputs)]


def sampled_loop_stable(exp) -> bool | None:
    """``sampled_loop_stable`` of metrics.json: the sampled loop's linear verdict, ``None`` if continuous.

    See the plant's :meth:`~coopctl.plants.Plant.sampled_check` (the rod's:
    :func:`coopctl.plants.rod.sampled.sampled_loop_check`).
    """
    if not exp.disturbances.sampled or exp.disturbances.delay_too_long("the sampled-loop check"):
        # a delay too long for the analysis is no verdict (the command line says so in a warning)
        return None
    try:
        check = exp.plant.definition.sampled_check(exp, limits=False)
    except (FloatingPointError, np.linalg.LinAlgError):
        # no linearization there: the run's own metrics still get written
        return None
    return None if check is None else check["stable"]
