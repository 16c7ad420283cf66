/*
 * agvfmu status guard: the binary of each agvfmu FMU (linux64).
 *
 * pythonfmu's binary can only report a Python failure as fmi2Fatal, and freeing an instance
 * after that corrupts the heap. The agvfmu slaves therefore never raise: they log what went
 * wrong (with status error or discard) and return. This guard sits between the importing tool
 * and pythonfmu's binary (shipped beside it, loaded here with dlopen), forwards every FMI 2.0
 * co-simulation call, and
 *
 *   - returns fmi2Error for a call during which the slave logged an error, so an invalid
 *     parameter at fmi2ExitInitializationMode or a refused fmi2DoStep is an fmi2Error with
 *     its reason in the log, as FMI 2.0 describes;
 *   - passes log messages on to the tool's logger with every '%' doubled, so a tool that
 *     formats them (as FMI 2.0 says) prints them literally and one that does not (fmpy)
 *     still gets the text; with logging off, only messages whose status is not fmi2OK;
 *   - after an fmi2Fatal makes no further call into the slave (FMI 2.0 allows none), and
 *     fmi2FreeInstance then frees only the guard's own memory;
 *   - loads libpython into the process when the tool has not (AGVFMU_LIBPYTHON, else the
 *     library the FMU was built against), so a C host needs only PYTHONHOME.
 *
 * Compiled by agvfmu.fmu_build with -DAGV_INNER_LIBRARY="<model>_pythonfmu.so" and
 * -DAGV_LIBPYTHON="<path of libpython at build time>".
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#ifndef AGV_INNER_LIBRARY
#error "AGV_INNER_LIBRARY must name pythonfmu's binary"
#endif
#ifndef AGV_LIBPYTHON
#define AGV_LIBPYTHON ""
#endif

#define AGV_FORWARDED(X)                                                                        \
    X(SetDebugLogging) X(Instantiate) X(FreeInstance) X(SetupExperiment)                        \
    X(EnterInitializationMode) X(ExitInitializationMode) X(Terminate) X(Reset) X(GetReal)      \
    X(GetInteger) X(GetBoolean) X(GetString) X(SetReal) X(SetInteger) X(SetBoolean)            \
    X(SetString) X(GetFMUstate) X(SetFMUstate) X(FreeFMUstate) X(SerializedFMUstateSize)       \
    X(SerializeFMUstate) X(DeSerializeFMUstate) X(GetDirectionalDerivative)                    \
    X(SetRealInputDerivatives) X(GetRealOutputDerivatives) X(DoStep) X(CancelStep)             \
    X(GetStatus) X(GetRealStatus) X(GetIntegerStatus) X(GetBooleanStatus) X(GetStringStatus)

static struct {
#define AGV_POINTER(name) fmi2##name##TYPE *name;
    AGV_FORWARDED(AGV_POINTER)
#undef AGV_POINTER
    void *handle;
} inner;

typedef struct {
    fmi2Component slave;
    fmi2CallbackFunctions host;      /* the tool's callbacks, as given */
    fmi2CallbackFunctions forwarded; /* what the slave gets: our logger, our environment */
    fmi2Boolean host_logging;
    int error_logged;
    int fatal;
} Guard;

/* unloading the guard unloads pythonfmu's binary too, as if the tool had loaded it alone */
__attribute__((destructor)) static void unload_inner(void) {
    if (inner.handle != NULL) dlclose(inner.handle);
    inner.handle = NULL;
}

static void load_libpython(void) {
    const char *path;
    if (dlsym(RTLD_DEFAULT, "Py_IsInitialized") != NULL) return; /* the tool has it */
    path = getenv("AGVFMU_LIBPYTHON");
    if (path == NULL || path[0] == '\0') path = AGV_LIBPYTHON;
    if (path[0] != '\0') dlopen(path, RTLD_NOW | RTLD_GLOBAL);
}

static int load_inner(char *why, size_t size) {
    Dl_info info;
    char path[4096];
    const char *slash;
    if (inner.handle != NULL) return 1;
    if (dladdr((void *)&load_inner, &info) == 0 || info.dli_fname == NULL) {
        snprintf(why, size, "agvfmu guard: cannot find its own location");
        return 0;
    }
    slash = strrchr(info.dli_fname, '/');
    snprintf(path, sizeof path, "%.*s%s", slash ? (int)(slash - info.dli_fname + 1) : 0,
             info.dli_fname, AGV_INNER_LIBRARY);
    load_libpython();
    inner.handle = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (inner.handle == NULL) {
        snprintf(why, size, "agvfmu guard: cannot load %s: %s (is libpython loaded? set "
                 "LD_PRELOAD or AGVFMU_LIBPYTHON, and PYTHONHOME)", path, dlerror());
        return 0;
    }
#define AGV_RESOLVE(name)                                                                       \
    inner.name = (fmi2##name##TYPE *)dlsym(inner.handle, "fmi2" #name);                        \
    if (inner.name == NULL) {                                                                   \
        snprintf(why, size, "agvfmu guard: %s lacks fmi2" #name, path);                         \
        return 0;                                                                               \
    }
    AGV_FORWARDED(AGV_RESOLVE)
#undef AGV_RESOLVE
    return 1;
}

static void guard_logger(fmi2ComponentEnvironment environment, fmi2String instanceName,
                         fmi2Status status, fmi2String category, fmi2String message, ...) {
    Guard *g = (Guard *)environment;
    char text[8192];
    size_t n = 0;
    const char *m;
    if (status >= fmi2Error) g->error_logged = 1;
    if (g->host.logger == NULL || !(g->host_logging || status != fmi2OK)) return;
    /* pythonfmu passes the slave's text as the format: keep it text for any tool */
    for (m = message != NULL ? message : ""; *m != '\0' && n + 2 < sizeof text; ++m) {
        if (*m == '%') text[n++] = '%';
        text[n++] = *m;
    }
    text[n] = '\0';
    g->host.logger(g->host.componentEnvironment, instanceName, status, category, text);
}

static fmi2Status verdict(Guard *g, fmi2Status status) {
    if (status == fmi2Fatal) g->fatal = 1;
    if (status < fmi2Error && g->error_logged) return fmi2Error;
    return status;
}

#define AGV_GUARD(c)                                                                            \
    Guard *g = (Guard *)(c);                                                                    \
    if (g == NULL) return fmi2Error;                                                            \
    if (g->fatal) return fmi2Fatal;                                                             \
    g->error_logged = 0

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn) {
    char why[4608];
    Guard *g;
    if (!load_inner(why, sizeof why)) {
        if (functions != NULL && functions->logger != NULL)
            functions->logger(functions->componentEnvironment, instanceName, fmi2Fatal,
                              "logStatusFatal", "%s", why);
        return NULL;
    }
    g = (Guard *)calloc(1, sizeof *g);
    if (g == NULL) return NULL;
    if (functions != NULL) g->host = *functions;
    g->host_logging = loggingOn;
    g->forwarded = g->host;
    g->forwarded.logger = guard_logger;
    g->forwarded.componentEnvironment = g;
    g->slave = inner.Instantiate(instanceName, fmuType, fmuGUID, fmuResourceLocation,
                                 &g->forwarded, visible, fmi2True);
    if (g->slave == NULL) {
        free(g);
        return NULL;
    }
    return g;
}

void fmi2FreeInstance(fmi2Component c) {
    Guard *g = (Guard *)c;
    if (g == NULL) return;
    if (!g->fatal) inner.FreeInstance(g->slave); /* after fmi2Fatal the slave is left alone */
    free(g);
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    AGV_GUARD(c);
    (void)nCategories;
    (void)categories;
    g->host_logging = loggingOn; /* the slave keeps logging; the guard filters */
    return fmi2OK;
}

/* the remaining functions forward the call and judge its status */
#define AGV_CALL(name, ...) return verdict(g, inner.name(g->slave, __VA_ARGS__))

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    AGV_GUARD(c);
    AGV_CALL(SetupExperiment, toleranceDefined, tolerance, startTime, stopTimeDefined, stopTime);
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    AGV_GUARD(c);
    return verdict(g, inner.EnterInitializationMode(g->slave));
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    AGV_GUARD(c);
    return verdict(g, inner.ExitInitializationMode(g->slave));
}

fmi2Status fmi2Terminate(fmi2Component c) {
    AGV_GUARD(c);
    return verdict(g, inner.Terminate(g->slave));
}

fmi2Status fmi2Reset(fmi2Component c) {
    AGV_GUARD(c);
    return verdict(g, inner.Reset(g->slave));
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       fmi2Real value[]) {
    AGV_GUARD(c);
    AGV_CALL(GetReal, vr, nvr, value);
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[]) {
    AGV_GUARD(c);
    AGV_CALL(GetInteger, vr, nvr, value);
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Boolean value[]) {
    AGV_GUARD(c);
    AGV_CALL(GetBoolean, vr, nvr, value);
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[]) {
    AGV_GUARD(c);
    AGV_CALL(GetString, vr, nvr, value);
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[]) {
    AGV_GUARD(c);
    AGV_CALL(SetReal, vr, nvr, value);
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[]) {
    AGV_GUARD(c);
    AGV_CALL(SetInteger, vr, nvr, value);
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[]) {
    AGV_GUARD(c);
    AGV_CALL(SetBoolean, vr, nvr, value);
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[]) {
    AGV_GUARD(c);
    AGV_CALL(SetString, vr, nvr, value);
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) {
    AGV_GUARD(c);
    AGV_CALL(GetFMUstate, state);
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) {
    AGV_GUARD(c);
    AGV_CALL(SetFMUstate, state);
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state) {
    AGV_GUARD(c);
    AGV_CALL(FreeFMUstate, state);
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size) {
    AGV_GUARD(c);
    AGV_CALL(SerializedFMUstateSize, state, size);
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte bytes[],
                                 size_t size) {
    AGV_GUARD(c);
    AGV_CALL(SerializeFMUstate, state, bytes, size);
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size,
                                   fmi2FMUstate *state) {
    AGV_GUARD(c);
    AGV_CALL(DeSerializeFMUstate, bytes, size, state);
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown[],
                                        size_t nUnknown, const fmi2ValueReference vKnown[],
                                        size_t nKnown, const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[]) {
    AGV_GUARD(c);
    AGV_CALL(GetDirectionalDerivative, vUnknown, nUnknown, vKnown, nKnown, dvKnown, dvUnknown);
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                       size_t nvr, const fmi2Integer order[],
                                       const fmi2Real value[]) {
    AGV_GUARD(c);
    AGV_CALL(SetRealInputDerivatives, vr, nvr, order, value);
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                        size_t nvr, const fmi2Integer order[],
                                        fmi2Real value[]) {
    AGV_GUARD(c);
    AGV_CALL(GetRealOutputDerivatives, vr, nvr, order, value);
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentCommunicationPoint) {
    AGV_GUARD(c);
    AGV_CALL(DoStep, currentCommunicationPoint, communicationStepSize,
             noSetFMUStatePriorToCurrentCommunicationPoint);
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    AGV_GUARD(c);
    return verdict(g, inner.CancelStep(g->slave));
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    AGV_GUARD(c);
    AGV_CALL(GetStatus, s, value);
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    AGV_GUARD(c);
    AGV_CALL(GetRealStatus, s, value);
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    AGV_GUARD(c);
    AGV_CALL(GetIntegerStatus, s, value);
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    AGV_GUARD(c);
    AGV_CALL(GetBooleanStatus, s, value);
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    AGV_GUARD(c);
    AGV_CALL(GetStringStatus, s, value);
}
