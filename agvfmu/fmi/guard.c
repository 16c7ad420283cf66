/*
 * agvfmu status guard: the binary of each agvfmu FMU (linux64 and win64).
 *
 * pythonfmu's binary can only report a Python failure as fmi2Fatal, and freeing an instance
 * after that corrupts the heap. The agvfmu slaves therefore never raise: they log what went
 * wrong (with status error or discard) and return. This guard sits between the importing tool
 * and pythonfmu's binary (shipped beside it, loaded here with dlopen or LoadLibrary), forwards every FMI 2.0
 * co-simulation call, and
 *
 *   - returns fmi2Error for a call during which the slave logged an error, so an invalid
 *     parameter at fmi2ExitInitializationMode or a refused fmi2DoStep is an fmi2Error with
 *     its reason in the log, as FMI 2.0 describes;
 *   - passes log messages on to the tool's logger with every '%' doubled, so a tool that
 *     formats them (as FMI 2.0 says) prints them literally and one that does not (fmpy)
 *     still gets the text; with logging off, only messages whose status is not fmi2OK;
 *   - keeps FMI 2.0's error state: after a call returned fmi2Error, only getting values,
 *     fmi2SetFMUstate, fmi2Reset and fmi2FreeInstance (and the FMU-state functions) reach the
 *     slave; any other call returns fmi2Error with a log line, until fmi2Reset or a restored
 *     FMU state (as the native FMUs and the Reference FMUs do);
 *   - keeps the stop time of fmi2SetupExperiment (pythonfmu passes the slave the start time
 *     only) and refuses a step past it with fmi2Error, as FMI 2.0 asks;
 *   - after an fmi2Fatal makes no further call into the slave (FMI 2.0 allows none): every
 *     later call returns fmi2Fatal with a log line, and fmi2FreeInstance frees only the
 *     guard's own memory;
 *   - loads libpython into the process when the tool has not, and, when Python is not yet
 *     initialized in the process, lets pythonfmu initialize it only if the standard library
 *     is where CPython will look (CPython aborts the whole process when it cannot find it);
 *     otherwise fmi2Instantiate returns NULL with a log line that says what to set.
 *
 * Where libpython comes from (the FMU holds no path of the machine it was built on):
 *   Linux:   AGVFMU_LIBPYTHON, else $PYTHONHOME/<platlibdir>/AGV_LIBPYTHON_NAME, else
 *            AGV_LIBPYTHON_NAME through the dynamic loader (LD_LIBRARY_PATH, ld.so.cache);
 *            PYTHONHOME is required (see python_can_start).
 *   Windows: AGVFMU_LIBPYTHON, else %PYTHONHOME%\python3.dll, else python3.dll through the
 *            DLL search path (the tool's folder, PATH); pythonfmu's DLL imports python3.dll,
 *            the stable-ABI library that forwards to python3X.dll. Without PYTHONHOME, CPython
 *            takes its standard library from beside python3X.dll, which the guard checks.
 *
 * Compiled by agvfmu.fmi.build (agvfmu.fmi.toolchain, zig cc: glibc 2.17 for linux64, MinGW
 * for win64) with -DAGV_INNER_LIBRARY="<model>_pythonfmu.so|.dll",
 * -DAGV_LIBPYTHON_NAME="libpython3.X.so.1.0" and -DAGV_PLATLIBDIR="<sys.platlibdir>".
 */
#ifdef _WIN32
#include <windows.h>
#else
#define _GNU_SOURCE
#include <dlfcn.h>
#include <unistd.h>
#endif
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#ifndef AGV_INNER_LIBRARY
#error "AGV_INNER_LIBRARY must name pythonfmu's binary"
#endif
#ifndef AGV_LIBPYTHON_NAME
#define AGV_LIBPYTHON_NAME "libpython3.so"
#endif
#ifndef AGV_PLATLIBDIR
#define AGV_PLATLIBDIR "lib" /* sys.platlibdir: "lib64" on some distributions */
#endif

/* the dynamic loader, the same calls on Linux (dlfcn) and Windows (kernel32) */
#ifdef _WIN32
#define AGV_SEPARATOR '\\'
#define AGV_LIBPYTHON_DEFAULT "python3.dll"
#define AGV_PRELOAD_HINT "put python3.dll's folder on PATH"
typedef HMODULE Library;
static char loader_message[128];
static Library library_open(const char *path, int global) {
    /* the library's own folder is searched for what it imports (pythonfmu: MSVCP140.dll) */
    Library library = LoadLibraryExA(path, NULL, LOAD_WITH_ALTERED_SEARCH_PATH);
    (void)global; /* a DLL's exports are always found by name through its handle */
    if (library == NULL)
        snprintf(loader_message, sizeof loader_message, "LoadLibrary error %lu",
                 (unsigned long)GetLastError());
    return library;
}
static void *library_symbol(Library library, const char *name) {
    FARPROC f = GetProcAddress(library, name);
    void *p;
    memcpy(&p, &f, sizeof p);
    return p;
}
static const char *library_error(void) { return loader_message; }
/* a symbol of the Python already in the process (python3.dll loaded by the tool or by us) */
static void *python_symbol(const char *name) {
    Library python = GetModuleHandleA("python3.dll");
    return python != NULL ? library_symbol(python, name) : NULL;
}
/* the file the guard itself was loaded from */
static int own_path(char *path, size_t size) {
    HMODULE self = NULL;
    DWORD n;
    if (!GetModuleHandleExA(GET_MODULE_HANDLE_EX_FLAG_FROM_ADDRESS |
                                GET_MODULE_HANDLE_EX_FLAG_UNCHANGED_REFCOUNT,
                            (LPCSTR)(void *)&own_path, &self))
        return 0;
    n = GetModuleFileNameA(self, path, (DWORD)size);
    return n > 0 && n < size;
}
#else
#define AGV_SEPARATOR '/'
#define AGV_LIBPYTHON_DEFAULT AGV_LIBPYTHON_NAME
#define AGV_PRELOAD_HINT "LD_PRELOAD it"
typedef void *Library;
static Library library_open(const char *path, int global) {
    return dlopen(path, RTLD_NOW | (global ? RTLD_GLOBAL : RTLD_LOCAL));
}
static void *library_symbol(Library library, const char *name) { return dlsym(library, name); }
static const char *library_error(void) {
    const char *message = dlerror();
    return message != NULL ? message : "";
}
static void *python_symbol(const char *name) { return dlsym(RTLD_DEFAULT, name); }
static int own_path(char *path, size_t size) {
    Dl_info info;
    if (dladdr((void *)&own_path, &info) == 0 || info.dli_fname == NULL) return 0;
    return snprintf(path, size, "%s", info.dli_fname) < (int)size;
}
#endif

static int readable(const char *path) {
    FILE *file = fopen(path, "rb");
    if (file == NULL) return 0;
    fclose(file);
    return 1;
}

/*
 * The calls forwarded as they are: X(name, parameters, arguments) defines fmi2<name> with
 * these parameters (checked by the compiler against fmi2Functions.h) and passes the
 * arguments to pythonfmu's function of that name (checked against its TYPE), with the slave
 * in place of the guard. The calls that do something else are written out below.
 */
#define AGV_FORWARDED(X)                                                                        \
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
#define AGV_WRITTEN_OUT(X) X(Instantiate) X(FreeInstance) X(SetupExperiment) X(DoStep)

static struct {
#define AGV_POINTER(name) fmi2##name##TYPE *name;
#define AGV_FORWARDED_POINTER(name, parameters, arguments) AGV_POINTER(name)
    AGV_WRITTEN_OUT(AGV_POINTER)
    AGV_FORWARDED(AGV_FORWARDED_POINTER)
#undef AGV_FORWARDED_POINTER
#undef AGV_POINTER
    Library handle;
} inner;

typedef struct {
    fmi2Component slave;
    char *name;                      /* the instance name (a copy), for the guard's own lines */
    fmi2CallbackFunctions host;      /* the tool's callbacks, as given */
    fmi2CallbackFunctions forwarded; /* what the slave gets: our logger, our environment */
    fmi2Boolean host_logging;
    int error_logged;
    int error; /* the FMI error state: entered by any fmi2Error, left by fmi2Reset or a set FMU state */
    int fatal;
    int stop_defined;
    fmi2Real stop_time;
} Guard;

/* the calls FMI 2.0 allows in its error state (and the native FMUs, and the Reference FMUs) */
static const char *const ALLOWED_IN_ERROR[] = {
    "fmi2GetReal", "fmi2GetInteger", "fmi2GetBoolean", "fmi2GetString", "fmi2SetFMUstate",
    "fmi2FreeFMUstate", "fmi2SerializedFMUstateSize", "fmi2SerializeFMUstate",
    "fmi2DeSerializeFMUstate", "fmi2Reset", "fmi2GetStatus", "fmi2GetRealStatus",
    "fmi2GetIntegerStatus", "fmi2GetBooleanStatus", "fmi2GetStringStatus"};

#ifndef _WIN32
/* unloading the guard unloads pythonfmu's binary too, as if the tool had loaded it alone (on
 * Windows FreeLibrary may not be called while a DLL is being unloaded: it stays loaded) */
__attribute__((destructor)) static void unload_inner(void) {
    if (inner.handle != NULL) dlclose(inner.handle);
    inner.handle = NULL;
}
#endif

/* libpython in the process (loaded here if the tool has not); 0 with the reason if not */
static int load_libpython(char *why, size_t size) {
    const char *path = getenv("AGVFMU_LIBPYTHON");
    const char *home = getenv("PYTHONHOME");
    const char *source = "AGVFMU_LIBPYTHON";
    char beside_home[4096];
    if (python_symbol("Py_IsInitialized") != NULL) return 1; /* the tool has it */
    if (path == NULL || path[0] == '\0') {
        path = AGV_LIBPYTHON_DEFAULT;
        source = "the dynamic loader's search path";
        if (home != NULL && home[0] != '\0') {
#ifdef _WIN32
            snprintf(beside_home, sizeof beside_home, "%.*s\\python3.dll", (int)strcspn(home, ";"), home);
#else
            snprintf(beside_home, sizeof beside_home, "%.*s/" AGV_PLATLIBDIR "/" AGV_LIBPYTHON_NAME,
                     (int)strcspn(home, ":"), home);
#endif
            if (readable(beside_home)) {
                path = beside_home;
                source = "PYTHONHOME";
            }
        }
    }
    if (library_open(path, 1) == NULL || python_symbol("Py_IsInitialized") == NULL) {
        snprintf(why, size, "agvfmu guard: cannot load libpython %s (%s): %s; set "
#ifdef _WIN32
                 "AGVFMU_LIBPYTHON=C:\\path\\to\\python3.dll, or PYTHONHOME to the folder holding "
                 "python3.dll"
#else
                 "AGVFMU_LIBPYTHON=/path/to/" AGV_LIBPYTHON_NAME ", or PYTHONHOME to the prefix "
                 "holding " AGV_PLATLIBDIR "/" AGV_LIBPYTHON_NAME
#endif
                 " (or " AGV_PRELOAD_HINT ")", path, source, library_error());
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
    int (*initialized)(void) = (int (*)(void))python_symbol("Py_IsInitialized");
    const char *(*version)(void) = (const char *(*)(void))python_symbol("Py_GetVersion");
    const char *home = getenv("PYTHONHOME");
    char landmark[4096];
    int major = 0, minor = 0, n;
    if (initialized != NULL && initialized()) return 1; /* the tool runs Python already */
    if (version == NULL || sscanf(version(), "%d.%d", &major, &minor) != 2) {
        snprintf(why, size, "agvfmu guard: the libpython in the process does not say its version");
        return 0;
    }
#ifdef _WIN32
    if (home != NULL && home[0] != '\0') {
        snprintf(landmark, sizeof landmark, "%.*s\\Lib\\os.py", (int)strcspn(home, ";"), home);
        if (readable(landmark)) return 1;
        n = snprintf(why, size, "agvfmu guard: PYTHONHOME=%s holds no %s", home, landmark);
    } else { /* CPython's home is then the folder of python3X.dll */
        char dll[64];
        HMODULE python;
        DWORD length = 0;
        snprintf(dll, sizeof dll, "python%d%d.dll", major, minor);
        python = GetModuleHandleA(dll);
        if (python != NULL) length = GetModuleFileNameA(python, landmark, (DWORD)sizeof landmark - 16);
        if (length > 0 && length < sizeof landmark - 16) {
            char *slash = strrchr(landmark, '\\');
            snprintf(slash != NULL ? slash + 1 : landmark, 16, "Lib\\os.py");
            if (readable(landmark)) return 1;
            n = snprintf(why, size, "agvfmu guard: PYTHONHOME is not set and there is no %s beside %s",
                         landmark, dll);
        } else {
            n = snprintf(why, size, "agvfmu guard: PYTHONHOME is not set and %s is not loaded", dll);
        }
    }
    if (n >= 0 && (size_t)n < size)
        snprintf(why + n, size - (size_t)n, ", so Python %d.%d cannot start: set PYTHONHOME to "
                 "the folder of that Python holding Lib\\os.py", major, minor);
#else
    if (home != NULL && home[0] != '\0') {
        snprintf(landmark, sizeof landmark, "%.*s/" AGV_PLATLIBDIR "/python%d.%d/os.py",
                 (int)strcspn(home, ":"), home, major, minor);
        if (readable(landmark)) return 1;
        n = snprintf(why, size, "agvfmu guard: PYTHONHOME=%s holds no %s", home, landmark);
    } else {
        n = snprintf(why, size, "agvfmu guard: PYTHONHOME is not set (CPython would take the "
                     "standard library of the python3 on PATH)");
    }
    if (n >= 0 && (size_t)n < size)
        snprintf(why + n, size - (size_t)n, ", so Python %d.%d cannot start: set PYTHONHOME to "
                 "the prefix of that Python, the folder holding " AGV_PLATLIBDIR
                 "/python%d.%d/os.py", major, minor, major, minor);
#endif
    return 0;
}

static int load_inner(char *why, size_t size) {
    char path[4096], self[4096];
    const char *slash;
    if (inner.handle != NULL) return 1;
    if (!own_path(self, sizeof self)) {
        snprintf(why, size, "agvfmu guard: cannot find its own location");
        return 0;
    }
    if (!load_libpython(why, size) || !python_can_start(why, size)) return 0;
    slash = strrchr(self, AGV_SEPARATOR);
    snprintf(path, sizeof path, "%.*s%s", slash ? (int)(slash - self + 1) : 0, self, AGV_INNER_LIBRARY);
    inner.handle = library_open(path, 0); /* its symbols stay its own */
    if (inner.handle == NULL) {
        snprintf(why, size, "agvfmu guard: cannot load %s: %s", path, library_error());
        return 0;
    }
#define AGV_RESOLVE(name)                                                                       \
    inner.name = (fmi2##name##TYPE *)library_symbol(inner.handle, "fmi2" #name);                \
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

/* strdup, which C99 does not have */
static char *copy_text(const char *text) {
    size_t length = strlen(text) + 1;
    char *copy = (char *)malloc(length);
    if (copy != NULL) memcpy(copy, text, length);
    return copy;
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
static int allowed_in_error(const char *function) {
    for (size_t i = 0; i < sizeof ALLOWED_IN_ERROR / sizeof ALLOWED_IN_ERROR[0]; ++i)
        if (strcmp(function, ALLOWED_IN_ERROR[i]) == 0) return 1;
    return 0;
}

/* whether a call may go to the slave: not on NULL, not after fmi2Fatal, in the error state only
 * what FMI allows there (each refusal said in the log); the status to return otherwise */
static fmi2Status admitted(Guard *g, const char *function) {
    if (g == NULL) return fmi2Error;
    if (g->fatal) {
        guard_says(g, fmi2Fatal, "logStatusFatal", function,
                   "refused: the instance returned fmi2Fatal, after which FMI 2.0 allows no "
                   "call but fmi2FreeInstance");
        return fmi2Fatal;
    }
    if (g->error && !allowed_in_error(function)) {
        guard_says(g, fmi2Error, "logStatusError", function,
                   "refused: the instance is in the error state (an earlier call returned "
                   "fmi2Error); FMI 2.0 allows only getting values, fmi2SetFMUstate, fmi2Reset "
                   "and fmi2FreeInstance there");
        return fmi2Error;
    }
    g->error_logged = 0;
    return fmi2OK;
}

static fmi2Status verdict(Guard *g, const char *function, fmi2Status status) {
    if (status == fmi2Fatal) g->fatal = 1;
    if (status < fmi2Error && g->error_logged) status = fmi2Error;
    if (status == fmi2Error)
        g->error = 1;
    else if (status == fmi2OK && strcmp(function, "fmi2SetFMUstate") == 0)
        g->error = 0;
    else if (status == fmi2OK && strcmp(function, "fmi2Reset") == 0)
        g->error = g->stop_defined = 0; /* back to the instantiated state */
    return status;
}

#define AGV_FORWARD(name, parameters, arguments)                                                \
    fmi2Status fmi2##name parameters {                                                          \
        Guard *g = (Guard *)c;                                                                  \
        fmi2Component slave;                                                                    \
        fmi2Status admission = admitted(g, "fmi2" #name);                                       \
        if (admission != fmi2OK) return admission;                                              \
        slave = g->slave;                                                                       \
        return verdict(g, "fmi2" #name, inner.name arguments);                                  \
    }
AGV_FORWARDED(AGV_FORWARD)
#undef AGV_FORWARD

/* pythonfmu passes the slave the start time only: the guard keeps the stop time */
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    Guard *g = (Guard *)c;
    fmi2Status admission = admitted(g, "fmi2SetupExperiment");
    if (admission != fmi2OK) return admission;
    g->stop_defined = stopTimeDefined != fmi2False;
    g->stop_time = stopTime;
    return verdict(g, "fmi2SetupExperiment", inner.SetupExperiment(g->slave, toleranceDefined, tolerance,
                                                                  startTime, stopTimeDefined, stopTime));
}

/* a step past a defined stop time is an error (FMI 2.0, fmi2SetupExperiment) */
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentCommunicationPoint) {
    Guard *g = (Guard *)c;
    fmi2Real end = currentCommunicationPoint + communicationStepSize;
    fmi2Real scale = g != NULL && (g->stop_time > 1.0 || g->stop_time < -1.0) ? g->stop_time : 1.0;
    fmi2Status admission = admitted(g, "fmi2DoStep");
    if (admission != fmi2OK) return admission;
    if (g->stop_defined && end > g->stop_time + 1e-10 * (scale < 0.0 ? -scale : scale) &&
        communicationStepSize > 0.0) {
        char text[256];
        snprintf(text, sizeof text, "refused: a step from t = %.17g s to %.17g s goes past the stop time "
                 "%.17g s set in fmi2SetupExperiment", currentCommunicationPoint, end, g->stop_time);
        guard_says(g, fmi2Error, "logStatusError", "fmi2DoStep", text);
        g->error = 1;
        return fmi2Error;
    }
    return verdict(g, "fmi2DoStep", inner.DoStep(g->slave, currentCommunicationPoint, communicationStepSize,
                                                noSetFMUStatePriorToCurrentCommunicationPoint));
}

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
    g->name = copy_text(instanceName != NULL ? instanceName : "");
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
    if (g == NULL) return fmi2Error;
    if (g->fatal) return admitted(g, "fmi2SetDebugLogging");
    g->host_logging = loggingOn; /* the slave keeps logging; the guard filters */
    return fmi2OK;
}
