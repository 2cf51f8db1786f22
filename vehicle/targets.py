"""The steady-state target of offset-free MPC (Muske and Badgwell 2002; Maeder, Borrelli and Morari 2009).

Model card
----------
With the disturbance estimate d in the model's affine term, each stage j's target (x_s, u_s) is a
steady state of that stage's discrete model whose tracked outputs are the reference's:

    min  1/2 |x_s - xr_j|^2_Q + 1/2 |u_s|^2_R
    s.t. x_s = A_j x_s + B_j u_s + c_j,    C_t x_s = C_t xr_j,

an equality-constrained QP solved through its KKT system (one factorization for a time-invariant
problem, all stages' right-hand sides at once).  The tracked outputs (``offset_free_outputs``:
``e_y`` on the path model, ``y`` on the 5-state model, ``r`` on the EV) are as many as the model
can hold at a steady state; for the path model with one steer the constraints alone fix the target
(the objective only breaks ties where there are more inputs, as on the EV).  The MPC then penalizes
deviations from x_s instead of from the reference, so at a closed-loop steady state, where the
disturbance estimate explains the model's mismatch, the tracked outputs sit on their reference.

Inside the bounds: where a target's input (or, in the rate form, its steer increment) is beyond its
bound, it is held at the bound and the target is the body's steady state under it, the pose (offset
and heading) at the reference: a line the actuator cannot hold has no steady state, and this is the
best it allows.  ``info["target_clipped"]`` counts such stages.
"""
from __future__ import annotations

import numpy as np


def default_outputs(states: tuple) -> tuple:
    """The tracked outputs of a model: the path offset, the lateral position, or the yaw rate."""
    for s in ("e_y", "y"):
        if s in states:
            return (s,)
    return ("r",)


def steady_targets(A, B, c, x_ref, Q, R, tracked: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                   bounded: np.ndarray, time_invariant: bool, pose=()) -> tuple[np.ndarray, int]:
    """(targets (N, n), how many stages were held at a bound); see the module card.

    Parameters
    ----------
    A, B : (N, n, n), (N, n, m)
        Stage models.
    c : (N, n)
        Their affine terms (the disturbance included).
    x_ref : (N, n)
        The reference per stage.
    Q, R : (n, n), (m, m)
        The tie-breaking weights.
    tracked : int array
        Indices of the tracked outputs among the states.
    lo, hi, bounded : arrays
        Bounds of the target's variables v = [x, u]: ``bounded`` indices into v with ``lo <= v <= hi``.
    pose : int array
        The pose rows (kinematic integrators): where an input is held at its bound the line may not be
        holdable at all, and these rows' targets are then the reference's.
    """
    N, n = x_ref.shape
    m = B.shape[2]
    nt = len(tracked)
    scale = max(float(np.abs(np.diag(Q)).max()), 1.0)
    Hq = np.zeros((n + m, n + m))
    Hq[:n, :n] = Q + 1e-9 * scale * np.eye(n)
    Hq[n:, n:] = R + 1e-9 * scale * np.eye(m)
    Ct = np.zeros((nt, n))
    Ct[np.arange(nt), tracked] = 1.0

    def kkt(j):
        Aeq = np.zeros((n + nt, n + m))
        Aeq[:n, :n] = np.eye(n) - A[j]
        Aeq[:n, n:] = -B[j]
        Aeq[n:, :n] = Ct
        K = np.zeros((2 * n + m + nt, 2 * n + m + nt))
        K[:n + m, :n + m] = Hq
        K[:n + m, n + m:] = Aeq.T
        K[n + m:, :n + m] = Aeq
        return K

    rhs = np.hstack([x_ref @ Q.T, np.zeros((N, m)), c, x_ref[:, tracked]])      # (N, 2n + m + nt), stage by row
    if time_invariant:
        V = _solve(kkt(0), rhs.T)[:n + m].T
    else:
        V = np.array([_solve(kkt(j), rhs[j][:, None])[:n + m, 0] for j in range(N)])
    vb = V[:, bounded]
    over = ((vb < lo - 1e-12) | (vb > hi + 1e-12)).any(axis=1)
    for j in np.flatnonzero(over):
        V[j] = _held_at_bounds(A[j], B[j], c[j], x_ref[j], Hq, Q, V[j], bounded, lo, hi, np.asarray(pose, int))
    return V[:, :n], int(over.sum())


def _solve(K, rhs):
    try:
        return np.linalg.solve(K, rhs)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(K, rhs, rcond=None)[0]


def _held_at_bounds(A, B, c, xr, Hq, Q, v, bounded, lo, hi, pose):
    """The steady state of the rows other than the pose's nearest xr, with the variables beyond their
    bounds held at them and the pose at its reference (no tracked-output constraint): the body's steady
    response to the bounded input, where the line itself may not be holdable."""
    n, m = A.shape[0], B.shape[1]
    fix = np.zeros(n + m, bool)
    val = np.zeros(n + m)
    b = np.clip(v[bounded], lo, hi)
    moved = b != v[bounded]
    fix[bounded[moved]] = True
    val[bounded[moved]] = b[moved]
    fix[pose] = True
    val[pose] = xr[pose]
    free = np.flatnonzero(~fix)
    rows = np.setdiff1d(np.arange(n), pose)
    Aeq = np.hstack([np.eye(n) - A, -B])[rows]
    beq = c[rows] - Aeq[:, fix] @ val[fix]
    Af = Aeq[:, free]
    Hf = Hq[np.ix_(free, free)]
    hf = (np.concatenate([Q @ xr, np.zeros(m)]) - Hq[:, fix] @ val[fix])[free]
    k, r = free.size, rows.size
    K = np.zeros((k + r, k + r))
    K[:k, :k], K[:k, k:], K[k:, :k] = Hf, Af.T, Af
    sol = _solve(K, np.concatenate([hf, beq])[:, None])[:k, 0]
    out = val.copy()
    out[free] = sol
    return out
