/* The FMI 2.0 API (co-simulation, and model exchange for blocks with continuous states) on
 * top of instance.c. Each function checks the call sequence, then translates. */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "instance.h"

#define CS_RUNNING (ST_STEP_COMPLETE)
#define ANY_MODE (ST_INSTANTIATED | ST_INITIALIZATION | ST_STEP_COMPLETE | ST_EVENT | \
                  ST_CONTINUOUS | ST_TERMINATED | ST_ERROR)
#define CAN_GET (ST_INITIALIZATION | ST_STEP_COMPLETE | ST_EVENT | ST_CONTINUOUS | \
                 ST_TERMINATED | ST_ERROR)
#define CAN_SET (ST_INSTANTIATED | ST_INITIALIZATION | ST_STEP_COMPLETE | ST_EVENT | ST_CONTINUOUS)

static void emit2(Instance *inst, Status status, const char *category, const char *message) {
    fmi2CallbackLogger logger = (fmi2CallbackLogger)inst->logger;
    /* the logger is variadic and reads message as a format: pass it through "%s" */
    if (logger) logger(inst->env, inst->name, (fmi2Status)status, category, "%s", message);
}

static fmi2Status finish(Instance *inst, Status s) {
    if (s >= S_ERROR && inst->state != ST_FATAL) inst->state = ST_ERROR;
    return (fmi2Status)s;
}

#define ENTER(function, allowed)                                             \
    Instance *inst = instance_enter(c, function, allowed);                   \
    if (!inst) return fmi2Error

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t n,
                               const fmi2String categories[]) {
    ENTER("fmi2SetDebugLogging", ANY_MODE);
    return (fmi2Status)instance_set_logging(inst, loggingOn, n, categories);
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn) {
    (void)visible;
    Instance tmp = {0};
    tmp.name = (char *)(instanceName ? instanceName : "");
    tmp.emit = emit2;
    if (functions) {
        tmp.env = functions->componentEnvironment;
        tmp.logger = (Logger)functions->logger;
    }
    if (!functions || !functions->logger) {
        /* FMI 2 requires a logger; without one we could not tell anybody anything */
        return NULL;
    }
    char *resources = NULL;
    if (fmuResourceLocation && *fmuResourceLocation) {
        resources = instance_uri_to_path(fmuResourceLocation);
        if (!resources)
            instance_log(&tmp, S_WARNING, LOG_WARNING,
                         "fmi2Instantiate: fmuResourceLocation \"%s\" is not a file: URI; "
                         "resources are not available", fmuResourceLocation);
    }
    void *handle = instance_new(instanceName, fmuGUID, resources, fmuType == fmi2ModelExchange,
                                emit2, tmp.env, tmp.logger, loggingOn);
    free(resources);
    return handle;
}

void fmi2FreeInstance(fmi2Component c) { instance_free(c, "fmi2FreeInstance"); }

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    ENTER("fmi2SetupExperiment", ST_INSTANTIATED);
    if (instance_check_experiment(inst, "fmi2SetupExperiment", toleranceDefined, tolerance,
                                  startTime, stopTimeDefined, stopTime))
        return fmi2Error;
    inst->block.time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    ENTER("fmi2EnterInitializationMode", ST_INSTANTIATED);
    return (fmi2Status)instance_enter_initialization(inst, inst->block.time);
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    ENTER("fmi2ExitInitializationMode", ST_INITIALIZATION);
    return finish(inst, instance_exit_initialization(inst));
}

fmi2Status fmi2Terminate(fmi2Component c) {
    ENTER("fmi2Terminate", ST_STEP_COMPLETE | ST_EVENT | ST_CONTINUOUS);
    inst->state = ST_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    ENTER("fmi2Reset", ANY_MODE);
    return (fmi2Status)instance_reset(inst);
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real value[]) {
    ENTER("fmi2GetReal", CAN_GET);
    if (n && (!vr || !value)) return finish(inst, instance_error(inst, "fmi2GetReal: NULL array"));
    return finish(inst, instance_get_real(inst, "fmi2GetReal", vr, n, value));
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          fmi2Integer value[]) {
    ENTER("fmi2GetInteger", CAN_GET);
    if (n && (!vr || !value)) return finish(inst, instance_error(inst, "fmi2GetInteger: NULL array"));
    return finish(inst, instance_get_integer(inst, "fmi2GetInteger", vr, n, value));
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          fmi2Boolean value[]) {
    ENTER("fmi2GetBoolean", CAN_GET);
    if (n && (!vr || !value)) return finish(inst, instance_error(inst, "fmi2GetBoolean: NULL array"));
    Status s = S_OK;
    for (size_t k = 0; k < n && s <= S_WARNING; k++) {
        int v = 0;
        s = instance_get_boolean(inst, "fmi2GetBoolean", vr[k], &v);
        value[k] = v;
    }
    return finish(inst, s);
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                         fmi2String value[]) {
    (void)value;
    ENTER("fmi2GetString", CAN_GET);
    if (n) return finish(inst, instance_error(inst, "fmi2GetString: the model has no String "
                                              "variables (value reference %u)", vr ? vr[0] : 0));
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                       const fmi2Real value[]) {
    ENTER("fmi2SetReal", CAN_SET);
    if (n && (!vr || !value)) return finish(inst, instance_error(inst, "fmi2SetReal: NULL array"));
    return finish(inst, instance_set_real(inst, "fmi2SetReal", vr, n, value));
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          const fmi2Integer value[]) {
    ENTER("fmi2SetInteger", CAN_SET);
    if (n && (!vr || !value)) return finish(inst, instance_error(inst, "fmi2SetInteger: NULL array"));
    return finish(inst, instance_set_integer(inst, "fmi2SetInteger", vr, n, value));
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          const fmi2Boolean value[]) {
    ENTER("fmi2SetBoolean", CAN_SET);
    if (n && (!vr || !value)) return finish(inst, instance_error(inst, "fmi2SetBoolean: NULL array"));
    for (size_t k = 0; k < n; k++) {
        Status s = instance_set_boolean(inst, "fmi2SetBoolean", vr[k], value[k]);
        if (s > S_WARNING) return finish(inst, s);
    }
    return fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                         const fmi2String value[]) {
    (void)value;
    ENTER("fmi2SetString", CAN_SET);
    if (n) return finish(inst, instance_error(inst, "fmi2SetString: the model has no String "
                                              "variables (value reference %u)", vr ? vr[0] : 0));
    return fmi2OK;
}

/* the stubs below name the parameters of their signatures without using them */
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-parameter"

/* canGetAndSetFMUstate="false", providesDirectionalDerivative="false" */
#define UNSUPPORTED(function, ...)                                                    \
    fmi2Status function(fmi2Component c, __VA_ARGS__) {                               \
        ENTER(#function, ANY_MODE);                                                   \
        return (fmi2Status)instance_error(inst, #function ": not supported by %s",    \
                                          MODEL_NAME);                                \
    }

UNSUPPORTED(fmi2GetFMUstate, fmi2FMUstate *s)
UNSUPPORTED(fmi2SetFMUstate, fmi2FMUstate s)
UNSUPPORTED(fmi2FreeFMUstate, fmi2FMUstate *s)
UNSUPPORTED(fmi2SerializedFMUstateSize, fmi2FMUstate s, size_t *n)
UNSUPPORTED(fmi2SerializeFMUstate, fmi2FMUstate s, fmi2Byte b[], size_t n)
UNSUPPORTED(fmi2DeSerializeFMUstate, const fmi2Byte b[], size_t n, fmi2FMUstate *s)
UNSUPPORTED(fmi2GetDirectionalDerivative, const fmi2ValueReference u[], size_t nu,
            const fmi2ValueReference z[], size_t nz, const fmi2Real du[], fmi2Real dz[])
UNSUPPORTED(fmi2SetRealInputDerivatives, const fmi2ValueReference vr[], size_t n,
            const fmi2Integer order[], const fmi2Real value[])
UNSUPPORTED(fmi2GetRealOutputDerivatives, const fmi2ValueReference vr[], size_t n,
            const fmi2Integer order[], fmi2Real value[])

#pragma GCC diagnostic pop

fmi2Status fmi2CancelStep(fmi2Component c) {
    ENTER("fmi2CancelStep", ANY_MODE);
    return (fmi2Status)instance_error(inst, "fmi2CancelStep: doStep never runs asynchronously");
}

/* ------------------------------------------------------------------------ co-simulation */

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    (void)noSetFMUStatePriorToCurrentPoint;
    ENTER("fmi2DoStep", CS_RUNNING);
    if (inst->model_exchange)
        return finish(inst, instance_error(inst, "fmi2DoStep: instantiated for model exchange"));
    return finish(inst, instance_do_step(inst, currentCommunicationPoint, communicationStepSize));
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)s, (void)value;
    ENTER("fmi2GetStatus", ANY_MODE);
    return (fmi2Status)instance_error(inst, "fmi2GetStatus: no asynchronous steps");
}
/* out-pointers the standard requires: NULL is an error, not a crash */
#define NEED(p, function)                                                           \
    if (!(p)) return (fmi2Status)instance_error(inst, function ": " #p " is NULL")

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    ENTER("fmi2GetRealStatus", ANY_MODE);
    NEED(value, "fmi2GetRealStatus");
    if (s == fmi2LastSuccessfulTime) { *value = inst->block.time; return fmi2OK; }
    return (fmi2Status)instance_error(inst, "fmi2GetRealStatus: status kind %d not supported", s);
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s, (void)value;
    ENTER("fmi2GetIntegerStatus", ANY_MODE);
    return (fmi2Status)instance_error(inst, "fmi2GetIntegerStatus: not supported");
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    ENTER("fmi2GetBooleanStatus", ANY_MODE);
    NEED(value, "fmi2GetBooleanStatus");
    if (s == fmi2Terminated) { *value = fmi2False; return fmi2OK; }
    return (fmi2Status)instance_error(inst, "fmi2GetBooleanStatus: status kind %d not supported", s);
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)s, (void)value;
    ENTER("fmi2GetStringStatus", ANY_MODE);
    return (fmi2Status)instance_error(inst, "fmi2GetStringStatus: not supported");
}

/* ----------------------------------------------------------------------- model exchange */

#define ME_ENTER(function, allowed)                                                       \
    ENTER(function, allowed);                                                             \
    if (!inst->model_exchange)                                                            \
    return finish(inst, instance_error(inst, function ": instantiated for co-simulation"))

fmi2Status fmi2EnterEventMode(fmi2Component c) {
    ME_ENTER("fmi2EnterEventMode", ST_EVENT | ST_CONTINUOUS);
    inst->state = ST_EVENT;
    return fmi2OK;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *info) {
    ME_ENTER("fmi2NewDiscreteStates", ST_EVENT);
    NEED(info, "fmi2NewDiscreteStates");
    int changed, defined;
    double next;
    Status s = instance_event_update(inst, &changed, &defined, &next);
    info->newDiscreteStatesNeeded = fmi2False;
    info->terminateSimulation = fmi2False;
    info->nominalsOfContinuousStatesChanged = fmi2False;
    info->valuesOfContinuousStatesChanged = changed ? fmi2True : fmi2False;
    info->nextEventTimeDefined = defined ? fmi2True : fmi2False;
    info->nextEventTime = next;
    return finish(inst, s);
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) {
    ME_ENTER("fmi2EnterContinuousTimeMode", ST_EVENT);
    inst->state = ST_CONTINUOUS;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint;
    ME_ENTER("fmi2CompletedIntegratorStep", ST_CONTINUOUS);
    NEED(enterEventMode, "fmi2CompletedIntegratorStep");
    NEED(terminateSimulation, "fmi2CompletedIntegratorStep");
    *enterEventMode = fmi2False;
    *terminateSimulation = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time) {
    ME_ENTER("fmi2SetTime", ST_EVENT | ST_CONTINUOUS);
    return (fmi2Status)instance_set_time(inst, time);
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    ME_ENTER("fmi2SetContinuousStates", ST_CONTINUOUS);
    return finish(inst, instance_set_states(inst, x, nx));
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx) {
    ME_ENTER("fmi2GetDerivatives", ST_INITIALIZATION | ST_EVENT | ST_CONTINUOUS | ST_TERMINATED | ST_ERROR);
    return finish(inst, instance_get_derivatives(inst, derivatives, nx));
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni) {
    (void)eventIndicators;
    ME_ENTER("fmi2GetEventIndicators", ST_INITIALIZATION | ST_EVENT | ST_CONTINUOUS | ST_TERMINATED | ST_ERROR);
    if (ni) return finish(inst, instance_error(inst, "fmi2GetEventIndicators: the model has none"));
    return fmi2OK;
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    ME_ENTER("fmi2GetContinuousStates", ST_INITIALIZATION | ST_EVENT | ST_CONTINUOUS | ST_TERMINATED | ST_ERROR);
    return finish(inst, instance_get_states(inst, x, nx));
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx) {
    ME_ENTER("fmi2GetNominalsOfContinuousStates", ANY_MODE);
    return finish(inst, instance_get_nominals(inst, x_nominal, nx));
}
