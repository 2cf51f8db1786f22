"""Offset-free tracking: the Kalman filter finds a disturbance injected into its own model, and a
controller whose stiffness is 30 % off settles on a steady curve with no offset."""
import dataclasses

import numpy as np
import pytest

import vehicle as V
from vehicle.disturbance import DisturbanceEstimator, disturbance_map, with_disturbance
from vehicle.problem import build_problem
from vehicle.scenarios import load_scenario


def test_estimator_finds_an_injected_disturbance(dallara):
    """The oracle: a true (d_a, d_r) added to the model's own prediction, the input held; the estimate
    converges to it, and the problem carries B_d d in its affine term."""
    from vehicle.problem import paper_settings
    s = paper_settings(dallara, path_model=True)
    plant = V.Plant(dallara, V.make_tire(dallara))
    x_plant = plant.state_vector(u=50.0)
    prob = build_problem(dallara, s, x_plant, np.zeros(8), np.zeros(6))
    d_true = np.array([0.3, -0.05])
    Bd = disturbance_map(prob.states, prob.dt)
    est = DisturbanceEstimator()
    x = prob.x0.copy()
    u0 = np.zeros(prob.m)
    for _ in range(300):
        p_k = dataclasses.replace(prob, x0=x)
        est.update(p_k)
        est.applied(with_disturbance(p_k, est.estimate), u0)
        x = prob.A[0] @ x + prob.B[0] @ u0 + prob.affine()[0] + Bd @ d_true     # the "plant"
    assert est.estimate == pytest.approx(d_true, rel=1e-3)
    shifted = with_disturbance(prob, d_true)
    assert np.allclose(shifted.affine()[0] - prob.affine()[0], Bd @ d_true)


def test_offset_free_removes_the_steady_offset_of_a_stiffness_error():
    from comparison.closed_loop import run_closed_loop
    sc = load_scenario("bmw_curve_06g")
    v = sc.vehicle
    plant = v.replace(C_alpha=v.C_alpha / 0.7, C_alpha_f=v.C_alpha_f / 0.7, C_alpha_r=v.C_alpha_r / 0.7)
    offset = {}
    for on in (True, False):
        s2 = sc.replace(settings=dataclasses.replace(sc.settings, offset_free=on))
        df = run_closed_loop(s2, "realtime", plant_params=plant)
        assert df.attrs["status"] == "completed"
        offset[on] = df[df.index > df.index[-1] - 5].e_y.abs().mean()
        assert ("disturbance_lateral" in df) == on
    assert offset[True] < 0.02 and offset[False] > 0.05
