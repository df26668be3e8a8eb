/*
 * Shared by the step kernels (_step.c) and the longitudinal ones (longitudinal/_longstep.c):
 * numpy's NaN-propagating maximum, minimum and sign, and the Fiala tire's tangent, one copy of
 * the arithmetic so that both C paths equal their numpy fallbacks to the bit.
 */
#ifndef CMPC_FIALA_H
#define CMPC_FIALA_H

#include <math.h>

/* np.maximum and np.minimum: NaN if either argument is NaN */
static inline double npmax(double a, double b) { return (a >= b || a != a) ? a : b; }
static inline double npmin(double a, double b) { return (a <= b || a != a) ? a : b; }
static inline double npsign(double a) { return a > 0.0 ? 1.0 : (a < 0.0 ? -1.0 : (a == 0.0 ? 0.0 : a)); }

/* The single-friction tire's tangent at the slip clipped to its useful band (physics/tire.py,
 * _tangent): band, clipped slip, force and slope. */
static inline void tangent(double alpha, double mu, double fz, double c, double fx, double band_k, double min_cap,
                           double *band_out, double *alpha_c_out, double *force_out, double *slope_out)
{
    double peak = mu * fz;
    double cap = sqrt(npmax(peak * peak - fx * fx, 0.0));
    double t_sl = 3.0 * cap / c;
    double band = atan(t_sl * band_k);
    double alpha_c = npmin(npmax(alpha, -band), band);
    double alpha_sl = atan(t_sl);
    double safe = npmax(cap, min_cap);
    double t = tan(npmin(npmax(alpha_c, -1.5), 1.5));
    const double k2 = 1.0, k3 = 1.0 - 2.0 / 3.0;
    double c2 = c * c, c3 = pow(c, 3.0);
    double linear = -c * t + c2 / (3.0 * safe) * k2 * fabs(t) * t - c3 / (9.0 * (safe * safe)) * k3 * (t * t * t);
    double dfdt = -c + 2.0 * c2 / (3.0 * safe) * k2 * fabs(t) - c3 / (3.0 * (safe * safe)) * k3 * (t * t);
    int inside = fabs(alpha_c) < alpha_sl;
    int has_cap = cap > min_cap;
    double force = inside ? linear : -cap * npsign(alpha_c);
    double slope = inside ? dfdt * (1.0 + t * t) : 0.0;
    *band_out = band;
    *alpha_c_out = alpha_c;
    *force_out = has_cap ? force : 0.0;
    *slope_out = has_cap ? slope : 0.0;
}

#endif
