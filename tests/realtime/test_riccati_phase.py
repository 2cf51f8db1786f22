"""The unconstrained phase before condensing (a backward Riccati recursion in C) against the normal
equations of the stacked least squares, built here from the problem's own step-by-step simulation,
and against the condensed QP's unconstrained optimum on both vehicles."""
import dataclasses

import numpy as np
import pytest

from realtime import activeset, kernel
from realtime.chain import SolveChain
from realtime.qp import build_qp, stabilizing_gain
from tests.realtime.test_condense_qp import _problem
from vehicle.problem import MPCProblem

pytestmark = pytest.mark.skipif(not kernel.available(), reason="compiled kernel not available")


def _synthetic(seed: int, N=6, n=3, m=2, c=2, ltv=True, wide=1e3) -> MPCProblem:
    """A random LQ problem (stable-ish stages, full Q, P, R) with rows far (``wide``) or near its optimum."""
    rng = np.random.default_rng(seed)
    blocks = N if ltv else 1
    A = 0.6 * rng.standard_normal((blocks, n, n)) / np.sqrt(n) + np.eye(n) * 0.3
    B = rng.standard_normal((blocks, n, m))
    if not ltv:
        A, B = np.broadcast_to(A, (N, n, n)), np.broadcast_to(B, (N, n, m))
    L = rng.standard_normal((n, n))
    Q = L @ L.T + 0.1 * np.eye(n)
    P = 3 * Q
    Lr = rng.standard_normal((m, m))
    R = Lr @ Lr.T + 0.5 * np.eye(m)
    H = rng.standard_normal((c, n))
    return MPCProblem(
        states=tuple(f"x{i}" for i in range(n)), decisions=tuple(f"u{i}" for i in range(m)),
        constraint_names=tuple(f"h{i}" for i in range(c)), N=N, dt=0.05, A=A, B=B,
        Ed=np.zeros((N, n, 8)), Dd=rng.standard_normal((N, n)), Cphi=np.zeros((N, n)), Ckap=np.zeros((N, n)),
        x0=rng.standard_normal(n), x_ref=rng.standard_normal((N, n)), Q=Q, R=R, P=P,
        u_lb=-wide * np.ones(m), u_ub=wide * np.ones(m), H=H, h_lb=-wide * np.ones(c), h_ub=wide * np.ones(c),
        rho=np.ones(c), G=np.zeros((8, m)), W0=np.zeros(8), kappa=np.zeros(N))


def _normal_equations(prob: MPCProblem) -> np.ndarray:
    """argmin of the cost alone: (Su' W Su + Rbar) u = -Su' W (e - r), Su column by column from the
    problem's own simulation (the dynamics are affine in u)."""
    N, m, n = prob.N, prob.m, prob.n
    e = prob.simulate(np.zeros((N, m)))[1:].ravel()
    Su = np.empty((N * n, N * m))
    for j in range(N * m):
        u = np.zeros(N * m)
        u[j] = 1.0
        Su[:, j] = prob.simulate(u.reshape(N, m))[1:].ravel() - e
    W = np.kron(np.eye(N), prob.Q)
    W[-n:, -n:] = prob.P
    Rbar = np.kron(np.eye(N), prob.R)
    r = prob.x_ref.ravel()
    return np.linalg.solve(Su.T @ W @ Su + Rbar, -Su.T @ W @ (e - r)).reshape(N, m)


@pytest.mark.parametrize("seed,ltv", [(0, True), (1, True), (2, False), (3, False)])
def test_riccati_optimum_equals_the_normal_equations(seed, ltv):
    prob = _synthetic(seed, ltv=ltv)
    rc, U, X, obj = kernel.lq_unconstrained(prob)
    u_ref = _normal_equations(prob)
    assert rc == 0
    assert np.abs(U - u_ref).max() <= 1e-10 * max(1.0, np.abs(u_ref).max())
    assert np.abs(X - prob.simulate(U)).max() <= 1e-12 * max(1.0, np.abs(X).max())
    assert obj == pytest.approx(prob.cost(U), rel=1e-12)
    # and it is a minimum: any move raises the cost
    rng = np.random.default_rng(seed)
    for _ in range(5):
        assert prob.cost(U + 1e-3 * rng.standard_normal(U.shape)) > obj


def test_riccati_scalar_case_by_hand():
    """n = m = 1, N = 2, x1 = a x0 + b u0 + c0, x2 = a x1 + b u1 + c1, cost q (x1 - r1)^2 + p (x2 - r2)^2 +
    R (u0^2 + u1^2): the 2 x 2 normal equations written out."""
    a, b, c0, c1, x0, q, p, R, r1, r2 = 0.9, 0.5, 0.1, -0.2, 1.0, 2.0, 5.0, 0.3, 0.4, -0.1
    prob = dataclasses.replace(_synthetic(0, N=2, n=1, m=1, c=1, ltv=False),
                               A=np.full((2, 1, 1), a), B=np.full((2, 1, 1), b), Dd=np.array([[c0], [c1]]),
                               x0=np.array([x0]), x_ref=np.array([[r1], [r2]]), Q=np.array([[q]]),
                               P=np.array([[p]]), R=np.array([[R]]))
    # x1 = f1 + b u0, x2 = f2 + a b u0 + b u1 with the free response f
    f1 = a * x0 + c0
    f2 = a * f1 + c1
    M = np.array([[q * b * b + p * (a * b) ** 2 + R, p * a * b * b],
                  [p * a * b * b, p * b * b + R]])
    rhs = -np.array([q * b * (f1 - r1) + p * a * b * (f2 - r2), p * b * (f2 - r2)])
    u = np.linalg.solve(M, rhs)
    rc, U, X, obj = kernel.lq_unconstrained(prob)
    assert rc == 0 and U.ravel() == pytest.approx(u, rel=1e-13)
    x1 = f1 + b * u[0]
    x2 = a * x1 + b * u[1] + c1
    assert obj == pytest.approx(q * (x1 - r1) ** 2 + p * (x2 - r2) ** 2 + R * (u @ u), rel=1e-13)


def test_riccati_reports_a_violated_row_and_an_indefinite_stage():
    prob = _synthetic(4, ltv=True)
    rc, U, X, _ = kernel.lq_unconstrained(prob)
    assert rc == 0
    # an input bound just inside the optimum's largest move, on either side
    k, i = np.unravel_index(np.argmax(np.abs(U)), U.shape)
    side = "u_ub" if U[k, i] > 0 else "u_lb"
    bound = getattr(prob, side).copy()
    bound[i] = 0.999 * U[k, i]
    assert kernel.lq_unconstrained(dataclasses.replace(prob, **{side: bound}))[0] == 1
    # a state row bound just inside the largest state row value (stages 1..N only)
    h = X[1:] @ prob.H.T
    k, r = np.unravel_index(np.argmax(h), h.shape)
    hub = prob.h_ub.copy()
    hub[r] = h[k, r] - 1e-9 * abs(h[k, r])
    assert kernel.lq_unconstrained(dataclasses.replace(prob, h_ub=hub))[0] == 1
    hlb = prob.h_lb.copy()
    hlb[r] = h[k, r] + 1e-9 * abs(h[k, r])
    assert kernel.lq_unconstrained(dataclasses.replace(prob, h_lb=hlb))[0] == 1
    # the state row of x_0 is not a row of the QP: a bound x_0 alone breaks is not reported
    h0 = prob.H @ prob.x0
    if not ((X[1:] @ prob.H.T)[:, 0] > h0[0] - 1e-9).any():
        assert kernel.lq_unconstrained(dataclasses.replace(prob, h_ub=np.array([h0[0] - 1e-9, 1e3])))[0] == 0
    # R = 0 and no input effect: R + B'SB = 0 is not positive definite
    singular = dataclasses.replace(prob, R=np.zeros((2, 2)), B=np.zeros_like(prob.B))
    assert kernel.lq_unconstrained(singular)[0] == -1


@pytest.mark.parametrize("case", [("general_ev", "paper", {}), ("dallara_av21", "paper", {"path_model": True}),
                                  ("dallara_av21", "trajectory", {"path_model": True}),
                                  ("general_ev", "trajectory", {})])
def test_uncondensed_phase_equals_the_condensed_one_on_both_vehicles(case):
    name, mode, changes = case
    _, prob = _problem(name, mode, **changes)
    K = stabilizing_gain(prob)
    qp = build_qp(prob, K=K)
    rc_c, _, v, u_c, obj_c = kernel.unconstrained(qp)
    rc, U, X, obj = kernel.lq_unconstrained(prob)
    assert rc == rc_c
    scale = max(np.abs(prob.u_ub - prob.u_lb).max(), 1.0)
    assert np.abs(U - u_c.reshape(U.shape)).max() <= 1e-9 * scale
    assert obj == pytest.approx(obj_c, rel=1e-9)
    # the condensed QP's own unconstrained minimizer with every row dropped, when the rows bind
    wide = dataclasses.replace(prob, u_lb=prob.u_lb - 1e6, u_ub=prob.u_ub + 1e6, h_lb=prob.h_lb - 1e6,
                               h_ub=prob.h_ub + 1e6)
    rc_w, U_w, _, _ = kernel.lq_unconstrained(wide)
    assert rc_w == 0
    assert np.abs(U_w - _normal_equations(prob)).max() <= 1e-8 * max(1.0, np.abs(U_w).max())
    sol = activeset.solve_unconstrained_problem(prob, K)
    if rc == 0:
        cond = SolveChain().solve(qp)
        assert sol.phase == cond.phase == "unconstrained"
        assert np.abs(sol.z - cond.z).max() <= 1e-9 * max(1.0, np.abs(cond.z).max())
        assert np.array_equal(sol.y, cond.y) and sol.x is not None
    else:
        assert sol is None
