"""Pieces shared by the linear MPC models: the operating point, the model
container, and the tire-force-to-state assembly of the paper's Section II.

Model card
----------
The paper's continuous-time model (eq. after L_c, MODEL_NOTES 1-2) is

    x_dot = A x + E W + B U + D + C_phi phi_r (+ C_kappa kappa_ref)

with per-wheel actuation W = [Q_1, delta_1, ..., Q_4, delta_4] held at its
operating value W0, increments U, B = E T_w.  Tire forces are linearized as
f = B1 x + B2 W + D1 and reach the states through F = L_c L_w f.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from ..geometry import ACTUATORS, WHEELS, corner_to_cog_matrix, lateral_offsets, longitudinal_offsets
from ..tires import TireLinearization

VARIANTS = ("corrected", "paper")

#: Actuator configurations T_w (paper eq. 9): which of W's entries the
#: controller may change.
ACTUATOR_CONFIGS = {
    "torque_vectoring": tuple(f"torque_{w}" for w in WHEELS),
    "front_steer": ("steer_fl", "steer_fr"),
    "all": ACTUATORS,
    "none": (),
}


def actuator_matrix(active) -> np.ndarray:
    """T_w (8 x 8 diagonal 0/1, read-only) for a configuration name or a tuple of actuator names."""
    names = ACTUATOR_CONFIGS[active] if isinstance(active, str) else tuple(active)
    return _actuator_matrix(names)


@lru_cache(maxsize=32)
def _actuator_matrix(names: tuple) -> np.ndarray:
    unknown = set(names) - set(ACTUATORS)
    if unknown:
        raise ValueError(f"unknown actuator(s) {sorted(unknown)}; known: {ACTUATORS}")
    T = np.diag([1.0 if a in names else 0.0 for a in ACTUATORS])
    T.setflags(write=False)
    return T


@dataclass(frozen=True, kw_only=True)
class OperatingPoint:
    """Where the linear model is taken.

    Parameters
    ----------
    speed : float
        Longitudinal speed u [m/s].
    actuation : ndarray
        W0 in ``ACTUATORS`` order [N m, rad].
    tires : TireLinearization
        Per-wheel (fl, fr, rl, rr) tire forces and stiffnesses.
    yaw_rate : float
        r at the operating point [rad/s] (the slip-ratio linearization uses it).
    omega : ndarray
        Wheel speeds at the operating point [rad/s] (EV).
    """

    speed: float
    actuation: np.ndarray
    tires: TireLinearization
    yaw_rate: float = 0.0
    omega: np.ndarray = field(default_factory=lambda: np.zeros(4))

    def steer(self) -> np.ndarray:
        """Operating steer angles delta_i(0) [rad] per wheel."""
        return np.asarray(self.actuation)[1::2]

    def torque(self) -> np.ndarray:
        """Operating torques Q_i(0) [N m] per wheel."""
        return np.asarray(self.actuation)[0::2]


@dataclass(frozen=True, kw_only=True)
class LinearModel:
    """Continuous-time linear model x_dot = A x + E W + B U + D + C_phi phi_r + C_kappa kappa.

    Attributes
    ----------
    kind : str
        ``"general_ev"``, ``"vhs"`` or ``"vhs_path"``.
    variant : str
        ``"corrected"`` (MODEL_NOTES) or ``"paper"`` (as printed).
    states, inputs : tuple of str
        Row/column names; ``inputs`` are the 8 actuators of W and U.
    A, E, B : ndarray
        State (n x n), actuation (n x 8) and increment (n x 8, = E T_w) matrices.
    D, C_phi, C_kappa : ndarray
        Affine term, bank-angle column, reference-curvature column (n).
    T_w : ndarray
        Actuator configuration (8 x 8).
    speed : float
        Speed u [m/s] of the model.
    """

    kind: str
    variant: str
    states: tuple
    inputs: tuple
    A: np.ndarray
    E: np.ndarray
    B: np.ndarray
    D: np.ndarray
    C_phi: np.ndarray
    C_kappa: np.ndarray
    T_w: np.ndarray
    speed: float

    def derivative(self, x, W, U=None, bank: float = 0.0, kappa: float = 0.0) -> np.ndarray:
        """x_dot for state x, actuation W, increments U (default 0), bank [rad], curvature [1/m]."""
        U = np.zeros(len(self.inputs)) if U is None else U
        return self.A @ x + self.E @ W + self.B @ U + self.D + self.C_phi * bank + self.C_kappa * kappa


def rotation_blocks(steer: np.ndarray) -> np.ndarray:
    """L_w (8 x 8): blockdiag of 2-D rotations by the operating steer angles."""
    steer = np.asarray(steer, dtype=float)
    c, s = np.cos(steer), np.sin(steer)
    L = np.zeros((8, 8))
    L[_EVEN, _EVEN] = c
    L[_EVEN, _ODD] = -s
    L[_ODD, _EVEN] = s
    L[_ODD, _ODD] = c
    return L


_EVEN, _ODD = np.arange(0, 8, 2), np.arange(1, 8, 2)


def lateral_force_map(p, op: OperatingPoint, col_v: int, col_r: int, n: int):
    """B1 (8 x n), B2 (8 x 8), D1 (8) for the lateral tire forces, and zero f_x rows.

    f_y,i = c~_i (delta_i - (v + a_i r)/u) + F_y,i(0) - c~_i alpha_i(0)
    (paper eqs. 1-7 with c~ in B1, MODEL_NOTES 1).  ``col_v``/``col_r`` are the
    state columns of v_y and r.
    """
    u = op.speed
    a = longitudinal_offsets(p)
    B1, B2, D1 = np.zeros((8, n)), np.zeros((8, 8)), np.zeros(8)
    t = op.tires
    for i, w in enumerate(WHEELS):
        row = 2 * i + 1
        c = t.c_alpha[i]
        B1[row, col_v] = -c / u
        B1[row, col_r] = -a[w] * c / u
        B2[row, 2 * i + 1] = c
        D1[row] = t.F_y[i] - c * t.alpha[i]
    return B1, B2, D1


def torque_as_force(p, B2: np.ndarray) -> None:
    """Set f_x,i = Q_i / R_w (the paper's eq. 1) in B2, in place."""
    for i in range(4):
        B2[2 * i, 2 * i] = 1.0 / p.R_w


def slip_force_map(p, op: OperatingPoint, B1: np.ndarray, D1: np.ndarray, col_r: int, col_omega: int) -> None:
    """Longitudinal tire force linearized in wheel speed and yaw rate, in place.

    f_x,i = f_x,i(0) + c_sigma,i (dsigma/domega (omega_i - omega_i(0)) + dsigma/dr (r - r(0)))
    with sigma_i = R_w omega_i/(u - s_i r) - 1 (straight wheel).  MODEL_NOTES
    section 1 takes sigma = (R_w omega - u)/u; the yaw-rate term is kept here
    because the plant's outer wheels do run faster in a turn, and without it
    the linear model misses a yaw damping of about half the lateral tires'
    at 80 km/h.
    """
    u, r0 = op.speed, op.yaw_rate
    s = lateral_offsets(p)
    t = op.tires
    for i, w in enumerate(WHEELS):
        v_c = u - s[w] * r0
        ds_dw = p.R_w / v_c
        ds_dr = p.R_w * op.omega[i] * s[w] / v_c**2
        row = 2 * i
        B1[row, col_omega + i] = t.c_sigma[i] * ds_dw
        B1[row, col_r] += t.c_sigma[i] * ds_dr
        D1[row] = t.F_x[i] - t.c_sigma[i] * (ds_dw * op.omega[i] + ds_dr * r0)


@dataclass(frozen=True, eq=False)
class ModelStructure:
    """What a linear model takes from the vehicle, the speed and the variant alone (read-only arrays).

    The model at an operating point is then (:func:`assemble`)

        to_body = BL L_w(delta0) + T_fixed,   f = B1 x + B2 W + D1 (the linearized tires),
        A = A_struct + to_body B1,   E = to_body B2 + E_direct,   D = to_body D1,

    with the lateral tire rows of B1, B2, D1 from :func:`lateral_force_map` and the
    longitudinal ones from :func:`slip_force_map` (``slip_law``) or f_x = Q/R_w.  The
    compiled stage kernel of :mod:`realtime.kernel` reads the same structure.

    Attributes
    ----------
    kind : str
        ``"general_ev"``, ``"vhs"`` or ``"vhs_path"``.
    states : tuple of str
    A_struct : ndarray (n, n)
        Tire-free dynamics.
    BL : ndarray (n, 8)
        B_F L_c padded to n rows: stacked corner forces (in the body frame) to state derivatives.
    T_fixed, E_direct : ndarray (n, 8)
        Tire-frame forces and actuation entering without the steer rotation (EV wheel spin rows).
    C_phi, C_kappa : ndarray (n)
    col_v, col_r, col_omega : int
        State columns of v_y, r and the first wheel speed (-1: none).
    slip_law : bool
        Longitudinal forces from the slip-ratio linearization (else f_x = Q/R_w).
    """

    kind: str
    states: tuple
    A_struct: np.ndarray
    BL: np.ndarray
    T_fixed: np.ndarray
    E_direct: np.ndarray
    C_phi: np.ndarray
    C_kappa: np.ndarray
    col_v: int
    col_r: int
    col_omega: int
    slip_law: bool

    def __post_init__(self):
        for name in ("A_struct", "BL", "T_fixed", "E_direct", "C_phi", "C_kappa"):
            a = np.ascontiguousarray(getattr(self, name), dtype=float)
            a.setflags(write=False)
            object.__setattr__(self, name, a)


def assemble(p, struct: ModelStructure, op: OperatingPoint, actuators, variant: str) -> LinearModel:
    """The continuous-time linear model of ``struct`` at the operating point ``op`` (see :class:`ModelStructure`)."""
    n = len(struct.states)
    B1, B2, D1 = lateral_force_map(p, op, col_v=struct.col_v, col_r=struct.col_r, n=n)
    if struct.slip_law:
        slip_force_map(p, op, B1, D1, col_r=struct.col_r, col_omega=struct.col_omega)
    else:
        torque_as_force(p, B2)
    to_body = rotate_corner_columns(struct.BL, op.steer()) + struct.T_fixed
    E = to_body @ B2 + struct.E_direct
    T_w = actuator_matrix(actuators)
    return LinearModel(
        kind=struct.kind, variant=variant, states=struct.states, inputs=ACTUATORS,
        A=struct.A_struct + to_body @ B1, E=E, B=E @ T_w, D=to_body @ D1, C_phi=struct.C_phi,
        C_kappa=struct.C_kappa, T_w=T_w, speed=op.speed,
    )


def body_force_input(p, op: OperatingPoint, B_F: np.ndarray) -> np.ndarray:
    """B_F L_c L_w (n_body x 8): stacked tire forces to body-state derivatives."""
    return rotate_corner_columns(B_F @ corner_to_cog_matrix(p), op.steer())


def rotate_corner_columns(M: np.ndarray, steer) -> np.ndarray:
    """M L_w for L_w = :func:`rotation_blocks` (steer), without forming L_w: each wheel's column
    pair (x, y) becomes (c x + s y, c y - s x)."""
    steer = np.asarray(steer, dtype=float)
    c, s = np.cos(steer), np.sin(steer)
    Mx, My = M[:, 0::2], M[:, 1::2]
    out = np.empty_like(M)
    out[:, 0::2] = Mx * c + My * s
    out[:, 1::2] = My * c - Mx * s
    return out


#: Speeds [m/s] at which a structure builder is evaluated to split it into A0 + u A1 (the third checks it).
_AFFINE_SPEEDS = (1.0, 2.0, 37.25)


@lru_cache(maxsize=64)
def _affine_parts(builder, p, args: tuple):
    """(structure at u = 1, A0, A1, K0, K1) with A_struct = A0 + u A1 and C_kappa = K0 + u K1 at every
    speed, or None where the builder's structure is not affine in u (checked at a third speed, exactly)."""
    s1, s2, s3 = (builder(p, u, *args) for u in _AFFINE_SPEEDS)
    A1, K1 = s2.A_struct - s1.A_struct, s2.C_kappa - s1.C_kappa
    A0, K0 = s1.A_struct - A1, s1.C_kappa - K1
    u3 = _AFFINE_SPEEDS[2]
    fixed = all(np.array_equal(getattr(s1, f), getattr(s3, f)) for f in ("BL", "T_fixed", "E_direct", "C_phi"))
    if not (fixed and np.array_equal(A0 + u3 * A1, s3.A_struct) and np.array_equal(K0 + u3 * K1, s3.C_kappa)):
        return None
    for a in (A0, A1, K0, K1):
        a.setflags(write=False)
    return s1, A0, A1, K0, K1


_LAST: dict = {}


def speed_structure(builder, p, u: float, *args) -> "ModelStructure":
    """``builder(p, u, *args)``'s structure, built once per vehicle and variant and evaluated at each
    speed as A0 + u A1 (a few microseconds), so that a speed that is not held exactly (a plant with
    its own speed controller) costs no rebuild.  The same speed twice in a row gives the same object."""
    key = (builder, p, args)
    last = _LAST.get(key)
    if last is not None and last[0] == u:
        return last[1]
    parts = _affine_parts(builder, p, args)
    if parts is None:
        out = builder(p, u, *args)
    else:
        s1, A0, A1, K0, K1 = parts
        A, K = A0 + u * A1, K0 + u * K1
        A.setflags(write=False)
        K.setflags(write=False)
        out = ModelStructure(kind=s1.kind, states=s1.states, A_struct=A, BL=s1.BL, T_fixed=s1.T_fixed,
                             E_direct=s1.E_direct, C_phi=s1.C_phi, C_kappa=K, col_v=s1.col_v, col_r=s1.col_r,
                             col_omega=s1.col_omega, slip_law=s1.slip_law)
    if len(_LAST) > 64:
        _LAST.clear()
    _LAST[key] = (u, out)
    return out
