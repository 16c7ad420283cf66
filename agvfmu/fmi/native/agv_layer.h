/*
 * The native FMUs' shared layer: what the FMI 2.0 and 3.0 entry points (fmi2.c, fmi3.c), the
 * instance state machine (agv_instance.c) and the three models (tracker_model.c,
 * plant_model.c, reference_model.c) agree on. A model holds only its model: it validates its
 * parameters, computes its outputs and takes a step; everything FMI (states, which call is
 * allowed when, which variable may be set when, FMU state snapshots, logging) is here once.
 */
#ifndef AGV_LAYER_H
#define AGV_LAYER_H

#include <stddef.h>

/* the statuses, numbered as fmi2Status and fmi3Status are */
typedef enum { AGV_OK = 0, AGV_WARNING = 1, AGV_DISCARD = 2, AGV_ERROR = 3, AGV_FATAL = 4 } AgvStatus;
typedef enum { AGV_REAL, AGV_INTEGER, AGV_BOOLEAN, AGV_STRING } AgvType;
typedef enum { AGV_INPUT, AGV_PARAMETER, AGV_OUTPUT } AgvCausality;

/* value references (agvfmu.fmi.interface): a variable's is its index + AGV_FIRST_VR; FMI 3.0's time
 * is AGV_TIME_VR (FMI 2.0 declares no time), as in the Reference FMUs */
#define AGV_FIRST_VR 1u
#define AGV_TIME_VR 0u

/* one declared variable (generated from agvfmu.fmi.interface), at index vr - AGV_FIRST_VR */
typedef struct {
    const char *name;
    AgvType type;
    AgvCausality causality;
    double start;             /* Real, Integer, Boolean start */
    const char *start_string; /* String start, else NULL */
} AgvVariable;

/* every variable's value, by value reference (Integer and Boolean in `integer`) */
typedef struct {
    double *real;
    int *integer;
    char **string;
} AgvValues;

/* what a model may say about a call: a line of text for the log */
typedef struct {
    char text[1024];
} AgvWhy;

typedef struct AgvModelState AgvModelState;

typedef struct {
    const char *identifier;
    const char *guid;
    size_t n_variables;
    const AgvVariable *variables;
    int outputs_depend_on_inputs; /* direct feedthrough: setting an input changes the outputs */
    int discard_advances_time;    /* a discarded step still moves the time on (stateless models) */
    AgvModelState *(*create)(void);
    void (*destroy)(AgvModelState *);
    /* check the parameters and build the model from them (error text in why) */
    AgvStatus (*configure)(AgvModelState *, const AgvValues *, double time, AgvWhy *why);
    /* write the outputs at `time` into the values */
    AgvStatus (*outputs)(AgvModelState *, AgvValues *, double time, AgvWhy *why);
    /* one step from t to t + h; on OK the outputs in the values are those at t + h */
    AgvStatus (*step)(AgvModelState *, AgvValues *, double t, double h, AgvWhy *why);
    /* the model's evolving state as bytes: the size needed (written only if capacity allows) */
    size_t (*save)(const AgvModelState *, unsigned char *bytes, size_t capacity);
    /* restore what save wrote (the values are restored already); 0 on success */
    int (*load)(AgvModelState *, const AgvValues *, const unsigned char *bytes, size_t size);
} AgvModel;

extern const AgvModel agv_model; /* defined by the model's file */

/* the FMI states, as in the Reference FMUs */
typedef enum {
    AGV_INSTANTIATED,
    AGV_INITIALIZATION_MODE,
    AGV_STEP_MODE,
    AGV_TERMINATED,
    AGV_ERROR_STATE,
    AGV_FATAL_STATE
} AgvPhase;
#define AGV_MASK(phase) (1u << (phase))
#define AGV_ANY_BUT_FATAL (AGV_MASK(AGV_FATAL_STATE) - 1u)

typedef struct AgvInstance AgvInstance;
typedef void (*AgvEmit)(AgvInstance *, AgvStatus, const char *category, const char *text);

struct AgvInstance {
    AgvPhase phase;
    double time;
    int configured; /* the model was built from the current parameters */
    int invalid;    /* building it failed */
    int dirty;      /* the outputs in values are stale */
    AgvValues values;
    AgvModelState *model;
    char name[256];
    int logging_on;
    const char *step_phase_name; /* "stepComplete" (FMI 2.0) or "stepMode" (FMI 3.0) */
    int fmi3;                    /* time is a variable, values may be read when instantiated */
    int stop_defined;            /* a stop time was given: no step goes past it */
    double stop_time;
    AgvEmit emit;
    void *environment; /* the host's logger and its environment (set by fmi2.c / fmi3.c) */
    void *logger;
};

AgvInstance *agv_instance_new(const char *name, int logging_on, const char *step_phase_name, AgvEmit emit);
void agv_instance_free(AgvInstance *inst);
void agv_log(AgvInstance *inst, AgvStatus status, const char *format, ...);
/* OK if `call` is allowed in the current state, else the status to return (logged) */
AgvStatus agv_allowed(AgvInstance *inst, const char *call, unsigned mask);
/* record a returned status: an error moves the instance to the error state, fatal to fatal */
AgvStatus agv_result(AgvInstance *inst, AgvStatus status);
const char *agv_phase_name(const AgvInstance *inst);

AgvStatus agv_set_experiment(AgvInstance *inst, double start_time, int stop_defined, double stop_time);
AgvStatus agv_enter_initialization(AgvInstance *inst, const char *call);
AgvStatus agv_exit_initialization(AgvInstance *inst, const char *call);
AgvStatus agv_do_step(AgvInstance *inst, const char *call, double t, double h);
AgvStatus agv_terminate(AgvInstance *inst, const char *call);
AgvStatus agv_reset(AgvInstance *inst, const char *call);

AgvStatus agv_get_real(AgvInstance *inst, const char *call, const unsigned vr[], size_t n, double value[]);
AgvStatus agv_set_real(AgvInstance *inst, const char *call, const unsigned vr[], size_t n, const double value[]);
AgvStatus agv_get_integer(AgvInstance *inst, const char *call, AgvType type, const unsigned vr[], size_t n,
                          int value[]);
AgvStatus agv_set_integer(AgvInstance *inst, const char *call, AgvType type, const unsigned vr[], size_t n,
                          const int value[]);
AgvStatus agv_get_string(AgvInstance *inst, const char *call, const unsigned vr[], size_t n, const char *value[]);
AgvStatus agv_set_string(AgvInstance *inst, const char *call, const unsigned vr[], size_t n,
                         const char *const value[]);

/* FMU state: one allocated snapshot of everything (phase, time, values, the model's state) */
typedef struct {
    size_t size;
    unsigned char bytes[1];
} AgvSnapshot;
AgvStatus agv_get_state(AgvInstance *inst, const char *call, AgvSnapshot **state);
AgvStatus agv_set_state(AgvInstance *inst, const char *call, const AgvSnapshot *state);
AgvStatus agv_free_state(AgvInstance *inst, const char *call, AgvSnapshot **state);
AgvStatus agv_serialized_size(AgvInstance *inst, const char *call, const AgvSnapshot *state, size_t *size);
AgvStatus agv_serialize(AgvInstance *inst, const char *call, const AgvSnapshot *state, unsigned char *bytes,
                        size_t size);
AgvStatus agv_deserialize(AgvInstance *inst, const char *call, const unsigned char *bytes, size_t size,
                          AgvSnapshot **state);

/* helpers for the models' save/load: a cursor over bytes that never writes or reads past them */
typedef struct {
    unsigned char *bytes;
    const unsigned char *in;
    size_t capacity, used;
    int failed;
} AgvCursor;
void agv_put(AgvCursor *c, const void *data, size_t size);
void agv_take(AgvCursor *c, void *data, size_t size);

#endif
