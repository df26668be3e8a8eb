/*
 * Shared by the step kernels (_step.c) and the longitudinal ones (longitudinal/_longstep.c):
 * np.interp of several columns at once, with numpy's formula, so that both C paths equal their
 * numpy fallbacks to the bit.
 */
#ifndef CMPC_INTERP_H
#define CMPC_INTERP_H

/*
 * np.interp(x, xp, fp) for ncol columns of fp at once (fp (nxp, ncol), row-major, or a column
 * of a wider array: stride = its row length), out (nx, ncol) with row stride out_stride. xp
 * increasing, nxp >= 1; the same formula as numpy's (slope from the left node, the right node's
 * formula where that gives NaN, the node's value where x equals it).
 */
static void interp_columns(long nx, const double *xv, long nxp, const double *xp, const double *fp, long stride,
                           int ncol, double *out, long out_stride)
{
    long j = 0;
    for (long i = 0; i < nx; i++) {
        const double xi = xv[i];
        double *oi = out + out_stride * i;
        if (xi != xi) { /* NaN in, NaN out */
            for (int q = 0; q < ncol; q++) oi[q] = xi;
            continue;
        }
        if (xi < xp[0]) { /* left of the first node */
            for (int q = 0; q < ncol; q++) oi[q] = fp[q];
            continue;
        }
        if (xi > xp[nxp - 1]) {
            for (int q = 0; q < ncol; q++) oi[q] = fp[(nxp - 1) * stride + q];
            continue;
        }
        /* largest j with xp[j] <= xi (xv is usually increasing: search from the last j) */
        if (j >= nxp || xp[j] > xi) j = 0;
        while (j + 1 < nxp && xp[j + 1] <= xi) j++;
        if (j == nxp - 1 || xp[j] == xi) {
            for (int q = 0; q < ncol; q++) oi[q] = fp[j * stride + q];
            continue;
        }
        const double *f0 = fp + j * stride, *f1 = fp + (j + 1) * stride;
        const double dx = xp[j + 1] - xp[j];
        for (int q = 0; q < ncol; q++) {
            const double slope = (f1[q] - f0[q]) / dx;
            double v = slope * (xi - xp[j]) + f0[q];
            if (v != v) {
                v = slope * (xi - xp[j + 1]) + f1[q];
                if (v != v && f0[q] == f1[q]) v = f0[q];
            }
            oi[q] = v;
        }
    }
}

#endif
