"""The servo in the model (vehicle.models.servo) and the dead time's prediction, against independent
integrations: SciPy's ODE solver on the two systems written out by hand, and latstab's plant behind the
actuators' own servo and delay line (vehicle.actuators)."""
import dataclasses

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import vehicle as V
from vehicle.actuators import ActuatedPlant, Actuators, servo
from vehicle.plant_interface import Start
from vehicle.discretize import discretize
from vehicle.disturbance import StateEstimator
from vehicle.models import linear_model, model_state, model_structure, operating_point
from vehicle.models.servo import with_servo
from vehicle.problem import build_problem, decision_map
from vehicle.scenarios import load_scenario

SC = load_scenario("bmw_curve_06g")
P = SC.vehicle
TAU = 0.05


def _settings(**changes):
    return dataclasses.replace(SC.settings, offset_free=False, **changes)


def test_servo_model_is_the_vehicle_driven_by_a_first_order_lag():
    """One ZOH sample of the augmented model against SciPy integrating, as written by hand,
    x_dot = A x + E W(delta) + D with the front steers at delta, and delta_dot = (c - delta) / tau."""
    s = _settings(steer_time_constant=TAU)
    plant = V.Plant(P, V.make_tire(P))
    x_p = plant.state_vector(u=35.0, v_y=-0.4, r=0.12, phi=0.01)
    W0 = np.zeros(8)
    W0[1] = W0[3] = 0.012
    lm = linear_model(P, operating_point(P, x_p, W0, V.make_tire(P)), "front_steer", path=True)
    names, G = decision_map(s)
    aug = with_servo(lm, TAU, G, np.array([1]), names)
    assert aug.states == lm.states + ("servo_steer_front",)
    d = discretize(aug, s.dt)
    x0 = np.array([0.1, 0.01, -0.4, 0.12, -0.01, 0.0])
    delta0, c = 0.009, 0.015                  # the servo now, the command held over the sample
    W = W0.copy()
    W[1] = W[3] = c                            # the command: W0 plus the increment
    got = d.Ad @ np.concatenate([x0, [delta0]]) + d.Ed @ W0 + d.Bd @ (W - W0) + d.Dd

    def rhs(t, z):
        x, delta = z[:6], z[6]
        Wv = W0.copy()
        Wv[1] = Wv[3] = delta                  # the vehicle sees the servo's angle on both front wheels
        return np.concatenate([lm.A @ x + lm.E @ Wv + lm.D, [(c - delta) / TAU]])
    ref = solve_ivp(rhs, (0, s.dt), np.concatenate([x0, [delta0]]), rtol=1e-12, atol=1e-14).y[:, -1]
    assert np.allclose(got, ref, rtol=1e-9, atol=1e-12)
    assert got[-1] == pytest.approx(c + (delta0 - c) * np.exp(-s.dt / TAU), rel=1e-12)


def _queue_plant(dead_time):
    act = Actuators(steer_time_constant=TAU, steer_dead_time=dead_time)
    return ActuatedPlant(V.Plant(P, V.make_tire(P), max_step=1e-3), act, 0.05)


@pytest.mark.parametrize("dead_time, pending", [(0.02, [(0.02, -1)]), (0.07, [(0.02, -2), (0.05, -1)])])
def test_dead_time_prediction_follows_the_commands_on_their_way(dead_time, pending):
    """With a 50 ms servo and a dead time of 20 ms (or 70 ms: two commands on their way), the plan's
    first state against latstab's plant driven over the dead time through the servo by the commands on
    their way, worked out by hand (``pending``: durations and which command sent, -1 the last); the
    state now is where the actuators' own delay line and servo took the plant under the commands sent.
    What is left is the linear model's error over the dead time: about 1 % of the motion (the servo's
    angle exact); holding the servo's angle and then moving it at its rate, as before, left 1.8e-2."""
    s = _settings(steer_time_constant=TAU, dead_time=dead_time, steer_rate_max=None)
    plant = _queue_plant(dead_time)
    state = plant.reset(Start(speed=35.0, v_y=-0.3, r=0.1, phi=0.01, steer=0.01), V.Environment())
    est = StateEstimator(P, s)
    sent = []
    for c in (0.010, 0.013, 0.017):          # commands sent at the last three samples
        W = np.zeros(8)
        W[1] = W[3] = c
        sent.append(W)
        state = plant.step(state, W, 0.05)
    est.history = [w.copy() for w in sent[:-1]]     # update() appends this step's W0 (the last command) itself
    meas = plant.measure(state)
    names = V.plant_states(P)
    x_now = np.array([meas[n] for n in names])
    prob = build_problem(P, s, x_now, sent[-1], np.zeros(6), actuation=meas["actuation"], estimator=est)
    # the oracle: the inner plant and the servo over the dead time, the targets as worked out above
    inner, delta = x_now.copy(), np.asarray(meas["actuation"], float)[1::2]
    fine = V.Plant(P, V.make_tire(P), max_step=1e-3)
    for span, which in pending:
        for _ in range(int(round(span / 1e-3))):
            delta, mean = servo(delta, sent[which][1::2], TAU, np.inf, 1e-3)
            W = sent[which].copy()
            W[1::2] = mean
            inner = fine.step(inner, W, 1e-3)
    struct = model_structure(P, 35.0, path=True)
    want = np.concatenate([model_state(P, inner, struct), [delta[0]]])
    now = np.concatenate([model_state(P, x_now, struct), [meas["actuation"][1]]])
    err = np.abs(prob.x0 - want)
    assert err[-1] < 1e-15                                   # the servo's angle: exact
    assert np.linalg.norm(err) / np.linalg.norm(want - now) < 0.015
    assert (err / np.maximum(np.abs(want - now), 1e-6)).max() < 0.1


def test_servo_problem_predicts_the_plant_behind_its_servo():
    """Ten samples of the servo-aware problem's plan against latstab's plant behind a 50 ms servo (no
    rate limit, no dead time) under the same increments: the model's states to 3 % of their motion."""
    s = _settings(steer_time_constant=TAU, steer_rate_max=None, dead_time=0.0)
    plant = ActuatedPlant(V.Plant(P, V.make_tire(P), max_step=1e-3), Actuators(steer_time_constant=TAU), s.dt)
    from vehicle.trim import trim
    t = trim(P, V.make_tire(P), 35.0, 0.0, 0.0)
    x = plant.reset(Start(speed=35.0, steer=t.steer), V.Environment())
    W0 = np.zeros(8)
    m = plant.measure(x)
    xp = np.array([m[n] for n in V.plant_states(P)])
    prob = build_problem(P, s, xp, W0, np.zeros(6), actuation=m["actuation"])
    u = np.full((s.N, 1), 0.004)              # the front steer commanded 4 mrad over W0 throughout
    X = prob.simulate(u)
    seen = []
    for k in range(10):
        W = W0 + prob.G @ u[k]
        x = plant.step(x, W, s.dt)
        mk = plant.measure(x)
        seen.append(np.concatenate([model_state(P, np.array([mk[n] for n in V.plant_states(P)]), model_structure(P, 35.0, path=True)),
                                    [mk["actuation"][1]]]))
    seen = np.array(seen)
    motion = np.abs(seen - X[:1]).max(axis=0)
    err = np.abs(seen - X[1:11]).max(axis=0)
    assert (err / np.maximum(motion, 1e-9)).max() < 0.03
    assert X[1:, -1] == pytest.approx(0.004 * (1 - np.exp(-s.dt * np.arange(1, s.N + 1) / TAU)), rel=1e-9)
