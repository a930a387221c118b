/* trajectory.c -- the trajectory ERG's update (coop_trajectory_update): the one update, over any check.
 *
 * Uses navigation.c (the navigation field and the clip) and search.c (coop_check_fn); nothing of the
 * plant.  The same text in the library (entry.c: coop_trajectory_cb, with the check a Python callback
 * running the context's prediction, robust or sampled) and in the C export (coopgov.c, with the
 * export's rollout as the check): the export's rules (see step.c).  tests/oracles/erg.py is its Python
 * oracle; governors/erg.py documents it for the user.
 *
 * The navigation field's constants and polytope: coop_nav (navigation.c), over its m references.
 * The candidate is v + k rho(target, v), k = period * backoff * delta, clipped at the target; it is
 * accepted when its prediction is admissible (the check: with the terminal condition, only if the
 * prediction enters its certified set), and then delta = kappa * (the prediction's smallest margin)
 * sizes the next step and the back-off doubles back towards 1; otherwise v is held and the back-off
 * halved.  One check per update. */

/* Returns 1 when the candidate was accepted (v, delta and backoff updated), 0 when v is held (backoff
   halved), COOP_BIS_ABORTED when the check aborted (nothing changed). */
static int coop_trajectory_update(coop_check_fn check, void* ctx, double* v, const double* target,
                                  const coop_nav* nav, double period, double kappa, double* delta,
                                  double* backoff) {
  double rho[COOP_NAV_MAX_REF], step[COOP_NAV_MAX_REF], cand[COOP_NAV_MAX_REF], k = period * *backoff * *delta;
  double g = 0.0;
  int ok, i, m = nav->m;
  coop_navigation_n(nav, target, v, rho);
  for (i = 0; i < m; ++i) step[i] = k * rho[i];
  coop_clip_step_n(m, v, step, target, cand);
  ok = check(ctx, cand, &g);
  if (ok < 0) return COOP_BIS_ABORTED;
  if (ok) {
    for (i = 0; i < m; ++i) v[i] = cand[i];
    *delta = kappa * g;
    *backoff = 2.0 * *backoff < 1.0 ? 2.0 * *backoff : 1.0;   /* Python's min(1.0, 2 b) */
    return 1;
  }
  *backoff *= 0.5;
  return 0;
}
