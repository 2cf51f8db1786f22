"""The disturbance model, its Kalman filter and the dead time's queue (vehicle.disturbance), against
independent oracles: SciPy's ODE solver for the held disturbance, the actuators' own delay line for
the queue, a known constant disturbance on an exact linear plant for the filter."""
import dataclasses

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import vehicle as V
from vehicle.actuators import ActuatedPlant, Actuators
from vehicle.discretize import discretize_held, propagate
from vehicle.disturbance import (StateEstimator, check_detectable, command_pieces, disturbance_columns,
                                 disturbance_names, noise_of)
from vehicle.models import linear_model, operating_point
from vehicle.models.servo import with_servo
from vehicle.plant_interface import Start
from vehicle.problem import build_problem, decision_map
from vehicle.scenarios import load_scenario

SC = load_scenario("bmw_curve_06g")
P = SC.vehicle


def test_one_disturbance_per_dynamic_body_row_in_iso_roll_sign():
    states = ("e_y", "e_psi", "v_y", "r", "phi", "phi_dot", "servo_steer_front")
    assert disturbance_names(states) == ("lateral", "yaw", "roll")
    E = disturbance_columns(states, -1.0)          # the VHS model's roll is the ISO roll's negative
    assert E.tolist() == [[0, 0, 0], [0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 0], [0, 0, -1], [0, 0, 0]]
    ev = ("v_y", "r", "phi", "phi_dot", "omega_fl", "omega_fr", "omega_rl", "omega_rr")
    assert disturbance_names(ev) == ("lateral", "yaw", "roll", "wheel_fl", "wheel_fr", "wheel_rl", "wheel_rr")
    assert disturbance_columns(ev, 1.0)[4:, 3:].tolist() == np.eye(4).tolist()
    assert noise_of(disturbance_names(ev), (1.0, 2.0, 3.0, 4.0)).tolist() == [1, 2, 3, 4, 4, 4, 4]


def _model():
    x_p = V.Plant(P, V.make_tire(P)).state_vector(u=35.0, v_y=-0.5, r=0.15, phi=0.02)
    W0 = np.zeros(8)
    W0[1] = W0[3] = 0.015
    lm = linear_model(P, operating_point(P, x_p, W0, V.make_tire(P)), "front_steer", path=True)
    names, G = decision_map(SC.settings)
    return with_servo(lm, 0.05, G, np.array([1]), names), W0


def test_the_disturbance_is_held_exactly_over_the_sample():
    """B_d against SciPy integrating x_dot = A x + E_d d from 0 over dt (d constant)."""
    lm, _ = _model()
    E_d = disturbance_columns(lm.states, -1.0)
    _, Bd = discretize_held(lm, 0.05, E_d)
    d = np.array([0.7, -0.05, 0.3])
    ref = solve_ivp(lambda t, x: lm.A @ x + E_d @ d, (0, 0.05), np.zeros(len(lm.states)), rtol=1e-12, atol=1e-15)
    assert np.allclose(Bd @ d, ref.y[:, -1], rtol=1e-9, atol=1e-14)
    # a held disturbance over two pieces is the same as over one
    W = np.zeros(8)
    x0 = np.linspace(0.01, 0.07, len(lm.states))
    one = propagate(lm, x0, [(0.05, W)], extra=E_d, extra_value=d)
    two = propagate(lm, x0, [(0.02, W), (0.03, W)], extra=E_d, extra_value=d)
    assert np.allclose(one, two, rtol=1e-12, atol=1e-15)


class Recorder:
    """A plant that records what the actuators give it (the command the wheels see, over time)."""

    name = "recorder"

    def __init__(self):
        self.t, self.log = 0.0, []

    def reset(self, start, env=None):
        return np.zeros(1)

    def step(self, x, W, dt, env=None):
        self.log.append((self.t, dt, np.array(W)))
        self.t += dt
        return x

    def measure(self, x):
        return {}

    def report(self, x, W, env=None):
        return {}


@pytest.mark.parametrize("dead_time", [0.0, 0.02, 0.05, 0.07, 0.12])
def test_the_queue_is_the_actuators_delay_line(dead_time):
    """command_pieces over the last sample and over the dead time against what the actuators' own delay
    line (vehicle.actuators.ActuatedPlant, ideal servo) gives its plant, at every instant."""
    dt = 0.05
    rec = Recorder()
    plant = ActuatedPlant(rec, Actuators(steer_dead_time=dead_time), dt, max_step=1e-3)
    state = plant.reset(Start(speed=30.0), None)
    rng = np.random.default_rng(1)
    sent = [rng.normal(size=8) for _ in range(8)]
    for W in sent:
        state = plant.step(state, W, dt)

    def seen(t):       # what the plant got at time t (relative to the start of the run)
        for t0, h, W in rec.log:
            if t0 <= t < t0 + h:
                return W
        raise AssertionError(t)
    k = len(sent)                                  # "now" is sample k; history[-1] was sent at k-1
    for t_from, t_to in ((-dt, 0.0), (-2 * dt, -dt)):
        history = sent if t_from == -dt else sent[:-1]
        at = (k if t_from == -dt else k - 1) * dt
        for span_start, (span, W) in zip(np.cumsum([0.0] + [s for s, _ in command_pieces(history, dead_time, dt, -dt, 0.0)]),
                                          command_pieces(history, dead_time, dt, -dt, 0.0)):
            for frac in (0.1, 0.5, 0.9):
                t = at - dt + span_start + frac * span
                if t >= 0.2:                       # once the line is full
                    assert np.array_equal(seen(t), W), (dead_time, t)
    assert sum(s for s, _ in command_pieces(sent, dead_time, dt, 0.0, dead_time)) == pytest.approx(dead_time)
    with pytest.raises(ValueError, match="not known yet"):
        command_pieces(sent, dead_time, dt, 0.0, dead_time + dt)


def test_the_filter_finds_a_constant_disturbance_on_an_exact_linear_plant():
    """The plant is the model itself, discretized exactly with a disturbance d_true held; the filter,
    told nothing of d_true, converges to it (and the state estimate to the measurement)."""
    s = dataclasses.replace(SC.settings, dead_time=0.02)
    lm, W0 = _model()
    E_d = disturbance_columns(lm.states, -1.0)
    d_true = np.array([0.73, -0.04, 0.5])
    est = StateEstimator(P, s)
    x = np.zeros(len(lm.states))
    x[-1] = W0[1]
    W_prev = W0.copy()
    for k in range(300):
        W = W0.copy()
        W[1] = W[3] = W0[1] + 0.002 * np.sin(0.3 * k)          # a command that keeps the model moving
        xh, dh = est.update(lm, x, W_prev, 0.0, 0.0, True)
        # the plant over one sample: the command sent now acts after the dead time
        x = propagate(lm, x, [(0.02, W_prev), (0.03, W)], extra=E_d, extra_value=d_true)
        W_prev = W
    assert dh == pytest.approx(d_true, rel=1e-6, abs=1e-8)
    assert est.names == ("lateral", "yaw", "roll")


def test_an_undetectable_pair_is_refused():
    """Two disturbances on the same row cannot be told apart: the augmented pair is not detectable."""
    F = np.eye(3)
    F[0, 1] = F[0, 2] = 0.05          # x+ = x + 0.05 (d1 + d2), d+ = d
    C = np.array([[1.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match="not detectable"):
        check_detectable(F, C)
    check_detectable(F[:2, :2], C[:, :2])      # one of them alone is seen


def test_loop_state_round_trip():
    s = dataclasses.replace(SC.settings, dead_time=0.02)
    prob_args = (P, s, V.Plant(P, V.make_tire(P)).state_vector(u=35.0, v_y=-0.2), np.zeros(8), np.zeros(6))
    est = StateEstimator(P, s)
    for _ in range(4):
        build_problem(*prob_args, estimator=est)
    v = est.loop_state()
    assert v.size == 8 * len(est.history) + est.z.size
    est.set_loop_state(v * 2)
    assert np.array_equal(est.loop_state(), v * 2)
