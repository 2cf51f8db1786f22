"""Scenarios: a vehicle, a manoeuvre, a controller setting, as validated TOML.

Model card
----------
A scenario file in ``data/scenarios`` has top-level ``name``, ``description``,
``vehicle`` (shipped name or path) and tables:

* ``[run]``: ``speed`` [m/s], ``steps``, ``bank`` [rad], ``mu_scale`` [-],
  ``state_error`` [-] (the controller's model states are (1 - e) times the
  true ones: path errors, side-slip, yaw and roll; the paper's 5 % case),
  ``plant_tire`` (dugoff | dugoff_small_angle | pacejka | linear; default the vehicle
  file's ``tire_model``, the law the controller linearizes), ``hold_speed``
  (true: an ideal speed controller holds u, the paper's assumption);
* ``[controller]``: any :class:`vehicle.problem.MPCSettings` field (the rest
  are the paper's, :func:`vehicle.problem.paper_settings`); without
  ``steer_time_constant`` the controller models the ``[actuators]`` servo lag;
* ``[reference]``: ``kind = "checkpoints"`` with ``checkpoints = [[x, y], ...]``
  [m] (Dallara overtake) and optional ``path``: ``"smooth"`` (default with
  the path-tracking model: the C2 line through the checkpoints of
  :class:`vehicle.track.CheckpointPath`, previewed like a track), ``"lines"``
  (straight segments between checkpoints, no preview) or ``"paper"`` (the
  5-state model's only option: steer at the next checkpoint), ``kind = "oval"`` with optional ``radius``,
  ``straight`` [m], ``bank_turn``, ``bank_front``, ``bank_back`` [rad]
  (:class:`vehicle.track.Oval`; lap tracking of its centre line), or
  ``kind = "yaw_rate"`` with ``delta_d`` [rad] (the EV's driver request);
* ``[initial]``: ``torque`` (4 values) [N m], ``omega`` [rad/s] (EV wheel speeds),
  ``trim`` (VHS; default true: the car starts in the steady state of its line's
  start, its crab, side-slip and roll on a bank or in a turn; false starts it
  straight with every lateral state zero);
* ``[plant]``: the plant the controller drives (:mod:`vehicle.plant_interface`):
  ``kind = "latstab"`` (default: the nonlinear double-track plant, with optional
  ``tire``, the same as ``run.plant_tire``), ``"commonroad-mb"``, ``"commonroad-std"``
  or ``"commonroad-st"`` (:mod:`vehicle.commonroad_plant`, with ``vehicle``,
  ``steer_time_constant`` [s], ``steering_rate_max`` [rad/s], ``speed_gain`` [1/s],
  ``settle_time`` [s]; a flat road only, every bank 0, and a controller that steers the
  front wheels only), or a user's plant as ``"module:attr"`` with an ``options``
  table passed to it as keyword arguments;
* ``[actuators]``: ``steer_time_constant`` [s], ``steer_rate_max`` [rad/s], ``steer_dead_time``
  [s], ``torque_time_constant`` [s] in front of the plant (:mod:`vehicle.actuators`; default ideal);
* ``[vehicle_changes]``: numeric vehicle fields that differ in this scenario
  (controller and plant alike), e.g. ``alpha_max``.

Every key is checked on load; an unknown, missing or out-of-range key fails
with the file, the key and the reason.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from pathlib import Path

from .actuators import Actuators
from .commonroad_plant import MODELS as CR_MODELS, VEHICLES as CR_VEHICLES
from .datafiles import read_toml, shipped
from .models import ACTUATOR_CONFIGS
from .params import VehicleFileError, VehicleParams, load_vehicle
from .problem import MPCSettings, SettingsError, decision_map, paper_settings
from .geometry import STEER_RATE_LIMIT
from .schemas import ScenarioFile, validate
PLANT_TIRES = ("dugoff", "dugoff_small_angle", "pacejka", "linear")


class ScenarioFileError(ValueError):
    """A scenario file is missing or holds a bad key."""

    def __init__(self, path, key, reason):
        self.path, self.key, self.reason = str(path), key, reason
        super().__init__(f"{path}: field '{key}': {reason}" if key else f"{path}: {reason}")


@dataclass(frozen=True, kw_only=True)
class Scenario:
    """One closed-loop experiment.

    Attributes
    ----------
    name, description : str
    vehicle : VehicleParams
        Controller's and (unless ``plant_vehicle``) plant's vehicle.
    settings : MPCSettings
        The MPC.
    speed : float
        Longitudinal speed [m/s], held by an ideal speed controller.
    steps : int
        Closed-loop steps.
    bank : float
        Road bank [rad].
    mu_scale : float
        Friction scale of the plant's road [-].
    state_error : float
        The controller's model states are (1 - state_error) times the true ones: the path
        errors e_y, e_psi (or y to the checkpoint) and v_y, r, phi, phi_dot.
    plant_tire : str or None
        The latstab plant's tire law (None: the vehicle file's).
    plant : dict
        ``kind`` and its options (see the module card).
    hold_speed : bool
        An ideal speed controller holds u (the paper's assumption); false lets
        the plant's longitudinal force change it.
    reference : dict
        ``kind`` and its data (see the module card).
    torque, omega : tuple, float
        Initial wheel torques [N m] and EV wheel speeds [rad/s].
    start_trim : bool
        VHS: start in the steady state of the line's start (crab on a bank).
    path : str
        Source file.
    """

    name: str
    description: str
    vehicle: VehicleParams
    settings: MPCSettings
    speed: float
    steps: int
    bank: float = 0.0
    mu_scale: float = 1.0
    state_error: float = 0.0
    plant_tire: str | None = None
    plant: dict = field(default_factory=lambda: {"kind": "latstab"})
    actuators: Actuators = field(default_factory=Actuators)
    hold_speed: bool = True
    reference: dict = field(default_factory=dict)
    torque: tuple = (0.0, 0.0, 0.0, 0.0)
    omega: float | None = None
    start_trim: bool = True
    path: str = ""

    @property
    def dt(self) -> float:
        """Sample time [s]."""
        return self.settings.dt

    def replace(self, **changes) -> "Scenario":
        """A copy with fields changed.  A new ``bank`` re-lays a smooth checkpoint line across it (its
        trims depend on it); the oval sets its own bank and refuses one."""
        vals = {f.name: getattr(self, f.name) for f in fields(self)}
        vals.update(changes)
        if "bank" in changes and changes["bank"] != self.bank:
            track = self.reference.get("track")
            if self.reference.get("kind") == "oval":
                raise ValueError("the oval sets its own bank (reference.bank_turn, bank_front, bank_back)")
            if track is not None and "reference" not in changes:
                from .track import CheckpointPath
                vals["reference"] = {**self.reference, "track": CheckpointPath(self.reference["checkpoints"],
                                                                               bank=float(changes["bank"]))}
        return Scenario(**vals)


def _typed(path, key, value, kind):
    if kind is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        if not math.isfinite(value):
            raise ScenarioFileError(path, key, f"must be finite, got {value}")
        return float(value)
    if kind is int and isinstance(value, int) and not isinstance(value, bool):
        return value
    if kind is str and isinstance(value, str):
        return value
    if kind is bool and isinstance(value, bool):
        return value
    raise ScenarioFileError(path, key, f"must be {kind.__name__}, got {value!r}")


def parse_scenario(raw: dict, path) -> Scenario:
    """Validate a parsed scenario document (:class:`vehicle.schemas.ScenarioFile`, then the checks
    that need the vehicle and the settings)."""
    doc = validate(ScenarioFile, raw, path, ScenarioFileError)
    vehicle_ref = doc.vehicle
    if "/" in vehicle_ref or vehicle_ref.endswith(".toml"):
        vp = Path(vehicle_ref)
        vehicle_ref = str(vp if vp.is_absolute() else Path(path).parent / vp)
    try:
        vehicle = load_vehicle(vehicle_ref)
    except VehicleFileError as exc:
        if exc.key is not None:         # the vehicle file itself holds a bad field: it is named
            raise
        raise ScenarioFileError(path, "vehicle", f"{exc.reason} ({exc.path})") from None
    if doc.vehicle_changes:
        own = {f.name for f in fields(VehicleParams)}
        for k in doc.vehicle_changes:
            if k not in own:
                raise ScenarioFileError(path, f"vehicle_changes.{k}", "a vehicle file's field that is not one parameter "
                                        "(it is converted as the file states it: the roll inertia about its axis, the "
                                        "heights two of three); change it in a copy of the vehicle file")
        try:
            vehicle = vehicle.replace(**{k: float(v) for k, v in doc.vehicle_changes.items()})
        except ValueError as exc:
            raise ScenarioFileError(path, "vehicle_changes", getattr(exc, "reason", str(exc))) from None
    run = doc.run
    vals = {k: getattr(run, k) for k in run.model_fields_set}
    vals["speed"], vals["steps"] = float(run.speed), run.steps
    for key in ("bank", "mu_scale", "state_error"):
        if key in vals:
            vals[key] = float(vals[key])
    ctrl = doc.controller.given()
    if "steer_time_constant" not in ctrl and doc.actuators.steer_time_constant:
        # the controller knows the servo it drives unless its table says otherwise
        ctrl["steer_time_constant"] = float(doc.actuators.steer_time_constant)
    try:
        settings = paper_settings(vehicle, **ctrl)
        decisions, _ = decision_map(settings)
    except (SettingsError, TypeError) as exc:
        raise ScenarioFileError(path, "controller", str(exc)) from None
    if vehicle.model == "general_ev":
        states = 8
    else:
        states = 6 if settings.path_model else 5
    for key, want, what in (("Q", states, "states"), ("R", len(decisions), f"decisions {decisions}")):
        if len(getattr(settings, key)) != want:
            raise ScenarioFileError(path, f"controller.{key}",
                                    f"has {len(getattr(settings, key))} weights but the model has {want} {what}")
    if not isinstance(settings.P, str) and len(settings.P) != states:
        raise ScenarioFileError(path, "controller.P", f"has {len(settings.P)} weights but the model has {states} states")
    r = doc.reference
    ref = {"kind": r.kind}
    if r.kind == "checkpoints":
        if vehicle.model != "vhs":
            raise ScenarioFileError(path, "reference.kind", "checkpoints need a VHS vehicle")
        ref["checkpoints"] = tuple((float(a), float(b)) for a, b in r.checkpoints)
        styles = ("smooth", "lines") if settings.path_model else ("paper",)
        style = r.path or styles[0]
        if style not in styles:
            model = "path-tracking model" if settings.path_model else "5-state model (path_model = false)"
            raise ScenarioFileError(path, "reference.path", f"with the {model} must be one of {styles}, got {style!r}")
        ref["path"] = style
        if style == "smooth":
            from .track import CheckpointPath
            try:
                ref["track"] = CheckpointPath(ref["checkpoints"], bank=vals.get("bank", 0.0))
            except ValueError as exc:
                raise ScenarioFileError(path, "reference.checkpoints", str(exc)) from None
    elif r.kind == "oval":
        if vehicle.model != "vhs":
            raise ScenarioFileError(path, "reference.kind", "the oval needs a VHS vehicle")
        geom = {k: float(getattr(r, k)) for k in r.model_fields_set if k != "kind"}
        ref.update(geom)
        try:
            from .track import Oval
            ref["track"] = Oval(**geom)
        except ValueError as exc:
            raise ScenarioFileError(path, "reference", str(exc)) from None
        if not settings.path_model:
            raise ScenarioFileError(path, "controller.path_model", "the oval needs the path-tracking model (true)")
        if "bank" in vals:
            raise ScenarioFileError(path, "run.bank", "the oval sets its own bank (reference.bank_turn, bank_front, "
                                                      "bank_back); run.bank would be ignored")
    else:
        ref["delta_d"] = float(r.delta_d)
    init = doc.initial
    if "trim" in init.model_fields_set and vehicle.model != "vhs":
        raise ScenarioFileError(path, "initial.trim", "only the VHS car starts in a trim")
    torque = tuple(float(v) for v in init.torque)
    omega = None if init.omega is None else float(init.omega)
    start_trim = init.trim
    plant = parse_plant(doc.plant, path, "plant")
    if "tire" in plant:
        if "plant_tire" in vals:
            raise ScenarioFileError(path, "plant.tire", "given twice (also as run.plant_tire)")
        vals["plant_tire"] = plant.pop("tire")
    if plant["kind"] in COMMONROAD_KINDS:
        banks = [vals.get("bank", 0.0)] + [ref.get(k, 0.0) for k in ("bank_turn", "bank_front", "bank_back")]
        if ref.get("kind") == "oval":
            banks += [ref["track"].bank_turn, ref["track"].bank_front, ref["track"].bank_back]
        if any(banks):
            raise ScenarioFileError(path, "plant.kind", f"{plant['kind']} has no road bank: it needs a flat road "
                                                        f"(every bank 0), got {max(banks, key=abs)!r} rad")
        steered = set(ACTUATOR_CONFIGS[settings.actuators]) - {"steer_fl", "steer_fr"}
        if steered:
            raise ScenarioFileError(path, "plant.kind", f"{plant['kind']} applies the front steer only (one acceleration, "
                                                        f"no wheel torques or rear steer); the controller's actuators = "
                                                        f"{settings.actuators!r} command {', '.join(sorted(steered))}")
    a = doc.actuators
    actuators = Actuators(steer_time_constant=float(a.steer_time_constant), steer_dead_time=float(a.steer_dead_time),
                          torque_time_constant=float(a.torque_time_constant),
                          steer_rate_max=math.inf if a.steer_rate_max is None else float(a.steer_rate_max))
    return Scenario(name=str(raw["name"]), description=str(raw.get("description", "")), vehicle=vehicle,
                    settings=settings, reference=ref, torque=torque, omega=omega, start_trim=start_trim, path=str(path),
                    plant=plant, actuators=actuators, **vals)


#: CommonRoad plant kinds and their options' checks (the models and parameter sets of vehicle.commonroad_plant).
COMMONROAD_KINDS = tuple(CR_MODELS)
from .plant import ENGINES as PLANT_ENGINES      # noqa: E402  compiled equations, or Python floats
_PLANT_OPTIONS = {
    "latstab": {"tire": (str, lambda v: v in PLANT_TIRES, f"must be one of {PLANT_TIRES}"),
                "engine": (str, lambda v: v in PLANT_ENGINES, f"must be one of {PLANT_ENGINES}")},
    "commonroad": {"vehicle": (str, lambda v: v in CR_VEHICLES, f"must be one of {', '.join(CR_VEHICLES)}"),
                   "steer_time_constant": (float, lambda v: 1e-3 <= v <= 1.0, "must be in [0.001, 1] s"),
                   "steering_rate_max": (float, lambda v: 0 < v <= STEER_RATE_LIMIT,
                                         f"must be in (0, {STEER_RATE_LIMIT:g}] rad/s"),
                   "speed_gain": (float, lambda v: 0 < v <= 50, "must be in (0, 50] 1/s"),
                   "settle_time": (float, lambda v: 0 <= v <= 30, "must be in [0, 30] s")},
}


def parse_plant(table, path, where: str = "plant") -> dict:
    """Validate a ``[plant]`` table (or a ``--plant`` value as ``{"kind": ...}``); returns a new dict."""
    if isinstance(table, str):
        table = {"kind": table}
    if not isinstance(table, dict):
        raise ScenarioFileError(path, where, f"must be a table with 'kind', got {table!r}")
    table = dict(table)
    kind = table.pop("kind", "latstab")
    if not isinstance(kind, str):
        raise ScenarioFileError(path, f"{where}.kind", f"must be a string, got {kind!r}")
    out = {"kind": kind}
    if kind == "latstab-python":          # the latstab plant on Python floats (the compiled engine's oracle)
        if "engine" in table:
            raise ScenarioFileError(path, f"{where}.engine", "kind 'latstab-python' already sets the engine")
        kind, out = "latstab", {"kind": "latstab", "engine": "python"}
    if ":" in kind:
        module, _, attr = kind.partition(":")
        if not (module and attr and all(part.isidentifier() for part in module.split(".") + attr.split("."))):
            raise ScenarioFileError(path, f"{where}.kind", f"a user's plant is 'module:attr', got {kind!r}")
        options = table.pop("options", {})
        if not isinstance(options, dict):
            raise ScenarioFileError(path, f"{where}.options", "must be a table of keyword arguments")
        out["options"] = dict(options)
        allowed = {}
    elif kind == "latstab":
        allowed = _PLANT_OPTIONS["latstab"]
    elif kind in COMMONROAD_KINDS:
        allowed = _PLANT_OPTIONS["commonroad"]
    else:
        raise ScenarioFileError(path, f"{where}.kind", f"must be latstab, latstab-python, {', '.join(COMMONROAD_KINDS)} or a user's "
                                                       f"'module:attr', got {kind!r}")
    for key, value in table.items():
        if key not in allowed:
            raise ScenarioFileError(path, f"{where}.{key}", f"unknown key for plant kind {kind!r}; "
                                                            f"expected {sorted(allowed) or ['options']}")
        typ, ok, why = allowed[key]
        v = _typed(path, f"{where}.{key}", value, typ)
        if not ok(v):
            raise ScenarioFileError(path, f"{where}.{key}", f"{why}, got {v!r}")
        out[key] = v
    return out


def shipped_scenarios() -> list[str]:
    """Names of the scenarios in ``data/scenarios``."""
    return shipped("scenarios")


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load and validate a scenario by shipped name or file path."""
    raw, path = read_toml(name_or_path, "scenarios", "scenario", ScenarioFileError)
    return parse_scenario(raw, path)
