/*
 * fmi_shim.c — the binary of an fmu-hinf FMU: forwards every FMI 2.0 co-simulation call to the
 * unmodified pythonfmu binary beside it and turns what the Python slave reports into FMI statuses.
 *
 * Why: pythonfmu 0.7.0 maps any Python exception to fmi2Fatal (message often lost) and a setter
 * cannot report anything at all. The slaves catch everything themselves and log it with the
 * status they mean (fmi2Discard for a rejected input value, fmi2Error otherwise); the shim
 * watches the log of each call and returns the worst status logged, and never fmi2Fatal.
 *
 * Built by fmu_hinf/build.py with
 *   cc -shared -fPIC -O2 -DINNER_LIBRARY='"<id>.pythonfmu.so"'
 *      [-DPYTHON_LIBRARY='"/…/libpython3.x.so"' -DPYTHON_HOME='"…"' -DPYTHON_PATH='"…"'] -Wl,-z,nodelete
 * PYTHON_LIBRARY: when the host process has no Python of its own (a C/C++ master), libpython is
 * opened with RTLD_GLOBAL before the inner binary, whose Py* symbols are left unresolved; Python's
 * own extension modules then find them too. A Python host is detected and left alone.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#ifndef INNER_LIBRARY
#error "INNER_LIBRARY must name the pythonfmu binary next to this library"
#endif

typedef struct {
    fmi2Component inner;
    fmi2CallbackFunctions user;    /* the host's callbacks */
    fmi2CallbackFunctions wrapped; /* ours, handed to the inner FMU */
    fmi2Boolean loggingOn;         /* what the host asked for */
    fmi2Status worst;              /* worst status logged during the current call */
} Shim;

static struct {
    void *library;
    fmi2GetTypesPlatformTYPE *GetTypesPlatform;
    fmi2GetVersionTYPE *GetVersion;
    fmi2SetDebugLoggingTYPE *SetDebugLogging;
    fmi2InstantiateTYPE *Instantiate;
    fmi2FreeInstanceTYPE *FreeInstance;
    fmi2SetupExperimentTYPE *SetupExperiment;
    fmi2EnterInitializationModeTYPE *EnterInitializationMode;
    fmi2ExitInitializationModeTYPE *ExitInitializationMode;
    fmi2TerminateTYPE *Terminate;
    fmi2ResetTYPE *Reset;
    fmi2GetRealTYPE *GetReal;
    fmi2GetIntegerTYPE *GetInteger;
    fmi2GetBooleanTYPE *GetBoolean;
    fmi2GetStringTYPE *GetString;
    fmi2SetRealTYPE *SetReal;
    fmi2SetIntegerTYPE *SetInteger;
    fmi2SetBooleanTYPE *SetBoolean;
    fmi2SetStringTYPE *SetString;
    fmi2GetFMUstateTYPE *GetFMUstate;
    fmi2SetFMUstateTYPE *SetFMUstate;
    fmi2FreeFMUstateTYPE *FreeFMUstate;
    fmi2SerializedFMUstateSizeTYPE *SerializedFMUstateSize;
    fmi2SerializeFMUstateTYPE *SerializeFMUstate;
    fmi2DeSerializeFMUstateTYPE *DeSerializeFMUstate;
    fmi2GetDirectionalDerivativeTYPE *GetDirectionalDerivative;
    fmi2SetRealInputDerivativesTYPE *SetRealInputDerivatives;
    fmi2GetRealOutputDerivativesTYPE *GetRealOutputDerivatives;
    fmi2DoStepTYPE *DoStep;
    fmi2CancelStepTYPE *CancelStep;
    fmi2GetStatusTYPE *GetStatus;
    fmi2GetRealStatusTYPE *GetRealStatus;
    fmi2GetIntegerStatusTYPE *GetIntegerStatus;
    fmi2GetBooleanStatusTYPE *GetBooleanStatus;
    fmi2GetStringStatusTYPE *GetStringStatus;
} api;

static char load_error[8192];

/* pythonfmu 0.7.0's binary keeps its interpreter state in a static std::shared_ptr whose destructor
   (an exit handler) frees the control block without clearing the pointer; its own destructor function
   finalizePythonInterpreter then runs in _dl_fini and decrements the count inside the freed block — a
   write after free that sometimes aborts the process at exit ("corrupted double-linked list").
   finalizePythonInterpreter clears the pointer before releasing it, so calling it once from an exit
   handler registered after the library was loaded (exit handlers run in reverse order) makes both later
   calls see an empty pointer. The shim is linked with -z nodelete, so this handler outlives dlclose. */
static void finalize_inner(void) {
    void (*finalize)(void) = (void (*)(void))dlsym(api.library, "finalizePythonInterpreter");
    if (finalize) finalize();
}

#ifdef PYTHON_LIBRARY
/* Only a host without Python of its own needs libpython in the global scope. The interpreter
   pythonfmu then starts must find the environment the FMU was built in: without PYTHONHOME an
   embedded Python looks for "python3" on PATH and may settle on another installation. Values the
   user set are kept (PYTHONPATH is extended, not replaced). */
__attribute__((constructor)) static void promote_python(void) {
    if (dlsym(RTLD_DEFAULT, "Py_IsInitialized") != NULL) return;
#ifdef PYTHON_HOME
    setenv("PYTHONHOME", PYTHON_HOME, 0);
#endif
#ifdef PYTHON_PATH
    {
        const char *current = getenv("PYTHONPATH");
        if (current && *current) {
            size_t size = strlen(current) + strlen(PYTHON_PATH) + 2;
            char *joined = (char *)malloc(size);
            if (joined) {
                snprintf(joined, size, "%s:%s", current, PYTHON_PATH);
                setenv("PYTHONPATH", joined, 1);
                free(joined);
            }
        } else {
            setenv("PYTHONPATH", PYTHON_PATH, 1);
        }
    }
#endif
    {
        /* Start the interpreter here, release the GIL, and never finalise it: pythonfmu then treats
           the host as a Python host (a GIL per call, from any thread) instead of running Python on a
           worker thread of its own that calls Py_FinalizeEx at exit, which numpy and scipy do not
           survive (a heap corruption in the final garbage collection, seen in ecos). */
        void *python = dlopen(PYTHON_LIBRARY, RTLD_NOW | RTLD_GLOBAL);
        void (*initialize)(int) = python ? (void (*)(int))dlsym(python, "Py_InitializeEx") : NULL;
        void *(*save_thread)(void) = python ? (void *(*)(void))dlsym(python, "PyEval_SaveThread") : NULL;
        if (initialize && save_thread) {
            initialize(0); /* 0: leave the host's signal handlers alone */
            save_thread();
        }
    }
}
#endif

static int load_inner(void) {
    Dl_info self;
    char path[4096];
    char *slash;
    if (api.library) return 1;
    if (!dladdr((void *)&load_inner, &self) || !self.dli_fname) {
        snprintf(load_error, sizeof load_error, "cannot locate the FMU binary itself");
        return 0;
    }
    snprintf(path, sizeof path, "%s", self.dli_fname);
    slash = strrchr(path, '/');
    snprintf(slash ? slash + 1 : path, sizeof path - (size_t)(slash ? slash + 1 - path : 0), "%s", INNER_LIBRARY);
    api.library = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!api.library) {
        snprintf(load_error, sizeof load_error, "cannot load %s: %s", path, dlerror());
        return 0;
    }
    atexit(finalize_inner);
#define LOAD(name)                                                                                  \
    api.name = (fmi2##name##TYPE *)dlsym(api.library, "fmi2" #name);                                \
    if (!api.name) {                                                                                \
        snprintf(load_error, sizeof load_error, "%s does not export fmi2" #name, path);            \
        return 0;                                                                                   \
    }
    LOAD(GetTypesPlatform) LOAD(GetVersion) LOAD(SetDebugLogging) LOAD(Instantiate) LOAD(FreeInstance)
    LOAD(SetupExperiment) LOAD(EnterInitializationMode) LOAD(ExitInitializationMode) LOAD(Terminate)
    LOAD(Reset) LOAD(GetReal) LOAD(GetInteger) LOAD(GetBoolean) LOAD(GetString) LOAD(SetReal)
    LOAD(SetInteger) LOAD(SetBoolean) LOAD(SetString) LOAD(GetFMUstate) LOAD(SetFMUstate) LOAD(FreeFMUstate)
    LOAD(SerializedFMUstateSize) LOAD(SerializeFMUstate) LOAD(DeSerializeFMUstate)
    LOAD(GetDirectionalDerivative) LOAD(SetRealInputDerivatives) LOAD(GetRealOutputDerivatives)
    LOAD(DoStep) LOAD(CancelStep) LOAD(GetStatus) LOAD(GetRealStatus) LOAD(GetIntegerStatus)
    LOAD(GetBooleanStatus) LOAD(GetStringStatus)
#undef LOAD
    return 1;
}

/* The message is formatted here and handed on with '%' doubled, so hosts that format it and
   hosts that print it verbatim both show the text the slave wrote. */
static void shim_logger(fmi2ComponentEnvironment environment, fmi2String instanceName, fmi2Status status,
                        fmi2String category, fmi2String message, ...) {
    Shim *shim = (Shim *)environment;
    char text[16384], escaped[32768];
    size_t i, j = 0;
    va_list args;
    if (!shim) return;
    if (status == fmi2Fatal) status = fmi2Error;
    if (status > shim->worst) shim->worst = status;
    if (!shim->user.logger || (status == fmi2OK && !shim->loggingOn)) return;
    va_start(args, message);
    vsnprintf(text, sizeof text, message ? message : "", args);
    va_end(args);
    for (i = 0; text[i] && j + 2 < sizeof escaped; i++) {
        escaped[j++] = text[i];
        if (text[i] == '%') escaped[j++] = '%';
    }
    escaped[j] = '\0';
    shim->user.logger(shim->user.componentEnvironment, instanceName, status, category, escaped);
}

static fmi2Status finish(Shim *shim, fmi2Status status) {
    if (status == fmi2Fatal) status = fmi2Error; /* an exception escaped the slave: this instance only */
    if (shim->worst > status) status = shim->worst;
    return status;
}

#define SHIM(c) Shim *shim = (Shim *)(c); if (!shim) return fmi2Error; shim->worst = fmi2OK
#define FORWARD(expression) return finish(shim, (expression))

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    Shim *shim;
    if (!load_inner()) {
        if (functions && functions->logger)
            functions->logger(functions->componentEnvironment, instanceName, fmi2Error, "logStatusError",
                              load_error);
        return NULL;
    }
    shim = (Shim *)calloc(1, sizeof(Shim));
    if (!shim) return NULL;
    if (functions) shim->user = *functions;
    shim->wrapped = shim->user;
    shim->wrapped.logger = shim_logger;
    shim->wrapped.componentEnvironment = shim;
    shim->loggingOn = loggingOn;
    /* the inner FMU always logs, so that errors reach the shim whatever the host asked for */
    shim->worst = fmi2OK;
    shim->inner = api.Instantiate(instanceName, fmuType, fmuGUID, fmuResourceLocation, &shim->wrapped, visible,
                                  fmi2True);
    /* pythonfmu returns a component even when the slave could not be created (a missing package,
       say); it has logged why, and the host should stop here rather than simulate zeros */
    if (shim->inner && shim->worst >= fmi2Error) {
        api.FreeInstance(shim->inner);
        shim->inner = NULL;
    }
    if (!shim->inner) {
        /* not freed: pythonfmu may keep the logger it was given (and call it as the interpreter
           finalises) even when its constructor failed; one small struct is cheaper than a crash */
        return NULL;
    }
    return shim;
}

void fmi2FreeInstance(fmi2Component c) {
    Shim *shim = (Shim *)c;
    if (!shim) return;
    api.FreeInstance(shim->inner);
    free(shim);
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    SHIM(c);
    shim->loggingOn = loggingOn;
    FORWARD(api.SetDebugLogging(shim->inner, fmi2True, nCategories, categories));
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    SHIM(c);
    FORWARD(api.SetupExperiment(shim->inner, toleranceDefined, tolerance, startTime, stopTimeDefined, stopTime));
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) { SHIM(c); FORWARD(api.EnterInitializationMode(shim->inner)); }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { SHIM(c); FORWARD(api.ExitInitializationMode(shim->inner)); }
fmi2Status fmi2Terminate(fmi2Component c) { SHIM(c); FORWARD(api.Terminate(shim->inner)); }
fmi2Status fmi2Reset(fmi2Component c) { SHIM(c); FORWARD(api.Reset(shim->inner)); }

#define GETSET(name, type)                                                                          \
    fmi2Status fmi2Get##name(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, type value[]) { \
        SHIM(c);                                                                                    \
        FORWARD(api.Get##name(shim->inner, vr, nvr, value));                                        \
    }                                                                                               \
    fmi2Status fmi2Set##name(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const type value[]) { \
        SHIM(c);                                                                                    \
        FORWARD(api.Set##name(shim->inner, vr, nvr, value));                                        \
    }
GETSET(Real, fmi2Real)
GETSET(Integer, fmi2Integer)
GETSET(Boolean, fmi2Boolean)
GETSET(String, fmi2String)
#undef GETSET

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) { SHIM(c); FORWARD(api.GetFMUstate(shim->inner, state)); }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) { SHIM(c); FORWARD(api.SetFMUstate(shim->inner, state)); }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state) { SHIM(c); FORWARD(api.FreeFMUstate(shim->inner, state)); }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size) {
    SHIM(c);
    FORWARD(api.SerializedFMUstateSize(shim->inner, state, size));
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte bytes[], size_t size) {
    SHIM(c);
    FORWARD(api.SerializeFMUstate(shim->inner, state, bytes, size));
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size, fmi2FMUstate *state) {
    SHIM(c);
    FORWARD(api.DeSerializeFMUstate(shim->inner, bytes, size, state));
}
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown[], size_t nUnknown,
                                        const fmi2ValueReference vKnown[], size_t nKnown, const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[]) {
    SHIM(c);
    FORWARD(api.GetDirectionalDerivative(shim->inner, vUnknown, nUnknown, vKnown, nKnown, dvKnown, dvUnknown));
}
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    SHIM(c);
    FORWARD(api.SetRealInputDerivatives(shim->inner, vr, nvr, order, value));
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    SHIM(c);
    FORWARD(api.GetRealOutputDerivatives(shim->inner, vr, nvr, order, value));
}
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    SHIM(c);
    FORWARD(api.DoStep(shim->inner, currentCommunicationPoint, communicationStepSize,
                       noSetFMUStatePriorToCurrentPoint));
}
fmi2Status fmi2CancelStep(fmi2Component c) { SHIM(c); FORWARD(api.CancelStep(shim->inner)); }
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    SHIM(c);
    FORWARD(api.GetStatus(shim->inner, s, value));
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    SHIM(c);
    FORWARD(api.GetRealStatus(shim->inner, s, value));
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    SHIM(c);
    FORWARD(api.GetIntegerStatus(shim->inner, s, value));
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    SHIM(c);
    FORWARD(api.GetBooleanStatus(shim->inner, s, value));
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    SHIM(c);
    FORWARD(api.GetStringStatus(shim->inner, s, value));
}
