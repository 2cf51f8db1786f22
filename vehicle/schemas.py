"""Typed schemas of latstab's input files, declared once (pydantic 2), with units and plausible ranges.

Model card
----------
* :data:`QUANTITIES`: every vehicle parameter a file can give, with its unit, the range a road or
  race car can have (a mass of 1e30 kg is not a car) and what it is.  The vehicle file's entries
  ``key = { value, unit, source[, about] }`` and ``[vehicle_changes]`` of a scenario are checked
  against it, and so is every :class:`vehicle.params.VehicleParams` built in code.
* :class:`ScenarioFile`: a scenario's tables (``[run]``, ``[controller]``, ``[reference]`` by kind,
  ``[initial]``, ``[plant]``, ``[vehicle_changes]``).
* The sweep file's schema (:mod:`comparison.sweep_schema`) reuses the run and controller fields.

Types are strict: no truthy strings for booleans, no booleans for numbers, no strings for numbers,
integers where counts are meant; every float is finite.  Unknown keys are refused with the closest
known key suggested.  :func:`first_error` turns a validation error into the one line every latstab
error is: the file, the field's full path (``reference.checkpoints[1][0]``) and the reason.
"""
from __future__ import annotations

import difflib
import math
import re
from dataclasses import dataclass
from typing import Annotated, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, model_validator

from .geometry import STEER_RATE_LIMIT

#: Closed loops longer than this are a typo, not a run (1000 s at the Dallara's 0.05 s).
MAX_STEPS = 20000


@dataclass(frozen=True)
class Quantity:
    """A vehicle parameter's unit [SI], plausible range and meaning."""

    unit: str
    lo: float
    hi: float
    what: str
    lo_open: bool = False        # lo itself not allowed
    hi_open: bool = False

    def check(self, value) -> str:
        """The reason ``value`` is not this quantity ("" when it is)."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return f"must be a number in {self.unit}, got {value!r}"
        if not math.isfinite(value):
            return f"must be finite, got {value}"
        low_bad = value <= self.lo if self.lo_open else value < self.lo
        high_bad = value >= self.hi if self.hi_open else value > self.hi
        if low_bad or high_bad:
            lb, hb = ("(" if self.lo_open else "["), (")" if self.hi_open else "]")
            return f"{self.what} must be in {lb}{self.lo:g}, {self.hi:g}{hb} {self.unit}, got {value:g}"
        return ""


Q = Quantity
#: Every vehicle parameter, by file key: unit, plausible range, meaning.  Cross-field physics
#: (m_s < m, roll stiffness above the static roll moment, ...) is checked in VehicleParams.
QUANTITIES: dict[str, Quantity] = {
    "m": Q("kg", 50.0, 60000.0, "total mass"),
    "m_s": Q("kg", 20.0, 60000.0, "sprung mass"),
    "l_f": Q("m", 0.1, 10.0, "CoG to front axle"),
    "l_r": Q("m", 0.1, 10.0, "CoG to rear axle"),
    "t_f": Q("m", 0.3, 5.0, "front track width"),
    "t_r": Q("m", 0.3, 5.0, "rear track width"),
    "h_cg": Q("m", 0.02, 3.0, "CoG height of the whole car above ground"),
    "h_s": Q("m", 0.005, 3.0, "sprung-mass CoG above the roll axis"),
    "h_ra": Q("m", 0.0, 3.0, "roll-axis height above ground (0: at ground level)"),
    "h_u": Q("m", 0.05, 2.0, "unsprung-mass CoG height"),
    "I_xx": Q("kg m^2", 0.5, 1e6, "roll inertia"),
    "I_zz": Q("kg m^2", 1.0, 1e7, "yaw inertia"),
    "k_phi": Q("N m/rad", 100.0, 1e8, "roll stiffness"),
    "c_phi": Q("N m s/rad", 0.0, 1e7, "roll damping"),
    "k_s": Q("N/m", 100.0, 1e8, "suspension spring rate"),
    "b_s": Q("N s/m", 0.0, 1e7, "suspension damping rate"),
    "l_s": Q("m", 0.1, 5.0, "suspension spring spacing"),
    "R_w": Q("m", 0.05, 2.0, "effective wheel radius"),
    "I_w": Q("kg m^2", 0.01, 100.0, "wheel spin inertia"),
    "C_alpha": Q("N/rad", 100.0, 1e7, "tire cornering stiffness (per tire)"),
    "C_alpha_f": Q("N/rad", 100.0, 1e7, "front tires' cornering stiffness (per tire)"),
    "C_alpha_r": Q("N/rad", 100.0, 1e7, "rear tires' cornering stiffness (per tire)"),
    "C_sigma": Q("N", 100.0, 1e8, "tire longitudinal slip stiffness (per tire)"),
    "mu_x": Q("-", 0.0, 3.0, "longitudinal friction coefficient", lo_open=True),
    "mu_y": Q("-", 0.0, 3.0, "lateral friction coefficient", lo_open=True),
    "pacejka_C": Q("-", 0.5, 3.0, "magic-formula shape factor C"),
    "pacejka_E": Q("-", -10.0, 1.0, "magic-formula curvature factor E (E >= 1 is non-monotone)", hi_open=True),
    "Q_max": Q("N m", -1e5, 1e5, "largest wheel torque"),
    "Q_min": Q("N m", -1e5, 1e5, "smallest wheel torque"),
    "delta_max": Q("rad", 0.0, 1.2, "largest steer angle", lo_open=True),
    "RI_max": Q("-", 0.0, 1.0, "rollover-index bound", lo_open=True),
    "lambda_max": Q("-", 0.0, 1.0, "largest allowed wheel slip ratio", lo_open=True, hi_open=True),
    "alpha_max": Q("rad", 0.0, math.pi / 2, "rear slip-angle bound", lo_open=True, hi_open=True),
    "alpha_front_max": Q("rad", 0.0, math.pi / 2, "front slip-angle bound", lo_open=True, hi_open=True),
    "k_us_d": Q("s^2/m", 0.0, 1.0, "desired understeer gradient"),
}
del Q


# --- errors -----------------------------------------------------------------------------------
def _loc(loc) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part in ("function-after", "function-before", "function-wrap", "tagged-union", "union"):
            continue
        else:
            out += f".{part}" if out else str(part)
    return out


def suggest(key: str, known) -> str:
    """`` (did you mean 'x'?)`` for a misspelled key, else ""."""
    known = [str(k) for k in known]
    close = [k for k in known if k.lower() == key.lower() or k.replace("_", "") == key.replace("_", "")]
    close = close or difflib.get_close_matches(key, known, n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


_MEMBER = re.compile(r"^(literal\[.*\]|list\[.*\]|tuple\[.*\]|dict\[.*\]|constrained-\w+|str|float|int|bool)$")


def _is_member(part) -> bool:
    """A union member's label in an error location (pydantic names each member it tried)."""
    return isinstance(part, str) and bool(_MEMBER.match(part))


def _pick(errors: list[dict]) -> dict:
    """The error to tell of a value a union refused: that of the member of the input's kind (a list's
    for a list), and of the deepest location (the item that is wrong); labels of members dropped."""
    first = errors[0]
    if not any(_is_member(p) for p in first["loc"]):
        return first
    n = next(i for i, p in enumerate(first["loc"]) if _is_member(p))
    same = [e for e in errors if tuple(e["loc"][:n]) == tuple(first["loc"][:n]) and len(e["loc"]) > n
            and _is_member(e["loc"][n])]

    def score(e):
        label = str(e["loc"][n])
        kind_match = isinstance(e.get("input"), list) == label.startswith(("list[", "tuple["))
        return (not e["type"].endswith("_type") or len(e["loc"]) > n + 1, kind_match, len(e["loc"]))
    best = dict(max(same, key=score))
    best["loc"] = tuple(p for p in best["loc"] if not _is_member(p))
    return best


def first_error(exc: ValidationError, model=None, prefix: str = "") -> tuple[str, str]:
    """(field path, reason) of a validation error's first error, in latstab's words."""
    err = _pick(exc.errors(include_url=False))
    # a tagged union reports its tag (the reference's kind) as a location part: drop it
    loc = [p for i, p in enumerate(err["loc"]) if not (i and err["loc"][i - 1] == "reference" and p in _TAGS)]
    path = _loc(loc)
    field = (prefix + "." + path) if prefix and path else (prefix or path)
    kind, msg, value = err["type"], err["msg"], err.get("input")
    if kind == "extra_forbidden":
        parent = _model_at(model, err["loc"][:-1]) if model is not None else None
        known = sorted(parent.model_fields) if parent is not None else []
        hint = suggest(str(loc[-1]), known)
        return field, f"unknown key{hint}" + (f"; known: {known}" if known and not hint else "")
    if kind == "missing":
        return field, "required key is missing"
    if kind == "union_tag_invalid":
        return f"{field}.kind", f"must be one of {err['ctx']['expected_tags']}, got {err['ctx']['tag']!r}"
    if kind == "union_tag_not_found":
        return f"{field}.kind", "required key is missing"
    if kind == "literal_error":
        return field, f"{(msg[0].lower() + msg[1:]).replace('input should be', 'must be')}, got {value!r}"
    reason = msg[0].lower() + msg[1:]
    reason = reason.removeprefix("value error, ").replace("input should be", "must be")
    if kind in ("finite_number",):
        reason = "must be finite"
    return field, f"{reason}, got {value!r}" if kind != "value_error" else reason


_TAGS = {"checkpoints", "oval", "yaw_rate"}


def _model_at(model, loc):
    """The pydantic model class at a location path (for the known keys of an unknown one); a
    tagged union's tag picks its member."""
    cur = model
    for part in loc:
        if isinstance(part, int):
            continue
        fields = getattr(cur, "model_fields", None)
        if fields is None:
            members = _models(cur)
            tagged = [m for m in members if getattr(m.model_fields.get("kind"), "annotation", None) is not None
                      and part in getattr(m.model_fields["kind"].annotation, "__args__", ())]
            if tagged:
                cur = tagged[0]
                continue
            cur = members[0] if members else None
            fields = getattr(cur, "model_fields", None)
            if fields is None:
                return None
        f = fields.get(part)
        if f is None:
            return None
        members = _models(f.annotation)
        cur = members[0] if len(members) == 1 else f.annotation
    return cur if isinstance(cur, type) and issubclass(cur, BaseModel) else None


def _models(ann) -> list:
    """The pydantic models inside an annotation (through Annotated, Union, list)."""
    if isinstance(ann, type) and issubclass(ann, BaseModel):
        return [ann]
    out = []
    meta = getattr(ann, "__metadata__", None)
    if meta is not None:
        return _models(ann.__origin__)
    for a in getattr(ann, "__args__", ()) or ():
        out += _models(a)
    return out


# --- scenario ---------------------------------------------------------------------------------
class Strict(BaseModel):
    """Strict types, no unknown keys, finite floats."""

    model_config = ConfigDict(strict=True, extra="forbid", allow_inf_nan=False)


Finite = Annotated[float, Field(allow_inf_nan=False)]
Weight = Annotated[float, Field(ge=0.0, le=1e12, allow_inf_nan=False)]
PlantTire = Literal["dugoff", "dugoff_small_angle", "pacejka", "linear"]


class RunTable(Strict):
    """``[run]``: speed [m/s], steps, bank [rad], friction scale, state error, plant tire, speed hold."""

    speed: Annotated[float, Field(ge=1.0, le=150.0)]
    steps: Annotated[int, Field(ge=1, le=MAX_STEPS)]
    bank: Annotated[float, Field(gt=-0.8, lt=0.8)] = 0.0
    mu_scale: Annotated[float, Field(gt=0.0, le=2.0)] = 1.0
    state_error: Annotated[float, Field(ge=0.0, lt=0.5)] = 0.0
    plant_tire: PlantTire | None = None
    hold_speed: bool = True


class ControllerTable(Strict):
    """``[controller]``: :class:`vehicle.problem.MPCSettings` fields, typed (the rest are the paper's)."""

    N: Annotated[int, Field(ge=1, le=500)] = None
    dt: Annotated[float, Field(gt=0.0, le=1.0)] = None
    Q: Annotated[list[Weight], Field(min_length=1, max_length=20)] = None
    R: Annotated[list[Annotated[float, Field(gt=0.0, le=1e12)]], Field(min_length=1, max_length=20)] = None
    P: Union[Literal["Q", "dare"], Annotated[list[Weight], Field(min_length=1, max_length=20)]] = None
    actuators: Literal["torque_vectoring", "front_steer", "all"] = None
    tie_front_steer: bool = None
    linearization: Literal["paper", "trajectory", "jacobian", "jacobian_trajectory"] = None
    variant: Literal["corrected", "paper"] = None
    discretization: Literal["zoh", "euler"] = None
    path_model: bool = None
    constraints: list[Literal["rear_slip", "yaw_rate", "rollover", "wheel_speed", "front_slip"]] = None
    friction_circle: bool = None
    slip_torque_bound: bool = None
    constraint_margin: Annotated[float, Field(ge=0.0, lt=0.5)] = None
    slack_penalty: Annotated[float, Field(gt=0.0, le=1e12)] = None
    slack_quadratic: Annotated[float, Field(ge=0.0, le=1e6)] = None
    steer_rate_max: Annotated[float, Field(gt=0.0, le=STEER_RATE_LIMIT)] = None
    steer_rate_weight: Annotated[float, Field(ge=0.0, le=1e12)] = None
    dead_time: Annotated[float, Field(ge=0.0, le=1.0)] = None
    steer_time_constant: Annotated[float, Field(ge=0.0, le=1.0)] = None
    offset_free: bool = None
    offset_free_outputs: Annotated[list[Literal["e_y", "y", "r", "e_psi", "v_y"]], Field(min_length=1, max_length=4)] = None
    disturbance_noise: Annotated[list[Annotated[float, Field(gt=0.0, le=1e3)]], Field(min_length=4, max_length=4)] = None
    state_noise: Annotated[float, Field(gt=0.0, le=1e3)] = None
    measurement_noise: Annotated[float, Field(gt=0.0, le=1e3)] = None
    nmpc_transcription: Literal["collocation", "rk4"] = None
    nmpc_elements: Annotated[int, Field(ge=1, le=20)] = None
    nmpc_order: Annotated[int, Field(ge=1, le=6)] = None
    nmpc_defect_tol: Annotated[float, Field(ge=0.0, le=1.0)] = None

    def given(self) -> dict:
        """The settings the file gives (tuples for lists)."""
        out = {}
        for k in self.model_fields_set:
            v = getattr(self, k)
            out[k] = tuple(v) if isinstance(v, list) else v
        return out


Coord = Annotated[float, Field(ge=-1e5, le=1e5)]


class CheckpointsReference(Strict):
    """``kind = "checkpoints"``: [[x, y], ...] [m] with x positive and increasing."""

    kind: Literal["checkpoints"]
    checkpoints: Annotated[list[Annotated[list[Coord], Field(min_length=2, max_length=2)]],
                           Field(min_length=1, max_length=1000)]
    path: Literal["smooth", "lines", "paper"] | None = None

    @model_validator(mode="after")
    def _increasing(self):
        xs = [c[0] for c in self.checkpoints]
        if xs[0] <= 0 or any(b <= a for a, b in zip(xs, xs[1:])):
            raise ValueError("checkpoints: x must be positive and increase")
        return self


Bank = Annotated[float, Field(gt=-0.8, lt=0.8)]


class OvalReference(Strict):
    """``kind = "oval"``: turn radius and straight length [m], banks [rad]."""

    kind: Literal["oval"]
    radius: Annotated[float, Field(ge=10.0, le=1e4)] = None
    straight: Annotated[float, Field(ge=0.0, le=1e5)] = None
    bank_turn: Bank = None
    bank_front: Bank = None
    bank_back: Bank = None


class YawRateReference(Strict):
    """``kind = "yaw_rate"``: the driver's steer request delta_d [rad]."""

    kind: Literal["yaw_rate"]
    delta_d: Annotated[float, Field(ge=-1.0, le=1.0)]


Reference = Annotated[Union[CheckpointsReference, OvalReference, YawRateReference], Field(discriminator="kind")]
Torque = Annotated[float, Field(ge=-1e5, le=1e5)]


class InitialTable(Strict):
    """``[initial]``: wheel torques [N m], EV wheel speeds [rad/s], start trim (VHS)."""

    torque: Annotated[list[Torque], Field(min_length=4, max_length=4)] = [0.0, 0.0, 0.0, 0.0]
    omega: Annotated[float, Field(gt=0.0, le=1e4)] | None = None
    trim: bool = True


class ActuatorsTable(Strict):
    """``[actuators]``: steering servo and wheel-torque lag (:class:`vehicle.actuators.Actuators`)."""

    steer_time_constant: Annotated[float, Field(ge=0.0, le=1.0)] = 0.0
    steer_rate_max: Annotated[float, Field(gt=0.0, le=STEER_RATE_LIMIT)] = None
    steer_dead_time: Annotated[float, Field(ge=0.0, le=1.0)] = 0.0
    torque_time_constant: Annotated[float, Field(ge=0.0, le=1.0)] = 0.0


class ScenarioFile(Strict):
    """A scenario file (see :mod:`vehicle.scenarios`)."""

    name: Annotated[str, Field(min_length=1, max_length=200, pattern=r"^[A-Za-z0-9_.\-]+$")]
    description: str = ""
    vehicle: Annotated[str, Field(min_length=1)]
    vehicle_changes: dict[str, float] = {}
    run: RunTable
    controller: ControllerTable = ControllerTable()
    reference: Reference
    initial: InitialTable = InitialTable()
    plant: Union[str, dict] = {}
    actuators: ActuatorsTable = ActuatorsTable()

    @model_validator(mode="after")
    def _vehicle_changes(self):
        for key, value in self.vehicle_changes.items():
            if key not in QUANTITIES:
                raise ValueError(f"vehicle_changes.{key}: unknown numeric vehicle field{suggest(key, QUANTITIES)}")
            why = QUANTITIES[key].check(value)
            if why:
                raise ValueError(f"vehicle_changes.{key}: {why}")
        return self


def validate(model, raw, path, error, prefix: str = ""):
    """``model.model_validate(raw)``, or ``error(path, field, reason)`` for its first error."""
    try:
        return model.model_validate(raw)
    except ValidationError as exc:
        field, reason = first_error(exc, model, prefix)
        # a model validator's message names its own field: 'key: reason'
        if ": " in reason and reason.split(": ", 1)[0].replace(".", "").replace("_", "").isalnum() \
                and exc.errors()[0]["type"] == "value_error":
            sub, reason = reason.split(": ", 1)
            field = f"{field}.{sub}" if field and not sub.startswith(field) else sub
        raise error(path, field or None, reason) from None


def adapter(tp) -> TypeAdapter:
    """A cached TypeAdapter (strict, finite) for a field type."""
    key = repr(tp)
    hit = _ADAPTERS.get(key)
    if hit is None:
        hit = _ADAPTERS[key] = TypeAdapter(tp, config=ConfigDict(strict=True, allow_inf_nan=False))
    return hit


_ADAPTERS: dict = {}
