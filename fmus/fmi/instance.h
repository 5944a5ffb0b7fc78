/* One instance of a native fmu-hinf FMU: the variables of its interface table, the model's own state, the
 * lifecycle, and the checks FMI asks for. fmi2.c and fmi3.c map the two APIs onto these functions; the
 * model (model.c, one per FMU) implements the model_* callbacks and nothing else.
 *
 * Any call that returns an error leaves the instance failed (FMI 2.0's error state, FMI 3.0's Terminated after
 * fmi3Error): from then on it gives its values (for debugging) and its FMU state, can be restored to an FMU state
 * saved before, reset or freed, and refuses everything else, saying why it failed. */
#ifndef FMU_HINF_INSTANCE_H
#define FMU_HINF_INSTANCE_H

#include <stddef.h>

#include "config.h"  /* generated from the FMU's interface table: dimensions, variables, offsets */
#include "options.h" /* generated from the option tables: SCHEME_MILSTEIN, METHOD_RICCATI, ... */
#include "settings.h" /* generated from fmu_hinf.core.settings: TIME_TOLERANCE, LARGEST_VALUE, ... */
#include "messages.h" /* generated from fmu_hinf.core.messages: what both variants say, MESSAGE_LATE_SAMPLE, ... */
#include "model.h"  /* the model's own state (ModelState), a flat struct */

typedef enum { STATUS_OK, STATUS_WARNING, STATUS_DISCARD, STATUS_ERROR, STATUS_FATAL } Status;
typedef enum { TYPE_REAL, TYPE_INTEGER, TYPE_BOOLEAN } VariableType;
typedef enum { CAUSALITY_PARAMETER, CAUSALITY_INPUT, CAUSALITY_OUTPUT } Causality;
typedef enum { VARIABILITY_FIXED, VARIABILITY_TUNABLE, VARIABILITY_DISCRETE, VARIABILITY_CONTINUOUS } Variability;
typedef enum { PHASE_INSTANTIATED, PHASE_INITIALIZATION, PHASE_STEPPING, PHASE_TERMINATED, PHASE_FAILED,
               PHASE_COUNT } Phase;

typedef struct {
    const char *name;
    VariableType type;
    Causality causality;
    Variability variability;
    int offset;  /* first element in the storage of its type */
    int count;   /* number of elements (1 for a scalar) */
    int options; /* for an Integer option: its number of codes (1 ... options); 0 otherwise */
    const char *legend; /* for an Integer option: what its codes mean ("1 = milstein (...), 2 = em (...)") */
    int rank, dims[3];  /* its shape (rank 0: a scalar), for the element names messages give ("A[1,2]") */
} VariableInfo;

extern const VariableInfo VARIABLES[NUMBER_OF_VARIABLES];
extern const int FIRST_VR[NUMBER_OF_VARIABLES]; /* FMI 2.0: the value reference of each variable's first element */
extern const double REAL_START[NUMBER_OF_REALS];
extern const int INTEGER_START[NUMBER_OF_INTEGERS];
extern const int BOOLEAN_START[NUMBER_OF_BOOLEANS];

/* Everything an FMU state holds: restoring it is a copy (of a copy whose every field was checked). */
typedef struct {
    double time;
    int phase; /* a Phase, kept as an int: a restored state's value is checked before it is used */
    double real[NUMBER_OF_REALS];
    int integer[NUMBER_OF_INTEGERS];
    int boolean[NUMBER_OF_BOOLEANS];
    ModelState model;
    char failure[1024]; /* why the instance failed (PHASE_FAILED): a failed state says why wherever it is restored */
} Snapshot;

typedef struct Instance Instance;
typedef void (*LogFunction)(Instance *instance, Status status, const char *category, const char *message);

struct Instance {
    Snapshot s;
    char name[256];
    int fmi;                         /* 2 or 3: where the two state tables differ */
    int logging_on;
    LogFunction log;                 /* the FMI version's logger */
    void *environment;               /* the host's environment pointer */
    const void *host_callbacks;      /* FMI 2.0: the host's callback functions */
    void (*host_logger)(void);       /* FMI 3.0: the host's logMessage callback */
};

/* the model's variables, by the generated offsets of config.h */
#define REAL(name) (instance->s.real + R_##name)
#define INTEGER(name) (instance->s.integer[I_##name])
#define BOOLEAN(name) (instance->s.boolean[B_##name])
#define MODEL (&instance->s.model)

void instance_init(Instance *instance, int fmi, const char *name, int logging_on, LogFunction log, void *environment,
                   const void *host_callbacks, void (*host_logger)(void));
/* Log a message (printf-style). Errors, warnings and discards always reach the host; OK only with logging on. */
void instance_log(Instance *instance, Status status, const char *format, ...);
/* Log an error and return STATUS_ERROR; the instance is failed until it is reset or restored (the first reason
   is kept: a later refusal does not hide why it failed). */
Status instance_fail(Instance *instance, const char *format, ...);
/* Whether count values are all finite (for the checks of a restored state). */
int instance_finite(int count, const double *values);
/* The phases (a mask of IN(PHASE_...)) a call is allowed in: refuses it, failing the instance, otherwise. */
Status instance_require(Instance *instance, const char *call, unsigned phases, const char *when);
#define IN(phase) (1u << (phase))
#define ANY_PHASE ((1u << PHASE_COUNT) - 1u)

Status instance_setup(Instance *instance, const char *call, double start_time);
Status instance_enter_initialization(Instance *instance);
Status instance_exit_initialization(Instance *instance);
Status instance_do_step(Instance *instance, double t, double h);
Status instance_terminate(Instance *instance);
Status instance_reset(Instance *instance);

/* Getting and setting: a call is first allowed (instance_access), then each variable's type is checked. A set is
   all or none: every element is checked (instance_check_set: OK, STATUS_DISCARD for a value refused but kept, or a
   failure), and only when all of them pass are they applied (instance_apply_set). */
typedef enum { ACCESS_GET, ACCESS_SET } Access;
Status instance_access(Instance *instance, const char *call, Access access);
Status instance_check_variable(Instance *instance, const char *call, int variable, VariableType type);
Status instance_get(Instance *instance, int variable, int element, double *value);
/* The FMI 2.0 name of an element, 1-based ("x[2]", "A[1,2]"; a scalar's own name), as the messages give it. */
const char *instance_element_name(int variable, int element, char *buffer, size_t size);
Status instance_check_set(Instance *instance, int variable, int element, double value);
void instance_apply_set(Instance *instance, int variable, int element, double value);

/* FMU states: a header (magic, size and this build's token: 72 bytes), a copy of the snapshot (so restoring is
   exact) and a trailer, the FNV-1a checksum (64 bits) of all the bytes before it; the same bytes are the serialized
   form. A state of another FMU or another build, a corrupted one, or one with a field this FMU could not have been
   in, is refused by name. */
size_t instance_state_size(void);
Status instance_state_size_of(Instance *instance, const void *state, size_t *size);
Status instance_state_get(Instance *instance, void **state); /* allocates *state when it is NULL */
Status instance_state_set(Instance *instance, const void *state);
void instance_state_free(void **state);
Status instance_state_serialize(Instance *instance, const void *state, unsigned char *bytes, size_t size);
Status instance_state_deserialize(Instance *instance, const unsigned char *bytes, size_t size, void **state);

/* generated from the interface table's bounds (variables.c): refuses, with the table's message, a value outside a
   parameter's bound */
Status variables_check(Instance *instance, int variable, double value);

/* implemented by each model */
Status model_start(Instance *instance);                       /* leaving initialization: outputs at the start */
Status model_step(Instance *instance, double t, double h);     /* from t to t + h */
Status model_check(Instance *instance, int variable, int element, double value); /* refuse a parameter value */
void model_after_set(Instance *instance, int variable, int element);
Status model_before_get(Instance *instance);                  /* e.g. evaluate a direct feedthrough */
/* An FMU state's model part (and the parameters it relies on) is one the model could have been in: 0, or nonzero
   with what is wrong in `why`. The candidate is in the instance while it is checked. */
int model_validate(const Instance *instance, char *why, size_t size);

#endif
