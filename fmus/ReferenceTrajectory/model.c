/* ReferenceTrajectory: dxr/dt = Ar xr + B3 v3, stepped exactly for v3 held over the step; up to tN it replays
 * the observed samples when asked to; from each change time on it follows that change's Ar and B3, and jumps to its
 * state where told (fmu_hinf.dynamics.sde.ReferenceSchedule). */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "instance.h"
#include "linalg.h"
#include "timegrid.h"

#define N DIM_n
#define NV3 DIM_nv3
#define SAMPLES DIM_samples
#define CHANGES DIM_changes

/* The matrices of a segment of the schedule: Ar, B3 from t0, then those of each change (the change variables exist
   only in the FMU of a reference that changes). */
#if CHANGES
#define SEGMENT_AR(segment) ((segment) ? REAL(Ar_changes) + (size_t)((segment) - 1) * N * N : REAL(Ar))
#define SEGMENT_B3(segment) ((segment) ? REAL(B3_changes) + (size_t)((segment) - 1) * N * NV3 : REAL(B3))
#else
#define SEGMENT_AR(segment) REAL(Ar)
#define SEGMENT_B3(segment) REAL(B3)
#endif

/* the segment of the step that starts at t: a change at t already applies */
static int segment_at(Instance *instance, double t) {
    int started = 0;
#if CHANGES
    int c;
    for (c = 0; c < CHANGES; c++)
        if (t >= REAL(change_times)[c] || same_time(t, REAL(change_times)[c])) started++;
#else
    (void)instance, (void)t;
#endif
    return started;
}

/* Phi and Gamma from one exponential of [[Ar, B3], [0, 0]] h (on the heap: for n = 64 the two blocks are 256 kB) */
static Status propagator(Instance *instance, int segment, double h) {
    enum { SIZE = N + NV3 };
    const double *Ar = SEGMENT_AR(segment), *B3 = SEGMENT_B3(segment);
    double *block, *exponential;
    int i, j, failed;
    ModelState *m = MODEL;
    if (m->step == h && m->segment == segment) return STATUS_OK;
    block = (double *)calloc((size_t)SIZE * SIZE, sizeof(double));
    exponential = (double *)malloc((size_t)SIZE * SIZE * sizeof(double));
    if (!block || !exponential) {
        free(block);
        free(exponential);
        return instance_fail(instance, "DoStep failed: out of memory");
    }
    for (i = 0; i < N; i++) {
        for (j = 0; j < N; j++) block[i * SIZE + j] = Ar[i * N + j] * h;
        for (j = 0; j < NV3; j++) block[i * SIZE + N + j] = B3[i * NV3 + j] * h;
    }
    failed = la_expm(SIZE, block, exponential) != LA_OK;
    if (!failed) {
        for (i = 0; i < N; i++) {
            for (j = 0; j < N; j++) m->Phi[i * N + j] = exponential[i * SIZE + j];
            for (j = 0; j < NV3; j++) m->Gamma[i * NV3 + j] = exponential[i * SIZE + N + j];
        }
        m->step = h;
        m->segment = segment;
    }
    free(block);
    free(exponential);
    if (failed)
        return instance_fail(instance, "the matrix exponential of [[Ar, B3], [0, 0]] h is not finite (h = %g)", h);
    return STATUS_OK;
}

/* the observed reference at t: the sample itself at a sample time, linear between samples */
static void replay(Instance *instance, double t, double *xr) {
    const double *times = REAL(t_obs), *samples = REAL(Xr_obs);
    int nearest = 0, k, i;
    for (k = 1; k < SAMPLES; k++)
        if (fabs(times[k] - t) < fabs(times[nearest] - t)) nearest = k;
    for (i = 0; i < N; i++)
        xr[i] = same_time(times[nearest], t) ? samples[i * SAMPLES + nearest]
                                             : interpolate(t, times, samples + i * SAMPLES, SAMPLES, 1);
}

/* a change with a new state in (t, t + h] sets it at t + h (the last such change wins) */
static void reset(Instance *instance, double t, double h) {
#if CHANGES
    int c, i;
    for (c = 0; c < CHANGES; c++) {
        double time = REAL(change_times)[c];
        if (BOOLEAN_AT(reset_changes, c) && t < time && !same_time(t, time) &&
            (time <= t + h || same_time(time, t + h)))
            for (i = 0; i < N; i++) REAL(xr)[i] = REAL(xr_changes)[c * N + i];
    }
#else
    (void)instance, (void)t, (void)h;
#endif
}

Status model_start(Instance *instance) {
    int i;
#if CHANGES
    int c;
    double tN = REAL(t_obs)[SAMPLES - 1];
    for (c = 0; c < CHANGES; c++) /* the first out of order, as the Python FMU names it */
        if (!(REAL(change_times)[c] > (c ? REAL(change_times)[c - 1] : tN)))
            return instance_fail(instance, MESSAGE_CHANGE_ORDER, c + 1, REAL(change_times)[c], tN);
#endif
    MODEL->step = 0.0;
    MODEL->segment = 0;
    for (i = 0; i < N; i++) REAL(xr)[i] = REAL(xr0)[i];
    return STATUS_OK;
}

Status model_step(Instance *instance, double t, double h) {
    double next[N], tN = REAL(t_obs)[SAMPLES - 1];
    const double *xr = REAL(xr), *v3 = REAL(v3);
    int i, j;
    Status status;
    if (BOOLEAN(replay) && (t + h <= tN || same_time(t + h, tN))) {
        replay(instance, t + h, REAL(xr));
    } else {
        if ((status = propagator(instance, segment_at(instance, t), h)) != STATUS_OK) return status;
        for (i = 0; i < N; i++) { /* xr Phi' + v3 Gamma' */
            double sum = 0.0, input = 0.0;
            for (j = 0; j < N; j++) sum += xr[j] * MODEL->Phi[i * N + j];
            for (j = 0; j < NV3; j++) input += v3[j] * MODEL->Gamma[i * NV3 + j];
            next[i] = sum + input;
        }
        for (i = 0; i < N; i++) REAL(xr)[i] = next[i];
    }
    reset(instance, t, h);
    return STATUS_OK;
}

Status model_check(Instance *instance, int variable, int element, double value) {
    (void)instance, (void)variable, (void)element, (void)value;
    return STATUS_OK;
}

void model_after_set(Instance *instance, int variable, int element) {
    (void)element;
    /* the propagators no longer hold */
    if (variable == V_Ar || variable == V_B3) MODEL->step = 0.0;
#if CHANGES
    if (variable == V_Ar_changes || variable == V_B3_changes) MODEL->step = 0.0;
#endif
}

Status model_before_get(Instance *instance) {
    (void)instance;
    return STATUS_OK;
}

int model_validate(const Instance *instance, char *why, size_t size) {
    const ModelState *m = MODEL;
    if (!(isfinite(m->step) && m->step >= 0.0))
        return snprintf(why, size, "its propagators' step %g is not a step size", m->step), 1;
    if (m->segment < 0 || m->segment > CHANGES)
        return snprintf(why, size, "its propagators' segment %d is not one of 0 ... %d", m->segment, CHANGES), 1;
    if (!instance_finite(N * N, m->Phi) || !instance_finite(N * NV3, m->Gamma))
        return snprintf(why, size, "its propagators Phi, Gamma are not finite"), 1;
    return 0;
}
