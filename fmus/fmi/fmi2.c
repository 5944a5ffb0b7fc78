/* The FMI 2.0 co-simulation API of a native fmu-hinf FMU, on top of instance.c.
 *
 * Value references number the scalar elements of the interface table in order (x[1] ... x[n] of a variable are
 * consecutive); config.h gives each variable's first one. */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "instance.h"

static void host_log(Instance *instance, Status status, const char *category, const char *message) {
    const fmi2CallbackFunctions *callbacks = (const fmi2CallbackFunctions *)instance->host_callbacks;
    char escaped[4200];
    size_t i, j = 0;
    if (!callbacks || !callbacks->logger) return;
    /* hosts format the message as printf does: double every '%' so that it shows as written */
    for (i = 0; message[i] && j + 2 < sizeof escaped; i++) {
        escaped[j++] = message[i];
        if (message[i] == '%') escaped[j++] = '%';
    }
    escaped[j] = '\0';
    callbacks->logger(callbacks->componentEnvironment, instance->name, (fmi2Status)status, category, escaped);
}

typedef struct {
    Instance instance;
    fmi2CallbackFunctions callbacks;
} Component;

static int locate(fmi2ValueReference vr, int *variable, int *element) {
    int v;
    for (v = 0; v < NUMBER_OF_VARIABLES; v++)
        if (vr >= (fmi2ValueReference)FIRST_VR[v] && vr < (fmi2ValueReference)(FIRST_VR[v] + VARIABLES[v].count)) {
            *variable = v;
            *element = (int)(vr - (fmi2ValueReference)FIRST_VR[v]);
            return 1;
        }
    return 0;
}

#define INSTANCE(c) (&((Component *)(c))->instance)
#define CHECK(c)                 \
    if (!(c)) return fmi2Error;

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    Component *component;
    (void)fmuResourceLocation;
    (void)visible;
    if (!functions || !functions->logger) return NULL;
    if (fmuType != fmi2CoSimulation || !fmuGUID || strcmp(fmuGUID, INSTANTIATION_TOKEN) != 0) {
        functions->logger(functions->componentEnvironment, instanceName, fmi2Error, "logStatusError",
                          fmuType != fmi2CoSimulation ? "this FMU supports co-simulation only"
                                                      : "the GUID does not match this FMU's modelDescription.xml");
        return NULL;
    }
    component = (Component *)calloc(1, sizeof(Component));
    if (!component) return NULL;
    component->callbacks = *functions;
    instance_init(&component->instance, 2, instanceName, loggingOn, host_log, functions->componentEnvironment,
                  &component->callbacks, NULL);
    return component;
}

void fmi2FreeInstance(fmi2Component c) { free(c); }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    CHECK(c);
    (void)nCategories;
    (void)categories;
    INSTANCE(c)->logging_on = loggingOn;
    return fmi2OK;
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    CHECK(c);
    (void)toleranceDefined, (void)tolerance, (void)stopTimeDefined, (void)stopTime;
    return (fmi2Status)instance_setup(INSTANCE(c), "SetupExperiment", startTime);
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    CHECK(c);
    return (fmi2Status)instance_enter_initialization(INSTANCE(c));
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    CHECK(c);
    return (fmi2Status)instance_exit_initialization(INSTANCE(c));
}

fmi2Status fmi2Terminate(fmi2Component c) {
    CHECK(c);
    return (fmi2Status)instance_terminate(INSTANCE(c));
}

fmi2Status fmi2Reset(fmi2Component c) {
    CHECK(c);
    return (fmi2Status)instance_reset(INSTANCE(c));
}

/* The call allowed now, its arrays given when it names any element, every value reference one of a variable of
   its type: OK, or the instance failed with why not. */
static Status check_references(Instance *instance, const char *call, Access access, const fmi2ValueReference vr[],
                               size_t nvr, const void *values, VariableType type) {
    size_t i;
    if (instance_access(instance, call, access)) return STATUS_ERROR;
    if (nvr && (!vr || !values))
        return instance_fail(instance, "%s refused: no %s array given for nvr = %lu", call, vr ? "value" : "vr",
                             (unsigned long)nvr);
    for (i = 0; i < nvr; i++) {
        int variable, element;
        if (!locate(vr[i], &variable, &element))
            return instance_fail(instance, "%s refused: %u is not a value reference of this FMU", call, vr[i]);
        if (instance_check_variable(instance, call, variable, type)) return STATUS_ERROR;
    }
    return STATUS_OK;
}

static const char *NAMES[2][3] = {{"GetReal", "GetInteger", "GetBoolean"}, {"SetReal", "SetInteger", "SetBoolean"}};

static fmi2Status get_values(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, VariableType type,
                             double *reals, fmi2Integer *integers) {
    Status worst = STATUS_OK;
    size_t i;
    CHECK(c);
    if (check_references(INSTANCE(c), NAMES[0][type], ACCESS_GET, vr, nvr, reals ? (void *)reals : (void *)integers,
                         type))
        return fmi2Error;
    for (i = 0; i < nvr; i++) {
        int variable = 0, element = 0;
        double value = 0.0;
        Status status;
        locate(vr[i], &variable, &element);
        status = instance_get(INSTANCE(c), variable, element, &value);
        if (status >= STATUS_ERROR) return (fmi2Status)status;
        if (status > worst) worst = status;
        if (reals) reals[i] = value;
        else integers[i] = (fmi2Integer)value;
    }
    return (fmi2Status)worst;
}

/* all or none: every element is checked before any is set */
static fmi2Status set_values(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, VariableType type,
                             const double *reals, const fmi2Integer *integers) {
    Status worst = STATUS_OK;
    size_t i;
    int variable = 0, element = 0;
    CHECK(c);
    if (check_references(INSTANCE(c), NAMES[1][type], ACCESS_SET, vr, nvr,
                         reals ? (const void *)reals : (const void *)integers, type))
        return fmi2Error;
    for (i = 0; i < nvr; i++) {
        Status status;
        locate(vr[i], &variable, &element);
        status = instance_check_set(INSTANCE(c), variable, element, reals ? reals[i] : (double)integers[i]);
        if (status >= STATUS_ERROR) return (fmi2Status)status;
        if (status > worst) worst = status;
    }
    if (worst == STATUS_DISCARD) return fmi2Discard; /* a value refused (and logged): none is set */
    for (i = 0; i < nvr; i++) {
        locate(vr[i], &variable, &element);
        instance_apply_set(INSTANCE(c), variable, element, reals ? reals[i] : (double)integers[i]);
    }
    return (fmi2Status)worst;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    return get_values(c, vr, nvr, TYPE_REAL, value, NULL);
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    return get_values(c, vr, nvr, TYPE_INTEGER, NULL, value);
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    return get_values(c, vr, nvr, TYPE_BOOLEAN, NULL, value);
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    return set_values(c, vr, nvr, TYPE_REAL, value, NULL);
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    return set_values(c, vr, nvr, TYPE_INTEGER, NULL, value);
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    return set_values(c, vr, nvr, TYPE_BOOLEAN, NULL, value);
}

static fmi2Status unsupported(fmi2Component c, const char *call) {
    CHECK(c);
    return (fmi2Status)instance_fail(INSTANCE(c), "%s is not supported by %s", call, MODEL_IDENTIFIER_TEXT);
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    (void)vr, (void)value;
    CHECK(c);
    if (instance_access(INSTANCE(c), "GetString", ACCESS_GET)) return fmi2Error;
    return nvr ? unsupported(c, "fmi2GetString (the FMU has no String variables)") : fmi2OK;
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    (void)vr, (void)value;
    CHECK(c);
    if (instance_access(INSTANCE(c), "SetString", ACCESS_SET)) return fmi2Error;
    return nvr ? unsupported(c, "fmi2SetString (the FMU has no String variables)") : fmi2OK;
}

/* -- FMU states: a copy of the instance's snapshot ------------------------------------------- */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) {
    CHECK(c);
    return (fmi2Status)instance_state_get(INSTANCE(c), state);
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) {
    CHECK(c);
    return (fmi2Status)instance_state_set(INSTANCE(c), state);
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state) {
    CHECK(c);
    instance_state_free(state);
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size) {
    CHECK(c);
    return (fmi2Status)instance_state_size_of(INSTANCE(c), state, size);
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte serializedState[], size_t size) {
    CHECK(c);
    return (fmi2Status)instance_state_serialize(INSTANCE(c), state, (unsigned char *)serializedState, size);
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size, fmi2FMUstate *state) {
    CHECK(c);
    return (fmi2Status)instance_state_deserialize(INSTANCE(c), (const unsigned char *)serializedState, size, state);
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    (void)vUnknown_ref, (void)nUnknown, (void)vKnown_ref, (void)nKnown, (void)dvKnown, (void)dvUnknown;
    return unsupported(c, "fmi2GetDirectionalDerivative (providesDirectionalDerivative is false)");
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr, (void)nvr, (void)order, (void)value;
    return unsupported(c, "fmi2SetRealInputDerivatives (canInterpolateInputs is false)");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr, (void)nvr, (void)order, (void)value;
    return unsupported(c, "fmi2GetRealOutputDerivatives (maxOutputDerivativeOrder is 0)");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    CHECK(c);
    (void)noSetFMUStatePriorToCurrentPoint;
    return (fmi2Status)instance_do_step(INSTANCE(c), currentCommunicationPoint, communicationStepSize);
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    return unsupported(c, "fmi2CancelStep (steps complete before fmi2DoStep returns)");
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)s, (void)value;
    return unsupported(c, "fmi2GetStatus (steps are never pending)");
}
/* FMI 2.0 allows the status functions after a step (stepComplete, stepFailed, stepInProgress) and after Terminate */
static Status status_allowed(fmi2Component c, const char *call, const void *value) {
    if (instance_require(INSTANCE(c), call, IN(PHASE_STEPPING) | IN(PHASE_TERMINATED), "after initialization only"))
        return STATUS_ERROR;
    return value ? STATUS_OK : instance_fail(INSTANCE(c), "%s refused: no place for the value", call);
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    CHECK(c);
    if (status_allowed(c, "GetRealStatus", value)) return fmi2Error;
    if (s == fmi2LastSuccessfulTime) {
        *value = INSTANCE(c)->s.time;
        return fmi2OK;
    }
    return unsupported(c, "fmi2GetRealStatus for this status kind");
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s, (void)value;
    return unsupported(c, "fmi2GetIntegerStatus");
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    CHECK(c);
    if (status_allowed(c, "GetBooleanStatus", value)) return fmi2Error;
    if (s == fmi2Terminated) {
        *value = fmi2False;
        return fmi2OK;
    }
    return unsupported(c, "fmi2GetBooleanStatus for this status kind");
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)s, (void)value;
    return unsupported(c, "fmi2GetStringStatus");
}
