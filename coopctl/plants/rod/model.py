"""The UAV-UGV-rod model, written once.

Physical parameters (:class:`ModelParams`) and the Euler-Lagrange equations of
motion of section "Problem Statement" (eq. ``roboticsystem1`` and
``systemS3``) with the viscous frictions of section "Simulations".  The
functions here work on floats, numpy arrays and CasADi symbols alike; every
other use of the dynamics (simulation, Jacobians, control systems, governors)
is derived from :func:`accelerations`.

State layout (``STATE``): ``x`` [m], ``x_dot`` [m/s], ``alpha`` [rad],
``alpha_dot`` [rad/s], ``beta`` [rad], ``beta_dot`` [rad/s] and the
controller's integral state ``alpha_integral`` [rad s].
"""

from __future__ import annotations

import dataclasses
from typing import Any

import casadi as ca
import numpy as np

from ...spec import ConfigError, param, validate

__all__ = [
    "STATE",
    "MEASURED_STATES",
    "REFERENCE",
    "INPUTS",
    "ModelParams",
    "derived",
    "mass_matrix",
    "coriolis_matrix",
    "gravity_vector",
    "accelerations",
    "input_map",
]

STATE = ("x", "x_dot", "alpha", "alpha_dot", "beta", "beta_dot", "alpha_integral")
"""Names of the closed-loop state components, in order."""
MEASURED_STATES = STATE[:6]
"""The states a sensor reads (all but the controller's integral state): the names of the noise tables."""
REFERENCE = ("x", "alpha")
"""Names of the applied-reference components (x_a [m], alpha_a [rad])."""
INPUTS = ("u1", "u2", "u3")
"""Plant inputs: thrust u1 [N], torque u2 [N m], UGV force u3 [N]."""

IX, IXD, IA, IAD, IB, IBD, II = range(7)

MIN_THRUST_RATIO = 1e-6
"""Smallest T_max / (M_a g): below it the attainable alpha interval is narrower than 2e-6 rad."""


@dataclasses.dataclass(frozen=True)
class ModelParams:
    """Physical parameters of the plant, defaults from section "Simulations"."""

    NOT_IN_FILES = {"rod_torque": "set the plant's rod torque with disturbances.rod_torque and the governor's "
                                  "interval with uncertainty.disturbance_torque"}
    """Fields an experiment file's model tables do not take (nor list), each with where it is set: the
    plant's rod torque with ``disturbances.rod_torque``."""

    m_a: float = param(0.1, "UAV mass", unit="kg", gt=0)
    I_a: float = param(1.014e-3, "UAV moment of inertia", unit="kg m^2", gt=0)
    m_s: float = param(1.0, "UGV mass", unit="kg", gt=0)
    m_b: float = param(0.03, "object (rod) mass", unit="kg", gt=0)
    L: float = param(1.25, "rod length", unit="m", gt=0)
    I_b: float = param(2.0, "rod moment of inertia", unit="kg m^2", gt=0)
    d_G: float = param(0.625, "distance UGV joint to rod centre of mass, in (0, L]", unit="m", gt=0)
    g: float = param(9.81, "gravity acceleration", unit="m/s^2", gt=0)
    T_max: float = param(5.0, "maximum UAV thrust", unit="N", gt=0)
    tau_max: float = param(0.2, "maximum UAV torque", unit="N m", gt=0)
    F_max: float = param(20.0, "maximum UGV force, > T_max", unit="N", gt=0)
    zeta_x: float = param(1.5, "viscous friction on x", unit="N s/m", ge=0)
    zeta_alpha: float = param(0.1, "viscous friction on alpha", unit="N m s", ge=0)
    zeta_beta: float = param(0.05, "viscous friction on beta", unit="N m s", ge=0)
    rod_torque: float = param(0.0, "constant unmodelled torque on the rod joint, positive towards larger "
                                   "alpha (e.g. a cable's weight); set it with disturbances.rod_torque, the "
                                   "governor's interval with uncertainty.disturbance_torque", unit="N m")

    def __post_init__(self) -> None:
        validate(self, "model")
        if self.d_G > self.L:
            raise ConfigError(
                f"model.d_G = {self.d_G!r}: out of range, allowed (0, L] = (0, {self.L:g}] m"
            )
        if not self.F_max > self.T_max:
            # either key may be the one a user changed: name both, each with its allowed range
            raise ConfigError(
                f"model.T_max = {self.T_max:g} N is not below model.F_max = {self.F_max:g} N (the paper's "
                f"assumption F_max > T_max): allowed model.T_max in (0, {self.F_max:g}) N, or "
                f"model.F_max in ({self.T_max:g}, inf) N"
            )
        d = derived(self)
        weight = d["M_a"] * self.g
        if not all(np.isfinite(v) for v in (*d.values(), weight)):
            raise ConfigError("model: the derived masses and inertias M_t, M_a, I_0 overflow "
                              f"(M_a g = {weight:g} N, I_0 = {d['I_0']:g} kg m): allowed values whose products "
                              "stay finite (check model.m_a, m_b, m_s, L, I_b, d_G, g)")
        # the attainable inclinations are [acos(c), acos(-c)] with c = T_max / (M_a g): below
        # MIN_THRUST_RATIO the interval is narrower than 2e-6 rad and no constraint margin fits
        if self.T_max < MIN_THRUST_RATIO * weight:
            raise ConfigError(
                f"model.T_max = {self.T_max:g} N against the weight M_a g = {weight:g} N (M_a = m_b d_G / L + m_a, "
                f"model.m_a = {self.m_a:g} kg): the UAV can hold the rod only upright; allowed "
                f"model.T_max >= {MIN_THRUST_RATIO:g} M_a g = {MIN_THRUST_RATIO * weight:g} N, "
                "or a lighter model.m_a / m_b"
            )

    def derived_keys(self) -> tuple[str, ...]:
        """Fields not written in a model section: the rod torque is ``disturbances.rod_torque``'s."""
        return ("rod_torque",)

    def replace(self, **changes: Any) -> ModelParams:
        """Return a copy with ``changes`` applied (validated)."""
        return dataclasses.replace(self, **changes)

    def vector(self) -> np.ndarray:
        """Parameters as a float vector in field order, shape (15,)."""
        return np.array([getattr(self, n) for n in MODEL_PARAM_NAMES], dtype=float)

    @property
    def M_t(self) -> float:
        """Total mass m_s + m_b + m_a [kg]."""
        return derived(self)["M_t"]

    @property
    def M_a(self) -> float:
        """Apparent mass m_b d_G / L + m_a [kg]."""
        return derived(self)["M_a"]

    @property
    def I_0(self) -> float:
        """Moment of inertia divided by L, (m_b d_G^2 + I_b)/L + m_a L [kg m]."""
        return derived(self)["I_0"]


ModelParams.SECTION = "model"
MODEL_PARAM_NAMES = tuple(f.name for f in dataclasses.fields(ModelParams))
"""Names of the model parameter vector's entries, in order: the fields of :class:`ModelParams`."""
MODEL_PARAM_INDEX = {n: i for i, n in enumerate(MODEL_PARAM_NAMES)}
"""Position of each model parameter in the vector (``pm[MODEL_PARAM_INDEX["L"]]``)."""


class Named:
    """Read-only attribute access to a parameter vector (numpy or CasADi) through a name-to-index map.

    Looked up on access rather than copied into attributes, so that one class
    serves every vector (model, controller) and no name list is repeated.

    Parameters
    ----------
    index
        Name-to-position map of the vector (e.g. :data:`MODEL_PARAM_INDEX`).
    values
        The vector, indexable by position.
    """

    __slots__ = ("_index", "_values")

    def __init__(self, index: dict[str, int], values: Any) -> None:
        object.__setattr__(self, "_index", index)
        object.__setattr__(self, "_values", values)

    def __getattr__(self, name: str) -> Any:
        try:
            i = self._index[name]
        except KeyError:
            raise AttributeError(name) from None
        return self._values[i]

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("a parameter vector view is read-only")


def as_named(p: Any) -> Any:
    """Return an object with the model parameters as attributes.

    ``p`` may be a :class:`ModelParams`, or a vector (numpy or CasADi) in the
    order of :data:`MODEL_PARAM_NAMES`.
    """
    if isinstance(p, (ModelParams, Named)):
        return p
    return Named(MODEL_PARAM_INDEX, p)


def derived(p: Any) -> dict[str, Any]:
    """Derived quantities of section "Problem Statement".

    Returns
    -------
    dict
        ``M_t`` [kg], ``M_a`` [kg], ``I_0`` [kg m].
    """
    p = as_named(p)
    return {
        "M_t": p.m_s + p.m_b + p.m_a,
        "M_a": p.m_b * p.d_G / p.L + p.m_a,
        "I_0": (p.m_b * p.d_G**2 + p.I_b) / p.L + p.m_a * p.L,
    }


def _lib(z: Any) -> Any:
    return ca if isinstance(z, (ca.SX, ca.MX, ca.DM)) else np


def mass_matrix(alpha: Any, p: Any) -> Any:
    """Inertia matrix M(q) of eq. ``roboticsystem1``, shape (2, 2)."""
    d = derived(p)
    pn = as_named(p)
    m = _lib(alpha)
    off = -d["M_a"] * pn.L * m.sin(alpha)
    if m is ca:
        return ca.vertcat(ca.horzcat(d["M_t"], off), ca.horzcat(off, d["I_0"] * pn.L))
    return np.array([[d["M_t"], off], [off, d["I_0"] * pn.L]])


def coriolis_matrix(alpha: Any, alpha_dot: Any, p: Any) -> Any:
    """Coriolis matrix C(q, q_dot) of eq. ``roboticsystem1``, shape (2, 2)."""
    d = derived(p)
    pn = as_named(p)
    m = _lib(alpha)
    c = -d["M_a"] * pn.L * alpha_dot * m.cos(alpha)
    if m is ca:
        return ca.vertcat(ca.horzcat(0, c), ca.horzcat(0, 0))
    return np.array([[0.0, c], [0.0, 0.0]])


def gravity_vector(alpha: Any, p: Any) -> Any:
    """Gravity vector g(q) of eq. ``roboticsystem1``, shape (2,) [N, N m]."""
    d = derived(p)
    pn = as_named(p)
    m = _lib(alpha)
    gv = d["M_a"] * pn.L * pn.g * m.cos(alpha)
    if m is ca:
        return ca.vertcat(0, gv)
    return np.array([0.0, gv])


def accelerations(state: Any, force_x: Any, torque_alpha: Any, u2: Any, p: Any) -> tuple[Any, Any, Any]:
    """Accelerations of the free (not ground-resting) system.

    Solves ``M(q) q_dd = tau - C q_dot - g(q) - friction`` in closed form and
    ``I_a beta_dd = u2 - zeta_beta beta_dot``.

    Parameters
    ----------
    state
        Closed-loop state, shape (7,) (see :data:`STATE`).
    force_x
        Generalized force on x, ``u_ff = u3 + u1 cos(beta)`` [N].
    torque_alpha
        Generalized force on alpha, ``u1 L sin(beta - alpha)`` [N m].
    u2
        UAV torque [N m].
    p
        Model parameters (:class:`ModelParams` or vector).

    Returns
    -------
    x_dd, alpha_dd, beta_dd
        [m/s^2], [rad/s^2], [rad/s^2].
    """
    pn = as_named(p)
    d = derived(p)
    m = _lib(state[IA]) if not isinstance(state, np.ndarray) else np
    alpha, alpha_dot = state[IA], state[IAD]
    s, c = m.sin(alpha), m.cos(alpha)
    ML = d["M_a"] * pn.L
    # right-hand side of M q_dd = r
    r1 = force_x - pn.zeta_x * state[IXD] + ML * alpha_dot**2 * c
    r2 = torque_alpha - pn.zeta_alpha * alpha_dot - ML * pn.g * c + pn.rod_torque
    m11, m12, m22 = d["M_t"], -ML * s, d["I_0"] * pn.L
    det = m11 * m22 - m12 * m12
    x_dd = (m22 * r1 - m12 * r2) / det
    alpha_dd = (m11 * r2 - m12 * r1) / det
    beta_dd = (u2 - pn.zeta_beta * state[IBD]) / pn.I_a
    return x_dd, alpha_dd, beta_dd


def input_map(state: Any, u1: Any, u3: Any, p: Any) -> tuple[Any, Any]:
    """Generalized forces of the plant's inputs, the one place the input map is written.

    Both the continuous closed loop (:func:`coopctl.plants.rod.control_laws.control_signals`)
    and the sampled plant with held inputs (:func:`coopctl.kernel.sampled_functions`)
    go through it, so that they cannot drift apart.

    Parameters
    ----------
    state
        Closed-loop state, shape (7,) (only alpha and beta are read).
    u1
        UAV thrust [N].
    u3
        UGV force [N].
    p
        Model parameters (:class:`ModelParams` or vector): the plant's rod length L.

    Returns
    -------
    force_x, torque_alpha
        ``u3 + u1 cos(beta)`` [N] and ``u1 L sin(beta - alpha)`` [N m].
    """
    pn = as_named(p)
    beta = state[IB]
    m = _lib(beta) if not isinstance(state, np.ndarray) else np
    return u3 + u1 * m.cos(beta), u1 * pn.L * m.sin(beta - state[IA])


def resting_x_acceleration(state: Any, force_x: Any, p: Any) -> Any:
    """x acceleration while the rod rests on the ground (alpha_dd = 0) [m/s^2].

    The ground's normal force at the rod's free end is vertical, so it does no
    work on x; with alpha held, the x equation decouples.
    """
    pn = as_named(p)
    d = derived(p)
    return (force_x - pn.zeta_x * state[IXD]) / d["M_t"]

