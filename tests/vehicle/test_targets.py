"""The offset-free target (vehicle.targets): a steady state of each stage's model with the tracked
outputs on their reference, unique where the model holds exactly that many (the path model with one
steer: the weights do not move it), the QP's minimizer where it holds more (the EV: a direct
null-space solve is the oracle), and held at a bound it cannot pass."""
import dataclasses

import numpy as np
import pytest

import vehicle as V
from vehicle.disturbance import StateEstimator
from vehicle.problem import build_problem
from vehicle.scenarios import load_scenario
from vehicle.targets import steady_targets

SC = load_scenario("bmw_curve_06g")
P = SC.vehicle


def _problem(settings, kappa=1 / 208.0, d=None):
    x = V.Plant(P, V.make_tire(P)).state_vector(u=35.0, v_y=-1.0, r=0.168, phi=0.04)
    W0 = np.zeros(8)
    W0[1] = W0[3] = 0.02
    est = StateEstimator(P, settings)
    prob = build_problem(P, settings, x, W0, np.zeros(6), kappa=kappa, estimator=est)
    return prob


def test_target_is_a_steady_state_with_the_offset_on_its_reference():
    prob = _problem(SC.settings)
    c = prob.affine()
    for j in (0, 25, 49):
        x_s = prob.x_ref[j]
        # the steady increment and a zero rate: x_s = A x_s + B 0 + c
        assert np.allclose(x_s, prob.A[j] @ x_s + c[j], atol=1e-10)
        assert x_s[prob.states.index("e_y")] == pytest.approx(0.0, abs=1e-12)
    assert prob.info["target_clipped"] == 0
    assert prob.info["reference"].shape == prob.x_ref.shape


def test_with_one_steer_the_weights_do_not_move_the_target():
    a = _problem(SC.settings)
    b = _problem(dataclasses.replace(SC.settings, Q=(1.0, 900.0, 3.0, 70.0, 1.0, 40.0)))
    assert np.allclose(a.x_ref, b.x_ref, rtol=1e-9, atol=1e-12)


def test_with_more_inputs_than_tracked_outputs_the_target_minimizes_the_weights():
    """Four wheel torques and one tracked output (the yaw rate): the target against the minimizer of
    1/2 |x - xr|_Q^2 + 1/2 |u|_R^2 over the affine set of steady states on the reference, by a
    null-space parametrization (an independent computation)."""
    rng = np.random.default_rng(3)
    n, m = 4, 3
    A = np.eye(n) * 0.9 + 0.02 * rng.normal(size=(n, n))
    B = rng.normal(size=(n, m))
    c = rng.normal(size=n) * 0.1
    xr = rng.normal(size=n)
    Q, R = np.diag([1.0, 2.0, 3.0, 4.0]), np.diag([0.5, 1.0, 2.0])
    tracked = np.array([1])
    got, clipped = steady_targets(A[None], B[None], c[None], xr[None], Q, R, tracked, np.full(m, -1e9),
                                  np.full(m, 1e9), 4 + np.arange(m), True)
    assert clipped == 0
    # v = [x, u]; constraints M v = b
    M = np.vstack([np.hstack([np.eye(n) - A, -B]), np.eye(n + m)[tracked]])
    b = np.concatenate([c, xr[tracked]])
    v0 = np.linalg.lstsq(M, b, rcond=None)[0]
    Z = np.linalg.svd(M)[2][M.shape[0]:].T            # null space of M
    H = np.diag(np.concatenate([np.diag(Q), np.diag(R)]))
    h = np.concatenate([Q @ xr, np.zeros(m)])
    w = np.linalg.solve(Z.T @ H @ Z, Z.T @ (h - H @ v0))
    want = (v0 + Z @ w)[:n]
    assert np.allclose(got[0], want, rtol=1e-7, atol=1e-9)


def test_a_target_beyond_the_steer_bound_is_held_at_it():
    """A curve no steer within the bound can hold: the target's steer increment sits on its bound, its
    body states are their steady state under that steer (the line itself cannot be held: the pose at
    its reference), and every stage is counted."""
    s = dataclasses.replace(SC.settings)
    prob = _problem(s)
    p2 = P.replace(delta_max=0.021)              # 1 mrad above W0's 0.02 rad
    est = StateEstimator(p2, s)
    x = V.Plant(p2, V.make_tire(p2)).state_vector(u=35.0, v_y=-1.0, r=0.168, phi=0.04)
    W0 = np.zeros(8)
    W0[1] = W0[3] = 0.02
    prob = build_problem(p2, s, x, W0, np.zeros(6), kappa=1 / 100.0, estimator=est)   # a tighter curve
    assert prob.info["target_clipped"] == s.N
    inc = prob.states.index("increment_steer_front")
    assert np.allclose(prob.x_ref[:, inc], 0.001, atol=1e-12)
    x_s = prob.x_ref[0]
    body = [i for i, n in enumerate(prob.states) if n not in ("e_y", "e_psi")]
    assert np.allclose(x_s[body], (prob.A[0] @ x_s + prob.affine()[0])[body], atol=1e-10)
    assert x_s[prob.states.index("e_y")] == x_s[prob.states.index("e_psi")] == 0.0
