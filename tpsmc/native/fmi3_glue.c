/* FMI 3.0 Co-Simulation glue of the tpsmc native FMUs, written once for all
 * models over the same model interface as the FMI 2.0 glue (tpsmc_native.h);
 * what the two share is in glue_common.c.  Here:
 *
 *   - fmi3InstantiateCoSimulation: the instantiation token of this binary;
 *     no Event Mode (hasEventMode = false: eventModeUsed must be false), no
 *     intermediate update (requiredIntermediateVariables must be empty);
 *     earlyReturnAllowed is accepted, a step never returns early.  A NULL
 *     logMessage means no messages.  Scheduled Execution is not provided
 *     (NULL); Model Exchange only for the models that provide it
 *     (TPSMC_MODEL_EXCHANGE: fmi3InstantiateModelExchange here, the Model
 *     Exchange functions and Event Mode in fmi3_me.c), else NULL;
 *   - the allowed states of FMI 3.0: get in Initialization Mode, Step Mode
 *     and Terminated (not in Instantiated), set in Instantiated,
 *     Initialization Mode and Step Mode, Terminate from Step Mode, Reset and
 *     the FMU state functions in any state;
 *   - get/set of Float64, Int32 and Boolean variables and arrays: one value
 *     reference per variable, nValues the sum of their sizes, arrays
 *     row-major; an array is set as a whole (an element that cannot be set
 *     refuses the whole call for that variable);
 *   - fmi3DoStep: the checks and time bookkeeping of glue_do_step;
 *     eventHandlingNeeded, terminateSimulation and earlyReturn are false,
 *     lastSuccessfulTime is the instance's time after the call;
 *   - Configuration Mode: there are no structural parameters, so
 *     fmi3EnterConfigurationMode is an error;
 *   - every other function of fmi3Functions.h is exported and reports why it
 *     is not available (fmi3Error).
 */
#include <math.h>
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "tpsmc_native.h"

/* An FMI 3.0 instance: the model instance and the host's logger. */
typedef struct {
    ModelInstance m;   /* first: a ModelInstance * is an Fmi3Instance * */
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log_message;
} Fmi3Instance;

static void host_log(ModelInstance *m, fmi2Status status, const char *category,
                     const char *message)
{
    const Fmi3Instance *c = (const Fmi3Instance *)m;
    if (c->log_message != NULL) {  /* FMI 3.0: a plain message, not a format */
        c->log_message(c->env, (fmi3Status)status, category, message);
    }
}

static const GlueHost FMI3_HOST = {host_log, NULL, NULL, "fmi3EnterInitializationMode",
                                   "fmi3Terminate", "fmi3GetFMUState",
                                   "fmi3DeserializeFMUState", "FMUState", "fmi3"};

/* Allowed states, as masks of Phase. */
#define IN(p) (1 << (p))
#define ANY_STATE (~0)
#define GET_STATES (IN(PHASE_INITIALIZATION) | IN(PHASE_STEP_COMPLETE) | IN(PHASE_TERMINATED))
#define SET_STATES (IN(PHASE_INSTANTIATED) | IN(PHASE_INITIALIZATION) | IN(PHASE_STEP_COMPLETE) | \
                    IN(PHASE_TERMINATED))

static const char *fmi3_phase_name(int phase)
{
    switch (phase) {
    case PHASE_INSTANTIATED: return "Instantiated";
    case PHASE_INITIALIZATION: return "Initialization Mode";
    case PHASE_STEP_COMPLETE: return "Step Mode";
    case PHASE_TERMINATED: return "Terminated";
    default: return "unknown";
    }
}

/* The instance of a call and whether the call is allowed in its state. */
#define BEGIN(fn, states)                                                          \
    ModelInstance *c = (ModelInstance *)instance;                                  \
    if (c == NULL) {                                                               \
        return fmi3Error;                                                          \
    }                                                                              \
    if (!(IN(c->s.phase) & (states))) {                                            \
        return (fmi3Status)tpsmc_error(c, "%s is not allowed in state %s", fn,     \
                                       fmi3_phase_name(c->s.phase));               \
    }

/* ------------------------------------------------------------------------ */
/* common functions                                                          */

FMI3_Export const char *fmi3GetVersion(void)
{
    return fmi3Version;
}

FMI3_Export fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn,
                                           size_t nCategories, const fmi3String categories[])
{
    size_t k;
    BEGIN("fmi3SetDebugLogging", ANY_STATE)
    for (k = 0; k < nCategories; k++) {
        const char *cat = categories == NULL ? NULL : categories[k];
        if (!glue_known_category(cat)) {
            return (fmi3Status)tpsmc_error(c, "fmi3SetDebugLogging: unknown log category '%s'; "
                                           "allowed: logStatusWarning, logStatusDiscard, "
                                           "logStatusError, logStatusFatal, "
                                           TPSMC_LOG_DIVERGED ", logAll",
                                           cat == NULL ? "(null)" : cat);
        }
    }
    c->logging_on = loggingOn ? 1 : 0;
    return fmi3OK;
}

static void log_refusal(fmi3InstanceEnvironment env, fmi3LogMessageCallback log_message,
                        const char *message)
{
    char buf[TPSMC_MESSAGE_SIZE];
    if (log_message != NULL) {
        snprintf(buf, sizeof buf, "%s: %s", MODEL_KIND, message);
        log_message(env, fmi3Error, "logStatusError", buf);
    }
}

/* A new instance for instanceName (NULL, logged, when out of memory). */
static Fmi3Instance *new_instance(fmi3String instanceName, fmi3Boolean loggingOn,
                                  fmi3InstanceEnvironment instanceEnvironment,
                                  fmi3LogMessageCallback logMessage, const char *fn)
{
    Fmi3Instance *f;
    ModelInstance *c;
    const char *name = instanceName == NULL ? "" : instanceName;
    size_t len = strlen(name);
    char text[128];
    f = (Fmi3Instance *)calloc(1, sizeof(Fmi3Instance));
    if (f == NULL) {
        snprintf(text, sizeof text, "%s: out of memory", fn);
        log_refusal(instanceEnvironment, logMessage, text);
        return NULL;
    }
    f->env = instanceEnvironment;
    f->log_message = logMessage;
    c = &f->m;
    c->host = &FMI3_HOST;
    c->logging_on = loggingOn ? 1 : 0;
    c->instance_name = (char *)calloc(1, len + 1);
    if (c->instance_name == NULL) {
        free(f);
        return NULL;
    }
    memcpy(c->instance_name, name, len + 1);
    return f;
}

/* Is the instantiation token this binary's?  If not, log why. */
static int token_ok(ModelInstance *c, fmi3String instantiationToken, const char *fn)
{
    if (instantiationToken == NULL || strcmp(instantiationToken, INSTANTIATION_TOKEN) != 0) {
        tpsmc_error(c, "%s: instantiation token '%s' does not match this binary's '%s' "
                    "(model description and binary of different builds)", fn,
                    instantiationToken == NULL ? "(null)" : instantiationToken,
                    INSTANTIATION_TOKEN);
        return 0;
    }
    return 1;
}

/* The instance at its start state, or (ok == 0) released. */
static fmi3Instance started(Fmi3Instance *f, int ok)
{
    ModelInstance *c = &f->m;
    if (!ok) {
        free(c->instance_name);
        free(f);
        return NULL;
    }
    glue_set_start_state(c);
    tpsmc_log(c, fmi2OK, "instantiated %s (%s)", MODEL_IDENTIFIER_STRING,
              c->model_exchange ? "Model Exchange" : "Co-Simulation");
    return (fmi3Instance)f;
}

#if defined(TPSMC_MODEL_EXCHANGE)
/* the model provides Model Exchange too (fmi3_me.c) */
FMI3_Export fmi3Instance fmi3InstantiateModelExchange(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage)
{
    Fmi3Instance *f = new_instance(instanceName, loggingOn, instanceEnvironment, logMessage,
                                   "fmi3InstantiateModelExchange");
    (void)resourcePath;
    (void)visible;
    if (f == NULL) {
        return NULL;
    }
    f->m.model_exchange = 1;
    return started(f, token_ok(&f->m, instantiationToken, "fmi3InstantiateModelExchange"));
}
#else
FMI3_Export fmi3Instance fmi3InstantiateModelExchange(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage)
{
    (void)instanceName;
    (void)instantiationToken;
    (void)resourcePath;
    (void)visible;
    (void)loggingOn;
    log_refusal(instanceEnvironment, logMessage, "fmi3InstantiateModelExchange: "
                MODEL_IDENTIFIER_STRING " supports Co-Simulation only");
    return NULL;
}

#endif

FMI3_Export fmi3Instance fmi3InstantiateCoSimulation(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
    fmi3Boolean earlyReturnAllowed, const fmi3ValueReference requiredIntermediateVariables[],
    size_t nRequiredIntermediateVariables, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage, fmi3IntermediateUpdateCallback intermediateUpdate)
{
    static const char *const fn = "fmi3InstantiateCoSimulation";
    Fmi3Instance *f = new_instance(instanceName, loggingOn, instanceEnvironment, logMessage,
                                   fn);
    ModelInstance *c;
    int ok = 0;
    (void)resourcePath;
    (void)visible;
    (void)earlyReturnAllowed;  /* allowed; a step never returns early */
    (void)requiredIntermediateVariables;
    (void)intermediateUpdate;
    if (f == NULL) {
        return NULL;
    }
    c = &f->m;
    if (!token_ok(c, instantiationToken, fn)) {
    } else if (eventModeUsed) {
        tpsmc_error(c, "%s: eventModeUsed = true is not allowed: %s has no Event Mode "
                    "(hasEventMode = false)", fn, MODEL_IDENTIFIER_STRING);
    } else if (nRequiredIntermediateVariables > 0) {
        tpsmc_error(c, "%s: %lu required intermediate variables given; %s provides no "
                    "intermediate update (providesIntermediateUpdate = false)", fn,
                    (unsigned long)nRequiredIntermediateVariables, MODEL_IDENTIFIER_STRING);
    } else {
        ok = 1;
    }
    return started(f, ok);
}

FMI3_Export fmi3Instance fmi3InstantiateScheduledExecution(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
    fmi3LockPreemptionCallback lockPreemption, fmi3UnlockPreemptionCallback unlockPreemption)
{
    (void)instanceName;
    (void)instantiationToken;
    (void)resourcePath;
    (void)visible;
    (void)loggingOn;
    (void)clockUpdate;
    (void)lockPreemption;
    (void)unlockPreemption;
    log_refusal(instanceEnvironment, logMessage, "fmi3InstantiateScheduledExecution: "
                MODEL_IDENTIFIER_STRING " supports Co-Simulation only");
    return NULL;
}

FMI3_Export void fmi3FreeInstance(fmi3Instance instance)
{
    ModelInstance *c = (ModelInstance *)instance;
    if (c == NULL) {
        return;
    }
    glue_free_all_states(c);
    free(c->instance_name);
    free(c);
}

FMI3_Export fmi3Status fmi3EnterInitializationMode(fmi3Instance instance,
                                                   fmi3Boolean toleranceDefined,
                                                   fmi3Float64 tolerance, fmi3Float64 startTime,
                                                   fmi3Boolean stopTimeDefined,
                                                   fmi3Float64 stopTime)
{
    fmi2Status status;
    BEGIN("fmi3EnterInitializationMode", IN(PHASE_INSTANTIATED))
    (void)toleranceDefined;
    (void)tolerance;
    status = glue_setup_experiment(c, startTime, stopTimeDefined ? 1 : 0, stopTime);
    if (status != fmi2OK) {
        return (fmi3Status)status;
    }
    return (fmi3Status)glue_enter_initialization(c);
}

FMI3_Export fmi3Status fmi3ExitInitializationMode(fmi3Instance instance)
{
    ModelInstance *c = (ModelInstance *)instance;
    if (c == NULL) {
        return fmi3Error;
    }
    return (fmi3Status)glue_exit_initialization(c, "fmi3EnterInitializationMode");
}

#if !defined(TPSMC_MODEL_EXCHANGE)  /* else fmi3_me.c */
FMI3_Export fmi3Status fmi3EnterEventMode(fmi3Instance instance)
{
    BEGIN("fmi3EnterEventMode", ANY_STATE)
    return (fmi3Status)tpsmc_error(c, "fmi3EnterEventMode: %s has no Event Mode "
                                   "(hasEventMode = false)", MODEL_IDENTIFIER_STRING);
}
#endif

FMI3_Export fmi3Status fmi3Terminate(fmi3Instance instance)
{
    BEGIN("fmi3Terminate", IN(PHASE_STEP_COMPLETE))
    return (fmi3Status)glue_terminate(c, "fmi3Terminate");
}

FMI3_Export fmi3Status fmi3Reset(fmi3Instance instance)
{
    BEGIN("fmi3Reset", ANY_STATE)
    glue_set_start_state(c);
    return fmi3OK;
}

/* ------------------------------------------------------------------------ */
/* get and set                                                               */

static const char *const TYPE_LABEL[] = {"Float64", "Int32", "Boolean"};

/* The variables of vr[] (all of type `type`): their total size must be
 * nValues.  Returns 0 or logs and returns 1. */
static int lookup(ModelInstance *c, const char *fn, int type, const fmi3ValueReference vr[],
                  size_t nvr, const void *values, size_t nValues, int allow_time)
{
    size_t k, total = 0;
    if (nvr > 0 && (vr == NULL || values == NULL)) {
        tpsmc_error(c, "%s: valueReferences and values must not be NULL (nValueReferences = "
                    "%lu)", fn, (unsigned long)nvr);
        return 1;
    }
    for (k = 0; k < nvr; k++) {
        int idx;
        if (allow_time && vr[k] == (fmi3ValueReference)FMI3_TIME_VR) {
            total += 1;
            continue;
        }
        idx = vr[k] <= (fmi3ValueReference)FMI3_TIME_VR ? FMI3_VR_TO_VARIABLE[vr[k]] : -1;
        if (idx < 0 || FMI3_VARIABLES[idx].type != type) {
            tpsmc_error(c, "%s: unknown %s value reference %u", fn, TYPE_LABEL[type],
                        (unsigned)vr[k]);
            return 1;
        }
        total += FMI3_VARIABLES[idx].count;
    }
    if (total != nValues) {
        tpsmc_error(c, "%s: nValues = %lu does not match the %lu values of the %lu variables "
                    "given", fn, (unsigned long)nValues, (unsigned long)total,
                    (unsigned long)nvr);
        return 1;
    }
    return 0;
}

static const unsigned char *kinds_of(int type)
{
    return type == FMI3_TYPE_FLOAT64 ? REAL_KIND : type == FMI3_TYPE_INT32 ? INTEGER_KIND
                                                                         : BOOLEAN_KIND;
}

/* Outputs current before an output is read (the deferred ones too if v has one). */
static fmi2Status before_get(ModelInstance *c, int type, const Fmi3Variable *v)
{
    if (kinds_of(type)[v->first] == KIND_OUTPUT) {
        int deferred = 0, j;
        for (j = 0; type == FMI3_TYPE_FLOAT64 && j < v->count; j++) {
            deferred |= c->real_deferred[v->first + j];
        }
        return glue_update_outputs(c, deferred);
    }
    return fmi2OK;
}

/* May the variable v be set now?  An array is one variable: its first
 * element's kind (all elements share it) decides, the message names it. */
static int settable_var(ModelInstance *c, int type, const Fmi3Variable *v)
{
    char why[256];
    if (!glue_settable(c, kinds_of(type)[v->first], v->name, why, sizeof why)) {
        tpsmc_error(c, "%s (the values are refused, %s keeps its value)", why, v->name);
        return 0;
    }
    return 1;
}

/* The Get and Set functions of every FMI 3.0 numeric type and Boolean, written once:
 * FMI3_VALUE_TYPES lists each type with the store of its variables (FMI3_TYPE_*), or
 * NO_VARIABLES for the types this FMU has none of.  Float64 variables live in the
 * Reals, Int32 in the Integers, Boolean in the Booleans; the independent variable
 * time is a Float64 that can be read but not set. */
#define NO_VARIABLES (-1)
#define FMI3_VALUE_TYPES(X)                        \
    X(Float32, fmi3Float32, NO_VARIABLES)          \
    X(Float64, fmi3Float64, FMI3_TYPE_FLOAT64)     \
    X(Int8, fmi3Int8, NO_VARIABLES)                \
    X(UInt8, fmi3UInt8, NO_VARIABLES)              \
    X(Int16, fmi3Int16, NO_VARIABLES)              \
    X(UInt16, fmi3UInt16, NO_VARIABLES)            \
    X(Int32, fmi3Int32, FMI3_TYPE_INT32)           \
    X(UInt32, fmi3UInt32, NO_VARIABLES)            \
    X(Int64, fmi3Int64, NO_VARIABLES)              \
    X(UInt64, fmi3UInt64, NO_VARIABLES)            \
    X(Boolean, fmi3Boolean, FMI3_TYPE_BOOLEAN)

/* Element idx of the store STORE of instance m, as CTYPE (a Boolean as
 * fmi3True/fmi3False). */
#define READ_VALUE(STORE, CTYPE, m, idx)                                                 \
    ((STORE) == FMI3_TYPE_FLOAT64 ? (CTYPE)(m)->s.r[idx]                                 \
     : (STORE) == FMI3_TYPE_INT32 ? (CTYPE)(m)->s.i[idx]                                 \
                                  : (CTYPE)((m)->s.b[idx] != fmi2False))

/* Store value (of the FMI 3.0 type) as element idx of the store STORE of instance m. */
#define WRITE_VALUE(STORE, m, idx, value)                                                \
    do {                                                                                 \
        if ((STORE) == FMI3_TYPE_FLOAT64) {                                              \
            (m)->s.r[idx] = (fmi2Real)(value);                                           \
        } else if ((STORE) == FMI3_TYPE_INT32) {                                         \
            (m)->s.i[idx] = (fmi2Integer)(value);                                        \
        } else {                                                                         \
            (m)->s.b[idx] = (value) ? fmi2True : fmi2False;                              \
        }                                                                                \
    } while (0)

#define DEFINE_GET(NAME, CTYPE, STORE)                                                     \
    FMI3_Export fmi3Status fmi3Get##NAME(fmi3Instance instance,                            \
                                         const fmi3ValueReference valueReferences[],       \
                                         size_t nValueReferences, CTYPE values[],          \
                                         size_t nValues)                                   \
    {                                                                                      \
        size_t k, j, pos = 0;                                                              \
        fmi2Status status = fmi2OK;                                                        \
        if ((STORE) == NO_VARIABLES) {                                                     \
            return no_such_type(instance, "fmi3Get" #NAME, #NAME, valueReferences,         \
                                nValueReferences);                                         \
        }                                                                                  \
        {                                                                                  \
            BEGIN("fmi3Get" #NAME, GET_STATES)                                             \
            if (lookup(c, "fmi3Get" #NAME, (STORE), valueReferences, nValueReferences,     \
                       values, nValues, (STORE) == FMI3_TYPE_FLOAT64)) {                   \
                return fmi3Error;                                                          \
            }                                                                              \
            for (k = 0; k < nValueReferences; k++) {                                       \
                const Fmi3Variable *v;                                                     \
                if ((STORE) == FMI3_TYPE_FLOAT64 &&                                        \
                    valueReferences[k] == (fmi3ValueReference)FMI3_TIME_VR) {              \
                    values[pos++] = (CTYPE)c->s.time;                                      \
                    continue;                                                              \
                }                                                                          \
                v = &FMI3_VARIABLES[FMI3_VR_TO_VARIABLE[valueReferences[k]]];              \
                status = before_get(c, (STORE), v);                                        \
                if (status > fmi2Warning) {                                                \
                    return (fmi3Status)status;                                             \
                }                                                                          \
                for (j = 0; j < v->count; j++) {                                           \
                    values[pos++] = READ_VALUE((STORE), CTYPE, c, v->first + j);           \
                }                                                                          \
            }                                                                              \
            return (fmi3Status)status;                                                     \
        }                                                                                  \
    }

#define DEFINE_SET(NAME, CTYPE, STORE)                                                     \
    FMI3_Export fmi3Status fmi3Set##NAME(fmi3Instance instance,                            \
                                         const fmi3ValueReference valueReferences[],       \
                                         size_t nValueReferences, const CTYPE values[],    \
                                         size_t nValues)                                   \
    {                                                                                      \
        size_t k, j, pos = 0;                                                              \
        fmi3Status status = fmi3OK;                                                        \
        if ((STORE) == NO_VARIABLES) {                                                     \
            return no_such_type(instance, "fmi3Set" #NAME, #NAME, valueReferences,         \
                                nValueReferences);                                         \
        }                                                                                  \
        {                                                                                  \
            BEGIN("fmi3Set" #NAME, SET_STATES)                                             \
            if ((STORE) == FMI3_TYPE_FLOAT64 && nValueReferences > 0 &&                    \
                valueReferences != NULL &&                                                 \
                valueReferences[0] == (fmi3ValueReference)FMI3_TIME_VR) {                  \
                return (fmi3Status)tpsmc_error(c, "fmi3Set" #NAME ": time (value "         \
                                               "reference %u) is the independent "         \
                                               "variable and cannot be set",               \
                                               (unsigned)FMI3_TIME_VR);                    \
            }                                                                              \
            if (lookup(c, "fmi3Set" #NAME, (STORE), valueReferences, nValueReferences,     \
                       values, nValues, 0)) {                                              \
                return fmi3Error;                                                          \
            }                                                                              \
            for (k = 0; k < nValueReferences; k++) {                                       \
                const Fmi3Variable *v = &FMI3_VARIABLES[FMI3_VR_TO_VARIABLE[valueReferences[k]]]; \
                if (settable_var(c, (STORE), v)) {                                         \
                    for (j = 0; j < v->count; j++) {                                       \
                        WRITE_VALUE((STORE), c, v->first + j, values[pos + j]);            \
                    }                                                                      \
                    glue_after_set(c, kinds_of(STORE)[v->first]);                          \
                } else {                                                                   \
                    status = fmi3Error;                                                    \
                }                                                                          \
                pos += v->count;                                                           \
            }                                                                              \
            return status;                                                                 \
        }                                                                                  \
    }

/* The types this FMU has no variables of: any value reference is unknown. */
static fmi3Status no_such_type(fmi3Instance instance, const char *fn, const char *type,
                               const fmi3ValueReference vr[], size_t nvr)
{
    ModelInstance *c = (ModelInstance *)instance;
    if (c == NULL) {
        return fmi3Error;
    }
    if (nvr == 0) {
        return fmi3OK;
    }
    return (fmi3Status)tpsmc_error(c, "%s: unknown %s value reference %u (this FMU has no %s "
                                   "variables)", fn, type, vr == NULL ? 0u : (unsigned)vr[0],
                                   type);
}

FMI3_VALUE_TYPES(DEFINE_GET)
FMI3_VALUE_TYPES(DEFINE_SET)

FMI3_Export fmi3Status fmi3GetString(fmi3Instance instance,
                                     const fmi3ValueReference valueReferences[],
                                     size_t nValueReferences, fmi3String values[],
                                     size_t nValues)
{
    (void)values;
    (void)nValues;
    return no_such_type(instance, "fmi3GetString", "String", valueReferences, nValueReferences);
}

FMI3_Export fmi3Status fmi3SetString(fmi3Instance instance,
                                     const fmi3ValueReference valueReferences[],
                                     size_t nValueReferences, const fmi3String values[],
                                     size_t nValues)
{
    (void)values;
    (void)nValues;
    return no_such_type(instance, "fmi3SetString", "String", valueReferences, nValueReferences);
}

FMI3_Export fmi3Status fmi3GetBinary(fmi3Instance instance,
                                     const fmi3ValueReference valueReferences[],
                                     size_t nValueReferences, size_t valueSizes[],
                                     fmi3Binary values[], size_t nValues)
{
    (void)valueSizes;
    (void)values;
    (void)nValues;
    return no_such_type(instance, "fmi3GetBinary", "Binary", valueReferences, nValueReferences);
}

FMI3_Export fmi3Status fmi3SetBinary(fmi3Instance instance,
                                     const fmi3ValueReference valueReferences[],
                                     size_t nValueReferences, const size_t valueSizes[],
                                     const fmi3Binary values[], size_t nValues)
{
    (void)valueSizes;
    (void)values;
    (void)nValues;
    return no_such_type(instance, "fmi3SetBinary", "Binary", valueReferences, nValueReferences);
}

FMI3_Export fmi3Status fmi3GetClock(fmi3Instance instance,
                                    const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, fmi3Clock values[])
{
    (void)values;
    return no_such_type(instance, "fmi3GetClock", "Clock", valueReferences, nValueReferences);
}

FMI3_Export fmi3Status fmi3SetClock(fmi3Instance instance,
                                    const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Clock values[])
{
    (void)values;
    return no_such_type(instance, "fmi3SetClock", "Clock", valueReferences, nValueReferences);
}

/* ------------------------------------------------------------------------ */
/* what this FMU does not provide                                            */

static fmi3Status unsupported(fmi3Instance instance, const char *fn, const char *why)
{
    ModelInstance *c = (ModelInstance *)instance;
    if (c == NULL) {
        return fmi3Error;
    }
    return (fmi3Status)tpsmc_error(c, "%s is not supported: %s", fn, why);
}

#define NO_DEPENDENCIES "providesPerElementDependencies = false"
#define NO_CLOCKS "this FMU has no clocks"
#define NO_EVENTS "this FMU has no Event Mode (hasEventMode = false)"
#define NO_ME "this FMU is Co-Simulation only (no Model Exchange instance exists)"

FMI3_Export fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance,
                                                           fmi3ValueReference valueReference,
                                                           size_t *nDependencies)
{
    (void)valueReference;
    (void)nDependencies;
    return unsupported(instance, "fmi3GetNumberOfVariableDependencies", NO_DEPENDENCIES);
}

FMI3_Export fmi3Status fmi3GetVariableDependencies(
    fmi3Instance instance, fmi3ValueReference dependent, size_t elementIndicesOfDependent[],
    fmi3ValueReference independents[], size_t elementIndicesOfIndependents[],
    fmi3DependencyKind dependencyKinds[], size_t nDependencies)
{
    (void)dependent;
    (void)elementIndicesOfDependent;
    (void)independents;
    (void)elementIndicesOfIndependents;
    (void)dependencyKinds;
    (void)nDependencies;
    return unsupported(instance, "fmi3GetVariableDependencies", NO_DEPENDENCIES);
}

/* ------------------------------------------------------------------------ */
/* FMU states                                                                */

FMI3_Export fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    BEGIN("fmi3GetFMUState", ANY_STATE)
    return (fmi3Status)glue_get_state(c, FMUState, "fmi3GetFMUState");
}

FMI3_Export fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState)
{
    BEGIN("fmi3SetFMUState", ANY_STATE)
    return (fmi3Status)glue_set_state(c, FMUState, "fmi3SetFMUState");
}

FMI3_Export fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    BEGIN("fmi3FreeFMUState", ANY_STATE)
    return (fmi3Status)glue_free_state(c, FMUState, "fmi3FreeFMUState");
}

FMI3_Export fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState,
                                                  size_t *size)
{
    BEGIN("fmi3SerializedFMUStateSize", ANY_STATE)
    return (fmi3Status)glue_serialized_state_size(c, FMUState, size,
                                                  "fmi3SerializedFMUStateSize");
}

FMI3_Export fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState,
                                             fmi3Byte serializedState[], size_t size)
{
    BEGIN("fmi3SerializeFMUState", ANY_STATE)
    return (fmi3Status)glue_serialize(c, FMUState, serializedState, size,
                                      "fmi3SerializeFMUState");
}

FMI3_Export fmi3Status fmi3DeserializeFMUState(fmi3Instance instance,
                                               const fmi3Byte serializedState[], size_t size,
                                               fmi3FMUState *FMUState)
{
    BEGIN("fmi3DeserializeFMUState", ANY_STATE)
    return (fmi3Status)glue_deserialize(c, serializedState, size, FMUState,
                                        "fmi3DeserializeFMUState");
}

FMI3_Export fmi3Status fmi3GetDirectionalDerivative(
    fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
    const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
    fmi3Float64 sensitivity[], size_t nSensitivity)
{
    (void)unknowns;
    (void)nUnknowns;
    (void)knowns;
    (void)nKnowns;
    (void)seed;
    (void)nSeed;
    (void)sensitivity;
    (void)nSensitivity;
    return unsupported(instance, "fmi3GetDirectionalDerivative",
                       "providesDirectionalDerivatives = false");
}

FMI3_Export fmi3Status fmi3GetAdjointDerivative(
    fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
    const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
    fmi3Float64 sensitivity[], size_t nSensitivity)
{
    (void)unknowns;
    (void)nUnknowns;
    (void)knowns;
    (void)nKnowns;
    (void)seed;
    (void)nSeed;
    (void)sensitivity;
    (void)nSensitivity;
    return unsupported(instance, "fmi3GetAdjointDerivative",
                       "providesAdjointDerivatives = false");
}

FMI3_Export fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance)
{
    return unsupported(instance, "fmi3EnterConfigurationMode",
                       "this FMU has no structural parameters to configure");
}

FMI3_Export fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance)
{
    return unsupported(instance, "fmi3ExitConfigurationMode",
                       "this FMU is never in Configuration Mode (it has no structural "
                       "parameters)");
}

FMI3_Export fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance,
                                              const fmi3ValueReference valueReferences[],
                                              size_t nValueReferences, fmi3Float64 intervals[],
                                              fmi3IntervalQualifier qualifiers[])
{
    (void)valueReferences;
    (void)nValueReferences;
    (void)intervals;
    (void)qualifiers;
    return unsupported(instance, "fmi3GetIntervalDecimal", NO_CLOCKS);
}

FMI3_Export fmi3Status fmi3GetIntervalFraction(fmi3Instance instance,
                                               const fmi3ValueReference valueReferences[],
                                               size_t nValueReferences, fmi3UInt64 counters[],
                                               fmi3UInt64 resolutions[],
                                               fmi3IntervalQualifier qualifiers[])
{
    (void)valueReferences;
    (void)nValueReferences;
    (void)counters;
    (void)resolutions;
    (void)qualifiers;
    return unsupported(instance, "fmi3GetIntervalFraction", NO_CLOCKS);
}

FMI3_Export fmi3Status fmi3GetShiftDecimal(fmi3Instance instance,
                                           const fmi3ValueReference valueReferences[],
                                           size_t nValueReferences, fmi3Float64 shifts[])
{
    (void)valueReferences;
    (void)nValueReferences;
    (void)shifts;
    return unsupported(instance, "fmi3GetShiftDecimal", NO_CLOCKS);
}

FMI3_Export fmi3Status fmi3GetShiftFraction(fmi3Instance instance,
                                            const fmi3ValueReference valueReferences[],
                                            size_t nValueReferences, fmi3UInt64 counters[],
                                            fmi3UInt64 resolutions[])
{
    (void)valueReferences;
    (void)nValueReferences;
    (void)counters;
    (void)resolutions;
    return unsupported(instance, "fmi3GetShiftFraction", NO_CLOCKS);
}

FMI3_Export fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance,
                                              const fmi3ValueReference valueReferences[],
                                              size_t nValueReferences,
                                              const fmi3Float64 intervals[])
{
    (void)valueReferences;
    (void)nValueReferences;
    (void)intervals;
    return unsupported(instance, "fmi3SetIntervalDecimal", NO_CLOCKS);
}

FMI3_Export fmi3Status fmi3SetIntervalFraction(fmi3Instance instance,
                                               const fmi3ValueReference valueReferences[],
                                               size_t nValueReferences,
                                               const fmi3UInt64 counters[],
                                               const fmi3UInt64 resolutions[])
{
    (void)valueReferences;
    (void)nValueReferences;
    (void)counters;
    (void)resolutions;
    return unsupported(instance, "fmi3SetIntervalFraction", NO_CLOCKS);
}

FMI3_Export fmi3Status fmi3SetShiftDecimal(fmi3Instance instance,
                                           const fmi3ValueReference valueReferences[],
                                           size_t nValueReferences, const fmi3Float64 shifts[])
{
    (void)valueReferences;
    (void)nValueReferences;
    (void)shifts;
    return unsupported(instance, "fmi3SetShiftDecimal", NO_CLOCKS);
}

FMI3_Export fmi3Status fmi3SetShiftFraction(fmi3Instance instance,
                                            const fmi3ValueReference valueReferences[],
                                            size_t nValueReferences,
                                            const fmi3UInt64 counters[],
                                            const fmi3UInt64 resolutions[])
{
    (void)valueReferences;
    (void)nValueReferences;
    (void)counters;
    (void)resolutions;
    return unsupported(instance, "fmi3SetShiftFraction", NO_CLOCKS);
}

FMI3_Export fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance)
{
    return unsupported(instance, "fmi3EvaluateDiscreteStates", NO_EVENTS);
}

#if !defined(TPSMC_MODEL_EXCHANGE)  /* else fmi3_me.c */
FMI3_Export fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance,
                                                fmi3Boolean *discreteStatesNeedUpdate,
                                                fmi3Boolean *terminateSimulation,
                                                fmi3Boolean *nominalsOfContinuousStatesChanged,
                                                fmi3Boolean *valuesOfContinuousStatesChanged,
                                                fmi3Boolean *nextEventTimeDefined,
                                                fmi3Float64 *nextEventTime)
{
    (void)discreteStatesNeedUpdate;
    (void)terminateSimulation;
    (void)nominalsOfContinuousStatesChanged;
    (void)valuesOfContinuousStatesChanged;
    (void)nextEventTimeDefined;
    (void)nextEventTime;
    return unsupported(instance, "fmi3UpdateDiscreteStates", NO_EVENTS);
}
#endif

/* ------------------------------------------------------------------------ */
/* Model Exchange: never instantiated here (else fmi3_me.c)                  */

#if !defined(TPSMC_MODEL_EXCHANGE)
FMI3_Export fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance)
{
    return unsupported(instance, "fmi3EnterContinuousTimeMode", NO_ME);
}

FMI3_Export fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance,
                                                   fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                                   fmi3Boolean *enterEventMode,
                                                   fmi3Boolean *terminateSimulation)
{
    (void)noSetFMUStatePriorToCurrentPoint;
    (void)enterEventMode;
    (void)terminateSimulation;
    return unsupported(instance, "fmi3CompletedIntegratorStep", NO_ME);
}

FMI3_Export fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time)
{
    (void)time;
    return unsupported(instance, "fmi3SetTime", NO_ME);
}

FMI3_Export fmi3Status fmi3SetContinuousStates(fmi3Instance instance,
                                               const fmi3Float64 continuousStates[],
                                               size_t nContinuousStates)
{
    (void)continuousStates;
    (void)nContinuousStates;
    return unsupported(instance, "fmi3SetContinuousStates", NO_ME);
}

FMI3_Export fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance,
                                                         fmi3Float64 derivatives[],
                                                         size_t nContinuousStates)
{
    (void)derivatives;
    (void)nContinuousStates;
    return unsupported(instance, "fmi3GetContinuousStateDerivatives", NO_ME);
}

FMI3_Export fmi3Status fmi3GetEventIndicators(fmi3Instance instance,
                                              fmi3Float64 eventIndicators[],
                                              size_t nEventIndicators)
{
    (void)eventIndicators;
    (void)nEventIndicators;
    return unsupported(instance, "fmi3GetEventIndicators", NO_ME);
}

FMI3_Export fmi3Status fmi3GetContinuousStates(fmi3Instance instance,
                                               fmi3Float64 continuousStates[],
                                               size_t nContinuousStates)
{
    (void)continuousStates;
    (void)nContinuousStates;
    return unsupported(instance, "fmi3GetContinuousStates", NO_ME);
}

FMI3_Export fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance,
                                                         fmi3Float64 nominals[],
                                                         size_t nContinuousStates)
{
    (void)nominals;
    (void)nContinuousStates;
    return unsupported(instance, "fmi3GetNominalsOfContinuousStates", NO_ME);
}

FMI3_Export fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance,
                                                      size_t *nEventIndicators)
{
    (void)nEventIndicators;
    return unsupported(instance, "fmi3GetNumberOfEventIndicators", NO_ME);
}

FMI3_Export fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance,
                                                       size_t *nContinuousStates)
{
    (void)nContinuousStates;
    return unsupported(instance, "fmi3GetNumberOfContinuousStates", NO_ME);
}
#endif

/* ------------------------------------------------------------------------ */
/* Co-Simulation                                                             */

FMI3_Export fmi3Status fmi3EnterStepMode(fmi3Instance instance)
{
    return unsupported(instance, "fmi3EnterStepMode",
                       "it leaves Event Mode, and this FMU has none (hasEventMode = false): "
                       "fmi3ExitInitializationMode enters Step Mode");
}

FMI3_Export fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance,
                                                const fmi3ValueReference valueReferences[],
                                                size_t nValueReferences,
                                                const fmi3Int32 orders[], fmi3Float64 values[],
                                                size_t nValues)
{
    (void)valueReferences;
    (void)orders;
    (void)values;
    (void)nValues;
    if (nValueReferences == 0 && instance != NULL) {
        return fmi3OK;
    }
    return unsupported(instance, "fmi3GetOutputDerivatives", "maxOutputDerivativeOrder = 0");
}

FMI3_Export fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                                  fmi3Float64 communicationStepSize,
                                  fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                  fmi3Boolean *eventHandlingNeeded,
                                  fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn,
                                  fmi3Float64 *lastSuccessfulTime)
{
    ModelInstance *c = (ModelInstance *)instance;
    fmi2Status status;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (c == NULL) {
        return fmi3Error;
    }
    /* the phase (Step Mode only) is checked with the other step checks */
    status = glue_do_step(c, currentCommunicationPoint, communicationStepSize);
    if (eventHandlingNeeded != NULL) {
        *eventHandlingNeeded = fmi3False;
    }
    if (terminateSimulation != NULL) {
        *terminateSimulation = fmi3False;
    }
    if (earlyReturn != NULL) {
        *earlyReturn = fmi3False;
    }
    if (lastSuccessfulTime != NULL) {
        *lastSuccessfulTime = c->s.time;
    }
    return (fmi3Status)status;
}

FMI3_Export fmi3Status fmi3ActivateModelPartition(fmi3Instance instance,
                                                  fmi3ValueReference clockReference,
                                                  fmi3Float64 activationTime)
{
    (void)clockReference;
    (void)activationTime;
    return unsupported(instance, "fmi3ActivateModelPartition",
                       "this FMU is Co-Simulation only (no Scheduled Execution)");
}
