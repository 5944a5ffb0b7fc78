/* The lifecycle and the variables of a native FMU instance (see instance.h). */
#include "instance.h"

#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define STATE_MAGIC 0x464d5548u /* "FMUH": a serialized state of this FMU begins with it */

static const char *PHASE_NAMES[PHASE_COUNT] = {"instantiated", "in initialization mode", "stepping", "terminated",
                                               "failed"};

void instance_init(Instance *instance, int fmi, const char *name, int logging_on, LogFunction log, void *environment,
                   const void *host_callbacks, void (*host_logger)(void)) {
    memset(instance, 0, sizeof *instance);
    snprintf(instance->name, sizeof instance->name, "%s", name ? name : MODEL_IDENTIFIER_TEXT);
    instance->fmi = fmi;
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
    char message[sizeof instance->s.failure];
    va_list args;
    va_start(args, format);
    vsnprintf(message, sizeof message, format, args);
    va_end(args);
    if (instance->s.phase != PHASE_FAILED) {
        memcpy(instance->s.failure, message, sizeof message);
        instance->s.phase = PHASE_FAILED;
    }
    instance_log(instance, STATUS_ERROR, "%s", message);
    return STATUS_ERROR;
}

int instance_finite(int count, const double *values) {
    int i;
    for (i = 0; i < count; i++)
        if (!isfinite(values[i])) return 0;
    return 1;
}

Status instance_require(Instance *instance, const char *call, unsigned phases, const char *when) {
    if (phases & IN(instance->s.phase)) return STATUS_OK;
    if (instance->s.phase == PHASE_FAILED)
        return instance_fail(instance, "%s refused: the FMU failed earlier (%s); reset it", call, instance->s.failure);
    return instance_fail(instance, "%s refused: it is allowed %s, and the FMU is %s", call, when,
                         PHASE_NAMES[instance->s.phase]);
}

Status instance_setup(Instance *instance, const char *call, double start_time) {
    if (instance_require(instance, call, IN(PHASE_INSTANTIATED), "after instantiation or reset only"))
        return STATUS_ERROR;
    if (!isfinite(start_time))
        return instance_fail(instance, "%s refused: the start time %g is not finite", call, start_time);
    instance->s.time = start_time;
    return STATUS_OK;
}

Status instance_enter_initialization(Instance *instance) {
    if (instance_require(instance, "EnterInitializationMode", IN(PHASE_INSTANTIATED),
                         "after instantiation or reset only"))
        return STATUS_ERROR;
    instance->s.phase = PHASE_INITIALIZATION;
    return STATUS_OK;
}

Status instance_exit_initialization(Instance *instance) {
    Status status;
    if (instance_require(instance, "ExitInitializationMode", IN(PHASE_INITIALIZATION), "in initialization mode only"))
        return STATUS_ERROR;
    status = model_start(instance);
    if (status >= STATUS_ERROR) {
        if (instance->s.phase != PHASE_FAILED) instance_fail(instance, "ExitInitializationMode failed");
        return status;
    }
    instance->s.phase = PHASE_STEPPING;
    return status;
}

/* The step's outputs are numbers: a unit whose state overflowed says so and stops (the Python FMUs' words). */
static Status check_outputs(Instance *instance, double t) {
    int v, k;
    for (v = 0; v < NUMBER_OF_VARIABLES; v++) {
        const VariableInfo *info = &VARIABLES[v];
        if (info->causality != CAUSALITY_OUTPUT || info->type != TYPE_REAL) continue;
        for (k = 0; k < info->count; k++)
            if (!isfinite(instance->s.real[info->offset + k]))
                return instance_fail(instance, MESSAGE_NOT_FINITE_OUTPUT, info->name, t, MODEL_IDENTIFIER_TEXT);
    }
    return STATUS_OK;
}

Status instance_do_step(Instance *instance, double t, double h) {
    Status status;
    double now = instance->s.time;
    if (instance_require(instance, "DoStep", IN(PHASE_STEPPING), "after initialization only")) return STATUS_ERROR;
    /* every time is checked before any arithmetic on it */
    if (!(h > 0.0) || !isfinite(h))
        return instance_fail(instance, "DoStep refused: the communication step size must be > 0 and finite, got "
                             "%.17g", h);
    if (!isfinite(t) || !(fabs(t - now) <= TIME_TOLERANCE * fmax(1.0, fmax(fabs(t), fabs(now)))))
        return instance_fail(instance, "DoStep refused: the step starts at t = %.17g, but the FMU is at t = %.17g "
                             "(steps must follow each other)", t, now);
    if (!isfinite(t + h))
        return instance_fail(instance, "DoStep refused: the step from t = %.17g by h = %.17g ends beyond the largest "
                             "double", t, h);
    if (t + h == t)
        return instance_fail(instance, "DoStep refused: the step size h = %.17g is below the resolution of a double at "
                             "t = %.17g (t + h == t)", h, t);
    status = model_step(instance, t, h);
    if (status >= STATUS_ERROR) return status;
    if (check_outputs(instance, t + h) != STATUS_OK) return STATUS_ERROR;
    instance->s.time = t + h;
    return status;
}

Status instance_terminate(Instance *instance) {
    /* FMI 2.0: from stepComplete (or stepFailed, which these FMUs never are in); FMI 3.0: from Initialized */
    if (instance_require(instance, "Terminate", IN(PHASE_STEPPING), "after initialization only")) return STATUS_ERROR;
    instance->s.phase = PHASE_TERMINATED;
    return STATUS_OK;
}

Status instance_reset(Instance *instance) {
    char name[sizeof instance->name];
    memcpy(name, instance->name, sizeof name);
    instance_init(instance, instance->fmi, name, instance->logging_on, instance->log, instance->environment,
                  instance->host_callbacks, instance->host_logger);
    return STATUS_OK;
}

static const char *type_name(VariableType type) {
    return type == TYPE_REAL ? "Real" : type == TYPE_INTEGER ? "Integer" : "Boolean";
}

Status instance_access(Instance *instance, const char *call, Access access) {
    /* FMI 2.0 allows getting from initialization mode on (its state table); FMI 3.0 also in Instantiated (the start
       values, its table of that state). Both allow it after an error or termination, for the values of then. */
    if (access == ACCESS_GET)
        return instance_require(instance, call, ANY_PHASE & ~(instance->fmi == 2 ? IN(PHASE_INSTANTIATED) : 0u),
                                "from EnterInitializationMode on");
    return instance_require(instance, call, IN(PHASE_INSTANTIATED) | IN(PHASE_INITIALIZATION) | IN(PHASE_STEPPING),
                            "before termination");
}

Status instance_check_variable(Instance *instance, const char *call, int variable, VariableType type) {
    if (VARIABLES[variable].type != type)
        return instance_fail(instance, "%s refused: %s is a %s variable", call, VARIABLES[variable].name,
                             type_name(VARIABLES[variable].type));
    return STATUS_OK;
}

Status instance_get(Instance *instance, int variable, int element, double *value) {
    const VariableInfo *info = &VARIABLES[variable];
    Status status = STATUS_OK;
    if (info->causality == CAUSALITY_OUTPUT && instance->s.phase == PHASE_STEPPING) {
        status = model_before_get(instance);
        if (status >= STATUS_ERROR) return status;
    }
    switch (info->type) {
    case TYPE_REAL: *value = instance->s.real[info->offset + element]; break;
    case TYPE_INTEGER: *value = instance->s.integer[info->offset + element]; break;
    default: *value = instance->s.boolean[info->offset + element]; break;
    }
    return status;
}

const char *instance_element_name(int variable, int element, char *buffer, size_t size) {
    const VariableInfo *info = &VARIABLES[variable];
    int index[3], axis, remaining = element;
    size_t used;
    if (info->rank == 0) return info->name;
    for (axis = info->rank - 1; axis >= 0; axis--) { /* row-major */
        index[axis] = remaining % info->dims[axis];
        remaining /= info->dims[axis];
    }
    used = (size_t)snprintf(buffer, size, "%s[%d", info->name, index[0] + 1);
    for (axis = 1; axis < info->rank && used < size; axis++)
        used += (size_t)snprintf(buffer + used, size - used, ",%d", index[axis] + 1);
    if (used < size) snprintf(buffer + used, size - used, "]");
    return buffer;
}

Status instance_check_set(Instance *instance, int variable, int element, double value) {
    const VariableInfo *info = &VARIABLES[variable];
    char name[128];
    Status status;
    if (info->causality == CAUSALITY_OUTPUT)
        return instance_fail(instance, MESSAGE_OUTPUT_SET, instance_element_name(variable, element, name, sizeof name),
                             MODEL_IDENTIFIER_TEXT);
    if (info->variability == VARIABILITY_FIXED && instance->s.phase == PHASE_STEPPING)
        return instance_fail(instance, MESSAGE_FIXED_SET, instance_element_name(variable, element, name, sizeof name));
    if (info->type == TYPE_REAL && !(isfinite(value) && fabs(value) <= LARGEST_VALUE)) {
        instance_log(instance, STATUS_DISCARD, MESSAGE_NOT_A_VALUE,
                     instance_element_name(variable, element, name, sizeof name), value, LARGEST_VALUE,
                     instance->s.real[info->offset + element]);
        return STATUS_DISCARD;
    }
    if (info->options && (value < 1 || value > info->options))
        return instance_fail(instance, MESSAGE_NOT_A_CODE, instance_element_name(variable, element, name, sizeof name),
                             (int)value, info->legend);
    if ((status = variables_check(instance, variable, value)) != STATUS_OK) return status;
    return model_check(instance, variable, element, value);
}

void instance_apply_set(Instance *instance, int variable, int element, double value) {
    const VariableInfo *info = &VARIABLES[variable];
    switch (info->type) {
    case TYPE_REAL: instance->s.real[info->offset + element] = value; break;
    case TYPE_INTEGER: instance->s.integer[info->offset + element] = (int)value; break;
    default: instance->s.boolean[info->offset + element] = value != 0; break;
    }
    model_after_set(instance, variable, element);
}

/* A serialized state: magic, the snapshot's size, the build's token, then the snapshot, then the checksum. */
typedef struct {
    unsigned int magic, size;
    char token[64];
} StateHeader;

#define CHECKSUM_AT (sizeof(StateHeader) + sizeof(Snapshot))

size_t instance_state_size(void) { return CHECKSUM_AT + sizeof(uint64_t); }

/* FNV-1a, 64 bits: any change of one byte changes it */
static uint64_t checksum(const unsigned char *bytes, size_t count) {
    uint64_t hash = UINT64_C(14695981039346656037);
    size_t i;
    for (i = 0; i < count; i++) {
        hash ^= bytes[i];
        hash *= UINT64_C(1099511628211);
    }
    return hash;
}

static void save(const Instance *instance, unsigned char *bytes) {
    StateHeader header;
    uint64_t sum;
    memset(&header, 0, sizeof header);
    header.magic = STATE_MAGIC;
    header.size = (unsigned int)sizeof(Snapshot);
    snprintf(header.token, sizeof header.token, "%s", INSTANTIATION_TOKEN);
    memcpy(bytes, &header, sizeof header);
    memcpy(bytes + sizeof header, &instance->s, sizeof(Snapshot));
    sum = checksum(bytes, CHECKSUM_AT);
    memcpy(bytes + CHECKSUM_AT, &sum, sizeof sum);
}

/* Every field of the snapshot in the instance is one this FMU could have been in: 0, or nonzero with why not. */
static int invalid_field(const Instance *instance, char *why, size_t size) {
    const Snapshot *s = &instance->s;
    int v, k;
    if (s->phase < 0 || s->phase >= PHASE_COUNT)
        return snprintf(why, size, "its phase is %d, not a phase (0 ... %d)", s->phase, PHASE_COUNT - 1), 1;
    if (!isfinite(s->time)) return snprintf(why, size, "its time %g is not finite", s->time), 1;
    if (!memchr(s->failure, '\0', sizeof s->failure)) return snprintf(why, size, "its failure text has no end"), 1;
    for (v = 0; v < NUMBER_OF_VARIABLES; v++) {
        const VariableInfo *info = &VARIABLES[v];
        for (k = 0; k < info->count; k++) {
            int at = info->offset + k;
            if (info->type == TYPE_REAL) {
                double value = s->real[at];
                int output = info->causality == CAUSALITY_OUTPUT;
                /* an output may have overflowed in the step that failed; nothing else is ever not finite */
                if (!(output ? isfinite(value) || s->phase == PHASE_FAILED : isfinite(value) && fabs(value) <=
                      LARGEST_VALUE))
                    return snprintf(why, size, "%s (element %d) = %g is not a value it can have", info->name, k + 1,
                                    value), 1;
            } else if (info->type == TYPE_INTEGER) {
                if (info->options && (s->integer[at] < 1 || s->integer[at] > info->options))
                    return snprintf(why, size, "%s = %d is not one of its codes 1 ... %d", info->name, s->integer[at],
                                    info->options), 1;
            } else if (s->boolean[at] != 0 && s->boolean[at] != 1) {
                return snprintf(why, size, "%s = %d is not a Boolean (0 or 1)", info->name, s->boolean[at]), 1;
            }
        }
    }
    return model_validate(instance, why, size);
}

/* Check a state (in a candidate instance on the heap: a snapshot can be large, and FMUs run on small stacks) and,
   if `take`, copy it into the instance; on any failure the instance keeps its snapshot and fails. */
static Status restore(Instance *instance, const char *call, const unsigned char *bytes, size_t size, int take) {
    StateHeader header;
    uint64_t sum;
    char why[512];
    Instance *candidate;
    int invalid;
    if (size != instance_state_size())
        return instance_fail(instance, "%s refused: the FMU state has %lu bytes; this FMU's states have %lu", call,
                             (unsigned long)size, (unsigned long)instance_state_size());
    memcpy(&header, bytes, sizeof header);
    if (header.magic != STATE_MAGIC || header.size != sizeof(Snapshot) ||
        strncmp(header.token, INSTANTIATION_TOKEN, sizeof header.token - 1) != 0)
        return instance_fail(instance, "%s refused: the FMU state was saved by another FMU (or another build of it)",
                             call);
    memcpy(&sum, bytes + CHECKSUM_AT, sizeof sum);
    if (sum != checksum(bytes, CHECKSUM_AT))
        return instance_fail(instance, "%s refused: the FMU state is corrupted (its checksum does not match its "
                             "bytes)", call);
    if (!(candidate = (Instance *)malloc(sizeof *candidate)))
        return instance_fail(instance, "%s failed: out of memory", call);
    memcpy(candidate, instance, sizeof *candidate);
    memcpy(&candidate->s, bytes + sizeof header, sizeof(Snapshot));
    invalid = invalid_field(candidate, why, sizeof why);
    if (!invalid && take) memcpy(&instance->s, &candidate->s, sizeof(Snapshot));
    free(candidate);
    if (invalid) return instance_fail(instance, "%s refused: the FMU state is corrupted: %s", call, why);
    return STATUS_OK;
}

Status instance_state_size_of(Instance *instance, const void *state, size_t *size) {
    if (!state || !size)
        return instance_fail(instance, "SerializedFMUStateSize refused: %s", state ? "no place for the size"
                                                                                   : "no state given");
    *size = instance_state_size();
    return STATUS_OK;
}

Status instance_state_get(Instance *instance, void **state) {
    if (!state) return instance_fail(instance, "GetFMUState refused: no place for the state");
    if (!*state) *state = malloc(instance_state_size());
    if (!*state) return instance_fail(instance, "GetFMUState failed: out of memory");
    save(instance, (unsigned char *)*state);
    return STATUS_OK;
}

Status instance_state_set(Instance *instance, const void *state) {
    if (!state) return instance_fail(instance, "SetFMUState refused: no state given");
    return restore(instance, "SetFMUState", (const unsigned char *)state, instance_state_size(), 1);
}

void instance_state_free(void **state) {
    if (state) {
        free(*state);
        *state = NULL;
    }
}

Status instance_state_serialize(Instance *instance, const void *state, unsigned char *bytes, size_t size) {
    if (!state || !bytes || size < instance_state_size())
        return instance_fail(instance, "SerializeFMUState refused: %s", !state ? "no state given" : !bytes ? "no "
                             "buffer given" : "the buffer is shorter than SerializedFMUStateSize");
    memcpy(bytes, state, instance_state_size());
    return STATUS_OK;
}

Status instance_state_deserialize(Instance *instance, const unsigned char *bytes, size_t size, void **state) {
    if (!bytes || !state)
        return instance_fail(instance, "DeserializeFMUState refused: %s", bytes ? "no place for the state"
                                                                                : "no bytes given");
    if (restore(instance, "DeserializeFMUState", bytes, size, 0) != STATUS_OK) return STATUS_ERROR;
    if (!*state) *state = malloc(instance_state_size());
    if (!*state) return instance_fail(instance, "DeserializeFMUState failed: out of memory");
    memcpy(*state, bytes, instance_state_size());
    return STATUS_OK;
}
