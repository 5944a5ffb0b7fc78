/* A C host that runs seeded random FMI call sequences against one native FMU binary and checks every status
 * against an oracle of the standard's state table (FMI 2.0 section 4.2.4 and the Reference-FMUs' masks; FMI 3.0
 * sections 2.2.3 and 2.3), and a field sweep over corrupted FMU states. No Python in the process: the test
 * (tests/test_native_fmi.py) compiles this file and the FMU's sources with the sanitizers and runs it.
 *
 *   fuzz_host SPEC LIBRARY SEED SEQUENCES      random sequences
 *   fuzz_host SPEC LIBRARY sweep               every 4- and 8-byte field of a saved state, overwritten
 *
 * SPEC is written by the test from the FMU's interface table (one line per variable, with its start values). Each
 * disagreement with the oracle prints a line starting with DISAGREE; the exit status is 1 if there was any. The
 * sanitizers report memory errors and undefined behaviour themselves (and abort).
 *
 * What the oracle knows: the state the FMU is in (from the statuses it returned: any error leaves it in the error
 * state, FMI 3.0's Terminated after fmi3Error), its time, the values of its inputs and parameters, and whether
 * the run is still on the scenario's own parameters (then every allowed step must succeed). What it checks:
 * the status class of every call (OK, error, discard, or either of OK and error where only the model can tell),
 * that a status other than OK comes with a message of that status, that a refused or discarded set changes no
 * value, that values read are the ones set, and that a step that returned OK left finite outputs. */
#define _POSIX_C_SOURCE 200809L
#include <dlfcn.h>
#include <limits.h>
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2FunctionTypes.h"
#include "fmi3FunctionTypes.h"

#define MAX_VARIABLES 128
#define MAX_SCALARS 4096
#define MAX_GRID 4096
#define MAX_SAVED 6
#define MAX_BLOBS 4
#define MAX_ITEMS 8
#define LARGEST 1e50      /* fmu_hinf.core.validation.LARGEST: a larger Real is discarded */
#define TOLERANCE 1e-9    /* fmu_hinf.core.grid.TIME_TOLERANCE */

/* -- the FMU's interface, from SPEC ------------------------------------------------------------ */

typedef struct {
    char name[64];
    unsigned vr;      /* FMI 2.0: the first element's; FMI 3.0: the variable's */
    char type;        /* R, I, B */
    char causality;   /* p, i, o */
    char variability; /* f, t, d, c */
    int count, options, first; /* first: its first scalar in the shadow */
} Var;

static Var vars[MAX_VARIABLES];
static int nvars, nscalars, fmi;
static double starts[MAX_SCALARS];
static char identifier[64], token[128];
static double grid[MAX_GRID], tN, h0;
static int ngrid;
static unsigned max_vr;

static int is_controller(void) { return strcmp(identifier, "HybridHinfController") == 0; }
static int is_source(void) { return strcmp(identifier, "ExogenousSource") == 0; }

static void read_spec(const char *path) {
    FILE *file = fopen(path, "r");
    char word[64];
    if (!file) {
        perror(path);
        exit(2);
    }
    while (fscanf(file, "%63s", word) == 1) {
        if (!strcmp(word, "fmi")) {
            if (fscanf(file, "%d", &fmi) != 1) exit(2);
        } else if (!strcmp(word, "identifier")) {
            if (fscanf(file, "%63s", identifier) != 1) exit(2);
        } else if (!strcmp(word, "token")) {
            if (fscanf(file, "%127s", token) != 1) exit(2);
        } else if (!strcmp(word, "tN")) {
            if (fscanf(file, "%lf", &tN) != 1) exit(2);
        } else if (!strcmp(word, "h")) {
            if (fscanf(file, "%lf", &h0) != 1) exit(2);
        } else if (!strcmp(word, "grid")) {
            int k;
            if (fscanf(file, "%d", &ngrid) != 1 || ngrid > MAX_GRID) exit(2);
            for (k = 0; k < ngrid; k++)
                if (fscanf(file, "%lf", &grid[k]) != 1) exit(2);
        } else if (!strcmp(word, "var")) {
            Var *v = &vars[nvars];
            int k;
            if (nvars == MAX_VARIABLES ||
                fscanf(file, "%63s %u %c %c %c %d %d", v->name, &v->vr, &v->type, &v->causality, &v->variability,
                       &v->count, &v->options) != 7 || nscalars + v->count > MAX_SCALARS)
                exit(2);
            v->first = nscalars;
            for (k = 0; k < v->count; k++)
                if (fscanf(file, "%lf", &starts[nscalars + k]) != 1) exit(2);
            nscalars += v->count;
            max_vr = fmi == 2 ? v->vr + (unsigned)v->count - 1 : v->vr;
            nvars++;
        } else {
            fprintf(stderr, "unknown spec line %s\n", word);
            exit(2);
        }
    }
    fclose(file);
}

/* -- randomness: splitmix64 ---------------------------------------------------------------------- */

static uint64_t rng;
static uint64_t next(void) {
    uint64_t z = (rng += UINT64_C(0x9E3779B97F4A7C15));
    z = (z ^ (z >> 30)) * UINT64_C(0xBF58476D1CE4E5B9);
    z = (z ^ (z >> 27)) * UINT64_C(0x94D049BB133111EB);
    return z ^ (z >> 31);
}
static int below(int n) { return (int)(next() % (uint64_t)n); }
static double uniform(double a, double b) { return a + (b - a) * (double)(next() >> 11) / 9007199254740992.0; }
static int chance(double p) { return uniform(0.0, 1.0) < p; }

/* -- the FMU's functions ------------------------------------------------------------------------- */

static void *library;
static void *symbol(const char *name) {
    void *f = dlsym(library, name);
    if (!f) {
        fprintf(stderr, "%s: no %s\n", identifier, name);
        exit(2);
    }
    return f;
}
#define F2(name) ((fmi2##name##TYPE *)symbol("fmi2" #name))
#define F3(name) ((fmi3##name##TYPE *)symbol("fmi3" #name))

/* -- what the FMU logs during one call ------------------------------------------------------------ */

static int logged; /* a bit per status logged */
static int logger_given;
static char last_message[2200];

static void note(int status, const char *message) {
    if (status >= 0 && status < 8) logged |= 1 << status;
    snprintf(last_message, sizeof last_message, "%s", message ? message : "(null)");
}
static void logger2(fmi2ComponentEnvironment environment, fmi2String name, fmi2Status status, fmi2String category,
                    fmi2String message, ...) {
    char text[4400];
    va_list args;
    (void)environment, (void)name, (void)category;
    va_start(args, message);
    vsnprintf(text, sizeof text, message, args);
    va_end(args);
    note((int)status, text);
}
static void logger3(fmi3InstanceEnvironment environment, fmi3Status status, fmi3String category,
                    fmi3String message) {
    (void)environment, (void)category;
    note((int)status, message);
}

/* -- the oracle ------------------------------------------------------------------------------------ */

typedef enum { INSTANTIATED, INIT, STEP, TERMINATED, ERROR, UNKNOWN } State;
static const char *STATE_NAMES[] = {"Instantiated", "InitializationMode", "StepMode", "Terminated", "error",
                                    "unknown"};
static const char *STATUS_NAMES[] = {"OK", "Warning", "Discard", "Error", "Fatal", "Pending"};

typedef struct {
    State state;
    double time;
    int tainted; /* a parameter off the scenario's value, or a start off its grid: only the model knows */
    int set_up;  /* FMI 2.0: SetupExperiment was called */
    double shadow[MAX_SCALARS];
} Oracle;

typedef enum { EXPECT_OK, EXPECT_ERROR, EXPECT_DISCARD, EXPECT_OK_OR_ERROR, EXPECT_DISCARD_OR_ERROR, EXPECT_ANY } Expect;
static const char *EXPECT_NAMES[] = {"OK", "Error", "Discard", "OK or Error", "Discard or Error", "any"};

static Oracle o;
static void *instance;
static int disagreements, printed, broken, sequence, call_index;
static long calls, steps, late_steps, failures; /* what the sequences reached: OK steps, those from tN on, errors */
static uint64_t seed;

static void disagree(const char *format, ...) {
    char text[1024];
    va_list args;
    va_start(args, format);
    vsnprintf(text, sizeof text, format, args);
    va_end(args);
    disagreements++;
    broken = 1;
    if (printed++ < 40)
        printf("DISAGREE %s fmi%d seed %llu sequence %d call %d (%s, t = %.17g): %s | last message: %.300s\n",
               identifier, fmi, (unsigned long long)seed, sequence, call_index, STATE_NAMES[o.state], o.time, text,
               last_message);
}

static void begin(void) {
    logged = 0;
    last_message[0] = '\0';
    call_index++;
    calls++;
}

/* check a status against the expectation; an error leaves the FMU in the error state */
static int check(const char *what, int status, Expect expect) {
    int ok = status == 0 || status == 1;
    if (status < 0 || status > 3)
        disagree("%s returned status %d", what, status);
    else if (logger_given && status > 0 && !(logged & (1 << status)))
        disagree("%s returned %s without a message of that status", what, STATUS_NAMES[status]);
    if ((expect == EXPECT_OK && !ok) || (expect == EXPECT_ERROR && status != 3) ||
        (expect == EXPECT_DISCARD && status != 2) || (expect == EXPECT_OK_OR_ERROR && !ok && status != 3) ||
        (expect == EXPECT_DISCARD_OR_ERROR && status != 2 && status != 3))
        disagree("%s returned %s, expected %s", what, status >= 0 && status < 6 ? STATUS_NAMES[status] : "?",
                 EXPECT_NAMES[expect]);
    if (status == 3 && o.state != UNKNOWN) o.state = ERROR;
    if (status == 3) failures++;
    return status;
}

static int same_time(double a, double b) { return fabs(a - b) <= TOLERANCE * fmax(1.0, fmax(fabs(a), fabs(b))); }

static void reset_oracle(void) {
    o.state = INSTANTIATED;
    o.time = 0.0;
    o.tainted = 0;
    o.set_up = 0;
    memcpy(o.shadow, starts, sizeof(double) * (size_t)nscalars);
}

static int get_allowed(void) { return o.state != UNKNOWN && !(fmi == 2 && o.state == INSTANTIATED); }
static int set_allowed(void) { return o.state == INSTANTIATED || o.state == INIT || o.state == STEP; }

/* -- value references and values ------------------------------------------------------------------ */

typedef struct {
    unsigned vr;
    int var;     /* -1: no variable; -2: FMI 3.0's time */
    int element; /* FMI 2.0: the element; FMI 3.0: -1 (all of them) */
} Item;

static const unsigned HOSTILE_VRS[] = {0x80000000u, 0x80000001u, 0xFFFFFFFEu, 0xFFFFFFFFu, 0x7FFFFFFFu};

static Item item_of(unsigned vr) {
    Item item;
    int v;
    item.vr = vr, item.var = -1, item.element = -1;
    if (fmi == 3) {
        if (vr == 0) item.var = -2;
        else if (vr <= (unsigned)nvars) item.var = (int)vr - 1;
        return item;
    }
    for (v = 0; v < nvars; v++)
        if (vr >= vars[v].vr && vr - vars[v].vr < (unsigned)vars[v].count) item.var = v, item.element = (int)(vr - vars[v].vr);
    return item;
}

static Item random_item(char type) {
    int v, tries;
    if (chance(0.06)) return item_of(chance(0.5) ? HOSTILE_VRS[below(5)] : max_vr + 1 + (unsigned)below(1000));
    if (fmi == 3 && type == 'R' && chance(0.05)) return item_of(0);
    for (tries = 0; tries < 50; tries++) {
        v = below(nvars);
        if (vars[v].type == type || chance(0.05)) break;
    }
    return item_of(fmi == 2 ? vars[v].vr + (unsigned)below(vars[v].count) : vars[v].vr);
}

/* mostly an element the state allows setting (so that a call's one refused value is the only thing wrong with it) */
static Item settable_item(char type) {
    int tries;
    for (tries = 0; tries < 100; tries++) {
        int v = below(nvars);
        if (vars[v].type == type && vars[v].causality != 'o' && !(vars[v].variability == 'f' && o.state == STEP))
            return item_of(fmi == 2 ? vars[v].vr + (unsigned)below(vars[v].count) : vars[v].vr);
    }
    return random_item(type);
}

static int item_count(Item item) { return item.var == -2 || fmi == 2 ? 1 : item.var >= 0 ? vars[item.var].count : 0; }
static int item_valid(Item item, char type) {
    return item.var == -2 ? type == 'R' : item.var >= 0 && vars[item.var].type == type;
}

static double input_value(const Var *v) {
    if (!strcmp(v->name, "dW")) return uniform(-0.3, 0.3);
    return is_controller() ? uniform(-5.0, 5.0) : uniform(-1.0, 1.0);
}

typedef enum { VALUE_VALID, VALUE_DISCARDED, VALUE_ODD } ValueKind;

/* a value for one element: what it is, and how the FMU must take it */
static double random_value(const Var *v, int element, ValueKind *kind) {
    static const double DISCARDED[] = {NAN, INFINITY, -INFINITY, 1e300, -3e50};
    static const double ODD_REALS[] = {1e40, 1e4, -1e3, 0.0, 1e-300};
    static const int ODD_INTEGERS[] = {0, -1, INT_MAX, INT_MIN, 3};
    double start = starts[v->first + element];
    *kind = VALUE_VALID;
    if (v->type == 'R') {
        int r = below(100);
        if (r < 12) return *kind = VALUE_DISCARDED, DISCARDED[below(5)];
        if (r < 20) return *kind = VALUE_ODD, ODD_REALS[below(5)];
        return v->causality == 'i' ? input_value(v) : start;
    }
    if (v->type == 'I') {
        if (chance(0.2)) {
            int value = ODD_INTEGERS[below(5)];
            if (v->options) *kind = value >= 1 && value <= v->options ? VALUE_VALID : VALUE_ODD;
            else *kind = value >= 0 ? VALUE_VALID : VALUE_ODD;
            return value;
        }
        return start;
    }
    return fmi == 2 && chance(0.2) ? (double)(below(5) - 2) : (double)below(2); /* fmi2Boolean is an int */
}

/* -- get and set ------------------------------------------------------------------------------------ */

static const char *type_call(char type, int set) {
    static const char *NAMES[2][2][3] = {{{"fmi2GetReal", "fmi2GetInteger", "fmi2GetBoolean"},
                                          {"fmi2SetReal", "fmi2SetInteger", "fmi2SetBoolean"}},
                                         {{"fmi3GetFloat64", "fmi3GetInt32", "fmi3GetBoolean"},
                                          {"fmi3SetFloat64", "fmi3SetInt32", "fmi3SetBoolean"}}};
    return NAMES[fmi - 2][set][type == 'R' ? 0 : type == 'I' ? 1 : 2];
}

/* one get or set call; values in doubles, converted to the FMI type here */
static int transfer(char type, int set, const Item *items, int n, double *values, size_t nvalues, int null_vr,
                    int null_values) {
    fmi3ValueReference vr[MAX_ITEMS];
    double reals[MAX_SCALARS];
    int ints[MAX_SCALARS];
    fmi3Boolean bools[MAX_SCALARS];
    size_t k;
    int i, status = 0;
    const fmi3ValueReference *vp = null_vr ? NULL : vr;
    for (i = 0; i < n; i++) vr[i] = items[i].vr;
    for (k = 0; k < nvalues && k < MAX_SCALARS; k++) {
        reals[k] = values[k];
        ints[k] = (int)values[k];
        bools[k] = values[k] != 0.0;
    }
    begin();
    if (fmi == 2) {
        fmi2Real *r = null_values ? NULL : reals;
        fmi2Integer *in = null_values ? NULL : ints;
        if (type == 'R')
            status = set ? F2(SetReal)(instance, vp, (size_t)n, r) : F2(GetReal)(instance, vp, (size_t)n, r);
        else if (type == 'I')
            status = set ? F2(SetInteger)(instance, vp, (size_t)n, in) : F2(GetInteger)(instance, vp, (size_t)n, in);
        else
            status = set ? F2(SetBoolean)(instance, vp, (size_t)n, in) : F2(GetBoolean)(instance, vp, (size_t)n, in);
    } else {
        if (type == 'R')
            status = set ? F3(SetFloat64)(instance, vp, (size_t)n, null_values ? NULL : reals, nvalues)
                         : F3(GetFloat64)(instance, vp, (size_t)n, null_values ? NULL : reals, nvalues);
        else if (type == 'I')
            status = set ? F3(SetInt32)(instance, vp, (size_t)n, null_values ? NULL : ints, nvalues)
                         : F3(GetInt32)(instance, vp, (size_t)n, null_values ? NULL : ints, nvalues);
        else
            status = set ? F3(SetBoolean)(instance, vp, (size_t)n, null_values ? NULL : bools, nvalues)
                         : F3(GetBoolean)(instance, vp, (size_t)n, null_values ? NULL : bools, nvalues);
    }
    if (!set)
        for (k = 0; k < nvalues && k < MAX_SCALARS; k++)
            values[k] = type == 'R' ? reals[k] : type == 'I' ? (double)ints[k] : fmi == 2 ? (double)ints[k] : bools[k];
    return status;
}

/* the values read must be the ones the oracle holds (inputs, parameters, time); outputs must be numbers while
   the FMU has not failed */
static void compare(const char *what, const Item *items, int n, const double *values) {
    int i, k, at = 0;
    for (i = 0; i < n; i++) {
        const Item *item = &items[i];
        if (item->var == -2) {
            if (values[at] != o.time) disagree("%s read time = %.17g, the oracle has %.17g", what, values[at], o.time);
            at++;
            continue;
        }
        for (k = 0; k < item_count(*item); k++, at++) {
            const Var *v = &vars[item->var];
            int scalar = v->first + (fmi == 2 ? item->element : k);
            if (v->causality != 'o' && values[at] != o.shadow[scalar])
                disagree("%s read %s (element %d) = %.17g, but %.17g was set", what, v->name, scalar - v->first + 1,
                         values[at], o.shadow[scalar]);
            if (v->causality == 'o' && v->type == 'R' && !isfinite(values[at]) && o.state != ERROR)
                disagree("%s read %s (element %d) = %g, not a number, from an FMU that did not fail", what, v->name,
                         scalar - v->first + 1, values[at]);
        }
    }
}

static int wants_evaluation(const Item *items, int n) {
    int i;
    for (i = 0; i < n; i++)
        if (items[i].var >= 0 && vars[items[i].var].causality == 'o') return 1;
    return 0;
}

static void op_get(void) {
    char type = "RIB"[below(3)];
    Item items[MAX_ITEMS];
    double values[MAX_SCALARS];
    size_t nvalues = 0;
    int n = below(5), i, valid = 1, null_vr = 0, null_values = 0, status;
    Expect expect;
    for (i = 0; i < n; i++) {
        items[i] = random_item(type);
        valid &= item_valid(items[i], type);
        nvalues += (size_t)item_count(items[i]);
    }
    if (fmi == 3 && chance(0.08)) nvalues = chance(0.5) ? nvalues + 1 : nvalues ? nvalues - 1 : 2;
    if (!n && !nvalues && chance(0.3)) null_vr = null_values = 1; /* allowed: nothing is transferred */
    expect = o.state == UNKNOWN ? EXPECT_ANY : !get_allowed() || !valid ? EXPECT_ERROR : EXPECT_OK;
    if (expect == EXPECT_OK && fmi == 3) {
        size_t needed = 0;
        for (i = 0; i < n; i++) needed += (size_t)item_count(items[i]);
        if (needed != nvalues) expect = EXPECT_ERROR;
    }
    if (expect == EXPECT_OK && is_controller() && o.state == STEP && wants_evaluation(items, n) &&
        (o.time >= tN - TOLERANCE * fmax(1.0, tN) || o.tainted))
        expect = EXPECT_OK_OR_ERROR; /* the outputs answer the inputs: the design at tN may fail */
    for (i = 0; i < (int)nvalues && i < MAX_SCALARS; i++) values[i] = -12345.0;
    status = check(type_call(type, 0), transfer(type, 0, items, n, values, nvalues, null_vr, null_values), expect);
    if ((status == 0 || status == 1) && !broken && expect != EXPECT_ANY) compare(type_call(type, 0), items, n, values);
}

/* read back the inputs and parameters a refused or discarded set named: they must be unchanged */
static void read_back(const char *what, const Item *items, int n, char type) {
    Item valid[MAX_ITEMS];
    double values[MAX_SCALARS];
    size_t nvalues = 0;
    int i, m = 0, status;
    if (!get_allowed()) return;
    for (i = 0; i < n; i++)
        if (items[i].var >= 0 && vars[items[i].var].type == type && vars[items[i].var].causality != 'o') {
            valid[m++] = items[i];
            nvalues += (size_t)item_count(items[i]);
        }
    if (!m) return;
    status = check("read back", transfer(type, 0, valid, m, values, nvalues, 0, 0), EXPECT_OK);
    if (status == 0 || status == 1) {
        char label[96];
        snprintf(label, sizeof label, "after %s, a read back", what);
        compare(label, valid, m, values);
    }
}

static void op_set(int valid_only) {
    char type = valid_only ? 'R' : "RIB"[below(3)];
    Item items[MAX_ITEMS];
    double values[MAX_SCALARS], next[MAX_SCALARS];
    size_t nvalues = 0;
    int n = below(5), i, k, refused = 0, discarded = 0, odd = 0, null_vr = 0, null_values = 0, status, taints = 0;
    Expect expect;
    memcpy(next, o.shadow, sizeof(double) * (size_t)nscalars);
    if (valid_only) { /* the inputs, all of them, at valid values (the lifecycle's own sets) */
        n = 0;
        for (i = 0; i < nvars && n < MAX_ITEMS; i++)
            if (vars[i].causality == 'i' && vars[i].type == 'R')
                for (k = 0; k < (fmi == 2 ? vars[i].count : 1) && n < MAX_ITEMS; k++)
                    items[n++] = item_of(fmi == 2 ? vars[i].vr + (unsigned)k : vars[i].vr);
        if (!n) return;
    } else {
        int settable = chance(0.6);
        for (i = 0; i < n; i++) items[i] = settable ? settable_item(type) : random_item(type);
    }
    for (i = 0; i < n; i++) {
        const Item *item = &items[i];
        if (!item_valid(*item, type) || item->var == -2) {
            refused = 1;
            for (k = 0; k < item_count(*item); k++) values[nvalues++] = 0.0;
            continue;
        }
        {
            const Var *v = &vars[item->var];
            if (v->causality == 'o' || (v->variability == 'f' && o.state == STEP)) refused = 1;
            for (k = 0; k < item_count(*item); k++) {
                int element = fmi == 2 ? item->element : k;
                ValueKind kind = VALUE_VALID;
                double value = valid_only ? input_value(v) : random_value(v, element, &kind);
                values[nvalues++] = value;
                if (kind == VALUE_DISCARDED) discarded = 1;
                else if (kind == VALUE_ODD) odd = 1;
                if (v->causality == 'p' && value != starts[v->first + element]) taints = 1;
                next[v->first + element] = type == 'B' ? (double)(value != 0.0) : type == 'I' ? (double)(int)value
                                                                                                : value;
            }
        }
    }
    if (fmi == 3 && !valid_only && chance(0.08)) {
        nvalues = chance(0.5) || !nvalues ? nvalues + 1 : nvalues - 1;
        refused = 1;
    }
    if (!n && !nvalues && chance(0.3)) null_vr = null_values = 1; /* allowed: nothing is transferred */
    /* a model's own rules on a value (T1 after tN, h > 0) hold for the scenario's values; off them only it knows */
    expect = o.state == UNKNOWN ? EXPECT_ANY : !set_allowed() || refused ? EXPECT_ERROR
             : discarded ? (odd || o.tainted ? EXPECT_DISCARD_OR_ERROR : EXPECT_DISCARD)
             : odd || o.tainted ? EXPECT_OK_OR_ERROR : EXPECT_OK;
    status = check(type_call(type, 1), transfer(type, 1, items, n, values, nvalues, null_vr, null_values), expect);
    if (broken || expect == EXPECT_ANY) return;
    if (status == 0 || status == 1) {
        memcpy(o.shadow, next, sizeof(double) * (size_t)nscalars);
        o.tainted |= taints;
    } else if (status == 2 || status == 3) {
        read_back(type_call(type, 1), items, n, type);
    }
}

/* a Real parameter set far off its value, so that the unit may diverge (1e4 for a rate, 1e40 for a matrix) */
static void op_explode(void) {
    Item items[1];
    double values[MAX_SCALARS];
    int v, k, status, tries;
    for (tries = 0; tries < 100; tries++) {
        v = below(nvars);
        if (vars[v].type == 'R' && vars[v].causality == 'p') break;
    }
    if (tries == 100) return;
    items[0] = item_of(fmi == 2 ? vars[v].vr + (unsigned)below(vars[v].count) : vars[v].vr);
    for (k = 0; k < item_count(items[0]); k++) values[k] = chance(0.5) ? 1e4 : 1e40;
    status = check(type_call('R', 1), transfer('R', 1, items, 1, values, (size_t)item_count(items[0]), 0, 0),
                   o.state == UNKNOWN ? EXPECT_ANY : o.state == INIT ? EXPECT_OK_OR_ERROR : EXPECT_ANY);
    if (status <= 1 && o.state != UNKNOWN) {
        for (k = 0; k < item_count(items[0]); k++)
            o.shadow[vars[v].first + (fmi == 2 ? items[0].element : k)] = values[k];
        o.tainted = 1;
    }
}

/* -- the lifecycle -------------------------------------------------------------------------------- */

static const double HOSTILE_TIMES[] = {NAN, INFINITY, -INFINITY, 1e100, -1e100, 1e9};

static void op_setup(int valid) {
    double start = valid || chance(0.6) ? 0.0 : HOSTILE_TIMES[below(6)];
    int status;
    Expect expect = o.state == UNKNOWN ? EXPECT_ANY : o.state != INSTANTIATED || !isfinite(start) ? EXPECT_ERROR
                                                                                                  : EXPECT_OK;
    begin();
    if (fmi == 2) {
        status = check("fmi2SetupExperiment", F2(SetupExperiment)(instance, fmi2False, 0.0, start, fmi2False, 0.0),
                       expect);
    } else {
        status = check("fmi3EnterInitializationMode",
                       F3(EnterInitializationMode)(instance, fmi3False, 0.0, start, fmi3False, 0.0), expect);
        if (status == 0 && expect != EXPECT_ANY) o.state = INIT;
    }
    if (status == 0 && expect != EXPECT_ANY) {
        o.time = start;
        o.set_up = 1;
        if (start != grid[0]) o.tainted = 1;
    }
}

static void op_enter(void) {
    Expect expect = o.state == UNKNOWN ? EXPECT_ANY : o.state != INSTANTIATED ? EXPECT_ERROR : EXPECT_OK;
    begin();
    if (check("fmi2EnterInitializationMode", F2(EnterInitializationMode)(instance), expect) == 0 &&
        expect != EXPECT_ANY)
        o.state = INIT;
}

static void op_exit(void) {
    Expect expect = o.state == UNKNOWN ? EXPECT_ANY : o.state != INIT ? EXPECT_ERROR
                    : o.tainted && is_source() ? EXPECT_OK_OR_ERROR : EXPECT_OK;
    int status;
    begin();
    status = fmi == 2 ? F2(ExitInitializationMode)(instance) : F3(ExitInitializationMode)(instance);
    if (check(fmi == 2 ? "fmi2ExitInitializationMode" : "fmi3ExitInitializationMode", status, expect) <= 1 &&
        expect != EXPECT_ANY)
        o.state = STEP;
}

static void op_terminate(void) {
    Expect expect = o.state == UNKNOWN ? EXPECT_ANY : o.state == STEP ? EXPECT_OK : EXPECT_ERROR;
    int status;
    begin();
    status = fmi == 2 ? F2(Terminate)(instance) : F3(Terminate)(instance);
    if (check(fmi == 2 ? "fmi2Terminate" : "fmi3Terminate", status, expect) == 0 && expect != EXPECT_ANY)
        o.state = TERMINATED;
}

static void op_reset(void) {
    int status;
    begin();
    status = fmi == 2 ? F2(Reset)(instance) : F3(Reset)(instance);
    if (check(fmi == 2 ? "fmi2Reset" : "fmi3Reset", status, EXPECT_OK) == 0) reset_oracle();
}

static int grid_index(double t) {
    int k;
    for (k = 0; k < ngrid; k++)
        if (same_time(grid[k], t)) return k;
    return -1;
}

/* after a step that returned OK: every Real output must be a number */
static void check_outputs_finite(const char *what) {
    int v;
    for (v = 0; v < nvars && !broken; v++) {
        Item items[1];
        double values[MAX_SCALARS];
        int k, status;
        if (vars[v].causality != 'o' || vars[v].type != 'R') continue;
        for (k = 0; k < (fmi == 2 ? vars[v].count : 1) && !broken; k++) {
            items[0] = item_of(fmi == 2 ? vars[v].vr + (unsigned)k : vars[v].vr);
            status = check("a read of the outputs", transfer('R', 0, items, 1, values, (size_t)item_count(items[0]),
                                                             0, 0),
                           is_controller() ? EXPECT_OK_OR_ERROR : EXPECT_OK);
            if (status <= 1) {
                int e;
                for (e = 0; e < item_count(items[0]); e++)
                    if (!isfinite(values[e]))
                        disagree("%s returned OK, but then %s (element %d) = %g", what, vars[v].name,
                                 (fmi == 2 ? k : e) + 1, values[e]);
            }
        }
    }
}

static void op_step(int valid) {
    static const double HOSTILE_STEPS[] = {0.0, -0.01, NAN, INFINITY, -INFINITY, 1e-300, 1e300};
    double t = o.time, h = h0;
    int at = grid_index(o.time), status, step_ok, sane;
    Expect expect;
    if (at >= 0 && at + 1 < ngrid) h = grid[at + 1] - o.time;
    if (!valid) {
        int r = below(100);
        if (r < 8) t = HOSTILE_TIMES[below(6)];
        else if (r < 11) t = o.time + 0.5;
        else if (r < 14) t = o.time + 1e-12;
        r = below(100);
        if (r < 12) h = HOSTILE_STEPS[below(7)];
        else if (r < 18) h = uniform(1e-4, 0.05);
    }
    step_ok = isfinite(t) && isfinite(h) && h > 0.0 && same_time(t, o.time) && isfinite(t + h) && t + h != t;
    sane = h <= 1.0 && fabs(t + h) <= 1e6 && !o.tainted && (!is_controller() || t < tN - TOLERANCE * fmax(1.0, tN));
    expect = o.state == UNKNOWN ? EXPECT_ANY : o.state != STEP || !step_ok ? EXPECT_ERROR
             : sane ? EXPECT_OK : EXPECT_OK_OR_ERROR;
    begin();
    if (fmi == 2) {
        status = F2(DoStep)(instance, t, h, fmi2True);
    } else {
        fmi3Boolean event = fmi3False, terminate = fmi3False, early = fmi3False;
        fmi3Float64 last = 0.0;
        status = F3(DoStep)(instance, t, h, fmi3True, &event, &terminate, &early, &last);
    }
    status = check(fmi == 2 ? "fmi2DoStep" : "fmi3DoStep", status, expect);
    if (status <= 1 && expect != EXPECT_ANY && !broken) {
        steps++;
        if (t >= tN - TOLERANCE * fmax(1.0, tN)) late_steps++;
        o.time = t + h;
        if (is_controller() && grid_index(o.time) < 0) o.tainted = 1; /* samples off the grid: the design may fail */
        check_outputs_finite(fmi == 2 ? "fmi2DoStep" : "fmi3DoStep");
    }
}

/* -- FMI 2.0's status functions, and what neither FMU offers --------------------------------------- */

static void op_status(void) {
    int which = below(5), status;
    int allowed = o.state == STEP || o.state == TERMINATED;
    Expect expect;
    fmi2Real real = -1.0;
    fmi2Boolean boolean = 7;
    int null_value = 0;
    fmi2StatusKind kind = chance(0.75) ? (which == 1 ? fmi2Terminated : fmi2LastSuccessfulTime)
                                       : (fmi2StatusKind)below(4);
    begin();
    if (which == 0) {
        expect = !allowed || null_value || kind != fmi2LastSuccessfulTime ? EXPECT_ERROR : EXPECT_OK;
        if (o.state == UNKNOWN) expect = EXPECT_ANY;
        status = check("fmi2GetRealStatus", F2(GetRealStatus)(instance, kind, null_value ? NULL : &real), expect);
        if (status == 0 && expect == EXPECT_OK && real != o.time)
            disagree("fmi2GetRealStatus gave lastSuccessfulTime %.17g", real);
    } else if (which == 1) {
        expect = !allowed || null_value || kind != fmi2Terminated ? EXPECT_ERROR : EXPECT_OK;
        if (o.state == UNKNOWN) expect = EXPECT_ANY;
        status = check("fmi2GetBooleanStatus", F2(GetBooleanStatus)(instance, kind, null_value ? NULL : &boolean),
                       expect);
        if (status == 0 && expect == EXPECT_OK && boolean != fmi2False)
            disagree("fmi2GetBooleanStatus gave terminated = %d", boolean);
    } else {
        fmi2Status value2;
        fmi2Integer integer;
        fmi2String string;
        expect = o.state == UNKNOWN ? EXPECT_ANY : EXPECT_ERROR; /* steps are never pending: nothing to tell */
        if (which == 2) check("fmi2GetStatus", F2(GetStatus)(instance, kind, &value2), expect);
        else if (which == 3) check("fmi2GetIntegerStatus", F2(GetIntegerStatus)(instance, kind, &integer), expect);
        else check("fmi2GetStringStatus", F2(GetStringStatus)(instance, kind, &string), expect);
    }
}

static void op_unsupported(void) {
    fmi3ValueReference vr[1] = {1};
    double value[4] = {0};
    int which = below(fmi == 2 ? 6 : 8);
    Expect expect = o.state == UNKNOWN ? EXPECT_ANY : EXPECT_ERROR;
    begin();
    if (fmi == 2) {
        fmi2Integer order[1] = {1};
        fmi2String strings[1] = {NULL};
        switch (which) {
        case 0: check("fmi2GetDirectionalDerivative", F2(GetDirectionalDerivative)(instance, vr, 1, vr, 1, value,
                                                                                     value + 1), expect); break;
        case 1: check("fmi2SetRealInputDerivatives", F2(SetRealInputDerivatives)(instance, vr, 1, order, value),
                      expect); break;
        case 2: check("fmi2GetRealOutputDerivatives", F2(GetRealOutputDerivatives)(instance, vr, 1, order, value),
                      expect); break;
        case 3: check("fmi2CancelStep", F2(CancelStep)(instance), expect); break;
        case 4: check("fmi2GetString", F2(GetString)(instance, vr, 1, strings), expect); break;
        default: check("fmi2SetString", F2(SetString)(instance, vr, 1, strings), expect); break;
        }
    } else {
        fmi3Float32 f32[1] = {0};
        fmi3UInt64 u64[1] = {0};
        fmi3Boolean flags[6];
        fmi3Float64 when = 0.0;
        switch (which) {
        case 0: check("fmi3EnterEventMode", F3(EnterEventMode)(instance), expect); break;
        case 1: check("fmi3EnterStepMode", F3(EnterStepMode)(instance), expect); break;
        case 2: check("fmi3GetDirectionalDerivative", F3(GetDirectionalDerivative)(instance, vr, 1, vr, 1, value, 1,
                                                                                     value + 1, 1), expect); break;
        case 3: check("fmi3GetFloat32", F3(GetFloat32)(instance, vr, 1, f32, 1), expect); break;
        case 4: check("fmi3SetUInt64", F3(SetUInt64)(instance, vr, 1, u64, 1), expect); break;
        case 5: check("fmi3UpdateDiscreteStates", F3(UpdateDiscreteStates)(instance, flags, flags + 1, flags + 2,
                                                                           flags + 3, flags + 4, &when), expect); break;
        case 6: check("fmi3SetTime", F3(SetTime)(instance, 1.0), expect); break;
        default: check("fmi3EnterConfigurationMode", F3(EnterConfigurationMode)(instance), expect); break;
        }
    }
}

/* the types without variables: an empty get or set is allowed where a get or set is */
static void op_empty(void) {
    int get = chance(0.5);
    Expect expect = o.state == UNKNOWN ? EXPECT_ANY : (get ? get_allowed() : set_allowed()) ? EXPECT_OK : EXPECT_ERROR;
    begin();
    if (fmi == 2) {
        fmi2String strings[1] = {NULL};
        if (get) check("fmi2GetString (none)", F2(GetString)(instance, NULL, 0, strings), expect);
        else check("fmi2SetString (none)", F2(SetString)(instance, NULL, 0, strings), expect);
    } else {
        fmi3Float32 f32[1] = {0};
        fmi3Int8 i8[1] = {0};
        if (get) check("fmi3GetFloat32 (none)", F3(GetFloat32)(instance, NULL, 0, f32, 0), expect);
        else check("fmi3SetInt8 (none)", F3(SetInt8)(instance, NULL, 0, i8, 0), expect);
    }
}

static void op_logging(void) {
    static fmi2String CATEGORIES[] = {"logStatusError", "logAll"};
    int status, some = chance(0.5); /* no categories: all of them, and the array may be NULL */
    begin();
    status = fmi == 2 ? F2(SetDebugLogging)(instance, chance(0.5), some ? 2 : 0, some ? CATEGORIES : NULL)
                      : F3(SetDebugLogging)(instance, chance(0.5), some ? 2 : 0, some ? CATEGORIES : NULL);
    check("SetDebugLogging", status, o.state == UNKNOWN ? EXPECT_ANY : EXPECT_OK);
}

/* -- FMU states ------------------------------------------------------------------------------------ */

typedef struct {
    void *state;
    Oracle oracle;
} Saved;
typedef struct {
    unsigned char *bytes;
    size_t size;
    Oracle oracle;
} Blob;

static Saved saved[MAX_SAVED];
static Blob blobs[MAX_BLOBS];
static int nsaved, nblobs;

static int get_state(void **state) {
    return fmi == 2 ? F2(GetFMUstate)(instance, (fmi2FMUstate *)state) : F3(GetFMUState)(instance, state);
}
static int set_state(void *state) { return fmi == 2 ? F2(SetFMUstate)(instance, state) : F3(SetFMUState)(instance, state); }
static int free_state(void **state) {
    return fmi == 2 ? F2(FreeFMUstate)(instance, (fmi2FMUstate *)state) : F3(FreeFMUState)(instance, state);
}
static int state_size(void *state, size_t *size) {
    return fmi == 2 ? F2(SerializedFMUstateSize)(instance, state, size)
                    : F3(SerializedFMUStateSize)(instance, state, size);
}
static int serialize(void *state, unsigned char *bytes, size_t size) {
    return fmi == 2 ? F2(SerializeFMUstate)(instance, state, (fmi2Byte *)bytes, size)
                    : F3(SerializeFMUState)(instance, state, bytes, size);
}
static int deserialize(const unsigned char *bytes, size_t size, void **state) {
    return fmi == 2 ? F2(DeSerializeFMUstate)(instance, (const fmi2Byte *)bytes, size, (fmi2FMUstate *)state)
                    : F3(DeserializeFMUState)(instance, bytes, size, state);
}

/* FNV-1a over all bytes but the last 8, which hold it: the trailer of a native fmu-hinf FMU state */
static void seal(unsigned char *bytes, size_t size) {
    uint64_t hash = UINT64_C(14695981039346656037);
    size_t i;
    for (i = 0; i + 8 < size; i++) {
        hash ^= bytes[i];
        hash *= UINT64_C(1099511628211);
    }
    memcpy(bytes + size - 8, &hash, 8);
}

static void op_state(void) {
    int which = below(100), status, i;
    Expect expect = o.state == UNKNOWN ? EXPECT_ANY : EXPECT_OK;
    begin();
    if (which < 22) { /* get: a new state, or over one saved */
        void *state = NULL;
        int slot = nsaved < MAX_SAVED && chance(0.7) ? nsaved : nsaved ? below(nsaved) : -1;
        if (slot < 0) return;
        if (slot < nsaved) state = saved[slot].state;
        status = check("GetFMUState", get_state(&state), expect);
        if (status == 0 && state) {
            saved[slot].state = state;
            saved[slot].oracle = o;
            if (slot == nsaved) nsaved++;
        } else if (slot == nsaved && state) {
            free_state(&state);
        }
    } else if (which < 42) { /* set */
        if (!nsaved) return;
        i = below(nsaved);
        status = check("SetFMUState", set_state(saved[i].state), saved[i].oracle.state == UNKNOWN ? EXPECT_ANY
                                                                   : EXPECT_OK);
        if (status == 0) o = saved[i].oracle;
    } else if (which < 50) { /* free */
        if (!nsaved) {
            void *none = NULL;
            check("FreeFMUState(NULL)", free_state(&none), expect);
            return;
        }
        i = below(nsaved);
        check("FreeFMUState", free_state(&saved[i].state), expect);
        saved[i] = saved[--nsaved];
    } else if (which < 62) { /* the size, and serializing */
        size_t size = 0;
        if (!nsaved || chance(0.1)) {
            check("SerializedFMUStateSize(NULL)", state_size(NULL, &size), o.state == UNKNOWN ? EXPECT_ANY
                                                                                              : EXPECT_ERROR);
            return;
        }
        i = below(nsaved);
        if (check("SerializedFMUStateSize", state_size(saved[i].state, &size), expect) != 0 || broken) return;
        if (nblobs < MAX_BLOBS) {
            unsigned char *bytes = malloc(size);
            int short_buffer = chance(0.08);
            begin();
            status = check("SerializeFMUState", serialize(saved[i].state, bytes, short_buffer ? size - 1 : size),
                           o.state == UNKNOWN ? EXPECT_ANY : short_buffer ? EXPECT_ERROR : EXPECT_OK);
            if (status == 0 && !short_buffer) {
                blobs[nblobs].bytes = bytes, blobs[nblobs].size = size, blobs[nblobs].oracle = saved[i].oracle;
                nblobs++;
            } else {
                free(bytes);
            }
        }
    } else { /* deserialize: intact, a flipped byte, a bad field behind a good checksum, short, NULL */
        Blob *blob;
        unsigned char *copy;
        void *state = NULL;
        int how = below(100);
        Expect expect_bytes;
        if (!nblobs) return;
        blob = &blobs[below(nblobs)];
        copy = malloc(blob->size);
        memcpy(copy, blob->bytes, blob->size);
        if (how < 40) {
            expect_bytes = blob->oracle.state == UNKNOWN ? EXPECT_ANY : EXPECT_OK;
        } else if (how < 65) {
            copy[below((int)blob->size)] ^= (unsigned char)(1 + below(255));
            expect_bytes = EXPECT_ERROR;
        } else if (how < 90) {
            size_t at = (size_t)below((int)(blob->size - 8) / 4) * 4;
            static const uint32_t PATTERNS[] = {0x7fffffffu, 0x80000000u, 0xffffffffu, 0x7ff80000u};
            memcpy(copy + at, &PATTERNS[below(4)], 4);
            seal(copy, blob->size);
            expect_bytes = EXPECT_ANY; /* a bad field must be refused, a good one may be taken: the sanitizers tell */
        } else if (how < 95) {
            expect_bytes = EXPECT_ERROR;
            begin();
            check("DeserializeFMUState (short)", deserialize(copy, blob->size - 1, &state),
                  o.state == UNKNOWN ? EXPECT_ANY : expect_bytes);
            free(copy);
            if (state) free_state(&state);
            return;
        } else {
            copy[0] ^= 0x20u; /* another magic */
            expect_bytes = EXPECT_ERROR;
        }
        if (o.state == UNKNOWN) expect_bytes = EXPECT_ANY;
        status = check("DeserializeFMUState", deserialize(copy, blob->size, &state),
                       expect_bytes == EXPECT_ANY && o.state != UNKNOWN ? EXPECT_OK_OR_ERROR : expect_bytes);
        free(copy);
        if (status == 0 && state) {
            if (nsaved < MAX_SAVED) {
                saved[nsaved].state = state;
                saved[nsaved].oracle = blob->oracle;
                if (how >= 65) saved[nsaved].oracle.state = UNKNOWN; /* the bad field was taken: anything goes */
                nsaved++;
            } else {
                free_state(&state);
            }
        } else if (state) {
            free_state(&state);
        }
    }
}

/* -- instantiation ---------------------------------------------------------------------------------- */

static fmi2CallbackFunctions callbacks2 = {logger2, calloc, free, NULL, NULL};

static void *instantiate(int hostile) {
    int how = below(4);
    logger_given = 1;
    begin();
    if (fmi == 2) {
        if (!hostile) return F2(Instantiate)("fuzz", fmi2CoSimulation, token, NULL, &callbacks2, fmi2False, fmi2False);
        if (how == 0) return F2(Instantiate)("fuzz", fmi2CoSimulation, "{not-this-fmu}", NULL, &callbacks2, 0, 0);
        if (how == 1) return F2(Instantiate)("fuzz", fmi2ModelExchange, token, NULL, &callbacks2, 0, 0);
        if (how == 2) return F2(Instantiate)("fuzz", fmi2CoSimulation, "", NULL, &callbacks2, 0, 0);
        return F2(Instantiate)("fuzz", (fmi2Type)7, token, NULL, &callbacks2, 0, 0);
    }
    if (!hostile) {
        logger_given = !chance(0.05); /* FMI 3.0: the logMessage callback may be NULL */
        return F3(InstantiateCoSimulation)("fuzz", token, NULL, fmi3False, chance(0.3), fmi3False, fmi3False, NULL,
                                          0, NULL, logger_given ? logger3 : NULL, NULL);
    }
    if (how == 0)
        return F3(InstantiateCoSimulation)("fuzz", "{not-this-fmu}", NULL, 0, 0, 0, 0, NULL, 0, NULL, logger3, NULL);
    if (how == 1) return F3(InstantiateCoSimulation)("fuzz", token, NULL, 0, 0, 1, 0, NULL, 0, NULL, logger3, NULL);
    if (how == 2) return F3(InstantiateModelExchange)("fuzz", token, NULL, 0, 0, NULL, logger3);
    return F3(InstantiateScheduledExecution)("fuzz", token, NULL, 0, 0, NULL, logger3, NULL, NULL, NULL);
}

static void free_instance(void) {
    int i;
    for (i = 0; i < nsaved; i++) free_state(&saved[i].state);
    for (i = 0; i < nblobs; i++) free(blobs[i].bytes);
    nsaved = nblobs = 0;
    if (fmi == 2) F2(FreeInstance)(instance);
    else F3(FreeInstance)(instance);
    instance = NULL;
}

/* -- one sequence ------------------------------------------------------------------------------------ */

/* after an error: back to a state saved before (FMI's way on), if there is one */
static void recover(void) {
    int i, status;
    for (i = nsaved - 1; i >= 0; i--)
        if (saved[i].oracle.state == STEP || saved[i].oracle.state == INIT) {
            begin();
            status = check("SetFMUState", set_state(saved[i].state), EXPECT_OK);
            if (status == 0) o = saved[i].oracle;
            return;
        }
    op_reset();
}

static void save(void) {
    void *state = NULL;
    begin();
    if (nsaved < MAX_SAVED && check("GetFMUState", get_state(&state), EXPECT_OK) == 0) {
        saved[nsaved].state = state;
        saved[nsaved].oracle = o;
        nsaved++;
    }
}

static void drive(void) { /* the next call of an ordinary run */
    switch (o.state) {
    case INSTANTIATED:
        if (fmi == 2 && !o.set_up) op_setup(1);
        else if (fmi == 2) op_enter();
        else op_setup(1);
        break;
    case INIT:
        if (chance(0.06)) op_explode();
        else if (chance(0.2)) op_set(1);
        else op_exit();
        break;
    case STEP:
        if (chance(0.03)) save();
        if (chance(0.5) && !broken) op_set(1);
        if (!broken) op_step(1);
        break;
    case ERROR:
        if (chance(0.7)) recover();
        else op_reset();
        break;
    case TERMINATED:
    case UNKNOWN: op_reset(); break;
    }
}

static void run_sequence(void) {
    int run = chance(0.3); /* a long run that reaches tN, T1 and Tf, with a hostile call now and then */
    int length = run ? 150 + below(350) : 5 + below(60), k;
    double driven = run ? uniform(0.96, 0.995) : uniform(0.4, 0.97);
    broken = 0;
    call_index = 0;
    if (chance(0.05)) {
        void *none = instantiate(1);
        if (none) {
            disagree("a hostile instantiation returned an instance");
            instance = none;
            free_instance();
        }
    }
    instance = instantiate(0);
    if (!instance) {
        disagree("instantiation failed");
        return;
    }
    reset_oracle();
    for (k = 0; k < length && !broken; k++) {
        if (chance(driven)) {
            drive();
            continue;
        }
        switch (below(16)) {
        case 0: case 1: op_get(); break;
        case 2: case 3: op_set(0); break;
        case 4: case 5: op_step(0); break;
        case 6: if (fmi == 2) op_setup(0); else op_setup(chance(0.5)); break;
        case 7: if (fmi == 2) op_enter(); else op_exit(); break;
        case 8: op_exit(); break;
        case 9: op_terminate(); break;
        case 10: if (chance(0.3)) op_reset(); else op_get(); break;
        case 11: if (fmi == 2) op_status(); else op_empty(); break;
        case 12: case 13: op_state(); break;
        case 14: if (chance(0.5)) op_unsupported(); else op_empty(); break;
        default: op_logging(); break;
        }
    }
    free_instance();
}

/* -- the field sweep ------------------------------------------------------------------------------------ */

/* a state on the way: initialized, stepped k times on the grid with inputs set */
static void *state_after(int steps, double *time) {
    void *state = NULL;
    int k;
    reset_oracle();
    instance = instantiate(0);
    if (fmi == 2) op_setup(1), op_enter();
    else op_setup(1);
    op_exit();
    for (k = 0; k < steps && o.state == STEP; k++) {
        op_set(1);
        op_step(1);
    }
    begin();
    check("GetFMUState", get_state(&state), EXPECT_OK);
    *time = o.time;
    return state;
}

static void sweep(void) {
    static const uint32_t INTS[] = {0x7fffffffu, 0x80000000u, 0xffffffffu, 2u};
    static const double DOUBLES[] = {NAN, INFINITY, -1e300, 1e300, 1e-310};
    int base, p;
    long trials = 0, taken = 0;
    int bases[2];
    bases[0] = ngrid > 20 ? 10 : 2;
    bases[1] = is_controller() ? ngrid - 3 : 30;
    for (base = 0; base < 2; base++) {
        double time;
        size_t size = 0, at;
        unsigned char *bytes, *copy;
        void *state = state_after(bases[base], &time);
        begin();
        check("SerializedFMUStateSize", state_size(state, &size), EXPECT_OK);
        bytes = malloc(size), copy = malloc(size);
        begin();
        check("SerializeFMUState", serialize(state, bytes, size), EXPECT_OK);
        free_state(&state);
        for (at = 0; at + 8 < size; at += 4)
            for (p = 0; p < 4 + 5; p++) {
                void *restored = NULL;
                int status;
                if (p >= 4 && at % 8) continue;
                memcpy(copy, bytes, size);
                if (p < 4) memcpy(copy + at, &INTS[p], 4);
                else memcpy(copy + at, &DOUBLES[p - 4], 8);
                seal(copy, size);
                trials++;
                begin();
                status = deserialize(copy, size, &restored);
                if (status == 0 && restored) {
                    begin();
                    status = set_state(restored);
                    if (status == 0) {
                        taken++;
                        o.state = UNKNOWN; /* the oracle does not know the field's meaning */
                        broken = 0;
                        op_get();
                        begin();
                        if (fmi == 2) {
                            status = F2(DoStep)(instance, time, h0, fmi2True);
                        } else {
                            fmi3Boolean a, b, c;
                            fmi3Float64 last;
                            status = F3(DoStep)(instance, time, h0, fmi3True, &a, &b, &c, &last);
                        }
                        if (status == 0) { /* a step from a state the FMU took must leave numbers */
                            o.state = STEP;
                            check_outputs_finite("the step from a swept state");
                            o.state = UNKNOWN;
                        }
                        op_get();
                    }
                    free_state(&restored);
                }
                begin();
                status = fmi == 2 ? F2(Reset)(instance) : F3(Reset)(instance);
                if (status != 0) disagree("Reset after a swept state returned %d", status);
                begin(); /* and back to the base state */
                deserialize(bytes, size, &restored);
                if (restored) {
                    set_state(restored);
                    free_state(&restored);
                }
            }
        free(bytes);
        free(copy);
        free_instance();
    }
    printf("sweep %s fmi%d: %ld corrupted states, %ld taken\n", identifier, fmi, trials, taken);
}

int main(int argc, char **argv) {
    int sequences, q;
    if (argc < 4) {
        fprintf(stderr, "usage: fuzz_host SPEC LIBRARY SEED SEQUENCES | fuzz_host SPEC LIBRARY sweep\n");
        return 2;
    }
    read_spec(argv[1]);
    library = dlopen(argv[2], RTLD_NOW | RTLD_LOCAL);
    if (!library) {
        fprintf(stderr, "%s\n", dlerror());
        return 2;
    }
    if (!strcmp(argv[3], "sweep")) {
        seed = 1;
        rng = seed;
        sweep();
    } else {
        seed = strtoull(argv[3], NULL, 10);
        sequences = argc > 4 ? atoi(argv[4]) : 100;
        for (q = 0; q < sequences; q++) {
            sequence = q;
            rng = seed * UINT64_C(1000003) + (uint64_t)q;
            run_sequence();
        }
        printf("fuzz %s fmi%d: %d sequences, %ld calls (%ld steps taken, %ld from tN on; %ld errors), %d "
               "disagreements\n", identifier, fmi, sequences, calls, steps, late_steps, failures, disagreements);
    }
    dlclose(library);
    return disagreements ? 1 : 0;
}
