/*
 * The benchmark floor of the all-native loop: an FMI 2.0 co-simulation FMU that does nothing.
 * agvfmu.tools.bench.native compiles it once per native FMU, beside a copy of that FMU's model
 * description, so the master loads and drives it exactly as the real one (same variables,
 * same value references), but every call only stores or returns a value: set keeps it, get
 * returns what was set (0 at first), doStep returns OK at once. What the master then spends
 * per macro step is the cost of fmpy and of the FMI calls alone.
 */
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#define FLOOR_VARIABLES 256 /* value references 0 .. 255 of each type */

typedef struct {
    fmi2Real reals[FLOOR_VARIABLES];
    fmi2Integer integers[FLOOR_VARIABLES];
    fmi2Boolean booleans[FLOOR_VARIABLES];
} Floor;

#define IN_RANGE(vr, nvr)                                   \
    for (size_t i = 0; i < (nvr); ++i)                      \
        if ((vr)[i] >= FLOOR_VARIABLES) return fmi2Error;

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String categories[]) {
    (void)c, (void)on, (void)n, (void)categories;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String token, fmi2String resources,
                              const fmi2CallbackFunctions *callbacks, fmi2Boolean visible, fmi2Boolean logging) {
    (void)name, (void)type, (void)token, (void)resources, (void)callbacks, (void)visible, (void)logging;
    return calloc(1, sizeof(Floor));
}
void fmi2FreeInstance(fmi2Component c) { free(c); }

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolerance_defined, fmi2Real tolerance,
                               fmi2Real start, fmi2Boolean stop_defined, fmi2Real stop) {
    (void)c, (void)tolerance_defined, (void)tolerance, (void)start, (void)stop_defined, (void)stop;
    return fmi2OK;
}
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return c ? fmi2OK : fmi2Error; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { return c ? fmi2OK : fmi2Error; }
fmi2Status fmi2Terminate(fmi2Component c) { return c ? fmi2OK : fmi2Error; }
fmi2Status fmi2Reset(fmi2Component c) {
    memset(c, 0, sizeof(Floor));
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    IN_RANGE(vr, nvr)
    for (size_t i = 0; i < nvr; ++i) value[i] = ((Floor *)c)->reals[vr[i]];
    return fmi2OK;
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    IN_RANGE(vr, nvr)
    for (size_t i = 0; i < nvr; ++i) value[i] = ((Floor *)c)->integers[vr[i]];
    return fmi2OK;
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    IN_RANGE(vr, nvr)
    for (size_t i = 0; i < nvr; ++i) value[i] = ((Floor *)c)->booleans[vr[i]];
    return fmi2OK;
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    (void)c;
    IN_RANGE(vr, nvr)
    for (size_t i = 0; i < nvr; ++i) value[i] = "";
    return fmi2OK;
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    IN_RANGE(vr, nvr)
    for (size_t i = 0; i < nvr; ++i) ((Floor *)c)->reals[vr[i]] = value[i];
    return fmi2OK;
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[]) {
    IN_RANGE(vr, nvr)
    for (size_t i = 0; i < nvr; ++i) ((Floor *)c)->integers[vr[i]] = value[i];
    return fmi2OK;
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[]) {
    IN_RANGE(vr, nvr)
    for (size_t i = 0; i < nvr; ++i) ((Floor *)c)->booleans[vr[i]] = value[i];
    return fmi2OK;
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    (void)c, (void)value;
    IN_RANGE(vr, nvr)
    return fmi2OK;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_prior) {
    (void)t, (void)h, (void)no_prior;
    return c ? fmi2OK : fmi2Error;
}

/* the rest of the interface: not offered by the floor (its model description says so) */
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) { return (void)c, (void)s, fmi2Error; }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) { return (void)c, (void)s, fmi2Error; }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) { return (void)c, (void)s, fmi2Error; }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) {
    return (void)c, (void)s, (void)n, fmi2Error;
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) {
    return (void)c, (void)s, (void)b, (void)n, fmi2Error;
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s) {
    return (void)c, (void)b, (void)n, (void)s, fmi2Error;
}
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference z[], size_t nz, const fmi2Real dv[],
                                        fmi2Real dz[]) {
    return (void)c, (void)u, (void)nu, (void)z, (void)nz, (void)dv, (void)dz, fmi2Error;
}
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    return (void)c, (void)vr, (void)nvr, (void)order, (void)value, fmi2Error;
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    return (void)c, (void)vr, (void)nvr, (void)order, (void)value, fmi2Error;
}
fmi2Status fmi2CancelStep(fmi2Component c) { return (void)c, fmi2Error; }
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    return (void)c, (void)s, (void)value, fmi2Error;
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    return (void)c, (void)s, (void)value, fmi2Error;
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    return (void)c, (void)s, (void)value, fmi2Error;
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    return (void)c, (void)s, (void)value, fmi2Error;
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    return (void)c, (void)s, (void)value, fmi2Error;
}
