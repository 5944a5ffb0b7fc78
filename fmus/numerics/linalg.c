/* Small dense linear algebra for the native FMUs (see linalg.h). Plain C99 and libm. */
#include "linalg.h"
#include "settings.h"

#include <float.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#define AT(M, cols, i, j) ((M)[(size_t)(i) * (size_t)(cols) + (size_t)(j)])

static void *workspace(size_t count) { return calloc(count ? count : 1, sizeof(double)); }

/* C (m x n) = op(A) op(B), op(A)(i, l) = A[i ar + l ac], op(B)(l, j) = B[l br + j bc]: a 4 x 4 block of C stays
   in registers through the whole sum, so each loaded entry of A or B serves four products (at these sizes the
   loads, not the arithmetic, bound a product; 2.5 times the speed of a row-by-row update). Every entry is still
   the sum over l in order, as the plain triple loop computes it. */
static void product(int m, int k, int n, const double *A, size_t ar, size_t ac, const double *B, size_t br,
                    size_t bc, double *C, int symmetric) {
    int i, j, l, r, c;
    for (i = 0; i < m; i += 4)
        for (j = symmetric ? i : 0; j < n; j += 4) { /* a symmetric C: the blocks on and above the diagonal */
            int rows = m - i < 4 ? m - i : 4, cols = n - j < 4 ? n - j : 4;
            const double *a = A + (size_t)i * ar, *b = B + (size_t)j * bc;
            if (rows == 4 && cols == 4) {
                double c00 = 0, c01 = 0, c02 = 0, c03 = 0, c10 = 0, c11 = 0, c12 = 0, c13 = 0;
                double c20 = 0, c21 = 0, c22 = 0, c23 = 0, c30 = 0, c31 = 0, c32 = 0, c33 = 0, *out;
                for (l = 0; l < k; l++) {
                    const double *al = a + (size_t)l * ac, *bl = b + (size_t)l * br;
                    double b0 = bl[0], b1 = bl[bc], b2 = bl[2 * bc], b3 = bl[3 * bc], x;
                    x = al[0], c00 += x * b0, c01 += x * b1, c02 += x * b2, c03 += x * b3;
                    x = al[ar], c10 += x * b0, c11 += x * b1, c12 += x * b2, c13 += x * b3;
                    x = al[2 * ar], c20 += x * b0, c21 += x * b1, c22 += x * b2, c23 += x * b3;
                    x = al[3 * ar], c30 += x * b0, c31 += x * b1, c32 += x * b2, c33 += x * b3;
                }
                out = C + (size_t)i * n + j;
                out[0] = c00, out[1] = c01, out[2] = c02, out[3] = c03, out += n;
                out[0] = c10, out[1] = c11, out[2] = c12, out[3] = c13, out += n;
                out[0] = c20, out[1] = c21, out[2] = c22, out[3] = c23, out += n;
                out[0] = c30, out[1] = c31, out[2] = c32, out[3] = c33;
            } else { /* the edges */
                for (r = 0; r < rows; r++)
                    for (c = 0; c < cols; c++) {
                        double sum = 0.0;
                        for (l = 0; l < k; l++)
                            sum += a[(size_t)r * ar + (size_t)l * ac] * b[(size_t)l * br + (size_t)c * bc];
                        C[(size_t)(i + r) * n + j + c] = sum;
                    }
            }
        }
    if (symmetric)
        for (i = 0; i < m; i++)
            for (j = 0; j < i; j++) C[(size_t)i * n + j] = C[(size_t)j * n + i];
}

void la_mul(int m, int k, int n, const double *A, const double *B, double *C) {
    product(m, k, n, A, (size_t)k, 1, B, (size_t)n, 1, C, 0);
}

void la_mul_tn(int m, int k, int n, const double *A, const double *B, double *C) {
    product(m, k, n, A, 1, (size_t)m, B, (size_t)n, 1, C, 0);
}

void la_mul_nt(int m, int k, int n, const double *A, const double *B, double *C) {
    product(m, k, n, A, (size_t)k, 1, B, 1, (size_t)k, C, 0);
}

void la_mul_symmetric(int m, int k, const double *A, const double *B, double *C) {
    product(m, k, m, A, (size_t)k, 1, B, (size_t)m, 1, C, 1);
}

void la_mul_tn_symmetric(int m, int k, const double *A, const double *B, double *C) {
    product(m, k, m, A, 1, (size_t)m, B, (size_t)m, 1, C, 1);
}

void la_congruence(int n, int m, const double *A, const double *X, double *C) {
    double *XA = workspace((size_t)n * m);
    if (!XA) return;
    la_mul(n, n, m, X, A, XA);
    la_mul_tn(m, n, m, A, XA, C);
    free(XA);
}

void la_transpose(int m, int n, const double *A, double *At) {
    int i, j;
    for (i = 0; i < m; i++)
        for (j = 0; j < n; j++) AT(At, m, j, i) = AT(A, n, i, j);
}

void la_copy(int count, const double *source, double *target) { memmove(target, source, sizeof(double) * count); }

void la_identity(int n, double *I) {
    int i;
    memset(I, 0, sizeof(double) * (size_t)n * n);
    for (i = 0; i < n; i++) AT(I, n, i, i) = 1.0;
}

void la_symmetrize(int n, double *A) {
    int i, j;
    for (i = 0; i < n; i++)
        for (j = i + 1; j < n; j++) {
            double mean = (AT(A, n, i, j) + AT(A, n, j, i)) / 2;
            AT(A, n, i, j) = AT(A, n, j, i) = mean;
        }
}

double la_hypot(double a, double b) {
    double large = fabs(a), small = fabs(b), ratio;
    if (isinf(large) || isinf(small)) return INFINITY; /* even beside a NaN, as C99's hypot */
    if (isnan(large) || isnan(small)) return large + small;
    if (large < small) ratio = large, large = small, small = ratio;
    if (large == 0.0) return 0.0;
    ratio = small / large;
    return large * sqrt(1.0 + ratio * ratio);
}

double la_norm_max(int count, const double *A) {
    double value = 0.0;
    int i;
    for (i = 0; i < count; i++)
        if (fabs(A[i]) > value) value = fabs(A[i]);
    return value;
}

double la_norm_1(int m, int n, const double *A) {
    double value = 0.0;
    int i, j;
    for (j = 0; j < n; j++) {
        double column = 0.0;
        for (i = 0; i < m; i++) column += fabs(AT(A, n, i, j));
        if (column > value) value = column;
    }
    return value;
}

double la_norm_fro(int count, const double *A) {
    double sum = 0.0;
    int i;
    for (i = 0; i < count; i++) sum += A[i] * A[i];
    return sqrt(sum);
}

int la_all_finite(int count, const double *A) {
    int i;
    for (i = 0; i < count; i++)
        if (!isfinite(A[i])) return 0;
    return 1;
}

/* -- LU and Cholesky --------------------------------------------------------------------------- */

int la_lu_factor(int n, double *A, int *piv) {
    int i, j, k;
    for (k = 0; k < n; k++) {
        int p = k;
        double best = fabs(AT(A, n, k, k));
        for (i = k + 1; i < n; i++)
            if (fabs(AT(A, n, i, k)) > best) best = fabs(AT(A, n, i, k)), p = i;
        piv[k] = p;
        if (best == 0.0 || !isfinite(best)) return LA_SINGULAR;
        if (p != k)
            for (j = 0; j < n; j++) {
                double swap = AT(A, n, k, j);
                AT(A, n, k, j) = AT(A, n, p, j);
                AT(A, n, p, j) = swap;
            }
        for (i = k + 1; i < n; i++) {
            double factor = AT(A, n, i, k) /= AT(A, n, k, k);
            for (j = k + 1; j < n; j++) AT(A, n, i, j) -= factor * AT(A, n, k, j);
        }
    }
    return LA_OK;
}

void la_lu_solve(int n, const double *LU, const int *piv, double *B, int nrhs) {
    int i, j, k;
    for (k = 0; k < n; k++)
        if (piv[k] != k)
            for (j = 0; j < nrhs; j++) {
                double swap = AT(B, nrhs, k, j);
                AT(B, nrhs, k, j) = AT(B, nrhs, piv[k], j);
                AT(B, nrhs, piv[k], j) = swap;
            }
    for (k = 0; k < n; k++)
        for (i = k + 1; i < n; i++)
            for (j = 0; j < nrhs; j++) AT(B, nrhs, i, j) -= AT(LU, n, i, k) * AT(B, nrhs, k, j);
    for (k = n - 1; k >= 0; k--) {
        for (j = 0; j < nrhs; j++) AT(B, nrhs, k, j) /= AT(LU, n, k, k);
        for (i = 0; i < k; i++)
            for (j = 0; j < nrhs; j++) AT(B, nrhs, i, j) -= AT(LU, n, i, k) * AT(B, nrhs, k, j);
    }
}

void la_lu_solve_transposed(int n, const double *LU, const int *piv, double *b) {
    int i, k;
    /* A = P'LU, so A' = U'L'P: forward with U', back with L' (unit diagonal), then the swaps in reverse */
    for (k = 0; k < n; k++) {
        for (i = 0; i < k; i++) b[k] -= AT(LU, n, i, k) * b[i];
        b[k] /= AT(LU, n, k, k);
    }
    for (k = n - 1; k >= 0; k--)
        for (i = k + 1; i < n; i++) b[k] -= AT(LU, n, i, k) * b[i];
    for (k = n - 1; k >= 0; k--)
        if (piv[k] != k) {
            double swap = b[k];
            b[k] = b[piv[k]];
            b[piv[k]] = swap;
        }
}

int la_solve(int n, const double *A, double *B, int nrhs) {
    double *LU = workspace((size_t)n * n);
    int *piv = (int *)calloc((size_t)n + 1, sizeof(int));
    int status = LA_NO_MEMORY;
    if (LU && piv) {
        la_copy(n * n, A, LU);
        status = la_lu_factor(n, LU, piv);
        if (status == LA_OK) la_lu_solve(n, LU, piv, B, nrhs);
    }
    free(LU);
    free(piv);
    return status;
}

int la_inverse(int n, const double *A, double *inverse) {
    la_identity(n, inverse);
    return la_solve(n, A, inverse, n);
}

int la_cholesky(int n, double *A) {
    int i, j, k;
    for (j = 0; j < n; j++) {
        double diagonal = AT(A, n, j, j);
        for (k = 0; k < j; k++) diagonal -= AT(A, n, j, k) * AT(A, n, j, k);
        if (!(diagonal > 0.0)) return LA_DOMAIN;
        AT(A, n, j, j) = sqrt(diagonal);
        for (i = j + 1; i < n; i++) {
            double sum = AT(A, n, i, j);
            for (k = 0; k < j; k++) sum -= AT(A, n, i, k) * AT(A, n, j, k);
            AT(A, n, i, j) = sum / AT(A, n, j, j);
        }
        for (i = 0; i < j; i++) AT(A, n, i, j) = 0.0;
    }
    return LA_OK;
}

/* x <- c x + s y, y <- c y - s x over count entries spaced by stride */
static void rotate(int count, double *x, double *y, size_t stride, double c, double s) {
    int i;
    for (i = 0; i < count; i++) {
        double a = x[(size_t)i * stride], b = y[(size_t)i * stride];
        x[(size_t)i * stride] = c * a + s * b;
        y[(size_t)i * stride] = c * b - s * a;
    }
}

/* -- symmetric eigenvalues: Householder to tridiagonal form, then implicit QL (EISPACK's tred2 and tql2) ---- */

/* W holds the transpose of the matrix EISPACK works on (the same for a symmetric A), so every inner loop runs
   along a row of W; on return its rows are the eigenvectors (with vectors), d the eigenvalues, e is scratch. */
static int tridiagonal_ql(int n, double *W, double *d, double *e, int vectors) {
    int i, j, k, l, m, iterations;
    double f, g, h, hh, scale, tst1;
    for (j = 0; j < n; j++) d[j] = AT(W, n, j, n - 1);
    for (i = n - 1; i > 0; i--) { /* Householder reduction to tridiagonal form */
        scale = 0.0, h = 0.0;
        for (k = 0; k < i; k++) scale += fabs(d[k]);
        if (scale == 0.0) {
            e[i] = d[i - 1];
            for (j = 0; j < i; j++) {
                d[j] = AT(W, n, j, i - 1);
                AT(W, n, j, i) = 0.0;
                AT(W, n, i, j) = 0.0;
            }
        } else {
            for (k = 0; k < i; k++) {
                d[k] /= scale;
                h += d[k] * d[k];
            }
            f = d[i - 1];
            g = sqrt(h);
            if (f > 0) g = -g;
            e[i] = scale * g;
            h -= f * g;
            d[i - 1] = f - g;
            for (j = 0; j < i; j++) e[j] = 0.0;
            for (j = 0; j < i; j++) {
                double *row = W + (size_t)j * n;
                f = d[j];
                AT(W, n, i, j) = f;
                g = e[j] + row[j] * f;
                for (k = j + 1; k <= i - 1; k++) {
                    g += row[k] * d[k];
                    e[k] += row[k] * f;
                }
                e[j] = g;
            }
            f = 0.0;
            for (j = 0; j < i; j++) {
                e[j] /= h;
                f += e[j] * d[j];
            }
            hh = f / (h + h);
            for (j = 0; j < i; j++) e[j] -= hh * d[j];
            for (j = 0; j < i; j++) {
                double *row = W + (size_t)j * n;
                f = d[j], g = e[j];
                for (k = j; k <= i - 1; k++) row[k] -= f * e[k] + g * d[k];
                d[j] = AT(W, n, j, i - 1);
                AT(W, n, j, i) = 0.0;
            }
        }
        d[i] = h;
    }
    if (vectors) { /* accumulate the transformations */
        for (i = 0; i < n - 1; i++) {
            double *row_i = W + (size_t)i * n, *next = W + (size_t)(i + 1) * n;
            AT(W, n, i, n - 1) = row_i[i];
            row_i[i] = 1.0;
            h = d[i + 1];
            if (h != 0.0) {
                for (k = 0; k <= i; k++) d[k] = next[k] / h;
                for (j = 0; j <= i; j++) {
                    double *row = W + (size_t)j * n;
                    g = 0.0;
                    for (k = 0; k <= i; k++) g += next[k] * row[k];
                    for (k = 0; k <= i; k++) row[k] -= g * d[k];
                }
            }
            for (k = 0; k <= i; k++) next[k] = 0.0;
        }
        for (j = 0; j < n; j++) {
            d[j] = AT(W, n, j, n - 1);
            AT(W, n, j, n - 1) = 0.0;
        }
        AT(W, n, n - 1, n - 1) = 1.0;
    } else {
        for (j = 0; j < n; j++) d[j] = AT(W, n, j, j);
    }
    e[0] = 0.0;
    for (i = 1; i < n; i++) e[i - 1] = e[i]; /* implicit QL on the tridiagonal (d, e) */
    e[n - 1] = 0.0;
    f = 0.0, tst1 = 0.0;
    for (l = 0; l < n; l++) {
        tst1 = fmax(tst1, fabs(d[l]) + fabs(e[l]));
        for (m = l; m < n - 1; m++)
            if (fabs(e[m]) <= DBL_EPSILON * tst1) break;
        iterations = 0;
        if (m > l) {
            do {
                double p, r, c = 1.0, c2 = 1.0, c3 = 1.0, s = 0.0, s2 = 0.0, el1, dl1;
                if (++iterations > 30) return LA_NOT_CONVERGED;
                g = d[l];
                p = (d[l + 1] - g) / (2.0 * e[l]);
                r = la_hypot(p, 1.0);
                if (p < 0) r = -r;
                d[l] = e[l] / (p + r);
                d[l + 1] = e[l] * (p + r);
                dl1 = d[l + 1];
                h = g - d[l];
                for (i = l + 2; i < n; i++) d[i] -= h;
                f += h;
                p = d[m];
                el1 = e[l + 1];
                for (i = m - 1; i >= l; i--) {
                    c3 = c2, c2 = c, s2 = s;
                    g = c * e[i];
                    h = c * p;
                    r = la_hypot(p, e[i]);
                    e[i + 1] = s * r;
                    s = e[i] / r;
                    c = p / r;
                    p = c * d[i] - s * g;
                    d[i + 1] = h + s * (c * g + s * d[i]);
                    if (vectors) rotate(n, W + (size_t)(i + 1) * n, W + (size_t)i * n, 1, c, s);
                }
                p = -s * s2 * c3 * el1 * e[l] / dl1;
                e[l] = s * p;
                d[l] = c * p;
            } while (fabs(e[l]) > DBL_EPSILON * tst1);
        }
        d[l] += f;
        e[l] = 0.0;
    }
    return LA_OK;
}

int la_sym_eig(int n, const double *A, double *w, double *V) {
    double *W = workspace((size_t)n * n), *e = workspace((size_t)n);
    int status = LA_NO_MEMORY, i, j, k;
    if (W && e) {
        for (i = 0; i < n; i++) /* the mean of A and A': exactly symmetric */
            for (j = 0; j < n; j++) AT(W, n, i, j) = (AT(A, n, i, j) + AT(A, n, j, i)) / 2;
        status = n ? tridiagonal_ql(n, W, w, e, V != NULL) : LA_OK;
        for (i = 0; i + 1 < n; i++) { /* ascending, eigenvectors along */
            int best = i;
            for (j = i + 1; j < n; j++)
                if (w[j] < w[best]) best = j;
            if (best != i) {
                double swap = w[i];
                w[i] = w[best], w[best] = swap;
                if (V)
                    for (k = 0; k < n; k++) {
                        swap = AT(W, n, i, k);
                        AT(W, n, i, k) = AT(W, n, best, k);
                        AT(W, n, best, k) = swap;
                    }
            }
        }
        if (V) la_transpose(n, n, W, V);
    }
    free(W);
    free(e);
    return status;
}

/* -- real Schur form: Householder to Hessenberg form, then Francis double-shift QR (LAPACK's dlahqr) -------- */

/* The Householder reflector I - tau [1; x][1; x]' that maps [alpha; x] (x has count - 1 entries) to [beta; 0]:
   alpha receives beta, x the reflector's tail (LAPACK's dlarfg). */
static void reflector(int count, double *alpha, double *x, double *tau) {
    double norm = 0.0, beta, scale = 0.0;
    int i;
    *tau = 0.0;
    if (count <= 1) return;
    for (i = 0; i < count - 1; i++) scale = fmax(scale, fabs(x[i]));
    if (scale == 0.0) return;
    for (i = 0; i < count - 1; i++) norm += (x[i] / scale) * (x[i] / scale);
    norm = scale * sqrt(norm);
    beta = -copysign(la_hypot(*alpha, norm), *alpha);
    *tau = (beta - *alpha) / beta;
    for (i = 0; i < count - 1; i++) x[i] /= *alpha - beta;
    *alpha = beta;
}

/* A = Z H Z' with H upper Hessenberg, in place; Zt (if not NULL) receives Z' (row-major: every update of Z is then a
   row operation, as are the updates of H from the left). */
static void hessenberg(int n, double *h, double *Zt, double *v) {
    int k, i, j;
    if (Zt) la_identity(n, Zt);
    for (k = 0; k + 2 < n; k++) {
        int count = n - k - 1;
        double tau, alpha = AT(h, n, k + 1, k);
        for (i = 1; i < count; i++) v[i] = AT(h, n, k + 1 + i, k);
        reflector(count, &alpha, v + 1, &tau);
        if (tau == 0.0) continue;
        v[0] = 1.0;
        AT(h, n, k + 1, k) = alpha;
        for (i = 1; i < count; i++) AT(h, n, k + 1 + i, k) = 0.0;
        for (i = 0; i < n; i++) { /* h = h (I - tau v v') on columns k+1.. */
            double *row = h + (size_t)i * n + k + 1, dot = 0.0;
            for (j = 0; j < count; j++) dot += row[j] * v[j];
            dot *= tau;
            for (j = 0; j < count; j++) row[j] -= dot * v[j];
        }
        /* h = (I - tau v v') h and Zt = (I - tau v v') Zt on rows k+1..: w = v' rows, then rows -= tau v w */
        for (i = 0; i < (Zt ? 2 : 1); i++) {
            double *M = i == 0 ? h : Zt, *w = v + n;
            int first = i == 0 ? k + 1 : 0, l;
            for (j = first; j < n; j++) w[j] = 0.0;
            for (l = 0; l < count; l++) {
                const double *row = M + (size_t)(k + 1 + l) * n;
                for (j = first; j < n; j++) w[j] += v[l] * row[j];
            }
            for (l = 0; l < count; l++) {
                double *row = M + (size_t)(k + 1 + l) * n, factor = tau * v[l];
                for (j = first; j < n; j++) row[j] -= factor * w[j];
            }
        }
    }
}

/* The standardised Schur factorisation of a real 2x2 matrix,
   [a b; c d] = [cs -sn; sn cs] [aa bb; cc dd] [cs sn; -sn cs]:
   cc = 0 (real eigenvalues), or aa = dd and bb cc < 0 (a complex pair) (LAPACK's dlanv2). */
static void standard_2x2(double *a, double *b, double *c, double *d, double *rt1r, double *rt1i, double *rt2r,
                         double *rt2i, double *cs, double *sn) {
    const double eps = DBL_EPSILON;
    double temp, p, bcmax, bcmis, scale, z, tau, sigma, aa, bb, cc, dd;
    *cs = 1.0, *sn = 0.0;
    if (*c == 0.0) {
    } else if (*b == 0.0) { /* swap rows and columns */
        *cs = 0.0, *sn = 1.0;
        temp = *d, *d = *a, *a = temp;
        *b = -*c, *c = 0.0;
    } else if (*a - *d == 0.0 && (*b > 0) != (*c > 0)) {
    } else {
        temp = *a - *d;
        p = 0.5 * temp;
        bcmax = fmax(fabs(*b), fabs(*c));
        bcmis = fmin(fabs(*b), fabs(*c)) * copysign(1.0, *b) * copysign(1.0, *c);
        scale = fmax(fabs(p), bcmax);
        z = (p / scale) * p + (bcmax / scale) * bcmis;
        if (z >= 4.0 * eps) { /* real eigenvalues: the upper triangular form */
            z = p + copysign(sqrt(scale) * sqrt(z), p);
            *a = *d + z;
            *d -= (bcmax / z) * bcmis;
            tau = la_hypot(*c, z);
            *cs = z / tau, *sn = *c / tau;
            *b -= *c, *c = 0.0;
        } else { /* complex or nearly equal real eigenvalues: equal diagonal entries */
            sigma = *b + *c;
            tau = la_hypot(sigma, temp);
            *cs = sqrt(0.5 * (1.0 + fabs(sigma) / tau));
            *sn = -(p / (tau * *cs)) * copysign(1.0, sigma);
            aa = *a * *cs + *b * *sn, bb = -*a * *sn + *b * *cs;
            cc = *c * *cs + *d * *sn, dd = -*c * *sn + *d * *cs;
            *a = aa * *cs + cc * *sn, *b = bb * *cs + dd * *sn;
            *c = -aa * *sn + cc * *cs, *d = -bb * *sn + dd * *cs;
            temp = 0.5 * (*a + *d);
            *a = *d = temp;
            if (*c != 0.0) {
                if (*b != 0.0) {
                    if ((*b > 0) == (*c > 0)) { /* real eigenvalues after all: reduce to upper triangular form */
                        double sab = sqrt(fabs(*b)), sac = sqrt(fabs(*c)), cs1, sn1;
                        p = copysign(sab * sac, *c);
                        tau = 1.0 / sqrt(fabs(*b + *c));
                        *a = temp + p, *d = temp - p;
                        *b -= *c, *c = 0.0;
                        cs1 = sab * tau, sn1 = sac * tau;
                        temp = *cs * cs1 - *sn * sn1;
                        *sn = *cs * sn1 + *sn * cs1;
                        *cs = temp;
                    }
                } else {
                    *b = -*c, *c = 0.0;
                    temp = *cs, *cs = -*sn, *sn = temp;
                }
            }
        }
    }
    *rt1r = *a, *rt2r = *d;
    *rt1i = *c == 0.0 ? 0.0 : sqrt(fabs(*b)) * sqrt(fabs(*c));
    *rt2i = -*rt1i;
}

/* Francis double-shift QR on the Hessenberg h (LAPACK's dlahqr, with its deflation test and exceptional shifts):
   full: h becomes the quasi-triangular Schur form (otherwise only the eigenvalues are wanted); Zt (if not NULL) is
   updated by the transformations (as Z'). */
static int francis(int n, double *h, double *Zt, int full, double *wr, double *wi) {
    const double ulp = DBL_EPSILON, small = DBL_MIN * ((double)n / ulp);
    int i = n - 1, kdefl = 0, its, k, l, m, j, itmax = 30 * (n > 10 ? n : 10);
#define H(r, c) AT(h, n, r, c)
    for (k = 0; k + 3 < n; k++) H(k + 2, k) = 0.0, H(k + 3, k) = 0.0;
    if (n >= 3) H(n - 1, n - 3) = 0.0;
    while (i >= 0) {
        int first, last, converged = 0;
        double v[3];
        l = 0;
        for (its = 0; its <= itmax; its++) {
            double h11, h12, h21, h22, s, rt1r, rt1i, rt2r, rt2i;
            for (k = i; k > l; k--) { /* a negligible subdiagonal entry */
                double tst;
                if (fabs(H(k, k - 1)) <= small) break;
                tst = fabs(H(k - 1, k - 1)) + fabs(H(k, k));
                if (tst == 0.0) {
                    if (k - 2 >= 0) tst += fabs(H(k - 1, k - 2));
                    if (k + 1 < n) tst += fabs(H(k + 1, k));
                }
                if (fabs(H(k, k - 1)) <= ulp * tst) { /* Ahues and Tisseur's conservative test */
                    double ab = fmax(fabs(H(k, k - 1)), fabs(H(k - 1, k)));
                    double ba = fmin(fabs(H(k, k - 1)), fabs(H(k - 1, k)));
                    double aa = fmax(fabs(H(k, k)), fabs(H(k - 1, k - 1) - H(k, k)));
                    double bb = fmin(fabs(H(k, k)), fabs(H(k - 1, k - 1) - H(k, k)));
                    s = aa + ab;
                    if (ba * (ab / s) <= fmax(small, ulp * (bb * (aa / s)))) break;
                }
            }
            l = k;
            if (l > 0) H(l, l - 1) = 0.0;
            if (l >= i - 1) {
                converged = 1;
                break;
            }
            kdefl++;
            first = full ? 0 : l;
            last = full ? n - 1 : i;
            if (kdefl % 20 == 0) { /* exceptional shifts, from the bottom and from the top of the active block */
                s = fabs(H(i, i - 1)) + fabs(H(i - 1, i - 2));
                h11 = 0.75 * s + H(i, i), h12 = -0.4375 * s, h21 = s, h22 = h11;
            } else if (kdefl % 10 == 0) {
                s = fabs(H(l + 1, l)) + fabs(H(l + 2, l + 1));
                h11 = 0.75 * s + H(l, l), h12 = -0.4375 * s, h21 = s, h22 = h11;
            } else {
                h11 = H(i - 1, i - 1), h21 = H(i, i - 1), h12 = H(i - 1, i), h22 = H(i, i);
            }
            s = fabs(h11) + fabs(h12) + fabs(h21) + fabs(h22);
            if (s == 0.0) {
                rt1r = rt1i = rt2r = rt2i = 0.0;
            } else {
                double tr, det, rtdisc;
                h11 /= s, h21 /= s, h12 /= s, h22 /= s;
                tr = (h11 + h22) / 2;
                det = (h11 - tr) * (h22 - tr) - h12 * h21;
                rtdisc = sqrt(fabs(det));
                if (det >= 0.0) { /* a complex conjugate pair of shifts */
                    rt1r = rt2r = tr * s;
                    rt1i = rtdisc * s, rt2i = -rt1i;
                } else { /* real shifts: the one nearer h22, twice */
                    rt1r = tr + rtdisc, rt2r = tr - rtdisc;
                    rt1r = rt2r = (fabs(rt1r - h22) <= fabs(rt2r - h22) ? rt1r : rt2r) * s;
                    rt1i = rt2i = 0.0;
                }
            }
            for (m = i - 2; m >= l; m--) { /* two consecutive small subdiagonal entries */
                double h21s = H(m + 1, m), h00, h01;
                s = fabs(H(m, m) - rt2r) + fabs(rt2i) + fabs(h21s);
                h21s /= s;
                v[0] = h21s * H(m, m + 1) + (H(m, m) - rt1r) * ((H(m, m) - rt2r) / s) - rt1i * (rt2i / s);
                v[1] = h21s * (H(m, m) + H(m + 1, m + 1) - rt1r - rt2r);
                v[2] = h21s * H(m + 2, m + 1);
                s = fabs(v[0]) + fabs(v[1]) + fabs(v[2]);
                v[0] /= s, v[1] /= s, v[2] /= s;
                if (m == l) break;
                h00 = fabs(H(m, m - 1)) * (fabs(v[1]) + fabs(v[2]));
                h01 = fabs(v[0]) * (fabs(H(m - 1, m - 1)) + fabs(H(m, m)) + fabs(H(m + 1, m + 1)));
                if (h00 <= ulp * h01) break;
            }
            for (k = m; k < i; k++) { /* the double-shift step: chase the bulge */
                int nr = i - k + 1 < 3 ? i - k + 1 : 3, stop = k + 3 < i ? k + 3 : i;
                double t1, t2, t3, v2, v3;
                if (k > m) {
                    v[0] = H(k, k - 1), v[1] = H(k + 1, k - 1);
                    if (nr == 3) v[2] = H(k + 2, k - 1);
                }
                reflector(nr, v, v + 1, &t1);
                if (k > m) {
                    H(k, k - 1) = v[0], H(k + 1, k - 1) = 0.0;
                    if (k < i - 1) H(k + 2, k - 1) = 0.0;
                } else if (m > l) {
                    H(k, k - 1) *= 1.0 - t1; /* not -H(k, k-1): v[1], v[2] may have underflowed */
                }
                v2 = v[1], t2 = t1 * v2;
                if (nr == 3) {
                    double *r0 = h + (size_t)k * n, *r1 = r0 + n, *r2 = r1 + n;
                    v3 = v[2], t3 = t1 * v3;
                    for (j = k; j <= last; j++) {
                        double sum = r0[j] + v2 * r1[j] + v3 * r2[j];
                        r0[j] -= sum * t1, r1[j] -= sum * t2, r2[j] -= sum * t3;
                    }
                    for (j = first; j <= stop; j++) {
                        double *row = h + (size_t)j * n + k, sum = row[0] + v2 * row[1] + v3 * row[2];
                        row[0] -= sum * t1, row[1] -= sum * t2, row[2] -= sum * t3;
                    }
                    if (Zt) {
                        double *z0 = Zt + (size_t)k * n, *z1 = z0 + n, *z2 = z1 + n;
                        for (j = 0; j < n; j++) {
                            double sum = z0[j] + v2 * z1[j] + v3 * z2[j];
                            z0[j] -= sum * t1, z1[j] -= sum * t2, z2[j] -= sum * t3;
                        }
                    }
                } else if (nr == 2) {
                    double *r0 = h + (size_t)k * n, *r1 = r0 + n;
                    for (j = k; j <= last; j++) {
                        double sum = r0[j] + v2 * r1[j];
                        r0[j] -= sum * t1, r1[j] -= sum * t2;
                    }
                    for (j = first; j <= i; j++) {
                        double *row = h + (size_t)j * n + k, sum = row[0] + v2 * row[1];
                        row[0] -= sum * t1, row[1] -= sum * t2;
                    }
                    if (Zt) {
                        double *z0 = Zt + (size_t)k * n, *z1 = z0 + n;
                        for (j = 0; j < n; j++) {
                            double sum = z0[j] + v2 * z1[j];
                            z0[j] -= sum * t1, z1[j] -= sum * t2;
                        }
                    }
                }
            }
        }
        if (!converged) return LA_NOT_CONVERGED;
        if (l == i) {
            wr[i] = H(i, i), wi[i] = 0.0;
        } else { /* a 2x2 block: standardise it, and carry the rotation through the rest of the form */
            double cs, sn;
            standard_2x2(&H(i - 1, i - 1), &H(i - 1, i), &H(i, i - 1), &H(i, i), &wr[i - 1], &wi[i - 1], &wr[i],
                         &wi[i], &cs, &sn);
            if (full) {
                if (i + 1 < n) rotate(n - 1 - i, &H(i - 1, i + 1), &H(i, i + 1), 1, cs, sn);
                rotate(i - 1, &H(0, i - 1), &H(0, i), (size_t)n, cs, sn);
            }
            if (Zt) rotate(n, Zt + (size_t)(i - 1) * n, Zt + (size_t)i * n, 1, cs, sn);
        }
        kdefl = 0;
        i = l - 1;
    }
#undef H
    return LA_OK;
}

int la_schur(int n, const double *A, double *T, double *U, double *wr, double *wi) {
    double *v = workspace(2 * (size_t)n), *Zt = U ? workspace((size_t)n * n) : NULL;
    int status = LA_NO_MEMORY, i, j;
    if (v && (Zt || !U)) {
        if (T != A) la_copy(n * n, A, T);
        hessenberg(n, T, Zt, v);
        status = francis(n, T, Zt, 1, wr, wi);
        for (i = 0; i < n; i++) /* below the blocks, exactly zero */
            for (j = 0; j + 1 < i; j++) AT(T, n, i, j) = 0.0;
        if (U) la_transpose(n, n, Zt, U);
    }
    free(v);
    free(Zt);
    return status;
}

int la_eigenvalues(int n, const double *A, double *wr, double *wi) {
    double *h = workspace((size_t)n * n), *v = workspace(2 * (size_t)n);
    int status = LA_NO_MEMORY;
    if (h && v) {
        la_copy(n * n, A, h);
        hessenberg(n, h, NULL, v);
        status = francis(n, h, NULL, 0, wr, wi);
    }
    free(h);
    free(v);
    return status;
}

/* -- Lyapunov equations on a real Schur form (Bartels and Stewart) --------------------------------- */

/* y (count = rows x cols <= 4, row by row) with T_KK' Y + Y T_LL = R for the diagonal blocks at k and l of T; a
   pivot below smallest is replaced by it, as LAPACK's dlasy2 does, so a nearly singular block gives a large
   solution instead of a division by zero. */
static void small_sylvester(int n, const double *T, int k, int rows, int l, int cols, double smallest, double *y) {
    double M[4][5];
    int count = rows * cols, a, b, c, d, order[4], row, column;
    for (a = 0; a < rows; a++)
        for (b = 0; b < cols; b++) {
            double *equation = M[a * cols + b];
            for (c = 0; c < count; c++) equation[c] = 0.0;
            for (c = 0; c < rows; c++) equation[c * cols + b] += AT(T, n, k + c, k + a);
            for (d = 0; d < cols; d++) equation[a * cols + d] += AT(T, n, l + d, l + b);
            equation[count] = y[a * cols + b];
        }
    for (c = 0; c < count; c++) order[c] = c;
    for (c = 0; c < count; c++) { /* complete pivoting */
        int best_row = c, best_column = c;
        double best = -1.0, pivot;
        for (row = c; row < count; row++)
            for (column = c; column < count; column++)
                if (fabs(M[row][column]) > best) best = fabs(M[row][column]), best_row = row, best_column = column;
        for (column = 0; column <= count; column++) {
            double swap = M[c][column];
            M[c][column] = M[best_row][column], M[best_row][column] = swap;
        }
        for (row = 0; row < count; row++) {
            double swap = M[row][c];
            M[row][c] = M[row][best_column], M[row][best_column] = swap;
        }
        a = order[c], order[c] = order[best_column], order[best_column] = a;
        if (fabs(M[c][c]) < smallest) M[c][c] = M[c][c] < 0 ? -smallest : smallest;
        pivot = M[c][c];
        for (row = c + 1; row < count; row++) {
            double factor = M[row][c] / pivot;
            for (column = c; column <= count; column++) M[row][column] -= factor * M[c][column];
        }
    }
    for (c = count - 1; c >= 0; c--) {
        double sum = M[c][count];
        for (column = c + 1; column < count; column++) sum -= M[c][column] * M[column][count];
        M[c][count] = sum / M[c][c];
    }
    for (c = 0; c < count; c++) y[order[c]] = M[c][count];
}

/* Row by row, the upper triangle: row l of X holds X(l, k) = X(k, l) for k >= l, so every update is a whole row of
   T or of X scaled by one number, and the half below the diagonal is the mirror. */
void la_lyapunov_schur(int n, const double *T, const double *C, double *X) {
    double smallest = DBL_MIN * ((double)n * n / DBL_EPSILON), y[4];
    int l, size, k, ksize, r, j, i, a, b;
    smallest = fmax(smallest, DBL_EPSILON * la_norm_max(n * n, T));
    if (X != C) la_copy(n * n, C, X);
    for (l = 0; l < n; l += size) {
        size = l + 1 < n && AT(T, n, l + 1, l) != 0.0 ? 2 : 1;
        for (r = l; r < l + size; r++) { /* the rows and columns of X already known */
            double *x = X + (size_t)r * n;
            for (j = 0; j < l; j++) {
                const double *t = T + (size_t)j * n, *known = X + (size_t)j * n;
                double tjr = t[r], xjr = known[r];
                for (k = l; k < n; k++) x[k] -= tjr * known[k] + xjr * t[k];
            }
        }
        for (k = l; k < n; k += ksize) { /* block forward substitution down the rows */
            ksize = k + 1 < n && AT(T, n, k + 1, k) != 0.0 ? 2 : 1;
            for (a = 0; a < ksize; a++)
                for (b = 0; b < size; b++) y[a * size + b] = AT(X, n, l + b, k + a);
            small_sylvester(n, T, k, ksize, l, size, smallest, y);
            for (a = 0; a < ksize; a++)
                for (b = 0; b < size; b++) AT(X, n, l + b, k + a) = y[a * size + b];
            for (i = k; i < k + ksize; i++) {
                const double *t = T + (size_t)i * n;
                for (r = l; r < l + size; r++) {
                    double *x = X + (size_t)r * n, factor = x[i];
                    for (j = k + ksize; j < n; j++) x[j] -= t[j] * factor;
                }
            }
        }
    }
    for (i = 0; i < n; i++)
        for (j = 0; j < i; j++) AT(X, n, i, j) = AT(X, n, j, i);
}

/* -- singular values: one-sided Jacobi --------------------------------------------------------- */

int la_svd(int m, int n, const double *A, double *U, double *s, double *V) {
    int sweep, i, j, k, converged = 0, exponent = 0;
    double largest = la_norm_max(m * n, A);
    if (m < n) return LA_DOMAIN;
    if (!isfinite(largest)) return LA_DOMAIN;
    la_copy(m * n, A, U);
    la_identity(n, V);
    /* scale by a power of two (exactly) to entries below 1 in magnitude: no column's sum of squares overflows,
       and none that matters underflows */
    if (largest > 0.0) frexp(largest, &exponent);
    for (k = 0; k < m * n; k++) U[k] = ldexp(U[k], -exponent);
    for (sweep = 0; sweep < 80 && !converged; sweep++) {
        converged = 1;
        for (i = 0; i < n - 1; i++)
            for (j = i + 1; j < n; j++) {
                double alpha = 0.0, beta = 0.0, gamma = 0.0, zeta, t, c, sn;
                for (k = 0; k < m; k++) {
                    alpha += AT(U, n, k, i) * AT(U, n, k, i);
                    beta += AT(U, n, k, j) * AT(U, n, k, j);
                    gamma += AT(U, n, k, i) * AT(U, n, k, j);
                }
                /* converged: the columns are orthogonal to working precision, or one of them is below the rounding
                   of the other (a rotation would not change the larger, and the smaller is under lstsq's cutoff);
                   rotating such noise again only shrinks it, sweep after sweep, until its square underflows */
                if (gamma == 0.0 || fabs(gamma) <= DBL_EPSILON * sqrt(alpha) * sqrt(beta) ||
                    fmin(alpha, beta) <= DBL_EPSILON * DBL_EPSILON * fmax(alpha, beta))
                    continue;
                converged = 0;
                zeta = (beta - alpha) / (2.0 * gamma);
                t = (zeta >= 0 ? 1.0 : -1.0) / (fabs(zeta) + sqrt(1.0 + zeta * zeta));
                c = 1.0 / sqrt(1.0 + t * t);
                sn = c * t;
                for (k = 0; k < m; k++) {
                    double ui = AT(U, n, k, i), uj = AT(U, n, k, j);
                    AT(U, n, k, i) = c * ui - sn * uj;
                    AT(U, n, k, j) = sn * ui + c * uj;
                }
                for (k = 0; k < n; k++) {
                    double vi = AT(V, n, k, i), vj = AT(V, n, k, j);
                    AT(V, n, k, i) = c * vi - sn * vj;
                    AT(V, n, k, j) = sn * vi + c * vj;
                }
            }
    }
    for (j = 0; j < n; j++) {
        double norm = 0.0;
        for (k = 0; k < m; k++) norm += AT(U, n, k, j) * AT(U, n, k, j);
        s[j] = sqrt(norm);
        if (s[j] > 0.0)
            for (k = 0; k < m; k++) AT(U, n, k, j) /= s[j];
        s[j] = ldexp(s[j], exponent);
    }
    for (i = 0; i < n - 1; i++) { /* descending */
        int best = i;
        for (j = i + 1; j < n; j++)
            if (s[j] > s[best]) best = j;
        if (best != i) {
            double swap = s[i];
            s[i] = s[best];
            s[best] = swap;
            for (k = 0; k < m; k++) {
                swap = AT(U, n, k, i);
                AT(U, n, k, i) = AT(U, n, k, best);
                AT(U, n, k, best) = swap;
            }
            for (k = 0; k < n; k++) {
                swap = AT(V, n, k, i);
                AT(V, n, k, i) = AT(V, n, k, best);
                AT(V, n, k, best) = swap;
            }
        }
    }
    return converged ? LA_OK : LA_NOT_CONVERGED;
}

int la_lstsq(int m, int n, int r, const double *A, const double *B, double *X, int *rank) {
    double *U = workspace((size_t)m * n), *s = workspace((size_t)n), *V = workspace((size_t)n * n);
    double *projected = workspace((size_t)n * r);
    int i, j, k, status = LA_NO_MEMORY;
    if (U && s && V && projected) {
        double cutoff;
        status = la_svd(m, n, A, U, s, V);
        cutoff = DBL_EPSILON * (m > n ? m : n) * s[0];
        *rank = 0;
        for (i = 0; i < n; i++) {
            int keep = s[i] > cutoff;
            *rank += keep;
            for (j = 0; j < r; j++) { /* diag(1/s) U' B */
                double dot = 0.0;
                if (keep)
                    for (k = 0; k < m; k++) dot += AT(U, n, k, i) * AT(B, r, k, j);
                AT(projected, r, i, j) = keep ? dot / s[i] : 0.0;
            }
        }
        la_mul(n, n, r, V, projected, X);
    }
    free(U);
    free(s);
    free(V);
    free(projected);
    return status;
}

/* -- matrix exponential: Higham's scaling and squaring with Pade approximants ------------------- */

static const double PADE3[] = {120.0, 60.0, 12.0, 1.0};
static const double PADE5[] = {30240.0, 15120.0, 3360.0, 420.0, 30.0, 1.0};
static const double PADE7[] = {17297280.0, 8648640.0, 1995840.0, 277200.0, 25200.0, 1512.0, 56.0, 1.0};
static const double PADE9[] = {17643225600.0, 8821612800.0, 2075673600.0, 302702400.0, 30270240.0,
                               2162160.0, 110880.0, 3960.0, 90.0, 1.0};
static const double PADE13[] = {64764752532480000.0, 32382376266240000.0, 7771770303897600.0,
                                1187353796428800.0, 129060195264000.0, 10559470521600.0, 670442572800.0,
                                33522128640.0, 1323241920.0, 40840800.0, 960960.0, 16380.0, 182.0, 1.0};
static const double THETA[] = {1.495585217958292e-2, 2.539398330063230e-1, 9.504178996162932e-1,
                               2.097847961257068e0, 5.371920351148152e0};

int la_expm(int n, const double *A, double *E) {
    size_t size = (size_t)n * n;
    double *a = workspace(size), *powers = workspace(4 * size), *U = workspace(size), *V = workspace(size);
    double *work = workspace(size), *P = workspace(size), *Q = workspace(size);
    const double *b = PADE13;
    double norm = la_norm_1(n, n, A);
    int degree = 13, squarings = 0, i, k, status = LA_NO_MEMORY;
    if (!a || !powers || !U || !V || !work || !P || !Q) goto done;
    if (!isfinite(norm)) {
        status = LA_DOMAIN;
        goto done;
    }
    la_copy(n * n, A, a);
    if (norm <= THETA[0]) degree = 3, b = PADE3;
    else if (norm <= THETA[1]) degree = 5, b = PADE5;
    else if (norm <= THETA[2]) degree = 7, b = PADE7;
    else if (norm <= THETA[3]) degree = 9, b = PADE9;
    else {
        squarings = (int)ceil(log2(norm / THETA[4]));
        if (squarings < 0) squarings = 0;
        for (i = 0; i < n * n; i++) a[i] = ldexp(a[i], -squarings);
    }
    {
        double *A2 = powers, *A4 = powers + size, *A6 = powers + 2 * size, *A8 = powers + 3 * size;
        la_mul(n, n, n, a, a, A2);
        la_mul(n, n, n, A2, A2, A4);
        la_mul(n, n, n, A4, A2, A6);
        la_mul(n, n, n, A6, A2, A8);
        if (degree < 13) {
            const double *even[] = {NULL, A2, A4, A6, A8};
            la_identity(n, work);
            for (i = 0; i < n * n; i++) U[i] = b[1] * work[i], V[i] = b[0] * work[i];
            for (k = 1; 2 * k <= degree; k++)
                for (i = 0; i < n * n; i++) {
                    U[i] += b[2 * k + 1] * even[k][i];
                    V[i] += b[2 * k] * even[k][i];
                }
            la_mul(n, n, n, a, U, work);
            la_copy(n * n, work, U);
        } else {
            for (i = 0; i < n * n; i++) work[i] = b[13] * A6[i] + b[11] * A4[i] + b[9] * A2[i];
            la_mul(n, n, n, A6, work, U);
            for (i = 0; i < n * n; i++) U[i] += b[7] * A6[i] + b[5] * A4[i] + b[3] * A2[i];
            for (i = 0; i < n; i++) AT(U, n, i, i) += b[1];
            la_mul(n, n, n, a, U, work);
            la_copy(n * n, work, U);
            for (i = 0; i < n * n; i++) work[i] = b[12] * A6[i] + b[10] * A4[i] + b[8] * A2[i];
            la_mul(n, n, n, A6, work, V);
            for (i = 0; i < n * n; i++) V[i] += b[6] * A6[i] + b[4] * A4[i] + b[2] * A2[i];
            for (i = 0; i < n; i++) AT(V, n, i, i) += b[0];
        }
    }
    for (i = 0; i < n * n; i++) P[i] = V[i] + U[i], Q[i] = V[i] - U[i];
    status = la_solve(n, Q, P, n); /* (V - U)^-1 (V + U) */
    if (status != LA_OK) goto done;
    for (k = 0; k < squarings; k++) {
        la_mul(n, n, n, P, P, work);
        la_copy(n * n, work, P);
    }
    la_copy(n * n, P, E);
done:
    free(a);
    free(powers);
    free(U);
    free(V);
    free(work);
    free(P);
    free(Q);
    return status;
}

/* -- principal logarithm: square roots (Denman-Beavers) until near I, then the Gregory series ---- */

static int square_root(int n, double *Y) {
    size_t size = (size_t)n * n;
    double *Z = workspace(size), *Yi = workspace(size), *Zi = workspace(size);
    int iteration, i, status = LA_NO_MEMORY;
    if (!Z || !Yi || !Zi) goto done;
    la_identity(n, Z);
    for (iteration = 0; iteration < SQUARE_ROOT_ITERATIONS; iteration++) {
        double change = 0.0, scale = 0.0;
        if ((status = la_inverse(n, Y, Yi)) != LA_OK || (status = la_inverse(n, Z, Zi)) != LA_OK) goto done;
        for (i = 0; i < n * n; i++) {
            double next = 0.5 * (Y[i] + Zi[i]);
            change += fabs(next - Y[i]);
            scale += fabs(next);
            Y[i] = next;
            Z[i] = 0.5 * (Z[i] + Yi[i]);
        }
        if (change <= 4 * DBL_EPSILON * scale) {
            status = LA_OK;
            goto done;
        }
    }
    status = LA_NOT_CONVERGED;
done:
    free(Z);
    free(Yi);
    free(Zi);
    return status;
}

int la_logm(int n, const double *A, double *L) {
    size_t size = (size_t)n * n;
    double *wr = workspace((size_t)n), *wi = workspace((size_t)n), *X = workspace(size), *T = workspace(size);
    double *denominator = workspace(size), *power = workspace(size), *T2 = workspace(size), *work = workspace(size);
    int i, k, roots = 0, status = LA_NO_MEMORY;
    if (!wr || !wi || !X || !T || !denominator || !power || !T2 || !work) goto done;
    if ((status = la_eigenvalues(n, A, wr, wi)) != LA_OK) goto done;
    for (i = 0; i < n; i++)
        if (wr[i] <= 0.0 && fabs(wi[i]) <= NEGATIVE_AXIS_RTOL * (1.0 + la_hypot(wr[i], wi[i]))) {
            status = LA_DOMAIN;
            goto done;
        }
    la_copy(n * n, A, X);
    for (;;) {
        double distance = 0.0;
        for (i = 0; i < n * n; i++) work[i] = X[i] - (i % (n + 1) == 0 ? 1.0 : 0.0);
        distance = la_norm_1(n, n, work);
        if (distance <= 0.25) break;
        if (roots == LOGM_SQUARE_ROOTS || (status = square_root(n, X)) != LA_OK) {
            if (status == LA_OK) status = LA_NOT_CONVERGED;
            goto done;
        }
        roots++;
    }
    /* log(I + W) = 2 atanh(T) = 2 (T + T^3/3 + T^5/5 + ...), T = W (2I + W)^-1, with W = X - I */
    for (i = 0; i < n * n; i++) {
        double identity = (i % (n + 1) == 0) ? 1.0 : 0.0;
        work[i] = X[i] - identity;                 /* W */
        denominator[i] = X[i] + identity;           /* 2I + W */
    }
    la_copy(n * n, work, T); /* T = (2I + W)^-1 W: the two commute */
    if ((status = la_solve(n, denominator, T, n)) != LA_OK) goto done;
    la_mul(n, n, n, T, T, T2);
    la_copy(n * n, T, power);
    for (i = 0; i < n * n; i++) L[i] = 0.0;
    for (k = 1; k < 2 * LOGM_SERIES_TERMS; k += 2) {
        double largest = 0.0;
        for (i = 0; i < n * n; i++) {
            L[i] += power[i] / k;
            if (fabs(power[i] / k) > largest) largest = fabs(power[i] / k);
        }
        if (largest <= DBL_EPSILON * 1e-2 * (la_norm_max(n * n, L) + DBL_MIN)) break;
        la_mul(n, n, n, power, T2, work);
        la_copy(n * n, work, power);
    }
    for (i = 0; i < n * n; i++) L[i] = ldexp(2.0 * L[i], roots);
    status = LA_OK;
done:
    free(wr);
    free(wi);
    free(X);
    free(T);
    free(denominator);
    free(power);
    free(T2);
    free(work);
    return status;
}
