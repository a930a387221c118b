"""The affine form of a linear plant: its closed loop and margins as matrices, read off the CasADi model.

A governor that needs a linear plant (the O-infinity reference governor, :mod:`governors.oinf`) asks
for ``s_dot = A s + B v + c`` and ``g = G s + H v + g0`` (the margins, >= 0 admissible).  Nothing is
typed a second time: the matrices are the Jacobians of the plant's own :meth:`Plant.closed_loop` and
:meth:`Plant.margins`, and a plant is linear exactly when those Jacobians do not depend on the state
or the reference, which CasADi decides symbolically (:func:`nonaffine_parts`).  The discretization
with the reference held over a step is the exact zero-order hold (:meth:`AffineLoop.discretize`).
"""

from __future__ import annotations

import dataclasses
import functools

import casadi as ca
import numpy as np
from scipy.linalg import expm

from .kernel import _plant_functions
from .plants import DISABLED_MARGIN
from .spec import ConfigError

__all__ = ["AffineLoop", "affine_loop", "nonaffine_parts"]


@dataclasses.dataclass(frozen=True)
class AffineLoop:
    """A linear plant's closed loop and enabled margins at fixed parameter vectors.

    Attributes
    ----------
    A, B, c
        ``s_dot = A s + B v + c``: shapes (n, n) [1/s], (n, m) and (n,) (units of the states per second).
    G, H, g0
        The enabled margins ``g = G s + H v + g0``, shapes (q, n), (q, m), (q,) (the margins' units).
    rows
        The enabled margins' indices in the plant's ``constraint_names``, length q.
    """

    A: np.ndarray
    B: np.ndarray
    c: np.ndarray
    G: np.ndarray
    H: np.ndarray
    g0: np.ndarray
    rows: tuple[int, ...]

    def discretize(self, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The exact zero-order hold over a step ``h`` [s] with the reference held.

        Returns
        -------
        (Ad, Bd, cd)
            ``s[k+1] = Ad s[k] + Bd v + cd``, shapes (n, n), (n, m), (n,): one matrix exponential of
            the loop augmented with the held reference and the constant term.
        """
        n, m = self.B.shape
        aug = np.zeros((n + m + 1, n + m + 1))
        aug[:n, :n], aug[:n, n:n + m], aug[:n, -1] = self.A, self.B, self.c
        phi = expm(aug * h)
        return phi[:n, :n], phi[:n, n:n + m], phi[:n, -1]


@functools.lru_cache(maxsize=16)
def _affine_function(plant: type) -> tuple[ca.Function | None, tuple[str, ...]]:
    """``(pm, pc, pk) -> (A, B, c, G, H, g0)`` of every margin (``None`` for a plant that is not linear), and
    the names of the parts that are not affine."""
    f, gfun = _plant_functions(plant)
    f, gfun = (fun if fun.is_a("SXFunction") else fun.expand() for fun in (f, gfun))
    s, v = ca.SX.sym("s", f.size1_in(0)), ca.SX.sym("v", f.size1_in(1))
    pm, pc, pk = ca.SX.sym("pm", f.size1_in(2)), ca.SX.sym("pc", f.size1_in(3)), ca.SX.sym("pk", gfun.size1_in(4))
    sv = ca.vertcat(s, v)
    rhs, g = f(s, v, pm, pc), gfun(s, v, pm, pc, pk)
    J, K = ca.jacobian(rhs, sv), ca.jacobian(g, sv)
    # affine: a Jacobian free of (s, v), and no piecewise operation of (s, v) (a sign(), floor() or
    # constant-branch if_else has a Jacobian of 0 wherever it is defined, yet jumps)
    jumps_f, jumps_g = _piecewise_rows(rhs, sv, [pm, pc, pk]), _piecewise_rows(g, sv, [pm, pc, pk])
    bad = [f"the rate of state {plant.state_names()[i]!r}" for i in range(J.size1())
           if ca.depends_on(J[i, :], sv) or jumps_f[i]]
    bad += [f"margin {plant.constraint_names[i]!r}" for i in range(K.size1())
            if ca.depends_on(K[i, :], sv) or jumps_g[i]]
    if bad:
        return None, tuple(bad)
    zero = ca.DM.zeros(sv.size1())
    at0 = ca.substitute(ca.vertcat(rhs, g), sv, zero)
    n = s.size1()
    out = [J[:, :n], J[:, n:], at0[:n], K[:, :n], K[:, n:], at0[n:]]
    return ca.Function(f"{plant.name}_affine", [pm, pc, pk], out), tuple(bad)


_PIECEWISE = frozenset(getattr(ca, name) for name in (
    "OP_SIGN", "OP_FLOOR", "OP_CEIL", "OP_FABS", "OP_FMIN", "OP_FMAX", "OP_IF_ELSE_ZERO", "OP_LT", "OP_LE", "OP_EQ",
    "OP_NE", "OP_NOT", "OP_AND", "OP_OR", "OP_FMOD", "OP_REMAINDER", "OP_COPYSIGN"))
"""CasADi's operations that jump or kink: affine pieces joined are not affine."""


def _piecewise_rows(expr: ca.SX, sv: ca.SX, others: list[ca.SX]) -> list[bool]:
    """Per entry of ``expr``: whether a piecewise operation (:data:`_PIECEWISE`) of ``sv`` enters it.

    Read off the expression's instruction list: each work slot carries whether it depends on ``sv`` and
    whether a piecewise operation of ``sv`` entered it (slots are reused, so the flags follow the writes).
    """
    fun = ca.Function("scan", [sv, *others], [ca.densify(expr)])
    dep: dict[int, bool] = {}
    jump: dict[int, bool] = {}
    rows = [False] * expr.numel()
    for k in range(fun.n_instructions()):
        op, ins, outs = fun.instruction_id(k), fun.instruction_input(k), fun.instruction_output(k)
        if op == ca.OP_INPUT:  # (input index, nonzero) -> slot
            dep[outs[0]], jump[outs[0]] = ins[0] == 0, False
        elif op == ca.OP_OUTPUT:  # slot -> (output index, nonzero)
            rows[outs[1]] = jump.get(ins[0], False)
        elif outs:
            d = any(dep.get(i, False) for i in ins)
            jump[outs[0]] = any(jump.get(i, False) for i in ins) or (op in _PIECEWISE and d)
            dep[outs[0]] = d
    return rows


def nonaffine_parts(plant: type) -> tuple[str, ...]:
    """The parts of ``plant`` (a :class:`coopctl.plants.Plant` subclass) that are not affine in the state and
    the reference: phrases such as ``"margin 'u_max'"``; empty for a linear plant.  Decided symbolically
    (a Jacobian row, or the remainder less the Jacobian's part, that depends on ``(s, v)``), so every piecewise
    expression counts: ``fabs``, ``sign``, ``floor``, ``if_else``, ``fmax``."""
    return _affine_function(plant)[1]


def affine_loop(plant: type, pm: np.ndarray, pc: np.ndarray, pk: np.ndarray) -> AffineLoop:
    """The affine form of a linear plant at the parameter vectors ``pm``, ``pc`` and ``pk``.

    Parameters
    ----------
    plant
        The plant's definition (:class:`coopctl.plants.Plant` subclass).
    pm, pc, pk
        Its model, controller and (tightened) constraint vectors.

    Returns
    -------
    AffineLoop
        The closed loop and the enabled margins; a disabled margin (the constant
        :data:`coopctl.plants.DISABLED_MARGIN`, no dependence on ``(s, v)``) is left out.

    Raises
    ------
    ConfigError
        Naming the plant and its first part that is not affine.
    """
    fun, bad = _affine_function(plant)
    if fun is None:
        raise ConfigError(f"plant {plant.name!r} is not linear: {bad[0]} is not affine in the state and the "
                          f"reference ({len(bad)} part{'s' if len(bad) > 1 else ''} in all)")
    A, B, c, G, H, g0 = (np.asarray(x, dtype=float) for x in fun(pm, pc, pk))
    g0 = g0.ravel()
    constant = ~(np.any(G != 0.0, axis=1) | np.any(H != 0.0, axis=1))
    rows = tuple(int(i) for i in np.flatnonzero(~(constant & (g0 >= DISABLED_MARGIN * 0.5))))
    return AffineLoop(A=A, B=B, c=c.ravel(), G=G[list(rows)], H=H[list(rows)], g0=g0[list(rows)], rows=rows)
