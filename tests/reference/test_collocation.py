"""Radau IIA collocation (reference.collocation) against closed forms: the Butcher tableau's nodes and
weights, pyomo.dae's own discretization equations, exact solutions of toy ODEs (convergence order,
a stiff problem that explicit RK4 cannot take at the same step) and matrix exponentials."""
import math

import casadi as ca
import numpy as np
import pyomo.environ as pyo
import pytest
import scipy.linalg
from pyomo.dae import ContinuousSet, DerivativeVar

from reference.collocation import ForwardRadau, collocate, radau, radau_weights
from reference.ipopt_bridge import IpoptSession

S6 = math.sqrt(6.0)
#: the toy problems are feasibility problems: Ipopt to round-off, so that the transcription's error shows
TIGHT = {"tol": 1e-13, "constr_viol_tol": 1e-13}


def test_radau_nodes_and_weights_are_the_butcher_tableaus():
    """Radau IIA: c = (1/3, 1), b = (3/4, 1/4) for 2 stages; c = ((4 - sqrt 6)/10, (4 + sqrt 6)/10, 1),
    b = ((16 - sqrt 6)/36, (16 + sqrt 6)/36, 1/9) for 3 (Hairer and Wanner, Table IV.5.5)."""
    tau, _ = radau(2)
    assert tau == pytest.approx([0.0, 1 / 3, 1.0], abs=1e-14)
    assert radau_weights(2) == pytest.approx([0.75, 0.25], abs=1e-13)
    tau, _ = radau(3)
    assert tau == pytest.approx([0.0, (4 - S6) / 10, (4 + S6) / 10, 1.0], abs=1e-14)
    assert radau_weights(3) == pytest.approx([(16 - S6) / 36, (16 + S6) / 36, 1 / 9], abs=1e-13)
    with pytest.raises(ValueError, match="ncp"):
        radau(0)


@pytest.mark.parametrize("ncp", [1, 2, 3, 4, 5])
def test_radau_derivative_matrix_differentiates_polynomials_exactly(ncp):
    """D is exact on every polynomial of degree <= ncp (the interpolant's degree), and the weights
    integrate degree 2 ncp - 2 exactly (the quadrature's order 2 ncp - 1)."""
    tau, D = radau(ncp)
    c = tau[1:]
    for deg in range(ncp + 1):
        assert D @ tau**deg == pytest.approx(deg * c ** max(deg - 1, 0) if deg else np.zeros(ncp), abs=1e-10)
    b = radau_weights(ncp)
    for deg in range(2 * ncp - 1):
        assert b @ c**deg == pytest.approx(1.0 / (deg + 1), abs=1e-12)


@pytest.mark.parametrize("ncp", [2, 3])
def test_radau_derivative_matrix_is_pyomo_daes(ncp):
    """The matrix the NLP's rows and the forward solver use is the one in pyomo.dae's LAGRANGE-RADAU
    discretization equations (read back from the equations' coefficients)."""
    from pyomo.repn import generate_standard_repn
    h = 0.7
    M = pyo.ConcreteModel()
    M.t = ContinuousSet(bounds=(0.0, h))
    M.x = pyo.Var(M.t)
    M.dx = DerivativeVar(M.x, wrt=M.t)
    pyo.TransformationFactory("dae.collocation").apply_to(M, wrt=M.t, nfe=1, ncp=ncp, scheme="LAGRANGE-RADAU")
    pts = sorted(M.t)
    _, D = radau(ncp)
    for j, t in enumerate(pts[1:]):
        repn = generate_standard_repn(M.dx_disc_eq[t].body)
        coef = {id(v): a for v, a in zip(repn.linear_vars, repn.linear_coefs)}
        scale = -coef[id(M.dx[t])]              # the equation reads dx[t] - (1/h) sum D x == 0, up to a factor
        row = np.array([coef.get(id(M.x[s]), 0.0) for s in pts]) / scale
        assert row == pytest.approx(D[j] / h, rel=1e-10, abs=1e-10)


def _solve_collocated(f, x0, T, elements, ncp, n=1):
    """x' = f(t, x) on [0, T] by :func:`collocate` on ``elements`` equal elements, solved by Ipopt as the NLP
    the NMPC builds (a feasibility problem: a free variable's square as the objective)."""
    M = pyo.ConcreteModel()
    M.t = ContinuousSet(bounds=(0.0, T), initialize=list(np.linspace(0.0, T, elements + 1)))
    M.i = pyo.Set(initialize=range(n))
    M.x = pyo.Var(M.t, M.i, initialize=0.0)
    keys, times = collocate(M, M.t, M.x, lambda t, time: f(time, [M.x[t, i] for i in range(n)]), ncp=ncp)
    M.init = pyo.Constraint(M.i, rule=lambda M, i: M.x[M.t.first(), i] == x0[i])
    M.z = pyo.Var(initialize=1.0)
    M.obj = pyo.Objective(expr=M.z**2)
    res = IpoptSession(M, TIGHT, warm_start=False).solve()
    assert res.ok, res.message
    return np.array(times), np.array([[pyo.value(M.x[t, i]) for i in range(n)] for t in keys])


@pytest.mark.ipopt
@pytest.mark.parametrize("ncp", [2, 3])
def test_collocation_converges_at_its_order_on_a_known_solution(ncp):
    """x' = cos(t) x, x(0) = 1, exact exp(sin t): the end-point error falls like h^(2 ncp - 1) (Radau IIA's
    superconvergence at the element ends)."""
    T = 2.0
    errs = []
    for elements in (4, 8, 16):
        _, X = _solve_collocated(lambda t, x: [math.cos(t) * x[0]], [1.0], T, elements, ncp)
        errs.append(abs(X[-1, 0] - math.exp(math.sin(T))))
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert orders == pytest.approx([2 * ncp - 1] * 2, abs=0.35), orders


@pytest.mark.ipopt
def test_collocation_takes_a_stiff_problem_at_steps_explicit_rk4_cannot():
    """Prothero-Robinson x' = lam (x - cos t) - sin t, lam = -1e4, x(0) = 2, exact cos t + exp(lam t): with
    elements of 0.1 (lam h = -1000) Radau IIA's 3 points damp the transient by its stability function
    R(z) ~ 3/z (L-stable: to 3e-3 after one element), and are within 1e-4 of the exact solution at every
    element end after that, while RK4 at the same step grows like |R(lam h)|^k."""
    lam, T = -1.0e4, 1.0
    f = lambda t, x: [lam * (x[0] - math.cos(t)) - math.sin(t)]       # noqa: E731
    pts, X = _solve_collocated(f, [2.0], T, 10, 3)
    ends = pts[::3]
    exact = np.cos(ends) + np.exp(lam * ends)
    err = np.abs(X[::3, 0] - exact)
    assert err[1] < 3.5 / 1000 and err[2:].max() < 1e-4
    h, x, t = 0.1, 2.0, 0.0
    for _ in range(10):
        k1 = f(t, [x])[0]
        k2 = f(t + h / 2, [x + h / 2 * k1])[0]
        k3 = f(t + h / 2, [x + h / 2 * k2])[0]
        k4 = f(t + h, [x + h * k3])[0]
        x, t = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), t + h
    assert abs(x - math.cos(T)) > 1e20


def _linear_system():
    """x1' = -500 (x1 - x2), x2' = -x2 + q: the wheel-spin pole and a slow mode, with an input."""
    A = np.array([[-500.0, 500.0], [0.0, -1.0]])
    B = np.array([0.0, 1.0])
    x, q = ca.SX.sym("x", 2), ca.SX.sym("q", 1)
    return A, B, ca.Function("f", [x, q], [ca.mtimes(ca.DM(A), x) + ca.DM(B) * q])


def _exact(A, B, x0, q, t):
    """exp([[A, B], [0, 0]] t) applied to (x0, q): the held input's exact response."""
    n = len(x0)
    big = np.zeros((n + 1, n + 1))
    big[:n, :n], big[:n, n] = A, B
    return (scipy.linalg.expm(big * t) @ np.concatenate([x0, [q]]))[:n]


@pytest.mark.ipopt
def test_forward_radau_solves_the_nlps_own_equations():
    """ForwardRadau's states at every point satisfy the same collocation rows as the NLP's solution (the two
    agree to Newton's and Ipopt's tolerances), and both are close to the matrix exponential."""
    A, B, f = _linear_system()
    x0, q, T, E = np.array([1.0, -0.5]), 0.3, 0.5, 5
    fw = ForwardRadau(f, 3).run(x0, [[q]] * E, [T / E] * E)
    _, X = _solve_collocated(lambda t, x: list(A @ np.array(x, dtype=object) + B * q), x0, T, E, 3, n=2)
    assert fw == pytest.approx(X, abs=1e-9)
    assert fw[-1] == pytest.approx(_exact(A, B, x0, q, T), abs=1e-6)


def test_forward_radau_closed_form_lag_is_exact_at_any_element():
    """A lag written in closed form (``exact``) is the exponential at every collocation point, whatever the
    element's length against the time constant; the other state still follows its collocation rows."""
    T_lag = 0.02
    x, q = ca.SX.sym("x", 2), ca.SX.sym("q", 1)
    f = ca.Function("f", [x, q], [ca.vertcat((q[0] - x[0]) / T_lag, x[0] - x[1])])
    fw = ForwardRadau(f, 2, exact=[(0, 0, T_lag)])
    x0, h = np.array([0.1, 0.0]), 0.05
    pts = fw.element(x0, np.array([1.0]), h)
    tau, _ = radau(2)
    assert pts[:, 0] == pytest.approx(1.0 + (0.1 - 1.0) * np.exp(-tau[1:] * h / T_lag), abs=1e-13)
    plain = ForwardRadau(f, 2).element(x0, np.array([1.0]), h)
    assert abs(plain[-1, 0] - pts[-1, 0]) > 1e-3          # the collocated lag at h = 2.5 T is visibly off


@pytest.mark.ipopt
def test_collocate_closed_form_rows_match_the_forward_solver():
    """collocate's ``exact`` rows and ForwardRadau's give the same states: the lag in closed form, the state
    it drives collocated, on three elements of 2.5 time constants."""
    T_lag, T, E = 0.02, 0.15, 3
    M = pyo.ConcreteModel()
    M.t = ContinuousSet(bounds=(0.0, T), initialize=list(np.linspace(0.0, T, E + 1)))
    M.i = pyo.Set(initialize=range(2))
    M.x = pyo.Var(M.t, M.i, initialize=0.0)
    rhs = lambda t, time: [(1.0 - M.x[t, 0]) / T_lag, M.x[t, 0] - M.x[t, 1]]       # noqa: E731
    keys, points = collocate(M, M.t, M.x, rhs, ncp=2,
                             exact=lambda t, t0, dt: {0: 1.0 + (M.x[t0, 0] - 1.0) * math.exp(-dt / T_lag)})
    M.init = pyo.Constraint(M.i, rule=lambda M, i: M.x[M.t.first(), i] == (0.1, 0.0)[i])
    M.z = pyo.Var(initialize=1.0)
    M.obj = pyo.Objective(expr=M.z**2)
    assert IpoptSession(M, TIGHT, warm_start=False).solve().ok
    X = np.array([[pyo.value(M.x[t, i]) for i in range(2)] for t in keys])
    x, q = ca.SX.sym("x", 2), ca.SX.sym("q", 1)
    f = ca.Function("f", [x, q], [ca.vertcat((q[0] - x[0]) / T_lag, x[0] - x[1])])
    fw = ForwardRadau(f, 2, exact=[(0, 0, T_lag)]).run(np.array([0.1, 0.0]), [[1.0]] * E, [T / E] * E)
    assert fw == pytest.approx(X, abs=1e-9)
    assert X[:, 0] == pytest.approx(1.0 - 0.9 * np.exp(-np.array(points) / T_lag), abs=1e-9)
