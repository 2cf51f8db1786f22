"""Linear MPC models of the paper's two vehicles.

:func:`linear_model` dispatches on the vehicle's model family;
:func:`operating_point` builds the linearization point from a plant state.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from ..derived import check_speed, normal_loads, wheel_loads, wheel_slips
from ..geometry import ACTUATORS, WHEELS
from ..params import VehicleParams
from ..plant import plant_states
from ..tires import make_tire
from . import general_ev, vhs
from .common import ACTUATOR_CONFIGS, VARIANTS, LinearModel, ModelStructure, OperatingPoint, actuator_matrix

__all__ = ["linear_model", "operating_point", "straight_operating_point", "model_state", "model_structure",
           "LinearModel", "ModelStructure", "OperatingPoint", "VARIANTS", "ACTUATOR_CONFIGS", "actuator_matrix",
           "general_ev", "vhs"]


def operating_point(p: VehicleParams, plant_x: np.ndarray, actuation: np.ndarray, tire=None,
                    bank: float = 0.0) -> OperatingPoint:
    """Linearization point at a plant state (``plant_states(p)`` order) and actuation W0.

    Slip angles, slip ratios and loads come from the same functions the plant
    uses, so the tire linearization sees what the plant sees.
    """
    names = plant_states(p)
    x = dict(zip(names, np.asarray(plant_x, float)))
    w = np.asarray(actuation, float)
    if w.shape != (8,) or not np.all(np.isfinite(w)):
        raise ValueError(f"actuation is not finite or not 8 values (order {ACTUATORS}): {w}")
    if not np.all(np.isfinite(plant_x)):
        raise ValueError(f"plant state is not finite: {x}")
    u = check_speed(x["u"])
    tire = tire or make_tire(p)
    steer = w[1::2]
    if p.model == "general_ev":
        omega = np.array([x[f"omega_{wh}"] for wh in WHEELS])
        alpha, sigma = wheel_slips(p, u, x["v_y"], x["r"], steer, omega)
    else:
        omega = np.full(4, u / p.R_w)
        alpha, sigma = wheel_slips(p, u, x["v_y"], x["r"], steer)[0], np.zeros(4)
    lin = tire.linearize(alpha, sigma, wheel_loads(p, x["phi"], x["phi_dot"], bank))
    return OperatingPoint(speed=u, actuation=w, tires=lin, yaw_rate=float(x["r"]), omega=omega)


def straight_operating_point(p: VehicleParams, speed: float, torque=(0.0, 0.0, 0.0, 0.0), tire=None) -> OperatingPoint:
    """Straight running at ``speed`` [m/s], no steer, given wheel torques [N m].

    EV wheel speeds are set where the longitudinal tire force balances the
    torque (R_w f_x = Q), found by Newton's method on the slip ratio.
    """
    u = check_speed(speed)
    tire = tire or make_tire(p)
    w = np.zeros(8)
    w[0::2] = torque
    loads = normal_loads(p, 0.0, 0.0)
    omegas = {}
    for i, wh in enumerate(WHEELS):
        sigma = 0.0
        for _ in range(50):
            lin = tire.wheel(i).linearize(0.0, sigma, loads[wh])
            resid = p.R_w * float(lin.F_x) - w[2 * i]
            sigma -= resid / (p.R_w * float(lin.c_sigma))
            if abs(resid) < 1e-9:
                break
        omegas[wh] = u * (1 + sigma) / p.R_w if p.model == "general_ev" else u / p.R_w
    x = {name: 0.0 for name in plant_states(p)}
    x["u"] = u
    for wh in WHEELS:
        if f"omega_{wh}" in x:
            x[f"omega_{wh}"] = omegas[wh]
    return operating_point(p, np.array([x[n] for n in plant_states(p)]), w, tire)


def linear_model(p: VehicleParams, op: OperatingPoint, actuators=None, variant: str = "corrected",
                 path: bool = False) -> LinearModel:
    """The vehicle's continuous-time linear model at ``op``.

    Parameters
    ----------
    p : VehicleParams
        Vehicle.
    op : OperatingPoint
        Linearization point.
    actuators : str or tuple, optional
        T_w configuration; default torque vectoring (EV) or front steer (VHS).
    variant : str
        ``"corrected"`` (default, MODEL_NOTES) or ``"paper"`` (as printed).
    path : bool
        VHS only: the 6-state path-tracking form.
    """
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}")
    if p.model == "general_ev":
        if path:
            raise ValueError("the path-tracking form exists for the VHS model only")
        return general_ev.linear_model(p, op, actuators or "torque_vectoring", variant)
    return vhs.linear_model(p, op, actuators or "front_steer", variant, path)


def model_structure(p: VehicleParams, speed: float, variant: str = "corrected", path: bool = False) -> ModelStructure:
    """The tire-free parts of the vehicle's linear model at ``speed`` [m/s] (cached; see
    :class:`~vehicle.models.common.ModelStructure`): what :func:`linear_model` assembles the tires into."""
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}")
    if p.model == "general_ev":
        if path:
            raise ValueError("the path-tracking form exists for the VHS model only")
        return general_ev.structure(p, float(speed), variant)
    return vhs.structure(p, float(speed), variant, path)


def model_state(p: VehicleParams, plant_x: np.ndarray, model: LinearModel, y_ref: float = 0.0,
                psi_ref: float = 0.0) -> np.ndarray:
    """The linear model's state vector read off a plant state.

    ``y_ref`` [m] and ``psi_ref`` [rad] locate the reference line for the VHS
    lateral position and path errors; the VHS roll takes :data:`vhs.ROLL_SIGN`.
    """
    idx, sign, which = _state_map(plant_states(p), model.states, model.kind.startswith("vhs"))
    x = np.asarray(plant_x, float)
    out = x[idx] * sign
    out -= which[0] * y_ref + which[1] * psi_ref
    return out


@lru_cache(maxsize=64)
def _state_map(plant: tuple, states: tuple, vhs_roll: bool):
    """(index into the plant state, sign, (y_ref mask, psi_ref mask)) of each model state."""
    roll = vhs.ROLL_SIGN if vhs_roll else 1.0
    source = {"v_y": ("v_y", 1.0), "r": ("r", 1.0), "phi": ("phi", roll), "phi_dot": ("phi_dot", roll),
              "y": ("y", 1.0), "e_y": ("y", 1.0), "e_psi": ("psi", 1.0)}
    source.update({f"omega_{wh}": (f"omega_{wh}", 1.0) for wh in WHEELS})
    unknown = [s for s in states if s not in source or source[s][0] not in plant]
    if unknown:
        raise ValueError(f"model state(s) {unknown} cannot be read off the plant states {plant}")
    idx = np.array([plant.index(source[s][0]) for s in states])
    sign = np.array([source[s][1] for s in states])
    masks = (np.array([s in ("y", "e_y") for s in states], float), np.array([s == "e_psi" for s in states], float))
    return idx, sign, masks
