"""CommonRoad's vehicle models behind latstab's plant interface (optional extra ``commonroad``).

Model card
----------
Models (``commonroad-vehicle-models``, module ``vehiclemodels``):

* ``commonroad-mb``: the multi-body model (29 states: sprung mass with roll and pitch,
  two unsprung axles, four wheel speeds, compliant joints; combined-slip magic-formula
  tires with camber);
* ``commonroad-std``: the single-track drift model (9 states: wheel speeds, combined-slip
  magic formula, longitudinal load transfer);
* ``commonroad-st``: the single-track model (7 states, linear tires scaled by the
  load, no wheel speeds).

Parameter sets by name: ``ford_escort`` (1), ``bmw_320i`` (2), ``vw_vanagon`` (3).

Inputs.  CommonRoad takes a steering velocity and a longitudinal acceleration.
latstab's command (``ACTUATORS``) is mapped as:

* steer: the front road-wheel angle commanded, the mean of ``steer_fl`` and
  ``steer_fr``, is followed by a first-order servo of time constant
  ``steer_time_constant`` [s]: steering velocity (delta_cmd - delta)/tau, then
  CommonRoad's own steering-rate and angle limits (the BMW 320i's 0.4 rad/s unless
  ``steering_rate_max`` [rad/s] overrides it).  Rear steer cannot be applied and is
  refused when nonzero;
* speed: wheel torques cannot be applied (CommonRoad splits one acceleration over the
  wheels).  A speed controller a = speed_gain (u_ref - u) [m/s^2] holds the scenario's
  speed, within CommonRoad's acceleration limits.

The servo and the speed controller act inside the integration (RK4, fixed substeps),
so the plant is one continuous system.

State mapping to the interface's conventions (:mod:`vehicle.plant_interface`), found by
driving each model through a steady left turn (tested in tests/vehicle):

* wheels: CommonRoad's MB names ``LF, RF, LR, RR``, but its "left" wheels sit at -y
  (the wheel speed of ``LF`` is (u + T_f r/2)... and its yaw moment takes +T_f/2 F_x,LF):
  they are ISO's right wheels.  latstab ``fl`` = MB ``RF``, ``fr`` = ``LF``,
  ``rl`` = ``RR``, ``rr`` = ``LR``;
* roll: MB's roll angle is positive with the left side down: ``phi`` = -x7,
  ``phi_dot`` = -x8;
* slip angles: CommonRoad's alpha = atan(v_wy/v_wx) - delta, the negative of latstab's;
  its lateral forces are positive left, as latstab's;
* lateral velocity: MB's ``v_y`` (x11) is the velocity of the point its position and its
  tires' slip angles use: ``vehicle_dynamics_mb`` has y_dot = u sin(psi) + x11 cos(psi) and
  slip angles atan((x11 + a r - ...)/...), so x11 is the interface's ``v_y``.  The unsprung
  masses' lateral velocities (x16, x21) only enter the compliant joints' deflection rates;
  their blend lags x11 by about one 50 ms sample in a lane change (``latstab plant-check``
  measures the kinematic identity on each plant);
* actuation: ``measure`` reports the servo's road-wheel angle (x3) as ``actuation`` (8 values,
  ACTUATORS order: both front steers, the rest 0), what a rate-aware or servo-aware MPC reads;
* the single-track models have no roll: ``phi = phi_dot = 0`` and RI is missing (NaN);
  their per-wheel slip angles are the axle's, loads and lateral forces half the axle's.

Start.  ``init_mb`` is not an equilibrium (the suspension and tires spring from their
static guess).  The MB state is settled for ``settle_time`` [s] at the start speed and
steer before t = 0 and its pose then reset to the start's.  Its heave settles; in
straight running the MB keeps a small lateral limit cycle of its own (roll rate about
0.03 rad/s, v_y about 0.03 m/s, the same with RK4 at 0.5, 1 and 2 ms).
"""
from __future__ import annotations

import math
import warnings
from dataclasses import replace as dc_replace

import numpy as np

from .geometry import ACTUATORS, WHEELS
from .params import GRAVITY

#: Plant kinds this module provides -> CommonRoad model.
MODELS = {"commonroad-mb": "mb", "commonroad-std": "std", "commonroad-st": "st"}
#: CommonRoad parameter sets by name -> vehicle id.
VEHICLES = {"ford_escort": 1, "bmw_320i": 2, "vw_vanagon": 3}
#: RK4 substep [s] per model: the MB's compliant joints and tire springs have poles near
#: 160 1/s and the wheel spin near 200 1/s; RK4 needs h |lambda| well below 2.8.
MAX_STEP = {"mb": 2e-3, "std": 2e-3, "st": 5e-3}

_STEER = (ACTUATORS.index("steer_fl"), ACTUATORS.index("steer_fr"))
_REAR_STEER = (ACTUATORS.index("steer_rl"), ACTUATORS.index("steer_rr"))


def _vm():
    try:
        import vehiclemodels  # noqa: F401
    except ImportError:
        raise ImportError("CommonRoad plants need the optional extra: pip install 'latstab[commonroad]' "
                          "(package commonroad-vehicle-models)") from None
    import vehiclemodels.utils.tire_model as tire_model
    from vehiclemodels.init_mb import init_mb
    from vehiclemodels.init_st import init_st
    from vehiclemodels.init_std import init_std
    from vehiclemodels.vehicle_dynamics_mb import vehicle_dynamics_mb
    from vehiclemodels.vehicle_dynamics_st import vehicle_dynamics_st
    from vehiclemodels.vehicle_dynamics_std import vehicle_dynamics_std
    from vehiclemodels.vehicle_parameters import setup_vehicle_parameters
    return {"params": setup_vehicle_parameters, "tire": tire_model,
            "mb": (init_mb, vehicle_dynamics_mb), "std": (init_std, vehicle_dynamics_std),
            "st": (init_st, vehicle_dynamics_st)}


def commonroad_parameters(vehicle: str):
    """CommonRoad's parameter object of a named set (``VEHICLES``)."""
    if vehicle not in VEHICLES:
        raise ValueError(f"unknown CommonRoad vehicle {vehicle!r}; choose from {sorted(VEHICLES)}")
    return _vm()["params"](VEHICLES[vehicle])


class CommonRoadPlant:
    """A CommonRoad model as a latstab plant (see the module card).

    Parameters
    ----------
    kind : str
        ``commonroad-mb``, ``commonroad-std`` or ``commonroad-st``.
    vehicle : str
        CommonRoad parameter set (``bmw_320i``, ``ford_escort``, ``vw_vanagon``).
    speed : float
        Speed the speed controller holds [m/s].
    steer_time_constant : float
        Steering servo time constant [s].
    steering_rate_max : float, optional
        Steering-rate limit [rad/s] replacing the parameter set's.
    speed_gain : float
        Speed controller gain [1/s].
    settle_time : float
        MB only: time [s] the start state is settled for.
    """

    def __init__(self, kind: str, vehicle: str = "bmw_320i", *, speed: float, steer_time_constant: float = 0.02,
                 steering_rate_max: float | None = None, speed_gain: float = 2.0, settle_time: float = 3.0):
        if kind not in MODELS:
            raise ValueError(f"unknown CommonRoad plant {kind!r}; choose from {sorted(MODELS)}")
        self.kind, self.model, self.vehicle = kind, MODELS[kind], vehicle
        self._vm = _vm()
        self.p = commonroad_parameters(vehicle)
        if steering_rate_max is not None:
            self.p.steering = dc_replace(self.p.steering, v_max=float(steering_rate_max),
                                         v_min=-float(steering_rate_max))
        self._init, self._rhs = self._vm[self.model]
        self.speed, self.tau, self.k_v, self.settle_time = float(speed), float(steer_time_constant), \
            float(speed_gain), float(settle_time)
        self.max_step = MAX_STEP[self.model]
        self.name = f"{kind} ({vehicle})"

    #: what the plant applies of latstab's command (the mean front steer; no wheel torques, no rear steer)
    actuated = ("steer_fl", "steer_fr")
    #: ``measure`` returns the servo's angle as ``actuation``: the plant has its own steering servo
    reports_actuation = True

    # --- the interface -------------------------------------------------------------
    def reset(self, start, env=None) -> np.ndarray:
        """CommonRoad's initial state at the start's speed, steer, yaw rate and side-slip, settled (MB)."""
        self._check_env(env)
        beta = math.atan2(start.v_y, start.speed)
        vel = math.hypot(start.speed, start.v_y)
        core = [0.0, 0.0, float(start.steer), vel, float(start.psi), float(start.r), beta]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            x = np.array(self._init(core) if self.model == "st" else self._init(core, self.p), float)
        if self.model == "mb" and self.settle_time > 0:
            command = np.zeros(8)
            command[list(_STEER)] = start.steer
            x = self.step(x, command, self.settle_time)
            x[0] = x[1] = 0.0
            x[4] = start.psi
        return x

    def step(self, state, command, dt: float, env=None) -> np.ndarray:
        """Advance by dt [s] with the command held (module card: how it is mapped)."""
        self._check_env(env)
        command = np.asarray(command, float)
        if np.any(command[list(_REAR_STEER)] != 0.0):
            raise ValueError(f"{self.name} cannot steer the rear wheels (command {command})")
        delta_cmd = 0.5 * (command[_STEER[0]] + command[_STEER[1]])
        x = np.asarray(state, float)
        n = max(1, int(math.ceil(dt / self.max_step - 1e-9)))
        h = dt / n
        f = self._f
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            for _ in range(n):
                k1 = f(x, delta_cmd)
                k2 = f(x + 0.5 * h * k1, delta_cmd)
                k3 = f(x + 0.5 * h * k2, delta_cmd)
                k4 = f(x + h * k3, delta_cmd)
                x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x

    def measure(self, x) -> dict:
        """The interface's measured motion (ISO; module card: the mapping)."""
        x = np.asarray(x, float)
        if self.model == "mb":
            out = {"x": x[0], "y": x[1], "psi": x[4], "u": x[3], "r": x[5],
                   "v_y": x[10], "phi": -x[6], "phi_dot": -x[7],
                   "omega_fl": x[24], "omega_fr": x[23], "omega_rl": x[26], "omega_rr": x[25]}
        else:
            v, beta = x[3], x[6]
            out = {"x": x[0], "y": x[1], "psi": x[4], "u": v * math.cos(beta), "v_y": v * math.sin(beta),
                   "r": x[5], "phi": 0.0, "phi_dot": 0.0}
            if self.model == "std":
                out.update(omega_fl=x[7], omega_fr=x[7], omega_rl=x[8], omega_rr=x[8])
            else:
                out.update({f"omega_{w}": out["u"] / self.p.R_w for w in WHEELS})
        out = {k: float(v) for k, v in out.items()}
        actuation = np.zeros(8)
        actuation[list(_STEER)] = x[2]          # the servo's road-wheel angle, both front wheels
        out["actuation"] = actuation
        return out

    def report(self, x, command=None, env=None) -> dict:
        """Slip angles, loads, lateral forces and RI per the interface (NaN where the model has none)."""
        x = np.asarray(x, float)
        out = self._mb_report(x) if self.model == "mb" else self._single_track_report(x)
        return {k: float(v) for k, v in out.items()}

    # --- internals -----------------------------------------------------------------
    def _check_env(self, env) -> None:
        if env is not None and getattr(env, "bank", 0.0) != 0.0:
            raise ValueError(f"{self.name} has no road bank; the scenario's bank must be 0, got {env.bank} rad")

    def _f(self, x, delta_cmd):
        u_speed = x[3] if self.model == "mb" else x[3] * math.cos(x[6])
        u = [(delta_cmd - x[2]) / self.tau, self.k_v * (self.speed - u_speed)]
        return np.array(self._rhs(list(x), u, self.p), float)

    def _mb_report(self, x) -> dict:
        # the vertical forces, slips and camber of vehicle_dynamics_mb, restated to report them
        p, tm = self.p, self._vm["tire"]
        Fz = {"LF": (x[16] + p.R_w * (math.cos(x[13]) - 1) - 0.5 * p.T_f * math.sin(x[13])) * p.K_zt,
              "RF": (x[16] + p.R_w * (math.cos(x[13]) - 1) + 0.5 * p.T_f * math.sin(x[13])) * p.K_zt,
              "LR": (x[21] + p.R_w * (math.cos(x[18]) - 1) - 0.5 * p.T_r * math.sin(x[18])) * p.K_zt,
              "RR": (x[21] + p.R_w * (math.cos(x[18]) - 1) + 0.5 * p.T_r * math.sin(x[18])) * p.K_zt}
        u, vy, r, d = x[3], x[10], x[5], x[2]
        v_w = {"LF": (u + 0.5 * p.T_f * r) * math.cos(d) + (vy + p.a * r) * math.sin(d),
               "RF": (u - 0.5 * p.T_f * r) * math.cos(d) + (vy + p.a * r) * math.sin(d),
               "LR": u + 0.5 * p.T_r * r, "RR": u - 0.5 * p.T_r * r}
        omega = {"LF": x[23], "RF": x[24], "LR": x[25], "RR": x[26]}
        slip = {k: 1 - p.R_w * omega[k] / max(v, 1e-9) for k, v in v_w.items()}
        lat_f = vy + p.a * r - x[14] * (p.R_w - x[16])
        lat_r = vy - p.b * r - x[19] * (p.R_w - x[21])
        alpha = {"LF": math.atan(lat_f / (u + 0.5 * p.T_f * r)) - d, "RF": math.atan(lat_f / (u - 0.5 * p.T_f * r)) - d,
                 "LR": math.atan(lat_r / (u + 0.5 * p.T_r * r)), "RR": math.atan(lat_r / (u - 0.5 * p.T_r * r))}
        z = {"LF": (p.h_s - p.R_w + x[16] - x[11]) / math.cos(x[6]) - p.h_s + p.R_w + p.a * x[8] + 0.5 * (x[6] - x[13]) * p.T_f,
             "RF": (p.h_s - p.R_w + x[16] - x[11]) / math.cos(x[6]) - p.h_s + p.R_w + p.a * x[8] - 0.5 * (x[6] - x[13]) * p.T_f,
             "LR": (p.h_s - p.R_w + x[21] - x[11]) / math.cos(x[6]) - p.h_s + p.R_w - p.b * x[8] + 0.5 * (x[6] - x[18]) * p.T_r,
             "RR": (p.h_s - p.R_w + x[21] - x[11]) / math.cos(x[6]) - p.h_s + p.R_w - p.b * x[8] - 0.5 * (x[6] - x[18]) * p.T_r}
        gamma = {"LF": x[6] + p.D_f * z["LF"] + p.E_f * z["LF"] ** 2, "RF": x[6] - p.D_f * z["RF"] - p.E_f * z["RF"] ** 2,
                 "LR": x[6] + p.D_r * z["LR"] + p.E_r * z["LR"] ** 2, "RR": x[6] - p.D_r * z["RR"] - p.E_r * z["RR"] ** 2}
        out = {}
        for wheel, cr in (("fl", "RF"), ("fr", "LF"), ("rl", "RR"), ("rr", "LR")):
            F0, mu = tm.formula_lateral(alpha[cr], gamma[cr], Fz[cr], p.tire)
            Fy = tm.formula_lateral_comb(slip[cr], alpha[cr], gamma[cr], mu, Fz[cr], F0, p.tire)
            out.update({f"alpha_{wheel}": -alpha[cr], f"F_z_{wheel}": Fz[cr], f"F_y_{wheel}": Fy,
                        f"sigma_{wheel}": -slip[cr]})      # CommonRoad's s = 1 - R_w omega / v_w
        out["RI"] = (Fz["LF"] + Fz["LR"] - Fz["RF"] - Fz["RR"]) / (p.m * GRAVITY)
        return out

    def _single_track_report(self, x) -> dict:
        p = self.p
        v, d, r, beta = x[3], x[2], x[5], x[6]
        a_long = self.k_v * (self.speed - v * math.cos(beta))
        a_f = math.atan((v * math.sin(beta) + r * p.a) / (v * math.cos(beta))) - d
        a_r = math.atan((v * math.sin(beta) - r * p.b) / (v * math.cos(beta)))
        l = p.a + p.b
        Fzf = p.m * (-a_long * p.h_s + GRAVITY * p.b) / l
        Fzr = p.m * (a_long * p.h_s + GRAVITY * p.a) / l
        if self.model == "std":
            tm = self._vm["tire"]
            u_wf = max(0.0, v * math.cos(beta) * math.cos(d) + (v * math.sin(beta) + p.a * r) * math.sin(d))
            u_wr = max(0.0, v * math.cos(beta))
            s_f, s_r = 1 - p.R_w * x[7] / max(u_wf, 0.1), 1 - p.R_w * x[8] / max(u_wr, 0.1)
            F0f, muf = tm.formula_lateral(a_f, 0, Fzf, p.tire)
            F0r, mur = tm.formula_lateral(a_r, 0, Fzr, p.tire)
            Fyf = tm.formula_lateral_comb(s_f, a_f, 0, muf, Fzf, F0f, p.tire)
            Fyr = tm.formula_lateral_comb(s_r, a_r, 0, mur, Fzr, F0r, p.tire)
            sig_f, sig_r = -s_f, -s_r        # the interface's (R_w omega - v_w) / v_w
        else:
            # vehicle_dynamics_st: F_y = mu C_S F_z alpha (C_S = -p_ky1/p_dy1 per unit load), ISO sign
            mu, C_S = p.tire.p_dy1, -p.tire.p_ky1 / p.tire.p_dy1
            Fyf = mu * C_S * Fzf * (d - beta - p.a * r / v)
            Fyr = mu * C_S * Fzr * (p.b * r / v - beta)
            a_f, a_r = -(d - beta - p.a * r / v), -(p.b * r / v - beta)
            sig_f = sig_r = math.nan
        out = {}
        for wheel in WHEELS:
            front = wheel[0] == "f"
            out.update({f"alpha_{wheel}": -(a_f if front else a_r), f"F_z_{wheel}": (Fzf if front else Fzr) / 2,
                        f"F_y_{wheel}": (Fyf if front else Fyr) / 2, f"sigma_{wheel}": sig_f if front else sig_r})
        out["RI"] = math.nan
        return out
