/* trajectory.c -- the trajectory ERG's update (coop_trajectory_update): the one update, over any check.
 *
 * Uses navigation.c (the navigation field and the clip) and search.c (coop_check_fn); nothing of the
 * plant.  The same text in the library (entry.c: coop_trajectory_cb, with the check a Python callback
 * running the context's prediction, robust or sampled) and in the C export (coopgov.c, with the
 * export's rollout as the check): the export's rules (see step.c).  tests/oracles/erg.py is its Python
 * oracle; governors/erg.py documents it for the user.
 *
 * The candidate is v + k rho(target, v), k = period * backoff * delta, clipped at the target; it is
 * accepted when its prediction is admissible (the check: with the terminal condition, only if the
 * prediction enters its certified set), and then delta = kappa * (the prediction's smallest margin)
 * sizes the next step and the back-off doubles back towards 1; otherwise v is held and the back-off
 * halved.  One check per update. */

/* The navigation field's constants (ExplicitRG): eta, the repulsion's influence and static margin
   [rad], the steady-state admissible alpha interval [alpha_lo, alpha_hi] [rad], and the x bounds
   [x_lo, x_hi] [m] when x_bounds. */
typedef struct {
  double eta, influence, static_margin, alpha_lo, alpha_hi, x_lo, x_hi;
  int x_bounds;
} coop_nav;

/* Returns 1 when the candidate was accepted (v, delta and backoff updated), 0 when v is held (backoff
   halved), COOP_BIS_ABORTED when the check aborted (nothing changed). */
static int coop_trajectory_update(coop_check_fn check, void* ctx, double* v, const double* target,
                                  const coop_nav* nav, double period, double kappa, double* delta,
                                  double* backoff) {
  double rho[2], cand[2], k = period * *backoff * *delta, g = 0.0;
  int ok;
  coop_navigation(target[0], target[1], v[0], v[1], nav->eta, nav->influence, nav->static_margin, nav->alpha_lo,
                  nav->alpha_hi, nav->x_bounds, nav->x_lo, nav->x_hi, rho);
  coop_clip_step(v[0], v[1], k * rho[0], k * rho[1], target[0], target[1], cand);
  ok = check(ctx, cand, &g);
  if (ok < 0) return COOP_BIS_ABORTED;
  if (ok) {
    v[0] = cand[0]; v[1] = cand[1];
    *delta = kappa * g;
    *backoff = 2.0 * *backoff < 1.0 ? 2.0 * *backoff : 1.0;   /* Python's min(1.0, 2 b) */
    return 1;
  }
  *backoff *= 0.5;
  return 0;
}
