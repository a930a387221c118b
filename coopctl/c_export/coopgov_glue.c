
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

/* the check of the shared searches (search.c, trajectory.c): the rollout over the table's horizon, with the
   terminal condition when the table has it (run on past entry when early_termination = false) */
static void coopgov_check(coopgov_state* st, const double* s, coop_rollout_check* chk) {
  const coopgov_table* p = st->table;
  chk->cache = coopgov_cache(st); chk->s = s; chk->pm = p->pm; chk->pc = p->pc; chk->pk = p->pk; chk->h = p->h;
  chk->n_steps = p->horizon_steps; chk->steps = 0;
  chk->flags = (p->terminal ? 2 : 0) | (p->terminal && p->run_on ? 16 : 0);
}

int coopgov_native_bisection(coopgov_state* st, const double* s, const double* target, double* c_out,
                             int* rollouts, long* steps) {
  const coopgov_table* p = st->table;
  coop_rollout_check chk;
  coop_bis_memory m;
  int outcome;
  coopgov_check(st, s, &chk);
  m.last_small = st->last_small; m.last_partial = st->last_partial; m.last_hold = st->last_hold;
  outcome = coop_bisection_update(coop_rollout_check_fn, &chk, COOP_NREF, st->v, target, p->warm_start, p->grid,
                                  p->tolerance, p->min_step, &m, 0.5, c_out, rollouts);
  st->last_small = m.last_small; st->last_partial = m.last_partial; st->last_hold = m.last_hold;
  *steps = chk.steps;
  return outcome;
}

int coopgov_native_trajectory(coopgov_state* st, const double* s, const double* target, long* steps) {
  const coopgov_table* p = st->table;
  coop_rollout_check chk;
  coop_nav nav;
  int accepted;
  coopgov_check(st, s, &chk);
  coop_nav_interval(&nav, p->eta, p->influence, p->static_margin, p->alpha_lo, p->alpha_hi, p->x_bounds, p->x_lo,
                    p->x_hi);
  accepted = coop_trajectory_update(coop_rollout_check_fn, &chk, st->v, target, &nav, p->period, p->kappa,
                                    &st->delta, &st->backoff);
  *steps = chk.steps;
  return accepted;
}

int coopgov_native_at_rest(coopgov_state* st, const double* s, const double* v) {
  const coopgov_table* p = st->table;
  double fst[COOP_NS + 2];
  int i;
  coop_first_stage(s, v, p->pm, p->pc, fst);
  for (i = 0; i < COOP_NS; ++i) if (!(fabs(fst[i]) <= p->at_rest_tol)) return 0;
  return 1;
}

/* exported for tests: coopgov_py_hypot(a, b) == math.hypot(a, b) */
double coopgov_py_hypot(double a, double b) { return coop_py_hypot(a, b); }
