/* symilc: the C build's elementary functions through the same vector functions as the SIMD lanes
   (a broadcast scalar in, lane 0 out), so a trial alone and in a lane round alike. A scalar is broadcast as
   x - 0, which keeps the sign of -0 (0 + x would turn it into +0, where a lane keeps it). */
/* The packed calls (symilc/packed_calls.py): four calls of one function in one vector, each lane the
   function a single call computes (on a 2-wide machine two calls; without libmvec the C library lane by
   lane); defined before the names below are taken over. */
typedef double symilc_pack __attribute__((vector_size(32)));
#if SYMILC_WIDTH == 4
#define SYMILC_PACK_BY(name, vector) \
  static inline symilc_pack symilc_pack_##name(symilc_pack x) { return vector(x); }
#else
#define SYMILC_PACK_BY(name, vector) \
  static inline symilc_pack symilc_pack_##name(symilc_pack x) { \
    symilc_v low = vector((symilc_v){x[0], x[1]}), high = vector((symilc_v){x[2], x[3]}); \
    return (symilc_pack){low[0], low[1], high[0], high[1]}; }
#endif
#ifdef SYMILC_MVEC
SYMILC_PACK_BY(sin, SYMILC_MVEC(sin)) SYMILC_PACK_BY(cos, SYMILC_MVEC(cos))
SYMILC_PACK_BY(exp, SYMILC_MVEC(exp)) SYMILC_PACK_BY(log, SYMILC_MVEC(log))
#else
#define SYMILC_PACK_LANES(f) \
  static inline symilc_pack symilc_pack_##f(symilc_pack x) { return (symilc_pack){f(x[0]), f(x[1]), f(x[2]), f(x[3])}; }
SYMILC_PACK_LANES(sin) SYMILC_PACK_LANES(cos) SYMILC_PACK_LANES(exp) SYMILC_PACK_LANES(log)
#endif
#ifdef SYMILC_MVEC
#define SYMILC_SCALAR1(f) \
  static inline double symilc_##f(double x) { return SYMILC_MVEC(f)(x - (symilc_v){0})[0]; }
#define SYMILC_SCALAR2(f) \
  static inline double symilc_##f(double x, double y) { return SYMILC_MVEC2(f)(x - (symilc_v){0}, y - (symilc_v){0})[0]; }
SYMILC_MVEC_ALL(SYMILC_SCALAR1, SYMILC_SCALAR2)
/* libmvec's sin and cos hand a lane with |x| >= 2^23 to the C library's sin and cos: from 2^24 on (and for a
   NaN) the C build calls those directly, once instead of once per lane -- the same bits, and the argument
   reduction of a large x is what costs */
static inline double symilc_wide_sin(double x) { return fabs(x) < 0x1p24 ? symilc_sin(x) : sin(x); }
static inline double symilc_wide_cos(double x) { return fabs(x) < 0x1p24 ? symilc_cos(x) : cos(x); }
#define sin symilc_wide_sin
#define cos symilc_wide_cos
#define exp symilc_exp
#define log symilc_log
#define pow symilc_pow
#ifdef SYMILC_MVEC_FULL
#define tan symilc_tan
#define asin symilc_asin
#define acos symilc_acos
#define sinh symilc_sinh
#define cosh symilc_cosh
#define asinh symilc_asinh
#define acosh symilc_acosh
#define atanh symilc_atanh
#define expm1 symilc_expm1
#define log1p symilc_log1p
#define log10 symilc_log10
#define cbrt symilc_cbrt
#define erf symilc_erf
#define atan2 symilc_atan2
#define hypot symilc_hypot
#endif
#endif
#define tanh symilc_own_tanh1
#define atan symilc_own_atan1
static inline double symilc_fmax(double a, double b) { return SYMILC_FMAX(a, b); }
static inline double symilc_fmin(double a, double b) { return SYMILC_FMIN(a, b); }
#define fmax symilc_fmax
#define fmin symilc_fmin
