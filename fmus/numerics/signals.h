/* The disturbance signals of fmu_hinf.core.signals in C, evaluated one communication point at a time. */
#ifndef FMU_HINF_SIGNALS_H
#define FMU_HINF_SIGNALS_H

#include "streams.h"

typedef enum {
    SIGNAL_ZERO, SIGNAL_CONSTANT, SIGNAL_SINE, SIGNAL_STEP, SIGNAL_SQUARE, SIGNAL_NOISE, SIGNAL_TABLE, SIGNAL_WORST_CASE
} SignalKind;

/* One signal of `size` components. Per-component parameters by kind (each `size` long):
 *   constant: a = value;  sine: a = amplitude, b = frequency, c = phase, d = offset;
 *   step: a = amplitude, c = initial, scalar = time;  square: a = amplitude, b = period, d = offset, scalar = duty;
 *   noise: a = intensity, b = bandwidth;  table: `points` times and values (points x size). */
typedef struct {
    SignalKind kind;
    int size, purpose, points;
    const double *a, *b, *c, *d;
    double scalar;
    const double *times, *values;
} SignalSpec;

/* What a noise signal remembers between calls (its stream and Ornstein-Uhlenbeck state). */
typedef struct {
    Stream stream;
    int started;
    double last_time;
} SignalMemory;

void signal_start(const SignalSpec *spec, SignalMemory *memory, unsigned long long seed, unsigned long long path);
/* The values at t; state holds a noise signal's current values (size entries). */
void signal_value(const SignalSpec *spec, SignalMemory *memory, double *state, double t, double *out);

#endif
