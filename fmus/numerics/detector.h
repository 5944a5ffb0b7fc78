/* The change detector of an adapting controller, as fmu_hinf.core.adaptation has it: the one-step fit of a window of
 * samples with the rank of its Gram matrix, the window statistic, and the detection threshold simulated with
 * NumPy's PCG64(THRESHOLD_SEED) normals (the C streams draw them bit for bit).
 *
 * Arrays are row-major doubles; a window of samples or residuals holds one per row. */
#ifndef FMU_HINF_DETECTOR_H
#define FMU_HINF_DETECTOR_H

#include "settings.h" /* generated from fmu_hinf.core.settings: THRESHOLD_DRAWS, THRESHOLD_SEED */

#define DETECTOR_OK 0
#define DETECTOR_SINGULAR 1      /* the residual covariance is singular (no spread and a floor of 0) */
#define DETECTOR_NOT_CONVERGED 2 /* the fit's singular value decomposition did not converge */
#define DETECTOR_NO_MEMORY 3

/* Phi (n x n) = X+ X-' (X- X-')^+, the least-squares map from each of `count` >= 2 samples to the next, and the rank
   of X- X-' (X-: all samples but the last) by NumPy's lstsq cut-off: fmu_hinf.core.adaptation.window_fit. */
int detector_fit(int n, int count, const double *samples, double *Phi, int *rank);

/* T = sum over the `window` residuals r of (r - m)' S^-1 (r - m), m and S (divisor calibration - 1) the mean and the
   covariance of the `calibration` residuals, S with max(floor_variance, n eps max diag S) added on its diagonal:
   fmu_hinf.core.adaptation.window_statistics. */
int detector_statistic(int n, int calibration, const double *residuals, int window, const double *tested,
                       double floor_variance, double *statistic);

/* The threshold with P(T > threshold) = false_alarm for independent Gaussian residuals: the quantile (NumPy's linear
   one) of T over THRESHOLD_DRAWS windows of standard normals from PCG64(THRESHOLD_SEED), drawn in NumPy's order:
   fmu_hinf.core.adaptation.detection_threshold. */
int detector_threshold(int n, int calibration, int window, double false_alarm, double *threshold);

#endif
