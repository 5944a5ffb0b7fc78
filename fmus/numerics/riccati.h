/* Generalized Lyapunov equations, and Newton's method on the stochastic game Riccati equation H(P) = -eps I.
 *
 * The C twin of fmu_hinf.synthesis.lyapunov and fmu_hinf.synthesis.riccati: the same equations, the
 * same iterations, the same tolerances, so the native controller designs what the Python one does. */
#ifndef FMU_HINF_RICCATI_H
#define FMU_HINF_RICCATI_H

#define RIC_OK 0
#define RIC_FAILED 1    /* no stabilising solution at this rho (normally: rho is infeasible) */
#define RIC_NO_MEMORY 2

/* The limits and tolerances (KRONECKER_LIMIT, FOLD_LIMIT, BISECTION_STEPS, ...) are fmu_hinf.core.settings', in the
   generated settings.h. Newton's steps on the fold are solved with their dense Jacobian (m(m+1) + 1 rows) up to
   FOLD_LIMIT and on the closed-loop operator above; a Newton's method that does not end on the stabilising fold gives
   way to a bisection to FOLD_BISECTION_RTOL. */
#include "settings.h"

/* One inequality H(P) <= 0 for dz = (A z + B u + B1 v) dt + (A1 z + B2 v) dW with cost z'Qz + u'Ru - rho^2 |v|^2:
 *   H(P) = A'P + PA + A1'PA1 + Q - P B R^-1 B' P + S M^-1 S',  S = P B1 + A1' P B2,  M = rho^2 I - B2' P B2.
 * nu may be 0 (no control player: Theorem 3 and the bounded-real lemma). */
typedef struct {
    int m, nu, nv;
    const double *A, *A1, *B1, *B2, *Q, *B, *R; /* m x m, m x m, m x nv, m x nv, m x m, m x nu, nu x nu */
} Inequality;

typedef struct {
    double rho, margin, residual;
    int iterations;
    char reason[200]; /* why Newton's method failed (RIC_FAILED), in fmu_hinf.synthesis.riccati's words */
} RiccatiResult;

typedef struct {
    double rho;       /* the smallest rho with a stabilising solution */
    int newton_steps; /* 0: found by bisection */
    int has_phi;      /* the right null vector phi is known (a warm start for the next fold) */
} FoldResult;

/* A'X + XA + N'XN + Q = 0 for symmetric X (size m); kronecker: 1 dense solve, 0 iterate, -1 choose by size. */
int gl_solve(int m, const double *A, const double *N, const double *Q, double *X, int kronecker);
int mean_square_stable(int m, const double *A, const double *N);

/* The parts of H at P: terms[0..4] = drift, diffusion, Q, control, worst (each m x m); 0 unless M(P) is singular. */
int ric_terms(const Inequality *h, const double *P, double rho, double *terms);
void ric_M(const Inequality *h, const double *P, double rho, double *M);
int ric_control_gain(const Inequality *h, const double *P, double *K);              /* -R^-1 B'P, nu x m */
int ric_disturbance_gain(const Inequality *h, const double *P, double rho, double *L); /* M^-1 S', nv x m */
int ric_closed_loop(const Inequality *h, const double *P, double rho, double *A_closed, double *A1_closed);

/* The stabilising solution of the disturbance-free (rho = infinity) equation with Q + eps I: a mean-square
   stabilising start; RIC_FAILED when the system is not mean-square stabilisable by state feedback. */
int ric_lq_start(const Inequality *h, double margin, double *P);

/* Newton's method for the stabilising solution of H(P) + eps I = 0, eps = margin |Q|_2; P is the start (NULL:
   the default start) and receives the solution. */
int ric_solve(const Inequality *h, double rho, const double *start, double margin, double tol, int max_iterations,
              double *P, RiccatiResult *result);
/* The smallest rho with a stabilising solution, by bisection; P receives the solution there. low_guess <= 0: none. */
int ric_min_rho(const Inequality *h, double rho_start, double rtol, double margin, double low_guess, double *rho_min,
                double *P, RiccatiResult *result);
/* The smallest rho of a bounded-real inequality (nu = 0) to machine precision: Newton's method on the Moore-Spence
   system of the fold (see fmu_hinf.synthesis.riccati.find_fold). P (m x m) receives the solution there, phi (m x m)
   the right and S (m x m, trace 1) the left null vector of the closed-loop operator, L (nv x m) the worst-case gain.
   warm != 0: P, phi and result->rho hold the fold of a nearby inequality to start from. */
int ric_find_fold(const Inequality *h, double rho_start, double margin, int warm, double *P, double *phi, double *S,
                  double *L, FoldResult *result);
/* The worst-case covariance S >= 0 (trace 1) at a solution close to the smallest rho (the fold's null vector). */
int ric_boundary_covariance(const Inequality *h, const double *P, double rho, double *S);

#endif
