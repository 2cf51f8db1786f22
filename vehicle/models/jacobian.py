"""The plant's own Jacobian as the MPC's linear model (``linearization = "jacobian"``).

Model card
----------
The paper's models (:mod:`vehicle.models.general_ev`, :mod:`vehicle.models.vhs`) linearize the
tires and keep the body's small-angle form.  This model is instead the algorithmic-differentiation
Jacobian of the very equations the plant integrates (:func:`vehicle.plant.plant_rhs`, on CasADi
symbols through :mod:`vehicle.ops`), at an operating point (x_p0, W0, bank0), reduced to the MPC's
states.  With x_m = S x_p[idx] - c (the model's states read off the plant's, S the roll sign, c the
reference line's offsets):

    A = S J_x[idx, idx] S,   E = S J_W[idx],   C_phi = S J_bank[idx],
    D = S f0[idx] - A x_m0 - E W0 - C_phi bank0,   B = E T_w,

so the model's derivative equals the plant's at the operating point and its partials equal the
plant's there.  Plant states the model does not carry (position, heading for the 5-state VHS model,
speed) are held at their operating values: their contribution is in D.  The path form's e_psi row
keeps its kinematic curvature term -u kappa (C_kappa), which is not a plant equation.  The heading
enters the lateral-position row as the angle to the reference line, psi - psi_ref.
"""
from __future__ import annotations

import numpy as np

from ..plant import plant_states
from ..geometry import ACTUATORS
from .common import LinearModel, ModelStructure, actuator_matrix

#: the plant states each model state is, and its sign (the VHS roll sign is applied by the caller)
_SOURCE = {"y": "y", "e_y": "y", "e_psi": "psi", "v_y": "v_y", "r": "r", "phi": "phi", "phi_dot": "phi_dot"}


def plant_jacobian_function(p, tire):
    """((x_p, W, bank, *extra) -> (f, J_x, J_W, J_bank) of the plant at a held speed, compiled; extra)
    (one function per vehicle and tire structure: see :func:`vehicle.plant.plant_parameters`)."""
    from ..plant import _compiled
    return _compiled("jacobian", p, tire)


def plant_jacobian(p, tire, x_plant, W, bank: float = 0.0):
    """(f0, J_x, J_W, J_bank) of the plant's right-hand side (speed held) at a plant state."""
    names = plant_states(p)
    n = len(names)
    fn, extra = plant_jacobian_function(p, tire)
    f, jx, jw, jb = fn(np.asarray(x_plant, float), np.asarray(W, float), float(bank), *extra)
    return f, jx.reshape(n, n), jw.reshape(n, len(ACTUATORS)), jb


def jacobian_model(p, tire, struct: ModelStructure, x_plant, W, actuators, bank: float = 0.0,
                   psi_ref: float = 0.0, roll_sign: float = 1.0) -> LinearModel:
    """The :class:`LinearModel` on ``struct``'s states from the plant's Jacobian at (x_plant, W, bank);
    ``psi_ref`` [rad] is the reference line's heading, ``roll_sign`` the model's roll sign."""
    names = plant_states(p)
    x = np.array(x_plant, float)
    ipsi = names.index("psi")
    x[ipsi] -= psi_ref                     # the heading as the angle to the line the model tracks
    W = np.asarray(W, float)
    f0, Jx, JW, Jb = plant_jacobian(p, tire, x, W, bank)
    states = struct.states
    idx = np.array([names.index(_SOURCE.get(s, s)) for s in states])
    S = np.array([roll_sign if s in ("phi", "phi_dot") else 1.0 for s in states])
    A = S[:, None] * Jx[np.ix_(idx, idx)] * S[None, :]
    E = S[:, None] * JW[idx]
    C_phi = S * Jb[idx]
    xm0 = S * x[idx]
    xm0 = np.where([s in ("y", "e_y") for s in states], 0.0, xm0)    # no row depends on the offset itself
    D = S * f0[idx] - A @ xm0 - E @ W - C_phi * bank
    T_w = actuator_matrix(actuators)
    return LinearModel(kind=struct.kind, variant="jacobian", states=states, inputs=ACTUATORS, A=A, E=E, B=E @ T_w,
                       D=D, C_phi=C_phi, C_kappa=np.array(struct.C_kappa, float), T_w=T_w, speed=float(x[names.index("u")]))
