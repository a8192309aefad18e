/* Controller model: TP-PDC equivalent control plus adaptive (integral)
 * sliding-mode control (Zhao, Sun, Li 2013), the numerics of
 * tpsmc.runtime.control.AdaptiveSMC and tpsmc.design.tp.TPModel.vertex_weights in the same
 * floating-point operation order, with the behaviour of
 * tpsmc.runtime.units.ControllerUnit:
 *
 *   u    = u_eq + u_as,  u_eq = -(sum_i w_i(p) K_i) x,
 *   u_as = -k (C B(p))^-1 sat(sigma / psi),          p = p(x) (tp_scheduling),
 *   (N_INPUTS = m > 1: u_as = -(C B(p))^-1 [k_j sat(sigma_j / psi_j)]_j, or with
 *   switching 1 [k_j sigma_j / (||sigma|| + psi_j)]_j, (C B(p))^-1 by LU with partial
 *   pivoting: lu_factor, lu_solve of tpsmc.runtime.control),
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

/* sum_l a[l] b[l * stride], l < N_STATES (a row of C times a column of B(p)) */
static double dot_stride(const double *a, const double *b, int stride)
{
    double s = 0.0;
    int l;
    for (l = 0; l < N_STATES; l++) {
        s += a[l] * b[l * stride];
    }
    return s;
}

static double abs_sum(const double *v, int len)
{
    double s = 0.0;
    int j;
    for (j = 0; j < len; j++) {
        s += fabs(v[j]);
    }
    return s;
}

/* C B(p) (m x m, row-major) from the blended B(p) (tpsmc.runtime.control.AdaptiveSMC
 * .surface_gain) */
static void surface_gain(const double *C, const double *Bp, double *CB)
{
    int i, j;
    for (i = 0; i < N_INPUTS; i++) {
        for (j = 0; j < N_INPUTS; j++) {
            CB[i * N_INPUTS + j] = dot_stride(C + i * N_STATES, Bp + j, N_INPUTS);
        }
    }
}

/* The LU factorization with partial pivoting of the m x m matrix a (row-major, in place;
 * perm the rows, *swaps their parity) (tpsmc.runtime.control.lu_factor): 0, or 1 with the
 * column *col and its *pivot when a pivot is not above tol. */
static int lu_factor(double *a, int *perm, int *swaps, double tol, int *col, double *pivot)
{
    int i, j, k;
    *swaps = 0;
    for (i = 0; i < N_INPUTS; i++) {
        perm[i] = i;
    }
    for (k = 0; k < N_INPUTS; k++) {
        int p = k;
        double best = fabs(a[k * N_INPUTS + k]), piv;
        for (i = k + 1; i < N_INPUTS; i++) {
            double v = fabs(a[i * N_INPUTS + k]);
            if (v > best) {
                p = i;
                best = v;
            }
        }
        if (!(best > tol && best > 0.0)) {
            *col = k;
            *pivot = a[p * N_INPUTS + k];
            return 1;
        }
        if (p != k) {
            int q = perm[k];
            for (j = 0; j < N_INPUTS; j++) {
                double t = a[k * N_INPUTS + j];
                a[k * N_INPUTS + j] = a[p * N_INPUTS + j];
                a[p * N_INPUTS + j] = t;
            }
            perm[k] = perm[p];
            perm[p] = q;
            *swaps += 1;
        }
        piv = a[k * N_INPUTS + k];
        for (i = k + 1; i < N_INPUTS; i++) {
            double l = a[i * N_INPUTS + k] / piv;
            a[i * N_INPUTS + k] = l;
            for (j = k + 1; j < N_INPUTS; j++) {
                a[i * N_INPUTS + j] = a[i * N_INPUTS + j] - l * a[k * N_INPUTS + j];
            }
        }
    }
    return 0;
}

/* v = M^-1 r from lu_factor's LU and perm (tpsmc.runtime.control.lu_solve) */
static void lu_solve(const double *lu, const int *perm, const double *r, double *v)
{
    double y[N_INPUTS];
    int i, j;
    for (i = 0; i < N_INPUTS; i++) {
        y[i] = r[perm[i]];
    }
    for (i = 1; i < N_INPUTS; i++) {
        double s = y[i];
        for (j = 0; j < i; j++) {
            s = s - lu[i * N_INPUTS + j] * y[j];
        }
        y[i] = s;
    }
    for (i = N_INPUTS - 1; i >= 0; i--) {
        double s = y[i];
        for (j = i + 1; j < N_INPUTS; j++) {
            s = s - lu[i * N_INPUTS + j] * v[j];
        }
        v[i] = s / lu[i * N_INPUTS + i];
    }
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

/* The weight of vertex i (= (i_1, ..., i_N) in C order) at the grid point g. */
static double grid_weight(const int *g, int i)
{
    double wprod = 1.0;
    int rest = i, k;
    for (k = N_PARAMS - 1; k >= 0; k--) {
        const TPParameter *tp = &TP_PARAMETERS[k];
        int ik = rest % tp->n_weights;
        rest /= tp->n_weights;
        wprod *= TP_U[tp->offset + g[k] * tp->n_weights + ik];
    }
    return wprod;
}

/* The next grid point in C order (the last parameter fastest); 0 after the last. */
static int next_grid_point(int *g)
{
    int k;
    for (k = N_PARAMS - 1; k >= 0; k--) {
        if (++g[k] <= TP_PARAMETERS[k].gm1) {
            return 1;
        }
        g[k] = 0;
    }
    return 0;
}

#if N_INPUTS == 1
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
    do {
        double v = 0.0;
        for (i = 0; i < N_VERTICES; i++) {
            v += CB[i] * grid_weight(g, i);
        }
        if (first || v < *lo) {
            *lo = v;
        }
        if (first || v > *hi) {
            *hi = v;
        }
        first = 0;
    } while (next_grid_point(g));
}
#else
/* "[[a, b], [c, d]]" of the m x n matrix C into buf (messages) */
static const char *fmt_matrix(char *buf, size_t len, const double *C)
{
    size_t used = 0;
    int i;
    buf[0] = '\0';
    for (i = 0; i < N_INPUTS && used + 1 < len; i++) {
        char row[VEC_TEXT];
        tpsmc_fmt_vector(row, sizeof row, C + i * N_STATES, N_STATES);
        tpsmc_format(buf + used, len - used, "%s%s%s", i == 0 ? "[" : ", ", row,
                     i == N_INPUTS - 1 ? "]" : "");
        used = strlen(buf);
    }
    return buf;
}

/* Why C is not allowed for m > 1 inputs (tpsmc.runtime.units.surface_grid_problem): C B(p)
 * singular at a grid point, or det C B(p) of both signs on the grid; 0 if allowed. */
static int surface_grid_problem(const double *C, char *err, size_t len)
{
    double CB[N_VERTICES][N_INPUTS * N_INPUTS], first_p[N_PARAMS];
    int g[N_PARAMS];
    int i, j, k, first_sign = 0;
    for (i = 0; i < N_VERTICES; i++) {
        surface_gain(C, TP_B[i], CB[i]);
    }
    for (k = 0; k < N_PARAMS; k++) {
        g[k] = 0;
    }
    do {
        double a[N_INPUTS * N_INPUTS], Bg[N_STATES * N_INPUTS], p[N_PARAMS], pivot = 0.0;
        int perm[N_INPUTS], swaps = 0, col = 0, sign;
        for (j = 0; j < N_INPUTS * N_INPUTS; j++) {
            a[j] = 0.0;
        }
        for (j = 0; j < N_STATES * N_INPUTS; j++) {
            Bg[j] = 0.0;
        }
        for (i = 0; i < N_VERTICES; i++) {
            double wi = grid_weight(g, i);
            for (j = 0; j < N_INPUTS * N_INPUTS; j++) {
                a[j] += CB[i][j] * wi;
            }
            for (j = 0; j < N_STATES * N_INPUTS; j++) {
                Bg[j] += TP_B[i][j] * wi;
            }
        }
        for (k = 0; k < N_PARAMS; k++) {
            const TPParameter *tp = &TP_PARAMETERS[k];
            p[k] = tp->lo + (double)g[k] * ((tp->hi - tp->lo) / (double)tp->gm1);
        }
        if (lu_factor(a, perm, &swaps, TPSMC_CB_RTOL * abs_sum(C, N_INPUTS * N_STATES) *
                      abs_sum(Bg, N_STATES * N_INPUTS), &col, &pivot)) {
            char cs[2 * VEC_TEXT], ps[VEC_TEXT], num[TPSMC_FMT_SIZE];
            tpsmc_format(err, len, "C = %s is not allowed: C B(p) is singular at p = %s of the "
                         "TP grid (its LU factorization meets the pivot %s in column %d); "
                         "C B(p) must be invertible over the whole domain (Assumption 2)",
                         fmt_matrix(cs, sizeof cs, C),
                         tpsmc_fmt_vector(ps, sizeof ps, p, N_PARAMS), tpsmc_fmt(num, pivot),
                         col + 1);
            return 1;
        }
        sign = swaps % 2 ? -1 : 1;
        for (k = 0; k < N_INPUTS; k++) {
            if (a[k * N_INPUTS + k] < 0.0) {
                sign = -sign;
            }
        }
        if (first_sign == 0) {
            first_sign = sign;
            memcpy(first_p, p, sizeof p);
        } else if (sign != first_sign) {
            char cs[2 * VEC_TEXT], ps[VEC_TEXT], fs[VEC_TEXT];
            tpsmc_format(err, len, "C = %s is not allowed: det C B(p) changes sign on the TP "
                         "domain (between p = %s and p = %s), so C B(p) is singular between "
                         "them; C B(p) must be invertible over the whole domain "
                         "(Assumption 2)", fmt_matrix(cs, sizeof cs, C),
                         tpsmc_fmt_vector(fs, sizeof fs, first_p, N_PARAMS),
                         tpsmc_fmt_vector(ps, sizeof ps, p, N_PARAMS));
            return 1;
        }
    } while (next_grid_point(g));
    return 0;
}
#endif

/* Is C (to the bit) the surface last found allowed? */
static int surface_known_allowed(const ModelInstance *c, const double *C)
{
    return c->cache.has_allowed_C &&
           memcmp(c->cache.allowed_C, C, sizeof c->cache.allowed_C) == 0;
}

int model_check_parameters(ModelInstance *c, char *err, size_t len)
{
    static const char *const names[] = {"k0", "kbar", "psi", "eps", "mu"};
    const short *const idx[] = {CTRL_K0, CTRL_KBAR, CTRL_PSI, CTRL_EPS, CTRL_MU};
    double C[N_INPUTS * N_STATES];
    char num[TPSMC_FMT_SIZE];
    int j, i;
    gather(c, CTRL_C, N_INPUTS * N_STATES, C);
    for (i = 0; i < N_INPUTS; i++) {
        int any = 0;
        for (j = 0; j < N_STATES; j++) {
            any |= C[i * N_STATES + j] != 0.0;
        }
        if (!any) {
#if N_INPUTS == 1
            tpsmc_format(err, len, "invalid parameters: C = 0 gives C B(p) = 0: the surface must "
                         "be nonzero");
#else
            tpsmc_format(err, len, "invalid parameters: row %d of C is 0: C B(p) is singular; "
                         "every row of the surface must be nonzero", i + 1);
#endif
            return 1;
        }
    }
    for (i = 0; i < (int)(sizeof idx / sizeof idx[0]); i++) {
        for (j = 0; j < N_INPUTS; j++) {
            double v = RV(c, idx[i][j]);
            if (v < 0.0) {
#if N_INPUTS == 1
                tpsmc_format(err, len, "invalid parameters: %s must be finite and >= 0, got %s",
                             names[i], tpsmc_fmt(num, v));
#else
                tpsmc_format(err, len, "invalid parameters: %s[%d] must be finite and >= 0, "
                             "got %s", names[i], j + 1, tpsmc_fmt(num, v));
#endif
                return 1;
            }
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
#if N_INPUTS > 1
    if (IV(c, CTRL_SWITCHING) != SWITCHING_COMPONENTWISE &&
        IV(c, CTRL_SWITCHING) != SWITCHING_UNIT_VECTOR) {
        tpsmc_format(err, len, "invalid parameters: switching = %d is not allowed; allowed: "
                     "0 (componentwise), 1 (unit_vector)", (int)IV(c, CTRL_SWITCHING));
        return 1;
    }
    /* Assumption 2 on the TP grid */
    if (!surface_known_allowed(c, C) && surface_grid_problem(C, err, len)) {
        return 1;
    }
#else
    if (!surface_known_allowed(c, C)) {   /* Assumption 2 over the whole TP domain */
        double lo = 0.0, hi = 0.0, sumC = 0.0, maxB = 0.0, scale;
        char num2[TPSMC_FMT_SIZE], text[VEC_TEXT];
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
            tpsmc_format(err, len, "C = %s is not allowed: C B(p) ranges over [%s, %s] on the TP "
                         "domain and must stay away from 0 (C B(p) invertible, Assumption 2)",
                         tpsmc_fmt_vector(text, sizeof text, C, N_STATES), tpsmc_fmt(num, lo),
                         tpsmc_fmt(num2, hi));
            return 1;
        }
    }
#endif
    memcpy(c->cache.allowed_C, C, sizeof C);
    c->cache.has_allowed_C = 1;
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
    int j;
    memset(a, 0, sizeof *a);
    a->t_first = a->t_last = a->fx_last = a->fe_last = NAN;
    for (j = 0; j < N_INPUTS; j++) {
        a->u_last[j] = NAN;
    }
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

/* max_j |v_j| over the input channels (one input: |v|, as the Python scalar code) */
static double channel_max_abs(const double *v)
{
#if N_INPUTS == 1
    return fabs(v[0]);
#else
    double m = 0.0;
    int j;
    for (j = 0; j < N_INPUTS; j++) {
        double b = fabs(v[j]);
        if (b > m) {
            m = b;
        }
    }
    return m;
#endif
}

/* MetricAccumulator.advanced: the sample at t (state x, error e, the outputs o) */
static void metric_advance(const ModelInstance *c, MetricAcc *a, double t, const double *x,
                           const double *e, const Output *o)
{
    int finite_x = all_finite(x), finite_e = all_finite(e), finite_o = 1, j;
    double fx, fe, au;
    for (j = 0; j < N_INPUTS; j++) {
        finite_o &= isfinite(o->u[j]) && isfinite(o->sigma[j]) && isfinite(o->k[j]);
    }
    if (!(finite_x && finite_e && finite_o)) {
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
#if N_INPUTS == 1
        nsum(&a->tv_u, &a->tv_u_c, fabs(o->u[0] - a->u_last[0]));
#else
        {
            double var = 0.0;
            for (j = 0; j < N_INPUTS; j++) {
                double dj = fabs(o->u[j] - a->u_last[j]);
                nsum(&a->ch_tv_u[j], &a->ch_tv_u_c[j], dj);
                var += dj;
            }
            nsum(&a->tv_u, &a->tv_u_c, var);
        }
#endif
    }
    au = channel_max_abs(o->u);
    if (a->n == 0 || au > a->max_abs_u) {
        a->max_abs_u = au;
    }
#if N_INPUTS > 1
    for (j = 0; j < N_INPUTS; j++) {
        double b = fabs(o->u[j]);
        if (a->n == 0 || b > a->ch_max_abs_u[j]) {
            a->ch_max_abs_u[j] = b;
        }
    }
#endif
    if (t >= RV(c, CTRL_M_START_TIME)) {
        double as = channel_max_abs(o->sigma);
        if (a->n_after == 0 || as > a->max_abs_sigma) {
            a->max_abs_sigma = as;
        }
#if N_INPUTS > 1
        for (j = 0; j < N_INPUTS; j++) {
            double b = fabs(o->sigma[j]);
            if (a->n_after == 0 || b > a->ch_max_abs_sigma[j]) {
                a->ch_max_abs_sigma[j] = b;
            }
            if (b <= RV(c, CTRL_M_SIGMA_BAND)) {
                a->ch_inside[j]++;
            }
        }
#endif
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
    for (j = 0; j < N_INPUTS; j++) {
        a->u_last[j] = o->u[j];
    }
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
#if N_INPUTS > 1
    {
        int j;
        for (j = 0; j < N_INPUTS; j++) {
            RV(c, CTRL_OUT_MAX_ABS_U_CHANNEL[j]) = ok ? a->ch_max_abs_u[j] : NAN;
            RV(c, CTRL_OUT_TV_U_CHANNEL[j]) = ok ? a->ch_tv_u[j] + a->ch_tv_u_c[j] : NAN;
            RV(c, CTRL_OUT_MAX_ABS_SIGMA_CHANNEL[j]) = ok && a->n_after ? a->ch_max_abs_sigma[j]
                                                                       : NAN;
            RV(c, CTRL_OUT_SLIDING_FRACTION_CHANNEL[j]) =
                ok && a->n_after ? (double)a->ch_inside[j] / (double)a->n_after : NAN;
        }
    }
#endif
}

/* The metric outputs (per channel too for N_INPUTS > 1: the CTRL_OUT_*_CHANNEL arrays). */
static const short METRIC_OUT[] = {CTRL_OUT_ISE_X, CTRL_OUT_ISE_E, CTRL_OUT_MAX_ABS_U,
                                   CTRL_OUT_MAX_ABS_SIGMA, CTRL_OUT_TV_U, CTRL_OUT_SETTLING_TIME,
                                   CTRL_OUT_SLIDING_FRACTION, CTRL_OUT_DIVERGED,
                                   CTRL_OUT_LAST_OUTSIDE_TIME};

static void metric_nan_outputs(ModelInstance *c)
{
    size_t j;
    for (j = 0; j < sizeof METRIC_OUT / sizeof METRIC_OUT[0]; j++) {
        RV(c, METRIC_OUT[j]) = NAN;
    }
#if N_INPUTS > 1
    for (j = 0; j < N_INPUTS; j++) {
        RV(c, CTRL_OUT_MAX_ABS_U_CHANNEL[j]) = NAN;
        RV(c, CTRL_OUT_TV_U_CHANNEL[j]) = NAN;
        RV(c, CTRL_OUT_MAX_ABS_SIGMA_CHANNEL[j]) = NAN;
        RV(c, CTRL_OUT_SLIDING_FRACTION_CHANNEL[j]) = NAN;
    }
#endif
}

void model_initialize_memory(ModelInstance *c)
{
    int j;
    for (j = 0; j < N_INPUTS; j++) {
        c->s.mem.k[j] = RV(c, CTRL_K0[j]);
    }
    for (j = 0; j < N_STATES; j++) {
        c->s.mem.integral[j] = 0.0;
        c->s.mem.x_init[j] = 0.0;
    }
    c->s.mem.has_x_init = 0;
    memset(&c->s.mem.held, 0, sizeof c->s.mem.held);
    memset(&c->s.mem.pending, 0, sizeof c->s.mem.pending);
    memset(&c->s.mem.point, 0, sizeof c->s.mem.point);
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
    return tpsmc_time_tolerance(t);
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

#if N_INPUTS > 1
static double sum_squares_channels(const double *v)
{
    double s = 0.0;
    int j;
    for (j = 0; j < N_INPUTS; j++) {
        s += v[j] * v[j];
    }
    return s;
}
#endif

static int law(const ModelInstance *c, const double *x, const double *xd, const double *w,
               Output *out, char *err)
{
    double C[N_INPUTS * N_STATES], K[N_VERTICES * N_INPUTS * N_STATES];
    double Kp[N_INPUTS * N_STATES], Bp[N_STATES * N_INPUTS], e[N_STATES];
    double CB[N_INPUTS * N_INPUTS], r[N_INPUTS], sw[N_INPUTS], scale, pivot = 0.0;
    int j, perm[N_INPUTS], swaps = 0, col = 0;
    gather(c, CTRL_C, N_INPUTS * N_STATES, C);
    gather(c, CTRL_K, N_VERTICES * N_INPUTS * N_STATES, K);
    blend(w, &TP_B[0][0], N_STATES * N_INPUTS, N_STATES * N_INPUTS, Bp);
    surface_gain(C, Bp, CB);
    scale = abs_sum(C, N_INPUTS * N_STATES) * abs_sum(Bp, N_STATES * N_INPUTS);
    if (lu_factor(CB, perm, &swaps, TPSMC_CB_RTOL * scale, &col, &pivot)) {
        char num[TPSMC_FMT_SIZE], ps[VEC_TEXT];
        double p[N_PARAMS];
        tp_scheduling(x, p);
#if N_INPUTS == 1
        tpsmc_format(err, ERR_SIZE, "C B(p) = %s at p = %s is not invertible (Assumption 2); choose "
                 "C with C B(p) != 0 over the whole domain", tpsmc_fmt(num, pivot),
                 tpsmc_fmt_vector(ps, sizeof ps, p, N_PARAMS));
#else
        tpsmc_format(err, ERR_SIZE, "C B(p) at p = %s is not invertible (Assumption 2): its LU "
                     "factorization meets the pivot %s in column %d; choose C with C B(p) "
                     "nonsingular over the whole domain",
                     tpsmc_fmt_vector(ps, sizeof ps, p, N_PARAMS), tpsmc_fmt(num, pivot), col + 1);
#endif
        return 1;
    }
    blend(w, K, N_INPUTS * N_STATES, N_INPUTS * N_STATES, Kp);
    for (j = 0; j < N_INPUTS; j++) {
        out->u_eq[j] = -dot(Kp + j * N_STATES, x);
    }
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
    for (j = 0; j < N_INPUTS; j++) {
        out->sigma[j] = dot(C + j * N_STATES, e);
        out->k[j] = c->s.mem.k[j];
    }
#if N_INPUTS > 1
    if (IV(c, CTRL_SWITCHING) == SWITCHING_UNIT_VECTOR) {
        double norm = sqrt(sum_squares_channels(out->sigma));
        for (j = 0; j < N_INPUTS; j++) {
            double d = norm + RV(c, CTRL_PSI[j]);
            sw[j] = d > 0.0 ? out->sigma[j] / d : 0.0;
        }
    } else
#endif
    {
        for (j = 0; j < N_INPUTS; j++) {
            double psi = RV(c, CTRL_PSI[j]);
            sw[j] = psi > 0.0 ? sat(out->sigma[j] / psi) : sign(out->sigma[j]);
        }
    }
    for (j = 0; j < N_INPUTS; j++) {
        r[j] = -c->s.mem.k[j] * sw[j];
    }
    lu_solve(CB, perm, r, out->u_as);
    for (j = 0; j < N_INPUTS; j++) {
        out->u[j] = out->u_eq[j] + out->u_as[j];
    }
    return 0;
}

/* The samples x and xd_used(t) (ControllerUnit._inputs); 1 if an input is not finite. */
static int inputs(const ModelInstance *c, double t, double *x, double *xd, char *err)
{
    double a = RV(c, CTRL_REF_OMEGA) * t;
    /* sin(+-0) = +-0 and cos(+-0) = 1 exactly (C99 F.9.1): no call for a constant xd */
    double st = a == 0.0 ? a : sin(a), ct = a == 0.0 ? 1.0 : cos(a);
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
    for (j = 0; j < N_INPUTS; j++) {
        RV(c, CTRL_U[j]) = NAN;
        RV(c, CTRL_U_EQ[j]) = NAN;
        RV(c, CTRL_U_AS[j]) = NAN;
        RV(c, CTRL_SIGMA[j]) = NAN;
        RV(c, CTRL_K_OUT[j]) = NAN;
    }
    metric_nan_outputs(c);
}

/* The outputs at the communication point t (AdaptiveSMC.evaluate): *sampled = 1 and
 * the law's control in *computed at a sample instant, else the held outputs.
 * 0, or 1 (error) / 2 (diverged) with err. */
static int evaluate(const ModelInstance *c, double t, const double *x, const double *xd,
                    double *w, Output *out, Output *computed, int *sampled, char *err)
{
    if (!is_sample(c, t)) {
        *sampled = 0;
        *out = c->s.mem.held;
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
        int j;
        for (j = 0; j < N_INPUTS; j++) {
            out->u[j] = c->s.mem.has_pending ? c->s.mem.pending.u[j] : 0.0;
            out->u_eq[j] = c->s.mem.has_pending ? c->s.mem.pending.u_eq[j] : 0.0;
            out->u_as[j] = c->s.mem.has_pending ? c->s.mem.pending.u_as[j] : 0.0;
        }
    }
    return 0;
}

/* The communication point t into *pt: the inputs there (ControllerUnit._inputs) and the
 * outputs (evaluate).  0, or with err: 1 an input is not finite, 2 the law failed,
 * 3 diverged. */
static int point_at(const ModelInstance *c, double t, Point *pt, char *err)
{
    int status;
    pt->t = t;
    if (inputs(c, t, pt->x, pt->xd, err)) {
        return 1;
    }
    status = evaluate(c, t, pt->x, pt->xd, pt->w, &pt->out, &pt->computed, &pt->sampled, err);
    return status == 2 ? 3 : status ? 2 : 0;
}

fmi2Status model_calculate_outputs(ModelInstance *c)
{
    char err[ERR_SIZE], ts[TPSMC_FMT_SIZE];
    const Output *o = &c->s.mem.point.out;
    int j, status = point_at(c, c->s.time, &c->s.mem.point, err);
    if (status) {
        nan_outputs(c);
        if (status == 3) {
            return tpsmc_diverged(c, "outputs at t = %s s: %s", tpsmc_fmt(ts, c->s.time), err);
        }
        return tpsmc_error(c, "outputs at t = %s s: %s", tpsmc_fmt(ts, c->s.time), err);
    }
    for (j = 0; j < N_INPUTS; j++) {
        RV(c, CTRL_U[j]) = o->u[j];
        RV(c, CTRL_U_EQ[j]) = o->u_eq[j];
        RV(c, CTRL_U_AS[j]) = o->u_as[j];
        RV(c, CTRL_SIGMA[j]) = o->sigma[j];
        RV(c, CTRL_K_OUT[j]) = o->k[j];
    }
    return fmi2OK;
}

/* The deferred outputs are the metrics: those of the completed steps and of this sample. */
int model_output_deferred(int idx)
{
    size_t j;
    for (j = 0; j < sizeof METRIC_OUT / sizeof METRIC_OUT[0]; j++) {
        if (idx == METRIC_OUT[j]) {
            return 1;
        }
    }
#if N_INPUTS > 1
    for (j = 0; j < N_INPUTS; j++) {
        if (idx == CTRL_OUT_MAX_ABS_U_CHANNEL[j] || idx == CTRL_OUT_TV_U_CHANNEL[j] ||
            idx == CTRL_OUT_MAX_ABS_SIGMA_CHANNEL[j] ||
            idx == CTRL_OUT_SLIDING_FRACTION_CHANNEL[j]) {
            return 1;
        }
    }
#endif
    return 0;
}

void model_calculate_deferred_outputs(ModelInstance *c)
{
    const Point *pt = &c->s.mem.point;
    double e[N_STATES];
    MetricAcc acc = c->s.mem.acc;
    int j;
    for (j = 0; j < N_STATES; j++) {
        e[j] = pt->x[j] - pt->xd[j];
    }
    metric_advance(c, &acc, pt->t, pt->x, e, &pt->out);
    metric_outputs(c, &acc);
}

/* ---- the step (AdaptiveSMC.step, _nominal_integral, k_rate) -------------- */

/* k' of channel j with a = |sigma_j| (or ||sigma||) (tpsmc.runtime.control._k_rate) */
static double k_rate(const ModelInstance *c, int j, double a, double k)
{
    switch (IV(c, CTRL_ADAPTATION)) {
    case ADAPTATION_LINEAR:
        return RV(c, CTRL_KBAR[j]) * a;
    case ADAPTATION_SIGMA:
        if (k > RV(c, CTRL_MU[j])) {
            double d = a - RV(c, CTRL_EPS[j]);
            return RV(c, CTRL_KBAR[j]) * a * sign(d);
        }
        return RV(c, CTRL_MU[j]);
    default:
        return 0.0;
    }
}

/* d = A(p) xh + B(p) (u_eq + u_as) and z = A(p) xh + B(p) u_eq at weights w, B(p) v added
 * channel by channel */
static void nominal_rhs(const double *xh, const double *w, const double *u_eq,
                        const double *u_as, double *d, double *z)
{
    double Ap[N_STATES * N_STATES], Bp[N_STATES * N_INPUTS];
    int a, b, j;
    blend(w, &TP_A[0][0], N_STATES * N_STATES, N_STATES * N_STATES, Ap);
    blend(w, &TP_B[0][0], N_STATES * N_INPUTS, N_STATES * N_INPUTS, Bp);
    for (a = 0; a < N_STATES; a++) {
        double s = 0.0;
        for (b = 0; b < N_STATES; b++) {
            s += Ap[a * N_STATES + b] * xh[b];
        }
        for (j = 0; j < N_INPUTS; j++) {
            s = s + Bp[a * N_INPUTS + j] * u_eq[j];
        }
        z[a] = s;
        for (j = 0; j < N_INPUTS; j++) {
            s = s + Bp[a * N_INPUTS + j] * u_as[j];
        }
        d[a] = s;
    }
}

/* The increment of the integral term over [t, t + h] (AdaptiveSMC._nominal_integral);
 * 1 on a bad step, 2 when the prediction leaves the TP domain (err says why). */
static int nominal_integral(const ModelInstance *c, const double *x, const double *w0,
                            const double *u_eq, const double *u_as, double h, double *acc,
                            char *err)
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
    double acc[N_STATES], integral[N_STATES];
    double k[N_INPUTS], a_rate[N_INPUTS];
    double e[N_STATES], ts = RV(c, CTRL_SAMPLE_PERIOD), hold, next = 0.0;
    char err[ERR_SIZE];
    Point fresh;
    const Point *pt = &c->s.mem.point;
    const double *x, *xd, *w;
    const Output *op, *cp;
    int j, finite = 1, status, every;
    if (!(c->s.outputs_valid && memcmp(&pt->t, &t, sizeof t) == 0)) {
        /* the outputs at t are not current (the same t to the bit): evaluated here */
        status = point_at(c, t, &fresh, err);
        if (status == 1) {
            return tpsmc_step_error(c, t, h, "refused", "%s", err);
        }
        if (status == 3) {
            return tpsmc_step_diverged(c, t, h, "failed", "%s", err);
        }
        if (status) {
            return tpsmc_step_error(c, t, h, "failed", "%s", err);
        }
        pt = &fresh;
    }
    x = pt->x;
    xd = pt->xd;
    w = pt->w;
    op = &pt->out;
    cp = &pt->computed;
    for (j = 0; j < N_STATES; j++) {
        e[j] = x[j] - xd[j];
    }
    if (!pt->sampled) { /* between sample instants: the outputs are held */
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
        metric_advance(c, &c->s.mem.acc, t, x, e, op);
        return fmi2OK;
    }
    every = c->s.mem.every_point || (ts > 0.0 && h > ts + time_tolerance(ts));
    hold = (ts == 0.0 || every) ? h : ts;
    memcpy(integral, c->s.mem.integral, sizeof integral);
    if (IV(c, CTRL_SURFACE) == SURFACE_INTEGRAL) {  /* along the applied (held) control */
        status = nominal_integral(c, x, w, op->u_eq, op->u_as, hold, acc, err);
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
#if N_INPUTS > 1
    if (IV(c, CTRL_SWITCHING) == SWITCHING_UNIT_VECTOR) {
        double norm = sqrt(sum_squares_channels(cp->sigma));
        for (j = 0; j < N_INPUTS; j++) {
            a_rate[j] = norm;
        }
    } else
#endif
    {
        for (j = 0; j < N_INPUTS; j++) {
            a_rate[j] = fabs(cp->sigma[j]);
        }
    }
    for (j = 0; j < N_INPUTS; j++) {
        k[j] = c->s.mem.k[j] + hold * k_rate(c, j, a_rate[j], c->s.mem.k[j]);
        finite &= isfinite(k[j]) != 0;
    }
    for (j = 0; j < N_STATES; j++) {
        finite &= isfinite(integral[j]) != 0;
    }
    if (!finite) {
        char a[TPSMC_FMT_SIZE], v[VEC_TEXT], kv[VEC_TEXT];
#if N_INPUTS == 1
        tpsmc_fmt(kv, k[0]);
#else
        tpsmc_fmt_vector(kv, sizeof kv, k, N_INPUTS);
#endif
        return tpsmc_step_diverged(c, t, h, "failed", "controller memory became non-finite at "
                                "t = %s s (k = %s, integral = %s)", tpsmc_fmt(a, t),
                                kv, tpsmc_fmt_vector(v, sizeof v, integral, N_STATES));
    }
    if (!c->s.mem.has_x_init) {
        memcpy(c->s.mem.x_init, x, sizeof c->s.mem.x_init);
        c->s.mem.has_x_init = 1;
    }
    memcpy(c->s.mem.integral, integral, sizeof integral);
    memcpy(c->s.mem.k, k, sizeof k);
    if (!c->s.mem.has_held) {
        c->s.mem.sample_start = t;
    }
    c->s.mem.held = *op;
    c->s.mem.has_held = 1;
    if (IV(c, CTRL_COMPUTATION_DELAY)) {
        c->s.mem.pending = *cp;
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
    metric_advance(c, &c->s.mem.acc, t, x, e, op);
    return fmi2OK;
}
