"""ZOH against an ODE solve of the continuous model; RK4 plant against solve_ivp."""
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import vehicle as V
from tests.tolerances import TOL


@pytest.mark.parametrize("name, speed, dt", [("general_ev", 22.22, 0.1), ("dallara_av21", 50.0, 0.05)])
def test_zoh_is_exact_for_held_inputs_and_affine_terms(name, speed, dt):
    p = V.load_vehicle(name)
    op = V.straight_operating_point(p, speed, torque=(0, 0, 100, 100) if name == "general_ev" else (0,) * 4)
    m = V.linear_model(p, op, actuators="all", path=name == "dallara_av21")
    d = V.discretize(m, dt)
    rng = np.random.default_rng(3)
    x0 = rng.normal(size=len(m.states)) * 0.1
    W0 = op.actuation + rng.normal(size=8) * np.tile([10, 0.01], 4)
    U = rng.normal(size=8) * np.tile([10, 0.01], 4)
    bank, kappa = 0.2, 0.004
    sol = solve_ivp(lambda t, x: m.derivative(x, W0, U, bank, kappa), (0, dt), x0, method="DOP853",
                    rtol=1e-13, atol=1e-13)
    want = sol.y[:, -1]
    got = d.step(x0, W0, U, bank, kappa)
    assert np.max(np.abs(got - want) / (np.abs(want) + 1e-3)) < TOL["zoh_vs_ode"]


def test_euler_is_first_order_taylor(dallara):
    m = V.linear_model(dallara, V.straight_operating_point(dallara, 50.0))
    d = V.discretize(m, 0.01, "euler")
    assert np.allclose(d.Ad, np.eye(5) + 0.01 * m.A) and np.allclose(d.Bd, 0.01 * m.B)


@pytest.mark.parametrize("name", ["general_ev", "dallara_av21"])
@pytest.mark.parametrize("tire", ["dugoff", "pacejka"])
def test_rk4_plant_matches_solve_ivp(name, tire):
    p = V.load_vehicle(name)
    env = V.Environment(bank=0.1 if name == "dallara_av21" else 0.0, hold_speed=name == "dallara_av21")
    plant = V.Plant(p, V.make_tire(p, tire), env)
    x0 = plant.state_vector(u=40.0 if name == "dallara_av21" else 22.0, v_y=0.2, r=0.05, phi=0.01)
    w = np.zeros(8)
    w[1] = w[3] = 0.02
    if name == "general_ev":
        w[4] = w[6] = 300.0
    dt, steps = 0.05, 10
    x = x0.copy()
    for _ in range(steps):
        x = plant.step(x, w, dt)
    sol = solve_ivp(lambda t, s: plant.rhs_vector(s, w), (0, dt * steps), x0, method="DOP853",
                    rtol=1e-11, atol=1e-11)
    ref = sol.y[:, -1]
    err = np.abs(x - ref) / (np.abs(ref) + 1.0)
    assert err.max() < TOL["rk4_vs_ode"], dict(zip(plant.states, err))
    # and the motion is not trivial: the car yawed and rolled
    assert abs(ref[plant.states.index("psi")]) > 1e-3 and abs(ref[plant.states.index("phi")]) > 1e-4


def test_plant_steady_turn_balances_forces(dallara):
    """Steady cornering on the flat: v_y_dot + u r = F_Y/m (the errata's steady state)."""
    plant = V.Plant(dallara, V.make_tire(dallara), V.Environment())
    x = plant.state_vector(u=15.0)  # below the critical speed (~22.7 m/s): a steady turn exists
    w = np.zeros(8)
    w[1] = w[3] = 0.01
    for _ in range(200):
        x = plant.step(x, w, 0.05)
    s = dict(zip(plant.states, x))
    diag = plant.diagnostics(x, w)
    assert diag["F_Y"] / dallara.m == pytest.approx(s["u"] * s["r"], rel=1e-4)
    assert diag["M_Z"] == pytest.approx(0.0, abs=1e-3 * abs(diag["F_Y"]))


def test_discrete_model_affine_term_defaults_to_a_flat_straight_road(dallara):
    """affine(W0) is Ed W0 + Dd (no bank, no curvature); each of them adds its own column."""
    from vehicle.discretize import discretize
    from vehicle.models import linear_model, straight_operating_point
    d = discretize(linear_model(dallara, straight_operating_point(dallara, 50.0), path=True), 0.05)
    W0 = np.linspace(-0.01, 0.01, 8)
    assert np.array_equal(d.affine(W0), d.Ed @ W0 + d.Dd)
    assert np.allclose(d.affine(W0, bank=0.1, kappa=2e-3), d.Ed @ W0 + d.Dd + 0.1 * d.Cd_phi + 2e-3 * d.Cd_kappa,
                       rtol=1e-15, atol=1e-18)
