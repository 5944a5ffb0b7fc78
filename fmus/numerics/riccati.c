/* Generalized Lyapunov equations and Newton's method on H(P) = -eps I (see riccati.h). */
#include "riccati.h"

#include <float.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "linalg.h"

#define AT(M, cols, i, j) ((M)[(size_t)(i) * (size_t)(cols) + (size_t)(j)])

static double *matrix(size_t rows, size_t cols) { return (double *)calloc((rows * cols) > 0 ? rows * cols : 1, sizeof(double)); }

/* -- generalized Lyapunov equations ------------------------------------------------------------ */

/* Symmetric matrices in packed coordinates: the entries X_kl with k <= l, row by row, m(m+1)/2 of them. */
static void pack(int m, const double *X, double *x) {
    int k, l, c = 0;
    for (k = 0; k < m; k++)
        for (l = k; l < m; l++) x[c++] = AT(X, m, k, l);
}

static void unpack(int m, const double *x, double *X) {
    int k, l, c = 0;
    for (k = 0; k < m; k++)
        for (l = k; l < m; l++, c++) AT(X, m, k, l) = AT(X, m, l, k) = x[c];
}

/* The packed matrix (p x p, p = m(m+1)/2) of X -> A'X + XA + w (N'XM + M'XN) on symmetric X. Equation (i, j),
   unknown X_kl: A_ki d_jl + d_ik A_lj + w (N_ki M_lj + M_ki N_lj), plus the same with k and l swapped when k != l
   (X_kl stands for X_lk too). With M = N and w = 1/2 it is the generalized Lyapunov operator A'X + XA + N'XN. */
static void packed_operator(int m, const double *A, const double *N, const double *M, double w, double *op) {
    int size = m * (m + 1) / 2, i, j, k, l, row = 0, column;
    for (i = 0; i < m; i++)
        for (j = i; j < m; j++, row++) {
            column = 0;
            for (k = 0; k < m; k++)
                for (l = k; l < m; l++, column++) {
                    double value = w * (AT(N, m, k, i) * AT(M, m, l, j) + AT(M, m, k, i) * AT(N, m, l, j));
                    if (j == l) value += AT(A, m, k, i);
                    if (i == k) value += AT(A, m, l, j);
                    if (k != l) {
                        value += w * (AT(N, m, l, i) * AT(M, m, k, j) + AT(M, m, l, i) * AT(N, m, k, j));
                        if (j == k) value += AT(A, m, l, i);
                        if (i == l) value += AT(A, m, k, j);
                    }
                    AT(op, size, row, column) = value;
                }
        }
}

/* The equation is symmetric, so it is solved in packed coordinates: m(m+1)/2 unknowns instead of m^2, eight
   times less work for the dense solve. */
static int kronecker_solve(int m, const double *A, const double *N, const double *Q, double *X) {
    int size = m * (m + 1) / 2, i, status;
    double *op = matrix((size_t)size, (size_t)size), *x = matrix((size_t)size, 1);
    if (!op || !x) {
        free(op);
        free(x);
        return LA_NO_MEMORY;
    }
    packed_operator(m, A, N, N, 0.5, op);
    pack(m, Q, x);
    for (i = 0; i < size; i++) x[i] = -x[i];
    status = la_solve(size, op, x, 1);
    if (status == LA_OK) unpack(m, x, X);
    free(op);
    free(x);
    return status;
}

/* The operator X -> A'X + XA + N'XN on one real Schur form A = U T U', in its coordinates (Ns = U'NU). */
typedef struct {
    int m;
    double *T, *U, *Ns, *work;
} Lyapunov;

static void free_lyapunov(Lyapunov *op) {
    free(op->T), free(op->U), free(op->Ns), free(op->work);
    memset(op, 0, sizeof *op);
}

/* LA_DOMAIN when hurwitz and A is not Hurwitz (then the operator is not stable): the diagonal of T holds every real
   part. Without the check the equation still has its unique solution unless two eigenvalues of A add up to 0 (Newton's
   method on a fold crosses the stability boundary). */
static int lyapunov_factor(int m, const double *A, const double *N, int hurwitz, Lyapunov *op) {
    size_t size = (size_t)m * m;
    double *wr = matrix((size_t)m, 2);
    int i, status = LA_NO_MEMORY;
    op->m = m;
    op->T = matrix(size, 1), op->U = matrix(size, 1), op->Ns = matrix(size, 1), op->work = matrix(size, 1);
    if (!wr || !op->T || !op->U || !op->Ns || !op->work) goto done;
    if ((status = la_schur(m, A, op->T, op->U, wr, wr + m)) != LA_OK) goto done;
    for (i = 0; i < m && hurwitz; i++)
        if (AT(op->T, m, i, i) >= 0.0) {
            status = LA_DOMAIN;
            goto done;
        }
    la_mul(m, m, m, N, op->U, op->work);
    la_mul_tn(m, m, m, op->U, op->work, op->Ns);
done:
    free(wr);
    return status;
}

/* Y = U'XU (to = 1) or UXU' (to = 0) for a symmetric X */
static void change_basis(const Lyapunov *op, const double *X, double *Y, int to) {
    int m = op->m;
    if (to) {
        la_mul(m, m, m, X, op->U, op->work);
        la_mul_tn_symmetric(m, m, op->U, op->work, Y);
    } else {
        la_mul_nt(m, m, m, X, op->U, op->work);
        la_mul_symmetric(m, m, op->U, op->work, Y);
    }
}

/* out = Ns'XNs, the diffusion part in Schur coordinates, for a symmetric X */
static void diffusion(const Lyapunov *op, const double *X, double *out) {
    la_mul(op->m, op->m, op->m, X, op->Ns, op->work);
    la_mul_tn_symmetric(op->m, op->m, op->Ns, op->work, out);
}

/* Y = C - Ns'XNs in Schur coordinates (Y may be C) */
static void minus_diffusion(const Lyapunov *op, const double *C, const double *X, double *Y, double *scratch) {
    int i;
    diffusion(op, X, scratch);
    for (i = 0; i < op->m * op->m; i++) Y[i] = C[i] - scratch[i];
}

typedef struct {
    const Lyapunov *op;
    double *scratch;
} Preconditioned;

/* v -> v + L^-1(Ns'VNs), L(Y) = T'Y + YT: the operator the sweeps iterate, for GMRES */
static void preconditioned(void *context, const double *v, double *out) {
    const Preconditioned *c = (const Preconditioned *)context;
    int i;
    diffusion(c->op, v, c->scratch);
    la_lyapunov_schur(c->op->m, c->op->T, c->scratch, out);
    for (i = 0; i < c->op->m * c->op->m; i++) out[i] += v[i];
}

/* Restarted GMRES (modified Gram-Schmidt, Givens rotations) for apply(x) = b from x, as scipy's gmres with
   rtol = tol, atol = 0: converged when |b - apply(x)| <= tol |b|; cycles of at most `restart` steps. */
static int gmres(int count, void (*apply)(void *, const double *, double *), void *context, const double *b,
                 double *x, double tol, int restart, int cycles) {
    double *V = matrix((size_t)(restart + 1), (size_t)count), *H = matrix((size_t)(restart + 1), (size_t)restart);
    double *g = matrix((size_t)(restart + 1), 1), *cs = matrix((size_t)restart, 1), *sn = matrix((size_t)restart, 1);
    double *y = matrix((size_t)restart, 1), goal;
    int cycle, i, j, k, status = LA_NO_MEMORY;
    if (!V || !H || !g || !cs || !sn || !y) goto done;
    goal = tol * la_norm_fro(count, b);
    status = LA_NOT_CONVERGED;
    for (cycle = 0; cycle <= cycles; cycle++) { /* the last pass only measures the residual */
        double beta;
        int steps = 0;
        apply(context, x, V);
        for (i = 0; i < count; i++) V[i] = b[i] - V[i];
        beta = la_norm_fro(count, V);
        if (!isfinite(beta)) break;
        if (beta <= goal) {
            status = LA_OK;
            break;
        }
        if (cycle == cycles) break;
        for (i = 0; i < count; i++) V[i] /= beta;
        memset(g, 0, sizeof(double) * (size_t)(restart + 1));
        g[0] = beta;
        for (j = 0; j < restart; j++) {
            double *w = V + (size_t)(j + 1) * count, norm;
            apply(context, V + (size_t)j * count, w);
            for (k = 0; k <= j; k++) {
                const double *v = V + (size_t)k * count;
                double dot = 0.0;
                for (i = 0; i < count; i++) dot += w[i] * v[i];
                AT(H, restart, k, j) = dot;
                for (i = 0; i < count; i++) w[i] -= dot * v[i];
            }
            norm = la_norm_fro(count, w);
            AT(H, restart, j + 1, j) = norm;
            for (k = 0; k < j; k++) { /* the earlier rotations, then a new one that zeroes H(j+1, j) */
                double a = AT(H, restart, k, j), c = AT(H, restart, k + 1, j);
                AT(H, restart, k, j) = cs[k] * a + sn[k] * c;
                AT(H, restart, k + 1, j) = -sn[k] * a + cs[k] * c;
            }
            {
                double a = AT(H, restart, j, j), r = la_hypot(a, norm);
                cs[j] = r > 0.0 ? a / r : 1.0, sn[j] = r > 0.0 ? norm / r : 0.0;
                AT(H, restart, j, j) = r, AT(H, restart, j + 1, j) = 0.0;
                g[j + 1] = -sn[j] * g[j], g[j] = cs[j] * g[j];
            }
            steps = j + 1;
            if (fabs(g[j + 1]) <= goal || !(norm > 0.0)) break;
            for (i = 0; i < count; i++) w[i] /= norm;
        }
        for (j = steps - 1; j >= 0; j--) { /* x += V y with H y = g, H upper triangular */
            double sum = g[j];
            for (k = j + 1; k < steps; k++) sum -= AT(H, restart, j, k) * y[k];
            y[j] = sum / AT(H, restart, j, j);
        }
        for (j = 0; j < steps; j++) {
            const double *v = V + (size_t)j * count;
            for (i = 0; i < count; i++) x[i] += y[j] * v[i];
        }
    }
done:
    free(V), free(H), free(g), free(cs), free(sn), free(y);
    return status;
}

/* A'X + XA + N'XN + Q = 0 on one Schur form (fmu_hinf.synthesis.lyapunov's "schur" method): sweeps
   X <- L^-1(-Q - N'XN); they contract exactly when (A, N) is mean-square stable, and GMRES on the same
   preconditioned operator takes over once the measured rate says the sweeps would need more than MAX_SWEEPS. */
static int schur_solve(const Lyapunov *op, const double *Q, double *X) {
    int m = op->m, sweep, i, status = LA_NO_MEMORY;
    size_t size = (size_t)m * m;
    double *Qs = matrix(size, 1), *Y = matrix(size, 1), *Z = matrix(size, 1), previous = -1.0;
    if (!Qs || !Y || !Z) goto done;
    change_basis(op, Q, Qs, 1);
    for (i = 0; i < m * m; i++) Qs[i] = -Qs[i];
    la_lyapunov_schur(m, op->T, Qs, Y); /* X = L^-1(-Qs), Y as scratch */
    la_copy(m * m, Y, Z);
    for (sweep = 0; sweep < MAX_SWEEPS; sweep++) {
        double step = 0.0, goal;
        minus_diffusion(op, Qs, Z, Y, X);
        la_lyapunov_schur(m, op->T, Y, Y);
        for (i = 0; i < m * m; i++) {
            step = fmax(step, fabs(Y[i] - Z[i]));
            Z[i] = Y[i];
        }
        goal = LYAPUNOV_RTOL * fmax(1.0, la_norm_max(m * m, Z));
        if (step <= goal) {
            status = LA_OK;
            goto found;
        }
        if (!isfinite(step)) break;
        if (previous > 0.0) {
            double ratio = step / previous;
            if (ratio >= 1.0 || log(goal / step) / log(ratio) > MAX_SWEEPS) break;
        }
        previous = step;
    }
    {
        Preconditioned context;
        context.op = op, context.scratch = X;
        la_lyapunov_schur(m, op->T, Qs, Y); /* (I + G) X = L^-1(-Qs), from the last sweep */
        status = gmres(m * m, preconditioned, &context, Y, Z, LYAPUNOV_RTOL,
                       m * m < GMRES_RESTART ? m * m : GMRES_RESTART, GMRES_CYCLES);
        if (status != LA_OK) status = LA_SINGULAR;
    }
found:
    if (status == LA_OK) change_basis(op, Z, X, 0);
done:
    free(Qs);
    free(Y);
    free(Z);
    return status;
}

int gl_solve(int m, const double *A, const double *N, const double *Q, double *X, int kronecker) {
    int status;
    if (kronecker < 0) kronecker = m <= KRONECKER_LIMIT;
    if (kronecker) {
        status = kronecker_solve(m, A, N, Q, X);
    } else {
        Lyapunov op;
        memset(&op, 0, sizeof op);
        status = lyapunov_factor(m, A, N, 1, &op);
        if (status == LA_OK) status = schur_solve(&op, Q, X);
        free_lyapunov(&op);
    }
    if (status == LA_OK && !la_all_finite(m * m, X)) status = LA_NOT_CONVERGED;
    if (status == LA_OK) la_symmetrize(m, X);
    return status;
}

int mean_square_stable(int m, const double *A, const double *N) {
    double *I = matrix((size_t)m, (size_t)m), *X = matrix((size_t)m, (size_t)m);
    int stable = 0;
    if (I && X) {
        la_identity(m, I);
        stable = gl_solve(m, A, N, I, X, -1) == LA_OK && la_cholesky(m, X) == LA_OK;
    }
    free(I);
    free(X);
    return stable;
}

/* -- the parts of H(P) ------------------------------------------------------------------------- */

void ric_M(const Inequality *h, const double *P, double rho, double *M) {
    int i;
    la_congruence(h->m, h->nv, h->B2, P, M);
    for (i = 0; i < h->nv * h->nv; i++) M[i] = -M[i];
    for (i = 0; i < h->nv; i++) AT(M, h->nv, i, i) += rho * rho;
}

/* S = P B1 + A1' P B2 (m x nv) */
static void coupling(const Inequality *h, const double *P, double *S) {
    int m = h->m, nv = h->nv, i;
    double *PB2 = matrix((size_t)m, (size_t)nv), *work = matrix((size_t)m, (size_t)nv);
    if (!PB2 || !work) goto done;
    la_mul(m, m, nv, P, h->B1, S);
    la_mul(m, m, nv, P, h->B2, PB2);
    la_mul_tn(m, m, nv, h->A1, PB2, work);
    for (i = 0; i < m * nv; i++) S[i] += work[i];
done:
    free(PB2);
    free(work);
}

int ric_control_gain(const Inequality *h, const double *P, double *K) {
    int i;
    if (h->nu == 0) return LA_OK;
    la_mul_tn(h->nu, h->m, h->m, h->B, P, K); /* B'P */
    i = la_solve(h->nu, h->R, K, h->m);
    if (i != LA_OK) return i;
    for (i = 0; i < h->nu * h->m; i++) K[i] = -K[i];
    return LA_OK;
}

int ric_disturbance_gain(const Inequality *h, const double *P, double rho, double *L) {
    int m = h->m, nv = h->nv, i, j, status;
    double *M = matrix((size_t)nv, (size_t)nv), *S = matrix((size_t)m, (size_t)nv);
    status = LA_NO_MEMORY;
    if (M && S) {
        ric_M(h, P, rho, M);
        coupling(h, P, S);
        for (i = 0; i < nv; i++)
            for (j = 0; j < m; j++) AT(L, m, i, j) = AT(S, nv, j, i);
        status = la_solve(nv, M, L, m);
    }
    free(M);
    free(S);
    return status;
}

int ric_terms(const Inequality *h, const double *P, double rho, double *terms) {
    int m = h->m, nv = h->nv, nu = h->nu, i, status = LA_NO_MEMORY;
    size_t size = (size_t)m * m;
    double *drift = terms, *diffusion = terms + size, *Q = terms + 2 * size, *control = terms + 3 * size;
    double *worst = terms + 4 * size, *S = matrix((size_t)m, (size_t)nv), *L = matrix((size_t)nv, (size_t)m);
    double *K = matrix((size_t)(nu ? nu : 1), (size_t)m), *BtP = matrix((size_t)(nu ? nu : 1), (size_t)m);
    if (!S || !L || !K || !BtP) goto done;
    la_mul_tn(m, m, m, h->A, P, drift); /* A'P, then + PA */
    {
        double *PA = matrix(size, 1);
        if (!PA) goto done;
        la_mul(m, m, m, P, h->A, PA);
        for (i = 0; i < m * m; i++) drift[i] += PA[i];
        free(PA);
    }
    la_congruence(m, m, h->A1, P, diffusion);
    la_copy(m * m, h->Q, Q);
    memset(control, 0, sizeof(double) * size);
    if (nu) {
        la_mul_tn(nu, m, m, h->B, P, BtP);
        la_copy(nu * m, BtP, K);
        if ((status = la_solve(nu, h->R, K, m)) != LA_OK) goto done; /* R^-1 B'P */
        la_mul_tn(m, nu, m, BtP, K, control);                        /* P B R^-1 B' P */
        for (i = 0; i < m * m; i++) control[i] = -control[i];
    }
    coupling(h, P, S);
    if ((status = ric_disturbance_gain(h, P, rho, L)) != LA_OK) goto done; /* M^-1 S' */
    la_mul(m, nv, m, S, L, worst);
    status = LA_OK;
done:
    free(S);
    free(L);
    free(K);
    free(BtP);
    return status;
}

int ric_closed_loop(const Inequality *h, const double *P, double rho, double *A_closed, double *A1_closed) {
    int m = h->m, nu = h->nu, nv = h->nv, i, status = LA_NO_MEMORY;
    double *K = matrix((size_t)(nu ? nu : 1), (size_t)m), *L = matrix((size_t)nv, (size_t)m);
    double *work = matrix((size_t)m, (size_t)m);
    if (!K || !L || !work) goto done;
    la_copy(m * m, h->A, A_closed);
    la_copy(m * m, h->A1, A1_closed);
    if (nu) {
        if ((status = ric_control_gain(h, P, K)) != LA_OK) goto done;
        la_mul(m, nu, m, h->B, K, work);
        for (i = 0; i < m * m; i++) A_closed[i] += work[i];
    }
    if ((status = ric_disturbance_gain(h, P, rho, L)) != LA_OK) goto done;
    la_mul(m, nv, m, h->B1, L, work);
    for (i = 0; i < m * m; i++) A_closed[i] += work[i];
    la_mul(m, nv, m, h->B2, L, work);
    for (i = 0; i < m * m; i++) A1_closed[i] += work[i];
    status = LA_OK;
done:
    free(K);
    free(L);
    free(work);
    return status;
}

static double norm_2_symmetric(int m, const double *A) {
    double *w = matrix((size_t)m, 1), value = 0.0;
    int i;
    if (w && la_sym_eig(m, A, w, NULL) == LA_OK)
        for (i = 0; i < m; i++) value = fmax(value, fabs(w[i]));
    free(w);
    return value;
}

static double min_eig(int m, const double *A) {
    double *w = matrix((size_t)m, 1), value = -INFINITY;
    if (w && la_sym_eig(m, A, w, NULL) == LA_OK) value = w[0];
    free(w);
    return value;
}

static double absolute_margin(const Inequality *h, double margin) {
    return margin * fmax(norm_2_symmetric(h->m, h->Q), DBL_MIN);
}

/* -- the disturbance-free start ---------------------------------------------------------------- */

/* Kleinman's iteration on the stochastic LQ equation A'P + PA + A1'PA1 + Q - PBR^-1B'P = 0 from a gain K that
   makes (A + BK, A1) mean-square stable; A may carry a discount (shift). */
static int kleinman(const Inequality *h, const double *Q, double shift, double *K, double *P) {
    int m = h->m, nu = h->nu, iteration, i, status = LA_NO_MEMORY;
    size_t size = (size_t)m * m;
    double *Ac = matrix(size, 1), *Qc = matrix(size, 1), *work = matrix(size, 1), *previous = matrix(size, 1);
    if (!Ac || !Qc || !work || !previous) goto done;
    for (iteration = 0; iteration < LQ_ITERATIONS; iteration++) {
        double change = 0.0;
        la_mul(m, nu, m, h->B, K, Ac);
        for (i = 0; i < m * m; i++) Ac[i] += h->A[i] - (i % (m + 1) == 0 ? shift : 0.0);
        la_congruence(nu, m, K, h->R, Qc);
        for (i = 0; i < m * m; i++) Qc[i] += Q[i];
        la_copy(m * m, P, previous);
        if ((status = gl_solve(m, Ac, h->A1, Qc, P, -1)) != LA_OK) goto done;
        if ((status = ric_control_gain(h, P, K)) != LA_OK) goto done;
        for (i = 0; i < m * m; i++) change = fmax(change, fabs(P[i] - previous[i]));
        if (iteration > 0 && change <= LYAPUNOV_RTOL * fmax(1.0, la_norm_max(m * m, P))) {
            status = LA_OK;
            goto done;
        }
    }
    status = LA_NOT_CONVERGED;
done:
    free(Ac);
    free(Qc);
    free(work);
    free(previous);
    return status;
}

static int shifted_stable(const Inequality *h, const double *K, double shift) {
    int m = h->m, i, stable;
    double *Ac = matrix((size_t)m, (size_t)m);
    if (!Ac) return 0;
    la_mul(m, h->nu, m, h->B, K, Ac);
    for (i = 0; i < m * m; i++) Ac[i] += h->A[i] - (i % (m + 1) == 0 ? shift : 0.0);
    stable = mean_square_stable(m, Ac, h->A1);
    free(Ac);
    return stable;
}

/* The stabilising solution of the disturbance-free (rho = infinity) equation with Q + eps I, reached by a
   discount homotopy: K = 0 stabilises a heavily discounted system, and each solution stabilises a smaller
   discount. */
int ric_lq_start(const Inequality *h, double margin, double *P) {
    int m = h->m, i, status = LA_NO_MEMORY, tries;
    double *Q = matrix((size_t)m, (size_t)m), *K = matrix((size_t)h->nu, (size_t)m), shift = 1.0;
    if (!Q || !K) goto done;
    la_copy(m * m, h->Q, Q);
    for (i = 0; i < m; i++) AT(Q, m, i, i) += absolute_margin(h, margin);
    for (tries = 0; tries < LQ_DISCOUNT_DOUBLINGS && !shifted_stable(h, K, shift); tries++) shift *= 2;
    if (tries == LQ_DISCOUNT_DOUBLINGS) {
        status = RIC_FAILED;
        goto done;
    }
    memset(P, 0, sizeof(double) * (size_t)m * m);
    for (tries = 0; tries < LQ_HOMOTOPY_STEPS; tries++) {
        double next;
        if ((status = kleinman(h, Q, shift, K, P)) != LA_OK) goto done;
        if (shift == 0.0) break;
        next = shift < LQ_DISCOUNT_FLOOR ? 0.0 : shift / 4;
        while (!shifted_stable(h, K, next)) {
            next = (next + shift) / 2;
            if (shift - next <= LQ_DISCOUNT_RTOL * shift) {
                status = RIC_FAILED; /* not stabilisable: the discount cannot be lowered */
                goto done;
            }
        }
        shift = next;
    }
    status = shift == 0.0 ? LA_OK : RIC_FAILED;
done:
    free(Q);
    free(K);
    return status == LA_OK ? RIC_OK : RIC_FAILED;
}

/* -- Newton's method --------------------------------------------------------------------------- */

static const char *lyapunov_failure(int status) {
    if (status == LA_DOMAIN) return "A is not Hurwitz";
    return status == LA_NOT_CONVERGED ? "the solution is not finite" : "the generalized Lyapunov operator is singular";
}

#define FAILED(...) (snprintf(result->reason, sizeof result->reason, __VA_ARGS__), RIC_FAILED)

static int newton(const Inequality *h, double rho, double *P, double margin, double tol, int max_iterations,
                  RiccatiResult *result) {
    int m = h->m, nu = h->nu, nv = h->nv, iteration, i, rising = 0, status = RIC_NO_MEMORY;
    size_t size = (size_t)m * m;
    double epsilon = absolute_margin(h, margin), residual = INFINITY, scale = 1.0;
    double *M = matrix((size_t)nv, (size_t)nv), *K = matrix((size_t)(nu ? nu : 1), (size_t)m);
    double *L = matrix((size_t)nv, (size_t)m), *Ac = matrix(size, 1), *A1c = matrix(size, 1), *Qc = matrix(size, 1);
    double *work = matrix(size, 1), *terms = matrix(5 * size, 1);
    if (!M || !K || !L || !Ac || !A1c || !Qc || !work || !terms) goto done;
    for (iteration = 1; iteration <= max_iterations; iteration++) {
        double largest, new_residual;
        int t, solved;
        ric_M(h, P, rho, M);
        if (min_eig(nv, M) <= 0.0) {
            status = FAILED("M(P) = ρ²I − B2'PB2 lost positive definiteness at ρ = %.6g", rho);
            goto done;
        }
        if (ric_control_gain(h, P, K) != LA_OK || ric_disturbance_gain(h, P, rho, L) != LA_OK ||
            ric_closed_loop(h, P, rho, Ac, A1c) != LA_OK) {
            status = FAILED("M(P) became singular at ρ = %.6g", rho);
            goto done;
        }
        la_copy(m * m, h->Q, Qc);
        for (i = 0; i < m; i++) AT(Qc, m, i, i) += epsilon;
        if (nu) {
            la_congruence(nu, m, K, h->R, work);
            for (i = 0; i < m * m; i++) Qc[i] += work[i];
        }
        la_mul_tn(m, nv, m, L, L, work);
        for (i = 0; i < m * m; i++) Qc[i] -= rho * rho * work[i];
        if ((solved = gl_solve(m, Ac, A1c, Qc, P, -1)) != LA_OK) {
            status = FAILED("Newton step failed at ρ = %.6g: %s", rho, lyapunov_failure(solved));
            goto done;
        }
        if (ric_terms(h, P, rho, terms) != LA_OK) {
            status = FAILED("M(P) became singular at ρ = %.6g", rho);
            goto done;
        }
        largest = 0.0;
        for (t = 0; t < 5; t++) largest = fmax(largest, la_norm_max(m * m, terms + t * size));
        scale = largest + epsilon;
        for (i = 0; i < m * m; i++) work[i] = terms[i] + terms[size + i] + terms[2 * size + i] + terms[3 * size + i]
                                            + terms[4 * size + i] + (i % (m + 1) == 0 ? epsilon : 0.0);
        new_residual = la_norm_max(m * m, work) / scale;
        if (!isfinite(new_residual) || scale > NEWTON_DIVERGENCE) {
            status = FAILED("Newton iterates diverge at ρ = %.6g", rho);
            goto done;
        }
        rising = new_residual >= residual ? rising + 1 : 0;
        residual = new_residual;
        if (residual <= tol) break;
        if (rising >= 4) {
            status = FAILED("Newton's method does not converge at ρ = %.6g", rho);
            goto done;
        }
    }
    if (iteration > max_iterations) {
        status = FAILED("no convergence in %d Newton steps at ρ = %.6g", max_iterations, rho);
        goto done;
    }
    la_symmetrize(m, P);
    ric_M(h, P, rho, M);
    if (min_eig(nv, M) <= 0.0 || min_eig(m, P) < -tol * scale) {
        status = FAILED("the Riccati solution at ρ = %.6g is not admissible", rho);
        goto done;
    }
    if (ric_closed_loop(h, P, rho, Ac, A1c) != LA_OK || !mean_square_stable(m, Ac, A1c)) {
        status = FAILED("the Riccati solution at ρ = %.6g is not stabilising", rho);
        goto done;
    }
    result->rho = rho;
    result->margin = epsilon;
    result->iterations = iteration;
    result->residual = residual;
    status = RIC_OK;
done:
    free(M);
    free(K);
    free(L);
    free(Ac);
    free(A1c);
    free(Qc);
    free(work);
    free(terms);
    return status;
}

int ric_solve(const Inequality *h, double rho, const double *start, double margin, double tol, int max_iterations,
              double *P, RiccatiResult *result) {
    int m = h->m;
    if (start) {
        la_copy(m * m, start, P);
        return newton(h, rho, P, margin, tol, max_iterations, result);
    }
    if (mean_square_stable(m, h->A, h->A1)) {
        memset(P, 0, sizeof(double) * (size_t)m * m);
        if (newton(h, rho, P, margin, tol, max_iterations, result) == RIC_OK) return RIC_OK;
        if (h->nu == 0) return RIC_FAILED;
    } else if (h->nu == 0) {
        return RIC_FAILED; /* no control player and an unstable closed loop */
    }
    /* K = 0 was the start and failed, or the open loop is unstable: start from the disturbance-free solution */
    if (ric_lq_start(h, margin, P) != RIC_OK) return RIC_FAILED;
    return newton(h, rho, P, margin, tol, max_iterations, result);
}

static double lower_bound(const Inequality *h, const double *P) {
    int nv = h->nv, i;
    double *G = matrix((size_t)nv, (size_t)nv), *w = matrix((size_t)nv, 1), largest = 0.0;
    if (G && w) {
        la_congruence(h->m, nv, h->B2, P, G);
        if (la_sym_eig(nv, G, w, NULL) == LA_OK)
            for (i = 0; i < nv; i++) largest = fmax(largest, w[i]);
    }
    free(G);
    free(w);
    return sqrt(largest);
}

/* The first of rho, 2 rho, 4 rho, ... (into rho) with a stabilising solution P; 0 when none up to
   2^FEASIBLE_DOUBLINGS rho. */
static int first_feasible(const Inequality *h, double margin, double *rho, double *P, RiccatiResult *result) {
    int tries;
    for (tries = 0; tries < FEASIBLE_DOUBLINGS; tries++, *rho *= 2)
        if (ric_solve(h, *rho, NULL, margin, NEWTON_RTOL, NEWTON_STEPS, P, result) == RIC_OK) return 1;
    return 0;
}

int ric_min_rho(const Inequality *h, double rho_start, double rtol, double margin, double low_guess, double *rho_min,
                double *P, RiccatiResult *result) {
    int m = h->m;
    double high = rho_start, low, *trial = matrix((size_t)m, (size_t)m);
    RiccatiResult attempt;
    if (!trial) return RIC_NO_MEMORY;
    if (!first_feasible(h, margin, &high, P, result)) {
        free(trial);
        return RIC_FAILED;
    }
    low = lower_bound(h, P);
    if (low_guess > 0.0 && low < low_guess && low_guess < high) {
        if (ric_solve(h, low_guess, P, margin, NEWTON_RTOL, BISECTION_STEPS, trial, &attempt) == RIC_OK) {
            la_copy(m * m, trial, P);
            *result = attempt;
            high = low_guess;
        } else {
            low = low_guess;
        }
    }
    while (high - low > rtol * high && high > MIN_RHO_FLOOR * rho_start) {
        double middle = (low + high) / 2;
        if (ric_solve(h, middle, P, margin, NEWTON_RTOL, BISECTION_STEPS, trial, &attempt) == RIC_OK) {
            la_copy(m * m, trial, P);
            *result = attempt;
            high = middle;
            low = fmax(low, lower_bound(h, P));
        } else {
            low = middle;
        }
    }
    *rho_min = high;
    free(trial);
    return RIC_OK;
}

int ric_boundary_covariance(const Inequality *h, const double *P, double rho, double *S) {
    int m = h->m, iteration, i, status = RIC_NO_MEMORY;
    size_t size = (size_t)m * m;
    double *Ac = matrix(size, 1), *A1c = matrix(size, 1), *At = matrix(size, 1), *A1t = matrix(size, 1);
    double *next = matrix(size, 1);
    if (!Ac || !A1c || !At || !A1t || !next) goto done;
    status = RIC_FAILED;
    if (ric_closed_loop(h, P, rho, Ac, A1c) != LA_OK) goto done;
    la_transpose(m, m, Ac, At);
    la_transpose(m, m, A1c, A1t);
    la_identity(m, S);
    for (i = 0; i < m * m; i++) S[i] /= m;
    for (iteration = 0; iteration < 8; iteration++) { /* inverse iteration on the adjoint operator */
        double trace = 0.0;
        if (gl_solve(m, At, A1t, S, next, m <= COVARIANCE_KRONECKER_LIMIT) != LA_OK) goto done;
        for (i = 0; i < m; i++) trace += AT(next, m, i, i);
        for (i = 0; i < m * m; i++) S[i] = next[i] / trace;
    }
    la_symmetrize(m, S);
    status = RIC_OK;
done:
    free(Ac);
    free(A1c);
    free(At);
    free(A1t);
    free(next);
    return status;
}

/* -- the fold of the bounded-real branch -------------------------------------------------------- */

/* M = gamma I - B2'PB2, L = M^-1 S', Ac = A + B1 L, A1c = A1 + B2 L at gamma = rho^2 (no control player). */
static int closed_loop_at(const Inequality *h, const double *P, double gamma, double *M, double *L, double *Ac,
                          double *A1c) {
    int m = h->m, nv = h->nv, i, j, status;
    double *S = matrix((size_t)m, (size_t)nv), *work = matrix((size_t)m, (size_t)m);
    status = LA_NO_MEMORY;
    if (!S || !work) goto done;
    la_congruence(m, nv, h->B2, P, M);
    for (i = 0; i < nv * nv; i++) M[i] = -M[i];
    for (i = 0; i < nv; i++) AT(M, nv, i, i) += gamma;
    coupling(h, P, S);
    for (i = 0; i < nv; i++)
        for (j = 0; j < m; j++) AT(L, m, i, j) = AT(S, nv, j, i);
    if ((status = la_solve(nv, M, L, m)) != LA_OK) goto done;
    la_mul(m, nv, m, h->B1, L, work);
    for (i = 0; i < m * m; i++) Ac[i] = h->A[i] + work[i];
    la_mul(m, nv, m, h->B2, L, work);
    for (i = 0; i < m * m; i++) A1c[i] = h->A1[i] + work[i];
done:
    free(S);
    free(work);
    return status;
}

/* F = A'P + PA + A1'PA1 + Q + eps I + S L at the closed loop's L (Sc m x nv, work m x m: scratch) */
static void fold_residual(const Inequality *h, const double *P, double epsilon, const double *L, double *Sc,
                          double *work, double *F) {
    int m = h->m, i;
    la_mul_tn(m, m, m, h->A, P, F);
    la_mul(m, m, m, P, h->A, work);
    for (i = 0; i < m * m; i++) F[i] += work[i];
    la_congruence(m, m, h->A1, P, work);
    for (i = 0; i < m * m; i++) F[i] += work[i] + h->Q[i];
    for (i = 0; i < m; i++) AT(F, m, i, i) += epsilon;
    coupling(h, P, Sc);
    la_mul(m, h->nv, m, Sc, L, work);
    for (i = 0; i < m * m; i++) F[i] += work[i];
    la_symmetrize(m, F);
}

/* L_phi = M^-1 (B1'phi + B2'phi A1c), the change of the worst-case gain along phi (B2_phi, product: nv x m) */
static int phi_gain(const Inequality *h, const double *phi, const double *M, const double *A1c, double *B2_phi,
                    double *product, double *L_phi) {
    int m = h->m, nv = h->nv, i;
    la_mul_tn(nv, m, m, h->B1, phi, L_phi);
    la_mul_tn(nv, m, m, h->B2, phi, B2_phi);
    la_mul(nv, m, m, B2_phi, A1c, product);
    for (i = 0; i < nv * m; i++) L_phi[i] += product[i];
    return la_solve(nv, M, L_phi, m);
}

/* Scratch for the fold: the closed loop at (P, gamma) and the packed operators. */
typedef struct {
    int m, nv, p;
    double *M, *M_factor, *L, *Ac, *A1c, *J, *x, *X, *work, *L_phi, *B2_phi, *product, *E, *F, *jacobian, *rhs;
    int *piv;
} FoldWork;

static void free_fold_work(FoldWork *w) {
    free(w->M), free(w->M_factor), free(w->L), free(w->Ac), free(w->A1c), free(w->J), free(w->x), free(w->X);
    free(w->work), free(w->L_phi), free(w->B2_phi), free(w->product), free(w->E), free(w->F), free(w->jacobian);
    free(w->rhs), free(w->piv);
}

static int fold_work(const Inequality *h, FoldWork *w) {
    size_t m = (size_t)h->m, nv = (size_t)h->nv, p = m * (m + 1) / 2, n = 2 * p + 1;
    w->m = h->m, w->nv = h->nv, w->p = (int)p;
    w->M = matrix(nv, nv), w->L = matrix(nv, m), w->Ac = matrix(m, m), w->A1c = matrix(m, m), w->J = matrix(p, p);
    w->x = matrix(p, 1), w->X = matrix(m, m), w->work = matrix(m, m), w->L_phi = matrix(nv, m);
    w->B2_phi = matrix(nv, m), w->product = matrix(nv, m), w->M_factor = matrix(nv, nv);
    w->E = matrix(m, m), w->F = matrix(m, m), w->jacobian = matrix(n, n), w->rhs = matrix(n, 1);
    w->piv = (int *)calloc(n, sizeof(int));
    return w->M && w->M_factor && w->L && w->Ac && w->A1c && w->J && w->x && w->X && w->work && w->L_phi &&
           w->B2_phi && w->product && w->E && w->F && w->jacobian && w->rhs && w->piv;
}

/* The eigenvector of the closed-loop operator nearest 0, by inverse iteration from I: near the fold the rightmost
   eigenvalue is O(sqrt(rho - rho*)) and the others O(1), so a few sweeps start Newton's method well. */
static int null_direction(const Inequality *h, const double *P, double gamma, FoldWork *w, double *phi) {
    int m = h->m, p = w->p, sweep, i;
    if (closed_loop_at(h, P, gamma, w->M, w->L, w->Ac, w->A1c) != LA_OK) return LA_SINGULAR;
    packed_operator(m, w->Ac, w->A1c, w->A1c, 0.5, w->J);
    if (la_lu_factor(p, w->J, w->piv) != LA_OK) return LA_SINGULAR;
    la_identity(m, w->X);
    pack(m, w->X, w->x);
    for (sweep = 0; sweep < NULL_DIRECTION_SWEEPS; sweep++) {
        double largest;
        la_lu_solve(p, w->J, w->piv, w->x, 1);
        largest = la_norm_max(p, w->x);
        if (!(largest > 0.0) || !isfinite(largest)) return LA_SINGULAR;
        for (i = 0; i < p; i++) w->x[i] /= largest;
    }
    unpack(m, w->x, phi);
    return LA_OK;
}

/* The fold at (P, gamma) if it ends the stabilising branch: M(P) > 0 and J - delta maps some X > 0 to -I (the
   operator is resolvent-positive, so its rightmost eigenvalue, 0 by the null vector, is the only one that is not
   stable). S receives the left null vector (trace 1), by inverse iteration on the same factors. */
static int accept_fold(const Inequality *h, const double *P, double gamma, FoldWork *w, double *S) {
    int m = h->m, p = w->p, nv = h->nv, i, sweep;
    double shift, trace = 0.0;
    if (!(isfinite(gamma) && gamma > 0.0) || !la_all_finite(m * m, P)) return 0;
    if (closed_loop_at(h, P, gamma, w->M, w->L, w->Ac, w->A1c) != LA_OK) return 0;
    la_copy(nv * nv, w->M, w->M_factor);
    if (la_cholesky(nv, w->M_factor) != LA_OK) return 0;
    packed_operator(m, w->Ac, w->A1c, w->A1c, 0.5, w->J);
    shift = FOLD_SHIFT * la_norm_max(p * p, w->J);
    for (i = 0; i < p; i++) AT(w->J, p, i, i) -= shift;
    if (la_lu_factor(p, w->J, w->piv) != LA_OK) return 0;
    la_identity(m, w->X);
    pack(m, w->X, w->x);
    for (i = 0; i < p; i++) w->x[i] = -w->x[i];
    la_lu_solve(p, w->J, w->piv, w->x, 1);
    unpack(m, w->x, w->X);
    if (la_cholesky(m, w->X) != LA_OK) return 0;
    la_identity(m, w->X); /* y = weights * pack(I): the packed form of the Frobenius pairing with I */
    pack(m, w->X, w->x);
    for (sweep = 0; sweep < NULL_VECTOR_SWEEPS; sweep++) {
        double largest;
        la_lu_solve_transposed(p, w->J, w->piv, w->x);
        largest = la_norm_max(p, w->x);
        if (!(largest > 0.0) || !isfinite(largest)) return 0;
        for (i = 0; i < p; i++) w->x[i] /= largest;
    }
    {
        int k, l, c = 0; /* S = unpack(y / weights) */
        for (k = 0; k < m; k++)
            for (l = k; l < m; l++, c++) w->x[c] /= k == l ? 1.0 : 2.0;
    }
    unpack(m, w->x, S);
    for (i = 0; i < m; i++) trace += AT(S, m, i, i);
    if (!(trace != 0.0) || !isfinite(trace)) return 0;
    for (i = 0; i < m * m; i++) S[i] /= trace;
    return 1;
}

/* Newton's method on the Moore-Spence system F(P, gamma) = 0, J(P, gamma) phi = 0, <phi0, phi> = 1 from (P, gamma,
   phi), in place; the number of steps when it ends on the stabilising fold, 0 otherwise. */
static int fold_newton(const Inequality *h, double epsilon, double *P, double *gamma, double *phi, FoldWork *w,
                       double *S) {
    int m = h->m, nv = h->nv, p = w->p, n = 2 * p + 1, step, i, j, k, l, c;
    double *normal = matrix((size_t)p, 1), *x_phi = matrix((size_t)p, 1), *F = matrix((size_t)m, (size_t)m);
    double *Sc = matrix((size_t)m, (size_t)nv), *packed = matrix((size_t)p, 1), norm2 = 0.0;
    int result = 0, converged = 0;
    if (!normal || !x_phi || !F || !Sc || !packed) goto done;
    pack(m, phi, x_phi);
    c = 0;
    for (k = 0; k < m; k++)
        for (l = k; l < m; l++, c++) normal[c] = (k == l ? 1.0 : 2.0) * x_phi[c], norm2 += normal[c] * x_phi[c];
    if (!(norm2 > 0.0)) goto done;
    for (i = 0; i < p; i++) normal[i] /= norm2;
    for (step = 1; step <= FOLD_STEPS && !converged; step++) {
        double largest_change = 0.0, largest_P = 1.0;
        if (closed_loop_at(h, P, *gamma, w->M, w->L, w->Ac, w->A1c) != LA_OK) goto done;
        fold_residual(h, P, epsilon, w->L, Sc, w->work, F);
        packed_operator(m, w->Ac, w->A1c, w->A1c, 0.5, w->J);
        if (phi_gain(h, phi, w->M, w->A1c, w->B2_phi, w->product, w->L_phi) != LA_OK) goto done;
        la_mul(m, nv, m, h->B1, w->L_phi, w->E);     /* E = B1 L_phi */
        la_mul(m, nv, m, h->B2, w->L_phi, w->F);     /* F = B2 L_phi */
        memset(w->jacobian, 0, sizeof(double) * (size_t)n * n);
        for (i = 0; i < p; i++)
            for (j = 0; j < p; j++) AT(w->jacobian, n, i, j) = AT(w->jacobian, n, p + i, p + 1 + j) = AT(w->J, p, i, j);
        packed_operator(m, w->E, w->F, w->A1c, 1.0, w->J); /* D_P(J phi), reusing J's storage */
        for (i = 0; i < p; i++)
            for (j = 0; j < p; j++) AT(w->jacobian, n, p + i, j) = AT(w->J, p, i, j);
        la_mul_tn(m, nv, m, w->L, w->L, w->work);          /* D_gamma F = -L'L */
        pack(m, w->work, packed);
        for (i = 0; i < p; i++) AT(w->jacobian, n, i, p) = -packed[i];
        la_mul_tn(m, nv, m, w->L_phi, w->L, w->work);      /* D_gamma (J phi) = -(L_phi'L + L'L_phi) */
        for (i = 0; i < m; i++)
            for (j = i; j < m; j++) {
                double sum = AT(w->work, m, i, j) + AT(w->work, m, j, i);
                AT(w->work, m, i, j) = AT(w->work, m, j, i) = sum;
            }
        pack(m, w->work, packed);
        for (i = 0; i < p; i++) AT(w->jacobian, n, p + i, p) = -packed[i];
        for (j = 0; j < p; j++) AT(w->jacobian, n, 2 * p, p + 1 + j) = normal[j];
        /* right-hand side: -(F, J phi, <normal, phi> - 1), with J phi from the block just copied */
        pack(m, F, packed);
        for (i = 0; i < p; i++) {
            double image = 0.0;
            for (j = 0; j < p; j++) image += AT(w->jacobian, n, p + i, p + 1 + j) * x_phi[j];
            w->rhs[i] = -packed[i];
            w->rhs[p + i] = -image;
        }
        w->rhs[2 * p] = 1.0;
        for (j = 0; j < p; j++) w->rhs[2 * p] -= normal[j] * x_phi[j];
        if (la_solve(n, w->jacobian, w->rhs, 1) != LA_OK || !la_all_finite(n, w->rhs)) goto done;
        unpack(m, w->rhs, w->work);
        for (i = 0; i < m * m; i++) {
            P[i] += w->work[i];
            largest_change = fmax(largest_change, fabs(w->work[i]));
            largest_P = fmax(largest_P, fabs(P[i]));
        }
        *gamma += w->rhs[p];
        for (i = 0; i < p; i++) x_phi[i] += w->rhs[p + 1 + i];
        unpack(m, x_phi, phi);
        converged = fabs(w->rhs[p]) <= FOLD_NEWTON_GAMMA_RTOL * fabs(*gamma) && largest_change <= FOLD_NEWTON_RTOL * largest_P;
    }
    if (converged && accept_fold(h, P, *gamma, w, S)) result = step - 1;
done:
    free(normal);
    free(x_phi);
    free(F);
    free(Sc);
    free(packed);
    return result;
}

/* -- the fold above FOLD_LIMIT: Newton's steps on the closed-loop operator --------------------------- */

/* Scratch of the operator route (m x m unless said). */
typedef struct {
    int m, nv;
    double *M, *L, *Ac, *A1c, *L_phi, *B2_phi, *product; /* nv x nv, nv x m, m x m, m x m, nv x m, nv x m, nv x m */
    double *F, *X, *Y, *R, *work, *scratch, *first, *second, *normal, *Sc;  /* ..., Sc m x nv */
    double *b1, *b2, *l, *l0, *wide, *tall;          /* U'B1, U'B2 (m x nv), L_phi U, L U, nv x m, m x nv */
    double *in_x, *in_y, *image;                     /* the extended system's vectors unpacked */
    double sigma;                                    /* the shift of the preconditioning drift */
    const Lyapunov *op;                              /* its Schur form: the step's closed loop, less sigma */
} OperatorWork;

static void free_operator_work(OperatorWork *w) {
    free(w->M), free(w->L), free(w->Ac), free(w->A1c), free(w->L_phi), free(w->B2_phi), free(w->product);
    free(w->F), free(w->X), free(w->Y), free(w->R), free(w->work), free(w->scratch), free(w->first);
    free(w->second), free(w->normal), free(w->Sc), free(w->b1), free(w->b2), free(w->l), free(w->l0);
    free(w->wide), free(w->tall), free(w->in_x), free(w->in_y), free(w->image);
}

static int operator_work(const Inequality *h, OperatorWork *w) {
    size_t m = (size_t)h->m, nv = (size_t)h->nv;
    w->m = h->m, w->nv = h->nv;
    w->M = matrix(nv, nv), w->L = matrix(nv, m), w->Ac = matrix(m, m), w->A1c = matrix(m, m);
    w->L_phi = matrix(nv, m), w->B2_phi = matrix(nv, m), w->product = matrix(nv, m);
    w->F = matrix(m, m), w->X = matrix(m, m), w->Y = matrix(m, m), w->R = matrix(m, m), w->work = matrix(m, m);
    w->scratch = matrix(m, m), w->first = matrix(m, m), w->second = matrix(m, m), w->normal = matrix(m, m);
    w->Sc = matrix(m, nv), w->b1 = matrix(m, nv), w->b2 = matrix(m, nv), w->l = matrix(nv, m), w->l0 = matrix(nv, m);
    w->wide = matrix(nv, m), w->tall = matrix(m, nv), w->in_x = matrix(m, m), w->in_y = matrix(m, m);
    w->image = matrix(m, m);
    return w->M && w->L && w->Ac && w->A1c && w->L_phi && w->B2_phi && w->product && w->F && w->X && w->Y &&
           w->R && w->work && w->scratch && w->first && w->second && w->normal && w->Sc && w->b1 && w->b2 && w->l &&
           w->l0 && w->wide && w->tall && w->in_x && w->in_y && w->image;
}

/* X -> the symmetric X with J(X) = -Q on a factored operator */
static int operator_solve(const Lyapunov *op, const double *Q, double *X) {
    int status = schur_solve(op, Q, X);
    if (status == LA_OK) la_symmetrize(op->m, X);
    return status;
}

/* dP/dgamma and d^2P/dgamma^2 along the stabilising branch at (P, gamma) (riccati._branch_derivatives):
   J(P') = L'L and J(P'') = Ldot'L + L'Ldot - Jdot(P'), Ldot = M^-1(B1'P' + B2'P'A1 - (I - B2'P'B2) L), Jdot the
   closed-loop operator with drift B1 Ldot and diffusion B2 Ldot. */
static int branch_derivatives(const Inequality *h, const double *P, double gamma, OperatorWork *w, double *first,
                              double *second) {
    int m = h->m, nv = h->nv, i, j, status;
    Lyapunov op;
    memset(&op, 0, sizeof op);
    if ((status = closed_loop_at(h, P, gamma, w->M, w->L, w->Ac, w->A1c)) != LA_OK) return status;
    if ((status = lyapunov_factor(m, w->Ac, w->A1c, 1, &op)) != LA_OK) goto done;
    la_mul_tn(m, nv, m, w->L, w->L, w->R);
    for (i = 0; i < m * m; i++) w->R[i] = -w->R[i];
    if ((status = operator_solve(&op, w->R, first)) != LA_OK) goto done;
    la_mul_tn(nv, m, m, h->B1, first, w->L_phi); /* L_phi holds Ldot */
    la_mul_tn(nv, m, m, h->B2, first, w->B2_phi);
    la_mul(nv, m, m, w->B2_phi, h->A1, w->product);
    for (i = 0; i < nv * m; i++) w->L_phi[i] += w->product[i];
    la_mul(nv, m, nv, w->B2_phi, h->B2, w->wide); /* I - B2'P'B2 (nv x nv, in wide) */
    for (i = 0; i < nv * nv; i++) w->wide[i] = -w->wide[i];
    for (i = 0; i < nv; i++) AT(w->wide, nv, i, i) += 1.0;
    la_mul(nv, nv, m, w->wide, w->L, w->product);
    for (i = 0; i < nv * m; i++) w->L_phi[i] -= w->product[i];
    if ((status = la_solve(nv, w->M, w->L_phi, m)) != LA_OK) goto done;
    /* R = Jdot(P') - Ldot'L - L'Ldot: Jdot(P') = Adot'P' + P'Adot + A1dot'P'A1c + A1c'P'A1dot, each of rank nv */
    la_mul(m, m, nv, first, h->B1, w->tall);
    la_mul(m, nv, m, w->tall, w->L_phi, w->work);             /* P'Adot */
    la_mul(m, m, nv, first, h->B2, w->tall);
    la_mul_tn(nv, m, m, w->tall, w->A1c, w->wide);            /* B2'P'A1c */
    la_mul_tn(m, nv, m, w->L_phi, w->wide, w->R);             /* A1dot'P'A1c */
    la_mul_tn(m, nv, m, w->L_phi, w->L, w->scratch);          /* Ldot'L */
    for (i = 0; i < m; i++)
        for (j = 0; j <= i; j++) {
            double value = AT(w->work, m, i, j) + AT(w->work, m, j, i) + AT(w->R, m, i, j) + AT(w->R, m, j, i) -
                           AT(w->scratch, m, i, j) - AT(w->scratch, m, j, i);
            AT(w->R, m, i, j) = AT(w->R, m, j, i) = value;
        }
    status = operator_solve(&op, w->R, second);
done:
    free_lyapunov(&op);
    return status;
}

/* A point of the stabilising branch, its derivatives and the fold they predict (riccati._approach_fold). */
typedef struct {
    double *P, *first, *second, gamma, target;
    int current, solves; /* the derivatives are those at P; Riccati solves spent */
} Branch;

/* Moves the branch point down until the predicted fold is within rtol of it; RIC_FAILED when the budget runs out or a
   solve fails. The start for Newton's method is then (P, target, first). */
static int approach_round(const Inequality *h, double margin, OperatorWork *w, double rtol, Branch *b) {
    int m = h->m, i, found;
    RiccatiResult solution;
    for (;;) {
        if (!b->current) {
            double trace = 0.0, trace2 = 0.0, slope;
            if (branch_derivatives(h, b->P, b->gamma, w, b->first, b->second) != LA_OK) return RIC_FAILED;
            for (i = 0; i < m; i++) trace += AT(b->first, m, i, i), trace2 += AT(b->second, m, i, i);
            slope = trace2 / trace + 1.5 / b->gamma;
            b->target = fmax(slope < 0.0 ? b->gamma + 0.5 / slope : b->gamma / 2, b->gamma / 4);
            b->current = 1;
            if (!isfinite(b->target)) return RIC_FAILED;
        }
        if (b->gamma - b->target <= rtol * b->gamma) return RIC_OK;
        for (found = 0; !found;) {
            double step = b->target - b->gamma;
            if (b->solves >= FOLD_APPROACH_STEPS) return RIC_FAILED;
            b->solves++;
            for (i = 0; i < m * m; i++) w->X[i] = b->P[i] + step * b->first[i] + step * step / 2 * b->second[i];
            found = ric_solve(h, sqrt(b->target), w->X, margin, NEWTON_RTOL, BISECTION_STEPS, w->Y, &solution) ==
                    RIC_OK;
            if (!found) b->target = (b->target + b->gamma) / 2;
        }
        la_copy(m * m, w->Y, b->P);
        b->gamma = b->target;
        b->current = 0;
    }
}

typedef struct {
    const Lyapunov *op;
    double *unpacked, *solved, *image;
} Packed;

/* v -> v + Ns'L^-1(V)Ns on packed symmetric V: preconditioned from the right, so the residual is the equation's */
static void right_preconditioned(void *context, const double *v, double *out) {
    const Packed *c = (const Packed *)context;
    int m = c->op->m, p = m * (m + 1) / 2, i;
    unpack(m, v, c->unpacked);
    la_lyapunov_schur(m, c->op->T, c->unpacked, c->solved);
    diffusion(c->op, c->solved, c->image);
    pack(m, c->image, out);
    for (i = 0; i < p; i++) out[i] += v[i];
}

/* X with |A'X + XA + N'XN + Q| <= FOLD_TEST_RTOL |Q| (packed), or GMRES's last iterate when its budget runs out first
   (LyapunovOperator.approximate): near a singular operator the attainable accuracy is far above the rounding, and the
   caller checks the sign of what it gets. GMRES on symmetric matrices only (where the operator may also be nearly
   singular on an antisymmetric direction), on Y -> Y + Ns'L^-1(Y)Ns from Y = -Qs; X = L^-1(Y). */
static int approximate(const Lyapunov *op, const double *Q, double *X, double *scratch) {
    int m = op->m, p = m * (m + 1) / 2, i, status = LA_NO_MEMORY;
    size_t count = (size_t)m * m;
    double *b = matrix((size_t)p, 1), *y = matrix((size_t)p, 1), *solved = matrix(count, 1), *image = matrix(count, 1);
    Packed context;
    if (!b || !y || !solved || !image) goto done;
    change_basis(op, Q, scratch, 1);
    pack(m, scratch, b);
    for (i = 0; i < p; i++) y[i] = b[i] = -b[i];
    context.op = op, context.unpacked = scratch, context.solved = solved, context.image = image;
    gmres(p, right_preconditioned, &context, b, y, FOLD_TEST_RTOL, p < GMRES_RESTART ? p : GMRES_RESTART,
          FOLD_GMRES_CYCLES);
    unpack(m, y, scratch);
    la_lyapunov_schur(m, op->T, scratch, solved);
    change_basis(op, solved, X, 0);
    la_symmetrize(m, X);
    status = la_all_finite(m * m, X) ? LA_OK : LA_NOT_CONVERGED;
done:
    free(b), free(y), free(solved), free(image);
    return status;
}

/* The fold at (P, gamma) if it ends the stabilising branch (riccati._accept_fold_operator): M(P) > 0, and J - delta,
   the closed-loop operator of Ac - delta/2, is stable, which an X > 0 with (J - delta)(X) < 0 proves (J is
   resolvent-positive): X approximates the solution of (J - delta)(X) = -I, and both conditions are checked on what it
   gives. S (trace 1) by inverse iteration on the adjoint, whose inexact solves leave its direction accurate. */
static int accept_fold_operator(const Inequality *h, const double *P, double gamma, OperatorWork *w, double *S) {
    int m = h->m, nv = h->nv, i, j, sweep, accepted = 0;
    double shift, trace = 0.0;
    Lyapunov op;
    memset(&op, 0, sizeof op);
    if (!(isfinite(gamma) && gamma > 0.0) || !la_all_finite(m * m, P)) return 0;
    if (closed_loop_at(h, P, gamma, w->M, w->L, w->Ac, w->A1c) != LA_OK) return 0;
    la_copy(nv * nv, w->M, w->wide);
    if (la_cholesky(nv, w->wide) != LA_OK) return 0;
    shift = FOLD_SHIFT * (2 * la_norm_max(m * m, w->Ac) + pow(la_norm_max(m * m, w->A1c), 2));
    for (i = 0; i < m; i++) AT(w->Ac, m, i, i) -= shift / 2;
    la_identity(m, w->R);
    if (lyapunov_factor(m, w->Ac, w->A1c, 1, &op) != LA_OK || approximate(&op, w->R, w->X, w->scratch) != LA_OK)
        goto done;
    la_mul_tn(m, m, m, w->Ac, w->X, w->Y); /* (J - delta)(X) = (Ac - delta/2)'X + X(Ac - delta/2) + A1c'XA1c */
    la_congruence(m, m, w->A1c, w->X, w->work);
    for (i = 0; i < m; i++)
        for (j = 0; j <= i; j++) {
            double value = -(AT(w->Y, m, i, j) + AT(w->Y, m, j, i) + (AT(w->work, m, i, j) + AT(w->work, m, j, i)) / 2);
            AT(w->R, m, i, j) = AT(w->R, m, j, i) = value;
        }
    if (la_cholesky(m, w->X) != LA_OK || la_cholesky(m, w->R) != LA_OK) goto done;
    free_lyapunov(&op);
    la_transpose(m, m, w->Ac, w->X); /* the adjoint: (Ac - delta/2)' and A1c' */
    la_transpose(m, m, w->A1c, w->Y);
    if (lyapunov_factor(m, w->X, w->Y, 1, &op) != LA_OK) goto done;
    la_identity(m, S);
    for (sweep = 0; sweep < NULL_VECTOR_SWEEPS; sweep++) {
        double largest;
        for (i = 0; i < m * m; i++) w->R[i] = -S[i];
        if (approximate(&op, w->R, S, w->scratch) != LA_OK) goto done;
        largest = la_norm_max(m * m, S);
        if (!(largest > 0.0) || !isfinite(largest)) goto done;
        for (i = 0; i < m * m; i++) S[i] /= largest;
    }
    for (i = 0; i < m; i++) trace += AT(S, m, i, i);
    if (!(trace != 0.0) || !isfinite(trace)) goto done;
    for (i = 0; i < m * m; i++) S[i] /= trace;
    accepted = 1;
done:
    free_lyapunov(&op);
    return accepted;
}

/* K_s(X) = E'X + XE + G'XNs + Ns'XG in Schur coordinates, E = b1 l and G = b2 l of rank nv (l = L_phi U) */
static void phi_coupling(const OperatorWork *w, const double *X, double *K) {
    int m = w->m, nv = w->nv, i, j;
    const double *Ns = w->op->Ns;
    la_mul(m, m, nv, X, w->b1, w->tall);
    la_mul(m, nv, m, w->tall, w->l, w->work);          /* XE */
    la_mul_tn(nv, m, m, w->b1, X, w->wide);
    la_mul_tn(m, nv, m, w->l, w->wide, K);            /* E'X */
    for (i = 0; i < m * m; i++) K[i] += w->work[i];
    la_mul_tn(nv, m, m, w->b2, X, w->wide);
    la_mul(nv, m, m, w->wide, Ns, w->product);        /* b2'XNs */
    la_mul_tn(m, nv, m, w->l, w->product, w->work);   /* G'XNs */
    for (i = 0; i < m; i++)
        for (j = 0; j < m; j++) K[(size_t)i * m + j] += AT(w->work, m, i, j) + AT(w->work, m, j, i);
}

/* out = Ns'XNs + 2 sigma X: J less the Lyapunov operator of the preconditioning drift, in Schur coordinates */
static void rest(const OperatorWork *w, const double *X, double *out) {
    int i;
    diffusion(w->op, X, out);
    for (i = 0; i < w->m * w->m; i++) out[i] += 2 * w->sigma * X[i];
}

/* The extended system of a Newton step in Schur coordinates and packed coordinates (on all m x m matrices J would
   also be nearly singular on an antisymmetric direction, which no border removes), both block rows divided by
   L(X) = T'X + XT of the shifted drift, the border in unit scale:
   (X, Y, c) -> (X + L^-1(rest X) - c first, Y + L^-1(rest Y + K(X)) - c second, <row, Y>) */
static void extended(void *context, const double *v, double *out) {
    OperatorWork *w = (OperatorWork *)context;
    int m = w->m, p = m * (m + 1) / 2, i;
    double change = v[2 * p], dot = 0.0;
    unpack(m, v, w->in_x);
    unpack(m, v + p, w->in_y);
    rest(w, w->in_x, w->R);
    la_lyapunov_schur(m, w->op->T, w->R, w->image);
    for (i = 0; i < m * m; i++) w->image[i] += w->in_x[i] - change * w->first[i];
    pack(m, w->image, out);
    phi_coupling(w, w->in_x, w->R);
    rest(w, w->in_y, w->scratch);
    for (i = 0; i < m * m; i++) w->R[i] += w->scratch[i];
    la_lyapunov_schur(m, w->op->T, w->R, w->image);
    for (i = 0; i < m * m; i++) {
        w->image[i] += w->in_y[i] - change * w->second[i];
        dot += w->normal[i] * w->in_y[i];
    }
    pack(m, w->image, out + p);
    out[2 * p] = dot;
}

/* fold_newton without the Jacobian (riccati._fold_newton_operator): each step solves its extended system by GMRES,
   preconditioned by the drift part of J on one Schur form (shifted left when an iterate brings Ac within
   FOLD_PRECONDITIONER_GAP of instability, where its Lyapunov operator would be singular); the number of steps when it
   ends on the stabilising fold, else 0. L receives the worst-case gain there. */
static int fold_newton_operator(const Inequality *h, double epsilon, double *P, double *gamma, double *phi,
                                OperatorWork *w, double *S, double *L) {
    int m = h->m, nv = h->nv, step, i, result = 0, converged = 0, p = m * (m + 1) / 2, n = 2 * p + 1;
    size_t count = (size_t)m * m;
    double *normal = matrix(count, 1), *v = matrix((size_t)n, 1), *rhs = matrix((size_t)n, 1), norm2 = 0.0;
    Lyapunov op;
    memset(&op, 0, sizeof op);
    if (!normal || !v || !rhs) goto done;
    for (i = 0; i < m * m; i++) norm2 += phi[i] * phi[i];
    if (!(norm2 > 0.0)) goto done;
    for (i = 0; i < m * m; i++) normal[i] = phi[i] / norm2;
    w->op = &op;
    for (step = 1; step <= FOLD_STEPS && !converged; step++) {
        double change, largest_change = 0.0, largest_P = 1.0, dot = 0.0, scale, row, alpha = -INFINITY;
        if (closed_loop_at(h, P, *gamma, w->M, w->L, w->Ac, w->A1c) != LA_OK) goto done;
        fold_residual(h, P, epsilon, w->L, w->Sc, w->work, w->F);
        if (phi_gain(h, phi, w->M, w->A1c, w->B2_phi, w->product, w->L_phi) != LA_OK) goto done;
        free_lyapunov(&op);
        if (lyapunov_factor(m, w->Ac, w->A1c, 0, &op) != LA_OK) goto done;
        for (i = 0; i < m; i++) alpha = fmax(alpha, AT(op.T, m, i, i));
        w->sigma = fmax(0.0, alpha + FOLD_PRECONDITIONER_GAP * la_norm_max(m * m, w->Ac));
        for (i = 0; i < m; i++) AT(op.T, m, i, i) -= w->sigma; /* the Schur form of Ac - sigma I */
        la_mul_tn(m, m, nv, op.U, h->B1, w->b1);
        la_mul_tn(m, m, nv, op.U, h->B2, w->b2);
        la_mul(nv, m, m, w->L_phi, op.U, w->l);
        la_mul(nv, m, m, w->L, op.U, w->l0);
        la_mul_tn(m, nv, m, w->l0, w->l0, w->R); /* U'L'LU */
        la_lyapunov_schur(m, op.T, w->R, w->first);
        la_mul_tn(m, nv, m, w->l, w->l0, w->work); /* U'(Lphi'L + L'Lphi)U */
        for (i = 0; i < m; i++) {
            int j;
            for (j = 0; j < m; j++) AT(w->R, m, i, j) = AT(w->work, m, i, j) + AT(w->work, m, j, i);
        }
        la_lyapunov_schur(m, op.T, w->R, w->second);
        change_basis(&op, normal, w->normal, 1);
        /* the border in unit scale (GMRES drifts from the true residual when a column or row dwarfs the rest):
           the unknown c = dgamma / scale, the last row divided by |normal| */
        scale = 1.0 / fmax(la_norm_fro(m * m, w->first), DBL_MIN);
        row = la_norm_fro(m * m, w->normal);
        for (i = 0; i < m * m; i++) w->first[i] *= scale, w->second[i] *= scale;
        change_basis(&op, phi, w->X, 1);
        for (i = 0; i < m * m; i++) dot += w->normal[i] * w->X[i], w->normal[i] /= row;
        /* rhs: -L^-1(U'FU), -(phi_s + L^-1(rest phi_s)), (1 - <normal, phi_s>) / |normal| */
        change_basis(&op, w->F, w->R, 1);
        la_lyapunov_schur(m, op.T, w->R, w->image);
        pack(m, w->image, rhs);
        rest(w, w->X, w->R);
        la_lyapunov_schur(m, op.T, w->R, w->image);
        for (i = 0; i < m * m; i++) w->image[i] += w->X[i];
        pack(m, w->image, rhs + p);
        for (i = 0; i < 2 * p; i++) rhs[i] = -rhs[i];
        rhs[2 * p] = (1.0 - dot) / row;
        memset(v, 0, sizeof(double) * (size_t)n);
        if (gmres(n, extended, w, rhs, v, FOLD_GMRES_RTOL, n < GMRES_RESTART ? n : GMRES_RESTART, FOLD_GMRES_CYCLES) !=
                LA_OK ||
            !la_all_finite(n, v))
            goto done;
        unpack(m, v, w->R);
        change_basis(&op, w->R, w->X, 0);
        unpack(m, v + p, w->R);
        change_basis(&op, w->R, w->Y, 0);
        la_symmetrize(m, w->X);
        la_symmetrize(m, w->Y);
        change = scale * v[2 * p];
        for (i = 0; i < m * m; i++) {
            P[i] += w->X[i];
            phi[i] += w->Y[i];
            largest_change = fmax(largest_change, fabs(w->X[i]));
            largest_P = fmax(largest_P, fabs(P[i]));
        }
        *gamma += change;
        converged =
            fabs(change) <= FOLD_OPERATOR_RTOL * fabs(*gamma) && largest_change <= FOLD_OPERATOR_RTOL * largest_P;
    }
    if (converged && accept_fold_operator(h, P, *gamma, w, S)) {
        result = step - 1;
        la_copy(nv * m, w->L, L);
    }
done:
    w->op = NULL;
    free_lyapunov(&op);
    free(normal);
    free(v);
    free(rhs);
    return result;
}

/* Newton's method on the fold from (P, gamma, phi), dense up to FOLD_LIMIT and on the operator above; the steps when
   it ends on the stabilising fold (S, L filled), 0 otherwise. */
static int newton_on_fold(const Inequality *h, double epsilon, double *P, double *gamma, double *phi,
                          FoldWork *dense, OperatorWork *large, double *S, double *L) {
    int steps;
    if (!dense) return fold_newton_operator(h, epsilon, P, gamma, phi, large, S, L);
    steps = fold_newton(h, epsilon, P, gamma, phi, dense, S);
    if (steps > 0) la_copy(h->nv * h->m, dense->L, L);
    return steps;
}

int ric_find_fold(const Inequality *h, double rho_start, double margin, int warm, double *P, double *phi, double *S,
                  double *L, FoldResult *result) {
    int m = h->m, steps = 0, status = RIC_NO_MEMORY, dense = m <= FOLD_LIMIT;
    double epsilon = absolute_margin(h, margin), gamma, rho;
    double *P_start = matrix((size_t)m, (size_t)m), *phi_start = matrix((size_t)m, (size_t)m);
    RiccatiResult solution;
    FoldWork w;
    OperatorWork large;
    memset(&w, 0, sizeof w);
    memset(&large, 0, sizeof large);
    if (h->nu != 0) {
        status = RIC_FAILED; /* bounded-real inequalities only */
        goto done;
    }
    if (!P_start || !phi_start || !(dense ? fold_work(h, &w) : operator_work(h, &large))) goto done;
    if (warm && result->has_phi) {
        la_copy(m * m, P, P_start);
        la_copy(m * m, phi, phi_start);
        gamma = result->rho * result->rho;
        if ((steps = newton_on_fold(h, epsilon, P_start, &gamma, phi_start, dense ? &w : NULL, &large, S, L)) > 0)
            goto found;
        rho_start = result->rho * 1.01;
    }
    if (dense) {
        if (ric_min_rho(h, rho_start, FOLD_START_RTOL, margin, -1.0, &rho, P_start, &solution) != RIC_OK) {
            status = RIC_FAILED;
            goto done;
        }
        gamma = rho * rho;
        if (null_direction(h, P_start, gamma, &w, phi_start) == LA_OK &&
            (steps = newton_on_fold(h, epsilon, P_start, &gamma, phi_start, &w, &large, S, L)) > 0)
            goto found;
    } else { /* follow the branch to a start, then (each time Newton's method is refused) ten times closer */
        double rtol = FOLD_APPROACH_RTOL, high = rho_start;
        int round, feasible = 0, allocated;
        Branch b;
        memset(&b, 0, sizeof b);
        b.P = matrix((size_t)m, (size_t)m), b.first = matrix((size_t)m, (size_t)m);
        b.second = matrix((size_t)m, (size_t)m);
        allocated = b.P && b.first && b.second;
        feasible = allocated && first_feasible(h, margin, &high, b.P, &solution);
        b.gamma = high * high;
        for (round = 0; feasible && round < FOLD_APPROACH_ROUNDS && steps == 0; round++, rtol /= 10) {
            if (approach_round(h, margin, &large, rtol, &b) != RIC_OK) break;
            la_copy(m * m, b.P, P_start);
            la_copy(m * m, b.first, phi_start);
            gamma = b.target;
            steps = fold_newton_operator(h, epsilon, P_start, &gamma, phi_start, &large, S, L);
        }
        free(b.P), free(b.first), free(b.second);
        if (!feasible) {
            status = allocated ? RIC_FAILED : RIC_NO_MEMORY;
            goto done;
        }
        if (steps > 0) goto found;
    }
    if (ric_min_rho(h, rho_start, FOLD_BISECTION_RTOL, margin, -1.0, &rho, P, &solution) != RIC_OK ||
        ric_boundary_covariance(h, P, rho, S) != RIC_OK || ric_disturbance_gain(h, P, rho, L) != LA_OK) {
        status = RIC_FAILED;
        goto done;
    }
    result->rho = rho;
    result->newton_steps = 0;
    result->has_phi = 0;
    status = RIC_OK;
    goto done;
found:
    la_symmetrize(m, P_start);
    la_copy(m * m, P_start, P);
    la_copy(m * m, phi_start, phi);
    result->rho = sqrt(gamma);
    result->newton_steps = steps;
    result->has_phi = 1;
    status = RIC_OK;
done:
    free(P_start);
    free(phi_start);
    free_fold_work(&w);
    free_operator_work(&large);
    return status;
}
