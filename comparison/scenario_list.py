"""``latstab scenarios``: the shipped scenarios in a table."""
from __future__ import annotations

import pandas as pd

from vehicle.scenarios import load_scenario, shipped_scenarios

from .tables import format_frame


def run(args) -> int:
    rows = []
    for name in shipped_scenarios():
        s = load_scenario(name)
        rows.append({"scenario": name, "vehicle": s.vehicle.name, "speed_m/s": s.speed, "steps": s.steps,
                     "dt_s": s.dt, "N": s.settings.N, "bank_rad": s.bank, "state_error": s.state_error,
                     "reference": s.reference["kind"], "plant": s.plant["kind"], "description": s.description[:60]})
    print(format_frame(pd.DataFrame(rows).set_index("scenario"), digits=4))
    return 0
