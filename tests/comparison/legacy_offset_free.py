"""A fixture: the offset-free controller as it shipped before the actuator states and the target
calculation (a user's controller, for comparison.stability and the closed loop).

It is kept here, outside the packages, to show that ``latstab stability`` predicts the limit cycle
that design had on ``bmw_curve_06g`` behind the 50 ms servo (2.8 Hz).  What it did:

* a disturbance (lateral, yaw acceleration) entering as B_d = dt [e_v_y, e_r] (one Euler sample),
  estimated by a steady-state Kalman filter of the first step's model (process noise (0.02, 0.004)
  per sample on d, 1e-4 on the states, 1e-3 measurement noise), predicting from the last step's
  model and applied increment;
* no servo in the model; the dead time predicted by the nonlinear plant model holding the servo's
  current steer, the rate form's first increment then measured from the servo moved toward W0 at
  its rate limit;
* the plan penalized about the road's trim, not about a target that accounts for the estimate.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.linalg import solve_discrete_are

from comparison.controllers import ControlStep
from realtime.backends import make_backend
from realtime.qp import build_qp, stabilizing_gain
from vehicle.plant import Environment, Plant, plant_states
from vehicle.problem import build_problem, clip_command
from vehicle.tires import make_tire

DISTURBANCE_VARIANCE = (0.02**2, 0.004**2)
STATE_VARIANCE = 1e-8
MEASUREMENT_VARIANCE = 1e-6


def _map(states, n, dt):
    B = np.zeros((n, 2))
    B[states.index("v_y"), 0] = dt
    B[states.index("r"), 1] = dt
    return B


class LegacyOffsetFree:
    """The old offset-free realtime controller (see the module card); ``legacy_offset_free(scenario)``."""

    name = "legacy-offset-free"

    def __init__(self, scenario):
        self.p = scenario.vehicle
        s = scenario.settings
        self.dead_time = s.dead_time
        self.settings = dataclasses.replace(s, dead_time=0.0, steer_time_constant=0.0, offset_free=False,
                                            linearization="paper")
        self.tire = make_tire(self.p)
        self.chain = make_backend("osqp", max_iter=10000, eps_abs=1e-7, eps_rel=1e-7, time_limit=None)
        self.K = None
        self.d = np.zeros(2)
        self.gain = None
        self.last = None

    # the loop's state for comparison.stability
    def loop_state(self):
        return np.concatenate([self.d, self.last if self.last is not None else np.zeros(0)])

    def set_loop_state(self, v):
        v = np.asarray(v, float)
        self.d = v[:2].copy()
        if self.last is not None:
            self.last = v[2:].copy()

    def step(self, x, W0, x_ref, *, bank=0.0, kappa=0.0, y_ref=0.0, psi_ref=0.0, actuation=None):
        p, s = self.p, self.settings
        x, W0 = np.asarray(x, float), np.asarray(W0, float)
        if self.dead_time:
            held = W0 if actuation is None else np.asarray(actuation, float)
            x = Plant(p, self.tire, Environment(bank=bank), max_step=0.02).step(x, held, self.dead_time)
            names = plant_states(p)
            ds = float(x[names.index("u")]) * self.dead_time
            k0 = float(np.asarray(kappa, float).flat[0])
            y_ref, psi_ref = y_ref + ds * math.sin(psi_ref + 0.5 * k0 * ds), psi_ref + k0 * ds
            if actuation is not None and s.steer_rate_max:
                a = np.asarray(actuation, float)
                step = np.clip(W0 - a, -s.steer_rate_max * self.dead_time, s.steer_rate_max * self.dead_time)
                actuation = a + np.where(np.arange(8) % 2 == 1, step, W0 - a)
        prob = build_problem(p, s, x, W0, x_ref, tire=self.tire, bank=bank, kappa=kappa, y_ref=y_ref,
                             psi_ref=psi_ref, actuation=actuation)
        n = prob.info["vehicle_states"]
        Bd = _map(prob.states, n, prob.dt)
        x_meas = prob.x0[:n]
        if self.gain is None:
            A = np.asarray(prob.A[0])[:n, :n]
            Az = np.block([[A, Bd], [np.zeros((2, n)), np.eye(2)]])
            Cz = np.hstack([np.eye(n), np.zeros((n, 2))])
            Qw = np.diag(np.concatenate([np.full(n, STATE_VARIANCE), DISTURBANCE_VARIANCE]))
            Rv = np.eye(n) * MEASUREMENT_VARIANCE
            S = solve_discrete_are(Az.T, Cz.T, Qw, Rv)
            self.gain = S @ Cz.T @ np.linalg.inv(Cz @ S @ Cz.T + Rv)
        if self.last is None:
            x_est = x_meas
        else:
            x_pred = self.last + Bd @ self.d
            z = np.concatenate([x_pred, self.d]) + self.gain @ (x_meas - x_pred)
            x_est, self.d = z[:n], z[n:]
        full = np.zeros((prob.n, 2))
        full[:n] = Bd
        shift = full @ self.d
        prob = dataclasses.replace(prob, Dd=np.broadcast_to(np.asarray(prob.Dd)[0] + shift, (prob.N, prob.n)))
        if self.K is None:
            self.K = stabilizing_gain(prob)
        sol = self.chain.solve(build_qp(prob, K=self.K), warm=lambda: (None, None))
        u = sol.u
        xz = np.concatenate([x_est, np.asarray(prob.x0, float)[n:]])
        c0 = prob.affine()[0] - full @ self.d
        self.last = (np.asarray(prob.A[0]) @ xz + np.asarray(prob.B[0]) @ u[0] + c0)[:n]
        command = clip_command(p, prob.W0 + prob.G @ prob.increments(u[:1])[0])
        return ControlStep(command=command, status=sol.status, problem=prob, u_plan=u)


def legacy_offset_free(scenario):
    """The fixture as a user's controller, ``tests.comparison.legacy_offset_free:legacy_offset_free``."""
    return LegacyOffsetFree(scenario)
