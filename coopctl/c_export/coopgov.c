/* coopgov.c -- the bisection reference governor and the trajectory ERG (see coopgov.h).
 *
 * Part of the folder written by `coopctl export`; the same file for every
 * experiment (the experiment lives in coopgov_table.c; the model, the rollout,
 * the bisection search and the trajectory ERG's update in coopgov_model.c, which
 * is coopctl's own C, the library's text).  What is here is the interface around
 * them: the input checks, the projection of r, the start check and the status
 * codes; the decisions are the library's, bit for bit.  Compile without
 * -ffast-math and without FMA contraction (-std=c99 implies -ffp-contract=off
 * in GCC).
 */
#include "coopgov.h"

#include <math.h>
#include <string.h>

/* The rollout flags of coopctl/native/rollout.c for an admissibility check: stop at the first violation,
   with the terminal condition when the table has it (run on past entry when early_termination = false):
   as governors.base.GovernorContext.admissible and predict_robust(certify=True). */
static int coopgov_flags(const coopgov_table* p) {
  return 1 | (p->terminal ? 2 : 0) | (p->terminal && p->run_on ? 16 : 0);
}

/* the rollout with the reference v held (coopgov_native_rollout: the library's coop_rollout_in) */
static int coopgov_rollout(coopgov_state* st, const double* s0, const double* v, int flags, double* gmin,
                           long* steps) {
  int i;
  *steps += coopgov_native_rollout(st, s0, v, flags, gmin);
  /* the verdict of RolloutResult.admissible: every running minimum >= 0 */
  for (i = 0; i < COOPGOV_NG; ++i) if (!(gmin[i] >= 0.0)) return 0;
  return 1;
}

int coopgov_admissible(coopgov_state* st, const double s[COOPGOV_NS], const double v[COOPGOV_NREF],
                       double gmin[COOPGOV_NG], long* steps) {
  double g[COOPGOV_NG];
  long n = 0;
  int ok;
  if (!st || !st->table || !s || !v) return 0;
  ok = coopgov_rollout(st, s, v, coopgov_flags(st->table), gmin ? gmin : g, &n);
  if (steps) *steps = n;
  return ok;
}

void coopgov_project(const coopgov_table* p, const double r[COOPGOV_NREF], double target[COOPGOV_NREF]) {
  /* the constraint set's project_reference: min(max(r, lo + inset), hi - inset) as Python's min and max, on
     the projected component (and the rod's x bounds when enabled); the other components as they are */
  int i;
  double a = r[COOPGOV_PROJECTED], x = r[COOPGOV_BOXED];
  if (p->target_alpha_lo > a) a = p->target_alpha_lo;
  if (p->target_alpha_hi < a) a = p->target_alpha_hi;
  if (p->x_bounds) {
    if (p->target_x_lo > x) x = p->target_x_lo;
    if (p->target_x_hi < x) x = p->target_x_hi;
  }
  for (i = 0; i < COOPGOV_NREF; ++i) target[i] = r[i];
  target[COOPGOV_BOXED] = x;
  target[COOPGOV_PROJECTED] = a;
}

static double coopgov_min_margin(const double* gmin) {
  double m = gmin[0];
  int i;
  for (i = 1; i < COOPGOV_NG; ++i) if (gmin[i] < m) m = gmin[i];
  return m;
}

size_t coopgov_state_size(void) { return sizeof(coopgov_state); }

static int coopgov_finite(const double* a, int n) {
  int i;
  for (i = 0; i < n; ++i) if (!isfinite(a[i])) return 0;
  return 1;
}

int coopgov_init(coopgov_state* st, const coopgov_table* table, const double s0[COOPGOV_NS],
                 double v_out[COOPGOV_NREF]) {
  static const int v0_index[COOPGOV_NREF] = COOPGOV_V0_INDEX;
  const coopgov_table* p;
  double gmin[COOPGOV_NG];
  long steps = 0;
  int ok, i;
  if (!st || !s0) return COOPGOV_ERR_BAD_INPUT;
  memset(st, 0, sizeof(*st));
  st->table = p = table ? table : &coopgov_params;
  if (!coopgov_finite(s0, COOPGOV_NS)) return COOPGOV_ERR_BAD_INPUT;
  for (i = 0; i < COOPGOV_NREF; ++i) st->v[i] = s0[v0_index[i]];
  st->initialized = 1;
  st->backoff = 1.0;
  if (v_out) for (i = 0; i < COOPGOV_NREF; ++i) v_out[i] = st->v[i];
  /* Governor.reset: admissible by the terminal condition, or (where v0 has no certified set, as the
     paper's upright start) at rest at an equilibrium of v0 with every margin kept over the horizon */
  ok = coopgov_rollout(st, s0, st->v, coopgov_flags(p), gmin, &steps);
  if (!ok && p->terminal) {
    double plain[COOPGOV_NG];
    if (coopgov_rollout(st, s0, st->v, 1, plain, &steps) && coopgov_native_at_rest(st, s0, st->v)) {
      memcpy(gmin, plain, sizeof(plain));
      ok = 1;
    }
  }
  if (!ok) return COOPGOV_ERR_INADMISSIBLE_START;
  st->delta = p->kind == COOPGOV_ERG_TRAJECTORY ? p->kappa * coopgov_min_margin(gmin) : 0.0;
  return COOPGOV_OK;
}

int coopgov_update(coopgov_state* st, double t, const double s[COOPGOV_NS], const double r[COOPGOV_NREF],
                   double v_out[COOPGOV_NREF], coopgov_info* info) {
  coopgov_info local;
  const coopgov_table* p;
  double target[COOPGOV_NREF], c = 0.0;
  int i, status = COOPGOV_OK, outcome;
  (void)t;
  if (!info) info = &local;
  info->rollouts = 0; info->steps = 0; info->redone_steps = 0; info->projected = 0; info->c = 0.0;
  info->delta = 0.0;
  if (!st || !v_out) return COOPGOV_ERR_BAD_INPUT;
  if (!st->initialized || !st->table) return COOPGOV_ERR_NOT_INITIALIZED;
  for (i = 0; i < COOPGOV_NREF; ++i) v_out[i] = st->v[i];
  if (!s || !r || !coopgov_finite(s, COOPGOV_NS) || !coopgov_finite(r, COOPGOV_NREF)) return COOPGOV_ERR_BAD_INPUT;
  p = st->table;
  coopgov_project(p, r, target);
  if (p->kind == COOPGOV_ERG_TRAJECTORY) {
    /* TrajectoryERG._update: coopctl/native/trajectory.c */
    for (i = 0; i < COOPGOV_NREF; ++i) if (target[i] != r[i]) info->projected = 1;
    info->rollouts = 1;
    status = coopgov_native_trajectory(st, s, target, &info->steps) ? COOPGOV_OK : COOPGOV_HOLD;
    info->delta = st->delta;
    for (i = 0; i < COOPGOV_NREF; ++i) v_out[i] = st->v[i];
    return status;
  }
  for (i = 0; i < COOPGOV_NREF; ++i)  /* numpy.allclose(target, r) */
    if (!(fabs(target[i] - r[i]) <= 1e-08 + 1e-05 * fabs(r[i]))) info->projected = 1;
  /* BisectionRG._update: coopctl/native/search.c */
  outcome = coopgov_native_bisection(st, s, target, &c, &info->rollouts, &info->steps);
  if (outcome < 0) return COOPGOV_ERR_BAD_INPUT;   /* a grid < 1: a broken table */
  for (i = 0; i < COOPGOV_NREF; ++i) v_out[i] = st->v[i];
  info->c = c;
  if (outcome == 2) return COOPGOV_AT_TARGET;
  return outcome == 1 ? COOPGOV_HOLD : COOPGOV_OK;
}
