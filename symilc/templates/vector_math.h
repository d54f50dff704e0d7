/* symilc: the vector width of this machine and glibc's vector math (libmvec). Both builds of a
   fixed trial use these functions (the C build calls them on a broadcast scalar), so a trial in a
   SIMD lane and the same trial alone give bit-identical results. libmvec has sin, cos, exp, log and
   pow since glibc 2.22 and (SYMILC_MVEC_FULL) the rest of the elementary functions since 2.35. */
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
#define SYMILC_MVEC_MORE(X, Y) X(tan) X(asin) X(acos) X(atan) X(sinh) X(cosh) X(tanh) X(asinh) X(acosh) \
  X(atanh) X(expm1) X(log1p) X(log10) X(cbrt) X(erf) Y(atan2) Y(hypot)
#ifdef SYMILC_MVEC_FULL
#define SYMILC_MVEC_ALL(X, Y) SYMILC_MVEC_BASE(X, Y) SYMILC_MVEC_MORE(X, Y)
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
