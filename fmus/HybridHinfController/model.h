/* HybridHinfController: its samples, its worst-case gains, and what it knows about its inputs. */
#ifndef MODEL_H
#define MODEL_H

#define INPUT_ELEMENTS (2 * DIM_n)

typedef struct {
    int given[INPUT_ELEMENTS];                 /* each element of x and xr: set at least once */
    double given_at[INPUT_ELEMENTS];           /* and when */
    int evaluated;                             /* the outputs answer (evaluated_time, evaluated_inputs) */
    double evaluated_time, evaluated_inputs[INPUT_ELEMENTS];
    int recorded;                              /* samples recorded so far */
    double sample_times[DIM_samples], samples[DIM_samples * DIM_n];
    int designed, worst_case;                  /* the gains are known; v_worst is given */
    double L2[DIM_nv * DIM_n2], L3[DIM_nv * DIM_n2];
} ModelState;

#endif
