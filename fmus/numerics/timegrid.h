/* Time on the communication grid, as fmu_hinf.core.grid has it: the same points, the same tolerance. */
#ifndef FMU_HINF_TIMEGRID_H
#define FMU_HINF_TIMEGRID_H

#include "settings.h" /* generated from fmu_hinf.core.settings: TIME_TOLERANCE */

int same_time(double a, double b);
double time_tolerance(double t);
/* The stage of the step that starts at t: 1 before tN, 2 from tN, 3 from T1. */
int stage_at(double t, double tN, double T1);

/* The events of the grid (the observation times, T1, Tf), sorted without repeats; returns their number. */
int grid_events(const double *times, int samples, double T1, double Tf, double *events);
/* The most steps of h (> 0) the grid takes between two of its events: a grid of more than GRID_MAX_STEPS is not
   one grid_locate holds (it gives no undefined behaviour then, and no grid point either). */
double grid_most_steps(const double *events, int count, double h, int *segment);
/* The grid point t stands for and the step the grid takes from it (off the grid: t itself, up to the next point). */
void grid_locate(const double *events, int count, double h, double t, double *point, double *step);
/* Linear interpolation in a table (x increasing), held constant outside it, as numpy.interp does. */
double interpolate(double x, const double *xs, const double *ys, int count, int stride);

#endif
