"""``latstab commonroad-vehicle``: a latstab vehicle file from a CommonRoad parameter set."""
from __future__ import annotations

from pathlib import Path


def run(args) -> int:
    from vehicle.commonroad_vehicle import commonroad_vehicle_toml
    from vehicle.params import parse_vehicle
    import tomllib
    text = commonroad_vehicle_toml(args.vehicle)
    parse_vehicle(tomllib.loads(text), f"<commonroad {args.vehicle}>")     # it must load as it is written
    if args.out is None:
        print(text, end="")
        return 0
    out = Path(args.out)
    if out.is_dir():
        raise ValueError(f"--out {out}: is a folder; give a file name")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(f"wrote {out}")
    return 0
