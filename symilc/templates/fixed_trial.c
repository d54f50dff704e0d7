/* symilc: the fixed trial's loop over the sample intervals, and batches of trials (SIMD lanes when
   compiled after simd_lanes.hpp as C++, one lane as C) spread over threads. Appended to CasADi's
   generated code for symilc_interval, symilc_history, symilc_output and the time terms symilc_terms,
   symilc_v; the constants below are filled in by symilc.simulation. The number of intervals N and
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

/* The time-only terms of one horizon: B(t), w(t) at the stage times of every interval (N x ROWS),
   the sample times (N + 1) and v(t) there (N + 1 x NV; NV = 0 when v is not tabulated). */
typedef struct {
  long N;
  const double *table, *times, *vtab;
} symilc_tables;

static void symilc_sizes_in(long N, long* s) {
  s[0] = SYM_NU * (N + 1); s[1] = SYM_NX; s[2] = SYM_NP; s[3] = 1; s[4] = 1;
  s[5] = SYM_NX * (N + 1); s[6] = SYM_NY * (N + 1);
}

static void symilc_sizes_out(long N, long* s) { s[0] = SYM_NX * (N + 1); s[1] = SYM_NY * (N + 1); }

typedef struct {
  const symilc_tables* tables;
  casadi_real *in[7], *out[2], *hist, *ring, *tab, *time, *vt, *w;
  const casadi_real** arg;
  casadi_real** res;
  casadi_int* iw;
} symilc_work;

static void symilc_sizes(casadi_int* sz) {  /* the largest work of the generated functions */
  casadi_int s[4];
  int k, q;
  for (q = 0; q < 4; ++q) sz[q] = 0;
  for (k = 0; k < 5; ++k) {
    if (k == 0) symilc_interval_work(s, s + 1, s + 2, s + 3);
    if (k == 1) symilc_history_work(s, s + 1, s + 2, s + 3);
    if (k == 2) symilc_output_work(s, s + 1, s + 2, s + 3);
    if (k == 3) symilc_terms_work(s, s + 1, s + 2, s + 3);
    if (k == 4) symilc_v_term_work(s, s + 1, s + 2, s + 3);
    for (q = 0; q < 4; ++q) if (s[q] > sz[q]) sz[q] = s[q];
  }
}

static void symilc_time_terms(symilc_work* ws, long i) {  /* sample i's time terms, into every lane */
  const symilc_tables* tb = ws->tables;
  long e;
  if (i < tb->N)
    for (e = 0; e < SYM_ROWS; ++e) ws->tab[e] = tb->table[i * SYM_ROWS + e];
  ws->time[0] = tb->times[i];
  for (e = 0; e < SYM_NV; ++e) ws->vt[e] = tb->vtab[i * SYM_NV + e];
}

static void symilc_sample(symilc_work* ws, long i) {  /* y_i = g(x_i, t_i) + dist v(t_i) + output noise */
  const casadi_real** arg = ws->arg;
  casadi_real** res = ws->res;
  long e;
  arg[0] = ws->out[0] + i * SYM_NX;
  arg[1] = ws->time;
  arg[2] = ws->vt;
  arg[3] = ws->in[2];
  arg[4] = ws->in[3];
  res[0] = ws->out[1] + i * SYM_NY;
  symilc_output(arg, res, ws->iw, ws->w, 0);
  for (e = 0; e < SYM_NY; ++e) ws->out[1][i * SYM_NY + e] += ws->in[6][i * SYM_NY + e];
}

static void symilc_group(symilc_work* ws) {  /* one trial per lane: x, y from the lanes' inputs */
  casadi_real **in = ws->in, *X = ws->out[0];
  const casadi_real** arg = ws->arg;
  casadi_real** res = ws->res;
  long i, l, e, N = ws->tables->N;
  arg[0] = in[1];
  arg[1] = in[2];
  for (l = 0; l < SYM_LAGS; ++l) res[l] = ws->hist + l * SYM_SEG;
  symilc_history(arg, res, ws->iw, ws->w, 0);
  for (e = 0; e < SYM_NX; ++e) X[e] = in[1][e];
  for (i = 0; i < N; ++i) {
    symilc_time_terms(ws, i);
    symilc_sample(ws, i);
    arg[0] = X + i * SYM_NX;
    for (l = 1; l <= SYM_LAGS; ++l)
      arg[l] = i >= l ? ws->ring + ((i - l) % (SYM_LAGS + 1)) * SYM_SEG : ws->hist + (l - i - 1) * SYM_SEG;
    arg[SYM_LAGS + 1] = in[0] + i * SYM_NU;
    arg[SYM_LAGS + 2] = in[0] + (i + 1) * SYM_NU;
    arg[SYM_LAGS + 3] = ws->tab;
    arg[SYM_LAGS + 4] = ws->time;
    arg[SYM_LAGS + 5] = in[5] + i * SYM_NX;
    arg[SYM_LAGS + 6] = in[2];
    arg[SYM_LAGS + 7] = in[3];
    arg[SYM_LAGS + 8] = in[4];
    res[0] = X + (i + 1) * SYM_NX;
    res[1] = ws->ring + (i % (SYM_LAGS + 1)) * SYM_SEG;
    symilc_interval(arg, res, ws->iw, ws->w, 0);
  }
  symilc_time_terms(ws, N);
  symilc_sample(ws, N);
}

typedef struct {
  long first, last, K;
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
  long c, i, l, e, size_in[7], size_out[2];
  symilc_sizes(sz);
  symilc_sizes_in(job->tables->N, size_in);
  symilc_sizes_out(job->tables->N, size_out);
  ws.tables = job->tables;
  for (i = 0; i < 7; ++i) ws.in[i] = SYMILC_ALLOC(casadi_real, size_in[i]);
  for (i = 0; i < 2; ++i) ws.out[i] = SYMILC_ALLOC(casadi_real, size_out[i]);
  ws.hist = SYMILC_ALLOC(casadi_real, SYM_LAGS * SYM_SEG);
  ws.ring = SYMILC_ALLOC(casadi_real, (SYM_LAGS + 1) * SYM_SEG);
  ws.tab = SYMILC_ALLOC(casadi_real, SYM_ROWS);
  ws.time = SYMILC_ALLOC(casadi_real, 1);
  ws.vt = SYMILC_ALLOC(casadi_real, SYM_NV);
  ws.arg = SYMILC_ALLOC(const casadi_real*, sz[0] + 16);
  ws.res = SYMILC_ALLOC(casadi_real*, sz[1] + SYM_LAGS + 2);
  ws.iw = SYMILC_ALLOC(casadi_int, sz[2]);
  ws.w = SYMILC_ALLOC(casadi_real, sz[3]);
  for (c = job->first; c < job->last; ++c) {
    long k0 = c * SYMILC_LANES;
    for (i = 0; i < 7; ++i)
      for (l = 0; l < SYMILC_LANES; ++l) {
        long k = k0 + l < job->K ? k0 + l : job->K - 1;
        const double* src = job->in[i] + (job->per_trial[i] ? k * size_in[i] : 0);
        for (e = 0; e < size_in[i]; ++e) SYMILC_LANE(ws.in[i][e], l) = src[e];
      }
    symilc_group(&ws);
    for (i = 0; i < 2; ++i)
      for (l = 0; l < SYMILC_LANES && k0 + l < job->K; ++l) {
        double* dst = job->out[i] + (k0 + l) * size_out[i];
        for (e = 0; e < size_out[i]; ++e) dst[e] = SYMILC_LANE(ws.out[i][e], l);
      }
  }
  for (i = 0; i < 7; ++i) free(ws.in[i]);
  for (i = 0; i < 2; ++i) free(ws.out[i]);
  free(ws.hist); free(ws.ring); free(ws.tab); free(ws.time); free(ws.vt);
  free((void*)ws.arg); free(ws.res); free(ws.iw); free(ws.w);
  return 0;
}

/* K trials over the N intervals of ``table`` (N x ROWS), ``times`` (N + 1) and ``vtab`` (N + 1 x NV);
   in[i] holds K blocks when per_trial[i], else one block shared by all trials. */
SYMILC_EXTERN int symilc_batch(long N, const double* table, const double* times, const double* vtab, long K,
                               const double* const* in, const long* per_trial, double* const* out, int threads) {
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
