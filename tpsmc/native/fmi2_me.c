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
 * no event indicators.  Every function checks that the instance is Model Exchange and
 * in a mode that allows the call, and reports why not with fmi2Error.
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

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
    if (!glue_me_mode(c, "fmi2EnterEventMode", 0, 1)) {
        return fmi2Error;
    }
    c->s.me_event_mode = 1;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2NewDiscreteStates(fmi2Component comp, fmi2EventInfo *info)
{
    int defined = 0;
    double next = 0.0;
    fmi2Status status;
    ME_INSTANCE(c, comp)
    if (!glue_me_mode(c, "fmi2NewDiscreteStates", 1, 0)) {
        return fmi2Error;
    }
    if (info == NULL) {
        return tpsmc_error(c, "fmi2NewDiscreteStates: eventInfo must not be NULL");
    }
    if (!glue_parameters_ok(c)) {
        return tpsmc_error(c, "fmi2NewDiscreteStates: the parameters are invalid (%s)",
                           c->param_error);
    }
    status = model_event_update(c, &defined, &next);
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
    if (!glue_me_mode(c, "fmi2EnterContinuousTimeMode", 1, 0)) {
        return fmi2Error;
    }
    c->s.me_event_mode = 0;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2CompletedIntegratorStep(fmi2Component comp,
                                                   fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                                   fmi2Boolean *enterEventMode,
                                                   fmi2Boolean *terminateSimulation)
{
    ME_INSTANCE(c, comp)
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!glue_me_mode(c, "fmi2CompletedIntegratorStep", 0, 0)) {
        return fmi2Error;
    }
    if (enterEventMode == NULL || terminateSimulation == NULL) {
        return tpsmc_error(c, "fmi2CompletedIntegratorStep: enterEventMode and "
                           "terminateSimulation must not be NULL");
    }
    *enterEventMode = fmi2False;   /* no step events */
    *terminateSimulation = fmi2False;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2SetTime(fmi2Component comp, fmi2Real time)
{
    char a[TPSMC_FMT_SIZE];
    ME_INSTANCE(c, comp)
    if (!c->model_exchange) {
        return tpsmc_error(c, "fmi2SetTime is a Model Exchange function; this instance is "
                           "Co-Simulation");
    }
    if (c->s.phase == PHASE_TERMINATED || c->s.phase == PHASE_INSTANTIATED) {
        return tpsmc_error(c, "fmi2SetTime is not allowed in phase '%s'",
                           glue_phase_name(c->s.phase));
    }
    if (!isfinite(time)) {
        return tpsmc_error(c, "fmi2SetTime: time = %s s is not finite", tpsmc_fmt(a, time));
    }
    c->s.time = time;
    c->s.outputs_valid = 0;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2SetContinuousStates(fmi2Component comp, const fmi2Real x[],
                                               size_t nx)
{
    double *states;
    size_t k;
    ME_INSTANCE(c, comp)
    if (!glue_me_mode(c, "fmi2SetContinuousStates", 0, 0)) {
        return fmi2Error;
    }
    if (nx != (size_t)MODEL_N_CONTINUOUS || x == NULL) {
        return tpsmc_error(c, "fmi2SetContinuousStates: nx = %lu (x %s), this FMU has %d "
                           "continuous states", (unsigned long)nx, x == NULL ? "NULL" : "given",
                           MODEL_N_CONTINUOUS);
    }
    states = model_continuous_states(c);
    for (k = 0; k < nx; k++) {
        states[k] = x[k];
    }
    c->s.outputs_valid = 0;
    return fmi2OK;
}

/* The n values of the continuous states (or their derivatives, derivatives != 0). */
static fmi2Status continuous_values(ModelInstance *c, const char *fn, fmi2Real out[], size_t n,
                                    int derivatives)
{
    size_t k;
    if (c->s.phase == PHASE_INSTANTIATED || c->s.phase == PHASE_TERMINATED) {
        return tpsmc_error(c, "%s is not allowed in phase '%s'", fn,
                           glue_phase_name(c->s.phase));
    }
    if (!c->model_exchange) {
        return tpsmc_error(c, "%s is a Model Exchange function; this instance is "
                           "Co-Simulation", fn);
    }
    if (n != (size_t)MODEL_N_CONTINUOUS || out == NULL) {
        return tpsmc_error(c, "%s: nx = %lu (array %s), this FMU has %d continuous states",
                           fn, (unsigned long)n, out == NULL ? "NULL" : "given",
                           MODEL_N_CONTINUOUS);
    }
    if (derivatives) {
        fmi2Status status = glue_update_outputs(c);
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
    for (k = 0; k < n; k++) {
        out[k] = model_continuous_states(c)[k];
    }
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2GetDerivatives(fmi2Component comp, fmi2Real derivatives[], size_t nx)
{
    ME_INSTANCE(c, comp)
    return continuous_values(c, "fmi2GetDerivatives", derivatives, nx, 1);
}

FMI2_Export fmi2Status fmi2GetContinuousStates(fmi2Component comp, fmi2Real x[], size_t nx)
{
    ME_INSTANCE(c, comp)
    return continuous_values(c, "fmi2GetContinuousStates", x, nx, 0);
}

FMI2_Export fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component comp,
                                                         fmi2Real x_nominal[], size_t nx)
{
    size_t k;
    ME_INSTANCE(c, comp)
    if (!c->model_exchange) {
        return tpsmc_error(c, "fmi2GetNominalsOfContinuousStates is a Model Exchange "
                           "function; this instance is Co-Simulation");
    }
    if (nx != (size_t)MODEL_N_CONTINUOUS || x_nominal == NULL) {
        return tpsmc_error(c, "fmi2GetNominalsOfContinuousStates: nx = %lu, this FMU has %d "
                           "continuous states", (unsigned long)nx, MODEL_N_CONTINUOUS);
    }
    for (k = 0; k < nx; k++) {
        x_nominal[k] = 1.0;
    }
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2GetEventIndicators(fmi2Component comp, fmi2Real eventIndicators[],
                                              size_t ni)
{
    ME_INSTANCE(c, comp)
    (void)eventIndicators;
    if (ni != 0) {
        return tpsmc_error(c, "fmi2GetEventIndicators: ni = %lu, this FMU has no event "
                           "indicators (numberOfEventIndicators = 0)", (unsigned long)ni);
    }
    return fmi2OK;
}
