"""Two tanks in series (square-root outflow), a pump into tank 1, a level controller on tank 2.

A plant of one's own for ``coopctl run``, ``analyze`` and ``sweep`` (``two_tank.toml`` beside it): the model
is written once, in CasADi (``control`` and ``dynamics``); the kit (:mod:`coopctl.plants.kit`) derives
the closed loop, the margins, the Jacobians and the steady-state admissible set from it.
"""

import casadi as ca
import numpy as np

from coopctl.plants import Quantity, kit
from coopctl.spec import param

Params = kit.record(
    "model",
    area1=param(0.01, "tank 1 cross-section", unit="m^2", gt=0),
    area2=param(0.01, "tank 2 cross-section", unit="m^2", gt=0),
    outlet1=param(0.002, "tank 1 outlet area (into tank 2)", unit="m^2", gt=0),
    outlet2=param(0.0015, "tank 2 outlet area (to the drain)", unit="m^2", gt=0),
    g=param(9.81, "gravity", unit="m/s^2", gt=0),
)
Controller = kit.controller(
    believes=("outlet2", "g"),  # the feed-forward's model of the drain
    k_p=param(0.01, "level gain: pump flow per metre of level error", unit="m^2/s", ge=0),
    feedforward=param(1.0, "share of the believed steady pump flow fed forward", ge=0, le=1),
)
Constraints = kit.constraints(
    h1_max=param(0.6, "highest level of tank 1", unit="m"),
    h1_min=param(0.05, "lowest level of tank 1", unit="m"),
    h2_max=param(0.8, "highest level of tank 2", unit="m"),
    h2_min=param(0.05, "lowest level of tank 2", unit="m"),
    q_max=param(0.008, "largest pump flow", unit="m^3/s"),
    q_min=param(0.0, "smallest pump flow (the pump cannot suck back)", unit="m^3/s"),
)
Initial = kit.record("initial", h1=param(0.1125, "start level of tank 1 (at rest under h2 = 0.2 m)", unit="m"),
                     h2=param(0.2, "start level of tank 2", unit="m"))
Reference = kit.record("reference", h2=param(1.0, "desired level of tank 2", unit="m"))


def outflow(area, g, h):
    """Torricelli: the flow [m^3/s] out of an outlet of ``area`` under a level ``h`` (none below 0)."""
    return area * ca.sqrt(2.0 * g * ca.fmax(h, 0.0))


class TwoTank(kit.KitPlant):
    name = "two_tank"
    states = (Quantity("h1", "m", "level of tank 1"), Quantity("h2", "m", "level of tank 2"))
    references = (Quantity("h2", "m", "level of tank 2"),)
    inputs = (Quantity("q", "m^3/s", "pump flow"),)
    measured = ("h1", "h2")
    Params, Controller, Constraints, Initial, Reference = Params, Controller, Constraints, Initial, Reference
    span = (0.0, 2.0)  # levels [m] where the admissible steady set is looked for

    @staticmethod
    def control(s, v, p, c):
        return c.k_p * (v[0] - s[1]) + c.feedforward * outflow(c.outlet2, c.g, v[0])

    @staticmethod
    def dynamics(s, u, p):
        q1, q2 = outflow(p.outlet1, p.g, s[0]), outflow(p.outlet2, p.g, s[1])
        return [(u[0] - q1) / p.area1, (q1 - q2) / p.area2]

    @staticmethod
    def outputs(s, u):
        return {"h1": s[0], "h2": s[1], "q": u[0]}

    @staticmethod
    def equilibrium(v, p, c):
        # k_p (v - h2) + ff = c2 sqrt(h2): a quadratic in y = sqrt(h2), its positive root (stable form)
        c2 = p.outlet2 * np.sqrt(2.0 * p.g)
        rhs = c.k_p * v[0] + c.feedforward * c.outlet2 * np.sqrt(2.0 * c.g * max(v[0], 0.0))
        y = 2.0 * rhs / (c2 + np.sqrt(c2**2 + 4.0 * c.k_p * rhs)) if rhs > 0 else 0.0
        h2 = y * y
        return np.array([h2 * (p.outlet2 / p.outlet1) ** 2, h2])  # tank 1 passes the same flow
