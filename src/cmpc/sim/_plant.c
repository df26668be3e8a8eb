/*
 * The plant's integration step in C: one classical RK4 step of cmpc/sim/plant.py (Plant.step)
 * with the friction and the axle forces held, the path curvature looked up at every RK4 stage.
 *
 * A closed loop spends most of its time in the plant: ten 2 ms steps per 20 ms control step,
 * four evaluations of the vehicle's derivative each, and in numpy every evaluation is some fifty
 * calls on scalars (the Fiala tires, the slip angles, the kinematics). Here one call does the
 * whole step. The expressions follow physics/vehicle.py (derivatives_axles), sim/plant.py
 * (derivatives_split) and physics/tire.py (fiala) term for term and in the same order, so the two
 * agree to the last few ulps (a transcendental function may differ from numpy's SIMD one);
 * tests/test_plant_kernel.py holds them together. NaN propagates as in numpy (np.maximum).
 * Built without floating-point contraction (setup.py), so no product is fused into a sum.
 */
#define PY_SSIZE_T_CLEAN
#include <math.h>

#include <Python.h>

#include "../mpc/_buffers.h"
#include "../mpc/_fiala.h"

/* Parameters of rk4, in this order (plant.py packs them). */
enum {
    Q_A, Q_B, Q_MASS, Q_IZ, Q_CF, Q_CR,
    Q_FZF, Q_FZR,       /* static normal loads m g b / L and m g a / L */
    Q_HCG, Q_L,         /* CG height and wheelbase, for the load transfer */
    Q_DRAG, Q_ROLL,     /* drag coefficient and rolling resistance */
    Q_RATIO,            /* sliding / peak friction of the Fiala model */
    Q_SLIP_MIN,         /* SLIP_MIN_SPEED */
    Q_KIN_MIN,          /* KINEMATIC_MIN_DENOM */
    Q_MIN_CAP,          /* the tire's smallest lateral capacity treated as nonzero */
    Q_COUNT
};
/* Inputs of one step, in this order. */
enum { U_DELTA, U_FXF, U_FXR, U_MUF, U_MUR, U_DT, U_COUNT };
#define FLAG_FRICTION_CIRCLE 1
#define FLAG_SMALL_ANGLE 2
#define FLAG_WEIGHT_TRANSFER 4

typedef struct {
    const double *prm, *u, *knots, *k0, *sig, *s0;
    Py_ssize_t nk;
    int flags;
} Model;

/* physics/tire.py fiala, for one tire */
static double fiala(double alpha, double mu, double fz, double c, double mu_s, double fx, double min_cap)
{
    double peak = mu * fz;
    double cap = sqrt(npmax(peak * peak - fx * fx, 0.0));
    double ratio = (mu != 0.0) ? mu_s / mu : 1.0;
    double safe = npmax(cap, min_cap);
    double t = tan(npmin(npmax(alpha, -1.5), 1.5));
    double alpha_sl = atan(3.0 * cap / c);
    double k2 = 2.0 - ratio;
    double k3 = 1.0 - 2.0 * ratio / 3.0;
    double linear = -c * t + c * c / (3.0 * safe) * k2 * fabs(t) * t - pow(c, 3.0) / (9.0 * (safe * safe)) * k3 * (t * t * t);
    double sliding = -ratio * cap * npsign(alpha);
    double force = fabs(alpha) < alpha_sl ? linear : sliding;
    return cap > min_cap ? force : 0.0;
}

/* physics/path.py Path.curvature: searchsorted(knots, s, "right"), then the piece's linear law */
static double curvature(const Model *md, double s)
{
    Py_ssize_t lo = 0, hi = md->nk;
    while (lo < hi) {
        Py_ssize_t mid = lo + (hi - lo) / 2;
        if (!(s < md->knots[mid])) lo = mid + 1; /* NaN sorts last, as in numpy */
        else hi = mid;
    }
    return md->k0[lo] + md->sig[lo] * (s - md->s0[lo]);
}

/* d/dt of [s, e, dpsi, ux, uy, r] (derivatives_axles without the friction circle, derivatives_split with it) */
static void derivative(const Model *md, const double *y, double *d)
{
    const double *p = md->prm, *u = md->u;
    const int circle = (md->flags & FLAG_FRICTION_CIRCLE) != 0;
    const double e = y[1], dpsi = y[2], ux = y[3], uy = y[4], r = y[5];
    const double a = p[Q_A], b = p[Q_B];
    const double fx = circle ? u[U_FXF] + u[U_FXR] : u[U_FXF];
    double ux_safe = npmax(ux, p[Q_SLIP_MIN]);
    double alpha_f = atan((uy + a * r) / ux_safe) - u[U_DELTA];
    double alpha_r = atan((uy - b * r) / ux_safe);
    double fzf = p[Q_FZF], fzr = p[Q_FZR];
    if (md->flags & FLAG_WEIGHT_TRANSFER) {
        double shift = p[Q_HCG] * fx / p[Q_L];
        fzf = fzf - shift;
        fzr = fzr + shift;
    }
    double ratio = p[Q_RATIO];
    double fyf = fiala(alpha_f, u[U_MUF], fzf, p[Q_CF], u[U_MUF] * ratio, circle ? u[U_FXF] : 0.0, p[Q_MIN_CAP]);
    double fyr = fiala(alpha_r, u[U_MUR], fzr, p[Q_CR], u[U_MUR] * ratio, circle ? u[U_FXR] : 0.0, p[Q_MIN_CAP]);
    double kappa = curvature(md, y[0]);
    double ds, de, ddpsi;
    if (md->flags & FLAG_SMALL_ANGLE) {
        ds = ux - uy * dpsi;
        de = uy + ux * dpsi;
        ddpsi = r - kappa * ux;
    } else {
        double denom = npmax(1.0 - kappa * e, p[Q_KIN_MIN]);
        ds = (ux * cos(dpsi) - uy * sin(dpsi)) / denom;
        de = ux * sin(dpsi) + uy * cos(dpsi);
        ddpsi = r - kappa * ds;
    }
    double resist = p[Q_DRAG] * ux * fabs(ux) + p[Q_ROLL] * tanh(ux / 0.1);
    d[0] = ds;
    d[1] = de;
    d[2] = ddpsi;
    d[3] = (fx - resist) / p[Q_MASS] + r * uy;
    d[4] = (fyf + fyr) / p[Q_MASS] - r * ux;
    d[5] = (a * fyf - b * fyr) / p[Q_IZ];
}

/* Plant.step's RK4: out[0:6] the state after dt, out[6:12] the first stage's derivative */
static void rk4(const Model *md, const double *y0, double *out)
{
    const double h = md->u[U_DT];
    double k1[6], k2[6], k3[6], k4[6], y[6];
    derivative(md, y0, k1);
    for (int i = 0; i < 6; i++) y[i] = y0[i] + 0.5 * h * k1[i];
    derivative(md, y, k2);
    for (int i = 0; i < 6; i++) y[i] = y0[i] + 0.5 * h * k2[i];
    derivative(md, y, k3);
    for (int i = 0; i < 6; i++) y[i] = y0[i] + h * k3[i];
    derivative(md, y, k4);
    for (int i = 0; i < 6; i++) {
        out[i] = y0[i] + (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        out[6 + i] = k1[i];
    }
}

/* rk4(y0, u, prm, knots, k0, sig, s0, out, flags) */
static PyObject *py_rk4(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Buffers b;
    if (nargs != 9) {
        PyErr_SetString(PyExc_TypeError, "rk4(y0, u, prm, knots, k0, sig, s0, out, flags)");
        return NULL;
    }
    int flags = (int)PyLong_AsLong(args[8]);
    if (flags == -1 && PyErr_Occurred()) return NULL;
    if (acquire(&b, args, nargs, "dddddddD", "rk4") < 0) return NULL;
    Py_ssize_t nk = items(&b, 3);
    if (nk < 1) return size_error(&b, "rk4", "knots", nk, 1);
    static const char *names[] = {"y0", "u", "prm", "knots", "k0", "sig", "s0", "out"};
    const Py_ssize_t want[] = {6, U_COUNT, Q_COUNT, nk, nk + 1, nk + 1, nk + 1, 12};
    if (check_sizes(&b, "rk4", names, want, 8) < 0) return NULL;
    Model md = {dbl(&b, 2), dbl(&b, 1), dbl(&b, 3), dbl(&b, 4), dbl(&b, 5), dbl(&b, 6), nk, flags};
    rk4(&md, dbl(&b, 0), dbl(&b, 7));
    release(&b);
    Py_RETURN_NONE;
}

static PyMethodDef plant_methods[] = {
    {"rk4", (PyCFunction)(void (*)(void))py_rk4, METH_FASTCALL,
     "rk4(y0, u, prm, knots, k0, sig, s0, out, flags): one plant step into out (12: state, first derivative)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef plant_module = {PyModuleDef_HEAD_INIT, "_plant", NULL, -1, plant_methods,
                                          NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__plant(void) { return PyModule_Create(&plant_module); }
