"""Actuators: the servo's exact solution against an ODE solve; dead time, rate limit and lag on a plant."""
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import vehicle as V
from vehicle.actuators import ActuatedPlant, Actuators, servo
from vehicle.plant_interface import Start


@pytest.mark.parametrize("delta0, target, tau, rate, h", [
    (0.0, 0.1, 0.05, 0.4, 0.05),       # ramp the whole step
    (0.0, 0.01, 0.05, 0.4, 0.05),      # below the knee: a pure lag
    (0.02, -0.03, 0.05, 0.4, 0.3),     # ramp, then the lag
    (0.0, 0.01, 0.0, 0.4, 0.05),       # rate limiter alone: reaches the target within h
    (0.0, 0.1, 0.02, math.inf, 0.01),  # lag alone
])
def test_servo_is_the_exact_solution(delta0, target, tau, rate, h):
    def f(t, y):
        want = (target - y[0]) / tau if tau > 0 else math.copysign(rate, target - y[0]) if abs(target - y[0]) > 1e-12 else 0.0
        return [max(-rate, min(rate, want)), y[0]]
    sol = solve_ivp(f, (0, h), [delta0, 0.0], rtol=1e-11, atol=1e-13, max_step=h / 2000)
    end, mean = servo(np.array([delta0]), np.array([target]), tau, rate, h)
    assert end[0] == pytest.approx(sol.y[0, -1], abs=1e-8)
    assert mean[0] == pytest.approx(sol.y[1, -1] / h, abs=1e-8)


def test_actuated_plant_delays_limits_and_lags(dallara):
    plant = V.Plant(dallara, V.make_tire(dallara))
    act = Actuators(steer_time_constant=0.05, steer_rate_max=0.4, steer_dead_time=0.02)
    ap = ActuatedPlant(plant, act, dt=0.05)
    x = ap.reset(Start(speed=30.0), V.Environment())
    cmd = np.zeros(8)
    cmd[1] = cmd[3] = 0.05
    x = ap.step(x, cmd, 0.05)
    # 20 ms of dead time, then 30 ms of ramp at 0.4 rad/s (the error 0.05 rad is above the knee 0.02)
    assert ap.measure(x)["actuation"][1] == pytest.approx(0.4 * 0.03, rel=1e-9)
    for _ in range(10):
        x = ap.step(x, cmd, 0.05)
    assert ap.measure(x)["actuation"][1] == pytest.approx(0.05, abs=1e-4)
    # the ideal actuators leave the plant as it is
    ideal = ActuatedPlant(plant, Actuators(), dt=0.05)
    assert Actuators().ideal and not act.ideal
    x0 = plant.reset(Start(speed=30.0), V.Environment())
    xi = ideal.reset(Start(speed=30.0), V.Environment())
    assert np.allclose(ideal.step(xi, cmd, 0.05)[:x0.size], plant.step(x0, cmd, 0.05), atol=1e-9)


def test_dead_time_longer_than_a_sample_switches_at_its_remainder(dallara):
    """T_d = 0.07 s with dt = 0.05 s: a command sent at t = 0 reaches the servo at 0.07 s, 0.02 s into
    the second sample; with the rate limit alone (tau = 0, 0.4 rad/s) the servo has then turned
    0.4 * 0.03 = 0.012 rad by the second sample's end, and nothing before."""
    plant = V.Plant(dallara, V.make_tire(dallara))
    ap = ActuatedPlant(plant, Actuators(steer_time_constant=0.0, steer_rate_max=0.4, steer_dead_time=0.07), dt=0.05)
    assert ap.n_delay == 2
    x = ap.reset(Start(speed=30.0), V.Environment())
    cmd = np.zeros(8)
    cmd[1] = cmd[3] = 0.05
    x = ap.step(x, cmd, 0.05)
    assert ap.measure(x)["actuation"][1] == 0.0           # the command is still on its way
    x = ap.step(x, cmd, 0.05)
    assert ap.measure(x)["actuation"][1] == pytest.approx(0.4 * 0.03, rel=1e-9)
    x = ap.step(x, cmd, 0.05)
    assert ap.measure(x)["actuation"][1] == pytest.approx(0.4 * 0.08, rel=1e-9)
