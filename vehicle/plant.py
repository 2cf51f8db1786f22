"""Nonlinear double-track plant with roll, road bank and (EV) wheel spin.

Model card
----------
States (``plant_states(p)``): pose ``x, y, psi`` [m, m, rad] in the road
plane, ``u, v_y`` [m/s], ``r`` [rad/s], ``phi`` [rad] (ISO: right side down
positive), ``phi_dot`` [rad/s], and for the general EV the wheel speeds
``omega_fl..omega_rr`` [rad/s].
Inputs (``ACTUATORS``): ``torque_i`` [N m] and ``steer_i`` [rad] per wheel.
Environment: road bank ``bank`` [rad] (positive: left side low, gravity pulls
toward +y), friction scale, and whether an ideal speed controller holds u.

Equations (MODEL_NOTES 1-2 generalised to large angles, ISO roll sign):

* corner kinematics: alpha_i = delta_i - atan((v_y + a_i r)/(u - s_i r)),
  sigma_i from the wheel-centre speed along the wheel (EV; 0 for the VHS car);
* tire forces from the selected law at loads with lateral transfer m g RI;
* F = L_c R(delta) f;  m (u_dot - v_y r) = F_X (or u_dot = 0 when held);
* with a' = v_y_dot + u r - g sin(bank):
  m a' - m_s h_s phi_ddot = F_Y,
  I_xx phi_ddot - m_s h_s a' = -k_phi phi - c_phi phi_dot + m_s g cos(bank) h_s sin(phi);
* I_zz r_dot = M_Z;  I_w omega_dot_i = Q_i - R_w f_x,i (EV);
* x_dot = u cos psi - v_y sin psi,  y_dot = u sin psi + v_y cos psi,  psi_dot = r.

The right-hand side is written once against a math-ops namespace
(:mod:`vehicle.ops`): floats here, Pyomo expressions in the NMPC.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, is_dataclass
from functools import lru_cache

import numpy as np

from .derived import normal_loads, slip_angles, slip_ratios
from .geometry import ACTUATORS, WHEELS, lateral_offsets, longitudinal_offsets
from .ops import SCALAR, MathOps
from .params import GRAVITY, VehicleParams

POSE = ("x", "y", "psi")
BODY = ("u", "v_y", "r", "phi", "phi_dot")
OMEGAS = tuple(f"omega_{w}" for w in WHEELS)


def plant_states(p: VehicleParams) -> tuple[str, ...]:
    """Ordered plant state names for a vehicle (wheel speeds for the EV only)."""
    return POSE + BODY + (OMEGAS if p.model == "general_ev" else ())


@dataclass(frozen=True, kw_only=True)
class Environment:
    """Road and speed-control conditions of a simulation.

    Parameters
    ----------
    bank : float
        Road bank angle [rad]; positive lowers the left side.
    hold_speed : bool
        An ideal speed controller holds u constant (the paper's assumption).
    """

    bank: float = 0.0
    hold_speed: bool = True


def corner_forces(state: dict, inputs: dict, p: VehicleParams, tire, env: Environment, ops: MathOps = SCALAR) -> dict:
    """Per-wheel slip, loads and tire forces, and the body forces F_X, F_Y, M_Z.

    Returns a dict with keys ``alpha_i, sigma_i, F_z_i, f_x_i, f_y_i`` for
    each wheel and ``F_X, F_Y, M_Z`` [N, N, N m].
    """
    u, v_y, r = state["u"], state["v_y"], state["r"]
    steer = {w: inputs[f"steer_{w}"] for w in WHEELS}
    alpha = slip_angles(p, u, v_y, r, steer, ops)
    if p.model == "general_ev":
        omega = {w: state[f"omega_{w}"] for w in WHEELS}
        sigma = slip_ratios(p, u, v_y, r, steer, omega, ops)
    else:
        sigma = {w: 0.0 for w in WHEELS}
    loads = normal_loads(p, state["phi"], state["phi_dot"], env.bank, ops)
    a, s = longitudinal_offsets(p), lateral_offsets(p)
    out = {"F_X": 0.0, "F_Y": 0.0, "M_Z": 0.0}
    for i, w in enumerate(WHEELS):
        f_x, f_y = tire.wheel(i).forces(alpha[w], sigma[w], loads[w], ops)
        c, sn = ops.cos(steer[w]), ops.sin(steer[w])
        Fx = c * f_x - sn * f_y
        Fy = sn * f_x + c * f_y
        out["F_X"] = out["F_X"] + Fx
        out["F_Y"] = out["F_Y"] + Fy
        out["M_Z"] = out["M_Z"] + a[w] * Fy - s[w] * Fx
        out.update({f"alpha_{w}": alpha[w], f"sigma_{w}": sigma[w], f"F_z_{w}": loads[w],
                    f"f_x_{w}": f_x, f"f_y_{w}": f_y})
    return out


def plant_rhs(state: dict, inputs: dict, p: VehicleParams, tire, env: Environment, ops: MathOps = SCALAR) -> dict:
    """Time derivatives of the plant states, keyed by state name."""
    f = corner_forces(state, inputs, p, tire, env, ops)
    u, v_y, r, psi = state["u"], state["v_y"], state["r"], state["psi"]
    phi, phi_dot = state["phi"], state["phi_dot"]
    mh = p.m_s * p.h_s
    scalar_bank = isinstance(env.bank, (int, float))
    cos_b, sin_b = (math.cos(env.bank), math.sin(env.bank)) if scalar_bank else (ops.cos(env.bank), ops.sin(env.bank))
    roll_rhs = -p.k_phi * phi - p.c_phi * phi_dot + p.m_s * GRAVITY * cos_b * p.h_s * ops.sin(phi)
    D = p.roll_denominator
    a_lat = (p.I_xx_roll * f["F_Y"] + mh * roll_rhs) / D
    phi_ddot = (mh * f["F_Y"] + p.m * roll_rhs) / D
    d = {
        "x": u * ops.cos(psi) - v_y * ops.sin(psi),
        "y": u * ops.sin(psi) + v_y * ops.cos(psi),
        "psi": r,
        "u": 0.0 if env.hold_speed else f["F_X"] / p.m + v_y * r,
        "v_y": a_lat - u * r + GRAVITY * sin_b,
        "r": f["M_Z"] / p.I_zz,
        "phi": phi_dot,
        "phi_dot": phi_ddot,
    }
    if p.model == "general_ev":
        for w in WHEELS:
            d[f"omega_{w}"] = (inputs[f"torque_{w}"] - p.R_w * f[f"f_x_{w}"]) / p.I_w
    return d


class Plant:
    """Fixed-step RK4 simulation of the nonlinear plant (latstab's own implementation of the
    plant interface, :mod:`vehicle.plant_interface`; its state is ``plant_states(params)``).

    Parameters
    ----------
    params : VehicleParams
        The plant's vehicle (may differ from the controller's: model error).
    tire : tire law
        From :func:`vehicle.tires.make_tire`.
    env : Environment
        Bank and speed control.
    max_step : float, optional
        Longest RK4 step [s]; :meth:`step` splits dt into equal substeps no
        longer than this.  Default: 1 ms for the EV (its wheel-spin pole is
        near -500 1/s at 80 km/h and RK4 needs h |lambda| well below 2.8),
        5 ms for the VHS car.
    """

    def __init__(self, params: VehicleParams, tire, env: Environment | None = None, max_step: float | None = None,
                 engine: str = "compiled"):
        if max_step is None:
            max_step = 1e-3 if params.model == "general_ev" else 5e-3
        if not (isinstance(max_step, (int, float)) and 0 < max_step < float("inf")):
            raise ValueError(f"max_step must be a positive time in s, got {max_step!r}")
        if engine not in ENGINES:
            raise ValueError(f"engine must be one of {ENGINES}, got {engine!r}")
        self.params, self.tire, self.env, self.max_step = params, tire, env or Environment(), float(max_step)
        self.states = plant_states(params)
        self.name = f"latstab ({type(tire).__name__.removesuffix('Tire').lower()} tires)"
        # the compiled functions are cached per vehicle and tire: an object that cannot key the
        # cache (a user's tire law) is integrated in Python floats
        self._compiled = engine == "compiled" and _hashable(params, tire)

    @property
    def engine(self) -> str:
        """What integrates the equations: ``"c"`` (generated C), ``"vm"`` (CasADi's virtual machine,
        where no C compiler exists) or ``"python"`` (Python floats, the oracle)."""
        return _diagnostics_function(self.params, self.tire)[0].engine if self._compiled else "python"

    def reset(self, start, env: Environment | None = None) -> np.ndarray:
        """The state at t = 0 from a :class:`vehicle.plant_interface.Start` (the interface's reset)."""
        if env is not None:
            self.env = env
        vals = {"u": start.speed, "v_y": start.v_y, "r": start.r, "phi": start.phi, "psi": start.psi}
        if start.omega is not None:
            vals.update({k: start.omega for k in OMEGAS if k in self.states})
        return self.state_vector(**vals)

    def measure(self, x: np.ndarray) -> dict:
        """The state by name: it is already in the interface's conventions."""
        return dict(zip(self.states, (float(v) for v in x)))

    def report(self, x: np.ndarray, w: np.ndarray, env: Environment | None = None) -> dict:
        """Slip angles, loads, lateral forces, slip ratios (EV) and RI at state x, input w."""
        from .derived import rollover_index
        if env is not None:
            self.env = env
        d = self.diagnostics(x, w)
        out = {}
        for wh in WHEELS:
            out[f"alpha_{wh}"], out[f"F_z_{wh}"], out[f"F_y_{wh}"] = d[f"alpha_{wh}"], d[f"F_z_{wh}"], d[f"f_y_{wh}"]
            if self.params.model == "general_ev":
                out[f"sigma_{wh}"] = d[f"sigma_{wh}"]
        state = dict(zip(self.states, x))
        out["RI"] = float(rollover_index(self.params, state["phi"], state["phi_dot"]))
        return out

    def rhs_vector(self, x: np.ndarray, w: np.ndarray) -> np.ndarray:
        """State derivative as an array in ``self.states`` order; w in ACTUATORS order."""
        state = dict(zip(self.states, (float(v) for v in x)))
        inputs = dict(zip(ACTUATORS, (float(v) for v in w)))
        d = plant_rhs(state, inputs, self.params, self.tire, self.env, SCALAR)
        return np.array([d[n] for n in self.states])

    def step(self, x: np.ndarray, w: np.ndarray, dt: float, env: Environment | None = None) -> np.ndarray:
        """Advance x by dt [s] with actuation w held (zero-order hold), on ``env`` if given."""
        if env is not None:
            self.env = env
        x = np.asarray(x, dtype=float)
        w = np.asarray(w, dtype=float)
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(w))):
            raise ValueError(f"plant state or input is not finite: x={x}, w={w}")
        if not (dt > 0 and np.isfinite(dt)):
            raise ValueError(f"dt must be a positive time in s, got {dt!r}")
        if x[self.states.index("u")] <= 0:            # a reversing or standing car: the slip angles divide by u
            raise ValueError(f"plant step from a forward speed u = {x[self.states.index('u')]:g} m/s: the model "
                             "needs u > 0 (the slip angles divide by it)")
        substeps = max(1, int(np.ceil(dt / self.max_step - 1e-9)))
        h = dt / substeps
        x0 = x
        if self._compiled:
            fn, theta = _step_function(self.params, self.tire, bool(self.env.hold_speed), substeps)
            x = np.asarray(fn(x, w, float(self.env.bank), h, *theta)[0], dtype=float).reshape(-1)
        else:
            try:
                with np.errstate(all="ignore"):
                    for _ in range(substeps):
                        k1 = self.rhs_vector(x, w)
                        k2 = self.rhs_vector(x + 0.5 * h * k1, w)
                        k3 = self.rhs_vector(x + 0.5 * h * k2, w)
                        k4 = self.rhs_vector(x + h * k3, w)
                        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            except ArithmeticError:          # Python floats: a division by zero, an overflow
                x = np.full_like(x0, np.nan)
        if not np.all(np.isfinite(x)):
            u = float(x0[self.states.index("u")])
            why = (f"the forward speed u = {u:g} m/s: the slip angles divide by it, the model needs u > 0"
                   if u <= 0 else "the state left the range the model can integrate (a smaller max_step?)")
            raise ValueError(f"plant step gave a non-finite state from x={x0}, w={w}: {why}")
        return x

    def diagnostics(self, x: np.ndarray, w: np.ndarray) -> dict:
        """Slip angles, slip ratios, loads and forces at state x, input w (floats)."""
        if self._compiled:
            fn, theta = _diagnostics_function(self.params, self.tire)
            vals = fn(x, w, float(self.env.bank), *theta)[0]
            return dict(zip(DIAGNOSTICS, (float(v) for v in vals)))
        state = dict(zip(self.states, (float(v) for v in x)))
        inputs = dict(zip(ACTUATORS, (float(v) for v in w)))
        return corner_forces(state, inputs, self.params, self.tire, self.env, SCALAR)

    def state_vector(self, **values: float) -> np.ndarray:
        """A state array from named values; unnamed states are 0.

        For the EV, unnamed wheel speeds default to rolling without slip, u/R_w.
        """
        unknown = set(values) - set(self.states)
        if unknown:
            raise ValueError(f"unknown plant state(s) {sorted(unknown)}; states are {self.states}")
        x = dict.fromkeys(self.states, 0.0)
        x.update(values)
        for w in WHEELS:
            key = f"omega_{w}"
            if key in x and key not in values:
                x[key] = x["u"] / self.params.R_w
        return np.array([float(x[n]) for n in self.states])


#: the plant's engines: its equations as one compiled function, or Python floats (the oracle)
ENGINES = ("compiled", "python")
#: the quantities :meth:`Plant.diagnostics` returns, in the compiled function's output order
DIAGNOSTICS = tuple(f"{q}_{w}" for w in WHEELS for q in ("alpha", "sigma", "F_z", "f_x", "f_y")) + ("F_X", "F_Y", "M_Z")


def _hashable(*objs) -> bool:
    try:
        for o in objs:
            hash(o)
    except TypeError:
        return False
    return True


def symbolic_rhs(p: VehicleParams, tire, hold_speed: bool):
    """:func:`plant_rhs` on CasADi symbols: rhs(x list, w list, bank) -> derivatives in
    ``plant_states(p)`` order (the one model the compiled functions are generated from)."""
    from .ops import casadi_ops
    cops, names = casadi_ops(), plant_states(p)

    def rhs(x, w, bank):
        env = Environment(bank=bank, hold_speed=hold_speed)
        d = plant_rhs(dict(zip(names, x)), dict(zip(ACTUATORS, w)), p, tire, env, cops)
        return [d[n] for n in names]
    return rhs


# --- the vehicle's and tire's numbers as inputs of the compiled functions ---------------------------
# A function with the parameters baked in as constants would be generated and compiled again for every
# vehicle a sweep's model error makes (0.3-0.4 s of C compiler a closed loop); with them as its last
# input there is one function per structure: the vehicle kind, tire law and their non-numeric fields.

def _width(v) -> int:
    """How many parameter inputs a field's value is: 1 for a float, its length for a tuple of
    floats (per-wheel values), 0 for anything else (kept as it is)."""
    if isinstance(v, float):
        return 1
    if isinstance(v, tuple) and v and all(isinstance(e, float) for e in v):
        return len(v)
    return 0


def _layout(obj):
    """A frozen dataclass's structure as the compiled functions see it (its type, each numeric field's
    width, every other compared field's value); None where it is not a dataclass or cannot key a cache."""
    if not is_dataclass(obj) or isinstance(obj, type):
        return None
    parts = [type(obj).__module__, type(obj).__qualname__]
    for f in fields(obj):
        v = getattr(obj, f.name)
        k = _width(v)
        if k or f.compare:
            parts.append((f.name, ("#", k) if k else v))
    key = tuple(parts)
    return key if _hashable(key) else None


def _numbers(obj) -> list[float]:
    """The numeric fields' values in field order (a tuple's entries in turn)."""
    out = []
    for f in fields(obj):
        v = getattr(obj, f.name)
        if _width(v):
            out += [float(e) for e in v] if isinstance(v, tuple) else [float(v)]
    return out


def _with_numbers(obj, numbers):
    """A copy of ``obj`` whose numeric fields are taken, in field order, from the iterator ``numbers``
    (CasADi symbols): built without ``__init__``, whose range checks a symbol cannot pass."""
    new = object.__new__(type(obj))
    for f in fields(obj):
        v = getattr(obj, f.name)
        k = _width(v)
        if k:
            v = next(numbers) if not isinstance(v, tuple) else tuple(next(numbers) for _ in range(k))
        object.__setattr__(new, f.name, v)
    return new


#: each structure of (p, tire) seen, as a small number (hashing the structure itself costs microseconds
#: a plant step)
_LAYOUT_IDS: dict = {}


@lru_cache(maxsize=256)
def plant_parameters(p: VehicleParams, tire):
    """(layout, numbers): the structure of (p, tire) as a number (equal for equal structures) and their
    numeric fields as one vector, the compiled functions' last input; (None, None) where they cannot
    be inputs (a tire that is not a dataclass)."""
    lp, lt = _layout(p), _layout(tire)
    if lp is None or lt is None:
        return None, None
    return _LAYOUT_IDS.setdefault((lp, lt), len(_LAYOUT_IDS)), np.array(_numbers(p) + _numbers(tire))


#: compiled plant functions by (kind, structure or (p, tire) where baked, options); see _compiled
_COMPILED: dict = {}


def _compiled(kind: str, p, tire, *options):
    """(compiled function ``kind`` of p and tire, the extra inputs to call it with): one function per
    structure with the numbers as its last input, built from the first p and tire of the structure;
    where they cannot be inputs (see :func:`plant_parameters`, or a law whose trace needs a number),
    one per (p, tire) with the numbers baked in, and no extra input."""
    from .ops import compile_function
    layout, numbers = plant_parameters(p, tire)
    if layout is not None:
        key = (kind, layout, *options)
        fn = _COMPILED.get(key)
        if fn is None:
            try:
                fn = compile_function(_BUILDERS[kind](p, tire, True, *options))
            except Exception:  # noqa: BLE001 - a law that branches on a number: baked in below
                fn = False
            _COMPILED[key] = fn
        if fn is not False:
            return fn, (numbers,)
    key = (kind, p, tire, *options)
    fn = _COMPILED.get(key)
    if fn is None:
        fn = _COMPILED[key] = compile_function(_BUILDERS[kind](p, tire, False, *options))
    return fn, ()


def _parametrized(p, tire, numbers: tuple):
    """(p, tire) themselves where a traced function has no numbers input (``numbers`` empty), else
    their copies on the symbols of that input, ``numbers[0]`` (:func:`plant_parameters`' order)."""
    if not numbers:
        return p, tire
    it = iter(numbers[0])
    return _with_numbers(p, it), _with_numbers(tire, it)


def _n_numbers(p, tire, parametric: bool) -> tuple[int, ...]:
    return (len(plant_parameters(p, tire)[1]),) if parametric else ()


def _step_function(p: VehicleParams, tire, hold_speed: bool, substeps: int):
    """(the RK4 step of ``substeps`` equal substeps, (x, w, bank, h, *extra) -> x, compiled; extra)
    (one per structure, speed control and substep count; the bank and substep length are inputs)."""
    return _compiled("step", p, tire, hold_speed, substeps)


def step_symbolic(p: VehicleParams, tire, hold_speed: bool, substeps: int, parametric: bool = False):
    """The CasADi Function of :func:`_step_function` before it is compiled (with ``parametric``, the
    numbers of p and tire as a last input, :func:`plant_parameters`)."""
    from .ops import symbolic_function
    n = len(plant_states(p))

    def substep(x, w, bank, h, *numbers):
        rhs = symbolic_rhs(*_parametrized(p, tire, numbers), hold_speed)
        h = h[0]

        def at(k, c):
            return [xi + c * h * ki for xi, ki in zip(x, k)]
        k1 = rhs(x, w, bank[0])
        k2 = rhs(at(k1, 0.5), w, bank[0])
        k3 = rhs(at(k2, 0.5), w, bank[0])
        k4 = rhs(at(k3, 1.0), w, bank[0])
        return [[xi + h / 6 * (a + 2 * b + 2 * c + d) for xi, a, b, c, d in zip(x, k1, k2, k3, k4)]]
    return symbolic_function(f"latstab_plant_{p.model}", substep,
                             (n, len(ACTUATORS), 1, 1) + _n_numbers(p, tire, parametric), fold=substeps)


def _diagnostics_function(p: VehicleParams, tire):
    """((x, w, bank, *extra) -> the :data:`DIAGNOSTICS` values, compiled; extra)."""
    return _compiled("diagnostics", p, tire)


def _diagnostics_symbolic(p: VehicleParams, tire, parametric: bool):
    from .ops import casadi_ops, symbolic_function
    cops, names = casadi_ops(), plant_states(p)

    def diag(x, w, bank, *numbers):
        pp, tt = _parametrized(p, tire, numbers)
        f = corner_forces(dict(zip(names, x)), dict(zip(ACTUATORS, w)), pp, tt, Environment(bank=bank[0]), cops)
        return [[f[k] for k in DIAGNOSTICS]]
    return symbolic_function(f"latstab_corners_{p.model}", diag,
                             (len(names), len(ACTUATORS), 1) + _n_numbers(p, tire, parametric))


def _jacobian_symbolic(p: VehicleParams, tire, parametric: bool):
    """(x_p, W, bank, *numbers) -> (f, J_x, J_W, J_bank) of the plant's right-hand side, speed held."""
    from .ops import symbolic_jacobian

    def f(x, w, bank, *numbers):
        return symbolic_rhs(*_parametrized(p, tire, numbers), True)(x, w, bank[0])
    return symbolic_jacobian(f"latstab_jacobian_{p.model}", f,
                             (len(plant_states(p)), len(ACTUATORS), 1) + _n_numbers(p, tire, parametric), wrt=(0, 1, 2))


#: kind -> builder(p, tire, parametric, *options) of the CasADi Function that _compiled compiles
_BUILDERS = {"step": lambda p, tire, parametric, hold_speed, substeps: step_symbolic(p, tire, hold_speed, substeps,
                                                                                    parametric),
             "diagnostics": _diagnostics_symbolic, "jacobian": _jacobian_symbolic}
