/* StochasticPlant: its whole state is its variables (x is an output). */
#ifndef MODEL_H
#define MODEL_H

typedef struct {
    int unused; /* C needs a member */
} ModelState;

#endif
