"""Closed loop: controller x nonlinear plant x scenario -> one trajectory DataFrame.

Each step: read the plant's measured state (any plant of the interface in
:mod:`vehicle.plant_interface`; optionally scaled by the scenario's state error, or
with measurement noise), form the reference, ask the controller for a command,
hold it on the plant for dt.  A measured state that is not finite, spins or stalls
ends the run: ``.attrs["status"] = "diverged"`` with the step, never a warning.  The frame is indexed by
time [s] and has one column per plant state, command, slip angle, load,
rollover index, desired yaw rate, path error, constraint margin and solver
figure; ``.attrs`` hold the provenance.
"""
from __future__ import annotations

import math
import platform
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import pandas as pd

import vehicle as V
from vehicle.derived import rear_slip, yaw_rate_bound
from vehicle.geometry import ACTUATORS, WHEELS
from vehicle.plant_interface import Start, divergence

from . import boundary
from .boundary import Boundary, CallFailed
from .controllers import check_controller, make_controller
from .plants import make_plant

BODY = ("v_y", "r", "phi", "phi_dot")


@dataclass(frozen=True)
class LineRef:
    """A straight reference line through (x0, y0) [m] with heading psi [rad]."""

    x0: float
    y0: float
    psi: float

    def errors(self, x: float, y: float, heading: float) -> tuple[float, float]:
        """(e_y [m] left of the line, e_psi [rad])."""
        c, s = math.cos(self.psi), math.sin(self.psi)
        return -(x - self.x0) * s + (y - self.y0) * c, heading - self.psi


#: curvature spacing [1/m] of the trims solved from every start; a trim between two of them
#: continues from the nearer (one start instead of six)
ANCHOR_KAPPA = 1e-3


@lru_cache(maxsize=8192)
def _road_trim(p, tire, speed: float, kappa: float, bank: float):
    """The trim of (speed, curvature, bank), shared by every run in this process (a sweep
    worker runs many); None where the tires cannot hold it.  Off the anchor curvatures it
    continues from the nearest anchor's trim, so it does not depend on which trims came before."""
    from vehicle.trim import trim
    anchor = round(round(kappa / ANCHOR_KAPPA) * ANCHOR_KAPPA, 10)
    near = None if anchor == kappa else _road_trim(p, tire, speed, anchor, bank)
    try:
        t = trim(p, tire, speed, bank, kappa, near=near)
    except ValueError:
        return None
    return t if abs(t.v_y) < 0.3 * speed else None


class ReferenceGenerator:
    """The scenario's reference at each step (paper Section III, MODEL_NOTES 4).

    For the VHS car the path-model reference is the steady-state trim of the
    road (:mod:`vehicle.trim`): on a bank or in a turn the car must crab, and
    the controller is asked only for deviations from that.
    """

    def __init__(self, scenario):
        self.sc = scenario
        self.k_cp = 0
        self.s = None
        self._tire = V.make_tire(scenario.vehicle)
        self._refs: dict = {}          # (kappa, bank) -> (trim reference, its largest slip angle)
        self._grid: dict = {}          # bank -> (first grid index, trim references, which are solved)

    def trim(self, kappa: float, bank: float):
        """Cached trim at (kappa, bank); None where the tires cannot hold it."""
        return _road_trim(self.sc.vehicle, self._tire, self.sc.speed, round(kappa, 10), round(bank, 10))

    #: curvature step [1/m] of the trim table on lines whose curvature varies continuously
    KAPPA_STEP = 1e-5

    def _trim_ref(self, kappa: float, bank: float) -> tuple[np.ndarray, float]:
        if getattr(self.sc.reference.get("track"), "continuous", False):
            # a smooth line has a new curvature at every stage of every step: interpolate
            # between trims on a grid (each solved once) instead of solving ~N trims a step
            i = math.floor(kappa / self.KAPPA_STEP)
            w = kappa / self.KAPPA_STEP - i
            (xa, aa), (xb, ab) = (self._trim_exact(j * self.KAPPA_STEP, bank) for j in (i, i + 1))
            return (1 - w) * xa + w * xb, (1 - w) * aa + w * ab
        return self._trim_exact(kappa, bank)

    def _trim_grid(self, kappa: np.ndarray, bank: float) -> np.ndarray:
        """:meth:`_trim_ref`'s references (N, 6) for a horizon's curvatures on one bank, interpolated
        on the same grid in one pass: the grid's trims are kept as one array per bank, each row
        solved the first time a horizon reaches it."""
        pos = kappa / self.KAPPA_STEP
        i = np.floor(pos)
        w = (pos - i)[:, None]
        i = i.astype(np.int64)
        lo, hi = int(i.min()), int(i.max()) + 1
        start, rows, filled = self._grid.get(bank, (lo, np.zeros((0, 6)), np.zeros(0, bool)))
        if lo < start or hi >= start + len(rows):        # widen the table to cover [lo, hi]
            new_start = min(lo, start)
            size = max(hi, start + len(rows) - 1) - new_start + 1
            r2, f2 = np.zeros((size, 6)), np.zeros(size, bool)
            r2[start - new_start:start - new_start + len(rows)] = rows
            f2[start - new_start:start - new_start + len(rows)] = filled
            start, rows, filled = new_start, r2, f2
        need = np.unique(np.concatenate([i, i + 1])) - start
        for j in need[~filled[need]].tolist():
            rows[j] = self._trim_exact((j + start) * self.KAPPA_STEP, bank)[0]
            filled[j] = True
        self._grid[bank] = (start, rows, filled)
        return (1 - w) * rows[i - start] + w * rows[i + 1 - start]

    def _trim_exact(self, kappa: float, bank: float) -> tuple[np.ndarray, float]:
        key = (kappa, bank)
        hit = self._refs.get(key)
        if hit is None:
            from vehicle.models.vhs import ROLL_SIGN
            from vehicle.trim import trim_reference
            t = self.trim(kappa, bank)
            if t is None:
                hit = np.array([0.0, 0.0, 0.0, self.sc.speed * kappa, 0.0, 0.0]), np.nan
            else:
                hit = trim_reference(t, True, ROLL_SIGN), t.max_abs_alpha
            if len(self._refs) > 100_000:
                self._refs.clear()
            self._refs[key] = hit
        return hit

    def _next_checkpoint(self, x: float):
        """The first checkpoint not yet passed at x (None after the last); advances ``k_cp``."""
        cps = self.sc.reference["checkpoints"]
        while self.k_cp < len(cps) and x >= cps[self.k_cp][0]:
            self.k_cp += 1
        return cps[self.k_cp] if self.k_cp < len(cps) else None

    def __call__(self, state: dict) -> dict:
        sc, p = self.sc, self.sc.vehicle
        u = sc.speed
        ref = sc.reference
        if ref["kind"] == "yaw_rate":
            r_d = V.desired_yaw_rate(p, u, ref["delta_d"])
            x_ref = np.array([0.0, r_d, 0.0, 0.0, *(4 * [u / p.R_w])])
            return {"x_ref": x_ref, "r_d": r_d, "y_ref": 0.0, "psi_ref": 0.0, "e_y": np.nan, "target": None,
                    "bank": sc.bank, "kappa": 0.0, "trim_alpha": 0.0}
        if "track" in ref:          # the oval, or the smooth line through checkpoints
            track, N, dt = ref["track"], sc.settings.N, sc.dt
            s, e_y, e_psi = track.project(state["x"], state["y"], state["psi"], self.s)
            self.s = s
            stages = s + u * dt * np.arange(1, N + 1)
            bank = track.bank(s)
            if hasattr(track, "curvatures") and track.continuous:    # one bank along the line
                kappa = track.curvatures(stages)
                x_ref = self._trim_grid(kappa, bank)
            else:
                kappa = np.array([track.curvature(sk) for sk in stages])
                x_ref = np.array([self._trim_ref(kap, track.bank(sk))[0] for kap, sk in zip(kappa, stages)])
            target = self._next_checkpoint(state["x"]) if ref["kind"] == "checkpoints" else None
            return {"x_ref": x_ref, "r_d": u * track.curvature(s), "y_ref": state["y"] - e_y,
                    "psi_ref": state["psi"] - e_psi, "e_y": e_y, "target": target, "bank": bank,
                    "kappa": kappa, "s": s, "trim_alpha": self._trim_ref(track.curvature(s), bank)[1]}
        cps = ref["checkpoints"]
        self._next_checkpoint(state["x"])
        if self.k_cp < len(cps):
            xa, ya = (0.0, 0.0) if self.k_cp == 0 else cps[self.k_cp - 1]
            xb, yb = cps[self.k_cp]
            line = LineRef(xa, ya, math.atan2(yb - ya, xb - xa))
            target = (xb, yb)
        else:
            xa, ya = cps[-1]
            line, target = LineRef(xa, ya, 0.0), None
        e_y, e_psi = line.errors(state["x"], state["y"], state["psi"])
        tx, ty = target if target else (state["x"] + 100.0, ya)
        delta_d = V.checkpoint_steer(tx - state["x"], ty - state["y"], state["v_y"], u) - state["psi"]
        r_d = V.desired_yaw_rate(p, u, delta_d)
        # model_state reads e_y = y - y_ref and e_psi = psi - psi_ref
        y_ref, psi_ref = state["y"] - e_y, line.psi
        trim_alpha = 0.0
        if sc.settings.path_model:
            x_ref, trim_alpha = self._trim_ref(0.0, sc.bank) if sc.bank else (np.zeros(6), 0.0)
        else:  # the paper's 5-state model: y re-zeroed on the checkpoint, yaw rate toward it
            y_ref = ty
            x_ref = np.array([0.0, 0.0, r_d, 0.0, 0.0])
        return {"x_ref": x_ref, "r_d": r_d, "y_ref": y_ref, "psi_ref": psi_ref, "e_y": e_y, "target": target,
                "bank": sc.bank, "kappa": 0.0, "trim_alpha": trim_alpha}


def _start_trim(scenario):
    """The VHS car starts in the steady state of its line's start (already running a lap on the
    oval, already crabbing across the bank in the overtake), unless ``initial.trim = false``."""
    if scenario.vehicle.model != "vhs" or not scenario.start_trim:
        return None
    track = scenario.reference.get("track")
    bank, kappa = (track.bank(0.0), track.curvature(0.0)) if track is not None else (scenario.bank, 0.0)
    if bank == 0.0 and kappa == 0.0:
        return None
    from vehicle.trim import trim
    try:
        return trim(scenario.vehicle, V.make_tire(scenario.vehicle), scenario.speed, bank, kappa)
    except ValueError:
        return None


def _disturbance_columns(out) -> dict:
    """The offset-free estimate as columns ``disturbance_<name>`` (lateral [m/s^2], yaw and roll [rad/s^2],
    EV wheels [rad/s^2]; vehicle.disturbance)."""
    d = getattr(out, "disturbance", None)
    if d is None:
        return {}
    problem = getattr(out, "problem", None)
    names = getattr(problem, "info", {}).get("disturbance_names") or ("lateral", "yaw", "roll")
    return {f"disturbance_{n}": float(v) for n, v in zip(names, d)}


def start_condition(scenario) -> Start:
    """How the scenario starts (:class:`vehicle.plant_interface.Start`): its speed, initial torques and
    EV wheel speeds, and for the VHS car the trim of its line's start (side-slip, crab angle, roll, steer)."""
    t = _start_trim(scenario)
    trim_vals = {} if t is None else {"v_y": t.v_y, "r": t.r, "phi": t.phi, "psi": t.e_psi, "steer": t.steer}
    return Start(speed=scenario.speed, omega=scenario.omega, torque=tuple(scenario.torque), **trim_vals)


def initial_actuation(scenario) -> np.ndarray:
    """W0 at t = 0 from the scenario's initial torques (and the VHS start trim's steer)."""
    W = np.zeros(8)
    W[0::2] = scenario.torque
    t = _start_trim(scenario)
    if t is not None:
        W[1] = W[3] = t.steer
    return W


def ask(ctrl, x: np.ndarray, W: np.ndarray, ref: dict, actuation=None):
    """One controller step at the measured state x, last command W and the reference of this sample
    (:class:`ReferenceGenerator`); ``actuation``: what the wheels do, where the plant reports it."""
    extra = {} if actuation is None else {"actuation": actuation}
    return ctrl.step(x, W, ref["x_ref"], bank=ref["bank"], kappa=ref["kappa"], y_ref=ref["y_ref"],
                     psi_ref=ref["psi_ref"], **extra)


def _loop(sc, plant_obj, ctrl, steps, noise, seed, progress, guard, pw, cw, rows):
    """The steps of :func:`run_closed_loop` (rows appended to ``rows``): (status, how it ended, last state)."""
    env = V.Environment(bank=sc.bank, hold_speed=sc.hold_speed)
    p = sc.vehicle
    names = V.plant_states(p)
    guard.step = 0
    x_plant = guard.call(pw, "reset", plant_obj.reset, start_condition(sc), env, check=boundary.start_state)
    W = initial_actuation(sc)
    refgen = ReferenceGenerator(sc)
    rng = np.random.default_rng(seed)
    check_measured, check_step = boundary.measured(names), boundary.control_step(p)
    shipped_plant = type(getattr(plant_obj, "inner", plant_obj)).__module__.startswith("vehicle.")
    r_max = yaw_rate_bound(p, sc.speed)
    status, diverged = "completed", {}
    for k in range(steps):
        guard.step = k
        measured = guard.call(pw, "measure", plant_obj.measure, x_plant, check=check_measured)
        actuation = measured.pop("actuation", None)          # an actuated plant's actual positions
        state = {n: measured[n] for n in names}
        why = divergence(state)
        if why and k == 0 and why.startswith("state not finite"):
            raise CallFailed(pw, "measure", f"the start state (after reset) is {why.removeprefix('state ')}", k)
        if why:
            status, diverged = "diverged", {"diverged_at_step": k, "diverged_at_t": k * sc.dt, "diverged_reason": why}
            break
        x = np.array([state[n] for n in names])
        ref = refgen(state)
        seen = x.copy()
        if sc.state_error:     # the model's states 5 % low: path errors and body states alike
            keep = 1.0 - sc.state_error
            for s in BODY:
                seen[names.index(s)] *= keep
            # model_state reads e_y = y - y_ref and e_psi = psi - psi_ref
            for s, r in (("y", "y_ref"), ("psi", "psi_ref")):
                seen[names.index(s)] = ref[r] + keep * (x[names.index(s)] - ref[r])
        if noise:
            for s, sd in noise.items():
                seen[names.index(s)] += sd * rng.normal()
        if ref["bank"] != env.bank:      # the oval's bank changes along the track
            env = V.Environment(bank=ref["bank"], hold_speed=sc.hold_speed)
        out = guard.call(cw, "step", ask, ctrl, seen, W, ref, actuation, check=check_step)
        W = out.command
        # (the plant gets copies of the command: one that writes into it must not change what is logged
        # or what the controller sees as the command applied)
        diag = guard.call(pw, "report", plant_obj.report, x_plant, W.copy(), env, check=boundary.report)
        row = {"t": k * sc.dt, **state}
        row.update(dict(zip(ACTUATORS, W)))
        if actuation is not None:          # what the actuators do (behind lag, rate limit, dead time)
            row.update({f"applied_{a}": float(v) for a, v in zip(ACTUATORS, actuation)})
        for w in WHEELS:
            for q in ("alpha", "F_z", "F_y") + (("sigma",) if p.model == "general_ev" else ()):
                row[f"{q}_{w}"] = float(diag.get(f"{q}_{w}", np.nan))
        ri = float(diag.get("RI", np.nan))
        ra = rear_slip(p, state["u"], state["v_y"], state["r"])
        row.update({"RI": ri, "r_d": ref["r_d"], "e_y": ref["e_y"], "rear_slip": ra, "bank": ref["bank"],
                    "trim_alpha": ref["trim_alpha"], "s": ref.get("s", np.nan),
                    "margin_rear_slip": p.alpha_max - abs(ra), "margin_yaw_rate": r_max - abs(state["r"]),
                    "margin_RI": p.RI_max - abs(ri), "solve_time": out.solve_time, "step_time": out.step_time,
                    "iterations": out.iterations, "status": out.status, "flags": ",".join(out.flags),
                    "phase": getattr(out, "phase", ""),
                    **_disturbance_columns(out),
                    **({"plan_defect": float(out.defect)}
                       if not math.isnan(float(getattr(out, "defect", math.nan))) else {}),
                    **({"plan_grid": str(out.plan_grid)} if getattr(out, "plan_grid", "") else {}),
                    "cost": out.cost})
        rows.append(row)
        try:
            x_plant = guard.call(pw, "step", plant_obj.step, x_plant, W.copy(), sc.dt, env, check=boundary.plant_state)
        except CallFailed as exc:
            if not (shipped_plant and isinstance(exc.original, (ValueError, ArithmeticError))):
                raise
            # latstab's and CommonRoad's plants refuse a state their integration cannot continue
            status = "diverged"
            diverged = {"diverged_at_step": k + 1, "diverged_at_t": (k + 1) * sc.dt,
                        "diverged_reason": f"plant step failed: {exc.original}"}
            break
        if progress:
            progress(k + 1, steps, f"{sc.name} {getattr(ctrl, 'name', '')}")
    return status, diverged, x_plant


def _plant_label(sc, plant, obj) -> str:
    """How messages name the plant: its kind or ``module:attr`` as given, else its name."""
    if isinstance(plant, str):
        return f"plant {plant!r}"
    if isinstance(plant, dict):
        return f"plant {plant.get('kind')!r}"
    if plant is None:
        return f"plant {sc.plant.get('kind')!r}"
    inner = getattr(obj, "inner", obj)
    return f"plant {getattr(inner, 'name', type(inner).__name__)!r}"


def run_closed_loop(scenario, controller="realtime", steps: int | None = None, noise: dict | None = None,
                    plant_params=None, seed: int = 0, progress=None, plant=None, call_timeout: float | None = None,
                    on_stuck=None) -> pd.DataFrame:
    """Simulate a scenario in closed loop.

    Parameters
    ----------
    scenario : Scenario
        From :func:`vehicle.scenarios.load_scenario`.
    controller : str or object
        A name of ``CONTROLLERS``, a user's ``module:attr``, or an object with the controller
        interface (:mod:`comparison.controllers`).
    steps : int, optional
        Override the scenario's step count.
    noise : dict, optional
        Measurement noise standard deviations by plant state name (seeded).
    plant_params : VehicleParams, optional
        Plant vehicle differing from the controller's (model error; latstab plant).
    progress : callable, optional
        ``progress(done, total, label)``.
    plant : str, dict or object, optional
        The plant: a kind (``latstab``, ``commonroad-mb``, ...), a user's ``module:attr``, or an
        object with the plant interface; default the scenario's ``[plant]``.

    call_timeout : float, optional
        The time limit of each call into the plant or the controller [s] (default
        :data:`comparison.boundary.DEFAULT_TIMEOUT`).
    on_stuck : callable, optional
        See :class:`comparison.boundary.Boundary` (a sweep worker's last resort).

    Returns
    -------
    DataFrame
        Indexed by time [s]; see the module card.  ``.attrs["status"]`` is ``completed``,
        ``diverged`` (then ``diverged_at_step``, ``diverged_at_t`` and ``diverged_reason``: the
        run ends at the first step whose measured state is not finite, spins or stalls) or
        ``error`` (then ``error_at_step``, ``error_reason``, one line naming the plug-in, and
        ``error_traceback``): a plant or controller call raised, ran past ``call_timeout`` or
        returned something wrong (:mod:`comparison.boundary`).  The rows before it are kept.

    Errors in the scenario, the plant's or controller's construction or their combination are
    raised (ValueError, one line) before the first step.
    """
    sc = scenario
    pp = plant_params or sc.vehicle
    with Boundary(call_timeout, on_stuck) as guard:
        plant_obj = make_plant(sc, plant, plant_params, boundary=guard)
        ctrl = make_controller(controller, sc, boundary=guard) if isinstance(controller, str) else controller
        if not isinstance(controller, str):
            check_controller(ctrl, "controller")
        steps = steps or sc.steps
        if not (isinstance(steps, (int, np.integer)) and steps >= 1):
            raise ValueError(f"steps must be a positive integer, got {steps!r}")
        pw = _plant_label(sc, plant, plant_obj)
        cw = f"controller {controller if isinstance(controller, str) else getattr(ctrl, 'name', type(ctrl).__name__)!r}"
        rows, status, ended, x_plant = [], "completed", {}, None
        try:
            status, ended, x_plant = _loop(sc, plant_obj, ctrl, steps, noise, seed, progress, guard, pw, cw, rows)
        except CallFailed as exc:
            status = "error"
            ended = {"error_at_step": exc.step, "error_reason": exc.line(), "error_traceback": exc.traceback_text}
    p = sc.vehicle
    names = V.plant_states(p)
    if not rows and status == "diverged":
        raise ValueError(f"{sc.name}: the start state already diverges ({ended.get('diverged_reason')})")
    df = pd.DataFrame(rows).set_index("t") if rows else pd.DataFrame(index=pd.Index([], name="t", dtype=float))
    # where the last command leaves the car (the overtake's last checkpoint is passed there)
    final = None
    if status == "completed":
        guard.step = steps
        with guard:
            try:
                last = guard.call(pw, "measure", plant_obj.measure, x_plant, check=boundary.measured(names))
                final = {"t": steps * sc.dt, **{n: float(last[n]) for n in names}}
            except CallFailed as exc:
                status = "error"
                ended = {"error_at_step": steps, "error_reason": exc.line(), "error_traceback": exc.traceback_text}
    df.attrs.update({"final_state": final, "status": status, **ended, "plant": getattr(plant_obj, "name", pw),
                     "scenario": sc.name, "controller": getattr(ctrl, "name", str(controller)),
                     "vehicle": p.name, "plant_vehicle": pp.name, "plant_tire": sc.plant_tire or pp.tire_model,
                     "versions": _versions()})
    return df


def end_line(df: pd.DataFrame) -> str:
    """How a run ended when it did not complete, in one line ("" when it completed)."""
    a = df.attrs
    if a.get("status") == "diverged":
        return (f"DIVERGED at t = {a['diverged_at_t']:.2f} s (step {a['diverged_at_step']}): "
                f"{a['diverged_reason']}")
    if a.get("status") == "error":
        return f"RUN ENDED: {a['error_reason']}"
    return ""


def write_error_log(trajs: dict, path) -> "Path | None":
    """The tracebacks of runs that ended in an error (``{label: trajectory}``), into ``path``; None
    (and nothing written) when none did."""
    from pathlib import Path
    failed = {k: df for k, df in trajs.items() if df.attrs.get("status") == "error"}
    if not failed:
        return None
    path = Path(path)
    with open(path, "w") as f:
        for label, df in failed.items():
            f.write(f"# {df.attrs.get('scenario')}, {label}: {df.attrs['error_reason']}\n")
            f.write((df.attrs.get("error_traceback") or "(no traceback: the plug-in returned a wrong value)\n"))
            f.write("\n")
    return path


@lru_cache(maxsize=1)
def _versions() -> dict:
    """The versions a trajectory's provenance records, read from the installed distributions (importing
    Pyomo to ask it costs a realtime-only sweep worker a second)."""
    from importlib.metadata import version
    return {"python": platform.python_version(), "numpy": np.__version__,
            **{name: version(name) for name in ("osqp", "casadi", "pyomo")}}
