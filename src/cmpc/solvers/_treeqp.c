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
 *
 * Each row keeps a slack and a multiplier per finite side; an absent side has slack,
 * multiplier, inverse slack and residual 0, so the row loops need no branches.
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
    TREEQP_BAD_DATA = 5,   /* NaN or inf where a number must be finite, NaN in a bound */
};

/* 1 if the n numbers are all finite. */
static int all_finite(const double *a, long n)
{
    double acc = 0.0;
    for (long i = 0; i < n; i++) acc += a[i] * 0.0; /* 0 unless a[i] is NaN or inf */
    return acc == 0.0;
}

/* Every kernel is inlined into one solver body per set of dimensions, so that for the
 * contingency QP's fixed sizes the compiler sees constant loop bounds and unrolls. */
#define KERNEL static inline __attribute__((always_inline))
/* max/min of numbers known not to be NaN (libm's fmax is a call) */
#define MAXF(a, b) ((a) > (b) ? (a) : (b))
#define MINF(a, b) ((a) < (b) ? (a) : (b))

typedef struct {
    int M, N, nx, nu, nc, nw, nn; /* nn = N + 1 nodes per branch */
} Dims;

/* Workspace: slices of one caller-owned double buffer. */
typedef struct {
    double *Hh;   /* (M, nn, nw, nw) Hessian with the barrier terms */
    double *g;    /* (M, nn, nw) right-hand side of the Newton step */
    double *rd;   /* (M, nn, nw) stationarity residual */
    double *req;  /* (M, N, nx) dynamics residual */
    double *rpl, *rpu, *rcl, *rcu; /* (M, nn, nc) primal and complementarity residuals */
    double *itl, *itu; /* (M, nn, nc) inverse slacks (0 on an absent side) */
    double *lof, *hif; /* (M, nn, nc) finite bounds (0 on an absent side) */
    double *ml, *mh;   /* (M, nn, nc) 1 where the side exists, else 0 */
    double *P;    /* (M, nn, nx, nx) cost-to-go Hessians */
    double *p;    /* (M, nn, nx) */
    double *L;    /* (M, nn, nu, nu) Cholesky factors */
    double *Y;    /* (M, nn, nu, nx) L^-1 S_bar */
    double *y;    /* (M, nn, nu) */
    double *dw, *dpi, *dtl, *dtu, *dll, *dlu;
    double *dtl_a, *dtu_a, *dll_a, *dlu_a; /* predictor directions */
    double *Lroot; /* (nu, nu) */
    double *rroot; /* (nu) */
    double *tmp;   /* scratch: nx*nx + nx*nu + nx + nu */
    double *cval;  /* (M, nn, nc, nw) nonzeros of each row of C, packed at the row's start */
    double *bw, *bpi, *bt, *bl; /* best acceptable iterate: w, pi, (tl, tu), (ll, lu) */
    double *wt, *pit, *tt, *lt, *sdw, *sdpi; /* refinement: trial point, saved direction */
    unsigned char *act;  /* (M, nn, nc) row has at least one finite side */
    unsigned char *cnz;  /* (M, nn, nc) nonzeros of the row */
    unsigned char *cidx; /* (M, nn, nc, nw) their columns */
    unsigned char *bnz;  /* (M, N) nonzero columns of B */
    unsigned char *bidx; /* (M, N, nu) their indices */
} Work;

/* The workspace layout, written once: slices of the double buffer buf, then the byte arrays in
 * the doubles that follow. With buf NULL it only counts; returns the doubles the layout needs. */
KERNEL long work_map(const Dims *d, double *buf, Work *w)
{
    long M = d->M, N = d->N, nn = d->nn, nx = d->nx, nu = d->nu, nc = d->nc, nw = d->nw;
    long rows = M * nn * nc;
    long off = 0;
#define TAKE(ptr, count) do { if (buf) (ptr) = buf + off; off += (count); } while (0)
    TAKE(w->Hh, M * nn * nw * nw);
    TAKE(w->g, M * nn * nw);
    TAKE(w->rd, M * nn * nw);
    TAKE(w->req, M * N * nx);
    TAKE(w->rpl, rows);
    TAKE(w->rpu, rows);
    TAKE(w->rcl, rows);
    TAKE(w->rcu, rows);
    TAKE(w->itl, rows);
    TAKE(w->itu, rows);
    TAKE(w->lof, rows);
    TAKE(w->hif, rows);
    TAKE(w->ml, rows);
    TAKE(w->mh, rows);
    TAKE(w->P, M * nn * nx * nx);
    TAKE(w->p, M * nn * nx);
    TAKE(w->L, M * nn * nu * nu);
    TAKE(w->Y, M * nn * nu * nx);
    TAKE(w->y, M * nn * nu);
    TAKE(w->dw, M * nn * nw);
    TAKE(w->dpi, M * N * nx);
    TAKE(w->dtl, rows); /* the eight direction arrays are contiguous (zeroed together) */
    TAKE(w->dtu, rows);
    TAKE(w->dll, rows);
    TAKE(w->dlu, rows);
    TAKE(w->dtl_a, rows);
    TAKE(w->dtu_a, rows);
    TAKE(w->dll_a, rows);
    TAKE(w->dlu_a, rows);
    TAKE(w->Lroot, nu * nu);
    TAKE(w->rroot, nu);
    TAKE(w->tmp, nx * nx + nx * nu + nx + nu);
    TAKE(w->cval, rows * nw);
    TAKE(w->bw, M * nn * nw);
    TAKE(w->bpi, M * N * nx);
    TAKE(w->bt, 2 * rows);
    TAKE(w->bl, 2 * rows);
    TAKE(w->wt, M * nn * nw);
    TAKE(w->pit, M * N * nx);
    TAKE(w->tt, 2 * rows);
    TAKE(w->lt, 2 * rows);
    TAKE(w->sdw, M * nn * nw);
    TAKE(w->sdpi, M * N * nx);
#undef TAKE
    long bytes = rows + rows + rows * nw + M * N + M * N * nu; /* act cnz cidx bnz bidx */
    if (buf) {
        unsigned char *b = (unsigned char *)(buf + off);
        w->act = b;
        b += rows;
        w->cnz = b;
        b += rows;
        w->cidx = b;
        b += rows * nw;
        w->bnz = b;
        b += M * N;
        w->bidx = b;
    }
    return off + (bytes + 7) / 8 + 1;
}

long treeqp_work_size(int M, int N, int nx, int nu, int nc)
{
    Dims d = {M, N, nx, nu, nc, nx + nu, N + 1};
    if (M < 1 || N < 1 || nx < 1 || nu < 1 || nc < 0) return -1;
    return work_map(&d, NULL, NULL);
}

/* ------------------------------------------------------------------ small dense kernels */

/* In-place lower Cholesky of the n x n matrix a (row-major), the diagonal holding the inverse
 * pivots 1/L_jj. A pivot lost to round-off (not above 1e-14 of the diagonal entry it came from:
 * barrier weights near 1e20 at the end of a solve) gets inverse 0, which holds that direction
 * still in this step instead of dividing by noise. 1 if the matrix is not finite. */
KERNEL int chol(double *a, int n)
{
    for (int j = 0; j < n; j++) {
        double ajj = a[j * n + j];
        double s = ajj;
        for (int k = 0; k < j; k++) s -= a[j * n + k] * a[j * n + k];
        if (!isfinite(s)) return 1;
        double inv = (s > 1e-14 * fabs(ajj) && s > 0.0) ? 1.0 / sqrt(s) : 0.0;
        a[j * n + j] = inv;
        for (int i = j + 1; i < n; i++) {
            double t = a[i * n + j];
            for (int k = 0; k < j; k++) t -= a[i * n + k] * a[j * n + k];
            a[i * n + j] = t * inv;
        }
        for (int i = 0; i < j; i++) a[i * n + j] = 0.0;
    }
    return 0;
}

/* x <- L^-1 x for the n-vector x (L from chol: inverse pivots on the diagonal). */
KERNEL void fwd(const double *l, int n, double *x)
{
    for (int i = 0; i < n; i++) {
        double t = x[i];
        for (int k = 0; k < i; k++) t -= l[i * n + k] * x[k];
        x[i] = t * l[i * n + i];
    }
}

/* x <- L^-T x. */
KERNEL void bwd(const double *l, int n, double *x)
{
    for (int i = n - 1; i >= 0; i--) {
        double t = x[i];
        for (int k = i + 1; k < n; k++) t -= l[k * n + i] * x[k];
        x[i] = t * l[i * n + i];
    }
}

/* X <- L^-1 X for the n x m matrix X. */
KERNEL void fwd_mat(const double *l, int n, double *x, int m)
{
    for (int i = 0; i < n; i++) {
        double inv = l[i * n + i];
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
    double refine_mu; /* refine the direction once mu is below this */
} Settings;

#define IDX_NODE(d, j, k) ((long)(j) * (d)->nn + (k))
#define STALL 5 /* iterations without progress before giving up */

/* Residuals at the iterate (w, pi, t, lambda); returns the complementarity sum. */
KERNEL double residuals(const Dims *d, const Data *D, const Work *W, const double *w, const double *pi,
                        const double *tl, const double *tu, const double *ll, const double *lu,
                        double *res_p, double *res_d)
{
    int M = d->M, N = d->N, nn = d->nn, nx = d->nx, nu = d->nu, nc = d->nc, nw = d->nw;
    double rp = 0.0, rdn = 0.0, comp = 0.0;
    double guard = 0.0; /* sum of all residuals: NaN or inf shows here (MAXF ignores NaN) */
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
            if (k < N) { /* + [A' pi_k; B' pi_k] and the dynamics residual */
                long st = (long)j * N + k;
                const double *Ak = D->A + st * nx * nx, *Bk = D->B + st * nx * nu;
                const double *pk = pi + st * nx, *ck = D->c + st * nx, *wn = w + (nd + 1) * nw;
                const unsigned char *bi = W->bidx + st * nu;
                int nb = W->bnz[st];
                double *rq = W->req + st * nx;
                for (int a = 0; a < nx; a++) {
                    double s = 0.0;
                    for (int b = 0; b < nx; b++) s += Ak[b * nx + a] * pk[b];
                    rd[a] += s;
                }
                for (int q = 0; q < nb; q++) {
                    int a = bi[q];
                    double s = 0.0;
                    for (int b = 0; b < nx; b++) s += Bk[b * nu + a] * pk[b];
                    rd[nx + a] += s;
                }
                for (int a = 0; a < nx; a++) {
                    double s = ck[a] - wn[a];
                    for (int b = 0; b < nx; b++) s += Ak[a * nx + b] * wk[b];
                    for (int q = 0; q < nb; q++) s += Bk[a * nu + bi[q]] * wk[nx + bi[q]];
                    rq[a] = s;
                    rp = MAXF(rp, fabs(s));
                    guard += s;
                }
            }
            if (k > 0) { /* - pi_{k-1} */
                const double *pm = pi + ((long)j * N + k - 1) * nx;
                for (int a = 0; a < nx; a++) rd[a] -= pm[a];
            }
            for (int i = 0; i < nc; i++) {
                long r = nd * nc + i;
                if (!W->act[r]) continue;
                const double *cv = W->cval + r * nw;
                const unsigned char *cx = W->cidx + r * nw;
                int nz = W->cnz[r];
                double v = 0.0;
                for (int q = 0; q < nz; q++) v += cv[q] * wk[cx[q]];
                double a = W->ml[r] * (v - W->lof[r] - tl[r]);
                double b = W->mh[r] * (W->hif[r] - v - tu[r]);
                W->rpl[r] = a;
                W->rpu[r] = b;
                rp = MAXF(rp, MAXF(fabs(a), fabs(b)));
                guard += a + b;
                comp += tl[r] * ll[r] + tu[r] * lu[r];
                double lam = ll[r] - lu[r];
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
            for (int a = a0; a < nw; a++) {
                rdn = MAXF(rdn, fabs(rd[a]));
                guard += rd[a];
            }
        }
    }
    *res_p = isfinite(guard) ? rp : NAN;
    *res_d = rdn;
    return comp;
}

/* Inverse slacks, barrier Hessians and the Riccati factorization (matrix part). 0 on success. */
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
                if (!W->act[r]) continue;
                double il = W->ml[r] / (tl[r] + (1.0 - W->ml[r])); /* 0 on an absent side */
                double iu = W->mh[r] / (tu[r] + (1.0 - W->mh[r]));
                W->itl[r] = il;
                W->itu[r] = iu;
                double s = ll[r] * il + lu[r] * iu;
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
            long nd = IDX_NODE(d, j, k), st = (long)j * N + k;
            const double *Ak = D->A + st * nx * nx, *Bk = D->B + st * nx * nu;
            const unsigned char *bi = W->bidx + st * nu;
            int nb = W->bnz[st];
            const double *Pn = W->P + (nd + 1) * nx * nx;
            double *Hh = W->Hh + nd * nw * nw;
            double *L = W->L + nd * nu * nu, *Y = W->Y + nd * nu * nx, *P = W->P + nd * nx * nx;
            /* PB = Pn B (nonzero columns of B only) */
            for (int a = 0; a < nx; a++)
                for (int q = 0; q < nb; q++) {
                    double s = 0.0;
                    for (int i = 0; i < nx; i++) s += Pn[a * nx + i] * Bk[i * nu + bi[q]];
                    PB[a * nu + q] = s;
                }
            /* R_bar = R + B' Pn B */
            for (int a = 0; a < nu; a++)
                for (int b = 0; b < nu; b++) L[a * nu + b] = Hh[(nx + a) * nw + nx + b];
            for (int qa = 0; qa < nb; qa++)
                for (int qb = 0; qb < nb; qb++) {
                    double s = 0.0;
                    for (int i = 0; i < nx; i++) s += Bk[i * nu + bi[qa]] * PB[i * nu + qb];
                    L[bi[qa] * nu + bi[qb]] += s;
                }
            if (k == 0) continue; /* the root is factored once, below */
            for (int a = 0; a < nx; a++)
                for (int b = 0; b < nx; b++) {
                    double s = 0.0;
                    for (int i = 0; i < nx; i++) s += Pn[a * nx + i] * Ak[i * nx + b];
                    PA[a * nx + b] = s;
                }
            if (chol(L, nu)) return 1;
            /* S_bar = S + B' Pn A */
            for (int a = 0; a < nu; a++)
                for (int b = 0; b < nx; b++) Y[a * nx + b] = Hh[(nx + a) * nw + b];
            for (int q = 0; q < nb; q++)
                for (int b = 0; b < nx; b++) {
                    double s = 0.0;
                    for (int i = 0; i < nx; i++) s += Bk[i * nu + bi[q]] * PA[i * nx + b];
                    Y[bi[q] * nx + b] += s;
                }
            fwd_mat(L, nu, Y, nx);
            /* P = Q + A' Pn A - Y'Y, symmetric */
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

/* Newton direction for the complementarity residuals rc; returns the largest step in (0, 1]
 * that keeps slacks and multipliers non-negative. */
KERNEL double solve_dir(const Dims *d, const Data *D, Work *W, const double *tl, const double *tu,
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
                if (!W->act[r]) continue;
                double s = (rcl[r] + ll[r] * W->rpl[r]) * W->itl[r] - (rcu[r] + lu[r] * W->rpu[r]) * W->itu[r];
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
            long nd = IDX_NODE(d, j, k), st = (long)j * N + k;
            const double *Ak = D->A + st * nx * nx, *Bk = D->B + st * nx * nu;
            const unsigned char *bi = W->bidx + st * nu;
            int nb = W->bnz[st];
            const double *Pn = W->P + (nd + 1) * nx * nx, *pn = W->p + (nd + 1) * nx;
            const double *rq = W->req + st * nx;
            const double *g = W->g + nd * nw;
            for (int a = 0; a < nx; a++) {
                double s = pn[a];
                for (int b = 0; b < nx; b++) s += Pn[a * nx + b] * rq[b];
                pv[a] = s;
            }
            for (int a = 0; a < nu; a++) rb[a] = g[nx + a];
            for (int q = 0; q < nb; q++) {
                double s = 0.0;
                for (int i = 0; i < nx; i++) s += Bk[i * nu + bi[q]] * pv[i];
                rb[bi[q]] += s;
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
    /* forward sweep, then the row directions of each node */
    double alpha = 1.0;
    for (int j = 0; j < M; j++) {
        double *dw0 = W->dw + IDX_NODE(d, j, 0) * nw;
        for (int a = 0; a < nx; a++) dw0[a] = 0.0;
        for (int a = 0; a < nu; a++) dw0[nx + a] = du0[a];
        for (int k = 0; k < nn; k++) {
            long nd = IDX_NODE(d, j, k);
            const double *dwk = W->dw + nd * nw;
            if (k < N) {
                long st = (long)j * N + k;
                const double *Ak = D->A + st * nx * nx, *Bk = D->B + st * nx * nu;
                const unsigned char *bi = W->bidx + st * nu;
                int nb = W->bnz[st];
                const double *rq = W->req + st * nx;
                double *dwn = W->dw + (nd + 1) * nw;
                for (int a = 0; a < nx; a++) {
                    double s = rq[a];
                    for (int b = 0; b < nx; b++) s += Ak[a * nx + b] * dwk[b];
                    for (int q = 0; q < nb; q++) s += Bk[a * nu + bi[q]] * dwk[nx + bi[q]];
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
                double *dp = W->dpi + st * nx;
                for (int a = 0; a < nx; a++) {
                    double s = pn[a];
                    for (int b = 0; b < nx; b++) s += Pn[a * nx + b] * dwn[b];
                    dp[a] = s;
                }
            }
            for (int i = 0; i < nc; i++) {
                long r = nd * nc + i;
                if (!W->act[r]) continue;
                const double *cval = W->cval + r * nw;
                const unsigned char *cx = W->cidx + r * nw;
                int nz = W->cnz[r];
                double cv = 0.0;
                for (int q = 0; q < nz; q++) cv += cval[q] * dwk[cx[q]];
                double a = W->ml[r] * (cv + W->rpl[r]);
                double b = W->mh[r] * (W->rpu[r] - cv);
                double la = -(rcl[r] + ll[r] * a) * W->itl[r];
                double lb = -(rcu[r] + lu[r] * b) * W->itu[r];
                dtl[r] = a;
                dtu[r] = b;
                dll[r] = la;
                dlu[r] = lb;
                if (a < 0.0) alpha = MINF(alpha, -tl[r] / a);
                if (b < 0.0) alpha = MINF(alpha, -tu[r] / b);
                if (la < 0.0) alpha = MINF(alpha, -ll[r] / la);
                if (lb < 0.0) alpha = MINF(alpha, -lu[r] / lb);
            }
        }
    }
    return alpha;
}

/*
 * Solve. w (M, nn, nw) is the start on entry (xi_0 and the root input are made consistent)
 * and the primal solution on exit; pi (M, N, nx); tl, tu, ll, lu (M, nn, nc) the slacks and
 * multipliers of the lower and upper sides. settings: tol_p, tol_d, tol_mu, reg, tau_min,
 * max_iter, t_min, mu0, tau_max, acc, refine_mu. info (out): iterations, res_p, res_d, mu.
 */
KERNEL int solve_impl(int M, int N, int nx, int nu, int nc, const double *A, const double *B, const double *c,
                      const double *H, const double *h, const double *C, const double *lo, const double *hi,
                      const double *x0, double *w, double *pi, double *tl, double *tu, double *ll, double *lu,
                      const double *settings, double *info, double *work)
{
    Dims d = {M, N, nx, nu, nc, nx + nu, N + 1};
    Data D = {A, B, c, H, h, C, lo, hi, x0};
    Settings S = {settings[0], settings[1], settings[2], settings[3], settings[4], (int)settings[5],
                  settings[6], settings[7], settings[8], settings[9], settings[10]};
    Work W;
    work_map(&d, work, &W);
    int nn = d.nn, nw = d.nw;
    long nrow = (long)M * nn * nc, nwt = (long)M * nn * nw, npi = (long)M * N * nx;
    long m = 0; /* number of finite row sides */
    for (long r = 0; r < nrow; r++) {
        int fl = isfinite(lo[r]) ? 1 : 0, fh = isfinite(hi[r]) ? 1 : 0;
        W.ml[r] = fl;
        W.mh[r] = fh;
        W.lof[r] = fl ? lo[r] : 0.0;
        W.hif[r] = fh ? hi[r] : 0.0;
        W.act[r] = (unsigned char)(fl | fh);
        W.rpl[r] = W.rpu[r] = W.itl[r] = W.itu[r] = 0.0;
        m += fl + fh;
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
    for (long st = 0; st < (long)M * N; st++) {
        int nb = 0;
        for (int a = 0; a < nu; a++) {
            int nonzero = 0;
            for (int i = 0; i < nx; i++) nonzero |= B[(st * nx + i) * nu + a] != 0.0;
            if (nonzero) W.bidx[st * nu + nb++] = (unsigned char)a;
        }
        W.bnz[st] = (unsigned char)nb;
    }
    /* start: xi_0 = x0, one root input, every slack at least t_min, multipliers mu0 / slack */
    for (int j = 0; j < M; j++) {
        double *w0 = w + IDX_NODE(&d, j, 0) * nw;
        memcpy(w0, x0, sizeof(double) * nx);
        if (j > 0) memcpy(w0 + nx, w + nx, sizeof(double) * nu);
    }
    memset(pi, 0, sizeof(double) * (size_t)npi);
    for (long r = 0; r < nrow; r++) {
        const double *cr = C + r * nw, *wk = w + (r / nc) * nw;
        double v = 0.0;
        for (int b = 0; b < nw; b++) v += cr[b] * wk[b];
        tl[r] = tu[r] = ll[r] = lu[r] = 0.0;
        if (W.ml[r] > 0) { tl[r] = MAXF(v - lo[r], S.t_min); ll[r] = S.mu0 / tl[r]; }
        if (W.mh[r] > 0) { tu[r] = MAXF(hi[r] - v, S.t_min); lu[r] = S.mu0 / tu[r]; }
    }
    for (long r = 0; r < 8 * nrow; r++) W.dtl[r] = 0.0; /* all eight direction arrays */
    double res_p = 0, res_d = 0, mu = 0;
    double best = INFINITY, best_info[3] = {0, 0, 0};
    int it_best = 0, small_steps = 0, it_rd = 0;
    double best_rd = INFINITY;
    int it, status = TREEQP_MAX_ITER;
    for (it = 0; it <= S.max_iter; it++) {
        double comp = residuals(&d, &D, &W, w, pi, tl, tu, ll, lu, &res_p, &res_d);
        mu = m > 0 ? comp / (double)m : 0.0;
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
        double merit = MAXF(res_p / S.tol_p, MAXF(res_d / S.tol_d, mu / S.tol_mu));
        if (merit <= S.acc && merit < best) {
            best = merit;
            it_best = it;
            best_info[0] = res_p; best_info[1] = res_d; best_info[2] = mu;
            memcpy(W.bw, w, sizeof(double) * nwt);
            memcpy(W.bpi, pi, sizeof(double) * npi);
            memcpy(W.bt, tl, sizeof(double) * nrow); memcpy(W.bt + nrow, tu, sizeof(double) * nrow);
            memcpy(W.bl, ll, sizeof(double) * nrow); memcpy(W.bl + nrow, lu, sizeof(double) * nrow);
        }
        if (it == S.max_iter) break;
        /* Stalled: an acceptable iterate has not improved for STALL iterations (round-off rules
         * the last digits), the steps have all but stopped, or complementarity has converged and
         * stationarity no longer improves. */
        if (best < INFINITY && it - it_best >= STALL) break;
        if (res_d < best_rd) {
            best_rd = res_d;
            it_rd = it;
        }
        if (small_steps >= STALL || (mu < S.tol_mu && it - it_rd >= STALL)) {
            status = TREEQP_NUMERICS;
            break;
        }
        if (factor(&d, &D, &W, tl, tu, ll, lu, S.reg)) { /* only non-finite numbers fail it */
            status = TREEQP_NUMERICS;
            break;
        }
        /* predictor */
        for (long r = 0; r < nrow; r++) {
            W.rcl[r] = tl[r] * ll[r];
            W.rcu[r] = tu[r] * lu[r];
        }
        double a_aff = solve_dir(&d, &D, &W, tl, tu, ll, lu, W.rcl, W.rcu, W.dtl_a, W.dtu_a, W.dll_a, W.dlu_a);
        double comp_aff = 0.0;
        for (long r = 0; r < nrow; r++)
            comp_aff += (tl[r] + a_aff * W.dtl_a[r]) * (ll[r] + a_aff * W.dll_a[r])
                        + (tu[r] + a_aff * W.dtu_a[r]) * (lu[r] + a_aff * W.dlu_a[r]);
        double sig = comp > 0 ? comp_aff / comp : 0.0;
        sig = MINF(1.0, sig * sig * sig);
        /* corrector (same factorization) */
        double target = sig * mu;
        for (long r = 0; r < nrow; r++) {
            W.rcl[r] = tl[r] * ll[r] + W.dtl_a[r] * W.dll_a[r] - target;
            W.rcu[r] = tu[r] * lu[r] + W.dtu_a[r] * W.dlu_a[r] - target;
        }
        double a = solve_dir(&d, &D, &W, tl, tu, ll, lu, W.rcl, W.rcu, W.dtl, W.dtu, W.dll, W.dlu);
        if (mu < S.refine_mu) {
            /* One step of iterative refinement. Near the end the barrier weights span ~1e20 and
             * the direction loses digits; the residuals are linear, so their value at the full
             * step (w + dw, ...) is the direction's own error, and the same factorization
             * solves for its correction. */
            for (long q = 0; q < nwt; q++) { W.wt[q] = w[q] + W.dw[q]; W.sdw[q] = W.dw[q]; }
            for (long q = 0; q < npi; q++) { W.pit[q] = pi[q] + W.dpi[q]; W.sdpi[q] = W.dpi[q]; }
            double *tt = W.tt, *lt = W.lt; /* trial slacks and multipliers: (lower, upper) */
            for (long r = 0; r < nrow; r++) {
                tt[r] = tl[r] + W.dtl[r]; tt[nrow + r] = tu[r] + W.dtu[r];
                lt[r] = ll[r] + W.dll[r]; lt[nrow + r] = lu[r] + W.dlu[r];
                W.rcl[r] = W.rcu[r] = 0.0;
            }
            double e_p, e_d;
            residuals(&d, &D, &W, W.wt, W.pit, tt, tt + nrow, lt, lt + nrow, &e_p, &e_d);
            if (isfinite(e_p) && isfinite(e_d)) {
                solve_dir(&d, &D, &W, tl, tu, ll, lu, W.rcl, W.rcu, W.dtl_a, W.dtu_a, W.dll_a, W.dlu_a);
                for (long q = 0; q < nwt; q++) W.dw[q] += W.sdw[q];
                for (long q = 0; q < npi; q++) W.dpi[q] += W.sdpi[q];
                a = 1.0;
                for (long r = 0; r < nrow; r++) {
                    W.dtl[r] += W.dtl_a[r]; W.dtu[r] += W.dtu_a[r];
                    W.dll[r] += W.dll_a[r]; W.dlu[r] += W.dlu_a[r];
                    if (W.dtl[r] < 0.0) a = MINF(a, -tl[r] / W.dtl[r]);
                    if (W.dtu[r] < 0.0) a = MINF(a, -tu[r] / W.dtu[r]);
                    if (W.dll[r] < 0.0) a = MINF(a, -ll[r] / W.dll[r]);
                    if (W.dlu[r] < 0.0) a = MINF(a, -lu[r] / W.dlu[r]);
                }
            } else {
                for (long q = 0; q < nwt; q++) W.dw[q] = W.sdw[q];
                for (long q = 0; q < npi; q++) W.dpi[q] = W.sdpi[q];
            }
        }
        /* fraction to the boundary: from tau_min far from the solution towards tau_max, never 1
         * (a full step to the boundary leaves slacks or multipliers at zero) */
        double tau = MINF(S.tau_max, MAXF(S.tau_min, 1.0 - mu));
        a = MINF(1.0, tau * a);
        small_steps = a < 1e-8 ? small_steps + 1 : 0;
        for (long q = 0; q < nwt; q++) w[q] += a * W.dw[q];
        for (long q = 0; q < npi; q++) pi[q] += a * W.dpi[q];
        for (long r = 0; r < nrow; r++) {
            tl[r] += a * W.dtl[r];
            ll[r] += a * W.dll[r];
            tu[r] += a * W.dtu[r];
            lu[r] += a * W.dlu[r];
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
    long nw = nx + nu, nn = N + 1;
    if (!all_finite(A, (long)M * N * nx * nx) || !all_finite(B, (long)M * N * nx * nu)
        || !all_finite(c, (long)M * N * nx) || !all_finite(H, (long)M * nn * nw * nw)
        || !all_finite(h, (long)M * nn * nw) || !all_finite(C, (long)M * nn * nc * nw) || !all_finite(x0, nx))
        return TREEQP_BAD_DATA;
    for (long r = 0; r < (long)M * nn * nc; r++)
        if (isnan(lo[r]) || isnan(hi[r])) return TREEQP_BAD_DATA;
    if (nx == 5 && nu == 4 && nc == 13)
        return solve_5_4_13(M, N, A, B, c, H, h, C, lo, hi, x0, w, pi, tl, tu, ll, lu, settings, info, work);
    return solve_any(M, N, nx, nu, nc, A, B, c, H, h, C, lo, hi, x0, w, pi, tl, tu, ll, lu, settings, info, work);
}

/* An importable module so that the build places and names the shared library like any
 * extension; the functions above are reached through ctypes. */
static struct PyModuleDef treeqp_module = {PyModuleDef_HEAD_INIT, "_treeqp", NULL, -1, NULL, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__treeqp(void) { return PyModule_Create(&treeqp_module); }
