"""Condensing and the QP against step-by-step simulation and the LQR oracle."""
import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

import vehicle as V
from realtime.condense import condense
from realtime.backends import solve_problem
from realtime.qp import build_qp, stabilizing_gain, to_decisions, unpack
from tests.tolerances import TOL
from vehicle.problem import build_problem, paper_settings


def _problem(name, linearization="paper", **changes):
    p = V.load_vehicle(name)
    plant = V.Plant(p, V.make_tire(p))
    if name == "general_ev":
        x = plant.state_vector(u=22.2, v_y=0.2, r=0.1, phi=0.01)
        W0 = np.array([0, 0, 0, 0, 100, 0, 100, 0.0])
        ref = np.array([0, 0.3, 0, 0, *(4 * [22.2 / p.R_w])])
    else:
        x = plant.state_vector(u=50.0, y=0.5, psi=0.01, v_y=0.2, r=0.05, phi=0.002)
        W0 = np.zeros(8)
        W0[1] = W0[3] = 0.01
        ref = np.zeros(6 if changes.get("path_model") else 5)
    s = paper_settings(p, linearization=linearization, **changes)
    prob = build_problem(p, s, x, W0, ref, bank=0.1, kappa=np.linspace(0, 0.002, s.N))
    if linearization == "trajectory":  # give it a previous plan so the stages really differ
        # the first problem's optimum: a plan that keeps every state constraint (one that needed
        # slack would not be linearized along)
        u_prev = solve_problem(prob).u
        prob = build_problem(p, s, x, W0, ref, bank=0.1, kappa=np.linspace(0, 0.002, s.N),
                             previous_plan=(prob.simulate(u_prev), u_prev))
        assert prob.info["linearization"] == "trajectory"
    return p, prob


@pytest.mark.parametrize("case", [("general_ev", "paper", {}), ("dallara_av21", "paper", {}),
                                  ("dallara_av21", "trajectory", {"path_model": True}),
                                  ("general_ev", "trajectory", {})])
@pytest.mark.parametrize("prestab", [False, True])
def test_condensed_prediction_equals_stepwise_simulation(case, prestab):
    name, lin, changes = case
    _, prob = _problem(name, lin, **changes)
    if lin == "trajectory":
        assert not prob.info["time_invariant"] and not np.allclose(prob.A[1], prob.A[-1])
    K = stabilizing_gain(prob) if prestab else None
    cd = condense(prob, K)
    rng = np.random.default_rng(1)
    v = rng.normal(size=prob.N * prob.m) * 0.05
    U = cd.inputs(prob.x0, v, prob.W0, prob.bank, prob.kappa).reshape(prob.N, prob.m)
    if K is not None:  # U really is the pre-stabilized feedback plus v
        X_sim = prob.simulate(U)
        assert np.allclose(U, -X_sim[:-1] @ K.T + v.reshape(prob.N, prob.m), atol=1e-12, rtol=0)
    X_cond = cd.predict(prob.x0, v, prob.W0, prob.bank, prob.kappa).reshape(prob.N, prob.n)
    X_step = prob.simulate(U)[1:]
    scale = np.abs(X_step).max(axis=0) + 1e-12
    assert np.max(np.abs(X_cond - X_step) / scale) < TOL["condense"]


@pytest.mark.parametrize("name", ["dallara_av21", "general_ev"])
@pytest.mark.parametrize("prestab", [False, True])
def test_first_move_equals_lqr_gain(name, prestab):
    """Constraints inactive and P = DARE: MPC's first move is the LQR law -K x0."""
    p = V.load_vehicle(name)
    speed = 50.0 if name == "dallara_av21" else 22.2
    op_x = V.Plant(p, V.make_tire(p)).state_vector(u=speed)
    s = paper_settings(p, P="dare", constraints=(), N=30, friction_circle=False)
    n = 5 if name == "dallara_av21" else 8
    x0 = op_x.copy()
    rng = np.random.default_rng(4)
    states = V.plant_states(p)
    for key, scale in (("v_y", 0.01), ("r", 0.002), ("phi", 1e-4), ("y", 0.02)):
        if key in states:
            x0[states.index(key)] += scale * rng.normal()
    ref = np.zeros(n)
    if name == "general_ev":
        ref[4:] = op_x[states.index("omega_fl")]
    prob = build_problem(p, s, x0, np.zeros(8), ref)
    # straight-line linearization: no affine terms, so LQR about the reference applies
    Ad, Bd = prob.A[0], prob.B[0]
    X = solve_discrete_are(Ad, Bd, prob.Q, prob.R)
    K = np.linalg.solve(prob.R + Bd.T @ X @ Bd, Bd.T @ X @ Ad)
    c = prob.affine()[0]
    # with a reference x_r that is an equilibrium of the model (A x_r + c = x_r)
    assert np.allclose(Ad @ ref + c, ref, atol=1e-9)
    sol = solve_problem(prob, "osqp", prestabilize=prestab, eps_abs=1e-11, eps_rel=1e-11)
    assert sol.ok
    u_lqr = -K @ (prob.x0 - ref)
    assert np.all((u_lqr > prob.u_lb) & (u_lqr < prob.u_ub))
    assert np.abs(u_lqr).max() > 1e-3                    # a real move, not a trivial zero
    assert np.max(np.abs(sol.u[0] - u_lqr)) < TOL["lqr"] * max(1.0, np.abs(u_lqr).max()), (sol.u[0], u_lqr)


def test_qp_objective_equals_problem_cost_and_decision_map_inverts():
    _, prob = _problem("dallara_av21", path_model=True)
    qp = build_qp(prob, K=stabilizing_gain(prob))
    rng = np.random.default_rng(2)
    u = rng.normal(size=(prob.N, prob.m)) * 0.02
    v = to_decisions(qp, u)
    X = prob.simulate(u)[1:]
    s = prob.violation(X)
    z = np.concatenate([v, s.ravel()])
    assert np.allclose(unpack(qp, z)[0], u, atol=1e-13)
    assert qp.objective(z) == pytest.approx(prob.cost(u), rel=1e-11)
    # the QP's rows hold z exactly where the physics says: violated rows need their slack
    rows = qp.A @ z
    assert np.all(rows >= qp.lower - 1e-9) and np.all(rows <= qp.upper + 1e-9)


def test_shift_duals_moves_each_block_one_stage_ahead():
    from realtime.qp import shift_duals, structure
    st = structure(3, 2, 1)                       # blocks: inputs (3x2), then three (3x1)
    y = np.arange(st.n_rows, dtype=float)
    out = shift_duals(st, y)
    # inputs: stages [1, 2, 2] of [[0,1],[2,3],[4,5]]; then each (3x1) block [b1, b2, b2]
    assert out.tolist() == [2, 3, 4, 5, 4, 5, 7, 8, 8, 10, 11, 11, 13, 14, 14]


@pytest.mark.parametrize("name,changes", [("dallara_av21", {"path_model": True}), ("dallara_av21", {"N": 1}),
                                          ("general_ev", {}), ("general_ev", {"N": 3, "actuators": "all", "R": (1.0,) * 7})])
@pytest.mark.parametrize("prestab", [False, True])
def test_compiled_kernel_builds_the_numpy_qp(name, changes, prestab):
    from realtime import kernel
    if not kernel.available():
        pytest.skip(f"no compiled kernel: {kernel.status}")
    _, prob = _problem(name, **changes)
    assert prob.info["time_invariant"]
    K = stabilizing_gain(prob) if prestab else None
    fast, ref = build_qp(prob, K=K), build_qp(prob, K=K, use_kernel=False)
    assert fast.condensed_ is None and ref.condensed_ is not None      # the kernel path was taken
    for f in ("Hvv", "Hss", "g", "Tv", "HSu", "lower", "upper", "free", "free_u"):
        a, b = getattr(fast, f), getattr(ref, f)
        assert np.array_equal(np.isinf(a), np.isinf(b)), f
        fin = np.isfinite(b)
        assert np.allclose(a[fin], b[fin], rtol=1e-11, atol=1e-11 * max(1.0, np.abs(b[fin]).max())), f
    assert fast.constant == pytest.approx(ref.constant, rel=1e-11)
    # independent of both: the free response is the model simulated stage by stage under u = t
    X = prob.simulate(fast.free_u.reshape(prob.N, prob.m))[1:]
    assert np.allclose(fast.free, X.ravel(), rtol=1e-10, atol=1e-12)
    # and the lazily formed prediction matrices are the numpy ones
    assert np.allclose(fast.condensed.Su, ref.condensed.Su, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("name", ["general_ev", "dallara_av21"])
def test_compiled_zoh_equals_the_augmented_matrix_exponential(name):
    from scipy.linalg import expm
    from realtime import kernel
    if not kernel.available():
        pytest.skip(f"no compiled kernel: {kernel.status}")
    p, prob = _problem(name)
    # the continuous model the problem's first stage came from (its A is what the ZOH takes)
    from vehicle.models import linear_model, operating_point
    plant = V.Plant(p, V.make_tire(p))
    x = plant.state_vector(u=22.2 if name == "general_ev" else 50.0)
    lm = linear_model(p, operating_point(p, x, np.zeros(8)))
    rng = np.random.default_rng(5)
    cases = [prob.A[0], rng.normal(size=(7, 7)) * 30.0, np.diag([-500.0, -0.1, 0.0, 2.0]), lm.A]
    for A in cases:
        n = A.shape[0]
        for dt in (0.05, 0.1):
            M = np.zeros((2 * n, 2 * n))
            M[:n, :n], M[:n, n:] = A, np.eye(n)
            Phi = expm(M * dt)
            Ad, Gam = kernel.zoh(A, dt)
            assert np.allclose(Ad, Phi[:n, :n], rtol=1e-12, atol=1e-12 * max(1.0, np.abs(Phi[:n, :n]).max()))
            assert np.allclose(Gam, Phi[:n, n:], rtol=1e-12, atol=1e-12 * max(1.0, np.abs(Phi[:n, n:]).max()))
    with pytest.raises(ValueError, match="ZOH"):
        kernel.zoh(np.full((2, 2), np.nan), 0.1)


def _dare_residual(A, B, Q, R, X):
    return X - (A.T @ X @ A - A.T @ X @ B @ np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A) + Q)


@pytest.mark.parametrize("vehicle, path_model", [("general_ev", False), ("dallara_av21", False),
                                                 ("dallara_av21", True)])
def test_the_doubling_dare_solves_the_riccati_equation(vehicle, path_model):
    """The doubling algorithm's X meets the DARE to rounding, equals scipy's solver where scipy
    accepts the pencil and the Riccati recursion iterated to convergence where it does not (the
    path model's integrators), and its gain stabilizes the first stage."""
    import scipy.linalg

    from realtime.qp import _dare_doubling, _riccati_iteration
    _, prob = _problem(vehicle, path_model=path_model)
    A, B, R = prob.A[0], prob.B[0], prob.R
    Q = prob.Q + 1e-9 * np.eye(prob.n)
    X = _dare_doubling(A, B, Q, R)
    assert np.abs(_dare_residual(A, B, Q, R, X)).max() <= 1e-10 * np.abs(X).max()
    try:
        X_ref = scipy.linalg.solve_discrete_are(A, B, Q, R)
    except ValueError:
        assert path_model                # scipy refuses exactly the pencil with unit-circle modes
        X_ref = _riccati_iteration(A, B, Q, R)
    assert np.allclose(X, X_ref, rtol=1e-8, atol=1e-8 * np.abs(X_ref).max())
    K = stabilizing_gain(prob)
    assert np.allclose(K, np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A), rtol=1e-12, atol=0)
    assert np.max(np.abs(np.linalg.eigvals(A - B @ K))) < 1


def test_the_doubling_dare_gives_up_on_an_unstabilizable_pair():
    """An unstable mode the input cannot reach has no stabilizing solution: None, not a number."""
    from realtime.qp import _dare_doubling
    A = np.diag([1.5, 0.5])
    B = np.array([[0.0], [1.0]])
    assert _dare_doubling(A, B, np.eye(2), np.eye(1)) is None


def test_scipy_then_the_riccati_iteration_stand_in_for_the_doubling(monkeypatch):
    import scipy.linalg

    import realtime.qp as qp
    _, prob = _problem("dallara_av21", path_model=True)
    K_sda = stabilizing_gain(prob)
    monkeypatch.setattr(qp, "_dare_doubling", lambda *a, **k: None)
    calls = []
    real = scipy.linalg.solve_discrete_are

    def refuse(*args, **kwargs):
        calls.append(1)
        raise ValueError("Reordering of (A, B) failed")
    monkeypatch.setattr(scipy.linalg, "solve_discrete_are", refuse)
    K = stabilizing_gain(prob)
    assert calls == [1]
    assert np.allclose(K, K_sda, rtol=1e-6, atol=1e-9)
    assert np.max(np.abs(np.linalg.eigvals(prob.A[0] - prob.B[0] @ K))) < 1
    _, ev = _problem("general_ev")
    monkeypatch.setattr(scipy.linalg, "solve_discrete_are", real)
    A, B, R = ev.A[0], ev.B[0], ev.R
    X = real(A, B, ev.Q + 1e-9 * np.eye(ev.n), R)
    assert np.allclose(stabilizing_gain(ev), np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A), rtol=1e-8, atol=1e-12)


def test_numpy_and_compiled_qps_agree_with_a_full_input_weight():
    """A non-diagonal R (the numpy path's block-diagonal product instead of its diagonal shortcut)
    against the compiled kernel, which takes R whole, and the cost of a plan against the QP's
    objective at its decisions (zero slack, every row met by a small plan)."""
    from realtime import kernel
    if not kernel.available():
        pytest.skip(f"no compiled kernel: {kernel.status}")
    import dataclasses
    _, prob = _problem("general_ev")
    m = prob.m
    L = np.random.default_rng(2).normal(size=(m, m))
    prob = dataclasses.replace(prob, R=L @ L.T + np.eye(m))
    assert np.count_nonzero(prob.R - np.diag(np.diag(prob.R)))
    K = stabilizing_gain(prob)
    fast, ref = build_qp(prob, K=K), build_qp(prob, K=K, use_kernel=False)
    for f in ("Hvv", "g", "Tv"):
        a, b = getattr(fast, f), getattr(ref, f)
        assert np.allclose(a, b, rtol=1e-10, atol=1e-10 * max(1.0, np.abs(b).max())), f
    assert fast.constant == pytest.approx(ref.constant, rel=1e-10)
    u = np.full((prob.N, m), 1e-3)
    z = np.concatenate([to_decisions(ref, u), np.zeros(ref.structure.N * ref.structure.c)])
    assert ref.objective(z) == pytest.approx(prob.cost(u), rel=1e-9)
