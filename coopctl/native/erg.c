/* erg.c -- the Lyapunov ERG's update: its search over any dynamic safety margin (coop_lyapunov_search),
 * the rod's tabulated DSM (coop_lyapunov_update) and a linear loop's (coop_affine_delta, whose entry point
 * is entry.c's coop_lyapunov_affine_update).  Uses navigation.c (the navigation field, the clip, Python's
 * hypot).  Joined after navigation.c (see step.c). */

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

/* A dynamic safety margin Delta(v) at the caller's state (its tables in ctx). */
typedef double (*coop_dsm_fn)(const void* ctx, const double* v);

/* The Lyapunov ERG's search over any DSM, m references: the candidate v + b t_s Delta(v) rho(target, v)
 * (clipped at the target), its step halved until Delta(candidate) > 0, at most 12 times; the back-off b
 * doubles back towards 1 on success, halves (down to 1e-4) per failed try.  v (m) and *backoff in and
 * out; *delta_out is Delta at the old v.  Returns 1 when a candidate was accepted, 0 when v is held. */
static int coop_lyapunov_search(coop_dsm_fn dsm, const void* ctx, const coop_nav* nav, double period, double* v,
                                const double* target, double* backoff_io, double* delta_out) {
  double rho[COOP_NAV_MAX_REF], step[COOP_NAV_MAX_REF], cand[COOP_NAV_MAX_REF], delta, kk, backoff = *backoff_io;
  int it, k, m = nav->m;
  delta = dsm(ctx, v);
  *delta_out = delta;
  coop_navigation_n(nav, target, v, rho);
  kk = period * delta * backoff;
  for (k = 0; k < m; ++k) step[k] = kk * rho[k];
  for (it = 0; it < 12; ++it) {
    coop_clip_step_n(m, v, step, target, cand);
    if (dsm(ctx, cand) > 0) {
      for (k = 0; k < m; ++k) v[k] = cand[k];
      *backoff_io = (2.0 * backoff < 1.0) ? 2.0 * backoff : 1.0;
      return 1;
    }
    for (k = 0; k < m; ++k) step[k] = 0.5 * step[k];
    backoff = (1e-4 > 0.5 * backoff) ? 1e-4 : 0.5 * backoff;
  }
  *backoff_io = backoff;
  return 0;
}

/* the rod's tabulated DSM (coop_erg_delta) as a coop_dsm_fn */
typedef struct {
  int n, G;
  const double *grid, *Gamma, *gbar, *cells, *s;
  double kappa;
} coop_erg_tables;

static double coop_erg_tables_delta(const void* ctx, const double* v) {
  const coop_erg_tables* t = (const coop_erg_tables*)ctx;
  return coop_erg_delta(t->n, t->G, t->grid, t->Gamma, t->gbar, t->cells, t->kappa, t->s, v[0], v[1]);
}

int coop_lyapunov_update(int n, int G, const double* grid, const double* Gamma, const double* gbar,
                         const double* cells, const double* opt, const double* s, double* io) {
  coop_erg_tables t;
  coop_nav nav;
  double v[2], target[2];
  int accepted;
  if (n > 16) return -1;
  t.n = n; t.G = G; t.grid = grid; t.Gamma = Gamma; t.gbar = gbar; t.cells = cells; t.s = s; t.kappa = opt[0];
  /* the navigation field of the rod's alpha interval and x bounds (navigation.c) */
  coop_nav_interval(&nav, opt[1], opt[2], opt[3], opt[4], opt[5], isfinite(opt[6]), opt[6], opt[7]);
  v[0] = io[0]; v[1] = io[1]; target[0] = io[2]; target[1] = io[3];
  accepted = coop_lyapunov_search(coop_erg_tables_delta, &t, &nav, opt[8], v, target, io + 4, io + 5);
  io[0] = v[0]; io[1] = v[1];
  return accepted;
}

/* The Lyapunov DSM of a plant whose closed loop is linear (coopctl.plants.Plant.linear): one P (n x n) at
 * every reference, the steady state S v (S n x m), the ng enabled margins at the steady state affine,
 * c0 + D v (D ng x m), and w_i = Gs_i P^-1 Gs_i' (0 for a margin that does not depend on the state).
 * Delta(s, v) = kappa g_min(v) max(Gamma(v) - V, 0) / Gamma(v), V = (s - S v)' P (s - S v), Gamma(v) =
 * scale min_i g_i(v)^2 / w_i; 0 where a margin is not positive at the steady state of v. */
#define COOP_AFFINE_MAX_N 32

typedef struct {
  int n, m, ng;
  const double *P, *S, *D, *c0, *w, *s;
  double kappa, scale;
} coop_affine_dsm;

static double coop_affine_delta(const void* ctx, const double* v) {
  const coop_affine_dsm* a = (const coop_affine_dsm*)ctx;
  double e[COOP_AFFINE_MAX_N], quad = 0.0, gmin = HUGE_VAL, gam = HUGE_VAL, g, row, lo;
  int i, j, k, n = a->n, m = a->m;
  for (i = 0; i < n; ++i) {
    e[i] = a->s[i];
    for (k = 0; k < m; ++k) e[i] -= a->S[(size_t)i * m + k] * v[k];
  }
  for (i = 0; i < n; ++i) {
    row = 0.0;
    for (j = 0; j < n; ++j) row += a->P[(size_t)i * n + j] * e[j];
    quad += e[i] * row;
  }
  for (i = 0; i < a->ng; ++i) {
    g = a->c0[i];
    for (k = 0; k < m; ++k) g += a->D[(size_t)i * m + k] * v[k];
    if (!(g > 0.0)) return 0.0;
    if (g < gmin) gmin = g;
    if (a->w[i] > 0.0 && g * g / a->w[i] < gam) gam = g * g / a->w[i];
  }
  if (gmin == HUGE_VAL) return 0.0;  /* no margin: nothing to size the step by */
  if (gam == HUGE_VAL) return a->kappa * gmin;  /* no margin depends on the state */
  gam *= a->scale;
  lo = gam - quad;
  if (0.0 > lo) lo = 0.0;
  return a->kappa * gmin * lo / gam;
}
