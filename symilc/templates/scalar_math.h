/* symilc: the C build's elementary functions through the same vector functions as the SIMD lanes
   (a broadcast scalar in, lane 0 out), so a trial alone and in a lane round alike. A scalar is broadcast as
   x - 0, which keeps the sign of -0 (0 + x would turn it into +0, where a lane keeps it). */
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
