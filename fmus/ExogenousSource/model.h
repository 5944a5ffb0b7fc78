/* ExogenousSource: the Brownian stream, the signals' memories, the events of the grid, the step drawn for. */
#ifndef MODEL_H
#define MODEL_H

#include "signals.h"

typedef struct {
    Stream brownian;
    double sign;                          /* -1 for the odd path of an antithetic pair */
    double drawn_step;                    /* the grid step dW was drawn for */
    double events[DIM_samples + 2];       /* the observation times, T1 and Tf, sorted */
    int event_count;
    SignalMemory memory[3];               /* v1, v2, v3 */
    double state[3][DIM_nv];              /* a noise signal's current values */
} ModelState;

#endif
