/* Plant model: any plant of a plant file, the numerics of the generated Python plant
 * module (plant_models.codegen), plant_models.disturbance and
 * tpsmc.runtime.integrate.step_plant in the same floating-point operation order:
 *
 *   x' = f(t, x, u, w, prm)             (plant_rhs, generated in model_data.c)
 *   w(t) = w_offset + w_amplitude * eta_j,  j = floor(t / w_hold),
 *   eta_j = 2 * (SplitMix64(w_seed, j) >> 11) * 2^-53 - 1,
 *   (with PLANT_N_INPUTS > 1 inputs u, w and the generator's settings per channel),
 *
 * integrated over each communication step by classical RK4 on
 * ceil(h / internal_step) equal substeps, u held, w sampled at each
 * substep's midpoint.
 *
 * Model Exchange: the host integrates x' = f(t, x, u, w); w is a discrete state (one
 * per channel), the value of the hold interval j = floor(t / w_hold) in effect, updated
 * in Event Mode; with w_amplitude != 0 every hold boundary (j + 1) w_hold is a time event
 * (with w_amplitude = 0, w = w_offset and there is none).  The outputs der(x[i]) are
 * f(t, x, u, w) with the w output: through Co-Simulation the first RK4 stage of the
 * next step.
 */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "tpsmc_native.h"

/* No fused multiply-add: keep the rounding of the Python code (GCC: the build
 * passes -ffp-contract=off; it does not implement this pragma). */
#if defined(__clang__)
#pragma STDC FP_CONTRACT OFF
#endif

#define N PLANT_N_STATES
#define M PLANT_N_INPUTS
#define VEC_TEXT 512

/* The disturbance generator of one input channel. */
typedef struct {
    double w_offset, w_amplitude, w_hold;
    uint64_t seed;
} Channel;

typedef struct {
    double prm[PLANT_N_PARAMS_ALLOC];
    Channel ch[M];
} Params;

static void params(const ModelInstance *c, Params *p)
{
    int k;
    for (k = 0; k < PLANT_N_PARAMS; k++) {
        p->prm[k] = RV(c, PLANT_PARAM[k]);
    }
    if (PLANT_N_PARAMS == 0) {
        p->prm[0] = 0.0;
    }
    for (k = 0; k < M; k++) {
        p->ch[k].w_offset = RV(c, PLANT_W_OFFSET[k]);
        p->ch[k].w_amplitude = RV(c, PLANT_W_AMPLITUDE[k]);
        p->ch[k].w_hold = RV(c, PLANT_W_HOLD[k]);
        /* the seed modulo 2^64 (two's complement of a negative Integer) */
        p->ch[k].seed = (uint64_t)(int64_t)IV(c, PLANT_W_SEED[k]);
    }
}

/* The (j+1)-th SplitMix64 output of state seed (plant_models.disturbance). */
static uint64_t splitmix64(uint64_t seed, uint64_t j)
{
    uint64_t z = seed + (j + 1u) * UINT64_C(0x9E3779B97F4A7C15);
    z = (z ^ (z >> 30)) * UINT64_C(0xBF58476D1CE4E5B9);
    z = (z ^ (z >> 27)) * UINT64_C(0x94D049BB133111EB);
    return z ^ (z >> 31);
}

/* The value of one channel in its hold interval q = floor(t / w_hold), q < 2^63. */
static double channel_value(const Channel *p, double q)
{
    double xi = (double)(splitmix64(p->seed, (uint64_t)q) >> 11) * 0x1p-53;
    return p->w_offset + p->w_amplitude * (2.0 * xi - 1.0);
}

/* w(t) of one channel (plant_models.disturbance.Disturbance); 1 (and err) for t < 0 or an
 * index beyond 2^63. */
static int channel_disturbance(const Channel *p, double t, double *w, char *err, size_t len)
{
    double q;
    char a[TPSMC_FMT_SIZE];
    if (t < 0.0) {
        tpsmc_format(err, len, "disturbance time must be >= 0 s, got %s", tpsmc_fmt(a, t));
        return 1;
    }
    q = floor(t / p->w_hold);
    if (!(q < 9.2e18)) {
        tpsmc_format(err, len, "disturbance index floor(t / w_hold) at t = %s s is beyond 2^63",
                 tpsmc_fmt(a, t));
        return 1;
    }
    *w = channel_value(p, q);
    return 0;
}

/* w(t) of every channel (plant_models.disturbance.ChannelDisturbances) */
static int disturbance(const Params *p, double t, double *w, char *err, size_t len)
{
    int k;
    for (k = 0; k < M; k++) {
        if (channel_disturbance(&p->ch[k], t, &w[k], err, len)) {
            return 1;
        }
    }
    return 0;
}

static void rhs(const Params *p, double t, const double *x, const double *u, const double *w,
                double *dx)
{
    plant_rhs(t, x, u, w, p->prm, dx);
}

static void rk4(const Params *p, double t, double *x, const double *u, const double *w,
                double dt)
{
    double k1[N], k2[N], k3[N], k4[N], y[N];
    int j;
    rhs(p, t, x, u, w, k1);
    for (j = 0; j < N; j++) {
        y[j] = x[j] + (0.5 * dt) * k1[j];
    }
    rhs(p, t + 0.5 * dt, y, u, w, k2);
    for (j = 0; j < N; j++) {
        y[j] = x[j] + (0.5 * dt) * k2[j];
    }
    rhs(p, t + 0.5 * dt, y, u, w, k3);
    for (j = 0; j < N; j++) {
        y[j] = x[j] + dt * k3[j];
    }
    rhs(p, t + dt, y, u, w, k4);
    for (j = 0; j < N; j++) {
        x[j] = x[j] + (dt / 6.0) * (k1[j] + 2.0 * (k2[j] + k3[j]) + k4[j]);
    }
}

/* Number of RK4 substeps (tpsmc.runtime.integrate.n_substeps); 0 if absurd. */
static long n_substeps(double h, double internal_step)
{
    double q = ceil(h / internal_step * (1.0 - TPSMC_SUBSTEP_SLACK));
    if (!(q < TPSMC_MAX_SUBSTEPS)) {
        return 0;
    }
    return q < 1.0 ? 1 : (long)q;
}

int model_check_parameters(ModelInstance *c, char *err, size_t len)
{
    char num[TPSMC_FMT_SIZE], bound[TPSMC_FMT_SIZE];
    int k;
    /* every Real parameter is finite here (checked by the glue); then, as the Python
     * parameter class (plant_models.base.make_params_type): the plant file's ranges in
     * declaration order, internal_step, w_hold, w_amplitude */
    for (k = 0; k < PLANT_N_PARAMS; k++) {
        double v = RV(c, PLANT_PARAM[k]);
        if (PLANT_PARAM_HAS_MIN[k] && !(v >= PLANT_PARAM_MIN[k])) {
            tpsmc_format(err, len, "invalid parameters: %s must be >= %s, got %s",
                         PLANT_PARAM_NAME[k], tpsmc_fmt(bound, PLANT_PARAM_MIN[k]),
                         tpsmc_fmt(num, v));
            return 1;
        }
        if (PLANT_PARAM_HAS_MAX[k] && !(v <= PLANT_PARAM_MAX[k])) {
            tpsmc_format(err, len, "invalid parameters: %s must be <= %s, got %s",
                         PLANT_PARAM_NAME[k], tpsmc_fmt(bound, PLANT_PARAM_MAX[k]),
                         tpsmc_fmt(num, v));
            return 1;
        }
    }
    if (RV(c, PLANT_INTERNAL_STEP) <= 0.0) {
        tpsmc_format(err, len, "invalid parameters: internal_step must be > 0 s, got %s",
                 tpsmc_fmt(num, RV(c, PLANT_INTERNAL_STEP)));
        return 1;
    }
#if M == 1
    if (RV(c, PLANT_W_HOLD[0]) <= 0.0) {
        tpsmc_format(err, len, "invalid parameters: w_hold must be > 0 s, got %s",
                 tpsmc_fmt(num, RV(c, PLANT_W_HOLD[0])));
        return 1;
    }
    if (RV(c, PLANT_W_AMPLITUDE[0]) < 0.0) {
        tpsmc_format(err, len, "invalid parameters: w_amplitude must be >= 0, got %s",
                 tpsmc_fmt(num, RV(c, PLANT_W_AMPLITUDE[0])));
        return 1;
    }
#else
    /* per channel, in the order of the Python parameter class: every amplitude, then
     * every hold time */
    for (k = 0; k < M; k++) {
        if (RV(c, PLANT_W_AMPLITUDE[k]) < 0.0) {
            tpsmc_format(err, len, "invalid parameters: w_amplitude[%d] must be >= 0, got %s",
                         k + 1, tpsmc_fmt(num, RV(c, PLANT_W_AMPLITUDE[k])));
            return 1;
        }
    }
    for (k = 0; k < M; k++) {
        if (RV(c, PLANT_W_HOLD[k]) <= 0.0) {
            tpsmc_format(err, len, "invalid parameters: w_hold[%d] must be > 0 s, got %s",
                         k + 1, tpsmc_fmt(num, RV(c, PLANT_W_HOLD[k])));
            return 1;
        }
    }
#endif
    return 0;
}

void model_initialize_memory(ModelInstance *c)
{
    int j;
    for (j = 0; j < N; j++) {
        c->s.mem.x[j] = RV(c, PLANT_X0[j]);
    }
    c->s.mem.me_w_valid = 0;
}

/* Model Exchange: the hold interval of each channel in effect at c->s.time (a boundary
 * reached to the glue's time tolerance counts as passed) and its disturbance into the
 * memory. */
static int me_disturbance(ModelInstance *c, const Params *p, char *err, size_t len)
{
    double t = c->s.time, q;
    char a[TPSMC_FMT_SIZE];
    int k;
    if (t < 0.0) {
        tpsmc_format(err, len, "disturbance time must be >= 0 s, got %s", tpsmc_fmt(a, t));
        return 1;
    }
    for (k = 0; k < M; k++) {
        const Channel *ch = &p->ch[k];
        q = floor(t / ch->w_hold);
        if ((q + 1.0) * ch->w_hold <= t + tpsmc_time_tolerance(t)) {
            q += 1.0;
        }
        if (!(q < 9.2e18)) {
            tpsmc_format(err, len, "disturbance index floor(t / w_hold) at t = %s s is beyond "
                         "2^63", tpsmc_fmt(a, t));
            return 1;
        }
        c->s.mem.me_index[k] = q;
        c->s.mem.me_w[k] = channel_value(ch, q);
    }
    c->s.mem.me_w_valid = 1;
    return 0;
}

/* x: the state at the communication point; w: the disturbance at the midpoint
 * of the first substep after it, dt = h / ceil(h / internal_step) with h the
 * last step size (the default experiment's before the first step).  Model Exchange:
 * x at the current time, w the discrete state in effect.  The derivatives are the
 * deferred outputs (model_calculate_deferred_outputs). */
fmi2Status model_calculate_outputs(ModelInstance *c)
{
    Params p;
    char err[VEC_TEXT], ts[TPSMC_FMT_SIZE];
    double h = c->s.n_steps > 0 ? c->s.h_last : DEFAULT_STEP_SIZE, w[M];
    long n = n_substeps(h, RV(c, PLANT_INTERNAL_STEP));
    int j;
    for (j = 0; j < N; j++) {
        RV(c, PLANT_X[j]) = c->s.mem.x[j];
    }
    params(c, &p);
    if (c->model_exchange) {
        if (!c->s.mem.me_w_valid && me_disturbance(c, &p, err, sizeof err)) {
            for (j = 0; j < M; j++) {
                RV(c, PLANT_W[j]) = NAN;
            }
            return tpsmc_error(c, "w at t = %s s: %s", tpsmc_fmt(ts, c->s.time), err);
        }
        for (j = 0; j < M; j++) {
            RV(c, PLANT_W[j]) = c->s.mem.me_w[j];
        }
        return fmi2OK;
    }
    if (n == 0) {
        tpsmc_format(err, sizeof err, "step h = %s s needs more than 1e+09 substeps",
                 tpsmc_fmt(ts, h));
    }
    if (n == 0 || disturbance(&p, c->s.time + 0.5 * (h / (double)n), w, err, sizeof err)) {
        for (j = 0; j < M; j++) {
            RV(c, PLANT_W[j]) = NAN;
        }
        return tpsmc_error(c, "w at t = %s s: %s", tpsmc_fmt(ts, c->s.time), err);
    }
    for (j = 0; j < M; j++) {
        RV(c, PLANT_W[j]) = w[j];
    }
    return fmi2OK;
}

int model_output_deferred(int idx)
{
    int j;
    for (j = 0; j < N; j++) {
        if (idx == PLANT_DX[j]) {
            return 1;
        }
    }
    return 0;
}

/* der(x[i]) = f(t, x, u, w) with the w outputs (model_calculate_outputs wrote them). */
void model_calculate_deferred_outputs(ModelInstance *c)
{
    Params p;
    double dx[N], u[M], w[M];
    int j;
    params(c, &p);
    for (j = 0; j < M; j++) {
        u[j] = RV(c, PLANT_U[j]);
        w[j] = RV(c, PLANT_W[j]);
    }
    rhs(&p, c->s.time, c->s.mem.x, u, w, dx);
    for (j = 0; j < N; j++) {
        RV(c, PLANT_DX[j]) = dx[j];
    }
}

/* "failed, the plant state is kept at [x]" (for error messages only) */
static const char *kept_text(const ModelInstance *c, char *buf, size_t len)
{
    char v[VEC_TEXT];
    tpsmc_format(buf, len, "failed, the plant state is kept at %s",
                 tpsmc_fmt_vector(v, sizeof v, c->s.mem.x, N));
    return buf;
}

fmi2Status model_do_step(ModelInstance *c, double t, double h)
{
    Params p;
    double x[N], u[M], dt, w[M];
    long n = n_substeps(h, RV(c, PLANT_INTERNAL_STEP)), i;
    char a[TPSMC_FMT_SIZE], b[TPSMC_FMT_SIZE], kept[VEC_TEXT], text[VEC_TEXT], err[VEC_TEXT];
    int j, finite = 1;
    for (j = 0; j < M; j++) {
        u[j] = RV(c, PLANT_U[j]);
        if (!isfinite(u[j])) {
            return tpsmc_step_error(c, t, h, "refused", "input %s = %s is not finite",
                                    REAL_NAME[PLANT_U[j]], tpsmc_fmt(a, u[j]));
        }
    }
    if (n == 0) {
        return tpsmc_step_error(c, t, h, kept_text(c, kept, sizeof kept),
                                "h needs more than 1e+09 substeps of internal_step = %s s",
                                tpsmc_fmt(a, RV(c, PLANT_INTERNAL_STEP)));
    }
    params(c, &p);
    dt = h / (double)n;
    memcpy(x, c->s.mem.x, sizeof x);
    for (i = 0; i < n; i++) {
        double ti = t + (double)i * dt;
        if (disturbance(&p, ti + 0.5 * dt, w, err, sizeof err)) {
            return tpsmc_step_error(c, t, h, kept_text(c, kept, sizeof kept), "%s", err);
        }
        rk4(&p, ti, x, u, w, dt);
    }
    for (j = 0; j < N; j++) {
        finite &= isfinite(x[j]) != 0;
    }
    if (!finite) {
        return tpsmc_step_diverged(c, t, h, kept_text(c, kept, sizeof kept),
                                "plant state became non-finite in the step from t = %s s "
                                "to %s s (u = %s): %s", tpsmc_fmt(a, t), tpsmc_fmt(b, t + h),
#if M == 1
                                tpsmc_fmt(text, u[0]),
#else
                                tpsmc_fmt_vector(text, sizeof text, u, M),
#endif
                                tpsmc_fmt_vector(err, sizeof err, x, N));
    }
    memcpy(c->s.mem.x, x, sizeof x);
    return fmi2OK;
}

/* ------------------------------------------------------------------------ */
/* Model Exchange                                                            */

const short *const MODEL_DERIVATIVES = PLANT_DX;

double *model_continuous_states(ModelInstance *c)
{
    return c->s.mem.x;
}

fmi2Status model_event_update(ModelInstance *c, int *next_defined, double *next_time)
{
    Params p;
    char err[VEC_TEXT], ts[TPSMC_FMT_SIZE];
    int k;
    params(c, &p);
    if (me_disturbance(c, &p, err, sizeof err)) {
        return tpsmc_error(c, "event update at t = %s s: %s", tpsmc_fmt(ts, c->s.time), err);
    }
    /* the earliest hold boundary of the channels whose w varies */
    *next_defined = 0;
    *next_time = 0.0;
    for (k = 0; k < M; k++) {
        double boundary = (c->s.mem.me_index[k] + 1.0) * p.ch[k].w_hold;
        if (p.ch[k].w_amplitude != 0.0 && (!*next_defined || boundary < *next_time)) {
            *next_defined = 1;
            *next_time = boundary;
        }
    }
    c->s.outputs_valid = 0;
    return fmi2OK;
}
