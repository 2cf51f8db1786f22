"""Quantities the paper's controllers constrain and plot (MODEL_NOTES section 4).

Every function takes SI inputs, names its unit, and is written against a
math-ops namespace where it touches a state, so the NMPC can reuse it.
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from .geometry import LEFT, WHEELS, lateral_offsets, longitudinal_offsets
from .ops import NUMPY, MathOps
from .params import GRAVITY, VehicleParams

#: Slowest speed the models accept [m/s].  Slip angles and the linear models
#: divide by u; below this the division amplifies noise without meaning.
MIN_SPEED = 1.0


def check_speed(u: float, what: str = "speed") -> float:
    """Return u [m/s] as float, or raise ValueError naming the minimum."""
    u = float(u)
    if not math.isfinite(u):
        raise ValueError(f"{what} must be finite, got {u}")
    if u < MIN_SPEED:
        raise ValueError(f"{what} = {u} m/s is below the models' minimum {MIN_SPEED} m/s (they divide by u)")
    return u


def rollover_coefficients(p: VehicleParams) -> tuple[float, float]:
    """(C1 [1/rad], C2 [s/rad]) of RI = C1 phi + C2 phi_dot (paper Section III-A).

    RI equals (F_z,right - F_z,left)/(m g) with phi positive right side down.
    """
    X = p.m_s * p.h_R + p.m_u * p.h_u
    factor = 1 + X / (p.m_s * p.h_s)
    c1 = 2 / (p.m * GRAVITY * p.track) * (p.k_phi * factor - X * GRAVITY)
    c2 = 2 * p.c_phi / (p.m * GRAVITY * p.track) * factor
    return c1, c2


def rollover_index(p: VehicleParams, phi, phi_dot):
    """RI [-] at roll angle phi [rad] and rate phi_dot [rad/s] (ISO roll sign)."""
    c1, c2 = rollover_coefficients(p)
    return c1 * phi + c2 * phi_dot


def normal_loads(p: VehicleParams, phi, phi_dot, bank: float = 0.0, ops: MathOps = NUMPY) -> dict:
    """Tire normal loads F_z [N] per wheel.

    Static loads from the axle positions with gravity's road-normal part
    g cos(bank); lateral transfer F_z,R - F_z,L = m g RI, shared between the
    axles in proportion to their static loads.  ``phi`` [rad], ``phi_dot``
    [rad/s] in the ISO sign (right side down positive), ``bank`` [rad] (a symbol of ``ops`` too).
    """
    g_n = GRAVITY * (math.cos(bank) if isinstance(bank, (int, float)) else ops.cos(bank))
    transfer = p.m * GRAVITY * rollover_index(p, phi, phi_dot)
    l = p.wheelbase
    share = {"f": p.l_r / l, "r": p.l_f / l}
    loads = {}
    for w in WHEELS:
        axle = w[0]
        static = p.m * g_n * share[axle] / 2
        side = -0.5 if w in LEFT else 0.5
        loads[w] = static + side * share[axle] * transfer
    return loads


def slip_angles(p: VehicleParams, u, v_y, r, steer: dict, ops: MathOps = NUMPY) -> dict:
    """alpha_i = delta_i - atan((v_y + a_i r)/(u - s_i r)) [rad] per wheel.

    ``steer`` maps wheel name to delta_i [rad]; u, v_y [m/s], r [rad/s].  At
    small angles this is the paper's eq. 2.
    """
    a, s = longitudinal_offsets(p), lateral_offsets(p)
    return {w: steer[w] - ops.atan((v_y + a[w] * r) / (u - s[w] * r)) for w in WHEELS}


def slip_ratios(p: VehicleParams, u, v_y, r, steer: dict, omega: dict, ops: MathOps = NUMPY) -> dict:
    """sigma_i = (R_w w_i - v_wx,i)/v_wx,i [-], v_wx the wheel-centre speed along the wheel."""
    a, s = longitudinal_offsets(p), lateral_offsets(p)
    out = {}
    for w in WHEELS:
        v_wx = (u - s[w] * r) * ops.cos(steer[w]) + (v_y + a[w] * r) * ops.sin(steer[w])
        out[w] = (p.R_w * omega[w] - v_wx) / v_wx
    return out


@lru_cache(maxsize=64)
def _corners(p: VehicleParams) -> tuple[np.ndarray, ...]:
    """(a_i, s_i, side_i, axle share_i) per wheel in WHEELS order, read-only."""
    a, s = longitudinal_offsets(p), lateral_offsets(p)
    l = p.wheelbase
    arrays = (np.array([a[w] for w in WHEELS]), np.array([s[w] for w in WHEELS]),
              np.array([-0.5 if w in LEFT else 0.5 for w in WHEELS]),
              np.array([p.l_r / l if w[0] == "f" else p.l_f / l for w in WHEELS]))
    for x in arrays:
        x.setflags(write=False)
    return arrays


def wheel_slips(p: VehicleParams, u, v_y, r, steer, omega=None):
    """(alpha, sigma) arrays (..., 4) in WHEELS order: :func:`slip_angles` and :func:`slip_ratios`
    on numpy arrays, broadcast over leading axes of v_y, r (sigma None without ``omega``)."""
    a, s, _, _ = _corners(p)
    v_y, r = np.asarray(v_y, float)[..., None], np.asarray(r, float)[..., None]
    steer = np.asarray(steer, float)
    alpha = steer - np.arctan((v_y + a * r) / (u - s * r))
    if omega is None:
        return alpha, None
    v_wx = (u - s * r) * np.cos(steer) + (v_y + a * r) * np.sin(steer)
    return alpha, (p.R_w * np.asarray(omega, float) - v_wx) / v_wx


def wheel_loads(p: VehicleParams, phi, phi_dot, bank: float = 0.0) -> np.ndarray:
    """:func:`normal_loads` as an array (..., 4) in WHEELS order, broadcast over phi, phi_dot."""
    _, _, side, share = _corners(p)
    transfer = p.m * GRAVITY * rollover_index(p, np.asarray(phi, float), np.asarray(phi_dot, float))[..., None]
    return p.m * GRAVITY * math.cos(bank) * share / 2 + side * share * transfer


def desired_yaw_rate(p: VehicleParams, u: float, delta_d: float) -> float:
    """r_d [rad/s]: sign(delta_d) min(|u delta_d/(l + k_us u^2)|, mu_y g/u) (MODEL_NOTES 4)."""
    u = check_speed(u)
    r_b = u * delta_d / (p.wheelbase + p.k_us_d * u**2)
    return math.copysign(min(abs(r_b), p.mu_y * GRAVITY / u), delta_d) if delta_d else 0.0


def yaw_rate_bound(p: VehicleParams, u: float) -> float:
    """r_max = mu_y g / u [rad/s]."""
    return p.mu_y * GRAVITY / check_speed(u)


def rear_slip(p: VehicleParams, u, v_y, r):
    """Rear-axle slip angle (-v_y + l_r r)/u [rad], bounded by alpha_max (MODEL_NOTES 4)."""
    return (-v_y + p.l_r * r) / u


def wheel_speed_bounds(p: VehicleParams, u: float, exact: bool = True) -> tuple[float, float]:
    """(w_min, w_max) [rad/s] keeping |slip ratio| within lambda_max.

    ``exact``: (1-lambda) u/R_w <= w <= u/(R_w (1-lambda)) (MODEL_NOTES 4);
    otherwise the paper's u/R_w (1 -+ lambda_max).
    """
    w0, lam = check_speed(u) / p.R_w, p.lambda_max
    return ((1 - lam) * w0, w0 / (1 - lam)) if exact else ((1 - lam) * w0, (1 + lam) * w0)


def friction_circle_torque(p: VehicleParams, F_z, F_y):
    """Torque bound R_w f_x^p [N m], f_x^p = mu_x F_z sqrt(1 - (F_y/(mu_y F_z))^2).

    The paper compares the force f_x^p with a torque; the bound on
    |Q_i(0) + dQ_i| is R_w f_x^p (MODEL_NOTES 4).  Loads F_z, F_y in N.
    """
    F_z, F_y = np.asarray(F_z, float), np.asarray(F_y, float)
    ratio = np.clip(F_y / (p.mu_y * F_z), -1.0, 1.0)
    return p.R_w * p.mu_x * F_z * np.sqrt(1 - ratio**2)


def checkpoint_steer(x_d: float, y_d: float, v_y: float, u: float) -> float:
    """delta_d [rad] toward a checkpoint (x_d, y_d) [m] relative to the car (MODEL_NOTES 4)."""
    return math.atan2(y_d, x_d) - v_y / check_speed(u)
