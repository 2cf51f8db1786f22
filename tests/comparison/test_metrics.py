"""Closed-loop metrics on a crafted trajectory whose figures are worked out by hand."""
import math
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

import vehicle as V
from comparison.metrics import longitudinal_slip, trajectory_metrics


def _frame(**over):
    cols = {
        "x": [0.0, 5.0, 10.0, 15.0], "y": [0.0, 0.5, 1.2, 2.0], "e_y": [3.0, -4.0, 0.0, 0.0],
        "r": [0.1, 0.2, 0.0, -0.1], "r_d": [0.0, 0.0, 0.0, 0.0],
        "alpha_fl": [0.01, -0.12, 0.0, 0.0], "alpha_fr": [0.0, 0.05, 0.0, 0.0],
        "alpha_rl": [0.0, 0.0, 0.03, 0.0], "alpha_rr": [0.0, 0.0, 0.0, 0.0],
        "trim_alpha": [0.05, 0.05, 0.05, 0.05], "RI": [0.1, -0.3, 0.0, 0.0],
        "margin_rear_slip": [0.01, -0.02, -1e-10, 0.0], "margin_yaw_rate": [0.5, 0.5, 0.5, 0.5],
        "margin_RI": [0.5, 0.5, 0.5, 0.5], "status": ["optimal", "max_iter", "optimal", "infeasible"],
    }
    cols.update(over)
    df = pd.DataFrame(cols)
    df.attrs["final_state"] = {"x": 20.0, "y": 3.0}
    return df


def _scenario():
    return SimpleNamespace(reference={"kind": "checkpoints", "checkpoints": [(10.0, 1.0), (18.0, 2.0)]},
                           bank=0.0, vehicle=V.load_vehicle("dallara_av21"), speed=50.0)


def test_figures_worked_out_by_hand():
    m = trajectory_metrics(_frame(), _scenario())
    assert m["rms_e_y"] == pytest.approx(2.5)                     # sqrt((9 + 16) / 4)
    assert m["max_abs_e_y"] == pytest.approx(4.0)
    assert m["checkpoint_error_1"] == pytest.approx(0.2)          # y at x = 10 is 1.2
    assert m["checkpoint_error_2"] == pytest.approx(0.6)          # between (15, 2.0) and the final (20, 3.0)
    assert m["rms_yaw_error"] == pytest.approx(math.sqrt(0.06 / 4))
    assert m["max_abs_yaw_error"] == pytest.approx(0.2)
    assert m["max_abs_alpha"] == pytest.approx(0.12)
    assert m["road_demand_alpha"] == pytest.approx(0.05)
    assert m["controller_added_alpha"] == pytest.approx(0.07)     # 0.12 beyond the trim's 0.05
    assert m["max_abs_RI"] == pytest.approx(0.3)
    assert m["violations_rear_slip"] == 1                         # -1e-10 is within rounding, not a violation
    assert m["worst_rear_slip"] == pytest.approx(0.02)
    assert m["violations_yaw_rate"] == 0 and m["worst_yaw_rate"] == 0.0
    assert m["final_y"] == 2.0 and m["final_r"] == -0.1            # the last logged step
    assert m["not_optimal"] == 2
    assert m["binding_constraint"] == "rear_slip"                 # the last step's margin is 0


def test_a_quantity_the_plant_does_not_report_is_missing_not_zero():
    nan = [np.nan] * 4
    m = trajectory_metrics(_frame(RI=nan, margin_RI=nan), _scenario())
    assert math.isnan(m["max_abs_RI"]) and math.isnan(m["violations_RI"]) and math.isnan(m["worst_RI"])
    assert m["violations_rear_slip"] == 1


def test_longitudinal_slip_normalizes_driving_by_the_wheel_and_braking_by_the_ground():
    """sigma = (R w - v)/v: driving sigma = 0.25 is kappa = 0.2 of the wheel's speed; braking
    sigma = -0.2 is kappa = -0.2 of the ground's."""
    df = pd.DataFrame({"sigma_fl": [0.25], "sigma_fr": [-0.2], "sigma_rl": [0.0], "sigma_rr": [1.0]})
    np.testing.assert_allclose(longitudinal_slip(df), [[0.2, -0.2, 0.0, 0.5]])


def test_closed_loop_cost_of_an_ev_loop_worked_out_by_hand():
    """The EV's closed-loop cost: Q on (v_y, r - r_d, phi, phi_dot, omega_w - u / R_w) at every row, R
    on the applied increments of the decisions (torque vectoring: the four torques; the steer, held by
    the driver, is no decision and its changes cost nothing), summed with explicit loops."""
    from comparison.metrics import closed_loop_cost
    from vehicle.scenarios import load_scenario
    sc = load_scenario("ev_torque_vectoring")
    p, s = sc.vehicle, sc.settings
    rows = [dict(u=22.0, v_y=0.1, r=0.2, r_d=0.15, phi=0.01, phi_dot=-0.02),
            dict(u=22.5, v_y=-0.3, r=0.1, r_d=0.15, phi=0.0, phi_dot=0.05),
            dict(u=21.0, v_y=0.0, r=-0.05, r_d=0.0, phi=-0.02, phi_dot=0.0)]
    omegas = [(70.0, 71.0, 69.0, 72.0), (72.0, 72.0, 70.0, 73.0), (66.0, 65.0, 67.0, 66.5)]
    torques = [(10.0, 20.0, 30.0, 40.0), (15.0, 20.0, 25.0, 50.0), (15.0, 10.0, 25.0, 45.0)]
    steers = [0.01, 0.03, 0.02]
    for row, om, tq, st in zip(rows, omegas, torques, steers):
        for w, o, t in zip(("fl", "fr", "rl", "rr"), om, tq):
            row[f"omega_{w}"], row[f"torque_{w}"] = o, t
            row[f"steer_{w}"] = st if w in ("fl", "fr") else 0.0
    df = pd.DataFrame(rows)
    Q, R = list(s.Q), list(s.R)
    assert len(Q) == 8 and len(R) == 4 and s.actuators == "torque_vectoring"
    expect = 0.0
    for k, row in enumerate(rows):
        x = [row["v_y"], row["r"] - row["r_d"], row["phi"], row["phi_dot"]] + \
            [row[f"omega_{w}"] - row["u"] / p.R_w for w in ("fl", "fr", "rl", "rr")]
        expect += sum(q * v * v for q, v in zip(Q, x))
        if k:       # the first row has no increment
            prev = rows[k - 1]
            inc = [row[f"torque_{w}"] - prev[f"torque_{w}"] for w in ("fl", "fr", "rl", "rr")]
            expect += sum(r * d * d for r, d in zip(R, inc))
    from vehicle.problem import decision_map
    assert decision_map(s)[0] == ("torque_fl", "torque_fr", "torque_rl", "torque_rr")
    assert closed_loop_cost(df, sc) == pytest.approx(expect, rel=1e-12)
