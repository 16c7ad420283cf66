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
 *   - after an fmi2Fatal makes no further call into the slave (FMI 2.0 allows none): every
 *     later call returns fmi2Fatal with a log line, and fmi2FreeInstance frees only the
 *     guard's own memory;
 *   - loads libpython into the process when the tool has not (AGVFMU_LIBPYTHON, else the
 *     library the FMU was built against), and, when Python is not yet initialized in the
 *     process, lets pythonfmu initialize it only if PYTHONHOME holds the standard library
 *     (CPython aborts the whole process when it cannot find it); otherwise fmi2Instantiate
 *     returns NULL with a log line that says what to set.
 *
 * Compiled by agvfmu.fmi.build with -DAGV_INNER_LIBRARY="<model>_pythonfmu.so",
 * -DAGV_LIBPYTHON="<path of libpython at build time>", -DAGV_PYTHON_HOME="<prefix of that
 * Python>" and -DAGV_PLATLIBDIR="<its sys.platlibdir>".
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "fmi2Functions.h"

#ifndef AGV_INNER_LIBRARY
#error "AGV_INNER_LIBRARY must name pythonfmu's binary"
#endif
#ifndef AGV_LIBPYTHON
#define AGV_LIBPYTHON ""
#endif
#ifndef AGV_PYTHON_HOME
#define AGV_PYTHON_HOME ""
#endif
#ifndef AGV_PLATLIBDIR
#define AGV_PLATLIBDIR "lib" /* sys.platlibdir: "lib64" on some distributions */
#endif

/*
 * The calls forwarded as they are: X(name, parameters, arguments) defines fmi2<name> with
 * these parameters (checked by the compiler against fmi2Functions.h) and passes the
 * arguments to pythonfmu's function of that name (checked against its TYPE), with the slave
 * in place of the guard. The calls that do something else are written out below.
 */
#define AGV_FORWARDED(X)                                                                        \
    X(SetupExperiment,                                                                          \
      (fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance, fmi2Real startTime,  \
       fmi2Boolean stopTimeDefined, fmi2Real stopTime),                                         \
      (slave, toleranceDefined, tolerance, startTime, stopTimeDefined, stopTime))               \
    X(EnterInitializationMode, (fmi2Component c), (slave))                                      \
    X(ExitInitializationMode, (fmi2Component c), (slave))                                       \
    X(Terminate, (fmi2Component c), (slave))                                                    \
    X(Reset, (fmi2Component c), (slave))                                                        \
    X(GetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]), \
      (slave, vr, nvr, value))                                                                  \
    X(GetInteger,                                                                               \
      (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]),       \
      (slave, vr, nvr, value))                                                                  \
    X(GetBoolean,                                                                               \
      (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]),       \
      (slave, vr, nvr, value))                                                                  \
    X(GetString,                                                                                \
      (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]),        \
      (slave, vr, nvr, value))                                                                  \
    X(SetReal,                                                                                  \
      (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]),    \
      (slave, vr, nvr, value))                                                                  \
    X(SetInteger,                                                                               \
      (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]), \
      (slave, vr, nvr, value))                                                                  \
    X(SetBoolean,                                                                               \
      (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]), \
      (slave, vr, nvr, value))                                                                  \
    X(SetString,                                                                                \
      (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]),  \
      (slave, vr, nvr, value))                                                                  \
    X(GetFMUstate, (fmi2Component c, fmi2FMUstate *state), (slave, state))                      \
    X(SetFMUstate, (fmi2Component c, fmi2FMUstate state), (slave, state))                       \
    X(FreeFMUstate, (fmi2Component c, fmi2FMUstate *state), (slave, state))                     \
    X(SerializedFMUstateSize, (fmi2Component c, fmi2FMUstate state, size_t *size),              \
      (slave, state, size))                                                                     \
    X(SerializeFMUstate, (fmi2Component c, fmi2FMUstate state, fmi2Byte bytes[], size_t size),  \
      (slave, state, bytes, size))                                                              \
    X(DeSerializeFMUstate,                                                                      \
      (fmi2Component c, const fmi2Byte bytes[], size_t size, fmi2FMUstate *state),              \
      (slave, bytes, size, state))                                                              \
    X(GetDirectionalDerivative,                                                                 \
      (fmi2Component c, const fmi2ValueReference vUnknown[], size_t nUnknown,                   \
       const fmi2ValueReference vKnown[], size_t nKnown, const fmi2Real dvKnown[],              \
       fmi2Real dvUnknown[]),                                                                   \
      (slave, vUnknown, nUnknown, vKnown, nKnown, dvKnown, dvUnknown))                          \
    X(SetRealInputDerivatives,                                                                  \
      (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer order[],  \
       const fmi2Real value[]),                                                                 \
      (slave, vr, nvr, order, value))                                                           \
    X(GetRealOutputDerivatives,                                                                 \
      (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer order[],  \
       fmi2Real value[]),                                                                       \
      (slave, vr, nvr, order, value))                                                           \
    X(DoStep,                                                                                   \
      (fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,    \
       fmi2Boolean noSetFMUStatePriorToCurrentCommunicationPoint),                              \
      (slave, currentCommunicationPoint, communicationStepSize,                                 \
       noSetFMUStatePriorToCurrentCommunicationPoint))                                          \
    X(CancelStep, (fmi2Component c), (slave))                                                   \
    X(GetStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Status *value), (slave, s, value)) \
    X(GetRealStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Real *value),                \
      (slave, s, value))                                                                        \
    X(GetIntegerStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Integer *value),          \
      (slave, s, value))                                                                        \
    X(GetBooleanStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value),          \
      (slave, s, value))                                                                        \
    X(GetStringStatus, (fmi2Component c, const fmi2StatusKind s, fmi2String *value),            \
      (slave, s, value))

/* the rest of pythonfmu's functions the guard calls (fmi2SetDebugLogging is not passed on) */
#define AGV_WRITTEN_OUT(X) X(Instantiate) X(FreeInstance)

static struct {
#define AGV_POINTER(name) fmi2##name##TYPE *name;
#define AGV_FORWARDED_POINTER(name, parameters, arguments) AGV_POINTER(name)
    AGV_WRITTEN_OUT(AGV_POINTER)
    AGV_FORWARDED(AGV_FORWARDED_POINTER)
#undef AGV_FORWARDED_POINTER
#undef AGV_POINTER
    void *handle;
} inner;

typedef struct {
    fmi2Component slave;
    char *name;                      /* the instance name (a copy), for the guard's own lines */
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

/* libpython in the process (loaded here if the tool has not); 0 with the reason if not */
static int load_libpython(char *why, size_t size) {
    const char *path = getenv("AGVFMU_LIBPYTHON");
    const char *source = "AGVFMU_LIBPYTHON";
    if (dlsym(RTLD_DEFAULT, "Py_IsInitialized") != NULL) return 1; /* the tool has it */
    if (path == NULL || path[0] == '\0') {
        path = AGV_LIBPYTHON;
        source = "the path the FMU was built against";
    }
    if (path[0] == '\0') {
        snprintf(why, size, "agvfmu guard: libpython is not in the process and the FMU knows "
                 "no path for it: set AGVFMU_LIBPYTHON=/path/to/libpython3.X.so.1.0 (or "
                 "LD_PRELOAD it)");
        return 0;
    }
    if (dlopen(path, RTLD_NOW | RTLD_GLOBAL) == NULL ||
        dlsym(RTLD_DEFAULT, "Py_IsInitialized") == NULL) {
        snprintf(why, size, "agvfmu guard: cannot load libpython %s (%s): %s; set "
                 "AGVFMU_LIBPYTHON=/path/to/libpython3.X.so.1.0 (or LD_PRELOAD it)",
                 path, source, dlerror());
        return 0;
    }
    return 1;
}

/*
 * Whether pythonfmu may let Python initialize: CPython aborts the process (Fatal Python
 * error: init_fs_encoding) when it cannot find its standard library, so the guard checks it
 * first. It asks for PYTHONHOME (its first part, "prefix[:exec_prefix]") holding
 * lib/pythonX.Y/os.py (CPython's own landmark, with its platlibdir for "lib") for the X.Y of
 * the loaded libpython. Without PYTHONHOME, CPython derives its prefix from the first
 * "python3" on the tool's PATH, which may be another build (a distribution's Python beside
 * a pyenv one: that standard library then runs on this libpython, and fails on a missing
 * module), so the guard does not guess: an unset PYTHONHOME is refused as well.
 */
static int python_can_start(char *why, size_t size) {
    int (*initialized)(void) = (int (*)(void))dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    const char *(*version)(void) = (const char *(*)(void))dlsym(RTLD_DEFAULT, "Py_GetVersion");
    const char *home = getenv("PYTHONHOME");
    char landmark[4096];
    int major = 0, minor = 0, n;
    if (initialized != NULL && initialized()) return 1; /* the tool runs Python already */
    if (version == NULL || sscanf(version(), "%d.%d", &major, &minor) != 2) {
        snprintf(why, size, "agvfmu guard: the libpython in the process does not say its version");
        return 0;
    }
    if (home != NULL && home[0] != '\0') {
        snprintf(landmark, sizeof landmark, "%.*s/" AGV_PLATLIBDIR "/python%d.%d/os.py",
                 (int)strcspn(home, ":"), home, major, minor);
        if (access(landmark, R_OK) == 0) return 1;
        n = snprintf(why, size, "agvfmu guard: PYTHONHOME=%s holds no %s", home, landmark);
    } else {
        n = snprintf(why, size, "agvfmu guard: PYTHONHOME is not set (CPython would take the "
                     "standard library of the python3 on PATH)");
    }
    if (n >= 0 && (size_t)n < size)
        snprintf(why + n, size - (size_t)n, ", so Python %d.%d cannot start: set PYTHONHOME to "
                 "the prefix of that Python, the folder holding " AGV_PLATLIBDIR
                 "/python%d.%d/os.py (the FMU was built with PYTHONHOME=%s)", major, minor, major,
                 minor, AGV_PYTHON_HOME[0] != '\0' ? AGV_PYTHON_HOME : "/path/to/python/prefix");
    return 0;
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
    if (!load_libpython(why, size) || !python_can_start(why, size)) return 0;
    slash = strrchr(info.dli_fname, '/');
    snprintf(path, sizeof path, "%.*s%s", slash ? (int)(slash - info.dli_fname + 1) : 0,
             info.dli_fname, AGV_INNER_LIBRARY);
    inner.handle = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (inner.handle == NULL) {
        snprintf(why, size, "agvfmu guard: cannot load %s: %s", path, dlerror());
        return 0;
    }
#define AGV_RESOLVE(name)                                                                       \
    inner.name = (fmi2##name##TYPE *)dlsym(inner.handle, "fmi2" #name);                        \
    if (inner.name == NULL) {                                                                   \
        snprintf(why, size, "agvfmu guard: %s lacks fmi2" #name, path);                         \
        return 0;                                                                               \
    }
#define AGV_FORWARDED_RESOLVE(name, parameters, arguments) AGV_RESOLVE(name)
    AGV_WRITTEN_OUT(AGV_RESOLVE)
    AGV_FORWARDED(AGV_FORWARDED_RESOLVE)
#undef AGV_FORWARDED_RESOLVE
#undef AGV_RESOLVE
    return 1;
}

/* a message to the tool's logger, every '%' doubled: text whether the tool formats it or not */
static void pass_on(const fmi2CallbackFunctions *host, fmi2String instanceName, fmi2Status status,
                    fmi2String category, const char *message) {
    char text[8192];
    size_t n = 0;
    const char *m;
    if (host->logger == NULL) return;
    for (m = message != NULL ? message : ""; *m != '\0' && n + 2 < sizeof text; ++m) {
        if (*m == '%') text[n++] = '%';
        text[n++] = *m;
    }
    text[n] = '\0';
    host->logger(host->componentEnvironment, instanceName, status, category, text);
}

/* the slave's logger: pythonfmu passes the slave's text as the format, so it is passed as text */
static void guard_logger(fmi2ComponentEnvironment environment, fmi2String instanceName,
                         fmi2Status status, fmi2String category, fmi2String message, ...) {
    Guard *g = (Guard *)environment;
    if (status >= fmi2Error) g->error_logged = 1;
    if (g->host_logging || status != fmi2OK)
        pass_on(&g->host, instanceName, status, category, message);
}

/* the guard's own line to the tool, about a call it does not pass on */
static void guard_says(Guard *g, fmi2Status status, fmi2String category, const char *function,
                       const char *what) {
    char text[1024];
    snprintf(text, sizeof text, "agvfmu guard: %s %s", function, what);
    pass_on(&g->host, g->name, status, category, text);
}

/* whether a call may go to the slave: not on NULL, not after fmi2Fatal (said in the log) */
static int admitted(Guard *g, const char *function) {
    if (g == NULL) return 0;
    if (g->fatal) {
        guard_says(g, fmi2Fatal, "logStatusFatal", function,
                   "refused: the instance returned fmi2Fatal, after which FMI 2.0 allows no "
                   "call but fmi2FreeInstance");
        return 0;
    }
    g->error_logged = 0;
    return 1;
}

static fmi2Status verdict(Guard *g, fmi2Status status) {
    if (status == fmi2Fatal) g->fatal = 1;
    if (status < fmi2Error && g->error_logged) return fmi2Error;
    return status;
}

#define AGV_FORWARD(name, parameters, arguments)                                                \
    fmi2Status fmi2##name parameters {                                                          \
        Guard *g = (Guard *)c;                                                                  \
        fmi2Component slave;                                                                    \
        if (!admitted(g, "fmi2" #name)) return g == NULL ? fmi2Error : fmi2Fatal;               \
        slave = g->slave;                                                                       \
        return verdict(g, inner.name arguments);                                                \
    }
AGV_FORWARDED(AGV_FORWARD)
#undef AGV_FORWARD

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn) {
    char why[4608];
    Guard *g;
    if (!load_inner(why, sizeof why)) {
        if (functions != NULL) pass_on(functions, instanceName, fmi2Fatal, "logStatusFatal", why);
        return NULL;
    }
    g = (Guard *)calloc(1, sizeof *g);
    if (g == NULL) return NULL;
    g->name = strdup(instanceName != NULL ? instanceName : "");
    if (g->name == NULL) {
        free(g);
        return NULL;
    }
    if (functions != NULL) g->host = *functions;
    g->host_logging = loggingOn;
    g->forwarded = g->host;
    g->forwarded.logger = guard_logger;
    g->forwarded.componentEnvironment = g;
    g->slave = inner.Instantiate(instanceName, fmuType, fmuGUID, fmuResourceLocation,
                                 &g->forwarded, visible, fmi2True);
    if (g->slave == NULL) {
        free(g->name);
        free(g);
        return NULL;
    }
    return g;
}

void fmi2FreeInstance(fmi2Component c) {
    Guard *g = (Guard *)c;
    if (g == NULL) return;
    if (g->fatal) /* freeing pythonfmu's instance now corrupts the heap: it is left alone */
        guard_says(g, fmi2Warning, "logStatusWarning", "fmi2FreeInstance",
                   "frees only the guard: the instance returned fmi2Fatal and is left alone");
    else
        inner.FreeInstance(g->slave);
    free(g->name);
    free(g);
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    Guard *g = (Guard *)c;
    (void)nCategories;
    (void)categories;
    if (!admitted(g, "fmi2SetDebugLogging")) return g == NULL ? fmi2Error : fmi2Fatal;
    g->host_logging = loggingOn; /* the slave keeps logging; the guard filters */
    return fmi2OK;
}
