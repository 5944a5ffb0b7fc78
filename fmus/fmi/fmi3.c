/* The FMI 3.0 co-simulation API of a native fmu-hinf FMU, on top of instance.c.
 *
 * Each variable of the interface table is one FMI 3 variable (an array with its dimensions); its value
 * reference is its index in the table plus one, and 0 is the independent variable time. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "instance.h"

static void host_log(Instance *instance, Status status, const char *category, const char *message) {
    fmi3LogMessageCallback logger = (fmi3LogMessageCallback)instance->host_logger;
    if (logger) logger(instance->environment, (fmi3Status)status, category, message);
}

typedef struct {
    Instance instance;
} Component;

#define INSTANCE(c) (&((Component *)(c))->instance)
#define CHECK(c)                 \
    if (!(c)) return fmi3Error;

static fmi3Status unsupported(fmi3Instance c, const char *call) {
    CHECK(c);
    return (fmi3Status)instance_fail(INSTANCE(c), "%s is not supported by %s (a co-simulation FMU of Float64, Int32 "
                                     "and Boolean variables)", call, MODEL_IDENTIFIER_TEXT);
}

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    CHECK(c);
    (void)nCategories, (void)categories;
    INSTANCE(c)->logging_on = loggingOn;
    return fmi3OK;
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate) {
    Component *component;
    (void)resourcePath, (void)visible, (void)earlyReturnAllowed, (void)requiredIntermediateVariables;
    (void)nRequiredIntermediateVariables, (void)intermediateUpdate;
    if (!instantiationToken || strcmp(instantiationToken, INSTANTIATION_TOKEN) != 0 || eventModeUsed) {
        if (logMessage)
            logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                       eventModeUsed ? "this FMU does not support event mode"
                                     : "the instantiation token does not match this FMU's modelDescription.xml");
        return NULL;
    }
    component = (Component *)calloc(1, sizeof(Component));
    if (!component) return NULL;
    instance_init(&component->instance, 3, instanceName, loggingOn, host_log, instanceEnvironment, NULL,
                  (void (*)(void))logMessage);
    return component;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    (void)instanceName, (void)instantiationToken, (void)resourcePath, (void)visible, (void)loggingOn;
    if (logMessage) logMessage(instanceEnvironment, fmi3Error, "logStatusError", "this FMU is for co-simulation only");
    return NULL;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName, (void)instantiationToken, (void)resourcePath, (void)visible, (void)loggingOn;
    (void)clockUpdate, (void)lockPreemption, (void)unlockPreemption;
    if (logMessage) logMessage(instanceEnvironment, fmi3Error, "logStatusError", "this FMU is for co-simulation only");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance c) { free(c); }

fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    Status status;
    CHECK(c);
    (void)toleranceDefined, (void)tolerance, (void)stopTimeDefined, (void)stopTime;
    if ((status = instance_setup(INSTANCE(c), "EnterInitializationMode", startTime)) != STATUS_OK)
        return (fmi3Status)status;
    return (fmi3Status)instance_enter_initialization(INSTANCE(c));
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance c) {
    CHECK(c);
    return (fmi3Status)instance_exit_initialization(INSTANCE(c));
}

fmi3Status fmi3EnterEventMode(fmi3Instance c) { return unsupported(c, "fmi3EnterEventMode"); }

fmi3Status fmi3Terminate(fmi3Instance c) {
    CHECK(c);
    return (fmi3Status)instance_terminate(INSTANCE(c));
}

fmi3Status fmi3Reset(fmi3Instance c) {
    CHECK(c);
    return (fmi3Status)instance_reset(INSTANCE(c));
}

/* -- values: each reference is a whole variable, its elements in row-major order ------------- */

static const char *NAMES[2][3] = {{"GetFloat64", "GetInt32", "GetBoolean"}, {"SetFloat64", "SetInt32", "SetBoolean"}};

/* The call allowed now, its arrays given when it transfers anything, every value reference one of a variable of its
   type (or, for getting Float64, 0: time), and nValues the number of their elements: OK, or the instance failed with
   why not. */
static Status check_references(Instance *instance, const char *call, Access access, const fmi3ValueReference vr[],
                               size_t nvr, const void *values, size_t nValues, VariableType type) {
    size_t i, elements = 0;
    if (instance_access(instance, call, access)) return STATUS_ERROR;
    if ((nvr && !vr) || (nValues && !values))
        return instance_fail(instance, "%s refused: no %s array given for %s = %lu", call, nvr && !vr ? "vr" : "value",
                             nvr && !vr ? "nvr" : "nValues", (unsigned long)(nvr && !vr ? nvr : nValues));
    for (i = 0; i < nvr; i++) {
        if (vr[i] == 0 && type == TYPE_REAL && access == ACCESS_GET) { /* time */
            elements++;
            continue;
        }
        /* a value reference is an unsigned number: compared as one with the table before it indexes anything */
        if (vr[i] == 0 || vr[i] > (fmi3ValueReference)NUMBER_OF_VARIABLES)
            return instance_fail(instance, "%s refused: %u is not a value reference of a variable of this type", call,
                                 vr[i]);
        if (instance_check_variable(instance, call, (int)(vr[i] - 1), type)) return STATUS_ERROR;
        elements += (size_t)VARIABLES[vr[i] - 1].count;
    }
    if (elements != nValues)
        return instance_fail(instance, "%s refused: nValues = %lu, but the variables have %lu elements", call,
                             (unsigned long)nValues, (unsigned long)elements);
    return STATUS_OK;
}

static double value_at(size_t position, const double *reals, const fmi3Int32 *integers, const fmi3Boolean *booleans) {
    return reals ? reals[position] : integers ? (double)integers[position] : (double)(booleans[position] != 0);
}

static fmi3Status transfer(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, size_t nValues,
                           VariableType type, int set, double *reals, fmi3Int32 *integers, fmi3Boolean *booleans,
                           const double *in_reals, const fmi3Int32 *in_integers, const fmi3Boolean *in_booleans) {
    Instance *instance;
    Status worst = STATUS_OK;
    size_t i, position;
    int pass;
    const void *values = set ? (in_reals ? (const void *)in_reals : in_integers ? (const void *)in_integers
                                                                                : (const void *)in_booleans)
                             : (reals ? (const void *)reals : integers ? (const void *)integers
                                                                       : (const void *)booleans);
    CHECK(c);
    instance = INSTANCE(c);
    if (check_references(instance, NAMES[set][type], set ? ACCESS_SET : ACCESS_GET, vr, nvr, values, nValues, type))
        return fmi3Error;
    /* a set is all or none: its first pass checks every element, its second sets them */
    for (pass = set ? 0 : 1; pass < 2; pass++) {
        for (i = 0, position = 0; i < nvr; i++) {
            int variable, element;
            if (vr[i] == 0) { /* time */
                reals[position++] = instance->s.time;
                continue;
            }
            variable = (int)(vr[i] - 1);
            for (element = 0; element < VARIABLES[variable].count; element++, position++) {
                Status status = STATUS_OK;
                double value = 0.0;
                if (set && pass) {
                    instance_apply_set(instance, variable, element, value_at(position, in_reals, in_integers,
                                                                             in_booleans));
                } else if (set) {
                    status = instance_check_set(instance, variable, element,
                                                value_at(position, in_reals, in_integers, in_booleans));
                } else {
                    status = instance_get(instance, variable, element, &value);
                    if (reals) reals[position] = value;
                    else if (integers) integers[position] = (fmi3Int32)value;
                    else booleans[position] = value != 0.0;
                }
                if (status >= STATUS_ERROR) return (fmi3Status)status;
                if (status > worst) worst = status;
            }
        }
        if (worst == STATUS_DISCARD) return fmi3Discard; /* a value refused: none is set */
    }
    return (fmi3Status)worst;
}

fmi3Status fmi3GetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 values[],
                          size_t nValues) {
    return transfer(c, vr, nvr, nValues, TYPE_REAL, 0, values, NULL, NULL, NULL, NULL, NULL);
}
fmi3Status fmi3GetInt32(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3Int32 values[],
                        size_t nValues) {
    return transfer(c, vr, nvr, nValues, TYPE_INTEGER, 0, NULL, values, NULL, NULL, NULL, NULL);
}
fmi3Status fmi3GetBoolean(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3Boolean values[],
                          size_t nValues) {
    return transfer(c, vr, nvr, nValues, TYPE_BOOLEAN, 0, NULL, NULL, values, NULL, NULL, NULL);
}
fmi3Status fmi3SetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 values[],
                          size_t nValues) {
    return transfer(c, vr, nvr, nValues, TYPE_REAL, 1, NULL, NULL, NULL, values, NULL, NULL);
}
fmi3Status fmi3SetInt32(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3Int32 values[],
                        size_t nValues) {
    return transfer(c, vr, nvr, nValues, TYPE_INTEGER, 1, NULL, NULL, NULL, NULL, values, NULL);
}
fmi3Status fmi3SetBoolean(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3Boolean values[],
                          size_t nValues) {
    return transfer(c, vr, nvr, nValues, TYPE_BOOLEAN, 1, NULL, NULL, NULL, NULL, NULL, values);
}

/* the types this FMU has no variables of: empty calls succeed where a get or set may be made, others are refused */
static fmi3Status no_variables(fmi3Instance c, const char *call, Access access, size_t nvr, size_t nValues) {
    CHECK(c);
    if (instance_access(INSTANCE(c), call, access)) return fmi3Error;
    return nvr || nValues ? unsupported(c, call) : fmi3OK;
}
#define NO_VARIABLES_OF(Type, CType)                                                                            \
    fmi3Status fmi3Get##Type(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, CType values[],          \
                             size_t nValues) {                                                                  \
        (void)vr, (void)values;                                                                                 \
        return no_variables(c, "fmi3Get" #Type, ACCESS_GET, nvr, nValues);                                      \
    }                                                                                                           \
    fmi3Status fmi3Set##Type(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const CType values[],    \
                             size_t nValues) {                                                                  \
        (void)vr, (void)values;                                                                                 \
        return no_variables(c, "fmi3Set" #Type, ACCESS_SET, nvr, nValues);                                      \
    }
NO_VARIABLES_OF(Float32, fmi3Float32)
NO_VARIABLES_OF(Int8, fmi3Int8)
NO_VARIABLES_OF(UInt8, fmi3UInt8)
NO_VARIABLES_OF(Int16, fmi3Int16)
NO_VARIABLES_OF(UInt16, fmi3UInt16)
NO_VARIABLES_OF(UInt32, fmi3UInt32)
NO_VARIABLES_OF(Int64, fmi3Int64)
NO_VARIABLES_OF(UInt64, fmi3UInt64)
NO_VARIABLES_OF(String, fmi3String)
#undef NO_VARIABLES_OF

fmi3Status fmi3GetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, size_t valueSizes[],
                         fmi3Binary values[], size_t nValues) {
    (void)vr, (void)valueSizes, (void)values;
    return no_variables(c, "fmi3GetBinary", ACCESS_GET, nvr, nValues);
}
fmi3Status fmi3SetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const size_t valueSizes[],
                         const fmi3Binary values[], size_t nValues) {
    (void)vr, (void)valueSizes, (void)values;
    return no_variables(c, "fmi3SetBinary", ACCESS_SET, nvr, nValues);
}
fmi3Status fmi3GetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3Clock values[]) {
    (void)vr, (void)values;
    return nvr ? unsupported(c, "fmi3GetClock") : fmi3OK;
}
fmi3Status fmi3SetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3Clock values[]) {
    (void)vr, (void)values;
    return nvr ? unsupported(c, "fmi3SetClock") : fmi3OK;
}

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance c, fmi3ValueReference valueReference,
                                               size_t *nDependencies) {
    (void)valueReference, (void)nDependencies;
    return unsupported(c, "fmi3GetNumberOfVariableDependencies (ModelStructure lists the dependencies)");
}
fmi3Status fmi3GetVariableDependencies(fmi3Instance c, fmi3ValueReference dependent, size_t elementIndicesOfDependent[],
                                       fmi3ValueReference independents[], size_t elementIndicesOfIndependents[],
                                       fmi3DependencyKind dependencyKinds[], size_t nDependencies) {
    (void)dependent, (void)elementIndicesOfDependent, (void)independents, (void)elementIndicesOfIndependents;
    (void)dependencyKinds, (void)nDependencies;
    return unsupported(c, "fmi3GetVariableDependencies (ModelStructure lists the dependencies)");
}

/* -- FMU states --------------------------------------------------------------------------------- */

fmi3Status fmi3GetFMUState(fmi3Instance c, fmi3FMUState *state) {
    CHECK(c);
    return (fmi3Status)instance_state_get(INSTANCE(c), state);
}

fmi3Status fmi3SetFMUState(fmi3Instance c, fmi3FMUState state) {
    CHECK(c);
    return (fmi3Status)instance_state_set(INSTANCE(c), state);
}

fmi3Status fmi3FreeFMUState(fmi3Instance c, fmi3FMUState *state) {
    CHECK(c);
    instance_state_free(state);
    return fmi3OK;
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance c, fmi3FMUState state, size_t *size) {
    CHECK(c);
    return (fmi3Status)instance_state_size_of(INSTANCE(c), state, size);
}

fmi3Status fmi3SerializeFMUState(fmi3Instance c, fmi3FMUState state, fmi3Byte serializedState[], size_t size) {
    CHECK(c);
    return (fmi3Status)instance_state_serialize(INSTANCE(c), state, (unsigned char *)serializedState, size);
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance c, const fmi3Byte serializedState[], size_t size, fmi3FMUState *state) {
    CHECK(c);
    return (fmi3Status)instance_state_deserialize(INSTANCE(c), (const unsigned char *)serializedState, size, state);
}

/* -- what a co-simulation FMU of this kind does not offer --------------------------------------- */

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance c, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                        const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                        size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    (void)unknowns, (void)nUnknowns, (void)knowns, (void)nKnowns, (void)seed, (void)nSeed, (void)sensitivity;
    (void)nSensitivity;
    return unsupported(c, "fmi3GetDirectionalDerivative");
}
fmi3Status fmi3GetAdjointDerivative(fmi3Instance c, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                    const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                    size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    (void)unknowns, (void)nUnknowns, (void)knowns, (void)nKnowns, (void)seed, (void)nSeed, (void)sensitivity;
    (void)nSensitivity;
    return unsupported(c, "fmi3GetAdjointDerivative");
}
fmi3Status fmi3EnterConfigurationMode(fmi3Instance c) { return unsupported(c, "fmi3EnterConfigurationMode"); }
fmi3Status fmi3ExitConfigurationMode(fmi3Instance c) { return unsupported(c, "fmi3ExitConfigurationMode"); }
fmi3Status fmi3GetIntervalDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 intervals[],
                                  fmi3IntervalQualifier qualifiers[]) {
    (void)vr, (void)nvr, (void)intervals, (void)qualifiers;
    return unsupported(c, "fmi3GetIntervalDecimal");
}
fmi3Status fmi3GetIntervalFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3UInt64 counters[],
                                   fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[]) {
    (void)vr, (void)nvr, (void)counters, (void)resolutions, (void)qualifiers;
    return unsupported(c, "fmi3GetIntervalFraction");
}
fmi3Status fmi3GetShiftDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 shifts[]) {
    (void)vr, (void)nvr, (void)shifts;
    return unsupported(c, "fmi3GetShiftDecimal");
}
fmi3Status fmi3GetShiftFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3UInt64 counters[],
                                fmi3UInt64 resolutions[]) {
    (void)vr, (void)nvr, (void)counters, (void)resolutions;
    return unsupported(c, "fmi3GetShiftFraction");
}
fmi3Status fmi3SetIntervalDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                  const fmi3Float64 intervals[]) {
    (void)vr, (void)nvr, (void)intervals;
    return unsupported(c, "fmi3SetIntervalDecimal");
}
fmi3Status fmi3SetIntervalFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                   const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    (void)vr, (void)nvr, (void)counters, (void)resolutions;
    return unsupported(c, "fmi3SetIntervalFraction");
}
fmi3Status fmi3SetShiftDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 shifts[]) {
    (void)vr, (void)nvr, (void)shifts;
    return unsupported(c, "fmi3SetShiftDecimal");
}
fmi3Status fmi3SetShiftFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    (void)vr, (void)nvr, (void)counters, (void)resolutions;
    return unsupported(c, "fmi3SetShiftFraction");
}
fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance c) { return unsupported(c, "fmi3EvaluateDiscreteStates"); }
fmi3Status fmi3UpdateDiscreteStates(fmi3Instance c, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation, fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged, fmi3Boolean *nextEventTimeDefined,
                                    fmi3Float64 *nextEventTime) {
    (void)discreteStatesNeedUpdate, (void)terminateSimulation, (void)nominalsOfContinuousStatesChanged;
    (void)valuesOfContinuousStatesChanged, (void)nextEventTimeDefined, (void)nextEventTime;
    return unsupported(c, "fmi3UpdateDiscreteStates");
}
fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance c) { return unsupported(c, "fmi3EnterContinuousTimeMode"); }
fmi3Status fmi3CompletedIntegratorStep(fmi3Instance c, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint, (void)enterEventMode, (void)terminateSimulation;
    return unsupported(c, "fmi3CompletedIntegratorStep");
}
fmi3Status fmi3SetTime(fmi3Instance c, fmi3Float64 time) {
    (void)time;
    return unsupported(c, "fmi3SetTime");
}
fmi3Status fmi3SetContinuousStates(fmi3Instance c, const fmi3Float64 continuousStates[], size_t nContinuousStates) {
    (void)continuousStates, (void)nContinuousStates;
    return unsupported(c, "fmi3SetContinuousStates");
}
fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance c, fmi3Float64 derivatives[], size_t nContinuousStates) {
    (void)derivatives, (void)nContinuousStates;
    return unsupported(c, "fmi3GetContinuousStateDerivatives");
}
fmi3Status fmi3GetEventIndicators(fmi3Instance c, fmi3Float64 eventIndicators[], size_t nEventIndicators) {
    (void)eventIndicators, (void)nEventIndicators;
    return unsupported(c, "fmi3GetEventIndicators");
}
fmi3Status fmi3GetContinuousStates(fmi3Instance c, fmi3Float64 continuousStates[], size_t nContinuousStates) {
    (void)continuousStates, (void)nContinuousStates;
    return unsupported(c, "fmi3GetContinuousStates");
}
fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance c, fmi3Float64 nominals[], size_t nContinuousStates) {
    (void)nominals, (void)nContinuousStates;
    return unsupported(c, "fmi3GetNominalsOfContinuousStates");
}
fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance c, size_t *nEventIndicators) {
    (void)nEventIndicators;
    return unsupported(c, "fmi3GetNumberOfEventIndicators");
}
fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance c, size_t *nContinuousStates) {
    (void)nContinuousStates;
    return unsupported(c, "fmi3GetNumberOfContinuousStates");
}
fmi3Status fmi3EnterStepMode(fmi3Instance c) { return unsupported(c, "fmi3EnterStepMode (no event mode)"); }
fmi3Status fmi3GetOutputDerivatives(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3Int32 orders[],
                                    fmi3Float64 values[], size_t nValues) {
    (void)vr, (void)nvr, (void)orders, (void)values, (void)nValues;
    return unsupported(c, "fmi3GetOutputDerivatives");
}

fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 currentCommunicationPoint, fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *eventHandlingNeeded,
                      fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    fmi3Status status;
    CHECK(c);
    (void)noSetFMUStatePriorToCurrentPoint;
    status = (fmi3Status)instance_do_step(INSTANCE(c), currentCommunicationPoint, communicationStepSize);
    if (eventHandlingNeeded) *eventHandlingNeeded = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    if (earlyReturn) *earlyReturn = fmi3False;
    if (lastSuccessfulTime) *lastSuccessfulTime = INSTANCE(c)->s.time;
    return status;
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance c, fmi3ValueReference clockReference, fmi3Float64 activationTime) {
    (void)clockReference, (void)activationTime;
    return unsupported(c, "fmi3ActivateModelPartition");
}
