"""Metrics of a run, on the fine grid.

ISE and IAE of the alpha error against the desired alpha_d (trapezoidal
rule), extremes of alpha, violation of the physical limits
[alpha_min, alpha_max] (no margin), fall, final errors, settling time, the
governed run against the constraint set, and governor timing.  The target is
the governor's projection of the desired reference on the steady-state
admissible set (``reference_projected`` says whether that moved it);
``settling_time`` is the time from which the run stays within 0.01 rad / 0.01 m
of the target, and ``success`` (used by the sweeps) needs one, with no
violation and no fall; with ``[uncertainty]`` the rod rests at the true plant's
equilibrium for the applied reference, not at it, so success is
``settled_on_robust_target`` (the applied reference within 1e-3 of the robust
target and |alpha_dot|, |x_dot| < 1e-3 at the end) with no violation and no
fall.
"""

from __future__ import annotations

import collections
import math
import subprocess
from pathlib import Path
from typing import Any

import numpy as np

from governors import Event

from . import __version__
from .plants.rod.constraints import CONSTRAINT_NAMES, DISABLED
from .plants.rod.model import IA, IAD, IX, IXD

__all__ = ["compute_metrics", "settling_time", "version_info"]

SETTLE_ALPHA = 0.01
"""Settling band on alpha [rad]."""
SETTLE_X = 0.01
"""Settling band on x [m]."""
GROUND_TOL = 1e-9
SETTLE_REST = 1e-3
"""Band for settling on the robust target: applied reference within it [rad, m], and
|alpha_dot| [rad/s], |x_dot| [m/s] below it at the end."""


def settling_time(t: np.ndarray, alpha: np.ndarray, x: np.ndarray, alpha_d: float, x_d: float) -> float | None:
    """First time [s] after which |alpha - alpha_d| < 0.01 rad and |x - x_d| < 0.01 m stay true.

    Returns ``None`` if the run ends outside the band.
    """
    inside = (np.abs(alpha - alpha_d) < SETTLE_ALPHA) & (np.abs(x - x_d) < SETTLE_X)
    if not inside[-1]:
        return None
    outside = np.flatnonzero(~inside)
    return float(t[0] if outside.size == 0 else t[outside[-1] + 1])


def _trapz(y: np.ndarray, t: np.ndarray) -> float:
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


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
    t, S = traj.t, traj.states
    alpha, x = S[:, IA], S[:, IX]
    x_d, alpha_d = float(traj.desired[0]), float(traj.desired[1])
    err = alpha - alpha_d
    loop = traj.loop  # the run's parameters: attainable interval and constraint set, not recomputed
    a_min, a_max = loop.attainable
    over = np.maximum(alpha - a_max, 0.0)
    under = np.maximum(a_min - alpha, 0.0)
    max_violation = float(max(over.max(), under.max()))
    on_ground = (alpha >= math.pi - GROUND_TOL) | (alpha <= GROUND_TOL)
    fell = bool(np.any(on_ground))
    # the first time the rod reaches the ground (where a run that starts on it starts)
    fall_time = float(t[int(np.argmax(on_ground))]) if fell else None
    margins = np.vstack([traj.margins, traj.switch_margins]) if len(traj.switch_margins) else traj.margins
    enabled = margins < DISABLED * 0.5
    per = {}
    for i, name in enumerate(CONSTRAINT_NAMES):
        if enabled[:, i].any():
            per[name] = float(margins[:, i].min())
    min_margin = min(per.values()) if per else None
    # the target: the governor's projection of the desired reference (robust with
    # [uncertainty]); ungoverned, the desired reference projected on the plant's set
    target = traj.target if traj.target is not None else loop.constraints.project_reference(traj.desired)
    # settled on the target means staying in its band from a settling time on (not just ending there)
    settle_t = settling_time(t, alpha, x, float(target[1]), float(target[0]))
    # a robust governor's rod rests at the true plant's equilibrium for v (see SETTLE_REST)
    robust = exp.robust is not None and exp.governor.kind != "none"
    settled = settle_t is not None
    # under mismatch the rod rests at the true plant's equilibrium for v, not at v:
    # judge the applied reference and the rest instead
    at_rest = bool(abs(S[-1, IAD]) < SETTLE_REST and abs(S[-1, IXD]) < SETTLE_REST)
    on_target = bool(np.max(np.abs(traj.applied[-1] - target)) < SETTLE_REST)
    m: dict[str, Any] = {
        "ise_alpha": _trapz(err**2, t),
        "iae_alpha": _trapz(np.abs(err), t),
        "max_alpha": float(alpha.max()),
        "min_alpha": float(alpha.min()),
        "alpha_min": a_min,
        "alpha_max": a_max,
        "final_x": float(x[-1]),
        "final_alpha": float(alpha[-1]),
        "final_error_x": float(x[-1] - x_d),
        "final_error_alpha": float(alpha[-1] - alpha_d),
        "settling_time": settle_t,
        "target_alpha": float(target[1]),
        "target_x": float(target[0]),
        "reference_projected": bool(np.any(np.abs(np.asarray(target) - traj.desired) > 1e-12)),
        "settled_on_target": settled,
        "fell": fell,
        "fall_time": fall_time,
        "violated": max_violation > 0.0,
        "max_violation": max_violation,
        "constraint_violated": bool(min_margin is not None and min_margin < 0.0),
        "min_constraint_margin": min_margin,
        # fine-grid steps with an enabled margin below zero, times the step
        "time_in_violation_s": float(np.sum(np.any(np.where(traj.margins < DISABLED * 0.5, traj.margins, 1.0) < 0.0,
                                                   axis=1)) * (t[1] - t[0])) if len(t) > 1 else 0.0,
        "min_margins": per,
        "fine_step_s": float(t[1] - t[0]) if len(t) > 1 else None,
        "governor": exp.governor.kind,
        "success": bool((on_target and at_rest if robust else settled)
                        and max_violation == 0.0 and not fell and not (min_margin is not None and min_margin < 0.0)),
        "wall_s": traj.wall_s,
    }
    if robust:
        m.update({
            "robust_target_x": float(target[0]),
            "robust_target_alpha": float(target[1]),
            "settled_on_robust_target": on_target and at_rest,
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
    m.update(version_info())
    return m
