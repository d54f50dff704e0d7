/* symilc: the vector width of this machine and glibc's vector math (libmvec). Both builds of a
   fixed trial use these functions (the C build calls them on a broadcast scalar), so a trial in a
   SIMD lane and the same trial alone give bit-identical results. */
#include <math.h>

#if defined(SYMILC_NO_MVEC)
#define SYMILC_WIDTH 2
#elif defined(__AVX2__)  /* also on AVX-512 machines: the 8-wide functions cost a scalar call 40 % more */
#define SYMILC_WIDTH 4
#define SYMILC_MVEC(f) _ZGVdN4v_##f
#elif defined(__SSE2__) && defined(__x86_64__)
#define SYMILC_WIDTH 2
#define SYMILC_MVEC(f) _ZGVbN2v_##f
#else
#define SYMILC_WIDTH 2
#endif

typedef double symilc_v __attribute__((vector_size(8 * SYMILC_WIDTH)));

#ifdef SYMILC_MVEC
#ifdef __cplusplus
extern "C" {
#endif
symilc_v SYMILC_MVEC(sin)(symilc_v);
symilc_v SYMILC_MVEC(cos)(symilc_v);
symilc_v SYMILC_MVEC(exp)(symilc_v);
symilc_v SYMILC_MVEC(log)(symilc_v);
#ifdef __cplusplus
}
#endif
#endif
