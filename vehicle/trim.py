"""Steady-state trim of the nonlinear plant: what the road itself demands.

Model card
----------
At speed u [m/s], on a road of bank phi_r [rad], following a line of
curvature kappa [1/m] with yaw rate r = u kappa, find the side-slip velocity
v_y [m/s], roll angle phi [rad] and front steer delta [rad] (both front wheels)
at which the plant's v_y_dot, r_dot and phi_ddot vanish (phi_dot = 0).  On a
banked straight the car must crab: holding a line across a 23 degree bank
takes about 0.1 rad of slip at the Dallara's tire stiffness.  The path error
that keeps the car on the line is e_psi = -atan(v_y/u).

The MPC reference built from a trim asks the controller only for deviations
from it, so its effort and the slip it adds can be read off separately.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import fsolve

from .geometry import ACTUATORS, WHEELS
from .ops import SCALAR
from .plant import Environment, corner_forces, plant_rhs, plant_states


@dataclass(frozen=True)
class Trim:
    """Steady state: side-slip v_y [m/s], yaw rate r [rad/s], roll phi [rad] (ISO),
    front steer [rad], heading error e_psi [rad], slip angles per wheel [rad]."""

    speed: float
    bank: float
    kappa: float
    v_y: float
    r: float
    phi: float
    steer: float
    e_psi: float
    alpha: dict

    @property
    def max_abs_alpha(self) -> float:
        """Largest slip angle the road demands [rad]."""
        return max(abs(a) for a in self.alpha.values())


#: Newton steps from a nearby trim's root before fsolve takes over (from 1e-3 1/m away it takes 3-4)
NEWTON_STEPS = 12


def trim(p, tire, speed: float, bank: float = 0.0, kappa: float = 0.0, near: Trim | None = None) -> Trim:
    """Steady cornering (or crabbing) state of the VHS plant; raises if none is found.

    ``near``: a trim of the same car, speed and bank at a nearby curvature.  Its root is then the
    one start (continuation along the stable branch it lies on); the several starts below are tried
    only when that start does not converge to a root on the stable side of every tire's curve.
    """
    env = Environment(bank=bank, hold_speed=True)
    names = plant_states(p)
    r = speed * kappa

    def state(z):
        x = dict.fromkeys(names, 0.0)
        x.update(u=speed, v_y=z[0], r=r, phi=z[1])
        return x

    def inputs(z):
        w = dict.fromkeys(ACTUATORS, 0.0)
        w["steer_fl"] = w["steer_fr"] = z[2]
        return w

    resid, jac = _residual(p, tire, speed, bank, r, state, inputs, env)

    # several starts: the linear-tire bicycle model's trim (on the unsaturated side, where the
    # wanted root is), and side-slips around it.  The tire curve has roots on its saturated side
    # too (the same forces at far larger slip): keep the converged root with the least slip.
    a_y = speed * r
    C = 2 * p.C_alpha
    alpha_f, alpha_r = p.m * a_y * p.l_r / (p.wheelbase * C), p.m * a_y * p.l_f / (p.wheelbase * C)
    lin = [p.l_r * r - speed * alpha_r, 0.0, p.wheelbase * kappa + alpha_f - alpha_r]
    starts = [lin] + [[v0, 0.0, p.wheelbase * kappa] for v0 in (0.0, -0.02 * speed, 0.02 * speed,
                                                                -0.1 * speed, 0.1 * speed)]
    def newton(z0):
        """Newton's iteration on the residual from a start near the root (a nearby trim's): a root, or
        None where a step does not shrink or the Jacobian is singular."""
        z, last = np.array(z0, float), np.inf
        for _ in range(NEWTON_STEPS):
            try:
                dz = np.linalg.solve(jac(z), resid(z))
            except np.linalg.LinAlgError:
                return None
            z = z - dz
            size = float(np.max(np.abs(dz)))
            if size <= 1e-12 * (1.0 + float(np.max(np.abs(z)))):
                return z
            if size >= last:                                     # not converging: leave it to fsolve
                return None
            last = size
        return None

    def stable_root(z0, first_newton: bool = False):
        """(root or None, its largest slip angle, the solver's message, its corner forces) from start
        z0; None when the solver does not converge or the root is on the saturated side of a tire's
        curve.  With ``first_newton`` (a start next to the root) Newton's iteration is tried before
        fsolve."""
        z = newton(z0) if first_newton and jac is not None else None
        msg = "Newton's iteration converged"
        if z is None:
            z, info, ok, msg = fsolve(resid, z0, fprime=jac, full_output=True, xtol=1e-12)
            if ok != 1:
                return None, np.inf, msg, None
        if max(abs(v) for v in resid(z)) >= 1e-6:
            return None, np.inf, msg, None
        f = corner_forces(state(z), inputs(z), p, tire, env, SCALAR)
        alphas = np.array([f[f"alpha_{w}"] for w in WHEELS])
        stiffness = tire.linearize(alphas, np.zeros(4), np.array([f[f"F_z_{w}"] for w in WHEELS])).c_alpha
        if not np.all(stiffness > 0):                        # the stable side of every tire's curve
            return None, np.inf, msg, None
        return z, float(np.abs(alphas).max()), msg, f

    best, best_slip, msg, f = None, np.inf, "", None
    if near is not None:
        best, best_slip, msg, f = stable_root([near.v_y, near.phi, near.steer], first_newton=True)
        if best is not None:
            starts = []
    for z0 in starts:
        z, slip, msg_z, f_z = stable_root(z0)
        if z is None:
            msg = msg_z
        elif slip < best_slip - 1e-12:
            best, best_slip, f = z, slip, f_z
    if best is None:
        raise ValueError(f"no steady state at u = {speed} m/s, bank = {bank} rad, kappa = {kappa} 1/m "
                         f"on the stable side of the tire curves (the tires cannot hold it): {msg}")
    z = best                                  # f: its corner forces, from the stability check
    return Trim(speed=speed, bank=bank, kappa=kappa, v_y=float(z[0]), r=r, phi=float(z[1]), steer=float(z[2]),
                e_psi=float(-np.arctan2(z[0], speed)), alpha={w: float(f[f"alpha_{w}"]) for w in WHEELS})


def trim_reference(t: Trim, path_model: bool, roll_sign: float) -> np.ndarray:
    """The VHS model's state vector at the trim (e_y = 0 / y = 0)."""
    body = [t.v_y, t.r, roll_sign * t.phi, 0.0]
    return np.array(([0.0, t.e_psi] if path_model else [0.0]) + body)


def _residual(p, tire, speed, bank, r, state, inputs, env):
    """(residual, its Jacobian or None) in z = (v_y, phi, steer): (v_y_dot, r_dot, phi_ddot) of the
    plant.  From the compiled plant Jacobian (one call gives both, kept for the point it was asked
    at) when the vehicle and tire can key its cache; else Python floats, fsolve differencing them."""
    from .plant import _hashable
    if not _hashable(p, tire):
        def resid(z):
            d = plant_rhs(state(z), inputs(z), p, tire, env, SCALAR)
            return [d["v_y"], d["r"], d["phi_dot"]]
        return resid, None
    from .models.jacobian import plant_jacobian
    names = plant_states(p)
    rows = [names.index(k) for k in ("v_y", "r", "phi_dot")]
    iv, iphi = names.index("v_y"), names.index("phi")
    isf, isr = ACTUATORS.index("steer_fl"), ACTUATORS.index("steer_fr")
    x = np.zeros(len(names))
    x[names.index("u")], x[names.index("r")] = speed, r
    W = np.zeros(len(ACTUATORS))
    memo = {}

    def at(z):
        key = tuple(float(v) for v in z)
        if key not in memo:
            memo.clear()
            x[iv], x[iphi] = key[0], key[1]
            W[isf] = W[isr] = key[2]
            f, Jx, JW, _ = plant_jacobian(p, tire, x, W, bank)
            J = np.column_stack([Jx[rows, iv], Jx[rows, iphi], JW[rows, isf] + JW[rows, isr]])
            memo[key] = (f[rows], J)
        return memo[key]
    return (lambda z: at(z)[0]), (lambda z: at(z)[1])
