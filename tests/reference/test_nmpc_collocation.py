"""The NMPC by collocation: its defect report against an independent integration, its starts (the forward
solve satisfies the NLP's own rows; a start that is not feasible still reaches the cold optimum), the
bridge's hinted translation against the plain one, the statuses, and the transcriptions against each other."""
import dataclasses

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import vehicle as V
from reference.ipopt_bridge import CompiledModel
from reference.nmpc import NMPC, plan_defect, state_scales
from vehicle.ops import SCALAR
from vehicle.problem import build_problem, paper_settings

pytestmark = pytest.mark.ipopt

DALLARA = V.load_vehicle("dallara_av21")
EV = V.load_vehicle("general_ev")


def _dallara(servo: float = 0.03, N: int = 10, **changes):
    """A Dallara problem off the line (0.8 m, sideslip, yaw) with a servo lagging 30 ms behind a steer."""
    s = paper_settings(DALLARA, path_model=True, N=N, steer_time_constant=servo, **changes)
    x = V.Plant(DALLARA, V.make_tire(DALLARA)).state_vector(u=50.0, y=0.8, v_y=-0.2, r=0.05)
    act = np.zeros(8)
    act[[1, 3]] = 0.01
    prob = build_problem(DALLARA, s, x, np.zeros(8), np.zeros(6), actuation=act if servo else None,
                         kappa=2e-3)
    return s, x, prob


def _ev():
    """The EV at 80 km/h in a 0.1 rad yaw-rate and sideslip transient, the paper's MPC: the wheel-spin poles."""
    s = paper_settings(EV)
    x = V.Plant(EV, V.make_tire(EV)).state_vector(u=80 / 3.6, v_y=-0.3, r=0.25)
    prob = build_problem(EV, s, x, np.zeros(8), np.zeros(8))
    return s, x, prob


def _independent_ends(nm, x0, W, speed, kappa, dt):
    """The plan's inputs integrated by scipy's Radau (rtol 1e-11) on the NMPC's equations in floats."""
    ends = [np.asarray(x0, float)]

    def f(t, y, k):
        d = nm.derivatives(dict(zip(nm.states, y)), list(W[k]), speed, kappa[k], SCALAR)
        return [float(d[s]) for s in nm.states]
    for k in range(len(kappa)):
        sol = solve_ivp(f, (0.0, dt), ends[-1], method="Radau", rtol=1e-11, atol=1e-13, args=(k,))
        ends.append(sol.y[:, -1])
    return np.array(ends)


@pytest.mark.parametrize("case", ["dallara_servo", "ev"])
def test_plan_defect_is_the_plans_error_against_an_independent_integration(case):
    """The defect each solve reports equals the largest state error, over the state's scale, of the plan's
    inputs re-integrated by scipy (not the CVODES the NMPC uses), and a plan moved off by a known amount at
    one sample reports that amount."""
    s, x, prob = _dallara() if case == "dallara_servo" else _ev()
    nm = NMPC(prob_vehicle := (DALLARA if case != "ev" else EV), s, warm_start=False)
    sol = nm.solve(prob, x)
    assert sol.ok
    x0 = nm.initial_state(x, 0.0, 0.0, prob.x0[prob.info["servo"]["states"]] if "servo" in prob.info else None)
    W = prob.W0 + prob.increments(sol.u) @ nm.G.T
    ends = _independent_ends(nm, x0, W, prob.info["speed"], prob.kappa, prob.dt)
    scales = state_scales(nm, prob.info["speed"])
    theirs = (np.abs(ends - sol.x) / scales).max()
    assert 0.0 < sol.defect < 1e-4
    assert sol.defect == pytest.approx(theirs, rel=1e-3, abs=1e-9)
    moved = sol.x.copy()
    moved[4, 3] += 0.5 * scales[3]
    got = plan_defect(nm, x0, prob.W0, prob.increments(sol.u), moved, prob.info["speed"], prob.kappa, prob.dt)
    assert got == pytest.approx(0.5, abs=1e-3)
    assert prob_vehicle is nm.p


@pytest.mark.parametrize("case", ["dallara_servo", "ev"])
def test_forward_start_satisfies_the_nlps_collocation_rows(case):
    """The start a plan gives (its inputs solved forward on the transcription's own equations) satisfies every
    collocation row and the closed-form servo rows of the compiled NLP."""
    s, x, prob = _dallara() if case == "dallara_servo" else _ev()
    nm = NMPC(DALLARA if case != "ev" else EV, s, warm_start=False)
    u = np.tile(0.3 * prob.u_ub, (prob.N, 1))
    x0 = nm.initial_state(x, 0.0, 0.0, prob.x0[prob.info["servo"]["states"]] if "servo" in prob.info else None)
    W = prob.W0 + u @ nm.G.T
    z = nm._point(nm.forward(x0, W, prob.info["speed"], prob.kappa), u)
    g = np.asarray(nm.session.compiled.g(z, nm.parameter_vector(prob, x0, prob.info["speed"])), float).ravel()
    rows = g[nm._ig_x]
    assert np.abs(rows).max() < 1e-9
    # and a start that holds the states is far from it (the check can fail)
    g_cold = np.asarray(nm.session.compiled.g(nm._cold_start(x0), nm.parameter_vector(prob, x0, prob.info["speed"])),
                        float).ravel()
    assert np.abs(g_cold[nm._ig_x]).max() > 1e-3


def test_hinted_translation_is_the_plain_walk():
    """The bridge's translation through the model's CasADi function (hints) gives the same objective,
    constraints, Jacobian and Hessian as walking every Pyomo node, at a random point."""
    s, x, prob = _dallara()
    nm = NMPC(DALLARA, s, warm_start=False)
    assert nm._hints
    hinted, plain = nm.session.compiled, CompiledModel(nm.model)
    rng = np.random.default_rng(3)
    z = rng.normal(scale=0.05, size=hinted.n)
    p = nm.parameter_vector(prob, nm.initial_state(x, 0.0, 0.0, prob.x0[prob.info["servo"]["states"]]), 50.0)
    lam = rng.normal(size=hinted.m)
    for name, args in (("f", (z, p)), ("g", (z, p)), ("jac", (z, p)), ("hess", (z, p, lam, 1.0))):
        a = np.asarray(getattr(hinted, name)(*args).full())
        b = np.asarray(getattr(plain, name)(*args).full())
        assert a == pytest.approx(b, rel=1e-10, abs=1e-10), name


def test_a_start_that_is_not_feasible_reaches_the_cold_optimum():
    """From a plan far from the optimum (every increment at 60 % of its upper bound: off the soft constraints'
    feasible side), and from a shifted previous solution of another problem (its states not from this x0),
    Ipopt reaches the optimum of the cold start."""
    s, x, prob = _dallara(N=20, constraints=("rear_slip", "yaw_rate"))
    cold = NMPC(DALLARA, s, warm_start=False).solve(prob, x)
    assert cold.ok
    nm = NMPC(DALLARA, s, warm_start=False)
    bad = nm.solve(prob, x, guess=np.tile(0.6 * prob.u_ub, (prob.N, 1)))
    assert nm.last_start == "guess" and bad.ok
    span = prob.u_ub - prob.u_lb
    assert np.abs(bad.u - cold.u).max() / span.max() < 1e-6
    assert bad.cost == pytest.approx(cold.cost, rel=1e-7)
    # a shifted start from another problem's solution: the car 1.5 m to the other side
    nm = NMPC(DALLARA, s, warm_start=True)
    x_other = V.Plant(DALLARA, V.make_tire(DALLARA)).state_vector(u=50.0, y=-1.5, v_y=0.3, r=-0.1)
    _, _, other = _dallara(N=20, constraints=("rear_slip", "yaw_rate"))
    assert nm.solve(other, x_other).ok
    shifted = nm.solve(prob, x)
    assert nm.last_start == "shifted" and shifted.ok
    assert np.abs(shifted.u - cold.u).max() / span.max() < 1e-6


def test_statuses_are_ipopts_and_a_short_solve_is_flagged():
    """Ipopt's "acceptable" (a tolerance it cannot meet, an acceptable one it can) and its iteration limit
    are reported as such, not ok, and the controller flags the step and holds the actuation."""
    from comparison.controllers import _reference_step
    s, x, prob = _dallara()
    acceptable = NMPC(DALLARA, s, warm_start=False,
                      options={"tol": 1e-30, "acceptable_tol": 1e10, "acceptable_iter": 1}).solve(prob, x)
    assert acceptable.status == "acceptable" and not acceptable.ok
    limited = NMPC(DALLARA, s, warm_start=False, options={"max_iter": 2}).solve(prob, x)
    assert limited.status == "iteration_limit" and not limited.ok
    for sol in (acceptable, limited):
        step = _reference_step(prob, sol, 0.0, DALLARA)
        assert step.flags == ("failed",) and step.status == sol.status
        assert np.array_equal(step.command, prob.W0)


def test_collocation_and_rk4_agree_on_the_first_move_within_their_discretization_error():
    """The Dallara off the line (no servo; the NMPC before collocation was RK4 with 2 substeps): against a
    converged answer (collocation with 5 points, Radau IIA order 9: 4 points agree with it to 1e-13), the
    default collocation (1 element of 2 points per sample, order 3) is within 1e-4 of the steer range on the
    first move, its discretization error (measured 4e-5; 3 points: 2e-8), and RK4 with 2 substeps within
    1e-6 (measured 2e-7): the two transcriptions agree to the coarser one's error."""
    s, x, prob = _dallara(servo=0.0, N=20)
    s = dataclasses.replace(s, nmpc_defect_tol=0.0)
    sols = {"collocation": NMPC(DALLARA, s, warm_start=False).solve(prob, x),
            "collocation 1x3": NMPC(DALLARA, dataclasses.replace(s, nmpc_order=3), warm_start=False).solve(prob, x),
            "collocation 1x5": NMPC(DALLARA, dataclasses.replace(s, nmpc_order=5), warm_start=False).solve(prob, x),
            "rk4x2": NMPC(DALLARA, s, warm_start=False, substeps=2).solve(prob, x)}
    assert all(sol.ok for sol in sols.values())
    span = (prob.u_ub - prob.u_lb).max()
    diff = {k: float(np.abs(sol.u[0] - sols["collocation 1x5"].u[0]).max() / span) for k, sol in sols.items()}
    assert 1e-6 < diff["collocation"] < 1e-4 and diff["collocation 1x3"] < 1e-6, diff
    assert diff["rk4x2"] < 1e-6, diff
    assert np.abs(sols["collocation"].u[0] - sols["rk4x2"].u[0]).max() / span < 1e-4


def test_defect_after_a_bank_change_is_of_the_new_banks_equations():
    """A problem on another bank rebuilds the model, and the defect is measured on the new bank's equations
    (the independent integration at the new bank agrees)."""
    s, x, prob = _dallara(servo=0.0)
    nm = NMPC(DALLARA, s, warm_start=False)
    assert nm.solve(prob, x).ok
    banked = build_problem(DALLARA, s, x, np.zeros(8), np.zeros(6), bank=0.3, kappa=2e-3)
    sol = nm.solve(banked, x)
    assert sol.ok and nm._bank == pytest.approx(0.3)
    x0 = nm.initial_state(x, 0.0, 0.0, None)
    W = banked.W0 + banked.increments(sol.u) @ nm.G.T
    ends = _independent_ends(nm, x0, W, 50.0, banked.kappa, banked.dt)
    theirs = (np.abs(ends - sol.x) / state_scales(nm, 50.0)).max()
    assert sol.defect == pytest.approx(theirs, rel=1e-3, abs=1e-9) and sol.defect < 1e-4


def test_a_plan_above_the_defect_tolerance_is_solved_again_one_point_finer():
    """With a tolerance below the plan's defect the NMPC solves again with one collocation point more per
    element, from the first plan: the answer comes from the finer grid, its defect is smaller, both solves'
    iterations are counted; at tolerance 0 nothing is refined."""
    s, x, prob = _dallara(servo=0.0, N=20)
    plain = NMPC(DALLARA, dataclasses.replace(s, nmpc_defect_tol=0.0), warm_start=False).solve(prob, x)
    assert plain.ok and plain.grid == "1x2" and "refined" not in plain.message
    nm = NMPC(DALLARA, dataclasses.replace(s, nmpc_defect_tol=plain.defect / 10), warm_start=True)
    sol = nm.solve(prob, x)
    assert sol.ok and sol.grid == "1x3" and "refined from 1x2" in sol.message
    assert sol.defect < plain.defect / 10
    assert sol.iterations > plain.iterations          # the first solve's (the same cold start) and the refined one's
    fine = NMPC(DALLARA, dataclasses.replace(s, nmpc_order=3, nmpc_defect_tol=0.0), warm_start=False).solve(prob, x)
    assert np.abs(sol.u - fine.u).max() < 1e-7 and sol.cost == pytest.approx(fine.cost, rel=1e-8)
    # the next step: the refined NMPC starts from its own plan, shifted
    again = nm.solve(prob, x)
    assert again.grid == "1x3" and nm._fine.last_start == "shifted"
