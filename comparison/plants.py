"""The plant a closed loop drives, from the scenario's ``[plant]`` table or ``--plant``.

Kinds: ``latstab`` (:class:`vehicle.plant.Plant`), ``commonroad-mb``, ``commonroad-std``,
``commonroad-st`` (:class:`vehicle.commonroad_plant.CommonRoadPlant`) and a user's
``module:attr``: a callable ``attr(scenario, vehicle, **options)`` returning an object with
the plant interface (:mod:`vehicle.plant_interface`), ``vehicle`` being the plant's
:class:`vehicle.params.VehicleParams` (the controller's, or the model-error one).
"""
from __future__ import annotations

import math

import vehicle as V
from vehicle.actuators import ActuatedPlant, Actuators
from vehicle.models import ACTUATOR_CONFIGS
from vehicle.plant_interface import check_actuated, check_plant
from vehicle.scenarios import parse_plant

from .plugins import load_object


def plant_spec(scenario, plant=None) -> dict:
    """The plant table: ``plant`` (a kind or ``module:attr`` string, ``--plant``) overrides the scenario's."""
    if plant is None:
        return dict(scenario.plant)
    return parse_plant(plant, "--plant", "--plant")


def make_plant(scenario, plant=None, plant_params=None, boundary=None):
    """A plant object for a scenario (see the module card) behind the scenario's actuators
    (:class:`vehicle.actuators.ActuatedPlant` unless they are ideal); ``plant_params``: the plant's vehicle.

    A plant given as an object gets the scenario's actuators too, unless it brings its own
    (``reports_actuation``): then non-ideal ``[actuators]`` are refused rather than put in front a
    second time or dropped.  A plant that cannot apply what the scenario's controller commands
    (``actuated``; wheel torques on a single-acceleration plant) is refused with the reason."""
    act = scenario.actuators
    if plant is not None and not isinstance(plant, (str, dict)):
        check_plant(plant)
        _check_commands(plant, scenario)
        if act.ideal:
            return plant
        if getattr(plant, "reports_actuation", False):
            raise ValueError(f"plant {getattr(plant, 'name', type(plant).__name__)!r} brings its own actuators "
                             "(it reports actuation); the scenario's non-ideal [actuators] would be a second set: "
                             "give the plant by name, or use a scenario with ideal actuators")
        return ActuatedPlant(plant, act, scenario.dt)
    spec = plant_spec(scenario, plant)
    if spec["kind"].startswith("commonroad-") and not act.ideal:
        # CommonRoad steers through its own servo and rate limit: they take the scenario's values, and
        # the wrapper adds the dead time alone
        spec.setdefault("steer_time_constant", act.steer_time_constant or 1e-3)
        if math.isfinite(act.steer_rate_max):
            spec.setdefault("steering_rate_max", act.steer_rate_max)
        act = Actuators(steer_dead_time=act.steer_dead_time)
    try:
        inner = _make_inner(scenario, spec, plant_params, boundary)
        _check_commands(inner, scenario)
    except ValueError as exc:
        if plant is not None or not scenario.path or str(exc).startswith(scenario.path):
            raise
        raise _from_file(exc, scenario.path) from None
    return inner if act.ideal else ActuatedPlant(inner, act, scenario.dt)


def _from_file(exc: ValueError, path: str) -> ValueError:
    """A plant's refusal, named as coming from the scenario file's ``[plant]`` table."""
    from .boundary import CallFailed
    if isinstance(exc, CallFailed):          # kept as such (its traceback is the log's)
        exc.args = (f"{path}: field 'plant.kind': {exc.line()}",)
        return exc
    return ValueError(f"{path}: field 'plant.kind': {exc}")


def _check_commands(plant, scenario) -> None:
    """Refuse a plant that cannot apply what the scenario's controller changes (its actuator
    configuration, ``[controller] actuators``)."""
    s = scenario.settings
    check_actuated(plant, ACTUATOR_CONFIGS[s.actuators], f"the scenario's controller (actuators = {s.actuators!r})")


def _make_inner(scenario, spec, plant_params, boundary=None):
    kind = spec["kind"]
    pp = plant_params or scenario.vehicle
    if kind == "latstab":
        return V.Plant(pp, V.make_tire(pp, scenario.plant_tire, mu_scale=scenario.mu_scale),
                       V.Environment(bank=scenario.bank, hold_speed=scenario.hold_speed),
                       engine=spec.get("engine", "compiled"))
    if plant_params is not None and plant_params != scenario.vehicle:
        raise ValueError(f"plant {kind!r}: model error (a changed plant vehicle) applies to the latstab plant only")
    if scenario.mu_scale != 1.0 or scenario.plant_tire:
        raise ValueError(f"plant {kind!r}: run.mu_scale and run.plant_tire apply to the latstab plant only")
    if kind.startswith("commonroad-"):
        from vehicle.commonroad_plant import CommonRoadPlant
        track = scenario.reference.get("track")
        bank = scenario.bank or (max(track.banks(), key=abs) if track is not None else 0.0)
        if bank:
            raise ValueError(f"plant {kind!r} has no road bank; the scenario's road has a bank of {bank} rad")
        opts = {k: v for k, v in spec.items() if k != "kind"}
        return CommonRoadPlant(kind, speed=scenario.speed, **opts)
    factory = load_object(kind, "plant")
    from .boundary import Boundary
    from .controllers import _check_call
    options = spec.get("options", {})
    _check_call(factory, 2, f"plant {kind!r}", f"{kind.partition(':')[2]}(scenario, vehicle, **options)",
                tuple(options))
    # the options through a closure: a user's option may be named like call's own parameters (check)
    obj = (boundary or Boundary()).call(f"plant {kind!r}", "__init__ (the factory)",
                                        lambda: factory(scenario, pp, **options))
    if obj is None:
        raise ValueError(f"plant {kind!r}: {kind.partition(':')[2]}(scenario, vehicle) returned None, not a plant")
    check_plant(obj, f"plant {kind!r}")
    if not isinstance(getattr(obj, "name", None), str):
        try:
            obj.name = kind
        except AttributeError:
            pass
    return obj
