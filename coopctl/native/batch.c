/* batch.c -- batches of generated functions for Python: rest points, margins at many states, the
 * linearization, the reference integrator's right-hand side.  Uses the generated code only.  Joined
 * after ensemble.c (see step.c). */

/* The rest-point residual and margins (coop_rest) at n points: alpha[i], z[i],
   V[2i..], PM row i, PK row i, the controller pc shared; outputs by point. */
void coop_rest_batch(int n, const double* alpha, const double* z, const double* V, const double* PM,
                     const double* pc, const double* PK, double* acc, double* dacc, double* dz,
                     double* ratio, double* G) {
  casadi_real coop_w5[COOP_SZ_W5];
  casadi_int coop_iw5[COOP_SZ_IW5 + 1];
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

/* The constraint margins at n states (rows of S) with one reference and parameter set. */
void coop_margins_batch(int n, const double* S, const double* v, const double* pm, const double* pc,
                        const double* pk, double* G) {
  casadi_real coop_w6[COOP_SZ_W6];
  casadi_int coop_iw6[COOP_SZ_IW6 + 1];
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

/* the dense linearization of coop_lin into caller arrays (column-major) */
int coop_linearize(const double* s, const double* v, const double* pm, const double* pc, const double* pk,
                   double* A, double* B, double* f, double* g, double* Gs, double* Gv) {
  casadi_real coop_w4[COOP_SZ_W4];
  casadi_int coop_iw4[COOP_SZ_IW4 + 1];
  const casadi_real* arg[COOP_SZ_ARG_MAX];
  casadi_real* res[COOP_SZ_RES_MAX];
  arg[0] = s; arg[1] = v; arg[2] = pm; arg[3] = pc; arg[4] = pk;
  res[0] = A; res[1] = B; res[2] = f; res[3] = g; res[4] = Gs; res[5] = Gv;
  return coop_lin(arg, res, coop_iw4, coop_w4, 0);
}

/* the closed loop with ground contact and its Jacobian (coop_rhs), for the reference integrator */
int coop_reference_rhs(const double* s, const double* v, const double* pm, const double* pc, double* f,
                       double* J) {
  casadi_real coop_w_rhs[COOP_SZ_W_RHS];
  casadi_int coop_iw_rhs[COOP_SZ_IW_RHS + 1];
  const casadi_real* arg[COOP_SZ_ARG_MAX];
  casadi_real* res[COOP_SZ_RES_MAX];
  arg[0] = s; arg[1] = v; arg[2] = pm; arg[3] = pc;
  res[0] = f; res[1] = J;
  return coop_rhs(arg, res, coop_iw_rhs, coop_w_rhs, 0);
}
