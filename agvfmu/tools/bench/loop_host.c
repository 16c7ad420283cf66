/*
 * A portable C co-simulation host, for the platform tests and for the benchmark of the
 * all-native loop (agvfmu.tools.bench.native): the same source is compiled for x86_64 Linux,
 * aarch64 Linux (run under qemu-user) and x86_64 Windows (run under Wine), for FMI 2.0
 * (default) or FMI 3.0 (-DHOST_FMI=3). It loads each FMU's binary as a tool does
 * (dlopen or LoadLibrary), instantiates with callbacks, initializes, runs a fixed-step loop,
 * terminates and frees. What the loop exchanges is read from a config, so one host serves a
 * single FMU replaying recorded inputs and a closed loop of several FMUs.
 *
 * Usage: platform_host CONFIG OUT.csv
 * CONFIG, one item a line (value references are looked up by name by the test):
 *   fmu NAME LIBRARY TOKEN RESOURCES       the binary, its GUID / instantiation token and its
 *                                          resources (FMI 2.0 a file URI, FMI 3.0 a path)
 *   real NAME VR VALUE | integer NAME VR VALUE | boolean NAME VR 0|1 | string NAME VR TEXT
 *                                          start values, set in initialization mode
 *   grid T0 H N                            N steps of H from T0 (N + 1 rows)
 *   timed                                  write the last row only, and print on stdout the
 *                                          wall time of one macro step (the loop's work at a
 *                                          communication point and every FMU's doStep) in ns,
 *                                          the mean over the N steps
 * and the work of each communication point, done in the order written:
 *   replay NAME FILE VR...                 set these Real inputs from the next row of FILE
 *                                          (comma-separated, one row per point)
 *   connect SRC DST COUNT VR... VR...      get COUNT Reals of SRC, set them on DST
 *   record NAME real VR... | record NAME boolean VR...
 *                                          append these values to the output row
 * after which every FMU steps (except after the last row). Each output row is the time and
 * the recorded values, as %.17g (booleans as 0/1).
 *
 * Exit status: 0 done, 2 a setup failure (load, symbol, instantiate), 3 a call that did not
 * return OK (the call, the FMU and the status on stderr).
 */
#ifndef _WIN32
#define _POSIX_C_SOURCE 200809L /* clock_gettime (in glibc's libc from 2.17 on) */
#endif
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#ifdef _WIN32
#include <windows.h>
typedef HMODULE Library;
#else
#include <dlfcn.h>
#include <time.h>
typedef void *Library;
#endif

#ifndef HOST_FMI
#define HOST_FMI 2
#endif
#if HOST_FMI == 2
#include "fmi2Functions.h"
#else
#include "fmi3Functions.h"
#endif

#define MAX_FMUS 8
#define MAX_OPS 32
#define MAX_REFS 32
#define MAX_COLUMNS 128

static void fail(const char *what, const char *detail) {
    fprintf(stderr, "host: %s%s%s\n", what, detail ? ": " : "", detail ? detail : "");
    exit(2);
}

static double now_ns(void) {
#ifdef _WIN32
    LARGE_INTEGER frequency, count;
    QueryPerformanceFrequency(&frequency);
    QueryPerformanceCounter(&count);
    return (double)count.QuadPart * 1e9 / (double)frequency.QuadPart;
#else
    struct timespec now;
    clock_gettime(CLOCK_MONOTONIC, &now);
    return (double)now.tv_sec * 1e9 + (double)now.tv_nsec;
#endif
}

static Library open_library(const char *path) {
#ifdef _WIN32
    Library library = LoadLibraryA(path);
    char why[64];
    if (library == NULL) {
        snprintf(why, sizeof why, "LoadLibrary error %lu", (unsigned long)GetLastError());
        fail(path, why);
    }
#else
    Library library = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (library == NULL) fail("dlopen", dlerror());
#endif
    return library;
}

typedef void (*AnyFunction)(void);

static AnyFunction library_symbol(Library library, const char *name) {
#ifdef _WIN32
    AnyFunction f = (AnyFunction)(void *)GetProcAddress(library, name);
#else
    AnyFunction f;
    void *p = dlsym(library, name);
    memcpy(&f, &p, sizeof f); /* a data pointer to a function pointer, without a cast warning */
#endif
    if (f == NULL) fail("missing symbol", name);
    return f;
}

typedef struct {
    char name[64], library_path[2048], token[256], resources[2048];
    Library library;
#if HOST_FMI == 2
    fmi2Component c;
    fmi2InstantiateTYPE *instantiate;
    fmi2FreeInstanceTYPE *free_instance;
    fmi2SetupExperimentTYPE *setup;
    fmi2EnterInitializationModeTYPE *enter_init;
    fmi2ExitInitializationModeTYPE *exit_init;
    fmi2TerminateTYPE *terminate;
    fmi2SetRealTYPE *set_real;
    fmi2GetRealTYPE *get_real;
    fmi2SetIntegerTYPE *set_integer;
    fmi2SetBooleanTYPE *set_boolean;
    fmi2SetStringTYPE *set_string;
    fmi2GetBooleanTYPE *get_boolean;
    fmi2DoStepTYPE *do_step;
#else
    fmi3Instance c;
    fmi3InstantiateCoSimulationTYPE *instantiate;
    fmi3FreeInstanceTYPE *free_instance;
    fmi3EnterInitializationModeTYPE *enter_init;
    fmi3ExitInitializationModeTYPE *exit_init;
    fmi3TerminateTYPE *terminate;
    fmi3SetFloat64TYPE *set_real;
    fmi3GetFloat64TYPE *get_real;
    fmi3SetInt32TYPE *set_integer;
    fmi3SetBooleanTYPE *set_boolean;
    fmi3SetStringTYPE *set_string;
    fmi3GetBooleanTYPE *get_boolean;
    fmi3DoStepTYPE *do_step;
#endif
} Fmu;

enum { OP_REPLAY, OP_CONNECT, OP_RECORD_REAL, OP_RECORD_BOOLEAN };

typedef struct {
    int kind, fmu, target; /* target: the destination FMU of a connect */
    unsigned vr[MAX_REFS], target_vr[MAX_REFS];
    size_t n;
    FILE *rows; /* a replay's input file */
} Op;

static Fmu fmus[MAX_FMUS];
static int fmu_count;
static Op ops[MAX_OPS];
static int op_count;

#include "host_log.h"

static void check(int status, const char *call, const Fmu *f) {
    if (status != 0) {
        fprintf(stderr, "host: %s on %s returned status %d\n", call, f->name, status);
        exit(3);
    }
}

#define RESOLVE(field, type, name) f->field = (type *)library_symbol(f->library, name)

static void load(Fmu *f) {
    f->library = open_library(f->library_path);
#if HOST_FMI == 2
    RESOLVE(instantiate, fmi2InstantiateTYPE, "fmi2Instantiate");
    RESOLVE(free_instance, fmi2FreeInstanceTYPE, "fmi2FreeInstance");
    RESOLVE(setup, fmi2SetupExperimentTYPE, "fmi2SetupExperiment");
    RESOLVE(enter_init, fmi2EnterInitializationModeTYPE, "fmi2EnterInitializationMode");
    RESOLVE(exit_init, fmi2ExitInitializationModeTYPE, "fmi2ExitInitializationMode");
    RESOLVE(terminate, fmi2TerminateTYPE, "fmi2Terminate");
    RESOLVE(set_real, fmi2SetRealTYPE, "fmi2SetReal");
    RESOLVE(get_real, fmi2GetRealTYPE, "fmi2GetReal");
    RESOLVE(set_integer, fmi2SetIntegerTYPE, "fmi2SetInteger");
    RESOLVE(set_boolean, fmi2SetBooleanTYPE, "fmi2SetBoolean");
    RESOLVE(set_string, fmi2SetStringTYPE, "fmi2SetString");
    RESOLVE(get_boolean, fmi2GetBooleanTYPE, "fmi2GetBoolean");
    RESOLVE(do_step, fmi2DoStepTYPE, "fmi2DoStep");
    f->c = f->instantiate(f->name, fmi2CoSimulation, f->token, f->resources, &CALLBACKS, fmi2False,
                          fmi2False);
#else
    RESOLVE(instantiate, fmi3InstantiateCoSimulationTYPE, "fmi3InstantiateCoSimulation");
    RESOLVE(free_instance, fmi3FreeInstanceTYPE, "fmi3FreeInstance");
    RESOLVE(enter_init, fmi3EnterInitializationModeTYPE, "fmi3EnterInitializationMode");
    RESOLVE(exit_init, fmi3ExitInitializationModeTYPE, "fmi3ExitInitializationMode");
    RESOLVE(terminate, fmi3TerminateTYPE, "fmi3Terminate");
    RESOLVE(set_real, fmi3SetFloat64TYPE, "fmi3SetFloat64");
    RESOLVE(get_real, fmi3GetFloat64TYPE, "fmi3GetFloat64");
    RESOLVE(set_integer, fmi3SetInt32TYPE, "fmi3SetInt32");
    RESOLVE(set_boolean, fmi3SetBooleanTYPE, "fmi3SetBoolean");
    RESOLVE(set_string, fmi3SetStringTYPE, "fmi3SetString");
    RESOLVE(get_boolean, fmi3GetBooleanTYPE, "fmi3GetBoolean");
    RESOLVE(do_step, fmi3DoStepTYPE, "fmi3DoStep");
    f->c = f->instantiate(f->name, f->token, f->resources, fmi3False, fmi3False, fmi3False, fmi3False,
                          NULL, 0, f->name, log_message, NULL);
#endif
    if (f->c == NULL) fail("instantiation failed", f->name);
}

static int fmu_named(const char *name) {
    for (int i = 0; i < fmu_count; ++i)
        if (strcmp(fmus[i].name, name) == 0) return i;
    fail("unknown FMU", name);
    return -1;
}

/* the value references after position `p` of a line, up to `limit` */
static size_t read_refs(const char *p, unsigned *vr, size_t limit) {
    size_t n = 0;
    char *end;
    for (unsigned long v = strtoul(p, &end, 10); end != p && n < limit; v = strtoul(p, &end, 10)) {
        vr[n++] = (unsigned)v;
        p = end;
    }
    return n;
}

static void set_start(const char *line) {
    char kind[16], name[64];
    unsigned vr;
    int consumed = 0;
    if (sscanf(line, "%15s %63s %u %n", kind, name, &vr, &consumed) != 3) fail("bad line", line);
    Fmu *f = &fmus[fmu_named(name)];
    const char *value = line + consumed;
#if HOST_FMI == 2
    fmi2ValueReference v = vr;
    if (strcmp(kind, "real") == 0) {
        fmi2Real x = strtod(value, NULL);
        check(f->set_real(f->c, &v, 1, &x), "fmi2SetReal", f);
    } else if (strcmp(kind, "integer") == 0) {
        fmi2Integer x = (fmi2Integer)strtol(value, NULL, 10);
        check(f->set_integer(f->c, &v, 1, &x), "fmi2SetInteger", f);
    } else if (strcmp(kind, "boolean") == 0) {
        fmi2Boolean x = strtol(value, NULL, 10) != 0;
        check(f->set_boolean(f->c, &v, 1, &x), "fmi2SetBoolean", f);
    } else {
        char text[4096];
        fmi2String s = text;
        snprintf(text, sizeof text, "%s", value);
        text[strcspn(text, "\r\n")] = '\0';
        check(f->set_string(f->c, &v, 1, &s), "fmi2SetString", f);
    }
#else
    fmi3ValueReference v = vr;
    if (strcmp(kind, "real") == 0) {
        fmi3Float64 x = strtod(value, NULL);
        check(f->set_real(f->c, &v, 1, &x, 1), "fmi3SetFloat64", f);
    } else if (strcmp(kind, "integer") == 0) {
        fmi3Int32 x = (fmi3Int32)strtol(value, NULL, 10);
        check(f->set_integer(f->c, &v, 1, &x, 1), "fmi3SetInt32", f);
    } else if (strcmp(kind, "boolean") == 0) {
        fmi3Boolean x = strtol(value, NULL, 10) != 0;
        check(f->set_boolean(f->c, &v, 1, &x, 1), "fmi3SetBoolean", f);
    } else {
        char text[4096];
        fmi3String s = text;
        snprintf(text, sizeof text, "%s", value);
        text[strcspn(text, "\r\n")] = '\0';
        check(f->set_string(f->c, &v, 1, &s, 1), "fmi3SetString", f);
    }
#endif
}

static void add_op(const char *line) {
    char name[64], other[64], file[2048], kind[16];
    int consumed = 0;
    Op *op;
    if (op_count == MAX_OPS) fail("too many operations", line);
    op = &ops[op_count++];
    memset(op, 0, sizeof *op);
    if (sscanf(line, "replay %63s %2047s %n", name, file, &consumed) == 2) {
        op->kind = OP_REPLAY;
        op->fmu = fmu_named(name);
        op->rows = fopen(file, "r");
        if (op->rows == NULL) fail("cannot open the replay file", file);
        op->n = read_refs(line + consumed, op->vr, MAX_REFS);
    } else if (sscanf(line, "connect %63s %63s %zu %n", name, other, &op->n, &consumed) == 3) {
        unsigned all[2 * MAX_REFS];
        op->kind = OP_CONNECT;
        op->fmu = fmu_named(name);
        op->target = fmu_named(other);
        if (op->n > MAX_REFS || read_refs(line + consumed, all, 2 * op->n) != 2 * op->n)
            fail("bad connect", line);
        memcpy(op->vr, all, op->n * sizeof *all);
        memcpy(op->target_vr, all + op->n, op->n * sizeof *all);
    } else if (sscanf(line, "record %63s %15s %n", name, kind, &consumed) == 2) {
        op->kind = strcmp(kind, "boolean") == 0 ? OP_RECORD_BOOLEAN : OP_RECORD_REAL;
        op->fmu = fmu_named(name);
        op->n = read_refs(line + consumed, op->vr, MAX_REFS);
    } else {
        fail("bad line", line);
    }
    if (op->n == 0) fail("no value references", line);
}

/* one communication point's work; the recorded values are appended to row[*columns] */
static void run_ops(double *row, size_t *columns, int *is_boolean) {
    for (int i = 0; i < op_count; ++i) {
        Op *op = &ops[i];
        Fmu *f = &fmus[op->fmu];
        double values[MAX_REFS];
        char line[8192], *p = line, *end;
#if HOST_FMI == 2
        fmi2Boolean flags[MAX_REFS];
        const fmi2ValueReference *vr = op->vr, *target_vr = op->target_vr;
#define GET_REAL(fmu, refs, out) check((fmu)->get_real((fmu)->c, refs, op->n, out), "fmi2GetReal", fmu)
#define SET_REAL(fmu, refs, in) check((fmu)->set_real((fmu)->c, refs, op->n, in), "fmi2SetReal", fmu)
#define GET_BOOLEAN(fmu, refs, out) \
    check((fmu)->get_boolean((fmu)->c, refs, op->n, out), "fmi2GetBoolean", fmu)
#else
        fmi3Boolean flags[MAX_REFS];
        const fmi3ValueReference *vr = op->vr, *target_vr = op->target_vr;
#define GET_REAL(fmu, refs, out) \
    check((fmu)->get_real((fmu)->c, refs, op->n, out, op->n), "fmi3GetFloat64", fmu)
#define SET_REAL(fmu, refs, in) \
    check((fmu)->set_real((fmu)->c, refs, op->n, in, op->n), "fmi3SetFloat64", fmu)
#define GET_BOOLEAN(fmu, refs, out) \
    check((fmu)->get_boolean((fmu)->c, refs, op->n, out, op->n), "fmi3GetBoolean", fmu)
#endif
        switch (op->kind) {
        case OP_REPLAY:
            if (fgets(line, sizeof line, op->rows) == NULL) fail("the replay file ends early", f->name);
            for (size_t k = 0; k < op->n; ++k) {
                values[k] = strtod(p, &end);
                if (end == p) fail("a replay row is short", f->name);
                p = *end == ',' ? end + 1 : end;
            }
            SET_REAL(f, vr, values);
            break;
        case OP_CONNECT:
            GET_REAL(f, vr, values);
            SET_REAL(&fmus[op->target], target_vr, values);
            break;
        case OP_RECORD_REAL:
            GET_REAL(f, vr, values);
            for (size_t k = 0; k < op->n && *columns < MAX_COLUMNS; ++k) {
                is_boolean[*columns] = 0;
                row[(*columns)++] = values[k];
            }
            break;
        default:
            GET_BOOLEAN(f, vr, flags);
            for (size_t k = 0; k < op->n && *columns < MAX_COLUMNS; ++k) {
                is_boolean[*columns] = 1;
                row[(*columns)++] = flags[k] ? 1.0 : 0.0;
            }
            break;
        }
#undef GET_REAL
#undef SET_REAL
#undef GET_BOOLEAN
    }
}

int main(int argc, char **argv) {
    char line[8192];
    double t0 = 0.0, h = 0.0, row[MAX_COLUMNS];
    int is_boolean[MAX_COLUMNS];
    long n = -1;
    int timed = 0;
    double started;
    FILE *config, *out;
    if (argc != 3) fail("usage", "platform_host CONFIG OUT.csv");
    config = fopen(argv[1], "r");
    if (config == NULL) fail("cannot open the config", argv[1]);
    while (fgets(line, sizeof line, config)) { /* the FMUs first, in the order written */
        Fmu *f = &fmus[fmu_count];
        if (strncmp(line, "fmu ", 4) != 0) continue;
        if (fmu_count == MAX_FMUS) fail("too many FMUs", line);
        if (sscanf(line, "fmu %63s %2047s %255s %2047s", f->name, f->library_path, f->token,
                   f->resources) != 4)
            fail("bad line", line);
        ++fmu_count;
        load(f);
    }
    if (fmu_count == 0) fail("no FMU in the config", argv[1]);
    rewind(config);
    while (fgets(line, sizeof line, config)) /* the grid, before initialization */
        if (sscanf(line, "grid %lf %lf %ld", &t0, &h, &n) == 3) break;
    if (n < 0 || !(h > 0.0)) fail("no grid in the config", argv[1]);
    for (int i = 0; i < fmu_count; ++i) {
        Fmu *f = &fmus[i];
#if HOST_FMI == 2
        check(f->setup(f->c, fmi2False, 0.0, t0, fmi2False, 0.0), "fmi2SetupExperiment", f);
        check(f->enter_init(f->c), "fmi2EnterInitializationMode", f);
#else
        check(f->enter_init(f->c, fmi3False, 0.0, t0, fmi3False, 0.0), "fmi3EnterInitializationMode", f);
#endif
    }
    rewind(config);
    while (fgets(line, sizeof line, config)) {
        if (strncmp(line, "real ", 5) == 0 || strncmp(line, "integer ", 8) == 0 ||
            strncmp(line, "boolean ", 8) == 0 || strncmp(line, "string ", 7) == 0)
            set_start(line);
        else if (strncmp(line, "replay ", 7) == 0 || strncmp(line, "connect ", 8) == 0 ||
                 strncmp(line, "record ", 7) == 0)
            add_op(line);
        else if (strncmp(line, "timed", 5) == 0)
            timed = 1;
    }
    fclose(config);
    for (int i = 0; i < fmu_count; ++i) check(fmus[i].exit_init(fmus[i].c), "ExitInitializationMode", &fmus[i]);

    out = fopen(argv[2], "w");
    if (out == NULL) fail("cannot write", argv[2]);
    started = now_ns();
    for (long k = 0; k <= n; ++k) {
        double t = t0 + (double)k * h;
        size_t columns = 0;
        run_ops(row, &columns, is_boolean);
        if (!timed || k == n) { /* timed: the values are got all the same, only not written */
            fprintf(out, "%.17g", t);
            for (size_t j = 0; j < columns; ++j) {
                if (is_boolean[j]) fprintf(out, ",%d", (int)row[j]);
                else fprintf(out, ",%.17g", row[j]);
            }
            fputc('\n', out);
        }
        if (k == n) break;
        for (int i = 0; i < fmu_count; ++i) {
            Fmu *f = &fmus[i];
#if HOST_FMI == 2
            check(f->do_step(f->c, t, h, fmi2True), "fmi2DoStep", f);
#else
            fmi3Boolean event = fmi3False, terminate = fmi3False, early = fmi3False;
            fmi3Float64 reached = t;
            check(f->do_step(f->c, t, h, fmi3True, &event, &terminate, &early, &reached), "fmi3DoStep", f);
#endif
        }
    }
    if (timed) printf("%.3f\n", n > 0 ? (now_ns() - started) / (double)n : 0.0);
    fclose(out);
    for (int i = 0; i < fmu_count; ++i) {
        check(fmus[i].terminate(fmus[i].c), "Terminate", &fmus[i]);
        fmus[i].free_instance(fmus[i].c);
    }
    return 0;
}
