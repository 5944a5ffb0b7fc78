/* ExogenousSource: dW over the step that starts at t, drawn for the step the fmu-hinf grid takes from there, and
 * the disturbances held over that step -- the numbers of the engine and the fmpy master, bit for bit. */
#include <math.h>
#include <stdio.h>

#include "instance.h"
#include "signals.h"
#include "timegrid.h"

extern const SignalSpec SIGNAL_SPECS[3]; /* generated from the scenario's disturbances (resources.c) */

static void draw(Instance *instance, double t) {
    ModelState *m = MODEL;
    double point, *outputs[3];
    int k;
    outputs[0] = REAL(v1), outputs[1] = REAL(v2), outputs[2] = REAL(v3);
    grid_locate(m->events, m->event_count, REAL(h)[0], t, &point, &m->drawn_step);
    REAL(dW)[0] = m->sign * stream_normal(&m->brownian) * sqrt(m->drawn_step);
    for (k = 0; k < 3; k++) signal_value(&SIGNAL_SPECS[k], &m->memory[k], m->state[k], point, outputs[k]);
}

Status model_start(Instance *instance) {
    ModelState *m = MODEL;
    unsigned long long seed = (unsigned long long)INTEGER(seed), path = (unsigned long long)INTEGER(path);
    unsigned long long source = BOOLEAN(antithetic) ? path - path % 2 : path;
    int k, segment;
    double most;
    m->sign = BOOLEAN(antithetic) && path % 2 ? -1.0 : 1.0;
    stream_seed(&m->brownian, seed, PURPOSE_BROWNIAN, source);
    for (k = 0; k < 3; k++) signal_start(&SIGNAL_SPECS[k], &m->memory[k], seed, path);
    m->event_count = grid_events(REAL(t_obs), DIM_samples, REAL(T1)[0], REAL(Tf)[0], m->events);
    most = grid_most_steps(m->events, m->event_count, REAL(h)[0], &segment);
    if (!(most <= (double)GRID_MAX_STEPS)) /* refused before any arithmetic on the grid */
        return instance_fail(instance, MESSAGE_GRID_FIELDS ": " MESSAGE_GRID_TOO_FINE, most, REAL(h)[0], m->events[segment],
                             m->events[segment + 1], GRID_MAX_STEPS);
    draw(instance, instance->s.time);
    return STATUS_OK;
}

Status model_step(Instance *instance, double t, double h) {
    Status status = STATUS_OK;
    if (fabs(h - MODEL->drawn_step) > time_tolerance(t + h)) {
        instance_log(instance, STATUS_WARNING, MESSAGE_STEP_VARIANCE, h, t, MODEL->drawn_step);
        status = STATUS_WARNING; /* the call that says it returns it */
    }
    draw(instance, t + h);
    return status;
}

Status model_check(Instance *instance, int variable, int element, double value) {
    /* the parameters' bounds are the interface table's (variables_check); nothing beyond them here */
    (void)instance, (void)variable, (void)element, (void)value;
    return STATUS_OK;
}

void model_after_set(Instance *instance, int variable, int element) { (void)instance, (void)variable, (void)element; }

Status model_before_get(Instance *instance) {
    (void)instance;
    return STATUS_OK;
}

int model_validate(const Instance *instance, char *why, size_t size) {
    const ModelState *m = MODEL;
    int i, segment;
    if (INTEGER(seed) < 0 || INTEGER(path) < 0) return snprintf(why, size, "its seed or path is negative"), 1;
    if (!(REAL(h)[0] > 0.0)) return snprintf(why, size, "its h = %g is not > 0", REAL(h)[0]), 1;
    if (m->sign != 1.0 && m->sign != -1.0 && m->sign != 0.0) return snprintf(why, size, "its sign is %g", m->sign), 1;
    if (!(isfinite(m->drawn_step) && m->drawn_step >= 0.0))
        return snprintf(why, size, "its drawn step %g is not a step size", m->drawn_step), 1;
    if (m->event_count < 0 || m->event_count > DIM_samples + 2)
        return snprintf(why, size, "its event count %d is not within 0 ... %d", m->event_count, DIM_samples + 2), 1;
    for (i = 0; i < m->event_count; i++)
        if (!isfinite(m->events[i]) || (i && !(m->events[i] > m->events[i - 1])))
            return snprintf(why, size, "its grid events are not finite and increasing"), 1;
    if (m->event_count && !(grid_most_steps(m->events, m->event_count, REAL(h)[0], &segment) <= (double)GRID_MAX_STEPS))
        return snprintf(why, size, "its grid has more steps than it holds"), 1;
    for (i = 0; i < 3; i++)
        if ((m->memory[i].started != 0 && m->memory[i].started != 1) || !isfinite(m->memory[i].last_time) ||
            !instance_finite(DIM_nv, m->state[i]))
            return snprintf(why, size, "the memory of signal v%d is not one it can have", i + 1), 1;
    return 0;
}
