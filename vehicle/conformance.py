"""Does a plant keep the plant interface's conventions?  (``latstab plant-check``)

Model card
----------
:func:`plant_conformance` drives any plant of :mod:`vehicle.plant_interface` open loop through
manoeuvres of its own, at a speed below the vehicle's critical speed, and judges the plant's
reported outputs against each other and against the vehicle file that is meant to describe it.
Nothing of the plant's insides is read: a plant wrapping CarSim, an FMU or a user's own code is
checked like latstab's.

Manoeuvres (sampled every ``dt`` = 10 ms, the command held between samples): straight running
(1.5 s); a front-steer step (ramped over 0.1 s) to the angle that gives about 0.3 g on the linear
single-track model, held 5 s (the steady left turn is its last 1.5 s); the mirror step to the right
turn, held 5 s; a 1 Hz sine steer of the same amplitude for 3 s; and, where the plant has wheel
speeds and takes wheel torques, after 1.5 s straight, a drive-torque step (0.3 s) on each wheel in turn.  Then the plant is reset
and the sine run again (reproducibility).

Each check is computed from the plant's own outputs, states a tolerance, and is one of ``pass``,
``FAIL``, ``n/a`` (the plant has no such output: no roll, no RI, one load per axle) or ``not
judged`` (it reads an output a failed check found wrong).  The velocities the checks compare with
are taken from the positions and heading themselves: (u_k, v_k) = R(-psi) d(x, y)/dt and
r_k = dpsi/dt (central differences), so that one wrong output fails one check:

* ``heading``: psi is the direction of travel of (x, y) within the side-slip (angles in rad);
* ``position kinematics``: (x, y) moves as R(psi) (u, v_y): a v_y delayed, of another point (the
  rolling body), or of the wrong sign fails here;
* ``yaw rate``: psi moves as r (r in rad/s);
* ``roll rate``: phi moves as phi_dot;
* ``straight running``: no yaw, side-slip or roll without a steer;
* ``roll sign``: a left turn rolls the body positive (right side down), by about the steady roll of the
  vehicle file's roll stiffness;
* ``RI``: of the turn's sign (right wheels loaded in a left turn), of about the steady load transfer's
  size, 2 a_y h_cg / (g t);
* ``wheel order``: in each turn the outer wheels carry more load (and turn faster, where wheel speeds
  differ); a drive torque on wheel i spins up wheel i, with a positive slip ratio;
* ``wheel speeds``: where the plant has them, rolling at u / R_w in straight running (rad/s);
* ``loads``: the normal loads sum to m g on the flat road, the front axle carrying m g l_r / l;
* ``slip angles``: the reported alpha_i equal delta_i - atan((v + a_i r)/(u - s_i r)) of the
  kinematic v, r, the applied steer (``actuation`` where the plant reports it) and the vehicle's
  geometry, on the steady turns (and throughout where the applied steer is known);
* ``lateral forces``: each F_y_i of the sign of its kinematic slip angle, and together m u r on the
  steady turns;
* ``steady yaw gain``: r / delta on the steady turns within a band of the linear single-track
  model's u / (l + K u^2) (understeer gradient K from the vehicle file's axle stiffness), left and
  right alike;
* ``reproducible``: reset and the same commands give the same states.

``latstab plant-check PLANT [--vehicle V] [--speed U]`` prints one line per check and exits 1
naming every failed one.  A user's pytest can call :func:`plant_conformance` and
:meth:`ConformanceReport.assert_ok`.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .geometry import ACTUATORS, WHEELS, lateral_offsets, longitudinal_offsets
from .params import GRAVITY, VehicleParams
from .plant_interface import MEASURED, Start, actuated, check_plant

#: sample time of the manoeuvres [s]
DT = 0.01
#: lateral acceleration the steady turns aim at on the linear model [m/s^2] (0.3 g: linear tires)
TURN_ACCELERATION = 0.3 * GRAVITY
#: default speed [m/s], lowered to 70 % of an oversteering vehicle's critical speed
DEFAULT_SPEED = 20.0

# tolerances, each with its reason
#: heading against the course of (x, y) [rad]: the manoeuvres' side-slip stays below 0.05 rad
TOL_HEADING = 0.15
#: position kinematics [m/s]: a trapezoid over 10 ms of smooth motion is exact to about 1e-4 m/s
TOL_POSITION = 0.01
#: yaw rate and roll rate kinematics [rad/s]
TOL_RATE = 2e-3
#: straight running: yaw rate [rad/s], side-slip velocity [m/s], roll [rad] (a multi-body model keeps
#: a small limit cycle of its own: v_y about 0.03 m/s, roll rate 0.03 rad/s)
TOL_STRAIGHT = (0.01, 0.08, 0.01)
#: band of a steady value against its estimate from the vehicle file (roll, RI) [ratio]
BAND_STEADY = (0.5, 2.0)
#: band of the steady yaw gain against the linear single-track model's [ratio]
BAND_YAW_GAIN = (0.75, 1.33)
#: loads' sum against m g [relative]
TOL_LOADS = 0.02
#: slip angles [rad], or this share of the largest slip angle if larger (compliance, camber)
TOL_SLIP = (2.5e-3, 0.05)
#: wheel speeds in straight running against u / R_w [relative] (a rolling tire's radius differs little)
TOL_WHEEL_SPEED = 0.03
#: lateral forces' sum against m u r [relative]
TOL_FORCE = 0.08
#: reproducibility: largest state difference relative to the state's scale
TOL_REPEAT = 1e-9


@dataclass(frozen=True)
class Check:
    """One judged convention: ``status`` is ``pass``, ``FAIL``, ``n/a`` or ``not judged``."""

    name: str
    status: str
    value: float
    tolerance: str
    unit: str
    what: str
    detail: str = ""

    @property
    def failed(self) -> bool:
        return self.status == "FAIL"


@dataclass
class ConformanceReport:
    """The checks of one plant, with what was driven."""

    plant: str
    vehicle: str
    speed: float
    steer: float
    checks: list = field(default_factory=list)
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        """No check failed."""
        return not self.failed()

    def failed(self) -> list:
        """The names of the failed checks."""
        return [c.name for c in self.checks if c.failed]

    def check(self, name: str) -> Check:
        """One check by name."""
        return next(c for c in self.checks if c.name == name)

    def table(self) -> str:
        """One line per check: name, status, measured value, tolerance, what it judges."""
        head = (f"plant-check of {self.plant!r} as vehicle {self.vehicle!r} at {self.speed:g} m/s "
                f"(steer {self.steer:.4f} rad, {self.seconds:.1f} s)")
        rows = [("check", "status", "measured", "tolerance", "what")]
        for c in self.checks:
            val = "-" if c.value is None or not math.isfinite(c.value) else f"{c.value:.4g} {c.unit}".strip()
            rows.append((c.name, c.status, val, c.tolerance, c.what + (f" ({c.detail})" if c.detail else "")))
        widths = [max(len(r[i]) for r in rows) for i in range(4)]
        lines = [head] + ["  ".join(r[i].ljust(widths[i]) for i in range(4)) + "  " + r[4] for r in rows]
        bad = self.failed()
        lines.append("all checks pass" if not bad else f"FAILED: {', '.join(bad)}")
        return "\n".join(lines)

    def assert_ok(self) -> None:
        """Raise AssertionError with the table when a check failed (for a user's pytest)."""
        if not self.ok:
            raise AssertionError(self.table())


def critical_speed(p: VehicleParams) -> float:
    """The linear single-track model's critical speed [m/s] (inf when it understeers)."""
    K = understeer_gradient(p)
    return math.sqrt(-p.wheelbase / K) if K < 0 else math.inf


def understeer_gradient(p: VehicleParams) -> float:
    """K [rad/(m/s^2)] of r = u delta / (l + K u^2), from the axle stiffnesses."""
    cf, cr = _axle_stiffness(p)
    l = p.wheelbase
    return p.m * (p.l_r / (l * cf) - p.l_f / (l * cr))


def _axle_stiffness(p: VehicleParams) -> tuple[float, float]:
    c = p.cornering_stiffness
    return (2 * c, 2 * c) if isinstance(c, float) else (2 * c[0], 2 * c[2])


def default_speed(p: VehicleParams) -> float:
    """The check's speed [m/s]: 20 m/s, or 70 % of an oversteering vehicle's critical speed."""
    return min(DEFAULT_SPEED, 0.7 * critical_speed(p))


# --- the manoeuvres --------------------------------------------------------------------------------

def _steer_command(delta: float) -> np.ndarray:
    W = np.zeros(8)
    W[ACTUATORS.index("steer_fl")] = W[ACTUATORS.index("steer_fr")] = delta
    return W


def _schedule(delta: float, wheels: bool, torque: float) -> tuple[list, dict]:
    """The commands of the main run, one per sample, and the sample ranges of its parts."""
    cmds, parts = [], {}

    def add(name, n, f):
        start = len(cmds)
        cmds.extend(f(k) for k in range(n))
        parts[name] = (start, len(cmds))
    add("straight", 150, lambda k: _steer_command(0.0))
    add("left", 500, lambda k: _steer_command(delta * min(1.0, (k + 1) / 10)))
    add("right", 500, lambda k: _steer_command(delta * (1 - 2 * min(1.0, (k + 1) / 10))))
    add("recentre", 100, lambda k: _steer_command(-delta * max(0.0, 1 - (k + 1) / 10)))
    add("sine", 300, lambda k: _steer_command(delta * math.sin(2 * math.pi * (k + 1) * DT)))
    if wheels:
        add("settle", 150, lambda k: _steer_command(0.0))
        for i, w in enumerate(WHEELS):
            def tq(k, i=i):
                W = np.zeros(8)
                W[2 * i] = torque if k < 30 else 0.0
                return W
            add(f"torque_{w}", 60, tq)
    return cmds, parts


def _run(plant, start: Start, env, cmds) -> dict:
    """Drive the plant through ``cmds`` from its reset: the outputs at each sample (before the
    sample's command) and the states."""
    x = np.asarray(plant.reset(start, env), float)
    meas, reps, states, applied = [], [], [], []
    for W in cmds:
        m = dict(plant.measure(x))
        act = m.pop("actuation", None)
        applied.append(np.asarray(act, float) if act is not None else W)
        meas.append(m)
        reps.append(dict(plant.report(x, W, env)))
        states.append(x.copy())
        x = np.asarray(plant.step(x, W, DT, env), float)
    m = dict(plant.measure(x))
    m.pop("actuation", None)
    meas.append(m)
    states.append(x.copy())
    keys = set(meas[0]) | {k for r in reps for k in r}
    out = {k: np.array([float(d.get(k, np.nan)) for d in meas]) for k in set(meas[0])}
    out.update({f"report.{k}": np.array([float(r.get(k, np.nan)) for r in reps] + [np.nan]) for k in keys - set(meas[0])
                if any(k in r for r in reps)})
    out["applied_steer"] = np.array([a[1::2] for a in applied] + [applied[-1][1::2]])
    out["commanded_steer"] = np.array([c[1::2] for c in cmds] + [cmds[-1][1::2]])
    out["states"] = np.array(states)
    return out


def plant_conformance(plant, vehicle: VehicleParams, speed: float | None = None, env=None) -> ConformanceReport:
    """Run the manoeuvres on ``plant`` (an object of the plant interface) and judge its conventions
    against ``vehicle`` (the latstab vehicle file meant to describe it); see the module card.

    Parameters
    ----------
    plant : plant
        Any object with ``reset, step, measure, report`` (:mod:`vehicle.plant_interface`).
    vehicle : VehicleParams
        The vehicle the plant is said to be (geometry, masses, stiffness, roll stiffness).
    speed : float, optional
        Speed [m/s] of the manoeuvres (the plant must hold it; default :func:`default_speed`).
    env : Environment, optional
        Handed to the plant (default: a flat road, speed held).
    """
    from .plant import Environment
    check_plant(plant)
    t0 = time.perf_counter()
    p = vehicle
    u = default_speed(p) if speed is None else float(speed)
    if not (1.0 <= u <= 100.0):
        raise ValueError(f"speed must be in [1, 100] m/s, got {u!r}")
    if "steer_fl" not in actuated(plant):
        raise ValueError(f"plant {getattr(plant, 'name', '')!r} takes no front steer: the check steers it")
    env = env or Environment(bank=0.0, hold_speed=True)
    K = understeer_gradient(p)
    delta = min(TURN_ACCELERATION * (p.wheelbase + K * u * u) / (u * u), 0.5 * p.delta_max)
    probe = dict(plant.measure(plant.reset(Start(speed=u), env)))
    wheels = all(f"omega_{w}" in probe for w in WHEELS) and all(f"torque_{w}" in actuated(plant) for w in WHEELS)
    torque = 0.1 * p.m * GRAVITY / 4 * p.R_w          # a tenth of the wheel's load as drive force
    cmds, parts = _schedule(delta, wheels, torque)
    run = _run(plant, Start(speed=u), env, cmds)
    run["reports_actuation"] = "actuation" in probe
    sine = parts["sine"]
    repeat = _run(plant, Start(speed=u), env, cmds[:sine[1]])["states"]
    checks = _judge(p, u, delta, run, parts, repeat, torque if wheels else None)
    name = getattr(plant, "name", type(plant).__name__)
    return ConformanceReport(plant=str(name), vehicle=p.name, speed=u, steer=delta, checks=checks,
                             seconds=time.perf_counter() - t0)


# --- the checks ------------------------------------------------------------------------------------

def _wrap(a):
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


def _steady(parts, name, seconds: float = 1.5):
    a, b = parts[name]
    return slice(b - int(round(seconds / DT)), b)


def _judge(p, u, delta, run, parts, repeat, torque) -> list:
    checks = []
    have = lambda k: k in run and np.isfinite(run[k]).any()   # noqa: E731
    missing = [k for k in MEASURED if not have(k)]
    if missing:
        return [Check("outputs", "FAIL", math.nan, "all present", "", "measure() gives x, y, psi, u, v_y, r, phi, "
                      "phi_dot", f"missing or never finite: {', '.join(missing)}")]
    X, Y, psi = run["x"], run["y"], run["psi"]
    n = len(X)
    # course of (x, y): central differences inside, one-sided at the ends
    vx, vy = np.gradient(X, DT), np.gradient(Y, DT)
    course = np.arctan2(vy, vx)
    moving = np.hypot(vx, vy) > 1.0
    # 1. heading
    dev = np.abs(_wrap(course - psi))[moving]
    h_val = float(dev.max()) if dev.size else math.nan
    heading_ok = dev.size > 0 and h_val <= TOL_HEADING
    checks.append(Check("heading", "pass" if heading_ok else "FAIL", h_val, f"<= {TOL_HEADING} rad", "rad",
                        "psi is the direction the car moves in, within the side-slip (an angle in rad, not deg)",
                        "" if heading_ok else _worst(dev, "sample")))
    psi_u = np.unwrap(psi)
    u_kin = np.cos(psi_u) * vx + np.sin(psi_u) * vy
    v_kin = -np.sin(psi_u) * vx + np.cos(psi_u) * vy
    r_kin = np.gradient(psi_u, DT)
    nj = "not judged"

    def dependent(name, unit, tol, what, fn):
        if not heading_ok:
            checks.append(Check(name, nj, math.nan, tol, unit, what, "reads psi, which failed 'heading'"))
            return
        checks.append(fn())
    # 2. position kinematics (trapezoid over each sample)
    def position():
        c, s = np.cos(psi_u), np.sin(psi_u)
        wx = c * run["u"] - s * run["v_y"]
        wy = s * run["u"] + c * run["v_y"]
        ex = np.diff(X) / DT - 0.5 * (wx[1:] + wx[:-1])
        ey = np.diff(Y) / DT - 0.5 * (wy[1:] + wy[:-1])
        # in the body frame: the longitudinal and lateral parts
        cm, sm = np.cos(psi_u[:-1]), np.sin(psi_u[:-1])
        lon, lat = cm * ex + sm * ey, -sm * ex + cm * ey
        val = float(max(np.abs(lon).max(), np.abs(lat).max()))
        ok = val <= TOL_POSITION
        detail = f"lateral {np.abs(lat).max():.3g} m/s, longitudinal {np.abs(lon).max():.3g} m/s"
        if not ok:
            detail += f"; v_y against the velocity of (x, y): {_lag_hint(run['v_y'], v_kin)}"
        return Check("position kinematics", "pass" if ok else "FAIL", val, f"<= {TOL_POSITION} m/s", "m/s",
                     "x, y move as R(psi) (u, v_y): v_y is the velocity of the point x, y locate", detail)
    dependent("position kinematics", "m/s", f"<= {TOL_POSITION} m/s", "x, y move as R(psi) (u, v_y)", position)

    def yaw():
        e = np.diff(psi_u) / DT - 0.5 * (run["r"][1:] + run["r"][:-1])
        scale = max(1.0, float(np.abs(r_kin).max()) / 0.2)
        val, tol = float(np.abs(e).max()), TOL_RATE * scale
        ok = val <= tol
        ratio = float(np.dot(run["r"], r_kin) / max(np.dot(r_kin, r_kin), 1e-300))
        return Check("yaw rate", "pass" if ok else "FAIL", val, f"<= {tol:.3g} rad/s", "rad/s",
                     "psi moves as r (a rate in rad/s)", "" if ok else f"r / (dpsi/dt) = {ratio:.4g}")
    dependent("yaw rate", "rad/s", f"<= {TOL_RATE} rad/s", "psi moves as r", yaw)
    # 3. roll rate
    phi, phid = run["phi"], run["phi_dot"]
    has_roll = bool(np.abs(phi).max() > 1e-9 or np.abs(phid).max() > 1e-9)
    if has_roll:
        e = np.diff(phi) / DT - 0.5 * (phid[1:] + phid[:-1])
        val = float(np.abs(e).max())
        scale = max(1.0, float(np.abs(phid).max()) / 0.2)
        ok = val <= TOL_RATE * scale
        checks.append(Check("roll rate", "pass" if ok else "FAIL", val, f"<= {TOL_RATE * scale:.3g} rad/s", "rad/s",
                            "phi moves as phi_dot"))
    else:
        checks.append(Check("roll rate", "n/a", math.nan, "-", "", "phi moves as phi_dot", "no roll: phi = 0 throughout"))
    # 4. straight running
    def straight():
        s = slice(*parts["straight"])
        vals = (float(np.abs(r_kin[s]).max()), float(np.abs(v_kin[s]).max()), float(np.abs(phi[s]).max()))
        ok = all(v <= t for v, t in zip(vals, TOL_STRAIGHT))
        return Check("straight running", "pass" if ok else "FAIL", max(v / t for v, t in zip(vals, TOL_STRAIGHT)),
                     "<= 1 (of the tolerances)", "", "no steer: no yaw, side-slip or roll",
                     f"|r| {vals[0]:.3g} rad/s (<= {TOL_STRAIGHT[0]}), |v| {vals[1]:.3g} m/s (<= {TOL_STRAIGHT[1]}), "
                     f"|phi| {vals[2]:.3g} rad (<= {TOL_STRAIGHT[2]})")
    dependent("straight running", "", "<= 1", "no steer: no yaw, side-slip or roll", straight)
    L, R = _steady(parts, "left"), _steady(parts, "right")
    a_y = {"left": float(np.mean(u_kin[L] * r_kin[L])), "right": float(np.mean(u_kin[R] * r_kin[R]))} \
        if heading_ok else {"left": u * u * delta / (p.wheelbase + understeer_gradient(p) * u * u)}
    a_y.setdefault("right", -a_y["left"])
    # 5. roll sign and size
    if has_roll:
        m_s, h_s = p.m_s, p.h_s
        est = {side: m_s * h_s * a_y[side] / (p.k_phi - m_s * GRAVITY * h_s) for side in ("left", "right")}
        checks.append(_against_estimate("roll sign", phi, est, L, R, "phi", " rad",
                                        "a left turn rolls the body right side down (phi > 0), by about m_s h_s a_y / k'"))
    else:
        checks.append(Check("roll sign", "n/a", math.nan, "-", "", "a left turn rolls the body positive",
                            "no roll: phi = 0 throughout"))
    # 6. RI
    ri = run.get("report.RI")
    if ri is not None and np.isfinite(ri[L]).all() and np.isfinite(ri[R]).all():
        t = 0.5 * (p.t_f + p.t_r)
        est = {s: 2 * a_y[s] * p.h_cg / (GRAVITY * t) for s in ("left", "right")}
        checks.append(_against_estimate("RI", ri, est, L, R, "RI", "",
                                        "RI = (F_z,right - F_z,left)/(m g): positive in a left turn, about 2 a_y h_cg/(g t)"))
    else:
        checks.append(Check("RI", "n/a", math.nan, "-", "", "RI of the turn's sign", "RI missing (NaN)"))
    # 7. wheel order
    checks.append(_wheel_order(run, parts, L, R, torque))
    # wheel speeds
    om = [run.get(f"omega_{w}") for w in WHEELS]
    if all(o is not None and np.isfinite(o).all() for o in om):
        st = slice(*parts["straight"])
        dev = max(float(np.abs(o[st] * p.R_w / run["u"][st] - 1).max()) for o in om)
        ok = dev <= TOL_WHEEL_SPEED
        checks.append(Check("wheel speeds", "pass" if ok else "FAIL", dev, f"<= {TOL_WHEEL_SPEED}", "",
                            "omega_i in rad/s: rolling at u / R_w in straight running"))
    else:
        checks.append(Check("wheel speeds", "n/a", math.nan, "-", "", "omega_i in rad/s", "no wheel speeds"))
    # 8. loads
    fz = [run.get(f"report.F_z_{w}") for w in WHEELS]
    if all(f is not None and np.isfinite(f[:-1]).all() for f in fz):
        total = sum(fz)
        idx = np.r_[np.arange(*parts["straight"]), np.arange(n - 1)[L], np.arange(n - 1)[R]]
        dev = np.abs(total[idx] / (p.m * GRAVITY) - 1)
        st = np.arange(*parts["straight"])
        front = float(np.mean((fz[0] + fz[1])[st] / total[st]))
        share = p.l_r / p.wheelbase
        val = float(max(dev.max(), abs(front - share)))
        ok = val <= TOL_LOADS
        checks.append(Check("loads", "pass" if ok else "FAIL", val, f"<= {TOL_LOADS}", "",
                            "the normal loads sum to m g on the flat road (straight and steady turns), the front "
                            "axle's share l_r / l",
                            f"sum {float(np.mean(total[idx])):.6g} N against m g {p.m * GRAVITY:.6g} N; front share "
                            f"{front:.4f} against {share:.4f}"))
    else:
        checks.append(Check("loads", "n/a", math.nan, "-", "", "loads sum to m g", "loads missing"))
    # 9. slip angles, 10. lateral forces, 11. steady yaw gain
    alpha_kin = _kinematic_slips(p, u_kin, v_kin, r_kin, run["applied_steer"])
    dependent("slip angles", "rad", "-", "reported alpha_i against the kinematics",
              lambda: _slip_check(run, parts, alpha_kin, L, R))
    dependent("lateral forces", "", "-", "F_y_i of its slip angle's sign, summing to m u r",
              lambda: _force_check(p, run, alpha_kin, u_kin, r_kin, L, R))
    dependent("steady yaw gain", "", str(BAND_YAW_GAIN), "r / delta against the linear single-track model",
              lambda: _gain_check(p, u, delta, run, r_kin, L, R))
    # 12. reproducible
    a = run["states"][:len(repeat)]
    scale = np.maximum(np.abs(a).max(axis=0), 1.0)
    val = float((np.abs(a - repeat) / scale).max())
    ok = val <= TOL_REPEAT
    checks.append(Check("reproducible", "pass" if ok else "FAIL", val, f"<= {TOL_REPEAT:g}", "",
                        "reset and the same commands give the same states"))
    return checks


def _against_estimate(name, series, est, L, R, label, unit, what) -> Check:
    """A steady value of each turn against its estimate from the vehicle file: of its sign, within BAND_STEADY."""
    got = {"left": float(np.mean(series[L])), "right": float(np.mean(series[R]))}
    ratios = [got[s] / est[s] for s in ("left", "right")]
    ok = all(BAND_STEADY[0] <= q <= BAND_STEADY[1] for q in ratios)
    return Check(name, "pass" if ok else "FAIL", min(ratios), f"in {BAND_STEADY} of the estimate", "", what,
                 f"{label} left {got['left']:.4g}{unit} (estimate {est['left']:.4g}), right {got['right']:.4g}{unit}")


def _worst(dev, what) -> str:
    i = int(np.argmax(dev))
    return f"worst at {what} {i}: {dev[i]:.4g}"


def _lag_hint(v_rep: np.ndarray, v_kin: np.ndarray) -> str:
    """How the reported v_y relates to the kinematic one: its best delay in samples, or a sign."""
    best, err = 0, np.inf
    for lag in range(0, 21):
        a, b = v_rep[lag + 1:-1], v_kin[1:len(v_kin) - 1 - lag]
        e = float(np.sqrt(np.mean((a - b) ** 2)))
        if e < err:
            best, err = lag, e
    flip = float(np.sqrt(np.mean((v_rep[1:-1] + v_kin[1:-1]) ** 2)))
    if flip < 0.3 * err:
        return "it matches -v (sign flipped)"
    if best:
        return f"it matches the kinematic v delayed by {best * DT * 1e3:.0f} ms (rms {err:.3g} m/s)"
    return f"rms difference {float(np.sqrt(np.mean((v_rep[1:-1] - v_kin[1:-1]) ** 2))):.3g} m/s, not a delay"


def _kinematic_slips(p, u, v, r, steer) -> np.ndarray:
    """alpha_i (n, 4) = delta_i - atan((v + a_i r)/(u - s_i r)) of the kinematic velocities."""
    a, s = longitudinal_offsets(p), lateral_offsets(p)
    aa = np.array([a[w] for w in WHEELS])
    ss = np.array([s[w] for w in WHEELS])
    return steer - np.arctan((v[:, None] + aa * r[:, None]) / (u[:, None] - ss * r[:, None]))


def _slip_check(run, parts, alpha_kin, L, R) -> Check:
    rep = [run.get(f"report.alpha_{w}") for w in WHEELS]
    what = "reported alpha_i = delta_i - atan((v + a_i r)/(u - s_i r)) of the motion, the applied steer and the geometry"
    if any(a is None or not np.isfinite(a[:-1]).any() for a in rep):
        return Check("slip angles", "n/a", math.nan, "-", "rad", what, "slip angles missing")
    A = np.column_stack(rep)
    if run["reports_actuation"]:
        idx = np.arange(5, A.shape[0] - 6)       # away from the ends of the central differences
        where = "every sample (the applied steer is reported)"
    else:
        idx = np.r_[np.arange(A.shape[0])[L], np.arange(A.shape[0])[R]]
        where = "the steady turns (the plant reports no applied steer)"
    dev = np.abs(A[idx] - alpha_kin[idx])
    peak = float(np.abs(alpha_kin[idx]).max())
    tol = max(TOL_SLIP[0], TOL_SLIP[1] * peak)
    val = float(np.nanmax(dev))
    ok = val <= tol
    detail = where
    if not ok:
        flip = float(np.nanmax(np.abs(A[idx] + alpha_kin[idx])))
        detail += "; they match -alpha (sign flipped)" if flip <= tol else f"; worst wheel {WHEELS[int(np.nanargmax(dev.max(axis=0)))]}"
    return Check("slip angles", "pass" if ok else "FAIL", val, f"<= {tol:.3g} rad", "rad", what, detail)


def _force_check(p, run, alpha_kin, u, r, L, R) -> Check:
    rep = [run.get(f"report.F_y_{w}") for w in WHEELS]
    what = "F_y_i of the sign of its slip angle, and sum F_y cos(delta) = m u r on the steady turns"
    if any(f is None or not np.isfinite(f[:-1]).any() for f in rep):
        return Check("lateral forces", "n/a", math.nan, "-", "", what, "lateral forces missing")
    F = np.column_stack(rep)
    steer = run["applied_steer"]
    worst, sign_bad, ratios = 0.0, 0, []
    for s in (L, R):
        idx = np.arange(F.shape[0])[s]
        total = (F[idx] * np.cos(steer[idx])).sum(axis=1)
        need = p.m * u[idx] * r[idx]
        ratios.append(float(total.mean() / need.mean()))
        worst = max(worst, abs(ratios[-1] - 1))
        big = np.abs(alpha_kin[idx]) > 2e-3
        sign_bad += int(np.sum((np.sign(F[idx]) != np.sign(alpha_kin[idx])) & big))
    ok = worst <= TOL_FORCE and sign_bad == 0
    detail = f"sum against m u r off by {worst:.3g}; {sign_bad} wheel-samples of the wrong sign"
    ratio = ratios[0]
    for factor, unit in ((1e-3, "kN, not N"), (1e3, "mN, not N")):
        if abs(ratio / factor - 1) < 0.1:
            detail += f"; the sum is {ratio:.3g} of m u r: in {unit}?"
    return Check("lateral forces", "pass" if ok else "FAIL", worst, f"<= {TOL_FORCE}, signs all right", "", what, detail)


def _gain_check(p, u, delta, run, r_kin, L, R) -> Check:
    l, K = p.wheelbase, understeer_gradient(p)
    model = u / (l + K * u * u)
    steer = run["applied_steer"][:, :2].mean(axis=1)
    gains = [float(np.mean(r_kin[s]) / np.mean(steer[s])) / model for s in (L, R)]
    ok = all(BAND_YAW_GAIN[0] <= g <= BAND_YAW_GAIN[1] for g in gains) and abs(gains[0] - gains[1]) <= 0.05 * abs(gains[0])
    return Check("steady yaw gain", "pass" if ok else "FAIL", gains[0], f"in {BAND_YAW_GAIN}, left = right within 5 %",
                 "", "r / delta against the linear single-track model's u / (l + K u^2) (K from the axle stiffness)",
                 f"left {gains[0]:.3f}, right {gains[1]:.3f} of {model:.4g} 1/s")


def _wheel_order(run, parts, L, R, torque) -> Check:
    what = "outer wheels loaded (and faster) in each turn; a drive torque on wheel i spins up wheel i"
    found, n_a = [], []
    fz = {w: run.get(f"report.F_z_{w}") for w in WHEELS}
    if all(f is not None and np.isfinite(f[:-1]).all() for f in fz.values()):
        for s, outer, inner in ((L, ("fr", "rr"), ("fl", "rl")), (R, ("fl", "rl"), ("fr", "rr"))):
            for o, i in zip(outer, inner):
                d = float(np.mean(fz[o][s]) - np.mean(fz[i][s]))
                if abs(d) < 1e-6 * float(np.mean(fz[o][s])):
                    n_a.append("loads")
                elif d < 0:
                    found.append(f"{i} carries more load than {o} in the {'left' if s is L else 'right'} turn")
    else:
        n_a.append("loads")
    om = {w: run.get(f"omega_{w}") for w in WHEELS}
    if all(o is not None and np.isfinite(o).all() for o in om.values()):
        for s, outer, inner in ((L, ("fr", "rr"), ("fl", "rl")), (R, ("fl", "rl"), ("fr", "rr"))):
            for o, i in zip(outer, inner):
                d = float(np.mean(om[o][s]) - np.mean(om[i][s]))
                if abs(d) < 1e-9 * abs(float(np.mean(om[o][s]))):
                    n_a.append("wheel speeds")
                elif d < 0:
                    found.append(f"{i} turns faster than {o} in the {'left' if s is L else 'right'} turn")
        if torque is not None:
            for w in WHEELS:
                a, b = parts[f"torque_{w}"]
                rise = {v: float(om[v][a + 30] - om[v][a]) for v in WHEELS}
                if max(rise, key=rise.get) != w or rise[w] <= 0:
                    found.append(f"a drive torque on {w} spins up {max(rise, key=rise.get)}")
                sig = run.get(f"report.sigma_{w}")
                if sig is not None and np.isfinite(sig[a + 29]) and not sig[a + 29] > 0:
                    found.append(f"a drive torque on {w} gives it a slip ratio {sig[a + 29]:.3g} (not > 0)")
    else:
        n_a.append("wheel speeds")
    if found:
        kinds = {"load": "more load", "speed": "faster", "torque": "drive torque"}
        counts = {k: sum(v in f for f in found) for k, v in kinds.items()}
        summary = ", ".join(f"{n} {k}" for k, n in counts.items() if n)
        return Check("wheel order", "FAIL", len(found), "0 faults", "", what,
                     f"wrong: {summary}; e.g. " + "; ".join(dict.fromkeys(
                         next(f for f in found if kinds[k] in f) for k in counts if counts[k])))
    if "loads" in n_a and "wheel speeds" in n_a:
        return Check("wheel order", "n/a", math.nan, "-", "", what, "one load and one wheel speed per axle")
    return Check("wheel order", "pass", 0, "0 faults", "", what,
                 "torque steps too" if torque is not None else "")
