"""Governors behind one interface, with a registry by name.

What is proved and what is evidence (issue 28)
-----------------------------------------------
Every governor that predicts (the bisection RG, nominal and robust; the MPC's certification; the
trajectory ERG) accepts a reference v only by the *terminal condition*: the prediction holding v must
keep every margin until it enters a certified invariant admissible set of v, and enter it within the
horizon (``governor.terminal_condition = true``, the default; ``native/certificate.c``).  The set is the
sublevel set ``{(s - xbar)' P (s - xbar) <= c*}`` of the equilibrium xbar(v), with P the modal Lyapunov
function of the linearization A (``native/modal.c``: a weighted sum of the squared modal amplitudes;
A'P + PA = -I where the eigen-decomposition fails) and c* chosen so that every margin and every branch
margin stays positive on it to first order.

- Proved, for the linearized loop: that sublevel set is invariant and admissible (steps 1-3 of the
  certificate; the modal P's P > 0 and A'P + PA < 0 are checked by Cholesky, not assumed; the fallback
  solves A'P + PA = -I and checks P > 0).  Checked,
  not proved, for the nonlinear loop: the margins and the decrease of V at the ellipsoid's critical
  points and axis ends (step 4; the level is halved where they fail); over 500 random (state, reference) pairs
  (10,000 x 2 with ``-m slow``) no prediction accepted by the terminal condition violates over 5
  horizons.
- Recursive feasibility (exact model, the plant stepping as the prediction does): once v is accepted
  at state s, the state one period later is the prediction's, whose rest enters the same set again,
  so holding v stays admissible, provided the set is invariant for the nonlinear, discrete-time
  loop (the prediction from the later state sees entry only from its step 100 on).  That proviso is
  the nonlinear checks' evidence, not a proof; a property test over slow, lightly damped rods checks
  the held reference before every update (``tests/test_terminal_condition.py``).
- The start: v0 = (x(0), alpha(0)) is accepted when its prediction enters a certified set, or, where
  v0 has none (the upright rod at rest: its equilibrium sits on the thrust's lower bound u1 = 0, a
  branch margin of 0), when the state is at rest at an equilibrium of v0 in every prediction loop
  with its margins kept (every entry of the closed loop's right-hand side within 1e-9: round-off; the
  paper's start has 6.6e-13): the state then does not move while v0 is held.  The test is of the
  state the governor is given: with measurement noise on the velocities at the upright start the
  measured state is not at rest and the start is refused (say ``terminal_condition = false``, or start
  off pi/2).
- Robust governors: each scenario's prediction must enter its own scenario's set.  The true state is
  no scenario's state, so safety on the true plant is claimed only through holding the last accepted
  reference, under the assumptions that the plant lies in the declared box and that the box's
  vertices bound the margins.  The latter is an assumption, not a fact: the 15 s minimum margin for
  v = (0.5, 1.9) from the paper's start is 0.42 at I_b = 2, 0.18 at I_b = 40 and 0.10 at I_b = 26
  (not monotone in I_b).  Tests judge it on the true plant with their own arithmetic.
- Sampled, delayed predictions (``predict_sampled``): the condition on the continuous rest of the
  prediction; the set is the continuous loop's, so that the sampled loop keeps it is evidence.
- Not covered (the finite-horizon verdict, said in one line where it applies): loops with integral
  action (k_i > 0: the certificate leaves the integral state out) and the CasADi-VM fallback
  (refuses governed runs with it).  The C export compiles the library's own C: the same condition.
- No certified set exists for a reference whose inclination is exactly pi/2 under the feedforward
  law (the equilibrium is the law's 0/0 point): such a reference is never accepted, only held as the
  start.
- Liveness is measured, not proved: a prediction may need longer than the horizon to enter, and the
  governor then holds (rg.toml under the nominal law with a 5 s horizon: its first move needs 6.44 s).
  On the slow rods of issue 28 (slowest modes -0.019 to -0.027 1/s) the short first steps enter
  within seconds (case A: 2.6 s for 1/16 of the way; 74.6-90.1 s with the A'P + PA = -I ellipsoid, under
  which every case held its start), and cases A-D settle with a 15 s and a 40 s horizon, in
  1.5-11 minutes (93-645 s) (``docs/methods.md``).  The ERG's Lyapunov DSM uses a sublevel set of its own
  (``governors/erg.py``) and is nominal only.

``REGISTRY`` maps a kind (the ``[governor] kind`` key) to its class, like
scipy's ``solve_ivp`` methods.  A plug-in governor (a subclass of
:class:`governors.base.Governor`) is selected in one of three ways:

- ``kind = "mygov"``: an entry point named ``mygov`` in the group
  ``coopctl.governors`` of an installed distribution (as pytest finds its
  plug-ins), e.g. ``[project.entry-points."coopctl.governors"] mygov =
  "mypkg.gov:MyGovernor"``;
- ``kind = "package.module:ClassName"``: a module found on the installed
  import path (``sys.path`` without the current directory) or in a folder
  named explicitly (``governor.plugin_path``, ``--plugin-path``);
- :func:`register` from Python.

The plug-in's ``[governor.<name>]`` table, keyed by the class's ``name``, holds
its options (its ``Options`` dataclass).  A plug-in's name must differ from the
built-in kinds (:data:`BUILTIN`).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from coopctl.plugins import Registry, locate, plugin_search_path
from coopctl.spec import ConfigError

from .base import Event, Governor, GovernorContext, GovernorError, NoOptions, Status, UpdateInfo
from .bisection import BisectionRG
from .erg import ExplicitRG, LyapunovERG, TrajectoryERG
from .mpc import MpcGovernor
from .none import NoGovernor
from .oinf import OinfRG

__all__ = ["REGISTRY", "BUILTIN", "ENTRY_POINT_GROUP", "Governor", "GovernorContext", "GovernorError", "NoOptions",
           "UpdateInfo", "Status", "Event", "ExplicitRG", "LyapunovERG", "TrajectoryERG", "OinfRG", "resolve_kind",
           "options_class", "options_for", "register", "locate_kind", "plugin_search_path"]

BUILTIN: dict[str, type[Governor]] = {
    "none": NoGovernor,
    "bisection": BisectionRG,
    "erg": ExplicitRG,
    "mpc": MpcGovernor,
    "oinf": OinfRG,
}
"""The built-in kinds; no plug-in may take one of these names."""

ENTRY_POINT_GROUP = "coopctl.governors"
"""The entry-point group of installed governor plug-ins."""


def _clashes(cls: type[Governor], builtin: type[Governor]) -> bool:
    # a subclass that inherits a built-in's name and options (a variant of it) is no clash: its
    # [governor.<name>] table means the same; one that names itself like a built-in is
    return cls is not builtin and ("name" in vars(cls) or cls.Options is not builtin.Options)


_KINDS = Registry("governor", Governor, "governors.base.Governor", BUILTIN, ENTRY_POINT_GROUP,
                  entry_hint=" (its [governor.<name>] table)", clashes=_clashes)

REGISTRY: dict[str, type[Governor]] = _KINDS.kinds
"""Every kind known by name in this process: the built-ins and those added by :func:`register`."""

register = _KINDS.register
"""Add a governor class to :data:`REGISTRY` under ``cls.name`` (usable as a decorator); see
:meth:`coopctl.plugins.Registry.register`."""


def resolve_kind(kind: str, plugin_path: Sequence[str] = ()) -> type[Governor]:
    """The governor class of a kind: a registry name, an entry point, or ``"package.module:ClassName"``.

    Everything that can be checked without importing is checked first (:mod:`coopctl.plugins`, the
    rules the plant registry shares): the string's form; for a bare name, that an entry point of that
    name exists in :data:`ENTRY_POINT_GROUP`; for ``module:Class``, the module's location (found
    without executing it or its parent packages, on :func:`plugin_search_path`: ``plugin_path`` and
    the installed import path, never the current directory) and, in its source, a top-level
    ``class ClassName``.  Only then is the module imported, so that a wrong kind such as ``"this:x"``
    never runs a module merely to be rejected.

    Parameters
    ----------
    kind
        The ``governor.kind`` value.
    plugin_path
        Folders searched first for a ``module:Class`` kind (``governor.plugin_path``, ``--plugin-path``).

    Raises
    ------
    ConfigError
        For an unknown kind (listing the known ones), a malformed string, a module that cannot be found
        or has no Python source, a source without that class, a module that fails to import, a class
        that does not implement the interface (or is abstract), or a plug-in whose name is a built-in
        kind.
    """
    return _KINDS.resolve(kind, plugin_path)


def locate_kind(kind: str, plugin_path: Sequence[str] = ()) -> Path | None:
    """The source file of a ``module:Class`` kind's module, located as :func:`resolve_kind` does
    (nothing imported); ``None`` for a registry name, an entry point or a module not found."""
    return locate(kind, plugin_path, "governor")


def options_class(name: str, kind_class: type[Governor] | None = None) -> type:
    """Options dataclass of the ``[governor.<name>]`` sub-table.

    ``name`` is a registered kind, or the ``name`` of ``kind_class`` (the experiment's plug-in).
    """
    cls = REGISTRY.get(name)
    if cls is None and kind_class is not None and kind_class.name == name:
        cls = kind_class
    if cls is None:
        known = sorted({*REGISTRY, *([kind_class.name] if kind_class is not None and kind_class.name else [])})
        raise ConfigError(f"unknown section [governor.{name}]; known: {', '.join(known)}, prediction_model "
                          "(a plug-in's table is named by its class's `name`)")
    return cls.Options


def options_for(cls: type[Governor], options: dict[str, Any]) -> Any:
    """The validated options of ``cls`` from the experiment's sub-tables (defaults if absent)."""
    return options.get(cls.name) or cls.Options()
