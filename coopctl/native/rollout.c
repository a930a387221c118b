/* rollout.c -- coop_rollout: a whole prediction with the reference held, the terminal condition
 * (the certificate of certificate.c) included.  Uses step.c and certificate.c; ensemble.c and
 * search.c call it.  Joined after certificate.c (see step.c). */

/* COOP_CERT_FIRST, the first step at which the certificate is set up, is generated from
   coopctl.kernel.CERT_FIRST_STEPS (the configuration refuses horizons it leaves no step to enter in) */
#define COOP_CERT_RETRY 100   /* steps between set-up attempts after a failure */

/* Runs n_steps steps from s0 with the reference v held.  Writes the states
   and margins of every step when S_out / G_out are not NULL, the running
   minimum of the margins (the start included) into gmin, the last state
   into s_end.  flags: bit 0 (stop on violation) stops after the first step
   with a negative margin; bit 1 (terminal condition) makes the verdict need
   the prediction to enter the certified invariant set of v (the ellipsoid above)
   within the n_steps: it stops at entry (the margins of the steps not run are
   then not in gmin: the set keeps them), and a prediction that never enters is
   inadmissible, every entry of gmin at most COOP_NOT_ENTERED (< 0); without S_out
   and for loops without integral action only (the certificate leaves the integral
   state out: with k_i > 0 the finite-horizon verdict stays); bit 4 (with bit 1)
   runs on to n_steps after entry, the margins after it checked too (the
   early_termination = false cross-check: the same verdict when the certificate
   is right); in the test build only (COOP_TEST_BUILD, see certificate.c; ignored
   otherwise), bit 2 sets certificates up whole, their nonlinear checks included,
   without the cache, the box's wait and the bounding-box shortcut, which must
   change nothing, and bit 3 starts the nonlinear checks at 16 times the
   first-order level (cached apart), so that they halve it (four times, where the
   level itself passes), which no certificate of the tests' distributions
   otherwise does.  cache: the certificates' cache (certificate.c), caller-owned.  Returns the number
   of steps taken.  (The library's entry point coop_rollout, library.c, passes its thread's cache.) */
#define COOP_NOT_ENTERED (-1e-300)
static int coop_rollout_in(coop_cert_cache* cache, const double* s0, const double* v, const double* pm,
                           const double* pc, const double* pk, double h, int n_steps, double* S_out,
                           double* G_out, double* gmin, double* s_end, int flags) {
  /* two buffers each for the state and the first stage, swapped after every step rather than copied */
  double sb[2][COOP_NS], fb[2][COOP_NS + 2], g[COOP_NG], g0[COOP_NG], q[COOP_NQ], x;
  double *s = sb[0], *sn = sb[1], *fst = fb[0], *fst_next = fb[1], *t;
  double key[COOP_KEY];
  int status, k, i, violated, stop_on_violation = flags & 1, certify = COOP_CERTIFIES && (flags & 2) && !S_out && COOP_NO_INTEGRAL(pc);
  int terminal = certify, run_on = flags & 16, entered = 0;
  /* (the certificate leaves the integral state out: only for loops without integral action; COOP_CERTIFIES 0,
     a plant without a certificate: never, whatever the flags) */
  coop_cert cert;
  cert.ready = 0;
  cert.pending = 0;
  cert.checked = 0;
#ifdef COOP_TEST_BUILD
  cert.lazy = !(flags & 4);
  cert.level_scale = (flags & 8) ? 16.0 : 1.0;
  cert.identity_q = 0;
#endif
  cert.tried_at = -COOP_CERT_RETRY;
  memcpy(s, s0, COOP_NS * sizeof(double));
  for (i = 0; i < COOP_NG; ++i) gmin[i] = 1e300;
  if (n_steps > 0) {
    /* margins at the start: a new reference can make signals such as f_t jump */
    coop_margins_at(s, v, pm, pc, pk, g0);
    coop_nan_low(g0);
    for (i = 0; i < COOP_NG; ++i) {
      if (g0[i] < gmin[i]) gmin[i] = g0[i];
      if (g0[i] < 0) certify = 0;  /* rejected already: run as without the certificate */
    }
    coop_first_stage(s, v, pm, pc, fst);
    coop_step_constants(v, pm, pc, pk, h, q);
  }
  for (k = 0; k < n_steps; ++k) {
    coop_advance_fsal(s, v, pm, pc, pk, h, q, sn, g, fst, fst_next);
    t = s; s = sn; sn = t;
    t = fst; fst = fst_next; fst_next = t;
    violated = 0;
    for (i = 0; i < COOP_NG; ++i) {
      x = g[i];
      if (x != x) g[i] = x = -1e300;   /* as coop_nan_low */
      if (x < gmin[i]) gmin[i] = x;
      if (x < 0) violated = 1;
    }
    if (S_out) memcpy(S_out + (size_t)k * COOP_NS, s, COOP_NS * sizeof(double));
    if (G_out) memcpy(G_out + (size_t)k * COOP_NG, g, sizeof(g));
    if (violated && stop_on_violation) { ++k; break; }
    if (certify && !entered && !violated && k + 1 >= COOP_CERT_FIRST && k + 1 < n_steps) {
      if (!cert.ready && !cert.pending && k - cert.tried_at >= COOP_CERT_RETRY) {
        cert.tried_at = coop_cert_setup(cache, &cert, s, v, pm, pc, pk) < 0 ? n_steps : k;
      }
      if (cert.pending && coop_cert_in_box(&cert, s) && coop_cert_finish(cache, &cert, v, pm, pc, pk) < 0)
        cert.tried_at = n_steps;
      if (cert.ready && coop_cert_holds(&cert, s)) {
        if (cert.checked) {
          entered = 1;
          if (!run_on) { ++k; break; }
          continue;
        }
        /* first time inside: the nonlinear checks now (the level they pass at may be lower) */
        status = coop_cert_verify(cache, &cert, v, pm, pc, pk);
        if (cert.from_guess && COOP_CERT_LAZY(&cert)) {
          coop_cert_key(key, &cert, v, pm, pc, pk);
          coop_cert_store(cache, key, status, &cert);
        }
        if (status < 0) cert.tried_at = n_steps;
        else if (coop_cert_holds(&cert, s)) {
          entered = 1;
          if (!run_on) { ++k; break; }
        }
      }
    }
  }
  if (terminal && !entered)  /* never entered its certified set: inadmissible, whatever its margins */
    for (i = 0; i < COOP_NG; ++i) if (gmin[i] > COOP_NOT_ENTERED) gmin[i] = COOP_NOT_ENTERED;
  memcpy(s_end, s, COOP_NS * sizeof(double));
  return k;
}

/* The check of a candidate reference by the rollout (search.c's coop_check_fn, ctx a coop_rollout_check):
   n_steps steps from s with cand held, stopped at the first violation, with the terminal condition and
   its run-on as flags ask (coop_rollout_in's bits 1 and 4); admissible when every running minimum is
   >= 0 (RolloutResult.admissible).  Sums the steps run; min_margin, when asked, the smallest margin. */
typedef struct {
  coop_cert_cache* cache;
  const double *s, *pm, *pc, *pk;
  double h;
  int n_steps, flags;
  long steps;
} coop_rollout_check;

static int coop_rollout_check_fn(void* ctx, const double* cand, double* min_margin) {
  coop_rollout_check* c = (coop_rollout_check*)ctx;
  double gmin[COOP_NG], s_end[COOP_NS], m;
  int i, ok = 1;
  c->steps += coop_rollout_in(c->cache, c->s, cand, c->pm, c->pc, c->pk, c->h, c->n_steps, 0, 0, gmin, s_end,
                              1 | c->flags);
  m = gmin[0];
  for (i = 0; i < COOP_NG; ++i) {
    if (!(gmin[i] >= 0.0)) ok = 0;
    if (gmin[i] < m) m = gmin[i];   /* numpy's min: gmin holds no NaN (the rollout makes them -1e300) */
  }
  if (min_margin) *min_margin = m;
  return ok;
}
