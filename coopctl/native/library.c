/* library.c -- the library's own entry points over the shared algorithms: coop_rollout, and
 * coop_bisection and coop_trajectory (search.c's and trajectory.c's updates over the compiled
 * rollout), with the calling thread's certificate cache; and the test build's counters.
 * Library-only, joined last (see step.c).  The files the C export copies (step.c, certificate.c,
 * rollout.c, search.c, navigation.c, trajectory.c) keep no state of their own: their workspaces are on the stack and the
 * certificates' cache is the caller's (coop_rollout_in, coop_rollout_check); the library keeps
 * one cache per thread here, the export one per coopgov_state. */

static __thread coop_cert_cache coop_thread_cache;

int coop_rollout(const double* s0, const double* v, const double* pm, const double* pc, const double* pk, double h,
                 int n_steps, double* S_out, double* G_out, double* gmin, double* s_end, int flags) {
  return coop_rollout_in(&coop_thread_cache, s0, v, pm, pc, pk, h, n_steps, S_out, G_out, gmin, s_end, flags);
}

/* The bisection RG's update (search.c) with the compiled rollout as its check: n_steps steps from s,
   rollout_flags coop_rollout_in's bits 1 and 4 (the terminal condition, its run-on).  v, memory
   (last_small, last_partial, last_hold) in and out, as coop_bisection_cb. */
int coop_bisection(const double* s, double* v, const double* target, const double* pm, const double* pc,
                   const double* pk, double h, int n_steps, int rollout_flags, int warm_start, int grid,
                   double tolerance, double min_step, int* memory, double* c_out, int* checks) {
  coop_rollout_check chk;
  chk.cache = &coop_thread_cache; chk.s = s; chk.pm = pm; chk.pc = pc; chk.pk = pk; chk.h = h;
  chk.n_steps = n_steps; chk.flags = rollout_flags & 18; chk.steps = 0;
  coop_bis_memory m;
  int status;
  m.last_small = memory[0]; m.last_partial = memory[1]; m.last_hold = memory[2];
  status = coop_bisection_update(coop_rollout_check_fn, &chk, COOP_NREF, v, target, warm_start, grid, tolerance,
                                 min_step, &m, 0.5, c_out, checks);
  memory[0] = m.last_small; memory[1] = m.last_partial; memory[2] = m.last_hold;
  return status;
}

/* The trajectory ERG's update (trajectory.c) with the compiled rollout as its check (flags as for
   coop_bisection).  nav and io (delta, backoff in and out) as coop_trajectory_cb; returns 1 accepted, 0 held. */
int coop_trajectory(const double* s, double* v, const double* target, const double* pm, const double* pc,
                    const double* pk, double h, int n_steps, int rollout_flags, const double* nav, double period,
                    double kappa, double* io) {
  coop_rollout_check chk;
  chk.cache = &coop_thread_cache; chk.s = s; chk.pm = pm; chk.pc = pc; chk.pk = pk; chk.h = h;
  chk.n_steps = n_steps; chk.flags = rollout_flags & 18; chk.steps = 0;
  coop_nav n;
  if (coop_nav_from(nav, &n) < 0) return -3;  /* m or nrows beyond coop_nav */
  return coop_trajectory_update(coop_rollout_check_fn, &chk, v, target, &n, period, kappa, io, io + 1);
}

#ifdef COOP_TEST_BUILD
/* For the tests: the levels the calling thread's nonlinear checks have halved since the last call. */
long coop_cert_shrinks(void) {
  long n = coop_thread_cache.halved;
  coop_thread_cache.halved = 0;
  return n;
}

/* For the tests: the certificates the calling thread set up with A'P + PA = -I, the modal P having
   failed (certificate.c, coop_modal_lyapunov), since the last call. */
long coop_cert_fallbacks(void) {
  long n = coop_thread_cache.fallbacks;
  coop_thread_cache.fallbacks = 0;
  return n;
}

#if COOP_CERTIFIES
/* For the tests: modal.c's decomposition of the real n x n A (row-major) with V's columns of unit norm in
   e_i / scale_i; lam (n) and V, W (n x n, row-major) as (re, im) pairs.  Its return value. */
int coop_modal_decompose(const double* A, int n, const double* scale, double* lam, double* V, double* W) {
  coop_cx l[COOP_MODAL_N], v[COOP_MODAL_N * COOP_MODAL_N], w[COOP_MODAL_N * COOP_MODAL_N];
  int i, ok = coop_modal(A, n, scale, l, v, w);
  for (i = 0; ok && i < n; ++i) { lam[2 * i] = l[i].re; lam[2 * i + 1] = l[i].im; }
  for (i = 0; ok && i < n * n; ++i) {
    V[2 * i] = v[i].re; V[2 * i + 1] = v[i].im;
    W[2 * i] = w[i].re; W[2 * i + 1] = w[i].im;
  }
  return ok;
}
#endif

#if COOP_CERTIFIES
/* For the tests: the certificate of v set up whole (no cache, its nonlinear checks run), from the guess or
   else from the state s; identity_q: with P from A'P + PA = -I (the fallback) instead of the modal P.
   out: the status (1 certified, -1 not, 0 Newton failed), whether P is the modal one, c*, xbar (COOP_NS),
   then P (COOP_CN x COOP_CN, row-major): 3 + COOP_NS + COOP_CN^2 doubles. */
void coop_cert_describe(const double* s, const double* v, const double* pm, const double* pc, const double* pk,
                        int identity_q, double* out) {
  coop_cert c;
  int status;
  memset(&c, 0, sizeof(c));
  c.lazy = 0;
  c.level_scale = 1.0;
  c.identity_q = identity_q;
  status = coop_cert_setup(&coop_thread_cache, &c, s, v, pm, pc, pk);
  out[0] = status;
  out[1] = c.modal;
  out[2] = c.c_star;
  memcpy(out + 3, c.xbar, sizeof(c.xbar));
  memcpy(out + 3 + COOP_NS, c.P, sizeof(c.P));
}
#endif

/* For the tests: empties the calling thread's cache, and returns the hits it had counted. */
long coop_cert_cache_clear(void) {
  long hits = coop_thread_cache.hits;
  coop_thread_cache.n = coop_thread_cache.next = 0;
  coop_thread_cache.hits = 0;
  return hits;
}
#endif
