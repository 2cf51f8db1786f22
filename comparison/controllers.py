"""The controller interface, and the shipped controllers behind it.

Model card
----------
A controller is an object with ``name`` (str) and

``step(x, W0, x_ref, *, bank, kappa, y_ref, psi_ref) -> ControlStep``

* ``x``: the measured plant state (as the controller's model sees it: with the
  scenario's state error and noise), ndarray in ``vehicle.plant_states(vehicle)``
  order: ``x, y, psi`` [m, m, rad], ``u, v_y`` [m/s], ``r`` [rad/s], ``phi`` [rad]
  (ISO: right side down), ``phi_dot`` [rad/s], and for the general EV
  ``omega_fl..omega_rr`` [rad/s] (conventions: :mod:`vehicle.plant_interface`);
* ``W0``: the command applied over the last sample, 8 values in ``ACTUATORS``
  order [N m, rad].  latstab's MPCs plan increments about it, linearize at it and
  hold it over the horizon (MODEL_NOTES 4); another controller may ignore it;
* ``x_ref``: the reference in the MPC model's states (N, n) or (n,) (the trim
  of the road on curves and banks; see ``comparison.closed_loop.ReferenceGenerator``);
* ``bank`` [rad], ``kappa`` [1/m] (per stage on a curved line), ``y_ref`` [m] and
  ``psi_ref`` [rad]: the reference line's offset and heading at the car, so that
  e_y = y - y_ref and e_psi = psi - psi_ref (on a curved line, y_ref = y - e_y).

The :class:`ControlStep` it returns carries the ``command`` (8 values) and, where the
controller has them, its solver's account (status, times, iterations); the rest keep
their defaults.  Give ``problem`` (the :class:`vehicle.problem.MPCProblem` it solved)
and ``u_plan`` (its decisions) and ``latstab crosscheck --controller`` compares its
first move with the CFTOC's on that problem.

A user's controller is named ``module:attr``: ``attr(scenario)`` builds it
(see :mod:`comparison.user_example`).  Shipped: ``realtime`` (the condensed QP),
``cftoc`` (the same problem in Pyomo, Ipopt) and ``nmpc`` (the nonlinear-tire Pyomo
model, Ipopt), with the realtime variants of ``CONTROLLERS``.  This is where
``realtime`` and ``reference`` meet; neither imports the other.
"""
from __future__ import annotations

import math
import time

import numpy as np

from vehicle.actuators import servo
from vehicle.disturbance import estimator_for
from vehicle.plant import Environment, Plant
from vehicle.problem import build_problem
from vehicle.tires import make_tire

from .names import CONTROLLERS  # noqa: F401  (re-exported: sweep and callers read it here)
from .step_result import ControlStep  # noqa: F401  (re-exported: the controller interface's return)


class RealtimeController:
    """:class:`realtime.RealtimeMPC` with its settings' linearization mode."""

    name = "realtime"

    def __init__(self, params, settings, **options):
        from realtime import RealtimeMPC
        self.mpc = RealtimeMPC(params, settings, **options)

    def loop_state(self) -> np.ndarray:
        """What the controller carries between steps that moves with the loop (its estimator's state and the
        commands on their way), as one vector; empty when it carries nothing (comparison.stability)."""
        est = self.mpc.estimator
        return est.loop_state() if est is not None else np.zeros(0)

    def set_loop_state(self, v) -> None:
        """The inverse of :meth:`loop_state`; the previous plan is dropped (it only warm-starts)."""
        if self.mpc.estimator is not None:
            self.mpc.estimator.set_loop_state(v)
        self.mpc._prev = None

    def step(self, x, W0, x_ref, **ref) -> ControlStep:
        r = self.mpc.step(x, W0, x_ref, **ref)
        return ControlStep(command=r.command, status=r.status, solve_time=r.solve_time, step_time=r.step_time,
                           iterations=r.iterations, problem=r.problem, u_plan=r.plan_u, cost=r.cost, flags=r.flags,
                           phase=r.solution.phase if r.solution is not None else "fallback",
                           disturbance=r.disturbance)


class CFTOCController:
    """The sparse Pyomo CFTOC on the same problem, solved by Ipopt each step."""

    name = "cftoc"

    def __init__(self, params, settings, options=None):
        from reference.cftoc import CFTOC
        self.params, self.settings = params, settings
        self.tire = make_tire(params)
        self.solver = CFTOC(options)
        self._prev = None
        self.estimator = estimator_for(params, settings)

    def loop_state(self) -> np.ndarray:
        """As :meth:`RealtimeController.loop_state`."""
        return self.estimator.loop_state() if self.estimator is not None else np.zeros(0)

    def set_loop_state(self, v) -> None:
        if self.estimator is not None:
            self.estimator.set_loop_state(v)
        self._prev = None

    def step(self, x, W0, x_ref, **ref) -> ControlStep:
        t0 = time.perf_counter()
        prob = build_problem(self.params, self.settings, x, W0, x_ref, tire=self.tire, previous_plan=self._prev,
                             estimator=self.estimator, **ref)
        sol = self.solver.solve(prob)
        self._prev = (sol.x, prob.increments(sol.u), prob.W0) if sol.ok else None
        out = _reference_step(prob, sol, t0, self.params)
        out.disturbance = prob.info.get("disturbance")
        return out


class NMPCController:
    """The nonlinear Pyomo MPC from the plant state, solved by Ipopt each step.

    Each solve starts from the previous solution shifted by a sample; the first (and any after a step that
    was not optimal) starts from the realtime controller's plan on the same problem, simulated on the NMPC's
    model (``first_guess = False``: from the measured state held instead)."""

    name = "nmpc"

    def __init__(self, params, settings, bank=0.0, options=None, speed=None, first_guess: bool = True):
        from reference.nmpc import NMPC
        if settings.offset_free:
            raise ValueError("offset_free is not available for the NMPC (its model is the plant's own); "
                             "use realtime or cftoc")
        self.params, self.settings = params, settings
        self.tire = make_tire(params)
        self.solver = NMPC(params, settings, bank=bank, options=options, speed=speed)
        self.estimator = estimator_for(params, settings)         # the dead time's commands, the servo's angle
        self.first_guess = first_guess

    @staticmethod
    def _realtime_plan(prob):
        """The realtime QP's plan (its decisions, (N, m)) on the NMPC's own problem, or None if it found none."""
        from realtime import solve_problem
        sol = solve_problem(prob)
        ok = sol.status == "optimal" and sol.u is not None and np.isfinite(sol.u).all()
        return sol.u if ok else None

    def step(self, x, W0, x_ref, **ref) -> ControlStep:
        t0 = time.perf_counter()
        prob = build_problem(self.params, self.settings, x, W0, x_ref, tire=self.tire, estimator=self.estimator, **ref)
        y_ref, psi_ref = ref.get("y_ref", 0.0), ref.get("psi_ref", 0.0)
        if self.settings.dead_time:
            # the plant model itself over the dead time, with the commands on their way through the servo
            x, (y_ref, psi_ref) = self._over_dead_time(x, W0, ref, prob), self._line_ahead(x, ref)
        guess = None
        if self.first_guess and self.solver._previous is None:
            guess = self._realtime_plan(prob)
        sol = self.solver.solve(prob, x, y_ref=y_ref, psi_ref=psi_ref, guess=guess)
        out = _reference_step(prob, sol, t0, self.params)
        out.defect, out.plan_grid = sol.defect, sol.grid
        return out

    def _over_dead_time(self, x, W0, ref, prob):
        plant = Plant(self.params, self.tire, Environment(bank=ref.get("bank", 0.0)),
                      max_step=2e-3 if self.params.model == "general_ev" else 0.02)
        tau = self.settings.steer_time_constant
        info = prob.info.get("servo")
        steer = np.arange(1, 8, 2)
        delta = None
        if info is not None:        # the servo's angle at this sample, per wheel (the model's, before the dead time)
            delta = np.asarray(ref.get("actuation", W0), float)[steer] if ref.get("actuation") is not None \
                else np.asarray(W0, float)[steer]
        for span, W in self.estimator.pending():
            n = max(1, int(np.ceil(span / 5e-3 - 1e-9)))
            for _ in range(n):
                W_now = np.array(W, float)
                if delta is not None:
                    delta, mean = servo(delta, W_now[steer], tau, np.inf, span / n)
                    W_now[steer] = mean
                x = plant.step(x, W_now, span / n)
        return x

    def _line_ahead(self, x, ref):
        """The reference line's offset and heading at the station the car reaches over the dead time."""
        ds = float(x[3]) * self.settings.dead_time
        k0 = float(np.asarray(ref.get("kappa", 0.0)).flat[0])
        y_ref, psi_ref = ref.get("y_ref", 0.0), ref.get("psi_ref", 0.0)
        return y_ref + ds * math.sin(psi_ref + 0.5 * k0 * ds), psi_ref + k0 * ds


def _reference_step(prob, sol, t0, params) -> ControlStep:
    """A reference solve as a ControlStep: a failed or non-finite answer holds W0 and says so."""
    ok = sol.ok and sol.u is not None and np.isfinite(sol.u).all()
    status, message = sol.status, sol.message
    if sol.ok and not ok:
        status, message = "error", f"Ipopt reported {sol.status} with a non-finite point; W0 held"
    from vehicle.problem import clip_command
    u0 = prob.increments(sol.u[:1])[0] if ok else np.zeros(prob.m)
    return ControlStep(command=clip_command(params, prob.W0 + prob.G @ u0), status=status, solve_time=sol.solve_time,
                       step_time=time.perf_counter() - t0, iterations=sol.iterations, problem=prob,
                       u_plan=sol.u, cost=sol.cost, message=message, flags=() if ok else ("failed",))


def make_controller(kind: str, scenario, boundary=None):
    """A controller for a scenario by name (see ``CONTROLLERS``) or a user's ``module:attr``
    (its factory called inside ``boundary``, a :class:`comparison.boundary.Boundary`)."""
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
    if ":" in kind:
        from .boundary import Boundary
        from .plugins import load_object
        factory = load_object(kind, "controller")
        _check_call(factory, 1, f"controller {kind!r}", f"{kind.partition(':')[2]}(scenario)")
        guard = boundary or Boundary()
        ctrl = guard.call(f"controller {kind!r}", "__init__ (the factory)", factory, scenario)
        if ctrl is None:
            raise ValueError(f"controller {kind!r}: {kind.partition(':')[2]}(scenario) returned None, not a controller")
        check_controller(ctrl, f"controller {kind!r}")
        if not isinstance(getattr(ctrl, "name", None), str):
            try:
                ctrl.name = kind
            except AttributeError:
                pass
        return ctrl
    raise ValueError(f"unknown controller {kind!r}; choose from {CONTROLLERS}")


def _check_call(fn, n_args: int, who: str, how: str, keywords=()) -> None:
    """Refuse, before a run, a callable that cannot be called as the closed loop calls it."""
    import inspect
    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):         # a builtin without a signature: called as it is
        return
    try:
        sig.bind(*range(n_args), **{k: 0 for k in keywords})
    except TypeError as exc:
        raise ValueError(f"{who}: it cannot be called as {how} ({exc}; its signature is {sig})") from None


#: the keyword arguments the closed loop passes a controller's step (``actuation`` only where the plant
#: reports it)
STEP_KEYWORDS = ("bank", "kappa", "y_ref", "psi_ref")


def check_controller(ctrl, who: str) -> None:
    """Refuse an object that is not a controller (see the module card): no ``step``, or a ``step`` that
    cannot take ``(x, W0, x_ref, bank=, kappa=, y_ref=, psi_ref=)``."""
    step = getattr(ctrl, "step", None)
    if not callable(step):
        raise ValueError(f"{who}: {type(ctrl).__name__} has no step() (see comparison.controllers)")
    _check_call(step, 3, who, "step(x, W0, x_ref, bank=, kappa=, y_ref=, psi_ref=) (see comparison.controllers)",
                STEP_KEYWORDS)
