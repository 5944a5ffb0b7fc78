/* StochasticPlant: dx = (A x + B u + B1 v1) dt + (A1 x + B2 v2) dW, by Milstein or Euler-Maruyama.
 * The same step as fmu_hinf.dynamics.sde.plant_step, written for one state vector. */
#include "instance.h"

#define N DIM_n

/* y = M v for M (rows x cols) */
static void product(const double *M, const double *v, int rows, int cols, double *y) {
    int i, j;
    for (i = 0; i < rows; i++) {
        double sum = 0.0;
        for (j = 0; j < cols; j++) sum += M[i * cols + j] * v[j];
        y[i] = sum;
    }
}

Status model_start(Instance *instance) {
    int i;
    for (i = 0; i < N; i++) REAL(x)[i] = REAL(x0)[i];
    return STATUS_OK;
}

Status model_step(Instance *instance, double t, double h) {
    double drift[N], Bu[N], B1v[N], g[N], B2v[N], A1g[N], dW = REAL(dW)[0];
    double *x = REAL(x);
    int i, milstein = INTEGER(scheme) == SCHEME_MILSTEIN;
    (void)t;
    product(REAL(A), x, N, N, drift);
    product(REAL(B), REAL(u), N, DIM_nu, Bu);
    product(REAL(B1), REAL(v1), N, DIM_nv1, B1v);
    product(REAL(A1), x, N, N, g);
    product(REAL(B2), REAL(v2), N, DIM_nv2, B2v);
    for (i = 0; i < N; i++) {
        drift[i] = drift[i] + Bu[i] + B1v[i];
        g[i] += B2v[i];
    }
    product(REAL(A1), g, N, N, A1g);
    for (i = 0; i < N; i++) {
        double next = x[i] + drift[i] * h + g[i] * dW;
        if (milstein) next += 0.5 * A1g[i] * (dW * dW - h);
        x[i] = next;
    }
    return STATUS_OK;
}

Status model_check(Instance *instance, int variable, int element, double value) {
    (void)instance, (void)variable, (void)element, (void)value;
    return STATUS_OK;
}

void model_after_set(Instance *instance, int variable, int element) { (void)instance, (void)variable, (void)element; }

Status model_before_get(Instance *instance) {
    (void)instance;
    return STATUS_OK;
}

int model_validate(const Instance *instance, char *why, size_t size) {
    (void)instance, (void)why, (void)size; /* the plant's whole state is its variables */
    return 0;
}
