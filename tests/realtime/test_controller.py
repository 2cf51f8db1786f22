"""The realtime controller: infeasible problems, backend agreement, budgets and fallback."""
import dataclasses
import time

import numpy as np
import pytest
from scipy.optimize import linprog

import vehicle as V
from realtime import BACKENDS, RealtimeMPC
from realtime.condense import condense
from realtime.backends import solve_problem
from vehicle.problem import build_problem, paper_settings


def _dallara_case(r0=0.05, **changes):
    p = V.load_vehicle("dallara_av21")
    plant = V.Plant(p, V.make_tire(p))
    x = plant.state_vector(u=50.0, y=0.5, psi=0.01, v_y=0.2, r=r0)
    s = paper_settings(p, path_model=True, **changes)
    return p, s, x


def _min_violation_lp(prob):
    """Least weighted total violation sum rho s over plans meeting the input bounds (HiGHS LP)."""
    cd = condense(prob)                      # plain condensing, no pre-stabilization
    N, m, c = prob.N, prob.m, len(prob.constraint_names)
    e = cd.free_response(prob.x0, prob.W0, prob.bank, prob.kappa)[0]
    HSu = np.einsum("ij,kjl->kil", prob.H, cd.Su.reshape(N, prob.n, N * m)).reshape(N * c, N * m)
    He = (e.reshape(N, prob.n) @ prob.H.T).ravel()
    I = np.eye(N * c)
    A_ub = np.block([[HSu, -I], [-HSu, -I]])
    b_ub = np.concatenate([np.tile(prob.h_ub, N) - He, He - np.tile(prob.h_lb, N)])
    cost = np.concatenate([np.zeros(N * m), np.tile(prob.rho, N)])
    bounds = [(lo, hi) for lo, hi in zip(np.tile(prob.u_lb, N), np.tile(prob.u_ub, N))] + [(0, None)] * (N * c)
    res = linprog(cost, A_ub=A_ub, b_ub=b_ub, bounds=bounds, method="highs")
    assert res.status == 0
    return res.fun


def test_infeasible_problem_returns_least_violating_plan_flagged():
    # a yaw rate of 0.5 rad/s at 50 m/s (bound 0.196) cannot be brought inside at once
    p, s, x = _dallara_case(r0=0.5, slack_penalty=1e5)
    mpc = RealtimeMPC(p, s, tol=1e-9)
    res = mpc.step(x, np.zeros(8), np.zeros(6))
    assert res.status == "optimal" and "slack" in res.flags and "fallback" not in res.flags
    assert res.max_slack["yaw_rate"] > 0.05
    # the plan's weighted slack equals the least violation any plan can achieve
    used = float(np.sum(res.slack * res.problem.rho))
    least = _min_violation_lp(res.problem)
    assert used == pytest.approx(least, rel=1e-6)
    # and the reported slack is the plan's actual predicted violation
    assert np.allclose(res.slack, res.problem.violation(res.plan_x[1:]), atol=1e-7)


def test_feasible_problem_uses_no_slack():
    p, s, x = _dallara_case()
    res = RealtimeMPC(p, s).step(x, np.zeros(8), np.zeros(6))
    assert res.status == "optimal" and res.flags == () and max(res.max_slack.values()) < 1e-7


@pytest.mark.parametrize("case", ["dallara", "ev"])
def test_all_backends_agree_on_first_input(case):
    if case == "dallara":
        p, s, x = _dallara_case(r0=0.12)
        W0, ref = np.zeros(8), np.zeros(6)
    else:
        p = V.load_vehicle("general_ev")
        s = paper_settings(p)
        x = V.Plant(p, V.make_tire(p)).state_vector(u=22.2, r=0.05)
        W0 = np.array([0, 0, 0, 0, 100, 0, 100, 0.0])
        ref = np.array([0, 0.3, 0, 0, *(4 * [22.2 / p.R_w])])
    prob = build_problem(p, s, x, W0, ref)
    sols = {b: solve_problem(prob, b, **({"eps_abs": 1e-9, "eps_rel": 1e-9} if b == "osqp" else {"tol": 1e-9}))
            for b in BACKENDS}
    # the osqp backend answers from its exact methods where they succeed; OSQP itself is checked too
    from realtime.chain import SolveChain
    from realtime.qp import build_qp, stabilizing_gain
    alone = SolveChain(eps_abs=1e-9, eps_rel=1e-9).only_osqp().solve(build_qp(prob, K=stabilizing_gain(prob)))
    assert alone.phase in ("hard", "soft")
    sols["OSQP alone"] = alone
    span = prob.u_ub - prob.u_lb
    base = sols["osqp"]
    for name, sol in sols.items():
        assert sol.status == "optimal", (name, sol.raw_status)
        # stated tolerance: 1e-6 of each input's bound range, relative cost 1e-7
        assert np.max(np.abs(sol.u[0] - base.u[0]) / span) < 1e-6, (name, sol.u[0], base.u[0])
        assert sol.objective == pytest.approx(base.objective, rel=1e-7), name


def test_iteration_budget_falls_back_to_shifted_plan(capfd):
    p, s, x = _dallara_case(r0=0.1)
    mpc = RealtimeMPC(p, s)
    first = mpc.step(x, np.zeros(8), np.zeros(6))
    assert first.status == "optimal"
    mpc.backend.update_settings(max_iter=1)
    # the exact shortcuts (unconstrained optimum, previous active set) would solve it without OSQP
    mpc.backend.skip = frozenset({"unconstrained", "active-set"})
    second = mpc.step(x, first.command, np.zeros(6))
    assert second.status == "max_iter" and "fallback" in second.flags
    # the fallback applies the previous plan's second move
    expected = first.problem.W0 + first.problem.G @ first.plan_u[1]
    assert np.allclose(second.command, expected, atol=1e-12)
    out = capfd.readouterr()
    assert out.out == "" and out.err == ""   # OSQP and qpOASES print nothing


def test_step_reports_timing_and_iterations():
    p, s, x = _dallara_case()
    mpc = RealtimeMPC(p, s)
    t0 = time.perf_counter()
    res = mpc.step(x, np.zeros(8), np.zeros(6))
    outside = time.perf_counter() - t0
    assert res.iterations > 0 and 0 < res.solve_time <= res.step_time <= outside
    assert set(res.timings) == {"build", "condense", "solve", "finish"}
    assert sum(res.timings.values()) == pytest.approx(res.step_time, rel=1e-9)


@pytest.mark.parametrize("lin", ["paper", "trajectory"])
def test_plan_states_and_cost_are_the_problems_own(lin):
    """The plan's states (one compiled rollout) and its cost (the QP objective at an optimum) equal
    the problem's stage-by-stage simulation and its cost as a direct sum, on LTI and LTV steps."""
    p, s, x = _dallara_case()
    s = dataclasses.replace(s, linearization=lin)
    mpc = RealtimeMPC(p, s)
    W = np.zeros(8)
    for k in range(3):
        res = mpc.step(x, W, np.zeros(6))
        X = res.problem.simulate(res.plan_u)
        np.testing.assert_allclose(res.plan_x, X, rtol=1e-12, atol=1e-12)
        assert res.cost == pytest.approx(res.problem.cost(res.plan_u, X), rel=1e-9, abs=1e-9)
        W = res.command
    assert res.problem.info["time_invariant"] == (lin == "paper")


def test_bad_settings_are_refused():
    p = V.load_vehicle("dallara_av21")
    with pytest.raises(ValueError, match="N must be"):
        paper_settings(p, N=0)
    with pytest.raises(ValueError, match="unknown constraint"):
        paper_settings(p, constraints=("rollover_idx",))
    with pytest.raises(ValueError, match="R must be positive"):
        paper_settings(p, R=(0.0,))
    s = paper_settings(p)
    x = V.Plant(p, V.make_tire(p)).state_vector(u=50.0)
    with pytest.raises(ValueError, match="Q has 5 weights"):
        build_problem(p, paper_settings(p, path_model=True, Q=(1, 1, 1, 1, 1)), x, np.zeros(8), np.zeros(6))
    with pytest.raises(ValueError, match="not finite"):
        build_problem(p, s, x * np.nan, np.zeros(8), np.zeros(5))


def _active_yaw_problem(**changes):
    # 0.18 rad/s against a 0.196 bound: the plan rides the yaw-rate constraint
    p, s, x = _dallara_case(r0=0.18, **changes)
    return build_problem(p, s, x, np.zeros(8), np.array([-3.0, 0, 0, 0, 0, 0]))


def test_hard_first_point_is_the_full_qps_optimum():
    from realtime.chain import SolveChain
    from realtime.qp import build_qp, stabilizing_gain
    prob = _active_yaw_problem()
    qp = build_qp(prob, K=stabilizing_gain(prob))
    # OSQP's own attempts: the compiled dual active set (tested below) would solve it first
    hard = SolveChain(eps_abs=1e-9, eps_rel=1e-9, skip=("rescue", "dual")).solve(qp)
    full = SolveChain(eps_abs=1e-9, eps_rel=1e-9, skip=("hard", "rescue", "dual")).solve(qp)
    oracle = solve_problem(prob, "casadi-qpoases", tol=1e-10)      # active set, another solver
    assert hard.phase == "hard" and full.phase == "soft"
    # a state constraint is active (non-zero multiplier) yet below its price: no slack pays
    nu, nc = qp.structure.N * qp.structure.m, qp.structure.N * qp.structure.c
    y_rows = hard.y[nu:nu + nc] + hard.y[nu + nc:nu + 2 * nc]
    rho = np.tile(prob.rho, prob.N)
    assert np.abs(y_rows).max() > 1.0 and np.all(np.abs(y_rows) < rho)
    span = prob.u_ub - prob.u_lb
    for sol in (hard, full):
        assert np.max(np.abs(sol.u - oracle.u) / span) < 1e-6
        assert sol.objective == pytest.approx(oracle.objective, rel=1e-8)
    assert hard.slack.max() == 0.0


def test_hard_point_is_refused_when_violating_pays():
    from realtime.chain import SolveChain
    from realtime.qp import build_qp, stabilizing_gain
    # feasible, but at this price violating the yaw bound beats tracking less
    prob = _active_yaw_problem(slack_penalty=1e-2, slack_quadratic=0.0)
    qp = build_qp(prob, K=stabilizing_gain(prob))
    backend = SolveChain(eps_abs=1e-9, eps_rel=1e-9, skip=("rescue", "dual"))
    sol = backend.solve(qp)
    assert backend.last_hard[0] == "optimal" and sol.phase == "soft" and sol.status == "optimal"
    oracle = solve_problem(prob, "casadi-qpoases", tol=1e-10)
    assert oracle.slack.max() > 1e-4                           # the optimum does violate
    assert np.allclose(sol.slack, oracle.slack, atol=1e-6)
    assert sol.objective == pytest.approx(oracle.objective, rel=1e-7)


def test_full_qp_goes_first_while_plans_need_slack():
    from realtime.chain import SolveChain
    from realtime.qp import build_qp, stabilizing_gain
    p, s, x = _dallara_case(r0=0.5, slack_penalty=1e5)          # infeasible: slack needed
    bad = build_problem(p, s, x, np.zeros(8), np.zeros(6))
    good = _active_yaw_problem()
    backend = SolveChain(eps_abs=1e-9, eps_rel=1e-9, hard_max_iter=5000,   # the policy, not the budget
                        # (the previous active set would solve the repeats)
                        skip=("rescue", "active-set", "dual"))
    qp_bad, qp_good = (build_qp(pr, K=stabilizing_gain(pr)) for pr in (bad, good))
    first = backend.solve(qp_bad)
    assert backend.last_hard[0] == "infeasible" and first.phase == "soft" and first.slack.max() > 0.05
    again = backend.solve(qp_bad)
    assert backend.last_hard is None and again.phase == "soft"   # no wasted hard attempt
    backend.solve(qp_good)                                        # the full QP, and it needs no slack
    assert backend.last_hard is None
    back = backend.solve(qp_good)
    assert back.phase == "hard"                                   # so the hard QP is tried again


def test_time_budget_covers_both_attempts_and_falls_back():
    p, s, x = _dallara_case(r0=0.1)
    mpc = RealtimeMPC(p, s, time_limit=1e-6)                     # no QP solves in a microsecond
    first = mpc.step(x, np.zeros(8), np.zeros(6))
    assert first.status == "time_limit" and "fallback" in first.flags
    assert first.iterations == 0 and first.solution is None      # neither attempt ran on


def test_near_tolerance_check_accepts_an_optimum_and_refuses_a_perturbed_point():
    from realtime.chain import SolveChain
    from realtime.osqp_solver import OSQPSolver
    from realtime.qp import build_qp, stabilizing_gain
    p, s, x = _dallara_case(r0=0.5, slack_penalty=1e5)          # slack active: every row type in play
    prob = build_problem(p, s, x, np.zeros(8), np.zeros(6))
    qp = build_qp(prob, K=stabilizing_gain(prob))
    full = SolveChain(eps_abs=1e-10, eps_rel=1e-10, skip=("hard", "rescue", "dual")).solve(qp)
    assert full.status == "optimal"
    check = OSQPSolver(eps_abs=1e-6, eps_rel=1e-6, max_iter=100, time_limit=None)
    assert check.near_tolerance(qp, full.z, full.y)
    z = full.z.copy()
    z[0] += 1e-2                                                 # a visibly wrong first move
    assert not check.near_tolerance(qp, z, full.y)
    # on a unit-scaled QP, the optimum's point with a multiplier moved by 1e-2: feasible, so only the
    # dual test can refuse it (its bound is a few 1e-6 here)
    from realtime import kernel
    from realtime.activeset import hessian_factor
    from tests.realtime.test_dual_active_set import _random_qp
    small = _random_qp(3)
    rc, z, y, _ = kernel.dual_qp(small, hessian_factor(small)[0], soft=True)
    assert rc == 0 and check.near_tolerance(small, z, y)
    y = y.copy()
    y[0] += 1e-2
    assert not check.near_tolerance(small, z, y)


def test_rescue_solves_the_full_qp_osqp_misses_and_respects_the_budget():
    from realtime.chain import SolveChain
    from realtime.conic import CasadiConicBackend
    from realtime.qp import build_qp, stabilizing_gain
    p, s, x = _dallara_case(r0=0.5, slack_penalty=1e5)          # infeasible: the full QP decides
    prob = build_problem(p, s, x, np.zeros(8), np.zeros(6))
    qp = build_qp(prob, K=stabilizing_gain(prob))
    exact = CasadiConicBackend("qpoases").solve(qp)
    # two OSQP iterations on the full QP cannot reach 1e-9: the rescue takes over
    backend = SolveChain(eps_abs=1e-9, eps_rel=1e-9, hard_max_iter=2, rescue_after=2,
                        skip=("active-set", "dual"))
    sol = backend.solve(qp)
    assert sol.phase == "rescue" and sol.status == "optimal"
    assert np.allclose(sol.u, exact.u, atol=1e-9) and sol.slack.max() > 0.05
    assert backend.solve(qp).phase == "rescue"                   # first while plans need slack
    # a budget at or below rescue_after is the caller's: no rescue, the failure is reported
    tight = SolveChain(eps_abs=1e-9, eps_rel=1e-9, max_iter=2, rescue_after=2, skip=("dual",))
    assert tight.solve(qp).status == "max_iter"
    # and the controller flags a rescued step
    mpc = RealtimeMPC(p, s, tol=1e-9)
    mpc.backend.rescue_after = mpc.backend.hard_max_iter = 2
    mpc.backend.skip = frozenset({"active-set", "dual"})
    mpc.backend.settings["max_iter"] = 10000
    res = mpc.step(x, np.zeros(8), np.zeros(6))
    assert "rescued" in res.flags and "slack" in res.flags and res.status == "optimal"


@pytest.mark.parametrize("case", ["active", "infeasible"])
def test_active_set_guess_is_exact_or_refused(case):
    from realtime import activeset
    from realtime.conic import CasadiConicBackend
    from realtime.qp import build_qp, stabilizing_gain
    if case == "active":
        prob = _active_yaw_problem()                                # yaw-rate rows held at the bound
    else:
        p, s, x = _dallara_case(r0=0.5, slack_penalty=1e5)          # rows violated, slack priced
        prob = build_problem(p, s, x, np.zeros(8), np.zeros(6))
    qp = build_qp(prob, K=stabilizing_gain(prob))
    exact = CasadiConicBackend("qpoases").solve(qp)                 # another solver: the oracle
    ws = activeset.working_set(qp, exact.z)
    assert np.count_nonzero(ws[0]) + np.count_nonzero(ws[1]) > 0
    sol = activeset.solve_working_set(qp, ws)
    assert sol is not None and sol.phase == "active-set"
    assert np.allclose(sol.z, exact.z, atol=1e-8) and sol.objective == pytest.approx(exact.objective, rel=1e-10)
    # the duals make the KKT residual vanish: P z + q + A' y = 0
    assert np.abs(qp.H @ sol.z + qp.g + qp.A.T @ sol.y).max() < 1e-7 * max(1.0, np.abs(qp.g).max())
    # a wrong guess (nothing active) is refused outright
    empty = (np.zeros_like(ws[0]), np.zeros_like(ws[1]))
    assert activeset.solve_working_set(qp, empty) is None
    # guesses one row off (each active row dropped in turn): refused as they are; with updates
    # either corrected into the optimum or refused, never a wrong point
    corrected = 0
    for kind, i in [("u", i) for i in np.flatnonzero(ws[0])] + [("h", i) for i in np.flatnonzero(ws[1])]:
        off = (ws[0].copy(), ws[1].copy())
        off[0 if kind == "u" else 1][i] = 0
        assert activeset.solve_working_set(qp, off) is None
        fixed = activeset.solve_working_set(qp, off, max_updates=8)
        if fixed is not None:
            assert np.allclose(fixed.z, exact.z, atol=1e-8)
            corrected += 1
    assert corrected > 0


def test_compiled_and_numpy_paths_drive_the_same_closed_loop():
    from realtime import kernel
    if not kernel.available():
        pytest.skip(f"no compiled kernel: {kernel.status}")
    p, s, x0 = _dallara_case(r0=0.12)
    plant = V.Plant(p, V.make_tire(p))
    runs = {}
    for enabled in (True, False):
        kernel.enabled = enabled
        try:
            mpc, x, W, cmds = RealtimeMPC(p, s, tol=1e-9), x0.copy(), np.zeros(8), []
            for k in range(15):
                res = mpc.step(x, W, np.array([-1.0 if k < 8 else 0.0, 0, 0, 0, 0, 0]))
                assert res.status == "optimal"
                W = res.command
                cmds.append(W[1])
                x = plant.step(x, W, s.dt)
        finally:
            kernel.enabled = True
        runs[enabled] = np.array(cmds)
    # the kernel (condensing + ZOH) and numpy/scipy give the same steering to solver accuracy
    assert np.allclose(runs[True], runs[False], atol=1e-7)


def test_solve_chain_refuses_an_unknown_phase_and_only_osqp_keeps_osqp():
    from realtime.chain import SKIPPABLE, SolveChain
    with pytest.raises(ValueError, match="unknown phase"):
        SolveChain(skip=("dual-active-set",))
    chain = SolveChain().only_osqp()
    assert chain.skip == frozenset(SKIPPABLE) - {"hard"}
    p, s, x = _dallara_case(r0=0.1)
    prob = build_problem(p, s, x, np.zeros(8), np.zeros(6))
    from realtime.qp import build_qp, stabilizing_gain
    sol = chain.solve(build_qp(prob, K=stabilizing_gain(prob)))
    assert sol.phase in ("hard", "soft") and chain.last_dual is None


def test_an_inaccurate_answer_is_applied_and_flagged_not_replaced(monkeypatch):
    """A solver answer marked inaccurate (OSQP near its tolerance at the budget) is the step's plan,
    flagged ``inaccurate``; only a failed one is replaced by the shifted previous plan."""
    import dataclasses as dc
    p, s, x = _dallara_case(r0=0.1)
    mpc = RealtimeMPC(p, s)
    first = mpc.step(x, np.zeros(8), np.zeros(6))
    mpc.fused = False          # the chain's own calls are replaced below (the one-call path makes none)
    monkeypatch.setattr(mpc.backend, "solve_uncondensed", lambda *a, **k: None)
    real = mpc.backend.solve
    monkeypatch.setattr(mpc.backend, "solve", lambda qp, warm=None: dc.replace(real(qp, warm=warm), status="inaccurate"))
    out = mpc.step(x, first.command, np.zeros(6))
    assert out.status == "inaccurate" and "inaccurate" in out.flags and "fallback" not in out.flags
    from realtime.qp import build_qp
    exact = real(build_qp(out.problem, K=mpc._K))          # the same QP solved again: the plan is its answer
    assert np.allclose(out.plan_u, exact.u, atol=1e-12)


def test_a_non_finite_answer_is_replaced_and_no_longer_called_inaccurate(monkeypatch):
    """An answer marked inaccurate whose inputs are not finite is not applied: the step falls back to
    the shifted previous plan, says so, and drops the ``inaccurate`` flag (no solver answer is used);
    when the fallback is not finite either, the command is all zero."""
    import dataclasses as dc
    p, s, x = _dallara_case(r0=0.1)
    mpc = RealtimeMPC(p, s)
    first = mpc.step(x, np.zeros(8), np.zeros(6))
    mpc.fused = False          # the chain's own calls are replaced below (the one-call path makes none)
    monkeypatch.setattr(mpc.backend, "solve_uncondensed", lambda *a, **k: None)
    real = mpc.backend.solve

    def nan_answer(qp, warm=None):
        sol = real(qp, warm=warm)
        return dc.replace(sol, status="inaccurate", u=np.full_like(sol.u, np.nan), x=None)
    monkeypatch.setattr(mpc.backend, "solve", nan_answer)
    out = mpc.step(x, first.command, np.zeros(6))
    assert out.status == "error" and out.flags.count("fallback") == 1 and "inaccurate" not in out.flags
    def commands(step):       # the absolute actuator commands of a step's plan
        return step.problem.W0 + step.problem.increments(step.plan_u) @ step.problem.G.T
    assert np.allclose(commands(out)[:-1], commands(first)[1:], atol=1e-12) and np.isfinite(out.command).all()
    assert "not finite" in out.message
    monkeypatch.setattr(mpc, "_fallback", lambda problem: np.full((problem.N, problem.m), np.nan))
    last = mpc.step(x, out.command, np.zeros(6))
    assert np.array_equal(last.plan_u, np.zeros_like(last.plan_u)) and "fallback" in last.flags
