"""Derived quantities against independent statements of the same physics."""
import math

import numpy as np

import pytest

import vehicle as V
from vehicle.params import GRAVITY


@pytest.mark.parametrize("a_y", [-6.0, 2.0, 8.0])
def test_rollover_index_is_the_steady_moment_balance(ev, a_y):
    # steady roll under lateral acceleration: k' phi = m_s h_s a_y
    p = ev
    phi = p.m_s * p.h_s * a_y / (p.k_phi - p.m_s * GRAVITY * p.h_s)
    # moment balance about the ground centre line of the whole car:
    # (F_zR - F_zL) T/2 = m_s a_y (h_R + h_s) + m_u a_y h_u + m_s g h_s phi
    transfer = 2 / p.track * (p.m_s * a_y * (p.h_R + p.h_s) + p.m_u * a_y * p.h_u + p.m_s * GRAVITY * p.h_s * phi)
    assert V.rollover_index(p, phi, 0.0) * p.m * GRAVITY == pytest.approx(transfer, rel=1e-12)
    loads = V.normal_loads(p, phi, 0.0)
    assert sum(loads.values()) == pytest.approx(p.m * GRAVITY)
    assert (loads["fr"] + loads["rr"]) - (loads["fl"] + loads["rl"]) == pytest.approx(transfer)


def test_desired_yaw_rate_and_bounds(ev):
    u = 80 / 3.6
    r_b = u * 0.15 / (ev.wheelbase + ev.k_us_d * u**2)
    assert V.desired_yaw_rate(ev, u, 0.15) == pytest.approx(r_b)
    assert V.desired_yaw_rate(ev, u, -0.15) == pytest.approx(-r_b)
    neutral = ev.replace(k_us_d=0.0)           # then the friction limit binds
    assert V.desired_yaw_rate(neutral, u, 0.15) == pytest.approx(GRAVITY / u)
    lo, hi = V.wheel_speed_bounds(ev, u)
    # exact bounds put the slip ratio (R_w w - u)/u at -lambda and lambda/(1-lambda)...
    assert (ev.R_w * lo - u) / u == pytest.approx(-ev.lambda_max)
    # ...and the braking slip (R_w w - u)/(R_w w) at -lambda for the upper one by symmetry
    assert (u - ev.R_w * hi) / (ev.R_w * hi) == pytest.approx(-ev.lambda_max)


def test_friction_circle_torque_is_a_torque(ev):
    fz, fy = 4000.0, 3000.0
    tq = V.friction_circle_torque(ev, fz, fy)
    assert tq == pytest.approx(ev.R_w * fz * math.sqrt(1 - (fy / fz) ** 2))
    assert V.friction_circle_torque(ev, fz, 0.0) == pytest.approx(ev.R_w * ev.mu_x * fz)
    assert V.friction_circle_torque(ev, fz, 2 * fz) == 0.0


def test_slip_angles_reduce_to_paper_eq2_at_small_angles(dallara):
    u, v, r = 50.0, 0.1, 0.02
    steer = dict.fromkeys(V.WHEELS, 0.01)
    alpha = V.slip_angles(dallara, u, v, r, steer)
    a = {"fl": dallara.l_f, "fr": dallara.l_f, "rl": -dallara.l_r, "rr": -dallara.l_r}
    for w in V.WHEELS:
        assert alpha[w] == pytest.approx(0.01 - (v + a[w] * r) / u, abs=1e-6)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_slip_limit_torque_holds_the_plants_wheels_at_the_slip_limit(sign):
    # independent of the formula: hold that torque on both rear wheels of the nonlinear plant
    # (straight, speed held) and let the wheels settle; their slip must be lambda_max
    from vehicle.problem import slip_limit_torques
    p = V.load_vehicle("general_ev")
    tire = V.make_tire(p)
    plant = V.Plant(p, tire, V.Environment(hold_speed=True))
    u = 22.0
    x = plant.state_vector(u=u)
    Fz = np.array([V.normal_loads(p, 0.0, 0.0)[w] for w in ("fl", "fr", "rl", "rr")])
    drive, brake = slip_limit_torques(p, tire, np.zeros(4), Fz)
    W = np.zeros(8)
    W[4] = W[6] = sign * (drive[2] if sign > 0 else brake[2])
    for _ in range(200):
        x = plant.step(x, W, 0.005)
    names = plant.states
    Rw = p.R_w * x[names.index("omega_rl")]
    kappa = (Rw - u) / max(Rw, u)
    assert kappa == pytest.approx(sign * p.lambda_max, rel=2e-3)


def test_array_slips_and_loads_equal_the_per_wheel_forms():
    # the linearization uses the vectorized forms; the NMPC and the plant use the per-wheel ones
    from vehicle.derived import normal_loads, slip_angles, slip_ratios, wheel_loads, wheel_slips
    p = V.load_vehicle("general_ev")
    wheels = ("fl", "fr", "rl", "rr")
    steer = np.array([0.03, 0.025, -0.002, 0.001])
    omega = np.array([55.0, 57.0, 52.0, 56.5])
    alpha, sigma = wheel_slips(p, 22.0, 0.4, 0.3, steer, omega)
    a_ref = slip_angles(p, 22.0, 0.4, 0.3, dict(zip(wheels, steer)))
    s_ref = slip_ratios(p, 22.0, 0.4, 0.3, dict(zip(wheels, steer)), dict(zip(wheels, omega)))
    assert np.allclose(alpha, [a_ref[w] for w in wheels], rtol=1e-14, atol=0)
    assert np.allclose(sigma, [s_ref[w] for w in wheels], rtol=1e-14, atol=0)
    loads = wheel_loads(p, 0.02, -0.1, 0.3)
    ref = normal_loads(p, 0.02, -0.1, 0.3)
    assert np.allclose(loads, [ref[w] for w in wheels], rtol=1e-14, atol=0)


def test_speed_check_and_yaw_rate_bound_at_their_edges(ev):
    from vehicle.derived import MIN_SPEED, check_speed, wheel_loads, wheel_speed_bounds, yaw_rate_bound
    assert check_speed(MIN_SPEED) == MIN_SPEED                      # the minimum itself is accepted
    with pytest.raises(ValueError, match=r"speed = 0.5 m/s is below the models' minimum 1.0 m/s"):
        check_speed(0.5)
    with pytest.raises(ValueError, match="u_0 must be finite, got nan"):
        check_speed(float("nan"), "u_0")
    assert yaw_rate_bound(ev, 20.0) == pytest.approx(ev.mu_y * 9.81 / 20.0)
    # the paper's band u/R_w (1 -+ lambda) beside the exact one
    w0 = 20.0 / ev.R_w
    assert wheel_speed_bounds(ev, 20.0, exact=False) == pytest.approx(((1 - ev.lambda_max) * w0, (1 + ev.lambda_max) * w0))
    assert wheel_speed_bounds(ev, 20.0) == pytest.approx(((1 - ev.lambda_max) * w0, w0 / (1 - ev.lambda_max)))
    np.testing.assert_array_equal(wheel_loads(ev, 0.01, 0.0), wheel_loads(ev, 0.01, 0.0, 0.0))   # flat by default
    assert V.desired_yaw_rate(ev, 20.0, 0.0) == 0.0


def test_friction_circle_torque_worked_out(ev):
    """R_w mu_x F_z sqrt(1 - (F_y/(mu_y F_z))^2), the ratio clipped to [-1, 1] on both sides."""
    from vehicle.derived import friction_circle_torque
    p = ev.replace(mu_x=0.8, mu_y=1.1)
    Fz = np.array([4000.0, 4000.0, 4000.0, 4000.0])
    Fy = np.array([0.0, 2200.0, -2200.0, -9000.0])
    ratio = np.clip(Fy / (1.1 * Fz), -1, 1)
    np.testing.assert_allclose(friction_circle_torque(p, Fz, Fy), p.R_w * 0.8 * Fz * np.sqrt(1 - ratio**2))
    assert friction_circle_torque(p, Fz, Fy)[3] == 0.0             # beyond the circle: no torque, not NaN


def test_rear_slip_and_checkpoint_steer_worked_out(dallara):
    from vehicle.derived import checkpoint_steer, rear_slip
    assert rear_slip(dallara, 50.0, 0.5, 0.2) == pytest.approx((-0.5 + dallara.l_r * 0.2) / 50.0)
    # toward a checkpoint 100 m ahead, 10 m left, less the side-slip angle v_y/u
    assert checkpoint_steer(100.0, 10.0, 0.5, 50.0) == pytest.approx(math.atan2(10.0, 100.0) - 0.01)
    assert checkpoint_steer(-1.0, 0.0, 0.0, 50.0) == pytest.approx(math.pi)       # behind: atan2, not atan
