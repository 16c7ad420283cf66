/*
 * A C host for one tracker FMU (FMI 2.0, or FMI 3.0 with -DHOST_FMI=3), loaded by dlopen as a
 * tool loads it: instantiate with callbacks, initialize, then per row of the input file set
 * the 10 inputs, read the 7 Real outputs and `saturated`, and step.
 *
 * Usage: tracker_host LIBRARY GUID VR_FILE INPUTS.csv OUT.csv [REPEAT]
 *   VR_FILE: one line of 10 input, 7 output and 1 Boolean value references, then lines
 *            "parameter VR VALUE"; with REPEAT > 0 each row is evaluated REPEAT times and the
 *            host prints the mean cost of one step (set inputs, get outputs, doStep) in ns.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#ifndef HOST_FMI
#define HOST_FMI 2
#endif
#if HOST_FMI == 2
#include "fmi2Functions.h"
#else
#include "fmi3Functions.h"
#endif

static void fail(const char *what) {
    fprintf(stderr, "host: %s\n", what);
    exit(2);
}

static void *sym(void *lib, const char *name) {
    void *p = dlsym(lib, name);
    if (p == NULL) fail(name);
    return p;
}

#include "host_log.h"

static double now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec * 1e9 + ts.tv_nsec;
}

int main(int argc, char **argv) {
    unsigned in_vr[10], out_vr[7], sat_vr;
    double in[10], out[7], t = 0.0, h = 0.01, spent = 0.0;
    long repeat = argc > 6 ? atol(argv[6]) : 0, rows = 0;
    char line[4096], resources[4096];
    const char *binaries;
    FILE *vrs, *inputs, *output;
    void *lib;
    if (argc < 6) fail("usage: tracker_host LIBRARY GUID VR_FILE INPUTS.csv OUT.csv [REPEAT]");
    lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (lib == NULL) fail(dlerror());
    /* the FMU's resources folder, beside binaries/ */
    binaries = strstr(argv[1], "/binaries/");
    if (binaries == NULL) fail("LIBRARY must lie in an extracted FMU's binaries/ folder");
#if HOST_FMI == 2
    snprintf(resources, sizeof resources, "file://%.*s/resources", (int)(binaries - argv[1]), argv[1]);
#else
    snprintf(resources, sizeof resources, "%.*s/resources/", (int)(binaries - argv[1]), argv[1]);
#endif
    vrs = fopen(argv[3], "r");
    if (vrs == NULL || !fgets(line, sizeof line, vrs)) fail("cannot read the value references");
    {
        char *p = line, *end;
        for (int i = 0; i < 18; ++i) {
            unsigned long v = strtoul(p, &end, 10);
            if (end == p) fail("short value-reference line");
            if (i < 10) in_vr[i] = (unsigned)v;
            else if (i < 17) out_vr[i - 10] = (unsigned)v;
            else sat_vr = (unsigned)v;
            p = end;
        }
    }
#if HOST_FMI == 2
    fmi2Component c = ((fmi2InstantiateTYPE *)sym(lib, "fmi2Instantiate"))("tracker", fmi2CoSimulation, argv[2], resources,
                                                                           &CALLBACKS, fmi2False, fmi2False);
    fmi2SetRealTYPE *set_real = (fmi2SetRealTYPE *)sym(lib, "fmi2SetReal");
    fmi2GetRealTYPE *get_real = (fmi2GetRealTYPE *)sym(lib, "fmi2GetReal");
    fmi2GetBooleanTYPE *get_boolean = (fmi2GetBooleanTYPE *)sym(lib, "fmi2GetBoolean");
    fmi2DoStepTYPE *do_step = (fmi2DoStepTYPE *)sym(lib, "fmi2DoStep");
    fmi2Boolean sat;
    if (c == NULL) fail("fmi2Instantiate failed");
    if (((fmi2SetupExperimentTYPE *)sym(lib, "fmi2SetupExperiment"))(c, fmi2False, 0, 0.0, fmi2False, 0) ||
        ((fmi2EnterInitializationModeTYPE *)sym(lib, "fmi2EnterInitializationMode"))(c))
        fail("initialization");
#define SET(vr, n, v) set_real(c, vr, n, v)
#define GET(vr, n, v) get_real(c, vr, n, v)
#define GETB(vr, v) get_boolean(c, vr, 1, v)
#define STEP() do_step(c, t, h, fmi2True)
#else
    fmi3Instance c = ((fmi3InstantiateCoSimulationTYPE *)sym(lib, "fmi3InstantiateCoSimulation"))(
        "tracker", argv[2], resources, fmi3False, fmi3False, fmi3False, fmi3False, NULL, 0, NULL, log_message, NULL);
    fmi3SetFloat64TYPE *set_real = (fmi3SetFloat64TYPE *)sym(lib, "fmi3SetFloat64");
    fmi3GetFloat64TYPE *get_real = (fmi3GetFloat64TYPE *)sym(lib, "fmi3GetFloat64");
    fmi3GetBooleanTYPE *get_boolean = (fmi3GetBooleanTYPE *)sym(lib, "fmi3GetBoolean");
    fmi3DoStepTYPE *do_step = (fmi3DoStepTYPE *)sym(lib, "fmi3DoStep");
    fmi3Boolean sat, e1, e2, e3;
    fmi3Float64 last;
    if (c == NULL) fail("fmi3InstantiateCoSimulation failed");
    if (((fmi3EnterInitializationModeTYPE *)sym(lib, "fmi3EnterInitializationMode"))(c, fmi3False, 0, 0.0, fmi3False,
                                                                                        0))
        fail("initialization");
#define SET(vr, n, v) set_real(c, vr, n, v, n)
#define GET(vr, n, v) get_real(c, vr, n, v, n)
#define GETB(vr, v) get_boolean(c, vr, 1, v, 1)
#define STEP() do_step(c, t, h, fmi3True, &e1, &e2, &e3, &last)
#endif
    while (fgets(line, sizeof line, vrs)) {
        unsigned vr;
        double value;
        if (sscanf(line, "parameter %u %lf", &vr, &value) == 2 && SET(&vr, 1, &value)) fail("parameter");
    }
    fclose(vrs);
#if HOST_FMI == 2
    if (((fmi2ExitInitializationModeTYPE *)sym(lib, "fmi2ExitInitializationMode"))(c)) fail("exit initialization");
#else
    if (((fmi3ExitInitializationModeTYPE *)sym(lib, "fmi3ExitInitializationMode"))(c)) fail("exit initialization");
#endif
    inputs = fopen(argv[4], "r");
    output = fopen(argv[5], "w");
    if (inputs == NULL || output == NULL) fail("cannot open the CSV files");
    while (fgets(line, sizeof line, inputs)) {
        char *p = line, *end;
        for (int i = 0; i < 10; ++i) {
            in[i] = strtod(p, &end);
            p = end + (*end == ',');
        }
        double start = 0.0;
        for (long r = 0; r <= repeat; ++r) {
            if (r == 1) start = now_ns(); /* iteration 0 warms up; 1..repeat are timed */
            if (SET(in_vr, 10, in) || GET(out_vr, 7, out) || GETB(&sat_vr, &sat)) fail("a step's exchange failed");
            if (STEP()) fail("doStep");
            t += h;
        }
        if (repeat > 0) spent += now_ns() - start;
        fprintf(output, "%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%d\n", out[0], out[1], out[2], out[3], out[4],
                out[5], out[6], (int)sat);
        ++rows;
    }
    fclose(inputs);
    fclose(output);
    if (repeat > 0) printf("ns_per_step %.3f\n", spent / (rows * (double)repeat));
    return 0;
}
