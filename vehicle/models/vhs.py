"""VHS (Dallara AV-21) 5-state model and its 6-state path-tracking form
(paper Section II-B, MODEL_NOTES 2).

Model card
----------
States ``STATES``: y [m], v_y [m/s], r [rad/s], phi [rad], phi_dot [rad/s]
with the VHS roll sign (sprung CoG moves to +y: phi = -phi_ISO, see
:data:`ROLL_SIGN`).  ``PATH_STATES``: e_y [m], e_psi [rad], v_y, r, phi, phi_dot.
Inputs: the 8 per-wheel actuators; the controller ties the front steers.
Corrected body (I_O roll inertia about the roll axis, D = m I_O - m_s^2 h_s^2,
k' = k_phi - m_s g h_s):
  A_F rows: y_dot = v_y; v_y_dot = -u r + m_s h_s (k' phi + c_phi phi_dot)/D;
  phi_ddot = -m (k' phi + c_phi phi_dot)/D;
  B_F: v_y <- I_O/D F_Y, r <- M_Z/I_zz, phi_dot <- -m_s h_s/D F_Y;
  C_phi = [0, g, 0, 0, 0] (neutral banking speed u r = g phi_r: no roll).
Path form: e_psi_dot = r - u kappa_ref, e_y_dot = v_y + u e_psi.
``variant="paper"``: the printed A_F, B_F, C_phi with denominator
m (I_xx + h_s^2 m - h_s^2 m_s), I_xx about the sprung CoG, k_s l_s^2 = 2 k_phi,
b_s l_s^2 = 2 c_phi.
"""
from __future__ import annotations

import numpy as np

from ..geometry import ACTUATORS, corner_to_cog_matrix
from ..params import GRAVITY, VehicleParams
from .common import LinearModel, ModelStructure, OperatingPoint, assemble, speed_structure

STATES = ("y", "v_y", "r", "phi", "phi_dot")
PATH_STATES = ("e_y", "e_psi", "v_y", "r", "phi", "phi_dot")
INPUTS = ACTUATORS

#: phi_model = ROLL_SIGN * phi_plant (the plant uses the ISO sign).
ROLL_SIGN = -1.0


def body_matrices(p: VehicleParams, u: float, variant: str = "corrected"):
    """(A_F 5x5, B_F 5x3, C_phi 5) of the VHS body."""
    m, ms, hs, g = p.m, p.m_s, p.h_s, GRAVITY
    A_F = np.zeros((5, 5))
    A_F[0, 1] = 1.0
    A_F[1, 2] = -u
    A_F[3, 4] = 1.0
    B_F = np.zeros((5, 3))
    B_F[2, 2] = 1.0 / p.I_zz
    C_phi = np.zeros(5)
    if variant == "corrected":
        D = p.roll_denominator
        k = p.k_phi - ms * g * hs
        A_F[1, 3], A_F[1, 4] = ms * hs * k / D, ms * hs * p.c_phi / D
        A_F[4, 3], A_F[4, 4] = -m * k / D, -m * p.c_phi / D
        B_F[1, 1], B_F[4, 1] = p.I_xx_roll / D, -ms * hs / D
        C_phi[1] = g
    else:
        Ixx = p.I_xx_cg
        Dp = m * (Ixx + hs**2 * m - hs**2 * ms)
        half_ks_ls2 = p.k_phi            # 0.5 k_s l_s^2
        bs_ls2 = 2.0 * p.c_phi           # b_s l_s^2
        A_F[1, 3] = (-g * hs**2 * m * ms + hs * half_ks_ls2 * ms) / Dp
        A_F[1, 4] = bs_ls2 * hs * ms / Dp
        A_F[4, 3] = (g * hs * m**2 - half_ks_ls2 * m) / Dp
        A_F[4, 4] = -bs_ls2 * m / Dp
        B_F[1, 1] = (Ixx + m * hs**2) / Dp
        B_F[4, 1] = m * hs / (2 * Dp)
        C_phi[1] = (g * m**2 * hs**2 + g * Ixx * m) / Dp
        C_phi[4] = -g * hs * m**2 / Dp
    return A_F, B_F, C_phi


def structure(p: VehicleParams, u: float, variant: str = "corrected", path: bool = False) -> ModelStructure:
    """The 5-state or path form's tire-free parts at speed u [m/s]; f_x = Q/R_w (built once per
    vehicle and variant, evaluated per speed: :func:`~vehicle.models.common.speed_structure`)."""
    return speed_structure(build_structure, p, float(u), variant, path)


def build_structure(p: VehicleParams, u: float, variant: str = "corrected", path: bool = False) -> ModelStructure:
    """:func:`structure`, built from the body matrices."""
    A_F, B_F, C_phi = body_matrices(p, u, variant)
    if path:
        # insert e_psi after e_y: e_y_dot = v_y + u e_psi, e_psi_dot = r - u kappa
        idx = [0, 2, 3, 4, 5]  # where the 5 body states sit among 6
        n = 6
        A_struct = np.zeros((n, n))
        A_struct[np.ix_(idx, idx)] = A_F
        A_struct[0, 1] = u
        A_struct[1, 3] = 1.0
        B_Fn = np.zeros((n, 3))
        B_Fn[idx] = B_F
        C_phin = np.zeros(n)
        C_phin[idx] = C_phi
        C_kappa = np.zeros(n)
        C_kappa[1] = -u
        states, col_v, col_r = PATH_STATES, 2, 3
        A_F, B_F, C_phi = A_struct, B_Fn, C_phin
    else:
        C_kappa = np.zeros(5)
        states, col_v, col_r = STATES, 1, 2
    n = len(states)
    return ModelStructure(kind="vhs_path" if path else "vhs", states=states, A_struct=A_F,
                          BL=B_F @ corner_to_cog_matrix(p), T_fixed=np.zeros((n, 8)), E_direct=np.zeros((n, 8)),
                          C_phi=C_phi, C_kappa=C_kappa, col_v=col_v, col_r=col_r, col_omega=-1, slip_law=False)


def linear_model(p: VehicleParams, op: OperatingPoint, actuators="front_steer", variant: str = "corrected",
                 path: bool = False) -> LinearModel:
    """Continuous-time (A, E, B, D, C_phi[, C_kappa]) of the VHS vehicle.

    Parameters
    ----------
    p : VehicleParams
        A ``vhs`` vehicle.
    op : OperatingPoint
        Speed [m/s], W0 (torques 0), linearized tires.
    actuators : str or tuple
        T_w configuration (default ``front_steer``).
    variant : str
        ``"corrected"`` or ``"paper"``.
    path : bool
        Return the 6-state path-tracking form (e_y, e_psi, ...).
    """
    return assemble(p, structure(p, op.speed, variant, path), op, actuators, variant)
