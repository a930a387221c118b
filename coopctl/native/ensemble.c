/* ensemble.c -- scenario ensembles (one after the other, or on threads), the sampled, delayed
 * ensemble prediction and the sampled-data rollout.  Uses rollout.c.  Joined after rollout.c
 * (see step.c). */
#include <pthread.h>

/* the library's rollout with its thread's certificate cache (library.c) */
int coop_rollout(const double* s0, const double* v, const double* pm, const double* pc, const double* pk, double h,
                 int n_steps, double* S_out, double* G_out, double* gmin, double* s_end, int flags);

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

/* The sampled controller's command at the reading y: pushed into the actuator FIFO (buf, 4 * (delay + 1)
   values, head at *pos), the oldest command, the one applied now, written to w. */
static void coop_sample_command(const double* y, const double* v, const double* pm, const double* pc, double* buf,
                                int* pos, int delay, double* w) {
  casadi_real coop_w2[COOP_SZ_W2];
  casadi_int coop_iw2[COOP_SZ_IW2 + 1];
  const casadi_real* arg[COOP_SZ_ARG_MAX];
  casadi_real* res[COOP_SZ_RES_MAX];
  int slot = *pos;
  arg[0] = y; arg[1] = v; arg[2] = pm; arg[3] = pc; res[0] = w;
  coop_ctrl(arg, res, coop_iw2, coop_w2, 0);
  memcpy(buf + 4 * slot, w, 4 * sizeof(double));   /* newest command */
  *pos = (slot + 1) % (delay + 1);
  memcpy(w, buf + 4 * (*pos), 4 * sizeof(double)); /* oldest one is applied */
}

/* One plant step of length h with the command w held: s advanced in place, its margins into g (a NaN
   margin made a violation, as coop_nan_low). */
static void coop_plant_substep(double* s, const double* w, const double* v, const double* pm, const double* pc,
                               const double* pk, double h, double* g) {
  casadi_real coop_w3[COOP_SZ_W3];
  casadi_int coop_iw3[COOP_SZ_IW3 + 1];
  const casadi_real* arg[COOP_SZ_ARG_MAX];
  casadi_real* res[COOP_SZ_RES_MAX];
  double sn[COOP_NS];
  arg[0] = s; arg[1] = w; arg[2] = v; arg[3] = pm; arg[4] = pc; arg[5] = pk; arg[6] = &h;
  res[0] = sn; res[1] = g;
  coop_plant_step(arg, res, coop_iw3, coop_w3, 0);
  coop_nan_low(g);
  memcpy(s, sn, sizeof(sn));
}

/* Sampled, delayed ensemble prediction: for each scenario (in the given
   order), n_samples controller samples of n_sub plant steps of length h from
   S0 row j, starting from a copy of the actuator FIFO (wbuf0, 4 * (delay + 1)
   values, head at wpos0; delay <= COOP_MAX_DELAY), then n_cont continuous
   closed-loop steps of length h_cont (coop_rollout) from where it ended.
   Running margin minima into GMIN rows, steps (plant steps + continuous
   steps) and last states; flags bit 0 (stop on violation) stops the call at the first
   violation in any scenario; bit 1 applies the terminal condition to the continuous rest (it
   must enter the continuous loop's certified set, coop_rollout's bit 1: evidence, not proof,
   that the sampled loop stays there), bit 4 runs that rest on past entry (coop_rollout's bit 4).
   Returns the violating scenario or -1. */
int coop_ensemble_sampled(const double* S0, const double* v, const double* PM, const double* pc,
                          const double* PK, const int* order, int n_scen, double h, int n_sub, int n_samples,
                          const double* wbuf0, int wpos0, int delay, double h_cont, int n_cont,
                          double* GMIN, int* steps, double* S_END, int flags) {
  double s[COOP_NS], sn[COOP_NS], g[COOP_NG], w[4], buf[4 * (COOP_MAX_DELAY + 1)], gc[COOP_NG];
  int o, j, k, q, i, pos, taken, violated, stop_on_violation = flags & 1;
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
      coop_sample_command(s, v, pm, pc, buf, &pos, delay, w);
      for (q = 0; q < n_sub; ++q) {
        coop_plant_substep(s, w, v, pm, pc, pk, h, g);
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

/* Sampled-data controller: n_samples samples; at each, the controller reads
   s + noise[k] (noise may be NULL), its command enters a FIFO of length
   delay + 1 (wbuf, 4 * (delay + 1) values, carried across calls; head at
   *wpos), the oldest command is held over n_sub plant steps of length h. */
int coop_sampled_rollout(const double* s0, const double* v, const double* pm, const double* pc,
                         const double* pk, double h, int n_sub, int n_samples, const double* noise,
                         int delay, double* wbuf, int* wpos, double* S_out, double* G_out,
                         double* gmin, double* s_end) {
  double s[COOP_NS], y[COOP_NS], g[COOP_NG], w[4];
  int k, j, i, step = 0;
  memcpy(s, s0, sizeof(s));
  for (i = 0; i < COOP_NG; ++i) gmin[i] = 1e300;
  for (k = 0; k < n_samples; ++k) {
    for (i = 0; i < COOP_NS; ++i) y[i] = s[i] + (noise ? noise[(size_t)k * COOP_NS + i] : 0.0);
    coop_sample_command(y, v, pm, pc, wbuf, wpos, delay, w);
    for (j = 0; j < n_sub; ++j) {
      coop_plant_substep(s, w, v, pm, pc, pk, h, g);
      for (i = 0; i < COOP_NG; ++i) if (g[i] < gmin[i]) gmin[i] = g[i];
      if (S_out) memcpy(S_out + (size_t)step * COOP_NS, s, sizeof(s));
      if (G_out) memcpy(G_out + (size_t)step * COOP_NG, g, sizeof(g));
      ++step;
    }
  }
  memcpy(s_end, s, sizeof(s));
  return step;
}
