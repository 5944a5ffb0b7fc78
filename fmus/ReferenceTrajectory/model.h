/* ReferenceTrajectory: the exact step of the last step size and segment, kept so that it is computed once. */
#ifndef MODEL_H
#define MODEL_H

typedef struct {
    double step;                          /* the step size Phi and Gamma belong to (0: none yet) */
    int segment;                          /* and the segment of the schedule: 0 from t0, c from the c-th change */
    double Phi[DIM_n * DIM_n];            /* expm(Ar h) */
    double Gamma[DIM_n * DIM_nv3];        /* the integral of expm(Ar s) B3 over [0, h] */
} ModelState;

#endif
