"""``latstab plant-check``: hold a plant to the plant interface's conventions (:mod:`vehicle.conformance`).

The plant is built as a closed loop would build it (:func:`comparison.plants.make_plant`) for a
straight-line scenario of the vehicle at the check's speed, with ideal actuators: a shipped kind
(``latstab``, ``latstab-python``, ``commonroad-mb``, ``-std``, ``-st``) or a user's
``module:attr``, called as ``attr(scenario, vehicle)``.
"""
from __future__ import annotations

import vehicle as V
from vehicle.conformance import default_speed, plant_conformance
from vehicle.problem import paper_settings
from vehicle.scenarios import Scenario

from .plants import make_plant

#: the vehicle file a CommonRoad plant is checked as, by its parameter set
COMMONROAD_FILES = {"bmw_320i": "commonroad_bmw_320i"}


def check_scenario(p, speed: float) -> Scenario:
    """A straight-line scenario of vehicle ``p`` at ``speed`` [m/s] (what a plant factory is called with)."""
    settings = paper_settings(p, path_model=True) if p.model == "vhs" else paper_settings(p)
    return Scenario(name="plant-check", description="latstab plant-check: open-loop manoeuvres", vehicle=p,
                    settings=settings, speed=float(speed), steps=1,
                    reference={"kind": "yaw_rate", "delta_d": 0.0})


def default_vehicle(kind: str) -> str:
    """The vehicle a plant kind is checked as when --vehicle is not given."""
    if kind.startswith("commonroad-"):
        return COMMONROAD_FILES["bmw_320i"]
    return "dallara_av21"


def run(args) -> int:
    p = V.load_vehicle(args.vehicle or default_vehicle(args.plant))
    speed = args.speed if args.speed is not None else default_speed(p)
    plant = make_plant(check_scenario(p, speed), args.plant)
    print(f"driving {getattr(plant, 'name', args.plant)!r} through the check's manoeuvres ...", flush=True)
    report = plant_conformance(plant, p, speed)
    print(report.table())
    return 0 if report.ok else 1
