/* entry.c -- the algorithms' entry points for ctypes, over a caller's check: coop_bisection_cb and
 * coop_trajectory_cb (the check a Python callback: a robust ensemble, a sampled prediction, the CasADi
 * VM's rollout, a subclass's own check), coop_navigation_at (the navigation field, for Python's
 * ExplicitRG.navigation) and coop_py_hypot_at.  Joined after search.c, trajectory.c and erg.c; in the
 * library (after the plant's files) and in the algorithms library that needs no plant
 * (coopctl.native.algorithms: navigation.c, erg.c, search.c, trajectory.c, this file), for the
 * CasADi backend.  Not the export's. */

/* A check written in Python (ctypes): it writes its verdict (1 admissible, 0 not) into *verdict and the
   prediction's smallest margin into *min_margin.  The verdict is preset to -1 (abort) before each call,
   so a callback that never writes it (an exception ctypes swallowed, such as a KeyboardInterrupt that
   arrived before the callback's own handler) aborts the update: it never reads as a verdict. */
typedef void (*coop_py_check_fn)(void* key, const double* cand, double* min_margin, int* verdict);

typedef struct {
  coop_py_check_fn fn;
  void* key;
} coop_py_check;

static int coop_py_trampoline(void* ctx, const double* cand, double* min_margin) {
  coop_py_check* c = (coop_py_check*)ctx;
  int verdict = -1;
  double g = 0.0;
  c->fn(c->key, cand, &g, &verdict);
  if (min_margin) *min_margin = g;
  return verdict == 0 || verdict == 1 ? verdict : -1;
}

/* coop_bisection_update (search.c) over a Python check (fn, key).  memory: last_small, last_partial,
   last_hold (in, out). */
int coop_bisection_cb(coop_py_check_fn fn, void* key, int nref, double* v, const double* target, int warm_start,
                      int grid, double tolerance, double min_step, int* memory, double split, double* c_out,
                      int* checks) {
  coop_bis_memory m;
  coop_py_check c;
  int status;
  c.fn = fn; c.key = key;
  m.last_small = memory[0]; m.last_partial = memory[1]; m.last_hold = memory[2];
  status = coop_bisection_update(coop_py_trampoline, &c, nref, v, target, warm_start, grid, tolerance, min_step,
                                 &m, split, c_out, checks);
  memory[0] = m.last_small; memory[1] = m.last_partial; memory[2] = m.last_hold;
  return status;
}

/* the navigation constants in one array (governors.erg.ExplicitRG.navigation_constants): m, nrows, eta,
   influence, static_margin, then the nrows rows of m + 1 values (a_i, b_i).  Returns 0, or -1 when m or
   nrows exceed coop_nav's room (nothing is read then). */
static int coop_nav_from(const double* opt, coop_nav* nav) {
  int i, m = (int)opt[0], nrows = (int)opt[1];
  if (m < 1 || m > COOP_NAV_MAX_REF || nrows < 0 || nrows > COOP_NAV_MAX_ROWS) return -1;
  nav->m = m; nav->nrows = nrows;
  nav->eta = opt[2]; nav->influence = opt[3]; nav->static_margin = opt[4];
  for (i = 0; i < nrows * (m + 1); ++i) nav->rows[i] = opt[5 + i];
  return 0;
}

/* coop_trajectory_update (trajectory.c) over a Python check.  nav: see coop_nav_from; io: delta, backoff (in,
   out). */
int coop_trajectory_cb(coop_py_check_fn fn, void* key, double* v, const double* target, const double* nav,
                       double period, double kappa, double* io) {
  coop_nav n;
  coop_py_check c;
  c.fn = fn; c.key = key;
  if (coop_nav_from(nav, &n) < 0) return -3;  /* m or nrows beyond coop_nav */
  return coop_trajectory_update(coop_py_trampoline, &c, v, target, &n, period, kappa, io, io + 1);
}

/* The Lyapunov ERG's update of a linear loop (erg.c's coop_affine_delta, coop_lyapunov_search): n states,
   m references, ng margins; P (n x n), S (n x m), D (ng x m), c0 (ng), w (ng) row-major as coop_affine_dsm;
   nav as for coop_trajectory_cb; opt: kappa, threshold scale, period; s (n); io: in v (m), target (m), backoff;
   out the new v and backoff, then the DSM at the old v.  Returns 1 accepted, 0 held, -1 when n exceeds
   COOP_AFFINE_MAX_N, -3 for navigation constants beyond coop_nav (nothing changed then). */
int coop_lyapunov_affine_update(int n, int m, int ng, const double* P, const double* S, const double* D,
                                const double* c0, const double* w, const double* nav, const double* opt,
                                const double* s, double* io) {
  coop_affine_dsm a;
  coop_nav nv;
  if (n > COOP_AFFINE_MAX_N || n < 1) return -1;
  if (coop_nav_from(nav, &nv) < 0 || nv.m != m) return -3;
  a.n = n; a.m = m; a.ng = ng; a.P = P; a.S = S; a.D = D; a.c0 = c0; a.w = w; a.s = s;
  a.kappa = opt[0]; a.scale = opt[1];
  return coop_lyapunov_search(coop_affine_delta, &a, &nv, opt[2], io, io + m, io + 2 * m, io + 2 * m + 1);
}

/* rho(target, v) of the navigation field (navigation.c), nav as for coop_trajectory_cb */
void coop_navigation_at(const double* target, const double* v, const double* nav, double* rho) {
  coop_nav n;
  if (coop_nav_from(nav, &n) < 0) return;
  coop_navigation_n(&n, target, v, rho);
}

/* the candidate of the clip (navigation.c's coop_clip_step_n) over m references, for the tests */
void coop_clip_step_at(int m, const double* v, const double* step, const double* target, double* cand) {
  if (m >= 1 && m <= COOP_NAV_MAX_REF) coop_clip_step_n(m, v, step, target, cand);
}

/* Python's math.hypot(a, b) as navigation.c computes it, for the tests */
double coop_py_hypot_at(double a, double b) { return coop_py_hypot(a, b); }
