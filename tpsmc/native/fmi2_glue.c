/* FMI 2.0 Co-Simulation glue of the tpsmc native FMUs, written once for all
 * models (see tpsmc_native.h); what it shares with the FMI 3.0 glue
 * (fmi3_glue.c) is in glue_common.c.  Here: the FMI 2.0 entry points,
 * instantiation (Co-Simulation, and Model Exchange for the models that provide it,
 * whose functions are in fmi2_me.c; the binary's GUID, a logger, the host's
 * allocator), get/set of the scalar variables by value reference, and the
 * delivery of messages to the host's variadic logger.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "tpsmc_native.h"

/* An FMI 2.0 instance: the model instance and the host's callbacks. */
typedef struct {
    ModelInstance m;   /* first: a ModelInstance * is an Fmi2Instance * */
    fmi2CallbackFunctions callbacks;
} Fmi2Instance;

static void host_log(ModelInstance *m, fmi2Status status, const char *category,
                     const char *message)
{
    const Fmi2Instance *c = (const Fmi2Instance *)m;
    /* The message is the format string (hosts that do not format variadic
     * messages show it as is); a '%' in it is doubled so that formatting
     * hosts show it unchanged. */
    char esc[2 * TPSMC_MESSAGE_SIZE];
    size_t i, k = 0;
    for (i = 0; message[i] != '\0' && k + 2 < sizeof esc; i++) {
        if (message[i] == '%') {
            esc[k++] = '%';
        }
        esc[k++] = message[i];
    }
    esc[k] = '\0';
    c->callbacks.logger(c->callbacks.componentEnvironment, m->instance_name, status, category,
                        esc);
}

static void *host_allocate(ModelInstance *m, size_t n)
{
    const Fmi2Instance *c = (const Fmi2Instance *)m;
    if (c->callbacks.allocateMemory != NULL) {
        return c->callbacks.allocateMemory(1, n);
    }
    return calloc(1, n);
}

static void host_release(ModelInstance *m, void *p)
{
    const Fmi2Instance *c = (const Fmi2Instance *)m;
    if (c->callbacks.freeMemory != NULL) {
        c->callbacks.freeMemory(p);
    } else {
        free(p);
    }
}

static const GlueHost FMI2_HOST = {host_log, host_allocate, host_release,
                                   "fmi2SetupExperiment", "fmi2Terminate", "fmi2GetFMUstate",
                                   "fmi2DeSerializeFMUstate", "FMUstate", "fmi2"};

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
        if (!glue_known_category(cat)) {
            return tpsmc_error(c, "fmi2SetDebugLogging: unknown log category '%s'; allowed: "
                               "logStatusWarning, logStatusDiscard, logStatusError, "
                               "logStatusFatal, " TPSMC_LOG_DIVERGED ", logAll",
                               cat == NULL ? "(null)" : cat);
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
    Fmi2Instance *f;
    ModelInstance *c;
    const char *name = instanceName == NULL ? "" : instanceName;
    size_t len = strlen(name);
    (void)fmuResourceLocation;
    (void)visible;
    if (functions == NULL || functions->logger == NULL) {
        return NULL;
    }
    if (functions->allocateMemory != NULL) {
        f = (Fmi2Instance *)functions->allocateMemory(1, sizeof(Fmi2Instance));
    } else {
        f = (Fmi2Instance *)calloc(1, sizeof(Fmi2Instance));
    }
    if (f == NULL) {
        functions->logger(functions->componentEnvironment, name, fmi2Error, "logStatusError",
                          "%s", "fmi2Instantiate: out of memory");
        return NULL;
    }
    memset(f, 0, sizeof *f);
    f->callbacks = *functions;
    c = &f->m;
    c->host = &FMI2_HOST;
    c->logging_on = loggingOn ? 1 : 0;
    c->instance_name = (char *)glue_allocate(c, len + 1);
    if (c->instance_name == NULL) {
        glue_release(c, f);
        return NULL;
    }
    memcpy(c->instance_name, name, len + 1);
#if defined(TPSMC_MODEL_EXCHANGE)
    /* the model provides Model Exchange too (fmi2_me.c) */
    c->model_exchange = fmuType == fmi2ModelExchange;
    if (fmuType != fmi2CoSimulation && fmuType != fmi2ModelExchange) {
#else
    if (fmuType != fmi2CoSimulation) {
#endif
        tpsmc_error(c, "fmi2Instantiate: fmuType = %d is not allowed: %s supports %s",
                    (int)fmuType, MODEL_IDENTIFIER_STRING,
#if defined(TPSMC_MODEL_EXCHANGE)
                    "Model Exchange (0) and Co-Simulation (1)"
#else
                    "Co-Simulation (1) only"
#endif
        );
        glue_release(c, c->instance_name);
        glue_release(c, f);
        return NULL;
    }
    if (fmuGUID == NULL || strcmp(fmuGUID, INSTANTIATION_TOKEN) != 0) {
        tpsmc_error(c, "fmi2Instantiate: GUID '%s' does not match this binary's '%s' "
                    "(model description and binary of different builds)",
                    fmuGUID == NULL ? "(null)" : fmuGUID, INSTANTIATION_TOKEN);
        glue_release(c, c->instance_name);
        glue_release(c, f);
        return NULL;
    }
    glue_set_start_state(c);
    tpsmc_log(c, fmi2OK, "instantiated %s", MODEL_IDENTIFIER_STRING);
    return (fmi2Component)f;
}

FMI2_Export void fmi2FreeInstance(fmi2Component comp)
{
    ModelInstance *c = (ModelInstance *)comp;
    if (c == NULL) {
        return;
    }
    glue_free_all_states(c);
    glue_release(c, c->instance_name);
    glue_release(c, c);
}

FMI2_Export fmi2Status fmi2SetupExperiment(fmi2Component comp, fmi2Boolean toleranceDefined,
                                           fmi2Real tolerance, fmi2Real startTime,
                                           fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    ModelInstance *c = (ModelInstance *)comp;
    CHECK_INSTANCE(c, "fmi2SetupExperiment");
    (void)toleranceDefined;
    (void)tolerance;
    return glue_setup_experiment(c, startTime, stopTimeDefined ? 1 : 0, stopTime);
}

FMI2_Export fmi2Status fmi2EnterInitializationMode(fmi2Component comp)
{
    ModelInstance *c = (ModelInstance *)comp;
    CHECK_INSTANCE(c, "fmi2EnterInitializationMode");
    return glue_enter_initialization(c);
}

FMI2_Export fmi2Status fmi2ExitInitializationMode(fmi2Component comp)
{
    ModelInstance *c = (ModelInstance *)comp;
    CHECK_INSTANCE(c, "fmi2ExitInitializationMode");
    return glue_exit_initialization(c, "fmi2EnterInitializationMode");
}

FMI2_Export fmi2Status fmi2Terminate(fmi2Component comp)
{
    ModelInstance *c = (ModelInstance *)comp;
    CHECK_INSTANCE(c, "fmi2Terminate");
    return glue_terminate(c, "fmi2Terminate");
}

FMI2_Export fmi2Status fmi2Reset(fmi2Component comp)
{
    ModelInstance *c = (ModelInstance *)comp;
    CHECK_INSTANCE(c, "fmi2Reset");
    glue_set_start_state(c);
    return fmi2OK;
}

/* ------------------------------------------------------------------------ */
/* get and set                                                               */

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

/* DEFERRED(idx): is the output idx of the type one of the model's deferred outputs? */
#define DEFINE_GET(FN, TYPE, NTYPE, VR_TO, KIND, STORE, LABEL, DEFERRED)            \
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
            if (needs_outputs(KIND[idx]) && c->s.outputs_valid != OUTPUTS_ALL &&      \
                (!c->s.outputs_valid || DEFERRED(idx))) {                             \
                status = glue_update_outputs(c, DEFERRED(idx));                       \
                if (status > fmi2Warning) {                                           \
                    return status;                                                    \
                }                                                                     \
            }                                                                         \
            value[k] = STORE[idx];                                                    \
        }                                                                             \
        return status;                                                                \
    }

#define NOT_DEFERRED(idx) 0
#define REAL_DEFERRED(idx) c->real_deferred[idx]
DEFINE_GET(fmi2GetReal, fmi2Real, N_REALS, VR_TO_REAL, REAL_KIND, c->s.r, "Real",
           REAL_DEFERRED)
DEFINE_GET(fmi2GetInteger, fmi2Integer, N_INTEGERS, VR_TO_INTEGER, INTEGER_KIND, c->s.i,
           "Integer", NOT_DEFERRED)
DEFINE_GET(fmi2GetBoolean, fmi2Boolean, N_BOOLEANS, VR_TO_BOOLEAN, BOOLEAN_KIND, c->s.b,
           "Boolean", NOT_DEFERRED)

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
            if (!glue_settable(c, KIND[idx], NAME[idx], why, sizeof why)) {                \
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
            glue_after_set(c, KIND[idx]);                                                  \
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

FMI2_Export fmi2Status fmi2GetFMUstate(fmi2Component comp, fmi2FMUstate *FMUstate)
{
    ModelInstance *c = (ModelInstance *)comp;
    CHECK_INSTANCE(c, "fmi2GetFMUstate");
    return glue_get_state(c, FMUstate, "fmi2GetFMUstate");
}

FMI2_Export fmi2Status fmi2SetFMUstate(fmi2Component comp, fmi2FMUstate FMUstate)
{
    ModelInstance *c = (ModelInstance *)comp;
    CHECK_INSTANCE(c, "fmi2SetFMUstate");
    return glue_set_state(c, FMUstate, "fmi2SetFMUstate");
}

FMI2_Export fmi2Status fmi2FreeFMUstate(fmi2Component comp, fmi2FMUstate *FMUstate)
{
    ModelInstance *c = (ModelInstance *)comp;
    CHECK_INSTANCE(c, "fmi2FreeFMUstate");
    return glue_free_state(c, FMUstate, "fmi2FreeFMUstate");
}

FMI2_Export fmi2Status fmi2SerializedFMUstateSize(fmi2Component comp, fmi2FMUstate FMUstate,
                                                  size_t *size)
{
    ModelInstance *c = (ModelInstance *)comp;
    CHECK_INSTANCE(c, "fmi2SerializedFMUstateSize");
    return glue_serialized_state_size(c, FMUstate, size, "fmi2SerializedFMUstateSize");
}

FMI2_Export fmi2Status fmi2SerializeFMUstate(fmi2Component comp, fmi2FMUstate FMUstate,
                                             fmi2Byte serializedState[], size_t size)
{
    ModelInstance *c = (ModelInstance *)comp;
    CHECK_INSTANCE(c, "fmi2SerializeFMUstate");
    return glue_serialize(c, FMUstate, (unsigned char *)serializedState, size,
                          "fmi2SerializeFMUstate");
}

FMI2_Export fmi2Status fmi2DeSerializeFMUstate(fmi2Component comp,
                                               const fmi2Byte serializedState[], size_t size,
                                               fmi2FMUstate *FMUstate)
{
    ModelInstance *c = (ModelInstance *)comp;
    CHECK_INSTANCE(c, "fmi2DeSerializeFMUstate");
    return glue_deserialize(c, (const unsigned char *)serializedState, size, FMUstate,
                            "fmi2DeSerializeFMUstate");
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
    CHECK_INSTANCE(c, "fmi2DoStep");
    (void)noSetFMUStatePriorToCurrentPoint;
    return glue_do_step(c, currentCommunicationPoint, communicationStepSize);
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
