"""A persistent Ipopt session starts each solve from the previous optimal primal-dual point, and
from the model's own start after a solve that was not optimal (both routes)."""
import numpy as np
import pyomo.environ as pyo
import pytest

from reference.ipopt_bridge import ROUTES, IpoptSession


def _rosenbrock():
    r = pyo.ConcreteModel()
    r.x = pyo.Var(range(2), initialize=-1.0)
    r.o = pyo.Objective(expr=(1 - r.x[0]) ** 2 + 100 * (r.x[1] - r.x[0] ** 2) ** 2)
    r.c = pyo.Constraint(expr=r.x[0] + r.x[1] <= 1.5)
    return r


@pytest.mark.parametrize("route", ROUTES)
def test_a_solve_after_an_optimal_one_starts_from_it(route):
    s = IpoptSession(_rosenbrock(), route=route)
    first = s.solve()
    x0, _, multipliers = s.last_start
    assert first.ok and multipliers is None
    np.testing.assert_array_equal(x0, [-1.0, -1.0])
    second = s.solve()
    x0, _, multipliers = s.last_start
    np.testing.assert_array_equal(x0, first.x)
    assert multipliers is not None and np.array_equal(multipliers["lagrange"], first.multipliers)
    assert second.ok and second.iterations < first.iterations
    np.testing.assert_allclose(second.x, first.x, atol=1e-7)


@pytest.mark.parametrize("route", ROUTES)
def test_after_a_solve_that_is_not_optimal_the_next_starts_cold(route):
    s = IpoptSession(_rosenbrock(), {"max_iter": 2}, route=route)
    assert s.solve().status == "iteration_limit"
    s.solve()
    assert s.last_start[2] is None
