"""The condensed QP of one MPC step, with a sparsity pattern fixed per shape.

Model card
----------
Decisions z = [v (N m), s (N c)]: v the (pre-stabilized) condensed inputs,
s >= 0 the violation each stage's state constraint may take (exact L1 penalty
rho per unit; a plan that cannot meet a constraint minimizes its weighted total
violation).  Per-stage slacks keep the coupling local, which ADMM needs: one
horizon-wide slack per constraint took OSQP 5-10 times as many iterations, and
two slacks per row (s_hi, s_lo, the dense block stored once) 4-6 times.
With X = Su v + e, U = Tv v + t (e, t the free response; Tv = I without
pre-stabilization), Qbar = blockdiag(Q, ..., Q, P), Rbar = blockdiag(R):

    min 1/2 z' Hq z + g' z,   Hq_vv = 2 (Su' Qbar Su + Tv' Rbar Tv),
                              g_v = 2 (Su' Qbar (e - Xref) + Tv' Rbar t),  g_s = rho
    s.t.  u_lb - t <= Tv v <= u_ub - t
          Hbar Su v - s <= h_ub - Hbar e
          Hbar Su v + s >= h_lb - Hbar e
          s >= 0

Tv and Hbar Su are block lower triangular; their patterns (and Hq's dense
upper triangle) are fixed for given (N, m, c), so a persistent solver updates
values only.  1/2 z'Hq z + g'z + const equals the problem's cost.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
import scipy.sparse as sp

from . import kernel
from .condense import Condensed, condense

INF = np.inf
STATUSES = ("optimal", "inaccurate", "infeasible", "max_iter", "time_limit", "error")


@dataclass(frozen=True)
class _Pattern:
    """A fixed QP sparsity for one (N, m, c): patterns of ones and the gathers that fill them."""

    N: int
    m: int
    c: int
    P_pattern: sp.csc_matrix
    A_pattern: sp.csc_matrix
    P_map: np.ndarray
    A_map: np.ndarray


@dataclass(frozen=True)
class Structure(_Pattern):
    """Fixed sparsity of the QP for one (N, m, c).

    ``P_pattern`` (upper triangle, CSC) and ``A_pattern`` (CSC) hold ones.
    ``P_map`` and ``A_map`` index a flat source vector of the changing blocks
    (see :meth:`CondensedQP.P_values`, :meth:`CondensedQP.A_values`) in CSC
    order, so one gather yields the values a persistent solver is updated with.
    """

    @property
    def n_z(self) -> int:
        """Number of QP variables."""
        return self.N * (self.m + self.c)

    @property
    def n_rows(self) -> int:
        """Number of QP constraint rows."""
        return self.N * (self.m + 3 * self.c)


def _csc_pattern(ids: np.ndarray) -> tuple[sp.csc_matrix, np.ndarray]:
    """(pattern of ones, source ids in CSC order) of the entries of ``ids`` that are >= 0."""
    rows, cols = np.nonzero(ids >= 0)
    order = np.lexsort((rows, cols))            # CSC: by column, then row
    rows, cols = rows[order], cols[order]
    M = sp.csc_matrix((np.ones(len(rows)), (rows, cols)), shape=ids.shape)
    M.sort_indices()
    return M, ids[rows, cols]


@lru_cache(maxsize=32)
def structure(N: int, m: int, c: int) -> Structure:
    """The fixed QP pattern for horizon N, m decisions and c state constraints per stage.

    Source vectors: P values come from ``[Hvv.ravel(), Hss]``; A values from
    ``[Tv.ravel(), HSu.ravel(), -1, +1]``.
    """
    nu, nc = N * m, N * c
    nz = nu + nc
    # P: position ids into [Hvv (nu*nu), zero]
    P_ids = np.full((nz, nz), -1)
    P_ids[:nu, :nu] = np.arange(nu * nu).reshape(nu, nu)
    P_ids[np.tril_indices(nz, -1)] = -1
    P_ids[nu:, nu:][np.diag_indices(nc)] = nu * nu + np.arange(nc)   # slack curvature
    # A: ids into [Tv (nu*nu), HSu (nc*nu), minus_one, plus_one]
    tv_mask = np.kron(np.tril(np.ones((N, N))), np.ones((m, m))) > 0
    h_mask = np.kron(np.tril(np.ones((N, N))), np.ones((c, m))) > 0
    tv_ids = np.where(tv_mask, np.arange(nu * nu).reshape(nu, nu), -1)
    h_ids = np.where(h_mask, nu * nu + np.arange(nc * nu).reshape(nc, nu), -1)
    minus, plus = nu * nu + nc * nu, nu * nu + nc * nu + 1
    eye_minus = np.where(np.eye(nc) > 0, minus, -1)
    eye_plus = np.where(np.eye(nc) > 0, plus, -1)
    A_ids = np.full((nu + 3 * nc, nz), -1)
    A_ids[:nu, :nu] = tv_ids
    A_ids[nu:nu + nc, :nu] = h_ids
    A_ids[nu:nu + nc, nu:] = eye_minus
    A_ids[nu + nc:nu + 2 * nc, :nu] = h_ids
    A_ids[nu + nc:nu + 2 * nc, nu:] = eye_plus
    A_ids[nu + 2 * nc:, nu:] = eye_plus

    Pc, P_map = _csc_pattern(P_ids)
    Ac, A_map = _csc_pattern(A_ids)
    return Structure(N, m, c, Pc, Ac, P_map, A_map)


@dataclass(frozen=True)
class HardStructure(_Pattern):
    """Fixed sparsity of the hard-constrained QP (no slacks) for one (N, m, c).

    Decisions v only; rows [Tv; Hbar Su] with the state constraints as one
    two-sided row each.  ``P_map`` indexes ``Hvv.ravel()``, ``A_map`` indexes
    ``[Tv.ravel(), HSu.ravel()]``, both in CSC order.
    """


@lru_cache(maxsize=32)
def hard_structure(N: int, m: int, c: int) -> HardStructure:
    """The fixed pattern of the slack-free QP (see :meth:`CondensedQP.hard_data`)."""
    nu, nc = N * m, N * c
    P_ids = np.where(np.triu(np.ones((nu, nu))) > 0, np.arange(nu * nu).reshape(nu, nu), -1)
    tv_mask = np.kron(np.tril(np.ones((N, N))), np.ones((m, m))) > 0
    h_mask = np.kron(np.tril(np.ones((N, N))), np.ones((c, m))) > 0
    A_ids = np.vstack([np.where(tv_mask, np.arange(nu * nu).reshape(nu, nu), -1),
                       np.where(h_mask, nu * nu + np.arange(nc * nu).reshape(nc, nu), -1)])
    Pc, P_map = _csc_pattern(P_ids)
    Ac, A_map = _csc_pattern(A_ids)
    return HardStructure(N, m, c, Pc, Ac, P_map, A_map)


@dataclass
class CondensedQP:
    """Numeric data of one step's QP (its changing blocks) plus its fixed structure.

    ``condensed`` (the prediction matrices) is computed on first access when
    the compiled kernel assembled the QP without forming them.
    """

    structure: Structure
    Hvv: np.ndarray         # (N m, N m) Hessian block of v
    Hss: np.ndarray         # (N c) diagonal Hessian of the slacks
    g: np.ndarray
    Tv: np.ndarray          # input rows
    HSu: np.ndarray         # state-constraint rows in v
    lower: np.ndarray
    upper: np.ndarray
    constant: float
    condensed_: Condensed | None
    free: np.ndarray        # free response e (N n)
    free_u: np.ndarray      # free input response t (N m)
    source: tuple = field(default=None, repr=False)   # (problem, K) for the lazy ``condensed``
    #: (Cholesky factor of Hvv, LAPACK info), once computed (realtime.activeset.hessian_factor)
    hvv_factor: tuple = field(default=None, repr=False)

    @property
    def condensed(self) -> Condensed:
        """The prediction matrices (see :mod:`realtime.condense`)."""
        if self.condensed_ is None:
            problem, K = self.source
            self.condensed_ = condense(problem, K)
        return self.condensed_

    def P_values(self) -> np.ndarray:
        """Upper-triangle Hessian values in the structure's CSC order."""
        return np.concatenate([self.Hvv.ravel(), self.Hss])[self.structure.P_map]

    def A_values(self) -> np.ndarray:
        """Constraint values in the structure's CSC order."""
        src = np.concatenate([self.Tv.ravel(), self.HSu.ravel(), (-1.0, 1.0)])
        return src[self.structure.A_map]

    def hard_data(self) -> tuple:
        """(structure, Px, q, Ax, l, u) of the same QP with the state constraints hard, no slacks.

        Where its optimum is feasible and every state-constraint multiplier is
        below that constraint's penalty rho, it is the optimum of this QP with
        zero slack (the exact-penalty condition), at a third of the size.
        """
        st = self.structure
        hs = hard_structure(st.N, st.m, st.c)
        nu, nc = st.N * st.m, st.N * st.c
        Px = self.Hvv.ravel()[hs.P_map]
        Ax = np.concatenate([self.Tv.ravel(), self.HSu.ravel()])[hs.A_map]
        lo = np.concatenate([self.lower[:nu], self.lower[nu + nc:nu + 2 * nc]])
        hi = np.concatenate([self.upper[:nu], self.upper[nu:nu + nc]])
        return hs, Px, self.g[:nu], Ax, lo, hi

    @property
    def H(self) -> np.ndarray:
        """Dense symmetric Hessian (n_z, n_z)."""
        st = self.structure
        H = np.zeros((st.n_z, st.n_z))
        nu = st.N * st.m
        H[:nu, :nu] = self.Hvv
        H[nu:, nu:] = np.diag(self.Hss)
        return H

    @property
    def A(self) -> np.ndarray:
        """Dense constraint matrix (n_rows, n_z)."""
        M = self.structure.A_pattern.copy()
        M.data = self.A_values()
        return M.toarray()

    def objective(self, z: np.ndarray) -> float:
        """Full cost of z including the constant (equals the problem's cost)."""
        nu = self.Hvv.shape[0]
        v, sl = z[:nu], z[nu:]
        return float(0.5 * v @ self.Hvv @ v + 0.5 * self.Hss @ sl**2 + self.g @ z + self.constant)


@dataclass
class QPSolution:
    """One QP solve.

    Attributes
    ----------
    u : ndarray (N, m)
        Decisions (increments of the active actuators).
    slack : ndarray (N, c)
        Violation the plan accepts per stage and state constraint, physical units.
    status : str
        One of ``STATUSES``; ``raw_status`` is the backend's own text.
    iterations : int
    solve_time : float
        Solver time [s] as the backend reports it (wall time where it does not).
    objective : float
        Cost of the returned point (problem cost, constant included).
    """

    u: np.ndarray
    slack: np.ndarray
    status: str
    raw_status: str
    iterations: int
    solve_time: float
    objective: float
    z: np.ndarray = field(repr=False, default=None)
    y: np.ndarray = field(repr=False, default=None)
    #: how the OSQP backend found it: ``unconstrained``, ``dual``, ``active-set`` (exact shortcuts),
    #: ``hard`` (slack-free QP, certified), ``hard-rejected``, ``soft`` (full QP), ``rescue``
    phase: str = ""
    #: the plan's states (N+1, n) when the phase computed them on the way (None: roll the plan out)
    x: np.ndarray = field(repr=False, default=None)

    @property
    def ok(self) -> bool:
        """True only for a solve the backend called optimal."""
        return self.status == "optimal"


def build_qp(problem, condensed: Condensed | None = None, K: np.ndarray | None = None,
             use_kernel: bool = True) -> CondensedQP:
    """Condense ``problem`` (a :class:`vehicle.problem.MPCProblem`) and assemble its QP.

    ``K`` (m, n) pre-stabilizes the condensing (see :mod:`realtime.condense`).
    Time-invariant problems go through the compiled kernel when it is
    available (:mod:`realtime.kernel`); ``use_kernel=False`` forces numpy.
    """
    if (condensed is None and use_kernel and kernel.enabled and problem.info.get("time_invariant")
            and kernel.available()):
        return _build_qp_kernel(problem, K)
    cd = condensed or condense(problem, K)
    N, n, m = problem.N, problem.n, problem.m
    c = len(problem.constraint_names)
    st = structure(N, m, c)
    nu, nc = N * m, N * c
    e, t = cd.free_response(problem.x0, problem.W0, problem.bank, problem.kappa)
    Su, Tv = cd.Su, cd.Tv
    r = e - problem.x_ref.ravel()
    # Qbar Su and Qbar r block by block (Q on stages 1..N-1, P on N)
    Su3 = Su.reshape(N, n, nu)
    QSu = np.matmul(problem.Q, Su3)
    QSu[-1] = problem.P @ Su3[-1]
    r2 = r.reshape(N, n)
    Qr = r2 @ problem.Q.T
    Qr[-1] = problem.P @ r2[-1]
    Rd = _diag_or_none(problem.R)
    if Rd is not None:                                     # diagonal R: no block-diagonal product
        RTv = np.tile(Rd, N)[:, None] * Tv
        Rt = np.tile(Rd, N) * t
    else:
        Rbar = np.kron(np.eye(N), problem.R)
        RTv, Rt = Rbar @ Tv, Rbar @ t
    Hvv = Su.T @ QSu.reshape(N * n, nu)
    Hvv += Tv.T @ RTv
    Hvv *= 2
    g = np.empty(st.n_z)
    g[:nu] = 2 * (Su.T @ Qr.ravel() + Tv.T @ Rt)
    g[nu:] = np.tile(problem.rho, N)
    constant = float(r @ Qr.ravel() + t @ Rt)
    HSu = np.matmul(problem.H, Su3).reshape(nc, nu)
    He = ((r2 + problem.x_ref) @ problem.H.T).ravel()
    inf = np.full(nc, INF)
    lo = np.concatenate([np.tile(problem.u_lb, N) - t, -inf, np.tile(problem.h_lb, N) - He, np.zeros(nc)])
    hi = np.concatenate([np.tile(problem.u_ub, N) - t, np.tile(problem.h_ub, N) - He, inf, inf])
    Hss = 2 * np.tile(problem.rho_quadratic, N) if problem.rho_quadratic is not None else np.zeros(nc)
    return CondensedQP(st, Hvv, Hss, g, Tv, HSu, lo, hi, constant, cd, e, t)


@lru_cache(maxsize=32)
def _kernel_layout(N: int, n: int, m: int, c: int) -> dict:
    """Where the kernel's inputs and outputs sit in one buffer each (slices, and byte offsets in the
    order latstab_condense_lti takes them), and the fixed output parts (template)."""
    nu, nc = N * m, N * c
    ins = (("A", n * n), ("B", n * m), ("K", m * n), ("aff", N * n), ("x0", n), ("xref", N * n), ("Q", n * n),
           ("P", n * n), ("R", m * m), ("H", c * n), ("hlb", c), ("hub", c), ("ulb", m), ("uub", m))
    outs = (("Hvv", nu * nu), ("Tv", nu * nu), ("HSu", nc * nu), ("e", N * n), ("t", N * m), ("const", 1),
            ("g", nu + nc), ("lo", nu + 3 * nc), ("hi", nu + 3 * nc))

    def offsets(items):
        out, at = {}, 0
        for name, size in items:
            out[name] = slice(at, at + size)
            at += size
        return out, at
    (i_off, i_size), (o_off, o_size) = offsets(ins), offsets(outs)
    template = np.zeros(o_size)     # the parts the kernel does not write: slack rows, one-sided infinities
    template[o_off["lo"].start + nu:][:nc] = -INF
    template[o_off["hi"].start + nu + nc:][:2 * nc] = INF
    template.setflags(write=False)
    in_order = ("A", "B", "K", "aff", "x0", "xref", "Q", "P", "R", "H", "hlb", "hub", "ulb", "uub")
    # outputs: Hvv, gv, Tv, HSu, e, t, ulo, uhi, hlo (lower state rows), hhi (upper state rows), constant
    out_starts = (o_off["Hvv"].start, o_off["g"].start, o_off["Tv"].start, o_off["HSu"].start, o_off["e"].start,
                  o_off["t"].start, o_off["lo"].start, o_off["hi"].start, o_off["lo"].start + nu + nc,
                  o_off["hi"].start + nu, o_off["const"].start)
    return {"in": i_off, "in_size": i_size, "out": o_off, "out_size": o_size, "template": template, "nu": nu,
            "in_bytes": tuple(8 * i_off[k].start for k in in_order), "out_bytes": tuple(8 * s for s in out_starts)}


def _build_qp_kernel(problem, K) -> CondensedQP:
    """:func:`build_qp` of a time-invariant problem by one call of the compiled kernel.

    Inputs are packed into one buffer and outputs come back as views of another,
    so the foreign call costs two address lookups instead of twenty-five.
    """
    N, n, m = problem.N, problem.n, problem.m
    c = len(problem.constraint_names)
    st = structure(N, m, c)
    nu, nc = N * m, N * c
    lay = _kernel_layout(N, n, m, c)
    i_off, o_off = lay["in"], lay["out"]
    buf, template, Hss = _packed_constants(problem, lay)
    buf = buf.copy()
    for name, value in (("A", problem.A[0]), ("B", problem.B[0]), ("x0", problem.x0), ("xref", problem.x_ref),
                        ("ulb", problem.u_lb), ("uub", problem.u_ub)):
        buf[i_off[name]] = value.ravel()
    if K is not None:
        buf[i_off["K"]] = K.ravel()
    buf[i_off["aff"]].reshape(N, n)[:] = problem.affine()
    out = template.copy()
    pi, po = buf.ctypes.data, out.ctypes.data
    kernel.condense_lti(N, n, m, c, tuple(pi + b for b in lay["in_bytes"]), tuple(po + b for b in lay["out_bytes"]))
    return CondensedQP(st, out[o_off["Hvv"]].reshape(nu, nu), Hss, out[o_off["g"]], out[o_off["Tv"]].reshape(nu, nu),
                       out[o_off["HSu"]].reshape(nc, nu), out[o_off["lo"]], out[o_off["hi"]],
                       float(out[o_off["const"]][0]), None, out[o_off["e"]], out[o_off["t"]], source=(problem, K))


_PACKED: dict = {}


def _packed_constants(problem, lay) -> tuple:
    """(input buffer, output template, Hss) with the weights, constraint rows and slack prices filled
    in (read-only).

    They are the same read-only arrays from step to step (vehicle.problem caches them per
    settings and speed), so they are packed once per set of arrays, recognized by
    identity; writable arrays (which could change in place) are packed every time.
    """
    arrays = (problem.Q, problem.P, problem.R, problem.H, problem.h_lb, problem.h_ub, problem.rho,
              problem.rho_quadratic)
    cacheable = not any(a is not None and a.flags.writeable for a in arrays)
    key = (lay["in_size"], lay["out_size"], problem.N) + tuple(id(a) for a in arrays)
    hit = _PACKED.get(key)
    if hit is not None and all(a is b for a, b in zip(hit[0], arrays)):
        return hit[1]
    N = problem.N
    buf = np.zeros(lay["in_size"])
    for name, value in zip(("Q", "P", "R", "H", "hlb", "hub"), arrays):
        buf[lay["in"][name]] = np.ravel(value)
    template = lay["template"].copy()
    nu = lay["nu"]
    template[lay["out"]["g"]][nu:].reshape(N, -1)[:] = problem.rho
    Hss = (2 * np.tile(problem.rho_quadratic, N) if problem.rho_quadratic is not None
           else np.zeros(N * len(problem.rho)))
    for a in (buf, template, Hss):
        a.setflags(write=False)
    packed = (buf, template, Hss)
    if cacheable:
        if len(_PACKED) > 64:
            _PACKED.clear()
        _PACKED[key] = (arrays, packed)   # holding the arrays keeps their ids from being reused
    return packed


def _diag_or_none(M: np.ndarray):
    """The diagonal of M when M is diagonal, else None."""
    d = np.diag(M)
    return d if np.count_nonzero(M - np.diag(d)) == 0 else None


def unpack(qp: CondensedQP, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(u (N, m), slack (c,)) from a QP point: the inputs U = Tv v + t, not v."""
    st = qp.structure
    nu = st.N * st.m
    u = qp.Tv @ z[:nu] + qp.free_u
    return u.reshape(st.N, st.m), np.maximum(z[nu:], 0.0).reshape(st.N, st.c)


@lru_cache(maxsize=32)
def _shift_index(N: int, m: int, c: int) -> np.ndarray:
    """Gather index moving each row block [inputs, upper, lower, s >= 0] one stage ahead."""
    out, start = [], 0
    for w in (m, c, c, c):
        stage = np.minimum(np.arange(N) + 1, N - 1)          # stage k takes k+1, the last repeats
        out.append(start + (stage[:, None] * w + np.arange(w)).ravel())
        start += N * w
    idx = np.concatenate(out)
    idx.setflags(write=False)
    return idx


def shift_duals(st: Structure, y: np.ndarray) -> np.ndarray:
    """Row multipliers moved one stage ahead (last stage repeated), block by block."""
    return y[_shift_index(st.N, st.m, st.c)]


def to_decisions(qp: CondensedQP, u: np.ndarray) -> np.ndarray:
    """v with Tv v + t = u (inverts the pre-stabilized input map; lower triangular)."""
    v, info = lapack("trtrs")(qp.Tv, np.ravel(u) - qp.free_u, lower=1)
    if info != 0:
        raise np.linalg.LinAlgError(f"the input map Tv is singular (LAPACK trtrs info {info})")
    return v


@lru_cache(maxsize=8)
def lapack(name: str):
    """The float64 LAPACK routine ``name`` (called directly: scipy's wrappers cost more than the work here)."""
    from scipy.linalg import get_lapack_funcs
    return get_lapack_funcs(name, dtype=np.float64)


def stabilizing_gain(problem) -> np.ndarray:
    """LQR gain (m, n) of the first stage's (A, B) under the problem's Q, R (for pre-stabilization).

    The DARE is solved by the structure-preserving doubling algorithm (:func:`_dare_doubling`: a
    dozen 6x6 steps, under a millisecond).  Where it does not converge, scipy's DARE solver, which
    can refuse a pencil with modes on the unit circle it cannot reorder (the path model's heading
    and offset integrators sit at eigenvalue 1 to rounding) and costs about 15 ms here; where that
    refuses too, the Riccati recursion iterated to convergence.  Any stabilizing gain leaves the
    QP's optimum unchanged.
    """
    A, B, R = problem.A[0], problem.B[0], problem.R
    Q = problem.Q + 1e-9 * np.eye(problem.n)  # detectability of states the cost ignores
    X = _dare_doubling(A, B, Q, R)
    if X is None:
        from scipy.linalg import solve_discrete_are
        try:
            X = solve_discrete_are(A, B, Q, R)
        except (ValueError, np.linalg.LinAlgError):
            X = _riccati_iteration(A, B, Q, R)
    return np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A)


def _dare_doubling(A, B, Q, R, iters: int = 60, tol: float = 1e-13) -> np.ndarray | None:
    """The stabilizing solution X of X = A'XA - A'XB (R + B'XB)^-1 B'XA + Q by structure-preserving
    doubling (Chu, Fan and Lin 2005), or None where it does not converge to a finite X.

    With G = B R^-1 B' and W = I + G_k H_k: A_k+1 = A_k W^-1 A_k, G_k+1 = G_k + A_k W^-1 G_k A_k',
    H_k+1 = H_k + A_k' H_k W^-1 A_k; H_k tends to X quadratically (its k-th iterate is the Riccati
    recursion's 2^k-th)."""
    n = A.shape[0]
    I = np.eye(n)
    try:
        with np.errstate(over="ignore", invalid="ignore"):        # a diverging pair ends as None
            Ak, Gk, Hk = A.copy(), B @ np.linalg.solve(R, B.T), Q.copy()
            for _ in range(iters):
                W = I + Gk @ Hk
                WA, WG = np.linalg.solve(W, Ak), np.linalg.solve(W, Gk)
                H_next = Hk + Ak.T @ Hk @ WA
                Gk, Ak = Gk + Ak @ WG @ Ak.T, Ak @ WA
                H_next = (H_next + H_next.T) / 2
                if not np.all(np.isfinite(H_next)):
                    return None
                if np.max(np.abs(H_next - Hk)) <= tol * max(1.0, np.max(np.abs(H_next))):
                    return H_next
                Hk = H_next
    except np.linalg.LinAlgError:
        return None
    return None


def _riccati_iteration(A, B, Q, R, iters: int = 5000, tol: float = 1e-12) -> np.ndarray:
    """Cost-to-go of the Riccati difference equation from X = Q, iterated until it stops moving."""
    X = Q.copy()
    for _ in range(iters):
        K = np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A)
        Xn = Q + A.T @ X @ (A - B @ K)
        Xn = (Xn + Xn.T) / 2
        if np.max(np.abs(Xn - X)) <= tol * max(1.0, np.max(np.abs(Xn))):
            return Xn
        X = Xn
    return X
