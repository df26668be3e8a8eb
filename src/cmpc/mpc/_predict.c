/*
 * C kernels of the per-step prediction: the stage linearization of cmpc/mpc/ltv.py and the
 * plan interpolation of cmpc/mpc/prediction.py (Predictor.shift).
 *
 * Both run on arrays of 50-200 entries every control step; in numpy each is a few dozen array
 * operations whose per-call overhead is most of their time. Here the same arithmetic runs in
 * one pass. The expressions follow the numpy code term for term and in the same order, so the
 * two agree to the last few ulps (transcendental functions may differ from numpy's SIMD ones);
 * tests/test_step_kernels.py holds them within 1e-12 on closed-loop stage data. NaN propagates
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

/* np.maximum and np.minimum: NaN if either argument is NaN */
static inline double npmax(double a, double b) { return (a >= b || a != a) ? a : b; }
static inline double npmin(double a, double b) { return (a <= b || a != a) ? a : b; }
static inline double npsign(double a) { return a > 0.0 ? 1.0 : (a < 0.0 ? -1.0 : (a == 0.0 ? 0.0 : a)); }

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
 * np.interp(x, xp, fp) for ncol columns of fp at once (fp (nxp, ncol), row-major, or a column
 * of a wider array: stride = its row length), out (nx, ncol) with row stride ncol. xp increasing,
 * nxp >= 1; the same formula as numpy's (slope from the left node, the right node's
 * formula where that gives NaN, the node's value where x equals it).
 */
static void interp_columns(long nx, const double *xv, long nxp, const double *xp, const double *fp, long stride,
                           int ncol, double *out)
{
    long j = 0;
    for (long i = 0; i < nx; i++) {
        const double xi = xv[i];
        double *oi = out + (long)ncol * i;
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

/*
 * A plan re-sampled at times tau (Predictor.shift): x (nt, 4) and s (nt) at tau (n_tau), delta
 * (nt - 1, the node times t[:-1]) at tau[:-1]. Out: x_out (n_tau, 4), delta_out (n_tau - 1),
 * s_out (n_tau).
 */
static void interp_plan(long n_tau, const double *tau, long nt, const double *t, const double *x, const double *delta,
                      const double *s, double *x_out, double *delta_out, double *s_out)
{
    interp_columns(n_tau, tau, nt, t, x, 4, 4, x_out);
    interp_columns(n_tau - 1, tau, nt - 1, t, delta, 1, 1, delta_out);
    interp_columns(n_tau, tau, nt, t, s, 1, 1, s_out);
}

/* ------------------------------------------------------------------ Python interface */

int cmpc_discretize(long n, long N, const double *A, const double *B, const double *c, const double *dt,
                    const unsigned char *foh, double *out); /* _expm.c */

#define MAX_ARGS 12

/* The buffers of a call: each argument a C-contiguous buffer of doubles (bytes for "B" in the
 * format string), writable where the format letter is upper case ("d": read, "D": written). */
typedef struct {
    Py_buffer view[MAX_ARGS];
    int count;
} Buffers;

static void release(Buffers *b)
{
    for (int i = 0; i < b->count; i++) PyBuffer_Release(&b->view[i]);
    b->count = 0;
}

/* Acquire args[0..] by fmt ("d" / "D": float64, "b": uint8 or bool); -1 with an exception set. */
static int acquire(Buffers *b, PyObject *const *args, Py_ssize_t nargs, const char *fmt, const char *fname)
{
    Py_ssize_t want = (Py_ssize_t)strlen(fmt);
    b->count = 0;
    if (nargs < want) {
        PyErr_Format(PyExc_TypeError, "%s: expected %zd arrays, got %zd arguments", fname, want, nargs);
        return -1;
    }
    for (Py_ssize_t i = 0; i < want; i++) {
        int write = fmt[i] == 'D';
        int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (write ? PyBUF_WRITABLE : 0);
        if (PyObject_GetBuffer(args[i], &b->view[i], flags) < 0) {
            release(b);
            return -1;
        }
        b->count++;
        const char *f = b->view[i].format ? b->view[i].format : "B";
        if (*f == '<' || *f == '=' || *f == '@') f++;
        int ok = (fmt[i] == 'b') ? (b->view[i].itemsize == 1 && (f[0] == '?' || f[0] == 'B') && f[1] == 0)
                                 : (b->view[i].itemsize == 8 && f[0] == 'd' && f[1] == 0);
        if (!ok) {
            PyErr_Format(PyExc_TypeError, "%s: argument %zd must be a contiguous %s array, got format '%s'", fname,
                         i, fmt[i] == 'b' ? "bool or uint8" : "float64", f);
            release(b);
            return -1;
        }
    }
    return 0;
}

static Py_ssize_t items(const Buffers *b, int i) { return b->view[i].len / b->view[i].itemsize; }
static double *dbl(const Buffers *b, int i) { return (double *)b->view[i].buf; }

static PyObject *size_error(Buffers *b, const char *fname, const char *what, Py_ssize_t got, Py_ssize_t want)
{
    release(b);
    PyErr_Format(PyExc_ValueError, "%s: %s has %zd entries, expected %zd", fname, what, got, want);
    return NULL;
}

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
    for (int i = 0; i < 8; i++)
        if (items(&b, i) != want[i]) return size_error(&b, "linearize", names[i], items(&b, i), want[i]);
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
    for (int i = 2; i < 8; i++)
        if (items(&b, i) != want[i]) return size_error(&b, "interp_plan", names[i], items(&b, i), want[i]);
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
    for (int i = 0; i < 6; i++)
        if (items(&b, i) != want[i]) return size_error(&b, "discretize", names[i], items(&b, i), want[i]);
    int code = cmpc_discretize(n, N, dbl(&b, 0), dbl(&b, 1), dbl(&b, 2), dbl(&b, 3),
                               (const unsigned char *)b.view[4].buf, dbl(&b, 5));
    release(&b);
    return PyLong_FromLong(code);
}

static PyMethodDef predict_methods[] = {
    {"linearize", (PyCFunction)(void (*)(void))py_linearize, METH_FASTCALL,
     "linearize(x, delta, ux, kappa, mu, fx, prm, out, flags): the stage linearization into out (29 n)."},
    {"interp_plan", (PyCFunction)(void (*)(void))py_interp_plan, METH_FASTCALL,
     "interp_plan(tau, t, x, delta, s, x_out, delta_out, s_out): np.interp of a plan at tau."},
    {"discretize", (PyCFunction)(void (*)(void))py_discretize, METH_FASTCALL,
     "discretize(A, B, c, dt, foh, out) -> code: the ZOH/FOH discretization into out (28 n)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef predict_module = {PyModuleDef_HEAD_INIT, "_predict", NULL, -1, predict_methods,
                                            NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__predict(void) { return PyModule_Create(&predict_module); }
