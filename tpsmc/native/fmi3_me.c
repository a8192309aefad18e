/* FMI 3.0 Model Exchange functions of the tpsmc native FMUs whose model provides them
 * (TPSMC_MODEL_EXCHANGE: the plant), beside the Co-Simulation functions of fmi3_glue.c
 * (which also instantiates: fmi3InstantiateModelExchange): one FMU, one binary.
 *
 * The lifecycle of the standard: fmi3ExitInitializationMode leaves the instance in
 * Event Mode; fmi3UpdateDiscreteStates updates the model's discrete states
 * (model_event_update) and announces the next time event; fmi3EnterContinuousTimeMode;
 * there the host sets time and continuous states and gets the derivatives (the
 * model's outputs der(x[i]), computed with the other outputs);
 * fmi3CompletedIntegratorStep never asks for Event Mode (no step events), and there are
 * no event indicators.  A Co-Simulation instance of the same FMU has no Event Mode
 * (hasEventMode = false) and refuses these functions, as does a call in a state that
 * does not allow it (fmi3Error, the reason logged).
 */
#include <math.h>
#include <stdbool.h>
#include <stdio.h>
#include <string.h>

#include "fmi3Functions.h"
#include "tpsmc_native.h"

#define ME_INSTANCE(c, instance)                                                \
    ModelInstance *c = (ModelInstance *)(instance);                             \
    if (c == NULL) {                                                            \
        return fmi3Error;                                                       \
    }

/* Allowed before initialization ends (Initialization Mode) and after it, not when
 * instantiated or terminated, on a Model Exchange instance. */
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

FMI3_Export fmi3Status fmi3EnterEventMode(fmi3Instance instance)
{
    ME_INSTANCE(c, instance)
    if (!c->model_exchange) {
        return (fmi3Status)tpsmc_error(c, "fmi3EnterEventMode: a Co-Simulation instance of "
                                       "%s has no Event Mode (hasEventMode = false)",
                                       MODEL_IDENTIFIER_STRING);
    }
    if (!glue_me_mode(c, "fmi3EnterEventMode", 0, 1)) {
        return fmi3Error;
    }
    c->s.me_event_mode = 1;
    return fmi3OK;
}

FMI3_Export fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance,
                                                fmi3Boolean *discreteStatesNeedUpdate,
                                                fmi3Boolean *terminateSimulation,
                                                fmi3Boolean *nominalsOfContinuousStatesChanged,
                                                fmi3Boolean *valuesOfContinuousStatesChanged,
                                                fmi3Boolean *nextEventTimeDefined,
                                                fmi3Float64 *nextEventTime)
{
    int defined = 0;
    double next = 0.0;
    fmi2Status status;
    ME_INSTANCE(c, instance)
    if (!glue_me_mode(c, "fmi3UpdateDiscreteStates", 1, 0)) {
        return fmi3Error;
    }
    if (!glue_parameters_ok(c)) {
        return (fmi3Status)tpsmc_error(c, "fmi3UpdateDiscreteStates: the parameters are "
                                       "invalid (%s)", c->param_error);
    }
    status = model_event_update(c, &defined, &next);
    if (status > fmi2Warning) {
        return (fmi3Status)status;
    }
    if (discreteStatesNeedUpdate != NULL) {
        *discreteStatesNeedUpdate = fmi3False;
    }
    if (terminateSimulation != NULL) {
        *terminateSimulation = fmi3False;
    }
    if (nominalsOfContinuousStatesChanged != NULL) {
        *nominalsOfContinuousStatesChanged = fmi3False;
    }
    if (valuesOfContinuousStatesChanged != NULL) {
        *valuesOfContinuousStatesChanged = fmi3False;
    }
    if (nextEventTimeDefined != NULL) {
        *nextEventTimeDefined = defined ? fmi3True : fmi3False;
    }
    if (nextEventTime != NULL) {
        *nextEventTime = next;
    }
    return (fmi3Status)status;
}

FMI3_Export fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance)
{
    ME_INSTANCE(c, instance)
    if (!glue_me_mode(c, "fmi3EnterContinuousTimeMode", 1, 0)) {
        return fmi3Error;
    }
    c->s.me_event_mode = 0;
    return fmi3OK;
}

FMI3_Export fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance,
                                                   fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                                   fmi3Boolean *enterEventMode,
                                                   fmi3Boolean *terminateSimulation)
{
    ME_INSTANCE(c, instance)
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!glue_me_mode(c, "fmi3CompletedIntegratorStep", 0, 0)) {
        return fmi3Error;
    }
    if (enterEventMode == NULL || terminateSimulation == NULL) {
        return (fmi3Status)tpsmc_error(c, "fmi3CompletedIntegratorStep: enterEventMode and "
                                       "terminateSimulation must not be NULL");
    }
    *enterEventMode = fmi3False;   /* no step events */
    *terminateSimulation = fmi3False;
    return fmi3OK;
}

FMI3_Export fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time)
{
    char a[TPSMC_FMT_SIZE];
    ME_INSTANCE(c, instance)
    if (!me_running(c, "fmi3SetTime", 0)) {
        return fmi3Error;
    }
    if (!isfinite(time)) {
        return (fmi3Status)tpsmc_error(c, "fmi3SetTime: time = %s s is not finite",
                                       tpsmc_fmt(a, time));
    }
    c->s.time = time;
    c->s.outputs_valid = 0;
    return fmi3OK;
}

FMI3_Export fmi3Status fmi3SetContinuousStates(fmi3Instance instance,
                                               const fmi3Float64 continuousStates[],
                                               size_t nContinuousStates)
{
    size_t k;
    ME_INSTANCE(c, instance)
    if (!glue_me_mode(c, "fmi3SetContinuousStates", 0, 1)) {
        return fmi3Error;
    }
    if (nContinuousStates != (size_t)MODEL_N_CONTINUOUS || continuousStates == NULL) {
        return (fmi3Status)tpsmc_error(c, "fmi3SetContinuousStates: nContinuousStates = %lu "
                                       "(array %s), this FMU has %d continuous states",
                                       (unsigned long)nContinuousStates,
                                       continuousStates == NULL ? "NULL" : "given",
                                       MODEL_N_CONTINUOUS);
    }
    for (k = 0; k < nContinuousStates; k++) {
        model_continuous_states(c)[k] = continuousStates[k];
    }
    c->s.outputs_valid = 0;
    return fmi3OK;
}

/* The n continuous states, or their derivatives (derivatives != 0). */
static fmi3Status continuous_values(ModelInstance *c, const char *fn, fmi3Float64 out[],
                                    size_t n, int derivatives)
{
    size_t k;
    if (!me_running(c, fn, !derivatives)) {
        return fmi3Error;
    }
    if (n != (size_t)MODEL_N_CONTINUOUS || out == NULL) {
        return (fmi3Status)tpsmc_error(c, "%s: nContinuousStates = %lu (array %s), this FMU "
                                       "has %d continuous states", fn, (unsigned long)n,
                                       out == NULL ? "NULL" : "given", MODEL_N_CONTINUOUS);
    }
    if (!derivatives) {
        for (k = 0; k < n; k++) {
            out[k] = model_continuous_states(c)[k];
        }
        return fmi3OK;
    }
    {
        fmi2Status status = glue_update_outputs(c);
        if (status > fmi2Warning) {
            return (fmi3Status)status;
        }
        for (k = 0; k < n; k++) {
            out[k] = RV(c, MODEL_DERIVATIVES[k]);
            if (!isfinite(out[k])) {
                char a[TPSMC_FMT_SIZE], v[512];
                return (fmi3Status)tpsmc_diverged(
                    c, "%s at t = %s s: the derivatives are not finite at x = %s (an input or "
                    "state out of the plant's domain)", fn, tpsmc_fmt(a, c->s.time),
                    tpsmc_fmt_vector(v, sizeof v, model_continuous_states(c),
                                     MODEL_N_CONTINUOUS));
            }
        }
        return (fmi3Status)status;
    }
}

FMI3_Export fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance,
                                                         fmi3Float64 derivatives[],
                                                         size_t nContinuousStates)
{
    ME_INSTANCE(c, instance)
    return continuous_values(c, "fmi3GetContinuousStateDerivatives", derivatives,
                             nContinuousStates, 1);
}

FMI3_Export fmi3Status fmi3GetContinuousStates(fmi3Instance instance,
                                               fmi3Float64 continuousStates[],
                                               size_t nContinuousStates)
{
    ME_INSTANCE(c, instance)
    return continuous_values(c, "fmi3GetContinuousStates", continuousStates,
                             nContinuousStates, 0);
}

FMI3_Export fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance,
                                                         fmi3Float64 nominals[],
                                                         size_t nContinuousStates)
{
    size_t k;
    ME_INSTANCE(c, instance)
    if (!c->model_exchange) {
        return (fmi3Status)tpsmc_error(c, "fmi3GetNominalsOfContinuousStates is a Model "
                                       "Exchange function; this instance is Co-Simulation");
    }
    if (nContinuousStates != (size_t)MODEL_N_CONTINUOUS || nominals == NULL) {
        return (fmi3Status)tpsmc_error(c, "fmi3GetNominalsOfContinuousStates: "
                                       "nContinuousStates = %lu, this FMU has %d continuous "
                                       "states", (unsigned long)nContinuousStates,
                                       MODEL_N_CONTINUOUS);
    }
    for (k = 0; k < nContinuousStates; k++) {
        nominals[k] = 1.0;
    }
    return fmi3OK;
}

FMI3_Export fmi3Status fmi3GetEventIndicators(fmi3Instance instance,
                                              fmi3Float64 eventIndicators[],
                                              size_t nEventIndicators)
{
    ME_INSTANCE(c, instance)
    (void)eventIndicators;
    if (nEventIndicators != 0) {
        return (fmi3Status)tpsmc_error(c, "fmi3GetEventIndicators: nEventIndicators = %lu, "
                                       "this FMU has no event indicators",
                                       (unsigned long)nEventIndicators);
    }
    return fmi3OK;
}

FMI3_Export fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance,
                                                      size_t *nEventIndicators)
{
    ME_INSTANCE(c, instance)
    if (nEventIndicators == NULL) {
        return (fmi3Status)tpsmc_error(c, "fmi3GetNumberOfEventIndicators: "
                                       "nEventIndicators must not be NULL");
    }
    *nEventIndicators = 0;
    return fmi3OK;
}

FMI3_Export fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance,
                                                       size_t *nContinuousStates)
{
    ME_INSTANCE(c, instance)
    if (nContinuousStates == NULL) {
        return (fmi3Status)tpsmc_error(c, "fmi3GetNumberOfContinuousStates: "
                                       "nContinuousStates must not be NULL");
    }
    *nContinuousStates = (size_t)(c->model_exchange ? MODEL_N_CONTINUOUS : 0);
    return fmi3OK;
}
