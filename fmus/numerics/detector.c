/* The change detector's numerics (see detector.h). */
#include "detector.h"

#include <float.h>
#include <math.h>
#include <stdlib.h>

#include "linalg.h"
#include "streams.h"

#define AT(M, cols, i, j) ((M)[(size_t)(i) * (size_t)(cols) + (size_t)(j)])

int detector_fit(int n, int count, const double *samples, double *Phi, int *rank) {
    /* la_lstsq takes at least as many rows as unknowns; zero rows change neither the least-squares problem nor its
       minimum-norm solution, nor the cut-off (it scales with the larger of the two dimensions either way) */
    int rows = count - 1, padded = rows > n ? rows : n, i, j, status = DETECTOR_NO_MEMORY;
    double *head = (double *)calloc((size_t)padded * n, sizeof(double));
    double *tail = (double *)calloc((size_t)padded * n, sizeof(double));
    double *X = (double *)malloc((size_t)n * n * sizeof(double));
    *rank = 0;
    if (head && tail && X) {
        for (i = 0; i < rows; i++)
            for (j = 0; j < n; j++) {
                AT(head, n, i, j) = AT(samples, n, i, j);
                AT(tail, n, i, j) = AT(samples, n, i + 1, j);
            }
        /* head X = tail row by row: sample k+1 = X' sample k */
        status = la_lstsq(padded, n, n, head, tail, X, rank) == LA_OK ? DETECTOR_OK : DETECTOR_NOT_CONVERGED;
        for (i = 0; i < n; i++)
            for (j = 0; j < n; j++) AT(Phi, n, i, j) = AT(X, n, j, i);
    }
    free(head);
    free(tail);
    free(X);
    return status;
}

/* What one statistic needs besides its inputs, allocated once for the many of a threshold. */
typedef struct {
    double *mean, *covariance, *centred, *solved; /* n, n x n, n x window, n x window */
} Workspace;

static int workspace_init(Workspace *w, int n, int window) {
    w->mean = (double *)malloc((size_t)n * sizeof(double));
    w->covariance = (double *)malloc((size_t)n * n * sizeof(double));
    w->centred = (double *)malloc((size_t)n * window * sizeof(double));
    w->solved = (double *)malloc((size_t)n * window * sizeof(double));
    return w->mean && w->covariance && w->centred && w->solved;
}

static void workspace_free(Workspace *w) {
    free(w->mean);
    free(w->covariance);
    free(w->centred);
    free(w->solved);
}

/* window_statistics in NumPy's order of operations: the mean a sum divided by M, the covariance a sum of products
   divided by M - 1, the solve an LU with partial pivoting */
static int statistic(Workspace *w, int n, int calibration, const double *residuals, int window, const double *tested,
                     double floor_variance, double *value) {
    int i, j, k, status;
    double largest = 0.0, added, sum = 0.0;
    for (j = 0; j < n; j++) {
        double total = 0.0;
        for (k = 0; k < calibration; k++) total += AT(residuals, n, k, j);
        w->mean[j] = total / calibration;
    }
    for (i = 0; i < n; i++)
        for (j = 0; j < n; j++) {
            double total = 0.0;
            for (k = 0; k < calibration; k++)
                total += (AT(residuals, n, k, i) - w->mean[i]) * (AT(residuals, n, k, j) - w->mean[j]);
            AT(w->covariance, n, i, j) = total / (calibration - 1);
        }
    for (i = 0; i < n; i++) largest = fmax(largest, AT(w->covariance, n, i, i));
    /* at least S's own resolution: residuals spanning fewer than n directions give a singular S */
    added = fmax(floor_variance, n * DBL_EPSILON * largest);
    for (i = 0; i < n; i++) AT(w->covariance, n, i, i) += added;
    for (k = 0; k < window; k++) /* the right-hand sides are the columns: centred' */
        for (i = 0; i < n; i++)
            AT(w->centred, window, i, k) = AT(w->solved, window, i, k) = AT(tested, n, k, i) - w->mean[i];
    status = la_solve(n, w->covariance, w->solved, window);
    if (status == LA_NO_MEMORY) return DETECTOR_NO_MEMORY;
    if (status != LA_OK) return DETECTOR_SINGULAR;
    for (k = 0; k < window; k++)
        for (i = 0; i < n; i++) sum += AT(w->centred, window, i, k) * AT(w->solved, window, i, k);
    *value = sum;
    return DETECTOR_OK;
}

int detector_statistic(int n, int calibration, const double *residuals, int window, const double *tested,
                       double floor_variance, double *value) {
    Workspace w;
    int status = workspace_init(&w, n, window)
                     ? statistic(&w, n, calibration, residuals, window, tested, floor_variance, value)
                     : DETECTOR_NO_MEMORY;
    workspace_free(&w);
    return status;
}

static int ascending(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

int detector_threshold(int n, int calibration, int window, double false_alarm, double *threshold) {
    size_t per = (size_t)(calibration + window) * (size_t)n, i, k;
    double *draws = (double *)malloc(per * sizeof(double));
    double *values = (double *)malloc((size_t)THRESHOLD_DRAWS * sizeof(double));
    double q = 1.0 - false_alarm, position;
    Workspace w;
    Stream stream;
    int status = workspace_init(&w, n, window) && draws && values ? DETECTOR_OK : DETECTOR_NO_MEMORY;
    stream_seed_plain(&stream, THRESHOLD_SEED);
    /* standard_normal((draws, calibration + window, n)) fills its array in this order, whatever the chunks */
    for (i = 0; i < (size_t)THRESHOLD_DRAWS && status == DETECTOR_OK; i++) {
        for (k = 0; k < per; k++) draws[k] = stream_normal(&stream);
        status = statistic(&w, n, calibration, draws, window, draws + (size_t)calibration * n, 0.0, &values[i]);
    }
    if (status == DETECTOR_OK) {
        /* numpy.quantile, method "linear": the order statistics around (count - 1) q, and its _lerp */
        qsort(values, (size_t)THRESHOLD_DRAWS, sizeof(double), ascending);
        position = (double)(THRESHOLD_DRAWS - 1) * q;
        if (position >= THRESHOLD_DRAWS - 1) {
            *threshold = values[THRESHOLD_DRAWS - 1];
        } else {
            size_t below = position > 0.0 ? (size_t)floor(position) : 0;
            double gamma = position - (double)below, a = values[below], b = values[below + 1], difference = b - a;
            *threshold = gamma >= 0.5 ? b - difference * (1.0 - gamma) : a + difference * gamma;
        }
    }
    workspace_free(&w);
    free(draws);
    free(values);
    return status;
}
