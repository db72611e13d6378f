/* The FMI 3.0 API (co-simulation, and model exchange for blocks with continuous states) on
 * top of instance.c. All variables are scalars; the types the blocks use are Float64, Int32
 * and Boolean, every other type function reports that the model has no such variable. */
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "instance.h"

#define ANY_MODE (ST_INSTANTIATED | ST_INITIALIZATION | ST_STEP_COMPLETE | ST_EVENT | \
                  ST_CONTINUOUS | ST_TERMINATED | ST_ERROR)
#define CAN_GET (ST_INITIALIZATION | ST_STEP_COMPLETE | ST_EVENT | ST_CONTINUOUS | \
                 ST_TERMINATED | ST_ERROR)
#define CAN_SET (ST_INSTANTIATED | ST_INITIALIZATION | ST_STEP_COMPLETE | ST_EVENT | ST_CONTINUOUS)

static void emit3(Instance *inst, Status status, const char *category, const char *message) {
    fmi3LogMessageCallback log = (fmi3LogMessageCallback)inst->logger;
    if (log) log(inst->env, (fmi3Status)status, category, message);
}

static fmi3Status finish(Instance *inst, Status s) {
    if (s >= S_ERROR && inst->state != ST_FATAL) inst->state = ST_ERROR;
    return (fmi3Status)s;
}

#define ENTER(function, allowed)                                     \
    Instance *inst = instance_enter(instance, function, allowed);    \
    if (!inst) return fmi3Error

/* out-pointers the standard requires: NULL is an error, not a crash */
#define NEED(p, function)                                                           \
    if (!(p)) return (fmi3Status)instance_error(inst, function ": " #p " is NULL")

/* FMI 3 passes arrays with a separate count of values: with scalars only they must agree */
#define CHECK_COUNTS(function)                                                                   \
    if (nValues != nValueReferences)                                                             \
        return finish(inst, instance_error(inst, function ": %lu values for %lu value references " \
                                           "(all variables are scalars)", (unsigned long)nValues, \
                                           (unsigned long)nValueReferences));                    \
    if (nValues && (!valueReferences || !values))                                               \
        return finish(inst, instance_error(inst, function ": NULL array"))

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    ENTER("fmi3SetDebugLogging", ANY_MODE);
    return (fmi3Status)instance_set_logging(inst, loggingOn, nCategories, categories);
}

static fmi3Instance instantiate(fmi3String instanceName, fmi3String instantiationToken,
                                fmi3String resourcePath, fmi3Boolean loggingOn,
                                fmi3InstanceEnvironment env, fmi3LogMessageCallback logMessage,
                                int model_exchange) {
    /* FMI 3 resourcePath is a plain path, already decoded */
    return instance_new(instanceName, instantiationToken,
                        resourcePath && *resourcePath ? resourcePath : NULL, model_exchange, emit3,
                        env, (Logger)logMessage, loggingOn);
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible,
                                          fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    (void)visible;
    return instantiate(instanceName, instantiationToken, resourcePath, loggingOn,
                       instanceEnvironment, logMessage, 1);
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible,
                                         fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
                                         fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate) {
    (void)visible, (void)earlyReturnAllowed, (void)requiredIntermediateVariables,
        (void)nRequiredIntermediateVariables, (void)intermediateUpdate;
    void *handle = instantiate(instanceName, instantiationToken, resourcePath, loggingOn,
                               instanceEnvironment, logMessage, 0);
    if (handle && eventModeUsed) {
        instance_error(instance_enter(handle, "fmi3InstantiateCoSimulation", ST_INSTANTIATED),
                       "fmi3InstantiateCoSimulation: hasEventMode is false, eventModeUsed must be "
                       "false");
        instance_free(handle, "fmi3InstantiateCoSimulation");
        return NULL;
    }
    return handle;
}

fmi3Instance fmi3InstantiateScheduledExecution(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
    fmi3LockPreemptionCallback lockPreemption, fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName, (void)instantiationToken, (void)resourcePath, (void)visible,
        (void)loggingOn, (void)clockUpdate, (void)lockPreemption, (void)unlockPreemption;
    if (logMessage)
        logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                   "fmi3InstantiateScheduledExecution: not supported, use co-simulation");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) { instance_free(instance, "fmi3FreeInstance"); }

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined,
                                       fmi3Float64 tolerance, fmi3Float64 startTime,
                                       fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    ENTER("fmi3EnterInitializationMode", ST_INSTANTIATED);
    if (instance_check_experiment(inst, "fmi3EnterInitializationMode", toleranceDefined, tolerance,
                                  startTime, stopTimeDefined, stopTime))
        return fmi3Error;
    return (fmi3Status)instance_enter_initialization(inst, startTime);
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    ENTER("fmi3ExitInitializationMode", ST_INITIALIZATION);
    return finish(inst, instance_exit_initialization(inst));
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    ENTER("fmi3EnterEventMode", ST_EVENT | ST_CONTINUOUS);
    if (!inst->model_exchange)
        return finish(inst, instance_error(inst, "fmi3EnterEventMode: co-simulation without event mode"));
    inst->state = ST_EVENT;
    return fmi3OK;
}

fmi3Status fmi3Terminate(fmi3Instance instance) {
    ENTER("fmi3Terminate", ST_STEP_COMPLETE | ST_EVENT | ST_CONTINUOUS);
    inst->state = ST_TERMINATED;
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance instance) {
    ENTER("fmi3Reset", ANY_MODE);
    return (fmi3Status)instance_reset(inst);
}

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, fmi3Float64 values[], size_t nValues) {
    ENTER("fmi3GetFloat64", CAN_GET);
    CHECK_COUNTS("fmi3GetFloat64");
    return finish(inst, instance_get_real(inst, "fmi3GetFloat64", valueReferences, nValues, values));
}

fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, fmi3Int32 values[], size_t nValues) {
    ENTER("fmi3GetInt32", CAN_GET);
    CHECK_COUNTS("fmi3GetInt32");
    return finish(inst, instance_get_integer(inst, "fmi3GetInt32", valueReferences, nValues, values));
}

fmi3Status fmi3GetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, fmi3Boolean values[], size_t nValues) {
    ENTER("fmi3GetBoolean", CAN_GET);
    CHECK_COUNTS("fmi3GetBoolean");
    Status s = S_OK;
    for (size_t k = 0; k < nValues && s <= S_WARNING; k++) {
        int v = 0;
        s = instance_get_boolean(inst, "fmi3GetBoolean", valueReferences[k], &v);
        values[k] = v != 0;
    }
    return finish(inst, s);
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, const fmi3Float64 values[], size_t nValues) {
    ENTER("fmi3SetFloat64", CAN_SET);
    CHECK_COUNTS("fmi3SetFloat64");
    return finish(inst, instance_set_real(inst, "fmi3SetFloat64", valueReferences, nValues, values));
}

fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, const fmi3Int32 values[], size_t nValues) {
    ENTER("fmi3SetInt32", CAN_SET);
    CHECK_COUNTS("fmi3SetInt32");
    return finish(inst, instance_set_integer(inst, "fmi3SetInt32", valueReferences, nValues, values));
}

fmi3Status fmi3SetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, const fmi3Boolean values[], size_t nValues) {
    ENTER("fmi3SetBoolean", CAN_SET);
    CHECK_COUNTS("fmi3SetBoolean");
    for (size_t k = 0; k < nValues; k++) {
        Status s = instance_set_boolean(inst, "fmi3SetBoolean", valueReferences[k], values[k]);
        if (s > S_WARNING) return finish(inst, s);
    }
    return fmi3OK;
}

/* the stubs below name the parameters of their signatures without using them */
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-parameter"

/* The types no block uses: any value reference is unknown for them. */
#define NO_SUCH_TYPE(function, allowed, ...)                                                  \
    fmi3Status function(fmi3Instance instance, const fmi3ValueReference valueReferences[],    \
                        size_t nValueReferences, __VA_ARGS__) {                               \
        ENTER(#function, allowed);                                                           \
        if (nValueReferences)                                                                \
            return finish(inst, instance_error(inst, #function ": %s has no variable of this " \
                                               "type (value reference %u)", MODEL_NAME,       \
                                               valueReferences ? valueReferences[0] : 0));   \
        return fmi3OK;                                                                       \
    }

NO_SUCH_TYPE(fmi3GetFloat32, CAN_GET, fmi3Float32 values[], size_t nValues)
NO_SUCH_TYPE(fmi3GetInt8, CAN_GET, fmi3Int8 values[], size_t nValues)
NO_SUCH_TYPE(fmi3GetUInt8, CAN_GET, fmi3UInt8 values[], size_t nValues)
NO_SUCH_TYPE(fmi3GetInt16, CAN_GET, fmi3Int16 values[], size_t nValues)
NO_SUCH_TYPE(fmi3GetUInt16, CAN_GET, fmi3UInt16 values[], size_t nValues)
NO_SUCH_TYPE(fmi3GetUInt32, CAN_GET, fmi3UInt32 values[], size_t nValues)
NO_SUCH_TYPE(fmi3GetInt64, CAN_GET, fmi3Int64 values[], size_t nValues)
NO_SUCH_TYPE(fmi3GetUInt64, CAN_GET, fmi3UInt64 values[], size_t nValues)
NO_SUCH_TYPE(fmi3GetString, CAN_GET, fmi3String values[], size_t nValues)
NO_SUCH_TYPE(fmi3GetBinary, CAN_GET, size_t valueSizes[], fmi3Binary values[], size_t nValues)
NO_SUCH_TYPE(fmi3GetClock, CAN_GET, fmi3Clock values[])
NO_SUCH_TYPE(fmi3SetFloat32, CAN_SET, const fmi3Float32 values[], size_t nValues)
NO_SUCH_TYPE(fmi3SetInt8, CAN_SET, const fmi3Int8 values[], size_t nValues)
NO_SUCH_TYPE(fmi3SetUInt8, CAN_SET, const fmi3UInt8 values[], size_t nValues)
NO_SUCH_TYPE(fmi3SetInt16, CAN_SET, const fmi3Int16 values[], size_t nValues)
NO_SUCH_TYPE(fmi3SetUInt16, CAN_SET, const fmi3UInt16 values[], size_t nValues)
NO_SUCH_TYPE(fmi3SetUInt32, CAN_SET, const fmi3UInt32 values[], size_t nValues)
NO_SUCH_TYPE(fmi3SetInt64, CAN_SET, const fmi3Int64 values[], size_t nValues)
NO_SUCH_TYPE(fmi3SetUInt64, CAN_SET, const fmi3UInt64 values[], size_t nValues)
NO_SUCH_TYPE(fmi3SetString, CAN_SET, const fmi3String values[], size_t nValues)
NO_SUCH_TYPE(fmi3SetBinary, CAN_SET, const size_t valueSizes[], const fmi3Binary values[], size_t nValues)
NO_SUCH_TYPE(fmi3SetClock, CAN_SET, const fmi3Clock values[])
NO_SUCH_TYPE(fmi3GetIntervalDecimal, CAN_GET, fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[])
NO_SUCH_TYPE(fmi3GetIntervalFraction, CAN_GET, fmi3UInt64 counters[], fmi3UInt64 resolutions[],
             fmi3IntervalQualifier qualifiers[])
NO_SUCH_TYPE(fmi3GetShiftDecimal, CAN_GET, fmi3Float64 shifts[])
NO_SUCH_TYPE(fmi3GetShiftFraction, CAN_GET, fmi3UInt64 counters[], fmi3UInt64 resolutions[])
NO_SUCH_TYPE(fmi3SetIntervalDecimal, CAN_SET, const fmi3Float64 intervals[])
NO_SUCH_TYPE(fmi3SetIntervalFraction, CAN_SET, const fmi3UInt64 counters[], const fmi3UInt64 resolutions[])
NO_SUCH_TYPE(fmi3SetShiftDecimal, CAN_SET, const fmi3Float64 shifts[])
NO_SUCH_TYPE(fmi3SetShiftFraction, CAN_SET, const fmi3UInt64 counters[], const fmi3UInt64 resolutions[])
NO_SUCH_TYPE(fmi3GetOutputDerivatives, CAN_GET, const fmi3Int32 orders[], fmi3Float64 values[],
             size_t nValues)

#define UNSUPPORTED(function, what, ...)                                                  \
    fmi3Status function(fmi3Instance instance, __VA_ARGS__) {                            \
        ENTER(#function, ANY_MODE);                                                      \
        return (fmi3Status)instance_error(inst, #function ": %s does not support " what, \
                                          MODEL_NAME);                                   \
    }

UNSUPPORTED(fmi3GetNumberOfVariableDependencies, "variable dependencies at run time (see "
            "ModelStructure)", fmi3ValueReference valueReference, size_t *nDependencies)
UNSUPPORTED(fmi3GetVariableDependencies, "variable dependencies at run time (see ModelStructure)",
            fmi3ValueReference dependent, size_t elementIndicesOfDependent[],
            fmi3ValueReference independents[], size_t elementIndicesOfIndependents[],
            fmi3DependencyKind dependencyKinds[], size_t nDependencies)
UNSUPPORTED(fmi3GetFMUState, "FMU states", fmi3FMUState *FMUState)
UNSUPPORTED(fmi3SetFMUState, "FMU states", fmi3FMUState FMUState)
UNSUPPORTED(fmi3FreeFMUState, "FMU states", fmi3FMUState *FMUState)
UNSUPPORTED(fmi3SerializedFMUStateSize, "FMU states", fmi3FMUState FMUState, size_t *size)
UNSUPPORTED(fmi3SerializeFMUState, "FMU states", fmi3FMUState FMUState, fmi3Byte serializedState[],
            size_t size)
UNSUPPORTED(fmi3DeserializeFMUState, "FMU states", const fmi3Byte serializedState[], size_t size,
            fmi3FMUState *FMUState)
UNSUPPORTED(fmi3GetDirectionalDerivative, "directional derivatives", const fmi3ValueReference unknowns[],
            size_t nUnknowns, const fmi3ValueReference knowns[], size_t nKnowns,
            const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity)
UNSUPPORTED(fmi3GetAdjointDerivative, "adjoint derivatives", const fmi3ValueReference unknowns[],
            size_t nUnknowns, const fmi3ValueReference knowns[], size_t nKnowns,
            const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity)
UNSUPPORTED(fmi3ActivateModelPartition, "scheduled execution", fmi3ValueReference clockReference,
            fmi3Float64 activationTime)


#pragma GCC diagnostic pop
fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) {
    ENTER("fmi3EnterConfigurationMode", ANY_MODE);
    return finish(inst, instance_error(inst, "fmi3EnterConfigurationMode: %s has no structural "
                                       "parameters", MODEL_NAME));
}
fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) {
    ENTER("fmi3ExitConfigurationMode", ANY_MODE);
    return finish(inst, instance_error(inst, "fmi3ExitConfigurationMode: not in configuration mode"));
}

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) {
    ENTER("fmi3EvaluateDiscreteStates", ANY_MODE);
    return finish(inst, instance_error(inst, "fmi3EvaluateDiscreteStates: %s has no clocks", MODEL_NAME));
}

/* --------------------------------------------------------------------- co-simulation */

fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    ENTER("fmi3EnterStepMode", ANY_MODE);
    return finish(inst, instance_error(inst, "fmi3EnterStepMode: co-simulation without event mode "
                                       "is in step mode after initialization"));
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                      fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    (void)noSetFMUStatePriorToCurrentPoint;
    ENTER("fmi3DoStep", ST_STEP_COMPLETE);
    if (inst->model_exchange)
        return finish(inst, instance_error(inst, "fmi3DoStep: instantiated for model exchange"));
    Status s = instance_do_step(inst, currentCommunicationPoint, communicationStepSize);
    if (eventHandlingNeeded) *eventHandlingNeeded = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    if (earlyReturn) *earlyReturn = fmi3False;
    if (lastSuccessfulTime) *lastSuccessfulTime = inst->block.time;
    return finish(inst, s);
}

/* -------------------------------------------------------------------- model exchange */

#define ME_ENTER(function, allowed)                                                         \
    ENTER(function, allowed);                                                               \
    if (!inst->model_exchange)                                                              \
    return finish(inst, instance_error(inst, function ": instantiated for co-simulation"))

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation,
                                    fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged,
                                    fmi3Boolean *nextEventTimeDefined, fmi3Float64 *nextEventTime) {
    ME_ENTER("fmi3UpdateDiscreteStates", ST_EVENT);
    int changed, defined;
    double next;
    Status s = instance_event_update(inst, &changed, &defined, &next);
    if (discreteStatesNeedUpdate) *discreteStatesNeedUpdate = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    if (nominalsOfContinuousStatesChanged) *nominalsOfContinuousStatesChanged = fmi3False;
    if (valuesOfContinuousStatesChanged) *valuesOfContinuousStatesChanged = changed != 0;
    if (nextEventTimeDefined) *nextEventTimeDefined = defined != 0;
    if (nextEventTime) *nextEventTime = next;
    return finish(inst, s);
}

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
    ME_ENTER("fmi3EnterContinuousTimeMode", ST_EVENT);
    inst->state = ST_CONTINUOUS;
    return fmi3OK;
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance,
                                       fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint;
    ME_ENTER("fmi3CompletedIntegratorStep", ST_CONTINUOUS);
    NEED(enterEventMode, "fmi3CompletedIntegratorStep");
    NEED(terminateSimulation, "fmi3CompletedIntegratorStep");
    *enterEventMode = fmi3False;
    *terminateSimulation = fmi3False;
    return fmi3OK;
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    ME_ENTER("fmi3SetTime", ST_EVENT | ST_CONTINUOUS);
    return (fmi3Status)instance_set_time(inst, time);
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
    ME_ENTER("fmi3SetContinuousStates", ST_CONTINUOUS);
    return finish(inst, instance_set_states(inst, continuousStates, nContinuousStates));
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                             size_t nContinuousStates) {
    ME_ENTER("fmi3GetContinuousStateDerivatives", CAN_GET);
    return finish(inst, instance_get_derivatives(inst, derivatives, nContinuousStates));
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[],
                                  size_t nEventIndicators) {
    (void)eventIndicators;
    ME_ENTER("fmi3GetEventIndicators", CAN_GET);
    if (nEventIndicators)
        return finish(inst, instance_error(inst, "fmi3GetEventIndicators: the model has none"));
    return fmi3OK;
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
    ME_ENTER("fmi3GetContinuousStates", CAN_GET);
    return finish(inst, instance_get_states(inst, continuousStates, nContinuousStates));
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[],
                                             size_t nContinuousStates) {
    ME_ENTER("fmi3GetNominalsOfContinuousStates", ANY_MODE);
    return finish(inst, instance_get_nominals(inst, nominals, nContinuousStates));
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators) {
    ENTER("fmi3GetNumberOfEventIndicators", ANY_MODE);
    NEED(nEventIndicators, "fmi3GetNumberOfEventIndicators");
    *nEventIndicators = 0;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates) {
    ENTER("fmi3GetNumberOfContinuousStates", ANY_MODE);
    NEED(nContinuousStates, "fmi3GetNumberOfContinuousStates");
    *nContinuousStates = NUM_STATES;
    return fmi3OK;
}
