"""Linear models against the nonlinear plant and against closed-form oracles."""
import numpy as np
import pytest

import vehicle as V
from tests.tolerances import TOL
from vehicle.models import general_ev, vhs
from vehicle.params import GRAVITY


def _plant_jacobians(p, op_x, op_w, rows, bank=0.0):
    """Central-difference Jacobians of the plant derivative of ``rows`` wrt ``rows`` and W."""
    plant = V.Plant(p, V.make_tire(p), V.Environment(bank=bank))
    idx = [plant.states.index(n) for n in rows]

    def f(x, w):
        return plant.rhs_vector(x, w)[idx]

    Jx = np.zeros((len(rows), len(rows)))
    for j, i in enumerate(idx):
        h = 1e-6 * max(1.0, abs(op_x[i]))
        e = np.zeros_like(op_x)
        e[i] = h
        Jx[:, j] = (f(op_x + e, op_w) - f(op_x - e, op_w)) / (2 * h)
    Jw = np.zeros((len(rows), 8))
    for j in range(8):
        h = 1e-6 if j % 2 else 1e-3
        e = np.zeros(8)
        e[j] = h
        Jw[:, j] = (f(op_x, op_w + e) - f(op_x, op_w - e)) / (2 * h)
    return Jx, Jw


def _assert_close(name, got, want, rel):
    scale = np.maximum(np.abs(want), 1e-3 * np.max(np.abs(want)))
    err = np.abs(got - want) / scale
    i = np.unravel_index(np.argmax(err), err.shape)
    assert err[i] <= rel, f"{name}{i}: linear {got[i]:.9g} vs plant FD {want[i]:.9g} (rel {err[i]:.2e})"


@pytest.mark.parametrize("speed", [15.0, 22.22, 35.0])
def test_ev_linear_model_is_the_plant_jacobian(ev, speed):
    op = V.straight_operating_point(ev, speed)
    m = V.linear_model(ev, op, actuators="all")
    x0 = V.Plant(ev, V.make_tire(ev)).state_vector(u=speed)
    Jx, Jw = _plant_jacobians(ev, x0, op.actuation, general_ev.STATES)
    _assert_close("A", m.A, Jx, TOL["jacobian_rel"])
    _assert_close("E", m.E, Jw, TOL["jacobian_rel"])
    # affine term: the linear model reproduces the plant derivative at the point
    f0 = V.Plant(ev, V.make_tire(ev)).rhs_vector(x0, op.actuation)[4:]
    lin0 = m.derivative(V.model_state(ev, x0, m), op.actuation)
    assert np.allclose(lin0, f0, atol=1e-6)


@pytest.mark.parametrize("speed", [30.0, 50.0, 60.0])
def test_vhs_linear_model_is_the_plant_jacobian(dallara, speed):
    op = V.straight_operating_point(dallara, speed)
    rows = ("y", "v_y", "r", "phi", "phi_dot")
    x0 = V.Plant(dallara, V.make_tire(dallara)).state_vector(u=speed)
    Jx, Jw = _plant_jacobians(dallara, x0, op.actuation, rows)
    S = np.diag([1, 1, 1, vhs.ROLL_SIGN, vhs.ROLL_SIGN])  # plant ISO roll -> model roll
    for path in (False, True):
        m = V.linear_model(dallara, op, actuators="all", path=path)
        A, E = m.A, m.E
        if path:  # drop e_psi: the plant's psi column also feeds y_dot (u sin psi)
            keep = [0, 2, 3, 4, 5]
            assert A[0, 1] == pytest.approx(speed) and A[1, 3] == 1.0 and m.C_kappa[1] == -speed
            A, E = A[np.ix_(keep, keep)], E[keep]
        _assert_close("A", A, S @ Jx @ S, TOL["jacobian_rel"])
        _assert_close("E", E[:, 1::2], (S @ Jw)[:, 1::2], TOL["jacobian_rel"])


def test_vhs_path_heading_row_matches_plant(dallara):
    plant = V.Plant(dallara, V.make_tire(dallara))
    x0 = plant.state_vector(u=50.0)
    h = 1e-7
    e = np.zeros_like(x0)
    e[plant.states.index("psi")] = h
    dy = (plant.rhs_vector(x0 + e, np.zeros(8)) - plant.rhs_vector(x0 - e, np.zeros(8)))[1] / (2 * h)
    assert dy == pytest.approx(50.0, rel=1e-9)


def _inverse_mass(A_F, B_F, rows, c_phi, col_fy=1, col_phid=None):
    """Columns of M^-1 for (lateral, roll) read off B_F (F_Y) and A_F (roll damping)."""
    return np.column_stack([B_F[rows, col_fy], A_F[rows, col_phid] / -c_phi])


@pytest.mark.parametrize("variant, symmetric", [("corrected", True), ("paper", False)])
def test_mass_matrix_symmetry(ev, dallara, variant, symmetric):
    A, B = general_ev.body_matrices(ev, 22.0, variant)
    Minv = _inverse_mass(A, B, [0, 3], ev.c_phi, col_phid=3)
    assert bool(np.isclose(Minv[0, 1], Minv[1, 0], rtol=1e-12)) is symmetric
    A, B, _ = vhs.body_matrices(dallara, 50.0, variant)
    Minv = _inverse_mass(A, B, [1, 4], dallara.c_phi, col_phid=4)
    assert bool(np.isclose(Minv[0, 1], Minv[1, 0], rtol=1e-12)) is symmetric
    if symmetric:  # and it is the inverse of [[m, +-m_s h_s], [+-m_s h_s, I]]
        M = np.linalg.inv(Minv)
        assert M[0, 0] == pytest.approx(dallara.m) and M[1, 1] == pytest.approx(dallara.I_xx_roll)
        assert abs(M[0, 1]) == pytest.approx(dallara.m_s * dallara.h_s)


@pytest.mark.parametrize("name", ["general_ev", "dallara_av21"])
@pytest.mark.parametrize("speed", [5.0, 15.0, 30.0, 50.0])
def test_steady_state_yaw_gain_of_bicycle_limit(name, speed):
    p = V.load_vehicle(name)
    op = V.straight_operating_point(p, speed, tire=V.make_tire(p, "linear"))
    m = V.linear_model(p, op, actuators="front_steer")
    keep = [i for i, s in enumerate(m.states) if s not in ("y",)]
    A = m.A[np.ix_(keep, keep)]
    b = m.E[keep][:, [1, 3]].sum(axis=1)  # both front wheels steer by delta
    x = np.linalg.solve(A, -b)           # steady state per unit steer
    r_gain = x[list(np.array(m.states)[keep]).index("r")]
    m_f, m_r = p.m * p.l_r / p.wheelbase, p.m * p.l_f / p.wheelbase
    K_us = m_f / (2 * p.C_alpha) - m_r / (2 * p.C_alpha)
    assert r_gain == pytest.approx(speed / (p.wheelbase + K_us * speed**2), rel=TOL["oracle"])


@pytest.mark.parametrize("bank", [0.1, 0.4])
def test_neutral_banking_speed_does_not_roll(dallara, bank):
    u = 50.0
    r = GRAVITY * bank / u
    x = np.array([0.0, 0.0, r, 0.0, 0.0])
    A, _, C = vhs.body_matrices(dallara, u, "corrected")
    xdot = A @ x + C * bank
    assert np.allclose(xdot[[1, 3, 4]], 0.0, atol=1e-12)
    A, _, C = vhs.body_matrices(dallara, u, "paper")   # the print rolls and slides
    assert np.abs((A @ x + C * bank)[[1, 4]]).max() > 1e-2
    # the nonlinear plant agrees: no tire force, u r = g sin(bank) -> no roll, no slide
    p = dallara
    plant = V.Plant(p, V.LinearTire(0.0, 0.0), V.Environment(bank=bank))
    xs = plant.state_vector(u=u, r=GRAVITY * np.sin(bank) / u)
    d = dict(zip(plant.states, plant.rhs_vector(xs, np.zeros(8))))
    assert abs(d["v_y"]) < 1e-12 and abs(d["phi_dot"]) < 1e-12


def test_ev_euler_unstable_zoh_stable(ev):
    m = V.linear_model(ev, V.straight_operating_point(ev, 80 / 3.6, torque=(0, 0, 100, 100)))
    rho = {meth: max(abs(np.linalg.eigvals(V.discretize(m, 0.1, meth).Ad))) for meth in ("euler", "zoh")}
    assert rho["euler"] > 1 > rho["zoh"]


def test_paper_variant_differs_where_errata_say(ev, dallara):
    op = V.straight_operating_point(ev, 22.22, torque=(0, 0, 100, 100))
    c, pr = V.linear_model(ev, op), V.linear_model(ev, op, variant="paper")
    assert c.A[0, 2] == pytest.approx(-pr.A[0, 2]) and c.A[0, 3] == pytest.approx(-pr.A[0, 3])
    assert np.all(pr.A[4:] == 0) and np.all(pr.E[4:] == 0)       # printed wheels never spin up
    assert np.abs(c.A[4:, 4:]).max() > 400                        # the ~-500 1/s wheel pole
    opd = V.straight_operating_point(dallara, 50.0)
    cd, pd = V.linear_model(dallara, opd), V.linear_model(dallara, opd, variant="paper")
    assert np.sign(cd.B[4, 1]) != np.sign(pd.B[4, 1])
    assert pd.C_phi[4] != 0 and cd.C_phi[4] == 0


@pytest.mark.parametrize("speed", [0.0, -3.0, 0.5, float("nan")])
def test_bad_speed_is_refused(ev, speed):
    with pytest.raises(ValueError, match="speed"):
        V.straight_operating_point(ev, speed)


def test_nan_inputs_are_refused(ev):
    plant = V.Plant(ev, V.make_tire(ev))
    x = plant.state_vector(u=20.0)
    w = np.zeros(8)
    w[3] = np.nan
    with pytest.raises(ValueError, match="not finite"):
        plant.step(x, w, 0.1)
    with pytest.raises(ValueError, match="not finite"):
        V.operating_point(ev, x, w)
    with pytest.raises(ValueError, match="dt"):
        V.discretize(V.linear_model(ev, V.straight_operating_point(ev, 20.0)), float("nan"))
    with pytest.raises(ValueError, match="variant"):
        V.linear_model(ev, V.straight_operating_point(ev, 20.0), variant="printed")


def test_constraint_margin_narrows_each_band_about_its_centre(ev):
    from vehicle.problem import SettingsError, build_problem, paper_settings
    plant = V.Plant(ev, V.make_tire(ev))
    x = plant.state_vector(u=22.0)
    W0 = np.zeros(8)
    ref = np.array([0, 0.1, 0, 0, *(4 * [22.0 / ev.R_w])])
    base = build_problem(ev, paper_settings(ev), x, W0, ref)
    tight = build_problem(ev, paper_settings(ev, constraint_margin=0.1), x, W0, ref)
    mid, half = (base.h_lb + base.h_ub) / 2, (base.h_ub - base.h_lb) / 2
    assert np.allclose(tight.h_lb, mid - 0.9 * half) and np.allclose(tight.h_ub, mid + 0.9 * half)
    assert tight.constraint_names == base.constraint_names
    with pytest.raises(SettingsError, match="constraint_margin"):
        paper_settings(ev, constraint_margin=0.7)


def _trajectory_case(p):
    """A trajectory-mode problem's inputs: a state, the previous step's W0 and a feasible previous plan."""
    from vehicle.problem import build_problem, paper_settings
    plant = V.Plant(p, V.make_tire(p))
    if p.model == "general_ev":
        s = paper_settings(p, linearization="trajectory")
        x = plant.state_vector(u=22.2, r=0.05, v_y=-0.1)
        W_prev = np.array([20.0, 0, -20.0, 0, 120.0, 0, 80.0, 0])
        ref = np.array([0, 0.1, 0, 0, *(4 * [22.2 / p.R_w])])
        scale = 30.0
    else:
        s = paper_settings(p, linearization="trajectory", path_model=True, N=20)
        x = plant.state_vector(u=50.0, y=0.3, r=0.01)
        W_prev = np.zeros(8)
        W_prev[1] = W_prev[3] = 0.002
        ref = np.zeros(6)
        scale = 0.0005
    first = build_problem(p, s, x, W_prev, ref)
    rng = np.random.default_rng(11)
    u_prev = scale * rng.normal(size=(s.N, first.m))
    return s, x, W_prev, ref, first, (first.simulate(u_prev), u_prev, W_prev)


@pytest.mark.parametrize("name", ["general_ev", "dallara_av21"])
def test_trajectory_stages_are_linearized_where_the_previous_plan_put_them(name):
    from vehicle.problem import build_problem, plant_state_from_model
    p = V.load_vehicle(name)
    s, x, W_prev, ref, first, plan = _trajectory_case(p)
    X, u_prev, _ = plan
    W0 = W_prev + first.G @ u_prev[0]                 # the closed loop applied the first increment
    prob = build_problem(p, s, x, W0, ref, previous_plan=plan)
    assert prob.info["linearization"] == "trajectory" and not prob.info["time_invariant"]
    tire = V.make_tire(p)
    for j in range(1, s.N):
        # by definition: stage j of this horizon is stage j + 1 of the previous plan, at its predicted
        # state and at the absolute actuation it planned there (about its own W0, not this step's)
        k = min(j + 1, s.N - 1)
        xs = plant_state_from_model(p, prob.states, X[min(j + 1, s.N)], x[V.plant_states(p).index("u")])
        op = V.operating_point(p, xs, W_prev + first.G @ u_prev[k], tire)
        d = V.discretize(V.linear_model(p, op, actuators=s.actuators, path=s.path_model), s.dt)
        assert np.allclose(prob.A[j], d.Ad, rtol=1e-9, atol=1e-12), j
        assert np.allclose(prob.Dd[j], d.Dd, rtol=1e-9, atol=1e-9), j


def test_a_previous_plan_that_needed_slack_is_not_linearized_along():
    from vehicle.problem import build_problem
    p = V.load_vehicle("general_ev")
    s, x, W_prev, ref, first, (X, u_prev, _) = _trajectory_case(p)
    bad = X.copy()
    w = first.states.index("omega_rl")
    bad[3, w] = first.h_ub[first.constraint_names.index("wheel_speed_rl")] * 1.01   # beyond the slip band
    prob = build_problem(p, s, x, W_prev, ref, previous_plan=(bad, u_prev, W_prev))
    assert prob.info["linearization"] == "paper (the previous plan needed slack)" and prob.info["time_invariant"]
    ok = build_problem(p, s, x, W_prev, ref, previous_plan=(X, u_prev, W_prev))
    assert ok.info["linearization"] == "trajectory"


def test_straight_operating_point_balances_the_wheel_torques(ev):
    """EV wheel speeds set where R_w f_x = Q at each wheel (on the tires the operating point then
    evaluates at zero slip angle), omega = u (1 + sigma) / R_w."""
    from vehicle.models import straight_operating_point
    torque = (150.0, 150.0, -80.0, 220.0)
    op = straight_operating_point(ev, 22.0, torque)
    assert np.allclose(ev.R_w * op.tires.F_x, torque, rtol=1e-8, atol=1e-6)
    assert np.allclose(op.omega, 22.0 * (1 + op.tires.sigma) / ev.R_w, rtol=1e-12)
    assert np.all(op.tires.sigma[[0, 1, 3]] > 0) and op.tires.sigma[2] < 0
