"""The one tolerance table every numerical assertion uses, each with its reason."""

TOL = {
    # central differences with step h have O(h^2) truncation and O(eps/h) round-off;
    # h ~ 1e-6 relative gives ~1e-8 relative agreement on smooth functions
    "fd_rel": 1e-6,
    # plant Jacobian vs linear model: same equations, only the FD error and the
    # S-floor regularization (1e-3 N) of the Dugoff law separate them
    "jacobian_rel": 1e-5,
    # matrix-exponential discretization vs an adaptive ODE solve at rtol 1e-12
    "zoh_vs_ode": 1e-8,
    # RK4 plant with 10 substeps per 0.05 s vs solve_ivp at rtol 1e-11: h^4 error
    "rk4_vs_ode": 1e-6,
    # closed-form oracles evaluated by linear solves: round-off only
    "oracle": 1e-9,
    # condensed prediction vs step-by-step simulation: round-off only
    "condense": 1e-10,
    # first move vs LQR gain, absolute in input units (N m, rad) for moves below 1:
    # OSQP at eps 1e-11, plus DARE round-off
    "lqr": 1e-8,
    # compiled kernel vs the numpy path: the same arithmetic summed in another order, a few ulps
    # times the dimensions (the stage model's ZOH squares up to 8 times)
    "compiled": 1e-11,
    # two exact QP methods (dual active set, qpOASES at 1e-12): relative objective gap, and the
    # KKT residual relative to the gradient's scale; round-off of dense factorizations
    "exact_qp": 1e-9,
    # the dead-time prediction's one RK4 step of 20 ms against 5 ms steps: h^4 error on states whose
    # time constants are 20-100 ms (absolute, in m/s, rad/s, rad)
    "dead_time_rk4": 1e-5,
    # realtime QP against the CFTOC on one problem: input difference over the input range, and the
    # relative cost gap (absolute below a cost of 1); the QP is solved to 1e-8, Ipopt to 1e-8
    "crosscheck_du": 1e-5,
    "crosscheck_cost": 1e-6,
    # a constraint that binds: the plan's value on its bound, to the solvers' tolerance
    "binding": 1e-6,
}
