/*
 * The FMI 2.0 co-simulation entry points of the native FMUs: each maps onto the one state
 * machine in agv_instance.c and names itself, so a refused call's log line says which call
 * it was and in which state the instance is. Shared by the three models unchanged.
 */
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "agv_layer.h"

#define INST ((AgvInstance *)c)
#define CHECK(c) \
    if ((c) == NULL) return fmi2Error

static void emit(AgvInstance *inst, AgvStatus status, const char *category, const char *text) {
    const fmi2CallbackFunctions *callbacks = (const fmi2CallbackFunctions *)inst->logger;
    char escaped[2500];
    size_t n = 0;
    /* the FMI 2.0 logger takes a format: double every '%' so any host shows the text */
    for (const char *ch = text; *ch != '\0' && n + 2 < sizeof escaped; ++ch) {
        if (*ch == '%') escaped[n++] = '%';
        escaped[n++] = *ch;
    }
    escaped[n] = '\0';
    callbacks->logger(callbacks->componentEnvironment, inst->name, (fmi2Status)status, category, escaped);
}

typedef struct {
    AgvInstance inst;
    fmi2CallbackFunctions callbacks;
} Fmi2Instance;

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    AgvInstance *inst;
    (void)fmuResourceLocation, (void)visible;
    if (functions == NULL || functions->logger == NULL) return NULL;
    if (fmuType != fmi2CoSimulation || fmuGUID == NULL || strcmp(fmuGUID, agv_model.guid) != 0) {
        functions->logger(functions->componentEnvironment, instanceName, fmi2Error, "logStatusError",
                          "fmi2Instantiate: wrong FMU type or GUID (this FMU is co-simulation only)");
        return NULL;
    }
    inst = agv_instance_new(instanceName, loggingOn, "stepComplete", emit);
    if (inst == NULL) return NULL;
    /* the callbacks are copied: the host need not keep its struct alive */
    inst->logger = malloc(sizeof(fmi2CallbackFunctions));
    if (inst->logger == NULL) {
        agv_instance_free(inst);
        return NULL;
    }
    memcpy(inst->logger, functions, sizeof(fmi2CallbackFunctions));
    return inst;
}

void fmi2FreeInstance(fmi2Component c) {
    if (c == NULL) return;
    free(INST->logger);
    agv_instance_free(INST);
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t n, const fmi2String categories[]) {
    AgvStatus status;
    (void)n, (void)categories;
    CHECK(c);
    status = agv_allowed(INST, "fmi2SetDebugLogging", AGV_ANY_BUT_FATAL);
    if (status == AGV_OK) INST->logging_on = loggingOn;
    return (fmi2Status)status;
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    AgvStatus status;
    (void)toleranceDefined, (void)tolerance;
    CHECK(c);
    status = agv_allowed(INST, "fmi2SetupExperiment", AGV_MASK(AGV_INSTANTIATED));
    return (fmi2Status)(status == AGV_OK ? agv_set_experiment(INST, startTime, stopTimeDefined, stopTime) : status);
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    CHECK(c);
    return (fmi2Status)agv_enter_initialization(INST, "fmi2EnterInitializationMode");
}
fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    CHECK(c);
    return (fmi2Status)agv_exit_initialization(INST, "fmi2ExitInitializationMode");
}
fmi2Status fmi2Terminate(fmi2Component c) {
    CHECK(c);
    return (fmi2Status)agv_terminate(INST, "fmi2Terminate");
}
fmi2Status fmi2Reset(fmi2Component c) {
    CHECK(c);
    return (fmi2Status)agv_reset(INST, "fmi2Reset");
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    CHECK(c);
    return (fmi2Status)agv_get_real(INST, "fmi2GetReal", vr, nvr, value);
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    CHECK(c);
    return (fmi2Status)agv_set_real(INST, "fmi2SetReal", vr, nvr, value);
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    CHECK(c);
    return (fmi2Status)agv_get_integer(INST, "fmi2GetInteger", AGV_INTEGER, vr, nvr, value);
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    CHECK(c);
    return (fmi2Status)agv_set_integer(INST, "fmi2SetInteger", AGV_INTEGER, vr, nvr, value);
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    CHECK(c);
    return (fmi2Status)agv_get_integer(INST, "fmi2GetBoolean", AGV_BOOLEAN, vr, nvr, value);
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    CHECK(c);
    return (fmi2Status)agv_set_integer(INST, "fmi2SetBoolean", AGV_BOOLEAN, vr, nvr, value);
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    CHECK(c);
    return (fmi2Status)agv_get_string(INST, "fmi2GetString", vr, nvr, value);
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    CHECK(c);
    return (fmi2Status)agv_set_string(INST, "fmi2SetString", vr, nvr, value);
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) {
    CHECK(c);
    return (fmi2Status)agv_get_state(INST, "fmi2GetFMUstate", (AgvSnapshot **)state);
}
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) {
    CHECK(c);
    return (fmi2Status)agv_set_state(INST, "fmi2SetFMUstate", (const AgvSnapshot *)state);
}
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state) {
    CHECK(c);
    return (fmi2Status)agv_free_state(INST, "fmi2FreeFMUstate", (AgvSnapshot **)state);
}
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size) {
    CHECK(c);
    return (fmi2Status)agv_serialized_size(INST, "fmi2SerializedFMUstateSize", (const AgvSnapshot *)state, size);
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte bytes[], size_t size) {
    CHECK(c);
    return (fmi2Status)agv_serialize(INST, "fmi2SerializeFMUstate", (const AgvSnapshot *)state,
                                     (unsigned char *)bytes, size);
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size, fmi2FMUstate *state) {
    CHECK(c);
    return (fmi2Status)agv_deserialize(INST, "fmi2DeSerializeFMUstate", (const unsigned char *)bytes, size,
                                       (AgvSnapshot **)state);
}

static fmi2Status unsupported(fmi2Component c, const char *call) {
    CHECK(c);
    agv_log(INST, AGV_ERROR, "%s is not supported", call);
    return fmi2Error;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference a[], size_t na,
                                        const fmi2ValueReference b[], size_t nb, const fmi2Real d[], fmi2Real e[]) {
    (void)a, (void)na, (void)b, (void)nb, (void)d, (void)e;
    return unsupported(c, "fmi2GetDirectionalDerivative");
}
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr, (void)n, (void)order, (void)value;
    return unsupported(c, "fmi2SetRealInputDerivatives");
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr, (void)n, (void)order, (void)value;
    return unsupported(c, "fmi2GetRealOutputDerivatives");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    (void)noSetFMUStatePriorToCurrentPoint;
    CHECK(c);
    return (fmi2Status)agv_do_step(INST, "fmi2DoStep", t, h);
}
fmi2Status fmi2CancelStep(fmi2Component c) { return unsupported(c, "fmi2CancelStep"); }

static AgvStatus status_allowed(fmi2Component c, const char *call) {
    return agv_allowed(INST, call, AGV_MASK(AGV_STEP_MODE) | AGV_MASK(AGV_TERMINATED) | AGV_MASK(AGV_ERROR_STATE));
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)s, (void)value;
    return unsupported(c, "fmi2GetStatus");
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    AgvStatus status;
    CHECK(c);
    if (s != fmi2LastSuccessfulTime) return unsupported(c, "fmi2GetRealStatus of this kind");
    if ((status = status_allowed(c, "fmi2GetRealStatus")) != AGV_OK) return (fmi2Status)status;
    *value = INST->time;
    return fmi2OK;
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s, (void)value;
    return unsupported(c, "fmi2GetIntegerStatus");
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    AgvStatus status;
    CHECK(c);
    if (s != fmi2Terminated) return unsupported(c, "fmi2GetBooleanStatus of this kind");
    if ((status = status_allowed(c, "fmi2GetBooleanStatus")) != AGV_OK) return (fmi2Status)status;
    *value = fmi2False;
    return fmi2OK;
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)s, (void)value;
    return unsupported(c, "fmi2GetStringStatus");
}
