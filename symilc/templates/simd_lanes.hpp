// symilc: casadi_real as a vector of doubles, one lane per trial (after vector_math.h, before CasADi's
// generated C, compiled as C++). Arithmetic maps to the vector unit, sin/cos/exp/log to glibc's libmvec, other
// functions and if_else run lane by lane.
#include <cmath>
#define SYMILC_LANES SYMILC_WIDTH
#define SYMILC_LANE(x, l) ((x).v[l])

struct vreal {
  symilc_v v;
  vreal() = default;
  vreal(double d) : v(symilc_v{} + d) {}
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
inline vreal symilc_select(vreal c, vreal a, vreal b) {
  vreal r;
  for (int l = 0; l < SYMILC_LANES; ++l) r.v[l] = c.v[l] != 0 ? a.v[l] : b.v[l];
  return r;
}

#define SYMILC_UNARY(f) \
  inline vreal f(vreal a) { vreal r; for (int l = 0; l < SYMILC_LANES; ++l) r.v[l] = std::f(a.v[l]); return r; }
#define SYMILC_BINARY(f) \
  inline vreal f(vreal a, vreal b) { vreal r; for (int l = 0; l < SYMILC_LANES; ++l) r.v[l] = std::f(a.v[l], b.v[l]); return r; }

#ifdef SYMILC_MVEC
inline vreal sin(vreal a) { return SYMILC_MVEC(sin)(a.v); }
inline vreal cos(vreal a) { return SYMILC_MVEC(cos)(a.v); }
inline vreal exp(vreal a) { return SYMILC_MVEC(exp)(a.v); }
inline vreal log(vreal a) { return SYMILC_MVEC(log)(a.v); }
#else
SYMILC_UNARY(sin) SYMILC_UNARY(cos) SYMILC_UNARY(exp) SYMILC_UNARY(log)
#endif
SYMILC_UNARY(tan) SYMILC_UNARY(asin) SYMILC_UNARY(acos) SYMILC_UNARY(atan) SYMILC_UNARY(sinh) SYMILC_UNARY(cosh)
SYMILC_UNARY(tanh) SYMILC_UNARY(asinh) SYMILC_UNARY(acosh) SYMILC_UNARY(atanh) SYMILC_UNARY(sqrt) SYMILC_UNARY(fabs)
SYMILC_UNARY(floor) SYMILC_UNARY(ceil) SYMILC_UNARY(erf) SYMILC_UNARY(expm1) SYMILC_UNARY(log1p) SYMILC_UNARY(cbrt)
SYMILC_UNARY(log10)
SYMILC_BINARY(pow) SYMILC_BINARY(atan2) SYMILC_BINARY(fmod) SYMILC_BINARY(fmin) SYMILC_BINARY(fmax)
SYMILC_BINARY(copysign) SYMILC_BINARY(hypot)

#define casadi_real vreal
