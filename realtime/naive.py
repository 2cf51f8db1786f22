"""The naive baseline: rebuild the whole QP symbolically and a new solver every step.

This is what the paper's authors did (a CasADi "quadratic program with
substitution" re-created each control step, solved by OSQP).  It exists only
to measure what setting up once saves; it solves the same
:class:`vehicle.problem.MPCProblem` (hard state constraints softened the same
way) so its answer can be checked against :class:`RealtimeMPC`'s.
"""
from __future__ import annotations

import time

import numpy as np

from .osqp_solver import silenced_stdout


def solve_naive(problem) -> tuple[np.ndarray, dict]:
    """Build the QP by symbolic substitution, create a fresh OSQP solver, solve.

    Returns the planned decisions (N, m) and timings ``{"build", "solve"}`` [s].
    """
    import casadi as ca
    t0 = time.perf_counter()
    N, m = problem.N, problem.m
    c = len(problem.constraint_names)
    U = ca.SX.sym("U", m, N)
    S = ca.SX.sym("S", c, N)
    aff = problem.affine()
    x = ca.DM(problem.x0)
    cost = 0
    g, lbg, ubg = [], [], []
    for k in range(N):
        x = ca.mtimes(ca.DM(problem.A[k]), x) + ca.mtimes(ca.DM(problem.B[k]), U[:, k]) + ca.DM(aff[k])
        e = x - ca.DM(problem.x_ref[k])
        W = problem.P if k == N - 1 else problem.Q
        cost += ca.mtimes([e.T, ca.DM(W), e]) + ca.mtimes([U[:, k].T, ca.DM(problem.R), U[:, k]])
        if c:
            cost += ca.dot(ca.DM(problem.rho), S[:, k])
            if problem.rho_quadratic is not None:
                cost += ca.dot(ca.DM(problem.rho_quadratic), S[:, k] ** 2)
            h = ca.mtimes(ca.DM(problem.H), x)
            g += [h - S[:, k], h + S[:, k]]
            lbg += [-np.inf * np.ones(c), problem.h_lb]
            ubg += [problem.h_ub, np.inf * np.ones(c)]
    z = ca.vertcat(ca.vec(U), ca.vec(S))
    lbx = np.concatenate([np.tile(problem.u_lb, N), np.zeros(N * c)])
    ubx = np.concatenate([np.tile(problem.u_ub, N), np.full(N * c, np.inf)])
    qp = {"x": z, "f": cost, "g": ca.vertcat(*g) if g else ca.SX(0, 1)}
    with silenced_stdout():
        solver = ca.qpsol("naive", "osqp", qp, {"error_on_fail": False, "print_time": False,
                                                "osqp": {"verbose": False, "eps_abs": 1e-7, "eps_rel": 1e-7,
                                                         "max_iter": 10000}})
    t1 = time.perf_counter()
    args = dict(lbx=lbx, ubx=ubx)
    if g:
        args.update(lbg=np.concatenate(lbg), ubg=np.concatenate(ubg))
    with silenced_stdout():
        out = solver(**args)
    t2 = time.perf_counter()
    zv = np.asarray(out["x"]).ravel()
    return zv[:N * m].reshape(N, m), {"build": t1 - t0, "solve": t2 - t1, "success": solver.stats()["success"]}
