/*
 * AGVPlantNative's model: agvfmu.core.DiffDrivePlant in C. The equations (the exact-arc move,
 * the wheel response to lag and acceleration limit, wheel speeds and body velocity) are in
 * agv_plant_equations.h, generated from the core by agvfmu.fmi.native.codegen. By hand, as
 * the C twins of DiffDrivePlant's own lines: the dead-time queue (a ring buffer of commands),
 * the schedule that splits a step where delayed commands start to act (the loop of
 * agvfmu.core.plant.follow_dead_time, with its tolerance generated from the core), the
 * internal sub-steps of DiffDrivePlant._advance, the motor limit of DiffDrivePlant.step and
 * the measurement-noise generator.
 *
 * Noise: xoshiro256** (Blackman and Vigna), seeded by splitmix64 from noise_seed, gives
 * uniform doubles (the top 53 bits); Box-Muller turns each pair into two standard normal
 * numbers, the second kept for the next call, as Python's random.gauss does. The sequence is
 * not Python's (random.Random is a Mersenne Twister): with noise the native plant is
 * statistically, not bit-for-bit, the pythonfmu one; without noise it is bit-for-bit.
 *
 * Statuses: a non-finite wheel input is a Discard that leaves the plant as it was (the step
 * can be retried); so is a step whose outputs would not be finite (it is undone). An invalid
 * parameter is an Error at ExitInitializationMode naming it.
 */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "agv_layer.h"
#include "agv_math.h"
#include "agv_plant_equations.h"
#include "agv_plant_model.h"

typedef struct {
    double due, left, right;
} Command;

typedef struct {
    uint64_t s[4];
    int has_next;
    double next;
} Rng;

struct AgvModelState {
    int configured;
    double x, y, theta;     /* true pose */
    double wl, wr, tl, tr;  /* wheel speeds and their current target */
    double noise[3];        /* this instant's noise on x, y, theta */
    Rng rng;
    Command *queue;         /* commands not yet acting, oldest first, from head */
    size_t head, count, capacity;
    size_t popped;          /* commands promoted during the current step (to undo it) */
};

/* ---------------------------------------------------------------- noise */

static uint64_t splitmix64(uint64_t *x) {
    uint64_t z = (*x += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}

static void rng_seed(Rng *r, int seed) {
    uint64_t x = (uint64_t)(int64_t)seed;
    for (int i = 0; i < 4; ++i) r->s[i] = splitmix64(&x);
    r->has_next = 0;
    r->next = 0.0;
}

static uint64_t rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }

/* xoshiro256**: a uniform double in [0, 1) from the top 53 bits */
static double rng_uniform(Rng *r) {
    uint64_t *s = r->s;
    const uint64_t result = rotl(s[1] * 5u, 7) * 9u, t = s[1] << 17;
    s[2] ^= s[0];
    s[3] ^= s[1];
    s[1] ^= s[2];
    s[0] ^= s[3];
    s[2] ^= t;
    s[3] = rotl(s[3], 45);
    return (double)(result >> 11) * 0x1.0p-53;
}

/* a standard normal number: Box-Muller, in pairs (the second cached), as random.gauss */
static double rng_gauss(Rng *r) {
    double angle, radius;
    if (r->has_next) {
        r->has_next = 0;
        return r->next;
    }
    angle = rng_uniform(r) * 6.283185307179586;
    radius = sqrt(-2.0 * log(1.0 - rng_uniform(r)));
    r->next = sin(angle) * radius;
    r->has_next = 1;
    return cos(angle) * radius;
}

/* DiffDrivePlant._sample_noise */
static void sample_noise(AgvModelState *p, const AgvValues *v) {
    const double position = v->real[AGV_VR_noise_position_std], heading = v->real[AGV_VR_noise_heading_std];
    if (position > 0.0 || heading > 0.0) {
        p->noise[0] = 0.0 + rng_gauss(&p->rng) * position;
        p->noise[1] = 0.0 + rng_gauss(&p->rng) * position;
        p->noise[2] = 0.0 + rng_gauss(&p->rng) * heading;
    }
}

/* ---------------------------------------------------------------- lifecycle */

static AgvModelState *create(void) { return (AgvModelState *)calloc(1, sizeof(AgvModelState)); }

static void destroy(AgvModelState *p) {
    free(p->queue);
    free(p);
}

static int bad(AgvWhy *why, const char *name, const char *rule, double value) {
    snprintf(why->text, sizeof why->text, "%s must be %s, got %.17g", name, rule, value);
    return 1;
}

/* DiffDrivePlant(x0, y0, theta0, Vehicle(wheel_radius, track_width), PlantOptions(...)) */
static AgvStatus configure(AgvModelState *p, const AgvValues *v, double time, AgvWhy *why) {
    static const int options[] = {AGV_VR_wheel_speed_max, AGV_VR_wheel_accel_max, AGV_VR_wheel_lag,
                                  AGV_VR_dead_time,       AGV_VR_v0,              AGV_VR_omega0,
                                  AGV_VR_noise_position_std, AGV_VR_noise_heading_std, AGV_VR_internal_step};
    const double *r = v->real;
    (void)time;
    p->configured = 0;
    for (int vr = AGV_VR_wheel_radius; vr <= AGV_VR_track_width; ++vr)
        if (!isfinite(r[vr]) ? bad(why, AGV_VARIABLES[vr].name, "finite", r[vr])
                             : !(r[vr] > 0.0) && bad(why, AGV_VARIABLES[vr].name, "> 0", r[vr]))
            return AGV_ERROR;
    for (size_t i = 0; i < sizeof options / sizeof options[0]; ++i) {
        const int vr = options[i];
        if (!isfinite(r[vr]) && bad(why, AGV_VARIABLES[vr].name, "finite", r[vr])) return AGV_ERROR;
        if (vr != AGV_VR_v0 && vr != AGV_VR_omega0 && r[vr] < 0.0 && bad(why, AGV_VARIABLES[vr].name, ">= 0", r[vr]))
            return AGV_ERROR;
        if (vr == AGV_VR_noise_heading_std && v->integer[AGV_VR_noise_seed] < 0 &&
            bad(why, "noise_seed", ">= 0", v->integer[AGV_VR_noise_seed]))
            return AGV_ERROR;
    }
    if (!(r[AGV_VR_internal_step] > 0.0) && bad(why, "internal_step", "> 0", r[AGV_VR_internal_step]))
        return AGV_ERROR;
    for (int vr = AGV_VR_x0; vr <= AGV_VR_theta0; ++vr)
        if (!isfinite(r[vr]) && bad(why, AGV_VARIABLES[vr].name, "finite", r[vr])) return AGV_ERROR;
    p->x = r[AGV_VR_x0], p->y = r[AGV_VR_y0], p->theta = r[AGV_VR_theta0];
    agv_wheel_speeds(r[AGV_VR_v0], r[AGV_VR_omega0], r[AGV_VR_wheel_radius], r[AGV_VR_track_width], &p->wl, &p->wr);
    p->tl = p->wl, p->tr = p->wr;
    p->head = p->count = 0;
    rng_seed(&p->rng, v->integer[AGV_VR_noise_seed]);
    p->noise[0] = p->noise[1] = p->noise[2] = 0.0;
    sample_noise(p, v);
    p->configured = 1;
    return AGV_OK;
}

/* measured pose and the body velocity of the wheels' current speeds */
static AgvStatus outputs(AgvModelState *p, AgvValues *v, double time, AgvWhy *why) {
    double *r = v->real;
    (void)time, (void)why;
    r[AGV_VR_x] = p->x + p->noise[0];
    r[AGV_VR_y] = p->y + p->noise[1];
    r[AGV_VR_theta] = p->theta + p->noise[2];
    agv_body_velocity(p->wl, p->wr, r[AGV_VR_wheel_radius], r[AGV_VR_track_width], &r[AGV_VR_v], &r[AGV_VR_omega]);
    return AGV_OK;
}

/* ---------------------------------------------------------------- the dead-time queue */

static int push(AgvModelState *p, Command command) {
    if (p->count == p->capacity) {
        const size_t capacity = p->capacity ? 2 * p->capacity : 64;
        Command *grown = (Command *)malloc(capacity * sizeof(Command));
        if (grown == NULL) return -1;
        for (size_t i = 0; i < p->count; ++i) grown[i] = p->queue[(p->head + i) % p->capacity];
        free(p->queue);
        p->queue = grown, p->capacity = capacity, p->head = 0;
    }
    p->queue[(p->head + p->count) % p->capacity] = command;
    p->count += 1;
    return 0;
}

/* DiffDrivePlant._advance: the wheels and the pose, dt seconds towards the current target */
static void advance(AgvModelState *p, const double *r, double dt) {
    const double radius = r[AGV_VR_wheel_radius], track = r[AGV_VR_track_width];
    const double lag = r[AGV_VR_wheel_lag], accel = r[AGV_VR_wheel_accel_max];
    double wl = p->tl, wr = p->tr, ml, mr, n, sub;
    if (!(lag > 0.0 || accel > 0.0)) {
        p->wl = wl, p->wr = wr;
        agv_plant_move(p->x, p->y, p->theta, wl, wr, dt, radius, track, &p->x, &p->y, &p->theta);
        return;
    }
    n = ceil(dt / r[AGV_VR_internal_step] - 1e-9); /* max(1, math.ceil(dt / o.internal_step - 1e-9)) */
    if (!(n >= 1.0)) n = 1.0;
    sub = dt / n;
    wl = p->wl, wr = p->wr;
    for (double k = 0.0; k < n; k += 1.0) {
        agv_wheel_response(wl, p->tl, sub, lag, accel, &wl, &ml);
        agv_wheel_response(wr, p->tr, sub, lag, accel, &wr, &mr);
        agv_plant_move(p->x, p->y, p->theta, ml, mr, sub, radius, track, &p->x, &p->y, &p->theta);
    }
    p->wl = wl, p->wr = wr;
}

/* agvfmu.core.plant.follow_dead_time on floats, over this queue */
static void follow_dead_time(AgvModelState *p, const double *r, double start, double end, double h) {
    const double tol = AGV_DEAD_TIME_TOLERANCE * h;
    double s = start;
    for (;;) {
        const double due_at = p->count ? p->queue[p->head].due : INFINITY;
        double until;
        if (due_at <= s + tol) { /* promote: the oldest command becomes the target */
            const Command c = p->queue[p->head];
            p->tl = c.left, p->tr = c.right;
            p->head = (p->head + 1) % p->capacity;
            p->count -= 1;
            p->popped += 1;
            continue;
        }
        if (!(s < end - tol)) return;
        until = agv_python_min(end, due_at);
        advance(p, r, until - s);
        s = until;
    }
}

static AgvStatus step(AgvModelState *p, AgvValues *v, double t, double h, AgvWhy *why) {
    const double *r = v->real;
    const double limit = r[AGV_VR_wheel_speed_max];
    double left = r[AGV_VR_omega_left], right = r[AGV_VR_omega_right];
    AgvModelState before = *p;
    Command command;
    for (int vr = AGV_VR_omega_left; vr <= AGV_VR_omega_right; ++vr)
        if (!isfinite(r[vr])) {
            snprintf(why->text, sizeof why->text, "input %s = %g is not finite: the step was not taken",
                     AGV_VARIABLES[vr].name, r[vr]);
            return AGV_DISCARD;
        }
    if (limit > 0.0) { /* DiffDrivePlant.step: min(max(left, -limit), limit) */
        left = agv_python_min(agv_python_max(left, -limit), limit);
        right = agv_python_min(agv_python_max(right, -limit), limit);
    }
    command.due = t + r[AGV_VR_dead_time], command.left = left, command.right = right;
    if (push(p, command) != 0) {
        snprintf(why->text, sizeof why->text, "no memory for the dead-time queue (%zu commands)", p->count);
        return AGV_FATAL;
    }
    before.queue = p->queue, before.capacity = p->capacity, before.head = p->head;
    before.count = p->count - 1;
    p->popped = 0;
    follow_dead_time(p, r, t, t + h, h);
    sample_noise(p, v);
    outputs(p, v, t + h, why);
    for (int vr = AGV_VR_x; vr <= AGV_VR_omega; ++vr)
        if (!isfinite(r[vr])) {
            snprintf(why->text, sizeof why->text, "output %s would be %g: the step was not taken",
                     AGV_VARIABLES[vr].name, r[vr]);
            /* undo: the promoted commands come back, the pushed one goes */
            before.head = (p->head + p->capacity - p->popped % p->capacity) % p->capacity;
            *p = before;
            outputs(p, v, t, why);
            return AGV_DISCARD;
        }
    return AGV_OK;
}

/* ---------------------------------------------------------------- state */

static size_t save(const AgvModelState *p, unsigned char *bytes, size_t capacity) {
    AgvCursor c = {bytes, NULL, capacity, 0, 0};
    agv_put(&c, &p->configured, sizeof p->configured);
    agv_put(&c, &p->x, sizeof p->x);
    agv_put(&c, &p->y, sizeof p->y);
    agv_put(&c, &p->theta, sizeof p->theta);
    agv_put(&c, &p->wl, sizeof p->wl);
    agv_put(&c, &p->wr, sizeof p->wr);
    agv_put(&c, &p->tl, sizeof p->tl);
    agv_put(&c, &p->tr, sizeof p->tr);
    agv_put(&c, p->noise, sizeof p->noise);
    agv_put(&c, &p->rng, sizeof p->rng);
    agv_put(&c, &p->count, sizeof p->count);
    for (size_t i = 0; i < p->count; ++i) agv_put(&c, &p->queue[(p->head + i) % p->capacity], sizeof(Command));
    return c.used;
}

static int load(AgvModelState *p, const AgvValues *v, const unsigned char *bytes, size_t size) {
    AgvCursor c = {NULL, bytes, size, 0, 0};
    AgvModelState copy = {0};
    (void)v;
    agv_take(&c, &copy.configured, sizeof copy.configured);
    agv_take(&c, &copy.x, sizeof copy.x);
    agv_take(&c, &copy.y, sizeof copy.y);
    agv_take(&c, &copy.theta, sizeof copy.theta);
    agv_take(&c, &copy.wl, sizeof copy.wl);
    agv_take(&c, &copy.wr, sizeof copy.wr);
    agv_take(&c, &copy.tl, sizeof copy.tl);
    agv_take(&c, &copy.tr, sizeof copy.tr);
    agv_take(&c, copy.noise, sizeof copy.noise);
    agv_take(&c, &copy.rng, sizeof copy.rng);
    agv_take(&c, &copy.count, sizeof copy.count);
    if (c.failed || copy.count != (size - c.used) / sizeof(Command) || (size - c.used) % sizeof(Command) != 0)
        return -1;
    if (copy.count > 0) {
        copy.queue = (Command *)malloc(copy.count * sizeof(Command));
        if (copy.queue == NULL) return -1;
        agv_take(&c, copy.queue, copy.count * sizeof(Command));
    }
    copy.capacity = copy.count;
    free(p->queue);
    *p = copy;
    return 0;
}

const AgvModel agv_model = {AGV_MODEL_IDENTIFIER, AGV_GUID, AGV_N_VARIABLES, AGV_VARIABLES, 0, 0,
                            create, destroy, configure, outputs, step, save, load};
