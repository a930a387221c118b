/* main.c -- example: replay a recorded trajectory.csv through the exported governor.
 *
 *   coopgov_replay [trajectory.csv [@REF_ARGS@]]
 *
 * trajectory.csv is what `coopctl run` writes (columns @COLUMNS@).  At every governor period the recorded state is passed to
 * coopgov_update as the measurement, with the desired reference given on the
 * command line (default: the exported experiment's).  Each update prints the
 * governor's applied reference beside the recorded one of the next row (the
 * period the update starts); the last row starts no period and is not updated.  The
 * CSV holds 10 significant digits, so small differences from the recorded run
 * are expected; bit identity is tested on full-precision states (coopctl's
 * tests/test_export.py).  This file is an example: it uses stdio, the library
 * does not.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>

#include "coopgov.h"

#define NCOL @NCOL@

static const int state_col[COOPGOV_NS] = {@STATE_COLS@};     /* the state's columns, in its order */
static const int applied_col[COOPGOV_NREF] = {@APPLIED_COLS@};  /* the applied reference's */

static int read_row(FILE* f, double* row) {
  int i;
  for (i = 0; i < NCOL; ++i) {
    if (fscanf(f, i + 1 < NCOL ? "%lf," : "%lf", &row[i]) != 1) return 0;
  }
  return 1;
}

static void state_of(const double* row, double* s) {
  int i;
  for (i = 0; i < COOPGOV_NS; ++i) s[i] = row[state_col[i]];
}

int main(int argc, char** argv) {
  const char* path = argc > 1 ? argv[1] : "trajectory.csv";
  double r[COOPGOV_NREF], row[NCOL], prev[NCOL], s[COOPGOV_NS], v[COOPGOV_NREF], next_t, dev = 0.0;
  coopgov_state st;
  coopgov_info info;
  int status, i, j, updates = 0, k = 1;
  char line[512];
  FILE* f = fopen(path, "r");
  if (!f) {
    fprintf(stderr, "cannot open %s\n", path);
    return 1;
  }
  for (j = 0; j < COOPGOV_NREF; ++j)
    r[j] = argc > 1 + COOPGOV_NREF ? strtod(argv[2 + j], 0) : coopgov_params.r_example[j];
  if (!fgets(line, sizeof(line), f) || !read_row(f, row)) {
    fprintf(stderr, "%s: no header or no data\n", path);
    fclose(f);
    return 1;
  }
  state_of(row, s);
  status = coopgov_init(&st, NULL, s, v);
  printf("@REPLAY_HEADER@\n");
  if (status != COOPGOV_OK) fprintf(stderr, "warning: the initial state is not admissible (status %d)\n", status);
  next_t = k * coopgov_params.period;
  /* an update at a row is run when a next row follows (the period it starts is recorded) */
  for (i = 0; i < NCOL; ++i) prev[i] = row[i];
  while (read_row(f, row)) {
    if (fabs(prev[0] - next_t) < 1e-9) {
      state_of(prev, s);
      status = coopgov_update(&st, prev[0], s, r, v, &info);
      printf("%.10g", prev[0]);
      for (j = 0; j < COOPGOV_NREF; ++j) printf(",%.17g", v[j]);
      printf(",%d,%d", status, info.rollouts);
      for (j = 0; j < COOPGOV_NREF; ++j) printf(",%.10g", row[applied_col[j]]);
      printf("\n");
      for (j = 0; j < COOPGOV_NREF; ++j)
        if (fabs(row[applied_col[j]] - v[j]) > dev) dev = fabs(row[applied_col[j]] - v[j]);
      ++updates;
      next_t = ++k * coopgov_params.period;
    }
    for (i = 0; i < NCOL; ++i) prev[i] = row[i];
  }
  fclose(f);
  /* the CSV's states are rounded to 10 digits: from them the governor's answers differ slightly */
  fprintf(stderr, "%d updates; largest difference from the recorded applied reference: %.3g (trajectory.csv "
          "holds 10 significant digits; from full-precision states the references are bit-identical)\n",
          updates, dev);
  return 0;
}
