/* search.c -- the bisection RG's search (coop_bisection), its candidates checked by coop_rollout
 * (rollout.c).  Joined last (see step.c). */

/* The bisection RG's search on the nominal prediction (governors/bisection.py: BisectionRG._update and
 * its searches, ported; the same candidates, computed with the same arithmetic, in the same order, so
 * the same decisions and rollout counts).  d = target - v.  flags: bit 0 warm_start, bit 1 the last
 * search found no grid point admissible (last_small), bit 2 it stopped short of c = 1 (last_partial),
 * bit 3 the terminal condition (coop_rollout's bit 1), bit 4 it held the reference (last_hold: c = 0),
 * bit 5 run on past entry (coop_rollout's bit 4: early_termination = false).  Writes c (1: the
 * target itself) and the rollouts run; returns 1
 * when nothing, not even v, is admissible (the inadmissible hold), 0 otherwise, -1 for a grid < 1.
 * cache: the certificates' cache for the rollouts (caller-owned; the library's coop_bisection,
 * library.c, passes its thread's). */
typedef struct {
  coop_cert_cache* cache;
  const double *s, *v, *target, *pm, *pc, *pk;
  double d[2], h;
  int n_steps, rollout_flags, rollouts;
} coop_bis;

static int coop_bis_check(coop_bis* b, const double* cand) {
  double gmin[COOP_NG], s_end[COOP_NS];
  int i;
  ++b->rollouts;
  coop_rollout_in(b->cache, b->s, cand, b->pm, b->pc, b->pk, b->h, b->n_steps, 0, 0, gmin, s_end,
                  b->rollout_flags);
  for (i = 0; i < COOP_NG; ++i) if (!(gmin[i] >= 0.0)) return 0;
  return 1;
}

static int coop_bis_at(coop_bis* b, double c) {  /* v + c d, as numpy's self.v + c * direction */
  double cand[2];
  cand[0] = b->v[0] + c * b->d[0];
  cand[1] = b->v[1] + c * b->d[1];
  return coop_bis_check(b, cand);
}

/* The geometric bracket below hi (BisectionRG._geometric_steps): c = hi/2, hi/4, ... while c * span >= min_step;
   returns how many (at most 1100) were written to steps, decreasing. */
static int coop_geometric_steps(double hi, double span, double min_step, double* steps) {
  double c = 0.5 * hi;
  int n = 0;
  while (c * span >= min_step && c > 0.0 && n < 1100) { steps[n++] = c; c *= 0.5; }
  return n;
}

static int coop_bisection_in(coop_cert_cache* cache, const double* s, const double* v, const double* target,
                             const double* pm, const double* pc, const double* pk, double h, int n_steps,
                             int flags, int grid, double tol, double min_step, double* c_out, int* rollouts) {
  coop_bis b;
  int warm = flags & 1, last_small = flags & 2, last_partial = flags & 4, last_hold = flags & 16, full_last;
  int smallest_ok = 0;
  double lo, hi, mid, span, steps[1100];
  int n = 0, k, klo, khi, stride, kmid, ok, bad, j;
  if (grid < 1) return -1;
  b.cache = cache;
  b.s = s; b.v = v; b.target = target; b.pm = pm; b.pc = pc; b.pk = pk; b.h = h; b.n_steps = n_steps;
  b.rollout_flags = 1 | ((flags & 8) ? 2 : 0) | ((flags & 32) ? 16 : 0);
  b.rollouts = 0;
  b.d[0] = target[0] - v[0];
  b.d[1] = target[1] - v[1];
  span = fabs(b.d[0]) >= fabs(b.d[1]) ? fabs(b.d[0]) : fabs(b.d[1]);  /* max |d| */
  full_last = warm && last_partial;
  *c_out = 1.0;
  if (!full_last && coop_bis_check(&b, target)) { *rollouts = b.rollouts; return 0; }
  if (warm && last_small && last_hold) {    /* after a hold: the geometric bracket's smallest step first */
    n = coop_geometric_steps(1.0 / grid, span, min_step, steps);
    if (n > 0) {
      if (!coop_bis_at(&b, steps[n - 1])) { *c_out = 0.0; goto held; }
      smallest_ok = 1;   /* known admissible: if the search below finds k = 0, its bracket is this one */
    }
  }
  if (warm && last_small) {                 /* _small_first_search */
    if (!coop_bis_at(&b, 1.0 / grid)) k = 0;
    else {
      klo = 1; khi = grid; stride = 1;
      while (klo + stride < khi) {
        if (coop_bis_at(&b, (double)(klo + stride) / grid)) { klo += stride; stride *= 2; }
        else { khi = klo + stride; break; }
      }
      while (khi - klo > 1) {
        kmid = (klo + khi) / 2;
        if (coop_bis_at(&b, (double)kmid / grid)) klo = kmid; else khi = kmid;
      }
      k = klo;
    }
    lo = (double)k / grid;
    hi = (double)(k + 1) / grid;
  } else {                                  /* the plain bisection */
    lo = 0.0; hi = 1.0;
    while (hi - lo > tol) {
      mid = 0.5 * (lo + hi);
      if (coop_bis_at(&b, mid)) lo = mid; else hi = mid;
    }
  }
  if (full_last && lo == (double)(grid - 1) / grid && coop_bis_check(&b, target)) {
    *rollouts = b.rollouts; return 0;
  }
  if (lo == 0.0) {                          /* the geometric bracket towards 0 */
    n = coop_geometric_steps(hi, span, min_step, steps);
    if (warm) {                             /* _largest_admissible: smallest first */
      j = -1;
      if (n > 0 && (smallest_ok || coop_bis_at(&b, steps[n - 1]))) {
        ok = n - 1; bad = -1;
        while (ok - bad > 1) {
          kmid = (ok + bad) / 2;
          if (coop_bis_at(&b, steps[kmid])) ok = kmid; else bad = kmid;
        }
        j = ok;
      }
      lo = j >= 0 ? steps[j] : 0.0;
    } else {
      for (j = 0; j < n; ++j) if (coop_bis_at(&b, steps[j])) { lo = steps[j]; break; }
    }
  }
  *c_out = lo;
held:
  if (*c_out == 0.0 && !coop_bis_check(&b, v)) { *rollouts = b.rollouts; return 1; }
  *rollouts = b.rollouts;
  return 0;
}
