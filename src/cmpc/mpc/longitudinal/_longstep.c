/*
 * C kernels of the longitudinal MPC's control step (cmpc/mpc/longitudinal/kernels.py):
 *
 * - stages: the linearization of every stage (model.py, linearize_long), the friction circle's
 *   coupling of the bands and the lateral forces in the stage's own force (predict.py,
 *   LongPredictor.stages: a second linearization at the chord's far end), and the zero-order-hold
 *   discretization (model.py, discretize_zoh: the exponential of the augmented 9 x 9 matrix);
 * - shift: a plan re-sampled at the shifted node times (predict.py, LongPredictor.shift);
 * - assemble: the tree QP's dynamics and rows of one step (qp.py, LongitudinalQP.tree), with the
 *   speed offset (qp.py, _offset_speed).
 *
 * In numpy each is a few hundred array operations on arrays of about 100 entries, and their
 * per-call overhead is most of the time; here the same arithmetic runs in one pass per stage.
 * The expressions follow the numpy code term for term and in the same order (sums of several
 * products in the order of numpy's einsum: for six terms two lanes, (t0 + t2 + t4) + (t1 + t3 +
 * t5); for the three of the front slip's, in order), so the two agree to the last few ulps; transcendental
 * functions of libm and numpy's may differ in the last ulp. tests/test_long_step_kernels.py holds
 * them to the numpy code within 1e-12 on closed-loop stage data. The exponential is the
 * algorithm of cmpc/mpc/expm.py and _expm.c (degree-18 Taylor polynomial, Paterson-Stockmeyer,
 * scaling and squaring); its products skip the blocks that are structurally zero in the
 * augmented matrix (rows 6-8, columns 0-5), which leaves every sum's terms and order as in the
 * full product (a product 0 * x added to a sum changes nothing), so it equals _expm.c's to the bit.
 *
 * The functions take numpy arrays (C-contiguous float64 buffers) and check their sizes.
 */
#define PY_SSIZE_T_CLEAN
#include <math.h>
#include <string.h>

#include <Python.h>

#include "../_buffers.h"
#include "../_expm_core.h"
#include "../_fiala.h"
#include "../_interp.h"


/* Parameters of the stage kernel, in this order (kernels.py packs them). */
enum {
    P_A, P_B, P_MASS, P_IZ, P_CF, P_CR, P_FZF, P_FZR,
    P_BAND_K,    /* 1 - (1 - band_fraction)^(1/3) */
    P_KIN_MIN,   /* KINEMATIC_MIN_DENOM */
    P_SLIP_MIN,  /* SLIP_MIN_SPEED */
    P_MIN_CAP,   /* the tire's smallest lateral capacity treated as nonzero */
    P_BRAKE_FRONT,
    P_DRAG, P_ROLLING, P_ROLL_SPEED,
    P_GRAVITY,
    P_COUNT
};
#define FLAG_COUPLING 1


/* numpy's einsum order of a sum of six products (two lanes). */
static inline double dot6(const double *a, const double *x)
{
    double even = a[0] * x[0] + a[2] * x[2] + a[4] * x[4];
    double odd = a[1] * x[1] + a[3] * x[3] + a[5] * x[5];
    return even + odd;
}

/* One stage's continuous model (linearize_long): A (36), B (12), c (6), alpha_f0, ja_f (3),
 * front band, rear peak slip. */
typedef struct {
    double A[36], B[12], c[6], f[6];
    double alpha_f0, ja[3], band, r_peak;
} Stage;

static void lin_stage(const double *x, double delta, double fx, double kappa, double ks, double mu, const double *p,
                      Stage *S)
{
    const double a = p[P_A], b = p[P_B], m = p[P_MASS], iz = p[P_IZ];
    const double uy = x[0], r = x[1], dpsi = x[2], e = x[3], ux = x[4];
    double *A = S->A, *B = S->B, *f = S->f;
    memset(A, 0, sizeof S->A);
    memset(B, 0, sizeof S->B);

    int floor_ = ux < p[P_SLIP_MIN];
    double ux_slip = npmax(ux, p[P_SLIP_MIN]);
    double zf = uy + a * r, zr = uy - b * r;
    double alpha_f = atan(zf / ux_slip) - delta;
    double alpha_r = atan(zr / ux_slip);
    double inv_f = 1.0 / (ux_slip * ux_slip + zf * zf), inv_r = 1.0 / (ux_slip * ux_slip + zr * zr);
    double jf = ux_slip * inv_f, jr = ux_slip * inv_r;
    double jf_ux = floor_ ? 0.0 : -zf * inv_f;
    double jr_ux = floor_ ? 0.0 : -zr * inv_r;

    double bf = p[P_BRAKE_FRONT];
    double brake = npmin(fx, 0.0);
    double fxf = npmax(fx, 0.0) + bf * brake, fxr = (1.0 - bf) * brake;
    double band_f, ac_f, fy0_f, cf, band_r, ac_r, fy0_r, cr;
    tangent(alpha_f, mu, p[P_FZF], p[P_CF], fxf, p[P_BAND_K], p[P_MIN_CAP], &band_f, &ac_f, &fy0_f, &cf);
    tangent(alpha_r, mu, p[P_FZR], p[P_CR], fxr, p[P_BAND_K], p[P_MIN_CAP], &band_r, &ac_r, &fy0_r, &cr);
    double fyf = fy0_f + cf * (alpha_f - ac_f), fyr = fy0_r + cr * (alpha_r - ac_r);
    const double daf[3] = {jf, a * jf, jf_ux}, dar[3] = {jr, -b * jr, jr_ux};
    const int cols[3] = {0, 1, 4};

    /* uy' = (Fyf + Fyr)/m - r ux */
    for (int q = 0; q < 3; q++) A[cols[q]] = (cf * daf[q] + cr * dar[q]) / m;
    A[1] -= ux;
    A[4] -= r;
    B[0] = -cf / m;
    f[0] = (fyf + fyr) / m - r * ux;
    /* r' = (a Fyf - b Fyr)/Iz */
    for (int q = 0; q < 3; q++) A[6 + cols[q]] = (a * cf * daf[q] - b * cr * dar[q]) / iz;
    B[2] = -a * cf / iz;
    f[1] = (a * fyf - b * fyr) / iz;
    /* kinematics */
    double cos_p = cos(dpsi), sin_p = sin(dpsi);
    double raw = 1.0 - kappa * e;
    int clipped = raw < p[P_KIN_MIN];
    double den = npmax(raw, p[P_KIN_MIN]);
    double num = ux * cos_p - uy * sin_p;
    double sdot = num / den;
    double ds[6];
    ds[0] = -sin_p / den;
    ds[1] = 0.0;
    ds[2] = -(ux * sin_p + uy * cos_p) / den;
    ds[3] = clipped ? 0.0 : sdot * kappa / den;
    ds[4] = cos_p / den;
    ds[5] = clipped ? 0.0 : sdot * e * ks / den;
    for (int q = 0; q < 6; q++) {
        A[30 + q] = ds[q];
        A[12 + q] = -kappa * ds[q];
    }
    f[5] = sdot;
    A[13] += 1.0;
    A[17] -= ks * sdot;
    f[2] = r - kappa * sdot;
    A[18] = cos_p;
    A[20] = ux * cos_p - uy * sin_p;
    A[22] = sin_p;
    f[3] = ux * sin_p + uy * cos_p;
    /* ux' = (fx - resistance)/m + r uy */
    double th = tanh(ux / p[P_ROLL_SPEED]);
    double resist = p[P_DRAG] * ux * fabs(ux) + p[P_ROLLING] * th;
    double dresist = 2.0 * p[P_DRAG] * fabs(ux) + p[P_ROLLING] * (1.0 - th * th) / p[P_ROLL_SPEED];
    A[24] = r;
    A[25] = uy;
    A[28] = -dresist / m;
    B[9] = p[P_GRAVITY];
    f[4] = (fx - resist) / m + r * uy;

    double u[2] = {delta, fx / (m * p[P_GRAVITY])};
    for (int i = 0; i < 6; i++) S->c[i] = f[i] - dot6(A + 6 * i, x) - (B[2 * i] * u[0] + B[2 * i + 1] * u[1]);
    /* numpy's einsum over x[:, cols] (a fancy-indexed copy, F-ordered): in order */
    S->alpha_f0 = alpha_f + delta - ((daf[0] * x[0] + daf[1] * x[1]) + daf[2] * x[4]);
    for (int q = 0; q < 3; q++) S->ja[q] = daf[q];
    S->band = band_f;
    double pr = mu * p[P_FZR];
    double cap_r = sqrt(npmax(pr * pr - fxr * fxr, 0.0));
    S->r_peak = atan(3.0 * cap_r / p[P_CR]);
}

/* ---------------------------------------------------------------- the exponential (9 x 9) */
#define NA 9 /* the augmented matrix: 6 states, 2 inputs, the affine term */
#define NS 6

/* expm of one augmented matrix (_expm_core.h); 1 if it holds NaN or inf, 2 if its norm overflows. */
static int expm_aug9(const double *M, double *E) { return cmpc_expm18(NA, NS, M, E); }

/*
 * Every stage of the longitudinal MPC: n stages (all trajectories back to back), operating
 * points x (n, 6), delta, fx, kappa, kslope, mu (n); the coupling's force limits fxs_lo, fxs_hi
 * (n, in units of m g: the trajectory's limit on each side); dt (n). Output, one buffer of
 * 116 n doubles: A (n, 6, 6), B (n, 6, 2), c (n, 6), alpha_f0 (n), ja_f (n, 3), band (n),
 * r_peak (n), band_slope (n, 2), Phi (n, 6, 6), G (n, 6, 2), cd (n, 6). Without the coupling
 * flag band_slope is 0 and B, c are the plain linearization's. Returns 0, or the exponential's
 * code (1: NaN or inf in a stage, 2: its norm overflows).
 */
#define OUT_PER_STAGE 116
static int stages(long n, const double *x, const double *delta, const double *fx, const double *kappa,
                  const double *kslope, const double *mu, const double *fxs_lo, const double *fxs_hi,
                  const double *dt, const double *p, int flags, double *out)
{
    double *A = out, *B = out + 36 * n, *c = out + 48 * n, *af0 = out + 54 * n, *ja = out + 55 * n;
    double *band = out + 58 * n, *rpk = out + 59 * n, *slope = out + 60 * n, *Phi = out + 62 * n;
    double *G = out + 98 * n, *cd = out + 110 * n;
    const double mg = p[P_MASS] * p[P_GRAVITY];
    Stage S, Sm;
    double M[NA * NA], E[NA * NA];
    for (long i = 0; i < n; i++) {
        const double *xi = x + 6 * i;
        lin_stage(xi, delta[i], fx[i], kappa[i], kslope[i], mu[i], p, &S);
        double sl0 = 0.0, sl1 = 0.0;
        if (flags & FLAG_COUPLING) {
            double fxs_op = fx[i] / mg;
            double limit = fxs_op < 0.0 ? fxs_lo[i] : fxs_hi[i];
            double target = fabs(fxs_op) < 1e-3 ? fxs_op + 1e-4
                            : (fabs(limit - fxs_op) < 1e-3 ? fxs_op - npsign(fxs_op) * 1e-3 : limit);
            lin_stage(xi, delta[i], target * mg, kappa[i], kslope[i], mu[i], p, &Sm);
            double step = target - fxs_op;
            sl0 = (Sm.band - S.band) / step;
            sl1 = (Sm.r_peak - S.r_peak) / step;
            const double u_op[2] = {delta[i], fxs_op};
            for (int q = 0; q < 2; q++) {
                double f_lin = S.c[q] + dot6(S.A + 6 * q, xi) + (S.B[2 * q] * u_op[0] + S.B[2 * q + 1] * u_op[1]);
                double f_mov = Sm.c[q] + dot6(Sm.A + 6 * q, xi) + (Sm.B[2 * q] * u_op[0] + Sm.B[2 * q + 1] * u_op[1]);
                double lat = (f_mov - f_lin) / step;
                S.B[2 * q + 1] += lat;
                S.c[q] -= lat * fxs_op;
            }
        }
        memcpy(A + 36 * i, S.A, sizeof S.A);
        memcpy(B + 12 * i, S.B, sizeof S.B);
        memcpy(c + 6 * i, S.c, sizeof S.c);
        af0[i] = S.alpha_f0;
        memcpy(ja + 3 * i, S.ja, sizeof S.ja);
        band[i] = S.band;
        rpk[i] = S.r_peak;
        slope[2 * i] = sl0;
        slope[2 * i + 1] = sl1;
        /* zero-order hold: expm([[A dt, B dt, c dt], [0, 0, 0]]) */
        const double h = dt[i];
        memset(M, 0, sizeof M);
        for (int r = 0; r < NS; r++) {
            for (int q = 0; q < NS; q++) M[NA * r + q] = S.A[6 * r + q] * h;
            M[NA * r + 6] = S.B[2 * r] * h;
            M[NA * r + 7] = S.B[2 * r + 1] * h;
            M[NA * r + 8] = S.c[r] * h;
        }
        int code = expm_aug9(M, E);
        if (code) return code;
        for (int r = 0; r < NS; r++) {
            for (int q = 0; q < NS; q++) Phi[36 * i + 6 * r + q] = E[NA * r + q];
            G[12 * i + 2 * r] = E[NA * r + 6];
            G[12 * i + 2 * r + 1] = E[NA * r + 7];
            cd[6 * i + r] = E[NA * r + 8];
        }
    }
    return 0;
}

/* ---------------------------------------------------------------- the shift */
/*
 * LongPredictor.shift: a plan (node times t (nt), x (nt, 4), ux, s (nt), delta, fx (nt - 1))
 * re-sampled at tau (n), node 0 the measured plant state [s, e, dpsi, ux, uy, r]; the progress
 * continues at the last planned speed past the plan's end and is moved to start at the measured
 * one. Out: x (n, 4), ux, s (n), delta, fx (n - 1).
 */
static void shift(long n, const double *tau, long nt, const double *t, const double *x, const double *ux,
                  const double *s, const double *delta, const double *fx, const double *state, double *x_out,
                  double *ux_out, double *s_out, double *delta_out, double *fx_out)
{
    interp_columns(n, tau, nt, t, x, 4, 4, x_out, 4);
    x_out[0] = state[4];
    x_out[1] = state[5];
    x_out[2] = state[2];
    x_out[3] = state[1];
    interp_columns(n, tau, nt, t, ux, 1, 1, ux_out, 1);
    ux_out[0] = state[3];
    interp_columns(n, tau, nt, t, s, 1, 1, s_out, 1);
    const double t_end = t[nt - 1], s_end = s[nt - 1];
    const double v_end = ux[nt - 1] < 0.0 ? 0.0 : ux[nt - 1]; /* Python's max(v, 0.0): NaN stays */
    for (long i = 0; i < n; i++)
        if (tau[i] > t_end) s_out[i] = s_end + (tau[i] - t_end) * v_end;
    const double move = state[0] - s_out[0];
    for (long i = 0; i < n; i++) s_out[i] = s_out[i] + move;
    interp_columns(n - 1, tau, nt - 1, t, delta, 1, 1, delta_out, 1);
    interp_columns(n - 1, tau, nt - 1, t, fx, 1, 1, fx_out, 1);
}


/* ---------------------------------------------------------------- the QP's numbers */
/* The tree QP's variables and rows (qp.py, LONG_VARIABLES and LONG_ROWS; kernels.py checks the
 * order at import). */
enum { V_UY, V_R, V_DPSI, V_E, V_UX, V_S, V_DPREV, V_FPREV, V_DELTA, V_FXS, V_STAB, V_ENV, V_TIRE, V_OBS, NW };
enum {
    R_YAW_HI, R_YAW_LO, R_REAR_HI, R_REAR_LO, R_FRONT_HI, R_FRONT_LO, R_EDGE_HI, R_EDGE_LO, R_UX_MIN, R_LEAD,
    R_REGION0, R_STEER_RATE = R_REGION0 + 4, R_STEER_LIMIT, R_FX_LIMIT, R_FX_RATE, R_FRICTION_HI, R_FRICTION_LO,
    R_STAB_POS, R_ENV_POS, R_TIRE_POS, R_OBS_POS, NC
};
#define NX 8
#define NU 6
#define NREG 4
/* Scalars of the assembly, in this order (kernels.py packs them). */
enum { Q_G, Q_B, Q_SLIP_MIN, Q_STANDSTILL, Q_SLOPE, Q_BAND_FRACTION, Q_DRIVE_SHARE, Q_BRAKE_SHARE, Q_OFFSET, Q_COUNT };

/*
 * LongitudinalQP.tree's step-dependent numbers of M branches of N stages. In: the constant parts
 * Bt (M, N, 8, 6), Ct (M, N+1, 24, 14), lot, hit (M, N+1, 24) (the root's rows of the branches
 * already cleared); the stages' Phi (M, N, 6, 6), G (M, N, 6, 2), cd (M, N, 6); ux_bar, r_peak,
 * alpha_f0, band, fxs_bar, e_lo, e_hi, lead (M, N); ja (M, N, 3); slope (M, N, 2); region_e,
 * region_s, region_b (M, N, 4); mu (M); near (N) the speed under which ux >= 0 is a row; q
 * (Q_COUNT); slack_rows (24, 4) 1 where a row uses a slack. Out: A (M, N, 8, 8), B, c (M, N, 8), C,
 * lo, hi, all written; in and out: H (M, N+1, 14, 14), h (M, N+1, 14), where a slack none of
 * whose rows is present at a node is held at 0. The root's input bounds, the rest of the costs
 * and the root state are numpy's (qp.py).
 */
static void assemble(long M, long N, const double *Bt, const double *Ct, const double *lot, const double *hit,
                     const double *Phi, const double *G, const double *cd, const double *ux_bar, const double *r_peak,
                     const double *a0, const double *band, const double *fxs_bar, const double *e_lo,
                     const double *e_hi, const double *lead, const double *ja, const double *slope,
                     const double *reg_e, const double *reg_s, const double *reg_b, const double *mu,
                     const double *near, const double *q, const double *slack_rows, double *A, double *B, double *c,
                     double *C, double *lo, double *hi, double *H, double *h)
{
    const long nn = N + 1;
    memcpy(B, Bt, sizeof(double) * M * N * NX * NU);
    memcpy(C, Ct, sizeof(double) * M * nn * NC * NW);
    memcpy(lo, lot, sizeof(double) * M * nn * NC);
    memcpy(hi, hit, sizeof(double) * M * nn * NC);
    memset(A, 0, sizeof(double) * M * N * NX * NX);
    memset(c, 0, sizeof(double) * M * N * NX);
    const double off = q[Q_OFFSET], b = q[Q_B];
    const int has_slope = q[Q_SLOPE] != 0.0, standstill = q[Q_STANDSTILL] != 0.0;
    for (long j = 0; j < M; j++) {
        const double band_mu = q[Q_BAND_FRACTION] * mu[j];
        for (long i = 0; i < N; i++) {
            const long st = j * N + i, node = j * nn + i + 1; /* stage i bounds node i + 1 */
            double *Ai = A + st * NX * NX, *Bi = B + st * NX * NU, *ci = c + st * NX;
            for (int r = 0; r < 6; r++) {
                for (int k = 0; k < 6; k++) Ai[NX * r + k] = Phi[36 * st + 6 * r + k];
                Bi[NU * r] = G[12 * st + 2 * r];
                Bi[NU * r + 1] = G[12 * st + 2 * r + 1];
                ci[r] = cd[6 * st + r];
            }
            double *Cn = C + node * NC * NW, *hin = hi + node * NC;
            const double ub_raw = ux_bar[st], ub = npmax(ub_raw, q[Q_SLIP_MIN]);
            const double r_max = mu[j] * q[Q_G] / ub, inv = 1.0 / ub;
            hin[R_YAW_HI] = r_max;
            hin[R_YAW_LO] = r_max;
            for (int side = 0; side < 2; side++) {
                const double sign = side ? -1.0 : 1.0;
                double *row = Cn + (R_REAR_HI + side) * NW;
                row[V_UY] = sign * inv;
                row[V_R] = -sign * b * inv;
                double h = r_peak[st];
                if (has_slope) {
                    row[V_FPREV] = -slope[2 * st + 1];
                    h -= slope[2 * st + 1] * fxs_bar[st];
                }
                hin[R_REAR_HI + side] = h;
                row = Cn + (R_FRONT_HI + side) * NW;
                row[V_UY] = sign * ja[3 * st];
                row[V_R] = sign * ja[3 * st + 1];
                row[V_UX] = sign * ja[3 * st + 2];
                row[V_DPREV] = -sign;
                h = band[st] - sign * a0[st];
                if (has_slope) {
                    row[V_FPREV] = -slope[2 * st];
                    h -= slope[2 * st] * fxs_bar[st];
                }
                hin[R_FRONT_HI + side] = h;
            }
            hin[R_UX_MIN] = ub_raw <= near[i] ? 0.0 : INFINITY;
            hin[R_EDGE_HI] = e_hi[st];
            hin[R_EDGE_LO] = -e_lo[st];
            hin[R_LEAD] = lead[st];
            for (int g = 0; g < NREG; g++) {
                Cn[(R_REGION0 + g) * NW + V_E] = reg_e[NREG * st + g];
                Cn[(R_REGION0 + g) * NW + V_S] = reg_s[NREG * st + g];
                hin[R_REGION0 + g] = reg_b[NREG * st + g];
            }
            if (standstill && ub_raw < q[Q_SLIP_MIN])
                for (int r = R_YAW_HI; r <= R_FRONT_LO; r++) hin[r] = INFINITY;
            if (i + 1 < N) {
                hin[R_FRICTION_HI] = band_mu * q[Q_DRIVE_SHARE];
                hin[R_FRICTION_LO] = band_mu * q[Q_BRAKE_SHARE];
            }
            /* a slack none of whose rows is present is held at 0 (qp.py, _hold_unused_slacks) */
            const double *lon = lo + node * NC;
            for (int k = 0; k < 4; k++) {
                int used = 0;
                for (int r = 0; r < NC && !used; r++)
                    used = slack_rows[4 * r + k] != 0.0 && (isfinite(lon[r]) || isfinite(hin[r]));
                if (!used) {
                    const int v = V_STAB + k;
                    lo[node * NC + R_STAB_POS + k] = -INFINITY;
                    H[(node * NW + v) * NW + v] = 1.0;
                    h[node * NW + v] = 0.0;
                }
            }
        }
    }
    if (off == 0.0) return;
    /* the speed offset (qp.py, _offset_speed): c += off A e_ux, c_ux -= off; both sides of a row
     * with a speed coefficient move by off C e_ux */
    for (long st = 0; st < M * N; st++) {
        double *Ai = A + st * NX * NX, *ci = c + st * NX;
        for (int r = 0; r < NX; r++) ci[r] = ci[r] + off * Ai[NX * r + V_UX];
        ci[V_UX] -= off;
    }
    for (long row = 0; row < M * nn * NC; row++) {
        const double k = C[row * NW + V_UX];
        if (k != 0.0) {
            const double shift = off * k;
            lo[row] -= shift;
            hi[row] -= shift;
        }
    }
}

/* ---------------------------------------------------------------- Python */
/* stages(x, delta, fx, kappa, kslope, mu, fxs_lo, fxs_hi, dt, prm, out, flags) -> code */
static PyObject *py_stages(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Buffers b;
    if (nargs != 12) {
        PyErr_SetString(PyExc_TypeError, "stages(x, delta, fx, kappa, kslope, mu, fxs_lo, fxs_hi, dt, prm, out, flags)");
        return NULL;
    }
    int flags = (int)PyLong_AsLong(args[11]);
    if (flags == -1 && PyErr_Occurred()) return NULL;
    if (acquire(&b, args, nargs, "ddddddddddD", "stages") < 0) return NULL;
    Py_ssize_t n = items(&b, 1);
    static const char *names[] = {"x", "delta", "fx", "kappa", "kslope", "mu", "fxs_lo", "fxs_hi", "dt", "prm", "out"};
    const Py_ssize_t want[] = {6 * n, n, n, n, n, n, n, n, n, P_COUNT, OUT_PER_STAGE * n};
    if (check_sizes(&b, "stages", names, want, 11) < 0) return NULL;
    int code = stages(n, dbl(&b, 0), dbl(&b, 1), dbl(&b, 2), dbl(&b, 3), dbl(&b, 4), dbl(&b, 5), dbl(&b, 6),
                      dbl(&b, 7), dbl(&b, 8), dbl(&b, 9), flags, dbl(&b, 10));
    release(&b);
    return PyLong_FromLong(code);
}

/* shift(tau, t, x, ux, s, delta, fx, state, x_out, ux_out, s_out, delta_out, fx_out) */
static PyObject *py_shift(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Buffers b;
    if (nargs != 13) {
        PyErr_SetString(PyExc_TypeError, "shift(tau, t, x, ux, s, delta, fx, state, x_out, ux_out, s_out, delta_out, fx_out)");
        return NULL;
    }
    if (acquire(&b, args, nargs, "ddddddddDDDDD", "shift") < 0) return NULL;
    Py_ssize_t n = items(&b, 0), nt = items(&b, 1);
    if (n < 2 || nt < 2) {
        release(&b);
        PyErr_SetString(PyExc_ValueError, "shift: tau and t need at least two nodes");
        return NULL;
    }
    static const char *names[] = {"tau", "t", "x", "ux", "s", "delta", "fx", "state", "x_out", "ux_out", "s_out",
                                  "delta_out", "fx_out"};
    const Py_ssize_t want[] = {n, nt, 4 * nt, nt, nt, nt - 1, nt - 1, 6, 4 * n, n, n, n - 1, n - 1};
    if (check_sizes(&b, "shift", names, want, 13) < 0) return NULL;
    shift(n, dbl(&b, 0), nt, dbl(&b, 1), dbl(&b, 2), dbl(&b, 3), dbl(&b, 4), dbl(&b, 5), dbl(&b, 6), dbl(&b, 7),
          dbl(&b, 8), dbl(&b, 9), dbl(&b, 10), dbl(&b, 11), dbl(&b, 12));
    release(&b);
    Py_RETURN_NONE;
}


/* assemble(Bt, Ct, lot, hit, Phi, G, cd, ux_bar, r_peak, alpha_f0, band, fxs_bar, e_lo, e_hi, lead, ja, slope,
 *          region_e, region_s, region_b, mu, near, q, slack_rows, A, B, c, C, lo, hi, H, h) */
static PyObject *py_assemble(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Buffers b;
    if (nargs != 32) {
        PyErr_SetString(PyExc_TypeError, "assemble(Bt, Ct, lot, hit, Phi, G, cd, ux_bar, r_peak, alpha_f0, band, "
                                         "fxs_bar, e_lo, e_hi, lead, ja, slope, region_e, region_s, region_b, mu, "
                                         "near, q, slack_rows, A, B, c, C, lo, hi, H, h)");
        return NULL;
    }
    if (acquire(&b, args, nargs, "ddddddddddddddddddddddddDDDDDDDD", "assemble") < 0) return NULL;
    Py_ssize_t M = items(&b, 20), N = items(&b, 21);
    static const char *names[] = {"Bt", "Ct", "lot", "hit", "Phi", "G", "cd", "ux_bar", "r_peak", "alpha_f0", "band",
                                  "fxs_bar", "e_lo", "e_hi", "lead", "ja", "slope", "region_e", "region_s",
                                  "region_b", "mu", "near", "q", "slack_rows", "A", "B", "c", "C", "lo", "hi", "H", "h"};
    const Py_ssize_t mn = M * N, mnn = M * (N + 1);
    const Py_ssize_t want[] = {mn * NX * NU, mnn * NC * NW, mnn * NC, mnn * NC, mn * 36, mn * 12, mn * 6, mn, mn, mn,
                               mn, mn, mn, mn, mn, mn * 3, mn * 2, mn * NREG, mn * NREG, mn * NREG, M, N, Q_COUNT,
                               NC * 4, mn * NX * NX, mn * NX * NU, mn * NX, mnn * NC * NW, mnn * NC, mnn * NC,
                               mnn * NW * NW, mnn * NW};
    if (check_sizes(&b, "assemble", names, want, 32) < 0) return NULL;
    double *d[32];
    for (int i = 0; i < 32; i++) d[i] = dbl(&b, i);
    assemble(M, N, d[0], d[1], d[2], d[3], d[4], d[5], d[6], d[7], d[8], d[9], d[10], d[11], d[12], d[13], d[14], d[15],
             d[16], d[17], d[18], d[19], d[20], d[21], d[22], d[23], d[24], d[25], d[26], d[27], d[28], d[29], d[30],
             d[31]);
    release(&b);
    Py_RETURN_NONE;
}

/* The layout the assembly assumes: (NX, NU, NC, NREG) and the indices it writes (kernels.py checks them). */
static PyObject *py_layout(PyObject *self, PyObject *noargs)
{
    return Py_BuildValue("(iiii)(iiiiiiii)(iiiiiiiiiiii)(ii)", NX, NU, NC, NREG, V_UY, V_R, V_E, V_UX, V_S, V_DPREV,
                         V_FPREV, NW, R_YAW_HI, R_REAR_HI, R_FRONT_HI, R_EDGE_HI, R_EDGE_LO, R_UX_MIN, R_LEAD,
                         R_REGION0, R_FRICTION_HI, R_FRICTION_LO, R_OBS_POS, NC, V_STAB, R_STAB_POS);
}

static PyMethodDef longstep_methods[] = {
    {"stages", (PyCFunction)(void (*)(void))py_stages, METH_FASTCALL,
     "stages(x, delta, fx, kappa, kslope, mu, fxs_lo, fxs_hi, dt, prm, out, flags) -> code: linearize, couple, "
     "discretize every stage."},
    {"shift", (PyCFunction)(void (*)(void))py_shift, METH_FASTCALL,
     "shift(tau, t, x, ux, s, delta, fx, state, x_out, ux_out, s_out, delta_out, fx_out): a plan re-sampled."},
    {"assemble", (PyCFunction)(void (*)(void))py_assemble, METH_FASTCALL,
     "assemble(Bt, Ct, lot, hit, Phi, G, cd, ux_bar, r_peak, alpha_f0, band, fxs_bar, e_lo, e_hi, lead, ja, slope, "
     "region_e, region_s, region_b, mu, near, q, slack_rows, A, B, c, C, lo, hi, H, h): the tree QP's "
     "step-dependent numbers."},
    {"layout", (PyCFunction)py_layout, METH_NOARGS, "layout() -> the sizes and indices the assembly assumes."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef longstep_module = {PyModuleDef_HEAD_INIT, "_longstep", NULL, -1, longstep_methods,
                                              NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__longstep(void) { return PyModule_Create(&longstep_module); }
