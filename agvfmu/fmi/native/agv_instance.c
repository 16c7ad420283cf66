/*
 * The FMI state machine of the native FMUs, once for FMI 2.0 and 3.0 (fmi2.c and fmi3.c map
 * their entry points onto it), in the manner of the Modelica Reference FMUs: every call states
 * the states it is allowed in; a call in another state is refused with Error and a log line
 * naming the call and the state. Any Error moves the instance to the error state, where only
 * getting values, restoring an FMU state, reset and free remain; Fatal (memory exhausted)
 * allows nothing but free.
 *
 * Which variable may be set when follows its causality and variability: parameters are fixed
 * (settable while instantiated and in initialization mode), inputs are continuous (settable
 * in step mode as well), outputs never. Values may be read from initialization mode on, and
 * in FMI 3.0 while instantiated too (as the Reference FMUs allow). A step past the stop time
 * given to fmi2SetupExperiment or fmi3EnterInitializationMode is an Error.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "agv_layer.h"

#define AGV_SNAPSHOT_MAGIC 0x53564741u /* "AGVS" */

static const char *const PHASE_NAMES[] = {"instantiated", "initializationMode", "stepMode",
                                          "terminated", "error", "fatal"};

const char *agv_phase_name(const AgvInstance *inst) {
    return inst->phase == AGV_STEP_MODE ? inst->step_phase_name : PHASE_NAMES[inst->phase];
}

void agv_log(AgvInstance *inst, AgvStatus status, const char *format, ...) {
    static const char *const categories[] = {"logAll", "logStatusWarning", "logStatusDiscard", "logStatusError",
                                             "logStatusFatal"};
    char text[1200];
    int n;
    va_list args;
    if (inst == NULL || (!inst->logging_on && status == AGV_OK)) return;
    n = snprintf(text, sizeof text, "%s: ", agv_model.identifier);
    va_start(args, format);
    vsnprintf(text + n, sizeof text - (size_t)n, format, args);
    va_end(args);
    inst->emit(inst, status, categories[status], text);
}

AgvStatus agv_result(AgvInstance *inst, AgvStatus status) {
    if (status == AGV_FATAL)
        inst->phase = AGV_FATAL_STATE;
    else if (status == AGV_ERROR && inst->phase != AGV_FATAL_STATE)
        inst->phase = AGV_ERROR_STATE;
    return status;
}

AgvStatus agv_allowed(AgvInstance *inst, const char *call, unsigned mask) {
    if (mask & AGV_MASK(inst->phase)) return AGV_OK;
    agv_log(inst, AGV_ERROR, "%s is not allowed in state %s", call, agv_phase_name(inst));
    if (inst->phase == AGV_FATAL_STATE) return AGV_FATAL;
    return agv_result(inst, AGV_ERROR);
}

static void set_defaults(AgvInstance *inst) {
    for (size_t vr = 0; vr < agv_model.n_variables; ++vr) {
        const AgvVariable *v = &agv_model.variables[vr];
        inst->values.real[vr] = v->type == AGV_REAL ? v->start : 0.0;
        inst->values.integer[vr] = v->type == AGV_REAL || v->type == AGV_STRING ? 0 : (int)v->start;
        free(inst->values.string[vr]);
        inst->values.string[vr] = NULL;
        if (v->type == AGV_STRING) {
            inst->values.string[vr] = (char *)malloc(strlen(v->start_string) + 1);
            if (inst->values.string[vr] != NULL) strcpy(inst->values.string[vr], v->start_string);
        }
    }
    inst->phase = AGV_INSTANTIATED;
    inst->time = 0.0;
    inst->stop_defined = 0;
    inst->stop_time = 0.0;
    inst->configured = inst->invalid = 0;
    inst->dirty = 1;
}

static int strings_ok(const AgvInstance *inst) {
    for (size_t vr = 0; vr < agv_model.n_variables; ++vr)
        if (agv_model.variables[vr].type == AGV_STRING && inst->values.string[vr] == NULL) return 0;
    return 1;
}

AgvInstance *agv_instance_new(const char *name, int logging_on, const char *step_phase_name, AgvEmit emit) {
    const size_t n = agv_model.n_variables;
    AgvInstance *inst = (AgvInstance *)calloc(1, sizeof(AgvInstance));
    if (inst == NULL) return NULL;
    inst->values.real = (double *)calloc(n, sizeof(double));
    inst->values.integer = (int *)calloc(n, sizeof(int));
    inst->values.string = (char **)calloc(n, sizeof(char *));
    inst->model = agv_model.create();
    snprintf(inst->name, sizeof inst->name, "%s", name != NULL ? name : agv_model.identifier);
    inst->logging_on = logging_on;
    inst->step_phase_name = step_phase_name;
    inst->emit = emit;
    if (inst->values.real == NULL || inst->values.integer == NULL || inst->values.string == NULL ||
        inst->model == NULL) {
        agv_instance_free(inst);
        return NULL;
    }
    set_defaults(inst);
    if (!strings_ok(inst)) {
        agv_instance_free(inst);
        return NULL;
    }
    return inst;
}

void agv_instance_free(AgvInstance *inst) {
    if (inst == NULL) return;
    if (inst->values.string != NULL)
        for (size_t vr = 0; vr < agv_model.n_variables; ++vr) free(inst->values.string[vr]);
    free(inst->values.real);
    free(inst->values.integer);
    free(inst->values.string);
    if (inst->model != NULL) agv_model.destroy(inst->model);
    free(inst);
}

/* ---------------------------------------------------------------- lifecycle */

AgvStatus agv_set_experiment(AgvInstance *inst, double start_time, int stop_defined, double stop_time) {
    inst->time = start_time;
    inst->stop_defined = stop_defined;
    inst->stop_time = stop_time;
    inst->dirty = 1;
    return AGV_OK;
}

AgvStatus agv_enter_initialization(AgvInstance *inst, const char *call) {
    AgvStatus status = agv_allowed(inst, call, AGV_MASK(AGV_INSTANTIATED));
    if (status != AGV_OK) return status;
    inst->phase = AGV_INITIALIZATION_MODE;
    return AGV_OK;
}

static AgvStatus configure(AgvInstance *inst) {
    AgvWhy why = {{0}};
    const AgvStatus status = agv_model.configure(inst->model, &inst->values, inst->time, &why);
    inst->configured = status == AGV_OK;
    inst->invalid = status != AGV_OK;
    inst->dirty = 1;
    if (status != AGV_OK) agv_log(inst, status, "invalid parameter: %s", why.text);
    return status;
}

AgvStatus agv_exit_initialization(AgvInstance *inst, const char *call) {
    AgvStatus status = agv_allowed(inst, call, AGV_MASK(AGV_INITIALIZATION_MODE));
    if (status != AGV_OK) return status;
    status = configure(inst); /* always afresh, from the parameters as they are now */
    if (status != AGV_OK) return agv_result(inst, status);
    inst->phase = AGV_STEP_MODE;
    return AGV_OK;
}

/* the outputs for the current values; Error (logged) if the model cannot be built */
static AgvStatus refresh(AgvInstance *inst, const char *call) {
    AgvWhy why = {{0}};
    AgvStatus status;
    if (inst->invalid || (!inst->configured && configure(inst) != AGV_OK)) {
        agv_log(inst, AGV_ERROR, "%s: the outputs cannot be computed with an invalid parameter", call);
        return AGV_ERROR;
    }
    if (!inst->dirty) return AGV_OK;
    status = agv_model.outputs(inst->model, &inst->values, inst->time, &why);
    if (status != AGV_OK) {
        agv_log(inst, status, "%s: %s", call, why.text);
        return status;
    }
    inst->dirty = 0;
    return AGV_OK;
}

AgvStatus agv_do_step(AgvInstance *inst, const char *call, double t, double h) {
    AgvWhy why = {{0}};
    const double tolerance = 1e-10 * fmax(1.0, fabs(inst->time));
    AgvStatus status = agv_allowed(inst, call, AGV_MASK(AGV_STEP_MODE));
    if (status != AGV_OK) return status;
    if (!(isfinite(h) && h > 0.0)) {
        agv_log(inst, AGV_ERROR, "%s: step size %.17g s refused: it must be > 0", call, h);
        return agv_result(inst, AGV_ERROR);
    }
    if (!(isfinite(t) && fabs(t - inst->time) <= tolerance)) {
        agv_log(inst, AGV_ERROR, "%s: communication point t = %.17g s refused: the FMU is at t = %.17g s", call, t,
                inst->time);
        return agv_result(inst, AGV_ERROR);
    }
    if (inst->stop_defined && t + h > inst->stop_time + 1e-10 * fmax(1.0, fabs(inst->stop_time))) {
        agv_log(inst, AGV_ERROR, "%s: a step from t = %.17g s to %.17g s goes past the stop time %.17g s", call, t,
                t + h, inst->stop_time);
        return agv_result(inst, AGV_ERROR);
    }
    if (agv_model.outputs_depend_on_inputs && (status = refresh(inst, call)) != AGV_OK)
        return agv_result(inst, status);
    status = agv_model.step(inst->model, &inst->values, t, h, &why);
    if (status == AGV_OK || (status == AGV_DISCARD && agv_model.discard_advances_time)) {
        inst->time = t + h;
        inst->dirty = 0; /* a step leaves the outputs current */
    }
    if (status != AGV_OK) agv_log(inst, status, "step at t = %.17g s: %s", t, why.text);
    return agv_result(inst, status);
}

AgvStatus agv_terminate(AgvInstance *inst, const char *call) {
    AgvStatus status = agv_allowed(inst, call, AGV_MASK(AGV_STEP_MODE));
    if (status != AGV_OK) return status;
    inst->phase = AGV_TERMINATED;
    return AGV_OK;
}

AgvStatus agv_reset(AgvInstance *inst, const char *call) {
    AgvModelState *fresh;
    AgvStatus status = agv_allowed(inst, call, AGV_ANY_BUT_FATAL);
    if (status != AGV_OK) return status;
    fresh = agv_model.create();
    if (fresh == NULL) return agv_result(inst, AGV_FATAL);
    agv_model.destroy(inst->model);
    inst->model = fresh;
    set_defaults(inst);
    return strings_ok(inst) ? AGV_OK : agv_result(inst, AGV_FATAL);
}

/* ---------------------------------------------------------------- values */

#define AGV_GETTABLE (AGV_MASK(AGV_INITIALIZATION_MODE) | AGV_MASK(AGV_STEP_MODE) | AGV_MASK(AGV_TERMINATED) | \
                      AGV_MASK(AGV_ERROR_STATE))
#define AGV_SETTABLE (AGV_MASK(AGV_INSTANTIATED) | AGV_MASK(AGV_INITIALIZATION_MODE) | AGV_MASK(AGV_STEP_MODE))

static const char *const TYPE_NAMES[] = {"Real", "Integer", "Boolean", "String"};

/* the variable of a value reference, or NULL (time, or none) */
static const AgvVariable *variable_of(unsigned vr) {
    return vr >= AGV_FIRST_VR && vr - AGV_FIRST_VR < agv_model.n_variables ? &agv_model.variables[vr - AGV_FIRST_VR]
                                                                           : NULL;
}

static int is_time(const AgvInstance *inst, unsigned vr) { return inst->fmi3 && vr == AGV_TIME_VR; }

/* Error unless vr is a variable of this type (the FMI 3.0 time is a Real) */
static AgvStatus check_type(AgvInstance *inst, const char *call, unsigned vr, AgvType type) {
    const AgvVariable *v = variable_of(vr);
    if (v != NULL && v->type == type) return AGV_OK;
    if (type == AGV_REAL && is_time(inst, vr)) return AGV_OK;
    agv_log(inst, AGV_ERROR, "%s: no %s variable has value reference %u", call, TYPE_NAMES[type], vr);
    return AGV_ERROR;
}

static AgvStatus begin_get(AgvInstance *inst, const char *call, AgvType type, const unsigned vr[], size_t n) {
    AgvStatus status = agv_allowed(inst, call, AGV_GETTABLE | (inst->fmi3 ? AGV_MASK(AGV_INSTANTIATED) : 0u));
    int outputs = 0;
    if (status != AGV_OK) return status;
    for (size_t i = 0; i < n; ++i) {
        if (check_type(inst, call, vr[i], type) != AGV_OK) return agv_result(inst, AGV_ERROR);
        outputs |= !is_time(inst, vr[i]) && variable_of(vr[i])->causality == AGV_OUTPUT;
    }
    return outputs ? agv_result(inst, refresh(inst, call)) : AGV_OK;
}

/* Error unless every vr may be set now: its type, and its causality against the state */
static AgvStatus begin_set(AgvInstance *inst, const char *call, AgvType type, const unsigned vr[], size_t n) {
    AgvStatus status = agv_allowed(inst, call, AGV_SETTABLE);
    if (status != AGV_OK) return status;
    for (size_t i = 0; i < n; ++i) {
        const AgvVariable *v;
        if (check_type(inst, call, vr[i], type) != AGV_OK || is_time(inst, vr[i])) {
            if (is_time(inst, vr[i])) agv_log(inst, AGV_ERROR, "%s: time cannot be set", call);
            return agv_result(inst, AGV_ERROR);
        }
        v = variable_of(vr[i]);
        if (v->causality == AGV_OUTPUT) {
            agv_log(inst, AGV_ERROR, "%s: %s is an output and cannot be set", call, v->name);
            return agv_result(inst, AGV_ERROR);
        }
        if (v->causality == AGV_PARAMETER && inst->phase == AGV_STEP_MODE) {
            agv_log(inst, AGV_ERROR, "%s: parameter %s is fixed: set it before exitInitializationMode", call,
                    v->name);
            return agv_result(inst, AGV_ERROR);
        }
    }
    return AGV_OK;
}

static void after_set(AgvInstance *inst, const unsigned vr[], size_t n) {
    for (size_t i = 0; i < n; ++i) {
        if (variable_of(vr[i])->causality == AGV_PARAMETER)
            inst->configured = inst->invalid = 0, inst->dirty = 1;
        else if (agv_model.outputs_depend_on_inputs)
            inst->dirty = 1;
    }
}

AgvStatus agv_get_real(AgvInstance *inst, const char *call, const unsigned vr[], size_t n, double value[]) {
    AgvStatus status = begin_get(inst, call, AGV_REAL, vr, n);
    if (status != AGV_OK) return status;
    for (size_t i = 0; i < n; ++i) value[i] = is_time(inst, vr[i]) ? inst->time : inst->values.real[vr[i] - AGV_FIRST_VR];
    return AGV_OK;
}

AgvStatus agv_set_real(AgvInstance *inst, const char *call, const unsigned vr[], size_t n, const double value[]) {
    AgvStatus status = begin_set(inst, call, AGV_REAL, vr, n);
    if (status != AGV_OK) return status;
    for (size_t i = 0; i < n; ++i) inst->values.real[vr[i] - AGV_FIRST_VR] = value[i];
    after_set(inst, vr, n);
    return AGV_OK;
}

AgvStatus agv_get_integer(AgvInstance *inst, const char *call, AgvType type, const unsigned vr[], size_t n,
                          int value[]) {
    AgvStatus status = begin_get(inst, call, type, vr, n);
    if (status != AGV_OK) return status;
    for (size_t i = 0; i < n; ++i) value[i] = inst->values.integer[vr[i] - AGV_FIRST_VR];
    return AGV_OK;
}

AgvStatus agv_set_integer(AgvInstance *inst, const char *call, AgvType type, const unsigned vr[], size_t n,
                          const int value[]) {
    AgvStatus status = begin_set(inst, call, type, vr, n);
    if (status != AGV_OK) return status;
    for (size_t i = 0; i < n; ++i)
        inst->values.integer[vr[i] - AGV_FIRST_VR] = type == AGV_BOOLEAN ? value[i] != 0 : value[i];
    after_set(inst, vr, n);
    return AGV_OK;
}

AgvStatus agv_get_string(AgvInstance *inst, const char *call, const unsigned vr[], size_t n, const char *value[]) {
    AgvStatus status = begin_get(inst, call, AGV_STRING, vr, n);
    if (status != AGV_OK) return status;
    for (size_t i = 0; i < n; ++i) value[i] = inst->values.string[vr[i] - AGV_FIRST_VR];
    return AGV_OK;
}

AgvStatus agv_set_string(AgvInstance *inst, const char *call, const unsigned vr[], size_t n,
                         const char *const value[]) {
    AgvStatus status = begin_set(inst, call, AGV_STRING, vr, n);
    if (status != AGV_OK) return status;
    for (size_t i = 0; i < n; ++i) {
        const char *text = value[i] != NULL ? value[i] : "";
        char *copy = (char *)malloc(strlen(text) + 1);
        if (copy == NULL) return agv_result(inst, AGV_FATAL);
        strcpy(copy, text);
        free(inst->values.string[vr[i] - AGV_FIRST_VR]);
        inst->values.string[vr[i] - AGV_FIRST_VR] = copy;
    }
    after_set(inst, vr, n);
    return AGV_OK;
}

/* ---------------------------------------------------------------- FMU state */

void agv_put(AgvCursor *c, const void *data, size_t size) {
    if (c->bytes != NULL && c->used + size <= c->capacity) memcpy(c->bytes + c->used, data, size);
    c->used += size;
}

void agv_take(AgvCursor *c, void *data, size_t size) {
    if (c->failed || c->used + size > c->capacity) {
        c->failed = 1;
        memset(data, 0, size);
        return;
    }
    memcpy(data, c->in + c->used, size);
    c->used += size;
}

/* the whole instance as bytes (the size needed; written only if it fits) */
static size_t save(const AgvInstance *inst, unsigned char *bytes, size_t capacity) {
    AgvCursor c = {bytes, NULL, capacity, 0, 0};
    const unsigned magic = AGV_SNAPSHOT_MAGIC, phase = (unsigned)inst->phase;
    const size_t n = agv_model.n_variables, guid = strlen(agv_model.guid);
    size_t model_size = agv_model.save(inst->model, NULL, 0);
    agv_put(&c, &magic, sizeof magic);
    agv_put(&c, agv_model.guid, guid);
    agv_put(&c, &phase, sizeof phase);
    agv_put(&c, &inst->time, sizeof inst->time);
    agv_put(&c, &inst->configured, sizeof(int));
    agv_put(&c, &inst->invalid, sizeof(int));
    agv_put(&c, inst->values.real, n * sizeof(double));
    agv_put(&c, inst->values.integer, n * sizeof(int));
    for (size_t vr = 0; vr < n; ++vr) {
        if (agv_model.variables[vr].type != AGV_STRING) continue;
        const size_t length = strlen(inst->values.string[vr]);
        agv_put(&c, &length, sizeof length);
        agv_put(&c, inst->values.string[vr], length);
    }
    agv_put(&c, &model_size, sizeof model_size);
    if (bytes != NULL && c.used + model_size <= capacity) agv_model.save(inst->model, bytes + c.used, model_size);
    return c.used + model_size;
}

/* restore from bytes; 0 on success, else the instance is unchanged */
static int load(AgvInstance *inst, const unsigned char *bytes, size_t size) {
    AgvCursor c = {NULL, bytes, size, 0, 0};
    const size_t n = agv_model.n_variables, guid = strlen(agv_model.guid);
    unsigned magic = 0, phase = 0;
    int configured = 0, invalid = 0;
    double time = 0.0, *real = (double *)malloc(n * sizeof(double));
    int *integer = (int *)malloc(n * sizeof(int));
    char **string = (char **)calloc(n, sizeof(char *));
    char token[64] = {0};
    size_t model_size = 0;
    AgvValues values;
    int ok = real != NULL && integer != NULL && string != NULL && guid < sizeof token;
    if (ok) {
        agv_take(&c, &magic, sizeof magic);
        agv_take(&c, token, guid);
        agv_take(&c, &phase, sizeof phase);
        agv_take(&c, &time, sizeof time);
        agv_take(&c, &configured, sizeof configured);
        agv_take(&c, &invalid, sizeof invalid);
        agv_take(&c, real, n * sizeof(double));
        agv_take(&c, integer, n * sizeof(int));
        ok = !c.failed && magic == AGV_SNAPSHOT_MAGIC && strcmp(token, agv_model.guid) == 0 &&
             phase <= AGV_ERROR_STATE;
    }
    for (size_t vr = 0; ok && vr < n; ++vr) {
        size_t length = 0;
        if (agv_model.variables[vr].type != AGV_STRING) continue;
        agv_take(&c, &length, sizeof length);
        ok = !c.failed && length <= size - c.used && (string[vr] = (char *)malloc(length + 1)) != NULL;
        if (ok) {
            agv_take(&c, string[vr], length);
            string[vr][length] = '\0';
        }
    }
    if (ok) {
        agv_take(&c, &model_size, sizeof model_size);
        ok = !c.failed && model_size == size - c.used;
    }
    values.real = real, values.integer = integer, values.string = string;
    if (ok) ok = agv_model.load(inst->model, &values, bytes + c.used, model_size) == 0;
    if (ok) {
        for (size_t vr = 0; vr < n; ++vr) {
            free(inst->values.string[vr]);
            inst->values.string[vr] = string[vr];
            string[vr] = NULL;
        }
        memcpy(inst->values.real, real, n * sizeof(double));
        memcpy(inst->values.integer, integer, n * sizeof(int));
        inst->phase = (AgvPhase)phase;
        inst->time = time;
        inst->configured = configured;
        inst->invalid = invalid;
        inst->dirty = 1;
    }
    if (string != NULL)
        for (size_t vr = 0; vr < n; ++vr) free(string[vr]);
    free(real);
    free(integer);
    free(string);
    return ok ? 0 : -1;
}

#define AGV_STATE_GETTABLE (AGV_MASK(AGV_INSTANTIATED) | AGV_MASK(AGV_INITIALIZATION_MODE) | \
                            AGV_MASK(AGV_STEP_MODE) | AGV_MASK(AGV_TERMINATED))

AgvStatus agv_get_state(AgvInstance *inst, const char *call, AgvSnapshot **state) {
    AgvStatus status = agv_allowed(inst, call, AGV_STATE_GETTABLE);
    size_t size;
    AgvSnapshot *snapshot;
    if (status != AGV_OK) return status;
    size = save(inst, NULL, 0);
    snapshot = (AgvSnapshot *)realloc(*state, offsetof(AgvSnapshot, bytes) + size);
    if (snapshot == NULL) return agv_result(inst, AGV_FATAL);
    snapshot->size = size;
    save(inst, snapshot->bytes, size);
    *state = snapshot;
    return AGV_OK;
}

AgvStatus agv_set_state(AgvInstance *inst, const char *call, const AgvSnapshot *state) {
    AgvStatus status = agv_allowed(inst, call, AGV_STATE_GETTABLE | AGV_MASK(AGV_ERROR_STATE));
    if (status != AGV_OK) return status;
    if (state == NULL || load(inst, state->bytes, state->size) != 0) {
        agv_log(inst, AGV_ERROR, "%s: not a state of this FMU", call);
        return agv_result(inst, AGV_ERROR);
    }
    return AGV_OK;
}

AgvStatus agv_free_state(AgvInstance *inst, const char *call, AgvSnapshot **state) {
    AgvStatus status = agv_allowed(inst, call, AGV_ANY_BUT_FATAL);
    if (status != AGV_OK) return status;
    if (state != NULL) {
        free(*state);
        *state = NULL;
    }
    return AGV_OK;
}

AgvStatus agv_serialized_size(AgvInstance *inst, const char *call, const AgvSnapshot *state, size_t *size) {
    AgvStatus status = agv_allowed(inst, call, AGV_ANY_BUT_FATAL);
    if (status != AGV_OK) return status;
    if (state == NULL) {
        agv_log(inst, AGV_ERROR, "%s: no FMU state given", call);
        return agv_result(inst, AGV_ERROR);
    }
    *size = state->size;
    return AGV_OK;
}

AgvStatus agv_serialize(AgvInstance *inst, const char *call, const AgvSnapshot *state, unsigned char *bytes,
                        size_t size) {
    AgvStatus status = agv_allowed(inst, call, AGV_ANY_BUT_FATAL);
    if (status != AGV_OK) return status;
    if (state == NULL || size < state->size) {
        agv_log(inst, AGV_ERROR, "%s: %zu bytes are too few for the state", call, size);
        return agv_result(inst, AGV_ERROR);
    }
    memcpy(bytes, state->bytes, state->size);
    return AGV_OK;
}

AgvStatus agv_deserialize(AgvInstance *inst, const char *call, const unsigned char *bytes, size_t size,
                          AgvSnapshot **state) {
    AgvSnapshot *snapshot;
    AgvStatus status = agv_allowed(inst, call, AGV_ANY_BUT_FATAL);
    unsigned magic = 0;
    if (status != AGV_OK) return status;
    if (size > sizeof magic) memcpy(&magic, bytes, sizeof magic);
    if (magic != AGV_SNAPSHOT_MAGIC || size < sizeof magic + strlen(agv_model.guid) ||
        memcmp(bytes + sizeof magic, agv_model.guid, strlen(agv_model.guid)) != 0) {
        agv_log(inst, AGV_ERROR, "%s: not a serialized state of this FMU", call);
        return agv_result(inst, AGV_ERROR);
    }
    snapshot = (AgvSnapshot *)realloc(*state, offsetof(AgvSnapshot, bytes) + size);
    if (snapshot == NULL) return agv_result(inst, AGV_FATAL);
    snapshot->size = size;
    memcpy(snapshot->bytes, bytes, size);
    *state = snapshot;
    return AGV_OK;
}
