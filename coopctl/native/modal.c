/* modal.c -- the eigen-decomposition of a small real matrix (eigenvalues by the shifted QR algorithm,
 * eigenvectors by inverse iteration, the inverse of the eigenvector matrix), for the certificate's
 * modal Lyapunov function (certificate.c), and the LU factorizations it uses (the real one is also
 * certificate.c's Newton and Lyapunov solve).  Plant-free; C99 without complex.h (a two-double struct:
 * the C export's compilers need not have C99's complex types), no malloc, no static state.  Compiled
 * where the certificate is (COOP_CERTIFIES): elsewhere nothing calls it, and -Werror refuses unused
 * static functions. */
#if COOP_CERTIFIES

#define COOP_MODAL_N 8   /* the largest matrix it decomposes (the rod's certificate uses 6) */

typedef struct { double re, im; } coop_cx;

static coop_cx coop_cx_make(double re, double im) { coop_cx z; z.re = re; z.im = im; return z; }
static coop_cx coop_cx_add(coop_cx a, coop_cx b) { return coop_cx_make(a.re + b.re, a.im + b.im); }
static coop_cx coop_cx_sub(coop_cx a, coop_cx b) { return coop_cx_make(a.re - b.re, a.im - b.im); }
static coop_cx coop_cx_mul(coop_cx a, coop_cx b) {
  return coop_cx_make(a.re * b.re - a.im * b.im, a.re * b.im + a.im * b.re);
}
static coop_cx coop_cx_conj(coop_cx a) { return coop_cx_make(a.re, -a.im); }
static double coop_cx_abs(coop_cx a) { return sqrt(a.re * a.re + a.im * a.im); }  /* (no hypot in the export) */
static coop_cx coop_cx_div(coop_cx a, coop_cx b) {
  /* Smith's division: no overflow from squaring |b| */
  double r, d;
  if (fabs(b.re) >= fabs(b.im)) {
    r = b.im / b.re; d = b.re + b.im * r;
    return coop_cx_make((a.re + a.im * r) / d, (a.im - a.re * r) / d);
  }
  r = b.re / b.im; d = b.im + b.re * r;
  return coop_cx_make((a.re * r + a.im) / d, (a.im * r - a.re) / d);
}
static coop_cx coop_cx_sqrt(coop_cx a) {
  double m = coop_cx_abs(a), t;
  if (m == 0.0) return coop_cx_make(0.0, 0.0);
  t = sqrt(0.5 * (m + fabs(a.re)));
  if (a.re >= 0.0) return coop_cx_make(t, a.im / (2.0 * t));
  return coop_cx_make(fabs(a.im) / (2.0 * t), a.im >= 0.0 ? t : -t);
}

static double coop_cx_l1(coop_cx a) { return fabs(a.re) + fabs(a.im); }   /* pivoting without a sqrt */

/* LU factorization with partial pivoting of the n x n complex M (row-major, in place: L's multipliers
   below the diagonal, U on and above it, the reciprocals of U's diagonal in inv, the row swaps in piv).
   A pivot below tiny is replaced by tiny (inverse iteration factors a matrix singular to rounding on
   purpose); with tiny = 0, 0 is returned for a zero pivot. */
static int coop_cx_lu(coop_cx* M, int n, double tiny, int* piv, coop_cx* inv) {
  int i, j, k, p;
  coop_cx t, m;
  for (k = 0; k < n; ++k) {
    p = k;
    for (i = k + 1; i < n; ++i) if (coop_cx_l1(M[i * n + k]) > coop_cx_l1(M[p * n + k])) p = i;
    piv[k] = p;
    if (p != k)
      for (j = 0; j < n; ++j) { t = M[k * n + j]; M[k * n + j] = M[p * n + j]; M[p * n + j] = t; }
    if (!(coop_cx_abs(M[k * n + k]) > tiny)) {
      if (!(tiny > 0.0)) return 0;
      M[k * n + k] = coop_cx_make(tiny, 0.0);
    }
    inv[k] = coop_cx_div(coop_cx_make(1.0, 0.0), M[k * n + k]);
    for (i = k + 1; i < n; ++i) {
      m = coop_cx_mul(M[i * n + k], inv[k]);
      M[i * n + k] = m;
      if (m.re == 0.0 && m.im == 0.0) continue;
      for (j = k + 1; j < n; ++j) M[i * n + j] = coop_cx_sub(M[i * n + j], coop_cx_mul(m, M[k * n + j]));
    }
  }
  return 1;
}

/* Solves (the factored) M x = b in place. */
static void coop_cx_lu_solve(const coop_cx* M, int n, const int* piv, const coop_cx* inv, coop_cx* b) {
  int i, k;
  coop_cx t;
  /* the rows were swapped whole (L's multipliers with them): P first, then L */
  for (k = 0; k < n; ++k) if (piv[k] != k) { t = b[k]; b[k] = b[piv[k]]; b[piv[k]] = t; }
  for (k = 0; k < n; ++k)
    for (i = k + 1; i < n; ++i) b[i] = coop_cx_sub(b[i], coop_cx_mul(M[i * n + k], b[k]));
  for (k = n - 1; k >= 0; --k) {
    t = b[k];
    for (i = k + 1; i < n; ++i) t = coop_cx_sub(t, coop_cx_mul(M[k * n + i], b[i]));
    b[k] = coop_cx_mul(t, inv[k]);
  }
}

/* LU factorization with partial pivoting of the real n x n M (row-major, in place: the multipliers below
   the diagonal, U on and above it; the row swaps in piv).  A pivot at or below tiny is replaced by tiny
   when replace is set (inverse iteration), else 0 is returned (singular).  With coop_lu_solve, the one
   real Gaussian elimination of the driver (certificate.c's coop_solve is these two). */
static int coop_lu(double* M, int n, double tiny, int replace, int* piv) {
  int i, j, k, p;
  double t, m;
  for (k = 0; k < n; ++k) {
    p = k;
    for (i = k + 1; i < n; ++i) if (fabs(M[i * n + k]) > fabs(M[p * n + k])) p = i;
    piv[k] = p;
    if (p != k)
      for (j = 0; j < n; ++j) { t = M[k * n + j]; M[k * n + j] = M[p * n + j]; M[p * n + j] = t; }
    if (!(fabs(M[k * n + k]) > tiny)) {
      if (!replace) return 0;
      M[k * n + k] = tiny;
    }
    for (i = k + 1; i < n; ++i) {
      m = M[i * n + k] / M[k * n + k];
      M[i * n + k] = m;
      if (m == 0.0) continue;
      for (j = k + 1; j < n; ++j) M[i * n + j] -= m * M[k * n + j];
    }
  }
  return 1;
}

/* Solves (the factored) M x = b in place. */
static void coop_lu_solve(const double* M, int n, const int* piv, double* b) {
  int i, k;
  double t;
  for (k = 0; k < n; ++k) if (piv[k] != k) { t = b[k]; b[k] = b[piv[k]]; b[piv[k]] = t; }
  for (k = 0; k < n; ++k)
    for (i = k + 1; i < n; ++i) b[i] -= M[i * n + k] * b[k];
  for (k = n - 1; k >= 0; --k) {
    t = b[k];
    for (i = k + 1; i < n; ++i) t -= M[k * n + i] * b[i];
    b[k] = t / M[k * n + k];
  }
}

/* The eigenvalues of the real n x n matrix A (row-major): Hessenberg form by stabilized elimination,
   then the complex QR algorithm with Wilkinson shifts and deflation.  1 on convergence. */
static int coop_eigenvalues(const double* A, int n, coop_cx* lam) {
  double R[COOP_MODAL_N * COOP_MODAL_N], y, t;
  coop_cx H[COOP_MODAL_N * COOP_MODAL_N], cs[COOP_MODAL_N], sn[COOP_MODAL_N], mu, a, b, c, d, tr, half, dsc, m1,
      m2, x1, x2, t1, t2;
  int i, j, k, m, p, lo, hi, it = 0, total = 0;
  memcpy(R, A, (size_t)(n * n) * sizeof(double));
  for (m = 1; m < n - 1; ++m) {              /* elimination below the subdiagonal, column m - 1 */
    p = m;
    for (i = m + 1; i < n; ++i) if (fabs(R[i * n + m - 1]) > fabs(R[p * n + m - 1])) p = i;
    if (p != m) {                            /* the similarity P R P: rows, then columns */
      for (j = 0; j < n; ++j) { t = R[p * n + j]; R[p * n + j] = R[m * n + j]; R[m * n + j] = t; }
      for (i = 0; i < n; ++i) { t = R[i * n + p]; R[i * n + p] = R[i * n + m]; R[i * n + m] = t; }
    }
    if (R[m * n + m - 1] == 0.0) continue;
    for (i = m + 1; i < n; ++i) {
      y = R[i * n + m - 1] / R[m * n + m - 1];
      if (y == 0.0) continue;
      for (j = 0; j < n; ++j) R[i * n + j] -= y * R[m * n + j];   /* row i -= y row m */
      for (j = 0; j < n; ++j) R[j * n + m] += y * R[j * n + i];   /* column m += y column i */
    }
  }
  for (i = 0; i < n; ++i)
    for (j = 0; j < n; ++j) H[i * n + j] = coop_cx_make(j + 1 < i ? 0.0 : R[i * n + j], 0.0);
  hi = n - 1;
  while (hi >= 0) {
    for (lo = hi; lo > 0; --lo) {              /* a negligible subdiagonal splits the window */
      t = coop_cx_abs(H[lo * n + lo]) + coop_cx_abs(H[(lo - 1) * n + lo - 1]);
      if (coop_cx_abs(H[lo * n + lo - 1]) <= 1e-15 * (t > 0.0 ? t : 1.0)) break;
    }
    if (lo == hi) { lam[hi] = H[hi * n + hi]; --hi; it = 0; continue; }
    if (++it > 60 || ++total > 60 * n) return 0;
    a = H[(hi - 1) * n + hi - 1]; b = H[(hi - 1) * n + hi]; c = H[hi * n + hi - 1]; d = H[hi * n + hi];
    /* the trailing 2 x 2's eigenvalues (a + d)/2 +- sqrt(((a - d)/2)^2 + b c): not sqrt(tr^2/4 - det), whose
       cancellation loses a gap or an imaginary part below 1e-8 of the eigenvalues (the QR then stalls) */
    tr = coop_cx_mul(coop_cx_make(0.5, 0.0), coop_cx_add(a, d));
    half = coop_cx_mul(coop_cx_make(0.5, 0.0), coop_cx_sub(a, d));
    dsc = coop_cx_sqrt(coop_cx_add(coop_cx_mul(half, half), coop_cx_mul(b, c)));
    m1 = coop_cx_add(tr, dsc); m2 = coop_cx_sub(tr, dsc);
    mu = coop_cx_abs(coop_cx_sub(m1, d)) <= coop_cx_abs(coop_cx_sub(m2, d)) ? m1 : m2;  /* Wilkinson's */
    if (it % 11 == 10)                          /* an exceptional shift out of a cycle */
      mu = coop_cx_add(d, coop_cx_make(coop_cx_abs(c), 0.0));
    for (k = lo; k <= hi; ++k) H[k * n + k] = coop_cx_sub(H[k * n + k], mu);
    for (k = lo; k < hi; ++k) {                 /* H - mu I = Q R by Givens rotations: R ... */
      x1 = H[k * n + k]; x2 = H[(k + 1) * n + k];
      t = sqrt(x1.re * x1.re + x1.im * x1.im + x2.re * x2.re + x2.im * x2.im);
      if (t == 0.0) { cs[k] = coop_cx_make(1.0, 0.0); sn[k] = coop_cx_make(0.0, 0.0); continue; }
      cs[k] = coop_cx_make(x1.re / t, x1.im / t); sn[k] = coop_cx_make(x2.re / t, x2.im / t);
      for (j = k; j <= hi; ++j) {
        t1 = H[k * n + j]; t2 = H[(k + 1) * n + j];
        H[k * n + j] = coop_cx_add(coop_cx_mul(coop_cx_conj(cs[k]), t1), coop_cx_mul(coop_cx_conj(sn[k]), t2));
        H[(k + 1) * n + j] = coop_cx_sub(coop_cx_mul(cs[k], t2), coop_cx_mul(sn[k], t1));
      }
    }
    for (k = lo; k < hi; ++k)                   /* ... then R Q + mu I */
      for (i = lo; i <= (k + 1 < hi ? k + 1 : hi); ++i) {
        t1 = H[i * n + k]; t2 = H[i * n + k + 1];
        H[i * n + k] = coop_cx_add(coop_cx_mul(t1, cs[k]), coop_cx_mul(t2, sn[k]));
        H[i * n + k + 1] = coop_cx_sub(coop_cx_mul(t2, coop_cx_conj(cs[k])), coop_cx_mul(t1, coop_cx_conj(sn[k])));
      }
    for (k = lo; k <= hi; ++k) H[k * n + k] = coop_cx_add(H[k * n + k], mu);
  }
  return 1;
}

/* The eigen-decomposition A = V diag(lam) W, W = V^-1, of a real n x n matrix (row-major) with n
   distinct eigenvalues: conjugate pairs exactly conjugate (their vectors too), real ones real.  V's
   columns are scaled to unit norm in the coordinates e_i / scale_i.  1 on success; 0 when the QR
   iteration fails, the eigenvalues are not distinct enough to give independent vectors, or a
   residual exceeds 1e-8: |A v - lam v| relative to |A| |v|, |V W - I| absolute. */
static int coop_modal(const double* A, int n, const double* scale, coop_cx* lam, coop_cx* V, coop_cx* W) {
  coop_cx M[COOP_MODAL_N * COOP_MODAL_N], x[COOP_MODAL_N], r;
  double an = 0.0, nrm, tiny, err;
  int i, j, k, it, done[COOP_MODAL_N] = {0};
  if (n > COOP_MODAL_N || !coop_eigenvalues(A, n, lam)) return 0;
  for (i = 0; i < n * n; ++i) an = fmax(an, fabs(A[i]));
  if (!(an > 0.0)) return 0;
  tiny = 1e-14 * an;
  for (k = 0; k < n; ++k) {                     /* pair the conjugates, make the real ones real */
    if (done[k]) continue;
    /* the complex QR leaves about eps |A| of imaginary noise on a real eigenvalue: below 1e3 eps |A| it is real */
    if (fabs(lam[k].im) <= 2.2e-13 * an) { lam[k].im = 0.0; done[k] = 1; continue; }
    for (j = -1, i = k + 1; i < n; ++i)
      if (!done[i] && (j < 0 || coop_cx_abs(coop_cx_sub(lam[i], coop_cx_conj(lam[k])))
                                    < coop_cx_abs(coop_cx_sub(lam[j], coop_cx_conj(lam[k])))))
        j = i;
    if (j < 0) return 0;
    r = coop_cx_make(0.5 * (lam[k].re + lam[j].re), 0.5 * (fabs(lam[k].im) + fabs(lam[j].im)));
    lam[k] = r; lam[j] = coop_cx_conj(r);       /* k: positive imaginary part, j its conjugate */
    done[k] = 2 + j; done[j] = 2 + k;          /* 2 + its partner: a pair */
  }
  for (k = 0; k < n; ++k) {
    if (done[k] >= 2 && lam[k].im < 0.0) continue;   /* the conjugate of its partner's, below */
    /* inverse iteration at the eigenvalue itself, from a fixed generic start: two solves with one LU */
    if (lam[k].im == 0.0) {
      double Mr[COOP_MODAL_N * COOP_MODAL_N], xr[COOP_MODAL_N];
      for (i = 0; i < n; ++i) {
        xr[i] = 1.0 + 0.1 * i;
        for (j = 0; j < n; ++j) Mr[i * n + j] = A[i * n + j] - (i == j ? lam[k].re : 0.0);
      }
      int piv[COOP_MODAL_N];
      coop_lu(Mr, n, tiny, 1, piv);
      for (it = 0; it < 2; ++it) {
        coop_lu_solve(Mr, n, piv, xr);
        for (nrm = 0.0, i = 0; i < n; ++i) nrm = fmax(nrm, fabs(xr[i]));
        if (!(nrm > 0.0) || !(nrm < 1e300)) return 0;
        for (i = 0; i < n; ++i) xr[i] /= nrm;
      }
      for (i = 0; i < n; ++i) x[i] = coop_cx_make(xr[i], 0.0);
    } else {
      int piv[COOP_MODAL_N];
      coop_cx inv[COOP_MODAL_N];
      for (i = 0; i < n; ++i) {
        x[i] = coop_cx_make(1.0 + 0.1 * i, 0.05 * i);
        for (j = 0; j < n; ++j)
          M[i * n + j] = coop_cx_make(A[i * n + j] - (i == j ? lam[k].re : 0.0), i == j ? -lam[k].im : 0.0);
      }
      coop_cx_lu(M, n, tiny, piv, inv);
      for (it = 0; it < 2; ++it) {
        coop_cx_lu_solve(M, n, piv, inv, x);
        for (nrm = 0.0, i = 0; i < n; ++i) nrm = fmax(nrm, coop_cx_l1(x[i]));
        if (!(nrm > 0.0) || !(nrm < 1e300)) return 0;
        for (i = 0; i < n; ++i) x[i] = coop_cx_make(x[i].re / nrm, x[i].im / nrm);
      }
    }
    for (nrm = 0.0, i = 0; i < n; ++i) nrm += (x[i].re * x[i].re + x[i].im * x[i].im) / (scale[i] * scale[i]);
    nrm = sqrt(nrm);                            /* unit norm in e_i / scale_i */
    if (!(nrm > 0.0) || !(nrm < 1e300)) return 0;
    for (i = 0; i < n; ++i) x[i] = coop_cx_make(x[i].re / nrm, x[i].im / nrm);
    for (i = 0; i < n; ++i) V[i * n + k] = x[i];
    if (done[k] >= 2)
      for (i = 0; i < n; ++i) V[i * n + done[k] - 2] = coop_cx_conj(x[i]);
  }
  for (k = 0; k < n; ++k) {                     /* |A v - lam v| <= 1e-8 |A| |v| */
    for (err = 0.0, nrm = 0.0, i = 0; i < n; ++i) {
      r = coop_cx_mul(coop_cx_make(-1.0, 0.0), coop_cx_mul(lam[k], V[i * n + k]));
      for (j = 0; j < n; ++j) r = coop_cx_add(r, coop_cx_mul(coop_cx_make(A[i * n + j], 0.0), V[j * n + k]));
      err = fmax(err, coop_cx_abs(r));
      nrm = fmax(nrm, coop_cx_abs(V[i * n + k]));
    }
    if (!(err <= 1e-8 * an * nrm)) return 0;
  }
  {                                             /* W = V^-1, a column at a time from one LU */
    int piv[COOP_MODAL_N];
    coop_cx inv[COOP_MODAL_N];
    memcpy(M, V, (size_t)(n * n) * sizeof(coop_cx));
    if (!coop_cx_lu(M, n, 0.0, piv, inv)) return 0;
    for (k = 0; k < n; ++k) {
      for (i = 0; i < n; ++i) x[i] = coop_cx_make(i == k ? 1.0 : 0.0, 0.0);
      coop_cx_lu_solve(M, n, piv, inv, x);
      for (i = 0; i < n; ++i) W[i * n + k] = x[i];
    }
  }
  for (i = 0; i < n; ++i)                       /* V W = I to 1e-8: the vectors are independent */
    for (j = 0; j < n; ++j) {
      r = coop_cx_make(i == j ? -1.0 : 0.0, 0.0);
      for (k = 0; k < n; ++k) r = coop_cx_add(r, coop_cx_mul(V[i * n + k], W[k * n + j]));
      if (!(coop_cx_abs(r) <= 1e-8)) return 0;
    }
  return 1;
}
#endif
