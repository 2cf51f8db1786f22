/* Condensing and QP assembly of a time-invariant MPC horizon, compiled at first use.
 *
 * The same arithmetic as realtime/qp.py build_qp on the output of
 * realtime/condense.py _condense_lti, for stages x_{k+1} = A x_k + B u_k + c_k
 * with u_k = -K x_k + v_k (K = 0 gives plain condensing).  Python loads this
 * file with ctypes (realtime/kernel.py); tests/realtime compare the two paths.
 *
 * Block structure used (PB_l = Acl^l B, T_0 = I, T_l = -K PB_{l-1}):
 *   Su(k, j) = PB_{k-j},  Tv(k, j) = T_{k-j}            for k >= j
 *   Hvv(i, j) = 2 sum_{k >= max(i, j)} PB_{k-i}' W_k PB_{k-j} + T_{k-i}' R T_{k-j}
 * with W_k = Q for k < N-1 and P for k = N-1.  Along a block diagonal d = i - j
 * the sum gains one term per row, so Hvv costs O(N^2 m^2 n) instead of the
 * O(N^3 m^2 n) of Su' Qbar Su.
 *
 * All matrices are row major.  Returns 0, or -1 when out of memory.
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#define AT(M, cols, i, j) ((M)[(size_t)(i) * (size_t)(cols) + (size_t)(j)])

/* C (r x q) = A' (r x s)' B (s x q): C[p][q] = sum_s A[s][p] B[s][q]; accumulate when add != 0 */
static void atb(int s, int r, int q, const double *A, const double *B, double *C, int add) {
    for (int p = 0; p < r; ++p)
        for (int j = 0; j < q; ++j) {
            double acc = add ? C[p * q + j] : 0.0;
            for (int k = 0; k < s; ++k) acc += A[k * r + p] * B[k * q + j];
            C[p * q + j] = acc;
        }
}

/* C (r x q) = A (r x s) B (s x q) */
static void ab(int r, int s, int q, const double *A, const double *B, double *C) {
    for (int i = 0; i < r; ++i)
        for (int j = 0; j < q; ++j) {
            double acc = 0.0;
            for (int k = 0; k < s; ++k) acc += A[i * s + k] * B[k * q + j];
            C[i * q + j] = acc;
        }
}

/* y (r) = A (r x s) x (s) */
static void ax(int r, int s, const double *A, const double *x, double *y) {
    for (int i = 0; i < r; ++i) {
        double acc = 0.0;
        for (int k = 0; k < s; ++k) acc += A[i * s + k] * x[k];
        y[i] = acc;
    }
}

int latstab_condense_lti(
    int N, int n, int m, int c,
    const double *A, const double *B, const double *K,      /* n x n, n x m, m x n */
    const double *aff, const double *x0, const double *xref, /* N x n, n, N x n */
    const double *Q, const double *P, const double *R,      /* n x n, n x n, m x m */
    const double *H, const double *hlb, const double *hub,  /* c x n, c, c */
    const double *ulb, const double *uub,                   /* m, m */
    double *Hvv, double *gv, double *Tv, double *HSu,       /* nu x nu, nu, nu x nu, nc x nu */
    double *e, double *t,                                   /* N x n, N x m (free response) */
    double *ulo, double *uhi, double *hlo, double *hhi,     /* nu, nu, nc, nc */
    double *constant)
{
    const int nu = N * m, nc = N * c;
    size_t nm = (size_t)n * m, mm = (size_t)m * m;
    double *buf = malloc(sizeof(double) * ((size_t)n * n + 4 * N * nm + 2 * N * mm + 3 * (size_t)N * n
                                           + (size_t)N * m + 3 * mm + (size_t)n + (size_t)c * m + 16));
    if (!buf) return -1;
    double *Acl = buf;                    /* n x n */
    double *PB = Acl + (size_t)n * n;     /* N blocks n x m */
    double *QPB = PB + N * nm;
    double *PPB = QPB + N * nm;
    double *T = PPB + N * nm;             /* N blocks m x m */
    double *RT = T + N * mm;
    double *w = RT + N * mm;              /* N x n: W_k r_k */
    double *r = w + (size_t)N * n;        /* N x n */
    double *He = r + (size_t)N * n;       /* N x n (first c used per stage) */
    double *Rt = He + (size_t)N * n;      /* N x m */
    double *accQ = Rt + (size_t)N * m;
    double *accR = accQ + mm;
    double *blk = accR + mm;
    double *xb = blk + mm;                /* n */
    double *HB = xb + n;                  /* c x m */

    /* Acl = A - B K */
    for (int i = 0; i < n; ++i)
        for (int j = 0; j < n; ++j) {
            double acc = AT(A, n, i, j);
            for (int k = 0; k < m; ++k) acc -= AT(B, m, i, k) * AT(K, n, k, j);
            AT(Acl, n, i, j) = acc;
        }

    /* free response: t_k = -K x_k, x_{k+1} = Acl x_k + c_k */
    memcpy(xb, x0, sizeof(double) * n);
    double cst = 0.0;
    for (int k = 0; k < N; ++k) {
        double *tk = t + (size_t)k * m, *ek = e + (size_t)k * n;
        ax(m, n, K, xb, tk);
        for (int i = 0; i < m; ++i) tk[i] = -tk[i];
        ax(n, n, Acl, xb, ek);
        for (int i = 0; i < n; ++i) ek[i] += aff[(size_t)k * n + i];
        memcpy(xb, ek, sizeof(double) * n);
        double *rk = r + (size_t)k * n, *wk = w + (size_t)k * n;
        for (int i = 0; i < n; ++i) rk[i] = ek[i] - xref[(size_t)k * n + i];
        ax(n, n, k == N - 1 ? P : Q, rk, wk);
        ax(m, m, R, tk, Rt + (size_t)k * m);
        for (int i = 0; i < n; ++i) cst += rk[i] * wk[i];
        for (int i = 0; i < m; ++i) cst += tk[i] * Rt[(size_t)k * m + i];
        ax(c, n, H, ek, He + (size_t)k * n);
        for (int i = 0; i < m; ++i) {
            ulo[(size_t)k * m + i] = ulb[i] - tk[i];
            uhi[(size_t)k * m + i] = uub[i] - tk[i];
        }
        for (int i = 0; i < c; ++i) {
            hlo[(size_t)k * c + i] = hlb[i] - He[(size_t)k * n + i];
            hhi[(size_t)k * c + i] = hub[i] - He[(size_t)k * n + i];
        }
    }
    *constant = cst;

    /* impulse responses PB_l, T_l and their weighted forms */
    memcpy(PB, B, sizeof(double) * nm);
    for (int l = 1; l < N; ++l) ab(n, n, m, Acl, PB + (l - 1) * nm, PB + l * nm);
    memset(T, 0, sizeof(double) * mm);
    for (int i = 0; i < m; ++i) T[i * m + i] = 1.0;
    for (int l = 1; l < N; ++l) {
        ab(m, n, m, K, PB + (l - 1) * nm, T + l * mm);
        for (size_t i = 0; i < mm; ++i) T[l * mm + i] = -T[l * mm + i];
    }
    for (int l = 0; l < N; ++l) {
        ab(n, n, m, Q, PB + l * nm, QPB + l * nm);
        ab(n, n, m, P, PB + l * nm, PPB + l * nm);
        ab(m, m, m, R, T + l * mm, RT + l * mm);
    }

    /* gradient: g_j = 2 sum_{k >= j} PB_{k-j}' W_k r_k + T_{k-j}' R t_k */
    for (int j = 0; j < N; ++j) {
        double *g = gv + (size_t)j * m;
        for (int i = 0; i < m; ++i) g[i] = 0.0;
        for (int k = j; k < N; ++k) {
            atb(n, m, 1, PB + (k - j) * nm, w + (size_t)k * n, g, 1);
            atb(m, m, 1, T + (k - j) * mm, Rt + (size_t)k * m, g, 1);
        }
        for (int i = 0; i < m; ++i) g[i] *= 2.0;
    }

    /* Hessian along block diagonals */
    for (int d = 0; d < N; ++d) {
        memset(accQ, 0, sizeof(double) * mm);
        memset(accR, 0, sizeof(double) * mm);
        for (int i = N - 1; i >= d; --i) {
            int j = i - d, aR = N - 1 - i, aQ = N - 2 - i;
            atb(m, m, m, T + aR * mm, RT + (aR + d) * mm, accR, 1);
            if (aQ >= 0) atb(n, m, m, PB + aQ * nm, QPB + (aQ + d) * nm, accQ, 1);
            atb(n, m, m, PB + (N - 1 - i) * nm, PPB + (N - 1 - j) * nm, blk, 0);
            for (int p = 0; p < m; ++p)
                for (int q = 0; q < m; ++q) {
                    double v = 2.0 * (accQ[p * m + q] + accR[p * m + q] + blk[p * m + q]);
                    AT(Hvv, nu, i * m + p, j * m + q) = v;
                    AT(Hvv, nu, j * m + q, i * m + p) = v;
                }
        }
    }

    /* the block lower-triangular Toeplitz matrices Tv and H Su */
    memset(Tv, 0, sizeof(double) * (size_t)nu * nu);
    memset(HSu, 0, sizeof(double) * (size_t)nc * nu);
    for (int l = 0; l < N; ++l) {
        ab(c, n, m, H, PB + l * nm, HB);
        for (int j = 0; j + l < N; ++j) {
            int k = j + l;
            for (int p = 0; p < m; ++p)
                for (int q = 0; q < m; ++q) AT(Tv, nu, k * m + p, j * m + q) = T[l * mm + p * m + q];
            for (int p = 0; p < c; ++p)
                for (int q = 0; q < m; ++q) AT(HSu, nu, k * c + p, j * m + q) = HB[p * m + q];
        }
    }
    free(buf);
    return 0;
}

/* Zero-order-hold discretization of x' = A x + G w: Ad = e^{A dt}, Gam = int_0^dt e^{A s} ds
 * (so Gd = Gam G), by scaling and squaring a Taylor series of F(X) = sum_k X^k / (k+1)!.
 * With X = A h, h = dt / 2^s and ||X||_1 <= 1/2, 13 terms leave a truncation below 1e-15.
 * Squaring works on the n x n blocks of exp([[A, I], [0, 0]] t): E_{2h} = E_h^2,
 * Gam_{2h} = (I + E_h) Gam_h, a quarter of the work of squaring the 2n augmented matrix.
 * Returns 0, or -1 when out of memory or dt, A are not finite. */
int latstab_zoh(int n, const double *A, double dt, double *Ad, double *Gam) {
    size_t nn = (size_t)n * n;
    double norm = 0.0;
    for (int j = 0; j < n; ++j) {
        double col = 0.0;
        for (int i = 0; i < n; ++i) {
            double a = A[i * n + j];
            if (!isfinite(a)) return -1;
            col += fabs(a);
        }
        if (col > norm) norm = col;
    }
    norm *= dt;
    if (!isfinite(norm) || !(dt > 0) || !isfinite(dt)) return -1;
    int s = 0;
    double h = dt;
    while (norm > 0.5 && s < 200) { norm *= 0.5; h *= 0.5; ++s; }
    double *X = malloc(sizeof(double) * 3 * nn);
    if (!X) return -1;
    double *T = X + nn, *W = T + nn;
    for (size_t i = 0; i < nn; ++i) X[i] = A[i] * h;
    /* Horner: T = I + X T / j for j = 14 .. 2, from T = I */
    memset(T, 0, sizeof(double) * nn);
    for (int i = 0; i < n; ++i) T[i * n + i] = 1.0;
    for (int j = 14; j >= 2; --j) {
        ab(n, n, n, X, T, W);
        for (size_t i = 0; i < nn; ++i) T[i] = W[i] / j;
        for (int i = 0; i < n; ++i) T[i * n + i] += 1.0;
    }
    /* E_h = I + X F, Gam_h = h F */
    ab(n, n, n, X, T, Ad);
    for (int i = 0; i < n; ++i) Ad[i * n + i] += 1.0;
    for (size_t i = 0; i < nn; ++i) Gam[i] = h * T[i];
    for (int k = 0; k < s; ++k) {
        ab(n, n, n, Ad, Gam, W);                  /* E Gam */
        for (size_t i = 0; i < nn; ++i) Gam[i] += W[i];
        ab(n, n, n, Ad, Ad, W);                   /* E^2 */
        memcpy(Ad, W, sizeof(double) * nn);
    }
    free(X);
    return 0;
}
