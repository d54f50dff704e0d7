/* symilc: the fixed trial's loop over the sample intervals, and batches of trials (SIMD lanes when
   compiled after simd_lanes.hpp as C++, one lane as C) spread over threads. Appended to CasADi's
   generated code for symilc_interval, symilc_history, symilc_output, the time terms symilc_terms,
   symilc_v and symilc_prepare (the per-trial constants of the interval from the parameters: the exact
   flow's matrices of a linear time-invariant plant, nothing for RK4); the constants below are filled in by symilc.simulation. The number of intervals N and
   the time tables are run-time data (symilc_tables, filled once per horizon by symilc_fill), so one
   library serves every horizon at one sample time. */
#include <pthread.h>
#include <stdlib.h>
#include <string.h>
#ifndef SYMILC_LANE
#define SYMILC_LANES 1
#define SYMILC_LANE(x, l) (x)
#endif
#ifdef __cplusplus
#define SYMILC_EXTERN extern "C"
#else
#define SYMILC_EXTERN
#endif

#define SYM_NX @NX@
#define SYM_NU @NU@
#define SYM_NY @NY@
#define SYM_NP @NP@
#define SYM_LAGS @LAGS@
#define SYM_SEG @SEG@
#define SYM_ROWS @ROWS@
#define SYM_NV @NV@
#define SYM_NK @NK@

/* The time-only terms of one horizon: B(t), w(t) at the stage times of every interval (N x ROWS),
   the sample times (N + 1) and v(t) there (N + 1 x NV; NV = 0 when v is not tabulated). */
typedef struct {
  long N;
  const double *table, *times, *vtab;
} symilc_tables;

/* What a call computes: the trial (x, y and the accumulated error estimate D at every sample, from the
   point and the decay factor of D per sample), or (with SYMILC_DERIVATIVES) the tangent dy = J_u du + J_x0 dx0
   or the adjoint (J_u^T dy, J_x0^T dy) of the trial's y at the point (u, x0, p, dist, lin, w, v, ramp). */
enum { SYMILC_TRIAL = 0, SYMILC_TANGENT = 1, SYMILC_ADJOINT = 2 };

/* The sizes of the inputs (u, x0, p, dist, lin, state noise, output noise, state ramp, then the trial's decay
   or the mode's seeds, from SYMILC_SEED on) and of the outputs; returns the number of inputs, the number of
   outputs in *outputs. */
#define SYMILC_SEED 8
static int symilc_sizes_io(int mode, long N, long* s_in, long* s_out, int* outputs) {
  s_in[0] = SYM_NU * (N + 1); s_in[1] = SYM_NX; s_in[2] = SYM_NP; s_in[3] = 1; s_in[4] = 1;
  s_in[5] = SYM_NX * (N + 1); s_in[6] = SYM_NY * (N + 1); s_in[7] = SYM_NX * (N + 1);
  if (mode == SYMILC_TANGENT) {
    s_in[SYMILC_SEED] = SYM_NU * (N + 1); s_in[SYMILC_SEED + 1] = SYM_NX; s_out[0] = SYM_NY * (N + 1);
    *outputs = 1;
    return SYMILC_SEED + 2;
  }
  if (mode == SYMILC_ADJOINT) {
    s_in[SYMILC_SEED] = SYM_NY * (N + 1); s_out[0] = SYM_NU * (N + 1); s_out[1] = SYM_NX;
    *outputs = 2;
    return SYMILC_SEED + 1;
  }
  s_in[SYMILC_SEED] = 1; s_out[0] = SYM_NX * (N + 1); s_out[1] = SYM_NY * (N + 1); s_out[2] = N + 1;
  *outputs = 3;
  return SYMILC_SEED + 1;
}

typedef struct {
  const symilc_tables* tables;
  casadi_real *in[SYMILC_SEED + 2], *out[3], *x, *hist, *ring, *tab, *time, *vt, *w, *consts, *est;
  /* the tangent: dx, and the segments' tangents (ring, history); the adjoint: every interval's segments,
     the adjoint of x, the adjoint ring of the segments, the history's adjoint, scratch */
  casadi_real *dx, *dring, *dhist, *segs, *xbar, *tmp, *ringbar, *histbar, *prevbar, *ubar;
  const casadi_real** arg;
  casadi_real** res;
  casadi_int* iw;
} symilc_work;

static void symilc_sizes(casadi_int* sz) {  /* the largest work of the generated functions */
  casadi_int s[4];
  int k, q;
  for (q = 0; q < 4; ++q) sz[q] = 0;
  for (k = 0; k < 12; ++k) {
    for (q = 0; q < 4; ++q) s[q] = 0;
    if (k == 0) symilc_interval_work(s, s + 1, s + 2, s + 3);
    if (k == 1) symilc_history_work(s, s + 1, s + 2, s + 3);
    if (k == 2) symilc_output_work(s, s + 1, s + 2, s + 3);
    if (k == 3) symilc_terms_work(s, s + 1, s + 2, s + 3);
    if (k == 4) symilc_v_term_work(s, s + 1, s + 2, s + 3);
    if (k == 11) symilc_prepare_work(s, s + 1, s + 2, s + 3);
#ifdef SYMILC_DERIVATIVES
    if (k == 5) symilc_interval_fwd_work(s, s + 1, s + 2, s + 3);
    if (k == 6) symilc_interval_rev_work(s, s + 1, s + 2, s + 3);
    if (k == 7) symilc_history_fwd_work(s, s + 1, s + 2, s + 3);
    if (k == 8) symilc_history_rev_work(s, s + 1, s + 2, s + 3);
    if (k == 9) symilc_output_fwd_work(s, s + 1, s + 2, s + 3);
    if (k == 10) symilc_output_rev_work(s, s + 1, s + 2, s + 3);
#endif
    for (q = 0; q < 4; ++q) if (s[q] > sz[q]) sz[q] = s[q];
  }
}

/* The segments of interval j = i - l: from the store (a ring of ``slots`` entries, or every interval
   when slots is 0) or, before t = 0, from the history. */
static const casadi_real* symilc_prev(const casadi_real* store, const casadi_real* hist, long slots, long i, long l) {
  long j = i - l;
  return j >= 0 ? store + (slots ? j % slots : j) * SYM_SEG : hist + (-j - 1) * SYM_SEG;
}

static void symilc_interval_args(symilc_work* ws, long i, const casadi_real* store, long slots) {
  const casadi_real** arg = ws->arg;
  casadi_real** in = ws->in;
  long l;
  arg[0] = ws->x + i * SYM_NX;
  for (l = 1; l <= SYM_LAGS; ++l) arg[l] = symilc_prev(store, ws->hist, slots, i, l);
  arg[SYM_LAGS + 1] = in[0] + i * SYM_NU;
  arg[SYM_LAGS + 2] = in[0] + (i + 1) * SYM_NU;
  arg[SYM_LAGS + 3] = ws->tab;
  arg[SYM_LAGS + 4] = ws->time;
  arg[SYM_LAGS + 5] = in[5] + i * SYM_NX;
  arg[SYM_LAGS + 6] = in[2];
  arg[SYM_LAGS + 7] = in[3];
  arg[SYM_LAGS + 8] = in[4];
  arg[SYM_LAGS + 9] = ws->consts;
  arg[SYM_LAGS + 10] = in[7] + i * SYM_NX;
}
#define SYMILC_INTERVAL_IN (SYM_LAGS + 11)  /* the interval's inputs; its seeds follow them */

/* The interval's per-trial constants, from the parameters and the decay factor of the error estimate (0: none). */
static void symilc_constants(symilc_work* ws, const casadi_real* decay) {
  ws->arg[0] = ws->in[2];
  ws->arg[1] = decay;
  ws->res[0] = ws->consts;
  symilc_prepare(ws->arg, ws->res, ws->iw, ws->w, 0);
}

static void symilc_time_terms(symilc_work* ws, long i) {  /* sample i's time terms, into every lane */
  const symilc_tables* tb = ws->tables;
  long e;
  if (i < tb->N)
    for (e = 0; e < SYM_ROWS; ++e) ws->tab[e] = tb->table[i * SYM_ROWS + e];
  ws->time[0] = tb->times[i];
  for (e = 0; e < SYM_NV; ++e) ws->vt[e] = tb->vtab[i * SYM_NV + e];
}

static void symilc_output_args(symilc_work* ws, long i) {  /* (x_i, t_i, v(t_i), p, dist) */
  ws->arg[0] = ws->x + i * SYM_NX;
  ws->arg[1] = ws->time;
  ws->arg[2] = ws->vt;
  ws->arg[3] = ws->in[2];
  ws->arg[4] = ws->in[3];
}

static void symilc_sample(symilc_work* ws, long i) {  /* y_i = g(x_i, t_i) + dist v(t_i) + output noise */
  const casadi_real** arg = ws->arg;
  casadi_real** res = ws->res;
  long e;
  symilc_output_args(ws, i);
  res[0] = ws->out[1] + i * SYM_NY;
  symilc_output(arg, res, ws->iw, ws->w, 0);
  for (e = 0; e < SYM_NY; ++e) ws->out[1][i * SYM_NY + e] += ws->in[6][i * SYM_NY + e];
}

/* One trial per lane: x (into ws->x) and, with ``outputs``, y and the accumulated error estimate
   D_{i+1} = decay D_i + the interval's estimate (out[2]); the segments of interval i go to the store (a ring of
   ``slots`` entries, or every interval when slots is 0). */
static void symilc_primal(symilc_work* ws, casadi_real* store, long slots, int outputs) {
  casadi_real **in = ws->in, *X = ws->x;
  const casadi_real** arg = ws->arg;
  casadi_real** res = ws->res;
  long i, l, e, N = ws->tables->N;
  symilc_constants(ws, outputs ? in[SYMILC_SEED] : 0);
  arg[0] = in[1];
  arg[1] = in[2];
  for (l = 0; l < SYM_LAGS; ++l) res[l] = ws->hist + l * SYM_SEG;
  symilc_history(arg, res, ws->iw, ws->w, 0);
  for (e = 0; e < SYM_NX; ++e) X[e] = in[1][e];
  if (outputs) ws->out[2][0] = 0;
  for (i = 0; i < N; ++i) {
    symilc_time_terms(ws, i);
    if (outputs) symilc_sample(ws, i);
    symilc_interval_args(ws, i, store, slots);
    res[0] = X + (i + 1) * SYM_NX;
    res[1] = store + (slots ? i % slots : i) * SYM_SEG;
    res[2] = outputs ? ws->est : 0;
    symilc_interval(arg, res, ws->iw, ws->w, 0);
    if (outputs) ws->out[2][i + 1] = in[SYMILC_SEED][0] * ws->out[2][i] + ws->est[0];
  }
  symilc_time_terms(ws, N);
  if (outputs) symilc_sample(ws, N);
}

#ifdef SYMILC_DERIVATIVES
/* dy = J_u du + J_x0 dx0, forward through the intervals with a tangent ring of the segments. */
static void symilc_tangent(symilc_work* ws) {
  casadi_real **in = ws->in, *X = ws->x, *DX = ws->dx, *dy = ws->out[0];
  const casadi_real** arg = ws->arg;
  casadi_real** res = ws->res;
  long i, l, e, N = ws->tables->N, b = SYMILC_INTERVAL_IN;
  symilc_constants(ws, 0);
  arg[0] = in[1];
  arg[1] = in[2];
  for (l = 0; l < SYM_LAGS; ++l) res[l] = ws->hist + l * SYM_SEG;
  symilc_history(arg, res, ws->iw, ws->w, 0);
  arg[2] = in[SYMILC_SEED + 1];
  for (l = 0; l < SYM_LAGS; ++l) res[l] = ws->dhist + l * SYM_SEG;
  symilc_history_fwd(arg, res, ws->iw, ws->w, 0);
  for (e = 0; e < SYM_NX; ++e) X[e] = in[1][e], DX[e] = in[SYMILC_SEED + 1][e];
  for (i = 0; i <= N; ++i) {
    symilc_time_terms(ws, i);
    symilc_output_args(ws, i);  /* dy_i = g_x dx_i */
    arg[5] = DX + i * SYM_NX;
    res[0] = dy + i * SYM_NY;
    symilc_output_fwd(arg, res, ws->iw, ws->w, 0);
    if (i == N) break;
    symilc_interval_args(ws, i, ws->ring, SYM_LAGS + 1);
    arg[b] = DX + i * SYM_NX;
    for (l = 1; l <= SYM_LAGS; ++l) arg[b + l] = symilc_prev(ws->dring, ws->dhist, SYM_LAGS + 1, i, l);
    arg[b + SYM_LAGS + 1] = in[SYMILC_SEED] + i * SYM_NU;
    arg[b + SYM_LAGS + 2] = in[SYMILC_SEED] + (i + 1) * SYM_NU;
    res[0] = X + (i + 1) * SYM_NX;
    res[1] = ws->ring + (i % (SYM_LAGS + 1)) * SYM_SEG;
    res[2] = DX + (i + 1) * SYM_NX;
    res[3] = ws->dring + (i % (SYM_LAGS + 1)) * SYM_SEG;
    symilc_interval_fwd(arg, res, ws->iw, ws->w, 0);
  }
}

static void symilc_adjoint_sample(symilc_work* ws, long i) {  /* xbar += g_x(x_i)^T ybar_i */
  const casadi_real** arg = ws->arg;
  casadi_real** res = ws->res;
  long e;
  symilc_output_args(ws, i);
  arg[5] = ws->in[SYMILC_SEED] + i * SYM_NY;
  res[0] = ws->tmp;
  symilc_output_rev(arg, res, ws->iw, ws->w, 0);
  for (e = 0; e < SYM_NX; ++e) ws->xbar[e] += ws->tmp[e];
}

/* (J_u^T ybar, J_x0^T ybar): a primal pass storing x_i and every interval's segments, then backwards
   through the intervals; the adjoint of interval j's segments is complete once the intervals j + 1 ..
   j + LAGS that read them are done, so a ring of LAGS + 1 entries holds them. */
static void symilc_adjoint(symilc_work* ws) {
  casadi_real *ubar = ws->out[0], *SEGS = ws->segs;
  const casadi_real** arg = ws->arg;
  casadi_real** res = ws->res;
  long i, l, e, N = ws->tables->N, b = SYMILC_INTERVAL_IN;
  symilc_primal(ws, SEGS, 0, 0);
  for (e = 0; e < SYM_NU * (N + 1); ++e) ubar[e] = 0;
  for (e = 0; e < (SYM_LAGS + 1) * SYM_SEG; ++e) ws->ringbar[e] = 0;
  for (e = 0; e < SYM_LAGS * SYM_SEG; ++e) ws->histbar[e] = 0;
  for (e = 0; e < SYM_NX; ++e) ws->xbar[e] = 0;
  symilc_adjoint_sample(ws, N);
  for (i = N - 1; i >= 0; --i) {
    casadi_real* own = ws->ringbar + (i % (SYM_LAGS + 1)) * SYM_SEG;
    symilc_time_terms(ws, i);
    symilc_interval_args(ws, i, SEGS, 0);
    arg[b] = ws->xbar;
    arg[b + 1] = own;
    res[0] = ws->tmp;
    for (l = 1; l <= SYM_LAGS; ++l) res[l] = ws->prevbar + (l - 1) * SYM_SEG;
    res[SYM_LAGS + 1] = ws->ubar;
    res[SYM_LAGS + 2] = ws->ubar + SYM_NU;
    symilc_interval_rev(arg, res, ws->iw, ws->w, 0);
    for (e = 0; e < SYM_SEG; ++e) own[e] = 0;
    for (l = 1; l <= SYM_LAGS; ++l) {
      casadi_real* dst = (casadi_real*)symilc_prev(ws->ringbar, ws->histbar, SYM_LAGS + 1, i, l);
      for (e = 0; e < SYM_SEG; ++e) dst[e] += ws->prevbar[(l - 1) * SYM_SEG + e];
    }
    for (e = 0; e < SYM_NU; ++e) {
      ubar[i * SYM_NU + e] += ws->ubar[e];
      ubar[(i + 1) * SYM_NU + e] += ws->ubar[SYM_NU + e];
    }
    for (e = 0; e < SYM_NX; ++e) ws->xbar[e] = ws->tmp[e];
    symilc_adjoint_sample(ws, i);
  }
  arg[0] = ws->in[1];
  arg[1] = ws->in[2];
  for (l = 0; l < SYM_LAGS; ++l) arg[2 + l] = ws->histbar + l * SYM_SEG;
  res[0] = ws->tmp;
  symilc_history_rev(arg, res, ws->iw, ws->w, 0);
  for (e = 0; e < SYM_NX; ++e) ws->out[1][e] = ws->xbar[e] + ws->tmp[e];
}
#endif

static void symilc_group(symilc_work* ws, int mode) {  /* one trial (or direction) per lane */
#ifdef SYMILC_DERIVATIVES
  if (mode == SYMILC_TANGENT) { symilc_tangent(ws); return; }
  if (mode == SYMILC_ADJOINT) { symilc_adjoint(ws); return; }
#endif
  (void)mode;
  symilc_primal(ws, ws->ring, SYM_LAGS + 1, 1);
}

typedef struct {
  long first, last, K;
  int mode;
  const symilc_tables* tables;
  const double* const* in;
  const long* per_trial;
  double* const* out;
} symilc_job;

static void* symilc_alloc(size_t bytes) {  /* zeroed, aligned for the widest vector type */
  void* p = 0;
  if (posix_memalign(&p, 64, bytes + 64)) return 0;
  memset(p, 0, bytes + 64);
  return p;
}
#define SYMILC_ALLOC(type, count) ((type*)symilc_alloc((size_t)(count) * sizeof(type)))

static void* symilc_chunks(void* job_) {
  symilc_job* job = (symilc_job*)job_;
  symilc_work ws;
  casadi_int sz[4];
  long c, i, l, e, size_in[SYMILC_SEED + 2], size_out[3], N = job->tables->N;
  int outputs, inputs = symilc_sizes_io(job->mode, N, size_in, size_out, &outputs);
  symilc_sizes(sz);
  memset(&ws, 0, sizeof ws);
  ws.tables = job->tables;
  for (i = 0; i < inputs; ++i) ws.in[i] = SYMILC_ALLOC(casadi_real, size_in[i]);
  for (i = 0; i < outputs; ++i) ws.out[i] = SYMILC_ALLOC(casadi_real, size_out[i]);
  ws.x = job->mode == SYMILC_TRIAL ? ws.out[0] : SYMILC_ALLOC(casadi_real, SYM_NX * (N + 1));
  if (job->mode == SYMILC_TANGENT) {
    ws.dx = SYMILC_ALLOC(casadi_real, SYM_NX * (N + 1));
    ws.dring = SYMILC_ALLOC(casadi_real, (SYM_LAGS + 1) * SYM_SEG);
    ws.dhist = SYMILC_ALLOC(casadi_real, SYM_LAGS * SYM_SEG);
  }
  if (job->mode == SYMILC_ADJOINT) {
    ws.segs = SYMILC_ALLOC(casadi_real, N * SYM_SEG);
    ws.xbar = SYMILC_ALLOC(casadi_real, SYM_NX);
    ws.tmp = SYMILC_ALLOC(casadi_real, SYM_NX);
    ws.ringbar = SYMILC_ALLOC(casadi_real, (SYM_LAGS + 1) * SYM_SEG);
    ws.histbar = SYMILC_ALLOC(casadi_real, SYM_LAGS * SYM_SEG);
    ws.prevbar = SYMILC_ALLOC(casadi_real, SYM_LAGS * SYM_SEG);
    ws.ubar = SYMILC_ALLOC(casadi_real, 2 * SYM_NU);
  }
  ws.hist = SYMILC_ALLOC(casadi_real, SYM_LAGS * SYM_SEG);
  ws.ring = SYMILC_ALLOC(casadi_real, (SYM_LAGS + 1) * SYM_SEG);
  ws.tab = SYMILC_ALLOC(casadi_real, SYM_ROWS);
  ws.time = SYMILC_ALLOC(casadi_real, 1);
  ws.vt = SYMILC_ALLOC(casadi_real, SYM_NV);
  ws.consts = SYMILC_ALLOC(casadi_real, SYM_NK);
  ws.est = SYMILC_ALLOC(casadi_real, 1);
  ws.arg = SYMILC_ALLOC(const casadi_real*, sz[0] + 2 * SYM_LAGS + 18);
  ws.res = SYMILC_ALLOC(casadi_real*, sz[1] + SYM_LAGS + 4);
  ws.iw = SYMILC_ALLOC(casadi_int, sz[2]);
  ws.w = SYMILC_ALLOC(casadi_real, sz[3]);
  for (c = job->first; c < job->last; ++c) {
    long k0 = c * SYMILC_LANES;
    for (i = 0; i < inputs; ++i)
      for (l = 0; l < SYMILC_LANES; ++l) {
        long k = k0 + l < job->K ? k0 + l : job->K - 1;
        const double* src = job->in[i] + (job->per_trial[i] ? k * size_in[i] : 0);
        for (e = 0; e < size_in[i]; ++e) SYMILC_LANE(ws.in[i][e], l) = src[e];
      }
    symilc_group(&ws, job->mode);
    for (i = 0; i < outputs; ++i)
      for (l = 0; l < SYMILC_LANES && k0 + l < job->K; ++l) {
        double* dst = job->out[i] + (k0 + l) * size_out[i];
        for (e = 0; e < size_out[i]; ++e) dst[e] = SYMILC_LANE(ws.out[i][e], l);
      }
  }
  for (i = 0; i < inputs; ++i) free(ws.in[i]);
  for (i = 0; i < outputs; ++i) free(ws.out[i]);
  if (job->mode != SYMILC_TRIAL) free(ws.x);
  free(ws.dx); free(ws.dring); free(ws.dhist); free(ws.segs); free(ws.xbar); free(ws.tmp); free(ws.ringbar);
  free(ws.histbar); free(ws.prevbar); free(ws.ubar);
  free(ws.hist); free(ws.ring); free(ws.tab); free(ws.time); free(ws.vt); free(ws.consts); free(ws.est);
  free((void*)ws.arg); free(ws.res); free(ws.iw); free(ws.w);
  return 0;
}

/* K trials (or directions, by ``mode``) over the N intervals of ``table`` (N x ROWS), ``times`` (N + 1) and
   ``vtab`` (N + 1 x NV); in[i] holds K blocks when per_trial[i], else one block shared by all. */
SYMILC_EXTERN int symilc_batch(int mode, long N, const double* table, const double* times, const double* vtab,
                               long K, const double* const* in, const long* per_trial, double* const* out,
                               int threads) {
  long chunks = (K + SYMILC_LANES - 1) / SYMILC_LANES;
  symilc_tables tables;
  symilc_job jobs[64];
  pthread_t pool[64];
  int started[64], t;
  tables.N = N;
  tables.table = table;
  tables.times = times;
  tables.vtab = vtab;
  if (threads > chunks) threads = (int)chunks;
  if (threads > 64) threads = 64;
  if (threads < 1) threads = 1;
  for (t = 0; t < threads; ++t) {
    jobs[t].first = chunks * t / threads;
    jobs[t].last = chunks * (t + 1) / threads;
    jobs[t].K = K;
    jobs[t].mode = mode;
    jobs[t].tables = &tables;
    jobs[t].in = in;
    jobs[t].per_trial = per_trial;
    jobs[t].out = out;
  }
  for (t = 1; t < threads; ++t) {
    started[t] = pthread_create(&pool[t], 0, symilc_chunks, &jobs[t]) == 0;
    if (!started[t]) symilc_chunks(&jobs[t]);
  }
  symilc_chunks(&jobs[0]);
  for (t = 1; t < threads; ++t)
    if (started[t]) pthread_join(pool[t], 0);
  return 0;
}

/* The time tables of one horizon from its sample times: table (N x ROWS), vtab (N + 1 x NV). */
SYMILC_EXTERN int symilc_fill(long N, const double* times, double* table, double* vtab) {
  casadi_int sz[4];
  long i, e;
  const casadi_real** arg;
  casadi_real **res, *t, *row, *w;
  casadi_int* iw;
  symilc_sizes(sz);
  arg = SYMILC_ALLOC(const casadi_real*, sz[0] + 1);
  res = SYMILC_ALLOC(casadi_real*, sz[1] + 1);
  iw = SYMILC_ALLOC(casadi_int, sz[2]);
  w = SYMILC_ALLOC(casadi_real, sz[3]);
  t = SYMILC_ALLOC(casadi_real, 1);
  row = SYMILC_ALLOC(casadi_real, SYM_ROWS + SYM_NV);
  arg[0] = t;
  res[0] = row;
  for (i = 0; i <= N; ++i) {
    t[0] = times[i];
    if (i < N) {
      symilc_terms(arg, res, iw, w, 0);
      for (e = 0; e < SYM_ROWS; ++e) table[i * SYM_ROWS + e] = SYMILC_LANE(row[e], 0);
    }
    symilc_v_term(arg, res, iw, w, 0);
    for (e = 0; e < SYM_NV; ++e) vtab[i * SYM_NV + e] = SYMILC_LANE(row[e], 0);
  }
  free((void*)arg); free(res); free(iw); free(w); free(t); free(row);
  return 0;
}

SYMILC_EXTERN void symilc_shape(long* shape) { shape[0] = SYM_ROWS; shape[1] = SYM_NV; }

SYMILC_EXTERN int symilc_lanes(void) { return SYMILC_LANES; }
