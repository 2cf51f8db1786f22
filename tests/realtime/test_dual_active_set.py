"""The compiled dual active-set solver (realtime.kernel.dual_qp) against qpOASES and the KKT conditions.

qpOASES (through CasADi) is a different active-set code and serves as the oracle; the KKT
residual P z + q + A'y is formed here in numpy from the dense QP, independently of the C check.
"""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from realtime import kernel
from realtime.activeset import hessian_factor
from realtime.chain import SolveChain
from realtime.conic import CasadiConicBackend
from realtime.qp import CondensedQP, build_qp, stabilizing_gain, structure
from tests.realtime.test_controller import _active_yaw_problem, _dallara_case
from tests.tolerances import TOL
from vehicle.problem import build_problem

pytestmark = pytest.mark.skipif(not kernel.available(), reason=f"no compiled kernel: {kernel.status}")


def _kkt(qp, z, y):
    return np.abs(qp.H @ z + qp.g + qp.A.T @ y).max() / max(1.0, np.abs(qp.g).max())


def _random_qp(seed: int, N=4, m=2, c=2, curvature=True) -> CondensedQP:
    """A condensed-QP-shaped problem: dense PD Hvv, block lower-triangular rows, random bounds."""
    rng = np.random.default_rng(seed)
    nu, nc = N * m, N * c
    M = rng.normal(size=(nu, nu))
    Hvv = M @ M.T + 0.1 * np.eye(nu)
    tri = lambda r: np.kron(np.tril(np.ones((N, N))), np.ones((r, m)))
    Tv = (np.eye(nu) + 0.3 * rng.normal(size=(nu, nu))) * tri(m)
    HSu = rng.normal(size=(nc, nu)) * tri(c)
    g = np.concatenate([rng.normal(size=nu) * 5.0, rng.uniform(0.5, 5.0, size=nc)])   # [g_v, rho]
    width_u, width_h = rng.uniform(0.1, 2.0, size=nu), rng.uniform(0.05, 1.0, size=nc)
    mid_u, mid_h = rng.normal(size=nu) * 0.5, rng.normal(size=nc) * 0.5
    inf = np.full(nc, np.inf)
    lower = np.concatenate([mid_u - width_u, -inf, mid_h - width_h, np.zeros(nc)])
    upper = np.concatenate([mid_u + width_u, mid_h + width_h, inf, inf])
    Hss = rng.uniform(0.01, 1.0, size=nc) if curvature else np.zeros(nc)
    return CondensedQP(structure(N, m, c), Hvv, Hss, g, Tv, HSu, lower, upper, 0.0, None,
                       np.zeros(N * 3), np.zeros(nu))


@settings(max_examples=40, deadline=None, derandomize=True)
@given(st.integers(0, 2**31 - 1))
def test_dual_solves_random_condensed_qps_as_qpoases_does(seed):
    qp = _random_qp(seed)
    L, info = hessian_factor(qp)
    assert info == 0
    oracle = CasadiConicBackend("qpoases", tol=1e-12).solve(qp)
    assert oracle.status == "optimal"
    scale = max(1.0, abs(oracle.objective))
    # the full exact-penalty QP is strictly convex and always feasible: solved, every time
    rc, z, y, info = kernel.dual_qp(qp, L, soft=True)
    assert rc == 0, kernel.DUAL_STATUS[rc]
    assert abs(qp.objective(z) - oracle.objective) <= TOL["exact_qp"] * scale
    assert np.allclose(z, oracle.z, atol=1e-7)   # a point is pinned to about the square root of that
    assert _kkt(qp, z, y) < TOL["exact_qp"]
    # the slack-free QP: optimal only where no slack pays, infeasible only where slack is needed
    rc, z, y, info = kernel.dual_qp(qp, L, soft=False)
    assert rc in (0, 1, 5), kernel.DUAL_STATUS[rc]
    if rc == 0:
        assert np.all(z[qp.Hvv.shape[0]:] == 0)
        assert abs(qp.objective(z) - oracle.objective) <= TOL["exact_qp"] * scale
        assert _kkt(qp, z, y) < TOL["exact_qp"]
    else:
        assert oracle.slack.max() > 0          # either way the optimum violates something


def test_dual_refuses_a_full_qp_without_slack_curvature():
    qp = _random_qp(7, curvature=False)
    L, _ = hessian_factor(qp)
    assert kernel.dual_qp(qp, L, soft=True)[0] == 4
    assert kernel.dual_qp(qp, L, soft=False, max_iter=0)[0] == 2          # and it keeps its budget


@pytest.mark.parametrize("case", ["active", "infeasible"])
def test_backend_takes_the_dual_path_on_mpc_qps(case):
    if case == "active":
        prob = _active_yaw_problem()                                # yaw-rate rows held at the bound
    else:
        p, s, x = _dallara_case(r0=0.5, slack_penalty=1e5)          # no plan meets the yaw bound
        prob = build_problem(p, s, x, np.zeros(8), np.zeros(6))
    qp = build_qp(prob, K=stabilizing_gain(prob))
    oracle = CasadiConicBackend("qpoases", tol=1e-12).solve(qp)
    backend = SolveChain()
    sol = backend.solve(qp)
    assert sol.phase == "dual" and sol.status == "optimal"
    assert backend.last_dual[-1][0] == 0
    assert [rc for rc, _ in backend.last_dual] == ([0] if case == "active" else [1, 0])
    assert sol.objective == pytest.approx(oracle.objective, rel=TOL["exact_qp"])
    assert np.allclose(sol.u, oracle.u, atol=1e-8)
    assert _kkt(qp, sol.z, sol.y) < TOL["exact_qp"]
    if case == "infeasible":
        assert sol.slack.max() > 0.05 and backend.solve(qp).phase == "dual"   # slack: full QP first
        assert [rc for rc, _ in backend.last_dual] == [0]


def test_dual_answers_within_the_time_budget_or_hands_over():
    prob = _active_yaw_problem()
    qp = build_qp(prob, K=stabilizing_gain(prob))
    L, _ = hessian_factor(qp)
    assert kernel.dual_qp(qp, L, soft=False, time_limit=1e-9)[0] == 7


def test_dual_steps_of_a_closed_loop_match_qpoases():
    """The lane change's first reference jump at N = 50: every step the dual solver takes, re-solved by qpOASES."""
    import vehicle as V
    from realtime import RealtimeMPC
    from vehicle.problem import paper_settings
    p = V.load_vehicle("dallara_av21")
    plant = V.Plant(p, V.make_tire(p))
    s = paper_settings(p, path_model=True)
    x, W = plant.state_vector(u=50.0), np.zeros(8)
    ref = lambda k: np.array([-3.0, 0, 0, 0, 0, 0])        # 3 m to the right, from the start
    mpc = RealtimeMPC(p, s)
    oracle = CasadiConicBackend("qpoases", tol=1e-12)
    checked = 0
    for k in range(20):
        res = mpc.step(x, W, ref(k))
        if res.solution.phase == "dual":
            qp = build_qp(res.problem, K=mpc._K)
            exact = oracle.solve(qp)
            assert exact.status == "optimal"
            assert res.solution.objective == pytest.approx(exact.objective, rel=TOL["exact_qp"])
            span = res.problem.u_ub - res.problem.u_lb
            assert np.max(np.abs(res.plan_u - exact.u) / span) < 1e-7
            checked += 1
        W = res.command
        x = plant.step(x, W, s.dt)
    assert checked >= 5                   # the jump rides the yaw-rate bound for several steps


@pytest.mark.parametrize("case", ["active", "infeasible"])
def test_kkt_check_passes_the_optimum_and_refuses_points_that_violate_it(case):
    """The C check every dual-solver point must pass: the dual optimum (matched against qpOASES above) holds it;
    a first move moved by 1e-4, a multiplier on the wrong side of its row, and a point beyond an input
    bound each fail it."""
    if case == "active":
        prob = _active_yaw_problem()
    else:
        p, s, x = _dallara_case(r0=0.5, slack_penalty=1e5)
        prob = build_problem(p, s, x, np.zeros(8), np.zeros(6))
    qp = build_qp(prob, K=stabilizing_gain(prob))
    sol = SolveChain().solve(qp)
    assert sol.phase == "dual"
    ok, stat, viol = kernel.kkt_check(qp, sol.z, sol.y)
    assert ok and stat <= 1e-8 and viol <= 10.0
    z = sol.z.copy()
    z[0] += 1e-4
    assert not kernel.kkt_check(qp, z, sol.y)[0]                 # stationarity
    st_ = qp.structure
    nu, nc = st_.N * st_.m, st_.N * st_.c
    y = sol.y.copy()
    j = int(np.argmax(np.abs(y[nu:nu + nc]) + np.abs(y[nu + nc:nu + 2 * nc])))
    # the active row's multiplier half as large again: signs and rows as they were, stationarity lost
    y2 = y.copy()
    y2[nu + j] *= 1.5
    y2[nu + nc + j] *= 1.5
    ok, stat1, viol1 = kernel.kkt_check(qp, sol.z, y2)
    assert not ok and stat1 > 1e-8 and viol1 <= 10.0
    # move the row's multiplier across zero on both sides, stationarity kept (the s row takes 2 d):
    # only the sign test can refuse it
    d = -(y[nu + j] + 1.0)
    y[nu + j] += d
    y[nu + nc + j] -= d
    y[nu + 2 * nc + j] += 2 * d
    ok, stat2, _ = kernel.kkt_check(qp, sol.z, y)
    assert not ok and stat2 == pytest.approx(stat, abs=1e-12)
    z = sol.z.copy()
    z[:nu] += 10.0 * np.abs(qp.upper[:nu] - qp.lower[:nu]).clip(max=1e3)           # far past the input bounds
    assert not kernel.kkt_check(qp, z, sol.y)[0]


def test_working_set_solve_with_slack_curvature_matches_qpoases_and_its_multipliers():
    """The previous-active-set phase on full QPs whose slacks carry curvature (rho s + Hs s^2 / 2):
    given the optimum's working set it returns the optimum of another solver, and its multipliers
    (rho + Hs s on a row violated above, -(rho + Hs s) below) make the KKT residual vanish."""
    from realtime import activeset
    seen = set()
    for seed in range(12):
        qp = _random_qp(seed, curvature=True)
        oracle = CasadiConicBackend("qpoases", tol=1e-12).solve(qp)
        assert oracle.status == "optimal"
        ws = activeset.working_set(qp, oracle.z)
        seen.update(ws[1].tolist())
        sol = activeset.solve_working_set(qp, ws)
        assert sol is not None
        assert np.allclose(sol.z, oracle.z, atol=1e-7)
        assert _kkt(qp, sol.z, sol.y) < 1e-9
    assert {2, -2} <= seen          # rows violated above and below were among them


def test_a_working_set_missing_an_input_bound_is_corrected_into_the_optimum():
    """Drop one active input bound from the optimum's working set: the guess is refused as it is;
    with corrections it becomes the optimum of another solver or is refused, never a wrong point,
    and it is corrected in nearly every case (29 of the 31 here)."""
    from realtime import activeset
    fixed = tried = 0
    for seed in range(12):
        qp = _random_qp(seed, curvature=True)
        oracle = CasadiConicBackend("qpoases", tol=1e-12).solve(qp)
        ws = activeset.working_set(qp, oracle.z)
        for i in np.flatnonzero(ws[0]):
            off = (ws[0].copy(), ws[1].copy())
            off[0][i] = 0
            assert activeset.solve_working_set(qp, off) is None
            sol = activeset.solve_working_set(qp, off, max_updates=8)
            tried += 1
            if sol is not None:
                assert np.allclose(sol.z, oracle.z, atol=1e-7)
                fixed += 1
    assert tried == 31 and fixed >= 27
