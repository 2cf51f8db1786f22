"""Condensing: the horizon's states and inputs as affine functions of the decisions.

Model card
----------
For x_{j+1} = A_j x_j + B_j u_j + Ed_j W0 + Dd_j + Cphi_j bank + Ckap_j kappa_j
and an optional pre-stabilizing gain K (u_j = -K x_j + v_j),

    X = [x_1; ...; x_N] = Sx x0 + Su v + Sw W0 + Sd + Sf bank + Sk kappa
    U = [u_0; ...; u_{N-1}] = Tx x0 + Tv v + Tw W0 + Td + Tf bank + Tk kappa

With K = 0 (default) v = u, Tv = I and the T's vanish: the textbook condensing.
A K that stabilizes the open-loop-unstable Dallara (critical speed ~23 m/s)
keeps Su's entries from growing along the horizon, so the QP's condition
number drops by orders of magnitude; the optimum is unchanged (the map u <-> v
is a bijection).  One recursion over the stacked matrix [x0 | v | W0 | 1 |
bank | kappa] builds everything with one matrix product per stage.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Condensed:
    """Condensed prediction matrices; X rows are x_1..x_N, U rows u_0..u_{N-1}."""

    Sx: np.ndarray
    Su: np.ndarray
    Sw: np.ndarray
    Sd: np.ndarray
    Sf: np.ndarray
    Sk: np.ndarray
    Tx: np.ndarray
    Tv: np.ndarray
    Tw: np.ndarray
    Td: np.ndarray
    Tf: np.ndarray
    Tk: np.ndarray

    def predict(self, x0, v, W0, bank=0.0, kappa=None) -> np.ndarray:
        """Stacked states X (N n) for decisions v (N m or N*m)."""
        kappa = np.zeros(self.Sk.shape[1]) if kappa is None else kappa
        return self.Sx @ x0 + self.Su @ np.ravel(v) + self.Sw @ W0 + self.Sd + self.Sf * bank + self.Sk @ kappa

    def inputs(self, x0, v, W0, bank=0.0, kappa=None) -> np.ndarray:
        """Stacked inputs U (N m) for decisions v."""
        kappa = np.zeros(self.Tk.shape[1]) if kappa is None else kappa
        return self.Tx @ x0 + self.Tv @ np.ravel(v) + self.Tw @ W0 + self.Td + self.Tf * bank + self.Tk @ kappa

    def free_response(self, x0, W0, bank=0.0, kappa=None) -> tuple[np.ndarray, np.ndarray]:
        """(X, U) at v = 0."""
        z = np.zeros(self.Su.shape[1])
        return self.predict(x0, z, W0, bank, kappa), self.inputs(x0, z, W0, bank, kappa)


def condense(problem, K: np.ndarray | None = None) -> Condensed:
    """Condense an :class:`vehicle.problem.MPCProblem` (LTI or LTV stages).

    Parameters
    ----------
    problem : MPCProblem
        Stage data.
    K : ndarray (m, n), optional
        Pre-stabilizing feedback, u_j = -K x_j + v_j.
    """
    if problem.info.get("time_invariant"):
        return _condense_lti(problem, K)
    return _condense_ltv(problem, K)


def _condense_lti(problem, K) -> Condensed:
    """Time-invariant stages: Toeplitz blocks from the powers of the closed-loop A."""
    N, n, m = problem.N, problem.n, problem.m
    A, B = problem.A[0], problem.B[0]
    Acl = A if K is None else A - B @ K
    powers = np.empty((N + 1, n, n))
    powers[0] = np.eye(n)
    for i in range(1, N + 1):
        powers[i] = Acl @ powers[i - 1]
    # x_{k+1} = Acl^{k+1} x0 + sum_{j<=k} Acl^{k-j} (B v_j + c_j)
    PB = powers[:N] @ B                                   # (N, n, m): Acl^i B
    k_idx, j_idx = np.tril_indices(N)
    Su = np.zeros((N, n, N, m))
    Su[k_idx, :, j_idx, :] = PB[k_idx - j_idx]
    Su = Su.reshape(N * n, N * m)
    Sx = powers[1:].reshape(N * n, n)
    # affine columns: W0 (8), D, bank share the stage-invariant input; kappa is per stage
    G = np.column_stack([problem.Ed[0], problem.Dd[0], problem.Cphi[0]])   # (n, 10)
    PG = powers[:N] @ G                                   # (N, n, 10)
    Saff = np.cumsum(PG, axis=0)                          # x_{k+1} part: sum_{i<=k} Acl^i G
    Sk = np.zeros((N, n, N))
    Sk[k_idx, :, j_idx] = (powers[:N] @ problem.Ckap[0])[k_idx - j_idx]
    Sk = Sk.reshape(N * n, N)
    Saff = Saff.reshape(N * n, -1)
    nw = problem.Ed.shape[2]
    if K is None:
        z = lambda *shape: np.zeros(shape)
        return Condensed(Sx=Sx, Su=Su, Sw=Saff[:, :nw], Sd=Saff[:, nw], Sf=Saff[:, nw + 1], Sk=Sk,
                         Tx=z(N * m, n), Tv=np.eye(N * m), Tw=z(N * m, nw), Td=z(N * m), Tf=z(N * m),
                         Tk=z(N * m, N))
    # u_j = -K x_j + v_j, x_0 = x0: row block j of T is -K times row block j-1 of S
    KPB = K @ PB                                          # (N, m, m): K Acl^i B
    Tv = np.zeros((N, m, N, m))
    sub_k, sub_j = np.tril_indices(N, -1)
    Tv[sub_k, :, sub_j, :] = -KPB[sub_k - sub_j - 1]
    Tv = Tv.reshape(N * m, N * m) + np.eye(N * m)
    Tx = -(K @ powers[:N]).reshape(N * m, n)
    Kaff = np.zeros((N, m, Saff.shape[1]))
    Kaff[1:] = -(K @ Saff.reshape(N, n, -1)[:-1])
    Kaff = Kaff.reshape(N * m, -1)
    Tk = np.zeros((N, m, N))
    Tk[1:] = -(K @ Sk.reshape(N, n, N)[:-1])
    Tk = Tk.reshape(N * m, N)
    return Condensed(Sx=Sx, Su=Su, Sw=Saff[:, :nw], Sd=Saff[:, nw], Sf=Saff[:, nw + 1], Sk=Sk,
                     Tx=Tx, Tv=Tv, Tw=Kaff[:, :nw], Td=Kaff[:, nw], Tf=Kaff[:, nw + 1], Tk=Tk)


def _condense_ltv(problem, K) -> Condensed:
    """General stages: one recursion over the stacked matrix."""
    N, n, m = problem.N, problem.n, problem.m
    nw = problem.Ed.shape[2]
    cu = n
    cw = n + N * m
    cd, cf, ck = cw + nw, cw + nw + 1, cw + nw + 2
    width = ck + N
    M = np.zeros((n, width))
    M[:, :n] = np.eye(n)
    X = np.empty((N, n, width))
    U = np.zeros((N, m, width))
    for j in range(N):
        v_cols = slice(cu + j * m, cu + (j + 1) * m)
        Bj = problem.B[j]
        if K is None:
            Aj = problem.A[j]
            U[j, :, v_cols] = np.eye(m)
        else:
            Aj = problem.A[j] - Bj @ K
            U[j] = -K @ M
            U[j, :, v_cols] += np.eye(m)
        M = Aj @ M
        M[:, v_cols] += Bj
        M[:, cw:cd] += problem.Ed[j]
        M[:, cd] += problem.Dd[j]
        M[:, cf] += problem.Cphi[j]
        M[:, ck + j] += problem.Ckap[j]
        X[j] = M
    S = X.reshape(N * n, width)
    T = U.reshape(N * m, width)
    return Condensed(Sx=S[:, :cu], Su=S[:, cu:cw], Sw=S[:, cw:cd], Sd=S[:, cd], Sf=S[:, cf], Sk=S[:, ck:],
                     Tx=T[:, :cu], Tv=T[:, cu:cw], Tw=T[:, cw:cd], Td=T[:, cd], Tf=T[:, cf], Tk=T[:, ck:])
