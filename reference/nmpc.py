"""Nonlinear MPC: the plant's own equations as Pyomo expressions, transcribed by direct collocation.

Model card
----------
States: the plant's lateral, yaw, roll (ISO sign) and, for the EV, wheel-spin
states, plus for the VHS car the path errors e_y [m], e_psi [rad] with
    e_y_dot = u sin(e_psi) + v_y cos(e_psi),
    e_psi_dot = r - kappa (u cos(e_psi) - v_y sin(e_psi)) / (1 - kappa e_y),
which is the plant's pose kinematics about a reference line of curvature
kappa.  With a servo model (``steer_time_constant``) each steer decision has a
servo state, the angle the plant's steer sees: delta_dot = (W0 + u - delta)/tau.
Body and wheel derivatives come from :func:`vehicle.plant.plant_rhs` evaluated
with the Pyomo math-ops namespace :data:`PYOMO`: nonlinear tire forces (the
vehicle's tire law), steering geometry, load transfer, gravity on the bank.

Transcription (``MPCSettings.nmpc_transcription``):

* ``"collocation"`` (default): Radau IIA collocation (``pyomo.dae``'s
  ``LAGRANGE-RADAU`` scheme, L-stable: the EV's wheel-spin poles near -500 1/s
  need no small steps) of ``nmpc_order`` collocation points per finite element
  and ``nmpc_elements`` elements per sample (defaults: :func:`default_order`,
  :func:`default_elements`), the inputs held over each sample; a servo's angle
  is written in closed form (a linear lag under a held command).  The states at every
  collocation point are NLP variables, so each constraint is one evaluation of
  the plant's equations;
* ``"rk4"``: ``substeps`` RK4 steps per sample nested in one expression per stage
  (single shooting within each sample; the EV needs 26 of them at 80 km/h), kept as
  a cross-check.

Cost and constraints are those of the :class:`vehicle.problem.MPCProblem`
(same weights, references, input bounds and exact-penalty slacks), stated on
the nonlinear quantities at the sample ends: the rear-axle slip angle
atan((-v_y + l_r r)/u), the yaw rate, the rollover index, the wheel speeds.

Warm start: the previous solution shifted by one sample, states at every
collocation point, inputs, slacks and Ipopt's multipliers alike (the last
sample repeated); a cold start holds the states at x0, or follows a given plan
simulated on the model (:meth:`NMPC.solve`'s ``guess``).  Each solve reports the
plan's defect (:func:`plan_defect`): its inputs re-simulated from x0 on the
same equations by an adaptive stiff integrator, against the plan's states,
relative to each state's scale at the car's limits; a plan whose defect exceeds
``nmpc_defect_tol`` is solved again with one collocation point more per element
(:meth:`NMPC.solve`).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pyomo.environ as pyo

from vehicle.derived import rollover_coefficients
from vehicle.geometry import ACTUATORS, WHEELS
from vehicle.models import vhs
from vehicle.ops import MathOps
from vehicle.plant import Environment, plant_rhs, plant_states
from vehicle.problem import decision_map
from vehicle.tires import make_tire

from .cftoc import ReferenceSolution
from .collocation import ForwardRadau, collocate, radau_weights
from .ipopt_bridge import IpoptSession

PYOMO = MathOps(
    name="pyomo", sin=pyo.sin, cos=pyo.cos, tan=pyo.tan, atan=pyo.atan, sqrt=pyo.sqrt,
    if_else=lambda cond, a, b: pyo.Expr_if(IF=cond, THEN=a, ELSE=b),
)

TRANSCRIPTIONS = ("collocation", "rk4")

#: Ipopt options of the NMPC on top of the bridge's.  Ipopt tests complementarity unscaled: with the
#: NMPC's costs (1e5..1e7 at the EV's limit, so Ipopt scales the objective by about 1e-6) the bridge's
#: 1e-10 means a scaled 1e-16, below the floor roundoff in the collocation residuals puts on the
#: barrier parameter (mu stalls near 3e-14 scaled), and warm solves then ended "acceptable" after 15
#: idle iterations.  1e-6 keeps every complementarity pair's share of the cost below 1e-6 (slacks priced
#: at 1e6 stay below 1e-12), 100 times Ipopt's own default, with Ipopt's tol 1e-8 on the scaled error.
#:
#: MUMPS's pivot tolerance 1e-4 (Ipopt's default 1e-6): with 1e-6 CasADi's Ipopt/MUMPS misjudged the KKT
#: matrix's inertia on a 20-stage Dallara problem with a servo state (it regularized the Hessian from the
#: fifth iteration on and stopped "acceptable" after 38; cyipopt-wheels' build, same iterates, ended
#: optimal in 10); with 1e-4 both end optimal in 10, and the EV's and the Dallara's closed loops keep
#: their iterations and times (BENCHMARKS.md).
NMPC_OPTIONS = {"compl_inf_tol": 1e-6, "mumps_pivtol": 1e-4}


def nmpc_states(p) -> tuple:
    """The NMPC's state names for a vehicle."""
    body = ("v_y", "r", "phi", "phi_dot")
    if p.model == "general_ev":
        return body + tuple(f"omega_{w}" for w in WHEELS)
    return ("e_y", "e_psi") + body


def default_elements(p) -> int:
    """Collocation elements per sample: 2 for the EV (its wheel spin; the first sample 3), 1 for the VHS car
    (the plan defect table in README)."""
    return 2 if p.model == "general_ev" else 1


def default_order(p, settings=None) -> int:
    """Collocation points per element: 3 for the EV; for the VHS car 2, or 4 with a servo model (the servo's
    angle is exact, but the body it steers then bends within a sample at the servo's 20-50 ms: the double
    lane change's plan defect is 1.3e-2 with 2 points, 2.6e-4 with 3, 2e-6 with 4; README's table)."""
    if p.model == "general_ev":
        return 3
    return 4 if settings is not None and settings.steer_time_constant else 2


#: each element of a sample is this many times as long as the one before it (:func:`collocation_grid`)
GRADING = 2.0


def collocation_grid(N: int, dt: float, elements: int, first: int, ratio: float = GRADING) -> np.ndarray:
    """The finite elements' boundaries over the horizon: each sample in ``elements`` elements (the first
    sample in ``first``), each element ``ratio`` times as long as the one before it in its sample.  Fast
    transients start where the inputs jump, at the samples' starts: a wheel's speed answering a torque step
    settles within a few ms at the EV's limit, so the short elements go there."""
    def sample(e: int) -> np.ndarray:
        w = float(ratio) ** np.arange(max(int(e), 1))
        return np.cumsum(w) / w.sum()
    ends = [sample(first)] + [k + sample(elements) for k in range(1, N)]
    out = np.concatenate([[0.0], np.concatenate(ends) * dt])
    out[-1] = N * dt
    return out


def _sample_of(t: float, dt: float, N: int) -> int:
    """The sample a collocation point lies in: (k dt, (k + 1) dt] is sample k."""
    return min(N - 1, max(0, int(math.ceil(t / dt - 1e-9)) - 1))


class NMPC:
    """Persistent nonlinear MPC solved by Ipopt.

    Parameters
    ----------
    params : VehicleParams
        Controller's vehicle.
    settings : MPCSettings
        Horizon, sample time, actuators, constraints, transcription (weights and bounds
        come with each problem).
    tire : tire law, optional
        Default: the vehicle file's.
    bank : float
        Road bank [rad] (the model is rebuilt if a problem has another).
    substeps : int, optional
        RK4 steps per sample; given, the transcription is RK4.  Default: 2, or for the EV
        enough that h times the wheel-spin pole C_sigma R_w^2 / (I_w u) stays below 2 (RK4 is
        unstable past 2.8; at 80 km/h and dt = 0.1 s that is 26 substeps).
    options : dict, optional
        Ipopt options.
    route : str, optional
        How Ipopt is reached (:data:`reference.ipopt_bridge.ROUTES`; default the bridge's).
    transcription : str, optional
        ``"collocation"`` or ``"rk4"`` (default the settings', ``rk4`` when ``substeps`` is given).
    """

    def __init__(self, params, settings, tire=None, bank: float = 0.0, substeps: int | None = None,
                 options: dict | None = None, warm_start: bool = True, speed: float | None = None,
                 route: str | None = None, transcription: str | None = None, first_elements: int | None = None):
        self.route = route          # the Ipopt route (reference.ipopt_bridge.ROUTES; None: the default)
        if transcription is None:
            transcription = "rk4" if substeps is not None else settings.nmpc_transcription
        if transcription not in TRANSCRIPTIONS:
            raise ValueError(f"transcription must be one of {TRANSCRIPTIONS}, got {transcription!r}")
        if transcription == "collocation" and substeps is not None:
            raise ValueError("substeps apply to the rk4 transcription; collocation takes nmpc_elements and nmpc_order")
        self.transcription = transcription
        if substeps is None:
            substeps = 2
            if params.model == "general_ev":
                u = speed or 80 / 3.6
                pole = params.C_sigma * params.R_w**2 / (params.I_w * u)
                substeps = max(2, int(np.ceil(settings.dt * pole / 2.0)))
        if int(substeps) < 1:
            raise ValueError(f"substeps must be >= 1, got {substeps}")
        if "front_slip" in settings.constraints:
            raise ValueError("the front_slip constraint is not available for the NMPC; use realtime or cftoc")
        self.p, self.settings = params, settings
        self.elements = int(settings.nmpc_elements or default_elements(params))
        #: elements of the first sample (graded, :func:`collocation_grid`)
        if first_elements is None:      # the EV's first sample one element more (its wheel-spin transient)
            first_elements = self.elements + (1 if params.model == "general_ev" else 0)
        self.first_elements = int(first_elements)
        self.order = int(settings.nmpc_order or default_order(params, settings))
        self.tire = tire or make_tire(params)
        self.substeps, self.warm_start = int(substeps), warm_start
        self.options = {**NMPC_OPTIONS, **(options or {})}
        #: how a shifted warm start fills the states: "shift" (the previous plan's, moved a sample on) or
        #: "resimulate" (the shifted inputs solved forward from x0 on the transcription's own equations)
        self.start = "shift"
        #: what the last solve started from: "shifted", "guess" or "cold"
        self.last_start = None
        self.decisions, self.G = decision_map(settings)
        # with a servo model: one servo state per steer decision (vehicle.models.servo)
        self._servo = [(f"servo_{d}", l) for l, d in enumerate(self.decisions) if d.startswith("steer")] \
            if settings.steer_time_constant else []
        self.states = nmpc_states(params) + tuple(name for name, _ in self._servo)
        self._bank = None
        self.model = self.session = None
        self._fine = None                       # the refined NMPC (solve)
        self._build(bank)

    # ------------------------------------------------------------------ model
    def derivatives(self, xs: dict, W: list, speed, kappa, ops: MathOps = PYOMO) -> dict:
        """The NMPC states' time derivatives at states ``xs`` (by name), actuation W (8), the held speed
        and the line's curvature: Pyomo expressions with :data:`PYOMO`, floats with ``SCALAR``."""
        p = self.p
        state = {"x": 0.0, "y": 0.0, "psi": 0.0, "u": speed, **xs}
        if "e_y" in xs:
            state["y"], state["psi"] = xs["e_y"], xs["e_psi"]
        W = list(W)
        servo = {}
        for name, l in self._servo:        # the plant's steer is the servo's angle; the servo follows the command
            a = int(np.argmax(self.G[:, l]))
            servo[name] = (W[a] - xs[name]) / self.settings.steer_time_constant
            for act in np.flatnonzero(self.G[:, l]):
                W[act] = xs[name]
        inputs = dict(zip(ACTUATORS, W))
        d = plant_rhs(state, inputs, p, self.tire, Environment(bank=self._bank, hold_speed=True), ops)
        out = {s: d[s] for s in self.states if s not in ("e_y", "e_psi") and s not in servo}
        out.update(servo)
        if "e_y" in xs:
            e_y, e_psi, v, u = xs["e_y"], xs["e_psi"], xs["v_y"], speed
            out["e_y"] = u * ops.sin(e_psi) + v * ops.cos(e_psi)
            out["e_psi"] = xs["r"] - kappa * (u * ops.cos(e_psi) - v * ops.sin(e_psi)) / (1 - kappa * e_y)
        return out

    def _constraint_exprs(self, M, xs: dict) -> list:
        p, cons = self.p, []
        for name in self.settings.constraints:
            if name == "rear_slip":
                cons.append(pyo.atan((-xs["v_y"] + p.l_r * xs["r"]) / M.speed))
            elif name == "yaw_rate":
                cons.append(xs["r"])
            elif name == "rollover":
                c1, c2 = rollover_coefficients(p)
                cons.append(c1 * xs["phi"] + c2 * xs["phi_dot"])
            elif name == "wheel_speed":
                cons += [xs[f"omega_{w}"] for w in WHEELS]
        return cons

    def _cost_map(self, xs: dict) -> list:
        """The NMPC states as the linear model's state vector (VHS roll sign)."""
        roll = vhs.ROLL_SIGN if self.p.model == "vhs" else 1.0
        names = self._model_states
        vals = {**xs}
        vals["phi"], vals["phi_dot"] = roll * xs["phi"], roll * xs["phi_dot"]
        if "e_y" in xs:
            vals["y"] = xs["e_y"]
        return [vals[s] for s in names]

    def _actuation(self, M, k: int) -> list:
        """W at sample k: W0 plus the decisions' increments."""
        m = len(self.decisions)
        return [M.W0[a] + sum(self.G[a, l] * M.u[k, l] for l in range(m) if self.G[a, l]) for a in range(8)]

    def _casadi_rhs(self) -> None:
        """The same :meth:`derivatives` on CasADi symbols: ``_f(x, q)`` with q = (W (8), speed, kappa), and
        ``_f_flat`` of the stacked vector (x, q), the form the bridge's translation hints call."""
        import casadi as ca
        from vehicle.ops import casadi_ops
        n = len(self.states)
        xs, q = ca.SX.sym("x", n), ca.SX.sym("q", 10)
        d = self.derivatives({name: xs[i] for i, name in enumerate(self.states)}, [q[a] for a in range(8)],
                             q[8], q[9], casadi_ops())
        out = ca.vertcat(*[d[name] for name in self.states])
        self._f = ca.Function("nmpc_rhs", [xs, q], [out])
        self._f_flat = ca.Function("nmpc_rhs_flat", [ca.vertcat(xs, q)], [out])

    def _build(self, bank: float) -> None:
        s, p = self.settings, self.p
        self._bank = float(bank)
        self._casadi_rhs()
        self._integrators = {}           # the defect's integrators are of this bank's equations
        self._hints = {}
        N = s.N
        S = self.states
        self._model_states = (("e_y", "e_psi") if s.path_model else ("y",)) + ("v_y", "r", "phi", "phi_dot") \
            if p.model == "vhs" else nmpc_states(p)
        n_cost, m = len(self._model_states), len(self.decisions)
        c = sum(4 if k == "wheel_speed" else 1 for k in s.constraints)
        self._nc = c
        M = pyo.ConcreteModel(name="nmpc")
        z = dict(initialize=0.0, mutable=True)
        M.x0 = pyo.Param(range(len(S)), **z)
        M.W0 = pyo.Param(range(8), **z)
        M.xr = pyo.Param(range(N), range(n_cost), **z)
        M.Q = pyo.Param(range(n_cost), **z)
        M.P = pyo.Param(range(n_cost), **z)
        M.R = pyo.Param(range(m), **z)
        M.u_lb = pyo.Param(range(m), **z)
        M.u_ub = pyo.Param(range(m), **z)
        M.h_lb = pyo.Param(range(c), **z)
        M.h_ub = pyo.Param(range(c), **z)
        M.rho = pyo.Param(range(c), **z)
        M.rho2 = pyo.Param(range(c), **z)
        M.kappa = pyo.Param(range(N), **z)
        M.speed = pyo.Param(initialize=1.0, mutable=True)
        # rate-aware form (MPCSettings.steer_rate_max): the steer increments' stage-to-stage change
        # within +-rate dt, the first from the applied steer, weighed by R_rate
        self._rate_rows = [l for l, d in enumerate(self.decisions) if d.startswith("steer")] \
            if s.steer_rate_max else []
        nr = len(self._rate_rows)
        if nr:
            M.applied = pyo.Param(range(nr), **z)
            M.R_rate = pyo.Param(range(nr), **z)
            M.rate_dt = pyo.Param(initialize=0.0, mutable=True)
            M.rate_low = pyo.ConstraintList()
            M.rate_high = pyo.ConstraintList()
        M.u = pyo.Var(range(N), range(m), initialize=0.0)
        M.s = pyo.Var(range(N), range(c), initialize=0.0, bounds=(0.0, None))
        # the dynamics: self._ends[k] are the state variables at the end of sample k - 1 (k = 0: x0)
        if self.transcription == "collocation":
            self._collocation(M)
        else:
            self._rk4(M)
        M.h_high = pyo.ConstraintList()
        M.h_low = pyo.ConstraintList()
        M.u_low = pyo.ConstraintList()
        M.u_high = pyo.ConstraintList()
        terms = []
        for k in range(N):
            nxt = dict(zip(S, self._ends[k + 1]))
            for ci, expr in enumerate(self._constraint_exprs(M, nxt)):
                M.h_high.add(expr - M.s[k, ci] - M.h_ub[ci] <= 0)
                M.h_low.add(expr + M.s[k, ci] - M.h_lb[ci] >= 0)
            for l in range(m):
                M.u_low.add(M.u[k, l] - M.u_lb[l] >= 0)
                M.u_high.add(M.u[k, l] - M.u_ub[l] <= 0)
            wq = M.P if k == N - 1 else M.Q
            mapped = self._cost_map(nxt)
            terms += [wq[i] * (mapped[i] - M.xr[k, i]) ** 2 for i in range(n_cost)]
            terms += [M.R[l] * M.u[k, l] ** 2 for l in range(m)]
            for i, l in enumerate(self._rate_rows):
                change = M.u[k, l] - (M.u[k - 1, l] if k else M.applied[i])
                M.rate_low.add(change + M.rate_dt >= 0)
                M.rate_high.add(change - M.rate_dt <= 0)
                terms.append(M.R_rate[i] * change ** 2)
            terms += [M.rho[ci] * M.s[k, ci] + M.rho2[ci] * M.s[k, ci] ** 2 for ci in range(c)]
        M.cost = pyo.Objective(expr=pyo.quicksum(terms))
        self.model = M
        # the starts are the NMPC's own (a shifted previous solution, a plan, x0): passed each solve
        self.session = IpoptSession(M, self.options, warm_start=False, route=self.route, hints=self._hints)
        self._index_maps()
        self._previous = None

    def _rk4(self, M) -> None:
        """``substeps`` RK4 steps per sample, nested in one constraint per state and stage."""
        s, S = self.settings, self.states
        N, h = s.N, s.dt / self.substeps
        M.x = pyo.Var(range(N + 1), range(len(S)), initialize=0.0)
        M.initial = pyo.Constraint(range(len(S)), rule=lambda M, i: M.x[0, i] - M.x0[i] == 0)
        M.dynamics = pyo.ConstraintList()

        def f(xs, W, k):
            return self.derivatives(xs, W, M.speed, M.kappa[k])
        for k in range(N):
            W = self._actuation(M, k)
            xs = {name: M.x[k, i] for i, name in enumerate(S)}
            for _ in range(self.substeps):
                k1 = f(xs, W, k)
                k2 = f({q: xs[q] + 0.5 * h * k1[q] for q in S}, W, k)
                k3 = f({q: xs[q] + 0.5 * h * k2[q] for q in S}, W, k)
                k4 = f({q: xs[q] + h * k3[q] for q in S}, W, k)
                xs = {q: xs[q] + h / 6 * (k1[q] + 2 * k2[q] + 2 * k3[q] + k4[q]) for q in S}
            for i, q in enumerate(S):
                M.dynamics.add(M.x[k + 1, i] - xs[q] == 0)
        self._ends = [[M.x[k, i] for i in range(len(S))] for k in range(N + 1)]
        self._points = np.arange(N + 1) * s.dt
        self._point_vars = self._ends
        self._end_points = np.arange(N + 1)
        self._weights = np.ones(N + 1)

    def _collocation(self, M) -> None:
        """Radau IIA collocation (:func:`reference.collocation.collocate`, pyomo.dae's scheme) on the grid of
        :func:`collocation_grid`, ``order`` collocation points per element, the inputs of sample k held over it."""
        from pyomo.dae import ContinuousSet
        s, S = self.settings, self.states
        N, dt = s.N, s.dt
        bounds = collocation_grid(N, dt, self.elements, self.first_elements)
        M.t = ContinuousSet(bounds=(0.0, N * dt), initialize=list(bounds))
        M.states = pyo.Set(initialize=range(len(S)))
        M.xs = pyo.Var(M.t, M.states, initialize=0.0)

        actuation = {}

        def W_at(k):                   # sample k's actuation expressions, made once
            if k not in actuation:
                actuation[k] = self._actuation(M, k)
            return actuation[k]

        def rhs(t, time):
            k = _sample_of(time, dt, N)
            W = W_at(k)
            xs = [M.xs[t, j] for j in range(len(S))]
            d = self.derivatives(dict(zip(S, xs)), W, M.speed, M.kappa[k])
            args = xs + list(W) + [M.speed, M.kappa[k]]
            for j, q in enumerate(S):        # the bridge translates each as the same equations in CasADi
                if j in lags:                # (a servo's row is its closed form: its expression is dropped)
                    continue
                if not isinstance(d[q], (int, float)) and d[q].is_expression_type() \
                        and not d[q].is_named_expression_type():
                    self._hints[id(d[q])] = (self._f_flat, args, j)
            return [d[q] for q in S]

        # the servo is a linear lag under a held command: its angle over an element in closed form,
        # delta(t) = c + (delta(t0) - c) exp(-(t - t0)/tau), exact at any element length
        lags = {S.index(name): int(np.argmax(self.G[:, l])) for name, l in self._servo}
        tau = self.settings.steer_time_constant

        def exact(t, t0, elapsed):
            W = W_at(_sample_of(t0 + elapsed, dt, N))
            decay = math.exp(-elapsed / tau)
            return {i: W[a] + (M.xs[t0, i] - W[a]) * decay for i, a in lags.items()}
        keys, points = collocate(M, M.t, M.xs, rhs, ncp=self.order, exact=exact if lags else None)
        self._lags = [(i, a, tau) for i, a in lags.items()]
        M.initial = pyo.Constraint(M.states, rule=lambda M, i: M.xs[M.t.first(), i] - M.x0[i] == 0)
        self._points = np.array(points)
        self._element_lengths = np.diff(bounds)
        self._element_samples = np.array([_sample_of(0.5 * (bounds[e] + bounds[e + 1]), dt, N)
                                          for e in range(len(bounds) - 1)])
        self._point_vars = [[M.xs[t, i] for i in range(len(S))] for t in keys]
        self._keys = keys
        ends = [int(np.argmin(np.abs(self._points - k * dt))) for k in range(N + 1)]
        self._end_points = np.array(ends)
        self._ends = [self._point_vars[j] for j in ends]
        w = radau_weights(self.order)
        # each collocation row's Radau weight: its multiplier over the weight is the costate (collocate)
        self._weights = np.concatenate([[1.0], np.tile(w, len(bounds) - 1)])

    # ------------------------------------------------------------------ starts
    def _index_maps(self) -> None:
        """Where each part of the plan sits in the NLP's variables and constraints, how a shift by one sample
        moves them, and the model's equations as CasADi functions for the starts (:meth:`forward`)."""
        M, c = self.model, self.session.compiled
        N, m, nc, dt = self.settings.N, len(self.decisions), self._nc, self.settings.dt
        vid = {id(v): i for i, v in enumerate(c.variables)}
        cid = {id(con): j for j, con in enumerate(c.constraints)}
        self._ix_u = np.array([[vid[id(M.u[k, l])] for l in range(m)] for k in range(N)], dtype=int).reshape(N, m)
        self._ix_s = np.array([[vid[id(M.s[k, q])] for q in range(nc)] for k in range(N)], dtype=int).reshape(N, nc)
        self._ix_x = np.array([[vid[id(v)] for v in vs] for vs in self._point_vars], dtype=int)
        if self.transcription == "collocation":
            self._ig_x = np.array([[cid[id(M.collocation[t, i])] for i in range(len(self.states))]
                                   for t in self._keys[1:]], dtype=int)
        else:
            rows = list(M.dynamics.values())
            n = len(self.states)
            self._ig_x = np.array([[cid[id(con)] for con in rows[k * n:(k + 1) * n]] for k in range(N)], dtype=int)
        # a shift: each point's value at its time + dt, linearly between the previous plan's points
        # (exact where a point sits there); points past the horizon's end are solved forward (-1)
        t = self._points
        target = t + dt
        hi = np.clip(np.searchsorted(t, target - 1e-9), 1, len(t) - 1)
        w = np.clip((target - t[hi - 1]) / (t[hi] - t[hi - 1]), 0.0, 1.0)
        self._shift_interp = (hi - 1, hi, w, target <= t[-1] + 1e-9)
        # the other constraints are stated sample by sample: moved a sample on (the last keeps its own)
        shift = np.arange(c.m)
        for comp in (M.h_high, M.h_low, M.u_low, M.u_high) + ((M.rate_low, M.rate_high) if self._rate_rows else ()):
            idx = [cid[id(con)] for con in comp.values()]
            per = len(idx) // N
            for r, j in enumerate(idx):
                shift[j] = idx[min(r // per + 1, N - 1) * per + r % per]
        self._shift_g = shift
        self._shift_var = np.arange(c.n)
        for ix in (self._ix_u, self._ix_s):
            self._shift_var[ix[:-1].ravel()] = ix[1:].ravel()
        if self.transcription == "collocation":
            self._forward = ForwardRadau(self._f, self.order, exact=self._lags)
        else:
            import casadi as ca
            h = self.settings.dt / self.substeps
            x0s, q = ca.SX.sym("x0", len(self.states)), ca.SX.sym("q", 10)
            xx = x0s
            for _ in range(self.substeps):
                k1 = self._f(xx, q)
                k2 = self._f(xx + 0.5 * h * k1, q)
                k3 = self._f(xx + 0.5 * h * k2, q)
                k4 = self._f(xx + h * k3, q)
                xx = xx + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            self._forward = ca.Function("nmpc_rk4_sample", [x0s, q], [xx])

    def forward(self, x0: np.ndarray, W: np.ndarray, speed: float, kappa, first_sample: int = 0) -> np.ndarray:
        """The NLP's own discretized dynamics solved forward from x0 under actuation W (N, 8), held per
        sample: the states at every point of the transcription (collocation points, or sample ends for RK4)
        from sample ``first_sample`` on."""
        N = self.settings.N
        qs = [np.concatenate([W[k], [speed, kappa[k]]]) for k in range(N)]
        if self.transcription == "collocation":
            el = np.flatnonzero(self._element_samples >= first_sample)
            return self._forward.run(x0, [qs[self._element_samples[e]] for e in el], self._element_lengths[el])
        out = [np.asarray(x0, float)]
        for q in qs[first_sample:]:
            nxt = np.asarray(self._forward(out[-1], q), float).ravel()
            out.append(nxt if np.isfinite(nxt).all() else out[-1])
        return np.array(out)

    def _point(self, X: np.ndarray, u: np.ndarray, s: np.ndarray | None = None) -> np.ndarray:
        """An NLP point from the states at every point X, increments u (N, m) and slacks s (N, c)."""
        z = np.zeros(self.session.compiled.n)
        z[self._ix_x] = X
        z[self._ix_u] = u
        if s is not None:
            z[self._ix_s] = np.maximum(s, 0.0)
        return z

    def _increments(self, W: np.ndarray, W0: np.ndarray) -> np.ndarray:
        """The decisions' increments (N, m) that give actuation W (N, 8) about W0, least squares over G."""
        return np.linalg.lstsq(self.G, (np.asarray(W, float) - np.asarray(W0, float)).T, rcond=None)[0].T

    def _shifted_start(self, x0, W0, speed, kappa):
        """The previous solution moved one sample on: inputs as actuation (so a new W0 changes nothing),
        slacks, every constraint's and bound's multiplier (the collocation rows' as costates, so elements of
        other lengths take them), and with :attr:`start` ``"shift"`` the states at every point; with
        ``"resimulate"`` the states are the shifted inputs' forward solution from x0 instead.  The last sample
        repeats the previous last input and its states are solved forward from the previous plan's end."""
        prev = self._previous
        N = self.settings.N
        W = np.vstack([prev["W"][1:], prev["W"][-1:]])
        u = self._increments(W, W0)
        s = np.vstack([prev["s"][1:], prev["s"][-1:]])
        lo, hi, w, inside = self._shift_interp
        if self.start == "resimulate":
            X = self.forward(x0, W, speed, kappa)
        else:
            Xp = prev["X"]
            X = (1 - w)[:, None] * Xp[lo] + w[:, None] * Xp[hi]
            tail = self.forward(Xp[-1], W, speed, kappa, first_sample=N - 1)
            X[~inside] = tail[1:1 + int((~inside).sum())]
            X[0] = x0
        lam = prev["lam"][self._shift_g].copy()
        costate = prev["lam"][self._ig_x] / self._weights[1:, None]
        costate = np.vstack([costate[:1], costate])            # the points' rows (point 0 has none)
        moved = ((1 - w)[:, None] * costate[lo] + w[:, None] * costate[hi]) * self._weights[:, None]
        keep = ~inside[1:]
        new = moved[1:]
        new[keep] = prev["lam"][self._ig_x][keep]              # past the end: the last sample keeps its own
        lam[self._ig_x] = new
        sv = self._shift_var
        return self._point(X, u, s), lam, prev["zl"][sv], prev["zu"][sv]

    # ------------------------------------------------------------------ solve
    def initial_state(self, plant_x: np.ndarray, y_ref: float = 0.0, psi_ref: float = 0.0,
                      servo: np.ndarray | None = None) -> np.ndarray:
        """The NMPC's state vector read off a plant state (and the servo angles, with a servo model)."""
        x = dict(zip(plant_states(self.p), np.asarray(plant_x, float)))
        x["e_y"], x["e_psi"] = x["y"] - y_ref, x["psi"] - psi_ref
        for (name, _), v in zip(self._servo, servo if servo is not None else ()):
            x[name] = float(v)
        return np.array([x[s] for s in self.states])

    def parameter_vector(self, problem, x0: np.ndarray, speed: float) -> np.ndarray:
        """The problem's numbers in the order of the NMPC model's mutable Params."""
        if not (np.allclose(problem.Q, np.diag(np.diag(problem.Q))) and np.allclose(problem.P, np.diag(np.diag(problem.P)))):
            raise ValueError("the NMPC takes diagonal state weights Q and P")
        nc = len(self._model_states)
        ws = problem.states[:nc]
        if tuple(ws) != tuple(self._model_states):
            raise ValueError(f"problem states {ws} do not match the NMPC's cost states {self._model_states}")
        rate = problem.info.get("rate")
        R, lo, hi = np.diag(problem.R).copy(), problem.u_lb.copy(), problem.u_ub.copy()
        if bool(rate) != bool(self._rate_rows):
            raise ValueError("the problem and the NMPC disagree on the rate-aware form (steer_rate_max)")
        if rate:      # the NMPC's decisions are the increments: their own weights and bounds
            rows = rate["rows"]
            R[rows], lo[rows], hi[rows] = rate["R_increment"], rate["increment_lb"], rate["increment_ub"]
        parts = [x0, problem.W0, problem.x_ref[:, :nc], np.diag(problem.Q)[:nc], np.diag(problem.P)[:nc], R, lo, hi]
        if self._nc:
            c = self._nc
            rho2 = np.zeros(c) if problem.rho_quadratic is None else problem.rho_quadratic[:c]
            parts += [problem.h_lb[:c], problem.h_ub[:c], problem.rho[:c], rho2]
        parts += [problem.kappa, [speed]]
        if rate:
            parts += [rate["applied"], rate["R_rate"], [rate["rate_max"] * problem.dt]]
        return np.concatenate([np.asarray(a, float).ravel() for a in parts])

    @property
    def grid(self) -> str:
        """The transcription per sample: "elements x points" (collocation) or "rk4 x substeps"."""
        return f"{self.elements}x{self.order}" if self.transcription == "collocation" else f"rk4x{self.substeps}"

    def solve(self, problem, plant_x: np.ndarray, y_ref: float = 0.0, psi_ref: float = 0.0,
              x_start: np.ndarray | None = None, guess: np.ndarray | None = None) -> ReferenceSolution:
        """Solve the nonlinear MPC from a plant state with ``problem``'s cost, references and bounds
        (``x_start``: the plant state to start from instead, e.g. predicted over a dead time; the servo
        angles are the problem's first state's).  With the rate-aware form the returned ``u`` are the
        problem's decisions (rates), like the CFTOC's.

        Start: the previous solution shifted by one sample (with ``warm_start``), else ``guess`` (the
        decisions (N, m) of a plan, simulated on the model from x0), else every state at x0.  The
        solution's ``defect`` is :func:`plan_defect` of its plan.

        Refinement (collocation, ``settings.nmpc_defect_tol`` > 0): an optimal plan whose defect is above
        the tolerance is solved again on the same elements with one collocation point more each (a second
        NLP, built at its first use: 1-3 s once, inside that step), started from the previous step's
        refined plan shifted when there is one (and, should that fail, again from this plan), else from
        this plan, and so on up to 6 points; the finest
        answer is returned, with every solve's iterations and times summed.  A refined solve that is not
        optimal returns the plan before it, optimal, its defect as measured, and says so in the message."""
        sol = self._solve(problem, plant_x, y_ref, psi_ref, x_start, guess)
        tol = self.settings.nmpc_defect_tol
        if not (self.transcription == "collocation" and tol and sol.ok and not sol.defect <= tol and self.order < 6):
            if self._fine is not None:          # the finer NLPs' plans are no longer of the last step
                self._fine._forget()
            return sol
        fine = self._refined()                  # (it refines further if need be)
        better = fine.solve(problem, plant_x, y_ref, psi_ref, x_start, sol.u)
        total = dict(iterations=sol.iterations + better.iterations, solve_time=sol.solve_time + better.solve_time)
        note = f"refined from {self.grid} (defect {sol.defect:.2g}) to {fine.grid}"
        if not better.ok and fine.last_start == "shifted":      # again, from this step's plan
            fine._previous = None
            better = fine.solve(problem, plant_x, y_ref, psi_ref, x_start, sol.u)
            total = {k: v + getattr(better, k) for k, v in total.items()}
            note += " (from its shifted plan, then from this one)"
        if not better.ok:
            return dataclasses.replace(sol, message=f"{sol.message}; {note} failed: {better.status}", **total)
        return dataclasses.replace(better, message=f"{better.message}; {note}", **total)

    def _forget(self) -> None:
        """Drop the shifted starts of this NMPC and of its finer ones."""
        self._previous = None
        if self._fine is not None:
            self._fine._forget()

    def _refined(self) -> "NMPC":
        """The NMPC with one collocation point more per element (built once, at its first use)."""
        if self._fine is None:          # (a bank change rebuilds it in its own solve, as this one)
            s = dataclasses.replace(self.settings, nmpc_order=self.order + 1, nmpc_elements=self.elements)
            self._fine = NMPC(self.p, s, tire=self.tire, bank=self._bank, options=self.options,
                              warm_start=self.warm_start, route=self.route, first_elements=self.first_elements)
            self._fine.start = self.start
        return self._fine

    def _solve(self, problem, plant_x: np.ndarray, y_ref: float = 0.0, psi_ref: float = 0.0,
               x_start: np.ndarray | None = None, guess: np.ndarray | None = None) -> ReferenceSolution:
        """One solve on this transcription (:meth:`solve` without the refinement)."""
        if x_start is not None:
            plant_x = x_start
        if abs(problem.bank - self._bank) > 1e-12:
            self._build(problem.bank)
        speed = problem.info["speed"]
        servo = problem.info.get("servo")
        if bool(servo) != bool(self._servo):
            raise ValueError("the problem and the NMPC disagree on the servo model (steer_time_constant)")
        x0 = self.initial_state(plant_x, y_ref, psi_ref, problem.x0[servo["states"]] if servo else None)
        pvec = self.parameter_vector(problem, x0, speed)
        W0, kappa = np.asarray(problem.W0, float), np.asarray(problem.kappa, float)
        warm = None
        if self.warm_start and self._previous is not None:
            warm = self._shifted_start(x0, W0, speed, kappa)
            start, self.last_start = warm[0], "shifted"
        elif guess is not None:
            u = np.asarray(guess, float)
            if problem.info.get("rate"):
                u = problem.increments(u)
            W = W0 + u @ self.G.T
            start, self.last_start = self._point(self.forward(x0, W, speed, kappa), u), "guess"
        else:
            start, self.last_start = self._cold_start(x0), "cold"
        res = self.session.solve(x0=start, p=pvec, warm=warm)
        N = problem.N
        u = res.x[self._ix_u]
        X = res.x[self._ix_x]
        slack = res.x[self._ix_s].reshape(N, self._nc)
        x = X[self._end_points]
        self._previous = {"X": X, "W": W0 + u @ self.G.T, "s": slack, "lam": res.multipliers,
                          "zl": res.bound_multipliers[0], "zu": res.bound_multipliers[1]} if res.ok else None
        defect = plan_defect(self, x0, W0, u, x, speed, kappa, problem.dt)
        if problem.info.get("rate"):
            u = problem.decisions_of(u)
        return ReferenceSolution(u=u, x=x, slack=np.maximum(slack, 0.0), cost=res.objective, status=res.status,
                                 message=res.message, iterations=res.iterations, solve_time=res.solve_time,
                                 states=self.states, defect=defect, grid=self.grid)

    def _cold_start(self, x0: np.ndarray) -> np.ndarray:
        """Start point: every state at x0, no input increments, no slack."""
        return self._point(np.tile(x0, (len(self._point_vars), 1)), np.zeros((self.settings.N, len(self.decisions))))


def _defect_integrator(nmpc: NMPC, dt: float, N: int):
    """CVODES (adaptive BDF; SUNDIALS through CasADi) over each of N samples of the NMPC's model, inputs held
    per sample and the integration restarted at each sample's start (``mapaccum``: one call for the
    horizon): independent of either transcription."""
    import casadi as ca
    key = ("cvodes", float(dt), int(N))
    cache = nmpc._integrators
    if key not in cache:
        n = len(nmpc.states)
        x, q = ca.SX.sym("x", n), ca.SX.sym("q", 10)
        one = ca.integrator("nmpc_defect", "cvodes", {"x": x, "p": q, "ode": nmpc._f(x, q)}, 0.0, float(dt),
                            {"abstol": 1e-12, "reltol": 1e-10, "max_num_steps": 100000})
        cache[key] = ca.Function("nmpc_defect_sample", [x, q], [one(x0=x, p=q)["xf"]]).mapaccum(int(N))
    return cache[key]


def state_scales(nmpc: NMPC, speed: float) -> np.ndarray:
    """Each NMPC state's scale at the car's limits [SI], what the defect is relative to: e_y 1 m;
    e_psi and the servo angles the rear-slip bound alpha_max [rad]; v_y u alpha_max; r the yaw-rate
    bound mu_y g / u; phi the roll at the rollover bound, RI_max / C1, and phi_dot ten times it per
    second; each wheel speed the width of its slip band, lambda_max u / R_w."""
    from vehicle.derived import yaw_rate_bound
    p = nmpc.p
    c1, _ = rollover_coefficients(p)
    phi = p.RI_max / abs(c1)
    by = {"e_y": 1.0, "e_psi": p.alpha_max, "y": 1.0, "v_y": speed * p.alpha_max, "r": yaw_rate_bound(p, speed),
          "phi": phi, "phi_dot": 10.0 * phi}
    wheel = p.lambda_max * speed / p.R_w
    return np.array([by.get(s, wheel if s.startswith("omega_") else p.alpha_max) for s in nmpc.states])


def plan_defect(nmpc: NMPC, x0, W0, u, X_plan, speed, kappa, dt) -> float:
    """The plan's defect: its increments u (N, m) re-simulated from x0 on the same equations by an
    adaptive stiff integrator (CVODES, rtol 1e-10, each sample on its own since the inputs jump at the
    sample ends), against the plan's states at the sample ends X_plan (N+1, n): the largest error of any
    state at any sample end, over that state's scale at the car's limits (:func:`state_scales`)."""
    u, X_plan = np.asarray(u, float), np.asarray(X_plan, float)
    if not (np.isfinite(u).all() and np.isfinite(X_plan).all()):
        return math.nan
    kappa = np.asarray(kappa, float)
    F = _defect_integrator(nmpc, dt, len(kappa))
    W = np.asarray(W0, float) + u @ nmpc.G.T
    q = np.hstack([W, np.full((len(kappa), 1), float(speed)), kappa[:, None]])
    x0 = np.asarray(x0, float)
    try:
        ends = np.vstack([x0, np.asarray(F(x0, q.T), float).T])
    except RuntimeError:                     # CVODES gave up (a plan that leaves the model's domain)
        return math.nan
    if not np.isfinite(ends).all():
        return math.nan
    return float((np.abs(ends - X_plan) / state_scales(nmpc, float(speed))).max())
