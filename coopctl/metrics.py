"""Metrics of a run, on the fine grid: the plant's own, then the ones every plant shares.

The plant's metrics come first (:meth:`coopctl.plants.Plant.metrics`; the rod's are
:mod:`coopctl.plants.rod.metrics`: the paper's ISE/IAE, its physical limits, the fall and the settling
time).  Then the governed run against the constraint set (every enabled margin, its smallest value,
the time spent below zero), ``success`` (used by the sweeps: the plant's verdict and no enabled margin
below zero), the governor's timing and rollouts, and the code's version.  The target is the governor's
projection of the desired reference on the steady-state admissible set (robust with ``[uncertainty]``).
"""

from __future__ import annotations

import collections
import subprocess
from pathlib import Path
from typing import Any

import numpy as np

from governors import Event

from . import __version__
from .plants import DISABLED_MARGIN

__all__ = ["compute_metrics", "version_info"]


def version_info() -> dict[str, Any]:
    """coopctl's version (its package metadata) and, for a source checkout, the git commit of its tree.

    An installed package has no commit (``None``; its ``coopctl_version`` says what ran): the commit is
    taken only when the folder holding the ``coopctl`` package is a git work tree's top level, so a
    site-packages folder inside some other repository (a venv in a checkout) does not report that
    repository's commit.
    """
    info: dict[str, Any] = {"coopctl_version": __version__, "git_commit": None}
    try:
        root = Path(__file__).resolve().parent.parent
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "--show-toplevel", "HEAD"],
                             capture_output=True, text=True, timeout=5)
        lines = out.stdout.split()
        if out.returncode == 0 and len(lines) == 2 and Path(lines[0]).resolve() == root:
            info["git_commit"] = lines[1]
    except (OSError, subprocess.SubprocessError):
        pass
    return info


def compute_metrics(traj) -> dict[str, Any]:
    """Metrics of a :class:`coopctl.simulation.Trajectory` as a JSON-able dict."""
    exp = traj.experiment
    plant = exp.plant.definition
    t = traj.t
    loop = traj.loop  # the run's parameters: constraint set, not recomputed
    margins = np.vstack([traj.margins, traj.switch_margins]) if len(traj.switch_margins) else traj.margins
    enabled = margins < DISABLED_MARGIN * 0.5
    per = {}
    for i, name in enumerate(plant.constraint_names):
        if enabled[:, i].any():
            per[name] = float(margins[:, i].min())
    min_margin = min(per.values()) if per else None
    # the target: the governor's projection of the desired reference (robust with
    # [uncertainty]); ungoverned, the desired reference projected on the plant's set
    target = traj.target if traj.target is not None else loop.constraints.project_reference(traj.desired)
    robust = exp.robust is not None and exp.governor.kind != "none"
    own = plant.metrics(traj, target, robust)
    m: dict[str, Any] = {
        **own.values,
        "constraint_violated": bool(min_margin is not None and min_margin < 0.0),
        "min_constraint_margin": min_margin,
        # fine-grid steps with an enabled margin below zero, times the step
        "time_in_violation_s": float(np.sum(np.any(np.where(traj.margins < DISABLED_MARGIN * 0.5, traj.margins,
                                                            1.0) < 0.0, axis=1)) * (t[1] - t[0]))
        if len(t) > 1 else 0.0,
        "min_margins": per,
        "fine_step_s": float(t[1] - t[0]) if len(t) > 1 else None,
        "governor": exp.governor.kind,
        "success": bool(own.success and not (min_margin is not None and min_margin < 0.0)),
        "wall_s": traj.wall_s,
    }
    if robust:
        m.update({
            **own.robust_values,
            "scenarios": exp.robust.count(),
            "scenario_steps": int(traj.scenario_steps),
        })
    if exp.governor.kind != "none":
        times = np.array([u.time_s for u in traj.updates]) if traj.updates else np.zeros(1)
        rollouts = np.array([u.rollouts for u in traj.updates]) if traj.updates else np.zeros(1)
        # counted by value: a plug-in may report plain strings or the enum (a str subclass)
        events = collections.Counter(str(e) for u in traj.updates for e in u.events)
        m.update({
            "governor_updates": len(traj.updates),
            "governor_update_mean_s": float(times.mean()),
            "governor_update_max_s": float(times.max()),
            "governor_rollouts_mean": float(rollouts.mean()),
            "governor_rollouts_max": int(rollouts.max()),
            "inadmissible_events": events[Event.INADMISSIBLE_HOLD.value],
            "projected_reference_events": events[Event.PROJECTED_REFERENCE.value],
            "rejected_references": events[Event.REJECTED_REFERENCE.value],
            "qp_unsolved_events": events[Event.QP_UNSOLVED.value],
        })
        clash = sorted(set(traj.governor_metrics) & set(m))
        if clash:  # a governor's own numbers never overwrite the run's verdict
            raise ValueError(f"the governor's run_metrics() reuses the run's keys {clash}: name its own keys apart")
        m.update(traj.governor_metrics)
    m.update(version_info())
    return m
