/* HybridHinfController: records xr at the observation times, estimates Ar and designs K2, K3 at tN, switches to
 * K3 at T1 (fmu_hinf.dynamics.controller). An adapting controller (DIM_adaptive) then watches its reference model,
 * re-learns and re-designs when it no longer holds, and blends to the new gains (fmu_hinf.dynamics.adaptation).
 * Its outputs answer a complete set of inputs: read after every element of x and xr was set at t, they are u(t);
 * read before that, they answer the previous point. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "detector.h"
#include "instance.h"
#include "linalg.h"
#include "synthesis.h"
#include "timegrid.h"

#define N DIM_n
#define NU DIM_nu
#define NV DIM_nv
#define SAMPLES DIM_samples
#define ADAPTIVE DIM_adaptive /* the adaptation's variables exist only in an adapting controller's FMU */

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

/* Theorem 1 on `count` samples (row k at times[k]) and Theorems 2 and 3 into r, whose arrays but P2, P3 are the
   caller's; P2 and P3 (4 n^2 each, 260 kB at n = 64) live on the heap for the call. The rank warning comes first:
   it is often the reason the design then fails. */
static int design_window(Instance *instance, int count, const double *times, const double *samples, DesignResult *r,
                         char *message, size_t size, Status *warned) {
    DesignProblem p = problem(instance);
    double *P = (double *)malloc(sizeof(double) * 8 * N * N);
    int failed;
    if (!P) return snprintf(message, size, "design: out of memory"), DESIGN_FAILED;
    r->P2 = P, r->P3 = P + 4 * N * N, r->rank_deficient = 0, r->cert3_passed = 0;
    failed = design_from_samples(&p, count, times, samples, r, message, size);
    free(P);
    if (r->rank_deficient) {
        instance_log(instance, STATUS_WARNING, "observation.Xr: Xr Xr' has rank < n = %d; the estimate is the "
                     "minimum-norm least-squares solution and is not unique", N);
        *warned = STATUS_WARNING;
    }
    return failed;
}

/* the certificate outputs of the design in force */
static void certificate_outputs(Instance *instance, const DesignResult *r) {
    REAL(cert2_max_eig)[0] = r->cert2_max_eig, REAL(cert3_max_eig)[0] = r->cert3_max_eig;
    REAL(cert2_min_eig_M)[0] = r->cert2_min_eig_M, REAL(cert3_min_eig_M)[0] = r->cert3_min_eig_M;
    REAL(rho_K3)[0] = r->rho_K3;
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
        if (design_window(instance, SAMPLES, m->sample_times, m->samples, &r, message, sizeof message, &warned))
            return instance_fail(instance, "the design at tN failed: %s", message);
        m->worst_case = !ADAPTIVE; /* an adapting controller's gains change: it gives no worst case */
        certificate_outputs(instance, &r);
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

/* the gain in force, element k: on its way from `from` to `to` while weight < 1 (1: `to` itself, exactly) */
static double gain(const double *from, const double *to, int k, double weight) {
    return weight < 1.0 ? from[k] + weight * (to[k] - from[k]) : to[k];
}

#if ADAPTIVE
/* -- the adaptation (fmu_hinf.dynamics.adaptation.Adaptation, one path) --------------------------------------- */

/* how far a re-designed gain has taken over at t: 1 when no blend is under way */
static double blend_weight(Instance *instance, double t) {
    const Detector *d = &MODEL->detector;
    double blend = REAL(blend)[0];
    if (!d->blending || blend == 0.0 || !(t < d->blend_start + blend)) return 1.0;
    return fmin(fmax((t - d->blend_start) / blend, 0.0), 1.0);
}

/* the detector's model after the design at tN: the one-step fit of the samples when they are spaced by the period,
   else expm(Ar_hat period) */
static Status detector_model(Instance *instance, double *Phi) {
    const ModelState *m = MODEL;
    double period = REAL(sample_period)[0], *scaled;
    int k, rank, even = 1, status;
    for (k = 1; k < SAMPLES; k++) even &= same_time(m->sample_times[k] - m->sample_times[k - 1], period);
    if (even) {
        status = detector_fit(N, SAMPLES, m->samples, Phi, &rank);
    } else {
        if (!(scaled = (double *)malloc(sizeof(double) * N * N))) return instance_fail(instance, "out of memory");
        for (k = 0; k < N * N; k++) scaled[k] = REAL(Ar_hat)[k] * period;
        status = la_expm(N, scaled, Phi);
        free(scaled);
    }
    if (status != 0 || !instance_finite(N * N, Phi))
        return instance_fail(instance, "the change detector's model of the reference could not be computed from the "
                             "samples up to tN");
    return STATUS_OK;
}

/* at the design at tN: the threshold of the options in force, the model, and a calibration to begin with */
static Status start_detector(Instance *instance, double t, const double *xr) {
    ModelState *m = MODEL;
    Detector *d = &m->detector;
    double false_alarm = REAL(false_alarm)[0];
    int calibration = INTEGER(calibration), window = INTEGER(detection_window), simulated;
    Status status;
    if (false_alarm == BUILT_FALSE_ALARM && calibration == BUILT_CALIBRATION && window == BUILT_WINDOW) {
        d->threshold = BUILT_THRESHOLD; /* the build computed it, as the Python controller does */
    } else if ((simulated = detector_threshold(N, calibration, window, false_alarm, &d->threshold)) != DETECTOR_OK) {
        return instance_fail(instance, "the change detector's threshold could not be simulated: %s",
                             simulated == DETECTOR_NO_MEMORY ? "out of memory" : "a simulated window is singular");
    }
    d->false_alarm = false_alarm, d->calibration = calibration, d->window = window;
    if ((status = detector_model(instance, d->Phi)) != STATUS_OK) return status;
    d->mode = DETECTOR_CALIBRATING;
    d->calibrated = d->in_window = d->tests = d->in_fresh = 0;
    d->alarms = d->redesigns = d->refusals = 0;
    memcpy(d->previous, xr, sizeof(double) * N);
    d->previous_time = d->design_time = t;
    d->window_start = m->sample_times[0];
    d->window_samples = SAMPLES;
    d->statistic = 0.0;
    d->blending = 0;
    d->blend_start = 0.0;
    m->adapting = 1;
    return STATUS_OK;
}

/* the fresh window is complete: re-learn, re-design with certificates, and take the new gains over if all passed;
   the detector adopts the window's model either way and calibrates again */
static Status redesign(Instance *instance, double t) {
    Detector *d = &MODEL->detector;
    int count = INTEGER(relearn_samples), rank, i, failed = 0, refused = 1;
    size_t sizes[] = {N * N, NU * 2 * N, NU * N, NV * 2 * N, NV * 2 * N, N * N}, total = 0;
    double *storage, *Phi, weight = blend_weight(instance, t);
    char reason[1024] = "";
    Status warned = STATUS_OK;
    DesignResult r;
    for (i = 0; i < 6; i++) total += sizes[i];
    if (!(storage = (double *)malloc(sizeof(double) * total)))
        return instance_fail(instance, "the re-design at t = %g failed: out of memory", t);
    r.Ar_hat = storage, r.K2 = r.Ar_hat + sizes[0], r.K3 = r.K2 + sizes[1], r.L2 = r.K3 + sizes[2];
    r.L3 = r.L2 + sizes[3], Phi = r.L3 + sizes[4];
    if (detector_fit(N, count, d->fresh, Phi, &rank) != DETECTOR_OK || !instance_finite(N * N, Phi)) {
        failed = 1; /* numpy's least squares raises here: the Python controller fails too */
    } else if (rank < INTEGER(min_rank)) { /* checked before the estimate, as the Python controller does */
        snprintf(reason, sizeof reason, MESSAGE_FRESH_RANK, rank, INTEGER(min_rank));
    } else if (design_window(instance, count, d->fresh_times, d->fresh, &r, reason, sizeof reason, &warned)) {
        /* the reason says why, field first */
    } else if (!r.cert3_passed) {
        snprintf(reason, sizeof reason, MESSAGE_CERTIFICATE_FAILED, "Theorem 3");
    } else { /* the new gains take over from the ones in force now, blended or not */
        for (i = 0; i < NU * 2 * N; i++) d->K2_from[i] = gain(d->K2_from, REAL(K2), i, weight);
        for (i = 0; i < NU * N; i++) d->K3_from[i] = gain(d->K3_from, REAL(K3), i, weight);
        memcpy(REAL(K2), r.K2, sizeof(double) * NU * 2 * N);
        memcpy(REAL(K3), r.K3, sizeof(double) * NU * N);
        memcpy(REAL(Ar_hat), r.Ar_hat, sizeof(double) * N * N);
        certificate_outputs(instance, &r);
        d->blending = 1, d->blend_start = t;
        d->redesigns++;
        d->design_time = t, d->window_start = d->fresh_times[0], d->window_samples = count;
        refused = 0;
    }
    if (refused && !failed) d->refusals++; /* the last certified gains stay */
    if (!failed) memcpy(d->Phi, Phi, sizeof(double) * N * N);
    free(storage);
    d->mode = DETECTOR_CALIBRATING, d->calibrated = 0, d->tests = 0; /* (a failed unit's state stays one it can have) */
    if (failed)
        return instance_fail(instance, "the re-design at t = %g failed: the least-squares fit of the fresh window did "
                             "not converge", t);
    return warned;
}

/* the window of residuals is full: its statistic, and an alarm above the threshold */
static Status test_window(Instance *instance, double t) {
    Detector *d = &MODEL->detector;
    double largest = 0.0, floor_variance;
    int i, status;
    for (i = 0; i < N; i++) largest = fmax(largest, fabs(d->previous[i]));
    floor_variance = (ROUNDING_FLOOR * largest) * (ROUNDING_FLOOR * largest);
    d->in_window = 0; /* first: a failed unit's state stays one it can have */
    status = detector_statistic(N, d->calibration, d->residuals, d->window, d->tested, floor_variance, &d->statistic);
    if (status == DETECTOR_NO_MEMORY)
        return instance_fail(instance, "the change detector's test failed: out of memory");
    if (status != DETECTOR_OK || !isfinite(d->statistic))
        return instance_fail(instance, MESSAGE_NOT_FINITE_OUTPUT, "detector_statistic", t, MODEL_IDENTIFIER_TEXT);
    d->tests++;
    if (d->statistic > d->threshold) {
        d->alarms++;
        if (BOOLEAN(redesign)) d->mode = DETECTOR_RE_LEARNING, d->in_fresh = 0;
    }
    return STATUS_OK;
}

/* the sample at t if one is due: calibrate, test, re-learn and re-design as the detector's mode says */
static Status observe_detector(Instance *instance, double t, const double *xr) {
    Detector *d = &MODEL->detector;
    double period = REAL(sample_period)[0], due = d->previous_time + period, residual[N];
    int mode = d->mode, i, j;
    Status status = STATUS_OK;
    if (t < due - time_tolerance(due)) return STATUS_OK;
    for (i = 0; i < N; i++) {
        double predicted = 0.0;
        for (j = 0; j < N; j++) predicted += d->Phi[i * N + j] * d->previous[j];
        residual[i] = xr[i] - predicted;
    }
    /* a residual over an uneven gap (a grid that a master cut short) is not the model's one-step error; the
       residual a calibration completes is not tested */
    if (same_time(t - d->previous_time, period) && mode != DETECTOR_RE_LEARNING) {
        if (!instance_finite(N, residual)) /* kept, it would make the detector's state one it cannot restore */
            return instance_fail(instance, "the change detector's residual is not finite at t = %g: the reference "
                                 "leaves its model beyond what a double holds", t);
        if (mode == DETECTOR_CALIBRATING) {
            memcpy(d->residuals + d->calibrated * N, residual, sizeof residual);
            if (++d->calibrated == d->calibration) d->mode = DETECTOR_MONITORING, d->in_window = 0;
        } else if (mode == DETECTOR_MONITORING) {
            memcpy(d->tested + d->in_window * N, residual, sizeof residual);
            if (++d->in_window == d->window && (status = test_window(instance, t)) != STATUS_OK) return status;
        }
    }
    if (d->mode == DETECTOR_RE_LEARNING) { /* the sample at the alarm is the fresh window's first */
        memcpy(d->fresh + d->in_fresh * N, xr, sizeof(double) * N);
        d->fresh_times[d->in_fresh] = t;
        if (++d->in_fresh == INTEGER(relearn_samples)) status = redesign(instance, t);
    }
    memcpy(d->previous, xr, sizeof(double) * N);
    d->previous_time = t;
    return status;
}

/* what the detector reports */
static void detector_outputs(Instance *instance) {
    const Detector *d = &MODEL->detector;
    INTEGER(alarm_count) = d->alarms, INTEGER(redesign_count) = d->redesigns, INTEGER(refused_count) = d->refusals;
    REAL(design_time)[0] = d->design_time, REAL(window_start)[0] = d->window_start;
    INTEGER(window_samples) = d->window_samples, INTEGER(detector_mode) = d->mode;
    REAL(detector_statistic)[0] = d->statistic;
}

/* after tN: start the detector, then give it each sample */
static Status adapt(Instance *instance, double t, const double *xr) {
    Status status = MODEL->adapting ? observe_detector(instance, t, xr) : start_detector(instance, t, xr);
    if (status < STATUS_ERROR) detector_outputs(instance);
    return status;
}
#endif

/* the answer at t to the inputs held */
static Status evaluate(Instance *instance, double t) {
    ModelState *m = MODEL;
    const double *x = REAL(x), *xr = REAL(xr), *gain_matrix, *K2_from = REAL(K2), *K3_from = REAL(K3);
    double z[2 * N], weight = 1.0;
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
#if ADAPTIVE
    if (stage > 1) {
        if ((status = adapt(instance, t, xr)) >= STATUS_ERROR) return status;
        if (status > worst) worst = status;
        weight = blend_weight(instance, t);
        K2_from = m->detector.K2_from, K3_from = m->detector.K3_from;
    }
#endif
    for (a = 0; a < NU; a++) { /* u = 0, K2 [x; xr] or K3 (x - xr), with the gains in force */
        double sum = 0.0;
        if (stage == 2)
            for (j = 0; j < 2 * N; j++) sum += z[j] * gain(K2_from, REAL(K2), a * 2 * N + j, weight);
        else if (stage == 3)
            for (j = 0; j < N; j++) sum += (x[j] - xr[j]) * gain(K3_from, REAL(K3), a * N + j, weight);
        REAL(u)[a] = sum;
    }
    gain_matrix = stage == 2 ? m->L2 : stage == 3 ? m->L3 : NULL;
    for (a = 0; a < NV; a++) { /* v* = L x~ (zero in stage 1, and without a worst case) */
        double sum = 0.0;
        if (gain_matrix && m->worst_case)
            for (j = 0; j < 2 * N; j++) sum += z[j] * gain_matrix[a * 2 * N + j];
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
#if ADAPTIVE
    if (BOOLEAN(use_given_gains)) return instance_fail(instance, "%s", MESSAGE_GIVEN_GAINS_ADAPTING);
#endif
    m->recorded = 0, m->designed = 0, m->evaluated = 0, m->worst_case = 0, m->adapting = 0;
    return STATUS_OK;
}

Status model_step(Instance *instance, double t, double h) {
    (void)h;
    return evaluate(instance, t);
}

#if ADAPTIVE
/* The adaptation options with `value` in place of `variable`'s, checked in the order AdaptationOptions checks them
   (with the Python FMU's words), then against what the detector's storage holds: the field of the first that fails
   and why, or NULL. */
static const char *adaptation_refusal(const Instance *instance, int variable, double value, char *why,
                                      size_t size) {
#define OPTION(name, current) (variable == V_##name ? value : (double)(current))
    double false_alarm = OPTION(false_alarm, REAL(false_alarm)[0]), blend = OPTION(blend, REAL(blend)[0]);
    double period = OPTION(sample_period, REAL(sample_period)[0]);
    int window = (int)OPTION(detection_window, INTEGER(detection_window));
    int calibration = (int)OPTION(calibration, INTEGER(calibration)), samples = (int)OPTION(relearn_samples,
                                                                                           INTEGER(relearn_samples));
    int min_rank = (int)OPTION(min_rank, INTEGER(min_rank)), limit = NATIVE_DETECTOR_LIMIT;
#undef OPTION
    if (!(false_alarm > 0.0 && false_alarm < 1.0))
        return snprintf(why, size, MESSAGE_UNIT_INTERVAL, false_alarm), FIELD_false_alarm;
    if (window < 1) return snprintf(why, size, MESSAGE_AT_LEAST, 1, "", window), FIELD_detection_window;
    if (calibration < MIN_CALIBRATION)
        return snprintf(why, size, MESSAGE_AT_LEAST, MIN_CALIBRATION, "", calibration), FIELD_calibration;
    if (samples < MIN_RELEARN_SAMPLES)
        return snprintf(why, size, MESSAGE_AT_LEAST, MIN_RELEARN_SAMPLES, "", samples), FIELD_relearn_samples;
    if (min_rank < 1) return snprintf(why, size, MESSAGE_AT_LEAST, 1, "", min_rank), FIELD_min_rank;
    if (!(period > 0.0)) return snprintf(why, size, MESSAGE_SIGNED, ">", period), FIELD_sample_period;
    if (blend < 0.0) return snprintf(why, size, MESSAGE_SIGNED, "≥", blend), FIELD_blend;
    if (calibration <= N + 1)
        return snprintf(why, size, MESSAGE_CALIBRATION_SIZE, N + 1, calibration), FIELD_calibration;
    if (min_rank > N) return snprintf(why, size, MESSAGE_RANK_LIMIT, N, min_rank), FIELD_min_rank;
    if (samples - 1 < min_rank)
        return snprintf(why, size, MESSAGE_RELEARN_DIFFERENCES, samples, samples - 1, min_rank), FIELD_relearn_samples;
    if (window > limit)
        return snprintf(why, size, MESSAGE_NATIVE_DETECTOR_LIMIT, limit, window), FIELD_detection_window;
    if (calibration > limit)
        return snprintf(why, size, MESSAGE_NATIVE_DETECTOR_LIMIT, limit, calibration), FIELD_calibration;
    if (samples > limit)
        return snprintf(why, size, MESSAGE_NATIVE_DETECTOR_LIMIT, limit, samples), FIELD_relearn_samples;
    return NULL;
}

static int adaptation_parameter(int variable) {
    return variable == V_false_alarm || variable == V_detection_window || variable == V_calibration ||
           variable == V_relearn_samples || variable == V_min_rank || variable == V_sample_period ||
           variable == V_blend || variable == V_redesign;
}
#endif

Status model_check(Instance *instance, int variable, int element, double value) {
    /* the other parameters' bounds are the interface table's (variables_check) */
#if ADAPTIVE
    char why[512], reason[640];
    const char *field;
    if (adaptation_parameter(variable)) { /* the Python controller checks them as one: AdaptationOptions */
        if (BOOLEAN(use_given_gains)) return instance_fail(instance, "%s", MESSAGE_GIVEN_GAINS_ADAPTING);
        if ((field = adaptation_refusal(instance, variable, value, why, sizeof why))) {
            snprintf(reason, sizeof reason, MESSAGE_FIELD_REASON, field, why);
            return instance_fail(instance, MESSAGE_REJECTED, VARIABLES[variable].name, value, reason);
        }
    }
#else
    (void)instance, (void)variable, (void)value;
#endif
    (void)element;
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

#if ADAPTIVE
/* the detector's part of a restored state: options it accepts, counts within its storage, numbers where it keeps
   numbers (a failed unit may have stopped on one that is not), and the threshold of its own options */
static int detector_invalid(const Instance *instance, char *why, size_t size) {
    const ModelState *m = MODEL;
    const Detector *d = &m->detector;
    char scratch[512];
    int failed = instance->s.phase == PHASE_FAILED;
    if (adaptation_refusal(instance, -1, 0.0, scratch, sizeof scratch))
        return snprintf(why, size, "its adaptation options are not ones it accepts (%s)", scratch), 1;
    if (!m->adapting) return 0;
    if (!m->designed)
        return snprintf(why, size, "its change detector runs, but it has no design"), 1;
    if (d->calibration != INTEGER(calibration) || d->window != INTEGER(detection_window) ||
        d->false_alarm != REAL(false_alarm)[0] || !isfinite(d->threshold) || d->threshold < 0.0)
        return snprintf(why, size, "its change detector's threshold is not the one of its options"), 1;
    if (d->mode < DETECTOR_CALIBRATING || d->mode > DETECTOR_RE_LEARNING || d->calibrated < 0 ||
        d->calibrated > d->calibration || (d->mode == DETECTOR_CALIBRATING && d->calibrated == d->calibration) ||
        d->in_window < 0 || d->in_window >= d->window || d->in_fresh < 0 || d->in_fresh > INTEGER(relearn_samples) ||
        (d->mode == DETECTOR_RE_LEARNING && d->in_fresh == INTEGER(relearn_samples)) ||
        d->tests < 0 || d->alarms < 0 || d->redesigns < 0 || d->refusals < 0 || d->window_samples < 2 ||
        !flag(d->blending))
        return snprintf(why, size, "its change detector's mode %d or counts are not ones it can have", d->mode), 1;
    if (!failed &&
        (!instance_finite(N * N, d->Phi) || !instance_finite(N, d->previous) || !isfinite(d->previous_time) ||
         !instance_finite(DETECTOR_ROWS * N, d->residuals) || !instance_finite(DETECTOR_ROWS * N, d->tested) ||
         !instance_finite(DETECTOR_ROWS * N, d->fresh) || !instance_finite(DETECTOR_ROWS, d->fresh_times) ||
         !isfinite(d->design_time) || !isfinite(d->window_start) || !isfinite(d->statistic) ||
         !isfinite(d->blend_start) || !instance_finite(NU * 2 * N, d->K2_from) || !instance_finite(NU * N, d->K3_from)))
        return snprintf(why, size, "its change detector holds a number that is not finite"), 1;
    return 0;
}
#endif

int model_validate(const Instance *instance, char *why, size_t size) {
    const ModelState *m = MODEL;
    int i;
    if (m->recorded < 0 || m->recorded > SAMPLES)
        return snprintf(why, size, "its count of recorded samples %d is not within 0 ... %d", m->recorded, SAMPLES), 1;
    if (!flag(m->evaluated) || !flag(m->designed) || !flag(m->worst_case) || !flag(m->adapting) ||
        (m->adapting && !ADAPTIVE))
        return snprintf(why, size, "its evaluated, designed, worst_case or adapting flag is not 0 or 1"), 1;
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
#if ADAPTIVE
    return detector_invalid(instance, why, size);
#else
    return 0;
#endif
}
