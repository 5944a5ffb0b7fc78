/* The disturbance signals (see signals.h), with the arithmetic in the order numpy evaluates it. */
#include "signals.h"

#include <math.h>

#include "timegrid.h"

#define PI 3.141592653589793

void signal_start(const SignalSpec *spec, SignalMemory *memory, unsigned long long seed, unsigned long long path) {
    memory->started = 0;
    memory->last_time = 0.0;
    if (spec->kind == SIGNAL_NOISE) stream_seed(&memory->stream, seed, (uint64_t)spec->purpose, path);
}

void signal_value(const SignalSpec *spec, SignalMemory *memory, double *state, double t, double *out) {
    int i;
    for (i = 0; i < spec->size; i++) {
        switch (spec->kind) {
        case SIGNAL_CONSTANT: out[i] = spec->a[i]; break;
        case SIGNAL_SINE: out[i] = spec->d[i] + spec->a[i] * sin(2 * PI * spec->b[i] * t + spec->c[i]); break;
        case SIGNAL_STEP: out[i] = t >= spec->scalar ? spec->a[i] : spec->c[i]; break;
        case SIGNAL_SQUARE: {
            double phase = fmod(t / spec->b[i], 1.0);
            if (phase < 0) phase += 1.0;
            out[i] = spec->d[i] + (phase < spec->scalar ? spec->a[i] : -spec->a[i]);
            break;
        }
        case SIGNAL_TABLE: out[i] = interpolate(t, spec->times, spec->values + i, spec->points, spec->size); break;
        case SIGNAL_NOISE: {
            double normal = stream_normal(&memory->stream);
            if (!memory->started) {
                state[i] = spec->a[i] * normal;
            } else {
                double decay = exp(-2 * PI * spec->b[i] * (t - memory->last_time));
                state[i] = decay * state[i] + spec->a[i] * sqrt(1 - decay * decay) * normal;
            }
            out[i] = state[i];
            break;
        }
        default: out[i] = 0.0; break; /* zero, and the worst case (the controller supplies it) */
        }
    }
    if (spec->kind == SIGNAL_NOISE) {
        memory->started = 1;
        memory->last_time = t;
    }
}
