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

import contextlib
import dataclasses
import hashlib
import importlib
import itertools
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

from typing import Annotated, Union

import numpy as np
import pandas as pd
from pydantic import BaseModel, ConfigDict, Field

from vehicle.schemas import MAX_STEPS, suggest

from .names import START_METHODS

TIMING_PREFIX = "timing_"
#: the sweep's own record in its results folder: its name, file, run count, versions and start (the
#: leading _ keeps it out of the rows)
MANIFEST = "_sweep.json"
_KEY_KINDS = ("run", "controller", "model_error")


class SweepFileError(ValueError):
    """A sweep file is missing or holds a bad key."""

    def __init__(self, path, key, reason):
        super().__init__(f"{path}: field '{key}': {reason}" if key else f"{path}: {reason}")


class _SweepTop(BaseModel):
    """The sweep file's top level (the design tables are checked key by key below)."""

    model_config = ConfigDict(strict=True, extra="forbid")
    name: Annotated[str, Field(min_length=1, max_length=200)] = None
    description: str = ""
    scenario: Annotated[str, Field(min_length=1)]
    controllers: Annotated[list[Annotated[str, Field(min_length=1)]], Field(min_length=1, max_length=50)] = ["realtime"]
    steps: Annotated[int, Field(ge=1, le=MAX_STEPS)] | None = None
    plant: Annotated[str, Field(min_length=1)] | None = None
    grid: dict = {}
    random: dict = {}
    fixed: dict = {}


class _RandomN(BaseModel):
    model_config = ConfigDict(strict=True)
    n: Annotated[int, Field(ge=1, le=100000)]
    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] = 0


#: run.<field> keys a sweep may vary (the scenario schema's types)
RUN_KEYS = ("speed", "bank", "mu_scale", "state_error", "plant_tire")
#: model_error.<field>: the plant's parameter is the controller's times this factor
FACTOR = Annotated[float, Field(gt=0.0, le=100.0)]


def _key_type(path, key):
    """The type a design key's value must have (from the scenario schema), or SweepFileError."""
    from vehicle.schemas import QUANTITIES, ControllerTable, RunTable
    if key == "scenario":
        return Annotated[str, Field(min_length=1)]
    if key == "plant":
        return Annotated[str, Field(min_length=1)]
    if key.startswith(PLANT_OPTIONS) and len(key) > len(PLANT_OPTIONS):
        name = key[len(PLANT_OPTIONS):]
        if not name.isidentifier():
            raise SweepFileError(path, key, f"{name!r} is not a keyword argument name")
        return Union[Annotated[float, Field(allow_inf_nan=False)], int, bool, str]
    kind, _, name = key.partition(".")
    if kind not in _KEY_KINDS or not name:
        raise SweepFileError(path, key, "keys are scenario, plant, plant.options.<keyword>, run.<field>, "
                                        "controller.<setting> or model_error.<vehicle field>")
    if kind == "run":
        if name not in RUN_KEYS:
            raise SweepFileError(path, key, f"unknown run field{suggest(name, RUN_KEYS)}; known: {list(RUN_KEYS)}")
        return _field_type(RunTable, name)
    if kind == "controller":
        fields = ControllerTable.model_fields
        if name not in fields:
            raise SweepFileError(path, key, f"unknown MPC setting{suggest(name, fields)}; known: {sorted(fields)}")
        ann = _field_type(ControllerTable, name)
        return Union[ann, Annotated[float, Field(ge=0.0, le=1e12)]] if name in ("Q", "R", "P") else ann  # broadcasts
    if name not in QUANTITIES:
        raise SweepFileError(path, key, f"unknown numeric vehicle field{suggest(name, QUANTITIES)}")
    return FACTOR


def _field_type(model, name):
    """A schema field's type with its constraints (ranges live in the field's metadata)."""
    f = model.model_fields[name]
    return Annotated[(f.annotation, *f.metadata)] if f.metadata else f.annotation


def _check_value(path, where, tp, value):
    from pydantic import ValidationError

    from vehicle.schemas import adapter, first_error
    try:
        adapter(tp).validate_python(value)
    except ValidationError as exc:
        _, reason = first_error(exc)
        # the element of a list-valued key by its index (a union's member labels are not shown)
        index = "".join(f"[{part}]" for part in exc.errors(include_url=False)[0]["loc"] if isinstance(part, int))
        raise SweepFileError(path, where + index, reason) from None


def _flatten(path, table: dict, where: str) -> dict:
    """A design table's keys as ``kind.field``: quoted ("run.speed") and dotted (run.speed) keys alike;
    one key given both ways is refused."""
    out = {}
    for key, value in table.items():
        if key == "plant" and isinstance(value, dict):         # plant.options.<name> dotted
            opts = value.get("options")
            if set(value) != {"options"} or not isinstance(opts, dict):
                raise SweepFileError(path, f"{where}.plant", "a table under plant holds options only "
                                                             "(plant.options.<keyword>)")
            for sub_key, v in opts.items():
                flat = PLANT_OPTIONS + sub_key
                if flat in out:
                    raise SweepFileError(path, f"{where}.{flat}", "given twice (quoted and dotted)")
                out[flat] = v
            continue
        if isinstance(value, dict) and key in _KEY_KINDS:
            for sub, v in value.items():
                flat = f"{key}.{sub}"
                if flat in out:
                    raise SweepFileError(path, f"{where}.{flat}", "given twice (quoted and dotted)")
                out[flat] = v
        else:
            if key in out:
                raise SweepFileError(path, f"{where}.{key}", "given twice (quoted and dotted)")
            out[key] = value
    return out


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
    if ":" in value:              # a user's plant is imported now, as a user's controller is
        from .plugins import PluginError, load_object
        try:
            load_object(value, "plant")
        except PluginError as exc:
            raise SweepFileError(path, key, str(exc)) from None


#: a sweep key of a user's plant's keyword arguments: ``plant.options.<name>``
PLANT_OPTIONS = "plant.options."


def plugin_sha(specs) -> str:
    """A hash of the source files of the modules that the ``module:attr`` specs among ``specs`` name
    ("" when none does): an edited plug-in makes new runs, as an edited scenario file does."""
    import importlib.util
    digest, any_ = hashlib.sha1(), False
    for spec in sorted({s for s in specs if isinstance(s, str) and ":" in s}):
        module = spec.partition(":")[0]
        try:
            found = importlib.util.find_spec(module)
        except (ImportError, ValueError):
            found = None
        origin = getattr(found, "origin", None)
        digest.update(spec.encode())
        if origin and Path(origin).is_file():
            digest.update(Path(origin).read_bytes())
        any_ = True
    return digest.hexdigest()[:12] if any_ else ""


def run_plant(params: dict, sc):
    """The plant of a run as ``run_closed_loop`` takes it: the kind (or None: the scenario's), or with
    ``plant.options.*`` keys a table ``{"kind", "options"}`` (the scenario's options updated)."""
    options = {k[len(PLANT_OPTIONS):]: v for k, v in params.items() if k.startswith(PLANT_OPTIONS)}
    kind = params.get("plant")
    if not options:
        return kind
    base = dict(sc.plant)
    kind = kind or base.get("kind")
    if not (isinstance(kind, str) and ":" in kind):
        raise ValueError(f"{PLANT_OPTIONS}*: keyword arguments of a user's plant (module:attr); the plant here is "
                         f"{kind!r}")
    merged = dict(base.get("options", {})) if base.get("kind") == kind else {}
    merged.update(options)
    return {"kind": kind, "options": merged}


def _scenario_ref(path, where: str, name: str):
    """(what a worker loads: a shipped name or an absolute path, the content hash of the scenario and
    its vehicle file) so that two files with one name, or an edited file, are different runs."""
    from vehicle.scenarios import ScenarioFileError, load_scenario
    given = Path(name)
    if given.suffix == ".toml" or "/" in name or given.is_file():
        # a relative path is from the current folder when the file is there, else from the sweep file's
        if not given.is_absolute() and not given.is_file():
            given = Path(path).parent / given
        ref = str(given.resolve())
    else:
        ref = name
    try:
        sc = load_scenario(ref)
    except (ScenarioFileError, ValueError) as exc:
        raise SweepFileError(path, where, str(exc)) from None
    digest = hashlib.sha1(Path(sc.path).read_bytes())
    if sc.vehicle.path:
        digest.update(Path(sc.vehicle.path).read_bytes())
    return ref, digest.hexdigest()[:12], sc


def load_sweep(path, plant: str | None = None) -> dict:
    """Parse and validate a sweep file and every run of its design (each as the run would apply it)
    before anything runs; returns ``{"name", "scenario", "controllers", "steps", "runs", "path"}``."""
    from importlib import resources

    from vehicle.schemas import validate
    p = Path(str(path))
    if not p.exists() and not str(path).endswith(".toml"):
        p = Path(str(resources.files("latstab_data"))) / "sweeps" / f"{path}.toml"
    if not p.is_file():
        raise SweepFileError(p, None, "file not found")
    from vehicle.datafiles import parse_toml
    raw = parse_toml(p, SweepFileError)
    top = validate(_SweepTop, raw, p, SweepFileError)
    from .controllers import CONTROLLERS
    for i, c in enumerate(top.controllers):
        if c in top.controllers[:i]:
            raise SweepFileError(p, f"controllers[{i}]", f"repeats {c!r}")
        if ":" in c:
            from .plugins import PluginError, load_object
            try:
                load_object(c, "controller")
            except PluginError as exc:
                raise SweepFileError(p, f"controllers[{i}]", str(exc)) from None
        elif c not in CONTROLLERS:
            raise SweepFileError(p, f"controllers[{i}]", f"must be one of {CONTROLLERS} or module:attr, got {c!r}")
    scenarios = {}
    base_ref, base_sha, base = _scenario_ref(p, "scenario", top.scenario)
    scenarios[base_ref] = (base_sha, base)
    fixed = _flatten(p, top.fixed, "fixed")
    for key, value in fixed.items():
        _check_value(p, f"fixed.{key}", _key_type(p, key), value)
    if plant is not None or top.plant is not None:
        if "plant" in fixed:
            raise SweepFileError(p, "fixed.plant", "the plant is given twice (also at the top level or --plant)")
        fixed["plant"] = plant if plant is not None else top.plant
        _check_plant(p, "plant" if plant is None else "--plant", fixed["plant"])
    designs = []
    grid = _flatten(p, top.grid, "grid")
    for key, values in grid.items():
        tp = _key_type(p, key)
        if key in fixed:
            raise SweepFileError(p, f"grid.{key}", "given twice (also in fixed or as the plant)")
        if not isinstance(values, list) or not values:
            raise SweepFileError(p, f"grid.{key}", f"must be a non-empty list of values, got {values!r}")
        for j, value in enumerate(values):
            _check_value(p, f"grid.{key}[{j}]", tp, value)
            if value in values[:j]:
                raise SweepFileError(p, f"grid.{key}[{j}]", f"repeats the value {value!r}")
        if key == "scenario":
            for j, name in enumerate(values):
                ref, sha, sc = _scenario_ref(p, f"grid.scenario[{j}]", name)
                scenarios[ref] = (sha, sc)
                values[j] = ref
        if key == "plant":
            if plant is not None:
                raise SweepFileError(p, "grid.plant", "--plant overrides the plant; drop one of them")
            for j, value in enumerate(values):
                _check_plant(p, f"grid.plant[{j}]", value)
    if grid:
        keys = sorted(grid)
        designs += [dict(zip(keys, combo)) for combo in itertools.product(*(grid[k] for k in keys))]
    rnd = dict(top.random)
    if rnd:
        head = validate(_RandomN, {k: rnd.pop(k) for k in ("n", "seed") if k in rnd}, p, SweepFileError, "random")
        rnd = _flatten(p, rnd, "random")
        rng = np.random.default_rng(head.seed)
        for key, rng_range in rnd.items():
            tp = _key_type(p, key)
            if key in fixed or key in grid:
                raise SweepFileError(p, f"random.{key}", "given twice (also in fixed or grid)")
            if key in ("scenario", "plant", "run.plant_tire") or not (
                    isinstance(rng_range, list) and len(rng_range) == 2
                    and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in rng_range)
                    and rng_range[0] < rng_range[1]):
                raise SweepFileError(p, f"random.{key}", f"must be [low, high] numbers with low < high, got {rng_range!r}")
            for j, v in enumerate(rng_range):
                _check_value(p, f"random.{key}[{j}]", tp, float(v) if "controller.N" != key else v)
        keys = sorted(rnd)
        if "controller.N" in rnd:
            raise SweepFileError(p, "random.controller.N", "a horizon is an integer: sweep it in [grid]")
        designs += [{k: float(rng.uniform(*rnd[k])) for k in keys} for _ in range(head.n)]
    elif "random" in raw:
        raise SweepFileError(p, "random.n", "required key is missing")
    if not designs:
        designs = [{}]
    runs = []
    for design in designs:
        for ctrl in top.controllers:
            params = {"scenario": base_ref, **fixed, **design, "controller": ctrl, "steps": top.steps}
            params["scenario_sha"] = scenarios[params["scenario"]][0]
            sc_plant = scenarios[params["scenario"]][1].plant.get("kind")
            code = plugin_sha([ctrl, params.get("plant") or sc_plant])
            if code:
                params["plugin_sha"] = code
            runs.append({"run_id": run_id(params), **params})
    ids = [r["run_id"] for r in runs]
    if len(set(ids)) != len(ids):
        raise SweepFileError(p, "grid", "the design repeats a run (two identical parameter sets)")
    built: set = set()
    for r in runs:           # every run as execute_run will set it up: its errors now, not after hours
        try:
            sc_r, plant_params = apply_params(r, scenarios[r["scenario"]][1])
            spec = run_plant(r, sc_r) or sc_r.plant.get("kind")
            kind = spec["kind"] if isinstance(spec, dict) else spec
            key = json.dumps([r["scenario"], spec], sort_keys=True, default=str)
            if ":" in str(kind) and key not in built:
                # a user's plant is built once per scenario and options, as a run will build it: a factory
                # that raises, a plant that lacks a member or cannot apply the commands, refused now
                from .plants import make_plant
                built.add(key)
                make_plant(sc_r, spec, plant_params)
        except (ValueError, TypeError) as exc:
            where = ", ".join(f"{k} = {r[k]!r}" for k in r if "." in k or k in ("plant",)) or r["scenario"]
            raise SweepFileError(p, None, f"the run with {where}: {' '.join(str(exc).split())}") from None
    return {"name": top.name or p.stem, "scenario": base.name, "controllers": top.controllers, "steps": top.steps,
            "runs": runs, "path": str(p)}


def apply_params(params: dict, sc=None):
    """(scenario, plant vehicle or None) of a run's parameters, checked as the run applies them."""
    from vehicle.scenarios import load_scenario

    from .plants import make_plant
    sc = sc or load_scenario(params["scenario"])
    run_changes, ctrl_changes, plant_scale = {}, {}, {}
    for key, val in params.items():
        kind, dot, name = key.partition(".")
        if not dot or key.startswith(PLANT_OPTIONS):  # run_id, scenario, scenario_sha, controller, steps, plant
            continue
        if kind == "run":
            run_changes[name] = float(val) if name != "plant_tire" else val
        elif kind == "controller":
            old = getattr(sc.settings, name)
            if isinstance(old, tuple) and not isinstance(val, (list, str)):
                ctrl_changes[name] = tuple(float(v) for v in np.broadcast_to(float(val), (len(old),)))
            else:
                ctrl_changes[name] = tuple(val) if isinstance(val, list) else val
        elif kind == "model_error":
            plant_scale[name] = float(val)
    if "bank" in run_changes and sc.reference.get("kind") == "oval":
        raise ValueError("run.bank: the oval sets its own bank (its reference's bank_turn, bank_front, bank_back)")
    if ctrl_changes:
        from vehicle.problem import SettingsError
        try:
            run_changes["settings"] = dataclasses.replace(sc.settings, **ctrl_changes)
        except SettingsError as exc:
            raise ValueError(f"controller: {exc}") from None
        s = run_changes["settings"]
        n = 8 if sc.vehicle.model == "general_ev" else (6 if s.path_model else 5)
        from vehicle.problem import decision_map
        for k, want in (("Q", n), ("R", len(decision_map(s)[0]))):
            if len(getattr(s, k)) != want:
                raise ValueError(f"controller.{k}: {len(getattr(s, k))} weights, the model needs {want}")
    sc = sc.replace(**run_changes)
    if "C_alpha" in plant_scale and sc.vehicle.C_alpha_f is not None:      # per-axle files scale both axles
        plant_scale.update(C_alpha_f=plant_scale["C_alpha"], C_alpha_r=plant_scale["C_alpha"])
    plant = sc.vehicle.replace(**{k: getattr(sc.vehicle, k) * f for k, f in plant_scale.items()}) \
        if plant_scale else None
    if params.get("plant") not in (None, "latstab", "latstab-python") or sc.plant.get("kind") != "latstab":
        kind = params.get("plant") or sc.plant.get("kind")
        if plant_scale:
            raise ValueError(f"model_error: changes the latstab plant's vehicle; the plant here is {kind}")
        if {"mu_scale", "plant_tire"} & set(run_changes):
            raise ValueError(f"run.mu_scale and run.plant_tire apply to the latstab plant; the plant here is {kind}")
    spec = run_plant(params, sc)
    if spec is not None and ":" not in str(spec if isinstance(spec, str) else spec["kind"]):
        make_plant(sc, spec, plant)          # a kind that cannot drive this scenario fails here
    # (a user's plant is built by load_sweep, once per scenario and options)
    return sc, plant


def execute_run(params: dict, with_trajectory: bool = False, call_timeout: float | None = None, out=None):
    """Run one closed loop and return its row (parameters, metrics, status).  Never raises.

    With ``with_trajectory`` returns ``(row, trajectory DataFrame or None)``.  ``call_timeout``: the
    limit of each call into the plant or controller [s] (:mod:`comparison.boundary`); ``out``: the
    sweep's folder, where a run that ended in an error leaves its traceback (``_logs/<run_id>.log``)
    and a call that could not be stopped its reason, before its worker ends itself.
    """
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    row = dict(params)
    t0 = time.perf_counter()
    df = None
    stuck_file = Path(out) / f".stuck-{params['run_id']}" if out is not None and "run_id" in params else None
    if stuck_file is not None and stuck_file.is_file():
        # this run's call hung in C past its limit and its worker ended itself; not again
        row.update(_stuck(stuck_file))
        row[TIMING_PREFIX + "run_s"] = 0.0
        return (row, None) if with_trajectory else row

    def on_stuck(err):
        if stuck_file is not None:
            stuck_file.write_text(json.dumps({"error": err.line() + "; its worker was ended", "step": err.step}))
        os._exit(70)                   # the thread cannot be stopped: the nanny starts a new worker
    try:
        from .closed_loop import run_closed_loop
        from .metrics import trajectory_metrics
        sc, plant = apply_params(params)
        df = run_closed_loop(sc, params["controller"], steps=params["steps"], plant_params=plant,
                             plant=run_plant(params, sc), call_timeout=call_timeout, on_stuck=on_stuck)
        row.update(trajectory_metrics(df, sc))
        if not df.empty:           # (an error at the first step leaves no figures)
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
        if df.attrs["status"] == "error":
            row["status"], row["error"] = "error", df.attrs["error_reason"]
            if out is not None and df.attrs.get("error_traceback"):
                logs = Path(out) / "_logs"
                logs.mkdir(exist_ok=True)
                (logs / f"{params['run_id']}.log").write_text(f"# {df.attrs['error_reason']}\n"
                                                              f"{df.attrs['error_traceback']}")
    except Exception as exc:  # noqa: BLE001 - a failed run is a row, never the end of the sweep
        row["status"], row["error"] = "error", f"{type(exc).__name__}: {exc}"
    row[TIMING_PREFIX + "run_s"] = time.perf_counter() - t0
    if with_trajectory:
        return row, df
    return row


def _stuck(path: Path) -> dict:
    """The row fields of a run whose call could not be stopped (the note its worker left at ``path``)."""
    try:
        note = json.loads(path.read_text())
        return {"status": "error", "error": str(note["error"]), "run_status": "error",
                "error_at_step": float(note["step"]) if note.get("step") is not None else None}
    except (ValueError, KeyError, OSError):
        return {"status": "error", "error": "a call could not be stopped; its worker was ended"}


def write_manifest(out: Path, spec: dict) -> None:
    """The sweep's record in its folder's ``MANIFEST``, beside those of other sweeps that wrote there: name,
    file text, runs, versions, this start."""
    import datetime
    import platform
    from importlib.metadata import PackageNotFoundError, version
    versions = {"python": platform.python_version()}
    for name in ("latstab", "numpy", "osqp", "casadi", "pyomo", "dask"):
        try:
            versions[name] = version(name)
        except PackageNotFoundError:
            pass
    path = spec.get("path")
    text = Path(path).read_text() if path and Path(path).is_file() else ""
    record = {"name": spec.get("name", ""), "path": str(path or ""), "file_text": text, "runs": len(spec["runs"]),
              "versions": versions, "started": datetime.datetime.now().isoformat(timespec="seconds")}
    try:           # every sweep that wrote into the folder keeps its record; a rerun of one replaces its own
        sweeps = list(json.loads((out / MANIFEST).read_text()).get("sweeps", []))
    except (OSError, ValueError, AttributeError):
        sweeps = []
    sweeps = [s for s in sweeps if (s.get("name"), s.get("file_text")) != (record["name"], text)] + [record]
    tmp = out / f".{MANIFEST}.tmp"
    tmp.write_text(json.dumps({"sweeps": sweeps}, indent=1))
    os.replace(tmp, out / MANIFEST)


def done_ids(out: Path) -> set[str]:
    """Run ids already written to the output dataset."""
    if not out.exists():
        return set()
    return {p.stem[len("part-"):] for p in out.glob("part-*.parquet")}


def row_schema(spec: dict):
    """The one pyarrow schema of a sweep's part files: every parameter of its design, status and error,
    every metric the scenarios can give (:func:`comparison.metrics.metric_columns`) and the timings;
    what a row lacks (an error row's metrics) is null.  ``pandas.read_parquet(folder)`` then reads
    every column whichever part comes first."""
    import pyarrow as pa

    from vehicle.scenarios import load_scenario

    from .metrics import metric_columns
    types = {}
    for r in spec["runs"]:
        for k, v in r.items():
            if v is None:
                types.setdefault(k, None)
            elif isinstance(v, bool):
                types[k] = types.get(k) or pa.bool_()
            elif isinstance(v, int) and types.get(k) in (None, pa.int64()):
                types[k] = pa.int64()
            elif isinstance(v, (int, float)):
                types[k] = pa.float64()
            else:
                types[k] = pa.string()
    types = {k: (t if t is not None else pa.int64()) for k, t in types.items()}
    types.update(status=pa.string(), error=pa.string())
    scenarios = [load_scenario(name) for name in sorted({r["scenario"] for r in spec["runs"]})]
    for k, kind in metric_columns(scenarios).items():
        types[k] = pa.string() if kind == "str" else pa.float64()
    types["within_margins"] = pa.bool_()
    for k in ("step_p50_ms", "step_max_ms", "run_s"):
        types[TIMING_PREFIX + k] = pa.float64()
    return pa.schema(list(types.items()))


def write_row(out: Path, row: dict, schema=None) -> None:
    """One row as its own Parquet part file, atomically (with ``schema``: every part alike)."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    out.mkdir(parents=True, exist_ok=True)
    values = {k: (json.dumps(v) if isinstance(v, (list, tuple, dict)) else v) for k, v in row.items()}
    if schema is None:
        table = pa.Table.from_pandas(pd.DataFrame([values]), preserve_index=False)
    else:
        extra = sorted(set(values) - set(schema.names))
        if extra:
            raise ValueError(f"row {row['run_id']}: columns outside the sweep's schema: {extra}")
        cols = {}
        for f in schema:
            v = values.get(f.name)
            if v is not None and pa.types.is_floating(f.type):
                v = float(v)
            elif v is not None and pa.types.is_string(f.type):
                v = str(v)
            cols[f.name] = [v]
        table = pa.Table.from_pydict(cols, schema=schema)
    tmp = out / f".part-{row['run_id']}.parquet.tmp"
    pq.write_table(table, tmp)
    os.replace(tmp, out / f"part-{row['run_id']}.parquet")


def write_trajectory(out: Path, rid: str, df: pd.DataFrame) -> None:
    """A run's trajectory under ``<out>/_trajectories`` (the leading _ keeps it out of the row dataset)."""
    folder = out / "_trajectories"
    folder.mkdir(parents=True, exist_ok=True)
    frame = df.reset_index()
    if "flags" in frame:              # (a run that ended at its first step has no rows and no columns)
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


#: what a closed loop of the realtime controller imports as it runs (lazily, so that the command line
#: starts quickly): a forked worker inherits them instead of importing them before its first run
RUN_MODULES = ("comparison.closed_loop", "comparison.metrics", "comparison.controllers", "realtime.controller",
               "vehicle.trim", "vehicle.models.jacobian", "vehicle.disturbance")

def default_start_method() -> str:
    """``fork`` on Linux, where a worker forked from this process starts with its imports (numpy,
    SciPy, pandas, CasADi and the packages: about 2 s a spawned worker spends before its first run);
    ``spawn`` elsewhere (macOS's system libraries are not fork-safe)."""
    return "fork" if sys.platform.startswith("linux") else "spawn"


SCHEDULER_TIMEOUT = 10.0         # [s] to reach a running scheduler given by --scheduler


def run_sweep(sweep, out, scheduler: str | None = None, workers: int | None = None, progress=None,
              trajectories: bool = False, start_method: str | None = None, call_timeout: float | None = None) -> dict:
    """Expand, skip what is done, run the rest on Dask, write rows as they arrive.

    ``trajectories`` also keeps each run's closed-loop DataFrame as
    ``<out>/_trajectories/<run_id>.parquet`` (written before its row, so a row
    implies its trajectory).  ``start_method`` is how a LocalCluster's workers start
    (:data:`comparison.names.START_METHODS`, default :func:`default_start_method`); a forked worker
    already holds the modules a run needs, which are imported here first.

    ``call_timeout``: the limit of each call into a run's plant or controller [s]
    (:mod:`comparison.boundary`).  SIGTERM ends the sweep as Ctrl-C does (a KeyboardInterrupt: the
    rows written stay, a rerun resumes).

    Returns counts: ``{"total", "skipped", "ran", "errors", "diverged"}``.
    """
    from dask.distributed import Client, LocalCluster
    spec = load_sweep(sweep) if not isinstance(sweep, dict) else sweep
    out = Path(out)
    from .cli_values import output_dir
    output_dir(out, "--out")
    write_manifest(out, spec)
    schema = row_schema(spec)
    done = done_ids(out)
    todo = [r for r in spec["runs"] if r["run_id"] not in done]
    counts = {"total": len(spec["runs"]), "skipped": len(spec["runs"]) - len(todo), "ran": 0, "errors": 0,
              "diverged": 0}
    if not todo:
        return counts
    method = start_method or default_start_method()
    if method not in START_METHODS:
        raise ValueError(f"start_method: {method!r} is not one of {', '.join(START_METHODS)}")
    with contextlib.ExitStack() as stack:
        if scheduler:
            try:
                client = stack.enter_context(Client(scheduler, timeout=SCHEDULER_TIMEOUT))
            except ValueError as exc:
                raise ValueError(f"--scheduler {scheduler}: not a scheduler address such as "
                                 f"tcp://host:8786 ({' '.join(str(exc).split())})") from None
            except (OSError, TimeoutError) as exc:
                raise ValueError(f"--scheduler {scheduler}: no Dask scheduler answered within "
                                 f"{SCHEDULER_TIMEOUT:g} s ({type(exc).__name__}: {' '.join(str(exc).split())})") from None
        else:
            import dask
            if method == "fork":
                for module in RUN_MODULES:        # imported once here, inherited by every worker
                    importlib.import_module(module)
                # a forked worker also inherits this process's BLAS thread pools (a spawned one is
                # started with one thread): two workers of two BLAS threads each on two cores ran
                # each closed loop 1.4x slower
                from threadpoolctl import threadpool_limits
                stack.enter_context(threadpool_limits(limits=1))
                # the first run here: every worker then starts with what it built (the compiled plant
                # and kernel loaded, the trims of its road), instead of each building them again
                # (a run of latstab's own code only: a user's plug-in runs in a worker, where an os._exit
                # or a KeyboardInterrupt of its own ends that worker's task, not the sweep)
                first = next((r for r in todo if not r.get("plugin_sha")), None)
                if first is not None:
                    _record(execute_run(first, trajectories, call_timeout, str(out)), out, schema, counts, progress,
                            trajectories)
                    todo = [r for r in todo if r is not first]
                if not todo:
                    return counts
            n = workers or max(1, os.cpu_count() or 1)
            # read whenever a nanny starts its worker: at start-up and at a restart after a kill
            stack.enter_context(dask.config.set({"distributed.worker.multiprocessing-method": method}))
            with _ctrl_c_deferred():
                cluster = stack.enter_context(_start_cluster(LocalCluster, n))
                client = stack.enter_context(Client(cluster))
        _collect(client, todo, out, schema, counts, progress, trajectories, call_timeout)
    return counts


#: how many times a LocalCluster is started before its failure is the sweep's
CLUSTER_STARTS = 3


def _start_cluster(LocalCluster, n: int):
    """A LocalCluster of ``n`` worker processes; a worker lost while it starts (killed, out of memory:
    ``Nanny failed to start``) is a new start, up to :data:`CLUSTER_STARTS` in all."""
    for attempt in range(1, CLUSTER_STARTS + 1):
        try:
            # the scheduler's HTTP server always starts (None means the default 8787, and a
            # warning whenever another cluster holds it): a free local port instead
            return LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address="127.0.0.1:0",
                                host="127.0.0.1", silence_logs=50)
        except (RuntimeError, OSError, TimeoutError) as exc:
            if attempt == CLUSTER_STARTS:
                raise ValueError(f"the local Dask cluster did not start in {CLUSTER_STARTS} tries: "
                                 f"{' '.join(str(exc).split())}") from None
            print(f"the local Dask cluster did not start ({' '.join(str(exc).split())}); starting it again",
                  file=sys.stderr, flush=True)


@contextlib.contextmanager
def _sigterm_as_ctrl_c():
    """SIGINT and SIGTERM to the sweep's process end it as Ctrl-C does (a KeyboardInterrupt: the rows
    written stay, and it says how to resume).  SIGINT is taken even where the process was started with
    it ignored (a background job of a shell without job control: ``kill -INT`` was then lost and the
    sweep ran to its end); SIGTERM (``kill``, a job scheduler's stop) would end it without a word."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    here = os.getpid()
    previous = {}

    def stop(signum, frame):
        if os.getpid() != here:      # a worker forked from this process: as the signal was before
            before = previous[signum]
            if callable(before):
                return before(signum, frame)
            if before == signal.SIG_IGN:
                return None
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)
            return None
        raise KeyboardInterrupt
    with _handling((signal.SIGINT, signal.SIGTERM), stop, previous):
        yield


@contextlib.contextmanager
def _handling(signals, handler, previous: dict):
    """``handler`` for ``signals`` while open (their handlers before, in ``previous``, restored)."""
    for sig in signals:
        previous[sig] = signal.signal(sig, handler)
    try:
        yield
    finally:
        for sig, before in previous.items():
            signal.signal(sig, before)


@contextlib.contextmanager
def _ctrl_c_deferred():
    """Ctrl-C (or SIGTERM) while a LocalCluster starts is taken once it is up (a KeyboardInterrupt then),
    so that it is closed as any other; interrupted halfway, its exit hook printed a traceback."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught, here, previous = [], os.getpid(), {}

    def later(signum, frame):
        if os.getpid() != here:      # a worker forked meanwhile: the signal's default (the nanny's SIGTERM)
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)
            return
        caught.append(signum)
    with _handling((signal.SIGINT, signal.SIGTERM), later, previous):   # SIGTERM is Ctrl-C too
        yield
    if caught:
        raise KeyboardInterrupt


def _collect(client, todo: list, out: Path, schema, counts: dict, progress, trajectories: bool,
             call_timeout: float | None = None) -> None:
    """Submit the runs to ``client`` and write each row as it arrives (counting into ``counts``).

    Runs of one scenario and one set of run.* values (speed, bank, friction) share their road's trims:
    each such group goes to one worker, so the trims of a group are solved once, not once per worker.
    That restriction names a worker's address, which a restarted worker does not keep; and when every
    worker was lost at once the scheduler never gives such a run to the new ones, even with
    ``allow_other_workers`` (the sweep stalled with its workers idle).  So the runs are watched: a run
    restricted to a worker that is gone is submitted again, to a worker that is there."""
    from dask.distributed import wait
    groups: dict = {}

    def submit(r, workers, attempt=0):
        g = groups.setdefault(json.dumps([r.get("scenario")] + sorted((k, str(v)) for k, v in r.items()
                                                                      if k.startswith("run."))), len(groups))
        where = {"workers": [workers[g % len(workers)]], "allow_other_workers": True} if workers else {}
        fut = client.submit(execute_run, r, trajectories, call_timeout, str(out),
                            key=f"run-{r['run_id']}" + (f"-again{attempt}" if attempt else ""),
                            pure=False, retries=2, **where)
        return fut, (r, where.get("workers", [None])[0], attempt)

    live = sorted(client.scheduler_info().get("workers", {}))
    pending = dict(submit(r, live) for r in todo)
    while pending:
        try:
            done = wait(list(pending), timeout=WATCH_INTERVAL, return_when="FIRST_COMPLETED").done
        except TimeoutError:              # distributed's wait raises when nothing finished in time
            done = set()
        for fut in done:
            params = pending.pop(fut)[0]
            try:
                result = fut.result()
            except Exception as exc:  # noqa: BLE001 - a lost task still gets its row
                stuck = out / f".stuck-{params['run_id']}"
                why = (f"its worker process ended each time it ran it ({type(exc).__name__}): the plug-in or the "
                       "model ended the process (os._exit, a crash)" if type(exc).__name__ == "KilledWorker"
                       else f"{type(exc).__name__}: {exc}")
                row = {**params, **(_stuck(stuck) if stuck.is_file() else {"status": "error", "error": why})}
                result = (row, None) if trajectories else row
            _record(result, out, schema, counts, progress, trajectories)
        now = sorted(client.scheduler_info().get("workers", {}))
        if now == live:
            continue
        live = now
        for fut, (r, worker, attempt) in list(pending.items()):
            if worker is not None and worker not in live and fut.status == "pending":
                del pending[fut]
                fut.cancel()
                # again without a restriction: a run that ends its worker each time (a plug-in's
                # os._exit) then fails as Dask's allowed failures say, instead of being sent on forever
                new, info = submit(r, [], attempt + 1)
                pending[new] = info


#: how often a sweep looks for lost workers while it waits for rows [s]
WATCH_INTERVAL = 1.0


def _record(result, out: Path, schema, counts: dict, progress, trajectories: bool) -> None:
    """Write one run's row (and with ``trajectories`` its DataFrame first) and count it."""
    row, traj = result if trajectories else (result, None)
    if traj is not None:
        write_trajectory(out, row["run_id"], traj)
    write_row(out, row, schema)
    counts["ran"] += 1
    counts["errors"] += row.get("status") == "error"
    counts["diverged"] += row.get("status") == "diverged"
    if progress:
        progress(counts["skipped"] + counts["ran"], counts["total"], row["run_id"])


def run(args) -> int:
    from .cli_values import interrupted, output_dir
    from .progress import Progress
    spec = load_sweep(args.sweep, plant=args.plant)
    output_dir(args.out, "--out")
    bar = Progress(f"sweep {spec['name']}")
    t0 = time.perf_counter()
    try:
        with _sigterm_as_ctrl_c():
            counts = run_sweep(spec, args.out, args.scheduler, args.workers, progress=bar.update,
                               trajectories=args.trajectories, start_method=args.start_method,
                               call_timeout=args.call_timeout)
    except KeyboardInterrupt:
        bar.close()
        done = len(done_ids(Path(args.out)) & {r["run_id"] for r in spec["runs"]})
        return interrupted(f"{done} of {len(spec['runs'])} runs are written to {args.out}; "
                           "run the same command again to resume")
    bar.close()
    wall = time.perf_counter() - t0
    rate = counts["ran"] / wall * 60 if counts["ran"] else 0.0
    print(f"{spec['name']}: {counts['total']} runs, {counts['skipped']} already done, {counts['ran']} ran "
          f"({counts['errors']} errors, {counts.get('diverged', 0)} diverged) in {wall:.1f} s ({rate:.1f} runs/min); rows in {args.out}")
    return 0
