"""QP backends for the condensed MPC QP.

* ``osqp``: OSQP's own Python interface, set up once per structure and then
  updated with new vectors and matrix values (fixed sparsity), warm started.
  This is the realtime path.
* ``casadi-osqp``, ``casadi-qpoases``, ``casadi-hpipm``: the same QP through
  CasADi's conic interface (the paper built its QP in CasADi), for speed and
  agreement comparisons.  Each keeps one CasADi solver per structure.

All return a :class:`QPSolution` with a normalized status; no backend prints.
"""
from __future__ import annotations

import os
import sys
import time
from contextlib import contextmanager

import numpy as np

from .qp import CondensedQP, QPSolution, unpack

BACKENDS = ("osqp", "casadi-osqp", "casadi-qpoases", "casadi-hpipm")


def _libc_flush() -> None:
    global _LIBC
    if _LIBC is None:
        import ctypes
        _LIBC = ctypes.CDLL(None)
    _LIBC.fflush(None)


_LIBC = None


@contextmanager
def silenced_stdout():
    """Send C-level stdout to /dev/null (OSQP prints a polishing note even with verbose off)."""
    sys.stdout.flush()
    _libc_flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        _libc_flush()  # C stdio buffers hold what was printed; empty them into /dev/null
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


class OSQPBackend:
    """Persistent OSQP solver.

    Parameters
    ----------
    eps_abs, eps_rel : float
        Termination tolerances.
    max_iter : int
        Iteration budget per solve.
    time_limit : float or None
        Wall-time budget per solve [s] (None: unlimited).
    polish : bool
        Run OSQP's solution polishing (exact active set when it succeeds).
    """

    name = "osqp"

    def __init__(self, eps_abs: float = 1e-7, eps_rel: float = 1e-7, max_iter: int = 10000,
                 time_limit: float | None = None, polish: bool = True):
        self.settings = dict(eps_abs=eps_abs, eps_rel=eps_rel, max_iter=int(max_iter), polishing=polish,
                             polish_refine_iter=5, verbose=False, warm_starting=True, adaptive_rho=True,
                             # OSQP checks convergence every 25 iterations by default; a warm-started
                             # MPC step often converges in fewer, so check every 5
                             check_termination=5,
                             time_limit=float(time_limit) if time_limit else 1e10)
        self._solver = None
        self._structure = None

    def solve(self, qp: CondensedQP, warm_x: np.ndarray | None = None, warm_y: np.ndarray | None = None) -> QPSolution:
        """Solve ``qp``; set up on first use or a new structure, else update values."""
        import osqp
        st = qp.structure
        Px, Ax = qp.P_values(), qp.A_values()
        if self._solver is None or self._structure is not st:
            self._solver = osqp.OSQP()
            P = st.P_pattern.copy()
            P.data = Px
            A = st.A_pattern.copy()
            A.data = Ax
            with silenced_stdout():
                self._solver.setup(P, qp.g, A, qp.lower, qp.upper, **self.settings)
            self._structure = st
        else:
            self._solver.update(q=qp.g, l=qp.lower, u=qp.upper, Px=Px, Ax=Ax)
        if warm_x is not None:
            self._solver.warm_start(x=warm_x, y=warm_y)
        t0 = time.perf_counter()
        with silenced_stdout():
            res = self._solver.solve(raise_error=False)
        wall = time.perf_counter() - t0
        info = res.info
        status = _osqp_status(info.status_val)
        z = np.asarray(res.x, dtype=float)
        if not np.all(np.isfinite(z)):
            z = np.zeros(st.n_z)
            status = "error" if status in ("optimal", "inaccurate") else status
        u, s = unpack(qp, z)
        return QPSolution(u=u, slack=s, status=status, raw_status=str(info.status), iterations=int(info.iter),
                          solve_time=wall, objective=qp.objective(z), z=z, y=np.asarray(res.y, dtype=float))


def _osqp_status(val) -> str:
    from osqp import SolverStatus as S
    mapping = {
        S.OSQP_SOLVED: "optimal",
        S.OSQP_SOLVED_INACCURATE: "inaccurate",
        S.OSQP_PRIMAL_INFEASIBLE: "infeasible",
        S.OSQP_PRIMAL_INFEASIBLE_INACCURATE: "infeasible",
        S.OSQP_DUAL_INFEASIBLE: "infeasible",
        S.OSQP_DUAL_INFEASIBLE_INACCURATE: "infeasible",
        S.OSQP_MAX_ITER_REACHED: "max_iter",
        S.OSQP_TIME_LIMIT_REACHED: "time_limit",
    }
    return mapping.get(val, "error")


class CasadiConicBackend:
    """The QP through ``casadi.conic`` with a plugin (osqp, qpoases, hpipm)."""

    def __init__(self, plugin: str, tol: float = 1e-9, max_iter: int = 10000):
        self.plugin = plugin
        self.name = f"casadi-{plugin}"
        self.tol, self.max_iter = tol, max_iter
        self._solver = None
        self._structure = None

    def _options(self, st) -> dict:
        base = {"error_on_fail": False, "print_time": False}
        if self.plugin == "osqp":
            base["osqp"] = {"verbose": False, "eps_abs": self.tol, "eps_rel": self.tol,
                            "max_iter": self.max_iter, "polish": True}
        elif self.plugin == "qpoases":
            base.update({"printLevel": "none", "nWSR": self.max_iter, "sparse": False})
        elif self.plugin == "hpipm":
            # the condensed QP is one dense stage for HPIPM (all variables are that stage's
            # inputs); without these dimensions CasADi 3.8's HPIPM interface crashes
            base.update({"N": 1, "nx": [0, 0], "nu": [st.n_z, 0], "ng": [st.n_rows, 0]})
            # HPIPM stalls (iteration limit) below 1e-7 residuals on these QPs while its
            # point is already exact to 1e-13 in u: ask for no more than it reaches
            tol = max(self.tol, 1e-7)
            base["hpipm"] = {"iter_max": min(self.max_iter, 1000), "mode": "robust",
                             "res_g_max": tol, "res_b_max": tol, "res_d_max": tol, "res_m_max": tol}
        return base

    def solve(self, qp: CondensedQP, warm_x: np.ndarray | None = None, warm_y: np.ndarray | None = None) -> QPSolution:
        import casadi as ca
        st = qp.structure
        if self._solver is None or self._structure is not st:
            Hs = _sym_sparsity(st)
            As = ca.Sparsity(st.A_pattern.shape[0], st.A_pattern.shape[1],
                             st.A_pattern.indptr.tolist(), st.A_pattern.indices.tolist())
            with silenced_stdout():  # qpOASES prints its licence banner on construction
                self._solver = ca.conic("mpc_qp", self.plugin, {"h": Hs, "a": As}, self._options(st))
            self._structure = st
            self._Hs, self._As = Hs, As
        Hv = ca.DM(self._Hs, _values(qp.H, self._Hs))  # dense views are fine off the realtime path
        Av = ca.DM(self._As, qp.A_values())
        # CasADi wants variable bounds separately; all bounds live in A here
        nz = st.n_z
        big = 1e20
        args = dict(h=Hv, g=qp.g, a=Av, lba=np.maximum(qp.lower, -big), uba=np.minimum(qp.upper, big),
                    lbx=-big * np.ones(nz), ubx=big * np.ones(nz))
        if warm_x is not None:
            args["x0"] = warm_x
        t0 = time.perf_counter()
        with silenced_stdout():
            out = self._solver(**args)
        wall = time.perf_counter() - t0
        stats = self._solver.stats()
        z = np.asarray(out["x"], dtype=float).ravel()
        raw = str(stats.get("return_status", ""))
        status = "optimal" if stats.get("success", False) else _casadi_status(raw)
        if not np.all(np.isfinite(z)):
            z, status = np.zeros(nz), "error"
        u, s = unpack(qp, z)
        iters = int(stats.get("iter_count", stats.get("iter", -1)) or -1)
        return QPSolution(u=u, slack=s, status=status, raw_status=raw, iterations=iters, solve_time=wall,
                          objective=qp.objective(z), z=z)


def _sym_sparsity(st):
    import casadi as ca
    n = st.n_z
    nu = st.N * st.m
    rows, cols = [], []
    for j in range(n):
        if j < nu:
            rows.extend(range(nu))
            cols.extend([j] * nu)
        else:
            rows.append(j)
            cols.append(j)
    return ca.Sparsity.triplet(n, n, rows, cols)


def _values(dense: np.ndarray, sparsity) -> np.ndarray:
    rows = np.asarray(sparsity.row())
    cols = np.repeat(np.arange(sparsity.size2()), np.diff(np.asarray(sparsity.colind())))
    return dense[rows, cols]


def _casadi_status(raw: str) -> str:
    text = raw.lower()
    if "infeas" in text:
        return "infeasible"
    if "max" in text and "iter" in text:
        return "max_iter"
    if "inaccurate" in text:
        return "inaccurate"
    return "error"


def make_backend(name: str, **options):
    """A backend by name (see ``BACKENDS``); options go to its constructor."""
    if name == "osqp":
        return OSQPBackend(**options)
    if name.startswith("casadi-") and name in BACKENDS:
        return CasadiConicBackend(name.split("-", 1)[1], **options)
    raise ValueError(f"unknown QP backend {name!r}; choose from {BACKENDS}")
