"""``latstab commonroad-vehicle``: a latstab vehicle file from a CommonRoad parameter set."""
from __future__ import annotations


def run(args) -> int:
    from vehicle.commonroad_vehicle import commonroad_vehicle_toml
    from vehicle.params import parse_vehicle
    import tomllib
    text = commonroad_vehicle_toml(args.vehicle)
    parse_vehicle(tomllib.loads(text), f"<commonroad {args.vehicle}>")     # it must load as it is written
    if args.out is None:
        print(text, end="")
        return 0
    from .cli_values import output_file
    from .tables import write_text
    out = output_file(args.out, "--out")
    write_text(out, text)
    print(f"wrote {out}")
    return 0
