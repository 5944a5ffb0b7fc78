/* ReferenceTrajectory: dxr/dt = Ar xr + B3 v3, stepped exactly for v3 held over the step; up to tN it replays
 * the observed samples when asked to (fmu_hinf.dynamics.sde.reference_next). */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "instance.h"
#include "linalg.h"
#include "timegrid.h"

#define N DIM_n
#define NV3 DIM_nv3
#define SAMPLES DIM_samples

/* Phi and Gamma from one exponential of [[Ar, B3], [0, 0]] h */
static Status propagator(Instance *instance, double h) {
    enum { SIZE = N + NV3 };
    double block[SIZE * SIZE], exponential[SIZE * SIZE];
    int i, j;
    ModelState *m = MODEL;
    if (m->step == h) return STATUS_OK;
    memset(block, 0, sizeof block);
    for (i = 0; i < N; i++) {
        for (j = 0; j < N; j++) block[i * SIZE + j] = REAL(Ar)[i * N + j] * h;
        for (j = 0; j < NV3; j++) block[i * SIZE + N + j] = REAL(B3)[i * NV3 + j] * h;
    }
    if (la_expm(SIZE, block, exponential) != LA_OK)
        return instance_fail(instance, "the matrix exponential of [[Ar, B3], [0, 0]] h is not finite (h = %g)", h);
    for (i = 0; i < N; i++) {
        for (j = 0; j < N; j++) m->Phi[i * N + j] = exponential[i * SIZE + j];
        for (j = 0; j < NV3; j++) m->Gamma[i * NV3 + j] = exponential[i * SIZE + N + j];
    }
    m->step = h;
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

Status model_start(Instance *instance) {
    int i;
    MODEL->step = 0.0;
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
        return STATUS_OK;
    }
    if ((status = propagator(instance, h)) != STATUS_OK) return status;
    for (i = 0; i < N; i++) { /* xr Phi' + v3 Gamma' */
        double sum = 0.0, input = 0.0;
        for (j = 0; j < N; j++) sum += xr[j] * MODEL->Phi[i * N + j];
        for (j = 0; j < NV3; j++) input += v3[j] * MODEL->Gamma[i * NV3 + j];
        next[i] = sum + input;
    }
    for (i = 0; i < N; i++) REAL(xr)[i] = next[i];
    return STATUS_OK;
}

Status model_check(Instance *instance, int variable, int element, double value) {
    (void)instance, (void)variable, (void)element, (void)value;
    return STATUS_OK;
}

void model_after_set(Instance *instance, int variable, int element) {
    (void)element;
    if (variable == V_Ar || variable == V_B3) MODEL->step = 0.0; /* the propagators no longer hold */
}

Status model_before_get(Instance *instance) {
    (void)instance;
    return STATUS_OK;
}

int model_validate(const Instance *instance, char *why, size_t size) {
    const ModelState *m = MODEL;
    if (!(isfinite(m->step) && m->step >= 0.0))
        return snprintf(why, size, "its propagators' step %g is not a step size", m->step), 1;
    if (!instance_finite(N * N, m->Phi) || !instance_finite(N * NV3, m->Gamma))
        return snprintf(why, size, "its propagators Phi, Gamma are not finite"), 1;
    return 0;
}
