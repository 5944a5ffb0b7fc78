/* HybridHinfController: its samples, its worst-case gains, what it knows about its inputs, and an adapting
 * controller's change detector. */
#ifndef MODEL_H
#define MODEL_H

#define INPUT_ELEMENTS (2 * DIM_n)
/* room for the most residuals or samples an adapting controller's options may ask for (one row otherwise) */
#define DETECTOR_ROWS (DIM_adaptive ? NATIVE_DETECTOR_LIMIT : 1)

/* The change detector after tN (fmu_hinf.dynamics.adaptation.Adaptation for one path); rows of n doubles. */
typedef struct {
    double threshold;                          /* for these options (a restored state carries its own) */
    double false_alarm;
    int calibration, window;
    int mode;                                  /* DETECTOR_CALIBRATING, _MONITORING or _RE_LEARNING */
    double Phi[DIM_n * DIM_n];                 /* predicts each sample from the one before */
    double previous[DIM_n], previous_time;     /* the last sample */
    double residuals[DETECTOR_ROWS * DIM_n];   /* the calibration's */
    int calibrated;
    double tested[DETECTOR_ROWS * DIM_n];      /* the window's */
    int in_window, tests;                      /* tests: windows tested against the current model */
    double fresh[DETECTOR_ROWS * DIM_n], fresh_times[DETECTOR_ROWS]; /* what an alarm re-learns from */
    int in_fresh;
    int alarms, redesigns, refusals, window_samples;
    double design_time, window_start, statistic;
    int blending;                              /* a re-designed gain takes over from K2_from, K3_from */
    double blend_start, K2_from[DIM_nu * DIM_n2], K3_from[DIM_nu * DIM_n];
} Detector;

typedef struct {
    int given[INPUT_ELEMENTS];                 /* each element of x and xr: set at least once */
    double given_at[INPUT_ELEMENTS];           /* and when */
    int evaluated;                             /* the outputs answer (evaluated_time, evaluated_inputs) */
    double evaluated_time, evaluated_inputs[INPUT_ELEMENTS];
    int recorded;                              /* samples recorded so far */
    double sample_times[DIM_samples], samples[DIM_samples * DIM_n];
    int designed, worst_case;                  /* the gains are known; v_worst is given */
    double L2[DIM_nv * DIM_n2], L3[DIM_nv * DIM_n2];
    int adapting;                              /* the detector runs (an adapting controller, from tN on) */
    Detector detector;
} ModelState;

#endif
