"""Export an experiment's bisection reference governor as a standalone C99 library.

``coopctl export EXPERIMENT.toml --out DIR`` writes a folder a real-time
target can compile without CasADi or Python:

- ``coopgov.h``: the documented API (``coopgov_init``, ``coopgov_update``),
  the caller-owned state struct and the fixed worst-case work per update;
- ``coopgov.c``: projection, the update around the search (the bisection RG's
  state between updates, the trajectory ERG), the start check, operation for
  operation the same as the Python governors (:mod:`governors.bisection`,
  :mod:`governors.erg`);
- ``coopgov_model.c``: the library's own C: the CasADi functions its driver calls
  (:data:`EXPORT_FUNCTIONS`, post-processed by :func:`strict_casadi`), then
  :data:`coopctl.native.SHARED_FILES` unchanged (the step, the certificate and
  terminal condition with its early termination, the rollout, the bisection search
  with its orders) and the entry points of ``c_export/coopgov_glue.c``; it passes
  ``-std=c99 -Wall -Wextra -Werror`` and keeps no mutable static state (the
  certificates' cache is in the caller's ``coopgov_state``);
- ``coopgov_table.c``: the experiment's parameters as a constant table;
- ``main.c``: an example that replays a recorded ``trajectory.csv``;
- ``simulink/sfun_coopgov.c``: a C-MEX S-function wrapper (Simulink, dSpace),
  shipped as source and not compiled here;
- ``Makefile`` and ``README.md``.

A plant on the general kernel (:mod:`coopctl.plants`) exports its bisection RG the same way: its RK4
kernel's functions, its sizes, its state and reference names in the header, the table and the example.

Because the export compiles the library's own source, it computes the same
floating-point operations and gives bit-identical applied references for every
option value (compiled without ``-ffast-math`` and without FMA contraction).
:class:`ExportedGovernor` drives a compiled export from
:func:`coopctl.simulation.simulate` through ctypes.
"""

from __future__ import annotations

import ctypes
import dataclasses
import functools
import math
import os
import re
import shutil
import subprocess
from importlib import resources
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from governors import REGISTRY, Event, Governor, GovernorError, NoOptions, Status, UpdateInfo, options_for, resolve_kind

from . import __version__, native
from .config import Experiment
from .kernel import SUBSTEPS, has_certificate, native_functions
from .plants.rod.closed_loop import N_PC, N_PM
from .plants.rod.constraints import CONSTRAINT_NAMES, CONSTRAINT_PARAM_NAMES, N_BOUNDS, N_PK
from .plants.rod.control_laws import CONTROLLER_PARAM_NAMES
from .plants.rod.model import MODEL_PARAM_NAMES
from .simulation import build_context
from .spec import ConfigError

__all__ = ["check_exportable", "export_experiment", "ExportResult", "WorstCase", "worst_case", "model_source",
           "compile_export", "CompiledExport", "ExportedGovernor", "STRICT_CFLAGS", "LIBRARY_SOURCES"]

STRICT_CFLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-O2")
"""Flags the exported folder is tested with (no ``-ffast-math``: it would break bit identity)."""
LIBRARY_SOURCES = ("coopgov.c", "coopgov_model.c", "coopgov_table.c")
"""The library's translation units (``main.c`` is the example, ``simulink/`` the wrapper)."""
DESIGN_SPAN_X = 20.0
"""Largest x step [m] the header's worst-case bound assumes when x is not bounded."""
_KNOWN_KEYS = {"bisection": ("tolerance", "min_step", "warm_start"),
               "erg": ("dsm", "kappa", "attraction_smoothing", "influence", "static_margin", "trajectory_horizon")}
_IGNORED_KEYS = {"erg": ("lyapunov_weights", "grid_points", "threshold_scale")}  # Lyapunov DSM only

STATUS_NAMES = {0: Status.OK, 1: Status.AT_TARGET, 2: Status.HOLD, -1: Status.INADMISSIBLE_START,
                -2: Status.BAD_INPUT, -3: Status.NOT_INITIALIZED}
"""Status codes of ``coopgov_update`` and their :class:`governors.UpdateInfo` names."""


def check_exportable(exp: Experiment) -> None:
    """Raise a :class:`~coopctl.spec.ConfigError` if the experiment's governor cannot be exported.

    Exported: the bisection RG (``governor.kind = "bisection"``) and the ERG
    with the trajectory DSM (``kind = "erg"``, ``dsm = "trajectory"``), each
    with its nominal prediction model, any controller model (the steady-state
    interval is computed here, at export time) and any constraint set.
    A plant on the general kernel (not :func:`coopctl.kernel.has_certificate`) exports its bisection RG
    (without the terminal condition, which the configuration refuses for it) when the C can start and project
    as the library does: its reference a selection of its states (:meth:`~coopctl.plants.Plant.reference_of`),
    its projection the clip of :attr:`~coopctl.plants.Plant.projected_reference` to its steady interval (the
    rod-only certificate is then not compiled, ``COOP_CERTIFIES 0``).
    Refused: the MPC,
    the Lyapunov ERG (its update sums with numpy's BLAS, whose order C cannot reproduce bit for bit),
    user classes, robust governors (``[uncertainty]``: the scenario ensemble is not exported),
    sampled prediction and options this exporter does not know.  Every value of the options it
    knows is exported: ``warm_start`` true and false, ``governor.terminal_condition`` and
    ``governor.early_termination`` true and false (the export runs the library's rollout and search,
    :func:`model_source`).
    """
    plant = exp.plant.definition
    kind = exp.governor.kind
    if kind not in _KNOWN_KEYS or resolve_kind(kind) is not REGISTRY.get(kind):
        raise ConfigError(f"export: governor.kind = {kind!r} cannot be exported: only the bisection reference "
                          "governor (kind = 'bisection') and the trajectory ERG (kind = 'erg', dsm = 'trajectory') "
                          "are exported to C")
    if exp.robust is not None:
        raise ConfigError("export: [uncertainty] makes a robust governor whose scenario ensemble is not "
                          "exported; remove [uncertainty] to export the nominal governor")
    if exp.governor.predict_sampled:
        raise ConfigError("export: governor.predict_sampled = true: sampled prediction is not exported "
                          "(the exported prediction is the continuous closed loop)")
    opts = exp.governor.options.get(kind)
    if kind == "erg" and opts is not None and opts.dsm != "trajectory":
        raise ConfigError(f"export: governor.erg.dsm = {opts.dsm!r} cannot be exported: only the trajectory DSM "
                          "is (the Lyapunov DSM's update sums with numpy's BLAS, not reproducible bit for bit)")
    for f in dataclasses.fields(opts) if opts is not None else ():
        if f.name in _KNOWN_KEYS[kind] or f.name in _IGNORED_KEYS.get(kind, ()):
            continue
        default = f.default if f.default is not dataclasses.MISSING else None
        if getattr(opts, f.name) != default:
            raise ConfigError(f"export: governor.{kind}.{f.name} is not exported "
                              f"(known keys: {', '.join(_KNOWN_KEYS[kind])})")
    if not has_certificate(plant):
        _check_general_plant(exp)


def _v0_index(plant: Any) -> tuple[int, ...] | None:
    """The states the plant's :meth:`~coopctl.plants.Plant.reference_of` reads, one per reference component, or
    ``None`` when it is not such a selection (then C cannot start as the library starts)."""
    n = len(plant.states)
    probe = np.asarray(plant.reference_of(np.arange(n, dtype=float)), dtype=float)
    index = tuple(int(i) for i in np.round(probe))
    if (probe.shape != (len(plant.references),) or not np.array_equal(probe, index)
            or any(not 0 <= i < n for i in index)):
        return None
    s = np.random.default_rng(0).normal(size=n)
    return index if np.array_equal(np.asarray(plant.reference_of(s), dtype=float), s[list(index)]) else None


def _check_general_plant(exp: Experiment) -> None:
    """What the export of a plant on the general kernel needs, each refused in one line naming the plant: the
    bisection RG, a start the C can read (a reference that is a selection of states) and a projection the C
    can compute (the projected reference clipped to its steady interval, the other components unchanged)."""
    plant = exp.plant.definition
    what = f"export: plant.kind = {plant.name!r}"
    if exp.governor.kind != "bisection":
        raise ConfigError(f"{what} is on the general kernel: only the bisection RG (governor.kind = 'bisection') "
                          "is exported for it (the trajectory ERG's navigation is the rod's)")
    if _v0_index(plant) is None:
        raise ConfigError(f"{what} cannot be exported: its reference_of() is not a selection of states, so the "
                          "exported coopgov_init cannot take the start's reference as the library does")
    cset = build_context(exp).constraints
    interval = plant.reference_interval(cset)
    at = plant.reference_names().index(plant.projected_reference)
    base = np.asarray(exp.reference.vector(), dtype=float)
    ok = interval is not None
    if ok:
        lo, hi = interval
        width = max(hi - lo, 1.0)
        for value in (lo - width, lo, 0.5 * (lo + hi), hi, hi + width):
            for shift in (0.0, 1.5):
                r = base + shift
                r[at] = value
                want = r.copy()
                want[at] = min(max(value, lo), hi)  # the C's projection (Python's min and max)
                ok = ok and np.array_equal(np.asarray(cset.project_reference(r), dtype=float), want)
    if not ok:
        raise ConfigError(f"{what} cannot be exported: its constraint set's project_reference() is not the clip of "
                          f"{plant.projected_reference!r} to its steady interval with the other components unchanged, "
                          "the projection the exported C computes")


@dataclasses.dataclass(frozen=True)
class WorstCase:
    """The fixed worst-case work of one update.

    Attributes
    ----------
    bisection_steps
        Rollouts of the bisection on [0, 1] down to the tolerance.
    geometric_steps
        Rollouts of the geometric bracket for a span of at most ``design_span``.
    design_span
        Largest ``max|target - v|`` the bound assumes [rad or m].
    horizon_steps
        Steps per rollout.
    substeps
        Substeps of a redone step.
    """

    bisection_steps: int
    geometric_steps: int
    design_span: float
    horizon_steps: int
    substeps: int
    kind: str = "bisection"
    """``"bisection"`` or ``"erg"`` (the trajectory ERG: one rollout per update)."""
    warm_start: bool = False
    """The search ordered by the last update (``governor.bisection.warm_start``)."""

    @property
    def search_steps(self) -> int:
        """Most rollouts of the search on the grid of c: the plain bisection's, or with ``warm_start`` the
        small-first search's (its first point, a doubling stride, then a bisection: 1 + 2 x as many)."""
        return 1 + 2 * self.bisection_steps if self.warm_start else self.bisection_steps

    @property
    def rollouts(self) -> int:
        """Most rollouts in one update (bisection: c = 1, with ``warm_start`` the smallest step after a hold,
        the search, the bracket, the hold check; ERG: 1)."""
        if self.kind == "erg":
            return 1
        return 1 + (1 if self.warm_start else 0) + self.search_steps + self.geometric_steps + 1

    @property
    def evals_per_step(self) -> int:
        """Most evaluations of the CasADi step per prediction step (1, plus the substeps of a redo)."""
        return 1 + self.substeps

    @property
    def step_evals(self) -> int:
        """Most evaluations of the CasADi step in one update."""
        return self.rollouts * self.horizon_steps * self.evals_per_step


def worst_case(tolerance: float, min_step: float, span: float, horizon_steps: int, substeps: int,
               warm_start: bool = False) -> WorstCase:
    """Count the rollouts of the slowest possible update, by running the governor's loops on their bounds.

    Parameters
    ----------
    tolerance, min_step
        The bisection options.
    span
        Largest ``max|target - v|`` [rad or m] (the geometric bracket's length grows with it).
    horizon_steps, substeps
        Steps per rollout and substeps of a redone step.
    warm_start
        The search ordered by the last update (the c = 1 check moved last while the reference is
        led, which it replaces; after a hold the bracket's smallest step first; the small-first search).
    """
    # every candidate rejected: the bracket [0, width] halves down to the tolerance (any path takes as
    # many steps), then the geometric bracket below it
    width, n_bis = 1.0, 0
    while width > tolerance:
        width *= 0.5
        n_bis += 1
    c, n_geo = 0.5 * width, 0
    while c * span >= min_step and c > 0.0:
        n_geo += 1
        c *= 0.5
    return WorstCase(n_bis, n_geo, float(span), int(horizon_steps), int(substeps), warm_start=bool(warm_start))


def _c_double(value: float) -> str:
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(f"export: a parameter is not finite ({value!r}); cannot export it")
    text = repr(value)  # shortest round-trip form: the C compiler reads back the same double
    return text if any(ch in text for ch in ".en") else text + ".0"


def _c_array(values: np.ndarray, names: tuple[str, ...]) -> str:
    rows = [f"    {_c_double(v)},  /* {n} */" for v, n in zip(values, names, strict=True)]
    return "{\n" + "\n".join(rows) + "\n  }"


TABLE_FIELDS: tuple[tuple[str, Any, str], ...] = (
    ("kind", "int", "COOPGOV_BISECTION (0) or COOPGOV_ERG_TRAJECTORY (1)"),
    ("pm", N_PM, "prediction model"),
    ("pc", N_PC, "controller and the model it uses"),
    ("pk", N_PK, "constraint set, tightened by governor.prediction_margin"),
    ("h", "double", "prediction step [s]"),
    ("horizon_steps", "int", "steps per rollout"),
    ("period", "double", "governor period [s]"),
    ("tolerance", "double", "bisection tolerance on c"),
    ("min_step", "double", "bisection: smallest step of the geometric bracket [rad or m]"),
    ("warm_start", "int", "bisection: the search ordered by the last update"),
    ("grid", "int", "bisection: points of the grid of c"),
    ("terminal", "int", "the terminal condition"),
    ("run_on", "int", "predictions run on past entry (early_termination = false)"),
    ("at_rest_tol", "double", "largest |s_dot| entry of a start at rest"),
    ("target_alpha_lo", "double", "projection of alpha_d [rad]"),
    ("target_alpha_hi", "double", ""),
    ("x_bounds", "int", "x bounds enabled"),
    ("target_x_lo", "double", "projection of x_d [m]"),
    ("target_x_hi", "double", ""),
    ("alpha_lo", "double", "steady-state admissible applied inclinations [rad], inset"),
    ("alpha_hi", "double", ""),
    ("x_lo", "double", "x bounds [m], tightened"),
    ("x_hi", "double", ""),
    ("kappa", "double", "ERG: DSM gain [1/s]"),
    ("eta", "double", "ERG: attraction smoothing [rad]"),
    ("influence", "double", "ERG: repulsion zone [rad]"),
    ("static_margin", "double", "ERG: static margin [rad]"),
    ("r_example", 2, "the experiment's desired reference (x_d, alpha_d), for main.c"),
)
"""The fields of ``coopgov_table`` in declaration order: (name, ``"int"``, ``"double"`` or an array length, comment)."""
KIND_CODES = {"bisection": 0, "erg": 1}


def table_values(exp: Experiment) -> dict[str, Any]:
    """The constant table of an experiment, as the Python governor sees it (:func:`~coopctl.simulation.build_context`).

    Raises
    ------
    ConfigError
        If the experiment cannot be exported (:func:`check_exportable`).
    """
    check_exportable(exp)
    kind = exp.governor.kind
    ctx = build_context(exp)
    opts = options_for(resolve_kind(kind), dict(exp.governor.options))
    cset = ctx.constraints
    plant = exp.plant.definition
    if not has_certificate(plant):
        return _general_table_values(exp, ctx, opts)
    lo, hi = cset.steady_alpha
    if kind == "erg":
        # ExplicitRG: the target is projected inside the repulsion zone; its rollouts span trajectory_horizon
        inset = float(opts.influence)
        steps = int(round((opts.trajectory_horizon or ctx.horizon) / ctx.prediction_step))
        erg = (float(opts.kappa), float(opts.attraction_smoothing), inset, float(opts.static_margin))
        bis, warm, grid = (0.0, 0.0), 0, 0
    else:
        inset, steps, erg = 0.0, int(ctx.horizon_steps), (0.0, 0.0, 0.0, 0.0)
        bis, warm = (float(opts.tolerance), float(opts.min_step)), int(bool(opts.warm_start))
        grid, width = 1, 1.0   # BisectionRG._grid
        while width > opts.tolerance:
            width *= 0.5
            grid *= 2
    x_bounds = bool(cset.config.x_bounds)
    return {
        "kind": KIND_CODES[kind],
        # the context's own vectors: what the Python governor predicts with
        "pm": np.array(ctx.params.pm),
        "pc": np.array(ctx.params.pc),
        "pk": np.array(ctx.params.pk),
        "h": float(ctx.prediction_step),
        "horizon_steps": steps,
        "period": float(ctx.period),
        "tolerance": bis[0],
        "min_step": bis[1],
        "warm_start": warm,
        "grid": grid,
        "terminal": int(ctx.terminal),
        "run_on": int(ctx.terminal and not ctx.early_termination),
        "at_rest_tol": float(ctx.AT_REST_TOL),
        # ConstraintSet.project_reference(r, inset): the bounds are lo + inset and hi - inset
        "target_alpha_lo": lo + inset,
        "target_alpha_hi": hi - inset,
        "x_bounds": int(x_bounds),
        "target_x_lo": cset.x_lo + inset,
        "target_x_hi": cset.x_hi - inset,
        "alpha_lo": lo,
        "alpha_hi": hi,
        "x_lo": cset.x_lo,
        "x_hi": cset.x_hi,
        "kappa": erg[0],
        "eta": erg[1],
        "influence": erg[2],
        "static_margin": erg[3],
        "r_example": exp.reference.vector(),
    }


def _grid(tolerance: float) -> int:
    grid, width = 1, 1.0   # BisectionRG._grid
    while width > tolerance:
        width *= 0.5
        grid *= 2
    return grid


def _general_table_values(exp: Experiment, ctx: Any, opts: Any) -> dict[str, Any]:
    """:func:`table_values` of a plant on the general kernel (the bisection RG, no terminal condition): the
    projected reference's steady interval in the ``target_alpha_*`` and ``alpha_*`` fields, no x bounds."""
    plant = exp.plant.definition
    lo, hi = plant.reference_interval(ctx.constraints)
    return {
        "kind": KIND_CODES["bisection"], "pm": np.array(ctx.params.pm), "pc": np.array(ctx.params.pc),
        "pk": np.array(ctx.params.pk), "h": float(ctx.prediction_step), "horizon_steps": int(ctx.horizon_steps),
        "period": float(ctx.period), "tolerance": float(opts.tolerance), "min_step": float(opts.min_step),
        "warm_start": int(bool(opts.warm_start)), "grid": _grid(opts.tolerance), "terminal": int(ctx.terminal),
        "run_on": int(ctx.terminal and not ctx.early_termination), "at_rest_tol": float(ctx.AT_REST_TOL),
        "target_alpha_lo": lo, "target_alpha_hi": hi, "x_bounds": 0, "target_x_lo": 0.0, "target_x_hi": 0.0,
        "alpha_lo": lo, "alpha_hi": hi, "x_lo": 0.0, "x_hi": 0.0, "kappa": 0.0, "eta": 0.0, "influence": 0.0,
        "static_margin": 0.0, "r_example": exp.reference.vector(), "kernel": ctx.kernel,
        "names": {"pm": tuple(f.name for f in dataclasses.fields(exp.model)),
                  "pc": tuple(f"pc[{i}]" for i in range(len(ctx.params.pc))),
                  "pk": tuple(f"pk[{i}]" for i in range(len(ctx.params.pk))),
                  "r_example": tuple(f"{r}_d" for r in plant.reference_names())},
    }


def _table_source(values: dict[str, Any], title: str) -> str:
    names = values.get("names") or {
        "pm": MODEL_PARAM_NAMES, "pc": CONTROLLER_PARAM_NAMES, "r_example": ("x_d", "alpha_d"),
        "pk": (*CONSTRAINT_PARAM_NAMES[:N_BOUNDS], *(f"enabled: {n}" for n in CONSTRAINT_NAMES))}
    lines = []
    for name, typ, comment in TABLE_FIELDS:
        value = values[name]
        note = f"  /* {comment} */" if comment else ""
        if typ == "int":
            lines.append(f"  .{name} = {int(value)},{note}")
        elif typ == "double":
            lines.append(f"  .{name} = {_c_double(value)},{note}")
        else:
            lines.append(f"  .{name} = {_c_array(np.asarray(value, dtype=float), names[name])},{note}")
    body = "\n".join(lines)
    return f"""/* coopgov_table.c -- the parameters of the exported experiment (generated by `coopctl export`).
 * {title}
 * Every value is printed in its shortest round-trip form: the compiler reads back the same doubles
 * the Python governor uses.
 */
#include "coopgov.h"

const coopgov_table coopgov_params = {{
{body}
}};
"""


_COMMON_TEXT = """\
 * Every governor period the caller passes the measured state s (7 values, in
 * coopctl's order x, x_dot, alpha, alpha_dot, beta, beta_dot, alpha_integral)
 * and the desired reference r = (x_d [m], alpha_d [rad]); coopgov_update returns
 * the applied reference v = (x_a, alpha_a) for the next period.
"""
_ADMISSIBLE_TEXT = """\
 * A candidate is admissible when the predicted closed loop from s, with the
 * candidate held, keeps every constraint margin >= 0 at the start and after
 * every step (stopping at the first violation) and, with the terminal condition
 * (table.terminal), enters the certified invariant set of the candidate within
 * the horizon (stopping there unless table.run_on); without it, over the whole
 * horizon.  The rollout and the search are coopctl's own C (coopgov_model.c).
"""
_BISECTION_TEXT = _COMMON_TEXT + """\
 * The algorithm and its floating-point operations are those of coopctl's
 * governor (governors/bisection.py; its search is coopctl/native/search.c,
 * the same text here), so the applied references are bit-identical:
 *   1. r is projected on the steady-state admissible set (the interval of
 *      applied inclinations, already inset, and the x bounds if enabled);
 *   2. c = 1 is tried first (one rollout; with warm_start, while the reference
 *      is being led, last instead, only if the grid point below it is admissible);
 *   3. otherwise c is bisected on [0, 1] down to the tolerance (with warm_start,
 *      after an update that found no grid point admissible, the small-first
 *      search on the grid, and after a hold the bracket's smallest step first);
 *   4. if no c >= tolerance is admissible, c = hi/2, hi/4, ... is tried while
 *      c * max|target - v| >= min_step;
 *   5. if still no c > 0 is admissible, the current v is checked and held
 *      (status COOPGOV_HOLD when it is no longer admissible either).
""" + _ADMISSIBLE_TEXT
_ERG_TEXT = _COMMON_TEXT + """\
 * The algorithm and its floating-point operations are those of coopctl's
 * Python ERG with the trajectory DSM (governors/erg.py), so the applied
 * references are bit-identical:
 *   1. r is projected on the steady-state admissible set, inset by influence;
 *   2. the candidate is v + t_s b Delta rho(target, v) (rho: attraction plus
 *      repulsion from the bounds; b: the back-off; Delta = kappa x the smallest
 *      margin of the last accepted rollout), clipped to the target;
 *   3. one rollout: if admissible, v moves there, Delta is renewed and b
 *      doubles back towards 1; else v is held (COOPGOV_HOLD) and b halves.
""" + _ADMISSIBLE_TEXT


_F0 = "static int casadi_f0("


def casadi_step_body(source: str) -> str:
    """The body of the generated step (``static int casadi_f0(...) { ... }``) in CasADi's C output.

    The same text in the Python backend's source (:mod:`coopctl.native`)
    and in the export means the same floating-point operations.
    """
    start = source.index(_F0)
    end = source.index("\n}\n", start) + 3  # the first closing brace in column 0 ends the function
    return source[start:end]


EXPORT_FUNCTIONS = (0, 3, 5, 6, 7, 9, 10, 11, 12, 13, 14)
"""The indices in :func:`coopctl.kernel.native_functions` of the CasADi functions the shared driver files
(:data:`coopctl.native.SHARED_FILES`) call: the step, the linearization, the margins, the FSAL steps and
their first stage and constants, the equilibrium's guess and the branch margins (the step first, so that
its body is ``casadi_f0`` as in the library)."""


GENERAL_EXPORT_FUNCTIONS = tuple(k for k in EXPORT_FUNCTIONS if k not in (3, 10, 11, 12))
"""Those of :data:`EXPORT_FUNCTIONS` a plant on the general kernel calls: not the linearization, the
equilibrium's guess and the branch margins, which only the certificate calls (not compiled without one)."""


def strict_casadi(text: str, count: int = len(EXPORT_FUNCTIONS)) -> str:
    """CasADi's C (:func:`coopctl.native.casadi_source`) post-processed for ``-std=c99 -Wall -Wextra -Werror``.

    The metadata functions and the sparsity constants only they use are dropped, each entry point
    becomes a ``static`` forwarder to its body, the global helpers (``casadi_sq`` ...) ``static``, and the
    bodies consume their unused ``iw``/``w``/``mem`` arguments; the bodies' text is unchanged.
    """
    lines = text.split("\n")
    out: list[str] = []
    i = 0
    head = re.compile(r"CASADI_SYMBOL_EXPORT int (\w+)\(const casadi_real\*\* arg, casadi_real\*\* res, "
                      r"casadi_int\* iw, casadi_real\* w, int mem\)\{")
    while i < len(lines):
        line = lines[i]
        if line.startswith("CASADI_SYMBOL_EXPORT "):
            block, depth = [line], line.count("{") - line.count("}")
            while depth > 0:
                i += 1
                block.append(lines[i])
                depth += lines[i].count("{") - lines[i].count("}")
            m = head.match(line)
            if m:
                body = re.search(r"return (casadi_f\d+)\(arg, res, iw, w, mem\);", "\n".join(block))
                if body is None:
                    raise RuntimeError(f"export: unexpected CasADi entry point {m[1]}")
                out.append(f"static int {m[1]}(const casadi_real** arg, casadi_real** res, casadi_int* iw, "
                           f"casadi_real* w, int mem) {{\n  return {body[1]}(arg, res, iw, w, mem);\n}}")
            i += 1
            continue
        out.append(line)
        i += 1
    text = "\n".join(out)
    text = re.sub(r"^static const casadi_int casadi_s\d+\[\d+\] = \{[^}]*\};\n", "", text, flags=re.M)
    text = re.sub(r"^(casadi_real|casadi_int|void|int) (casadi_\w+\()", r"static \1 \2", text, flags=re.M)
    text, n = re.subn(r"(static int casadi_f\d+\(const casadi_real\*\* arg, casadi_real\*\* res, casadi_int\* iw, "
                      r"casadi_real\* w, int mem\) \{\n)", r"\1  (void)iw; (void)w; (void)mem;\n", text)
    if n != count:
        raise RuntimeError(f"export: expected {count} generated CasADi function bodies, found {n}")

    def consume_arg(m: re.Match) -> str:
        # a constant body (the general kernel's placeholders, NaN or 0) reads no input: consume arg too
        return m[0] if "arg[" in m[0] else m[0].replace("(void)iw;", "(void)arg; (void)iw;", 1)

    return re.sub(r"static int casadi_f\d+\(const casadi_real\*\* arg.*?\n}\n", consume_arg, text, flags=re.S)


def model_source(kernel: Any = None) -> tuple[str, dict[str, int]]:
    """``coopgov_model.c``: the library's own C, compiled as one translation unit, and the step's work sizes.

    CasADi's functions the shared driver files call (:data:`EXPORT_FUNCTIONS`, generated as the library
    generates them and post-processed by :func:`strict_casadi`), the library's size macros, the shared
    driver files (:data:`coopctl.native.SHARED_FILES`: the step, the certificate and terminal condition,
    the rollout, the bisection search) unchanged, and the entry points ``coopgov.c`` calls
    (``c_export/coopgov_glue.c``).
    """
    general = kernel is not None and not kernel.certifies
    funs = kernel.functions if general else native_functions()
    fun = funs[0]
    used = GENERAL_EXPORT_FUNCTIONS if general else EXPORT_FUNCTIONS
    casadi = strict_casadi(native.casadi_source([funs[k] for k in used]), len(used))
    sizes = {"SZ_ARG": int(fun.sz_arg()), "SZ_RES": int(fun.sz_res()), "SZ_IW": int(fun.sz_iw()),
             "SZ_W": max(int(fun.sz_w()), 1), "CERT_CACHE": native.cert_cache_bound()}
    source = (f"/* coopgov_model.c -- the prediction and the search, generated by `coopctl export` (CasADi "
              f"{ca.__version__}).\n"
              " * CasADi's functions of coopctl.kernel.native_functions() that the shared files call, post-processed\n"
              " * for -Wall -Wextra -Werror (metadata dropped, helpers and entry points made static, unused\n"
              " * arguments consumed; the bodies are CasADi's text, unchanged), then coopctl's size macros and\n"
              f" * coopctl/native's {', '.join(native.SHARED_FILES)}: the library's own source, the same text,\n"
              " * so the same operations in the same order.  Do not edit. */\n"
              '#include "coopgov.h"\n\n' + casadi + "\n" + native.size_defines(funs, kernel)
              + native.driver_source(native.SHARED_FILES) + _template("coopgov_glue.c"))
    return source, sizes


def _plant_fields(plant: Any, general: bool) -> dict[str, Any]:
    """The template fields of the plant's sizes, names and indices (for the rod the text it always had)."""
    states, refs = plant.state_names(), plant.reference_names()
    columns = plant.trajectory_columns()
    v0 = _v0_index(plant)
    at = refs.index(plant.projected_reference)
    q = next(r for r in plant.references if r.name == plant.projected_reference)
    return {
        "NS": len(states), "NREF": len(refs), "NG": len(plant.constraint_names),
        "REF_UNITS": ", ".join(f"{r.name} [{r.unit}]" for r in plant.references),
        "V0_INDEX": ", ".join(map(str, v0)), "V0_TEXT": ", ".join(f"s0[{i}]" for i in v0),
        # the rod's x bounds clip its first component; another plant has none (x_bounds = 0)
        "PROJECTED": at, "BOXED": at if general else 0, "PROJECTED_NAME": q.name, "PROJECTED_UNIT": q.unit,
        "STATE_NAMES": ", ".join(states), "REF_NAMES": ", ".join(f"{r}_d" for r in refs),
        "REF_ARGS": " ".join(f"{r}_d" for r in refs), "REF_EXAMPLE": "0.5 2.0" if not general else
        " ".join(f"{x:g}" for x in plant.Reference().vector()),
        "COLUMNS": ", ".join(columns), "NCOL": len(columns),
        "STATE_COLS": ", ".join(str(columns.index(n)) for n in states),
        "APPLIED_COLS": ", ".join(str(columns.index(f"{r}_applied")) for r in refs),
        "REPLAY_HEADER": ",".join(["t", *(f"{r}_applied" for r in refs), "status", "rollouts",
                                   *(f"recorded_{r}_applied" for r in refs)]),
    }


def _general_text(plant: Any) -> str:
    """The header's algorithm text for a plant on the general kernel: the bisection RG's, its names."""
    states, refs = plant.state_names(), plant.reference_names()
    common = (f" * Every governor period the caller passes the measured state s ({len(states)} values, in\n"
              f" * coopctl's order {', '.join(states)})\n"
              f" * and the desired reference r = ({', '.join(f'{r}_d' for r in refs)}); coopgov_update returns\n"
              f" * the applied reference v = ({', '.join(f'{r}_a' for r in refs)}) for the next period.\n")
    text = _BISECTION_TEXT.replace(_COMMON_TEXT, common)
    return text.replace(" *   1. r is projected on the steady-state admissible set (the interval of\n"
                        " *      applied inclinations, already inset, and the x bounds if enabled);\n",
                        f" *   1. r is projected on the steady-state admissible set (the interval of\n"
                        f" *      {plant.projected_reference}, already inset);\n")


@dataclasses.dataclass(frozen=True)
class ExportResult:
    """What :func:`export_experiment` wrote."""

    out: Path
    files: tuple[Path, ...]
    worst: WorstCase


def _template(name: str) -> str:
    return resources.files("coopctl").joinpath("c_export", name).read_text()


def _fill(text: str, values: dict[str, Any]) -> str:
    for k, v in values.items():
        text = text.replace(f"@{k}@", str(v))
    left = re.findall(r"@[A-Z_]+@", text)
    if left:
        raise RuntimeError(f"unfilled template fields {sorted(set(left))}")
    return text


def export_experiment(exp: Experiment, out: str | Path, source: str = "") -> ExportResult:
    """Write the C library of ``exp``'s bisection governor into the folder ``out``.

    Parameters
    ----------
    exp
        The experiment (its governor must be exportable, see :func:`check_exportable`).
    out
        Output folder (created; existing files of the export are overwritten).
    source
        Where the experiment came from, for the generated comments.

    Raises
    ------
    ConfigError
        If the governor cannot be exported.
    """
    values = table_values(exp)
    plant = exp.plant.definition
    general = not has_certificate(plant)
    model, sizes = model_source(values["kernel"]) if general else model_source()
    # the general kernel's RK4 step never redoes a step in substeps (its substeps are inside the one step)
    substeps = 0 if general else SUBSTEPS
    kind = exp.governor.kind
    title = (exp.title or "untitled experiment").replace("*/", "* /")
    where = (source or "an experiment").replace("*/", "* /")
    h, n = values["h"], values["horizon_steps"]
    if kind == "erg":
        wc = WorstCase(0, 0, 0.0, n, SUBSTEPS, kind="erg")
        algorithm = _ERG_TEXT
        worst_c = (f" *   rollouts per update   = COOPGOV_MAX_ROLLOUTS = 1 (the candidate v + t_s b Delta rho)\n"
                   f" *   steps per rollout     <= COOPGOV_HORIZON_STEPS = {n} (trajectory horizon "
                   f"{n * h:g} s / step {h:g} s)\n"
                   f" *   step evaluations per step <= 1 + COOPGOV_SUBSTEPS = {wc.evals_per_step} (a step whose "
                   f"torque regime\n *       changes, or in which the rod reaches the ground, is redone in "
                   f"{SUBSTEPS} substeps)\n"
                   f" *   => at most COOPGOV_MAX_STEP_EVALS = 1 x {n} x {wc.evals_per_step} = {wc.step_evals}\n"
                   " *      evaluations of coopgov_model_step per update (a rejected candidate stops at its\n"
                   " *      first violation).\n")
        worst_md = (f"Exactly one rollout per update, of at most {n} steps, each step at most "
                    f"{wc.evals_per_step} evaluations of the CasADi step (1, plus {SUBSTEPS} when the step is "
                    f"redone in substeps): at most {wc.step_evals} step evaluations (`COOPGOV_MAX_STEP_EVALS`).")
        name = "explicit reference governor (trajectory DSM)"
    else:
        if general:  # the projected component's interval; another component is unbounded
            others = [DESIGN_SPAN_X] if len(plant.references) > 1 else []
            span = max([values["alpha_hi"] - values["alpha_lo"], *others])
        else:
            span = max(math.pi, (values["x_hi"] - values["x_lo"]) if values["x_bounds"] else DESIGN_SPAN_X)
        wc = worst_case(values["tolerance"], values["min_step"], span, n, substeps, bool(values["warm_start"]))
        search = (f"{wc.search_steps} (the small-first search on the grid of {values['grid']} points)"
                  if wc.warm_start else f"{wc.bisection_steps} (bisection to tolerance {values['tolerance']!r})")
        algorithm = _BISECTION_TEXT if not general else _general_text(plant)
        if general:
            redo_c = (f"(the RK4 step of the\n *       general kernel, {values['kernel'].substeps} RK4 substeps inside "
                      "one evaluation, is never redone)\n")
            redo_md = "the general kernel's RK4 step is never redone"
        else:
            redo_c = (f"(a step whose torque regime\n *       changes, or in which the rod reaches the ground, is "
                      f"redone in {SUBSTEPS} substeps)\n")
            redo_md = f"1, plus {SUBSTEPS} when the step is redone in substeps"
        note = (" (min_step = 0: the bracket halves c until it underflows)" if values["min_step"] == 0
                else f" (min_step = {values['min_step']!r})")
        worst_c = (f" *   rollouts per update   <= COOPGOV_MAX_ROLLOUTS = {wc.rollouts}\n"
                   f" *       = 1 (c = 1, or with warm_start its check after the search)"
                   f"{' + 1 (after a hold: the smallest step)' if wc.warm_start else ''}\n"
                   f" *         + {search}\n"
                   f" *         + {wc.geometric_steps} (geometric bracket, for max|target - v| <= "
                   f"COOPGOV_DESIGN_SPAN = {span:g})\n"
                   " *         + 1 (the hold check)\n"
                   f" *   steps per rollout     <= COOPGOV_HORIZON_STEPS = {n} (horizon "
                   f"{exp.governor.horizon:g} s / step {h:g} s)\n"
                   f" *   step evaluations per step <= 1 + COOPGOV_SUBSTEPS = {wc.evals_per_step} {redo_c}"
                   f" *   => at most COOPGOV_MAX_STEP_EVALS = {wc.rollouts} x {n} x {wc.evals_per_step} = "
                   f"{wc.step_evals}\n"
                   " *      evaluations of coopgov_model_step per update.\n"
                   " * The geometric bracket's length grows with the span: for a span S it runs at most\n"
                   f" * the number of k >= 1 with 2^-({wc.bisection_steps} + k) S >= min_step rollouts, i.e. one more "
                   "rollout\n"
                   f" * per doubling of S beyond COOPGOV_DESIGN_SPAN{note}.\n"
                   " * A typical update does far less: 0 rollouts when v is at the target, 1 when the\n"
                   " * target is admissible; rejected rollouts stop at the first violation.\n")
        worst_md = (f"At most {wc.rollouts} rollouts (1 for c = 1, "
                    f"{'1 for the smallest step after a hold, ' if wc.warm_start else ''}{search} for the search, "
                    f"{wc.geometric_steps} for the geometric bracket when "
                    f"max|target - v| <= {span:g}, 1 hold check) of at most {n} steps, each step at most "
                    f"{wc.evals_per_step} evaluations of the CasADi step ({redo_md}): at most {wc.step_evals} step "
                    "evaluations (`COOPGOV_MAX_STEP_EVALS`). Larger spans add one rollout per doubling. Typical "
                    "updates are far cheaper: none when v is at the target, one when the target is admissible at once.")
        name = "bisection reference governor"
    fields = {
        "EXPERIMENT": f"{where}: {title}", "COOPCTL_VERSION": __version__, "CASADI_VERSION": ca.__version__,
        "GOVERNOR_NAME": name, "KIND": values["kind"], "ALGORITHM_TEXT": algorithm, "WORST_CASE_TEXT": worst_c,
        "WORST_CASE_MD": worst_md,
        "MAX_ROLLOUTS": wc.rollouts, "BISECTION_STEPS": wc.bisection_steps, "GEOMETRIC_STEPS": wc.geometric_steps,
        "DESIGN_SPAN": _c_double(wc.design_span), "HORIZON_STEPS": n, "SUBSTEPS": substeps,
        "MAX_EVALS": wc.step_evals, "PERIOD": repr(values["period"]),
        "NPM": len(values["pm"]), "NPC": len(values["pc"]), "NPK": len(values["pk"]),
        **_plant_fields(plant, general), **sizes,
    }
    out = Path(out)
    (out / "simulink").mkdir(parents=True, exist_ok=True)
    files = {
        "coopgov.h": _fill(_template("coopgov.h.in"), fields),
        "coopgov.c": _template("coopgov.c"),
        "coopgov_model.c": model,
        "coopgov_table.c": _table_source(values, f"{where}: {title}"),
        "main.c": _fill(_template("main.c"), fields),
        "Makefile": _template("Makefile"),
        "README.md": _fill(_template("README.md.in"), fields),
        "simulink/sfun_coopgov.c": _fill(_template("sfun_coopgov.c"), fields),
    }
    written = []
    for name, text in files.items():
        path = out / name
        path.write_text(text)
        written.append(path)
    return ExportResult(out=out, files=tuple(written), worst=wc)


@dataclasses.dataclass(frozen=True)
class CompiledExport:
    """An exported folder compiled by :func:`compile_export`."""

    library: Path
    objects: tuple[Path, ...]
    diagnostics: str
    """Everything the compiler printed (empty when warning-free)."""


def _compiler(cc: str | None) -> str:
    cc = cc or os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise RuntimeError("no C compiler found (set CC)")
    return cc


def compile_export(folder: str | Path, build: str | Path | None = None, cc: str | None = None,
                   cflags: tuple[str, ...] = STRICT_CFLAGS, example: bool = True) -> CompiledExport:
    """Compile an exported folder: the library objects, a shared library for ctypes and the example.

    Parameters
    ----------
    folder
        A folder written by :func:`export_experiment`.
    build
        Where objects go (default: ``folder/build``).
    cc
        The C compiler (default: ``$CC``, else ``cc``).
    cflags
        Compile flags (``-fPIC`` is added for the objects of the shared library).
    example
        Also build ``main.c`` into ``coopgov_replay``.

    Raises
    ------
    RuntimeError
        If a compilation fails (the message holds the compiler's output).
    """
    folder = Path(folder)
    build = Path(build) if build is not None else folder / "build"
    build.mkdir(parents=True, exist_ok=True)
    cc = _compiler(cc)
    out: list[str] = []

    def run(cmd: list[str]) -> None:
        proc = subprocess.run(cmd, capture_output=True, text=True)
        out.append(proc.stdout + proc.stderr)
        if proc.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed:\n{proc.stdout}{proc.stderr}")

    objects = []
    for src in LIBRARY_SOURCES:
        obj = build / (Path(src).stem + ".o")
        run([cc, *cflags, "-fPIC", "-c", str(folder / src), "-o", str(obj)])
        objects.append(obj)
    library = build / "libcoopgov.so"
    run([cc, "-shared", "-o", str(library), *map(str, objects), "-lm"])
    if example:
        run([cc, *cflags, "-o", str(build / "coopgov_replay"), str(folder / "main.c"), *map(str, objects), "-lm"])
    return CompiledExport(library=library, objects=tuple(objects), diagnostics="".join(out))


class _Info(ctypes.Structure):
    _fields_ = [("rollouts", ctypes.c_int), ("steps", ctypes.c_long), ("redone_steps", ctypes.c_long),
                ("projected", ctypes.c_int), ("c", ctypes.c_double), ("delta", ctypes.c_double)]


def _ctype(typ: Any) -> Any:
    return ctypes.c_int if typ == "int" else ctypes.c_double if typ == "double" else ctypes.c_double * typ


class _Table(ctypes.Structure):
    _fields_ = [(name, _ctype(typ)) for name, typ, _ in TABLE_FIELDS]


@functools.lru_cache(maxsize=16)
def _table_type(n_pm: int, n_pc: int, n_pk: int, n_ref: int) -> type[ctypes.Structure]:
    """``coopgov_table`` of a plant's sizes (:class:`_Table` is the rod's)."""
    if (n_pm, n_pc, n_pk, n_ref) == (N_PM, N_PC, N_PK, 2):
        return _Table
    sizes = {"pm": n_pm, "pc": n_pc, "pk": n_pk, "r_example": n_ref}
    fields = [(name, _ctype(sizes.get(name, typ))) for name, typ, _ in TABLE_FIELDS]
    return type("_PlantTable", (ctypes.Structure,), {"_fields_": fields})


def _dp(a: np.ndarray) -> Any:
    return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))


class ExportedGovernor(Governor):
    """The exported C governor as a :class:`governors.Governor`, through ctypes.

    Parameters
    ----------
    library
        A shared library built from an export (:attr:`CompiledExport.library`).
    context
        The Python governor's context (for :func:`coopctl.simulation.simulate`'s
        reported target); the C library does not use it.
    table
        Parameters to use instead of the library's own ``coopgov_params``
        (as :func:`table_values` returns them), or ``None``.
    """

    name = "exported"

    def __init__(self, library: str | Path, context: Any = None, table: dict[str, Any] | None = None) -> None:
        super().__init__(context, NoOptions())
        self.lib = ctypes.CDLL(str(library))
        # the plant's sizes (the rod's without a context): the library's structs are laid out by them
        kernel = getattr(context, "kernel", None)
        n, m = (kernel.n_state, kernel.n_ref) if kernel is not None else (7, 2)
        table_type = (_table_type(kernel.n_pm, kernel.n_pc, kernel.n_pk, kernel.n_ref) if kernel is not None
                      else _Table)
        self._table_type = table_type
        dp = ctypes.POINTER(ctypes.c_double)
        self.lib.coopgov_state_size.restype = ctypes.c_size_t
        self.lib.coopgov_init.argtypes = [ctypes.c_void_p, ctypes.c_void_p, dp, dp]
        self.lib.coopgov_init.restype = ctypes.c_int
        # addresses as integers: data_as() and byref() cost microseconds a call, most of an idle update
        self.lib.coopgov_update.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_void_p, ctypes.c_void_p,
                                            ctypes.c_void_p, ctypes.c_void_p]
        self.lib.coopgov_update.restype = ctypes.c_int
        self._state = ctypes.create_string_buffer(int(self.lib.coopgov_state_size()))
        self._table = None
        if table is not None:
            t = table_type()
            for key, _ in table_type._fields_:
                value = table[key]
                if isinstance(value, np.ndarray):
                    getattr(t, key)[:] = [float(x) for x in value]
                else:
                    setattr(t, key, value)
            self._table = t
        self.kind = (self._table if self._table is not None else table_type.in_dll(self.lib, "coopgov_params")).kind
        """0: bisection, 1: trajectory ERG (:data:`KIND_CODES`)."""
        self._info = _Info()
        self._v = np.empty(m)
        self._s = np.empty(n)
        self._r = np.empty(m)
        self._addr = (ctypes.addressof(self._state), self._s.ctypes.data, self._r.ctypes.data, self._v.ctypes.data,
                      ctypes.addressof(self._info))
        self.statuses: list[int] = []
        """Every update's status code."""
        self.work: list[tuple[int, int, int]] = []
        """Every update's (rollouts, prediction steps, steps redone in substeps)."""

    @property
    def period(self) -> float:
        """The period the library was exported with (its table's ``period``) [s]."""
        table = self._table if self._table is not None else self._table_type.in_dll(self.lib, "coopgov_params")
        return float(table.period)

    # the C library does v0, the start check and the projection itself: reset and update bypass
    # the template of governors.base.Governor
    def reset(self, t0: float, s0: np.ndarray, r: np.ndarray) -> np.ndarray:
        s0 = np.ascontiguousarray(s0, dtype=float)
        table = ctypes.byref(self._table) if self._table is not None else None
        status = self.lib.coopgov_init(self._state, table, _dp(s0), _dp(self._v))
        if status == -1:
            raise GovernorError("the initial state is not admissible for v0 = (x(0), alpha(0)) "
                                "(exported governor)")
        if status != 0:
            raise GovernorError(f"coopgov_init failed with status {status}")
        return self._v.copy()

    def update(self, t: float, s: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, Any]:
        self._s[:] = s
        self._r[:] = r
        state, s_addr, r_addr, v_addr, info_addr = self._addr
        status = self.lib.coopgov_update(state, float(t), s_addr, r_addr, v_addr, info_addr)
        self.statuses.append(status)
        info = self._info
        self.work.append((info.rollouts, info.steps, info.redone_steps))
        events: tuple[Event, ...] = (Event.PROJECTED_REFERENCE,) if info.projected else ()
        if status == 2:
            events += (Event.REJECTED_REFERENCE,) if self.kind == KIND_CODES["erg"] else (Event.INADMISSIBLE_HOLD,)
        extra = {"delta": info.delta} if self.kind == KIND_CODES["erg"] else {"c": info.c}
        return self._v.copy(), UpdateInfo(rollouts=info.rollouts, status=STATUS_NAMES.get(status, Status.HOLD),
                                          detail="" if status in STATUS_NAMES else f"status {status}",
                                          events=events, extra={**extra, "steps": float(info.steps)})
