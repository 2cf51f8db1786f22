"""Discretization of a continuous linear model with the actuation held over dt.

Model card
----------
x_{k+1} = Ad x_k + Ed W0 + Bd U_k + Dd + Cd_phi phi_r + Cd_kappa kappa_ref.

* ``"zoh"`` (default): exact for piecewise-constant W0, U, the affine term D
  and the disturbances, by one matrix exponential of the augmented matrix
  [[A, [E D C_phi C_kappa]], [0, 0]] dt; Bd = Ed T_w because B = E T_w.
* ``"euler"``: forward Euler, Ad = I + A dt, the rest times dt (the authors'
  choice; unstable for the EV's fast wheel poles at dt = 0.1 s).

:func:`discretize_held` holds further columns (constant disturbances) in the same exponential;
:func:`propagate` moves a state exactly over pieces of held actuation (a dead time's commands).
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
    return discretize_held(model, dt, None, method, zoh)[0]


def discretize_held(model: LinearModel, dt: float, extra: np.ndarray | None, method: str = "zoh",
                    zoh=None) -> tuple[DiscreteModel, np.ndarray | None]:
    """:func:`discretize`, and the same hold of ``extra`` further columns (n x k: inputs held over dt,
    such as constant disturbances) in the same exponential; (model, None) without ``extra``."""
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive finite time in s, got {dt!r}")
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    cols = [model.E, model.D[:, None], model.C_phi[:, None], model.C_kappa[:, None]]
    if extra is not None:
        cols.append(np.asarray(extra, float))
    Ad, Gd = hold(model.A, np.hstack(cols), dt, method, zoh)
    k = model.E.shape[1]
    Ed = Gd[:, :k]
    Bd = Ed @ model.T_w
    Dd, Cp, Ck = Gd[:, k], Gd[:, k + 1], Gd[:, k + 2]
    d = DiscreteModel(model=model, dt=float(dt), method=method, Ad=Ad, Ed=Ed, Bd=Bd, Dd=Dd, Cd_phi=Cp, Cd_kappa=Ck)
    return d, (Gd[:, k + 3:] if extra is not None else None)


def hold(A: np.ndarray, G: np.ndarray, dt: float, method: str = "zoh", zoh=None) -> tuple[np.ndarray, np.ndarray]:
    """(Ad, Gd) of x_dot = A x + G w with w held over dt [s]: exactly (``"zoh"``; by the callable ``zoh``
    (A, dt) -> (e^{A dt}, int_0^dt e^{A s} ds) where given) or by forward Euler."""
    n = A.shape[0]
    if method == "zoh" and zoh is not None:
        Ad, Gam = zoh(A, dt)
        return Ad, Gam @ G
    if method == "zoh":
        # expm([[A, G], [0, 0]] dt) = [[Ad, Gam G], [0, I]], Gam = int_0^dt e^(A s) ds: with more
        # held columns than states, exponentiate [[A, I], [0, 0]] (2n square) for Gam and multiply
        m = G.shape[1]
        right = np.eye(n) if m > n else G
        k_aug = right.shape[1]
        M = np.zeros((n + k_aug, n + k_aug))
        M[:n, :n] = A
        M[:n, n:] = right
        Phi = expm(M * dt)
        return Phi[:n, :n], (Phi[:n, n:] @ G if m > n else Phi[:n, n:])
    return np.eye(n) + A * dt, G * dt


def propagate(model: LinearModel, x: np.ndarray, pieces, bank: float = 0.0, kappa: float = 0.0,
              extra: np.ndarray | None = None, extra_value: np.ndarray | None = None, zoh=None) -> np.ndarray:
    """The model's state after ``pieces``, each (duration [s], actuation W (8,)) held in turn, from x:
    exact (ZOH) for piecewise-constant actuation, with ``extra`` columns (n x k) times ``extra_value`` (k)
    held throughout (a constant disturbance)."""
    x = np.asarray(x, float)
    const = model.D + model.C_phi * bank + model.C_kappa * kappa
    if extra is not None:
        const = const + np.asarray(extra, float) @ np.asarray(extra_value, float)
    for span, W in pieces:
        if span <= 0.0:
            continue
        Ad, g = hold(model.A, (model.E @ np.asarray(W, float) + const)[:, None], span, "zoh", zoh)
        x = Ad @ x + g[:, 0]
    return x
