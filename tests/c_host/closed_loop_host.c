/*
 * A C co-simulation host, as a Modelica or Simulink-style tool loads FMUs: dlopen of each
 * FMU's binary, fmi2Instantiate with callbacks, initialization, an fmi2DoStep loop,
 * fmi2Terminate and fmi2FreeInstance. It runs the closed loop AGVReference -> AGVTracker ->
 * AGVPlant with the same exchange order as agvfmu.sim.cosim and writes the rows as CSV.
 *
 * Usage: closed_loop_host CONFIG OUT.csv
 * CONFIG (written by the test, value references looked up by name from the descriptions):
 *   fmu KIND DIR MODEL_IDENTIFIER GUID        KIND: reference | tracker | plant
 *   real KIND VR VALUE | integer KIND VR VALUE | string KIND VR VALUE
 *   grid T0 H N
 *   refs NAME VR...                           ref_out pose_out tracker_in tracker_out
 *                                             saturated wheels_in
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

typedef struct {
    char dir[2048], id[256], guid[256];
    void *lib;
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
    fmi2SetStringTYPE *set_string;
    fmi2GetBooleanTYPE *get_boolean;
    fmi2DoStepTYPE *do_step;
} Fmu;

enum { REFERENCE, TRACKER, PLANT, KINDS };
static const char *KIND_NAMES[KINDS] = {"reference", "tracker", "plant"};

#define HOST_FMI 2
#include "../../agvfmu/tools/bench/host_log.h"

static void fail(const char *what) {
    fprintf(stderr, "host: %s\n", what);
    exit(2);
}

static void *symbol(Fmu *f, const char *name) {
    void *p = dlsym(f->lib, name);
    if (p == NULL) fail(name);
    return p;
}

static void load(Fmu *f) {
    char path[4096];
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", f->dir, f->id);
    f->lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (f->lib == NULL) fail(dlerror());
    f->instantiate = (fmi2InstantiateTYPE *)symbol(f, "fmi2Instantiate");
    f->free_instance = (fmi2FreeInstanceTYPE *)symbol(f, "fmi2FreeInstance");
    f->setup = (fmi2SetupExperimentTYPE *)symbol(f, "fmi2SetupExperiment");
    f->enter_init = (fmi2EnterInitializationModeTYPE *)symbol(f, "fmi2EnterInitializationMode");
    f->exit_init = (fmi2ExitInitializationModeTYPE *)symbol(f, "fmi2ExitInitializationMode");
    f->terminate = (fmi2TerminateTYPE *)symbol(f, "fmi2Terminate");
    f->set_real = (fmi2SetRealTYPE *)symbol(f, "fmi2SetReal");
    f->get_real = (fmi2GetRealTYPE *)symbol(f, "fmi2GetReal");
    f->set_integer = (fmi2SetIntegerTYPE *)symbol(f, "fmi2SetInteger");
    f->set_string = (fmi2SetStringTYPE *)symbol(f, "fmi2SetString");
    f->get_boolean = (fmi2GetBooleanTYPE *)symbol(f, "fmi2GetBoolean");
    f->do_step = (fmi2DoStepTYPE *)symbol(f, "fmi2DoStep");
}

static void check(fmi2Status s, const char *what) {
    if (s != fmi2OK) {
        fprintf(stderr, "host: %s returned status %d\n", what, (int)s);
        exit(3);
    }
}

static int kind_of(const char *name) {
    for (int k = 0; k < KINDS; ++k)
        if (strcmp(name, KIND_NAMES[k]) == 0) return k;
    fail(name);
    return -1;
}

#define MAX_REFS 16
typedef struct {
    fmi2ValueReference vr[MAX_REFS];
    size_t n;
} Refs;

int main(int argc, char **argv) {
    Fmu fmu[KINDS];
    Refs ref_out = {{0}, 0}, pose_out = {{0}, 0}, tracker_in = {{0}, 0}, tracker_out = {{0}, 0},
         saturated = {{0}, 0}, wheels_in = {{0}, 0};
    double t0 = 0.0, h = 0.01;
    long n = 0;
    char line[8192], word[64], kind[64], text[4096];
    FILE *config, *out;
    memset(fmu, 0, sizeof fmu);
    if (argc != 3) fail("usage: closed_loop_host CONFIG OUT.csv");
    config = fopen(argv[1], "r");
    if (config == NULL) fail("cannot open the config");

    /* first pass: the FMUs, instantiated; second pass: parameters and grid */
    while (fgets(line, sizeof line, config)) {
        if (sscanf(line, "fmu %63s", kind) == 1) {
            Fmu *f = &fmu[kind_of(kind)];
            sscanf(line, "fmu %*s %2047s %255s %255s", f->dir, f->id, f->guid);
            load(f);
            snprintf(text, sizeof text, "file://%s/resources", f->dir);
            f->c = f->instantiate(kind, fmi2CoSimulation, f->guid, text, &CALLBACKS, fmi2False,
                                  fmi2False);
            if (f->c == NULL) fail("fmi2Instantiate failed");
        }
    }
    for (int k = 0; k < KINDS; ++k) {
        if (fmu[k].c == NULL) fail("an FMU is missing from the config");
        check(fmu[k].setup(fmu[k].c, fmi2False, 0.0, t0, fmi2False, 0.0), "fmi2SetupExperiment");
        check(fmu[k].enter_init(fmu[k].c), "fmi2EnterInitializationMode");
    }
    rewind(config);
    while (fgets(line, sizeof line, config)) {
        unsigned vr;
        double value;
        int ivalue, consumed;
        Refs *r = NULL;
        if (sscanf(line, "real %63s %u %lf", kind, &vr, &value) == 3) {
            Fmu *f = &fmu[kind_of(kind)];
            fmi2ValueReference v = vr;
            check(f->set_real(f->c, &v, 1, &value), "fmi2SetReal");
        } else if (sscanf(line, "integer %63s %u %d", kind, &vr, &ivalue) == 3) {
            Fmu *f = &fmu[kind_of(kind)];
            fmi2ValueReference v = vr;
            fmi2Integer i = ivalue;
            check(f->set_integer(f->c, &v, 1, &i), "fmi2SetInteger");
        } else if (sscanf(line, "string %63s %u %n", kind, &vr, &consumed) == 2) {
            Fmu *f = &fmu[kind_of(kind)];
            fmi2ValueReference v = vr;
            fmi2String s = text;
            snprintf(text, sizeof text, "%s", line + consumed);
            text[strcspn(text, "\n")] = '\0';
            check(f->set_string(f->c, &v, 1, &s), "fmi2SetString");
        } else if (sscanf(line, "grid %lf %lf %ld", &t0, &h, &n) == 3) {
        } else if (sscanf(line, "refs %63s %n", word, &consumed) == 1) {
            char *p = line + consumed, *end;
            if (strcmp(word, "ref_out") == 0) r = &ref_out;
            else if (strcmp(word, "pose_out") == 0) r = &pose_out;
            else if (strcmp(word, "tracker_in") == 0) r = &tracker_in;
            else if (strcmp(word, "tracker_out") == 0) r = &tracker_out;
            else if (strcmp(word, "saturated") == 0) r = &saturated;
            else if (strcmp(word, "wheels_in") == 0) r = &wheels_in;
            else fail(word);
            for (unsigned long v = strtoul(p, &end, 10); end != p && r->n < MAX_REFS;
                 v = strtoul(p, &end, 10)) {
                r->vr[r->n++] = (fmi2ValueReference)v;
                p = end;
            }
        }
    }
    fclose(config);
    for (int k = 0; k < KINDS; ++k) check(fmu[k].exit_init(fmu[k].c), "fmi2ExitInitializationMode");

    out = fopen(argv[2], "w");
    if (out == NULL) fail("cannot write the CSV");
    for (long k = 0; k <= n; ++k) {
        double t = t0 + k * h, r[7], pose[3], in[10], o[7];
        fmi2Boolean sat;
        check(fmu[REFERENCE].get_real(fmu[REFERENCE].c, ref_out.vr, ref_out.n, r), "reference");
        check(fmu[PLANT].get_real(fmu[PLANT].c, pose_out.vr, pose_out.n, pose), "plant");
        memcpy(in, r, sizeof r);
        memcpy(in + 7, pose, sizeof pose);
        check(fmu[TRACKER].set_real(fmu[TRACKER].c, tracker_in.vr, tracker_in.n, in), "tracker in");
        check(fmu[TRACKER].get_real(fmu[TRACKER].c, tracker_out.vr, tracker_out.n, o), "tracker out");
        check(fmu[TRACKER].get_boolean(fmu[TRACKER].c, saturated.vr, 1, &sat), "saturated");
        fprintf(out, "%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,"
                     "%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%d\n",
                t, r[0], r[1], r[2], r[3], r[4], pose[0], pose[1], pose[2], o[0], o[1], o[2], o[3],
                o[4], o[5], o[6], (int)sat);
        if (k == n) break;
        check(fmu[PLANT].set_real(fmu[PLANT].c, wheels_in.vr, wheels_in.n, o + 5), "wheels");
        for (int f = 0; f < KINDS; ++f) check(fmu[f].do_step(fmu[f].c, t, h, fmi2True), "fmi2DoStep");
    }
    fclose(out);
    for (int k = 0; k < KINDS; ++k) {
        check(fmu[k].terminate(fmu[k].c), "fmi2Terminate");
        fmu[k].free_instance(fmu[k].c);
    }
    return 0;
}
