/*
 * Primal-dual interior-point solver for tree-structured linear-quadratic QPs.
 *
 * The tree has one root and M branches of N stages. Every branch j shares the fixed initial
 * state xi_0 and the root input u_0; after the root the branches are independent:
 *
 *   min  sum_j sum_{k=0..N} 1/2 w_jk' H_jk w_jk + h_jk' w_jk,      w_jk = [xi_jk; u_jk]
 *   s.t. xi_j,k+1 = A_jk xi_jk + B_jk u_jk + c_jk                   k = 0..N-1
 *        lo_jk <= C_jk w_jk <= hi_jk                                 (infinite bounds: no row)
 *        xi_j0 = x0,  u_j0 = u_0 for every j.
 *
 * Each Newton system is solved by a Riccati recursion along every branch; the branches meet at
 * the root, where the sum of their cost-to-go Hessians in u_0 gives the shared step. A
 * contingency therefore costs one more branch (linear in M and N). Mehrotra predictor-corrector
 * steps; the factorization is shared by the predictor and the corrector.
 *
 * Arrays are row-major and contiguous over (branch, node): A (M,N,nx,nx), B (M,N,nx,nu),
 * c (M,N,nx), H (M,N+1,nw,nw), h (M,N+1,nw), C (M,N+1,nc,nw), lo/hi (M,N+1,nc), nw = nx + nu.
 * The plain C interface (no Python API) is called through ctypes.
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include <Python.h>

enum {
    TREEQP_SOLVED = 0,
    TREEQP_MAX_ITER = 1,
    TREEQP_NUMERICS = 2,
    TREEQP_BAD_DIMS = 3,
    TREEQP_ACCEPTABLE = 4, /* stopped (round-off or iteration limit) within acc x the tolerances */
};

typedef struct {
    int M, N, nx, nu, nc, nw, nn; /* nn = N + 1 nodes per branch */
} Dims;

/* Every kernel is inlined into one solver body per set of dimensions, so that for the
 * contingency QP's fixed sizes the compiler sees constant loop bounds and unrolls. */
#define KERNEL static inline __attribute__((always_inline))

/* Workspace layout: every array is a slice of one caller-owned double buffer. */
typedef struct {
    double *Hh;   /* (M, nn, nw, nw) Hessian with the barrier terms */
    double *g;    /* (M, nn, nw) right-hand side of the Newton step */
    double *rd;   /* (M, nn, nw) stationarity residual */
    double *req;  /* (M, N, nx) dynamics residual */
    double *rpl, *rpu, *rcl, *rcu; /* (M, nn, nc) */
    double *wgt;  /* (M, nn, nc) barrier weight of each row */
    double *P;    /* (M, nn, nx, nx) cost-to-go Hessians */
    double *p;    /* (M, nn, nx) */
    double *L;    /* (M, nn, nu, nu) Cholesky factors */
    double *Y;    /* (M, nn, nu, nx) L^-1 S_bar */
    double *y;    /* (M, nn, nu) */
    double *dw, *dpi, *dtl, *dtu, *dll, *dlu;
    double *dtl_a, *dtu_a, *dll_a, *dlu_a; /* affine (predictor) directions */
    double *Lroot; /* (nu, nu) */
    double *rroot; /* (nu) */
    double *tmp;   /* scratch: nx*nx + 2*nx*nu + 4*nx + 4*nu + nw */
    double *bw, *bpi, *bt, *bl; /* best acceptable iterate: w, pi, (tl, tu), (ll, lu) */
    double *cval; /* (M, nn, nc, nw) nonzeros of each row of C, packed at the row's start */
    unsigned char *hasl, *hasu; /* (M, nn, nc) */
    unsigned char *cnz;  /* (M, nn, nc) number of nonzeros of the row */
    unsigned char *cidx; /* (M, nn, nc, nw) their columns */
} Work;

KERNEL long work_doubles(const Dims *d)
{
    long M = d->M, N = d->N, nn = d->nn, nx = d->nx, nu = d->nu, nc = d->nc, nw = d->nw;
    long n = 0;
    n += M * nn * nw * nw;            /* Hh */
    n += 2 * M * nn * nw;             /* g, rd */
    n += M * N * nx;                  /* req */
    n += 5 * M * nn * nc;             /* rpl rpu rcl rcu wgt */
    n += M * nn * nx * nx + M * nn * nx; /* P p */
    n += M * nn * nu * nu + M * nn * nu * nx + M * nn * nu; /* L Y y */
    n += M * nn * nw + M * N * nx;    /* dw dpi */
    n += 8 * M * nn * nc;             /* dtl dtu dll dlu and affine copies */
    n += nu * nu + nu;                /* root */
    n += nx * nx + 2 * nx * nu + 4 * nx + 4 * nu + nw; /* tmp */
    n += M * nn * nc * nw;            /* cval */
    n += M * nn * nw + M * N * nx + 4 * M * nn * nc; /* best iterate */
    n += (3 * M * nn * nc + M * nn * nc * nw + 7) / 8 + 1; /* masks and indices, in doubles */
    return n;
}

long treeqp_work_size(int M, int N, int nx, int nu, int nc)
{
    Dims d = {M, N, nx, nu, nc, nx + nu, N + 1};
    if (M < 1 || N < 1 || nx < 1 || nu < 1 || nc < 0) return -1;
    return work_doubles(&d);
}

KERNEL void work_map(const Dims *d, double *buf, Work *w)
{
    long M = d->M, N = d->N, nn = d->nn, nx = d->nx, nu = d->nu, nc = d->nc, nw = d->nw;
    double *q = buf;
#define TAKE(ptr, count) do { (ptr) = q; q += (count); } while (0)
    TAKE(w->Hh, M * nn * nw * nw);
    TAKE(w->g, M * nn * nw);
    TAKE(w->rd, M * nn * nw);
    TAKE(w->req, M * N * nx);
    TAKE(w->rpl, M * nn * nc);
    TAKE(w->rpu, M * nn * nc);
    TAKE(w->rcl, M * nn * nc);
    TAKE(w->rcu, M * nn * nc);
    TAKE(w->wgt, M * nn * nc);
    TAKE(w->P, M * nn * nx * nx);
    TAKE(w->p, M * nn * nx);
    TAKE(w->L, M * nn * nu * nu);
    TAKE(w->Y, M * nn * nu * nx);
    TAKE(w->y, M * nn * nu);
    TAKE(w->dw, M * nn * nw);
    TAKE(w->dpi, M * N * nx);
    TAKE(w->dtl, M * nn * nc);
    TAKE(w->dtu, M * nn * nc);
    TAKE(w->dll, M * nn * nc);
    TAKE(w->dlu, M * nn * nc);
    TAKE(w->dtl_a, M * nn * nc);
    TAKE(w->dtu_a, M * nn * nc);
    TAKE(w->dll_a, M * nn * nc);
    TAKE(w->dlu_a, M * nn * nc);
    TAKE(w->Lroot, nu * nu);
    TAKE(w->rroot, nu);
    TAKE(w->tmp, nx * nx + 2 * nx * nu + 4 * nx + 4 * nu + nw);
    TAKE(w->cval, M * nn * nc * nw);
    TAKE(w->bw, M * nn * nw);
    TAKE(w->bpi, M * N * nx);
    TAKE(w->bt, 2 * M * nn * nc);
    TAKE(w->bl, 2 * M * nn * nc);
#undef TAKE
    w->hasl = (unsigned char *)q;
    w->hasu = w->hasl + M * nn * nc;
    w->cnz = w->hasu + M * nn * nc;
    w->cidx = w->cnz + M * nn * nc;
}

/* ------------------------------------------------------------------ small dense kernels */

/* In-place lower Cholesky of the n x n matrix a (row-major); 0 on success. */
KERNEL int chol(double *a, int n)
{
    for (int j = 0; j < n; j++) {
        double s = a[j * n + j];
        for (int k = 0; k < j; k++) s -= a[j * n + k] * a[j * n + k];
        if (!(s > 0.0) || !isfinite(s)) return 1;
        double ljj = sqrt(s);
        a[j * n + j] = ljj;
        for (int i = j + 1; i < n; i++) {
            double t = a[i * n + j];
            for (int k = 0; k < j; k++) t -= a[i * n + k] * a[j * n + k];
            a[i * n + j] = t / ljj;
        }
        for (int i = 0; i < j; i++) a[i * n + j] = 0.0;
    }
    return 0;
}

/* x <- L^-1 x for the n-vector x. */
KERNEL void fwd(const double *l, int n, double *x)
{
    for (int i = 0; i < n; i++) {
        double t = x[i];
        for (int k = 0; k < i; k++) t -= l[i * n + k] * x[k];
        x[i] = t / l[i * n + i];
    }
}

/* x <- L^-T x. */
KERNEL void bwd(const double *l, int n, double *x)
{
    for (int i = n - 1; i >= 0; i--) {
        double t = x[i];
        for (int k = i + 1; k < n; k++) t -= l[k * n + i] * x[k];
        x[i] = t / l[i * n + i];
    }
}

/* X <- L^-1 X for the n x m matrix X. */
KERNEL void fwd_mat(const double *l, int n, double *x, int m)
{
    for (int i = 0; i < n; i++) {
        double inv = 1.0 / l[i * n + i];
        for (int c = 0; c < m; c++) {
            double t = x[i * m + c];
            for (int k = 0; k < i; k++) t -= l[i * n + k] * x[k * m + c];
            x[i * m + c] = t * inv;
        }
    }
}

/* ------------------------------------------------------------------ the solver */

typedef struct {
    const double *A, *B, *c, *H, *h, *C, *lo, *hi, *x0;
} Data;

typedef struct {
    double tol_p, tol_d, tol_mu, reg, tau_min;
    int max_iter;
    double t_min, mu0; /* start: slacks at least t_min, multipliers mu0 / slack */
    double tau_max, acc;
} Settings;

#define IDX_NODE(d, j, k) ((long)(j) * (d)->nn + (k))

/* Residuals at the iterate (w, pi, t, lambda); returns mu, writes the inf-norms. */
KERNEL double residuals(const Dims *d, const Data *D, const Work *W, const double *w, const double *pi,
                        const double *tl, const double *tu, const double *ll, const double *lu,
                        double *res_p, double *res_d)
{
    int M = d->M, N = d->N, nn = d->nn, nx = d->nx, nu = d->nu, nc = d->nc, nw = d->nw;
    double rp = 0.0, rdn = 0.0, comp = 0.0;
    long m = 0;
    for (int j = 0; j < M; j++) {
        for (int k = 0; k < nn; k++) {
            long nd = IDX_NODE(d, j, k);
            const double *Hk = D->H + nd * nw * nw, *hk = D->h + nd * nw, *wk = w + nd * nw;
            double *rd = W->rd + nd * nw;
            for (int a = 0; a < nw; a++) {
                double s = hk[a];
                for (int b = 0; b < nw; b++) s += Hk[a * nw + b] * wk[b];
                rd[a] = s;
            }
            if (k < N) { /* + [A' pi_k; B' pi_k] */
                const double *Ak = D->A + ((long)j * N + k) * nx * nx;
                const double *Bk = D->B + ((long)j * N + k) * nx * nu;
                const double *pk = pi + ((long)j * N + k) * nx;
                for (int a = 0; a < nx; a++) {
                    double s = 0.0;
                    for (int b = 0; b < nx; b++) s += Ak[b * nx + a] * pk[b];
                    rd[a] += s;
                }
                for (int a = 0; a < nu; a++) {
                    double s = 0.0;
                    for (int b = 0; b < nx; b++) s += Bk[b * nu + a] * pk[b];
                    rd[nx + a] += s;
                }
                /* dynamics residual */
                const double *ck = D->c + ((long)j * N + k) * nx;
                const double *wn = w + (nd + 1) * nw;
                double *rq = W->req + ((long)j * N + k) * nx;
                for (int a = 0; a < nx; a++) {
                    double s = ck[a] - wn[a];
                    for (int b = 0; b < nx; b++) s += Ak[a * nx + b] * wk[b];
                    for (int b = 0; b < nu; b++) s += Bk[a * nu + b] * wk[nx + b];
                    rq[a] = s;
                    if (fabs(s) > rp) rp = fabs(s);
                }
            }
            if (k > 0) { /* - pi_{k-1} */
                const double *pm = pi + ((long)j * N + k - 1) * nx;
                for (int a = 0; a < nx; a++) rd[a] -= pm[a];
            }
            for (int i = 0; i < nc; i++) {
                long r = nd * nc + i;
                if (!W->hasl[r] && !W->hasu[r]) continue;
                const double *cv = W->cval + r * nw;
                const unsigned char *cx = W->cidx + r * nw;
                int nz = W->cnz[r];
                double v = 0.0;
                for (int q = 0; q < nz; q++) v += cv[q] * wk[cx[q]];
                double lam = 0.0;
                if (W->hasl[r]) {
                    W->rpl[r] = v - D->lo[r] - tl[r];
                    if (fabs(W->rpl[r]) > rp) rp = fabs(W->rpl[r]);
                    lam += ll[r];
                    comp += tl[r] * ll[r];
                    m++;
                }
                if (W->hasu[r]) {
                    W->rpu[r] = D->hi[r] - v - tu[r];
                    if (fabs(W->rpu[r]) > rp) rp = fabs(W->rpu[r]);
                    lam -= lu[r];
                    comp += tu[r] * lu[r];
                    m++;
                }
                if (lam != 0.0)
                    for (int q = 0; q < nz; q++) rd[cx[q]] -= cv[q] * lam;
            }
        }
    }
    /* The root input is shared: its stationarity is the sum over branches (kept in branch 0). */
    for (int j = 1; j < M; j++) {
        double *r0 = W->rd + IDX_NODE(d, j, 0) * nw;
        for (int a = 0; a < nu; a++) W->rd[nx + a] += r0[nx + a];
    }
    for (int j = 0; j < M; j++) {
        for (int k = (j == 0 ? 0 : 1); k < nn; k++) {
            const double *rd = W->rd + IDX_NODE(d, j, k) * nw;
            int a0 = (k == 0) ? nx : 0; /* xi_0 is data */
            for (int a = a0; a < nw; a++)
                if (fabs(rd[a]) > rdn) rdn = fabs(rd[a]);
        }
    }
    *res_p = rp;
    *res_d = rdn;
    return m > 0 ? comp / (double)m : 0.0;
}

/* Barrier Hessians and the Riccati factorization (matrix part). 0 on success. */
KERNEL int factor(const Dims *d, const Data *D, Work *W, const double *tl, const double *tu,
                  const double *ll, const double *lu, double reg)
{
    int M = d->M, N = d->N, nn = d->nn, nx = d->nx, nu = d->nu, nc = d->nc, nw = d->nw;
    double *PA = W->tmp;            /* nx*nx */
    double *PB = PA + nx * nx;      /* nx*nu */
    for (int j = 0; j < M; j++) {
        for (int k = 0; k < nn; k++) {
            long nd = IDX_NODE(d, j, k);
            double *Hh = W->Hh + nd * nw * nw;
            memcpy(Hh, D->H + nd * nw * nw, sizeof(double) * nw * nw);
            for (int i = 0; i < nc; i++) {
                long r = nd * nc + i;
                double s = 0.0;
                if (W->hasl[r]) s += ll[r] / tl[r];
                if (W->hasu[r]) s += lu[r] / tu[r];
                W->wgt[r] = s;
                if (s == 0.0) continue;
                const double *cv = W->cval + r * nw;
                const unsigned char *cx = W->cidx + r * nw;
                int nz = W->cnz[r];
                for (int qa = 0; qa < nz; qa++) {
                    double sa = s * cv[qa];
                    double *row = Hh + cx[qa] * nw;
                    for (int qb = 0; qb < nz; qb++) row[cx[qb]] += sa * cv[qb];
                }
            }
            for (int a = nx; a < nw; a++) Hh[a * nw + a] += reg;
        }
        /* terminal node: eliminate u_N */
        {
            long nd = IDX_NODE(d, j, N);
            double *Hh = W->Hh + nd * nw * nw;
            double *L = W->L + nd * nu * nu, *Y = W->Y + nd * nu * nx, *P = W->P + nd * nx * nx;
            for (int a = 0; a < nu; a++)
                for (int b = 0; b < nu; b++) L[a * nu + b] = Hh[(nx + a) * nw + nx + b];
            if (chol(L, nu)) return 1;
            for (int a = 0; a < nu; a++)
                for (int b = 0; b < nx; b++) Y[a * nx + b] = Hh[(nx + a) * nw + b];
            fwd_mat(L, nu, Y, nx);
            for (int a = 0; a < nx; a++)
                for (int b = 0; b < nx; b++) {
                    double s = Hh[a * nw + b];
                    for (int i = 0; i < nu; i++) s -= Y[i * nx + a] * Y[i * nx + b];
                    P[a * nx + b] = s;
                }
        }
        for (int k = N - 1; k >= 0; k--) {
            long nd = IDX_NODE(d, j, k);
            const double *Ak = D->A + ((long)j * N + k) * nx * nx;
            const double *Bk = D->B + ((long)j * N + k) * nx * nu;
            const double *Pn = W->P + (nd + 1) * nx * nx;
            double *Hh = W->Hh + nd * nw * nw;
            double *L = W->L + nd * nu * nu, *Y = W->Y + nd * nu * nx, *P = W->P + nd * nx * nx;
            /* PB = Pn B, PA = Pn A */
            for (int a = 0; a < nx; a++) {
                for (int b = 0; b < nu; b++) {
                    double s = 0.0;
                    for (int i = 0; i < nx; i++) s += Pn[a * nx + i] * Bk[i * nu + b];
                    PB[a * nu + b] = s;
                }
            }
            /* R_bar = R + B' Pn B */
            for (int a = 0; a < nu; a++)
                for (int b = 0; b < nu; b++) {
                    double s = Hh[(nx + a) * nw + nx + b];
                    for (int i = 0; i < nx; i++) s += Bk[i * nu + a] * PB[i * nu + b];
                    L[a * nu + b] = s;
                }
            if (k == 0) continue; /* the root is factored once, below */
            for (int a = 0; a < nx; a++) {
                for (int b = 0; b < nx; b++) {
                    double s = 0.0;
                    for (int i = 0; i < nx; i++) s += Pn[a * nx + i] * Ak[i * nx + b];
                    PA[a * nx + b] = s;
                }
            }
            if (chol(L, nu)) return 1;
            /* S_bar = S + B' Pn A */
            for (int a = 0; a < nu; a++)
                for (int b = 0; b < nx; b++) {
                    double s = Hh[(nx + a) * nw + b];
                    for (int i = 0; i < nx; i++) s += Bk[i * nu + a] * PA[i * nx + b];
                    Y[a * nx + b] = s;
                }
            fwd_mat(L, nu, Y, nx);
            /* P = Q + A' Pn A - Y'Y, symmetrized */
            for (int a = 0; a < nx; a++)
                for (int b = a; b < nx; b++) {
                    double s = Hh[a * nw + b];
                    for (int i = 0; i < nx; i++) s += Ak[i * nx + a] * PA[i * nx + b];
                    for (int i = 0; i < nu; i++) s -= Y[i * nx + a] * Y[i * nx + b];
                    P[a * nx + b] = s;
                    P[b * nx + a] = s;
                }
        }
    }
    /* root: sum of the branches' R_bar at node 0 */
    for (int a = 0; a < nu * nu; a++) {
        double s = 0.0;
        for (int j = 0; j < M; j++) s += W->L[IDX_NODE(d, j, 0) * nu * nu + a];
        W->Lroot[a] = s;
    }
    if (chol(W->Lroot, nu)) return 1;
    return 0;
}

/* Newton direction for the right-hand side built from rc (complementarity residuals). */
KERNEL void solve_dir(const Dims *d, const Data *D, Work *W, const double *tl, const double *tu,
                      const double *ll, const double *lu, const double *rcl, const double *rcu,
                      double *dtl, double *dtu, double *dll, double *dlu)
{
    int M = d->M, N = d->N, nn = d->nn, nx = d->nx, nu = d->nu, nc = d->nc, nw = d->nw;
    double *pv = W->tmp;           /* nx */
    double *rb = pv + nx;          /* nu */
    /* g = rd + sum_i c_i [(rcl + ll rpl)/tl - (rcu + lu rpu)/tu] */
    for (int j = 0; j < M; j++)
        for (int k = 0; k < nn; k++) {
            long nd = IDX_NODE(d, j, k);
            double *g = W->g + nd * nw;
            memcpy(g, W->rd + nd * nw, sizeof(double) * nw);
            if (j > 0 && k == 0) /* the root's u residual is held by branch 0 */
                for (int a = nx; a < nw; a++) g[a] = 0.0;
            for (int i = 0; i < nc; i++) {
                long r = nd * nc + i;
                double s = 0.0;
                if (W->hasl[r]) s += (rcl[r] + ll[r] * W->rpl[r]) / tl[r];
                if (W->hasu[r]) s -= (rcu[r] + lu[r] * W->rpu[r]) / tu[r];
                if (s == 0.0) continue;
                const double *cv = W->cval + r * nw;
                const unsigned char *cx = W->cidx + r * nw;
                int nz = W->cnz[r];
                for (int q = 0; q < nz; q++) g[cx[q]] += cv[q] * s;
            }
        }
    /* backward sweep (vector part) */
    for (int a = 0; a < nu; a++) W->rroot[a] = 0.0;
    for (int j = 0; j < M; j++) {
        {
            long nd = IDX_NODE(d, j, N);
            const double *g = W->g + nd * nw, *L = W->L + nd * nu * nu, *Y = W->Y + nd * nu * nx;
            double *y = W->y + nd * nu, *p = W->p + nd * nx;
            for (int a = 0; a < nu; a++) y[a] = g[nx + a];
            fwd(L, nu, y);
            for (int a = 0; a < nx; a++) {
                double s = g[a];
                for (int i = 0; i < nu; i++) s -= Y[i * nx + a] * y[i];
                p[a] = s;
            }
        }
        for (int k = N - 1; k >= 0; k--) {
            long nd = IDX_NODE(d, j, k);
            const double *Ak = D->A + ((long)j * N + k) * nx * nx;
            const double *Bk = D->B + ((long)j * N + k) * nx * nu;
            const double *Pn = W->P + (nd + 1) * nx * nx, *pn = W->p + (nd + 1) * nx;
            const double *rq = W->req + ((long)j * N + k) * nx;
            const double *g = W->g + nd * nw;
            for (int a = 0; a < nx; a++) {
                double s = pn[a];
                for (int b = 0; b < nx; b++) s += Pn[a * nx + b] * rq[b];
                pv[a] = s;
            }
            for (int a = 0; a < nu; a++) {
                double s = g[nx + a];
                for (int i = 0; i < nx; i++) s += Bk[i * nu + a] * pv[i];
                rb[a] = s;
            }
            if (k == 0) {
                for (int a = 0; a < nu; a++) W->rroot[a] += rb[a];
                continue;
            }
            const double *L = W->L + nd * nu * nu, *Y = W->Y + nd * nu * nx;
            double *y = W->y + nd * nu, *p = W->p + nd * nx;
            memcpy(y, rb, sizeof(double) * nu);
            fwd(L, nu, y);
            for (int a = 0; a < nx; a++) {
                double s = g[a];
                for (int i = 0; i < nx; i++) s += Ak[i * nx + a] * pv[i];
                for (int i = 0; i < nu; i++) s -= Y[i * nx + a] * y[i];
                p[a] = s;
            }
        }
    }
    /* root step */
    double *du0 = rb;
    for (int a = 0; a < nu; a++) du0[a] = -W->rroot[a];
    fwd(W->Lroot, nu, du0);
    bwd(W->Lroot, nu, du0);
    /* forward sweep */
    for (int j = 0; j < M; j++) {
        double *dw0 = W->dw + IDX_NODE(d, j, 0) * nw;
        for (int a = 0; a < nx; a++) dw0[a] = 0.0;
        for (int a = 0; a < nu; a++) dw0[nx + a] = du0[a];
        for (int k = 0; k < N; k++) {
            long nd = IDX_NODE(d, j, k);
            const double *Ak = D->A + ((long)j * N + k) * nx * nx;
            const double *Bk = D->B + ((long)j * N + k) * nx * nu;
            const double *rq = W->req + ((long)j * N + k) * nx;
            const double *dwk = W->dw + nd * nw;
            double *dwn = W->dw + (nd + 1) * nw;
            for (int a = 0; a < nx; a++) {
                double s = rq[a];
                for (int b = 0; b < nx; b++) s += Ak[a * nx + b] * dwk[b];
                for (int b = 0; b < nu; b++) s += Bk[a * nu + b] * dwk[nx + b];
                dwn[a] = s;
            }
            /* du_{k+1} = -L^-T (Y dxi + y) */
            const double *L = W->L + (nd + 1) * nu * nu, *Y = W->Y + (nd + 1) * nu * nx;
            const double *y = W->y + (nd + 1) * nu;
            double *du = dwn + nx;
            for (int a = 0; a < nu; a++) {
                double s = y[a];
                for (int b = 0; b < nx; b++) s += Y[a * nx + b] * dwn[b];
                du[a] = -s;
            }
            bwd(L, nu, du);
            /* dpi_k = P_{k+1} dxi_{k+1} + p_{k+1} */
            const double *Pn = W->P + (nd + 1) * nx * nx, *pn = W->p + (nd + 1) * nx;
            double *dp = W->dpi + ((long)j * N + k) * nx;
            for (int a = 0; a < nx; a++) {
                double s = pn[a];
                for (int b = 0; b < nx; b++) s += Pn[a * nx + b] * dwn[b];
                dp[a] = s;
            }
        }
    }
    /* inequality directions */
    for (int j = 0; j < M; j++)
        for (int k = 0; k < nn; k++) {
            long nd = IDX_NODE(d, j, k);
            const double *dwk = W->dw + nd * nw;
            for (int i = 0; i < nc; i++) {
                long r = nd * nc + i;
                if (!W->hasl[r] && !W->hasu[r]) continue;
                const double *cval = W->cval + r * nw;
                const unsigned char *cx = W->cidx + r * nw;
                int nz = W->cnz[r];
                double cv = 0.0;
                for (int q = 0; q < nz; q++) cv += cval[q] * dwk[cx[q]];
                if (W->hasl[r]) {
                    dtl[r] = cv + W->rpl[r];
                    dll[r] = -(rcl[r] + ll[r] * dtl[r]) / tl[r];
                }
                if (W->hasu[r]) {
                    dtu[r] = -cv + W->rpu[r];
                    dlu[r] = -(rcu[r] + lu[r] * dtu[r]) / tu[r];
                }
            }
        }
}

KERNEL double max_step(long n, const unsigned char *mask, const double *v, const double *dv)
{
    double a = 1.0;
    for (long r = 0; r < n; r++) {
        if (!mask[r]) continue;
        if (dv[r] < 0.0) {
            double s = -v[r] / dv[r];
            if (s < a) a = s;
        }
    }
    return a;
}

/*
 * Solve. w (M, nn, nw) is the start on entry (xi_0 and the root input are made consistent)
 * and the primal solution on exit; pi (M, N, nx); tl, tu, ll, lu (M, nn, nc) the slacks and
 * multipliers of the lower and upper sides. settings: tol_p, tol_d, tol_mu, reg, tau_min,
 * max_iter, t_min, mu0, tau_max, acc. info (out): iterations, res_p, res_d, mu.
 */
KERNEL int solve_impl(int M, int N, int nx, int nu, int nc, const double *A, const double *B, const double *c,
                      const double *H, const double *h, const double *C, const double *lo, const double *hi,
                      const double *x0, double *w, double *pi, double *tl, double *tu, double *ll, double *lu,
                      const double *settings, double *info, double *work)
{
    Dims d = {M, N, nx, nu, nc, nx + nu, N + 1};
    Data D = {A, B, c, H, h, C, lo, hi, x0};
    Settings S = {settings[0], settings[1], settings[2], settings[3], settings[4], (int)settings[5],
                  settings[6], settings[7], settings[8], settings[9]};
    Work W;
    work_map(&d, work, &W);
    int nn = d.nn, nw = d.nw;
    long nrow = (long)M * nn * nc;
    for (long r = 0; r < nrow; r++) {
        W.hasl[r] = isfinite(lo[r]) ? 1 : 0;
        W.hasu[r] = isfinite(hi[r]) ? 1 : 0;
        int nz = 0;
        for (int b = 0; b < nw; b++) {
            double v = C[r * nw + b];
            if (v != 0.0) {
                W.cval[r * nw + nz] = v;
                W.cidx[r * nw + nz] = (unsigned char)b;
                nz++;
            }
        }
        W.cnz[r] = (unsigned char)nz;
    }
    /* start: xi_0 = x0, one root input, slacks pushed inside, multipliers 1 */
    for (int j = 0; j < M; j++) {
        double *w0 = w + IDX_NODE(&d, j, 0) * nw;
        memcpy(w0, x0, sizeof(double) * nx);
        if (j > 0) memcpy(w0 + nx, w + nx, sizeof(double) * nu);
    }
    memset(pi, 0, sizeof(double) * (size_t)M * N * nx);
    for (int j = 0; j < M; j++)
        for (int k = 0; k < nn; k++) {
            long nd = IDX_NODE(&d, j, k);
            const double *Ck = C + nd * nc * nw, *wk = w + nd * nw;
            for (int i = 0; i < nc; i++) {
                long r = nd * nc + i;
                double v = 0.0;
                for (int b = 0; b < nw; b++) v += Ck[(long)i * nw + b] * wk[b];
                tl[r] = tu[r] = ll[r] = lu[r] = 0.0;
                if (W.hasl[r]) { tl[r] = fmax(v - lo[r], S.t_min); ll[r] = S.mu0 / tl[r]; }
                if (W.hasu[r]) { tu[r] = fmax(hi[r] - v, S.t_min); lu[r] = S.mu0 / tu[r]; }
            }
        }
    double res_p = 0, res_d = 0, mu = 0;
    double best = INFINITY, best_info[3] = {0, 0, 0};
    long nwt = (long)M * nn * nw, npi = (long)M * N * nx;
    int it, status = TREEQP_MAX_ITER;
    for (it = 0; it <= S.max_iter; it++) {
        mu = residuals(&d, &D, &W, w, pi, tl, tu, ll, lu, &res_p, &res_d);
        if (!(isfinite(mu) && isfinite(res_p) && isfinite(res_d))) {
            status = TREEQP_NUMERICS;
            break;
        }
        if (res_p <= S.tol_p && res_d <= S.tol_d && mu <= S.tol_mu) {
            status = TREEQP_SOLVED;
            break;
        }
        /* Keep the best iterate within acc times the tolerances, the answer if round-off stalls
         * the last digits (barrier weights near 1e20 at the end make the Newton steps inexact). */
        double merit = fmax(res_p / S.tol_p, fmax(res_d / S.tol_d, mu / S.tol_mu));
        if (merit <= S.acc && merit < best) {
            best = merit;
            best_info[0] = res_p; best_info[1] = res_d; best_info[2] = mu;
            memcpy(W.bw, w, sizeof(double) * nwt);
            memcpy(W.bpi, pi, sizeof(double) * npi);
            memcpy(W.bt, tl, sizeof(double) * nrow); memcpy(W.bt + nrow, tu, sizeof(double) * nrow);
            memcpy(W.bl, ll, sizeof(double) * nrow); memcpy(W.bl + nrow, lu, sizeof(double) * nrow);
        }
        if (it == S.max_iter) break;
        /* A pivot lost to round-off (barrier weights spanning 1e20 near the end): retry with
         * more regularization; the step is then inexact but the residuals stay exact. */
        double reg = S.reg;
        while (factor(&d, &D, &W, tl, tu, ll, lu, reg)) {
            reg *= 100.0;
            if (reg > 1e-2) break;
        }
        if (reg > 1e-2) {
            status = TREEQP_NUMERICS;
            break;
        }
        /* predictor */
        for (long r = 0; r < nrow; r++) {
            W.rcl[r] = tl[r] * ll[r];
            W.rcu[r] = tu[r] * lu[r];
        }
        solve_dir(&d, &D, &W, tl, tu, ll, lu, W.rcl, W.rcu, W.dtl_a, W.dtu_a, W.dll_a, W.dlu_a);
        double a_aff = max_step(nrow, W.hasl, tl, W.dtl_a);
        a_aff = fmin(a_aff, max_step(nrow, W.hasu, tu, W.dtu_a));
        a_aff = fmin(a_aff, max_step(nrow, W.hasl, ll, W.dll_a));
        a_aff = fmin(a_aff, max_step(nrow, W.hasu, lu, W.dlu_a));
        double comp = 0.0;
        long m = 0;
        for (long r = 0; r < nrow; r++) {
            if (W.hasl[r]) { comp += (tl[r] + a_aff * W.dtl_a[r]) * (ll[r] + a_aff * W.dll_a[r]); m++; }
            if (W.hasu[r]) { comp += (tu[r] + a_aff * W.dtu_a[r]) * (lu[r] + a_aff * W.dlu_a[r]); m++; }
        }
        double mu_aff = m > 0 ? comp / (double)m : 0.0;
        double sig = mu > 0 ? mu_aff / mu : 0.0;
        sig = sig * sig * sig;
        if (sig > 1.0) sig = 1.0;
        /* corrector (same factorization) */
        for (long r = 0; r < nrow; r++) {
            W.rcl[r] = tl[r] * ll[r] + W.dtl_a[r] * W.dll_a[r] - sig * mu;
            W.rcu[r] = tu[r] * lu[r] + W.dtu_a[r] * W.dlu_a[r] - sig * mu;
        }
        solve_dir(&d, &D, &W, tl, tu, ll, lu, W.rcl, W.rcu, W.dtl, W.dtu, W.dll, W.dlu);
        double a = max_step(nrow, W.hasl, tl, W.dtl);
        a = fmin(a, max_step(nrow, W.hasu, tu, W.dtu));
        a = fmin(a, max_step(nrow, W.hasl, ll, W.dll));
        a = fmin(a, max_step(nrow, W.hasu, lu, W.dlu));
        /* fraction to the boundary: from tau_min far from the solution towards tau_max, never 1
         * (a full step to the boundary leaves slacks or multipliers at zero) */
        double tau = 1.0 - mu;
        if (tau < S.tau_min) tau = S.tau_min;
        if (tau > S.tau_max) tau = S.tau_max;
        a = fmin(1.0, tau * a);
        for (long q = 0; q < nwt; q++) w[q] += a * W.dw[q];
        for (long q = 0; q < npi; q++) pi[q] += a * W.dpi[q];
        for (long r = 0; r < nrow; r++) {
            if (W.hasl[r]) { tl[r] += a * W.dtl[r]; ll[r] += a * W.dll[r]; }
            if (W.hasu[r]) { tu[r] += a * W.dtu[r]; lu[r] += a * W.dlu[r]; }
        }
    }
    if (status != TREEQP_SOLVED && best < INFINITY) {
        memcpy(w, W.bw, sizeof(double) * nwt);
        memcpy(pi, W.bpi, sizeof(double) * npi);
        memcpy(tl, W.bt, sizeof(double) * nrow); memcpy(tu, W.bt + nrow, sizeof(double) * nrow);
        memcpy(ll, W.bl, sizeof(double) * nrow); memcpy(lu, W.bl + nrow, sizeof(double) * nrow);
        res_p = best_info[0]; res_d = best_info[1]; mu = best_info[2];
        status = TREEQP_ACCEPTABLE;
    }
    info[0] = it; info[1] = res_p; info[2] = res_d; info[3] = mu;
    return status;
}

/* One solver body for the contingency QP's sizes (cmpc.treeqp: nx 5, nu 4, nc 13), one for any. */
static __attribute__((noinline)) int solve_5_4_13(int M, int N, const double *A, const double *B, const double *c,
                                                   const double *H, const double *h, const double *C,
                                                   const double *lo, const double *hi, const double *x0, double *w,
                                                   double *pi, double *tl, double *tu, double *ll, double *lu,
                                                   const double *settings, double *info, double *work)
{
    return solve_impl(M, N, 5, 4, 13, A, B, c, H, h, C, lo, hi, x0, w, pi, tl, tu, ll, lu, settings, info, work);
}

static __attribute__((noinline)) int solve_any(int M, int N, int nx, int nu, int nc, const double *A,
                                                const double *B, const double *c, const double *H, const double *h,
                                                const double *C, const double *lo, const double *hi,
                                                const double *x0, double *w, double *pi, double *tl, double *tu,
                                                double *ll, double *lu, const double *settings, double *info,
                                                double *work)
{
    return solve_impl(M, N, nx, nu, nc, A, B, c, H, h, C, lo, hi, x0, w, pi, tl, tu, ll, lu, settings, info, work);
}

int treeqp_solve(int M, int N, int nx, int nu, int nc, const double *A, const double *B, const double *c,
                 const double *H, const double *h, const double *C, const double *lo, const double *hi,
                 const double *x0, double *w, double *pi, double *tl, double *tu, double *ll, double *lu,
                 const double *settings, double *info, double *work)
{
    if (M < 1 || N < 1 || nx < 1 || nu < 1 || nc < 0 || nx + nu > 255) return TREEQP_BAD_DIMS;
    if (nx == 5 && nu == 4 && nc == 13)
        return solve_5_4_13(M, N, A, B, c, H, h, C, lo, hi, x0, w, pi, tl, tu, ll, lu, settings, info, work);
    return solve_any(M, N, nx, nu, nc, A, B, c, H, h, C, lo, hi, x0, w, pi, tl, tu, ll, lu, settings, info, work);
}

/* An importable module so that the build places and names the shared library like any
 * extension; the functions above are reached through ctypes. */
static struct PyModuleDef treeqp_module = {PyModuleDef_HEAD_INIT, "_treeqp", NULL, -1, NULL};

PyMODINIT_FUNC PyInit__treeqp(void) { return PyModule_Create(&treeqp_module); }
