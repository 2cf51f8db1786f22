"""Discretization of a continuous linear model with the actuation held over dt.

Model card
----------
x_{k+1} = Ad x_k + Ed W0 + Bd U_k + Dd + Cd_phi phi_r + Cd_kappa kappa_ref.

* ``"zoh"`` (default): exact for piecewise-constant W0, U, the affine term D
  and the disturbances, by one matrix exponential of the augmented matrix
  [[A, [E D C_phi C_kappa]], [0, 0]] dt; Bd = Ed T_w because B = E T_w.
* ``"euler"``: forward Euler, Ad = I + A dt, the rest times dt (the authors'
  choice; unstable for the EV's fast wheel poles at dt = 0.1 s).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from .models.common import LinearModel

METHODS = ("zoh", "euler")


@dataclass(frozen=True, kw_only=True)
class DiscreteModel:
    """Discrete-time model; attributes mirror :class:`LinearModel` with a ``d`` suffix."""

    model: LinearModel
    dt: float
    method: str
    Ad: np.ndarray
    Ed: np.ndarray
    Bd: np.ndarray
    Dd: np.ndarray
    Cd_phi: np.ndarray
    Cd_kappa: np.ndarray

    @property
    def states(self):
        """State names (the continuous model's)."""
        return self.model.states

    @property
    def inputs(self):
        """Actuator names (the continuous model's)."""
        return self.model.inputs

    def affine(self, W0, bank: float = 0.0, kappa: float = 0.0) -> np.ndarray:
        """The constant part Ed W0 + Dd + Cd_phi bank + Cd_kappa kappa of one step."""
        return self.Ed @ W0 + self.Dd + self.Cd_phi * bank + self.Cd_kappa * kappa

    def step(self, x, W0, U=None, bank: float = 0.0, kappa: float = 0.0) -> np.ndarray:
        """x_{k+1} from x_k, held actuation W0, increments U [same units as W]."""
        U = np.zeros(len(self.inputs)) if U is None else U
        return self.Ad @ x + self.Bd @ U + self.affine(W0, bank, kappa)


def discretize(model: LinearModel, dt: float, method: str = "zoh", zoh=None) -> DiscreteModel:
    """Discretize ``model`` with sample time ``dt`` [s] by ``"zoh"`` or ``"euler"``.

    ``zoh``: optional callable (A, dt) -> (e^{A dt}, int_0^dt e^{A s} ds) used for
    ``"zoh"`` instead of the augmented matrix exponential (the realtime
    controller passes its compiled one, :func:`realtime.kernel.zoh`).
    """
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive finite time in s, got {dt!r}")
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    n = model.A.shape[0]
    cols = [model.E, model.D[:, None], model.C_phi[:, None], model.C_kappa[:, None]]
    G = np.hstack(cols)
    if method == "zoh" and zoh is not None:
        Ad, Gam = zoh(model.A, dt)
        Gd = Gam @ G
    elif method == "zoh":
        # expm([[A, G], [0, 0]] dt) = [[Ad, Gam G], [0, I]], Gam = int_0^dt e^(A s) ds: with more
        # held columns than states, exponentiate [[A, I], [0, 0]] (2n square) for Gam and multiply
        m = G.shape[1]
        right = np.eye(n) if m > n else G
        k_aug = right.shape[1]
        M = np.zeros((n + k_aug, n + k_aug))
        M[:n, :n] = model.A
        M[:n, n:] = right
        Phi = expm(M * dt)
        Ad = Phi[:n, :n]
        Gd = Phi[:n, n:] @ G if m > n else Phi[:n, n:]
    else:
        Ad, Gd = np.eye(n) + model.A * dt, G * dt
    k = model.E.shape[1]
    Ed = Gd[:, :k]
    Bd = Ed @ model.T_w
    Dd, Cp, Ck = Gd[:, k], Gd[:, k + 1], Gd[:, k + 2]
    return DiscreteModel(model=model, dt=float(dt), method=method, Ad=Ad, Ed=Ed, Bd=Bd, Dd=Dd, Cd_phi=Cp, Cd_kappa=Ck)
