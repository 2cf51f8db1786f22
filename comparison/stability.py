"""Closed-loop stability of a scenario's configuration, linearized at its steady trims (``latstab stability``).

Model card
----------
A closed loop of latstab is a discrete map over one sample dt: the plant behind its actuators
(servo, rate limit, dead time's queue), the last command, and whatever the controller carries from
step to step (its estimator's state and the commands on their way; the controller's ``loop_state``
and ``set_loop_state``) go to their values one sample later.  Around a steady trim that map is
smooth (no bound is active, the servo is far from its rate limit), and its Jacobian's eigenvalues
decide: spectral radius below 1, the loop returns to the trim; at or above 1, it leaves it (a
limit cycle on a rate limit, or divergence).

:func:`closed_loop_stability` does this for each steady condition of a scenario
(:func:`steady_conditions`: the straight, and the oval's or curve's turn, at their banks):

1. the reference is a line of that constant curvature and bank (:class:`SteadyLine`); the car
   starts in its trim and the closed loop runs 5 s;
2. the steady state is refined by Newton's method on the map's fixed point;
3. the map is linearized there by central differences in coordinates relative to the line (the
   offset and heading to it; the station along it, and a speed an ideal controller holds, are
   symmetries of the loop and are left out; so are the actuator entries the controller does not
   command, which the loop carries unchanged);
4. the eigenvalues give the spectral radius, and the dominant mode's frequency
   f = |arg lambda| / (2 pi dt) [Hz] and damping zeta = -ln|lambda| / |ln lambda|;
5. the delay margin: the further steering dead time on the plant (the controller not told) at
   which the spectral radius reaches 1, by bisection to 1 ms (up to ``MAX_DELAY``).

This linearizes what runs: the plant's own equations (latstab's, or CommonRoad's), the actuators,
the controller's whole step (its linearization at the measured state, its filter, its dead-time
prediction, its target and the unconstrained or locally active-set MPC law).  It needs a plant whose
pose it can read (latstab's plant and CommonRoad's, behind actuators or not) and a controller that
exposes its loop state (latstab's realtime and CFTOC controllers, or a user's with the two methods).
"""
from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

import vehicle as V
from vehicle.actuators import ActuatedPlant
from vehicle.commonroad_plant import CommonRoadPlant
from vehicle.plant_interface import Start, divergence
from vehicle.problem import decision_map

from .closed_loop import ReferenceGenerator, ask, initial_actuation
from .controllers import make_controller
from .plants import make_plant

#: seconds the closed loop runs from the trim before the steady state is refined
SETTLE = 5.0
#: a spectral radius above this (and below 1) is reported as marginal: such a mode takes over 10 000
#: samples to fall to 1/e
MARGINAL = 1 - 1e-4
#: largest further dead time the delay margin looks at [s]
MAX_DELAY = 0.5
#: relative finite-difference step of the linearization
FD_STEP = 1e-6
#: largest fixed-point residual (any coordinate, its unit) of a steady state the loop is linearized at
NEWTON_TOL = 1e-8
#: the early start of Newton's method: this many samples after the trim (the estimator's memory is full)
EARLY = 4


class SteadyLine:
    """A reference line of constant curvature ``kappa`` [1/m] (0: straight) and bank ``bank`` [rad],
    from the origin heading along x (the interface of :class:`vehicle.track.Oval`)."""

    continuous = True

    def __init__(self, kappa: float, bank: float):
        self.kappa, self._bank = float(kappa), float(bank)

    def curvature(self, s: float) -> float:
        return self.kappa

    def curvatures(self, s: np.ndarray) -> np.ndarray:
        return np.full(np.shape(s), self.kappa)

    def bank(self, s: float) -> float:
        return self._bank

    def banks(self) -> tuple:
        return (self._bank,)

    def pose(self, s: float) -> tuple[float, float, float]:
        """(x, y, heading) of the line at arc length s."""
        k = self.kappa
        if k == 0.0:
            return float(s), 0.0, 0.0
        return math.sin(k * s) / k, (1 - math.cos(k * s)) / k, k * s

    def project(self, x: float, y: float, heading: float, s_hint=None) -> tuple[float, float, float]:
        """(s, e_y left of the line, e_psi) of a pose."""
        k = self.kappa
        if k == 0.0:
            return float(x), float(y), float(heading)
        theta = math.atan2(k * x, 1 - k * y)
        rho = math.hypot(k * x, 1 - k * y)
        e_psi = (heading - theta + math.pi) % (2 * math.pi) - math.pi
        return theta / k, (1 - rho) / k, e_psi


def steady_conditions(sc) -> list[tuple[str, float, float]]:
    """(label, curvature [1/m], bank [rad]) of the steady states a scenario holds: the straight (at the
    run's bank), and the oval's straights and turns at theirs; the EV's yaw-rate request as it is."""
    ref = sc.reference
    if ref["kind"] == "yaw_rate":
        return [("yaw-rate request", 0.0, sc.bank)]
    if ref["kind"] == "oval":
        t = ref["track"]
        out = [("turn", 1.0 / t.radius, t.bank_turn)]
        if t.straight > 0:
            out += [("front straight", 0.0, t.bank_front), ("back straight", 0.0, t.bank_back)]
        seen, unique = set(), []
        for label, k, b in out:
            if (k, b) not in seen:
                seen.add((k, b))
                unique.append((label, k, b))
        return unique
    return [("straight", 0.0, sc.bank)]


@dataclass
class Mode:
    """One eigenvalue of the linearized loop."""

    eigenvalue: complex

    @property
    def magnitude(self) -> float:
        return abs(self.eigenvalue)

    def frequency(self, dt: float) -> float:
        """[Hz] (0 for a real mode)."""
        return abs(np.angle(self.eigenvalue)) / (2 * math.pi * dt)

    @property
    def damping(self) -> float:
        """zeta = -ln|lambda| / |ln lambda| (1 for a real decaying mode, negative when growing)."""
        lam = complex(self.eigenvalue)
        if lam == 0:
            return 1.0
        ln = complex(math.log(abs(lam)), float(np.angle(lam)))
        return -ln.real / abs(ln) if abs(ln) > 0 else 0.0


@dataclass
class ConditionStability:
    """The loop linearized at one steady condition."""

    label: str
    kappa: float
    bank: float
    dt: float
    spectral_radius: float
    dominant: Mode
    modes: list
    delay_margin: float = math.nan
    residual: float = math.nan
    coordinates: int = 0
    e_y: float = math.nan

    @property
    def stable(self) -> bool:
        return self.spectral_radius < 1.0


@dataclass
class StabilityReport:
    """Every steady condition of a scenario's loop."""

    scenario: str
    plant: str
    controller: str
    conditions: list = field(default_factory=list)

    @property
    def stable(self) -> bool:
        return all(c.stable for c in self.conditions)

    @property
    def spectral_radius(self) -> float:
        """The largest over the conditions."""
        return max(c.spectral_radius for c in self.conditions)

    def table(self) -> str:
        head = f"closed-loop stability of {self.scenario}: {self.controller} on {self.plant}"
        rows = [("condition", "kappa 1/m", "bank rad", "spectral radius", "dominant mode", "delay margin",
                 "verdict")]
        for c in self.conditions:
            d = c.dominant
            f = d.frequency(c.dt)
            mode = (f"|l| {d.magnitude:.4f}, {f:.2f} Hz, zeta {d.damping:.3f}" if f > 0
                    else f"|l| {d.magnitude:.4f}, real")
            dm = ("-" if math.isnan(c.delay_margin) else f"> {MAX_DELAY * 1e3:.0f} ms" if math.isinf(c.delay_margin)
                  else f"{c.delay_margin * 1e3:.0f} ms")
            verdict = "UNSTABLE" if not c.stable else "marginal" if c.spectral_radius > MARGINAL else "stable"
            rows.append((c.label, f"{c.kappa:.5g}", f"{c.bank:.4g}", f"{c.spectral_radius:.6f}", mode, dm, verdict))
        widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
        lines = [head] + ["  ".join(r[i].ljust(widths[i]) for i in range(len(r))) for r in rows]
        marginal = [c.label for c in self.conditions if c.stable and c.spectral_radius > MARGINAL]
        if not self.stable:
            lines.append("UNSTABLE: " + ", ".join(c.label for c in self.conditions if not c.stable))
        elif marginal:
            lines.append(f"stable, but marginally at {', '.join(marginal)}: a mode within {1 - MARGINAL:g} of the unit "
                         "circle returns only over hundreds of seconds (latstab stability --modes)")
        else:
            lines.append("stable at every condition")
        return "\n".join(lines)


def _pose_layout(plant):
    """(index of x, y, psi in the plant's state, index of a speed an ideal controller holds or None)."""
    if isinstance(plant, ActuatedPlant):
        return _pose_layout(plant.inner)
    if isinstance(plant, V.Plant):
        names = plant.states
        held = names.index("u") if plant.env.hold_speed else None
        return (names.index("x"), names.index("y"), names.index("psi")), held
    if isinstance(plant, CommonRoadPlant):
        return (0, 1, 4), None
    pose = getattr(plant, "pose_indices", None)
    if pose is None:
        raise ValueError(f"plant {getattr(plant, 'name', type(plant).__name__)!r}: the stability check needs to read "
                         "its pose (latstab's and CommonRoad's plants, or a plant with pose_indices = (ix, iy, ipsi))")
    return tuple(pose), getattr(plant, "held_speed_index", None)


class _Loop:
    """The closed-loop map of one steady condition in coordinates relative to the line."""

    def __init__(self, sc, plant, ctrl, uses_pose: bool):
        self.sc, self.plant, self.uses_pose = sc, plant, uses_pose
        self.ctrl0 = ctrl
        self.refgen = ReferenceGenerator(sc)
        self.names = V.plant_states(sc.vehicle)
        self.pose, self.held = _pose_layout(plant)
        # the actuator entries move only as the controller's decisions do (a tied front steer moves both
        # wheels): each 8-entry block of commands is read at each decision's own actuator and set on all of its
        _, G = decision_map(sc.settings)
        self.lead = np.array([int(np.argmax(G[:, i])) for i in range(G.shape[1])])
        self.moves = [np.flatnonzero(G[:, i]) for i in range(G.shape[1])]
        self.line = sc.reference["track"] if "track" in sc.reference else None

    # the full state: (plant state, last command, controller)
    def step(self, xp, W, ctrl):
        measured = dict(self.plant.measure(xp))
        actuation = measured.pop("actuation", None)
        state = {n: float(measured[n]) for n in self.names}
        self.refgen.s = None
        ref = self.refgen(state)
        x = np.array([state[n] for n in self.names])
        env = V.Environment(bank=ref["bank"], hold_speed=self.sc.hold_speed)
        W2 = np.asarray(ask(ctrl, x, W, ref, actuation).command, float)
        return np.asarray(self.plant.step(xp, W2, self.sc.dt, env), float), W2

    # reduced coordinates
    def layout(self, xp, W, ctrl):
        """Remember the full state's shape and what the reduced coordinates leave out."""
        self.base_xp, self.base_W = np.array(xp, float), np.array(W, float)
        self.base_ctrl = copy.deepcopy(ctrl)
        n = len(xp)
        drop = set(self.pose) | ({self.held} if self.held is not None else set())
        self.blocks = []                                # start of each 8-entry block of actuation in the plant state
        if isinstance(self.plant, ActuatedPlant):        # the actuator positions and the queue
            n_in = n - 8 - 8 * self.plant.n_delay
            self.blocks = [n_in + 8 * b for b in range(1 + self.plant.n_delay)]
            drop |= {at + i for at in self.blocks for i in range(8)}
        self.rest = np.array([i for i in range(n) if i not in drop], dtype=int)
        v = ctrl.loop_state()
        est = getattr(ctrl, "estimator", None) or getattr(getattr(ctrl, "mpc", None), "estimator", None)
        nh = len(getattr(est, "history", ()) or ())
        self.ctrl_blocks = [8 * b for b in range(nh)]   # the estimator's command history comes first
        self.ctrl_rest = np.arange(8 * nh, v.size)

    def _read(self, v, starts) -> list:
        return [v[at + self.lead] for at in starts]

    def _write(self, v, starts, values) -> None:
        for at, vals in zip(starts, values):
            for i, acts in enumerate(self.moves):
                v[at + acts] = vals[i]

    def reduce(self, xp, W, ctrl) -> np.ndarray:
        parts = []
        if self.uses_pose:
            X, Y, psi = (xp[i] for i in self.pose)
            _, e_y, e_psi = self.line.project(X, Y, psi)
            parts.append([e_y, e_psi])
        v = ctrl.loop_state()
        parts += [xp[self.rest], *self._read(xp, self.blocks), W[self.lead], *self._read(v, self.ctrl_blocks),
                  v[self.ctrl_rest]]
        return np.concatenate([np.asarray(p, float) for p in parts])

    def expand(self, z):
        xp = self.base_xp.copy()
        W = self.base_W.copy()
        ctrl = copy.deepcopy(self.base_ctrl)
        at = 0
        if self.uses_pose:
            e_y, e_psi = z[0], z[1]
            at = 2
            X, Y, h = self.line.pose(0.0)           # the line's normal at s = 0 points along +y turned by h
            xp[self.pose[0]], xp[self.pose[1]] = X - math.sin(h) * e_y, Y + math.cos(h) * e_y
            xp[self.pose[2]] = h + e_psi
        m = self.lead.size
        xp[self.rest] = z[at:at + self.rest.size]
        at += self.rest.size
        self._write(xp, self.blocks, [z[at + m * b:at + m * (b + 1)] for b in range(len(self.blocks))])
        at += m * len(self.blocks)
        self._write(W, [0], [z[at:at + m]])
        at += m
        v = ctrl.loop_state()
        self._write(v, self.ctrl_blocks, [z[at + m * b:at + m * (b + 1)] for b in range(len(self.ctrl_blocks))])
        at += m * len(self.ctrl_blocks)
        v[self.ctrl_rest] = z[at:]
        ctrl.set_loop_state(v)
        return xp, W, ctrl

    def F(self, z) -> np.ndarray:
        xp, W, ctrl = self.expand(z)
        xp2, W2 = self.step(xp, W, ctrl)
        return self.reduce(xp2, W2, ctrl)

    def jacobian(self, z) -> np.ndarray:
        n = z.size
        J = np.empty((n, n))
        for i in range(n):
            h = FD_STEP * max(1.0, abs(z[i]))
            zp, zm = z.copy(), z.copy()
            zp[i] += h
            zm[i] -= h
            J[:, i] = (self.F(zp) - self.F(zm)) / (2 * h)
        return J


def _line_scenario(sc, kappa: float, bank: float):
    """The scenario with a steady line of (kappa, bank) as its reference (the EV's yaw request is kept)."""
    if sc.reference["kind"] == "yaw_rate":
        return sc
    return dataclasses.replace(sc, reference={"kind": "oval", "track": SteadyLine(kappa, bank)}, bank=bank)


def _loop_controller(controller, sc):
    ctrl = make_controller(controller, sc) if isinstance(controller, str) else controller
    if not (callable(getattr(ctrl, "loop_state", None)) and callable(getattr(ctrl, "set_loop_state", None))):
        raise ValueError(f"controller {getattr(ctrl, 'name', controller)!r} does not expose what it carries between "
                         "steps (loop_state and set_loop_state): its loop cannot be linearized")
    if getattr(getattr(ctrl, "settings", None), "linearization", "paper") in ("trajectory", "jacobian_trajectory"):
        raise ValueError("the stability check linearizes the paper or jacobian mode; along the previous plan the "
                         "controller carries its whole plan")
    return ctrl


def condition_stability(sc, label: str, kappa: float, bank: float, plant=None, controller="realtime",
                        plant_params=None, delay_margin: bool = True, progress=None) -> ConditionStability:
    """The loop of ``sc`` linearized at one steady condition (see the module card)."""
    scl = _line_scenario(sc, kappa, bank)
    ctrl = _loop_controller(controller, scl)
    plant_obj = make_plant(scl, plant, plant_params)
    uses_pose = scl.reference["kind"] != "yaw_rate"
    loop = _Loop(scl, plant_obj, ctrl, uses_pose)
    # 1. the trim and a settled start
    env = V.Environment(bank=bank, hold_speed=scl.hold_speed)
    start = _start(scl, kappa, bank)
    xp = np.asarray(plant_obj.reset(start, env), float)
    W = initial_actuation(scl) if uses_pose else initial_actuation(sc)
    if start.steer:
        W[1] = W[3] = start.steer
    if progress:
        progress(f"{label}: settling")
    # 2. the steady state: Newton's method on the map's fixed point, from the loop a few samples after the
    # trim (an unstable loop leaves it), else after it has run SETTLE seconds
    starts = []
    for k in range(int(round(SETTLE / scl.dt))):
        try:
            xp, W = loop.step(xp, W, ctrl)
        except ValueError:          # the loop left every state a car can have: it is not near the trim any more
            break
        if divergence(plant_obj.measure(xp)):
            break
        if k == EARLY:
            starts.append((xp.copy(), W.copy(), copy.deepcopy(ctrl)))
    else:
        starts.append((xp, W, ctrl))
    if progress:
        progress(f"{label}: the steady state")
    best = None
    for xs, Ws, cs in reversed(starts):
        loop.layout(xs, Ws, cs)
        z, residual = _newton(loop, loop.reduce(xs, Ws, cs))
        if best is None or residual < best[1]:
            best = (z, residual, (xs, Ws, cs))
        if residual <= NEWTON_TOL:
            break
    if best is None:
        raise ValueError(f"{sc.name}, {label}: the loop leaves the trim within {EARLY} samples (no steady state "
                         "near it): the loop cannot be linearized there")
    z, residual, (xs, Ws, cs) = best
    loop.layout(xs, Ws, cs)
    if residual > NEWTON_TOL:
        raise ValueError(f"{sc.name}, {label}: no steady state found near the trim (the loop map's fixed point "
                         f"residual is {residual:.3g} after Newton's method): the loop cannot be linearized there")
    # 3. the Jacobian there
    if progress:
        progress(f"{label}: linearizing")
    J = loop.jacobian(z)
    lam = np.linalg.eigvals(J)
    order = np.argsort(-np.abs(lam))
    modes = [Mode(complex(lam[i])) for i in order[:8]]
    xp_eq, W_eq, ctrl_eq = loop.expand(z)
    e_y = loop.line.project(*(xp_eq[i] for i in loop.pose))[1] if uses_pose else math.nan
    out = ConditionStability(label=label, kappa=kappa, bank=bank, dt=scl.dt, spectral_radius=float(np.abs(lam).max()),
                             dominant=modes[0], modes=modes, residual=residual, coordinates=z.size, e_y=e_y)
    if delay_margin and out.stable:
        if progress:
            progress(f"{label}: delay margin")
        out.delay_margin = _delay_margin(scl, plant, plant_params, ctrl_eq, xp_eq, W_eq, plant_obj, uses_pose)
    return out


def _newton(loop, z) -> tuple[np.ndarray, float]:
    """(z, |F(z) - z|) after Newton's method on the fixed point, stopped when a step does not help."""
    residual = float(np.abs(loop.F(z) - z).max())
    for _ in range(8):
        if residual <= NEWTON_TOL * 1e-3:
            break
        J = loop.jacobian(z)
        try:
            dz = np.linalg.solve(J - np.eye(z.size), -(loop.F(z) - z))
        except np.linalg.LinAlgError:
            break
        z_new = z + dz
        try:
            r_new = float(np.abs(loop.F(z_new) - z_new).max())
        except ValueError:          # the step left every state a car can have
            break
        if not r_new < residual:
            break
        z, residual = z_new, r_new
    return z, residual


def _start(sc, kappa: float, bank: float) -> Start:
    """The plant's start in the line's trim (VHS), or the scenario's own start (EV)."""
    if sc.vehicle.model != "vhs":
        from .closed_loop import start_condition
        return start_condition(sc)
    from vehicle.trim import trim
    try:
        t = trim(sc.vehicle, V.make_tire(sc.vehicle), sc.speed, bank, kappa)
    except ValueError:
        return Start(speed=sc.speed, omega=sc.omega)
    return Start(speed=sc.speed, v_y=t.v_y, r=t.r, phi=t.phi, psi=t.e_psi, steer=t.steer, omega=sc.omega)


def _delay_margin(scl, plant, plant_params, ctrl_eq, xp_eq, W_eq, plant_obj, uses_pose) -> float:
    """The further plant dead time [s] at which the loop's spectral radius reaches 1 (inf beyond MAX_DELAY)."""
    base = scl.actuators.steer_dead_time
    n_in = len(xp_eq) - (8 + 8 * plant_obj.n_delay if isinstance(plant_obj, ActuatedPlant) else 0)
    positions = xp_eq[n_in:n_in + 8] if isinstance(plant_obj, ActuatedPlant) else W_eq

    def radius(extra: float) -> float:
        act = dataclasses.replace(scl.actuators, steer_dead_time=base + extra)
        sc2 = dataclasses.replace(scl, actuators=act)
        p2 = make_plant(sc2, plant, plant_params)
        if not isinstance(p2, ActuatedPlant):
            p2 = ActuatedPlant(p2, act, sc2.dt)
        x2 = p2.compose(xp_eq[:n_in], positions, W_eq)
        loop = _Loop(sc2, p2, ctrl_eq, uses_pose)
        loop.layout(x2, W_eq, ctrl_eq)
        z = loop.reduce(x2, W_eq, ctrl_eq)
        return float(np.abs(np.linalg.eigvals(loop.jacobian(z))).max())

    lo, hi = 0.0, None
    for extra in (0.01, 0.02, 0.04, 0.08, 0.16, 0.32, MAX_DELAY):
        if radius(extra) >= 1.0:
            hi = extra
            break
        lo = extra
    if hi is None:
        return math.inf
    while hi - lo > 1e-3:
        mid = 0.5 * (lo + hi)
        if radius(mid) >= 1.0:
            hi = mid
        else:
            lo = mid
    return 0.5 * (lo + hi)


def closed_loop_stability(scenario, plant=None, controller="realtime", plant_params=None, delay_margin: bool = True,
                          progress=None) -> StabilityReport:
    """Every steady condition of a scenario's closed loop (see the module card); ``progress(done, total, label)``."""
    todo = steady_conditions(scenario)
    count = [0]

    def tick(stage: str) -> None:
        if progress:
            progress(count[0], 4 * len(todo), stage)
        count[0] += 1
    conds = []
    for label, k, b in todo:
        conds.append(condition_stability(scenario, label, k, b, plant, controller, plant_params, delay_margin, tick))
        count[0] = 4 * len(conds)
    if progress:
        progress(4 * len(todo), 4 * len(todo), "done")
    plant_name = make_plant(_line_scenario(scenario, *steady_conditions(scenario)[0][1:]), plant, plant_params).name
    name = controller if isinstance(controller, str) else getattr(controller, "name", type(controller).__name__)
    return StabilityReport(scenario=scenario.name, plant=plant_name, controller=name, conditions=conds)


#: the controllers whose loop is checked before a run (their law is the realtime QP's)
PREFLIGHT_CONTROLLERS = ("realtime", "realtime-qpoases", "realtime-osqp-only")


def preflight(scenario, controller) -> tuple[float, str] | None:
    """(largest spectral radius, one line) of the scenario's designed loop, on latstab's own plant of the
    scenario's vehicle behind the scenario's actuators, for a realtime controller whose configuration
    has dynamics of its own (offset-free filter, dead time, servo or rate model, or non-ideal actuators);
    None otherwise.  A loop that cannot be linearized says so in the line (radius NaN)."""
    s = scenario.settings
    if controller not in PREFLIGHT_CONTROLLERS or s.linearization in ("trajectory", "jacobian_trajectory"):
        return None
    if not (s.offset_free or s.dead_time or s.steer_time_constant or s.steer_rate_max or not scenario.actuators.ideal):
        return None
    try:
        report = closed_loop_stability(scenario, plant="latstab", controller=controller, delay_margin=False)
    except ValueError as exc:
        return math.nan, f"closed loop not linearized: {' '.join(str(exc).split())}"
    worst = max(report.conditions, key=lambda c: c.spectral_radius)
    d = worst.dominant
    mode = f"{d.frequency(worst.dt):.2f} Hz" if d.frequency(worst.dt) > 0 else "real mode"
    if report.stable:
        return worst.spectral_radius, (f"closed loop linearized on latstab's plant: spectral radius "
                                       f"{worst.spectral_radius:.4f} ({worst.label}, {mode}): stable")
    return worst.spectral_radius, (f"WARNING: the closed loop linearized on latstab's plant is UNSTABLE at the "
                                   f"{worst.label}: spectral radius {worst.spectral_radius:.4f}, {mode}, damping "
                                   f"{d.damping:.3f}; expect it to leave its steady state (latstab stability "
                                   f"{scenario.name})")
