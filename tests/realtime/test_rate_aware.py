"""The rate-aware MPC: the same problem for the realtime QP, the CFTOC and the NMPC; its rate and
bound rows bind where built to; dead time predicted over; the road car at its actuators' limits."""
import dataclasses

import numpy as np
import pytest

import vehicle as V
from realtime import RealtimeMPC
from vehicle.problem import build_problem
from vehicle.scenarios import load_scenario

from tests.tolerances import TOL

RATE = 0.4


@pytest.fixture(scope="module")
def road():
    sc = load_scenario("bmw_double_lane_change_06g_rate_unaware")
    p = sc.vehicle
    s = dataclasses.replace(sc.settings, steer_rate_max=RATE)
    return p, s, V.Plant(p, V.make_tire(p))


def test_increments_and_decisions_are_inverse(road):
    p, s, plant = road
    W = np.zeros(8)
    W[1] = W[3] = 0.01
    act = W.copy()
    act[1] = act[3] = 0.004
    prob = build_problem(p, s, plant.state_vector(u=35.0, y=0.5), W, np.zeros(6), actuation=act)
    rate = prob.info["rate"]
    assert prob.states[-1] == "increment_steer_front" and prob.x0[-1] == pytest.approx(-0.006)
    assert prob.u_ub[rate["rows"]] == pytest.approx(RATE * s.dt)
    u = np.random.default_rng(1).normal(size=(s.N, prob.m)) * 0.01
    inc = prob.increments(u)
    assert inc[0, 0] == pytest.approx(-0.006 + u[0, 0]) and np.allclose(prob.decisions_of(inc), u)
    # the augmented model moves the increment state as the running sum (an independent simulation)
    X = prob.simulate(u)
    assert np.allclose(X[1:, -1], inc[:, 0], atol=1e-15)


@pytest.mark.ipopt
def test_rate_aware_qp_matches_cftoc_and_its_rows_bind(road):
    """A 0.5 m offset asks for more steer rate than 0.4 rad/s: the first rates sit on the bound, both
    solvers agree, and the applied increments never change faster than the rate."""
    from reference.cftoc import CFTOC
    p, s, plant = road
    x = plant.state_vector(u=35.0, y=0.5)
    mpc = RealtimeMPC(p, s, tol=1e-9)
    out = mpc.step(x, np.zeros(8), np.zeros(6))
    sol = CFTOC().solve(out.problem)
    span = out.problem.u_ub - out.problem.u_lb
    assert sol.status == "optimal" and np.abs(out.plan_u - sol.u).max() / span.max() < 1e-8
    rates = np.diff(np.concatenate([[0.0], out.problem.increments(out.plan_u)[:, 0]])) / s.dt
    assert np.abs(rates).max() <= RATE * (1 + 1e-9) and np.isclose(abs(rates[0]), RATE, rtol=1e-6)
    # without the rate limit the first move is far beyond it
    free = RealtimeMPC(p, dataclasses.replace(s, steer_rate_max=None)).step(x, np.zeros(8), np.zeros(6))
    assert abs(free.increment[1]) / s.dt > 2 * RATE


@pytest.mark.ipopt
def test_nmpc_keeps_the_rate_from_the_applied_steer(road):
    from reference.nmpc import NMPC
    p, s, plant = road
    x = plant.state_vector(u=35.0, y=0.5)
    W = np.zeros(8)
    W[1] = W[3] = 0.01
    act = np.zeros(8)           # the servo has not moved yet: the first rate counts from 0, not from W0
    prob = build_problem(p, s, x, W, np.zeros(6), actuation=act)
    sol = NMPC(p, s, speed=35.0).solve(prob, x)
    assert sol.status == "optimal"
    inc = prob.increments(sol.u)[:, 0] + W[1]          # absolute steer per stage
    change = np.diff(np.concatenate([[0.0], inc]))
    assert np.abs(change).max() <= RATE * s.dt * (1 + 1e-6)
    assert np.isclose(abs(change[0]), RATE * s.dt, rtol=1e-4)       # it binds, from the applied steer


def test_dead_time_starts_the_plan_where_the_held_command_leads(road):
    """The plan starts from the model's state after the dead time with the command on its way (W0):
    against the nonlinear plant itself over the 20 ms, read as model states (the straight line's e_y = y,
    e_psi = psi), to the linearization's error over 20 ms."""
    from vehicle.models import model_state, model_structure
    p, s, plant = road
    x = plant.state_vector(u=35.0, y=0.2, v_y=0.1, r=0.05)
    W = np.zeros(8)
    W[1] = W[3] = 0.01
    sd = dataclasses.replace(s, dead_time=0.02, steer_rate_max=None)
    prob = build_problem(p, sd, x, W, np.zeros(6))
    ahead = V.Plant(p, V.make_tire(p), max_step=1e-3).step(x, W, 0.02)    # an independent fine-step prediction
    struct = model_structure(p, 35.0, path=True)
    want, now = model_state(p, ahead, struct), model_state(p, x, struct)
    moved = np.maximum(np.abs(want - now), 1e-6)
    assert (np.abs(prob.x0 - want) / moved).max() < 0.02       # each state's move over the dead time, to 2 %
    none = build_problem(p, dataclasses.replace(sd, dead_time=0.0), x, W, np.zeros(6))
    assert not np.allclose(prob.x0, none.x0)


def test_road_car_at_its_actuator_limits():
    """Behind a 0.4 rad/s rate limit, 20 ms dead time and 50 ms lag: the MPC that knows them holds the
    0.6 g double lane change within 0.1 m of the line, closer than the one that does not, and the
    0.6 g curve within 0.05 m."""
    from comparison.closed_loop import run_closed_loop
    from comparison.metrics import trajectory_metrics
    out = {}
    for name in ("bmw_double_lane_change_06g", "bmw_double_lane_change_06g_rate_unaware", "bmw_curve_06g"):
        sc = load_scenario(name)
        df = run_closed_loop(sc, "realtime")
        out[name] = (df.attrs["status"], trajectory_metrics(df, sc))
    status, m = out["bmw_double_lane_change_06g"]
    assert status == "completed" and m["max_abs_e_y"] < 0.1 and m["not_optimal"] == 0
    unaware = out["bmw_double_lane_change_06g_rate_unaware"][1]
    assert unaware["rms_e_y"] > 1.2 * m["rms_e_y"]
    status, m = out["bmw_curve_06g"]            # 15 s at 0.6 g behind the same actuators
    assert status == "completed" and m["max_abs_e_y"] < 0.05 and m["not_optimal"] == 0


@pytest.mark.parametrize("tie", [True, False])
@pytest.mark.parametrize("mode", ["paper", "trajectory"])
def test_front_slip_rows_are_the_front_slip_angle(road, tie, mode):
    """Each front-slip row of the rate-aware problem, at any augmented state, is the front slip angle
    worked out by hand, alpha = (delta0 + increment) - (v_y + l_f r) / u, against +-alpha_front_max;
    with the front steers tied or each its own decision, and along a previous plan (stages that differ)."""
    p, s, plant = road
    cons = s.constraints if "front_slip" in s.constraints else s.constraints + ("front_slip",)
    s2 = dataclasses.replace(s, constraints=cons, tie_front_steer=tie, linearization=mode,
                             R=s.R if tie else tuple(s.R) * 2)
    W = np.zeros(8)
    W[1], W[3] = (0.012, 0.012) if tie else (0.012, 0.007)
    x = plant.state_vector(u=35.0, v_y=0.3, r=0.1)
    prob = build_problem(p, s2, x, W, np.zeros(6))
    if mode == "trajectory":           # along the first problem's own prediction: stages differ
        u_prev = np.zeros((s2.N, prob.m))
        prob = build_problem(p, s2, x, W, np.zeros(6), previous_plan=(prob.simulate(u_prev), u_prev, W))
        assert not prob.info["time_invariant"] and prob.info["linearization"] == "trajectory"
    assert prob.Ed.shape == (s2.N, prob.n, 8)            # every stage's input map augmented too
    u_speed, amax = prob.info["speed"], p.alpha_front_max
    rows = [c for c, name in enumerate(prob.constraint_names) if name.startswith("front_slip_")]
    assert len(rows) == (1 if tie else 2)
    rng = np.random.default_rng(3)
    for _ in range(3):
        X = rng.normal(size=prob.n) * 0.05
        for c in rows:
            which = prob.constraint_names[c].removeprefix("front_slip_")
            dec = "steer_front" if which == "front" else f"steer_{which}"
            delta0 = W[1] if which in ("front", "fl") else W[3]
            inc = X[prob.states.index(f"increment_{dec}")]
            alpha = delta0 + inc - (X[prob.states.index("v_y")] + p.l_f * X[prob.states.index("r")]) / u_speed
            h = prob.H[c] @ X
            assert h - prob.h_lb[c] == pytest.approx(alpha + amax, abs=1e-12)
            assert prob.h_ub[c] - h == pytest.approx(amax - alpha, abs=1e-12)


@pytest.mark.parametrize("weight", [0.0, 2.0])
def test_rate_form_weights_and_dare_terminal(road, weight):
    """The rate-aware weights: the increment states carry R (the steer's weight moves to them), the
    rate decision carries steer_rate_weight / dt^2, or a floor of 1e-6 R when that is 0; with P =
    "dare" the terminal weight solves the augmented model's Riccati equation (its residual, here)."""
    p, s, plant = road
    s2 = dataclasses.replace(s, steer_rate_weight=weight, P="dare")
    prob = build_problem(p, s2, plant.state_vector(u=35.0, y=0.3), np.zeros(8), np.zeros(6))
    rows = prob.info["rate"]["rows"]
    R_inc = np.asarray(s.R, float)[rows]
    expect = weight / s.dt**2 if weight else 1e-6 * R_inc
    assert np.allclose(np.diag(prob.R)[rows], expect, rtol=1e-12)
    n0 = prob.n - len(rows)
    assert np.allclose(np.diag(prob.Q)[n0:], R_inc, rtol=1e-12)
    A, B, Q, R, P = prob.A[0], prob.B[0], prob.Q, prob.R, prob.P
    BP = B.T @ P
    resid = A.T @ P @ A - P - A.T @ P @ B @ np.linalg.solve(R + BP @ B, BP @ A) + Q
    assert np.abs(resid).max() <= 1e-8 * np.abs(P).max()
    assert prob.Ed.shape == (s.N, prob.n, 8)
