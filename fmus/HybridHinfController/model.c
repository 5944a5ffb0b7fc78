/* HybridHinfController: records xr at the observation times, estimates Ar and designs K2, K3 at tN, switches to
 * K3 at T1 (fmu_hinf.dynamics.controller). Its outputs answer a complete set of inputs: read after every element
 * of x and xr was set at t, they are u(t); read before that, they answer the previous point. */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "instance.h"
#include "synthesis.h"
#include "timegrid.h"

#define N DIM_n
#define NU DIM_nu
#define NV DIM_nv
#define SAMPLES DIM_samples

static DesignProblem problem(Instance *instance) {
    DesignProblem p;
    p.n = N, p.nu = NU, p.nv1 = DIM_nv1, p.nv2 = DIM_nv2, p.nv3 = DIM_nv3;
    p.A = REAL(A), p.B = REAL(B), p.B1 = REAL(B1), p.A1 = REAL(A1), p.B2 = REAL(B2), p.B3 = REAL(B3);
    p.Q = REAL(Q), p.R = REAL(R);
    p.rho = REAL(rho)[0], p.discount = REAL(discount)[0], p.margin = REAL(margin)[0];
    p.estimator = INTEGER(estimator), p.theorem3 = INTEGER(theorem3);
    return p;
}

static int any_nonzero(const double *values, int count) {
    int i;
    for (i = 0; i < count; i++)
        if (values[i] != 0.0) return 1;
    return 0;
}

/* at tN: the given gains, or Theorem 1 on the samples and Theorems 2 and 3 */
static Status design(Instance *instance) {
    ModelState *m = MODEL;
    DesignProblem p = problem(instance);
    Status warned = STATUS_OK;
    if (BOOLEAN(use_given_gains)) {
        memcpy(REAL(K2), REAL(K2_given), sizeof(double) * NU * 2 * N);
        memcpy(REAL(K3), REAL(K3_given), sizeof(double) * NU * N);
        m->worst_case = any_nonzero(REAL(P2_given), 4 * N * N);
        if (m->worst_case && (worst_case_gain(&p, REAL(P2_given), m->L2) || worst_case_gain(&p, REAL(P3_given), m->L3)))
            return instance_fail(instance, "P2_given, P3_given: rho^2 I - B2~'P B2~ is singular, so the worst-case "
                                 "disturbance is not defined");
    } else {
        DesignResult r;
        char message[1024];
        if (INTEGER(method) != METHOD_RICCATI)
            return instance_fail(instance, "method = %d rejected: the LMI route needs an SDP solver, which the native "
                                 "controller does not carry; use method = %d (riccati) or give the gains "
                                 "(use_given_gains)", INTEGER(method), METHOD_RICCATI);
        if (m->recorded < SAMPLES)
            return instance_fail(instance, "observation: only %d of %d samples were recorded before tN", m->recorded,
                                 SAMPLES);
        r.Ar_hat = REAL(Ar_hat), r.K2 = REAL(K2), r.K3 = REAL(K3), r.L2 = m->L2, r.L3 = m->L3;
        {
            double P2[4 * N * N], P3[4 * N * N];
            int failed;
            r.P2 = P2, r.P3 = P3, r.rank_deficient = 0;
            failed = design_from_samples(&p, SAMPLES, m->sample_times, m->samples, &r, message, sizeof message);
            /* the warning comes first: it is often the reason the design then fails */
            if (r.rank_deficient) {
                instance_log(instance, STATUS_WARNING, "observation.Xr: Xr Xr' has rank < n = %d; the estimate is "
                             "the minimum-norm least-squares solution and is not unique", N);
                warned = STATUS_WARNING;
            }
            if (failed) return instance_fail(instance, "the design at tN failed: %s", message);
        }
        m->worst_case = 1;
        REAL(cert2_max_eig)[0] = r.cert2_max_eig, REAL(cert3_max_eig)[0] = r.cert3_max_eig;
        REAL(cert2_min_eig_M)[0] = r.cert2_min_eig_M, REAL(cert3_min_eig_M)[0] = r.cert3_min_eig_M;
        REAL(rho_K3)[0] = r.rho_K3;
    }
    m->designed = 1;
    return warned;
}

/* every sample so far was taken at its observation time */
static int sampled_on_time(Instance *instance) {
    return !memcmp(MODEL->sample_times, REAL(t_obs), sizeof(double) * (size_t)MODEL->recorded);
}

/* records the sample due at t; a warning (said once) when the first sample is taken late */
static Status observe(Instance *instance, double t, const double *xr) {
    ModelState *m = MODEL;
    Status status = STATUS_OK;
    double due;
    if (m->recorded && same_time(t, m->sample_times[m->recorded - 1]) && !m->designed) {
        memcpy(m->samples + (m->recorded - 1) * N, xr, sizeof(double) * N); /* newer inputs at the same time */
        return STATUS_OK;
    }
    if (m->recorded >= SAMPLES) return STATUS_OK;
    due = REAL(t_obs)[m->recorded];
    if (t >= due - time_tolerance(due)) {
        /* a master that accumulates t += h arrives at 0.20000000000000004: that is the sample time */
        int on_time = same_time(t, due);
        if (!on_time && sampled_on_time(instance)) {
            instance_log(instance, STATUS_WARNING, MESSAGE_LATE_SAMPLE, m->recorded, due, t, t - due);
            status = STATUS_WARNING;
        }
        m->sample_times[m->recorded] = on_time ? due : t;
        memcpy(m->samples + m->recorded * N, xr, sizeof(double) * N);
        m->recorded++;
    }
    return status;
}

/* the answer at t to the inputs held */
static Status evaluate(Instance *instance, double t) {
    ModelState *m = MODEL;
    const double *x = REAL(x), *xr = REAL(xr), *gain;
    double z[2 * N];
    int stage, a, j;
    Status status, worst;
    memcpy(z, x, sizeof(double) * N);
    memcpy(z + N, xr, sizeof(double) * N);
    if (m->evaluated && m->evaluated_time == t && !memcmp(m->evaluated_inputs, z, sizeof z)) return STATUS_OK;
    worst = observe(instance, t, xr);
    stage = stage_at(t, REAL(t_obs)[SAMPLES - 1], REAL(T1)[0]);
    if (stage > 1 && !m->designed) {
        if ((status = design(instance)) >= STATUS_ERROR) return status;
        if (status > worst) worst = status;
    }
    for (a = 0; a < NU; a++) { /* u = 0, K2 [x; xr] or K3 (x - xr) */
        double sum = 0.0;
        if (stage == 2)
            for (j = 0; j < 2 * N; j++) sum += z[j] * REAL(K2)[a * 2 * N + j];
        else if (stage == 3)
            for (j = 0; j < N; j++) sum += (x[j] - xr[j]) * REAL(K3)[a * N + j];
        REAL(u)[a] = sum;
    }
    gain = stage == 2 ? m->L2 : stage == 3 ? m->L3 : NULL;
    for (a = 0; a < NV; a++) { /* v* = L x~ (zero in stage 1, and without a worst case) */
        double sum = 0.0;
        if (gain && m->worst_case)
            for (j = 0; j < 2 * N; j++) sum += z[j] * gain[a * 2 * N + j];
        REAL(v_worst)[a] = sum;
    }
    INTEGER(stage) = stage;
    INTEGER(samples_recorded) = m->recorded;
    m->evaluated = 1;
    m->evaluated_time = t;
    memcpy(m->evaluated_inputs, z, sizeof z);
    return worst;
}

static int inputs_complete(Instance *instance) {
    int i;
    for (i = 0; i < INPUT_ELEMENTS; i++)
        if (!MODEL->given[i] || MODEL->given_at[i] != instance->s.time) return 0;
    return 1;
}

Status model_start(Instance *instance) {
    ModelState *m = MODEL;
    m->recorded = 0, m->designed = 0, m->evaluated = 0, m->worst_case = 0;
    return STATUS_OK;
}

Status model_step(Instance *instance, double t, double h) {
    (void)h;
    return evaluate(instance, t);
}

Status model_check(Instance *instance, int variable, int element, double value) {
    /* the parameters' bounds are the interface table's (variables_check); nothing beyond them here */
    (void)instance, (void)variable, (void)element, (void)value;
    return STATUS_OK;
}

void model_after_set(Instance *instance, int variable, int element) {
    ModelState *m = MODEL;
    if (variable == V_x || variable == V_xr) {
        int index = (variable == V_x ? 0 : N) + element;
        m->given[index] = 1;
        m->given_at[index] = instance->s.time;
    } else if (variable == V_T1) {
        m->evaluated = 0; /* the schedule changed: answer again */
    }
}

Status model_before_get(Instance *instance) {
    return inputs_complete(instance) ? evaluate(instance, instance->s.time) : STATUS_OK;
}

static int flag(int value) { return value == 0 || value == 1; }

int model_validate(const Instance *instance, char *why, size_t size) {
    const ModelState *m = MODEL;
    int i;
    if (m->recorded < 0 || m->recorded > SAMPLES)
        return snprintf(why, size, "its count of recorded samples %d is not within 0 ... %d", m->recorded, SAMPLES), 1;
    if (!flag(m->evaluated) || !flag(m->designed) || !flag(m->worst_case))
        return snprintf(why, size, "its evaluated, designed or worst_case flag is not 0 or 1"), 1;
    for (i = 0; i < INPUT_ELEMENTS; i++)
        if (!flag(m->given[i]) || !isfinite(m->given_at[i]) || !isfinite(m->evaluated_inputs[i]))
            return snprintf(why, size, "what it knows of input element %d is not a value it can have", i + 1), 1;
    if (!isfinite(m->evaluated_time) || !instance_finite(SAMPLES, m->sample_times) ||
        !instance_finite(SAMPLES * N, m->samples) || !instance_finite(NV * DIM_n2, m->L2) ||
        !instance_finite(NV * DIM_n2, m->L3))
        return snprintf(why, size, "its samples, times or worst-case gains are not finite"), 1;
    if (INTEGER(stage) < 0 || INTEGER(stage) > 3 || INTEGER(samples_recorded) < 0 ||
        INTEGER(samples_recorded) > SAMPLES)
        return snprintf(why, size, "its stage %d or samples_recorded %d is not one it can have", INTEGER(stage),
                        INTEGER(samples_recorded)), 1;
    return 0;
}
