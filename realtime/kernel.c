/* The realtime controller's compiled kernel, compiled at first use (realtime/kernel.py):
 * condensing and QP assembly of a time-invariant horizon (below), the ZOH, one stage's linear
 * model (latstab_stage), the unconstrained optimum and a dual active-set QP solver.
 *
 * Condensing and QP assembly of a time-invariant MPC horizon:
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
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#define AT(M, cols, i, j) ((M)[(size_t)(i) * (size_t)(cols) + (size_t)(j)])

/* C (r x q) = A' (r x s)' B (s x q): C[p][q] = sum_s A[s][p] B[s][q]; accumulate when add != 0.
 * A row of C gains one row of B at a time: each entry's sum runs over s in the same order as one
 * dot product per entry would (the same numbers), and the entries' updates are independent, so
 * they vectorize instead of waiting on one chain of additions.  C must not overlap A or B. */
static void atb(int s, int r, int q, const double *restrict A, const double *restrict B, double *restrict C,
                int add) {
    for (int p = 0; p < r; ++p) {
        double *restrict Cp = C + (size_t)p * q;
        if (!add)
            for (int j = 0; j < q; ++j) Cp[j] = 0.0;
        for (int k = 0; k < s; ++k) {
            double a = A[(size_t)k * r + p];
            const double *restrict Bk = B + (size_t)k * q;
            for (int j = 0; j < q; ++j) Cp[j] += a * Bk[j];
        }
    }
}

/* C (r x q) = A (r x s) B (s x q), row by row as in atb (C must not overlap A or B) */
static void ab(int r, int s, int q, const double *restrict A, const double *restrict B, double *restrict C) {
    for (int i = 0; i < r; ++i) {
        double *restrict Ci = C + (size_t)i * q;
        for (int j = 0; j < q; ++j) Ci[j] = 0.0;
        for (int k = 0; k < s; ++k) {
            double a = A[(size_t)i * s + k];
            const double *restrict Bk = B + (size_t)k * q;
            for (int j = 0; j < q; ++j) Ci[j] += a * Bk[j];
        }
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

/* ------------------------------------------------------------------------------------------
 * One stage's linear model at the measured state: the numpy path of vehicle/ in one call.
 *
 * The same arithmetic as vehicle.models.operating_point (slips, loads, the tire law's
 * linearization), vehicle.models.common.assemble on the vehicle's ModelStructure,
 * vehicle.discretize.discretize with the ZOH above, and, with caps, the torque caps of
 * vehicle.problem (slip_limit_torques at the current and the free-step state, and the
 * friction circle).  realtime/kernel.py packs the inputs; tests/realtime compare it with
 * the numpy path for every tire law, both vehicles and both variants.
 *
 * iopt: n, col_v, col_r, col_omega (-1: none), slip_law, tire kind (0 Dugoff tan,
 *       1 Dugoff small angle, 2 Pacejka, 3 linear), caps, col_phi, col_phidot,
 *       wheel states (1: the plant's omega give the slip ratios; 0: omega = u/R_w, sigma = 0)
 * dp:   STAGE_* offsets below
 * x0:   the model state (n), for the free step of the caps
 * Out:  Ad (n n), Ed (n 8), Dd, Cd_phi, Cd_kappa (n each), A (n n), E (n 8), D (n),
 *       tires alpha, sigma, F_z, F_x, F_y, c_alpha, c_sigma (4 each),
 *       caps drive, brake, circle (4 each).
 * Returns 0, -1 (ZOH failed or out of memory) or -2 (a result is not finite).
 * ------------------------------------------------------------------------------------------ */
enum {
    ST_U = 0, ST_VY, ST_R, ST_PHI, ST_PHID, ST_OMEGA,   /* plant: phi in the ISO sign; omega 4 */
    ST_W0 = ST_OMEGA + 4,                              /* 8 */
    ST_BANK = ST_W0 + 8, ST_DT, ST_A, ST_S = ST_A + 4, ST_SIDE = ST_S + 4, ST_SHARE = ST_SIDE + 4,
    ST_MASS = ST_SHARE + 4, ST_G, ST_C1, ST_C2, ST_RW, ST_TIRE, /* C_alpha, C_sigma, mu, C, E */
    ST_LAMBDA = ST_TIRE + 5, ST_MUX, ST_MUY, ST_ROLL, ST_FLOOR, ST_SIZE
};

static void tire_eval(int kind, const double *tp, double floor_, double alpha, double sigma, double Fz,
                      double *Fx, double *Fy, double *ca, double *cs) {
    double Ca = tp[0], Cs = tp[1], mu = tp[2];
    if (kind == 0 || kind == 1) {
        double t, J;
        if (kind == 0) { double c = cos(alpha); t = tan(alpha); J = 1.0 / (c * c); }
        else { t = alpha; J = 1.0; }
        double a = Cs * sigma, b = Ca * t;
        double S2 = a * a + b * b + floor_ * floor_;
        double lam = mu * Fz * (1 + sigma) / (2 * sqrt(S2));
        int sat = lam >= 1;
        double f = sat ? 1.0 : lam * (2 - lam);
        double df = sat ? 0.0 : 2 * (1 - lam);
        double one_s = 1 + sigma;
        double rho = b * b / S2;
        *ca = Ca * J / one_s * (f - df * lam * rho);
        double dlam = lam / one_s - lam * a * Cs / S2;
        double dg = df * dlam / one_s - f / (one_s * one_s);
        *cs = Cs * (f / one_s + sigma * dg);
        *Fx = a * f / one_s;
        *Fy = b * f / one_s;
    } else if (kind == 2) {
        double C = tp[3], E = tp[4], D = mu * Fz;
        double st[2] = {sigma, alpha}, stiff[2] = {Cs, Ca}, F[2], dF[2];
        for (int k = 0; k < 2; ++k) {
            double B = stiff[k] / (C * D), bs = B * st[k];
            double phi = bs - E * (bs - atan(bs));
            double dphi = B - E * (B - B / (1 + bs * bs));
            F[k] = D * sin(C * atan(phi));
            dF[k] = D * cos(C * atan(phi)) * C * dphi / (1 + phi * phi);
        }
        *Fx = F[0]; *Fy = F[1]; *cs = dF[0]; *ca = dF[1];
    } else {
        *Fx = Cs * sigma; *Fy = Ca * alpha; *ca = Ca; *cs = Cs;
    }
}

/* slip angle of wheel i at (u, v_y, r) and steer delta */
static double slip_angle(const double *dp, int i, double u, double vy, double r, double delta) {
    return delta - atan((vy + dp[ST_A + i] * r) / (u - dp[ST_S + i] * r));
}

/* normal load of wheel i at roll phi, phi_dot (ISO sign) */
static double wheel_load(const double *dp, int i, double phi, double phid) {
    double mg = dp[ST_MASS] * dp[ST_G], share = dp[ST_SHARE + i];
    double transfer = mg * (dp[ST_C1] * phi + dp[ST_C2] * phid);
    return mg * cos(dp[ST_BANK]) * share / 2 + dp[ST_SIDE + i] * share * transfer;
}

int latstab_stage(const int *iopt, const double *dp, const double *x0,
                  const double *Astruct, const double *BL, const double *Tfix, const double *Edir,
                  const double *Cphi, const double *Ckap, double *out) {
    int n = iopt[0], col_v = iopt[1], col_r = iopt[2], col_om = iopt[3], slip = iopt[4], kind = iopt[5];
    int caps = iopt[6], col_phi = iopt[7], col_phid = iopt[8], wheels = iopt[9];
    size_t nn = (size_t)n * n;
    double *Ad = out, *Ed = Ad + nn, *Dd = Ed + 8 * n, *Cdp = Dd + n, *Cdk = Cdp + n;
    double *A = Cdk + n, *E = A + nn, *D = E + 8 * n, *tires = D + n, *cap = tires + 28;
    double *alpha = tires, *sigma = tires + 4, *Fz = tires + 8, *Fx = tires + 12, *Fy = tires + 16;
    double *ca = tires + 20, *cs = tires + 24;
    const double *tp = dp + ST_TIRE, *W0 = dp + ST_W0;
    double u = dp[ST_U], vy = dp[ST_VY], r = dp[ST_R], Rw = dp[ST_RW], fl = dp[ST_FLOOR];
    double omega[4];
    for (int i = 0; i < 4; ++i) {
        double delta = W0[2 * i + 1];
        alpha[i] = slip_angle(dp, i, u, vy, r, delta);
        if (wheels) {
            omega[i] = dp[ST_OMEGA + i];
            double vwx = (u - dp[ST_S + i] * r) * cos(delta) + (vy + dp[ST_A + i] * r) * sin(delta);
            sigma[i] = (Rw * omega[i] - vwx) / vwx;
        } else {
            omega[i] = u / Rw;
            sigma[i] = 0.0;
        }
        Fz[i] = wheel_load(dp, i, dp[ST_PHI], dp[ST_PHID]);
        tire_eval(kind, tp, fl, alpha[i], sigma[i], Fz[i], Fx + i, Fy + i, ca + i, cs + i);
    }
    /* tire rows f = B1 x + B2 W + D1 (8 x n, 8 x 8, 8) */
    double B1[8 * 16], B2[64], D1[8];
    if (n > 16) return -1;
    memset(B1, 0, sizeof(double) * 8 * n);
    memset(B2, 0, sizeof B2);
    memset(D1, 0, sizeof D1);
    for (int i = 0; i < 4; ++i) {
        int row = 2 * i + 1;
        AT(B1, n, row, col_v) = -ca[i] / u;
        AT(B1, n, row, col_r) = -dp[ST_A + i] * ca[i] / u;
        B2[row * 8 + row] = ca[i];
        D1[row] = Fy[i] - ca[i] * alpha[i];
        row = 2 * i;
        if (slip) {
            double vc = u - dp[ST_S + i] * r;
            double dsw = Rw / vc, dsr = Rw * omega[i] * dp[ST_S + i] / (vc * vc);
            AT(B1, n, row, col_om + i) = cs[i] * dsw;
            AT(B1, n, row, col_r) += cs[i] * dsr;
            D1[row] = Fx[i] - cs[i] * (dsw * omega[i] + dsr * r);
        } else {
            B2[row * 8 + row] = 1.0 / Rw;
        }
    }
    /* to_body = BL L_w + T_fixed (n x 8) */
    double TB[16 * 8];
    for (int i = 0; i < 4; ++i) {
        double c = cos(W0[2 * i + 1]), s = sin(W0[2 * i + 1]);
        for (int k = 0; k < n; ++k) {
            double bx = AT(BL, 8, k, 2 * i), by = AT(BL, 8, k, 2 * i + 1);
            AT(TB, 8, k, 2 * i) = bx * c + by * s + AT(Tfix, 8, k, 2 * i);
            AT(TB, 8, k, 2 * i + 1) = by * c - bx * s + AT(Tfix, 8, k, 2 * i + 1);
        }
    }
    ab(n, 8, n, TB, B1, A);
    for (size_t i = 0; i < nn; ++i) A[i] += Astruct[i];
    ab(n, 8, 8, TB, B2, E);
    for (int i = 0; i < 8 * n; ++i) E[i] += Edir[i];
    ax(n, 8, TB, D1, D);
    /* ZOH: Ad, Gam; Ed = Gam E, Dd = Gam D, Cd = Gam C */
    double *Gam = malloc(sizeof(double) * nn);
    if (!Gam) return -1;
    if (latstab_zoh(n, A, dp[ST_DT], Ad, Gam) != 0) { free(Gam); return -1; }
    ab(n, n, 8, Gam, E, Ed);
    ax(n, n, Gam, D, Dd);
    ax(n, n, Gam, Cphi, Cdp);
    ax(n, n, Gam, Ckap, Cdk);
    free(Gam);
    if (caps) {
        /* free step of the held actuation: x1 = Ad x0 + Ed W0 + Dd + Cd_phi bank */
        double x1[16], bank = dp[ST_BANK], roll = dp[ST_ROLL], lam = dp[ST_LAMBDA];
        for (int k = 0; k < n; ++k) {
            double acc = Dd[k] + Cdp[k] * bank;
            for (int j = 0; j < n; ++j) acc += AT(Ad, n, k, j) * x0[j];
            for (int j = 0; j < 8; ++j) acc += AT(Ed, 8, k, j) * W0[j];
            x1[k] = acc;
        }
        double sig[2] = {lam / (1 - lam), -lam};
        for (int i = 0; i < 4; ++i) {
            double a1 = slip_angle(dp, i, u, x1[col_v], x1[col_r], W0[2 * i + 1]);
            double f1 = wheel_load(dp, i, roll * x1[col_phi], roll * x1[col_phid]);
            double pts[2][2] = {{alpha[i], Fz[i]}, {a1, f1}}, best[2];
            for (int side = 0; side < 2; ++side) {
                best[side] = INFINITY;
                for (int k = 0; k < 2; ++k) {
                    double fx, fy, d1, d2;
                    tire_eval(kind, tp, fl, pts[k][0], sig[side], pts[k][1], &fx, &fy, &d1, &d2);
                    double v = Rw * fabs(fx);
                    if (v < best[side]) best[side] = v;
                }
            }
            cap[i] = best[0];
            cap[4 + i] = best[1];
            double ratio = Fy[i] / (dp[ST_MUY] * Fz[i]);
            ratio = ratio < -1 ? -1 : (ratio > 1 ? 1 : ratio);
            cap[8 + i] = Rw * dp[ST_MUX] * Fz[i] * sqrt(1 - ratio * ratio);
        }
    } else {
        for (int i = 0; i < 12; ++i) cap[i] = 0.0;
    }
    size_t total = 2 * nn + 16 * (size_t)n + 4 * (size_t)n + 40;
    for (size_t i = 0; i < total; ++i)
        if (!isfinite(out[i])) return -2;
    return 0;
}

/* ------------------------------------------------------------------------------------------
 * Dual active-set QP solver (Goldfarb and Idnani 1983, in the product form of the numerically
 * stable implementations: J = L^{-T} Q, active normals L^{-1} N = Q [R; 0]):
 *
 *     min 1/2 x'Gx + a'x   s.t.   C_i x >= b_i   (i < m; the rows C_i as gi_rows below)
 *
 * Strictly convex G = L L'.  It starts from the minimizer subject to an initial active set
 * (none, or the caller's, with J, R and multipliers u describing it) and adds the most
 * violated constraint each iteration, dropping one whose multiplier would turn negative;
 * every iterate is dual feasible, so the first primal-feasible one is the optimum.
 * J is column major (column j contiguous), R column major upper triangular.
 * Returns 0 optimal, 1 infeasible, 2 iteration limit, 3 numerically degenerate, 7 past the
 * deadline (seconds of CLOCK_MONOTONIC; <= 0: none), -1 memory.
 * ------------------------------------------------------------------------------------------ */
static void givens_cols(int n, double *restrict a, double *restrict b, double cc, double ss) {
    /* (a, b) <- (cc a + ss b, xny (a + new a) - b): the rotation of the reference implementation */
    double xny = ss / (1.0 + cc);
    for (int k = 0; k < n; ++k) {
        double t1 = a[k], t2 = b[k];
        a[k] = t1 * cc + t2 * ss;
        b[k] = xny * (t1 + a[k]) - t2;
    }
}

static int gi_add(int n, double *J, double *R, double *d, int *iq, double *R_norm) {
    for (int j = n - 1; j >= *iq + 1; --j) {
        double cc = d[j - 1], ss = d[j], h = hypot(cc, ss);
        if (h == 0.0) continue;
        d[j] = 0.0;
        ss /= h; cc /= h;
        if (cc < 0) { cc = -cc; ss = -ss; d[j - 1] = -h; } else d[j - 1] = h;
        givens_cols(n, J + (size_t)(j - 1) * n, J + (size_t)j * n, cc, ss);
    }
    int q = *iq;
    for (int i = 0; i <= q; ++i) R[(size_t)q * n + i] = d[i];
    *iq = q + 1;
    double dq = fabs(d[q]);
    if (dq <= 1e-14 * *R_norm) return 0;          /* the new normal depends on the active ones */
    if (dq > *R_norm) *R_norm = dq;
    return 1;
}

static void gi_drop(int n, double *J, double *R, int *act, double *u, int *iq, int pos) {
    int q = *iq;
    for (int i = pos; i < q - 1; ++i) {
        act[i] = act[i + 1];
        u[i] = u[i + 1];
        memcpy(R + (size_t)i * n, R + (size_t)(i + 1) * n, sizeof(double) * n);
    }
    act[q - 1] = act[q];          /* the constraint being added, if any, moves down with it */
    u[q - 1] = u[q];
    act[q] = -1;
    u[q] = 0.0;
    for (int j = 0; j < q; ++j) R[(size_t)(q - 1) * n + j] = 0.0;
    q -= 1;
    *iq = q;
    for (int j = pos; j < q; ++j) {
        double cc = R[(size_t)j * n + j], ss = R[(size_t)j * n + j + 1], h = hypot(cc, ss);
        if (h == 0.0) continue;
        cc /= h; ss /= h;
        R[(size_t)j * n + j + 1] = 0.0;
        if (cc < 0) { R[(size_t)j * n + j] = -h; cc = -cc; ss = -ss; } else R[(size_t)j * n + j] = h;
        double xny = ss / (1.0 + cc);
        for (int k = j + 1; k < q; ++k) {
            double t1 = R[(size_t)k * n + j], t2 = R[(size_t)k * n + j + 1];
            R[(size_t)k * n + j] = t1 * cc + t2 * ss;
            R[(size_t)k * n + j + 1] = xny * (t1 + R[(size_t)k * n + j]) - t2;
        }
        givens_cols(n, J + (size_t)j * n, J + (size_t)(j + 1) * n, cc, ss);
    }
}

static double now_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* a'b over n entries in four independent sums: the additions overlap instead of each waiting for
 * the one before (a dot product of one chain of n additions is bound by the adder's latency) */
static double dotn(const double *a, const double *b, int n) {
    double s0 = 0.0, s1 = 0.0, s2 = 0.0, s3 = 0.0;
    int k = 0;
    for (; k + 4 <= n; k += 4) {
        s0 += a[k] * b[k];
        s1 += a[k + 1] * b[k + 1];
        s2 += a[k + 2] * b[k + 2];
        s3 += a[k + 3] * b[k + 3];
    }
    for (; k < n; ++k) s0 += a[k] * b[k];
    return (s0 + s1) + (s2 + s3);
}

/* The constraint rows C_i x >= b_i, each kept as sg_i base_i' x_{0:len_i} + x[slack_i]: base_i
 * points into the caller's matrix (no dense copy of C), len_i ends its last nonzero (the
 * condensed rows are block lower triangular), slack_i is -1 or a coordinate with coefficient 1.
 * The two sides of a bounded row share base and len and follow each other, so a row's product
 * is formed once for both. */
typedef struct {
    const double **base;
    const double *sg, *b, *tol;
    const int *len, *slack;
} gi_rows;

static double row_dot(const gi_rows *C, int i, const double *x) {
    double v = C->base[i] ? C->sg[i] * dotn(C->base[i], x, C->len[i]) : 0.0;
    return C->slack[i] >= 0 ? v + x[C->slack[i]] : v;
}

/* z = sum over columns j >= j0 of J's column j times d[j] (J column major, n x n) */
static void axpy_cols(int n, int j0, const double *restrict J, const double *restrict d, double *restrict z) {
    memset(z, 0, sizeof(double) * n);
    for (int j = j0; j < n; ++j) {
        const double *restrict Jj = J + (size_t)j * n;
        double dj = d[j];
        for (int k = 0; k < n; ++k) z[k] += Jj[k] * dj;
    }
}

static int gi_solve(int n, int m, const gi_rows *C, double *J, double *R, int *act, double *u, int *iq_io,
                    double *x, int max_iter, int *iters, double deadline) {
    int iq = *iq_io, status = 2, it = 0;
    const double *b = C->b, *tol = C->tol;
    double *d = malloc(sizeof(double) * (3 * (size_t)n + 2 * (size_t)m + 1));
    char *on = calloc((size_t)m + 1, 1);
    if (!d || !on) { free(d); free(on); return -1; }
    double *z = d + n, *r = z + n, *s = r + n + 1, *itol = s + m;
    double R_norm = 1.0;
    for (int i = 0; i < m; ++i) itol[i] = 1.0 / tol[i];     /* the selection multiplies: no division per row */
    for (int k = 0; k < iq; ++k) {
        on[act[k]] = 1;
        if (fabs(R[(size_t)k * n + k]) > R_norm) R_norm = fabs(R[(size_t)k * n + k]);
    }
    for (it = 0; it < max_iter; ++it) {
        if (deadline > 0 && now_s() > deadline) { status = 7; break; }
        /* step 1: the most violated constraint, relative to its tolerance */
        int ip = -1;
        double worst = 1.0;
        const double *last = NULL;       /* a base's length is its row's: the base decides */
        double last_dot = 0.0;
        for (int i = 0; i < m; ++i) {
            if (on[i]) continue;
            double si = 0.0;
            const double *bi = C->base[i];
            if (bi) {
                if (bi != last) {
                    last = bi;
                    last_dot = dotn(bi, x, C->len[i]);
                }
                si = C->sg[i] * last_dot;
            }
            if (C->slack[i] >= 0) si += x[C->slack[i]];
            si -= b[i];
            s[i] = si;
            if (si < 0.0 && -si * itol[i] > worst) { worst = -si * itol[i]; ip = i; }
        }
        if (ip < 0) { status = 0; break; }
        const double *nb = C->base[ip];
        double nsg = C->sg[ip];
        int nlen = C->len[ip], nsl = C->slack[ip];
        act[iq] = ip;
        u[iq] = 0.0;
        double sp = s[ip];
        for (;;) {
            /* step 2: primal direction z = J2 J2' n+, dual direction r = R^{-1} J1' n+ */
            double dd = 0.0, dd2 = 0.0;
            for (int j = 0; j < n; ++j) {
                const double *Jj = J + (size_t)j * n;
                double acc = nb ? nsg * dotn(Jj, nb, nlen) : 0.0;
                if (nsl >= 0) acc += Jj[nsl];
                d[j] = acc;
                dd += acc * acc;
                if (j >= iq) dd2 += acc * acc;
            }
            axpy_cols(n, iq, J, d, z);
            for (int i = iq - 1; i >= 0; --i) {
                double acc = d[i];
                for (int j = i + 1; j < iq; ++j) acc -= R[(size_t)j * n + i] * r[j];
                r[i] = acc / R[(size_t)i * n + i];
            }
            double t1 = INFINITY, t2 = INFINITY;
            int pos = -1;
            for (int k = 0; k < iq; ++k)
                if (r[k] > 0.0 && u[k] / r[k] < t1) { t1 = u[k] / r[k]; pos = k; }
            if (dd2 > 1e-24 * dd) {
                double zn = row_dot(C, ip, z);
                if (zn > 0.0) t2 = -sp / zn;
            }
            double t = t1 < t2 ? t1 : t2;
            if (!isfinite(t)) { status = 1; goto done; }      /* no step restores the constraint */
            if (!isfinite(t2)) {                               /* dual step only */
                for (int k = 0; k < iq; ++k) u[k] -= t * r[k];
                u[iq] += t;
                on[act[pos]] = 0;
                gi_drop(n, J, R, act, u, &iq, pos);
                continue;
            }
            for (int k = 0; k < n; ++k) x[k] += t * z[k];
            for (int k = 0; k < iq; ++k) u[k] -= t * r[k];
            u[iq] += t;
            if (t2 <= t1) {                                    /* full step: ip joins */
                if (!gi_add(n, J, R, d, &iq, &R_norm)) { status = 3; goto done; }
                on[ip] = 1;
                break;
            }
            on[act[pos]] = 0;                                  /* partial step: a blocking one leaves */
            gi_drop(n, J, R, act, u, &iq, pos);
            sp = row_dot(C, ip, x) - b[ip];
        }
    }
done:
    *iters = it;
    *iq_io = iq;
    free(d);
    free(on);
    return status;
}

/* The full exact-penalty QP's KKT conditions at (z, y) (OSQP's rows and signs): stationarity
 * relative to the gradient's scale (info[1], at most 1e-8), each row's violation relative to its
 * tolerance rtol x its scale (info[2], at most 10), and every multiplier on its row's side.
 * Returns 0 when they hold, 6 when not (-1 out of memory): latstab_mpc_dual returns no point that fails it. */
int latstab_kkt_check(int nu, int nc, double rtol, const double *Hvv, const double *g, const double *Hss,
                      const double *Tv, const double *HSu, const double *lo, const double *hi,
                      const double *z, const double *y, double *info) {
    const double *rho = g + nu, *h_hi = hi + nu, *h_lo = lo + nu + nc;
    const double *v = z, *s = z + nu, *yup = y + nu, *ylo = y + nu + nc, *ys = y + nu + 2 * nc;
    double scale = 1.0, stat = 0.0, viol = 0.0;
    for (int i = 0; i < nu + nc; ++i) scale = fmax(scale, fabs(g[i]));
    /* A'y of the input and state rows, a row at a time (most multipliers are zero) */
    double *aty = calloc((size_t)nu + 1, sizeof(double));
    if (!aty) return -1;
    for (int k = 0; k < nu; ++k)
        if (y[k] != 0.0)
            for (int i = 0; i < nu; ++i) aty[i] += Tv[(size_t)k * nu + i] * y[k];
    for (int j = 0; j < nc; ++j) {
        double w = yup[j] + ylo[j];
        if (w != 0.0)
            for (int i = 0; i < nu; ++i) aty[i] += HSu[(size_t)j * nu + i] * w;
    }
    for (int i = 0; i < nu; ++i) {
        double hv = dotn(Hvv + (size_t)i * nu, v, nu);
        scale = fmax(scale, fabs(hv));
        stat = fmax(stat, fabs(hv + g[i] + aty[i]));
    }
    free(aty);
    for (int j = 0; j < nc; ++j)
        stat = fmax(stat, fabs(Hss[j] * s[j] + rho[j] - yup[j] + ylo[j] + ys[j]));
    for (int i = 0; i < nu; ++i) {
        double tv = dotn(Tv + (size_t)i * nu, v, nu);
        double scl = rtol * fmax(1.0, fmax(fabs(isfinite(lo[i]) ? lo[i] : 0.0), fabs(isfinite(hi[i]) ? hi[i] : 0.0)));
        viol = fmax(viol, fmax(lo[i] - tv, tv - hi[i]) / scl);
        if ((y[i] > 0 && hi[i] - tv > 10 * scl) || (y[i] < 0 && tv - lo[i] > 10 * scl)) viol = fmax(viol, 1e3);
    }
    for (int j = 0; j < nc; ++j) {
        double hv = dotn(HSu + (size_t)j * nu, v, nu);
        double scl = rtol * fmax(fabs(h_hi[j] - h_lo[j]), 1e-12);
        viol = fmax(viol, fmax(hv - s[j] - h_hi[j], h_lo[j] - hv - s[j]) / scl);
        viol = fmax(viol, -s[j] / scl);
        if (yup[j] < 0 || ylo[j] > 0 || ys[j] > 0) viol = fmax(viol, 1e3);
    }
    stat /= scale;
    info[1] = stat;
    info[2] = viol;
    return (!(stat <= 1e-8) || !(viol <= 10.0)) ? 6 : 0;
}

/* ------------------------------------------------------------------------------------------
 * The condensed MPC QP of realtime/qp.py by the dual active-set method.
 *
 * hard (soft = 0): decisions v, the state rows as constraints (no slack).  Its optimum is the
 *   exact-penalty QP's with zero slack when every state-row multiplier is below that row's
 *   price rho (checked with the margin; else 5).
 * soft (soft = 1): decisions [v, s], the full exact-penalty QP.  It starts with every s >= 0
 *   active (multipliers rho, J and R known in closed form), so the slack-free minimizer is the
 *   first iterate; needs Hss > 0 (else 4).
 * In:  L (nu x nu, lower triangle, row major: Hvv = L L'), Hvv, g (nu + nc), Hss (nc), Tv (nu x nu),
 *      HSu (nc x nu), lo, hi (nu + 3 nc: the OSQP rows [inputs, upper, lower, s >= 0]).
 * Out: z (nu + nc), y (nu + 3 nc, OSQP's signs: P z + q + A'y = 0), info: iterations, stationarity
 *      residual / scale, worst row violation / tolerance, active rows.
 * time_limit: seconds (<= 0: none).  Returns gi_solve's codes, 4, 5, or 6 when the KKT check of
 * the full QP fails.
 * ------------------------------------------------------------------------------------------ */
int latstab_mpc_dual(int nu, int nc, int soft, int max_iter, double margin, double rtol, double time_limit,
                     const double *L, const double *Hvv, const double *g, const double *Hss,
                     const double *Tv, const double *HSu, const double *lo, const double *hi,
                     double *z, double *y, double *info) {
    double deadline = time_limit > 0 ? now_s() + time_limit : 0.0;
    int n = soft ? nu + nc : nu;
    int mmax = 2 * nu + 3 * nc;
    const double *rho = g + nu, *h_hi = hi + nu, *h_lo = lo + nu + nc;
    if (soft)
        for (int j = 0; j < nc; ++j)
            if (!(Hss[j] > 0.0)) return 4;
    size_t nn = (size_t)n * n;
    double *work = calloc(mmax * 3 + 2 * nn + 2 * (size_t)n + (size_t)nu * nu + mmax, sizeof(double));
    int *kind = malloc(sizeof(int) * (5 * (size_t)mmax + n + 1 + nu + nc));
    const double **base = malloc(sizeof(double *) * (size_t)mmax);
    if (!work || !kind || !base) { free(work); free(kind); free(base); return -1; }
    double *b = work, *tol = b + mmax, *u = tol + mmax, *J = u + mmax, *R = J + nn;
    double *x = R + nn, *w = x + n, *Li = w + n, *sg = Li + (size_t)nu * nu;
    int *row = kind + mmax, *act = row + mmax, *len = act + n + 1 + mmax, *slack = len + mmax;
    int *len_tv = slack + mmax, *len_hs = len_tv + nu;
    /* kind: 0 input low, 1 input up, 2 state low, 3 state up, 4 s >= 0 */
    for (int i = 0; i < nu; ++i) {                /* each row's last nonzero */
        int l = nu;
        while (l > 0 && Tv[(size_t)i * nu + l - 1] == 0.0) --l;
        len_tv[i] = l;
    }
    for (int j = 0; j < nc; ++j) {
        int l = nu;
        while (l > 0 && HSu[(size_t)j * nu + l - 1] == 0.0) --l;
        len_hs[j] = l;
    }
    int m = 0;
    for (int i = 0; i < nu; ++i) {
        double scale = fmax(1.0, fmax(fabs(isfinite(lo[i]) ? lo[i] : 0.0), fabs(isfinite(hi[i]) ? hi[i] : 0.0)));
        for (int side = 0; side < 2; ++side) {
            double bound = side ? hi[i] : lo[i];
            if (!isfinite(bound)) continue;
            double sgn = side ? -1.0 : 1.0;
            base[m] = Tv + (size_t)i * nu; sg[m] = sgn; len[m] = len_tv[i]; slack[m] = -1;
            b[m] = sgn * bound; tol[m] = rtol * scale; kind[m] = side; row[m] = i; ++m;
        }
    }
    for (int j = 0; j < nc; ++j) {
        double band = fmax(fabs(h_hi[j] - h_lo[j]), 1e-12);
        if (!isfinite(band)) band = fmax(fabs(isfinite(h_hi[j]) ? h_hi[j] : 0.0), fabs(isfinite(h_lo[j]) ? h_lo[j] : 0.0));
        band = fmax(band, 1e-12);
        for (int side = 0; side < 2; ++side) {
            double bound = side ? h_hi[j] : h_lo[j];
            if (!isfinite(bound)) continue;
            double sgn = side ? -1.0 : 1.0;
            base[m] = HSu + (size_t)j * nu; sg[m] = sgn; len[m] = len_hs[j]; slack[m] = soft ? nu + j : -1;
            b[m] = sgn * bound; tol[m] = rtol * band; kind[m] = 2 + side; row[m] = j; ++m;
        }
    }
    int iq = 0;
    if (soft)
        for (int j = 0; j < nc; ++j) {
            base[m] = NULL; sg[m] = 1.0; len[m] = 0; slack[m] = nu + j;
            b[m] = 0.0; tol[m] = rtol * fmax(fabs(h_hi[j] - h_lo[j]), 1e-12); kind[m] = 4; row[m] = j;
            act[iq] = m; u[iq] = rho[j];
            ++m; ++iq;
        }
    /* Li = L^{-1} (lower), by forward substitution a row at a time: row i less L[i][k] times row
     * k for k < i (each entry's subtractions in the same order as column by column, so the same
     * numbers; the row updates are independent, where one column's are a chain) */
    for (int i = 0; i < nu; ++i) {
        double *Lii = Li + (size_t)i * nu;
        for (int c = 0; c < nu; ++c) Lii[c] = (c == i) ? 1.0 : 0.0;
        for (int k = 0; k < i; ++k) {
            double lik = L[(size_t)i * nu + k];
            const double *Lik = Li + (size_t)k * nu;
            for (int c = 0; c <= k; ++c) Lii[c] -= lik * Lik[c];
        }
        double dii = L[(size_t)i * nu + i];
        for (int c = 0; c <= i; ++c) Lii[c] /= dii;
    }
    /* J = L^{-T} (permuted for soft: the slack columns first), R, and the first iterate */
    int off = soft ? nc : 0;
    for (int j = 0; j < nu; ++j) {
        double *Jj = J + (size_t)(off + j) * n;
        for (int k = 0; k <= j; ++k) Jj[k] = Li[(size_t)j * nu + k];
    }
    if (soft)
        for (int j = 0; j < nc; ++j) {
            J[(size_t)j * n + nu + j] = 1.0 / sqrt(Hss[j]);
            R[(size_t)j * n + j] = 1.0 / sqrt(Hss[j]);
        }
    /* v = -Hvv^{-1} g_v = -L^{-T} L^{-1} g_v */
    for (int i = 0; i < nu; ++i) {
        double acc = 0.0;
        for (int k = 0; k <= i; ++k) acc += Li[(size_t)i * nu + k] * g[k];
        w[i] = acc;
    }
    for (int k = 0; k < nu; ++k) {
        double acc = 0.0;
        for (int i = k; i < nu; ++i) acc += Li[(size_t)i * nu + k] * w[i];
        x[k] = -acc;
    }
    int iters = 0;
    gi_rows rows = {base, sg, b, tol, len, slack};
    int status = gi_solve(n, m, &rows, J, R, act, u, &iq, x, max_iter, &iters, deadline);
    info[0] = iters;
    info[3] = iq;
    memset(z, 0, sizeof(double) * (nu + nc));
    memcpy(z, x, sizeof(double) * n);
    memset(y, 0, sizeof(double) * (nu + 3 * nc));
    if (status == 0) {
        double *yup = y + nu, *ylo = y + nu + nc, *ys = y + nu + 2 * nc;
        for (int k = 0; k < iq; ++k) {
            int i = act[k], r_ = row[i];
            double uk = u[k];
            switch (kind[i]) {
                case 0: y[r_] -= uk; break;
                case 1: y[r_] += uk; break;
                case 2: ylo[r_] -= uk; break;
                case 3: yup[r_] += uk; break;
                default: ys[r_] -= uk; break;
            }
        }
        if (!soft) {
            for (int j = 0; j < nc; ++j) {
                double price = fabs(yup[j]) + fabs(ylo[j]);
                if (price > (1.0 - margin) * rho[j]) status = 5;
                ys[j] = price - rho[j];
            }
        }
    }
    if (status == 0)
        status = latstab_kkt_check(nu, nc, rtol, Hvv, g, Hss, Tv, HSu, lo, hi, z, y, info);
    free(work);
    free(kind);
    free(base);
    return status;
}

/* ------------------------------------------------------------------------------------------
 * The unconstrained optimum of the condensed QP and whether it meets every row.
 *
 * L = chol(Hvv) (lower, row major, zeros above), v = -Hvv^{-1} g_v, u = Tv v + t and the
 * objective 1/2 v'Hvv v + g_v'v + constant.  Returns 0 when v meets every input and state row
 * (it is then the QP's optimum, with zero slack and multipliers), 1 when a row is violated,
 * -1 when Hvv is not positive definite or a result is not finite.
 * ------------------------------------------------------------------------------------------ */
/* L (n x n, row major, lower, zeros above) = chol(A); -1 when A is not positive definite */
static int chol_factor(int n, const double *A, double *L) {
    for (int i = 0; i < n; ++i) {
        for (int j = 0; j <= i; ++j) {
            double acc = A[(size_t)i * n + j];
            for (int k = 0; k < j; ++k) acc -= L[(size_t)i * n + k] * L[(size_t)j * n + k];
            if (i == j) {
                if (!(acc > 0.0) || !isfinite(acc)) return -1;
                L[(size_t)i * n + i] = sqrt(acc);
            } else {
                L[(size_t)i * n + j] = acc / L[(size_t)j * n + j];
            }
        }
        for (int j = i + 1; j < n; ++j) L[(size_t)i * n + j] = 0.0;
    }
    return 0;
}

/* B (n x ncols, row major) <- (L L')^{-1} B for the lower factor L of chol_factor */
static void chol_solve(int n, const double *L, double *B, int ncols) {
    for (int c = 0; c < ncols; ++c) {
        for (int i = 0; i < n; ++i) {          /* L w = b */
            double acc = B[(size_t)i * ncols + c];
            for (int k = 0; k < i; ++k) acc -= L[(size_t)i * n + k] * B[(size_t)k * ncols + c];
            B[(size_t)i * ncols + c] = acc / L[(size_t)i * n + i];
        }
        for (int i = n - 1; i >= 0; --i) {     /* L' x = w */
            double acc = B[(size_t)i * ncols + c];
            for (int k = i + 1; k < n; ++k) acc -= L[(size_t)k * n + i] * B[(size_t)k * ncols + c];
            B[(size_t)i * ncols + c] = acc / L[(size_t)i * n + i];
        }
    }
}

typedef void (*potrf_fn)(char *uplo, int *n, double *a, int *lda, int *info);

/* L (row major, lower, zeros above) = chol(Hvv) by LAPACK's blocked Cholesky when the caller passes
 * it (scipy's: column-major 'U' of the row-major copy leaves L in the row-major lower triangle),
 * else by chol_factor; -1 when Hvv is not positive definite */
static int hvv_factor(int nu, const double *Hvv, double *L, void *potrf) {
    if (!potrf) return chol_factor(nu, Hvv, L);
    char uplo = 'U';
    int n_ = nu, info = 0;
    memcpy(L, Hvv, sizeof(double) * (size_t)nu * nu);
    ((potrf_fn)potrf)(&uplo, &n_, L, &n_, &info);
    if (info != 0) return -1;
    for (int i = 0; i < nu; ++i)
        for (int j = i + 1; j < nu; ++j) L[(size_t)i * nu + j] = 0.0;
    return 0;
}

int latstab_unconstrained(int nu, int nc, const double *Hvv, const double *g, const double *Tv,
                          const double *HSu, const double *lo, const double *hi, const double *free_u,
                          double constant, double *L, double *v, double *u, double *obj, void *potrf) {
    if (hvv_factor(nu, Hvv, L, potrf) != 0) return -1;
    for (int i = 0; i < nu; ++i) v[i] = -g[i];
    chol_solve(nu, L, v, 1);                    /* v = -Hvv^{-1} g */
    double f = constant;
    for (int i = 0; i < nu; ++i) f += v[i] * (0.5 * dotn(Hvv + (size_t)i * nu, v, nu) + g[i]);
    *obj = f;
    if (!isfinite(f)) return -1;
    int feasible = 1;
    for (int i = 0; i < nu; ++i) {
        double acc = dotn(Tv + (size_t)i * nu, v, i + 1);       /* Tv is block lower triangular */
        u[i] = acc + free_u[i];
        if (acc < lo[i] || acc > hi[i]) feasible = 0;
    }
    for (int j = 0; j < nc && feasible; ++j) {
        double acc = dotn(HSu + (size_t)j * nu, v, nu);
        if (acc > hi[nu + j] || acc < lo[nu + nc + j]) feasible = 0;
    }
    return feasible ? 0 : 1;
}

/* Plan states of decisions U: X_0 = x0, X_{k+1} = A_k X_k + B_k U_k + aff_k (k < N).
 * A is N blocks n x n (or one block when ltv == 0), B likewise n x m, aff N x n, U N x m,
 * X (N+1) x n.  The same recursion as MPCProblem.simulate, in one call. */
int latstab_rollout(int N, int n, int m, int ltv, const double *A, const double *B, const double *aff,
                    const double *x0, const double *U, double *X) {
    size_t nn = (size_t)n * n, nm = (size_t)n * m;
    memcpy(X, x0, sizeof(double) * n);
    for (int k = 0; k < N; ++k) {
        const double *Ak = A + (ltv ? k * nn : 0), *Bk = B + (ltv ? k * nm : 0);
        const double *xk = X + (size_t)k * n, *uk = U + (size_t)k * m;
        double *xn = X + (size_t)(k + 1) * n;
        for (int i = 0; i < n; ++i) {
            double acc = aff[(size_t)k * n + i];
            for (int j = 0; j < n; ++j) acc += Ak[(size_t)i * n + j] * xk[j];
            for (int j = 0; j < m; ++j) acc += Bk[(size_t)i * m + j] * uk[j];
            xn[i] = acc;
        }
    }
    return 0;
}

/* The unconstrained LQ optimum of a step's problem by a backward Riccati recursion, without
 * condensing: minimize sum_{k=1}^{N-1} e_k' Q e_k + e_N' P e_N + sum_{k<N} u_k' R u_k, e_k = x_k - xref_k,
 * subject to x_{k+1} = A_k x_k + B_k u_k + aff_k from x_0 = x0 (the objective MPCProblem.cost sums,
 * without slack).  With V_{k+1}(x) = x' S x + 2 q' x + const (S_N = P, q_N = -P xref_N):
 *   M = R + B'SB,  [K k] = M^{-1} [B'SA, B'(S aff + q)],  u = -K x - k,
 *   Acl = A - B K, d = aff - B k,
 *   S <- K'RK + Acl' S Acl (+ Q),  q <- K'R k + Acl'(S d + q) (- Q xref_k)   for stage k >= 1.
 * Then the forward pass gives U (N x m) and X ((N+1) x n), and obj the direct sum.  Costs
 * O(N (n + m)^3) against condensing's O(N^2) and the condensed Cholesky's O(N^3 m^3).
 * Layout as latstab_rollout (ltv == 0: one block of A, B); xref N x n (stages 1..N).
 * Returns 0 when U meets every input bound and X_1..X_N every state row (hlb <= H x <= hub),
 * so that with zero slack it is the exact-penalty QP's optimum; 1 when a row is violated; -1 when
 * an M is not positive definite, a result is not finite, or out of memory. */
int latstab_lq_unconstrained(int N, int n, int m, int c, int ltv, const double *A, const double *B,
                             const double *aff, const double *x0, const double *xref, const double *Q,
                             const double *P, const double *R, const double *H, const double *hlb,
                             const double *hub, const double *ulb, const double *uub,
                             double *U, double *X, double *obj) {
    size_t nn = (size_t)n * n, nm = (size_t)n * m, w1 = (size_t)m * (n + 1);
    double *buf = malloc(sizeof(double) * ((size_t)N * w1 + 4 * nn + 2 * nm + 2 * (size_t)m * m + 4 * (size_t)n
                                           + 2 * (size_t)m + 8));
    if (!buf) return -1;
    double *KK = buf;                     /* N blocks m x (n + 1): [K_k | k_k] */
    double *S = KK + (size_t)N * w1, *Sn = S + nn, *Acl = Sn + nn, *SAcl = Acl + nn;
    double *SB = SAcl + nn, *KR = SB + nm, *M = KR + nm;
    double *q = M + (size_t)m * m, *d = q + n, *t = d + n, *qn = t + n;
    double *Rk = qn + n, *kk = Rk + m, *Lm = kk + m;          /* Lm: m x m factor of M */
    int rc = 0;
    memcpy(S, P, sizeof(double) * nn);
    ax(n, n, P, xref + (size_t)(N - 1) * n, q);
    for (int i = 0; i < n; ++i) q[i] = -q[i];
    for (int k = N - 1; k >= 0 && rc == 0; --k) {
        const double *Ak = A + (ltv ? k * nn : 0), *Bk = B + (ltv ? k * nm : 0), *ck = aff + (size_t)k * n;
        double *Kb = KK + (size_t)k * w1;                /* m x (n + 1) */
        ab(n, n, m, S, Bk, SB);                          /* S B */
        atb(n, m, m, Bk, SB, M, 0);                      /* B' S B */
        for (size_t i = 0; i < (size_t)m * m; ++i) M[i] += R[i];
        ab(n, n, 1, S, ck, t);                           /* S c + q */
        for (int i = 0; i < n; ++i) t[i] += q[i];
        for (int i = 0; i < m; ++i) {                    /* [B'SA | B'(Sc + q)] */
            for (int j = 0; j < n; ++j) {
                double acc = 0.0;
                for (int l = 0; l < n; ++l) acc += SB[l * m + i] * Ak[(size_t)l * n + j];
                Kb[i * (n + 1) + j] = acc;
            }
            double acc = 0.0;
            for (int l = 0; l < n; ++l) acc += Bk[(size_t)l * m + i] * t[l];
            Kb[i * (n + 1) + n] = acc;
        }
        if (chol_factor(m, M, Lm) != 0) { rc = -1; break; }
        chol_solve(m, Lm, Kb, n + 1);
        /* Acl = A - B K, d = c - B k */
        for (int i = 0; i < n; ++i) {
            for (int j = 0; j < n; ++j) {
                double acc = Ak[(size_t)i * n + j];
                for (int l = 0; l < m; ++l) acc -= Bk[(size_t)i * m + l] * Kb[l * (n + 1) + j];
                Acl[i * n + j] = acc;
            }
            double acc = ck[i];
            for (int l = 0; l < m; ++l) acc -= Bk[(size_t)i * m + l] * Kb[l * (n + 1) + n];
            d[i] = acc;
        }
        if (k == 0) break;                               /* x_0 is given: S_0, q_0 are not needed */
        /* K'R (n x m), R k (m) */
        for (int l = 0; l < m; ++l) kk[l] = Kb[l * (n + 1) + n];
        ax(m, m, R, kk, Rk);
        for (int i = 0; i < n; ++i)
            for (int j = 0; j < m; ++j) {
                double acc = 0.0;
                for (int l = 0; l < m; ++l) acc += Kb[l * (n + 1) + i] * R[l * m + j];
                KR[i * m + j] = acc;
            }
        /* Sn = K'RK + Acl' S Acl + Q, symmetrized */
        ab(n, n, n, S, Acl, SAcl);
        atb(n, n, n, Acl, SAcl, Sn, 0);
        for (int i = 0; i < n; ++i)
            for (int j = 0; j < n; ++j) {
                double acc = 0.0;
                for (int l = 0; l < m; ++l) acc += KR[i * m + l] * Kb[l * (n + 1) + j];
                Sn[i * n + j] += acc + Q[i * n + j];
            }
        for (int i = 0; i < n; ++i)
            for (int j = 0; j < i; ++j) {
                double s = 0.5 * (Sn[i * n + j] + Sn[j * n + i]);
                Sn[i * n + j] = Sn[j * n + i] = s;
            }
        /* qn = K'R k + Acl'(S d + q) - Q xref_k (x_k's reference is row k - 1) */
        ab(n, n, 1, S, d, t);
        for (int i = 0; i < n; ++i) t[i] += q[i];
        atb(n, n, 1, Acl, t, qn, 0);
        ax(n, n, Q, xref + (size_t)(k - 1) * n, t);
        for (int i = 0; i < n; ++i) {
            double acc = qn[i] - t[i];
            for (int l = 0; l < m; ++l) acc += Kb[l * (n + 1) + i] * Rk[l];
            q[i] = acc;
        }
        memcpy(S, Sn, sizeof(double) * nn);
    }
    if (rc == 0) {
        /* forward: u_k = -K_k x_k - k_k, x_{k+1} = A x_k + B u_k + c_k; cost and rows on the way */
        double J = 0.0;
        int feasible = 1;
        memcpy(X, x0, sizeof(double) * n);
        for (int k = 0; k < N; ++k) {
            const double *Ak = A + (ltv ? k * nn : 0), *Bk = B + (ltv ? k * nm : 0), *Kb = KK + (size_t)k * w1;
            const double *xk = X + (size_t)k * n;
            double *uk = U + (size_t)k * m, *xn = X + (size_t)(k + 1) * n;
            for (int i = 0; i < m; ++i) {
                double acc = -Kb[i * (n + 1) + n];
                for (int j = 0; j < n; ++j) acc -= Kb[i * (n + 1) + j] * xk[j];
                uk[i] = acc;
                if (acc < ulb[i] || acc > uub[i]) feasible = 0;
            }
            ax(m, m, R, uk, Rk);
            for (int i = 0; i < m; ++i) J += uk[i] * Rk[i];
            for (int i = 0; i < n; ++i) {
                double acc = aff[(size_t)k * n + i];
                for (int j = 0; j < n; ++j) acc += Ak[(size_t)i * n + j] * xk[j];
                for (int j = 0; j < m; ++j) acc += Bk[(size_t)i * m + j] * uk[j];
                xn[i] = acc;
            }
            for (int i = 0; i < n; ++i) t[i] = xn[i] - xref[(size_t)k * n + i];
            ax(n, n, k == N - 1 ? P : Q, t, d);
            for (int i = 0; i < n; ++i) J += t[i] * d[i];
            for (int r = 0; r < c; ++r) {
                double h = 0.0;
                for (int j = 0; j < n; ++j) h += H[(size_t)r * n + j] * xn[j];
                if (h > hub[r] || h < hlb[r]) feasible = 0;
            }
        }
        *obj = J;
        if (!isfinite(J)) rc = -1;
        else rc = feasible ? 0 : 1;
    }
    free(buf);
    return rc;
}

/* ------------------------------------------------------------------------------------------
 * One control step of a time-invariant problem in one call (realtime/fused.py): the first
 * stage's model (latstab_stage), the horizon's B and affine terms, the decision bounds about W0
 * (torque caps and friction circle), then the exact phases of realtime/chain.py in its order:
 * the unconstrained optimum by Riccati (lq_first) or, condensed (latstab_condense_lti), the
 * unconstrained optimum and the dual active set (slack-free, then the full QP when that is
 * infeasible or priced above rho), and the plan's states.
 *
 * ptrs: io, the stage's iopt, the model structure's Astruct, BL, T_fixed, E_direct, C_phi, C_kappa,
 *      cst, and LAPACK's dpotrf (or NULL).
 * io:  N, n, m, c, ntq, dual budget, caps (x0 to the stage), friction circle, the plant state's
 *      size np, then the torque decisions' rows (ntq) and wheels (ntq), and each model state's index
 *      in the plant state (n).
 * cst (read-only, packed once): K (m x n), Q, P (n x n), R (m x m), H (c x n), hlb, hub, rho (c),
 *      Hss (N c), lo_abs, hi_abs (m), TG (8 x m), the plant state's limits (np), W0's limits with
 *      their tolerance (8, 8), each model state's sign and y_ref and psi_ref masks (n, n, n), the
 *      decisions' actuator matrix G (8 x m) and the actuators' limits (8, 8).
 * stp: the stage's dp (ST_SIZE), xref (N x n), kappa (N), W0 (8), bank, W_dec (m), the plant state
 *      (np), y_ref, psi_ref.
 * out: the stage's outputs (2 nn + 20 n + 40), B (n x m), aff (N x n), lo, hi (m), U (N x m),
 *      X ((N+1) x n), z (nu + nc), y (nu + 3 nc), info (16), x0 (n), the slack (nc, >= 0), its
 *      largest value per constraint (c), the first increment in actuator order and the command
 *      W0 + it within the actuators' limits (8, 8).
 * qpb: L (nu x nu), Hvv (nu x nu), g (nu + nc), Tv (nu x nu), HSu (nc x nu), e (N n), t (N m),
 *      constant, lo, hi (nu + 3 nc each): the condensed QP (OSQP's rows), written only when
 *      the Riccati shortcut did not answer.
 * info: phase (1 Riccati, 2 unconstrained, 3 dual), iterations, objective, the dual's attempts
 *      (code, iterations) x 2 (code -9: not tried), stationarity and violation of the KKT check,
 *      whether U and X are finite [8], the largest slack [9], seconds of stage + assembly, condensing,
 *      solving [12-14]; [15] whether the condensed QP was built.
 * Returns 0 when a phase answered; 10 the stage failed (not finite), 11 empty decision bounds,
 * 12 Hvv not positive definite, 13 the dual did not answer, 14 a measured input is not finite or
 * beyond its limit (the reference's shape and finiteness are the caller's) (the caller's checks then say which, as realtime/fused.py does), -1 memory.  The caller then takes
 * the step through the chain of separate calls, which reports each case as it does.
 * ------------------------------------------------------------------------------------------ */
int latstab_step(int lq_first, int needs_slack, double margin, void *const *ptrs, const double *stp_all,
                 double *out, double *qpb) {
    double t0 = now_s();
    const int *io = ptrs[0], *iopt = ptrs[1];
    const double *Astruct = ptrs[2], *BL = ptrs[3], *Tfix = ptrs[4], *Edir = ptrs[5], *Cphi_s = ptrs[6];
    const double *Ckap_s = ptrs[7], *cst = ptrs[8];
    void *potrf = ptrs[9];
    const double *dp = stp_all, *stp = stp_all + ST_SIZE;
    int N = io[0], n = io[1], m = io[2], c = io[3], ntq = io[4], budget = io[5], caps = io[6], fric = io[7];
    int np_ = io[8];
    const int *tq = io + 9, *tw = io + 9 + ntq, *sidx = io + 9 + 2 * ntq;
    int nu = N * m, nc = N * c;
    size_t nn = (size_t)n * n;
    const double *K = cst, *Q = K + (size_t)m * n, *P = Q + nn, *R = P + nn, *H = R + (size_t)m * m;
    const double *hlb = H + (size_t)c * n, *hub = hlb + c, *rho = hub + c, *Hss = rho + c;
    const double *lo_abs = Hss + nc, *hi_abs = lo_abs + m, *TG = hi_abs + m, *xlim = TG + 8 * m;
    const double *wlo = xlim + np_, *whi = wlo + 8, *ssign = whi + 8, *my = ssign + n, *mpsi = my + n;
    const double *Gm = mpsi + n, *alo = Gm + 8 * m, *ahi = alo + 8;
    const double *xref = stp, *kappa = xref + (size_t)N * n, *W0 = kappa + N;
    double bank = W0[8];
    const double *Wdec = W0 + 9, *xp = Wdec + m;
    /* the inputs, as vehicle.problem.check_step_inputs checks them (it names the fault) */
    for (int i = 0; i < np_; ++i)
        if (!(fabs(xp[i]) <= xlim[i])) return 14;
    for (int i = 0; i < 8; ++i)
        if (!(W0[i] >= wlo[i] && W0[i] <= whi[i])) return 14;
    if (!(fabs(bank) < 0.8) || !(fabs(xp[np_]) < 1e7) || !(fabs(xp[np_ + 1]) < 1e4)) return 14;
    for (int k = 0; k < N; ++k)
        if (!(fabs(kappa[k]) <= 1.0)) return 14;
    double *S = out, *Ad = S, *Ed = Ad + nn, *Dd = Ed + 8 * n, *Cdp = Dd + n, *Cdk = Cdp + n;
    double *cap = S + 2 * nn + 20 * (size_t)n + 28;
    double *B = S + 2 * nn + 20 * (size_t)n + 40, *aff = B + (size_t)n * m, *lo = aff + (size_t)N * n, *hi = lo + m;
    double *U = hi + m, *X = U + nu, *z = X + (size_t)(N + 1) * n, *y = z + nu + nc, *info = y + nu + 3 * nc;
    double *x0 = info + 16, *slk = x0 + n, *smax = slk + nc, *inc = smax + c, *cmd = inc + 8;
    for (int i = 0; i < 16; ++i) info[i] = 0.0;
    info[3] = info[5] = -9;
    /* the model state read off the plant state (vehicle.models.model_state) */
    for (int i = 0; i < n; ++i) x0[i] = xp[sidx[i]] * ssign[i] - (my[i] * xp[np_] + mpsi[i] * xp[np_ + 1]);
    if (latstab_stage(iopt, dp, caps ? x0 : NULL, Astruct, BL, Tfix, Edir, Cphi_s, Ckap_s, S) != 0) return 10;
    /* B = Ed TG; aff_k = Ed W0 + Dd + Cd_phi bank + kappa_k Cd_kappa */
    ab(n, 8, m, Ed, TG, B);
    double EW[16];
    ax(n, 8, Ed, W0, EW);
    for (int k = 0; k < N; ++k)
        for (int i = 0; i < n; ++i) aff[(size_t)k * n + i] = EW[i] + Dd[i] + Cdp[i] * bank + kappa[k] * Cdk[i];
    /* the decisions' bounds about W0 */
    for (int i = 0; i < m; ++i) { lo[i] = lo_abs[i] - Wdec[i]; hi[i] = hi_abs[i] - Wdec[i]; }
    for (int r = 0; r < ntq; ++r) {
        int i = tq[r], w = tw[r];
        double q0 = Wdec[i];
        if (fric) {
            lo[i] = fmax(lo[i], -cap[8 + w] - q0);
            hi[i] = fmin(hi[i], cap[8 + w] - q0);
        }
        if (caps) {
            lo[i] = fmax(lo[i], -cap[4 + w] - q0);
            hi[i] = fmin(hi[i], cap[w] - q0);
        }
    }
    for (int i = 0; i < m; ++i)
        if (lo[i] > hi[i]) return 11;
    double t1 = now_s(), t2 = t1;
    info[12] = t1 - t0;
    memset(z, 0, sizeof(double) * (nu + nc));
    memset(y, 0, sizeof(double) * (nu + 3 * nc));
    for (int k = 0; k < N; ++k)
        for (int j = 0; j < c; ++j) y[nu + 2 * nc + k * c + j] = -rho[j];     /* the s >= 0 rows: the prices */
    if (lq_first && !needs_slack) {
        double obj = 0.0;
        int rc = latstab_lq_unconstrained(N, n, m, c, 0, Ad, B, aff, x0, xref, Q, P, R, H, hlb, hub, lo, hi, U, X,
                                          &obj);
        if (rc == 0) {
            for (int k = 0; k < N; ++k)              /* v = u + K x */
                for (int i = 0; i < m; ++i) {
                    double acc = 0.0;
                    for (int j = 0; j < n; ++j) acc += X[(size_t)k * n + j] * K[(size_t)i * n + j];
                    z[k * m + i] = U[k * m + i] + acc;
                }
            info[0] = 1; info[2] = obj;
            goto finish;
        }
    }
    /* the condensed QP */
    double *L = qpb, *Hvv = L + (size_t)nu * nu, *g = Hvv + (size_t)nu * nu, *Tv = g + nu + nc;
    double *HSu = Tv + (size_t)nu * nu, *e = HSu + (size_t)nc * nu, *t = e + (size_t)N * n, *cons = t + nu;
    double *qlo = cons + 1, *qhi = qlo + nu + 3 * nc;
    for (int i = 0; i < nc; ++i) {
        qlo[nu + i] = -INFINITY; qlo[nu + 2 * nc + i] = 0.0;
        qhi[nu + nc + i] = INFINITY; qhi[nu + 2 * nc + i] = INFINITY;
    }
    for (int k = 0; k < N; ++k)
        for (int j = 0; j < c; ++j) g[nu + k * c + j] = rho[j];
    if (latstab_condense_lti(N, n, m, c, Ad, B, K, aff, x0, xref, Q, P, R, H, hlb, hub, lo, hi, Hvv, g, Tv, HSu, e,
                             t, qlo, qhi, qlo + nu + nc, qhi + nu, cons) != 0)
        return -1;
    info[15] = 1;
    t2 = now_s();
    info[13] = t2 - t1;
    double *v = z;
    if (!needs_slack) {
        double obj = 0.0;
        int rc = latstab_unconstrained(nu, nc, Hvv, g, Tv, HSu, qlo, qhi, t, *cons, L, v, U, &obj, potrf);
        if (rc < 0) return 12;
        if (rc == 0) {
            latstab_rollout(N, n, m, 0, Ad, B, aff, x0, U, X);
            for (int i = 0; i < nc; ++i) y[nu + 2 * nc + i] = -g[nu + i];
            info[0] = 2; info[2] = obj;
            goto finish;
        }
    } else if (hvv_factor(nu, Hvv, L, potrf) != 0) {
        return 12;
    }
    double dinfo[4];
    int rc = 13, tries = 0, soft = needs_slack ? 1 : 0;
    for (; soft <= 1; ++soft) {
        rc = latstab_mpc_dual(nu, nc, soft, budget, margin, 1e-9, 0.0, L, Hvv, g, Hss, Tv, HSu, qlo, qhi, z, y,
                              dinfo);
        info[3 + 2 * tries] = rc;
        info[4 + 2 * tries] = dinfo[0];
        info[1] += dinfo[0];
        ++tries;
        if (rc == 0 || soft || (rc != 1 && rc != 5)) break;
    }
    info[14] = now_s() - t2;
    if (rc != 0) return 13;
    info[10] = dinfo[1];
    info[11] = dinfo[2];
    /* u = Tv v + t, the objective of z = [v, s], the plan's states */
    double f = *cons;
    for (int i = 0; i < nu; ++i) {
        U[i] = dotn(Tv + (size_t)i * nu, v, nu) + t[i];
        f += v[i] * (0.5 * dotn(Hvv + (size_t)i * nu, v, nu) + g[i]);
    }
    for (int j = 0; j < nc; ++j) f += z[nu + j] * (0.5 * Hss[j] * z[nu + j] + g[nu + j]);
    info[0] = 3; info[2] = f;
    latstab_rollout(N, n, m, 0, Ad, B, aff, x0, U, X);
finish:
    /* what the controller reads off the plan: finiteness, the slack, the first command */
    {
        int finite = 1;
        for (int i = 0; i < nu && finite; ++i) finite = isfinite(U[i]);
        for (int i = 0; i < (N + 1) * n && finite; ++i) finite = isfinite(X[i]);
        info[8] = finite;
        double top = 0.0;
        for (int j = 0; j < c; ++j) smax[j] = 0.0;
        for (int k = 0; k < N; ++k)
            for (int j = 0; j < c; ++j) {
                double s = z[nu + k * c + j];
                s = s > 0.0 ? s : 0.0;
                slk[k * c + j] = s;
                if (s > smax[j]) smax[j] = s;
                if (s > top) top = s;
            }
        info[9] = top;
        for (int i = 0; i < 8; ++i) {
            double acc = 0.0;
            for (int j = 0; j < m; ++j) acc += Gm[i * m + j] * U[j];
            inc[i] = acc;
            cmd[i] = fmin(fmax(W0[i] + acc, alo[i]), ahi[i]);
        }
    }
    info[14] = now_s() - t2;
    return 0;
}
