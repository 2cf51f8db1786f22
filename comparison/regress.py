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
from .tables import file_label, format_frame, write_text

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
            if isinstance(old, tuple) and isinstance(val, tuple) and len(val) not in (1, len(old)):
                raise ValueError(f"--set {key}: {len(val)} values, but {sc.name} has {len(old)}")
            if isinstance(old, tuple) and not isinstance(val, str):
                vals = val if isinstance(val, tuple) else (val,)
                changes[key] = tuple(float(v) for v in np.broadcast_to(vals, (len(old),)))
            else:
                changes[key] = val
        sc = sc.replace(settings=dataclasses.replace(sc.settings, **changes))
    df = run_closed_loop(sc, controller, steps=steps, plant=plant)
    m = trajectory_metrics(df, sc)
    if controller == "realtime":
        per, _ = crosscheck(sc, steps=min(steps, 20), every=5, plant=plant)
        m["crosscheck_max_du_scaled"] = float(per.du_scaled.max())
        m["crosscheck_max_cost_gap"] = float(per.cost_gap.max())
    rows = [{"metric": k, "value": float(v), "abs_tol": _tolerance(k)[0], "rel_tol": _tolerance(k)[1]}
            for k, v in m.items() if not isinstance(v, str)]
    table = pd.DataFrame(rows).set_index("metric")
    table.attrs.update(status=df.attrs["status"], diverged_reason=df.attrs.get("diverged_reason"),
                       error_reason=df.attrs.get("error_reason"),
                       missing=[c for c in ("RI", "alpha_fl") if c in df and df[c].isna().all()])
    return table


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


#: Metrics that stay NaN when the plant does not report what they are made of (marked missing).
MISSING_OK = {"max_abs_RI": "RI", "violations_RI": "RI", "worst_RI": "RI", "max_abs_alpha": "alpha_fl",
              "controller_added_alpha": "alpha_fl"}


def read_table(path: Path) -> tuple[pd.DataFrame, dict]:
    """A golden table and what it records of how it was made (``# steps = ...``, ``# set = ...``)."""
    meta = {}
    try:
        with open(path, encoding="utf-8") as fh:
            for line in fh:
                if not line.startswith("#"):
                    break
                key, _, val = line[1:].partition("=")
                meta[key.strip()] = val.strip()
        table = pd.read_csv(path, index_col="metric", comment="#", encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not UTF-8 text: byte 0x{exc.object[exc.start]:02x} at position {exc.start}; "
                         "regenerate it with latstab regress --update") from None
    except (pd.errors.ParserError, pd.errors.EmptyDataError, KeyError, ValueError) as exc:
        raise ValueError(f"{path}: not a golden table (a CSV with a metric column): "
                         f"{' '.join(str(exc).split())}") from None
    out = {}
    if "steps" in meta:
        out["steps"] = int(meta["steps"])
    if meta.get("set"):
        from .cli_values import setting
        out["set"] = dict(setting(item) for item in meta["set"].split(" "))
    return table, out


def _settings_text(changes: dict) -> str:
    """--set values as the command line writes them (read back by ``cli_values.setting``)."""
    def text(v):
        if isinstance(v, tuple):
            return ",".join(text(x) for x in v)
        return str(v).lower() if isinstance(v, bool) else repr(v) if isinstance(v, float) else str(v)
    return " ".join(f"{k}={text(v)}" for k, v in changes.items())


def _refuse_non_finite(name: str, table: pd.DataFrame, traj_attrs: dict) -> None:
    """--update writes only tables of completed runs with finite metrics (missing ones excepted)."""
    if traj_attrs.get("status") == "diverged":
        raise ValueError(f"{name}: the closed loop diverged ({traj_attrs.get('diverged_reason')}); "
                         "no golden table written")
    if traj_attrs.get("status") == "error":
        raise ValueError(f"{name}: the closed loop ended in an error ({traj_attrs.get('error_reason')}); "
                         "no golden table written")
    missing = set(traj_attrs.get("missing", ()))
    for metric, value in table.value.items():
        if not np.isfinite(value) and not (np.isnan(value) and MISSING_OK.get(metric) in missing):
            raise ValueError(f"{name}: metric {metric} is {value}; no golden table written")


INTERRUPT_HINT = "no golden table was written"


def run(args) -> int:
    from .cli_values import output_dir
    from .progress import Progress
    names = args.scenario or list(SUITE)
    for name in names:                       # every scenario checked before the first is run
        load_scenario(name)
    changes = dict(args.set or [])
    out_dir = Path(args.golden_dir) if args.golden_dir else golden_dir()
    if args.update:
        output_dir(out_dir, "--golden-dir")
    failed, written = [], []
    bar = Progress("regress")
    for i, name in enumerate(names):
        # a scenario given by its file's path is filed under its name (as run and compare do)
        path = out_dir / golden_name(load_scenario(name).name, args.controller, args.plant)
        golden, meta = (None, {}) if args.update or not path.exists() else read_table(path)
        steps = args.steps or meta.get("steps") or SUITE.get(name, load_scenario(name).steps)
        run_changes = {**meta.get("set", {}), **changes}
        new = compute(name, steps, run_changes or None, args.controller, args.plant)
        bar.update(i + 1, len(names), name)
        if args.update:
            _refuse_non_finite(name, new, new.attrs)
            recorded = {}
            if steps != SUITE.get(name, load_scenario(name).steps):
                recorded["steps"] = steps
            if run_changes:
                recorded["set"] = _settings_text(run_changes)
            written.append((path, new, recorded, steps))
            continue
        if golden is None:
            print(f"\n{name}: no golden table at {path}; run 'latstab regress --update' on purpose")
            failed.append(name)
            continue
        table = compare(new, golden)
        bad = table[~table.ok]
        if len(bad):
            failed.append(name)
            print(format_frame(bad, f"\n{name}: {len(bad)} metric(s) moved beyond their tolerance", 6))
        else:
            print(f"\n{name}: {len(table)} metrics within tolerance")
    bar.close()
    # all or nothing: every table was computed and checked before the first is written
    for path, new, recorded, steps in written:
        head = "".join(f"# {k} = {v}\n" for k, v in recorded.items())
        write_text(path, head + new.to_csv(float_format="%.10g"))
        print(f"\nwrote {path} ({len(new)} metrics, {steps} steps"
              + (f", recorded: {', '.join(f'{k} = {v}' for k, v in recorded.items())}" if recorded else "") + ")")
    if failed:
        print(f"\nREGRESSION in {failed}")
        return 1
    if not args.update:
        print("\nno regression")
    return 0
