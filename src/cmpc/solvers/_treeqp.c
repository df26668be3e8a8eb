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
 * Branches are solved in pairs, one per lane of a two-wide vector (GCC vector extensions: SSE2
 * on x86-64, NEON on aarch64): every operation of the recursion acts on both branches of a pair
 * at once. An odd last branch is paired with a copy of itself whose weight at the root is 0.
 *
 * Arrays given are row-major and contiguous over (branch, node): A (M,N,nx,nx), B (M,N,nx,nu),
 * c (M,N,nx), H (M,N+1,nw,nw), h (M,N+1,nw), C (M,N+1,nc,nw), lo/hi (M,N+1,nc), nw = nx + nu;
 * the solver copies them into its workspace with the branch pairs interleaved. The module's
 * functions (end of the file) take numpy arrays and check their sizes.
 *
 * Each row keeps a slack and a multiplier per finite side; an absent side has slack,
 * multiplier, inverse slack and residual 0, so the row loops need no branches.
 */
#include <math.h>
#include <stdint.h>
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
    /* 0 unless some a[i] is NaN or inf; four sums, so the adds do not wait on each other */
    double acc[4] = {0.0, 0.0, 0.0, 0.0};
    long i = 0;
    for (; i + 4 <= n; i += 4)
        for (int l = 0; l < 4; l++) acc[l] += a[i + l] * 0.0;
    for (; i < n; i++) acc[0] += a[i] * 0.0;
    return acc[0] + acc[1] + acc[2] + acc[3] == 0.0;
}

/* Every kernel is inlined into one solver body per set of dimensions, so that for the
 * contingency QP's fixed sizes the compiler sees constant loop bounds and unrolls. The body for
 * the longitudinal QP's stage also knows its zeros (Dims: na, nbs, hsp; docs/design.md, "The
 * longitudinal step in C"): it skips them and keeps less memory, with the same sums in the same
 * order, so it gives the generic body's numbers to the bit. */
#define KERNEL static inline __attribute__((always_inline))
/* max/min of numbers known not to be NaN (libm's fmax is a call) */
#define MAXF(a, b) ((a) > (b) ? (a) : (b))
#define MINF(a, b) ((a) < (b) ? (a) : (b))

/* ------------------------------------------------------------------ two-lane vectors */

typedef double v2 __attribute__((vector_size(16)));
typedef int64_t m2 __attribute__((vector_size(16))); /* lane masks: all bits set or clear */

KERNEL v2 splat(double s) { return (v2){s, s}; }
KERNEL v2 vsel(m2 m, v2 a, v2 b) { return (v2)((m & (m2)a) | (~m & (m2)b)); }
#ifdef __SSE2__
#include <emmintrin.h>
KERNEL v2 vmax(v2 a, v2 b) { return (v2)_mm_max_pd((__m128d)a, (__m128d)b); }
KERNEL v2 vmin(v2 a, v2 b) { return (v2)_mm_min_pd((__m128d)a, (__m128d)b); }
#else
KERNEL v2 vmax(v2 a, v2 b) { return vsel((m2)(a > b), a, b); }
KERNEL v2 vmin(v2 a, v2 b) { return vsel((m2)(a < b), a, b); }
#endif
KERNEL v2 vabs(v2 a) { return (v2)((m2)a & (m2){INT64_MAX, INT64_MAX}); }
KERNEL v2 vsqrt(v2 a) { return (v2){sqrt(a[0]), sqrt(a[1])}; }
KERNEL double hmax(v2 a) { return MAXF(a[0], a[1]); }
KERNEL double hmin(v2 a) { return MINF(a[0], a[1]); }
KERNEL double hsum(v2 a) { return a[0] + a[1]; }
KERNEL int vfinite(v2 a) { v2 z = a * 0.0; return z[0] == 0.0 && z[1] == 0.0; }
/* Step bounds: x + t dx >= 0 for t <= 1 / worst, where worst = max(1, -dx / x) over the
 * slacks and multipliers x (ix = 1 / x, 0 on an absent side). */
KERNEL v2 vworst(v2 worst, v2 dx, v2 ix) { return vmax(worst, -dx * ix); }

typedef struct {
    int M, P, N, nx, nu, nc, nw, nn; /* P = ceil(M / 2) branch pairs, nn = N + 1 nodes */
    /* What a solver body may assume of the data (checked before it is called, see stage_shape):
     * na: A reads and writes only the states 0..na-1 (its other rows and columns are zero; na = nx
     * assumes nothing); nbs: B's nonzero columns are exactly 0..nbs-1 in every stage (0: found per
     * stage in load); hsp: H's nonzeros packed per node (residuals, barrier Hessian), one node's
     * barrier Hessian at a time, rows at the stride of the longest and only those present
     * somewhere (solve_impl). */
    int na, nbs, hsp;
} Dims;

/* Workspace: slices of one caller-owned double buffer. Every v2 array is (P, ...) with the two
 * branches of a pair in the lanes. */
typedef struct {
    v2 *A, *B, *c, *H, *h; /* the data, interleaved */
    v2 *w, *pi, *tl, *tu, *ll, *lu; /* the iterate */
    v2 *wl;   /* (P) weight of each lane at the root: 1, or 0 for the copy of an odd branch */
    v2 *Hh;   /* (P, nn, nw, nw) Hessian with the barrier terms */
    v2 *g;    /* (P, nn, nw) right-hand side of the Newton step */
    v2 *rd;   /* (P, nn, nw) stationarity residual */
    v2 *req;  /* (P, N, nx) dynamics residual */
    v2 *rpl, *rpu, *rcl, *rcu; /* (P, nn, nc) primal and complementarity residuals */
    v2 *itl, *itu; /* (P, nn, nc) inverse slacks (0 on an absent side) */
    v2 *ill, *ilu; /* (P, nn, nc) inverse multipliers (0 on an absent side) */
    v2 *lof, *hif; /* (P, nn, nc) finite bounds (0 on an absent side) */
    v2 *ml, *mh;   /* (P, nn, nc) 1 where the side exists, else 0 */
    v2 *Pm;   /* (P, nn, nx, nx) cost-to-go Hessians */
    v2 *p;    /* (P, nn, nx) */
    v2 *L;    /* (P, nn, nu, nu) Cholesky factors */
    v2 *Y;    /* (P, nn, nu, nx) L^-1 S_bar */
    v2 *y;    /* (P, nn, nu) */
    v2 *dw, *dpi, *dtl, *dtu, *dll, *dlu;
    v2 *dtl_a, *dtu_a, *dll_a, *dlu_a; /* predictor directions */
    v2 *Lroot; /* (nu, nu) the root's factor, the same in both lanes */
    v2 *rroot; /* (nu) */
    v2 *rsum;  /* (nu) the root input's stationarity residual (sum over branches) */
    v2 *tmp;   /* scratch: nx*nx + nx*nu + nx + nu */
    v2 *cval;  /* (P, nn, nc, cs) nonzeros of each row of C, packed at the row's start */
    int cs;    /* the rows' stride in cval and cidx: nw, or (hsp) the most nonzeros of a row */
    v2 *bw, *bpi, *bt, *bl; /* best acceptable iterate: w, pi, (tl, tu), (ll, lu) */
    v2 *wt, *pit, *tt, *lt, *sdw, *sdpi; /* refinement: trial point, saved direction */
    unsigned char *act;  /* (P, nn, nc) row has at least one finite side in a lane */
    unsigned char *cnz;  /* (P, nn, nc) nonzeros of the row (in either lane) */
    unsigned char *cidx; /* (P, nn, nc, cs) their columns */
    unsigned char *bnz;  /* (P, N) nonzero columns of B */
    unsigned char *bidx; /* (P, N, nu) their indices */
    v2 *hv;              /* (P, nn, nw * nw) H's nonzeros (in either lane) of each node, row by row (hsp) */
    unsigned short *hn;  /* (P, nn) their number */
    unsigned char *hr, *hc; /* (P, nn, nw * nw) their rows and columns */
} Work;

/* The workspace layout, written once: v2 slices of buf (aligned up to 16 bytes), then the byte
 * arrays. With buf NULL it only counts; returns the doubles the layout needs. */
KERNEL long work_map(const Dims *d, double *buf, Work *w)
{
    long P = d->P, N = d->N, nn = d->nn, nx = d->nx, nu = d->nu, nc = d->nc, nw = d->nw;
    long rows = P * nn * nc;
    long off = 0; /* in v2 */
    v2 *base = buf ? (v2 *)(((uintptr_t)buf + 15) & ~(uintptr_t)15) : NULL;
#define TAKE(ptr, count) do { if (buf) (ptr) = base + off; off += (count); } while (0)
    TAKE(w->A, P * N * nx * nx);
    TAKE(w->B, P * N * nx * nu);
    TAKE(w->c, P * N * nx);
    TAKE(w->H, P * nn * nw * nw);
    TAKE(w->h, P * nn * nw);
    TAKE(w->w, P * nn * nw);
    TAKE(w->pi, P * N * nx);
    TAKE(w->tl, rows);
    TAKE(w->tu, rows);
    TAKE(w->ll, rows);
    TAKE(w->lu, rows);
    TAKE(w->wl, P);
    TAKE(w->Hh, P * nn * nw * nw);
    TAKE(w->g, P * nn * nw);
    TAKE(w->rd, P * nn * nw);
    TAKE(w->req, P * N * nx);
    TAKE(w->rpl, rows);
    TAKE(w->rpu, rows);
    TAKE(w->rcl, rows);
    TAKE(w->rcu, rows);
    TAKE(w->itl, rows);
    TAKE(w->itu, rows);
    TAKE(w->ill, rows);
    TAKE(w->ilu, rows);
    TAKE(w->lof, rows);
    TAKE(w->hif, rows);
    TAKE(w->ml, rows);
    TAKE(w->mh, rows);
    TAKE(w->Pm, P * nn * nx * nx);
    TAKE(w->p, P * nn * nx);
    TAKE(w->L, P * nn * nu * nu);
    TAKE(w->Y, P * nn * nu * nx);
    TAKE(w->y, P * nn * nu);
    TAKE(w->dw, P * nn * nw);
    TAKE(w->dpi, P * N * nx);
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
    TAKE(w->rsum, nu);
    TAKE(w->tmp, nx * nx + nx * nu + nx + nu);
    TAKE(w->cval, rows * nw);
    TAKE(w->bw, P * nn * nw);
    TAKE(w->bpi, P * N * nx);
    TAKE(w->bt, 2 * rows);
    TAKE(w->bl, 2 * rows);
    TAKE(w->wt, P * nn * nw);
    TAKE(w->pit, P * N * nx);
    TAKE(w->tt, 2 * rows);
    TAKE(w->lt, 2 * rows);
    TAKE(w->sdw, P * nn * nw);
    TAKE(w->sdpi, P * N * nx);
    TAKE(w->hv, P * nn * nw * nw);
#undef TAKE
    long hent = P * nn * nw * nw;
    /* act cnz cidx bnz bidx hr hc, then hn (2-byte aligned) */
    long bytes = rows + rows + rows * nw + P * N + P * N * nu + 2 * hent + 1 + 2 * P * nn;
    if (buf) {
        unsigned char *b = (unsigned char *)(base + off);
        w->act = b;
        b += rows;
        w->cnz = b;
        b += rows;
        w->cidx = b;
        b += rows * nw;
        w->bnz = b;
        b += P * N;
        w->bidx = b;
        b += P * N * nu;
        w->hr = b;
        b += hent;
        w->hc = b;
        b += hent;
        w->hn = (unsigned short *)(((uintptr_t)b + 1) & ~(uintptr_t)1);
    }
    return 2 * off + (bytes + 7) / 8 + 2; /* + 2: the alignment of buf */
}

long treeqp_work_size(int M, int N, int nx, int nu, int nc)
{
    Dims d = {M, (M + 1) / 2, N, nx, nu, nc, nx + nu, N + 1, nx, 0, 0};
    if (M < 1 || N < 1 || nx < 1 || nu < 1 || nc < 0) return -1;
    return work_map(&d, NULL, NULL);
}

/* ------------------------------------------------------------------ small dense kernels */

/* In-place lower Cholesky of the n x n matrix a (row-major), the diagonal holding the inverse
 * pivots 1/L_jj. A pivot lost to round-off (not above 1e-14 of the diagonal entry it came from:
 * barrier weights near 1e20 at the end of a solve) gets inverse 0, which holds that direction
 * still in this step instead of dividing by noise. 1 if the matrix is not finite. */
KERNEL int chol(v2 *a, int n)
{
    for (int j = 0; j < n; j++) {
        v2 ajj = a[j * n + j];
        v2 s = ajj;
        for (int k = 0; k < j; k++) s -= a[j * n + k] * a[j * n + k];
        if (!vfinite(s)) return 1;
        m2 ok = (m2)(s > 1e-14 * vabs(ajj)) & (m2)(s > 0.0);
        v2 inv = vsel(ok, 1.0 / vsqrt(vmax(s, splat(0.0))), splat(0.0));
        a[j * n + j] = inv;
        for (int i = j + 1; i < n; i++) {
            v2 t = a[i * n + j];
            for (int k = 0; k < j; k++) t -= a[i * n + k] * a[j * n + k];
            a[i * n + j] = t * inv;
        }
        for (int i = 0; i < j; i++) a[i * n + j] = splat(0.0);
    }
    return 0;
}

/* x <- L^-1 x for the n-vector x (L from chol: inverse pivots on the diagonal). */
KERNEL void fwd(const v2 *l, int n, v2 *x)
{
    for (int i = 0; i < n; i++) {
        v2 t = x[i];
        for (int k = 0; k < i; k++) t -= l[i * n + k] * x[k];
        x[i] = t * l[i * n + i];
    }
}

/* x <- L^-T x. */
KERNEL void bwd(const v2 *l, int n, v2 *x)
{
    for (int i = n - 1; i >= 0; i--) {
        v2 t = x[i];
        for (int k = i + 1; k < n; k++) t -= l[k * n + i] * x[k];
        x[i] = t * l[i * n + i];
    }
}

/* X <- L^-1 X for the n x m matrix X. */
KERNEL void fwd_mat(const v2 *l, int n, v2 *x, int m)
{
    for (int i = 0; i < n; i++) {
        v2 inv = l[i * n + i];
        for (int c = 0; c < m; c++) {
            v2 t = x[i * m + c];
            for (int k = 0; k < i; k++) t -= l[i * n + k] * x[k * m + c];
            x[i * m + c] = t * inv;
        }
    }
}

/* ------------------------------------------------------------------ the solver */

typedef struct {
    double tol_p, tol_d, tol_mu, reg, tau_min;
    int max_iter;
    double t_min, mu0; /* start: slacks at least t_min, multipliers mu0 / slack */
    double tau_max, acc;
    double refine_mu; /* refine the direction once mu is below this */
    double dual_floor; /* > 0: the multipliers start from those given, each at least dual_floor / slack */
} Settings;

#define IDX_NODE(d, p, k) ((long)(p) * (d)->nn + (k))
/* B's nonzero columns at stage st: nbs known ones (0..nbs-1), or those load found */
#define B_COUNT(d, W, st) ((d)->nbs ? (d)->nbs : (int)(W)->bnz[st])
#define B_COL(d, bi, q) ((d)->nbs ? (q) : (int)(bi)[q])
/* where row r's nonzeros start in cval and cidx */
#define C_ROW(d, W, r) ((r) * ((d)->hsp ? (long)(W)->cs : (long)(d)->nw))
#define STALL 5 /* iterations without progress before giving up */

/* Residuals at the iterate (w, pi, t, lambda); returns the complementarity sum. */
KERNEL double residuals(const Dims *d, Work *W, const v2 *w, const v2 *pi, const v2 *tl, const v2 *tu,
                        const v2 *ll, const v2 *lu, double *res_p, double *res_d)
{
    int P = d->P, N = d->N, nn = d->nn, nx = d->nx, nu = d->nu, nc = d->nc, nw = d->nw, na = d->na;
    v2 rp = splat(0.0), rdn = splat(0.0), comp = splat(0.0);
    v2 guard = splat(0.0); /* sum of all residuals: NaN or inf shows here (vmax ignores NaN) */
    for (int a = 0; a < nu; a++) W->rsum[a] = splat(0.0);
    for (int j = 0; j < P; j++) {
        v2 wl = W->wl[j];
        v2 cj = splat(0.0);
        for (int k = 0; k < nn; k++) {
            long nd = IDX_NODE(d, j, k);
            const v2 *Hk = W->H + nd * nw * nw, *hk = W->h + nd * nw, *wk = w + nd * nw;
            v2 *rd = W->rd + nd * nw;
            if (d->hsp) { /* the same sums, in the same order, without their zero products */
                const v2 *hv = W->hv + nd * nw * nw;
                const unsigned char *hr = W->hr + nd * nw * nw, *hc = W->hc + nd * nw * nw;
                int nh = W->hn[nd];
                for (int a = 0; a < nw; a++) rd[a] = hk[a];
                for (int q = 0; q < nh; q++) rd[hr[q]] += hv[q] * wk[hc[q]];
            } else
                for (int a = 0; a < nw; a++) {
                    v2 s = hk[a];
                    for (int b = 0; b < nw; b++) s += Hk[a * nw + b] * wk[b];
                    rd[a] = s;
                }
            if (k < N) { /* + [A' pi_k; B' pi_k] and the dynamics residual */
                long st = (long)j * N + k;
                const v2 *Ak = W->A + st * nx * nx, *Bk = W->B + st * nx * nu;
                const v2 *pk = pi + st * nx, *ck = W->c + st * nx, *wn = w + (nd + 1) * nw;
                const unsigned char *bi = W->bidx + st * nu;
                int nb = B_COUNT(d, W, st);
                v2 *rq = W->req + st * nx;
                for (int a = 0; a < nx; a++) {
                    v2 s = splat(0.0);
                    if (a < na)
                        for (int b = 0; b < na; b++) s += Ak[b * nx + a] * pk[b];
                    rd[a] += s;
                }
                for (int q = 0; q < nb; q++) {
                    int a = B_COL(d, bi, q);
                    v2 s = splat(0.0);
                    for (int b = 0; b < nx; b++) s += Bk[b * nu + a] * pk[b];
                    rd[nx + a] += s;
                }
                for (int a = 0; a < nx; a++) {
                    v2 s = ck[a] - wn[a];
                    if (a < na)
                        for (int b = 0; b < na; b++) s += Ak[a * nx + b] * wk[b];
                    for (int q = 0; q < nb; q++) s += Bk[a * nu + B_COL(d, bi, q)] * wk[nx + B_COL(d, bi, q)];
                    rq[a] = s;
                    rp = vmax(rp, vabs(s));
                    guard += s;
                }
            }
            if (k > 0) { /* - pi_{k-1} */
                const v2 *pm = pi + ((long)j * N + k - 1) * nx;
                for (int a = 0; a < nx; a++) rd[a] -= pm[a];
            }
            for (int i = 0; i < nc; i++) {
                long r = nd * nc + i;
                if (!W->act[r]) continue;
                const v2 *cv = W->cval + C_ROW(d, W, r);
                const unsigned char *cx = W->cidx + C_ROW(d, W, r);
                int nz = W->cnz[r];
                v2 v = splat(0.0);
                if (nz == 1) v += cv[0] * wk[cx[0]]; /* most rows are bounds on one variable */
                else for (int q = 0; q < nz; q++) v += cv[q] * wk[cx[q]];
                v2 a = W->ml[r] * (v - W->lof[r] - tl[r]);
                v2 b = W->mh[r] * (W->hif[r] - v - tu[r]);
                W->rpl[r] = a;
                W->rpu[r] = b;
                rp = vmax(rp, vmax(vabs(a), vabs(b)));
                guard += a + b;
                cj += tl[r] * ll[r] + tu[r] * lu[r];
                v2 lam = ll[r] - lu[r];
                if (nz == 1) rd[cx[0]] -= cv[0] * lam;
                else for (int q = 0; q < nz; q++) rd[cx[q]] -= cv[q] * lam;
            }
            if (k > 0)
                for (int a = 0; a < nw; a++) {
                    rdn = vmax(rdn, vabs(rd[a]));
                    guard += rd[a];
                }
        }
        comp += wl * cj;
        /* The root input is shared: its stationarity is the sum over branches. */
        const v2 *r0 = W->rd + IDX_NODE(d, j, 0) * nw;
        for (int a = 0; a < nu; a++) W->rsum[a] += splat(hsum(wl * r0[nx + a]));
    }
    for (int a = 0; a < nu; a++) {
        rdn = vmax(rdn, vabs(W->rsum[a]));
        guard += W->rsum[a];
    }
    *res_p = isfinite(hsum(guard)) ? hmax(rp) : NAN;
    *res_d = hmax(rdn);
    return hsum(comp);
}

/* The inverse slacks of node nd's rows and its Hessian with the barrier terms, into Hh. */
KERNEL void node_hessian(const Dims *d, Work *W, long nd, v2 *Hh, const v2 *tl, const v2 *tu, const v2 *ll,
                         const v2 *lu, double reg)
{
    int nx = d->nx, nc = d->nc, nw = d->nw;
    if (d->hsp) { /* H from its packed nonzeros (the same numbers) */
        const v2 *hv = W->hv + nd * nw * nw;
        const unsigned char *hr = W->hr + nd * nw * nw, *hc = W->hc + nd * nw * nw;
        int nh = W->hn[nd];
        memset(Hh, 0, sizeof(v2) * nw * nw);
        for (int q = 0; q < nh; q++) Hh[hr[q] * nw + hc[q]] = hv[q];
    } else
        memcpy(Hh, W->H + nd * nw * nw, sizeof(v2) * nw * nw);
    for (int i = 0; i < nc; i++) {
        long r = nd * nc + i;
        if (!W->act[r]) continue;
        v2 il = W->ml[r] / (tl[r] + (1.0 - W->ml[r])); /* 0 on an absent side */
        v2 iu = W->mh[r] / (tu[r] + (1.0 - W->mh[r]));
        W->itl[r] = il;
        W->itu[r] = iu;
        W->ill[r] = W->ml[r] / (ll[r] + (1.0 - W->ml[r]));
        W->ilu[r] = W->mh[r] / (lu[r] + (1.0 - W->mh[r]));
        v2 s = ll[r] * il + lu[r] * iu;
        const v2 *cv = W->cval + C_ROW(d, W, r);
        const unsigned char *cx = W->cidx + C_ROW(d, W, r);
        int nz = W->cnz[r];
        if (nz == 1) {
            Hh[cx[0] * nw + cx[0]] += (s * cv[0]) * cv[0];
            continue;
        }
        for (int qa = 0; qa < nz; qa++) {
            v2 sa = s * cv[qa];
            v2 *row = Hh + cx[qa] * nw;
            for (int qb = 0; qb < nz; qb++) row[cx[qb]] += sa * cv[qb];
        }
    }
    for (int a = nx; a < nw; a++) Hh[a * nw + a] += reg;
}

/* Inverse slacks, barrier Hessians and the Riccati factorization (matrix part). 0 on success.
 * The shaped body (hsp) forms each node's barrier Hessian just before the recursion uses it, in
 * one node's buffer: the same numbers, without a pass over all nodes' (nw x nw) Hessians. */
KERNEL int factor(const Dims *d, Work *W, const v2 *tl, const v2 *tu, const v2 *ll, const v2 *lu, double reg)
{
    int P = d->P, N = d->N, nn = d->nn, nx = d->nx, nu = d->nu, nw = d->nw, na = d->na;
    v2 *PA = W->tmp;            /* nx*nx */
    v2 *PB = PA + nx * nx;      /* nx*nu */
    for (int j = 0; j < P; j++) {
        if (!d->hsp)
            for (int k = 0; k < nn; k++) {
                long nd = IDX_NODE(d, j, k);
                node_hessian(d, W, nd, W->Hh + nd * nw * nw, tl, tu, ll, lu, reg);
            }
        /* terminal node: eliminate u_N */
        {
            long nd = IDX_NODE(d, j, N);
            v2 *Hh = d->hsp ? W->Hh : W->Hh + nd * nw * nw;
            if (d->hsp) node_hessian(d, W, nd, Hh, tl, tu, ll, lu, reg);
            v2 *L = W->L + nd * nu * nu, *Y = W->Y + nd * nu * nx, *Pk = W->Pm + nd * nx * nx;
            for (int a = 0; a < nu; a++)
                for (int b = 0; b < nu; b++) L[a * nu + b] = Hh[(nx + a) * nw + nx + b];
            if (chol(L, nu)) return 1;
            for (int a = 0; a < nu; a++)
                for (int b = 0; b < nx; b++) Y[a * nx + b] = Hh[(nx + a) * nw + b];
            fwd_mat(L, nu, Y, nx);
            for (int a = 0; a < nx; a++)
                for (int b = 0; b < nx; b++) {
                    v2 s = Hh[a * nw + b];
                    for (int i = 0; i < nu; i++) s -= Y[i * nx + a] * Y[i * nx + b];
                    Pk[a * nx + b] = s;
                }
        }
        for (int k = N - 1; k >= 0; k--) {
            long nd = IDX_NODE(d, j, k), st = (long)j * N + k;
            const v2 *Ak = W->A + st * nx * nx, *Bk = W->B + st * nx * nu;
            const unsigned char *bi = W->bidx + st * nu;
            int nb = B_COUNT(d, W, st);
            const v2 *Pn = W->Pm + (nd + 1) * nx * nx;
            v2 *Hh = d->hsp ? W->Hh : W->Hh + nd * nw * nw;
            if (d->hsp) node_hessian(d, W, nd, Hh, tl, tu, ll, lu, reg);
            v2 *L = W->L + nd * nu * nu, *Y = W->Y + nd * nu * nx, *Pk = W->Pm + nd * nx * nx;
            /* PB = Pn B (nonzero columns of B only) */
            for (int a = 0; a < nx; a++)
                for (int q = 0; q < nb; q++) {
                    v2 s = splat(0.0);
                    for (int i = 0; i < nx; i++) s += Pn[a * nx + i] * Bk[i * nu + B_COL(d, bi, q)];
                    PB[a * nu + q] = s;
                }
            /* R_bar = R + B' Pn B */
            for (int a = 0; a < nu; a++)
                for (int b = 0; b < nu; b++) L[a * nu + b] = Hh[(nx + a) * nw + nx + b];
            for (int qa = 0; qa < nb; qa++)
                for (int qb = 0; qb < nb; qb++) {
                    v2 s = splat(0.0);
                    for (int i = 0; i < nx; i++) s += Bk[i * nu + B_COL(d, bi, qa)] * PB[i * nu + qb];
                    L[B_COL(d, bi, qa) * nu + B_COL(d, bi, qb)] += s;
                }
            if (k == 0) continue; /* the root is factored once, below */
            for (int a = 0; a < nx; a++)
                for (int b = 0; b < nx; b++) { /* the columns from na on are zero, as A's */
                    v2 s = splat(0.0);
                    if (b < na)
                        for (int i = 0; i < na; i++) s += Pn[a * nx + i] * Ak[i * nx + b];
                    PA[a * nx + b] = s;
                }
            if (chol(L, nu)) return 1;
            /* S_bar = S + B' Pn A */
            for (int a = 0; a < nu; a++)
                for (int b = 0; b < nx; b++) Y[a * nx + b] = Hh[(nx + a) * nw + b];
            for (int q = 0; q < nb; q++)
                for (int b = 0; b < nx; b++) {
                    v2 s = splat(0.0);
                    if (b < na)
                        for (int i = 0; i < nx; i++) s += Bk[i * nu + B_COL(d, bi, q)] * PA[i * nx + b];
                    Y[B_COL(d, bi, q) * nx + b] += s;
                }
            fwd_mat(L, nu, Y, nx);
            /* P = Q + A' Pn A - Y'Y, symmetric */
            for (int a = 0; a < nx; a++)
                for (int b = a; b < nx; b++) {
                    v2 s = Hh[a * nw + b];
                    if (a < na && b < na)
                        for (int i = 0; i < na; i++) s += Ak[i * nx + a] * PA[i * nx + b];
                    for (int i = 0; i < nu; i++) s -= Y[i * nx + a] * Y[i * nx + b];
                    Pk[a * nx + b] = s;
                    Pk[b * nx + a] = s;
                }
        }
    }
    /* root: sum of the branches' R_bar at node 0, in both lanes */
    for (int a = 0; a < nu * nu; a++) {
        v2 s = splat(0.0);
        for (int j = 0; j < P; j++) s += W->wl[j] * W->L[IDX_NODE(d, j, 0) * nu * nu + a];
        W->Lroot[a] = splat(hsum(s));
    }
    if (chol(W->Lroot, nu)) return 1;
    return 0;
}

/* Newton direction for the complementarity residuals rc; returns the largest step in (0, 1]
 * that keeps slacks and multipliers non-negative. */
KERNEL double solve_dir(const Dims *d, Work *W, const v2 *ll, const v2 *lu, const v2 *rcl, const v2 *rcu, v2 *dtl, v2 *dtu, v2 *dll, v2 *dlu)
{
    int P = d->P, N = d->N, nn = d->nn, nx = d->nx, nu = d->nu, nc = d->nc, nw = d->nw, na = d->na;
    v2 *pv = W->tmp;           /* nx */
    v2 *rb = pv + nx;          /* nu */
    /* g = rd + sum_i c_i [(rcl + ll rpl)/tl - (rcu + lu rpu)/tu]; the root input's residual is
     * the sum over branches, held by the first lane */
    for (int j = 0; j < P; j++)
        for (int k = 0; k < nn; k++) {
            long nd = IDX_NODE(d, j, k);
            v2 *g = W->g + nd * nw;
            memcpy(g, W->rd + nd * nw, sizeof(v2) * nw);
            if (k == 0)
                for (int a = 0; a < nu; a++) g[nx + a] = (v2){j == 0 ? W->rsum[a][0] : 0.0, 0.0};
            for (int i = 0; i < nc; i++) {
                long r = nd * nc + i;
                if (!W->act[r]) continue;
                v2 s = (rcl[r] + ll[r] * W->rpl[r]) * W->itl[r] - (rcu[r] + lu[r] * W->rpu[r]) * W->itu[r];
                const v2 *cv = W->cval + C_ROW(d, W, r);
                const unsigned char *cx = W->cidx + C_ROW(d, W, r);
                int nz = W->cnz[r];
                if (nz == 1) g[cx[0]] += cv[0] * s;
                else for (int q = 0; q < nz; q++) g[cx[q]] += cv[q] * s;
            }
        }
    /* backward sweep (vector part) */
    v2 *rr = W->rroot; /* the root sum, reduced over the lanes below */
    for (int a = 0; a < nu; a++) rr[a] = splat(0.0);
    for (int j = 0; j < P; j++) {
        {
            long nd = IDX_NODE(d, j, N);
            const v2 *g = W->g + nd * nw, *L = W->L + nd * nu * nu, *Y = W->Y + nd * nu * nx;
            v2 *y = W->y + nd * nu, *p = W->p + nd * nx;
            for (int a = 0; a < nu; a++) y[a] = g[nx + a];
            fwd(L, nu, y);
            for (int a = 0; a < nx; a++) {
                v2 s = g[a];
                for (int i = 0; i < nu; i++) s -= Y[i * nx + a] * y[i];
                p[a] = s;
            }
        }
        for (int k = N - 1; k >= 0; k--) {
            long nd = IDX_NODE(d, j, k), st = (long)j * N + k;
            const v2 *Ak = W->A + st * nx * nx, *Bk = W->B + st * nx * nu;
            const unsigned char *bi = W->bidx + st * nu;
            int nb = B_COUNT(d, W, st);
            const v2 *Pn = W->Pm + (nd + 1) * nx * nx, *pn = W->p + (nd + 1) * nx;
            const v2 *rq = W->req + st * nx;
            const v2 *g = W->g + nd * nw;
            for (int a = 0; a < nx; a++) {
                v2 s = pn[a];
                for (int b = 0; b < nx; b++) s += Pn[a * nx + b] * rq[b];
                pv[a] = s;
            }
            for (int a = 0; a < nu; a++) rb[a] = g[nx + a];
            for (int q = 0; q < nb; q++) {
                v2 s = splat(0.0);
                for (int i = 0; i < nx; i++) s += Bk[i * nu + B_COL(d, bi, q)] * pv[i];
                rb[B_COL(d, bi, q)] += s;
            }
            if (k == 0) {
                for (int a = 0; a < nu; a++) rr[a] += W->wl[j] * rb[a];
                continue;
            }
            const v2 *L = W->L + nd * nu * nu, *Y = W->Y + nd * nu * nx;
            v2 *y = W->y + nd * nu, *p = W->p + nd * nx;
            memcpy(y, rb, sizeof(v2) * nu);
            fwd(L, nu, y);
            for (int a = 0; a < nx; a++) {
                v2 s = g[a];
                if (a < na)
                    for (int i = 0; i < na; i++) s += Ak[i * nx + a] * pv[i];
                for (int i = 0; i < nu; i++) s -= Y[i * nx + a] * y[i];
                p[a] = s;
            }
        }
    }
    /* root step, the same in both lanes */
    v2 *du0 = rb;
    for (int a = 0; a < nu; a++) du0[a] = splat(-hsum(rr[a]));
    fwd(W->Lroot, nu, du0);
    bwd(W->Lroot, nu, du0);
    /* forward sweep, then the row directions of each node */
    v2 worst = splat(1.0);
    for (int j = 0; j < P; j++) {
        v2 *dw0 = W->dw + IDX_NODE(d, j, 0) * nw;
        for (int a = 0; a < nx; a++) dw0[a] = splat(0.0);
        for (int a = 0; a < nu; a++) dw0[nx + a] = du0[a];
        for (int k = 0; k < nn; k++) {
            long nd = IDX_NODE(d, j, k);
            const v2 *dwk = W->dw + nd * nw;
            if (k < N) {
                long st = (long)j * N + k;
                const v2 *Ak = W->A + st * nx * nx, *Bk = W->B + st * nx * nu;
                const unsigned char *bi = W->bidx + st * nu;
                int nb = B_COUNT(d, W, st);
                const v2 *rq = W->req + st * nx;
                v2 *dwn = W->dw + (nd + 1) * nw;
                for (int a = 0; a < nx; a++) {
                    v2 s = rq[a];
                    if (a < na)
                        for (int b = 0; b < na; b++) s += Ak[a * nx + b] * dwk[b];
                    for (int q = 0; q < nb; q++) s += Bk[a * nu + B_COL(d, bi, q)] * dwk[nx + B_COL(d, bi, q)];
                    dwn[a] = s;
                }
                /* du_{k+1} = -L^-T (Y dxi + y) */
                const v2 *L = W->L + (nd + 1) * nu * nu, *Y = W->Y + (nd + 1) * nu * nx;
                const v2 *y = W->y + (nd + 1) * nu;
                v2 *du = dwn + nx;
                for (int a = 0; a < nu; a++) {
                    v2 s = y[a];
                    for (int b = 0; b < nx; b++) s += Y[a * nx + b] * dwn[b];
                    du[a] = -s;
                }
                bwd(L, nu, du);
                /* dpi_k = P_{k+1} dxi_{k+1} + p_{k+1} */
                const v2 *Pn = W->Pm + (nd + 1) * nx * nx, *pn = W->p + (nd + 1) * nx;
                v2 *dp = W->dpi + st * nx;
                for (int a = 0; a < nx; a++) {
                    v2 s = pn[a];
                    for (int b = 0; b < nx; b++) s += Pn[a * nx + b] * dwn[b];
                    dp[a] = s;
                }
            }
            for (int i = 0; i < nc; i++) {
                long r = nd * nc + i;
                if (!W->act[r]) continue;
                const v2 *cval = W->cval + C_ROW(d, W, r);
                const unsigned char *cx = W->cidx + C_ROW(d, W, r);
                int nz = W->cnz[r];
                v2 cv = splat(0.0);
                if (nz == 1) cv += cval[0] * dwk[cx[0]];
                else for (int q = 0; q < nz; q++) cv += cval[q] * dwk[cx[q]];
                v2 a = W->ml[r] * (cv + W->rpl[r]);
                v2 b = W->mh[r] * (W->rpu[r] - cv);
                v2 la = -(rcl[r] + ll[r] * a) * W->itl[r];
                v2 lb = -(rcu[r] + lu[r] * b) * W->itu[r];
                dtl[r] = a;
                dtu[r] = b;
                dll[r] = la;
                dlu[r] = lb;
                worst = vworst(worst, a, W->itl[r]);
                worst = vworst(worst, b, W->itu[r]);
                worst = vworst(worst, la, W->ill[r]);
                worst = vworst(worst, lb, W->ilu[r]);
            }
        }
    }
    return 1.0 / hmax(worst);
}

/* dst (P, size) <- src (M, size): branch 2p + l in lane l of pair p; an odd last branch fills
 * both lanes of its pair. */
KERNEL void gather(const Dims *d, v2 *dst, const double *src, long size)
{
    for (int j = 0; j < d->P; j++) {
        const double *s0 = src + 2L * j * size;
        const double *s1 = 2 * j + 1 < d->M ? s0 + size : s0;
        v2 *o = dst + (long)j * size;
        for (long e = 0; e < size; e++) o[e] = (v2){s0[e], s1[e]};
    }
}

/* dst (M, size) <- src (P, size), the inverse of gather for the branches that exist. */
KERNEL void scatter(const Dims *d, double *dst, const v2 *src, long size)
{
    for (int j = 0; j < d->M; j++) {
        const v2 *s = src + (long)(j / 2) * size;
        double *o = dst + (long)j * size;
        for (long e = 0; e < size; e++) o[e] = s[e][j % 2];
    }
}

/* The data in the workspace: interleaved arrays, masks and finite parts of the bounds, the
 * packed rows of C and the nonzero columns of B. Returns the number of finite row sides. */
KERNEL long load(const Dims *d, Work *W, const double *A, const double *B, const double *c, const double *H,
                 const double *h, const double *C, const double *lo, const double *hi, int nc_in,
                 const unsigned char *keep)
{
    int P = d->P, N = d->N, nn = d->nn, nx = d->nx, nu = d->nu, nc = d->nc, nw = d->nw;
    /* row q of pair j's nodes (the solver's numbering) is row IN_ROW(b, q) of branch b's input */
#define IN_ROW(b, q) (((long)(b) * nn + (q) / nc) * nc_in + (keep ? keep[(q) % nc] : (q) % nc))
    gather(d, W->A, A, (long)N * nx * nx);
    gather(d, W->B, B, (long)N * nx * nu);
    gather(d, W->c, c, (long)N * nx);
    gather(d, W->H, H, (long)nn * nw * nw);
    gather(d, W->h, h, (long)nn * nw);
    long m = 0;
    W->cs = nw;
    if (d->hsp) { /* the rows' stride: the most nonzeros of one (in either lane) */
        int most = 1;
        for (int j = 0; j < P; j++) {
            int j1 = 2 * j + 1 < d->M ? 2 * j + 1 : 2 * j;
            for (long q = 0; q < (long)nn * nc; q++) {
                long r0 = IN_ROW(2 * j, q), r1 = IN_ROW(j1, q);
                int nz = 0;
                for (int b = 0; b < nw; b++) nz += C[r0 * nw + b] != 0.0 || C[r1 * nw + b] != 0.0;
                most = nz > most ? nz : most;
            }
        }
        W->cs = most;
    }
    for (int j = 0; j < P; j++) {
        int j1 = 2 * j + 1 < d->M ? 2 * j + 1 : 2 * j; /* the branch in lane 1 */
        W->wl[j] = (v2){1.0, 2 * j + 1 < d->M ? 1.0 : 0.0};
        for (long q = 0; q < (long)nn * nc; q++) {
            long r = (long)j * nn * nc + q, r0 = IN_ROW(2 * j, q), r1 = IN_ROW(j1, q);
            int fl0 = isfinite(lo[r0]) ? 1 : 0, fh0 = isfinite(hi[r0]) ? 1 : 0;
            int fl1 = isfinite(lo[r1]) ? 1 : 0, fh1 = isfinite(hi[r1]) ? 1 : 0;
            W->ml[r] = (v2){fl0, fl1};
            W->mh[r] = (v2){fh0, fh1};
            W->lof[r] = (v2){fl0 ? lo[r0] : 0.0, fl1 ? lo[r1] : 0.0};
            W->hif[r] = (v2){fh0 ? hi[r0] : 0.0, fh1 ? hi[r1] : 0.0};
            W->act[r] = (unsigned char)(fl0 | fh0 | fl1 | fh1);
            W->rpl[r] = W->rpu[r] = W->itl[r] = W->itu[r] = W->ill[r] = W->ilu[r] = splat(0.0);
            m += fl0 + fh0 + (j1 != 2 * j ? fl1 + fh1 : 0);
            int nz = 0;
            for (int b = 0; b < nw; b++) {
                v2 v = {C[r0 * nw + b], C[r1 * nw + b]};
                if (v[0] != 0.0 || v[1] != 0.0) {
                    W->cval[C_ROW(d, W, r) + nz] = v;
                    W->cidx[C_ROW(d, W, r) + nz] = (unsigned char)b;
                    nz++;
                }
            }
            W->cnz[r] = (unsigned char)nz;
        }
    }
    for (long st = 0; st < (long)P * N; st++) {
        int nb = 0;
        for (int a = 0; a < nu; a++) {
            int nonzero = 0;
            for (int i = 0; i < nx; i++) {
                v2 v = W->B[(st * nx + i) * nu + a];
                nonzero |= v[0] != 0.0 || v[1] != 0.0;
            }
            if (nonzero) W->bidx[st * nu + nb++] = (unsigned char)a;
        }
        W->bnz[st] = (unsigned char)nb;
    }
    if (d->hsp)
        for (long nd = 0; nd < (long)P * nn; nd++) {
            const v2 *Hk = W->H + nd * nw * nw;
            int nh = 0;
            for (int a = 0; a < nw; a++)
                for (int b = 0; b < nw; b++) {
                    v2 v = Hk[a * nw + b];
                    if (v[0] != 0.0 || v[1] != 0.0) {
                        W->hv[nd * nw * nw + nh] = v;
                        W->hr[nd * nw * nw + nh] = (unsigned char)a;
                        W->hc[nd * nw * nw + nh] = (unsigned char)b;
                        nh++;
                    }
                }
            W->hn[nd] = (unsigned short)nh;
        }
    return m;
#undef IN_ROW
}

/* dst (M, nn, nc_in) <- src (P, nn, nc): the rows kept (keep[i] is row i's index in dst), 0 in the
 * others; keep NULL: every row (nc_in = nc). */
KERNEL void scatter_rows(const Dims *d, double *dst, const v2 *src, int nc_in, const unsigned char *keep)
{
    int nc = d->nc;
    if (!keep) {
        scatter(d, dst, src, (long)d->nn * nc);
        return;
    }
    memset(dst, 0, sizeof(double) * (size_t)d->M * d->nn * nc_in);
    for (int j = 0; j < d->M; j++)
        for (int k = 0; k < d->nn; k++) {
            const v2 *s = src + ((long)(j / 2) * d->nn + k) * nc;
            double *o = dst + ((long)j * d->nn + k) * nc_in;
            for (int i = 0; i < nc; i++) o[keep[i]] = s[i][j % 2];
        }
}

/* dst (P, nn, nc) <- src (M, nn, nc_in): the rows kept, the inverse of scatter_rows. */
KERNEL void gather_rows(const Dims *d, v2 *dst, const double *src, int nc_in, const unsigned char *keep)
{
    int nc = d->nc;
    if (!keep) {
        gather(d, dst, src, (long)d->nn * nc);
        return;
    }
    for (int j = 0; j < d->P; j++)
        for (int k = 0; k < d->nn; k++) {
            const double *s0 = src + ((long)(2 * j) * d->nn + k) * nc_in;
            const double *s1 = 2 * j + 1 < d->M ? s0 + (long)d->nn * nc_in : s0;
            v2 *o = dst + ((long)j * d->nn + k) * nc;
            for (int i = 0; i < nc; i++) o[i] = (v2){s0[keep[i]], s1[keep[i]]};
        }
}

/*
 * Solve. w (M, nn, nw) is the start on entry (xi_0 and the root input are made consistent)
 * and the primal solution on exit; pi (M, N, nx); tl, tu, ll, lu (M, nn, nc) the slacks and
 * multipliers of the lower and upper sides. settings: tol_p, tol_d, tol_mu, reg, tau_min,
 * max_iter, t_min, mu0, tau_max, acc, refine_mu, dual_floor. With dual_floor > 0, pi, ll and lu
 * are also a start on entry (the multipliers of the rows' finite sides; the others are not
 * read). info (out): iterations, res_p, res_d, mu.
 */
KERNEL int solve_impl(int M, int N, int nx, int nu, int nc, int na, int nbs, int hsp, const double *A,
                      const double *B, const double *c, const double *H, const double *h, const double *C,
                      const double *lo, const double *hi, const double *x0, double *w_out, double *pi_out,
                      double *tl_out, double *tu_out, double *ll_out, double *lu_out, const double *settings,
                      double *info, double *work)
{
    /* The shaped body (hsp) leaves out the rows that are absent in every branch and node (no
     * finite side anywhere: they change nothing); its dispatch guarantees nc <= 64. */
    unsigned char keep[64];
    int nc_in = nc;
    if (hsp) {
        int kept = 0;
        for (int i = 0; i < nc; i++) {
            int any = 0;
            for (long q = i; q < (long)M * (N + 1) * nc && !any; q += nc) any = isfinite(lo[q]) || isfinite(hi[q]);
            if (any) keep[kept++] = (unsigned char)i;
        }
        nc = kept;
    }
    Dims d = {M, (M + 1) / 2, N, nx, nu, nc, nx + nu, N + 1, na, nbs, hsp};
    Settings S = {settings[0], settings[1], settings[2], settings[3], settings[4], (int)settings[5],
                  settings[6], settings[7], settings[8], settings[9], settings[10], settings[11]};
    Work W;
    work_map(&d, work, &W);
    int P = d.P, nn = d.nn, nw = d.nw;
    long nrow = (long)P * nn * nc, nwt = (long)P * nn * nw, npi = (long)P * N * nx;
    const unsigned char *kept = hsp ? keep : NULL; /* the rows of the caller's arrays this body keeps */
    long m = load(&d, &W, A, B, c, H, h, C, lo, hi, nc_in, kept); /* number of finite row sides */
    v2 *w = W.w, *pi = W.pi, *tl = W.tl, *tu = W.tu, *ll = W.ll, *lu = W.lu;
    /* start: xi_0 = x0, one root input, every slack at least t_min, multipliers mu0 / slack or
     * (dual start) the multipliers given, each at least dual_floor / slack */
    gather(&d, w, w_out, (long)nn * nw);
    for (int j = 0; j < P; j++) {
        v2 *w0 = w + IDX_NODE(&d, j, 0) * nw;
        for (int a = 0; a < nx; a++) w0[a] = splat(x0[a]);
        for (int a = 0; a < nu; a++) w0[nx + a] = splat(w_out[nx + a]);
    }
    int dual = S.dual_floor > 0.0;
    if (dual) {
        gather_rows(&d, ll, ll_out, nc_in, kept);
        gather_rows(&d, lu, lu_out, nc_in, kept);
        gather(&d, pi, pi_out, (long)N * nx);
    } else {
        for (long q = 0; q < npi; q++) pi[q] = splat(0.0);
    }
    for (long r = 0; r < nrow; r++) {
        const v2 *cv = W.cval + C_ROW(&d, &W, r), *wk = w + (r / nc) * nw;
        const unsigned char *cx = W.cidx + C_ROW(&d, &W, r);
        v2 v = splat(0.0);
        for (int q = 0; q < W.cnz[r]; q++) v += cv[q] * wk[cx[q]];
        v2 ml = W.ml[r], mh = W.mh[r];
        tl[r] = ml * vmax(v - W.lof[r], splat(S.t_min));
        tu[r] = mh * vmax(W.hif[r] - v, splat(S.t_min));
        if (dual) { /* vmax also replaces a NaN given (SSE2's maxpd returns its second operand) */
            ll[r] = ml * vmax(ll[r], S.dual_floor / (tl[r] + (1.0 - ml)));
            lu[r] = mh * vmax(lu[r], S.dual_floor / (tu[r] + (1.0 - mh)));
        } else {
            ll[r] = ml * S.mu0 / (tl[r] + (1.0 - ml));
            lu[r] = mh * S.mu0 / (tu[r] + (1.0 - mh));
        }
    }
    for (long r = 0; r < 8 * nrow; r++) W.dtl[r] = splat(0.0); /* all eight direction arrays */
    double res_p = 0, res_d = 0, mu = 0;
    double best = INFINITY, best_info[3] = {0, 0, 0};
    int it_best = 0, small_steps = 0, it_rd = 0;
    double best_rd = INFINITY;
    int it, status = TREEQP_MAX_ITER;
    for (it = 0; it <= S.max_iter; it++) {
        double comp = residuals(&d, &W, w, pi, tl, tu, ll, lu, &res_p, &res_d);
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
            memcpy(W.bw, w, sizeof(v2) * nwt);
            memcpy(W.bpi, pi, sizeof(v2) * npi);
            memcpy(W.bt, tl, sizeof(v2) * nrow); memcpy(W.bt + nrow, tu, sizeof(v2) * nrow);
            memcpy(W.bl, ll, sizeof(v2) * nrow); memcpy(W.bl + nrow, lu, sizeof(v2) * nrow);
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
        if (factor(&d, &W, tl, tu, ll, lu, S.reg)) { /* only non-finite numbers fail it */
            status = TREEQP_NUMERICS;
            break;
        }
        /* predictor */
        for (long r = 0; r < nrow; r++) {
            W.rcl[r] = tl[r] * ll[r];
            W.rcu[r] = tu[r] * lu[r];
        }
        double a_aff = solve_dir(&d, &W, ll, lu, W.rcl, W.rcu, W.dtl_a, W.dtu_a, W.dll_a, W.dlu_a);
        v2 caff = splat(0.0);
        long pair_rows = (long)nn * nc;
        for (int j = 0; j < P; j++)
            for (long r = j * pair_rows; r < (j + 1) * pair_rows; r++)
                caff += W.wl[j] * ((tl[r] + a_aff * W.dtl_a[r]) * (ll[r] + a_aff * W.dll_a[r])
                                   + (tu[r] + a_aff * W.dtu_a[r]) * (lu[r] + a_aff * W.dlu_a[r]));
        double comp_aff = hsum(caff);
        double sig = comp > 0 ? comp_aff / comp : 0.0;
        sig = MINF(1.0, sig * sig * sig);
        /* corrector (same factorization) */
        double target = sig * mu;
        for (long r = 0; r < nrow; r++) {
            W.rcl[r] = tl[r] * ll[r] + W.dtl_a[r] * W.dll_a[r] - target;
            W.rcu[r] = tu[r] * lu[r] + W.dtu_a[r] * W.dlu_a[r] - target;
        }
        double a = solve_dir(&d, &W, ll, lu, W.rcl, W.rcu, W.dtl, W.dtu, W.dll, W.dlu);
        if (mu < S.refine_mu) {
            /* One step of iterative refinement. Near the end the barrier weights span ~1e20 and
             * the direction loses digits; the residuals are linear, so their value at the full
             * step (w + dw, ...) is the direction's own error, and the same factorization
             * solves for its correction. */
            for (long q = 0; q < nwt; q++) { W.wt[q] = w[q] + W.dw[q]; W.sdw[q] = W.dw[q]; }
            for (long q = 0; q < npi; q++) { W.pit[q] = pi[q] + W.dpi[q]; W.sdpi[q] = W.dpi[q]; }
            v2 *tt = W.tt, *lt = W.lt; /* trial slacks and multipliers: (lower, upper) */
            for (long r = 0; r < nrow; r++) {
                tt[r] = tl[r] + W.dtl[r]; tt[nrow + r] = tu[r] + W.dtu[r];
                lt[r] = ll[r] + W.dll[r]; lt[nrow + r] = lu[r] + W.dlu[r];
                W.rcl[r] = W.rcu[r] = splat(0.0);
            }
            double e_p, e_d;
            residuals(&d, &W, W.wt, W.pit, tt, tt + nrow, lt, lt + nrow, &e_p, &e_d);
            if (isfinite(e_p) && isfinite(e_d)) {
                solve_dir(&d, &W, ll, lu, W.rcl, W.rcu, W.dtl_a, W.dtu_a, W.dll_a, W.dlu_a);
                for (long q = 0; q < nwt; q++) W.dw[q] += W.sdw[q];
                for (long q = 0; q < npi; q++) W.dpi[q] += W.sdpi[q];
                v2 worst = splat(1.0);
                for (long r = 0; r < nrow; r++) {
                    W.dtl[r] += W.dtl_a[r]; W.dtu[r] += W.dtu_a[r];
                    W.dll[r] += W.dll_a[r]; W.dlu[r] += W.dlu_a[r];
                    worst = vworst(worst, W.dtl[r], W.itl[r]);
                    worst = vworst(worst, W.dtu[r], W.itu[r]);
                    worst = vworst(worst, W.dll[r], W.ill[r]);
                    worst = vworst(worst, W.dlu[r], W.ilu[r]);
                }
                a = 1.0 / hmax(worst);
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
        memcpy(w, W.bw, sizeof(v2) * nwt);
        memcpy(pi, W.bpi, sizeof(v2) * npi);
        memcpy(tl, W.bt, sizeof(v2) * nrow); memcpy(tu, W.bt + nrow, sizeof(v2) * nrow);
        memcpy(ll, W.bl, sizeof(v2) * nrow); memcpy(lu, W.bl + nrow, sizeof(v2) * nrow);
        res_p = best_info[0]; res_d = best_info[1]; mu = best_info[2];
        status = TREEQP_ACCEPTABLE;
    }
    scatter(&d, w_out, w, (long)nn * nw);
    scatter(&d, pi_out, pi, (long)N * nx);
    scatter_rows(&d, tl_out, tl, nc_in, kept);
    scatter_rows(&d, tu_out, tu, nc_in, kept);
    scatter_rows(&d, ll_out, ll, nc_in, kept);
    scatter_rows(&d, lu_out, lu, nc_in, kept);
    info[0] = it; info[1] = res_p; info[2] = res_d; info[3] = mu;
    return status;
}

/* One solver body per set of sizes and shape, each solve_impl inlined with its constants:
 * BODY(name, nx, nu, nc, na, nbs, hsp). */
#define BODY(name, NX, NU, NC, NA, NBS, HSP)                                                                  \
    static __attribute__((noinline)) int name(int M, int N, const double *A, const double *B, const double *c, \
                                              const double *H, const double *h, const double *C,              \
                                              const double *lo, const double *hi, const double *x0, double *w, \
                                              double *pi, double *tl, double *tu, double *ll, double *lu,     \
                                              const double *settings, double *info, double *work)             \
    {                                                                                                         \
        return solve_impl(M, N, NX, NU, NC, NA, NBS, HSP, A, B, c, H, h, C, lo, hi, x0, w, pi, tl, tu, ll, lu,  \
                          settings, info, work);                                                              \
    }

/* The steering-only contingency QP's sizes (cmpc.mpc.qp: nx 5, nu 4, nc 13): a body for the stages
 * as its assembler states them (A acts on the first 4 states only: the previous steer is a copy of
 * the input; only the steer enters B, the 3 slacks do not; H sparse), checked by stage_shape, and
 * one for any other data of those sizes. */
#define STEER_NA 4
#define STEER_NBS 1
BODY(solve_5_4_13_shaped, 5, 4, 13, STEER_NA, STEER_NBS, 1)
BODY(solve_5_4_13, 5, 4, 13, 5, 0, 0)

/* The longitudinal contingency QP's sizes (cmpc.mpc.longitudinal.qp: nx 8, nu 6, nc 24): the same
 * pair (A acts on the first 6 states only: the previous steer and force are copies of the inputs;
 * only the steer and the force enter B, the 4 slacks do not; H sparse). */
#define LONG_NA 6
#define LONG_NBS 2
BODY(solve_8_6_24_shaped, 8, 6, 24, LONG_NA, LONG_NBS, 1)
BODY(solve_8_6_24, 8, 6, 24, 8, 0, 0)
#undef BODY

/* 1 if every stage's A is zero outside its leading na x na block and B zero outside its leading
 * nbs columns, with each of those columns nonzero somewhere in every stage. */
static int stage_shape(const double *A, const double *B, long stages, int nx, int nu, int na, int nbs)
{
    for (long st = 0; st < stages; st++) {
        const double *a = A + st * nx * nx, *b = B + st * nx * nu;
        for (int i = 0; i < nx; i++)
            for (int j = 0; j < nx; j++)
                if ((i >= na || j >= na) && a[i * nx + j] != 0.0) return 0;
        for (int q = 0; q < nu; q++) {
            int nonzero = 0;
            for (int i = 0; i < nx; i++) nonzero |= b[i * nu + q] != 0.0;
            if (nonzero != (q < nbs)) return 0;
        }
    }
    return 1;
}

static __attribute__((noinline)) int solve_any(int M, int N, int nx, int nu, int nc, const double *A,
                                                const double *B, const double *c, const double *H, const double *h,
                                                const double *C, const double *lo, const double *hi,
                                                const double *x0, double *w, double *pi, double *tl, double *tu,
                                                double *ll, double *lu, const double *settings, double *info,
                                                double *work)
{
    return solve_impl(M, N, nx, nu, nc, nx, 0, 0, A, B, c, H, h, C, lo, hi, x0, w, pi, tl, tu, ll, lu, settings, info,
                      work);
}

/* Which body solves data of these sizes: a shaped one, the sizes' full one, or the generic one. */
enum { BODY_ANY = 0, BODY_STEER_SHAPED, BODY_STEER, BODY_LONG_SHAPED, BODY_LONG };
static const char *const BODY_NAMES[] = {"generic", "steering shaped", "steering full", "longitudinal shaped",
                                         "longitudinal full"};

static int pick_body(int M, int N, int nx, int nu, int nc, const double *A, const double *B)
{
    if (nx == 5 && nu == 4 && nc == 13)
        return stage_shape(A, B, (long)M * N, nx, nu, STEER_NA, STEER_NBS) ? BODY_STEER_SHAPED : BODY_STEER;
    if (nx == 8 && nu == 6 && nc == 24)
        return stage_shape(A, B, (long)M * N, nx, nu, LONG_NA, LONG_NBS) ? BODY_LONG_SHAPED : BODY_LONG;
    return BODY_ANY;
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
    switch (pick_body(M, N, nx, nu, nc, A, B)) {
    case BODY_STEER_SHAPED:
        return solve_5_4_13_shaped(M, N, A, B, c, H, h, C, lo, hi, x0, w, pi, tl, tu, ll, lu, settings, info, work);
    case BODY_STEER:
        return solve_5_4_13(M, N, A, B, c, H, h, C, lo, hi, x0, w, pi, tl, tu, ll, lu, settings, info, work);
    case BODY_LONG_SHAPED:
        return solve_8_6_24_shaped(M, N, A, B, c, H, h, C, lo, hi, x0, w, pi, tl, tu, ll, lu, settings, info, work);
    case BODY_LONG:
        return solve_8_6_24(M, N, A, B, c, H, h, C, lo, hi, x0, w, pi, tl, tu, ll, lu, settings, info, work);
    default:
        return solve_any(M, N, nx, nu, nc, A, B, c, H, h, C, lo, hi, x0, w, pi, tl, tu, ll, lu, settings, info, work);
    }
}

/* ------------------------------------------------------------------ Python interface */

/* The module's functions take the numpy arrays themselves (C-contiguous float64 buffers) and
 * check their sizes: through ctypes, converting the 18 arrays' addresses cost some 25 us a solve. */

/* The first count arguments as longs: 0, or -1 with the exception set. */
static int read_longs(PyObject *const *args, int count, long *out)
{
    for (int i = 0; i < count; i++) {
        out[i] = PyLong_AsLong(args[i]);
        if (out[i] == -1 && PyErr_Occurred()) return -1;
    }
    return 0;
}

/* obj's buffer as a C-contiguous float64 array (writable if write) of want entries (at least want
 * if at_least): 0, or -1 with a TypeError or ValueError naming the function and the argument (no
 * view held then). */
static int get_doubles(PyObject *obj, Py_buffer *view, int write, Py_ssize_t want, int at_least, const char *fname,
                       const char *name)
{
    if (PyObject_GetBuffer(obj, view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (write ? PyBUF_WRITABLE : 0)) < 0) return -1;
    const char *f = view->format ? view->format : "B";
    if (*f == '<' || *f == '=' || *f == '@') f++;
    if (view->itemsize != 8 || f[0] != 'd' || f[1] != 0) {
        PyErr_Format(PyExc_TypeError, "treeqp %s: %s must be a contiguous float64 array, got format '%s'", fname, name, f);
        PyBuffer_Release(view);
        return -1;
    }
    if (view->len / 8 < want || (!at_least && view->len / 8 != want)) {
        PyErr_Format(PyExc_ValueError, "treeqp %s: %s has %zd entries, expected %zd", fname, name, view->len / 8, want);
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

/* work_size(M, N, nx, nu, nc) -> doubles the workspace needs (-1: bad dimensions) */
static PyObject *py_work_size(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    long v[5];
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "work_size(M, N, nx, nu, nc)");
        return NULL;
    }
    if (read_longs(args, 5, v) < 0) return NULL;
    for (int i = 0; i < 5; i++)
        if (v[i] < -1 || v[i] > 1000000) return PyLong_FromLong(-1);
    return PyLong_FromLong(treeqp_work_size((int)v[0], (int)v[1], (int)v[2], (int)v[3], (int)v[4]));
}

#define SOLVE_ARRAYS 18

/* solve(M, N, nx, nu, nc, A, B, c, H, h, C, lo, hi, x0, w, pi, tl, tu, ll, lu, settings, info, work)
 * -> status (treeqp_solve's); w is the start on entry. */
static PyObject *py_solve(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    static const char *names[SOLVE_ARRAYS] = {"A", "B", "c", "H", "h", "C", "lo", "hi", "x0", "w", "pi", "tl",
                                              "tu", "ll", "lu", "settings", "info", "work"};
    if (nargs != 5 + SOLVE_ARRAYS) {
        PyErr_SetString(PyExc_TypeError, "solve(M, N, nx, nu, nc, A, B, c, H, h, C, lo, hi, x0, w, pi, tl, tu, ll, "
                                         "lu, settings, info, work)");
        return NULL;
    }
    long dim[5];
    if (read_longs(args, 5, dim) < 0) return NULL;
    long M = dim[0], N = dim[1], nx = dim[2], nu = dim[3], nc = dim[4];
    if (M < 1 || N < 1 || nx < 1 || nu < 1 || nc < 0 || nx + nu > 255 || M > 100000 || N > 100000 || nc > 100000)
        return PyLong_FromLong(TREEQP_BAD_DIMS);
    long nw = nx + nu, nn = N + 1;
    const Py_ssize_t want[SOLVE_ARRAYS] = {
        M * N * nx * nx, M * N * nx * nu, M * N * nx, M * nn * nw * nw, M * nn * nw, M * nn * nc * nw,
        M * nn * nc, M * nn * nc, nx, M * nn * nw, M * N * nx, M * nn * nc, M * nn * nc, M * nn * nc,
        M * nn * nc, 12, 4, treeqp_work_size((int)M, (int)N, (int)nx, (int)nu, (int)nc)};
    Py_buffer view[SOLVE_ARRAYS];
    int got = 0;
    PyObject *result = NULL;
    for (; got < SOLVE_ARRAYS; got++) {
        int write = got >= 9 && got != 15; /* the data and the settings are read, the rest written */
        if (get_doubles(args[5 + got], &view[got], write, want[got], got == 17, "solve", names[got]) < 0) goto done;
    }
    {
        double *p[SOLVE_ARRAYS];
        for (int i = 0; i < SOLVE_ARRAYS; i++) p[i] = (double *)view[i].buf;
        int status = treeqp_solve((int)M, (int)N, (int)nx, (int)nu, (int)nc, p[0], p[1], p[2], p[3], p[4], p[5],
                                  p[6], p[7], p[8], p[9], p[10], p[11], p[12], p[13], p[14], p[15], p[16], p[17]);
        result = PyLong_FromLong(status);
    }
done:
    for (int i = 0; i < got; i++) PyBuffer_Release(&view[i]);
    return result;
}

/* objective(M, N, nx, nu, H, h, w, var, x0) -> the flat QP's objective at the tree point w: the
 * sum over branches and nodes of 1/2 w'Hw + h'w, where an entry that is not a variable (var 0)
 * counts as 0, every branch's root state is x0 and its root input branch 0's, and the terms of
 * the root's fixed state alone (its cost in x0 only, which the flat QP leaves out) are not
 * counted. H (M, N+1, nw, nw), h and w and var (M, N+1, nw), x0 (nx), C-contiguous float64. TreeQP.objective(to_flat(w)) in numpy, without
 * its dozen array operations (some 60 us a contingency QP). */
static PyObject *py_objective(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    static const char *names[5] = {"H", "h", "w", "var", "x0"};
    if (nargs != 9) {
        PyErr_SetString(PyExc_TypeError, "objective(M, N, nx, nu, H, h, w, var, x0)");
        return NULL;
    }
    long dim[4];
    if (read_longs(args, 4, dim) < 0) return NULL;
    long M = dim[0], N = dim[1], nx = dim[2], nu = dim[3];
    if (M < 1 || N < 1 || nx < 1 || nu < 1 || nx + nu > 255 || M > 100000 || N > 100000) {
        PyErr_SetString(PyExc_ValueError, "treeqp objective: bad dimensions");
        return NULL;
    }
    long nw = nx + nu, nn = N + 1;
    const Py_ssize_t want[5] = {M * nn * nw * nw, M * nn * nw, M * nn * nw, M * nn * nw, nx};
    Py_buffer view[5];
    int got = 0;
    PyObject *result = NULL;
    for (; got < 5; got++)
        if (get_doubles(args[4 + got], &view[got], 0, want[got], 0, "objective", names[got]) < 0) goto done;
    {
        const double *H = view[0].buf, *h = view[1].buf, *w = view[2].buf, *var = view[3].buf, *x0 = view[4].buf;
        double wk[255];
        double total = 0.0;
        for (long j = 0; j < M; j++)
            for (long k = 0; k < nn; k++) {
                long nd = j * nn + k;
                const double *Hk = H + nd * nw * nw, *hk = h + nd * nw;
                for (long a = 0; a < nw; a++) {
                    long src = k == 0 && a >= nx ? a : nd * nw + a; /* the root input: branch 0's */
                    wk[a] = k == 0 && a < nx ? x0[a] : (var[nd * nw + a] != 0.0 ? w[src] : 0.0);
                }
                long fixed = k == 0 ? nx : 0; /* the root's state entries are fixed */
                double cost = 0.0;
                for (long a = 0; a < nw; a++) {
                    double s = 0.0;
                    for (long b = 0; b < nw; b++)
                        if (a >= fixed || b >= fixed) s += Hk[a * nw + b] * wk[b];
                    cost += wk[a] * (0.5 * s + (a >= fixed ? hk[a] : 0.0));
                }
                total += cost;
            }
        result = PyFloat_FromDouble(total);
    }
done:
    for (int i = 0; i < got; i++) PyBuffer_Release(&view[i]);
    return result;
}

/* body(M, N, nx, nu, nc, A, B) -> the name of the solver body that solve would run for this A and B
 * ("generic", "steering shaped", ...; for tests and diagnostics). */
static PyObject *py_body(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 7) {
        PyErr_SetString(PyExc_TypeError, "body(M, N, nx, nu, nc, A, B)");
        return NULL;
    }
    long dim[5];
    if (read_longs(args, 5, dim) < 0) return NULL;
    long M = dim[0], N = dim[1], nx = dim[2], nu = dim[3], nc = dim[4];
    if (M < 1 || N < 1 || nx < 1 || nu < 1 || nc < 0 || nx + nu > 255 || M > 100000 || N > 100000) {
        PyErr_SetString(PyExc_ValueError, "treeqp body: bad dimensions");
        return NULL;
    }
    const Py_ssize_t want[2] = {M * N * nx * nx, M * N * nx * nu};
    Py_buffer view[2];
    int got = 0;
    PyObject *result = NULL;
    for (; got < 2; got++)
        if (get_doubles(args[5 + got], &view[got], 0, want[got], 0, "body", got ? "B" : "A") < 0) goto done;
    result = PyUnicode_FromString(
        BODY_NAMES[pick_body((int)M, (int)N, (int)nx, (int)nu, (int)nc, view[0].buf, view[1].buf)]);
done:
    for (int i = 0; i < got; i++) PyBuffer_Release(&view[i]);
    return result;
}

static PyMethodDef treeqp_methods[] = {
    {"body", (PyCFunction)(void (*)(void))py_body, METH_FASTCALL,
     "body(M, N, nx, nu, nc, A, B) -> the name of the solver body solve runs for this A and B."},
    {"work_size", (PyCFunction)(void (*)(void))py_work_size, METH_FASTCALL,
     "work_size(M, N, nx, nu, nc) -> doubles of workspace (-1: bad dimensions)."},
    {"solve", (PyCFunction)(void (*)(void))py_solve, METH_FASTCALL,
     "solve(M, N, nx, nu, nc, A, B, c, H, h, C, lo, hi, x0, w, pi, tl, tu, ll, lu, settings, info, work) -> status."},
    {"objective", (PyCFunction)(void (*)(void))py_objective, METH_FASTCALL,
     "objective(M, N, nx, nu, H, h, w, var, x0) -> the flat QP's objective at the tree point w."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef treeqp_module = {PyModuleDef_HEAD_INIT, "_treeqp", NULL, -1, treeqp_methods,
                                           NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__treeqp(void) { return PyModule_Create(&treeqp_module); }
