/* The lifecycle and the variables of a native FMU instance (see instance.h). */
#include "instance.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define STATE_MAGIC 0x464d5548u /* "FMUH": a serialized state of this FMU begins with it */
#define TIME_TOLERANCE 1e-9

static const char *PHASE_NAMES[] = {"instantiated", "in initialization mode", "stepping", "terminated", "failed"};

void instance_init(Instance *instance, const char *name, int logging_on, LogFunction log, void *environment,
                   const void *host_callbacks, void (*host_logger)(void)) {
    memset(instance, 0, sizeof *instance);
    snprintf(instance->name, sizeof instance->name, "%s", name ? name : MODEL_IDENTIFIER_TEXT);
    instance->logging_on = logging_on;
    instance->log = log;
    instance->environment = environment;
    instance->host_callbacks = host_callbacks;
    instance->host_logger = host_logger;
    memcpy(instance->s.real, REAL_START, sizeof instance->s.real);
    memcpy(instance->s.integer, INTEGER_START, sizeof instance->s.integer);
    memcpy(instance->s.boolean, BOOLEAN_START, sizeof instance->s.boolean);
    instance->s.phase = PHASE_INSTANTIATED;
}

static void vlog(Instance *instance, Status status, const char *format, va_list args) {
    char message[2048];
    if (!instance->log || (status == STATUS_OK && !instance->logging_on)) return;
    vsnprintf(message, sizeof message, format, args);
    instance->log(instance, status, status == STATUS_OK ? "logAll" : status == STATUS_WARNING ? "logStatusWarning"
                                   : status == STATUS_DISCARD ? "logStatusDiscard" : "logStatusError", message);
}

void instance_log(Instance *instance, Status status, const char *format, ...) {
    va_list args;
    va_start(args, format);
    vlog(instance, status, format, args);
    va_end(args);
}

Status instance_fail(Instance *instance, const char *format, ...) {
    va_list args;
    va_start(args, format);
    vsnprintf(instance->failure, sizeof instance->failure, format, args);
    va_end(args);
    instance->s.phase = PHASE_FAILED;
    instance_log(instance, STATUS_ERROR, "%s", instance->failure);
    return STATUS_ERROR;
}

static Status refuse(Instance *instance, const char *call, const char *when) {
    if (instance->s.phase == PHASE_FAILED)
        instance_log(instance, STATUS_ERROR, "%s refused: the FMU failed earlier (%s); reset it", call,
                     instance->failure);
    else
        instance_log(instance, STATUS_ERROR, "%s refused: it is allowed %s, and the FMU is %s", call, when,
                     PHASE_NAMES[instance->s.phase]);
    return STATUS_ERROR;
}

Status instance_setup(Instance *instance, double start_time) {
    if (instance->s.phase != PHASE_INSTANTIATED)
        return refuse(instance, "SetupExperiment", "after instantiation or reset only");
    if (!isfinite(start_time)) {
        instance_log(instance, STATUS_ERROR, "SetupExperiment refused: the start time %g is not finite", start_time);
        return STATUS_ERROR;
    }
    instance->s.time = start_time;
    return STATUS_OK;
}

Status instance_enter_initialization(Instance *instance) {
    if (instance->s.phase != PHASE_INSTANTIATED)
        return refuse(instance, "EnterInitializationMode", "after instantiation or reset only");
    instance->s.phase = PHASE_INITIALIZATION;
    return STATUS_OK;
}

Status instance_exit_initialization(Instance *instance) {
    Status status;
    if (instance->s.phase != PHASE_INITIALIZATION)
        return refuse(instance, "ExitInitializationMode", "in initialization mode only");
    status = model_start(instance);
    if (status >= STATUS_ERROR) {
        if (instance->s.phase != PHASE_FAILED) instance_fail(instance, "ExitInitializationMode failed");
        return status;
    }
    instance->s.phase = PHASE_STEPPING;
    return status;
}

Status instance_do_step(Instance *instance, double t, double h) {
    Status status;
    if (instance->s.phase != PHASE_STEPPING) return refuse(instance, "DoStep", "after initialization only");
    if (!(h > 0.0) || !isfinite(h)) {
        instance_log(instance, STATUS_ERROR, "DoStep refused: the communication step size must be > 0 and finite, "
                     "got %.17g", h);
        return STATUS_ERROR;
    }
    if (!(fabs(t - instance->s.time) <= TIME_TOLERANCE * fmax(1.0, fmax(fabs(t), fabs(instance->s.time))))) {
        instance_log(instance, STATUS_ERROR, "DoStep refused: the step starts at t = %.17g, but the FMU is at "
                     "t = %.17g (steps must follow each other)", t, instance->s.time);
        return STATUS_ERROR;
    }
    status = model_step(instance, t, h);
    if (status >= STATUS_ERROR) return status;
    instance->s.time = t + h;
    return status;
}

Status instance_terminate(Instance *instance) {
    if (instance->s.phase != PHASE_STEPPING && instance->s.phase != PHASE_INITIALIZATION)
        return refuse(instance, "Terminate", "after initialization only");
    instance->s.phase = PHASE_TERMINATED;
    return STATUS_OK;
}

Status instance_reset(Instance *instance) {
    char name[sizeof instance->name];
    memcpy(name, instance->name, sizeof name);
    instance_init(instance, name, instance->logging_on, instance->log, instance->environment, instance->host_callbacks,
                  instance->host_logger);
    return STATUS_OK;
}

static const char *type_name(VariableType type) {
    return type == TYPE_REAL ? "Real" : type == TYPE_INTEGER ? "Integer" : "Boolean";
}

static Status check_variable(Instance *instance, int variable, int element, VariableType type, const char *call) {
    if (variable < 0 || variable >= NUMBER_OF_VARIABLES || element < 0 || element >= VARIABLES[variable].count) {
        instance_log(instance, STATUS_ERROR, "%s refused: unknown value reference", call);
        return STATUS_ERROR;
    }
    if (VARIABLES[variable].type != type) {
        instance_log(instance, STATUS_ERROR, "%s refused: %s is a %s variable", call, VARIABLES[variable].name,
                     type_name(VARIABLES[variable].type));
        return STATUS_ERROR;
    }
    return STATUS_OK;
}

Status instance_get(Instance *instance, int variable, int element, VariableType type, double *value) {
    const VariableInfo *info;
    Status status = check_variable(instance, variable, element, type, "Get");
    if (status != STATUS_OK) return status;
    if (instance->s.phase == PHASE_FAILED) return refuse(instance, "Get", "before a failure");
    info = &VARIABLES[variable];
    if (info->causality == CAUSALITY_OUTPUT && instance->s.phase == PHASE_STEPPING) {
        status = model_before_get(instance);
        if (status >= STATUS_ERROR) return status;
    }
    switch (type) {
    case TYPE_REAL: *value = instance->s.real[info->offset + element]; break;
    case TYPE_INTEGER: *value = instance->s.integer[info->offset + element]; break;
    default: *value = instance->s.boolean[info->offset + element]; break;
    }
    return status;
}

Status instance_set(Instance *instance, int variable, int element, VariableType type, double value) {
    const VariableInfo *info;
    Status status = check_variable(instance, variable, element, type, "Set");
    Phase phase = instance->s.phase;
    if (status != STATUS_OK) return status;
    info = &VARIABLES[variable];
    if (phase == PHASE_FAILED || phase == PHASE_TERMINATED) return refuse(instance, "Set", "before termination");
    if (info->causality == CAUSALITY_OUTPUT) {
        instance_log(instance, STATUS_ERROR, "Set refused: %s is an output of %s; only its inputs and parameters "
                     "can be set", info->name, MODEL_IDENTIFIER_TEXT);
        return STATUS_ERROR;
    }
    if (info->variability == VARIABILITY_FIXED && phase == PHASE_STEPPING) {
        instance_log(instance, STATUS_ERROR, "Set refused: %s is a fixed parameter; it can be set only before "
                     "ExitInitializationMode", info->name);
        return STATUS_ERROR;
    }
    if (type == TYPE_REAL && !(isfinite(value) && fabs(value) <= LARGEST_VALUE)) {
        instance_log(instance, STATUS_DISCARD, "%s = %g rejected: values must be finite and at most %g in "
                     "magnitude; %.17g is kept", info->name, value, LARGEST_VALUE,
                     instance->s.real[info->offset + element]);
        return STATUS_DISCARD;
    }
    if (info->options && (value < 1 || value > info->options)) {
        instance_log(instance, STATUS_ERROR, "%s = %g rejected: choose one of %s", info->name, value, info->legend);
        return STATUS_ERROR;
    }
    if ((status = model_check(instance, variable, element, value)) >= STATUS_ERROR) return status;
    switch (type) {
    case TYPE_REAL: instance->s.real[info->offset + element] = value; break;
    case TYPE_INTEGER: instance->s.integer[info->offset + element] = (int)value; break;
    default: instance->s.boolean[info->offset + element] = value != 0; break;
    }
    model_after_set(instance, variable, element);
    return status;
}

/* A serialized state: magic, its size, the build's token, then the snapshot. */
typedef struct {
    unsigned int magic, size;
    char token[64];
} StateHeader;

size_t instance_state_size(void) { return sizeof(StateHeader) + sizeof(Snapshot); }

static void save(const Instance *instance, unsigned char *bytes) {
    StateHeader header;
    memset(&header, 0, sizeof header);
    header.magic = STATE_MAGIC;
    header.size = (unsigned int)sizeof(Snapshot);
    snprintf(header.token, sizeof header.token, "%s", INSTANTIATION_TOKEN);
    memcpy(bytes, &header, sizeof header);
    memcpy(bytes + sizeof header, &instance->s, sizeof(Snapshot));
}

static Status restore(Instance *instance, const unsigned char *bytes, size_t size) {
    StateHeader header;
    if (size != instance_state_size()) {
        instance_log(instance, STATUS_ERROR, "the FMU state has %zu bytes; this FMU's states have %zu", size,
                     instance_state_size());
        return STATUS_ERROR;
    }
    memcpy(&header, bytes, sizeof header);
    if (header.magic != STATE_MAGIC || header.size != sizeof(Snapshot) ||
        strncmp(header.token, INSTANTIATION_TOKEN, sizeof header.token - 1) != 0) {
        instance_log(instance, STATUS_ERROR, "the FMU state was saved by another FMU (or another build of it)");
        return STATUS_ERROR;
    }
    memcpy(&instance->s, bytes + sizeof header, sizeof(Snapshot));
    return STATUS_OK;
}

Status instance_state_get(Instance *instance, void **state) {
    if (!state) return instance_log(instance, STATUS_ERROR, "GetFMUState refused: no place for the state"), STATUS_ERROR;
    if (!*state) *state = malloc(instance_state_size());
    if (!*state) return instance_log(instance, STATUS_ERROR, "GetFMUState failed: out of memory"), STATUS_ERROR;
    save(instance, (unsigned char *)*state);
    return STATUS_OK;
}

Status instance_state_set(Instance *instance, const void *state) {
    if (!state) return instance_log(instance, STATUS_ERROR, "SetFMUState refused: no state given"), STATUS_ERROR;
    return restore(instance, (const unsigned char *)state, instance_state_size());
}

void instance_state_free(void **state) {
    if (state) {
        free(*state);
        *state = NULL;
    }
}

Status instance_state_serialize(Instance *instance, const void *state, unsigned char *bytes, size_t size) {
    if (!state || size < instance_state_size()) {
        instance_log(instance, STATUS_ERROR, "SerializeFMUState refused: %s", state ? "the buffer is shorter than "
                     "SerializedFMUStateSize" : "no state given");
        return STATUS_ERROR;
    }
    memcpy(bytes, state, instance_state_size());
    return STATUS_OK;
}

Status instance_state_deserialize(Instance *instance, const unsigned char *bytes, size_t size, void **state) {
    Snapshot kept = instance->s; /* validate by restoring, then put the instance back as it was */
    Status status = restore(instance, bytes, size);
    instance->s = kept;
    if (status != STATUS_OK) return status;
    if (!*state) *state = malloc(instance_state_size());
    if (!*state) return instance_log(instance, STATUS_ERROR, "DeserializeFMUState failed: out of memory"), STATUS_ERROR;
    memcpy(*state, bytes, instance_state_size());
    return STATUS_OK;
}
