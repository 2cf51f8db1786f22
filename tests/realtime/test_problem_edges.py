"""Edges of the step problem: the servo's predicted steers over a dead time with the front steers
separate, the jacobian mode kept when a stage hook is given, an actuation exactly at its limit, the
slack weights of the exact penalty, and a bad reference heading named."""
import dataclasses

import numpy as np
import pytest

import vehicle as V
from vehicle.problem import build_problem, paper_settings
from vehicle.scenarios import load_scenario


@pytest.fixture(scope="module")
def road():
    sc = load_scenario("bmw_double_lane_change_06g_rate_unaware")
    return sc.vehicle, sc.settings, V.Plant(sc.vehicle, V.make_tire(sc.vehicle))


def test_over_a_dead_time_each_front_servo_turns_at_most_at_its_rate(road):
    """Separate front steers 0.012 and 0.007 rad commanded, the servos at 0.004 and 0.001 rad: over a
    10 ms dead time at 0.4 rad/s each turns at most 0.004 rad, so the plan starts with the increments
    (0.004 + 0.004) - 0.012 and (0.001 + 0.004) - 0.007."""
    p, s, plant = road
    s2 = dataclasses.replace(s, steer_rate_max=0.4, dead_time=0.01, tie_front_steer=False, R=tuple(s.R) * 2)
    W = np.zeros(8)
    W[1], W[3] = 0.012, 0.007
    act = W.copy()
    act[1], act[3] = 0.004, 0.001
    prob = build_problem(p, s2, plant.state_vector(u=35.0, y=0.3), W, np.zeros(6), actuation=act)
    assert prob.states[-2:] == ("increment_steer_fl", "increment_steer_fr")
    assert prob.x0[-2:] == pytest.approx([0.008 - 0.012, 0.005 - 0.007], abs=1e-15)


def test_a_stage_hook_does_not_replace_the_plants_jacobian(dallara):
    """The realtime controller passes its compiled first stage (the paper's model); in the jacobian
    mode the problem is the plant's Jacobian whether or not the hook is given."""
    from realtime import kernel
    if not kernel.available():
        pytest.skip(f"no compiled kernel: {kernel.status}")
    s = paper_settings(dallara, path_model=True, linearization="jacobian")
    x = V.Plant(dallara, V.make_tire(dallara)).state_vector(u=50.0, v_y=0.2, r=0.05, phi=0.01)
    W = np.zeros(8)
    W[1] = W[3] = 0.01
    plain = build_problem(dallara, s, x, W, np.zeros(6), bank=0.1)
    hooked = build_problem(dallara, s, x, W, np.zeros(6), bank=0.1, stage=kernel.stage, zoh=kernel.zoh)
    for f in ("A", "B", "Ed", "Dd"):
        np.testing.assert_allclose(getattr(hooked, f), getattr(plain, f), rtol=1e-10, atol=1e-12)
    paper = build_problem(dallara, dataclasses.replace(s, linearization="paper"), x, W, np.zeros(6), bank=0.1)
    assert np.abs(paper.A[0] - plain.A[0]).max() > 1e-6           # the two modes differ here


def test_an_actuation_exactly_at_its_limit_is_accepted(ev):
    plant = V.Plant(ev, V.make_tire(ev))
    x = plant.state_vector(u=22.0)
    ref = np.array([0, 0.1, 0, 0, *(4 * [22.0 / ev.R_w])])
    W = np.zeros(8)
    W[0::2] = ev.Q_max
    W[1] = ev.delta_max
    build_problem(ev, paper_settings(ev), x, W, ref)
    W[1] = 1.01 * ev.delta_max
    with pytest.raises(ValueError, match="W0 steer_fl = .* is beyond the vehicle's delta_max"):
        build_problem(ev, paper_settings(ev), x, W, ref)


def test_the_slack_weights_are_the_penalty_over_each_bound(ev):
    """Each slack costs slack_penalty * s / bound plus slack_quadratic * slack_penalty * (s / bound)^2."""
    s = paper_settings(ev, slack_penalty=3e4, slack_quadratic=0.2)
    x = V.Plant(ev, V.make_tire(ev)).state_vector(u=22.0)
    prob = build_problem(ev, s, x, np.zeros(8), np.array([0, 0.1, 0, 0, *(4 * [22.0 / ev.R_w])]))
    bound = np.maximum(np.abs(prob.h_lb), np.abs(prob.h_ub))
    assert np.allclose(prob.rho, 3e4 / bound, rtol=1e-14)
    assert np.allclose(prob.rho_quadratic, 0.2 * 3e4 / bound ** 2, rtol=1e-14)


def test_a_bad_reference_heading_is_named(ev):
    x = V.Plant(ev, V.make_tire(ev)).state_vector(u=22.0)
    with pytest.raises(ValueError, match=r"^psi_ref must be a finite number, got nan$"):
        build_problem(ev, paper_settings(ev), x, np.zeros(8), np.zeros(8), psi_ref=float("nan"))
    with pytest.raises(ValueError, match=r"^psi_ref must be within \+-10000, got 20000.0$"):
        build_problem(ev, paper_settings(ev), x, np.zeros(8), np.zeros(8), psi_ref=2e4)
