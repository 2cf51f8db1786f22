"""Vehicle parameters: a frozen, validated dataclass loaded from TOML.

Model card
----------
Each vehicle file in ``data/vehicles`` holds one parameter per key as an
inline table ``key = { value = ..., unit = "...", source = "..." }``.  The unit
must equal the one this module expects (a file in other units is refused, not
converted), the source says where the number comes from (a paper table, the
authors' code, derived, or assumed; MODEL_NOTES section 5).

Two alternative spellings exist because the paper's two vehicles are
described differently:

* roll inertia ``I_xx`` carries ``about = "roll_axis"`` (general EV) or
  ``about = "cg"`` (Dallara; converted with I_O = I_xx,cg + m_s h_s^2);
* roll suspension is either ``k_phi``/``c_phi`` or the spring-damper
  ``k_s``/``b_s``/``l_s`` with k_phi = k_s l_s^2 / 2, c_phi = b_s l_s^2 / 2;
* heights are two of ``h_cg`` (the whole car's CoG above ground), ``h_s`` (the
  sprung mass's CoG above the roll axis) and ``h_ra`` (the roll axis above ground,
  0 allowed); the third follows from m h_cg = m_s (h_ra + h_s) + m_u h_u.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

from .records import cached_hash
from .datafiles import read_toml, shipped
from .schemas import QUANTITIES, suggest, validate

GRAVITY = 9.81  # m/s^2, the value the paper's authors used

MODEL_KINDS = ("general_ev", "vhs")
TIRE_MODELS = ("dugoff", "pacejka", "pacejka_load", "linear")
DUGOFF_FORMS = ("tan", "small_angle")


class VehicleFileError(ValueError):
    """A vehicle file is missing, unreadable, or holds a bad field."""

    def __init__(self, path: str | Path, key: str | None, reason: str):
        self.path, self.key, self.reason = str(path), key, reason
        where = f"{path}: field '{key}'" if key else f"{path}"
        super().__init__(f"{where}: {reason}")


# The numeric fields of a vehicle file; each one's unit, plausible range and meaning are in
# vehicle.schemas.QUANTITIES (once, for files and code alike).  Cross-field physics is checked in
# VehicleParams.__post_init__.
_NUMERIC_FIELDS = ("m", "m_s", "l_f", "l_r", "t_f", "t_r", "h_u", "I_zz", "R_w", "I_w", "C_alpha", "C_sigma",
                   "mu_x", "mu_y", "pacejka_C", "pacejka_E", "Q_max", "Q_min", "delta_max", "RI_max", "lambda_max",
                   "alpha_max", "alpha_front_max", "k_us_d")
_INERTIA = "I_xx"
#: The largest ratio of the axles' cornering stiffness (per tire) a vehicle may have, either way
AXLE_STIFFNESS_RATIO = 10.0
#: the roll suspension: k_phi/c_phi, or the spring-damper k_s/b_s/l_s
_ROLL_FORMS = ("k_phi", "c_phi", "k_s", "b_s", "l_s")
#: The CoG and roll-axis heights: a file gives two of the three, each as what it is.
_HEIGHTS = ("h_cg", "h_s", "h_ra")
_NEEDED_BY_EV_ONLY = ("I_w",)


@cached_hash
@dataclass(frozen=True, kw_only=True)
class VehicleParams:
    """Physical parameters of one vehicle, SI units.

    Parameters
    ----------
    name : str
        Vehicle name (file stem for the shipped vehicles).
    model : str
        Linear model family: ``"general_ev"`` (8 states) or ``"vhs"`` (5 states).
    m, m_s : float
        Total and sprung mass [kg].
    l_f, l_r : float
        CoG to front and rear axle [m].
    t_f, t_r : float
        Front and rear track width [m].
    h_ra, h_s, h_u : float
        Roll-axis height above ground, sprung CoG above the roll axis, unsprung CoG
        height [m]; the whole car's CoG height is the property ``h_cg``.
    I_xx_roll : float
        Roll inertia of the sprung mass about the roll axis [kg m^2].
    I_zz : float
        Yaw inertia [kg m^2].
    k_phi, c_phi : float
        Roll stiffness [N m/rad] and damping [N m s/rad].
    R_w, I_w : float
        Wheel radius [m] and spin inertia [kg m^2].
    C_alpha, C_sigma : float
        Per-tire cornering [N/rad] and slip [N] stiffness.
    C_alpha_f, C_alpha_r : float or None
        Per-tire cornering stiffness of the front and rear axle [N/rad] where they differ (a file
        gives both or neither; without them C_alpha is both axles').
    mu_x, mu_y : float
        Friction coefficients [-].
    tire_model, dugoff_form : str
        Plant tire model and the Dugoff slip-angle form.
    pacejka_C, pacejka_E : float
        Magic-formula shape and curvature factors [-].
    Q_max, Q_min : float
        Wheel torque limits [N m].
    delta_max : float
        Steer limit [rad].
    RI_max, lambda_max, alpha_max : float
        Rollover-index bound [-], slip-ratio bound [-], rear-slip bound [rad].
    k_us_d : float
        Desired understeer gradient [s^2/m].
    sources : dict
        Field name to the source text given in the file.
    path : str
        File the parameters came from ("" when built in code).
    """

    name: str
    model: str
    m: float
    m_s: float
    l_f: float
    l_r: float
    t_f: float
    t_r: float
    h_ra: float
    h_s: float
    h_u: float
    I_xx_roll: float
    I_zz: float
    k_phi: float
    c_phi: float
    R_w: float
    I_w: float
    C_alpha: float
    C_sigma: float
    mu_x: float
    mu_y: float
    C_alpha_f: float | None = None
    C_alpha_r: float | None = None
    tire_model: str = "dugoff"
    dugoff_form: str = "tan"
    pacejka_C: float = 1.3
    pacejka_E: float = -0.5
    Q_max: float
    Q_min: float
    delta_max: float
    RI_max: float
    lambda_max: float
    alpha_max: float
    alpha_front_max: float = None
    k_us_d: float
    sources: dict = field(default_factory=dict, compare=False, repr=False)
    path: str = field(default="", compare=False)

    def __post_init__(self):
        where = self.path or f"<vehicle {self.name}>"
        if self.alpha_front_max is None:        # the front slip bound defaults to the rear one
            object.__setattr__(self, "alpha_front_max", self.alpha_max)
        if self.model not in MODEL_KINDS:
            raise VehicleFileError(where, "model", f"must be one of {MODEL_KINDS}, got {self.model!r}")
        if self.tire_model not in TIRE_MODELS:
            raise VehicleFileError(where, "tire_model", f"must be one of {TIRE_MODELS}, got {self.tire_model!r}")
        if self.dugoff_form not in DUGOFF_FORMS:
            raise VehicleFileError(where, "dugoff_form", f"must be one of {DUGOFF_FORMS}, got {self.dugoff_form!r}")
        for name in _NUMERIC_FIELDS:
            _check_value(where, name, getattr(self, name))
        for name in ("C_alpha_f", "C_alpha_r"):
            if getattr(self, name) is not None:
                _check_value(where, name, getattr(self, name))
        if (self.C_alpha_f is None) != (self.C_alpha_r is None):
            raise VehicleFileError(where, "C_alpha_f", "give both C_alpha_f and C_alpha_r, or neither")
        if self.C_alpha_f is not None and not (1 / AXLE_STIFFNESS_RATIO <= self.C_alpha_f / self.C_alpha_r
                                                <= AXLE_STIFFNESS_RATIO):
            raise VehicleFileError(where, "C_alpha_f", f"C_alpha_f / C_alpha_r = {self.C_alpha_f / self.C_alpha_r:.4g} "
                                   f"({self.C_alpha_f:g} / {self.C_alpha_r:g} N/rad): a car's axles differ by a factor "
                                   f"of 2 at most; must be within [1/{AXLE_STIFFNESS_RATIO:g}, {AXLE_STIFFNESS_RATIO:g}]")
        for name in ("I_xx_roll", "k_phi", "h_s"):
            _check_value(where, name, getattr(self, name))
        _check_value(where, "h_ra", self.h_ra)
        _check_value(where, "c_phi", self.c_phi)
        if not self.m_s < self.m:
            raise VehicleFileError(where, "m_s", f"sprung mass {self.m_s} kg must be below the total mass {self.m} kg")
        if not self.Q_min <= self.Q_max:
            raise VehicleFileError(where, "Q_min", f"Q_min = {self.Q_min} N m must not exceed Q_max = {self.Q_max} N m")
        if self.roll_denominator <= 0:
            raise VehicleFileError(where, "I_xx", "m I_xx - m_s^2 h_s^2 <= 0: the roll inertia is too small for the sprung mass")
        if self.k_phi <= self.m_s * GRAVITY * self.h_s:
            raise VehicleFileError(
                where, "k_phi",
                f"roll stiffness {self.k_phi:.1f} N m/rad does not exceed m_s g h_s = "
                f"{self.m_s * GRAVITY * self.h_s:.1f} N m/rad: the body would roll over statically")

    # --- derived quantities -------------------------------------------------
    @property
    def cornering_stiffness(self):
        """Per-tire cornering stiffness [N/rad]: C_alpha, or per wheel (fl, fr, rl, rr) when the axles differ."""
        if self.C_alpha_f is None:
            return self.C_alpha
        return (self.C_alpha_f, self.C_alpha_f, self.C_alpha_r, self.C_alpha_r)

    @property
    def wheelbase(self) -> float:
        """l = l_f + l_r [m]."""
        return self.l_f + self.l_r

    @property
    def m_u(self) -> float:
        """Unsprung mass m - m_s [kg]."""
        return self.m - self.m_s

    @property
    def h_R(self) -> float:
        """Roll-centre (roll-axis) height above ground h_ra [m], the RI's h_R (MODEL_NOTES 4)."""
        return self.h_ra

    @property
    def h_cg_sprung(self) -> float:
        """The sprung mass's CoG height above ground, h_ra + h_s [m]."""
        return self.h_ra + self.h_s

    @property
    def h_cg(self) -> float:
        """The whole car's CoG height above ground, (m_s (h_ra + h_s) + m_u h_u)/m [m]."""
        return (self.m_s * self.h_cg_sprung + self.m_u * self.h_u) / self.m

    @property
    def track(self) -> float:
        """Mean track width T = (t_f + t_r)/2 [m] (the RI's T)."""
        return 0.5 * (self.t_f + self.t_r)

    @property
    def I_xx_cg(self) -> float:
        """Roll inertia about the sprung CoG [kg m^2]."""
        return self.I_xx_roll - self.m_s * self.h_s**2

    @property
    def roll_denominator(self) -> float:
        """D = m I_xx - m_s^2 h_s^2 [kg^2 m^2] (MODEL_NOTES sections 1-2)."""
        return self.m * self.I_xx_roll - (self.m_s * self.h_s) ** 2

    def replace(self, **changes: Any) -> "VehicleParams":
        """A copy with some fields changed, validated again."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        values.update(changes)
        return VehicleParams(**values)


def _check_value(where, key, value):
    """Refuse a value that is not a finite number in the quantity's plausible range
    (:data:`vehicle.schemas.QUANTITIES`: units and ranges live there, once)."""
    why = QUANTITIES["I_xx" if key == "I_xx_roll" else key].check(value)
    if why:
        raise VehicleFileError(where, key, why)


class _Entry(BaseModel):
    """One vehicle-file entry ``{ value = ..., unit = "...", source = "..." [, about = "..."] }``."""

    model_config = ConfigDict(strict=True, extra="forbid", allow_inf_nan=False)
    value: float
    unit: str
    source: Annotated[str, Field(min_length=1)]
    about: Literal["roll_axis", "cg"] | None = None


def _quantity(path, raw, key, unit):
    entry = raw[key]
    if not isinstance(entry, dict):
        raise VehicleFileError(path, key, 'must be an inline table { value = ..., unit = "...", source = "..." }, '
                                          f"got {entry!r}")
    e = validate(_Entry, entry, path, VehicleFileError, key)
    if e.unit != unit:
        raise VehicleFileError(path, f"{key}.unit", f"must be {unit!r} (files in other units are refused, not "
                                                    f"converted), got {e.unit!r}")
    if "about" in e.model_fields_set and key != "I_xx":
        raise VehicleFileError(path, f"{key}.about", "only I_xx takes 'about'")
    _check_value(path, key, e.value)
    return float(e.value), e.source


def parse_vehicle(raw: dict, path: str | Path) -> VehicleParams:
    """Validate a parsed vehicle TOML document and build the parameters.

    Raises
    ------
    VehicleFileError
        Naming the file, the key and the reason for any bad field.
    """
    raw = dict(raw)
    values: dict[str, Any] = {}
    sources: dict[str, str] = {}
    for key in ("name", "model"):
        if key not in raw:
            raise VehicleFileError(path, key, "required key is missing")
        if not isinstance(raw[key], str) or not raw[key]:
            raise VehicleFileError(path, key, f"must be a non-empty string, got {raw[key]!r}")
        values[key] = raw.pop(key)
    if not isinstance(raw.pop("description", ""), str):
        raise VehicleFileError(path, "description", "must be a string")
    for key, default in (("tire_model", "dugoff"), ("dugoff_form", "tan")):
        value = raw.pop(key, default)
        if not isinstance(value, str):
            raise VehicleFileError(path, key, f"must be a string, got {value!r}")
        values[key] = value

    known = set(_NUMERIC_FIELDS) | {_INERTIA} | set(_ROLL_FORMS) | set(_HEIGHTS) | {"C_alpha_f", "C_alpha_r"}
    unknown = set(raw) - known
    if unknown:
        key = sorted(unknown)[0]
        raise VehicleFileError(path, key, f"unknown field{suggest(key, sorted(known | {'tire_model', 'dugoff_form'}))}")

    optional = {"pacejka_C", "pacejka_E", "alpha_front_max"} | (set(_NEEDED_BY_EV_ONLY) if values["model"] != "general_ev" else set())
    for key in _NUMERIC_FIELDS:
        q = QUANTITIES[key]
        if key not in raw:
            if key in optional:
                continue
            raise VehicleFileError(path, key, f"required field is missing ({q.what}, in {q.unit})")
        values[key], sources[key] = _quantity(path, raw, key, q.unit)
    if "I_w" not in values:
        values["I_w"] = 1.0  # unused by the VHS model (no wheel states)
        sources["I_w"] = "unused placeholder: the VHS model has no wheel-spin states"

    _heights(path, raw, values, sources)
    axles = [k for k in ("C_alpha_f", "C_alpha_r") if k in raw]
    if len(axles) == 1:
        raise VehicleFileError(path, axles[0], "give both C_alpha_f and C_alpha_r (per axle), or neither")
    for key in axles:
        values[key], sources[key] = _quantity(path, raw, key, QUANTITIES[key].unit)

    if _INERTIA not in raw:
        raise VehicleFileError(path, "I_xx", "required field is missing (roll inertia, in kg m^2)")
    i_xx, sources["I_xx"] = _quantity(path, raw, "I_xx", QUANTITIES["I_xx"].unit)
    about = raw["I_xx"].get("about")
    if about == "roll_axis":
        values["I_xx_roll"] = i_xx
    elif about == "cg":
        values["I_xx_roll"] = i_xx + values["m_s"] * values["h_s"] ** 2
    else:
        raise VehicleFileError(path, "I_xx", f'about must be "roll_axis" or "cg", got {about!r}')

    has_roll = {"k_phi", "c_phi"} & set(raw)
    has_spring = {"k_s", "b_s", "l_s"} & set(raw)
    if has_roll and has_spring:
        raise VehicleFileError(path, sorted(has_spring)[0], "give either k_phi/c_phi or k_s/b_s/l_s, not both")
    if has_spring:
        for key in ("k_s", "b_s", "l_s"):
            if key not in raw:
                raise VehicleFileError(path, key, "required with the spring-damper suspension form")
        q = {k: _quantity(path, raw, k, QUANTITIES[k].unit) for k in ("k_s", "b_s", "l_s")}
        for k, (_v, src) in q.items():
            sources[k] = src
        values["k_phi"] = q["k_s"][0] * q["l_s"][0] ** 2 / 2
        values["c_phi"] = q["b_s"][0] * q["l_s"][0] ** 2 / 2
        sources["k_phi"] = sources["c_phi"] = "derived: k_s l_s^2/2, b_s l_s^2/2 (MODEL_NOTES 2)"
    else:
        for key in ("k_phi", "c_phi"):
            if key not in raw:
                raise VehicleFileError(path, key, "required field is missing (or give k_s, b_s, l_s)")
            values[key], sources[key] = _quantity(path, raw, key, QUANTITIES[key].unit)
    return VehicleParams(**values, sources=sources, path=str(path))


def _heights(path, raw, values, sources) -> None:
    """h_ra and h_s from the two of h_cg, h_s, h_ra the file gives (module card)."""
    given = [k for k in _HEIGHTS if k in raw]
    if len(given) != 2:
        key = given[2] if len(given) > 2 else next(k for k in _HEIGHTS if k not in raw)
        raise VehicleFileError(path, key, f"give exactly two of h_cg, h_s, h_ra (got {', '.join(given) or 'none'}): "
                                          "the third follows from m h_cg = m_s (h_ra + h_s) + m_u h_u")
    h = {}
    for key in given:
        h[key], sources[key] = _quantity(path, raw, key, QUANTITIES[key].unit)
    m, m_s, h_u = values["m"], values["m_s"], values["h_u"]
    if "h_cg" in h:
        h_sprung = (m * h["h_cg"] - (m - m_s) * h_u) / m_s
        if "h_s" in h:
            h["h_ra"] = h_sprung - h["h_s"]
            sources["h_ra"] = "derived: (m h_cg - m_u h_u)/m_s - h_s"
            if h["h_ra"] < 0:
                raise VehicleFileError(path, "h_s", f"h_s = {h['h_s']} m puts the roll axis {-h['h_ra']:.4g} m below "
                                                    f"the ground (the sprung CoG is {h_sprung:.4g} m high)")
        else:
            h["h_s"] = h_sprung - h["h_ra"]
            sources["h_s"] = "derived: (m h_cg - m_u h_u)/m_s - h_ra"
            if h["h_s"] <= 0:
                raise VehicleFileError(path, "h_ra", f"h_ra = {h['h_ra']} m is not below the sprung CoG "
                                                     f"({h_sprung:.4g} m high)")
    values["h_ra"], values["h_s"] = h["h_ra"], h["h_s"]


def shipped_vehicles() -> list[str]:
    """Names of the vehicle files shipped in ``data/vehicles``."""
    return shipped("vehicles")


def load_vehicle(name_or_path: str | Path) -> VehicleParams:
    """Load and validate a vehicle by shipped name or by a path to a TOML file.

    Parameters
    ----------
    name_or_path : str or Path
        ``"general_ev"``, ``"dallara_av21"`` or a path to a user's file.

    Raises
    ------
    VehicleFileError
        The file is missing or unreadable, or a field is bad (named).
    """
    raw, path = read_toml(name_or_path, "vehicles", "vehicle", VehicleFileError)
    return parse_vehicle(raw, path)
