/*
 * C kernels of the control step: the stage linearization of cmpc/mpc/ltv.py, the plan
 * interpolation of cmpc/mpc/prediction.py (Predictor.shift), the dynamics and cost blocks of the
 * tree QP of cmpc/mpc/qp.py (ContingencyQP.tree), and (in _expm.c, linked in) the discretization.
 *
 * Each runs on arrays of 50-200 entries every control step; in numpy each is a few dozen array
 * operations whose per-call overhead is most of their time. Here the same arithmetic runs in
 * one pass. The expressions follow the numpy code term for term and in the same order, so the
 * two agree to the last few ulps (transcendental functions may differ from numpy's SIMD ones);
 * tests/test_step_kernels.py holds them equal on closed-loop stage data (within 1e-12
 * where a transcendental function may differ). Sums of four products are taken in the order of
 * numpy's einsum (two lanes: terms 0 + 2, then 1 + 3), which makes most of them bit for bit. NaN propagates
 * as in numpy (np.maximum and np.minimum return NaN if either argument is NaN).
 *
 * The module's functions take numpy arrays (any C-contiguous float64 buffer) and check their
 * sizes: ctypes spent 1.4 us converting each array's address, more than most kernels take.
 * The discretization's kernel lives next to the exponential in _expm.c, which this module's
 * build links in (setup.py).
 */
#define PY_SSIZE_T_CLEAN
#include <math.h>
#include <string.h>

#include <Python.h>

#include "_buffers.h"
#include "_fiala.h"
#include "_interp.h"


/* Parameters of cmpc_linearize, in this order (ltv.py packs them). */
enum {
    P_A, P_B, P_MASS, P_IZ, P_CF, P_CR, P_FZF, P_FZR,
    P_BAND_K,       /* 1 - (1 - band_fraction)^(1/3): the useful band's share of tan(saturation slip) */
    P_KIN_MIN,      /* KINEMATIC_MIN_DENOM */
    P_SLIP_MIN,     /* SLIP_MIN_SPEED */
    P_MIN_CAP,      /* the tire's smallest lateral capacity treated as nonzero */
    P_COUNT
};
#define FLAG_FRICTION_CIRCLE 1
#define FLAG_SMALL_ANGLE 2

/*
 * The continuous affine model of n stages about their operating points (ltv.linearize).
 * Inputs: x (n, 4) = [uy, r, dpsi, e], delta, ux, kappa, mu, fx (n), prm (P_COUNT), flags.
 * Output, one buffer of 29 n doubles: A (n, 4, 4), B (n, 4), c (n, 4), alpha_f0 (n),
 * ja_f (n, 2), alpha_f_band (n), alpha_r_peak (n).
 */
static void linearize(long n, const double *x, const double *delta, const double *ux_in, const double *kappa,
                    const double *mu_in, const double *fx_in, const double *prm, int flags, double *out)
{
    const double a = prm[P_A], b = prm[P_B], m = prm[P_MASS], iz = prm[P_IZ];
    const double cf_par = prm[P_CF], cr_par = prm[P_CR], fzf = prm[P_FZF], fzr = prm[P_FZR];
    const double band_k = prm[P_BAND_K], kin_min = prm[P_KIN_MIN], slip_min = prm[P_SLIP_MIN];
    const double min_cap = prm[P_MIN_CAP];
    const int small = (flags & FLAG_SMALL_ANGLE) != 0, circle = (flags & FLAG_FRICTION_CIRCLE) != 0;
    double *A = out, *B = out + 16 * n, *c = out + 20 * n, *alpha_f0 = out + 24 * n, *ja_f = out + 25 * n;
    double *band_f = out + 27 * n, *alpha_r_peak = out + 28 * n;
    for (long i = 0; i < n; i++) {
        const double *xi = x + 4 * i;
        const double uy = xi[0], r = xi[1], dpsi = xi[2], e = xi[3];
        const double ux = ux_in[i], d = delta[i], k = kappa[i], mu = mu_in[i];
        const double ux_slip = npmax(ux, slip_min);
        const double zf = uy + a * r, zr = uy - b * r;
        double alpha_f, alpha_r, jf, jr;
        if (small) {
            alpha_f = zf / ux_slip - d;
            alpha_r = zr / ux_slip;
            jf = 1.0 / ux_slip;
            jr = 1.0 / ux_slip;
        } else {
            double qf = zf / ux_slip, qr = zr / ux_slip;
            alpha_f = atan(qf) - d;
            alpha_r = atan(qr);
            jf = 1.0 / (ux_slip * (1.0 + qf * qf));
            jr = 1.0 / (ux_slip * (1.0 + qr * qr));
        }
        double band, acf, fy0f, cf, acr, fy0r, cr, band_r;
        tangent(alpha_f, mu, fzf, cf_par, circle ? fx_in[i] : 0.0, band_k, min_cap, &band, &acf, &fy0f, &cf);
        tangent(alpha_r, mu, fzr, cr_par, 0.0, band_k, min_cap, &band_r, &acr, &fy0r, &cr);
        const double fyf = fy0f + cf * (alpha_f - acf), fyr = fy0r + cr * (alpha_r - acr);
        const double daf0 = jf * 1.0, daf1 = jf * a, dar0 = jr * 1.0, dar1 = jr * -b;

        double *Ai = A + 16 * i, *Bi = B + 4 * i, f[4];
        for (int q = 0; q < 16; q++) Ai[q] = 0.0;
        Ai[0] = (cf * daf0 + cr * dar0) / m;
        Ai[1] = (cf * daf1 + cr * dar1) / m - ux;
        Bi[0] = -cf / m;
        Ai[4] = (a * cf * daf0 - b * cr * dar0) / iz;
        Ai[5] = (a * cf * daf1 - b * cr * dar1) / iz;
        Bi[1] = -a * cf / iz;
        Bi[2] = 0.0;
        Bi[3] = 0.0;
        f[0] = (fyf + fyr) / m - r * ux;
        f[1] = (a * fyf - b * fyr) / iz;
        const double cos_p = cos(dpsi), sin_p = sin(dpsi);
        if (small) {
            f[2] = r - k * ux;
            f[3] = uy + ux * dpsi;
            Ai[9] = 1.0;
            Ai[12] = 1.0;
            Ai[14] = ux;
        } else {
            const double raw = 1.0 - k * e;
            const int clipped = raw < kin_min;
            const double denom = npmax(raw, kin_min);
            const double sdot = (ux * cos_p - uy * sin_p) / denom;
            f[2] = r - k * sdot;
            f[3] = ux * sin_p + uy * cos_p;
            Ai[8] = k * sin_p / denom;
            Ai[9] = 1.0;
            Ai[10] = k * (ux * sin_p + uy * cos_p) / denom;
            Ai[11] = clipped ? 0.0 : -(k * k) * sdot / denom;
            Ai[12] = cos_p;
            Ai[14] = ux * cos_p - uy * sin_p;
        }
        for (int row = 0; row < 4; row++) {
            const double *Ar = Ai + 4 * row;
            /* in the order numpy's einsum sums four terms (two lanes: entries 0 + 2, then 1 + 3) */
            double ax = (Ar[0] * uy + Ar[2] * dpsi) + (Ar[1] * r + Ar[3] * e);
            c[4 * i + row] = f[row] - ax - Bi[row] * d;
        }
        alpha_f0[i] = alpha_f + d - (daf0 * uy + daf1 * r);
        ja_f[2 * i] = daf0;
        ja_f[2 * i + 1] = daf1;
        band_f[i] = band;
        alpha_r_peak[i] = atan(3.0 * mu * fzr / cr_par);
    }
}

/*
 * A plan re-sampled at times tau (Predictor.shift): x (nt, 4) and s (nt) at tau (n_tau), delta
 * (nt - 1, the node times t[:-1]) at tau[:-1]. Out: x_out (n_tau, 4), delta_out (n_tau - 1),
 * s_out (n_tau).
 */
static void interp_plan(long n_tau, const double *tau, long nt, const double *t, const double *x, const double *delta,
                      const double *s, double *x_out, double *delta_out, double *s_out)
{
    interp_columns(n_tau, tau, nt, t, x, 4, 4, x_out, 4);
    interp_columns(n_tau - 1, tau, nt - 1, t, delta, 1, 1, delta_out, 1);
    interp_columns(n_tau, tau, nt, t, s, 1, 1, s_out, 1);
}

/*
 * The dynamics and cost blocks of the tree QP (ContingencyQP.tree) from the discrete stages of
 * M trajectories of N stages. In: Phi (M, N, 4, 4), Bu, Bn, cd (M, N, 4), track (M, N+1) the
 * tracking weight of each node, qd2 (4) twice the tracking cost's diagonal. Out: A (M, N, nx, nx)
 * with Phi in its model-state block, c (M, N, nx), Bn_prev (M, N+1, 4) (Bn of the stage before
 * each node, 0 at the root). In and out: B (M, N, nx, nu) and H (M, N+1, nw, nw), the
 * assembler's constant parts on entry: B gains the steer column Phi Bn_prev + Bu (column 0),
 * H the tracking cost's FOH terms on the steer (column d).
 */
static void assemble_dynamics(long M, long N, long nx, long nu, long d, const double *Phi, const double *Bu,
                              const double *Bn, const double *cd, const double *track, const double *qd2, double *A,
                              double *B, double *c, double *H, double *Bn_prev)
{
    const long nw = nx + nu;
    for (long m = 0; m < M; m++) {
        double *bp = Bn_prev + m * (N + 1) * 4;
        for (int a = 0; a < 4; a++) bp[a] = 0.0;
        for (long k = 0; k < N; k++) {
            const long st = m * N + k;
            const double *P = Phi + 16 * st, *bu = Bu + 4 * st, *bn = Bn + 4 * st, *cc = cd + 4 * st;
            const double *prev = bp + 4 * k; /* Bn_(k-1) of node k */
            double *Ak = A + st * nx * nx, *Bk = B + st * nx * nu, *ck = c + st * nx;
            for (long q = 0; q < nx * nx; q++) Ak[q] = 0.0;
            for (int i = 0; i < 4; i++) {
                for (int j = 0; j < 4; j++) Ak[i * nx + j] = P[4 * i + j];
                const double *Pi = P + 4 * i;
                Bk[i * nu] = ((Pi[0] * prev[0] + Pi[2] * prev[2]) + (Pi[1] * prev[1] + Pi[3] * prev[3])) + bu[i];
                ck[i] = cc[i];
            }
            for (long i = 4; i < nx; i++) ck[i] = 0.0;
            for (int a = 0; a < 4; a++) bp[4 * (k + 1) + a] = bn[a];
            /* x^k = y_k + Bn_(k-1) delta^k at node k + 1: the tracking cost x'Qx adds Q Bn to the
             * (y, delta) entries and Bn'Q Bn to (delta, delta) */
            const double tr = track[m * (N + 1) + k + 1];
            double *Hk = H + (m * (N + 1) + k + 1) * nw * nw, qb[4];
            for (int a = 0; a < 4; a++) {
                qb[a] = tr * bn[a] * qd2[a];
                Hk[a * nw + d] += qb[a];
                Hk[d * nw + a] += qb[a];
            }
            Hk[d * nw + d] += (qb[0] * bn[0] + qb[2] * bn[2]) + (qb[1] * bn[1] + qb[3] * bn[3]);
        }
    }
}

/* ------------------------------------------------------------------ Python interface */

int cmpc_discretize(long n, long N, const double *A, const double *B, const double *c, const double *dt,
                    const unsigned char *foh, double *out); /* _expm.c */

/* linearize(x, delta, ux, kappa, mu, fx, prm, out, flags): see the kernel above. */
static PyObject *py_linearize(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Buffers b;
    if (nargs != 9) {
        PyErr_SetString(PyExc_TypeError, "linearize(x, delta, ux, kappa, mu, fx, prm, out, flags)");
        return NULL;
    }
    int flags = (int)PyLong_AsLong(args[8]);
    if (flags == -1 && PyErr_Occurred()) return NULL;
    if (acquire(&b, args, nargs, "dddddddD", "linearize") < 0) return NULL;
    Py_ssize_t n = items(&b, 1);
    static const char *names[] = {"x", "delta", "ux", "kappa", "mu", "fx", "prm", "out"};
    const Py_ssize_t want[] = {4 * n, n, n, n, n, n, P_COUNT, 29 * n};
    if (check_sizes(&b, "linearize", names, want, 8) < 0) return NULL;
    linearize(n, dbl(&b, 0), dbl(&b, 1), dbl(&b, 2), dbl(&b, 3), dbl(&b, 4), dbl(&b, 5), dbl(&b, 6), flags,
              dbl(&b, 7));
    release(&b);
    Py_RETURN_NONE;
}

/* interp_plan(tau, t, x, delta, s, x_out, delta_out, s_out) */
static PyObject *py_interp_plan(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Buffers b;
    if (nargs != 8) {
        PyErr_SetString(PyExc_TypeError, "interp_plan(tau, t, x, delta, s, x_out, delta_out, s_out)");
        return NULL;
    }
    if (acquire(&b, args, nargs, "dddddDDD", "interp_plan") < 0) return NULL;
    Py_ssize_t m = items(&b, 0), nt = items(&b, 1);
    if (m < 1 || nt < 2) return size_error(&b, "interp_plan", m < 1 ? "tau" : "t", m < 1 ? m : nt, 2);
    static const char *names[] = {"tau", "t", "x", "delta", "s", "x_out", "delta_out", "s_out"};
    const Py_ssize_t want[] = {m, nt, 4 * nt, nt - 1, nt, 4 * m, m - 1, m};
    if (check_sizes(&b, "interp_plan", names, want, 8) < 0) return NULL; /* tau and t hold by construction */
    interp_plan(m, dbl(&b, 0), nt, dbl(&b, 1), dbl(&b, 2), dbl(&b, 3), dbl(&b, 4), dbl(&b, 5), dbl(&b, 6),
                dbl(&b, 7));
    release(&b);
    Py_RETURN_NONE;
}

/* discretize(A, B, c, dt, foh, out) -> int: 0, or cmpc_expm_batched's codes (1 NaN/inf, 2 overflow) */
static PyObject *py_discretize(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Buffers b;
    if (nargs != 6) {
        PyErr_SetString(PyExc_TypeError, "discretize(A, B, c, dt, foh, out)");
        return NULL;
    }
    if (acquire(&b, args, nargs, "ddddbD", "discretize") < 0) return NULL;
    Py_ssize_t n = items(&b, 1) / 4, N = items(&b, 3);
    if (N < 1 || n % N) return size_error(&b, "discretize", "B / 4 (stages)", n, N);
    static const char *names[] = {"A", "B", "c", "dt", "foh", "out"};
    const Py_ssize_t want[] = {16 * n, 4 * n, 4 * n, N, N, 28 * n};
    if (check_sizes(&b, "discretize", names, want, 6) < 0) return NULL;
    int code = cmpc_discretize(n, N, dbl(&b, 0), dbl(&b, 1), dbl(&b, 2), dbl(&b, 3),
                               (const unsigned char *)b.view[4].buf, dbl(&b, 5));
    release(&b);
    return PyLong_FromLong(code);
}

/* assemble_dynamics(Phi, Bu, Bn, cd, track, qd2, A, B, c, H, Bn_prev, d): see the kernel above;
 * the sizes M, N, nx, nu from the arrays' numbers of entries and d < nx + nu. */
static PyObject *py_assemble_dynamics(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Buffers b;
    if (nargs != 12) {
        PyErr_SetString(PyExc_TypeError, "assemble_dynamics(Phi, Bu, Bn, cd, track, qd2, A, B, c, H, Bn_prev, d)");
        return NULL;
    }
    long d = PyLong_AsLong(args[11]);
    if (d == -1 && PyErr_Occurred()) return NULL;
    if (acquire(&b, args, nargs, "ddddddDDDDD", "assemble_dynamics") < 0) return NULL;
    Py_ssize_t mn = items(&b, 1) / 4, mn1 = items(&b, 4); /* M N stages, M (N + 1) nodes */
    Py_ssize_t M = mn1 - mn, N = M > 0 ? mn / M : 0;
    Py_ssize_t nx = 0, nu = 0;
    if (M < 1 || N < 1 || M * N != mn) return size_error(&b, "assemble_dynamics", "track", mn1, mn + 1);
    nx = (Py_ssize_t)llround(sqrt((double)(items(&b, 6) / mn)));
    if (nx < 4 || nx * nx * mn != items(&b, 6)) return size_error(&b, "assemble_dynamics", "A", items(&b, 6), 25 * mn);
    nu = items(&b, 7) / (nx * mn);
    static const char *names[] = {"Phi", "Bu", "Bn", "cd", "track", "qd2", "A", "B", "c", "H", "Bn_prev"};
    const Py_ssize_t want[] = {16 * mn, 4 * mn, 4 * mn, 4 * mn, mn1, 4, nx * nx * mn, nx * nu * mn, nx * mn,
                               (nx + nu) * (nx + nu) * mn1, 4 * mn1};
    if (check_sizes(&b, "assemble_dynamics", names, want, 11) < 0) return NULL;
    if (nu < 1 || d < 4 || d >= nx + nu) {
        release(&b);
        PyErr_Format(PyExc_ValueError, "assemble_dynamics: steer column %ld outside the stage (nx %zd, nu %zd)", d, nx, nu);
        return NULL;
    }
    assemble_dynamics(M, N, nx, nu, d, dbl(&b, 0), dbl(&b, 1), dbl(&b, 2), dbl(&b, 3), dbl(&b, 4), dbl(&b, 5),
                      dbl(&b, 6), dbl(&b, 7), dbl(&b, 8), dbl(&b, 9), dbl(&b, 10));
    release(&b);
    Py_RETURN_NONE;
}

/* ------------------------------------------------------------------ the rows of a RowKind */

/* A coefficient or bound of a row kind at (trajectory m, node k): a number, an (n,) array or an
 * (M, >= n) array (any strides: numpy's views and slices are read in place). */
typedef struct {
    const char *buf;
    Py_ssize_t s0, s1; /* byte strides over m and k (0 where broadcast) */
    double scalar;
    int is_view; /* a buffer is held (release it) */
    Py_buffer view;
} Value;

static inline double at(const Value *v, long m, long k)
{
    return *(const double *)(v->buf + m * v->s0 + k * v->s1);
}

static void value_release(Value *v)
{
    if (v->is_view) PyBuffer_Release(&v->view);
    v->is_view = 0;
}

/* Read obj as a Value for M trajectories and n nodes; -1 with an exception set. */
static int value_of(PyObject *obj, long M, long n, const char *what, Value *v)
{
    v->is_view = 0;
    if (PyFloat_Check(obj) || PyLong_Check(obj)) {
        v->scalar = PyFloat_AsDouble(obj);
        if (v->scalar == -1.0 && PyErr_Occurred()) return -1;
        v->buf = (const char *)&v->scalar;
        v->s0 = v->s1 = 0;
        return 0;
    }
    if (PyObject_GetBuffer(obj, &v->view, PyBUF_STRIDES | PyBUF_FORMAT) < 0) return -1;
    v->is_view = 1;
    const char *f = v->view.format ? v->view.format : "B";
    if (*f == '<' || *f == '=' || *f == '@') f++;
    int nd = v->view.ndim;
    if (v->view.itemsize != 8 || f[0] != 'd' || f[1] != 0 || nd > 2) {
        PyErr_Format(PyExc_TypeError, "write_rows: %s must be a number or a float64 array of at most 2 dimensions", what);
        value_release(v);
        return -1;
    }
    v->buf = (const char *)v->view.buf;
    if (nd == 0) {
        v->s0 = v->s1 = 0;
    } else if (nd == 1 && v->view.shape[0] >= n) {
        v->s0 = 0;
        v->s1 = v->view.strides[0];
    } else if (nd == 2 && v->view.shape[0] == M && v->view.shape[1] >= n) {
        v->s0 = v->view.strides[0];
        v->s1 = v->view.strides[1];
    } else {
        PyErr_Format(PyExc_ValueError, "write_rows: %s has shape (%zd%s%zd), expected (%ld, >= %ld), (>= %ld,) or ()",
                     what, nd > 0 ? v->view.shape[0] : 0, nd == 2 ? ", " : "", nd == 2 ? v->view.shape[1] : 0, M, n, n);
        value_release(v);
        return -1;
    }
    return 0;
}

#define MAX_TERMS 16
enum { TERM_STATE = 0, TERM_DELTA_END = 1, TERM_PLAIN = 2 };

/*
 * write_rows(C, lo, hi, Bn_prev, foh, d, dprev, n, r0, r1, terms, scale, lo_val, hi_val, slack, ref)
 *
 * ContingencyQP._write in one call: one row kind's coefficients and bounds at nodes 1..n of every
 * trajectory, in the numpy code's order of operations (so to the bit). C (M, N+1, nc, nw), lo,
 * hi (M, N+1, nc), Bn_prev (M, N+1, 4), foh (N) uint8; d, dprev the steer columns; r0 the
 * kind's first row, r1 its second (the lower side of a soft row) or -1; terms a tuple of
 * (column, code, value), code 0 for a model-state entry (its FOH substitution goes to column d),
 * 1 for delta_end, 2 for any other column; scale, lo_val, hi_val, ref None or values; slack the
 * slack's column or -1 (a hard row).
 */
static PyObject *py_write_rows(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 16) {
        PyErr_SetString(PyExc_TypeError, "write_rows(C, lo, hi, Bn_prev, foh, d, dprev, n, r0, r1, terms, scale, "
                                         "lo_val, hi_val, slack, ref)");
        return NULL;
    }
    long iv[6];
    for (int i = 0; i < 6; i++) {
        iv[i] = PyLong_AsLong(args[i < 5 ? 5 + i : 14]);
        if (iv[i] == -1 && PyErr_Occurred()) return NULL;
    }
    const long d = iv[0], dprev = iv[1], n = iv[2], r0 = iv[3], r1 = iv[4], slack = iv[5];
    Buffers b;
    if (acquire(&b, args, 5, "DDDdb", "write_rows") < 0) return NULL;
    PyObject *result = NULL;
    Value vals[MAX_TERMS + 4];
    int nv = 0;
    /* sizes: N from foh, M from Bn_prev, nc and nw from C and lo */
    Py_ssize_t N = items(&b, 4), nn = N + 1;
    Py_ssize_t M = N > 0 ? items(&b, 3) / (4 * nn) : 0;
    Py_ssize_t nc = M > 0 ? items(&b, 1) / (M * nn) : 0;
    Py_ssize_t nw = nc > 0 ? items(&b, 0) / (M * nn * nc) : 0;
    if (M < 1 || 4 * nn * M != items(&b, 3) || nc < 1 || M * nn * nc != items(&b, 1) || items(&b, 2) != items(&b, 1)
        || nw < 1 || M * nn * nc * nw != items(&b, 0)) {
        PyErr_SetString(PyExc_ValueError, "write_rows: C, lo, hi, Bn_prev and foh do not have the shapes of one tree QP");
        goto done;
    }
    if (n < 1 || n > N || r0 < 0 || r0 >= nc || r1 >= nc || r1 < -1 || d < 0 || d >= nw || dprev < 0 || dprev >= nw
        || slack < -1 || slack >= nw) {
        PyErr_SetString(PyExc_ValueError, "write_rows: a node count, row or column out of range");
        goto done;
    }
    PyObject *terms = args[10];
    if (!PyTuple_Check(terms) || PyTuple_GET_SIZE(terms) > MAX_TERMS) {
        PyErr_Format(PyExc_TypeError, "write_rows: terms must be a tuple of at most %d (column, code, value)", MAX_TERMS);
        goto done;
    }
    Py_ssize_t nt = PyTuple_GET_SIZE(terms);
    long col[MAX_TERMS], code[MAX_TERMS];
    for (Py_ssize_t i = 0; i < nt; i++) {
        PyObject *t = PyTuple_GET_ITEM(terms, i);
        if (!PyTuple_Check(t) || PyTuple_GET_SIZE(t) != 3) {
            PyErr_SetString(PyExc_TypeError, "write_rows: each term is a (column, code, value) tuple");
            goto done;
        }
        col[i] = PyLong_AsLong(PyTuple_GET_ITEM(t, 0));
        code[i] = PyLong_AsLong(PyTuple_GET_ITEM(t, 1));
        if (PyErr_Occurred()) goto done;
        if (col[i] < 0 || col[i] >= nw || code[i] < 0 || code[i] > 2 || (code[i] == TERM_STATE && col[i] >= 4)) {
            PyErr_SetString(PyExc_ValueError, "write_rows: a term's column or code is out of range");
            goto done;
        }
        if (value_of(PyTuple_GET_ITEM(t, 2), M, n, "a term's coefficient", &vals[nv]) < 0) goto done;
        nv++;
    }
    /* scale, lo, hi, ref: None or a value */
    const Value *opt[4] = {NULL, NULL, NULL, NULL};
    static const char *onames[4] = {"scale", "lo", "hi", "ref"};
    PyObject *oargs[4] = {args[11], args[12], args[13], args[15]};
    for (int i = 0; i < 4; i++) {
        if (oargs[i] == Py_None) continue;
        if (value_of(oargs[i], M, n, onames[i], &vals[nv]) < 0) goto done;
        opt[i] = &vals[nv++];
    }
    const Value *scale = opt[0], *lov = opt[1], *hiv = opt[2], *ref = opt[3];
    double *Cd = dbl(&b, 0), *lod = dbl(&b, 1), *hid = dbl(&b, 2);
    const double *Bnp = dbl(&b, 3);
    const unsigned char *foh = (const unsigned char *)b.view[4].buf;
    for (long m = 0; m < M; m++)
        for (long k = 0; k < n; k++) {
            long node = m * nn + k + 1;
            double *E = Cd + (node * nc + r0) * nw;
            const double *bn = Bnp + node * 4;
            const double sc = scale ? at(scale, m, k) : 1.0;
            double sub = 0.0;
            int has_sub = 0;
            for (Py_ssize_t i = 0; i < nt; i++) {
                const double a = at(&vals[i], m, k);
                if (code[i] == TERM_STATE) {
                    E[col[i]] = scale ? sc * a : a;
                    const double part = a * bn[col[i]];
                    sub = has_sub ? sub + part : part;
                    has_sub = 1;
                } else if (code[i] == TERM_DELTA_END) {
                    if (foh[k]) E[d] += a;
                    else E[dprev] += a;
                } else {
                    E[col[i]] += a;
                }
            }
            if (has_sub) E[d] += scale ? sc * sub : sub;
            double *lo_n = lod + node * nc, *hi_n = hid + node * nc;
            if (slack < 0) {
                if (lov) lo_n[r0] = at(lov, m, k);
                if (hiv) hi_n[r0] = at(hiv, m, k);
                continue;
            }
            int r = 0;
            if (hiv) {
                hi_n[r0] = at(hiv, m, k);
                r = 1;
            }
            long rows[2] = {r0, r1};
            if (lov) {
                /* the lower side: -expr - sigma <= -lo (0 - a: a zero coefficient stays +0) */
                double *Elow = r ? Cd + (node * nc + r1) * nw : E;
                for (long q = 0; q < nw; q++) Elow[q] = 0.0 - E[q];
                hi_n[rows[r]] = -at(lov, m, k);
            }
            const double rv = ref ? -at(ref, m, k) : -1.0;
            int nrows = (hiv != NULL) + (lov != NULL);
            for (int q = 0; q < nrows; q++) Cd[(node * nc + rows[q]) * nw + slack] = rv;
        }
    Py_INCREF(Py_None);
    result = Py_None;
done:
    for (int i = 0; i < nv; i++) value_release(&vals[i]);
    release(&b);
    return result;
}

/* slack_prices(h, corridor, b_stab, b_env, b_steer, tw, rel, prm): the relative slack prices of
 * cmpc.mpc.slack_prices.RelativeSlackPrices._relative_prices written into h (M, N+1, nw) in place,
 * the same operations in the same order: at node k+1 of each trajectory m with rel[m],
 *   unit = q_e corridor^2 (x tw[m]),  price_s = max(f_s unit, fp_s b_s (x tw[m]))  (the floor: if on),
 * and at the first k_paper nodes the stability slack's w_stab b_stab (x tw[m]). corridor and the
 * b_s (M, N); tw (M) (read if has_tw); rel (M) bool; prm: q_e, f_stab, f_env, f_steer, floor_on,
 * fp_stab, fp_env, fp_steer, w_stab, k_paper, has_tw, and the three slack columns of h. */
static PyObject *py_slack_prices(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Buffers b;
    if (nargs != 8) {
        PyErr_SetString(PyExc_TypeError, "slack_prices(h, corridor, b_stab, b_env, b_steer, tw, rel, prm)");
        return NULL;
    }
    /* h (written), corridor, the three bounds, tw, rel (bool), prm */
    if (acquire(&b, args, nargs, "Ddddddbd", "slack_prices") < 0) return NULL;
    Py_ssize_t M = items(&b, 5);
    Py_ssize_t N = M > 0 ? items(&b, 1) / M : 0;
    if (items(&b, 7) != 14) return size_error(&b, "slack_prices", "prm", items(&b, 7), 14);
    if (M < 1 || N < 1 || items(&b, 1) != M * N) return size_error(&b, "slack_prices", "corridor", items(&b, 1), M * N);
    if (items(&b, 0) % (M * (N + 1)) || items(&b, 0) == 0)
        return size_error(&b, "slack_prices", "h (a multiple of M (N+1))", items(&b, 0), M * (N + 1));
    for (int i = 2; i <= 4; i++)
        if (items(&b, i) != M * N) return size_error(&b, "slack_prices", "a slack bound", items(&b, i), M * N);
    if (items(&b, 6) != M) return size_error(&b, "slack_prices", "rel", items(&b, 6), M);
    Py_ssize_t nw = items(&b, 0) / (M * (N + 1));
    const double *prm = dbl(&b, 7);
    const double q_e = prm[0], f[3] = {prm[1], prm[2], prm[3]}, fp[3] = {prm[5], prm[6], prm[7]}, w_stab = prm[8];
    const int floor_on = prm[4] != 0.0, has_tw = prm[10] != 0.0;
    const double kp = prm[9];
    long col[3];
    int bad = !(kp >= 0.0 && kp <= (double)N);
    for (int s = 0; s < 3; s++) {
        double cv = prm[11 + s];
        bad |= !(cv >= 0.0 && cv < (double)nw);
        col[s] = bad ? 0 : (long)cv;
    }
    if (bad) {
        release(&b);
        PyErr_SetString(PyExc_ValueError, "slack_prices: k_paper or a slack column out of range");
        return NULL;
    }
    const long k_paper = (long)kp;
    double *h = dbl(&b, 0);
    const double *corr = dbl(&b, 1), *bs[3] = {dbl(&b, 2), dbl(&b, 3), dbl(&b, 4)}, *tw = dbl(&b, 5);
    const unsigned char *rel = (const unsigned char *)b.view[6].buf;
    for (Py_ssize_t m = 0; m < M; m++) {
        if (!rel[m]) continue;
        for (Py_ssize_t k = 0; k < N; k++) {
            const Py_ssize_t e = m * N + k;
            const double c = corr[e];
            double unit = q_e * (c * c);
            if (has_tw) unit = unit * tw[m];
            double *hk = h + (m * (N + 1) + k + 1) * nw;
            for (int s = 0; s < 3; s++) {
                double p = f[s] * unit;
                if (floor_on) {
                    double fl = fp[s] * bs[s][e];
                    if (has_tw) fl = fl * tw[m];
                    p = npmax(p, fl); /* np.maximum (_fiala.h) */
                }
                hk[col[s]] = p;
            }
            if (k < k_paper) {
                double p = w_stab * bs[0][e];
                if (has_tw) p = p * tw[m];
                hk[col[0]] = p;
            }
        }
    }
    release(&b);
    Py_RETURN_NONE;
}

static PyMethodDef step_methods[] = {
    {"linearize", (PyCFunction)(void (*)(void))py_linearize, METH_FASTCALL,
     "linearize(x, delta, ux, kappa, mu, fx, prm, out, flags): the stage linearization into out (29 n)."},
    {"interp_plan", (PyCFunction)(void (*)(void))py_interp_plan, METH_FASTCALL,
     "interp_plan(tau, t, x, delta, s, x_out, delta_out, s_out): np.interp of a plan at tau."},
    {"discretize", (PyCFunction)(void (*)(void))py_discretize, METH_FASTCALL,
     "discretize(A, B, c, dt, foh, out) -> code: the ZOH/FOH discretization into out (28 n)."},
    {"write_rows", (PyCFunction)(void (*)(void))py_write_rows, METH_FASTCALL,
     "write_rows(C, lo, hi, Bn_prev, foh, d, dprev, n, r0, r1, terms, scale, lo_val, hi_val, slack, ref): one row kind."},
    {"slack_prices", (PyCFunction)(void (*)(void))py_slack_prices, METH_FASTCALL,
     "slack_prices(h, corridor, b_stab, b_env, b_steer, tw, rel, prm): the relative slack prices into h."},
    {"assemble_dynamics", (PyCFunction)(void (*)(void))py_assemble_dynamics, METH_FASTCALL,
     "assemble_dynamics(Phi, Bu, Bn, cd, track, qd2, A, B, c, H, Bn_prev, d): the tree QP's dynamics and costs."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef step_module = {PyModuleDef_HEAD_INIT, "_step", NULL, -1, step_methods,
                                            NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__step(void) { return PyModule_Create(&step_module); }
