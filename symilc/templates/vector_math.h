/* symilc: the vector width of this machine and glibc's vector math (libmvec). Both builds of a
   fixed trial use these functions (the C build calls them on a broadcast scalar), so a trial in a
   SIMD lane and the same trial alone give bit-identical results. libmvec has sin, cos, exp, log and
   pow since glibc 2.22 and (SYMILC_MVEC_FULL) the rest of the elementary functions since 2.35.
   tanh and atan are symilc's own on every machine: rational approximations whose scalar form (the C
   build) branches on the argument and so skips the work of the branches a lane blends away; it does
   the same operations as the taken branch of the vector form, so the two give the same bits. */
#include <math.h>

#if defined(SYMILC_NO_MVEC)
#define SYMILC_WIDTH 2
#elif defined(__AVX2__)  /* also on AVX-512 machines: the 8-wide functions cost a scalar call 40 % more */
#define SYMILC_WIDTH 4
#define SYMILC_MVEC(f) _ZGVdN4v_##f
#define SYMILC_MVEC2(f) _ZGVdN4vv_##f
#elif defined(__SSE2__) && defined(__x86_64__)
#define SYMILC_WIDTH 2
#define SYMILC_MVEC(f) _ZGVbN2v_##f
#define SYMILC_MVEC2(f) _ZGVbN2vv_##f
#else
#define SYMILC_WIDTH 2
#endif

#if defined(SYMILC_MVEC) && defined(__GLIBC__) && (__GLIBC__ > 2 || (__GLIBC__ == 2 && __GLIBC_MINOR__ >= 35))
#define SYMILC_MVEC_FULL 1
#endif

typedef double symilc_v __attribute__((vector_size(8 * SYMILC_WIDTH)));
typedef long long symilc_vi __attribute__((vector_size(8 * SYMILC_WIDTH)));

/* the functions of one argument (X) and of two (Y) that libmvec has, oldest first */
#define SYMILC_MVEC_BASE(X, Y) X(sin) X(cos) X(exp) X(log) Y(pow)
#define SYMILC_MVEC_OTHERS(X, Y) X(tan) X(asin) X(acos) X(sinh) X(cosh) X(asinh) X(acosh) X(atanh) X(expm1) \
  X(log1p) X(log10) X(cbrt) X(erf) Y(atan2) Y(hypot)
#ifdef SYMILC_MVEC_FULL
#define SYMILC_MVEC_ALL(X, Y) SYMILC_MVEC_BASE(X, Y) SYMILC_MVEC_OTHERS(X, Y)
#else
#define SYMILC_MVEC_ALL(X, Y) SYMILC_MVEC_BASE(X, Y)
#endif

#ifdef SYMILC_MVEC
#ifdef __cplusplus
extern "C" {
#endif
#define SYMILC_DECLARE1(f) symilc_v SYMILC_MVEC(f)(symilc_v);
#define SYMILC_DECLARE2(f) symilc_v SYMILC_MVEC2(f)(symilc_v, symilc_v);
SYMILC_MVEC_ALL(SYMILC_DECLARE1, SYMILC_DECLARE2)
#ifdef __cplusplus
}
#endif
#endif

/* Our own tanh and atan, in both builds (rational approximations after Cephes, within 2 ulp of the C
   library's; tested), each with its scalar form. */
static inline symilc_v symilc_blend(symilc_vi mask, symilc_v a, symilc_v b) {
  return (symilc_v)((mask & (symilc_vi)a) | (~mask & (symilc_vi)b));
}
static inline symilc_v symilc_vexp(symilc_v x) {
#ifdef SYMILC_MVEC
  return SYMILC_MVEC(exp)(x);
#else
  symilc_v r;
  int l;
  for (l = 0; l < SYMILC_WIDTH; ++l) r[l] = exp(x[l]);
  return r;
#endif
}
#define SYMILC_SIGN ((symilc_vi){0} + (long long)0x8000000000000000ULL)
/* The rational approximations' parts, written once for both forms (z = x^2 of the reduced argument; the same
   operations on a double and on a vector), and the reduction's constants. */
#define SYMILC_TANH_SMALL 0.625
#define SYMILC_TANH_P(z) ((-9.64399179425052238628e-1 * (z) - 9.92877231001918586564e1) * (z) - 1.61468768441708447952e3)
#define SYMILC_TANH_Q(z) \
  ((((z) + 1.12811678491632931402e2) * (z) + 2.23548839060100448583e3) * (z) + 4.84406305325125486048e3)
#define SYMILC_ATAN_FAR 2.41421356237309504880   /* tan(3 pi / 8) */
#define SYMILC_ATAN_MID 0.66
#define SYMILC_PI_2 1.57079632679489661923
#define SYMILC_PI_2_LOW 6.123233995736765886130e-17
#define SYMILC_PI_4 0.78539816339744830962
#define SYMILC_PI_4_LOW 3.061616997868382943065e-17
#define SYMILC_ATAN_P(z) \
  ((((-8.750608600031904122785e-1 * (z) - 1.615753718733365076637e1) * (z) - 7.500855792314704667340e1) * (z) \
    - 1.228866684490136173410e2) * (z) - 6.485021904942025371773e1)
#define SYMILC_ATAN_Q(z) \
  ((((((z) + 2.485846490142306297962e1) * (z) + 1.650270098316988542046e2) * (z) + 4.328810604912902668951e2) * (z) \
   + 4.853903996359136964868e2) * (z) + 1.945506571482613964425e2)
static inline symilc_v symilc_own_tanh(symilc_v x) {
  symilc_vi sign = (symilc_vi)x & SYMILC_SIGN;
  symilc_v a = (symilc_v)((symilc_vi)x & ~SYMILC_SIGN), z = x * x;
  symilc_v big = (symilc_v)((symilc_vi)(1.0 - 2.0 / (symilc_vexp(2.0 * a) + 1.0)) | sign);
  symilc_v p = SYMILC_TANH_P(z), q = SYMILC_TANH_Q(z);
  return (symilc_v)((symilc_vi)symilc_blend(a < SYMILC_TANH_SMALL, x + x * z * p / q, big) | sign);   /* -0 stays -0 */
}
static inline symilc_v symilc_own_atan(symilc_v x) {
  symilc_vi sign = (symilc_vi)x & SYMILC_SIGN;
  symilc_v a = (symilc_v)((symilc_vi)x & ~SYMILC_SIGN);
  symilc_vi far = a > SYMILC_ATAN_FAR, mid = (a > SYMILC_ATAN_MID) & ~far;
  symilc_v r = symilc_blend(far, -1.0 / a, symilc_blend(mid, (a - 1.0) / (a + 1.0), a));
  symilc_v base = symilc_blend(far, (symilc_v){0} + SYMILC_PI_2,
                               symilc_blend(mid, (symilc_v){0} + SYMILC_PI_4, (symilc_v){0}));
  symilc_v more = symilc_blend(far, (symilc_v){0} + SYMILC_PI_2_LOW,
                               symilc_blend(mid, (symilc_v){0} + SYMILC_PI_4_LOW, (symilc_v){0}));
  symilc_v z = r * r;
  symilc_v p = SYMILC_ATAN_P(z), q = SYMILC_ATAN_Q(z);
  symilc_v y = base + (r * (z * p / q) + r + more);
  return (symilc_v)((symilc_vi)y | sign);
}
/* the scalar forms: the operations of the branch the vector form keeps for this argument */
static inline double symilc_own_tanh1(double x) {
  double a = fabs(x), z = x * x;
  if (!(a < SYMILC_TANH_SMALL)) return copysign(1.0 - 2.0 / (symilc_vexp(2.0 * a - (symilc_v){0})[0] + 1.0), x);
  double p = SYMILC_TANH_P(z), q = SYMILC_TANH_Q(z);
  return copysign(x + x * z * p / q, x);
}
static inline double symilc_own_atan1(double x) {
  double a = fabs(x), r, base, more;
  if (a > SYMILC_ATAN_FAR) {
    r = -1.0 / a; base = SYMILC_PI_2; more = SYMILC_PI_2_LOW;
  } else if (a > SYMILC_ATAN_MID) {
    r = (a - 1.0) / (a + 1.0); base = SYMILC_PI_4; more = SYMILC_PI_4_LOW;
  } else {
    r = a; base = 0.0; more = 0.0;
  }
  double z = r * r;
  double p = SYMILC_ATAN_P(z), q = SYMILC_ATAN_Q(z);
  return copysign(base + (r * (z * p / q) + r + more), x);
}

/* C's fmax and fmin, written once for the C build's doubles and the SIMD lanes' vectors: a NaN loses, and of two
   equal arguments (-0 and +0 among them) the first wins, as in CasADi's virtual machine. The C library's and the
   compiler's own forms leave that tie open (they differ with the optimization level), so a trial alone and in a
   lane could give -0 and +0 where the sign then matters (atan2, 1 / x). */
#define SYMILC_FMAX(a, b) (((a) >= (b)) | ((b) != (b)) ? (a) : (b))
#define SYMILC_FMIN(a, b) (((a) <= (b)) | ((b) != (b)) ? (a) : (b))
