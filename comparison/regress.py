"""``latstab regress``: closed-loop results against the golden tables in data/golden.

Each golden table ``data/golden/<scenario>.csv`` has one row per metric
(:func:`comparison.metrics.trajectory_metrics` of the realtime controller's
closed loop over the first ``steps`` steps, plus the cross-check agreement
on a few of those steps) with ``value``, ``abs_tol`` and ``rel_tol``.  A
metric regresses when |new - golden| > abs_tol + rel_tol |golden|.  The
tolerances are per metric: tight for the deterministic simulation figures,
loose only where solver tolerances enter.  Timings are not regressed (the
machines are noisy; see BENCHMARKS.md).

``latstab regress --update`` rewrites the tables on purpose; review the
diff before committing it.  ``--controller`` and ``--plant`` regress another
controller (a user's ``module:attr`` too) or plant; each combination has its own
table, ``<scenario>__<controller>__<plant>.csv`` (the defaults, realtime and the
scenario's plant, leave their part out).
"""
from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np
import pandas as pd

from vehicle.scenarios import load_scenario

from .closed_loop import run_closed_loop
from .crosscheck import crosscheck
from .metrics import trajectory_metrics
from .tables import file_label, format_frame

#: The CI-sized subset: scenario -> closed-loop steps.
SUITE = {
    "dallara_overtake_nominal": 140,
    "dallara_overtake_state_error5": 140,
    "dallara_overtake_bank23": 140,
    "ev_torque_vectoring": 80,
}

#: Tolerances (abs, rel) by metric prefix; each with its reason.
TOLERANCES = {
    # simulation figures: deterministic code, differences come from OSQP's polished solution (~1e-9)
    "rms_": (1e-6, 1e-4), "max_abs_": (1e-6, 1e-4), "final_": (1e-6, 1e-4), "checkpoint_error_": (1e-5, 1e-4),
    "worst_": (1e-6, 1e-3),
    # counts: must not change
    "violations_": (0, 0), "not_optimal": (0, 0),
    # agreement with the reference: anything below the issue-4 tolerances is fine
    "crosscheck_max_du_scaled": (1e-5, 0), "crosscheck_max_cost_gap": (1e-6, 0),
}


def golden_dir() -> Path:
    """The shipped ``data/golden`` folder."""
    return Path(str(resources.files("latstab_data"))) / "golden"


def _tolerance(metric: str) -> tuple[float, float]:
    for prefix, tol in TOLERANCES.items():
        if metric.startswith(prefix):
            return tol
    return (1e-6, 1e-4)


def golden_name(scenario: str, controller: str = "realtime", plant: str | None = None) -> str:
    """The golden table's file name of a scenario, controller and plant."""
    parts = [scenario] + ([file_label(controller)] if controller != "realtime" else []) \
        + ([file_label(plant)] if plant else [])
    return "__".join(parts) + ".csv"


def compute(scenario: str, steps: int, settings_changes: dict | None = None, controller: str = "realtime",
            plant=None) -> pd.DataFrame:
    """The metric table of one scenario: the controller's closed loop (and, for the realtime
    controller, the cross-check with the CFTOC on a sample of steps)."""
    import dataclasses
    sc = load_scenario(scenario)
    if settings_changes:
        changes = {}
        for key, val in settings_changes.items():
            old = getattr(sc.settings, key)
            changes[key] = tuple(np.broadcast_to(val, (len(old),)).astype(float)) if isinstance(old, tuple) else val
        sc = sc.replace(settings=dataclasses.replace(sc.settings, **changes))
    df = run_closed_loop(sc, controller, steps=steps, plant=plant)
    m = trajectory_metrics(df, sc)
    if controller == "realtime":
        per, _ = crosscheck(sc, steps=min(steps, 20), every=5, plant=plant)
        m["crosscheck_max_du_scaled"] = float(per.du_scaled.max())
        m["crosscheck_max_cost_gap"] = float(per.cost_gap.max())
    rows = [{"metric": k, "value": v, "abs_tol": _tolerance(k)[0], "rel_tol": _tolerance(k)[1]} for k, v in m.items()
            if not isinstance(v, str)]
    return pd.DataFrame(rows).set_index("metric")


def compare(new: pd.DataFrame, golden: pd.DataFrame) -> pd.DataFrame:
    """Per-metric comparison; ``ok`` is False where the new value is outside the golden tolerance."""
    rows = []
    for metric in sorted(set(new.index) | set(golden.index)):
        if metric not in golden.index or metric not in new.index:
            rows.append({"metric": metric, "golden": golden.value.get(metric, np.nan),
                         "new": new.value.get(metric, np.nan), "diff": np.nan, "allowed": np.nan, "ok": False})
            continue
        g, n = float(golden.value[metric]), float(new.value[metric])
        allowed = float(golden.abs_tol[metric]) + float(golden.rel_tol[metric]) * abs(g)
        if metric.startswith("crosscheck_"):
            ok = n <= float(golden.abs_tol[metric])     # an agreement bound, not a value to reproduce
        else:
            ok = abs(n - g) <= allowed or (np.isnan(g) and np.isnan(n))
        rows.append({"metric": metric, "golden": g, "new": n, "diff": n - g, "allowed": allowed, "ok": bool(ok)})
    return pd.DataFrame(rows).set_index("metric")


def run(args) -> int:
    from .progress import Progress
    names = args.scenario or list(SUITE)
    changes = {}
    for item in args.set or []:
        key, _, val = item.partition("=")
        changes[key] = tuple(float(v) for v in val.split(",")) if "," in val else float(val)
    out_dir = Path(args.golden_dir) if args.golden_dir else golden_dir()
    failed = []
    bar = Progress("regress")
    for i, name in enumerate(names):
        steps = args.steps or SUITE.get(name, load_scenario(name).steps)
        new = compute(name, steps, changes or None, args.controller, args.plant)
        bar.update(i + 1, len(names), name)
        path = out_dir / golden_name(name, args.controller, args.plant)
        if args.update:
            out_dir.mkdir(parents=True, exist_ok=True)
            new.to_csv(path, float_format="%.10g")
            print(f"\nwrote {path} ({len(new)} metrics, {steps} steps)")
            continue
        if not path.exists():
            print(f"\n{name}: no golden table at {path}; run 'latstab regress --update' on purpose")
            failed.append(name)
            continue
        table = compare(new, pd.read_csv(path, index_col="metric"))
        bad = table[~table.ok]
        if len(bad):
            failed.append(name)
            print(format_frame(bad, f"\n{name}: {len(bad)} metric(s) moved beyond their tolerance", 6))
        else:
            print(f"\n{name}: {len(table)} metrics within tolerance")
    bar.close()
    if failed:
        print(f"\nREGRESSION in {failed}")
        return 1
    if not args.update:
        print("\nno regression")
    return 0
