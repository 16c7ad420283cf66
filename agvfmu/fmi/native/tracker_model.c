/*
 * AGVTrackerNative's model: the backstepping tracker, nothing else. The equations are in
 * agv_tracker_law.h (generated from agvfmu.core by agvfmu.fmi.native.codegen); the variable
 * table in agv_tracker_model.h (generated from agvfmu.fmi.interface.TRACKER); the FMI layer
 * in fmi2.c / fmi3.c and agv_instance.c.
 *
 * Behaviour (the pythonfmu AGVTracker's):
 *   - outputs depend directly on the inputs: read after the inputs are set, they are the
 *     command for that communication point;
 *   - a non-finite input, or a law that overflows to a non-finite output on finite inputs:
 *     zero outputs, and DoStep returns Discard naming the input or the output; the next step
 *     with finite inputs is normal again (a discarded step still moves the time on);
 *   - an invalid parameter (a gain, wheel radius or track width <= 0, a negative limit, or
 *     a non-finite value): Error from ExitInitializationMode naming it.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "agv_layer.h"
#include "agv_tracker_law.h"
#include "agv_tracker_model.h"

#define N_INPUTS 10
#define FIRST_PARAMETER 10
#define N_PARAMETERS 7
#define FIRST_OUTPUT 17
#define N_REAL_OUTPUTS 7

struct AgvModelState {
    int bad_input;  /* value reference of the first non-finite input, or -1 */
    int bad_output; /* value reference of the first non-finite output, or -1 */
};

static AgvModelState *create(void) {
    AgvModelState *s = (AgvModelState *)calloc(1, sizeof(AgvModelState));
    if (s != NULL) s->bad_input = s->bad_output = -1;
    return s;
}

static void destroy(AgvModelState *s) { free(s); }

static AgvStatus configure(AgvModelState *s, const AgvValues *v, double time, AgvWhy *why) {
    (void)s, (void)time;
    for (int i = 0; i < N_PARAMETERS; ++i) {
        const double value = v->real[FIRST_PARAMETER + i];
        const int positive = FIRST_PARAMETER + i != AGV_VR_wheel_speed_max; /* declared min > 0 */
        if (!isfinite(value) || (positive ? !(value > 0.0) : !(value >= 0.0))) {
            snprintf(why->text, sizeof why->text, "%s must be %s, got %g", AGV_VARIABLES[FIRST_PARAMETER + i].name,
                     positive ? "> 0" : ">= 0", value);
            return AGV_ERROR;
        }
    }
    return AGV_OK;
}

static AgvStatus outputs(AgvModelState *s, AgvValues *v, double time, AgvWhy *why) {
    AgvTrackerOutput out;
    double *o = v->real + FIRST_OUTPUT;
    (void)time, (void)why;
    s->bad_input = s->bad_output = -1;
    for (int i = 0; i < N_INPUTS && s->bad_input < 0; ++i)
        if (!isfinite(v->real[i])) s->bad_input = i;
    if (s->bad_input < 0) {
        agv_tracker_equations(v->real, v->real + FIRST_PARAMETER, &out);
        o[0] = out.omega_left, o[1] = out.omega_right, o[2] = out.v_cmd, o[3] = out.omega_cmd;
        o[4] = out.x_e, o[5] = out.y_e, o[6] = out.theta_e;
        v->integer[AGV_VR_saturated] = out.saturated;
        for (int i = 0; i < N_REAL_OUTPUTS && s->bad_output < 0; ++i)
            if (!isfinite(o[i])) s->bad_output = FIRST_OUTPUT + i;
    }
    if (s->bad_input >= 0 || s->bad_output >= 0) {
        for (int i = 0; i < N_REAL_OUTPUTS; ++i) o[i] = 0.0;
        v->integer[AGV_VR_saturated] = 0;
    }
    return AGV_OK;
}

static AgvStatus step(AgvModelState *s, AgvValues *v, double t, double h, AgvWhy *why) {
    (void)t, (void)h;
    if (s->bad_input >= 0) {
        snprintf(why->text, sizeof why->text, "input %s = %g is not finite: zero wheel speeds were commanded",
                 AGV_VARIABLES[s->bad_input].name, v->real[s->bad_input]);
        return AGV_DISCARD;
    }
    if (s->bad_output >= 0) {
        snprintf(why->text, sizeof why->text,
                 "the law gives a non-finite %s on finite inputs (it overflowed): zero wheel speeds were commanded",
                 AGV_VARIABLES[s->bad_output].name);
        return AGV_DISCARD;
    }
    return AGV_OK;
}

static size_t save(const AgvModelState *s, unsigned char *bytes, size_t capacity) {
    if (bytes != NULL && capacity >= sizeof *s) memcpy(bytes, s, sizeof *s);
    return sizeof *s;
}

static int load(AgvModelState *s, const AgvValues *v, const unsigned char *bytes, size_t size) {
    (void)v;
    if (size != sizeof *s) return -1;
    memcpy(s, bytes, sizeof *s);
    return 0;
}

const AgvModel agv_model = {AGV_MODEL_IDENTIFIER, AGV_GUID, AGV_N_VARIABLES, AGV_VARIABLES, 1, 1,
                            create, destroy, configure, outputs, step, save, load};
