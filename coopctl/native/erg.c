/* erg.c -- the Lyapunov ERG's update (coop_lyapunov_update) and its dynamic safety margin.  Uses
 * navigation.c (the navigation field, the clip, Python's hypot).  Joined after navigation.c (see step.c). */

/* the rod's field and clip (navigation.c) in its two coordinates (x, alpha) */
static void coop_navigation(double tx, double ta, double vx, double va, double eta, double infl, double sm,
                            double alo, double ahi, int x_bounds, double xlo, double xhi, double* rho) {
  coop_nav nav;
  double t[2], v[2];
  t[0] = tx; t[1] = ta; v[0] = vx; v[1] = va;
  coop_nav_interval(&nav, eta, infl, sm, alo, ahi, x_bounds, xlo, xhi);
  coop_navigation_n(&nav, t, v, rho);
}

static void coop_clip_step(double vx, double va, double sx, double sa, double tx, double ta, double* cand) {
  double v[2], step[2], t[2];
  v[0] = vx; v[1] = va; step[0] = sx; step[1] = sa; t[0] = tx; t[1] = ta;
  coop_clip_step_n(2, v, step, t, cand);
}

/* The Lyapunov ERG's update (its Python oracle: tests/oracles/erg.py, LyapunovOracle; the same arithmetic
 * in the same order, Python's hypot included; equal to rounding, since these sums and numpy's BLAS
 * products may differ in the last bit).
 * n states, G grid points; cells holds per cell j (G - 1 of them), COOP_ERG_STRIDE(n) values:
 * s_bar_j (n), [P_j; dP_j] row-major (2 n x n), the slope d_j with d_j[0] = 0 (n), and the constants
 * (d'P_j d, P_j[0][0], (P_j d)[0], d'dP_j d, dP_j[0][0], (dP_j d)[0]).
 * opt: kappa, attraction_smoothing, influence, static_margin, alpha_lo, alpha_hi, x_lo, x_hi, period.
 * io: in vx, va, target x, target alpha, backoff; out the new vx, va, backoff, and the DSM at the old v.
 * Returns 1 when a candidate was accepted, 0 when v is held. */
#define COOP_ERG_STRIDE(n) ((n) + 2 * (n) * (n) + (n) + 6)

static double coop_erg_delta(int n, int G, const double* grid, const double* Gamma, const double* gbar,
                             const double* cells, double kappa, const double* s, double vx, double va) {
  double a = (grid[0] > va) ? grid[0] : va, w, ww, e0, c[12], V, VP, VdP, Gam, gb, lo_g, f[16], acc, acc2;
  const double *cell, *sb, *M, *d, *k;
  int lo = 0, hi = G, mid, j, r, i;
  if (grid[G - 1] < a) a = grid[G - 1];
  while (lo < hi) {                       /* bisect_right */
    mid = (lo + hi) / 2;
    if (a < grid[mid]) hi = mid; else lo = mid + 1;
  }
  j = lo - 1;
  if (j < 0) j = 0;
  if (j > G - 2) j = G - 2;
  w = (a - grid[j]) / (grid[j + 1] - grid[j]);
  cell = cells + (size_t)j * COOP_ERG_STRIDE(n);
  sb = cell; M = cell + n; d = M + 2 * n * n; k = d + n;
  f[0] = 0.0;
  for (i = 1; i < n; ++i) f[i] = s[i] - sb[i];
  for (r = 0; r < 2; ++r) {               /* r = 0: P_j, r = 1: dP_j */
    double y0 = 0.0;
    acc = 0.0; acc2 = 0.0;
    for (i = 0; i < n; ++i) {
      const double* row = M + (size_t)(r * n + i) * n;
      double yi = 0.0;
      int m;
      for (m = 0; m < n; ++m) yi += row[m] * f[m];
      if (i == 0) y0 = yi;
      acc += yi * f[i];
      acc2 += yi * d[i];
    }
    c[6 * r + 0] = acc; c[6 * r + 1] = acc2; c[6 * r + 2] = y0;
    c[6 * r + 3] = k[3 * r + 0]; c[6 * r + 4] = k[3 * r + 1]; c[6 * r + 5] = k[3 * r + 2];
  }
  e0 = s[0] - vx;
  ww = w * w;
  VP = c[0] - 2.0 * w * c[1] + ww * c[3] + 2.0 * e0 * (c[2] - w * c[5]) + e0 * e0 * c[4];
  VdP = c[6] - 2.0 * w * c[7] + ww * c[9] + 2.0 * e0 * (c[8] - w * c[11]) + e0 * e0 * c[10];
  V = VP + w * VdP;
  Gam = Gamma[j] + w * (Gamma[j + 1] - Gamma[j]);
  gb = gbar[j] + w * (gbar[j + 1] - gbar[j]);
  lo_g = Gam - V;
  if (0.0 > lo_g) lo_g = 0.0;
  return kappa * gb * lo_g / Gam;
}

int coop_lyapunov_update(int n, int G, const double* grid, const double* Gamma, const double* gbar,
                         const double* cells, const double* opt, const double* s, double* io) {
  double kappa = opt[0], eta = opt[1], infl = opt[2], sm = opt[3], lo = opt[4], hi = opt[5];
  double xlo = opt[6], xhi = opt[7], period = opt[8];
  double vx = io[0], va = io[1], tx = io[2], ta = io[3], backoff = io[4];
  double delta, rho[2], kk, sx, sa, cand[2];
  int it;
  if (n > 16) return -1;
  delta = coop_erg_delta(n, G, grid, Gamma, gbar, cells, kappa, s, vx, va);
  io[5] = delta;
  /* the navigation field (ExplicitRG._navigation, navigation.c) */
  coop_navigation(tx, ta, vx, va, eta, infl, sm, lo, hi, isfinite(xlo), xlo, xhi, rho);
  kk = period * delta * backoff;
  sx = kk * rho[0]; sa = kk * rho[1];
  for (it = 0; it < 12; ++it) {
    coop_clip_step(vx, va, sx, sa, tx, ta, cand);   /* (ExplicitRG._clip_step) */
    if (coop_erg_delta(n, G, grid, Gamma, gbar, cells, kappa, s, cand[0], cand[1]) > 0) {
      io[0] = cand[0]; io[1] = cand[1];
      io[4] = (2.0 * backoff < 1.0) ? 2.0 * backoff : 1.0;
      return 1;
    }
    sx = 0.5 * sx; sa = 0.5 * sa;
    backoff = (1e-4 > 0.5 * backoff) ? 1e-4 : 0.5 * backoff;
  }
  io[4] = backoff;
  return 0;
}
