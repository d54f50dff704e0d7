// symilc: casadi_real as a vector of doubles, one lane per trial (after vector_math.h, before CasADi's
// generated C, compiled as C++). Arithmetic, comparisons and if_else map to the vector unit; the
// elementary functions to glibc's libmvec (vector_math.h: all of them on glibc >= 2.35); sqrt, fabs,
// floor, ceil, fmin, fmax and copysign to exact vector instructions; tanh and atan to our own
// (vector_math.h); what is left (fmod, the functions libmvec lacks on an older glibc) runs lane by
// lane through the scalar library.
#include <cmath>
#if defined(__AVX__)
#include <immintrin.h>
#elif defined(__SSE4_1__)
#include <smmintrin.h>
#elif defined(__SSE2__)
#include <emmintrin.h>
#endif
#define SYMILC_LANES SYMILC_WIDTH
#define SYMILC_LANE(x, l) ((x).v[l])
// CasADi's helpers (casadi_fabs, casadi_fmin, casadi_expm1, ...) call the C99 functions, as in the C build
#ifndef __STDC_VERSION__
#define __STDC_VERSION__ 199901L
#endif

struct vreal {
  symilc_v v;
  vreal() = default;
  vreal(double d) : v(d - symilc_v{}) {}   // d - 0 keeps the sign of -0, as the C build does
  vreal(symilc_v x) : v(x) {}
};

inline vreal operator+(vreal a, vreal b) { return a.v + b.v; }
inline vreal operator-(vreal a, vreal b) { return a.v - b.v; }
inline vreal operator*(vreal a, vreal b) { return a.v * b.v; }
inline vreal operator/(vreal a, vreal b) { return a.v / b.v; }
inline vreal operator-(vreal a) { return -a.v; }
inline vreal operator+(vreal a) { return a; }
inline vreal& operator+=(vreal& a, vreal b) { a.v += b.v; return a; }
inline vreal& operator-=(vreal& a, vreal b) { a.v -= b.v; return a; }
inline vreal& operator*=(vreal& a, vreal b) { a.v *= b.v; return a; }
inline vreal& operator/=(vreal& a, vreal b) { a.v /= b.v; return a; }

#define SYMILC_MASK(m) (__builtin_convertvector(-(m), symilc_v))
inline vreal operator<(vreal a, vreal b) { return SYMILC_MASK(a.v < b.v); }
inline vreal operator<=(vreal a, vreal b) { return SYMILC_MASK(a.v <= b.v); }
inline vreal operator>(vreal a, vreal b) { return SYMILC_MASK(a.v > b.v); }
inline vreal operator>=(vreal a, vreal b) { return SYMILC_MASK(a.v >= b.v); }
inline vreal operator==(vreal a, vreal b) { return SYMILC_MASK(a.v == b.v); }
inline vreal operator!=(vreal a, vreal b) { return SYMILC_MASK(a.v != b.v); }
inline vreal operator!(vreal a) { return SYMILC_MASK(a.v == 0); }
inline vreal operator&&(vreal a, vreal b) { return SYMILC_MASK((a.v != 0) & (b.v != 0)); }
inline vreal operator||(vreal a, vreal b) { return SYMILC_MASK((a.v != 0) | (b.v != 0)); }
inline vreal symilc_select(vreal c, vreal a, vreal b) { return c.v != 0 ? a.v : b.v; }

#define SYMILC_UNARY(f) \
  inline vreal f(vreal a) { vreal r; for (int l = 0; l < SYMILC_LANES; ++l) r.v[l] = std::f(a.v[l]); return r; }
#define SYMILC_BINARY(f) \
  inline vreal f(vreal a, vreal b) { vreal r; for (int l = 0; l < SYMILC_LANES; ++l) r.v[l] = std::f(a.v[l], b.v[l]); return r; }

#ifdef SYMILC_MVEC
#define SYMILC_VECTOR1(f) inline vreal f(vreal a) { return SYMILC_MVEC(f)(a.v); }
#define SYMILC_VECTOR2(f) inline vreal f(vreal a, vreal b) { return SYMILC_MVEC2(f)(a.v, b.v); }
SYMILC_MVEC_ALL(SYMILC_VECTOR1, SYMILC_VECTOR2)
#else
SYMILC_MVEC_BASE(SYMILC_UNARY, SYMILC_BINARY)
#endif
inline vreal tanh(vreal a) { return symilc_own_tanh(a.v); }
inline vreal atan(vreal a) { return symilc_own_atan(a.v); }
#ifndef SYMILC_MVEC_FULL
SYMILC_MVEC_OTHERS(SYMILC_UNARY, SYMILC_BINARY)
#endif
SYMILC_BINARY(fmod)

// exact in every lane: the same bits as the scalar functions
inline vreal fabs(vreal a) { return (symilc_v)((symilc_vi)a.v & ~(symilc_vi{} + (1LL << 63))); }
inline vreal copysign(vreal a, vreal b) {
  symilc_vi sign = symilc_vi{} + (1LL << 63);
  return (symilc_v)(((symilc_vi)a.v & ~sign) | ((symilc_vi)b.v & sign));
}
inline vreal fmin(vreal a, vreal b) { return SYMILC_FMIN(a.v, b.v); }   // vector_math.h: the C build's too
inline vreal fmax(vreal a, vreal b) { return SYMILC_FMAX(a.v, b.v); }
#if defined(__AVX__) && SYMILC_WIDTH == 4
inline vreal sqrt(vreal a) { return (symilc_v)_mm256_sqrt_pd((__m256d)a.v); }
inline vreal floor(vreal a) { return (symilc_v)_mm256_round_pd((__m256d)a.v, _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC); }
inline vreal ceil(vreal a) { return (symilc_v)_mm256_round_pd((__m256d)a.v, _MM_FROUND_TO_POS_INF | _MM_FROUND_NO_EXC); }
#elif defined(__SSE2__) && SYMILC_WIDTH == 2
inline vreal sqrt(vreal a) { return (symilc_v)_mm_sqrt_pd((__m128d)a.v); }
#if defined(__SSE4_1__)
inline vreal floor(vreal a) { return (symilc_v)_mm_round_pd((__m128d)a.v, _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC); }
inline vreal ceil(vreal a) { return (symilc_v)_mm_round_pd((__m128d)a.v, _MM_FROUND_TO_POS_INF | _MM_FROUND_NO_EXC); }
#else
SYMILC_UNARY(floor) SYMILC_UNARY(ceil)
#endif
#else
SYMILC_UNARY(sqrt) SYMILC_UNARY(floor) SYMILC_UNARY(ceil)
#endif

#define casadi_real vreal
