/* What the FMI 2.0 and the FMI 3.0 glue of the tpsmc native FMUs share (see
 * tpsmc_native.h), written once: logging, Python-like number formatting, the
 * parameter checks, the lifecycle checks, the doStep checks and time
 * bookkeeping, and FMU state copy and serialization.  It follows
 * tpsmc.runtime.units, the behaviour of the PythonFMU units, but reports
 * failures with status codes:
 *
 *   - get/set: an output cannot be set, a fixed parameter not after
 *     initialization, nothing after Terminate; Real values are stored as
 *     given and checked where they are used;
 *   - parameters: every Real parameter finite, then the model's checks; done
 *     once after each change (leaving initialization, before a step, before
 *     computing outputs), the reason logged; while they stay invalid, steps
 *     and outputs fail with an Error status;
 *   - doStep: after initialization only, a finite step size > 0, a
 *     communication point that continues the last step
 *     (|t - expected| <= 1e-9 max(1, |expected|)), not past a defined stop
 *     time; a failed step leaves the state as it was.  The time after a step
 *     is t0 + n h while every step had the same h (as tpsmc.simulate), else
 *     t + h;
 *   - FMU states: a serialized state must come from the same binary (magic,
 *     size and instantiation token).
 *
 * The glue gives the host's logger and allocator (GlueHost); the messages name
 * the glue's functions (prefix "fmi2" or "fmi3").
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "tpsmc_native.h"

#define STATE_MAGIC 0x54505343u /* "TPSC" */
#define STATE_VERSION 1u

/* ------------------------------------------------------------------------ */
/* logging and messages                                                      */

const char *glue_status_category(fmi2Status status)
{
    switch (status) {
    case fmi2Warning: return "logStatusWarning";
    case fmi2Discard: return "logStatusDiscard";
    case fmi2Error: return "logStatusError";
    case fmi2Fatal: return "logStatusFatal";
    default: return "logAll";
    }
}

int glue_known_category(const char *cat)
{
    static const char *const known[] = {"logStatusWarning", "logStatusDiscard",
                                        "logStatusError", "logStatusFatal",
                                        TPSMC_LOG_DIVERGED, "logAll"};
    size_t k;
    if (cat == NULL) {
        return 0;
    }
    for (k = 0; k < sizeof known / sizeof known[0]; k++) {
        if (strcmp(cat, known[k]) == 0) {
            return 1;
        }
    }
    return 0;
}

/* category NULL: the category of the status */
static void vlog(ModelInstance *c, fmi2Status status, const char *category, const char *fmt,
                 va_list ap)
{
    char buf[sizeof c->last_message];
    int w = snprintf(buf, sizeof buf, "%s: ", MODEL_KIND);
    vsnprintf(buf + w, sizeof buf - (size_t)w, fmt, ap);
    if (status >= fmi2Warning) {
        memcpy(c->last_message, buf, sizeof buf);
    }
    if (c->host == NULL || c->host->log == NULL) {
        return;
    }
    if (status >= fmi2Warning || c->logging_on) {
        c->host->log(c, status, category != NULL ? category : glue_status_category(status),
                     buf);
    }
}

static fmi2Status vstep_error(ModelInstance *c, const char *category, double t, double h,
                              const char *verb, const char *fmt, va_list ap)
{
    char msg[TPSMC_MESSAGE_SIZE], ts[TPSMC_FMT_SIZE], hs[TPSMC_FMT_SIZE];
    vsnprintf(msg, sizeof msg, fmt, ap);
    tpsmc_log_category(c, fmi2Error, category, "do_step(t = %s s, h = %s s) %s: %s",
                       tpsmc_fmt(ts, t), tpsmc_fmt(hs, h), verb, msg);
    return fmi2Error;
}

fmi2Status tpsmc_step_error(ModelInstance *c, double t, double h, const char *verb,
                            const char *fmt, ...)
{
    fmi2Status status;
    va_list ap;
    va_start(ap, fmt);
    status = vstep_error(c, NULL, t, h, verb, fmt, ap);
    va_end(ap);
    return status;
}

fmi2Status tpsmc_step_diverged(ModelInstance *c, double t, double h, const char *verb,
                               const char *fmt, ...)
{
    fmi2Status status;
    va_list ap;
    va_start(ap, fmt);
    status = vstep_error(c, TPSMC_LOG_DIVERGED, t, h, verb, fmt, ap);
    va_end(ap);
    return status;
}

void tpsmc_log_category(ModelInstance *c, fmi2Status status, const char *category,
                        const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vlog(c, status, category, fmt, ap);
    va_end(ap);
}

fmi2Status tpsmc_diverged(ModelInstance *c, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vlog(c, fmi2Error, TPSMC_LOG_DIVERGED, fmt, ap);
    va_end(ap);
    return fmi2Error;
}

void tpsmc_format(char *buf, size_t len, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, len, fmt, ap);
    va_end(ap);
}

void tpsmc_log(ModelInstance *c, fmi2Status status, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vlog(c, status, NULL, fmt, ap);
    va_end(ap);
}

fmi2Status tpsmc_error(ModelInstance *c, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vlog(c, fmi2Error, NULL, fmt, ap);
    va_end(ap);
    return fmi2Error;
}

const char *tpsmc_fmt(char *buf, double v)
{
    int prec;
    if (isnan(v)) {
        return strcpy(buf, "nan");
    }
    if (isinf(v)) {
        return strcpy(buf, v > 0 ? "inf" : "-inf");
    }
    for (prec = 1; prec <= 17; prec++) {
        snprintf(buf, TPSMC_FMT_SIZE, "%.*g", prec, v);
        if (strtod(buf, NULL) == v) {
            break;
        }
    }
    if (strpbrk(buf, ".e") == NULL) {
        strcat(buf, ".0"); /* 3 -> 3.0, as Python writes a float */
    }
    return buf;
}

const char *tpsmc_fmt_vector(char *buf, size_t len, const double *v, int n)
{
    char num[TPSMC_FMT_SIZE];
    size_t used = 0;
    int k;
    if (len == 0) {
        return buf;
    }
    buf[0] = '\0';
    for (k = 0; k < n && used + 1 < len; k++) {
        int w = snprintf(buf + used, len - used, "%s%s", k == 0 ? "[" : ", ", tpsmc_fmt(num, v[k]));
        if (w < 0) {
            break;
        }
        used += (size_t)w;
    }
    if (used + 1 < len) {
        snprintf(buf + used, len - used, "%s", n == 0 ? "[]" : "]");
    }
    return buf;
}

const char *glue_phase_name(int phase)
{
    switch (phase) {
    case PHASE_INSTANTIATED: return "instantiated";
    case PHASE_INITIALIZATION: return "initialization mode";
    case PHASE_STEP_COMPLETE: return "step complete";
    case PHASE_TERMINATED: return "terminated";
    default: return "unknown";
    }
}

void *glue_allocate(ModelInstance *c, size_t n)
{
    if (c != NULL && c->host != NULL && c->host->allocate != NULL) {
        return c->host->allocate(c, n);
    }
    return calloc(1, n);
}

void glue_release(ModelInstance *c, void *p)
{
    if (p == NULL) {
        return;
    }
    if (c != NULL && c->host != NULL && c->host->release != NULL) {
        c->host->release(c, p);
    } else {
        free(p);
    }
}

/* ------------------------------------------------------------------------ */
/* start state, parameters, outputs, set                                     */

void glue_set_start_state(ModelInstance *c)
{
    memset(&c->s, 0, sizeof c->s);
    if (N_REALS > 0) {
        memcpy(c->s.r, REAL_START, sizeof(fmi2Real) * (size_t)N_REALS);
    }
    if (N_INTEGERS > 0) {
        memcpy(c->s.i, INTEGER_START, sizeof(fmi2Integer) * (size_t)N_INTEGERS);
    }
    if (N_BOOLEANS > 0) {
        memcpy(c->s.b, BOOLEAN_START, sizeof(fmi2Boolean) * (size_t)N_BOOLEANS);
    }
    c->s.phase = PHASE_INSTANTIATED;
    model_initialize_memory(c);
    c->s.memory_valid = 1;
    c->s.params_valid = 0;
    c->s.outputs_valid = 0;
    c->param_error[0] = '\0';
}

int glue_parameters_ok(ModelInstance *c)
{
    int k;
    if (c->s.params_valid == 1) {
        return 1;
    }
    if (c->s.params_valid == 2) {
        return 0;
    }
    c->param_error[0] = '\0';
    for (k = 0; k < N_REALS; k++) {
        if ((REAL_KIND[k] == KIND_PARAMETER_FIXED || REAL_KIND[k] == KIND_PARAMETER_TUNABLE) &&
            !isfinite(c->s.r[k])) {
            char num[TPSMC_FMT_SIZE];
            tpsmc_format(c->param_error, sizeof c->param_error,
                     "parameter %s = %s is not allowed: it must be finite", REAL_NAME[k],
                     tpsmc_fmt(num, c->s.r[k]));
            break;
        }
    }
    if (c->param_error[0] == '\0' &&
        model_check_parameters(c, c->param_error, sizeof c->param_error) == 0) {
        c->s.params_valid = 1;
        return 1;
    }
    if (c->param_error[0] == '\0') {
        tpsmc_format(c->param_error, sizeof c->param_error, "invalid parameters");
    }
    c->s.params_valid = 2;
    tpsmc_error(c, "%s", c->param_error);
    return 0;
}

fmi2Status glue_update_outputs(ModelInstance *c)
{
    fmi2Status status;
    if (c->s.outputs_valid) {
        return fmi2OK;
    }
    if (!c->s.memory_valid) {
        model_initialize_memory(c);
        c->s.memory_valid = 1;
    }
    if (!glue_parameters_ok(c)) {
        return tpsmc_error(c, "outputs at t = %s s: the parameters are invalid (%s)",
                           tpsmc_fmt((char[TPSMC_FMT_SIZE]){0}, c->s.time), c->param_error);
    }
    status = model_calculate_outputs(c);
    if (status <= fmi2Warning) {
        c->s.outputs_valid = 1;
    }
    return status;
}

int glue_settable(const ModelInstance *c, int kind, const char *name, char *why, size_t len)
{
    if (kind == KIND_OUTPUT) {
        snprintf(why, len, "%s is an output and cannot be set", name);
        return 0;
    }
    if (c->s.phase == PHASE_TERMINATED) {
        snprintf(why, len, "cannot set %s after %s", name, c->host->terminate_function);
        return 0;
    }
    if (kind == KIND_PARAMETER_FIXED && c->s.phase == PHASE_STEP_COMPLETE) {
        snprintf(why, len, "%s is a fixed parameter: it cannot change after initialization",
                 name);
        return 0;
    }
    return 1;
}

void glue_after_set(ModelInstance *c, int kind)
{
    c->s.outputs_valid = 0;
    if (kind != KIND_INPUT) {
        c->s.params_valid = 0;
        if (c->s.phase != PHASE_STEP_COMPLETE) {
            /* the start memory follows the parameters until initialization ends */
            c->s.memory_valid = 0;
        }
    }
}

/* ------------------------------------------------------------------------ */
/* lifecycle                                                                 */

fmi2Status glue_setup_experiment(ModelInstance *c, double start, int stop_defined, double stop)
{
    char a[TPSMC_FMT_SIZE], b[TPSMC_FMT_SIZE];
    if (c->s.phase != PHASE_INSTANTIATED || c->s.n_steps > 0) {
        return tpsmc_error(c, "setup_experiment is only allowed before initialization");
    }
    if (!isfinite(start)) {
        return tpsmc_error(c, "start time %s s is not finite", tpsmc_fmt(a, start));
    }
    if (stop_defined && !(isfinite(stop) && stop >= start)) {
        return tpsmc_error(c, "stop time %s s is not allowed: it must be finite and >= the "
                           "start time %s s", tpsmc_fmt(a, stop), tpsmc_fmt(b, start));
    }
    c->s.t_start = start;
    c->s.time = start;
    c->s.stop_time_defined = stop_defined ? 1 : 0;
    c->s.stop_time = stop_defined ? stop : 0.0;
    c->s.outputs_valid = 0;
    return fmi2OK;
}

fmi2Status glue_enter_initialization(ModelInstance *c)
{
    if (c->s.phase != PHASE_INSTANTIATED) {
        return tpsmc_error(c, "enter_initialization_mode is not allowed in phase '%s'",
                           glue_phase_name(c->s.phase));
    }
    c->s.phase = PHASE_INITIALIZATION;
    return fmi2OK;
}

fmi2Status glue_exit_initialization(ModelInstance *c, const char *enter_fn)
{
    if (c->s.phase != PHASE_INITIALIZATION) {
        return tpsmc_error(c, "exit_initialization_mode is not allowed in phase '%s' "
                           "(call %s first)", glue_phase_name(c->s.phase), enter_fn);
    }
    if (!glue_parameters_ok(c)) {
        /* stays in initialization mode: the parameters can still be corrected */
        return fmi2Error;
    }
    model_initialize_memory(c);
    c->s.memory_valid = 1;
    c->s.outputs_valid = 0;
    c->s.phase = PHASE_STEP_COMPLETE;
    return fmi2OK;
}

fmi2Status glue_terminate(ModelInstance *c, const char *fn)
{
    if (c->s.phase != PHASE_STEP_COMPLETE && c->s.phase != PHASE_INITIALIZATION) {
        return tpsmc_error(c, "%s is not allowed in phase '%s'", fn, glue_phase_name(c->s.phase));
    }
    c->s.phase = PHASE_TERMINATED;
    return fmi2OK;
}

fmi2Status glue_do_step(ModelInstance *c, double t, double h)
{
    ModelMemory saved;
    fmi2Status status;
    double expected;
    char a[TPSMC_FMT_SIZE], b[TPSMC_FMT_SIZE];
    if (c->s.phase != PHASE_STEP_COMPLETE) {
        return tpsmc_step_error(c, t, h, "refused", "do_step before exit_initialization_mode "
                                "(phase '%s')", glue_phase_name(c->s.phase));
    }
    if (!(isfinite(h) && h > 0.0)) {
        return tpsmc_step_error(c, t, h, "refused", "communication step size h = %s s is not "
                                "allowed: it must be finite and > 0", tpsmc_fmt(a, h));
    }
    expected = c->s.time;
    if (!(isfinite(t) && fabs(t - expected) <= TPSMC_TIME_RTOL * fmax(1.0, fabs(expected)))) {
        return tpsmc_step_error(c, t, h, "refused", "communication point t = %s s does not "
                                "continue the last step: expected t = %s s (%s)",
                                tpsmc_fmt(a, t), tpsmc_fmt(b, expected),
                                c->s.n_steps == 0 ? "the start time" : "the end of the last step");
    }
    if (c->s.stop_time_defined &&
        t + h > c->s.stop_time + TPSMC_TIME_RTOL * fmax(1.0, fabs(c->s.stop_time))) {
        return tpsmc_step_error(c, t, h, "refused", "the step ends past the stop time %s s of "
                                "%s", tpsmc_fmt(a, c->s.stop_time), c->host->setup_function);
    }
    if (!glue_parameters_ok(c)) {
        return tpsmc_step_error(c, t, h, "refused", "cannot step while the parameters are "
                                "invalid (%s)", c->param_error);
    }
    saved = c->s.mem; /* a failed step leaves the memory as it was */
    status = model_do_step(c, t, h);
    if (status > fmi2Warning) {
        c->s.mem = saved;
        return status;
    }
    c->s.n_steps++;
    if (c->s.h_state == 0) {
        c->s.h_fixed = h;
        c->s.h_state = 1;
    } else if (c->s.h_state == 1 && h != c->s.h_fixed) {
        c->s.h_state = 2;
    }
    if (c->s.h_state == 2) {
        c->s.time = t + h;
    } else {
        c->s.time = c->s.t_start + (double)c->s.n_steps * c->s.h_fixed;
    }
    c->s.h_last = h;
    c->s.outputs_valid = 0;
    return status;
}

/* ------------------------------------------------------------------------ */
/* FMU states                                                                */

typedef struct {
    unsigned int magic;
    unsigned int version;
    unsigned long long size;
    char token[sizeof INSTANTIATION_TOKEN];
} StateHeader;

fmi2Status glue_get_state(ModelInstance *c, void **state, const char *fn)
{
    ModelState *copy;
    if (state == NULL) {
        return tpsmc_error(c, "%s: FMUstate must not be NULL", fn);
    }
    copy = (ModelState *)*state;
    if (copy == NULL) {
        copy = (ModelState *)glue_allocate(c, sizeof(ModelState));
        if (copy == NULL) {
            return tpsmc_error(c, "%s: out of memory", fn);
        }
    }
    memcpy(copy, &c->s, sizeof(ModelState));
    *state = copy;
    return fmi2OK;
}

fmi2Status glue_set_state(ModelInstance *c, const void *state, const char *fn)
{
    if (state == NULL) {
        return tpsmc_error(c, "%s: FMUstate must not be NULL", fn);
    }
    memcpy(&c->s, state, sizeof(ModelState));
    c->s.params_valid = 0;   /* re-check (and re-report) after a restore */
    c->s.outputs_valid = 0;
    return fmi2OK;
}

fmi2Status glue_free_state(ModelInstance *c, void **state)
{
    if (state == NULL) {
        return fmi2OK;
    }
    glue_release(c, *state);
    *state = NULL;
    return fmi2OK;
}

size_t glue_serialized_size(void)
{
    return sizeof(StateHeader) + sizeof(ModelState);
}

fmi2Status glue_serialize(ModelInstance *c, const void *state, unsigned char *out, size_t size,
                          const char *fn)
{
    StateHeader header;
    if (state == NULL || out == NULL) {
        return tpsmc_error(c, "%s: FMUstate and serializedState must not be NULL", fn);
    }
    if (size < sizeof header + sizeof(ModelState)) {
        return tpsmc_error(c, "%s: buffer of %lu bytes is too small, %lu needed", fn,
                           (unsigned long)size,
                           (unsigned long)(sizeof header + sizeof(ModelState)));
    }
    memset(&header, 0, sizeof header);
    header.magic = STATE_MAGIC;
    header.version = STATE_VERSION;
    header.size = (unsigned long long)sizeof(ModelState);
    memcpy(header.token, INSTANTIATION_TOKEN, sizeof INSTANTIATION_TOKEN);
    memcpy(out, &header, sizeof header);
    memcpy(out + sizeof header, state, sizeof(ModelState));
    return fmi2OK;
}

fmi2Status glue_deserialize(ModelInstance *c, const unsigned char *in, size_t size,
                            void **state, const char *fn)
{
    StateHeader header;
    ModelState *copy;
    if (in == NULL || state == NULL) {
        return tpsmc_error(c, "%s: serializedState and FMUstate must not be NULL", fn);
    }
    if (size != sizeof header + sizeof(ModelState)) {
        return tpsmc_error(c, "%s: %lu bytes given, a state of this FMU has %lu", fn,
                           (unsigned long)size,
                           (unsigned long)(sizeof header + sizeof(ModelState)));
    }
    memcpy(&header, in, sizeof header);
    if (header.magic != STATE_MAGIC || header.version != STATE_VERSION ||
        header.size != (unsigned long long)sizeof(ModelState) ||
        memcmp(header.token, INSTANTIATION_TOKEN, sizeof INSTANTIATION_TOKEN) != 0) {
        return tpsmc_error(c, "%s: the bytes are not a state of this FMU (%s, GUID %s)", fn,
                           MODEL_IDENTIFIER_STRING, INSTANTIATION_TOKEN);
    }
    copy = (ModelState *)*state;
    if (copy == NULL) {
        copy = (ModelState *)glue_allocate(c, sizeof(ModelState));
        if (copy == NULL) {
            return tpsmc_error(c, "%s: out of memory", fn);
        }
    }
    memcpy(copy, in + sizeof header, sizeof(ModelState));
    *state = copy;
    return fmi2OK;
}
