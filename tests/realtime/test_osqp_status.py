"""OSQP's statuses mapped to the normalized ones, each from a QP built to produce it."""
import numpy as np
import osqp
import pytest
import scipy.sparse as sp

from realtime.osqp_solver import _osqp_status, _solve


def _run(P, q, A, lo, hi, **settings):
    s = osqp.OSQP()
    s.setup(sp.csc_matrix(P), np.asarray(q, float), sp.csc_matrix(A), np.asarray(lo, float), np.asarray(hi, float),
            verbose=False, **settings)
    return _osqp_status(_solve(s).info.status_val)


def test_a_plain_qp_is_optimal():
    assert _run(np.eye(2), [1.0, -1.0], np.eye(2), [-1, -1], [1, 1]) == "optimal"


def test_contradictory_bounds_are_infeasible():
    """x >= 1 and x <= 0 on one variable: primal infeasible."""
    assert _run([[1.0]], [0.0], [[1.0], [1.0]], [1.0, -np.inf], [np.inf, 0.0]) == "infeasible"


def test_an_unbounded_objective_is_infeasible():
    """min -x with x >= 0 only: dual infeasible, which the controller treats as infeasible too."""
    assert _run([[0.0]], [-1.0], [[1.0]], [0.0], [np.inf]) == "infeasible"


def test_an_iteration_budget_of_one_is_max_iter():
    rng = np.random.default_rng(0)
    M = rng.normal(size=(30, 30))
    P = M @ M.T + 1e-3 * np.eye(30)
    A = rng.normal(size=(40, 30))
    assert _run(P, rng.normal(size=30), A, -np.ones(40), np.ones(40), max_iter=1, check_termination=1,
                polishing=False, eps_abs=1e-12, eps_rel=1e-12) == "max_iter"


def test_an_unknown_status_is_an_error():
    assert _osqp_status(-12345) == "error"


@pytest.mark.parametrize("name, ours", [("OSQP_SOLVED_INACCURATE", "inaccurate"),
                                        ("OSQP_PRIMAL_INFEASIBLE_INACCURATE", "infeasible"),
                                        ("OSQP_DUAL_INFEASIBLE_INACCURATE", "infeasible"),
                                        ("OSQP_TIME_LIMIT_REACHED", "time_limit")])
def test_statuses_no_small_qp_reaches_map_by_name(name, ours):
    """The statuses a small QP cannot be made to reach reliably, by OSQP's own names: an inaccurate
    solve is never optimal."""
    assert _osqp_status(getattr(osqp.SolverStatus, name)) == ours


def test_settings_reach_the_live_solvers_with_and_without_an_iteration_budget():
    """update_settings after both OSQP solvers exist: a time limit alone reaches each of them (and
    keeps their budgets); an iteration budget gives the hard attempt min(budget, hard_max_iter) and
    the full QP the budget (below the rescue's threshold)."""
    from realtime.chain import SolveChain
    from tests.realtime.test_dual_active_set import _random_qp
    chain = SolveChain(max_iter=300, hard_max_iter=40)
    chain.skip = frozenset({"unconstrained", "dual", "active-set", "rescue"})
    chain.solve(_random_qp(5))
    hard, soft = chain.osqp._hard, chain.osqp._solver
    assert hard is not None and soft is not None
    chain.update_settings(time_limit=0.5)
    assert hard.settings.time_limit == soft.settings.time_limit == 0.5
    assert (hard.settings.max_iter, soft.settings.max_iter) == (40, 300)
    chain.update_settings(max_iter=25)
    assert (hard.settings.max_iter, soft.settings.max_iter) == (25, 25)
    assert chain.settings["max_iter"] == 25


def test_a_reused_osqp_solver_takes_the_new_bounds():
    """The persistent OSQP solver, set up on one QP and updated with the next one's values (same
    structure, every input's upper bound halved toward its lower one): its answer is the new QP's,
    as a solver set up on that QP alone finds it."""
    import dataclasses
    from realtime.chain import SolveChain
    from tests.realtime.test_dual_active_set import _random_qp
    first = _random_qp(11)
    nu = first.structure.N * first.structure.m
    upper = first.upper.copy()
    upper[:nu] = first.lower[:nu] + 0.5 * (first.upper[:nu] - first.lower[:nu])
    second = dataclasses.replace(first, upper=upper)
    reused = SolveChain(eps_abs=1e-9, eps_rel=1e-9).only_osqp()
    before = reused.solve(first)
    got = reused.solve(second)
    alone = SolveChain(eps_abs=1e-9, eps_rel=1e-9).only_osqp().solve(second)
    assert got.status == alone.status == "optimal"
    assert np.allclose(got.z, alone.z, atol=1e-6)
    assert np.abs(got.z - before.z).max() > 1e-3           # the halved bounds moved the answer


def test_a_budget_stop_near_the_optimum_is_inaccurate_and_far_from_it_max_iter():
    """OSQP stopped by a budget of 3 iterations, started ever farther from the QP's optimum: near it
    OSQP calls the point solved; farther out, within ten times its tolerances, OSQP itself says
    "solved inaccurate" (the full QP's answer is then ``inaccurate``: used and flagged); far out it is
    ``max_iter``, and the point fails the widened tolerance test too.  (So in OSQP 1.x the
    controller's own near-tolerance test at the budget finds what OSQP already reports.)"""
    from realtime.osqp_solver import OSQPSolver
    from tests.realtime.test_dual_active_set import _random_qp
    qp = _random_qp(3)
    exact = OSQPSolver(eps_abs=1e-10, eps_rel=1e-10, max_iter=20000, time_limit=None).solve_soft(qp, None, None, 20000)
    assert exact.status == "optimal"
    budget = OSQPSolver(eps_abs=1e-5, eps_rel=1e-5, max_iter=3, time_limit=None)
    budget.settings.update(polishing=False, adaptive_rho=False)
    direction = np.random.default_rng(1).normal(size=exact.z.shape)
    seen = {}
    for t in np.geomspace(1e-7, 1.0, 60):
        sol = budget.solve_soft(qp, exact.z + t * direction, exact.y, 3)
        seen.setdefault((sol.raw_status, sol.status), t)
        if sol.raw_status == "maximum iterations reached":
            assert sol.status == "max_iter" and not budget.near_tolerance(qp, sol.z, sol.y), t
    order = [seen.get(k, np.nan) for k in (("solved", "optimal"), ("solved inaccurate", "inaccurate"),
                                            ("maximum iterations reached", "max_iter"))]
    assert order[0] < order[1] < order[2], seen
