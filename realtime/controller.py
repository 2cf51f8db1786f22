"""The realtime MPC controller: build, condense, update, solve, fall back.

Model card
----------
One control step: linearize the vehicle at the measured state (and, in
trajectory mode, along the previous plan), build the problem
(:func:`vehicle.problem.build_problem`, its first stage by the compiled
:func:`realtime.kernel.stage`), condense it, and solve it: by the exact methods
of :class:`realtime.chain.SolveChain` where they succeed, else by the
persistent OSQP solver, its values updated and warm-started from the shifted
previous solution (built only then).  A time-invariant step after the first
takes all of that, up to the exact phases, in one compiled call
(:mod:`realtime.fused`), and the chain only when those phases do not answer.
The applied command is W0 + U_0 (MODEL_NOTES 4).  When the solver does not
return an optimal point the controller applies the shifted previous plan and
says so; a plan that needs slack is returned and flagged.
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np

from vehicle.disturbance import estimator_for
from vehicle.problem import MPCProblem, MPCSettings, build_problem, clip_command
from vehicle.tires import make_tire

from . import kernel
from .backends import make_backend
from .fused import FusedStep
from .qp import QPSolution, build_qp, shift_duals, stabilizing_gain, to_decisions

#: Slack above this (physical units, relative to the bound) counts as used.
SLACK_FLAG = 1e-6


@dataclass
class StepResult:
    """What one control step did.

    Attributes
    ----------
    command : ndarray (8,)
        Actuation to apply, W0 + U_0 [N m, rad] in ACTUATORS order.
    increment : ndarray (8,)
        U_0, the first increment.
    plan_u : ndarray (N, m)
        Planned decisions.
    plan_x : ndarray (N+1, n)
        Predicted model states from x0.
    status : str
        Solver status (``optimal``, ``inaccurate``, ``infeasible``, ``max_iter``,
        ``time_limit``, ``error``).
    flags : tuple of str
        ``slack`` (a state constraint had to be violated), ``inaccurate``,
        ``fallback`` (shifted previous plan applied), ``rescued`` (OSQP missed its
        tolerance and the rescue backend solved the QP; see :class:`realtime.chain.SolveChain`).
    iterations : int
    solve_time : float
        Solver time [s].
    step_time : float
        The whole :meth:`RealtimeMPC.step` call [s]: linearize, build, condense, solve, and the plan's
        states, slack, cost and command.
    timings : dict
        Seconds per phase (``build``, ``condense``, ``solve``, ``finish``); they sum to ``step_time``.
    slack : ndarray (N, c)
        Planned violation per stage and state constraint, physical units.
    max_slack : dict
        Largest planned violation by constraint name.
    cost : float
        Objective of the returned plan.
    problem : MPCProblem
        The problem solved (for cross-checks).
    """

    command: np.ndarray
    increment: np.ndarray
    plan_u: np.ndarray
    plan_x: np.ndarray
    status: str
    flags: tuple
    iterations: int
    solve_time: float
    step_time: float
    timings: dict
    slack: np.ndarray
    max_slack: dict
    cost: float
    problem: MPCProblem = field(repr=False)
    solution: QPSolution = field(repr=False, default=None)
    #: the offset-free disturbance estimate the plan used (``problem.info["disturbance_names"]`` order:
    #: lateral [m/s^2], yaw [rad/s^2], roll [rad/s^2], EV wheels [rad/s^2]), or None
    disturbance: np.ndarray = None
    #: why the step is not what the solver returned (a non-finite answer, replaced by the fallback)
    message: str = ""


class RealtimeMPC:
    """Condensed-QP MPC, set up once, updated every step.

    Parameters
    ----------
    params : VehicleParams
        The controller's vehicle model.
    settings : MPCSettings
        Horizon, weights, constraints, linearization mode.
    tire : tire law, optional
        The tire law linearized (default: the vehicle file's).
    backend : str
        QP backend name (``osqp`` default; see ``realtime.BACKENDS``).
    max_iter : int
        Iteration budget per solve.
    time_limit : float, optional
        Solve-time budget per step [s].
    tol : float
        Solver tolerance (OSQP eps_abs = eps_rel).
    refresh_gain : bool
        Recompute the pre-stabilizing LQR gain every step (default: once, at
        the first step; any stabilizing gain leaves the optimum unchanged).
    """

    refresh_gain = False
    #: take a step whose problem is time invariant through one compiled call (:mod:`realtime.fused`)
    #: where it can; False: always the chain of separate calls
    fused = True

    def __init__(self, params, settings: MPCSettings, tire=None, backend: str = "osqp", max_iter: int = 10000,
                 time_limit: float | None = None, tol: float = 1e-7):
        self.params, self.settings = params, settings
        self.tire = tire or make_tire(params)
        opts = {"max_iter": max_iter}
        if backend == "osqp":
            opts.update(eps_abs=tol, eps_rel=tol, time_limit=time_limit)
        else:
            opts["tol"] = tol
        self.backend = make_backend(backend, **opts)
        self._fused = FusedStep(self)
        self.reset()

    def reset(self) -> None:
        """Forget the previous plan (warm start and trajectory linearization) and the disturbance estimate."""
        self._prev = None
        self._K = None
        self.estimator = estimator_for(self.params, self.settings)

    def step(self, plant_x, W0, x_ref, *, bank: float = 0.0, kappa=0.0, y_ref: float = 0.0,
             psi_ref: float = 0.0, actuation=None) -> StepResult:
        """One control step at the measured plant state; see :func:`vehicle.problem.build_problem`
        (``actuation``: what the actuators do now, when a servo lags W0)."""
        t0 = time.perf_counter()
        fused = self._fused.step(plant_x, W0, x_ref, bank=bank, kappa=kappa, y_ref=y_ref, psi_ref=psi_ref,
                                 actuation=actuation) if self.fused and self._fused.usable() else None
        self._fused.last_answered = fused is not None
        read = None                             # what the one-call step read off its plan
        if fused is not None:                   # one compiled call (realtime.fused)
            problem, sol, (t_build, t_condense), read = fused
            t3 = time.perf_counter()
            timings = {"build": t_build, "condense": t_condense, "solve": (t3 - t0) - t_build - t_condense}
        else:
            prev = self._prev
            prev_plan = None if prev is None else (prev.plan_x, prev.problem.increments(prev.plan_u), prev.problem.W0)
            problem = build_problem(self.params, self.settings, plant_x, W0, x_ref, tire=self.tire, bank=bank,
                                    kappa=kappa, y_ref=y_ref, psi_ref=psi_ref, previous_plan=prev_plan,
                                    zoh=kernel.zoh if kernel.enabled and kernel.available() else None,
                                    stage=kernel.stage, actuation=actuation, estimator=self.estimator)
            t1 = time.perf_counter()
            if self._K is None or self.refresh_gain:
                self._K = stabilizing_gain(problem)
            t_gain = time.perf_counter()
            # while the plans meet every row the cost's minimizer is the optimum: found without condensing
            # (tried first at the start and after a step that ended there; after one that bound a row, the
            # condensed QP is built at once)
            uncondensed = getattr(self.backend, "solve_uncondensed", None)
            last = None if self._prev is None else self._prev.solution
            first = self._prev is None or (last is not None and last.phase == "unconstrained")
            sol = uncondensed(problem, self._K) if uncondensed is not None and first else None
            t2 = t_cond = time.perf_counter()
            if sol is None:
                qp = build_qp(problem, K=self._K)
                t_cond = time.perf_counter()

                def warm():
                    """The previous plan and duals shifted one stage: OSQP's start (not needed by the shortcuts)."""
                    sol = prev.solution if prev is not None else None
                    if sol is None or sol.z is None or sol.z.shape[0] != qp.structure.n_z:
                        return None, None
                    u_w = np.vstack([prev.plan_u[1:], prev.plan_u[-1:]])
                    s_w = np.vstack([prev.slack[1:], prev.slack[-1:]])
                    x_w = np.concatenate([to_decisions(qp, u_w), s_w.ravel()])
                    return x_w, (shift_duals(qp.structure, sol.y) if sol.y is not None else None)
                sol = self.backend.solve(qp, warm=warm)
            t3 = time.perf_counter()
            timings = {"build": t1 - t0, "condense": (t_gain - t1) + (t_cond - t2),
                       "solve": (t2 - t_gain) + (t3 - t_cond)}
        flags = ["rescued"] if sol.phase == "rescue" else []
        if sol.status == "optimal" or sol.status == "inaccurate":
            if sol.status == "inaccurate":
                flags.append("inaccurate")
            u_plan = sol.u
        else:
            flags.append("fallback")
            u_plan = self._fallback(problem)
        message = ""
        if not (read is not None and read.finite) and not np.isfinite(u_plan).all():
            # never hand on a non-finite plan, whatever the status said
            message = f"the {sol.phase or 'solver'} answer was not finite (status {sol.status}); fallback applied"
            sol = dataclasses.replace(sol, status="error")
            flags = [f for f in flags if f != "inaccurate"] + ["fallback"]
            u_plan = self._fallback(problem)
            if not np.isfinite(u_plan).all():
                u_plan = np.zeros((problem.N, problem.m))
        # once per step (or as the solver found them): slack, plan and cost all use it
        X = sol.x if sol.x is not None and u_plan is sol.u else kernel.rollout(problem, u_plan)
        fallback = "fallback" in flags
        slack = sol.slack if not fallback else problem.violation(X[1:])
        read = read if read is not None and read.finite and not fallback else None
        if (read.top if read is not None else (slack.max() if slack.size else 0.0)) > 0.0:
            scale = np.maximum(np.maximum(np.abs(problem.h_lb), np.abs(problem.h_ub)), 1e-12)
            if np.max(slack / scale) > SLACK_FLAG:
                flags.append("slack")
        if read is not None:                    # W0 + G u_0 within the actuators' limits, as below
            command = read.command
        else:
            command = clip_command(self.params, problem.W0 + problem.G @ problem.increments(u_plan[:1])[0])
        increment = command - problem.W0
        # an optimal QP point's objective is the problem's cost (realtime.qp); anything else is costed
        cost = sol.objective if (sol.status == "optimal" and not fallback and math.isfinite(sol.objective)) \
            else problem.cost(u_plan, X)
        result = StepResult(
            command=command, increment=increment, plan_u=u_plan, plan_x=X, status=sol.status,
            flags=tuple(flags), iterations=sol.iterations, solve_time=sol.solve_time, step_time=0.0,
            timings=timings, slack=slack,
            max_slack=dict(zip(problem.constraint_names, (read.max_slack if read is not None
                                                          else slack.max(axis=0, initial=0.0)).tolist())),
            cost=float(cost), problem=problem, solution=sol if not fallback else None,
            message=message, disturbance=problem.info.get("disturbance"),
        )
        self._prev = result
        t4 = time.perf_counter()
        result.timings["finish"] = t4 - t3
        result.step_time = t4 - t0               # the whole call, but for returning
        return result

    def _fallback(self, problem: MPCProblem) -> np.ndarray:
        """The previous plan shifted by one step (re-expressed about the new W0), clipped to the bounds."""
        if self._prev is None:
            return np.zeros((problem.N, problem.m))
        prev = self._prev
        # previous absolute commands W0_prev + G U_prev[j+1], as increments about the new W0
        absolute = prev.problem.W0 + prev.problem.increments(prev.plan_u)[1:] @ prev.problem.G.T
        absolute = np.vstack([absolute, absolute[-1:]])
        u = np.linalg.lstsq(problem.G, (absolute - problem.W0).T, rcond=None)[0].T
        rate = problem.info.get("rate")
        if rate:       # the increments within their bounds, then as rate decisions within theirs
            rows = rate["rows"]
            u[:, rows] = np.clip(u[:, rows], rate["increment_lb"], rate["increment_ub"])
            u = problem.decisions_of(u)
        return np.clip(u, problem.u_lb, problem.u_ub)

