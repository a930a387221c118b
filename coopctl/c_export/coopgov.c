/* coopgov.c -- the bisection reference governor (see coopgov.h).
 *
 * Part of the folder written by `coopctl export`; the same file for every
 * experiment (the experiment lives in coopgov_table.c, the model in
 * coopgov_model.c).  Every floating-point operation mirrors coopctl's Python
 * governor (governors/bisection.py) and its compiled rollout driver
 * (coopctl/integrator.py: coop_advance, coop_rollout), in the same order, so
 * that the results are bit-identical: do not reorder them.  Compile without
 * -ffast-math and without FMA contraction (-std=c99 implies -ffp-contract=off
 * in GCC).
 */
#include "coopgov.h"

#include <math.h>
#include <string.h>

/* one step of length h; redone in COOPGOV_SUBSTEPS substeps when the torque
   saturation regime changes (or the rod reaches the ground) inside it */
static void coopgov_advance(coopgov_state* st, const double* s, const double* v, double h, double* sn,
                            double* g, double* g0, long* redone) {
  const coopgov_table* p = st->table;
  const double* arg[COOPGOV_SZ_ARG];
  double* res[COOPGOV_SZ_RES];
  double sw, hs = h / COOPGOV_SUBSTEPS, tmp[COOPGOV_NS];
  int j;
  arg[0] = s; arg[1] = v; arg[2] = p->pm; arg[3] = p->pc; arg[4] = p->pk; arg[5] = &h;
  res[0] = sn; res[1] = g; res[2] = &sw; res[3] = g0;
  coopgov_model_step(arg, res, st->iw, st->w);
  if (sw == 0.0) return;
  ++*redone;
  memcpy(tmp, s, sizeof(tmp));
  arg[0] = tmp; arg[5] = &hs; res[3] = 0;
  for (j = 0; j < COOPGOV_SUBSTEPS; ++j) {
    coopgov_model_step(arg, res, st->iw, st->w);
    memcpy(tmp, sn, sizeof(tmp));
  }
}

/* the rollout with the reference v held, stopping after the first violation */
static int coopgov_rollout(coopgov_state* st, const double* s0, const double* v, double* gmin, long* steps,
                           long* redone) {
  const coopgov_table* p = st->table;
  double s[COOPGOV_NS], sn[COOPGOV_NS], g[COOPGOV_NG], g0[COOPGOV_NG];
  int k, i, violated, n_steps = p->horizon_steps;
  memcpy(s, s0, sizeof(s));
  for (i = 0; i < COOPGOV_NG; ++i) gmin[i] = 1e300;
  for (k = 0; k < n_steps; ++k) {
    coopgov_advance(st, s, v, p->h, sn, g, k == 0 ? g0 : 0, redone);
    if (k == 0) for (i = 0; i < COOPGOV_NG; ++i) if (g0[i] < gmin[i]) gmin[i] = g0[i];
    memcpy(s, sn, sizeof(s));
    violated = 0;
    for (i = 0; i < COOPGOV_NG; ++i) {
      if (g[i] < gmin[i]) gmin[i] = g[i];
      if (g[i] < 0) violated = 1;
    }
    if (violated) { ++k; break; }
  }
  *steps += k;
  /* the verdict of RolloutResult.admissible: every running minimum >= 0 */
  for (i = 0; i < COOPGOV_NG; ++i) if (!(gmin[i] >= 0.0)) return 0;
  return 1;
}

static int coopgov_check(coopgov_state* st, const double* s, const double* v, coopgov_info* info) {
  double gmin[COOPGOV_NG];
  ++info->rollouts;
  return coopgov_rollout(st, s, v, gmin, &info->steps, &info->redone_steps);
}

int coopgov_admissible(coopgov_state* st, const double s[COOPGOV_NS], const double v[COOPGOV_NREF],
                       double gmin[COOPGOV_NG], long* steps) {
  double g[COOPGOV_NG];
  long n = 0, redone = 0;
  int ok;
  if (!st || !st->table || !s || !v) return 0;
  ok = coopgov_rollout(st, s, v, gmin ? gmin : g, &n, &redone);
  if (steps) *steps = n;
  return ok;
}

void coopgov_project(const coopgov_table* p, const double r[COOPGOV_NREF], double target[COOPGOV_NREF]) {
  /* ConstraintSet.project_reference: min(max(r, lo), hi) as Python's min and max */
  double a = r[1], x = r[0];
  if (p->alpha_lo > a) a = p->alpha_lo;
  if (p->alpha_hi < a) a = p->alpha_hi;
  if (p->x_bounds) {
    if (p->x_lo > x) x = p->x_lo;
    if (p->x_hi < x) x = p->x_hi;
  }
  target[0] = x;
  target[1] = a;
}

size_t coopgov_state_size(void) { return sizeof(coopgov_state); }

static int coopgov_finite(const double* a, int n) {
  int i;
  for (i = 0; i < n; ++i) if (!isfinite(a[i])) return 0;
  return 1;
}

int coopgov_init(coopgov_state* st, const coopgov_table* table, const double s0[COOPGOV_NS],
                 double v_out[COOPGOV_NREF]) {
  if (!st || !s0) return COOPGOV_ERR_BAD_INPUT;
  memset(st, 0, sizeof(*st));
  st->table = table ? table : &coopgov_params;
  if (!coopgov_finite(s0, COOPGOV_NS)) return COOPGOV_ERR_BAD_INPUT;
  st->v[0] = s0[0];
  st->v[1] = s0[2];
  st->initialized = 1;
  if (v_out) { v_out[0] = st->v[0]; v_out[1] = st->v[1]; }
  if (!coopgov_admissible(st, s0, st->v, 0, 0)) return COOPGOV_ERR_INADMISSIBLE_START;
  return COOPGOV_OK;
}

int coopgov_update(coopgov_state* st, double t, const double s[COOPGOV_NS], const double r[COOPGOV_NREF],
                   double v_out[COOPGOV_NREF], coopgov_info* info) {
  coopgov_info local;
  const coopgov_table* p;
  double target[COOPGOV_NREF], dir[COOPGOV_NREF], cand[COOPGOV_NREF];
  double lo, hi, mid, c, span;
  int i, status = COOPGOV_OK;
  (void)t;
  if (!info) info = &local;
  info->rollouts = 0; info->steps = 0; info->redone_steps = 0; info->projected = 0; info->c = 0.0;
  if (!st || !v_out) return COOPGOV_ERR_BAD_INPUT;
  if (!st->initialized || !st->table) return COOPGOV_ERR_NOT_INITIALIZED;
  v_out[0] = st->v[0]; v_out[1] = st->v[1];
  if (!s || !r || !coopgov_finite(s, COOPGOV_NS) || !coopgov_finite(r, COOPGOV_NREF)) return COOPGOV_ERR_BAD_INPUT;
  p = st->table;
  coopgov_project(p, r, target);
  for (i = 0; i < COOPGOV_NREF; ++i)  /* numpy.allclose(target, r) */
    if (!(fabs(target[i] - r[i]) <= 1e-08 + 1e-05 * fabs(r[i]))) info->projected = 1;
  for (i = 0; i < COOPGOV_NREF; ++i) dir[i] = target[i] - st->v[i];
  if (dir[0] == 0.0 && dir[1] == 0.0) {
    info->c = 1.0;
    return COOPGOV_AT_TARGET;
  }
  if (coopgov_check(st, s, target, info)) {
    st->v[0] = target[0]; st->v[1] = target[1];
    v_out[0] = st->v[0]; v_out[1] = st->v[1];
    info->c = 1.0;
    return COOPGOV_OK;
  }
  lo = 0.0;
  hi = 1.0;
  while (hi - lo > p->tolerance) {
    mid = 0.5 * (lo + hi);
    for (i = 0; i < COOPGOV_NREF; ++i) cand[i] = st->v[i] + mid * dir[i];
    if (coopgov_check(st, s, cand, info)) lo = mid;
    else hi = mid;
  }
  if (lo == 0.0) {
    /* geometric bracket towards 0 */
    span = fabs(dir[0]) >= fabs(dir[1]) ? fabs(dir[0]) : fabs(dir[1]);
    c = 0.5 * hi;
    while (c * span >= p->min_step && c > 0.0) {
      for (i = 0; i < COOPGOV_NREF; ++i) cand[i] = st->v[i] + c * dir[i];
      if (coopgov_check(st, s, cand, info)) {
        lo = c;
        break;
      }
      c *= 0.5;
    }
  }
  if (lo == 0.0) {
    if (!coopgov_check(st, s, st->v, info)) status = COOPGOV_HOLD;
  }
  for (i = 0; i < COOPGOV_NREF; ++i) st->v[i] = st->v[i] + lo * dir[i];
  v_out[0] = st->v[0]; v_out[1] = st->v[1];
  info->c = lo;
  return status;
}
