"""The steering servo as states of the linear model (``MPCSettings.steer_time_constant``).

Model card
----------
A first-order servo of time constant tau [s] between the commanded and the actual road-wheel
steer, one state per steer decision (``servo_<decision>``, the actual angle [rad]):

    delta_dot = (c - delta) / tau,

c the commanded steer: W0's value of the decision plus its increment.  The vehicle sees delta
instead of the command on that decision's wheels (a tied front steer moves both).  With the
vehicle's x_dot = A x + E W + D (W the 8 actuators), G_s the steer decisions' columns of the
decision map and S (r x 8) selecting each steer decision's actuator in W:

    A' = [[A, E G_s], [0, -I / tau]],   E' = [[E (I - G_s S)], [S / tau]],   B' = E' T_w,

so that the increments enter through the servo (E' T_w G has zero vehicle rows on a steer
decision and 1/tau on its servo row) and everything else is the vehicle model's.  D, C_phi,
C_kappa get zero servo rows.  The exact ZOH of A' (:mod:`vehicle.discretize`) is then exact for
the servo between samples as long as it does not saturate; the plan's rate limit on the commanded
change keeps it near that (the rate-aware form, ``steer_rate_max``).
"""
from __future__ import annotations

import numpy as np

from ..records import build_frozen
from .common import LinearModel


def servo_rows(decisions: tuple) -> np.ndarray:
    """Indices of the steer decisions (the ones a servo follows)."""
    return np.array([i for i, d in enumerate(decisions) if d.startswith("steer")], dtype=int)


def servo_states(decisions: tuple) -> tuple:
    """Names of the servo states, one per steer decision."""
    return tuple(f"servo_{decisions[i]}" for i in servo_rows(decisions))


def with_servo(lm: LinearModel, tau: float, G: np.ndarray, w_index: np.ndarray, decisions: tuple) -> LinearModel:
    """``lm`` with the servo states appended (see the module card); ``G`` (8, m) is the decision map,
    ``w_index`` each decision's actuator in W."""
    rows = servo_rows(decisions)
    n, r = lm.A.shape[0], rows.size
    Gs = G[:, rows]
    S = np.zeros((r, 8))
    S[np.arange(r), w_index[rows]] = 1.0
    A = np.zeros((n + r, n + r))
    A[:n, :n] = lm.A
    A[:n, n:] = lm.E @ Gs
    A[n:, n:] = -np.eye(r) / tau
    E = np.vstack([lm.E @ (np.eye(8) - Gs @ S), S / tau])
    pad = lambda v: np.concatenate([v, np.zeros(r)])       # noqa: E731
    return build_frozen(LinearModel, kind=lm.kind, variant=lm.variant, states=lm.states + servo_states(decisions),
                        inputs=lm.inputs, A=A, E=E, B=E @ lm.T_w, D=pad(lm.D), C_phi=pad(lm.C_phi),
                        C_kappa=pad(lm.C_kappa), T_w=lm.T_w, speed=lm.speed)
