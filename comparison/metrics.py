"""Closed-loop metrics of a trajectory, in physical units."""
from __future__ import annotations

import numpy as np
import pandas as pd

from vehicle.geometry import WHEELS


def trajectory_metrics(df: pd.DataFrame, scenario) -> dict:
    """Tracking, stability and constraint figures of one closed-loop run.

    Keys: ``rms_e_y``, ``max_abs_e_y`` [m] (checkpoint scenarios),
    ``rms_yaw_error``, ``max_abs_yaw_error`` [rad/s] (r - r_d), ``max_abs_alpha``
    [rad], ``max_abs_RI`` [-], ``violations_<c>`` (steps beyond the bound) and
    ``worst_<c>`` (largest excess, physical units) for rear slip, yaw rate and
    RI, ``checkpoint_error_<i>`` [m] (y - y_cp when passing x_cp), and
    ``final_y``, ``final_r`` [m, rad/s].  ``not_optimal`` counts solver steps
    that were not optimal.
    """
    out = {}
    if scenario.reference["kind"] == "checkpoints":
        e = df.e_y.to_numpy()
        out["rms_e_y"] = float(np.sqrt(np.nanmean(e**2)))
        out["max_abs_e_y"] = float(np.nanmax(np.abs(e)))
        for i, (cx, cy) in enumerate(scenario.reference["checkpoints"]):
            x = df.x.to_numpy()
            if x[-1] >= cx:
                out[f"checkpoint_error_{i + 1}"] = float(np.interp(cx, x, df.y.to_numpy()) - cy)
    yaw = (df.r - df.r_d).to_numpy()
    out["rms_yaw_error"] = float(np.sqrt(np.mean(yaw**2)))
    out["max_abs_yaw_error"] = float(np.max(np.abs(yaw)))
    out["max_abs_alpha"] = float(df[[f"alpha_{w}" for w in WHEELS]].abs().to_numpy().max())
    out["max_abs_RI"] = float(df.RI.abs().max())
    for name, col in (("rear_slip", "margin_rear_slip"), ("yaw_rate", "margin_yaw_rate"), ("RI", "margin_RI")):
        excess = -df[col].to_numpy()
        out[f"violations_{name}"] = int((excess > 1e-9).sum())
        out[f"worst_{name}"] = float(max(0.0, excess.max()))
    out["final_y"] = float(df.y.iloc[-1])
    out["final_r"] = float(df.r.iloc[-1])
    out["not_optimal"] = int((df.status != "optimal").sum())
    return out
