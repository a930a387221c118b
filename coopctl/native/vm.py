"""The CasADi-VM backend: the compiled library's entry points, in Python over CasADi's virtual machine.

:class:`VMKernels` has the entry points of :class:`coopctl.native.Library` that :mod:`coopctl.rollout`
calls, with the same arguments (addresses of contiguous arrays, as the ctypes functions take them),
running the same CasADi functions of :mod:`coopctl.kernel` on CasADi's VM.  So the rollout classes
hold one backend object, chosen once (:func:`coopctl.native.kernels`), and never branch on it.

The governors' searches and updates run compiled either way (:func:`coopctl.native.algorithms`: they
need no plant), calling the VM's rollouts back as their checks (``governors.base.CompiledSearches``).
The terminal condition exists in the compiled rollout only: a VM rollout asked for it raises.
"""

from __future__ import annotations

import ctypes

import numpy as np

from ..kernel import (
    N_CONSTRAINTS,
    N_PC,
    N_PK,
    N_PM,
    N_REF,
    N_STATE,
    SUBSTEPS,
    linearization_function,
    margin_function,
    plant_step_function,
    reference_rhs_function,
    rest_batch_function,
    rod_kernel,
    sampled_functions,
    step_function,
)

__all__ = ["VMKernels"]

_N_CMD = 4
"""Values per actuator command in a delay line (u1, u2, u3, the integral rate)."""


def _view(address: int, *shape: int, order: str = "C") -> np.ndarray:
    """The float64 array at ``address`` (a writable view, no copy)."""
    n = int(np.prod(shape))
    flat = np.ctypeslib.as_array((ctypes.c_double * n).from_address(address))
    return flat.reshape(shape, order=order)


class VMKernels:
    """The compiled library's rollout entry points on CasADi's VM (see the module docstring)."""

    compiled = False
    """Not the compiled library: no terminal condition."""

    def __init__(self, kernel=None) -> None:
        """``kernel``: the plant kernel asked for (:class:`coopctl.kernel.PlantKernel`); ``None`` or the rod's
        (the VM backend runs the rod's functions only: another plant's is a ``ValueError``)."""
        if kernel is not None and kernel.integrator != "etd2rk":
            raise ValueError(f"the CasADi-VM backend runs the rod's kernel only, not plant {kernel.plant!r}'s")
        self.kernel = rod_kernel() if kernel is None else kernel
        """The plant kernel whose functions run (the rod's: the VM backend has no other)."""
        self._step = step_function()

    # -- single rollouts ---------------------------------------------------------------------------
    def fn(self, s0: int, v: int, pm: int, pc: int, pk: int, h: float, n_steps: int, S_out: int | None,
           G_out: int | None, gmin: int, s_end: int, flags: int) -> int:
        """``coop_rollout``: bit 0 stops on violation; bits 1 and 4 (the terminal condition) raise."""
        if flags & 2:
            raise ValueError("certify (the terminal condition) needs the compiled library: CasADi's VM has the "
                             "finite-horizon verdict only")
        s = _view(s0, N_STATE).copy()
        vv, pmv, pcv, pkv = _view(v, N_REF), _view(pm, N_PM), _view(pc, N_PC), _view(pk, N_PK)
        S = _view(S_out, n_steps, N_STATE) if S_out else None
        G = _view(G_out, n_steps, N_CONSTRAINTS) if G_out else None
        low = np.full(N_CONSTRAINTS, 1e300)
        done = 0
        for k in range(n_steps):
            done += 1
            s_next, g, switched, g0 = self._step(s, vv, pmv, pcv, pkv, h)
            if k == 0:
                low = np.minimum(low, np.asarray(g0).ravel())
            if float(switched):
                s_next = s
                for _ in range(SUBSTEPS):
                    s_next, g, _, _ = self._step(s_next, vv, pmv, pcv, pkv, h / SUBSTEPS)
            s = np.asarray(s_next).ravel()
            g = np.asarray(g).ravel()
            g = np.where(np.isnan(g), -1e300, g)  # a NaN margin is a violation, as the C driver counts it
            low = np.minimum(low, g)
            if S is not None:
                S[k] = s
            if G is not None:
                G[k] = g
            if flags & 1 and np.any(g < 0):
                break
        _view(gmin, N_CONSTRAINTS)[:] = low
        _view(s_end, N_STATE)[:] = s
        return done

    def sampled(self, s0: int, v: int, pm: int, pc: int, pk: int, h: float, n_sub: int, n_samples: int,
                noise: int | None, samples: int, buffer: int, pos: ctypes._Pointer, S_out: int, G_out: int,
                gmin: int, s_end: int) -> int:
        """``coop_sampled_rollout``: the sampled controller through the delay line, every step recorded."""
        ctrl, _ = sampled_functions()
        pstep = plant_step_function()
        s = _view(s0, N_STATE).copy()
        vv, pmv, pcv, pkv = _view(v, N_REF), _view(pm, N_PM), _view(pc, N_PC), _view(pk, N_PK)
        buf = _view(buffer, (samples + 1) * _N_CMD)
        W = _view(noise, n_samples, N_STATE) if noise else None
        S = _view(S_out, n_samples * n_sub, N_STATE)
        G = _view(G_out, n_samples * n_sub, N_CONSTRAINTS)
        p = pos.contents.value
        step = 0
        for k in range(n_samples):
            y = s if W is None else s + W[k]
            buf[_N_CMD * p: _N_CMD * p + _N_CMD] = np.asarray(ctrl(y, vv, pmv, pcv)).ravel()
            p = (p + 1) % (samples + 1)
            w = buf[_N_CMD * p: _N_CMD * p + _N_CMD].copy()
            for _ in range(n_sub):
                s_next, g = pstep(s, w, vv, pmv, pcv, pkv, h)
                s = np.asarray(s_next).ravel()
                S[step], G[step] = s, np.asarray(g).ravel()
                step += 1
        pos.contents.value = p
        _view(gmin, N_CONSTRAINTS)[:] = G[:step].min(axis=0)
        _view(s_end, N_STATE)[:] = s
        return step

    # -- ensembles -----------------------------------------------------------------------------------
    def ensemble_mt(self, S0: int, v: int, PM: int, pc: int, PK: int, order: int, n: int, h: float, n_steps: int,
                    gmin: int, steps: int, s_end: int, flags: int, threads: int) -> int:
        """``coop_ensemble_mt``: the scenarios in ``order``, one at a time; the first violator, or -1."""
        del threads  # one at a time
        idx = np.ctypeslib.as_array((ctypes.c_int * n).from_address(order))
        counts = np.ctypeslib.as_array((ctypes.c_int * n).from_address(steps))
        low = _view(gmin, n, N_CONSTRAINTS)
        stride = ctypes.sizeof(ctypes.c_double)
        for j in idx:
            j = int(j)
            counts[j] = self.fn(S0 + j * N_STATE * stride, v, PM + j * N_PM * stride, pc, PK + j * N_PK * stride,
                                h, n_steps, None, None, gmin + j * N_CONSTRAINTS * stride,
                                s_end + j * N_STATE * stride, flags)
            if flags & 1 and not np.all(low[j] >= 0.0):
                return j
        return -1

    def ensemble_sampled(self, *args: object) -> int:
        """``coop_ensemble_sampled``: not on the VM."""
        raise RuntimeError("sampled prediction needs the compiled backend (a C compiler)")

    # -- batches and linearization -----------------------------------------------------------------------
    def margins(self, n: int, S: int, v: int, pm: int, pc: int, pk: int, G: int) -> None:
        """``coop_margins_batch``: the margins at n states with one reference held."""
        out = margin_function().map(n)(_view(S, n, N_STATE).T, _view(v, N_REF), _view(pm, N_PM), _view(pc, N_PC),
                                       _view(pk, N_PK))
        _view(G, n, N_CONSTRAINTS)[:] = np.asarray(out).T

    def rhs(self, s: int, v: int, pm: int, pc: int, f: int, J: int) -> int:
        """``coop_reference_rhs``: the closed loop and its Jacobian (column-major) at s."""
        fv, Jv = reference_rhs_function()(_view(s, N_STATE), _view(v, N_REF), _view(pm, N_PM), _view(pc, N_PC))
        _view(f, N_STATE)[:] = np.asarray(fv).ravel()
        _view(J, N_STATE, N_STATE, order="F")[:] = np.asarray(Jv)
        return 0

    def rest(self, n: int, a: int, z: int, V: int, PM: int, pc: int, PK: int, acc: int, dacc: int, dz: int,
             ratio: int, G: int) -> None:
        """``coop_rest_batch``: the rest-point residuals at n points."""
        out = rest_batch_function().map(n)(_view(a, n), _view(z, n), _view(V, n, N_REF).T, _view(PM, n, N_PM).T,
                                           _view(pc, N_PC), _view(PK, n, N_PK).T)
        o_acc, o_dacc, o_dz, o_ratio, o_g = (np.asarray(o) for o in out)
        for address, value in ((acc, o_acc), (dacc, o_dacc), (dz, o_dz), (ratio, o_ratio)):
            _view(address, n)[:] = value.ravel()
        _view(G, n, N_CONSTRAINTS)[:] = o_g.T

    def linearize(self, s: int, v: int, pm: int, pc: int, pk: int, *outs: int) -> int:
        """``coop_linearize``: (A, B, f, g, Gs, Gv) at (s, v), column-major."""
        shapes = ((N_STATE, N_STATE), (N_STATE, N_REF), (N_STATE,), (N_CONSTRAINTS,), (N_CONSTRAINTS, N_STATE),
                  (N_CONSTRAINTS, N_REF))
        values = linearization_function()(_view(s, N_STATE), _view(v, N_REF), _view(pm, N_PM), _view(pc, N_PC),
                                          _view(pk, N_PK))
        for address, shape, value in zip(outs, shapes, values, strict=True):
            _view(address, *shape, order="F")[:] = np.asarray(value).reshape(shape) if len(shape) > 1 else \
                np.asarray(value).ravel()
        return 0
