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

#include "_expm_core.h"

#define MAXM CMPC_EXPM_MAXM

/* expm of one m x m matrix; aug (a constant where inlined): M is a 7 x 7 augmented matrix whose
 * rows 4..6 are zero in columns 0..3 (cmpc_matmul_block's structure with ns = 4). */
static inline __attribute__((always_inline)) int expm_one_any(int m, const double *M, double *E, int aug)
{
    return aug ? cmpc_expm18(7, 4, M, E) : cmpc_expm18(m, 0, M, E);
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
