/*
 * Matrix exponential of each matrix of a stack: the algorithm of cmpc/expm.py (scaling and
 * squaring with the degree-18 Taylor polynomial in Paterson-Stockmeyer form, each matrix scaled
 * by its own power of two), one matrix at a time in plain C. numpy's batched version spends most
 * of its time in the overhead of some thirty array operations on a stack of 100 7 x 7
 * matrices; here the same arithmetic runs without it. cmpc/expm.py documents the constants.
 *
 * Called through ctypes; the importable module only lets the build place the library.
 */
#include <math.h>
#include <string.h>

#include <Python.h>

#define THETA18 1.090863719290036 /* see _THETA18 in cmpc/expm.py */
#define MAXM 16                   /* largest matrix done on the stack; larger ones are refused */

/* c = a b for m x m row-major matrices (c distinct from a and b). */
static inline __attribute__((always_inline)) void matmul(int m, const double *a, const double *b, double *restrict c)
{
    for (int i = 0; i < m; i++) {
        double *ci = c + i * m;
        for (int j = 0; j < m; j++) ci[j] = 0.0;
        for (int k = 0; k < m; k++) {
            double aik = a[i * m + k];
            const double *bk = b + k * m;
            for (int j = 0; j < m; j++) ci[j] += aik * bk[j];
        }
    }
}

/* c = a b for 7 x 7 matrices that are zero in rows 4..6, columns 0..3 (block upper triangular:
 * the discretization's augmented matrices and every product of them). The same sums as matmul,
 * term by term in the same order, less the terms that are structurally zero: adding a product
 * 0 * x (x finite) to a running sum that started at +0 leaves it unchanged, so the result is
 * matmul's to the bit, for a quarter of the multiplications. */
static inline __attribute__((always_inline)) void matmul_aug7(const double *a, const double *b, double *restrict c)
{
    for (int i = 0; i < 4; i++) {
        double *ci = c + 7 * i;
        for (int j = 0; j < 7; j++) ci[j] = 0.0;
        for (int k = 0; k < 4; k++) {
            double aik = a[7 * i + k];
            const double *bk = b + 7 * k;
            for (int j = 0; j < 7; j++) ci[j] += aik * bk[j];
        }
        for (int k = 4; k < 7; k++) {
            double aik = a[7 * i + k];
            const double *bk = b + 7 * k;
            for (int j = 4; j < 7; j++) ci[j] += aik * bk[j];
        }
    }
    for (int i = 4; i < 7; i++) {
        double *ci = c + 7 * i;
        for (int j = 0; j < 7; j++) ci[j] = 0.0;
        for (int k = 4; k < 7; k++) {
            double aik = a[7 * i + k];
            const double *bk = b + 7 * k;
            for (int j = 4; j < 7; j++) ci[j] += aik * bk[j];
        }
    }
}

/* expm of one m x m matrix; aug (a constant where inlined): M has matmul_aug7's structure. */
static inline __attribute__((always_inline)) int expm_one_any(int m, const double *M, double *E, int aug)
{
#define MATMUL(a, b, c) (aug ? matmul_aug7(a, b, c) : matmul(m, a, b, c))
    double P1[MAXM * MAXM], P2[MAXM * MAXM], P3[MAXM * MAXM], A4[MAXM * MAXM], T[MAXM * MAXM];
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

static inline __attribute__((always_inline)) int expm_one(int m, const double *M, double *E)
{
    return expm_one_any(m, M, E, 0);
}

static __attribute__((noinline)) int expm_7(long n, const double *M, double *E)
{
    for (long i = 0; i < n; i++) {
        int code = expm_one(7, M + i * 49, E + i * 49);
        if (code) return code;
    }
    return 0;
}

/* expm of each of the n m x m matrices of M into E. 0 on success, 1 if a matrix holds NaN or
 * inf, 2 if its norm overflows, 3 if m is out of range. */
int cmpc_expm_batched(long n, int m, const double *M, double *E)
{
    if (m < 1 || m > MAXM) return 3;
    if (m == 7) return expm_7(n, M, E); /* the discretization's augmented matrices */
    for (long i = 0; i < n; i++) {
        int code = expm_one(m, M + i * m * m, E + i * m * m);
        if (code) return code;
    }
    return 0;
}

/*
 * The ZOH/FOH discretization of n stages (cmpc/mpc/ltv.py, discretize): for each stage the
 * augmented 7 x 7 matrix [[A dt, B dt, 0, c dt], [0, 0, 1, 0], 0, 0], its exponential, and
 * from it Phi, the input terms and the affine term. Stage i has the length dt[i % N] and the
 * hold foh[i % N] (several trajectories' stages back to back). A (n, 4, 4), B and c (n, 4).
 * Output, one buffer of 28 n doubles: Phi (n, 4, 4), Bu (n, 4), Bn (n, 4), cd (n, 4); a FOH
 * stage has Bu = G1 - G2 and Bn = G2, a ZOH stage Bu = G1 and Bn = 0. Return codes as
 * cmpc_expm_batched's.
 */
int cmpc_discretize(long n, long N, const double *A, const double *B, const double *c, const double *dt,
                    const unsigned char *foh, double *out)
{
    double *Phi = out, *Bu = out + 16 * n, *Bn = out + 20 * n, *cd = out + 24 * n;
    double M[49], E[49];
    for (long i = 0; i < n; i++) {
        const long k = i % N;
        const double h = dt[k];
        const double *Ai = A + 16 * i, *Bi = B + 4 * i, *ci = c + 4 * i;
        memset(M, 0, sizeof M);
        for (int r = 0; r < 4; r++) {
            for (int q = 0; q < 4; q++) M[7 * r + q] = Ai[4 * r + q] * h;
            M[7 * r + 4] = Bi[r] * h;
            M[7 * r + 6] = ci[r] * h;
        }
        M[7 * 4 + 5] = 1.0; /* (1/dt) * dt */
        int code = expm_one_any(7, M, E, 1);
        if (code) return code;
        for (int r = 0; r < 4; r++) {
            for (int q = 0; q < 4; q++) Phi[16 * i + 4 * r + q] = E[7 * r + q];
            const double g1 = E[7 * r + 4], g2 = E[7 * r + 5];
            Bu[4 * i + r] = foh[k] ? g1 - g2 : g1;
            Bn[4 * i + r] = foh[k] ? g2 : 0.0;
            cd[4 * i + r] = E[7 * r + 6];
        }
    }
    return 0;
}

static struct PyModuleDef expm_module = {PyModuleDef_HEAD_INIT, "_expm", NULL, -1, NULL, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__expm(void) { return PyModule_Create(&expm_module); }
