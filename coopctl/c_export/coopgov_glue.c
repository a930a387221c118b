
/* ---- the export's entry points into the shared algorithms above ---------------------------------
 * (coopgov_model.c ends here: what precedes is coopctl's own text, CasADi's functions as coopctl
 * compiles them and coopctl/native's step.c, certificate.c, rollout.c and search.c unchanged; these
 * functions only pass the state's table and certificate cache in.) */

/* the state's cache buffer holds the shared certificate cache (a negative array size otherwise) */
typedef char coopgov_cache_fits[sizeof(coop_cert_cache) <= sizeof(((coopgov_state*)0)->cert_cache) ? 1 : -1];

static coop_cert_cache* coopgov_cache(coopgov_state* st) { return (coop_cert_cache*)(void*)st->cert_cache; }

int coopgov_model_step(const double** arg, double** res, long long int* iw, double* w) {
  return coop_step(arg, res, iw, w, 0);
}

int coopgov_native_rollout(coopgov_state* st, const double* s0, const double* v, int flags, double* gmin) {
  const coopgov_table* p = st->table;
  double s_end[COOP_NS];
  return coop_rollout_in(coopgov_cache(st), s0, v, p->pm, p->pc, p->pk, p->h, p->horizon_steps, 0, 0, gmin, s_end,
                         flags);
}

int coopgov_native_bisection(coopgov_state* st, const double* s, const double* target, int flags, double* c_out,
                             int* rollouts) {
  const coopgov_table* p = st->table;
  return coop_bisection_in(coopgov_cache(st), s, st->v, target, p->pm, p->pc, p->pk, p->h, p->horizon_steps, flags,
                           p->grid, p->tolerance, p->min_step, c_out, rollouts);
}

int coopgov_native_at_rest(coopgov_state* st, const double* s, const double* v) {
  const coopgov_table* p = st->table;
  double fst[COOP_NS + 2];
  int i;
  coop_first_stage(s, v, p->pm, p->pc, fst);
  for (i = 0; i < COOP_NS; ++i) if (!(fabs(fst[i]) <= p->at_rest_tol)) return 0;
  return 1;
}

void coopgov_native_erg_candidate(coopgov_state* st, const double* target, double k, double* cand) {
  const coopgov_table* p = st->table;
  double rho[2];
  coop_navigation(target[0], target[1], st->v[0], st->v[1], p->eta, p->influence, p->static_margin, p->alpha_lo,
                  p->alpha_hi, p->x_bounds, p->x_lo, p->x_hi, rho);
  coop_clip_step(st->v[0], st->v[1], k * rho[0], k * rho[1], target[0], target[1], cand);
}

/* exported for tests: coopgov_py_hypot(a, b) == math.hypot(a, b) */
double coopgov_py_hypot(double a, double b) { return coop_py_hypot(a, b); }
