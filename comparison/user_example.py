"""A worked example of a user's plant and a user's controller: copy this file and change it.

Model card
----------
``BicyclePlant``: a planar single-track car with linear tires (no roll, no load
transfer, speed held), integrated by RK4.  Each axle's cornering stiffness is twice the
vehicle's per-tire value on that axle (``C_alpha_f``, ``C_alpha_r`` where the file gives
them, else ``C_alpha``).  It implements the plant interface of
:mod:`vehicle.plant_interface`: ``reset``, ``step``, ``measure``, ``report``.  It has
no roll, so it reports RI as missing (NaN), and it splits each axle's slip and force
equally over its two wheels.  It applies the front steer only (``actuated``).  States
(its own order): x, y, psi [m, m, rad], v_y [m/s], r [rad/s].  It passes
``latstab plant-check comparison.user_example:BicyclePlant --vehicle dallara_av21``: run the
check on an adapter of your own before trusting a closed loop on it.

``LQRController``: an unconstrained LQR on latstab's own MPC problem.  Each step it
builds the problem the realtime MPC would solve (:func:`vehicle.problem.build_problem`),
takes the first stage's model (A, B) and the scenario's weights (Q, R), and applies
u = -K (x_0 - x_ref,1) with K from the discrete Riccati equation, clipped to the
input bounds.  It implements the controller interface of :mod:`comparison.controllers`
and exposes its problem and plan, so ``latstab crosscheck --controller`` compares its
first move with the CFTOC's.

Use (from the repository root, or with this file in the current folder as ``my_example``)::

    latstab run dallara_overtake_nominal --plant comparison.user_example:BicyclePlant
    latstab run dallara_overtake_nominal --controller comparison.user_example:LQRController
    latstab compare dallara_overtake_nominal --controllers realtime comparison.user_example:LQRController
    latstab crosscheck dallara_overtake_nominal --controller comparison.user_example:LQRController

or, in a scenario file, ``[plant] kind = "my_example:BicyclePlant"`` with an
``options`` table of keyword arguments.
"""
from __future__ import annotations

import math
import time

import numpy as np
from scipy.linalg import solve_discrete_are

from comparison.controllers import ControlStep
from vehicle.geometry import ACTUATORS, WHEELS
from vehicle.problem import build_problem


class BicyclePlant:
    """Planar single-track car, linear tires (a user's plant; see the module card).

    Parameters
    ----------
    scenario : Scenario
        The scenario (its speed is held).
    vehicle : VehicleParams
        The plant's vehicle: masses, axle positions, per-tire cornering stiffness.
    stiffness_scale : float
        Multiplies the cornering stiffness [-] (a model error to play with).
    """

    STATES = ("x", "y", "psi", "v_y", "r")
    #: it steers the front axle; it has no wheel torques
    actuated = ("steer_fl", "steer_fr")

    def __init__(self, scenario, vehicle, stiffness_scale: float = 1.0):
        self.p, self.u = vehicle, float(scenario.speed)
        c = vehicle.cornering_stiffness             # per tire: one value, or (fl, fr, rl, rr)
        front, rear = (c, c) if isinstance(c, float) else (c[0], c[2])
        self.C_f, self.C_r = 2 * front * float(stiffness_scale), 2 * rear * float(stiffness_scale)   # per axle [N/rad]
        self.name = "user example: linear bicycle"

    def reset(self, start, env=None):
        return np.array([0.0, 0.0, start.psi, start.v_y, start.r])

    def _slips(self, s, delta):
        v_y, r = s[3], s[4]
        return delta - math.atan2(v_y + self.p.l_f * r, self.u), -math.atan2(v_y - self.p.l_r * r, self.u)

    def _rhs(self, s, delta):
        a_f, a_r = self._slips(s, delta)
        F_f, F_r = self.C_f * a_f, self.C_r * a_r
        psi, v_y, r = s[2], s[3], s[4]
        return np.array([self.u * math.cos(psi) - v_y * math.sin(psi), self.u * math.sin(psi) + v_y * math.cos(psi),
                         r, (F_f * math.cos(delta) + F_r) / self.p.m - self.u * r,
                         (self.p.l_f * F_f * math.cos(delta) - self.p.l_r * F_r) / self.p.I_zz])

    def step(self, state, command, dt, env=None):
        delta = 0.5 * (command[ACTUATORS.index("steer_fl")] + command[ACTUATORS.index("steer_fr")])
        s, n = np.asarray(state, float), max(1, math.ceil(dt / 5e-3))
        h = dt / n
        for _ in range(n):
            k1 = self._rhs(s, delta)
            k2 = self._rhs(s + h / 2 * k1, delta)
            k3 = self._rhs(s + h / 2 * k2, delta)
            k4 = self._rhs(s + h * k3, delta)
            s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return s

    def measure(self, state):
        x, y, psi, v_y, r = (float(v) for v in state)
        out = {"x": x, "y": y, "psi": psi, "u": self.u, "v_y": v_y, "r": r, "phi": 0.0, "phi_dot": 0.0}
        out.update({f"omega_{w}": self.u / self.p.R_w for w in WHEELS})
        return out

    def report(self, state, command, env=None):
        delta = 0.5 * (command[ACTUATORS.index("steer_fl")] + command[ACTUATORS.index("steer_fr")])
        a_f, a_r = self._slips(np.asarray(state, float), delta)
        g = 9.81
        out = {"RI": math.nan}                               # no roll: missing, not 0
        for w in WHEELS:
            front = w[0] == "f"
            a = a_f if front else a_r
            load = self.p.m * g * (self.p.l_r if front else self.p.l_f) / self.p.wheelbase / 2
            out.update({f"alpha_{w}": a, f"F_z_{w}": load, f"F_y_{w}": (self.C_f if front else self.C_r) / 2 * a})
        return out


class LQRController:
    """Unconstrained LQR on latstab's MPC problem (a user's controller; see the module card)."""

    def __init__(self, scenario):
        self.p, self.settings, self.name = scenario.vehicle, scenario.settings, "lqr-example"
        self._K = None

    def step(self, x, W0, x_ref, **ref):
        t0 = time.perf_counter()
        prob = build_problem(self.p, self.settings, x, W0, x_ref, **ref)
        A, B = prob.A[0], prob.B[0]
        if self._K is None:     # the gain of the first step's model, kept (like the realtime MPC's)
            P = solve_discrete_are(A, B, prob.Q, prob.R)
            self._K = np.linalg.solve(prob.R + B.T @ P @ B, B.T @ P @ A)
        u0 = np.clip(-self._K @ (prob.x0 - prob.x_ref[0]), prob.u_lb, prob.u_ub)
        plan = np.tile(u0, (prob.N, 1))
        return ControlStep(command=prob.W0 + prob.G @ u0, status="optimal", step_time=time.perf_counter() - t0,
                           problem=prob, u_plan=plan)
