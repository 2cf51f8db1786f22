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
from functools import lru_cache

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
        kappa = np.zeros(self.Sk.shape[1]) if kappa is None else kappa
        X = self.Sx @ x0 + self.Sw @ W0 + self.Sd + self.Sf * bank + self.Sk @ kappa
        U = self.Tx @ x0 + self.Tw @ W0 + self.Td + self.Tf * bank + self.Tk @ kappa
        return X, U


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


@lru_cache(maxsize=32)
def _toeplitz_index(N: int, r: int, c: int) -> np.ndarray:
    """Flat gather index of a block lower-triangular Toeplitz matrix (N r, N c).

    Gathering ``blocks.ravel()[index]`` with ``blocks`` (N + 1, r, c) = [0, T_0, ..., T_{N-1}]
    puts T_{k-j} in block (k, j) for k >= j and zeros above the diagonal.
    """
    k, j = np.meshgrid(np.arange(N), np.arange(N), indexing="ij")
    lag = np.where(k >= j, k - j + 1, 0)                     # (N, N) block ids into blocks
    a = np.arange(r)[None, :, None, None]
    b = np.arange(c)[None, None, None, :]
    idx = (lag[:, None, :, None] * r + a) * c + b             # (N, r, N, c)
    idx = idx.reshape(N * r, N * c)
    idx.setflags(write=False)
    return idx


def _toeplitz(blocks: np.ndarray) -> np.ndarray:
    """Block lower-triangular Toeplitz matrix with first block column ``blocks`` (N, r, c)."""
    N, r, c = blocks.shape
    padded = np.concatenate([np.zeros((1, r, c)), blocks])
    return padded.ravel()[_toeplitz_index(N, r, c)]


def _condense_lti(problem, K) -> Condensed:
    """Time-invariant stages: Toeplitz blocks from the powers of the closed-loop A."""
    N, n, m = problem.N, problem.n, problem.m
    A, B = problem.A[0], problem.B[0]
    Acl = A if K is None else A - B @ K
    powers = np.empty((N + 1, n, n))
    powers[0] = np.eye(n)
    for i in range(1, N + 1):
        np.matmul(Acl, powers[i - 1], out=powers[i])
    # x_{k+1} = Acl^{k+1} x0 + sum_{j<=k} Acl^{k-j} (B v_j + c_j)
    nw = problem.Ed.shape[2]
    # one product for B, the affine inputs (W0, D, bank) and kappa's column
    G = np.column_stack([B, problem.Ed[0], problem.Dd[0], problem.Cphi[0], problem.Ckap[0]])
    PG = powers[:N] @ G                                   # (N, n, m + nw + 3)
    PB = PG[:, :, :m]
    Su = _toeplitz(PB)
    Sx = powers[1:].reshape(N * n, n)
    Saff = np.cumsum(PG[:, :, m:m + nw + 2], axis=0)      # x_{k+1} part: sum_{i<=k} Acl^i G
    Sk = _toeplitz(PG[:, :, m + nw + 2:])
    Saff = Saff.reshape(N * n, -1)
    if K is None:
        z = lambda *shape: np.zeros(shape)
        return Condensed(Sx=Sx, Su=Su, Sw=Saff[:, :nw], Sd=Saff[:, nw], Sf=Saff[:, nw + 1], Sk=Sk,
                         Tx=z(N * m, n), Tv=np.eye(N * m), Tw=z(N * m, nw), Td=z(N * m), Tf=z(N * m),
                         Tk=z(N * m, N))
    # u_j = -K x_j + v_j, x_0 = x0: row block j of T is -K times row block j-1 of S
    KPG = K @ PG                                          # (N, m, .): K Acl^i [B | aff | kap]
    tv_blocks = np.empty((N, m, m))
    tv_blocks[0] = np.eye(m)
    tv_blocks[1:] = -KPG[:-1, :, :m]
    Tv = _toeplitz(tv_blocks)
    Tx = -(K @ powers[:N]).reshape(N * m, n)
    Kaff = np.zeros((N, m, Saff.shape[1]))
    Kaff[1:] = -np.cumsum(KPG[:-1, :, m:m + nw + 2], axis=0)
    Kaff = Kaff.reshape(N * m, -1)
    tk_blocks = np.zeros((N, m, 1))
    tk_blocks[1:] = -KPG[:-1, :, m + nw + 2:]
    Tk = _toeplitz(tk_blocks)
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
