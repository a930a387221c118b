"""Any plant's analysis (``coopctl analyze`` for a plant without an ``analysis`` module of its own).

Everything is derived from the plant's CasADi model, nothing re-typed:

- the linearization at the target's equilibrium (:meth:`coopctl.plants.Plant.linearization`, the target
  being the desired reference projected onto the steady-state admissible set as the governor projects
  it): the eigenvalues, the slowest mode and its settling time, the static gain ``-A^-1 B`` against the
  slope of the steady-state map;
- where the plant gives the plant and the controller apart (:meth:`~coopctl.plants.Plant.parts`): their
  Jacobians at that equilibrium, the loop broken at each input in turn (the others closed) as a
  python-control system, its gain and phase margins and the delay margin; the loop closed again with
  python-control checked against the closed loop's own Jacobian; the sampled-data verdicts (the largest
  stable sample time of the held controller without and with one sample of delay,
  :mod:`coopctl.sampled_loop`);
- the horizon verdict (:func:`coopctl.horizon.horizon_verdict`, on the finite horizon where the plant's
  kernel has no certificate) and whether ``governor.horizon`` covers the slowest mode's settling.

The command reads :data:`STEPS`, calls :func:`write_analysis` and prints :func:`summary` and :func:`lines`.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import casadi as ca
import control
import numpy as np

from governors import resolve_kind

from .config import Experiment, dump_experiment
from .horizon import horizon_verdict
from .kernel import has_certificate
from .params import ClosedLoopParams
from .results import atomic_path, json_safe, plotting_module, write_text
from .sampled_loop import SampledLoop, max_stable_sample_time
from .simulation import build_context

__all__ = ["STEPS", "SETTLING_FACTOR", "write_analysis", "analyze", "summary", "lines", "loop_split"]

STEPS = ("linearization", "loop margins", "sampled loop", "horizon verdict", "figure")
"""The steps :func:`write_analysis` reports to its ``progress`` callback, in order."""
SETTLING_FACTOR = 4.0
"""Settling time of a mode = this / |Re lambda| (within 2 % of its step: e^-4 = 1.8 %)."""
SAMPLED_SEARCH_TIME_CONSTANTS = 50.0
"""The sample-time search runs up to this many of the loop's fastest time constants (at least 1 s)."""
NO_CROSSOVER = 1e6
"""A phase crossover above this many times the loop's fastest rate is python-control's numerical echo of
none (a loop whose phase never reaches -180 deg): its gain margin is reported infinite."""
SPLIT_RTOL = 1e-8
"""Relative agreement asked of the split loop's Jacobians with the closed loop's."""


def loop_split(plant: Any, s: np.ndarray, v: np.ndarray, pm: np.ndarray, pc: np.ndarray) -> SampledLoop | None:
    """The plant and the controller apart, linearized at ``(s, v)``: ``s_dot = A s + B u``, ``u = K s``.

    Parameters
    ----------
    plant
        The plant class; ``None`` is returned when its :meth:`~coopctl.plants.Plant.parts` is ``None``.
    s, v
        The equilibrium (n,) and its reference (m,), in the plant's units.
    pm, pc
        The plant's and the controller's parameter vectors.

    Returns
    -------
    SampledLoop or None
        ``A`` (n, n) [1/s], ``B`` (n, inputs), ``K`` (inputs, n), from CasADi's Jacobians of the parts.
    """
    parts = plant.parts()
    if parts is None:
        return None
    ctrl, dyn = parts
    S, V = ca.SX.sym("s", len(s)), ca.SX.sym("v", len(v))
    u = ctrl(S, V, pm, pc)
    U = ca.SX.sym("u", u.size1())
    rhs = dyn(S, U, pm)
    K = np.asarray(ca.Function("k", [S, V], [ca.jacobian(u, S)])(s, v), dtype=float)
    u_bar = np.asarray(ctrl(s, v, pm, pc), dtype=float).ravel()
    jac = ca.Function("ab", [S, U], [ca.jacobian(rhs, S), ca.jacobian(rhs, U)])
    A, B = (np.asarray(x, dtype=float) for x in jac(s, u_bar))
    inputs = tuple(q.name for q in plant.inputs)[:B.shape[1]] or tuple(f"u{i}" for i in range(B.shape[1]))
    return SampledLoop(A, B, K, plant.state_names(), inputs)


def _margins(loop: SampledLoop) -> dict[str, dict[str, Any]]:
    """Per input, the loop broken there (the other inputs closed): python-control's margins."""
    n, m = loop.B.shape
    out = {}
    for i, name in enumerate(loop.inputs):
        others = [j for j in range(m) if j != i]
        A_i = loop.A + loop.B[:, others] @ loop.K[others, :]
        # u_i = K_i s is positive feedback; python-control's margins are of a loop closed by u = -y
        L = control.ss(A_i, loop.B[:, [i]], -loop.K[[i], :], np.zeros((1, 1)))
        gm, pm_deg, sm, wcg, wcp, _ = (float(x) for x in control.stability_margins(L))
        if math.isfinite(wcg) and wcg > NO_CROSSOVER * max(1.0, float(np.abs(np.linalg.eigvals(A_i)).max())):
            gm, wcg = math.inf, math.inf
        finite_pm = math.isfinite(pm_deg) and math.isfinite(wcp) and wcp > 0
        out[name] = {"gain_margin": gm, "gain_margin_db": 20 * math.log10(gm) if 0 < gm < math.inf else None,
                     "phase_margin_deg": pm_deg if math.isfinite(pm_deg) else None,
                     "phase_crossover_rad_s": wcg if math.isfinite(wcg) else None,
                     "gain_crossover_rad_s": wcp if finite_pm else None,
                     "delay_margin_s": math.radians(pm_deg) / wcp if finite_pm and pm_deg > 0 else None,
                     "stability_margin": sm}
    return out


def analyze(exp: Experiment, progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """The generic analysis report of ``exp`` (JSON-able once :func:`coopctl.results.json_safe`).

    Returns
    -------
    dict
        ``plant``, ``reference`` (desired), ``target`` (projected), ``equilibrium`` (by state),
        ``linearization`` (``A`` (n, n), ``B`` (n, m), ``eigenvalues`` as ``[re, im]`` [1/s], ``stable``,
        ``slowest_mode``, ``settling_time_s``, ``static_gain`` ``-A^-1 B`` (n, m) and ``steady_map_slope``
        (the steady-state map's central difference, same shape), ``loop`` (``None`` without the parts; else
        ``split_agrees`` and ``margins`` by input), ``sampled`` (``None`` without the parts; else
        ``max_stable_sample_time_s`` with ``no_delay`` and ``one_sample_delay`` [s] and their ``reasons``),
        ``horizon`` (:func:`coopctl.horizon.horizon_verdict` with ``settling_time_s`` and ``covers_settling``).
    """
    step = progress or (lambda _name: None)
    plant = exp.plant.definition
    step("linearization")
    loop = ClosedLoopParams.from_experiment(exp)
    ctx = build_context(exp, loop)
    desired = np.asarray(exp.reference.vector(), dtype=float)
    target = np.asarray(ctx.constraints.project_reference(desired), dtype=float)
    pm, pc = loop.pm, loop.pc
    s_bar = np.asarray(plant.steady_state(target, exp.model, exp.controller, exp.controller_estimate,
                                          vectors=(pm, pc)), dtype=float)
    A, B = plant.linearization(target, exp.model, exp.controller, exp.controller_estimate, vectors=(pm, pc))
    ev = np.linalg.eigvals(A)
    slowest = ev[np.argmax(ev.real)]
    settling = SETTLING_FACTOR / -slowest.real if slowest.real < 0 else math.inf
    static = -np.linalg.solve(A, B) if np.linalg.matrix_rank(A) == A.shape[0] else None
    dv = 1e-6 * max(1.0, float(np.abs(target).max()))
    slope = np.column_stack([
        (plant.steady_state(target + dv * e, exp.model, exp.controller, exp.controller_estimate, vectors=(pm, pc))
         - plant.steady_state(target - dv * e, exp.model, exp.controller, exp.controller_estimate,
                              vectors=(pm, pc))) / (2 * dv) for e in np.eye(len(target))])
    report: dict[str, Any] = {
        "plant": plant.name,
        "reference": dict(zip(plant.reference_names(), desired.tolist(), strict=True)),
        "target": dict(zip(plant.reference_names(), target.tolist(), strict=True)),
        "equilibrium": dict(zip(plant.state_names(), s_bar.tolist(), strict=True)),
        "linearization": {
            "A": A.tolist(), "B": B.tolist(), "eigenvalues": [[float(e.real), float(e.imag)] for e in ev],
            "stable": bool(np.all(ev.real < 0)), "slowest_mode": [float(slowest.real), float(abs(slowest.imag))],
            "fastest_rate_1_s": float(np.abs(ev).max()), "settling_time_s": settling,
            "static_gain": None if static is None else static.tolist(), "steady_map_slope": slope.tolist(),
            "static_gain_agrees": None if static is None else bool(np.allclose(static, slope, rtol=1e-4,
                                                                               atol=1e-6))}}
    step("loop margins")
    split = loop_split(plant, s_bar, target, pm, pc)
    if split is None:
        report["loop"] = report["sampled"] = None
    else:
        # the loop closed again with python-control (positive feedback u = K s) against the closed loop's own
        closed = control.feedback(control.ss(split.A, split.B, np.eye(len(s_bar)), np.zeros(split.B.shape)),
                                  control.ss(np.zeros((0, 0)), np.zeros((0, len(s_bar))),
                                             np.zeros((split.B.shape[1], 0)), split.K), sign=1)
        agrees = bool(np.allclose(np.asarray(closed.A), A, rtol=SPLIT_RTOL, atol=SPLIT_RTOL * np.abs(A).max()))
        report["loop"] = {"split_agrees": agrees, "inputs": list(split.inputs), "margins": _margins(split)}
        step("sampled loop")
        limits, reasons = {}, {}
        # a slow plant's limit can lie far above the rod's 1 s: search up to many of its fastest time constants
        longest = max(1.0, SAMPLED_SEARCH_TIME_CONSTANTS / float(np.abs(np.linalg.eigvals(split.continuous)).max()))
        for label, d in (("no_delay", 0), ("one_sample_delay", 1)):
            limits[label], reasons[label] = max_stable_sample_time(split, d, longest=longest)
        report["sampled"] = {"sample_time_s": exp.disturbances.controller_sample_time or None,
                             "max_stable_sample_time_s": limits, "reasons": reasons}
    step("horizon verdict")
    finite = exp if has_certificate(plant) else dataclasses.replace(
        exp, governor=dataclasses.replace(exp.governor, terminal_condition=False))
    hz = horizon_verdict(finite)
    hz_settling = SETTLING_FACTOR / -hz["slowest_mode"][0] if hz["slowest_mode"][0] < 0 else math.inf
    hz.update(settling_time_s=hz_settling, covers_settling=bool(hz_settling <= exp.governor.horizon))
    # (a governor whose set covers all time, O-infinity, predicts nothing over the horizon: said, not judged)
    hz["governor_uses_horizon"] = bool(resolve_kind(exp.governor.kind, exp.governor.plugin_path).uses_horizon)
    report["horizon"] = hz
    return report


def write_analysis(exp: Experiment, out: str | Path, figure: bool = True,
                   progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Write ``analysis.json``, ``config.toml`` and (``figure``) ``linearization.png`` into ``out``.

    Parameters
    ----------
    exp
        The experiment.
    out
        Output folder.
    figure
        Also draw the figure: the eigenvalues and the linearized loop's step response toward the target.
    progress
        Called with each of :data:`STEPS` as it starts.

    Returns
    -------
    dict
        The :func:`analyze` report.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    report = analyze(exp, progress)
    write_text(out / "analysis.json", json.dumps(json_safe(report), indent=2) + "\n")
    write_text(out / "config.toml", dump_experiment(exp))
    if figure:
        (progress or (lambda _name: None))("figure")
        plotting = plotting_module()
        fig = plotting.plot_linearization(report, exp.plant.definition, exp.title)
        with atomic_path(out / "linearization.png") as tmp:
            plotting.save_figure(fig, tmp.with_suffix(""))
    return report


def summary(report: dict[str, Any]) -> str:
    """The command's line: the slowest mode, its settling against the horizon, the loop margins."""
    lin, hz = report["linearization"], report["horizon"]
    re, im = lin["slowest_mode"]
    text = (f"plant {report['plant']!r}: {'stable' if lin['stable'] else 'UNSTABLE'} at the target, slowest mode "
            f"{re:.4g}{f' +- {im:.4g}i' if im else ''} 1/s, settling {lin['settling_time_s']:.4g} s; ")
    if hz.get("governor_uses_horizon", True):
        text += f"governor.horizon = {hz['horizon_s']:g} s {'covers' if hz['covers_settling'] else 'does not cover'} it"
    else:
        text += "the governor predicts over no horizon (its set covers all time)"
    if report["loop"] is not None:
        for name, m in report["loop"]["margins"].items():
            pm = "inf" if m["phase_margin_deg"] is None else f"{m['phase_margin_deg']:.4g} deg"
            gm = "inf" if m["gain_margin_db"] is None else f"{m['gain_margin_db']:.4g} dB"
            text += f"; loop at {name}: gain margin {gm}, phase margin {pm}"
    return text


def lines(report: dict[str, Any]) -> list[str]:
    """The command's further lines: the sampled-data verdict, where the plant gives its controller apart."""
    s = report["sampled"]
    if s is None:
        return ["sampled loop: no verdict (the plant gives no plant and controller apart: Plant.parts() is None)"]

    def ms(t: float | None) -> str:
        return "none found" if t is None else f"{1e3 * t:.4g} ms"

    lim = s["max_stable_sample_time_s"]
    return [f"sampled loop: largest stable sample time {ms(lim['no_delay'])} ({ms(lim['one_sample_delay'])} with "
            "one sample of delay)"]
