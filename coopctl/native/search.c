/* search.c -- the bisection RG's update (coop_bisection_update): the one search, over any check.
 *
 * Uses no other file and nothing of the plant: a candidate reference is judged by the caller's check
 * (coop_check_fn), so one text serves the library with its compiled rollout (library.c:
 * coop_bisection), the library with a Python check (a robust ensemble, a sampled prediction, the
 * CasADi VM's rollout or a subclass's own _admissible, through ctypes: coop_bisection_cb in entry.c)
 * and the C export (coopgov.c, through coopgov_glue.c).  Also the export's text: the export's rules
 * (C99, -Wall -Wextra -Werror clean, no malloc, no mutable static state; see step.c).
 *
 * The search (governors/bisection.py documents it for the user; tests/oracles/bisection.py is its
 * Python oracle): at each update v+ = v + c d, d = target - v, with the largest admissible c in [0, 1]
 * on the grid of c (2^n points, 2^-n <= tolerance), c = 1 first; below the grid's first point the
 * geometric bracket c = hi/2, hi/4, ... while c * max|d| >= min_step; when no c > 0 is admissible and
 * not even v is, the inadmissible hold.  warm_start orders the search by the last update (memory):
 * after one that stopped short of c = 1, c = 1 is tried last (only when every grid point below is
 * admissible); after one that found no grid point admissible, the smallest grid point first and a
 * gallop up; after a hold, the geometric bracket's smallest step first.  split > 0.5 (a robust check,
 * whose acceptances cost more than its rejections) splits each bracket there instead of at half, and
 * keeps c = 1 first.  Under admissibility monotone in c every order finds the plain bisection's c. */

#ifndef COOP_MAXREF
#define COOP_MAXREF 16   /* largest reference size of a search (a stack buffer of the candidate) */
#endif

/* A check of candidate reference cand (the held reference of a prediction from the caller's state):
   returns 1 when admissible, 0 when not, a negative value to abort the update (an error the caller
   reports, e.g. a Python exception raised in a callback).  min_margin, when not NULL, receives the
   prediction's smallest margin (the trajectory ERG's DSM; unused by the search). */
typedef int (*coop_check_fn)(void* ctx, const double* cand, double* min_margin);

/* What one update leaves for the next one's order (BisectionRG's memory); all 0 at a reset. */
typedef struct {
  int last_small;    /* the last search found no grid point of c admissible (a hold, or a geometric step) */
  int last_partial;  /* it stopped short of c = 1 */
  int last_hold;     /* it held the reference (c = 0) with v admissible */
} coop_bis_memory;

/* the outcomes of coop_bisection_update */
#define COOP_BIS_MOVED 0          /* v moved by c (c = 0: held, v admissible) */
#define COOP_BIS_INADMISSIBLE 1   /* nothing, not even v, admissible: v held */
#define COOP_BIS_AT_TARGET 2      /* v is the target already: nothing checked */
#define COOP_BIS_BAD_INPUT (-1)   /* a grid outside 1..2^30 (the gallop's sums stay ints) or nref outside
                                     1..COOP_MAXREF */
#define COOP_BIS_ABORTED (-2)     /* the check aborted (returned < 0): v and memory unchanged */

typedef struct {
  coop_check_fn check;
  void* ctx;
  int nref, checks, aborted;
  const double *v, *d;
} coop_bis;

static int coop_bis_check(coop_bis* b, const double* cand) {
  int ok;
  if (b->aborted) return 0;
  ++b->checks;
  ok = b->check(b->ctx, cand, 0);
  if (ok < 0) { b->aborted = 1; return 0; }
  return ok > 0;
}

static int coop_bis_at(coop_bis* b, double c) {  /* v + c d, as numpy's v + c * d */
  double cand[COOP_MAXREF];
  int i;
  for (i = 0; i < b->nref; ++i) cand[i] = b->v[i] + c * b->d[i];
  return coop_bis_check(b, cand);
}

/* The geometric bracket below hi: c = hi/2, hi/4, ... while c * span >= min_step; returns how many (at most
   1100: c reaches the smallest double before that) were written to steps, decreasing. */
static int coop_geometric_steps(double hi, double span, double min_step, double* steps) {
  double c = 0.5 * hi;
  int n = 0;
  while (c * span >= min_step && c > 0.0 && n < 1100) { steps[n++] = c; c *= 0.5; }
  return n;
}

/* The largest admissible k / grid, trying k = 1 first (c = 1 known inadmissible): rejected, k = 0 at
   once; else a gallop up with doubling strides until a rejection, then bisection of the bracket. */
static int coop_small_first(coop_bis* b, int grid) {
  int klo, khi, stride, kmid;
  if (!coop_bis_at(b, 1.0 / grid)) return 0;
  klo = 1; khi = grid; stride = 1;
  while (klo + stride < khi) {
    if (coop_bis_at(b, (double)(klo + stride) / grid)) { klo += stride; stride *= 2; }
    else { khi = klo + stride; break; }
  }
  while (khi - klo > 1) {
    kmid = (klo + khi) / 2;
    if (coop_bis_at(b, (double)kmid / grid)) klo = kmid; else khi = kmid;
  }
  return klo;
}

/* The largest admissible k / grid by a search that splits each bracket at split (> 0.5), not at half. */
static int coop_skewed(coop_bis* b, int grid, double split) {
  int lo = 0, hi = grid, m, w;
  while (hi - lo > 1) {
    w = (int)rint(split * (hi - lo));   /* Python's round: half to even, as rint in the default mode */
    if (w < 1) w = 1;
    if (w > hi - lo - 1) w = hi - lo - 1;
    m = lo + w;
    if (coop_bis_at(b, (double)m / grid)) lo = m; else hi = m;
  }
  return lo;
}

/* One update of the bisection RG.  check, ctx: the candidates' check; nref: the reference size; v (in:
   the applied reference, out: the new one), target (the projected desired reference); warm_start,
   grid (2^n points, 2^-n <= tolerance), tolerance, min_step [rad or m]: the options; memory: the last
   update's (updated); split: 0.5, or the robust split in (0.5, 1).  Writes c (1: the target itself,
   copied exactly) and the checks run.  Returns one of COOP_BIS_*. */
static int coop_bisection_update(coop_check_fn check, void* ctx, int nref, double* v, const double* target,
                                 int warm_start, int grid, double tolerance, double min_step,
                                 coop_bis_memory* memory, double split, double* c_out, int* checks) {
  coop_bis b;
  double d[COOP_MAXREF], steps[1100], lo, hi, mid, span = 0.0, c;
  int warm = warm_start != 0, last_small = memory->last_small, last_partial = memory->last_partial;
  int last_hold = memory->last_hold, full_last, smallest_ok = 0, zero = 1, inadmissible = 0;
  int n, k, j, ok, bad, kmid, i;
  *checks = 0;
  *c_out = 1.0;
  if (grid < 1 || grid > (1 << 30) || nref < 1 || nref > COOP_MAXREF) return COOP_BIS_BAD_INPUT;
  for (i = 0; i < nref; ++i) {
    d[i] = target[i] - v[i];
    if (d[i] != 0.0) zero = 0;
    if (fabs(d[i]) > span || d[i] != d[i]) span = fabs(d[i]);   /* max |d|, NaN propagating as numpy's */
  }
  if (zero) return COOP_BIS_AT_TARGET;
  b.check = check; b.ctx = ctx; b.nref = nref; b.checks = 0; b.aborted = 0; b.v = v; b.d = d;
  full_last = warm && last_partial && split == 0.5;
  c = 1.0;
  if (!full_last && coop_bis_check(&b, target)) goto moved;
  if (warm && last_small && last_hold) {    /* after a hold: the geometric bracket's smallest step first */
    n = coop_geometric_steps(1.0 / grid, span, min_step, steps);
    if (n > 0) {
      if (!coop_bis_at(&b, steps[n - 1])) { c = 0.0; goto held; }
      smallest_ok = 1;   /* known admissible: if the search below finds k = 0, its bracket is this one */
    }
  }
  if (warm && last_small) {
    k = coop_small_first(&b, grid);
    lo = (double)k / grid;
    hi = (double)(k + 1) / grid;
  } else if (warm && split > 0.5) {
    k = coop_skewed(&b, grid, split);
    lo = (double)k / grid;
    hi = (double)(k + 1) / grid;
  } else {                                  /* the plain bisection */
    lo = 0.0; hi = 1.0;
    while (hi - lo > tolerance) {
      mid = 0.5 * (lo + hi);
      if (coop_bis_at(&b, mid)) lo = mid; else hi = mid;
    }
  }
  if (full_last && lo == (double)(grid - 1) / grid && coop_bis_check(&b, target)) { c = 1.0; goto moved; }
  if (lo == 0.0) {                          /* the geometric bracket towards 0 */
    n = coop_geometric_steps(hi, span, min_step, steps);
    if (warm) {                             /* smallest first, then bisection on the list */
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
  c = lo;
held:
  if (c == 0.0 && !coop_bis_check(&b, v)) inadmissible = 1;
moved:
  *checks = b.checks;
  if (b.aborted) return COOP_BIS_ABORTED;
  *c_out = c;
  if (c == 1.0) for (i = 0; i < nref; ++i) v[i] = target[i];
  else for (i = 0; i < nref; ++i) v[i] = v[i] + c * d[i];
  memory->last_small = c * grid < 1.0;
  memory->last_partial = c < 1.0;
  memory->last_hold = c == 0.0 && !inadmissible;   /* an inadmissible hold breaks monotonicity */
  return inadmissible ? COOP_BIS_INADMISSIBLE : COOP_BIS_MOVED;
}
