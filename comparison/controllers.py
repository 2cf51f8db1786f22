"""The three controllers behind one interface, for the closed loop.

``realtime`` (the condensed OSQP QP), ``cftoc`` (the same problem in Pyomo,
Ipopt) and ``nmpc`` (the nonlinear-tire Pyomo model, Ipopt) each take the
measured plant state, the held actuation and the step's reference and return
the command to apply with the solver's account of itself.  This is where
``realtime`` and ``reference`` meet; neither imports the other.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from vehicle.problem import build_problem
from vehicle.tires import make_tire

from .names import CONTROLLERS  # noqa: F401  (re-exported: sweep and callers read it here)


@dataclass
class ControlStep:
    """What a controller did in one step."""

    command: np.ndarray
    status: str
    solve_time: float
    step_time: float
    iterations: int
    problem: object = field(repr=False)
    u_plan: np.ndarray = field(repr=False)
    cost: float = np.nan
    flags: tuple = ()
    message: str = ""
    #: how the realtime QP was solved (``unconstrained``, ``dual``, ``active-set``, ``hard``, ``soft``,
    #: ``rescue``, ``fallback``; see realtime.backends.OSQPBackend); empty for the reference controllers
    phase: str = ""


class RealtimeController:
    """:class:`realtime.RealtimeMPC` with its settings' linearization mode."""

    name = "realtime"

    def __init__(self, params, settings, **options):
        from realtime import RealtimeMPC
        self.mpc = RealtimeMPC(params, settings, **options)

    def step(self, x, W0, x_ref, **ref) -> ControlStep:
        r = self.mpc.step(x, W0, x_ref, **ref)
        return ControlStep(command=r.command, status=r.status, solve_time=r.solve_time, step_time=r.step_time,
                           iterations=r.iterations, problem=r.problem, u_plan=r.plan_u, cost=r.cost, flags=r.flags,
                           phase=r.solution.phase if r.solution is not None else "fallback")


class CFTOCController:
    """The sparse Pyomo CFTOC on the same problem, solved by Ipopt each step."""

    name = "cftoc"

    def __init__(self, params, settings, options=None):
        from reference.cftoc import CFTOC
        self.params, self.settings = params, settings
        self.tire = make_tire(params)
        self.solver = CFTOC(options)
        self._prev = None

    def step(self, x, W0, x_ref, **ref) -> ControlStep:
        t0 = time.perf_counter()
        prob = build_problem(self.params, self.settings, x, W0, x_ref, tire=self.tire, previous_plan=self._prev, **ref)
        sol = self.solver.solve(prob)
        self._prev = (sol.x, sol.u, prob.W0) if sol.ok else None
        u0 = sol.u[0] if sol.ok else np.zeros(prob.m)
        return ControlStep(command=prob.W0 + prob.G @ u0, status=sol.status, solve_time=sol.solve_time,
                           step_time=time.perf_counter() - t0, iterations=sol.iterations, problem=prob,
                           u_plan=sol.u, cost=sol.cost, message=sol.message,
                           flags=() if sol.ok else ("failed",))


class NMPCController:
    """The nonlinear Pyomo MPC from the plant state, solved by Ipopt each step."""

    name = "nmpc"

    def __init__(self, params, settings, bank=0.0, options=None, speed=None):
        from reference.nmpc import NMPC
        self.params, self.settings = params, settings
        self.tire = make_tire(params)
        self.solver = NMPC(params, settings, bank=bank, options=options, speed=speed)

    def step(self, x, W0, x_ref, **ref) -> ControlStep:
        t0 = time.perf_counter()
        prob = build_problem(self.params, self.settings, x, W0, x_ref, tire=self.tire, **ref)
        sol = self.solver.solve(prob, x, y_ref=ref.get("y_ref", 0.0), psi_ref=ref.get("psi_ref", 0.0))
        u0 = sol.u[0] if sol.ok else np.zeros(prob.m)
        return ControlStep(command=prob.W0 + prob.G @ u0, status=sol.status, solve_time=sol.solve_time,
                           step_time=time.perf_counter() - t0, iterations=sol.iterations, problem=prob,
                           u_plan=sol.u, cost=sol.cost, message=sol.message,
                           flags=() if sol.ok else ("failed",))


def make_controller(kind: str, scenario):
    """A controller for a scenario by name (see ``CONTROLLERS``)."""
    p, s = scenario.vehicle, scenario.settings
    if kind == "realtime":
        return RealtimeController(p, s)
    if kind == "realtime-trajectory":
        from dataclasses import replace
        c = RealtimeController(p, replace(s, linearization="trajectory"))
        c.name = kind
        return c
    if kind == "realtime-qpoases":
        c = RealtimeController(p, s, backend="casadi-qpoases")
        c.name = kind
        return c
    if kind == "realtime-osqp-only":
        c = RealtimeController(p, s)
        c.mpc.backend.only_osqp()
        c.name = kind
        return c
    if kind == "cftoc":
        return CFTOCController(p, s)
    if kind == "nmpc":
        return NMPCController(p, s, bank=scenario.bank, speed=scenario.speed)
    raise ValueError(f"unknown controller {kind!r}; choose from {CONTROLLERS}")
