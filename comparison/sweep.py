"""``latstab sweep``: many closed-loop runs on Dask, one Parquet row per run.

Model card
----------
A sweep file (TOML) names a base ``scenario``, the ``controllers`` to run,
optional ``steps``, and a design:

* ``[grid]``: full factorial over keys ``run.<field>`` (speed, bank,
  mu_scale, state_error, plant_tire), ``controller.<MPCSettings field>``
  (N, R, ...) and ``model_error.<vehicle field>`` (the plant's parameter
  is the controller's times the factor: model error);
* ``[random]``: ``n`` samples (seeded by ``seed``) with uniform ranges
  ``key = [low, high]`` over the same keys;
* ``[fixed]``: the same keys held at one value for every run.

``scenario`` may itself be a grid key (a list of scenario names); without
``steps`` each run takes its scenario's own step count (one lap on the oval).
``controllers`` may name a user's controller as ``module:attr``; ``plant`` (top
level, or a grid key with a list) picks the plant of every run (a kind or a
user's ``module:attr``; default each scenario's ``[plant]``), and ``--plant``
overrides it.

Each run gets a stable ``run_id`` (a hash of its parameters), so a sweep
can be resumed: rows already in the output are skipped.  Runs execute as
Dask tasks (a LocalCluster of worker processes by default, or the cluster at
``--scheduler``); the client writes each finished row as its own Parquet part
file (``<out>/part-<run_id>.parquet``, written to a temporary name and
renamed), so a killed worker or a killed sweep loses no finished row.  A run
that raises records ``status = "error"`` and the message; it never stops the
sweep.
"""
from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import os
import time
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd

TIMING_PREFIX = "timing_"
_KEY_KINDS = ("run", "controller", "model_error")


class SweepFileError(ValueError):
    """A sweep file is missing or holds a bad key."""

    def __init__(self, path, key, reason):
        super().__init__(f"{path}: field '{key}': {reason}" if key else f"{path}: {reason}")


def _check_key(path, key):
    if key in ("scenario", "plant"):
        return
    kind, _, name = key.partition(".")
    if kind not in _KEY_KINDS or not name:
        raise SweepFileError(path, key, "keys are run.<field>, controller.<setting> or model_error.<vehicle field>")
    from vehicle.params import VehicleParams
    from vehicle.problem import MPCSettings
    allowed = {"run": {"speed", "bank", "mu_scale", "state_error", "plant_tire"},
               "controller": {f.name for f in dataclasses.fields(MPCSettings)},
               "model_error": {f.name for f in dataclasses.fields(VehicleParams)
                               if f.type in ("float", float)}}[kind]
    if name not in allowed:
        raise SweepFileError(path, key, f"unknown {kind} field; known: {sorted(allowed)}")


def run_id(params: dict) -> str:
    """Stable id of a run's parameters."""
    text = json.dumps(params, sort_keys=True, default=str)
    return hashlib.sha1(text.encode()).hexdigest()[:12]


def _check_plant(path, key, value):
    from vehicle.scenarios import ScenarioFileError, parse_plant
    try:
        parse_plant(value, path, key)
    except ScenarioFileError as exc:
        raise SweepFileError(path, key, exc.reason) from None


def load_sweep(path, plant: str | None = None) -> dict:
    """Parse and validate a sweep file; returns ``{"name", "scenario", "controllers", "steps", "runs"}``."""
    from importlib import resources
    p = Path(str(path))
    if not p.exists() and not str(path).endswith(".toml"):
        p = Path(str(resources.files("latstab_data"))) / "sweeps" / f"{path}.toml"
    if not p.is_file():
        raise SweepFileError(p, None, "file not found")
    try:
        raw = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise SweepFileError(p, None, f"not valid TOML: {exc}") from None
    known = {"name", "description", "scenario", "controllers", "steps", "grid", "random", "fixed", "seed", "plant"}
    for key in raw:
        if key not in known:
            raise SweepFileError(p, key, f"unknown key; expected {sorted(known)}")
    if "scenario" not in raw:
        raise SweepFileError(p, "scenario", "required key is missing")
    from vehicle.scenarios import load_scenario
    base = load_scenario(raw["scenario"])
    controllers = raw.get("controllers", ["realtime"])
    from .controllers import CONTROLLERS
    if not isinstance(controllers, list) or not controllers or any(
            not isinstance(c, str) or (c not in CONTROLLERS and ":" not in c) for c in controllers):
        raise SweepFileError(p, "controllers", f"must be a list from {CONTROLLERS} or module:attr, got {controllers!r}")
    for c in controllers:
        if ":" in c:
            from .plugins import PluginError, load_object
            try:
                load_object(c, "controller")
            except PluginError as exc:
                raise SweepFileError(p, "controllers", str(exc)) from None
    steps = raw.get("steps")   # None: each run's scenario's own step count
    if steps is not None and (not isinstance(steps, int) or steps < 1):
        raise SweepFileError(p, "steps", f"must be a positive integer, got {steps!r}")
    fixed = dict(raw.get("fixed", {}))
    for key in fixed:
        _check_key(p, key)
    if plant is not None or "plant" in raw:
        fixed["plant"] = plant if plant is not None else raw["plant"]
        _check_plant(p, "plant" if plant is None else "--plant", fixed["plant"])
    designs = []
    grid = dict(raw.get("grid", {}))
    for key, values in grid.items():
        _check_key(p, key)
        if not isinstance(values, list) or not values:
            raise SweepFileError(p, f"grid.{key}", "must be a non-empty list of values")
        if key == "scenario":
            for name in values:
                try:
                    load_scenario(name)
                except ValueError as exc:
                    raise SweepFileError(p, "grid.scenario", str(exc)) from None
        if key == "plant":
            if plant is not None:
                raise SweepFileError(p, "grid.plant", "--plant overrides the plant; drop one of them")
            for value in values:
                _check_plant(p, "grid.plant", value)
    if grid:
        keys = sorted(grid)
        designs += [dict(zip(keys, combo)) for combo in itertools.product(*(grid[k] for k in keys))]
    rnd = dict(raw.get("random", {}))
    if rnd:
        n, seed = rnd.pop("n", None), rnd.pop("seed", 0)
        if not isinstance(n, int) or n < 1:
            raise SweepFileError(p, "random.n", "must be a positive integer")
        rng = np.random.default_rng(seed)
        for key, rng_range in rnd.items():
            _check_key(p, key)
            if not (isinstance(rng_range, list) and len(rng_range) == 2 and rng_range[0] < rng_range[1]):
                raise SweepFileError(p, f"random.{key}", "must be [low, high] with low < high")
        keys = sorted(rnd)
        for _ in range(n):
            designs.append({k: float(rng.uniform(*rnd[k])) for k in keys})
    if not designs:
        designs = [{}]
    runs = []
    for design in designs:
        for ctrl in controllers:
            params = {"scenario": base.name, **fixed, **design, "controller": ctrl, "steps": steps}
            runs.append({"run_id": run_id(params), **params})
    ids = [r["run_id"] for r in runs]
    if len(set(ids)) != len(ids):
        raise SweepFileError(p, "grid", "the design repeats a run (two identical parameter sets)")
    return {"name": raw.get("name", p.stem), "scenario": base.name, "controllers": controllers, "steps": steps,
            "runs": runs, "path": str(p)}


def execute_run(params: dict, with_trajectory: bool = False):
    """Run one closed loop and return its row (parameters, metrics, status).  Never raises.

    With ``with_trajectory`` returns ``(row, trajectory DataFrame or None)``.
    """
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    row = dict(params)
    t0 = time.perf_counter()
    df = None
    try:
        from vehicle.scenarios import load_scenario
        from .closed_loop import run_closed_loop
        from .metrics import trajectory_metrics
        sc = load_scenario(params["scenario"])
        run_changes, ctrl_changes, plant_scale = {}, {}, {}
        for key, val in params.items():
            kind, dot, name = key.partition(".")
            if not dot:  # run_id, scenario, controller, steps, plant
                continue
            if kind == "run":
                run_changes[name] = val
            elif kind == "controller":
                old = getattr(sc.settings, name)
                ctrl_changes[name] = tuple(np.broadcast_to(val, (len(old),)).astype(float)) \
                    if isinstance(old, tuple) and not isinstance(val, list) else (tuple(val) if isinstance(val, list) else val)
            elif kind == "model_error":
                plant_scale[name] = float(val)
        if ctrl_changes:
            run_changes["settings"] = dataclasses.replace(sc.settings, **ctrl_changes)
        sc = sc.replace(**run_changes)
        plant = sc.vehicle.replace(**{k: getattr(sc.vehicle, k) * f for k, f in plant_scale.items()}) \
            if plant_scale else None
        df = run_closed_loop(sc, params["controller"], steps=params["steps"], plant_params=plant,
                             plant=params.get("plant"))
        row.update(trajectory_metrics(df, sc))
        # RI counts where the plant reports it (NaN: a single-track plant has no roll)
        ri_ok = bool(np.isnan(row["violations_RI"]) or row["violations_RI"] == 0)
        row["within_margins"] = bool(row["violations_rear_slip"] == 0 and ri_ok and row["max_abs_alpha"] <= 0.1
                                     and row["not_optimal"] == 0)
        row[TIMING_PREFIX + "step_p50_ms"] = float(df.step_time.median() * 1e3)
        row[TIMING_PREFIX + "step_max_ms"] = float(df.step_time.max() * 1e3)
        row["status"], row["error"] = "ok", ""
        if df.attrs["status"] == "diverged":
            row["status"] = "diverged"
            row["error"] = f"diverged at t = {df.attrs['diverged_at_t']:.2f} s: {df.attrs['diverged_reason']}"
    except Exception as exc:  # noqa: BLE001 - a failed run is a row, never the end of the sweep
        row["status"], row["error"] = "error", f"{type(exc).__name__}: {exc}"
    row[TIMING_PREFIX + "run_s"] = time.perf_counter() - t0
    if with_trajectory:
        return row, df
    return row


def done_ids(out: Path) -> set[str]:
    """Run ids already written to the output dataset."""
    if not out.exists():
        return set()
    return {p.stem[len("part-"):] for p in out.glob("part-*.parquet")}


def write_row(out: Path, row: dict) -> None:
    """One row as its own Parquet part file, atomically."""
    out.mkdir(parents=True, exist_ok=True)
    frame = pd.DataFrame([{k: (json.dumps(v) if isinstance(v, (list, tuple, dict)) else v) for k, v in row.items()}])
    tmp = out / f".part-{row['run_id']}.parquet.tmp"
    frame.to_parquet(tmp, index=False)
    os.replace(tmp, out / f"part-{row['run_id']}.parquet")


def write_trajectory(out: Path, rid: str, df: pd.DataFrame) -> None:
    """A run's trajectory under ``<out>/_trajectories`` (the leading _ keeps it out of the row dataset)."""
    folder = out / "_trajectories"
    folder.mkdir(parents=True, exist_ok=True)
    frame = df.reset_index()
    frame["flags"] = frame["flags"].astype(str)
    tmp = folder / f".{rid}.parquet.tmp"
    frame.to_parquet(tmp, index=False)
    os.replace(tmp, folder / f"{rid}.parquet")


def read_results(out) -> pd.DataFrame:
    """All rows of a sweep output, ordered by run id."""
    out = Path(out)
    parts = sorted(out.glob("part-*.parquet"))
    if not parts:
        raise FileNotFoundError(f"{out}: no sweep rows (part-*.parquet) found")
    return pd.concat([pd.read_parquet(p) for p in parts], ignore_index=True).sort_values("run_id").reset_index(drop=True)


def run_sweep(sweep, out, scheduler: str | None = None, workers: int | None = None, progress=None,
              trajectories: bool = False) -> dict:
    """Expand, skip what is done, run the rest on Dask, write rows as they arrive.

    ``trajectories`` also keeps each run's closed-loop DataFrame as
    ``<out>/_trajectories/<run_id>.parquet`` (written before its row, so a row
    implies its trajectory).

    Returns counts: ``{"total", "skipped", "ran", "errors", "diverged"}``.
    """
    from dask.distributed import Client, LocalCluster, as_completed
    spec = load_sweep(sweep) if not isinstance(sweep, dict) else sweep
    out = Path(out)
    done = done_ids(out)
    todo = [r for r in spec["runs"] if r["run_id"] not in done]
    counts = {"total": len(spec["runs"]), "skipped": len(spec["runs"]) - len(todo), "ran": 0, "errors": 0,
              "diverged": 0}
    if not todo:
        return counts
    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        n = workers or max(1, os.cpu_count() or 1)
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                               host="127.0.0.1", silence_logs=40)
        client = Client(cluster)
    try:
        futures = [client.submit(execute_run, r, trajectories, key=f"run-{r['run_id']}", pure=False, retries=2)
                   for r in todo]
        for fut in as_completed(futures):
            traj = None
            try:
                row = fut.result()
                if trajectories:
                    row, traj = row
            except Exception as exc:  # noqa: BLE001 - a lost task still gets its row
                params = next(r for r in todo if f"run-{r['run_id']}" == fut.key)
                row = {**params, "status": "error", "error": f"{type(exc).__name__}: {exc}"}
            if traj is not None:
                write_trajectory(out, row["run_id"], traj)
            write_row(out, row)
            counts["ran"] += 1
            counts["errors"] += row.get("status") == "error"
            counts["diverged"] += row.get("status") == "diverged"
            if progress:
                progress(counts["skipped"] + counts["ran"], counts["total"], row["run_id"])
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return counts


def run(args) -> int:
    from .progress import Progress
    spec = load_sweep(args.sweep, plant=args.plant)
    bar = Progress(f"sweep {spec['name']}")
    t0 = time.perf_counter()
    counts = run_sweep(spec, args.out, args.scheduler, args.workers, progress=bar.update,
                       trajectories=args.trajectories)
    bar.close()
    wall = time.perf_counter() - t0
    rate = counts["ran"] / wall * 60 if counts["ran"] else 0.0
    print(f"{spec['name']}: {counts['total']} runs, {counts['skipped']} already done, {counts['ran']} ran "
          f"({counts['errors']} errors, {counts.get('diverged', 0)} diverged) in {wall:.1f} s ({rate:.1f} runs/min); rows in {args.out}")
    return 0
