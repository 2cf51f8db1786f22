"""Closed-loop metrics of a trajectory, in physical units."""
from __future__ import annotations

import numpy as np
import pandas as pd

from vehicle.geometry import WHEELS


def trajectory_metrics(df: pd.DataFrame, scenario) -> dict:
    """Tracking, stability and constraint figures of one closed-loop run.

    Keys: ``rms_e_y``, ``max_abs_e_y`` [m] (checkpoint and oval scenarios),
    ``road_demand_alpha`` and ``controller_added_alpha`` [rad] (the largest
    slip the trim of the line and road demands, on a bank or in a turn, and the
    largest slip beyond it), ``straight_line_alpha`` [rad] (on a bank: the slip
    of merely holding a straight line across it),
    ``rms_yaw_error``, ``max_abs_yaw_error`` [rad/s] (r - r_d), ``max_abs_alpha``
    [rad], ``max_abs_RI`` [-], ``violations_<c>`` (steps beyond the bound) and
    ``worst_<c>`` (largest excess, physical units) for rear slip, yaw rate and
    RI, and for the EV ``max_wheel_slip`` with ``violations_wheel_slip``,
    ``worst_wheel_slip`` (longitudinal slip, see :func:`longitudinal_slip`);
    ``checkpoint_error_<i>`` [m] (y - y_cp when passing x_cp), and
    ``final_y``, ``final_r`` [m, rad/s].  ``not_optimal`` counts solver steps
    that were not optimal.  A quantity the plant does not report (NaN columns, e.g.
    RI on a single-track plant) gives NaN figures: missing, never 0.  ``run_status``
    is ``completed``, ``diverged`` (then ``diverged_at_t`` [s]) or ``error`` (then ``error_at_step``: a
    plant or controller call failed, :mod:`comparison.boundary`; the figures are of the steps before it,
    and of none when it failed at the first).
    """
    if df.empty or "r" not in df:
        return _status(df, {})
    out = {}
    if scenario.reference["kind"] in ("checkpoints", "oval"):
        e = df.e_y.to_numpy()
        out["rms_e_y"] = float(np.sqrt(np.nanmean(e**2)))
        out["max_abs_e_y"] = float(np.nanmax(np.abs(e)))
    if scenario.reference["kind"] == "checkpoints":
        x, y = driven_xy(df)
        for i, (cx, cy) in enumerate(scenario.reference["checkpoints"]):
            if x[-1] >= cx:
                out[f"checkpoint_error_{i + 1}"] = float(np.interp(cx, x, y) - cy)
    yaw = (df.r - df.r_d).to_numpy()
    out["rms_yaw_error"] = float(np.sqrt(np.mean(yaw**2)))
    out["max_abs_yaw_error"] = float(np.max(np.abs(yaw)))
    alpha = df[[f"alpha_{w}" for w in WHEELS]].abs().to_numpy(dtype=float)
    out["max_abs_alpha"] = _nanmax(alpha)
    if "trim_alpha" in df and np.nanmax(df.trim_alpha.to_numpy(dtype=float), initial=0.0) > 0:
        # what the road demands (steady-state trim) beside what the controller adds on top
        trim_a = df.trim_alpha.to_numpy(dtype=float)
        out["road_demand_alpha"] = float(np.nanmax(trim_a))
        out["controller_added_alpha"] = _nanmax(alpha.max(axis=1) - trim_a)
    if scenario.bank and scenario.vehicle.model == "vhs":
        out["straight_line_alpha"] = straight_line_alpha(scenario)
    out["max_abs_RI"] = _nanmax(df.RI.abs().to_numpy(dtype=float))
    for name, col in (("rear_slip", "margin_rear_slip"), ("yaw_rate", "margin_yaw_rate"), ("RI", "margin_RI")):
        excess = -df[col].to_numpy(dtype=float)
        if np.isnan(excess).any():      # the plant does not report it: missing, not 0
            out[f"violations_{name}"] = out[f"worst_{name}"] = float("nan")
            continue
        out[f"violations_{name}"] = int((excess > 1e-9).sum())
        out[f"worst_{name}"] = float(max(0.0, excess.max()))
    if scenario.vehicle.model == "general_ev":
        kappa = np.abs(longitudinal_slip(df))
        out["max_wheel_slip"] = float(kappa.max())
        excess = kappa.max(axis=1) - scenario.vehicle.lambda_max
        out["violations_wheel_slip"] = int((excess > 1e-9).sum())
        out["worst_wheel_slip"] = float(max(0.0, excess.max()))
    out["binding_constraint"] = binding_constraint(df, scenario)
    out["final_y"] = float(df.y.iloc[-1])
    out["final_r"] = float(df.r.iloc[-1])
    out["not_optimal"] = int((df.status != "optimal").sum())
    return _status(df, out)


def _status(df: pd.DataFrame, out: dict) -> dict:
    """``run_status`` and where the run ended, into ``out``."""
    out["run_status"] = df.attrs.get("status", "completed")
    if out["run_status"] == "diverged":
        out["diverged_at_t"] = float(df.attrs["diverged_at_t"])
    if out["run_status"] == "error":
        step = df.attrs.get("error_at_step")
        out["error_at_step"] = int(step) if step is not None else -1
    return out


def _nanmax(a) -> float:
    """The largest value that is not NaN; NaN (missing) when every value is."""
    a = np.asarray(a, dtype=float)
    return float(np.nanmax(a)) if np.isfinite(a).any() else float("nan")


def driven_xy(df: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """The positions driven [m], with the state the last command leads to (``attrs["final_state"]``)."""
    x, y = df.x.to_numpy(), df.y.to_numpy()
    end = df.attrs.get("final_state")
    if end:
        x, y = np.append(x, end["x"]), np.append(y, end["y"])
    return x, y


def straight_line_alpha(scenario) -> float:
    """Largest tire slip [rad] of the plant holding a straight line across the scenario's bank."""
    import vehicle as V
    from vehicle.trim import trim
    p = scenario.vehicle
    try:
        return float(trim(p, V.make_tire(p), scenario.speed, scenario.bank, 0.0).max_abs_alpha)
    except ValueError:
        return float("nan")


def closed_loop_cost(df: pd.DataFrame, scenario) -> float:
    """The MPC's stage cost summed along the realized closed loop.

    Sum over steps of (x_k - xr_k)' Q (x_k - xr_k) in the model's states, plus
    the input cost R on the applied increments W_k - W_{k-1} of the active
    actuators (the paper's U).  The same number for every controller, so
    J_LMPC / J_NMPC compares closed loops on one scale.
    """
    from vehicle.geometry import ACTUATORS
    from vehicle.models import vhs
    from vehicle.problem import decision_map
    s, p = scenario.settings, scenario.vehicle
    roll = vhs.ROLL_SIGN if p.model == "vhs" else 1.0
    if p.model == "general_ev":
        states = {"v_y": df.v_y, "r": df.r - df.r_d, "phi": df.phi, "phi_dot": df.phi_dot}
        for w in WHEELS:
            states[f"omega_{w}"] = df[f"omega_{w}"] - df.u / p.R_w
        order = ["v_y", "r", "phi", "phi_dot"] + [f"omega_{w}" for w in WHEELS]
    else:
        states = {"y": df.e_y, "e_y": df.e_y, "v_y": df.v_y, "r": df.r if s.path_model else df.r - df.r_d,
                  "phi": roll * df.phi, "phi_dot": roll * df.phi_dot}
        from .closed_loop import ReferenceGenerator
        gen = ReferenceGenerator(scenario)
        psi_ref = [gen({"x": x, "y": y, "psi": ps, "v_y": v})["psi_ref"]
                   for x, y, ps, v in zip(df.x, df.y, df.psi, df.v_y)]
        states["e_psi"] = df.psi - np.array(psi_ref)
        order = ["e_y", "e_psi", "v_y", "r", "phi", "phi_dot"] if s.path_model else ["y", "v_y", "r", "phi", "phi_dot"]
    X = np.column_stack([np.asarray(states[k], float) for k in order])
    J = float(np.einsum("ki,i,ki->", X, np.asarray(s.Q, float), X))
    names, G = decision_map(s)
    W = df[list(ACTUATORS)].to_numpy()
    dW = np.diff(W, axis=0, prepend=W[:1])
    # the decisions' increments: least squares through G (exact for the tied steer)
    dU = np.linalg.lstsq(G, dW.T, rcond=None)[0].T
    return J + float(np.einsum("kl,l,kl->", dU, np.asarray(s.R, float), dU))


def longitudinal_slip(df: pd.DataFrame) -> np.ndarray:
    """kappa (steps, 4) = (R_w w - v)/max(R_w w, v) per wheel, v the wheel-centre speed along the
    wheel: the slip MODEL_NOTES 4's wheel-speed band limits to lambda_max (driving normalized by the
    wheel's speed, braking by the ground's).  From the logged sigma = (R_w w - v)/v."""
    sigma = df[[f"sigma_{w}" for w in WHEELS]].to_numpy(dtype=float)
    return sigma / np.maximum(1.0, 1.0 + sigma)


def binding_constraint(df: pd.DataFrame, scenario, tail: float = 0.1, within: float = 0.02) -> str:
    """The state constraint(s) the run settles on: margin below ``within`` of the bound over the
    last ``tail`` of the run ("none" when the reference is tracked freely)."""
    p = scenario.vehicle
    from vehicle.derived import yaw_rate_bound
    n = max(1, int(len(df) * tail))
    end = df.iloc[-n:]
    bounds = {"rear_slip": p.alpha_max, "yaw_rate": yaw_rate_bound(p, scenario.speed), "RI": p.RI_max}
    margins = {k: float(end[f"margin_{k}"].min()) / b for k, b in bounds.items()}
    if p.model == "general_ev":
        margins["wheel_slip"] = (p.lambda_max - np.abs(longitudinal_slip(end)).max()) / p.lambda_max
    names = [k for k, v in margins.items() if v < within]
    return ",".join(names) if names else "none"


def metric_columns(scenarios) -> dict:
    """Every metric :func:`trajectory_metrics` can give for these scenarios, with its type
    (``float``, ``str``): the one schema of a sweep's rows, whatever each run gave."""
    cols = {k: "float" for k in ("rms_e_y", "max_abs_e_y")}
    n_cp = max((len(s.reference.get("checkpoints", ())) for s in scenarios), default=0)
    cols.update({f"checkpoint_error_{i + 1}": "float" for i in range(n_cp)})
    for k in ("rms_yaw_error", "max_abs_yaw_error", "max_abs_alpha", "road_demand_alpha", "controller_added_alpha",
              "straight_line_alpha", "max_abs_RI"):
        cols[k] = "float"
    for name in ("rear_slip", "yaw_rate", "RI"):
        cols[f"violations_{name}"] = cols[f"worst_{name}"] = "float"
    cols.update({"max_wheel_slip": "float", "violations_wheel_slip": "float", "worst_wheel_slip": "float",
                 "binding_constraint": "str", "final_y": "float", "final_r": "float", "not_optimal": "float",
                 "run_status": "str", "diverged_at_t": "float", "error_at_step": "float"})
    return cols
