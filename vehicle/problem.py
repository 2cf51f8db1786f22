"""The solver-agnostic MPC problem both controllers consume (paper Section III).

Model card
----------
At step k the controller sees the plant state, the held actuation W0 and a
reference.  It solves, over stages j = 0..N-1,

    min  sum_{j=1}^{N-1} |x_j - xr_j|_Q^2 + |x_N - xr_N|_P^2 + sum_j |u_j|_R^2
         + sum_{j=1}^{N} (rho . s_j + rho2 . s_j^2)
    s.t. x_{j+1} = A_j x_j + B_j u_j + Ed_j W0 + Dd_j + Cphi_j bank + Ckap_j kappa_j
         u_lb <= u_j <= u_ub,   h_lb - s_j <= H x_j <= h_ub + s_j,   s_j >= 0

with decisions u = the active actuator increments (U = G u), and state
constraints softened by exact-penalty (L1) slacks s_j, in the constraint's
physical unit, rho per unit.  ``linearization="paper"`` linearizes the tires once at
the current state and holds them (A_j, B_j equal); ``"trajectory"`` linearizes
at each stage of the previous plan shifted by one step (an LTV model).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from scipy.linalg import solve_discrete_are

from .actuators import servo
from .records import cached_hash
from .derived import (check_speed, friction_circle_torque, rollover_coefficients, wheel_loads, wheel_slips,
                      wheel_speed_bounds, yaw_rate_bound)
from .discretize import METHODS, discretize, discretize_held, propagate
from .disturbance import (DISTURBANCE_NOISE, MEASUREMENT_NOISE, POSE, STATE_NOISE, disturbance_columns,
                          roll_sign_of)
from .geometry import ACTUATORS, STEER_RATE_LIMIT, WHEELS
from .models import (VARIANTS, ACTUATOR_CONFIGS, actuator_matrix, linear_model, model_state, model_structure,
                     operating_point)
from .models import vhs
from .models.servo import servo_rows, with_servo
from .params import VehicleParams
from .plant import plant_states
from .records import build_frozen

#: "paper": the paper's models at the measured state, held over the horizon; "trajectory": the
#: same along the previous plan; "jacobian" / "jacobian_trajectory": the plant's own Jacobian
#: (:mod:`vehicle.models.jacobian`) at the measured state / along the previous plan
LINEARIZATIONS = ("paper", "trajectory", "jacobian", "jacobian_trajectory")
CONSTRAINTS = ("rear_slip", "yaw_rate", "rollover", "wheel_speed", "front_slip")


class SettingsError(ValueError):
    """An MPC setting is missing or out of range."""


@cached_hash
@dataclass(frozen=True, kw_only=True)
class MPCSettings:
    """Horizon, weights, actuators and constraints of one MPC.

    Parameters
    ----------
    N : int
        Horizon length [steps].
    dt : float
        Sample time [s].
    Q : tuple of float
        Diagonal state weights, in the model's state order.
    R : tuple of float
        Diagonal weights on the decision increments (one per decision).
    P : str or tuple of float
        Terminal weight: ``"Q"``, ``"dare"`` (LQR cost-to-go of the first
        stage's model), or a diagonal.
    actuators : str
        T_w configuration (``torque_vectoring``, ``front_steer``, ``all``).
    tie_front_steer : bool
        Both front wheels steer by one decision ``steer_front``.
    linearization : str
        ``"paper"``, ``"trajectory"``, ``"jacobian"`` or ``"jacobian_trajectory"``
        (:data:`LINEARIZATIONS`).
    variant : str
        ``"corrected"`` or ``"paper"`` model equations.
    discretization : str
        ``"zoh"`` or ``"euler"``.
    path_model : bool
        VHS only: the 6-state path-tracking model.
    constraints : tuple of str
        State constraints used, from ``CONSTRAINTS``.
    friction_circle : bool
        Bound wheel torques by the friction circle (MODEL_NOTES 4).
    slip_torque_bound : bool
        With the ``wheel_speed`` constraint: also bound each wheel torque by
        R_w times the tire force at the slip limit (driving slip lambda_max,
        braking -lambda_max, at the wheel's current slip angle and load).  The
        wheel's spin pole is far faster than dt, so a torque the tire cannot
        balance within the slip band spins or locks the wheel before the next
        sample; the tire's stiffness linearized at a small slip cannot predict it.
    constraint_margin : float
        Fraction in [0, 0.5) by which the controller narrows each state
        constraint's band about its centre, so that the plant meets the true
        bound despite the linear model's prediction error.  The plant's
        limits and the metrics stay the physical ones.
    slack_penalty : float
        Exact-penalty weight rho per unit of violation, relative to each
        constraint's bound (so rho = 1e4 charges 1e4 for violating by the
        whole bound).
    steer_rate_max : float or None
        Road-wheel steering-rate limit [rad/s] the plan respects (None: none).  The steer
        decisions become rates: each stage's steer increment is a model state (the previous
        one plus this stage's change, within +-steer_rate_max dt), its first value the steer
        actually applied (``actuation`` of :func:`build_problem`) less W0.  The cost is the
        same problem's: R weighs the increments (now states), the absolute steer bound is a
        state constraint (always feasible: holding the steer meets it).
    steer_rate_weight : float
        Weight on the steering rate [1/(rad/s)^2] per stage, with ``steer_rate_max``; at
        least 1e-6 R is used, which keeps the QP strictly convex in its decisions.
    dead_time : float
        Known actuator dead time [s]: the state the plan starts from is the model's state after
        it, predicted exactly with the commands already on their way (the queue of commands
        sent, through the servo model) and the disturbance estimate.
    steer_time_constant : float
        The steering servo's first-order time constant [s] the model carries (0: none): one
        servo state per steer decision, its angle what the vehicle sees
        (:mod:`vehicle.models.servo`).  A scenario's ``[controller]`` without it takes its
        ``[actuators]`` value.
    offset_free : bool
        Offset-free tracking (:mod:`vehicle.disturbance`, :mod:`vehicle.targets`): a Kalman filter
        of the body, servo and a constant disturbance on each dynamic body row, and each step a
        steady-state target from the estimate and the reference, which the plan tracks: no steady
        offset in the tracked outputs on a mismatched plant.
    offset_free_outputs : tuple of str or None
        The tracked outputs of the target (None: ``e_y`` on the path model, ``y`` on the 5-state
        model, ``r`` on the EV).
    disturbance_noise : tuple of 4 float
        Per-sample standard deviations of the disturbances' random walk in the filter: lateral
        [m/s^2], yaw [rad/s^2], roll [rad/s^2], each wheel [rad/s^2] (EV).
    state_noise : float
        Per-sample standard deviation of the model's prediction error on each filtered state.
    measurement_noise : float
        Standard deviation of each measured state in the filter.
    nmpc_transcription : str
        How the NMPC states its dynamics (``reference.nmpc``): ``"collocation"`` (Radau IIA
        direct collocation) or ``"rk4"`` (nested RK4 steps, a cross-check).
    nmpc_elements : int or None
        Collocation's finite elements per sample, each twice as long as the one before it (None: 3 for
        the EV, 1 for the VHS car; the first sample has one more).
    nmpc_order : int or None
        Collocation points per finite element (Radau IIA of order 2 x points - 1; None: 3 for the EV,
        2 for the VHS car, 4 for the VHS car with a servo model).
    nmpc_defect_tol : float
        The NMPC's plan defect it accepts (``reference.nmpc.plan_defect``): an optimal plan whose defect
        is larger is solved again with one collocation point more per element, started from it
        (0: never).
    slack_quadratic : float
        Adds slack_quadratic * slack_penalty * (s / bound)^2 per slack.  It
        changes nothing while the constraints can be met (the L1 part stays
        exact) and gives ADMM curvature on the slacks: on the Dallara N = 50
        closed loop OSQP's p99 iteration count fell from ~4900 to ~580.
    """

    N: int
    dt: float
    Q: tuple
    R: tuple
    P: object = "Q"
    actuators: str = "front_steer"
    tie_front_steer: bool = True
    linearization: str = "paper"
    variant: str = "corrected"
    discretization: str = "zoh"
    path_model: bool = False
    constraints: tuple = ("rear_slip", "yaw_rate")
    friction_circle: bool = True
    slip_torque_bound: bool = True
    constraint_margin: float = 0.0
    slack_penalty: float = 1e5
    slack_quadratic: float = 0.01
    steer_rate_max: float | None = None
    steer_rate_weight: float = 0.0
    dead_time: float = 0.0
    steer_time_constant: float = 0.0
    offset_free: bool = False
    offset_free_outputs: tuple | None = None
    disturbance_noise: tuple = DISTURBANCE_NOISE
    state_noise: float = STATE_NOISE
    measurement_noise: float = MEASUREMENT_NOISE
    nmpc_transcription: str = "collocation"
    nmpc_elements: int | None = None
    nmpc_order: int | None = None
    nmpc_defect_tol: float = 1e-4

    def __post_init__(self):
        if not (isinstance(self.N, int) and 1 <= self.N <= 500):
            raise SettingsError(f"N must be an integer in 1..500, got {self.N!r}")
        if not (isinstance(self.dt, (int, float)) and math.isfinite(self.dt) and 0 < self.dt <= 1):
            raise SettingsError(f"dt must be in (0, 1] s, got {self.dt!r}")
        for name in ("Q", "R"):
            vals = np.asarray(getattr(self, name), dtype=float)
            if vals.ndim != 1 or not np.all(np.isfinite(vals)) or np.any(vals < 0):
                raise SettingsError(f"{name} must be a list of finite non-negative weights, got {getattr(self, name)!r}")
        if np.any(np.asarray(self.R, float) <= 0):
            raise SettingsError(f"R must be positive (the QP must be strictly convex in the inputs), got {self.R!r}")
        if isinstance(self.P, str):
            if self.P not in ("Q", "dare"):
                raise SettingsError(f"P must be 'Q', 'dare' or a list of weights, got {self.P!r}")
        else:
            vals = np.asarray(self.P, dtype=float)
            if vals.ndim != 1 or not np.all(np.isfinite(vals)) or np.any(vals < 0):
                raise SettingsError(f"P must be 'Q', 'dare' or finite non-negative weights, got {self.P!r}")
        checks = (("actuators", ACTUATOR_CONFIGS), ("linearization", LINEARIZATIONS), ("variant", VARIANTS),
                  ("discretization", METHODS))
        for name, allowed in checks:
            if getattr(self, name) not in allowed:
                raise SettingsError(f"{name} must be one of {tuple(allowed)}, got {getattr(self, name)!r}")
        bad = set(self.constraints) - set(CONSTRAINTS)
        if bad:
            raise SettingsError(f"unknown constraint(s) {sorted(bad)}; known: {CONSTRAINTS}")
        if not (self.slack_penalty > 0 and math.isfinite(self.slack_penalty)):
            raise SettingsError(f"slack_penalty must be positive, got {self.slack_penalty!r}")
        if not (isinstance(self.constraint_margin, (int, float)) and 0 <= self.constraint_margin < 0.5):
            raise SettingsError(f"constraint_margin must be a fraction in [0, 0.5), got {self.constraint_margin!r}")
        if not (self.slack_quadratic >= 0 and math.isfinite(self.slack_quadratic)):
            raise SettingsError(f"slack_quadratic must be >= 0, got {self.slack_quadratic!r}")
        r = self.steer_rate_max
        if r is not None and not (isinstance(r, (int, float)) and not isinstance(r, bool) and 0 < r <= STEER_RATE_LIMIT):
            raise SettingsError(f"steer_rate_max must be in (0, {STEER_RATE_LIMIT:g}] rad/s (or absent), got {r!r}")
        w = self.steer_rate_weight
        if not (isinstance(w, (int, float)) and not isinstance(w, bool) and 0 <= w <= 1e12):
            raise SettingsError(f"steer_rate_weight must be in [0, 1e12], got {w!r}")
        if w and r is None:
            raise SettingsError("steer_rate_weight needs steer_rate_max (the rate-aware formulation)")
        if "front_slip" in self.constraints and r is None:
            raise SettingsError("the front_slip constraint needs steer_rate_max: the front slip angle depends on the "
                                "steer, which only the rate-aware form carries as a model state")
        if not isinstance(self.offset_free, bool):
            raise SettingsError(f"offset_free must be true or false, got {self.offset_free!r}")
        for name in ("dead_time", "steer_time_constant"):
            d = getattr(self, name)
            if not (isinstance(d, (int, float)) and not isinstance(d, bool) and 0 <= d <= 1.0):
                raise SettingsError(f"{name} must be in [0, 1] s, got {d!r}")
        noise = self.disturbance_noise
        if not (isinstance(noise, tuple) and len(noise) == 4
                and all(isinstance(v, (int, float)) and not isinstance(v, bool) and 0 < v <= 1e3 for v in noise)):
            raise SettingsError(f"disturbance_noise must be 4 standard deviations in (0, 1e3] (lateral, yaw, roll, "
                                f"wheel), got {noise!r}")
        for name in ("state_noise", "measurement_noise"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and 0 < v <= 1e3):
                raise SettingsError(f"{name} must be a standard deviation in (0, 1e3], got {v!r}")
        if self.nmpc_transcription not in ("collocation", "rk4"):
            raise SettingsError(f"nmpc_transcription must be 'collocation' or 'rk4', got {self.nmpc_transcription!r}")
        e = self.nmpc_elements
        if e is not None and not (isinstance(e, int) and not isinstance(e, bool) and 1 <= e <= 20):
            raise SettingsError(f"nmpc_elements must be an integer in 1..20 (or absent), got {e!r}")
        o = self.nmpc_order
        if o is not None and not (isinstance(o, int) and not isinstance(o, bool) and 1 <= o <= 6):
            raise SettingsError(f"nmpc_order must be an integer in 1..6 (or absent), got {o!r}")
        d = self.nmpc_defect_tol
        if not (isinstance(d, (int, float)) and not isinstance(d, bool) and 0.0 <= d <= 1.0):
            raise SettingsError(f"nmpc_defect_tol must be a number in [0, 1] (0: no refinement), got {d!r}")
        outs = self.offset_free_outputs
        if outs is not None and not (isinstance(outs, tuple) and outs and all(isinstance(o, str) for o in outs)):
            raise SettingsError(f"offset_free_outputs must be a list of model state names, got {outs!r}")


@dataclass(frozen=True, kw_only=True)
class MPCProblem:
    """Discrete stage data of one MPC step; see the module card for the problem.

    Shapes: n states, m decisions, c state-constraint rows, N stages.
    ``A (N,n,n)``, ``B (N,n,m)``, ``Ed (N,n,8)``, ``Dd, Cphi, Ckap (N,n)``,
    ``x0 (n)``, ``x_ref (N,n)`` for stages 1..N, ``Q, P (n,n)``, ``R (m,m)``,
    ``u_lb, u_ub (m)``, ``H (c,n)``, ``h_lb, h_ub (c)``, ``rho (c)``,
    ``G (8,m)`` with U = G u, ``W0 (8)``, ``kappa (N)``.
    """

    states: tuple
    decisions: tuple
    constraint_names: tuple
    N: int
    dt: float
    A: np.ndarray
    B: np.ndarray
    Ed: np.ndarray
    Dd: np.ndarray
    Cphi: np.ndarray
    Ckap: np.ndarray
    x0: np.ndarray
    x_ref: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    P: np.ndarray
    u_lb: np.ndarray
    u_ub: np.ndarray
    H: np.ndarray
    h_lb: np.ndarray
    h_ub: np.ndarray
    rho: np.ndarray
    G: np.ndarray
    W0: np.ndarray
    bank: float = 0.0
    kappa: np.ndarray = field(default=None)
    rho_quadratic: np.ndarray = field(default=None)
    info: dict = field(default_factory=dict, compare=False)

    @property
    def n(self) -> int:
        """Number of states."""
        return len(self.states)

    @property
    def m(self) -> int:
        """Number of decisions per stage."""
        return len(self.decisions)

    def affine(self) -> np.ndarray:
        """c_j (N, n): the constant part of each stage's dynamics (from one block when every stage
        repeats one, as a time-invariant problem's read-only views do)."""
        if all(a.strides[0] == 0 for a in (self.Ed, self.Dd, self.Cphi, self.Ckap)):
            return (self.Ed[0] @ self.W0 + self.Dd[0] + self.Cphi[0] * self.bank
                    + np.multiply.outer(self.kappa, self.Ckap[0]))
        return (np.einsum("kij,j->ki", self.Ed, self.W0) + self.Dd + self.Cphi * self.bank
                + self.Ckap * self.kappa[:, None])

    def simulate(self, u: np.ndarray) -> np.ndarray:
        """Predicted states (N+1, n) from x0 under decisions u (N, m), stage by stage."""
        c = self.affine()
        X = [self.x0]
        for j in range(self.N):
            X.append(self.A[j] @ X[-1] + self.B[j] @ u[j] + c[j])
        return np.array(X)

    def cost(self, u: np.ndarray, X: np.ndarray | None = None) -> float:
        """Objective value of decisions u (N, m) with the least slacks they need.

        ``X`` (N+1, n), the states u produces, saves simulating them again.
        """
        X = (self.simulate(u) if X is None else X)[1:]
        E = X - self.x_ref
        J = np.einsum("ki,ij,kj->", E[:-1], self.Q, E[:-1]) + E[-1] @ self.P @ E[-1]
        J += np.einsum("ki,ij,kj->", u, self.R, u)
        v = self.violation(X)
        J += np.sum(v * self.rho)
        if self.rho_quadratic is not None:
            J += np.sum(v**2 * self.rho_quadratic)
        return float(J)

    def violation(self, X: np.ndarray) -> np.ndarray:
        """Constraint violation (N, c) in physical units of predicted states X (N, n)."""
        h = X @ self.H.T
        return np.maximum(0.0, np.maximum(h - self.h_ub, self.h_lb - h))

    def increments(self, u: np.ndarray) -> np.ndarray:
        """The actuator increments about W0 (N, m) of decisions u (N, m): u itself, except that a
        rate-limited steer decision is the stage's change (the increments are their running sum
        from the applied steer, ``info["rate"]``)."""
        rate = self.info.get("rate")
        if not rate:
            return u
        out = np.array(u, float)
        rows = rate["rows"]
        out[:, rows] = rate["applied"] + np.cumsum(out[:, rows], axis=0)
        return out

    def decisions_of(self, increments: np.ndarray) -> np.ndarray:
        """The decisions (N, m) that give these increments about W0 (the inverse of :meth:`increments`)."""
        rate = self.info.get("rate")
        if not rate:
            return increments
        out = np.array(increments, float)
        rows = rate["rows"]
        out[:, rows] = np.diff(np.vstack([rate["applied"], out[:, rows]]), axis=0)
        return out


def decision_map(settings: MPCSettings) -> tuple[tuple, np.ndarray]:
    """(names, G): decision names and the 8 x m map U = G u for the active actuators."""
    active = [a for a in ACTUATORS if a in ACTUATOR_CONFIGS[settings.actuators]]
    names, cols = [], []
    tie = settings.tie_front_steer and "steer_fl" in active and "steer_fr" in active
    for a in active:
        if tie and a == "steer_fr":
            continue
        col = np.zeros(8)
        col[ACTUATORS.index(a)] = 1.0
        if tie and a == "steer_fl":
            col[ACTUATORS.index("steer_fr")] = 1.0
            a = "steer_front"
        names.append(a)
        cols.append(col)
    if not cols:
        raise SettingsError(f"actuator configuration {settings.actuators!r} leaves the controller no input")
    return tuple(names), np.column_stack(cols)


def plant_state_from_model(p: VehicleParams, states: tuple, x_model: np.ndarray, speed: float) -> np.ndarray:
    """A plant state (pose zero) carrying a model state's lateral, yaw and roll values."""
    names = plant_states(p)
    roll = vhs.ROLL_SIGN if p.model == "vhs" else 1.0
    vals = dict(zip(states, x_model))
    x = dict.fromkeys(names, 0.0)
    x["u"] = speed
    for s in ("v_y", "r"):
        x[s] = vals[s]
    x["phi"], x["phi_dot"] = roll * vals["phi"], roll * vals["phi_dot"]
    if "e_psi" in vals:              # the heading to the line (the plant Jacobian's y row reads it)
        x["psi"] = vals["e_psi"]
    for w in WHEELS:
        key = f"omega_{w}"
        if key in x:
            x[key] = vals.get(key, speed / p.R_w)
    return np.array([x[n] for n in names])


def _constraint_rows(p: VehicleParams, settings: MPCSettings, states: tuple, u: float):
    idx = {s: i for i, s in enumerate(states)}
    n = len(states)
    rows, lo, hi, names = [], [], [], []

    def add(name, coeffs, bound_lo, bound_hi):
        row = np.zeros(n)
        for s, c in coeffs.items():
            row[idx[s]] = c
        rows.append(row)
        lo.append(bound_lo)
        hi.append(bound_hi)
        names.append(name)

    if "rear_slip" in settings.constraints:
        add("rear_slip", {"v_y": -1.0 / u, "r": p.l_r / u}, -p.alpha_max, p.alpha_max)
    if "yaw_rate" in settings.constraints:
        r_max = yaw_rate_bound(p, u)
        add("yaw_rate", {"r": 1.0}, -r_max, r_max)
    if "rollover" in settings.constraints:
        c1, c2 = rollover_coefficients(p)
        roll = vhs.ROLL_SIGN if p.model == "vhs" else 1.0
        add("rollover", {"phi": roll * c1, "phi_dot": roll * c2}, -p.RI_max, p.RI_max)
    if "wheel_speed" in settings.constraints:
        if p.model != "general_ev":
            raise SettingsError("the wheel_speed constraint needs the general EV's wheel states")
        w_lo, w_hi = wheel_speed_bounds(p, u)
        for w in WHEELS:
            add(f"wheel_speed_{w}", {f"omega_{w}": 1.0}, w_lo, w_hi)
    H = np.array(rows).reshape(len(rows), n)
    return H, np.array(lo), np.array(hi), tuple(names)


@lru_cache(maxsize=64)
def _settings_static(p: VehicleParams, settings: MPCSettings, states: tuple) -> dict:
    """What a step's problem takes from the settings alone, built once (read-only)."""
    decisions, G = decision_map(settings)
    n, m = len(states), G.shape[1]
    if len(settings.Q) != n:
        raise SettingsError(f"Q has {len(settings.Q)} weights but the model has {n} states {states}")
    if len(settings.R) != m:
        raise SettingsError(f"R has {len(settings.R)} weights but there are {m} decisions {decisions}")
    Q = np.diag(np.asarray(settings.Q, float))
    R = np.diag(np.asarray(settings.R, float))
    if isinstance(settings.P, str):
        P = Q.copy() if settings.P == "Q" else None        # "dare" depends on the step's model
    else:
        P = np.diag(np.asarray(settings.P, float))
    # decision i moves actuator w_index[i] (a tied steer: the left one's value is W0's reference);
    # absolute bounds Q_min..Q_max or -delta_max..delta_max; torque decisions' rows and wheels
    w_index = np.array([int(np.argmax(G[:, i])) for i in range(m)])
    torque = np.array([d.startswith("torque_") for d in decisions])
    lo_abs = np.where(torque, p.Q_min, -p.delta_max)
    hi_abs = np.where(torque, p.Q_max, p.delta_max)
    out = {"decisions": decisions, "G": G, "Q": Q, "R": R, "P": P,
           "TG": actuator_matrix(settings.actuators) @ G, "w_index": w_index, "lo_abs": lo_abs, "hi_abs": hi_abs,
           "torque_rows": np.flatnonzero(torque), "torque_wheels": w_index[torque] // 2,
           "slip_caps": bool(settings.slip_torque_bound and "wheel_speed" in settings.constraints and torque.any())}
    for v in out.values():
        if isinstance(v, np.ndarray):
            v.setflags(write=False)
    return out


_STATIC_LAST: dict = {}


def _static(p: VehicleParams, settings: MPCSettings, states: tuple, u: float) -> dict:
    """What a step's problem takes from the settings and the speed alone (read-only): the settings'
    part built once, the speed's constraint rows (bounds scale with u) per speed.  The same speed
    twice in a row gives the same dict and arrays (the realtime QP packs them once, by identity);
    a speed that is not held exactly costs the rows alone, not a rebuild of everything."""
    key = (p, settings, states)
    last = _STATIC_LAST.get(key)
    if last is not None and last[0] == u:
        return last[1]
    base = _settings_static(p, settings, states)
    H, h_lb, h_ub, names = _constraint_rows(p, settings, states, u)
    if settings.constraint_margin:
        mid, half = (h_lb + h_ub) / 2, (h_ub - h_lb) / 2 * (1 - settings.constraint_margin)
        h_lb, h_ub = mid - half, mid + half
    scale = np.maximum(np.maximum(np.abs(h_lb), np.abs(h_ub)), 1e-9)
    rows = {"H": H, "h_lb": h_lb, "h_ub": h_ub, "names": names, "rho": settings.slack_penalty / scale,
            "rho_quadratic": (settings.slack_quadratic * settings.slack_penalty / scale**2
                              if settings.slack_quadratic else None)}
    for v in rows.values():
        if isinstance(v, np.ndarray):
            v.setflags(write=False)
    out = {**base, **rows}
    if len(_STATIC_LAST) > 64:
        _STATIC_LAST.clear()
    _STATIC_LAST[key] = (u, out)
    return out


def _stage_model(p, settings, x_plant, W, tire, bank, zoh=None, psi_ref: float = 0.0):
    op = operating_point(p, x_plant, W, tire, bank)
    if settings.linearization.startswith("jacobian"):
        from .models.jacobian import jacobian_model
        struct = model_structure(p, op.speed, settings.variant, settings.path_model)
        lm = jacobian_model(p, tire, struct, x_plant, W, settings.actuators, bank, psi_ref,
                            vhs.ROLL_SIGN if p.model == "vhs" else 1.0)
    else:
        lm = linear_model(p, op, actuators=settings.actuators, variant=settings.variant, path=settings.path_model)
    return op, discretize(lm, settings.dt, settings.discretization, zoh=zoh)


def numpy_stage(p: VehicleParams, settings: MPCSettings, plant_x, W0, tire, bank: float = 0.0, x0=None, zoh=None,
                psi_ref: float = 0.0):
    """One stage's (OperatingPoint, DiscreteModel, caps) by the numpy path.

    ``caps`` (given the model state ``x0``, else None) is (drive, brake, circle), each (4,)
    [N m]: the slip-limit torques (:func:`slip_limit_torques`) the smaller of at the
    current state and at the state the held actuation leads to in one sample (load
    transfer and slip angle build up within dt), and the friction-circle torques
    (:func:`vehicle.derived.friction_circle_torque`).  The realtime controller's
    compiled ``realtime.kernel.stage`` computes the same in one call.
    """
    op, d = _stage_model(p, settings, plant_x, W0, tire, bank, zoh, psi_ref)
    if x0 is None:
        return op, d, None
    u = op.speed
    Fz, Fy = op.tires.F_z, op.tires.F_y
    states = d.states
    x1 = dict(zip(states, d.Ad @ x0 + d.Ed @ W0 + d.Dd + d.Cd_phi * bank))
    roll = vhs.ROLL_SIGN if p.model == "vhs" else 1.0
    a1 = wheel_slips(p, u, x1["v_y"], x1["r"], W0[1::2])[0]
    f1 = wheel_loads(p, roll * x1["phi"], roll * x1["phi_dot"], bank)
    drive, brake = slip_limit_torques(p, tire, np.concatenate([op.tires.alpha, a1]), np.concatenate([Fz, f1]))
    return op, d, (np.minimum(drive[:4], drive[4:]), np.minimum(brake[:4], brake[4:]),
                   friction_circle_torque(p, Fz, Fy))


#: what a scalar input (bank, reference offset and heading) may be
NUMBERS = (int, float, np.floating, np.integer)


def check_step_inputs(p: VehicleParams, settings: MPCSettings, plant_x, W0, *, bank: float = 0.0, kappa=0.0,
                      y_ref: float = 0.0, psi_ref: float = 0.0, actuation=None) -> tuple:
    """(plant_x, W0, kappa, actuation) as float arrays, or ValueError naming what is wrong: the checks
    :func:`build_problem` makes on a step's measured inputs (shapes, finiteness, plausible states and
    actuation, bank, reference line, curvature)."""
    plant_x = np.asarray(plant_x, float)
    W0 = np.asarray(W0, float)
    names = plant_states(p)
    if plant_x.shape != (len(names),) or W0.shape != (8,):
        raise ValueError(f"plant state must have shape ({len(names)},) (order {names}) and W0 (8,) (order "
                         f"{ACTUATORS}), got {plant_x.shape} and {W0.shape}")
    # a sum is finite only if every term is (NaN and inf propagate); the elementwise test decides otherwise
    if not math.isfinite(plant_x.sum() + W0.sum()) and not (np.isfinite(plant_x).all() and np.isfinite(W0).all()):
        bad = [f"{n} = {v}" for n, v in zip(names, plant_x) if not math.isfinite(v)] + \
              [f"W0 {n} = {v}" for n, v in zip(ACTUATORS, W0) if not math.isfinite(v)]
        raise ValueError(f"plant state or actuation is not finite: {', '.join(bad)}")
    _check_state(names, plant_x)
    _check_actuation(p, W0)
    for what, v, limit in (("bank", bank, 0.8), ("y_ref", y_ref, 1e7), ("psi_ref", psi_ref, 1e4)):
        if not (isinstance(v, NUMBERS) and math.isfinite(v)):
            raise ValueError(f"{what} must be a finite number, got {v!r}")
        if abs(v) >= limit:
            raise ValueError(f"{what} must be within +-{limit:g}, got {v!r}")
    kap = np.asarray(kappa, float)
    if not (kap.ndim == 0 or kap.shape == (settings.N,)) or not np.isfinite(kap).all() or np.abs(kap).max() > 1.0:
        raise ValueError(f"kappa must be a finite curvature within +-1 1/m, scalar or ({settings.N},), got {kappa!r}")
    if actuation is not None:
        actuation = np.asarray(actuation, float)
        if actuation.shape != (8,) or not np.isfinite(actuation).all():
            raise ValueError(f"actuation must be 8 finite values (order {ACTUATORS}), got {actuation!r}")
        _check_actuation(p, actuation, "actuation")      # the actuators' measured positions
    return plant_x, W0, kap, actuation


def reference_rows(x_ref, n: int, N: int) -> np.ndarray:
    """The reference per stage (N, n) from a held (n,) or a per-stage (N, n) one; ValueError otherwise."""
    x_ref = np.asarray(x_ref, float)
    if x_ref.shape == (n,):
        x_ref = _repeat(x_ref.copy(), N)       # a copy: the caller's array may change after this step
    if x_ref.shape != (N, n) or not np.isfinite(x_ref).all():
        raise ValueError(f"x_ref must be finite with shape ({n},) or ({N}, {n}), got {x_ref.shape}")
    return x_ref


def build_problem(p: VehicleParams, settings: MPCSettings, plant_x: np.ndarray, W0: np.ndarray,
                  x_ref: np.ndarray, *, tire=None, bank: float = 0.0, kappa=0.0, y_ref: float = 0.0,
                  psi_ref: float = 0.0, previous_plan: tuple | None = None, measured_x: np.ndarray | None = None,
                  zoh=None, stage=None, actuation: np.ndarray | None = None, estimator=None) -> MPCProblem:
    """Build one step's MPC problem from the (measured) plant state.

    Parameters
    ----------
    p : VehicleParams
        The controller's vehicle model.
    settings : MPCSettings
        Horizon, weights, actuators, constraints.
    plant_x : ndarray
        Plant state the controller sees (``plant_states(p)`` order).
    W0 : ndarray
        Actuation held over the horizon, ACTUATORS order [N m, rad].
    x_ref : ndarray
        Reference, (n,) held or (N, n) per stage 1..N, in model state order.
    tire : tire law, optional
        The controller's tire model for linearization.
    bank : float
        Road bank [rad].
    kappa : float or ndarray
        Reference curvature [1/m] per stage (path model).
    y_ref, psi_ref : float
        Reference line offset [m] and heading [rad] for y / e_y, e_psi.
    previous_plan : (X, u, W0_prev) or (X, u), optional
        Previous step's predicted model states (N+1, n), its decisions (N, m) and
        the actuation they were increments about (its W0); required for
        ``linearization="trajectory"`` (the first step falls back to the paper
        mode).  Stage j is linearized where the previous plan put stage j + 1:
        at X[j + 1] and W0_prev + G u[j + 1].  Without W0_prev, u is taken as
        increments about this step's W0.  A previous plan that left a
        state-constraint band (it needed slack) is not linearized along: this
        step falls back to the paper mode (``info["linearization"]`` says so).
    zoh : callable, optional
        Exact ZOH (A, dt) -> (Ad, Gam) replacing scipy's augmented expm (see
        :func:`vehicle.discretize.discretize`).
    actuation : ndarray, optional
        What the actuators do now (8, ACTUATORS order), when it differs from W0 (a servo lags
        the command): the rate-aware plan's first steer rate is measured from it.
    stage : callable, optional
        (p, settings, plant_x, W0, tire, bank, x0) -> the first stage's (op, model,
        caps) as :func:`numpy_stage` returns them, or None to take the numpy path
        (the realtime controller passes its compiled ``realtime.kernel.stage``).
    estimator : StateEstimator, optional
        What the controller carries between steps (:class:`vehicle.disturbance.StateEstimator`):
        the commands on their way (the dead time's), the servo's angle and, with
        ``offset_free``, the filtered state and the disturbances.  Without it the dead time's
        actuation is W0 and the servo's angle ``actuation`` (else W0's).
    """
    plant_x, W0, kap, actuation = check_step_inputs(p, settings, plant_x, W0, bank=bank, kappa=kappa, y_ref=y_ref,
                                                   psi_ref=psi_ref, actuation=actuation)
    names = plant_states(p)
    u = check_speed(plant_x[names.index("u")])
    N = settings.N
    tire = tire or _default_tire(p)          # once here, not in every stage's operating point
    struct = model_structure(p, u, settings.variant, settings.path_model)
    states = struct.states
    n = len(states)
    st = _static(p, settings, states, u)
    decisions, G = st["decisions"], st["G"]
    x0 = model_state(p, plant_x, struct, y_ref=y_ref, psi_ref=psi_ref)

    mode = settings.linearization
    exact = mode.startswith("jacobian")

    def linearize(x_plant, W, x_caps, line_psi=0.0):
        """(op, model, caps) by the ``stage`` hook, else (or when it declines, or the plant's
        Jacobian is the model) by numpy."""
        out = stage(p, settings, x_plant, W, tire, bank, x_caps) if stage is not None and not exact else None
        return out or numpy_stage(p, settings, x_plant, W, tire, bank, x_caps, zoh, line_psi)
    op0, d0, caps = linearize(plant_x, W0, x0 if st["slip_caps"] else None, psi_ref)
    stages = [d0] * N
    stages_vary = False         # the stage models are d0's, or (along a plan) each its own
    base_mode = "jacobian" if exact else "paper"
    along = mode in ("trajectory", "jacobian_trajectory")
    if previous_plan is not None and np.shape(previous_plan[0])[1] != len(states):
        # a plan with servo or increment states: the vehicle's come first
        previous_plan = (np.asarray(previous_plan[0])[:, :len(states)],) + tuple(previous_plan[1:])
    if along and previous_plan is not None and _needed_slack(st, previous_plan[0]):
        # a plan that had to violate a state constraint predicts states the constraints exist to
        # keep the car out of (on the EV: wheel speeds beyond the slip band, where the tire's slip
        # stiffness is near zero); linearized there, the next plan is wilder still
        mode = f"{base_mode} (the previous plan needed slack)"
        previous_plan = None
    if along and previous_plan is not None:
        X_prev, u_prev = previous_plan[0], previous_plan[1]
        # the previous plan's absolute actuation: its decisions are increments about its own W0
        # (this step's W0 already holds its first increment)
        W_prev = np.asarray(previous_plan[2], float) if len(previous_plan) > 2 else W0
        stages, stages_vary = [d0], N > 1
        for j in range(1, N):
            # stage j of this horizon is stage j+1 of the previous one
            jj = min(j + 1, N - 1)
            xs = plant_state_from_model(p, states, X_prev[min(j + 1, N)], u)
            stages.append(linearize(xs, W_prev + G @ u_prev[jj], None)[1])
    elif along and mode == settings.linearization:
        mode = f"{base_mode} (no previous plan)"
    time_invariant = not stages_vary
    # the servo states and the disturbances' columns: the stages' continuous models augmented and held again
    servo = bool(settings.steer_time_constant) and any(d.startswith("steer") for d in decisions)
    Bdist = None
    lm0 = d0.model
    if servo or settings.offset_free:
        stages, Bdist, lm0 = _augmented_stages(p, settings, st, stages, time_invariant, servo, zoh)
    states_all = lm0.states
    n_all = len(states_all)
    if servo:
        held = W0 if actuation is None else actuation
        x0 = np.concatenate([x0, held[st["w_index"][servo_rows(decisions)]]])
    d_hat = None
    info_extra = {}
    if estimator is not None:
        x0, d_hat = estimator.update(lm0, x0, W0, float(bank), float(kap.flat[0]), actuation is not None, zoh)
        if d_hat is not None:
            info_extra["disturbance"] = d_hat
            info_extra["disturbance_names"] = estimator.names
    if settings.dead_time:
        # the commands already sent act for the dead time: the plan starts where they take the model
        pieces = estimator.pending() if estimator is not None else [(settings.dead_time, W0)]
        if not servo and actuation is not None and settings.steer_rate_max:
            # no servo in the model, but the steer the wheels hold now is known: over the dead time they
            # turn toward the commands at most at the rate limit, and the rate form starts where they get
            pieces, actuation = _rate_limited(pieces, actuation, settings.steer_rate_max)
        E_d = disturbance_columns(states_all, roll_sign_of(p)) if d_hat is not None else None
        x0 = propagate(lm0, x0, pieces, float(bank), float(kap.flat[0]), E_d, d_hat, zoh)
        info_extra["start_model"] = x0.copy()
    if time_invariant:  # read-only views: no copies on the realtime path
        d0a = stages[0]
        A, B, Ed = _repeat(d0a.Ad, N), _repeat(d0a.Ed @ st["TG"], N), _repeat(d0a.Ed, N)
        Dd0 = d0a.Dd if d_hat is None else d0a.Dd + Bdist[0] @ d_hat
        Dd, Cphi, Ckap = _repeat(Dd0, N), _repeat(d0a.Cd_phi, N), _repeat(d0a.Cd_kappa, N)
    else:
        A = np.stack([d.Ad for d in stages])
        B = np.stack([d.Bd @ G for d in stages])
        Ed = np.stack([d.Ed for d in stages])
        Dd = np.stack([d.Dd for d in stages])
        if d_hat is not None:
            Dd = Dd + np.einsum("kij,j->ki", Bdist, d_hat)
        Cphi = np.stack([d.Cd_phi for d in stages])
        Ckap = np.stack([d.Cd_kappa for d in stages])
    x_ref = reference_rows(x_ref, n, N)
    Q, R, P = st["Q"], st["R"], st["P"]
    H = st["H"]
    if n_all > n:               # the servo states: no weight, no constraint, their reference follows the target
        Q, P, H = _padded(Q, n_all), None if P is None else _padded(P, n_all), _padded_columns(H, n_all)
        wide = np.empty((N, n_all))
        wide[:, :n] = x_ref
        wide[:, n:] = W0[st["w_index"][servo_rows(decisions)]] if servo else 0.0
        x_ref = wide
    if P is None:
        P = solve_discrete_are(stages[0].Ad, stages[0].Bd @ G, Q, R)
    # input bounds on increments (paper eq. input constraints, MODEL_NOTES 4), about W0
    W_dec = W0[st["w_index"]]
    lo, hi = st["lo_abs"] - W_dec, st["hi_abs"] - W_dec
    tq = st["torque_rows"]
    if tq.size:
        wheel = st["torque_wheels"]
        Q0 = W_dec[tq]
        if settings.friction_circle:
            circle = caps[2] if caps is not None else friction_circle_torque(p, op0.tires.F_z, op0.tires.F_y)
            lo[tq] = np.maximum(lo[tq], -circle[wheel] - Q0)
            hi[tq] = np.minimum(hi[tq], circle[wheel] - Q0)
        if caps is not None:
            lo[tq] = np.maximum(lo[tq], -caps[1][wheel] - Q0)
            hi[tq] = np.minimum(hi[tq], caps[0][wheel] - Q0)
    if np.any(lo > hi):
        i = int(np.argmax(lo > hi))
        raise SettingsError(f"input bounds of {decisions[i]} are empty: [{lo[i]:.6g}, {hi[i]:.6g}] about W0")
    kappa = np.full(N, float(kap)) if kap.ndim == 0 else kap.copy()   # kap: checked above, (N,) or scalar
    parts = dict(states=states_all, decisions=decisions, constraint_names=st["names"], N=N, dt=settings.dt,
                 A=A, B=B, Ed=Ed, Dd=Dd, Cphi=Cphi, Ckap=Ckap, x0=x0, x_ref=x_ref, Q=Q, R=R, P=P,
                 u_lb=lo, u_ub=hi, H=H, h_lb=st["h_lb"], h_ub=st["h_ub"], rho=st["rho"], G=G, W0=W0,
                 bank=float(bank), kappa=kappa, rho_quadratic=st["rho_quadratic"],
                 info={"linearization": mode, "speed": u, "tires": op0.tires, "time_invariant": time_invariant,
                       "start_x": plant_x, "vehicle_states": n, **info_extra})
    if servo:
        parts["info"]["servo"] = {"rows": servo_rows(decisions), "states": np.arange(n, n_all),
                                  "time_constant": settings.steer_time_constant, "model": lm0}
    if Bdist is not None:
        parts["info"]["disturbance_map"] = Bdist[0]
    if settings.steer_rate_max:
        # with a servo model the increments start at the last command (W0): the servo state holds the lag
        applied = W0 if (actuation is None or servo) else actuation
        _rate_form(parts, settings, st, applied, time_invariant, p)
    if settings.offset_free:
        _target(parts, settings, time_invariant)
    return build_frozen(MPCProblem, **parts)


def _padded(M: np.ndarray, n: int) -> np.ndarray:
    """M (k, k) in the top left corner of zeros (n, n)."""
    out = np.zeros((n, n))
    out[:M.shape[0], :M.shape[1]] = M
    return out


def _padded_columns(M: np.ndarray, n: int) -> np.ndarray:
    """M (c, k) with zero columns to n."""
    out = np.zeros((M.shape[0], n))
    out[:, :M.shape[1]] = M
    return out


def _rate_limited(pieces: list, actuation: np.ndarray, rate: float, h: float = 5e-3) -> tuple[list, np.ndarray]:
    """(pieces, actuation at their end): the steers of ``pieces`` as a rate-limited follower starting at
    ``actuation`` turns them (exact mean over sub-pieces of at most h [s]); the torques as commanded."""
    steer = np.arange(1, 8, 2)
    delta = np.asarray(actuation, float)[steer]
    out = []
    for span, W in pieces:
        n = max(1, int(math.ceil(span / h - 1e-9)))
        for _ in range(n):
            delta, mean = servo(delta, np.asarray(W, float)[steer], 0.0, rate, span / n)
            Wm = np.array(W, float)
            Wm[steer] = mean
            out.append((span / n, Wm))
    end = np.array(actuation, float)
    end[steer] = delta
    return out, end


def _augmented_stages(p, settings, st, stages, time_invariant, servo: bool, zoh):
    """(stage models with the servo states, the disturbances' held columns per stage (N, n, n_d) or None,
    the first stage's continuous model), each distinct stage held once."""
    decisions = st["decisions"]
    out, cols, memo = [], [], {}
    for d in stages:
        hit = memo.get(id(d))
        if hit is None:
            lm = with_servo(d.model, settings.steer_time_constant, st["G"], st["w_index"], decisions) if servo \
                else d.model
            E_d = disturbance_columns(lm.states, roll_sign_of(p)) if settings.offset_free else None
            hit = memo[id(d)] = discretize_held(lm, settings.dt, E_d, settings.discretization, zoh)
        out.append(hit[0])
        cols.append(hit[1])
    Bdist = np.stack(cols) if settings.offset_free else None
    return out, Bdist, out[0].model


def _target(parts: dict, settings: MPCSettings, time_invariant: bool) -> None:
    """The offset-free target (:mod:`vehicle.targets`) as the stages' reference, in place."""
    from .targets import default_outputs, steady_targets
    states = parts["states"]
    names = settings.offset_free_outputs or default_outputs(states)
    unknown = [o for o in names if o not in states]
    if unknown:
        raise SettingsError(f"offset_free_outputs {unknown} are not states of the model {states}")
    tracked = np.array([states.index(o) for o in names])
    N, n, m = parts["N"], len(states), len(parts["decisions"])
    c = _affine_of(parts, time_invariant)
    rate = parts["info"].get("rate")
    if rate:        # the increment states within their bounds
        rows = rate["rows"]
        bounded = parts["info"]["vehicle_states"] + len(parts["info"].get("servo", {}).get("states", ())) + np.arange(rows.size)
        lo, hi = rate["increment_lb"], rate["increment_ub"]
    else:
        bounded, lo, hi = n + np.arange(m), parts["u_lb"], parts["u_ub"]
    pose = np.array([i for i, s in enumerate(states) if s in POSE], dtype=int)
    targets, clipped = steady_targets(parts["A"], parts["B"], c, np.asarray(parts["x_ref"], float), parts["Q"],
                                      parts["R"], tracked, lo, hi, bounded, time_invariant, pose)
    parts["info"]["reference"] = parts["x_ref"]
    parts["info"]["target_clipped"] = clipped
    parts["x_ref"] = targets


def _affine_of(parts: dict, time_invariant: bool) -> np.ndarray:
    """The stages' affine terms c_j (N, n) of a problem under construction."""
    if time_invariant:
        return (parts["Ed"][0] @ parts["W0"] + parts["Dd"][0] + parts["Cphi"][0] * parts["bank"]
                + np.multiply.outer(parts["kappa"], parts["Ckap"][0]))
    return (np.einsum("kij,j->ki", parts["Ed"], parts["W0"]) + parts["Dd"] + parts["Cphi"] * parts["bank"]
            + parts["Ckap"] * parts["kappa"][:, None])


def _rate_form(parts: dict, settings: MPCSettings, st: dict, actuation: np.ndarray, time_invariant: bool,
               p: VehicleParams) -> None:
    """The rate-aware form of a step's problem, in place (see ``MPCSettings.steer_rate_max``).

    For the steer decisions (rows r): state s = the previous stage's increment, s_0 = the applied
    steer less W0; decision d = the stage's change, |d| <= rate dt; the vehicle sees s + d.
    x+ = A x + B_r (s + d) + B_o u_o,  s+ = s + d:  A' = [[A, B_r], [0, I]],  B' = [[B_r, B_o], [I, 0]]
    (columns in the decisions' order).  R on the increments becomes a state weight on s (stages
    1..N, as R weighed u_0..u_{N-1}); the absolute bounds become state constraints on s.
    """
    decisions = parts["decisions"]
    rows = np.array([i for i, d in enumerate(decisions) if d.startswith("steer")], dtype=int)
    if not rows.size:
        raise SettingsError(f"steer_rate_max needs a steer decision; the decisions are {decisions}")
    N, n, m, r = parts["N"], len(parts["states"]), len(decisions), rows.size
    dt = parts["dt"]
    A, B = parts["A"], parts["B"]

    def augment(Aj, Bj):
        A2 = np.zeros((n + r, n + r))
        A2[:n, :n] = Aj
        A2[:n, n:] = Bj[:, rows]
        A2[n:, n:] = np.eye(r)
        B2 = np.zeros((n + r, m))
        B2[:n] = Bj
        B2[n:, rows] = np.eye(r)
        return A2, B2

    pad = lambda X: np.concatenate([X, np.zeros(X.shape[:-1] + (r,))], axis=-1)     # noqa: E731
    if time_invariant:
        A2, B2 = augment(A[0], B[0])
        parts["A"], parts["B"] = _repeat(A2, N), _repeat(B2, N)
        Ed = np.zeros((n + r, 8))
        Ed[:n] = parts["Ed"][0]
        parts["Ed"] = _repeat(Ed, N)
        for k in ("Dd", "Cphi", "Ckap"):
            parts[k] = _repeat(pad(parts[k][0]), N)
    else:
        pairs = [augment(A[j], B[j]) for j in range(N)]
        parts["A"], parts["B"] = np.stack([a for a, _ in pairs]), np.stack([b for _, b in pairs])
        Ed = np.zeros((N, n + r, 8))
        Ed[:, :n] = parts["Ed"]
        parts["Ed"] = Ed
        for k in ("Dd", "Cphi", "Ckap"):
            parts[k] = pad(parts[k])
    W_dec = parts["W0"][st["w_index"]]
    applied = actuation[st["w_index"]][rows] - W_dec[rows]
    parts["x0"] = np.concatenate([parts["x0"], applied])
    parts["x_ref"] = pad(parts["x_ref"])
    R = parts["R"]
    R_inc = np.diag(R)[rows]
    R2 = R.copy()
    R2[rows, rows] = np.maximum(settings.steer_rate_weight / dt**2, 1e-6 * R_inc)
    Q2, P2 = np.zeros((n + r, n + r)), np.zeros((n + r, n + r))
    Q2[:n, :n], Q2[n:, n:] = parts["Q"], np.diag(R_inc)
    lo, hi = parts["u_lb"].copy(), parts["u_ub"].copy()
    bound_lo, bound_hi = lo[rows], hi[rows]
    lo[rows], hi[rows] = -settings.steer_rate_max * dt, settings.steer_rate_max * dt
    if isinstance(settings.P, str) and settings.P == "dare":
        P2 = solve_discrete_are(parts["A"][0], parts["B"][0], Q2, R2)
    else:
        P2[:n, :n], P2[n:, n:] = parts["P"], np.diag(R_inc)
    c0 = len(parts["h_lb"])
    H2 = np.zeros((c0 + r, n + r))
    H2[:c0, :n] = parts["H"]
    H2[c0:, n:] = np.eye(r)
    h_lb, h_ub = np.concatenate([parts["h_lb"], bound_lo]), np.concatenate([parts["h_ub"], bound_hi])
    names = tuple(f"bound_{decisions[i]}" for i in rows)
    if "front_slip" in settings.constraints:
        # alpha_f = delta - (v_y + l_f r)/u on each front steer: W0's steer plus its increment state
        states, u = parts["states"], parts["info"]["speed"]
        extra, lo_f, hi_f, fnames = [], [], [], []
        servo = parts["info"].get("servo")
        for j, i in enumerate(rows):
            if decisions[i] not in ("steer_front", "steer_fl", "steer_fr"):
                continue
            row = np.zeros(n + r)
            row[states.index("v_y")], row[states.index("r")] = -1.0 / u, -p.l_f / u
            if servo is not None:          # the servo's angle is what the tire sees
                row[servo["states"][j]] = 1.0
                delta0 = 0.0
            else:                          # W0's steer plus its increment state
                row[n + j] = 1.0
                delta0 = W_dec[i]
            extra.append(row)
            lo_f.append(-p.alpha_front_max - delta0)
            hi_f.append(p.alpha_front_max - delta0)
            fnames.append(f"front_slip_{decisions[i].removeprefix('steer_')}")
        H2 = np.vstack([H2] + extra)
        h_lb, h_ub = np.concatenate([h_lb, lo_f]), np.concatenate([h_ub, hi_f])
        bound_lo, bound_hi = np.concatenate([bound_lo, np.full(len(lo_f), -p.alpha_front_max)]), \
            np.concatenate([bound_hi, np.full(len(hi_f), p.alpha_front_max)])
        names += tuple(fnames)
    scale = np.maximum(np.maximum(np.abs(bound_lo), np.abs(bound_hi)), 1e-9)
    rho = np.concatenate([parts["rho"], settings.slack_penalty / scale])
    rq = parts["rho_quadratic"]
    if rq is not None:
        rq = np.concatenate([rq, settings.slack_quadratic * settings.slack_penalty / scale**2])
    parts.update(states=parts["states"] + tuple(f"increment_{decisions[i]}" for i in rows),
                 constraint_names=parts["constraint_names"] + names,
                 Q=Q2, R=R2, P=P2, u_lb=lo, u_ub=hi, H=H2, h_lb=h_lb, h_ub=h_ub, rho=rho, rho_quadratic=rq)
    parts["info"].setdefault("vehicle_states", n)
    parts["info"]["rate"] = {"rows": rows, "applied": applied, "increment_lb": bound_lo[:r], "increment_ub": bound_hi[:r],
                             "R_increment": R_inc, "R_rate": np.diag(R2)[rows], "rate_max": settings.steer_rate_max}


#: Largest magnitude of each plant state a controller accepts [SI]: beyond them the number is no
#: car's state (a position of 1e30 m, a roll of 2 rad), whatever produced it.
STATE_LIMITS = {"x": 1e7, "y": 1e7, "psi": 1e4, "u": 150.0, "v_y": 150.0, "r": 50.0, "phi": math.pi / 2,
                "phi_dot": 50.0, "omega_fl": 1e4, "omega_fr": 1e4, "omega_rl": 1e4, "omega_rr": 1e4}


@lru_cache(maxsize=16)
def _state_limits(names: tuple) -> np.ndarray:
    out = np.array([STATE_LIMITS[n] for n in names])
    out.setflags(write=False)
    return out


def _check_state(names: tuple, x: np.ndarray) -> None:
    lim = _state_limits(names)
    if np.any(np.abs(x) > lim):
        i = int(np.argmax(np.abs(x) > lim))
        raise ValueError(f"plant state {names[i]} = {x[i]:.6g} is beyond any car's (|{names[i]}| <= {lim[i]:g})")


def clip_command(p: VehicleParams, W: np.ndarray) -> np.ndarray:
    """A command within the actuators' limits (steer +-delta_max, torque Q_min..Q_max): a solver's
    answer meets its bounds to its tolerance only, and no actuator goes past its own."""
    lo, hi, _, _ = _actuator_limits(p)
    return np.minimum(np.maximum(np.asarray(W, float), lo), hi)


@lru_cache(maxsize=64)
def _actuator_limits(p: VehicleParams):
    """(lo, hi, lo with tolerance, hi with tolerance) in ACTUATORS order (read-only)."""
    tol_s = 1e-6 * p.delta_max
    tol_q = 1e-6 * max(1.0, abs(p.Q_max), abs(p.Q_min))
    lo, hi = np.tile([p.Q_min, -p.delta_max], 4), np.tile([p.Q_max, p.delta_max], 4)
    tol = np.tile([tol_q, tol_s], 4)
    out = (lo, hi, lo - tol, hi + tol)
    for a in out:
        a.setflags(write=False)
    return out


def _check_actuation(p: VehicleParams, W0: np.ndarray, what: str = "W0") -> None:
    """W0 (the command applied) or the actuators' measured positions (``what = "actuation"``) within
    the vehicle's actuator limits (to 1e-6 of them); a value beyond them would be held over the horizon
    and passed on (a steer of 1e30 rad is no car's)."""
    _, _, lo, hi = _actuator_limits(p)
    if (W0 >= lo).all() and (W0 <= hi).all():
        return
    steer, torque = W0[1::2], W0[0::2]
    for i, w in enumerate(WHEELS):
        if not lo[2 * i + 1] <= steer[i] <= hi[2 * i + 1]:
            raise ValueError(f"{what} steer_{w} = {steer[i]:.6g} rad is beyond the vehicle's delta_max = "
                             f"{p.delta_max} rad")
        if not lo[2 * i] <= torque[i] <= hi[2 * i]:
            raise ValueError(f"{what} torque_{w} = {torque[i]:.6g} N m is outside [Q_min, Q_max] = "
                             f"[{p.Q_min}, {p.Q_max}] N m")


def _needed_slack(st: dict, X_prev) -> bool:
    """Whether a previous plan's predicted states X_prev[1:] leave a state-constraint band by more
    than 0.1 % of the bound's scale (the plan used slack; an iterative solver's tolerance is far
    below that)."""
    X = np.asarray(X_prev, float)[1:]
    h = X @ st["H"].T
    scale = np.maximum(np.maximum(np.abs(st["h_lb"]), np.abs(st["h_ub"])), 1e-12)
    over = np.maximum(h - st["h_ub"], st["h_lb"] - h) / scale
    return bool(over.size and over.max() > 1e-3)


def slip_limit_torques(p: VehicleParams, tire, alpha, F_z) -> tuple[np.ndarray, np.ndarray]:
    """(driving, braking) torque magnitudes [N m] per wheel that hold the wheel at the slip limit.

    R_w F_x at the longitudinal slip lambda_max: driving kappa = (R_w w - v)/(R_w w)
    = lambda_max is sigma = lambda_max/(1 - lambda_max); braking kappa = (R_w w - v)/v
    = -lambda_max is sigma = -lambda_max (MODEL_NOTES 4's band on w).
    """
    lam = p.lambda_max
    alpha, F_z = np.asarray(alpha, float), np.asarray(F_z, float)
    a4, f4 = alpha.reshape(-1, 4), F_z.reshape(-1, 4)          # rows of the four wheels (per-wheel tire laws)
    k = a4.shape[0]
    sigma = np.concatenate([np.full((k, 4), lam / (1 - lam)), np.full((k, 4), -lam)])
    fx, _ = tire.forces(np.vstack([a4, a4]), sigma, np.vstack([f4, f4]))    # one call, both sides
    fx = p.R_w * np.abs(fx)
    return fx[:k].reshape(alpha.shape), fx[k:].reshape(alpha.shape)


@lru_cache(maxsize=16)
def _default_tire(p: VehicleParams):
    """The vehicle file's tire law, made once per vehicle."""
    from .tires import make_tire
    return make_tire(p)


def _repeat(a: np.ndarray, N: int) -> np.ndarray:
    """A read-only (N,) + a.shape view repeating ``a`` (np.broadcast_to, at a fifth of its cost)."""
    a = np.ascontiguousarray(a)
    out = np.ndarray((N,) + a.shape, dtype=a.dtype, buffer=a, strides=(0,) + a.strides)
    out.setflags(write=False)
    return out


def paper_settings(p: VehicleParams, **changes) -> MPCSettings:
    """The paper's MPC for a vehicle (Tables II and IV, MODEL_NOTES 5), with changes.

    General EV: N = 10, dt = 0.1 s, Q = I with 1e5 on r, R = I, torque
    vectoring, all four state constraints.  Dallara: N = 50, dt = 0.05 s,
    Q = diag(30, 10, 10, 20, 5), R = 100, P = Q, tied front steer, rear-slip
    and yaw-rate constraints (6-state path form: Q gains 30 on e_psi).
    """
    if p.model == "general_ev":
        base = dict(N=10, dt=0.1, Q=(1.0, 1e5, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0), R=(1.0,) * 4, P="Q",
                    actuators="torque_vectoring", constraints=("rear_slip", "yaw_rate", "rollover", "wheel_speed"))
    else:
        path = changes.get("path_model", False)
        base = dict(N=50, dt=0.05, Q=(30.0, 30.0, 10.0, 10.0, 20.0, 5.0) if path else (30.0, 10.0, 10.0, 20.0, 5.0),
                    R=(100.0,), P="Q", actuators="front_steer", constraints=("rear_slip", "yaw_rate"))
    base.update(changes)
    return MPCSettings(**base)
