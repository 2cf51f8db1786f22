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

from . import activeset
from .qp import CondensedQP, QPSolution, unpack

BACKENDS = ("osqp", "casadi-osqp", "casadi-qpoases", "casadi-hpipm")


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


class OSQPBackend:
    """Persistent OSQP solver, after two exact shortcuts, with a qpOASES rescue.

    The order of attempts in one solve, each returning as soon as it succeeds:

    1. the unconstrained optimum, when it meets every row (``unconstrained``);
    2. the compiled dual active-set method (Goldfarb-Idnani, ``realtime/kernel.c``) on the
       slack-free QP, certified against the exact penalty, else on the full
       exact-penalty QP (``dual``);
    3. the previous optimum's active set, shifted, verified by KKT (``active-set``);
    4. while a stretch of plans needs slack and OSQP stalled on it: the rescue (``rescue``);
    5. OSQP on the slack-free QP, certified against the exact penalty (``hard``);
    6. OSQP on the full exact-penalty QP (``soft``), then the rescue if OSQP stalls.

    Steps 1-3 are exact (to rounding; step 2's point is returned only after the
    full QP's KKT conditions were checked) and leave OSQP untouched; most control
    steps end there.  OSQP takes over when the compiled kernel is missing or the
    dual method stops short (iteration budget, degeneracy, a failed check).

    Step 5 solves the QP without slacks (state constraints hard, a third of the
    variables and half the dense rows, so a cheaper refactorization and fewer
    ADMM iterations).  Its point is the optimum of the full
    exact-penalty QP, with zero slack, when it is optimal and every state
    constraint's multiplier is below that constraint's penalty rho (the
    slacks' optimality condition at s = 0).  Otherwise (infeasible, iteration
    budget, or a multiplier at or above rho: a violation would pay) the full
    QP with slacks is solved, within what is left of the time budget; and while
    its plans keep needing slack it goes first, so its solver stays warm through
    a stretch of violations.  Both solvers are set up once and then updated
    with new values (fixed sparsity) and warm started.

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
    unconstrained_first : bool
        Before OSQP, solve the QP without its inequality rows (one Cholesky
        solve of the dense Hessian) and keep that point when it meets every
        row exactly: it then is the optimum, with all multipliers zero, and
        OSQP is neither updated nor run on that step (``phase ==
        "unconstrained"``).  On the Dallara lane change most steps end with no
        constraint active.
    dual_active_set : bool
        Next, the dual active-set method in C (:func:`realtime.kernel.dual_qp`).
        It starts from the unconstrained optimum, adds the most violated row
        each iteration and drops rows whose multipliers would change sign, so
        its iterates stay dual feasible and the first feasible one is the
        optimum.  On the lane change's reference jumps it takes 10 iterations
        (0.2-0.3 ms) where OSQP took 75-125 (2-3 ms); on the EV's constrained
        steps it takes 1-4 where OSQP stalled and qpOASES needed 16 ms.  Without slack curvature (``slack_quadratic = 0``) the
        full QP is not strictly convex and only the slack-free attempt is made.
    dual_max_iter : int
        Iteration budget of each dual attempt (at most ``max_iter``; one
        iteration adds or drops one row, about 10-40 us).
    active_set_guess : bool
        Next, try the previous optimum's active set shifted one stage, then
        unshifted (:mod:`realtime.activeset`): one equality-constrained solve
        each, kept only when its KKT conditions hold (``phase ==
        "active-set"``, exact).
    active_set_updates : int
        Corrections of a refused shifted guess before OSQP takes over
        (primal-dual active-set steps, each verified in full).
    hard_first : bool
        Try the slack-free QP first (default); false always solves the full QP.
    hard_max_iter : int
        Iteration budget of the hard attempt before the full QP takes over.
    scaling : int
        OSQP's Ruiz equilibration passes, redone on every matrix update.  The
        pre-stabilized condensed QP is well conditioned already; two passes
        take as few iterations as ten and cost half as much per update.
    rescue : str or None
        Dense active-set backend (``"qpoases"``, through CasADi) that solves
        the full QP when OSQP does not reach its tolerance on it within
        ``rescue_after`` iterations; None disables.  The exact-penalty QP of a
        plan that must violate a constraint prices slack far above the
        Hessian's scale, and ADMM stalls there (the EV limit case: residuals
        at 3x the tolerance after 10 000 iterations); an active-set method
        does not care.  A rescued solution has ``phase == "rescue"`` and the
        controller flags it.  While rescued plans keep needing slack the
        rescue goes first.
    rescue_after : int
        OSQP iterations on the full QP before the rescue takes over.  The
        rescue runs only when ``max_iter`` exceeds this (it spends the rest
        of the iteration budget) and time is left in ``time_limit``.
    """

    name = "osqp"
    #: accept the hard point when |multiplier| <= (1 - CERT_MARGIN) rho
    CERT_MARGIN = 1e-3
    #: a full-QP plan with a slack above this (physical units) keeps the full QP first
    SLACK_USED = 1e-7
    #: at the iteration budget, residuals within this factor of the tolerances give "inaccurate"
    INACCURATE_FACTOR = 10.0

    def __init__(self, eps_abs: float = 1e-7, eps_rel: float = 1e-7, max_iter: int = 10000,
                 time_limit: float | None = None, polish: bool = True, hard_first: bool = True,
                 unconstrained_first: bool = True, dual_active_set: bool = True, dual_max_iter: int = 200,
                 active_set_guess: bool = True, active_set_updates: int = 8,
                 hard_max_iter: int = 400, scaling: int = 2, rescue: str | None = "qpoases",
                 rescue_after: int = 1000):
        self.settings = dict(eps_abs=eps_abs, eps_rel=eps_rel, max_iter=int(max_iter), polishing=polish,
                             polish_refine_iter=5, verbose=False, warm_starting=True, adaptive_rho=True,
                             # OSQP checks convergence every 25 iterations by default; a warm-started
                             # MPC step often converges in fewer, so check every 5
                             check_termination=5, scaling=int(scaling),
                             time_limit=float(time_limit) if time_limit else 1e10)
        self.hard_first = hard_first
        self.unconstrained_first = unconstrained_first
        self.dual_active_set = dual_active_set
        self.dual_max_iter = int(dual_max_iter)
        #: (return code, iterations) of the last dual attempts, slack-free and full (None: not tried)
        self.last_dual = None
        self.active_set_guess = active_set_guess
        self.active_set_updates = int(active_set_updates)
        self._ws = None                # (structure, qp, z) of the last optimal point: its working set, on demand
        self.hard_max_iter = int(hard_max_iter)
        self._solver = self._structure = None
        self._hard = self._hard_structure = None
        self.last_hard = None          # (status, iterations) of the last hard attempt
        # while plans keep needing slack the full QP goes first (its solver stays warm and its
        # step size adapted); the hard QP is tried again once a plan needs none
        self._needs_slack = False
        self.rescue = rescue
        self.rescue_after = int(rescue_after)
        self._rescuer = None
        self._rescue_first = False

    def only_osqp(self) -> "OSQPBackend":
        """Switch off the exact shortcuts (unconstrained optimum, dual and previous active set) and
        the qpOASES rescue: OSQP alone, as the paper used it (for comparisons)."""
        self.unconstrained_first = self.dual_active_set = self.active_set_guess = False
        self.rescue = None
        return self

    def _soft_max_iter(self, max_iter: int) -> int:
        return min(int(max_iter), self.rescue_after) if self.rescue else int(max_iter)

    def update_settings(self, **settings) -> None:
        """Change OSQP settings (e.g. ``max_iter``, ``time_limit``) for the next solves, live solvers included."""
        self.settings.update(settings)
        for solver, hard in ((self._solver, False), (self._hard, True)):
            if solver is not None:
                kw = dict(settings)
                if hard and "max_iter" in kw:
                    kw["max_iter"] = min(self.hard_max_iter, int(kw["max_iter"]))
                elif "max_iter" in kw:
                    kw["max_iter"] = self._soft_max_iter(kw["max_iter"])
                solver.update_settings(**kw)

    def _persistent(self, which, structure, P_pattern, Px, q, A_pattern, Ax, lo, hi, **overrides):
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

    def solve(self, qp: CondensedQP, warm_x: np.ndarray | None = None, warm_y: np.ndarray | None = None,
              warm=None) -> QPSolution:
        """Solve ``qp``; set up on first use or a new structure, else update values.

        ``warm``: instead of ``warm_x``, ``warm_y``, a callable returning them, called only
        when an iterative solver runs (the exact shortcuts need no start).
        """
        sol = self._solve(qp, warm_x, warm_y, warm)
        self._ws = None
        if self.active_set_guess and sol.status == "optimal" and sol.z is not None and sol.phase != "unconstrained":
            self._ws = (qp.structure, qp, sol.z)      # read off only when the next step needs it
        return sol

    def _solve(self, qp: CondensedQP, warm_x, warm_y, warm=None) -> QPSolution:
        st = qp.structure
        spent_iter, spent_time = 0, 0.0
        self.last_hard = None
        if self.unconstrained_first and not self._needs_slack:
            sol = activeset.solve_unconstrained(qp)
            if sol is not None:
                return sol
        if self.dual_active_set:
            t_dual = time.perf_counter()
            sol = self._solve_dual(qp)
            if sol is not None:
                return sol
            spent_time += time.perf_counter() - t_dual    # the time budget is per step
        if self.active_set_guess and self._ws is not None and self._ws[0] is st:
            # shifted one stage (the plan moves on), else as it was (a violation the next state
            # cannot avoid stays on the first stage)
            ws = activeset.working_set(self._ws[1], self._ws[2])
            sol = activeset.solve_working_set(qp, activeset.shift(ws, st.N, st.m, st.c), self.CERT_MARGIN,
                                              max_updates=self.active_set_updates)
            if sol is None:
                sol = activeset.solve_working_set(qp, ws, self.CERT_MARGIN)
            if sol is not None:
                self._note_slack(sol.slack)
                return sol
        if warm is not None:
            warm_x, warm_y = warm()
        if self._rescue_first and self._may_rescue(spent_time):
            sol = self._solve_rescue(qp, warm_x)
            if sol.status == "optimal":
                return sol
            spent_iter, spent_time = spent_iter + sol.iterations, spent_time + sol.solve_time
            self._rescue_first = False
        if self.hard_first and st.c > 0 and not self._needs_slack:
            sol = self._solve_hard(qp, warm_x, warm_y)
            if sol.phase == "hard":
                return sol
            spent_iter, spent_time = spent_iter + sol.iterations, spent_time + sol.solve_time
            if warm_x is None and sol.status == "optimal" and sol.z is not None:
                warm_x = sol.z        # optimal but priced above rho: a good start for the full QP
        limit = self.settings["time_limit"]
        if limit < 1e9 and self._solver is not None:     # the budget is per step, both attempts together
            self._solver.update_settings(time_limit=max(limit - spent_time, 1e-6))
        sol = self._solve_soft(qp, warm_x, warm_y)
        sol.iterations += spent_iter
        sol.solve_time += spent_time
        if sol.status != "optimal" and self._may_rescue(sol.solve_time):
            rescued = self._solve_rescue(qp, warm_x)
            rescued.iterations += sol.iterations
            rescued.solve_time += sol.solve_time
            if rescued.status == "optimal":
                return rescued
        if sol.status in ("optimal", "inaccurate"):
            self._needs_slack = bool(sol.slack.max(initial=0.0) > self.SLACK_USED)
        return sol

    def _solve_dual(self, qp: CondensedQP) -> QPSolution | None:
        """The compiled dual active-set method: the slack-free QP (unless plans need slack), then
        the full one when that is infeasible or a violation would pay; None when neither is optimal."""
        from . import kernel
        self.last_dual = None
        if not (kernel.enabled and kernel.available()):
            return None
        t0 = time.perf_counter()
        L, info = activeset.hessian_factor(qp)
        if info != 0:
            return None
        tried = []
        budget = min(self.dual_max_iter, int(self.settings["max_iter"]))
        limit = self.settings["time_limit"]
        for soft in ((True,) if self._needs_slack else (False, True)):
            left = None if limit >= 1e9 else max(limit - (time.perf_counter() - t0), 1e-9)
            rc, z, y, out = kernel.dual_qp(qp, L, soft, max_iter=budget, margin=self.CERT_MARGIN, time_limit=left)
            tried.append((rc, int(out[0])))
            if rc == 0:
                break
            if soft or rc not in (1, 5):       # only "infeasible" and "priced above rho" call for slack
                self.last_dual = tuple(tried)
                return None
        self.last_dual = tuple(tried)
        if rc != 0:
            return None
        u, s = unpack(qp, z)
        self._note_slack(s)
        iters = sum(it for _, it in tried)
        return QPSolution(u=u, slack=s, status="optimal",
                          raw_status=f"dual active set ({'full QP' if soft else 'slack-free QP'}), KKT checked",
                          iterations=iters, solve_time=time.perf_counter() - t0, objective=qp.objective(z), z=z,
                          y=y, phase="dual")

    def _note_slack(self, slack: np.ndarray) -> None:
        """After an exact solve: the full QP goes first while plans need slack, and the rescue
        stops going first once one needs none."""
        self._needs_slack = bool(slack.max(initial=0.0) > self.SLACK_USED)
        if not self._needs_slack:
            self._rescue_first = False

    def _may_rescue(self, spent_time: float) -> bool:
        """The rescue spends what is left of the budget: only with iterations beyond
        ``rescue_after`` and time left."""
        return (bool(self.rescue) and self.settings["max_iter"] > self.rescue_after
                and spent_time < self.settings["time_limit"])

    def _solve_rescue(self, qp: CondensedQP, warm_x) -> QPSolution:
        """The full QP by the rescue backend; on success the rescue goes first while slack is needed."""
        if self._rescuer is None:
            self._rescuer = CasadiConicBackend(self.rescue, max_iter=max(self.settings["max_iter"], 1000))
        sol = self._rescuer.solve(qp, warm_x=warm_x)
        sol.phase = "rescue"
        if sol.status == "optimal":
            needs = bool(sol.slack.max(initial=0.0) > self.SLACK_USED)
            self._needs_slack = self._rescue_first = needs
        return sol

    def _run(self, solver):
        t0 = time.perf_counter()
        with silenced_stdout():
            res = _solve(solver)
        return res, time.perf_counter() - t0

    def _near_tolerance(self, qp: CondensedQP, z: np.ndarray, y: np.ndarray) -> bool:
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

    def _solve_hard(self, qp: CondensedQP, warm_x, warm_y) -> QPSolution:
        st = qp.structure
        nu, nc = st.N * st.m, st.N * st.c
        hs, Px, q, Ax, lo, hi = qp.hard_data()
        solver = self._persistent("hard", hs, hs.P_pattern, Px, q, hs.A_pattern, Ax, lo, hi,
                                  max_iter=min(self.hard_max_iter, self.settings["max_iter"]))
        if warm_x is not None:
            # soft-layout duals [inputs, upper rows, lower rows, s >= 0] -> one two-sided row each
            y = None if warm_y is None else np.concatenate([warm_y[:nu], warm_y[nu:nu + nc] + warm_y[nu + nc:nu + 2 * nc]])
            solver.warm_start(x=warm_x[:nu], y=y)
        else:   # no start given: from zero, not from whatever QP this solver saw last
            solver.warm_start(x=np.zeros(nu), y=np.zeros(nu + nc))
        res, wall = self._run(solver)
        info = res.info
        status = _osqp_status(info.status_val)
        self.last_hard = (status, int(info.iter))
        v = np.asarray(res.x, dtype=float)
        y = np.asarray(res.y, dtype=float)
        rho = qp.g[nu:]
        yc = y[nu:] if y.size == nu + nc else np.full(nc, np.inf)
        ok = (status == "optimal" and np.all(np.isfinite(v)) and np.all(np.isfinite(yc))
              and np.all(np.abs(yc) <= (1 - self.CERT_MARGIN) * rho))
        z = np.concatenate([v, np.zeros(nc)]) if np.all(np.isfinite(v)) else None
        if not ok:
            return QPSolution(u=None, slack=None, status=status, raw_status=str(info.status), iterations=int(info.iter),
                              solve_time=wall, objective=np.nan, z=z, phase="hard-rejected")
        # the full QP's duals at this point: rows split by side, s >= 0 rows price rho - |y|
        y_soft = np.concatenate([y[:nu], np.maximum(yc, 0.0), np.minimum(yc, 0.0), np.abs(yc) - rho])
        u, s = unpack(qp, z)
        return QPSolution(u=u, slack=s, status=status, raw_status=str(info.status), iterations=int(info.iter),
                          solve_time=wall, objective=qp.objective(z), z=z, y=y_soft, phase="hard")

    def _solve_soft(self, qp: CondensedQP, warm_x, warm_y) -> QPSolution:
        st = qp.structure
        solver = self._persistent("soft", st, st.P_pattern, qp.P_values(), qp.g, st.A_pattern, qp.A_values(),
                                  qp.lower, qp.upper, max_iter=self._soft_max_iter(self.settings["max_iter"]))
        if warm_x is not None:
            solver.warm_start(x=warm_x, y=warm_y)
        else:
            solver.warm_start(x=np.zeros(st.n_z), y=np.zeros(st.n_rows))
        res, wall = self._run(solver)
        info = res.info
        status = _osqp_status(info.status_val)
        z = np.asarray(res.x, dtype=float)
        if status == "max_iter" and np.all(np.isfinite(z)) and self._near_tolerance(qp, z, np.asarray(res.y, float)):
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

    def solve(self, qp: CondensedQP, warm_x: np.ndarray | None = None, warm_y: np.ndarray | None = None,
              warm=None) -> QPSolution:
        """Solve ``qp`` (``warm``: a callable returning (warm_x, warm_y), as for :class:`OSQPBackend`)."""
        import casadi as ca
        if warm is not None:
            warm_x, warm_y = warm()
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
