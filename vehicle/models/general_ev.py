"""General electric vehicle: 8-state linear model (paper Section II-A, MODEL_NOTES 1).

Model card
----------
States ``STATES``: v_y [m/s], r [rad/s], phi [rad] (right side down
positive), phi_dot [rad/s], omega_fl..omega_rr [rad/s].
Inputs: the 8 per-wheel actuators (torque [N m], steer [rad]).
Body (symmetric mass matrix, D = m I_xx - m_s^2 h_s^2, k' = k_phi - m_s g h_s):
  A_F = [[0, -u, -m_s h_s k'/D, -m_s h_s c_phi/D], [0,0,0,0], [0,0,0,1],
         [0,0, -m k'/D, -m c_phi/D]],
  B_F = [[0, I_xx/D, 0], [0, 0, 1/I_zz], [0,0,0], [0, m_s h_s/D, 0]].
Wheels (corrected): I_w omega_dot_i = Q_i + dQ_i - R_w f_x,i with f_x,i from
the linearized longitudinal tire law, the same f_x feeding F_X and M_Z.
``variant="paper"``: + signs on A_F(1,3), A_F(1,4) as printed, f_x = Q/R_w,
and the printed wheel equation, which then gives omega_dot = 0 identically.
"""
from __future__ import annotations


import numpy as np

from ..geometry import ACTUATORS, WHEELS, corner_to_cog_matrix
from ..params import GRAVITY, VehicleParams
from .common import LinearModel, ModelStructure, OperatingPoint, assemble, speed_structure

STATES = ("v_y", "r", "phi", "phi_dot") + tuple(f"omega_{w}" for w in WHEELS)
INPUTS = ACTUATORS


def body_matrices(p: VehicleParams, u: float, variant: str = "corrected"):
    """(A_F 4x4, B_F 4x3) of the roll-plane body (MODEL_NOTES 1)."""
    D = p.roll_denominator
    k = p.k_phi - p.m_s * GRAVITY * p.h_s
    mh = p.m_s * p.h_s
    sign = -1.0 if variant == "corrected" else 1.0
    A_F = np.array([
        [0.0, -u, sign * mh * k / D, sign * mh * p.c_phi / D],
        [0.0, 0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
        [0.0, 0.0, -p.m * k / D, -p.m * p.c_phi / D],
    ])
    B_F = np.array([
        [0.0, p.I_xx_roll / D, 0.0],
        [0.0, 0.0, 1.0 / p.I_zz],
        [0.0, 0.0, 0.0],
        [0.0, mh / D, 0.0],
    ])
    return A_F, B_F


def structure(p: VehicleParams, u: float, variant: str = "corrected") -> ModelStructure:
    """The model's tire-free parts at speed u [m/s] (built once per vehicle and variant, evaluated per
    speed: :func:`~vehicle.models.common.speed_structure`)."""
    return speed_structure(build_structure, p, float(u), variant)


def build_structure(p: VehicleParams, u: float, variant: str = "corrected") -> ModelStructure:
    """:func:`structure`, built from the body matrices.

    Corrected: each wheel spins by I_w omega_dot = Q + dQ - R_w f_x (rows 4..7,
    unrotated), with f_x from the slip-ratio law; paper: f_x = Q/R_w and no spin rows.
    """
    n = len(STATES)
    A_F, B_F = body_matrices(p, u, variant)
    A = np.zeros((n, n))
    A[:4, :4] = A_F
    BL = np.zeros((n, 8))
    BL[:4] = B_F @ corner_to_cog_matrix(p)
    T_fixed, E_direct = np.zeros((n, 8)), np.zeros((n, 8))
    corrected = variant == "corrected"
    if corrected:
        for i in range(4):
            T_fixed[4 + i, 2 * i] = -p.R_w / p.I_w
            E_direct[4 + i, 2 * i] = 1.0 / p.I_w
    return ModelStructure(kind="general_ev", states=STATES, A_struct=A, BL=BL, T_fixed=T_fixed, E_direct=E_direct,
                          C_phi=np.zeros(n), C_kappa=np.zeros(n), col_v=0, col_r=1,
                          col_omega=4 if corrected else -1, slip_law=corrected)


def linear_model(p: VehicleParams, op: OperatingPoint, actuators="torque_vectoring", variant: str = "corrected") -> LinearModel:
    """Continuous-time (A, E, B, D, C_phi) of the general EV at an operating point.

    Parameters
    ----------
    p : VehicleParams
        A ``general_ev`` vehicle.
    op : OperatingPoint
        Speed [m/s], W0, linearized tires, r(0) [rad/s], omega(0) [rad/s].
    actuators : str or tuple
        T_w configuration name (``torque_vectoring``, ``front_steer``, ``all``) or actuator names.
    variant : str
        ``"corrected"`` or ``"paper"`` (printed wheel law: I_w w_dot = Q + dQ - R_w f_x
        with f_x = (Q + dQ)/R_w, so omega_dot = 0).
    """
    return assemble(p, structure(p, op.speed, variant), op, actuators, variant)
