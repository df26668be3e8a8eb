/*
 * The matrix exponential of one matrix, shared by _expm.c (the steering stages' 7 x 7 augmented
 * matrices and any m x m stack) and longitudinal/_longstep.c (the longitudinal stages' 9 x 9):
 * the algorithm of cmpc/mpc/expm.py (scaling and squaring with the degree-18 Taylor polynomial in
 * Paterson-Stockmeyer form), which documents the constants. One copy of the arithmetic, so that
 * every C path equals numpy's to the bit.
 */
#ifndef CMPC_EXPM_CORE_H
#define CMPC_EXPM_CORE_H

#include <math.h>
#include <string.h>

#define THETA18 1.090863719290036 /* see _THETA18 in cmpc/mpc/expm.py */
#define CMPC_EXPM_MAXM 16         /* largest matrix done on the stack; larger ones are refused */

/* c = a b for m x m row-major matrices (c distinct from a and b) that are zero in rows ns..m-1,
 * columns 0..ns-1 (block upper triangular: a discretization's augmented matrices, with ns the
 * state count, and every product of them; ns = 0 is the dense product). The dense product's
 * sums, term by term in its order, less the terms that are structurally zero: adding a product
 * 0 * x (x finite) to a running sum that started at +0 leaves it unchanged, so the result is the
 * dense product's to the bit. Inlined with constant m and ns, the loops have fixed bounds. */
static inline __attribute__((always_inline)) void cmpc_matmul_block(int m, int ns, const double *a, const double *b,
                                                                    double *restrict c)
{
    for (int i = 0; i < ns; i++) {
        double *ci = c + m * i;
        for (int j = 0; j < m; j++) ci[j] = 0.0;
        for (int k = 0; k < ns; k++) {
            double aik = a[m * i + k];
            const double *bk = b + m * k;
            for (int j = 0; j < m; j++) ci[j] += aik * bk[j];
        }
        for (int k = ns; k < m; k++) {
            double aik = a[m * i + k];
            const double *bk = b + m * k;
            for (int j = ns; j < m; j++) ci[j] += aik * bk[j];
        }
    }
    for (int i = ns; i < m; i++) {
        double *ci = c + m * i;
        for (int j = 0; j < m; j++) ci[j] = 0.0;
        for (int k = ns; k < m; k++) {
            double aik = a[m * i + k];
            const double *bk = b + m * k;
            for (int j = ns; j < m; j++) ci[j] += aik * bk[j];
        }
    }
}

/* expm of one m x m matrix M (m <= CMPC_EXPM_MAXM) into E, M with cmpc_matmul_block's structure
 * for ns (0: any matrix). 0 on success, 1 if M holds NaN or inf, 2 if its norm overflows. */
static inline __attribute__((always_inline)) int cmpc_expm18(int m, int ns, const double *M, double *E)
{
#define MATMUL(a, b, c) cmpc_matmul_block(m, ns, a, b, c)
    double P1[CMPC_EXPM_MAXM * CMPC_EXPM_MAXM], P2[CMPC_EXPM_MAXM * CMPC_EXPM_MAXM];
    double P3[CMPC_EXPM_MAXM * CMPC_EXPM_MAXM], A4[CMPC_EXPM_MAXM * CMPC_EXPM_MAXM];
    double T[CMPC_EXPM_MAXM * CMPC_EXPM_MAXM];
    int mm = m * m;
    /* 1-norm (largest absolute column sum); NaN or inf anywhere makes it non-finite */
    double norm = 0.0, guard = 0.0;
    for (int j = 0; j < m; j++) {
        double s = 0.0;
        for (int i = 0; i < m; i++) s += fabs(M[i * m + j]);
        guard += s;
        norm = s > norm ? s : norm;
    }
    if (!isfinite(guard)) {
        for (int q = 0; q < mm; q++)
            if (!isfinite(M[q])) return 1;
        return 2;
    }
    int s = norm > THETA18 ? (int)ceil(log2(norm / THETA18)) : 0;
    double scale = ldexp(1.0, -s); /* a power of two: exact */
    for (int q = 0; q < mm; q++) P1[q] = M[q] * scale;
    MATMUL(P1, P1, P2);
    MATMUL(P2, P1, P3);
    MATMUL(P2, P2, A4);
    /* T = B0 + A^4 (B1 + A^4 (B2 + A^4 (B3 + A^4 B4))), B_j = sum_i A^i / (4j + i)!, B4 = A^2 / 18! */
    double c[19], fact = 1.0;
    for (int k = 0; k <= 18; k++) {
        fact *= k > 0 ? k : 1; /* k! is exact in a double for k <= 18 */
        c[k] = 1.0 / fact;    /* so each coefficient is correctly rounded */
    }
    double *R = E;
    for (int q = 0; q < mm; q++) R[q] = c[18] * P2[q] + c[17] * P1[q];
    for (int i = 0; i < m; i++) R[i * m + i] += c[16];
    for (int j = 3; j >= 0; j--) {
        MATMUL(A4, R, T);
        const double c0 = c[4 * j], c1 = c[4 * j + 1], c2 = c[4 * j + 2], c3 = c[4 * j + 3];
        for (int q = 0; q < mm; q++) R[q] = T[q] + c1 * P1[q] + c2 * P2[q] + c3 * P3[q];
        for (int i = 0; i < m; i++) R[i * m + i] += c0;
    }
    for (int k = 0; k < s; k++) {
        MATMUL(R, R, T);
        memcpy(R, T, sizeof(double) * mm);
    }
    return 0;
#undef MATMUL
}

#endif
