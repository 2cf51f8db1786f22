"""OSQP as one backend of the solve chain: its own Python interface, one persistent solver per
QP structure (the slack-free QP and the full exact-penalty QP), updated with new values and warm
started.  Also the C-level stdout silencer every solver call here uses.
"""
from __future__ import annotations

import os
import sys
import time
from contextlib import contextmanager

import numpy as np

from .qp import CondensedQP, QPSolution, unpack


def _libc_flush() -> None:
    global _LIBC
    if _LIBC is None:
        import ctypes
        _LIBC = ctypes.CDLL(None)
    _LIBC.fflush(None)


_LIBC = None


_FDS = None


@contextmanager
def silenced_stdout():
    """Send C-level stdout to /dev/null (OSQP prints a polishing note even with verbose off).

    The saved stdout and /dev/null descriptors are opened once: a control step
    pays two fflush and two dup2 calls, not six system calls more.
    """
    global _FDS
    sys.stdout.flush()
    _libc_flush()
    if _FDS is None or _fd_stale(_FDS):
        if _FDS is not None:
            for fd in _FDS[:2]:
                os.close(fd)
        _FDS = (os.dup(1), os.open(os.devnull, os.O_WRONLY), os.fstat(1).st_ino)
    saved, devnull, _ = _FDS
    os.dup2(devnull, 1)
    try:
        yield
    finally:
        _libc_flush()  # C stdio buffers hold what was printed; empty them into /dev/null
        os.dup2(saved, 1)


def _fd_stale(fds) -> bool:
    """True when fd 1 is no longer what was saved (pytest's capture swaps it, for one)."""
    try:
        return os.fstat(1).st_ino != fds[2] or os.fstat(fds[0]).st_ino != fds[2]
    except OSError:
        return True



class OSQPSolver:
    """Persistent OSQP solvers for the condensed QP: :meth:`solve_hard` (state constraints hard, no
    slacks, certified against the exact penalty) and :meth:`solve_soft` (the full exact-penalty QP).

    ``settings`` are OSQP's (tolerances, iteration and time budgets); polishing is on, Ruiz scaling
    takes two passes (the pre-stabilized QP is well conditioned: two take as few iterations as ten
    and cost half as much per update) and termination is checked every 5 iterations (a warm-started
    MPC step often converges in fewer than OSQP's default 25).
    """

    #: at the iteration budget, residuals within this factor of the tolerances give "inaccurate"
    INACCURATE_FACTOR = 10.0

    def __init__(self, eps_abs: float, eps_rel: float, max_iter: int, time_limit: float | None):
        self.settings = dict(eps_abs=eps_abs, eps_rel=eps_rel, max_iter=int(max_iter), polishing=True,
                             polish_refine_iter=5, verbose=False, warm_starting=True, adaptive_rho=True,
                             check_termination=5, scaling=2,
                             time_limit=float(time_limit) if time_limit else 1e10)
        self._solver = self._structure = None
        self._hard = self._hard_structure = None

    def __getstate__(self):
        # a copy or pickle sets its solvers up again at its first solve (OSQP's objects do not copy)
        state = dict(self.__dict__)
        state.update(_solver=None, _structure=None, _hard=None, _hard_structure=None)
        return state

    def update_settings(self, hard_max_iter=None, soft_max_iter=None, **settings) -> None:
        """Change OSQP settings for the next solves, live solvers included (``max_iter`` of each
        solver as given by ``hard_max_iter`` / ``soft_max_iter``)."""
        self.settings.update(settings)
        for solver, cap in ((self._solver, soft_max_iter), (self._hard, hard_max_iter)):
            if solver is not None:
                kw = dict(settings)
                if cap is not None:
                    kw["max_iter"] = int(cap)
                solver.update_settings(**kw)

    def set_time_left(self, seconds: float) -> None:
        """The full QP's solver gets what is left of the step's time budget."""
        if self._solver is not None:
            self._solver.update_settings(time_limit=max(seconds, 1e-6))

    def persistent(self, which, structure, P_pattern, Px, q, A_pattern, Ax, lo, hi, **overrides):
        import osqp
        solver, known = (self._hard, self._hard_structure) if which == "hard" else (self._solver, self._structure)
        if solver is None or known is not structure:
            solver = osqp.OSQP()
            P = P_pattern.copy()
            P.data = Px
            A = A_pattern.copy()
            A.data = Ax
            with silenced_stdout():
                solver.setup(P, q, A, lo, hi, **{**self.settings, **overrides})
            if which == "hard":
                self._hard, self._hard_structure = solver, structure
            else:
                self._solver, self._structure = solver, structure
        else:
            with silenced_stdout():    # OSQP prints its own errors (e.g. a KKT that is not quasidefinite)
                _update(solver, q, lo, hi, Px, Ax)
        return solver

    def run(self, solver):
        t0 = time.perf_counter()
        with silenced_stdout():
            res = _solve(solver)
        return res, time.perf_counter() - t0

    def near_tolerance(self, qp: CondensedQP, z: np.ndarray, y: np.ndarray) -> bool:
        """At the iteration budget: are OSQP's residuals within ``INACCURATE_FACTOR`` of its tolerances?

        The same tests OSQP stops on (infinity norms, unscaled data), with the tolerances widened:
        ||Az - proj(Az)|| <= f (eps_abs + eps_rel max(||Az||, ||proj(Az)||)) and
        ||Pz + q + A'y|| <= f (eps_abs + eps_rel max(||Pz||, ||A'y||, ||q||)).
        """
        f, ea, er = self.INACCURATE_FACTOR, self.settings["eps_abs"], self.settings["eps_rel"]
        A, H = qp.A, qp.H
        Az = A @ z
        zp = np.clip(Az, qp.lower, qp.upper)
        Pz, Aty = H @ z, A.T @ y
        inf = lambda v: float(np.max(np.abs(v), initial=0.0))
        prim = inf(Az - zp) <= f * (ea + er * max(inf(Az), inf(zp)))
        dual = inf(Pz + qp.g + Aty) <= f * (ea + er * max(inf(Pz), inf(Aty), inf(qp.g)))
        return prim and dual

    def solve_hard(self, qp: CondensedQP, warm_x, warm_y, max_iter: int, cert_margin: float) -> QPSolution:
        """The slack-free QP; its point is returned (``phase == "hard"``) only when it is optimal and
        every state-constraint multiplier is below (1 - cert_margin) of its penalty rho, which makes
        it the full QP's optimum with zero slack; else ``phase == "hard-rejected"``."""
        st = qp.structure
        nu, nc = st.N * st.m, st.N * st.c
        hs, Px, q, Ax, lo, hi = qp.hard_data()
        solver = self.persistent("hard", hs, hs.P_pattern, Px, q, hs.A_pattern, Ax, lo, hi,
                                  max_iter=max_iter)
        if warm_x is not None:
            # soft-layout duals [inputs, upper rows, lower rows, s >= 0] -> one two-sided row each
            y = None if warm_y is None else np.concatenate([warm_y[:nu], warm_y[nu:nu + nc] + warm_y[nu + nc:nu + 2 * nc]])
            solver.warm_start(x=warm_x[:nu], y=y)
        else:   # no start given: from zero, not from whatever QP this solver saw last
            solver.warm_start(x=np.zeros(nu), y=np.zeros(nu + nc))
        res, wall = self.run(solver)
        info = res.info
        status = _osqp_status(info.status_val)
        v = np.asarray(res.x, dtype=float)
        y = np.asarray(res.y, dtype=float)
        rho = qp.g[nu:]
        yc = y[nu:] if y.size == nu + nc else np.full(nc, np.inf)
        ok = (status == "optimal" and np.all(np.isfinite(v)) and np.all(np.isfinite(yc))
              and np.all(np.abs(yc) <= (1 - cert_margin) * rho))
        z = np.concatenate([v, np.zeros(nc)]) if np.all(np.isfinite(v)) else None
        if not ok:
            return QPSolution(u=None, slack=None, status=status, raw_status=str(info.status), iterations=int(info.iter),
                              solve_time=wall, objective=np.nan, z=z, phase="hard-rejected")
        # the full QP's duals at this point: rows split by side, s >= 0 rows price rho - |y|
        y_soft = np.concatenate([y[:nu], np.maximum(yc, 0.0), np.minimum(yc, 0.0), np.abs(yc) - rho])
        u, s = unpack(qp, z)
        return QPSolution(u=u, slack=s, status=status, raw_status=str(info.status), iterations=int(info.iter),
                          solve_time=wall, objective=qp.objective(z), z=z, y=y_soft, phase="hard")

    def solve_soft(self, qp: CondensedQP, warm_x, warm_y, max_iter: int) -> QPSolution:
        """The full exact-penalty QP (``phase == "soft"``); a point at the iteration budget whose
        residuals are within ``INACCURATE_FACTOR`` of the tolerances is ``inaccurate``."""
        st = qp.structure
        solver = self.persistent("soft", st, st.P_pattern, qp.P_values(), qp.g, st.A_pattern, qp.A_values(),
                                  qp.lower, qp.upper, max_iter=max_iter)
        if warm_x is not None:
            solver.warm_start(x=warm_x, y=warm_y)
        else:
            solver.warm_start(x=np.zeros(st.n_z), y=np.zeros(st.n_rows))
        res, wall = self.run(solver)
        info = res.info
        status = _osqp_status(info.status_val)
        z = np.asarray(res.x, dtype=float)
        if status == "max_iter" and np.all(np.isfinite(z)) and self.near_tolerance(qp, z, np.asarray(res.y, float)):
            status = "inaccurate"      # flagged by the controller, and used instead of the shifted plan
        if not np.all(np.isfinite(z)):
            z = np.zeros(st.n_z)
            status = "error" if status in ("optimal", "inaccurate") else status
        u, s = unpack(qp, z)
        return QPSolution(u=u, slack=s, status=status, raw_status=str(info.status), iterations=int(info.iter),
                          solve_time=wall, objective=qp.objective(z), z=z, y=np.asarray(res.y, dtype=float),
                          phase="soft")




#: OSQP's infinity: bounds beyond it are clipped, as its Python interface does
OSQP_INFTY = 1e30


def _update(solver, q, lo, hi, Px, Ax) -> None:
    """New vectors and matrix values for a set-up OSQP solver.

    Calls the extension object directly when the interface exposes it (osqp 1.x):
    the interface's ``update`` also keeps copies for derivatives, which a control
    step never asks for, and costs as much as OSQP's own vector update.
    """
    ext = getattr(solver, "_solver", None)
    lo = np.maximum(lo, -OSQP_INFTY)
    hi = np.minimum(hi, OSQP_INFTY)
    if ext is None or not hasattr(ext, "update_data_vec"):
        solver.update(q=q, l=lo, u=hi, Px=Px, Ax=Ax)
        return
    ext.update_data_vec(q=q, l=lo, u=hi)
    ext.update_data_mat(P_x=Px, P_i=None, A_x=Ax, A_i=None)


def _solve(solver):
    """Solve and return an object with ``x``, ``y`` and ``info`` (status_val, status, iter)."""
    ext = getattr(solver, "_solver", None)
    if ext is None or not hasattr(ext, "solution"):
        return solver.solve(raise_error=False)
    ext.solve()
    sol = ext.solution
    return _Result(sol.x, sol.y, ext.info)


class _Result:
    __slots__ = ("x", "y", "info")

    def __init__(self, x, y, info):
        self.x, self.y, self.info = x, y, info


_STATUS = None


def _osqp_status(val) -> str:
    global _STATUS
    if _STATUS is None:
        _STATUS = _status_map()
    return _STATUS.get(val, "error")


def _status_map() -> dict:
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
    return mapping


