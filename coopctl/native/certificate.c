/* certificate.c -- the certified early termination: Newton for the held reference's equilibrium, the
 * Lyapunov equation and Cholesky, the first-order level, the nonlinear checks, and the per-thread
 * cache of certificates.  Uses step.c (margins, first stage).  Joined after step.c (see step.c). */

/* ---- certified early termination of an admissible prediction ---------------------------------

   With the reference v held, once the predicted state is close enough to the equilibrium xbar(v)
   the rest of the prediction is known to stay admissible, so the rollout may stop there.  The
   argument (for the 6 mechanical and attitude states; the integral state is excluded, so this is
   used only when k_i = 0 and the integral feeds nothing back):

   1. xbar solves f(xbar, v) = 0 (Newton on the closed loop without ground contact, from the reference
      at rest at the attitude the controller commands there, else from the current predicted state;
      any equilibrium will do: the argument holds for the one found) and is regular: the
      linearization A = df/ds(xbar) is Hurwitz.
   2. V(e) = e' P e, e = s - xbar, with P > 0 and A' P + P A < 0 (both checked by Cholesky), decreases
      along the linearized flow, so the linearized tail from a state with V(e) <= c stays in the
      ellipsoid E_c = {V <= c} for all later times.  P is the modal Lyapunov function
      (coop_modal_lyapunov: a weighted sum of the squared modal amplitudes, weighted by the margins
      each mode takes, so that a lightly damped mode gets the room the margins leave it), or, where
      the eigen-decomposition fails, the solution of A' P + P A = -I (which exists iff A is Hurwitz).
   3. On E_c each margin g_i is at least g_i(xbar) - sqrt(c G_i' P^-1 G_i) (G_i its gradient at
      xbar) to first order.  The margins are the constraint set's and the loop's branch margins
      (kernel.branch_margins_function: the rod off the ground, every saturation of the law
      inactive), so that E_c* lies, to first order, where the loop is the smooth branch whose
      linearization A is (without them an equilibrium close to a saturation, such as theta_d near
      -pi/2 under a mismatched T_max, was certified over an ellipsoid reaching into the saturated
      branch, from which the loop went on to fall).  c* is the largest level at which that
      first-order drop is at most 1/COOP_CERT_FACTOR (91 %) of every equilibrium margin, with E_c*
      inside a box of half-widths COOP_CERT_BOX around xbar.
   4. The nonlinear loop is then checked at the points of the boundary of E_c* where each margin's
      first-order bound is attained (a branch margin's only where that bound is below half its
      value), and at the 12 ends of the ellipsoid's axes: every margin must be
      >= 0 there (the critical margin at least half its first-order bound) and V must decrease there
      along the nonlinear closed loop; where a check fails the level is halved (at most
      COOP_CERT_SHRINK times).
   5. The rollout stops at the first step after which V(e) <= c*.  (Steps 1-4 depend on v and the
      parameter vectors only, not on the state, when Newton starts from the guess: such
      certificates are cached per thread, and their remaining set-up after Newton waits until the
      state is inside the box of step 3, outside which V(e) > c*.  Step 4, which depends on the
      certificate alone, runs when the prediction first reaches V(e) <= c*, the first moment its
      outcome matters; a prediction that never gets there, such as a rejected one, skips it.
      None of the three changes a step count.)
   Steps 1-3 are exact for the linearized loop; step 4 checks the nonlinear remainder at the points
   where it matters most, which is evidence, not proof: the acceptance test compares the truncated
   against the full 15 s prediction over 10,000 random (state, reference) pairs of the property
   tests' distribution (none accepted what the full prediction rejects).  Equilibria with a margin
   at or below COOP_CERT_GMIN are never certified. */

#define COOP_CN 6
#define COOP_NT (COOP_NG + COOP_NH)   /* the constraint margins, then the branch margins */
#define COOP_CERT_GMIN 1e-3
#define COOP_CERT_FACTOR 1.1   /* the first-order drop may take 1 / 1.1 = 91 % of a margin */
#define COOP_CERT_SHRINK 10    /* nonlinear checks failed: the level is halved, at most 10 times */
/* the box is the plant's hint (Plant.certificate_box), generated as COOP_CERT_BOX_INIT by
   coopctl.native.size_defines; a plant without a certificate (COOP_CERTIFIES 0) never sets one up */
#if COOP_CERTIFIES
static const double COOP_CERT_BOX[COOP_CN] = COOP_CERT_BOX_INIT;
#endif

/* The test build (COOP_TEST_BUILD defined: coopctl.native.library(test_build=True), for the tests
   alone) adds the reference path of coop_rollout's flag bit 2 (certificates set up whole: no cache,
   no deferral, no bounding-box shortcut), the scaled levels of its flag bit 3, and the counters read
   by coop_cert_shrinks and coop_cert_cache_clear.  Without it every certificate is lazy and at the
   first-order level: COOP_CERT_LAZY and COOP_CERT_LEVEL_SCALE are the constants 1 and 1.0, so the
   reference path compiles out, and the counters and both functions are absent. */
#ifdef COOP_TEST_BUILD
#define COOP_CERT_LAZY(c) ((c)->lazy)
#define COOP_CERT_LEVEL_SCALE(c) ((c)->level_scale)
#define COOP_CERT_IDENTITY_Q(c) ((c)->identity_q)
#define COOP_TEST_COUNT(n) (++(n))
#else
#define COOP_CERT_LAZY(c) ((void)(c), 1)          /* (c evaluated and discarded: no unused parameter) */
#define COOP_CERT_LEVEL_SCALE(c) ((void)(c), 1.0)
#define COOP_CERT_IDENTITY_Q(c) ((void)(c), 0)
#define COOP_TEST_COUNT(n) ((void)0)
#endif

typedef struct {
  int ready, tried_at, pending;    /* pending: xbar found (from the guess), the rest not yet set up */
  int checked;                     /* ready: P and the first-order c* known; checked: step 4 passed at c_star */
  int modal;                       /* P is the modal Lyapunov function (coop_modal_lyapunov), else A'P + PA = -I's */
  int from_guess;                  /* xbar from the guess: a function of (v, pm, pc, pk) alone, cached */
#ifdef COOP_TEST_BUILD
  int lazy;                        /* 0 on the tests' reference path (rollout flag bit 2): no cache, no
                                     deferral, the quadratic form without its bounding-box shortcut */
  double level_scale;              /* 1; 16 with rollout flag bit 3 (tests: step 4 then halves the level) */
  int identity_q;                  /* 1: P from A'P + PA = -I, the modal P not tried (coop_cert_describe's
                                      tests of the fallback) */
#endif
  double xbar[COOP_NS], P[COOP_CN * COOP_CN], c_star;
  /* what step 4 needs, kept from the set-up: Cholesky factor of P, margins at xbar, which count, and
     each margin's G' P^-1 G and P^-1 G */
  double L[COOP_CN * COOP_CN], g[COOP_NT], wz[COOP_NT], z[COOP_NT][COOP_CN];
  int active[COOP_NT];
  double pinv_diag[COOP_CN];       /* (P^-1)_jj: E_c spans |e_j| <= sqrt(c (P^-1)_jj) */
} coop_cert;

/* Certificates by (v, pm, pc, pk), bit for bit: the certificate from the guess is a function of these
   alone, so a cached one is the one a fresh set-up would give (the rollouts' results do not depend on
   what ran before with the same cache).  The bisection RG's holds and its target recur across updates.
   Caller-owned: this file keeps no state (the library gives each thread one, library.c; the C export
   keeps one in its coopgov_state).  Zero-initialized it is empty. */
#define COOP_CERT_CACHE 8
#define COOP_KEY (3 + COOP_NPM + COOP_NPC + COOP_NPK)   /* v, pm, pc, pk and the level scale */
typedef struct {
  double key[COOP_KEY];
  int status;          /* 1 set up (cert.checked: its nonlinear checks passed), -1 not certifiable, 0 guess failed */
  coop_cert cert;
} coop_cert_entry;
typedef struct {
  coop_cert_entry entry[COOP_CERT_CACHE];
  int n, next;
#ifdef COOP_TEST_BUILD
  long hits;        /* cache hits, read by coop_cert_cache_clear */
  long halved;      /* levels the nonlinear checks halved, read by coop_cert_shrinks */
  long fallbacks;   /* certificates set up with A'P + PA = -I (no modal P), read by coop_cert_fallbacks */
#endif
} coop_cert_cache;

#if COOP_CERTIFIES
static void coop_lin_at(const double* s, const double* v, const double* pm, const double* pc, const double* pk,
                        double* A, double* f, double* g, double* Gs) {
  casadi_real coop_wc[COOP_SZ_W4];
  casadi_int coop_iwc[COOP_SZ_IW4 + 1];
  const casadi_real* arg[COOP_SZ_ARG_MAX];
  casadi_real* res[COOP_SZ_RES_MAX];
  double B[COOP_NS * COOP_NREF], Gv[COOP_NG * COOP_NREF];
  arg[0] = s; arg[1] = v; arg[2] = pm; arg[3] = pc; arg[4] = pk;
  res[0] = A; res[1] = B; res[2] = f; res[3] = g; res[4] = Gs; res[5] = Gv;
  coop_lin(arg, res, coop_iwc, coop_wc, 0);
}

/* The branch margins at s (coop_branch, kernel.branch_margins_function): h, and dh/ds column-major
   (COOP_NH x COOP_NS) when H is not NULL. */
static void coop_branch_at(const double* s, const double* v, const double* pm, const double* pc, double* h,
                           double* H) {
  casadi_real coop_wbr[COOP_SZ_W_BR];
  casadi_int coop_iwbr[COOP_SZ_IW_BR + 1];
  const casadi_real* arg[COOP_SZ_ARG_MAX];
  casadi_real* res[COOP_SZ_RES_MAX];
  arg[0] = s; arg[1] = v; arg[2] = pm; arg[3] = pc;
  res[0] = h; res[1] = H;
  if (H) coop_branch(arg, res, coop_iwbr, coop_wbr, 0);
  else coop_branch_h(arg, res, coop_iwbr, coop_wbr, 0);   /* the values alone: no Jacobian computed */
}

/* Solves M x = b in place (n x n, row-major, partial pivoting; n <= 21, the Lyapunov equation's unknowns);
   returns 0 if singular (a pivot at or below 1e-300).  modal.c's LU. */
static int coop_solve(double* M, double* b, int n) {
  int piv[COOP_CN * (COOP_CN + 1) / 2];
  if (!coop_lu(M, n, 1e-300, 0, piv)) return 0;
  coop_lu_solve(M, n, piv, b);
  return 1;
}

static int coop_sym(int i, int j) {  /* index of P[i][j] among the 21 unknowns of a symmetric 6 x 6 */
  int a = i < j ? i : j, b = i < j ? j : i;
  return a * COOP_CN - a * (a - 1) / 2 + (b - a);
}

/* u <- P^-1 u with P = L L' (L lower triangular, row-major) */
static void coop_chol_solve(const double* L, double* u) {
  int i, k;
  double t;
  for (i = 0; i < COOP_CN; ++i) {
    t = u[i];
    for (k = 0; k < i; ++k) t -= L[i * COOP_CN + k] * u[k];
    u[i] = t / L[i * COOP_CN + i];
  }
  for (i = COOP_CN - 1; i >= 0; --i) {
    t = u[i];
    for (k = i + 1; k < COOP_CN; ++k) t -= L[k * COOP_CN + i] * u[k];
    u[i] = t / L[i * COOP_CN + i];
  }
}

/* Cholesky M = L L' (row-major, L lower triangular, zero above): 0 unless M > 0. */
static int coop_cholesky(const double* M, double* L) {
  double t;
  int i, j, k;
  memset(L, 0, COOP_CN * COOP_CN * sizeof(double));
  for (j = 0; j < COOP_CN; ++j) {
    t = M[j * COOP_CN + j];
    for (k = 0; k < j; ++k) t -= L[j * COOP_CN + k] * L[j * COOP_CN + k];
    if (!(t > 0.0)) return 0;
    L[j * COOP_CN + j] = sqrt(t);
    for (i = j + 1; i < COOP_CN; ++i) {
      t = M[i * COOP_CN + j];
      for (k = 0; k < j; ++k) t -= L[i * COOP_CN + k] * L[j * COOP_CN + k];
      L[i * COOP_CN + j] = t / L[j * COOP_CN + j];
    }
  }
  return 1;
}

/* One test point xbar + e of the level-c ellipsoid: every margin (constraint and branch) >= 0 there
   (the one whose critical point it is, index crit, at least half its first-order bound), and V
   decreasing there along the nonlinear closed loop. */
static int coop_cert_point(const double* xbar, const double* e, const double* P, const int* active,
                           int crit, double bound, const double* v, const double* pm, const double* pc,
                           const double* pk) {
  double x[COOP_NS], gx[COOP_NT], fst[COOP_NS + 2], Vdot = 0.0, r;
  int i, j;
  memcpy(x, xbar, sizeof(x));
  for (i = 0; i < COOP_CN; ++i) x[i] += e[i];
  if (!(x[2] > 0.0 && x[2] < 3.141592653589793)) return 0;
  coop_margins_at(x, v, pm, pc, pk, gx);
  coop_branch_at(x, v, pm, pc, gx + COOP_NG, 0);
  for (j = 0; j < COOP_NT; ++j) if (active[j] && !(gx[j] >= 0.0)) return 0;
  if (crit >= 0 && !(gx[crit] >= 0.5 * bound)) return 0;
  coop_first_stage(x, v, pm, pc, fst);
  for (i = 0; i < COOP_CN; ++i) {
    r = 0.0;
    for (j = 0; j < COOP_CN; ++j) r += P[i * COOP_CN + j] * fst[j];
    Vdot += 2.0 * e[i] * r;
  }
  return Vdot < 0.0;
}

/* The nonlinear checks of level c: at each margin's critical point (where its first-order bound
   is attained; for a branch margin only where that bound is below half its value) and at the 12
   ends of the ellipsoid's axes in the coordinates of L. */
static int coop_cert_check(const double* xbar, const double* L, const double* P, const double* g, const int* active,
                           const double* wz, const double z[][COOP_CN], double c, const double* v, const double* pm,
                           const double* pc, const double* pk) {
  double e[COOP_CN], s;
  int i, j, k, sign;
  for (j = 0; j < COOP_NT; ++j) {
    if (!active[j] || !(wz[j] > 0.0)) continue;
    /* a branch margin that keeps half its value over the whole ellipsoid to first order is far
       from its boundary there: its critical point is not where the check matters */
    if (j >= COOP_NG && sqrt(c * wz[j]) <= 0.5 * g[j]) continue;
    s = sqrt(c / wz[j]);
    for (i = 0; i < COOP_CN; ++i) e[i] = -s * z[j][i];
    if (!coop_cert_point(xbar, e, P, active, j, g[j] - sqrt(c * wz[j]), v, pm, pc, pk)) return 0;
  }
  for (k = 0; k < COOP_CN; ++k)
    for (sign = -1; sign <= 1; sign += 2) {
      /* e = sqrt(c) L^-T u_k: back substitution with L' */
      for (i = 0; i < COOP_CN; ++i) e[i] = 0.0;
      e[k] = sign * sqrt(c);
      for (i = COOP_CN - 1; i >= 0; --i) {
        s = e[i];
        for (j = i + 1; j < COOP_CN; ++j) s -= L[j * COOP_CN + i] * e[j];
        e[i] = s / L[i * COOP_CN + i];
      }
      if (!coop_cert_point(xbar, e, P, active, -1, 0.0, v, pm, pc, pk)) return 0;
    }
  return 1;
}

/* Newton on the closed loop without ground contact (the 6 states of the certificate), from x: 1 when
   it converged (x is then the equilibrium), 0 when not within 8 iterations or at a singular Jacobian. */
static int coop_newton(double* x, const double* v, const double* pm, const double* pc, const double* pk) {
  double A[COOP_NS * COOP_NS], f[COOP_NS], g[COOP_NG], Gs[COOP_NG * COOP_NS], M[COOP_CN * COOP_CN], d[COOP_CN], t;
  int it, i, j;
  for (it = 0; it < 8; ++it) {
    coop_lin_at(x, v, pm, pc, pk, A, f, g, Gs);
    for (i = 0; i < COOP_CN; ++i) {
      d[i] = -f[i];
      for (j = 0; j < COOP_CN; ++j) M[i * COOP_CN + j] = A[i + COOP_NS * j];  /* A is column-major */
    }
    if (!coop_solve(M, d, COOP_CN)) return 0;
    t = 0.0;
    /* a NaN step makes t NaN (fmax would drop it), so a NaN never counts as converged */
    for (i = 0; i < COOP_CN; ++i) { x[i] += d[i]; if (!(fabs(d[i]) <= t)) t = fabs(d[i]); }
    if (t < 1e-12) return 1;
  }
  return 0;
}

/* The modal Lyapunov function of the 6 x 6 A (column-major, leading dimension COOP_NS): with A = V diag(lam) W,
   z = W e the modal coordinates and rho_k = |z_k|, V(e) = sum_k d_k rho_k^2 decreases along the linear flow for
   any d_k > 0, at each mode's own rate 2 Re lam_k.  A' P + P A = -I weights mode k by 1 / (2 |Re lam_k|), so on a
   lightly damped loop its ellipsoid is thin along the slow modes and wide along the fast ones, whose
   margins then set its level: a prediction enters only after the slow modes have decayed far (case A:
   74.6 s).  Here a mode's weight is the largest share of an active margin, or of a half-width of the
   box, that a unit of it takes (a_jk / g_j with a_jk = |G_j v_k|, and |v_ik| / COOP_CERT_BOX_i; doubled
   for a conjugate pair; V's columns of unit norm in e_i / COOP_CERT_BOX_i), times
   (|Re lam_k| / min |Re lam|)^(3/4): the slow modes get the room the margins leave, the fast ones,
   which decay anyway, less.  grad holds the active margins' gradients (rows of COOP_CN).  The result is
   checked, not assumed: P > 0 and A' P + P A < 0 (with room for rounding) by Cholesky.  1 on success
   (P row-major); 0 when the decomposition fails (repeated or defective eigenvalues, or nearly so) or a
   check does: the caller then solves A' P + P A = -I. */
static int coop_modal_lyapunov(const double* A, const double* g, const int* active, const double grad[][COOP_CN],
                               double* P) {
  double Ar[COOP_CN * COOP_CN], N[COOP_CN * COOP_CN], d[COOP_CN], m[COOP_CN], smin = 1e300, t, an;
  coop_cx lam[COOP_CN], V[COOP_CN * COOP_CN], W[COOP_CN * COOP_CN], r;
  int i, j, k;
  for (i = 0; i < COOP_CN; ++i)
    for (j = 0; j < COOP_CN; ++j) Ar[i * COOP_CN + j] = A[i + COOP_NS * j];
  if (!coop_modal(Ar, COOP_CN, COOP_CERT_BOX, lam, V, W)) return 0;
  for (k = 0; k < COOP_CN; ++k) {
    if (!(lam[k].re < 0.0)) return 0;
    smin = fmin(smin, -lam[k].re);
    m[k] = 0.0;
    for (j = 0; j < COOP_NT; ++j) {
      if (!active[j]) continue;
      r = coop_cx_make(0.0, 0.0);
      for (i = 0; i < COOP_CN; ++i) r = coop_cx_add(r, coop_cx_mul(coop_cx_make(grad[j][i], 0.0), V[i * COOP_CN + k]));
      m[k] = fmax(m[k], coop_cx_abs(r) / g[j]);
    }
    /* the box's half-widths count as margins too: a mode no margin sees (the stiff attitude mode) would
       otherwise get no weight, and its wide ellipsoid would meet the box at a tiny level */
    for (i = 0; i < COOP_CN; ++i) m[k] = fmax(m[k], coop_cx_abs(V[i * COOP_CN + k]) / COOP_CERT_BOX[i]);
    if (lam[k].im != 0.0) m[k] *= 2.0;           /* a pair's two conjugate terms */
  }
  for (k = 0; k < COOP_CN; ++k) {
    t = -lam[k].re / smin;                        /* t^(3/4) without pow, not in the export's math */
    d[k] = m[k] * sqrt(t) * sqrt(sqrt(t)) / (lam[k].im != 0.0 ? 2.0 : 1.0);
  }
  for (i = 0; i < COOP_CN; ++i)
    for (j = 0; j < COOP_CN; ++j) {
      t = 0.0;
      for (k = 0; k < COOP_CN; ++k) t += d[k] * coop_cx_mul(coop_cx_conj(W[k * COOP_CN + i]), W[k * COOP_CN + j]).re;
      P[i * COOP_CN + j] = t;
    }
  for (i = 0; i < COOP_CN; ++i)   /* exact symmetry (the sum above is symmetric to rounding) */
    for (j = 0; j < i; ++j) P[i * COOP_CN + j] = P[j * COOP_CN + i] = 0.5 * (P[i * COOP_CN + j] + P[j * COOP_CN + i]);
  for (i = 0; i < COOP_CN; ++i)   /* N = -(A' P + P A) */
    for (j = 0; j < COOP_CN; ++j) {
      t = 0.0;
      for (k = 0; k < COOP_CN; ++k) t += Ar[k * COOP_CN + i] * P[k * COOP_CN + j] + P[i * COOP_CN + k] * Ar[k * COOP_CN + j];
      N[i * COOP_CN + j] = -t;
    }
  for (i = 0; i < COOP_CN; ++i)
    for (j = 0; j < i; ++j) N[i * COOP_CN + j] = N[j * COOP_CN + i] = 0.5 * (N[i * COOP_CN + j] + N[j * COOP_CN + i]);
  /* N > 0 with room for its own rounding (each entry a sum of 2 COOP_CN products up to |A| |P|, so off by
     about 12 eps |A| |P|, and its eigenvalues by 6 times that): N - 1e-14 |A| |P| I must be positive
     definite.  (A stiff, lightly damped loop has lambda_min(N) near 1e-12 |A| |P|.) */
  for (t = 0.0, an = 0.0, i = 0; i < COOP_CN * COOP_CN; ++i) { t = fmax(t, fabs(P[i])); an = fmax(an, fabs(Ar[i])); }
  for (i = 0; i < COOP_CN; ++i) N[i * COOP_CN + i] -= 1e-14 * an * t;
  return coop_cholesky(P, Ar) && coop_cholesky(N, Ar);   /* (Ar reused as scratch) */
}

/* Steps 1-3 of the certificate at the equilibrium x (Newton converged): P and the first-order level c*
   (c->ready, not yet c->checked: step 4 is coop_cert_verify's, run when the prediction first reaches
   V <= c*).  1 on success, -1 when it cannot be certified (a property of the equilibrium: never retried). */
static int coop_cert_at(coop_cert* c, const double* x, const double* v, const double* pm, const double* pc,
                        const double* pk) {
  enum { NU = COOP_CN * (COOP_CN + 1) / 2 };
  double A[COOP_NS * COOP_NS], f[COOP_NS], Gs[COOP_NG * COOP_NS], Hs[COOP_NH * COOP_NS];
  double Ls[NU * NU], q[NU];
  double cstar = 1e300;
  double *g = c->g, *L = c->L, *wz = c->wz;
  double (*z)[COOP_CN] = c->z;
  int i, j, k, *active = c->active;
  coop_lin_at(x, v, pm, pc, pk, A, f, g, Gs);
  coop_branch_at(x, v, pm, pc, g + COOP_NG, Hs);
  if (!(x[2] > 0.0 && x[2] < 3.141592653589793)) return -1;
  for (j = 0; j < COOP_NT; ++j) {
    /* disabled constraint margins are DISABLED = 1e3; the branch margins always count */
    active[j] = j >= COOP_NG || g[j] < 0.5 * 1e3;
    wz[j] = 0.0;
    if (!active[j]) continue;
    if (!(g[j] > COOP_CERT_GMIN)) return -1;
    for (i = 0; i < COOP_CN; ++i) z[j][i] = j < COOP_NG ? Gs[j + COOP_NG * i] : Hs[(j - COOP_NG) + COOP_NH * i];
  }
  c->modal = !COOP_CERT_IDENTITY_Q(c) && coop_modal_lyapunov(A, g, active, (const double(*)[COOP_CN])z, c->P);
  if (!c->modal) {
    /* A' P + P A = -I in the 21 unknowns of the symmetric P */
    memset(Ls, 0, sizeof(Ls));
    for (i = 0; i < COOP_CN; ++i)
      for (j = i; j < COOP_CN; ++j) {
        int r = coop_sym(i, j);
        for (k = 0; k < COOP_CN; ++k) {
          Ls[r * NU + coop_sym(k, j)] += A[k + COOP_NS * i];   /* (A')_{ik} P_{kj} */
          Ls[r * NU + coop_sym(i, k)] += A[k + COOP_NS * j];   /* P_{ik} A_{kj} */
        }
        q[r] = i == j ? -1.0 : 0.0;
      }
    if (!coop_solve(Ls, q, NU)) return -1;
    for (i = 0; i < COOP_CN; ++i)
      for (j = 0; j < COOP_CN; ++j) c->P[i * COOP_CN + j] = q[coop_sym(i, j)];
  }
  /* Cholesky P = L L' (fails unless P > 0, i.e. unless A is Hurwitz) */
  if (!coop_cholesky(c->P, L)) return -1;
  /* the largest level c* whose first-order margin drop is at most 1 / COOP_CERT_FACTOR of every
     equilibrium margin, inside the box (the nonlinear checks are coop_cert_verify's) */
  for (j = 0; j < COOP_NT; ++j) {
    if (!active[j]) continue;
    {
      double G[COOP_CN];
      memcpy(G, z[j], sizeof(G));
      coop_chol_solve(L, z[j]);                   /* z_j = P^-1 G_j */
      for (i = 0; i < COOP_CN; ++i) wz[j] += G[i] * z[j][i];   /* G_j' P^-1 G_j */
    }
    if (wz[j] > 0.0) cstar = fmin(cstar, g[j] * g[j] / (COOP_CERT_FACTOR * COOP_CERT_FACTOR * wz[j]));
  }
  cstar *= COOP_CERT_LEVEL_SCALE(c);             /* (before the box: E_c* stays inside it) */
  for (j = 0; j < COOP_CN; ++j) {
    double u[COOP_CN] = {0};
    u[j] = 1.0;
    coop_chol_solve(L, u);                        /* (P^-1)_jj = u_j: the half-width in e_j is sqrt(c u_j) */
    c->pinv_diag[j] = u[j];
    cstar = fmin(cstar, COOP_CERT_BOX[j] * COOP_CERT_BOX[j] / u[j]);
  }
  memcpy(c->xbar, x, sizeof(c->xbar));
  c->c_star = cstar;
  c->ready = 1;
  c->checked = 0;
  return 1;
}

/* Step 4 of a ready certificate: the nonlinear checks, the level halved where they fail.  They
   depend on the certificate alone, not on the state, so running them when the prediction first
   reaches V <= c* (a prediction that never gets there, such as a rejected one, never pays for
   them) gives the level, and so the stop, that running them at set-up gives.  1: checked, c_star
   the level they passed at; -1: not certifiable. */
static int coop_cert_verify(coop_cert_cache* cache, coop_cert* c, const double* v, const double* pm, const double* pc,
                            const double* pk) {
  int it;
  (void)cache;   /* (its counter only, in the test build) */
  for (it = 0; it < COOP_CERT_SHRINK; ++it, c->c_star *= 0.5, COOP_TEST_COUNT(cache->halved))
    if (coop_cert_check(c->xbar, c->L, c->P, c->g, c->active, c->wz, c->z, c->c_star, v, pm, pc, pk)) break;
  if (it == COOP_CERT_SHRINK) { c->ready = c->checked = 0; return -1; }
  c->checked = 1;
  return 1;
}

/* The equilibrium's first guess for v: the reference itself at rest (x = x_a, alpha = alpha_a), at the
   attitude the controller commands there (coop_beta_d).  Exact when the controller's model is the
   prediction's; otherwise Newton corrects the offset. */
static void coop_equilibrium_guess(const double* v, const double* pm, const double* pc, double* x) {
  casadi_real coop_wbd[COOP_SZ_W_BD];
  casadi_int coop_iwbd[COOP_SZ_IW_BD + 1];
  const casadi_real* arg[COOP_SZ_ARG_MAX];
  casadi_real* res[COOP_SZ_RES_MAX];
  double beta;
  memset(x, 0, COOP_NS * sizeof(double));
  x[0] = v[0];
  x[2] = v[1];
  arg[0] = x; arg[1] = v; arg[2] = pm; arg[3] = pc;
  res[0] = &beta;
  coop_beta_d(arg, res, coop_iwbd, coop_wbd, 0);
  x[4] = beta;
}

static void coop_cert_key(double* key, const coop_cert* c, const double* v, const double* pm, const double* pc,
                          const double* pk) {
  memcpy(key, v, 2 * sizeof(double));
  memcpy(key + 2, pm, COOP_NPM * sizeof(double));
  memcpy(key + 2 + COOP_NPM, pc, COOP_NPC * sizeof(double));
  memcpy(key + 2 + COOP_NPM + COOP_NPC, pk, COOP_NPK * sizeof(double));
  key[2 + COOP_NPM + COOP_NPC + COOP_NPK] = COOP_CERT_LEVEL_SCALE(c);  /* (the tests' scaled levels apart) */
}

/* Stores what is known of key's certificate, over its entry if it has one (a certificate cached before
   its checks ran is brought up to date once they have). */
static void coop_cert_store(coop_cert_cache* cache, const double* key, int status, const coop_cert* c) {
  coop_cert_entry* e = 0;
  int i;
  for (i = 0; i < cache->n && !e; ++i)
    if (memcmp(cache->entry[i].key, key, COOP_KEY * sizeof(double)) == 0) e = &cache->entry[i];
  if (!e) {
    e = &cache->entry[cache->next];
    cache->next = (cache->next + 1) % COOP_CERT_CACHE;
    if (cache->n < COOP_CERT_CACHE) ++cache->n;
  }
  memcpy(e->key, key, COOP_KEY * sizeof(double));
  e->status = status;
  if (status == 1) e->cert = *c;
}

/* Starts the certificate for v (c->ready = c->pending = 0 on entry).  A cached one is taken whole
   (1); else Newton from the guess, and the rest is left pending (2) until the state is inside the
   box, which holds the ellipsoid (coop_cert_in_box; finished by coop_cert_finish).  When Newton
   fails from the guess, the certificate is set up whole at the equilibrium reached from the
   predicted state s, as before the guess (not cached: it depends on s).  With COOP_CERT_LAZY(c) = 0
   (the tests' reference, test build only) nothing is cached or deferred: the certificate from the
   guess is set up whole at once, its nonlinear checks (coop_cert_verify) included.  Returns 1
   (ready), 2 (pending), 0 when Newton did not converge from s either (worth a retry later, from a
   later state), -1 when the equilibrium cannot be certified. */
static int coop_cert_setup(coop_cert_cache* cache, coop_cert* c, const double* s, const double* v, const double* pm,
                           const double* pc, const double* pk) {
  double key[COOP_KEY], x[COOP_NS];
  int i, status = -2;
  coop_cert_key(key, c, v, pm, pc, pk);
  for (i = 0; COOP_CERT_LAZY(c) && i < cache->n; ++i) {
    const coop_cert_entry* e = &cache->entry[i];
    if (memcmp(e->key, key, sizeof(key)) == 0) {
      status = e->status;
      if (status == 1) *c = e->cert;
      COOP_TEST_COUNT(cache->hits);
      break;
    }
  }
  if (status == 1 || status == -1) { c->ready = status == 1; c->from_guess = 1; return status; }
  if (status == -2) {                            /* not cached */
    coop_equilibrium_guess(v, pm, pc, x);
    if (coop_newton(x, v, pm, pc, pk)) {
      c->from_guess = 1;
      if (!COOP_CERT_LAZY(c)) {
        status = coop_cert_at(c, x, v, pm, pc, pk);
        if (status == 1 && !c->modal) COOP_TEST_COUNT(cache->fallbacks);
        if (status == 1) status = coop_cert_verify(cache, c, v, pm, pc, pk);
        c->ready = status == 1;
        return status;
      }
      memcpy(c->xbar, x, sizeof(c->xbar));
      c->pending = 1;
      return 2;
    }
    if (COOP_CERT_LAZY(c)) coop_cert_store(cache, key, 0, c);
  }
  c->from_guess = 0;
  memcpy(x, s, sizeof(x));
  if (!coop_newton(x, v, pm, pc, pk)) return 0;
  status = coop_cert_at(c, x, v, pm, pc, pk);
  if (status == 1 && !c->modal) COOP_TEST_COUNT(cache->fallbacks);
  if (status == 1 && !COOP_CERT_LAZY(c)) status = coop_cert_verify(cache, c, v, pm, pc, pk);
  c->ready = status == 1;
  return status;
}

/* |s - xbar| inside COOP_CERT_BOX in each of the certificate's states: V(s - xbar) <= c* implies it
   (the ellipsoid lies in the box, step 3 above), so outside it the certificate cannot hold yet. */
static int coop_cert_in_box(const coop_cert* c, const double* s) {
  int i;
  /* (1 % slack: V <= c* and the box are computed with rounding; the gate only defers work) */
  for (i = 0; i < COOP_CN; ++i) if (!(fabs(s[i] - c->xbar[i]) <= COOP_CERT_BOX[i] * 1.01)) return 0;
  return 1;
}

/* Finishes a pending certificate (its xbar from the guess) to first order (coop_cert_at) and caches it
   (unless COOP_CERT_LAZY(c) is 0): 1 ready (its nonlinear checks still to run), -1 not certifiable. */
static int coop_cert_finish(coop_cert_cache* cache, coop_cert* c, const double* v, const double* pm, const double* pc,
                            const double* pk) {
  double key[COOP_KEY], x[COOP_NS];
  int status;
  memcpy(x, c->xbar, sizeof(x));
  c->pending = 0;
  status = coop_cert_at(c, x, v, pm, pc, pk);
  if (status == 1 && !c->modal) COOP_TEST_COUNT(cache->fallbacks);
  c->ready = status == 1;
  coop_cert_key(key, c, v, pm, pc, pk);
  if (COOP_CERT_LAZY(c)) coop_cert_store(cache, key, status, c);
  return status;
}

/* V(s - xbar) <= c*: once c is checked, the rest of the prediction is certified admissible.  Outside
   the ellipsoid's bounding box (2 % slack against rounding) V > c* for certain: the quadratic form
   is evaluated only inside it, which changes no answer (the reference path, COOP_CERT_LAZY(c) = 0, evaluates
   it everywhere, which the tests compare against). */
static int coop_cert_holds(const coop_cert* c, const double* s) {
  double e[COOP_CN], V = 0.0, r;
  int i, j;
  for (i = 0; i < COOP_CN; ++i) {
    e[i] = s[i] - c->xbar[i];
    if (COOP_CERT_LAZY(c) && !(e[i] * e[i] <= 1.0201 * c->c_star * c->pinv_diag[i])) return 0;
  }
  for (i = 0; i < COOP_CN; ++i) {
    r = 0.0;
    for (j = 0; j < COOP_CN; ++j) r += c->P[i * COOP_CN + j] * e[j];
    V += e[i] * r;
  }
  return V <= c->c_star;
}
#else
/* COOP_CERTIFIES 0, a plant on the general kernel: no certificate is ever set up (rollout.c's certify is the
   constant 0, so none of these runs).  The certificate above is written for the rod's six fed-back states: it
   is not compiled for a plant of other sizes (its loops would index past that plant's arrays, which
   -Wall -Wextra -Werror refuses even where the code cannot run); these stand in for what rollout.c names. */
static int coop_cert_setup(coop_cert_cache* cache, coop_cert* c, const double* s, const double* v, const double* pm,
                           const double* pc, const double* pk) {
  (void)cache; (void)c; (void)s; (void)v; (void)pm; (void)pc; (void)pk;
  return -1;
}
static int coop_cert_in_box(const coop_cert* c, const double* s) { (void)c; (void)s; return 0; }
static int coop_cert_finish(coop_cert_cache* cache, coop_cert* c, const double* v, const double* pm, const double* pc,
                            const double* pk) {
  (void)cache; (void)c; (void)v; (void)pm; (void)pc; (void)pk;
  return -1;
}
static int coop_cert_holds(const coop_cert* c, const double* s) { (void)c; (void)s; return 0; }
static int coop_cert_verify(coop_cert_cache* cache, coop_cert* c, const double* v, const double* pm, const double* pc,
                            const double* pk) {
  (void)cache; (void)c; (void)v; (void)pm; (void)pc; (void)pk;
  return -1;
}
static void coop_cert_key(double* key, const coop_cert* c, const double* v, const double* pm, const double* pc,
                          const double* pk) {
  (void)key; (void)c; (void)v; (void)pm; (void)pc; (void)pk;
}
static void coop_cert_store(coop_cert_cache* cache, const double* key, int status, const coop_cert* c) {
  (void)cache; (void)key; (void)status; (void)c;
}
#endif
