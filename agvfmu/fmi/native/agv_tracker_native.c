/*
 * AGVTrackerNative: the agvfmu backstepping tracker as a native co-simulation FMU.
 *
 * The equations are not here: agv_tracker_law.h is generated from agvfmu.core by
 * agvfmu.fmi.native.codegen, and agv_tracker_model.h (value references, names, start values,
 * parameter rules) from the declarations of the pythonfmu tracker, so both trackers have the
 * same variables. This file is the FMI state machine, once: FMI 2.0 when compiled with
 * -DAGV_FMI_VERSION=2, FMI 3.0 with -DAGV_FMI_VERSION=3.
 *
 * Behaviour (the same as the pythonfmu AGVTracker):
 *   - outputs depend directly on the inputs: read after the inputs are set, they are the
 *     command for that communication point;
 *   - a non-finite input: zero outputs, fmiDiscard from DoStep with a log line naming the
 *     input; the next step with finite inputs is normal again;
 *   - an invalid parameter (a gain, wheel radius or track width <= 0, a negative limit, or a
 *     non-finite value): fmiError from ExitInitializationMode naming it; no step is taken;
 *   - a step size <= 0 or a communication point other than the FMU's time: fmiError;
 *   - FMU state get/set and serialization (the whole instance state), reset, any number of
 *     instances (no globals).
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#ifndef AGV_FMI_VERSION
#define AGV_FMI_VERSION 2
#endif

#if AGV_FMI_VERSION == 2
#include "fmi2Functions.h"
typedef fmi2Status Status;
#define AGV_OK fmi2OK
#define AGV_WARNING fmi2Warning
#define AGV_DISCARD fmi2Discard
#define AGV_ERROR fmi2Error
#else
#include "fmi3Functions.h"
typedef fmi3Status Status;
#define AGV_OK fmi3OK
#define AGV_WARNING fmi3Warning
#define AGV_DISCARD fmi3Discard
#define AGV_ERROR fmi3Error
#endif

#include "agv_tracker_law.h"
#include "agv_tracker_model.h"

#define AGV_STATE_MAGIC 0x41475654u /* "AGVT" */

static double agv_wrap_angle(double angle) {
    const double pi = 3.141592653589793, tau = 6.283185307179586;
    double r, m;
    if (angle > -pi && angle <= pi) return angle;
    /* Python's float %: fmod, then the sign of the divisor */
    m = fmod(pi - angle, tau);
    if (m != 0.0 && m < 0.0) m += tau;
    r = pi - m;
    return r <= -pi ? r + tau : r;
}

/* everything that evolves: what a state snapshot copies */
typedef struct {
    unsigned magic;
    double values[AGV_N_VALUES]; /* inputs, parameters, real outputs (by value reference) */
    int saturated;
    double time;
    int initialized, invalid, bad_input, dirty;
} Core;

typedef struct {
    Core core;
    char name[256];
    int logging_on;
#if AGV_FMI_VERSION == 2
    fmi2CallbackFunctions callbacks;
#else
    fmi3InstanceEnvironment environment;
    fmi3LogMessageCallback log_message;
#endif
} Instance;

static void agv_log(Instance *inst, Status status, const char *category, const char *format, ...) {
    char text[1024], escaped[2048];
    size_t n = 0;
    va_list args;
    if (!inst->logging_on && status == AGV_OK) return;
    va_start(args, format);
    vsnprintf(text, sizeof text, format, args);
    va_end(args);
#if AGV_FMI_VERSION == 2
    /* the FMI 2.0 logger takes a format: double every '%' so any host shows the text */
    for (const char *c = text; *c != '\0' && n + 2 < sizeof escaped; ++c) {
        if (*c == '%') escaped[n++] = '%';
        escaped[n++] = *c;
    }
    escaped[n] = '\0';
    if (inst->callbacks.logger != NULL)
        inst->callbacks.logger(inst->callbacks.componentEnvironment, inst->name, (fmi2Status)status,
                               category, escaped);
#else
    (void)n;
    (void)escaped;
    if (inst->log_message != NULL)
        inst->log_message(inst->environment, (fmi3Status)status, category, text);
#endif
}

static void core_defaults(Core *core) {
    memset(core, 0, sizeof *core);
    core->magic = AGV_STATE_MAGIC;
    for (int i = 0; i < AGV_N_SETTABLE; ++i) core->values[i] = AGV_STARTS[i];
    core->dirty = 1;
}

/* the outputs for the current inputs and parameters */
static void evaluate(Core *core) {
    AgvTrackerOutput out;
    if (!core->dirty) return;
    core->dirty = 0;
    core->bad_input = -1;
    for (int i = 0; i < AGV_N_INPUTS; ++i)
        if (!isfinite(core->values[i])) {
            core->bad_input = i;
            break;
        }
    if (core->bad_input >= 0) {
        for (int i = 0; i < AGV_N_REAL_OUTPUTS; ++i) core->values[AGV_FIRST_OUTPUT + i] = 0.0;
        core->saturated = 0;
        return;
    }
    agv_tracker_equations(core->values, core->values + AGV_FIRST_PARAMETER, &out);
    core->values[AGV_FIRST_OUTPUT + 0] = out.omega_left;
    core->values[AGV_FIRST_OUTPUT + 1] = out.omega_right;
    core->values[AGV_FIRST_OUTPUT + 2] = out.v_cmd;
    core->values[AGV_FIRST_OUTPUT + 3] = out.omega_cmd;
    core->values[AGV_FIRST_OUTPUT + 4] = out.x_e;
    core->values[AGV_FIRST_OUTPUT + 5] = out.y_e;
    core->values[AGV_FIRST_OUTPUT + 6] = out.theta_e;
    core->saturated = out.saturated;
}

/* the first invalid parameter, or -1 */
static int invalid_parameter(const Core *core) {
    for (int i = 0; i < AGV_N_PARAMETERS; ++i) {
        const double value = core->values[AGV_FIRST_PARAMETER + i];
        if (!isfinite(value)) return i;
        if (AGV_PARAMETER_POSITIVE[i] ? !(value > 0.0) : !(value >= 0.0)) return i;
    }
    return -1;
}

static Status exit_initialization(Instance *inst) {
    const int bad = invalid_parameter(&inst->core);
    inst->core.initialized = 1;
    inst->core.dirty = 1;
    if (bad >= 0) {
        inst->core.invalid = 1;
        agv_log(inst, AGV_ERROR, "logStatusError", "AGVTrackerNative: invalid parameter: %s must be %s, got %g",
                AGV_NAMES[AGV_FIRST_PARAMETER + bad], AGV_PARAMETER_POSITIVE[bad] ? "> 0" : ">= 0",
                inst->core.values[AGV_FIRST_PARAMETER + bad]);
        return AGV_ERROR;
    }
    return AGV_OK;
}

static Status do_step(Instance *inst, double t, double h) {
    Core *core = &inst->core;
    const double tolerance = 1e-10 * fmax(1.0, fabs(core->time));
    if (core->invalid) {
        agv_log(inst, AGV_ERROR, "logStatusError", "AGVTrackerNative: no step with an invalid parameter");
        return AGV_ERROR;
    }
    if (!(isfinite(h) && h > 0.0)) {
        agv_log(inst, AGV_ERROR, "logStatusError", "AGVTrackerNative: step size %.17g s refused: it must be > 0", h);
        return AGV_ERROR;
    }
    if (!(isfinite(t) && fabs(t - core->time) <= tolerance)) {
        agv_log(inst, AGV_ERROR, "logStatusError",
                "AGVTrackerNative: communication point t = %.17g s refused: the FMU is at t = %.17g s", t,
                core->time);
        return AGV_ERROR;
    }
    evaluate(core);
    core->time = t + h;
    if (core->bad_input >= 0) {
        agv_log(inst, AGV_DISCARD, "logStatusDiscard",
                "AGVTrackerNative: step at t = %.17g s: input %s = %g is not finite: zero wheel speeds were commanded",
                t, AGV_NAMES[core->bad_input], core->values[core->bad_input]);
        return AGV_DISCARD;
    }
    return AGV_OK;
}

static Status get_real(Instance *inst, const unsigned vr[], size_t n, double value[]) {
    for (size_t i = 0; i < n; ++i) {
        if (vr[i] >= AGV_FIRST_OUTPUT && vr[i] < AGV_FIRST_OUTPUT + AGV_N_REAL_OUTPUTS) {
            if (inst->core.invalid) {
                agv_log(inst, AGV_ERROR, "logStatusError", "AGVTrackerNative: %s cannot be computed: invalid parameter",
                        AGV_NAMES[vr[i]]);
                return AGV_ERROR;
            }
            evaluate(&inst->core);
        }
        if (vr[i] < AGV_N_VALUES) value[i] = inst->core.values[vr[i]];
#ifdef AGV_VR_TIME
        else if (vr[i] == AGV_VR_TIME) value[i] = inst->core.time;
#endif
        else {
            agv_log(inst, AGV_ERROR, "logStatusError", "AGVTrackerNative: no Real variable with value reference %u",
                    vr[i]);
            return AGV_ERROR;
        }
    }
    return AGV_OK;
}

static Status set_real(Instance *inst, const unsigned vr[], size_t n, const double value[]) {
    for (size_t i = 0; i < n; ++i) {
        if (vr[i] >= AGV_N_SETTABLE) {
            agv_log(inst, AGV_ERROR, "logStatusError", "AGVTrackerNative: value reference %u cannot be set", vr[i]);
            return AGV_ERROR;
        }
        if (vr[i] >= AGV_FIRST_PARAMETER && inst->core.initialized) {
            agv_log(inst, AGV_ERROR, "logStatusError",
                    "AGVTrackerNative: parameter %s is fixed: set it before exitInitializationMode", AGV_NAMES[vr[i]]);
            return AGV_ERROR;
        }
        inst->core.values[vr[i]] = value[i];
        inst->core.dirty = 1;
    }
    return AGV_OK;
}

static Status get_saturated(Instance *inst, const unsigned vr[], size_t n, int value[]) {
    for (size_t i = 0; i < n; ++i) {
        if (vr[i] != AGV_VR_SATURATED) {
            agv_log(inst, AGV_ERROR, "logStatusError", "AGVTrackerNative: no Boolean with value reference %u", vr[i]);
            return AGV_ERROR;
        }
        if (inst->core.invalid) return AGV_ERROR;
        evaluate(&inst->core);
        value[i] = inst->core.saturated;
    }
    return AGV_OK;
}

static Instance *new_instance(const char *name, int logging_on) {
    Instance *inst = (Instance *)calloc(1, sizeof(Instance));
    if (inst == NULL) return NULL;
    snprintf(inst->name, sizeof inst->name, "%s", name != NULL ? name : "AGVTrackerNative");
    inst->logging_on = logging_on;
    core_defaults(&inst->core);
    return inst;
}

static Status restore(Instance *inst, const Core *saved) {
    if (saved == NULL || saved->magic != AGV_STATE_MAGIC) {
        agv_log(inst, AGV_ERROR, "logStatusError", "AGVTrackerNative: not a state of this FMU");
        return AGV_ERROR;
    }
    inst->core = *saved;
    return AGV_OK;
}

static Status save_state(Instance *inst, void **state) {
    Core *copy = *state != NULL ? (Core *)*state : (Core *)malloc(sizeof(Core));
    if (copy == NULL) return AGV_ERROR;
    *copy = inst->core;
    *state = copy;
    return AGV_OK;
}

static Status free_state(void **state) {
    free(*state);
    *state = NULL;
    return AGV_OK;
}

static Status serialize(Instance *inst, const void *state, void *bytes, size_t size) {
    if (size < sizeof(Core)) {
        agv_log(inst, AGV_ERROR, "logStatusError", "AGVTrackerNative: %zu bytes are too few for the state", size);
        return AGV_ERROR;
    }
    memcpy(bytes, state, sizeof(Core));
    return AGV_OK;
}

static Status deserialize(Instance *inst, const char bytes[], size_t size, Core **state) {
    Core copy;
    if (size != sizeof(Core)) {
        agv_log(inst, AGV_ERROR, "logStatusError", "AGVTrackerNative: serialized state of %zu bytes, expected %zu",
                size, sizeof(Core));
        return AGV_ERROR;
    }
    memcpy(&copy, bytes, sizeof copy);
    if (copy.magic != AGV_STATE_MAGIC) {
        agv_log(inst, AGV_ERROR, "logStatusError", "AGVTrackerNative: not a state of this FMU");
        return AGV_ERROR;
    }
    if (*state == NULL) *state = (Core *)malloc(sizeof(Core));
    if (*state == NULL) return AGV_ERROR;
    **state = copy;
    return AGV_OK;
}

/* ================================================================ FMI 2.0 */
#if AGV_FMI_VERSION == 2

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    Instance *inst;
    (void)fmuResourceLocation;
    (void)visible;
    if (functions == NULL || functions->logger == NULL) return NULL;
    if (fmuType != fmi2CoSimulation || fmuGUID == NULL || strcmp(fmuGUID, AGV_GUID) != 0) {
        functions->logger(functions->componentEnvironment, instanceName, fmi2Error, "logStatusError",
                          "AGVTrackerNative: wrong FMU type or GUID");
        return NULL;
    }
    inst = new_instance(instanceName, loggingOn);
    if (inst != NULL) inst->callbacks = *functions;
    return inst;
}

void fmi2FreeInstance(fmi2Component c) { free(c); }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t n, const fmi2String categories[]) {
    (void)n;
    (void)categories;
    ((Instance *)c)->logging_on = loggingOn;
    return fmi2OK;
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    (void)toleranceDefined;
    (void)tolerance;
    (void)stopTimeDefined;
    (void)stopTime;
    ((Instance *)c)->core.time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    (void)c;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) { return (fmi2Status)exit_initialization((Instance *)c); }
fmi2Status fmi2Terminate(fmi2Component c) {
    (void)c;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    core_defaults(&((Instance *)c)->core);
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    return (fmi2Status)get_real((Instance *)c, vr, nvr, value);
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    return (fmi2Status)set_real((Instance *)c, vr, nvr, value);
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    return (fmi2Status)get_saturated((Instance *)c, vr, nvr, value);
}

static fmi2Status no_such_variable(fmi2Component c, size_t nvr) {
    if (nvr == 0) return fmi2OK;
    agv_log((Instance *)c, AGV_ERROR, "logStatusError", "AGVTrackerNative: no variable of this type");
    return fmi2Error;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    (void)vr;
    (void)value;
    return no_such_variable(c, nvr);
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    (void)vr;
    (void)value;
    return no_such_variable(c, nvr);
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    (void)vr;
    (void)value;
    return no_such_variable(c, nvr);
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    (void)vr;
    (void)value;
    return no_such_variable(c, nvr);
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    (void)vr;
    (void)value;
    return no_such_variable(c, nvr);
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) {
    return (fmi2Status)save_state((Instance *)c, state);
}
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) {
    return (fmi2Status)restore((Instance *)c, (const Core *)state);
}
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state) {
    (void)c;
    return (fmi2Status)free_state(state);
}
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size) {
    (void)c;
    (void)state;
    *size = sizeof(Core);
    return fmi2OK;
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte bytes[], size_t size) {
    return (fmi2Status)serialize((Instance *)c, state, bytes, size);
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size, fmi2FMUstate *state) {
    Core *target = (Core *)*state;
    const fmi2Status status = (fmi2Status)deserialize((Instance *)c, bytes, size, &target);
    *state = target;
    return status;
}

static fmi2Status unsupported(fmi2Component c, const char *what) {
    agv_log((Instance *)c, AGV_ERROR, "logStatusError", "AGVTrackerNative: %s is not supported", what);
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
    return (fmi2Status)do_step((Instance *)c, t, h);
}
fmi2Status fmi2CancelStep(fmi2Component c) { return unsupported(c, "fmi2CancelStep"); }
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)s, (void)value;
    return unsupported(c, "fmi2GetStatus");
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    if (s != fmi2LastSuccessfulTime) return unsupported(c, "this fmi2GetRealStatus kind");
    *value = ((Instance *)c)->core.time;
    return fmi2OK;
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s, (void)value;
    return unsupported(c, "fmi2GetIntegerStatus");
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    if (s != fmi2Terminated) return unsupported(c, "this fmi2GetBooleanStatus kind");
    *value = fmi2False;
    return fmi2OK;
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)s, (void)value;
    return unsupported(c, "fmi2GetStringStatus");
}

/* ================================================================ FMI 3.0 */
#else

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate) {
    Instance *inst;
    (void)resourcePath, (void)visible, (void)earlyReturnAllowed, (void)requiredIntermediateVariables;
    (void)nRequiredIntermediateVariables, (void)intermediateUpdate;
    if (instantiationToken == NULL || strcmp(instantiationToken, AGV_GUID) != 0 || eventModeUsed) {
        if (logMessage != NULL)
            logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                       "AGVTrackerNative: wrong instantiation token, or event mode asked for");
        return NULL;
    }
    inst = new_instance(instanceName, loggingOn);
    if (inst != NULL) {
        inst->environment = instanceEnvironment;
        inst->log_message = logMessage;
    }
    return inst;
}

void fmi3FreeInstance(fmi3Instance instance) { free(instance); }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t n, const fmi3String categories[]) {
    (void)n, (void)categories;
    ((Instance *)instance)->logging_on = loggingOn;
    return fmi3OK;
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    (void)toleranceDefined, (void)tolerance, (void)stopTimeDefined, (void)stopTime;
    ((Instance *)instance)->core.time = startTime;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    return (fmi3Status)exit_initialization((Instance *)instance);
}
fmi3Status fmi3Terminate(fmi3Instance instance) {
    (void)instance;
    return fmi3OK;
}
fmi3Status fmi3Reset(fmi3Instance instance) {
    core_defaults(&((Instance *)instance)->core);
    return fmi3OK;
}

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 values[],
                          size_t nValues) {
    if (nValues != nvr) return fmi3Error;
    return (fmi3Status)get_real((Instance *)instance, vr, nvr, values);
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                          const fmi3Float64 values[], size_t nValues) {
    if (nValues != nvr) return fmi3Error;
    return (fmi3Status)set_real((Instance *)instance, vr, nvr, values);
}

fmi3Status fmi3GetBoolean(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Boolean values[],
                          size_t nValues) {
    int flags[AGV_N_VALUES + 1];
    Status status;
    if (nValues != nvr || nvr > AGV_N_VALUES) return fmi3Error;
    status = get_saturated((Instance *)instance, vr, nvr, flags);
    for (size_t i = 0; status == AGV_OK && i < nvr; ++i) values[i] = flags[i] != 0;
    return (fmi3Status)status;
}

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *state) {
    return (fmi3Status)save_state((Instance *)instance, state);
}
fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState state) {
    return (fmi3Status)restore((Instance *)instance, (const Core *)state);
}
fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *state) {
    (void)instance;
    return (fmi3Status)free_state(state);
}
fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState state, size_t *size) {
    (void)instance, (void)state;
    *size = sizeof(Core);
    return fmi3OK;
}
fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState state, fmi3Byte bytes[], size_t size) {
    return (fmi3Status)serialize((Instance *)instance, state, bytes, size);
}
fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte bytes[], size_t size, fmi3FMUState *state) {
    Core *target = (Core *)*state;
    const fmi3Status status = (fmi3Status)deserialize((Instance *)instance, (const char *)bytes, size, &target);
    *state = target;
    return status;
}

fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    (void)instance;
    return fmi3OK;
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint, fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *eventHandlingNeeded,
                      fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    Instance *inst = (Instance *)instance;
    const fmi3Status status = (fmi3Status)do_step(inst, currentCommunicationPoint, communicationStepSize);
    (void)noSetFMUStatePriorToCurrentPoint;
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = fmi3False;
    *lastSuccessfulTime = inst->core.time;
    return status;
}

/* the rest of the FMI 3.0 interface: not offered by this FMU (fmi3Error, with a log line) */
#include "agv_fmi3_unsupported.h"

#endif
