"""The stability report of an experiment: what ``coopctl analyze`` writes to ``analysis.json``.

The continuous small-gain quantities (:mod:`coopctl.plants.rod.small_gain`) and the
sampled-data ones (:mod:`coopctl.plants.rod.sampled`) at the experiment's
reference, with python-control's cross-checks, as JSON-able data.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from ...config import Experiment
from .attainable import check_attainable
from .equilibria import equilibrium_state
from .model import IA, IB, IX
from .sampled import check_analysable_delay, max_stable_sample_time, sampled_loops, unstable_delay_samples
from .small_gain import (
    analytic_bounds,
    delay_margin,
    eigenvalue_check,
    gamma_in,
    gamma_in_closed_form,
    gamma_out_linearized,
    loop_margins,
    loop_transfer_functions,
)

__all__ = ["sampled_analysis", "analyze"]


def sampled_analysis(exp: Experiment, v: np.ndarray | None = None) -> dict[str, Any]:
    """The sampled-data and delay quantities of an experiment, as in ``analysis.json``.

    Parameters
    ----------
    exp
        The experiment: its plant, gains, controller model (``[controller_model]``),
        ``disturbances.controller_sample_time`` and ``actuator_delay``.
    v
        Operating point (applied reference), shape (2,); default the experiment's reference.

    Returns
    -------
    dict
        ``sampled`` (``sample_time_s``, ``delay_samples`` and, for ``inner``
        and ``closed_loop``, ``spectral_radius`` and ``stable`` at the
        experiment's sampling; the spectral radii from python-control),
        ``max_stable_sample_time_s`` (whole closed loop; ``no_delay``,
        ``one_sample_delay``) and ``max_stable_sample_time_inner_s``,
        ``delay_margin_s`` (``inner``, ``outer``), ``unstable_delay_samples``
        and ``reasons`` (for each ``null``, why).
    """
    check_analysable_delay(exp)
    v = exp.reference.vector() if v is None else np.asarray(v, float)
    est = exp.controller_estimate
    loops = sampled_loops(v, exp.model, exp.controller, est)
    reasons: dict[str, str] = {}
    dist = exp.disturbances
    ts = dist.controller_sample_time if dist.sampled else None
    d = dist.delay_samples
    sampled: dict[str, Any] = {"sample_time_s": ts, "delay_samples": d}
    for name, loop in loops.items():
        if ts is None:
            sampled[name] = {"spectral_radius": None, "stable": None}
            continue
        rho = float(np.max(np.abs(loop.control_system(ts, d).poles())))
        sampled[name] = {"spectral_radius": rho, "stable": bool(rho < 1.0)}
    if ts is None:
        reasons["sampled"] = "no sampling configured (disturbances.controller_sample_time = 0): continuous controller"
    limits: dict[str, dict[str, float | None]] = {}
    for name, key in (("closed_loop", "max_stable_sample_time_s"), ("inner", "max_stable_sample_time_inner_s")):
        limits[key] = {}
        for label, delay in (("no_delay", 0), ("one_sample_delay", 1)):
            value, why = max_stable_sample_time(loops[name], delay)
            limits[key][label] = value
            if why:
                reasons[f"{key}.{label}"] = why
    margins = {}
    for label, L in (("inner", "inner_u2"), ("outer", "outer_f_t")):
        value, why = delay_margin(loop_transfer_functions(v, exp.model, exp.controller, est)[L])
        margins[label] = value
        if why:
            reasons[f"delay_margin_s.{label}"] = why
    if ts is None:
        n_delay = None
        reasons["unstable_delay_samples"] = "no sampling configured: the delay is counted in controller samples"
    else:
        n_delay, why = unstable_delay_samples(loops["closed_loop"], ts)
        if why:
            reasons["unstable_delay_samples"] = why
    return {"sampled": sampled, **limits, "delay_margin_s": margins, "unstable_delay_samples": n_delay,
            "reasons": reasons}


def _pairs(ev: np.ndarray) -> list[list[float]]:
    return [[float(e.real), float(e.imag)] for e in ev]


def _inf(x: float) -> Any:
    return "inf" if math.isinf(x) else x


def analyze(exp: Experiment, progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """The full report for an experiment's model, gains and reference as its equilibrium.

    The plant is ``[model]``; the controller's belief (gravity compensation,
    gamma, the thrust law's L and T_max) is ``[controller_model]`` when
    given, so that the equilibrium and the loops are those of the mismatched
    closed loop.  The paper's analytic bound assumes a controller that knows
    the plant and is evaluated on the plant.

    Returns
    -------
    dict
        JSON-able: the equilibrium, gamma_in (norm and closed form),
        gamma_out_linearized, gamma_out_bound, the products and verdicts,
        eigenvalues as [re, im] pairs, margins, the analytic quantities, the
        sampled-data and delay quantities of :func:`sampled_analysis`
        (``sampled``, ``max_stable_sample_time_s``, ``delay_margin_s``,
        ``unstable_delay_samples``, ``reasons``), and notes.

    Other Parameters
    ----------------
    progress
        Called with the name of each step as it starts (the sampled-loop step takes about 0.5 s, up to
        about 2 s with a long delay): ``coopctl analyze`` shows them.

    Raises
    ------
    ConfigError
        An unattainable reference, or an actuator delay longer than :data:`coopctl.disturbances.MAX_DELAY_SAMPLES`
        samples (refused before any work: the sampled loop's eigenvalues cost the cube of the delay).
    """
    check_analysable_delay(exp)
    step = progress or (lambda _name: None)
    model, ctrl, est = exp.model, exp.controller, exp.controller_estimate
    v = exp.reference.vector()
    step("continuous loops")
    check_attainable(float(v[1]), model, "reference.alpha (the equilibrium analysed)")
    s_eq = equilibrium_state(v, model, ctrl, est)
    g_in = gamma_in(v, model, ctrl, est)
    g_out = gamma_out_linearized(v, model, ctrl, est)
    bounds = analytic_bounds(model, ctrl)
    eig = eigenvalue_check(v, model, ctrl, est)
    margins = loop_margins(v, model, ctrl, est)
    step("sampled loop: limits and delay")
    sampled = sampled_analysis(exp, v)
    notes = []
    singular = ctrl.thrust_law == "feedforward" and abs(math.sin(s_eq[IB] - s_eq[IA])) < 1e-9
    if exp.controller_model is not None and exp.controller_model != model:
        notes.append("[controller_model] differs from the plant: the controller's gravity compensation and "
                     "mapping use it, the equilibrium is where the mismatched closed loop settles")
    if ctrl.thrust_law == "feedforward":
        notes.append("feedforward law: on its unsaturated branch the torque on the rod is f_t whatever beta, "
                     "so the linearized rod dynamics do not depend on beta_tilde and gamma_out_linearized = 0; "
                     "the linearized small-gain test holds trivially")
    if singular:
        notes.append("theta_bar = 0 (alpha_bar = pi/2): the feedforward law is 0/0 there; linearized on its "
                     "regular branch (torque = f_t); the sampled split (held u1) at alpha_a moved by 1e-5 rad")
    product_lin = g_in * g_out
    product_bound = g_in * bounds["gamma_out_bound"]
    for name, m in margins.items():
        margins[name] = {k: _inf(val) for k, val in m.items()}
    return {
        "equilibrium": {"x": float(s_eq[IX]), "alpha": float(s_eq[IA]), "beta": float(s_eq[IB]),
                        "x_applied": float(v[0]), "alpha_applied": float(v[1]), "T_max": model.T_max,
                        "thrust_law": ctrl.thrust_law},
        "gamma_in": g_in,
        "gamma_in_closed_form": gamma_in_closed_form(model, ctrl),
        "gamma_out_linearized": g_out,
        "gamma_out_bound": bounds["gamma_out_bound"],
        "small_gain_product_linearized": product_lin,
        "small_gain_product_bound": product_bound,
        "small_gain_holds_linearized": bool(product_lin < 1),
        "small_gain_holds_bound": bool(bounds["valid"] and product_bound < 1),
        "eigenvalues": _pairs(eig["eigenvalues"]),
        "eigenvalues_control_linearize": _pairs(eig["eigenvalues_control"]),
        "eigenvalue_relative_difference": eig["max_relative_difference"],
        "closed_loop_stable": bool(np.all(eig["eigenvalues"].real < 0)),
        "margins": margins,
        "bounds": bounds,
        **sampled,
        "notes": notes,
    }
