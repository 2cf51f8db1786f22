"""The realtime QP's solve chain: exact methods first, then OSQP, then a rescue.

Model card
----------
:class:`SolveChain` solves one condensed QP (:mod:`realtime.qp`) by trying, in order, each phase
it has not been told to skip, returning as soon as one succeeds:

1. ``unconstrained``: the unconstrained optimum (one Cholesky solve), kept when it meets every row;
2. ``dual``: the compiled dual active-set method (Goldfarb-Idnani, ``realtime/kernel.c``) on the
   slack-free QP, certified against the exact penalty, else on the full exact-penalty QP;
3. ``active-set``: the previous optimum's active set, shifted one stage (then unshifted),
   kept only when its KKT conditions hold (:mod:`realtime.activeset`);
4. the rescue first, while a stretch of plans needs slack and OSQP stalled on it;
5. ``hard``: OSQP on the slack-free QP, certified against the exact penalty
   (:class:`realtime.osqp_solver.OSQPSolver`);
6. ``soft``: OSQP on the full exact-penalty QP, then ``rescue`` (qpOASES through
   :mod:`realtime.conic`) when OSQP stalls.

Phases 1-3 are exact (phase 2's point is returned only after C checked the full QP's KKT
conditions) and leave OSQP untouched; most control steps end there.  The hard QP's point is the
full QP's optimum with zero slack when every state-constraint multiplier is below that
constraint's penalty rho; otherwise (infeasible, budget, a multiplier at rho) the full QP is
solved with what is left of the step's time budget, and while plans keep needing slack it goes
first, so its solver stays warm.  The solution's ``phase`` says which phase answered.

The dual method takes 10 iterations (0.2-0.3 ms) on the lane change's reference jumps, where OSQP
took 75-125 (2-3 ms), and 1-4 on the EV's constrained steps, where OSQP stalled and qpOASES needed
16 ms; the exact-penalty QP that prices slack far above the Hessian's scale is where ADMM stalls
(the EV limit case: residuals at 3x the tolerance after 10 000 iterations) and the rescue does not.
"""
from __future__ import annotations

import time

import numpy as np

from . import activeset, kernel
from .conic import CasadiConicBackend
from .osqp_solver import OSQPSolver
from .qp import CondensedQP, QPSolution, unpack

#: the phases a chain may skip (``soft``, OSQP on the full QP, is the one that always runs when
#: the others did not answer)
SKIPPABLE = ("unconstrained", "dual", "active-set", "hard", "rescue")


class SolveChain:
    """The condensed QP's solve chain (see the module card), set up once and reused every step.

    Parameters
    ----------
    eps_abs, eps_rel : float
        OSQP's termination tolerances.
    max_iter : int
        Iteration budget per solve (the dual method's is at most ``DUAL_MAX_ITER`` of it).
    time_limit : float or None
        Wall-time budget per solve [s], all phases together (None: unlimited).
    skip : tuple of str
        Phases left out, from :data:`SKIPPABLE` (``only_osqp()`` skips all but ``hard``).
    rescue : str
        The rescue's CasADi conic plugin (``"qpoases"``).
    rescue_after : int
        OSQP iterations on the full QP before the rescue takes over; the rescue runs only when
        ``max_iter`` exceeds this and time is left.
    hard_max_iter : int
        Iteration budget of the hard attempt before the full QP takes over.
    """

    name = "osqp"
    #: accept a slack-free point when |multiplier| <= (1 - CERT_MARGIN) rho
    CERT_MARGIN = 1e-3
    #: a plan with a slack above this (physical units) keeps the full QP first
    SLACK_USED = 1e-7
    #: iteration budget of each dual attempt (one iteration adds or drops one row, about 10-40 us)
    DUAL_MAX_ITER = 200
    #: corrections of a refused shifted active set before OSQP takes over
    ACTIVE_SET_UPDATES = 8

    def __init__(self, eps_abs: float = 1e-7, eps_rel: float = 1e-7, max_iter: int = 10000,
                 time_limit: float | None = None, skip: tuple = (), rescue: str = "qpoases",
                 rescue_after: int = 1000, hard_max_iter: int = 400):
        unknown = set(skip) - set(SKIPPABLE)
        if unknown:
            raise ValueError(f"unknown phase(s) {sorted(unknown)} to skip; phases are {SKIPPABLE}")
        self.skip = frozenset(skip)
        self.osqp = OSQPSolver(eps_abs, eps_rel, max_iter, time_limit)
        self.rescue, self.rescue_after, self.hard_max_iter = rescue, int(rescue_after), int(hard_max_iter)
        self._rescuer = None
        #: (return code, iterations) of the last dual attempts, slack-free and full (None: not tried)
        self.last_dual = None
        #: (status, iterations) of the last hard attempt (None: not tried)
        self.last_hard = None
        self._ws = None                # (structure, qp, z) of the last optimal point: its working set
        # while plans keep needing slack the full QP goes first; the hard QP is tried again once a
        # plan needs none
        self._needs_slack = False
        self._rescue_first = False

    @property
    def settings(self) -> dict:
        """OSQP's settings (tolerances, ``max_iter``, ``time_limit``), shared by the whole chain."""
        return self.osqp.settings

    def only_osqp(self) -> "SolveChain":
        """OSQP alone, as the paper used it (for comparisons): skip the exact phases and the rescue."""
        self.skip = frozenset(SKIPPABLE) - {"hard"}
        return self

    def update_settings(self, **settings) -> None:
        """Change OSQP settings (e.g. ``max_iter``, ``time_limit``) for the next solves."""
        mi = settings.get("max_iter")
        self.osqp.update_settings(hard_max_iter=None if mi is None else min(self.hard_max_iter, int(mi)),
                                  soft_max_iter=None if mi is None else self._soft_max_iter(mi), **settings)

    def _soft_max_iter(self, max_iter: int) -> int:
        return min(int(max_iter), self.rescue_after) if self._rescue_on() else int(max_iter)

    def _rescue_on(self) -> bool:
        return bool(self.rescue) and "rescue" not in self.skip

    def solve_uncondensed(self, problem, K=None) -> QPSolution | None:
        """Phase 1 on the step problem before it is condensed (:func:`activeset.solve_unconstrained_problem`):
        its optimum when the cost's minimizer meets every row, else None (condense and :meth:`solve`)."""
        if "unconstrained" in self.skip or self._needs_slack:
            return None
        sol = activeset.solve_unconstrained_problem(problem, K)
        if sol is not None:
            self._ws = None
        return sol

    def solve(self, qp: CondensedQP, warm_x: np.ndarray | None = None, warm_y: np.ndarray | None = None,
              warm=None) -> QPSolution:
        """Solve ``qp``.  ``warm``: instead of ``warm_x``, ``warm_y``, a callable returning them,
        called only when OSQP or the rescue runs (the exact phases need no start)."""
        sol = self._solve(qp, warm_x, warm_y, warm)
        self._ws = None
        if "active-set" not in self.skip and sol.status == "optimal" and sol.z is not None \
                and sol.phase != "unconstrained":
            self._ws = (qp.structure, qp, sol.z)      # read off only when the next step needs it
        return sol

    def _solve(self, qp: CondensedQP, warm_x, warm_y, warm=None) -> QPSolution:
        st = qp.structure
        spent_iter, spent_time = 0, 0.0
        self.last_hard = None
        # 1-3: the exact phases
        if "unconstrained" not in self.skip and not self._needs_slack:
            sol = activeset.solve_unconstrained(qp)
            if sol is not None:
                return sol
        if "dual" not in self.skip:
            t_dual = time.perf_counter()
            sol = self._dual(qp)
            if sol is not None:
                return sol
            spent_time += time.perf_counter() - t_dual    # the time budget is per step
        if "active-set" not in self.skip and self._ws is not None and self._ws[0] is st:
            sol = self._previous_active_set(qp)
            if sol is not None:
                return sol
        # 4-6: OSQP and the rescue, from a warm start
        if warm is not None:
            warm_x, warm_y = warm()
        if self._rescue_first and self._may_rescue(spent_time):
            sol = self._rescued(qp, warm_x)
            if sol.status == "optimal":
                return sol
            spent_iter, spent_time = spent_iter + sol.iterations, spent_time + sol.solve_time
            self._rescue_first = False
        if "hard" not in self.skip and st.c > 0 and not self._needs_slack:
            sol = self.osqp.solve_hard(qp, warm_x, warm_y, min(self.hard_max_iter, self.settings["max_iter"]),
                                       self.CERT_MARGIN)
            self.last_hard = (sol.status, sol.iterations)
            if sol.phase == "hard":
                return sol
            spent_iter, spent_time = spent_iter + sol.iterations, spent_time + sol.solve_time
            if warm_x is None and sol.status == "optimal" and sol.z is not None:
                warm_x = sol.z        # optimal but priced above rho: a good start for the full QP
        limit = self.settings["time_limit"]
        if limit < 1e9:                                   # the budget is per step, all attempts together
            self.osqp.set_time_left(limit - spent_time)
        sol = self.osqp.solve_soft(qp, warm_x, warm_y, self._soft_max_iter(self.settings["max_iter"]))
        sol.iterations += spent_iter
        sol.solve_time += spent_time
        if sol.status != "optimal" and self._may_rescue(sol.solve_time):
            rescued = self._rescued(qp, warm_x)
            rescued.iterations += sol.iterations
            rescued.solve_time += sol.solve_time
            if rescued.status == "optimal":
                return rescued
        if sol.status in ("optimal", "inaccurate"):
            self._needs_slack = bool(sol.slack.max(initial=0.0) > self.SLACK_USED)
        return sol

    def record_unconstrained(self) -> None:
        """What answering by the unconstrained optimum leaves behind, when it was found outside
        :meth:`solve` (:mod:`realtime.fused`): no working set to shift."""
        self.last_hard = None
        self._ws = None

    def record_dual(self, st, qp, sol: QPSolution, tried: tuple, top: float | None = None) -> None:
        """What answering by the dual method leaves behind, when it ran outside :meth:`solve`
        (:mod:`realtime.fused`): its attempts, whether plans need slack, the working set to shift.
        ``st`` is the QP's structure and ``qp`` the QP, or a callable building it when needed;
        ``top`` the largest slack when known (else read off ``sol.slack``)."""
        self.last_hard = None
        self.last_dual = tuple(tried)
        self._note_slack(sol.slack if top is None else top)
        self._ws = (st, qp, sol.z) if "active-set" not in self.skip else None

    def _dual(self, qp: CondensedQP) -> QPSolution | None:
        """The compiled dual active-set method: the slack-free QP (unless plans need slack), then
        the full one when that is infeasible or a violation would pay; None when neither is optimal."""
        self.last_dual = None
        if not (kernel.enabled and kernel.available()):
            return None
        t0 = time.perf_counter()
        L, info = activeset.hessian_factor(qp)
        if info != 0:
            return None
        tried = []
        budget = min(self.DUAL_MAX_ITER, int(self.settings["max_iter"]))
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

    def _previous_active_set(self, qp: CondensedQP) -> QPSolution | None:
        """The previous optimum's active set shifted one stage (the plan moves on), else as it was (a
        violation the next state cannot avoid stays on the first stage); None when neither holds."""
        st = qp.structure
        prev_qp = self._ws[1]
        if callable(prev_qp):          # built on demand (realtime.fused)
            prev_qp = prev_qp()
            self._ws = (self._ws[0], prev_qp, self._ws[2])
        ws = activeset.working_set(prev_qp, self._ws[2])
        sol = activeset.solve_working_set(qp, activeset.shift(ws, st.N, st.m, st.c), self.CERT_MARGIN,
                                          max_updates=self.ACTIVE_SET_UPDATES)
        if sol is None:
            sol = activeset.solve_working_set(qp, ws, self.CERT_MARGIN)
        if sol is not None:
            self._note_slack(sol.slack)
        return sol

    def _note_slack(self, slack) -> None:
        """After an exact solve: the full QP goes first while plans need slack, and the rescue
        stops going first once one needs none (``slack``: the plan's slack, or its largest value)."""
        top = slack if isinstance(slack, float) else slack.max(initial=0.0)
        self._needs_slack = bool(top > self.SLACK_USED)
        if not self._needs_slack:
            self._rescue_first = False

    def _may_rescue(self, spent_time: float) -> bool:
        """The rescue spends what is left of the budget: only with iterations beyond
        ``rescue_after`` and time left."""
        return (self._rescue_on() and self.settings["max_iter"] > self.rescue_after
                and spent_time < self.settings["time_limit"])

    def _rescued(self, qp: CondensedQP, warm_x) -> QPSolution:
        """The full QP by the rescue backend; on success the rescue goes first while slack is needed."""
        if self._rescuer is None:
            self._rescuer = CasadiConicBackend(self.rescue, max_iter=max(self.settings["max_iter"], 1000))
        sol = self._rescuer.solve(qp, warm_x=warm_x)
        sol.phase = "rescue"
        if sol.status == "optimal":
            needs = bool(sol.slack.max(initial=0.0) > self.SLACK_USED)
            self._needs_slack = self._rescue_first = needs
        return sol
