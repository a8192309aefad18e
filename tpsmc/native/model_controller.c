/* Controller model: TP-PDC equivalent control plus adaptive (integral)
 * sliding-mode control (Zhao, Sun, Li 2013), the numerics of
 * tpsmc.runtime.control.AdaptiveSMC and tpsmc.design.tp.TPModel.vertex_weights in the same
 * floating-point operation order, with the behaviour of
 * tpsmc.runtime.units.ControllerUnit:
 *
 *   u    = u_eq + u_as,  u_eq = -(sum_i w_i(p) K_i) x,
 *   u_as = -k (C B(p))^-1 sat(sigma / psi),          p = p(x) (tp_scheduling),
 *   sigma = C (x - xd_used)                (surface 0, conventional)
 *   sigma = C (x - x(t0) - integral)       (surface 1, integral (11))
 *   k' = 0 | kbar |sigma| | (22)           (adaptation 0 | 1 | 2)
 *   xd_used(t) = xd + ref_offset + ref_sin sin(ref_omega t) + ref_cos cos(ref_omega t)
 *
 * Sampled data (AdaptiveSMC.evaluate, step): at a sample instant (every
 * communication point with sample_period = 0, else t_s + k sample_period) the
 * outputs come from the inputs there, and doStep integrates the integral term
 * along the nominal prediction x' = A(p) x + B(p) u (u the applied control; RK4
 * on ceil(H / internal_step) substeps over the hold H) and takes one Euler step
 * of k; between sample instants the outputs are held.  computation_delay = 1
 * applies the control of a sample from the next one on.
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "tpsmc_native.h"

/* No fused multiply-add: keep the rounding of the Python code (GCC: the build
 * passes -ffp-contract=off; it does not implement this pragma). */
#if defined(__clang__)
#pragma STDC FP_CONTRACT OFF
#endif

#define VEC_TEXT 512
#define ERR_SIZE 768

/* ---- TP weights (tpsmc.design.tp.TPModel._weight_lists / vertex_weights) ------- */

/* Vertex weights w (N_VERTICES) at the state x; 1 (and err) outside the domain. */
static int vertex_weights(const double *x, double *w, char *err)
{
    double p[N_PARAMS];
    double buf[N_VERTICES];
    int len = 0;
    int k;
    tp_scheduling(x, p);
    for (k = 0; k < N_PARAMS; k++) {
        const TPParameter *tp = &TP_PARAMETERS[k];
        const double *rows = TP_U + tp->offset;
        double pk = p[k], t, f, e;
        int i, j, m = tp->n_weights;
        if (!(tp->lo <= pk && pk <= tp->hi)) {
            /* the messages of tpsmc.runtime.control.AdaptiveSMC.domain_message */
            char a[TPSMC_FMT_SIZE], b[TPSMC_FMT_SIZE], d[TPSMC_FMT_SIZE];
            char xs[VEC_TEXT];
            tpsmc_fmt_vector(xs, sizeof xs, x, N_STATES);
            if (!isfinite(pk)) {
                tpsmc_format(err, ERR_SIZE, "scheduling variable %s = %s is not finite at x = %s",
                             TP_PARAMETER_NAME[k], tpsmc_fmt(a, pk), xs);
                return 1;
            }
            if (!(tp->lo - tp->tol <= pk && pk <= tp->hi + tp->tol)) {
                tpsmc_format(err, ERR_SIZE, "scheduling variable %s = %s is outside the domain "
                             "[%s, %s] at x = %s", TP_PARAMETER_NAME[k], tpsmc_fmt(a, pk),
                             tpsmc_fmt(b, tp->lo), tpsmc_fmt(d, tp->hi), xs);
                return 1;
            }
            pk = pk < tp->lo ? tp->lo : tp->hi;
        }
        t = (pk - tp->lo) * tp->inv;
        i = (int)t;
        if (i >= tp->gm1) {
            i = tp->gm1 - 1;
        }
        f = t - (double)i;
        e = 1.0 - f;
        if (k == 0) {
            for (j = 0; j < m; j++) {
                w[j] = e * rows[i * m + j] + f * rows[(i + 1) * m + j];
            }
            len = m;
        } else {
            /* vertex order: C order, the last parameter fastest */
            int a, q = 0;
            double wk[N_VERTICES];
            for (j = 0; j < m; j++) {
                wk[j] = e * rows[i * m + j] + f * rows[(i + 1) * m + j];
            }
            memcpy(buf, w, sizeof(double) * (size_t)len);
            for (a = 0; a < len; a++) {
                for (j = 0; j < m; j++) {
                    w[q++] = buf[a] * wk[j];
                }
            }
            len = q;
        }
    }
    return 0;
}

/* out[j] = sum_i w_i table[i * stride + j], j < len */
static void blend(const double *w, const double *table, int len, int stride, double *out)
{
    int i, j;
    for (j = 0; j < len; j++) {
        double s = 0.0;
        for (i = 0; i < N_VERTICES; i++) {
            s += w[i] * table[i * stride + j];
        }
        out[j] = s;
    }
}

static double dot(const double *a, const double *b)
{
    double s = 0.0;
    int j;
    for (j = 0; j < N_STATES; j++) {
        s += a[j] * b[j];
    }
    return s;
}

static double sat(double s)
{
    return (-1.0 <= s && s <= 1.0) ? s : (s > 0.0 ? 1.0 : -1.0);
}

static double sign(double s)
{
    return (double)((s > 0.0) - (s < 0.0));
}

static void gather(const ModelInstance *c, const short *idx, int n, double *out)
{
    int j;
    for (j = 0; j < n; j++) {
        out[j] = c->s.r[idx[j]];
    }
}

/* ---- parameters (SMCParams, AdaptiveSMC, ControllerUnit._build) ---------- */

/* min and max of C B(p) over the grid points (tpsmc.runtime.units.surface_gain_range:
 * C B(p) is multilinear on every grid cell, so the grid holds its extremes). */
static void surface_gain_range(const double *C, double *lo, double *hi)
{
    double CB[N_VERTICES];
    int g[N_PARAMS];
    int i, k, first = 1;
    for (i = 0; i < N_VERTICES; i++) {
        CB[i] = dot(C, TP_B[i]);
    }
    for (k = 0; k < N_PARAMS; k++) {
        g[k] = 0;
    }
    for (;;) {
        double v = 0.0;
        for (i = 0; i < N_VERTICES; i++) {
            /* vertex i = (i_1, ..., i_N) in C order */
            double wprod = 1.0;
            int rest = i;
            for (k = N_PARAMS - 1; k >= 0; k--) {
                const TPParameter *tp = &TP_PARAMETERS[k];
                int ik = rest % tp->n_weights;
                rest /= tp->n_weights;
                wprod *= TP_U[tp->offset + g[k] * tp->n_weights + ik];
            }
            v += CB[i] * wprod;
        }
        if (first || v < *lo) {
            *lo = v;
        }
        if (first || v > *hi) {
            *hi = v;
        }
        first = 0;
        for (k = N_PARAMS - 1; k >= 0; k--) {
            if (++g[k] <= TP_PARAMETERS[k].gm1) {
                break;
            }
            g[k] = 0;
        }
        if (k < 0) {
            break;
        }
    }
}

int model_check_parameters(ModelInstance *c, char *err, size_t len)
{
    static const char *const names[] = {"k0", "kbar", "psi", "eps", "mu"};
    const int idx[] = {CTRL_K0, CTRL_KBAR, CTRL_PSI, CTRL_EPS, CTRL_MU};
    double C[N_STATES], lo = 0.0, hi = 0.0, scale, sumC = 0.0, maxB = 0.0;
    char num[TPSMC_FMT_SIZE], num2[TPSMC_FMT_SIZE], text[VEC_TEXT];
    int j, i, any = 0;
    gather(c, CTRL_C, N_STATES, C);
    for (j = 0; j < N_STATES; j++) {
        any |= C[j] != 0.0;
    }
    if (!any) {
        tpsmc_format(err, len, "invalid parameters: C = 0 gives C B(p) = 0: the surface must be "
                 "nonzero");
        return 1;
    }
    for (j = 0; j < (int)(sizeof idx / sizeof idx[0]); j++) {
        double v = RV(c, idx[j]);
        if (v < 0.0) {
            tpsmc_format(err, len, "invalid parameters: %s must be finite and >= 0, got %s", names[j],
                     tpsmc_fmt(num, v));
            return 1;
        }
    }
    if (!(RV(c, CTRL_INTERNAL_STEP) > 0.0)) {
        tpsmc_format(err, len, "invalid parameters: internal_step must be finite and > 0 s, got %s",
                 tpsmc_fmt(num, RV(c, CTRL_INTERNAL_STEP)));
        return 1;
    }
    if (!(isfinite(RV(c, CTRL_SAMPLE_PERIOD)) && RV(c, CTRL_SAMPLE_PERIOD) >= 0.0)) {
        tpsmc_format(err, len, "invalid parameters: sample_period must be finite and >= 0 s "
                     "(0: every communication point), got %s",
                     tpsmc_fmt(num, RV(c, CTRL_SAMPLE_PERIOD)));
        return 1;
    }
    if (IV(c, CTRL_COMPUTATION_DELAY) != 0 && IV(c, CTRL_COMPUTATION_DELAY) != 1) {
        tpsmc_format(err, len, "invalid parameters: computation_delay = %d is not allowed; "
                     "allowed: 0 (the control applied at its sample instant), 1 (from the "
                     "next)", (int)IV(c, CTRL_COMPUTATION_DELAY));
        return 1;
    }
    if (IV(c, CTRL_SURFACE) != SURFACE_CONVENTIONAL && IV(c, CTRL_SURFACE) != SURFACE_INTEGRAL) {
        tpsmc_format(err, len, "invalid parameters: surface = %d is not allowed; allowed: "
                 "0 (conventional), 1 (integral)", (int)IV(c, CTRL_SURFACE));
        return 1;
    }
    if (IV(c, CTRL_ADAPTATION) < ADAPTATION_FIXED || IV(c, CTRL_ADAPTATION) > ADAPTATION_SIGMA) {
        tpsmc_format(err, len, "invalid parameters: adaptation = %d is not allowed; allowed: "
                 "0 (fixed), 1 (linear), 2 (sigma)", (int)IV(c, CTRL_ADAPTATION));
        return 1;
    }
    /* Assumption 2 over the whole TP domain */
    surface_gain_range(C, &lo, &hi);
    for (j = 0; j < N_STATES; j++) {
        sumC += fabs(C[j]);
    }
    for (i = 0; i < N_VERTICES; i++) {
        double s = 0.0;
        for (j = 0; j < N_STATES; j++) {
            s += fabs(TP_B[i][j]);
        }
        if (s > maxB) {
            maxB = s;
        }
    }
    scale = sumC * maxB;
    if (!(lo * hi > 0.0 && fmin(fabs(lo), fabs(hi)) > TPSMC_CB_RTOL * scale)) {
        tpsmc_format(err, len, "C = %s is not allowed: C B(p) ranges over [%s, %s] on the TP domain "
                 "and must stay away from 0 (C B(p) invertible, Assumption 2)",
                 tpsmc_fmt_vector(text, sizeof text, C, N_STATES), tpsmc_fmt(num, lo),
                 tpsmc_fmt(num2, hi));
        return 1;
    }
    /* the metric settings (tpsmc.runtime.metrics.MetricSettings, in the names of the FMU) */
    if (RV(c, CTRL_M_START_TIME) < 0.0) {
        tpsmc_format(err, len, "invalid parameters: metrics_start_time must be >= 0 s, got %s",
                     tpsmc_fmt(num, RV(c, CTRL_M_START_TIME)));
        return 1;
    }
    if (RV(c, CTRL_M_SIGMA_BAND) < 0.0) {
        tpsmc_format(err, len, "invalid parameters: sigma_band must be >= 0, got %s",
                     tpsmc_fmt(num, RV(c, CTRL_M_SIGMA_BAND)));
        return 1;
    }
    if (RV(c, CTRL_M_SETTLE_BAND) <= 0.0) {
        tpsmc_format(err, len, "invalid parameters: settle_band must be > 0, got %s",
                     tpsmc_fmt(num, RV(c, CTRL_M_SETTLE_BAND)));
        return 1;
    }
    if (RV(c, CTRL_M_DIVERGENCE_BOUND) <= 0.0) {
        tpsmc_format(err, len, "invalid parameters: divergence_bound must be > 0, got %s",
                     tpsmc_fmt(num, RV(c, CTRL_M_DIVERGENCE_BOUND)));
        return 1;
    }
    return 0;
}

/* ---- online metrics (tpsmc.runtime.metrics.MetricAccumulator) -------------------- */

static void metric_reset(MetricAcc *a)
{
    memset(a, 0, sizeof *a);
    a->t_first = a->t_last = a->fx_last = a->fe_last = a->u_last = NAN;
    a->settle_time = a->last_outside = NAN;
}

/* one step of Neumaier's compensated summation (tpsmc.runtime.metrics._nsum) */
static void nsum(double *s, double *comp, double v)
{
    double t = *s + v;
    if (fabs(*s) >= fabs(v)) {
        *comp += (*s - t) + v;
    } else {
        *comp += (v - t) + *s;
    }
    *s = t;
}

static double sum_squares(const double *v)
{
    double s = 0.0;
    int j;
    for (j = 0; j < N_STATES; j++) {
        s += v[j] * v[j];
    }
    return s;
}

static double max_abs(const double *v)
{
    double m = 0.0;
    int j;
    for (j = 0; j < N_STATES; j++) {
        double b = fabs(v[j]);
        if (b > m) {
            m = b;
        }
    }
    return m;
}

static int all_finite(const double *v)
{
    int j;
    for (j = 0; j < N_STATES; j++) {
        if (!isfinite(v[j])) {
            return 0;
        }
    }
    return 1;
}

/* MetricAccumulator.advanced: the sample at t (state x, error e, u, sigma, k) */
static void metric_advance(const ModelInstance *c, MetricAcc *a, double t, const double *x,
                           const double *e, double u, double sigma, double k)
{
    int finite_x = all_finite(x), finite_e = all_finite(e);
    double fx, fe, au;
    if (!(finite_x && finite_e && isfinite(u) && isfinite(sigma) && isfinite(k))) {
        a->nonfinite = 1;
    }
    if (!finite_x || max_abs(x) > RV(c, CTRL_M_DIVERGENCE_BOUND)) {
        a->diverged = 1;
    }
    fx = sum_squares(x);
    fe = sum_squares(e);
    if (a->n == 0) {
        a->t_first = t;
    } else {
        double d = t - a->t_last;
        nsum(&a->ise_x, &a->ise_x_c, d * (fx + a->fx_last) / 2.0);
        nsum(&a->ise_e, &a->ise_e_c, d * (fe + a->fe_last) / 2.0);
        nsum(&a->tv_u, &a->tv_u_c, fabs(u - a->u_last));
    }
    au = fabs(u);
    if (a->n == 0 || au > a->max_abs_u) {
        a->max_abs_u = au;
    }
    if (t >= RV(c, CTRL_M_START_TIME)) {
        double as = fabs(sigma);
        if (a->n_after == 0 || as > a->max_abs_sigma) {
            a->max_abs_sigma = as;
        }
        a->n_after++;
        if (as <= RV(c, CTRL_M_SIGMA_BAND)) {
            a->n_inside++;
        }
    }
    if (!finite_e || max_abs(e) > RV(c, CTRL_M_SETTLE_BAND)) {
        a->outside_last = 1;
        a->last_outside = t;
    } else {
        if (a->outside_last || a->n == 0) {
            a->settle_time = t;
        }
        a->outside_last = 0;
    }
    a->n++;
    a->t_last = t;
    a->fx_last = fx;
    a->fe_last = fe;
    a->u_last = u;
}

/* MetricAccumulator.values into the metric outputs */
static void metric_outputs(ModelInstance *c, const MetricAcc *a)
{
    int ok = a->n > 0 && !a->nonfinite;
    RV(c, CTRL_OUT_ISE_X) = ok ? a->ise_x + a->ise_x_c : NAN;
    RV(c, CTRL_OUT_ISE_E) = ok ? a->ise_e + a->ise_e_c : NAN;
    RV(c, CTRL_OUT_MAX_ABS_U) = ok ? a->max_abs_u : NAN;
    RV(c, CTRL_OUT_MAX_ABS_SIGMA) = ok && a->n_after ? a->max_abs_sigma : NAN;
    RV(c, CTRL_OUT_TV_U) = ok ? a->tv_u + a->tv_u_c : NAN;
    RV(c, CTRL_OUT_SETTLING_TIME) = ok && !a->outside_last ? a->settle_time : NAN;
    RV(c, CTRL_OUT_SLIDING_FRACTION) =
        ok && a->n_after ? (double)a->n_inside / (double)a->n_after : NAN;
    RV(c, CTRL_OUT_DIVERGED) = a->diverged ? 1.0 : 0.0;
    RV(c, CTRL_OUT_LAST_OUTSIDE_TIME) = ok ? a->last_outside : NAN;
}

static void metric_nan_outputs(ModelInstance *c)
{
    const int idx[] = {CTRL_OUT_ISE_X, CTRL_OUT_ISE_E, CTRL_OUT_MAX_ABS_U,
                       CTRL_OUT_MAX_ABS_SIGMA, CTRL_OUT_TV_U, CTRL_OUT_SETTLING_TIME,
                       CTRL_OUT_SLIDING_FRACTION, CTRL_OUT_DIVERGED,
                       CTRL_OUT_LAST_OUTSIDE_TIME};
    size_t j;
    for (j = 0; j < sizeof idx / sizeof idx[0]; j++) {
        RV(c, idx[j]) = NAN;
    }
}

void model_initialize_memory(ModelInstance *c)
{
    int j;
    c->s.mem.k = RV(c, CTRL_K0);
    for (j = 0; j < N_STATES; j++) {
        c->s.mem.integral[j] = 0.0;
        c->s.mem.x_init[j] = 0.0;
    }
    c->s.mem.has_x_init = 0;
    for (j = 0; j < 5; j++) {
        c->s.mem.held[j] = 0.0;
        c->s.mem.pending[j] = 0.0;
    }
    c->s.mem.has_held = 0;
    c->s.mem.has_pending = 0;
    c->s.mem.sample_start = 0.0;
    c->s.mem.n_samples = 0.0;
    c->s.mem.every_point = 0;
    metric_reset(&c->s.mem.acc);
}

/* ---- the sample instants (AdaptiveSMC.next_sample, is_sample) ------------ */

static double time_tolerance(double t)
{
    return TPSMC_TIME_RTOL * fmax(1.0, fabs(t));
}

/* 1 and the next sample instant in *next, or 0: the next communication point */
static int next_sample(const ModelInstance *c, double *next)
{
    double ts = RV(c, CTRL_SAMPLE_PERIOD);
    if (ts == 0.0 || c->s.mem.every_point || !c->s.mem.has_held) {
        return 0;
    }
    *next = c->s.mem.sample_start + c->s.mem.n_samples * ts;
    return 1;
}

static int is_sample(const ModelInstance *c, double t)
{
    double next = 0.0;
    return !next_sample(c, &next) || t >= next - time_tolerance(next);
}

/* ---- the control law (AdaptiveSMC._law) ---------------------------------- */

typedef struct {
    double u, u_eq, u_as, sigma, k;
} Output;

static int law(const ModelInstance *c, const double *x, const double *xd, const double *w,
               Output *out, char *err)
{
    double C[N_STATES], K[N_VERTICES * N_STATES], Kp[N_STATES], Bp[N_STATES], e[N_STATES];
    double CB, scale, sumC = 0.0, sumB = 0.0, sigma, sw, psi = RV(c, CTRL_PSI);
    int j;
    gather(c, CTRL_C, N_STATES, C);
    gather(c, CTRL_K, N_VERTICES * N_STATES, K);
    blend(w, &TP_B[0][0], N_STATES, N_STATES, Bp);
    CB = dot(C, Bp);
    for (j = 0; j < N_STATES; j++) {
        sumC += fabs(C[j]);
        sumB += fabs(Bp[j]);
    }
    scale = sumC * sumB;
    if (!(fabs(CB) > TPSMC_CB_RTOL * scale && fabs(CB) > 0.0)) {
        char num[TPSMC_FMT_SIZE], ps[VEC_TEXT];
        double p[N_PARAMS];
        tp_scheduling(x, p);
        tpsmc_format(err, ERR_SIZE, "C B(p) = %s at p = %s is not invertible (Assumption 2); choose "
                 "C with C B(p) != 0 over the whole domain", tpsmc_fmt(num, CB),
                 tpsmc_fmt_vector(ps, sizeof ps, p, N_PARAMS));
        return 1;
    }
    blend(w, K, N_STATES, N_STATES, Kp);
    out->u_eq = -dot(Kp, x);
    if (IV(c, CTRL_SURFACE) == SURFACE_CONVENTIONAL) {
        for (j = 0; j < N_STATES; j++) {
            e[j] = x[j] - xd[j];
        }
    } else {
        const double *x0 = c->s.mem.has_x_init ? c->s.mem.x_init : x;
        for (j = 0; j < N_STATES; j++) {
            e[j] = x[j] - x0[j] - c->s.mem.integral[j];
        }
    }
    sigma = dot(C, e);
    sw = psi > 0.0 ? sat(sigma / psi) : sign(sigma);
    out->sigma = sigma;
    out->k = c->s.mem.k;
    out->u_as = -c->s.mem.k * sw / CB;
    out->u = out->u_eq + out->u_as;
    return 0;
}

/* The samples x and xd_used(t) (ControllerUnit._inputs); 1 if an input is not finite. */
static int inputs(const ModelInstance *c, double t, double *x, double *xd, char *err)
{
    double omega = RV(c, CTRL_REF_OMEGA);
    double st = sin(omega * t), ct = cos(omega * t);
    int j;
    gather(c, CTRL_X, N_STATES, x);
    gather(c, CTRL_XD, N_STATES, xd);
    for (j = 0; j < 2 * N_STATES; j++) {
        double v = j < N_STATES ? x[j] : xd[j - N_STATES];
        if (!isfinite(v)) {
            char num[TPSMC_FMT_SIZE];
            int idx = j < N_STATES ? CTRL_X[j] : CTRL_XD[j - N_STATES];
            tpsmc_format(err, ERR_SIZE, "input %s = %s is not finite", REAL_NAME[idx],
                     tpsmc_fmt(num, v));
            return 1;
        }
    }
    for (j = 0; j < N_STATES; j++) {
        xd[j] = xd[j] + (RV(c, CTRL_REF_OFFSET[j]) + RV(c, CTRL_REF_SIN[j]) * st +
                         RV(c, CTRL_REF_COS[j]) * ct);
    }
    return 0;
}

static void nan_outputs(ModelInstance *c)
{
    int j;
    for (j = 0; j < 5; j++) {
        const int idx[] = {CTRL_U, CTRL_U_EQ, CTRL_U_AS, CTRL_SIGMA, CTRL_K_OUT};
        RV(c, idx[j]) = NAN;
    }
    metric_nan_outputs(c);
}

static Output from_array(const double *v)
{
    Output o;
    o.u = v[0];
    o.u_eq = v[1];
    o.u_as = v[2];
    o.sigma = v[3];
    o.k = v[4];
    return o;
}

static void to_array(const Output *o, double *v)
{
    v[0] = o->u;
    v[1] = o->u_eq;
    v[2] = o->u_as;
    v[3] = o->sigma;
    v[4] = o->k;
}

/* The outputs at the communication point t (AdaptiveSMC.evaluate): *sampled = 1 and
 * the law's control in *computed at a sample instant, else the held outputs.
 * 0, or 1 (error) / 2 (diverged) with err. */
static int evaluate(const ModelInstance *c, double t, const double *x, const double *xd,
                    double *w, Output *out, Output *computed, int *sampled, char *err)
{
    if (!is_sample(c, t)) {
        *sampled = 0;
        *out = from_array(c->s.mem.held);
        return 0;
    }
    *sampled = 1;
    if (vertex_weights(x, w, err)) {
        return 2;
    }
    if (law(c, x, xd, w, computed, err)) {
        return 1;
    }
    *out = *computed;
    if (IV(c, CTRL_COMPUTATION_DELAY)) {
        static const double none[5] = {0.0, 0.0, 0.0, 0.0, 0.0};
        Output a = from_array(c->s.mem.has_pending ? c->s.mem.pending : none);
        out->u = a.u;
        out->u_eq = a.u_eq;
        out->u_as = a.u_as;
    }
    return 0;
}

fmi2Status model_calculate_outputs(ModelInstance *c)
{
    double x[N_STATES], xd[N_STATES], w[N_VERTICES], e[N_STATES];
    char err[ERR_SIZE], ts[TPSMC_FMT_SIZE];
    MetricAcc acc;
    Output o, computed;
    int j, sampled, status;
    if (inputs(c, c->s.time, x, xd, err)) {
        nan_outputs(c);
        return tpsmc_error(c, "outputs at t = %s s: %s", tpsmc_fmt(ts, c->s.time), err);
    }
    status = evaluate(c, c->s.time, x, xd, w, &o, &computed, &sampled, err);
    if (status == 2) {
        nan_outputs(c);
        return tpsmc_diverged(c, "outputs at t = %s s: %s", tpsmc_fmt(ts, c->s.time), err);
    }
    if (status) {
        nan_outputs(c);
        return tpsmc_error(c, "outputs at t = %s s: %s", tpsmc_fmt(ts, c->s.time), err);
    }
    RV(c, CTRL_U) = o.u;
    RV(c, CTRL_U_EQ) = o.u_eq;
    RV(c, CTRL_U_AS) = o.u_as;
    RV(c, CTRL_SIGMA) = o.sigma;
    RV(c, CTRL_K_OUT) = o.k;
    /* the metrics of the completed steps and of this sample */
    for (j = 0; j < N_STATES; j++) {
        e[j] = x[j] - xd[j];
    }
    acc = c->s.mem.acc;
    metric_advance(c, &acc, c->s.time, x, e, o.u, o.sigma, o.k);
    metric_outputs(c, &acc);
    return fmi2OK;
}

/* ---- the step (AdaptiveSMC.step, _nominal_integral, k_rate) -------------- */

static double k_rate(const ModelInstance *c, double sigma, double k)
{
    double a = fabs(sigma);
    switch (IV(c, CTRL_ADAPTATION)) {
    case ADAPTATION_LINEAR:
        return RV(c, CTRL_KBAR) * a;
    case ADAPTATION_SIGMA:
        if (k > RV(c, CTRL_MU)) {
            double d = a - RV(c, CTRL_EPS);
            return RV(c, CTRL_KBAR) * a * sign(d);
        }
        return RV(c, CTRL_MU);
    default:
        return 0.0;
    }
}

/* d = A(p) xh + B(p) (u_eq + u_as) and z = A(p) xh + B(p) u_eq at weights w */
static void nominal_rhs(const double *xh, const double *w, double u_eq, double u_as, double *d,
                        double *z)
{
    double Ap[N_STATES * N_STATES], Bp[N_STATES];
    int a, b;
    blend(w, &TP_A[0][0], N_STATES * N_STATES, N_STATES * N_STATES, Ap);
    blend(w, &TP_B[0][0], N_STATES, N_STATES, Bp);
    for (a = 0; a < N_STATES; a++) {
        double s = 0.0;
        for (b = 0; b < N_STATES; b++) {
            s += Ap[a * N_STATES + b] * xh[b];
        }
        z[a] = s + Bp[a] * u_eq;
        d[a] = z[a] + Bp[a] * u_as;
    }
}

/* The increment of the integral term over [t, t + h] (AdaptiveSMC._nominal_integral);
 * 1 on a bad step, 2 when the prediction leaves the TP domain (err says why). */
static int nominal_integral(const ModelInstance *c, const double *x, const double *w0,
                            double u_eq, double u_as, double h, double *acc, char *err)
{
    double xh[N_STATES], x2[N_STATES], x3[N_STATES], x4[N_STATES], w[N_VERTICES];
    double d1[N_STATES], d2[N_STATES], d3[N_STATES], d4[N_STATES];
    double z1[N_STATES], z2[N_STATES], z3[N_STATES], z4[N_STATES];
    double q = ceil(h / RV(c, CTRL_INTERNAL_STEP) * (1.0 - TPSMC_SUBSTEP_SLACK));
    long nsub, i;
    double dt;
    int j;
    if (!(q < TPSMC_MAX_SUBSTEPS)) {
        char a[TPSMC_FMT_SIZE], b[TPSMC_FMT_SIZE];
        tpsmc_format(err, ERR_SIZE, "communication step h = %s s needs more than 1e+09 substeps of "
                 "internal_step = %s s", tpsmc_fmt(a, h), tpsmc_fmt(b, RV(c, CTRL_INTERNAL_STEP)));
        return 1;
    }
    nsub = q < 1.0 ? 1 : (long)q;
    dt = h / (double)nsub;
    memcpy(xh, x, sizeof xh);
    memcpy(w, w0, sizeof w);
    for (j = 0; j < N_STATES; j++) {
        acc[j] = 0.0;
    }
    for (i = 0; i < nsub; i++) {
        if (i > 0 && vertex_weights(xh, w, err)) {
            return 2;
        }
        nominal_rhs(xh, w, u_eq, u_as, d1, z1);
        for (j = 0; j < N_STATES; j++) {
            x2[j] = xh[j] + (0.5 * dt) * d1[j];
        }
        if (vertex_weights(x2, w, err)) {
            return 2;
        }
        nominal_rhs(x2, w, u_eq, u_as, d2, z2);
        for (j = 0; j < N_STATES; j++) {
            x3[j] = xh[j] + (0.5 * dt) * d2[j];
        }
        if (vertex_weights(x3, w, err)) {
            return 2;
        }
        nominal_rhs(x3, w, u_eq, u_as, d3, z3);
        for (j = 0; j < N_STATES; j++) {
            x4[j] = xh[j] + dt * d3[j];
        }
        if (vertex_weights(x4, w, err)) {
            return 2;
        }
        nominal_rhs(x4, w, u_eq, u_as, d4, z4);
        for (j = 0; j < N_STATES; j++) {
            xh[j] = xh[j] + (dt / 6.0) * (d1[j] + 2.0 * (d2[j] + d3[j]) + d4[j]);
            acc[j] = acc[j] + (dt / 6.0) * (z1[j] + 2.0 * (z2[j] + z3[j]) + z4[j]);
        }
    }
    return 0;
}

fmi2Status model_do_step(ModelInstance *c, double t, double h)
{
    double x[N_STATES], xd[N_STATES], w[N_VERTICES], acc[N_STATES], integral[N_STATES], k;
    double e[N_STATES], ts = RV(c, CTRL_SAMPLE_PERIOD), hold, next = 0.0;
    char err[ERR_SIZE];
    Output o, computed;
    int j, finite = 1, sampled, status, every;
    if (inputs(c, t, x, xd, err)) {
        return tpsmc_step_error(c, t, h, "refused", "%s", err);
    }
    status = evaluate(c, t, x, xd, w, &o, &computed, &sampled, err);
    if (status == 2) {
        return tpsmc_step_diverged(c, t, h, "failed", "%s", err);
    }
    if (status) {
        return tpsmc_step_error(c, t, h, "failed", "%s", err);
    }
    for (j = 0; j < N_STATES; j++) {
        e[j] = x[j] - xd[j];
    }
    if (!sampled) { /* between sample instants: the outputs are held */
        next_sample(c, &next);
        if (t + h > next + time_tolerance(next)) {
            char a[TPSMC_FMT_SIZE], b[TPSMC_FMT_SIZE], d[TPSMC_FMT_SIZE], f[TPSMC_FMT_SIZE];
            char g[TPSMC_FMT_SIZE];
            return tpsmc_step_error(
                c, t, h, "failed", "the step from t = %s s over h = %s s passes the sample "
                "instant %s s: with sample_period = %s s the controller samples at t = %s s + "
                "k %s s and needs a communication point on each (choose h dividing "
                "sample_period, or sample_period = 0 to sample at every communication point)",
                tpsmc_fmt(a, t), tpsmc_fmt(b, h), tpsmc_fmt(d, next), tpsmc_fmt(f, ts),
                tpsmc_fmt(g, c->s.mem.sample_start), tpsmc_fmt(f, ts));
        }
        metric_advance(c, &c->s.mem.acc, t, x, e, o.u, o.sigma, o.k);
        return fmi2OK;
    }
    every = c->s.mem.every_point || (ts > 0.0 && h > ts + time_tolerance(ts));
    hold = (ts == 0.0 || every) ? h : ts;
    memcpy(integral, c->s.mem.integral, sizeof integral);
    if (IV(c, CTRL_SURFACE) == SURFACE_INTEGRAL) {  /* along the applied (held) control */
        status = nominal_integral(c, x, w, o.u_eq, o.u_as, hold, acc, err);
        if (status == 2) {
            return tpsmc_step_diverged(c, t, h, "failed", "%s", err);
        }
        if (status) {
            return tpsmc_step_error(c, t, h, "failed", "%s", err);
        }
        for (j = 0; j < N_STATES; j++) {
            integral[j] = integral[j] + acc[j];
        }
    }
    k = c->s.mem.k + hold * k_rate(c, computed.sigma, c->s.mem.k);
    for (j = 0; j < N_STATES; j++) {
        finite &= isfinite(integral[j]) != 0;
    }
    if (!isfinite(k) || !finite) {
        char a[TPSMC_FMT_SIZE], b[TPSMC_FMT_SIZE], v[VEC_TEXT];
        return tpsmc_step_diverged(c, t, h, "failed", "controller memory became non-finite at "
                                "t = %s s (k = %s, integral = %s)", tpsmc_fmt(a, t),
                                tpsmc_fmt(b, k), tpsmc_fmt_vector(v, sizeof v, integral, N_STATES));
    }
    if (!c->s.mem.has_x_init) {
        memcpy(c->s.mem.x_init, x, sizeof x);
        c->s.mem.has_x_init = 1;
    }
    memcpy(c->s.mem.integral, integral, sizeof integral);
    c->s.mem.k = k;
    if (!c->s.mem.has_held) {
        c->s.mem.sample_start = t;
    }
    to_array(&o, c->s.mem.held);
    c->s.mem.has_held = 1;
    if (IV(c, CTRL_COMPUTATION_DELAY)) {
        to_array(&computed, c->s.mem.pending);
        c->s.mem.has_pending = 1;
    }
    c->s.mem.n_samples += 1.0;
    if (every && !c->s.mem.every_point) {
        char a[TPSMC_FMT_SIZE], b[TPSMC_FMT_SIZE], d[TPSMC_FMT_SIZE];
        tpsmc_log(c, fmi2Warning, "the communication step h = %s s at t = %s s is longer than "
                  "sample_period = %s s: from t = %s s on the controller samples at every "
                  "communication point (every %s s), not every %s s; choose a communication "
                  "step that divides sample_period for the controller's own rate",
                  tpsmc_fmt(a, h), tpsmc_fmt(b, t), tpsmc_fmt(d, ts), tpsmc_fmt(b, t),
                  tpsmc_fmt(a, h), tpsmc_fmt(d, ts));
    }
    c->s.mem.every_point = every;
    metric_advance(c, &c->s.mem.acc, t, x, e, o.u, o.sigma, o.k);
    return fmi2OK;
}
