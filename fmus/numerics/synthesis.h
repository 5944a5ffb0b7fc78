/* What the native controller does at tN: Theorem 1 (estimate Ar), Theorem 2 (K2), Theorem 3 (K3), certified.
 *
 * The C twin of fmu_hinf.synthesis.pipeline.design_from_samples for the Riccati route: the same estimators, the
 * same Newton iterations, the same certificates and messages; Theorem 3 optimises the same objectives (the
 * effort-weighted optimum is flat, so its gain may differ while the rho it attains agrees). */
#ifndef FMU_HINF_SYNTHESIS_H
#define FMU_HINF_SYNTHESIS_H

#include <stddef.h>

#include "options.h" /* generated from the option tables: ESTIMATOR_LOGM, THEOREM3_EFFORT, ... */

#define DESIGN_OK 0
#define DESIGN_FAILED 1 /* the message says why, field first */


typedef struct {
    int n, nu, nv1, nv2, nv3;
    const double *A, *B, *B1, *A1, *B2, *B3, *Q, *R; /* the plant model and the weights */
    double rho, discount, margin;
    int estimator, theorem3;
} DesignProblem;

typedef struct { /* every array is the caller's, of the sizes below */
    double *Ar_hat;                                                 /* n x n */
    double *K2, *K3;                                                /* nu x 2n, nu x n */
    double *P2, *P3;                                                /* 2n x 2n */
    double *L2, *L3;                                                /* nv x 2n: v* = L x~ */
    double cert2_max_eig, cert3_max_eig, cert2_min_eig_M, cert3_min_eig_M, rho_K3;
    int rank_deficient;                                             /* the estimate is only the min-norm solution */
    int cert3_passed;   /* Theorem 3's certificate passed (at tN the controller keeps the gain either way, as the
                           Python design does; a re-design is refused without it) */
} DesignResult;

/* Estimate Ar from `samples` observations (times[k], Xr row k holds xr(t_k)) and design both gains. */
int design_from_samples(const DesignProblem *problem, int samples, const double *times, const double *Xr,
                        DesignResult *result, char *message, size_t size);

/* The worst-case disturbance gain M(P)^-1 (B1~'P + B2~'P A1~) for given P (v* = L x~). */
int worst_case_gain(const DesignProblem *problem, const double *P, double *L);

#endif
