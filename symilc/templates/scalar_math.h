/* symilc: the C build's sin, cos, exp, log through the same vector functions as the SIMD lanes. */
#ifdef SYMILC_MVEC
static inline double symilc_sin(double x) { return SYMILC_MVEC(sin)((symilc_v){0} + x)[0]; }
static inline double symilc_cos(double x) { return SYMILC_MVEC(cos)((symilc_v){0} + x)[0]; }
static inline double symilc_exp(double x) { return SYMILC_MVEC(exp)((symilc_v){0} + x)[0]; }
static inline double symilc_log(double x) { return SYMILC_MVEC(log)((symilc_v){0} + x)[0]; }
#define sin symilc_sin
#define cos symilc_cos
#define exp symilc_exp
#define log symilc_log
#endif
