"""The previous step's active set, shifted one stage, tried as this step's exact optimum.

Model card
----------
From one control step to the next the same constraints tend to stay active,
one stage earlier.  Given a guess of which rows are active, the condensed
exact-penalty QP reduces to an equality-constrained QP in v alone:

* an input row at its bound, or a state row held at its bound with zero
  slack, is an equality a v = b;
* a state row violated beyond its bound (slack s = a v - b > 0, or b - a v)
  moves into the cost: rho s + 1/2 Hs s^2 adds Hs a a' to the Hessian and
  (+-rho - Hs b) a to the gradient;
* every other row is left out.

One Cholesky factorization of the (modified) dense Hessian and a Schur
complement on the few equality rows give v and the multipliers lambda.  The
point is the QP's optimum exactly when the KKT conditions hold: every left-out
row is met, every violated row really is violated, and each multiplier has the
sign of its side (and, on a state row held at its bound, stays below the
slack's price rho: else violating would be cheaper).  Otherwise the guess is
refused, or corrected one row at a time (:func:`solve_working_set`), and
OSQP runs when that fails too.  Nothing is approximated: a refused guess
costs a factorization, an accepted one is exact to rounding.

Working sets are per-row codes: inputs -1 / 0 / +1 (lower, free, upper);
state rows 0 (inactive), +1 / -1 (held at the upper / lower bound, no slack),
+2 / -2 (violated above / below, slack > 0).
"""
from __future__ import annotations

import time

import numpy as np

from . import kernel
from .qp import CondensedQP, QPSolution, lapack, unpack


def _lapack():
    return lapack("potrf"), lapack("potrs")


def solve_unconstrained(qp: CondensedQP) -> QPSolution | None:
    """The minimizer of the cost alone (the empty working set), when it meets every row exactly.

    With no slack (s = 0) and every inequality inactive or just met, zero
    multipliers satisfy the KKT conditions: the point is the optimum, exact up
    to the Cholesky solve.  None when a row is violated.  This is
    :func:`solve_working_set` of the empty set, written out because most
    control steps end here: it takes 35 us where the general form takes 200.
    """
    t0 = time.perf_counter()
    st = qp.structure
    nu, nc = st.N * st.m, st.N * st.c
    if kernel.enabled and kernel.available():     # the same steps in one compiled call
        rc, L, v, u, obj = kernel.unconstrained(qp)
        if qp.hvv_factor is None and rc >= 0:
            qp.hvv_factor = (L, 0)
        if rc != 0:
            return None
        return _unconstrained_solution(qp, np.concatenate([v, np.zeros(nc)]), u.reshape(st.N, st.m), obj, t0)
    L, info = hessian_factor(qp)
    if info != 0:
        return None
    v, info = lapack("potrs")(L, -qp.g[:nu], lower=1)
    if info != 0 or not np.all(np.isfinite(v)):
        return None
    lo, hi = qp.lower, qp.upper
    u_rows = qp.Tv @ v
    if np.any(u_rows < lo[:nu]) or np.any(u_rows > hi[:nu]):
        return None
    h_rows = qp.HSu @ v
    if np.any(h_rows > hi[nu:nu + nc]) or np.any(h_rows < lo[nu + nc:nu + 2 * nc]):
        return None
    z = np.concatenate([v, np.zeros(nc)])
    return _unconstrained_solution(qp, z, unpack(qp, z)[0], qp.objective(z), t0)


def solve_unconstrained_problem(problem, K: np.ndarray | None = None) -> QPSolution | None:
    """:func:`solve_unconstrained` of the step problem itself, before (and instead of) condensing it.

    A backward Riccati recursion (``realtime.kernel.lq_unconstrained``) gives the minimizer of the
    cost alone, its states and its cost in O(N (n + m)^3); when it meets every row it is the
    condensed QP's optimum for the same reason as there, and the QP need not be built.  ``z`` is
    given in the condensed QP's decisions (v = u + K x for the pre-stabilizing gain ``K``, zero
    slack) and ``x`` holds the plan's states.  None when a row is violated or the kernel is off.
    """
    if not (kernel.enabled and kernel.available()):
        return None
    t0 = time.perf_counter()
    rc, U, X, obj = kernel.lq_unconstrained(problem)
    if rc != 0:
        return None
    N, c = problem.N, len(problem.constraint_names)
    nu, nc = U.size, N * c
    v = U if K is None else U + X[:-1] @ K.T
    z = np.zeros(nu + nc)
    z[:nu] = v.ravel()
    y = np.zeros(nu + 3 * nc)
    y[nu + 2 * nc:] = -np.tile(problem.rho, N)     # the s >= 0 rows carry the slack prices, as below
    return QPSolution(u=U, slack=np.zeros((N, c)), status="optimal",
                      raw_status="unconstrained optimum meets every row (Riccati, not condensed)", iterations=0,
                      solve_time=time.perf_counter() - t0, objective=obj, z=z, y=y, phase="unconstrained", x=X)


def _unconstrained_solution(qp, z, u, objective, t0) -> QPSolution:
    st = qp.structure
    nu, nc = st.N * st.m, st.N * st.c
    y = np.zeros(st.n_rows)
    y[nu + 2 * nc:] = -qp.g[nu:]           # the s >= 0 rows carry the slack prices (rho - |y_h| = rho)
    return QPSolution(u=u, slack=np.zeros((st.N, st.c)), status="optimal",
                      raw_status="unconstrained optimum meets every row", iterations=0,
                      solve_time=time.perf_counter() - t0, objective=objective, z=z, y=y, phase="unconstrained")


def hessian_factor(qp: CondensedQP):
    """(Cholesky factor of Hvv, LAPACK info), computed once per QP and kept on it."""
    if qp.hvv_factor is None:
        potrf, _ = _lapack()
        qp.hvv_factor = potrf(qp.Hvv, lower=1)
    return qp.hvv_factor


def working_set(qp: CondensedQP, z: np.ndarray, rtol: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """(input codes (N m), state-row codes (N c)) of a QP point z = [v, s], read off its rows.

    A row counts as at its bound within ``rtol`` of the bound's scale; slacks
    above that scale times ``rtol`` count as violations.
    """
    st = qp.structure
    nu, nc = st.N * st.m, st.N * st.c
    v, s = z[:nu], z[nu:]
    lo, hi = qp.lower, qp.upper
    ru = qp.Tv @ v
    tol_u = rtol * np.maximum(1.0, np.maximum(np.abs(lo[:nu]), np.abs(hi[:nu])))
    wu = np.where(ru >= hi[:nu] - tol_u, 1, np.where(ru <= lo[:nu] + tol_u, -1, 0))
    rh = qp.HSu @ v
    h_hi, h_lo = hi[nu:nu + nc], lo[nu + nc:nu + 2 * nc]
    scale = np.maximum(np.abs(h_hi - h_lo), 1e-12)
    tol_h = rtol * scale
    wh = np.zeros(nc, dtype=int)
    wh[rh >= h_hi - tol_h] = 1
    wh[rh <= h_lo + tol_h] = -1
    viol = s > tol_h
    wh[viol & (rh > h_hi)] = 2
    wh[viol & (rh < h_lo)] = -2
    return wu, wh


def shift(ws: tuple[np.ndarray, np.ndarray], N: int, m: int, c: int) -> tuple[np.ndarray, np.ndarray]:
    """The working set one stage ahead (stage k takes stage k+1's codes, the last stage repeats)."""
    wu, wh = ws
    wu2, wh2 = wu.reshape(N, m), wh.reshape(N, c)
    return (np.concatenate([wu2[1:], wu2[-1:]]).ravel(), np.concatenate([wh2[1:], wh2[-1:]]).ravel())


def solve_working_set(qp: CondensedQP, ws: tuple[np.ndarray, np.ndarray], cert_margin: float = 1e-3,
                      rtol: float = 1e-9, max_updates: int = 0) -> QPSolution | None:
    """The QP's optimum if the working set ``ws`` is its active set, else None (see the module card).

    With ``max_updates`` > 0 a refused working set is corrected one row at a
    time and tried again (active-set steps): the worst offence first, where a
    row the point violates joins, a row whose multiplier has the wrong sign
    leaves, a held state row whose multiplier exceeds the slack price becomes
    a violated one, and a violated row that turns out met becomes a held one.
    Each try is verified in full; a cycle or the update budget gives None.
    """
    t0 = time.perf_counter()
    seen = set()
    for _ in range(max_updates + 1):
        key = (ws[0].tobytes(), ws[1].tobytes())
        if key in seen:
            return None
        seen.add(key)
        sol, ws = _solve_once(qp, ws, cert_margin, rtol)
        if sol is not None:
            sol.solve_time = time.perf_counter() - t0
            return sol
        if ws is None:
            return None
    return None


def _solve_once(qp, ws, cert_margin, rtol):
    """(solution, None) when ws is the active set; (None, corrected ws) or (None, None) otherwise."""
    potrf, potrs = _lapack()
    st = qp.structure
    nu, nc = st.N * st.m, st.N * st.c
    wu, wh = ws
    if wu.shape != (nu,) or wh.shape != (nc,):
        return None, None
    lo, hi = qp.lower, qp.upper
    h_hi, h_lo = hi[nu:nu + nc], lo[nu + nc:nu + 2 * nc]
    rho, Hs = qp.g[nu:], qp.Hss
    H = qp.Hvv
    g = qp.g[:nu]
    up, down = wh == 2, wh == -2
    if up.any() or down.any():
        Av = qp.HSu[up | down]
        b = np.where(up, h_hi, h_lo)[up | down]
        sgn = np.where(up, 1.0, -1.0)[up | down]
        hs = Hs[up | down]
        H = H + (Av.T * hs) @ Av
        g = g + Av.T @ (sgn * rho[up | down] - hs * b)
    eq_u, eq_h = np.flatnonzero(wu), np.flatnonzero((wh == 1) | (wh == -1))
    A_E = np.vstack([qp.Tv[eq_u], qp.HSu[eq_h]])
    b_E = np.concatenate([np.where(wu[eq_u] > 0, hi[eq_u], lo[eq_u]),
                          np.where(wh[eq_h] > 0, h_hi[eq_h], h_lo[eq_h])])
    if H is qp.Hvv:
        L, info = hessian_factor(qp)
    else:
        L, info = potrf(H, lower=1)
    if info != 0:
        return None, None
    v, info = potrs(L, -g, lower=1)
    if info != 0:
        return None, None
    lam = np.zeros(0)
    if A_E.shape[0]:
        HiA, info = potrs(L, A_E.T, lower=1)
        if info != 0:
            return None, None
        S = A_E @ HiA
        try:
            lam = np.linalg.solve(S, A_E @ v - b_E)
        except np.linalg.LinAlgError:
            return None, None
        v = v - HiA @ lam
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(lam))):
        return None, None
    # KKT checks: signs on the equality rows, then every other row
    lam_u, lam_h = lam[:len(eq_u)], lam[len(eq_u):]
    side_u, side_h = np.sign(wu[eq_u]), np.sign(wh[eq_h])
    tiny = rtol * max(1.0, float(np.max(np.abs(lam), initial=0.0)))
    bad_sign_u = side_u * lam_u < -tiny
    bad_sign_h = side_h * lam_h < -tiny
    over_price = np.abs(lam_h) > (1 - cert_margin) * rho[eq_h]
    ru = qp.Tv @ v
    tol_u = rtol * np.maximum(1.0, np.maximum(np.abs(lo[:nu]), np.abs(hi[:nu])))
    free_u = wu == 0
    above_u = free_u & (ru > hi[:nu] + tol_u)
    below_u = free_u & (ru < lo[:nu] - tol_u)
    rh = qp.HSu @ v
    tol_h = rtol * np.maximum(np.abs(h_hi - h_lo), 1e-12)
    inside = wh == 0
    above_h = inside & (rh > h_hi + tol_h)
    below_h = inside & (rh < h_lo - tol_h)
    s = np.zeros(nc)
    s[up] = rh[up] - h_hi[up]
    s[down] = h_lo[down] - rh[down]
    met_up, met_down = up & (s <= 0), down & (s <= 0)
    if (bad_sign_u.any() or bad_sign_h.any() or over_price.any() or above_u.any() or below_u.any()
            or above_h.any() or below_h.any() or met_up.any() or met_down.any()):
        # one change per try, the worst first (changing every offender at once cycles between
        # "all held" and "all violated" on a stretch of rows): relative size of each offence
        scale_u = np.maximum(hi[:nu] - lo[:nu], 1e-12)
        band = np.maximum(h_hi - h_lo, 1e-12)
        lam_scale = max(1.0, float(np.max(np.abs(lam), initial=0.0)))
        cands = [
            (np.where(above_u, (ru - hi[:nu]) / scale_u, -1.0), lambda i: ("u", i, 1)),
            (np.where(below_u, (lo[:nu] - ru) / scale_u, -1.0), lambda i: ("u", i, -1)),
            (np.where(above_h, (rh - h_hi) / band, -1.0), lambda i: ("h", i, 1)),
            (np.where(below_h, (h_lo - rh) / band, -1.0), lambda i: ("h", i, -1)),
            (np.where(met_up | met_down, -s / band, -1.0), lambda i: ("h", i, int(np.sign(wh[i])))),
            (np.where(over_price, (np.abs(lam_h) - rho[eq_h]) / rho[eq_h], -1.0),
             lambda j: ("h", eq_h[j], 2 * int(np.sign(wh[eq_h[j]])))),
            (np.where(bad_sign_h & ~over_price, np.abs(lam_h) / rho[eq_h], -1.0), lambda j: ("h", eq_h[j], 0)),
            (np.where(bad_sign_u, np.abs(lam_u) / lam_scale, -1.0), lambda j: ("u", eq_u[j], 0)),
        ]
        best, change = -1.0, None
        for score, make in cands:
            if score.size and score.max() > best:
                best, change = float(score.max()), make(int(np.argmax(score)))
        nwu, nwh = wu.copy(), wh.copy()
        kind, i, code = change
        (nwu if kind == "u" else nwh)[i] = code
        return None, (nwu, nwh)
    # duals in the full QP's row layout [inputs, upper rows, lower rows, s >= 0] (OSQP's signs)
    y = np.zeros(st.n_rows)
    y[eq_u] = lam_u
    y_up, y_lo = np.zeros(nc), np.zeros(nc)
    pos = lam_h > 0
    y_up[eq_h[pos]], y_lo[eq_h[~pos]] = lam_h[pos], lam_h[~pos]
    y_up[up] = rho[up] + Hs[up] * s[up]
    y_lo[down] = -(rho[down] + Hs[down] * s[down])
    y[nu:nu + nc], y[nu + nc:nu + 2 * nc] = y_up, y_lo
    y[nu + 2 * nc:] = -(Hs * s + rho) + y_up - y_lo
    z = np.concatenate([v, s])
    u, sl = unpack(qp, z)
    return QPSolution(u=u, slack=sl, status="optimal", raw_status="active set verified (KKT)",
                      iterations=0, solve_time=0.0, objective=qp.objective(z), z=z, y=y,
                      phase="active-set"), None
