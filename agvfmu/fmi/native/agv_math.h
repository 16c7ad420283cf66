/*
 * The few numerical primitives the native models need that no equation of the core gives the
 * C generator: each is the C twin of one Python operation, written by hand and tested against
 * it (tests/test_native_models.py).
 *
 *   agv_wrap_angle   agvfmu.core.wrap_angle (Python's float floor modulo)
 *   agv_fsum         math.fsum: the correctly rounded sum (Shewchuk's exact partials)
 *   agv_radians      math.radians: x * (pi / 180), as CPython computes it
 *   agv_python_max   Python's max(a, b) / min(a, b) of two floats (the first of equals)
 */
#ifndef AGV_MATH_H
#define AGV_MATH_H

#include <math.h>
#include <stddef.h>

static inline double agv_wrap_angle(double angle) {
    const double pi = 3.141592653589793, tau = 6.283185307179586;
    double r, m;
    if (angle > -pi && angle <= pi) return angle;
    /* Python's float %: fmod, then the sign of the divisor */
    m = fmod(pi - angle, tau);
    if (m != 0.0 && m < 0.0) m += tau;
    r = pi - m;
    return r <= -pi ? r + tau : r;
}

/* the correctly rounded sum of n finite doubles (inf if it overflows) */
static inline double agv_fsum(const double *values, size_t n) {
    double partials[128];
    size_t m = 0;
    for (size_t k = 0; k < n; ++k) {
        double x = values[k];
        size_t i = 0;
        for (size_t j = 0; j < m; ++j) {
            double y = partials[j], hi, lo;
            if (fabs(x) < fabs(y)) {
                const double swap = x;
                x = y;
                y = swap;
            }
            hi = x + y;
            lo = y - (hi - x);
            if (lo != 0.0) partials[i++] = lo;
            x = hi;
        }
        if (!isfinite(x)) return x;
        m = i;
        if (m < sizeof partials / sizeof partials[0]) partials[m++] = x;
    }
    if (m == 0) return 0.0;
    {
        size_t k = m - 1;
        double hi = partials[k], lo = 0.0;
        while (k > 0) {
            const double x = hi, y = partials[--k];
            hi = x + y;
            lo = y - (hi - x);
            if (lo != 0.0) break;
        }
        /* half-way cases: round to even as if the remaining partials were summed exactly */
        if (k > 0 && ((lo < 0.0 && partials[k - 1] < 0.0) || (lo > 0.0 && partials[k - 1] > 0.0))) {
            const double y = lo * 2.0, x = hi + y;
            if (y == x - hi) hi = x;
        }
        return hi;
    }
}

static inline double agv_radians(double degrees) { return degrees * (3.141592653589793 / 180.0); }

/* Python's max(a, b): b if b > a else a; min(a, b): b if b < a else a */
static inline double agv_python_max(double a, double b) { return b > a ? b : a; }
static inline double agv_python_min(double a, double b) { return b < a ? b : a; }

#endif
