/* A small co-simulation host for FMI 2.0 and FMI 3.0 FMUs: it runs a loop of units that a plan file describes
 * and prints every value the loop moves, as the bits of each double. The platform tests compile this one file
 * for Linux, Windows (run under wine) and ARM64 Linux (run under qemu), so each platform's binaries run the same
 * loop, and what they compute is compared with linux64 bit for bit.
 *
 *     fmi_host PLAN
 *
 * PLAN is whitespace-separated words (paths without spaces; doubles as the 16 hex digits of their bits):
 *     fmi 2|3
 *     unit LIBRARY TOKEN RESOURCES      one line per FMU, numbered from 0; TOKEN: the GUID / instantiation token
 *     slots N                           the values the loop moves
 *     time START STOP
 *     grid M P0 ... P(M-1)              the communication points
 *     integer UNIT VR VALUE             an Integer / Int32 set in initialization mode (the seed)
 *     loop OP ... end                   done at every point but the last
 *     final OP ... end                  done once, at the last point
 * where OP is one of
 *     get UNIT SLOT NVR NVALUES VR...   Real / Float64 values into SLOT, SLOT + 1, ...
 *     set UNIT SLOT NVR NVALUES VR...   the same, from the slots into the unit
 *     geti UNIT SLOT VR                 one Integer / Int32 into SLOT, as a double
 *     print                             one line: every slot, as 16 hex digits
 *     step                              every unit, from this point to the next
 * A status worse than Warning ends the run with the call and the unit on stderr, exit status 1; the FMUs'
 * messages go to stderr. */
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#ifdef _WIN32
#include <windows.h>
#else
#include <dlfcn.h>
#endif

#include "fmi2FunctionTypes.h"
#include "fmi3FunctionTypes.h"

#define MAX_UNITS 8
#define WORD 4096

typedef void (*Function)(void);

typedef struct {
    void *library;
    void *instance;
    char token[WORD], resources[WORD];
    fmi2GetRealTYPE *get2;
    fmi2SetRealTYPE *set2;
    fmi2GetIntegerTYPE *geti2;
    fmi2SetIntegerTYPE *seti2;
    fmi2DoStepTYPE *step2;
    fmi3GetFloat64TYPE *get3;
    fmi3SetFloat64TYPE *set3;
    fmi3GetInt32TYPE *geti3;
    fmi3SetInt32TYPE *seti3;
    fmi3DoStepTYPE *step3;
} Unit;

typedef struct {
    char kind; /* g(et), s(et), i (geti), p(rint), t (step) */
    int unit, slot, nvr, nvalues;
    unsigned int *vr;
} Op;

typedef struct {
    Op *ops;
    int count;
} Ops;

static int fmi;
static Unit units[MAX_UNITS];
static int nunits;

static void fail(const char *format, ...) {
    va_list arguments;
    va_start(arguments, format);
    fputs("fmi_host: ", stderr);
    vfprintf(stderr, format, arguments);
    fputc('\n', stderr);
    va_end(arguments);
    exit(1);
}

static void check(int status, const char *call, int unit) {
    if (status > 1) fail("%s of unit %d returned status %d", call, unit, status); /* above Warning */
}

static void logger2(fmi2ComponentEnvironment environment, fmi2String name, fmi2Status status, fmi2String category,
                    fmi2String message, ...) {
    (void)environment;
    fprintf(stderr, "log %s %d %s: %s\n", name ? name : "?", (int)status, category ? category : "", message);
}

static void logger3(fmi3InstanceEnvironment environment, fmi3Status status, fmi3String category, fmi3String message) {
    fprintf(stderr, "log unit %d %d %s: %s\n", (int)(intptr_t)environment, (int)status, category ? category : "",
            message);
}

static void *open_library(const char *path) {
#ifdef _WIN32
    char native[WORD];
    size_t i;
    for (i = 0; path[i] && i + 1 < sizeof native; i++) native[i] = path[i] == '/' ? '\\' : path[i];
    native[i] = '\0';
    return (void *)LoadLibraryA(native);
#else
    return dlopen(path, RTLD_NOW | RTLD_LOCAL);
#endif
}

/* the address of an exported function, through an object pointer as dlsym gives it (C has no cast for that) */
static Function symbol(void *library, const char *name) {
    Function function;
#ifdef _WIN32
    FARPROC address = GetProcAddress((HMODULE)library, name);
#else
    void *address = dlsym(library, name);
#endif
    if (!address) fail("the library exports no %s", name);
    memcpy(&function, &address, sizeof function);
    return function;
}

static void close_library(void *library) {
#ifdef _WIN32
    FreeLibrary((HMODULE)library);
#else
    dlclose(library);
#endif
}

static char *word(FILE *plan, char *buffer) {
    if (fscanf(plan, "%4095s", buffer) != 1) fail("the plan ends early");
    return buffer;
}

static int integer(FILE *plan) {
    char buffer[WORD];
    return atoi(word(plan, buffer));
}

static double bits(FILE *plan) {
    char buffer[WORD];
    uint64_t value = (uint64_t)strtoull(word(plan, buffer), NULL, 16);
    double result;
    memcpy(&result, &value, sizeof result);
    return result;
}

static void read_ops(FILE *plan, Ops *ops, int slots) {
    char buffer[WORD];
    int capacity = 16, k;
    ops->ops = (Op *)malloc(capacity * sizeof(Op));
    ops->count = 0;
    while (strcmp(word(plan, buffer), "end") != 0) {
        Op op = {0, 0, 0, 0, 0, NULL};
        op.kind = strcmp(buffer, "geti") == 0 ? 'i' : strcmp(buffer, "step") == 0 ? 't' : buffer[0];
        if (!strchr("gsipt", op.kind)) fail("unknown operation %s", buffer);
        if (op.kind == 'g' || op.kind == 's' || op.kind == 'i') {
            op.unit = integer(plan);
            op.slot = integer(plan);
            op.nvr = op.kind == 'i' ? 1 : integer(plan);
            op.nvalues = op.kind == 'i' ? 1 : integer(plan);
            if (op.unit < 0 || op.unit >= nunits || op.slot < 0 || op.nvr < 1 || op.slot + op.nvalues > slots)
                fail("operation %s outside the units or the slots", buffer);
            op.vr = (unsigned int *)malloc(op.nvr * sizeof(unsigned int));
            for (k = 0; k < op.nvr; k++) op.vr[k] = (unsigned int)strtoul(word(plan, buffer), NULL, 10);
        }
        if (ops->count == capacity) ops->ops = (Op *)realloc(ops->ops, (capacity *= 2) * sizeof(Op));
        ops->ops[ops->count++] = op;
    }
}

static void load(int index, const char *path) {
    Unit *unit = &units[index];
    unit->library = open_library(path);
    if (!unit->library) fail("cannot load %s", path);
    if (fmi == 2) {
        unit->get2 = (fmi2GetRealTYPE *)symbol(unit->library, "fmi2GetReal");
        unit->set2 = (fmi2SetRealTYPE *)symbol(unit->library, "fmi2SetReal");
        unit->geti2 = (fmi2GetIntegerTYPE *)symbol(unit->library, "fmi2GetInteger");
        unit->seti2 = (fmi2SetIntegerTYPE *)symbol(unit->library, "fmi2SetInteger");
        unit->step2 = (fmi2DoStepTYPE *)symbol(unit->library, "fmi2DoStep");
    } else {
        unit->get3 = (fmi3GetFloat64TYPE *)symbol(unit->library, "fmi3GetFloat64");
        unit->set3 = (fmi3SetFloat64TYPE *)symbol(unit->library, "fmi3SetFloat64");
        unit->geti3 = (fmi3GetInt32TYPE *)symbol(unit->library, "fmi3GetInt32");
        unit->seti3 = (fmi3SetInt32TYPE *)symbol(unit->library, "fmi3SetInt32");
        unit->step3 = (fmi3DoStepTYPE *)symbol(unit->library, "fmi3DoStep");
    }
}

static fmi2CallbackFunctions callbacks = {logger2, calloc, free, NULL, NULL};

static void instantiate(int index, double start, double stop) {
    Unit *unit = &units[index];
    char name[32];
    sprintf(name, "unit%d", index);
    if (fmi == 2) {
        unit->instance = ((fmi2InstantiateTYPE *)symbol(unit->library, "fmi2Instantiate"))(
            name, fmi2CoSimulation, unit->token, unit->resources, &callbacks, fmi2False, fmi2False);
        if (!unit->instance) fail("fmi2Instantiate of unit %d failed", index);
        check(((fmi2SetupExperimentTYPE *)symbol(unit->library, "fmi2SetupExperiment"))(
                  unit->instance, fmi2False, 0.0, start, fmi2True, stop), "fmi2SetupExperiment", index);
        check(((fmi2EnterInitializationModeTYPE *)symbol(unit->library, "fmi2EnterInitializationMode"))(unit->instance),
              "fmi2EnterInitializationMode", index);
    } else {
        unit->instance = ((fmi3InstantiateCoSimulationTYPE *)symbol(unit->library, "fmi3InstantiateCoSimulation"))(
            name, unit->token, unit->resources, fmi3False, fmi3False, fmi3False, fmi3False, NULL, 0,
            (fmi3InstanceEnvironment)(intptr_t)index, logger3, NULL);
        if (!unit->instance) fail("fmi3InstantiateCoSimulation of unit %d failed", index);
        check(((fmi3EnterInitializationModeTYPE *)symbol(unit->library, "fmi3EnterInitializationMode"))(
                  unit->instance, fmi3False, 0.0, start, fmi3True, stop), "fmi3EnterInitializationMode", index);
    }
}

static void set_integer(int index, unsigned int vr, int value) {
    Unit *unit = &units[index];
    if (fmi == 2) {
        fmi2Integer v = value;
        check(unit->seti2(unit->instance, &vr, 1, &v), "fmi2SetInteger", index);
    } else {
        fmi3Int32 v = value;
        check(unit->seti3(unit->instance, &vr, 1, &v, 1), "fmi3SetInt32", index);
    }
}

static void exit_initialization(int index) {
    Unit *unit = &units[index];
    if (fmi == 2)
        check(((fmi2ExitInitializationModeTYPE *)symbol(unit->library, "fmi2ExitInitializationMode"))(unit->instance),
              "fmi2ExitInitializationMode", index);
    else
        check(((fmi3ExitInitializationModeTYPE *)symbol(unit->library, "fmi3ExitInitializationMode"))(unit->instance),
              "fmi3ExitInitializationMode", index);
}

static void step(int index, double t, double h) {
    Unit *unit = &units[index];
    if (fmi == 2) {
        check(unit->step2(unit->instance, t, h, fmi2True), "fmi2DoStep", index);
    } else {
        fmi3Boolean event, terminate, early;
        fmi3Float64 last;
        check(unit->step3(unit->instance, t, h, fmi3True, &event, &terminate, &early, &last), "fmi3DoStep", index);
        if (terminate) fail("unit %d asked to terminate at t = %.17g", index, last);
    }
}

static void run(const Ops *ops, double *slots, int nslots, double t, double h) {
    int k, i;
    for (k = 0; k < ops->count; k++) {
        const Op *op = &ops->ops[k];
        Unit *unit = &units[op->unit];
        double *values = slots + op->slot;
        switch (op->kind) {
        case 'g':
            check(fmi == 2 ? (int)unit->get2(unit->instance, op->vr, (size_t)op->nvr, values)
                           : (int)unit->get3(unit->instance, op->vr, (size_t)op->nvr, values, (size_t)op->nvalues),
                  "get", op->unit);
            break;
        case 's':
            check(fmi == 2 ? (int)unit->set2(unit->instance, op->vr, (size_t)op->nvr, values)
                           : (int)unit->set3(unit->instance, op->vr, (size_t)op->nvr, values, (size_t)op->nvalues),
                  "set", op->unit);
            break;
        case 'i':
            if (fmi == 2) {
                fmi2Integer value;
                check(unit->geti2(unit->instance, op->vr, 1, &value), "fmi2GetInteger", op->unit);
                *values = (double)value;
            } else {
                fmi3Int32 value;
                check(unit->geti3(unit->instance, op->vr, 1, &value, 1), "fmi3GetInt32", op->unit);
                *values = (double)value;
            }
            break;
        case 'p':
            for (i = 0; i < nslots; i++) {
                uint64_t word;
                memcpy(&word, &slots[i], sizeof word);
                /* two halves: no length modifier whose support differs between C libraries */
                printf("%s%08lx%08lx", i ? " " : "", (unsigned long)(word >> 32), (unsigned long)(word & 0xFFFFFFFFu));
            }
            printf("\n");
            break;
        case 't':
            for (i = 0; i < nunits; i++) step(i, t, h);
            break;
        }
    }
}

int main(int argc, char **argv) {
    char buffer[WORD];
    FILE *plan;
    double *slots = NULL, *grid = NULL, start = 0.0, stop = 0.0;
    int nslots = 0, points = 0, k;
    Ops loop = {NULL, 0}, final = {NULL, 0};
    if (argc != 2) fail("usage: fmi_host PLAN");
    plan = fopen(argv[1], "r");
    if (!plan) fail("cannot open %s", argv[1]);
    while (fscanf(plan, "%4095s", buffer) == 1) {
        if (strcmp(buffer, "fmi") == 0) {
            fmi = integer(plan);
            if (fmi != 2 && fmi != 3) fail("FMI %d is not 2 or 3", fmi);
        } else if (strcmp(buffer, "unit") == 0) {
            if (nunits == MAX_UNITS) fail("more than %d units", MAX_UNITS);
            load(nunits, word(plan, buffer));
            word(plan, units[nunits].token);
            word(plan, units[nunits].resources);
            nunits++;
        } else if (strcmp(buffer, "slots") == 0) {
            nslots = integer(plan);
            slots = (double *)calloc((size_t)nslots + 1, sizeof(double));
        } else if (strcmp(buffer, "time") == 0) {
            start = bits(plan);
            stop = bits(plan);
            for (k = 0; k < nunits; k++) instantiate(k, start, stop);
        } else if (strcmp(buffer, "grid") == 0) {
            points = integer(plan);
            grid = (double *)malloc(((size_t)points + 1) * sizeof(double));
            for (k = 0; k < points; k++) grid[k] = bits(plan);
        } else if (strcmp(buffer, "integer") == 0) {
            int unit = integer(plan), vr = integer(plan);
            set_integer(unit, (unsigned int)vr, integer(plan));
        } else if (strcmp(buffer, "loop") == 0) {
            read_ops(plan, &loop, nslots);
        } else if (strcmp(buffer, "final") == 0) {
            read_ops(plan, &final, nslots);
        } else {
            fail("unknown word %s in the plan", buffer);
        }
    }
    fclose(plan);
    if (!fmi || !nunits || !slots || points < 2 || !loop.count) fail("the plan lacks fmi, units, slots, grid or loop");
    for (k = 0; k < nunits; k++) exit_initialization(k);
    for (k = 0; k + 1 < points; k++) run(&loop, slots, nslots, grid[k], grid[k + 1] - grid[k]);
    run(&final, slots, nslots, grid[points - 1], 0.0);
    for (k = 0; k < nunits; k++) {
        Unit *unit = &units[k];
        if (fmi == 2) {
            check(((fmi2TerminateTYPE *)symbol(unit->library, "fmi2Terminate"))(unit->instance), "fmi2Terminate", k);
            ((fmi2FreeInstanceTYPE *)symbol(unit->library, "fmi2FreeInstance"))(unit->instance);
        } else {
            check(((fmi3TerminateTYPE *)symbol(unit->library, "fmi3Terminate"))(unit->instance), "fmi3Terminate", k);
            ((fmi3FreeInstanceTYPE *)symbol(unit->library, "fmi3FreeInstance"))(unit->instance);
        }
        close_library(unit->library);
    }
    return 0;
}
