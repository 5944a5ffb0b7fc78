/* Small dense linear algebra for the native FMUs: row-major doubles, sizes at run time.
 *
 * Every routine returns 0 on success and a nonzero code when the matrix does not allow the
 * operation (singular, not positive definite, no convergence). Workspaces come from malloc. */
#ifndef FMU_HINF_LINALG_H
#define FMU_HINF_LINALG_H

#include <stddef.h>

#define LA_OK 0
#define LA_SINGULAR 1
#define LA_NOT_CONVERGED 2
#define LA_NO_MEMORY 3
#define LA_DOMAIN 4

/* C (m x n) = A (m x k) B (k x n); the variants take A or B transposed (the stored shapes are k x m, n x k).
   C must not overlap A or B. */
void la_mul(int m, int k, int n, const double *A, const double *B, double *C);
void la_mul_tn(int m, int k, int n, const double *A, const double *B, double *C);
void la_mul_nt(int m, int k, int n, const double *A, const double *B, double *C);
/* C (m x m) = A B or A' B when the product is known to be symmetric (the second product of a congruence): the half on
   and above the diagonal, mirrored, so C is exactly symmetric. */
void la_mul_symmetric(int m, int k, const double *A, const double *B, double *C);
void la_mul_tn_symmetric(int m, int k, const double *A, const double *B, double *C);
/* C (m x m) = A' X A for A (n x m), X (n x n). */
void la_congruence(int n, int m, const double *A, const double *X, double *C);
void la_copy(int count, const double *source, double *target);
/* At (n x m) = A' for A (m x n); they must not overlap. */
void la_transpose(int m, int n, const double *A, double *At);
void la_identity(int n, double *I);
void la_symmetrize(int n, double *A);
/* sqrt(a^2 + b^2) without overflow, from IEEE operations alone: the C library's hypot differs between platforms
   in the last bit (glibc's uses fused multiply-adds where the processor has them, as on ARM64) */
double la_hypot(double a, double b);
double la_norm_max(int count, const double *A);
double la_norm_1(int m, int n, const double *A);
double la_norm_fro(int count, const double *A);
int la_all_finite(int count, const double *A);

/* LU with partial pivoting, in place; piv has n entries. */
int la_lu_factor(int n, double *A, int *piv);
void la_lu_solve(int n, const double *LU, const int *piv, double *B, int nrhs);
/* b (n) = A'^-1 b from the factors of A. */
void la_lu_solve_transposed(int n, const double *LU, const int *piv, double *b);
/* B (n x nrhs) = A^-1 B; A is left untouched. */
int la_solve(int n, const double *A, double *B, int nrhs);
int la_inverse(int n, const double *A, double *inverse);
/* Lower Cholesky factor in place (the upper triangle is zeroed); LA_DOMAIN when not positive definite. */
int la_cholesky(int n, double *A);

/* Eigenvalues (ascending) and, if V is not NULL, eigenvectors (columns of V) of a symmetric matrix. */
int la_sym_eig(int n, const double *A, double *w, double *V);
/* Eigenvalues of a general real matrix: real parts wr, imaginary parts wi. */
int la_eigenvalues(int n, const double *A, double *wr, double *wi);
/* Real Schur form A = U T U': T quasi-upper-triangular, each 2x2 block a complex pair with equal diagonal entries
   (so the diagonal of T holds every eigenvalue's real part), the eigenvalues wr + i wi along it. T may be A; U may
   be NULL. */
int la_schur(int n, const double *A, double *T, double *U, double *wr, double *wi);
/* The symmetric X with T'X + XT = C for the T of a real Schur form and a symmetric C (X may be C). Nearly singular
   blocks are perturbed as in LAPACK's dtrsyl: a large solution rather than a division by zero. */
void la_lyapunov_schur(int n, const double *T, const double *C, double *X);
/* Singular value decomposition A = U diag(s) V' of an m x n matrix, m >= n (U m x n, V n x n, s descending). */
int la_svd(int m, int n, const double *A, double *U, double *s, double *V);
/* Minimum-norm least squares: X (n x r) minimising |A X - B| for A (m x n, m >= n), B (m x r), with
   singular values below eps * max(m, n) * s_max treated as zero (NumPy's lstsq); rank is returned. */
int la_lstsq(int m, int n, int r, const double *A, const double *B, double *X, int *rank);

/* Matrix exponential (scaling and squaring with the degree-13 Pade approximant). */
int la_expm(int n, const double *A, double *E);
/* Principal real logarithm (inverse scaling and squaring); LA_DOMAIN when A has an eigenvalue on the
   closed negative real axis. */
int la_logm(int n, const double *A, double *L);

#endif
