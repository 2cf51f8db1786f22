"""The reference formulations against the realtime QP and against each other."""
import numpy as np
import pyomo.environ as pyo
import pytest

import vehicle as V
from comparison.crosscheck import crosscheck
from reference.cftoc import CFTOC
from reference.nmpc import NMPC
from vehicle.problem import build_problem, paper_settings

from tests.tolerances import TOL

pytestmark = pytest.mark.ipopt
DU_TOL, COST_TOL = TOL["crosscheck_du"], TOL["crosscheck_cost"]   # independent of comparison.crosscheck's own


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_rear_slip_constraint_binds_in_the_cftoc_and_the_nmpc(side):
    """A 3 m offset with a 0.02 rad rear-slip bound: the plan rides the bound on the side it turns to
    (a car 3 m left of the line turns right first: negative rear slip); the
    NMPC's nonlinear rear slip atan((-v_y + l_r r)/u) and the CFTOC's linear row both reach it."""
    p = V.load_vehicle("dallara_av21").replace(alpha_max=0.02)
    s = paper_settings(p, path_model=True, N=20, constraints=("rear_slip",), Q=(100.0, 30.0, 10.0, 10.0, 20.0, 5.0),
                       R=(1.0,), slack_penalty=1e9)
    x = V.Plant(p, V.make_tire(p)).state_vector(u=50.0, y=3.0 * side)
    prob = build_problem(p, s, x, np.zeros(8), np.zeros(6))
    cf = CFTOC().solve(prob)
    h = cf.x[1:] @ prob.H[0]
    assert cf.ok and (-side * h).max() == pytest.approx(0.02, abs=TOL["binding"]) and np.abs(h).max() <= 0.02 + TOL["binding"]
    nm = NMPC(p, s, substeps=2).solve(prob, x)
    assert nm.status == "optimal"
    i_v, i_r = nm.states.index("v_y"), nm.states.index("r")
    slip = np.arctan((-nm.x[1:, i_v] + p.l_r * nm.x[1:, i_r]) / 50.0)
    assert (-side * slip).max() == pytest.approx(0.02, abs=TOL["binding"]) and np.abs(slip).max() <= 0.02 + TOL["binding"]


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_yaw_rate_constraint_binds_in_the_cftoc_and_the_nmpc(side):
    """A 3 m offset with the yaw-rate bound mu g / u cut to 0.05 rad/s (mu_y = 0.255 at 50 m/s; linear
    tires, so the low mu bounds the yaw rate and not the forces): the plan turns back at the bound on
    the side it turns to, in the CFTOC's row and in the NMPC's r."""
    p = V.load_vehicle("dallara_av21").replace(mu_y=0.05 * 50.0 / 9.81)
    r_max = 0.05                      # mu_y g / u, computed here rather than by the code under test
    s = paper_settings(p, path_model=True, N=20, constraints=("yaw_rate",), Q=(100.0, 30.0, 10.0, 10.0, 20.0, 5.0),
                       R=(1.0,), slack_penalty=1e9)
    x = V.Plant(p, V.make_tire(p, "linear")).state_vector(u=50.0, y=3.0 * side)
    prob = build_problem(p, s, x, np.zeros(8), np.zeros(6), tire=V.make_tire(p, "linear"))
    cf = CFTOC().solve(prob)
    r = cf.x[1:, prob.states.index("r")]
    assert cf.ok and (-side * r).max() == pytest.approx(r_max, abs=TOL["binding"])
    assert np.abs(r).max() <= r_max + TOL["binding"]
    nm = NMPC(p, s, tire=V.make_tire(p, "linear"), substeps=2).solve(prob, x)
    assert nm.status == "optimal"
    rn = nm.x[1:, nm.states.index("r")]
    assert (-side * rn).max() == pytest.approx(r_max, abs=TOL["binding"]) and np.abs(rn).max() <= r_max + TOL["binding"]


def test_cftoc_agrees_with_realtime_qp_on_ltv_problems_of_both_paper_scenarios():
    """>= 50 LTV problems sampled along closed loops of the two paper scenarios."""
    per_d, _ = crosscheck("dallara_overtake_nominal", steps=90, every=3)
    per_e, _ = crosscheck("ev_torque_vectoring", steps=60, every=2)
    per = np.concatenate([per_d.index.values, per_e.index.values])
    assert len(per) >= 50
    for df in (per_d, per_e):
        assert (~df.time_invariant).sum() >= len(df) - 1        # LTV: trajectory linearization
        assert (df.reference_status == "optimal").all() and (df.realtime_status == "optimal").all()
        assert df.du_scaled.max() <= DU_TOL, df.du_scaled.idxmax()
        assert df.cost_gap.max() <= COST_TOL, df.cost_gap.idxmax()
    # a real check: the problems move the inputs, not just zeros
    assert per_d.cost_reference.max() > 1.0 and per_e.cost_reference.max() > 1.0


@pytest.mark.parametrize("linearization", ["jacobian", "jacobian_trajectory"])
def test_cftoc_agrees_with_realtime_qp_on_plant_jacobian_problems(linearization):
    """The plant-Jacobian stage models reach the CFTOC as the same matrices: the realtime QP
    matches it to 1e-8 of the input range (the issue's bar), on both vehicles."""
    for name, steps in (("dallara_overtake_nominal", 40), ("ev_torque_vectoring_limit", 30)):
        per, traj = crosscheck(name, steps=steps, every=5, linearization=linearization)
        assert (per.reference_status == "optimal").all() and (per.realtime_status == "optimal").all()
        assert per.du_scaled.max() <= 1e-8, (name, per.du_scaled.idxmax())
        assert per.cost_gap.max() <= COST_TOL
        assert traj.attrs["status"] == "completed"
        if linearization == "jacobian_trajectory":
            assert (~per.time_invariant).sum() >= len(per) - 1


def test_cftoc_objective_is_the_problem_cost_and_params_load_in_order():
    p = V.load_vehicle("dallara_av21")
    s = paper_settings(p, path_model=True)
    x = V.Plant(p, V.make_tire(p)).state_vector(u=50.0, y=0.5, r=0.12)
    prob = build_problem(p, s, x, np.zeros(8), np.zeros(6))
    ref = CFTOC()
    sol = ref.solve(prob)
    assert sol.ok
    # Ipopt's objective equals the problem's cost of the returned plan (slack exactness)
    assert sol.cost == pytest.approx(prob.cost(sol.u), rel=1e-9)
    assert np.allclose(sol.x, prob.simulate(sol.u), atol=1e-9)
    # the fast parameter vector is exactly what writing the Pyomo Params gives
    ref.load_params(prob)
    assert np.array_equal(ref.session.compiled.param_values(), ref.parameter_vector(prob))
    ref.sync_model()
    assert pyo.value(ref.model.x0[0]) == pytest.approx(prob.x0[0])


def test_nmpc_matches_cftoc_to_first_order():
    """Gap NMPC - CFTOC shrinks like eps^3: first-order agreement, and the
    second-order term vanishes by the car's mirror symmetry (odd dynamics)."""
    p = V.load_vehicle("dallara_av21")
    s = paper_settings(p, path_model=True, N=20, constraints=())
    plant = V.Plant(p, V.make_tire(p))
    nm, cf = NMPC(p, s, substeps=2), CFTOC()
    gaps, sizes = [], []
    for eps in (0.2, 0.1, 0.05):
        x = plant.state_vector(u=50.0, y=eps, v_y=-0.5 * eps, r=0.05 * eps)
        prob = build_problem(p, s, x, np.zeros(8), np.zeros(6))
        a, b = nm.solve(prob, x), cf.solve(prob)
        assert a.ok and b.ok
        gaps.append(np.abs(a.u - b.u).max())
        sizes.append(np.abs(b.u).max())
    slopes = np.log2(np.array(gaps[:-1]) / np.array(gaps[1:]))
    assert np.all((slopes > 2.7) & (slopes < 3.3)), slopes
    assert gaps[-1] / sizes[-1] < 1e-4


def test_nmpc_reports_failure_status():
    p = V.load_vehicle("dallara_av21")
    s = paper_settings(p, path_model=True, N=10)
    nm = NMPC(p, s, options={"max_iter": 1})
    x = V.Plant(p, V.make_tire(p)).state_vector(u=50.0, y=1.0, r=0.1)
    sol = nm.solve(build_problem(p, s, x, np.zeros(8), np.zeros(6)), x)
    assert sol.status == "iteration_limit" and not sol.ok and "iterations" in sol.message


def test_cftoc_agrees_with_qp_when_constraints_cannot_be_met():
    """Slack in use: both formulations carry the same L1 + quadratic slack price."""
    from realtime.backends import solve_problem
    p = V.load_vehicle("dallara_av21")
    s = paper_settings(p, path_model=True)
    x = V.Plant(p, V.make_tire(p)).state_vector(u=50.0, y=0.5, r=0.5)   # r far above mu g / u
    prob = build_problem(p, s, x, np.zeros(8), np.zeros(6))
    qp = solve_problem(prob, "osqp", eps_abs=1e-9, eps_rel=1e-9)
    ref = CFTOC().solve(prob)
    assert qp.ok and ref.ok and qp.slack.max() > 0.05
    span = prob.u_ub - prob.u_lb
    assert np.max(np.abs(qp.u - ref.u) / span) < DU_TOL
    assert ref.cost == pytest.approx(qp.objective, rel=COST_TOL)
    assert np.allclose(ref.slack, qp.slack, atol=1e-6)


def test_nmpc_path_kinematics_against_the_frenet_frame_and_the_linear_path_model():
    """The NMPC's e_y, e_psi dynamics on a curve: the Frenet-frame closed forms at a finite point
    (e_y' = u sin e_psi + v cos e_psi, e_psi' = r - kappa (u cos e_psi - v sin e_psi) / (1 - kappa e_y)),
    and their central differences at the line against the linear path model's entries (e_y' = v_y +
    u e_psi, e_psi' = r - u kappa), an implementation that shares none of this code."""
    from vehicle.models import linear_model, operating_point
    from vehicle.ops import SCALAR
    p = V.load_vehicle("dallara_av21")
    s = paper_settings(p, path_model=True, N=5)
    nm = NMPC(p, s)
    u, kap = 50.0, 2e-3
    W = [0.0] * 8

    def rhs(e_y, e_psi, v_y, r):
        xs = {"e_y": e_y, "e_psi": e_psi, "v_y": v_y, "r": r, "phi": 0.0, "phi_dot": 0.0}
        out = nm.derivatives(xs, W, u, kap, SCALAR)
        return float(out["e_y"]), float(out["e_psi"])
    e_y, e_psi, v, r = 0.8, 0.03, -0.4, 0.12
    dy, dpsi = rhs(e_y, e_psi, v, r)
    assert dy == pytest.approx(u * np.sin(e_psi) + v * np.cos(e_psi), rel=1e-13)
    assert dpsi == pytest.approx(r - kap * (u * np.cos(e_psi) - v * np.sin(e_psi)) / (1 - kap * e_y), rel=1e-13)
    # at the line: the linear path model's rows
    plant = V.Plant(p, V.make_tire(p))
    lin = linear_model(p, operating_point(p, plant.state_vector(u=u), np.zeros(8), V.make_tire(p)), path=True)
    i_y, i_psi = lin.states.index("e_y"), lin.states.index("e_psi")
    h = 1e-6
    for j, name in enumerate(("e_y", "e_psi", "v_y", "r")):
        hi, lo = [0.0] * 4, [0.0] * 4
        hi[j], lo[j] = h, -h
        d_hi, d_lo = rhs(*hi), rhs(*lo)
        col = lin.states.index(name)
        assert (d_hi[0] - d_lo[0]) / (2 * h) == pytest.approx(lin.A[i_y, col], abs=1e-6)
        # e_psi' depends on e_y through -kappa^2 u (the Frenet closed form), which the linear model drops
        extra = -kap**2 * u if name == "e_y" else 0.0
        assert (d_hi[1] - d_lo[1]) / (2 * h) == pytest.approx(lin.A[i_psi, col] + extra, abs=1e-8)
    # the curvature's own column: e_psi' = r - u kappa at the line
    assert rhs(0.0, 0.0, 0.0, 0.0)[1] == pytest.approx(lin.C_kappa[i_psi] * kap, rel=1e-12)


@pytest.mark.parametrize("path_model", [True, False])
def test_nmpc_costs_the_linear_models_states(path_model):
    """The NMPC's cost map lists the linear problem's states in its order, with or without the path
    model (its 5-state form: y, v_y, r, phi, phi_dot)."""
    p = V.load_vehicle("dallara_av21")
    s = paper_settings(p, path_model=path_model, N=5)
    nm = NMPC(p, s)
    nm._build(0.0)
    plant = V.Plant(p, V.make_tire(p))
    prob = build_problem(p, s, plant.state_vector(u=50.0), np.zeros(8), np.zeros(6 if path_model else 5))
    assert tuple(nm._model_states) == tuple(prob.states)
