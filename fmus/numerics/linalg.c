/* Small dense linear algebra for the native FMUs (see linalg.h). Plain C99 and libm. */
#include "linalg.h"

#include <float.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#define AT(M, cols, i, j) ((M)[(size_t)(i) * (size_t)(cols) + (size_t)(j)])

static void *workspace(size_t count) { return calloc(count ? count : 1, sizeof(double)); }

void la_mul(int m, int k, int n, const double *A, const double *B, double *C) {
    int i, j, l;
    for (i = 0; i < m; i++)
        for (j = 0; j < n; j++) {
            double sum = 0.0;
            for (l = 0; l < k; l++) sum += AT(A, k, i, l) * AT(B, n, l, j);
            AT(C, n, i, j) = sum;
        }
}

void la_mul_tn(int m, int k, int n, const double *A, const double *B, double *C) {
    int i, j, l;
    for (i = 0; i < m; i++)
        for (j = 0; j < n; j++) {
            double sum = 0.0;
            for (l = 0; l < k; l++) sum += AT(A, m, l, i) * AT(B, n, l, j);
            AT(C, n, i, j) = sum;
        }
}

void la_mul_nt(int m, int k, int n, const double *A, const double *B, double *C) {
    int i, j, l;
    for (i = 0; i < m; i++)
        for (j = 0; j < n; j++) {
            double sum = 0.0;
            for (l = 0; l < k; l++) sum += AT(A, k, i, l) * AT(B, k, j, l);
            AT(C, n, i, j) = sum;
        }
}

void la_congruence(int n, int m, const double *A, const double *X, double *C) {
    double *XA = workspace((size_t)n * m);
    if (!XA) return;
    la_mul(n, n, m, X, A, XA);
    la_mul_tn(m, n, m, A, XA, C);
    free(XA);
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

/* -- symmetric eigenvalues: cyclic Jacobi ------------------------------------------------------ */

int la_sym_eig(int n, const double *A, double *w, double *V) {
    double *a = workspace((size_t)n * n), *v = V;
    int sweep, p, q, k, owns_v = 0;
    if (!a) return LA_NO_MEMORY;
    if (!v) {
        v = workspace((size_t)n * n);
        owns_v = 1;
        if (!v) {
            free(a);
            return LA_NO_MEMORY;
        }
    }
    la_copy(n * n, A, a);
    la_symmetrize(n, a);
    la_identity(n, v);
    for (sweep = 0; sweep < 100; sweep++) {
        double off = 0.0, total = 0.0;
        for (p = 0; p < n; p++)
            for (q = 0; q < n; q++) {
                total += AT(a, n, p, q) * AT(a, n, p, q);
                if (p != q) off += AT(a, n, p, q) * AT(a, n, p, q);
            }
        if (off <= DBL_EPSILON * DBL_EPSILON * total * 1e-2 || off == 0.0) break;
        for (p = 0; p < n - 1; p++)
            for (q = p + 1; q < n; q++) {
                double apq = AT(a, n, p, q), theta, t, c, s;
                if (apq == 0.0) continue;
                theta = (AT(a, n, q, q) - AT(a, n, p, p)) / (2.0 * apq);
                t = (theta >= 0 ? 1.0 : -1.0) / (fabs(theta) + sqrt(theta * theta + 1.0));
                c = 1.0 / sqrt(t * t + 1.0);
                s = t * c;
                for (k = 0; k < n; k++) { /* columns p, q */
                    double akp = AT(a, n, k, p), akq = AT(a, n, k, q);
                    AT(a, n, k, p) = c * akp - s * akq;
                    AT(a, n, k, q) = s * akp + c * akq;
                }
                for (k = 0; k < n; k++) { /* rows p, q */
                    double apk = AT(a, n, p, k), aqk = AT(a, n, q, k);
                    AT(a, n, p, k) = c * apk - s * aqk;
                    AT(a, n, q, k) = s * apk + c * aqk;
                }
                AT(a, n, p, q) = AT(a, n, q, p) = 0.0;
                for (k = 0; k < n; k++) {
                    double vkp = AT(v, n, k, p), vkq = AT(v, n, k, q);
                    AT(v, n, k, p) = c * vkp - s * vkq;
                    AT(v, n, k, q) = s * vkp + c * vkq;
                }
            }
    }
    for (p = 0; p < n; p++) w[p] = AT(a, n, p, p);
    for (p = 0; p < n - 1; p++) { /* ascending, eigenvectors along */
        int best = p;
        for (q = p + 1; q < n; q++)
            if (w[q] < w[best]) best = q;
        if (best != p) {
            double swap = w[p];
            w[p] = w[best];
            w[best] = swap;
            for (k = 0; k < n; k++) {
                swap = AT(v, n, k, p);
                AT(v, n, k, p) = AT(v, n, k, best);
                AT(v, n, k, best) = swap;
            }
        }
    }
    free(a);
    if (owns_v) free(v);
    return sweep < 100 ? LA_OK : LA_NOT_CONVERGED;
}

/* -- general eigenvalues: Householder to Hessenberg form, then Francis double-shift QR --------- */

static void hessenberg(int n, double *a) {
    int k, i, j;
    double *v = workspace((size_t)n);
    if (!v) return;
    for (k = 0; k < n - 2; k++) {
        double alpha = 0.0, norm, beta;
        for (i = k + 1; i < n; i++) alpha += AT(a, n, i, k) * AT(a, n, i, k);
        norm = sqrt(alpha);
        if (norm == 0.0) continue;
        if (AT(a, n, k + 1, k) > 0) norm = -norm;
        for (i = 0; i < n; i++) v[i] = 0.0;
        for (i = k + 1; i < n; i++) v[i] = AT(a, n, i, k);
        v[k + 1] -= norm;
        beta = 0.0;
        for (i = k + 1; i < n; i++) beta += v[i] * v[i];
        if (beta == 0.0) continue;
        for (j = 0; j < n; j++) { /* a = (I - 2vv'/beta) a */
            double dot = 0.0;
            for (i = k + 1; i < n; i++) dot += v[i] * AT(a, n, i, j);
            dot *= 2.0 / beta;
            for (i = k + 1; i < n; i++) AT(a, n, i, j) -= dot * v[i];
        }
        for (i = 0; i < n; i++) { /* a = a (I - 2vv'/beta) */
            double dot = 0.0;
            for (j = k + 1; j < n; j++) dot += AT(a, n, i, j) * v[j];
            dot *= 2.0 / beta;
            for (j = k + 1; j < n; j++) AT(a, n, i, j) -= dot * v[j];
        }
        for (i = k + 2; i < n; i++) AT(a, n, i, k) = 0.0;
    }
    free(v);
}

static double sign_of(double magnitude, double sign) { return sign >= 0 ? fabs(magnitude) : -fabs(magnitude); }

int la_eigenvalues(int n, const double *A, double *wr, double *wi) {
    double *h = workspace((size_t)n * n), anorm = 0.0, t = 0.0;
    int nn, m, l, k, j, its, i, status = LA_OK;
    if (!h) return LA_NO_MEMORY;
    la_copy(n * n, A, h);
    hessenberg(n, h);
#define H(i, j) AT(h, n, (i) - 1, (j) - 1) /* 1-based inside the QR sweeps */
    for (i = 1; i <= n; i++)
        for (j = (i > 1 ? i - 1 : 1); j <= n; j++) anorm += fabs(H(i, j));
    nn = n;
    while (nn >= 1) {
        its = 0;
        do {
            double x, y, w, z, p = 0, q = 0, r = 0, s, u, v;
            for (l = nn; l >= 2; l--) {
                s = fabs(H(l - 1, l - 1)) + fabs(H(l, l));
                if (s == 0.0) s = anorm;
                if (fabs(H(l, l - 1)) + s == s) {
                    H(l, l - 1) = 0.0;
                    break;
                }
            }
            x = H(nn, nn);
            if (l == nn) { /* one root */
                wr[nn - 1] = x + t;
                wi[nn - 1] = 0.0;
                nn--;
            } else {
                y = H(nn - 1, nn - 1);
                w = H(nn, nn - 1) * H(nn - 1, nn);
                if (l == nn - 1) { /* two roots */
                    p = 0.5 * (y - x);
                    q = p * p + w;
                    z = sqrt(fabs(q));
                    x += t;
                    if (q >= 0.0) {
                        z = p + sign_of(z, p);
                        wr[nn - 2] = wr[nn - 1] = x + z;
                        if (z != 0.0) wr[nn - 1] = x - w / z;
                        wi[nn - 2] = wi[nn - 1] = 0.0;
                    } else {
                        wr[nn - 2] = wr[nn - 1] = x + p;
                        wi[nn - 2] = -z;
                        wi[nn - 1] = z;
                    }
                    nn -= 2;
                } else {
                    if (its == 60) {
                        status = LA_NOT_CONVERGED;
                        goto done;
                    }
                    if (its == 10 || its == 20) { /* exceptional shift */
                        t += x;
                        for (i = 1; i <= nn; i++) H(i, i) -= x;
                        s = fabs(H(nn, nn - 1)) + fabs(H(nn - 1, nn - 2));
                        y = x = 0.75 * s;
                        w = -0.4375 * s * s;
                    }
                    ++its;
                    for (m = nn - 2; m >= l; m--) {
                        z = H(m, m);
                        r = x - z;
                        s = y - z;
                        p = (r * s - w) / H(m + 1, m) + H(m, m + 1);
                        q = H(m + 1, m + 1) - z - r - s;
                        r = H(m + 2, m + 1);
                        s = fabs(p) + fabs(q) + fabs(r);
                        p /= s;
                        q /= s;
                        r /= s;
                        if (m == l) break;
                        u = fabs(H(m, m - 1)) * (fabs(q) + fabs(r));
                        v = fabs(p) * (fabs(H(m - 1, m - 1)) + fabs(z) + fabs(H(m + 1, m + 1)));
                        if (u + v == v) break;
                    }
                    for (i = m + 2; i <= nn; i++) {
                        H(i, i - 2) = 0.0;
                        if (i != m + 2) H(i, i - 3) = 0.0;
                    }
                    for (k = m; k <= nn - 1; k++) {
                        if (k != m) {
                            p = H(k, k - 1);
                            q = H(k + 1, k - 1);
                            r = (k != nn - 1) ? H(k + 2, k - 1) : 0.0;
                            if ((x = fabs(p) + fabs(q) + fabs(r)) != 0.0) {
                                p /= x;
                                q /= x;
                                r /= x;
                            }
                        }
                        if ((s = sign_of(sqrt(p * p + q * q + r * r), p)) != 0.0) {
                            int last;
                            if (k == m) {
                                if (l != m) H(k, k - 1) = -H(k, k - 1);
                            } else {
                                H(k, k - 1) = -s * x;
                            }
                            p += s;
                            x = p / s;
                            y = q / s;
                            z = r / s;
                            q /= p;
                            r /= p;
                            for (j = k; j <= nn; j++) {
                                p = H(k, j) + q * H(k + 1, j);
                                if (k != nn - 1) {
                                    p += r * H(k + 2, j);
                                    H(k + 2, j) -= p * z;
                                }
                                H(k + 1, j) -= p * y;
                                H(k, j) -= p * x;
                            }
                            last = nn < k + 3 ? nn : k + 3;
                            for (i = l; i <= last; i++) {
                                p = x * H(i, k) + y * H(i, k + 1);
                                if (k != nn - 1) {
                                    p += z * H(i, k + 2);
                                    H(i, k + 2) -= p * r;
                                }
                                H(i, k + 1) -= p * q;
                                H(i, k) -= p;
                            }
                        }
                    }
                }
            }
        } while (nn >= 1 && l < nn - 1);
    }
#undef H
done:
    free(h);
    return status;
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
    for (iteration = 0; iteration < 100; iteration++) {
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
        if (wr[i] <= 0.0 && fabs(wi[i]) <= 1e-10 * (1.0 + hypot(wr[i], wi[i]))) {
            status = LA_DOMAIN;
            goto done;
        }
    la_copy(n * n, A, X);
    for (;;) {
        double distance = 0.0;
        for (i = 0; i < n * n; i++) work[i] = X[i] - (i % (n + 1) == 0 ? 1.0 : 0.0);
        distance = la_norm_1(n, n, work);
        if (distance <= 0.25) break;
        if (roots == 60 || (status = square_root(n, X)) != LA_OK) {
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
    for (k = 1; k < 200; k += 2) {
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
