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
 *   - FMU states: a handle the host passes must be a live one of this
 *     instance (its registry, by pointer equality, before the handle is read)
 *     with an intact header (magic number, size, GUID); a serialized state
 *     must come from the same binary (size, magic, version, GUID), match its
 *     checksum and hold a state an instance can be in.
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

#define STATE_MAGIC 0x54505343u        /* "TPSC": a serialized state */
#define STATE_VERSION 3u
#define STATE_HANDLE_MAGIC 0x54505348u /* "TPSH": a live state handle */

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
    if (!c->real_deferred_known) {
        int k;
        for (k = 0; k < N_REALS; k++) {
            c->real_deferred[k] = KIND_OUTPUT == REAL_KIND[k] && model_output_deferred(k);
        }
        c->real_deferred_known = 1;
    }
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

fmi2Status glue_update_outputs(ModelInstance *c, int deferred)
{
    fmi2Status status = fmi2OK;
    if (c->s.outputs_valid == OUTPUTS_ALL || (c->s.outputs_valid && !deferred)) {
        return fmi2OK;
    }
    if (!c->s.outputs_valid) {
        if (!c->s.memory_valid) {
            model_initialize_memory(c);
            c->s.memory_valid = 1;
        }
        if (!glue_parameters_ok(c)) {
            return tpsmc_error(c, "outputs at t = %s s: the parameters are invalid (%s)",
                               tpsmc_fmt((char[TPSMC_FMT_SIZE]){0}, c->s.time),
                               c->param_error);
        }
        status = model_calculate_outputs(c);
        if (status > fmi2Warning) {
            return status;
        }
        c->s.outputs_valid = OUTPUTS_PROMPT;
    }
    if (deferred) {
        model_calculate_deferred_outputs(c);
        c->s.outputs_valid = OUTPUTS_ALL;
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
    if (kind == KIND_PARAMETER_TUNABLE && c->model_exchange &&
        c->s.phase == PHASE_STEP_COMPLETE && !c->s.me_event_mode) {
        snprintf(why, len, "%s is a tunable parameter: through Model Exchange it changes in "
                 "Event Mode only, not in Continuous-Time Mode", name);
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
    c->s.me_event_mode = c->model_exchange ? 1 : 0;  /* Model Exchange: Event Mode */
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
    fmi2Status status;
    double expected;
    char a[TPSMC_FMT_SIZE], b[TPSMC_FMT_SIZE];
    if (c->model_exchange) {
        return tpsmc_step_error(c, t, h, "refused", "this instance is Model Exchange: the "
                                "host integrates it (do_step is a Co-Simulation function)");
    }
    if (c->s.phase != PHASE_STEP_COMPLETE) {
        return tpsmc_step_error(c, t, h, "refused", "do_step before exit_initialization_mode "
                                "(phase '%s')", glue_phase_name(c->s.phase));
    }
    if (!(isfinite(h) && h > 0.0)) {
        return tpsmc_step_error(c, t, h, "refused", "communication step size h = %s s is not "
                                "allowed: it must be finite and > 0", tpsmc_fmt(a, h));
    }
    expected = c->s.time;
    if (!(isfinite(t) && fabs(t - expected) <= tpsmc_time_tolerance(expected))) {
        return tpsmc_step_error(c, t, h, "refused", "communication point t = %s s does not "
                                "continue the last step: expected t = %s s (%s)",
                                tpsmc_fmt(a, t), tpsmc_fmt(b, expected),
                                c->s.n_steps == 0 ? "the start time" : "the end of the last step");
    }
    if (c->s.stop_time_defined &&
        t + h > c->s.stop_time + tpsmc_time_tolerance(c->s.stop_time)) {
        return tpsmc_step_error(c, t, h, "refused", "the step ends past the stop time %s s of "
                                "%s", tpsmc_fmt(a, c->s.stop_time), c->host->setup_function);
    }
    if (!glue_parameters_ok(c)) {
        return tpsmc_step_error(c, t, h, "refused", "cannot step while the parameters are "
                                "invalid (%s)", c->param_error);
    }
    status = model_do_step(c, t, h);  /* a failed step leaves the memory as it was */
    if (status > fmi2Warning) {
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

/* An FMU state handle, what GetFMUstate and DeSerializeFMUstate give the host: a
 * header (the magic number, the size of the copy, the build's GUID) and the copy. */
typedef struct {
    unsigned int magic;                      /* STATE_HANDLE_MAGIC while the handle is live */
    unsigned int size;                       /* sizeof(ModelState) */
    char token[sizeof INSTANTIATION_TOKEN];  /* the GUID of the build that wrote it */
    ModelState s;
} StateHandle;

/* The serialized form: this header, then the ModelState bytes. */
typedef struct {
    unsigned int magic;                      /* STATE_MAGIC */
    unsigned int version;                    /* STATE_VERSION */
    unsigned long long size;                 /* sizeof(ModelState) */
    unsigned long long checksum;             /* FNV-1a of the ModelState bytes */
    char token[sizeof INSTANTIATION_TOKEN];
} StateHeader;

/* 64-bit FNV-1a of n bytes. */
static unsigned long long fnv1a(const unsigned char *p, size_t n)
{
    unsigned long long h = 0xcbf29ce484222325ull;
    size_t k;
    for (k = 0; k < n; k++) {
        h = (h ^ p[k]) * 0x100000001b3ull;
    }
    return h;
}

/* The registry of live handles: its index of p (compared as pointers, p is not read),
 * or c->n_states if p is not one of them. */
static size_t find_state(const ModelInstance *c, const void *p)
{
    size_t k;
    for (k = 0; k < c->n_states; k++) {
        if (c->states[k] == p) {
            return k;
        }
    }
    return c->n_states;
}

static int register_state(ModelInstance *c, void *p)
{
    if (c->n_states == c->states_capacity) {
        size_t cap = c->states_capacity == 0 ? 4 : 2 * c->states_capacity;
        void **grown;
        if (cap > ((size_t)-1) / sizeof(void *)) {
            return 0;
        }
        grown = (void **)glue_allocate(c, cap * sizeof(void *));
        if (grown == NULL) {
            return 0;
        }
        if (c->n_states > 0) {
            memcpy(grown, c->states, c->n_states * sizeof(void *));
        }
        glue_release(c, c->states);
        c->states = grown;
        c->states_capacity = cap;
    }
    c->states[c->n_states++] = p;
    return 1;
}

/* Kill and release the live handle k of the registry. */
static void release_state(ModelInstance *c, size_t k)
{
    StateHandle *h = (StateHandle *)c->states[k];
    c->states[k] = c->states[--c->n_states];
    h->magic = 0u; /* recognizably dead, should the memory be read again */
    glue_release(c, h);
}

void glue_free_all_states(ModelInstance *c)
{
    while (c->n_states > 0) {
        release_state(c, c->n_states - 1);
    }
    glue_release(c, c->states);
    c->states = NULL;
    c->states_capacity = 0;
}

/* Logs why the pointer p is refused: it is no live handle of this instance.  reuse: p
 * is *FMUstate of GetFMUstate, DeSerializeFMUstate or FreeFMUstate. */
static fmi2Status not_live(ModelInstance *c, const void *p, const char *fn, int reuse,
                           const char *outcome)
{
    return tpsmc_error(c, "%s: %s%s = %p is not a live FMU state of instance '%s': %s or %s "
                       "of this instance did not return it, or it was freed (a state of "
                       "another instance or FMU, or no state at all); %s", fn,
                       reuse ? "*" : "", c->host->state_argument, p, c->instance_name,
                       c->host->get_state_function, c->host->deserialize_function, outcome);
}

/* The live handle p of this instance, its header checked; NULL with the reason
 * logged (reuse as for not_live). */
static StateHandle *live_state(ModelInstance *c, const void *p, const char *fn, int reuse)
{
    StateHandle *h;
    size_t k;
    if (p == NULL) {
        tpsmc_error(c, "%s: %s must not be NULL", fn, c->host->state_argument);
        return NULL;
    }
    k = find_state(c, p);
    if (k == c->n_states) {
        not_live(c, p, fn, reuse, reuse ? "refused unread (a pointer to NULL asks for a new "
                                          "state)" : "refused unread");
        return NULL;
    }
    h = (StateHandle *)c->states[k];
    if (h->magic != STATE_HANDLE_MAGIC || h->size != (unsigned int)sizeof(ModelState) ||
        memcmp(h->token, INSTANTIATION_TOKEN, sizeof INSTANTIATION_TOKEN) != 0) {
        tpsmc_error(c, "%s: %s%s = %p of instance '%s' was overwritten: its header (magic "
                    "number, size, GUID) is not that of a state of %s, GUID %s", fn,
                    reuse ? "*" : "", c->host->state_argument, p, c->instance_name,
                    MODEL_IDENTIFIER_STRING, INSTANTIATION_TOKEN);
        return NULL;
    }
    return h;
}

/* Are the contents of s a state an instance can be in?  (The flags and the phase
 * select code paths; a serialized state's bytes are checked before they are used.) */
static int state_contents_ok(ModelInstance *c, const ModelState *s, const char *fn)
{
    const char *bad = NULL;
    int value = 0, k;
    if (s->phase < PHASE_INSTANTIATED || s->phase > PHASE_TERMINATED) {
        bad = "phase", value = s->phase;
    } else if (s->h_state < 0 || s->h_state > 2) {
        bad = "h_state", value = s->h_state;
    } else if (s->params_valid < 0 || s->params_valid > 2) {
        bad = "params_valid", value = s->params_valid;
    } else if (s->stop_time_defined != 0 && s->stop_time_defined != 1) {
        bad = "stop_time_defined", value = s->stop_time_defined;
    } else if (s->memory_valid != 0 && s->memory_valid != 1) {
        bad = "memory_valid", value = s->memory_valid;
    } else if (s->outputs_valid < 0 || s->outputs_valid > OUTPUTS_ALL) {
        bad = "outputs_valid", value = s->outputs_valid;
    } else if (s->me_event_mode != 0 && s->me_event_mode != (c->model_exchange ? 1 : 0)) {
        bad = "me_event_mode", value = s->me_event_mode;
    }
    for (k = 0; bad == NULL && k < N_BOOLEANS; k++) {
        if (s->b[k] != fmi2True && s->b[k] != fmi2False) {
            bad = BOOLEAN_NAME[k], value = (int)s->b[k];
        }
    }
    if (bad != NULL) {
        tpsmc_error(c, "%s: the state is not one an instance can be in: %s = %d", fn, bad,
                    value);
        return 0;
    }
    return 1;
}

/* A new handle holding s, registered; NULL (logged) when out of memory. */
static StateHandle *new_state(ModelInstance *c, const char *fn)
{
    StateHandle *h = (StateHandle *)glue_allocate(c, sizeof(StateHandle));
    if (h == NULL || !register_state(c, h)) {
        glue_release(c, h);
        tpsmc_error(c, "%s: out of memory", fn);
        return NULL;
    }
    h->magic = STATE_HANDLE_MAGIC;
    h->size = (unsigned int)sizeof(ModelState);
    memcpy(h->token, INSTANTIATION_TOKEN, sizeof INSTANTIATION_TOKEN);
    return h;
}

/* The handle *state refers to: a live one to re-use, or (*state NULL) a new one. */
static StateHandle *target_state(ModelInstance *c, void **state, const char *fn)
{
    if (state == NULL) {
        tpsmc_error(c, "%s: %s must not be NULL", fn, c->host->state_argument);
        return NULL;
    }
    if (*state != NULL) {
        return live_state(c, *state, fn, 1);
    }
    return new_state(c, fn);
}

fmi2Status glue_get_state(ModelInstance *c, void **state, const char *fn)
{
    StateHandle *h = target_state(c, state, fn);
    if (h == NULL) {
        return fmi2Error;
    }
    memcpy(&h->s, &c->s, sizeof(ModelState));
    *state = h;
    return fmi2OK;
}

fmi2Status glue_set_state(ModelInstance *c, const void *state, const char *fn)
{
    const StateHandle *h = live_state(c, state, fn, 0);
    if (h == NULL || !state_contents_ok(c, &h->s, fn)) {
        return fmi2Error;
    }
    memcpy(&c->s, &h->s, sizeof(ModelState));
    c->s.params_valid = 0;   /* re-check (and re-report) after a restore */
    c->s.outputs_valid = 0;
    return fmi2OK;
}

fmi2Status glue_free_state(ModelInstance *c, void **state, const char *fn)
{
    size_t k;
    if (state == NULL || *state == NULL) {
        return fmi2OK; /* nothing to free */
    }
    k = find_state(c, *state);
    if (k == c->n_states) {
        return not_live(c, *state, fn, 1, "nothing was freed");
    }
    release_state(c, k);
    *state = NULL;
    return fmi2OK;
}

static size_t serialized_size(void)
{
    return sizeof(StateHeader) + sizeof(ModelState);
}

fmi2Status glue_serialized_state_size(ModelInstance *c, const void *state, size_t *size,
                                      const char *fn)
{
    if (size == NULL) {
        return tpsmc_error(c, "%s: size must not be NULL", fn);
    }
    if (live_state(c, state, fn, 0) == NULL) {
        return fmi2Error;
    }
    *size = serialized_size();
    return fmi2OK;
}

fmi2Status glue_serialize(ModelInstance *c, const void *state, unsigned char *out, size_t size,
                          const char *fn)
{
    StateHeader header;
    const StateHandle *h;
    if (out == NULL) {
        return tpsmc_error(c, "%s: serializedState must not be NULL", fn);
    }
    h = live_state(c, state, fn, 0);
    if (h == NULL) {
        return fmi2Error;
    }
    if (size < serialized_size()) {
        return tpsmc_error(c, "%s: buffer of %lu bytes is too small, %lu needed", fn,
                           (unsigned long)size, (unsigned long)serialized_size());
    }
    memset(&header, 0, sizeof header);
    header.magic = STATE_MAGIC;
    header.version = STATE_VERSION;
    header.size = (unsigned long long)sizeof(ModelState);
    header.checksum = fnv1a((const unsigned char *)&h->s, sizeof(ModelState));
    memcpy(header.token, INSTANTIATION_TOKEN, sizeof INSTANTIATION_TOKEN);
    memcpy(out, &header, sizeof header);
    memcpy(out + sizeof header, &h->s, sizeof(ModelState));
    return fmi2OK;
}

fmi2Status glue_deserialize(ModelInstance *c, const unsigned char *in, size_t size,
                            void **state, const char *fn)
{
    StateHeader header;
    ModelState copy;
    StateHandle *h;
    unsigned long long sum;
    if (in == NULL || state == NULL) {
        return tpsmc_error(c, "%s: serializedState and %s must not be NULL", fn,
                           c->host->state_argument);
    }
    if (size != serialized_size()) {
        return tpsmc_error(c, "%s: %lu bytes given, a state of this FMU has %lu", fn,
                           (unsigned long)size, (unsigned long)serialized_size());
    }
    memcpy(&header, in, sizeof header);
    if (header.magic != STATE_MAGIC || header.version != STATE_VERSION ||
        header.size != (unsigned long long)sizeof(ModelState) ||
        memcmp(header.token, INSTANTIATION_TOKEN, sizeof INSTANTIATION_TOKEN) != 0) {
        return tpsmc_error(c, "%s: the bytes are not a state of this FMU (%s, GUID %s)", fn,
                           MODEL_IDENTIFIER_STRING, INSTANTIATION_TOKEN);
    }
    memcpy(&copy, in + sizeof header, sizeof(ModelState));
    sum = fnv1a((const unsigned char *)&copy, sizeof(ModelState));
    if (sum != header.checksum) {
        return tpsmc_error(c, "%s: the bytes are a state of this FMU, but corrupt: their "
                           "checksum is %016llx, the header says %016llx", fn, sum,
                           header.checksum);
    }
    if (!state_contents_ok(c, &copy, fn)) {
        return fmi2Error;
    }
    h = target_state(c, state, fn);
    if (h == NULL) {
        return fmi2Error;
    }
    h->s = copy;
    *state = h;
    return fmi2OK;
}

/* ------------------------------------------------------------------------ */
/* Model Exchange: what fmi2_me.c and fmi3_me.c share                        */

#if defined(TPSMC_MODEL_EXCHANGE)
/* Is the instance Model Exchange and after initialization in the mode (event_mode 1:
 * Event Mode, 0: Continuous-Time Mode; either: both)?  If not, log why. */
static int me_mode(ModelInstance *c, const char *fn, int event_mode, int either)
{
    if (!c->model_exchange) {
        tpsmc_error(c, "%s is a Model Exchange function; this instance is Co-Simulation", fn);
        return 0;
    }
    if (c->s.phase != PHASE_STEP_COMPLETE) {
        tpsmc_error(c, "%s is not allowed in phase '%s' (after initialization only)", fn,
                    glue_phase_name(c->s.phase));
        return 0;
    }
    if (!either && c->s.me_event_mode != event_mode) {
        tpsmc_error(c, "%s is allowed in %s only, the instance is in %s", fn,
                    event_mode ? "Event Mode" : "Continuous-Time Mode",
                    c->s.me_event_mode ? "Event Mode" : "Continuous-Time Mode");
        return 0;
    }
    return 1;
}

/* Is the instance Model Exchange, instantiated and initialized or initializing (and,
 * terminated_ok, perhaps terminated)?  If not, log why. */
static int me_running(ModelInstance *c, const char *fn, int terminated_ok)
{
    if (!c->model_exchange) {
        tpsmc_error(c, "%s is a Model Exchange function; this instance is Co-Simulation", fn);
        return 0;
    }
    if (c->s.phase == PHASE_INSTANTIATED ||
        (c->s.phase == PHASE_TERMINATED && !terminated_ok)) {
        tpsmc_error(c, "%s is not allowed in phase '%s'", fn, glue_phase_name(c->s.phase));
        return 0;
    }
    return 1;
}

/* Is n the number of continuous states and the array given?  If not, log why. */
static int me_size(ModelInstance *c, const char *fn, const void *array, size_t n)
{
    if (n != (size_t)MODEL_N_CONTINUOUS || array == NULL) {
        tpsmc_error(c, "%s: %lu values (array %s), this FMU has %d continuous states", fn,
                    (unsigned long)n, array == NULL ? "NULL" : "given", MODEL_N_CONTINUOUS);
        return 0;
    }
    return 1;
}

fmi2Status glue_me_switch(ModelInstance *c, const char *fn, int to_event_mode)
{
    if (!me_mode(c, fn, !to_event_mode, to_event_mode)) {
        return fmi2Error;
    }
    c->s.me_event_mode = to_event_mode;
    return fmi2OK;
}

fmi2Status glue_me_event_update(ModelInstance *c, const char *fn, int *next_defined,
                                double *next_time)
{
    if (!me_mode(c, fn, 1, 0)) {
        return fmi2Error;
    }
    if (!glue_parameters_ok(c)) {
        return tpsmc_error(c, "%s: the parameters are invalid (%s)", fn, c->param_error);
    }
    return model_event_update(c, next_defined, next_time);
}

fmi2Status glue_me_completed(ModelInstance *c, const char *fn, int *enter_event_mode,
                             int *terminate)
{
    if (!me_mode(c, fn, 0, 0)) {
        return fmi2Error;
    }
    *enter_event_mode = 0; /* no step events */
    *terminate = 0;
    return fmi2OK;
}

fmi2Status glue_me_set_time(ModelInstance *c, const char *fn, double t)
{
    char a[TPSMC_FMT_SIZE];
    if (!me_running(c, fn, 0)) {
        return fmi2Error;
    }
    if (!isfinite(t)) {
        return tpsmc_error(c, "%s: time = %s s is not finite", fn, tpsmc_fmt(a, t));
    }
    c->s.time = t;
    c->s.outputs_valid = 0;
    return fmi2OK;
}

fmi2Status glue_me_set_states(ModelInstance *c, const char *fn, const double *x, size_t n,
                              int either_mode)
{
    size_t k;
    if (!me_mode(c, fn, 0, either_mode) || !me_size(c, fn, x, n)) {
        return fmi2Error;
    }
    for (k = 0; k < n; k++) {
        model_continuous_states(c)[k] = x[k];
    }
    c->s.outputs_valid = 0;
    return fmi2OK;
}

fmi2Status glue_me_values(ModelInstance *c, const char *fn, double *out, size_t n, int what)
{
    size_t k;
    if (what != ME_NOMINALS && (!me_running(c, fn, what == ME_STATES))) {
        return fmi2Error;
    }
    if (what == ME_NOMINALS && !c->model_exchange) {
        return tpsmc_error(c, "%s is a Model Exchange function; this instance is "
                           "Co-Simulation", fn);
    }
    if (!me_size(c, fn, out, n)) {
        return fmi2Error;
    }
    if (what == ME_NOMINALS) {
        for (k = 0; k < n; k++) {
            out[k] = 1.0;
        }
        return fmi2OK;
    }
    if (what == ME_STATES) {
        for (k = 0; k < n; k++) {
            out[k] = model_continuous_states(c)[k];
        }
        return fmi2OK;
    }
    {
        fmi2Status status = glue_update_outputs(c, 1);
        if (status > fmi2Warning) {
            return status;
        }
        for (k = 0; k < n; k++) {
            out[k] = RV(c, MODEL_DERIVATIVES[k]);
            if (!isfinite(out[k])) {
                char a[TPSMC_FMT_SIZE], v[512];
                return tpsmc_diverged(c, "%s at t = %s s: the derivatives are not finite at "
                                      "x = %s (an input or state out of the plant's domain)",
                                      fn, tpsmc_fmt(a, c->s.time),
                                      tpsmc_fmt_vector(v, sizeof v, model_continuous_states(c),
                                                       MODEL_N_CONTINUOUS));
            }
        }
        return status;
    }
}

fmi2Status glue_me_event_indicators(ModelInstance *c, const char *fn, size_t n)
{
    if (n != 0) {
        return tpsmc_error(c, "%s: %lu event indicators asked for, this FMU has none", fn,
                           (unsigned long)n);
    }
    return fmi2OK;
}
#endif
