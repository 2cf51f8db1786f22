"""The compiled kernel built into an empty cache and loaded afresh: every entry point it declares
answers, each against an independent oracle (SciPy's matrix exponential, qpOASES on the same QP, the
problem's own simulation)."""
import numpy as np
import pytest
import scipy.linalg

import vehicle as V
from realtime import kernel
from realtime.activeset import solve_unconstrained_problem
from realtime.backends import solve_problem
from realtime.chain import SolveChain
from realtime.qp import build_qp, stabilizing_gain
from tests.realtime.test_controller import _active_yaw_problem, _dallara_case
from vehicle.ops import c_compiler
from vehicle.problem import build_problem

pytestmark = pytest.mark.skipif(c_compiler() is None, reason="no C compiler")

ENTRIES = ("_LIB", "_ZOH", "_STAGE", "_DUAL", "_UNC", "_ROLLOUT", "_KKT", "_LQ")


@pytest.fixture
def fresh_kernel(tmp_path, monkeypatch):
    """The kernel as a new process finds it with an empty cache (the loaded one is put back after)."""
    monkeypatch.setenv("LATSTAB_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(kernel, "_TRIED", False)
    for name in ENTRIES:
        monkeypatch.setattr(kernel, name, None)
    assert kernel.available(), kernel.status
    return tmp_path


def test_a_fresh_build_lands_in_the_cache_and_each_entry_answers(fresh_kernel):
    built = list(fresh_kernel.glob("kernel-*.so"))
    assert len(built) == 1 and kernel.status == f"compiled ({built[0]})"
    # latstab_zoh: e^{A dt} and its integral, from SciPy's exponential of the augmented matrix
    A = np.array([[-1.0, 2.0, 0.0], [-0.5, -3.0, 1.0], [0.2, 0.0, -0.7]])
    Ad, Gam = kernel.zoh(A, 0.05)
    E = scipy.linalg.expm(np.block([[A, np.eye(3)], [np.zeros((3, 6))]]) * 0.05)
    assert np.allclose(Ad, E[:3, :3], atol=1e-13) and np.allclose(Gam, E[:3, 3:], atol=1e-13)
    # the step problems: the stage kernel builds them, the rollout simulates, qpOASES is the oracle
    p, s, _ = _dallara_case()
    x = V.Plant(p, V.make_tire(p)).state_vector(u=50.0, y=0.02)         # a small offset: no row binds
    free = build_problem(p, s, x, np.zeros(8), np.zeros(6))
    held = _active_yaw_problem()
    for prob, phase in ((free, "unconstrained"), (held, "dual")):
        oracle = solve_problem(prob, "casadi-qpoases", tol=1e-10)
        sol = SolveChain().solve(build_qp(prob, K=stabilizing_gain(prob)))     # condense, then solve
        assert sol.phase == phase and sol.status == "optimal"
        assert np.allclose(sol.u, oracle.u, atol=1e-7), phase
        assert np.allclose(kernel.rollout(prob, oracle.u), prob.simulate(oracle.u), atol=1e-10)
    lq = solve_unconstrained_problem(free, stabilizing_gain(free))            # the Riccati recursion
    oracle = solve_problem(free, "casadi-qpoases", tol=1e-10)
    assert lq is not None and np.allclose(lq.u, oracle.u, atol=1e-7)
