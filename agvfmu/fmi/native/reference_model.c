/*
 * AGVReferenceNative's model: agvfmu.core.make_reference in C, a constant-curvature motion
 * or a route of lines and arcs with start and stop ramps, chosen by the String parameter
 * `route`, or by its numeric table (route_length_i, route_radius_i, route_angle_i). The equations (ConstantCurvature.sample, Route.progress and Route.sample, the
 * segments' lengths and curvatures, the loop of Route.__post_init__ that joins them, the
 * duration) are in agv_reference_equations.h, generated from the core by
 * agvfmu.fmi.native.codegen. By hand: the route grammar (the C twin of
 * agvfmu.core.parse_route, with Python's float syntax), the validation and its messages, the
 * bisection that finds the segment (Python's bisect.bisect_right) and math.fsum (agv_math.h).
 *
 * The outputs are functions of time: after DoStep(t, h) they are the reference at t + h; a
 * step whose outputs would not be finite is a Discard, and the time stays.
 */
#include <ctype.h>
#include <locale.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "agv_layer.h"
#include "agv_math.h"
#include "agv_reference_equations.h"
#include "agv_reference_model.h"

#define N_OUTPUTS 7

struct AgvModelState {
    int configured, route; /* route: 1 for a route, 0 for constant curvature */
    size_t n;
    double *length, *kappa, *x, *y, *theta, *s; /* per segment: length, curvature, start pose, start s */
    double total, duration;
};

static AgvModelState *create(void) { return (AgvModelState *)calloc(1, sizeof(AgvModelState)); }

static void clear(AgvModelState *m) {
    free(m->length);
    m->length = m->kappa = m->x = m->y = m->theta = m->s = NULL;
    m->n = 0;
    m->configured = m->route = 0;
}

static void destroy(AgvModelState *m) {
    clear(m);
    free(m);
}

static int is_space(char c) { return c == ' ' || (c >= '\t' && c <= '\r'); }

/* Python's float(word) for a word without white space: 1 on success */
static int parse_float(const char *word, size_t size, double *out) {
    char text[512], *end;
    size_t n = 0, i = 0;
    int digits = 0, previous_digit = 0;
    const char point = localeconv()->decimal_point[0];
    if (size == 0 || size >= sizeof text) return 0;
    if (word[i] == '+' || word[i] == '-') text[n++] = word[i++];
    {
        const char *rest = word + i;
        const size_t left = size - i;
        static const char *const words[] = {"inf", "infinity", "nan"};
        for (int w = 0; w < 3; ++w) {
            const size_t length = strlen(words[w]);
            size_t k = 0;
            while (k < length && k < left && tolower((unsigned char)rest[k]) == words[w][k]) ++k;
            if (k == length && left == length) {
                *out = w == 2 ? NAN : INFINITY;
                if (text[0] == '-' && n == 1) *out = -*out;
                return 1;
            }
        }
    }
    /* digitpart ['.' [digitpart]] | '.' digitpart, then an optional exponent; '_' only between digits */
    for (int part = 0; part < 3 && i < size; ++part) {
        if (part == 1) {
            if (word[i] != '.') continue;
            text[n++] = point, ++i, previous_digit = 0;
        } else if (part == 2) {
            if (word[i] != 'e' && word[i] != 'E') return 0;
            if (!digits) return 0;
            text[n++] = 'e', ++i, previous_digit = 0;
            if (i < size && (word[i] == '+' || word[i] == '-')) text[n++] = word[i++];
            if (i >= size) return 0;
        }
        while (i < size) {
            if (isdigit((unsigned char)word[i])) {
                text[n++] = word[i++], previous_digit = 1;
                if (part < 2) digits = 1;
            } else if (word[i] == '_' && previous_digit && i + 1 < size && isdigit((unsigned char)word[i + 1])) {
                ++i, previous_digit = 0;
            } else {
                break;
            }
        }
        if (part == 2 && !previous_digit) return 0;
    }
    if (i != size || !digits) return 0;
    text[n] = '\0';
    *out = strtod(text, &end);
    return *end == '\0';
}

/* Python's repr of the stripped part, for messages */
static void quoted(char *into, size_t room, const char *part, size_t size) {
    while (size > 0 && is_space(*part)) ++part, --size;
    while (size > 0 && is_space(part[size - 1])) --size;
    snprintf(into, room, "'%.*s'", (int)(size > 200 ? 200 : size), part);
}

static int fail(AgvWhy *why, const char *format, const char *a, double x) {
    snprintf(why->text, sizeof why->text, format, a, x);
    return -1;
}

/* agvfmu.core.parse_route into segment lengths and curvatures (grown as needed); 0 on success */
static int parse_route(AgvModelState *m, const char *spec, AgvWhy *why) {
    size_t capacity = 0, number = 0;
    const char *part = spec;
    for (;;) {
        const char *stop = strchr(part, ';');
        const size_t size = stop != NULL ? (size_t)(stop - part) : strlen(part);
        const char *words[4];
        size_t lengths[4], count = 0, i = 0;
        double values[3];
        char where[260];
        ++number;
        while (i < size) { /* part.split() */
            while (i < size && is_space(part[i])) ++i;
            if (i >= size) break;
            if (count < 4) words[count] = part + i;
            while (i < size && !is_space(part[i])) ++i;
            if (count < 4) lengths[count] = (size_t)(part + i - words[count]);
            ++count;
        }
        quoted(where, sizeof where, part, size);
        if (count > 0) {
            char kind[8] = {0};
            int numbers = 1;
            for (size_t k = 0; k < lengths[0] && k < 7; ++k) kind[k] = (char)tolower((unsigned char)words[0][k]);
            for (size_t k = 1; k < count && k < 4; ++k) numbers &= parse_float(words[k], lengths[k], &values[k - 1]);
            if (count <= 4 && !numbers) {
                snprintf(why->text, sizeof why->text, "route segment %zu (%s): numbers expected", number, where);
                return -1;
            }
            if (m->n == capacity) {
                double *grown = (double *)realloc(m->length, 2 * (capacity + 8) * sizeof(double));
                if (grown == NULL) return fail(why, "%sno memory for the route", "", 0.0);
                memmove(grown + capacity + 8, grown + capacity, capacity * sizeof(double));
                m->length = grown, m->kappa = grown + capacity + 8, capacity += 8;
            }
            if (lengths[0] == 4 && strcmp(kind, "line") == 0 && count == 2) {
                if (!isfinite(values[0])) return fail(why, "route segment %s: Line.length must be finite, got %g", where, values[0]);
                if (!(values[0] > 0.0)) return fail(why, "route segment %s: Line.length must be > 0, got %g", where, values[0]);
                agv_line_segment(values[0], &m->length[m->n], &m->kappa[m->n]);
            } else if (lengths[0] == 3 && strcmp(kind, "arc") == 0 && count == 3) {
                const double angle = agv_radians(values[1]);
                if (!isfinite(values[0])) return fail(why, "route segment %s: Arc.radius must be finite, got %g", where, values[0]);
                if (!(values[0] > 0.0)) return fail(why, "route segment %s: Arc.radius must be > 0, got %g", where, values[0]);
                if (!isfinite(angle)) return fail(why, "route segment %s: Arc.angle must be finite, got %g", where, angle);
                if (angle == 0.0) return fail(why, "route segment %s: Arc.angle must not be 0 (use a Line)%.0g", where, 0.0);
                agv_arc_segment(values[0], angle, &m->length[m->n], &m->kappa[m->n]);
            } else {
                snprintf(why->text, sizeof why->text,
                         "route segment %zu (%s): expected 'line LENGTH' or 'arc RADIUS ANGLE_DEG'", number, where);
                return -1;
            }
            m->n += 1;
        }
        if (stop == NULL) break;
        part = stop + 1;
    }
    if (m->n == 0) return fail(why, "route '%.200s' has no segments%.0g", spec, 0.0);
    {   /* one block for the arrays: lengths, curvatures, then the starts */
        const size_t n = m->n;
        double *all = (double *)malloc(6 * n * sizeof(double));
        if (all == NULL) return fail(why, "%sno memory for the route", "", 0.0);
        memcpy(all, m->length, n * sizeof(double));
        memcpy(all + n, m->kappa, n * sizeof(double));
        free(m->length);
        m->length = all, m->kappa = all + n, m->x = all + 2 * n, m->y = all + 3 * n, m->theta = all + 4 * n;
        m->s = all + 5 * n;
    }
    return 0;
}

/* agvfmu.core.route_from_table on the table parameters: 0 on success (m->n = 0 for an empty table) */
#define ROWS ((size_t)(AGV_VR_route_radius_1 - AGV_VR_route_length_1))
static int table_route(AgvModelState *m, const AgvValues *v, AgvWhy *why) {
    const double *length = v->real + AGV_VR_route_length_1, *radius = v->real + AGV_VR_route_radius_1;
    const double *angle = v->real + AGV_VR_route_angle_1;
    double lengths[ROWS], kappas[ROWS], *all;
    size_t n = 0, ended = 0;
    for (size_t row = 0; row < ROWS; ++row) {
        char where[64];
        if (length[row] == 0.0 && radius[row] == 0.0 && angle[row] == 0.0) {
            if (!ended) ended = row + 1;
            continue;
        }
        if (ended) {
            snprintf(why->text, sizeof why->text,
                     "route table row %zu follows the empty row %zu: rows must be consecutive", row + 1, ended);
            return -1;
        }
        snprintf(where, sizeof where, "route table row %zu", row + 1);
        if (radius[row] == 0.0 && angle[row] == 0.0) {
            if (!isfinite(length[row])) return fail(why, "%s: Line.length must be finite, got %g", where, length[row]);
            if (!(length[row] > 0.0)) return fail(why, "%s: Line.length must be > 0, got %g", where, length[row]);
            agv_line_segment(length[row], &lengths[n], &kappas[n]);
        } else if (length[row] != 0.0) {
            snprintf(why->text, sizeof why->text,
                     "route table row %zu (%.17g, %.17g, %.17g): a line is (length, 0, 0), an arc (0, radius, angle)",
                     row + 1, length[row], radius[row], angle[row]);
            return -1;
        } else {
            if (!isfinite(radius[row])) return fail(why, "%s: Arc.radius must be finite, got %g", where, radius[row]);
            if (!(radius[row] > 0.0)) return fail(why, "%s: Arc.radius must be > 0, got %g", where, radius[row]);
            if (!isfinite(angle[row])) return fail(why, "%s: Arc.angle must be finite, got %g", where, angle[row]);
            if (angle[row] == 0.0) return fail(why, "%s: Arc.angle must not be 0 (use a Line)%.0g", where, 0.0);
            agv_arc_segment(radius[row], angle[row], &lengths[n], &kappas[n]);
        }
        n += 1;
    }
    if (n == 0) return 0;
    all = (double *)malloc(6 * n * sizeof(double));
    if (all == NULL) return fail(why, "%sno memory for the route", "", 0.0);
    memcpy(all, lengths, n * sizeof(double));
    memcpy(all + n, kappas, n * sizeof(double));
    m->length = all, m->kappa = all + n, m->x = all + 2 * n, m->y = all + 3 * n, m->theta = all + 4 * n;
    m->s = all + 5 * n, m->n = n;
    return 0;
}

static int check_finite(AgvWhy *why, const AgvValues *v, int vr) {
    if (isfinite(v->real[vr])) return 0;
    return fail(why, "%s must be finite, got %g", AGV_VARIABLES[vr].name, v->real[vr]);
}

/* agvfmu.core.make_reference(x_ref0, y_ref0, theta_ref0, v_ref0, omega_ref0, route, ramp_time), the
 * route given as the string or as the table (agv_reference.py's AGVReference._model) */
static AgvStatus configure(AgvModelState *m, const AgvValues *v, double time, AgvWhy *why) {
    const char *spec = v->string[AGV_VR_route];
    const double *r = v->real;
    const char *c = spec;
    (void)time;
    clear(m);
    if (table_route(m, v, why) != 0) return clear(m), AGV_ERROR;
    while (*c != '\0' && is_space(*c)) ++c;
    if (m->n > 0 && *c != '\0') {
        snprintf(why->text, sizeof why->text, "route is set both as a string and as the route table: set one of them");
        return clear(m), AGV_ERROR;
    }
    if (*c == '\0' && m->n == 0) { /* ConstantCurvature: every field finite */
        for (int vr = AGV_VR_x_ref0; vr <= AGV_VR_omega_ref0; ++vr)
            if (check_finite(why, v, vr)) return AGV_ERROR;
        m->configured = 1;
        return AGV_OK;
    }
    if (m->n == 0 && parse_route(m, spec, why) != 0) {
        clear(m);
        return AGV_ERROR;
    }
    for (int vr = AGV_VR_x_ref0; vr <= AGV_VR_theta_ref0; ++vr)
        if (check_finite(why, v, vr)) return clear(m), AGV_ERROR;
    if (check_finite(why, v, AGV_VR_v_ref0) ||
        (!(r[AGV_VR_v_ref0] > 0.0) && fail(why, "%s (a route's cruise speed) must be > 0, got %g", "v_ref0",
                                            r[AGV_VR_v_ref0])))
        return clear(m), AGV_ERROR;
    if (check_finite(why, v, AGV_VR_ramp_time) ||
        (r[AGV_VR_ramp_time] < 0.0 && fail(why, "%s must be >= 0, got %g", "ramp_time", r[AGV_VR_ramp_time])))
        return clear(m), AGV_ERROR;
    m->total = agv_fsum(m->length, m->n);
    if (!isfinite(m->total)) return fail(why, "%sthe route's length overflows%.0g", "", 0.0), clear(m), AGV_ERROR;
    if (m->total < r[AGV_VR_v_ref0] * r[AGV_VR_ramp_time]) {
        snprintf(why->text, sizeof why->text,
                 "route of %g m is shorter than its two ramps need (v_ref0 * ramp_time = %g m)", m->total,
                 r[AGV_VR_v_ref0] * r[AGV_VR_ramp_time]);
        return clear(m), AGV_ERROR;
    }
    {   /* Route.__post_init__: each segment's start, joined by the generated loop body */
        double x = r[AGV_VR_x_ref0], y = r[AGV_VR_y_ref0], theta = r[AGV_VR_theta_ref0], s = 0.0;
        for (size_t i = 0; i < m->n; ++i) {
            m->x[i] = x, m->y[i] = y, m->theta[i] = theta, m->s[i] = s;
            agv_route_join(x, y, theta, s, m->length[i], m->kappa[i], &x, &y, &theta, &s);
        }
    }
    agv_route_duration(m->total, r[AGV_VR_v_ref0], r[AGV_VR_ramp_time], &m->duration);
    m->route = 1;
    m->configured = 1;
    return AGV_OK;
}

/* the reference at time t: x, y, theta, v, omega, dv, domega */
static void sample(const AgvModelState *m, const double *r, double t, double out[N_OUTPUTS]) {
    double *o = out;
    if (!m->route) {
        agv_constant_curvature(t, r[AGV_VR_x_ref0], r[AGV_VR_y_ref0], r[AGV_VR_theta_ref0], r[AGV_VR_v_ref0],
                               r[AGV_VR_omega_ref0], 0.0, &o[0], &o[1], &o[2], &o[3], &o[4], &o[5], &o[6]);
    } else {
        double s, v, dv;
        size_t lo = 0, hi = m->n, i;
        agv_route_progress(t, r[AGV_VR_v_ref0], r[AGV_VR_ramp_time], 0.0, m->duration, m->total, &s, &v, &dv);
        while (lo < hi) { /* bisect.bisect_right(self._s_starts, s) */
            const size_t mid = (lo + hi) / 2;
            if (s < m->s[mid])
                hi = mid;
            else
                lo = mid + 1;
        }
        i = lo == 0 ? 0 : lo - 1; /* max(0, min(bisect_right(...) - 1, len(segments) - 1)) */
        if (i > m->n - 1) i = m->n - 1;
        agv_route_sample(s, v, dv, m->x[i], m->y[i], m->theta[i], m->kappa[i], m->s[i], &o[0], &o[1], &o[2], &o[3],
                         &o[4], &o[5], &o[6]);
    }
}

static AgvStatus outputs(AgvModelState *m, AgvValues *v, double time, AgvWhy *why) {
    (void)why;
    sample(m, v->real, time, v->real + AGV_VR_x_ref);
    return AGV_OK;
}

static AgvStatus step(AgvModelState *m, AgvValues *v, double t, double h, AgvWhy *why) {
    double out[N_OUTPUTS];
    sample(m, v->real, t + h, out);
    for (int i = 0; i < N_OUTPUTS; ++i)
        if (!isfinite(out[i])) {
            snprintf(why->text, sizeof why->text, "output %s would be %g at t = %.17g s: the step was not taken",
                     AGV_VARIABLES[AGV_VR_x_ref + i].name, out[i], t + h);
            return AGV_DISCARD;
        }
    memcpy(v->real + AGV_VR_x_ref, out, sizeof out);
    return AGV_OK;
}

/* the state is the parameters (restored by the layer) and whether the model was built */
static size_t save(const AgvModelState *m, unsigned char *bytes, size_t capacity) {
    if (bytes != NULL && capacity >= sizeof m->configured) memcpy(bytes, &m->configured, sizeof m->configured);
    return sizeof m->configured;
}

static int load(AgvModelState *m, const AgvValues *v, const unsigned char *bytes, size_t size) {
    int configured;
    AgvWhy why;
    if (size != sizeof configured) return -1;
    memcpy(&configured, bytes, sizeof configured);
    clear(m);
    if (configured && configure(m, v, 0.0, &why) != AGV_OK) return -1;
    return 0;
}

const AgvModel agv_model = {AGV_MODEL_IDENTIFIER, AGV_GUID, AGV_N_VARIABLES, AGV_VARIABLES, 0, 0,
                            create, destroy, configure, outputs, step, save, load};
