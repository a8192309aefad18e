/* FMI 2.0 Co-Simulation glue of the tpsmc native FMUs, written once for all
 * models (see tpsmc_native.h).  It follows tpsmc.fmu_runtime, the behaviour
 * of the PythonFMU units, but reports failures with FMI status codes:
 *
 *   - instantiate: Co-Simulation only, the instantiation token (GUID) of this
 *     binary, a logger callback;
 *   - get/set: known value references; an output cannot be set, a fixed
 *     parameter not after initialization; Booleans 0/1; Real values are
 *     stored as given and checked where they are used;
 *   - parameters: every Real parameter finite, then the model's checks; done
 *     once after each change (leaving initialization, before a step, before
 *     computing outputs), the reason logged; while they stay invalid, steps
 *     and outputs fail with fmi2Error;
 *   - doStep: after initialization only, a finite step size > 0, a
 *     communication point that continues the last step
 *     (|t - expected| <= 1e-9 max(1, |expected|)), not past a defined stop
 *     time; a failed step leaves the state as it was.  The time after a step
 *     is t0 + n h while every step had the same h (as tpsmc.simulate), else
 *     t + h;
 *   - FMU states: a serialized state must come from the same binary (magic,
 *     size and instantiation token).
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "tpsmc_native.h"

#define STATE_MAGIC 0x54505343u /* "TPSC" */
#define STATE_VERSION 1u

static const char *status_category(fmi2Status status)
{
    switch (status) {
    case fmi2Warning: return "logStatusWarning";
    case fmi2Discard: return "logStatusDiscard";
    case fmi2Error: return "logStatusError";
    case fmi2Fatal: return "logStatusFatal";
    default: return "logAll";
    }
}

static void vlog(ModelInstance *c, fmi2Status status, const char *fmt, va_list ap)
{
    char buf[sizeof c->last_message];
    int w = snprintf(buf, sizeof buf, "%s: ", MODEL_KIND);
    vsnprintf(buf + w, sizeof buf - (size_t)w, fmt, ap);
    if (status >= fmi2Warning) {
        memcpy(c->last_message, buf, sizeof buf);
    }
    if (c->callbacks.logger == NULL) {
        return;
    }
    if (status >= fmi2Warning || c->logging_on) {
        /* The message is the format string (hosts that do not format variadic
         * messages show it as is); a '%' in it is doubled so that formatting
         * hosts show it unchanged. */
        char esc[2 * sizeof c->last_message];
        size_t i, k = 0;
        for (i = 0; buf[i] != '\0' && k + 2 < sizeof esc; i++) {
            if (buf[i] == '%') {
                esc[k++] = '%';
            }
            esc[k++] = buf[i];
        }
        esc[k] = '\0';
        c->callbacks.logger(c->callbacks.componentEnvironment, c->instance_name, status,
                            status_category(status), esc);
    }
}

fmi2Status tpsmc_step_error(ModelInstance *c, double t, double h, const char *verb,
                            const char *fmt, ...)
{
    char msg[TPSMC_MESSAGE_SIZE], ts[TPSMC_FMT_SIZE], hs[TPSMC_FMT_SIZE];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    return tpsmc_error(c, "do_step(t = %s s, h = %s s) %s: %s", tpsmc_fmt(ts, t),
                       tpsmc_fmt(hs, h), verb, msg);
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
    vlog(c, status, fmt, ap);
    va_end(ap);
}

fmi2Status tpsmc_error(ModelInstance *c, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vlog(c, fmi2Error, fmt, ap);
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

static const char *phase_name(int phase)
{
    switch (phase) {
    case PHASE_INSTANTIATED: return "instantiated";
    case PHASE_INITIALIZATION: return "initialization mode";
    case PHASE_STEP_COMPLETE: return "step complete";
    case PHASE_TERMINATED: return "terminated";
    default: return "unknown";
    }
}

static void *allocate(ModelInstance *c, size_t n)
{
    if (c != NULL && c->callbacks.allocateMemory != NULL) {
        return c->callbacks.allocateMemory(1, n);
    }
    return calloc(1, n);
}

static void release(ModelInstance *c, void *p)
{
    if (p == NULL) {
        return;
    }
    if (c != NULL && c->callbacks.freeMemory != NULL) {
        c->callbacks.freeMemory(p);
    } else {
        free(p);
    }
}

/* The state right after fmi2Instantiate: start values, fresh memory. */
static void set_start_state(ModelInstance *c)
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

/* Are the parameters valid?  Checked once after each change; the reason is
 * logged when found and kept in param_error. */
static int parameters_ok(ModelInstance *c)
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

#define CHECK_INSTANCE(c, fn)                                                   \
    do {                                                                        \
        if ((c) == NULL) {                                                      \
            return fmi2Error;                                                   \
        }                                                                       \
    } while (0)

/* ------------------------------------------------------------------------ */
/* common functions                                                          */

FMI2_Export const char *fmi2GetTypesPlatform(void)
{
    return fmi2TypesPlatform;
}

FMI2_Export const char *fmi2GetVersion(void)
{
    return fmi2Version;
}

FMI2_Export fmi2Status fmi2SetDebugLogging(fmi2Component comp, fmi2Boolean loggingOn,
                                           size_t nCategories, const fmi2String categories[])
{
    ModelInstance *c = (ModelInstance *)comp;
    size_t k;
    CHECK_INSTANCE(c, "fmi2SetDebugLogging");
    for (k = 0; k < nCategories; k++) {
        const char *cat = categories == NULL ? NULL : categories[k];
        if (cat == NULL || (strcmp(cat, "logStatusWarning") != 0 &&
                            strcmp(cat, "logStatusDiscard") != 0 &&
                            strcmp(cat, "logStatusError") != 0 &&
                            strcmp(cat, "logStatusFatal") != 0 && strcmp(cat, "logAll") != 0)) {
            return tpsmc_error(c, "fmi2SetDebugLogging: unknown log category '%s'; allowed: "
                               "logStatusWarning, logStatusDiscard, logStatusError, "
                               "logStatusFatal, logAll", cat == NULL ? "(null)" : cat);
        }
    }
    c->logging_on = loggingOn ? 1 : 0;
    return fmi2OK;
}

FMI2_Export fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType,
                                          fmi2String fmuGUID,
                                          fmi2String fmuResourceLocation,
                                          const fmi2CallbackFunctions *functions,
                                          fmi2Boolean visible, fmi2Boolean loggingOn)
{
    ModelInstance *c;
    const char *name = instanceName == NULL ? "" : instanceName;
    size_t len = strlen(name);
    (void)fmuResourceLocation;
    (void)visible;
    if (functions == NULL || functions->logger == NULL) {
        return NULL;
    }
    if (functions->allocateMemory != NULL) {
        c = (ModelInstance *)functions->allocateMemory(1, sizeof(ModelInstance));
    } else {
        c = (ModelInstance *)calloc(1, sizeof(ModelInstance));
    }
    if (c == NULL) {
        functions->logger(functions->componentEnvironment, name, fmi2Error, "logStatusError",
                          "%s", "fmi2Instantiate: out of memory");
        return NULL;
    }
    memset(c, 0, sizeof *c);
    c->callbacks = *functions;
    c->logging_on = loggingOn ? 1 : 0;
    c->instance_name = (char *)allocate(c, len + 1);
    if (c->instance_name == NULL) {
        release(c, c);
        return NULL;
    }
    memcpy(c->instance_name, name, len + 1);
    if (fmuType != fmi2CoSimulation) {
        tpsmc_error(c, "fmi2Instantiate: %s supports Co-Simulation only, fmuType = %d "
                    "(Model Exchange) is not allowed", MODEL_IDENTIFIER_STRING, (int)fmuType);
        release(c, c->instance_name);
        release(c, c);
        return NULL;
    }
    if (fmuGUID == NULL || strcmp(fmuGUID, INSTANTIATION_TOKEN) != 0) {
        tpsmc_error(c, "fmi2Instantiate: GUID '%s' does not match this binary's '%s' "
                    "(model description and binary of different builds)",
                    fmuGUID == NULL ? "(null)" : fmuGUID, INSTANTIATION_TOKEN);
        release(c, c->instance_name);
        release(c, c);
        return NULL;
    }
    set_start_state(c);
    tpsmc_log(c, fmi2OK, "instantiated %s", MODEL_IDENTIFIER_STRING);
    return (fmi2Component)c;
}

FMI2_Export void fmi2FreeInstance(fmi2Component comp)
{
    ModelInstance *c = (ModelInstance *)comp;
    fmi2CallbackFreeMemory free_memory;
    if (c == NULL) {
        return;
    }
    free_memory = c->callbacks.freeMemory;
    if (free_memory != NULL) {
        free_memory(c->instance_name);
        free_memory(c);
    } else {
        free(c->instance_name);
        free(c);
    }
}

FMI2_Export fmi2Status fmi2SetupExperiment(fmi2Component comp, fmi2Boolean toleranceDefined,
                                           fmi2Real tolerance, fmi2Real startTime,
                                           fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    ModelInstance *c = (ModelInstance *)comp;
    char a[TPSMC_FMT_SIZE], b[TPSMC_FMT_SIZE];
    CHECK_INSTANCE(c, "fmi2SetupExperiment");
    (void)toleranceDefined;
    (void)tolerance;
    if (c->s.phase != PHASE_INSTANTIATED || c->s.n_steps > 0) {
        return tpsmc_error(c, "setup_experiment is only allowed before initialization");
    }
    if (!isfinite(startTime)) {
        return tpsmc_error(c, "start time %s s is not finite", tpsmc_fmt(a, startTime));
    }
    if (stopTimeDefined && !(isfinite(stopTime) && stopTime >= startTime)) {
        return tpsmc_error(c, "stop time %s s is not allowed: it must be finite and >= the "
                           "start time %s s", tpsmc_fmt(a, stopTime), tpsmc_fmt(b, startTime));
    }
    c->s.t_start = startTime;
    c->s.time = startTime;
    c->s.stop_time_defined = stopTimeDefined ? 1 : 0;
    c->s.stop_time = stopTimeDefined ? stopTime : 0.0;
    c->s.outputs_valid = 0;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2EnterInitializationMode(fmi2Component comp)
{
    ModelInstance *c = (ModelInstance *)comp;
    CHECK_INSTANCE(c, "fmi2EnterInitializationMode");
    if (c->s.phase != PHASE_INSTANTIATED) {
        return tpsmc_error(c, "enter_initialization_mode is not allowed in phase '%s'",
                           phase_name(c->s.phase));
    }
    c->s.phase = PHASE_INITIALIZATION;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2ExitInitializationMode(fmi2Component comp)
{
    ModelInstance *c = (ModelInstance *)comp;
    CHECK_INSTANCE(c, "fmi2ExitInitializationMode");
    if (c->s.phase != PHASE_INITIALIZATION) {
        return tpsmc_error(c, "exit_initialization_mode is not allowed in phase '%s' "
                           "(call fmi2EnterInitializationMode first)", phase_name(c->s.phase));
    }
    if (!parameters_ok(c)) {
        /* stays in initialization mode: the parameters can still be corrected */
        return fmi2Error;
    }
    model_initialize_memory(c);
    c->s.memory_valid = 1;
    c->s.outputs_valid = 0;
    c->s.phase = PHASE_STEP_COMPLETE;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2Terminate(fmi2Component comp)
{
    ModelInstance *c = (ModelInstance *)comp;
    CHECK_INSTANCE(c, "fmi2Terminate");
    if (c->s.phase != PHASE_STEP_COMPLETE && c->s.phase != PHASE_INITIALIZATION) {
        return tpsmc_error(c, "fmi2Terminate is not allowed in phase '%s'", phase_name(c->s.phase));
    }
    c->s.phase = PHASE_TERMINATED;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2Reset(fmi2Component comp)
{
    ModelInstance *c = (ModelInstance *)comp;
    CHECK_INSTANCE(c, "fmi2Reset");
    set_start_state(c);
    return fmi2OK;
}

/* ------------------------------------------------------------------------ */
/* get and set                                                               */

/* Make the outputs current (lazily: after a set or a step). */
static fmi2Status update_outputs(ModelInstance *c)
{
    fmi2Status status;
    if (c->s.outputs_valid) {
        return fmi2OK;
    }
    if (!c->s.memory_valid) {
        model_initialize_memory(c);
        c->s.memory_valid = 1;
    }
    if (!parameters_ok(c)) {
        return tpsmc_error(c, "outputs at t = %s s: the parameters are invalid (%s)",
                           tpsmc_fmt((char[TPSMC_FMT_SIZE]){0}, c->s.time), c->param_error);
    }
    status = model_calculate_outputs(c);
    if (status <= fmi2Warning) {
        c->s.outputs_valid = 1;
    }
    return status;
}

static int needs_outputs(int kind)
{
    return kind == KIND_OUTPUT;
}

static fmi2Status check_get(ModelInstance *c, const char *fn, size_t nvr,
                            const fmi2ValueReference vr[], const void *value)
{
    if (nvr > 0 && (vr == NULL || value == NULL)) {
        return tpsmc_error(c, "%s: vr and value must not be NULL (nvr = %lu)", fn,
                           (unsigned long)nvr);
    }
    return fmi2OK;
}

/* May the variable idx of this kind be set now?  If not, write why. */
static int settable(const ModelInstance *c, int kind, const char *name, char *why, size_t len)
{
    if (kind == KIND_OUTPUT) {
        snprintf(why, len, "%s is an output and cannot be set", name);
        return 0;
    }
    if (c->s.phase == PHASE_TERMINATED) {
        snprintf(why, len, "cannot set %s after fmi2Terminate", name);
        return 0;
    }
    if (kind == KIND_PARAMETER_FIXED && c->s.phase == PHASE_STEP_COMPLETE) {
        snprintf(why, len, "%s is a fixed parameter: it cannot change after initialization",
                 name);
        return 0;
    }
    return 1;
}

static void after_set(ModelInstance *c, int kind)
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

#define DEFINE_GET(FN, TYPE, NTYPE, VR_TO, KIND, STORE, LABEL)                      \
    FMI2_Export fmi2Status FN(fmi2Component comp, const fmi2ValueReference vr[],      \
                              size_t nvr, TYPE value[])                               \
    {                                                                                 \
        ModelInstance *c = (ModelInstance *)comp;                                     \
        size_t k;                                                                     \
        fmi2Status status;                                                            \
        CHECK_INSTANCE(c, #FN);                                                       \
        status = check_get(c, #FN, nvr, vr, value);                                   \
        if (status != fmi2OK) {                                                       \
            return status;                                                            \
        }                                                                             \
        for (k = 0; k < nvr; k++) {                                                   \
            int idx = vr[k] <= (fmi2ValueReference)MAX_VR ? VR_TO[vr[k]] : -1;        \
            if (idx < 0 || NTYPE == 0) {                                              \
                return tpsmc_error(c, #FN ": unknown " LABEL " value reference %u",   \
                                   (unsigned)vr[k]);                                  \
            }                                                                         \
            if (needs_outputs(KIND[idx])) {                                           \
                status = update_outputs(c);                                           \
                if (status > fmi2Warning) {                                           \
                    return status;                                                    \
                }                                                                     \
            }                                                                         \
            value[k] = STORE[idx];                                                    \
        }                                                                             \
        return status;                                                                \
    }

DEFINE_GET(fmi2GetReal, fmi2Real, N_REALS, VR_TO_REAL, REAL_KIND, c->s.r, "Real")
DEFINE_GET(fmi2GetInteger, fmi2Integer, N_INTEGERS, VR_TO_INTEGER, INTEGER_KIND, c->s.i,
           "Integer")
DEFINE_GET(fmi2GetBoolean, fmi2Boolean, N_BOOLEANS, VR_TO_BOOLEAN, BOOLEAN_KIND, c->s.b,
           "Boolean")

FMI2_Export fmi2Status fmi2GetString(fmi2Component comp, const fmi2ValueReference vr[],
                                     size_t nvr, fmi2String value[])
{
    ModelInstance *c = (ModelInstance *)comp;
    CHECK_INSTANCE(c, "fmi2GetString");
    (void)value;
    if (nvr > 0) {
        return tpsmc_error(c, "fmi2GetString: unknown String value reference %u (this FMU has "
                           "no String variables)", vr == NULL ? 0u : (unsigned)vr[0]);
    }
    return fmi2OK;
}

/* Validation of one value before it is stored. */
/* Any Real is stored: the model reports a non-finite value where it is used
 * (as the PythonFMU units do). */
static int real_ok(fmi2Real v) { (void)v; return 1; }
static int integer_ok(fmi2Integer v) { (void)v; return 1; }
static int boolean_ok(fmi2Boolean v) { return v == fmi2True || v == fmi2False; }

#define DEFINE_SET(FN, TYPE, NTYPE, VR_TO, KIND, NAME, STORE, OK, LABEL, VFMT, VCAST, WHAT)  \
    FMI2_Export fmi2Status FN(fmi2Component comp, const fmi2ValueReference vr[],      \
                              size_t nvr, const TYPE value[])                         \
    {                                                                                 \
        ModelInstance *c = (ModelInstance *)comp;                                     \
        size_t k;                                                                     \
        fmi2Status status = fmi2OK;                                                   \
        CHECK_INSTANCE(c, #FN);                                                       \
        if (nvr > 0 && (vr == NULL || value == NULL)) {                               \
            return tpsmc_error(c, #FN ": vr and value must not be NULL (nvr = %lu)",  \
                               (unsigned long)nvr);                                   \
        }                                                                             \
        for (k = 0; k < nvr; k++) {                                                   \
            int idx = vr[k] <= (fmi2ValueReference)MAX_VR ? VR_TO[vr[k]] : -1;        \
            char why[256];                                                            \
            if (idx < 0 || NTYPE == 0) {                                              \
                status = tpsmc_error(c, #FN ": unknown " LABEL " value reference %u", \
                                     (unsigned)vr[k]);                                \
                continue;                                                             \
            }                                                                         \
            if (!settable(c, KIND[idx], NAME[idx], why, sizeof why)) {                \
                status = tpsmc_error(c, "%s (value " VFMT " refused, %s stays " VFMT ")", \
                                     why, VCAST(value[k]), NAME[idx], VCAST(STORE[idx])); \
                continue;                                                             \
            }                                                                         \
            if (!OK(value[k])) {                                                      \
                status = tpsmc_error(c, "cannot set %s = " VFMT ": " WHAT, NAME[idx], \
                                     VCAST(value[k]));                                \
                continue;                                                             \
            }                                                                         \
            STORE[idx] = value[k];                                                    \
            after_set(c, KIND[idx]);                                                  \
        }                                                                             \
        return status;                                                                \
    }

DEFINE_SET(fmi2SetReal, fmi2Real, N_REALS, VR_TO_REAL, REAL_KIND, REAL_NAME, c->s.r, real_ok,
           "Real", "%.17g", (double), "")
DEFINE_SET(fmi2SetInteger, fmi2Integer, N_INTEGERS, VR_TO_INTEGER, INTEGER_KIND, INTEGER_NAME,
           c->s.i, integer_ok, "Integer", "%d", (int), "")
DEFINE_SET(fmi2SetBoolean, fmi2Boolean, N_BOOLEANS, VR_TO_BOOLEAN, BOOLEAN_KIND, BOOLEAN_NAME,
           c->s.b, boolean_ok, "Boolean", "%d", (int), "it must be 0 (false) or 1 (true)")

FMI2_Export fmi2Status fmi2SetString(fmi2Component comp, const fmi2ValueReference vr[],
                                     size_t nvr, const fmi2String value[])
{
    ModelInstance *c = (ModelInstance *)comp;
    CHECK_INSTANCE(c, "fmi2SetString");
    (void)value;
    if (nvr > 0) {
        return tpsmc_error(c, "fmi2SetString: unknown String value reference %u (this FMU has "
                           "no String variables)", vr == NULL ? 0u : (unsigned)vr[0]);
    }
    return fmi2OK;
}

/* ------------------------------------------------------------------------ */
/* FMU states                                                                */

typedef struct {
    unsigned int magic;
    unsigned int version;
    unsigned long long size;
    char token[sizeof INSTANTIATION_TOKEN];
} StateHeader;

FMI2_Export fmi2Status fmi2GetFMUstate(fmi2Component comp, fmi2FMUstate *FMUstate)
{
    ModelInstance *c = (ModelInstance *)comp;
    ModelState *copy;
    CHECK_INSTANCE(c, "fmi2GetFMUstate");
    if (FMUstate == NULL) {
        return tpsmc_error(c, "fmi2GetFMUstate: FMUstate must not be NULL");
    }
    copy = (ModelState *)*FMUstate;
    if (copy == NULL) {
        copy = (ModelState *)allocate(c, sizeof(ModelState));
        if (copy == NULL) {
            return tpsmc_error(c, "fmi2GetFMUstate: out of memory");
        }
    }
    memcpy(copy, &c->s, sizeof(ModelState));
    *FMUstate = (fmi2FMUstate)copy;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2SetFMUstate(fmi2Component comp, fmi2FMUstate FMUstate)
{
    ModelInstance *c = (ModelInstance *)comp;
    CHECK_INSTANCE(c, "fmi2SetFMUstate");
    if (FMUstate == NULL) {
        return tpsmc_error(c, "fmi2SetFMUstate: FMUstate must not be NULL");
    }
    memcpy(&c->s, FMUstate, sizeof(ModelState));
    c->s.params_valid = 0;   /* re-check (and re-report) after a restore */
    c->s.outputs_valid = 0;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2FreeFMUstate(fmi2Component comp, fmi2FMUstate *FMUstate)
{
    ModelInstance *c = (ModelInstance *)comp;
    CHECK_INSTANCE(c, "fmi2FreeFMUstate");
    if (FMUstate == NULL) {
        return fmi2OK;
    }
    release(c, *FMUstate);
    *FMUstate = NULL;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2SerializedFMUstateSize(fmi2Component comp, fmi2FMUstate FMUstate,
                                                  size_t *size)
{
    ModelInstance *c = (ModelInstance *)comp;
    CHECK_INSTANCE(c, "fmi2SerializedFMUstateSize");
    (void)FMUstate;
    if (size == NULL) {
        return tpsmc_error(c, "fmi2SerializedFMUstateSize: size must not be NULL");
    }
    *size = sizeof(StateHeader) + sizeof(ModelState);
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2SerializeFMUstate(fmi2Component comp, fmi2FMUstate FMUstate,
                                             fmi2Byte serializedState[], size_t size)
{
    ModelInstance *c = (ModelInstance *)comp;
    StateHeader header;
    CHECK_INSTANCE(c, "fmi2SerializeFMUstate");
    if (FMUstate == NULL || serializedState == NULL) {
        return tpsmc_error(c, "fmi2SerializeFMUstate: FMUstate and serializedState must not be "
                           "NULL");
    }
    if (size < sizeof header + sizeof(ModelState)) {
        return tpsmc_error(c, "fmi2SerializeFMUstate: buffer of %lu bytes is too small, %lu "
                           "needed", (unsigned long)size,
                           (unsigned long)(sizeof header + sizeof(ModelState)));
    }
    memset(&header, 0, sizeof header);
    header.magic = STATE_MAGIC;
    header.version = STATE_VERSION;
    header.size = (unsigned long long)sizeof(ModelState);
    memcpy(header.token, INSTANTIATION_TOKEN, sizeof INSTANTIATION_TOKEN);
    memcpy(serializedState, &header, sizeof header);
    memcpy(serializedState + sizeof header, FMUstate, sizeof(ModelState));
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2DeSerializeFMUstate(fmi2Component comp,
                                               const fmi2Byte serializedState[], size_t size,
                                               fmi2FMUstate *FMUstate)
{
    ModelInstance *c = (ModelInstance *)comp;
    StateHeader header;
    ModelState *copy;
    CHECK_INSTANCE(c, "fmi2DeSerializeFMUstate");
    if (serializedState == NULL || FMUstate == NULL) {
        return tpsmc_error(c, "fmi2DeSerializeFMUstate: serializedState and FMUstate must not "
                           "be NULL");
    }
    if (size != sizeof header + sizeof(ModelState)) {
        return tpsmc_error(c, "fmi2DeSerializeFMUstate: %lu bytes given, a state of this FMU "
                           "has %lu", (unsigned long)size,
                           (unsigned long)(sizeof header + sizeof(ModelState)));
    }
    memcpy(&header, serializedState, sizeof header);
    if (header.magic != STATE_MAGIC || header.version != STATE_VERSION ||
        header.size != (unsigned long long)sizeof(ModelState) ||
        memcmp(header.token, INSTANTIATION_TOKEN, sizeof INSTANTIATION_TOKEN) != 0) {
        return tpsmc_error(c, "fmi2DeSerializeFMUstate: the bytes are not a state of this FMU "
                           "(%s, GUID %s)", MODEL_IDENTIFIER_STRING, INSTANTIATION_TOKEN);
    }
    copy = (ModelState *)*FMUstate;
    if (copy == NULL) {
        copy = (ModelState *)allocate(c, sizeof(ModelState));
        if (copy == NULL) {
            return tpsmc_error(c, "fmi2DeSerializeFMUstate: out of memory");
        }
    }
    memcpy(copy, serializedState + sizeof header, sizeof(ModelState));
    *FMUstate = (fmi2FMUstate)copy;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2GetDirectionalDerivative(fmi2Component comp,
                                                    const fmi2ValueReference vUnknown_ref[],
                                                    size_t nUnknown,
                                                    const fmi2ValueReference vKnown_ref[],
                                                    size_t nKnown, const fmi2Real dvKnown[],
                                                    fmi2Real dvUnknown[])
{
    ModelInstance *c = (ModelInstance *)comp;
    CHECK_INSTANCE(c, "fmi2GetDirectionalDerivative");
    (void)vUnknown_ref;
    (void)nUnknown;
    (void)vKnown_ref;
    (void)nKnown;
    (void)dvKnown;
    (void)dvUnknown;
    return tpsmc_error(c, "fmi2GetDirectionalDerivative is not supported "
                       "(providesDirectionalDerivative = false)");
}

/* ------------------------------------------------------------------------ */
/* Co-Simulation                                                             */

FMI2_Export fmi2Status fmi2SetRealInputDerivatives(fmi2Component comp,
                                                   const fmi2ValueReference vr[], size_t nvr,
                                                   const fmi2Integer order[],
                                                   const fmi2Real value[])
{
    ModelInstance *c = (ModelInstance *)comp;
    CHECK_INSTANCE(c, "fmi2SetRealInputDerivatives");
    (void)vr;
    (void)order;
    (void)value;
    if (nvr == 0) {
        return fmi2OK;
    }
    return tpsmc_error(c, "fmi2SetRealInputDerivatives is not supported "
                       "(canInterpolateInputs = false)");
}

FMI2_Export fmi2Status fmi2GetRealOutputDerivatives(fmi2Component comp,
                                                    const fmi2ValueReference vr[], size_t nvr,
                                                    const fmi2Integer order[],
                                                    fmi2Real value[])
{
    ModelInstance *c = (ModelInstance *)comp;
    CHECK_INSTANCE(c, "fmi2GetRealOutputDerivatives");
    (void)vr;
    (void)order;
    (void)value;
    if (nvr == 0) {
        return fmi2OK;
    }
    return tpsmc_error(c, "fmi2GetRealOutputDerivatives is not supported "
                       "(maxOutputDerivativeOrder = 0)");
}

FMI2_Export fmi2Status fmi2DoStep(fmi2Component comp, fmi2Real currentCommunicationPoint,
                                  fmi2Real communicationStepSize,
                                  fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    ModelInstance *c = (ModelInstance *)comp;
    ModelMemory saved;
    fmi2Status status;
    double t = currentCommunicationPoint;
    double h = communicationStepSize;
    double expected;
    char a[TPSMC_FMT_SIZE], b[TPSMC_FMT_SIZE];
    CHECK_INSTANCE(c, "fmi2DoStep");
    (void)noSetFMUStatePriorToCurrentPoint;
    if (c->s.phase != PHASE_STEP_COMPLETE) {
        return tpsmc_step_error(c, t, h, "refused", "do_step before exit_initialization_mode "
                                "(phase '%s')", phase_name(c->s.phase));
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
                                "fmi2SetupExperiment", tpsmc_fmt(a, c->s.stop_time));
    }
    if (!parameters_ok(c)) {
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

FMI2_Export fmi2Status fmi2CancelStep(fmi2Component comp)
{
    ModelInstance *c = (ModelInstance *)comp;
    CHECK_INSTANCE(c, "fmi2CancelStep");
    return tpsmc_error(c, "fmi2CancelStep: fmi2DoStep never returns fmi2Pending, there is no "
                       "step to cancel");
}

FMI2_Export fmi2Status fmi2GetStatus(fmi2Component comp, const fmi2StatusKind s,
                                     fmi2Status *value)
{
    ModelInstance *c = (ModelInstance *)comp;
    CHECK_INSTANCE(c, "fmi2GetStatus");
    (void)value;
    return tpsmc_error(c, "fmi2GetStatus: status kind %d is not available (steps are "
                       "synchronous)", (int)s);
}

FMI2_Export fmi2Status fmi2GetRealStatus(fmi2Component comp, const fmi2StatusKind s,
                                         fmi2Real *value)
{
    ModelInstance *c = (ModelInstance *)comp;
    CHECK_INSTANCE(c, "fmi2GetRealStatus");
    if (s == fmi2LastSuccessfulTime && value != NULL) {
        *value = c->s.time;
        return fmi2OK;
    }
    return tpsmc_error(c, "fmi2GetRealStatus: status kind %d is not available; allowed: %d "
                       "(fmi2LastSuccessfulTime)", (int)s, (int)fmi2LastSuccessfulTime);
}

FMI2_Export fmi2Status fmi2GetIntegerStatus(fmi2Component comp, const fmi2StatusKind s,
                                            fmi2Integer *value)
{
    ModelInstance *c = (ModelInstance *)comp;
    CHECK_INSTANCE(c, "fmi2GetIntegerStatus");
    (void)value;
    return tpsmc_error(c, "fmi2GetIntegerStatus: status kind %d is not available", (int)s);
}

FMI2_Export fmi2Status fmi2GetBooleanStatus(fmi2Component comp, const fmi2StatusKind s,
                                            fmi2Boolean *value)
{
    ModelInstance *c = (ModelInstance *)comp;
    CHECK_INSTANCE(c, "fmi2GetBooleanStatus");
    if (s == fmi2Terminated && value != NULL) {
        *value = fmi2False;
        return fmi2OK;
    }
    return tpsmc_error(c, "fmi2GetBooleanStatus: status kind %d is not available; allowed: %d "
                       "(fmi2Terminated)", (int)s, (int)fmi2Terminated);
}

FMI2_Export fmi2Status fmi2GetStringStatus(fmi2Component comp, const fmi2StatusKind s,
                                           fmi2String *value)
{
    ModelInstance *c = (ModelInstance *)comp;
    CHECK_INSTANCE(c, "fmi2GetStringStatus");
    (void)value;
    return tpsmc_error(c, "fmi2GetStringStatus: status kind %d is not available", (int)s);
}
