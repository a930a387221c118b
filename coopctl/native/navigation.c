/* navigation.c -- the explicit reference governor's navigation field and step clip over m references,
 * and Python's math.hypot that both use.  Uses no other file.  Joined before erg.c (see step.c); also the
 * C export's (coopgov_model.c, for its trajectory ERG): the export's rules (see step.c).
 *
 * The steady-state admissible set of the references is a polytope of unit rows a_i' v <= b_i
 * (coop_nav); the rod's is its alpha interval and, when finite, its x bounds (coop_nav_interval).  The
 * same arithmetic in the same order as the Python oracle (tests/oracles/erg.py), with CPython's hypot,
 * so the export's trajectory ERG is bit-identical to the library's, and the library's Lyapunov update
 * (erg.c) takes the same norms as its Python reference. */
#include <float.h>

#define COOP_NAV_MAX_REF 8    /* the most references a navigation field takes */
#define COOP_NAV_MAX_ROWS 64  /* the most rows of its polytope */

/* The navigation field's constants: m references, eta, the repulsion's influence and static margin (in
   the references' units), and the polytope's nrows rows, row i at rows + i (m + 1): a_i (m, unit norm),
   then b_i. */
typedef struct {
  int m, nrows;
  double eta, influence, static_margin;
  double rows[COOP_NAV_MAX_ROWS * (COOP_NAV_MAX_REF + 1)];
} coop_nav;

/* CPython 3.11's math.hypot for two finite arguments (Modules/mathmodule.c, vector_norm):
   lossless scaling, Veltkamp-Dekker squaring, Neumaier summation and a differential
   correction of the square root.  The C library's hypot differs from it in the last bit
   for about 0.2 % of arguments, which would break bit identity. */
static double coop_vector_norm(double* vec, int n, double max) {
  const double T27 = 134217729.0;  /* ldexp(1.0, 27) + 1.0 */
  double x, scale, oldcsum, csum = 1.0, frac = 0.0, t, hi, lo, h;
  int max_e, i;
  if (max == 0.0) return max;
  frexp(max, &max_e);
  if (max_e < -1023) {  /* subnormals: ldexp(1.0, -max_e) would overflow */
    for (i = 0; i < n; ++i) vec[i] /= DBL_MIN;
    return DBL_MIN * coop_vector_norm(vec, n, max / DBL_MIN);
  }
  scale = ldexp(1.0, -max_e);
  for (i = 0; i < n; ++i) {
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

/* Python's math.hypot(*x) of n <= COOP_NAV_MAX_REF values (math_hypot: inf before nan, n <= 1 the
   absolute value) */
static double coop_py_norm(const double* x, int n) {
  double vec[COOP_NAV_MAX_REF], max = 0.0;
  int i, found_nan = 0;
  for (i = 0; i < n; ++i) {
    vec[i] = fabs(x[i]);
    found_nan |= isnan(vec[i]);
    if (vec[i] > max) max = vec[i];
  }
  if (isinf(max)) return max;
  if (found_nan) return NAN;
  if (max == 0.0 || n <= 1) return max;
  return coop_vector_norm(vec, n, max);
}

static double coop_py_hypot(double a, double b) {
  double x[2];
  x[0] = a; x[1] = b;
  return coop_py_norm(x, 2);
}

/* rho(t, v) = the attraction towards t, smoothed within eta, plus the repulsion from each row of the
   polytope, linear from 0 at infl from it to 1 at sm, along -a_i.  Python's max(x, 0.0) is
   (0.0 > x ? 0.0 : x), max(h, eta) (eta > h ? eta : h).  Each component's repulsion is summed apart and
   then added to its attraction. */
static double coop_ramp(double x) { return (0.0 > x) ? 0.0 : x; }

static void coop_navigation_n(const coop_nav* nav, const double* t, const double* v, double* rho) {
  double d[COOP_NAV_MAX_REF], rep[COOP_NAV_MAX_REF], scale, span = nav->influence - nav->static_margin;
  double infl = nav->influence, av, b, push;
  int m = nav->m, i, k;
  for (k = 0; k < m; ++k) { d[k] = t[k] - v[k]; rep[k] = 0.0; }
  scale = coop_py_norm(d, m);
  if (nav->eta > scale) scale = nav->eta;
  for (i = 0; i < nav->nrows; ++i) {
    const double* a = nav->rows + (size_t)i * (m + 1);
    b = a[m];
    av = 0.0;
    for (k = 0; k < m; ++k) av += a[k] * v[k];
    push = coop_ramp((infl - (b - av)) / span);
    for (k = 0; k < m; ++k) rep[k] += -a[k] * push;
  }
  for (k = 0; k < m; ++k) rho[k] = d[k] / scale + rep[k];
}

/* the candidate v + step, or the target itself where the step would overshoot it along the attraction
   direction */
static void coop_clip_step_n(int m, const double* v, const double* step, const double* t, double* cand) {
  double d[COOP_NAV_MAX_REF], dist, dot = 0.0;
  int k;
  for (k = 0; k < m; ++k) { d[k] = t[k] - v[k]; dot += step[k] * d[k]; }
  dist = coop_py_norm(d, m);
  if (coop_py_norm(step, m) > dist && dist > 0 && dot > 0) { for (k = 0; k < m; ++k) cand[k] = t[k]; }
  else { for (k = 0; k < m; ++k) cand[k] = v[k] + step[k]; }
}

/* the rod's field (x, alpha): its steady alpha interval [alo, ahi] and, when x_bounds, its x bounds */
static void coop_nav_interval(coop_nav* nav, double eta, double infl, double sm, double alo, double ahi,
                              int x_bounds, double xlo, double xhi) {
  static const double unit[4][2] = {{0.0, -1.0}, {0.0, 1.0}, {-1.0, 0.0}, {1.0, 0.0}};
  double b[4];
  int i;
  b[0] = -alo; b[1] = ahi; b[2] = -xlo; b[3] = xhi;
  nav->m = 2; nav->nrows = x_bounds ? 4 : 2;
  nav->eta = eta; nav->influence = infl; nav->static_margin = sm;
  for (i = 0; i < nav->nrows; ++i) {
    nav->rows[3 * i] = unit[i][0]; nav->rows[3 * i + 1] = unit[i][1]; nav->rows[3 * i + 2] = b[i];
  }
}
