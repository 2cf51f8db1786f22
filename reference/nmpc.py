"""Nonlinear MPC: the plant's own equations as Pyomo expressions, RK4-transcribed.

Model card
----------
States: the plant's lateral, yaw, roll (ISO sign) and, for the EV, wheel-spin
states, plus for the VHS car the path errors e_y [m], e_psi [rad] with
    e_y_dot = u sin(e_psi) + v_y cos(e_psi),
    e_psi_dot = r - kappa (u cos(e_psi) - v_y sin(e_psi)) / (1 - kappa e_y),
which is the plant's pose kinematics about a reference line of curvature
kappa.  With a servo model (``steer_time_constant``) each steer decision has a
servo state, the angle the plant's steer sees: delta_dot = (W0 + u - delta)/tau.  Body and wheel derivatives come from :func:`vehicle.plant.plant_rhs`
evaluated with the Pyomo math-ops namespace :data:`PYOMO`: nonlinear tire
forces (the vehicle's tire law), steering geometry, load transfer, gravity on
the bank.  One RK4 step (``substeps`` of them per sample) links x_k to x_{k+1}.

Cost and constraints are those of the :class:`vehicle.problem.MPCProblem`
(same weights, references, input bounds and exact-penalty slacks), stated on
the nonlinear quantities: the rear-axle slip angle atan((-v_y + l_r r)/u),
the yaw rate, the rollover index, the wheel speeds.
"""
from __future__ import annotations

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
from .ipopt_bridge import IpoptSession

PYOMO = MathOps(
    name="pyomo", sin=pyo.sin, cos=pyo.cos, tan=pyo.tan, atan=pyo.atan, sqrt=pyo.sqrt,
    if_else=lambda cond, a, b: pyo.Expr_if(IF=cond, THEN=a, ELSE=b),
)


def nmpc_states(p) -> tuple:
    """The NMPC's state names for a vehicle."""
    body = ("v_y", "r", "phi", "phi_dot")
    if p.model == "general_ev":
        return body + tuple(f"omega_{w}" for w in WHEELS)
    return ("e_y", "e_psi") + body


class NMPC:
    """Persistent nonlinear MPC solved by Ipopt.

    Parameters
    ----------
    params : VehicleParams
        Controller's vehicle.
    settings : MPCSettings
        Horizon, sample time, actuators, constraints (weights and bounds come
        with each problem).
    tire : tire law, optional
        Default: the vehicle file's.
    bank : float
        Road bank [rad] (the model is rebuilt if a problem has another).
    substeps : int, optional
        RK4 steps per sample.  Default: 2, or for the EV enough that h times
        the wheel-spin pole C_sigma R_w^2 / (I_w u) stays below 2 (RK4 is
        unstable past 2.8; at 80 km/h and dt = 0.1 s that is 26 substeps).
    options : dict, optional
        Ipopt options.
    route : str, optional
        How Ipopt is reached (:data:`reference.ipopt_bridge.ROUTES`; default the bridge's).
    """

    def __init__(self, params, settings, tire=None, bank: float = 0.0, substeps: int | None = None,
                 options: dict | None = None, warm_start: bool = True, speed: float | None = None,
                 route: str | None = None):
        self.route = route          # the Ipopt route (reference.ipopt_bridge.ROUTES; None: the default)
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
        self.tire = tire or make_tire(params)
        self.substeps, self.options, self.warm_start = int(substeps), options, warm_start
        self.decisions, self.G = decision_map(settings)
        # with a servo model: one servo state per steer decision (vehicle.models.servo)
        self._servo = [(f"servo_{d}", l) for l, d in enumerate(self.decisions) if d.startswith("steer")] \
            if settings.steer_time_constant else []
        self.states = nmpc_states(params) + tuple(name for name, _ in self._servo)
        self._bank = None
        self.model = self.session = None
        self._build(bank)

    # ------------------------------------------------------------------ model
    def _rhs(self, M, xs: dict, W: list, k: int) -> dict:
        p = self.p
        state = {"x": 0.0, "y": 0.0, "psi": 0.0, "u": M.speed, **xs}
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
        d = plant_rhs(state, inputs, p, self.tire, Environment(bank=self._bank, hold_speed=True), PYOMO)
        out = {s: d[s] for s in self.states if s not in ("e_y", "e_psi") and s not in servo}
        out.update(servo)
        if "e_y" in xs:
            e_y, e_psi, v, u, kap = xs["e_y"], xs["e_psi"], xs["v_y"], M.speed, M.kappa[k]
            out["e_y"] = u * pyo.sin(e_psi) + v * pyo.cos(e_psi)
            out["e_psi"] = xs["r"] - kap * (u * pyo.cos(e_psi) - v * pyo.sin(e_psi)) / (1 - kap * e_y)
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

    def _build(self, bank: float) -> None:
        s, p = self.settings, self.p
        self._bank = float(bank)
        N, h = s.N, s.dt / self.substeps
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
        M.x = pyo.Var(range(N + 1), range(len(S)), initialize=0.0)
        M.u = pyo.Var(range(N), range(m), initialize=0.0)
        M.s = pyo.Var(range(N), range(c), initialize=0.0, bounds=(0.0, None))
        M.initial = pyo.Constraint(range(len(S)), rule=lambda M, i: M.x[0, i] - M.x0[i] == 0)
        G = self.G
        M.dynamics = pyo.ConstraintList()
        M.h_high = pyo.ConstraintList()
        M.h_low = pyo.ConstraintList()
        M.u_low = pyo.ConstraintList()
        M.u_high = pyo.ConstraintList()
        terms = []
        for k in range(N):
            W = [M.W0[a] + sum(G[a, l] * M.u[k, l] for l in range(m) if G[a, l]) for a in range(8)]
            xs = {name: M.x[k, i] for i, name in enumerate(S)}
            for _ in range(self.substeps):
                k1 = self._rhs(M, xs, W, k)
                k2 = self._rhs(M, {q: xs[q] + 0.5 * h * k1[q] for q in S}, W, k)
                k3 = self._rhs(M, {q: xs[q] + 0.5 * h * k2[q] for q in S}, W, k)
                k4 = self._rhs(M, {q: xs[q] + h * k3[q] for q in S}, W, k)
                xs = {q: xs[q] + h / 6 * (k1[q] + 2 * k2[q] + 2 * k3[q] + k4[q]) for q in S}
            for i, q in enumerate(S):
                M.dynamics.add(M.x[k + 1, i] - xs[q] == 0)
            nxt = {name: M.x[k + 1, i] for i, name in enumerate(S)}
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
        self.session = IpoptSession(M, self.options, self.warm_start, route=self.route)
        self._fresh = True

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

    def solve(self, problem, plant_x: np.ndarray, y_ref: float = 0.0, psi_ref: float = 0.0,
              x_start: np.ndarray | None = None) -> ReferenceSolution:
        """Solve the nonlinear MPC from a plant state with ``problem``'s cost, references and bounds
        (``x_start``: the plant state to start from instead, e.g. predicted over a dead time; the servo
        angles are the problem's first state's).  With the rate-aware form the returned ``u`` are the
        problem's decisions (rates), like the CFTOC's."""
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
        M = self.model
        start = None
        if self._fresh or not self.warm_start:
            start = self._cold_start(x0)
            self._fresh = False
        res = self.session.solve(x0=start, p=pvec)
        sol = dict(zip((id(v) for v in self.session.compiled.variables), res.x))
        N, m, c = problem.N, len(self.decisions), self._nc
        u = np.array([[sol[id(M.u[k, l])] for l in range(m)] for k in range(N)])
        x = np.array([[sol[id(M.x[k, i])] for i in range(len(self.states))] for k in range(N + 1)])
        s = np.array([[sol[id(M.s[k, ci])] for ci in range(c)] for k in range(N)]).reshape(N, c)
        rate = problem.info.get("rate")
        if rate:
            u = problem.decisions_of(u)
        return ReferenceSolution(u=u, x=x, slack=np.maximum(s, 0.0), cost=res.objective, status=res.status,
                                 message=res.message, iterations=res.iterations, solve_time=res.solve_time,
                                 states=self.states)

    def _cold_start(self, x0: np.ndarray) -> np.ndarray:
        """Start point: every stage at x0, no input increments, no slack."""
        M = self.model
        vals = []
        for v in self.session.compiled.variables:
            idx = v.index()
            if v.parent_component() is M.x:
                vals.append(x0[idx[1]])
            else:
                vals.append(0.0)
        return np.array(vals)
