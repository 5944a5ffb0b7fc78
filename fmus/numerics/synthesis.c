/* Theorems 1-3 for the native controller (see synthesis.h). */
#include "synthesis.h"

#include <float.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "linalg.h"
#include "messages.h" /* generated from fmu_hinf.core.messages: what the Python design says */
#include "riccati.h"
#include "settings.h" /* generated from fmu_hinf.core.settings */

#define AT(M, cols, i, j) ((M)[(size_t)(i) * (size_t)(cols) + (size_t)(j)])

static double *matrix(size_t rows, size_t cols) { return (double *)calloc((rows * cols) > 0 ? rows * cols : 1, sizeof(double)); }

static int fail(char *message, size_t size, const char *format, ...) {
    va_list args;
    va_start(args, format);
    vsnprintf(message, size, format, args);
    va_end(args);
    return DESIGN_FAILED;
}

/* -- the augmented system (SPEC section 3) ------------------------------------------------------ */

typedef struct {
    int n, nu, nv, m;
    double *A, *B, *A1, *B1, *B2, *Q, *C, *R; /* A~ (with Ar_hat and the discount), B~, A1~, B1~, B2~, Q~, C = [I, -I] */
} Augmented;

static void free_augmented(Augmented *s) {
    free(s->A);
    free(s->B);
    free(s->A1);
    free(s->B1);
    free(s->B2);
    free(s->Q);
    free(s->C);
}

static int augment(const DesignProblem *p, const double *Ar, Augmented *s) {
    int n = p->n, nu = p->nu, nv = p->nv1 + p->nv2 + p->nv3, m = 2 * n, i, j;
    s->n = n, s->nu = nu, s->nv = nv, s->m = m;
    s->A = matrix(m, m), s->B = matrix(m, nu), s->A1 = matrix(m, m), s->B1 = matrix(m, nv), s->B2 = matrix(m, nv);
    s->Q = matrix(m, m), s->C = matrix(n, m), s->R = (double *)p->R;
    if (!s->A || !s->B || !s->A1 || !s->B1 || !s->B2 || !s->Q || !s->C) return 0;
    for (i = 0; i < n; i++) {
        for (j = 0; j < n; j++) {
            AT(s->A, m, i, j) = AT(p->A, n, i, j);
            AT(s->A, m, n + i, n + j) = AT(Ar, n, i, j);
            AT(s->A1, m, i, j) = AT(p->A1, n, i, j);
            AT(s->Q, m, i, j) = AT(s->Q, m, n + i, n + j) = AT(p->Q, n, i, j);
            AT(s->Q, m, i, n + j) = AT(s->Q, m, n + i, j) = -AT(p->Q, n, i, j);
        }
        for (j = 0; j < nu; j++) AT(s->B, nu, i, j) = AT(p->B, nu, i, j);
        for (j = 0; j < p->nv1; j++) AT(s->B1, nv, i, j) = AT(p->B1, p->nv1, i, j);
        for (j = 0; j < p->nv2; j++) AT(s->B2, nv, i, p->nv1 + j) = AT(p->B2, p->nv2, i, j);
        for (j = 0; j < p->nv3; j++) AT(s->B1, nv, n + i, p->nv1 + p->nv2 + j) = AT(p->B3, p->nv3, i, j);
        AT(s->C, m, i, i) = 1.0;
        AT(s->C, m, i, n + i) = -1.0;
    }
    for (i = 0; i < m; i++) AT(s->A, m, i, i) -= p->discount / 2;
    return 1;
}

static Inequality theorem2(const Augmented *s) {
    Inequality h = {s->m, s->nu, s->nv, s->A, s->A1, s->B1, s->B2, s->Q, s->B, s->R};
    return h;
}

/* The Theorem 3 inequality for u = K3 e: A~ + B~ K3 C, no control player; with effort, C'K3'RK3C joins Q~. */
typedef struct {
    Inequality h;
    double *A, *Q;
} ErrorFeedback;

static int error_feedback(const Augmented *s, const double *K3, int effort, ErrorFeedback *e) {
    int m = s->m, n = s->n, nu = s->nu, i;
    double *KC = matrix(nu, m), *work = matrix(m, m);
    e->A = matrix(m, m), e->Q = matrix(m, m);
    if (!KC || !work || !e->A || !e->Q) {
        free(KC);
        free(work);
        return 0;
    }
    la_mul(nu, n, m, K3, s->C, KC);
    la_mul(m, nu, m, s->B, KC, e->A);
    for (i = 0; i < m * m; i++) e->A[i] += s->A[i];
    la_copy(m * m, s->Q, e->Q);
    if (effort) {
        la_congruence(nu, m, KC, s->R, work);
        for (i = 0; i < m * m; i++) e->Q[i] += work[i];
    }
    e->h.m = m, e->h.nu = 0, e->h.nv = s->nv, e->h.A = e->A, e->h.A1 = s->A1, e->h.B1 = s->B1, e->h.B2 = s->B2;
    e->h.Q = e->Q, e->h.B = NULL, e->h.R = NULL;
    free(KC);
    free(work);
    return 1;
}

static void free_error_feedback(ErrorFeedback *e) {
    free(e->A);
    free(e->Q);
}

/* -- certificates --------------------------------------------------------------------------------- */

typedef struct {
    double max_eig_H, min_eig_P, min_eig_M, scale;
    int passed;
    char failures[400];
} Certificate;

static double symmetric_extreme(int m, const double *A, int largest) {
    double *w = matrix(m, 1), value = NAN;
    if (w && la_sym_eig(m, A, w, NULL) == LA_OK) value = largest ? w[m - 1] : w[0];
    free(w);
    return value;
}

static double norm_2(int m, const double *A) {
    double low = symmetric_extreme(m, A, 0), high = symmetric_extreme(m, A, 1);
    return fmax(fabs(low), fabs(high));
}

static void certify(const Inequality *h, const double *P, double rho, const char *name, Certificate *c) {
    int m = h->m, nv = h->nv, t, i;
    size_t size = (size_t)m * m;
    double *M = matrix(nv, nv), *terms = matrix(5 * size, 1), *H = matrix(m, m);
    char *end = c->failures;
    c->failures[0] = '\0';
    c->passed = 0;
    if (!M || !terms || !H) goto done;
    c->min_eig_P = symmetric_extreme(m, P, 0);
    ric_M(h, P, rho, M);
    c->min_eig_M = symmetric_extreme(nv, M, 0);
    if (c->min_eig_P <= CERTIFICATE_RTOL * norm_2(m, P))
        end += snprintf(end, 120, "P is not positive definite (λmin = %.4g); ", c->min_eig_P);
    if (c->min_eig_M <= CERTIFICATE_RTOL * rho * rho)
        end += snprintf(end, 120, "M(P) = ρ²I − B̃2'PB̃2 is not positive definite (λmin = %.4g); ", c->min_eig_M);
    if (ric_terms(h, P, rho, terms) != LA_OK) {
        c->max_eig_H = INFINITY;
        snprintf(end, 60, "M(P) is singular; ");
        goto done;
    }
    c->scale = 0.0;
    for (i = 0; i < m * m; i++) H[i] = 0.0;
    for (t = 0; t < 5; t++) {
        c->scale = fmax(c->scale, norm_2(m, terms + t * size));
        for (i = 0; i < m * m; i++) H[i] += terms[t * size + i];
    }
    la_symmetrize(m, H);
    c->max_eig_H = symmetric_extreme(m, H, 1);
    if (!(c->max_eig_H <= CERTIFICATE_RTOL * c->scale))
        end += snprintf(end, 120, "%s(P) is not negative semidefinite (λmax = %.4g); ", name, c->max_eig_H);
    c->passed = end == c->failures;
done:
    free(M);
    free(terms);
    free(H);
}

/* -- Theorem 1 ------------------------------------------------------------------------------------ */

static int estimate(const DesignProblem *p, int samples, const double *times, const double *Xr, double *Ar,
                    int *rank_deficient, char *message, size_t size) {
    int n = p->n, N = samples - 1, k, i, j, rank = 0, status = DESIGN_FAILED;
    double *head = matrix(N, n), *targets = matrix(N, n), *X = matrix(n, n), *wr = matrix(n, 1), *wi = matrix(n, 1);
    if (!head || !targets || !X || !wr || !wi) {
        fail(message, size, "design: out of memory");
        goto done;
    }
    if (N < n) {
        fail(message, size, "observation.Xr: N = %d difference samples for n = %d states; Theorem 1 needs N ≥ n "
             "(at least %d observed states)", N, n, n + 1);
        goto done;
    }
    for (k = 0; k < N; k++) {
        double step = times[k + 1] - times[k];
        for (i = 0; i < n; i++) {
            AT(head, n, k, i) = AT(Xr, n, k, i);
            AT(targets, n, k, i) = p->estimator == ESTIMATOR_LOGM ? AT(Xr, n, k + 1, i)
                                                                  : (AT(Xr, n, k + 1, i) - AT(Xr, n, k, i)) / step;
        }
    }
    if (p->estimator == ESTIMATOR_LOGM) {
        double step = 0.0, low = INFINITY, high = -INFINITY;
        for (k = 0; k < N; k++) {
            step += times[k + 1] - times[k];
            low = fmin(low, times[k + 1] - times[k]);
            high = fmax(high, times[k + 1] - times[k]);
        }
        step /= N; /* the mean step */
        if (fmax(fabs(high - step), fabs(low - step)) > TIME_TOLERANCE * step) {
            fail(message, size, "observation.times: the logm estimator needs equally spaced samples (steps range "
                 "from %.6g to %.6g); use the difference estimator", low, high);
            goto done;
        }
        if (la_lstsq(N, n, n, head, targets, X, &rank) != LA_OK) goto numerical;
        if (rank < n) {
            fail(message, size, "observation.Xr: Xr Xr' has rank %d < n = %d; the logm estimator needs samples that "
                 "span R^n", rank, n);
            goto done;
        }
        for (i = 0; i < n; i++) /* the transition matrix is X' */
            for (j = 0; j < n; j++) AT(Ar, n, i, j) = AT(X, n, j, i);
        if (la_eigenvalues(n, Ar, wr, wi) != LA_OK) goto numerical;
        for (i = 0; i < n; i++)
            if (wr[i] <= 0.0 && fabs(wi[i]) <= NEGATIVE_AXIS_RTOL * fmax(1.0, la_hypot(wr[i], wi[i]))) {
                fail(message, size, "observation.Xr: the estimated transition matrix Φ̂ has eigenvalue(s) %.6g on "
                     "the closed negative real axis, so it has no real principal logarithm; use the difference "
                     "estimator or sample faster", wr[i]);
                goto done;
            }
        la_copy(n * n, Ar, X);
        if (la_logm(n, X, Ar) != LA_OK) goto numerical;
        for (i = 0; i < n * n; i++) Ar[i] /= step;
    } else {
        if (la_lstsq(N, n, n, head, targets, X, &rank) != LA_OK) goto numerical;
        for (i = 0; i < n; i++)
            for (j = 0; j < n; j++) AT(Ar, n, i, j) = AT(X, n, j, i);
    }
    *rank_deficient = rank < n;
    status = la_all_finite(n * n, Ar) ? DESIGN_OK : DESIGN_FAILED;
    if (status != DESIGN_OK) fail(message, size, "Ar_hat: the estimate is not finite");
    goto done;
numerical:
    fail(message, size, "Ar_hat: the least-squares or logarithm computation did not converge");
done:
    free(head);
    free(targets);
    free(X);
    free(wr);
    free(wi);
    return status;
}

static int check_reference_hurwitz(const DesignProblem *p, const double *Ar, char *message, size_t size) {
    int n = p->n, i;
    double *wr = matrix(n, 1), *wi = matrix(n, 1), abscissa = -INFINITY;
    if (!wr || !wi || la_eigenvalues(n, Ar, wr, wi) != LA_OK) {
        free(wr);
        free(wi);
        return fail(message, size, "Ar_hat: its eigenvalues could not be computed");
    }
    for (i = 0; i < n; i++) abscissa = fmax(abscissa, wr[i]);
    free(wr);
    free(wi);
    abscissa += 0.0;
    if (abscissa - p->discount / 2 >= 0)
        return fail(message, size, "Ar_hat: Âr is not Hurwitz (largest real part of an eigenvalue %.6g): the "
                    "reference block is uncontrollable, so no mean-square stabilising gain and no strict solution of "
                    "Theorems 2 and 3 exists; design for the discounted cost e^(−αt) with design.discount = α > %.6g",
                    abscissa, fmax(2 * abscissa, 0.0));
    return DESIGN_OK;
}

/* -- Theorem 2 ------------------------------------------------------------------------------------ */

/* smallest: where rho is infeasible, the smallest rho Theorem 2 meets (else it is left alone) */
static int design_theorem2(const DesignProblem *p, const Augmented *s, DesignResult *r, double *smallest,
                           char *message, size_t size) {
    Inequality h = theorem2(s);
    RiccatiResult solution;
    Certificate certificate;
    int m = s->m;
    if (ric_solve(&h, p->rho, NULL, p->margin, NEWTON_RTOL, NEWTON_STEPS, r->P2, &solution) != RIC_OK) {
        char reason[sizeof solution.reason];
        memcpy(reason, solution.reason, sizeof reason);
        double *P = matrix(m, m);
        if (!P) return fail(message, size, "design: out of memory");
        if (!mean_square_stable(m, h.A, h.A1) && ric_lq_start(&h, p->margin, P) != RIC_OK) {
            free(P);
            return fail(message, size, "plant: the plant is not mean-square stabilisable: the system is not "
                        "mean-square stabilisable by state feedback");
        }
        if (ric_min_rho(&h, fmax(p->rho, MIN_RHO_START), MIN_RHO_RTOL, p->margin, -1.0, smallest, P, &solution)
            != RIC_OK) {
            *smallest = NAN;
            free(P);
            return fail(message, size, "rho: ρ = %.6g is infeasible for Theorem 2 (%s), and no feasible ρ was found",
                        p->rho, reason);
        }
        free(P);
        return fail(message, size, "rho: " MESSAGE_INFEASIBLE_THEOREM2, p->rho, reason, *smallest);
    }
    certify(&h, r->P2, p->rho, "H1", &certificate);
    if (!certificate.passed)
        return fail(message, size, "P2: the returned solution failed its certificate: %s", certificate.failures);
    r->cert2_max_eig = certificate.max_eig_H;
    r->cert2_min_eig_M = certificate.min_eig_M;
    if (ric_control_gain(&h, r->P2, r->K2) != LA_OK) return fail(message, size, "weights.R: R is singular");
    return DESIGN_OK;
}

/* -- Theorem 3 ------------------------------------------------------------------------------------ */

typedef struct {
    const Augmented *s;
    int effort, calls, warm;
    double margin, rho_hint;
    double *P, *phi, *S, *L; /* the last fold: the next call's warm start */
    FoldResult fold;
    /* every gain asked about, with its rho* and gradient (rows of 1 + 2 nu n): a gain asked again gets the same
       answer, as error_feedback._FoldOracle's cache gives it, not one recomputed from another warm start */
    double *cache;
    int cached, capacity;
} Oracle;

static int oracle_init(Oracle *o, const Augmented *s, int effort, double margin, double rho_hint) {
    memset(o, 0, sizeof *o);
    o->s = s, o->effort = effort, o->margin = margin, o->rho_hint = rho_hint;
    o->P = matrix(s->m, s->m), o->phi = matrix(s->m, s->m), o->S = matrix(s->m, s->m), o->L = matrix(s->nv, s->m);
    return o->P && o->phi && o->S && o->L;
}

static void oracle_free(Oracle *o) {
    free(o->P), free(o->phi), free(o->S), free(o->L), free(o->cache);
}

/* the cached row of K3, or NULL */
static const double *cached(const Oracle *o, const double *K3) {
    size_t count = (size_t)o->s->nu * (size_t)o->s->n, row = 1 + 2 * count;
    int i;
    for (i = 0; i < o->cached; i++)
        if (memcmp(o->cache + i * row, K3, sizeof(double) * count) == 0) return o->cache + i * row;
    return NULL;
}

static void remember(Oracle *o, const double *K3, double rho, const double *gradient) {
    size_t count = (size_t)o->s->nu * (size_t)o->s->n, row = 1 + 2 * count;
    if (o->cached == o->capacity) {
        int capacity = o->capacity ? 2 * o->capacity : 64;
        double *grown = (double *)realloc(o->cache, sizeof(double) * row * (size_t)capacity);
        if (!grown) return; /* not remembered: asked again, it is recomputed */
        o->cache = grown, o->capacity = capacity;
    }
    la_copy((int)count, K3, o->cache + o->cached * row);
    o->cache[o->cached * row + count] = rho;
    la_copy((int)count, gradient, o->cache + o->cached * row + count + 1);
    o->cached++;
}

/* rho*(K3), the smallest rho the gain attains (INFINITY when it is not mean-square stabilising), and its exact
   gradient (nu x n) from the fold of the Riccati branch; each call starts from the previous fold. */
static double oracle(Oracle *o, const double *K3, double *gradient) {
    const Augmented *s = o->s;
    int m = s->m, n = s->n, nu = s->nu, nv = s->nv, i, j;
    ErrorFeedback e;
    double rho = INFINITY, trace = 0.0, *coupling, *work, *control, *LS, *w, *V;
    const double *known = cached(o, K3);
    if (known) {
        la_copy(nu * n, known + nu * n + 1, gradient);
        return known[nu * n];
    }
    coupling = matrix(nu, m), work = matrix(nu, m), control = matrix(nu, m), LS = matrix(nv, m);
    w = matrix(m, 1), V = matrix(m, m);
    o->calls++;
    for (i = 0; i < nu * n; i++) gradient[i] = 0.0;
    if (!coupling || !work || !control || !LS || !w || !V || !error_feedback(s, K3, o->effort, &e)) goto done;
    if (ric_find_fold(&e.h, o->rho_hint, o->margin, o->warm, o->P, o->phi, o->S, o->L, &o->fold) != RIC_OK) {
        free_error_feedback(&e);
        goto done; /* not mean-square stabilising: the previous fold stays the warm start */
    }
    o->warm = 1;
    rho = o->fold.rho;
    /* implicit-function theorem at the fold, gamma = rho^2:
       grad = [(B~'P + R K3 C) S C' + margin R K3 C v v'C'] / (rho tr(L S L')), the R terms with effort only */
    la_mul_tn(nu, m, m, s->B, o->P, coupling);
    if (o->effort) {
        la_mul(nu, n, m, K3, s->C, work);
        la_mul(nu, nu, m, s->R, work, control);
        for (i = 0; i < nu * m; i++) coupling[i] += control[i];
    }
    la_mul(nu, m, m, coupling, o->S, work);
    la_mul_nt(nu, m, n, work, s->C, gradient);
    if (o->effort && o->margin != 0.0 && la_sym_eig(m, e.Q, w, V) == LA_OK) {
        /* eps = margin |Q(K3)|_2 moves with K3: d eps = 2 margin v'C'K3'R dK3 C v, v the top eigenvector */
        for (i = 0; i < nu; i++) {
            double Rv = 0.0;
            for (j = 0; j < m; j++) Rv += AT(control, m, i, j) * AT(V, m, j, m - 1);
            for (j = 0; j < n; j++) { /* C v = v[0:n] - v[n:2n] */
                double Cv = AT(V, m, j, m - 1) - AT(V, m, n + j, m - 1);
                AT(gradient, n, i, j) += o->margin * Rv * Cv;
            }
        }
    }
    la_mul(nv, m, m, o->L, o->S, LS);
    for (i = 0; i < nv * m; i++) trace += LS[i] * o->L[i];
    for (i = 0; i < nu * n; i++) gradient[i] /= rho * trace;
    free_error_feedback(&e);
done:
    if (coupling && work && control && LS && w && V) remember(o, K3, rho, gradient);
    free(coupling);
    free(work);
    free(control);
    free(LS);
    free(w);
    free(V);
    return rho;
}

static double dot(int count, const double *a, const double *b) {
    double sum = 0.0;
    int i;
    for (i = 0; i < count; i++) sum += a[i] * b[i];
    return sum;
}

/* Minimise rho*(K) by L-BFGS with backtracking to Armijo's condition, from K (in place); stops when
   max |grad| <= GTOL, when a step lowers rho* by less than FTOL relative, or when no step lowers it enough. */
static void minimise_rho(Oracle *o, double *K) {
    int count = o->s->nu * o->s->n, iteration, i, j, stored = 0, oldest = 0;
    double *g = matrix(count, 1), *d = matrix(count, 1), *trial = matrix(count, 1), *trial_g = matrix(count, 1);
    double *step = matrix(count, 1), *change = matrix(count, 1);
    double *S = matrix(MEMORY, count), *Y = matrix(MEMORY, count), rhos[MEMORY], alphas[MEMORY], f;
    if (!g || !d || !trial || !trial_g || !step || !change || !S || !Y) goto done;
    f = oracle(o, K, g);
    for (iteration = 0; iteration < BUDGET && isfinite(f); iteration++) {
        double slope, length, f_trial = INFINITY, sy;
        int tries, accepted = 0;
        if (la_norm_max(count, g) <= GTOL) break;
        for (i = 0; i < count; i++) d[i] = -g[i]; /* two-loop recursion, newest pair first */
        for (j = stored - 1; j >= 0; j--) {
            int k = (oldest + j) % MEMORY;
            alphas[k] = rhos[k] * dot(count, S + k * count, d);
            for (i = 0; i < count; i++) d[i] -= alphas[k] * Y[k * count + i];
        }
        if (stored) {
            int k = (oldest + stored - 1) % MEMORY;
            double scale = dot(count, S + k * count, Y + k * count) / dot(count, Y + k * count, Y + k * count);
            for (i = 0; i < count; i++) d[i] *= scale;
        }
        for (j = 0; j < stored; j++) {
            int k = (oldest + j) % MEMORY;
            double beta = rhos[k] * dot(count, Y + k * count, d);
            for (i = 0; i < count; i++) d[i] += (alphas[k] - beta) * S[k * count + i];
        }
        slope = dot(count, g, d);
        if (!(slope < 0)) { /* not a descent direction: restart from the gradient */
            stored = 0;
            for (i = 0; i < count; i++) d[i] = -g[i];
            slope = dot(count, g, d);
        }
        length = stored ? 1.0 : fmin(1.0, 1.0 / fmax(la_norm_fro(count, g), DBL_MIN));
        for (tries = 0; tries < LINE_SEARCH_HALVINGS; tries++, length /= 2) {
            for (i = 0; i < count; i++) trial[i] = K[i] + length * d[i];
            f_trial = oracle(o, trial, trial_g);
            if (isfinite(f_trial) && f_trial <= f + ARMIJO * length * slope) {
                accepted = 1;
                break;
            }
        }
        if (!accepted) break;
        for (i = 0; i < count; i++) step[i] = trial[i] - K[i], change[i] = trial_g[i] - g[i];
        sy = dot(count, step, change);
        if (sy > CURVATURE_RTOL * la_norm_fro(count, step) * la_norm_fro(count, change)) { /* curvature information */
            int k = (oldest + stored) % MEMORY;
            if (stored == MEMORY) oldest = (oldest + 1) % MEMORY;
            else stored++;
            la_copy(count, step, S + k * count);
            la_copy(count, change, Y + k * count);
            rhos[k] = 1.0 / sy;
        }
        {
            double relative = (f - f_trial) / fmax(fmax(fabs(f), fabs(f_trial)), 1.0);
            la_copy(count, trial, K);
            la_copy(count, trial_g, g);
            f = f_trial;
            if (relative <= FTOL) break;
        }
    }
done:
    free(g);
    free(d);
    free(trial);
    free(trial_g);
    free(step);
    free(change);
    free(S);
    free(Y);
}

/* A multiple s direction (0 < s <= limit) where rho* meets the target from below, into K; 0 when s = limit misses.
   Newton's method on s -> rho*(s direction) - target with the exact slope, kept inside the bracket
   [infeasible, feasible] and bisecting when it would leave it; the end point always attains the target. */
static int ray_to_target(Oracle *o, const double *direction, double target, double limit, double *K) {
    int count = o->s->nu * o->s->n, i, step, found = 0;
    double low = 0.0, high = limit, scale = limit, *trial = matrix(count, 1), *g = matrix(count, 1);
    if (!trial || !g) goto done;
    for (step = 0; step < RAY_STEPS; step++) {
        double value, slope, newton;
        for (i = 0; i < count; i++) trial[i] = scale * direction[i];
        value = oracle(o, trial, g);
        if (value <= target) {
            high = scale;
            found = 1;
            if (target - value <= RAY_RTOL * target) break;
        } else if (scale == limit) {
            goto done;
        } else {
            low = scale;
        }
        if (high - low <= RAY_RTOL * high) break;
        slope = dot(count, g, direction);
        newton = isfinite(value) && slope != 0.0 ? scale - (value - target) / slope : NAN;
        scale = low < newton && newton < high ? newton : (low + high) / 2;
    }
    for (i = 0; i < count; i++) K[i] = high * direction[i];
done:
    free(trial);
    free(g);
    return found;
}

/* The smallest-norm K3 with rho*(K3) <= target, walking along rays. At the optimum K3 points against grad rho*
   (the first-order condition); from a feasible gain read off K2, each step turns the ray towards -grad rho* and finds
   where rho* meets the target on it; the turn is halved until the norm falls, and the walk ends when no turn does. */
static int minimise_norm(Oracle *o, const double *K2, double target, double *K3, char *message, size_t size) {
    const Augmented *s = o->s;
    int n = s->n, nu = s->nu, count = nu * n, candidate, i, j, scale, found = 0, iteration;
    double *start = matrix(count, 1), *g = matrix(count, 1), *ray = matrix(count, 1), *reached = matrix(count, 1);
    if (!start || !g || !ray || !reached) {
        fail(message, size, "design: out of memory");
        goto done;
    }
    for (candidate = 0; candidate < 3 && !found; candidate++) { /* Kx, -Kr, (Kx - Kr)/2 from K2 = [Kx, Kr] */
        for (i = 0; i < nu; i++)
            for (j = 0; j < n; j++) {
                double kx = AT(K2, 2 * n, i, j), kr = AT(K2, 2 * n, i, n + j);
                AT(start, n, i, j) = candidate == 0 ? kx : candidate == 1 ? -kr : (kx - kr) / 2;
            }
        for (scale = 0; scale < RAY_START_SCALES && !found; scale++)
            if (ray_to_target(o, start, target, ldexp(1.0, scale), K3)) found = 1;
    }
    if (!found) {
        fail(message, size, "rho: no error-feedback gain found that attains ρ = %.6g", target);
        goto done;
    }
    for (iteration = 0; iteration < BUDGET; iteration++) {
        double norm = la_norm_fro(count, K3), turn = 1.0, length;
        oracle(o, K3, g);
        length = la_norm_fro(count, g);
        if (!(length > 0)) break;
        for (;;) { /* the ray turned towards -grad, halved back towards the current one until the norm falls */
            double ray_length;
            for (i = 0; i < count; i++) ray[i] = K3[i] / norm + turn * (-g[i] / length - K3[i] / norm);
            ray_length = la_norm_fro(count, ray);
            for (i = 0; i < count; i++) ray[i] /= ray_length;
            if (ray_to_target(o, ray, target, 2 * norm, reached)
                && la_norm_fro(count, reached) < norm * (1 - NORM_DECREASE_RTOL)) {
                la_copy(count, reached, K3);
                break;
            }
            turn /= 2;
            if (turn < MIN_TURN) goto done; /* no ray lowers the norm: the first-order condition holds */
        }
        if (fabs(norm - la_norm_fro(count, K3)) <= RAY_RTOL * norm) break;
    }
done:
    free(start);
    free(g);
    free(ray);
    free(reached);
    return found ? DESIGN_OK : DESIGN_FAILED;
}

/* smallest: where rho is infeasible, what the best gain found attains (else it is left alone) */
static int design_theorem3(const DesignProblem *p, const Augmented *s, DesignResult *r, double *smallest,
                           char *message, size_t size) {
    int n = s->n, nu = s->nu, count = nu * n, effort = p->theorem3 == THEOREM3_EFFORT, i, j, candidate;
    Oracle o;
    double *zero = matrix(count, 1), *start = matrix(count, 1), *g = matrix(count, 1), rho_open_loop, best_value;
    ErrorFeedback e;
    RiccatiResult solution;
    Certificate certificate;
    int status = DESIGN_FAILED;
    if (!oracle_init(&o, s, effort, p->margin, p->rho) || !zero || !start || !g) {
        fail(message, size, "design: out of memory");
        goto done;
    }
    rho_open_loop = oracle(&o, zero, g);
    if (!effort) {
        double target = p->rho / (1 + SLACK);
        if (rho_open_loop <= target) {
            la_copy(count, zero, r->K3);
        } else if (minimise_norm(&o, r->K2, target, r->K3, message, size) != DESIGN_OK) {
            goto done;
        }
    } else { /* the best of 0, Kx, -Kr, (Kx - Kr)/2, then L-BFGS */
        la_copy(count, zero, r->K3);
        best_value = rho_open_loop;
        for (candidate = 0; candidate < 3; candidate++) {
            double value;
            for (i = 0; i < nu; i++)
                for (j = 0; j < n; j++) {
                    double kx = AT(r->K2, 2 * n, i, j), kr = AT(r->K2, 2 * n, i, n + j);
                    AT(start, n, i, j) = candidate == 0 ? kx : candidate == 1 ? -kr : (kx - kr) / 2;
                }
            value = oracle(&o, start, g);
            if (value < best_value) best_value = value, la_copy(count, start, r->K3);
        }
        la_copy(count, r->K3, start);
        minimise_rho(&o, r->K3);
        if (!(oracle(&o, r->K3, g) <= best_value)) la_copy(count, start, r->K3);
    }
    r->rho_K3 = oracle(&o, r->K3, g);
    if (r->rho_K3 > p->rho) {
        *smallest = r->rho_K3;
        fail(message, size, "rho: " MESSAGE_INFEASIBLE_THEOREM3, p->rho, effort ? "effort" : "min-norm", r->rho_K3);
        goto done;
    }
    if (!error_feedback(s, r->K3, effort, &e)) goto done;
    if (ric_solve(&e.h, p->rho, NULL, p->margin, NEWTON_RTOL, NEWTON_STEPS, r->P3, &solution) != RIC_OK) {
        free_error_feedback(&e);
        fail(message, size, "rho: K3 does not attain ρ = %.6g (%s)", p->rho, solution.reason);
        goto done;
    }
    free_error_feedback(&e);
    if (!error_feedback(s, r->K3, 0, &e)) goto done; /* the certificate of Theorem 3 itself (no effort term) */
    certify(&e.h, r->P3, p->rho, "H2", &certificate);
    free_error_feedback(&e);
    r->cert3_max_eig = certificate.max_eig_H;
    r->cert3_min_eig_M = certificate.min_eig_M;
    r->cert3_passed = certificate.passed;
    status = DESIGN_OK;
done:
    oracle_free(&o);
    free(zero);
    free(start);
    free(g);
    return status;
}

int worst_case_gain(const DesignProblem *p, const double *P, double *L) {
    double *zero = matrix(p->n, p->n);
    Augmented s;
    int status = LA_NO_MEMORY;
    if (zero && augment(p, zero, &s)) {
        Inequality h = theorem2(&s);
        status = ric_disturbance_gain(&h, P, p->rho, L);
    }
    free_augmented(&s);
    free(zero);
    return status;
}

/* Theorem 2, then Theorem 3 from its K2, at the problem's rho */
static int design_stages(const DesignProblem *p, const Augmented *s, DesignResult *r, double *smallest, char *message,
                         size_t size) {
    int status = design_theorem2(p, s, r, smallest, message, size);
    return status == DESIGN_OK ? design_theorem3(p, s, r, smallest, message, size) : status;
}

/* value rounded up to six significant digits: the level a message gives works as typed */
static double rounded_up(double value) {
    double scale = pow(10.0, 5.0 - floor(log10(value)));
    return ceil(value * scale) / scale;
}

/* The infeasibility in message, restated with the smallest rho (to six digits) that both stages meet: from the level
   the failing stage was found to meet, each round designs both stages (into r, whose design failed anyway); a stage
   that fails says what it meets, the next level. fmu_hinf.synthesis.pipeline._smallest_for_both, in C. */
static void smallest_for_both(const DesignProblem *p, const Augmented *s, DesignResult *r, double level, char *message,
                              size_t size) {
    DesignProblem at = *p;
    char scratch[1024];
    size_t used = strlen(message);
    int round;
    for (round = 0; round < SETTLE_ROUNDS; round++) {
        double again = NAN;
        at.rho = level = rounded_up(level);
        if (design_stages(&at, s, r, &again, scratch, sizeof scratch) == DESIGN_OK) {
            snprintf(message + used, size - used, MESSAGE_BOTH_STAGES, level);
            return;
        }
        if (!isfinite(again)) break; /* failed for another reason: no level to give */
        level = fmax(again, level * (1 + SETTLE_STEP));
    }
    snprintf(message + used, size - used, MESSAGE_NO_LEVEL, level);
}

int design_from_samples(const DesignProblem *p, int samples, const double *times, const double *Xr,
                        DesignResult *r, char *message, size_t size) {
    Augmented s;
    int status;
    memset(&s, 0, sizeof s);
    message[0] = '\0';
    if ((status = estimate(p, samples, times, Xr, r->Ar_hat, &r->rank_deficient, message, size)) != DESIGN_OK)
        return status;
    if (!augment(p, r->Ar_hat, &s)) {
        free_augmented(&s);
        return fail(message, size, "design: out of memory");
    }
    if ((status = check_reference_hurwitz(p, r->Ar_hat, message, size)) == DESIGN_OK) {
        double smallest = NAN;
        status = design_stages(p, &s, r, &smallest, message, size);
        if (status != DESIGN_OK && isfinite(smallest)) smallest_for_both(p, &s, r, smallest, message, size);
    }
    if (status == DESIGN_OK) {
        Inequality h = theorem2(&s);
        if (ric_disturbance_gain(&h, r->P2, p->rho, r->L2) != LA_OK || ric_disturbance_gain(&h, r->P3, p->rho, r->L3))
            status = fail(message, size, "design: the worst-case disturbance gain is singular");
    }
    free_augmented(&s);
    return status;
}
