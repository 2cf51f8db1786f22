"""Offset-free tracking: a constant disturbance on the model and its Kalman-filter estimate.

Model card
----------
The MPC's model predicts with an error on a mismatched plant (a cornering stiffness 30 % off, a
tire law it does not know), and a plan that tracks the model leaves a steady offset on the plant.
The disturbance model adds two constants to the discrete model, a lateral acceleration d_a [m/s^2]
on ``v_y`` and a yaw acceleration d_r [rad/s^2] on ``r``:

    x+ = A x + B u + c + B_d d,   d+ = d,   B_d = dt [e_v_y, e_r]

and a steady-state Kalman filter estimates them from the measured model states (all of them are
measured).  Its gain comes from the discrete Riccati equation of the augmented pair at the first
step's model, with process noise ``Q_w`` (small on the states, ``DISTURBANCE_NOISE`` on d) and
measurement noise ``R_v``.  Each step (:meth:`DisturbanceEstimator.update`) predicts the new state
from the last step's model and applied increment, corrects state and disturbance by the
innovation, and the step's problem then carries B_d d in its affine term
(:func:`with_disturbance`), so that the realtime QP and the CFTOC solve the same problem.  Two
constant disturbances on two of the tracked errors' drivers take the steady offset of e_y and e_psi
to zero (the standard offset-free condition: as many disturbances as tracked outputs, the
augmented pair observable).
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import solve_discrete_are

#: Process-noise variance of the disturbances per step [(m/s^2)^2, (rad/s^2)^2]: how fast the
#: estimate may move (larger: faster, and more of each transient the model does not have, such as
#: a servo's lag, taken for a disturbance).  Chosen on the road-car scenarios from four pairs
#: between (0.02, 0.004)^2 and (0.1, 0.02)^2: the lane change's error 0.11 m against 0.45-0.63 m,
#: the 30 %-stiffness curve's steady offset 0.9 cm against 1.0-1.7 cm.
DISTURBANCE_NOISE = (0.02**2, 0.004**2)
#: Process-noise variance of the model states per step (their prediction error) and the
#: measurement-noise variance of each measured state (units of each state, squared).
STATE_NOISE = 1e-8
MEASUREMENT_NOISE = 1e-6


def disturbance_map(states: tuple, dt: float) -> np.ndarray:
    """B_d (n, 2): a lateral acceleration on v_y and a yaw acceleration on r, held over dt [s]."""
    out = np.zeros((len(states), 2))
    out[states.index("v_y"), 0] = dt
    out[states.index("r"), 1] = dt
    return out


def _problem_map(problem) -> np.ndarray:
    """B_d over all of a problem's states (zero on the rate-aware form's increment states)."""
    n0 = problem.info.get("vehicle_states", problem.n)
    Bd = np.zeros((problem.n, 2))
    Bd[:n0] = disturbance_map(problem.states[:n0], problem.dt)
    return Bd


def with_disturbance(problem, d: np.ndarray):
    """The problem with B_d d in every stage's affine term (``info["disturbance"]`` records d)."""
    import dataclasses
    shift = _problem_map(problem) @ np.asarray(d, float)
    if problem.info.get("time_invariant"):
        from .problem import _repeat
        Dd = _repeat(np.asarray(problem.Dd)[0] + shift, problem.N)
    else:
        Dd = np.asarray(problem.Dd) + shift
    info = {**problem.info, "disturbance": np.array(d, float)}
    return dataclasses.replace(problem, Dd=Dd, info=info)


class DisturbanceEstimator:
    """Steady-state Kalman filter of the model state and the two disturbances (module card)."""

    def __init__(self):
        self.reset()

    def reset(self) -> None:
        """Forget the estimate (d = 0)."""
        self.d = np.zeros(2)
        self._gain = None
        self._last = None          # the previous step's prediction of this step's state (no disturbance)

    @property
    def estimate(self) -> np.ndarray:
        """(d_a [m/s^2], d_r [rad/s^2])."""
        return self.d.copy()

    def update(self, problem) -> np.ndarray:
        """Correct the estimate with this step's measured model state; returns d."""
        n = problem.info.get("vehicle_states", problem.n)
        x_meas = np.asarray(problem.x0, float)[:n]
        Bd = disturbance_map(problem.states[:n], problem.dt)
        if self._gain is None:
            A = np.asarray(problem.A[0])[:n, :n]
            Az = np.block([[A, Bd], [np.zeros((2, n)), np.eye(2)]])
            Cz = np.hstack([np.eye(n), np.zeros((n, 2))])
            Qw = np.diag(np.concatenate([np.full(n, STATE_NOISE), DISTURBANCE_NOISE]))
            Rv = np.eye(n) * MEASUREMENT_NOISE
            S = solve_discrete_are(Az.T, Cz.T, Qw, Rv)
            self._gain = S @ Cz.T @ np.linalg.inv(Cz @ S @ Cz.T + Rv)
        if self._last is None:
            x_est = x_meas
        else:
            x_pred = self._last + Bd @ self.d
            z = np.concatenate([x_pred, self.d]) + self._gain @ (x_meas - x_pred)
            x_est, self.d = z[:n], z[n:]
        self._x = x_est
        return self.d.copy()

    def applied(self, problem, u0: np.ndarray) -> None:
        """Record where the step's model takes the estimate under the decision applied (without the
        disturbance, added at the next update): the next prediction."""
        n = problem.info.get("vehicle_states", problem.n)
        x = np.concatenate([self._x, np.asarray(problem.x0, float)[n:]])      # the rate form's increments
        c0 = problem.affine()[0] - _problem_map(problem) @ self.d
        self._last = (np.asarray(problem.A[0]) @ x + np.asarray(problem.B[0]) @ np.asarray(u0, float) + c0)[:n]
