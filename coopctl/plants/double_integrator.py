"""``kind = "double_integrator"``: the linear benchmark plant, a mass under PD position feedback.

``p'' = u / mass`` with ``u = k_p (v - p) - k_d w``: states p [m] and w [m/s], one reference (the position
setpoint v [m]), position limits ``p_min <= p <= p_max`` and force limits ``u_min <= u <= u_max``, each a
margin of its own (four affine margins).  The equilibrium of v is (v, 0) with u = 0, so the steady-state
admissible set is ``[p_min, p_max]`` less the tightening.  It is the yardstick of the reference-governor
literature: its exact reference governor is O-infinity's (``governor.kind = "oinf"``, :mod:`governors.oinf`),
against which the governors that predict are compared (``experiments/linear/``, ``tests/test_oinf.py``).
Written with the plant kit (:mod:`coopctl.plants.kit`), as a user's plant would be.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..spec import param
from . import Quantity, kit

__all__ = ["DoubleIntegratorPlant"]

Params = kit.record("model", mass=param(1.0, "the moving mass", unit="kg", gt=0))
Controller = kit.controller(k_p=param(1.0, "position gain", unit="N/m", gt=0),
                            k_d=param(1.2, "velocity gain", unit="N s/m", gt=0))
Constraints = kit.constraints(p_max=param(1.0, "largest position", unit="m"),
                              p_min=param(-1.0, "smallest position", unit="m"),
                              u_max=param(0.5, "largest force", unit="N"),
                              u_min=param(-0.5, "smallest force (most negative)", unit="N"))
Initial = kit.record("initial", p=param(0.0, "start position", unit="m"),
                     w=param(0.0, "start velocity", unit="m/s"))
Reference = kit.record("reference", p=param(0.9, "desired position", unit="m"))


class DoubleIntegratorPlant(kit.KitPlant):
    """The double integrator under PD feedback (see the module)."""

    name = "double_integrator"
    states = (Quantity("p", "m", "position"), Quantity("w", "m/s", "velocity"))
    references = (Quantity("p", "m", "position setpoint"),)
    inputs = (Quantity("u", "N", "force"),)
    measured = ("p", "w")
    Params, Controller, Constraints, Initial, Reference = Params, Controller, Constraints, Initial, Reference

    @staticmethod
    def control(s: Any, v: Any, p: Any, c: Any) -> Any:
        return c.k_p * (v[0] - s[0]) - c.k_d * s[1]

    @staticmethod
    def dynamics(s: Any, u: Any, p: Any) -> list[Any]:
        return [s[1], u[0] / p.mass]

    @staticmethod
    def outputs(s: Any, u: Any) -> dict[str, Any]:
        return {"p": s[0], "u": u[0]}

    @staticmethod
    def equilibrium(v: np.ndarray, p: Any, c: Any) -> np.ndarray:
        return np.array([float(v[0]), 0.0])  # at rest on the setpoint, no force

    @classmethod
    def steady_references(cls, pm_rows: np.ndarray, pk_rows: np.ndarray, controller: Any, estimate: Any,
                          pc: np.ndarray | None = None) -> np.ndarray:
        """Per row, ``[p_min, p_max]`` of its (tightened) constraint vector, exactly: the equilibrium (v, 0) has
        u = 0, so the position bounds alone bound v (empty, ``(inf, -inf)``, where u = 0 breaks a force bound).
        Shape (N, 2); the kit's search over a span is not needed."""
        at = {name: i for i, name in enumerate(cls.constraint_names)}
        out = []
        for pk in np.atleast_2d(pk_rows):
            lo, hi = pk[at["p_min"]], pk[at["p_max"]]
            ok = pk[at["u_min"]] <= 0.0 <= pk[at["u_max"]] and lo <= hi
            out.append((lo, hi) if ok else (np.inf, -np.inf))
        return np.array(out, dtype=float)
