"""The naive baseline (the QP rebuilt by symbolic substitution and a new OSQP every step) solves the
same problems as the realtime chain: checked against qpOASES on the condensed QP."""
import numpy as np
import pytest

from realtime.backends import solve_problem
from realtime.naive import solve_naive
from tests.realtime.test_controller import _active_yaw_problem, _dallara_case
from vehicle.problem import build_problem


@pytest.mark.parametrize("case", ["free", "terminal weight", "yaw rows held", "slack needed"])
def test_the_naive_plan_is_the_problems_optimum(case):
    if case == "free":
        p, s, x = _dallara_case(r0=0.05)
        prob = build_problem(p, s, x, np.zeros(8), np.zeros(6))
    elif case == "terminal weight":                   # P = 5 Q: the last stage weighs apart
        import dataclasses
        p, s, x = _dallara_case(r0=0.05)
        prob = build_problem(p, s, x, np.zeros(8), np.zeros(6))
        prob = dataclasses.replace(prob, P=5.0 * prob.Q)
    elif case == "yaw rows held":
        prob = _active_yaw_problem()
    else:                                             # no plan meets the yaw bound: slack is paid
        p, s, x = _dallara_case(r0=1.5, slack_penalty=1e5)
        prob = build_problem(p, s, x, np.zeros(8), np.zeros(6))
    oracle = solve_problem(prob, "casadi-qpoases", tol=1e-10)
    u, info = solve_naive(prob)
    assert info["success"] and info["build"] > 0 and info["solve"] > 0
    # OSQP at 1e-7 on the QP as built (not pre-stabilized, so the plan's flat tail is loose): the
    # optimum's cost to 1e-6 (either side: OSQP's point may sit 1e-8 past a bound), the applied
    # first move to 1e-4 of its range
    best = prob.cost(oracle.u)
    assert abs(prob.cost(u) - best) <= 1e-6 * best, case
    scale = np.maximum(prob.u_ub - prob.u_lb, 1e-9)
    assert np.abs((u[0] - oracle.u[0]) / scale).max() < 1e-4, case
    if case == "slack needed":
        assert oracle.slack.max() > 1.0               # the slack terms are exercised, beyond one
