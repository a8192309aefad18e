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
 * (hasEventMode = false).  The checks are glue_common.c's, shared with the FMI 2.0
 * functions (fmi2_me.c); here the FMI 3.0 signatures and types.
 */
#include <stdbool.h>

#include "fmi3Functions.h"
#include "tpsmc_native.h"

#define ME_INSTANCE(c, instance)                                                \
    ModelInstance *c = (ModelInstance *)(instance);                             \
    if (c == NULL) {                                                            \
        return fmi3Error;                                                       \
    }

/* *p = value where the host asked for it. */
static void put(fmi3Boolean *p, int value)
{
    if (p != NULL) {
        *p = value ? fmi3True : fmi3False;
    }
}

FMI3_Export fmi3Status fmi3EnterEventMode(fmi3Instance instance)
{
    ME_INSTANCE(c, instance)
    if (!c->model_exchange) {
        return (fmi3Status)tpsmc_error(c, "fmi3EnterEventMode: a Co-Simulation instance of "
                                       "%s has no Event Mode (hasEventMode = false)",
                                       MODEL_IDENTIFIER_STRING);
    }
    return (fmi3Status)glue_me_switch(c, "fmi3EnterEventMode", 1);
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
    status = glue_me_event_update(c, "fmi3UpdateDiscreteStates", &defined, &next);
    if (status > fmi2Warning) {
        return (fmi3Status)status;
    }
    put(discreteStatesNeedUpdate, 0);
    put(terminateSimulation, 0);
    put(nominalsOfContinuousStatesChanged, 0);
    put(valuesOfContinuousStatesChanged, 0);
    put(nextEventTimeDefined, defined);
    if (nextEventTime != NULL) {
        *nextEventTime = next;
    }
    return (fmi3Status)status;
}

FMI3_Export fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance)
{
    ME_INSTANCE(c, instance)
    return (fmi3Status)glue_me_switch(c, "fmi3EnterContinuousTimeMode", 0);
}

FMI3_Export fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance,
                                                   fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                                   fmi3Boolean *enterEventMode,
                                                   fmi3Boolean *terminateSimulation)
{
    int enter = 0, terminate = 0;
    fmi2Status status;
    ME_INSTANCE(c, instance)
    (void)noSetFMUStatePriorToCurrentPoint;
    if (enterEventMode == NULL || terminateSimulation == NULL) {
        return (fmi3Status)tpsmc_error(c, "fmi3CompletedIntegratorStep: enterEventMode and "
                                       "terminateSimulation must not be NULL");
    }
    status = glue_me_completed(c, "fmi3CompletedIntegratorStep", &enter, &terminate);
    put(enterEventMode, enter);
    put(terminateSimulation, terminate);
    return (fmi3Status)status;
}

FMI3_Export fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time)
{
    ME_INSTANCE(c, instance)
    return (fmi3Status)glue_me_set_time(c, "fmi3SetTime", time);
}

FMI3_Export fmi3Status fmi3SetContinuousStates(fmi3Instance instance,
                                               const fmi3Float64 continuousStates[],
                                               size_t nContinuousStates)
{
    ME_INSTANCE(c, instance)
    return (fmi3Status)glue_me_set_states(c, "fmi3SetContinuousStates", continuousStates,
                                          nContinuousStates, 1);
}

FMI3_Export fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance,
                                                         fmi3Float64 derivatives[],
                                                         size_t nContinuousStates)
{
    ME_INSTANCE(c, instance)
    return (fmi3Status)glue_me_values(c, "fmi3GetContinuousStateDerivatives", derivatives,
                                      nContinuousStates, ME_DERIVATIVES);
}

FMI3_Export fmi3Status fmi3GetContinuousStates(fmi3Instance instance,
                                               fmi3Float64 continuousStates[],
                                               size_t nContinuousStates)
{
    ME_INSTANCE(c, instance)
    return (fmi3Status)glue_me_values(c, "fmi3GetContinuousStates", continuousStates,
                                      nContinuousStates, ME_STATES);
}

FMI3_Export fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance,
                                                         fmi3Float64 nominals[],
                                                         size_t nContinuousStates)
{
    ME_INSTANCE(c, instance)
    return (fmi3Status)glue_me_values(c, "fmi3GetNominalsOfContinuousStates", nominals,
                                      nContinuousStates, ME_NOMINALS);
}

FMI3_Export fmi3Status fmi3GetEventIndicators(fmi3Instance instance,
                                              fmi3Float64 eventIndicators[],
                                              size_t nEventIndicators)
{
    ME_INSTANCE(c, instance)
    (void)eventIndicators;
    return (fmi3Status)glue_me_event_indicators(c, "fmi3GetEventIndicators",
                                                nEventIndicators);
}

/* *n = count of this instance (NULL: an error). */
static fmi3Status count(ModelInstance *c, const char *fn, size_t *n, size_t value)
{
    if (n == NULL) {
        return (fmi3Status)tpsmc_error(c, "%s: the count must not be NULL", fn);
    }
    *n = value;
    return fmi3OK;
}

FMI3_Export fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance,
                                                      size_t *nEventIndicators)
{
    ME_INSTANCE(c, instance)
    return count(c, "fmi3GetNumberOfEventIndicators", nEventIndicators, 0);
}

FMI3_Export fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance,
                                                       size_t *nContinuousStates)
{
    ME_INSTANCE(c, instance)
    return count(c, "fmi3GetNumberOfContinuousStates", nContinuousStates,
                 (size_t)(c->model_exchange ? MODEL_N_CONTINUOUS : 0));
}
