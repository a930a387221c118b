"""Stiff-aware fixed-step integration of the closed loop, compiled once.

The inner attitude loop is stiff: ``beta_dot`` relaxes at about 2860 1/s
while every other mode is slower than about 10 1/s.  The scheme is a
second-order exponential Runge-Kutta method (ETD2RK of Cox and Matthews) with
the linear part ``-lambda beta_dot`` of the beta equation treated exactly
(lambda by saturation regime, frozen over the step, see
:func:`coopctl.closed_loop.attitude_relaxation_rate`) and Heun's method on the
other states.  It is L-stable in the stiff mode, so steps of a few ms are
accurate where explicit schemes need less than 1 ms.  Ground contact is a
projection after each stage (no bounce).

The step is a CasADi expression of the single closed-loop model.  It is
generated to C together with a small driver loop (``coop_rollout``) that runs
a whole rollout in one call, keeps the running minimum of the constraint
margins and can stop at the first violation.  The shared library is compiled
once per machine and cached (``$COOPCTL_CACHE``, default
``~/.cache/coopctl``); parameters are inputs, so new parameter values never
recompile.  Without a C compiler the same step runs on CasADi's virtual
machine (slower, same numbers up to rounding).
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import math
import os
import shutil
import subprocess
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from .closed_loop import N_PC, N_PM, N_REF, N_STATE, sampled_functions, symbols
from .constraints import N_CONSTRAINTS, N_PK, margins_expr
from .model import IA, IAD, IB, IBD

__all__ = ["step_function", "Rollout", "RolloutResult", "EnsembleRollout", "EnsembleResult", "SampledEnsemble",
           "Linearizer",
           "DelayLine", "compiled_backend"]


SUBSTEPS = 16
"""Substeps of a step in which the torque saturation regime changes."""


def _project(s: ca.SX) -> ca.SX:
    """Ground contact: clamp alpha to [0, pi]; an impact kills the inward velocity."""
    alpha, alpha_dot = s[IA], s[IAD]
    over = alpha > math.pi
    under = alpha < 0.0
    new_alpha = ca.if_else(over, math.pi, ca.if_else(under, 0.0, alpha))
    new_rate = ca.if_else(over, ca.fmin(alpha_dot, 0.0), ca.if_else(under, ca.fmax(alpha_dot, 0.0), alpha_dot))
    out = ca.SX(s)
    out[IA] = new_alpha
    out[IAD] = new_rate
    return out


def _phi(x: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
    """phi_1, phi_2, phi_3 of exponential integrators at -x (x = lambda h >= 0)."""
    small = x < 1e-2
    xs = ca.if_else(small, 1.0, x)
    E = ca.exp(-x)
    phi1 = ca.if_else(small, 1 - x / 2 + x**2 / 6 - x**3 / 24, (1 - E) / xs)
    phi2 = ca.if_else(small, 0.5 - x / 6 + x**2 / 24 - x**3 / 120, (1 - phi1) / xs)
    phi3 = ca.if_else(small, 1 / 6 - x / 24 + x**2 / 120 - x**3 / 720, (0.5 - phi2) / xs)
    return phi1, phi2, phi3


@functools.lru_cache(maxsize=1)
def step_function() -> ca.Function:
    """One ETD2RK step: ``(s, v, pm, pc, pk, h) -> (s_next[7], margins[8], switched, margins_start[8])``.

    ``switched`` is 1 when the torque saturation regime at the end of the step
    differs from the one the step assumed, or when the rod reached the ground
    in the step; the driver then redoes that step in :data:`SUBSTEPS`
    substeps, so the event is located to h / SUBSTEPS.
    """
    y = symbols()
    h = ca.SX.sym("h")
    pk = ca.SX.sym("pk", N_PK)
    # the torque saturation regime is decided once per step, at its start, so
    # that both stages share one linear part (a regime change between stages
    # would put the stiff term on the explicit side)
    regime = ca.Function("regime", [y.s, y.v, y.pm, y.pc], [y.u2_regime])
    f = ca.Function("f", [y.s, y.v, y.pm, y.pc, y.mode], [y.rhs_modal, y.fast_rate_modal])

    s0 = ca.SX.sym("s0", N_STATE)
    mode = regime(s0, y.v, y.pm, y.pc)
    f0, lam = f(s0, y.v, y.pm, y.pc, mode)
    phi1, phi2, phi3 = _phi(lam * h)
    n0 = f0[IBD] + lam * s0[IBD]

    # predictor: exact for N frozen at n0, Euler on the slow states
    a = s0 + h * f0
    a[IBD] = (1 - lam * h * phi1) * s0[IBD] + h * phi1 * n0
    a[IB] = s0[IB] + h * phi1 * s0[IBD] + h**2 * phi2 * n0
    a_alpha = a[IA]
    a = _project(a)
    f1, _ = f(a, y.v, y.pm, y.pc, mode)
    n1 = f1[IBD] + lam * a[IBD]
    # corrector: Heun on the slow states; for (beta, beta_dot) the exact
    # solution with N linear in time over the step (ETD2RK), which keeps
    # beta second order when beta_dot sits on its slow manifold
    s1 = s0 + 0.5 * h * (f0 + f1)
    s1[IBD] = a[IBD] + h * phi2 * (n1 - n0)
    s1[IB] = a[IB] + h**2 * phi3 * (n1 - n0)
    s1 = _project(s1)

    margins = margins_expr(y.s, y.signals, y.pm, pk)
    gfun = ca.Function("g", [y.s, y.v, y.pm, y.pc, pk], [margins])
    g = gfun(s1, y.v, y.pm, y.pc, pk)
    # margins at the start: a new reference can make signals such as f_t jump
    g0 = gfun(s0, y.v, y.pm, y.pc, pk)
    # redo in substeps where the torque regime changes or the rod hits the
    # ground inside the step, so both events are located to h / SUBSTEPS
    reach = ca.fmax(a_alpha, s1[IA])
    dip = ca.fmin(a_alpha, s1[IA])
    hit = ca.logic_or(ca.logic_and(s0[IA] < math.pi, reach >= math.pi),
                      ca.logic_and(s0[IA] > 0.0, dip <= 0.0))
    switched = ca.logic_or(regime(s1, y.v, y.pm, y.pc) != mode, hit)
    s1, g, switched, g0 = ca.cse([s1, g, switched, g0])
    return ca.Function("coop_step", [s0, y.v, y.pm, y.pc, pk, h], [s1, g, switched, g0],
                       ["s", "v", "pm", "pc", "pk", "h"], ["s_next", "margins", "switched", "margins_start"])


@functools.lru_cache(maxsize=1)
def plant_step_function() -> ca.Function:
    """One Heun step of the plant with held inputs: ``(s, w, v, pm, pc, pk, h) -> (s_next, margins)``.

    For the sampled-data controller: the plant alone is not stiff (its
    fastest rate is zeta_beta / I_a, about 49 1/s), so an explicit step of
    at most the simulation step is accurate.  Margins are those of the
    constraint set at the new state (f_t and the requests as the controller
    would compute them from the true state).
    """
    _, plant = sampled_functions()
    y = symbols()
    pk = ca.SX.sym("pk", N_PK)
    h = ca.SX.sym("h")
    w = ca.SX.sym("w", 4)
    s0 = ca.SX.sym("s0", N_STATE)
    f0 = plant(s0, w, y.pm)
    a = _project(s0 + h * f0)
    s1 = _project(s0 + 0.5 * h * (f0 + plant(a, w, y.pm)))
    g = ca.Function("g", [y.s, y.v, y.pm, y.pc, pk], [margins_expr(y.s, y.signals, y.pm, pk)])(
        s1, y.v, y.pm, y.pc, pk)
    s1, g = ca.cse([s1, g])
    return ca.Function("coop_plant_step", [s0, w, y.v, y.pm, y.pc, pk, h], [s1, g])


@functools.lru_cache(maxsize=1)
def linearization_function() -> ca.Function:
    """``(s, v, pm, pc, pk) -> (A[7x7], B[7x2], f[7], g[8], Gs[8x7], Gv[8x2])``, all dense.

    The free closed loop (no ground contact; the feedforward law on its
    regular branch) and the constraint margins with their Jacobians: what a
    linearizing governor needs at every period, compiled with the rollout.
    """
    y = symbols()
    pk = ca.SX.sym("pk", N_PK)
    g = margins_expr(y.s, y.signals, y.pm, pk)
    outs = [ca.jacobian(y.rhs_free, y.s), ca.jacobian(y.rhs_free, y.v), y.rhs_free,
            g, ca.jacobian(g, y.s), ca.jacobian(g, y.v)]
    outs = ca.cse([ca.densify(o) for o in outs])
    return ca.Function("coop_lin", [y.s, y.v, y.pm, y.pc, pk], outs)


_DRIVER = r"""
#include <stdlib.h>
#include <string.h>
#include <pthread.h>

static __thread casadi_real coop_w[COOP_SZ_W];
static __thread casadi_int coop_iw[COOP_SZ_IW + 1];

/* one step of length h; redone in COOP_SUB substeps when the torque
   saturation regime changes inside it */
static void coop_advance(const double* s, const double* v, const double* pm, const double* pc,
                         const double* pk, double h, double* sn, double* g, double* g0) {
  const casadi_real* arg[COOP_SZ_ARG];
  casadi_real* res[COOP_SZ_RES];
  double sw, hs = h / COOP_SUB, tmp[COOP_NS];
  int j;
  arg[0] = s; arg[1] = v; arg[2] = pm; arg[3] = pc; arg[4] = pk; arg[5] = &h;
  res[0] = sn; res[1] = g; res[2] = &sw; res[3] = g0;
  coop_step(arg, res, coop_iw, coop_w, 0);
  if (sw == 0.0) return;
  memcpy(tmp, s, sizeof(tmp));
  arg[0] = tmp; arg[5] = &hs; res[3] = 0;
  for (j = 0; j < COOP_SUB; ++j) {
    coop_step(arg, res, coop_iw, coop_w, 0);
    memcpy(tmp, sn, sizeof(tmp));
  }
}

/* Runs n_steps steps from s0 with the reference v held.  Writes the states
   and margins of every step when S_out / G_out are not NULL, the running
   minimum of the margins (the start included) into gmin, the last state
   into s_end.  With
   stop_on_violation, stops after the first step with a negative margin.
   Returns the number of steps taken. */
int coop_rollout(const double* s0, const double* v, const double* pm, const double* pc,
                 const double* pk, double h, int n_steps, double* S_out, double* G_out,
                 double* gmin, double* s_end, int stop_on_violation) {
  double s[COOP_NS], sn[COOP_NS], g[COOP_NG], g0[COOP_NG];
  int k, i, violated;
  memcpy(s, s0, sizeof(s));
  for (i = 0; i < COOP_NG; ++i) gmin[i] = 1e300;
  for (k = 0; k < n_steps; ++k) {
    coop_advance(s, v, pm, pc, pk, h, sn, g, k == 0 ? g0 : 0);
    if (k == 0) for (i = 0; i < COOP_NG; ++i) if (g0[i] < gmin[i]) gmin[i] = g0[i];
    memcpy(s, sn, sizeof(s));
    violated = 0;
    for (i = 0; i < COOP_NG; ++i) {
      if (g[i] < gmin[i]) gmin[i] = g[i];
      if (g[i] < 0) violated = 1;
    }
    if (S_out) memcpy(S_out + (size_t)k * COOP_NS, s, sizeof(s));
    if (G_out) memcpy(G_out + (size_t)k * COOP_NG, g, sizeof(g));
    if (violated && stop_on_violation) { ++k; break; }
  }
  memcpy(s_end, s, sizeof(s));
  return k;
}

/* Ensemble: n_scen scenarios, each with its own initial state (row of S0),
   plant and constraint vectors (rows of PM, PK), the controller pc shared,
   rolled out with v held, one after the other in the given order.  With
   stop_on_violation the whole call stops at the first violation in any
   scenario.  Writes each run scenario's running margin minimum (GMIN row),
   steps and last state (S_END row); rows of scenarios not run are left as
   they were.  Returns the index of the violating scenario, or -1. */
int coop_ensemble(const double* S0, const double* v, const double* PM, const double* pc, const double* PK,
                  const int* order, int n_scen, double h, int n_steps, double* GMIN, int* steps,
                  double* S_END, int stop_on_violation) {
  int o, j, i;
  for (o = 0; o < n_scen; ++o) {
    j = order[o];
    steps[j] = coop_rollout(S0 + (size_t)j * COOP_NS, v, PM + (size_t)j * COOP_NPM, pc,
                            PK + (size_t)j * COOP_NPK, h, n_steps, 0, 0, GMIN + (size_t)j * COOP_NG,
                            S_END + (size_t)j * COOP_NS, stop_on_violation);
    if (stop_on_violation)
      for (i = 0; i < COOP_NG; ++i) if (GMIN[(size_t)j * COOP_NG + i] < 0) return j;
  }
  return -1;
}

static __thread casadi_real coop_w2[COOP_SZ_W2];
static __thread casadi_int coop_iw2[COOP_SZ_IW2 + 1];
static __thread casadi_real coop_w3[COOP_SZ_W3];
static __thread casadi_int coop_iw3[COOP_SZ_IW3 + 1];

/* Threads over the scenarios: each worker takes every n_threads-th scenario
   of the order; a shared flag stops every worker at the first violation.
   The verdict does not depend on the threads (admissible iff no scenario
   violates); which violator is reported, and how far the others ran, can. */
typedef struct {
  const double *S0, *v, *PM, *pc, *PK;
  const int* order;
  int n_scen, first, stride, n_steps, stop_on_violation, violator;
  double h;
  double *GMIN, *S_END;
  int* steps;
  int* stop;
} coop_job;

static void* coop_ensemble_worker(void* arg) {
  coop_job* job = (coop_job*)arg;
  int o, j, i;
  for (o = job->first; o < job->n_scen; o += job->stride) {
    if (job->stop_on_violation && __atomic_load_n(job->stop, __ATOMIC_RELAXED)) break;
    j = job->order[o];
    job->steps[j] = coop_rollout(job->S0 + (size_t)j * COOP_NS, job->v, job->PM + (size_t)j * COOP_NPM, job->pc,
                                 job->PK + (size_t)j * COOP_NPK, job->h, job->n_steps, 0, 0,
                                 job->GMIN + (size_t)j * COOP_NG, job->S_END + (size_t)j * COOP_NS,
                                 job->stop_on_violation);
    if (job->stop_on_violation)
      for (i = 0; i < COOP_NG; ++i)
        if (job->GMIN[(size_t)j * COOP_NG + i] < 0) {
          job->violator = j;
          __atomic_store_n(job->stop, 1, __ATOMIC_RELAXED);
          return 0;
        }
  }
  return 0;
}

/* coop_ensemble on n_threads threads (at most 8); returns a violating scenario or -1. */
int coop_ensemble_mt(const double* S0, const double* v, const double* PM, const double* pc, const double* PK,
                     const int* order, int n_scen, double h, int n_steps, double* GMIN, int* steps,
                     double* S_END, int stop_on_violation, int n_threads) {
  pthread_t th[8];
  coop_job jobs[8];
  int t, stop = 0, best = -1, best_pos = n_scen, o, started[8];
  if (n_threads > 8) n_threads = 8;
  if (n_threads < 2 || n_scen < 2)
    return coop_ensemble(S0, v, PM, pc, PK, order, n_scen, h, n_steps, GMIN, steps, S_END, stop_on_violation);
  for (t = 0; t < n_threads; ++t) {
    jobs[t].S0 = S0; jobs[t].v = v; jobs[t].PM = PM; jobs[t].pc = pc; jobs[t].PK = PK; jobs[t].order = order;
    jobs[t].n_scen = n_scen; jobs[t].first = t; jobs[t].stride = n_threads; jobs[t].n_steps = n_steps;
    jobs[t].stop_on_violation = stop_on_violation; jobs[t].violator = -1; jobs[t].h = h;
    jobs[t].GMIN = GMIN; jobs[t].S_END = S_END; jobs[t].steps = steps; jobs[t].stop = &stop;
  }
  for (t = 1; t < n_threads; ++t) started[t] = pthread_create(&th[t], 0, coop_ensemble_worker, &jobs[t]) == 0;
  coop_ensemble_worker(&jobs[0]);
  for (t = 1; t < n_threads; ++t) {
    if (started[t]) pthread_join(th[t], 0);
    else coop_ensemble_worker(&jobs[t]);  /* no thread to be had: run its share here */
  }
  /* report the violator earliest in the order (the one move-to-front promotes) */
  for (t = 0; t < n_threads; ++t) {
    if (jobs[t].violator < 0) continue;
    for (o = 0; o < n_scen; ++o) if (order[o] == jobs[t].violator) break;
    if (o < best_pos) { best_pos = o; best = jobs[t].violator; }
  }
  return best;
}

#define COOP_MAX_DELAY 256

/* Sampled, delayed ensemble prediction: for each scenario (in the given
   order), n_samples controller samples of n_sub plant steps of length h from
   S0 row j, starting from a copy of the actuator FIFO (wbuf0, 4 * (delay + 1)
   values, head at wpos0; delay <= COOP_MAX_DELAY), then n_cont continuous
   closed-loop steps of length h_cont (coop_rollout) from where it ended.
   Running margin minima into GMIN rows, steps (plant steps + continuous
   steps) and last states; with stop_on_violation the call stops at the first
   violation in any scenario.  Returns the violating scenario or -1. */
int coop_ensemble_sampled(const double* S0, const double* v, const double* PM, const double* pc,
                          const double* PK, const int* order, int n_scen, double h, int n_sub, int n_samples,
                          const double* wbuf0, int wpos0, int delay, double h_cont, int n_cont,
                          double* GMIN, int* steps, double* S_END, int stop_on_violation) {
  double s[COOP_NS], sn[COOP_NS], g[COOP_NG], w[4], buf[4 * (COOP_MAX_DELAY + 1)], gc[COOP_NG];
  const casadi_real* arg[COOP_SZ_ARG_MAX];
  casadi_real* res[COOP_SZ_RES_MAX];
  int o, j, k, q, i, pos, slot, taken, violated;
  const double *pm, *pk;
  double* gmin;
  if (delay > COOP_MAX_DELAY) return -2;
  for (o = 0; o < n_scen; ++o) {
    j = order[o];
    pm = PM + (size_t)j * COOP_NPM;
    pk = PK + (size_t)j * COOP_NPK;
    gmin = GMIN + (size_t)j * COOP_NG;
    memcpy(s, S0 + (size_t)j * COOP_NS, sizeof(s));
    memcpy(buf, wbuf0, sizeof(double) * 4 * (size_t)(delay + 1));
    pos = wpos0;
    for (i = 0; i < COOP_NG; ++i) gmin[i] = 1e300;
    taken = 0;
    violated = 0;
    for (k = 0; k < n_samples && !violated; ++k) {
      arg[0] = s; arg[1] = v; arg[2] = pm; arg[3] = pc; res[0] = w;
      coop_ctrl(arg, res, coop_iw2, coop_w2, 0);
      slot = pos;
      memcpy(buf + 4 * slot, w, sizeof(w));
      pos = (slot + 1) % (delay + 1);
      memcpy(w, buf + 4 * pos, sizeof(w));
      for (q = 0; q < n_sub; ++q) {
        arg[0] = s; arg[1] = w; arg[2] = v; arg[3] = pm; arg[4] = pc; arg[5] = pk; arg[6] = &h;
        res[0] = sn; res[1] = g;
        coop_plant_step(arg, res, coop_iw3, coop_w3, 0);
        memcpy(s, sn, sizeof(s));
        ++taken;
        for (i = 0; i < COOP_NG; ++i) {
          if (g[i] < gmin[i]) gmin[i] = g[i];
          if (g[i] < 0) violated = 1;
        }
        if (violated && stop_on_violation) break;
      }
      if (!stop_on_violation) violated = 0;
    }
    if (!(violated && stop_on_violation) && n_cont > 0) {
      taken += coop_rollout(s, v, pm, pc, pk, h_cont, n_cont, 0, 0, gc, sn, stop_on_violation);
      memcpy(s, sn, sizeof(s));
      for (i = 0; i < COOP_NG; ++i) if (gc[i] < gmin[i]) gmin[i] = gc[i];
    }
    steps[j] = taken;
    memcpy(S_END + (size_t)j * COOP_NS, s, sizeof(s));
    if (stop_on_violation)
      for (i = 0; i < COOP_NG; ++i) if (gmin[i] < 0) return j;
  }
  return -1;
}

static __thread casadi_real coop_w5[COOP_SZ_W5];
static __thread casadi_int coop_iw5[COOP_SZ_IW5 + 1];

/* The rest-point residual and margins (coop_rest) at n points: alpha[i], z[i],
   V[2i..], PM row i, PK row i, the controller pc shared; outputs by point. */
void coop_rest_batch(int n, const double* alpha, const double* z, const double* V, const double* PM,
                     const double* pc, const double* PK, double* acc, double* dacc, double* dz,
                     double* ratio, double* G) {
  const casadi_real* arg[COOP_SZ_ARG_MAX];
  casadi_real* res[COOP_SZ_RES_MAX];
  int i;
  for (i = 0; i < n; ++i) {
    arg[0] = alpha + i; arg[1] = z + i; arg[2] = V + 2 * (size_t)i; arg[3] = PM + (size_t)i * COOP_NPM;
    arg[4] = pc; arg[5] = PK + (size_t)i * COOP_NPK;
    res[0] = acc + i; res[1] = dacc + i; res[2] = dz + i; res[3] = ratio + i; res[4] = G + (size_t)i * COOP_NG;
    coop_rest(arg, res, coop_iw5, coop_w5, 0);
  }
}

static __thread casadi_real coop_w6[COOP_SZ_W6];
static __thread casadi_int coop_iw6[COOP_SZ_IW6 + 1];

/* The constraint margins at n states (rows of S) with one reference and parameter set. */
void coop_margins_batch(int n, const double* S, const double* v, const double* pm, const double* pc,
                        const double* pk, double* G) {
  const casadi_real* arg[COOP_SZ_ARG_MAX];
  casadi_real* res[COOP_SZ_RES_MAX];
  int i;
  arg[1] = v; arg[2] = pm; arg[3] = pc; arg[4] = pk;
  for (i = 0; i < n; ++i) {
    arg[0] = S + (size_t)i * COOP_NS;
    res[0] = G + (size_t)i * COOP_NG;
    coop_margins(arg, res, coop_iw6, coop_w6, 0);
  }
}

static __thread casadi_real coop_w4[COOP_SZ_W4];
static __thread casadi_int coop_iw4[COOP_SZ_IW4 + 1];

/* the dense linearization of coop_lin into caller arrays (column-major) */
int coop_linearize(const double* s, const double* v, const double* pm, const double* pc, const double* pk,
                   double* A, double* B, double* f, double* g, double* Gs, double* Gv) {
  const casadi_real* arg[COOP_SZ_ARG_MAX];
  casadi_real* res[COOP_SZ_RES_MAX];
  arg[0] = s; arg[1] = v; arg[2] = pm; arg[3] = pc; arg[4] = pk;
  res[0] = A; res[1] = B; res[2] = f; res[3] = g; res[4] = Gs; res[5] = Gv;
  return coop_lin(arg, res, coop_iw4, coop_w4, 0);
}


/* Sampled-data controller: n_samples samples; at each, the controller reads
   s + noise[k] (noise may be NULL), its command enters a FIFO of length
   delay + 1 (wbuf, 4 * (delay + 1) values, carried across calls; head at
   *wpos), the oldest command is held over n_sub plant steps of length h. */
int coop_sampled_rollout(const double* s0, const double* v, const double* pm, const double* pc,
                         const double* pk, double h, int n_sub, int n_samples, const double* noise,
                         int delay, double* wbuf, int* wpos, double* S_out, double* G_out,
                         double* gmin, double* s_end) {
  double s[COOP_NS], sn[COOP_NS], y[COOP_NS], g[COOP_NG], w[4];
  const casadi_real* arg[COOP_SZ_ARG_MAX];
  casadi_real* res[COOP_SZ_RES_MAX];
  int k, j, i, step = 0, slot;
  memcpy(s, s0, sizeof(s));
  for (i = 0; i < COOP_NG; ++i) gmin[i] = 1e300;
  for (k = 0; k < n_samples; ++k) {
    for (i = 0; i < COOP_NS; ++i) y[i] = s[i] + (noise ? noise[(size_t)k * COOP_NS + i] : 0.0);
    arg[0] = y; arg[1] = v; arg[2] = pm; arg[3] = pc; res[0] = w;
    coop_ctrl(arg, res, coop_iw2, coop_w2, 0);
    slot = *wpos;
    memcpy(wbuf + 4 * slot, w, sizeof(w));           /* newest command */
    *wpos = (slot + 1) % (delay + 1);
    memcpy(w, wbuf + 4 * (*wpos), sizeof(w));        /* oldest one is applied */
    for (j = 0; j < n_sub; ++j) {
      arg[0] = s; arg[1] = w; arg[2] = v; arg[3] = pm; arg[4] = pc; arg[5] = pk; arg[6] = &h;
      res[0] = sn; res[1] = g;
      coop_plant_step(arg, res, coop_iw3, coop_w3, 0);
      memcpy(s, sn, sizeof(s));
      for (i = 0; i < COOP_NG; ++i) if (g[i] < gmin[i]) gmin[i] = g[i];
      if (S_out) memcpy(S_out + (size_t)step * COOP_NS, s, sizeof(s));
      if (G_out) memcpy(G_out + (size_t)step * COOP_NG, g, sizeof(g));
      ++step;
    }
  }
  memcpy(s_end, s, sizeof(s));
  return step;
}
"""


_CFLAGS = ("-O2", "-fPIC", "-shared", "-pthread")


def _cache_dir() -> Path:
    root = os.environ.get("COOPCTL_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "coopctl")
    path = Path(root)
    path.mkdir(parents=True, exist_ok=True)
    return path


def _generate_source() -> str:
    from .equilibria import rest_batch_function

    fun = step_function()
    ctrl, _ = sampled_functions()
    pstep = plant_step_function()
    lin = linearization_function()
    rest = rest_batch_function()
    marg = _margins_function()
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator("coop_step.c", {"with_header": False, "casadi_real": "double"})
        cg.add(fun)
        cg.add(ctrl)
        cg.add(pstep)
        cg.add(lin)
        cg.add(rest)
        cg.add(marg)
        cwd = os.getcwd()
        os.chdir(tmp)
        try:
            cg.generate()
        finally:
            os.chdir(cwd)
        source = Path(tmp, "coop_step.c").read_text()
    sz_arg, sz_res, sz_iw, sz_w = fun.sz_arg(), fun.sz_res(), fun.sz_iw(), fun.sz_w()
    funs = (ctrl, pstep, lin, rest, marg)
    defines = (f"#define COOP_NS {N_STATE}\n#define COOP_NG {N_CONSTRAINTS}\n"
               f"#define COOP_NPM {N_PM}\n#define COOP_NPK {N_PK}\n"
               f"#define COOP_SZ_ARG {sz_arg}\n#define COOP_SZ_RES {sz_res}\n"
               f"#define COOP_SZ_IW {sz_iw}\n#define COOP_SZ_W {max(sz_w, 1)}\n"
               f"#define COOP_SUB {SUBSTEPS}\n"
               f"#define COOP_SZ_W2 {max(ctrl.sz_w(), 1)}\n#define COOP_SZ_IW2 {ctrl.sz_iw()}\n"
               f"#define COOP_SZ_W3 {max(pstep.sz_w(), 1)}\n#define COOP_SZ_IW3 {pstep.sz_iw()}\n"
               f"#define COOP_SZ_W4 {max(lin.sz_w(), 1)}\n#define COOP_SZ_IW4 {lin.sz_iw()}\n"
               f"#define COOP_SZ_W5 {max(rest.sz_w(), 1)}\n#define COOP_SZ_IW5 {rest.sz_iw()}\n"
               f"#define COOP_SZ_W6 {max(marg.sz_w(), 1)}\n#define COOP_SZ_IW6 {marg.sz_iw()}\n"
               f"#define COOP_SZ_ARG_MAX {max(*(f.sz_arg() for f in funs), 8)}\n"
               f"#define COOP_SZ_RES_MAX {max(*(f.sz_res() for f in funs), 8)}\n")
    return source + "\n" + defines + _DRIVER


def _compile(source: str) -> Path | None:
    digest = hashlib.sha256((source + ca.__version__ + " ".join(_CFLAGS)).encode()).hexdigest()[:16]
    target = _cache_dir() / f"coop_step_{digest}.so"
    if target.exists():
        return target
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if cc is None:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp, "coop_step.c")
        src.write_text(source)
        out = Path(tmp, target.name)
        cmd = [cc, *_CFLAGS, "-o", str(out), str(src), "-lm"]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            warnings.warn(f"compiling the rollout failed, using CasADi's VM: {proc.stderr[:500]}",
                          RuntimeWarning, stacklevel=3)
            return None
        # atomic publish, so that parallel processes never load a half-written file
        tmp_target = target.with_suffix(f".{os.getpid()}.tmp")
        shutil.copyfile(out, tmp_target)
        os.replace(tmp_target, target)
    return target


@dataclass
class _Native:
    lib: ctypes.CDLL
    fn: object
    sampled: object
    linearize: object
    ensemble: object
    rest: object
    ensemble_sampled: object
    margins: object
    ensemble_mt: object


BACKENDS = ("auto", "native", "casadi")
"""Values of ``COOPCTL_BACKEND`` (unset or empty means ``auto``)."""


def check_backend() -> str:
    """The backend ``COOPCTL_BACKEND`` asks for; an unknown value is a :class:`ConfigError`
    (a typo must not silently pick the other backend)."""
    from .spec import ConfigError

    value = os.environ.get("COOPCTL_BACKEND", "").strip().lower() or "auto"
    if value not in BACKENDS:
        raise ConfigError(f"COOPCTL_BACKEND = {os.environ['COOPCTL_BACKEND']!r}: allowed "
                          f"{', '.join(BACKENDS)} (or unset)")
    return value


@functools.lru_cache(maxsize=1)
def _native() -> _Native | None:
    if check_backend() == "casadi":
        return None
    path = _compile(_generate_source())
    if path is None:
        return None
    lib = ctypes.CDLL(str(path))
    fn = lib.coop_rollout
    dp = ctypes.POINTER(ctypes.c_double)
    fn.argtypes = [dp, dp, dp, dp, dp, ctypes.c_double, ctypes.c_int, dp, dp, dp, dp, ctypes.c_int]
    fn.restype = ctypes.c_int
    sampled = lib.coop_sampled_rollout
    ip = ctypes.POINTER(ctypes.c_int)
    sampled.argtypes = [dp, dp, dp, dp, dp, ctypes.c_double, ctypes.c_int, ctypes.c_int, dp, ctypes.c_int, dp,
                        ip, dp, dp, dp, dp]
    sampled.restype = ctypes.c_int
    lin = lib.coop_linearize
    lin.argtypes = [dp] * 11
    lin.restype = ctypes.c_int
    ens = lib.coop_ensemble
    ens.argtypes = [dp, dp, dp, dp, dp, ip, ctypes.c_int, ctypes.c_double, ctypes.c_int, dp, ip, dp, ctypes.c_int]
    ens.restype = ctypes.c_int
    ens_mt = lib.coop_ensemble_mt
    ens_mt.argtypes = [*ens.argtypes, ctypes.c_int]
    ens_mt.restype = ctypes.c_int
    ens_s = lib.coop_ensemble_sampled
    ens_s.argtypes = [dp, dp, dp, dp, dp, ip, ctypes.c_int, ctypes.c_double, ctypes.c_int, ctypes.c_int, dp,
                      ctypes.c_int, ctypes.c_int, ctypes.c_double, ctypes.c_int, dp, ip, dp, ctypes.c_int]
    ens_s.restype = ctypes.c_int
    marg = lib.coop_margins_batch
    marg.argtypes = [ctypes.c_int] + [dp] * 6
    marg.restype = None
    rest = lib.coop_rest_batch
    rest.argtypes = [ctypes.c_int] + [dp] * 11
    rest.restype = None
    return _Native(lib=lib, fn=fn, sampled=sampled, linearize=lin, ensemble=ens, rest=rest,
                   ensemble_sampled=ens_s, margins=marg, ensemble_mt=ens_mt)


def compiled_backend() -> str:
    """``"native"`` when the compiled C rollout is in use, else ``"casadi"``."""
    return "native" if _native() is not None else "casadi"


def warm_up() -> float:
    """Build (or load from cache) the compiled rollout; return the seconds it took."""
    import time

    t0 = time.perf_counter()
    _native()
    step_function()
    return time.perf_counter() - t0


@functools.lru_cache(maxsize=1)
def _margins_function() -> ca.Function:
    """The project's margin function under the name the native layer calls (``coop_margins``)."""
    from .constraints import margin_function

    f = margin_function()
    return ca.Function("coop_margins", f.sx_in(), f.call(f.sx_in()))


def margins_batch(S: np.ndarray, v: np.ndarray, pm: np.ndarray, pc: np.ndarray, pk: np.ndarray) -> np.ndarray:
    """Constraint margins at the states ``S`` (n, 7) with the reference ``v`` held, shape (n, 8).

    Compiled (one C call for all states); CasADi's VM without a compiler.
    """
    S = np.ascontiguousarray(S, dtype=float)
    n = S.shape[0]
    native = _native()
    if native is None:
        from .constraints import margin_function

        return np.asarray(margin_function().map(n)(S.T, v, pm, pc, pk)).T
    G = np.empty((n, N_CONSTRAINTS))
    vv, pmv, pcv, pkv = (np.ascontiguousarray(a, dtype=float) for a in (v, pm, pc, pk))
    native.margins(n, _ptr(S), _ptr(vv), _ptr(pmv), _ptr(pcv), _ptr(pkv), _ptr(G))
    return G


def rest_batch(alphas: np.ndarray, Z: np.ndarray, V: np.ndarray, PM: np.ndarray, pc: np.ndarray,
               PK: np.ndarray) -> tuple[np.ndarray, ...]:
    """:func:`coopctl.equilibria.rest_batch_function` at n points, compiled (CasADi's VM without a compiler).

    Parameters
    ----------
    alphas, Z
        Rest inclinations [rad] and integral states, shape (n,).
    V
        Applied references, shape (2, n).
    PM, PK
        Plant and constraint vectors per point, shapes (n, 15) and (n, 13).
    pc
        Controller vector, shape (14,).

    Returns
    -------
    acc, dacc, dz, ratio, G
        alpha_dd [rad/s^2], its derivatives by v_alpha and z, the thrust ratio (each (n,)) and the
        margins, shape (n, 8).
    """
    n = alphas.size
    native = _native()
    if native is None:
        from .equilibria import rest_batch_function

        out = rest_batch_function().map(n)(alphas, Z, V, PM.T, pc, PK.T)
        acc, dacc, dz, ratio, g = (np.asarray(o) for o in out)
        return acc.ravel(), dacc.ravel(), dz.ravel(), ratio.ravel(), g.T
    a = np.ascontiguousarray(alphas, dtype=float)
    z = np.ascontiguousarray(Z, dtype=float)
    v = np.ascontiguousarray(np.asarray(V, dtype=float).T)
    pm = np.ascontiguousarray(PM, dtype=float)
    pk = np.ascontiguousarray(PK, dtype=float)
    pcv = np.ascontiguousarray(pc, dtype=float)
    acc, dacc, dz, ratio = (np.empty(n) for _ in range(4))
    G = np.empty((n, N_CONSTRAINTS))
    native.rest(n, _ptr(a), _ptr(z), _ptr(v), _ptr(pm), _ptr(pcv), _ptr(pk), _ptr(acc), _ptr(dacc), _ptr(dz),
                _ptr(ratio), _ptr(G))
    return acc, dacc, dz, ratio, G


@dataclass
class RolloutResult:
    """Result of one rollout.

    Attributes
    ----------
    steps
        Steps taken (fewer than asked when stopped at a violation).
    s_end
        Last state, shape (7,).
    min_margins
        Running minimum of each margin over the start and every step, shape (8,).
    states, margins
        Per-step states (steps, 7) and margins (steps, 8) when recorded.
    """

    steps: int
    s_end: np.ndarray
    min_margins: np.ndarray
    states: np.ndarray | None = None
    margins: np.ndarray | None = None

    @property
    def admissible(self) -> bool:
        """True when no margin went negative."""
        return bool(np.all(self.min_margins >= 0.0))


class DelayLine:
    """FIFO of actuator commands for a delay of ``samples`` controller samples.

    Parameters
    ----------
    samples
        The delay in samples (0: the command is applied at once).
    initial
        The command assumed before the start, shape (4,) (u1, u2, u3, integral rate).
    """

    def __init__(self, samples: int, initial: np.ndarray) -> None:
        self.samples = int(samples)
        self.buffer = np.ascontiguousarray(np.tile(np.asarray(initial, float), self.samples + 1))
        self.pos = 0

    def push(self, w: np.ndarray) -> np.ndarray:
        """Store the newest command; return the one applied now (the oldest)."""
        self.buffer[4 * self.pos: 4 * self.pos + 4] = w
        self.pos = (self.pos + 1) % (self.samples + 1)
        return self.buffer[4 * self.pos: 4 * self.pos + 4].copy()


def _ptr(a: np.ndarray) -> ctypes._Pointer:
    return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))


class Rollout:
    """A compiled closed-loop rollout for fixed parameter vectors.

    Parameters
    ----------
    pm, pc, pk
        Plant (15,), controller (14,) and constraint (13,) parameter vectors.
    h
        Integrator step [s].
    """

    def __init__(self, pm: np.ndarray, pc: np.ndarray, pk: np.ndarray, h: float) -> None:
        self.pm = np.ascontiguousarray(pm, dtype=float)
        self.pc = np.ascontiguousarray(pc, dtype=float)
        self.pk = np.ascontiguousarray(pk, dtype=float)
        if self.pm.shape != (N_PM,) or self.pc.shape != (N_PC,) or self.pk.shape != (N_PK,):
            raise ValueError("parameter vectors have the wrong shapes")
        if not h > 0:
            raise ValueError(f"integrator step h = {h!r} s must be > 0")
        self.h = float(h)
        self._native = _native()
        self._step = step_function()
        self._gmin = np.empty(N_CONSTRAINTS)
        self._s_end = np.empty(N_STATE)

    def run(self, s0: np.ndarray, v: np.ndarray, n_steps: int, record: bool = False,
            stop_on_violation: bool = False) -> RolloutResult:
        """Integrate ``n_steps`` steps from ``s0`` with the applied reference ``v`` held.

        Parameters
        ----------
        s0
            Initial state, shape (7,).
        v
            Applied reference (x_a [m], alpha_a [rad]), shape (2,).
        n_steps
            Number of steps of length ``h``.
        record
            Return the per-step states and margins.
        stop_on_violation
            Stop after the first step with a negative margin.
        """
        s0 = np.ascontiguousarray(s0, dtype=float)
        v = np.ascontiguousarray(v, dtype=float)
        if s0.shape != (N_STATE,) or v.shape != (N_REF,):
            raise ValueError(f"s0 must have shape (7,) and v shape (2,), got {s0.shape}, {v.shape}")
        n_steps = int(n_steps)
        if self._native is not None:
            S = np.empty((n_steps, N_STATE)) if record else None
            G = np.empty((n_steps, N_CONSTRAINTS)) if record else None
            null = ctypes.POINTER(ctypes.c_double)()
            k = self._native.fn(_ptr(s0), _ptr(v), _ptr(self.pm), _ptr(self.pc), _ptr(self.pk),
                                self.h, n_steps, _ptr(S) if record else null,
                                _ptr(G) if record else null, _ptr(self._gmin), _ptr(self._s_end),
                                int(stop_on_violation))
            if record:
                S, G = S[:k], G[:k]
            return RolloutResult(k, self._s_end.copy(), self._gmin.copy(), S, G)
        return self._run_vm(s0, v, n_steps, record, stop_on_violation)

    def run_sampled(self, s0: np.ndarray, v: np.ndarray, n_samples: int, n_sub: int, delay: DelayLine,
                    noise: np.ndarray | None = None) -> RolloutResult:
        """Sampled-data controller: ``n_samples`` samples of ``n_sub`` plant steps each, states recorded.

        Parameters
        ----------
        s0, v
            Initial state (7,) and applied reference (2,).
        n_samples, n_sub
            Controller samples, and plant steps of length ``h`` per sample.
        delay
            The actuator FIFO (:class:`DelayLine`), carried across calls.
        noise
            Measurement noise added to the controller's reading, shape (n_samples, 7), or ``None``.
        """
        s0 = np.ascontiguousarray(s0, dtype=float)
        v = np.ascontiguousarray(v, dtype=float)
        n = n_samples * n_sub
        S = np.empty((n, N_STATE))
        G = np.empty((n, N_CONSTRAINTS))
        if noise is not None:
            noise = np.ascontiguousarray(noise, dtype=float)
            if noise.shape != (n_samples, N_STATE):
                raise ValueError(f"noise must have shape ({n_samples}, 7)")
        if self._native is None:
            return self._run_sampled_vm(s0, v, n_samples, n_sub, delay, noise, S, G)
        null = ctypes.POINTER(ctypes.c_double)()
        pos = ctypes.c_int(delay.pos)
        k = self._native.sampled(_ptr(s0), _ptr(v), _ptr(self.pm), _ptr(self.pc), _ptr(self.pk), self.h, n_sub,
                                 n_samples, _ptr(noise) if noise is not None else null, delay.samples,
                                 _ptr(delay.buffer), ctypes.byref(pos), _ptr(S), _ptr(G), _ptr(self._gmin),
                                 _ptr(self._s_end))
        delay.pos = pos.value
        return RolloutResult(k, self._s_end.copy(), self._gmin.copy(), S, G)

    def _run_sampled_vm(self, s, v, n_samples, n_sub, delay, noise, S, G) -> RolloutResult:
        ctrl, _ = sampled_functions()
        pstep = plant_step_function()
        step = 0
        for k in range(n_samples):
            y = s if noise is None else s + noise[k]
            w = np.asarray(ctrl(y, v, self.pm, self.pc)).ravel()
            w = delay.push(w)
            for _ in range(n_sub):
                s_next, g = pstep(s, w, v, self.pm, self.pc, self.pk, self.h)
                s = np.asarray(s_next).ravel()
                S[step], G[step] = s, np.asarray(g).ravel()
                step += 1
        return RolloutResult(step, s.copy(), G.min(axis=0), S, G)

    def _run_vm(self, s0: np.ndarray, v: np.ndarray, n_steps: int, record: bool,
                stop_on_violation: bool) -> RolloutResult:
        s = s0
        gmin = np.full(N_CONSTRAINTS, 1e300)
        S, G = [], []
        done = 0
        for _ in range(n_steps):
            done += 1
            s_next, g, switched, g0 = self._step(s, v, self.pm, self.pc, self.pk, self.h)
            if done == 1:
                gmin = np.minimum(gmin, np.asarray(g0).ravel())
            if float(switched):
                s_next = s
                for _ in range(SUBSTEPS):
                    s_next, g, _, _ = self._step(s_next, v, self.pm, self.pc, self.pk, self.h / SUBSTEPS)
            s = np.asarray(s_next).ravel()
            g = np.asarray(g).ravel()
            gmin = np.minimum(gmin, g)
            if record:
                S.append(s)
                G.append(g)
            if stop_on_violation and np.any(g < 0):
                break
        return RolloutResult(done, s.copy(), gmin,
                             np.array(S).reshape(-1, N_STATE) if record else None,
                             np.array(G).reshape(-1, N_CONSTRAINTS) if record else None)


def ensemble_threads() -> int:
    """Threads an ensemble call may use: ``$COOPCTL_THREADS`` (1 to 8), default 1.

    One thread by default because the sweeps already run one process per core;
    a single interactive run on 2 cores gains almost 2x from ``COOPCTL_THREADS=2``.

    Raises
    ------
    ValueError
        If the variable is set to anything but a whole number from 1 to 8.
    """
    raw = os.environ.get("COOPCTL_THREADS", "").strip()
    if not raw:
        return 1
    if not raw.isdigit() or not 1 <= int(raw) <= 8:
        raise ValueError(f"COOPCTL_THREADS = {raw!r}: allowed a whole number from 1 to 8")
    return int(raw)


@dataclass
class EnsembleResult:
    """Result of one ensemble rollout (every scenario from the same reference).

    Attributes
    ----------
    admissible
        True when every scenario kept every margin >= 0 over the horizon.
    violator
        Index of the scenario that violated first (the call stopped there), or -1.
    ran
        Which scenarios were rolled out, shape (N,) bool (those after the violator in the
        order tried were not).
    steps
        Steps taken by each scenario, shape (N,) (0 if not run).
    min_margins_per_scenario
        Running margin minimum of each run scenario, shape (N, 8) (``inf`` rows if not run).
    s_end
        Last state of each scenario, shape (N, 7).
    """

    admissible: bool
    violator: int
    ran: np.ndarray
    steps: np.ndarray
    min_margins_per_scenario: np.ndarray
    s_end: np.ndarray

    @property
    def min_margins(self) -> np.ndarray:
        """Smallest margin over the scenarios run, shape (8,)."""
        return self.min_margins_per_scenario[self.ran].min(axis=0)

    @property
    def total_steps(self) -> int:
        """Integrator steps over all scenarios (the cost of the call)."""
        return int(self.steps.sum())


class EnsembleRollout:
    """N scenario rollouts from one state and reference in one compiled call.

    Each scenario has its own plant vector and constraint vector (the
    constraint bounds depend on the plant: alpha_max and T_max L); the
    controller vector is shared (the controller's belief does not change with
    the plant).  The scenarios run one after the other and the call stops at
    the first violation; the last scenario that violated is tried first on the
    next call (move to front), so a rejected candidate usually costs one
    scenario's rollout up to its violation.

    Parameters
    ----------
    PM
        Plant parameter vectors, shape (N, 15).
    pc
        Controller parameter vector, shape (14,).
    PK
        Constraint vectors, shape (N, 13).
    h
        Integrator step [s].
    """

    def __init__(self, PM: np.ndarray, pc: np.ndarray, PK: np.ndarray, h: float) -> None:
        self.PM = np.ascontiguousarray(np.atleast_2d(PM), dtype=float)
        self.PK = np.ascontiguousarray(np.atleast_2d(PK), dtype=float)
        self.pc = np.ascontiguousarray(pc, dtype=float)
        n = self.PM.shape[0]
        if self.PM.shape != (n, N_PM) or self.PK.shape != (n, N_PK) or self.pc.shape != (N_PC,) or n < 1:
            raise ValueError("ensemble parameter arrays have the wrong shapes")
        if not h > 0:
            raise ValueError(f"integrator step h = {h!r} s must be > 0")
        self.n = n
        self.h = float(h)
        self._native = _native()
        self.threads = ensemble_threads()
        """Threads over the scenarios (``COOPCTL_THREADS``, default 1; sweeps run processes instead)."""
        self.order = np.arange(n, dtype=np.intc)
        self._steps = np.zeros(n, dtype=np.intc)
        self._gmin = np.empty((n, N_CONSTRAINTS))
        self._s_end = np.empty((n, N_STATE))
        self._S0 = np.empty((n, N_STATE))
        self._fixed = [_ptr(self.PM), _ptr(self.pc), _ptr(self.PK)]
        self._rollouts = None if self._native is not None else [
            Rollout(self.PM[j], self.pc, self.PK[j], h) for j in range(n)]

    def run(self, s0: np.ndarray, v: np.ndarray, n_steps: int, stop_on_violation: bool = True) -> EnsembleResult:
        """Roll every scenario out ``n_steps`` steps from ``s0`` with ``v`` held.

        Parameters
        ----------
        s0
            Initial state, shape (7,) (shared), or one per scenario, shape (N, 7).
        v
            Applied reference (x_a [m], alpha_a [rad]), shape (2,).
        n_steps
            Steps of length ``h``.
        stop_on_violation
            Stop the whole call at the first violation in any scenario.
        """
        s0 = np.asarray(s0, dtype=float)
        if s0.shape == (N_STATE,):
            self._S0[:] = s0
        elif s0.shape == (self.n, N_STATE):
            self._S0[:] = s0
        else:
            raise ValueError(f"s0 must have shape (7,) or ({self.n}, 7), got {s0.shape}")
        v = np.ascontiguousarray(v, dtype=float)
        if v.shape != (N_REF,):
            raise ValueError(f"v must have shape (2,), got {v.shape}")
        if int(n_steps) < 1:
            raise ValueError(f"n_steps = {n_steps!r} must be >= 1")
        self._gmin.fill(np.inf)
        self._steps.fill(0)
        if self._native is not None:
            ip = ctypes.POINTER(ctypes.c_int)
            bad = self._native.ensemble_mt(_ptr(self._S0), _ptr(v), self._fixed[0], self._fixed[1], self._fixed[2],
                                           self.order.ctypes.data_as(ip), self.n, self.h, int(n_steps),
                                           _ptr(self._gmin), self._steps.ctypes.data_as(ip), _ptr(self._s_end),
                                           int(stop_on_violation), self.threads)
        else:
            bad = -1
            for j in self.order:
                res = self._rollouts[j].run(self._S0[j], v, n_steps, stop_on_violation=stop_on_violation)
                self._gmin[j], self._steps[j], self._s_end[j] = res.min_margins, res.steps, res.s_end
                if stop_on_violation and not res.admissible:
                    bad = int(j)
                    break
        return self._finish(bad)

    def _finish(self, bad: int) -> EnsembleResult:
        ran = self._steps > 0
        if bad >= 0:
            # move to front: the scenario that violated is the likeliest to violate next time
            pos = int(np.flatnonzero(self.order == bad)[0])
            self.order[1:pos + 1] = self.order[:pos].copy()
            self.order[0] = bad
        return EnsembleResult(admissible=bool(bad < 0 and np.all(self._gmin[ran] >= 0.0)), violator=int(bad),
                              ran=ran.copy(), steps=self._steps.astype(int), min_margins_per_scenario=self._gmin.copy(),
                              s_end=self._s_end.copy())


class SampledEnsemble:
    """Sampled, delayed prediction over the scenarios (``[governor] predict_sampled``), one C call.

    Every scenario starts from the same state and a copy of the actuator
    FIFO's current contents, runs the sampled controller (zero-order hold,
    ``delay`` samples of delay) for ``n_samples`` samples of ``n_sub`` plant
    steps of ``h``, then the continuous closed loop for ``n_cont`` steps of
    ``h_cont`` (the hybrid horizon, see :class:`coopctl.config.GovernorConfig`).

    Parameters
    ----------
    ensemble
        The continuous ensemble (parameter arrays and the scenario order are shared).
    h, n_sub, n_samples
        Plant step [s], plant steps per sample and sampled samples.
    h_cont, n_cont
        Continuous step [s] and steps after the sampled part.
    """

    def __init__(self, ensemble: EnsembleRollout, h: float, n_sub: int, n_samples: int, h_cont: float,
                 n_cont: int) -> None:
        self.e = ensemble
        self.h, self.n_sub, self.n_samples = float(h), int(n_sub), int(n_samples)
        self.h_cont, self.n_cont = float(h_cont), int(n_cont)

    def run(self, s0: np.ndarray, v: np.ndarray, delay: DelayLine, stop_on_violation: bool = True) -> EnsembleResult:
        """Every scenario's sampled prediction from ``s0`` with ``v`` held and the FIFO ``delay`` (not modified)."""
        e = self.e
        e._S0[:] = np.asarray(s0, dtype=float)
        v = np.ascontiguousarray(v, dtype=float)
        e._gmin.fill(np.inf)
        e._steps.fill(0)
        if e._native is None:
            raise RuntimeError("sampled prediction needs the compiled backend (a C compiler)")
        ip = ctypes.POINTER(ctypes.c_int)
        buf = np.ascontiguousarray(delay.buffer, dtype=float)
        bad = e._native.ensemble_sampled(_ptr(e._S0), _ptr(v), e._fixed[0], e._fixed[1], e._fixed[2],
                                         e.order.ctypes.data_as(ip), e.n, self.h, self.n_sub, self.n_samples,
                                         _ptr(buf), int(delay.pos), int(delay.samples), self.h_cont, self.n_cont,
                                         _ptr(e._gmin), e._steps.ctypes.data_as(ip), _ptr(e._s_end),
                                         int(stop_on_violation))
        if bad == -2:
            raise ValueError(f"actuator delay of {delay.samples} samples exceeds the sampled prediction's limit of 256")
        return e._finish(bad)


class Linearizer:
    """Dense closed-loop and margin Jacobians at any (s, v), compiled (see :func:`linearization_function`).

    Parameters
    ----------
    pm, pc, pk
        Plant (15,), controller (14,) and constraint (13,) parameter vectors.
    """

    def __init__(self, pm: np.ndarray, pc: np.ndarray, pk: np.ndarray) -> None:
        self.pm = np.ascontiguousarray(pm, dtype=float)
        self.pc = np.ascontiguousarray(pc, dtype=float)
        self.pk = np.ascontiguousarray(pk, dtype=float)
        self._native = _native()
        self._fun = linearization_function()
        # casadi's dense outputs are column-major: Fortran-ordered buffers read them as is
        self._bufs = [np.empty((N_STATE, N_STATE), order="F"), np.empty((N_STATE, N_REF), order="F"),
                      np.empty(N_STATE), np.empty(N_CONSTRAINTS), np.empty((N_CONSTRAINTS, N_STATE), order="F"),
                      np.empty((N_CONSTRAINTS, N_REF), order="F")]
        # pointers of the fixed arrays, made once (ctypes conversions cost about 1 us each)
        self._fixed = [_ptr(self.pm), _ptr(self.pc), _ptr(self.pk)]
        self._outs = [_ptr(b) for b in self._bufs]

    def __call__(self, s: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, ...]:
        """``(A, B, f, g, Gs, Gv)`` at (s, v); copies, shapes (7,7), (7,2), (7,), (8,), (8,7), (8,2)."""
        s = np.ascontiguousarray(s, dtype=float)
        v = np.ascontiguousarray(v, dtype=float)
        if self._native is None:
            return tuple(np.asarray(o).reshape(b.shape) if b.ndim > 1 else np.asarray(o).ravel()
                         for o, b in zip(self._fun(s, v, self.pm, self.pc, self.pk), self._bufs, strict=True))
        self._native.linearize(_ptr(s), _ptr(v), *self._fixed, *self._outs)
        return tuple(b.copy() for b in self._bufs)
