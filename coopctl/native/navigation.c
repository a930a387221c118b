/* navigation.c -- the explicit reference governor's navigation field and step clip, and Python's
 * math.hypot that both use.  Uses no other file.  Joined before erg.c (see step.c); also the C export's
 * (coopgov_model.c, for its trajectory ERG): the export's rules (see step.c).
 *
 * The same arithmetic in the same order as governors/erg.py (ExplicitRG._navigation, _clip_step), with
 * CPython's hypot, so the export's trajectory ERG is bit-identical to the Python governor's, and the
 * library's Lyapunov update (erg.c) takes the same norms as its Python reference. */
#include <float.h>

/* CPython 3.11's math.hypot for two finite arguments (Modules/mathmodule.c, vector_norm):
   lossless scaling, Veltkamp-Dekker squaring, Neumaier summation and a differential
   correction of the square root.  The C library's hypot differs from it in the last bit
   for about 0.2 % of arguments, which would break bit identity. */
static double coop_vector_norm(double* vec, double max) {
  const double T27 = 134217729.0;  /* ldexp(1.0, 27) + 1.0 */
  double x, scale, oldcsum, csum = 1.0, frac = 0.0, t, hi, lo, h;
  int max_e, i;
  if (max == 0.0) return max;
  frexp(max, &max_e);
  if (max_e < -1023) {  /* subnormals: ldexp(1.0, -max_e) would overflow */
    for (i = 0; i < 2; ++i) vec[i] /= DBL_MIN;
    return DBL_MIN * coop_vector_norm(vec, max / DBL_MIN);
  }
  scale = ldexp(1.0, -max_e);
  for (i = 0; i < 2; ++i) {
    x = vec[i];
    x *= scale;
    t = x * T27;
    hi = t - (t - x);
    lo = x - hi;
    x = hi * hi;
    oldcsum = csum; csum += x; frac += (oldcsum - csum) + x;
    x = 2.0 * hi * lo;
    oldcsum = csum; csum += x; frac += (oldcsum - csum) + x;
    frac += lo * lo;
  }
  h = sqrt(csum - 1.0 + frac);
  x = h;
  t = x * T27;
  hi = t - (t - x);
  lo = x - hi;
  x = -hi * hi;
  oldcsum = csum; csum += x; frac += (oldcsum - csum) + x;
  x = -2.0 * hi * lo;
  oldcsum = csum; csum += x; frac += (oldcsum - csum) + x;
  x = -lo * lo;
  oldcsum = csum; csum += x; frac += (oldcsum - csum) + x;
  x = csum - 1.0 + frac;
  return (h + x / (2.0 * h)) / scale;
}

static double coop_py_hypot(double a, double b) {
  double vec[2], max;
  vec[0] = fabs(a);
  vec[1] = fabs(b);
  max = vec[0] > vec[1] ? vec[0] : vec[1];
  if (isinf(vec[0]) || isinf(vec[1])) return HUGE_VAL;
  if (isnan(vec[0]) || isnan(vec[1])) return vec[0] + vec[1];
  return coop_vector_norm(vec, max);
}

/* ExplicitRG._navigation: rho(r, v) = the attraction towards (tx, ta), smoothed within eta, plus the
   repulsion from the alpha bounds [alo, ahi] (and the x bounds [xlo, xhi] when x_bounds), linear from 0 at
   infl from a bound to 1 at sm.  Python's max(x, 0.0) is (0.0 > x ? 0.0 : x), max(h, eta) (eta > h ? eta : h). */
static double coop_ramp(double x) { return (0.0 > x) ? 0.0 : x; }

static void coop_navigation(double tx, double ta, double vx, double va, double eta, double infl, double sm,
                            double alo, double ahi, int x_bounds, double xlo, double xhi, double* rho) {
  double dx = tx - vx, da = ta - va, scale, rx, ra, span;
  scale = coop_py_hypot(dx, da);
  if (eta > scale) scale = eta;
  rx = dx / scale; ra = da / scale;
  span = infl - sm;
  ra += coop_ramp((infl - (va - alo)) / span) - coop_ramp((infl - (ahi - va)) / span);
  if (x_bounds) rx += coop_ramp((infl - (vx - xlo)) / span) - coop_ramp((infl - (xhi - vx)) / span);
  rho[0] = rx;
  rho[1] = ra;
}

/* ExplicitRG._clip_step: the candidate v + step, or the target itself where the step would overshoot it
   along the attraction direction */
static void coop_clip_step(double vx, double va, double sx, double sa, double tx, double ta, double* cand) {
  double dx = tx - vx, da = ta - va, dist = coop_py_hypot(dx, da);
  if (coop_py_hypot(sx, sa) > dist && dist > 0 && sx * dx + sa * da > 0) { cand[0] = tx; cand[1] = ta; }
  else { cand[0] = vx + sx; cand[1] = va + sa; }
}
