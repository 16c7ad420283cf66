/*
 * The FMI 3.0 co-simulation entry points of the native FMUs: each maps onto the one state
 * machine in agv_instance.c and names itself. Event mode, model exchange, scheduled execution,
 * clocks and the other types are not offered: agv_fmi3_unsupported.h (generated from the
 * standard's header) refuses each with fmi3Error and a log line.
 *
 * FMI 3.0 arrays (agv_fmi3_arrays.h, written by agvfmu.fmi.native.build from the interface) are
 * their elements' consecutive scalar slots of the shared layer: an array's value reference is
 * its first element's, and stands for all of them in fmi3GetFloat64 and fmi3SetFloat64.
 */
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "agv_layer.h"
#include "agv_fmi3_arrays.h"

#define INST ((AgvInstance *)instance)
#define CHECK() \
    if (instance == NULL) return fmi3Error
#define CHECK_COUNT(call) \
    if (nValues != nValueReferences) return count_mismatch(instance, call, nValueReferences, nValues)

static void emit(AgvInstance *inst, AgvStatus status, const char *category, const char *text) {
    ((fmi3LogMessageCallback)inst->logger)(inst->environment, (fmi3Status)status, category, text);
}

static fmi3Status agv_unsupported(fmi3Instance instance, const char *call) {
    CHECK();
    agv_log(INST, AGV_ERROR, "%s is not supported", call);
    return fmi3Error;
}

static fmi3Status count_mismatch(fmi3Instance instance, const char *call, size_t nvr, size_t n) {
    CHECK();
    agv_log(INST, AGV_ERROR, "%s: %zu values for %zu value references (every variable here is a scalar)", call, n,
            nvr);
    return (fmi3Status)agv_result(INST, AGV_ERROR);
}

/* how many scalars vr stands for: an array's elements, 1 for a scalar, 0 for an element that is
 * not an array's first (it has no value reference of its own in FMI 3.0) */
static size_t elements_of(fmi3ValueReference vr) {
    for (size_t a = 0; a < AGV_N_ARRAYS; ++a) {
        if (vr == AGV_ARRAYS[a].first) return AGV_ARRAYS[a].count;
        if (vr > AGV_ARRAYS[a].first && vr < AGV_ARRAYS[a].first + AGV_ARRAYS[a].count) return 0;
    }
    return 1;
}

/* the scalar value references of vrs, arrays expanded (into room, else allocated); NULL on Error */
static fmi3ValueReference *scalars(fmi3Instance instance, const char *call, const fmi3ValueReference vrs[],
                                   size_t nvr, size_t nValues, fmi3ValueReference room[], size_t size) {
    size_t total = 0, k = 0;
    fmi3ValueReference *out;
    for (size_t i = 0; i < nvr; ++i) {
        const size_t n = elements_of(vrs[i]);
        if (n == 0) {
            agv_log(INST, AGV_ERROR, "%s: no Float64 variable has value reference %u", call, (unsigned)vrs[i]);
            agv_result(INST, AGV_ERROR);
            return NULL;
        }
        total += n;
    }
    if (total != nValues) {
        agv_log(INST, AGV_ERROR, "%s: %zu values for value references that hold %zu", call, nValues, total);
        agv_result(INST, AGV_ERROR);
        return NULL;
    }
    out = total <= size ? room : (fmi3ValueReference *)malloc(total * sizeof *out);
    if (out == NULL) {
        agv_result(INST, AGV_FATAL);
        return NULL;
    }
    for (size_t i = 0; i < nvr; ++i)
        for (size_t e = 0; e < elements_of(vrs[i]); ++e) out[k++] = vrs[i] + (fmi3ValueReference)e;
    return out;
}

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate) {
    AgvInstance *inst;
    (void)resourcePath, (void)visible, (void)earlyReturnAllowed, (void)requiredIntermediateVariables;
    (void)nRequiredIntermediateVariables, (void)intermediateUpdate;
    if (logMessage == NULL) return NULL;
    if (instantiationToken == NULL || strcmp(instantiationToken, agv_model.guid) != 0 || eventModeUsed) {
        logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                   "fmi3InstantiateCoSimulation: wrong instantiation token, or event mode asked for");
        return NULL;
    }
    inst = agv_instance_new(instanceName, loggingOn, "stepMode", emit);
    if (inst == NULL) return NULL;
    inst->fmi3 = 1;
    inst->environment = instanceEnvironment;
    inst->logger = (void *)logMessage;
    return inst;
}

void fmi3FreeInstance(fmi3Instance instance) { agv_instance_free(INST); }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t n, const fmi3String categories[]) {
    AgvStatus status;
    (void)n, (void)categories;
    CHECK();
    status = agv_allowed(INST, "fmi3SetDebugLogging", AGV_ANY_BUT_FATAL);
    if (status == AGV_OK) INST->logging_on = loggingOn;
    return (fmi3Status)status;
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    AgvStatus status;
    (void)toleranceDefined, (void)tolerance;
    CHECK();
    status = agv_enter_initialization(INST, "fmi3EnterInitializationMode");
    if (status == AGV_OK) agv_set_experiment(INST, startTime, stopTimeDefined, stopTime);
    return (fmi3Status)status;
}
fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    CHECK();
    return (fmi3Status)agv_exit_initialization(INST, "fmi3ExitInitializationMode");
}
fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    CHECK();
    /* only from event mode, which these FMUs do not have */
    return (fmi3Status)agv_allowed(INST, "fmi3EnterStepMode", 0u);
}
fmi3Status fmi3Terminate(fmi3Instance instance) {
    CHECK();
    return (fmi3Status)agv_terminate(INST, "fmi3Terminate");
}
fmi3Status fmi3Reset(fmi3Instance instance) {
    CHECK();
    return (fmi3Status)agv_reset(INST, "fmi3Reset");
}

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          fmi3Float64 values[], size_t nValues) {
    fmi3ValueReference room[64], *vrs;
    fmi3Status status;
    CHECK();
    vrs = scalars(instance, "fmi3GetFloat64", valueReferences, nValueReferences, nValues, room, 64);
    if (vrs == NULL) return INST->phase == AGV_FATAL_STATE ? fmi3Fatal : fmi3Error;
    status = (fmi3Status)agv_get_real(INST, "fmi3GetFloat64", vrs, nValues, values);
    if (vrs != room) free(vrs);
    return status;
}
fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          const fmi3Float64 values[], size_t nValues) {
    fmi3ValueReference room[64], *vrs;
    fmi3Status status;
    CHECK();
    vrs = scalars(instance, "fmi3SetFloat64", valueReferences, nValueReferences, nValues, room, 64);
    if (vrs == NULL) return INST->phase == AGV_FATAL_STATE ? fmi3Fatal : fmi3Error;
    status = (fmi3Status)agv_set_real(INST, "fmi3SetFloat64", vrs, nValues, values);
    if (vrs != room) free(vrs);
    return status;
}
fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        fmi3Int32 values[], size_t nValues) {
    CHECK();
    CHECK_COUNT("fmi3GetInt32");
    return (fmi3Status)agv_get_integer(INST, "fmi3GetInt32", AGV_INTEGER, valueReferences, nValueReferences, values);
}
fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        const fmi3Int32 values[], size_t nValues) {
    CHECK();
    CHECK_COUNT("fmi3SetInt32");
    return (fmi3Status)agv_set_integer(INST, "fmi3SetInt32", AGV_INTEGER, valueReferences, nValueReferences, values);
}
fmi3Status fmi3GetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          fmi3Boolean values[], size_t nValues) {
    int flags[64];
    AgvStatus status = AGV_OK;
    CHECK();
    CHECK_COUNT("fmi3GetBoolean");
    for (size_t done = 0; status == AGV_OK && done < nValueReferences; done += 64) {
        const size_t n = nValueReferences - done < 64 ? nValueReferences - done : 64;
        status = agv_get_integer(INST, "fmi3GetBoolean", AGV_BOOLEAN, valueReferences + done, n, flags);
        for (size_t i = 0; status == AGV_OK && i < n; ++i) values[done + i] = flags[i] != 0;
    }
    return (fmi3Status)status;
}
fmi3Status fmi3SetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          const fmi3Boolean values[], size_t nValues) {
    int flags[64];
    AgvStatus status = AGV_OK;
    CHECK();
    CHECK_COUNT("fmi3SetBoolean");
    for (size_t done = 0; status == AGV_OK && done < nValueReferences; done += 64) {
        const size_t n = nValueReferences - done < 64 ? nValueReferences - done : 64;
        for (size_t i = 0; i < n; ++i) flags[i] = values[done + i] ? 1 : 0;
        status = agv_set_integer(INST, "fmi3SetBoolean", AGV_BOOLEAN, valueReferences + done, n, flags);
    }
    return (fmi3Status)status;
}
fmi3Status fmi3GetString(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         fmi3String values[], size_t nValues) {
    CHECK();
    CHECK_COUNT("fmi3GetString");
    return (fmi3Status)agv_get_string(INST, "fmi3GetString", valueReferences, nValueReferences, values);
}
fmi3Status fmi3SetString(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         const fmi3String values[], size_t nValues) {
    CHECK();
    CHECK_COUNT("fmi3SetString");
    return (fmi3Status)agv_set_string(INST, "fmi3SetString", valueReferences, nValueReferences, values);
}

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *state) {
    CHECK();
    return (fmi3Status)agv_get_state(INST, "fmi3GetFMUState", (AgvSnapshot **)state);
}
fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState state) {
    CHECK();
    return (fmi3Status)agv_set_state(INST, "fmi3SetFMUState", (const AgvSnapshot *)state);
}
fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *state) {
    CHECK();
    return (fmi3Status)agv_free_state(INST, "fmi3FreeFMUState", (AgvSnapshot **)state);
}
fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState state, size_t *size) {
    CHECK();
    return (fmi3Status)agv_serialized_size(INST, "fmi3SerializedFMUStateSize", (const AgvSnapshot *)state, size);
}
fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState state, fmi3Byte bytes[], size_t size) {
    CHECK();
    return (fmi3Status)agv_serialize(INST, "fmi3SerializeFMUState", (const AgvSnapshot *)state, bytes, size);
}
fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte bytes[], size_t size, fmi3FMUState *state) {
    CHECK();
    return (fmi3Status)agv_deserialize(INST, "fmi3DeserializeFMUState", bytes, size, (AgvSnapshot **)state);
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint, fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *eventHandlingNeeded,
                      fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    fmi3Status status;
    (void)noSetFMUStatePriorToCurrentPoint;
    CHECK();
    status = (fmi3Status)agv_do_step(INST, "fmi3DoStep", currentCommunicationPoint, communicationStepSize);
    if (eventHandlingNeeded != NULL) *eventHandlingNeeded = fmi3False;
    if (terminateSimulation != NULL) *terminateSimulation = fmi3False;
    if (earlyReturn != NULL) *earlyReturn = fmi3False;
    if (lastSuccessfulTime != NULL) *lastSuccessfulTime = INST->time;
    return status;
}

/* the rest of the FMI 3.0 interface: not offered (fmi3Error, with a log line) */
#include "agv_fmi3_unsupported.h"
