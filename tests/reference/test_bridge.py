"""The Ipopt bridge: exact derivatives against finite differences of Pyomo's own values,
statuses reported as Ipopt gives them, the NL-file route guarded."""
import numpy as np
import pyomo.environ as pyo
import pytest

import vehicle as V
from reference import FormulationError, IpoptSession
from reference.ipopt_bridge import ROUTES, CompiledModel, nl_ipopt_available, solve_nl
from reference.nmpc import NMPC
from vehicle.problem import build_problem, paper_settings

pytestmark = pytest.mark.ipopt


def _nmpc_case():
    p = V.load_vehicle("dallara_av21")
    s = paper_settings(p, path_model=True, N=3)
    nm = NMPC(p, s, substeps=2)
    x = V.Plant(p, V.make_tire(p)).state_vector(u=45.0, y=0.4, psi=0.02, v_y=0.3, r=0.08, phi=0.01)
    prob = build_problem(p, s, x, np.zeros(8), np.zeros(6))
    return p, s, nm, prob, nm.parameter_vector(prob, nm.initial_state(x), 45.0)


def test_nmpc_dynamics_are_the_plants_rk4():
    """Compiled NMPC constraint values equal the numpy plant's RK4 (independent code path)."""
    p, s, nm, prob, pv = _nmpc_case()
    c, M = nm.session.compiled, nm.model
    rng = np.random.default_rng(5)
    pos = {id(v): i for i, v in enumerate(c.variables)}
    z = np.zeros(c.n)
    states = nm.states
    base = np.array([0.3, 0.02, 0.3, 0.08, 0.01, 0.05])
    for k in range(s.N + 1):
        for i in range(len(states)):
            z[pos[id(M.x[k, i])]] = base[i] * (1 + 0.2 * rng.normal())
    for k in range(s.N):
        z[pos[id(M.u[k, 0])]] = 0.02 * rng.normal()
    g = np.asarray(c.g(z, pv)).ravel()
    rows = {id(con): i for i, con in enumerate(c.constraints)}
    plant = V.Plant(p, V.make_tire(p), V.Environment(), max_step=s.dt / 2)
    names = plant.states
    for k in range(s.N):
        xk = {q: z[pos[id(M.x[k, i])]] for i, q in enumerate(states)}
        px = plant.state_vector(u=45.0, y=xk["e_y"], psi=xk["e_psi"], v_y=xk["v_y"], r=xk["r"], phi=xk["phi"],
                                phi_dot=xk["phi_dot"])
        W = np.zeros(8)
        W[1] = W[3] = z[pos[id(M.u[k, 0])]]
        nxt = plant.step(px, W, s.dt)           # same RK4, 2 substeps, numpy floats
        want = {q: nxt[names.index("y" if q == "e_y" else "psi" if q == "e_psi" else q)] for q in states}
        for i, q in enumerate(states):
            con = M.dynamics[k * len(states) + i + 1]
            resid = g[rows[id(con)]]            # x_{k+1} - RK4(x_k)
            assert resid == pytest.approx(z[pos[id(M.x[k + 1, i])]] - want[q], abs=1e-10), (k, q)


def test_nmpc_derivatives_match_finite_differences():
    p, s, nm, prob, pv = _nmpc_case()
    c = nm.session.compiled
    rng = np.random.default_rng(0)
    z = rng.normal(size=c.n) * 0.05
    h = 1e-6
    J = np.asarray(c.jac(z, pv).full())
    grad = np.asarray(c.grad(z, pv)).ravel()
    lam = rng.normal(size=c.m)
    Hl = np.asarray(c.hess(z, pv, lam, 1.0).full())
    H = Hl + np.tril(Hl, -1).T

    def lag_grad(zz):
        return np.asarray(c.grad(zz, pv)).ravel() + np.asarray(c.jac(zz, pv).full()).T @ lam

    f0 = float(c.f(z, pv))
    for j in range(c.n):
        e = np.zeros(c.n)
        e[j] = h
        fd_g = (np.asarray(c.g(z + e, pv)) - np.asarray(c.g(z - e, pv))).ravel() / (2 * h)
        fd_f = (float(c.f(z + e, pv)) - float(c.f(z - e, pv))) / (2 * h)
        assert np.allclose(J[:, j], fd_g, rtol=1e-5, atol=1e-6), j
        # central differences of f carry round-off ~ eps |f| / h
        assert grad[j] == pytest.approx(fd_f, rel=1e-5, abs=1e-6 + 100 * 2.2e-16 * abs(f0) / h)
        fd_h = (lag_grad(z + e) - lag_grad(z - e)) / (2 * h)
        assert np.allclose(H[:, j], fd_h, rtol=1e-4, atol=1e-5), j


@pytest.mark.parametrize("route", ROUTES)
def test_statuses_carry_ipopt_messages(route):
    m = pyo.ConcreteModel()
    m.x = pyo.Var(initialize=0.0)
    m.o = pyo.Objective(expr=(m.x - 3) ** 2)
    m.lo = pyo.Constraint(expr=m.x >= 1)
    m.hi = pyo.Constraint(expr=m.x <= 0)
    res = IpoptSession(m, route=route).solve()
    assert res.status == "infeasible" and not res.ok and "nfeasib" in res.message
    r = pyo.ConcreteModel()
    r.x = pyo.Var(range(2), initialize=-1.0)
    r.o = pyo.Objective(expr=(1 - r.x[0]) ** 2 + 100 * (r.x[1] - r.x[0] ** 2) ** 2)
    res = IpoptSession(r, {"max_iter": 2}, route=route).solve()
    assert res.status == "iteration_limit" and "Maximum number of iterations" in res.message
    res = IpoptSession(r, {"tol": 1e-30, "acceptable_tol": 1e-3, "acceptable_iter": 1, "max_iter": 300},
                       route=route).solve()
    assert res.status == "acceptable" and not res.ok        # acceptable is not optimal
    res = IpoptSession(r, route=route).solve()
    assert res.ok and np.allclose(res.x, [1, 1], atol=1e-7)


def test_both_ipopt_routes_solve_one_cftoc_alike_warm_and_cold():
    """The two routes run one NLP with one set of options: same iterations, same point."""
    from reference.cftoc import CFTOC
    p = V.load_vehicle("dallara_av21")
    s = paper_settings(p, path_model=True)
    x = V.Plant(p, V.make_tire(p)).state_vector(u=50.0, y=1.0, r=0.05)
    prob = build_problem(p, s, x, np.zeros(8), np.zeros(6))
    a, b = CFTOC(route="casadi"), CFTOC(route="cyipopt")
    for k in range(2):                         # the second solve is warm
        ra, rb = a.solve(prob), b.solve(prob)
        assert ra.ok and rb.ok and ra.iterations == rb.iterations
        np.testing.assert_allclose(ra.u, rb.u, rtol=1e-9, atol=1e-10)
    with pytest.raises(ValueError, match="Ipopt route must be one of"):
        IpoptSession(pyo.ConcreteModel(), route="ampl")


def test_parameter_dependent_bounds_are_refused():
    m = pyo.ConcreteModel()
    m.a = pyo.Param(initialize=1.0, mutable=True)
    m.x = pyo.Var(bounds=(0, m.a))
    m.o = pyo.Objective(expr=m.x)
    with pytest.raises(FormulationError, match="bound depending on a mutable Param"):
        CompiledModel(m)


def _nl_bug_model():
    """An MPC-like model whose named Expression holds a mutable Param at 0 (IPOPT_NOTES)."""
    m = pyo.ConcreteModel()
    m.x0 = pyo.Param(initialize=0.0, mutable=True)
    m.x = pyo.Var(range(3), initialize=0.0)
    m.force = pyo.Expression(expr=2.0 * (m.x[0] + m.x0))
    m.c1 = pyo.Constraint(expr=m.x[1] == m.force + 1)
    m.c2 = pyo.Constraint(expr=m.x[2] == m.force + 2)
    m.o = pyo.Objective(expr=sum((m.x[i] - 1) ** 2 for i in range(3)))
    return m


def test_nl_route_refuses_models_the_nl_writer_mangles():
    with pytest.raises(FormulationError, match="named Expression"):
        solve_nl(_nl_bug_model())


@pytest.mark.skipif(not nl_ipopt_available(), reason="no ipopt executable on this machine")
def test_nl_route_agrees_with_cyipopt_route():
    m = pyo.ConcreteModel()
    m.x0 = pyo.Param(initialize=0.0, mutable=True)
    m.x = pyo.Var(range(3), initialize=0.0)
    m.c1 = pyo.Constraint(expr=m.x[1] == 2.0 * (m.x[0] + m.x0) + 1)
    m.c2 = pyo.Constraint(expr=m.x[2] == 2.0 * (m.x[0] + m.x0) + 2)
    m.o = pyo.Objective(expr=sum((m.x[i] - 1) ** 2 for i in range(3)))
    ours = IpoptSession(m).solve()
    nl = solve_nl(m)
    assert np.allclose(ours.x, nl, atol=1e-7)
