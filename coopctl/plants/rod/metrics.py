"""The rod's own metrics of a run: the paper's ISE and IAE, the physical limits, the fall, settling.

ISE and IAE of the alpha error against the desired alpha_d (trapezoidal rule), extremes of alpha,
violation of the physical limits [alpha_min, alpha_max] (no margin), fall, final errors and the
settling time: the time from which the run stays within 0.01 rad / 0.01 m of the target (the
governor's projection of the desired reference; ``reference_projected`` says whether that moved it).
With ``[uncertainty]`` the rod rests at the true plant's equilibrium for the applied reference, not
at it, so the rod's part of ``success`` is ``settled_on_robust_target`` (the applied reference within
1e-3 of the robust target and |alpha_dot|, |x_dot| < 1e-3 at the end), with no violation and no fall.
The metrics every plant shares (constraint margins, governor timing) are :mod:`coopctl.metrics`'.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .. import PlantMetrics
from .model import IA, IAD, IX, IXD

__all__ = ["rod_metrics", "settling_time", "METRIC_NAMES", "ROBUST_METRIC_NAMES", "METRIC_LABELS"]

SETTLE_ALPHA = 0.01
"""Settling band on alpha [rad]."""
SETTLE_X = 0.01
"""Settling band on x [m]."""
GROUND_TOL = 1e-9
SETTLE_REST = 1e-3
"""Band for settling on the robust target: applied reference within it [rad, m], and
|alpha_dot| [rad/s], |x_dot| [m/s] below it at the end."""

METRIC_NAMES = (
    "ise_alpha", "iae_alpha", "max_alpha", "min_alpha", "alpha_min", "alpha_max", "final_x", "final_alpha",
    "final_error_x", "final_error_alpha", "settling_time", "target_alpha", "target_x", "reference_projected",
    "settled_on_target", "fell", "fall_time", "violated", "max_violation",
)
"""The keys of :func:`rod_metrics`' values, in order."""
ROBUST_METRIC_NAMES = ("robust_target_x", "robust_target_alpha", "settled_on_robust_target")
"""The keys of its robust values, in order."""
METRIC_LABELS = {
    "violated": "violated (alpha left [alpha_min, alpha_max])",
    "fell": "the rod fell",
    "settled_on_target": "settled on its target",
    "settled_on_robust_target": "settled on the robust target",
    "reference_projected": "desired reference projected",
    "settling_time": "settling time [s]",
    "fall_time": "fall time [s]",
    "max_alpha": "max alpha [rad]",
    "ise_alpha": "ISE of alpha [rad^2 s]",
    "iae_alpha": "IAE of alpha [rad s]",
}
"""Axis labels of the rod's metrics in a sweep's figure."""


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


def rod_metrics(traj: Any, target: np.ndarray, robust: bool) -> PlantMetrics:
    """The rod's metrics of a :class:`coopctl.simulation.Trajectory` against the projected ``target``
    (x [m], alpha [rad]); ``robust`` when a robust governor ran (see the module's doc)."""
    t, S = traj.t, traj.states
    alpha, x = S[:, IA], S[:, IX]
    x_d, alpha_d = float(traj.desired[0]), float(traj.desired[1])
    err = alpha - alpha_d
    a_min, a_max = traj.loop.constraints.attainable  # the run's parameters: not recomputed
    over = np.maximum(alpha - a_max, 0.0)
    under = np.maximum(a_min - alpha, 0.0)
    max_violation = float(max(over.max(), under.max()))
    on_ground = (alpha >= math.pi - GROUND_TOL) | (alpha <= GROUND_TOL)
    fell = bool(np.any(on_ground))
    # the first time the rod reaches the ground (where a run that starts on it starts)
    fall_time = float(t[int(np.argmax(on_ground))]) if fell else None
    # settled on the target means staying in its band from a settling time on (not just ending there)
    settle_t = settling_time(t, alpha, x, float(target[1]), float(target[0]))
    settled = settle_t is not None
    # under mismatch the rod rests at the true plant's equilibrium for v, not at v:
    # judge the applied reference and the rest instead
    at_rest = bool(abs(S[-1, IAD]) < SETTLE_REST and abs(S[-1, IXD]) < SETTLE_REST)
    on_target = bool(np.max(np.abs(traj.applied[-1] - target)) < SETTLE_REST)
    values = {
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
    }
    robust_values = {
        "robust_target_x": float(target[0]),
        "robust_target_alpha": float(target[1]),
        "settled_on_robust_target": on_target and at_rest,
    } if robust else {}
    success = (on_target and at_rest if robust else settled) and max_violation == 0.0 and not fell
    return PlantMetrics(values, robust_values, bool(success))
