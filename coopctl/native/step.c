/* step.c -- one step of the closed loop, and what a step needs: coopctl's C driver, first of its files.
 *
 * The native layer's C is these files joined in the order of coopctl.native.DRIVER_FILES (step.c,
 * modal.c, certificate.c, rollout.c, ensemble.c, batch.c, navigation.c, erg.c, search.c, trajectory.c, entry.c,
 * library.c) after CasADi's generated
 * functions (coop_step, coop_ctrl, coop_plant_step, coop_lin, coop_rest, coop_rhs, coop_margins,
 * coop_fsal_feedforward, coop_fsal_nominal, coop_first, coop_beta_d, coop_branch, coop_branch_h,
 * coop_pre_feedforward, coop_pre_nominal) and the COOP_* size macros, into one translation unit:
 * a file may use what the files before it define (the join order is the dependency order), and none
 * is compiled alone.  step.c, modal.c, certificate.c, rollout.c, search.c, navigation.c and trajectory.c are also
 * the C export's
 * (coopctl.export: the same text in its coopgov_model.c), so they follow its rules: C99,
 * -Wall -Wextra -Werror clean, no malloc, no mutable static state (CasADi's work arrays are each
 * caller's stack arrays, the certificates' cache is passed in).
 *
 * Here: the NaN rule for margins, the step with its substep redo (coop_advance), the first stage and
 * the per-rollout step constants, the FSAL step (coop_advance_fsal) and the margins at a state. */
#include <stdlib.h>
#include <string.h>
#include <math.h>

/* a NaN margin (a prediction that blew up) counts as a violation: comparisons with NaN are false, so
   it would otherwise pass every "g < 0" test and never reach the running minimum */
static void coop_nan_low(double* g) {
  int i;
  for (i = 0; i < COOP_NG; ++i) if (g[i] != g[i]) g[i] = -1e300;
}

/* one step of length h; redone in COOP_SUB substeps when the torque
   saturation regime changes inside it */
static void coop_advance(const double* s, const double* v, const double* pm, const double* pc,
                         const double* pk, double h, double* sn, double* g, double* g0) {
  casadi_real coop_w[COOP_SZ_W];
  casadi_int coop_iw[COOP_SZ_IW + 1];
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

/* the first stage at s (coop_first): the right-hand side f, stiff rate and regime a step from s starts with;
   fst holds f (COOP_NS values), then lambda, then the regime */
static void coop_first_stage(const double* s, const double* v, const double* pm, const double* pc, double* fst) {
  casadi_real coop_w8[COOP_SZ_W8];
  casadi_int coop_iw8[COOP_SZ_IW8 + 1];
  const casadi_real* arg[COOP_SZ_ARG_MAX];
  casadi_real* res[COOP_SZ_RES_MAX];
  arg[0] = s; arg[1] = v; arg[2] = pm; arg[3] = pc;
  res[0] = fst; res[1] = fst + COOP_NS; res[2] = fst + COOP_NS + 1;
  coop_first(arg, res, coop_iw8, coop_w8, 0);
}

/* what the FSAL step of pc's thrust law needs of (v, pm, pc, pk, h) alone (coop_pre_<law>, see
   kernel.hoisted_fsal_functions): computed once per rollout, read by every step */
static void coop_step_constants(const double* v, const double* pm, const double* pc, const double* pk, double h,
                                double* q) {
  casadi_real coop_w_pre[COOP_SZ_W_PRE];
  casadi_int coop_iw_pre[COOP_SZ_IW_PRE + 1];
  const casadi_real* arg[COOP_SZ_ARG_MAX];
  casadi_real* res[COOP_SZ_RES_MAX];
  arg[0] = v; arg[1] = pm; arg[2] = pc; arg[3] = pk; arg[4] = &h;
  res[0] = q;
  if (COOP_LAW_FF(pc)) coop_pre_feedforward(arg, res, coop_iw_pre, coop_w_pre, 0);
  else coop_pre_nominal(arg, res, coop_iw_pre, coop_w_pre, 0);
}

/* coop_advance with the first stage carried from the previous step (coop_fsal, same numbers): fst is
   the first stage at s, and fst_next receives the one at sn (COOP_NS + 2 values each); q holds
   coop_step_constants(v, pm, pc, pk, h) */
static void coop_advance_fsal(const double* s, const double* v, const double* pm, const double* pc,
                              const double* pk, double h, const double* q, double* sn, double* g,
                              const double* fst, double* fst_next) {
  casadi_real coop_w7[COOP_SZ_W7];
  casadi_int coop_iw7[COOP_SZ_IW7 + 1];
  const casadi_real* arg[COOP_SZ_ARG_MAX];
  casadi_real* res[COOP_SZ_RES_MAX];
  double sw;
  arg[0] = s; arg[1] = v; arg[2] = pm; arg[3] = pc; arg[4] = pk; arg[5] = &h;
  arg[6] = fst; arg[7] = fst + COOP_NS; arg[8] = fst + COOP_NS + 1; arg[9] = q;
  res[0] = sn; res[1] = g; res[2] = &sw;
  res[3] = fst_next; res[4] = fst_next + COOP_NS; res[5] = fst_next + COOP_NS + 1;
  /* one specialization per thrust law (kernel.hoisted_fsal_functions): the other law's branches
     folded away */
  if (COOP_LAW_FF(pc)) coop_fsal_feedforward(arg, res, coop_iw7, coop_w7, 0);
  else coop_fsal_nominal(arg, res, coop_iw7, coop_w7, 0);
  if (sw == 0.0) return;
  coop_advance(s, v, pm, pc, pk, h, sn, g, 0);   /* the substeps, as without the carried stage */
  coop_first_stage(sn, v, pm, pc, fst_next);
}

/* the constraint margins at s (coop_margins) */
static void coop_margins_at(const double* s, const double* v, const double* pm, const double* pc, const double* pk,
                            double* g) {
  casadi_real coop_w9[COOP_SZ_W6];
  casadi_int coop_iw9[COOP_SZ_IW6 + 1];
  const casadi_real* arg[COOP_SZ_ARG_MAX];
  casadi_real* res[COOP_SZ_RES_MAX];
  arg[0] = s; arg[1] = v; arg[2] = pm; arg[3] = pc; arg[4] = pk;
  res[0] = g;
  coop_margins(arg, res, coop_iw9, coop_w9, 0);
}
