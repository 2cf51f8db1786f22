"""The road-car tables of README ("Plants and controllers", "Real actuators and model mismatch"), measured
again: every figure there comes from this script.

1. ``plants``: bmw_overtake and bmw_double_lane_change on each plant (latstab, commonroad-mb, -std, -st).
2. ``actuators``: the 0.6 g lane change and curve behind a 0.4 rad/s rate limit, 20 ms dead time and a
   50 ms servo, with the MPC that models them (offset-free or not) and the one that does not.
3. ``offset``: bmw_curve_06g with what the controller's model lacks (a side force, a stiffness error),
   an ideal servo or the shipped actuators, offset-free on and off: the steady state over the last 5 s.
4. ``stability``: ``latstab stability`` of the road-car scenarios on latstab's plant.

Steady figures are means over the last seconds with their standard deviation, never a last sample.

    python bench/road_car_tables.py [plants] [actuators] [offset] [stability]
"""
import dataclasses
import os
import sys

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

import vehicle as V  # noqa: E402
from vehicle.actuators import Actuators  # noqa: E402
from vehicle.scenarios import load_scenario  # noqa: E402

from comparison.closed_loop import run_closed_loop  # noqa: E402
from comparison.metrics import trajectory_metrics  # noqa: E402
from comparison.stability import closed_loop_stability  # noqa: E402

pd.set_option("display.width", 250)
pd.set_option("display.max_columns", 30)


def _steady(df, seconds):
    return df[df.index >= df.index[-1] - seconds]


def _row(sc, df, seconds):
    m = trajectory_metrics(df, sc)
    last = _steady(df, seconds)
    cps = [v for k, v in m.items() if k.startswith("checkpoint_error")]
    steer = df.get("applied_steer_fl", df.steer_fl)
    return {"status": df.attrs["status"] if df.attrs["status"] == "completed" else f"diverged at {df.attrs['diverged_at_t']:.2f} s",
            "rms e_y m": m["rms_e_y"], "max e_y m": m["max_abs_e_y"],
            "worst checkpoint m": max(cps, key=abs) if cps else np.nan, "max slip rad": m["max_abs_alpha"],
            "max RI": m["max_abs_RI"], "peak steer rate rad/s": float(np.abs(np.diff(steer)).max() / sc.dt),
            "steady steer std rad": float(last.steer_fl.std()), "not optimal": m["not_optimal"],
            "step p50 ms": df.step_time.median() * 1e3, "step p99 ms": df.step_time.quantile(0.99) * 1e3}


def plants():
    rows = []
    for name in ("bmw_overtake", "bmw_double_lane_change"):
        sc = load_scenario(name)
        for plant in ("latstab", "commonroad-mb", "commonroad-std", "commonroad-st"):
            df = run_closed_loop(sc, "realtime", plant=plant)
            rows.append({"scenario": name, "plant": plant, **_row(sc, df, 2.0)})
    return pd.DataFrame(rows).set_index(["scenario", "plant"])


def actuators():
    rows = []
    for name, seconds in (("bmw_double_lane_change_06g", 2.0), ("bmw_curve_06g", 5.0)):
        for variant in ("", "_rate_unaware"):
            sc = load_scenario(name + variant)
            for of in (True, False):
                s = dataclasses.replace(sc, settings=dataclasses.replace(sc.settings, offset_free=of))
                mpc = ("models rate, dead time, servo" if not variant else "unaware of the actuators") + \
                      (", offset-free" if of else "")
                df = run_closed_loop(s, "realtime")
                rows.append({"scenario": name, "MPC": mpc, **_row(s, df, seconds)})
    return pd.DataFrame(rows).set_index(["scenario", "MPC"])


class SideForcePlant(V.Plant):
    """latstab's plant with a constant side force on the whole car (v_y_dot + F/m), which the model lacks."""

    def __init__(self, p, force):
        super().__init__(p, V.make_tire(p), V.Environment(), engine="python")
        self.force = float(force)
        self.name = f"latstab + {force:g} N side force"

    def rhs_vector(self, x, w):
        d = super().rhs_vector(x, w)
        d[self.states.index("v_y")] += self.force / self.params.m
        return d


def offset():
    base = load_scenario("bmw_curve_06g")
    p = base.vehicle
    ideal = dataclasses.replace(base, actuators=Actuators(),
                                settings=dataclasses.replace(base.settings, steer_time_constant=0.0, dead_time=0.0,
                                                             steer_rate_max=None))
    rows = []
    for act_name, sc0 in (("ideal servo", ideal), ("50 ms servo, 20 ms dead time, 0.4 rad/s", base)):
        for what in ("none", "800 N side force", "controller stiffness 0.7x", "controller stiffness 1.3x"):
            for of in (True, False):
                sc = dataclasses.replace(sc0, settings=dataclasses.replace(sc0.settings, offset_free=of))
                kw = {}
                if what.startswith("800"):
                    kw["plant"] = SideForcePlant(p, 800.0)
                elif what.startswith("controller"):
                    f = float(what.split()[-1][:-1])
                    kw["plant_params"] = p.replace(C_alpha=p.C_alpha / f, C_alpha_f=p.C_alpha_f / f,
                                                   C_alpha_r=p.C_alpha_r / f)
                df = run_closed_loop(sc, "realtime", **kw)
                last = _steady(df, 5.0)
                row = {"actuators": act_name, "model lacks": what, "offset-free": "on" if of else "off",
                       "mean e_y mm": last.e_y.mean() * 1e3, "e_y std mm": last.e_y.std() * 1e3,
                       "steer std rad": last.steer_fl.std()}
                if of:
                    row["lateral estimate m/s^2"] = last.disturbance_lateral.mean()
                    row["estimate std"] = last.disturbance_lateral.std()
                rows.append(row)
    return pd.DataFrame(rows).set_index(["actuators", "model lacks", "offset-free"])


def stability():
    rows = []
    for name in ("bmw_curve_06g", "bmw_double_lane_change_06g", "bmw_curve_06g_rate_unaware", "bmw_overtake"):
        sc = load_scenario(name)
        r = closed_loop_stability(sc, plant="latstab")
        for c in r.conditions:
            d = c.dominant
            rows.append({"scenario": name, "condition": c.label, "spectral radius": c.spectral_radius,
                         "dominant mode Hz": d.frequency(c.dt), "damping": d.damping,
                         "delay margin ms": c.delay_margin * 1e3})
    return pd.DataFrame(rows).set_index(["scenario", "condition"])


if __name__ == "__main__":
    which = sys.argv[1:] or ["plants", "actuators", "offset", "stability"]
    for w in which:
        print(f"\n== {w}\n{globals()[w]().to_string(float_format=lambda v: f'{v:.4g}')}", flush=True)
