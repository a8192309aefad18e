/* FMI 2.0 Model Exchange functions of the tpsmc native FMUs whose model provides them
 * (TPSMC_MODEL_EXCHANGE: the plant), beside the Co-Simulation functions of
 * fmi2_glue.c: one FMU, one binary, the interface chosen by fmi2Instantiate's fmuType.
 *
 * The lifecycle of the standard: after fmi2ExitInitializationMode the instance is in
 * Event Mode; fmi2NewDiscreteStates updates the model's discrete states
 * (model_event_update) and announces the next time event; fmi2EnterContinuousTimeMode;
 * there the host sets time and continuous states and gets the derivatives (the
 * model's outputs der(x[i]), computed with the other outputs);
 * fmi2CompletedIntegratorStep never asks for Event Mode (no step events), and there are
 * no event indicators.  The checks (a Model Exchange instance, in a mode that allows the
 * call) are glue_common.c's, shared with the FMI 3.0 functions (fmi3_me.c); here the
 * FMI 2.0 signatures and types.
 */
#include "fmi2Functions.h"
#include "tpsmc_native.h"

#define ME_INSTANCE(c, comp)                                                    \
    ModelInstance *c = (ModelInstance *)(comp);                                 \
    if (c == NULL) {                                                            \
        return fmi2Error;                                                       \
    }

FMI2_Export fmi2Status fmi2EnterEventMode(fmi2Component comp)
{
    ME_INSTANCE(c, comp)
    return glue_me_switch(c, "fmi2EnterEventMode", 1);
}

FMI2_Export fmi2Status fmi2NewDiscreteStates(fmi2Component comp, fmi2EventInfo *info)
{
    int defined = 0;
    double next = 0.0;
    fmi2Status status;
    ME_INSTANCE(c, comp)
    if (info == NULL) {
        return tpsmc_error(c, "fmi2NewDiscreteStates: eventInfo must not be NULL");
    }
    status = glue_me_event_update(c, "fmi2NewDiscreteStates", &defined, &next);
    if (status > fmi2Warning) {
        return status;
    }
    info->newDiscreteStatesNeeded = fmi2False;
    info->terminateSimulation = fmi2False;
    info->nominalsOfContinuousStatesChanged = fmi2False;
    info->valuesOfContinuousStatesChanged = fmi2False;
    info->nextEventTimeDefined = defined ? fmi2True : fmi2False;
    info->nextEventTime = next;
    return status;
}

FMI2_Export fmi2Status fmi2EnterContinuousTimeMode(fmi2Component comp)
{
    ME_INSTANCE(c, comp)
    return glue_me_switch(c, "fmi2EnterContinuousTimeMode", 0);
}

FMI2_Export fmi2Status fmi2CompletedIntegratorStep(fmi2Component comp,
                                                   fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                                   fmi2Boolean *enterEventMode,
                                                   fmi2Boolean *terminateSimulation)
{
    int enter = 0, terminate = 0;
    fmi2Status status;
    ME_INSTANCE(c, comp)
    (void)noSetFMUStatePriorToCurrentPoint;
    if (enterEventMode == NULL || terminateSimulation == NULL) {
        return tpsmc_error(c, "fmi2CompletedIntegratorStep: enterEventMode and "
                           "terminateSimulation must not be NULL");
    }
    status = glue_me_completed(c, "fmi2CompletedIntegratorStep", &enter, &terminate);
    *enterEventMode = enter ? fmi2True : fmi2False;
    *terminateSimulation = terminate ? fmi2True : fmi2False;
    return status;
}

FMI2_Export fmi2Status fmi2SetTime(fmi2Component comp, fmi2Real time)
{
    ME_INSTANCE(c, comp)
    return glue_me_set_time(c, "fmi2SetTime", time);
}

FMI2_Export fmi2Status fmi2SetContinuousStates(fmi2Component comp, const fmi2Real x[],
                                               size_t nx)
{
    ME_INSTANCE(c, comp)
    return glue_me_set_states(c, "fmi2SetContinuousStates", x, nx, 0);
}

FMI2_Export fmi2Status fmi2GetDerivatives(fmi2Component comp, fmi2Real derivatives[], size_t nx)
{
    ME_INSTANCE(c, comp)
    return glue_me_values(c, "fmi2GetDerivatives", derivatives, nx, ME_DERIVATIVES);
}

FMI2_Export fmi2Status fmi2GetContinuousStates(fmi2Component comp, fmi2Real x[], size_t nx)
{
    ME_INSTANCE(c, comp)
    return glue_me_values(c, "fmi2GetContinuousStates", x, nx, ME_STATES);
}

FMI2_Export fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component comp,
                                                         fmi2Real x_nominal[], size_t nx)
{
    ME_INSTANCE(c, comp)
    return glue_me_values(c, "fmi2GetNominalsOfContinuousStates", x_nominal, nx,
                          ME_NOMINALS);
}

FMI2_Export fmi2Status fmi2GetEventIndicators(fmi2Component comp, fmi2Real eventIndicators[],
                                              size_t ni)
{
    ME_INSTANCE(c, comp)
    (void)eventIndicators;
    return glue_me_event_indicators(c, "fmi2GetEventIndicators", ni);
}
