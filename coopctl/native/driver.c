/* coopctl's rollout driver: loops over the CasADi-generated step, compiled with it.
 * The generated functions (coop_step, coop_ctrl, coop_plant_step, coop_lin, coop_rest, coop_rhs,
 * coop_margins, coop_fsal_feedforward, coop_fsal_nominal, coop_first, coop_beta_d, coop_branch,
 * coop_branch_h, coop_pre_feedforward, coop_pre_nominal) and the COOP_* size macros are prepended by
 * coopctl.native at build time. */
#include <stdlib.h>
#include <string.h>
#include <pthread.h>
#include <math.h>

/* a NaN margin (a prediction that blew up) counts as a violation: comparisons with NaN are false, so
   it would otherwise pass every "g < 0" test and never reach the running minimum */
static void coop_nan_low(double* g) {
  int i;
  for (i = 0; i < COOP_NG; ++i) if (g[i] != g[i]) g[i] = -1e300;
}

static __thread casadi_real coop_w[COOP_SZ_W];
static __thread casadi_int coop_iw[COOP_SZ_IW + 1];

/* one step of length h; redone in COOP_SUB substeps when the torque
   saturation regime changes inside it */
static void coop_advance(const double* s, const double* v, const double* pm, const double* pc,
                         const double* pk, double h, double* sn, double* g, double* g0) {
  const casadi_real* arg[COOP_SZ_ARG];
  casadi_real* res[COOP_SZ_RES];
  double sw, hs = h / COOP_SUB, tmp[COOP_NS];
  int j;
  arg[0] = s; arg[1] = v; arg[2] = pm; arg[3] = pc; arg[4] = pk; arg[5] = &h;
  res[0] = sn; res[1] = g; res[2] = &sw; res[3] = g0;
  coop_step(arg, res, coop_iw, coop_w, 0);
  if (sw == 0.0) return;
  memcpy(tmp, s, sizeof(tmp));
  arg[0] = tmp; arg[5] = &hs; res[3] = 0;
  for (j = 0; j < COOP_SUB; ++j) {
    coop_step(arg, res, coop_iw, coop_w, 0);
    memcpy(tmp, sn, sizeof(tmp));
  }
}

static __thread casadi_real coop_w7[COOP_SZ_W7];
static __thread casadi_int coop_iw7[COOP_SZ_IW7 + 1];
static __thread casadi_real coop_w8[COOP_SZ_W8];
static __thread casadi_int coop_iw8[COOP_SZ_IW8 + 1];

/* the first stage at s (coop_first): the right-hand side f, stiff rate and regime a step from s starts with;
   fst holds f (COOP_NS values), then lambda, then the regime */
static void coop_first_stage(const double* s, const double* v, const double* pm, const double* pc, double* fst) {
  const casadi_real* arg[COOP_SZ_ARG_MAX];
  casadi_real* res[COOP_SZ_RES_MAX];
  arg[0] = s; arg[1] = v; arg[2] = pm; arg[3] = pc;
  res[0] = fst; res[1] = fst + COOP_NS; res[2] = fst + COOP_NS + 1;
  coop_first(arg, res, coop_iw8, coop_w8, 0);
}

static __thread casadi_real coop_w_pre[COOP_SZ_W_PRE];
static __thread casadi_int coop_iw_pre[COOP_SZ_IW_PRE + 1];

/* what the FSAL step of pc's thrust law needs of (v, pm, pc, pk, h) alone (coop_pre_<law>, see
   kernel.hoisted_fsal_functions): computed once per rollout, read by every step */
static void coop_step_constants(const double* v, const double* pm, const double* pc, const double* pk, double h,
                                double* q) {
  const casadi_real* arg[COOP_SZ_ARG_MAX];
  casadi_real* res[COOP_SZ_RES_MAX];
  arg[0] = v; arg[1] = pm; arg[2] = pc; arg[3] = pk; arg[4] = &h;
  res[0] = q;
  if (pc[COOP_PC_FF] > 0.5) coop_pre_feedforward(arg, res, coop_iw_pre, coop_w_pre, 0);
  else coop_pre_nominal(arg, res, coop_iw_pre, coop_w_pre, 0);
}

/* coop_advance with the first stage carried from the previous step (coop_fsal, same numbers): fst is
   the first stage at s, and fst_next receives the one at sn (COOP_NS + 2 values each); q holds
   coop_step_constants(v, pm, pc, pk, h) */
static void coop_advance_fsal(const double* s, const double* v, const double* pm, const double* pc,
                              const double* pk, double h, const double* q, double* sn, double* g,
                              const double* fst, double* fst_next) {
  const casadi_real* arg[COOP_SZ_ARG_MAX];
  casadi_real* res[COOP_SZ_RES_MAX];
  double sw;
  arg[0] = s; arg[1] = v; arg[2] = pm; arg[3] = pc; arg[4] = pk; arg[5] = &h;
  arg[6] = fst; arg[7] = fst + COOP_NS; arg[8] = fst + COOP_NS + 1; arg[9] = q;
  res[0] = sn; res[1] = g; res[2] = &sw;
  res[3] = fst_next; res[4] = fst_next + COOP_NS; res[5] = fst_next + COOP_NS + 1;
  /* one specialization per thrust law (kernel.hoisted_fsal_functions): the other law's branches
     folded away */
  if (pc[COOP_PC_FF] > 0.5) coop_fsal_feedforward(arg, res, coop_iw7, coop_w7, 0);
  else coop_fsal_nominal(arg, res, coop_iw7, coop_w7, 0);
  if (sw == 0.0) return;
  coop_advance(s, v, pm, pc, pk, h, sn, g, 0);   /* the substeps, as without the carried stage */
  coop_first_stage(sn, v, pm, pc, fst_next);
}

static __thread casadi_real coop_w9[COOP_SZ_W6];
static __thread casadi_int coop_iw9[COOP_SZ_IW6 + 1];

/* the constraint margins at s (coop_margins) */
static void coop_margins_at(const double* s, const double* v, const double* pm, const double* pc, const double* pk,
                            double* g) {
  const casadi_real* arg[COOP_SZ_ARG_MAX];
  casadi_real* res[COOP_SZ_RES_MAX];
  arg[0] = s; arg[1] = v; arg[2] = pm; arg[3] = pc; arg[4] = pk;
  res[0] = g;
  coop_margins(arg, res, coop_iw9, coop_w9, 0);
}

/* ---- certified early termination of an admissible prediction ---------------------------------

   With the reference v held, once the predicted state is close enough to the equilibrium xbar(v)
   the rest of the prediction is known to stay admissible, so the rollout may stop there.  The
   argument (for the 6 mechanical and attitude states; the integral state is excluded, so this is
   used only when k_i = 0 and the integral feeds nothing back):

   1. xbar solves f(xbar, v) = 0 (Newton on the closed loop without ground contact, from the reference
      at rest at the attitude the controller commands there, else from the current predicted state;
      any equilibrium will do: the argument holds for the one found) and is regular: the
      linearization A = df/ds(xbar) is Hurwitz, which holds iff A' P + P A = -I has a positive
      definite solution P (checked by Cholesky).
   2. V(e) = e' P e, e = s - xbar, decreases along the linearized flow, so the linearized tail from a
      state with V(e) <= c stays in the ellipsoid E_c = {V <= c} for all later times.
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
      along the nonlinear closed loop; where a check fails the level is quartered (at most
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
#define COOP_CERT_SHRINK 5     /* nonlinear checks failed: the level is quartered, at most 5 times */
static const double COOP_CERT_BOX[COOP_CN] = {0.3, 1.0, 0.3, 2.0, 0.3, 30.0};

static __thread casadi_real coop_wc[COOP_SZ_W4];
static __thread casadi_int coop_iwc[COOP_SZ_IW4 + 1];

typedef struct {
  int ready, tried_at, pending;    /* pending: xbar found (from the guess), the rest not yet set up */
  int checked;                     /* ready: P and the first-order c* known; checked: step 4 passed at c_star */
  int from_guess;                  /* xbar from the guess: a function of (v, pm, pc, pk) alone, cached */
  int lazy;                        /* 0 on the tests' reference path (rollout flag bit 2): no cache, no
                                     deferral, the quadratic form without its bounding-box shortcut */
  double level_scale;              /* 1; 16 with rollout flag bit 3 (tests: step 4 then quarters the level) */
  double xbar[COOP_NS], P[COOP_CN * COOP_CN], c_star;
  /* what step 4 needs, kept from the set-up: Cholesky factor of P, margins at xbar, which count, and
     each margin's G' P^-1 G and P^-1 G */
  double L[COOP_CN * COOP_CN], g[COOP_NT], wz[COOP_NT], z[COOP_NT][COOP_CN];
  int active[COOP_NT];
  double pinv_diag[COOP_CN];       /* (P^-1)_jj: E_c spans |e_j| <= sqrt(c (P^-1)_jj) */
} coop_cert;

static void coop_lin_at(const double* s, const double* v, const double* pm, const double* pc, const double* pk,
                        double* A, double* f, double* g, double* Gs) {
  const casadi_real* arg[COOP_SZ_ARG_MAX];
  casadi_real* res[COOP_SZ_RES_MAX];
  double B[COOP_NS * 2], Gv[COOP_NG * 2];
  arg[0] = s; arg[1] = v; arg[2] = pm; arg[3] = pc; arg[4] = pk;
  res[0] = A; res[1] = B; res[2] = f; res[3] = g; res[4] = Gs; res[5] = Gv;
  coop_lin(arg, res, coop_iwc, coop_wc, 0);
}

static __thread casadi_real coop_wbr[COOP_SZ_W_BR];
static __thread casadi_int coop_iwbr[COOP_SZ_IW_BR + 1];

/* The branch margins at s (coop_branch, kernel.branch_margins_function): h, and dh/ds column-major
   (COOP_NH x COOP_NS) when H is not NULL. */
static void coop_branch_at(const double* s, const double* v, const double* pm, const double* pc, double* h,
                           double* H) {
  const casadi_real* arg[COOP_SZ_ARG_MAX];
  casadi_real* res[COOP_SZ_RES_MAX];
  arg[0] = s; arg[1] = v; arg[2] = pm; arg[3] = pc;
  res[0] = h; res[1] = H;
  if (H) coop_branch(arg, res, coop_iwbr, coop_wbr, 0);
  else coop_branch_h(arg, res, coop_iwbr, coop_wbr, 0);   /* the values alone: no Jacobian computed */
}

/* Solves M x = b in place (n x n, row-major, partial pivoting); returns 0 if singular. */
static int coop_solve(double* M, double* b, int n) {
  int i, j, k, p;
  double t, m;
  for (k = 0; k < n; ++k) {
    p = k;
    for (i = k + 1; i < n; ++i) if (fabs(M[i * n + k]) > fabs(M[p * n + k])) p = i;
    if (!(fabs(M[p * n + k]) > 1e-300)) return 0;
    if (p != k) {
      for (j = 0; j < n; ++j) { t = M[k * n + j]; M[k * n + j] = M[p * n + j]; M[p * n + j] = t; }
      t = b[k]; b[k] = b[p]; b[p] = t;
    }
    for (i = k + 1; i < n; ++i) {
      m = M[i * n + k] / M[k * n + k];
      if (m == 0.0) continue;
      for (j = k; j < n; ++j) M[i * n + j] -= m * M[k * n + j];
      b[i] -= m * b[k];
    }
  }
  for (k = n - 1; k >= 0; --k) {
    t = b[k];
    for (j = k + 1; j < n; ++j) t -= M[k * n + j] * b[j];
    b[k] = t / M[k * n + k];
  }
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

/* One test point xbar + e of the level-c ellipsoid: every margin (constraint and branch) >= 0 there
   (the one whose critical point it is, index crit, at least half its first-order bound), and V
   decreasing there along the nonlinear closed loop. */
static int coop_cert_point(const double* xbar, const double* e, const double* P, const double* g, const int* active,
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
    if (!coop_cert_point(xbar, e, P, g, active, j, g[j] - sqrt(c * wz[j]), v, pm, pc, pk)) return 0;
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
      if (!coop_cert_point(xbar, e, P, g, active, -1, 0.0, v, pm, pc, pk)) return 0;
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

/* Steps 1-3 of the certificate at the equilibrium x (Newton converged): P and the first-order level c*
   (c->ready, not yet c->checked: step 4 is coop_cert_verify's, run when the prediction first reaches
   V <= c*).  1 on success, -1 when it cannot be certified (a property of the equilibrium: never retried). */
static int coop_cert_at(coop_cert* c, const double* x, const double* v, const double* pm, const double* pc,
                        const double* pk) {
  enum { NU = COOP_CN * (COOP_CN + 1) / 2 };
  double A[COOP_NS * COOP_NS], f[COOP_NS], Gs[COOP_NG * COOP_NS], Hs[COOP_NH * COOP_NS];
  double Ls[NU * NU], q[NU];
  double cstar = 1e300, t;
  double *g = c->g, *L = c->L, *wz = c->wz;
  double (*z)[COOP_CN] = c->z;
  int i, j, k, *active = c->active;
  coop_lin_at(x, v, pm, pc, pk, A, f, g, Gs);
  coop_branch_at(x, v, pm, pc, g + COOP_NG, Hs);
  if (!(x[2] > 0.0 && x[2] < 3.141592653589793)) return -1;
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
  /* Cholesky P = L L' (fails unless P > 0, i.e. unless A is Hurwitz) */
  memset(L, 0, sizeof(c->L));
  for (j = 0; j < COOP_CN; ++j) {
    t = c->P[j * COOP_CN + j];
    for (k = 0; k < j; ++k) t -= L[j * COOP_CN + k] * L[j * COOP_CN + k];
    if (!(t > 0.0)) return -1;
    L[j * COOP_CN + j] = sqrt(t);
    for (i = j + 1; i < COOP_CN; ++i) {
      t = c->P[i * COOP_CN + j];
      for (k = 0; k < j; ++k) t -= L[i * COOP_CN + k] * L[j * COOP_CN + k];
      L[i * COOP_CN + j] = t / L[j * COOP_CN + j];
    }
  }
  /* the largest level c* whose first-order margin drop is at most 1 / COOP_CERT_FACTOR of every
     equilibrium margin, inside the box (the nonlinear checks are coop_cert_verify's) */
  for (j = 0; j < COOP_NT; ++j) {
    /* disabled constraint margins are DISABLED = 1e3; the branch margins always count */
    active[j] = j >= COOP_NG || g[j] < 0.5 * 1e3;
    wz[j] = 0.0;
    if (!active[j]) continue;
    if (!(g[j] > COOP_CERT_GMIN)) return -1;
    for (i = 0; i < COOP_CN; ++i) z[j][i] = j < COOP_NG ? Gs[j + COOP_NG * i] : Hs[(j - COOP_NG) + COOP_NH * i];
    {
      double G[COOP_CN];
      memcpy(G, z[j], sizeof(G));
      coop_chol_solve(L, z[j]);                   /* z_j = P^-1 G_j */
      for (i = 0; i < COOP_CN; ++i) wz[j] += G[i] * z[j][i];   /* G_j' P^-1 G_j */
    }
    if (wz[j] > 0.0) cstar = fmin(cstar, g[j] * g[j] / (COOP_CERT_FACTOR * COOP_CERT_FACTOR * wz[j]));
  }
  cstar *= c->level_scale;                       /* (before the box: E_c* stays inside it) */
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

static __thread long coop_cert_quartered;

/* For the tests: the levels the calling thread's nonlinear checks have quartered since the last call. */
long coop_cert_shrinks(void) {
  long n = coop_cert_quartered;
  coop_cert_quartered = 0;
  return n;
}

/* Step 4 of a ready certificate: the nonlinear checks, the level quartered where they fail.  They
   depend on the certificate alone, not on the state, so running them when the prediction first
   reaches V <= c* (a prediction that never gets there, such as a rejected one, never pays for
   them) gives the level, and so the stop, that running them at set-up gives.  1: checked, c_star
   the level they passed at; -1: not certifiable. */
static int coop_cert_verify(coop_cert* c, const double* v, const double* pm, const double* pc, const double* pk) {
  int it;
  for (it = 0; it < COOP_CERT_SHRINK; ++it, c->c_star *= 0.25, ++coop_cert_quartered)
    if (coop_cert_check(c->xbar, c->L, c->P, c->g, c->active, c->wz, c->z, c->c_star, v, pm, pc, pk)) break;
  if (it == COOP_CERT_SHRINK) { c->ready = c->checked = 0; return -1; }
  c->checked = 1;
  return 1;
}

static __thread casadi_real coop_wbd[COOP_SZ_W_BD];
static __thread casadi_int coop_iwbd[COOP_SZ_IW_BD + 1];

/* The equilibrium's first guess for v: the reference itself at rest (x = x_a, alpha = alpha_a), at the
   attitude the controller commands there (coop_beta_d).  Exact when the controller's model is the
   prediction's; otherwise Newton corrects the offset. */
static void coop_equilibrium_guess(const double* v, const double* pm, const double* pc, double* x) {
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

/* Certificates by (v, pm, pc, pk), bit for bit: the certificate from the guess is a function of these
   alone, so a cached one is the one a fresh set-up would give (the rollouts' results do not depend on
   what ran before in the thread).  The bisection RG's holds and its target recur across updates. */
#define COOP_CERT_CACHE 8
#define COOP_KEY (3 + COOP_NPM + COOP_NPC + COOP_NPK)   /* v, pm, pc, pk and the level scale */
typedef struct {
  double key[COOP_KEY];
  int status;          /* 1 set up (cert.checked: its nonlinear checks passed), -1 not certifiable, 0 guess failed */
  coop_cert cert;
} coop_cert_entry;
static __thread coop_cert_entry coop_cert_cache[COOP_CERT_CACHE];
static __thread int coop_cert_cache_n, coop_cert_cache_next;
static __thread long coop_cert_cache_hits;

/* For the tests: empties the calling thread's cache, and returns the hits it had counted. */
long coop_cert_cache_clear(void) {
  long hits = coop_cert_cache_hits;
  coop_cert_cache_n = coop_cert_cache_next = 0;
  coop_cert_cache_hits = 0;
  return hits;
}

static void coop_cert_key(double* key, const coop_cert* c, const double* v, const double* pm, const double* pc,
                          const double* pk) {
  memcpy(key, v, 2 * sizeof(double));
  memcpy(key + 2, pm, COOP_NPM * sizeof(double));
  memcpy(key + 2 + COOP_NPM, pc, COOP_NPC * sizeof(double));
  memcpy(key + 2 + COOP_NPM + COOP_NPC, pk, COOP_NPK * sizeof(double));
  key[2 + COOP_NPM + COOP_NPC + COOP_NPK] = c->level_scale;   /* (the tests' scaled levels cached apart) */
}

/* Stores what is known of key's certificate, over its entry if it has one (a certificate cached before
   its checks ran is brought up to date once they have). */
static void coop_cert_store(const double* key, int status, const coop_cert* c) {
  coop_cert_entry* e = 0;
  int i;
  for (i = 0; i < coop_cert_cache_n && !e; ++i)
    if (memcmp(coop_cert_cache[i].key, key, COOP_KEY * sizeof(double)) == 0) e = &coop_cert_cache[i];
  if (!e) {
    e = &coop_cert_cache[coop_cert_cache_next];
    coop_cert_cache_next = (coop_cert_cache_next + 1) % COOP_CERT_CACHE;
    if (coop_cert_cache_n < COOP_CERT_CACHE) ++coop_cert_cache_n;
  }
  memcpy(e->key, key, COOP_KEY * sizeof(double));
  e->status = status;
  if (status == 1) e->cert = *c;
}

/* Starts the certificate for v (c->ready = c->pending = 0 on entry).  A cached one is taken whole
   (1); else Newton from the guess, and the rest is left pending (2) until the state is inside the
   box, which holds the ellipsoid (coop_cert_in_box; finished by coop_cert_finish).  When Newton
   fails from the guess, the certificate is set up whole at the equilibrium reached from the
   predicted state s, as before the guess (not cached: it depends on s).  With lazy = 0 (the tests'
   reference) nothing is cached or deferred: the certificate from the guess is set up whole at
   once, its nonlinear checks (coop_cert_verify) included.  Returns 1 (ready), 2 (pending), 0 when
   Newton did not converge from s either (worth a retry later, from a later state), -1 when the
   equilibrium cannot be certified. */
static int coop_cert_setup(coop_cert* c, const double* s, const double* v, const double* pm, const double* pc,
                           const double* pk, int lazy) {
  double key[COOP_KEY], x[COOP_NS];
  int i, status = -2;
  coop_cert_key(key, c, v, pm, pc, pk);
  for (i = 0; c->lazy && i < coop_cert_cache_n; ++i) {
    const coop_cert_entry* e = &coop_cert_cache[i];
    if (memcmp(e->key, key, sizeof(key)) == 0) {
      status = e->status;
      if (status == 1) *c = e->cert;
      ++coop_cert_cache_hits;
      break;
    }
  }
  if (status == 1 || status == -1) { c->ready = status == 1; c->from_guess = 1; return status; }
  if (status == -2) {                            /* not cached */
    coop_equilibrium_guess(v, pm, pc, x);
    if (coop_newton(x, v, pm, pc, pk)) {
      c->from_guess = 1;
      if (!lazy) {
        status = coop_cert_at(c, x, v, pm, pc, pk);
        if (status == 1) status = coop_cert_verify(c, v, pm, pc, pk);
        c->ready = status == 1;
        return status;
      }
      memcpy(c->xbar, x, sizeof(c->xbar));
      c->pending = 1;
      return 2;
    }
    if (c->lazy) coop_cert_store(key, 0, c);
  }
  c->from_guess = 0;
  memcpy(x, s, sizeof(x));
  if (!coop_newton(x, v, pm, pc, pk)) return 0;
  status = coop_cert_at(c, x, v, pm, pc, pk);
  if (status == 1 && !lazy) status = coop_cert_verify(c, v, pm, pc, pk);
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
   (unless c->lazy is 0): 1 ready (its nonlinear checks still to run), -1 not certifiable. */
static int coop_cert_finish(coop_cert* c, const double* v, const double* pm, const double* pc, const double* pk) {
  double key[COOP_KEY], x[COOP_NS];
  int status;
  memcpy(x, c->xbar, sizeof(x));
  c->pending = 0;
  status = coop_cert_at(c, x, v, pm, pc, pk);
  c->ready = status == 1;
  coop_cert_key(key, c, v, pm, pc, pk);
  if (c->lazy) coop_cert_store(key, status, c);
  return status;
}

/* V(s - xbar) <= c*: once c is checked, the rest of the prediction is certified admissible.  Outside
   the ellipsoid's bounding box (2 % slack against rounding) V > c* for certain: the quadratic form
   is evaluated only inside it, which changes no answer (the reference path, c->lazy = 0, evaluates
   it everywhere, which the tests compare against). */
static int coop_cert_holds(const coop_cert* c, const double* s) {
  double e[COOP_CN], V = 0.0, r;
  int i, j;
  for (i = 0; i < COOP_CN; ++i) {
    e[i] = s[i] - c->xbar[i];
    if (c->lazy && !(e[i] * e[i] <= 1.0201 * c->c_star * c->pinv_diag[i])) return 0;
  }
  for (i = 0; i < COOP_CN; ++i) {
    r = 0.0;
    for (j = 0; j < COOP_CN; ++j) r += c->P[i * COOP_CN + j] * e[j];
    V += e[i] * r;
  }
  return V <= c->c_star;
}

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
   is right); bit 2 (for the tests) sets certificates up whole, their nonlinear
   checks included, without the cache, the box's wait and the bounding-box
   shortcut, which must change nothing; bit 3 (for the tests) starts the
   nonlinear checks at 16 times the first-order level (cached apart), so that
   they quarter it (twice, where the level itself passes), which no certificate
   of the tests' distributions otherwise does.  Returns the number of steps
   taken. */
#define COOP_NOT_ENTERED (-1e-300)
int coop_rollout(const double* s0, const double* v, const double* pm, const double* pc,
                 const double* pk, double h, int n_steps, double* S_out, double* G_out,
                 double* gmin, double* s_end, int flags) {
  /* two buffers each for the state and the first stage, swapped after every step rather than copied */
  double sb[2][COOP_NS], fb[2][COOP_NS + 2], g[COOP_NG], g0[COOP_NG], q[COOP_NQ], x;
  double *s = sb[0], *sn = sb[1], *fst = fb[0], *fst_next = fb[1], *t;
  double key[COOP_KEY];
  int status, k, i, violated, stop_on_violation = flags & 1, certify = (flags & 2) && !S_out && pc[COOP_PC_KI] == 0.0;
  int lazy = !(flags & 4), terminal = certify, run_on = flags & 16, entered = 0;
  /* (the certificate leaves the integral state out: only for loops without integral action) */
  coop_cert cert;
  cert.ready = 0;
  cert.pending = 0;
  cert.checked = 0;
  cert.lazy = lazy;
  cert.level_scale = (flags & 8) ? 16.0 : 1.0;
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
        cert.tried_at = coop_cert_setup(&cert, s, v, pm, pc, pk, lazy) < 0 ? n_steps : k;
      }
      if (cert.pending && coop_cert_in_box(&cert, s) && coop_cert_finish(&cert, v, pm, pc, pk) < 0)
        cert.tried_at = n_steps;
      if (cert.ready && coop_cert_holds(&cert, s)) {
        if (cert.checked) {
          entered = 1;
          if (!run_on) { ++k; break; }
          continue;
        }
        /* first time inside: the nonlinear checks now (the level they pass at may be lower) */
        status = coop_cert_verify(&cert, v, pm, pc, pk);
        if (cert.from_guess && cert.lazy) {
          coop_cert_key(key, &cert, v, pm, pc, pk);
          coop_cert_store(key, status, &cert);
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

/* Ensemble: n_scen scenarios, each with its own initial state (row of S0),
   plant and constraint vectors (rows of PM, PK), the controller pc shared,
   rolled out with v held, one after the other in the given order.  With
   stop_on_violation the whole call stops at the first violation in any
   scenario.  Writes each run scenario's running margin minimum (GMIN row),
   steps and last state (S_END row); rows of scenarios not run are left as
   they were.  Returns the index of the violating scenario, or -1. */
int coop_ensemble(const double* S0, const double* v, const double* PM, const double* pc, const double* PK,
                  const int* order, int n_scen, double h, int n_steps, double* GMIN, int* steps,
                  double* S_END, int stop_on_violation) {
  int o, j, i;
  for (o = 0; o < n_scen; ++o) {
    j = order[o];
    steps[j] = coop_rollout(S0 + (size_t)j * COOP_NS, v, PM + (size_t)j * COOP_NPM, pc,
                            PK + (size_t)j * COOP_NPK, h, n_steps, 0, 0, GMIN + (size_t)j * COOP_NG,
                            S_END + (size_t)j * COOP_NS, stop_on_violation);
    if (stop_on_violation & 1)
      for (i = 0; i < COOP_NG; ++i) if (GMIN[(size_t)j * COOP_NG + i] < 0) return j;
  }
  return -1;
}

static __thread casadi_real coop_w2[COOP_SZ_W2];
static __thread casadi_int coop_iw2[COOP_SZ_IW2 + 1];
static __thread casadi_real coop_w3[COOP_SZ_W3];
static __thread casadi_int coop_iw3[COOP_SZ_IW3 + 1];

/* Threads over the scenarios: each worker takes every n_threads-th scenario
   of the order; a shared flag stops every worker at the first violation.
   The verdict does not depend on the threads (admissible iff no scenario
   violates); which violator is reported, and how far the others ran, can. */
typedef struct {
  const double *S0, *v, *PM, *pc, *PK;
  const int* order;
  int n_scen, first, stride, n_steps, stop_on_violation, violator;
  double h;
  double *GMIN, *S_END;
  int* steps;
  int* stop;
} coop_job;

static void* coop_ensemble_worker(void* arg) {
  coop_job* job = (coop_job*)arg;
  int o, j, i;
  for (o = job->first; o < job->n_scen; o += job->stride) {
    if ((job->stop_on_violation & 1) && __atomic_load_n(job->stop, __ATOMIC_RELAXED)) break;
    j = job->order[o];
    job->steps[j] = coop_rollout(job->S0 + (size_t)j * COOP_NS, job->v, job->PM + (size_t)j * COOP_NPM, job->pc,
                                 job->PK + (size_t)j * COOP_NPK, job->h, job->n_steps, 0, 0,
                                 job->GMIN + (size_t)j * COOP_NG, job->S_END + (size_t)j * COOP_NS,
                                 job->stop_on_violation);
    if (job->stop_on_violation & 1)
      for (i = 0; i < COOP_NG; ++i)
        if (job->GMIN[(size_t)j * COOP_NG + i] < 0) {
          job->violator = j;
          __atomic_store_n(job->stop, 1, __ATOMIC_RELAXED);
          return 0;
        }
  }
  return 0;
}

/* coop_ensemble on n_threads threads (at most 8); returns a violating scenario or -1. */
int coop_ensemble_mt(const double* S0, const double* v, const double* PM, const double* pc, const double* PK,
                     const int* order, int n_scen, double h, int n_steps, double* GMIN, int* steps,
                     double* S_END, int stop_on_violation, int n_threads) {
  pthread_t th[8];
  coop_job jobs[8];
  int t, stop = 0, best = -1, best_pos = n_scen, o, started[8];
  if (n_threads > 8) n_threads = 8;
  if (n_threads < 2 || n_scen < 2)
    return coop_ensemble(S0, v, PM, pc, PK, order, n_scen, h, n_steps, GMIN, steps, S_END, stop_on_violation);
  for (t = 0; t < n_threads; ++t) {
    jobs[t].S0 = S0; jobs[t].v = v; jobs[t].PM = PM; jobs[t].pc = pc; jobs[t].PK = PK; jobs[t].order = order;
    jobs[t].n_scen = n_scen; jobs[t].first = t; jobs[t].stride = n_threads; jobs[t].n_steps = n_steps;
    jobs[t].stop_on_violation = stop_on_violation; jobs[t].violator = -1; jobs[t].h = h;
    jobs[t].GMIN = GMIN; jobs[t].S_END = S_END; jobs[t].steps = steps; jobs[t].stop = &stop;
  }
  for (t = 1; t < n_threads; ++t) started[t] = pthread_create(&th[t], 0, coop_ensemble_worker, &jobs[t]) == 0;
  coop_ensemble_worker(&jobs[0]);
  for (t = 1; t < n_threads; ++t) {
    if (started[t]) pthread_join(th[t], 0);
    else coop_ensemble_worker(&jobs[t]);  /* no thread to be had: run its share here */
  }
  /* report the violator earliest in the order (the one move-to-front promotes) */
  for (t = 0; t < n_threads; ++t) {
    if (jobs[t].violator < 0) continue;
    for (o = 0; o < n_scen; ++o) if (order[o] == jobs[t].violator) break;
    if (o < best_pos) { best_pos = o; best = jobs[t].violator; }
  }
  return best;
}

#define COOP_MAX_DELAY 256

/* Sampled, delayed ensemble prediction: for each scenario (in the given
   order), n_samples controller samples of n_sub plant steps of length h from
   S0 row j, starting from a copy of the actuator FIFO (wbuf0, 4 * (delay + 1)
   values, head at wpos0; delay <= COOP_MAX_DELAY), then n_cont continuous
   closed-loop steps of length h_cont (coop_rollout) from where it ended.
   Running margin minima into GMIN rows, steps (plant steps + continuous
   steps) and last states; flags bit 0 (stop on violation) stops the call at the first
   violation in any scenario; bit 1 applies the terminal condition to the continuous rest (it
   must enter the continuous loop's certified set, coop_rollout's bit 1: evidence, not proof,
   that the sampled loop stays there), bit 4 runs that rest on past entry (coop_rollout's bit 4).  Returns the violating scenario or -1. */
int coop_ensemble_sampled(const double* S0, const double* v, const double* PM, const double* pc,
                          const double* PK, const int* order, int n_scen, double h, int n_sub, int n_samples,
                          const double* wbuf0, int wpos0, int delay, double h_cont, int n_cont,
                          double* GMIN, int* steps, double* S_END, int flags) {
  double s[COOP_NS], sn[COOP_NS], g[COOP_NG], w[4], buf[4 * (COOP_MAX_DELAY + 1)], gc[COOP_NG];
  const casadi_real* arg[COOP_SZ_ARG_MAX];
  casadi_real* res[COOP_SZ_RES_MAX];
  int o, j, k, q, i, pos, slot, taken, violated, stop_on_violation = flags & 1;
  const double *pm, *pk;
  double* gmin;
  if (delay > COOP_MAX_DELAY) return -2;
  for (o = 0; o < n_scen; ++o) {
    j = order[o];
    pm = PM + (size_t)j * COOP_NPM;
    pk = PK + (size_t)j * COOP_NPK;
    gmin = GMIN + (size_t)j * COOP_NG;
    memcpy(s, S0 + (size_t)j * COOP_NS, sizeof(s));
    memcpy(buf, wbuf0, sizeof(double) * 4 * (size_t)(delay + 1));
    pos = wpos0;
    for (i = 0; i < COOP_NG; ++i) gmin[i] = 1e300;
    taken = 0;
    violated = 0;
    for (k = 0; k < n_samples && !violated; ++k) {
      arg[0] = s; arg[1] = v; arg[2] = pm; arg[3] = pc; res[0] = w;
      coop_ctrl(arg, res, coop_iw2, coop_w2, 0);
      slot = pos;
      memcpy(buf + 4 * slot, w, sizeof(w));
      pos = (slot + 1) % (delay + 1);
      memcpy(w, buf + 4 * pos, sizeof(w));
      for (q = 0; q < n_sub; ++q) {
        arg[0] = s; arg[1] = w; arg[2] = v; arg[3] = pm; arg[4] = pc; arg[5] = pk; arg[6] = &h;
        res[0] = sn; res[1] = g;
        coop_plant_step(arg, res, coop_iw3, coop_w3, 0);
        coop_nan_low(g);
        memcpy(s, sn, sizeof(s));
        ++taken;
        for (i = 0; i < COOP_NG; ++i) {
          if (g[i] < gmin[i]) gmin[i] = g[i];
          if (g[i] < 0) violated = 1;
        }
        if (violated && stop_on_violation) break;
      }
      if (!stop_on_violation) violated = 0;
    }
    if (!(violated && stop_on_violation) && n_cont > 0) {
      /* flags bit 1: the terminal condition on the continuous rest (coop_rollout's) */
      taken += coop_rollout(s, v, pm, pc, pk, h_cont, n_cont, 0, 0, gc, sn, flags & 19);
      memcpy(s, sn, sizeof(s));
      for (i = 0; i < COOP_NG; ++i) if (gc[i] < gmin[i]) gmin[i] = gc[i];
    }
    steps[j] = taken;
    memcpy(S_END + (size_t)j * COOP_NS, s, sizeof(s));
    if (stop_on_violation)
      for (i = 0; i < COOP_NG; ++i) if (gmin[i] < 0) return j;
  }
  return -1;
}

static __thread casadi_real coop_w5[COOP_SZ_W5];
static __thread casadi_int coop_iw5[COOP_SZ_IW5 + 1];

/* The rest-point residual and margins (coop_rest) at n points: alpha[i], z[i],
   V[2i..], PM row i, PK row i, the controller pc shared; outputs by point. */
void coop_rest_batch(int n, const double* alpha, const double* z, const double* V, const double* PM,
                     const double* pc, const double* PK, double* acc, double* dacc, double* dz,
                     double* ratio, double* G) {
  const casadi_real* arg[COOP_SZ_ARG_MAX];
  casadi_real* res[COOP_SZ_RES_MAX];
  int i;
  for (i = 0; i < n; ++i) {
    arg[0] = alpha + i; arg[1] = z + i; arg[2] = V + 2 * (size_t)i; arg[3] = PM + (size_t)i * COOP_NPM;
    arg[4] = pc; arg[5] = PK + (size_t)i * COOP_NPK;
    res[0] = acc + i; res[1] = dacc + i; res[2] = dz + i; res[3] = ratio + i; res[4] = G + (size_t)i * COOP_NG;
    coop_rest(arg, res, coop_iw5, coop_w5, 0);
  }
}

static __thread casadi_real coop_w6[COOP_SZ_W6];
static __thread casadi_int coop_iw6[COOP_SZ_IW6 + 1];

/* The constraint margins at n states (rows of S) with one reference and parameter set. */
void coop_margins_batch(int n, const double* S, const double* v, const double* pm, const double* pc,
                        const double* pk, double* G) {
  const casadi_real* arg[COOP_SZ_ARG_MAX];
  casadi_real* res[COOP_SZ_RES_MAX];
  int i;
  arg[1] = v; arg[2] = pm; arg[3] = pc; arg[4] = pk;
  for (i = 0; i < n; ++i) {
    arg[0] = S + (size_t)i * COOP_NS;
    res[0] = G + (size_t)i * COOP_NG;
    coop_margins(arg, res, coop_iw6, coop_w6, 0);
  }
}

static __thread casadi_real coop_w4[COOP_SZ_W4];
static __thread casadi_int coop_iw4[COOP_SZ_IW4 + 1];

/* the dense linearization of coop_lin into caller arrays (column-major) */
int coop_linearize(const double* s, const double* v, const double* pm, const double* pc, const double* pk,
                   double* A, double* B, double* f, double* g, double* Gs, double* Gv) {
  const casadi_real* arg[COOP_SZ_ARG_MAX];
  casadi_real* res[COOP_SZ_RES_MAX];
  arg[0] = s; arg[1] = v; arg[2] = pm; arg[3] = pc; arg[4] = pk;
  res[0] = A; res[1] = B; res[2] = f; res[3] = g; res[4] = Gs; res[5] = Gv;
  return coop_lin(arg, res, coop_iw4, coop_w4, 0);
}

static __thread casadi_real coop_w_rhs[COOP_SZ_W_RHS];
static __thread casadi_int coop_iw_rhs[COOP_SZ_IW_RHS + 1];

/* the closed loop with ground contact and its Jacobian (coop_rhs), for the reference integrator */
int coop_reference_rhs(const double* s, const double* v, const double* pm, const double* pc, double* f,
                       double* J) {
  const casadi_real* arg[COOP_SZ_ARG_MAX];
  casadi_real* res[COOP_SZ_RES_MAX];
  arg[0] = s; arg[1] = v; arg[2] = pm; arg[3] = pc;
  res[0] = f; res[1] = J;
  return coop_rhs(arg, res, coop_iw_rhs, coop_w_rhs, 0);
}

/* Sampled-data controller: n_samples samples; at each, the controller reads
   s + noise[k] (noise may be NULL), its command enters a FIFO of length
   delay + 1 (wbuf, 4 * (delay + 1) values, carried across calls; head at
   *wpos), the oldest command is held over n_sub plant steps of length h. */
int coop_sampled_rollout(const double* s0, const double* v, const double* pm, const double* pc,
                         const double* pk, double h, int n_sub, int n_samples, const double* noise,
                         int delay, double* wbuf, int* wpos, double* S_out, double* G_out,
                         double* gmin, double* s_end) {
  double s[COOP_NS], sn[COOP_NS], y[COOP_NS], g[COOP_NG], w[4];
  const casadi_real* arg[COOP_SZ_ARG_MAX];
  casadi_real* res[COOP_SZ_RES_MAX];
  int k, j, i, step = 0, slot;
  memcpy(s, s0, sizeof(s));
  for (i = 0; i < COOP_NG; ++i) gmin[i] = 1e300;
  for (k = 0; k < n_samples; ++k) {
    for (i = 0; i < COOP_NS; ++i) y[i] = s[i] + (noise ? noise[(size_t)k * COOP_NS + i] : 0.0);
    arg[0] = y; arg[1] = v; arg[2] = pm; arg[3] = pc; res[0] = w;
    coop_ctrl(arg, res, coop_iw2, coop_w2, 0);
    slot = *wpos;
    memcpy(wbuf + 4 * slot, w, sizeof(w));           /* newest command */
    *wpos = (slot + 1) % (delay + 1);
    memcpy(w, wbuf + 4 * (*wpos), sizeof(w));        /* oldest one is applied */
    for (j = 0; j < n_sub; ++j) {
      arg[0] = s; arg[1] = w; arg[2] = v; arg[3] = pm; arg[4] = pc; arg[5] = pk; arg[6] = &h;
      res[0] = sn; res[1] = g;
      coop_plant_step(arg, res, coop_iw3, coop_w3, 0);
      coop_nan_low(g);
      memcpy(s, sn, sizeof(s));
      for (i = 0; i < COOP_NG; ++i) if (g[i] < gmin[i]) gmin[i] = g[i];
      if (S_out) memcpy(S_out + (size_t)step * COOP_NS, s, sizeof(s));
      if (G_out) memcpy(G_out + (size_t)step * COOP_NG, g, sizeof(g));
      ++step;
    }
  }
  memcpy(s_end, s, sizeof(s));
  return step;
}

/* The Lyapunov ERG's update (governors/erg.py: LyapunovERG._update_python and _delta, the same arithmetic
 * in the same order; equal to rounding, since libm's hypot, these sums and numpy's BLAS products may
 * differ in the last bit).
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

static double coop_ramp(double x) { return (0.0 > x) ? 0.0 : x; }  /* Python's max(x, 0.0) */

int coop_lyapunov_update(int n, int G, const double* grid, const double* Gamma, const double* gbar,
                         const double* cells, const double* opt, const double* s, double* io) {
  double kappa = opt[0], eta = opt[1], infl = opt[2], sm = opt[3], lo = opt[4], hi = opt[5];
  double xlo = opt[6], xhi = opt[7], period = opt[8];
  double vx = io[0], va = io[1], tx = io[2], ta = io[3], backoff = io[4];
  double delta, dx, da, scale, rx, ra, span, kk, sx, sa, dist, cx, ca;
  int it;
  if (n > 16) return -1;
  delta = coop_erg_delta(n, G, grid, Gamma, gbar, cells, kappa, s, vx, va);
  io[5] = delta;
  /* the navigation field (ExplicitRG._navigation) */
  dx = tx - vx; da = ta - va;
  scale = hypot(dx, da);
  if (eta > scale) scale = eta;
  rx = dx / scale; ra = da / scale;
  span = infl - sm;
  ra += coop_ramp((infl - (va - lo)) / span) - coop_ramp((infl - (hi - va)) / span);
  if (isfinite(xlo))
    rx += coop_ramp((infl - (vx - xlo)) / span) - coop_ramp((infl - (xhi - vx)) / span);
  kk = period * delta * backoff;
  sx = kk * rx; sa = kk * ra;
  dist = hypot(dx, da);
  for (it = 0; it < 12; ++it) {
    if (hypot(sx, sa) > dist && dist > 0 && sx * dx + sa * da > 0) { cx = tx; ca = ta; }
    else { cx = vx + sx; ca = va + sa; }
    if (coop_erg_delta(n, G, grid, Gamma, gbar, cells, kappa, s, cx, ca) > 0) {
      io[0] = cx; io[1] = ca;
      io[4] = (2.0 * backoff < 1.0) ? 2.0 * backoff : 1.0;
      return 1;
    }
    sx = 0.5 * sx; sa = 0.5 * sa;
    backoff = (1e-4 > 0.5 * backoff) ? 1e-4 : 0.5 * backoff;
  }
  io[4] = backoff;
  return 0;
}

/* The bisection RG's search on the nominal prediction (governors/bisection.py: BisectionRG._update and
 * its searches, ported; the same candidates, computed with the same arithmetic, in the same order, so
 * the same decisions and rollout counts).  d = target - v.  flags: bit 0 warm_start, bit 1 the last
 * search found no grid point admissible (last_small), bit 2 it stopped short of c = 1 (last_partial),
 * bit 3 the terminal condition (coop_rollout's bit 1), bit 4 it held the reference (last_hold: c = 0),
 * bit 5 run on past entry (coop_rollout's bit 4: early_termination = false).  Writes c (1: the
 * target itself) and the rollouts run; returns 1
 * when nothing, not even v, is admissible (the inadmissible hold), 0 otherwise, -1 for a grid < 1. */
typedef struct {
  const double *s, *v, *target, *pm, *pc, *pk;
  double d[2], h;
  int n_steps, rollout_flags, rollouts;
} coop_bis;

static int coop_bis_check(coop_bis* b, const double* cand) {
  double gmin[COOP_NG], s_end[COOP_NS];
  int i;
  ++b->rollouts;
  coop_rollout(b->s, cand, b->pm, b->pc, b->pk, b->h, b->n_steps, 0, 0, gmin, s_end, b->rollout_flags);
  for (i = 0; i < COOP_NG; ++i) if (!(gmin[i] >= 0.0)) return 0;
  return 1;
}

static int coop_bis_at(coop_bis* b, double c) {  /* v + c d, as numpy's self.v + c * direction */
  double cand[2];
  cand[0] = b->v[0] + c * b->d[0];
  cand[1] = b->v[1] + c * b->d[1];
  return coop_bis_check(b, cand);
}

/* The geometric bracket below hi (BisectionRG._geometric_steps): c = hi/2, hi/4, ... while c * span >= min_step;
   returns how many (at most 1100) were written to steps, decreasing. */
static int coop_geometric_steps(double hi, double span, double min_step, double* steps) {
  double c = 0.5 * hi;
  int n = 0;
  while (c * span >= min_step && c > 0.0 && n < 1100) { steps[n++] = c; c *= 0.5; }
  return n;
}

int coop_bisection(const double* s, const double* v, const double* target, const double* pm, const double* pc,
                   const double* pk, double h, int n_steps, int flags, int grid, double tol, double min_step,
                   double* c_out, int* rollouts) {
  coop_bis b;
  int warm = flags & 1, last_small = flags & 2, last_partial = flags & 4, last_hold = flags & 16, full_last;
  int smallest_ok = 0;
  double lo, hi, mid, span, steps[1100];
  int n = 0, k, klo, khi, stride, kmid, ok, bad, j;
  if (grid < 1) return -1;
  b.s = s; b.v = v; b.target = target; b.pm = pm; b.pc = pc; b.pk = pk; b.h = h; b.n_steps = n_steps;
  b.rollout_flags = 1 | ((flags & 8) ? 2 : 0) | ((flags & 32) ? 16 : 0);
  b.rollouts = 0;
  b.d[0] = target[0] - v[0];
  b.d[1] = target[1] - v[1];
  span = fabs(b.d[0]) >= fabs(b.d[1]) ? fabs(b.d[0]) : fabs(b.d[1]);  /* max |d| */
  full_last = warm && last_partial;
  *c_out = 1.0;
  if (!full_last && coop_bis_check(&b, target)) { *rollouts = b.rollouts; return 0; }
  if (warm && last_small && last_hold) {    /* after a hold: the geometric bracket's smallest step first */
    n = coop_geometric_steps(1.0 / grid, span, min_step, steps);
    if (n > 0) {
      if (!coop_bis_at(&b, steps[n - 1])) { *c_out = 0.0; goto held; }
      smallest_ok = 1;   /* known admissible: if the search below finds k = 0, its bracket is this one */
    }
  }
  if (warm && last_small) {                 /* _small_first_search */
    if (!coop_bis_at(&b, 1.0 / grid)) k = 0;
    else {
      klo = 1; khi = grid; stride = 1;
      while (klo + stride < khi) {
        if (coop_bis_at(&b, (double)(klo + stride) / grid)) { klo += stride; stride *= 2; }
        else { khi = klo + stride; break; }
      }
      while (khi - klo > 1) {
        kmid = (klo + khi) / 2;
        if (coop_bis_at(&b, (double)kmid / grid)) klo = kmid; else khi = kmid;
      }
      k = klo;
    }
    lo = (double)k / grid;
    hi = (double)(k + 1) / grid;
  } else {                                  /* the plain bisection */
    lo = 0.0; hi = 1.0;
    while (hi - lo > tol) {
      mid = 0.5 * (lo + hi);
      if (coop_bis_at(&b, mid)) lo = mid; else hi = mid;
    }
  }
  if (full_last && lo == (double)(grid - 1) / grid && coop_bis_check(&b, target)) {
    *rollouts = b.rollouts; return 0;
  }
  if (lo == 0.0) {                          /* the geometric bracket towards 0 */
    n = coop_geometric_steps(hi, span, min_step, steps);
    if (warm) {                             /* _largest_admissible: smallest first */
      j = -1;
      if (n > 0 && (smallest_ok || coop_bis_at(&b, steps[n - 1]))) {
        ok = n - 1; bad = -1;
        while (ok - bad > 1) {
          kmid = (ok + bad) / 2;
          if (coop_bis_at(&b, steps[kmid])) ok = kmid; else bad = kmid;
        }
        j = ok;
      }
      lo = j >= 0 ? steps[j] : 0.0;
    } else {
      for (j = 0; j < n; ++j) if (coop_bis_at(&b, steps[j])) { lo = steps[j]; break; }
    }
  }
  *c_out = lo;
held:
  if (*c_out == 0.0 && !coop_bis_check(&b, v)) { *rollouts = b.rollouts; return 1; }
  *rollouts = b.rollouts;
  return 0;
}
